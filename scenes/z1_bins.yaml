# z1 (example-robot-data, collision meshes) beside two bins on a table, a ball in bin A, a can in bin B,
# a post behind. The ground truth is coal on the meshes; the workspace model learns the conservative
# ball cover of the meshes (fastron_ompl/geometry/mesh_cover.py). Start: hand above bin A; goal: above bin B.
name: z1_bins
seed: 0
robot:
  name: z1
obstacles:
  - {name: table, shape: box, size: [1.68, 1.68, 0.05], position: [0.16, 0.0, -0.0545]}
  - {name: binA_floor, shape: box, size: [0.24, 0.24, 0.02], position: [0.36, 0.28, -0.0195]}
  - {name: binA_wx0, shape: box, size: [0.02, 0.24, 0.144], position: [0.24, 0.28, 0.0425]}
  - {name: binA_wx1, shape: box, size: [0.02, 0.24, 0.144], position: [0.48, 0.28, 0.0425]}
  - {name: binA_wy0, shape: box, size: [0.24, 0.02, 0.144], position: [0.36, 0.16, 0.0425]}
  - {name: binA_wy1, shape: box, size: [0.24, 0.02, 0.144], position: [0.36, 0.4, 0.0425]}
  - {name: binB_floor, shape: box, size: [0.24, 0.24, 0.02], position: [0.36, -0.28, -0.0195]}
  - {name: binB_wx0, shape: box, size: [0.02, 0.24, 0.144], position: [0.24, -0.28, 0.0425]}
  - {name: binB_wx1, shape: box, size: [0.02, 0.24, 0.144], position: [0.48, -0.28, 0.0425]}
  - {name: binB_wy0, shape: box, size: [0.24, 0.02, 0.144], position: [0.36, -0.4, 0.0425]}
  - {name: binB_wy1, shape: box, size: [0.24, 0.02, 0.144], position: [0.36, -0.16, 0.0425]}
  - {name: ball, shape: sphere, radius: 0.04, position: [0.416, 0.224, 0.0305]}
  - {name: can, shape: cylinder, radius: 0.032, length: 0.096, position: [0.32, -0.32, 0.0385]}
  - {name: post, shape: cylinder, radius: 0.05, length: 0.56, position: [-0.28, -0.28, 0.2505]}
problem:
  start: [0.553, 2.339, -1.891, 1.399, 0.245, -2.643]
  goal: [-0.698, 2.498, -1.426, -1.259, -0.137, -1.166]
model:
  features: workspace
  kernel: rbf
  gamma: 300.0                 # 1/m^2: a length scale of 6 cm
  beta: 100.0
  ball_spacing: 0.02
  grid_spacing: 0.02
  mesh_tolerance: 0.005        # m: tight cover of the meshes (every ball within 5 mm; at 8 mm the cover's own accuracy is 98.77 %), a two-level ball tree
  n_initial: 20000
  allowance: 2000
  rounds: 10
  sigma: 0.05
  # per radius model (as ur10_bins): at 5 000 / 20 000 the tight cover's ladder radii saturated and
  # the model stayed 2 points below its cover (bench/diag_workspace.py)
  max_updates: 60000
  max_support_points: 20000
