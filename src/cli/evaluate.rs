//! `gaussloc evaluate`: the paper's metrics table for predictions against ground truth.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use serde_json::Value;

use gaussloc::dataset::{parse_pose_row, read_camera};
use gaussloc::evaluation::{KeyedEllipse, Scores, score};
use gaussloc::geometry::Ellipse;
use gaussloc::metrics::MetricsSummary;
use gaussloc::transform::parse_size;

use super::{read_ellipse_file, write_text_file};

#[derive(Args, Debug)]
pub struct EvaluateArgs {
    /// Ground truth: a labels JSON (`gaussloc labels`) or an MCAP recording.
    #[arg(long)]
    truth: PathBuf,
    /// Topic of the true `GaussianEllipse` messages in an MCAP truth.
    #[arg(long, default_value = "/gaussloc/ground_truth")]
    truth_topic: String,
    /// Predictions (repeatable): labels-format JSON or MCAP (a replay's output).
    #[arg(long, required = true)]
    pred: Vec<PathBuf>,
    /// Row names for the predictions, in order (default: the file stems).
    #[arg(long)]
    name: Vec<String>,
    /// Topic of the predicted `GaussianEllipse` messages in an MCAP prediction.
    #[arg(long, default_value = "/gaussloc/ellipse")]
    pred_topic: String,
    /// Image size for JSON inputs, WIDTHxHEIGHT (or give --camera).
    #[arg(long, value_parser = parse_size)]
    image_size: Option<(u32, u32)>,
    /// SPEED+ camera.json giving the image size for JSON inputs.
    #[arg(long)]
    camera: Option<PathBuf>,
    /// The data set's pose list of the split: adds the Rubino et al. bounding-box ellipse
    /// baseline from its `silhouette_bbox` fields.
    #[arg(long)]
    poses: Option<PathBuf>,
    /// Add the Rubino et al. baseline on the true ellipse's own bounding box (the box a detector
    /// trained on ellipse boxes would give at best), beside the silhouette-box one.
    #[arg(long)]
    rubino_ellipse_box: bool,
    /// Add rows per condition from the --poses list: by range (see --range-edges) and, where the
    /// rows carry the simulator's `earth_background` flag, Earth behind vs black sky.
    #[arg(long, requires = "poses")]
    breakdown: bool,
    /// Range-bin edges in metres for --breakdown, increasing (bins below the first, between
    /// each pair, and from the last up).
    #[arg(long, value_delimiter = ',', default_value = "5,10,20")]
    range_edges: Vec<f64>,
    /// Also write the summaries as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// The rows of a data set's pose list (`--poses`), read once for the baseline and the breakdown.
fn read_pose_list(poses: &Path) -> Result<Vec<Value>> {
    let text =
        std::fs::read_to_string(poses).with_context(|| format!("reading {}", poses.display()))?;
    let rows = gaussloc::dataset::parse_json(&text)
        .with_context(|| format!("parsing {}", poses.display()))?;
    serde_json::from_value(rows).with_context(|| format!("{}: not a JSON array", poses.display()))
}

/// Rubino et al.'s baseline: the axis-aligned ellipse inscribed in each true silhouette box.
fn rubino_baseline(poses: &Path, rows: &[Value]) -> Result<Vec<KeyedEllipse>> {
    let mut out = Vec::new();
    for (i, row) in rows.iter().enumerate() {
        let (Some(name), Some(bbox)) =
            (row["filename"].as_str(), row["silhouette_bbox"].as_array())
        else {
            continue;
        };
        // Every entry a number: dropping a non-number first would make ["a", 1, 2, 3, 4] a box.
        let b: Vec<f64> = bbox.iter().map_while(Value::as_f64).collect();
        if b.len() != 4 || bbox.len() != 4 {
            eprintln!(
                "{}: row {i} ({name}): silhouette_bbox needs 4 numbers",
                poses.display()
            );
            continue;
        }
        // The silhouette box holds whole pixels [xmin, xmax]: its edges are half a pixel out.
        match Ellipse::inscribed_in_bbox([b[0] - 0.5, b[1] - 0.5, b[2] + 0.5, b[3] + 0.5]) {
            Ok(e) => out.push(KeyedEllipse {
                key: name.to_string(),
                ellipse: e,
                image_size: None,
                confidence: None,
            }),
            Err(e) => eprintln!("{}: row {i} ({name}): {e}", poses.display()),
        }
    }
    if out.is_empty() {
        bail!("{}: no row has a silhouette_bbox", poses.display());
    }
    Ok(out)
}

/// A named subset of frames (by key) that gets its own row per prediction set.
struct Subset {
    label: String,
    keys: BTreeSet<String>,
}

/// The --breakdown subsets from a pose list: range bins on `‖r_Vo2To_vbs_true‖` and, if any row
/// has `earth_background`, the two backgrounds. A row that cannot be read is reported (file and
/// row) and left out of every bin.
fn condition_subsets(poses: &Path, rows: &[Value], edges: &[f64]) -> Result<Vec<Subset>> {
    if edges.is_empty()
        || edges.iter().any(|e| !e.is_finite() || *e <= 0.0)
        || edges.windows(2).any(|w| w[0] >= w[1])
    {
        bail!("--range-edges must be positive, finite and increasing: {edges:?}");
    }
    let mut bins: Vec<Subset> = (0..=edges.len())
        .map(|i| Subset {
            label: match i {
                0 => format!("range < {} m", edges[0]),
                i if i == edges.len() => format!("range ≥ {} m", edges[i - 1]),
                i => format!("range {}–{} m", edges[i - 1], edges[i]),
            },
            keys: BTreeSet::new(),
        })
        .collect();
    let mut earth = Subset {
        label: "Earth behind".into(),
        keys: BTreeSet::new(),
    };
    let mut black = Subset {
        label: "black sky".into(),
        keys: BTreeSet::new(),
    };
    for (i, row) in rows.iter().enumerate() {
        let pose = match parse_pose_row(i, row) {
            Ok(p) => p,
            Err(e) => {
                eprintln!("{}: {e}", poses.display());
                continue;
            }
        };
        let range = pose.r.iter().map(|x| x * x).sum::<f64>().sqrt();
        let bin = edges.iter().take_while(|e| range >= **e).count();
        bins[bin].keys.insert(pose.filename.clone());
        match row.get("earth_background").map(Value::as_bool) {
            Some(Some(true)) => earth.keys.insert(pose.filename),
            Some(Some(false)) => black.keys.insert(pose.filename),
            Some(None) => {
                eprintln!(
                    "{}: row {i} ({}): earth_background is not a boolean",
                    poses.display(),
                    pose.filename
                );
                false
            }
            None => false,
        };
    }
    if !earth.keys.is_empty() || !black.keys.is_empty() {
        bins.extend([earth, black]);
    }
    Ok(bins)
}

/// Whether the true 1-σ ellipse leaves the image (the target is partly out of frame).
fn truncated(t: &KeyedEllipse, size: (u32, u32)) -> bool {
    t.ellipse
        .to_gaussian()
        .is_ok_and(|g| g.leaves_image(size.0, size.1))
}

fn report(name: &str, scores: &Scores, subsets: &[Subset]) -> Vec<(String, MetricsSummary)> {
    for (key, e) in &scores.failed {
        eprintln!("{name}: frame {key}: not scored: {e}");
    }
    if let Some(first) = scores.sizeless.first() {
        eprintln!(
            "{name}: {} frames (first: {first}) not scored: no image size (give --image-size or \
             --camera)",
            scores.sizeless.len()
        );
    }
    if !scores.missing.is_empty() {
        eprintln!(
            "{name}: {} true frames have no prediction (first: {})",
            scores.missing.len(),
            scores.missing[0]
        );
    }
    if let Some(first) = scores.unmatched.first() {
        eprintln!(
            "{name}: {} predictions match no true frame (first: {first}): not scored",
            scores.unmatched.len()
        );
    }
    // The table's means are over the scored frames only: a prediction set that leaves frames
    // out, or gives invalid ellipses for them, is not scored on them, so say how many.
    let left_out = scores.missing.len() + scores.failed.len() + scores.sizeless.len();
    if left_out > 0 {
        eprintln!(
            "warning: {name}: {} of {} true frames scored; the {left_out} others (no \
             prediction, or not scorable: above) are not in its means",
            scores.pairs.len(),
            scores.pairs.len() + left_out
        );
    }
    if let Some(first) = scores.ambiguous.first() {
        eprintln!(
            "warning: {name}: {} frames (first: {first}) carry a stamp or file name that two \
             different truths carry (recordings joined end to end?): not scored, as they cannot \
             be paired",
            scores.ambiguous.len()
        );
    }
    if let Some(first) = scores.repeated.first() {
        eprintln!(
            "warning: {name}: {} frames (first: {first}) have more than one prediction (a raw \
             and a compressed image topic?): the last is scored",
            scores.repeated.len()
        );
    }
    let mut rows = vec![(name.to_string(), scores.summary(|_| true))];
    for s in subsets {
        let summary = scores.summary(|k| s.keys.contains(k));
        if summary.iou.count > 0 {
            rows.push((format!("{name} ({})", s.label), summary));
        }
    }
    rows
}

pub fn run(args: EvaluateArgs) -> Result<std::process::ExitCode> {
    if let Some(json) = &args.json {
        let mut inputs = vec![("truth", args.truth.as_path())];
        inputs.extend(args.pred.iter().map(|p| ("prediction file", p.as_path())));
        inputs.extend(args.camera.as_deref().map(|c| ("camera file", c)));
        inputs.extend(args.poses.as_deref().map(|p| ("pose list", p)));
        super::check_outputs_are_not_inputs(&[json], &inputs)?;
    }
    let size = match (&args.image_size, &args.camera) {
        (Some(s), _) => Some(*s),
        (None, Some(c)) => {
            let cam = read_camera(c)?;
            Some((cam.width, cam.height))
        }
        (None, None) => None,
    };
    let names: Vec<String> = (args.pred.iter().enumerate())
        .map(|(i, pred_path)| {
            args.name.get(i).cloned().unwrap_or_else(|| {
                pred_path
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default()
            })
        })
        .collect();
    // Rows are keyed by name (in the --json output too), so two predictions may not share one.
    for (i, name) in names.iter().enumerate() {
        if names[..i].contains(name) {
            bail!("two predictions are named {name:?}: give each a --name");
        }
    }
    let mut read_errors = 0;
    let truth = read_ellipse_file(
        &args.truth,
        &args.truth_topic,
        "the truth",
        &mut read_errors,
    )?;
    let mut subsets = vec![Subset {
        label: "truncated".into(),
        keys: truth
            .iter()
            .filter(|t| t.image_size.or(size).is_some_and(|s| truncated(t, s)))
            .map(|t| t.key.clone())
            .collect(),
    }];
    let pose_rows = args.poses.as_deref().map(read_pose_list).transpose()?;
    if let (true, Some(poses), Some(list)) = (args.breakdown, &args.poses, &pose_rows) {
        let conditions = condition_subsets(poses, list, &args.range_edges)?;
        // The pose list names frames by file: a truth keyed otherwise (an MCAP's stamps) has
        // none of them, and every breakdown row would be left out without a word.
        let truth_keys: BTreeSet<&str> = truth.iter().map(|t| t.key.as_str()).collect();
        if !conditions
            .iter()
            .any(|c| c.keys.iter().any(|k| truth_keys.contains(k.as_str())))
        {
            eprintln!(
                "warning: --breakdown: no frame of {} is a true frame of {} (a recording's \
                 frames are keyed by stamp, a pose list's by file name): no breakdown rows",
                poses.display(),
                args.truth.display()
            );
        }
        subsets.extend(conditions);
    }
    let mut rows = Vec::new();
    // A prediction file that cannot be scored is said and the others are: one bad file does
    // not cost the rows of the rest (the exit status says it).
    let mut unscored = 0;
    for (pred_path, name) in args.pred.iter().zip(names) {
        let pred = match read_ellipse_file(
            pred_path,
            &args.pred_topic,
            "the predictions",
            &mut read_errors,
        ) {
            Ok(pred) => pred,
            Err(e) => {
                eprintln!("error: {}", super::error_line(&e));
                unscored += 1;
                continue;
            }
        };
        let scores = score(&pred, &truth, size);
        if scores.pairs.is_empty() && !scores.sizeless.is_empty() {
            eprintln!(
                "error: {}: the frames have no image size: give --image-size or --camera",
                pred_path.display()
            );
            unscored += 1;
            continue;
        }
        if scores.pairs.is_empty() {
            eprintln!(
                "error: {}: no prediction matches a true frame of {}",
                pred_path.display(),
                args.truth.display()
            );
            unscored += 1;
            continue;
        }
        rows.extend(report(&name, &scores, &subsets));
    }
    if let (Some(poses), Some(list)) = (&args.poses, &pose_rows) {
        let scores = score(&rubino_baseline(poses, list)?, &truth, size);
        rows.extend(report(
            "Rubino et al. (true silhouette box)",
            &scores,
            &subsets,
        ));
    }
    if args.rubino_ellipse_box {
        let boxed: Vec<KeyedEllipse> = truth
            .iter()
            .filter_map(|t| {
                let b = t.ellipse.to_gaussian().ok()?.bbox();
                Some(KeyedEllipse {
                    ellipse: Ellipse::inscribed_in_bbox(b).ok()?,
                    ..t.clone()
                })
            })
            .collect();
        let scores = score(&boxed, &truth, size);
        rows.extend(report(
            "Rubino et al. (true ellipse box)",
            &scores,
            &subsets,
        ));
    }
    if rows.is_empty() {
        bail!("nothing was scored: no prediction file could be (above)");
    }
    outln!("{}", MetricsSummary::markdown_header());
    for (name, summary) in &rows {
        outln!("{}", summary.markdown_row(name));
    }
    if let Some(path) = &args.json {
        let map: serde_json::Map<String, Value> = rows
            .iter()
            .map(|(n, s)| (n.clone(), serde_json::to_value(s).unwrap_or(Value::Null)))
            .collect();
        write_text_file(path, serde_json::to_string_pretty(&map)?)?;
    }
    if unscored > 0 {
        eprintln!(
            "error: {unscored} of {} prediction files not scored (above)",
            args.pred.len()
        );
        return Ok(std::process::ExitCode::FAILURE);
    }
    Ok(super::damaged_inputs_status(read_errors))
}
