"""Interval estimates over training runs, for every chapter's report: rliable's (Agarwal et al. 2021,
"Deep Reinforcement Learning at the Edge of the Statistical Precipice") stratified bootstrap.

A run is one training seed; its score is the mean of its evaluation episodes (one number per run and
task). The aggregate over runs is the interquartile mean (IQM: the mean of the middle 50 % of the
scores, `rliable.metrics.aggregate_iqm`, here `aggregate_iqm`) or the plain mean, with a 95 % percentile-bootstrap
confidence interval that resamples runs within each task (``StratifiedBootstrap``, 2,000 replicates,
a fixed seed: the same scores give the same interval). Beside it, the probability of improvement

    P(X > Y) = 1/M Σ_m P(X_m > Y_m),   P(X_m > Y_m) = U_m / (N_x N_y)

(the Mann-Whitney U of task m's runs, averaged over the M tasks) and its interval.

**When a difference is claimed** (`Comparison.differ`): only when the two aggregates' 95 % intervals do
not overlap, and both rest on at least `MIN_SEEDS_HEADLINE` runs for a headline (`MIN_SEEDS_ABLATION`
for an ablation). Fewer runs are reported as observations, with their interval, never as a difference.
With 3 runs the interval of the IQM spans most of the runs' range, as it should.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from rliable import library, metrics

CONFIDENCE = 0.95
REPLICATES = 2000
SEED = 0  # the bootstrap's: an interval replays from the same scores
MIN_SEEDS_HEADLINE = 5  # a row of a chapter's main table, or a sentence of the README
MIN_SEEDS_ABLATION = 3
TEST_NAME = "95 % stratified-bootstrap confidence intervals over runs (rliable)"


def aggregate_iqm(scores: np.ndarray) -> float:
    """rliable's `metrics.aggregate_iqm`, the 25 % trimmed mean over all runs and tasks, computed as its
    scipy.stats.trim_mean does (the same partition, the same mean: the same bits) but without the
    argument handling scipy wraps every call in (65 µs a call here, against 4.5 µs: an interval makes 2,000)."""
    flat = np.ravel(np.asarray(scores, dtype=float))
    cut = int(0.25 * flat.size)
    return np.mean(np.partition(flat, (cut, flat.size - cut - 1))[cut:flat.size - cut])


AGGREGATES = {"iqm": aggregate_iqm, "mean": metrics.aggregate_mean}


@dataclass(frozen=True)
class Estimate:
    """An aggregate over ``runs`` runs and its 95 % interval (NaN for a single run: no interval)."""
    aggregate: str
    value: float
    low: float
    high: float
    runs: int

    def text(self, digits: int = 1) -> str:
        """'IQM 465.4 [371.5, 616.4] (3 seeds)'."""
        name = "IQM" if self.aggregate == "iqm" else "mean"
        seeds = f"{self.runs} seed{'s' if self.runs != 1 else ''}"
        if self.runs < 2:
            return f"{name} {self.value:.{digits}f} ({seeds}, no interval)"
        return f"{name} {self.value:.{digits}f} [{self.low:.{digits}f}, {self.high:.{digits}f}] ({seeds})"


def score_matrix(scores) -> np.ndarray:
    """Scores as rliable's runs x tasks matrix: a list of run scores is one task."""
    matrix = np.asarray(scores, dtype=float)
    matrix = matrix[:, None] if matrix.ndim == 1 else matrix
    if matrix.ndim != 2 or matrix.shape[0] < 1 or matrix.shape[1] < 1:
        raise ValueError(f"scores must be a list of run scores or a runs x tasks matrix, got shape {matrix.shape}")
    if not np.all(np.isfinite(matrix)):
        raise ValueError(f"scores must be finite, got {matrix.tolist()}")
    return matrix


def _intervals(score_dict: dict, function) -> np.ndarray:
    """rliable's stratified-bootstrap interval of ``function`` for the one entry of ``score_dict``.
    rliable 1.2 draws its resamples from NumPy's global generator (not from the ``random_state`` it
    takes), so the global state is seeded for the call and then put back as it was."""
    outer = np.random.get_state()
    np.random.seed(SEED)
    try:
        _, intervals = library.get_interval_estimates(
            score_dict, lambda *x: np.array([function(*x)]), reps=REPLICATES, confidence_interval_size=CONFIDENCE)
    finally:
        np.random.set_state(outer)
    return next(iter(intervals.values()))[:, 0]


