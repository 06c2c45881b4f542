# Parameters of the relformer_localizer node (ROS 2 params-file format).
# The node issue fills in and documents every parameter; this file is installed to
# share/relformer_ros/config/ and passed with --ros-args --params-file.
relformer_localizer:
  ros__parameters:
    map_frame: map
