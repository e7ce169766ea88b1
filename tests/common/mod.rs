//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

use gaussloc::inference::{InferenceOptions, Model};
use gaussloc::msgs::{Header, Image, Time};
use gaussloc::pipeline::{Pipeline, PipelineOptions};

/// A test model under `tests/fixtures/models/`.
pub fn model_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/models")
        .join(name)
}

/// Whether ONNX Runtime can be found; prints why a test is skipped otherwise.
pub fn ort_available() -> bool {
    let (found, searched) = gaussloc::inference::locate_onnxruntime();
    if found.is_some() {
        return true;
    }
    // The system loader may still have it.
    if gaussloc::inference::onnxruntime_library().is_ok() {
        return true;
    }
    let why = format!(
        "ONNX Runtime (libonnxruntime.so) not found; looked in {}. Run scripts/setup_python.sh or set ORT_DYLIB_PATH.",
        searched.join(", ")
    );
    // scripts/test.sh (the whole suite) sets it: there a missing library fails the test.
    assert!(
        std::env::var("GAUSSLOC_NO_SKIP").map_or(true, |v| v.is_empty()),
        "{why}"
    );
    eprintln!("SKIPPED: {why}");
    false
}

pub fn load(name: &str, threads: usize) -> Model {
    Model::load(
        model_path(name),
        &InferenceOptions {
            threads,
            ..Default::default()
        },
    )
    .unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// The raw output bits of `model` on a fixed input, for each ONNX Runtime thread setting.
pub fn outputs_by_thread_count(model: &std::path::Path, threads: &[usize]) -> Vec<Vec<u32>> {
    threads
        .iter()
        .map(|&threads| {
            let mut m = Model::load(
                model,
                &InferenceOptions {
                    threads,
                    ..Default::default()
                },
            )
            .unwrap();
            let n = m.spec().input_len();
            let input: Vec<f32> = (0..n)
                .map(|i| ((i * 7919) % 251) as f32 / 125.0 - 1.0)
                .collect();
            let mut out = Vec::new();
            m.run(&input, &mut out).unwrap();
            out.iter().map(|v| v.to_bits()).collect()
        })
        .collect()
}

pub fn pipeline(name: &str, threads: usize) -> Pipeline {
    Pipeline::new(load(name, threads), PipelineOptions::default())
}

/// A mono8 image of a bright (230) filled ellipse on a dark (20) background.
pub fn ellipse_pixels(w: u32, h: u32, c: (f64, f64), axes: (f64, f64), angle: f64) -> Vec<u8> {
    let (s, co) = angle.sin_cos();
    let mut v = Vec::with_capacity((w * h) as usize);
    for y in 0..h {
        for x in 0..w {
            let (dx, dy) = (x as f64 - c.0, y as f64 - c.1);
            let (u, t) = (co * dx + s * dy, -s * dx + co * dy);
            let inside = (u / axes.0).powi(2) + (t / axes.1).powi(2) <= 1.0;
            v.push(if inside { 230 } else { 20 });
        }
    }
    v
}

pub fn header(i: u32) -> Header {
    Header::new(
        Time::new(1_700_000_000 + i as i32, 1_000 * i),
        "camera_optical",
    )
}

pub fn ellipse_image(i: u32, w: u32, h: u32, c: (f64, f64)) -> Image {
    Image::mono8(header(i), w, h, ellipse_pixels(w, h, c, (18.0, 10.0), 0.3))
}

/// `recordings/tumbling.mcap` copied to `path` with every `CameraInfo` changed by `edit` (the
/// other messages as they are), up to its first `images` images.
pub fn with_camera_info(
    path: &std::path::Path,
    images: Option<usize>,
    edit: impl Fn(&mut gaussloc::msgs::CameraInfo),
) {
    use gaussloc::recording::{RecordingReader, RecordingWriter};
    let input = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("recordings/tumbling.mcap");
    let mut w = RecordingWriter::create(path).unwrap();
    let mut copier = Copier::default();
    let mut seen = 0;
    for m in RecordingReader::open(&input).unwrap() {
        let m = m.unwrap();
        if m.topic == "/camera/image_raw" {
            seen += 1;
            if images.is_some_and(|n| seen > n) {
                break;
            }
        }
        if m.topic == "/camera/camera_info" {
            let t = copier.topic(&mut w, &m);
            let mut info: gaussloc::msgs::CameraInfo = m.decode().unwrap();
            edit(&mut info);
            w.write(&t, m.log_time, m.publish_time, &info).unwrap();
        } else {
            copier.copy(&mut w, &m);
        }
    }
    w.finish().unwrap();
}

/// `recordings/tumbling.mcap`'s first `images` frames with the camera poses on TF instead of `/camera/pose`:
/// a static mount of the camera's optical frame (the images' `frame_id`) on a `chaser` body
/// frame, and the body's pose in the target frame on `/tf`, each written after the next image
/// (so every ellipse waits for its transform, as on a live stack). Returns the target frame.
pub fn with_tf_poses(path: &std::path::Path, images: usize) -> String {
    use gaussloc::msgs::{
        Header, Image, PoseStamped, Quaternion, TFMessage, Transform, TransformStamped, Vector3,
    };
    use gaussloc::recording::RecordingWriter;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    let input = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("recordings/tumbling.mcap");
    let mut w = RecordingWriter::create(path).unwrap();
    let mut copier = Copier::default();
    let tf = w
        .add_topic::<TFMessage>("/tf", &gaussloc::tf::TF_QOS)
        .unwrap();
    let tf_static = w
        .add_topic::<TFMessage>("/tf_static", &gaussloc::tf::TF_STATIC_QOS)
        .unwrap();
    // The camera's optical frame on the body: ROS's optical convention (z forward, x right)
    // from a body whose x is forward, and an offset.
    let mount = Isometry3::from_parts(
        Translation3::new(0.1, -0.2, 0.3),
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(0.5, -0.5, 0.5, -0.5)),
    );
    let to_msg = |parent: &str, child: &str, stamp, iso: &Isometry3<f64>| TransformStamped {
        header: Header {
            stamp,
            frame_id: parent.into(),
        },
        child_frame_id: child.into(),
        transform: Transform {
            translation: Vector3::new(iso.translation.x, iso.translation.y, iso.translation.z),
            rotation: Quaternion::new(
                iso.rotation.i,
                iso.rotation.j,
                iso.rotation.k,
                iso.rotation.w,
            ),
        },
    };
    let (mut seen, mut camera_frame, mut target_frame) = (0, None::<String>, String::new());
    let mut delayed: Vec<(u64, TFMessage)> = Vec::new();
    for m in gaussloc::recording::RecordingReader::open(&input).unwrap() {
        let m = m.unwrap();
        match m.topic.as_str() {
            "/camera/pose" => {
                let p: PoseStamped = m.decode().unwrap();
                target_frame.clone_from(&p.header.frame_id);
                let o = p.pose.orientation;
                let camera = Isometry3::from_parts(
                    Translation3::new(p.pose.position.x, p.pose.position.y, p.pose.position.z),
                    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(o.w, o.x, o.y, o.z)),
                );
                let body = camera * mount.inverse();
                delayed.push((
                    m.log_time,
                    TFMessage {
                        transforms: vec![to_msg(&target_frame, "chaser", p.header.stamp, &body)],
                    },
                ));
                continue;
            }
            "/camera/image_raw" => {
                seen += 1;
                if seen > images {
                    break;
                }
                let frame = m.decode::<Image>().unwrap().header.frame_id;
                if camera_frame.is_none() {
                    let fixed = TFMessage {
                        transforms: vec![to_msg(
                            "chaser",
                            &frame,
                            gaussloc::msgs::Time::default(),
                            &mount,
                        )],
                    };
                    w.write(&tf_static, m.log_time, m.log_time, &fixed).unwrap();
                }
                camera_frame = Some(frame);
            }
            _ => {}
        }
        copier.copy(&mut w, &m);
        if m.topic == "/camera/image_raw" {
            // The transforms received before this image go out after it.
            for (_, d) in delayed.drain(..) {
                w.write(&tf, m.log_time, m.publish_time, &d).unwrap();
            }
        }
    }
    // (A pose recorded after the last image kept.)
    for (log_time, d) in delayed {
        w.write(&tf, log_time, log_time, &d).unwrap();
    }
    w.finish().unwrap();
    target_frame
}

