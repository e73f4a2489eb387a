"""The paper's central claim, where docs/reproduction.md says it holds and where it says it fails.

A plan of the MIQPCC at Δ promises a joint violation rate of at most Δ.  docs/reproduction.md
says this holds for the sliding box at every Δ of Table II under both replays, and fails
for the dual manipulators under the exact replay at every Δ of Table III, and for the
cartpole under the exact replay (every Δ) and under the ε-consistent replay at Δ = 0.02.
Each case is judged by an exact (Clopper-Pearson) bound on a fixed seed:

- "holds": the one-sided 95 % upper bound of the rate is at most Δ (so the sample shows
  the rate below Δ, not only a point estimate below it);
- "fails": the one-sided 95 % lower bound is above Δ.

The plans are the session's reference solves (tests/conftest.py).
"""

from __future__ import annotations

import pytest

from sdlcs.api import plan_from_result
from sdlcs.evaluation.montecarlo import clopper_pearson, evaluate


def _plan(solved, system, delta):
    c, r = solved(system, delta)
    return plan_from_result(c, r)


def _bounds(plan, samples, replay):
    ev = evaluate(plan, samples, seed=0, replay=replay)
    lo, hi = clopper_pearson(ev.violations, samples, 0.90)  # each side one-sided 95 %
    return ev, lo, hi


@pytest.mark.parametrize("replay", ["exact", "eps-consistent"])
@pytest.mark.parametrize("delta", [0.5, 0.1, 0.01, 0.002])
def test_sliding_box_meets_delta(solved, delta, replay):
    # 5000 samples: enough that no violation at all bounds the rate below the smallest Δ (0.002)
    ev, lo, hi = _bounds(_plan(solved, "sliding_box", delta), 5000, replay)
    assert hi <= delta, f"Δ = {delta}, {replay}: {ev.violations}/5000, upper bound {hi:.4g}"
    assert ev.lcp_unsolved == 0


@pytest.mark.parametrize("delta", [0.5, pytest.param(0.4, marks=pytest.mark.slow), 0.3,
                                   pytest.param(0.2, marks=pytest.mark.slow)])
def test_dual_manipulators_exceed_delta_under_the_exact_replay(solved, delta):
    ev, lo, hi = _bounds(_plan(solved, "dual_manipulators", delta), 1000, "exact")
    assert lo > delta, f"Δ = {delta}: {ev.violations}/1000, lower bound {lo:.4g}"


@pytest.mark.parametrize("delta", [0.5, 0.1, pytest.param(0.2, marks=pytest.mark.slow),
                                   pytest.param(0.02, marks=pytest.mark.slow)])
def test_cartpole_exceeds_delta_under_the_exact_replay(solved, delta):
    ev, lo, hi = _bounds(_plan(solved, "cartpole", delta), 300, "exact")
    assert lo > delta, f"Δ = {delta}: {ev.violations}/300, lower bound {lo:.4g}"


def test_cartpole_exceeds_the_smallest_delta_under_the_eps_consistent_replay(solved):
    ev, lo, hi = _bounds(_plan(solved, "cartpole", 0.02), 2000, "eps-consistent")
    assert lo > 0.02, f"{ev.violations}/2000, lower bound {lo:.4g}"
