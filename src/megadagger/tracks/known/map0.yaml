# The paper's Map 2 ("map0" in the authors' repository), recognised by its lane 0 (lane_1_optim.csv).
# Each value is listed in the report's "known differences".
description: the paper's Map 2
paper_map: Map 2
names: [map0]  # how results name it when its files are absent
origin: "the authors' repository"
match:
  lane_fingerprint: [727da5c2e76898d9]
settings:
  training.filter_threshold:
    value: -0.1
    reason: >-
      the paper's lanes come within 0.37 m of the wall (alpha = 0.42 m), so the paper's threshold 0
      ends 16 of 20 episodes of a perfect expert; -0.1 is the authors' value
