"""The trainer: the fused CPU round against autograd + torch.optim.Adam, the autograd path for other
modules, determinism, and the subnormal flush of Adam's moments."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from torch import nn

from megadagger.il import MLPPolicy, Trainer


def _data(n: int = 500, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = (rng.random((n, 108)) * 10).astype(np.float32)
    y = rng.standard_normal((n, 2)).astype(np.float32)
    return x, y


def _reference_adam(policy: nn.Module, x: np.ndarray, y: np.ndarray, idx: torch.Tensor,
                    dtype: torch.dtype) -> nn.Module:
    """Independent reference: autograd + torch.optim.Adam on the given minibatches."""
    ref = copy.deepcopy(policy).to(dtype)
    opt = torch.optim.Adam(ref.parameters(), lr=1e-3)
    xs, ys = torch.from_numpy(x).to(dtype), torch.from_numpy(y).to(dtype)
    for rows in idx:
        opt.zero_grad()
        nn.functional.mse_loss(ref(xs[rows]), ys[rows]).backward()
        opt.step()
    return ref


@pytest.mark.parametrize("normalization", ["none", "standardize"])
@pytest.mark.parametrize("init_seed", [0, 1, 2])
def test_fused_round_equals_autograd_adam_in_float64(normalization, init_seed):
    x, y = _data()
    torch.manual_seed(init_seed)
    pol = MLPPolicy(normalization=normalization)
    pol.fit_normalizer(x)
    steps = 3
    # the minibatches the trainer will draw: one randint call on a generator seeded with its seed
    idx = torch.randint(x.shape[0], (steps, 64), generator=torch.Generator().manual_seed(7))
    ref = _reference_adam(pol, x, y, idx, torch.float64)
    tr = Trainer(pol, seed=7)
    assert tr.fused
    tr.update(x, y, steps)
    err = torch.cat([(p.detach().double() - q.detach()).abs().flatten()
                     for p, q in zip(pol.parameters(), ref.parameters(), strict=True)])
    # Each Adam step moves a weight by ~lr = 1e-3, so a wrong gradient, mask or bias correction
    # is off by ~1e-4..1e-3 on many weights. Float32 rounding leaves ~1e-6, except on the odd
    # weight whose gradient is near Adam's eps (1e-8), where Adam amplifies rounding (float32
    # autograd shows the same).
    assert float(err.max()) < 1e-4
    assert int((err > 3e-6).sum()) <= err.numel() // 1000


def test_fused_and_autograd_paths_agree_over_a_round_and_return_the_mean_loss():
    x, y = _data()
    torch.manual_seed(0)
    base = MLPPolicy()
    a, b = copy.deepcopy(base), copy.deepcopy(base)
    la = Trainer(a, seed=3).update(x, y, 200)
    lb = Trainer(b, seed=3, fused=False).update(x, y, 200)
    # 200 steps on 500 samples is chaotic under rounding: float32 and float64 autograd differ by
    # up to ~0.5% in this mean, so allow 2%; the 3-step test above checks the arithmetic exactly
    assert np.isfinite(la) and la == pytest.approx(lb, rel=2e-2)
    # the returned loss is the mean of the per-step minibatch losses: recompute it by hand
    c = copy.deepcopy(base)
    idx = torch.randint(x.shape[0], (5, 64), generator=torch.Generator().manual_seed(9))
    ref = copy.deepcopy(base)
    opt = torch.optim.Adam(ref.parameters(), lr=1e-3)
    losses = []
    for rows in idx:
        opt.zero_grad()
        loss = nn.functional.mse_loss(ref(torch.from_numpy(x)[rows]), torch.from_numpy(y)[rows])
        losses.append(float(loss.detach()))
        loss.backward()
        opt.step()
    assert Trainer(c, seed=9).update(x, y, 5) == pytest.approx(np.mean(losses), rel=1e-5)


def test_same_seed_same_weights_and_split_rounds_resume_exactly():
    x, y = _data()

    def run(seed: int, rounds: list[int]) -> MLPPolicy:
        torch.manual_seed(0)
        pol = MLPPolicy()
        tr = Trainer(pol, seed=seed)
        for n in rounds:
            tr.update(x, y, n, cache_key=1)
        return pol

    a, b, c = run(3, [30, 30]), run(3, [30, 30]), run(4, [30, 30])
    for p, q in zip(a.parameters(), b.parameters(), strict=True):
        assert torch.equal(p, q)
    assert any(not torch.equal(p, q) for p, q in zip(a.parameters(), c.parameters(),
                                                     strict=True))
    # a trainer restored from another's state continues exactly as the original
    torch.manual_seed(0)
    pol = MLPPolicy()
    tr = Trainer(pol, seed=3)
    tr.update(x, y, 30, cache_key=1)
    tensors, extra = tr.state_tensors()
    pol2 = copy.deepcopy(pol)
    tr2 = Trainer(pol2, seed=123)
    tr2.load_state_tensors(tensors, extra)
    tr.update(x, y, 30, cache_key=1)
    tr2.update(x, y, 30, cache_key=1)
    for p, q, r in zip(pol.parameters(), pol2.parameters(), a.parameters(), strict=True):
        assert torch.equal(p, q) and torch.equal(p, r)
    assert tr2.total_updates == 60


class _TanhNet(nn.Module):
    """Not an MLPPolicy: tanh hidden layer, so the ReLU-specific fused gradients would be wrong."""

    def __init__(self) -> None:
        super().__init__()
        self.body = nn.Sequential(nn.Linear(108, 32), nn.Tanh(), nn.Linear(32, 2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x)


def test_other_modules_train_with_autograd_exactly():
    x, y = _data()
    x = x / 10.0
    torch.manual_seed(0)
    net = _TanhNet()
    idx = torch.randint(x.shape[0], (40, 64), generator=torch.Generator().manual_seed(2))
    ref = _reference_adam(net, x, y, idx, torch.float32)
    tr = Trainer(net, seed=2)
    assert not tr.fused
    first = tr.update(x, y, 40)
    for p, q in zip(net.parameters(), ref.parameters(), strict=True):
        assert torch.equal(p, q)
    assert tr.update(x, y, 200) < first  # and it learns
    with pytest.raises(ValueError, match="MLPPolicy"):
        Trainer(_TanhNet(), fused=True)


class _SquashedPolicy(MLPPolicy):
    """An MLPPolicy whose output goes through tanh: the fused gradients (linear output) would be
    wrong for it, so it must take the autograd path."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(super().forward(x))


