"""What the resolver's two scoring options cost at the paper's scale, against the resolver call.

Measured in the same run (best of ``--repeat``), one thread:
- ``merge.safety_ahead`` over a paper-scale dataset (``--rollouts`` rollouts of ``--steps``
  recorded samples, so 350,000 rows by default) at horizon ``--horizon`` (100 steps = 1 s):
  the work ``resolver_safety_horizon`` would add to every rollout's merge if it recomputed
  every row, against ``merge.stored_safety_ahead``, which the merge calls: it computes only the
  rollout appended since the last call (timed for the last of the ``--rollouts`` rollouts);
- ``resolve_conflicts`` with the action radius, 350 new samples against ``--stored`` stored ones
  (108-d, a 12-d subspace plus noise, labels a smooth function of the state so that the radius
  calibration finds neighbours that agree), with the paper's omega winner and with the consensus
  winner (``resolver_winner``), and with the consensus winner relabelling only the members
  whose label conflicts with it (``resolver_overwrite: conflicting``);
- ``conflict_authors.newest_beats_all`` (``resolver_rule: authors``) on the same samples against
  the paper's cosine join (``resolve_conflicts``) at the same ``--epsilon``;
- ``resolver_features: novice``: the novice's features of the new and stored samples
  (``MLPPolicy.features``, the paper's 108-256-256-2 network, untrained) and the action-radius
  resolver on those 256-d features, against the same resolver on the 108-d observations.

Prints the times and the ratios ``safety_ahead / resolver``, ``incremental / full`` and
``consensus / omega``, ``conflicting / all``, ``authors / paper`` and ``novice features /
observations``, and checks that the
incremental values equal the full pass and that all three resolver calls saw the same groups.
Usage: python bench/bench_resolver_options.py [--rollouts 1000] [--steps 350] [--horizon 100]
       [--stored 110000] [--epsilon 0.9995] [--repeat 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from megadagger.experiments.provenance import cpu_model
from megadagger.il.conflict import resolve_conflicts
from megadagger.il.conflict_authors import newest_beats_all
from megadagger.il.dataset import Dataset
from megadagger.il.merge import safety_ahead, stored_safety_ahead
from megadagger.il.policy import MLPPolicy


def best_of(repeat: int, fn) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rollouts", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=350)
    ap.add_argument("--horizon", type=int, default=100)
    ap.add_argument("--stored", type=int, default=110_000)
    ap.add_argument("--epsilon", type=float, default=0.9995)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)

    rid = np.repeat(np.arange(a.rollouts), a.steps)
    step = np.tile(np.arange(a.steps), a.rollouts)
    sigma = rng.random(rid.size).astype(np.float32)
    t_ahead, full = best_of(a.repeat, lambda: safety_ahead(rid, step, sigma, a.horizon))
    t_inc, incremental_ok = float("inf"), True
    for _ in range(a.repeat):  # a dataset of all but the last rollout, then that rollout's merge
        ds = Dataset(1, 1, capacity=rid.size)
        last = rid.size - a.steps
        z = np.zeros((rid.size, 1), np.float32)
        ds.append(z[:last], z[:last], expert_id=0, rollout_id=rid[:last], step=step[:last],
                  safety=sigma[:last], progress=z[:last, 0])
        stored_safety_ahead(ds, a.horizon)
        ds.append(z[last:], z[last:], expert_id=0, rollout_id=rid[last:], step=step[last:],
                  safety=sigma[last:], progress=z[last:, 0])
        t0 = time.perf_counter()
        got = stored_safety_ahead(ds, a.horizon)
        t_inc = min(t_inc, time.perf_counter() - t0)
        incremental_ok &= bool(np.array_equal(got, full))

    n, m, d = a.stored, a.steps, 108
    basis = rng.standard_normal((12, d)).astype(np.float32)
    old = rng.standard_normal((n, 12), dtype=np.float32) @ basis
    old += 0.05 * rng.standard_normal((n, d), dtype=np.float32)
    new = rng.standard_normal((m, 12), dtype=np.float32) @ basis
    new += 0.05 * rng.standard_normal((m, d), dtype=np.float32)
    proj = rng.standard_normal((d, 2)).astype(np.float32) * 0.002
    old_act, new_act = old @ proj, new @ proj
    args = (new, rng.random(m), rng.random(m), new_act, old, rng.random(n), rng.random(n), old_act)
    kw = dict(similarity="action-radius", old_source=np.arange(n) % 5, action_tolerance=(0.1, 1.0))
    t_omega, r_omega = best_of(a.repeat, lambda: resolve_conflicts(*args, **kw))
    t_cons, r_cons = best_of(a.repeat, lambda: resolve_conflicts(*args, winner="consensus", **kw))
    t_conf, r_conf = best_of(a.repeat, lambda: resolve_conflicts(
        *args, winner="consensus", overwrite="conflicting", **kw))
    same_groups = all(np.array_equal(r_omega.report.group_seed, r.report.group_seed)
                      and np.array_equal(r_omega.report.group_size, r.report.group_size)
                      for r in (r_cons, r_conf))

    torch.manual_seed(0)
    novice = MLPPolicy(d, 2, (256, 256))
    t_feat, feats = best_of(a.repeat, lambda: (novice.features(new), novice.features(old)))
    f_args = (feats[0], *args[1:4], feats[1], *args[5:])
    t_on_feat, r_feat = best_of(a.repeat, lambda: resolve_conflicts(*f_args, winner="consensus", **kw))

    t_paper, r_paper = best_of(a.repeat, lambda: resolve_conflicts(*args, epsilon=a.epsilon))
    t_auth, r_auth = best_of(a.repeat, lambda: newest_beats_all(*args, epsilon=a.epsilon))

    out = {
        "cpu": cpu_model(), "rows": int(rid.size), "horizon": a.horizon, "stored": n, "new": m,
        "safety_ahead_s": t_ahead, "stored_safety_ahead_one_rollout_s": t_inc,
        "incremental_over_full": t_inc / t_ahead, "incremental_equals_full": incremental_ok,
        "resolver_omega_s": t_omega, "resolver_consensus_s": t_cons,
        "safety_ahead_over_resolver": t_ahead / t_omega, "consensus_over_omega": t_cons / t_omega,
        "groups": r_omega.report.num_groups, "same_groups": same_groups,
        "resolver_conflicting_s": t_conf, "conflicting_over_all": t_conf / t_cons,
        "relabelled_all": int(r_cons.report.old_replaced.size + r_cons.report.new_replaced.size),
        "relabelled_conflicting": int(r_conf.report.old_replaced.size
                                      + r_conf.report.new_replaced.size),
        "epsilon": a.epsilon, "paper_cosine_s": t_paper, "authors_rule_s": t_auth,
        "authors_over_paper": t_auth / t_paper, "paper_groups": r_paper.report.num_groups,
        "authors_queries": r_auth.queries, "authors_wins": r_auth.wins,
        "novice_features_s": t_feat, "resolver_on_features_s": t_on_feat,
        "features_groups": r_feat.report.num_groups,
        "novice_features_over_observations": (t_feat + t_on_feat) / t_cons,
    }
    if a.json:
        print(json.dumps(out, indent=1))
        return
    print(f"CPU: {out['cpu']}; one thread; best of {a.repeat}")
    print(f"safety_ahead, {rid.size:,} rows, horizon {a.horizon}: {t_ahead * 1e3:.1f} ms; "
          f"stored_safety_ahead after one more rollout: {t_inc * 1e3:.1f} ms "
          f"(ratio {out['incremental_over_full']:.3f}; equal to the full pass: {incremental_ok})")
    print(f"resolve_conflicts, action radius, {m} new x {n:,} stored ({out['groups']} groups): "
          f"omega {t_omega * 1e3:.1f} ms, consensus {t_cons * 1e3:.1f} ms, consensus relabelling "
          f"conflicting members only {t_conf * 1e3:.1f} ms ({out['relabelled_conflicting']} "
          f"relabelled against {out['relabelled_all']})")
    print(f"ratios: safety_ahead / resolver {out['safety_ahead_over_resolver']:.2f}, "
          f"consensus / omega {out['consensus_over_omega']:.2f}, conflicting / all "
          f"{out['conflicting_over_all']:.2f}; same groups: {same_groups}")
    print(f"cosine > {a.epsilon}: the paper's join {t_paper * 1e3:.1f} ms ({out['paper_groups']} groups), "
          f"the authors' rule {t_auth * 1e3:.1f} ms ({r_auth.queries} queries, {r_auth.wins} wins); "
          f"ratio authors / paper {out['authors_over_paper']:.2f}")
    print(f"resolver_features novice: features of {m} new + {n:,} stored {t_feat * 1e3:.1f} ms, "
          f"the consensus resolver on them {t_on_feat * 1e3:.1f} ms ({out['features_groups']} groups); "
          f"ratio (features + resolver) / resolver on the observations "
          f"{out['novice_features_over_observations']:.2f}")


if __name__ == "__main__":
    main()
