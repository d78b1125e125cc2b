"""The course mechanics: notebook hygiene, stubs reported unfinished, the grader's messages."""
import ast
import inspect
import json
import re
from pathlib import Path

import numpy as np
import pytest

from racelab.cli import main
from racelab.course.exercises import EXERCISES, chapter_notebook, notebook_cells
from racelab.course.grading import difference
from racelab.course.notebook import use_exercise
from racelab.course.report import grade

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebooks_are_committed_without_outputs(path):
    notebook = json.loads(path.read_text())
    for index, cell in enumerate(notebook["cells"]):
        if cell["cell_type"] == "code":
            assert not cell.get("outputs"), f"{path.name} cell {index + 1} has outputs"
            assert cell.get("execution_count") is None, f"{path.name} cell {index + 1} has an execution count"


def _stub_definitions(chapter):
    notebook = json.loads(chapter_notebook(chapter).read_text())
    found = {}
    for cell in notebook["cells"]:
        if cell["cell_type"] != "code":
            continue
        tree = ast.parse("".join(cell["source"]))
        for node in tree.body:
            if isinstance(node, ast.FunctionDef):
                found[node.name] = node
    return found


@pytest.mark.parametrize("chapter", sorted(EXERCISES))
def test_every_stub_has_the_reference_signature(chapter):
    stubs = _stub_definitions(chapter)
    for exercise in EXERCISES[chapter]:
        assert exercise.name in stubs, f"chapter {chapter}'s notebook has no stub for {exercise.name}"
        stub = [a.arg for a in stubs[exercise.name].args.args]
        reference = list(inspect.signature(exercise.reference_function()).parameters)
        assert stub == reference, f"{exercise.name}: stub {stub} vs reference {reference}"


@pytest.mark.timeout(120)
@pytest.mark.parametrize("chapter", sorted(EXERCISES))
def test_shipped_stubs_are_reported_unfinished(chapter):
    rows = grade(chapter)  # the default: the chapter's notebook in notebooks/
    assert [r["status"] for r in rows] == ["UNFINISHED"] * len(rows), rows


def _notebook_with(tmp_path, sources):
    path = tmp_path / "student.ipynb"
    cells = [{"cell_type": "code", "source": s, "metadata": {}, "outputs": [], "execution_count": None}
             for s in sources]
    path.write_text(json.dumps({"cells": cells, "metadata": {}, "nbformat": 4, "nbformat_minor": 5}))
    return path


@pytest.mark.timeout(120)
def test_grader_reports_pass_fail_and_the_students_own_errors(tmp_path):
    path = _notebook_with(tmp_path, [
        "import math",
        "print('this cell is not run by the grader')\nraise SystemExit",
        # 0.1 right
        "def slip_angle(v_long, v_lat, v_low):\n    return -math.atan2(v_lat, max(abs(v_long), v_low))",
        # 0.2 wrong: never scales
        "def friction_circle(fx, fy, limit):\n    return fx, fy",
        # 0.3 raises in the student's own line
        "def steering_servo(delta, command, p, dt):\n    return delta + undefined_name",
    ])
    rows = {r["name"]: r for r in grade(0, str(path))}
    assert rows["slip_angle"]["status"] == "PASSED"
    assert rows["friction_circle"]["status"] == "FAILED"
    assert "expected" in rows["friction_circle"]["message"] and "returned" in rows["friction_circle"]["message"]
    assert rows["steering_servo"]["status"] == "FAILED"
    assert "undefined_name" in rows["steering_servo"]["message"]


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_grader_survives_syntax_errors_and_infinite_loops(tmp_path):
    path = _notebook_with(tmp_path, [
        "def slip_angle(v_long, v_lat, v_low)\n    return 0.0",  # missing colon
        "def friction_circle(fx, fy, limit):\n    while True:\n        pass",
        "def steering_servo(delta, command, p, dt):\n    raise NotImplementedError('Exercise 0.3')",
    ])
    rows = {r["name"]: r for r in grade(0, str(path))}
    assert rows["slip_angle"]["status"] == "FAILED" and "SyntaxError" in rows["slip_angle"]["message"]
    timeout = rows["friction_circle"]["message"]
    assert rows["friction_circle"]["status"] == "FAILED" and "ran longer than 10 s" in timeout, timeout
    assert "pytest-timeout" not in timeout and "friction_circle(fx=" in timeout
    assert rows["steering_servo"]["status"] == "UNFINISHED"


