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
use gaussloc::msgs::{GaussianEllipse, Image, encode};
use gaussloc::node::{DdsEnv, context, qos_profile};
use gaussloc::qos::QosSpec;
use gaussloc::recording::{RecordingReader, RecordingWriter};
use gaussloc::replay::{ReplayConfig, replay};
use ros2_client::rcl_interfaces::{ListParametersRequest, ListParametersResponse};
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
        if let Ok(Some((img, _))) = debug_sub.take() {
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
            smol::Timer::after(Duration::from_secs(30)).await;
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
