"""Recursive identification of the autopilot's velocity response (pure: no I/O, clocks, logging).

The lag-aware safety filter models the autopilot as a first-order lag. This component fits that
model, per axis group (horizontal: north and east together; vertical), from the stream of
(setpoint sent, velocity measured) that the daemon already has:

    d(vel)/dt = sat((u(t - d) - vel) / tau, a_max)

with the time constant ``tau``, the command delay ``d`` (transport plus the telemetry's age: what
the filter must predict over) and the acceleration limit ``a_max`` (the norm, horizontally).

How (state / inputs / outputs / parameters):
    state:   the last ``max_delay`` of commands (cumulative integrals, for any delay), the block
             being accumulated, and per group a table of exponentially weighted sufficient
             statistics, one per (candidate delay, error bin): bounded memory, whatever the
             flight's length.
    inputs:  `ResponseIdentifier.update` once per tick: time, the setpoint sent, the velocity
             measured, and whether the autopilot was flying our setpoints at all.
    outputs: `ResponseIdentifier.estimate` -> `ResponseEstimate` (per group `AxisEstimate`:
             tau, delay, acceleration limit, relative standard error, a confidence).
    params:  `IdentParams`.

The regression is in integral form, per block of ``block_s`` (0.1 s): for each candidate delay
d_j, x = int (u(t - d_j) - vel) dt over the block, y = the velocity change over it; the linear
model says y = x / tau. Integrals average the measurement noise that a difference quotient would
amplify. Horizontally y is split along x (where saturation acts) and across it (which the model
says is zero: it counts against a wrong delay).

Robustness:
    * **Saturation**: blocks are binned by the size of their mean error |u - vel|. The fit is
      piecewise: linear (slope 1/tau) in the small-error bins and a plateau (a_max) above a
      breakpoint, the breakpoint chosen by least squares; a plateau is kept only where it fits
      clearly better than the line and lies below it. So an acceleration-limited climb-out does
      not read as a slow time constant.
    * **Hover**: a block whose error is below ``min_error_m_s`` for every candidate delay
      carries no information; it is skipped and forgets nothing. Memory decays per *informative*
      block (``memory_blocks``), so an hour of hovering keeps what the flight taught.
    * **Not flying our setpoints** (another mode, on the ground, a take-off the autopilot flies):
      the caller says so; the current block is dropped and blocks restart only after a full
      ``max_delay_s`` of followed setpoints, so no delay candidate reaches into that time.
    * **Obstacles**: the filter's sharp command changes are just more excitation; nothing here
      assumes straight flight. Disturbances (wind gusts) are noise in y, unbiased.

Cost per tick: a few list appends and additions; per block (10 Hz): one pass over the candidate
delays and a vectorised piecewise fit over (delays x bins), about 0.1 ms.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.control.base import check_params
from companion.control.kernel import clip_speed
from companion.types import FloatArray, Goal, Obstacles, VehicleState

Vec = Sequence[float] | FloatArray
"""A 3-vector: a sequence or an array."""

# Columns of the statistics table (per group: delays x bins x N_STATS).
_W, _XX, _XY, _YY, _TT, _YT = range(6)
_N_STATS = 6


@dataclass(frozen=True, slots=True)
class IdentParams:
    """Parameters of `ResponseIdentifier`.

    Attributes:
        block_s: Length of one regression block (integral over it).
        max_delay_s: Largest command delay considered.
        delay_step_s: Spacing of the candidate delays (0, step, 2 step, ... max).
        memory_blocks: Weight half-life, in informative blocks (600 blocks = 60 s of excited
            flight): tracks a change of payload or tuning within a minute or two.
        min_error_m_s: A block whose mean |u - vel| is below this for every delay is skipped.
        min_blocks: Informative blocks in the linear region before an estimate is confident.
        max_rel_se: Relative standard error of tau at or below which it is confident.
        tau_min_s: Estimates below this are clipped to it.
        tau_max_s: Estimates above this are clipped to it (and flagged not confident).
        bin_first_m_s: Upper edge of the first error bin; the edges grow by ``bin_ratio``.
        bin_ratio: Ratio of successive bin edges.
        bins: Number of error bins.
        guard_bins: Bins just below a plateau left out of the linear fit.
    """

    block_s: float = 0.1
    max_delay_s: float = 0.4
    delay_step_s: float = 0.02
    memory_blocks: float = 600.0
    min_error_m_s: float = 0.05
    min_blocks: int = 15
    max_rel_se: float = 0.1
    tau_min_s: float = 0.05
    tau_max_s: float = 5.0
    bin_first_m_s: float = 0.1
    bin_ratio: float = 1.2
    bins: int = 26
    guard_bins: int = 1

    def __post_init__(self) -> None:
        check_params(
            self,
            positive=("block_s", "delay_step_s", "memory_blocks", "min_error_m_s", "max_rel_se",
                      "tau_min_s", "bin_first_m_s"),
            non_negative=("max_delay_s",),
        )  # fmt: skip
        if not self.tau_max_s > self.tau_min_s:
            raise ValueError("IdentParams.tau_max_s must exceed tau_min_s")
        if self.bin_ratio <= 1.0 or self.bins < 2 or self.min_blocks < 2:
            raise ValueError("IdentParams needs bin_ratio > 1, bins >= 2 and min_blocks >= 2")

    @property
    def delays_s(self) -> tuple[float, ...]:
        """The candidate delays."""
        n = math.floor(self.max_delay_s / self.delay_step_s + 1e-9)
        return tuple(k * self.delay_step_s for k in range(n + 1))

    def bin_edges_m_s(self) -> FloatArray:
        """Upper edges of the error bins but the last (which is open)."""
        return np.asarray(
            [self.bin_first_m_s * self.bin_ratio**k for k in range(self.bins - 1)], np.float64
        )


@dataclass(frozen=True, slots=True)
class AxisEstimate:
    """The fitted response of one axis group.

    Attributes:
        tau_s: Time constant (nan before any informative block).
        delay_s: Command delay (the candidate with the least residual).
        accel_limit_m_s2: The acceleration plateau where one was seen (nan: none seen, the
            response stayed linear up to ``accel_peak_m_s2``).
        accel_peak_m_s2: Largest mean acceleration over a block (a lower bound of the limit).
        rel_se: Relative standard error of tau (inf while unknown).
        blocks: Informative blocks behind the linear fit (exponentially weighted).
        confident: Enough blocks and a small enough relative error (`IdentParams`).
        confidence: 0..1, grows with the blocks and shrinks with the relative error; 1 means
            at least ``min_blocks`` blocks and a relative error of zero, 0.5 is where the
            estimate turns confident at best (``rel_se`` = ``max_rel_se``).
    """

    tau_s: float = math.nan
    delay_s: float = 0.0
    accel_limit_m_s2: float = math.nan
    accel_peak_m_s2: float = 0.0
    rel_se: float = math.inf
    blocks: float = 0.0
    confident: bool = False
    confidence: float = 0.0


@dataclass(frozen=True, slots=True)
class ResponseEstimate:
    """Both axis groups, and the delay a predictor should use.

    Attributes:
        horizontal: North and east.
        vertical: Down.
        delay_s: The larger delay of the confident groups (0 if none is confident).
    """

    horizontal: AxisEstimate = AxisEstimate()
    vertical: AxisEstimate = AxisEstimate()

    @property
    def delay_s(self) -> float:
        """The larger delay of the confident groups (0 if none is confident)."""
        return max(
            (g.delay_s for g in (self.horizontal, self.vertical) if g.confident), default=0.0
        )


class _Group:
    """Statistics of one axis group (``axes`` = (0, 1) or (2,))."""

    def __init__(self, axes: tuple[int, ...], params: IdentParams) -> None:
        self.axes = axes
        self.stats = np.zeros((len(params.delays_s), params.bins, _N_STATS))
        self.peak = 0.0


class ResponseIdentifier:
    """Recursive least-squares fit of the velocity response (see the module docstring).

    Args:
        params: Parameters (defaults: `IdentParams()`).
    """

    def __init__(self, params: IdentParams | None = None) -> None:
        self.params = p = params or IdentParams()
        self._delays = p.delays_s
        self._edges = p.bin_edges_m_s()
        self._forget = 0.5 ** (1.0 / p.memory_blocks)
        self._groups = (_Group((0, 1), p), _Group((2,), p))
        # Command history: send times, values, and the cumulative integral of the
        # zero-order-held command at each send time (per axis).
        self._t: list[float] = []
        self._u: list[tuple[float, float, float]] = []
        self._c: list[tuple[float, float, float]] = []
        self._followed_since = math.inf
        self._block_t0 = math.nan
        self._block_v0 = (0.0, 0.0, 0.0)
        self._block_iv = [0.0, 0.0, 0.0]  # int vel dt since the block started
        self._last_t = math.nan
        self._last_v = (0.0, 0.0, 0.0)
        self._estimate: ResponseEstimate | None = ResponseEstimate()
        self.blocks_used = 0
        """Informative blocks folded in so far (unweighted)."""

    # -- input --------------------------------------------------------------------------------

    def update(
        self,
        t_s: float,
        cmd_vel_ned_m_s: Vec | None,
        vel_ned_m_s: Vec | None,
        followed: bool,
    ) -> None:
        """Fold in one tick.

        Args:
            t_s: The tick's time (monotonic, s).
            cmd_vel_ned_m_s: The velocity setpoint sent at this tick (held until the next).
            vel_ned_m_s: The velocity measured at this tick.
            followed: The autopilot flies our setpoints now (our mode, armed, in the air, the
                setpoint is a velocity command). False drops the current block.
        """
        finite = (
            cmd_vel_ned_m_s is not None
            and vel_ned_m_s is not None
            and math.isfinite(t_s)
            and all(math.isfinite(float(x)) for x in cmd_vel_ned_m_s)
            and all(math.isfinite(float(x)) for x in vel_ned_m_s)
        )
        if not (followed and finite) or (self._t and t_s <= self._t[-1]):
            self._interrupt()
            return
        assert cmd_vel_ned_m_s is not None and vel_ned_m_s is not None
        u = (float(cmd_vel_ned_m_s[0]), float(cmd_vel_ned_m_s[1]), float(cmd_vel_ned_m_s[2]))
        v = (float(vel_ned_m_s[0]), float(vel_ned_m_s[1]), float(vel_ned_m_s[2]))
        if not self._t:
            self._followed_since = t_s
            c = (0.0, 0.0, 0.0)
        else:
            h = t_s - self._t[-1]
            c0, u0 = self._c[-1], self._u[-1]
            c = (c0[0] + u0[0] * h, c0[1] + u0[1] * h, c0[2] + u0[2] * h)
        self._t.append(t_s)
        self._u.append(u)
        self._c.append(c)
        self._prune(t_s)
        p = self.params
        if t_s - self._followed_since < p.max_delay_s:
            self._last_t, self._last_v = t_s, v
            return  # too early for the longest delay candidate
        if math.isnan(self._block_t0):
            self._start_block(t_s, v)
            return
        h = t_s - self._last_t
        lv = self._last_v
        iv = self._block_iv
        for i in range(3):
            iv[i] += 0.5 * (lv[i] + v[i]) * h
        self._last_t, self._last_v = t_s, v
        if t_s - self._block_t0 >= p.block_s - 1e-9:
            self._close_block(t_s, v)
            self._start_block(t_s, v)

    def _interrupt(self) -> None:
        """The setpoints are not being flown: forget the history, keep the statistics."""
        self._t.clear()
        self._u.clear()
        self._c.clear()
        self._followed_since = math.inf
        self._block_t0 = math.nan

    def _prune(self, t_s: float) -> None:
        keep_after = t_s - self.params.max_delay_s - 2.0 * self.params.block_s - 0.05
        if len(self._t) > 64 and self._t[32] < keep_after:
            k = bisect.bisect_left(self._t, keep_after) - 1
            if k > 0:
                del self._t[:k], self._u[:k], self._c[:k]

    def _start_block(self, t_s: float, v: tuple[float, float, float]) -> None:
        self._block_t0 = t_s
        self._block_v0 = v
        self._block_iv = [0.0, 0.0, 0.0]
        self._last_t, self._last_v = t_s, v

    def _u_integral(self, t_s: float) -> tuple[float, float, float]:
        """Cumulative integral of the held command up to ``t_s`` (within the history)."""
        k = bisect.bisect_right(self._t, t_s) - 1
        k = max(k, 0)
        h = t_s - self._t[k]
        c, u = self._c[k], self._u[k]
        return (c[0] + u[0] * h, c[1] + u[1] * h, c[2] + u[2] * h)

    def _close_block(self, t1: float, v1: tuple[float, float, float]) -> None:
        t0 = self._block_t0
        T = t1 - t0
        dv = np.subtract(v1, self._block_v0)
        a = np.asarray([self._u_integral(t0 - d) for d in self._delays])  # (J, 3)
        b = np.asarray([self._u_integral(t1 - d) for d in self._delays])
        x = b - a - np.asarray(self._block_iv)  # int (u(t - d) - vel) dt, per delay
        # Horizontal: the velocity change along the error (where saturation acts) and its
        # whole size (what is across the error counts against a wrong delay).
        xn_h = np.hypot(x[:, 0], x[:, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            y_h = np.where(xn_h > 0.0, (x[:, 0] * dv[0] + x[:, 1] * dv[1]) / xn_h, 0.0)
        yy_h = float(dv[0] * dv[0] + dv[1] * dv[1])
        xn_v = np.abs(x[:, 2])
        y_v = np.where(x[:, 2] >= 0.0, dv[2], -dv[2])
        yy_v = float(dv[2] * dv[2])
        j_idx = np.arange(len(self._delays))
        for group, xn, y, yy in (
            (self._groups[0], xn_h, y_h, yy_h),
            (self._groups[1], xn_v, y_v, yy_v),
        ):
            if not np.any(xn / T >= self.params.min_error_m_s):
                continue
            stats = group.stats
            stats *= self._forget
            bins = np.searchsorted(self._edges, xn / T)
            row = np.stack(
                [
                    np.ones_like(xn),
                    xn * xn,
                    xn * y,
                    np.full_like(xn, yy),
                    np.full_like(xn, T * T),
                    y * T,
                ],
                axis=1,
            )
            stats[j_idx, bins] += row  # one bin per delay: no repeated index
            group.peak = max(group.peak * self._forget, math.sqrt(yy) / T)
            self.blocks_used += 1
            self._estimate = None

    # -- output -------------------------------------------------------------------------------

    def estimate(self) -> ResponseEstimate:
        """The current estimate (recomputed only after an informative block)."""
        if self._estimate is None:
            h, v = (self._fit(g) for g in self._groups)
            self._estimate = ResponseEstimate(h, v)
        return self._estimate

    def _fit(self, group: _Group) -> AxisEstimate:
        p = self.params
        s = group.stats  # (J, K, 6)
        if not np.any(s[:, :, _W] > 0.0):
            return AxisEstimate(accel_peak_m_s2=group.peak)
        # Prefix sums over bins: the linear part is bins [0, k), the plateau bins [k, K).
        zero = np.zeros((s.shape[0], 1, _N_STATS))
        cum = np.concatenate([zero, np.cumsum(s, axis=1)], axis=1)  # (J, K + 1, 6)
        k_all = s.shape[1]
        post = cum[:, -1:, :] - cum
        # With a plateau from bin k on, the `guard_bins` below it belong to neither part: a
        # block's mean error hides a saturation that ended inside the block.
        lin_end = np.maximum(np.arange(k_all + 1) - p.guard_bins, 0)
        lin_end[k_all] = k_all
        pre = cum[:, lin_end, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            theta = pre[:, :, _XY] / pre[:, :, _XX]
            res_lin = np.where(
                pre[:, :, _XX] > 0.0,
                pre[:, :, _YY] - pre[:, :, _XY] ** 2 / pre[:, :, _XX],
                pre[:, :, _YY],
            )
            accel = post[:, :, _YT] / post[:, :, _TT]
            res_sat = np.where(
                post[:, :, _TT] > 0.0,
                post[:, :, _YY] - post[:, :, _YT] ** 2 / post[:, :, _TT],
                post[:, :, _YY],
            )
        res = res_lin + res_sat
        # A plateau must carry a few blocks, be positive and lie clearly below the line at its
        # lower edge (a_max < 0.8 theta e_edge), and the linear part must carry enough blocks.
        edges = np.concatenate([[0.0], self._edges, [math.inf]])  # lower edge of bin k
        with np.errstate(invalid="ignore"):  # inf edge x theta 0 -> nan: not ok, as meant
            below_line = accel < 0.8 * theta * edges[None, :]
        ok = (
            (post[:, :, _W] >= 5.0)
            & (pre[:, :, _W] >= 3.0)
            & (accel > 0.0)
            & (theta > 0.0)
            & below_line
        )
        ok[:, k_all] = True  # no plateau at all
        # The plateau must beat the pure line clearly (one more parameter).
        res_line = res[:, k_all][:, None]
        better = res < 0.9 * res_line
        ok &= better | (np.arange(k_all + 1)[None, :] == k_all)
        res = np.where(ok, res, np.inf)
        k_best = np.argmin(res, axis=1)  # per delay
        j_idx = np.arange(s.shape[0])
        res_best = res[j_idx, k_best]
        j = int(np.argmin(res_best))
        k = int(k_best[j])
        w_lin = float(pre[j, k, _W])
        xx = float(pre[j, k, _XX])
        th = float(theta[j, k])
        if not (xx > 0.0 and th > 0.0 and math.isfinite(th)):
            return AxisEstimate(accel_peak_m_s2=group.peak, blocks=w_lin)
        dof = max(w_lin - 1.0, 1.0)
        sigma2 = max(float(res_lin[j, k]), 0.0) / dof
        rel_se = math.sqrt(sigma2 / xx) / th
        tau = 1.0 / th
        clipped = not (p.tau_min_s <= tau <= p.tau_max_s)
        tau = min(max(tau, p.tau_min_s), p.tau_max_s)
        coverage = min(1.0, w_lin / p.min_blocks)
        quality = 1.0 / (1.0 + (rel_se / p.max_rel_se) ** 2)
        confident = w_lin >= p.min_blocks and rel_se <= p.max_rel_se and not clipped
        a_lim = float(accel[j, k]) if k < k_all else math.nan
        return AxisEstimate(
            tau_s=tau,
            delay_s=self._delays[j],
            accel_limit_m_s2=a_lim,
            accel_peak_m_s2=group.peak,
            rel_se=rel_se,
            blocks=w_lin,
            confident=confident,
            confidence=coverage * quality,
        )


# -- the filter's model: configured until confident, never faster than configured -------------


@dataclass(frozen=True, slots=True)
class FilterModel:
    """What the safety filter and the predictor use now, and what was identified.

    Attributes:
        tau_s: The filter's time constant: the configured one until an axis group is
            confident, then the largest of configured and the confident groups' (never less
            than configured).
        delay_s: The delay the state is predicted forward by (0 until confident, or when
            prediction is off).
        tau_h_s: Identified horizontal tau (nan until confident).
        tau_v_s: Identified vertical tau (nan until confident).
        ident_delay_s: Identified command delay (nan until a group is confident).
    """

    tau_s: float
    delay_s: float = 0.0
    tau_h_s: float = math.nan
    tau_v_s: float = math.nan
    ident_delay_s: float = math.nan


class ResponseModel:
    """`ResponseIdentifier` plus the policy of how the filter uses it (pure).

    The caller feeds every tick (`observe`), calls `refresh` now and then (1 Hz is plenty) and
    applies `FilterModel.tau_s` to its law; `predict` moves the state forward by the delay with
    the commands already sent (they are what the vehicle flies until this tick's command takes
    effect). A confident estimate, once seen, stays in use until a new confident one replaces
    it (confidence can dip while the vehicle hovers; what it taught is still true).

    Args:
        configured_tau_s: The configured time constant (the floor of the filter's tau).
        params: The identifier's parameters.
        predict_delay: Use the identified delay in `predict`.
        warn_ratio: `warning` is set once when an identified tau exceeds this times the
            configured one.
        lead_goal: `lead_goal` moves the goal (else it returns it unchanged).
        enabled: False: identify nothing, the model stays the configured one (`known`: a
            given one).
    """

    def __init__(
        self,
        configured_tau_s: float,
        params: IdentParams | None = None,
        *,
        predict_delay: bool = True,
        warn_ratio: float = 1.5,
        enabled: bool = True,
        lead_goal: bool = True,
    ) -> None:
        if not (math.isfinite(configured_tau_s) and configured_tau_s >= 0.0):
            raise ValueError(f"configured_tau_s must be finite and >= 0, got {configured_tau_s!r}")
        self.identifier = ResponseIdentifier(params)
        self.configured_tau_s = configured_tau_s
        self.predict_delay = predict_delay
        self.warn_ratio = warn_ratio
        self.enabled = enabled
        self.lead = lead_goal
        self.model = FilterModel(configured_tau_s)
        self.warning: str | None = None
        """Set once (by `refresh`) when the response is much slower than configured."""
        self._warned = False
        self._hist_t: list[float] = []
        self._hist_u: list[tuple[float, float, float]] = []

    def observe(
        self,
        t_s: float,
        cmd_vel_ned_m_s: Vec | None,
        vel_ned_m_s: Vec | None,
        followed: bool,
    ) -> None:
        """Fold in one tick (see `ResponseIdentifier.update`); remember the command sent."""
        if self.enabled:
            self.identifier.update(t_s, cmd_vel_ned_m_s, vel_ned_m_s, followed)
        if cmd_vel_ned_m_s is None or not followed:
            # Nothing of ours is being flown: the predictor has no commands to replay.
            self._hist_t.clear()
            self._hist_u.clear()
            return
        u = (float(cmd_vel_ned_m_s[0]), float(cmd_vel_ned_m_s[1]), float(cmd_vel_ned_m_s[2]))
        if self._hist_t and t_s <= self._hist_t[-1]:
            return
        self._hist_t.append(t_s)
        self._hist_u.append(u)
        horizon = self.identifier.params.max_delay_s + 0.1
        if len(self._hist_t) > 8 and self._hist_t[4] < t_s - horizon:
            k = bisect.bisect_left(self._hist_t, t_s - horizon) - 1
            if k > 0:
                del self._hist_t[:k], self._hist_u[:k]

    @classmethod
    def known(cls, tau_s: float, delay_s: float, *, tau_v_s: float | None = None) -> ResponseModel:
        """A model told the truth (the campaign's rows): nothing identified.

        The filter assumes ``tau_s``; the state is predicted over ``delay_s``.
        """
        model = cls(tau_s, enabled=False)
        tau_v = tau_s if tau_v_s is None else tau_v_s
        model.model = FilterModel(tau_s, delay_s, tau_s, tau_v, delay_s)
        return model

    def refresh(self) -> FilterModel:
        """Re-fit and apply the policy; returns (and keeps) the current `FilterModel`."""
        if not self.enabled:
            return self.model
        est = self.identifier.estimate()
        m = self.model
        tau_h = est.horizontal.tau_s if est.horizontal.confident else m.tau_h_s
        tau_v = est.vertical.tau_s if est.vertical.confident else m.tau_v_s
        known = [t for t in (tau_h, tau_v) if math.isfinite(t)]
        if not known:
            return m
        delay = est.delay_s if (est.horizontal.confident or est.vertical.confident) else None
        ident_delay = m.ident_delay_s if delay is None else delay
        slowest = max(known)
        self.model = FilterModel(
            tau_s=max(self.configured_tau_s, slowest),
            delay_s=ident_delay if self.predict_delay and math.isfinite(ident_delay) else 0.0,
            tau_h_s=tau_h,
            tau_v_s=tau_v,
            ident_delay_s=ident_delay,
        )
        if not self._warned and slowest > self.warn_ratio * self.configured_tau_s:
            self._warned = True

            def s(x: float) -> str:
                return f"{x:.2f} s" if math.isfinite(x) else "not identified"

            self.warning = (
                f"the autopilot responds much slower than configured: identified tau "
                f"{slowest:.2f} s (horizontal {s(tau_h)}, vertical {s(tau_v)}, delay "
                f"{s(ident_delay)}) against the configured {self.configured_tau_s:.2f} s; "
                f"the safety filter now assumes {self.model.tau_s:.2f} s (set limits.tau_s)"
            )
        return self.model

    def lead_goal(self, goal: Goal, state: VehicleState, drift_ned_m_s: Vec | None = None) -> Goal:
        """``goal`` moved back by the identified lag times the velocity (per axis group).

        A law designed for a vehicle that meets its command at once (the holonomic BLF: its
        hold is u = -k (p - g)) flown on a first-order lag tau rings: tau s^2 + s + k, damping
        1 / (2 sqrt(k tau)), 0.41 at k = 1.33 /s and tau = 1.1 s (the PX4 goal overshoot).
        Seeing the goal at g - tau v, the law's goal term acts on p + tau v - g, the point the
        vehicle coasts to, which gives tau s^2 + (1 + k tau) s + k: damping >= 1 for every k
        and tau. Each group's identified tau once confident, the configured one until then.

        ``drift_ned_m_s`` (`EstimateDrift`): the velocity is the one the position really moves
        at, the estimate's plus its drift. The estimate alone, off by up to 0.9 m/s on PX4 SIH,
        put that error into the command at gain k tau (2.1 at tau 1.6 s) and held 0.8 m off.
        """
        m = self.model
        if not self.lead:
            return goal
        tau_h = m.tau_h_s if math.isfinite(m.tau_h_s) else self.configured_tau_s
        tau_v = m.tau_v_s if math.isfinite(m.tau_v_s) else self.configured_tau_s
        v = state.vel_ned_m_s
        if drift_ned_m_s is not None:
            v = v + np.asarray(drift_ned_m_s, dtype=np.float64)
        shift = np.array((tau_h * float(v[0]), tau_h * float(v[1]), tau_v * float(v[2])))
        return Goal(goal.pos_ned_m - shift, goal.yaw_rad)

    def predict(
        self, state: VehicleState, obstacles: Obstacles, t_s: float
    ) -> tuple[VehicleState, Obstacles]:
        """``state`` and ``obstacles`` moved forward by the model's delay.

        Over [t, t + d] the vehicle flies the commands sent over [t - d, t] (first order,
        per axis group with its identified tau, the configured one where unknown); the
        obstacles move on at their velocity. A zero delay returns the inputs unchanged.
        """
        d = self.model.delay_s
        if not (d > 0.0 and self._hist_t):
            return state, obstacles
        m = self.model
        tau_h = m.tau_h_s if math.isfinite(m.tau_h_s) else self.configured_tau_s
        tau_v = m.tau_v_s if math.isfinite(m.tau_v_s) else self.configured_tau_s
        taus = (max(tau_h, 1e-3), max(tau_h, 1e-3), max(tau_v, 1e-3))
        pos = [float(x) for x in state.pos_ned_m]
        vel = [float(x) for x in state.vel_ned_m_s]
        # Segments of held commands: the one in effect at t - d, then each later one.
        k = max(bisect.bisect_right(self._hist_t, t_s - d) - 1, 0)
        s = 0.0  # time into the prediction
        for i in range(k, len(self._hist_t)):
            start = max(self._hist_t[i] + d - t_s, 0.0)
            end = self._hist_t[i + 1] + d - t_s if i + 1 < len(self._hist_t) else d
            end = min(end, d)
            if end <= s:
                continue
            h = end - max(start, s)
            u = self._hist_u[i]
            for a in range(3):
                decay = math.exp(-h / taus[a])
                pos[a] += u[a] * h + (vel[a] - u[a]) * taus[a] * (1.0 - decay)
                vel[a] = u[a] + (vel[a] - u[a]) * decay
            s = end
        if s < d:  # no command older than the history: hold the velocity
            for a in range(3):
                pos[a] += vel[a] * (d - s)
        ahead = VehicleState(np.asarray(pos), np.asarray(vel), state.yaw_rad)
        if obstacles.count == 0:
            return ahead, obstacles
        moved = Obstacles(
            obstacles.pos_ned_m + obstacles.vel_ned_m_s * d,
            obstacles.vel_ned_m_s,
            obstacles.radius_m,
            obstacles.ids,
        )
        return ahead, moved


# -- batch: a whole flight log -----------------------------------------------------------------


def identify_series(
    t_s: Sequence[float],
    cmd_vel_ned_m_s: Sequence[Vec | None],
    vel_ned_m_s: Sequence[Vec | None],
    followed: Sequence[bool],
    params: IdentParams | None = None,
) -> ResponseEstimate:
    """Fit a whole recorded flight with the same recursive identifier (memory: the flight).

    Args:
        t_s: Tick times.
        cmd_vel_ned_m_s: The setpoint sent at each tick (None: none sent).
        vel_ned_m_s: The velocity measured at each tick (None: unknown).
        followed: Whether the autopilot was flying our setpoints at each tick.
        params: Identifier parameters; the default memory is stretched to the whole flight.
    """
    p = params or IdentParams(memory_blocks=1e9)
    ident = ResponseIdentifier(p)
    for t, u, v, f in zip(t_s, cmd_vel_ned_m_s, vel_ned_m_s, followed, strict=True):
        ident.update(t, u, v, f)
    return ident.estimate()


# -- the autopilot's estimate: does its velocity agree with its own position? ------------------

#: Law phases in which the drift correction may act: no escape, no yield to an obstacle.
_CORRECTABLE_PHASES = frozenset({"navigate", "captured"})
#: Limits that mean the safety filter (obstacle zones, floor, fence), its evasion backup or the
#: acceleration clip changed the command: then the command is the filter's, and nothing is
#: added to it.
_FILTER_LIMITS = frozenset({"cbf", "accel", "evade"})


class EstimateDrift:
    """How far the autopilot's own position estimate moves beyond its velocity estimate, m/s.

    An autopilot's velocity loop makes its *estimated* velocity follow the setpoint. Where that
    estimate is off (PX4 SIH: its IMU noise with GPS velocity weighted at 0.4 m/s, the velocity
    estimate 0.3-0.9 m/s off the truth for seconds, the position estimate held to GPS), the
    vehicle flies setpoint + error, and the position it reports drifts away from the setpoint's
    integral: ``drift = d(pos)/dt - vel`` over the last ``window_s`` of poses, both from the
    same LOCAL_POSITION_NED. A consistent estimate (the mock, ArduCopter's EKF3) gives about 0.

    Pure: ``observe`` takes the pose's own time stamp (the sender's clock). Bounded: the poses
    of the last ``window_s``. A step in the position beyond ``max_drift_m_s`` (an estimator
    reset, a reboot) restarts the window instead of reading as drift.
    """

    def __init__(self, window_s: float = 0.5, max_drift_m_s: float = 2.0) -> None:
        self.window_s = window_s
        self.max_drift_m_s = max_drift_m_s
        check_params(self, positive=("window_s", "max_drift_m_s"))
        self._t: list[float] = []
        self._p: list[FloatArray] = []
        self._v: list[FloatArray] = []
        self._drift: FloatArray = np.zeros(3)
        self._valid = False

    def reset(self) -> None:
        """Forget every pose (a reboot, a new flight)."""
        self._t.clear()
        self._p.clear()
        self._v.clear()
        self._drift = np.zeros(3)
        self._valid = False

    def observe(self, t_s: float, pos_ned_m: Vec, vel_ned_m_s: Vec) -> None:
        """One new pose (``t_s`` its own stamp); an old or repeated stamp is ignored."""
        p = np.asarray(pos_ned_m, dtype=np.float64)
        v = np.asarray(vel_ned_m_s, dtype=np.float64)
        if not (math.isfinite(t_s) and np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            return
        if self._t and t_s <= self._t[-1]:
            if t_s < self._t[-1] - 1.0:
                self.reset()  # the sender's clock went back: a reboot
            else:
                return
        if self._t:
            dt = t_s - self._t[-1]
            step = float(np.linalg.norm(p - self._p[-1] - 0.5 * (v + self._v[-1]) * dt))
            if dt > self.window_s or step > self.max_drift_m_s * max(dt, 0.02):
                self.reset()  # a gap or a jump of the estimate: not drift
        self._t.append(t_s)
        self._p.append(p)
        self._v.append(v)
        while len(self._t) > 2 and self._t[1] <= t_s - self.window_s:
            del self._t[0], self._p[0], self._v[0]
        span = t_s - self._t[0]
        if span < 0.5 * self.window_s:
            self._valid = False
            return
        travelled = np.zeros(3)
        for i in range(1, len(self._t)):
            travelled += 0.5 * (self._v[i] + self._v[i - 1]) * (self._t[i] - self._t[i - 1])
        drift = (self._p[-1] - self._p[0] - travelled) / span
        self._valid = bool(np.linalg.norm(drift) <= self.max_drift_m_s)
        self._drift = drift if self._valid else np.zeros(3)

    @property
    def valid(self) -> bool:
        """True once the window holds enough poses (and the last estimate was plausible)."""
        return self._valid

    @property
    def drift_ned_m_s(self) -> FloatArray:
        """d(pos)/dt - vel over the window, NED m/s (zeros until `valid`)."""
        return self._drift.copy()

    def capped(self, max_m_s: float) -> FloatArray:
        """`drift_ned_m_s`, its norm at most ``max_m_s``."""
        d = self._drift
        x, y, z, _, _ = clip_speed(float(d[0]), float(d[1]), float(d[2]), max_m_s)
        return np.array((x, y, z))


def obstacle_free(
    phase: str, limits_active: frozenset[str], clearance_m: float, min_clearance_m: float
) -> bool:
    """True when nothing safety-related shapes the law's command this tick.

    The law in its navigate or captured phase (no escape, no yield), the safety filter (zones,
    floor, fence) and its acceleration clip idle, and no obstacle surface within
    ``min_clearance_m`` (``clearance_m``: the nearest, inf without obstacles).
    """
    return (
        phase in _CORRECTABLE_PHASES
        and not limits_active & _FILTER_LIMITS
        and clearance_m > min_clearance_m
    )


def hold_position(here_ned_m: Vec, goal_ned_m: Vec, max_offset_m: float) -> FloatArray:
    """The position of a holding setpoint: the goal, at most ``max_offset_m`` from here.

    With the velocity as feed-forward the autopilot adds its own position gain on the goal
    (PX4 ``MPC_XY_P`` 0.95 1/s, at its own rate, without the link's delay): at most
    ``max_offset_m`` times that gain on top of the law's command.
    """
    here = np.asarray(here_ned_m, dtype=np.float64)
    offset = np.asarray(goal_ned_m, dtype=np.float64) - here
    x, y, z, _, _ = clip_speed(float(offset[0]), float(offset[1]), float(offset[2]), max_offset_m)
    return np.asarray(here + np.array((x, y, z)), dtype=np.float64)


def drift_correction(
    drift: EstimateDrift,
    phase: str,
    limits_active: frozenset[str],
    clearance_m: float,
    *,
    min_clearance_m: float,
    max_m_s: float,
) -> FloatArray:
    """What to take off the law's command so that the vehicle flies it despite the drift, NED m/s.

    Only while nothing safety-related shapes the command: the law in its navigate or captured
    phase, the safety filter and the acceleration clip idle, and no obstacle within
    ``min_clearance_m`` (``clearance_m``: the nearest surface distance, inf without obstacles).
    Otherwise zeros: the filter stays in charge. At most ``max_m_s`` (the norm).
    """
    if not drift.valid or not obstacle_free(phase, limits_active, clearance_m, min_clearance_m):
        return np.zeros(3)
    return drift.capped(max_m_s)
