//! `gaussloc replay`: run the pipeline over a recording, writing the ellipses to a new MCAP.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use gaussloc::calibration::COVERAGE_OF_A_GAUSSIAN;
use gaussloc::inference::Model;
use gaussloc::metrics::MetricsSummary;
use gaussloc::msgs::{CompressedImage, Image, RosMessage};
use gaussloc::params::{NodeParams, parse_param_assignment};
use gaussloc::pipeline::Pipeline;
use gaussloc::recording::Rosbag2Version;
use gaussloc::replay::{ReplayConfig, count_images, frame_line, replay};

#[derive(Args, Debug)]
pub struct ReplayArgs {
    /// Input MCAP recording (rosbag2 layout) with `sensor_msgs/Image` (or CompressedImage).
    input: PathBuf,
    /// Output MCAP; default `<input stem>.gaussloc.mcap` next to the input.
    #[arg(long, short)]
    output: Option<PathBuf>,
    /// ROS 2 parameter file (the node's: topics, model, threads, resize, …).
    #[arg(long)]
    params_file: Option<PathBuf>,
    /// A parameter, as the node's `-p` (YAML-typed, e.g. `-p adaptive_sigmas:=2.0`); repeatable,
    /// applied after the parameter file.
    #[arg(short = 'p', long = "param", value_name = "NAME:=VALUE")]
    param: Vec<String>,
    /// Model (overrides the `model_path` parameter).
    #[arg(long)]
    model: Option<PathBuf>,
    /// ONNX Runtime intra-op threads (overrides `threads`; 0 = default).
    #[arg(long)]
    threads: Option<usize>,
    /// No per-frame lines (errors are still printed).
    #[arg(long, short)]
    quiet: bool,
    /// No progress bar.
    #[arg(long)]
    no_progress: bool,
    /// rosbag2 bag format of the output: 9 (Jazzy and later) or 8 (QoS policies as numbers,
    /// the form Humble's `ros2 bag play` reads); default the one of the ROS distribution this
    /// binary is built for.
    #[arg(long, value_name = "8|9", default_value_t = Rosbag2Version::compiled())]
    rosbag2_version: Rosbag2Version,
}

