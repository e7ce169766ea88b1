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
use gaussloc::msgs::{
    BondStatus, CameraInfo, ChangeStateRequest, ChangeStateResponse, Detection2DArray,
    DiagnosticArray, DiagnosticStatus, EllipsoidEstimate, EmptyRequest, GaussianEllipse,
    GetAvailableStatesResponse, GetAvailableTransitionsResponse, GetStateResponse, Image,
    ImageMarker, PoseStamped, PoseWithCovarianceStamped, RosMessage, SetBoolRequest,
    SetBoolResponse, Transition, TransitionEvent, TriggerRequest, TriggerResponse, encode,
};
use gaussloc::node::{DdsEnv, context, qos_profile};
use gaussloc::qos::{Durability, QosSpec};
use gaussloc::recording::{RecordingReader, RecordingWriter};
use gaussloc::replay::{ReplayConfig, replay};
use ros2_client::parameters::{Parameter, ParameterValue, raw};
use ros2_client::rcl_interfaces::{
    DescribeParametersRequest, DescribeParametersResponse, GetParametersRequest,
    GetParametersResponse, ListParametersRequest, ListParametersResponse,
    SetParametersAtomicallyResponse, SetParametersRequest, SetParametersResponse,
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
    messages_on(&output, "/gaussloc/ellipse")
}

struct Child(std::process::Child);

