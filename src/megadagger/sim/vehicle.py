"""The F1TENTH single-track vehicle model, its low-level controllers and integrators.

State vector (7,): ``[x, y, delta, v, yaw, yaw_rate, beta]`` — CoG position (m), steering angle
(rad), speed (m/s), yaw (rad), yaw rate (rad/s), slip angle at the CoG (rad).

Semantics follow f1tenth_gym v1.0.0 (see ``docs/simulator.md``):

* dynamic single-track model for ``v >= 0.5`` m/s, the kinematic model with CoG slip below it
  (every reverse speed included, which keeps reversing stable — upstream ``main`` diverges there);
* steering-rate and acceleration constraints re-evaluated at every derivative evaluation;
* bang-bang steering controller and 4-gain proportional speed controller, evaluated once per step
  from the step-start state and held during the step (zero-order hold);
* a steering command passes through a 2-slot FIFO: issued at step k, it acts at step k+2;
* classic RK4 (every stage re-evaluates constraints and the branch) or explicit Euler;
* yaw wrapped to ``[0, 2π)`` after every step.

All kernels are numba ``njit`` functions on a flat float64 parameter vector (see
:meth:`VehicleParams.as_array`) so that the batched world can call them without Python overhead.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numba as nb
import numpy as np

from megadagger.car import CAR_LENGTH, CAR_WIDTH

__all__ = [
    "INTEGRATORS",
    "STATE_DIM",
    "VehicleParams",
    "integrator_code",
    "simulate_open_loop",
]

STATE_DIM = 7
INTEGRATORS = {"rk4": 0, "euler": 1}
G = 9.81
KINEMATIC_SWITCH_SPEED = 0.5  # m/s: below it the kinematic branch applies

# indices into the flat parameter vector
P_MU, P_CSF, P_CSR, P_LF, P_LR, P_H, P_M, P_I = 0, 1, 2, 3, 4, 5, 6, 7
P_SMIN, P_SMAX, P_SVMIN, P_SVMAX, P_VSW, P_AMAX, P_VMIN, P_VMAX = 8, 9, 10, 11, 12, 13, 14, 15
P_WIDTH, P_LENGTH = 16, 17


@dataclass(frozen=True)
class VehicleParams:
    """Vehicle parameters, defaults = f1tenth_gym's (both upstream lines).

    Units: ``mu`` friction coefficient (-), ``C_Sf``/``C_Sr`` cornering stiffness (1/rad),
    ``lf``/``lr`` CoG to front/rear axle (m), ``h`` CoG height (m), ``m`` mass (kg), ``I`` yaw
    inertia (kg m²), ``s_min``/``s_max`` steering limits (rad), ``sv_min``/``sv_max`` steering
    rate limits (rad/s), ``v_switch`` speed above which acceleration is power-limited (m/s),
    ``a_max`` (m/s²), ``v_min``/``v_max`` (m/s), ``width``/``length`` of the body (m).
    """

    mu: float = 1.0489
    C_Sf: float = 4.718
    C_Sr: float = 5.4562
    lf: float = 0.15875
    lr: float = 0.17145
    h: float = 0.074
    m: float = 3.74
    I: float = 0.04712  # noqa: E741 - the standard symbol for yaw inertia
    s_min: float = -0.4189
    s_max: float = 0.4189
    sv_min: float = -3.2
    sv_max: float = 3.2
    v_switch: float = 7.319
    a_max: float = 9.51
    v_min: float = -5.0
    v_max: float = 20.0
    width: float = CAR_WIDTH  # m (megadagger.car)
    length: float = CAR_LENGTH  # m

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value):
                raise ValueError(f"VehicleParams.{f.name} must be finite, got {value!r}")
        for name in ("m", "I", "width", "length", "a_max", "sv_max", "v_max"):
            if getattr(self, name) <= 0:
                raise ValueError(f"VehicleParams.{name} must be positive, got {getattr(self, name)!r}")
        if self.lf + self.lr <= 0:
            raise ValueError("VehicleParams.lf + lr (wheelbase) must be positive")
        if not (self.s_min < self.s_max and self.sv_min < self.sv_max and self.v_min < 0 < self.v_max):
            raise ValueError("VehicleParams limits must satisfy s_min < s_max, sv_min < sv_max, v_min < 0 < v_max")

    @property
    def wheelbase(self) -> float:
        """lf + lr in metres."""
        return self.lf + self.lr

    def as_array(self) -> np.ndarray:
        """Flat float64 vector in field order, the form the numba kernels take."""
        return np.array([getattr(self, f.name) for f in fields(self)], dtype=np.float64)

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def integrator_code(name: str) -> int:
    """Map ``"rk4"``/``"euler"`` to the kernel's integer code."""
    try:
        return INTEGRATORS[name.lower()]
    except (KeyError, AttributeError):
        raise ValueError(f"integrator must be one of {sorted(INTEGRATORS)}, got {name!r}") from None


