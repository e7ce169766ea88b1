//! `gaussloc triangulate` on a bundled recording with its true ellipses: the control of the
//! Table III experiment recovers the target's ellipsoid exactly.

use std::ffi::OsStr;
use std::path::Path;
use std::process::{Command, Output};

use serde_json::Value;

mod common;

/// `gaussloc triangulate --recording recordings/tumbling.mcap ARGS…` (the recording's true
/// ellipses unless ARGS give others).
fn triangulate_tumbling<I: IntoIterator<Item = S>, S: AsRef<OsStr>>(args: I) -> Output {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    Command::new(env!("CARGO_BIN_EXE_gaussloc"))
        .args(["triangulate", "--recording"])
        .arg(root.join("recordings/tumbling.mcap"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn control_recovers_the_true_ellipsoid() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("tri.json");
    let out = triangulate_tumbling([
        OsStr::new("--subsets"),
        OsStr::new("10"),
        OsStr::new("--size"),
        OsStr::new("30"),
        OsStr::new("--json"),
        json.as_os_str(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    for key in ["all_views_closed_form", "all_views_refined"] {
        assert!(
            v[key]["position_m"].as_f64().unwrap() < 1e-6,
            "{key}: {}",
            v[key]
        );
        assert!(
            v[key]["size_m"].as_f64().unwrap() < 1e-6,
            "{key}: {}",
            v[key]
        );
        let axes = v[key]["axis_deg"].as_array().unwrap();
        assert_eq!(axes.len(), 3);
        assert!(
            axes.iter().all(|a| a.as_f64().unwrap() < 1e-4),
            "{key}: {axes:?}"
        );
    }
    // Exact ellipses leave nothing to be uncertain about: the refinement's own 1-σ is ~0.
    let sigma = v["all_views_refined_orientation_sigma_deg"]
        .as_array()
        .unwrap();
    assert_eq!(sigma.len(), 3);
    assert!(
        sigma
            .iter()
            .all(|s| (0.0..1e-3).contains(&s.as_f64().unwrap())),
        "{sigma:?}"
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("| axes (long / middle / short) |"),
        "{stdout}"
    );
    let mean = &v["experiment"]["closed_form"]["mean"];
    assert!(mean["position_m"].as_f64().unwrap() < 1e-6, "{mean}");
    assert_eq!(v["experiment"]["succeeded"], 10);
}

#[test]
fn too_few_views_is_a_clear_error() {
    let out = triangulate_tumbling(["--size", "5000"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("fewer than --size 5000"));
    // Options out of range are usage errors that name the option.
    for (option, value, why) in [
        ("--size", "0", "needs at least 3"),
        ("--min-baseline-deg", "1000", "from 0° to 180°"),
        ("--subsets", "100000000", "at most 100000"),
    ] {
        let out = triangulate_tumbling([option, value]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{option} {value}: {stderr}");
        assert!(stderr.contains(option) && stderr.contains(why), "{stderr}");
    }
    // The ends of the range are accepted (180°: no baseline suffices, a triangulation error).
    let out = triangulate_tumbling(["--min-baseline-deg", "180", "--subsets", "0"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("baseline too small"), "{stderr}");
}

/// `--known-dimensions` reaches the refinement: with TANGO's true size the control stays
/// exact; with a wrong one the refined ellipsoid carries it (the size error is the difference)
/// while the closed form, which does not use it, stays exact.
#[test]
fn known_dimensions_are_held_by_the_refinement() {
    let dir = tempfile::tempdir().unwrap();
    for (dims, size_error) in [("0.80,0.75,0.32", 0.0), ("1.00,0.75,0.32", 0.1)] {
        let json = dir.path().join("tri.json");
        let out = triangulate_tumbling([
            OsStr::new("--subsets"),
            OsStr::new("3"),
            OsStr::new("--size"),
            OsStr::new("30"),
            OsStr::new("--known-dimensions"),
            OsStr::new(dims),
            OsStr::new("--json"),
            json.as_os_str(),
        ]);
        assert!(
            out.status.success(),
            "{dims}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        let refined = &v["all_views_refined"];
        let size = refined["size_m"].as_f64().unwrap();
        assert!((size - size_error).abs() < 1e-9, "{dims}: {refined}");
        assert!(v["all_views_closed_form"]["size_m"].as_f64().unwrap() < 1e-6);
        if size_error == 0.0 {
            assert!(refined["position_m"].as_f64().unwrap() < 1e-6, "{refined}");
        }
        let held = &v["experiment"]["config"]["options"]["known_dimensions"];
        assert_eq!(held.as_array().unwrap().len(), 3, "{held}");
    }
    let out = triangulate_tumbling(["--subsets", "0", "--known-dimensions", "0.8,0,0.3"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("known_dimensions"), "{err}");
}

/// The NEES (is the covariance honest?) in the output, and `--covariance-scale` dividing it:
/// with a wrong known size the views cannot all be fitted, so the residuals, the covariance and
/// the NEES are real; exact ellipses with the true size leave nothing to judge and print none.
#[test]
fn nees_is_reported_and_divided_by_the_covariance_scale() {
    let dir = tempfile::tempdir().unwrap();
    let run = |dims: &str, scale: &str| {
        let json = dir.path().join(format!("tri-{dims}-{scale}.json"));
        let out = triangulate_tumbling([
            OsStr::new("--subsets"),
            OsStr::new("4"),
            OsStr::new("--size"),
            OsStr::new("30"),
            OsStr::new("--known-dimensions"),
            OsStr::new(dims),
            OsStr::new("--covariance-scale"),
            OsStr::new(scale),
            OsStr::new("--json"),
            json.as_os_str(),
        ]);
        assert!(
            out.status.success(),
            "{dims} {scale}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        (String::from_utf8_lossy(&out.stdout).into_owned(), v)
    };
    let (stdout, plain) = run("1.00,0.75,0.32", "1");
    assert!(stdout.contains("NEES centre"), "{stdout}");
    let (_, scaled) = run("1.00,0.75,0.32", "4");
    for key in ["center", "orientation"] {
        let (a, b) = (
            plain["all_views_refined_nees"][key].as_f64().unwrap(),
            scaled["all_views_refined_nees"][key].as_f64().unwrap(),
        );
        assert!(a > 0.0 && (a / b - 4.0).abs() < 1e-9, "{key}: {a} {b}");
    }
    let nees = &plain["experiment"]["refined_nees"];
    assert_eq!(nees["count"], 4, "{nees}");
    assert!(nees["mean"]["center"].as_f64().unwrap() > 0.0, "{nees}");

    let (stdout, exact) = run("0.80,0.75,0.32", "1");
    assert!(exact.get("all_views_refined_nees").is_none(), "{exact}");
    assert!(exact["experiment"]["refined_nees"].is_null(), "{exact}");
    assert!(!stdout.contains("NEES"), "{stdout}");

    let out = triangulate_tumbling(["--subsets", "0", "--covariance-scale", "0"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("covariance_scale"), "{err}");
}

/// A recording whose `CameraInfo` has a lens: ellipses measured in the image (`--ellipses-in
/// image`, the default for a replay's output) are undistorted through it; pinhole ones (the
/// simulator's ground truth, also when given as `--ellipses`) are used as they are.
#[test]
fn ellipses_are_undistorted_through_the_recordings_lens() {
    let dir = tempfile::tempdir().unwrap();
    let lens = dir.path().join("lens.mcap");
    common::with_camera_info(&lens, None, |info| {
        info.distortion_model = "plumb_bob".into();
        // A strong barrel lens: the tumbling target stays near the image centre.
        info.d = vec![-2.0, 0.0, 0.0, 0.0, 0.0];
    });
    // The larger of the position and size errors, m.
    let error = |extra: &[&str]| {
        let json = dir.path().join("tri.json");
        let out = Command::new(env!("CARGO_BIN_EXE_gaussloc"))
            .args(["triangulate", "--recording"])
            .arg(&lens)
            .args(["--subsets", "0", "--json"])
            .arg(&json)
            .args(extra)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        let r = &v["all_views_refined"];
        r["position_m"]
            .as_f64()
            .unwrap()
            .max(r["size_m"].as_f64().unwrap())
    };
    let truth = [
        "--ellipses",
        lens.to_str().unwrap(),
        "--ellipse-topic",
        "/gaussloc/ground_truth",
    ];
    assert!(error(&[]) < 1e-6, "the ground truth is pinhole");
    assert!(error(&truth) < 1e-6, "also when named with --ellipses");
    let mut measured = truth.to_vec();
    measured.extend(["--ellipses-in", "image"]);
    let undistorted_again = error(&measured);
    assert!(
        undistorted_again > 1e-3,
        "undistorted twice: {undistorted_again} m"
    );
}

/// Bad input in a recording costs only itself: a first `CameraInfo` that does not decode (the
/// next one is used), a pose that does not decode (its view left out), each named with the file
/// and log time; and a damaged chunk, which costs its own messages, the rest read on past it,
/// the result printed and the exit status 1 (as the replay's). Each of these stopped the command.
#[test]
fn bad_messages_and_a_damaged_chunk_cost_only_themselves() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.mcap");
    let options = gaussloc::recording::WriterOptions {
        chunk_size: 64 * 1024,
        compression: gaussloc::recording::Compression::None,
        ..Default::default()
    };
    let mut w = gaussloc::recording::RecordingWriter::create_with_options(&bad, options).unwrap();
    let mut copier = common::Copier::default();
    let (mut infos, mut poses) = (0, 0);
    for m in
        gaussloc::recording::RecordingReader::open(root.join("recordings/tumbling.mcap")).unwrap()
    {
        let mut m = m.unwrap();
        let cut = match m.topic.as_str() {
            "/camera/camera_info" => {
                infos += 1;
                infos == 1
            }
            "/camera/pose" => {
                poses += 1;
                poses == 40
            }
            _ => false,
        };
        if cut {
            m.data.truncate(5);
        }
        copier.copy(&mut w, &m);
    }
    w.finish().unwrap();
    let run = |input: &Path| {
        Command::new(env!("CARGO_BIN_EXE_gaussloc"))
            .args(["triangulate", "--subsets", "0", "--recording"])
            .arg(input)
            .output()
            .unwrap()
    };
    let out = run(&bad);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("bad.mcap: /camera/camera_info (log time")
            && stderr.contains("the next one is tried"),
        "{stderr}"
    );
    assert!(
        stderr.contains("bad.mcap: /camera/pose (log time") && stderr.contains("left out"),
        "{stderr}"
    );
    assert!(
        stderr.contains("1 /camera/camera_info refused before the one used"),
        "{stderr}"
    );
    // The pose's ellipse has no pose: one view fewer than the recording's 90.
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.starts_with("89 views"), "{stdout}");

    // A damaged chunk in the middle: its views are lost, the others triangulated.
    let mut bytes = std::fs::read(&bad).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert!(
        summary.chunk_indexes.len() > 4,
        "{}",
        summary.chunk_indexes.len()
    );
    let middle = &summary.chunk_indexes[summary.chunk_indexes.len() / 2];
    bytes[(middle.chunk_start_offset + middle.chunk_length / 2) as usize] ^= 0x40;
    let damaged = dir.path().join("damaged.mcap");
    std::fs::write(&damaged, &bytes).unwrap();
    let out = run(&damaged);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains(&format!(
            "damaged.mcap: damaged chunk at byte offset {}",
            middle.chunk_start_offset
        )),
        "{stderr}"
    );
    assert!(
        stderr.contains("error: 1 read error in the inputs"),
        "{stderr}"
    );
    let views: usize = stdout.split(' ').next().unwrap().parse().unwrap();
    assert!((3..89).contains(&views), "{stdout}");
    assert!(
        stdout.contains("| axes (long / middle / short) |"),
        "{stdout}"
    );

    // Every CameraInfo refused (a fisheye's): one warning, and an error that says they were
    // there but refused, not that there were none.
    let fisheye = dir.path().join("fisheye.mcap");
    let mut w = gaussloc::recording::RecordingWriter::create(&fisheye).unwrap();
    let mut copier = common::Copier::default();
    for m in
        gaussloc::recording::RecordingReader::open(root.join("recordings/tumbling.mcap")).unwrap()
    {
        let mut m = m.unwrap();
        if m.topic == "/camera/camera_info" {
            let mut info: gaussloc::msgs::CameraInfo = m.decode().unwrap();
            info.distortion_model = "equidistant".into();
            info.d = vec![0.1, 0.0, 0.0, 0.0];
            m.data = gaussloc::msgs::encode(&info);
        }
        copier.copy(&mut w, &m);
    }
    w.finish().unwrap();
    let out = run(&fisheye);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert_eq!(
        stderr.matches("the next one is tried").count(),
        1,
        "{stderr}"
    );
    assert!(
        stderr.contains("no usable /camera/camera_info (")
            && stderr.contains(" refused; the first: ")
            && stderr.contains("equidistant"),
        "{stderr}"
    );
}

/// A view the triangulation refuses is named by its ellipse's stamp, not only by its index
/// among the views (which the views left out before it shift).
#[test]
fn a_refused_view_is_named_by_its_stamp() {
    use gaussloc::msgs::PoseStamped;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("origin.mcap");
    let mut w = gaussloc::recording::RecordingWriter::create(&bad).unwrap();
    let mut copier = common::Copier::default();
    let mut poses = 0;
    let mut stamp = None;
    for m in
        gaussloc::recording::RecordingReader::open(root.join("recordings/tumbling.mcap")).unwrap()
    {
        let mut m = m.unwrap();
        if m.topic == "/camera/pose" {
            poses += 1;
            if poses == 41 {
                // The camera at the target's centre: inside the ellipsoid, no view of it.
                let mut p: PoseStamped = m.decode().unwrap();
                p.pose.position = gaussloc::msgs::Point {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                };
                stamp = Some(p.header.stamp);
                m.data = gaussloc::msgs::encode(&p);
            }
        }
        copier.copy(&mut w, &m);
    }
    w.finish().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_gaussloc"))
        .args(["triangulate", "--subsets", "0", "--recording"])
        .arg(&bad)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    let stamp = stamp.unwrap();
    assert!(
        stderr.contains(&format!(
            "(view 40 is the ellipse at {}.{:09})",
            stamp.sec, stamp.nanosec
        )),
        "{stderr}"
    );
}

/// One view per frame: ellipses of a stamp already read (a replay that published a frame both
/// raw and compressed) replace its view and are counted, rather than weigh it twice and let
/// the subsets draw it twice. Before, the 90-frame recording with three frames' truths written
/// twice gave 93 views.
#[test]
fn an_ellipse_of_a_frame_already_read_is_one_view() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let doubled = dir.path().join("doubled.mcap");
    let mut w = gaussloc::recording::RecordingWriter::create(&doubled).unwrap();
    let mut copier = common::Copier::default();
    let mut truths = 0;
    for m in
        gaussloc::recording::RecordingReader::open(root.join("recordings/tumbling.mcap")).unwrap()
    {
        let m = m.unwrap();
        copier.copy(&mut w, &m);
        if m.topic == "/gaussloc/ground_truth" {
            truths += 1;
            if truths % 30 == 0 {
                copier.copy(&mut w, &m);
            }
        }
    }
    w.finish().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_gaussloc"))
        .args(["triangulate", "--subsets", "0", "--recording"])
        .arg(&doubled)
        .output()
        .unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.starts_with("90 views"), "{stdout}");
    assert!(
        stderr.contains("3 ellipses of a frame already read"),
        "{stderr}"
    );
}

/// `--camera` with a lens and no `--ellipses-in`: a labels-format JSON may be measured in the
/// image (`predict`) or in the pinhole image (`labels`), so the command asks rather than
/// guess (a wrong guess moves every ellipse by the lens's distortion, without a word); and
/// too few views for `--size` is said before any work.
#[test]
fn a_lens_needs_ellipses_in_and_size_is_checked_first() {
    let dir = tempfile::tempdir().unwrap();
    let camera = dir.path().join("camera.json");
    gaussloc::dataset::write_camera(&camera, &gaussloc::camera::Camera::speed_plus(), 5.86e-6)
        .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_gaussloc"))
        .args(["triangulate", "--camera"])
        .arg(&camera)
        .args(["--poses", "train.json", "--ellipses", "pred.json"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("the camera has lens distortion") && stderr.contains("--ellipses-in"),
        "{stderr}"
    );
    let out = triangulate_tumbling(["--size", "5000"]);
    assert!(!out.status.success());
    assert!(
        !String::from_utf8_lossy(&out.stdout).contains("closed form, all"),
        "the all-views solve ran before the check"
    );
}
