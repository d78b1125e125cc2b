"""Model predictive control: a linear time-varying MPC on the kinematic bicycle model.

Paper 000 collects its (deliberately imperfect) demonstrations with "a simple MPC policy
based on a kinematic bicycle model" that tracks a reference trajectory. This is one.

**Model.** State z = (x, y, yaw, v) with (x, y) the rear-axle point, input u = (a, delta):

    x' = v cos(yaw),   y' = v sin(yaw),   yaw' = v tan(delta) / L,   v' = a,

discretised with one explicit Euler step of dt: z_{k+1} = f(z_k, u_k)
(`kinematic_bicycle_step`, also the plant of the tests).

**Reference.** From the nearest point of the line (progress s_0) and the car's speed v_0,
N further points: s_{k+1} = s_k + v_k dt, with v_{k+1} the line's speed at s_{k+1},
clipped to what the car can reach in one step (v_k + a_min dt ... v_k + a_max dt), so the
reference starts where the car is and never runs away from it. Each reference point
carries a state zr_k = (x, y, yaw, v) and an input ur_k = ((v_{k+1} - v_k) / dt,
atan(L kappa(s_k))), the steering that drives the line's curvature.

**Linearisation** along the reference: z_{k+1} ~= A_k z_k + B_k u_k + c_k with
A_k = df/dz, B_k = df/du at (zr_k, ur_k) and c_k = f(zr_k, ur_k) - A_k zr_k - B_k ur_k:

    A_k = I + dt [[0, 0, -v sin(yaw), cos(yaw)],      B_k = dt [[0, 0],
                  [0, 0,  v cos(yaw), sin(yaw)],                [0, 0],
                  [0, 0,  0,          tan(delta)/L],            [0, v / (L cos^2(delta))],
                  [0, 0,  0,          0]]                       [1, 0]]

**QP** over w = (z_0 ... z_N, u_0 ... u_{N-1}), in OSQP's form
minimise 1/2 w^T P w + q^T w subject to l <= C w <= h:

    cost  = 1/2 sum_{k=1..N} |z_k - zr_k|^2_Q  (Q x `terminal` at k = N)
          + 1/2 sum_k |u_k - ur_k|^2_R + 1/2 sum_k |u_k - u_{k-1}|^2_Rd   (u_{-1} = last command)
    C w:  z_0                            = current state
          A_k z_k + B_k u_k - z_{k+1}    = -c_k
          (a_min, -delta_max) <= u_k     <= (a_max, delta_max)
          v_k                            <= v_max    (relaxed to what hard braking reaches from v_0)
          |delta_k - delta_{k-1}|        <= delta_dot_max dt   (delta_{-1} = current steering)

P and the sparsity of C never change, so the problem is set up once; each step updates
q (references), l and h (state, -c_k, steering) and the values of the A_k, B_k entries of
C, and OSQP warm-starts from the previous solution. The command is the first step of the
plan: (target speed v_1, steering delta_0), the convention of every racelab controller.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sparse

from racelab.sim.path import ClosedPath, wrap_angle

NX, NU = 4, 2  # state (x, y, yaw, v), input (a, delta)
YAW, SPEED = 2, 3
ACCEL, STEER = 0, 1


def kinematic_bicycle_step(state, a, delta, wheelbase: float, dt: float) -> np.ndarray:
    """One Euler step of the kinematic bicycle; state (..., 4) = (x, y, yaw, v), inputs broadcast."""
    x, y, yaw, v = np.moveaxis(np.asarray(state, dtype=np.float64), -1, 0)
    return np.stack([x + dt * v * np.cos(yaw),
                     y + dt * v * np.sin(yaw),
                     yaw + dt * v * np.tan(delta) / wheelbase,
                     v + dt * a], axis=-1)


def linearise(state: np.ndarray, a: np.ndarray, delta: np.ndarray, wheelbase: float, dt: float):
    """(A (k, 4, 4), B (k, 4, 2), c (k, 4)) of the Euler step linearised at k points (state (k, 4), inputs (k,))."""
    yaw, v = state[:, YAW], state[:, SPEED]
    count = len(state)
    A = np.tile(np.eye(NX), (count, 1, 1))
    A[:, 0, YAW] = -dt * v * np.sin(yaw)
    A[:, 0, SPEED] = dt * np.cos(yaw)
    A[:, 1, YAW] = dt * v * np.cos(yaw)
    A[:, 1, SPEED] = dt * np.sin(yaw)
    A[:, YAW, SPEED] = dt * np.tan(delta) / wheelbase
    B = np.zeros((count, NX, NU))
    B[:, YAW, STEER] = dt * v / (wheelbase * np.cos(delta) ** 2)
    B[:, SPEED, ACCEL] = dt
    inputs = np.stack([a, delta], axis=-1)
    c = (kinematic_bicycle_step(state, a, delta, wheelbase, dt)
         - np.einsum("kij,kj->ki", A, state) - np.einsum("kij,kj->ki", B, inputs))
    return A, B, c


@dataclass(frozen=True)
class MPCWeights:
    """Diagonal weights of the MPC cost (see the module docstring)."""

    position: float = 10.0    # Q on x and y, per m^2
    yaw: float = 2.0          # Q on yaw, per rad^2
    speed: float = 1.0        # Q on v, per (m/s)^2
    terminal: float = 3.0     # the last state's Q is this many times Q
    accel: float = 0.01       # R on a - a_ref
    steer: float = 1.0        # R on delta - delta_ref
    accel_rate: float = 0.01  # Rd on a_k - a_{k-1}
    steer_rate: float = 20.0  # Rd on delta_k - delta_{k-1}


def _line_curvature(path: ClosedPath, psi: np.ndarray) -> np.ndarray:
    """Curvature d(psi)/ds of a closed line by central differences (works for any line with a heading)."""
    turn = wrap_angle(np.roll(psi, -1) - np.roll(psi, 1))
    return turn / (path.segment_length + np.roll(path.segment_length, 1))


class MPC:
    """Track a line (anything with `xy`, `psi`, `vx`, e.g. a RacingLine) with a kinematic-bicycle MPC.

    `.action(x, y, yaw, speed, steering) -> (target_speed, steering)`; (x, y) is the
    rear-axle point and `steering` the current steering angle (for the rate limit).
    Defaults suit the F1TENTH car (paper 001 Table 3.4; steering rate 3.2 rad/s as in
    f1tenth_gym) at the 25 Hz control rate of paper 000.
    """

    def __init__(self, line, wheelbase: float = 0.33, max_steer: float = 0.35, max_steer_rate: float = 3.2,
                 a_min: float = -6.0, a_max: float = 4.0, v_max: float = 8.0, horizon: int = 15,
                 dt: float = 0.04, weights: MPCWeights = MPCWeights()):
        self.path = ClosedPath(line.xy)
        psi = np.asarray(line.psi, dtype=np.float64)
        self._line_heading = np.column_stack([np.cos(psi), np.sin(psi)])  # interpolates across the +-pi seam
        self._line_speed = np.asarray(line.vx, dtype=np.float64)
        self._line_curvature = _line_curvature(self.path, psi)
        self.wheelbase, self.max_steer, self.max_steer_rate = float(wheelbase), float(max_steer), float(max_steer_rate)
        self.a_min, self.a_max, self.v_max = float(a_min), float(a_max), float(v_max)
        self.horizon, self.dt = int(horizon), float(dt)
        self.weights = weights
        self._build_problem()
        self.reset()

    # -- the QP, built once ------------------------------------------------------------

    def _state_index(self, k: int, i: int) -> int:
        return NX * k + i

    def _input_index(self, k: int, j: int) -> int:
        return NX * (self.horizon + 1) + NU * k + j

    def _build_problem(self) -> None:
        N, w = self.horizon, self.weights
        n_vars = NX * (N + 1) + NU * N
        Q = np.array([w.position, w.position, w.yaw, w.speed])
        self._Q = np.vstack([np.zeros(NX)] + [Q] * (N - 1) + [w.terminal * Q])  # row k weighs z_k
        self._R = np.array([w.accel, w.steer])
        self._Rd = np.array([w.accel_rate, w.steer_rate])
        # Input cost: R on each u_k plus Rd on the differences D u (first row: u_0 - u_{-1}).
        difference = sparse.eye(N) - sparse.eye(N, k=-1)
        input_cost = (sparse.kron(sparse.eye(N), sparse.diags(self._R))
                      + sparse.kron(difference.T @ difference, sparse.diags(self._Rd)))
        P = sparse.block_diag([sparse.diags(self._Q.ravel()), input_cost], format="csc")

        # Constraint matrix C as (row, column) lists; the A_k, B_k entries are the ones that change.
        rows, cols, values = [], [], []

        def entry(row, col, value=0.0):
            rows.append(row), cols.append(col), values.append(value)

        for i in range(NX):                                   # z_0 = current state
            entry(i, self._state_index(0, i), 1.0)
        dynamics = NX
        for k in range(N):                                    # -z_{k+1} (the A_k, B_k entries come below)
            for i in range(NX):
                entry(dynamics + NX * k + i, self._state_index(k + 1, i), -1.0)
        inputs = dynamics + NX * N
        for k in range(N):                                    # bounds on a_k, delta_k
            for j in range(NU):
                entry(inputs + NU * k + j, self._input_index(k, j), 1.0)
        speeds = inputs + NU * N
        for k in range(N):                                    # v_{k+1} <= v_max
            entry(speeds + k, self._state_index(k + 1, SPEED), 1.0)
        rates = speeds + N
        for k in range(N):                                    # delta_k - delta_{k-1}
            entry(rates + k, self._input_index(k, STEER), 1.0)
            if k > 0:
                entry(rates + k, self._input_index(k - 1, STEER), -1.0)
        self._n_constant = len(values)
        for k in range(N):                                    # A_k z_k + B_k u_k (all 4 x 6 entries)
            for i in range(NX):
                for j in range(NX):
                    entry(dynamics + NX * k + i, self._state_index(k, j))
                for j in range(NU):
                    entry(dynamics + NX * k + i, self._input_index(k, j))
        n_rows = rates + N
        self._rows = dict(dynamics=dynamics, inputs=inputs, speeds=speeds, rates=rates)

        # Build C once with entry numbers as its values: CSC position p then holds entry
        # order[p], which is how each step's new values are put into OSQP's data array.
        numbered = sparse.coo_matrix((np.arange(1, len(values) + 1, dtype=np.float64), (rows, cols)),
                                     shape=(n_rows, n_vars)).tocsc()
        self._order = numbered.data.astype(np.int64) - 1
        self._values = np.asarray(values)
        C = sparse.csc_matrix((self._values[self._order], numbered.indices, numbered.indptr), shape=numbered.shape)

        self._lower, self._upper = np.zeros(n_rows), np.zeros(n_rows)
        self._lower[inputs:speeds] = np.tile([self.a_min, -self.max_steer], N)
        self._upper[inputs:speeds] = np.tile([self.a_max, self.max_steer], N)
        self._lower[speeds:rates] = -np.inf
        self._lower[rates:], self._upper[rates:] = -self.max_steer_rate * self.dt, self.max_steer_rate * self.dt
        self._solver = osqp.OSQP()
        self._solver.setup(sparse.triu(P, format="csc"), np.zeros(n_vars), C, self._lower, self._upper,
                           verbose=False, warm_starting=True, eps_abs=1e-4, eps_rel=1e-4, max_iter=4000)

    # -- each step ---------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the last position and command (call after the car is placed somewhere new)."""
        self._index = -1
        self._last_accel = 0.0
        self.last_solve_seconds = float("nan")
        self.last_status = "not solved yet"

    def _reference(self, x: float, y: float, yaw: float, speed: float):
        """Reference states zr (N+1, 4) and inputs ur (N, 2) from the car's nearest line point on."""
        N, dt = self.horizon, self.dt
        s = np.empty(N + 1)
        v = np.empty(N + 1)
        s[0], _, self._index = self.path.project(x, y, self._index)
        v[0] = max(speed, 0.0)
        for k in range(N):
            s[k + 1] = s[k] + v[k] * dt
            line_speed = self.path.interpolate(self._line_speed, s[k + 1])
            v[k + 1] = min(max(line_speed, v[k] + self.a_min * dt), v[k] + self.a_max * dt)
        heading = self.path.interpolate(self._line_heading, s)
        psi = np.unwrap(np.arctan2(heading[:, 1], heading[:, 0]))
        psi += yaw + wrap_angle(psi[0] - yaw) - psi[0]  # the branch nearest the car's yaw
        zr = np.column_stack([self.path.point_at(s), psi, v])
        steer = np.arctan(self.wheelbase * self.path.interpolate(self._line_curvature, s[:-1]))
        ur = np.column_stack([np.diff(v) / dt, np.clip(steer, -self.max_steer, self.max_steer)])
        return zr, ur

    def action(self, x: float, y: float, yaw: float, speed: float, steering: float) -> tuple[float, float]:
        N, dt, rows = self.horizon, self.dt, self._rows
        steering = min(max(steering, -self.max_steer), self.max_steer)
        zr, ur = self._reference(x, y, yaw, speed)
        A, B, c = linearise(zr[:-1], ur[:, ACCEL], ur[:, STEER], self.wheelbase, dt)

        started = time.perf_counter()
        self._values[self._n_constant:] = np.concatenate([A, B], axis=2).ravel()
        q = np.concatenate([-(self._Q * zr).ravel(), -(self._R * ur).ravel()])
        q[self._input_index(0, 0):self._input_index(0, 0) + NU] -= self._Rd * np.array([self._last_accel, steering])
        lower, upper = self._lower, self._upper
        lower[:NX] = upper[:NX] = (x, y, yaw, speed)
        lower[rows["dynamics"]:rows["inputs"]] = upper[rows["dynamics"]:rows["inputs"]] = -c.ravel()
        # Never ask for less speed than braking as hard as allowed can give (that would be infeasible).
        upper[rows["speeds"]:rows["rates"]] = np.maximum(self.v_max, speed + self.a_min * dt * np.arange(1, N + 1))
        step = self.max_steer_rate * dt
        lower[rows["rates"]], upper[rows["rates"]] = steering - step, steering + step
        self._solver.update(q=q, l=lower, u=upper, Ax=self._values[self._order])
        result = self._solver.solve(raise_error=False)
        self.last_solve_seconds = time.perf_counter() - started
        self.last_status = result.info.status

        if result.info.status_val in (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE):
            accel = float(result.x[self._input_index(0, ACCEL)])
            delta = float(result.x[self._input_index(0, STEER)])
        else:  # no plan: fall back on the reference's own first input
            accel, delta = float(ur[0, ACCEL]), float(ur[0, STEER])
        # OSQP meets the constraints to its tolerance; clip so the command meets them exactly.
        accel = min(max(accel, self.a_min), self.a_max)
        delta = min(max(delta, steering - step, -self.max_steer), steering + step, self.max_steer)
        self._last_accel = accel
        target_speed = min(max(speed + accel * dt, 0.0), self.v_max)
        return target_speed, delta
