//! `gaussloc labels`: extend a SPEED / SPEED+ pose list with 3-D-aware Gaussian labels.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use nalgebra::Point3;

use gaussloc::dataset::{read_camera, read_pose_rows};
use gaussloc::geometry::{Ellipsoid, project_ellipsoid};
use gaussloc::labels::{LabelRecord, render_label_heatmap};
use gaussloc::transform::{NetTransform, ResizeMode, parse_size};

#[derive(Args, Debug)]
pub struct LabelsArgs {
    /// SPEED+ `camera.json` (`cameraMatrix`, `Nu`, `Nv`, `distCoeffs`).
    #[arg(long)]
    camera: PathBuf,
    /// Pose list (`train.json`, …): rows with `filename`, `q_vbs2tango_true` (or SPEED's
    /// `q_vbs2tango`) and `r_Vo2To_vbs_true`.
    #[arg(long)]
    poses: PathBuf,
    /// The target's coarse dimensions along body x, y, z (m): the ellipsoid's full axes.
    #[arg(long, value_parser = parse_triple, default_value = "0.80,0.75,0.32")]
    dims: [f64; 3],
    /// The ellipsoid centre in the body frame (m).
    #[arg(long, value_parser = parse_triple, default_value = "0,0,0")]
    center: [f64; 3],
    /// Output JSON array, one object per valid pose.
    #[arg(long)]
    out: PathBuf,
    /// Exit with status 0 even when some rows were invalid (they are still reported).
    #[arg(long)]
    skip_invalid: bool,
    /// Also write each label's heatmap on the network grid into this directory.
    #[arg(long)]
    heatmaps: Option<PathBuf>,
    /// Network input size for `--heatmaps`, WIDTHxHEIGHT.
    #[arg(long, value_parser = parse_size, default_value = "512x320")]
    net_size: (u32, u32),
    /// How the image is fitted into the network input.
    #[arg(long, default_value = "stretch")]
    resize: ResizeMode,
    /// Heatmap file format.
    #[arg(long, value_enum, default_value = "npy")]
    heatmap_format: HeatmapFormat,
}

#[derive(Copy, Clone, Debug, ValueEnum)]
enum HeatmapFormat {
    /// float32 `.npy`, shape (H, W), sum 1.
    Npy,
    /// 16-bit grayscale PNG scaled to its maximum.
    Png,
}

/// The most cells a label heatmap may have (`--net-size`), 8192².
const MAX_HEATMAP_CELLS: u64 = 8192 * 8192;

pub(crate) fn parse_triple(s: &str) -> Result<[f64; 3], String> {
    let parts: Vec<&str> = s.split(',').collect();
    if parts.len() != 3 {
        return Err(format!("expected three comma-separated numbers, got {s:?}"));
    }
    let mut out = [0.0; 3];
    for (o, p) in out.iter_mut().zip(parts) {
        let v: f64 = p
            .trim()
            .parse()
            .map_err(|_| format!("{p:?} is not a number"))?;
        *o = v;
        if !v.is_finite() {
            return Err(format!("{p:?} is not finite"));
        }
    }
    Ok(out)
}

/// The heatmap file name for an image: its stem with the format's extension (none for a name
/// without a stem, such as `""` or `..`).
fn heatmap_path(dir: &Path, filename: &str, format: HeatmapFormat) -> Option<PathBuf> {
    let stem = Path::new(filename)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .filter(|s| !s.is_empty())?;
    Some(dir.join(format!(
        "{stem}.{}",
        match format {
            HeatmapFormat::Npy => "npy",
            HeatmapFormat::Png => "png",
        }
    )))
}

