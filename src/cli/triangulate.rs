//! `gaussloc triangulate`: the target's ellipsoid from many views, and the paper's Table III
//! experiment (random subsets of views) against the true ellipsoid.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use nalgebra::Point3;

use gaussloc::dataset::{read_camera, read_pose_rows};
use gaussloc::estimator::{CameraModel, camera_from_camera_info, pose_from_camera_in_target};
use gaussloc::evaluation::stamp_key;
use gaussloc::geometry::Ellipsoid;
use gaussloc::geometry::Gaussian2;
use gaussloc::msgs::{CameraInfo, PoseStamped};
use gaussloc::recording::RecordingReader;
use gaussloc::triangulation::{
    ExperimentConfig, Options, ReconstructionErrors, View, nees, reconstruction_errors,
    reconstruction_experiment, triangulate,
};

use super::{read_ellipse_file, write_text_file};

/// Where a file's ellipses are measured (see `--ellipses-in`).
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum EllipsesIn {
    /// The raw image, through the lens.
    Image,
    /// The ideal pinhole image.
    Pinhole,
}

#[derive(Args, Debug)]
pub struct TriangulateArgs {
    /// A recording with `/camera/camera_info` and `/camera/pose` (and, by default, the ellipses
    /// on `/gaussloc/ground_truth`).
    #[arg(long, conflicts_with_all = ["camera", "poses"])]
    recording: Option<PathBuf>,
    /// SPEED+ camera.json (with --poses: a data-set split instead of a recording).
    #[arg(long, requires = "poses")]
    camera: Option<PathBuf>,
    /// Pose list of a data-set split (filename keys).
    #[arg(long, requires = "camera")]
    poses: Option<PathBuf>,
    /// The ellipses: an MCAP (a replay's output) or a labels-format JSON. Default: the
    /// recording's own ground truth.
    #[arg(long)]
    ellipses: Option<PathBuf>,
    /// Topic of the ellipses in an MCAP (default: /gaussloc/ground_truth in the recording,
    /// /gaussloc/ellipse in --ellipses).
    #[arg(long)]
    ellipse_topic: Option<String>,
    /// The true target's dimensions (m) for the errors.
    #[arg(long, value_parser = super::labels::parse_triple, default_value = "0.80,0.75,0.32")]
    dims: [f64; 3],
    /// The true ellipsoid's centre in the body frame (m).
    #[arg(long, value_parser = super::labels::parse_triple, default_value = "0,0,0")]
    center: [f64; 3],
    /// Random subsets of the Table III experiment (0: only triangulate all views; at most
    /// 100000).
    #[arg(long, default_value_t = 200, value_parser = parse_subsets)]
    subsets: usize,
    /// Views per subset (at least 3).
    #[arg(long, default_value_t = 50, value_parser = parse_subset_size)]
    size: usize,
    /// Seed of the subset sampler.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Smallest baseline angle accepted (degrees, 0 to 180).
    #[arg(long, default_value_t = Options::default().min_baseline_deg, value_parser = parse_baseline_deg)]
    min_baseline_deg: f64,
    /// Scale (px) of the refinement's Cauchy loss on each view's residual (0: least squares);
    /// the node's `ellipsoid.robust_scale_px`.
    #[arg(long, default_value_t = Options::default().robust_scale_px)]
    robust_scale_px: f64,
    /// The target's dimensions (m), known to the estimator: the refinement then holds the
    /// semi-axes at these and fits centre and orientation only (the node's
    /// `ellipsoid.known_dimensions`). Usually the same as --dims.
    #[arg(long, value_parser = super::labels::parse_triple)]
    known_dimensions: Option<[f64; 3]>,
    /// Factor on the refinement's covariances (the node's `ellipsoid.covariance_scale`): the
    /// NEES printed are of the scaled covariance.
    #[arg(long, default_value_t = Options::default().covariance_scale)]
    covariance_scale: f64,
    /// Keep views whose ellipse leaves the image (truncated Gaussians are biased).
    #[arg(long)]
    keep_truncated: bool,
    /// Leave out views whose ellipse `confidence` is below this (MCAP ellipses only; the node's
    /// `ellipsoid.min_confidence`).
    #[arg(long, default_value_t = 0.0)]
    min_confidence: f64,
    /// The recording's images are rectified: the intrinsics are `CameraInfo.p`'s and the lens
    /// distortion is ignored (the node's `ellipsoid.rectified`).
    #[arg(long)]
    rectified: bool,
    /// Where the ellipses are, for a camera with lens distortion: `image` (measured in the raw
    /// image: a replay's output, `gaussloc predict`; undistorted through the lens first, as the
    /// node does) or `pinhole` (already undistorted: `gaussloc labels` output, the simulator's
    /// `/gaussloc/ground_truth`). Default: `image` for an MCAP's ellipses on a topic other than
    /// `/gaussloc/ground_truth`, `pinhole` otherwise.
    #[arg(long, value_enum)]
    ellipses_in: Option<EllipsesIn>,
    /// Also write the results as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// `--subsets`: 0 to 100000 (each subset is a triangulation; more would run for hours).
fn parse_subsets(s: &str) -> Result<usize, String> {
    let n: usize = s.parse().map_err(|_| format!("{s:?} is not a count"))?;
    if n > 100_000 {
        return Err(format!("{n} subsets: at most 100000"));
    }
    Ok(n)
}

/// `--size`: at least the views a triangulation needs.
fn parse_subset_size(s: &str) -> Result<usize, String> {
    let n: usize = s.parse().map_err(|_| format!("{s:?} is not a count"))?;
    if n < gaussloc::triangulation::MIN_VIEWS {
        return Err(format!(
            "{n} views per subset: a triangulation needs at least {}",
            gaussloc::triangulation::MIN_VIEWS
        ));
    }
    Ok(n)
}

/// `--min-baseline-deg`: an angle between viewing directions, 0° to 180°.
fn parse_baseline_deg(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("{s:?} is not a number"))?;
    if !(0.0..=180.0).contains(&v) {
        return Err(format!("{v}°: a baseline angle is from 0° to 180°"));
    }
    Ok(v)
}

