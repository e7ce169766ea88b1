//! `gaussloc labels` on a SPEED+-format fixture, against hand-computed values, and its error rows.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/speedplus")
        .join(name)
}

fn run_labels(
    poses: &str,
    extra: &[&str],
) -> (std::process::Output, Vec<Value>, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("labels.json");
    let output = Command::new(env!("CARGO_BIN_EXE_gaussloc"))
        .arg("labels")
        .arg("--camera")
        .arg(fixture("camera.json"))
        .arg("--poses")
        .arg(fixture(poses))
        .args(["--dims", "0.80,0.75,0.32", "--out"])
        .arg(&out)
        .args(extra)
        .output()
        .unwrap();
    let rows = std::fs::read_to_string(&out)
        .map(|s| serde_json::from_str(&s).unwrap())
        .unwrap_or_default();
    (output, rows, dir)
}

fn close(v: &Value, expected: f64, rel: f64) {
    let x = v.as_f64().unwrap();
    assert!(
        (x - expected).abs() <= rel * expected.abs().max(1.0),
        "{x} vs {expected}"
    );
}

#[test]
fn hand_computed_labels() {
    let (output, rows, _dir) = run_labels("train.json", &[]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    assert_eq!(rows.len(), 5);
    // The lens warning (the fixture's camera has distortion), in plain text: no colour codes
    // when standard error is not a terminal.
    assert!(
        stderr.contains("WARN") && stderr.contains("lens distortion"),
        "{stderr}"
    );
    assert!(!stderr.contains('\x1b'), "{stderr:?}");
    // Target facing the camera at Z = 10 m on the optical axis, P = K[I | (0,0,Z)]:
    // C* = K diag(a², b², c² − Z²) Kᵀ, so μ = (cx, cy), Σxx = fx²a²/(Z² − c²), Σyy = fy²b²/(Z² − c²).
    // fx = 2988.5795163815555, fy = 2988.3401159176124, (a, b, c) = (0.40, 0.375, 0.16).
    let r = &rows[0];
    assert_eq!(r["filename"], "img000001.jpg");
    close(&r["mean"][0], 960.0, 1e-12);
    close(&r["mean"][1], 600.0, 1e-12);
    close(&r["covariance"][0][0], 14294.231364405947, 1e-12);
    close(&r["covariance"][1][1], 12561.276598625247, 1e-12);
    assert!(r["covariance"][0][1].as_f64().unwrap().abs() < 1e-9);
    close(&r["ellipse"]["semi_major"], 119.55848512090618, 1e-12);
    close(&r["ellipse"]["semi_minor"], 112.07710113410877, 1e-12);
    assert!(r["ellipse"]["angle"].as_f64().unwrap().abs() < 1e-12);
    close(&r["bbox"][0], 960.0 - 119.55848512090618, 1e-12);
    close(&r["bbox"][3], 600.0 + 112.07710113410877, 1e-12);
    // 90° about the camera z axis (q = [cos 45°, 0, 0, sin 45°]): body x now lies along image y,
    // Σxx = fx²b²/(Z² − c²), Σyy = fy²a²/(Z² − c²) and the major axis is vertical.
    let r = &rows[1];
    close(&r["covariance"][0][0], 12563.289285122413, 1e-9);
    close(&r["covariance"][1][1], 14291.94137443584, 1e-9);
    close(&r["ellipse"]["angle"], std::f64::consts::FRAC_PI_2, 1e-9);
    // A non-unit quaternion [2, 0, 0, 0] is normalised: identity at Z = 5 m.
    let r = &rows[2];
    close(&r["covariance"][0][0], 57220.88234823123, 1e-12);
    close(&r["ellipse"]["semi_major"], 239.2088676203941, 1e-12);
}

#[test]
fn invalid_rows_are_reported_and_valid_rows_kept() {
    let (output, rows, _dir) = run_labels("invalid.json", &[]);
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    for needle in [
        "row 1 (no_quaternion.jpg): missing key",
        "row 2 (behind.jpg): the ellipsoid is behind the camera",
        "row 3 (straddling.jpg): the ellipsoid straddles",
        "row 4 (bad_number.jpg)",
        "non-number",
        "row 5 (zero_quaternion.jpg): quaternion has zero norm",
        "row 6: missing key \"filename\"",
        "6 of 8 rows",
    ] {
        assert!(
            stderr.contains(needle),
            "stderr lacks {needle:?}:\n{stderr}"
        );
    }
    let names: Vec<&str> = rows
        .iter()
        .map(|r| r["filename"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["good.jpg", "also_good.jpg"]);

    let (output, rows, _dir) = run_labels("invalid.json", &["--skip-invalid"]);
    assert!(output.status.success());
    assert_eq!(rows.len(), 2);
}

#[test]
fn heatmaps_are_written_and_match_edsnt() {
    let dir = tempfile::tempdir().unwrap();
    let hm = dir.path().join("hm");
    let (output, rows, _d) = run_labels(
        "train.json",
        &[
            "--heatmaps",
            hm.to_str().unwrap(),
            "--net-size",
            "128x80",
            "--resize",
            "letterbox",
        ],
    );
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let bytes = std::fs::read(hm.join("img000004.npy")).unwrap();
    let npy = npyz::NpyFile::new(&bytes[..]).unwrap();
    assert_eq!(npy.shape(), &[80, 128]);
    let data: Vec<f32> = npy.into_vec().unwrap();
    // E-DSNT of the saved heatmap, back in source pixels, is the label (up to float32 storage
    // and the mass that falls outside the grid, negligible here).
    use gaussloc::edsnt::Edsnt;
    use gaussloc::transform::{NetTransform, ResizeMode};
    let mut layer = Edsnt::new(128, 80);
    let t = NetTransform::new((1920, 1200), (128, 80), ResizeMode::Letterbox).unwrap();
    let normalized = layer.extract(&data).unwrap();
    let g = layer.to_source_pixels(&normalized, &t).unwrap();
    let r = &rows[3];
    close(&Value::from(g.mean.x), r["mean"][0].as_f64().unwrap(), 1e-4);
    close(
        &Value::from(g.covariance[(0, 0)]),
        r["covariance"][0][0].as_f64().unwrap(),
        1e-3,
    );

    // Bad sizes are refused with a clear error.
    let (output, _, _d) = run_labels(
        "train.json",
        &["--heatmaps", hm.to_str().unwrap(), "--net-size", "12"],
    );
    assert!(!output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains("WIDTHxHEIGHT"));
}

#[test]
fn missing_files_name_the_path() {
    let dir = tempfile::tempdir().unwrap();
    let output = Command::new(env!("CARGO_BIN_EXE_gaussloc"))
        .args(["labels", "--camera", "/nonexistent/camera.json", "--poses"])
        .arg(fixture("train.json"))
        .arg("--out")
        .arg(dir.path().join("x.json"))
        .output()
        .unwrap();
    assert!(!output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains("/nonexistent/camera.json"));
}

/// The output is replaced whole (`atomic_file`): written beside it and renamed, so another name
/// of the old file (a hard link: a copy kept, a file another tool is reading) keeps the old
/// contents, and no temporary file is left, beside the JSON or among the heatmaps.
#[test]
fn outputs_are_replaced_whole() {
    let dir = tempfile::tempdir().unwrap();
    let kept = dir.path().join("earlier.json");
    let out = dir.path().join("labels.json");
    let hm = dir.path().join("hm");
    std::fs::write(&kept, "earlier results\n").unwrap();
    std::fs::hard_link(&kept, &out).unwrap();
    let output = Command::new(env!("CARGO_BIN_EXE_gaussloc"))
        .arg("labels")
        .arg("--camera")
        .arg(fixture("camera.json"))
        .arg("--poses")
        .arg(fixture("train.json"))
        .args(["--dims", "0.80,0.75,0.32", "--net-size", "64x40", "--out"])
        .arg(&out)
        .arg("--heatmaps")
        .arg(&hm)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert_eq!(std::fs::read_to_string(&kept).unwrap(), "earlier results\n");
    let rows: Vec<Value> = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(rows.len(), 5);
    let names = |d: &Path| -> Vec<String> {
        let mut n: Vec<String> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        n.sort();
        n
    };
    assert_eq!(names(dir.path()), ["earlier.json", "hm", "labels.json"]);
    assert!(
        names(&hm)
            .iter()
            .all(|n| n.ends_with(".npy") && !n.starts_with('.')),
        "{:?}",
        names(&hm)
    );
}

/// A network grid too large to allocate (a typo in `--net-size`) is refused, naming the
/// option, before anything is written; it aborted on the allocation.
#[test]
fn a_huge_heatmap_grid_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let hm = dir.path().join("hm");
    let (output, rows, _d) = run_labels(
        "train.json",
        &[
            "--heatmaps",
            hm.to_str().unwrap(),
            "--net-size",
            "20000x20000",
        ],
    );
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("--net-size") && stderr.contains("too large"),
        "{stderr}"
    );
    assert!(rows.is_empty());
    // Each side up to 65536 parses; past it the size itself is refused.
    let (output, _, _d) = run_labels(
        "train.json",
        &["--heatmaps", hm.to_str().unwrap(), "--net-size", "70000x10"],
    );
    assert_eq!(output.status.code(), Some(2)); // clap's usage error
    assert!(String::from_utf8_lossy(&output.stderr).contains("too large"));
    // A grid a model may have (16384 a side) but too large a raster to render per row.
    let (output, _, _d) = run_labels(
        "train.json",
        &[
            "--heatmaps",
            hm.to_str().unwrap(),
            "--net-size",
            "16384x16384",
        ],
    );
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("too large for heatmaps"), "{stderr}");
}

