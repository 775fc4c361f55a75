# Appendix: the cosine-similarity threshold epsilon of MEGA-DAgger's conflict resolution;
# epsilon x training rollouts -> collision and overtake surfaces. epsilon = 1 disables it.
name: epsilon-sweep
kind: epsilon-sweep
description: >
  MEGA-DAgger trained with epsilon in {0.8, 0.9, 0.95, 0.99, 0.999, 1.0}; every checkpoint is
  evaluated, giving overtake and collision rates over (epsilon, training rollouts).
paper_reference: "Sun et al., MEGA-DAgger, Sec. IV-F and Appendix, Figs. 9-10"
tracks: [default]
methods: [mega-dagger]
trials: 1
experts: {count: 5, p_undesired: 0.5}
parameter: {name: epsilon, values: [0.8, 0.9, 0.95, 0.99, 0.999, 1.0]}
training: {rollouts: 1000, checkpoint_every: 100, updates_per_round: 1000, train_every: rollout}
evaluation: {rollouts: 100, seed: 0}
profiles:
  quick:
    parameter: {name: epsilon, values: [0.9, 0.95, 0.999, 1.0]}
    training.rollouts: 150
    training.checkpoint_every: 50
    training.updates_per_round: 150
  tiny:
    parameter: {name: epsilon, values: [0.95, 1.0]}
    training.rollouts: 4
    training.checkpoint_every: 2
    training.updates_per_round: 5
    evaluation.rollouts: 4
