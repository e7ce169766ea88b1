//! `gaussloc evaluate` on labels-format JSON: identical predictions score perfectly, a shifted
//! prediction scores worse, the Rubino baseline row comes from `silhouette_bbox`.

use std::path::Path;
use std::process::{Command, Stdio};

use serde_json::{Value, json};

fn write(path: &Path, v: &Value) {
    std::fs::write(path, serde_json::to_string_pretty(v).unwrap()).unwrap();
}

fn row(name: &str, cx: f64, a: f64, b: f64) -> Value {
    json!({"filename": name, "mean": [cx, 60.0], "covariance": [[a * a, 0.0], [0.0, b * b]],
           "ellipse": {"center": [cx, 60.0], "semi_major": a, "semi_minor": b, "angle": 0.0},
           "bbox": [cx - a, 60.0 - b, cx + a, 60.0 + b]})
}

/// `gaussloc evaluate --truth DIR/truth.json EXTRA...`.
fn evaluate_command(dir: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_gaussloc"));
    c.arg("evaluate")
        .arg("--truth")
        .arg(dir.join("truth.json"))
        .args(extra);
    c
}

fn evaluate(dir: &Path, extra: &[&str]) -> (bool, String, String) {
    let out = evaluate_command(dir, extra).output().unwrap();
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
    // Which file is bad is said: the truth or the predictions.
    std::fs::write(d.join("junk.mcap"), "not a recording").unwrap();
    let (ok, _, stderr) = evaluate(d, &["--pred", d.join("junk.mcap").to_str().unwrap()]);
    assert!(!ok);
    assert!(
        stderr.contains("reading the predictions, ") && stderr.contains("junk.mcap"),
        "{stderr}"
    );
    // Without an image size, JSON frames cannot be scored: that is what is said.
    write(
        &d.join("same.json"),
        &json!([row("a.png", 100.0, 40.0, 20.0)]),
    );
    let (ok, _, stderr) = evaluate(d, &["--pred", d.join("same.json").to_str().unwrap()]);
    assert!(!ok);
    assert!(
        stderr.contains("no image size: give --image-size or --camera"),
        "{stderr}"
    );
    // Two predictions of one name would share a row (and a --json key).
    std::fs::create_dir(d.join("again")).unwrap();
    write(
        &d.join("again/same.json"),
        &json!([row("a.png", 100.0, 40.0, 20.0)]),
    );
    let (ok, _, stderr) = evaluate(
        d,
        &[
            "--pred",
            d.join("same.json").to_str().unwrap(),
            "--pred",
            d.join("again/same.json").to_str().unwrap(),
            "--image-size",
            "200x120",
        ],
    );
    assert!(!ok);
    assert!(
        stderr.contains("two predictions are named \"same\""),
        "{stderr}"
    );
}

/// A row that cannot be read is named and left out; the others are scored.
#[test]
fn a_bad_row_is_skipped_and_named() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write(
        &d.join("truth.json"),
        &json!([
            row("a.png", 100.0, 40.0, 20.0),
            row("b.png", 60.0, 30.0, 20.0)
        ]),
    );
    write(
        &d.join("pred.json"),
        &json!([row("a.png", 100.0, 40.0, 20.0), {"filename": "b.png"}]),
    );
    let (ok, stdout, stderr) = evaluate(
        d,
        &[
            "--pred",
            d.join("pred.json").to_str().unwrap(),
            "--image-size",
            "200x120",
        ],
    );
    assert!(ok, "{stderr}");
    assert!(
        stderr.contains("warning: skipped in the predictions: ")
            && stderr.contains("pred.json: row 1: missing field `ellipse`"),
        "{stderr}"
    );
    assert!(
        stderr.contains("1 true frames have no prediction (first: b.png)"),
        "{stderr}"
    );
    assert!(stdout.contains("| pred | 1 | 1.00±0.00 |"), "{stdout}");
    // The means are over 1 of the 2 true frames: said, so a prediction set that leaves frames
    // out does not pass for a better one.
    assert!(
        stderr.contains("warning: pred: 1 of 2 true frames scored; the 1 others"),
        "{stderr}"
    );
}

