# How much of MEGA-DAgger's Map 2 result is its conflict resolution: MEGA-DAgger under
# `fidelity: authors-code` at the paper's scale with the resolver switched off (epsilon 1, the
# paper's appendix), paired by trial with the MEGA-DAgger units of docs/results/map2-authors
# (reused: same ids). Everything else is MEGA-DAgger's: five experts, the CBF filter, the gate.
name: map2-resolver-off
kind: ablation
description: >
  MEGA-DAgger on Map 2 for 1000 rollouts (1000 Adam steps after each) under the authors' code,
  with and without conflict resolution (epsilon 1 disables it); checkpoints every 100 rollouts
  on 100 paired episodes under the authors' rules; 3 trials paired with docs/results/map2-authors.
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
  - name: no-resolver
    methods: [mega-dagger]
    training: {epsilon: 1.0}
    description: the same with conflict resolution off (epsilon 1)