pub fn run(a: ReplayArgs) -> Result<std::process::ExitCode> {
    let mut params = match &a.params_file {
        Some(f) => NodeParams::from_file(f)?,
        None => NodeParams::default(),
    };
    for assignment in &a.param {
        let (name, value) = parse_param_assignment(assignment)?;
        params
            .set(&name, &value)
            .with_context(|| format!("-p {assignment}"))?;
    }
    params.check()?;
    if let Some(m) = &a.model {
        params.model_path = m.display().to_string();
    }
    if let Some(t) = a.threads {
        params.threads = t;
    }
    if !params.enabled {
        // A running node's pause switch: a replay is asked for its frames, so it processes them.
        eprintln!(
            "note: `enabled: false` pauses a running node only; the replay processes every frame"
        );
    }
    let output = a.output.clone().unwrap_or_else(|| {
        let stem = a
            .input
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "replay".into());
        a.input.with_file_name(format!("{stem}.gaussloc.mcap"))
    });
    if let Some(dir) = output.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating the output folder {}", dir.display()))?;
    }
    let options = params.inference_options();
    let model = Model::load(
        gaussloc::inference::resolve_model_path(&params.model_path),
        &options,
    )
    .with_context(|| format!("loading the model {}", params.model_path))?;
    let mut pipeline = Pipeline::new(model, params.pipeline_options());
    let config = ReplayConfig {
        rosbag2_version: a.rosbag2_version,
        ..ReplayConfig::from_params(&params)
    };
    let total = count_images(&a.input, &config);
    let bar = if a.no_progress {
        ProgressBar::hidden()
    } else {
        let b = ProgressBar::new(total.unwrap_or(0));
        b.set_style(
            ProgressStyle::with_template("{bar:40} {pos}/{len} frames {elapsed} eta {eta}")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        b
    };
    let report = replay(&a.input, &output, &mut pipeline, &config, |f| {
        bar.inc(1);
        if f.result.is_err() || !a.quiet {
            bar.suspend(|| {
                if f.result.is_err() {
                    eprintln!("{}", frame_line(f));
                } else {
                    outln!("{}", frame_line(f));
                }
            });
        }
    })
    .with_context(|| format!("replaying {}", a.input.display()))?;
    bar.finish_and_clear();
    eprintln!(
        "{} frames, {} ellipses written to {}, {} skipped; pipeline {:.1} ms/frame",
        report.frames,
        report.written,
        output.display(),
        report.failures.len(),
        if report.written > 0 {
            report.pipeline_time.as_secs_f64() * 1e3 / report.written as f64
        } else {
            0.0
        }
    );
    if report.ellipsoids > 0 || !report.ellipsoid_failures.is_empty() {
        eprintln!(
            "{} ellipsoid estimates written; {} triangulation attempts failed{}",
            report.ellipsoids,
            report.ellipsoid_failures.len(),
            report
                .ellipsoid_failures
                .last()
                .map(|(t, e)| format!(" (last at {t}: {e})"))
                .unwrap_or_default()
        );
    }
    warn_each("estimator input refused", &report.estimator_input_failures);
    warn_each("ground truth skipped", &report.ground_truth_failures);
    if let Some(first) = report.ambiguous_stamps.first() {
        eprintln!(
            "warning: {} stamps (the first {first}) are carried by two images on one topic or two \
             different messages on {} (recordings joined end to end?): their frames are left out \
             of the metrics, as they cannot be paired with their truths",
            report.ambiguous_stamps.len(),
            config.ground_truth_topic
        );
    }
    for jump in &report.time_jumps {
        eprintln!("note: {jump}");
    }
    if report.unstamped > 0 {
        eprintln!(
            "warning: {} of {} images: {}",
            report.unstamped,
            report.frames,
            gaussloc::diagnostics::unstamped_text(&match &config.compressed_topic {
                Some(c) => format!("{} / {c}", config.image_topic),
                None => config.image_topic.clone(),
            })
        );
    }
    for mismatch in &report.size_mismatches {
        eprintln!("warning: {mismatch}");
    }
    for mismatch in &report.frame_mismatches {
        eprintln!("warning: {mismatch}");
    }
    if report.size_mismatched > 0 {
        eprintln!(
            "warning: {} ellipses left out of the ellipsoid estimate: their images are not of \
             the size their CameraInfo describes",
            report.size_mismatched
        );
    }
    if report.outside_lens > 0 {
        eprintln!(
            "warning: {} ellipses left out of the ellipsoid estimate: the camera's lens model \
             (CameraInfo d) cannot undistort them (far outside its field, or not this camera's \
             coefficients)",
            report.outside_lens
        );
    }
    if report.estimator_skipped > report.outside_lens {
        eprintln!(
            "note: {} ellipses left out of the ellipsoid estimate by its settings (truncated, \
             with ellipsoid.skip_truncated; below ellipsoid.min_confidence)",
            report.estimator_skipped - report.outside_lens
        );
    }
    if let Some((summary, unevaluated)) = &report.metrics {
        outln!();
        outln!("{}", MetricsSummary::markdown_header());
        outln!("{}", summary.markdown_row("gaussloc"));
        if report.scored_undistorted > 0 {
            outln!();
            outln!(
                "({} predictions undistorted through the CameraInfo's lens before they were \
                 scored: the ground truth is a pinhole projection)",
                report.scored_undistorted
            );
        }
        if let Some(c) = report.centre_coverage.filter(|c| c.frames > 0) {
            let [a, b, d] = c.within.map(|w| 100.0 * w);
            let [ga, gb, gd] = COVERAGE_OF_A_GAUSSIAN.map(|w| 100.0 * w);
            outln!();
            outln!(
                "centre errors against the published centre covariance ({} frames): {a:.1} % \
                 within 1 σ, {b:.1} % within 2 σ, {d:.1} % within 3 σ, mean NEES {:.2} \
                 (a Gaussian: {ga:.1} %, {gb:.1} %, {gd:.1} %, 2)",
                c.frames,
                c.mean_nees
            );
        }
        if *unevaluated > 0 {
            eprintln!(
                "{unevaluated} matched pairs could not be evaluated (a degenerate ellipse, a \
                 truth that covers no pixel of its image, or an image too large to score)"
            );
        }
        if summary.iou.count == 0 {
            eprintln!(
                "warning: no prediction could be scored against {}: the table is empty",
                config.ground_truth_topic
            );
        }
    } else if report.frames > 0 {
        eprintln!(
            "no ground truth on {}: no metrics",
            config.ground_truth_topic
        );
    }
    // Nothing to show for the run: the exit status says so (as `labels` and `predict` do), so
    // that a script does not take an empty output for a result.
    let mut failed = false;
    if report.frames == 0 {
        eprintln!(
            "error: no images on {}{} in {}{}",
            config.image_topic,
            config
                .compressed_topic
                .as_deref()
                .map(|t| format!(" or {t}"))
                .unwrap_or_default(),
            a.input.display(),
            image_topics_hint(
                &a.input,
                &[
                    Some(config.image_topic.as_str()),
                    config.compressed_topic.as_deref()
                ]
                .into_iter()
                .flatten()
                .collect::<Vec<_>>(),
                !report.input_errors.is_empty()
            )
        );
        failed = true;
    } else if report.written == 0 {
        eprintln!(
            "error: none of the {} images of {} gave an ellipse (see above)",
            report.frames,
            a.input.display()
        );
        failed = true;
    }
    if !report.input_errors.is_empty() {
        // The report above covers what was read; the exit status says the input is damaged.
        for e in &report.input_errors {
            eprintln!("error: {}: {e}", a.input.display());
        }
        eprintln!(
            "error: {} is damaged ({} read error{}): {} holds everything that could be read",
            a.input.display(),
            report.input_errors.len(),
            if report.input_errors.len() == 1 {
                ""
            } else {
                "s"
            },
            output.display()
        );
        failed = true;
    }
    Ok(if failed {
        std::process::ExitCode::FAILURE
    } else {
        std::process::ExitCode::SUCCESS
    })
}

