# Does a similarity that groups only states calling for the same action stop MEGA-DAgger's
# conflict resolution from destroying good labels? Quick scale, 3 paired trials, five experts
# with P(U) = 0.0 (the setting of docs/results/map1-diagnostics/perfect-experts.yaml).
name: conflict-similarity-perfect
kind: ablation
description: >
  HG-DAgger + filter and MEGA-DAgger (the paper's cosine on raw observations, epsilon 0.95)
  beside MEGA-DAgger with the resolver's similarity changed: cosine of observations centred on
  the stored data's per-feature mean (epsilon 0.95), and a distance of standardised
  observations below a radius calibrated from the experts' own labels (gate thresholds as the
  action tolerance, 5% mismatching pairs tolerated). Experts with P(U) = 0.0, 150 rollouts with
  150 Adam steps after each, checkpoints every 50 rollouts on 100 paired episodes.
paper_reference: "not in the paper; the conflict resolution of Sun et al., MEGA-DAgger, Sec. III"
tracks: [default]
trials: 3
experts: {count: 5, p_undesired: 0.0, baselines: single}
training: {rollouts: 150, checkpoint_every: 50, updates_per_round: 150, train_every: rollout}
evaluation: {rollouts: 100, seed: 0}
baseline_arm: baseline
baseline_from: null
arms:
  - name: baseline
    methods: [mega-dagger, hg-dagger-filter]
    description: the methods as the paper's experiments run them (raw cosine > 0.95)
  - name: centred-cosine
    methods: [mega-dagger]
    training: {similarity: centred-cosine}
    description: cosine of observations centred on the stored data's per-feature mean, > 0.95
  - name: action-radius
    methods: [mega-dagger]
    training: {similarity: action-radius, radius_mismatch: 0.05}
    description: standardised observations closer than a radius calibrated from same-expert labels
profiles:
  quick: {}
