"""A whole training round of an MLP (ReLU hidden layers, linear output, MSE, Adam) in one kernel.

:class:`~megadagger.il.trainer.Trainer` calls :func:`run_round` once per training round with all
of the round's minibatch indices: the gather, forward, backward and Adam update of every step run
inside one compiled call (:func:`train_mlp_adam`), so there is no per-step Python or tensor
dispatch. The matrix products go to a Fortran ``sgemm`` whose address is passed in at run time
(:func:`sgemm_backend`: MKL's when the loaded PyTorch exports it -- faster at these shapes -- else
SciPy's BLAS, the one NumPy-style code in numba uses); everything else is a fused loop over memory
that stays in cache. The arithmetic is exactly that of PyTorch's autograd plus
``torch.optim.Adam`` (default betas/eps, no weight decay, no amsgrad) up to float rounding, which a
test checks for both backends.

Cache footprint: Adam is bound by memory traffic (parameters, moments and gradient are read and
written once per step, ~1.5 MB for the paper's MLP, about one core's L2). So each layer's weight
gradient is never materialised whole: it is computed in row tiles of ~``tile_floats`` floats
(which stay in L1) and each tile's Adam update runs right away. The next minibatch's rows (random rows of
a training view that may be far bigger than the caches) are prefetched while a step computes.

Shapes (``L`` layers, layer ``l`` maps ``n_l -> n_{l+1}``, ``n_0 = obs_dim``, ``n_L = act_dim``):

* ``weights[l]``: ``(n_{l+1}, n_l)`` float32, C order (``nn.Linear.weight``), updated in place;
* ``biases[l]``: ``(1, n_{l+1})`` float32 (a view of ``nn.Linear.bias``), updated in place;
* ``m_w/v_w/m_b/v_b``: Adam's first/second moments, same shapes as the parameters, in place;
* ``x_all (N, n_0)``, ``y_all (N, n_L)``: the (normalised) training view;
* ``idx (K, B)`` int64: the rows of each of the ``K`` minibatches of size ``B``.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.core.extending import get_cython_function_address, intrinsic

__all__ = ["SgemmBackend", "run_round", "sgemm_backend", "train_mlp_adam"]

#: Default gradient tile: 8192 floats = 32 KiB, inside a core's L1 data cache.
TILE_FLOATS = 8192


@intrinsic
def _call_sgemm(typingctx, fn, p0, p1, p2, p3, p4, p5, p6, p7, p8, p9, p10, p11, p12):
    """Call the Fortran ``sgemm`` at address ``fn`` with the 13 argument pointers ``p0..p12``.

    The address is a run-time argument (never a compile-time constant), so a cached kernel stays
    valid in a process where the library is mapped elsewhere or another backend is chosen.
    """
    args = (fn, p0, p1, p2, p3, p4, p5, p6, p7, p8, p9, p10, p11, p12)
    if not all(isinstance(a, types.Integer) for a in args):
        return None
    sig = types.void(*args)

    def codegen(context, builder, signature, llargs):
        i8p = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [i8p] * 13)
        fptr = builder.inttoptr(llargs[0], fnty.as_pointer())
        builder.call(fptr, [builder.inttoptr(a, i8p) for a in llargs[1:]])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _prefetch(typingctx, addr):
    """Hint the CPU to fetch the cache line at address ``addr`` (for reading, into all levels)."""
    if not isinstance(addr, types.Integer):
        return None

    def codegen(context, builder, signature, llargs):
        i8p, i32 = ir.IntType(8).as_pointer(), ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.prefetch.p0")
        builder.call(fn, [builder.inttoptr(llargs[0], i8p), i32(0), i32(3), i32(1)])
        return context.get_dummy_value()

    return types.void(addr), codegen


@numba.njit(cache=True, nogil=True)
def _prefetch_bytes(addr: int, nbytes: int) -> None:
    """Prefetch every 64-byte line of ``[addr, addr + nbytes)``."""
    start = addr - addr % 64
    for a in range(start, addr + nbytes, 64):
        _prefetch(a)


@numba.njit(cache=True, nogil=True)
def _gemm(fn: int, ta: bool, tb: bool, m: int, n: int, k: int, a_ptr: int, lda: int, b_ptr: int,
          ldb: int, c_ptr: int, ldc: int, ints: np.ndarray, flts: np.ndarray,
          chars: np.ndarray) -> None:
    """Row-major ``C (m, n) = op(A) (m, k) @ op(B) (k, n)`` through a column-major ``sgemm``.

    ``*_ptr`` are addresses of float32 data, ``ld*`` their row strides in elements (so a block
    of a bigger matrix needs no copy); ``ints`` (6 int32), ``flts`` (2 float32) and ``chars``
    (2 uint8) are scratch for the by-reference arguments. Row-major C is column-major C^T, and
    C^T = op(B)^T op(A)^T, hence B first.
    """
    chars[0] = 84 if tb else 78  # 'T' / 'N'
    chars[1] = 84 if ta else 78
    ints[0], ints[1], ints[2] = n, m, k
    ints[3], ints[4], ints[5] = ldb, lda, ldc
    flts[0], flts[1] = 1.0, 0.0
    pi, pf, pc = ints.ctypes.data, flts.ctypes.data, chars.ctypes.data
    _call_sgemm(fn, pc, pc + 1, pi, pi + 4, pi + 8, pf, b_ptr, pi + 12, a_ptr, pi + 16, pf + 4,
                c_ptr, pi + 20)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _adam(pf: np.ndarray, gf: np.ndarray, mf: np.ndarray, vf: np.ndarray, lr_t: np.float32,
          b1: np.float32, b2: np.float32, inv_sqrt_bc2: np.float32, eps: np.float32) -> None:
    """Adam update of 1-D spans, in place (the formula of ``torch.optim.Adam``); ``gf`` the grad.

    ``lr_t = lr / (1 - beta1^t)``, ``inv_sqrt_bc2 = 1 / sqrt(1 - beta2^t)``. The loop is bound by
    its square root and division (it runs from L1/L2), so the bias correction of the second moment
    is a product with its reciprocal rather than a second division (the two differ by float
    rounding, within 1 ulp).

    Moments that decay below the smallest normal float32 are set to zero: a parameter whose
    gradient stays zero (a dead ReLU unit) otherwise drives its first moment into subnormal
    numbers within ~800 steps, and subnormal arithmetic is ~100x slower on x86. The parameter
    update such a moment would give is below 1e-30, so the weights are unchanged in practice.
    """
    one = np.float32(1.0)
    zero = np.float32(0.0)
    tiny = np.float32(1.1754944e-38)  # numpy.finfo(float32).tiny
    for i in range(gf.size):
        gi = gf[i]
        mi = b1 * mf[i] + (one - b1) * gi
        vi = b2 * vf[i] + (one - b2) * gi * gi
        mi = mi if abs(mi) >= tiny else zero
        vi = vi if vi >= tiny else zero
        mf[i] = mi
        vf[i] = vi
        pf[i] -= lr_t * mi / (np.sqrt(vi) * inv_sqrt_bc2 + eps)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def train_mlp_adam(weights: tuple, biases: tuple, m_w: tuple, v_w: tuple, m_b: tuple,
                   v_b: tuple, x_all: np.ndarray, y_all: np.ndarray, idx: np.ndarray,
                   lr: float, beta1: float, beta2: float, eps: float, step0: int, sgemm: int,
                   tile_floats: int) -> float:
    """Run ``idx.shape[0]`` Adam steps on the MSE loss; return the sum of the per-step losses.

    ``step0`` is the number of Adam steps taken before this call (for the bias correction);
    ``sgemm`` the address of a Fortran ``sgemm`` (:func:`sgemm_backend`); ``tile_floats`` the size
    of a weight-gradient tile in floats (at least one row is used).
    """
    n_layers = len(weights)
    n_steps, bsz = idx.shape
    act_dim = y_all.shape[1]
    scale = np.float32(2.0 / (bsz * act_dim))  # d mean((out - y)^2) / d out
    b1, b2, f_eps = np.float32(beta1), np.float32(beta2), np.float32(eps)
    zero = np.float32(0.0)
    ints = np.empty(6, np.int32)
    flts = np.empty(2, np.float32)
    chars = np.empty(2, np.uint8)
    # acts[l] is the input of layer l, (B, n_l): acts[0] the minibatch, then the ReLU outputs.
    acts = [np.empty((bsz, weights[0].shape[1]), np.float32)]
    for li in range(n_layers - 1):
        acts.append(np.empty((bsz, weights[li].shape[0]), np.float32))
    out = np.empty((bsz, act_dim), np.float32)
    widest_out, widest_in = 1, 1
    for li in range(n_layers):
        widest_out = max(widest_out, weights[li].shape[0])
        widest_in = max(widest_in, weights[li].shape[1])
    g_tile = np.empty(max(tile_floats, widest_in), np.float32)
    g_bias = np.empty(widest_out, np.float32)
    row_bytes = 4 * x_all.shape[1]
    delta_bufs = [np.empty((bsz, weights[li].shape[1]), np.float32) for li in range(n_layers)]
    loss_sum = 0.0
    for k in range(n_steps):
        xb = acts[0]
        for r in range(bsz):
            xb[r, :] = x_all[idx[k, r], :]
        if k + 1 < n_steps:  # the next minibatch's rows arrive while this step computes
            for r in range(bsz):
                _prefetch_bytes(x_all[idx[k + 1, r]:].ctypes.data, row_bytes)
        # forward: h_{l+1} = relu(h_l W_l^T + b_l) in place; the output layer is linear
        for li in range(n_layers):
            w = weights[li]
            n_out, n_in = w.shape
            h = acts[li + 1] if li < n_layers - 1 else out
            _gemm(sgemm, False, True, bsz, n_out, n_in, acts[li].ctypes.data, n_in,
                  w.ctypes.data, n_in, h.ctypes.data, n_out, ints, flts, chars)
            if li < n_layers - 1:
                b = biases[li]
                for r in range(bsz):
                    for j in range(n_out):
                        val = h[r, j] + b[0, j]
                        h[r, j] = val if val > zero else zero
        top = n_layers - 1
        sq = 0.0
        b = biases[top]
        for r in range(bsz):
            for j in range(act_dim):
                e = out[r, j] + b[0, j] - y_all[idx[k, r], j]
                sq += e * e
                out[r, j] = e * scale  # now dLoss/d out
        loss_sum += np.float32(sq) / np.float32(bsz * act_dim)
        t = step0 + k + 1
        lr_t = np.float32(lr / (1.0 - beta1 ** t))
        inv_sqrt_bc2 = np.float32(1.0 / np.sqrt(1.0 - beta2 ** t))
        # backward, top layer first; delta (B, n_out) is dLoss/d(pre-activation of layer li).
        # The delta passed down uses the weights before their update, so it comes first; then
        # the weight gradient dW = delta^T h is computed a row tile at a time and each tile's
        # Adam update runs while the tile is in L1.
        delta = out
        for li in range(top, -1, -1):
            w = weights[li]
            n_out, n_in = w.shape
            gb = g_bias[:n_out]
            gb[:] = zero
            for r in range(bsz):
                for j in range(n_out):
                    gb[j] += delta[r, j]
            d_prev = delta_bufs[li]
            if li > 0:
                _gemm(sgemm, False, False, bsz, n_in, n_out, delta.ctypes.data, n_out,
                      w.ctypes.data, n_in, d_prev.ctypes.data, n_in, ints, flts, chars)
                h = acts[li]
                for r in range(bsz):
                    for j in range(n_in):
                        if not h[r, j] > zero:
                            d_prev[r, j] = zero
            wf, mf, vf = w.reshape(-1), m_w[li].reshape(-1), v_w[li].reshape(-1)
            rows = max(1, tile_floats // n_in)
            for r0 in range(0, n_out, rows):
                nr = min(rows, n_out - r0)
                _gemm(sgemm, True, False, nr, n_in, bsz, delta.ctypes.data + 4 * r0, n_out,
                      acts[li].ctypes.data, n_in, g_tile.ctypes.data, n_in, ints, flts, chars)
                lo, hi = r0 * n_in, (r0 + nr) * n_in
                _adam(wf[lo:hi], g_tile[:nr * n_in], mf[lo:hi], vf[lo:hi], lr_t, b1, b2,
                      inv_sqrt_bc2, f_eps)
            _adam(biases[li].reshape(-1), gb, m_b[li].reshape(-1), v_b[li].reshape(-1), lr_t,
                  b1, b2, inv_sqrt_bc2, f_eps)
            delta = d_prev
    return loss_sum


# ---------------------------------------------------------------------------- sgemm backends
@dataclass(frozen=True)
class SgemmBackend:
    """A Fortran ``sgemm`` usable from the kernel.

    Attributes:
        name: ``"mkl"`` (MKL inside the loaded PyTorch) or ``"scipy"`` (SciPy's BLAS).
        address: the function's address in this process.
        set_threads_local: MKL's ``MKL_Set_Num_Threads_Local`` (``None`` for SciPy's BLAS, whose
            threads are limited through threadpoolctl).
        max_threads: MKL's ``MKL_Get_Max_Threads`` (``None`` for SciPy's BLAS).
    """

    name: str
    address: int
    set_threads_local: Any = None
    max_threads: Any = None


def _mkl_backend() -> SgemmBackend | None:
    """MKL's ``sgemm_`` from PyTorch's CPU library, or ``None`` where it is not exported."""
    try:
        import torch

        lib_dir = os.path.join(os.path.dirname(torch.__file__), "lib")
        names = [n for n in os.listdir(lib_dir) if n.startswith("libtorch_cpu.")]
        if not names:
            return None
        lib = ctypes.CDLL(os.path.join(lib_dir, names[0]))
        fn = lib.sgemm_
        set_local = lib.MKL_Set_Num_Threads_Local
        max_threads = lib.MKL_Get_Max_Threads
    except (ImportError, OSError, AttributeError):
        return None
    set_local.restype, set_local.argtypes = ctypes.c_int, [ctypes.c_int]
    max_threads.restype, max_threads.argtypes = ctypes.c_int, []
    address = ctypes.cast(fn, ctypes.c_void_p).value
    return SgemmBackend("mkl", address, set_local, max_threads) if address else None


def _scipy_backend() -> SgemmBackend:
    return SgemmBackend("scipy", get_cython_function_address("scipy.linalg.cython_blas", "sgemm"))


_BACKENDS: dict[str, SgemmBackend | None] = {}


def sgemm_backend(name: str | None = None) -> SgemmBackend:
    """The ``sgemm`` the kernel uses: ``name`` (``"mkl"``/``"scipy"``), or the best available.

    The default is MKL where the loaded PyTorch exports it (single-threaded MKL runs the step's
    64 x 256 products ~25% faster than OpenBLAS on x86), else SciPy's BLAS. The environment
    variable ``MEGADAGGER_SGEMM`` (``mkl``/``scipy``) overrides the default.
    """
    want = name or os.environ.get("MEGADAGGER_SGEMM") or None
    if want not in (None, "mkl", "scipy"):
        raise ValueError(f"unknown sgemm backend {want!r} (MEGADAGGER_SGEMM or name): "
                         "use 'mkl' or 'scipy'")
    if "mkl" not in _BACKENDS:
        _BACKENDS["mkl"] = _mkl_backend()
        _BACKENDS["scipy"] = _scipy_backend()
    if want == "mkl" and _BACKENDS["mkl"] is None:
        raise ValueError("sgemm backend 'mkl' requested but the loaded PyTorch exports no MKL")
    backend = _BACKENDS[want or ("mkl" if _BACKENDS["mkl"] is not None else "scipy")]
    assert backend is not None
    return backend


# threadpoolctl's limits are process-wide: rounds running side by side in threads (an
# ensemble's heads, il/ensemble.py) share one limiter, applied by the first to enter and
# restored by the last to leave, so no thread lifts the limit under another one's products.
_LIMIT_LOCK = threading.Lock()
_limit_users = 0
_limiter: Any = None


@contextlib.contextmanager
def _blas_limited_to_one_thread() -> Iterator[None]:
    """BLAS libraries' thread pools limited to 1 inside the block; safe to enter from several
    threads at once (the limit holds until the last of them leaves)."""
    global _limit_users, _limiter
    from threadpoolctl import threadpool_limits

    with _LIMIT_LOCK:
        if _limit_users == 0:
            _limiter = threadpool_limits(limits=1, user_api="blas")
        _limit_users += 1
    try:
        yield
    finally:
        with _LIMIT_LOCK:
            _limit_users -= 1
            if _limit_users == 0:
                _limiter.restore_original_limits()
                _limiter = None


@contextlib.contextmanager
def _one_thread(backend: SgemmBackend) -> Iterator[None]:
    """Single-threaded products: at 64 x 256 threads cost more than they give, and they
    spin-wait badly when the cores are shared. Safe to use from several threads at once."""
    with _blas_limited_to_one_thread():
        if backend.set_threads_local is None:
            yield
            return
        previous = backend.set_threads_local(1)  # this thread only; returns the previous value
        try:
            yield
        finally:
            backend.set_threads_local(previous)


def run_round(weights: tuple, biases: tuple, m_w: tuple, v_w: tuple, m_b: tuple, v_b: tuple,
              x_all: np.ndarray, y_all: np.ndarray, idx: np.ndarray, lr: float, beta1: float,
              beta2: float, eps: float, step0: int, backend: str | None = None,
              tile_floats: int = TILE_FLOATS) -> float:
    """:func:`train_mlp_adam` on one BLAS thread with the chosen ``sgemm`` (see there for args)."""
    be = sgemm_backend(backend)
    with _one_thread(be):
        return float(train_mlp_adam(weights, biases, m_w, v_w, m_b, v_b, x_all, y_all, idx,
                                    float(lr), float(beta1), float(beta2), float(eps),
                                    int(step0), be.address, int(tile_floats)))
