"""Ctrl-C stops training at the next env step, wherever the signal lands (inside pymunk's collision
callbacks an exception would be lost), exits non-zero in one line, and `train --resume` continues the run
from its last resume checkpoint to the end (racelab.agents.common.Interruption)."""
import json
import signal
import subprocess
import sys
import time

import pytest

from racelab.paths import REPO_DIR


def start(out, algorithm="sac", *extra):
    command = [sys.executable, "-m", "racelab", "train", algorithm, "--track", "silverstone1967", "--steps", "4000",
               "--seed", "0", "--out", str(out), "--hidden", "8", "8", "--checkpoint-every", "200", *extra]
    return subprocess.Popen(command, cwd=REPO_DIR, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.timeout(300)
@pytest.mark.parametrize("algorithm, extra", [("sac", ("--batch", "8", "--learning-starts", "100")),
                                              ("ppo", ("--rollout-steps", "64", "--minibatch-size", "16"))])
@pytest.mark.slow
def test_ctrl_c_stops_training_in_one_line_and_the_run_resumes_to_its_end(tmp_path, algorithm, extra):
    out = tmp_path / "run"
    process = start(out, algorithm, *extra)
    resume = out / "in_progress" / "resume.pt"
    deadline = time.time() + 200
    while not resume.exists() and process.poll() is None and time.time() < deadline:
        time.sleep(0.2)
    assert resume.exists(), process.communicate()[1]
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=60)
    errors = [line for line in err.replace("\r", "\n").splitlines() if "error:" in line]
    assert process.returncode == 2 and len(errors) == 1 and "error: interrupted at env step" in errors[0], err
    assert "Traceback" not in err and resume.exists() and not (out / "model.json").exists()
    resumed = subprocess.run([sys.executable, "-m", "racelab", "train", "--resume", str(out)], cwd=REPO_DIR,
                             capture_output=True, text=True, timeout=240)
    assert resumed.returncode == 0, resumed.stderr
    assert json.loads((out / "model.json").read_text())["steps"] == 4000
