import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from racelab.control import CONTROLLERS, MPC, FollowTheGap, PurePursuit, make_controller

REPO = Path(__file__).resolve().parents[2]


def test_table_names_the_three_controllers():
    assert CONTROLLERS == {"ftg": FollowTheGap, "pure_pursuit": PurePursuit, "mpc": MPC}


def test_make_controller_builds_by_name(lines):
    line = lines["ellipse"]["racing_line"]
    assert isinstance(make_controller("ftg", np.linspace(-2, 2, 21), max_range=10.0), FollowTheGap)
    assert isinstance(make_controller("pure_pursuit", line_xy=line.xy, speeds=line.vx), PurePursuit)
    assert isinstance(make_controller("mpc", line, horizon=10), MPC)


def test_unknown_controller_lists_the_valid_names():
    with pytest.raises(ValueError, match="unknown controller 'lqr'") as error:
        make_controller("lqr")
    for name in CONTROLLERS:
        assert name in str(error.value)


def test_controllers_do_not_import_torch():
    code = "import sys, racelab.control; sys.exit('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], cwd=REPO).returncode == 0
