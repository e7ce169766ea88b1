//! Synthetic data sets in the SPEED+ layout:
//!
//! ```text
//! DIR/images/img000001.png     8-bit grayscale (or RGB) PNG
//! DIR/train.json               [{"filename", "q_vbs2tango_true", "r_Vo2To_vbs_true",
//! DIR/validation.json            "silhouette_bbox", "out_of_frame", ...}, ...]
//! DIR/test.json
//! DIR/camera.json              SPEED+ camera.json (Nu, Nv, ppx, ppy, fx, fy, ccx, ccy,
//!                              cameraMatrix, distCoeffs)
//! ```
//!
//! Frame `k` (1-based) is drawn from its own RNG stream, `rng_for(seed, DATASET, k)`, so frames
//! can be rendered in any order, in parallel, and a frame's content does not depend on `count`.

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use rand::Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::SimError;
use super::randomize::{
    PlacementOptions, auto_expose, random_earth_camera, random_lighting, random_sensor, rng_for,
    sample_pose, uniform,
};
use super::render::{
    Encoding, FrameScene, RenderedFrame, render, render_coverage, silhouette_bbox,
};
use super::scene::{Materials, Target};
use crate::camera::{Camera, Distortion};

/// RNG stream id of data-set frames.
pub const DATASET_STREAM: u64 = 0xDA7A;
/// SPEED+ pixel pitch (m).
pub const SPEED_PLUS_PIXEL_PITCH: f64 = 5.86e-6;

/// The file in a data set's folder that holds the options its images were rendered with
/// ([`options_fingerprint`]), which `--resume` checks.
pub const OPTIONS_FILE: &str = "simulate_options.txt";
/// Most images of a data set (`--count`): every frame's scene is drawn before the first is
/// rendered, about 1 KB each.
pub const MAX_COUNT: usize = 1_000_000;

/// The options that decide a data set's images and rows, and the renderer's version, as one
/// line (everything but `resume`).
pub fn options_fingerprint(opts: &DatasetOptions) -> String {
    let DatasetOptions {
        count,
        seed,
        scale,
        split,
        truncated_fraction,
        earth_fraction,
        distortion,
        encoding,
        placement,
        resume: _,
    } = opts;
    format!(
        "gaussloc {} simulate dataset: count {count}, seed {seed}, scale {scale:?}, split \
         {split:?}, truncated fraction {truncated_fraction:?}, earth fraction \
         {earth_fraction:?}, distortion {distortion}, encoding {encoding:?}, {placement:?}",
        env!("CARGO_PKG_VERSION")
    )
}

/// Whether `--resume` keeps the image at `path`: a PNG of the camera's size and of the
/// encoding's pixel format, as this run would write it (not a stray file, nor one of another
/// scale or encoding). Its header only is read: a PNG damaged past its header is kept, but
/// the writes are whole or not at all (`atomic_file`), so an interrupted run leaves none.
fn is_kept(path: &Path, camera: &Camera, encoding: Encoding) -> bool {
    use image::ImageDecoder;
    let Ok(reader) = image::ImageReader::open(path).and_then(|r| r.with_guessed_format()) else {
        return false;
    };
    // By its bytes: a JPEG named .png is no image this run writes.
    if reader.format() != Some(image::ImageFormat::Png) {
        return false;
    }
    let Ok(decoder) = reader.into_decoder() else {
        return false;
    };
    let color = match encoding {
        Encoding::Mono8 => image::ColorType::L8,
        Encoding::Rgb8 => image::ColorType::Rgb8,
    };
    decoder.dimensions() == (camera.width, camera.height) && decoder.color_type() == color
}

/// Options of `gaussloc simulate dataset`.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetOptions {
    pub count: usize,
    pub seed: u64,
    /// Image scale relative to SPEED+'s 1920×1200.
    pub scale: f64,
    /// Fractions of train / validation / test (normalised).
    pub split: [f64; 3],
    /// Fraction of frames where the target is cut by the image border.
    pub truncated_fraction: f64,
    /// Fraction of frames with the Earth in the background.
    pub earth_fraction: f64,
    /// Render with the SPEED+ lens distortion (and write it to camera.json).
    pub distortion: bool,
    pub encoding: Encoding,
    pub placement: PlacementOptions,
    /// Keep the images already in `DIR/images` (from an interrupted run with the same options)
    /// and recompute only their rows (geometry only, no shading).
    pub resume: bool,
}

impl Default for DatasetOptions {
    fn default() -> Self {
        Self {
            count: 100,
            seed: 0,
            scale: 1.0,
            split: [0.8, 0.1, 0.1],
            truncated_fraction: 0.15,
            earth_fraction: 0.3,
            distortion: false,
            encoding: Encoding::Mono8,
            placement: PlacementOptions::default(),
            resume: false,
        }
    }
}