/// An output that is one of the inputs (by another path, or a link) is refused before it is
/// touched: `--out train.json` replaced the pose list with its labels.
#[test]
fn the_output_may_not_be_an_input() {
    let dir = tempfile::tempdir().unwrap();
    let poses = dir.path().join("train.json");
    std::fs::copy(fixture("train.json"), &poses).unwrap();
    let before = std::fs::read(&poses).unwrap();
    let link = dir.path().join("link.json");
    std::os::unix::fs::symlink(&poses, &link).unwrap();
    for out in [&poses, &link, &dir.path().join(".").join("train.json")] {
        let output = Command::new(env!("CARGO_BIN_EXE_gaussloc"))
            .arg("labels")
            .arg("--camera")
            .arg(fixture("camera.json"))
            .arg("--poses")
            .arg(&poses)
            .arg("--out")
            .arg(out)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(1), "{stderr}");
        assert!(stderr.contains("is the pose list"), "{stderr}");
    }
    assert_eq!(std::fs::read(&poses).unwrap(), before);
}

/// Two rows whose images share a stem (`a.png` and `a.jpg`, or one name twice) would share a
/// heatmap file: the second is reported and left out (training would read the first row's
/// heatmap for its label), the first row's heatmap kept. A row without a stem to name its
/// heatmap after is reported and left out too.
#[test]
fn heatmaps_of_rows_with_one_stem_are_not_overwritten() {
    let dir = tempfile::tempdir().unwrap();
    let rows: Vec<Value> =
        serde_json::from_str(&std::fs::read_to_string(fixture("train.json")).unwrap()).unwrap();
    let mut twice = vec![rows[0].clone(), rows[3].clone(), rows[1].clone()];
    twice[1]["filename"] = Value::from("img000001.png"); // the stem of row 0's image
    twice[2]["filename"] = Value::from("");
    let poses = dir.path().join("twice.json");
    std::fs::write(&poses, serde_json::to_string(&twice).unwrap()).unwrap();
    let hm = dir.path().join("hm");
    let out = dir.path().join("labels.json");
    let output = Command::new(env!("CARGO_BIN_EXE_gaussloc"))
        .arg("labels")
        .arg("--camera")
        .arg(fixture("camera.json"))
        .arg("--poses")
        .arg(&poses)
        .arg("--out")
        .arg(&out)
        .args(["--net-size", "128x80", "--heatmaps"])
        .arg(&hm)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("row 1 (img000001.png)") && stderr.contains("is row 0's already"),
        "{stderr}"
    );
    assert!(
        stderr.contains("row 2 (\"\"): heatmap: no file name"),
        "{stderr}"
    );
    let files: Vec<_> = std::fs::read_dir(&hm)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(files, ["img000001.npy"]);
    // The heatmap is row 0's: its E-DSNT mean is row 0's label's (the image centre), not row 3's.
    let labels: Vec<Value> = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(labels.len(), 1);
    assert_eq!(labels[0]["filename"], "img000001.jpg");
    let bytes = std::fs::read(hm.join("img000001.npy")).unwrap();
    let heatmap: Vec<f32> = npyz::NpyFile::new(&bytes[..]).unwrap().into_vec().unwrap();
    let (w, h) = (128usize, 80usize);
    let mean_x: f64 = (0..h * w).map(|i| heatmap[i] as f64 * (i % w) as f64).sum();
    use gaussloc::transform::{NetTransform, ResizeMode};
    let t = NetTransform::new((1920, 1200), (128, 80), ResizeMode::Stretch).unwrap();
    let (x0, _) = t.source_to_net(
        labels[0]["mean"][0].as_f64().unwrap(),
        labels[0]["mean"][1].as_f64().unwrap(),
    );
    assert!((mean_x - x0).abs() < 0.5, "{mean_x} vs {x0}");
}

