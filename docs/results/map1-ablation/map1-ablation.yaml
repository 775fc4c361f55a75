# The two changes that helped MEGA-DAgger on Map 1 at quick scale (docs/results/map1-diagnostics),
# at the paper's scale: a paired ablation against the paper-profile Map 1 run, whose MEGA-DAgger
# units are reused (same ids, same numerics). Not an experiment of the paper.
name: map1-ablation
kind: ablation
description: >
  MEGA-DAgger on Map 1 for 1000 rollouts (1000 Adam steps after each) with the authors'
  epsilon 0.9995, with the data filter also cutting the last beta samples before a collision
  (the authors' code), and with both; HG-DAgger + filter with the collision cut; checkpoints
  every 100 rollouts on 100 paired episodes;
  5 trials paired with docs/results/map1-paper.
paper_reference: "diagnostic for Sun et al., MEGA-DAgger, Sec. IV-C, Fig. 6 on Map 1"
tracks: [default]
trials: 5
experts: {count: 5, p_undesired: 0.5, baselines: single}
training: {rollouts: 1000, checkpoint_every: 100, updates_per_round: 1000, train_every: rollout}
evaluation: {rollouts: 100, seed: 0}
baseline_arm: baseline
baseline_from: docs/results/map1-paper
arms:
  - name: baseline
    methods: [mega-dagger, hg-dagger-filter]
    description: the paper-profile Map 1 run (reused)
  - name: eps-0.9995
    methods: [mega-dagger]
    training: {epsilon: 0.9995}
    description: the authors' effective similarity threshold
  - name: cut-after-collisions
    methods: [mega-dagger, hg-dagger-filter]
    training: {filter_truncate_on_outcomes: [collision_wall, collision_opponent]}
    description: the filter also drops the last beta recorded samples before a collision (the authors' code)
  - name: both
    methods: [mega-dagger]
    training: {epsilon: 0.9995, filter_truncate_on_outcomes: [collision_wall, collision_opponent]}
    description: the authors' epsilon and the collision cut together
