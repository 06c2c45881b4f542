# Parameters of the relformer_localizer node (ROS 2 params-file format), all at their defaults.
#   ros2 run relformer_ros relformer_localizer --ros-args --params-file config/relocalizer.yaml
#   python -m relformer_ros.tools.localizer_node --ros-args --params-file config/relocalizer.yaml
# Installed to share/relformer_ros/config/. The node declares each parameter with its type and
# range (relformer_ros/ros/parameters.py) and refuses to start on an invalid value or an unknown
# name. (read-only): fixed at start-up; the others can be changed at run time
# (ros2 param set /relformer_localizer top_k 5). Doubles need a decimal point (1.0, not 1).
relformer_localizer:
  ros__parameters:
    # (read-only) Relformer checkpoint file; empty: the model shipped in the package
    # (relformer_ros/models/default.pt).
    model_path: ""
    # (read-only) torch intra-op CPU threads; 0 leaves torch's default. [0, 256]
    # 1: on a 2-core CPU that also receives the image stream, 2 threads were slower.
    threads: 1
    # (read-only) storage precision of the anchors' features: float16 or float32.
    precision: float16
    # (read-only) compute precision of the relative-pose branches: auto (bf16 where the CPU
    # has native bf16 (AVX512-BF16 / AMX), else fp32), fp32, bf16 or int8.
    inference_precision: auto
    # (read-only) run each frame/anchor pair in both orders and average the two relative poses
    # (twice the branch cost, the backbone once; more accurate, docs/results.md).
    symmetric_inference: true
    # anchors retrieved per frame by global-descriptor similarity, then fused. [1, 64]
    top_k: 3
    # smallest cosine similarity of a retrieved anchor; a frame with none above it is not
    # localized. [-1.0, 1.0]
    min_similarity: 0.0
    # fusion of the per-anchor candidates: mean (robust mean), rays (ray intersection; not
    # localized when ill-conditioned), or auto (rays when well conditioned, else mean).
    fusion_mode: mean
    # smallest reported 1-sigma position uncertainty of pose_with_covariance, m. [0.0, 100.0]
    covariance_floor_position_m: 0.02
    # smallest reported 1-sigma rotation uncertainty of pose_with_covariance, deg. [0.0, 180.0]
    covariance_floor_rotation_deg: 0.5
    # (read-only) capacity of the anchor buffer; when full the oldest anchor is dropped.
    # [1, 1000000]
    max_anchors: 1000
    # add frames as anchors automatically: when anchor_pose gives a frame's pose (matched by
    # stamp within time_tolerance_s) and it is keyframe_distance_m or keyframe_angle_deg away
    # from the nearest anchor.
    auto_keyframe: false
    # auto_keyframe: distance from the nearest anchor that makes a new one, m. [0.0, 1000.0]
    keyframe_distance_m: 0.5
    # auto_keyframe: rotation from the nearest anchor that makes a new one, deg. [0.0, 180.0]
    keyframe_angle_deg: 15.0
    # largest stamp difference between an image and the anchor_pose matched to it, s.
    # [0.0, 60.0]
    time_tolerance_s: 0.05
    # images stamped more than this before the node's clock are dropped as stale, s; 0: no
    # check (bag replays without /clock carry old stamps). [0.0, 1e6]
    max_image_age_s: 0.0
    # images stamped more than this after the node's clock are dropped as from the future, s;
    # 0: no check. [0.0, 1e6]
    max_future_s: 1.0
    # (read-only) frame of every anchor pose (add_anchor, anchor_pose) and every output pose.
    map_frame: map
    # expected frame_id of images and camera_info (the camera optical frame, REP 103); others
    # are dropped. Empty: accept any.
    camera_frame: ""
    # anchor file: loaded at start when it exists (the node refuses to start if it cannot be
    # read), and the default path of save_anchors / load_anchors. Empty: none.
    anchor_file: ""
    # save the anchors to anchor_file on a clean shutdown (SIGINT/SIGTERM); needs anchor_file.
    save_on_shutdown: false
    # (read-only) also subscribe to image/compressed (sensor_msgs/CompressedImage, jpeg/png).
    use_compressed: false
