"""The default law's one implementation (`companion.control.kernel`) on both of its backends.

The same functions run as plain Python and, where numba is installed, compiled. Both follow IEEE
arithmetic in the order written, so they must agree bit for bit: command, yaw rate, V, h, phase,
limits and memory, in every phase and for every limit. `SafetyFilter` behind the holonomic law
runs the filter's functions in a second pass and must give the default law's answer exactly.
"""

from __future__ import annotations

import ast
import hashlib
import inspect
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion import frames
from companion.control import kernel
from companion.control.base import VehicleLimits
from companion.control.holonomic import HolonomicBLF, HolonomicMemory, HolonomicParams
from companion.control.keepin import KeepIn
from companion.control.registry import build_law
from companion.control.safety import DefaultLaw, SafetyFilter, SafetyParams
from companion.errors import DependencyError
from companion.types import Goal, Obstacles, VehicleState, vec3

HAVE_NUMBA = kernel.load_compiled() is not None
needs_numba = pytest.mark.skipif(not HAVE_NUMBA, reason="numba not importable")
BACKENDS = ["python", pytest.param("compiled", marks=needs_numba)]


def _laws(
    law: HolonomicParams | None = None,
    safety: SafetyParams | None = None,
    limits: VehicleLimits | None = None,
    keep_in: KeepIn | None = None,
) -> list[object]:
    """The default law on every available backend, then SafetyFilter(HolonomicBLF)."""
    law = law or HolonomicParams()
    safety = safety or SafetyParams()
    lim = limits or VehicleLimits()
    backends = ["python", "compiled"] if HAVE_NUMBA else ["python"]
    out: list[object] = [DefaultLaw(law, safety, lim, keep_in=keep_in, backend=b) for b in backends]
    out.append(SafetyFilter(HolonomicBLF(law, lim, backend="python"), safety, lim, keep_in))
    return out


def _keep_in(kind: int, p: tuple[float, float, float]) -> KeepIn | None:
    """None, a floor, a floor and a box, or a floor and a cylinder, all near ``p``."""
    if kind == 0:
        return None
    floor = KeepIn.floor(max(0.0, -p[2] - 0.5))
    if kind == 1:
        return floor
    if kind == 2:
        lo, hi = (p[0] - 1.0, p[1] - 2.0, p[2] - 3.0), (p[0] + 2.0, p[1] + 0.5, 40.0)
        return floor & KeepIn.box(lo, hi)
    return floor & KeepIn.vertical_cylinder((p[0] + 1.5, p[1]), 2.0, -1.0, -p[2] + 2.0)


def _holonomic(law: HolonomicParams | None = None) -> list[HolonomicBLF]:
    backends = ["python", "compiled"] if HAVE_NUMBA else ["python"]
    return [HolonomicBLF(law, backend=b) for b in backends]


def _assert_same(a, b) -> None:
    (oa, ma), (ob, mb) = a, b
    np.testing.assert_array_equal(oa.command.vel_ned_m_s, ob.command.vel_ned_m_s)
    assert oa.command.yaw_rate_rad_s == ob.command.yaw_rate_rad_s
    da, db = oa.diagnostics, ob.diagnostics
    assert da.phase == db.phase
    assert da.limits_active == db.limits_active
    assert (math.isnan(da.v1) and math.isnan(db.v1)) or da.v1 == db.v1
    np.testing.assert_array_equal(da.h, db.h)
    # DefaultLaw's memory also carries its obstacle-acceleration estimate (FilterMemory); from
    # a memory without history the estimate is zero, so the bits are the generic filter's.
    assert ma.captured == mb.captured


def _step(law, state, obs, goal, captured: bool):
    return law.step(HolonomicMemory(captured), state, obs, goal, 0.02)


def _all_same(laws, state, obs, goal, captured: bool):
    first = _step(laws[0], state, obs, goal, captured)
    for law in laws[1:]:
        _assert_same(first, _step(law, state, obs, goal, captured))
    return first


coord = st.floats(-30.0, 30.0, allow_nan=False)
speed = st.floats(-4.0, 4.0, allow_nan=False)
vec = st.tuples(coord, coord, coord)
vel = st.tuples(speed, speed, speed)


