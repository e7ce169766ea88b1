//! `gaussloc calibrate`: fit a model's ellipse calibration ([`gaussloc::calibration`]) on a
//! data-set split with labels — the validation split, never the test split it is scored on.
//!
//! It runs the pipeline with the calibration off (E-DSNT's Gaussians as extracted, whatever the
//! model carries already), maps each true Gaussian onto the network grid through the frame's
//! own transform, fits, prints the split's metrics before and after, and writes the metadata
//! value. Then, on the calibrated ellipses, it fits the centre's uncertainty
//! ([`gaussloc::calibration::CentreUncertainty`]) and prints how the split's centre errors fall
//! against it. With `--holdout`, a second split (the test split) is scored with both, never
//! fitted on. `python -m gaussloc_train.calibration` puts the values into the model file.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;

use gaussloc::calibration::{
    CENTRE_METADATA_KEY, COVERAGE_OF_A_GAUSSIAN, CentreCoverage, CentreSample, CentreUncertainty,
    EllipseCalibration, METADATA_KEY,
};
use gaussloc::evaluation::{KeyedEllipse, score};
use gaussloc::geometry::Gaussian2;
use gaussloc::inference::{DEFAULT_MODEL_PATH, InferenceOptions, Model, resolve_model_path};
use gaussloc::labels::LabelRecord;
use gaussloc::metrics::MetricsSummary;
use gaussloc::msgs::{GaussianEllipse, Header};
use gaussloc::pipeline::{Pipeline, PipelineOptions};
use gaussloc::transform::NetTransform;

use super::predict::for_each_prediction;

#[derive(Args, Debug)]
pub struct CalibrateArgs {
    /// Data-set root (`images/`, `<split>.json`).
    #[arg(long)]
    data: PathBuf,
    /// Split to fit on.
    #[arg(long, default_value = "validation")]
    split: String,
    /// Its labels (default `<data>/labels/<split>.json`, as `gaussloc labels` writes them).
    #[arg(long)]
    truth: Option<PathBuf>,
    /// ONNX model.
    #[arg(long, default_value = DEFAULT_MODEL_PATH)]
    model: PathBuf,
    /// ONNX Runtime intra-op threads (0 = its default).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Where to write the calibration (the value of the model's `gaussloc.ellipse_calibration`).
    #[arg(long)]
    out: PathBuf,
    /// Where to write the centre's uncertainty (the value of the model's
    /// `gaussloc.centre_uncertainty`); it is fitted and printed either way.
    #[arg(long)]
    centre_out: Option<PathBuf>,
    /// A split to score the fitted calibration and centre uncertainty on, held out (e.g. `test`;
    /// its labels `<data>/labels/<split>.json`).
    #[arg(long)]
    holdout: Option<String>,
}

/// One frame: the extracted Gaussian and the truth on the network grid, the frame's transform
/// back to the source image, and the source image's size.
struct Frame {
    name: String,
    net: (Gaussian2, Gaussian2),
    transform: NetTransform,
    size: (u32, u32),
}

/// `g` (network grid) of frame `f` as `gaussloc evaluate` scores it: in source pixels, by name.
fn keyed(f: &Frame, g: &Gaussian2) -> Result<KeyedEllipse> {
    Ok(KeyedEllipse {
        key: f.name.clone(),
        ellipse: f.transform.gaussian_to_source(g)?.to_ellipse(),
        image_size: Some(f.size),
        confidence: None,
    })
}

