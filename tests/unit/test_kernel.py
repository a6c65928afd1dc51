"""The compiled kernel of the default law against its pure-Python reference.

The reference is `SafetyFilter` with ``compiled=False`` on its scalar path (numpy thresholds
out of reach), which test_safety.py checks against the generic wrapper path. The kernel is a
line-by-line port, so the two must agree bit for bit: command, yaw rate, V, h, phase, limits
and memory.
"""

from __future__ import annotations

import ast
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.control import kernel
from companion.control.base import VehicleLimits
from companion.control.holonomic import HolonomicBLF, HolonomicMemory, HolonomicParams
from companion.control.registry import build_law
from companion.control.safety import SafetyFilter, SafetyParams
from companion.types import Goal, Obstacles, VehicleState, vec3

NEVER = 10**9

pytestmark = pytest.mark.skipif(kernel.load_kernel() is None, reason="numba not importable")


def _pair(
    law: HolonomicParams | None = None,
    safety: SafetyParams | None = None,
    limits: VehicleLimits | None = None,
) -> tuple[SafetyFilter, SafetyFilter]:
    law = law or HolonomicParams()
    safety = safety or SafetyParams()
    lim = limits or VehicleLimits()
    compiled = SafetyFilter(HolonomicBLF(law, lim), safety, lim)
    ref_law = HolonomicParams(**{**_fields(law), "numpy_min_obstacles": NEVER})
    ref_safety = SafetyParams(
        **{**_fields(safety), "numpy_min_obstacles": NEVER, "compiled": False}
    )
    reference = SafetyFilter(HolonomicBLF(ref_law, lim), ref_safety, lim)
    assert compiled.backend == "compiled" and reference.backend == "python"
    return compiled, reference


def _fields(obj: object) -> dict[str, object]:
    return {name: getattr(obj, name) for name in obj.__dataclass_fields__}  # type: ignore[attr-defined]


def _assert_same(a, b) -> None:
    (oa, ma), (ob, mb) = a, b
    np.testing.assert_array_equal(oa.command.vel_ned_m_s, ob.command.vel_ned_m_s)
    assert oa.command.yaw_rate_rad_s == ob.command.yaw_rate_rad_s
    da, db = oa.diagnostics, ob.diagnostics
    assert da.phase == db.phase
    assert da.limits_active == db.limits_active
    assert (math.isnan(da.v1) and math.isnan(db.v1)) or da.v1 == db.v1
    np.testing.assert_array_equal(da.h, db.h)
    assert ma == mb


def _step(law: SafetyFilter, state, obs, goal, captured: bool):
    return law.step(HolonomicMemory(captured), state, obs, goal, 0.02)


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
)
def test_compiled_kernel_equals_the_python_reference(
    p, v, g, yaw, goal_yaw, obst, at_centre, near_goal, captured, clip_accel, margin, side
) -> None:
    if near_goal:
        p = (g[0] + 0.1, g[1], g[2])  # inside the capture/release radii
    if at_centre and obst:
        obst[0] = (p, obst[0][1], obst[0][2])  # vehicle exactly at a centre: escape fallback
    compiled, reference = _pair(
        HolonomicParams(goal_margin_m=margin, saddle_side_speed_m_s=side),
        SafetyParams(clip_accel=clip_accel),
    )
    obs = Obstacles(
        np.array([o[0] for o in obst], dtype=float).reshape(-1, 3),
        np.array([o[1] for o in obst], dtype=float).reshape(-1, 3),
        np.array([o[2] for o in obst], dtype=float),
    )
    state, goal = VehicleState(np.array(p), np.array(v), yaw), Goal(np.array(g), goal_yaw)
    _assert_same(
        _step(compiled, state, obs, goal, captured), _step(reference, state, obs, goal, captured)
    )


