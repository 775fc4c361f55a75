"""Importing a PyTorch state dict trained elsewhere (``megadagger.il.torch_import``,
``megadagger import-policy``) and ``megadagger evaluate --rules``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn
from typer.testing import CliRunner

from megadagger.cli.main import app
from megadagger.il.policy import MLPPolicy, PolicyLoadError
from megadagger.il.torch_import import import_state_dict

runner = CliRunner()


class AgentLike(nn.Module):
    """The layout of the authors' AgentPolicyMLP: ``self.mlp = nn.Sequential(Linear, ReLU, ...)``."""

    def __init__(self, sizes: tuple[int, ...]) -> None:
        super().__init__()
        mods: list[nn.Module] = []
        for a, b in zip(sizes[:-1], sizes[1:], strict=True):
            mods += [nn.Linear(a, b), nn.ReLU()]
        self.mlp = nn.Sequential(*mods[:-1])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.mlp(x)


def _saved(tmp_path: Path, module: nn.Module, name: str = "iter_400_model.pkl") -> Path:
    f = tmp_path / name
    torch.save(module.state_dict(), f)
    return f


def test_imported_policy_computes_what_the_source_network_computes(tmp_path):
    torch.manual_seed(0)
    src = AgentLike((108, 256, 256, 2))
    pol = import_state_dict(_saved(tmp_path, src))
    assert (pol.obs_dim, pol.hidden, pol.act_dim) == (108, (256, 256), 2)
    x = torch.randn(64, 108) * 5
    with torch.no_grad():
        want = src(x).numpy()
    np.testing.assert_allclose(pol.predict(x.numpy()), want, rtol=1e-6, atol=1e-6)


def test_layers_are_taken_in_numeric_index_order_past_ten(tmp_path):
    # 7 Linear layers: indices 0, 2, ..., 12; a string sort would put 10 and 12 before 2
    torch.manual_seed(1)
    src = AgentLike((5, 9, 8, 7, 6, 5, 4, 3))
    pol = import_state_dict(_saved(tmp_path, src))
    assert pol.hidden == (9, 8, 7, 6, 5, 4)
    x = torch.randn(16, 5)
    with torch.no_grad():
        np.testing.assert_allclose(pol.predict(x.numpy()), src(x).numpy(), rtol=1e-6, atol=1e-6)


def test_unprefixed_sequential_and_double_precision_are_read_and_recorded(tmp_path):
    torch.manual_seed(2)
    seq = nn.Sequential(nn.Linear(4, 3), nn.ReLU(), nn.Linear(3, 2)).double()
    f = _saved(tmp_path, seq, "net.pt")
    pol = import_state_dict(f)
    src = pol.train_config["imported_from"]
    assert src["prefix"] == "" and src["dtype"] == ["float64"] and src["file"] == "net.pt"
    import hashlib

    assert src["sha256"] == hashlib.sha256(f.read_bytes()).hexdigest()
    x = torch.randn(8, 4, dtype=torch.float64)
    with torch.no_grad():
        np.testing.assert_allclose(pol.predict(x.numpy()), seq(x).numpy(), rtol=1e-5, atol=1e-6)
    assert pol.layers[0].weight.dtype == torch.float32


