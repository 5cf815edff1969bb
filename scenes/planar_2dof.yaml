# A 2-link planar arm beside a rectangle (the report's Figure 3).
name: planar_2dof
seed: 0
robot:
  urdf: planar_2dof.urdf
obstacles:
  - name: rectangle
    shape: box
    size: [0.2, 0.3, 0.2]
    position: [0.72, 0.32, 0.0]
    motion: {type: static}
problem:
  start: [-0.2, 0.1]
  goal: [1.2, -0.3]
model:
  kernel: rbf
  features: fk
  gamma: 30.0
  beta: 100.0
  n_initial: 2000
  allowance: 200
  rounds: 5
  sigma: 0.05
