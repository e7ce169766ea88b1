//! The replay triangulates the target's ellipsoid from the predicted ellipses and the recorded
//! camera poses: `/gaussloc/ellipsoid` (`EllipsoidEstimate`, frame of the poses) and its RViz
//! marker and its pose with covariance (`/gaussloc/ellipsoid_pose`), at the configured rate;
//! `ellipsoid.enabled: false` turns it off.

mod common;

use std::path::Path;

use gaussloc::estimator::UNKNOWN_VARIANCE;
use gaussloc::msgs::{CameraInfo, EllipsoidEstimate, Marker, PoseWithCovarianceStamped};
use gaussloc::params::NodeParams;
use gaussloc::pipeline::{Pipeline, PipelineOptions};
use gaussloc::recording::RecordingReader;
use gaussloc::replay::{ReplayConfig, replay};

fn run(params: &NodeParams, out: &Path) -> gaussloc::replay::ReplayReport {
    let recording = Path::new(env!("CARGO_MANIFEST_DIR")).join("recordings/tumbling.mcap");
    let mut pipeline = Pipeline::new(
        common::load("gray_letterbox.onnx", 1),
        PipelineOptions::default(),
    );
    replay(
        &recording,
        out,
        &mut pipeline,
        &ReplayConfig::from_params(params),
        |_| {},
    )
    .unwrap()
}

