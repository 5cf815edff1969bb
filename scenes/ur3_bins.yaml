# ur3 (example-robot-data, collision meshes) beside two bins on a table, a ball in bin A, a can in bin B,
# a post behind: ur5_bins scaled by 0.5733 (the UR3's upper arm over the UR5's, 0.24365 / 0.425) about the
# table top, which stays 5 mm below the base mesh (at -0.0057 m). The ground truth is coal on the meshes; the
# workspace model learns the tight ball cover of the meshes (fastron_ompl/geometry/mesh_cover.py). Start: hand
# above bin A (ur5_bins' joints, 20 mm from the obstacles on coal); goal: above bin B, ur5_bins' goal with the
# shoulder lifted by 0.12 rad (ur5_bins' own goal puts the UR3's wrist into bin B's wall; 0.12 is the smallest
# lift in 0.02 rad steps that clears the obstacles by the start's 2 cm on coal). mesh_tolerance 6 mm, chosen on
# validation runs (seed 100) against 8 and 5 mm: BENCHMARKS.md, "The UR3".
name: ur3_bins
seed: 0
robot:
  name: ur3
obstacles:
  - {name: table, shape: box, size: [1.1466, 1.1466, 0.0287], position: [0.1147, 0.0, -0.02]}
  - {name: binA_floor, shape: box, size: [0.172, 0.172, 0.0115], position: [0.258, 0.2007, 0.0]}
  - {name: binA_wx0, shape: box, size: [0.0115, 0.172, 0.1032], position: [0.172, 0.2007, 0.0459]}
  - {name: binA_wx1, shape: box, size: [0.0115, 0.172, 0.1032], position: [0.344, 0.2007, 0.0459]}
  - {name: binA_wy0, shape: box, size: [0.172, 0.0115, 0.1032], position: [0.258, 0.1147, 0.0459]}
  - {name: binA_wy1, shape: box, size: [0.172, 0.0115, 0.1032], position: [0.258, 0.2867, 0.0459]}
  - {name: binB_floor, shape: box, size: [0.172, 0.172, 0.0115], position: [0.258, -0.2007, 0.0]}
  - {name: binB_wx0, shape: box, size: [0.0115, 0.172, 0.1032], position: [0.172, -0.2007, 0.0459]}
  - {name: binB_wx1, shape: box, size: [0.0115, 0.172, 0.1032], position: [0.344, -0.2007, 0.0459]}
  - {name: binB_wy0, shape: box, size: [0.172, 0.0115, 0.1032], position: [0.258, -0.2867, 0.0459]}
  - {name: binB_wy1, shape: box, size: [0.172, 0.0115, 0.1032], position: [0.258, -0.1147, 0.0459]}
  - {name: ball, shape: sphere, radius: 0.0287, position: [0.2981, 0.1605, 0.0344]}
  - {name: can, shape: cylinder, radius: 0.0229, length: 0.0688, position: [0.2293, -0.2293, 0.0402]}
  - {name: post, shape: cylinder, radius: 0.0287, length: 0.4013, position: [-0.2007, -0.2007, 0.195]}
problem:
  start: [-2.319, -1.935, -1.976, -1.697, -1.467, -2.742]
  goal: [-0.736, -1.001, 1.502, -0.15, 1.667, 1.699]
model:
  features: workspace
  kernel: rbf
  gamma: 300.0                 # 1/m^2: a length scale of 6 cm
  beta: 100.0
  ball_spacing: 0.02
  grid_spacing: 0.02
  mesh_tolerance: 0.005        # m: tight cover of the meshes (every ball within 5 mm), a two-level ball tree
  n_initial: 20000
  allowance: 2000
  rounds: 10
  sigma: 0.05
  # per radius model (as ur10_bins, z1_bins): at 5 000 / 20 000 the tight cover's ladder radii saturate
  max_updates: 60000
  max_support_points: 20000
