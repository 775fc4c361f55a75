"""Vehicle model: parity with upstream f1tenth_gym and hand-checkable invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest

from megadagger.sim import VehicleParams, simulate_open_loop
from megadagger.sim.vehicle import accel_constraint, speed_steer_controller, steering_constraint
from tests.conftest import shared_path

P = VehicleParams()
PA = P.as_array()


def _reference(line: str, integ: str) -> np.ndarray:
    path = shared_path("reference", f"dynamics_public_{line}_{integ}.csv")
    return np.loadtxt(path, delimiter=",", comments="#")


def _yaw_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(np.angle(np.exp(1j * (a - b))))


@pytest.mark.parametrize("integ", ["rk4", "euler"])
def test_parity_with_upstream_v1_all_states_all_steps(integ: str) -> None:
    ref = _reference("v1", integ)
    assert ref.shape[0] == 900
    out = simulate_open_loop(ref[:, 2:4], integrator=integ)
    err = np.abs(out - ref[:, 4:11])
    err[:, 4] = _yaw_error(out[:, 4], ref[:, 8])
    assert err.max() < 1e-6, f"max error {err.max():.3g} at row {np.unravel_index(err.argmax(), err.shape)}"


@pytest.mark.parametrize("integ", ["rk4", "euler"])
def test_parity_with_upstream_main_xy_before_divergence(integ: str) -> None:
    ref = _reference("main", integ)
    out = simulate_open_loop(ref[:, 2:4], integrator=integ)
    err = np.hypot(out[:600, 0] - ref[:600, 4], out[:600, 1] - ref[:600, 5])
    assert err.max() < 0.02


def test_integrators_differ_as_upstream_reports() -> None:
    ref = _reference("v1", "rk4")
    rk4 = simulate_open_loop(ref[:600, 2:4], integrator="rk4")
    euler = simulate_open_loop(ref[:600, 2:4], integrator="euler")
    gap = math.hypot(*(rk4[-1, :2] - euler[-1, :2]))
    assert 0.5 < gap < 3.0  # the spec reports 1.3 m over 6 s


def test_straight_line_motion_stays_on_axis_and_speed_converges() -> None:
    cmds = np.tile([0.0, 3.0], (400, 1))
    out = simulate_open_loop(cmds, pose=(1.0, 2.0, 0.0))
    assert np.allclose(out[:, 1], 2.0, atol=1e-12)
    assert np.allclose(out[:, 4], 0.0, atol=1e-12)
    assert np.all(np.diff(out[:, 0]) >= 0)
    assert abs(out[-1, 3] - 3.0) < 1e-3


def test_straight_line_along_rotated_heading() -> None:
    yaw = 0.7
    out = simulate_open_loop(np.tile([0.0, 2.0], (200, 1)), pose=(0.0, 0.0, yaw))
    heading = math.atan2(out[-1, 1], out[-1, 0])
    assert abs(heading - yaw) < 1e-9


def test_first_speed_step_matches_hand_computation() -> None:
    # From rest, v <= 0 and e > 0: kp = 2 a_max / v_max; Euler: v1 = dt * kp * e.
    out = simulate_open_loop(np.array([[0.0, 2.0]]), integrator="euler")
    kp = 2.0 * P.a_max / P.v_max
    assert out[0, 3] == pytest.approx(0.01 * kp * 2.0, rel=1e-12)
    assert out[0, 0] == 0.0  # Euler uses the start speed (0) for the position


def test_steering_command_acts_two_steps_late() -> None:
    cmds = np.array([[0.3, 0.0]] * 5)
    out = simulate_open_loop(cmds, integrator="euler")
    assert out[0, 2] == 0.0 and out[1, 2] == 0.0
    assert out[2, 2] == pytest.approx(P.sv_max * 0.01)  # bang-bang at full rate
    assert out[3, 2] == pytest.approx(2 * P.sv_max * 0.01)


def test_steering_saturates_at_limit() -> None:
    # The limit is checked on the stage state (as upstream), so the angle may pass s_max by at
    # most one rate step (0.416 -> 0.432 here), then the rate is cut to zero and it stays there.
    out = simulate_open_loop(np.tile([1.0, 1.0], (100, 1)), integrator="euler")
    assert out[:, 2].max() <= P.s_max + P.sv_max * 0.01 + 1e-12
    first = int(np.argmax(out[:, 2] >= P.s_max))
    assert first > 0 and np.all(out[first:, 2] == out[first, 2])


def test_bang_bang_chatter_bounded_by_one_rate_step() -> None:
    out = simulate_open_loop(np.tile([0.1, 1.0], (300, 1)))
    assert np.abs(out[100:, 2] - 0.1).max() <= P.sv_max * 0.01 + 1e-12


@pytest.mark.parametrize(
    ("v", "v_cmd", "kp"),
    [
        (1.0, 2.0, 10 * P.a_max / P.v_max),
        (1.0, 0.5, 10 * P.a_max / -P.v_min),
        (1.0, 1.0, 10 * P.a_max / -P.v_min),  # e = 0 counts as braking branch (a = 0 anyway)
        (0.0, 1.0, 2 * P.a_max / P.v_max),  # exactly 0 uses the v <= 0 gains
        (0.0, -1.0, 2 * P.a_max / -P.v_min),
        (-1.0, 0.0, 2 * P.a_max / P.v_max),
        (-1.0, -2.0, 2 * P.a_max / -P.v_min),
    ],
)
def test_speed_controller_gains_at_sign_boundaries(v: float, v_cmd: float, kp: float) -> None:
    _, a = speed_steer_controller(v_cmd, 0.0, v, 0.0, PA)
    assert a == pytest.approx(kp * (v_cmd - v), rel=1e-12, abs=1e-15)


def test_steering_controller_deadband() -> None:
    assert speed_steer_controller(0.0, 0.5e-4, 0.0, 0.0, PA)[0] == 0.0
    assert speed_steer_controller(0.0, 2e-4, 0.0, 0.0, PA)[0] == P.sv_max
    assert speed_steer_controller(0.0, -2e-4, 0.0, 0.0, PA)[0] == -P.sv_max


def test_input_constraints() -> None:
    assert steering_constraint(P.s_max, 1.0, PA) == 0.0
    assert steering_constraint(P.s_max, -1.0, PA) == -1.0
    assert steering_constraint(0.0, 10.0, PA) == P.sv_max
    assert accel_constraint(10.0, 100.0, PA) == pytest.approx(P.a_max * P.v_switch / 10.0)
    assert accel_constraint(1.0, -100.0, PA) == -P.a_max
    assert accel_constraint(P.v_max, 1.0, PA) == 0.0
    assert accel_constraint(P.v_min, -1.0, PA) == 0.0


def test_reverse_driving_is_stable() -> None:
    out = simulate_open_loop(np.tile([0.3, -3.0], (600, 1)))
    assert np.isfinite(out).all()
    assert out[-1, 3] == pytest.approx(-3.0, abs=0.05)
    assert np.abs(out[:, 5]).max() < 20.0


def test_bad_inputs_raise_specific_errors() -> None:
    with pytest.raises(ValueError, match="shape"):
        simulate_open_loop(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="row 1"):
        simulate_open_loop(np.array([[0.0, 1.0], [np.nan, 1.0]]))
    with pytest.raises(ValueError, match="integrator"):
        simulate_open_loop(np.zeros((2, 2)), integrator="midpoint")
    with pytest.raises(ValueError, match="mass|m must"):
        VehicleParams(m=0.0)
    with pytest.raises(ValueError, match="finite"):
        VehicleParams(mu=float("nan"))


def test_params_override_changes_dynamics() -> None:
    cmds = np.tile([0.0, 5.0], (50, 1))
    a = simulate_open_loop(cmds)
    b = simulate_open_loop(cmds, params=VehicleParams(a_max=3.0))
    assert b[-1, 3] < a[-1, 3]
