# Reference node: which scenario's reference, impedance and force profiles it plays.
# Generated from the parameter declarations by `make config`; edit a copy, not this file.
# Load with `--ros-args --params-file` or `sim --set`; SI units (REP-103).
/**/reference:
  ros__parameters:
    scenario: fig8  # scenario name in config/scenarios or path to a YAML
    time_mode: realtime  # realtime: timer; lockstep: publish on every /clock tick; one of realtime, lockstep
    rate_hz: 100.0  # publish rate in realtime mode [Hz]; >= 1, <= 20000
    play_external_force: true  # publish the scenario's external force