/// One row of `train.json` / `validation.json` / `test.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetRow {
    pub filename: String,
    /// Scalar-first quaternion, SPEED convention (`X_cam = dcm(q)ᵀ X_body + r`).
    pub q_vbs2tango_true: [f64; 4],
    /// Body origin in the camera frame (m).
    #[serde(rename = "r_Vo2To_vbs_true")]
    pub r_vo2to_vbs_true: [f64; 3],
    /// Tight box `[xmin, ymin, xmax, ymax]` (pixel indices, inclusive) of the pixels the target
    /// covers; `null` if none.
    pub silhouette_bbox: Option<[u32; 4]>,
    /// The silhouette touches the image border.
    pub out_of_frame: bool,
    /// Whether the Earth is in the background.
    #[serde(default)]
    pub earth_background: bool,
}

/// SPEED+'s `camera.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(non_snake_case)]
pub struct CameraJson {
    pub Nu: u32,
    pub Nv: u32,
    pub ppx: f64,
    pub ppy: f64,
    pub fx: f64,
    pub fy: f64,
    pub ccx: f64,
    pub ccy: f64,
    pub cameraMatrix: [[f64; 3]; 3],
    pub distCoeffs: [f64; 5],
}

impl CameraJson {
    /// The camera.json of `camera`, whose pixels are SPEED+'s resized to its image size (pixel
    /// pitch 5.86 µm · 1920 / width; `fx`, `fy` in metres).
    pub fn from_camera(camera: &Camera) -> Self {
        let k = camera.k;
        let ppx = SPEED_PLUS_PIXEL_PITCH * 1920.0 / camera.width as f64;
        let ppy = SPEED_PLUS_PIXEL_PITCH * 1200.0 / camera.height as f64;
        Self {
            Nu: camera.width,
            Nv: camera.height,
            ppx,
            ppy,
            fx: k[(0, 0)] * ppx,
            fy: k[(1, 1)] * ppy,
            ccx: k[(0, 2)],
            ccy: k[(1, 2)],
            cameraMatrix: [
                [k[(0, 0)], k[(0, 1)], k[(0, 2)]],
                [k[(1, 0)], k[(1, 1)], k[(1, 2)]],
                [k[(2, 0)], k[(2, 1)], k[(2, 2)]],
            ],
            distCoeffs: camera.distortion.unwrap_or_default().to_opencv(),
        }
    }

    pub fn to_camera(&self) -> Result<Camera, SimError> {
        let m = &self.cameraMatrix;
        let k = nalgebra::Matrix3::new(
            m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2],
        );
        Ok(Camera::new(
            self.Nu,
            self.Nv,
            k,
            Some(Distortion::from_opencv(self.distCoeffs)),
        )?)
    }
}

/// The simulator's camera: SPEED+ intrinsics scaled by `scale`; an ideal pinhole unless
/// `distortion`, then SPEED+'s lens distortion.
pub fn sim_camera(scale: f64, distortion: bool) -> Result<Camera, SimError> {
    let sp = Camera::speed_plus();
    let base = Camera::new(
        sp.width,
        sp.height,
        sp.k,
        if distortion { sp.distortion } else { None },
    )?;
    if !(scale.is_finite() && scale > 0.0 && scale <= 4.0) {
        return Err(SimError::InvalidArgument(format!(
            "scale {scale} (must be in (0, 4])"
        )));
    }
    let cam = base
        .scaled(scale)
        .map_err(|e| SimError::InvalidArgument(format!("scale {scale}: {e}")))?;
    if cam.width < 8 || cam.height < 8 {
        return Err(SimError::InvalidArgument(format!(
            "scale {scale} gives a {}x{} image (need at least 8x8)",
            cam.width, cam.height
        )));
    }
    Ok(cam)
}

/// The scene of data-set frame `index` (1-based), and whether it was drawn as truncated.
pub fn dataset_frame(
    target: &Target,
    camera: &Camera,
    opts: &DatasetOptions,
    index: u64,
) -> Result<(FrameScene, bool), SimError> {
    let mut rng = rng_for(opts.seed, DATASET_STREAM, index);
    let truncated = rng.random::<f64>() < opts.truncated_fraction;
    let pose = sample_pose(&mut rng, target, camera, &opts.placement, truncated)?;
    let materials = Materials::random(&mut rng);
    let earth = (rng.random::<f64>() < opts.earth_fraction).then(|| random_earth_camera(&mut rng));
    let lighting = match &earth {
        // Mostly the day side of the Earth faces the camera (a few tries, then take the last).
        Some(e) => {
            let up = -e.center.normalize();
            let mut l = random_lighting(&mut rng, &nalgebra::Vector3::z());
            for _ in 0..16 {
                if l.sun_direction.dot(&up) > -0.1 {
                    break;
                }
                l = random_lighting(&mut rng, &nalgebra::Vector3::z());
            }
            l
        }
        None => random_lighting(&mut rng, &nalgebra::Vector3::z()),
    };
    let mut sensor = random_sensor(&mut rng);
    let level = uniform(&mut rng, 0.25, 0.9);
    auto_expose(&mut sensor, &materials, &lighting, level);
    let noise_seed = rng.random();
    Ok((
        FrameScene {
            pose,
            materials,
            lighting,
            earth,
            sensor,
            noise_seed,
        },
        truncated,
    ))
}

