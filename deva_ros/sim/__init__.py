"""Offline simulation of the paper's scenarios (no ROS needed)."""