# ---------------------------------------------------------------------------------------------
# numba kernels
# ---------------------------------------------------------------------------------------------
@nb.njit(cache=True, inline="always")
def steering_constraint(delta: float, v_d: float, p: np.ndarray) -> float:
    """Steering-rate input after the angle and rate limits."""
    if (delta <= p[P_SMIN] and v_d <= 0.0) or (delta >= p[P_SMAX] and v_d >= 0.0):
        return 0.0
    if v_d <= p[P_SVMIN]:
        return p[P_SVMIN]
    if v_d >= p[P_SVMAX]:
        return p[P_SVMAX]
    return v_d


@nb.njit(cache=True, inline="always")
def accel_constraint(v: float, a: float, p: np.ndarray) -> float:
    """Acceleration input after the power (above v_switch), acceleration and speed limits."""
    if v > p[P_VSW]:
        pos_limit = p[P_AMAX] * p[P_VSW] / v
    else:
        pos_limit = p[P_AMAX]
    if (v <= p[P_VMIN] and a <= 0.0) or (v >= p[P_VMAX] and a >= 0.0):
        return 0.0
    if a <= -p[P_AMAX]:
        return -p[P_AMAX]
    if a >= pos_limit:
        return pos_limit
    return a


@nb.njit(cache=True)
def vehicle_derivative(x: np.ndarray, sv_in: float, a_in: float, p: np.ndarray, out: np.ndarray) -> None:
    """Time derivative of the state ``x`` (7,) under inputs (steering rate, acceleration) into ``out``."""
    sv = steering_constraint(x[2], sv_in, p)
    a = accel_constraint(x[3], a_in, p)
    mu, csf, csr, lf, lr, h, m, inertia = p[P_MU], p[P_CSF], p[P_CSR], p[P_LF], p[P_LR], p[P_H], p[P_M], p[P_I]
    lwb = lf + lr
    delta, v, yaw, r, beta = x[2], x[3], x[4], x[5], x[6]
    if v < KINEMATIC_SWITCH_SPEED:
        tan_d = math.tan(delta)
        cos_d = math.cos(delta)
        b = math.atan(tan_d * lr / lwb)
        d_beta = (lr * sv) / (lwb * cos_d * cos_d * (1.0 + (tan_d * lr / lwb) ** 2))
        out[0] = v * math.cos(b + yaw)
        out[1] = v * math.sin(b + yaw)
        out[2] = sv
        out[3] = a
        out[4] = v * math.cos(b) * tan_d / lwb
        out[5] = (1.0 / lwb) * (
            a * math.cos(beta) * tan_d
            - v * math.sin(beta) * tan_d * d_beta
            + v * math.cos(beta) * sv / (cos_d * cos_d)
        )
        out[6] = d_beta
    else:
        ff = G * lr - a * h
        fr = G * lf + a * h
        out[0] = v * math.cos(beta + yaw)
        out[1] = v * math.sin(beta + yaw)
        out[2] = sv
        out[3] = a
        out[4] = r
        out[5] = (
            -mu * m / (v * inertia * lwb) * (lf * lf * csf * ff + lr * lr * csr * fr) * r
            + mu * m / (inertia * lwb) * (lr * csr * fr - lf * csf * ff) * beta
            + mu * m / (inertia * lwb) * lf * csf * ff * delta
        )
        out[6] = (
            (mu / (v * v * lwb) * (csr * fr * lr - csf * ff * lf) - 1.0) * r
            - mu / (v * lwb) * (csr * fr + csf * ff) * beta
            + mu / (v * lwb) * (csf * ff) * delta
        )


@nb.njit(cache=True, inline="always")
def speed_steer_controller(v_cmd: float, delta_cmd: float, v: float, delta: float, p: np.ndarray) -> tuple[float, float]:
    """Low-level controllers: returns (steering rate, acceleration) for the target angle and speed."""
    e_delta = delta_cmd - delta
    if abs(e_delta) > 1e-4:
        sv = p[P_SVMAX] if e_delta > 0.0 else -p[P_SVMAX]
    else:
        sv = 0.0
    e_v = v_cmd - v
    if v > 0.0:
        kp = 10.0 * p[P_AMAX] / p[P_VMAX] if e_v > 0.0 else 10.0 * p[P_AMAX] / (-p[P_VMIN])
    else:
        kp = 2.0 * p[P_AMAX] / p[P_VMAX] if e_v > 0.0 else 2.0 * p[P_AMAX] / (-p[P_VMIN])
    return sv, kp * e_v