#[test]
fn replay_writes_ellipsoid_estimates_in_the_pose_frame() {
    if !common::ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.mcap");
    let mut params = NodeParams::default();
    // Every view may trigger an estimate; the test model's ellipses are poor, so accept any
    // baseline: this checks the plumbing, the estimator's accuracy is tested on exact views.
    params.ellipsoid.min_interval_ns = 0;
    params.ellipsoid.options.min_baseline_deg = 0.0;
    // (Not the default, which equals `ellipse_qos`: the check below tells them apart.)
    params.marker_qos = gaussloc::qos::QosSpec::reliable(3);
    let report = run(&params, &out);
    let (mut estimates, mut markers, mut poses) = (Vec::new(), 0, Vec::new());
    for m in RecordingReader::open(&out).unwrap() {
        let m = m.unwrap();
        match m.topic.as_str() {
            "/gaussloc/ellipsoid" => estimates.push(m.decode::<EllipsoidEstimate>().unwrap()),
            "/gaussloc/ellipsoid_marker" => {
                assert_eq!(m.decode::<Marker>().unwrap().r#type, Marker::SPHERE);
                markers += 1;
            }
            "/gaussloc/ellipsoid_pose" => {
                poses.push(m.decode::<PoseWithCovarianceStamped>().unwrap())
            }
            _ => {}
        }
    }
    assert_eq!(estimates.len() as u64, report.ellipsoids);
    // Each topic offers the QoS the node publishes it with.
    let summary = gaussloc::recording::summary(&out).unwrap();
    let qos = |topic: &str| {
        summary
            .topics
            .iter()
            .find(|t| t.topic == topic)
            .and_then(|t| t.qos)
    };
    assert_eq!(qos("/gaussloc/ellipsoid"), Some(params.ellipse_qos));
    assert_eq!(qos("/gaussloc/ellipsoid_pose"), Some(params.ellipse_qos));
    assert_eq!(qos("/gaussloc/ellipsoid_marker"), Some(params.marker_qos));
    assert_ne!(
        params.marker_qos, params.ellipse_qos,
        "the check needs them to differ"
    );
    assert_eq!(markers, estimates.len());
    assert_eq!(poses.len(), estimates.len());
    // (The test model's ellipses are mostly huge, hence "truncated" and left out.)
    assert!(estimates.len() >= 3, "{report:?}");
    let mut with_orientation = 0;
    for (e, p) in estimates.iter().zip(&poses) {
        // The pose message is the estimate's pose, its 6×6 covariance the estimate's two
        // blocks (and their cross terms), an unknown orientation block uninformative.
        assert_eq!((&p.header, &p.pose.pose), (&e.header, &e.pose));
        let c = &p.pose.covariance;
        for i in 0..3 {
            for j in 0..3 {
                assert_eq!(c[6 * i + j], e.position_covariance[3 * i + j]);
                let rot = c[6 * (i + 3) + j + 3];
                if e.orientation_covariance[0] == -1.0 {
                    assert_eq!(rot, if i == j { UNKNOWN_VARIANCE } else { 0.0 });
                    assert_eq!(c[6 * i + j + 3], 0.0);
                } else {
                    assert_eq!(rot, e.orientation_covariance[3 * i + j]);
                }
                assert_eq!(
                    c[6 * i + j + 3],
                    c[6 * (j + 3) + i],
                    "cross terms symmetric"
                );
            }
        }
        assert_eq!(e.header.frame_id, "target");
        assert!(e.num_views >= 3);
        // Both covariances reach the output as symmetric 3×3 matrices with non-negative
        // variances; the orientation's may be "unknown" (element 0 = −1, the rest 0).
        for (name, cov) in [
            ("position", e.position_covariance),
            ("orientation", e.orientation_covariance),
        ] {
            if name == "orientation" && cov == [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0] {
                continue;
            }
            let scale = cov.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(cov.iter().all(|v| v.is_finite()), "{name}: {cov:?}");
            assert!([0, 4, 8].iter().all(|&k| cov[k] >= 0.0), "{name}: {cov:?}");
            for (i, j) in [(0, 1), (0, 2), (1, 2)] {
                assert!(
                    (cov[3 * i + j] - cov[3 * j + i]).abs() <= 1e-12 * scale,
                    "{name}: {cov:?}"
                );
            }
            if name == "orientation" {
                with_orientation += 1;
            }
        }
    }
    assert!(
        with_orientation > 0,
        "no estimate carried an orientation covariance"
    );
    // Stamps move forward (the newest view's in the window, not the newest chosen one's).
    assert!(
        estimates
            .windows(2)
            .all(|w| w[0].header.stamp < w[1].header.stamp)
    );

    let off = NodeParams {
        ellipsoid_enabled: false,
        ..Default::default()
    };
    let out2 = dir.path().join("off.mcap");
    let report = run(&off, &out2);
    assert_eq!(report.ellipsoids, 0);
    // Only the 2-D outputs: each ellipse, its image marker and its detections.
    assert!(RecordingReader::open(&out2).unwrap().all(|m| {
        let topic = m.unwrap().topic;
        [
            "/gaussloc/ellipse",
            "/gaussloc/image_marker",
            "/gaussloc/detections",
        ]
        .contains(&topic.as_str())
    }));
}

/// `ros2 bag play --loop`: the second pass's stamps start again from the first's. The
/// estimator (and, with TF poses, the TF buffer) starts over, so each pass gives the same
/// estimates as the recording played once; before, the first pass's poses and rate limit
/// refused every view of the next (no estimate after the first pass).
#[test]
fn a_looped_recording_gives_the_same_estimates_each_pass() {
    if !common::ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let once = dir.path().join("once.mcap");
    common::with_camera_info(&once, Some(40), |_| {});
    let tf_once = dir.path().join("tf_once.mcap");
    let target = common::with_tf_poses(&tf_once, 40);
    let tf_params = NodeParams {
        ellipsoid_target_frame: target,
        ..NodeParams::default()
    };
    for (input, params) in [(once, NodeParams::default()), (tf_once, tf_params)] {
        let twice = dir.path().join("twice.mcap");
        common::looped(&input, &twice, 2);
        let (reference, _) = estimates_of(&input, &params, &dir.path().join("a.mcap"));
        assert!(reference.len() >= 2, "{}", reference.len());
        let (report, looped) = replay_estimates(&twice, &params, &dir.path().join("b.mcap"));
        let n = reference.len();
        assert_eq!(looped.len(), 2 * n, "{:?}", report.time_jumps);
        assert!(looped[..n] == reference[..] && looped[n..] == reference[..]);
        // Each restart is reported: the estimator's, and with TF the buffer's.
        let with_tf = !params.ellipsoid_target_frame.is_empty();
        assert_eq!(
            report.time_jumps.len(),
            1 + usize::from(with_tf),
            "{:?}",
            report.time_jumps
        );
        assert!(
            report
                .time_jumps
                .iter()
                .all(|j| j.contains("time jumped back")),
            "{:?}",
            report.time_jumps
        );
    }
}

/// `input` replayed to `out` with the test model: the report and the `/gaussloc/ellipsoid`
/// messages' bytes.
fn replay_estimates(
    input: &Path,
    params: &NodeParams,
    out: &Path,
) -> (gaussloc::replay::ReplayReport, Vec<Vec<u8>>) {
    let mut pipeline = Pipeline::new(
        common::load("gray_letterbox.onnx", 1),
        PipelineOptions::default(),
    );
    let report = replay(
        input,
        out,
        &mut pipeline,
        &ReplayConfig::from_params(params),
        |_| {},
    )
    .unwrap();
    let estimates = RecordingReader::open(out)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.topic == "/gaussloc/ellipsoid")
        .map(|m| m.data)
        .collect();
    (report, estimates)
}

