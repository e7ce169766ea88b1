//! Replay: a recording generated here → MCAP with one ellipse per image at the same stamps,
//! metrics against ground truth, bad frames skipped, identical bytes across runs and threads.

mod common;

use std::path::Path;

use common::{ellipse_image, header, ort_available, pipeline};
use gaussloc::msgs::{CompressedImage, Detection2DArray, GaussianEllipse, Image, ImageMarker};
use gaussloc::qos::QosSpec;
use gaussloc::recording::{RecordingReader, RecordingWriter};
use gaussloc::replay::{ReplayConfig, replay};

const N: u32 = 6;

fn make_recording(path: &Path) {
    let mut w = RecordingWriter::create(path).unwrap();
    let img = w
        .add_topic::<Image>("/camera/image_raw", &QosSpec::sensor_data())
        .unwrap();
    let gt = w
        .add_topic::<GaussianEllipse>("/gaussloc/ground_truth", &QosSpec::reliable(10))
        .unwrap();
    let other = w
        .add_topic::<CompressedImage>("/other", &QosSpec::reliable(10))
        .unwrap();
    for i in 0..N {
        let c = (60.0 + 30.0 * i as f64, 50.0 + 10.0 * i as f64);
        let t = 1_000_000_000 * (i as u64 + 1);
        let mut frame = ellipse_image(i, 320, 200, c);
        if i == 2 {
            frame.data.truncate(10); // a bad frame
        }
        w.write(&img, t + 5, t, &frame).unwrap();
        // The filled ellipse (axes 18, 10) has the covariance of a uniform ellipse: a²/4.
        let (s, co) = 0.3f64.sin_cos();
        let (l1, l2) = (18.0f64.powi(2) / 4.0, 10.0f64.powi(2) / 4.0);
        let cov = [
            l1 * co * co + l2 * s * s,
            (l1 - l2) * s * co,
            (l1 - l2) * s * co,
            l1 * s * s + l2 * co * co,
        ];
        let truth = GaussianEllipse::from_gaussian(header(i), [c.0, c.1], cov, 1.0, 320, 200);
        w.write(&gt, t + 6, t, &truth).unwrap();
        w.write(&other, t + 7, t, &CompressedImage::default())
            .unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn replay_writes_one_ellipse_per_image() {
    if !ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in.mcap");
    make_recording(&input);
    let out = dir.path().join("out.mcap");
    let mut p = pipeline("gray_letterbox.onnx", 1);
    let mut lines = Vec::new();
    let report = replay(&input, &out, &mut p, &ReplayConfig::default(), |f| {
        lines.push(gaussloc::replay::frame_line(f))
    })
    .unwrap();
    assert_eq!(report.frames, N as u64);
    assert_eq!(report.written, N as u64 - 1);
    assert_eq!(report.failures.len(), 1);
    assert_eq!(report.unstamped, 0);
    assert_eq!(report.failures[0].0, header(2).header_stamp());
    assert!(
        lines[2].starts_with("error: frame 2 stamp 1700000002.000002000"),
        "{}",
        lines[2]
    );
    let (metrics, unevaluated) = report.metrics.unwrap();
    assert_eq!((metrics.iou.count, unevaluated), (N as usize - 1, 0));
    assert!(metrics.iou.mean > 0.3, "{metrics:?}");
    // The true centres against the published centre covariance: this model has no centre
    // uncertainty, so it is Σ, a loose bound (well under the NEES of 2 of an honest one).
    let centre = report.centre_coverage.unwrap();
    assert_eq!(centre.frames, N as usize - 1);
    assert!(
        centre.mean_nees > 0.0 && centre.mean_nees < 1.0,
        "{centre:?}"
    );
    assert_eq!(centre.within[2], 1.0, "{centre:?}");

    let msgs: Vec<_> = RecordingReader::open(&out)
        .unwrap()
        .map(|m| m.unwrap())
        .collect();
    // Each ellipse, then the same as an image marker and as detections, at the image's times.
    assert_eq!(msgs.len(), 3 * (N as usize - 1));
    let mut k = 0;
    for i in 0..N {
        if i == 2 {
            continue;
        }
        let (m, marker, detections) = (&msgs[k], &msgs[k + 1], &msgs[k + 2]);
        k += 3;
        let t = 1_000_000_000 * (i as u64 + 1);
        assert_eq!(
            (m.topic.as_str(), m.log_time, m.publish_time),
            ("/gaussloc/ellipse", t + 5, t)
        );
        let e: GaussianEllipse = m.decode().unwrap();
        assert_eq!(e.header, header(i));
        assert_eq!(
            (marker.topic.as_str(), marker.log_time, marker.publish_time),
            ("/gaussloc/image_marker", t + 5, t)
        );
        assert_eq!(
            marker.decode::<ImageMarker>().unwrap(),
            gaussloc::debug_image::image_marker(&e)
        );
        assert_eq!(
            (
                detections.topic.as_str(),
                detections.log_time,
                detections.publish_time
            ),
            ("/gaussloc/detections", t + 5, t)
        );
        assert_eq!(
            detections.decode::<Detection2DArray>().unwrap(),
            // This model has no centre uncertainty: the pose's covariance is Σ.
            Detection2DArray::from_ellipse(&e, e.covariance, "target")
        );
        let c = (60.0 + 30.0 * i as f64, 50.0 + 10.0 * i as f64);
        assert!(
            (e.mean[0] - c.0).abs() < 8.0 && (e.mean[1] - c.1).abs() < 8.0,
            "{e:?}"
        );
    }
}

/// A camera driver that sets no stamp: the replay counts its images stamped 0 (the CLI warns
/// of it), and still processes them.
#[test]
fn replay_counts_the_images_stamped_0() {
    if !ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in.mcap");
    let mut w = RecordingWriter::create(&input).unwrap();
    let img = w
        .add_topic::<Image>("/camera/image_raw", &QosSpec::sensor_data())
        .unwrap();
    for i in 0..4u32 {
        let mut frame = ellipse_image(i, 320, 200, (100.0, 80.0));
        if i != 1 {
            frame.header.stamp = gaussloc::msgs::Time::default();
        }
        let t = 1_000_000_000 * u64::from(i + 1);
        w.write(&img, t, t, &frame).unwrap();
    }
    w.finish().unwrap();
    let mut p = pipeline("gray_letterbox.onnx", 1);
    let out = dir.path().join("out.mcap");
    let report = replay(&input, &out, &mut p, &ReplayConfig::default(), |_| {}).unwrap();
    assert_eq!((report.frames, report.written, report.unstamped), (4, 4, 3));
}

#[test]
fn replay_without_image_markers_and_detections_writes_only_the_ellipses() {
    if !ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in.mcap");
    make_recording(&input);
    let out = dir.path().join("out.mcap");
    let config = ReplayConfig {
        image_marker_topic: None,
        detections_topic: None,
        ..ReplayConfig::default()
    };
    let mut p = pipeline("gray_letterbox.onnx", 1);
    replay(&input, &out, &mut p, &config, |_| {}).unwrap();
    let topics: Vec<String> = RecordingReader::open(&out)
        .unwrap()
        .map(|m| m.unwrap().topic)
        .collect();
    assert_eq!(topics, vec!["/gaussloc/ellipse"; N as usize - 1]);
}

#[test]
fn replay_bytes_are_identical_across_runs_and_threads() {
    if !ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in.mcap");
    make_recording(&input);
    // Same file name in different folders: rosbag2's metadata records the file name.
    let run = |name: &str, threads| {
        let sub = dir.path().join(name);
        std::fs::create_dir_all(&sub).unwrap();
        let out = sub.join("out.mcap");
        let mut p = pipeline("gray_letterbox.onnx", threads);
        replay(&input, &out, &mut p, &ReplayConfig::default(), |_| {}).unwrap();
        std::fs::read(out).unwrap()
    };
    let a = run("a", 1);
    assert_eq!(a, run("b", 1));
    assert_eq!(a, run("c", 2));
    assert_eq!(a, run("d", 0));
}

#[test]
fn replay_refuses_to_overwrite_its_input() {
    if !ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in.mcap");
    make_recording(&input);
    let mut p = pipeline("gray_letterbox.onnx", 1);
    assert!(replay(&input, &input, &mut p, &ReplayConfig::default(), |_| {}).is_err());
    assert!(RecordingReader::open(&input).unwrap().all(|m| m.is_ok()));
    // Another name of the same file (a hard link, a symbolic link) is the input too.
    let bytes = std::fs::read(&input).unwrap();
    let hard = dir.path().join("hard.mcap");
    std::fs::hard_link(&input, &hard).unwrap();
    let soft = dir.path().join("soft.mcap");
    std::os::unix::fs::symlink(&input, &soft).unwrap();
    for other in [&hard, &soft] {
        let e = replay(&input, other, &mut p, &ReplayConfig::default(), |_| {}).unwrap_err();
        assert!(e.to_string().contains("is the input"), "{e}");
    }
    assert_eq!(std::fs::read(&input).unwrap(), bytes);
}

/// A recording cut short (a recorder that crashed): the frames before the cut are processed,
/// written and reported, and the report says why it stops; a file that holds no message at
/// all is an error that leaves an earlier output as it was, and no partial file behind.
#[test]
fn replay_keeps_what_comes_before_a_truncation() {
    if !ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in.mcap");
    make_recording(&input);
    let bytes = std::fs::read(&input).unwrap();
    let mut p = pipeline("gray_letterbox.onnx", 1);
    let out = dir.path().join("out.mcap");
    let full = replay(&input, &out, &mut p, &ReplayConfig::default(), |_| {}).unwrap();
    assert!(full.input_errors.is_empty());
    let whole = std::fs::read(&out).unwrap();
    // Small uncompressed chunks (the images fill the file), so that a cut half way leaves
    // whole chunks, and frames, before it.
    let chunked = dir.path().join("chunked.mcap");
    common::rechunked(&input, &chunked, 1024);
    let cut = dir.path().join("cut.mcap");
    let chunked_bytes = std::fs::read(&chunked).unwrap();
    std::fs::write(&cut, &chunked_bytes[..chunked_bytes.len() / 2]).unwrap();
    let report = replay(&cut, &out, &mut p, &ReplayConfig::default(), |_| {}).unwrap();
    // A file cut short has no chunk index to read on with: one error, where it ends.
    assert_eq!(report.input_errors.len(), 1, "{:?}", report.input_errors);
    let why = &report.input_errors[0];
    assert!(why.contains("truncated"), "{why}");
    assert!(
        report.frames > 0 && report.frames < full.frames,
        "{} of {}",
        report.frames,
        full.frames
    );
    assert!(report.metrics.is_some());
    // The output is a complete recording of what was read.
    let written = RecordingReader::open(&out)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.topic == "/gaussloc/ellipse")
        .count();
    assert_eq!(written as u64, report.written);
    assert!(gaussloc::recording::summary(&out).is_ok());
    // Not a recording at all: an error; the earlier output stays, and nothing else is left.
    std::fs::write(&out, &whole).unwrap();
    for junk in [&b""[..], &bytes[..40]] {
        let bad = dir.path().join("bad.mcap");
        std::fs::write(&bad, junk).unwrap();
        assert!(replay(&bad, &out, &mut p, &ReplayConfig::default(), |_| {}).is_err());
        assert_eq!(std::fs::read(&out).unwrap(), whole);
    }
    let mut names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            "bad.mcap",
            "chunked.mcap",
            "cut.mcap",
            "in.mcap",
            "out.mcap"
        ]
    );
}