/// Views from a recording: intrinsics from the first valid `CameraInfo`, poses by stamp; and
/// the recording's read errors. A message that does not decode or is invalid (a pose, a
/// `CameraInfo`) is reported, by log time, and left out; a damaged chunk costs its own messages
/// ([`RecordingReader`] reads on past it) and is reported too.
fn recording_views(
    args: &TriangulateArgs,
    path: &PathBuf,
) -> Result<(Vec<View>, Vec<String>, usize)> {
    let mut k = None;
    let mut size = (0, 0);
    let mut poses = BTreeMap::new();
    let mut read_errors = 0;
    let (mut refused_infos, mut first_refusal) = (0, None);
    for message in RecordingReader::open(path)? {
        let message = match message {
            Ok(m) => m,
            Err(e) => {
                eprintln!("warning: {}: {e}", path.display());
                read_errors += 1;
                continue;
            }
        };
        let at = || {
            format!(
                "{}: {} (log time {})",
                path.display(),
                message.topic,
                gaussloc::msgs::Time::from_nanos(message.log_time)
            )
        };
        match message.topic.as_str() {
            "/camera/camera_info" if k.is_none() => {
                let model = message
                    .decode::<CameraInfo>()
                    .map_err(anyhow::Error::from)
                    .and_then(|info| {
                        let model = camera_from_camera_info(&info, args.rectified)?;
                        // The images' size: the sensor's, less the roi and binning it reads out.
                        size = model.image_size.unwrap_or((info.width, info.height));
                        Ok(model)
                    });
                match model {
                    Ok(model) => k = Some(model),
                    // The first refusal said; the others (a camera's every message, as a
                    // fisheye's) counted.
                    Err(e) => {
                        if refused_infos == 0 {
                            eprintln!("warning: {}: {e}; the next one is tried", at());
                        }
                        refused_infos += 1;
                        first_refusal.get_or_insert_with(|| e.to_string());
                    }
                }
            }
            "/camera/pose" => {
                let p: PoseStamped = match message.decode() {
                    Ok(p) => p,
                    Err(e) => {
                        eprintln!("warning: {}: {e}; left out", at());
                        continue;
                    }
                };
                let key = stamp_key(p.header.stamp.sec, p.header.stamp.nanosec);
                match pose_from_camera_in_target(&p.pose) {
                    Ok(pose) => {
                        if poses
                            .insert(key.clone(), pose)
                            .is_some_and(|old| old != pose)
                        {
                            eprintln!(
                                "warning: {}: two different poses at {key}: the later one is used",
                                path.display()
                            );
                        }
                    }
                    Err(e) => eprintln!("{}: pose at {key}: {e}", path.display()),
                }
            }
            _ => {}
        }
    }
    let camera = k.with_context(|| match &first_refusal {
        Some(first) => format!(
            "{}: no usable /camera/camera_info ({refused_infos} refused; the first: {first})",
            path.display()
        ),
        None => format!("{}: no /camera/camera_info", path.display()),
    })?;
    if refused_infos > 0 {
        eprintln!(
            "warning: {}: {refused_infos} /camera/camera_info refused before the one used",
            path.display()
        );
    }
    let k = camera.k;
    let (source, topic) = match &args.ellipses {
        Some(p) => (
            p,
            args.ellipse_topic
                .clone()
                .unwrap_or_else(|| "/gaussloc/ellipse".into()),
        ),
        None => (
            path,
            args.ellipse_topic
                .clone()
                .unwrap_or_else(|| "/gaussloc/ground_truth".into()),
        ),
    };
    let topic = gaussloc::params::fully_qualified("/", &topic);
    let measured = args.ellipses_in.unwrap_or(
        if args.ellipses.is_some() && topic != "/gaussloc/ground_truth" {
            EllipsesIn::Image
        } else {
            EllipsesIn::Pinhole
        },
    ) == EllipsesIn::Image;
    let mut views = Views::default();
    // (The recording's own ellipses: its damage is counted once, above.)
    let mut ellipse_read_errors = 0;
    let ellipses = read_ellipse_file(source, &topic, "the ellipses", &mut ellipse_read_errors)?;
    if !same_file::is_same_file(source, path).unwrap_or(false) {
        read_errors += ellipse_read_errors;
    }
    for e in ellipses {
        let Some(pose) = poses.get(&e.key) else {
            eprintln!(
                "{}: ellipse at {} has no pose of the same stamp",
                source.display(),
                e.key
            );
            continue;
        };
        if let Some(image) = e.image_size
            && let Err(m) = camera.check_image_size(0, image)
        {
            eprintln!(
                "{}: ellipse at {} left out: its image is {}×{}, the CameraInfo describes {}×{} \
                 (after its roi and binning)",
                source.display(),
                e.key,
                m.image.0,
                m.image.1,
                m.camera_info.0,
                m.camera_info.1
            );
            continue;
        }
        let g = match e.ellipse.to_gaussian() {
            Ok(g) => g,
            Err(err) => {
                eprintln!("{}: ellipse at {} left out: {err}", source.display(), e.key);
                continue;
            }
        };
        if !args.keep_truncated && {
            let (w, h) = e.image_size.unwrap_or(size);
            g.leaves_image(w, h)
        } {
            continue;
        }
        if e.confidence.is_some_and(|c| c < args.min_confidence) {
            continue;
        }
        let g = match in_pinhole(&camera, g, measured) {
            Ok(g) => g,
            Err(err) => {
                eprintln!(
                    "{}: ellipse at {} left out: undistorting it through the lens: {err:#}",
                    source.display(),
                    e.key
                );
                continue;
            }
        };
        views.push(
            &e.key,
            View::new(g, k * pose.extrinsic_matrix()),
            format!("the ellipse at {}", e.key),
        );
    }
    let (views, keys) = views.finish(source);
    Ok((views, keys, read_errors))
}