/// Copies recorded messages into another recording, each topic added (with its recorded schema
/// and a reliable QoS) the first time it is seen.
#[derive(Default)]
pub struct Copier {
    topics: std::collections::BTreeMap<String, gaussloc::recording::TopicId>,
}

impl Copier {
    /// `m`'s topic in `w`.
    pub fn topic(
        &mut self,
        w: &mut gaussloc::recording::RecordingWriter,
        m: &gaussloc::recording::RecordedMessage,
    ) -> gaussloc::recording::TopicId {
        *self.topics.entry(m.topic.clone()).or_insert_with(|| {
            let def = gaussloc::msgs::descriptor_by_name(&m.schema_name)
                .unwrap()
                .full_definition();
            w.add_topic_raw(
                &m.topic,
                &m.schema_name,
                &def,
                &gaussloc::qos::QosSpec::reliable(10),
            )
            .unwrap()
        })
    }

    /// Writes `m` with its log and publish times `shift_ns` later.
    pub fn copy_shifted(
        &mut self,
        w: &mut gaussloc::recording::RecordingWriter,
        m: &gaussloc::recording::RecordedMessage,
        shift_ns: u64,
    ) {
        let t = self.topic(w, m);
        w.write_raw(
            &t,
            m.log_time + shift_ns,
            m.publish_time + shift_ns,
            &m.data,
        )
        .unwrap();
    }

