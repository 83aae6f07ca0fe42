# Plant parameters: DE films (MODEL.md §1), HV supplies (§8), environment, sensors.
# Generated from the parameter declarations by `make config`; edit a copy, not this file.
# Load with `--ros-args --params-file` or `sim --set`; SI units (REP-103).
/**/plant:
  ros__parameters:
    mass: 0.1  # inertial load m on the output (0 = quasi-static) [kg]; >= 0
    physics_rate_hz: 5000.0  # integrator sub-step rate [Hz]; >= 10
    initial_delta: 0.0  # initial output position (films relaxed there) [m]
    films:
      r_M: 0.04  # ring inner radius r_M [m]; > 0
      r_m: 0.012  # platform outer radius r_m [m]; > 0
      d: 0.02  # half ring spacing d; x = d is the OFF-state cone height [m]; > 0
      t0: 0.0015  # undeformed VHB thickness t0 [m]; > 0
      lambda_p: 4.0  # equibiaxial pre-stretch lambda_p; >= 1
      lambda_r: 1.6  # residual stretch (permanent set) lambda_r; >= 1
      eps_r: 4.5  # relative permittivity (eps = eps_r * 8.85e-12 F/m); >= 1
      chi: 0.6  # Maxwell-force correction chi (Eq 2); > 0
      C1: 30488.0  # Yeoh constant C1 (Eq 6) [Pa]; >= 0
      C2: 151.0  # Yeoh constant C2 (Eq 6) [Pa]
      C3: 8.0  # Yeoh constant C3 (Eq 6) [Pa]
      xi: 0.93  # quasi-static correction xi (Eq 6); > 0
      c0: 0.83  # relaxation coefficient c0 = g(inf) (Eq 4); > 0, <= 1
      c1: 0.22  # relaxation coefficient c1 (Eq 4)
      c2: -0.05  # relaxation coefficient c2 = 1 - c0 - c1 (Eq 4)
      v1: 4.3  # relaxation rate v1 (Eq 4) [1/s]; > 0
      v2: 0.7  # relaxation rate v2 (Eq 4) [1/s]; > 0
    supply:
      v_max: 10000.0  # output limit; commands are clamped to [0, v_max] [V]; > 0
      bandwidth_hz: 500.0  # first-order response corner frequency [Hz]; > 0
      slew_rate: 2000000.0  # output slew-rate limit [V/s]; > 0
      watchdog_enabled: true  # ramp to 0 V when commands stop arriving
      watchdog_timeout: 0.05  # command age that triggers the watchdog [s]; > 0
      watchdog_ramp_rate: 50000.0  # ramp-down rate once the watchdog fires [V/s]; > 0
      breakdown_check: true  # trip a supply when V/t exceeds the breakdown field
      breakdown_field: 150000000.0  # breakdown field of pre-stretched VHB [V/m]; > 0
    environment:
      external_force: 0.0  # constant externally applied force (+ pushes delta+) [N]
      contact_enabled: false  # enable the contact wall
      wall_position: 0.01  # wall position in delta [m]
      wall_side: positive  # side of the wall that blocks; one of positive, negative
      wall_stiffness: 1000.0  # contact stiffness [N/m]; >= 0
      wall_damping: 0.0  # contact damping (only while in contact) [N s/m]; >= 0
    sensors:
      position_resolution: 0.0  # encoder step (0 = ideal) [m]; >= 0
      position_noise: 0.0  # position noise standard deviation [m]; >= 0
      force_resolution: 0.0  # load-cell step (0 = ideal) [N]; >= 0
      force_noise: 0.0  # load-cell noise standard deviation [N]; >= 0
      seed: 0  # seed of the noise generator; >= 0
    time_mode: realtime  # realtime: wall-clock timer; lockstep: publish /clock, advance one period per controller answer; one of realtime, lockstep
    sensor_rate_hz: 1000.0  # measurement rate (the period in lockstep) [Hz]; >= 1, <= 20000
    lockstep_sync_inputs: false  # lockstep: wait each period for external_force stamped with that period (set when a reference node plays the force profile)
    lockstep_timeout: 10.0  # lockstep: complain after waiting this long [s]; > 0
    start_gate: false  # wait for start_subscribers matched readers of the node's topics before its first message, so that nothing is lost to DDS matching (bringup: on; a lockstep plant always waits)
    start_subscribers: 1  # readers the start gate waits for: this many on joint_states and load_cell and one less on plant_state (all but the controller; bringup: 2, the controller and the recorder), and a voltage_command publisher, so that they read the plant's topics from period 0 on; >= 1, <= 64
    stop_after: 0.0  # stop (exit 0) once the model time reaches this (bringup: the scenario's duration); 0: run until stopped [s]; >= 0
    acknowledging_readers: 0  # readers that must not lose data (bringup: its recorder), acknowledging on reader_ack: period 0 waits for their ready message and, in lockstep, period k + 1 for their acknowledgement of period k + 1 - lockstep_window; >= 0, <= 16
    lockstep_window: 50  # lockstep: periods the plant may run ahead of the acknowledging readers (below the lockstep history depth of 1000); >= 1, <= 900
    realtime_schedule: deadline  # realtime: deadline runs each period at absolute deadlines t0 + k T from the spin loop, and one overdue by 5 ms before an input message (a burst of messages cannot hold it back); timer uses an rclpy timer; one of deadline, timer
    autostart: true  # configure and activate at start (a standalone node: ros2 run); false: start unconfigured and wait for a lifecycle manager (bringup, the launch file, ros2 lifecycle set)
    executor: events  # rclpy executor: events (rclpy.experimental.EventsExecutor, about a third of the CPU per message) or single (SingleThreadedExecutor); one of events, single
    realtime_priority: 10  # realtime mode (lockstep ignores it): SCHED_FIFO priority of the node's executor thread, its middleware threads one below (1-99; needs CAP_SYS_NICE or an rtprio limit, else a warning and normal scheduling); 0: normal scheduling; >= 0, <= 99