/// The split's metrics against `truth` (the same scoring as `gaussloc evaluate`), calibrated by
/// `calibration` or as extracted.
fn summary(
    frames: &[Frame],
    truth: &[KeyedEllipse],
    calibration: Option<&EllipseCalibration>,
) -> Result<MetricsSummary> {
    let pred = frames
        .iter()
        .map(|f| match calibration {
            Some(c) => keyed(f, &c.apply(&f.net.0)?),
            None => keyed(f, &f.net.0),
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(score(&pred, truth, None).summary(|_| true))
}

/// The labelled frames of `split`: the pipeline's (uncalibrated) Gaussians with their truth,
/// both on the network grid.
fn labelled_frames(
    data: &std::path::Path,
    split: &str,
    truth_path: &std::path::Path,
    pipeline: &mut Pipeline,
) -> Result<Vec<Frame>> {
    let truth_rows: Vec<serde_json::Value> = gaussloc::dataset::parse_json(
        &std::fs::read_to_string(truth_path)
            .with_context(|| format!("reading {}", truth_path.display()))?,
    )
    .and_then(serde_json::from_value)
    .with_context(|| format!("parsing {} (a JSON array of labels)", truth_path.display()))?;
    // A row that is no label, or whose Gaussian is invalid, is named and left out, the rest
    // read (as `gaussloc evaluate` does); a file name labelled twice, differently, is left out
    // altogether, since which label is its truth is unknown.
    let mut truth = BTreeMap::new();
    let mut twice = BTreeSet::new();
    for (i, row) in truth_rows.into_iter().enumerate() {
        let r: LabelRecord = match serde_json::from_value(row) {
            Ok(r) => r,
            Err(e) => {
                eprintln!("warning: {}: row {i}: {e}; left out", truth_path.display());
                continue;
            }
        };
        match r.gaussian() {
            Ok(g) => {
                if truth
                    .insert(r.filename.clone(), g)
                    .is_some_and(|old| old != g)
                {
                    twice.insert(r.filename);
                }
            }
            Err(e) => eprintln!(
                "warning: {}: row {i} ({}): {e}; left out",
                truth_path.display(),
                r.filename
            ),
        }
    }
    for name in &twice {
        eprintln!(
            "warning: {}: {name} has two different labels; left out",
            truth_path.display()
        );
        truth.remove(name);
    }
    let mut frames = Vec::new();
    let mut unlabelled = 0usize;
    let mut unmappable = 0usize;
    let (failed, total) = for_each_prediction(data, split, pipeline, |name, r| {
        let Some(t) = truth.get(name) else {
            unlabelled += 1;
            return;
        };
        match r.transform.gaussian_to_net(t) {
            Ok(t_net) => frames.push(Frame {
                name: name.to_string(),
                net: (r.gaussian_net, t_net),
                transform: r.transform,
                size: (r.ellipse.image_width, r.ellipse.image_height),
            }),
            Err(e) => {
                eprintln!("{name}: the true Gaussian on the network grid: {e}");
                unmappable += 1;
            }
        }
    })?;
    if unlabelled > 0 {
        eprintln!(
            "{unlabelled} images have no label in {}",
            truth_path.display()
        );
    }
    if failed + unmappable > 0 {
        eprintln!("{failed} images could not be predicted, {unmappable} labels not mapped");
    }
    if frames.is_empty() {
        bail!("no labelled predictions among the {total} images of the {split} split");
    }
    Ok(frames)
}

/// Prints a row of the centre-coverage table (none for no frames).
fn coverage_row(name: &str, c: &CentreCoverage) {
    if c.frames == 0 {
        return;
    }
    let [a, b, d] = c.within.map(|w| format!("{:.1} %", 100.0 * w));
    outln!(
        "| {name} | {} | {a} | {b} | {d} | {:.2} |",
        c.frames,
        c.mean_nees
    );
}

pub fn run(args: CalibrateArgs) -> Result<std::process::ExitCode> {
    let truth_path_of = |split: &str| args.data.join("labels").join(format!("{split}.json"));
    let truth_path = args
        .truth
        .clone()
        .unwrap_or_else(|| truth_path_of(&args.split));
    let list = args.data.join(format!("{}.json", args.split));
    let camera = args.data.join("camera.json");
    let holdout =
        (args.holdout.as_deref()).map(|h| (args.data.join(format!("{h}.json")), truth_path_of(h)));
    // A held-out split is one the fit did not see: the fitted split again (by name, or by its
    // labels file under another path) would print in-sample figures as held out.
    if let (Some(h), Some((_, h_truth))) = (args.holdout.as_deref(), &holdout)
        && (h == args.split || same_file::is_same_file(h_truth, &truth_path).unwrap_or(false))
    {
        bail!(
            "--holdout {h} is the split the calibration is fitted on ({}): hold out another",
            truth_path.display()
        );
    }
    let mut inputs = vec![
        ("truth", truth_path.as_path()),
        ("split's image list", list.as_path()),
        ("camera file", camera.as_path()),
        ("model", args.model.as_path()),
    ];
    if let Some((list, truth)) = &holdout {
        inputs.push(("held-out split's image list", list));
        inputs.push(("held-out truth", truth));
    }
    let mut outputs = vec![args.out.as_path()];
    outputs.extend(args.centre_out.as_deref());
    super::check_outputs_are_not_inputs(&outputs, &inputs)?;
    if let Some(centre_out) = &args.centre_out
        && same_file::is_same_file(&args.out, centre_out).unwrap_or(centre_out == &args.out)
    {
        bail!(
            "--out and --centre-out are the same file, {}: give each its own",
            args.out.display()
        );
    }

    let options = InferenceOptions {
        threads: args.threads,
        ..InferenceOptions::default()
    };
    let model = Model::load(resolve_model_path(&args.model), &options)
        .with_context(|| format!("loading the model {}", args.model.display()))?;
    if model.spec().ellipse_calibration.is_some() {
        eprintln!(
            "{}: carries a calibration already; fitting on its uncalibrated output",
            args.model.display()
        );
    }
    let mut pipeline = Pipeline::new(
        model,
        PipelineOptions {
            ellipse_calibration: false,
            ..PipelineOptions::default()
        },
    );
    let frames = labelled_frames(&args.data, &args.split, &truth_path, &mut pipeline)?;
    let pairs: Vec<(Gaussian2, Gaussian2)> = frames.iter().map(|f| f.net).collect();
    let fitted = EllipseCalibration::fit(&pairs)
        .with_context(|| format!("fitting on {} frames", pairs.len()))?;
    let fitted_on = format!(
        "{} split of {} ({} images), gaussloc calibrate",
        args.split,
        args.data.display(),
        pairs.len()
    );
    // The centre's uncertainty is of the ellipses as published: the calibrated ones, truncated
    // by the source image's border as the message says.
    let calibrated = |frames: &[Frame]| -> Result<Vec<CentreSample>> {
        frames
            .iter()
            .map(|f| {
                let pred = fitted.apply(&f.net.0)?;
                let source = f.transform.gaussian_to_source(&pred)?;
                let c = source.covariance;
                let truncated = GaussianEllipse::from_gaussian(
                    Header::default(),
                    [source.mean.x, source.mean.y],
                    [c[(0, 0)], c[(0, 1)], c[(1, 0)], c[(1, 1)]],
                    1.0,
                    f.size.0,
                    f.size.1,
                )
                .truncated;
                Ok(CentreSample {
                    pred,
                    truth: f.net.1,
                    truncated,
                })
            })
            .collect()
    };
    let centre_pairs = calibrated(&frames)?;
    let centre = CentreUncertainty::fit(&centre_pairs)
        .with_context(|| format!("fitting the centre's uncertainty on {} frames", pairs.len()))?
        .with_calibration(Some(fitted));
    // Both fitted: now the files (a failed fit writes neither).
    super::write_text_file(&args.out, fitted.to_json(Some(&fitted_on)))?;
    if let Some(path) = &args.centre_out {
        super::write_text_file(path, centre.to_json(Some(&fitted_on)))?;
    }

    outln!(
        "{METADATA_KEY}: a0 {:.6}, a1 {:.6}, a2 {:.6}, b {:.6} ({} frames)",
        fitted.a0,
        fitted.a1,
        fitted.a2,
        fitted.b,
        pairs.len()
    );
    outln!("{}", MetricsSummary::markdown_header());
    let truth = frames
        .iter()
        .map(|f| keyed(f, &f.net.1))
        .collect::<Result<Vec<_>>>()?;
    for (name, c) in [
        ("extracted (uncalibrated)", None),
        ("calibrated (in-sample)", Some(&fitted)),
    ] {
        outln!("{}", summary(&frames, &truth, c)?.markdown_row(name));
    }
    let holdout = match &args.holdout {
        Some(split) => {
            let h = labelled_frames(&args.data, split, &truth_path_of(split), &mut pipeline)?;
            let truth = h
                .iter()
                .map(|f| keyed(f, &f.net.1))
                .collect::<Result<Vec<_>>>()?;
            for (name, c) in [
                (format!("{split}: extracted (uncalibrated)"), None),
                (format!("{split}: calibrated (held out)"), Some(&fitted)),
            ] {
                outln!("{}", summary(&h, &truth, c)?.markdown_row(&name));
            }
            Some((split, calibrated(&h)?))
        }
        None => None,
    };

    outln!();
    outln!(
        "{CENTRE_METADATA_KEY}: C = k² Σ + f² I, k {:.6} ({:.6} truncated), f {:.6} px of the \
         network grid",
        centre.scale,
        centre.scale_truncated,
        centre.floor_px
    );
    // The form's ablation: one k for every frame (the truncated ones marked as not).
    let untruncated: Vec<CentreSample> = centre_pairs
        .iter()
        .map(|s| CentreSample {
            truncated: false,
            ..*s
        })
        .collect();
    let one_k = CentreUncertainty::fit(&untruncated)
        .and_then(|u| CentreUncertainty::new(u.scale, u.scale, u.floor_px));
    match &one_k {
        Ok(u) => outln!(
            "(with one k for all frames: k {:.6}, f {:.6})",
            u.scale,
            u.floor_px
        ),
        Err(e) => eprintln!("one k for all frames: {e}"),
    }
    outln!("| centre error under | frames | within 1 σ | 2 σ | 3 σ | mean NEES |");
    outln!("|---|---|---|---|---|---|");
    let [a, b, d] = COVERAGE_OF_A_GAUSSIAN.map(|w| format!("{:.1} %", 100.0 * w));
    outln!("| (a 2-D Gaussian) | | {a} | {b} | {d} | 2.00 |");
    let spread = CentreUncertainty::new(1.0, 1.0, 0.0)?;
    coverage_row(
        &format!("{}: the spread Σ (k = 1, f = 0)", args.split),
        &spread.coverage(&centre_pairs),
    );
    let splits = std::iter::once((args.split.as_str(), "in-sample", &centre_pairs)).chain(
        holdout
            .iter()
            .map(|(split, h)| (split.as_str(), "held out", h)),
    );
    for (split, kind, samples) in splits {
        coverage_row(&format!("{split}: C ({kind})"), &centre.coverage(samples));
        for (part, truncated) in [("inside the image", false), ("truncated", true)] {
            let subset: Vec<CentreSample> = samples
                .iter()
                .filter(|s| s.truncated == truncated)
                .copied()
                .collect();
            coverage_row(&format!("{split}: C, {part}"), &centre.coverage(&subset));
            if let (true, Ok(one_k)) = (truncated, &one_k) {
                coverage_row(
                    &format!("{split}: C with one k for all, {part}"),
                    &one_k.coverage(&subset),
                );
            }
        }
    }
    eprintln!("calibration written to {}", args.out.display());
    if let Some(path) = &args.centre_out {
        eprintln!("centre uncertainty written to {}", path.display());
    }
    Ok(std::process::ExitCode::SUCCESS)
}