    /// Writes `m` with the log and publish times given.
    pub fn copy_at(
        &mut self,
        w: &mut gaussloc::recording::RecordingWriter,
        m: &gaussloc::recording::RecordedMessage,
        log_time: u64,
        publish_time: u64,
    ) {
        let t = self.topic(w, m);
        w.write_raw(&t, log_time, publish_time, &m.data).unwrap();
    }

    /// Writes `m` as it was recorded.
    pub fn copy(
        &mut self,
        w: &mut gaussloc::recording::RecordingWriter,
        m: &gaussloc::recording::RecordedMessage,
    ) {
        let t = self.topic(w, m);
        w.write_raw(&t, m.log_time, m.publish_time, &m.data)
            .unwrap();
    }
}

/// `input` re-written in uncompressed chunks of about `chunk_size` bytes, so that a file cut
/// part-way (a recorder that crashed) keeps whole chunks, and frames, before the cut.
pub fn rechunked(input: &std::path::Path, output: &std::path::Path, chunk_size: u64) {
    use gaussloc::recording::{Compression, RecordingReader, RecordingWriter, WriterOptions};
    let options = WriterOptions {
        chunk_size,
        compression: Compression::None,
        ..Default::default()
    };
    let mut w = RecordingWriter::create_with_options(output, options).unwrap();
    let mut copier = Copier::default();
    for m in RecordingReader::open(input).unwrap() {
        copier.copy_shifted(&mut w, &m.unwrap(), 0);
    }
    w.finish().unwrap();
}

/// `input` played `passes` times in a row, as `ros2 bag play --loop` delivers it and a
/// recorder downstream records it: the messages unchanged (their header stamps start again at
/// each pass), their log and publish times shifted to follow on, 1 s apart.
pub fn looped(input: &std::path::Path, output: &std::path::Path, passes: u64) {
    use gaussloc::recording::{RecordingReader, RecordingWriter};
    let messages: Vec<_> = RecordingReader::open(input)
        .unwrap()
        .map(|m| m.unwrap())
        .collect();
    let first = messages.iter().map(|m| m.log_time).min().unwrap();
    let last = messages.iter().map(|m| m.log_time).max().unwrap();
    let span = last - first + 1_000_000_000;
    let mut w = RecordingWriter::create(output).unwrap();
    let mut copier = Copier::default();
    for pass in 0..passes {
        for m in &messages {
            copier.copy_shifted(&mut w, m, pass * span);
        }
    }
    w.finish().unwrap();
}

/// Each channel's `offered_qos_profiles` metadata of the MCAP file `bytes`, by topic.
pub fn channel_qos(bytes: &[u8]) -> std::collections::BTreeMap<String, String> {
    let summary = mcap::Summary::read(bytes).unwrap().unwrap();
    (summary.channels.values())
        .map(|c| (c.topic.clone(), c.metadata["offered_qos_profiles"].clone()))
        .collect()
}
