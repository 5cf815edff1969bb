# ur10 (example-robot-data, collision meshes) beside two bins on a table, a ball in bin A, a can in bin B,
# a post behind: ur5_bins scaled by 1.44 (the UR10's link lengths over the UR5's) about the table top.
# The ground truth is coal on the meshes; the workspace model learns the tight ball cover of the meshes
# (fastron_ompl/geometry/mesh_cover.py). Start: hand above bin A; goal: above bin B (ur5_bins' joints).
name: ur10_bins
seed: 0
robot:
  name: ur10
obstacles:
  - {name: table, shape: box, size: [2.88, 2.88, 0.072], position: [0.288, 0.0, -0.041]}
  - {name: binA_floor, shape: box, size: [0.432, 0.432, 0.0288], position: [0.648, 0.504, 0.0094]}
  - {name: binA_wx0, shape: box, size: [0.0288, 0.432, 0.2592], position: [0.432, 0.504, 0.1246]}
  - {name: binA_wx1, shape: box, size: [0.0288, 0.432, 0.2592], position: [0.864, 0.504, 0.1246]}
  - {name: binA_wy0, shape: box, size: [0.432, 0.0288, 0.2592], position: [0.648, 0.288, 0.1246]}
  - {name: binA_wy1, shape: box, size: [0.432, 0.0288, 0.2592], position: [0.648, 0.72, 0.1246]}
  - {name: binB_floor, shape: box, size: [0.432, 0.432, 0.0288], position: [0.648, -0.504, 0.0094]}
  - {name: binB_wx0, shape: box, size: [0.0288, 0.432, 0.2592], position: [0.432, -0.504, 0.1246]}
  - {name: binB_wx1, shape: box, size: [0.0288, 0.432, 0.2592], position: [0.864, -0.504, 0.1246]}
  - {name: binB_wy0, shape: box, size: [0.432, 0.0288, 0.2592], position: [0.648, -0.72, 0.1246]}
  - {name: binB_wy1, shape: box, size: [0.432, 0.0288, 0.2592], position: [0.648, -0.288, 0.1246]}
  - {name: ball, shape: sphere, radius: 0.072, position: [0.7488, 0.4032, 0.0958]}
  - {name: can, shape: cylinder, radius: 0.0576, length: 0.1728, position: [0.576, -0.576, 0.1102]}
  - {name: post, shape: cylinder, radius: 0.072, length: 1.008, position: [-0.504, -0.504, 0.499]}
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
  # per radius model: the tight cover's ladder radii each learn every obstacle grown by their radius
  # over the UR10's whole reach; at 5 000 support points / 20 000 updates their models saturated
  # (98.80 %; bench/diag_workspace.py). The tabulated query does not grow with the support set.
  max_updates: 60000
  max_support_points: 20000