def estimate(scores, aggregate: str = "iqm") -> Estimate:
    """The ``aggregate`` ("iqm" or "mean") of runs' scores with its 95 % stratified-bootstrap interval."""
    if aggregate not in AGGREGATES:
        raise ValueError(f"aggregate {aggregate!r} is not one of {sorted(AGGREGATES)}")
    matrix = score_matrix(scores)
    function = AGGREGATES[aggregate]
    value = float(function(matrix))
    if matrix.shape[0] < 2:
        return Estimate(aggregate, value, float("nan"), float("nan"), matrix.shape[0])
    low, high = _intervals({"runs": matrix}, function)
    return Estimate(aggregate, value, float(low), float(high), matrix.shape[0])


def _improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) averaged over tasks: rliable's `metrics.probability_of_improvement` (each task's
    Mann-Whitney U over N_x N_y, ties counting one half) computed over all run pairs at once, so the
    bootstrap's 2,000 replicates take milliseconds, not seconds."""
    greater = (x[:, None, :] > y[None, :, :]).mean(axis=(0, 1))
    ties = (x[:, None, :] == y[None, :, :]).mean(axis=(0, 1))
    return float(np.mean(greater + 0.5 * ties))


def probability_of_improvement(scores_x, scores_y) -> Estimate:
    """P(X > Y) over runs (task by task, averaged) with its 95 % stratified-bootstrap interval."""
    x, y = score_matrix(scores_x), score_matrix(scores_y)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"X and Y must score the same tasks: {x.shape[1]} against {y.shape[1]}")
    runs = min(x.shape[0], y.shape[0])
    value = _improvement(x, y)
    if runs < 2:
        return Estimate("P(X > Y)", value, float("nan"), float("nan"), runs)
    low, high = _intervals({"pair": [x, y]}, _improvement)
    return Estimate("P(X > Y)", value, float(low), float(high), runs)


@dataclass(frozen=True)
class Comparison:
    """X against Y: each aggregate, P(X > Y), and whether a difference may be claimed."""
    x_name: str
    y_name: str
    x: Estimate
    y: Estimate
    improvement: Estimate
    min_seeds: int

    @property
    def enough_seeds(self) -> bool:
        return min(self.x.runs, self.y.runs) >= self.min_seeds

    @property
    def separated(self) -> bool:
        """The two 95 % intervals do not overlap."""
        return self.x.runs > 1 and self.y.runs > 1 and (self.x.low > self.y.high or self.y.low > self.x.high)

    @property
    def differ(self) -> bool:
        return self.enough_seeds and self.separated

    def verdict(self) -> str:
        """One sentence: which is above, a tie, or too few seeds to say."""
        above, below = (self.x_name, self.y_name) if self.x.value >= self.y.value else (self.y_name, self.x_name)
        if min(self.x.runs, self.y.runs) < 2:
            return f"{above} above {below} on one seed, an observation only: one run has no interval"
        if self.differ:
            return f"{above} above {below}: their intervals do not overlap"
        if self.separated:
            return (f"{above} above {below} on these runs, an observation only: their intervals do not overlap, "
                    f"but {min(self.x.runs, self.y.runs)} seeds are fewer than the {self.min_seeds} a claim needs")
        return f"no difference between {self.x_name} and {self.y_name} can be claimed: their intervals overlap"

    def text(self) -> str:
        p = self.improvement
        chance = f"P({self.x_name} > {self.y_name}) = {p.value:.2f}"
        if p.runs > 1:
            chance += f" [{p.low:.2f}, {p.high:.2f}]"
        return f"{self.verdict()} ({self.x_name} {self.x.text()}, {self.y_name} {self.y.text()}; {chance}; {TEST_NAME})"


def compare(x_name: str, scores_x, y_name: str, scores_y, aggregate: str = "iqm",
            min_seeds: int = MIN_SEEDS_HEADLINE) -> Comparison:
    """X against Y on the same tasks (see the module's rule for a claimed difference)."""
    return Comparison(x_name, y_name, estimate(scores_x, aggregate), estimate(scores_y, aggregate),
                      probability_of_improvement(scores_x, scores_y), min_seeds)
