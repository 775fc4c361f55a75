# Fig. 6 of the paper: MEGA-DAgger against HG-DAgger + data filter, HG-DAgger, DAgger and BC.
name: method-comparison
kind: method-comparison
description: >
  Every method trains for 1000 rollouts; a checkpoint every 100 rollouts is evaluated on 100
  paired overtaking episodes; 5 trials (training seeds); mean and 95% CI per checkpoint.
paper_reference: "Sun et al., MEGA-DAgger, Sec. IV-C, Fig. 6"
tracks: [default, hairpin-loop]
methods: [mega-dagger, hg-dagger-filter, hg-dagger, dagger, bc]
trials: 5
experts: {count: 5, p_undesired: 0.5, baselines: single}
training: {rollouts: 1000, checkpoint_every: 100, updates_per_round: 1000, train_every: rollout}
evaluation: {rollouts: 100, seed: 0}
profiles:
  quick:
    tracks: [default]
    trials: 2
    training.rollouts: 150
    training.checkpoint_every: 50
    training.updates_per_round: 150
    evaluation.rollouts: 100
  tiny:
    tracks: [default]
    methods: [mega-dagger, hg-dagger]
    trials: 1
    training.rollouts: 4
    training.checkpoint_every: 2
    training.updates_per_round: 5
    evaluation.rollouts: 4  # = experts-table's source_evaluation: the runs are shared
