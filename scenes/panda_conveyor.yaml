# Franka Panda beside a conveyor belt that runs along y in front of a shelf (issue 18 item 3).
# A box (0.2 x 0.25 x 0.2 m) rides the belt towards -y at 0.45 m/s and crosses in front of the
# robot at about t = 1.5-2.5 s. The robot swings its hand (radius ~0.6 m, ~0.3 m above the table)
# from the right (start) to the left (goal) across the belt: the direct swing, started at t = 1 s at
# the joint speed limits, meets the box, so the robot must wait for it to pass, or lift over it.
# Start and goal keep clear of the box for the whole episode (tests/test_scenes_new.py).
name: panda_conveyor
seed: 0
robot:
  name: panda
obstacles:
  - {name: table,       shape: box, size: [1.1, 1.6, 0.05],  position: [0.75, 0.0, -0.125]}   # beside the robot's pedestal
  - {name: belt,        shape: box, size: [0.25, 1.6, 0.04], position: [0.62, 0.0, 0.10]}
  - {name: shelf_left,  shape: box, size: [0.4, 0.04, 1.1],  position: [1.05, 0.4, 0.45]}
  - {name: shelf_right, shape: box, size: [0.4, 0.04, 1.1],  position: [1.05, -0.4, 0.45]}
  - {name: shelf_board, shape: box, size: [0.4, 0.84, 0.03], position: [1.05, 0.0, 0.35]}
  - {name: shelf_top,   shape: box, size: [0.4, 0.84, 0.03], position: [1.05, 0.0, 0.75]}
  - name: parcel
    shape: box
    size: [0.2, 0.25, 0.2]
    position: [0.62, 1.3, 0.221]
    motion: {type: linear, velocity: [0.0, -0.45, 0.0]}
problem:
  start: [-1.3, 0.2, 0.0, -2.0, 0.0, 2.2, 0.785]
  goal: [1.3, 0.2, 0.0, -2.0, 0.0, 2.2, 0.785]
sensor:
  rate: 10.0
  position_noise: 0.01
tracker:
  rate: 10.0
model:
  kernel: rbf
  features: fk
  per_link: false
  gamma: 5.0
  beta: 100.0
  n_initial: 5000
  allowance: 1000
  rounds: 3
  sigma: 0.05
  max_support_points: 1500
