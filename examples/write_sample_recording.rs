//! Test helper (used by `tests/python/test_recording_independent.py`): writes a small,
//! deterministic multi-topic recording for independent readers to check.
//!
//! ```text
//! cargo run --example write_sample_recording -- OUT.mcap [ROSBAG2_VERSION]
//! ```
//!
//! `ROSBAG2_VERSION` (8 or 9; default the build's, `Rosbag2Version::compiled`) is the bag format
//! of the QoS YAML and `serialized_metadata`.
//!
//! Contents (N = 10 frames, frame i at t = 1_700_000_000 s + i × 100 ms):
//! * `/camera/image_raw` — `sensor_msgs/msg/Image`, 64×48 mono8, pixel (x, y) = (x + y + i) mod 256,
//!   frame `camera_optical`, QoS sensor data;
//! * `/camera/camera_info` — `sensor_msgs/msg/CameraInfo`, pinhole fx = fy = 100, cx = 31.5,
//!   cy = 23.5, QoS reliable 10;
//! * `/gaussloc/ellipse` — `gaussloc_msgs/msg/GaussianEllipse` from mean (20 + i, 24),
//!   covariance [16, 2, 2, 9], confidence 0.9, QoS reliable 10;
//! * `/gaussloc/image_marker` — `visualization_msgs/msg/ImageMarker`, each ellipse as
//!   `gaussloc::debug_image::image_marker` draws it (a 72-point POLYGON, half a pixel down and
//!   right), QoS reliable 10;
//! * `/gaussloc/detections` — `vision_msgs/msg/Detection2DArray`, each ellipse as
//!   `Detection2DArray::from_ellipse` states it, class `target`, with the centre covariance
//!   `[4, 0.5, 0.5, 2.25]` px² (the pose's), QoS reliable 10;
//! * `/gaussloc/ellipsoid` — `gaussloc_msgs/msg/EllipsoidEstimate` every 5th frame, frame `world`,
//!   num_views i + 1, QoS reliable 1 transient local;
//! * `/gaussloc/ellipsoid_pose` — `geometry_msgs/msg/PoseWithCovarianceStamped` with each estimate:
//!   its pose, covariance diagonal (0.01, 0.01, 0.04, 0.0025, 0.0025, 0.25) and the x–rot Z cross
//!   term 0.001 (elements 5 and 30), QoS as the estimate;
//! * `/gaussloc/markers` — `visualization_msgs/msg/MarkerArray` with one SPHERE marker per frame;
//! * `/target/pose` — `geometry_msgs/msg/PoseStamped`, frame `world`, position (0, 0, 10 + i);
//! * `/diagnostics` — `diagnostic_msgs/msg/DiagnosticArray`, one status `/gaussloc: pipeline`
//!   (level OK, hardware id `camera_optical`) with the value `frames processed` = i + 1;
//! * `/gaussloc/transition_event` — `lifecycle_msgs/msg/TransitionEvent`, once (frame 0): the
//!   `configure` transition (id 1) from `unconfigured` to `configuring`, timestamp = the stamp;
//! * `/bond` — `bond/msg/Status`, once (frame 0): id `gaussloc`, instance id
//!   `0b5c2f4e-9d3a-4c1e-8f7a-2d6b1e9c4a70`, active, timeout 4 s, period 0.1 s;
//! * `/tf` — `tf2_msgs/msg/TFMessage` every frame: `world` → `chaser` at (0, 0, −i) with the
//!   rotation (x, y, z, w) = (0, 0, 0.6, 0.8), and `chaser` → `camera_optical` at (0.1, 0, 0),
//!   identity; QoS reliable 100.
//!
//! Log time = stamp + 1 ms, publish time = stamp.