/// The file name of frame `index`.
pub fn image_name(index: u64) -> String {
    format!("img{index:06}.png")
}

/// The data-set row of a rendered frame.
pub fn row_for(index: u64, scene: &FrameScene, frame: &RenderedFrame) -> DatasetRow {
    row_from_coverage(index, scene, &frame.coverage, frame.width, frame.height)
}

/// The data-set row of frame `index` from its coverage (see [`RenderedFrame::coverage`]).
pub fn row_from_coverage(
    index: u64,
    scene: &FrameScene,
    coverage: &[u8],
    width: u32,
    height: u32,
) -> DatasetRow {
    let (q, r) = scene.pose.to_speed();
    let bbox = silhouette_bbox(coverage, width, height);
    DatasetRow {
        filename: image_name(index),
        q_vbs2tango_true: q,
        r_vo2to_vbs_true: r,
        silhouette_bbox: bbox,
        out_of_frame: bbox
            .is_some_and(|b| b[0] == 0 || b[1] == 0 || b[2] + 1 == width || b[3] + 1 == height),
        earth_background: scene.earth.is_some(),
    }
}

/// Writes an 8-bit PNG (grey or RGB), whole or not at all ([`crate::atomic_file`]), so that
/// an interrupted run leaves no truncated image under the final name.
pub fn write_png(path: &Path, frame: &RenderedFrame) -> Result<(), SimError> {
    let mut file = Vec::new();
    let mut enc = png::Encoder::new(&mut file, frame.width, frame.height);
    enc.set_color(match frame.encoding {
        Encoding::Mono8 => png::ColorType::Grayscale,
        Encoding::Rgb8 => png::ColorType::Rgb,
    });
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(png::Compression::Fast);
    let png_err = |source| SimError::Png {
        path: path.to_path_buf(),
        source,
    };
    let mut w = enc.write_header().map_err(png_err)?;
    w.write_image_data(&frame.data).map_err(png_err)?;
    w.finish().map_err(png_err)?;
    crate::atomic_file::write(path, &file).map_err(|e| SimError::io(path, e))
}

/// Numbers of train / validation / test frames.
pub fn split_counts(count: usize, split: [f64; 3]) -> Result<[usize; 3], SimError> {
    let total: f64 = split.iter().sum();
    // (A sum that overflows, 1e308 + 1e308, would round every fraction to 0.)
    if split.iter().any(|s| !(s.is_finite() && *s >= 0.0)) || !(total.is_finite() && total > 0.0) {
        return Err(SimError::InvalidArgument(format!(
            "split {split:?} must be three non-negative fractions"
        )));
    }
    // Each fraction of the sum first: `count * split` may overflow where the fraction cannot.
    let train = ((count as f64) * (split[0] / total)).round() as usize;
    let val =
        (((count as f64) * (split[1] / total)).round() as usize).min(count - train.min(count));
    let train = train.min(count);
    Ok([train, val, count - train - val])
}

/// Summary of a written data set.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetSummary {
    pub dir: PathBuf,
    pub counts: [usize; 3],
    pub truncated: usize,
    pub out_of_frame: usize,
    pub earth: usize,
}