/// Two recordings joined end to end carry every stamp twice: the replay cannot tell which
/// prediction goes with which truth, so it scores none of them and says which; a ground-truth
/// message that does not decode is named, not dropped in silence.
#[test]
fn replay_reports_repeated_stamps_and_bad_ground_truth() {
    if !ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in.mcap");
    make_recording(&input);
    // The same recording twice over: the same messages again, no ambiguity.
    let twice = dir.path().join("twice.mcap");
    common::looped(&input, &twice, 2);
    let mut p = pipeline("gray_letterbox.onnx", 1);
    let out = dir.path().join("out.mcap");
    let report = replay(&twice, &out, &mut p, &ReplayConfig::default(), |_| {}).unwrap();
    assert_eq!(report.written, 2 * (N as u64 - 1));
    assert!(report.ambiguous_stamps.is_empty());
    assert_eq!(report.metrics.unwrap().0.iou.count, N as usize - 1);
    // Then another recording of the same stamps (its truths 5 px off): not one of them can be
    // paired.
    let joined = dir.path().join("joined.mcap");
    {
        let messages: Vec<_> = RecordingReader::open(&input)
            .unwrap()
            .map(|m| m.unwrap())
            .collect();
        let mut w = RecordingWriter::create(&joined).unwrap();
        let mut copier = common::Copier::default();
        for m in &messages {
            copier.copy_shifted(&mut w, m, 0);
        }
        for m in &messages {
            let mut m = m.clone();
            if m.topic == "/gaussloc/ground_truth" {
                let mut truth: GaussianEllipse = m.decode().unwrap();
                truth.mean[0] += 5.0;
                m.data = gaussloc::msgs::encode(&truth);
            }
            copier.copy_shifted(&mut w, &m, 100_000_000_000);
        }
        w.finish().unwrap();
    }
    let report = replay(&joined, &out, &mut p, &ReplayConfig::default(), |_| {}).unwrap();
    assert_eq!(report.ambiguous_stamps.len(), N as usize);
    assert_eq!(report.ambiguous_stamps[0], header(0).header_stamp());
    let (metrics, _) = report.metrics.unwrap();
    assert_eq!(metrics.iou.count, 0);
    // One ground-truth message cut to 20 bytes.
    let damaged = dir.path().join("damaged.mcap");
    {
        let mut w = RecordingWriter::create(&damaged).unwrap();
        let mut copier = common::Copier::default();
        let mut seen = 0;
        for m in RecordingReader::open(&input).unwrap() {
            let mut m = m.unwrap();
            if m.topic == "/gaussloc/ground_truth" {
                seen += 1;
                if seen == 2 {
                    m.data.truncate(20);
                }
            }
            copier.copy_shifted(&mut w, &m, 0);
        }
        w.finish().unwrap();
    }
    let report = replay(&damaged, &out, &mut p, &ReplayConfig::default(), |_| {}).unwrap();
    assert!(report.ambiguous_stamps.is_empty());
    assert_eq!(report.ground_truth, N as u64 - 1);
    assert_eq!(report.ground_truth_failures.len(), 1);
    let (_, why) = &report.ground_truth_failures[0];
    assert!(why.contains("/gaussloc/ground_truth"), "{why}");
    assert_eq!(report.metrics.unwrap().0.iou.count, N as usize - 2);
}

