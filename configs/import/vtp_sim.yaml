# The mapping that imports what `vtp data export` wrote (HDF5 or npz) back into the same samples: the
# simulator's layout (vtp/sim/layout.py, 20 links, a 64x64 camera). Also the reference of a complete mapping.
#   vtp data export data/small --format hdf5 --out small.hdf5
#   vtp data import --format hdf5 small.hdf5 --mapping configs/import/vtp_sim.yaml --out data/small_again
robot: simulated soft finger, 20 links
control_hz: 10
proprio:
  key: proprio
  # the 20 finger joints (rad, base to tip), then the arm's q1 (rad), q2 and q3 (m)
  names: [finger_q00, finger_q01, finger_q02, finger_q03, finger_q04, finger_q05, finger_q06, finger_q07, finger_q08, finger_q09, finger_q10, finger_q11, finger_q12, finger_q13, finger_q14, finger_q15, finger_q16, finger_q17, finger_q18, finger_q19, q1, q2, q3]
  units: [rad, rad, rad, rad, rad, rad, rad, rad, rad, rad, rad, rad, rad, rad, rad, rad, rad, rad, rad, rad, rad, m, m]
action:
  key: actions
  names: [dq1, dq2, dq3]
  units: [rad, m, m]
force:
  key: force
  names: [link00, link01, link02, link03, link04, link05, link06, link07, link08, link09, link10, link11, link12, link13, link14, link15, link16, link17, link18, link19]
  units: N
image:
  key: rgb
  size: 64
flow:
  key: flow            # the flow the file holds; `flow: farneback` computes it from the images instead
partner:               # the boxes' part of the force, and each link's distance to the nearest box
  object_force: object_force
  object_distance: object_distance
meta: meta             # each sample's meta.json, a JSON string per step
commanded: [q1, q2, q3]   # the proprio channels the action changes
mirror:                # the signs of the mirror image across the x-z plane (vtp/data/mirror.py)
  proprio: [1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0, -1.0, 1.0, 1.0]
  action: [-1.0, 1.0, 1.0]
split: file            # the file's masks (HDF5) or split arrays (npz)
missing: refuse
shard_size: 1000
min_shards: 4
