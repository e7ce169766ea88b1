//! `gaussloc predict` over a small simulated data set with a test model: one labels-format row
//! per image, readable by `gaussloc evaluate`.

use std::path::Path;
use std::process::Command;

fn gaussloc(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_gaussloc"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn predicts_every_image_of_a_split() {
    if gaussloc::inference::onnxruntime_library().is_err() {
        panic!("ONNX Runtime not found: run scripts/setup.sh");
    }
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("ds");
    let d = data.to_str().unwrap();
    let out = gaussloc(&[
        "simulate", "dataset", "--out", d, "--count", "10", "--scale", "0.1", "--seed", "4",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let model =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/models/gray_letterbox.onnx");
    // `gaussloc predict` on the train split into `out`, with `extra` flags.
    let predict = |extra: &[&str], out: &Path| {
        let (model, out) = (model.to_str().unwrap(), out.to_str().unwrap());
        let mut args = vec!["predict", "--data", d, "--split", "train", "--model", model];
        args.extend_from_slice(extra);
        args.extend_from_slice(&["--out", out]);
        gaussloc(&args)
    };
    let read_rows = |path: &Path| -> Vec<serde_json::Value> {
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
    };
    let pred = dir.path().join("pred.json");
    let out = predict(&[], &pred);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows = read_rows(&pred);
    let train = read_rows(&data.join("train.json"));
    assert_eq!(rows.len(), train.len());
    assert_eq!(rows[0]["filename"], train[0]["filename"]);
    // `--flip-average` reaches the pipeline: the same rows, other ellipses.
    let flipped = dir.path().join("pred_flip.json");
    let out = predict(&["--flip-average"], &flipped);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let flip_rows = read_rows(&flipped);
    assert_eq!(flip_rows.len(), rows.len());
    assert!(
        rows.iter()
            .zip(&flip_rows)
            .all(|(a, b)| a["filename"] == b["filename"] && a["mean"] != b["mean"])
    );
    // A missing image is reported by name and fails the run; the other rows are still written.
    std::fs::remove_file(
        data.join("images")
            .join(train[1]["filename"].as_str().unwrap()),
    )
    .unwrap();
    let out = predict(&[], &pred);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains(train[1]["filename"].as_str().unwrap()));
    assert_eq!(read_rows(&pred).len(), train.len() - 1);

    // Rows that name no image inside images/, or an image of another size than camera.json
    // says, are refused by row; a PNG under a .jpg name is read as the PNG it is.
    let first = train[0]["filename"].as_str().unwrap();
    let images = data.join("images");
    std::fs::copy(images.join(first), images.join("copy.jpg")).unwrap();
    image::GrayImage::new(20, 10)
        .save(images.join("small.png"))
        .unwrap();
    let odd = serde_json::json!([
        {"filename": first},
        {"filename": "../camera.json"},
        {"filename": 5},
        {"filename": "small.png"},
        {"filename": "copy.jpg"}
    ]);
    std::fs::write(data.join("odd.json"), odd.to_string()).unwrap();
    let (model, pred_s) = (model.to_str().unwrap(), pred.to_str().unwrap());
    let out = gaussloc(&[
        "predict", "--data", d, "--split", "odd", "--model", model, "--out", pred_s,
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("row 1: filename \"../camera.json\" is not a path inside images/"),
        "{stderr}"
    );
    assert!(
        stderr.contains("row 2: \"filename\" is 5, not a string"),
        "{stderr}"
    );
    assert!(
        stderr.contains("small.png: the image is 20×10 px")
            && stderr.contains("camera.json describes"),
        "{stderr}"
    );
    assert!(
        stderr.contains("3 of 5 images could not be predicted"),
        "{stderr}"
    );
    let rows = read_rows(&pred);
    assert_eq!(rows.len(), 2);
    assert_eq!(
        rows[0]["mean"], rows[1]["mean"],
        "copy.jpg is row 0's image"
    );
    // The output may not be the split's own list.
    let out = gaussloc(&[
        "predict",
        "--data",
        d,
        "--split",
        "odd",
        "--model",
        model,
        "--out",
        data.join("odd.json").to_str().unwrap(),
    ]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("is the split's image list"));
    assert_eq!(
        std::fs::read_to_string(data.join("odd.json")).unwrap(),
        odd.to_string()
    );
}

/// `--adaptive-sigmas` is checked before anything is loaded: 0 (off) or at least 0.5.
#[test]
fn adaptive_sigmas_out_of_range_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let pred = dir.path().join("pred.json");
    for bad in ["0.2", "-1", "NaN", "inf"] {
        let flag = format!("--adaptive-sigmas={bad}");
        let out = gaussloc(&[
            "predict",
            "--data",
            dir.path().to_str().unwrap(),
            &flag,
            "--out",
            pred.to_str().unwrap(),
        ]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{bad}");
        assert!(stderr.contains("--adaptive-sigmas"), "{bad}: {stderr}");
        assert!(!pred.exists());
    }
}
