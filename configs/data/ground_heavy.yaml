# A ground-heavy scene, kept for comparison: 3-5 smaller boxes, waypoints uniform over the workspace and a tip
# that presses up to 6 cm "into" the ground, so that the ground takes most of the contact force, which
# proprioception alone predicts (its shares: docs/results/datasets). Same size as default.yaml.
episodes: 500
steps: 100
seed: 0
split_fractions: {train: 0.8, val: 0.1, test: 0.1}
shard_size: 1000
min_shards: 4
workers: 2
sim:
  arm:
    q2_range: [0.26, 0.46]
    initial: [0.0, 0.45, 0.42]
  boxes:
    count: [3, 5]
    half_extent: [0.035, 0.07]
    finger_clearance: 0.0   # no check: an episode may start with the finger inside a box
  policy:
    low_bias: 0.5
    object_bias: 0.0        # waypoints uniform over the workspace
