# Obstacle tracking demo (the report's section 3 / Figure 3): a 2-link planar arm with two moving
# obstacles observed by a noisy simulated sensor. `fastron-ompl track scenes/tracking_demo.yaml`.
name: tracking_demo
seed: 0
robot:
  urdf: planar_2dof.urdf
obstacles:
  - name: manoeuvring            # the report's setpoint model: random-walk speed/heading setpoints
    shape: box                   # through a first-order lag G(z) (eq. 16-20)
    size: [0.2, 0.1, 0.2]
    position: [-0.9, 0.7, 0.0]
    motion:
      type: setpoint
      speed: 0.25                # m/s
      heading: -0.4              # rad
      time_constant: 0.4         # s, of G(z)
      speed_noise: 0.04          # (m/s)/sqrt(s)
      heading_noise: 0.6         # rad/sqrt(s)
      speed_limits: [0.05, 0.6]
      changes:                   # scripted setpoint changes on top of the random walk
        - {t: 4.0, heading: 1.0}
      yaw_follows_heading: true
  - name: patrol                 # scripted piecewise-linear loop
    shape: cylinder
    radius: 0.08
    length: 0.2
    position: [0.6, -0.6, 0.0]
    motion:
      type: waypoints
      points: [[0.6, 0.6, 0.0], [1.0, 0.6, 0.0], [1.0, -0.6, 0.0]]
      speed: 0.3
      loop: true
problem:
  start: [0.0, 0.0]
  goal: [1.0, 1.0]
sensor:
  rate: 10.0                     # f_O, Hz
  position_noise: 0.02           # m
  heading_noise: 0.05            # rad (only the setpoint obstacle's yaw carries its heading)
  dropout: 0.05
  outlier: 0.02
  outlier_scale: 0.5
tracker:
  rate: 20.0                     # f_P > f_O: predict steps between observations
