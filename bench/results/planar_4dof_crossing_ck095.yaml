# planar_4dof_crossing with model.conflict_kernel 0.95 (a probe of session 6, not a shipped scene)
# A 4-link planar arm (links 0.3 + 0.25 + 0.2 + 0.15 m, reach 0.9 m) beside a static block, whose
# sweep from start to goal is crossed by a box moving at 0.25 m/s along +y at 0.7 m from the base
# (issue 7: replanning and executed motion, the 4-DOF companion of planar_2dof_crossing). The box is
# beyond the first two links' reach, so the arm can pass it folded or wait for it to go by. One
# Fastron over the FK features (not per link), so the loop has collision probabilities.
name: planar_4dof_crossing_ck095
seed: 0
robot:
  urdf: ../../scenes/planar_4dof.urdf
obstacles:
  - name: box
    shape: box
    size: [0.15, 0.15, 0.2]
    position: [0.7, -0.6, 0.0]
    motion: {type: linear, velocity: [0.0, 0.25, 0.0]}
  - name: block
    shape: box
    size: [0.25, 0.2, 0.2]
    position: [-0.3, -0.5, 0.0]
problem:
  start: [2.0, 0.0, 0.0, 0.0]
  goal: [-1.6, 0.3, -0.3, 0.2]
sensor:
  rate: 10.0
  position_noise: 0.01
tracker:
  rate: 10.0
model:
  kernel: rbf
  features: fk
  gamma: 10.0          # wider than the 2-DOF scene's 30: the posterior's far field Phi(b) falls from ~5 % to ~0.3 %
  beta: 100.0
  n_initial: 4000
  allowance: 400
  rounds: 5
  sigma: 0.1
  label_margin: 0.01    # m: the box grown by the sensor's noise (1 sigma), as in planar_2dof_crossing
  posterior_samples: 1500   # per loop cycle (default 300): at 300 the goal's P jumped 0.007-0.05 between cycles
  conflict_kernel: 0.95    # probe: no new support point this similar to an opposite-label one
