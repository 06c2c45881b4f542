"""ROS 2 glue (the only code that imports rclpy): node, message conversions, QoS."""