/// Predictions of frames the truth does not have are counted, not silently dropped; a
/// `silhouette_bbox` with a non-number in it is refused, not read as the numbers it holds.
#[test]
fn unmatched_predictions_and_bad_boxes_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write(
        &d.join("truth.json"),
        &json!([row("a.png", 100.0, 40.0, 20.0)]),
    );
    write(
        &d.join("pred.json"),
        &json!([
            row("a.png", 100.0, 40.0, 20.0),
            row("other1.png", 100.0, 40.0, 20.0),
            row("other2.png", 100.0, 40.0, 20.0)
        ]),
    );
    write(
        &d.join("poses.json"),
        &json!([{"filename": "a.png", "silhouette_bbox": ["a", 60, 40, 140, 80]}]),
    );
    let (ok, _, stderr) = evaluate(
        d,
        &[
            "--pred",
            d.join("pred.json").to_str().unwrap(),
            "--image-size",
            "200x120",
            "--poses",
            d.join("poses.json").to_str().unwrap(),
        ],
    );
    assert!(!ok, "no row has a usable silhouette_bbox: {stderr}");
    assert!(
        stderr.contains("pred: 2 predictions match no true frame (first: other1.png)"),
        "{stderr}"
    );
    assert!(
        stderr.contains("row 0 (a.png): silhouette_bbox needs 4 numbers"),
        "{stderr}"
    );
}

/// `--json` naming one of the inputs is refused before anything is read or written (it
/// replaced the truth with the metrics).
#[test]
fn the_json_output_may_not_be_an_input() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let truth = json!([row("a.png", 100.0, 40.0, 20.0)]);
    write(&d.join("truth.json"), &truth);
    write(&d.join("pred.json"), &truth);
    for target in ["truth.json", "pred.json"] {
        let (ok, _, stderr) = evaluate(
            d,
            &[
                "--pred",
                d.join("pred.json").to_str().unwrap(),
                "--image-size",
                "200x120",
                "--json",
                d.join(".").join(target).to_str().unwrap(),
            ],
        );
        assert!(!ok);
        assert!(stderr.contains("it would be overwritten"), "{stderr}");
        let kept: Value =
            serde_json::from_str(&std::fs::read_to_string(d.join(target)).unwrap()).unwrap();
        assert_eq!(kept, truth);
    }
}

