"""Command-line entry points of deva_ros (the executables that ``ros2 run deva_ros`` finds)."""
