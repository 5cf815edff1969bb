# Franka Panda among three obstacles moving at once (issue 18 item 3):
# - cart: a 0.45 m tall box (a mobile robot) driving over the table under the report's setpoint
#   model (random-walk speed and heading setpoints through a first-order lag, eq. 16-20), towards +y
#   across the robot's front at ~0.4 m/s, with a scripted turn away from the robot at t = 2.5 s;
# - drone: a sphere crossing high above the table along -y at 0.3 m/s;
# - sweeper: a vertical bar patrolling along waypoints (a loop) on the far side of the table.
# The robot swings its hand low (~0.3 m above the table) from the right (start) to the left (goal):
# the direct swing, started at t = 1 s, runs into the cart (and stays blocked for departures until
# ~2.3 s). Start and goal stay clear of all three for the whole episode (tests/test_scenes_new.py;
# the cart's random walk is fixed by the scene seed).
name: panda_multi
seed: 0
robot:
  name: panda
obstacles:
  - {name: table, shape: box, size: [1.1, 1.6, 0.05], position: [0.75, 0.0, -0.125]}   # beside the robot's pedestal
  - name: cart
    shape: box
    size: [0.3, 0.22, 0.45]
    position: [0.55, -0.8, 0.125]
    motion:
      type: setpoint
      speed: 0.4                 # m/s
      heading: 1.5708            # rad: +y
      time_constant: 0.5         # s, of G(z)
      speed_noise: 0.05          # (m/s)/sqrt(s)
      heading_noise: 0.2         # rad/sqrt(s)
      speed_limits: [0.25, 0.55]
      changes:
        - {t: 2.5, heading: 0.6}
      yaw_follows_heading: true
  - name: drone
    shape: sphere
    radius: 0.08
    position: [0.45, 1.1, 0.95]
    motion: {type: linear, velocity: [0.0, -0.3, 0.0]}
  - name: sweeper
    shape: cylinder
    radius: 0.05
    length: 0.6
    position: [0.95, -0.5, 0.2]
    motion:
      type: waypoints
      points: [[0.95, 0.5, 0.2], [0.95, -0.5, 0.2]]
      speed: 0.3
      loop: true
problem:
  start: [-1.3, 0.4, 0.0, -1.8, 0.0, 2.2, 0.785]
  goal: [1.4, 0.3, 0.0, -2.0, 0.0, 2.3, 0.785]
sensor:
  rate: 10.0
  position_noise: 0.01
tracker:
  rate: 10.0
model:
  kernel: rbf
  features: fk
  per_link: false
  gamma: 5.0
  beta: 100.0
  n_initial: 5000
  allowance: 1000
  rounds: 3
  sigma: 0.05
  max_support_points: 1500
