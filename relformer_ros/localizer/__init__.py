"""ROS-free localizer core: anchor buffer, retrieval, relative pose inference, fusion."""
