"""The ROS 2 nodes: thin adapters around the ROS-free plant and controller."""
