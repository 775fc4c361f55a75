# Table III of the paper: MEGA-DAgger's best checkpoint against each expert and the experts pooled.
name: experts-table
kind: experts-table
description: >
  Each of the five P(U)=0.5 experts drives 100 evaluation episodes per trial (a different paired
  start list per trial); MEGA-DAgger's best checkpoint (by overtake rate, from method-comparison)
  is evaluated on the same lists, which are disjoint from the episodes its checkpoint was picked
  on. Mean and standard deviation over 5 trials.
paper_reference: "Sun et al., MEGA-DAgger, Sec. IV-D, Table III"
tracks: [default]
methods: [mega-dagger]
source_method: mega-dagger
trials: 5
experts: {count: 5, p_undesired: 0.5}
training: {rollouts: 1000, checkpoint_every: 100, updates_per_round: 1000, train_every: rollout}
evaluation: {rollouts: 100, seed: 1000, counting: both}  # held out: checkpoints are picked on seed 0;
# counting both: every evaluation is also counted the authors' way (wall-only collisions, clipped)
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
    source_evaluation.rollouts: 4
