//! DDS image → ellipse latency for 1920×1200 images: a peer publishes `sensor_msgs/Image`s to a
//! running node (in this process, on its own thread, exactly `gaussloc node`'s loop) and times
//! each until its `GaussianEllipse` comes back. The same run measures the bare pipeline on the
//! same image, so the difference is what DDS (serialisation, fragmentation over loopback UDP,
//! discovery-free delivery, the node's wake-up) adds.
//!
//! DDS traffic must stay in a private network namespace, so this bench runs only with
//! `GAUSSLOC_DDS_TESTS=1`, which `scripts/bench-dds.sh` sets inside `unshare -n`:
//!
//! ```text
//! scripts/bench-dds.sh                                   # test fixture model (near-zero network)
//! GAUSSLOC_BENCH_MODEL=models/gaussloc.onnx scripts/bench-dds.sh
//! ```
//!
//! One frame is in flight at a time (a frame that gets no ellipse in 2 s is counted lost and the
//! next one sent). Medians and quartiles of `GAUSSLOC_BENCH_FRAMES` (default 60) frames after 5
//! warm-up frames, for mono8 and rgb8, each with the node's default sensor-data QoS (best
//! effort) and with reliable QoS.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

mod common;

use common::{FIXTURE_MODEL, frame, rgb};
use gaussloc::inference::{InferenceOptions, Model};
use gaussloc::msgs::{GaussianEllipse, Image, Time};
use gaussloc::node::{DdsEnv, Start, context, qos_profile, run};
use gaussloc::params::{NodeNames, NodeParams};
use gaussloc::pipeline::{Pipeline, PipelineOptions};
use gaussloc::qos::QosSpec;
use ros2_client::{MessageTypeName, Name, NodeName, NodeOptions};

const DOMAIN: u16 = 91;
const WARM_UP: usize = 5;

