"""The ROS-free plant: DE films, HV supplies, sensors and the compiled closed-loop kernels."""
