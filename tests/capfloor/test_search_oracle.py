"""The oracle's budget and allocation terms reproduce the figures they were calibrated on."""

from __future__ import annotations

import math

import pytest

from capfloor.search import PAPER_CURVE, OracleBackend


def _uniform(o: OracleBackend, params: float, steps: float) -> float:
    return o.success(o.vision_share * params, (1 - o.vision_share) * params, steps)


def test_budget_term_matches_the_tabletop_figures():
    o = OracleBackend()
    # 0.09M learns nothing in 1,500 steps and reaches its asymptote by 12,000.
    assert _uniform(o, 0.09e6, 1500) < 0.01
    assert _uniform(o, 0.09e6, 12000) == pytest.approx(o.true_success(0.09e6))
    # 0.54M: 47-60% at 1.5k against 88-96% at 12k, a ratio of 0.49-0.68.
    ratio = _uniform(o, 0.54e6, 1500) / _uniform(o, 0.54e6, 12000)
    assert 0.49 <= ratio <= 0.68
    # 0.24M: 30-40% at 1.5k, so well below the 0.54M's ratio.
    assert _uniform(o, 0.24e6, 1500) / _uniform(o, 0.24e6, 12000) < ratio
    # A doubled budget helps a lot when short and nothing once trained out.
    assert _uniform(o, 0.24e6, 3000) - _uniform(o, 0.24e6, 1500) > 0.2
    assert _uniform(o, 0.24e6, 24000) - _uniform(o, 0.24e6, 12000) < 0.001


def test_allocation_term_matches_the_paper_vision_ablation():
    o = OracleBackend()
    total = 0.99e6
    # Vision 0.49M -> 0.13M at the same total costs 1.41 points (the paper's seed-replicated delta).
    balanced = o.success(0.49e6, total - 0.49e6)
    starved = o.success(0.13e6, total - 0.13e6)
    assert balanced - starved == pytest.approx(0.0141, abs=0.001)
    # Vision shares of 50-80% land in the paper's flat 96.3-96.8 band.
    for share in (0.5, 0.6, 0.7, 0.8):
        assert 0.963 <= o.success(share * total, (1 - share) * total) <= 0.968
    # Hence a head-light split beats the uniform one at equal total (shrink the head, not the eyes).
    assert o.effective_params(0.8, 0.2) > o.effective_params(0.6, 0.4) > o.effective_params(0.4, 0.6)


def test_default_oracle_is_the_paper_curve_and_the_knobs_and_budget_reach_it(tmp_path):
    o = OracleBackend(seed_sd=0.0)
    for params, success in PAPER_CURVE:
        cand = o.describe({"width": (params / o.base_params) ** 0.5})
        assert o.train(cand, 0, tmp_path)["success"] == pytest.approx(success, abs=1e-6)
    uniform = o.describe({"width": 0.8})
    light = o.describe({"width": 0.8, "head_width": 0.5, "keypoints": 1.0})
    assert light.params < uniform.params and light.head_params < uniform.head_params
    assert light.vision_params == pytest.approx(uniform.vision_params, abs=1)
    short = OracleBackend(seed_sd=0.0, steps=1500)
    once, twice = short.describe({"width": 0.6}), short.describe({"width": 0.6}, budget=2.0)
    assert (once.steps, twice.steps) == (1500, 3000)
    assert short.train(twice, 0, tmp_path)["success"] > short.train(once, 0, tmp_path)["success"] + 0.1
    # A short budget moves the true floor: doubling it more than halves the params needed for 60%.
    assert short.floor_at(0.6, 3000) < short.floor_at(0.6, 1500) / 2 < math.inf
