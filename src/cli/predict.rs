//! `gaussloc predict`: run the pipeline over the images of a SPEED+-layout data-set split and
//! write the predicted ellipses in the labels format (to score with `gaussloc evaluate`).

use std::path::{Component, Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use serde_json::Value;

use gaussloc::dataset::read_camera;
use gaussloc::inference::{DEFAULT_MODEL_PATH, InferenceOptions, Model, resolve_model_path};
use gaussloc::labels::LabelRecord;
use gaussloc::msgs::{CompressedImage, Header};
use gaussloc::pipeline::{
    DEFAULT_ADAPTIVE_SIGMAS, FrameResult, Pipeline, PipelineOptions, check_adaptive_sigmas,
};

#[derive(Args, Debug)]
pub struct PredictArgs {
    /// Data-set root (`images/`, `<split>.json`).
    #[arg(long)]
    data: PathBuf,
    /// Split to predict (`train`, `validation`, `test`).
    #[arg(long, default_value = "test")]
    split: String,
    /// ONNX model.
    #[arg(long, default_value = DEFAULT_MODEL_PATH)]
    model: PathBuf,
    /// ONNX Runtime intra-op threads (0 = its default).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Do not correct Gaussians cut by the grid border (plain E-DSNT).
    #[arg(long)]
    no_truncation_aware: bool,
    /// Width (in σ of the estimate) of the adaptive moments' weight, against distractors (2 is
    /// the recommended value, docs/ACCURACY.md); 0 = off, the default.
    #[arg(long, default_value_t = DEFAULT_ADAPTIVE_SIGMAS)]
    adaptive_sigmas: f64,
    /// Also run the network on each mirrored image and average the two outputs (test-time
    /// flip averaging: twice the inference time).
    #[arg(long)]
    flip_average: bool,
    /// Leave out the model's ellipse calibration, where it carries one (E-DSNT's Gaussian as
    /// extracted).
    #[arg(long)]
    no_ellipse_calibration: bool,
    /// Output JSON (labels format).
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: PredictArgs) -> Result<std::process::ExitCode> {
    let list = args.data.join(format!("{}.json", args.split));
    let camera = args.data.join("camera.json");
    super::check_outputs_are_not_inputs(
        &[&args.out],
        &[
            ("split's image list", &list),
            ("camera file", &camera),
            ("model", &args.model),
        ],
    )?;
    if let Err(e) = check_adaptive_sigmas(args.adaptive_sigmas) {
        bail!("--adaptive-sigmas {}: {e}", args.adaptive_sigmas);
    }
    let options = InferenceOptions {
        threads: args.threads,
        ..InferenceOptions::default()
    };
    let model = Model::load(resolve_model_path(&args.model), &options)
        .with_context(|| format!("loading the model {}", args.model.display()))?;
    let mut pipeline = Pipeline::new(
        model,
        PipelineOptions {
            truncation_aware: !args.no_truncation_aware,
            adaptive_sigmas: args.adaptive_sigmas,
            flip_average: args.flip_average,
            ellipse_calibration: !args.no_ellipse_calibration,
            ..PipelineOptions::default()
        },
    );
    let mut out = Vec::new();
    let (failed, total) =
        for_each_prediction(&args.data, &args.split, &mut pipeline, |name, r| {
            out.push(LabelRecord::new(name, &r.gaussian))
        })?;
    super::write_text_file(&args.out, serde_json::to_string_pretty(&out)?)?;
    eprintln!(
        "{} predictions written to {} ({failed} failed)",
        out.len(),
        args.out.display()
    );
    if failed > 0 {
        bail!("{failed} of {total} images could not be predicted");
    }
    Ok(std::process::ExitCode::SUCCESS)
}

/// The `CompressedImage.format` for an image file: what its first bytes say (a PNG named
/// `.jpg` is still a PNG), else what its extension says (the decoder then reports what is
/// wrong with it).
fn image_format(name: &str, data: &[u8]) -> &'static str {
    if data.starts_with(b"\x89PNG\r\n\x1a\n") {
        "png"
    } else if data.starts_with(&[0xFF, 0xD8, 0xFF]) {
        "jpeg"
    } else if name.to_ascii_lowercase().ends_with(".png") {
        "png"
    } else {
        "jpeg"
    }
}

/// Runs `pipeline` over the images of a data-set split (`<data>/<split>.json`, images in
/// `<data>/images/`) and hands each result to `on_frame` with its file name. An image that
/// cannot be read or processed is reported on stderr, by path, and skipped. Returns (failed,
/// rows). Shared by `predict` and `calibrate`.
pub(crate) fn for_each_prediction(
    data: &Path,
    split: &str,
    pipeline: &mut Pipeline,
    mut on_frame: impl FnMut(&str, &FrameResult),
) -> Result<(usize, usize)> {
    let list = data.join(format!("{split}.json"));
    let rows: Vec<Value> = gaussloc::dataset::parse_json(
        &std::fs::read_to_string(&list).with_context(|| format!("reading {}", list.display()))?,
    )
    .and_then(serde_json::from_value)
    .with_context(|| format!("parsing {}", list.display()))?;
    // The labels are in camera.json's pixels: an image of another size would be predicted in
    // its own, and scored against the wrong frame.
    let camera_path = data.join("camera.json");
    let camera_size = if camera_path.exists() {
        let camera = read_camera(&camera_path)?;
        Some((camera.width, camera.height))
    } else {
        None
    };
    let mut failed = 0usize;
    for (i, row) in rows.iter().enumerate() {
        let name = match &row["filename"] {
            Value::String(name) => name.as_str(),
            Value::Null => {
                eprintln!("{}: row {i}: missing \"filename\"", list.display());
                failed += 1;
                continue;
            }
            other => {
                eprintln!(
                    "{}: row {i}: \"filename\" is {other}, not a string",
                    list.display()
                );
                failed += 1;
                continue;
            }
        };
        // A name is a path below images/: one that is absolute or climbs out (`..`) would read
        // some other file.
        let relative = Path::new(name);
        if name.is_empty()
            || !relative
                .components()
                .all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
        {
            eprintln!(
                "{}: row {i}: filename {name:?} is not a path inside images/",
                list.display()
            );
            failed += 1;
            continue;
        }
        let path = data.join("images").join(relative);
        let result = std::fs::read(&path)
            .map_err(anyhow::Error::from)
            .and_then(|data| {
                let msg = CompressedImage {
                    header: Header::default(),
                    format: image_format(name, &data).into(),
                    data,
                };
                let r = pipeline.process_compressed(&msg)?;
                let size = (r.ellipse.image_width, r.ellipse.image_height);
                if let Some(camera) = camera_size.filter(|c| *c != size) {
                    bail!(
                        "the image is {}×{} px, {} describes {}×{}",
                        size.0,
                        size.1,
                        camera_path.display(),
                        camera.0,
                        camera.1
                    );
                }
                Ok(r)
            });
        match result {
            Ok(r) => on_frame(name, &r),
            Err(e) => {
                eprintln!("{}: {}", path.display(), super::error_line(&e));
                failed += 1;
            }
        }
    }
    Ok((failed, rows.len()))
}
