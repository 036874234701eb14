# Dispersions of the paper's planar scenario (config/paper_table1.yaml) for capture-campaign.
# Not a ROS parameter file: `capture-campaign --config config/paper_table1.yaml
#   --dispersions config/dispersions_paper.yaml --runs 200 --output campaigns/paper`.
# SI units, angles in rad.  Format: capture_planner/campaign/dispersions.py.
description: >-
  Paper scenario (Table 1): target spin and position known to a few per cent before the
  observation, sensor quality and the servicer's mass properties uncertain, unmodelled joint
  friction, torque disturbance, sensor latency and lost measurements.
scenario:                       # seen by the whole loop (estimator, planner and the true world)
  target:
    # Tumble rate of the target: 0.541 rad/s nominal, 2 % (1 sigma) about the spin axis.
    angular_velocity: {normal: {std: [0.0, 0.0, 0.011]}}
    # Where the target's centre of mass is at t0: 1 cm (1 sigma) in the plane.
    position: {normal: {std: [0.01, 0.01, 0.0]}}
  sim:
    # Pose sensor quality: 1.5-3 cm position noise, 5-15 mrad attitude noise (the estimator
    # keeps assuming its configured 2 cm / 10 mrad).
    sensor_noise: {uniform: {low: 0.015, high: 0.03}}
    sensor_angle_noise: {uniform: {low: 0.005, high: 0.015}}
truth:                          # model mismatch: the simulated world only
  base:
    mass: {scale: {normal: {mean: 1.0, std: 0.02, low: 0.9, high: 1.1}}}      # propellant
    inertia: {scale: {normal: {mean: 1.0, std: 0.05, low: 0.8, high: 1.2}}}
  target:
    inertia: {scale: {uniform: {low: 0.9, high: 1.1}}}
  sim:
    joint_friction: {uniform: {low: 0.0, high: 0.05}}    # N m s/rad, both joints alike
    torque_noise: {uniform: {low: 0.0, high: 0.02}}      # N m (limits are +-3 N m)
  sensor:
    latency: {uniform: {low: 0.0, high: 0.02}}           # s, one period of the 50 Hz sensor
    dropout: {uniform: {low: 0.0, high: 0.1}}            # up to 10 % of measurements lost
