//! `gaussloc calibrate` fits an ellipse calibration and the centre's uncertainty on a labelled
//! split (and scores a held-out one); `gaussloc predict` applies a model's calibration unless
//! `--no-ellipse-calibration`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use gaussloc::calibration::{CentreUncertainty, EllipseCalibration};

fn gaussloc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gaussloc"))
        .args(args)
        .output()
        .unwrap()
}

fn ok(out: Output) -> Output {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A run that must fail, with `needle` in its error output.
fn refused(out: Output, needle: &str) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains(needle), "{stderr}");
}

fn model(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/models")
        .join(name)
}

/// A simulated data set of `count` images at `scale` of SPEED+'s resolution, with labels for
/// its train and validation splits.
fn dataset(dir: &Path, count: &str, scale: &str) -> PathBuf {
    let data = dir.join("ds");
    let d = data.to_str().unwrap();
    ok(gaussloc(&[
        "simulate", "dataset", "--out", d, "--count", count, "--scale", scale, "--seed", "4",
    ]));
    std::fs::create_dir_all(data.join("labels")).unwrap();
    for split in ["train", "validation"] {
        ok(gaussloc(&[
            "labels",
            "--camera",
            data.join("camera.json").to_str().unwrap(),
            "--poses",
            data.join(format!("{split}.json")).to_str().unwrap(),
            "--dims",
            "0.80,0.75,0.32",
            "--out",
            data.join(format!("labels/{split}.json")).to_str().unwrap(),
        ]));
    }
    data
}

#[test]
fn fits_on_a_labelled_split_and_reports_both_rows() {
    if gaussloc::inference::onnxruntime_library().is_err() {
        panic!("ONNX Runtime not found: run scripts/setup.sh");
    }
    let dir = tempfile::tempdir().unwrap();
    // The bundled model at its training resolution (the box-filter test model's sizes carry
    // no information about the truth's: refused below).
    let data = dataset(dir.path(), "40", "0.25");
    let bundled =
        Path::new(env!("CARGO_MANIFEST_DIR")).join(gaussloc::inference::DEFAULT_MODEL_PATH);
    let calibrate_with = |model: &Path, data: &Path, cal: &Path, extra: &[&str]| {
        let mut args = vec![
            "calibrate",
            "--data",
            data.to_str().unwrap(),
            "--split",
            "train",
            "--model",
            model.to_str().unwrap(),
            "--out",
            cal.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        gaussloc(&args)
    };
    let calibrate = |model: &Path, data: &Path, cal: &Path| calibrate_with(model, data, cal, &[]);
    let cal = dir.path().join("cal.json");
    let out = ok(calibrate(&bundled, &data, &cal));
    // The bundled file carries a calibration already: it is fitted on the uncalibrated output.
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("carries a calibration already"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("| extracted (uncalibrated) | 32 |"),
        "{stdout}"
    );
    assert!(
        stdout.contains("| calibrated (in-sample) | 32 |"),
        "{stdout}"
    );
    let fitted = EllipseCalibration::from_json(&std::fs::read_to_string(&cal).unwrap()).unwrap();
    assert_ne!(fitted, EllipseCalibration::IDENTITY);
    // It makes the ellipses more elongated, as on the validation split (docs/ACCURACY.md).
    assert!(fitted.b > 1.0, "{fitted:?}");

    // A label that is no label (no mean) and a file name labelled twice, differently, are
    // named and left out; the fit goes on with the other 30 frames. (The whole file was
    // refused for one bad row.)
    let mut rows: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(data.join("labels/train.json")).unwrap())
            .unwrap();
    rows[3].as_object_mut().unwrap().remove("mean");
    let mut moved = rows[5].clone();
    moved["mean"][0] = serde_json::json!(moved["mean"][0].as_f64().unwrap() + 3.0);
    rows.push(moved);
    let bad = dir.path().join("bad_labels.json");
    std::fs::write(&bad, serde_json::to_string(&rows).unwrap()).unwrap();
    let out = ok(calibrate_with(
        &bundled,
        &data,
        &dir.path().join("cal_bad.json"),
        &["--truth", bad.to_str().unwrap()],
    ));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("bad_labels.json: row 3: missing field `mean`; left out"),
        "{stderr}"
    );
    let name = rows[5]["filename"].as_str().unwrap();
    assert!(
        stderr.contains(&format!("{name} has two different labels; left out")),
        "{stderr}"
    );
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("| extracted (uncalibrated) | 30 |"),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    // The output may not be the truth it is fitted on.
    refused(
        calibrate_with(&bundled, &data, &bad, &["--truth", bad.to_str().unwrap()]),
        "is the truth",
    );
    let camera = data.join("camera.json");
    let before = std::fs::read(&camera).unwrap();
    refused(
        calibrate_with(
            &bundled,
            &data,
            &dir.path().join("c.json"),
            &["--centre-out", camera.to_str().unwrap()],
        ),
        "is the camera file",
    );
    assert_eq!(std::fs::read(&camera).unwrap(), before);

    // With the centre's uncertainty written, and a held-out split scored with both.
    let centre = dir.path().join("centre.json");
    let out = ok(calibrate_with(
        &bundled,
        &data,
        &cal,
        &[
            "--centre-out",
            centre.to_str().unwrap(),
            "--holdout",
            "validation",
        ],
    ));
    let stdout = String::from_utf8_lossy(&out.stdout);
    for row in [
        "| validation: calibrated (held out) | 4 |",
        "| train: the spread Σ (k = 1, f = 0) | 32 |",
        "| train: C (in-sample) | 32 |",
        "| validation: C (held out) | 4 |",
    ] {
        assert!(stdout.contains(row), "{row} in {stdout}");
    }
    let u = CentreUncertainty::from_json(&std::fs::read_to_string(&centre).unwrap()).unwrap();
    // The centre errors are a fraction of the ellipse's spread (docs/ACCURACY.md).
    assert!(u.scale > 0.0 && u.scale < 1.0, "{u:?}");
    assert!(stdout.contains(&format!("k {:.6}", u.scale)), "{stdout}");
    assert_eq!(
        EllipseCalibration::from_json(&std::fs::read_to_string(&cal).unwrap()).unwrap(),
        fitted,
        "the same calibration"
    );

    // A map that would make larger ellipses smaller is refused, and nothing is written.
    let not_written = dir.path().join("refused.json");
    refused(
        calibrate(&model("gray_letterbox.onnx"), &data, &not_written),
        "needs a1 > 0",
    );
    assert!(!not_written.exists());

    // Too few labelled frames: refused, by count.
    let small = tempfile::tempdir().unwrap();
    let data = dataset(small.path(), "10", "0.1");
    let small_out = small.path().join("cal.json");
    refused(
        calibrate(&model("gray_letterbox.onnx"), &data, &small_out),
        "8 pairs are too few",
    );

    // Labels missing: the error names the file it looked for.
    std::fs::remove_file(data.join("labels/train.json")).unwrap();
    refused(
        calibrate(&model("gray_letterbox.onnx"), &data, &small_out),
        "labels/train.json",
    );
}