/// The recording's image topics, for an error that found none where the parameters said: `"
/// (its image topics: /a (sensor_msgs/msg/Image), …; set image_topic)"`, or `""`; or, for a
/// `damaged` recording with images on a `configured` topic, that they could not be read.
fn image_topics_hint(input: &std::path::Path, configured: &[&str], damaged: bool) -> String {
    let Ok(summary) = gaussloc::recording::summary(input) else {
        return String::new();
    };
    if damaged
        && (summary.topics.iter())
            .any(|t| configured.contains(&t.topic.as_str()) && t.message_count > 0)
    {
        // The topic is right; its images were lost to the damage.
        return " (it has images there, none of which could be read: see the read errors below)"
            .into();
    }
    let topics: Vec<String> = (summary.topics.iter())
        .filter(|t| {
            [Image::TYPE_NAME, CompressedImage::TYPE_NAME].contains(&t.schema_name.as_str())
        })
        .map(|t| {
            format!(
                "{} ({}, {} messages)",
                t.topic, t.schema_name, t.message_count
            )
        })
        .collect();
    if topics.is_empty() {
        " (it has no sensor_msgs/msg/Image or CompressedImage topic)".into()
    } else {
        format!(
            " (its image topics: {}; set image_topic, or compressed_topic with use_compressed)",
            topics.join(", ")
        )
    }
}

/// Prints a replay's list of skipped inputs as warnings: the first few, then how many more.
fn warn_each(what: &str, failures: &[(gaussloc::msgs::Time, String)]) {
    const SHOWN: usize = 5;
    for (log_time, reason) in failures.iter().take(SHOWN) {
        eprintln!("warning: {what} (log time {log_time}): {reason}");
    }
    if failures.len() > SHOWN {
        eprintln!("warning: {what}: {} more", failures.len() - SHOWN);
    }
}
