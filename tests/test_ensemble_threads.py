"""An ensemble's heads trained side by side in threads give exactly the one-thread weights."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from megadagger.il import ensemble, fused_adam
from megadagger.il.ensemble import (
    HEAD_THREADS_ENV,
    EnsemblePolicy,
    EnsembleTrainer,
    head_threads,
)


def _trained(threads: int, weights: np.ndarray | None) -> tuple[EnsemblePolicy, EnsembleTrainer,
                                                                list[float]]:
    rng = np.random.default_rng(7)
    x = rng.normal(size=(500, 6)).astype(np.float32)
    y = rng.normal(size=(500, 2)).astype(np.float32)
    torch.manual_seed(3)
    pol = EnsemblePolicy(6, 2, (16, 16), heads=3)
    tr = EnsembleTrainer(pol, seed=11, batch_size=8, threads=threads)
    losses = [tr.update(x[: 300 + 100 * k], y[: 300 + 100 * k], 40, cache_key=k,
                        weights=None if weights is None else weights[: 300 + 100 * k])
              for k in range(3)]
    return pol, tr, losses


@pytest.mark.parametrize("weighted", [False, True])
def test_threaded_heads_train_bit_for_bit_like_one_thread(weighted: bool) -> None:
    w = np.random.default_rng(1).uniform(0.1, 1.0, 500) if weighted else None
    p1, t1, l1 = _trained(1, w)
    p3, t3, l3 = _trained(3, w)
    assert t1.threads == 1 and t3.threads == 3
    assert 3 in ensemble._POOLS  # the rounds really went through a pool of 3 threads
    assert l1 == l3
    for (name, a), b in zip(p1.state_dict().items(), p3.state_dict().values(), strict=True):
        assert torch.equal(a, b), name
    s1, s3 = t1.state_tensors()[0], t3.state_tensors()[0]
    assert s1.keys() == s3.keys()
    assert all(torch.equal(s1[k], s3[k]) for k in s1)
    # the heads still differ from one another: each trained on its own draws
    assert not torch.equal(p3.heads[0].layers[0].weight, p3.heads[1].layers[0].weight)


def test_a_large_batched_prediction_computes_its_heads_side_by_side_bit_for_bit(
        monkeypatch: pytest.MonkeyPatch) -> None:
    torch.manual_seed(5)
    pol = EnsemblePolicy(6, 2, (16, 16), heads=3)
    x = np.random.default_rng(2).normal(size=(ensemble.PARALLEL_PREDICT_ROWS, 6)).astype(np.float32)
    monkeypatch.delenv(HEAD_THREADS_ENV, raising=False)
    one = pol.predict_heads(x)
    calls: list[int] = []
    real_pool = ensemble._head_pool
    monkeypatch.setattr(ensemble, "_head_pool", lambda n: calls.append(n) or real_pool(n))
    monkeypatch.setenv(HEAD_THREADS_ENV, "2")
    side_by_side = pol.predict_heads(x)
    assert calls == [2]  # the threads were used
    assert side_by_side.dtype == one.dtype and side_by_side.shape == one.shape == (3, len(x), 2)
    assert np.array_equal(side_by_side, one)  # every head in its own slot, bit for bit
    assert np.array_equal(pol.novelty(x), ensemble.ensemble_disagreement(one))
    pol.predict_heads(x[:10])  # a small batch stays in this thread
    assert calls == [2, 2]  # (one more call: the novelty above)


def test_more_threads_than_heads_use_one_per_head() -> None:
    pol = EnsemblePolicy(4, 2, (8,), heads=2)
    assert EnsembleTrainer(pol, threads=8).threads == 2


def test_head_threads_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(HEAD_THREADS_ENV, raising=False)
    assert head_threads() == 1
    monkeypatch.setenv(HEAD_THREADS_ENV, "3")
    assert head_threads() == 3
    assert head_threads(2) == 2  # an explicit value wins
    for bad in ("0", "two", "-1", "1.5"):
        monkeypatch.setenv(HEAD_THREADS_ENV, bad)
        with pytest.raises(ValueError, match=HEAD_THREADS_ENV):
            head_threads()
    for bad_arg in (0, True, 2.0):
        with pytest.raises(ValueError, match="threads"):
            head_threads(bad_arg)  # type: ignore[arg-type]


def test_blas_limit_holds_until_the_last_of_several_rounds_leaves() -> None:
    from threadpoolctl import threadpool_info, threadpool_limits

    def blas_threads() -> set[int]:
        return {int(i["num_threads"]) for i in threadpool_info() if i["user_api"] == "blas"}

    if not blas_threads():
        pytest.skip("no BLAS library whose threads threadpoolctl controls is loaded")
    with threadpool_limits(limits=2, user_api="blas"):
        assert blas_threads() == {2}
        first, second = (fused_adam._blas_limited_to_one_thread() for _ in range(2))
        first.__enter__()
        second.__enter__()  # a second head's round starts while the first runs
        assert blas_threads() == {1}
        first.__exit__(None, None, None)  # the first ends: the second still needs one thread
        assert blas_threads() == {1}
        second.__exit__(None, None, None)
        assert blas_threads() == {2}  # the caller's setting is back