/// The estimates' bytes and the reasons of the failed triangulations and refused inputs.
fn estimates_of(input: &Path, params: &NodeParams, out: &Path) -> (Vec<Vec<u8>>, Vec<String>) {
    let (report, estimates) = replay_estimates(input, params, out);
    let failures = (report.ellipsoid_failures.into_iter())
        .chain(report.estimator_input_failures)
        .map(|(_, e)| e)
        .collect();
    (estimates, failures)
}

/// The replay reads the lens from `CameraInfo`: a `plumb_bob` distortion changes the estimates
/// (each ellipse is undistorted first), `ellipsoid.rectified` takes `p` and leaves the lens
/// out, and an unsupported model is reported by name, with no estimate.
#[test]
fn replay_undistorts_through_the_camera_info_lens() {
    if !common::ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let mut params = NodeParams::default();
    params.ellipsoid.options.min_baseline_deg = 0.0;
    let plain = dir.path().join("plain.mcap");
    common::with_camera_info(&plain, Some(60), |_| {});
    let (reference, failures) = estimates_of(&plain, &params, &dir.path().join("a.mcap"));
    assert!(reference.len() >= 3, "{failures:?}");
    let lens = |info: &mut CameraInfo| {
        info.distortion_model = "plumb_bob".into();
        info.d = vec![-0.22, 0.51, -0.0007, -0.0002, -0.13]; // SPEED+'s lens
        // The raw image's k differs from the rectified one's p (which stays the recording's):
        // the rectified replay below must take p.
        info.k[0] *= 1.05;
    };
    let distorted = dir.path().join("lens.mcap");
    common::with_camera_info(&distorted, Some(60), lens);
    let (through_lens, _) = estimates_of(&distorted, &params, &dir.path().join("b.mcap"));
    assert!(!through_lens.is_empty());
    assert_ne!(through_lens, reference, "the lens changed nothing");
    params.ellipsoid.rectified = true;
    let (rectified, _) = estimates_of(&distorted, &params, &dir.path().join("c.mcap"));
    assert_eq!(rectified, reference, "rectified: p and no lens");
    params.ellipsoid.rectified = false;
    let fisheye = dir.path().join("fisheye.mcap");
    common::with_camera_info(&fisheye, Some(60), |info| {
        info.distortion_model = "equidistant".into();
        info.d = vec![0.1, 0.01, 0.0, 0.0];
    });
    let (report, none) = replay_estimates(&fisheye, &params, &dir.path().join("d.mcap"));
    assert!(none.is_empty());
    // A refused input, not a failed triangulation (none was attempted without a camera).
    let refused = &report.estimator_input_failures;
    assert!(
        !refused.is_empty()
            && refused
                .iter()
                .all(|(_, f)| f.starts_with("/camera/camera_info: ") && f.contains("equidistant")),
        "{refused:?}"
    );
    assert!(
        report.ellipsoid_failures.is_empty(),
        "{:?}",
        report.ellipsoid_failures
    );
}

