"""Per-tick flight log as CSV (one header row, one row per tick; pandas and PlotJuggler read it).

Columns (SI units, NED, radians; empty cell = not known at that tick):

``t_s`` time since the daemon started; ``state`` daemon state; ``goal_index``; ``mode`` autopilot
mode name; ``armed``; ``pos_{n,e,d}_m``, ``vel_{n,e,d}_m_s``, ``yaw_rad`` the estimate;
``pose_age_s`` age of the pose at the tick; ``goal_{n,e,d}_m`` and ``goal_dist_m``; ``setpoint``
what the tick sent (none / neutral / control / climb); ``cmd_v{n,e,d}_m_s`` and
``cmd_yaw_rate_rad_s`` the command sent (empty if none); ``v1``, ``h_min_m2``, ``phase`` and
``limits_active`` (``|``-separated) from the control law; ``clearance_min_m``; ``late_s`` wake-up
lateness after the deadline, ``early_s`` how long before its deadline the tick started (early
wake on a fresh pose), ``compute_s`` wake to setpoint handed to the socket (empty if none),
``overruns``; ``filter_tau_s`` the time constant the safety filter assumed, ``ident_tau_h_s``,
``ident_tau_v_s`` and ``ident_delay_s`` the identified response (`companion.ident`; empty until
confident);
then per obstacle ``obs_<id>_{n,e,d}_m``, ``obs_<id>_r_m`` and ``obs_<id>_h_m2``.

Obstacles not known when the log opens (live Zenoh tracks come and go by id) cannot have fixed
columns: they go to a long-format sidecar ``<log stem>.obstacles.csv``, one row per tick and
obstacle (``t_s, id, n_m, e_m, d_m, r_m, h_m2``), which pandas pivots and `read_trace` merges.

`read_trace` turns a log back into the `companion.trace.Trace` that `companion.plots` draws, so
``companion plot LOG`` and ``companion sim --out`` share their figures.

A log that cannot be written (disk full, card pulled) degrades: the error is logged once, the
file is closed, and every later row is dropped and counted (`FlightLog.failed`,
`FlightLog.rows_lost`). The flight matters more than its log: nothing here raises mid-flight.
"""

from __future__ import annotations

import contextlib
import csv
import io
import logging
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.errors import CompanionError
from companion.trace import Trace
from companion.types import FloatArray, Obstacles, VelocityCommand

logger = logging.getLogger(__name__)

_OBS_FIELDS = ("n_m", "e_m", "d_m", "r_m", "h_m2")
_BASE = (
    "t_s", "state", "goal_index", "mode", "armed",
    "pos_n_m", "pos_e_m", "pos_d_m", "vel_n_m_s", "vel_e_m_s", "vel_d_m_s", "yaw_rad",
    "pose_age_s", "goal_n_m", "goal_e_m", "goal_d_m", "goal_dist_m", "setpoint",
    "cmd_vn_m_s", "cmd_ve_m_s", "cmd_vd_m_s", "cmd_yaw_rate_rad_s",
    "v1", "h_min_m2", "phase", "limits_active", "clearance_min_m",
    "late_s", "early_s", "compute_s", "overruns",
    "filter_tau_s", "ident_tau_h_s", "ident_tau_v_s", "ident_delay_s",
)  # fmt: skip


@dataclass(frozen=True, slots=True)
class TickRecord:
    """Everything one tick logs (see the module docstring for the columns)."""

    t_s: float
    state: str
    goal_index: int
    mode: str
    armed: bool
    pos_ned_m: FloatArray | None
    vel_ned_m_s: FloatArray | None
    yaw_rad: float
    pose_age_s: float
    goal_ned_m: FloatArray
    setpoint: str
    command: VelocityCommand | None
    v1: float
    h_min_m2: float
    phase: str
    limits_active: Sequence[str]
    obstacles: Obstacles
    late_s: float
    compute_s: float
    overruns: int
    early_s: float = 0.0
    filter_tau_s: float = math.nan
    ident_tau_h_s: float = math.nan
    ident_tau_v_s: float = math.nan
    ident_delay_s: float = math.nan


_FMT: dict[int, str] = {}


def _cell(text: str) -> str:
    """A free-text cell that cannot break the row (no commas, quotes or newlines)."""
    if any(ch in text for ch in ',"\n\r'):
        return text.replace(",", ";").replace('"', "'").replace("\n", " ").replace("\r", " ")
    return text


