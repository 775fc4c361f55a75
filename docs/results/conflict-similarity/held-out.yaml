# Conflict resolution on tracks no setting was tuned on: a track from the project's generator with
# a seed drawn for this test (918273, `megadagger tracks generate --seed 918273 --length 170`) and
# a real F1TENTH track (Spielberg, from the f1tenth_racetracks repository). The same experts and
# quick sizes as imperfect-experts.yaml (five experts with P(U) = 0.5, 150 rollouts with 150 Adam
# steps after each, 5 paired trials); the resolver settings are the ones fixed on Map 1 there.
name: conflict-similarity-held-out
kind: ablation
description: >
  HG-DAgger + filter and MEGA-DAgger as the paper runs it (raw cosine > 0.95) beside MEGA-DAgger
  with the resolver settings chosen on Map 1 (imperfect-experts.yaml), on a generated track with
  an unseen seed and on a real F1TENTH track. Experts with P(U) = 0.5, 150 rollouts with 150 Adam
  steps after each, checkpoints every 50 rollouts on 100 paired episodes, 5 trials.
paper_reference: "not in the paper; the conflict resolution of Sun et al., MEGA-DAgger, Sec. III"
tracks: [default]
trials: 5
experts: {count: 5, p_undesired: 0.5, baselines: single}
training: {rollouts: 150, checkpoint_every: 50, updates_per_round: 150, train_every: rollout}
evaluation: {rollouts: 100, seed: 0}
baseline_arm: baseline
baseline_from: null
arms:
  - name: baseline
    methods: [hg-dagger-filter, mega-dagger]
    description: the methods as the paper's experiments run them (raw cosine > 0.95)
  - name: action-radius-0.05-consensus-conflicting
    methods: [mega-dagger]
    training: {similarity: action-radius, radius_mismatch: 0.05, resolver_winner: consensus, resolver_overwrite: conflicting}
    description: the 5% radius, the consensus winner's label written only over members whose label conflicts with it (the Map 1 row nearest HG-DAgger + filter)
  - name: action-radius-0.05-outcome-conflicting
    methods: [mega-dagger]
    training: {similarity: action-radius, radius_mismatch: 0.05, resolver_safety_horizon: 1000, omega_weights: [1.0, 0.0], resolver_overwrite: conflicting}
    description: the 5% radius, each member scored only by its rollout's smallest sigma from its step to the rollout's end (progress weight 0), the winner's label written only over members whose label conflicts with it (the Map 1 row above HG-DAgger + filter, fixed before this run)
profiles:
  quick: {}