/// A camera driver that bins or crops says so in `CameraInfo` (`binning_x`, `binning_y`, `roi`:
/// REP 104), whose `k`, `d` and `p` stay the full-resolution sensor's. The replay takes the
/// images' intrinsics from them: the recording's 480×300 images as the 2× binned 960×600
/// region at (40, 16) of a 1040×632 sensor give the very same estimates, byte for byte, with
/// and without a lens; a `CameraInfo` that describes another image size leaves every ellipse
/// out of the estimate, said by name and counted.
#[test]
fn replay_reads_binning_and_roi_from_the_camera_info() {
    if !common::ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let mut params = NodeParams::default();
    params.ellipsoid.options.min_baseline_deg = 0.0;
    let lens = |info: &mut CameraInfo| {
        info.d = vec![-0.22, 0.51, -0.0007, -0.0002, -0.13];
    };
    // The sensor pixel under image pixel u is 2u + ½ + offset (pixel centres at integers).
    let binned = |info: &mut CameraInfo| {
        let (w, h) = (info.width, info.height);
        (info.width, info.height) = (2 * w + 80, 2 * h + 32);
        (info.binning_x, info.binning_y) = (2, 2);
        info.roi = gaussloc::msgs::RegionOfInterest {
            x_offset: 40,
            y_offset: 16,
            width: 2 * w,
            height: 2 * h,
            do_rectify: false,
        };
        for (f, c, offset) in [(0, 2, 40.0), (4, 5, 16.0)] {
            info.k[f] *= 2.0;
            info.k[c] = 2.0 * info.k[c] + 0.5 + offset;
        }
        for (f, c, offset) in [(0, 2, 40.0), (5, 6, 16.0)] {
            info.p[f] *= 2.0;
            info.p[c] = 2.0 * info.p[c] + 0.5 + offset;
        }
    };
    for with_lens in [false, true] {
        let plain = dir.path().join("plain.mcap");
        common::with_camera_info(&plain, Some(60), |info| {
            if with_lens {
                lens(info);
            }
        });
        let (reference, failures) = estimates_of(&plain, &params, &dir.path().join("a.mcap"));
        assert!(reference.len() >= 3, "{failures:?}");
        let sensor = dir.path().join("binned.mcap");
        common::with_camera_info(&sensor, Some(60), |info| {
            if with_lens {
                lens(info);
            }
            binned(info);
        });
        let (from_sensor, _) = estimates_of(&sensor, &params, &dir.path().join("b.mcap"));
        assert!(from_sensor == reference, "lens: {with_lens}");
    }
    // Binning said, but k and the size left the images': 240×150 expected, 480×300 received.
    let wrong = dir.path().join("wrong.mcap");
    common::with_camera_info(&wrong, Some(60), |info| {
        (info.binning_x, info.binning_y) = (2, 2);
    });
    let (report, _) = replay_estimates(&wrong, &params, &dir.path().join("c.mcap"));
    assert_eq!(report.ellipsoids, 0);
    assert!(
        report.size_mismatched > 50 && report.size_mismatched <= 60,
        "{}",
        report.size_mismatched
    );
    assert_eq!(
        report.size_mismatches.len(),
        1,
        "{:?}",
        report.size_mismatches
    );
    let m = report.size_mismatches[0].to_string();
    assert!(m.contains("480×300") && m.contains("240×150"), "{m}");
}

/// A `CameraInfo` for another frame than the images' (the wrong camera of a rig?): the replay
/// warns, once, naming both frames, and keeps the views (the same estimates).
#[test]
fn replay_warns_of_a_camera_info_for_another_frame() {
    if !common::ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let run = |path: &Path, out: &str| {
        replay_estimates(path, &NodeParams::default(), &dir.path().join(out))
    };
    let plain = dir.path().join("plain.mcap");
    common::with_camera_info(&plain, Some(40), |_| {});
    let (report, reference) = run(&plain, "a.mcap");
    assert!(
        report.frame_mismatches.is_empty(),
        "{:?}",
        report.frame_mismatches
    );
    assert!(!reference.is_empty());
    let other = dir.path().join("other.mcap");
    common::with_camera_info(&other, Some(40), |info| {
        info.header.frame_id = "other_camera_optical".into();
    });
    let (report, estimates) = run(&other, "b.mcap");
    assert_eq!(
        report.frame_mismatches.len(),
        1,
        "{:?}",
        report.frame_mismatches
    );
    assert!(
        report.frame_mismatches[0]
            .to_string()
            .contains("\"other_camera_optical\""),
        "{}",
        report.frame_mismatches[0]
    );
    assert!(estimates == reference);
}