def test_a_policy_subclass_with_another_output_trains_with_autograd_exactly():
    x, y = _data()
    x = x / 10.0
    torch.manual_seed(0)
    net = _SquashedPolicy(108, 2, (32,))
    idx = torch.randint(x.shape[0], (30, 64), generator=torch.Generator().manual_seed(4))
    ref = _reference_adam(net, x, y, idx, torch.float32)
    tr = Trainer(net, seed=4)
    assert not tr.fused
    tr.update(x, y, 30)
    for p, q in zip(net.parameters(), ref.parameters(), strict=True):
        assert torch.equal(p, q)


def test_adam_moments_never_go_subnormal():
    # a hidden unit that is dead for every input gets zero gradient forever; its first moment
    # decays by beta1 = 0.9 per step and would be subnormal after ~800 steps without the flush
    x, y = _data(200)
    torch.manual_seed(0)
    pol = MLPPolicy()
    with torch.no_grad():
        pol.layers[0].weight[:8] = -1.0  # units 0..7: pre-activation < 0 for x >= 0
        pol.layers[0].bias[:8] = -1.0
    tr = Trainer(pol, seed=0)
    tr.update(x, y, 1500)
    tiny = np.finfo(np.float32).tiny
    for st in tr.opt.state.values():
        for name in ("exp_avg", "exp_avg_sq"):
            v = st[name].abs().numpy()
            assert np.all((v == 0) | (v >= tiny)), name
    m0 = tr.opt.state[pol.layers[0].weight]["exp_avg"].numpy()
    assert np.all(m0[:8] == 0.0)  # flushed, not left subnormal
    assert int(tr.opt.state[pol.layers[0].weight]["step"]) == 1500