/// A heatmap that cannot be written (here its path is a folder) leaves its row out of the
/// labels, as training would read whatever `<stem>.npy` is there for it; the other rows are
/// written.
#[test]
fn a_row_whose_heatmap_fails_is_left_out() {
    let dir = tempfile::tempdir().unwrap();
    let hm = dir.path().join("hm");
    std::fs::create_dir_all(hm.join("img000001.npy")).unwrap();
    let (output, rows, _d) = run_labels(
        "train.json",
        &["--heatmaps", hm.to_str().unwrap(), "--net-size", "128x80"],
    );
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("row 0 (img000001.jpg): heatmap: ") && stderr.contains("; left out"),
        "{stderr}"
    );
    assert_eq!(rows.len(), 4);
    assert!(rows.iter().all(|r| r["filename"] != "img000001.jpg"));
}

/// One file name given twice is labelled once, the second row reported and left out, with or
/// without `--heatmaps`; before, both rows were written without heatmaps, and `evaluate` and
/// `calibrate` then left that frame out as ambiguous, far from the cause (helper-36's review).
#[test]
fn a_file_name_given_twice_is_labelled_once() {
    let dir = tempfile::tempdir().unwrap();
    let rows: Vec<Value> =
        serde_json::from_str(&std::fs::read_to_string(fixture("train.json")).unwrap()).unwrap();
    let mut twice = vec![rows[0].clone(), rows[1].clone(), rows[3].clone()];
    twice[2]["filename"] = twice[0]["filename"].clone();
    let name = twice[0]["filename"].as_str().unwrap().to_string();
    let poses = dir.path().join("twice.json");
    std::fs::write(&poses, serde_json::to_string(&twice).unwrap()).unwrap();
    let out = dir.path().join("labels.json");
    let output = Command::new(env!("CARGO_BIN_EXE_gaussloc"))
        .arg("labels")
        .arg("--camera")
        .arg(fixture("camera.json"))
        .arg("--poses")
        .arg(&poses)
        .arg("--out")
        .arg(&out)
        .arg("--skip-invalid")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    assert!(
        stderr.contains(&format!("row 2 ({name}): the file name of row 0 already")),
        "{stderr}"
    );
    let labels: Vec<Value> = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let names: Vec<&str> = labels
        .iter()
        .map(|l| l["filename"].as_str().unwrap())
        .collect();
    assert_eq!(names.len(), 2);
    assert_eq!(names[0], name);
}