/// `input`'s camera poses as TF gives them: each image followed by the `/camera/pose` that
/// the whole TF tree (`/tf`, `/tf_static`) gives for its `frame_id` in `target` at its stamp,
/// the TF topics left out. Returns the poses (stamp, pose) written.
fn poses_from_tf(input: &Path, target: &str, out: &Path) -> Vec<(u64, gaussloc::msgs::Pose)> {
    use gaussloc::msgs::{Header, Image, PoseStamped, TFMessage};
    use gaussloc::recording::RecordingWriter;
    let messages: Vec<_> = RecordingReader::open(input)
        .unwrap()
        .map(|m| m.unwrap())
        .collect();
    // All of the recording's history (it is longer than tf2's 10 s cache).
    let mut tf = gaussloc::tf::TfBuffer::new(u64::MAX / 2);
    for m in &messages {
        if m.topic == "/tf" || m.topic == "/tf_static" {
            let t: TFMessage = m.decode().unwrap();
            assert!(tf.add(&t, m.topic == "/tf_static").is_empty());
        }
    }
    let mut w = RecordingWriter::create(out).unwrap();
    let mut copier = common::Copier::default();
    let pose_topic = w
        .add_topic::<PoseStamped>("/camera/pose", &gaussloc::qos::QosSpec::reliable(10))
        .unwrap();
    let mut poses = Vec::new();
    for m in messages.iter().filter(|m| !m.topic.starts_with("/tf")) {
        copier.copy(&mut w, m);
        if m.topic == "/camera/image_raw" {
            let header = m.decode::<Image>().unwrap().header;
            let stamp = header.stamp.to_nanos();
            let Ok(t) = tf.lookup(target, &header.frame_id, stamp) else {
                continue;
            };
            let pose = gaussloc::msgs::Pose {
                position: gaussloc::msgs::Point::new(
                    t.translation.x,
                    t.translation.y,
                    t.translation.z,
                ),
                orientation: t.rotation,
            };
            let msg = PoseStamped {
                header: Header::new(header.stamp, target),
                pose,
            };
            w.write(&pose_topic, m.log_time, m.publish_time, &msg)
                .unwrap();
            poses.push((stamp, pose));
        }
    }
    w.finish().unwrap();
    poses
}

