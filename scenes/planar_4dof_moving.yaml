# A 4-link planar arm (reach 0.9 m) beside a static block, with a box crossing its workspace
# (issue 5: dynamic Fastron). The box translates at 0.1 m/s along +y and turns at 0.5 rad/s; the
# benchmark (bench/bench_dynamic.py) replaces this motion to sweep speeds, with and without rotation.
name: planar_4dof_moving
seed: 0
robot:
  urdf: planar_4dof.urdf
obstacles:
  - name: box
    shape: box
    size: [0.2, 0.15, 0.2]
    position: [0.5, -0.25, 0.0]
    motion: {type: linear, velocity: [0.0, 0.1, 0.0], angular_velocity: [0.0, 0.0, 0.5]}
  - name: block
    shape: box
    size: [0.25, 0.2, 0.2]
    position: [-0.3, -0.5, 0.0]
problem:
  start: [2.0, 0.0, 0.0, 0.0]
  goal: [-2.0, 0.5, -0.5, 0.3]
sensor:
  rate: 10.0
  position_noise: 0.01
tracker:
  rate: 10.0
model:
  kernel: rbf
  features: fk
  per_link: true
  gamma: 30.0
  beta: 100.0
  n_initial: 4000
  allowance: 400
  rounds: 5
  sigma: 0.1
