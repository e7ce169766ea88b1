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
    eprintln!(
        "SKIPPED: ONNX Runtime (libonnxruntime.so) not found; looked in {}. Run scripts/setup_python.sh or set ORT_DYLIB_PATH.",
        searched.join(", ")
    );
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
    let mut topics = std::collections::BTreeMap::new();
    let mut seen = 0;
    for m in RecordingReader::open(&input).unwrap() {
        let m = m.unwrap();
        if m.topic == "/camera/image_raw" {
            seen += 1;
            if images.is_some_and(|n| seen > n) {
                break;
            }
        }
        let def = gaussloc::msgs::descriptor_by_name(&m.schema_name)
            .unwrap()
            .full_definition();
        let t = *topics.entry(m.topic.clone()).or_insert_with(|| {
            w.add_topic_raw(
                &m.topic,
                &m.schema_name,
                &def,
                &gaussloc::qos::QosSpec::reliable(10),
            )
            .unwrap()
        });
        if m.topic == "/camera/camera_info" {
            let mut info: gaussloc::msgs::CameraInfo = m.decode().unwrap();
            edit(&mut info);
            w.write(&t, m.log_time, m.publish_time, &info).unwrap();
        } else {
            w.write_raw(&t, m.log_time, m.publish_time, &m.data)
                .unwrap();
        }
    }
    w.finish().unwrap();
}
