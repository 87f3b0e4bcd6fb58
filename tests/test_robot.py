"""Robot model: differential-drive conversions, saturation, motor lag and free-motion kinematics.

The kinematic backend is checked against closed-form unicycle motion with the first-order
motor lag of :func:`epuck_sim.robot.motor_lag`: from rest, with a command ``c`` held for a
time ``T``, the integrated speed is ``c*T - c*tau*(1 - exp(-T/tau))``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from epuck_sim.robot import (
    EPUCK2,
    RobotSpec,
    action_to_body_velocity,
    body_to_wheel_speeds,
    clamp_body_velocity,
    command_wheel_speeds,
    motor_lag,
    saturate_wheel_speeds,
    wheel_to_body_velocity,
)
from epuck_sim.world import make_worlds

TAU = EPUCK2.motor_time_constant_s
V_MAX = EPUCK2.max_wheel_speed_mps
W_MAX = EPUCK2.max_angular_speed_radps
FREE_MOTION_TOL_M = 1e-6
"""Free motion (no contacts) of the kinematic backend is exact up to rounding; 1 micrometre."""
FREE_MOTION_TOL_RAD = 1e-6


def lagged_integral(command: float, duration_s: float) -> float:
    """Integral of a first-order lag from rest toward ``command`` over ``duration_s``."""
    return command * duration_s - command * TAU * (1.0 - math.exp(-duration_s / TAU))


def wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def test_derived_limits_hand_computed():
    assert EPUCK2.max_linear_speed_mps == pytest.approx(0.13, abs=1e-12)
    # 2 * 0.13 / 0.053 rad/s
    assert EPUCK2.max_angular_speed_radps == pytest.approx(4.905660377358491, abs=1e-12)
    assert EPUCK2.max_wheel_angular_speed_radps == pytest.approx(0.13 / 0.0205, abs=1e-12)
    EPUCK2.validate()


@pytest.mark.parametrize('field', ['body_radius_m', 'wheel_radius_m', 'max_wheel_speed_mps'])
@pytest.mark.parametrize('value', [0.0, -1.0, math.nan, math.inf])
def test_robot_spec_validate_rejects_non_positive(field, value):
    with pytest.raises(ValueError, match=field):
        RobotSpec(**{field: value}).validate()


def test_robot_spec_validate_rejects_wheels_outside_body():
    with pytest.raises(ValueError, match='wheels'):
        RobotSpec(wheel_separation_m=0.08).validate()


def test_wheel_body_round_trip_hand_computed():
    left, right = body_to_wheel_speeds(np.array(0.05), np.array(1.0))
    # half track 0.0265 m: 0.05 -/+ 0.0265
    assert left == pytest.approx(0.0235, abs=1e-12)
    assert right == pytest.approx(0.0765, abs=1e-12)
    linear, angular = wheel_to_body_velocity(left, right)
    assert linear == pytest.approx(0.05, abs=1e-12)
    assert angular == pytest.approx(1.0, abs=1e-12)


def test_action_to_body_velocity_scales_and_clips():
    linear, angular = action_to_body_velocity(np.array([[0.5, -0.25], [2.0, -3.0], [-7.0, 1.5]]))
    np.testing.assert_allclose(linear, [0.065, 0.13, -0.13], atol=1e-12)
    np.testing.assert_allclose(angular, [-0.25 * W_MAX, -W_MAX, W_MAX], atol=1e-12)


def test_saturation_hand_computed_case():
    # Action (1, 1): v = 0.13, w = 4.9057 -> wheels (0, 0.26), scaled by 2 -> (0, 0.13).
    wheels = command_wheel_speeds(np.array([1.0, 1.0]))
    np.testing.assert_allclose(wheels, [0.0, 0.13], atol=1e-12)
    linear, angular = clamp_body_velocity(np.array(0.13), np.array(W_MAX))
    assert linear == pytest.approx(0.065, abs=1e-12)
    assert angular == pytest.approx(0.5 * W_MAX, abs=1e-12)


def test_saturation_keeps_curvature_and_limit():
    rng = np.random.default_rng(7)
    linear = rng.uniform(-0.3, 0.3, 2000)
    angular = rng.uniform(-12.0, 12.0, 2000)
    left, right = body_to_wheel_speeds(linear, angular)
    sat_left, sat_right = saturate_wheel_speeds(left, right)
    assert np.max(np.abs(np.stack([sat_left, sat_right]))) <= V_MAX * (1.0 + 1e-12)
    sat_linear, sat_angular = wheel_to_body_velocity(sat_left, sat_right)
    # Same curvature: (v', w') is a non-negative multiple (<= 1) of (v, w), i.e. the cross product is 0.
    np.testing.assert_allclose(sat_linear * angular - sat_angular * linear, 0.0, atol=1e-12)
    scale = np.where(np.abs(linear) > 1e-9, sat_linear / np.where(np.abs(linear) > 1e-9, linear, 1.0), 1.0)
    assert np.all(scale > 0.0) and np.all(scale <= 1.0 + 1e-12)
    # Commands inside the limit are unchanged.
    inside = np.maximum(np.abs(left), np.abs(right)) <= V_MAX
    assert inside.any()
    np.testing.assert_array_equal(sat_left[inside], left[inside])
    np.testing.assert_array_equal(sat_right[inside], right[inside])
    # At least one wheel is exactly at the limit after saturating a command beyond it.
    outside = ~inside
    peak = np.maximum(np.abs(sat_left), np.abs(sat_right))[outside]
    np.testing.assert_allclose(peak, V_MAX, rtol=1e-12)


def test_command_wheel_speeds_never_exceed_limit_for_any_action():
    actions = np.random.default_rng(3).uniform(-5.0, 5.0, (5000, 2))
    wheels = command_wheel_speeds(actions)
    assert wheels.shape == (5000, 2)
    assert np.max(np.abs(wheels)) <= V_MAX * (1.0 + 1e-12)


def test_motor_lag_hand_computed():
    end, mean = motor_lag(np.array(0.0), np.array(1.0), 0.1)
    decay = math.exp(-0.1 / 0.03)
    assert end == pytest.approx(1.0 - decay, abs=1e-12)
    assert mean == pytest.approx(1.0 - 0.3 * (1.0 - decay), abs=1e-12)
    # Splitting the interval integrates the same distance (the lag is exact for any step).
    actual, total = np.array(0.0), 0.0
    for _ in range(10):
        actual, part = motor_lag(actual, np.array(1.0), 0.01)
        total += float(part) * 0.01
    assert total == pytest.approx(float(mean) * 0.1, abs=1e-12)
    assert actual == pytest.approx(end, abs=1e-12)


@pytest.fixture(params=[1, 4], ids=['substeps1', 'substeps4'])
def free_world(request):
    """A kinematic world with three robots far from each other and from the walls."""
    worlds = make_worlds('kinematic', 1, 3, 1.5, 0.1, substeps=request.param)
    yield worlds
    worlds.close()


STARTS = np.array([[[-0.5, -0.5, 0.3], [0.4, 0.4, 1.0], [0.4, -0.35, -2.0]]])


def drive(worlds, actions: np.ndarray, steps: int) -> np.ndarray:
    wheels = command_wheel_speeds(actions)
    poses = worlds.reset(STARTS)
    np.testing.assert_allclose(poses, STARTS, atol=1e-12)
    for _ in range(steps):
        poses = worlds.step(wheels)
    return poses[0]


def test_straight_line_with_motor_lag(free_world):
    poses = drive(free_world, np.array([[[0.5, 0.0], [0.0, 0.0], [-0.3, 0.0]]]), steps=20)
    duration = 2.0
    for index, fraction in ((0, 0.5), (2, -0.3)):
        x0, y0, yaw0 = STARTS[0, index]
        distance = lagged_integral(fraction * V_MAX, duration)
        assert poses[index, 0] == pytest.approx(x0 + distance * math.cos(yaw0), abs=FREE_MOTION_TOL_M)
        assert poses[index, 1] == pytest.approx(y0 + distance * math.sin(yaw0), abs=FREE_MOTION_TOL_M)
        assert wrap(poses[index, 2] - yaw0) == pytest.approx(0.0, abs=FREE_MOTION_TOL_RAD)
    # 0.5 * 0.13 m/s for 2 s minus the lag: 0.13 - 0.065 * 0.03 = 0.12805 m.
    assert lagged_integral(0.5 * V_MAX, duration) == pytest.approx(0.12805, abs=1e-9)
    # The idle robot did not move.
    np.testing.assert_allclose(poses[1], STARTS[0, 1], atol=FREE_MOTION_TOL_M)


def test_spin_in_place_with_motor_lag(free_world):
    poses = drive(free_world, np.array([[[0.0, 0.5], [0.0, -0.2], [0.0, 0.0]]]), steps=20)
    for index, fraction in ((0, 0.5), (1, -0.2)):
        x0, y0, yaw0 = STARTS[0, index]
        turned = lagged_integral(fraction * W_MAX, 2.0)
        assert poses[index, 0] == pytest.approx(x0, abs=FREE_MOTION_TOL_M)
        assert poses[index, 1] == pytest.approx(y0, abs=FREE_MOTION_TOL_M)
        assert wrap(poses[index, 2] - (yaw0 + turned)) == pytest.approx(0.0, abs=FREE_MOTION_TOL_RAD)


def test_arc_stays_on_circle(free_world):
    fraction_v, fraction_w = 0.4, 0.3
    wheels = command_wheel_speeds(np.array([[[fraction_v, fraction_w]] * 3]))
    assert np.max(np.abs(wheels)) < V_MAX  # unsaturated, so v/w is the commanded ratio
    linear, angular = fraction_v * V_MAX, fraction_w * W_MAX
    radius = linear / angular
    free_world.reset(STARTS)
    x0, y0, yaw0 = STARTS[0, 0]
    centre = np.array([x0 - radius * math.sin(yaw0), y0 + radius * math.cos(yaw0)])
    for step in range(1, 21):
        poses = free_world.step(wheels)[0]
        assert np.hypot(*(poses[0, :2] - centre)) == pytest.approx(radius, abs=FREE_MOTION_TOL_M)
        yaw = yaw0 + lagged_integral(angular, 0.1 * step)
        assert wrap(poses[0, 2] - yaw) == pytest.approx(0.0, abs=FREE_MOTION_TOL_RAD)
        expected = centre + radius * np.array([math.sin(yaw), -math.cos(yaw)])
        np.testing.assert_allclose(poses[0, :2], expected, atol=FREE_MOTION_TOL_M)


def test_saturated_arc_keeps_curvature_in_the_world(free_world):
    """Action (1, 0.8) saturates; the path must still be the circle of the commanded v/w."""
    action = np.array([[[1.0, 0.8]] * 3])
    linear, angular = action_to_body_velocity(action[0, 0])
    radius = float(linear / angular)  # 0.13 / 3.9245 = 0.03312 m
    assert radius == pytest.approx(0.13 / (0.8 * W_MAX), rel=1e-12)
    poses = drive(free_world, action, steps=15)
    x0, y0, yaw0 = STARTS[0, 0]
    centre = np.array([x0 - radius * math.sin(yaw0), y0 + radius * math.cos(yaw0)])
    assert np.hypot(*(poses[0, :2] - centre)) == pytest.approx(radius, abs=FREE_MOTION_TOL_M)
