"""Offline analysis of recorded runs (ROS-free: numpy and the bag reader).

- :mod:`deva_ros.analysis.metrics`: tracking, steady state (Eq 28), stiffness raises, voltages,
  observer and disturbance-observer errors, from time-aligned columns;
- :mod:`deva_ros.analysis.cycles`: force-position hysteresis loops of periodic motion (Fig 5);
- :mod:`deva_ros.analysis.events`: faults, /diagnostics events, message rates and gaps;
- :mod:`deva_ros.analysis.report`: all of it for one bag, as a JSON-ready dict and a table.
"""
