# gaussloc node: every parameter at its default.
# Usage: gaussloc node --ros-args --params-file launch-configs/default.yaml
gaussloc:
  ros__parameters:
    model_path: "models/gaussloc.onnx"
    enabled: true         # false pauses a running node: images discarded, no inference, no output (ros2 param set)
    lifecycle: false      # true: a managed node, unconfigured until `ros2 lifecycle set /gaussloc configure`, then activate
    bond_heartbeat_period: 0.1  # managed, while active: the bond heartbeat Nav2's lifecycle manager waits for (0: none)
    image_topic: "/camera/image_raw"
    use_compressed: false
    compressed_topic: "/camera/image_raw/compressed"
    camera_info_topic: "/camera/camera_info"
    pose_topic: "/camera/pose"
    ellipse_topic: "/gaussloc/ellipse"
    debug_image_topic: "/gaussloc/debug_image"
    marker_topic: "/gaussloc/marker"
    image_marker_topic: "/gaussloc/image_marker"
    detections_topic: "/gaussloc/detections"
    detection_class_id: "target"
    ground_truth_topic: "/gaussloc/ground_truth"
    ellipsoid_topic: "/gaussloc/ellipsoid"
    ellipsoid_marker_topic: "/gaussloc/ellipsoid_marker"
    ellipsoid_pose_topic: "/gaussloc/ellipsoid_pose"
    diagnostics_topic: "/diagnostics"   # diagnostic_msgs/DiagnosticArray: the node's health (docs/NODE.md)
    tf_topic: "/tf"                 # TF in (with ellipsoid.target_frame) and out (with ellipsoid.tf_frame)
    tf_static_topic: "/tf_static"
    threads: 0
    execution_provider: "cpu"
    resize: ""            # "" = the model's (gaussloc.resize metadata), or letterbox / stretch
    confidence: true
    truncation_aware: true
    adaptive_sigmas: 0.0  # distractor-robust moments: weight width in σ (0: off; 2 where a distractor is likely)
    flip_average: false   # test-time flip averaging (twice the inference time; a small accuracy gain)
    ellipse_calibration: true  # the model's shape-bias correction, where it carries one (docs/NODE.md)
    marker_depth: 10.0
    ellipsoid:            # multi-view triangulation (docs/NODE.md)
      enabled: true
      window: 200         # views kept (the newest)
      max_views: 50       # views per estimate, spread in viewing direction
      rate: 1.0           # estimates per second of stamp time at most (0: every view)
      pose_tolerance: 0.005   # s between an ellipse's stamp and its pose's
      pose_history: 2.0   # s of poses kept
      min_confidence: 0.0
      min_baseline_deg: 30.0
      robust_scale_px: 3.0    # Cauchy scale of the refinement (0: least squares)
      known_dimensions: []    # the target's size, m (e.g. [0.80, 0.75, 0.32]): fit centre and orientation only
      covariance_scale: 1.0   # factor on the estimate's covariances (calibrate with gaussloc triangulate's NEES)
      rectified: false    # true for rectified images (image_rect): intrinsics from CameraInfo.p, no undistortion
      target_frame: ""    # "": camera poses from pose_topic; a frame: from TF (the images' frame_id in it)
      tf_frame: ""        # "": none; a frame: each estimate also broadcast on /tf as this frame
    tensorrt:             # with execution_provider "tensorrt" only
      fp16: false         # half-precision kernels where faster (outputs change)
      engine_cache_path: ""  # a folder for TensorRT's engine cache ("" = build the engine at every start)
    diagnostics:
      period: 1.0         # s between health reports (0: none)
      image_timeout: 5.0  # s without an image before the pipeline status warns
    image_qos:            # sensor data: best effort, volatile, keep last 5
      reliability: "best_effort"
      durability: "volatile"
      depth: 5
    camera_info_qos:
      reliability: "best_effort"
      durability: "volatile"
      depth: 5
    ellipse_qos:
      reliability: "reliable"
      durability: "volatile"
      depth: 10
    debug_image_qos:
      reliability: "reliable"
      durability: "volatile"
      depth: 1
    marker_qos:
      reliability: "reliable"
      durability: "volatile"
      depth: 10
    diagnostics_qos:
      reliability: "reliable"
      durability: "volatile"
      depth: 10
