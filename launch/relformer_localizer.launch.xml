<?xml version="1.0"?>
<!--
  The relformer_localizer node with the package's parameters file, on a camera's topics:

    ros2 launch relformer_ros relformer_localizer.launch.xml \
      image:=/camera/image_raw camera_info:=/camera/camera_info params_file:=my_site.yaml

  Give a site's own settings (anchor_directory, anchor_file, the frames, tf_two_d, ...) in a
  copy of config/relocalizer.yaml passed as params_file. executable:=relformer_localizer_managed
  starts it as a lifecycle node for nav2's lifecycle manager (docs/node.md, With nav2).
-->
<launch>
  <arg name="params_file" default="$(find-pkg-share relformer_ros)/config/relocalizer.yaml"
       description="ROS params file of the node (its section: relformer_localizer)"/>
  <arg name="image" default="/camera/image_raw"
       description="camera image topic (image/compressed follows it with use_compressed)"/>
  <arg name="camera_info" default="/camera/camera_info" description="the camera's CameraInfo topic"/>
  <arg name="use_sim_time" default="false" description="true: stamps on /clock (bag replay)"/>
  <arg name="executable" default="relformer_localizer"
       description="relformer_localizer (starts active) or relformer_localizer_managed (lifecycle)"/>

  <node pkg="relformer_ros" exec="$(var executable)" name="relformer_localizer" output="screen">
    <param from="$(var params_file)"/>
    <param name="use_sim_time" value="$(var use_sim_time)"/>
    <remap from="image" to="$(var image)"/>
    <remap from="camera_info" to="$(var camera_info)"/>
  </node>
</launch>
