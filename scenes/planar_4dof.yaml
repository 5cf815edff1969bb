# A 4-link planar arm between two blocks.
name: planar_4dof
seed: 0
robot:
  urdf: planar_4dof.urdf
obstacles:
  - name: block_a
    shape: box
    size: [0.2, 0.3, 0.2]
    position: [0.45, 0.35, 0.0]
  - name: block_b
    shape: box
    size: [0.25, 0.2, 0.2]
    position: [-0.2, -0.5, 0.0]
  - name: post
    shape: cylinder
    radius: 0.08
    length: 0.3
    position: [-0.45, 0.3, 0.0]
problem:
  start: [0.0, 0.0, 0.0, 0.0]
  goal: [2.6, 0.5, -0.5, 0.3]
model:
  kernel: rbf
  features: fk
  per_link: true
  gamma: 30.0
  beta: 100.0
  n_initial: 6000
  allowance: 500
  rounds: 8
  sigma: 0.1