fn frames() -> usize {
    std::env::var("GAUSSLOC_BENCH_FRAMES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60)
}

fn pipeline() -> Pipeline {
    let model = Model::load(
        common::model_path(FIXTURE_MODEL),
        &InferenceOptions {
            threads: 1,
            ..Default::default()
        },
    )
    .expect("load the benchmark model (is ONNX Runtime installed? scripts/setup_python.sh)");
    Pipeline::new(model, PipelineOptions::default())
}

/// Median, first and third quartile, in ms.
fn quartiles(mut v: Vec<f64>) -> (f64, f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    (q(0.5), q(0.25), q(0.75))
}

fn bare_pipeline_ms(img: &Image, n: usize) -> Vec<f64> {
    let mut p = pipeline();
    for _ in 0..WARM_UP {
        p.process_image(img).unwrap();
    }
    (0..n)
        .map(|_| {
            let t = Instant::now();
            p.process_image(img).unwrap();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect()
}

/// Round trips of `img` through a node with `image_qos`; (latencies in ms, frames lost).
fn round_trips(img: &Image, image_qos: QosSpec, n: usize, domain: u16) -> (Vec<f64>, usize) {
    let env = DdsEnv {
        domain_id: domain,
        localhost_only: true,
    };
    let params = NodeParams {
        image_qos,
        threads: 1,
        ellipsoid_enabled: false,
        ..NodeParams::default()
    };
    let names = NodeNames {
        namespace: "/".into(),
        name: "gaussloc_bench".into(),
        topic_remaps: Vec::new(),
    };
    let stop = Arc::new(AtomicBool::new(false));
    let node_thread = {
        let (stop, env) = (Arc::clone(&stop), env);
        let p = pipeline();
        std::thread::spawn(move || run(&params, &names, &env, Start::Loaded(Box::new(p)), stop))
    };

    let ctx = context(&env).unwrap();
    let mut peer = ctx
        .new_node(
            NodeName::new("/", "dds_latency_peer").unwrap(),
            NodeOptions::new().enable_rosout(false),
        )
        .unwrap();
    let img_qos = qos_profile(&image_qos);
    let reliable = qos_profile(&QosSpec::reliable(10));
    let t_img = peer
        .create_topic(
            &Name::parse("/camera/image_raw").unwrap(),
            MessageTypeName::new("sensor_msgs", "Image"),
            &img_qos,
        )
        .unwrap();
    let t_ell = peer
        .create_topic(
            &Name::parse("/gaussloc/ellipse").unwrap(),
            MessageTypeName::new("gaussloc_msgs", "GaussianEllipse"),
            &reliable,
        )
        .unwrap();
    let publisher = peer
        .create_publisher::<Image>(&t_img, Some(img_qos.clone()))
        .unwrap();
    let subscription = peer
        .create_subscription::<GaussianEllipse>(&t_ell, Some(reliable))
        .unwrap();
    let spinner = peer.spinner().unwrap();
    let spin = std::thread::spawn(move || {
        let _ = smol::block_on(spinner.spin());
    });
    let t0 = Instant::now();
    while peer.subscription_count("/camera/image_raw") == 0
        || peer.publisher_count("/gaussloc/ellipse") == 0
    {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the node was not discovered"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    // Let the ellipse reader match the node's writer (publisher_count sees the discovery, the
    // match follows it).
    std::thread::sleep(Duration::from_millis(500));

    let mut latencies = Vec::with_capacity(n);
    let mut lost = 0;
    for k in 0..(WARM_UP + n) {
        let mut frame = img.clone();
        frame.header.stamp = Time::new(100 + k as i32, 0);
        let sent = Instant::now();
        publisher.publish(frame).unwrap();
        let got = loop {
            match subscription.take() {
                Ok(Some((e, _))) if e.header.stamp.sec == 100 + k as i32 => {
                    break Some(sent.elapsed());
                }
                Ok(Some(_)) => {}
                _ if sent.elapsed() > Duration::from_secs(2) => break None,
                _ => std::thread::sleep(Duration::from_micros(200)),
            }
        };
        match got {
            Some(d) if k >= WARM_UP => latencies.push(d.as_secs_f64() * 1e3),
            Some(_) => {}
            None if k >= WARM_UP => lost += 1,
            None => {}
        }
    }
    stop.store(true, Ordering::SeqCst);
    let stats = node_thread.join().unwrap().unwrap();
    eprintln!("  node: {stats:?}");
    peer.stop_spinner();
    let _ = spin.join();
    (latencies, lost)
}

fn main() {
    // `cargo bench` passes `--bench`; nothing else is parsed.
    if std::env::var("GAUSSLOC_DDS_TESTS").as_deref() != Ok("1") {
        eprintln!(
            "dds_latency SKIPPED: DDS traffic must stay in a private network namespace; run scripts/bench-dds.sh"
        );
        return;
    }
    let n = frames();
    let mono = frame();
    let rgb = rgb(&mono);
    let spec = pipeline().spec().clone();
    println!(
        "model {} ({}×{}), 1 intra-op thread, {n} frames of 1920×1200 after {WARM_UP} warm-up",
        common::model_path(FIXTURE_MODEL).display(),
        spec.width,
        spec.height
    );
    println!(
        "| image | QoS | image size | bare pipeline median (q1–q3) | DDS image→ellipse median (q1–q3) | DDS overhead | lost |"
    );
    println!("|---|---|---|---|---|---|---|");
    let mut domain = DOMAIN;
    for (name, img) in [("mono8", &mono), ("rgb8", &rgb)] {
        let bare = quartiles(bare_pipeline_ms(img, n));
        for (qos_name, qos) in [
            ("sensor data (best effort)", QosSpec::sensor_data()),
            ("reliable, depth 1", QosSpec::reliable(1)),
        ] {
            let (lat, lost) = round_trips(img, qos, n, domain);
            domain += 1;
            let e2e = quartiles(lat);
            println!(
                "| {name} | {qos_name} | {:.1} MB | {:.2} ms ({:.2}–{:.2}) | {:.2} ms ({:.2}–{:.2}) | {:+.2} ms | {lost}/{n} |",
                img.data.len() as f64 / 1e6,
                bare.0,
                bare.1,
                bare.2,
                e2e.0,
                e2e.1,
                e2e.2,
                e2e.0 - bare.0
            );
        }
    }
}