/// The views, one per key (stamp or file name): a key given twice (a replay that published
/// one frame both raw and compressed; a row repeated) is one frame, and the later ellipse is
/// used, as `evaluate` scores it. Two views of one frame would weigh it twice and make the
/// subsets sample it with replacement.
#[derive(Default)]
struct Views {
    views: Vec<View>,
    names: Vec<String>,
    index: BTreeMap<String, usize>,
    repeated: usize,
}

impl Views {
    fn push(&mut self, key: &str, view: View, name: String) {
        match self.index.get(key) {
            Some(&i) => {
                self.views[i] = view;
                self.names[i] = name;
                self.repeated += 1;
            }
            None => {
                self.index.insert(key.to_string(), self.views.len());
                self.views.push(view);
                self.names.push(name);
            }
        }
    }

    /// The views and their names, having said how many keys of `source` came more than once.
    fn finish(self, source: &Path) -> (Vec<View>, Vec<String>) {
        if self.repeated > 0 {
            eprintln!(
                "warning: {}: {} ellipse{} of a frame already read: one view per frame, the \
                 later ellipse",
                source.display(),
                self.repeated,
                if self.repeated == 1 { "" } else { "s" }
            );
        }
        (self.views, self.names)
    }
}

/// An ellipse in the pinhole image: a `measured` one undistorted through the camera's lens.
fn in_pinhole(camera: &CameraModel, g: Gaussian2, measured: bool) -> Result<Gaussian2> {
    Ok(if measured { camera.undistort(&g)? } else { g })
}

