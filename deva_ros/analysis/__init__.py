"""Offline analysis of recorded runs (ROS-free: numpy and the bag reader), in one pass over a
bag in bounded memory.

- :mod:`deva_ros.analysis.stream`: the topics aligned to one base topic, window by window;
- :mod:`deva_ros.analysis.metrics`: tracking, steady state (Eq 28), stiffness raises, voltages,
  observer and disturbance-observer errors, faults, accumulated window by window;
- :mod:`deva_ros.analysis.rates`: message rates and gaps (log times), losses (stamps);
- :mod:`deva_ros.analysis.cycles`: force-position hysteresis loops of periodic motion (Fig 5);
- :mod:`deva_ros.analysis.events`: /diagnostics events;
- :mod:`deva_ros.analysis.report`: all of it for one bag, as typed metrics and a table;
- :mod:`deva_ros.analysis.results`: the metrics' types (one per section) and their JSON;
- :mod:`deva_ros.analysis.output`: its figures and JSON;
- :mod:`deva_ros.analysis.rerun`: the open-loop what-if (``rerun``) and its report.
"""
