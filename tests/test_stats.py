"""racelab.experiments.stats: rliable's interval estimates and the rule for claiming a difference."""
import numpy as np
import pytest

from racelab.experiments import stats


def test_the_iqm_is_the_mean_of_the_middle_half_and_its_interval_holds_it_and_replays():
    scores = [0.0, 10.0, 11.0, 12.0, 13.0, 14.0, 15.0, 1000.0]  # two outliers the IQM leaves out
    first, again = stats.estimate(scores), stats.estimate(scores)
    assert first.value == pytest.approx(np.mean([11.0, 12.0, 13.0, 14.0])) and first.runs == 8
    assert first.low <= first.value <= first.high and first.high < 1000.0
    assert first == again  # a fixed bootstrap seed: the same scores, the same interval
    mean = stats.estimate(scores, "mean")
    assert mean.value == pytest.approx(np.mean(scores)) and mean.high > first.high


def test_one_run_has_no_interval_and_says_so():
    single = stats.estimate([5.0])
    assert np.isnan(single.low) and single.text() == "IQM 5.0 (1 seed, no interval)"


def test_a_difference_needs_separate_intervals_and_enough_seeds():
    low, high = [10.0, 12.0, 11.0, 13.0, 12.5], [50.0, 52.0, 49.0, 51.0, 53.0]
    claimed = stats.compare("B", high, "A", low)
    assert claimed.differ and claimed.improvement.value == 1.0 and claimed.verdict().startswith("B above A")
    few = stats.compare("B", high[:3], "A", low[:3])
    assert few.separated and not few.differ and "observation only" in few.text()
    assert stats.compare("B", high[:3], "A", low[:3], min_seeds=stats.MIN_SEEDS_ABLATION).differ
    overlapping = stats.compare("B", [10.0, 30.0, 20.0, 25.0, 15.0], "A", [12.0, 28.0, 22.0, 18.0, 26.0])
    assert not overlapping.differ and "can be claimed" in overlapping.text() and stats.TEST_NAME in overlapping.text()
    assert stats.probability_of_improvement([1.0, 2.0], [1.0, 2.0]).value == 0.5
    assert "on one seed, an observation only" in stats.compare("B", [2.0], "A", [1.0, 1.5]).verdict()


@pytest.mark.parametrize("scores, message", [([1.0, float("nan")], "finite"), ([], "shape"),
                                             ([[[1.0]]], "shape")])
def test_bad_scores_are_refused_by_what_is_wrong(scores, message):
    with pytest.raises(ValueError, match=message):
        stats.estimate(scores)


def test_an_unknown_aggregate_or_unmatched_tasks_are_refused():
    with pytest.raises(ValueError, match="'median' is not one of"):
        stats.estimate([1.0, 2.0], "median")
    with pytest.raises(ValueError, match="same tasks"):
        stats.probability_of_improvement([[1.0, 2.0]], [[1.0]])


def test_an_interval_leaves_numpys_global_generator_as_it_was():
    np.random.seed(3)
    expected = np.random.random()
    np.random.seed(3)
    stats.estimate([1.0, 2.0, 3.0])
    assert np.random.random() == expected


def test_the_probability_of_improvement_is_rliables():
    from rliable import metrics
    rng = np.random.default_rng(0)
    x, y = rng.integers(0, 4, size=(5, 3)).astype(float), rng.integers(0, 4, size=(4, 3)).astype(float)  # ties too
    assert stats.probability_of_improvement(x, y).value == pytest.approx(metrics.probability_of_improvement(x, y))


def test_a_headline_grid_has_the_seeds_a_headline_claim_needs():
    from racelab.experiments.runner import HEADLINE_SEEDS

    assert len(HEADLINE_SEEDS) == stats.MIN_SEEDS_HEADLINE
