# Fig. 5 and Table II: HG-DAgger + data filter against HG-DAgger with its data randomly truncated
# to the size the filter would have kept, one expert, P(U) from 0.1 to 1.0.
name: filter-study
kind: filter-study
description: >
  One expert with P(U) in {0.1, ..., 1.0}; HG-DAgger + filter vs HG-DAgger + random truncation
  to equal size; final-checkpoint outcome rates and the removal ratio r_beta per P(U).
paper_reference: "Sun et al., MEGA-DAgger, Sec. IV-B, Fig. 5 and Table II"
tracks: [default]
methods: [hg-dagger-filter, hg-dagger-random-trunc]
trials: 1
experts: {count: 1, p_undesired: 0.5, baselines: single}
parameter: {name: p_undesired, values: [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]}
training: {rollouts: 1000, checkpoint_every: 100, updates_per_round: 1000, train_every: rollout}
evaluation: {rollouts: 100, seed: 0}
profiles:
  quick:
    parameter: {name: p_undesired, values: [0.2, 0.5, 0.8, 1.0]}
    training.rollouts: 100
    training.checkpoint_every: 50
    training.updates_per_round: 150
  tiny:
    parameter: {name: p_undesired, values: [0.5]}
    training.rollouts: 4
    training.checkpoint_every: 2
    training.updates_per_round: 5
    evaluation.rollouts: 4
