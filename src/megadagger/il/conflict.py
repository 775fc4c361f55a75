"""Conflict resolution between a new rollout's samples D_j and the stored dataset D.

Pure function :func:`resolve_conflicts`: arrays in, new labels and a report out. No dataset, no
task, no state, so it can be tested on hand-made cases.

What it computes (the paper, section III, and the decisions of docs/learning.md):

1. Similarity (the default measure; the others are below). Theta_ij = cos(o_i, o_j) between every stored observation i in D and every new
   observation j in D_j, exact (float32 BLAS products, no approximate neighbour search), in
   blocks of ``block_size`` stored rows, so memory stays O(block_size * |D_j|) plus O(|D|).
   A pair is *similar* iff Theta_ij > epsilon. Rows of zero norm are never similar to anything.
   ``epsilon >= 1`` disables the mechanism (the paper's appendix).
2. Groups (our decision for overlapping groups: a *partition*, so no sample is in two groups):
   * every stored sample with at least one similar new sample is attached to its **most similar
     new sample** (ties: lowest new index); each new sample with at least one attached stored
     sample is a group *seed*;
   * a new sample with similar stored samples but none attached to it (they are all closer to
     another new sample) joins the group of its most similar stored sample (an "orphan");
   * D_j's own near-duplicates do not form groups with each other (Theta is D_j against D, as in
     the paper; samples of one rollout come from one expert and do not conflict).
3. Score. Within each group, omega = w_safety * minmax(sigma) + w_progress * minmax(progress),
   min and max over the group's members. A term whose range is zero (all members equal) is 0
   for every member; a NaN score counts as the group minimum (term 0).
4. Winner. The member of highest omega; ties go to a stored sample before a new one, then to
   the lowest index (so existing labels are stable under repeated resolution). With
   ``keep_on_full_tie=True`` a group whose members all have the same omega is left unchanged.
   The winner's label replaces the labels of all other members, in D and in D_j.
   ``winner="consensus"`` (not in the paper) picks instead the member whose label is closest
   to the group's per-dimension median label, in the L-infinity norm of the differences divided
   by ``action_tolerance`` (raw differences without one), with the same tie order: the label
   most members agree with wins, whoever's state was safest.
   ``overwrite="conflicting"`` (not in the paper) replaces only the members whose label differs
   from their winner's by more than ``action_tolerance`` in some dimension (the HG-DAgger gate's
   test, ``|a_k - w_k| > tol_k``); members whose label already agrees with the winner's keep
   their own, which was given for their own state. ``"all"`` (the paper) replaces every member
   but the winner.

Similarity measures (``similarity``; docs/learning.md, "Similarity of the resolver"). Step 1's
"similar" has three definitions; steps 2-4 are the same for all of them:

* ``"cosine"`` (the paper, the default): Theta_ij = cos(o_i, o_j) > epsilon on the raw rows.
* ``"centred-cosine"``: the cosine of the rows after subtracting the per-feature mean of the
  stored observations D, ``cos(o_i - mu, o_j - mu) > epsilon``. A common positive offset (range
  scans are all positive, so their raw cosine is high for any two scans) no longer counts as
  agreement; only the shape of the deviation from the average observation does.
* ``"action-radius"``: the Euclidean distance of the standardised rows,
  ``z = (o - mu) / s`` (mean and standard deviation per feature over D; a feature constant in D
  keeps scale 1), is below a radius ``r``: ``|z_i - z_j| < r``. ``epsilon`` is not used. Unless
  given, ``r`` is calibrated on D by :func:`calibrate_radius` from the sources' own labels: the
  largest distance below which at most a fraction ``radius_mismatch`` of the same-source
  nearest-neighbour pairs have labels further apart than ``action_tolerance`` in some dimension.
  The distance is computed as one product of augmented rows, ``[z_i, |z_i|^2, 1] .
  [2 z_j, -1, -|z_j|^2] = -|z_i - z_j|^2``, so the same exact blocks find the nearest new row
  (with the threshold ``-r^2``); the screen, which needs unit rows, is off on this path.

Speed. The exact products dominate: |D| * |D_j| * d multiply-adds. A cheap exact *screen* skips
stored rows that cannot be similar to any new sample: with an orthonormal basis P (top
``screen_dim`` directions of the data), cos(a, b) <= <Pa, Pb> + |a - PPa| * |b - PPb|, so a row whose
bound stays <= epsilon for every new sample is skipped without its full product. The bound is a
theorem, not a heuristic: results are identical with and without the screen (tested); it only
saves time when the data have a dominant subspace (scans) or few similar pairs, and it switches
itself off after 4 blocks if it skipped fewer than a quarter of the rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["OVERWRITE_RULES", "SIMILARITIES", "WINNER_RULES", "ConflictReport", "ResolutionResult",
           "calibrate_radius", "resolve_conflicts", "standardized_rows", "unit_rows"]

#: the resolver's similarity measures (module doc); the first is the paper's and the default
SIMILARITIES = ("cosine", "centred-cosine", "action-radius")
#: how a group's winner is chosen (module doc, step 4); the first is the paper's and the default
WINNER_RULES = ("omega", "consensus")
#: which members take their group winner's label (module doc, step 4); the first is the paper's
OVERWRITE_RULES = ("all", "conflicting")

_SCREEN_MARGIN = 1e-4  # float32 rounding allowance of the screening bound (keeps it exact)


@dataclass
class ConflictReport:
    """Which samples changed and why. Indices refer to the input arrays (new: 0..m-1, old: 0..n-1).

    Attributes:
        new_group: ``(m,)`` int64 group id (= the seed's new index) of each new sample, -1 if none.
        new_omega: ``(m,)`` float32 omega of each new sample in its group, NaN if in no group.
        new_replaced: ``(k,)`` int64 new indices whose label was replaced.
        new_winner_index / new_winner_is_new: ``(k,)`` the sample whose label they received.
        old_replaced / old_winner_index / old_winner_is_new: the same for stored samples.
        group_seed: ``(G,)`` int64 seed (new index) of every group.
        group_size: ``(G,)`` int64 number of members (stored + new).
        group_winner_index / group_winner_is_new / group_best_omega: ``(G,)`` the winner.
        num_old_members: stored samples that belong to some group.
        screened_rows: stored rows skipped by the exact screen (diagnostic).
        radius: the radius used by ``similarity="action-radius"`` (standardised units), NaN for
            the cosine measures.
    """

    new_group: np.ndarray
    new_omega: np.ndarray
    new_replaced: np.ndarray
    new_winner_index: np.ndarray
    new_winner_is_new: np.ndarray
    old_replaced: np.ndarray
    old_winner_index: np.ndarray
    old_winner_is_new: np.ndarray
    group_seed: np.ndarray
    group_size: np.ndarray
    group_winner_index: np.ndarray
    group_winner_is_new: np.ndarray
    group_best_omega: np.ndarray
    num_old_members: int
    screened_rows: int = 0
    radius: float = float("nan")

    @property
    def num_groups(self) -> int:
        return int(self.group_seed.size)

    def summary(self) -> dict[str, float]:
        """Small JSON-able digest for logs."""
        sizes = self.group_size
        extra = {"radius": float(self.radius)} if np.isfinite(self.radius) else {}
        return extra | {
            "groups": self.num_groups,
            "old_members": self.num_old_members,
            "new_replaced": int(self.new_replaced.size),
            "old_replaced": int(self.old_replaced.size),
            "mean_group_size": float(sizes.mean()) if sizes.size else 0.0,
            "max_group_size": int(sizes.max()) if sizes.size else 0,
        }


@dataclass
class ResolutionResult:
    """New labels for D_j (``new_actions``, ``(m, A)``) and D (``old_actions``, ``(n, A)``)."""

    new_actions: np.ndarray
    old_actions: np.ndarray
    report: ConflictReport


def unit_rows(x: np.ndarray) -> np.ndarray:
    """``(N, d)`` -> float32 rows scaled to unit length; zero rows stay zero."""
    t = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))
    norms = torch.linalg.vector_norm(t, dim=1, keepdim=True)
    return torch.where(norms > 0, t / torch.where(norms > 0, norms, 1.0), 0.0).numpy()


def standardized_rows(old: np.ndarray, new: np.ndarray, *, scale: bool
                      ) -> tuple[np.ndarray, np.ndarray]:
    """``old`` ``(n, d)`` and ``new`` ``(m, d)`` minus the per-feature mean of ``old`` and, with
    ``scale``, divided by its per-feature standard deviation (float64 statistics; a feature whose
    standard deviation is 0, or below 1e-6 of its magnitude, keeps scale 1). float32 copies."""
    o = np.asarray(old, dtype=np.float64)
    mu = o.mean(axis=0)
    if scale:
        sd = o.std(axis=0)
        sd = np.where(sd > 1e-6 * np.maximum(np.abs(mu), 1.0), sd, 1.0)
    else:
        sd = np.ones_like(mu)
    return (((o - mu) / sd).astype(np.float32),
            ((np.asarray(new, dtype=np.float64) - mu) / sd).astype(np.float32))


def calibrate_radius(z: np.ndarray, labels: np.ndarray, source: np.ndarray,
                     tolerance: np.ndarray, mismatch: float, *, anchors: int = 512,
                     rows: int = 8192, neighbours: int = 32) -> float:
    """The radius of ``similarity="action-radius"``, from the sources' own labels.

    Calibration pairs: every ``anchors``-th-spaced row of an evenly strided subset of at most
    ``rows`` rows of ``z`` (so at most ``anchors`` anchors), each with its ``neighbours`` nearest
    rows of that subset that come from the *same source* (one source labels both, so a label
    difference says the states need different actions, not that the sources disagree). A pair
    *mismatches* if ``|a_i - a_j| > tolerance`` in some action dimension. Sorted by distance
    ``d_1 <= ... <= d_P``, with ``F_k`` the fraction of mismatches among the first ``k`` pairs,
    the radius is ``d_{k+1}`` for the largest ``k`` with ``F_k <= mismatch`` and
    ``d_{k+1} > d_k`` (so a radius never splits tied pairs), or ``d_P`` when ``F_P <= mismatch``.
    Then exactly the pairs closer than the radius, a set with at most that share of mismatches,
    count as similar. 0 when even the nearest pair mismatches or no pair exists. Equivalently:
    the ``1 - mismatch`` quantile of ``max_k |a_ik - a_jk| / tolerance_k`` over the pairs within
    the radius is at most 1. Deterministic (no random draw).

    Args:
        z: ``(n, d)`` float32 rows, already standardised (:func:`standardized_rows`).
        labels: ``(n, A)`` the labels as the sources gave them.
        source: ``(n,)`` integer source (expert) of each row.
        tolerance: ``(A,)`` largest label difference that still counts as the same action, in
            the labels' units (inf: the dimension is ignored).
        mismatch: the tolerated share of mismatching pairs within the radius, in ``[0, 1)``.

    Returns:
        The radius, in the units of ``z`` (float, >= 0).
    """
    n = z.shape[0]
    if n < 2:
        return 0.0
    cand = np.arange(0, n, -(-n // rows))
    anc = np.arange(0, cand.size, -(-cand.size // anchors))  # positions within cand
    zc = torch.from_numpy(np.ascontiguousarray(z[cand], dtype=np.float32))
    za = zc[torch.from_numpy(anc)]
    d2 = ((za * za).sum(1)[:, None] + (zc * zc).sum(1)[None, :] - 2.0 * (za @ zc.T)).clamp_(min=0.0)
    src = np.asarray(source)[cand]
    other = torch.from_numpy(src[anc][:, None] != src[None, :])
    other[torch.arange(anc.size), torch.from_numpy(anc)] = True  # not the anchor itself
    d2[other] = float("inf")
    k = min(neighbours, cand.size - 1)
    vals, idx = torch.topk(d2, k, dim=1, largest=False, sorted=False)
    vals_np, idx_np = vals.numpy().ravel(), idx.numpy().ravel()
    ok = np.isfinite(vals_np)
    if not ok.any():
        return 0.0
    lab = np.asarray(labels, dtype=np.float64)[cand]
    a_anchor = np.repeat(lab[anc], k, axis=0)[ok]
    a_near = lab[idx_np[ok]]
    tol = np.asarray(tolerance, dtype=np.float64)
    bad = (np.abs(a_anchor - a_near) > tol).any(axis=1)
    d = np.sqrt(vals_np[ok].astype(np.float64))
    order = np.lexsort((bad, d))  # by distance; within a tie the outcome does not matter
    d, bad = d[order], bad[order]
    frac = np.cumsum(bad) / np.arange(1, d.size + 1)
    if frac[-1] <= mismatch:
        return float(d[-1])
    valid = (frac[:-1] <= mismatch) & (d[1:] > d[:-1])
    if not valid.any():
        return 0.0
    return float(d[1:][np.flatnonzero(valid)[-1]])


def _radius_rows(z: np.ndarray, stored: bool) -> np.ndarray:
    """Augmented rows whose products are minus the squared distances (module doc): stored rows
    ``[z, |z|^2, 1]``, new rows ``[2 z, -1, -|z|^2]``."""
    sq = (z.astype(np.float64) ** 2).sum(1)
    if stored:
        return np.column_stack([z, sq, np.ones_like(sq)]).astype(np.float32)
    return np.column_stack([2.0 * z, -np.ones_like(sq), -sq]).astype(np.float32)


def _screen_basis(old_u: np.ndarray, new_u: np.ndarray, k: int) -> np.ndarray:
    """Orthonormal ``(d, k)`` basis: top-k eigenvectors of the rows' second-moment matrix."""
    stride = max(1, old_u.shape[0] // 16384)
    sample = np.concatenate([old_u[::stride], new_u]).astype(np.float64)
    _, vecs = np.linalg.eigh(sample.T @ sample)
    return np.ascontiguousarray(vecs[:, ::-1][:, :k]).astype(np.float32)


def _minmax_term(values: np.ndarray, group_starts: np.ndarray, group_of: np.ndarray) -> np.ndarray:
    """Per-member min-max normalisation within its group; zero range or NaN -> 0."""
    v = values.astype(np.float64)
    finite = np.isfinite(v)
    lo = np.minimum.reduceat(np.where(finite, v, np.inf), group_starts)[group_of]
    hi = np.maximum.reduceat(np.where(finite, v, -np.inf), group_starts)[group_of]
    rng = hi - lo
    ok = finite & np.isfinite(rng) & (rng > 0)
    out = np.zeros_like(v)
    out[ok] = (v[ok] - lo[ok]) / rng[ok]
    return out


def _empty_report(m: int) -> ConflictReport:
    e_i = np.zeros(0, dtype=np.int64)
    e_b = np.zeros(0, dtype=bool)
    return ConflictReport(
        new_group=np.full(m, -1, dtype=np.int64),
        new_omega=np.full(m, np.nan, dtype=np.float32),
        new_replaced=e_i, new_winner_index=e_i, new_winner_is_new=e_b,
        old_replaced=e_i, old_winner_index=e_i, old_winner_is_new=e_b,
        group_seed=e_i, group_size=e_i, group_winner_index=e_i, group_winner_is_new=e_b,
        group_best_omega=np.zeros(0, dtype=np.float32), num_old_members=0,
    )


@dataclass
class _Members:
    """The member table of the groups, one entry per member, sorted by group, stored before new,
    then index: its group (the seed's new index), whether it is new, its index in D_j or D, its
    sigma and progress; ``starts`` (first entry of each group) and ``group_of`` (group number of
    each entry)."""

    group: np.ndarray
    is_new: np.ndarray
    index: np.ndarray
    sigma: np.ndarray
    prog: np.ndarray
    starts: np.ndarray
    group_of: np.ndarray


def _similar_stored(q: np.ndarray, d_u: np.ndarray, epsilon: float, block_size: int,
                    screen_dim: int) -> tuple[np.ndarray, np.ndarray, int] | None:
    """Step 1: every stored row with a similar new one, attached to its most similar new row.

    ``q`` ``(m, d)`` and ``d_u`` ``(n, d)`` are unit rows. Blocks of ``block_size`` stored rows
    are multiplied exactly, behind the exact screen while it pays (module doc). Returns
    ``(stored indices, the new index each is attached to, rows screened out)``, or ``None`` when
    no pair is similar.
    """
    m, n = q.shape[0], d_u.shape[0]
    q_t = torch.from_numpy(q)
    q_tt = q_t.T.contiguous()
    use_screen = 0 < screen_dim < q.shape[1] and n > block_size and n * m > 10**7
    if use_screen:
        basis = torch.from_numpy(_screen_basis(d_u, q, screen_dim))
        qp = q_t @ basis
        q_res = torch.sqrt(torch.clamp(1.0 - (qp * qp).sum(1), min=0.0)) + _SCREEN_MARGIN

    out_buf = torch.empty(block_size, m)
    match_rows: list[np.ndarray] = []
    match_cols: list[np.ndarray] = []
    screened = 0
    for start in range(0, n, block_size):
        block = torch.from_numpy(d_u[start:start + block_size])
        rows = None
        if use_screen and start >= 4 * block_size and screened < 0.25 * start:
            use_screen = False  # the screen does not pay on these data: plain exact blocks
        if use_screen:
            bp = block @ basis
            b_res = torch.sqrt(torch.clamp(1.0 - (bp * bp).sum(1), min=0.0))
            tau = epsilon - float(b_res.max()) * q_res - _SCREEN_MARGIN  # (m,)
            if bool((tau > 0).all()):
                bound = (bp @ (qp / tau[:, None]).T).numpy()  # > 1  <=>  <Pa,Pb> > tau_j
                rows = np.flatnonzero(bound.max(axis=1) > 1.0)
                screened += block.shape[0] - rows.size
                if rows.size == 0:
                    continue
        if rows is None and block.shape[0] == block_size:
            torch.matmul(block, q_tt, out=out_buf)  # reuse one (block_size, m) buffer
            sims = out_buf.numpy()
        else:
            sub = block if rows is None else block[torch.from_numpy(rows)]
            sims = (sub @ q_tt).numpy()
        best = sims.argmax(axis=1)
        best_sim = sims[np.arange(sims.shape[0]), best]
        hit = best_sim > epsilon
        if hit.any():
            local = np.flatnonzero(hit) if rows is None else rows[hit]
            match_rows.append(local + start)
            match_cols.append(best[hit])

    if not match_rows:
        return None
    old_idx = np.concatenate(match_rows).astype(np.int64)
    old_seed = np.concatenate(match_cols).astype(np.int64)
    return old_idx, old_seed, screened


def _orphans(q: np.ndarray, d_u: np.ndarray, old_idx: np.ndarray, old_seed: np.ndarray,
             epsilon: float, block_size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step 2: the seeds (new rows with an attached stored row) and the orphans (new rows with
    a similar stored row but none attached), each orphan in the group of its most similar
    attached stored row. Returns ``(seeds, orphan indices, their groups)``."""
    m = q.shape[0]
    is_seed = np.zeros(m, dtype=bool)
    is_seed[old_seed] = True
    orphans = np.flatnonzero(~is_seed)
    orphan_idx = np.zeros(0, dtype=np.int64)
    orphan_group = np.zeros(0, dtype=np.int64)
    if orphans.size:
        cand = torch.from_numpy(d_u[old_idx])
        best_val = np.full(orphans.size, -np.inf, dtype=np.float32)
        best_pos = np.zeros(orphans.size, dtype=np.int64)
        q_orph = torch.from_numpy(q)[torch.from_numpy(orphans)]
        for start in range(0, old_idx.size, block_size):
            sims = (q_orph @ cand[start:start + block_size].T).numpy()  # (orphans, block)
            arg = sims.argmax(axis=1)
            val = sims[np.arange(orphans.size), arg]
            better = val > best_val
            best_val[better] = val[better]
            best_pos[better] = arg[better] + start
        ok = best_val > epsilon
        orphan_idx = orphans[ok]
        orphan_group = old_seed[best_pos[ok]]  # group of the most similar stored sample
    return np.flatnonzero(is_seed), orphan_idx, orphan_group


def _member_table(seeds: np.ndarray, orphan_idx: np.ndarray, orphan_group: np.ndarray,
                  old_idx: np.ndarray, old_seed: np.ndarray, new_safety: np.ndarray,
                  new_progress: np.ndarray, old_safety: np.ndarray,
                  old_progress: np.ndarray) -> _Members:
    """Step 3: the groups' members (seeds, orphans, attached stored rows) with their scores,
    sorted by group, then stored before new, then index."""
    mem_group = np.concatenate([seeds, orphan_group, old_seed])
    mem_is_new = np.concatenate([np.ones(seeds.size + orphan_idx.size, bool),
                                 np.zeros(old_idx.size, bool)])
    mem_index = np.concatenate([seeds, orphan_idx, old_idx])
    new_s = np.asarray(new_safety, dtype=np.float64)
    new_p = np.asarray(new_progress, dtype=np.float64)
    old_s = np.asarray(old_safety, dtype=np.float64)
    old_p = np.asarray(old_progress, dtype=np.float64)
    mem_sigma = np.where(mem_is_new, new_s[np.where(mem_is_new, mem_index, 0)],
                         old_s[np.where(mem_is_new, 0, mem_index)])
    mem_prog = np.where(mem_is_new, new_p[np.where(mem_is_new, mem_index, 0)],
                        old_p[np.where(mem_is_new, 0, mem_index)])

    order = np.lexsort((mem_index, mem_is_new, mem_group))
    mem_group, mem_is_new, mem_index = mem_group[order], mem_is_new[order], mem_index[order]
    starts = np.flatnonzero(np.r_[True, mem_group[1:] != mem_group[:-1]])
    group_of = np.cumsum(np.r_[False, mem_group[1:] != mem_group[:-1]])
    return _Members(mem_group, mem_is_new, mem_index, mem_sigma[order], mem_prog[order],
                    starts, group_of)


def _winners(mem: _Members, weights: tuple[float, float], keep_on_full_tie: bool
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Steps 3-4: omega per member, each group's winner (highest omega, then stored before
    new, then lowest index) and who is replaced. Returns ``(omega, winner position per group,
    winner position per member, replaced per member)``."""
    omega = (weights[0] * _minmax_term(mem.sigma, mem.starts, mem.group_of)
             + weights[1] * _minmax_term(mem.prog, mem.starts, mem.group_of))
    win_order = np.lexsort((mem.index, mem.is_new, -omega, mem.group_of))
    g_sorted = mem.group_of[win_order]
    first = np.flatnonzero(np.r_[True, g_sorted[1:] != g_sorted[:-1]])
    winner_pos = win_order[first]  # one per group, in group order
    g_win = winner_pos[mem.group_of]
    replaced = np.arange(mem.index.size) != g_win
    if keep_on_full_tie:
        omax = np.maximum.reduceat(omega, mem.starts)
        omin = np.minimum.reduceat(omega, mem.starts)
        replaced &= (omax > omin)[mem.group_of]
    return omega, winner_pos, g_win, replaced


def _consensus_winners(mem: _Members, labels: np.ndarray, scale: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step 4 under ``winner="consensus"``: in each group the member whose label is closest to
    the group's per-dimension median label (L-infinity of the differences divided by ``scale``,
    ``(A,)``), ties to stored before new, then lowest index. ``labels`` ``(members, A)`` are
    the members' labels in the member table's order. Returns ``(winner position per group,
    winner position per member, replaced per member)``."""
    lab = labels.astype(np.float64)
    sizes = np.diff(np.r_[mem.starts, mem.index.size])
    lo, hi = mem.starts + (sizes - 1) // 2, mem.starts + sizes // 2
    median = np.empty((mem.starts.size, lab.shape[1]))
    for k in range(lab.shape[1]):  # members are sorted by group: sorting by (group, value)
        v = lab[np.lexsort((lab[:, k], mem.group_of)), k]  # keeps each group's block in place
        median[:, k] = 0.5 * (v[lo] + v[hi])
    dist = (np.abs(lab - median[mem.group_of]) / scale).max(axis=1)
    win_order = np.lexsort((mem.index, mem.is_new, dist, mem.group_of))
    g_sorted = mem.group_of[win_order]
    winner_pos = win_order[np.flatnonzero(np.r_[True, g_sorted[1:] != g_sorted[:-1]])]
    g_win = winner_pos[mem.group_of]
    return winner_pos, g_win, np.arange(mem.index.size) != g_win


def _labels_of(is_new: np.ndarray, index: np.ndarray, new_actions: np.ndarray,
               old_actions: np.ndarray) -> np.ndarray:
    """``(k, A)`` copies of the labels of k samples, each a new (``is_new``) or a stored one at
    ``index``."""
    return np.where(is_new[:, None], new_actions[np.where(is_new, index, 0)],
                    old_actions[np.where(is_new, 0, index)])


def _label_scale(action_tolerance: np.ndarray | tuple[float, ...] | None, act_dim: int) -> np.ndarray:
    """``(A,)`` the consensus winner's unit per action dimension: the tolerance where it is a
    positive number, inf (the dimension ignored) where it is inf, 1 otherwise or without one."""
    if action_tolerance is None:
        return np.ones(act_dim)
    tol = np.asarray(action_tolerance, dtype=np.float64)
    return np.where(np.isfinite(tol) & (tol > 0), tol, np.where(np.isinf(tol), np.inf, 1.0))


def _conflicts_with_winner(labels: np.ndarray, g_win: np.ndarray, tolerance: np.ndarray
                           ) -> np.ndarray:
    """``(members,)`` True where a member's label (``labels`` ``(members, A)``, in the member
    table's order) differs from its group winner's (member position ``g_win``) by more than
    ``tolerance`` ``(A,)`` in some dimension (``|a_k - w_k| > tol_k``; an infinite tolerance
    ignores its dimension), the test ``overwrite="conflicting"`` relabels by."""
    lab = labels.astype(np.float64)
    return (np.abs(lab - lab[g_win]) > tolerance).any(axis=1)


def _relabel(mem: _Members, g_win: np.ndarray, replaced: np.ndarray, new_actions: np.ndarray,
             old_actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every replaced member takes its group winner's label, in place (winners' labels are read
    before any is written). Returns ``(winner index per member, winner is new per member,
    replaced new members, replaced stored members)``."""
    win_idx, win_new = mem.index[g_win], mem.is_new[g_win]
    win_labels = _labels_of(win_new, win_idx, new_actions, old_actions)  # copies, before writing
    rn = replaced & mem.is_new
    ro = replaced & ~mem.is_new
    new_actions[mem.index[rn]] = win_labels[rn]
    old_actions[mem.index[ro]] = win_labels[ro]
    return win_idx, win_new, rn, ro


def _report(mem: _Members, omega: np.ndarray, winner_pos: np.ndarray, win_idx: np.ndarray,
            win_new: np.ndarray, rn: np.ndarray, ro: np.ndarray, m: int, screened: int
            ) -> ConflictReport:
    """The :class:`ConflictReport` of the resolved groups (``rn``/``ro``: replaced new/stored
    members; ``win_idx``/``win_new``: each member's winner)."""
    new_group = np.full(m, -1, dtype=np.int64)
    new_omega = np.full(m, np.nan, dtype=np.float32)
    new_group[mem.index[mem.is_new]] = mem.group[mem.is_new]
    new_omega[mem.index[mem.is_new]] = omega[mem.is_new]
    o_new = np.argsort(mem.index[rn], kind="stable")
    o_old = np.argsort(mem.index[ro], kind="stable")
    return ConflictReport(
        new_group=new_group,
        new_omega=new_omega,
        new_replaced=mem.index[rn][o_new],
        new_winner_index=win_idx[rn][o_new],
        new_winner_is_new=win_new[rn][o_new],
        old_replaced=mem.index[ro][o_old],
        old_winner_index=win_idx[ro][o_old],
        old_winner_is_new=win_new[ro][o_old],
        group_seed=mem.group[mem.starts],
        group_size=np.diff(np.r_[mem.starts, mem.index.size]).astype(np.int64),
        group_winner_index=mem.index[winner_pos],
        group_winner_is_new=mem.is_new[winner_pos],
        group_best_omega=omega[winner_pos].astype(np.float32),
        num_old_members=int(mem.is_new.size - mem.is_new.sum()),
        screened_rows=screened,
    )


def _similarity_space(
    new_obs: np.ndarray, old_obs: np.ndarray, old_actions: np.ndarray, similarity: str,
    epsilon: float, screen_dim: int, old_unit: np.ndarray | None, old_source: np.ndarray | None,
    old_original_actions: np.ndarray | None, action_tolerance: np.ndarray | tuple[float, ...] | None,
    radius_mismatch: float, radius: float | None,
) -> tuple[np.ndarray | None, np.ndarray | None, float, int, float]:
    """The rows and threshold that :func:`_similar_stored` compares, for ``similarity``.

    Returns ``(q, d_u, epsilon, screen_dim, radius)``: new and stored rows whose dot product is
    the similarity score, the score threshold, the screen dimension, and the radius used
    (NaN unless ``"action-radius"``). ``q`` is None when the calibrated radius is not positive
    (nothing is similar).
    """
    used_radius = float("nan")
    if similarity == "cosine":
        q = unit_rows(new_obs)
        d_u = unit_rows(old_obs) if old_unit is None else old_unit
    elif similarity == "centred-cosine":
        old_c, new_c = standardized_rows(old_obs, new_obs, scale=False)
        q, d_u = unit_rows(new_c), unit_rows(old_c)
    else:
        old_z, new_z = standardized_rows(old_obs, new_obs, scale=True)
        if radius is None:
            if old_source is None or action_tolerance is None:
                raise ValueError("similarity = 'action-radius' needs old_source and "
                                 "action_tolerance to calibrate its radius (or a fixed radius)")
            if not 0.0 <= radius_mismatch < 1.0:
                raise ValueError(f"radius_mismatch = {radius_mismatch!r}: must be in [0, 1)")
            calib = old_actions if old_original_actions is None else old_original_actions
            radius = calibrate_radius(old_z, calib, old_source, np.asarray(action_tolerance),
                                      radius_mismatch)
        used_radius = float(radius)
        if not used_radius > 0.0:
            return None, None, epsilon, screen_dim, used_radius
        q, d_u = _radius_rows(new_z, stored=False), _radius_rows(old_z, stored=True)
        epsilon, screen_dim = -used_radius * used_radius, 0  # score -|z_i - z_j|^2 > -r^2
    return q, d_u, epsilon, screen_dim, used_radius


def _check_rules(similarity: str, winner: str, overwrite: str,
                 action_tolerance: np.ndarray | tuple[float, ...] | None) -> None:
    """A ``ValueError`` naming the argument when a rule of :func:`resolve_conflicts` is unknown
    or lacks what it needs."""
    for name, value, rules in (("similarity", similarity, SIMILARITIES),
                               ("winner", winner, WINNER_RULES),
                               ("overwrite", overwrite, OVERWRITE_RULES)):
        if value not in rules:
            raise ValueError(f"{name} = {value!r}: choose one of {list(rules)}")
    if overwrite == "conflicting" and action_tolerance is None:
        raise ValueError("overwrite = 'conflicting' needs action_tolerance (when two labels "
                         "conflict)")


def resolve_conflicts(
    new_obs: np.ndarray,
    new_safety: np.ndarray,
    new_progress: np.ndarray,
    new_actions: np.ndarray,
    old_obs: np.ndarray,
    old_safety: np.ndarray,
    old_progress: np.ndarray,
    old_actions: np.ndarray,
    *,
    epsilon: float = 0.95,
    weights: tuple[float, float] = (1.0, 1.0),
    keep_on_full_tie: bool = False,
    block_size: int = 16384,
    screen_dim: int = 16,
    old_unit: np.ndarray | None = None,
    similarity: str = "cosine",
    old_source: np.ndarray | None = None,
    old_original_actions: np.ndarray | None = None,
    action_tolerance: np.ndarray | tuple[float, ...] | None = None,
    radius_mismatch: float = 0.05,
    radius: float | None = None,
    winner: str = "omega",
    overwrite: str = "all",
) -> ResolutionResult:
    """Resolve label conflicts between new samples D_j and stored samples D (see module doc).

    The steps: similar stored rows attached to their most similar new row
    (:func:`_similar_stored`), orphans (:func:`_orphans`), the member table
    (:func:`_member_table`), omega and the winners (:func:`_winners`), the relabelling, the
    report (:func:`_report`).

    Args:
        new_obs: ``(m, d)`` observations of D_j. new_safety, new_progress: ``(m,)`` sigma and
            progress. new_actions: ``(m, A)`` labels.
        old_obs, old_safety, old_progress, old_actions: the same for D, ``(n, ...)``.
        epsilon: similarity threshold; pairs with cosine > epsilon are similar; >= 1 disables.
        weights: ``(w_safety, w_progress)`` of the two min-max terms of omega.
        keep_on_full_tie: leave a group unchanged when all its members have the same omega.
        block_size: stored rows per similarity block (memory ~ block_size * m * 4 bytes).
        screen_dim: dimension of the exact screening subspace; 0 disables the screen.
        old_unit: optional precomputed ``unit_rows(old_obs)`` (saves one pass over D; used by
            ``similarity="cosine"`` only).
        similarity: one of :data:`SIMILARITIES` (module doc): ``"cosine"`` (the paper),
            ``"centred-cosine"`` or ``"action-radius"`` (``epsilon`` unused; >= 1 does not
            disable it).
        old_source: ``(n,)`` integer source (expert) of each stored sample; needed by
            ``"action-radius"`` unless ``radius`` is given.
        old_original_actions: ``(n, A)`` the stored samples' labels as their sources gave them
            (before any relabelling), for the calibration; default ``old_actions``.
        action_tolerance: ``(A,)`` label difference that still counts as the same action;
            needed by ``"action-radius"`` unless ``radius`` is given.
        radius_mismatch: the tolerated share of mismatching calibration pairs, in ``[0, 1)``.
        radius: a fixed radius (standardised units) instead of the calibrated one.
        winner: one of :data:`WINNER_RULES` (module doc, step 4): ``"omega"`` (the paper) or
            ``"consensus"`` (the member closest to the group's median label, measured in
            ``action_tolerance`` units when given; ``keep_on_full_tie`` does not apply).
        overwrite: one of :data:`OVERWRITE_RULES` (module doc, step 4): ``"all"`` (the paper)
            or ``"conflicting"`` (only members whose label differs from the winner's by more
            than ``action_tolerance``, which it needs).

    Returns:
        :class:`ResolutionResult` with copies of both label arrays (changed rows replaced) and a
        :class:`ConflictReport`.
    """
    new_actions = np.array(new_actions, dtype=np.float32, copy=True)
    old_actions = np.array(old_actions, dtype=np.float32, copy=True)
    m, n = new_actions.shape[0], old_actions.shape[0]
    _check_rules(similarity, winner, overwrite, action_tolerance)
    if m == 0 or n == 0 or (epsilon >= 1.0 and similarity != "action-radius"):
        return ResolutionResult(new_actions, old_actions, _empty_report(m))

    q, d_u, epsilon, screen_dim, used_radius = _similarity_space(
        new_obs, old_obs, old_actions, similarity, epsilon, screen_dim, old_unit, old_source,
        old_original_actions, action_tolerance, radius_mismatch, radius)
    pairs = None if q is None else _similar_stored(q, d_u, epsilon, block_size, screen_dim)
    if pairs is None:
        rep = _empty_report(m)
        rep.radius = used_radius
        return ResolutionResult(new_actions, old_actions, rep)
    old_idx, old_seed, screened = pairs
    seeds, orphan_idx, orphan_group = _orphans(q, d_u, old_idx, old_seed, epsilon, block_size)
    mem = _member_table(seeds, orphan_idx, orphan_group, old_idx, old_seed, new_safety,
                        new_progress, old_safety, old_progress)
    omega, winner_pos, g_win, replaced = _winners(mem, weights, keep_on_full_tie)
    labels = None  # the members' labels, taken once for the rules that read them
    if winner == "consensus" or overwrite == "conflicting":
        labels = _labels_of(mem.is_new, mem.index, new_actions, old_actions)
    if winner == "consensus":
        winner_pos, g_win, replaced = _consensus_winners(
            mem, labels, _label_scale(action_tolerance, new_actions.shape[1]))
    if overwrite == "conflicting":
        replaced &= _conflicts_with_winner(labels, g_win,
                                           np.asarray(action_tolerance, dtype=np.float64))
    win_idx, win_new, rn, ro = _relabel(mem, g_win, replaced, new_actions, old_actions)
    report = _report(mem, omega, winner_pos, win_idx, win_new, rn, ro, m, screened)
    report.radius = used_radius
    return ResolutionResult(new_actions, old_actions, report)