def test_every_phase_and_limit_is_reached_and_agrees() -> None:
    """A seeded sweep that must visit each phase and limit (else the comparison proves little)."""
    rng = np.random.default_rng(7)
    compiled, reference = _pair(safety=SafetyParams(clip_accel=True))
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
        a = _step(compiled, state, obs, goal, captured)
        _assert_same(a, _step(reference, state, obs, goal, captured))
        seen_phases.add(a[0].diagnostics.phase)
        seen_limits |= a[0].diagnostics.limits_active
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
def test_invalid_inputs_give_the_reference_hover(where: str, value: float) -> None:
    compiled, reference = _pair()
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
    a = _step(compiled, state, obs, goal, False)
    b = _step(reference, state, obs, goal, False)
    assert a[0].diagnostics.phase == b[0].diagnostics.phase == "invalid_input"
    np.testing.assert_array_equal(a[0].command.vel_ned_m_s, np.zeros(3))
    assert a[0].diagnostics.limits_active == b[0].diagnostics.limits_active
    assert np.isnan(a[0].diagnostics.h).all() and a[0].diagnostics.h.shape == (2,)


def test_arrays_the_kernel_cannot_take_go_to_the_reference() -> None:
    """Integer or non-contiguous arrays: same answer as the reference, no crash."""
    compiled, reference = _pair()
    big = np.arange(18.0).reshape(3, 6) - 4.0
    obs = Obstacles(big[:, ::2], np.zeros((3, 3)), np.array([0.5, 0.6, 0.7]))  # strided view
    state = VehicleState(np.array([0, 0, -2]), np.array([1, 0, 0]), 0)  # integer arrays
    goal = Goal(np.array([10, 0, -2]), 0)
    _assert_same(
        _step(compiled, state, obs, goal, False), _step(reference, state, obs, goal, False)
    )


def test_wrong_shapes_are_not_read_out_of_bounds() -> None:
    """The kernel does no bounds checks, so bad shapes must never reach it."""
    compiled, reference = _pair()
    state = VehicleState(np.zeros(2), np.zeros(3), 0.0)
    goal = Goal(vec3(1.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        _step(reference, state, Obstacles.empty(), goal, False)
    with pytest.raises(ValueError):
        _step(compiled, state, Obstacles.empty(), goal, False)


def test_params_changed_after_construction_are_picked_up() -> None:
    compiled, _ = _pair()
    state, goal = VehicleState(vec3(0, 0, 0), vec3(0, 0, 0), 0.0), Goal(vec3(20, 0, 0))
    before = _step(compiled, state, Obstacles.empty(), goal, False)[0].command.vel_ned_m_s
    compiled.limits = VehicleLimits(max_speed_m_s=0.5)
    after = _step(compiled, state, Obstacles.empty(), goal, False)[0].command.vel_ned_m_s
    assert np.linalg.norm(before) > 1.0 and np.linalg.norm(after) == pytest.approx(0.5)


def test_the_default_law_is_compiled_and_can_be_switched_off() -> None:
    assert build_law("default").backend == "compiled"  # type: ignore[attr-defined]
    assert build_law("default", safety=SafetyParams(compiled=False)).backend == "python"  # type: ignore[attr-defined]


def test_without_numba_the_law_falls_back_to_the_reference(monkeypatch: pytest.MonkeyPatch) -> None:
    # Fault injection: an installation where numba cannot be imported.
    monkeypatch.setitem(sys.modules, "numba", None)
    monkeypatch.setattr(kernel, "_compiled", [])
    law = SafetyFilter(HolonomicBLF())
    assert law.backend == "python"
    state, goal = VehicleState(vec3(0, 0, 0), vec3(0, 0, 0), 0.0), Goal(vec3(5, 0, 0))
    out, _ = law.step(law.initial_memory(state, goal), state, Obstacles.empty(), goal, 0.02)
    assert out.command.vel_ned_m_s[0] > 0.5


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
    fn = kernel.load_kernel()
    assert fn is not None and calls == [True, False]
    law = SafetyFilter(HolonomicBLF())
    assert law.backend == "compiled"


def test_kernel_module_is_pure() -> None:
    """No I/O, clocks or logging in the kernel (ARCHITECTURE.md: pure core)."""
    tree = ast.parse(Path(kernel.__file__).read_text(encoding="utf-8"))
    roots = {
        alias.name.split(".")[0]
        for node in ast.walk(tree)
        if isinstance(node, ast.Import | ast.ImportFrom)
        for alias in (
            node.names if isinstance(node, ast.Import) else [ast.alias(node.module or "")]
        )
    }
    assert roots <= {"__future__", "math", "collections", "typing", "numpy", "numba"}
