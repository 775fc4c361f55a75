# The authors' training protocol on Map 1, switch by switch: every difference between the paper's
# text and the authors' code that changes which data reaches the training set, first each alone,
# then added one at a time in a fixed order (the last arm is fidelity authors-code's training).
# Evaluated under the paper's rules; the evaluation's own switches are measured by re-scoring
# (docs/results/map1-authors/README.md). Not an experiment of the paper.
name: map1-ladder
kind: ablation
description: >
  MEGA-DAgger and HG-DAgger + filter on Map 1 with each of the authors' training switches alone
  and cumulatively (trigger, lookahead, unclipped labels, full-length rollouts, gate on the
  intended command, epsilon 0.9995, collision cut in every method, expert blocks with replayed
  starts); HG-DAgger at the baseline and at the cumulative end; trial t has seed t in every arm.
paper_reference: "diagnostic for Sun et al., MEGA-DAgger, Sec. IV-C, Fig. 6 on Map 1"
tracks: [../shared/tracks/General1]
trials: 3
experts: {count: 5, p_undesired: 0.5, baselines: single}
training: {rollouts: 1000, checkpoint_every: 100, updates_per_round: 1000, train_every: rollout}
evaluation: {rollouts: 100, seed: 0}
baseline_arm: baseline
arms:
  - name: baseline
    methods: [mega-dagger, hg-dagger-filter, hg-dagger]
    description: the paper's text with Map 1's per-track settings
  # --- each switch alone
  - name: trigger
    methods: [mega-dagger, hg-dagger-filter]
    experts: {beside_min_angle: 0.0}
    description: the literal half-of-the-scan reversal trigger
  - name: lookahead
    methods: [mega-dagger, hg-dagger-filter]
    experts: {min_lookahead: 0.5}
    description: the authors' pure-pursuit lookahead at rest (ours 1.0 on Map 1)
  - name: unclipped
    methods: [mega-dagger, hg-dagger-filter]
    experts: {steer_limit: 0.0}
    description: unclipped steering labels
  - name: full-rollouts
    methods: [mega-dagger, hg-dagger-filter]
    training: {end_on_overtake: false}
    description: training rollouts end only on contact, the filter's stop or 8 s
  - name: gate-intended
    methods: [mega-dagger, hg-dagger-filter]
    training: {gate_compares: intended}
    description: the gate compares the novice with the expert's un-negated command
  - name: eps
    methods: [mega-dagger]
    training: {epsilon: 0.9995}
    description: the authors' similarity threshold
  - name: cut
    methods: [mega-dagger, hg-dagger-filter]
    training: {filter_truncate_on_outcomes: [collision_wall, collision_opponent], outcome_cut_without_filter: true}
    description: the last beta samples before any collision are cut
  - name: blocks
    methods: [mega-dagger]
    training: {expert_schedule: blocks, expert_block: 30, episode_seed_period: 30}
    description: blocks of rollouts per expert, each block replaying the same starts (210 of 1000 in their code; 30 of 150 here)
  # --- cumulative, in this order (+trigger is the arm "trigger")
  - name: c2-lookahead
    methods: [mega-dagger, hg-dagger-filter]
    experts: {beside_min_angle: 0.0, min_lookahead: 0.5}
  - name: c3-unclipped
    methods: [mega-dagger, hg-dagger-filter]
    experts: {beside_min_angle: 0.0, min_lookahead: 0.5, steer_limit: 0.0}
  - name: c4-full-rollouts
    methods: [mega-dagger, hg-dagger-filter]
    experts: {beside_min_angle: 0.0, min_lookahead: 0.5, steer_limit: 0.0}
    training: {end_on_overtake: false}
  - name: c5-gate-intended
    methods: [mega-dagger, hg-dagger-filter]
    experts: {beside_min_angle: 0.0, min_lookahead: 0.5, steer_limit: 0.0}
    training: {end_on_overtake: false, gate_compares: intended}
  - name: c6-eps
    methods: [mega-dagger]
    experts: {beside_min_angle: 0.0, min_lookahead: 0.5, steer_limit: 0.0}
    training: {end_on_overtake: false, gate_compares: intended, epsilon: 0.9995}
  - name: c7-cut
    methods: [mega-dagger, hg-dagger-filter]
    experts: {beside_min_angle: 0.0, min_lookahead: 0.5, steer_limit: 0.0}
    training: {end_on_overtake: false, gate_compares: intended, epsilon: 0.9995,
               filter_truncate_on_outcomes: [collision_wall, collision_opponent], outcome_cut_without_filter: true}
  - name: c8-blocks
    methods: [mega-dagger, hg-dagger-filter, hg-dagger]
    experts: {beside_min_angle: 0.0, min_lookahead: 0.5, steer_limit: 0.0}
    training: {end_on_overtake: false, gate_compares: intended, epsilon: 0.9995,
               filter_truncate_on_outcomes: [collision_wall, collision_opponent], outcome_cut_without_filter: true,
               expert_schedule: blocks, expert_block: 30, episode_seed_period: 30}
    description: every training switch of fidelity authors-code (blocks scaled to 150 rollouts)
  # --- the three switches of the first measurement (issue text): trigger, epsilon and the cut only
  - name: trio
    methods: [mega-dagger, hg-dagger-filter]
    experts: {beside_min_angle: 0.0}
    training: {epsilon: 0.9995, filter_truncate_on_outcomes: [collision_wall, collision_opponent]}
    description: the literal trigger, epsilon 0.9995 and the filter's collision cut, nothing else
  # --- the trio plus each of the other switches: which of them undoes the trio's gain
  - name: trio+lookahead
    methods: [mega-dagger, hg-dagger-filter]
    experts: {beside_min_angle: 0.0, min_lookahead: 0.5}
    training: {epsilon: 0.9995, filter_truncate_on_outcomes: [collision_wall, collision_opponent]}
  - name: trio+unclipped
    methods: [mega-dagger, hg-dagger-filter]
    experts: {beside_min_angle: 0.0, steer_limit: 0.0}
    training: {epsilon: 0.9995, filter_truncate_on_outcomes: [collision_wall, collision_opponent]}
  - name: trio+full-rollouts
    methods: [mega-dagger, hg-dagger-filter]
    experts: {beside_min_angle: 0.0}
    training: {epsilon: 0.9995, filter_truncate_on_outcomes: [collision_wall, collision_opponent],
               end_on_overtake: false}
  - name: trio+gate-intended
    methods: [mega-dagger, hg-dagger-filter]
    experts: {beside_min_angle: 0.0}
    training: {epsilon: 0.9995, filter_truncate_on_outcomes: [collision_wall, collision_opponent],
               gate_compares: intended}
profiles:
  quick:
    training.rollouts: 150
    training.checkpoint_every: 50
    training.updates_per_round: 150
