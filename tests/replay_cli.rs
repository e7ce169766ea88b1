//! `gaussloc replay` from the command line: output file, per-frame lines, the error line of a
//! bad frame, the metrics table, and the model error.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use common::{ellipse_image, header, model_path, ort_available};
use gaussloc::msgs::{GaussianEllipse, Image};
use gaussloc::qos::QosSpec;
use gaussloc::recording::{RecordingReader, RecordingWriter};

/// A 3-frame recording (frame 1 in an unsupported encoding) with ground truth, and a params file.
fn write_input(dir: &Path) -> (PathBuf, PathBuf) {
    let input = dir.join("in.mcap");
    let mut w = RecordingWriter::create(&input).unwrap();
    let img = w
        .add_topic::<Image>("/cam/image", &QosSpec::sensor_data())
        .unwrap();
    let gt = w
        .add_topic::<GaussianEllipse>("/gaussloc/ground_truth", &QosSpec::reliable(10))
        .unwrap();
    for i in 0..3u32 {
        let mut f = ellipse_image(i, 160, 100, (50.0 + 20.0 * i as f64, 50.0));
        if i == 1 {
            f.encoding = "yuv422".into();
        }
        w.write(&img, i as u64, i as u64, &f).unwrap();
        let truth = GaussianEllipse::from_gaussian(
            header(i),
            [50.0 + 20.0 * i as f64, 50.0],
            [70.0, 15.0, 15.0, 30.0],
            1.0,
            160,
            100,
        );
        w.write(&gt, i as u64, i as u64, &truth).unwrap();
    }
    w.finish().unwrap();
    let params = dir.join("p.yaml");
    std::fs::write(
        &params,
        "gaussloc:\n  ros__parameters:\n    image_topic: /cam/image\n    threads: 1\n",
    )
    .unwrap();
    (input, params)
}

/// `gaussloc replay INPUT --output OUT` with the params file and the test fixture model.
fn replay_to(input: &Path, params: &Path, out: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_gaussloc"));
    c.arg("replay")
        .arg(input)
        .arg("--output")
        .arg(out)
        .arg("--params-file")
        .arg(params)
        .arg("--model")
        .arg(model_path("gray_letterbox.onnx"))
        .arg("--no-progress");
    c
}

/// Runs a command: its exit status, standard output and standard error.
fn outcome(mut command: Command) -> (std::process::ExitStatus, String, String) {
    let o = command.output().unwrap();
    let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    (o.status, text(&o.stdout), text(&o.stderr))
}

/// The test input re-written in small uncompressed chunks (each image in one of its own, so
/// that a cut or a damaged chunk leaves whole frames around it): its path, its bytes and the
/// params file.
fn chunked_input(dir: &Path) -> (PathBuf, Vec<u8>, PathBuf) {
    let (input, params) = write_input(dir);
    let chunked = dir.join("chunked.mcap");
    common::rechunked(&input, &chunked, 512);
    let bytes = std::fs::read(&chunked).unwrap();
    (chunked, bytes, params)
}