pub fn run(args: LabelsArgs) -> Result<std::process::ExitCode> {
    super::check_outputs_are_not_inputs(
        &[&args.out],
        &[("camera file", &args.camera), ("pose list", &args.poses)],
    )?;
    let camera = read_camera(&args.camera)?;
    let ellipsoid = Ellipsoid::from_dimensions(args.dims)
        .and_then(|e| e.with_center(Point3::from(args.center)))
        .context("invalid --dims/--center")?;
    if camera.distortion.is_some() {
        tracing::warn!(
            "{} has lens distortion; labels are pinhole projections, exact for undistorted images",
            args.camera.display()
        );
    }
    let transform = match &args.heatmaps {
        Some(dir) => {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            // A heatmap is rendered in f64 and saved whole: bounded by area, at 8192² cells
            // (512 MiB a row), well past any network input.
            let cells = u64::from(args.net_size.0) * u64::from(args.net_size.1);
            if cells > MAX_HEATMAP_CELLS {
                bail!(
                    "--net-size {}x{}: too large for heatmaps (at most {MAX_HEATMAP_CELLS} cells, \
                     8192x8192)",
                    args.net_size.0,
                    args.net_size.1
                );
            }
            Some(
                NetTransform::new((camera.width, camera.height), args.net_size, args.resize)
                    .context("the heatmaps' grid (--net-size)")?,
            )
        }
        None => None,
    };
    let rows = read_pose_rows(&args.poses)?;
    let total = rows.len();
    let mut records = Vec::with_capacity(total);
    let mut failed = 0usize;
    let source = args.poses.display();
    // Heatmap file → the row that wrote it: two rows whose names share a stem (`a.png` and
    // `a.jpg`, `x/a.png` and `y/a.png`, or one name twice) would otherwise leave one file, the
    // last row's, for both.
    let mut heatmap_rows: HashMap<PathBuf, usize> = HashMap::new();
    // File name → its row: a name given twice would be labelled twice, and `evaluate` and
    // `calibrate` then leave it out as ambiguous, far from the cause. The first row is kept.
    let mut named_rows: HashMap<String, usize> = HashMap::new();
    for row in rows {
        let record = match row {
            Ok(r) => r,
            Err(e) => {
                eprintln!("{source}: {e}");
                failed += 1;
                continue;
            }
        };
        if let Some(first) = named_rows.get(&record.filename) {
            eprintln!(
                "{source}: row {} ({}): the file name of row {first} already; left out",
                record.index, record.filename
            );
            failed += 1;
            continue;
        }
        named_rows.insert(record.filename.clone(), record.index);
        let label = match project_ellipsoid(&ellipsoid, &camera, &record.pose) {
            Ok(g) => g,
            Err(e) => {
                eprintln!("{source}: row {} ({}): {e}", record.index, record.filename);
                failed += 1;
                continue;
            }
        };
        if let (Some(dir), Some(t)) = (&args.heatmaps, &transform) {
            // A row whose heatmap cannot be its own is left out of the labels too: training
            // reads `<stem>.npy` for each label, and would read another row's.
            let Some(path) = heatmap_path(dir, &record.filename, args.heatmap_format) else {
                eprintln!(
                    "{source}: row {} ({:?}): heatmap: no file name to name it after; left out",
                    record.index, record.filename
                );
                failed += 1;
                continue;
            };
            if let Some(first) = heatmap_rows.get(&path) {
                eprintln!(
                    "{source}: row {} ({}): heatmap: {} is row {first}'s already (file names \
                     with the same stem); left out",
                    record.index,
                    record.filename,
                    path.display()
                );
                failed += 1;
                continue;
            }
            heatmap_rows.insert(path.clone(), record.index);
            let written = render_label_heatmap(&label, t).and_then(|h| match args.heatmap_format {
                HeatmapFormat::Npy => h.save_npy(&path),
                HeatmapFormat::Png => h.save_png16(&path),
            });
            if let Err(e) = written {
                // Left out as above: an older `<stem>.npy` (an earlier run's) may still be
                // there, and training would read it for this label.
                eprintln!(
                    "{source}: row {} ({}): heatmap: {e}; left out",
                    record.index, record.filename
                );
                failed += 1;
                continue;
            }
        }
        records.push(LabelRecord::new(record.filename, &label));
    }
    let json = serde_json::to_string_pretty(&records)?;
    super::write_text_file(&args.out, json)?;
    tracing::info!(
        "{} labels written to {} ({failed} of {total} rows failed)",
        records.len(),
        args.out.display()
    );
    if failed > 0 && !args.skip_invalid {
        bail!(
            "{failed} of {total} rows of {source} were invalid (see above; --skip-invalid to accept)"
        );
    }
    Ok(std::process::ExitCode::SUCCESS)
}
