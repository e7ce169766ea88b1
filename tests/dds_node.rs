//! The node over DDS: a publisher streams images to the `gaussloc node` binary, a subscriber
//! receives ellipses whose stamps are the images' and whose values equal the replay's.
//!
//! DDS traffic must stay inside a private network namespace, so this test is ignored by default
//! and also refuses to run without `GAUSSLOC_DDS_TESTS=1`. Run it with `scripts/test-dds.sh`:
//! `unshare -n` + loopback with multicast, a private domain id, loopback-only participants.

mod common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{ellipse_image, model_path, ort_available};
use gaussloc::msgs::{CameraInfo, EllipsoidEstimate, GaussianEllipse, Image, PoseStamped, encode};
use gaussloc::node::{DdsEnv, context, qos_profile};
use gaussloc::qos::QosSpec;
use gaussloc::recording::{RecordingReader, RecordingWriter};
use gaussloc::replay::{ReplayConfig, replay};
use ros2_client::parameters::{Parameter, ParameterValue, raw};
use ros2_client::rcl_interfaces::{
    ListParametersRequest, ListParametersResponse, SetParametersRequest, SetParametersResponse,
};
use ros2_client::{MessageTypeName, Name, NodeName, NodeOptions, ServiceMapping, ServiceTypeName};

const DOMAIN: u16 = 87;
const FRAMES: u32 = 4;

/// The replay's ellipses for `frames` (same model, one thread).
fn replay_ellipses(frames: &[Image]) -> Vec<GaussianEllipse> {
    let dir = tempfile::tempdir().unwrap();
    let (input, output) = (dir.path().join("in.mcap"), dir.path().join("out.mcap"));
    let mut w = RecordingWriter::create(&input).unwrap();
    let t = w
        .add_topic::<Image>("/camera/image_raw", &QosSpec::sensor_data())
        .unwrap();
    for (i, f) in frames.iter().enumerate() {
        w.write(&t, i as u64 + 1, i as u64 + 1, f).unwrap();
    }
    w.finish().unwrap();
    let mut p = common::pipeline("gray_letterbox.onnx", 1);
    replay(&input, &output, &mut p, &ReplayConfig::default(), |_| {}).unwrap();
    RecordingReader::open(&output)
        .unwrap()
        .map(|m| m.unwrap().decode::<GaussianEllipse>().unwrap())
        .collect()
}

struct Child(std::process::Child);

