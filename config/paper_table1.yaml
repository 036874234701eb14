# The paper's planar scenario (Flores-Abad et al. 2016, Sec. 5, Table 1 as printed: base inertia
# 25 kg m^2).  ROS 2 parameter file: `--ros-args --params-file config/paper_table1.yaml` for every
# node, `--config config/paper_table1.yaml` for the tools.  SI units, angles in rad.
/**:
  ros__parameters:
    scenario:
      name: paper_table1
      urdf: ../urdf/paper_planar_arm.urdf
      root_joint: planar
      end_effector: end_effector
    base:
      mass: 1100.0
      inertia: [25.0, 25.0, 25.0, 0.0, 0.0, 0.0]
    initial:
      joint_positions: [0.5235987755982988, 0.7853981633974483]   # pi/6, pi/4 (Sec. 5.1)
      joint_velocities: [0.0, 0.0]
      base_pose: [0.0, 0.0, 0.0]
    # TARGET: filled in by the capture-time work (issue 3) with a state consistent with
    # t_f = 4 s and r(t_f) = [2.22, 1.0] m under Eq. 8.
    target:
      mass: 225.0
      inertia: [18.0, 18.0, 18.0, 0.0, 0.0, 0.0]
      half_size: 0.5
      position: [2.0, 1.45, 0.0]
      orientation: [0.0, 0.0, 0.0, 1.0]
      velocity: [0.0, 0.0, 0.0]
      angular_velocity: [0.0, 0.0, 0.541]
      grasp_point: [0.5, 0.0, 0.0]
    capture:
      lead_time: 1.0
      horizon: 12.0
      direction: away
      coarse_step: 0.05
      reach_margin: 0.02
    planner:
      intervals: 40
      tolerance: 1.0e-8
      max_iterations: 300
      samples: 0
      sampler: qmc
      seed: 0
      sigma_initial: [0.02, 0.02]
      sigma_final: [0.02, 0.02]
      workers: 2
    sim:
      rate: 200.0
      real_time_factor: 20.0
      observation_time: 3.0
      sensor_noise: 0.02
      kp: [40.0, 40.0]
      kd: [12.0, 12.0]
      capture_tolerance: 0.01
      timeout: 30.0
