# Franka Panda beside a static table with two moving boxes (issue 5: dynamic Fastron).
# box_a translates along +y at 0.1 m/s; box_b translates along -x at 0.1 m/s and turns at 0.5 rad/s
# about its z axis. The benchmark (bench/bench_dynamic.py) replaces these motions to sweep speeds.
# Model settings are modest so that the initial training stays well under a minute.
# The goal (joint 1 at -1.2 rad) keeps >= 8 cm clearance from the boxes over t = 0-10 s; until
# 2026-12-16 it was at +1.2 rad, 11 cm deep in box_a at t = 0, so the replanning loop never planned.
# box_a starts at y = -0.45 (until 2026-12-17: -0.25, which hit the start configuration at t = 0.75 s,
# before the robot starts moving at t0 = 1 s): now it reaches the start at t = 2.75 s and crosses
# the arm's way to the goal, so the robot has to pass it in time or wait.
name: panda_moving
seed: 0
robot:
  name: panda
obstacles:
  - {name: table, shape: box, size: [0.6, 1.2, 0.05], position: [0.6, 0.0, 0.1]}
  - name: box_a
    shape: box
    size: [0.15, 0.15, 0.15]
    position: [0.45, -0.45, 0.45]
    motion: {type: linear, velocity: [0.0, 0.1, 0.0]}
  - name: box_b
    shape: box
    size: [0.3, 0.12, 0.12]
    position: [0.25, 0.45, 0.6]
    motion: {type: linear, velocity: [-0.1, 0.0, 0.0], angular_velocity: [0.0, 0.0, 0.5]}
problem:
  start: [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.785]
  goal: [-1.2, -0.3, 0.0, -2.0, 0.0, 1.8, 0.785]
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
