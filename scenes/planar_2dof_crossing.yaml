# A 2-link planar arm (links 0.5 m + 0.4 m) whose sweep from start to goal is crossed by a box
# moving at 0.25 m/s along -y at 0.75 m from the base (issue 7: replanning and executed motion).
# The box is beyond the first link's reach, so the arm can pass under it with its elbow folded, or
# wait for it to go by; either way the plan made at the start is not safe for long.
name: planar_2dof_crossing
seed: 0
robot:
  urdf: planar_2dof.urdf
obstacles:
  - name: box
    shape: box
    size: [0.15, 0.15, 0.2]
    position: [0.75, 0.6, 0.0]
    motion: {type: linear, velocity: [0.0, -0.25, 0.0]}
problem:
  start: [-1.5, 0.3]
  goal: [1.5, -0.3]
sensor:
  rate: 10.0
  position_noise: 0.01
tracker:
  rate: 10.0
model:
  kernel: rbf
  features: fk
  gamma: 30.0
  beta: 100.0
  n_initial: 2000
  allowance: 200
  rounds: 5
  sigma: 0.05
  label_margin: 0.01    # m: the model learns the box grown by the sensor's noise (1 sigma)