class _Planted:
    """Unpickling this would run ``_plant`` (what a hostile checkpoint could do)."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (_plant, (self.marker,))


def _plant(marker: str) -> None:  # pragma: no cover - must never run
    Path(marker).write_text("ran")


def test_a_checkpoint_holding_pickled_objects_is_refused_without_running_them(tmp_path):
    marker = tmp_path / "marker"
    f = tmp_path / "evil.pkl"
    torch.save({"mlp.0.weight": torch.zeros(2, 3), "mlp.0.bias": torch.zeros(2),
                "extra": _Planted(str(marker))}, f)
    with pytest.raises(PolicyLoadError, match="weights_only=True") as e:
        import_state_dict(f)
    assert str(f) in str(e.value)
    assert not marker.exists()


def _state(**over):
    s = {"mlp.0.weight": torch.zeros(4, 3), "mlp.0.bias": torch.zeros(4),
         "mlp.2.weight": torch.zeros(2, 4), "mlp.2.bias": torch.zeros(2)}
    s.update(over)
    return {k: v for k, v in s.items() if v is not None}


@pytest.mark.parametrize(("state", "needle"), [
    (_state(**{"mlp.2.weight": torch.zeros(2, 5)}), "layer mlp.2 takes 5 inputs but the layer before it gives 4"),
    (_state(**{"mlp.2.bias": None}), "'mlp.2.bias' is missing"),
    (_state(**{"mlp.0.weight": torch.full((4, 3), float("nan"))}), "'mlp.0.weight' holds NaN"),
    (_state(**{"mlp.0.weight": torch.zeros(4, 3, dtype=torch.int64)}), "not floating point"),
    (_state(**{"mlp.1.weight": torch.zeros(4)}), "layer mlp.1 has no bias"),
    (_state(**{"net.4.weight": torch.zeros(2, 2), "net.4.bias": torch.zeros(2)}), "several prefixes"),
    (_state(**{"mlp.0.running_mean": torch.zeros(4)}), "'mlp.0.running_mean' is not"),
    (_state(**{"mlp.0.bias": torch.zeros(3)}), "is not a Linear layer"),
    ({}, "(empty)"),
    ([torch.zeros(2)], "got list"),
])
def test_malformed_state_dicts_name_the_file_and_key(tmp_path, state, needle):
    f = tmp_path / "bad.pt"
    torch.save(state, f)
    with pytest.raises(PolicyLoadError) as e:
        import_state_dict(f)
    assert str(f) in str(e.value) and needle in str(e.value)


def test_a_file_torch_cannot_read_is_refused(tmp_path):
    f = tmp_path / "notes.pkl"
    f.write_text("not a checkpoint")
    with pytest.raises(PolicyLoadError, match="not a PyTorch state dict"):
        import_state_dict(f)
    with pytest.raises(PolicyLoadError, match="no such file"):
        import_state_dict(tmp_path / "absent.pkl")


def test_cli_import_then_evaluate_round_trip(tmp_path):
    torch.manual_seed(3)
    src = AgentLike((108, 16, 2))
    f = _saved(tmp_path, src)
    out = tmp_path / "imported"
    r = runner.invoke(app, ["import-policy", str(f), "--out", str(out)])
    assert r.exit_code == 0, r.output
    card = json.loads((out / "policy.json").read_text())
    assert card["observation"]["step"] == 10 and card["observation"]["dim"] == 108
    assert card["training"]["imported_from"]["prefix"] == "mlp"
    loaded = MLPPolicy.load(out)
    x = torch.randn(4, 108)
    with torch.no_grad():
        np.testing.assert_allclose(loaded.predict(x.numpy()), src(x).numpy(), rtol=1e-6, atol=1e-6)
    r = runner.invoke(app, ["evaluate", "--policy", str(out), "--rollouts", "2", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["n"] == 2


def test_cli_import_refuses_an_input_size_the_observation_does_not_have(tmp_path):
    f = _saved(tmp_path, AgentLike((54, 8, 2)))
    r = runner.invoke(app, ["import-policy", str(f), "--out", str(tmp_path / "o")])
    assert r.exit_code != 0
    assert "takes 54 inputs" in r.output and "has 108" in r.output
    r = runner.invoke(app, ["import-policy", str(f), "--out", str(tmp_path / "o"), "--step", "20"])
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "o" / "policy.json").read_text())["observation"]["dim"] == 54


def test_evaluate_rules_pass_every_rule_of_the_rescore_through(monkeypatch, tmp_path):
    import megadagger.scenarios as scenarios
    from megadagger.experiments.rescore import rule_kwargs

    seen = {}
    real = scenarios.evaluate

    def spy(ctl, tr, n, seed, **kw):
        seen.update(kw)
        return real(ctl, tr, n, seed, **kw)

    monkeypatch.setattr(scenarios, "evaluate", spy)
    torch.manual_seed(4)
    f = _saved(tmp_path, AgentLike((54, 8, 2)))
    pol = tmp_path / "p"
    assert runner.invoke(app, ["import-policy", str(f), "--out", str(pol), "--step", "20"]).exit_code == 0
    r = runner.invoke(app, ["evaluate", "--policy", str(pol), "--rollouts", "2", "--rules", "authors",
                            "--json"])
    assert r.exit_code == 0, r.output
    want = rule_kwargs("authors")
    assert seen["counting"] == "authors" and seen["starts"] == want["starts"] == "authors"
    assert seen["opponent_slow_episodes"] == want["opponent_slow_episodes"] > 0
    p = seen["params"]
    assert (p.overtake_rule, p.collision_model) == ("opponent_lidar", "ittc")
    assert p.observation.step == 20 and p.observation.dim == 54  # the card's layout, kept
    assert json.loads(r.stdout)["rules"] == "authors"


def test_evaluate_rules_refuse_a_contradicting_counting_and_unknown_rules():
    r = runner.invoke(app, ["evaluate", "--rules", "paper", "--counting", "authors", "-n", "1"])
    assert r.exit_code != 0 and "counts the 'ours' way" in r.output
    r = runner.invoke(app, ["evaluate", "--rules", "bogus", "-n", "1"])
    assert r.exit_code != 0 and "slow-opponent" in r.output