@settings(max_examples=400, deadline=None)
@given(
    p=vec,
    v=vel,
    g=vec,
    yaw=st.floats(-7.0, 7.0),
    goal_yaw=st.floats(-7.0, 7.0),
    obst=st.lists(st.tuples(vec, vel, st.floats(0.0, 8.0)), max_size=40),
    at_centre=st.booleans(),
    near_goal=st.booleans(),
    captured=st.booleans(),
    clip_accel=st.booleans(),
    margin=st.sampled_from([0.0, 0.75]),
    side=st.sampled_from([0.0, 0.5]),
    keep=st.integers(0, 3),
)
def test_every_backend_and_the_generic_filter_give_the_same_bits(
    p, v, g, yaw, goal_yaw, obst, at_centre, near_goal, captured, clip_accel, margin, side, keep
) -> None:
    if near_goal:
        p = (g[0] + 0.1, g[1], g[2])  # inside the capture/release radii
    if at_centre and obst:
        obst[0] = (p, obst[0][1], obst[0][2])  # vehicle exactly at a centre: escape fallback
    law = HolonomicParams(goal_margin_m=margin, saddle_side_speed_m_s=side)
    obs = Obstacles(
        np.array([o[0] for o in obst], dtype=float).reshape(-1, 3),
        np.array([o[1] for o in obst], dtype=float).reshape(-1, 3),
        np.array([o[2] for o in obst], dtype=float),
    )
    state, goal = VehicleState(np.array(p), np.array(v), yaw), Goal(np.array(g), goal_yaw)
    laws = _laws(law, SafetyParams(clip_accel=clip_accel), keep_in=_keep_in(keep, p))
    out, _ = _all_same(laws, state, obs, goal, captured)
    _all_same(_holonomic(law), state, obs, goal, captured)
    # Never NaN, never beyond the limits (v1 may be nan: undefined inside a zone).
    lim = VehicleLimits()
    assert np.isfinite(out.command.vel_ned_m_s).all()
    assert np.linalg.norm(out.command.vel_ned_m_s) <= lim.max_speed_m_s + 1e-9
    assert abs(out.command.yaw_rate_rad_s) <= lim.max_yaw_rate_rad_s


def test_every_phase_and_limit_is_reached_and_agrees() -> None:
    """A seeded sweep that must visit each phase and limit (else the comparison proves little)."""
    rng = np.random.default_rng(7)
    keep_in = KeepIn.floor(1.0) & KeepIn.vertical_cylinder((0.0, 0.0), 7.0, -1.0, 9.0)
    laws = _laws(safety=SafetyParams(clip_accel=True))
    fenced = _laws(safety=SafetyParams(clip_accel=True), keep_in=keep_in)
    holonomic = _holonomic()
    seen_phases: set[str] = set()
    seen_limits: set[str] = set()
    for _ in range(3000):
        m = int(rng.integers(0, 12))
        g = rng.uniform(-5, 5, 3)
        p = g + rng.normal(0, 0.2 if rng.random() < 0.2 else 5.0, 3)
        obs = Obstacles(
            p + rng.normal(0, 3.0, (m, 3)), rng.uniform(-2, 2, (m, 3)), rng.uniform(0.3, 2.5, m)
        )
        if m and rng.random() < 0.3:
            # Obstacle just ahead on the goal line: a saddle of V (the side-step's regime).
            ahead = (g - p) / max(float(np.linalg.norm(g - p)), 1e-9)
            obs.pos_ned_m[0] = p + ahead * (obs.radius_m[0] + rng.uniform(0.02, 0.3))
            obs.vel_ned_m_s[0] = 0.0
        state = VehicleState(p, rng.uniform(-4, 4, 3), float(rng.uniform(-4, 4)))
        goal = Goal(g, float(rng.uniform(-4, 4)))
        captured = bool(rng.random() < 0.5)
        out, _ = _all_same(laws, state, obs, goal, captured)
        _all_same(holonomic, state, obs, goal, captured)
        _all_same(fenced, state, obs, goal, captured)
        seen_phases.add(out.diagnostics.phase)
        seen_limits |= out.diagnostics.limits_active
    assert seen_phases >= {"navigate", "captured", "goal_yield", "escape"}
    assert seen_limits >= {"speed", "yaw_rate", "compensation", "saddle", "cbf", "accel"}


