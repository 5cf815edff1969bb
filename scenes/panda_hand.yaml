# Franka Panda with a person's "hand" (a capsule, 5 cm radius, 0.4 m long: hand and forearm) that
# reaches in over the table from the far side, through the shelf, along waypoints (issue 18 item 3):
# in front of the robot from t = 1.1 s to 2.6 s, out again by 3.5 s, and a second, shorter reach
# at t = 6.5-7.5 s a little to the right. The robot swings its hand from the right (start) to the
# left (goal) through the spot the person reaches into: it must wait for the hand to withdraw, or
# pass under it. Start and goal stay clear of the hand for the whole episode (tests/test_scenes_new.py).
name: panda_hand
seed: 0
robot:
  name: panda
obstacles:
  - {name: table,       shape: box, size: [1.1, 1.6, 0.05],  position: [0.75, 0.0, -0.125]}   # beside the robot's pedestal
  - {name: shelf_left,  shape: box, size: [0.4, 0.04, 1.1],  position: [1.05, 0.4, 0.45]}
  - {name: shelf_right, shape: box, size: [0.4, 0.04, 1.1],  position: [1.05, -0.4, 0.45]}
  - {name: shelf_board, shape: box, size: [0.4, 0.84, 0.03], position: [1.05, 0.0, 0.35]}
  - {name: shelf_top,   shape: box, size: [0.4, 0.84, 0.03], position: [1.05, 0.0, 0.75]}
  - name: hand
    shape: capsule
    radius: 0.05
    length: 0.4                  # along the local z axis, turned to x by rpy
    position: [1.5, 0.05, 0.62]
    rpy: [0.0, 1.5708, 0.0]
    motion:
      type: waypoints
      points: [[0.62, 0.0, 0.62], [0.62, 0.0, 0.62], [1.5, 0.05, 0.62],
               [0.66, -0.15, 0.58], [0.66, -0.15, 0.58], [1.5, 0.05, 0.62]]
      times: [1.1, 2.6, 3.5, 6.5, 7.5, 8.5]
problem:
  start: [-1.4, -0.3, 0.0, -2.0, 0.0, 1.8, 0.785]
  goal: [1.2, -0.3, 0.0, -2.0, 0.0, 1.8, 0.785]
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