trait Stamp {
    fn header_stamp(&self) -> gaussloc::msgs::Time;
}

impl Stamp for gaussloc::msgs::Header {
    fn header_stamp(&self) -> gaussloc::msgs::Time {
        self.stamp
    }
}

#[test]
fn replay_reads_the_compressed_topic_when_enabled() {
    if !ort_available() {
        return;
    }
    use image::ImageEncoder;
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in.mcap");
    let mut w = RecordingWriter::create(&input).unwrap();
    let raw = w
        .add_topic::<Image>("/camera/image_raw", &QosSpec::sensor_data())
        .unwrap();
    let comp = w
        .add_topic::<CompressedImage>("/camera/image_raw/compressed", &QosSpec::sensor_data())
        .unwrap();
    let gt = w
        .add_topic::<GaussianEllipse>("/gaussloc/ground_truth", &QosSpec::reliable(10))
        .unwrap();
    for i in 0..3 {
        let img = ellipse_image(i, 200, 150, (60.0 + 30.0 * i as f64, 70.0));
        let mut png = Vec::new();
        image::codecs::png::PngEncoder::new(&mut png)
            .write_image(&img.data, 200, 150, image::ExtendedColorType::L8)
            .unwrap();
        let t = 10 + i as u64;
        w.write(&raw, t, t, &img).unwrap();
        let c = CompressedImage {
            header: img.header.clone(),
            format: "png".into(),
            data: png,
        };
        w.write(&comp, t, t, &c).unwrap();
        let centre = [60.0 + 30.0 * i as f64, 70.0];
        let truth = GaussianEllipse::from_gaussian(
            header(i),
            centre,
            [81.0, 0.0, 0.0, 25.0],
            1.0,
            200,
            150,
        );
        // The first truth delivered twice (a transient-local redelivery): still one truth.
        for _ in 0..1 + usize::from(i == 0) {
            w.write(&gt, t, t, &truth).unwrap();
        }
    }
    w.finish().unwrap();
    let config = ReplayConfig {
        compressed_topic: Some("/camera/image_raw/compressed".into()),
        ..ReplayConfig::default()
    };
    let out = dir.path().join("out.mcap");
    let mut p = pipeline("gray_letterbox.onnx", 1);
    let mut topics = Vec::new();
    let report = replay(&input, &out, &mut p, &config, |f| {
        topics.push(f.topic.clone())
    })
    .unwrap();
    assert_eq!((report.frames, report.written), (6, 6));
    // A raw and a compressed image of one stamp are one frame: every frame is scored.
    assert!(
        report.ambiguous_stamps.is_empty(),
        "{:?}",
        report.ambiguous_stamps
    );
    assert_eq!(report.metrics.as_ref().unwrap().0.iou.count, 3);
    assert!(topics.iter().filter(|t| t.ends_with("compressed")).count() == 3);
    let e: Vec<GaussianEllipse> = RecordingReader::open(&out)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.topic == "/gaussloc/ellipse")
        .map(|m| m.decode().unwrap())
        .collect();
    assert_eq!(e.len(), 6);
    // Lossless PNG: each compressed frame gives exactly its raw frame's ellipse.
    for pair in e.chunks(2) {
        assert_eq!(pair[0], pair[1]);
    }
}

