"""``training.omega_weights`` in a protocol: the resolver score's weights reach the unit's method
config, and at the default (1, 1) they are left out of the unit's spec, so older units keep
their ids."""

from __future__ import annotations

import pytest


def _mega_unit(overrides: dict):
    from megadagger.experiments.protocol import load_protocol
    from megadagger.experiments.runner import plan_units

    p = load_protocol("method-comparison", "tiny", {"tracks": ["twin-straights"],
                                                    "training.rollouts": 2, **overrides})
    return next(pu.unit for pu in plan_units(p)
                if pu.unit.kind == "train" and pu.unit.method == "mega-dagger" and pu.unit.trial == 0)


def test_weights_reach_the_method_config_and_change_the_unit_id():
    from megadagger.experiments.units import _method_config

    plain = _mega_unit({})
    same = _mega_unit({"training.omega_weights": [1.0, 1.0]})
    safety_only = _mega_unit({"training.omega_weights": [1.0, 0.0]})
    assert "omega_weights" not in plain.spec["training"]
    assert same.uid == plain.uid  # the default is left out of the id
    assert safety_only.spec["training"]["omega_weights"] == [1.0, 0.0]
    assert safety_only.uid != plain.uid
    assert _method_config(safety_only).omega_weights == (1.0, 0.0)
    assert _method_config(plain).omega_weights == (1.0, 1.0)


def test_bad_weights_are_refused_by_the_method_rule():
    from megadagger.experiments.protocol import TrainingSpec

    with pytest.raises(ValueError, match="omega_weights"):
        TrainingSpec(omega_weights=(0.0, 0.0))
    with pytest.raises(ValueError, match="omega_weights"):
        TrainingSpec(omega_weights=(-1.0, 1.0))