#[test]
fn predict_applies_the_models_calibration_unless_told_not_to() {
    if gaussloc::inference::onnxruntime_library().is_err() {
        panic!("ONNX Runtime not found: run scripts/setup.sh");
    }
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path(), "10", "0.1");
    let predict = |name: &str, extra: &[&str]| -> Vec<serde_json::Value> {
        let out = dir.path().join("pred.json");
        let (m, o) = (model(name), out.to_str().unwrap().to_string());
        let mut args = vec![
            "predict",
            "--data",
            data.to_str().unwrap(),
            "--split",
            "train",
            "--model",
            m.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        args.extend_from_slice(&["--out", &o]);
        ok(gaussloc(&args));
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap()
    };
    let plain = predict("gray_letterbox.onnx", &[]);
    let calibrated = predict("gray_letterbox_calibrated.onnx", &[]);
    let off = predict(
        "gray_letterbox_calibrated.onnx",
        &["--no-ellipse-calibration"],
    );
    assert_eq!(off, plain);
    assert_eq!(calibrated.len(), plain.len());
    for (c, p) in calibrated.iter().zip(&plain) {
        assert_eq!(c["mean"], p["mean"]);
        assert_ne!(c["covariance"], p["covariance"]);
    }
}

/// `--holdout` naming the split the calibration is fitted on (by name, or its labels file by
/// another path) is refused before any work: its rows would be printed as held out while
/// in-sample (helper-36's review).
#[test]
fn the_holdout_may_not_be_the_fitted_split() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    std::fs::create_dir_all(data.join("labels")).unwrap();
    std::fs::write(data.join("labels/validation.json"), "[]").unwrap();
    let model = model("gray_letterbox.onnx");
    let out = dir.path().join("cal.json");
    let (data_s, model_s, out_s) = (
        data.to_str().unwrap(),
        model.to_str().unwrap(),
        out.to_str().unwrap(),
    );
    let base = [
        "calibrate",
        "--data",
        data_s,
        "--split",
        "validation",
        "--model",
        model_s,
        "--out",
        out_s,
    ];
    let mut same_name = base.to_vec();
    same_name.extend(["--holdout", "validation"]);
    refused(gaussloc(&same_name), "--holdout validation is the split");
    // The same labels file under another split name (a link).
    std::os::unix::fs::symlink(
        data.join("labels/validation.json"),
        data.join("labels/again.json"),
    )
    .unwrap();
    let mut linked = base.to_vec();
    linked.extend(["--holdout", "again"]);
    refused(gaussloc(&linked), "--holdout again is the split");
}
