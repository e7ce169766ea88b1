//! `gaussloc calibrate`: fit a model's ellipse calibration ([`gaussloc::calibration`]) on a
//! data-set split with labels — the validation split, never the test split it is scored on.
//!
//! It runs the pipeline with the calibration off (E-DSNT's Gaussians as extracted, whatever the
//! model carries already), maps each true Gaussian onto the network grid through the frame's
//! own transform, fits, prints the split's metrics before and after, and writes the metadata
//! value. `python -m gaussloc_train.calibration` puts it into the model file.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;

use gaussloc::calibration::{EllipseCalibration, METADATA_KEY};
use gaussloc::evaluation::{KeyedEllipse, score};
use gaussloc::geometry::Gaussian2;
use gaussloc::inference::{DEFAULT_MODEL_PATH, InferenceOptions, Model, resolve_model_path};
use gaussloc::labels::LabelRecord;
use gaussloc::metrics::MetricsSummary;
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

pub fn run(args: CalibrateArgs) -> Result<std::process::ExitCode> {
    let truth_path = args.truth.clone().unwrap_or_else(|| {
        args.data
            .join("labels")
            .join(format!("{}.json", args.split))
    });
    let truth_rows: Vec<LabelRecord> = serde_json::from_str(
        &std::fs::read_to_string(&truth_path)
            .with_context(|| format!("reading {}", truth_path.display()))?,
    )
    .with_context(|| format!("parsing {}", truth_path.display()))?;
    let mut truth = BTreeMap::new();
    for r in &truth_rows {
        match r.gaussian() {
            Ok(g) => {
                truth.insert(r.filename.clone(), g);
            }
            Err(e) => eprintln!("{}: {}: {e}", truth_path.display(), r.filename),
        }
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
    let mut frames = Vec::new();
    let mut unlabelled = 0usize;
    let mut unmappable = 0usize;
    let (failed, total) =
        for_each_prediction(&args.data, &args.split, &mut pipeline, |name, r| {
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
        bail!("no labelled predictions among the {total} images of the split");
    }
    let pairs: Vec<(Gaussian2, Gaussian2)> = frames.iter().map(|f| f.net).collect();
    let fitted = EllipseCalibration::fit(&pairs)
        .with_context(|| format!("fitting on {} frames", pairs.len()))?;
    let fitted_on = format!(
        "{} split of {} ({} images), gaussloc calibrate",
        args.split,
        args.data.display(),
        pairs.len()
    );
    std::fs::write(&args.out, fitted.to_json(Some(&fitted_on)) + "\n")
        .with_context(|| format!("writing {}", args.out.display()))?;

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
    eprintln!("calibration written to {}", args.out.display());
    Ok(std::process::ExitCode::SUCCESS)
}
