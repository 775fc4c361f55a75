# Sanity rows beside MEGA-DAgger: what one imperfect expert, all experts' plain demonstrations and
# a perfect expert are worth with the same learner and budget. Every arm is method-comparison's
# paper profile with one setting changed; trial t of every arm trains with seed `seed + t`, so arms
# are paired by trial. The baseline arm plans exactly method-comparison's units (same ids), and
# its HG-DAgger + filter and BC learn from expert 1 (`training.single_expert: 0`, the default), so
# they are also the first of the each-expert-alone rows. docs/experiments.md explains the oracle.
name: sanity-rows
kind: ablation
description: >
  HG-DAgger + filter trained on each of the five imperfect experts alone (the authors' Table III
  construction), BC on every expert's full demonstrations pooled (all experts in turn), and an
  oracle: HG-DAgger + filter on a perfect expert (P(U) = 0), beside MEGA-DAgger on all five;
  1000 rollouts, checkpoints every 100 rollouts on 100 paired episodes, 5 paired trials.
paper_reference: "Sun et al., MEGA-DAgger, Sec. IV-C and Table III (each expert alone)"
tracks: [default, hairpin-loop]
trials: 5
experts: {count: 5, p_undesired: 0.5, baselines: single}
training: {rollouts: 1000, checkpoint_every: 100, updates_per_round: 1000, train_every: rollout}
evaluation: {rollouts: 100, seed: 0}
baseline_arm: baseline
arms:
  - name: baseline
    methods: [mega-dagger, hg-dagger-filter, bc]
    description: method-comparison's units; the single-expert methods learn from expert 1
  - name: expert-2
    methods: [hg-dagger-filter]
    training: {single_expert: 1}
    description: HG-DAgger + filter on expert 2 alone
  - name: expert-3
    methods: [hg-dagger-filter]
    training: {single_expert: 2}
    description: HG-DAgger + filter on expert 3 alone
  - name: expert-4
    methods: [hg-dagger-filter]
    training: {single_expert: 3}
    description: HG-DAgger + filter on expert 4 alone
  - name: expert-5
    methods: [hg-dagger-filter]
    training: {single_expert: 4}
    description: HG-DAgger + filter on expert 5 alone
  - name: bc-pooled
    methods: [bc]
    experts: {baselines: all}
    description: BC on every expert's full demonstrations, the five experts in turn
  - name: oracle
    methods: [hg-dagger-filter]
    experts: {p_undesired: 0.0}
    description: HG-DAgger + filter on a perfect expert (P(U) = 0, the best any of the five can be)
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
    trials: 1
    training.rollouts: 4
    training.checkpoint_every: 2
    training.updates_per_round: 5
    evaluation.rollouts: 4
