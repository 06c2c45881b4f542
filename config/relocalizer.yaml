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
    # (relformer_ros/weights/default.pt).
    model_path: ""
    # (read-only) torch intra-op CPU threads; 0 leaves torch's default. [0, 256]
    # 1: on a 2-core CPU that also receives the image stream, 2 threads were slower (the Intel
    # Xeon with AMX: 14 Hz of a 30 Hz stream processed against 22-26 Hz; docs/node.md).
    threads: 1
    # (read-only) Python's GIL switch interval in the node's process, ms (sys.setswitchinterval);
    # 0: Python's default (5 ms). Short, the executor takes each image while the localize
    # thread works: 97 % of a 30 Hz stream received at 0.5 ms, 82 % at 5 ms (the target AMD
    # EPYC, AVX2 only; docs/performance.md). [0.0, 100.0]
    gil_switch_interval_ms: 0.5
    # (read-only) storage precision of the anchors' features: float16 or float32.
    feature_dtype: float16
    # (read-only) compute precision of the network: auto (bf16_full, the whole network in bf16,
    # where the CPU has native bf16 (AVX512-BF16 / AMX), else fp32), fp32, bf16 (the
    # relative-pose branches only), bf16_full or int8.
    inference_precision: auto
    # (read-only) what runs the network: auto (ONNX Runtime for the backbone and, at fp32, the
    # relative-pose branches, exported from the model at start and checked against PyTorch,
    # unless the precision is bf16_full or it cannot run; then PyTorch), torch or onnxruntime.
    inference_backend: auto
    # (read-only) folder of the cached ONNX graphs; empty: $XDG_CACHE_HOME/relformer_ros/onnx
    # (~/.cache/relformer_ros/onnx).
    model_cache_dir: ""
    # (read-only) run each frame/anchor pair in both orders and average the two relative poses
    # where Relformer's pose is the answer (geometry off, or a frame the geometric stage did
    # not verify): twice the branch cost on those frames (more accurate, docs/results.md).
    symmetric: true
    # (read-only) extract and match the frame's local features on a second thread beside the
    # network (a frame uses both cores, faster alone); false: one thread in turn, leaving a
    # core to the camera driver and image transport (steadier under a 30 Hz stream on 2 cores).
    parallel_geometry: false
    # anchors retrieved per frame by global-descriptor similarity, then fused. [1, 64]
    top_k: 3
    # smallest cosine similarity of a retrieved anchor; a frame with none above it is not
    # localized. [-1.0, 1.0]
    min_similarity: 0.0
    # fusion of the per-anchor Relformer candidates (LocalizerConfig.fusion)
    fusion:
      # mean (robust mean), rays (ray intersection; not localized when ill-conditioned), or
      # auto (rays when well conditioned, else mean).
      mode: mean
      # smallest reported 1-sigma position uncertainty of a Relformer pose, m. [0.0, 100.0]
      floor_position_m: 0.02
      # smallest reported 1-sigma rotation uncertainty of a Relformer pose, deg. [0.0, 180.0]
      floor_rotation_deg: 0.5
    # the anchor buffer (LocalizerConfig.buffer)
    buffer:
      # (read-only) its capacity; when full the oldest anchor is dropped. [1, 1000000]
      capacity: 1000
    # tracking (LocalizerConfig.tracking): a verified geometric pose is the next frames' prior,
    # so a tracked frame runs no network: its local features are matched to the anchors the
    # fix rests on (one whose pose does not verify goes the untracked way)
    tracking:
      # longest time (by image stamps) a fix serves as the prior, s; 0: never. [0.0, 60.0]
      max_age_s: 0.5
      # how fast the camera may move: the prior's position sigma grows by this times its
      # age, m/s. [0.0, 1000.0]
      speed_m_s: 1.0
      # how fast the camera may turn: the prior's rotation sigma grows by this times its
      # age, deg/s. [0.0, 100000.0]
      turn_rate_deg_s: 60.0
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
    # largest image (width x height, pixels) taken from image, image/compressed, add_anchor and
    # depth images: a larger one is refused before it is copied or decoded (a compressed one by
    # its PNG/JPEG header). 4K UHD (3840x2160) plus 10 %. [256, 1073741824]
    max_image_pixels: 9123840
    # largest absolute x, y or z of an anchor pose (add_anchor, anchor_pose) in map_frame, m;
    # a pose beyond it is refused. [1.0, 1e9]
    max_coordinate_m: 100000.0
    # (read-only) frame of every anchor pose (add_anchor, anchor_pose) and every output pose.
    map_frame: map
    # expected frame_id of images and camera_info (the camera optical frame, REP 103); others
    # are dropped. Empty: accept any.
    camera_frame: ""
    # (read-only) anchor file: loaded at start when it exists (the node exits with code 2 if
    # it cannot be used), and the path of save_anchors / load_anchors requests with an empty
    # path. Set by the operator, so it may lie outside anchor_directory; a relative path is
    # taken inside anchor_directory. Empty: none.
    anchor_file: ""
    # (read-only) the only folder whose files save_anchors / load_anchors requests may name
    # (relative names inside it; symlink, '..' or absolute escapes, devices and other special
    # files, NUL bytes and '~' refused). Empty: $XDG_DATA_HOME/relformer_ros/anchors
    # (~/.local/share/relformer_ros/anchors).
    anchor_directory: ""
    # save the anchors to anchor_file on a clean shutdown (SIGINT, SIGTERM, SIGHUP); needs
    # anchor_file, which must be writable (checked at start: exit code 2); a failed shutdown
    # save makes the exit code 1.
    save_on_shutdown: false
    # (read-only) how the images relate to camera_info's distortion D: undistort (raw images,
    # e.g. image_raw: a non-zero D is undistorted with K, the view cropped to what the lens
    # sees), rectified (e.g. image_proc's image_rect: the camera is camera_info's P, D
    # ignored) or auto (rectified when the image topic's name starts with image_rect, else
    # undistort). auto | undistort | rectified
    image_distortion: auto
    # (read-only) also subscribe to image/compressed (sensor_msgs/CompressedImage, jpeg/png).
    use_compressed: false
    # /diagnostics turns WARN when no frame was localized for this long (frames processed but
    # not localized, rejected, or none arriving), s. [0.1, 86400.0]
    lost_timeout_s: 5.0
    # ... and ERROR ("lost") after this long (map -> odom is kept meanwhile, as AMCL), s; at
    # least lost_timeout_s. [0.1, 86400.0]
    lost_error_s: 30.0
    # an initialpose (RViz's "2D Pose Estimate") restricts retrieval to anchors whose camera lies
    # within its position uncertainty plus this radius (covering the base-to-camera offset), m.
    # [0.01, 10000.0]
    prior_radius_m: 3.0
    # ... and within this many sigmas of it, until a geometric fix releases the prior.
    # [0.1, 100.0]
    prior_gate_sigmas: 3.0
    # (read-only) publish map_frame -> odom_frame on /tf after every fix (as AMCL): the fix
    # composed with odom_frame -> camera at the image stamp (from /tf, /tf_static), republished
    # at tf_broadcast_rate_hz; without that transform nothing is published (see /diagnostics).
    publish_tf: true
    # (read-only) the odometry frame (REP 105).
    odom_frame: odom
    # (read-only) the robot's base frame: each fix is also published as its pose in map_frame
    # (base_pose, base_pose_with_covariance) when TF connects it to the images' frame_id.
    # Empty: none.
    base_frame: base_link
    # (read-only) rate of map -> odom republishing, Hz (0: only at each fix). [0.0, 1000.0]
    tf_broadcast_rate_hz: 20.0
    # map -> odom is stamped now + this, so listeners use it until the next broadcast, seconds.
    # [0.0, 10.0]
    transform_tolerance_s: 0.1
    # map -> odom follows only the fixes whose stated position sigma (RMS of the per-axis
    # sigmas) is at most this, m; the others are still published on pose and base_pose with
    # their covariance. 0: every fix. [0.0, 100.0]
    tf_max_sigma_m: 0.2
    # map -> odom keeps only x, y and yaw (z, roll and pitch 0), for a robot on the floor
    # (robot_localization's two_d_mode).
    tf_two_d: false
    # (read-only) reliability of the image, image/compressed, camera_info and depth
    # subscriptions: best_effort (matches every publisher) or reliable (only reliable
    # publishers, which then resend the lost fragments of large frames; a best-effort publisher
    # sends nothing, reported in the log and /diagnostics).
    image_reliability: best_effort
    # (read-only) depth image topic aligned with image (16UC1 millimetres or 32FC1 metres, e.g.
    # /camera/aligned_depth_to_color/image_raw): a frame auto_keyframe makes an anchor (or an
    # add_anchor call without depth) takes the depth image of its stamp (within
    # time_tolerance_s). Empty: no depth subscription.
    depth_topic: ""
    # how long a new anchor waits for the depth image of its stamp on depth_topic (colour and
    # depth arrive in either order), s; an auto_keyframe waits on the frames' thread. [0.0, 2.0]
    depth_wait_s: 0.2
    # The geometric stage: local features matched to the retrieved anchors, absolute /
    # generalized relative pose RANSAC, verified against inliers, residuals and the Relformer
    # prior (relformer_ros/localizer/geometric/config.py, GeometryConfig). Parameter names are
    # geometry.<name> (ros2 param set /relformer_localizer geometry.mode relformer).
    geometry:
      # hybrid: the geometric pose when it verifies, else Relformer's fused pose; geometric:
      # geometric poses only (a frame that does not verify is not localized); relformer: the
      # geometric stage off.
      mode: hybrid
      # (read-only) local feature backend: orb (fast) or sift (slower, more accurate). Anchors
      # are extracted with it (an anchor file made with another is re-extracted from its
      # kept images; one with depth anchors is refused, their depth would be lost).
      features: orb
      # (read-only) local features kept per image, strongest first. [8, 100000]
      max_keypoints: 1500
      # (read-only) long side in pixels an image is shrunk to before feature extraction; 0:
      # native (never enlarged), else at least 64. [0, 16384]
      working_size: 640
      # (read-only) Lowe's ratio test: largest best / second-best descriptor distance of a
      # match; above 0. The anchor map's matches are made with it too. [0.0, 1.0]
      ratio_test: 0.85
      # (read-only) existing anchors an added anchor is matched and triangulated with. [0, 64]
      covisible_anchors: 5
      # (read-only) the covisible anchors are chosen among the covisible_pool x
      # covisible_anchors most similar ones, spread out for parallax. [1, 64]
      covisible_pool: 3
      # (read-only) largest angle between two anchors' optical axes for them to be matched, deg.
      # [0.0, 180.0]
      covisible_max_angle_deg: 60.0
      # (read-only) largest Sampson distance of an anchor-anchor match under their known poses,
      # px. [0.0, 100.0]
      max_epipolar_error_px: 2.0
      # (read-only) largest reprojection error of a triangulated anchor point in any view, px.
      # [0.0, 100.0]
      max_triangulation_error_px: 3.0
      # (read-only) views (the anchor and its covisible neighbours) a triangulated anchor point
      # must reproject well in; 2 cannot catch a wrong match along its epipolar line. [2, 64]
      min_track_views: 2
      # (read-only) smallest angle between the rays of a triangulated anchor point, deg.
      # [0.0, 90.0]
      min_triangulation_angle_deg: 1.5
      # (read-only) (near, far) depth accepted from an anchor's depth image, m; near < far. Each
      # in [0.0, 1000.0]
      depth_range_m: [0.1, 20.0]
      # (read-only) 1-sigma of a keypoint's position, px (0: the feature backend's, ORB 0.8,
      # SIFT 0.25); with the triangulation angle it gives each anchor point's sigma, which a
      # geometric pose's covariance carries. [0.0, 100.0]
      keypoint_sigma_px: 0.0
      # (read-only) 1-sigma of a depth reading as a share of the depth. [0.0, 1.0]
      depth_sigma_ratio: 0.01
      # retrieved anchors a frame's local features are matched to. [1, 64]
      candidate_anchors: 3
      # RANSAC inlier threshold of the absolute pose (reprojection, working-size px).
      # [0.1, 100.0]
      ransac_max_error_px: 4.0
      # RANSAC inlier threshold of the generalized relative pose (Sampson distance, px).
      # [0.1, 100.0]
      ransac_epipolar_error_px: 2.0
      # fewest iterations of every RANSAC; at most ransac_max_iterations. [1, 1000000]
      ransac_min_iterations: 100
      # most iterations of every RANSAC (bounds a frame's geometric time). [1, 1000000]
      ransac_max_iterations: 2000
      # fewest inliers of a verified geometric pose. [6, 100000]
      min_inliers: 20
      # smallest share of the matches that are inliers in a verified pose. [0.0, 1.0]
      min_inlier_ratio: 0.2
      # largest inlier reprojection RMS of a verified pose, px. [0.1, 100.0]
      max_rms_px: 2.5
      # smallest share of the image diagonal spanned by the inliers' box. [0.0, 1.0]
      min_inlier_spread: 0.15
      # a geometric pose further from Relformer's fused pose than this many of its sigma is not
      # verified (position: plus the inliers' median depth). [0.0, 1000.0]
      prior_gate_sigmas: 6.0
      # where the absolute pose has too few inliers, try the generalized relative pose over the
      # anchors' 2D-2D matches (off: it verified almost nothing, and those few were often wrong).
      relative_pose: false
      # the same gate for a generalized relative pose, which needs the Relformer prior.
      # [0.0, 1000.0]
      relative_prior_gate_sigmas: 2.0
      # a geometric pose whose stated position sigma exceeds this share of the inliers'
      # median depth is not verified. [0.0, 100.0]
      max_sigma_depth_ratio: 0.05
      # an absolute pose is not verified when a second pose, searched among the matches it
      # does not explain, fits at least this share of its inliers (a repeated pattern; 0: off).
      # [0.0, 1.0]
      max_rival_share: 0.5
      # smallest pixel sigma in the covariance of a geometric pose, px. [0.0, 100.0]
      min_pixel_sigma_px: 0.3
      # the covariance of a geometric pose leaves out an inlier whose leverage (the share of
      # the six degrees of freedom it determines by itself) exceeds this: the others cannot
      # check it (0: off). [0.0, 2.0]
      max_point_leverage: 1.5
      # factor on the Gauss-Newton covariance (variance) of a geometric pose; above 0.
      # [0.0, 1e6]
      covariance_scale: 1.0
      # 1-sigma position added to every geometric pose's covariance, m: the accuracy of the
      # anchors' positions (the default suits exact ones). [0.0, 100.0]
      floor_position_m: 0.002
      # (read-only) the accuracy (1-sigma) of the anchors' rotations, deg: added to every
      # geometric pose's covariance and, turning the anchors' rays, to each anchor point's
      # sigma. [0.0, 180.0]
      floor_rotation_deg: 0.02
      # the accuracy (1-sigma) of camera_info's focal length as a share of it (0: exact): a
      # geometric pose's position covariance gains (ratio x the inliers' median depth)^2 along
      # the camera's optical axis. [0.0, 1.0]
      focal_sigma_ratio: 0.0
      # a geometric pose on n inliers above this many reports its covariance times n / cap
      # (their errors are not independent); 0: off. [0, 1000000]
      covariance_inlier_cap: 150
      # factor on the covariance (variance) of Relformer's pose when the hybrid falls back to
      # it after the geometric stage did not verify; above 0. [0.0, 1e6]
      fallback_covariance_scale: 4.0
      # a geometric pose verified on its own evidence but disagreed with Relformer's prior:
      # refuse (not localized) or inflate (Relformer's pose, its covariance widened by the
      # disagreement). refuse | inflate
      conflict: inflate