impl Drop for Child {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Whether DDS may be used (the private-namespace guard, `GAUSSLOC_DDS_TESTS=1`) and ONNX
/// Runtime is installed; says why not.
fn dds_allowed() -> bool {
    if std::env::var("GAUSSLOC_DDS_TESTS").as_deref() != Ok("1") {
        eprintln!(
            "SKIPPED: set GAUSSLOC_DDS_TESTS=1 inside a private network namespace (scripts/test-dds.sh)"
        );
        return false;
    }
    ort_available()
}

/// `gaussloc node` on `domain`, loopback only, with one ONNX Runtime thread, reliable image QoS
/// (the tests re-send a frame until its ellipse arrives), the given node name, and `extra`
/// `--ros-args`. Killed when dropped.
fn start_node(domain: u16, node_name: &str, model: &std::path::Path, extra: &[&str]) -> Child {
    let child = Command::new(env!("CARGO_BIN_EXE_gaussloc"))
        .args(["node", "--ros-args", "-p"])
        .arg(format!("model_path:={}", model.display()))
        .args(["-p", "threads:=1"])
        .args([
            "-p",
            "image_qos.reliability:=reliable",
            "-p",
            "image_qos.depth:=10",
        ])
        .args(extra)
        .args(["-r", &format!("__node:={node_name}")])
        .env("ROS_DOMAIN_ID", domain.to_string())
        .env("ROS_LOCALHOST_ONLY", "1")
        .env("RUST_LOG", "info,rustdds=warn")
        .stdout(Stdio::inherit())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start gaussloc node");
    Child(child)
}

/// Waits (≤ 30 s) for the node to exit; its status. `when` says what should have ended it.
fn wait_for_exit(child: &mut Child, when: &str) -> std::process::ExitStatus {
    let t0 = Instant::now();
    loop {
        if let Some(status) = child.0.try_wait().unwrap() {
            break status;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "the node did not exit {when}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The test's own ros2-client node (loopback only), spinning on a thread until dropped.
struct Peer {
    node: ros2_client::Node,
    spin: Option<std::thread::JoinHandle<()>>,
    /// The service clients made so far, by `node/service`: each is kept and used again, since
    /// every new client is another discovery round that can be slow on a loaded machine.
    clients: std::collections::HashMap<String, Box<dyn std::any::Any>>,
}

impl Peer {
    /// A publisher on `name` of `M`'s ROS type (named by the message struct, as the node
    /// names it).
    fn publisher<M: RosMessage + serde::Serialize>(
        &mut self,
        name: &str,
        qos: ros2_client::QosProfile,
    ) -> ros2_client::Publisher<M> {
        let t = self.typed_topic::<M>(name);
        self.node.create_publisher(&t, Some(qos)).unwrap()
    }

    /// A subscription to `name` of `M`'s ROS type.
    fn subscription<M: RosMessage + 'static>(
        &mut self,
        name: &str,
        qos: ros2_client::QosProfile,
    ) -> ros2_client::Subscription<M> {
        let t = self.typed_topic::<M>(name);
        self.node.create_subscription(&t, Some(qos)).unwrap()
    }

    fn typed_topic<M: RosMessage>(&mut self, name: &str) -> ros2_client::dds::rustdds::Topic {
        let (package, rest) = M::TYPE_NAME.split_once('/').unwrap();
        self.topic(name, package, rest.rsplit('/').next().unwrap())
    }

    fn new(domain: u16, name: &str) -> Self {
        let ctx = context(&DdsEnv {
            domain_id: domain,
            localhost_only: true,
        })
        .unwrap();
        let mut node = ctx
            .new_node(
                NodeName::new("/", name).unwrap(),
                NodeOptions::new().enable_rosout(false),
            )
            .unwrap();
        let spinner = node.spinner().unwrap();
        let spin = std::thread::spawn(move || {
            let _ = smol::block_on(spinner.spin());
        });
        Self {
            node,
            spin: Some(spin),
            clients: Default::default(),
        }
    }

    /// A topic (reliable QoS as its default).
    fn topic(
        &mut self,
        name: &str,
        package: &str,
        type_name: &str,
    ) -> ros2_client::dds::rustdds::Topic {
        self.node
            .create_topic(
                &Name::parse(name).unwrap(),
                MessageTypeName::new(package, type_name),
                &qos_profile(&QosSpec::reliable(10)),
            )
            .unwrap()
    }

    /// A reliable publisher on `/camera/image_raw` and a reliable subscription to
    /// `/gaussloc/ellipse` (the node's defaults).
    fn camera_and_ellipses(
        &mut self,
    ) -> (
        ros2_client::Publisher<Image>,
        ros2_client::Subscription<GaussianEllipse>,
    ) {
        let reliable = qos_profile(&QosSpec::reliable(10));
        (
            self.publisher::<Image>("/camera/image_raw", reliable.clone()),
            self.subscription::<GaussianEllipse>("/gaussloc/ellipse", reliable),
        )
    }

    /// Waits (≤ 60 s) until the node under test subscribes to each of `topics`.
    fn wait_for_subscriptions(&self, child: &mut Child, topics: &[&str]) {
        let t0 = Instant::now();
        while topics.iter().any(|t| self.node.subscription_count(t) == 0) {
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "the node never subscribed"
            );
            assert!(child.0.try_wait().unwrap().is_none(), "the node exited");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Makes the client of a service of the node under test (`NODE/SERVICE`, type
    /// `package/srv/Type`) unless it exists; its key in `clients`. Made well before its first
    /// call, a client has matched the node's reply writer by then, so the first answer is not
    /// lost: which matters for a call that must not be made twice (a reset).
    fn prepare_client<Req, Resp>(
        &mut self,
        node: &str,
        service: &str,
        (package, type_name): (&str, &str),
    ) -> String
    where
        Req: ros2_client::Message + Clone + 'static,
        Resp: ros2_client::Message + 'static,
    {
        let key = format!("{node}/{service}");
        if !self.clients.contains_key(&key) {
            let qos = qos_profile(&QosSpec::reliable(1));
            let client = self
                .node
                .create_client::<Req, Resp>(
                    ServiceMapping::Enhanced,
                    &Name::new(node, service).unwrap(),
                    &ServiceTypeName::new(package, type_name),
                    qos.clone(),
                    qos,
                )
                .unwrap();
            self.clients.insert(key.clone(), Box::new(client));
        }
        key
    }

    /// Calls a service of the node under test (`NODE/SERVICE`, type `package/srv/Type`), failing
    /// after 90 s. The request is sent again every 5 s until an answer comes: right after
    /// discovery a request can reach the node before its reply writer has matched this
    /// client's reply reader, and that answer is lost (seen once on a loaded machine).
    fn call<Req, Resp>(
        &mut self,
        node: &str,
        service: &str,
        (package, type_name): (&str, &str),
        request: Req,
    ) -> Resp
    where
        Req: ros2_client::Message + Clone + 'static,
        Resp: ros2_client::Message + 'static,
    {
        let key = self.prepare_client::<Req, Resp>(node, service, (package, type_name));
        let client = self.clients[&key]
            .downcast_ref::<ros2_client::Client<Req, Resp>>()
            .expect("one request type per service");
        let peer = &self.node;
        smol::block_on(smol::future::or(
            async {
                smol::Timer::after(Duration::from_secs(90)).await;
                panic!("no answer from the node's {service} service");
            },
            async {
                client.wait_for_service(peer).await;
                loop {
                    let id = client.async_send_request(request.clone()).await.unwrap();
                    let answer = smol::future::or(
                        async { Some(client.async_receive_response(id).await.unwrap()) },
                        async {
                            smol::Timer::after(Duration::from_secs(5)).await;
                            None
                        },
                    )
                    .await;
                    if let Some(answer) = answer {
                        break answer;
                    }
                }
            },
        ))
    }

    /// `ros2 param set` (rcl_interfaces/SetParameters) on `node`: one result per parameter.
    fn set_parameters(
        &mut self,
        node: &str,
        parameter: Vec<raw::Parameter>,
    ) -> Vec<raw::SetParametersResult> {
        self.call::<_, SetParametersResponse>(
            node,
            "set_parameters",
            ("rcl_interfaces", "SetParameters"),
            SetParametersRequest { parameter },
        )
        .results
    }
}

/// A parameter of a `set_parameters` request.
fn param(name: &str, value: ParameterValue) -> raw::Parameter {
    Parameter {
        name: name.into(),
        value,
    }
    .into()
}

impl Drop for Peer {
    fn drop(&mut self) {
        self.node.stop_spinner();
        if let Some(spin) = self.spin.take() {
            let _ = spin.join();
        }
    }
}

/// Publishes `frame` (again every `resend`: the node keeps only the newest frame, and
/// discovery may still be settling) until the ellipse with its header arrives (≤ 30 s).
fn ellipse_for(
    image_pub: &ros2_client::Publisher<Image>,
    ellipse_sub: &ros2_client::Subscription<GaussianEllipse>,
    frame: &Image,
    resend: Duration,
) -> GaussianEllipse {
    let t0 = Instant::now();
    let mut last_send = None::<Instant>;
    loop {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "no ellipse for {:?}",
            frame.header.stamp
        );
        if last_send.is_none_or(|t| t.elapsed() > resend) {
            let _ = image_pub.publish(frame.clone());
            last_send = Some(Instant::now());
        }
        match ellipse_sub.take() {
            Ok(Some((e, _))) if e.header == frame.header => break e,
            Ok(Some(_)) => {} // an earlier frame's repeat
            _ => std::thread::sleep(Duration::from_millis(5)),
        }
    }
}

/// Waits (≤ 30 s) for a `/diagnostics` report whose status `name` satisfies `want`; returns
/// that status.
fn diagnostics_until(
    sub: &ros2_client::Subscription<DiagnosticArray>,
    name: &str,
    what: &str,
    want: impl Fn(&DiagnosticStatus) -> bool,
) -> DiagnosticStatus {
    diagnostics_resending(sub, name, what, want, || {})
}

/// As [`diagnostics_until`], calling `resend` (which publishes the input the report is about)
/// at once and every 300 ms meanwhile.
fn diagnostics_resending(
    sub: &ros2_client::Subscription<DiagnosticArray>,
    name: &str,
    what: &str,
    want: impl Fn(&DiagnosticStatus) -> bool,
    mut resend: impl FnMut(),
) -> DiagnosticStatus {
    let t0 = Instant::now();
    let mut last = None;
    let mut sent: Option<Instant> = None;
    loop {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "no diagnostics report with {what}; last {name}: {last:?}"
        );
        if sent.is_none_or(|t| t.elapsed() >= Duration::from_millis(300)) {
            resend();
            sent = Some(Instant::now());
        }
        match sub.take() {
            Ok(Some((report, _))) => {
                if let Some(s) = report.status.into_iter().find(|s| s.name == name) {
                    if want(&s) {
                        break s;
                    }
                    last = Some(s);
                }
            }
            _ => std::thread::sleep(Duration::from_millis(20)),
        }
    }
}

/// Waits (≤ 60 s) until `matched` (the test's own writers and readers each report a matched
/// endpoint of the node). The node's subscriptions show in discovery a moment before this
/// side's writers have added their readers, and a message sent once in that gap is lost to a
/// volatile reader: what the node's estimator is given must all arrive.
fn wait_until_matched(child: &mut Child, matched: impl Fn() -> bool) {
    let t0 = Instant::now();
    while !matched() {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the node's endpoints never matched this side's"
        );
        assert!(child.0.try_wait().unwrap().is_none(), "the node exited");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A numeric value of a diagnostics status.
fn count(status: &DiagnosticStatus, key: &str) -> u64 {
    status
        .value(key)
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{key} missing or not a count in {status:?}"))
}

#[test]
#[ignore = "needs a private network namespace: run scripts/test-dds.sh"]
fn node_publishes_the_replays_ellipses() {
    if !dds_allowed() {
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

    let model = model_path("gray_letterbox.onnx");
    // The image and ellipse topics by relative names: in `/` they are the absolute ones the
    // peer uses (ros2-client alone named them `rt//camera/image_raw`, no peer's topic).
    let mut child = start_node(
        DOMAIN,
        "gaussloc_dds_test",
        &model,
        &[
            "-p",
            "diagnostics.period:=0.25",
            "-p",
            "image_topic:=camera/image_raw",
            "-p",
            "ellipse_topic:=gaussloc/ellipse",
        ],
    );
    let mut peer = Peer::new(DOMAIN, "dds_test_peer");
    // Health on /diagnostics (diagnostic_msgs/DiagnosticArray): before any image, the pipeline
    // warns that none came and names the topic; the estimator that it has no CameraInfo.
    let diagnostics_sub =
        peer.subscription::<DiagnosticArray>("/diagnostics", qos_profile(&QosSpec::reliable(10)));
    let pipeline_status = "/gaussloc_dds_test: pipeline";
    let waiting = diagnostics_until(&diagnostics_sub, pipeline_status, "a warning", |s| {
        s.level == DiagnosticStatus::WARN
    });
    assert!(
        waiting
            .message
            .contains("no image received on /camera/image_raw"),
        "{}",
        waiting.message
    );
    let ellipsoid = diagnostics_until(
        &diagnostics_sub,
        "/gaussloc_dds_test: ellipsoid",
        "a warning",
        |s| s.level == DiagnosticStatus::WARN,
    );
    assert!(
        ellipsoid.message.contains("no CameraInfo"),
        "{}",
        ellipsoid.message
    );
    let reliable = qos_profile(&QosSpec::reliable(10));
    let (image_pub, ellipse_sub) = peer.camera_and_ellipses();
    let detections_sub =
        peer.subscription::<Detection2DArray>("/gaussloc/detections", reliable.clone());
    peer.wait_for_subscriptions(&mut child, &["/camera/image_raw"]);
    // (A frame is re-sent until its ellipse comes, its detections are not: both readers first.)
    wait_until_matched(&mut child, || {
        image_pub.get_subscription_count(&peer.node) > 0
            && ellipse_sub.get_publisher_count(&peer.node) > 0
            && detections_sub.get_publisher_count(&peer.node) > 0
    });

    // One frame at a time (the node keeps only the newest), re-sent until its ellipse arrives.
    let received: Vec<GaussianEllipse> = frames
        .iter()
        .map(|f| ellipse_for(&image_pub, &ellipse_sub, f, Duration::from_secs(1)))
        .collect();
    for (got, want) in received.iter().zip(&expected) {
        assert_eq!(got.header.stamp, want.header.stamp);
        assert_eq!(encode(got), encode(want), "DDS and replay differ");
    }
    // With each ellipse its detections (vision_msgs), as the replay writes them.
    let mut detections: Vec<Detection2DArray> = Vec::new();
    let t0 = Instant::now();
    while !expected
        .iter()
        .all(|e| detections.iter().any(|d| d.header == e.header))
    {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "detections missing: {} received",
            detections.len()
        );
        match detections_sub.take() {
            Ok(Some((d, _))) => detections.push(d),
            _ => std::thread::sleep(Duration::from_millis(20)),
        }
    }
    for want in &expected {
        let d = detections.iter().find(|d| d.header == want.header).unwrap();
        assert_eq!(
            encode(d),
            // gray_letterbox.onnx has no centre uncertainty: the pose's covariance is Σ.
            encode(&Detection2DArray::from_ellipse(
                want,
                want.covariance,
                "target"
            ))
        );
    }
    // Processing, the pipeline's status is OK, with the counters, the camera's frame id and
    // the model. The reader still holds the reports published while the frames went through
    // (their status is OK from the first frame on), so wait for one that counts them all.
    let ok = diagnostics_until(
        &diagnostics_sub,
        pipeline_status,
        "OK with every frame counted",
        |s| s.level == DiagnosticStatus::OK && count(s, "frames processed") >= u64::from(FRAMES),
    );
    assert_eq!(count(&ok, "frames failed"), 0);
    assert_eq!(ok.hardware_id, frames[0].header.frame_id);
    assert_eq!(
        ok.value("model"),
        Some(model.display().to_string().as_str())
    );
    // This model has no centre uncertainty: the status says what the detections carry.
    assert_eq!(
        ok.value("detections' pose covariance"),
        Some("the spread Σ (the model has no centre uncertainty)")
    );
    assert!(ok.value("inference median (ms)").is_some());
    // A CameraInfo with a lens model the estimator does not support: its status says so, by
    // name (the node logs it once, not at the camera's rate).
    let info_pub = peer.publisher::<CameraInfo>("/camera/camera_info", reliable.clone());
    let camera_320x200 = CameraInfo::pinhole(
        frames[0].header.clone(),
        320,
        200,
        300.0,
        300.0,
        160.0,
        100.0,
    );
    let mut fisheye = camera_320x200.clone();
    fisheye.distortion_model = "equidistant".into();
    fisheye.d = vec![0.1, 0.01, 0.0, 0.0];
    let ellipsoid_status = "/gaussloc_dds_test: ellipsoid";
    let refused = diagnostics_resending(
        &diagnostics_sub,
        ellipsoid_status,
        "the CameraInfo refused",
        |s| s.message.contains("refused"),
        || {
            let _ = info_pub.publish(fisheye.clone());
        },
    );
    assert_eq!(refused.level, DiagnosticStatus::WARN);
    assert!(
        refused.message.contains("equidistant"),
        "{}",
        refused.message
    );
    // A valid CameraInfo that says the camera bins 2×2 (160×100 images) while the images are
    // 320×200: its intrinsics do not apply, so their ellipses are left out of the estimate,
    // and the status says why (before any pose), with the count.
    let mut binned = camera_320x200;
    (binned.binning_x, binned.binning_y) = (2, 2);
    let mismatch = diagnostics_resending(
        &diagnostics_sub,
        ellipsoid_status,
        "the image size mismatch",
        |s| s.message.contains("CameraInfo describes"),
        || {
            let _ = info_pub.publish(binned.clone());
            let _ = image_pub.publish(frames[FRAMES as usize - 1].clone());
        },
    );
    assert_eq!(mismatch.level, DiagnosticStatus::WARN);
    assert!(
        mismatch.message.contains("the images are 320×200")
            && mismatch.message.contains("describes 160×100"),
        "{}",
        mismatch.message
    );
    assert!(
        count(
            &mismatch,
            "ellipses of another image size than the CameraInfo's"
        ) >= 1
    );

    // The debug image and the image marker are published once someone subscribes to them.
    let debug_sub =
        peer.subscription::<Image>("/gaussloc/debug_image", qos_profile(&QosSpec::reliable(1)));
    let image_marker_sub =
        peer.subscription::<ImageMarker>("/gaussloc/image_marker", reliable.clone());
    let t0 = Instant::now();
    let (mut debug, mut image_marker) = (None, None);
    let debug = loop {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "no debug image ({}) or image marker ({})",
            debug.is_some(),
            image_marker.is_some()
        );
        let _ = image_pub.publish(frames[0].clone());
        std::thread::sleep(Duration::from_millis(300));
        // Skip debug outputs of re-sent earlier frames still queued at the node.
        while let Ok(Some((img, _))) = debug_sub.take() {
            if img.header == frames[0].header {
                debug = Some(img);
            }
        }
        while let Ok(Some((m, _))) = image_marker_sub.take() {
            if m.header == frames[0].header {
                image_marker = Some(m);
            }
        }
        if let (Some(img), Some(_)) = (&debug, &image_marker) {
            break img.clone();
        }
    };
    // The marker outlines the frame's ellipse, as the replay writes it.
    assert_eq!(
        encode(&image_marker.unwrap()),
        encode(&gaussloc::debug_image::image_marker(&expected[0]))
    );

    assert_eq!(debug.header, frames[0].header);
    assert_eq!(
        (debug.width, debug.height, debug.encoding.as_str()),
        (320, 200, "rgb8")
    );
    assert!(debug.is_consistent());

    // The parameters are declared: `ros2 param list` (rcl_interfaces/ListParameters) sees them.
    let names = peer
        .call::<_, ListParametersResponse>(
            "/gaussloc_dds_test",
            "list_parameters",
            ("rcl_interfaces", "ListParameters"),
            ListParametersRequest {
                depth: 0,
                prefixes: vec![],
            },
        )
        .result
        .names;
    for want in [
        "model_path",
        "image_topic",
        "threads",
        "image_qos.reliability",
        "ellipse_qos.depth",
    ] {
        assert!(names.iter().any(|n| n == want), "{want} not in {names:?}");
    }
    // `ros2 param describe` (rcl_interfaces/DescribeParameters): each parameter's type,
    // description, constraints, range, and read-only for a start-up one.
    let described = peer
        .call::<_, DescribeParametersResponse>(
            "/gaussloc_dds_test",
            "describe_parameters",
            ("rcl_interfaces", "DescribeParameters"),
            DescribeParametersRequest {
                names: vec![
                    "threads".into(),
                    "ellipsoid.min_confidence".into(),
                    "no_such_parameter".into(),
                ],
            },
        )
        .values;
    assert_eq!(described.len(), 3);
    let (threads, min_confidence, unknown) = (&described[0], &described[1], &described[2]);
    assert_eq!((threads.name.as_str(), threads.r#type), ("threads", 2));
    assert!(
        threads
            .description
            .starts_with("ONNX Runtime intra-op threads")
            && threads.read_only,
        "{threads:?}"
    );
    assert_eq!(
        (
            threads.integer_range[0].from_value,
            threads.integer_range[0].to_value
        ),
        (0, 1024)
    );
    assert_eq!(min_confidence.r#type, 3);
    assert!(!min_confidence.read_only);
    assert_eq!(min_confidence.floating_point_range[0].to_value, 1.0);
    assert_eq!(unknown.r#type, 0);

    // `ros2 param set` (rcl_interfaces/SetParameters): a run-time parameter is applied from the
    // next frame; a start-up one and an invalid value are refused with a reason.
    let results = peer.set_parameters(
        "/gaussloc_dds_test",
        vec![
            param("confidence", ParameterValue::Boolean(false)),
            param("threads", ParameterValue::Integer(3)),
            param("ellipsoid.rate", ParameterValue::Double(-1.0)),
        ],
    );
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

    // `ros2 param set /gaussloc enabled false` pauses the node: images are taken and discarded,
    // nothing is published; set back to true, the next image gets its ellipse again.
    let set_enabled = |peer: &mut Peer, on: bool| {
        let results = peer.set_parameters(
            "/gaussloc_dds_test",
            vec![param("enabled", ParameterValue::Boolean(on))],
        );
        assert!(results[0].successful, "enabled: {}", results[0].reason);
    };
    // Paused through `~/enable` (std_srvs/SetBool), as peer perception nodes offer it; it sets
    // the parameter.
    let reply: SetBoolResponse = peer.call(
        "/gaussloc_dds_test",
        "enable",
        ("std_srvs", "SetBool"),
        SetBoolRequest { data: false },
    );
    assert!(reply.success, "{}", reply.message);
    assert!(reply.message.starts_with("paused"), "{}", reply.message);
    // `ros2 param get /gaussloc_dds_test enabled` agrees.
    let got: GetParametersResponse = peer.call(
        "/gaussloc_dds_test",
        "get_parameters",
        ("rcl_interfaces", "GetParameters"),
        GetParametersRequest {
            names: vec!["enabled".into()],
        },
    );
    assert_eq!(got.values.len(), 1);
    assert_eq!(got.values[0].ptype, 1, "a bool: {:?}", got.values[0]);
    assert!(!got.values[0].boolean_value, "{:?}", got.values[0]);
    // The change applies from the node's next wake-up: give it one (≤ 100 ms), then drain.
    std::thread::sleep(Duration::from_millis(500));
    while let Ok(Some(_)) = ellipse_sub.take() {}
    for _ in 0..8 {
        let _ = image_pub.publish(frames[2].clone());
        std::thread::sleep(Duration::from_millis(250));
    }
    while let Ok(Some((e, _))) = ellipse_sub.take() {
        assert_ne!(
            e.header, frames[2].header,
            "an ellipse was published while paused"
        );
    }
    // The diagnostics keep coming while paused, and say so.
    let paused = diagnostics_until(&diagnostics_sub, pipeline_status, "the pause", |s| {
        s.message.starts_with("paused") && count(s, "frames discarded while paused") > 0
    });
    assert_eq!(paused.level, DiagnosticStatus::OK);
    assert_eq!(paused.value("enabled"), Some("false"));
    set_enabled(&mut peer, true);
    let resumed = ellipse_for(&image_pub, &ellipse_sub, &frames[2], Duration::from_secs(1));
    assert_eq!(resumed.header, frames[2].header);
    assert_eq!(resumed.mean, expected[2].mean);

    // Clean shutdown on SIGINT.
    let status = Command::new("kill")
        .args(["-INT", &child.0.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let exit = wait_for_exit(&mut child, "on SIGINT");
    assert!(exit.success(), "node exit status {exit}");
}

/// A camera that publishes best effort to a node that asks for reliable images, a latched
/// subscriber of a volatile output, and subscribers that ask for a deadline and for manual
/// liveliness the node's publishers do not offer: DDS connects none and says nothing, so the
/// node does, naming the topic, both settings and the parameter (if any), in `/diagnostics`;
/// once the camera's QoS is one the node accepts, images flow.
#[test]
#[ignore = "needs a private network namespace: run scripts/test-dds.sh"]
fn node_names_endpoints_it_cannot_connect_to() {
    if !dds_allowed() {
        return;
    }
    let model = model_path("gray_letterbox.onnx");
    let node = "gaussloc_dds_qos";
    let mut child = start_node(
        DOMAIN,
        node,
        &model,
        &[
            "-p",
            "diagnostics.period:=0.25",
            "-p",
            "image_qos.reliability:=reliable",
            // The camera under another name: the status names the topic as opened, remapped
            // (it named the parameter's, and so missed the graph's explanation).
            "-r",
            "/camera/image_raw:=/cam0/image",
        ],
    );
    let mut peer = Peer::new(DOMAIN, "dds_qos_peer");
    let diagnostics =
        peer.subscription::<DiagnosticArray>("/diagnostics", qos_profile(&QosSpec::reliable(10)));
    let best_effort_camera =
        peer.publisher::<Image>("/cam0/image", qos_profile(&QosSpec::sensor_data()));
    let latched = QosSpec::reliable(1).with_durability(Durability::TransientLocal);
    let _latched_ellipses =
        peer.subscription::<GaussianEllipse>("/gaussloc/ellipse", qos_profile(&latched));
    // A GNC filter watching its input's age with a deadline, and a supervisor asking for a
    // liveliness lease. (RustDDS, this peer's DDS, refuses both to the node's offers, which
    // have neither; a manual liveliness kind alone it would match: test_dds_interop.py checks
    // that case with Cyclone DDS, which refuses it.)
    let with_deadline =
        qos_profile(&QosSpec::reliable(10)).deadline(Some(Duration::from_millis(200)));
    let _deadline_detections =
        peer.subscription::<Detection2DArray>("/gaussloc/detections", with_deadline);
    let leased = qos_profile(&QosSpec::reliable(10)).liveliness_lease(Some(Duration::from_secs(2)));
    let _leased_markers = peer.subscription::<ImageMarker>("/gaussloc/image_marker", leased);
    let frame = ellipse_image(0, 320, 200, (120.0, 90.0));
    let status = format!("/{node}: pipeline");
    let named = diagnostics_until(&diagnostics, &status, "every endpoint named", |s| {
        let _ = best_effort_camera.publish(frame.clone());
        s.value("endpoints that cannot connect").is_some_and(|v| {
            [
                "/cam0/image",
                "/gaussloc/ellipse",
                "/gaussloc/detections",
                "/gaussloc/image_marker",
            ]
            .iter()
            .all(|t| v.contains(t))
        })
    });
    assert_eq!(named.level, DiagnosticStatus::WARN);
    assert!(
        named.message.starts_with(
            "no image received on /cam0/image yet: a publisher on /cam0/image offers \
             reliability best_effort, this node's image_qos.reliability is reliable"
        ),
        "{}",
        named.message
    );
    let all = named.value("endpoints that cannot connect").unwrap();
    assert!(
        all.contains(
            "a subscription on /gaussloc/ellipse requests durability transient_local, this \
             node's ellipse_qos.durability is volatile"
        ),
        "{all}"
    );
    assert!(
        all.contains(
            "a subscription on /gaussloc/detections requests a deadline of 0.2 s, this node \
             offers no deadline"
        ),
        "{all}"
    );
    assert!(
        all.contains(
            "a subscription on /gaussloc/image_marker requests liveliness automatic with a lease \
             of 2 s, this node offers automatic liveliness with no lease: it receives nothing"
        ),
        "{all}"
    );
    assert_eq!(count(&named, "frames received"), 0);
    // A reliable camera is one the node takes: its frames come through (the best-effort one
    // is still named).
    let reliable_camera =
        peer.publisher::<Image>("/cam0/image", qos_profile(&QosSpec::reliable(5)));
    let flowing = diagnostics_until(&diagnostics, &status, "frames", |s| {
        let _ = reliable_camera.publish(frame.clone());
        count(s, "frames processed") > 0
    });
    assert!(
        flowing.message.contains("endpoint(s) cannot connect"),
        "{}",
        flowing.message
    );
    let status = Command::new("kill")
        .args(["-INT", &child.0.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    assert!(wait_for_exit(&mut child, "on SIGINT").success());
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

/// The replay of `input` on `model` with `config` (one inference thread), writing `output`:
/// its ellipsoid estimates, at least 3 of them.
fn replay_estimates(
    model: &std::path::Path,
    input: &std::path::Path,
    output: &std::path::Path,
    config: &ReplayConfig,
) -> Vec<EllipsoidEstimate> {
    let mut p = gaussloc::pipeline::Pipeline::new(
        gaussloc::inference::Model::load(
            model,
            &gaussloc::inference::InferenceOptions {
                threads: 1,
                ..Default::default()
            },
        )
        .unwrap(),
        gaussloc::pipeline::PipelineOptions::default(),
    );
    let report = replay(input, output, &mut p, config, |_| {}).unwrap();
    let expected: Vec<EllipsoidEstimate> = messages_on(output, "/gaussloc/ellipsoid");
    assert!(
        expected.len() >= 3,
        "the replay made {} estimates ({:?})",
        expected.len(),
        report.ellipsoid_failures
    );
    expected
}

/// The node's estimates are the replay's, in the same order, byte for byte, in `frame`.
fn assert_same_estimates(got: &[EllipsoidEstimate], want: &[EllipsoidEstimate], frame: &str) {
    assert_eq!(
        got.iter().map(|e| e.header.stamp).collect::<Vec<_>>(),
        want.iter().map(|e| e.header.stamp).collect::<Vec<_>>(),
        "estimate stamps differ from the replay's"
    );
    for (got, want) in got.iter().zip(want) {
        assert_eq!(got.header.frame_id, frame);
        assert_eq!(
            encode(got),
            encode(want),
            "DDS and replay estimates differ at {:?}",
            got.header.stamp
        );
    }
}

/// The messages of `topic` in the recording at `path`, decoded.
fn messages_on<T: gaussloc::msgs::RosMessage>(path: &std::path::Path, topic: &str) -> Vec<T> {
    RecordingReader::open(path)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.topic == topic)
        .map(|m| m.decode::<T>().unwrap())
        .collect()
}

/// Issue 6: the node pairs its ellipses with the poses it receives and publishes the same
/// `EllipsoidEstimate`s, at the same stamps, as the replay of the same messages.
#[test]
#[ignore = "needs a private network namespace: run scripts/test-dds.sh"]
fn node_publishes_the_replays_ellipsoid_estimates() {
    if !dds_allowed() {
        return;
    }
    const DOMAIN: u16 = 88;
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let model = root.join("models/gaussloc.onnx");
    // 40 frames (20 s) of the tumbling target: enough change of viewing direction for several
    // estimates with the bundled model (the first ~10 s are refused for a small baseline or as
    // ill-conditioned; session 3's model makes its third estimate after 24 frames).
    let messages = recording_prefix(&root.join("recordings/tumbling.mcap"), 40);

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
    let expected = replay_estimates(&model, &input, &output, &ReplayConfig::default());
    let expected_poses: Vec<PoseWithCovarianceStamped> =
        messages_on(&output, "/gaussloc/ellipsoid_pose");
    assert_eq!(expected_poses.len(), expected.len());

    let mut child = start_node(
        DOMAIN,
        "gaussloc_dds_ellipsoid_test",
        &model,
        &[
            "-p",
            "camera_info_qos.reliability:=reliable",
            "-p",
            "camera_info_qos.depth:=10",
            "-p",
            "ellipse_qos.depth:=100",
            "-p",
            "diagnostics.period:=0.25",
        ],
    );
    let mut peer = Peer::new(DOMAIN, "dds_ellipsoid_peer");
    let reliable = qos_profile(&QosSpec::reliable(10));
    let deep = qos_profile(&QosSpec::reliable(100));
    let diagnostics_sub = peer.subscription::<DiagnosticArray>("/diagnostics", reliable.clone());
    let image_pub = peer.publisher::<Image>("/camera/image_raw", reliable.clone());
    let info_pub = peer.publisher::<CameraInfo>("/camera/camera_info", reliable.clone());
    let pose_pub = peer.publisher::<PoseStamped>("/camera/pose", reliable.clone());
    let ellipse_sub = peer.subscription::<GaussianEllipse>("/gaussloc/ellipse", deep.clone());
    let estimate_sub = peer.subscription::<EllipsoidEstimate>("/gaussloc/ellipsoid", deep.clone());
    let estimate_pose_sub =
        peer.subscription::<PoseWithCovarianceStamped>("/gaussloc/ellipsoid_pose", deep);
    peer.wait_for_subscriptions(
        &mut child,
        &["/camera/image_raw", "/camera/pose", "/camera/camera_info"],
    );
    wait_until_matched(&mut child, || {
        [
            image_pub.get_subscription_count(&peer.node),
            info_pub.get_subscription_count(&peer.node),
            pose_pub.get_subscription_count(&peer.node),
            ellipse_sub.get_publisher_count(&peer.node),
        ]
        .iter()
        .all(|&n| n > 0)
    });
    // The reset is called once, much later: its client has matched long before (a resent
    // request would reset twice, and the second answer count no views).
    const NODE: &str = "/gaussloc_dds_ellipsoid_test";
    peer.prepare_client::<TriggerRequest, TriggerResponse>(
        NODE,
        "reset_ellipsoid",
        ("std_srvs", "Trigger"),
    );

    // The recorded messages in their order; each image waits for its ellipse, so the node's
    // estimator sees what the replay's saw.
    let (mut estimates, mut poses) = (Vec::new(), Vec::new());
    let drain = |estimates: &mut Vec<EllipsoidEstimate>, poses: &mut Vec<_>| {
        while let Ok(Some((e, _))) = estimate_sub.take() {
            estimates.push(e);
        }
        while let Ok(Some((p, _))) = estimate_pose_sub.take() {
            poses.push(p);
        }
    };
    // One recorded message to the node; an image waits for its ellipse.
    let send = |m: &gaussloc::recording::RecordedMessage| match m.topic.as_str() {
        "/camera/camera_info" => info_pub.publish(m.decode::<CameraInfo>().unwrap()).unwrap(),
        "/camera/pose" => pose_pub
            .publish(m.decode::<PoseStamped>().unwrap())
            .unwrap(),
        _ => {
            // Let the node take the pose and camera info first.
            std::thread::sleep(Duration::from_millis(100));
            let frame = m.decode::<Image>().unwrap();
            ellipse_for(&image_pub, &ellipse_sub, &frame, Duration::from_secs(2));
        }
    };
    for m in &messages {
        send(m);
        drain(&mut estimates, &mut poses);
    }
    let t0 = Instant::now();
    while (estimates.len() < expected.len() || poses.len() < expected.len())
        && t0.elapsed() < Duration::from_secs(10)
    {
        std::thread::sleep(Duration::from_millis(50));
        drain(&mut estimates, &mut poses);
    }
    assert_same_estimates(&estimates, &expected, "target");
    assert_eq!(poses.len(), expected_poses.len());
    for (got, want) in poses.iter().zip(&expected_poses) {
        assert_eq!(
            encode(got),
            encode(want),
            "DDS and replay poses differ at {:?}",
            got.header.stamp
        );
    }
    // The estimator's diagnostics status: OK, with the estimates published and the last one.
    let newest = expected.last().unwrap();
    let status = diagnostics_until(
        &diagnostics_sub,
        "/gaussloc_dds_ellipsoid_test: ellipsoid",
        "every estimate counted",
        |s| count(s, "estimates published") == expected.len() as u64,
    );
    assert_eq!(status.level, DiagnosticStatus::OK, "{}", status.message);
    assert_eq!(
        status.message,
        format!(
            "estimate from {} views, residual {:.2} px",
            newest.num_views, newest.residual
        )
    );
    assert_eq!(
        status.value("last estimate stamp"),
        Some(
            format!(
                "{}.{:09}",
                newest.header.stamp.sec, newest.header.stamp.nanosec
            )
            .as_str()
        )
    );
    assert!(count(&status, "views in window") >= 3);

    // Paused (`enabled: false`), the node publishes no estimate either, although the poses keep
    // coming and would complete a view the rate held back. To hold one back: one estimate per
    // 5 s of stamps, then the next frame (its view is newer than the last estimate).
    let ok = |results: Vec<raw::SetParametersResult>| {
        assert!(results.iter().all(|r| r.successful), "{results:?}")
    };
    ok(peer.set_parameters(
        NODE,
        vec![param("ellipsoid.rate", ParameterValue::Double(0.2))],
    ));
    let more = recording_prefix(&root.join("recordings/tumbling.mcap"), 60);
    let rest = &more[messages.len()..];
    let next_image = rest
        .iter()
        .position(|m| m.topic == "/camera/image_raw")
        .unwrap();
    rest[..=next_image].iter().for_each(send);
    std::thread::sleep(Duration::from_millis(500));
    drain(&mut estimates, &mut poses);
    let before = estimates.len();
    ok(peer.set_parameters(NODE, vec![param("enabled", ParameterValue::Boolean(false))]));
    std::thread::sleep(Duration::from_millis(500));
    // The following 10 s of poses (no images): past the 5-s interval.
    let later_poses: Vec<PoseStamped> = rest[next_image + 1..]
        .iter()
        .filter(|m| m.topic == "/camera/pose")
        .map(|m| m.decode().unwrap())
        .collect();
    let (first, last) = (later_poses.first().unwrap(), later_poses.last().unwrap());
    assert!(
        last.header.stamp.to_nanos() - first.header.stamp.to_nanos() > 5_000_000_000,
        "the poses must span more than the 5-s interval"
    );
    for p in &later_poses {
        pose_pub.publish(p.clone()).unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(1500));
    drain(&mut estimates, &mut poses);
    assert_eq!(
        estimates.len(),
        before,
        "an estimate was published while paused"
    );
    // Enabled again, the next pose publishes the estimate the held-back view was waiting for.
    ok(peer.set_parameters(NODE, vec![param("enabled", ParameterValue::Boolean(true))]));
    let t0 = Instant::now();
    while estimates.len() == before {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "no estimate after the node was enabled again"
        );
        pose_pub.publish(last.clone()).unwrap();
        std::thread::sleep(Duration::from_millis(300));
        drain(&mut estimates, &mut poses);
    }
    // `ros2 service call /gaussloc_dds_ellipsoid_test/reset_ellipsoid std_srvs/srv/Trigger`:
    // the estimator forgets its views and poses (and says how many), and gathers anew.
    let views = count(
        &diagnostics_until(
            &diagnostics_sub,
            "/gaussloc_dds_ellipsoid_test: ellipsoid",
            "views",
            |s| count(s, "views in window") >= 3,
        ),
        "views in window",
    );
    let reset: TriggerResponse = peer.call(
        NODE,
        "reset_ellipsoid",
        ("std_srvs", "Trigger"),
        TriggerRequest::default(),
    );
    assert!(reset.success, "{}", reset.message);
    assert!(
        reset
            .message
            .starts_with("the ellipsoid estimator starts over: ")
            && reset.message.contains(" views, "),
        "{}",
        reset.message
    );
    let forgotten: u64 = reset.message["the ellipsoid estimator starts over: ".len()..]
        .split(' ')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(forgotten >= views.min(3), "{} (had {views})", reset.message);
    let after = diagnostics_until(
        &diagnostics_sub,
        "/gaussloc_dds_ellipsoid_test: ellipsoid",
        "an empty window",
        |s| count(s, "views in window") == 0 && count(s, "poses held") == 0,
    );
    assert_eq!(after.level, DiagnosticStatus::WARN, "{}", after.message);
    assert!(
        after.message.contains("no camera pose"),
        "{}",
        after.message
    );
    drop(child);
}

/// The camera poses from TF: the node takes a latched `/tf_static` mount published before it
/// started (transient local, as tf2_ros's static broadcaster), composes it with the body's
/// pose on `/tf`, waits for transforms that come after their image, and publishes the same
/// estimates as the replay of the same messages, in the target frame, and each as the
/// `ellipsoid.tf_frame` frame on `/tf`.
#[test]
#[ignore = "needs a private network namespace: run scripts/test-dds.sh"]
fn node_takes_camera_poses_from_tf() {
    use gaussloc::msgs::TFMessage;
    use gaussloc::tf::TF_QOS;
    if !dds_allowed() {
        return;
    }
    const DOMAIN: u16 = 90;
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let model = root.join("models/gaussloc.onnx");
    let dir = tempfile::tempdir().unwrap();
    let (input, output) = (dir.path().join("in.mcap"), dir.path().join("out.mcap"));
    let target = common::with_tf_poses(&input, 40);
    let mut params = gaussloc::params::NodeParams::default();
    params.ellipsoid.min_interval_ns = 0;
    params.ellipsoid_target_frame = target.clone();
    params.ellipsoid_tf_frame = "gaussloc_target".into();
    let expected = replay_estimates(&model, &input, &output, &ReplayConfig::from_params(&params));
    let messages: Vec<_> = RecordingReader::open(&input)
        .unwrap()
        .map(|m| m.unwrap())
        .collect();

    let mut peer = Peer::new(DOMAIN, "dds_tf_peer");
    let reliable = qos_profile(&QosSpec::reliable(10));
    // The mount, latched before the node exists (a static broadcaster keeps its last message).
    let static_pub = peer.publisher::<TFMessage>(
        "/tf_static",
        qos_profile(
            &QosSpec::reliable(1).with_durability(gaussloc::qos::Durability::TransientLocal),
        ),
    );
    let mount = messages.iter().find(|m| m.topic == "/tf_static").unwrap();
    static_pub
        .publish(mount.decode::<TFMessage>().unwrap())
        .unwrap();
    let tf_pub = peer.publisher::<TFMessage>("/tf", qos_profile(&TF_QOS));
    let tf_sub = peer.subscription::<TFMessage>("/tf", qos_profile(&TF_QOS));
    let image_pub = peer.publisher::<Image>("/camera/image_raw", reliable.clone());
    let info_pub = peer.publisher::<CameraInfo>("/camera/camera_info", reliable.clone());
    let ellipse_sub = peer
        .subscription::<GaussianEllipse>("/gaussloc/ellipse", qos_profile(&QosSpec::reliable(100)));
    let estimate_sub = peer.subscription::<EllipsoidEstimate>(
        "/gaussloc/ellipsoid",
        qos_profile(&QosSpec::reliable(100)),
    );
    let mut child = start_node(
        DOMAIN,
        "gaussloc_dds_tf_test",
        &model,
        &[
            "-p",
            "camera_info_qos.reliability:=reliable",
            "-p",
            "camera_info_qos.depth:=10",
            "-p",
            "ellipse_qos.depth:=100",
            "-p",
            "ellipsoid.rate:=0.0",
            "-p",
            &format!("ellipsoid.target_frame:={target}"),
            "-p",
            "ellipsoid.tf_frame:=gaussloc_target",
        ],
    );
    peer.wait_for_subscriptions(
        &mut child,
        &[
            "/camera/image_raw",
            "/camera/camera_info",
            "/tf",
            "/tf_static",
        ],
    );
    wait_until_matched(&mut child, || {
        [
            image_pub.get_subscription_count(&peer.node),
            info_pub.get_subscription_count(&peer.node),
            tf_pub.get_subscription_count(&peer.node),
            ellipse_sub.get_publisher_count(&peer.node),
        ]
        .iter()
        .all(|&n| n > 0)
    });
    assert_eq!(
        peer.node.subscription_count("/camera/pose"),
        0,
        "with TF the pose topic is not subscribed"
    );
    let (mut estimates, mut frames) = (Vec::new(), Vec::new());
    let drain = |estimates: &mut Vec<EllipsoidEstimate>, frames: &mut Vec<TFMessage>| {
        while let Ok(Some((e, _))) = estimate_sub.take() {
            estimates.push(e);
        }
        while let Ok(Some((t, _))) = tf_sub.take() {
            if t.transforms
                .iter()
                .any(|t| t.child_frame_id == "gaussloc_target")
            {
                frames.push(t);
            }
        }
    };
    for m in &messages {
        match m.topic.as_str() {
            "/camera/camera_info" => info_pub.publish(m.decode::<CameraInfo>().unwrap()).unwrap(),
            "/tf" => {
                tf_pub.publish(m.decode::<TFMessage>().unwrap()).unwrap();
                // Let the node take it before the next image.
                std::thread::sleep(Duration::from_millis(100));
            }
            "/camera/image_raw" => {
                std::thread::sleep(Duration::from_millis(100));
                let frame = m.decode::<Image>().unwrap();
                ellipse_for(&image_pub, &ellipse_sub, &frame, Duration::from_secs(2));
            }
            _ => {}
        }
        drain(&mut estimates, &mut frames);
    }
    let t0 = Instant::now();
    while (estimates.len() < expected.len() || frames.len() < expected.len())
        && t0.elapsed() < Duration::from_secs(10)
    {
        std::thread::sleep(Duration::from_millis(50));
        drain(&mut estimates, &mut frames);
    }
    assert_same_estimates(&estimates, &expected, &target);
    assert_eq!(frames.len(), estimates.len());
    for (tf, e) in frames.iter().zip(&estimates) {
        let t = &tf.transforms[0];
        assert_eq!(
            (t.header.frame_id.as_str(), t.header.stamp),
            (target.as_str(), e.header.stamp)
        );
        assert_eq!(t.transform.rotation, e.pose.orientation);
        assert_eq!(t.transform.translation.z, e.pose.position.z);
    }
    drop(child);
}

/// `ros2 lifecycle set NODE LABEL` through one `lifecycle_msgs/srv/ChangeState` client, kept
/// for the whole test. A request is a transition, so it is sent once; the client is first
/// warmed up (see [`Peer::call`]) with a request the state machine refuses and that changes
/// nothing.
struct LifecycleClient {
    client: ros2_client::Client<ChangeStateRequest, ChangeStateResponse>,
}

impl LifecycleClient {
    fn new(peer: &mut Peer, node: &str) -> Self {
        let qos = qos_profile(&QosSpec::reliable(1));
        let client = peer
            .node
            .create_client::<ChangeStateRequest, ChangeStateResponse>(
                ServiceMapping::Enhanced,
                &Name::new(node, "change_state").unwrap(),
                &ServiceTypeName::new("lifecycle_msgs", "ChangeState"),
                qos.clone(),
                qos,
            )
            .unwrap();
        let this = Self { client };
        let refused = smol::block_on(async {
            this.client.wait_for_service(&peer.node).await;
            loop {
                let bogus = Transition {
                    id: 0,
                    label: "no_such_transition".into(),
                };
                if let Some(answer) = this.send(bogus, 5).await {
                    break answer;
                }
            }
        });
        assert!(!refused, "an unknown transition is refused");
        this
    }

    async fn send(&self, transition: Transition, timeout_s: u64) -> Option<bool> {
        let request = ChangeStateRequest { transition };
        let id = self.client.async_send_request(request).await.unwrap();
        smol::future::or(
            async {
                Some(
                    self.client
                        .async_receive_response(id)
                        .await
                        .unwrap()
                        .success,
                )
            },
            async {
                smol::Timer::after(Duration::from_secs(timeout_s)).await;
                None
            },
        )
        .await
    }

    /// Requests the transition `label` (as `ros2 lifecycle set`: the id left 0); whether it
    /// succeeded.
    fn set(&self, label: &str) -> bool {
        let transition = Transition {
            id: 0,
            label: label.into(),
        };
        smol::block_on(self.send(transition, 90))
            .unwrap_or_else(|| panic!("no answer to the {label} transition"))
    }

    /// Requests transition `id` with an empty label (as Nav2's lifecycle manager); whether it
    /// succeeded.
    fn set_id(&self, id: u8) -> bool {
        let transition = Transition {
            id,
            label: String::new(),
        };
        smol::block_on(self.send(transition, 90))
            .unwrap_or_else(|| panic!("no answer to transition {id}"))
    }
}

#[test]
#[ignore = "needs a private network namespace: run scripts/test-dds.sh"]
fn managed_node_follows_the_lifecycle() {
    if !dds_allowed() {
        return;
    }
    const DOMAIN: u16 = 89;
    const NODE: &str = "/gaussloc_lifecycle_test";
    let model = model_path("gray_letterbox.onnx");
    let missing = std::env::temp_dir().join("gaussloc-no-such-model.onnx");
    let missing_arg = format!("model_path:={}", missing.display());
    let mut child = start_node(
        DOMAIN,
        "gaussloc_lifecycle_test",
        &model,
        &[
            "-p",
            "lifecycle:=true",
            "-p",
            &missing_arg,
            "-p",
            "diagnostics.period:=0.25",
        ],
    );
    let mut peer = Peer::new(DOMAIN, "dds_lifecycle_peer");
    let reliable = qos_profile(&QosSpec::reliable(10));
    let events =
        peer.subscription::<TransitionEvent>(&format!("{NODE}/transition_event"), reliable.clone());
    let diagnostics_sub = peer.subscription::<DiagnosticArray>("/diagnostics", reliable.clone());
    let bond_sub = peer.subscription::<BondStatus>("/bond", reliable.clone());
    // The next bond status of the node's bond with `active` (≤ 30 s).
    let bond_until = |active: bool| {
        let t0 = Instant::now();
        loop {
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "no bond status with active: {active}"
            );
            match bond_sub.take() {
                Ok(Some((b, _))) if b.id == "gaussloc_lifecycle_test" && b.active == active => {
                    break b;
                }
                Ok(Some(_)) => {}
                _ => std::thread::sleep(Duration::from_millis(10)),
            }
        }
    };
    let (image_pub, ellipse_sub) = peer.camera_and_ellipses();
    let state = |peer: &mut Peer| {
        let r: GetStateResponse = peer.call(
            NODE,
            "get_state",
            ("lifecycle_msgs", "GetState"),
            EmptyRequest::default(),
        );
        r.current_state.label
    };
    let available = |peer: &mut Peer| {
        let r: GetAvailableTransitionsResponse = peer.call(
            NODE,
            "get_available_transitions",
            ("lifecycle_msgs", "GetAvailableTransitions"),
            EmptyRequest::default(),
        );
        r.available_transitions
            .into_iter()
            .map(|t| (t.transition.id, t.transition.label, t.goal_state.label))
            .collect::<Vec<_>>()
    };

    // Unconfigured: no model, no subscription; the diagnostics say so.
    assert_eq!(state(&mut peer), "unconfigured");
    assert_eq!(
        available(&mut peer),
        [
            (1, "configure".to_string(), "configuring".to_string()),
            (5, "shutdown".into(), "shuttingdown".into()),
        ]
    );
    let graph: GetAvailableTransitionsResponse = peer.call(
        NODE,
        "get_transition_graph",
        // (rclcpp's type for it: there is no GetTransitionGraph service type.)
        ("lifecycle_msgs", "GetAvailableTransitions"),
        EmptyRequest::default(),
    );
    assert_eq!(graph.available_transitions.len(), 25);
    let states: GetAvailableStatesResponse = peer.call(
        NODE,
        "get_available_states",
        ("lifecycle_msgs", "GetAvailableStates"),
        EmptyRequest::default(),
    );
    // rcl registers `unknown` (0) too.
    assert_eq!(states.available_states.len(), 11);
    assert_eq!(states.available_states[0].label, "unknown");
    let idle = diagnostics_until(
        &diagnostics_sub,
        &format!("{NODE}: pipeline"),
        "the unconfigured state",
        |s| s.value("lifecycle state") == Some("unconfigured"),
    );
    assert_eq!(idle.level, DiagnosticStatus::OK);
    assert!(
        idle.message.starts_with("unconfigured (managed node)"),
        "{}",
        idle.message
    );
    // Unconfigured, the start-up parameters may be set, but not those the process reads once.
    let results = peer.set_parameters(
        NODE,
        vec![param(
            "diagnostics_topic",
            ParameterValue::String("/elsewhere".into()),
        )],
    );
    assert!(
        !results[0].successful,
        "diagnostics_topic set while unconfigured"
    );
    // A start-up parameter is checked against the others too, as on the command line.
    let results = peer.set_parameters(
        NODE,
        vec![param(
            "tf_static_topic",
            ParameterValue::String("/tf".into()),
        )],
    );
    assert!(
        !results[0].successful && results[0].reason.contains("it is also tf_topic"),
        "tf_static_topic = tf_topic accepted: {}",
        results[0].reason
    );

    // Configure with a missing model fails and leaves the node unconfigured. (The events'
    // reader is matched first: they are volatile.)
    let t0 = Instant::now();
    while peer
        .node
        .publisher_count(&format!("{NODE}/transition_event"))
        == 0
    {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "no transition_event writer"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let lifecycle = LifecycleClient::new(&mut peer, NODE);
    assert!(
        !lifecycle.set("configure"),
        "configure with a missing model"
    );
    assert_eq!(state(&mut peer), "unconfigured");
    // `~/enable` while not active says when it takes effect (it said "processing images").
    let reply: SetBoolResponse = peer.call(
        NODE,
        "enable",
        ("std_srvs", "SetBool"),
        SetBoolRequest { data: true },
    );
    assert!(
        reply.success
            && reply
                .message
                .contains("once the node is active (it is unconfigured)"),
        "{}",
        reply.message
    );
    // Unconfigured, a start-up parameter may be set; configure takes it.
    let results = peer.set_parameters(
        NODE,
        vec![param(
            "model_path",
            ParameterValue::String(model.display().to_string()),
        )],
    );
    assert!(results[0].successful, "model_path: {}", results[0].reason);
    // `ros2 param set` of a batch (set_parameters_atomically) is checked as a whole: two topics
    // swap names (neither change alone passes the check that no two topics are one), and swap
    // back; a batch with a parameter that cannot change is refused, naming it. Before, each
    // change was checked alone, and the swap was refused.
    let atomically = |peer: &mut Peer, parameter: Vec<raw::Parameter>| {
        let r: SetParametersAtomicallyResponse = peer.call(
            NODE,
            "set_parameters_atomically",
            ("rcl_interfaces", "SetParametersAtomically"),
            SetParametersRequest { parameter },
        );
        r.result
    };
    let swap = |image: &str, pose: &str| {
        vec![
            param("image_topic", ParameterValue::String(image.into())),
            param("pose_topic", ParameterValue::String(pose.into())),
        ]
    };
    let swapped = atomically(&mut peer, swap("/camera/pose", "/camera/image_raw"));
    assert!(swapped.successful, "{}", swapped.reason);
    let back = atomically(&mut peer, swap("/camera/image_raw", "/camera/pose"));
    assert!(back.successful, "{}", back.reason);
    let refused = atomically(
        &mut peer,
        vec![
            param("confidence", ParameterValue::Boolean(false)),
            param("lifecycle", ParameterValue::Boolean(false)),
        ],
    );
    assert!(
        !refused.successful && refused.reason.starts_with("lifecycle: "),
        "{}",
        refused.reason
    );
    assert!(lifecycle.set("configure"));
    assert_eq!(state(&mut peer), "inactive");
    // Configured, start-up parameters are fixed again.
    let results = peer.set_parameters(
        NODE,
        vec![param("image_topic", ParameterValue::String("/x".into()))],
    );
    assert!(!results[0].successful, "image_topic set while inactive");
    assert!(
        results[0].reason.contains("unconfigured"),
        "{}",
        results[0].reason
    );
    assert!(!lifecycle.set("deactivate"), "not from inactive");
    // Not active yet: no bond heartbeat.
    std::thread::sleep(Duration::from_millis(300));
    assert!(
        matches!(bond_sub.take(), Ok(None)),
        "a bond status before activate"
    );

    // Active: subscribed, processing.
    assert!(lifecycle.set("activate"));
    assert_eq!(state(&mut peer), "active");
    peer.wait_for_subscriptions(&mut child, &["/camera/image_raw"]);
    let frame = ellipse_image(0, 320, 200, (120.0, 80.0));
    let e = ellipse_for(&image_pub, &ellipse_sub, &frame, Duration::from_secs(1));
    assert_eq!(e.header, frame.header);
    // Active, the bond's heartbeat (what Nav2's lifecycle manager waits for), every 0.1 s (by
    // the sender's stamps; loose bounds for a loaded machine).
    let first = bond_until(true);
    let second = bond_until(true);
    assert_eq!(
        (first.heartbeat_period, first.heartbeat_timeout),
        (0.1, 4.0)
    );
    assert_eq!(first.instance_id, second.instance_id);
    let interval = second
        .header
        .stamp
        .to_nanos()
        .saturating_sub(first.header.stamp.to_nanos()) as f64
        * 1e-9;
    assert!(
        (0.05..2.0).contains(&interval),
        "heartbeat interval {interval} s"
    );
    assert_eq!(first.instance_id.len(), 36, "a UUID: {}", first.instance_id);

    // Deactivated: the node unsubscribes from the camera (no bandwidth, no inference).
    assert!(lifecycle.set("deactivate"));
    assert_eq!(state(&mut peer), "inactive");
    // The bond is broken on purpose: one status with active false, then no heartbeat.
    let broken = bond_until(false);
    assert_eq!(broken.instance_id, first.instance_id);
    std::thread::sleep(Duration::from_millis(500));
    while let Ok(Some((b, _))) = bond_sub.take() {
        assert!(!b.active, "a heartbeat after deactivate: {b:?}");
    }
    let t0 = Instant::now();
    while peer.node.subscription_count("/camera/image_raw") > 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "the image subscription outlived deactivate"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let inactive = diagnostics_until(
        &diagnostics_sub,
        &format!("{NODE}: pipeline"),
        "the inactive state",
        |s| s.value("lifecycle state") == Some("inactive"),
    );
    assert!(
        inactive.message.starts_with("inactive"),
        "{}",
        inactive.message
    );
    // Cleaned up, then up again by id (as Nav2 asks), and shut down from active: the process
    // ends.
    assert!(lifecycle.set("cleanup"));
    assert_eq!(state(&mut peer), "unconfigured");
    assert!(lifecycle.set_id(1), "configure by id");
    assert!(lifecycle.set_id(3), "activate by id");
    assert_eq!(state(&mut peer), "active");
    peer.wait_for_subscriptions(&mut child, &["/camera/image_raw"]);
    // Every step on ~/transition_event, in order: each request into its transition state,
    // then out of it. (Taken before the node exits: its departure may retract them.)
    let mut steps = Vec::new();
    let mut take_steps = |until: usize| {
        let t0 = Instant::now();
        while steps.len() < until && t0.elapsed() < Duration::from_secs(10) {
            match events.take() {
                Ok(Some((e, _))) => steps.push(format!(
                    "{}:{} {}→{}",
                    e.transition.id, e.transition.label, e.start_state.label, e.goal_state.label
                )),
                _ => std::thread::sleep(Duration::from_millis(5)),
            }
        }
    };
    take_steps(14);
    assert!(lifecycle.set("shutdown"));
    // Shut down from active: the bond broken too; each activation was a bond of its own.
    let last_break = bond_until(false);
    assert_ne!(last_break.instance_id, first.instance_id);
    take_steps(16);
    // Finalized, the node still answers `get_state` (Nav2's lifecycle manager asks after each
    // transition, and stopped its whole shutdown sequence without an answer: the node used to
    // exit 0.3 s after the transition) and refuses any further transition; then it exits.
    assert_eq!(state(&mut peer), "finalized");
    assert!(!lifecycle.set("configure"));
    let status = wait_for_exit(&mut child, "after the shutdown transition");
    assert!(status.success(), "node exit status {status}");

    assert_eq!(
        steps,
        [
            "1:configure unconfigured→configuring",
            "11:transition_failure configuring→unconfigured",
            "1:configure unconfigured→configuring",
            "10:transition_success configuring→inactive",
            "3:activate inactive→activating",
            "30:transition_success activating→active",
            "4:deactivate active→deactivating",
            "40:transition_success deactivating→inactive",
            "2:cleanup inactive→cleaningup",
            "20:transition_success cleaningup→unconfigured",
            "1:configure unconfigured→configuring",
            "10:transition_success configuring→inactive",
            "3:activate inactive→activating",
            "30:transition_success activating→active",
            "7:shutdown active→shuttingdown",
            "50:transition_success shuttingdown→finalized",
        ]
    );
}
