# Appendix: the truncation length beta of the data filter, 0..100 steps (HG-DAgger + filter).
name: beta-sweep
kind: beta-sweep
description: >
  HG-DAgger + data filter trained with beta in {0, 10, ..., 100}; final-checkpoint overtake and
  collision rates per beta.
paper_reference: "Sun et al., MEGA-DAgger, Appendix, Fig. 8"
tracks: [default]
methods: [hg-dagger-filter]
trials: 1
experts: {count: 1, p_undesired: 0.5, baselines: single}
parameter: {name: filter_beta, values: [0, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100]}
training: {rollouts: 1000, checkpoint_every: 100, updates_per_round: 1000, train_every: rollout}
evaluation: {rollouts: 100, seed: 0}
profiles:
  quick:
    parameter: {name: filter_beta, values: [0, 30, 70, 100]}
    training.rollouts: 100
    training.checkpoint_every: 50
    training.updates_per_round: 150
  tiny:
    parameter: {name: filter_beta, values: [0, 70]}
    training.rollouts: 4
    training.checkpoint_every: 2
    training.updates_per_round: 5
    evaluation.rollouts: 4
