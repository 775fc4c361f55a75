# Every method of megadagger.il.methods side by side in one harness: the five of the paper's Fig. 6,
# HG-DAgger + random truncation (the data filter's control), the robot-gated EnsembleDAgger and
# ThriftyDAgger, IWR, and the ILEED-style learners (with and without the data filter). Trial t of
# every method trains with seed `seed + t` and is evaluated on the same episodes, so methods are
# paired by trial. tests/test_method_zoo.py fails when a method is added to METHODS but not here.
name: method-zoo
kind: method-comparison
description: >
  Every registered method trains for 1000 rollouts; a checkpoint every 100 rollouts is evaluated
  on 100 paired overtaking episodes; 5 trials (training seeds, paired across methods); methods
  ranked by the mean over checkpoints of the overtake rate, with 95% t-intervals over trials and
  paired differences against MEGA-DAgger and HG-DAgger + filter.
paper_reference: "Sun et al., MEGA-DAgger, Sec. IV-C, Fig. 6 (the five methods it compares)"
tracks: [default, hairpin-loop]
methods: [mega-dagger, hg-dagger-filter, hg-dagger, dagger, bc, hg-dagger-random-trunc, iwr,
          ensemble-dagger, thrifty-dagger, ileed, ileed-filter]
trials: 5
experts: {count: 5, p_undesired: 0.5, baselines: single}
training: {rollouts: 1000, checkpoint_every: 100, updates_per_round: 1000, train_every: rollout}
evaluation: {rollouts: 100, seed: 0}
profiles:
  quick:
    tracks: [default]
    trials: 3
    training.rollouts: 150
    training.checkpoint_every: 50
    training.updates_per_round: 150
    evaluation.rollouts: 100
  # The paper's scale for the leaders of the quick ranking beside the paper's two best methods.
  # Its MEGA-DAgger and HG-DAgger + filter units are those of method-comparison at the paper
  # profile (same ids): run it into the same folder to reuse them, e.g. docs/results/map1-authors
  # with --fidelity authors-code (docs/results/method-zoo/README.md, "At the paper's scale").
  paper-leaders:
    methods: [mega-dagger, hg-dagger-filter, ensemble-dagger, thrifty-dagger]
    trials: 3
  tiny:
    tracks: [default]
    trials: 2
    training.rollouts: 4
    training.checkpoint_every: 2
    training.updates_per_round: 5
    evaluation.rollouts: 4
