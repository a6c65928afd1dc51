"""Nonlinear MPC baseline: CasADi + IPOPT, the obstacles' predicted motion as constraints.

The method the paper argues is far costlier than a BLF law, flown behind the same `ControlLaw`
interface for the campaign's comparison. CasADi is a bench/dev dependency (the ``bench``
extra), never a runtime one: `NMPCLaw` imports it when built and raises `DependencyError`
without it. Not a flight law: the daemon's config does not offer it.

State / inputs / outputs / parameters:
    memory:  `NMPCMemory` - the last plan and IPOPT's multipliers (the warm start), and the
             ticks since the last solve.
    inputs:  VehicleState (position and the *measured* velocity: the model's state),
             Obstacles (centres, velocities, radii), Goal, dt_s.
    outputs: VelocityCommand (the plan's first setpoint, held between solves; yaw rate as the
             default law's) and Diagnostics (h_i, phase ``navigate`` or ``solver_fail``).
    params:  `NMPCParams` and `VehicleLimits`.

The problem, solved every ``solve_every`` ticks (default every tick: 50 Hz in the campaign):
    model    the filter's lagged model, exactly discretised over steps of ``step_s``:
             v+ = u + (v - u) e^(-dt/tau),  p+ = p + u dt + (v - u) tau (1 - e^(-dt/tau))
    horizon  ``horizon`` steps of ``step_s`` (default 20 x 0.1 s = 2 s)
    limits   |u_k| <= v_max; |u_k - v_k| <= a_max tau (the acceleration the model allows is
             the autopilot's limit: beyond it the real response saturates)
    zones    |p_k - (o_i + eta_i t_k)|^2 >= (R_i + margin)^2 - s_ik, s_ik >= 0, for k = 1..N:
             each obstacle predicted at constant velocity; slacks keep the problem feasible
             and cost ``w_slack`` each (an exact penalty)
    cost     sum_k w_goal |p_k - g|^2 + w_du |u_k - u_(k-1)|^2 + w_goal_N |p_N - g|^2
             + w_slack sum s_ik  (u_(-1) = the measured velocity)
    solver   IPOPT (exact Hessian from CasADi's AD), warm-started from the previous plan
             shifted by one step and its multipliers; at most ``max_iter`` iterations.
A solve that fails or returns non-finite numbers keeps the previous plan's next setpoint
(hover if none); the phase is then ``solver_fail``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.control.apf import travel_yaw_rate
from companion.control.base import VehicleLimits, check_params
from companion.control.kernel import clip_speed
from companion.errors import DependencyError
from companion.types import (
    ControlOutput,
    Diagnostics,
    FloatArray,
    Goal,
    Obstacles,
    VehicleState,
    VelocityCommand,
)


@dataclass(frozen=True, slots=True)
class NMPCParams:
    """Parameters of `NMPCLaw` (see the module docstring)."""

    horizon: int = 20
    step_s: float = 0.1
    solve_every: int = 1
    margin_m: float = 0.1
    w_goal: float = 1.0
    w_goal_terminal: float = 10.0
    w_du: float = 0.5
    w_slack: float = 1000.0
    max_iter: int = 60
    tol: float = 1e-4
    yaw_gain_per_s: float = 1.5
    yaw_travel_speed_m_s: float = 0.5

    def __post_init__(self) -> None:
        check_params(
            self,
            positive=("step_s", "w_goal", "w_slack", "tol"),
            non_negative=("margin_m", "w_goal_terminal", "w_du", "yaw_gain_per_s",
                          "yaw_travel_speed_m_s"),
        )  # fmt: skip
        if self.horizon < 1 or self.solve_every < 1 or self.max_iter < 1:
            raise ValueError("NMPCParams.horizon, solve_every and max_iter must be >= 1")


@dataclass(frozen=True, slots=True)
class NMPCMemory:
    """Memory of `NMPCLaw` between ticks.

    Attributes:
        plan: The last solution (all decision variables), empty before the first solve.
        lam_x: Its bound multipliers (warm start).
        lam_g: Its constraint multipliers (warm start).
        since_solve: Ticks since the plan was made.
        count: Number of obstacles the plan was made for (a change forgets the plan).
    """

    plan: FloatArray = field(default_factory=lambda: np.zeros(0))
    lam_x: FloatArray = field(default_factory=lambda: np.zeros(0))
    lam_g: FloatArray = field(default_factory=lambda: np.zeros(0))
    since_solve: int = 0
    count: int = -1


def _casadi() -> Any:
    try:
        import casadi
    except ImportError as exc:
        raise DependencyError(
            "the nmpc baseline needs CasADi: install blf-companion[bench] (or [dev])"
        ) from exc
    return casadi


class _Problem:
    """The NLP for ``m`` obstacles, built once per (params, limits, m)."""

    def __init__(self, prm: NMPCParams, limits: VehicleLimits, m: int) -> None:
        ca = _casadi()
        n, dt, tau = prm.horizon, prm.step_s, limits.tau_s
        decay = math.exp(-dt / tau)
        gain = tau * (1.0 - decay)
        u = ca.SX.sym("u", 3 * n)
        s = ca.SX.sym("s", m * n)
        par = ca.SX.sym("par", 9 + 7 * m)
        p, v, goal = par[0:3], par[3:6], par[6:9]
        op = ca.reshape(par[9 : 9 + 3 * m], 3, m) if m else None
        ov = ca.reshape(par[9 + 3 * m : 9 + 6 * m], 3, m) if m else None
        rad = par[9 + 6 * m : 9 + 7 * m]
        cost = 0
        cons = []
        lbg: list[float] = []
        ubg: list[float] = []
        prev = v
        for k in range(n):
            uk = u[3 * k : 3 * k + 3]
            cons.append(ca.sumsqr(uk))
            lbg.append(-math.inf)
            ubg.append(limits.max_speed_m_s**2)
            cons.append(ca.sumsqr(uk - v))
            lbg.append(-math.inf)
            ubg.append((limits.max_accel_m_s2 * tau) ** 2)
            p = p + uk * dt + (v - uk) * gain
            v = uk + (v - uk) * decay
            t = (k + 1) * dt
            for i in range(m):
                assert op is not None and ov is not None
                d = p - (op[:, i] + ov[:, i] * t)
                cons.append(ca.sumsqr(d) - (rad[i] + prm.margin_m) ** 2 + s[m * k + i])
                lbg.append(0.0)
                ubg.append(math.inf)
            w = prm.w_goal + (prm.w_goal_terminal if k == n - 1 else 0.0)
            cost = cost + w * ca.sumsqr(p - goal) + prm.w_du * ca.sumsqr(uk - prev)
            prev = uk
        cost = cost + prm.w_slack * ca.sum1(s) if m else cost
        x = ca.vertcat(u, s)
        nlp = {"x": x, "p": par, "f": cost, "g": ca.vertcat(*cons)}
        opts = {
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.max_iter": prm.max_iter,
            "ipopt.tol": prm.tol,
            "ipopt.warm_start_init_point": "yes",
            "ipopt.mu_init": 1e-3,
        }
        self.solver = ca.nlpsol("nmpc", "ipopt", nlp, opts)
        self.n_x = 3 * n + m * n
        self.lbx = np.concatenate((np.full(3 * n, -math.inf), np.zeros(m * n)))
        self.ubx = np.full(self.n_x, math.inf)
        self.lbg = np.array(lbg)
        self.ubg = np.array(ubg)


class NMPCLaw:
    """Nonlinear MPC on the lagged model (see the module docstring)."""

    name = "nmpc"

    def __init__(self, params: NMPCParams | None = None, limits: VehicleLimits | None = None):
        """Build the law (defaults: `NMPCParams()`, `VehicleLimits()`).

        Raises:
            DependencyError: CasADi is not installed.
        """
        _casadi()
        self.params = params or NMPCParams()
        self.limits = limits or VehicleLimits()
        # One solver per law (per flight), not per process: no solver state can pass from one
        # flight to the next, so a replay of one scenario alone gives the campaign's bits
        # (building it costs ~0.1 s, against ~8 s of solves per flight).
        self._problems: dict[tuple[NMPCParams, VehicleLimits, int], _Problem] = {}

    def _problem(self, m: int) -> _Problem:
        key = (self.params, self.limits, m)
        prob = self._problems.get(key)
        if prob is None:
            prob = self._problems[key] = _Problem(self.params, self.limits, m)
        return prob

    def initial_memory(self, state: VehicleState, goal: Goal) -> NMPCMemory:
        """No plan yet."""
        return NMPCMemory()

    def step(
        self,
        memory: NMPCMemory,
        state: VehicleState,
        obstacles: Obstacles,
        goal: Goal,
        dt_s: float,
    ) -> tuple[ControlOutput, NMPCMemory]:
        """Solve (every ``solve_every`` ticks) and command the plan's current setpoint."""
        prm = self.params
        m = obstacles.count
        p = np.asarray(state.pos_ned_m, np.float64)
        v = np.asarray(state.vel_ned_m_s, np.float64)
        phase = "navigate"
        fresh = memory.count == m and memory.plan.shape[0] > 0
        if fresh and memory.since_solve + 1 < prm.solve_every:
            plan, lam_x, lam_g, since = (
                memory.plan, memory.lam_x, memory.lam_g, memory.since_solve + 1
            )  # fmt: skip
        else:
            prob = self._problem(m)
            n = prm.horizon
            par = np.concatenate(
                (
                    p,
                    v,
                    np.asarray(goal.pos_ned_m, np.float64),
                    np.asarray(obstacles.pos_ned_m, np.float64).reshape(-1),
                    np.asarray(obstacles.vel_ned_m_s, np.float64).reshape(-1),
                    np.asarray(obstacles.radius_m, np.float64),
                )
            )
            args: dict[str, Any] = {
                "p": par, "lbx": prob.lbx, "ubx": prob.ubx, "lbg": prob.lbg, "ubg": prob.ubg,
            }  # fmt: skip
            if fresh:
                # Shift the plan by one model step when a model step has elapsed; else reuse.
                x0 = memory.plan.copy()
                elapsed = (memory.since_solve + 1) * dt_s
                if elapsed >= prm.step_s - 1e-9:
                    x0[: 3 * (n - 1)] = memory.plan[3 : 3 * n]
                args.update(x0=x0, lam_x0=memory.lam_x, lam_g0=memory.lam_g)
            else:
                x0 = np.zeros(prob.n_x)
                x0[: 3 * n] = np.tile(v, n)
                args["x0"] = x0
            sol = prob.solver(**args)
            plan = np.asarray(sol["x"], np.float64).reshape(-1)
            ok = bool(prob.solver.stats()["success"]) and bool(np.isfinite(plan).all())
            if ok:
                lam_x = np.asarray(sol["lam_x"], np.float64).reshape(-1)
                lam_g = np.asarray(sol["lam_g"], np.float64).reshape(-1)
                since = 0
            else:
                phase = "solver_fail"
                if fresh:
                    plan, lam_x, lam_g = memory.plan, memory.lam_x, memory.lam_g
                    since = memory.since_solve + 1
                else:
                    plan = np.zeros(prob.n_x)
                    lam_x, lam_g, since = np.zeros(0), np.zeros(0), 0
                if not np.isfinite(plan).all():
                    plan = np.zeros(prob.n_x)
        # The setpoint of the plan's step that covers now.
        k = min(int(since * dt_s / prm.step_s + 1e-9), prm.horizon - 1)
        ux, uy, uz = (float(x) for x in plan[3 * k : 3 * k + 3])
        ux, uy, uz, speed, _ = clip_speed(ux, uy, uz, self.limits.max_speed_m_s)
        rate, _ = travel_yaw_rate(
            ux, uy, speed, state, goal, gain_per_s=prm.yaw_gain_per_s,
            travel_speed_m_s=prm.yaw_travel_speed_m_s,
            max_rate_rad_s=self.limits.max_yaw_rate_rad_s,
        )  # fmt: skip
        n_ = p[None, :] - np.asarray(obstacles.pos_ned_m, np.float64)
        h = np.einsum("ij,ij->i", n_, n_) - np.asarray(obstacles.radius_m, np.float64) ** 2
        out = ControlOutput(
            VelocityCommand(np.array((ux, uy, uz)), rate),
            Diagnostics(math.nan, h, phase=phase),
        )
        return out, NMPCMemory(plan, lam_x, lam_g, since, m)
