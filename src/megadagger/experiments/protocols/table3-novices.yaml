# Table III as the authors' code builds it: each "expert" row of their table is an HG-DAgger +
# data filter novice trained on one imperfect expert alone and evaluated at its checkpoint 400
# (docs/experts.md, "Table III"). This protocol trains those five novices; MEGA-DAgger's row comes
# from method-comparison's runs in the same results folder. Trial t of every arm trains with seed
# `seed + t`, so the novices are paired by trial with each other and with method-comparison.
name: table3-novices
kind: ablation
description: >
  HG-DAgger + data filter trained for 400 rollouts on each of the five P(U) = 0.5 experts alone
  (the authors' Table III novices, scored at their final checkpoint, 400), checkpoints every 100
  rollouts on 100 paired episodes, 5 paired trials.
paper_reference: "Sun et al., MEGA-DAgger, Table III; the authors' novices (scripts at checkpoint 400)"
tracks: [default]
trials: 5
experts: {count: 5, p_undesired: 0.5, baselines: single}
training: {rollouts: 400, checkpoint_every: 100, updates_per_round: 1000, train_every: rollout}
evaluation: {rollouts: 100, seed: 0}
baseline_arm: expert-1
arms:
  - name: expert-1
    methods: [hg-dagger-filter]
    description: the novice of expert 1
  - name: expert-2
    methods: [hg-dagger-filter]
    training: {single_expert: 1}
    description: the novice of expert 2
  - name: expert-3
    methods: [hg-dagger-filter]
    training: {single_expert: 2}
    description: the novice of expert 3
  - name: expert-4
    methods: [hg-dagger-filter]
    training: {single_expert: 3}
    description: the novice of expert 4
  - name: expert-5
    methods: [hg-dagger-filter]
    training: {single_expert: 4}
    description: the novice of expert 5
profiles:
  quick:
    trials: 2
    training.rollouts: 150
    training.checkpoint_every: 50
    training.updates_per_round: 150
  tiny:
    trials: 1
    training.rollouts: 4
    training.checkpoint_every: 2
    training.updates_per_round: 5
    evaluation.rollouts: 4
