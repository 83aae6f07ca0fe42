# Controller parameters: observer, impedance law and admissibility (MODEL.md §5), DOB
# (§6); films and mass are the controller's model of the plant.
# Generated from the parameter declarations by `make config`; edit a copy, not this file.
# Load with `--ros-args --params-file` or `sim --set`; SI units (REP-103).
/**/controller:
  ros__parameters:
    control_rate_hz: 1000.0  # fixed controller rate (voltages held between) [Hz]; >= 1, <= 100000
    mass: 0.1  # model inertial load m (p = m delta', Eq 33) [kg]; > 0
    S_d: 50.0  # desired stiffness S_d (Eq 25) [N/m]; >= 0
    b: 10.0  # desired damping b (Eq 25) [N s/m]; >= 0
    admissibility: co_contraction  # how inputs are kept >= u_min (Eq 31-32, MODEL.md §5); one of co_contraction, stiffness, paper_sigma
    u_min: 1.0  # minimum input u = V^2 (Eq 31); (1 V)^2 by default [V^2]; > 0
    v_max: 10000.0  # largest voltage the controller commands [V]; > 0
    field_limit: 135000000.0  # largest field V/t the controller commands (t: stretched thickness) [V/m]; > 0
    travel_limit: 0.018  # |delta_d| beyond this is refused (0 V) [m]; > 0
    dob_enabled: false  # disturbance observer on (Eq 33-39)
    dob_gain: 100.0  # disturbance observer bandwidth L (Eq 37) [1/s]; > 0
    dob_variant: momentum  # momentum: MODEL.md §6 (binding); paper_eq38: Eq 38 verbatim (counts F_dist twice); one of momentum, paper_eq38
    dob_predict: true  # the law and the state observer use the DOB estimate predicted one period ahead (matches the continuous L/(s+L) DOB); false: the estimate of t_k held over the period, the observer blind to it
    observer: kalman  # kalman: steady-state Kalman gain (default: robust to model mismatch); luenberger: pole placement (fast exact-model convergence, fragile under mismatch); open_loop: gamma copy driven by measured delta (baseline); exact: plant truth (offline only); one of kalman, luenberger, open_loop, exact
    observer_bandwidth: 30.0  # luenberger: slowest error pole; the others up to twice as fast [1/s]; > 0
    position_noise: 1e-06  # observer: position measurement noise std (R) [m]; > 0
    force_noise: 0.05  # observer: process force noise std on delta'' [N]; > 0
    gamma_noise: 0.05  # observer: process noise std on each gamma [N]; > 0
    disturbance_noise: 1.0  # observer: random-walk std of the unexplained force d (per sqrt(s)) [N]; > 0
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
    time_mode: realtime  # realtime: answer each measurement; lockstep: same, with sim time; one of realtime, lockstep
    lockstep_sync_setpoints: false  # lockstep: wait each period for the reference stamped with that period and one impedance message (set when a reference node plays a scenario)
    stale_timeout: 0.05  # no measurement for this long: 0 V and a report, held until one stamped within it [s]; > 0
    enabled: true  # start enabled (disabled commands 0 V)
    supply_bandwidth_hz: 500.0  # the HV supplies' first-order corner the stability check assumes (the plant's supply.bandwidth_hz; deva_ros.control.margins) [Hz]; > 0
    allow_unstable: false  # accept a start or run-time impedance the stability check predicts to diverge (refused otherwise: start fails, the change is refused with the reason)
    start_gate: false  # wait for start_subscribers matched readers of the node's topics before its first message, so that nothing is lost to DDS matching (bringup: on; a lockstep plant always waits)
    start_subscribers: 1  # readers the start gate waits for: this many on voltage_command and one less on controller_state (all but the plant; bringup: 2, the plant and the recorder); the measurements are subscribed only then; >= 1, <= 64
    autostart: true  # configure and activate at start (a standalone node: ros2 run); false: start unconfigured and wait for a lifecycle manager (bringup, the launch file, ros2 lifecycle set)
    executor: events  # rclpy executor: events (rclpy.experimental.EventsExecutor, about a third of the CPU per message) or single (SingleThreadedExecutor); one of events, single
    realtime_priority: 10  # realtime mode (lockstep ignores it): SCHED_FIFO priority of the node's executor thread, its middleware threads one below (1-99; needs CAP_SYS_NICE or an rtprio limit, else a warning and normal scheduling); 0: normal scheduling; >= 0, <= 99