/// With `ellipsoid.target_frame`, the replay takes the camera poses from the recording's TF
/// (a static mount and a moving body, composed, and waited for as each comes after its image)
/// and gets exactly the estimates that the same poses on `/camera/pose` give;
/// `ellipsoid.tf_frame` writes each estimate on `/tf`.
#[test]
fn replay_takes_camera_poses_from_tf() {
    if !common::ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let mut params = NodeParams::default();
    params.ellipsoid.min_interval_ns = 0;
    let tf_input = dir.path().join("tf.mcap");
    let target = common::with_tf_poses(&tf_input, 40);

    // The TF tree gives back the recording's own camera poses (to rounding): the mount and the
    // body compose into the camera, in the `/camera/pose` convention.
    let plain = dir.path().join("plain.mcap");
    let from_tree = poses_from_tf(&tf_input, &target, &plain);
    assert_eq!(from_tree.len(), 40);
    let recorded: std::collections::BTreeMap<u64, gaussloc::msgs::Pose> = RecordingReader::open(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("recordings/tumbling.mcap"),
    )
    .unwrap()
    .map(|m| m.unwrap())
    .filter(|m| m.topic == "/camera/pose")
    .map(|m| {
        let p: gaussloc::msgs::PoseStamped = m.decode().unwrap();
        (p.header.stamp.to_nanos(), p.pose)
    })
    .collect();
    for (stamp, p) in &from_tree {
        let r = recorded[stamp];
        let (a, b) = (p.position, r.position);
        let d = ((a.x - b.x).powi(2) + (a.y - b.y).powi(2) + (a.z - b.z).powi(2)).sqrt();
        let (qa, qb) = (p.orientation, r.orientation);
        let dot = (qa.x * qb.x + qa.y * qb.y + qa.z * qb.z + qa.w * qb.w).abs();
        assert!(
            d < 1e-12 && (1.0 - dot) < 1e-12,
            "pose at {stamp}: {p:?} vs {r:?}"
        );
    }

    // The same poses through `/camera/pose`: the same estimates, to the byte.
    let (reference, _) = estimates_of(&plain, &params, &dir.path().join("a.mcap"));
    assert!(reference.len() >= 8, "{}", reference.len());
    params.ellipsoid_target_frame = target.clone();
    params.ellipsoid_tf_frame = "gaussloc_target".into();
    let out = dir.path().join("b.mcap");
    let (from_tf, failures) = estimates_of(&tf_input, &params, &out);
    assert_eq!(from_tf.len(), reference.len(), "{failures:?}");
    assert!(
        from_tf == reference,
        "the estimates from TF differ from those from the pose topic"
    );
    // Each estimate is on /tf too, as `gaussloc_target` in the target frame.
    let mut transforms = Vec::new();
    let mut estimates = Vec::new();
    for m in RecordingReader::open(&out).unwrap() {
        let m = m.unwrap();
        match m.topic.as_str() {
            "/tf" => transforms.push(m.decode::<gaussloc::msgs::TFMessage>().unwrap()),
            "/gaussloc/ellipsoid" => estimates.push(m.decode::<EllipsoidEstimate>().unwrap()),
            _ => {}
        }
    }
    assert_eq!(transforms.len(), estimates.len());
    for (t, e) in transforms.iter().zip(&estimates) {
        let t = &t.transforms[0];
        assert_eq!(t.header.frame_id, target);
        assert_eq!(t.child_frame_id, "gaussloc_target");
        assert_eq!(t.header.stamp, e.header.stamp);
        assert_eq!(t.transform.translation.x, e.pose.position.x);
        assert_eq!(t.transform.rotation, e.pose.orientation);
    }
    // The same replay twice: the same bytes (the same file name, which the metadata holds).
    let again = dir.path().join("again");
    std::fs::create_dir(&again).unwrap();
    estimates_of(&tf_input, &params, &again.join("b.mcap"));
    assert!(
        std::fs::read(&out).unwrap() == std::fs::read(again.join("b.mcap")).unwrap(),
        "two replays of the same recording differ"
    );

    // A refused transform and an undecodable `/tf` message halfway through: each is reported
    // by name, and the estimates are those of the clean recording.
    let noisy = dir.path().join("noisy.mcap");
    {
        use gaussloc::msgs::{Header, Quaternion, TFMessage, Time, Transform, TransformStamped};
        let mut w = gaussloc::recording::RecordingWriter::create(&noisy).unwrap();
        let mut copier = common::Copier::default();
        let mut seen_tf = 0;
        for m in RecordingReader::open(&tf_input).unwrap() {
            let m = m.unwrap();
            copier.copy(&mut w, &m);
            if m.topic == "/tf" {
                seen_tf += 1;
                if seen_tf == 20 {
                    let t = copier.topic(&mut w, &m);
                    let bad = TFMessage {
                        transforms: vec![TransformStamped {
                            header: Header::new(Time::new(7, 0), &target),
                            child_frame_id: "antenna".into(),
                            transform: Transform {
                                rotation: Quaternion::new(0.0, 0.0, 0.0, 2.0),
                                ..Default::default()
                            },
                        }],
                    };
                    w.write(&t, m.log_time, m.publish_time, &bad).unwrap();
                    w.write_raw(&t, m.log_time, m.publish_time, &[0, 1, 0, 0, 9])
                        .unwrap();
                }
            }
        }
        w.finish().unwrap();
    }
    let (from_noisy, failures) = estimates_of(&noisy, &params, &dir.path().join("e.mcap"));
    assert!(
        from_noisy == from_tf,
        "the bad TF messages changed the estimates"
    );
    assert!(
        failures
            .iter()
            .any(|f| f.contains(&format!("{target} → antenna")) && f.contains("quaternion")),
        "{failures:?}"
    );
    // (The refused transform is named "/tf: …", the undecodable message by the reader.)
    assert!(
        failures
            .iter()
            .any(|f| f.starts_with("topic /tf: ") && f.contains("byte offset")),
        "{failures:?}"
    );

    // A target frame the TF tree does not have: no estimate, and the lookups' errors do not
    // stop the replay (its ellipses are all written).
    params.ellipsoid_target_frame = "elsewhere".into();
    let lost = dir.path().join("d.mcap");
    let (none, _) = estimates_of(&tf_input, &params, &lost);
    assert!(none.is_empty());
    let ellipses = RecordingReader::open(&lost)
        .unwrap()
        .filter(|m| m.as_ref().unwrap().topic == "/gaussloc/ellipse")
        .count();
    assert_eq!(ellipses, 40);
}