/// A recording with a damaged chunk is read on past it: the frames of the other chunks are
/// scored, the damage named, and the exit status is 1.
#[test]
fn a_damaged_recording_is_scored_on_what_could_be_read() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let mut bytes = std::fs::read(root.join("recordings/tumbling.mcap")).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let middle = &summary.chunk_indexes[summary.chunk_indexes.len() / 2];
    bytes[(middle.chunk_start_offset + middle.chunk_length / 2) as usize] ^= 0x40;
    let damaged = dir.path().join("damaged.mcap");
    std::fs::write(&damaged, &bytes).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_gaussloc"))
        .arg("evaluate")
        .arg("--truth")
        .arg(root.join("recordings/tumbling.mcap"))
        .arg("--pred")
        .arg(&damaged)
        .args(["--pred-topic", "/gaussloc/ground_truth"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("warning: reading the predictions: ")
            && stderr.contains("damaged.mcap: damaged chunk at byte offset"),
        "{stderr}"
    );
    assert!(
        stderr.contains("error: 1 read error in the inputs"),
        "{stderr}"
    );
    // The truth scored against itself, less the damaged chunk's frames.
    let scored: usize = (stdout.lines())
        .find_map(|l| l.strip_prefix("| damaged | "))
        .and_then(|l| l.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{stdout}"));
    assert!((1..90).contains(&scored), "{stdout}");
    assert!(
        stdout.contains(&format!("| damaged | {scored} | 1.00±0.00 |")),
        "{stdout}"
    );
}

#[test]
fn breakdown_rows_by_range_and_background() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let truth = json!([
        row("a.png", 100.0, 40.0, 20.0),
        row("b.png", 60.0, 30.0, 20.0)
    ]);
    write(&d.join("truth.json"), &truth);
    // Only a.png is predicted off its truth, so its rows are the ones below 1.
    write(
        &d.join("pred.json"),
        &json!([
            row("a.png", 110.0, 40.0, 20.0),
            row("b.png", 60.0, 30.0, 20.0)
        ]),
    );
    write(
        &d.join("poses.json"),
        &json!([
            {"filename": "a.png", "q_vbs2tango_true": [1, 0, 0, 0], "r_Vo2To_vbs_true": [0, 3, 4],
             "earth_background": true, "silhouette_bbox": [60, 40, 140, 80]},
            {"filename": "b.png", "q_vbs2tango_true": [1, 0, 0, 0], "r_Vo2To_vbs_true": [0, 0, 12],
             "earth_background": false, "silhouette_bbox": [30, 40, 90, 80]},
            {"filename": "c.png", "q_vbs2tango_true": [1, 0, 0, 0]},
            {"filename": "d.png", "q_vbs2tango_true": [1, 0, 0, 0], "r_Vo2To_vbs_true": [0, 0, 8],
             "earth_background": "yes"}
        ]),
    );
    let pred = d.join("pred.json");
    let poses = d.join("poses.json");
    let args = [
        "--pred",
        pred.to_str().unwrap(),
        "--name",
        "m",
        "--image-size",
        "200x120",
        "--poses",
        poses.to_str().unwrap(),
        "--breakdown",
    ];
    let (ok, stdout, stderr) = evaluate(d, &args);
    assert!(ok, "{stderr}");
    // a.png is at 5 m exactly: bins are closed below, so it falls in 5–10 m.
    assert!(stdout.contains("| m (range 5–10 m) | 1 |"), "{stdout}");
    assert!(
        stdout.contains("| m (range 10–20 m) | 1 | 1.00±0.00 |"),
        "{stdout}"
    );
    assert!(
        !stdout.contains("range < 5 m") && !stdout.contains("range ≥ 20 m"),
        "empty bins get no row: {stdout}"
    );
    assert!(
        stdout.contains("| m (black sky) | 1 | 1.00±0.00 |"),
        "{stdout}"
    );
    let earth = stdout
        .lines()
        .find(|l| l.starts_with("| m (Earth behind) | 1 |"))
        .unwrap_or_else(|| panic!("{stdout}"));
    assert!(!earth.contains("| 1.00±0.00 |"), "{earth}");
    // The baseline gets the same rows.
    assert!(
        stdout.contains("| Rubino et al. (true silhouette box) (black sky) | 1 |"),
        "{stdout}"
    );
    assert!(
        stderr.contains("poses.json: row 2 (c.png)") && stderr.contains("r_Vo2To_vbs_true"),
        "the unreadable row is named: {stderr}"
    );
    assert!(
        stderr.contains("poses.json: row 3 (d.png): earth_background is not a boolean"),
        "{stderr}"
    );
    assert!(!stderr.contains("no breakdown rows"), "{stderr}");
    // A pose list none of whose frames is a true frame (as with a recording's truth, keyed by
    // stamp) gives no breakdown row: said, not silent.
    write(
        &d.join("elsewhere.json"),
        &json!([{"filename": "x.png", "q_vbs2tango_true": [1, 0, 0, 0],
                 "r_Vo2To_vbs_true": [0, 0, 8], "earth_background": true}]),
    );
    let elsewhere = d.join("elsewhere.json");
    let mut other = args.to_vec();
    other[7] = elsewhere.to_str().unwrap();
    let (_, _, stderr) = evaluate(d, &other);
    assert!(
        stderr.contains("--breakdown: no frame of") && stderr.contains("no breakdown rows"),
        "{stderr}"
    );

    // Custom edges; bad edges and --breakdown without --poses are refused.
    let mut custom = args.to_vec();
    custom.extend(["--range-edges", "8"]);
    let (ok, stdout, stderr) = evaluate(d, &custom);
    assert!(ok, "{stderr}");
    assert!(stdout.contains("| m (range < 8 m) | 1 |"), "{stdout}");
    assert!(stdout.contains("| m (range ≥ 8 m) | 1 |"), "{stdout}");
    let mut bad = args.to_vec();
    bad.extend(["--range-edges", "10,5"]);
    let (ok, _, stderr) = evaluate(d, &bad);
    assert!(!ok && stderr.contains("--range-edges"), "{stderr}");
    let (ok, _, stderr) = evaluate(
        d,
        &[
            "--pred",
            pred.to_str().unwrap(),
            "--image-size",
            "200x120",
            "--breakdown",
        ],
    );
    assert!(!ok && stderr.contains("--poses"), "{stderr}");
}

