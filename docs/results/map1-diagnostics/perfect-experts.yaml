# A diagnostic on the paper's Map 1 (not an experiment of the paper): which part of MEGA-DAgger
# holds the learners back there. Quick scale, 3 paired trials, experts with P(U) = 0.0.
name: map1-perfect-experts
kind: ablation
description: >
  MEGA-DAgger, HG-DAgger + filter, HG-DAgger and BC learning from experts with P(U) = 0.0 for
  150 rollouts (150 Adam steps after each), and MEGA-DAgger with its conflict resolution changed
  (the authors' epsilon 0.9995, stored labels never rewritten, resolution off); checkpoints every
  50 rollouts on 100 paired episodes.
paper_reference: "diagnostic for Sun et al., MEGA-DAgger, Sec. IV-C, Fig. 6 on Map 1"
tracks: [default]
trials: 3
experts: {count: 5, p_undesired: 0.0, baselines: single}
training: {rollouts: 150, checkpoint_every: 50, updates_per_round: 150, train_every: rollout}
evaluation: {rollouts: 100, seed: 0}
baseline_arm: baseline
baseline_from: null
arms:
  - name: baseline
    methods: [mega-dagger, hg-dagger-filter, hg-dagger, bc]
    description: the methods as the paper's experiments run them
  - name: eps-0.9995
    methods: [mega-dagger]
    training: {epsilon: 0.9995}
    description: the authors' effective similarity threshold (fewer, smaller conflict groups)
  - name: stored-labels-final
    methods: [mega-dagger]
    training: {relabel_stored: false}
    description: conflict resolution relabels only the new rollout's samples
  - name: no-resolution
    methods: [mega-dagger]
    training: {epsilon: 1.0}
    description: epsilon 1 disables conflict resolution (the paper's appendix)
profiles:
  quick: {}