impl Drop for Child {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
#[ignore = "needs a private network namespace: run scripts/test-dds.sh"]
fn node_publishes_the_replays_ellipses() {
    if std::env::var("GAUSSLOC_DDS_TESTS").as_deref() != Ok("1") {
        eprintln!(
            "SKIPPED: set GAUSSLOC_DDS_TESTS=1 inside a private network namespace (scripts/test-dds.sh)"
        );
        return;
    }
    if !ort_available() {
        return;
    }
    let frames: Vec<Image> = (0..FRAMES)
        .map(|i| {
            ellipse_image(
                i,
                320,
                200,
                (80.0 + 40.0 * i as f64, 60.0 + 25.0 * i as f64),
            )
        })
        .collect();
    let expected = replay_ellipses(&frames);
    assert_eq!(expected.len(), FRAMES as usize);

    let child = Command::new(env!("CARGO_BIN_EXE_gaussloc"))
        .args(["node", "--ros-args", "-p"])
        .arg(format!(
            "model_path:={}",
            model_path("gray_letterbox.onnx").display()
        ))
        .args([
            "-p",
            "threads:=1",
            "-p",
            "image_qos.reliability:=reliable",
            "-p",
            "image_qos.depth:=10",
        ])
        .args(["-r", "__node:=gaussloc_dds_test"])
        .env("ROS_DOMAIN_ID", DOMAIN.to_string())
        .env("ROS_LOCALHOST_ONLY", "1")
        .env("RUST_LOG", "info,rustdds=warn")
        .stdout(Stdio::inherit())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start gaussloc node");
    let mut child = Child(child);

    let ctx = context(&DdsEnv {
        domain_id: DOMAIN,
        localhost_only: true,
    })
    .unwrap();
    let mut node = ctx
        .new_node(
            NodeName::new("/", "dds_test_peer").unwrap(),
            NodeOptions::new().enable_rosout(false),
        )
        .unwrap();
    let reliable = qos_profile(&QosSpec::reliable(10));
    let image_topic = node
        .create_topic(
            &Name::parse("/camera/image_raw").unwrap(),
            MessageTypeName::new("sensor_msgs", "Image"),
            &reliable,
        )
        .unwrap();
    let ellipse_topic = node
        .create_topic(
            &Name::parse("/gaussloc/ellipse").unwrap(),
            MessageTypeName::new("gaussloc_msgs", "GaussianEllipse"),
            &reliable,
        )
        .unwrap();
    let image_pub = node
        .create_publisher::<Image>(&image_topic, Some(reliable.clone()))
        .unwrap();
    let ellipse_sub = node
        .create_subscription::<GaussianEllipse>(&ellipse_topic, Some(reliable.clone()))
        .unwrap();
    let spinner = node.spinner().unwrap();
    let spin = std::thread::spawn(move || {
        let _ = smol::block_on(spinner.spin());
    });

    // Discovery: wait until the node subscribes to the images.
    let t0 = Instant::now();
    while node.subscription_count("/camera/image_raw") == 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the node never subscribed"
        );
        assert!(child.0.try_wait().unwrap().is_none(), "the node exited");
        std::thread::sleep(Duration::from_millis(50));
    }

    // One frame at a time (the node keeps only the newest), re-sent until its ellipse arrives.
    let mut received = Vec::new();
    for (i, frame) in frames.iter().enumerate() {
        let t0 = Instant::now();
        let mut last_send = None::<Instant>;
        let got = loop {
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "no ellipse for frame {i}"
            );
            if last_send.is_none_or(|t| t.elapsed() > Duration::from_secs(1)) {
                let _ = image_pub.publish(frame.clone());
                last_send = Some(Instant::now());
            }
            match ellipse_sub.take() {
                Ok(Some((e, _))) if e.header == frame.header => break e,
                Ok(Some(_)) => {} // an earlier frame's repeat
                _ => std::thread::sleep(Duration::from_millis(10)),
            }
        };
        received.push(got);
    }
    for (got, want) in received.iter().zip(&expected) {
        assert_eq!(got.header.stamp, want.header.stamp);
        assert_eq!(encode(got), encode(want), "DDS and replay differ");
    }

    // The debug image is published once someone subscribes to it.
    let debug_topic = node
        .create_topic(
            &Name::parse("/gaussloc/debug_image").unwrap(),
            MessageTypeName::new("sensor_msgs", "Image"),
            &reliable,
        )
        .unwrap();
    let debug_sub = node
        .create_subscription::<Image>(&debug_topic, Some(qos_profile(&QosSpec::reliable(1))))
        .unwrap();
    let t0 = Instant::now();
    let debug = loop {
        assert!(t0.elapsed() < Duration::from_secs(30), "no debug image");
        let _ = image_pub.publish(frames[0].clone());
        std::thread::sleep(Duration::from_millis(300));
        // Skip debug images of re-sent earlier frames still queued at the node.
        if let Ok(Some((img, _))) = debug_sub.take()
            && img.header == frames[0].header
        {
            break img;
        }
    };
    assert_eq!(debug.header, frames[0].header);
    assert_eq!(
        (debug.width, debug.height, debug.encoding.as_str()),
        (320, 200, "rgb8")
    );
    assert!(debug.is_consistent());

    // The parameters are declared: `ros2 param list` (rcl_interfaces/ListParameters) sees them.
    let svc_qos = qos_profile(&QosSpec::reliable(1));
    let client = node
        .create_client::<ListParametersRequest, ListParametersResponse>(
            ServiceMapping::Enhanced,
            &Name::new("/gaussloc_dds_test", "list_parameters").unwrap(),
            &ServiceTypeName::new("rcl_interfaces", "ListParameters"),
            svc_qos.clone(),
            svc_qos,
        )
        .unwrap();
    let names = smol::block_on(smol::future::or(
        async {
            smol::Timer::after(Duration::from_secs(60)).await;
            panic!("no answer from the node's list_parameters service");
        },
        async {
            client.wait_for_service(&node).await;
            let id = client
                .async_send_request(ListParametersRequest {
                    depth: 0,
                    prefixes: vec![],
                })
                .await
                .unwrap();
            client
                .async_receive_response(id)
                .await
                .unwrap()
                .result
                .names
        },
    ));
    for want in [
        "model_path",
        "image_topic",
        "threads",
        "image_qos.reliability",
        "ellipse_qos.depth",
    ] {
        assert!(names.iter().any(|n| n == want), "{want} not in {names:?}");
    }

    // `ros2 param set` (rcl_interfaces/SetParameters): a run-time parameter is applied from the
    // next frame; a start-up one and an invalid value are refused with a reason.
    let svc_qos = qos_profile(&QosSpec::reliable(1));
    let setter = node
        .create_client::<SetParametersRequest, SetParametersResponse>(
            ServiceMapping::Enhanced,
            &Name::new("/gaussloc_dds_test", "set_parameters").unwrap(),
            &ServiceTypeName::new("rcl_interfaces", "SetParameters"),
            svc_qos.clone(),
            svc_qos,
        )
        .unwrap();
    let param = |name: &str, value: ParameterValue| -> raw::Parameter {
        Parameter {
            name: name.into(),
            value,
        }
        .into()
    };
    let results = smol::block_on(smol::future::or(
        async {
            smol::Timer::after(Duration::from_secs(60)).await;
            panic!("no answer from the node's set_parameters service");
        },
        async {
            setter.wait_for_service(&node).await;
            let id = setter
                .async_send_request(SetParametersRequest {
                    parameter: vec![
                        param("confidence", ParameterValue::Boolean(false)),
                        param("threads", ParameterValue::Integer(3)),
                        param("ellipsoid.rate", ParameterValue::Double(-1.0)),
                    ],
                })
                .await
                .unwrap();
            setter.async_receive_response(id).await.unwrap().results
        },
    ));
    assert_eq!(results.len(), 3);
    assert!(results[0].successful, "confidence: {}", results[0].reason);
    assert!(!results[1].successful);
    assert!(
        results[1].reason.contains("start-up only"),
        "{}",
        results[1].reason
    );
    assert!(!results[2].successful);
    assert!(
        results[2].reason.contains("ellipsoid.rate"),
        "{}",
        results[2].reason
    );
    // The next ellipse has no confidence (NaN), the values are otherwise the same.
    let t0 = Instant::now();
    let after = loop {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "no ellipse after the parameter change"
        );
        let _ = image_pub.publish(frames[1].clone());
        std::thread::sleep(Duration::from_millis(300));
        let mut newest = None;
        while let Ok(Some((e, _))) = ellipse_sub.take() {
            newest = Some(e);
        }
        if let Some(e) = newest
            && e.header == frames[1].header
            && e.confidence.is_nan()
        {
            break e;
        }
    };
    assert_eq!(after.mean, expected[1].mean);
    assert!(expected[1].confidence.is_finite());

    // Clean shutdown on SIGINT.
    let status = Command::new("kill")
        .args(["-INT", &child.0.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let t0 = Instant::now();
    let exit = loop {
        if let Some(s) = child.0.try_wait().unwrap() {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(15),
            "the node did not stop on SIGINT"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(exit.success(), "node exit status {exit}");
    node.stop_spinner();
    let _ = spin.join();
}

/// The first `images` images of a recording with its camera info and poses, in recorded order.
fn recording_prefix(
    path: &std::path::Path,
    images: usize,
) -> Vec<gaussloc::recording::RecordedMessage> {
    let mut out = Vec::new();
    let mut seen = 0;
    for m in RecordingReader::open(path).unwrap() {
        let m = m.unwrap();
        match m.topic.as_str() {
            "/camera/image_raw" if seen == images => break,
            "/camera/image_raw" => seen += 1,
            "/camera/camera_info" | "/camera/pose" => {}
            _ => continue,
        }
        out.push(m);
    }
    out
}

/// Issue 6: the node pairs its ellipses with the poses it receives and publishes the same
/// `EllipsoidEstimate`s, at the same stamps, as the replay of the same messages.
#[test]
#[ignore = "needs a private network namespace: run scripts/test-dds.sh"]
fn node_publishes_the_replays_ellipsoid_estimates() {
    if std::env::var("GAUSSLOC_DDS_TESTS").as_deref() != Ok("1") {
        eprintln!(
            "SKIPPED: set GAUSSLOC_DDS_TESTS=1 inside a private network namespace (scripts/test-dds.sh)"
        );
        return;
    }
    if !ort_available() {
        return;
    }
    const DOMAIN: u16 = 88;
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let model = root.join("models/gaussloc.onnx");
    // 24 frames (12 s) of the tumbling target: enough change of viewing direction for a few
    // estimates with the bundled model.
    let messages = recording_prefix(&root.join("recordings/tumbling.mcap"), 24);

    // The replay of exactly these messages.
    let dir = tempfile::tempdir().unwrap();
    let (input, output) = (dir.path().join("in.mcap"), dir.path().join("out.mcap"));
    let mut w = RecordingWriter::create(&input).unwrap();
    let (ti, tc, tp) = (
        w.add_topic::<Image>("/camera/image_raw", &QosSpec::sensor_data())
            .unwrap(),
        w.add_topic::<CameraInfo>("/camera/camera_info", &QosSpec::reliable(10))
            .unwrap(),
        w.add_topic::<PoseStamped>("/camera/pose", &QosSpec::reliable(10))
            .unwrap(),
    );
    for m in &messages {
        match m.topic.as_str() {
            "/camera/image_raw" => w.write(
                &ti,
                m.log_time,
                m.publish_time,
                &m.decode::<Image>().unwrap(),
            ),
            "/camera/camera_info" => w.write(
                &tc,
                m.log_time,
                m.publish_time,
                &m.decode::<CameraInfo>().unwrap(),
            ),
            _ => w.write(
                &tp,
                m.log_time,
                m.publish_time,
                &m.decode::<PoseStamped>().unwrap(),
            ),
        }
        .unwrap();
    }
    w.finish().unwrap();
    let mut p = gaussloc::pipeline::Pipeline::new(
        gaussloc::inference::Model::load(
            &model,
            &gaussloc::inference::InferenceOptions {
                threads: 1,
                ..Default::default()
            },
        )
        .unwrap(),
        gaussloc::pipeline::PipelineOptions::default(),
    );
    let report = replay(&input, &output, &mut p, &ReplayConfig::default(), |_| {}).unwrap();
    let expected: Vec<EllipsoidEstimate> = RecordingReader::open(&output)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.topic == "/gaussloc/ellipsoid")
        .map(|m| m.decode::<EllipsoidEstimate>().unwrap())
        .collect();
    assert!(
        expected.len() >= 3,
        "the replay made {} estimates ({:?})",
        expected.len(),
        report.ellipsoid_failures
    );

    let child = Command::new(env!("CARGO_BIN_EXE_gaussloc"))
        .args(["node", "--ros-args", "-p"])
        .arg(format!("model_path:={}", model.display()))
        .args([
            "-p",
            "threads:=1",
            "-p",
            "image_qos.reliability:=reliable",
            "-p",
            "image_qos.depth:=10",
        ])
        .args([
            "-p",
            "camera_info_qos.reliability:=reliable",
            "-p",
            "camera_info_qos.depth:=10",
        ])
        .args(["-p", "ellipse_qos.depth:=100"])
        .args(["-r", "__node:=gaussloc_dds_ellipsoid_test"])
        .env("ROS_DOMAIN_ID", DOMAIN.to_string())
        .env("ROS_LOCALHOST_ONLY", "1")
        .env("RUST_LOG", "info,rustdds=warn")
        .stdout(Stdio::inherit())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start gaussloc node");
    let mut child = Child(child);

    let ctx = context(&DdsEnv {
        domain_id: DOMAIN,
        localhost_only: true,
    })
    .unwrap();
    let mut node = ctx
        .new_node(
            NodeName::new("/", "dds_ellipsoid_peer").unwrap(),
            NodeOptions::new().enable_rosout(false),
        )
        .unwrap();
    let reliable = qos_profile(&QosSpec::reliable(10));
    let deep = qos_profile(&QosSpec::reliable(100));
    let topic = |node: &mut ros2_client::Node, name: &str, pkg: &str, ty: &str| {
        node.create_topic(
            &Name::parse(name).unwrap(),
            MessageTypeName::new(pkg, ty),
            &reliable,
        )
        .unwrap()
    };
    let (t_img, t_info, t_pose, t_ell, t_est) = (
        topic(&mut node, "/camera/image_raw", "sensor_msgs", "Image"),
        topic(
            &mut node,
            "/camera/camera_info",
            "sensor_msgs",
            "CameraInfo",
        ),
        topic(&mut node, "/camera/pose", "geometry_msgs", "PoseStamped"),
        topic(
            &mut node,
            "/gaussloc/ellipse",
            "gaussloc_msgs",
            "GaussianEllipse",
        ),
        topic(
            &mut node,
            "/gaussloc/ellipsoid",
            "gaussloc_msgs",
            "EllipsoidEstimate",
        ),
    );
    let image_pub = node
        .create_publisher::<Image>(&t_img, Some(reliable.clone()))
        .unwrap();
    let info_pub = node
        .create_publisher::<CameraInfo>(&t_info, Some(reliable.clone()))
        .unwrap();
    let pose_pub = node
        .create_publisher::<PoseStamped>(&t_pose, Some(reliable.clone()))
        .unwrap();
    let ellipse_sub = node
        .create_subscription::<GaussianEllipse>(&t_ell, Some(deep.clone()))
        .unwrap();
    let estimate_sub = node
        .create_subscription::<EllipsoidEstimate>(&t_est, Some(deep))
        .unwrap();
    let spinner = node.spinner().unwrap();
    let spin = std::thread::spawn(move || {
        let _ = smol::block_on(spinner.spin());
    });
    let t0 = Instant::now();
    while ["/camera/image_raw", "/camera/pose", "/camera/camera_info"]
        .iter()
        .any(|t| node.subscription_count(t) == 0)
    {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the node never subscribed"
        );
        assert!(child.0.try_wait().unwrap().is_none(), "the node exited");
        std::thread::sleep(Duration::from_millis(50));
    }

    // The recorded messages in their order; each image waits for its ellipse, so the node's
    // estimator sees what the replay's saw.
    let mut estimates = Vec::new();
    let drain = |estimates: &mut Vec<EllipsoidEstimate>| {
        while let Ok(Some((e, _))) = estimate_sub.take() {
            estimates.push(e);
        }
    };
    for m in &messages {
        match m.topic.as_str() {
            "/camera/camera_info" => info_pub.publish(m.decode::<CameraInfo>().unwrap()).unwrap(),
            "/camera/pose" => pose_pub
                .publish(m.decode::<PoseStamped>().unwrap())
                .unwrap(),
            _ => {
                // Let the node take the pose and camera info first.
                std::thread::sleep(Duration::from_millis(100));
                let frame = m.decode::<Image>().unwrap();
                let t0 = Instant::now();
                let mut last_send = None::<Instant>;
                loop {
                    assert!(
                        t0.elapsed() < Duration::from_secs(30),
                        "no ellipse for {:?}",
                        frame.header.stamp
                    );
                    if last_send.is_none_or(|t| t.elapsed() > Duration::from_secs(2)) {
                        let _ = image_pub.publish(frame.clone());
                        last_send = Some(Instant::now());
                    }
                    match ellipse_sub.take() {
                        Ok(Some((e, _))) if e.header == frame.header => break,
                        Ok(Some(_)) => {}
                        _ => std::thread::sleep(Duration::from_millis(5)),
                    }
                }
            }
        }
        drain(&mut estimates);
    }
    let t0 = Instant::now();
    while estimates.len() < expected.len() && t0.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(50));
        drain(&mut estimates);
    }
    assert_eq!(
        estimates.iter().map(|e| e.header.stamp).collect::<Vec<_>>(),
        expected.iter().map(|e| e.header.stamp).collect::<Vec<_>>(),
        "estimate stamps differ from the replay's"
    );
    for (got, want) in estimates.iter().zip(&expected) {
        assert_eq!(got.header.frame_id, "target");
        assert_eq!(
            encode(got),
            encode(want),
            "DDS and replay estimates differ at {:?}",
            got.header.stamp
        );
    }
    drop(child);
    node.stop_spinner();
    let _ = spin.join();
}