/// A truth file scored against itself: one table row on standard output.
fn self_scored(dir: &Path) -> Command {
    write(
        &dir.join("truth.json"),
        &json!([row("a.png", 100.0, 40.0, 20.0)]),
    );
    let truth = dir.join("truth.json");
    evaluate_command(
        dir,
        &["--pred", truth.to_str().unwrap(), "--image-size", "200x120"],
    )
}

/// `gaussloc evaluate ... | head -1`: a reader that closes the pipe ends the table quietly
/// (it used to panic in `println!`).
#[test]
fn closed_stdout_is_not_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let mut child = self_scored(dir.path())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let o = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

/// Any other failure to write the table (here a full device) is an error, named, not a panic.
#[test]
fn unwritable_stdout_fails_the_command() {
    let Ok(full) = std::fs::OpenOptions::new().write(true).open("/dev/full") else {
        return; // not Linux
    };
    let dir = tempfile::tempdir().unwrap();
    let o = self_scored(dir.path()).stdout(full).output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{stderr}");
    assert!(
        stderr.contains("error: writing to standard output"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
}

/// A topic given without its leading `/` is the absolute one a node in `/` publishes, as a
/// recording names it (before: "no ellipses on gaussloc/ground_truth").
#[test]
fn a_relative_topic_is_read_as_the_absolute_one() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let recording = root.join("recordings/tumbling.mcap");
    let out = Command::new(env!("CARGO_BIN_EXE_gaussloc"))
        .arg("evaluate")
        .arg("--truth")
        .arg(&recording)
        .args(["--truth-topic", "gaussloc/ground_truth"])
        .arg("--pred")
        .arg(&recording)
        .args(["--pred-topic", "gaussloc/ground_truth"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.contains("| tumbling | 90 | 1.00±0.00 |"), "{stdout}");
}

/// One prediction file that cannot be scored (no frame matches, or it cannot be read) costs
/// only its own row: the others are printed and written, and the exit status says it. Before,
/// the first such file stopped the command, the rows of the others lost.
#[test]
fn an_unscored_prediction_costs_only_its_row() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write(
        &d.join("truth.json"),
        &json!([row("a.png", 100.0, 40.0, 20.0)]),
    );
    write(
        &d.join("good.json"),
        &json!([row("a.png", 101.0, 40.0, 20.0)]),
    );
    write(
        &d.join("other.json"),
        &json!([row("zzz.png", 100.0, 40.0, 20.0)]),
    );
    std::fs::write(d.join("bad.json"), "{not json").unwrap();
    let json_out = d.join("table.json");
    let (ok, stdout, stderr) = evaluate(
        d,
        &[
            "--pred",
            d.join("other.json").to_str().unwrap(),
            "--pred",
            d.join("bad.json").to_str().unwrap(),
            "--pred",
            d.join("good.json").to_str().unwrap(),
            "--image-size",
            "200x120",
            "--json",
            json_out.to_str().unwrap(),
        ],
    );
    assert!(!ok, "{stderr}");
    assert!(stdout.contains("| good |"), "{stdout}");
    assert!(
        stderr.contains("other.json: no prediction matches")
            && stderr.contains("bad.json")
            && stderr.contains("2 of 3 prediction files not scored"),
        "{stderr}"
    );
    let table: Value = serde_json::from_str(&std::fs::read_to_string(&json_out).unwrap()).unwrap();
    assert!(table.get("good").is_some(), "{table}");
}