@nb.njit(cache=True)
def integrate(x: np.ndarray, sv: float, a: float, p: np.ndarray, dt: float, integrator: int, work: np.ndarray) -> None:
    """Advance ``x`` (7,) in place by one step of ``dt`` with held inputs. ``work``: (5, 7) scratch."""
    k1, k2, k3, k4, tmp = work[0], work[1], work[2], work[3], work[4]
    if integrator == 1:  # Euler
        vehicle_derivative(x, sv, a, p, k1)
        for i in range(STATE_DIM):
            x[i] = x[i] + dt * k1[i]
    else:  # classic RK4
        vehicle_derivative(x, sv, a, p, k1)
        for i in range(STATE_DIM):
            tmp[i] = x[i] + dt * (k1[i] / 2.0)
        vehicle_derivative(tmp, sv, a, p, k2)
        for i in range(STATE_DIM):
            tmp[i] = x[i] + dt * (k2[i] / 2.0)
        vehicle_derivative(tmp, sv, a, p, k3)
        for i in range(STATE_DIM):
            tmp[i] = x[i] + dt * k3[i]
        vehicle_derivative(tmp, sv, a, p, k4)
        for i in range(STATE_DIM):
            x[i] = x[i] + dt * (1.0 / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    x[4] = x[4] % (2.0 * math.pi)


@nb.njit(cache=True)
def vehicle_step(
    x: np.ndarray,
    steer_buf: np.ndarray,
    buf_len: np.ndarray,
    k: int,
    steer_cmd: float,
    speed_cmd: float,
    p: np.ndarray,
    dt: float,
    integrator: int,
    work: np.ndarray,
) -> None:
    """One simulator step of one car: delay FIFO, controllers, integration (all in place).

    ``steer_buf`` (2,) holds queued steering commands (oldest at index 0); ``buf_len[k]`` how many
    are queued (0..2). While fewer than 2 are queued the applied target is 0.
    """
    n = buf_len[k]
    if n < 2:
        applied = 0.0
        steer_buf[n] = steer_cmd
        buf_len[k] = n + 1
    else:
        applied = steer_buf[0]
        steer_buf[0] = steer_buf[1]
        steer_buf[1] = steer_cmd
    sv, a = speed_steer_controller(speed_cmd, applied, x[3], x[2], p)
    integrate(x, sv, a, p, dt, integrator, work)


@nb.njit(cache=True)
def _open_loop_kernel(commands: np.ndarray, x0: np.ndarray, p: np.ndarray, dt: float, integrator: int) -> np.ndarray:
    n = commands.shape[0]
    out = np.empty((n, STATE_DIM))
    x = x0.copy()
    buf = np.zeros(2)
    buf_len = np.zeros(1, dtype=np.int64)
    work = np.empty((5, STATE_DIM))
    for i in range(n):
        vehicle_step(x, buf, buf_len, 0, commands[i, 0], commands[i, 1], p, dt, integrator, work)
        out[i] = x
    return out


def simulate_open_loop(
    commands: np.ndarray,
    *,
    integrator: str = "rk4",
    dt: float = 0.01,
    params: VehicleParams | None = None,
    pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """Drive one car open loop.

    Args:
        commands: (N, 2) ``[steer_cmd (rad), speed_cmd (m/s)]`` per step.
        integrator: ``"rk4"`` or ``"euler"``.
        dt: step in seconds.
        params: vehicle parameters (defaults if ``None``).
        pose: start ``(x, y, yaw)``; the car starts at rest with an empty steering FIFO.

    Returns:
        (N, 7) states ``[x, y, delta, v, yaw, yaw_rate, beta]`` after each step.
    """
    cmds = np.asarray(commands, dtype=np.float64)
    if cmds.ndim != 2 or cmds.shape[1] != 2:
        raise ValueError(f"commands must have shape (N, 2) [steer, speed], got {cmds.shape}")
    if not np.isfinite(cmds).all():
        bad = int(np.argwhere(~np.isfinite(cmds))[0, 0])
        raise ValueError(f"commands must be finite; row {bad} is {cmds[bad].tolist()}")
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number, got {dt!r}")
    pose_arr = np.asarray(pose, dtype=np.float64)
    if pose_arr.shape != (3,) or not np.isfinite(pose_arr).all():
        raise ValueError(f"pose must be three finite numbers (x, y, yaw), got {pose!r}")
    p = (params or VehicleParams()).as_array()
    x0 = np.array([pose_arr[0], pose_arr[1], 0.0, 0.0, pose_arr[2], 0.0, 0.0])
    return _open_loop_kernel(cmds, x0, p, float(dt), integrator_code(integrator))
