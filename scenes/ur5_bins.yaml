# ur5 (example-robot-data, collision meshes) beside two bins on a table, a ball in bin A, a can in bin B,
# a post behind. The ground truth is coal on the meshes; the workspace model learns the conservative
# ball cover of the meshes (fastron_ompl/mesh_cover.py). Start: hand above bin A; goal: above bin B.
name: ur5_bins
seed: 0
robot:
  name: ur5
obstacles:
  - {name: table, shape: box, size: [2.0, 2.0, 0.05], position: [0.2, 0.0, -0.033]}
  - {name: binA_floor, shape: box, size: [0.3, 0.3, 0.02], position: [0.45, 0.35, 0.002]}
  - {name: binA_wx0, shape: box, size: [0.02, 0.3, 0.18], position: [0.3, 0.35, 0.082]}
  - {name: binA_wx1, shape: box, size: [0.02, 0.3, 0.18], position: [0.6, 0.35, 0.082]}
  - {name: binA_wy0, shape: box, size: [0.3, 0.02, 0.18], position: [0.45, 0.2, 0.082]}
  - {name: binA_wy1, shape: box, size: [0.3, 0.02, 0.18], position: [0.45, 0.5, 0.082]}
  - {name: binB_floor, shape: box, size: [0.3, 0.3, 0.02], position: [0.45, -0.35, 0.002]}
  - {name: binB_wx0, shape: box, size: [0.02, 0.3, 0.18], position: [0.3, -0.35, 0.082]}
  - {name: binB_wx1, shape: box, size: [0.02, 0.3, 0.18], position: [0.6, -0.35, 0.082]}
  - {name: binB_wy0, shape: box, size: [0.3, 0.02, 0.18], position: [0.45, -0.5, 0.082]}
  - {name: binB_wy1, shape: box, size: [0.3, 0.02, 0.18], position: [0.45, -0.2, 0.082]}
  - {name: ball, shape: sphere, radius: 0.05, position: [0.52, 0.28, 0.062]}
  - {name: can, shape: cylinder, radius: 0.04, length: 0.12, position: [0.4, -0.4, 0.072]}
  - {name: post, shape: cylinder, radius: 0.05, length: 0.7, position: [-0.35, -0.35, 0.342]}
problem:
  start: [-2.319, -1.935, -1.976, -1.697, -1.467, -2.742]
  goal: [-0.736, -0.881, 1.502, -0.15, 1.667, 1.699]
model:
  features: workspace
  kernel: rbf
  gamma: 300.0                 # 1/m^2: a length scale of 6 cm
  beta: 100.0
  ball_spacing: 0.02
  grid_spacing: 0.02
  mesh_tolerance: 0.008        # m: tight cover of the meshes (every ball within 8 mm), a two-level ball tree
  n_initial: 20000
  allowance: 2000
  rounds: 10
  sigma: 0.05
  max_updates: 20000
  max_support_points: 5000