@pytest.mark.parametrize(
    ("where", "value"),
    [
        ("pos", math.nan),
        ("pos", math.inf),
        ("vel", 1e300),
        ("obst_vel", -math.inf),
        ("obst_pos", math.nan),
        ("radius", -0.5),
        ("radius", math.nan),
        ("yaw", math.nan),
    ],
)
def test_invalid_inputs_give_a_hover_on_every_backend(where: str, value: float) -> None:
    p, v = vec3(1.0, 2.0, -3.0), vec3(0.5, 0.0, 0.0)
    op, ov, rad = np.array([[4.0, 2.0, -3.0], [0.0, 9.0, 1.0]]), np.zeros((2, 3)), np.ones(2)
    yaw = 0.2
    if where == "pos":
        p[1] = value
    elif where == "vel":
        v[0] = value
    elif where == "obst_vel":
        ov[1, 2] = value
    elif where == "obst_pos":
        op[0, 0] = value
    elif where == "radius":
        rad[1] = value
    else:
        yaw = value
    state, goal, obs = VehicleState(p, v, yaw), Goal(vec3(9.0, 0.0, -3.0)), Obstacles(op, ov, rad)
    for law in [*_laws(), *_holonomic()]:
        out, memory = _step(law, state, obs, goal, False)
        assert out.diagnostics.phase == "invalid_input"
        np.testing.assert_array_equal(out.command.vel_ned_m_s, np.zeros(3))
        assert out.diagnostics.limits_active == frozenset({"invalid_input"})
        assert np.isnan(out.diagnostics.h).all() and out.diagnostics.h.shape == (2,)
        assert memory == HolonomicMemory(False)


def test_integer_and_strided_arrays_give_the_same_answer() -> None:
    big = np.arange(18.0).reshape(3, 6) - 4.0
    strided = Obstacles(big[:, ::2], np.zeros((3, 3)), np.array([0.5, 0.6, 0.7]))
    state = VehicleState(np.array([0, 0, -2]), np.array([1, 0, 0]), 0)  # integer arrays
    goal = Goal(np.array([10, 0, -2]), 0)
    first = _all_same(_laws(), state, strided, goal, False)
    floats = VehicleState(vec3(0, 0, -2), vec3(1, 0, 0), 0.0)
    copied = Obstacles(np.ascontiguousarray(big[:, ::2]), np.zeros((3, 3)), strided.radius_m)
    _assert_same(first, _step(_laws()[0], floats, copied, Goal(vec3(10, 0, -2)), False))


