# Franka Panda (example-robot-data panda_collision.urdf: spheres + cylinders, fingers locked -> 7 joints)
# beside a two-compartment shelf on a table, with a cabinet behind-left. About 42 % of uniformly
# random configurations collide. The goal puts the hand inside the upper compartment.
name: panda_shelf
seed: 0
robot:
  name: panda
obstacles:
  - {name: table,       shape: box, size: [1.6, 1.6, 0.05],   position: [0.3, 0.0, -0.125]}
  - {name: shelf_left,  shape: box, size: [0.5, 0.04, 1.1],   position: [0.6, 0.4, 0.45]}
  - {name: shelf_right, shape: box, size: [0.5, 0.04, 1.1],   position: [0.6, -0.4, 0.45]}
  - {name: shelf_board, shape: box, size: [0.5, 0.84, 0.03],  position: [0.6, 0.0, 0.35]}
  - {name: shelf_top,   shape: box, size: [0.5, 0.84, 0.03],  position: [0.6, 0.0, 0.75]}
  - {name: cabinet,     shape: box, size: [0.35, 0.35, 0.7],  position: [-0.25, 0.55, 0.25]}
problem:
  start: [-1.2, -0.3, 0.0, -2.0, 0.0, 1.8, 0.785]
  goal: [0.367, 0.211, -0.243, -1.774, 0.076, 2.569, 0.681]
model:
  # one 3-D Fastron per ball radius over a ball cover of the arm (fastron_ompl.models.workspace), tabulated:
  # 99.1 % accuracy, 99.8 % collision recall, ~12x faster than coal (BENCHMARKS.md, "Model")
  features: workspace
  kernel: rbf
  gamma: 300.0                 # 1/m^2: a length scale of 6 cm
  beta: 100.0
  ball_spacing: 0.02
  grid_spacing: 0.02
  n_initial: 20000
  allowance: 2000
  rounds: 10
  sigma: 0.05
  max_updates: 20000
  max_support_points: 5000
