# Why MEGA-DAgger declines after its early peak at full scale: a paired ablation. Every arm is
# method-comparison's paper profile with one training setting changed; trial t of every arm uses
# training seed `seed + t`, so it is paired with trial t of the baseline. The baseline arm plans
# exactly method-comparison's units (same ids), so finished ones in a `baseline_from` directory
# could be reused. The paper profile computes its own baseline instead: the committed
# docs/results/paper units were made before the fused trainer, and a run of the same
# configuration at this code differs from them by as much as the arms do (their float rounding
# differs; docs/results/decline-ablation/README.md), so reusing them would pair runs of two code
# versions. Set `baseline_from: docs/results/paper` again once that run is re-made.
name: decline-ablation
kind: ablation
description: >
  MEGA-DAgger (and HG-DAgger + filter where the arm is about the filter) trained for 1000 rollouts
  with one setting changed per arm; checkpoints every 100 rollouts on 100 paired episodes;
  5 trials paired with the committed method-comparison trials.
paper_reference: "Sun et al., MEGA-DAgger, Sec. IV-C, Fig. 6 (the decline after the peak)"
tracks: [twin-straights]
trials: 5
experts: {count: 5, p_undesired: 0.5, baselines: single}
training: {rollouts: 1000, checkpoint_every: 100, updates_per_round: 1000, train_every: rollout}
evaluation: {rollouts: 100, seed: 0}
baseline_arm: baseline
baseline_from: null
arms:
  - name: baseline
    methods: [mega-dagger, hg-dagger-filter]
    description: the paper profile as committed (reused from method-comparison)
  - name: eps-0.9995
    methods: [mega-dagger]
    training: {epsilon: 0.9995}
    description: the authors' effective similarity threshold (fewer, smaller conflict groups)
  - name: stored-labels-final
    methods: [mega-dagger]
    training: {relabel_stored: false}
    description: conflict resolution relabels only the new rollout's samples; stored labels never churn
  - name: updates-100
    methods: [mega-dagger]
    training: {updates_per_round: 100}
    description: 100 Adam steps after each rollout instead of 1000
  - name: filter-0.1
    methods: [mega-dagger, hg-dagger-filter]
    training: {filter_threshold: -0.1}
    description: the authors' filter threshold (cuts less driving)
profiles:
  # a second track (give it with --tracks): the baseline and the arm that kept the peak best in
  # the paper-profile result (stored-labels-final: docs/results/decline-ablation/README.md)
  quick:
    trials: 2
    training.rollouts: 150
    training.checkpoint_every: 50
    training.updates_per_round: 150
    evaluation.rollouts: 100
    baseline_from: null
    arms:
      - {name: baseline, methods: [mega-dagger, hg-dagger-filter]}
      - {name: stored-labels-final, methods: [mega-dagger], training: {relabel_stored: false}}
  tiny:
    tracks: [default]
    trials: 1
    training.rollouts: 4
    training.checkpoint_every: 2
    training.updates_per_round: 5
    evaluation.rollouts: 4
    baseline_from: null
    arms:
      - {name: baseline, methods: [mega-dagger, hg-dagger-filter]}
      - {name: eps-0.9995, methods: [mega-dagger], training: {epsilon: 0.9995}}
      - {name: stored-labels-final, methods: [mega-dagger], training: {relabel_stored: false}}
      - {name: updates-100, methods: [mega-dagger], training: {updates_per_round: 10}}
      - {name: filter-0.1, methods: [mega-dagger, hg-dagger-filter], training: {filter_threshold: -0.1}}
