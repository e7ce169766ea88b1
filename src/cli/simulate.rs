//! `gaussloc simulate`: synthetic data sets (SPEED+ layout) and ROS 2 MCAP recordings.
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};

use gaussloc::recording::Rosbag2Version;
use gaussloc::sim::Encoding;
use gaussloc::sim::dataset::{DatasetOptions, write_dataset};
use gaussloc::sim::randomize::PlacementOptions;
use gaussloc::sim::recording::{RecordingOptions, write_recording};
use gaussloc::sim::trajectory::Scenario;

#[derive(Args)]
pub struct SimulateArgs {
    #[command(subcommand)]
    command: SimCommand,
}

#[derive(Subcommand)]
enum SimCommand {
    /// Render a data set in the SPEED+ layout (images/, train/validation/test.json, camera.json).
    Dataset(DatasetArgs),
    /// Render a rendezvous scenario to a ROS 2 MCAP recording.
    Recording(RecordingArgs),
}

#[derive(Clone, Copy, ValueEnum)]
enum EncodingArg {
    Mono8,
    Rgb8,
}

impl From<EncodingArg> for Encoding {
    fn from(e: EncodingArg) -> Self {
        match e {
            EncodingArg::Mono8 => Encoding::Mono8,
            EncodingArg::Rgb8 => Encoding::Rgb8,
        }
    }
}

#[derive(Args)]
struct DatasetArgs {
    /// Output directory (created if missing; existing files are overwritten).
    #[arg(long)]
    out: PathBuf,
    /// Number of images.
    #[arg(long)]
    count: usize,
    /// Seed of all randomness: the same seed gives the same files.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Image scale relative to SPEED+'s 1920×1200 (0.25 → 480×300).
    #[arg(long, default_value_t = 1.0)]
    scale: f64,
    /// Train, validation and test fractions.
    #[arg(long, default_value = "0.8,0.1,0.1")]
    split: String,
    /// Fraction of frames with the target cut by the image border.
    #[arg(long, default_value_t = 0.15)]
    truncated_fraction: f64,
    /// Fraction of frames with the Earth in the background.
    #[arg(long, default_value_t = 0.3)]
    earth_fraction: f64,
    /// Shortest camera–target distance (m); ranges are drawn log-uniformly.
    #[arg(long, default_value_t = 3.0)]
    min_range: f64,
    /// Longest camera–target distance (m).
    #[arg(long, default_value_t = 30.0)]
    max_range: f64,
    /// Render with SPEED+'s lens distortion (written to camera.json); default: ideal pinhole.
    #[arg(long)]
    distortion: bool,
    /// Pixel format of the PNGs.
    #[arg(long, value_enum, default_value = "mono8")]
    encoding: EncodingArg,
    /// Keep the images already written by an interrupted run with the same options and
    /// recompute only their labels.
    #[arg(long)]
    resume: bool,
}

#[derive(Clone, Copy, ValueEnum)]
enum ScenarioArg {
    Approach,
    Flyaround,
    Tumbling,
}

#[derive(Args)]
struct RecordingArgs {
    /// Scenario.
    #[arg(long, value_enum)]
    scenario: ScenarioArg,
    /// Output MCAP file.
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Number of frames.
    #[arg(long, default_value_t = 90)]
    frames: usize,
    /// Frame rate (Hz).
    #[arg(long, default_value_t = 2.0)]
    rate: f64,
    /// Image scale relative to 1920×1200.
    #[arg(long, default_value_t = 0.25)]
    scale: f64,
    #[arg(long, value_enum, default_value = "mono8")]
    encoding: EncodingArg,
    /// Render with SPEED+'s lens distortion (published in camera_info).
    #[arg(long)]
    distortion: bool,
    /// Write only the first N frames of the --frames-frame scenario (quick reproducibility checks).
    #[arg(long, value_name = "N")]
    only_first: Option<usize>,
    /// rosbag2 bag format of the output: 9 (Jazzy and later) or 8 (QoS policies as numbers,
    /// the form Humble's `ros2 bag play` reads); default the one of the ROS distribution this
    /// binary is built for.
    #[arg(long, value_name = "8|9", default_value_t = Rosbag2Version::compiled())]
    rosbag2_version: Rosbag2Version,
}