def _fused_error_vs_float64(pol: MLPPolicy, steps: int, seed: int) -> torch.Tensor:
    """|fused round - float64 autograd/Adam| over all parameters after ``steps`` steps."""
    x, y = _data()
    pol.fit_normalizer(x)
    idx = torch.randint(x.shape[0], (steps, 64), generator=torch.Generator().manual_seed(seed))
    ref = _reference_adam(pol, x, y, idx, torch.float64)
    tr = Trainer(pol, seed=seed)
    assert tr.fused
    tr.update(x, y, steps)
    return torch.cat([(p.detach().double() - q.detach()).abs().flatten()
                      for p, q in zip(pol.parameters(), ref.parameters(), strict=True)])


def _backends() -> list:
    from megadagger.il.fused_adam import _mkl_backend

    mkl = pytest.param("mkl", marks=pytest.mark.skipif(
        _mkl_backend() is None, reason="the loaded PyTorch exports no MKL sgemm_"))
    return [mkl, "scipy"]


@pytest.mark.parametrize("backend", _backends())
@pytest.mark.parametrize(("hidden", "tile_floats"), [
    ((256, 256), 8192),     # the paper's net, default tiles (32 / 75 rows)
    ((256, 256), 10**6),    # one tile per layer
    ((37, 50), 100),        # odd widths: tiles of 2 rows (50 // 37 + 1 leftover rows), 1 row
    ((37, 50), 1),          # a tile is at least one row
])
def test_every_sgemm_backend_and_tiling_equals_autograd_adam(monkeypatch, backend, hidden,
                                                            tile_floats):
    import functools

    import megadagger.il.trainer as trainer_mod
    from megadagger.il.fused_adam import run_round

    monkeypatch.setattr(trainer_mod, "run_round", functools.partial(
        run_round, backend=backend, tile_floats=tile_floats))
    torch.manual_seed(5)
    err = _fused_error_vs_float64(MLPPolicy(108, 2, hidden), steps=3, seed=11)
    # a wrong tile offset or stride leaves whole rows of the weight gradient wrong: ~1e-3 errors
    assert float(err.max()) < 1e-4
    assert int((err > 3e-6).sum()) <= max(2, err.numel() // 1000)


def test_sgemm_backend_falls_back_to_scipy_without_mkl_and_rejects_unknown_names(monkeypatch):
    from megadagger.il import fused_adam

    monkeypatch.delenv("MEGADAGGER_SGEMM", raising=False)
    monkeypatch.setattr(fused_adam, "_BACKENDS", {})
    monkeypatch.setattr(fused_adam, "_mkl_backend", lambda: None)  # e.g. macOS/ARM torch
    be = fused_adam.sgemm_backend()
    assert be.name == "scipy" and be.address != 0 and be.set_threads_local is None
    with pytest.raises(ValueError, match="exports no MKL"):
        fused_adam.sgemm_backend("mkl")
    monkeypatch.setenv("MEGADAGGER_SGEMM", "openblas")
    with pytest.raises(ValueError, match="MEGADAGGER_SGEMM"):
        fused_adam.sgemm_backend()
    monkeypatch.setenv("MEGADAGGER_SGEMM", "scipy")
    assert fused_adam.sgemm_backend().name == "scipy"


def test_mkl_products_run_on_one_thread_and_the_setting_is_restored():
    from megadagger.il import fused_adam

    be = fused_adam._mkl_backend()
    if be is None:
        pytest.skip("the loaded PyTorch exports no MKL sgemm_")
    previous = be.set_threads_local(2)  # as if the caller's thread had asked MKL for 2 threads
    try:
        assert be.max_threads() == 2
        with fused_adam._one_thread(be):
            assert be.max_threads() == 1
        assert be.max_threads() == 2
    finally:
        be.set_threads_local(previous)
