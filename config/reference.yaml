# Reference node: which scenario's reference, impedance and force profiles it plays.
# Generated from the parameter declarations by `make config`; edit a copy, not this file.
# Load with `--ros-args --params-file` or `sim --set`; SI units (REP-103).
/**/reference:
  ros__parameters:
    scenario: fig8  # scenario name in config/scenarios or path to a YAML
    time_mode: realtime  # realtime: timer; lockstep: publish ahead of the /clock ticks; one of realtime, lockstep
    rate_hz: 100.0  # publish rate in realtime mode; lockstep: the control rate (the /clock grid) [Hz]; >= 1, <= 20000
    play_external_force: true  # publish the scenario's external force
    start_gate: false  # wait for start_subscribers matched readers of the node's topics before its first message, so that nothing is lost to DDS matching (bringup: on; a lockstep plant always waits)
    start_subscribers: 1  # readers the start gate waits for: this many on reference, impedance and external_force (bringup: 2, the controller or the plant, and the recorder); the scenario's time starts then; >= 1, <= 64
    lockstep_lookahead: 50  # lockstep: publish the inputs of this many periods ahead of /clock (0: each period's on its tick; needs 1/rate_hz a whole number of ns); >= 0, <= 500
    executor: events  # rclpy executor: events (rclpy.experimental.EventsExecutor, about a third of the CPU per message) or single (SingleThreadedExecutor); one of events, single
