# MEGA-DAgger on Map 2 under `fidelity: authors-code` at the paper's scale with the conflict
# resolution of the authors' released script in place of the paper's (training.resolver_rule:
# authors; docs/learning.md), paired by trial with the MEGA-DAgger units of
# docs/results/map2-authors (reused: same ids). Beside resolver-off.yaml (no resolution at all).
name: map2-authors-resolver
kind: ablation
description: >
  MEGA-DAgger on Map 2 for 1000 rollouts (1000 Adam steps after each) under the authors' code,
  with the paper's conflict resolution and with the authors' released rule (each expert-labelled
  sample, before the filter's cut, overwrites its similar stored labels when it beats them all);
  checkpoints every 100 rollouts on 100 paired episodes under the authors' rules; 3 trials
  paired with docs/results/map2-authors.
paper_reference: "diagnostic for Sun et al., MEGA-DAgger, Sec. IV-C, Fig. 6 on Map 2"
tracks: [default]
trials: 3
fidelity: authors-code
experts: {count: 5, p_undesired: 0.5, baselines: single}
training: {rollouts: 1000, checkpoint_every: 100, updates_per_round: 1000, train_every: rollout}
evaluation: {rollouts: 100, seed: 0}
baseline_arm: baseline
baseline_from: docs/results/map2-authors
arms:
  - name: baseline
    methods: [mega-dagger]
    description: MEGA-DAgger as docs/results/map2-authors runs it (reused)
  - name: authors-resolver
    methods: [mega-dagger]
    training: {resolver_rule: authors}
    description: the same with the authors' released conflict-resolution rule