/// Renders and writes a data set; `progress(done, total)` is called as frames complete (from
/// worker threads, in no particular order).
pub fn write_dataset(
    dir: &Path,
    opts: &DatasetOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<DatasetSummary, SimError> {
    if !(0.0..=1.0).contains(&opts.truncated_fraction) {
        return Err(SimError::InvalidArgument(format!(
            "truncated fraction {} not in [0, 1]",
            opts.truncated_fraction
        )));
    }
    if !(0.0..=1.0).contains(&opts.earth_fraction) {
        return Err(SimError::InvalidArgument(format!(
            "earth fraction {} not in [0, 1]",
            opts.earth_fraction
        )));
    }
    if opts.count == 0 || opts.count > MAX_COUNT {
        return Err(SimError::InvalidArgument(format!(
            "--count {}: from 1 to {MAX_COUNT} images",
            opts.count
        )));
    }
    let counts = split_counts(opts.count, opts.split)?;
    let camera = sim_camera(opts.scale, opts.distortion)?;
    let target = Target::tango();
    // Every frame's scene first (cheap next to rendering; deterministic per frame): options
    // that no pose can satisfy (a range that is empty or not finite) fail here, before
    // anything in the folder is touched.
    let scenes: Vec<(FrameScene, bool)> = (1..=opts.count as u64)
        .into_par_iter()
        .map(|k| dataset_frame(&target, &camera, opts, k))
        .collect::<Result<_, SimError>>()?;
    let images = dir.join("images");
    fs::create_dir_all(&images).map_err(|e| SimError::io(&images, e))?;
    // The options the images are rendered with, so that `--resume` keeps them only for the
    // same options: with others, the kept images would not be the rows' scenes.
    let options_path = dir.join(OPTIONS_FILE);
    let fingerprint = options_fingerprint(opts);
    // An earlier run's images are kept only under `--resume` and only when its options file
    // says they were rendered with these options. Without the file (a folder from before it, or
    // another tool's) nothing says what they are: they are rendered again.
    let resume = if opts.resume {
        match fs::read_to_string(&options_path) {
            Ok(old) if old.trim_end() != fingerprint => {
                return Err(SimError::InvalidArgument(format!(
                    "--resume: the images in {} were rendered with other options ({}), not \
                     these ({}): resume with the same options, or write to another folder",
                    dir.display(),
                    old.trim_end(),
                    fingerprint
                )));
            }
            Ok(_) => true,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => false,
            Err(e) => return Err(SimError::io(&options_path, e)),
        }
    } else {
        false
    };
    // The folder's pose lists and camera describe its images only once this run is through:
    // a run stopped part-way (killed, a full disk) must not leave an earlier run's there,
    // complete to look at, over images of this one.
    for name in ["test.json", "validation.json", "train.json", "camera.json"] {
        let path = dir.join(name);
        match fs::remove_file(&path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(SimError::io(&path, e)),
        }
    }
    if !resume {
        // This run writes every one of these anew: the ones an earlier run (with other
        // options) left would otherwise be kept by a `--resume` of this run, were it
        // interrupted, under this run's options.
        for k in 1..=opts.count as u64 {
            let path = images.join(image_name(k));
            match fs::remove_file(&path) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(SimError::io(&path, e)),
            }
        }
    }
    crate::atomic_file::write(&options_path, (fingerprint + "\n").as_bytes())
        .map_err(|e| SimError::io(&options_path, e))?;
    let done = AtomicUsize::new(0);
    let rows: Vec<(DatasetRow, bool)> = scenes
        .into_par_iter()
        .enumerate()
        .map(|(i, (scene, truncated))| {
            let k = i as u64 + 1;
            let path = images.join(image_name(k));
            let keep = resume && is_kept(&path, &camera, opts.encoding);
            let row = if keep {
                let coverage = render_coverage(&target, &camera, &scene)?;
                row_from_coverage(k, &scene, &coverage, camera.width, camera.height)
            } else {
                let frame = render(&target, &camera, &scene, opts.encoding)?;
                write_png(&path, &frame)?;
                row_for(k, &scene, &frame)
            };
            let n = done.fetch_add(1, Ordering::Relaxed) + 1;
            progress(n, opts.count);
            Ok((row, truncated))
        })
        .collect::<Result<_, SimError>>()?;
    let mut summary = DatasetSummary {
        dir: dir.to_path_buf(),
        counts,
        truncated: rows.iter().filter(|r| r.1).count(),
        out_of_frame: rows.iter().filter(|r| r.0.out_of_frame).count(),
        earth: rows.iter().filter(|r| r.0.earth_background).count(),
    };
    let rows: Vec<DatasetRow> = rows.into_iter().map(|r| r.0).collect();
    let (train, rest) = rows.split_at(counts[0]);
    let (val, test) = rest.split_at(counts[1]);
    // test.json last: the one whose presence says the data set is whole (training/jobs/data.sh).
    write_json(&dir.join("camera.json"), &CameraJson::from_camera(&camera))?;
    for (name, part) in [
        ("train.json", train),
        ("validation.json", val),
        ("test.json", test),
    ] {
        write_rows(&dir.join(name), part)?;
    }
    summary.dir = dir.to_path_buf();
    Ok(summary)
}

fn write_json<T: Serialize + ?Sized>(path: &Path, value: &T) -> Result<(), SimError> {
    let text = serde_json::to_string_pretty(value)?;
    crate::atomic_file::write(path, (text + "\n").as_bytes()).map_err(|e| SimError::io(path, e))
}

/// A JSON array with one row per line.
fn write_rows(path: &Path, rows: &[DatasetRow]) -> Result<(), SimError> {
    let mut text = String::from("[");
    for (i, r) in rows.iter().enumerate() {
        text.push_str(if i == 0 { "\n  " } else { ",\n  " });
        text.push_str(&serde_json::to_string(r)?);
    }
    text.push_str("\n]\n");
    crate::atomic_file::write(path, text.as_bytes()).map_err(|e| SimError::io(path, e))
}
