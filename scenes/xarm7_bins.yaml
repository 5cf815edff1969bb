# xarm7 (example-robot-data, collision meshes) beside two bins on a table, a ball in bin A, a can in bin B,
# a post behind. The ground truth is coal on the meshes; the workspace model learns the conservative
# ball cover of the meshes (fastron_ompl/mesh_cover.py). Start: hand above bin A; goal: above bin B.
name: xarm7_bins
seed: 0
robot:
  name: xarm7
obstacles:
  - {name: table, shape: box, size: [1.76, 1.76, 0.05], position: [0.17, 0.0, -0.03]}
  - {name: binA_floor, shape: box, size: [0.255, 0.255, 0.02], position: [0.3825, 0.2975, 0.005]}
  - {name: binA_wx0, shape: box, size: [0.02, 0.255, 0.153], position: [0.255, 0.2975, 0.0715]}
  - {name: binA_wx1, shape: box, size: [0.02, 0.255, 0.153], position: [0.51, 0.2975, 0.0715]}
  - {name: binA_wy0, shape: box, size: [0.255, 0.02, 0.153], position: [0.3825, 0.17, 0.0715]}
  - {name: binA_wy1, shape: box, size: [0.255, 0.02, 0.153], position: [0.3825, 0.425, 0.0715]}
  - {name: binB_floor, shape: box, size: [0.255, 0.255, 0.02], position: [0.3825, -0.2975, 0.005]}
  - {name: binB_wx0, shape: box, size: [0.02, 0.255, 0.153], position: [0.255, -0.2975, 0.0715]}
  - {name: binB_wx1, shape: box, size: [0.02, 0.255, 0.153], position: [0.51, -0.2975, 0.0715]}
  - {name: binB_wy0, shape: box, size: [0.255, 0.02, 0.153], position: [0.3825, -0.425, 0.0715]}
  - {name: binB_wy1, shape: box, size: [0.255, 0.02, 0.153], position: [0.3825, -0.17, 0.0715]}
  - {name: ball, shape: sphere, radius: 0.0425, position: [0.442, 0.238, 0.0575]}
  - {name: can, shape: cylinder, radius: 0.034, length: 0.102, position: [0.34, -0.34, 0.066]}
  - {name: post, shape: cylinder, radius: 0.05, length: 0.595, position: [-0.2975, -0.2975, 0.2925]}
problem:
  start: [-5.875, 1.67, 4.625, 3.756, 4.844, -1.418, 5.397]
  goal: [-3.214, -0.933, 2.496, 1.52, 2.872, -0.015, -2.131]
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