def _floats(values: Sequence[float]) -> str:
    """``values`` as ``%.6g`` cells joined by commas; NaN becomes an empty cell."""
    fmt = _FMT.get(len(values))
    if fmt is None:
        fmt = _FMT[len(values)] = ",".join(["%.6g"] * len(values))
    text = fmt % tuple(values)
    return text.replace("nan", "") if "nan" in text else text


BATCH_ROWS = 16
"""Rows formatted together (at 200 Hz a batch takes well under a period)."""


class FlightLog:
    """Writes `TickRecord` rows to a CSV file; flushes about once a second and on close.

    Args:
        path: Output file (parent directories are created).
        obstacle_ids: The obstacles whose columns the log has (fixed for the whole flight).
    """

    def __init__(self, path: str | Path, obstacle_ids: Sequence[str]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.obstacle_ids = tuple(obstacle_ids)
        self._index = {oid: k for k, oid in enumerate(self.obstacle_ids)}
        self._file: io.TextIOWrapper | None = self.path.open("w", newline="", encoding="utf-8")
        self._writer = csv.writer(self._file, lineterminator="\n")
        header = list(_BASE)
        for oid in self.obstacle_ids:
            header += [f"obs_{oid}_{f}" for f in _OBS_FIELDS]
        self._writer.writerow(header)
        self._side: io.TextIOWrapper | None = None  # opened when a non-fixed obstacle appears
        self._last_flush_t = -math.inf
        self._pending: list[TickRecord] = []
        self.rows = 0
        self.rows_lost = 0
        self.failed: str | None = None
        """Why the log stopped writing (None while it works)."""

    def _write_sidecar(self, t_s: float, rows: list[tuple[str, list[float], float, float]]) -> None:
        """Append long-format rows for obstacles that have no fixed columns."""
        if self._side is None:
            self._side = sidecar_path(self.path).open("w", newline="", encoding="utf-8")
            self._side.write("t_s,id," + ",".join(_OBS_FIELDS) + "\n")
        head = f"{t_s:.4f},"
        self._side.write(
            "".join(f"{head}{_cell(oid)},{_floats((*c, r, h))}\n" for oid, c, r, h in rows)
        )

    def write(self, rec: TickRecord) -> None:
        """Append one row.

        Rows are formatted in batches of up to `BATCH_ROWS` (and at least once a second, when
        the file is flushed): formatting one row right after the loop woke ran about eight
        times slower than in a batch (cold caches), and was the tick's largest cost after the
        law. So ``rec`` is read later: its arrays must not be changed after this call (the
        daemon's are all made fresh each tick).
        """
        if self._file is None:
            if self.failed is not None:
                self.rows_lost += 1
            return
        self._pending.append(rec)
        self.rows += 1
        flush = rec.t_s - self._last_flush_t >= 1.0
        try:
            if flush or len(self._pending) >= BATCH_ROWS:
                self._drain()
            if flush:
                self._file.flush()
                if self._side is not None:
                    self._side.flush()
                self._last_flush_t = rec.t_s
        except OSError as exc:
            self._fail(exc)

    def _fail(self, exc: OSError) -> None:
        """Stop writing for good (said once): a full disk must not take the flight down."""
        self.failed = exc.strerror or str(exc)
        lost = len(self._pending)
        self.rows -= lost
        self.rows_lost += lost
        self._pending = []
        logger.error(
            "flight log %s: %s; it stops here (%d rows written), the flight goes on",
            self.path, self.failed, self.rows,
        )  # fmt: skip
        for fh in (self._file, self._side):
            if fh is not None:
                with contextlib.suppress(OSError, ValueError):
                    fh.close()
        self._file = None
        self._side = None

    def _drain(self) -> None:
        """Format and write every pending row."""
        assert self._file is not None
        pending, self._pending = self._pending, []
        self._file.write("".join([self._line(rec) for rec in pending]))

    def _line(self, rec: TickRecord) -> str:
        """One CSV row for ``rec`` (writes its sidecar rows, if any, on the way)."""
        nan3 = (math.nan, math.nan, math.nan)
        pos = rec.pos_ned_m
        p = pos.tolist() if pos is not None else nan3
        v = rec.vel_ned_m_s.tolist() if rec.vel_ned_m_s is not None else nan3
        g = rec.goal_ned_m.tolist()
        cmd = rec.command
        c = cmd.vel_ned_m_s.tolist() if cmd is not None else nan3
        dist = math.dist(p, g) if pos is not None else math.nan
        o = rec.obstacles
        # Barrier values and the closest clearance in plain floats (a handful of obstacles).
        h: list[float] = [math.nan] * o.count
        centres: list[list[float]] = o.pos_ned_m.tolist()
        radii: list[float] = o.radius_m.tolist()
        clearance = math.nan
        if pos is not None and o.count:
            d = [math.dist(p, ck) for ck in centres]
            h = [dk * dk - r * r for dk, r in zip(d, radii, strict=True)]
            clearance = min(dk - r for dk, r in zip(d, radii, strict=True))
        # Floats are formatted a segment at a time (one % per segment, NaN -> empty cell):
        # a row has ~80 cells at 50-200 Hz, and a call per cell showed up in the profile.
        seg1 = (*p, *v, rec.yaw_rad, rec.pose_age_s, *g, dist)
        seg2 = (*c, cmd.yaw_rate_rad_s if cmd is not None else math.nan, rec.v1, rec.h_min_m2)
        seg3 = (clearance, rec.late_s, rec.early_s, rec.compute_s)
        seg5 = (rec.filter_tau_s, rec.ident_tau_h_s, rec.ident_tau_v_s, rec.ident_delay_s)
        index = self._index if o.ids == self.obstacle_ids else {k: i for i, k in enumerate(o.ids)}
        seg4: list[float] = []
        for oid in self.obstacle_ids:
            k = index.get(oid)
            if k is None:
                seg4 += (math.nan,) * 5
            else:
                seg4 += (*centres[k], radii[k], h[k])
        head = f"{rec.t_s:.4f},{_cell(rec.state)},{rec.goal_index},{_cell(rec.mode)},"
        line = ",".join((
            head + ("1" if rec.armed else "0"),
            _floats(seg1), _cell(rec.setpoint), _floats(seg2), _cell(rec.phase),
            _cell("|".join(sorted(rec.limits_active))), _floats(seg3), str(rec.overruns),
            _floats(seg5),
        ))  # fmt: skip
        if seg4:
            line += "," + _floats(seg4)
        if index is not self._index or len(o.ids) != len(self.obstacle_ids):
            extra = [
                (oid, centres[k], radii[k], h[k])
                for k, oid in enumerate(o.ids)
                if oid not in self._index
            ]
            if extra:
                self._write_sidecar(rec.t_s, extra)
        return line + "\n"

    def close(self) -> None:
        """Write the pending rows, flush and close (idempotent; a failing disk is logged)."""
        try:
            if self._file is not None:
                self._drain()
                self._file.flush()
                self._file.close()
                self._file = None
            if self._side is not None:
                self._side.close()
                self._side = None
        except OSError as exc:
            self._fail(exc)


def sidecar_path(path: str | Path) -> Path:
    """Where the long-format obstacle rows of the flight log at ``path`` go."""
    p = Path(path)
    return p.with_name(p.stem + ".obstacles.csv")


def _read_sidecar(path: Path, t_s: FloatArray) -> tuple[list[str], FloatArray, FloatArray]:
    """Obstacle ids, centres (N, m, 3; NaN where absent) and radii from a sidecar file."""
    by_id: dict[str, dict[str, tuple[float, float, float, float]]] = {}
    with path.open(newline="", encoding="utf-8") as fh:
        for r in csv.DictReader(fh):
            try:
                row = (float(r["n_m"]), float(r["e_m"]), float(r["d_m"]), float(r["r_m"]))
            except (KeyError, TypeError, ValueError):
                continue  # a torn last row of a log cut short
            by_id.setdefault(r["id"], {})[r["t_s"]] = row
    ids = sorted(by_id)
    pos = np.full((t_s.shape[0], len(ids), 3), np.nan)
    radius = np.zeros(len(ids))
    keys = [f"{float(t):.4f}" for t in t_s]
    for k, oid in enumerate(ids):
        rows = by_id[oid]
        radius[k] = max(v[3] for v in rows.values())
        for n, key in enumerate(keys):
            v = rows.get(key)
            if v is not None:
                pos[n, k] = v[:3]
    return ids, pos, radius


def _col(rows: list[dict[str, str]], name: str) -> FloatArray:
    return np.array([float(r[name]) if r.get(name) else math.nan for r in rows], dtype=np.float64)


def read_trace(path: str | Path) -> Trace:
    """Read a flight log into a `Trace` (rows without a pose are skipped).

    Raises:
        CompanionError: the file is missing, not a flight log, or has no pose at all.
    """
    p = Path(path)
    try:
        with p.open(newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            fields = reader.fieldnames or []
            rows = [r for r in reader if r.get("pos_n_m")]
    except OSError as exc:
        raise CompanionError(f"cannot read flight log {p}: {exc.strerror or exc}") from exc
    missing = [c for c in ("t_s", "pos_n_m", "yaw_rad", "goal_n_m") if c not in fields]
    if missing:
        raise CompanionError(f"{p} is not a flight log (missing columns {', '.join(missing)})")
    if not rows:
        raise CompanionError(f"{p} has no row with a vehicle pose")
    ids: list[str] = []
    for name in fields:
        m = re.fullmatch(r"obs_(.+)_n_m", name)
        if m:
            ids.append(m.group(1))
    t = _col(rows, "t_s")
    pos = np.stack([_col(rows, f"pos_{a}_m") for a in "ned"], axis=1)
    vel = np.stack([_col(rows, f"vel_{a}_m_s") for a in "ned"], axis=1)
    obs = np.zeros((len(rows), len(ids), 3))
    radius = np.zeros(len(ids))
    for k, oid in enumerate(ids):
        for j, a in enumerate("ned"):
            obs[:, k, j] = _col(rows, f"obs_{oid}_{a}_m")
        r = _col(rows, f"obs_{oid}_r_m")
        radius[k] = float(np.nanmax(r)) if np.any(np.isfinite(r)) else 0.0
    goal = np.array([float(rows[-1][f"goal_{a}_m"]) for a in "ned"])
    side = sidecar_path(p)
    if side.exists():
        side_ids, side_pos, side_radius = _read_sidecar(side, t)
        ids += side_ids
        obs = np.concatenate([obs, side_pos], axis=1)
        radius = np.concatenate([radius, side_radius])
    return Trace(
        t_s=t - t[0],
        pos_ned_m=pos,
        vel_ned_m_s=np.nan_to_num(vel),
        yaw_rad=np.nan_to_num(_col(rows, "yaw_rad")),
        obstacle_pos_ned_m=obs,
        obstacle_radius_m=radius,
        obstacle_ids=tuple(ids),
        goal_ned_m=goal,
    )


@dataclass(frozen=True, slots=True)
class ResponseSeries:
    """What identification needs from a flight log, one entry per tick (`read_response`).

    Attributes:
        t_s: Tick times.
        cmd_vel_ned_m_s: The velocity setpoint sent (None: none at that tick).
        vel_ned_m_s: The measured velocity (None: unknown).
        followed: The tick sent a control setpoint while navigating or holding (the autopilot
            was flying our setpoints; the daemon leaves those states when it is not).
    """

    t_s: list[float]
    cmd_vel_ned_m_s: list[tuple[float, float, float] | None]
    vel_ned_m_s: list[tuple[float, float, float] | None]
    followed: list[bool]

    @property
    def flown_ticks(self) -> int:
        """Ticks whose setpoint the autopilot flew."""
        return sum(self.followed)


def _vec(row: dict[str, str], names: tuple[str, str, str]) -> tuple[float, float, float] | None:
    try:
        return (float(row[names[0]]), float(row[names[1]]), float(row[names[2]]))
    except (KeyError, TypeError, ValueError):
        return None


def read_response(path: str | Path) -> ResponseSeries:
    """Read the (setpoint sent, velocity measured) stream of a flight log.

    Raises:
        CompanionError: the file is missing or is not a flight log.
    """
    p = Path(path)
    try:
        with p.open(newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            fields = reader.fieldnames or []
            missing = [
                c
                for c in ("t_s", "state", "setpoint", "vel_n_m_s", "cmd_vn_m_s")
                if c not in fields
            ]
            if missing:
                raise CompanionError(
                    f"{p} is not a flight log (missing columns {', '.join(missing)})"
                )
            out = ResponseSeries([], [], [], [])
            last_t = -math.inf
            for row in reader:
                try:
                    t = float(row["t_s"])
                except (TypeError, ValueError):
                    continue  # a torn last row
                if not t > last_t:
                    continue
                last_t = t
                cmd = _vec(row, ("cmd_vn_m_s", "cmd_ve_m_s", "cmd_vd_m_s"))
                out.t_s.append(t)
                out.cmd_vel_ned_m_s.append(cmd)
                out.vel_ned_m_s.append(_vec(row, ("vel_n_m_s", "vel_e_m_s", "vel_d_m_s")))
                out.followed.append(
                    cmd is not None
                    and row.get("setpoint") == "control"
                    and row.get("state") in ("navigating", "holding")
                )
    except OSError as exc:
        raise CompanionError(f"cannot read flight log {p}: {exc.strerror or exc}") from exc
    return out