/// Views from a data-set split: camera.json, the pose list and labels-format ellipses.
fn dataset_views(
    args: &TriangulateArgs,
    camera: &Path,
    poses: &Path,
) -> Result<(Vec<View>, Vec<String>)> {
    let cam = read_camera(camera)?;
    let model = CameraModel {
        k: cam.k,
        lens: cam.distortion.is_some().then(|| cam.clone()),
        image_size: Some((cam.width, cam.height)),
        frame_id: String::new(),
    };
    let measured = match args.ellipses_in {
        Some(at) => at == EllipsesIn::Image,
        // A labels-format JSON may be either (`labels`: pinhole; `predict`: image): through a
        // lens, guessing would move every ellipse by the distortion without a word.
        None if cam.distortion.is_some() => bail!(
            "{}: the camera has lens distortion: say where the ellipses are measured, \
             --ellipses-in image (`gaussloc predict`, a replay) or --ellipses-in pinhole \
             (`gaussloc labels`)",
            camera.display()
        ),
        None => false,
    };
    let Some(ellipses) = &args.ellipses else {
        bail!("--poses needs --ellipses (a labels-format JSON)")
    };
    if ellipses
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
    {
        bail!(
            "{}: with --poses the ellipses are a labels-format JSON, keyed by file name as the \
             pose list (an MCAP's are keyed by stamp: give it with --recording)",
            ellipses.display()
        );
    }
    let mut by_name = BTreeMap::new();
    for row in read_pose_rows(poses)? {
        match row {
            Ok(r) => {
                if by_name
                    .insert(r.filename.clone(), r.pose)
                    .is_some_and(|old| old != r.pose)
                {
                    eprintln!(
                        "warning: {}: two different poses of {}: the later one is used",
                        poses.display(),
                        r.filename
                    );
                }
            }
            Err(e) => eprintln!("{}: {e}", poses.display()),
        }
    }
    let mut views = Views::default();
    for e in read_ellipse_file(ellipses, "", "the ellipses", &mut 0)? {
        let Some(pose) = by_name.get(&e.key) else {
            eprintln!("{}: {} has no pose", ellipses.display(), e.key);
            continue;
        };
        let g = match e.ellipse.to_gaussian() {
            Ok(g) => g,
            Err(err) => {
                eprintln!(
                    "{}: ellipse of {} left out: {err}",
                    ellipses.display(),
                    e.key
                );
                continue;
            }
        };
        if !args.keep_truncated && g.leaves_image(cam.width, cam.height) {
            continue;
        }
        let g = match in_pinhole(&model, g, measured) {
            Ok(g) => g,
            Err(err) => {
                eprintln!(
                    "{}: ellipse of {} left out: undistorting it through the lens: {err:#}",
                    ellipses.display(),
                    e.key
                );
                continue;
            }
        };
        views.push(
            &e.key,
            View::from_camera(g, &cam, pose),
            format!("the ellipse of {}", e.key),
        );
    }
    Ok(views.finish(ellipses))
}

fn fmt_nees(v: Option<f64>) -> String {
    v.map_or_else(|| "–".into(), |v| format!("{v:.3}"))
}

fn row(name: &str, e: &ReconstructionErrors) -> String {
    format!(
        "| {name} | {:.3e} m | {:.3e}° | {:.3e}° / {:.3e}° / {:.3e}° | {:.3e} m |",
        e.position_m, e.orientation_deg, e.axis_deg[0], e.axis_deg[1], e.axis_deg[2], e.size_m
    )
}