/// Three frames through a `plumb_bob` lens of radial coefficient `k1` (160×100, f = 100 px):
/// the `CameraInfo`, an image of a filled ellipse near the right edge, and as ground truth that
/// ellipse's Gaussian undistorted (the pinhole truth the simulator writes). Returns the truths
/// and how far the lens moved each centre (px).
fn lens_recording(input: &Path, k1: f64) -> (Vec<GaussianEllipse>, Vec<f64>) {
    use gaussloc::estimator::camera_from_camera_info;
    use gaussloc::geometry::Gaussian2;
    use gaussloc::msgs::CameraInfo;
    let (w, h) = (160, 100);
    let mut info = CameraInfo::pinhole(header(0), w, h, 100.0, 100.0, 79.5, 49.5);
    info.d = vec![k1, 0.0, 0.0, 0.0, 0.0];
    let lens = camera_from_camera_info(&info, false).unwrap();
    let mut writer = RecordingWriter::create(input).unwrap();
    let info_topic = writer
        .add_topic::<CameraInfo>("/camera/camera_info", &QosSpec::reliable(10))
        .unwrap();
    let img = writer
        .add_topic::<Image>("/camera/image_raw", &QosSpec::sensor_data())
        .unwrap();
    let gt = writer
        .add_topic::<GaussianEllipse>("/gaussloc/ground_truth", &QosSpec::reliable(10))
        .unwrap();
    let (mut truths, mut moved) = (Vec::new(), Vec::new());
    for i in 0..3u32 {
        let c = (118.0 + 4.0 * i as f64, 72.0);
        let t = i as u64 * 1_000_000_000;
        let frame_info = CameraInfo {
            header: header(i),
            ..info.clone()
        };
        writer.write(&info_topic, t, t, &frame_info).unwrap();
        writer
            .write(&img, t, t, &ellipse_image(i, w, h, c))
            .unwrap();
        // The drawn ellipse's Gaussian (a uniform disc of semi-axes 18 × 10 turned by 0.3 rad
        // has the covariance of semi-axes 9 × 5), undistorted: the pinhole truth.
        let (s, co) = 0.3f64.sin_cos();
        let r = nalgebra::Matrix2::new(co, -s, s, co);
        let cov = r * nalgebra::Matrix2::new(81.0, 0.0, 0.0, 25.0) * r.transpose();
        let drawn = Gaussian2::from_arrays(
            [c.0, c.1],
            [[cov[(0, 0)], cov[(0, 1)]], [cov[(1, 0)], cov[(1, 1)]]],
        )
        .unwrap();
        // (Outside the lens model's field, the drawn one: no prediction there can be scored.)
        let u = lens.undistort(&drawn).unwrap_or(drawn);
        let uc = u.covariance;
        let truth = GaussianEllipse::from_gaussian(
            header(i),
            [u.mean.x, u.mean.y],
            [uc[(0, 0)], uc[(0, 1)], uc[(1, 0)], uc[(1, 1)]],
            1.0,
            w,
            h,
        );
        moved.push((u.mean - drawn.mean).norm());
        writer.write(&gt, t, t, &truth).unwrap();
        truths.push(truth);
    }
    writer.finish().unwrap();
    (truths, moved)
}