#[test]
fn replay_command() {
    if !ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (input, params) = write_input(dir.path());
    let out = dir.path().join("out.mcap");
    let (status, stdout, stderr) = outcome(replay_to(&input, &params, &out));
    assert!(status.success(), "{stderr}");
    assert!(
        stdout.contains("frame 0 stamp 1700000000.000000000: mean"),
        "{stdout}"
    );
    assert!(stderr.contains("error: frame 1 stamp 1700000001.000001000 (/cam/image): unsupported image encoding \"yuv422\""), "{stderr}");
    assert!(
        stdout.contains("| IoU (↑) |") && stdout.contains("| gaussloc | 2 |"),
        "{stdout}"
    );
    assert!(
        stdout.contains("centre errors against the published centre covariance (2 frames): "),
        "{stdout}"
    );
    assert!(stderr.contains("3 frames, 2 ellipses written"), "{stderr}");
    assert_eq!(ellipses_in(&out), 2);

    let o = Command::new(env!("CARGO_BIN_EXE_gaussloc"))
        .arg("replay")
        .arg(&input)
        .args(["--model", "/nonexistent/model.onnx"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("model file /nonexistent/model.onnx not found")
    );
}

/// `--rosbag2-version 8` writes the output's QoS as numbers (what Humble's `ros2 bag play`
/// reads) and changes nothing else: the same messages, byte for byte, as the default (9).
#[test]
fn rosbag2_version_8_changes_only_the_qos_form() {
    if !ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (input, params) = write_input(dir.path());
    let (out8, out9) = (dir.path().join("out8.mcap"), dir.path().join("out9.mcap"));
    let mut c = replay_to(&input, &params, &out8);
    c.args(["--rosbag2-version", "8", "--quiet"]);
    let (status, _, stderr) = outcome(c);
    assert!(status.success(), "{stderr}");
    let mut c = replay_to(&input, &params, &out9);
    c.args(["--rosbag2-version", "9", "--quiet"]);
    let (status, _, stderr) = outcome(c);
    assert!(status.success(), "{stderr}");
    let messages = |p: &Path| -> Vec<(String, u64, Vec<u8>)> {
        (RecordingReader::open(p).unwrap())
            .map(|m| m.unwrap())
            .map(|m| (m.topic, m.log_time, m.data))
            .collect()
    };
    assert_eq!(messages(&out8), messages(&out9));
    let qos = |p: &Path| -> Vec<String> {
        common::channel_qos(&std::fs::read(p).unwrap())
            .into_values()
            .collect()
    };
    assert!(
        qos(&out8).iter().all(|q| q.contains("  reliability: 1\n")),
        "{:?}",
        qos(&out8)
    );
    assert!(
        qos(&out9)
            .iter()
            .all(|q| q.contains("  reliability: reliable\n"))
    );

    let mut c = replay_to(&input, &params, &dir.path().join("bad.mcap"));
    c.args(["--rosbag2-version", "7"]);
    let (status, _, stderr) = outcome(c);
    assert_eq!(status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("expected 8 (Humble) or 9"), "{stderr}");
}

/// A recording cut short: the report covers what was read, the error says where it stops and
/// that the output holds it, and the exit status is a failure.
#[test]
fn a_truncated_recording_is_reported_and_fails_the_command() {
    if !ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (chunked, bytes, params) = chunked_input(dir.path());
    // Cut a few bytes past the chunk that holds the fourth message (frame 1's truth).
    let ends: Vec<u64> = RecordingReader::open(&chunked)
        .unwrap()
        .map(|m| m.unwrap().offset)
        .collect();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..ends[3] as usize + 10]).unwrap();
    let out = dir.path().join("out.mcap");
    let (status, stdout, stderr) = outcome(replay_to(&cut, &params, &out));
    assert!(!status.success(), "{stderr}");
    assert!(stdout.contains("| gaussloc | 1 |"), "{stdout}");
    assert!(
        stderr.contains("cut.mcap: corrupt or truncated recording")
            && stderr.contains("cut.mcap is damaged (1 read error): ")
            && stderr.contains("out.mcap holds everything that could be read"),
        "{stderr}"
    );
    // Frames 0 and 2 (frame 1's encoding is unsupported); frame 2's truth was cut off, hence
    // the one scored.
    assert_eq!(ellipses_in(&out), 2);
}

