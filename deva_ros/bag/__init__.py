"""rosbag2 bag I/O with rosbags (pure Python): writing, reading, repairing."""
