"""The sanity-rows protocol: each expert alone, BC pooled over all experts, and a perfect-expert oracle.

Planned, not run: the plan must train exactly the intended configuration in every arm, pair the
arms by trial, and leave method-comparison's committed unit ids as they are.
"""

from __future__ import annotations

import pytest

from megadagger.experiments import ProtocolError, load_protocol, plan_units
from megadagger.experiments.units import _method_config


def _plan(profile: str = "paper"):
    return plan_units(load_protocol("sanity-rows", profile))


def test_each_arm_trains_what_it_says() -> None:
    plan = _plan()
    # 2 tracks x 5 trials x (3 baseline + 4 other experts + BC pooled + oracle)
    assert len(plan) == 2 * 5 * 9 and len({pu.unit.uid for pu in plan}) == len(plan)
    assert all(pu.unit.seed == pu.unit.trial for pu in plan)  # paired by trial
    hgf = {}
    for pu in plan:
        cfg = _method_config(pu.unit)
        ex = pu.unit.spec["experts"]
        if pu.unit.method == "hg-dagger-filter" and pu.arm != "oracle":
            assert cfg.experts == "single" and ex["p_undesired"] == 0.5
            hgf.setdefault(pu.arm, set()).add(cfg.single_expert)
        elif pu.arm == "oracle":
            assert (pu.unit.method, cfg.experts, cfg.single_expert, ex["p_undesired"]) == \
                ("hg-dagger-filter", "single", 0, 0.0)
        elif pu.unit.method == "bc":
            assert cfg.experts == ("round_robin" if pu.arm == "bc-pooled" else "single")
            assert ex["p_undesired"] == 0.5 and cfg.single_expert == 0
        else:
            assert (pu.arm, pu.unit.method, cfg.experts) == ("baseline", "mega-dagger", "round_robin")
    # HG-DAgger + filter on each of the five experts alone, expert 1 in the baseline arm
    assert hgf == {"baseline": {0}, "expert-2": {1}, "expert-3": {2}, "expert-4": {3}, "expert-5": {4}}


def test_the_baseline_arm_is_method_comparisons_units_with_their_committed_ids() -> None:
    plan = _plan()
    mc = {(pu.unit.track, pu.unit.method, pu.unit.trial): pu.unit.uid
          for pu in plan_units(load_protocol("method-comparison", "paper"))}
    base = [pu for pu in plan if pu.arm == "baseline"]
    assert len(base) == 2 * 5 * 3
    assert all(pu.unit.uid == mc[(pu.unit.track, pu.unit.method, pu.unit.trial)] for pu in base)
    # single_expert at its default stays out of the ids; another value is in them
    assert all("single_expert" not in pu.unit.spec["training"] for pu in base)
    assert {pu.unit.spec["training"].get("single_expert") for pu in plan if pu.arm.startswith("expert-")} \
        == {1, 2, 3, 4}
    first = next(pu for pu in base if pu.unit.track == "twin-straights" and pu.unit.method == "mega-dagger")
    assert first.unit.uid == "train-mega-dagger-t0-23540117f9ad"  # the committed unit


def test_quick_and_tiny_profiles_plan_every_arm_once_per_trial() -> None:
    quick = _plan("quick")
    assert len(quick) == 2 * 9 and {pu.unit.track for pu in quick} == {"twin-straights"}
    assert {pu.unit.spec["training"]["rollouts"] for pu in quick} == {150}
    assert len(_plan("tiny")) == 9


def test_single_expert_out_of_range_names_the_field() -> None:
    with pytest.raises(ProtocolError, match="single_expert is 5"):
        load_protocol("sanity-rows", "paper", {"training.single_expert": 5})
    with pytest.raises(ProtocolError, match="training.single_expert is 5"):
        load_protocol("method-comparison", "paper", {"training.single_expert": 5})
    assert load_protocol("method-comparison", "paper", {"training.single_expert": 4}).training.single_expert == 4
    with pytest.raises(ProtocolError, match=r"expert-2\).training: single_expert is 1"):
        load_protocol("sanity-rows", "paper", {"experts.count": 1})
