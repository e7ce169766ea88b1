# V-bar approach from ~30 m to ~3 m (simulator scenario "approach"): the marker
# plane at mid-range; keep only the newest image (depth 1) since the target grows fast.
# Usage: gaussloc node --ros-args --params-file launch-configs/approach.yaml
gaussloc:
  ros__parameters:
    model_path: "models/gaussloc.onnx"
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
    threads: 0
    execution_provider: "cpu"
    resize: ""            # "" = the model's (gaussloc.resize metadata), or letterbox / stretch
    confidence: true
    marker_depth: 15.0
    ellipsoid:
      known_dimensions: [0.80, 0.75, 0.32]   # the simulator's TANGO (m): the refinement fits centre and orientation only
    image_qos:            # sensor data: best effort, volatile, keep last 1 (only the newest frame)
      reliability: "best_effort"
      durability: "volatile"
      depth: 1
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
