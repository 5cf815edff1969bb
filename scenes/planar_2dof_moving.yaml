# A 2-link planar arm (reach 0.9 m) with a box that crosses its workspace (issue 5: dynamic Fastron).
# The box translates at 0.1 m/s along +y and turns at 0.5 rad/s about its own z axis; the benchmark
# (bench/bench_dynamic.py) replaces this motion to sweep speeds, with and without the rotation.
name: planar_2dof_moving
seed: 0
robot:
  urdf: planar_2dof.urdf
obstacles:
  - name: box
    shape: box
    size: [0.25, 0.15, 0.2]
    position: [0.55, -0.25, 0.0]
    motion: {type: linear, velocity: [0.0, 0.1, 0.0], angular_velocity: [0.0, 0.0, 0.5]}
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
