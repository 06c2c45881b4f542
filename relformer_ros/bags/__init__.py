"""ROS-free rosbag2 tools (rosbags only): write posed image bags, read trajectories, evaluate."""
