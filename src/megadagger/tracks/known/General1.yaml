# The paper's Map 1 (f1tenth_gym's example map, "General1" in the authors' code), recognised by
# its lane 0 (lane_1_optim.csv). Each value is listed in the report's "known differences".
description: the paper's Map 1
match:
  lane_fingerprint: [d48a01f77782493f]
settings:
  training.filter_threshold:
    value: -0.1
    reason: >-
      the paper's lanes come within 0.37 m of the wall (alpha = 0.42 m), so the paper's threshold 0
      ends 15 of 20 episodes of a perfect expert; -0.1 is the authors' value (their code's
      'discretisation' margin)