/// The estimator's clock (its rate limit, `ellipsoid.rate`) is the messages' header stamps, as
/// in the node, not the times they were logged: a recording whose log times are all 0 (or all
/// the same, a recorder's clock stuck) gives the same estimates, byte for byte. With the log
/// times, it gave one triangulation attempt in place of 19.
#[test]
fn the_estimate_rate_follows_the_stamps_not_the_log_times() {
    if !common::ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in.mcap");
    common::with_camera_info(&input, Some(40), |_| {});
    let mut params = NodeParams::default();
    params.ellipsoid.min_interval_ns = 1_000_000_000;
    let (reference, _) = estimates_of(&input, &params, &dir.path().join("a.mcap"));
    assert!(reference.len() >= 3, "{}", reference.len());
    for log_time in [0, u64::MAX / 2] {
        let stuck = dir.path().join("stuck.mcap");
        let mut w = gaussloc::recording::RecordingWriter::create(&stuck).unwrap();
        let mut copier = common::Copier::default();
        for m in RecordingReader::open(&input).unwrap() {
            copier.copy_at(&mut w, &m.unwrap(), log_time, log_time);
        }
        w.finish().unwrap();
        let (estimates, _) = estimates_of(&stuck, &params, &dir.path().join("b.mcap"));
        assert!(estimates == reference, "log times all {log_time}");
    }
}

/// Ellipses the lens model cannot undistort (a `CameraInfo.d` that is not this camera's, here
/// k1 = 10⁴) are counted in the report, which the replay command prints as a warning; with no
/// view left there is no estimate and no triangulation attempt, which said nothing before.
#[test]
fn ellipses_the_lens_cannot_undistort_are_reported() {
    if !common::ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in.mcap");
    common::with_camera_info(&input, Some(40), |info| {
        info.distortion_model = "plumb_bob".into();
        info.d = vec![1e4, 0.0, 0.0, 0.0, 0.0];
    });
    let (report, estimates) =
        replay_estimates(&input, &NodeParams::default(), &dir.path().join("out.mcap"));
    assert!(estimates.is_empty());
    assert!(report.outside_lens > 0, "{report:?}");
    assert_eq!(report.estimator_skipped, report.outside_lens);
}