pub fn run(args: SimulateArgs) -> ExitCode {
    let result = match args.command {
        SimCommand::Dataset(a) => run_dataset(a),
        SimCommand::Recording(a) => run_recording(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", super::error_line(&e));
            ExitCode::FAILURE
        }
    }
}

fn parse_split(s: &str) -> Result<[f64; 3]> {
    let parts: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--split {s:?}: expected three numbers like 0.8,0.1,0.1"))?;
    match parts.as_slice() {
        [a, b, c] => Ok([*a, *b, *c]),
        _ => bail!("--split {s:?}: expected three numbers like 0.8,0.1,0.1"),
    }
}

fn run_dataset(a: DatasetArgs) -> Result<()> {
    let opts = DatasetOptions {
        count: a.count,
        seed: a.seed,
        scale: a.scale,
        split: parse_split(&a.split)?,
        truncated_fraction: a.truncated_fraction,
        earth_fraction: a.earth_fraction,
        distortion: a.distortion,
        encoding: a.encoding.into(),
        placement: PlacementOptions {
            min_range: a.min_range,
            max_range: a.max_range,
            ..PlacementOptions::default()
        },
        resume: a.resume,
    };
    let start = Instant::now();
    let step = (a.count / 20).max(1);
    let last = Mutex::new(0usize);
    let progress = |done: usize, total: usize| {
        if done.is_multiple_of(step) || done == total {
            let mut l = last.lock().unwrap_or_else(|p| p.into_inner());
            if done > *l {
                *l = done;
                let t = start.elapsed().as_secs_f64();
                eprintln!(
                    "  {done}/{total} images ({:.1} images/s)",
                    done as f64 / t.max(1e-9)
                );
            }
        }
    };
    let summary = write_dataset(&a.out, &opts, &progress)
        .with_context(|| format!("writing the data set to {}", a.out.display()))?;
    let t = start.elapsed().as_secs_f64();
    eprintln!(
        "wrote {} images to {} in {:.1} s ({:.1} images/s): train {}, validation {}, test {}; {} drawn truncated, {} touching the border, {} with the Earth",
        a.count,
        summary.dir.display(),
        t,
        a.count as f64 / t.max(1e-9),
        summary.counts[0],
        summary.counts[1],
        summary.counts[2],
        summary.truncated,
        summary.out_of_frame,
        summary.earth
    );
    Ok(())
}

fn run_recording(a: RecordingArgs) -> Result<()> {
    let opts = RecordingOptions {
        scenario: match a.scenario {
            ScenarioArg::Approach => Scenario::Approach,
            ScenarioArg::Flyaround => Scenario::Flyaround,
            ScenarioArg::Tumbling => Scenario::Tumbling,
        },
        seed: a.seed,
        frames: a.frames,
        rate: a.rate,
        scale: a.scale,
        encoding: a.encoding.into(),
        distortion: a.distortion,
        only_first: a.only_first,
        rosbag2_version: a.rosbag2_version,
    };
    let start = Instant::now();
    let step = (a.frames / 10).max(1);
    let progress = |done: usize, total: usize| {
        if done.is_multiple_of(step) || done == total {
            eprintln!("  {done}/{total} frames");
        }
    };
    let s = write_recording(&a.out, &opts, &progress)
        .with_context(|| format!("writing the recording {}", a.out.display()))?;
    let size = std::fs::metadata(&a.out).map(|m| m.len()).unwrap_or(0);
    eprintln!(
        "wrote {} ({} bytes) in {:.1} s: {} frames {}x{} at {} Hz, range {:.2}-{:.2} m, {} ground-truth ellipses ({} truncated)",
        a.out.display(),
        size,
        start.elapsed().as_secs_f64(),
        s.frames,
        s.width,
        s.height,
        a.rate,
        s.min_range,
        s.max_range,
        s.ground_truth,
        s.truncated
    );
    Ok(())
}