pub fn run(args: TriangulateArgs) -> Result<std::process::ExitCode> {
    if let Some(json) = &args.json {
        let inputs: Vec<(&str, &Path)> = [
            ("recording", &args.recording),
            ("camera file", &args.camera),
            ("pose list", &args.poses),
            ("ellipse file", &args.ellipses),
        ]
        .into_iter()
        .filter_map(|(what, p)| Some((what, p.as_deref()?)))
        .collect();
        super::check_outputs_are_not_inputs(&[json], &inputs)?;
    }
    // Each view's source (for an error that names a view by its index).
    let (views, keys, read_errors) = match (&args.recording, &args.camera, &args.poses) {
        (Some(r), _, _) => recording_views(&args, r)?,
        (None, Some(c), Some(p)) => {
            let (views, keys) = dataset_views(&args, c, p)?;
            (views, keys, 0)
        }
        _ => bail!("give --recording, or --camera with --poses"),
    };
    let truth = Ellipsoid::from_dimensions(args.dims)?.with_center(Point3::from(args.center))?;
    let options = Options {
        min_baseline_deg: args.min_baseline_deg,
        robust_scale_px: args.robust_scale_px,
        known_dimensions: args.known_dimensions,
        covariance_scale: args.covariance_scale,
        ..Options::default()
    };
    // Before any work: the experiment could not run, and nothing would be written.
    if args.subsets > 0 && views.len() < args.size {
        bail!("{} views, fewer than --size {}", views.len(), args.size);
    }
    outln!("{} views", views.len());
    let all = triangulate(&views, &options).map_err(|e| {
        let which = (e.view().and_then(|i| Some((i, keys.get(i)?))))
            .map(|(i, key)| format!(" (view {i} is {key})"))
            .unwrap_or_default();
        anyhow::Error::new(e).context(format!("triangulating all views{which}"))
    })?;
    let mut results = serde_json::Map::new();
    outln!(
        "| | position | orientation | axes (long / middle / short) | size |\n|---|---|---|---|---|"
    );
    let closed = reconstruction_errors(&all.closed_form, &truth);
    outln!(
        "{}",
        row(&format!("closed form, all {} views", views.len()), &closed)
    );
    results.insert(
        "all_views_closed_form".into(),
        serde_json::to_value(closed)?,
    );
    if let Some(r) = &all.refined {
        let refined = reconstruction_errors(&r.ellipsoid, &truth);
        outln!(
            "{}",
            row(&format!("refined, all {} views", views.len()), &refined)
        );
        results.insert("all_views_refined".into(), serde_json::to_value(refined)?);
        // What the refinement itself says of its orientation, to set beside the error above.
        if let Some(s) = r.orientation_sigma_deg() {
            outln!(
                "(refined, all {} views: orientation 1-σ from its covariance {:.3e}° / {:.3e}° / {:.3e}° about the long / middle / short axis)",
                views.len(),
                s[0],
                s[1],
                s[2]
            );
            results.insert(
                "all_views_refined_orientation_sigma_deg".into(),
                serde_json::to_value(s)?,
            );
        }
        if let Some(n) = nees(r, &truth) {
            outln!(
                "(refined, all {} views: NEES centre {}, orientation {}; 3 each when the covariance is honest)",
                views.len(),
                fmt_nees(Some(n.center)),
                fmt_nees(n.orientation)
            );
            results.insert("all_views_refined_nees".into(), serde_json::to_value(n)?);
        }
    }
    if args.subsets > 0 {
        let config = ExperimentConfig {
            subsets: args.subsets,
            size: args.size,
            seed: args.seed,
            options,
        };
        let report = reconstruction_experiment(&views, &truth, &config)?;
        let label = |what: &str, stat: &str| {
            format!(
                "{what}, {} subsets of {} views ({stat})",
                report.succeeded, args.size
            )
        };
        if let Some(s) = &report.closed_form {
            outln!("{}", row(&label("closed form", "mean"), &s.mean));
            outln!("{}", row(&label("closed form", "median"), &s.median));
        }
        if let Some(s) = &report.refined {
            outln!("{}", row(&label("refined", "mean"), &s.mean));
            outln!("{}", row(&label("refined", "median"), &s.median));
        }
        if let Some(n) = &report.refined_nees {
            outln!(
                "(refined, {} subsets: NEES centre mean {} / median {}, orientation mean {} / median {}; honest: mean 3, median 2.37)",
                n.count,
                fmt_nees(Some(n.mean.center)),
                fmt_nees(Some(n.median.center)),
                fmt_nees(n.mean.orientation),
                fmt_nees(n.median.orientation)
            );
        }
        if report.failed > 0 {
            eprintln!(
                "{} of {} subsets failed to triangulate",
                report.failed, args.subsets
            );
        }
        results.insert("experiment".into(), serde_json::to_value(&report)?);
    }
    if let Some(path) = &args.json {
        write_text_file(path, serde_json::to_string_pretty(&results)?)?;
    }
    Ok(super::damaged_inputs_status(read_errors))
}