/// Through a lens (a `plumb_bob` `CameraInfo`), the ground truth (the simulator's) is the
/// pinhole projection while the network sees the distorted image: each prediction is
/// undistorted through the lens before it is scored, as the estimator does before it
/// triangulates. Here the image shows the distorted ellipse, the truth is its undistorted
/// Gaussian: scored as they come, the lens's displacement (about 6 px) would be the error.
#[test]
fn predictions_are_undistorted_before_they_are_scored_against_a_pinhole_truth() {
    use gaussloc::replay::evaluate;
    if !ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("lens.mcap");
    let (truths, moved) = lens_recording(&input, -0.4);
    assert!(
        moved.iter().all(|&m| m > 5.0),
        "the lens moves them {moved:?}"
    );
    let out = dir.path().join("out.mcap");
    let mut p = pipeline("gray_letterbox.onnx", 1);
    let report = replay(&input, &out, &mut p, &ReplayConfig::default(), |_| {}).unwrap();
    assert_eq!(report.scored_undistorted, 3);
    let (scored, unevaluated) = report.metrics.unwrap();
    assert_eq!((scored.mhd.count, unevaluated), (3, 0));
    // The same predictions scored as they come, in the image's pixels.
    let predicted: Vec<GaussianEllipse> = RecordingReader::open(&out)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.topic == "/gaussloc/ellipse")
        .map(|m| m.decode().unwrap())
        .collect();
    assert_eq!(predicted.len(), 3);
    let raw: Vec<f64> = predicted
        .iter()
        .zip(&truths)
        .map(|(p, t)| evaluate(p, t).unwrap().mhd)
        .collect();
    let raw_mean = raw.iter().sum::<f64>() / 3.0;
    // (Measured: 4.86 px against 8.75 px; what is left is the fixture model's own shape error.)
    assert!(
        scored.mhd.mean < 0.7 * raw_mean,
        "undistorted {:.2} px against {raw_mean:.2} px as they come",
        scored.mhd.mean
    );
}

/// A prediction the lens model cannot undistort (a strong lens, k1 = −0.6, near the image's
/// edge, where its inversion does not converge) has no pinhole ellipse to score: it counts as
/// unevaluated, not as scored in the image's pixels.
#[test]
fn a_prediction_outside_the_lens_model_is_unevaluated() {
    if !ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("lens.mcap");
    lens_recording(&input, -0.6);
    let out = dir.path().join("out.mcap");
    let mut p = pipeline("gray_letterbox.onnx", 1);
    let report = replay(&input, &out, &mut p, &ReplayConfig::default(), |_| {}).unwrap();
    assert_eq!(report.written, 3);
    assert_eq!(report.scored_undistorted, 0);
    let (scored, unevaluated) = report.metrics.unwrap();
    assert_eq!((scored.mhd.count, unevaluated), (0, 3));
}