@pytest.mark.parametrize("backend", BACKENDS)
def test_wrong_shapes_are_refused_not_read_out_of_bounds(backend: str) -> None:
    """The compiled kernel does no bounds checks, so bad shapes must never reach it."""
    law = DefaultLaw(backend=backend)
    goal = Goal(vec3(1.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="3-vectors"):
        _step(law, VehicleState(np.zeros(2), np.zeros(3), 0.0), Obstacles.empty(), goal, False)
    two_columns = Obstacles(np.zeros((2, 2)), np.zeros((2, 3)), np.ones(2))
    with pytest.raises(ValueError, match="3-vectors"):
        _step(law, VehicleState(np.zeros(3), np.zeros(3), 0.0), two_columns, goal, False)


@pytest.mark.parametrize("backend", BACKENDS)
def test_params_replaced_after_construction_are_picked_up(backend: str) -> None:
    law = DefaultLaw(backend=backend)
    state, goal = VehicleState(vec3(0, 0, 0), vec3(0, 0, 0), 0.0), Goal(vec3(20, 0, 0))
    before = _step(law, state, Obstacles.empty(), goal, False)[0].command.vel_ned_m_s
    law.limits = VehicleLimits(max_speed_m_s=0.5)
    after = _step(law, state, Obstacles.empty(), goal, False)[0].command.vel_ned_m_s
    assert np.linalg.norm(before) > 1.0 and np.linalg.norm(after) == pytest.approx(0.5)
    law.params = HolonomicParams(cruise_speed_m_s=0.2)
    slow = _step(law, state, Obstacles.empty(), goal, False)[0].command.vel_ned_m_s
    assert np.linalg.norm(slow) == pytest.approx(0.2, rel=1e-6)
    law.safety = SafetyParams(clip_accel=True)
    law.limits = VehicleLimits(max_accel_m_s2=0.25)
    clipped = _step(law, state, Obstacles.empty(), goal, False)[0]
    assert "accel" in clipped.diagnostics.limits_active


@needs_numba
def test_auto_compiles_where_numba_is_importable_and_python_is_plain() -> None:
    assert build_law("default").backend == "compiled"  # type: ignore[attr-defined]
    law = build_law("default", backend="python")
    assert law.backend == "python"  # type: ignore[attr-defined]
    assert law._fn is kernel.default_law  # type: ignore[attr-defined]


def test_without_numba_auto_runs_plain_python_and_compiled_is_refused(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # Fault injection: an installation where numba cannot be imported.
    monkeypatch.setitem(sys.modules, "numba", None)
    monkeypatch.setattr(kernel, "_compiled", [])
    law = DefaultLaw(backend="auto")
    assert law.backend == "python"
    state, goal = VehicleState(vec3(0, 0, 0), vec3(0, 0, 0), 0.0), Goal(vec3(5, 0, 0))
    out, _ = law.step(law.initial_memory(state, goal), state, Obstacles.empty(), goal, 0.02)
    assert out.command.vel_ned_m_s[0] > 0.5
    with pytest.raises(DependencyError, match=r"blf-companion\[fast\]"):
        DefaultLaw(backend="compiled")
    with pytest.raises(ValueError, match="unknown backend"):
        HolonomicBLF(backend="fast")


@needs_numba
def test_a_read_only_install_compiles_in_memory(monkeypatch: pytest.MonkeyPatch) -> None:
    # Fault injection: numba finds no writable cache location (systemd's ProtectSystem=strict
    # without NUMBA_CACHE_DIR) and refuses cache=True.
    import numba

    real_njit = numba.njit
    calls: list[bool] = []

    def njit(*args: object, **kwargs: object) -> object:
        calls.append(bool(kwargs.get("cache")))
        if kwargs.get("cache"):
            raise RuntimeError("cannot cache function: no locator available")
        return real_njit(*args, **kwargs)

    monkeypatch.setattr(numba, "njit", njit)
    monkeypatch.setattr(kernel, "_compiled", [])
    fn = kernel.load_compiled()
    assert fn is not None and calls == [True, False]
    assert DefaultLaw(backend="compiled").backend == "compiled"


def test_the_kernel_carries_the_hash_of_the_angle_wrap_it_compiles_in() -> None:
    digest = hashlib.sha256(inspect.getsource(frames.wrap_pi).encode()).hexdigest()
    assert digest == kernel.WRAP_PI_SOURCE_SHA256, (
        f"frames.wrap_pi changed: set kernel.WRAP_PI_SOURCE_SHA256 = {digest!r} (changing "
        "kernel.py is what makes numba's caches recompile the kernel)"
    )


def test_kernel_module_is_pure() -> None:
    """No I/O, clocks or logging in the kernel (ARCHITECTURE.md: pure core)."""
    tree = ast.parse(Path(kernel.__file__).read_text(encoding="utf-8"))
    roots = {
        alias.name.split(".")[0] if not alias.name.startswith("companion") else alias.name
        for node in ast.walk(tree)
        if isinstance(node, ast.Import | ast.ImportFrom)
        for alias in (
            node.names if isinstance(node, ast.Import) else [ast.alias(node.module or "")]
        )
    }
    assert roots <= {
        "__future__", "math", "collections", "typing", "numpy", "numba", "companion.errors",
        "companion.frames", "companion.types",
    }  # fmt: skip
