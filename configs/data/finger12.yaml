# A second robot: a finger of 12 links of 0.025 m (the default's 0.30 m length, in fewer and longer links) and a
# 96x96 camera, in data/default's scene otherwise: the same arm and workspace, boxes, walk, seed and size. Each
# link keeps the default link's mass, radius and friction and each joint its spring, so the finger is lighter
# and bends in fewer places than the 20-link one. The samples hold 15 proprio channels (12 finger joints, then
# q1, q2, q3), 12 link forces and 96x96 images and flow: dataset.json records the layout under `modalities`
# (vtp.sim.layout.finger_layout), and `vtp fit`, `vtp baselines` and the analyses read the sizes from it.
# `make data-finger12` writes it into data/finger12.
episodes: 500
steps: 100
seed: 0
split_fractions: {train: 0.8, val: 0.1, test: 0.1}
shard_size: 1000
min_shards: 4
workers: 2
sim:
  finger:
    n_links: 12
    link_length: 0.025   # 12 x 0.025 m: the straight finger's tip hangs as far below q2 as the default's
  camera:
    size: 96             # a multiple of 16: the image encoder halves it four times
