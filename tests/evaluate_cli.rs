//! `gaussloc evaluate` on labels-format JSON: identical predictions score perfectly, a shifted
//! prediction scores worse, the Rubino baseline row comes from `silhouette_bbox`.

use std::path::Path;
use std::process::Command;

use serde_json::{Value, json};

fn write(path: &Path, v: &Value) {
    std::fs::write(path, serde_json::to_string_pretty(v).unwrap()).unwrap();
}

fn row(name: &str, cx: f64, a: f64, b: f64) -> Value {
    json!({"filename": name, "mean": [cx, 60.0], "covariance": [[a * a, 0.0], [0.0, b * b]],
           "ellipse": {"center": [cx, 60.0], "semi_major": a, "semi_minor": b, "angle": 0.0},
           "bbox": [cx - a, 60.0 - b, cx + a, 60.0 + b]})
}

fn evaluate(dir: &Path, extra: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_gaussloc"))
        .arg("evaluate")
        .arg("--truth")
        .arg(dir.join("truth.json"))
        .args(extra)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn table_rows_and_subsets() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // b.png's truth leaves the 200-px-wide image: it forms the truncated subset.
    write(
        &d.join("truth.json"),
        &json!([
            row("a.png", 100.0, 40.0, 20.0),
            row("b.png", 190.0, 30.0, 20.0)
        ]),
    );
    write(
        &d.join("same.json"),
        &json!([
            row("a.png", 100.0, 40.0, 20.0),
            row("b.png", 190.0, 30.0, 20.0)
        ]),
    );
    write(
        &d.join("shifted.json"),
        &json!([row("a.png", 110.0, 40.0, 20.0)]),
    );
    write(
        &d.join("poses.json"),
        &json!([{"filename": "a.png", "silhouette_bbox": [60, 40, 140, 80]}, {"filename": "c.png"}]),
    );
    let json_out = d.join("summary.json");
    let (ok, stdout, stderr) = evaluate(
        d,
        &[
            "--pred",
            d.join("same.json").to_str().unwrap(),
            "--pred",
            d.join("shifted.json").to_str().unwrap(),
            "--name",
            "identical",
            "--image-size",
            "200x120",
            "--poses",
            d.join("poses.json").to_str().unwrap(),
            "--json",
            json_out.to_str().unwrap(),
            "--rubino-ellipse-box",
        ],
    );
    assert!(ok, "{stderr}");
    assert!(
        stdout.contains(
            "| identical | 2 | 1.00±0.00 | 1.00±0.00 | 1.00±0.00 | 0.00±0.00 | 0.00±0.00 |"
        ),
        "{stdout}"
    );
    assert!(stdout.contains("| identical (truncated) | 1 |"), "{stdout}");
    assert!(stdout.contains("| shifted | 1 |"), "{stdout}");
    assert!(
        !stdout.contains("shifted (truncated)"),
        "empty subsets get no row: {stdout}"
    );
    assert!(
        stderr.contains("shifted: 1 true frames have no prediction (first: b.png)"),
        "{stderr}"
    );
    assert!(
        stdout.contains("| Rubino et al. (true silhouette box) | 1 |"),
        "{stdout}"
    );
    // Axis-aligned truths are their own box ellipses.
    assert!(
        stdout.contains("| Rubino et al. (true ellipse box) | 2 | 1.00±0.00 |"),
        "{stdout}"
    );
    let summary: Value = serde_json::from_str(&std::fs::read_to_string(json_out).unwrap()).unwrap();
    let iou = summary["shifted"]["iou"]["mean"].as_f64().unwrap();
    assert!(iou > 0.5 && iou < 0.9, "{iou}");
    // The Rubino ellipse of a's box is a's true ellipse (box [60, 140] × [40, 80] ± ½ px).
    assert!(
        summary["Rubino et al. (true silhouette box)"]["mhd"]["mean"]
            .as_f64()
            .unwrap()
            < 2.0
    );
}

#[test]
fn errors_name_the_input() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write(
        &d.join("truth.json"),
        &json!([row("a.png", 100.0, 40.0, 20.0)]),
    );
    std::fs::write(d.join("bad.json"), "{not json").unwrap();
    let (ok, _, stderr) = evaluate(
        d,
        &[
            "--pred",
            d.join("bad.json").to_str().unwrap(),
            "--image-size",
            "200x120",
        ],
    );
    assert!(!ok);
    assert!(stderr.contains("bad.json"), "{stderr}");
    write(
        &d.join("other.json"),
        &json!([row("zzz.png", 100.0, 40.0, 20.0)]),
    );
    let (ok, _, stderr) = evaluate(
        d,
        &[
            "--pred",
            d.join("other.json").to_str().unwrap(),
            "--image-size",
            "200x120",
        ],
    );
    assert!(!ok);
    assert!(stderr.contains("no prediction matches"), "{stderr}");
}
