# A folder of episodes, one .npz each (episode_000000.npz, ...), from a robot with 8 joints, a 12-taxel skin
# and a camera:
#   joints [T+1, 8] (deg), skin [T+1, 12] (mN), camera [T+1, 96, 96, 3] uint8, command [T, 8] (deg)
#   vtp data import --format npz episodes/ --mapping configs/import/npz_example.yaml --out data/my_robot
robot: my arm with a tactile skin
control_hz: 10
proprio:
  key: joints
  units: deg             # converted to rad
  names: [j0, j1, j2, j3, j4, j5, j6, j7]
action:
  key: command
  units: deg
force:
  key: skin
  units: mN              # converted to N
image:
  key: camera
  size: 64
flow: farneback
commanded: [j0, j1, j2, j3, j4, j5, j6, j7]   # the action is a change of these joints
split: random            # split_fractions and seed; `file` honours each file's `split` array
missing: skip            # an episode without one of these arrays is skipped and reported
