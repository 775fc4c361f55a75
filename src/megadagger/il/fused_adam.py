"""A whole training round of an MLP (ReLU hidden layers, linear output, MSE, Adam) in one kernel.

:class:`~megadagger.il.trainer.Trainer` calls :func:`train_mlp_adam` once per training round with
all of the round's minibatch indices: the gather, forward, backward and Adam update of every step
run inside one compiled call, so there is no per-step Python or tensor dispatch. The matrix
products go to BLAS (numba lowers ``np.dot`` on contiguous float32 arrays to ``sgemm``), which is
where almost all of the arithmetic is; everything else is a fused loop over memory that stays in
cache. The arithmetic is exactly that of PyTorch's autograd plus ``torch.optim.Adam`` (default
betas/eps, no weight decay, no amsgrad) up to float rounding, which a test checks.

Shapes (``L`` layers, layer ``l`` maps ``n_l -> n_{l+1}``, ``n_0 = obs_dim``, ``n_L = act_dim``):

* ``weights[l]``: ``(n_{l+1}, n_l)`` float32, C order (``nn.Linear.weight``), updated in place;
* ``biases[l]``: ``(1, n_{l+1})`` float32 (a view of ``nn.Linear.bias``), updated in place;
* ``m_w/v_w/m_b/v_b``: Adam's first/second moments, same shapes as the parameters, in place;
* ``x_all (N, n_0)``, ``y_all (N, n_L)``: the (normalised) training view;
* ``idx (K, B)`` int64: the rows of each of the ``K`` minibatches of size ``B``.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["train_mlp_adam"]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _adam(p: np.ndarray, g: np.ndarray, m: np.ndarray, v: np.ndarray, lr_t: np.float32,
          b1: np.float32, b2: np.float32, sqrt_bc2: np.float32, eps: np.float32) -> None:
    """One Adam update of a 2-D parameter, in place (the formula of ``torch.optim.Adam``).

    Moments that decay below the smallest normal float32 are set to zero: a parameter whose
    gradient stays zero (a dead ReLU unit) otherwise drives its first moment into subnormal
    numbers within ~800 steps, and subnormal arithmetic is ~100x slower on x86. The parameter
    update such a moment would give is below 1e-30, so the weights are unchanged in practice.
    """
    pf, gf, mf, vf = p.reshape(-1), g.reshape(-1), m.reshape(-1), v.reshape(-1)
    one = np.float32(1.0)
    zero = np.float32(0.0)
    tiny = np.float32(1.1754944e-38)  # numpy.finfo(float32).tiny
    for i in range(pf.size):
        gi = gf[i]
        mi = b1 * mf[i] + (one - b1) * gi
        vi = b2 * vf[i] + (one - b2) * gi * gi
        mi = mi if abs(mi) >= tiny else zero
        vi = vi if vi >= tiny else zero
        mf[i] = mi
        vf[i] = vi
        pf[i] -= lr_t * mi / (np.sqrt(vi) / sqrt_bc2 + eps)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def train_mlp_adam(weights: tuple, biases: tuple, m_w: tuple, v_w: tuple, m_b: tuple,
                   v_b: tuple, x_all: np.ndarray, y_all: np.ndarray, idx: np.ndarray,
                   lr: float, beta1: float, beta2: float, eps: float, step0: int) -> float:
    """Run ``idx.shape[0]`` Adam steps on the MSE loss; return the sum of the per-step losses.

    ``step0`` is the number of Adam steps taken before this call (for the bias correction).
    """
    n_layers = len(weights)
    n_steps, bsz = idx.shape
    act_dim = y_all.shape[1]
    scale = np.float32(2.0 / (bsz * act_dim))  # d mean((out - y)^2) / d out
    b1, b2, f_eps = np.float32(beta1), np.float32(beta2), np.float32(eps)
    zero = np.float32(0.0)
    # The buffers are kept few and small so that the parameters, the Adam moments and the
    # products' working set stay in a core's L2 cache (Adam is bound by memory traffic).
    # acts[l] is the input of layer l, (B, n_l): acts[0] the minibatch, then the ReLU outputs.
    acts = [np.empty((bsz, weights[0].shape[1]), np.float32)]
    for li in range(n_layers - 1):
        acts.append(np.empty((bsz, weights[li].shape[0]), np.float32))
    out = np.empty((bsz, act_dim), np.float32)
    widest = 0
    for li in range(n_layers):
        widest = max(widest, weights[li].size)
    grad_flat = np.empty(widest, np.float32)  # one layer's weight gradient at a time
    grad_bias = np.empty(widest, np.float32)
    delta_bufs = [np.empty((bsz, weights[li].shape[1]), np.float32) for li in range(n_layers)]
    ones = np.ones((1, bsz), np.float32)
    loss_sum = 0.0
    for k in range(n_steps):
        xb = acts[0]
        for r in range(bsz):
            xb[r, :] = x_all[idx[k, r], :]
        # forward: h_{l+1} = relu(h_l W_l^T + b_l) in place; the output layer is linear
        for li in range(n_layers - 1):
            h = acts[li + 1]
            np.dot(acts[li], weights[li].T, h)
            b = biases[li]
            for r in range(bsz):
                for j in range(h.shape[1]):
                    val = h[r, j] + b[0, j]
                    h[r, j] = val if val > zero else zero
        top = n_layers - 1
        np.dot(acts[top], weights[top].T, out)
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
        sqrt_bc2 = np.float32(np.sqrt(1.0 - beta2 ** t))
        # backward, top layer first; delta is dLoss/d(pre-activation of layer li). Each layer's
        # Adam update runs as soon as its delta has been passed down (which needs the weights
        # before the update), while its gradient is still in cache.
        delta = out
        for li in range(top, -1, -1):
            w = weights[li]
            g_w = grad_flat[:w.size].reshape(w.shape)
            g_b = grad_bias[:w.shape[0]].reshape((1, w.shape[0]))
            np.dot(delta.T, acts[li], g_w)
            np.dot(ones, delta, g_b)
            if li > 0:
                d_prev = delta_bufs[li]
                np.dot(delta, w, d_prev)
                h = acts[li]
                for r in range(bsz):
                    for j in range(d_prev.shape[1]):
                        if not h[r, j] > zero:
                            d_prev[r, j] = zero
                delta = d_prev
            _adam(w, g_w, m_w[li], v_w[li], lr_t, b1, b2, sqrt_bc2, f_eps)
            _adam(biases[li], g_b, m_b[li], v_b[li], lr_t, b1, b2, sqrt_bc2, f_eps)
    return loss_sum
