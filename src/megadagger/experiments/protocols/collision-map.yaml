# Fig. 7: where the MEGA-DAgger policy and each expert collide over 200 evaluation episodes.
name: collision-map
kind: collision-map
description: >
  MEGA-DAgger's best checkpoint (trial 0 of method-comparison) and each of the five experts drive
  200 paired episodes; collision locations are drawn on the track map.
paper_reference: "Sun et al., MEGA-DAgger, Sec. IV-D, Fig. 7"
tracks: [default]
methods: [mega-dagger]
source_method: mega-dagger
trials: 1
experts: {count: 5, p_undesired: 0.5}
training: {rollouts: 1000, checkpoint_every: 100, updates_per_round: 1000, train_every: rollout}
evaluation: {rollouts: 200, seed: 1000}  # held out: checkpoints are picked on seed 0
profiles:
  quick:
    training.rollouts: 150
    training.checkpoint_every: 50
    training.updates_per_round: 150
  tiny:
    training.rollouts: 4
    training.checkpoint_every: 2
    training.updates_per_round: 5
    evaluation.rollouts: 6
    source_evaluation.rollouts: 4