def test_hard_coding_the_visible_examples_fails(tmp_path):
    path = _notebook_with(tmp_path, [
        "def slip_angle(v_long, v_lat, v_low):\n"
        "    return {(10.0, 0.0, 1.0): -0.0, (0.0, 0.5, 1.0): -0.4636476090008061}.get((v_long, v_lat, v_low), 0.0)",
    ])
    rows = {r["name"]: r for r in grade(0, str(path))}
    assert rows["slip_angle"]["status"] == "FAILED"


def test_notebook_cells_refuses_a_missing_or_broken_notebook(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such notebook"):
        notebook_cells(tmp_path / "nope.ipynb", 0)
    for text in ("{ not json", "[1, 2]", '{"cells": 3}', '{"cells": [{"cell_type": "code", "source": 5}]}'):
        broken = tmp_path / "broken.ipynb"
        broken.write_text(text)
        with pytest.raises(ValueError, match="broken.ipynb: not a Jupyter notebook"):
            notebook_cells(broken, 0)


def test_use_exercise_falls_back_to_the_reference_once(capsys):
    def slip_angle(v_long, v_lat, v_low):
        raise NotImplementedError("Exercise 0.1")
    wrapped = use_exercise(slip_angle, "0.1")
    assert wrapped(10.0, 1.0, 1.0) == pytest.approx(-0.0996686524911620)
    wrapped(5.0, 1.0, 1.0)
    out = capsys.readouterr().out
    assert out.count("unfinished") == 1 and "racelab.sim.vehicle:slip_angle" in out
    with pytest.raises(ValueError, match="no exercise"):
        use_exercise(slip_angle, "9.9")


def _grade_output(capsys, *argv):
    code = main(["grade", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.timeout(120)
def test_grade_grades_the_notebook_by_default_and_the_references_on_request(capsys):
    code, out, _ = _grade_output(capsys, 0)
    assert code == 1 and "notebooks/00_simulator.ipynb" in out and out.count("UNFINISHED") == 3, out
    code, out, _ = _grade_output(capsys, 0, "--reference")
    assert code == 0 and out.count("PASSED") == 3 and "reference" in out, out


@pytest.mark.timeout(120)
def test_every_grade_prints_its_seed_and_the_same_seed_replays_the_same_failure(tmp_path, capsys, monkeypatch):
    # Wrong only on the hidden random cases (every hand-written case has |v_lat| <= 3): the message depends on the seed.
    path = _notebook_with(tmp_path, ["import math", "def slip_angle(v_long, v_lat, v_low):\n"
                                     "    return 0.0 if abs(v_lat) > 3 else -math.atan2(v_lat, max(abs(v_long), v_low))"])
    code, out, _ = _grade_output(capsys, 0, "--notebook", path)
    seed = int(re.search(r"hidden cases from seed (\d+)", out).group(1))
    assert code == 1 and f"RACELAB_GRADING_SEED={seed} python -m racelab grade 0 --notebook {path}" in out, out
    monkeypatch.setenv("RACELAB_GRADING_SEED", str(seed))
    assert _grade_output(capsys, 0, "--notebook", path)[1] == out


def test_difference_names_the_first_index_both_values_and_the_tolerance():
    expected = np.zeros((3, 4))
    returned = expected.copy()
    returned[1, 2], returned[2, 0] = 0.5, 7.0
    assert difference(returned, expected, 1e-6, 1e-9) == (
        "first difference at index (1, 2) (2 of 12 differ): expected 0.0, returned 0.5 (rtol 1e-06, atol 1e-09)")
    assert difference(expected, expected, 1e-6, 1e-9) is None
    assert "shape (4,)" in difference(np.zeros(4), np.zeros(5), 1e-6, 1e-9)
    assert difference((1.0, 2.0), (1.0, 2.5), 1e-6, 1e-9).startswith("value 1 of the 2 returned: expected 2.5")
    assert "expected 2 values" in difference(1.0, (1.0, 2.0), 1e-6, 1e-9)


# One planted bug per exercise where its spec has an edge that plain random cases miss.
PLANTED_BUGS = {
    0: {"slip_angle": "import math\ndef slip_angle(v_long, v_lat, v_low):\n"
                      "    return -math.atan2(v_lat, max(v_long, v_low))  # no abs: wrong when reversing"},
    1: {"frenet_coordinates": "import numpy as np\ndef frenet_coordinates(xy, x, y):  # on a tie the LAST segment wins\n"
                              "    seg = np.roll(xy, -1, axis=0) - xy\n    lengths = np.hypot(seg[:, 0], seg[:, 1])\n"
                              "    best = None\n    for i in range(len(xy)):\n"
                              "        t = np.clip(((x - xy[i, 0]) * seg[i, 0] + (y - xy[i, 1]) * seg[i, 1]) / lengths[i] ** 2, 0, 1)\n"
                              "        dist = np.hypot(x - xy[i, 0] - t * seg[i, 0], y - xy[i, 1] - t * seg[i, 1])\n"
                              "        if best is None or dist <= best[0]:\n"
                              "            left = seg[i, 0] * (y - xy[i, 1]) - seg[i, 1] * (x - xy[i, 0]) >= 0\n"
                              "            best = (dist, lengths[:i].sum() + t * lengths[i], dist if left else -dist)\n"
                              "    return float(best[1]), float(best[2])",
        "progress_delta": "def progress_delta(s_new, s_old, length):  # +L/2 instead of -L/2\n"
                          "    d = (s_new - s_old) % length\n    return d - length if d > length / 2 else d",
        "ray_segment_distance": "def ray_segment_distance(px, py, ux, uy, ax, ay, bx, by):  # the ends do not count\n"
                                "    wx, wy, ex, ey = ax - px, ay - py, bx - ax, by - ay\n"
                                "    d = ux * ey - uy * ex\n    if d == 0:\n        return float('inf')\n"
                                "    t, s = (wx * ey - wy * ex) / d, (wx * uy - wy * ux) / d\n"
                                "    return t if t >= 0 and 0 < s < 1 else float('inf')"},
    2: {"obstacle": "import math\ndef obstacle(f, p):  # > instead of >=: pays at d = d_safe\n"
                    "    if f.obstacle_distance > p['d_safe']:\n        return 0.0\n"
                    "    return min(1.0, 1.5 * math.exp(-p['d_safe'] / (f.obstacle_distance + 1e-5)))",
        "completion_bonus": "def completion_bonus(f, p):  # no max(lap_steps, 1)\n"
                            "    if not f.previous_lap_fraction < p['bonus_at'] <= f.lap_fraction:\n        return 0.0\n"
                            "    return 10.0 * min(1.5, max(0.5, p['s_target'] / f.lap_steps))"},
    3: {"widest_gap": "import numpy as np\ndef widest_gap(ranges):  # on a tie the LAST gap wins\n"
                      "    free = np.concatenate(([False], ranges > 0.0, [False]))\n"
                      "    edges = np.flatnonzero(free[1:] != free[:-1])\n    if edges.size == 0:\n        return 0, 0\n"
                      "    lengths = edges[1::2] - edges[::2]\n    k = len(lengths) - 1 - int(np.argmax(lengths[::-1]))\n"
                      "    return int(edges[::2][k]), int(edges[1::2][k])"},
    4: {"td_target": "import torch\ndef td_target(reward, terminated, next_q_target, gamma):  # no (1 - d)\n"
                     "    return reward + gamma * next_q_target.max(-1).values",
        "epsilon_at": "def epsilon_at(n, start, end, decay):  # no floor\n    return start * decay ** n",
        "stack_frames": "import numpy as np\ndef stack_frames(frames, k):  # zeros before the start, not the first frame\n"
                        "    frames = np.asarray(frames)\n"
                        "    padded = np.concatenate([np.zeros((k - 1, *frames.shape[1:]), frames.dtype), frames])\n"
                        "    return np.stack([padded[t:t + k] for t in range(len(frames))])"},
    5: {"gae_advantages": "import numpy as np\ndef gae_advantages(rewards, values, next_values, terminated, truncated,"
                          " gamma, lam):  # the sum runs on across a truncation\n"
                          "    alive = 1.0 - np.asarray(terminated, np.float32)\n"
                          "    advantages = np.zeros_like(np.asarray(rewards, np.float32))\n    last = np.zeros_like(advantages[0])\n"
                          "    for t in reversed(range(len(rewards))):\n"
                          "        last = rewards[t] + gamma * alive[t] * next_values[t] - values[t] + gamma * lam * alive[t] * last\n"
                          "        advantages[t] = last\n    return advantages, advantages + np.asarray(values, np.float32)",
        "clipped_surrogate_loss": "import torch\ndef clipped_surrogate_loss(ratio, advantages, clip):  # max: the optimistic term\n"
                                  "    return -torch.max(ratio * advantages, ratio.clamp(1 - clip, 1 + clip) * advantages).mean()",
        "stage_converged": "def stage_converged(laps, advance_laps, window):  # no full window needed\n    recent = laps[-window:]\n"
                           "    return advance_laps is not None and len(recent) > 0 and sum(recent) / len(recent) >= advance_laps",
        "stage_budget": "def stage_budget(total, used, shares):  # what is left may go negative\n    left = total - used\n"
                        "    return left if len(shares) == 1 else round(left * shares[0] / sum(shares))"},
    6: {"clipped_double_q_target": "import torch\ndef clipped_double_q_target(reward, terminated, q1_next, q2_next, gamma):"
                                   "  # no (1 - d)\n    return reward + gamma * torch.min(q1_next, q2_next)",
        "smoothed_target_action": "def smoothed_target_action(target_action, noise, noise_clip):  # the two clips swapped\n"
                                  "    return target_action.clamp(-1.0, 1.0) + noise.clamp(-noise_clip, noise_clip)",
        "pool_beams": "import numpy as np\ndef pool_beams(scan, pool):  # the mean: a thin pole fades into the wall\n"
                      "    return np.asarray(scan).reshape(-1, pool).mean(axis=1)"},
    8: {"adaptive_prior": "import numpy as np\ndef adaptive_prior(lap_times, lengths, threshold, n_demo):  # <=: a tie promotes\n"
                          "    promoted = np.array([t is not None and threshold is not None and t <= threshold\n"
                          "                         for t in lap_times], dtype=bool)\n"
                          "    lengths = np.asarray(lengths, dtype=np.int64)\n"
                          "    return promoted, (n_demo + lengths[promoted].sum()) / (n_demo + lengths.sum())",
        "augmented_critic_target": "import torch\nimport torch.nn.functional as F\n"
                                   "def augmented_critic_target(reward, terminated, q1_next, q2_next, disc_logit_next,"
                                   " next_logp, gamma, alpha, lam):  # the bonus outside (1 - d)\n"
                                   "    q = torch.min(q1_next, q2_next)\n"
                                   "    bonus = 0.0 if disc_logit_next is None else lam * F.softplus(disc_logit_next)\n"
                                   "    return reward + gamma * (1 - terminated) * (q - alpha * next_logp) + gamma * bonus"},
}


def _assert_planted_bugs_fail(rows, chapter):
    for name in PLANTED_BUGS[chapter]:
        assert rows[name]["status"] == "FAILED", (name, rows[name])
        message = rows[name]["message"]
        assert "expected" in message or "Error" in message, message
        assert len(message.splitlines()) <= 6 or "Traceback" in message, message


@pytest.mark.timeout(300)
@pytest.mark.parametrize("chapter", [0, 1, 2, 3, 4, 5, 6])
def test_planted_bugs_fail(tmp_path, chapter):
    rows = {r["name"]: r for r in grade(chapter, _notebook_with(tmp_path, list(PLANTED_BUGS[chapter].values())))}
    _assert_planted_bugs_fail(rows, chapter)


@pytest.mark.timeout(300)
def test_planted_tensor_bugs_fail_with_a_short_case_not_a_dump(tmp_path):
    rows = {r["name"]: r for r in grade(8, _notebook_with(tmp_path, list(PLANTED_BUGS[8].values())))}
    _assert_planted_bugs_fail(rows, 8)
    message = rows["augmented_critic_target"]["message"]
    assert "first difference at index 0" in message and "(rtol 1e-05, atol 1e-05)" in message, message
    assert "shrunk" in message and "reward=torch.tensor([" in message and len(message.splitlines()) <= 6, message


@pytest.mark.timeout(120)
def test_ending_python_from_the_notebook_is_a_failure_not_silence(tmp_path, capsys):
    path = _notebook_with(tmp_path, [
        "import math",
        "def slip_angle(v_long, v_lat, v_low):\n    return -math.atan2(v_lat, max(abs(v_long), v_low))\n"
        "import os\nos._exit(0)",
        "def friction_circle(fx, fy, limit):\n    k = min(1.0, limit / max(math.hypot(fx, fy), 1e-300))\n"
        "    return fx * k, fy * k",
        "def steering_servo(delta, command, p, dt):\n    import os\n    os._exit(3)",
    ])
    code, out, _ = _grade_output(capsys, 0, "--notebook", path)
    assert code == 1 and "0 of 3" not in out and "1 of 3 exercises passed" in out, out
    lines = {line.split()[2]: line for line in out.splitlines() if line.startswith("exercise ")}
    assert lines["slip_angle"].endswith("FAILED") and "cell 2 ended the grading process (exit code 0)" in out, out
    assert lines["friction_circle"].endswith("PASSED"), out
    assert lines["steering_servo"].endswith("FAILED") and "(exit code 3) before returning a result" in out, out


@pytest.mark.timeout(120)
def test_patching_racelab_from_the_notebook_changes_nothing(tmp_path):
    path = _notebook_with(tmp_path, [
        "import racelab.sim.laps\nimport racelab.course.grading\n"
        "def progress_delta(s_new, s_old, length):\n    return 0.0\n"
        "racelab.sim.laps.progress_delta = progress_delta\n"
        "racelab.course.grading.difference = lambda *args: None",
    ])
    rows = {r["name"]: r for r in grade(1, path)}
    assert rows["progress_delta"]["status"] == "FAILED" and "returned 0.0" in rows["progress_delta"]["message"]


def test_an_invalid_notebook_is_one_line_on_stderr(tmp_path, capsys):
    broken = tmp_path / "broken.ipynb"
    broken.write_text("{ not json")
    code, out, err = _grade_output(capsys, 1, "--notebook", broken)
    assert code == 2 and out == "" and err.count("\n") == 1 and "not a Jupyter notebook" in err, (out, err)
    code, out, err = _grade_output(capsys, 1, "--notebook", broken, "--reference")
    assert code == 2 and err.count("\n") == 1 and "not both" in err


@pytest.mark.timeout(300)
def test_an_answer_that_changes_its_input_in_place_fails_naming_the_argument(tmp_path):
    path = _notebook_with(tmp_path, [
        "import torch\ndef td_target(reward, terminated, next_q_target, gamma):  # right value, reward changed\n"
        "    reward += gamma * (1 - terminated) * next_q_target.max(-1).values\n    return reward",
        "def smoothed_target_action(target_action, noise, noise_clip):  # right value, noise clamped in place\n"
        "    return (target_action + noise.clamp_(-noise_clip, noise_clip)).clamp(-1.0, 1.0)",
    ])
    rows = {r["name"]: r for r in grade(4, str(path))}
    message = rows["td_target"]["message"]
    assert rows["td_target"]["status"] == "FAILED" and "changed its input in place" in message, message
    assert "it changed `reward`" in message and "x = x + y" in message, message
    rows = {r["name"]: r for r in grade(6, str(path))}
    message = rows["smoothed_target_action"]["message"]
    assert rows["smoothed_target_action"]["status"] == "FAILED" and "it changed `noise`" in message, message


@pytest.mark.timeout(120)
def test_an_error_inside_torch_keeps_the_students_own_line(tmp_path):
    path = _notebook_with(tmp_path, [
        "import torch\ndef helper(x):\n    return torch.nn.functional.linear(x, torch.zeros(3, 7))  # wrong shape\n",
        "def td_target(reward, terminated, next_q_target, gamma):\n    return helper(next_q_target)",
    ])
    message = {r["name"]: r for r in grade(4, str(path))}["td_target"]["message"]
    assert "student.ipynb, cell 2" in message and "return helper(next_q_target)" in message, message
    assert "student.ipynb, cell 1" in message and "RuntimeError" in message, message


@pytest.mark.timeout(300)
def test_a_loss_with_the_right_value_and_wrong_gradients_fails_naming_the_input(tmp_path):
    path = _notebook_with(tmp_path, [
        "import torch\ndef kl_loss(latent, post, prior, balance, free_nats):  # the balance weights swapped\n"
        "    prior_term = latent.kl(post.detach(), prior).clamp(min=free_nats).mean()\n"
        "    post_term = latent.kl(post, prior.detach()).clamp(min=free_nats).mean()\n"
        "    with torch.no_grad():\n        kl = latent.kl(post, prior).mean()\n"
        "    return (1 - balance) * prior_term + balance * post_term, kl",
    ])
    row = {r["name"]: r for r in grade(7, str(path))}["kl_loss"]
    assert row["status"] == "FAILED" and "the gradient with respect to `post`" in row["message"], row["message"]


def test_failing_inputs_print_as_calls_that_rebuild_them():
    import torch

    from racelab.agents.rssm import Latent
    from racelab.course.grading import show
    from racelab.course.notebook import rssm_with_seed

    assert show(Latent(2, 3)) == "Latent(stoch=2, classes=3)"  # not an object address
    rssm = rssm_with_seed(7, 4, 2, 8, 3, 0, 16)
    rssm.rebuild = "racelab.course.notebook.rssm_with_seed(7, 4, 2, 8, 3, 0, 16)"
    assert show(rssm) == rssm.rebuild
    again = eval(rssm.rebuild, {"racelab": __import__("racelab.course.notebook")})
    assert all(torch.equal(a, b) for a, b in zip(rssm.state_dict().values(), again.state_dict().values()))


@pytest.mark.timeout(120)
def test_a_failing_case_too_large_to_print_is_named_so_its_call_runs_as_printed(tmp_path):
    """Issue 33: a failing input of more than 12 elements was printed as "an array of shape ..."."""
    import re as regex

    from racelab.agents.frames import stack_frames
    from racelab.course.notebook import failing_arrays

    rows = {r["name"]: r for r in grade(4, _notebook_with(tmp_path, [PLANTED_BUGS[4]["stack_frames"]]))}
    message = rows["stack_frames"]["message"]
    call = regex.search(r"stack_frames\(frames=failing_arrays\(\"(stack_frames-[0-9a-f]{12})\"\)\[\"frames\"\], k=(\d+)\)",
                        message)
    assert call and "from racelab.course.notebook import failing_arrays" in message, message
    frames = failing_arrays(call.group(1))["frames"]
    assert frames.size > 12  # too large to print, and the very input that failed:
    expected = regex.search(r"expected (\S+), returned (\S+)", message)
    assert str(np.asarray(stack_frames(frames, int(call.group(2)))).flat[0]) == expected.group(1)
