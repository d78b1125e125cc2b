import numpy as np
import pytest

from racelab.control import to_action


def test_motor_is_proportional_to_the_speed_error_and_saturates():
    np.testing.assert_allclose(to_action(3.0, 0.0, 2.5, 0.35, gain=1.0), [0.5, 0.0])
    np.testing.assert_allclose(to_action(1.0, 0.0, 2.0, 0.35, gain=0.5), [-0.5, 0.0])
    assert to_action(10.0, 0.0, 0.0, 0.35)[0] == 1.0
    assert to_action(0.0, 0.0, 10.0, 0.35)[0] == -1.0


@pytest.mark.parametrize("steering, expected", [(0.175, 0.5), (-0.35, -1.0), (0.7, 1.0), (-2.0, -1.0)])
def test_steering_is_normalised_by_the_limit_and_clipped(steering, expected):
    assert to_action(1.0, steering, 1.0, 0.35)[1] == pytest.approx(expected)


def test_action_is_a_float32_pair():
    action = to_action(1.0, 0.1, 0.5, 0.35)
    assert action.shape == (2,) and action.dtype == np.float32
