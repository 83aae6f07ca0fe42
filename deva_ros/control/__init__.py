"""The ROS-free controller: state observer, impedance law, disturbance observer."""
