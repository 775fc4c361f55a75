"""The table3-novices protocol: the authors' Table III rows, one HG-DAgger + filter novice per expert."""

from __future__ import annotations

from megadagger.experiments import load_protocol, plan_units
from megadagger.experiments.units import _method_config


def test_one_novice_per_expert_at_400_rollouts_paired_by_trial() -> None:
    plan = plan_units(load_protocol("table3-novices", "paper"))
    assert len(plan) == 5 * 5 and len({pu.unit.uid for pu in plan}) == 25
    seen = set()
    for pu in plan:
        cfg = _method_config(pu.unit)
        tr = pu.unit.spec["training"]
        assert (pu.unit.method, cfg.experts) == ("hg-dagger-filter", "single")
        assert (tr["rollouts"], tr["checkpoint_every"]) == (400, 100)  # scored at checkpoint 400
        assert pu.unit.seed == pu.unit.trial
        assert pu.arm == f"expert-{cfg.single_expert + 1}"
        seen.add((cfg.single_expert, pu.unit.trial))
    assert seen == {(k, t) for k in range(5) for t in range(5)}


def test_under_the_authors_code_the_novices_learn_from_the_literal_trigger() -> None:
    plan = plan_units(load_protocol("table3-novices", "paper", {"fidelity": "authors-code"}))
    assert {pu.unit.spec["experts"]["beside_min_angle"] for pu in plan} == {0.0}
    default = plan_units(load_protocol("table3-novices", "paper"))
    assert {pu.unit.spec["experts"].get("beside_min_angle") for pu in default} == {None}  # the default