use gaussloc::{
    lifecycle::{State, StateMachine},
    msgs::{
        BondStatus, CameraInfo, ColorRGBA, Detection2DArray, DiagnosticArray, DiagnosticStatus,
        EllipsoidEstimate, GaussianEllipse, Header, Image, ImageMarker, KeyValue, Marker,
        MarkerArray, Point, Pose, PoseStamped, PoseWithCovariance, PoseWithCovarianceStamped,
        Quaternion, TFMessage, Time, Transform, TransformStamped, TransitionEvent, Vector3,
    },
    qos::{Durability, QosSpec},
    recording::{RecordingWriter, Rosbag2Version, WriterOptions},
};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args()
        .nth(1)
        .ok_or("usage: write_sample_recording OUT.mcap [ROSBAG2_VERSION]")?;
    let rosbag2_version = match std::env::args().nth(2) {
        Some(v) => v.parse::<Rosbag2Version>()?,
        None => Rosbag2Version::compiled(),
    };
    let options = WriterOptions {
        rosbag2_version,
        ..WriterOptions::default()
    };
    let mut w = RecordingWriter::create_with_options(&path, options)?;
    let image_topic = w.add_topic::<Image>("/camera/image_raw", &QosSpec::sensor_data())?;
    let info_topic = w.add_topic::<CameraInfo>("/camera/camera_info", &QosSpec::reliable(10))?;
    let ellipse_topic =
        w.add_topic::<GaussianEllipse>("/gaussloc/ellipse", &QosSpec::reliable(10))?;
    let image_marker_topic =
        w.add_topic::<ImageMarker>("/gaussloc/image_marker", &QosSpec::reliable(10))?;
    let detections_topic =
        w.add_topic::<Detection2DArray>("/gaussloc/detections", &QosSpec::reliable(10))?;
    let latched = QosSpec::reliable(1).with_durability(Durability::TransientLocal);
    let ellipsoid_topic = w.add_topic::<EllipsoidEstimate>("/gaussloc/ellipsoid", &latched)?;
    let ellipsoid_pose_topic =
        w.add_topic::<PoseWithCovarianceStamped>("/gaussloc/ellipsoid_pose", &latched)?;
    let marker_topic = w.add_topic::<MarkerArray>("/gaussloc/markers", &QosSpec::reliable(10))?;

    let pose_topic = w.add_topic::<PoseStamped>("/target/pose", &QosSpec::reliable(10))?;
    let diagnostics_topic =
        w.add_topic::<DiagnosticArray>("/diagnostics", &QosSpec::reliable(10))?;
    let events_topic =
        w.add_topic::<TransitionEvent>("/gaussloc/transition_event", &QosSpec::reliable(10))?;
    let bond_topic = w.add_topic::<BondStatus>("/bond", &QosSpec::reliable(5))?;
    let tf_topic = w.add_topic::<TFMessage>("/tf", &QosSpec::reliable(100))?;
    let (width, height) = (64u32, 48u32);
    for i in 0..10u64 {
        let stamp_ns = 1_700_000_000_000_000_000 + i * 100_000_000;
        let (log, publish) = (stamp_ns + 1_000_000, stamp_ns);
        let header = Header::new(Time::from_nanos(stamp_ns), "camera_optical");
        let data = (0..height)
            .flat_map(|y| (0..width).map(move |x| ((x as u64 + y as u64 + i) % 256) as u8))
            .collect();
        w.write(
            &image_topic,
            log,
            publish,
            &Image::mono8(header.clone(), width, height, data),
        )?;
        let info = CameraInfo::pinhole(header.clone(), width, height, 100.0, 100.0, 31.5, 23.5);
        w.write(&info_topic, log, publish, &info)?;
        let ellipse = GaussianEllipse::from_gaussian(
            header.clone(),
            [20.0 + i as f64, 24.0],
            [16.0, 2.0, 2.0, 9.0],
            0.9,
            width,
            height,
        );
        w.write(&ellipse_topic, log, publish, &ellipse)?;
        let image_marker = gaussloc::debug_image::image_marker(&ellipse);
        w.write(&image_marker_topic, log, publish, &image_marker)?;
        let detections = Detection2DArray::from_ellipse(&ellipse, [4.0, 0.5, 0.5, 2.25], "target");
        w.write(&detections_topic, log, publish, &detections)?;
        let world = Header::new(header.stamp, "world");
        if i % 5 == 0 {
            let estimate = EllipsoidEstimate {
                header: world.clone(),
                pose: Pose {
                    position: Point::new(0.0, 0.0, 10.0 + i as f64),
                    orientation: Quaternion::IDENTITY,
                },
                semi_axes: Vector3::new(1.5, 1.0, 0.5),
                num_views: i as u32 + 1,
                position_covariance: [0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.04],
                orientation_covariance: [0.0025, 0.0, 0.0, 0.0, 0.0025, 0.0, 0.0, 0.0, 0.25],
                residual: 0.5,
                baseline_angle: 0.25,
            };
            w.write(&ellipsoid_topic, log, publish, &estimate)?;
            let mut covariance = [0.0; 36];
            for (k, v) in [0.01, 0.01, 0.04, 0.0025, 0.0025, 0.25]
                .into_iter()
                .enumerate()
            {
                covariance[7 * k] = v;
            }
            (covariance[5], covariance[30]) = (0.001, 0.001);
            let pose = PoseWithCovarianceStamped {
                header: estimate.header.clone(),
                pose: PoseWithCovariance {
                    pose: estimate.pose,
                    covariance,
                },
            };
            w.write(&ellipsoid_pose_topic, log, publish, &pose)?;
        }
        let marker = Marker {
            header: world,
            ns: "gaussloc".into(),
            id: 0,
            r#type: Marker::SPHERE,
            action: Marker::ADD,
            pose: Pose {
                position: Point::new(0.0, 0.0, 10.0),
                orientation: Quaternion::IDENTITY,
            },
            scale: Vector3::new(3.0, 2.0, 1.0),
            color: ColorRGBA::new(0.0, 1.0, 0.0, 0.5),
            ..Default::default()
        };
        let target = PoseStamped {
            header: marker.header.clone(),
            pose: Pose {
                position: Point::new(0.0, 0.0, 10.0 + i as f64),
                orientation: Quaternion::IDENTITY,
            },
        };
        let markers = MarkerArray {
            markers: vec![marker],
        };
        w.write(&marker_topic, log, publish, &markers)?;
        w.write(&pose_topic, log, publish, &target)?;
        let diagnostics = DiagnosticArray {
            header: Header::new(Time::from_nanos(stamp_ns), ""),
            status: vec![DiagnosticStatus {
                level: DiagnosticStatus::OK,
                name: "/gaussloc: pipeline".into(),
                message: "processing".into(),
                hardware_id: "camera_optical".into(),
                values: vec![KeyValue::new("frames processed", (i + 1).to_string())],
            }],
        };
        w.write(&diagnostics_topic, log, publish, &diagnostics)?;
        let edge = |parent: &str, child: &str, translation, rotation| TransformStamped {
            header: Header::new(Time::from_nanos(stamp_ns), parent),
            child_frame_id: child.into(),
            transform: Transform {
                translation,
                rotation,
            },
        };
        let tf = TFMessage {
            transforms: vec![
                edge(
                    "world",
                    "chaser",
                    Vector3::new(0.0, 0.0, -(i as f64)),
                    Quaternion::new(0.0, 0.0, 0.6, 0.8),
                ),
                edge(
                    "chaser",
                    "camera_optical",
                    Vector3::new(0.1, 0.0, 0.0),
                    Quaternion::IDENTITY,
                ),
            ],
        };
        w.write(&tf_topic, log, publish, &tf)?;
        if i == 0 {
            let configure = StateMachine::default().start(0, "configure")?;
            let event = TransitionEvent {
                timestamp: stamp_ns,
                transition: configure.transition(),
                start_state: State::Unconfigured.to_msg(),
                goal_state: configure.goal.to_msg(),
            };
            w.write(&events_topic, log, publish, &event)?;
            let bond = BondStatus {
                header: Header::new(Time::from_nanos(stamp_ns), ""),
                id: "gaussloc".into(),
                instance_id: "0b5c2f4e-9d3a-4c1e-8f7a-2d6b1e9c4a70".into(),
                active: true,
                heartbeat_timeout: 4.0,
                heartbeat_period: 0.1,
            };
            w.write(&bond_topic, log, publish, &bond)?;
        }
    }
    w.finish()?;
    Ok(())
}
