# The paper's Map 1 (f1tenth_gym's example map, "General1" in the authors' code), recognised by
# its lane 0 (lane_1_optim.csv). Each value is listed in the report's "known differences".
description: the paper's Map 1
paper_map: Map 1
names: [General1, example_map]  # how results name it when its files are absent
origin: "f1tenth_gym's example map"
match:
  lane_fingerprint: [d48a01f77782493f]
settings:
  training.filter_threshold:
    value: -0.1
    reason: >-
      the paper's lanes come within 0.37 m of the wall (alpha = 0.42 m), so the paper's threshold 0
      ends 15 of 20 episodes of a perfect expert; -0.1 is the authors' value (their code's
      'discretisation' margin)
  experts.min_lookahead:
    value: 1.0
    reason: >-
      with the authors' 0.5 m the lane switch decided at standstill overshoots lane 1, which runs
      0.38-0.41 m from the wall in three places: the perfect expert overtakes in 87 of 100 episodes
      (94 with 1.0; docs/experts.md)
  experts.beside_min_angle:
    value: 1.7453292519943295
    reason: >-
      calibrated (100 degrees from straight ahead) so that the five P(U) = 0.5 experts match the
      paper's Table III on this map under the authors' counting (pooled overtakes 0.678 vs 0.649);
      the authors' literal 'half of the scan' trigger gives 0.396, and Table III's 'experts' are
      most likely novices trained on one expert each (docs/experts.md)