/// A damaged chunk in the middle of a recording costs its own frames only: the replay goes on
/// with the chunks after it (found through the file's chunk index), the error names the chunk,
/// and the exit status is a failure.
#[test]
fn a_damaged_chunk_costs_only_its_own_frames() {
    if !ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (_, mut bytes, params) = chunked_input(dir.path());
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    // Frame 0's image: the large chunk of log time 0.
    let frame0 = (summary.chunk_indexes.iter())
        .find(|c| c.message_start_time == 0 && c.chunk_length > 10_000)
        .expect("a chunk holding frame 0's image");
    bytes[(frame0.chunk_start_offset + frame0.chunk_length / 2) as usize] ^= 0x5a;
    let damaged = dir.path().join("damaged.mcap");
    std::fs::write(&damaged, &bytes).unwrap();
    let out = dir.path().join("out.mcap");
    let (status, stdout, stderr) = outcome(replay_to(&damaged, &params, &out));
    assert!(!status.success(), "{stderr}");
    let offset = frame0.chunk_start_offset;
    assert!(
        stderr.contains(&format!("damaged.mcap: damaged chunk at byte offset {offset} (messages logged 0.000000000 s to 0.000000000 s, on /cam/image)"))
            && stderr.contains("damaged.mcap is damaged (1 read error): ")
            && stderr.contains("out.mcap holds everything that could be read"),
        "{stderr}"
    );
    // Frame 2 (after the damage; frame 1's encoding is unsupported) is replayed and scored.
    assert!(stderr.contains("2 frames, 1 ellipses written"), "{stderr}");
    assert!(stdout.contains("| gaussloc | 1 |"), "{stdout}");
    assert_eq!(ellipses_in(&out), 1);
}

/// `gaussloc replay ... | head -1`: the reader closing standard output stops the frame lines,
/// not the replay (it used to panic in `println!`, ending the replay mid-recording).
#[test]
fn closed_stdout_still_writes_the_whole_output() {
    if !ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (input, params) = write_input(dir.path());
    let out = dir.path().join("out.mcap");
    let mut child = replay_to(&input, &params, &out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take()); // the reader is gone before the first line
    let o = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(stderr.contains("3 frames, 2 ellipses written"), "{stderr}");
    assert_eq!(ellipses_in(&out), 2);
}

/// `enabled: false` (a running node's pause switch) in the params file: the replay says it does
/// not apply and processes every frame, writing the same output as without it.
#[test]
fn enabled_false_does_not_pause_a_replay() {
    if !ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (input, params) = write_input(dir.path());
    let paused = dir.path().join("paused.yaml");
    std::fs::write(
        &paused,
        "gaussloc:\n  ros__parameters:\n    image_topic: /cam/image\n    threads: 1\n    enabled: false\n",
    )
    .unwrap();
    // (The same file name in two folders: rosbag2's metadata record names the file.)
    let (out_a, out_b) = (
        dir.path().join("a").join("out.mcap"),
        dir.path().join("b").join("out.mcap"),
    );
    let a = replay_to(&input, &params, &out_a).output().unwrap();
    let b = replay_to(&input, &paused, &out_b).output().unwrap();
    assert!(a.status.success() && b.status.success());
    let stderr = String::from_utf8_lossy(&b.stderr);
    assert!(
        stderr.contains("`enabled: false` pauses a running node only"),
        "{stderr}"
    );
    assert!(
        !String::from_utf8_lossy(&a.stderr).contains("pauses a running node"),
        "no note without it"
    );
    assert!(stderr.contains("3 frames, 2 ellipses written"), "{stderr}");
    assert_eq!(
        std::fs::read(&out_a).unwrap(),
        std::fs::read(&out_b).unwrap()
    );
}

