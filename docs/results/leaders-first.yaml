# method-comparison's paper-profile units of the three human-gated methods, trial by trial, so that
# the paired trials behind the paper's ordering claims (MEGA-DAgger > HG-DAgger + filter > HG-DAgger)
# finish before DAgger's and BC's. Same settings as method-comparison's paper profile, so the units
# have the same ids (tests/test_leaders_first.py): run it into its own folder with --resume, then copy
# its finished units into the method-comparison run's folder, whose --resume skips them
# (scripts/collect_finished_units.py LEADERS_DIR RUN_DIR --units-only).
name: leaders-first
kind: method-comparison
description: >
  MEGA-DAgger, HG-DAgger + filter and HG-DAgger exactly as method-comparison's paper profile
  trains and evaluates them (1000 rollouts, a checkpoint every 100 evaluated on 100 paired
  episodes, 5 trials); DAgger and BC left to method-comparison itself.
paper_reference: "Sun et al., MEGA-DAgger, Sec. IV-C, Fig. 6"
tracks: [default]
methods: [mega-dagger, hg-dagger-filter, hg-dagger]
trials: 5
experts: {count: 5, p_undesired: 0.5, baselines: single}
training: {rollouts: 1000, checkpoint_every: 100, updates_per_round: 1000, train_every: rollout}
evaluation: {rollouts: 100, seed: 0}
