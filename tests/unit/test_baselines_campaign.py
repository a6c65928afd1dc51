"""Seeded methods campaign: the default and the baselines on 50 standard and 50 stress scenarios.

Counts measured with these seeds; each changes if its method (or the scenario families, the
plants or the simulator) breaks. The default must never collide here; the potential field,
which ignores the autopilot's lag, must collide on the lagged plant, in exactly the scenarios
measured, and every one of those collisions must be avoidable by the oracle's manoeuvres.
"""

from __future__ import annotations

import time

import pytest

from companion import campaign
from companion.control.registry import baseline_laws

N = 50
SEED = 2026

# (suite, law, plant) -> scenarios that collided, measured.
EXPECTED_COLLISIONS = {
    ("standard", "apf", "lagged"): (6, 14, 22, 29, 39),
    ("stress", "apf", "lagged"): (14, 40, 43),
}


def _suite(name: str) -> list[campaign.Scenario]:
    return campaign.generate(N, SEED) if name == "standard" else campaign.generate_stress(N, SEED)


@pytest.mark.campaign
@pytest.mark.parametrize("suite", ["standard", "stress"])
def test_default_and_apf_counts(suite):
    scenarios = _suite(suite)
    # The lagged runs are the informative ones (the potential field is safe on the kinematic
    # plant, 0.3 m clearance; the default's kinematic standard runs are test_campaign.py's).
    cells = [("default", "lagged"), ("apf", "lagged")]
    if suite == "stress":
        cells.append(("default", "kinematic"))
    for law, plant in cells:
        outs = [
            campaign.run_one(sc, law, plant, clock=time.perf_counter, classify=True)
            for sc in scenarios
        ]
        (row,) = campaign.method_stats(outs)
        hit = tuple(o.index for o in outs if o.summary.collisions)
        assert hit == EXPECTED_COLLISIONS.get((suite, law, plant), ()), (law, plant)
        assert row.avoidable == len(hit)  # every one had an escape
        assert row.reached == N and row.stuck == 0, (law, plant)
        assert row.step_median_s > 0.0 and row.step_p99_s >= row.step_median_s
        if law == "default":
            assert row.collided == 0 and row.min_clearance_m > 0.03


@pytest.mark.campaign
@pytest.mark.skipif("nmpc" not in baseline_laws(), reason="needs the bench extra (CasADi)")
def test_nmpc_reaches_without_collision_and_costs_far_more_than_the_default():
    sc = campaign.generate_stress(2, SEED)[1]
    outs = [
        campaign.run_one(sc, law, "lagged", clock=time.process_time) for law in ("default", "nmpc")
    ]
    rows = campaign.method_stats(outs)
    nmpc = rows[1]
    assert nmpc.law == "nmpc" and nmpc.reached == 1 and nmpc.collided == 0
    assert nmpc.min_clearance_m > 0.0
    assert nmpc.step_ratio > 50.0  # IPOPT per tick against a few microseconds