/// `-p NAME:=VALUE`, as the node takes it: applied over the params file (here a topic), and a
/// parameter the node does not have, or a value of the wrong type, is an error naming it.
#[test]
fn param_overrides_apply_over_the_params_file() {
    if !ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (input, params) = write_input(dir.path());
    let out = dir.path().join("out.mcap");
    let o = replay_to(&input, &params, &out)
        .args(["-p", "detections_topic:=/chaser/detections", "-q"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let topics: Vec<String> = RecordingReader::open(&out)
        .unwrap()
        .map(|m| m.unwrap().topic)
        .collect();
    assert_eq!(
        topics.iter().filter(|t| *t == "/chaser/detections").count(),
        2
    );
    assert!(!topics.iter().any(|t| t == "/gaussloc/detections"));
    // After the file: the file's image topic replaced, so no image is found: an error (exit
    // status 1) that names the recording's image topics.
    let o = replay_to(&input, &params, &out)
        .args(["--param", "image_topic:=/none", "-q"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("error: no images on /none"), "{stderr}");
    assert!(
        stderr.contains("its image topics: /cam/image (sensor_msgs/msg/Image, 3 messages)"),
        "{stderr}"
    );
    for (bad, named) in [
        ("no_such_parameter:=1", "no_such_parameter"),
        ("threads:=many", "threads"),
        ("threads", "NAME:=VALUE"),
    ] {
        let o = replay_to(&input, &params, &out)
            .args(["-p", bad])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{bad}");
        assert!(stderr.contains(named), "{bad}: {stderr}");
    }
}

/// The number of ellipses in a replay's output (each also has its image marker).
fn ellipses_in(out: &std::path::Path) -> usize {
    let topics: Vec<String> = RecordingReader::open(out)
        .unwrap()
        .map(|m| m.unwrap().topic)
        .collect();
    let ellipses = topics.iter().filter(|t| *t == "/gaussloc/ellipse").count();
    assert_eq!(
        topics
            .iter()
            .filter(|t| *t == "/gaussloc/image_marker")
            .count(),
        ellipses
    );
    ellipses
}

/// A replay none of whose images gives an ellipse (here, all in an unsupported encoding)
/// exits with status 1 after its report, as one that finds no images does: an empty output is
/// not a result.
#[test]
fn a_replay_without_a_single_ellipse_fails() {
    if !ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (_, params) = write_input(dir.path());
    let input = dir.path().join("yuv.mcap");
    let mut w = RecordingWriter::create(&input).unwrap();
    let img = w
        .add_topic::<Image>("/cam/image", &QosSpec::sensor_data())
        .unwrap();
    let gt = w
        .add_topic::<GaussianEllipse>("/gaussloc/ground_truth", &QosSpec::reliable(10))
        .unwrap();
    for i in 0..2u32 {
        let mut f = ellipse_image(i, 160, 100, (60.0, 50.0));
        f.encoding = "yuv422".into();
        w.write(&img, i as u64, i as u64, &f).unwrap();
        let truth = GaussianEllipse::from_gaussian(
            header(i),
            [60.0, 50.0],
            [70.0, 15.0, 15.0, 30.0],
            1.0,
            160,
            100,
        );
        w.write(&gt, i as u64, i as u64, &truth).unwrap();
    }
    w.finish().unwrap();
    let out = dir.path().join("out.mcap");
    let (status, _, stderr) = outcome(replay_to(&input, &params, &out));
    assert!(
        stderr.contains("warning: no prediction could be scored against /gaussloc/ground_truth"),
        "{stderr}"
    );
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("yuv422"), "{stderr}");
    assert!(
        stderr.contains("error: none of the 2 images of") && stderr.contains("gave an ellipse"),
        "{stderr}"
    );
    // The output is still written (the frames' errors are in the report, not in it).
    assert!(out.exists());
}

/// A recording whose every image is in a damaged chunk: the error says the images are there
/// but could not be read, not that the image topic is wrong.
#[test]
fn images_lost_to_damage_are_not_a_wrong_topic() {
    if !ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (_, mut bytes, params) = chunked_input(dir.path());
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let images: Vec<_> = (summary.chunk_indexes.iter())
        .filter(|c| c.chunk_length > 10_000)
        .collect();
    assert_eq!(images.len(), 3);
    for c in images {
        bytes[(c.chunk_start_offset + c.chunk_length / 2) as usize] ^= 0x5a;
    }
    let damaged = dir.path().join("damaged.mcap");
    std::fs::write(&damaged, &bytes).unwrap();
    let (status, _, stderr) = outcome(replay_to(&damaged, &params, &dir.path().join("o.mcap")));
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("error: no images on /cam/image in")
            && stderr.contains("it has images there, none of which could be read"),
        "{stderr}"
    );
    assert!(!stderr.contains("set image_topic"), "{stderr}");
}