/// A parameter file with relative topic names (`image_topic: camera/image_raw`, as launch
/// files write them) replays as the node in `/` would run: the names resolve to the
/// recording's absolute topics, and the outputs are written under absolute names. Before,
/// they were compared as given: no image was read (`camera/image_raw` is not
/// `/camera/image_raw`).
#[test]
fn relative_topic_names_resolve_in_the_root_namespace() {
    if !common::ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in.mcap");
    common::with_camera_info(&input, Some(40), |_| {});
    let absolute = NodeParams::default();
    let mut relative = absolute.clone();
    for (name, topic) in [
        ("image_topic", &absolute.image_topic),
        ("camera_info_topic", &absolute.camera_info_topic),
        ("pose_topic", &absolute.pose_topic),
        ("ellipse_topic", &absolute.ellipse_topic),
        ("ellipsoid_topic", &absolute.ellipsoid_topic),
    ] {
        let value = gaussloc::params::ParamValue::String(topic.trim_start_matches('/').into());
        relative.set(name, &value).unwrap();
    }
    assert_eq!(relative.image_topic, "camera/image_raw");
    let (reference, _) = estimates_of(&input, &absolute, &dir.path().join("a.mcap"));
    assert!(reference.len() >= 2, "{}", reference.len());
    let (report, estimates) = replay_estimates(&input, &relative, &dir.path().join("b.mcap"));
    assert_eq!(report.frames, 40);
    assert!(estimates == reference);
    let topics: Vec<String> = RecordingReader::open(dir.path().join("b.mcap"))
        .unwrap()
        .map(|m| m.unwrap().topic)
        .collect();
    assert!(topics.iter().all(|t| t.starts_with('/')), "{topics:?}");
    assert!(topics.iter().any(|t| t == "/gaussloc/ellipse"));
}

/// An image or a pose stamped before the epoch (a negative `sec`, which rclcpp refuses too) is
/// left out of the estimate, said by topic and stamp; the image's ellipse is still written,
/// with its stamp. Before, such a stamp was taken as 0: time starting over, which emptied the
/// estimator's window.
#[test]
fn replay_leaves_stamps_before_the_epoch_out_of_the_estimate() {
    if !common::ort_available() {
        return;
    }
    use gaussloc::msgs::{GaussianEllipse, Image, PoseStamped, Time};
    use gaussloc::recording::RecordingWriter;
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("negative.mcap");
    let source = Path::new(env!("CARGO_MANIFEST_DIR")).join("recordings/tumbling.mcap");
    let before_epoch = Time::new(-1, 250_000_000);
    let mut w = RecordingWriter::create(&input).unwrap();
    let mut copier = common::Copier::default();
    let (mut images, mut poses) = (0, 0);
    for m in RecordingReader::open(&source).unwrap() {
        let m = m.unwrap();
        match m.topic.as_str() {
            "/camera/image_raw" => {
                images += 1;
                if images > 30 {
                    break;
                }
                if images == 12 {
                    let mut img: Image = m.decode().unwrap();
                    img.header.stamp = before_epoch;
                    let t = copier.topic(&mut w, &m);
                    w.write(&t, m.log_time, m.publish_time, &img).unwrap();
                    continue;
                }
            }
            "/camera/pose" => {
                poses += 1;
                if poses == 20 {
                    let mut p: PoseStamped = m.decode().unwrap();
                    p.header.stamp = before_epoch;
                    let t = copier.topic(&mut w, &m);
                    w.write(&t, m.log_time, m.publish_time, &p).unwrap();
                    continue;
                }
            }
            _ => {}
        }
        copier.copy(&mut w, &m);
    }
    w.finish().unwrap();
    let mut params = NodeParams::default();
    params.ellipsoid.min_interval_ns = 0;
    params.ellipsoid.options.min_baseline_deg = 0.0;
    let out = dir.path().join("out.mcap");
    let (report, estimates) = replay_estimates(&input, &params, &out);
    assert_eq!(report.written, 30);
    assert!(report.time_jumps.is_empty(), "{:?}", report.time_jumps);
    let refused: Vec<&str> = (report.estimator_input_failures.iter())
        .map(|(_, e)| e.as_str())
        .collect();
    assert_eq!(refused.len(), 2, "{refused:?}");
    for topic in ["/camera/image_raw", "/camera/pose"] {
        assert!(
            refused.iter().any(|e| e.starts_with(&format!("{topic}: "))
                && e.contains("stamp -1 s + 250000000 ns is before the epoch")),
            "{topic}: {refused:?}"
        );
    }
    assert!(!estimates.is_empty());
    let written: Vec<Time> = RecordingReader::open(&out)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.topic == "/gaussloc/ellipse")
        .map(|m| m.decode::<GaussianEllipse>().unwrap().header.stamp)
        .collect();
    assert_eq!(written.len(), 30);
    assert_eq!(written[11], before_epoch);
}
