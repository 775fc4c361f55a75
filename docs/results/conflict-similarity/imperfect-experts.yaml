# The conflict-resolution similarities where resolving conflicts can help at all: five experts with
# P(U) = 0.5 (the paper's setting), 5 paired trials at the quick scale on Map 1, and a sweep of the
# action radius's tolerated mismatch. The setting that wins here is then run, fixed, on tracks it
# was not tuned on (a generated track with an unseen seed, and Map 2): see README.md, "Next".
name: conflict-similarity-imperfect
kind: ablation
description: >
  HG-DAgger + filter and MEGA-DAgger (the paper's cosine on raw observations, epsilon 0.95)
  beside MEGA-DAgger with the resolver's similarity changed: cosine of observations centred on
  the stored data's per-feature mean (epsilon 0.95), and a distance of standardised observations
  below a radius calibrated from the experts' own labels with 0%, 1% or 5% mismatching pairs
  tolerated. Experts with P(U) = 0.5, 150 rollouts with 150 Adam steps after each, checkpoints
  every 50 rollouts on 100 paired episodes, 5 trials.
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
    methods: [mega-dagger, hg-dagger-filter]
    description: the methods as the paper's experiments run them (raw cosine > 0.95)
  - name: centred-cosine
    methods: [mega-dagger]
    training: {similarity: centred-cosine}
    description: cosine of observations centred on the stored data's per-feature mean, > 0.95
  - name: action-radius-0
    methods: [mega-dagger]
    training: {similarity: action-radius, radius_mismatch: 0.0}
    description: the radius below which no same-expert pair of calibration states disagrees
  - name: action-radius-0.01
    methods: [mega-dagger]
    training: {similarity: action-radius, radius_mismatch: 0.01}
    description: the radius below which at most 1% of same-expert pairs disagree
  - name: action-radius-0.05
    methods: [mega-dagger]
    training: {similarity: action-radius, radius_mismatch: 0.05}
    description: the radius below which at most 5% of same-expert pairs disagree
  - name: cosine-horizon-100
    methods: [mega-dagger]
    training: {resolver_safety_horizon: 100}
    description: the paper's cosine, each member scored by its rollout's smallest sigma over the next 100 steps (1 s)
  - name: action-radius-0.05-horizon-100
    methods: [mega-dagger]
    training: {similarity: action-radius, radius_mismatch: 0.05, resolver_safety_horizon: 100}
    description: the 5% radius, each member scored by its rollout's smallest sigma over the next 100 steps (1 s)
  - name: action-radius-0.05-consensus
    methods: [mega-dagger]
    training: {similarity: action-radius, radius_mismatch: 0.05, resolver_winner: consensus}
    description: the 5% radius, each group's winner the member closest to its median label
  - name: action-radius-0.2-consensus
    methods: [mega-dagger]
    training: {similarity: action-radius, radius_mismatch: 0.2, resolver_winner: consensus}
    description: a looser radius (20% of same-expert pairs may disagree), the winner the member closest to the group's median label
  - name: action-radius-0.05-conflicting
    methods: [mega-dagger]
    training: {similarity: action-radius, radius_mismatch: 0.05, resolver_overwrite: conflicting}
    description: the 5% radius, the omega winner's label written only over members whose label conflicts with it
  - name: action-radius-0.05-consensus-conflicting
    methods: [mega-dagger]
    training: {similarity: action-radius, radius_mismatch: 0.05, resolver_winner: consensus, resolver_overwrite: conflicting}
    description: the 5% radius, the consensus winner's label written only over members whose label conflicts with it
  - name: novice-radius-0.05-consensus
    methods: [mega-dagger]
    training: {resolver_features: novice, similarity: action-radius, radius_mismatch: 0.05, resolver_winner: consensus}
    description: the 5% radius on the novice's last hidden layer instead of the observations, the winner the member closest to the group's median label
  - name: novice-radius-0.05-consensus-conflicting
    methods: [mega-dagger]
    training: {resolver_features: novice, similarity: action-radius, radius_mismatch: 0.05, resolver_winner: consensus, resolver_overwrite: conflicting}
    description: the same on the novice's features, the consensus winner's label written only over members whose label conflicts with it
  - name: action-radius-0.05-outcome-conflicting
    methods: [mega-dagger]
    training: {similarity: action-radius, radius_mismatch: 0.05, resolver_safety_horizon: 1000, omega_weights: [1.0, 0.0], resolver_overwrite: conflicting}
    description: the 5% radius, each member scored only by its rollout's smallest sigma from its step to the rollout's end (progress weight 0), the winner's label written only over members whose label conflicts with it
  - name: action-radius-0.2-outcome-conflicting
    methods: [mega-dagger]
    training: {similarity: action-radius, radius_mismatch: 0.2, resolver_safety_horizon: 1000, omega_weights: [1.0, 0.0], resolver_overwrite: conflicting}
    description: the looser 20% radius, scored and relabelled the same way
  - name: oracle-drop-undesired
    methods: [hg-dagger-filter]
    training: {oracle_drop_flagged: true}
    description: an oracle, not a resolver - HG-DAgger + filter with every label of the supervising expert's undesired episodes dropped (the task's ground truth), the most that choosing among labels could remove
  - name: filter-whole-rollout
    methods: [hg-dagger-filter]
    training: {filter_beta: 100000}
    description: not a resolver - HG-DAgger + filter with beta longer than any rollout, so a rollout that reaches an unsafe state loses every sample (the oracle's episode-level cut, by outcome instead of ground truth)
profiles:
  quick: {}
