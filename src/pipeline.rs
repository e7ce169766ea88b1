//! The localisation pipeline shared by the ROS 2 node and the offline replay:
//! image → network input → logits → flat softmax heatmap → E-DSNT → (the model's ellipse
//! calibration, [`crate::calibration`]) → Gaussian (source pixels) → `gaussloc_msgs/GaussianEllipse`.
//!
//! A [`Pipeline`] owns the model and every buffer, so a frame allocates almost nothing (a
//! compressed frame's decoder buffer is reused too). It is deterministic: the same input gives
//! the same output bits, and the message's header is the image's, never the current time.
//!
//! **Confidence** is `1 − JS(heatmap ‖ N(μ, Σ)) / ln 2`, in `[0, 1]`: the Jensen–Shannon
//! divergence between the network's heatmap and the Gaussian E-DSNT extracted from it, rendered
//! on the network grid ([`labels::render_gaussian`]). It is near 1 for a heatmap that is the
//! Gaussian the network was trained to regress, and drops for multi-modal or diffuse heatmaps.
//! [`PipelineOptions::confidence`] turns it off (the field is then NaN).
//!
//! **Test-time flip averaging** ([`PipelineOptions::flip_average`], off by default) runs the
//! network a second time on the mirrored input and averages its output, mirrored back, with the
//! first before the softmax: the training augmentation mirrors images too, so the two are
//! estimates of the same heatmap with partly independent errors. It doubles the inference time
//! for a small gain (docs/ACCURACY.md).

use std::time::{Duration, Instant};

use multiversion::multiversion;
use nalgebra::Matrix2;

use crate::calibration::{CalibrationError, CentreUncertainty};
use crate::edsnt::{Edsnt, EdsntError};
use crate::geometry::{Gaussian2, GeometryError};
use crate::inference::{InferenceError, Model, ModelSpec, OutputKind};
use crate::labels;
use crate::msgs::{CompressedImage, Detection2DArray, GaussianEllipse, Header, Image};
use crate::preprocess::{Decoder, ImageView, PreprocessError, Preprocessor};
use crate::transform::{NetTransform, ResizeMode, normalized_gaussian_to_pixels};

/// Why a frame could not be processed. The pipeline stays usable after any of them.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PipelineError {
    /// The image is invalid or could not be decoded.
    #[error(transparent)]
    Preprocess(#[from] PreprocessError),
    /// The network failed.
    #[error(transparent)]
    Inference(#[from] InferenceError),
    /// The heatmap has no usable Gaussian (no mass, non-finite, degenerate).
    #[error("heatmap: {0}")]
    Edsnt(#[from] EdsntError),
    /// The Gaussian could not be mapped to source pixels.
    #[error("gaussian: {0}")]
    Geometry(#[from] GeometryError),
    /// The model's ellipse calibration failed on this frame's Gaussian.
    #[error(transparent)]
    Calibration(#[from] CalibrationError),
}

/// Options of a [`Pipeline`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PipelineOptions {
    /// Overrides the model's resize mode.
    pub resize: Option<ResizeMode>,
    /// Compute the confidence (JS divergence); otherwise it is NaN.
    pub confidence: bool,
    /// Correct Gaussians cut by the grid border ([`Edsnt::untruncate`]).
    pub truncation_aware: bool,
    /// Width, in σ of the estimate, of the Gaussian weight of the distractor-robust adaptive
    /// moments ([`Edsnt::adaptive`]); 0 = off (the whole heatmap's moments, plain E-DSNT).
    pub adaptive_sigmas: f64,
    /// Test-time flip averaging: run the network also on the mirrored input and average its
    /// output, mirrored back, with the plain one (twice the inference time).
    pub flip_average: bool,
    /// Apply the model's ellipse calibration, where it carries one ([`crate::calibration`]):
    /// the correction of its shape bias fitted on a validation split. Off: E-DSNT's Gaussian
    /// as extracted (the paper's output; what a calibration is fitted on).
    pub ellipse_calibration: bool,
}

/// The default of [`PipelineOptions::adaptive_sigmas`]: off, as its cost (up to 0.55 ms a frame
/// on the bundled model's grid, docs/PERFORMANCE.md) would take the pipeline past 5 % of the
/// inference; [`RECOMMENDED_ADAPTIVE_SIGMAS`] where distractors are likely.
pub const DEFAULT_ADAPTIVE_SIGMAS: f64 = 0.0;
/// The width chosen on the validation split (docs/ACCURACY.md, "Distractors").
pub const RECOMMENDED_ADAPTIVE_SIGMAS: f64 = 2.0;
/// The narrowest weight accepted (a narrower one sees only the peak's few cells).
pub const MIN_ADAPTIVE_SIGMAS: f64 = 0.5;

/// Whether `s` is a usable [`PipelineOptions::adaptive_sigmas`]: 0 (off) or a finite width of
/// at least [`MIN_ADAPTIVE_SIGMAS`]; the error says which values are. Shared by the node
/// parameter and `gaussloc predict`.
pub fn check_adaptive_sigmas(s: f64) -> Result<(), String> {
    if s == 0.0 || (s.is_finite() && s >= MIN_ADAPTIVE_SIGMAS) {
        Ok(())
    } else {
        Err(format!("must be 0 (off) or ≥ {MIN_ADAPTIVE_SIGMAS}"))
    }
}
/// Passes allowed to [`Edsnt::adaptive`] (a clean Gaussian needs 2–4; the cap bounds the cost of
/// a heatmap that never settles).
const ADAPTIVE_MAX_PASSES: usize = 20;
/// Half-width, in σ, of the window in which the located Gaussian is measured
/// ([`Edsnt::windowed`]): a Gaussian loses 0.03 % of its mass beyond it.
const WINDOW_SIGMAS: f64 = 4.0;

impl Default for PipelineOptions {
    fn default() -> Self {
        Self {
            resize: None,
            confidence: true,
            truncation_aware: true,
            adaptive_sigmas: DEFAULT_ADAPTIVE_SIGMAS,
            flip_average: false,
            ellipse_calibration: true,
        }
    }
}

/// Time spent in each stage of one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StageTimings {
    /// JPEG/PNG decoding (zero for raw images).
    pub decode: Duration,
    /// Validation, resampling and normalisation.
    pub preprocess: Duration,
    /// The network.
    pub inference: Duration,
    /// Softmax and E-DSNT.
    pub edsnt: Duration,
    /// Confidence and message.
    pub postprocess: Duration,
}

impl StageTimings {
    /// Sum of the stages.
    pub fn total(&self) -> Duration {
        self.decode + self.preprocess + self.inference + self.edsnt + self.postprocess
    }
}

/// The result of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameResult {
    /// The message to publish (header copied from the image).
    pub ellipse: GaussianEllipse,
    /// The Gaussian in source-image pixels.
    pub gaussian: Gaussian2,
    /// The Gaussian in network pixels (after the model's ellipse calibration, where applied).
    pub gaussian_net: Gaussian2,
    /// The covariance of the error of `gaussian.mean`, source px²: the model's
    /// [`crate::calibration::CentreUncertainty`] of `gaussian_net` (and of whether the ellipse
    /// is `truncated`), mapped to the source image;
    /// for a model without one, `gaussian.covariance` itself (the spread: a loose bound, as the
    /// centre errors are a fraction of it).
    pub centre_covariance: Matrix2<f64>,
    /// The source → network map used.
    pub transform: NetTransform,
    /// Stage timings (not part of the deterministic output).
    pub timings: StageTimings,
}

impl FrameResult {
    /// The ellipse as a `vision_msgs/Detection2DArray` of class `class_id`
    /// ([`Detection2DArray::from_ellipse`]), with the centre's covariance as its pose's.
    pub fn detections(&self, class_id: &str) -> Detection2DArray {
        let c = self.centre_covariance;
        let c = [c[(0, 0)], c[(0, 1)], c[(1, 0)], c[(1, 1)]];
        Detection2DArray::from_ellipse(&self.ellipse, c, class_id)
    }
}

/// The pipeline (see the module documentation).
#[derive(Debug)]
pub struct Pipeline {
    stages: Stages,
    decoder: Decoder,
}

/// Everything after decoding, with its reused buffers (kept apart from the decoder so that a
/// decoded view can borrow the decoder while the stages run).
#[derive(Debug)]
struct Stages {
    model: Model,
    options: PipelineOptions,
    pre: Preprocessor,
    edsnt: Edsnt,
    input: Vec<f32>,
    output: Vec<f32>,
    heatmap: Vec<f32>,
    /// The fitted Gaussian rendered on the grid, for the confidence.
    rendered: Vec<f64>,
    /// The mirrored input and its output, for [`PipelineOptions::flip_average`] (empty unless on).
    mirrored_input: Vec<f32>,
    mirrored_output: Vec<f32>,
}

impl Pipeline {
    /// A pipeline around a loaded model.
    pub fn new(model: Model, options: PipelineOptions) -> Self {
        let spec = model.spec();
        let pre = Preprocessor::new(spec, options.resize);
        let edsnt = Edsnt::new(spec.width as usize, spec.height as usize);
        let stages = Stages {
            input: Vec::with_capacity(spec.input_len()),
            output: Vec::with_capacity(spec.output_len()),
            heatmap: Vec::with_capacity(spec.output_len()),
            rendered: Vec::with_capacity(spec.output_len()),
            mirrored_input: Vec::new(),
            mirrored_output: Vec::new(),
            model,
            options,
            pre,
            edsnt,
        };
        Self {
            stages,
            decoder: Decoder::new(),
        }
    }

    /// The model's description.
    pub fn spec(&self) -> &ModelSpec {
        self.stages.model.spec()
    }

    /// The model.
    pub fn model(&self) -> &Model {
        &self.stages.model
    }

    /// The model, mutably: to run the pipeline's own ONNX Runtime session on a tensor of one's
    /// own (e.g. bare inference in `benches/pipeline_stages.rs`, which then shares the session's
    /// weights and caches with the pipeline instead of a second copy).
    pub fn model_mut(&mut self) -> &mut Model {
        &mut self.stages.model
    }

    /// The options in force.
    pub fn options(&self) -> PipelineOptions {
        self.stages.options
    }

    /// Changes the options (a running node's `ros2 param set`), from the next frame on.
    pub fn set_options(&mut self, options: PipelineOptions) {
        if options.resize != self.stages.options.resize {
            self.stages.pre = Preprocessor::new(self.stages.model.spec(), options.resize);
        }
        self.stages.options = options;
    }

    /// The resize mode in use.
    pub fn resize_mode(&self) -> ResizeMode {
        self.stages.pre.mode()
    }

    /// The last frame's heatmap (flat softmax, sum 1), row-major, with its width and height;
    /// empty before the first frame or after a failed one.
    pub fn heatmap(&self) -> (&[f32], usize, usize) {
        let s = self.stages.model.spec();
        (&self.stages.heatmap, s.width as usize, s.height as usize)
    }

    /// The last frame's network input tensor (planar `C·H·W`).
    pub fn input_tensor(&self) -> &[f32] {
        &self.stages.input
    }

    /// Processes a raw `sensor_msgs/Image`.
    pub fn process_image(&mut self, img: &Image) -> Result<FrameResult, PipelineError> {
        self.stages.heatmap.clear(); // a frame that fails validation leaves no stale heatmap
        let view = ImageView::from_image(img)?;
        self.stages.run(&view, &img.header, Duration::ZERO)
    }

    /// Processes a JPEG/PNG `sensor_msgs/CompressedImage`.
    pub fn process_compressed(
        &mut self,
        msg: &CompressedImage,
    ) -> Result<FrameResult, PipelineError> {
        self.stages.heatmap.clear();
        let t0 = Instant::now();
        let view = self.decoder.decode(msg)?;
        let decode = t0.elapsed();
        self.stages.run(&view, &msg.header, decode)
    }

    /// Processes an already validated view (the caller's header is copied into the message).
    pub fn process_view(
        &mut self,
        view: &ImageView<'_>,
        header: &Header,
    ) -> Result<FrameResult, PipelineError> {
        self.stages.run(view, header, Duration::ZERO)
    }
}

/// Renderings allowed to [`Edsnt::untruncate`] (it typically converges in 5–20).
const UNTRUNCATE_MAX_RENDERS: usize = 30;
/// Agreement of the moments (relative to the spread) at which it stops.
const UNTRUNCATE_TOLERANCE: f64 = 1e-6;
/// A Gaussian whose 3-σ box stays this far inside the grid loses < 0.3 % of its mass: no cut.
const BORDER_SIGMAS: f64 = 3.0;

/// Whether the 3-σ box of a normalised-coordinate Gaussian reaches the grid's border.
fn reaches_border(g: &Gaussian2, w: usize, h: usize) -> bool {
    let Ok(px) = normalized_gaussian_to_pixels(g, w as u32, h as u32) else {
        return false;
    };
    let (sx, sy) = (px.covariance[(0, 0)].sqrt(), px.covariance[(1, 1)].sqrt());
    px.mean.x - BORDER_SIGMAS * sx < -0.5
        || px.mean.y - BORDER_SIGMAS * sy < -0.5
        || px.mean.x + BORDER_SIGMAS * sx > w as f64 - 0.5
        || px.mean.y + BORDER_SIGMAS * sy > h as f64 - 0.5
}

impl Stages {
    /// [`Stages::run_frame`], leaving no heatmap behind when any stage fails (as
    /// [`Pipeline::heatmap`] promises), whichever it is.
    fn run(
        &mut self,
        view: &ImageView<'_>,
        header: &Header,
        decode: Duration,
    ) -> Result<FrameResult, PipelineError> {
        let result = self.run_frame(view, header, decode);
        if result.is_err() {
            self.heatmap.clear();
        }
        result
    }

    /// Pre-process, infer, extract and build the message for one decoded frame.
    fn run_frame(
        &mut self,
        view: &ImageView<'_>,
        header: &Header,
        decode: Duration,
    ) -> Result<FrameResult, PipelineError> {
        let Stages {
            model,
            options,
            pre,
            edsnt,
            input,
            output,
            heatmap,
            rendered,
            mirrored_input,
            mirrored_output,
        } = self;
        let options = *options;
        heatmap.clear();
        let mut timings = StageTimings {
            decode,
            ..Default::default()
        };
        let t = Instant::now();
        let transform = pre.run(view, input)?;
        timings.preprocess = t.elapsed();

        let t = Instant::now();
        model.run(input, output)?;
        if options.flip_average {
            let w = model.spec().width as usize;
            mirror_rows(input, w, mirrored_input);
            model.run(mirrored_input, mirrored_output)?;
            average_mirrored(output, mirrored_output, w);
        }
        timings.inference = t.elapsed();

        let t = Instant::now();
        let (w, h) = (edsnt.width(), edsnt.height());
        let heatmap_logs = match model.spec().output {
            OutputKind::Logits => HeatmapLogs::Logits {
                logits: output,
                ln_z: Edsnt::softmax_into(output, heatmap)?,
            },
            OutputKind::Probabilities => {
                normalise_probabilities(output, heatmap)?;
                HeatmapLogs::Computed
            }
        };
        let whole = edsnt.extract(heatmap.as_slice())?;
        let mut g_norm = whole;
        // (Run before the border test: a distractor widens the whole heatmap's moments until
        // they seem to reach the border, and the located target may not.)
        if options.adaptive_sigmas > 0.0 {
            // A faint second blob (a distractor) pulls the whole heatmap's moments: weight it down.
            let (located, _) = edsnt.adaptive(
                heatmap,
                &whole,
                options.adaptive_sigmas,
                ADAPTIVE_MAX_PASSES,
            )?;
            // Measured with plain moments in a wide window about it: exact for any blob shape
            // the window holds (the adaptive step assumes a Gaussian). Where the adaptive step
            // declined (it returns its start), the plain moments stand.
            if located != whole {
                g_norm = edsnt.windowed(heatmap, &located, WINDOW_SIGMAS)?;
            }
        }
        if options.truncation_aware && reaches_border(&g_norm, w, h) {
            // The heatmap is (the network's estimate of) a Gaussian cut by the border: its moments
            // are biased inwards. Recover the uncut Gaussian (the paper's SPEED+ weakness, §IV).
            // This matches the whole heatmap's moments: the weighted ones, cut by the border too,
            // would need their own forward model.
            let (recovered, _) =
                edsnt.untruncate(&whole, UNTRUNCATE_MAX_RENDERS, UNTRUNCATE_TOLERANCE)?;
            // Where it declines (it returns the moments it was given: the heatmap is no cut
            // Gaussian, as with a distractor) the estimate so far stands: the adaptive one, when
            // made. Before, the whole heatmap's moments replaced it, undoing the adaptive step
            // in the frames it is for (a target at the border with the Earth behind it).
            if recovered != whole {
                g_norm = recovered;
            }
        }
        let extracted = normalized_gaussian_to_pixels(&g_norm, w as u32, h as u32)?;
        // The shape-bias correction is the heatmap's, so it acts on the network grid.
        let gaussian_net = match model.spec().ellipse_calibration {
            Some(c) if options.ellipse_calibration => c.apply(&extracted)?,
            _ => extracted,
        };
        let gaussian = transform.gaussian_to_source(&gaussian_net)?;
        timings.edsnt = t.elapsed();

        let t = Instant::now();
        // Of the extracted Gaussian: the confidence says how Gaussian the heatmap is, which the
        // calibration does not change.
        let confidence = if options.confidence {
            confidence(heatmap, heatmap_logs, &extracted, w, h, rendered)
        } else {
            f64::NAN
        };
        let c = gaussian.covariance;
        let ellipse = GaussianEllipse::from_gaussian(
            header.clone(),
            [gaussian.mean.x, gaussian.mean.y],
            [c[(0, 0)], c[(0, 1)], c[(1, 0)], c[(1, 1)]],
            confidence,
            view.width(),
            view.height(),
        );
        // The centre uncertainty holds for the ellipses it was fitted on: with the model's
        // calibration as fitted (`ellipse_calibration: false` at run time leaves them
        // uncalibrated, its Σ another) and the model's resize (another warps Σ). Otherwise
        // the detections carry Σ, as for a model without one.
        let applied = model
            .spec()
            .ellipse_calibration
            .filter(|_| options.ellipse_calibration);
        let uncertainty = model.spec().centre_uncertainty.as_ref().filter(|u| {
            u.fitted_with == applied && options.resize.is_none_or(|r| r == model.spec().resize)
        });
        let centre_covariance = centre_covariance(
            uncertainty,
            &gaussian_net,
            &gaussian,
            ellipse.truncated,
            &transform,
        );
        timings.postprocess = t.elapsed();
        Ok(FrameResult {
            ellipse,
            gaussian,
            gaussian_net,
            centre_covariance,
            transform,
            timings,
        })
    }
}

/// The covariance of the centre's error in source pixels ([`FrameResult::centre_covariance`]):
/// `uncertainty`'s `C` of the grid's Gaussian, truncated or not, mapped to the source like Σ
/// (the same linear map, so through a Gaussian with it); without an uncertainty, the source
/// Gaussian's Σ. It never fails the frame: where `C` were no covariance (the checks on the
/// model's values rule that out), Σ stands in too.
fn centre_covariance(
    uncertainty: Option<&CentreUncertainty>,
    gaussian_net: &Gaussian2,
    gaussian: &Gaussian2,
    truncated: bool,
    transform: &NetTransform,
) -> Matrix2<f64> {
    uncertainty
        .and_then(|u| {
            let c = u.covariance(&gaussian_net.covariance, truncated);
            let g = Gaussian2::new(gaussian_net.mean, c).ok()?;
            Some(transform.gaussian_to_source(&g).ok()?.covariance)
        })
        .unwrap_or(gaussian.covariance)
}

/// Writes `planes` (rows of `w` values, planar channels one after the other) mirrored left to
/// right into `out`. The network sees the mirrored canvas, padding included, and its output,
/// mirrored back, is in the canvas's coordinates again whatever the padding.
fn mirror_rows(planes: &[f32], w: usize, out: &mut Vec<f32>) {
    out.clear();
    for row in planes.chunks_exact(w) {
        out.extend(row.iter().rev());
    }
}

/// `out[y][x] = (out[y][x] + mirrored[y][w−1−x]) / 2`: the network's output on the image and,
/// mirrored back, on its mirror image, averaged (logits: the heatmap becomes the normalised
/// geometric mean of the two; probabilities: their mean). The sum is commutative in floating
/// point, so the image and its mirror give exactly mirrored heatmaps.
fn average_mirrored(out: &mut [f32], mirrored: &[f32], w: usize) {
    for (row, m) in out.chunks_exact_mut(w).zip(mirrored.chunks_exact(w)) {
        for (v, &r) in row.iter_mut().zip(m.iter().rev()) {
            *v = (*v + r) * 0.5;
        }
    }
}

/// Below this a probability output's value is refused, not clamped: a sigmoid or softmax
/// gives at worst rounding below 0, logits give −1 and less.
const NEGATIVE_PROBABILITY_TOLERANCE: f32 = -1e-4;

/// A probability output, checked (finite, not below [`NEGATIVE_PROBABILITY_TOLERANCE`]; the
/// rounding above it clamped to 0) and normalised to sum 1, in f64: a sum whose f32 reciprocal
/// would overflow (below ~3e-39) or underflow (above ~3e38) still normalises.
fn normalise_probabilities(p: &[f32], out: &mut Vec<f32>) -> Result<(), EdsntError> {
    let mut sum = 0.0f64;
    for &v in p {
        if !v.is_finite() {
            return Err(EdsntError::NonFinite);
        }
        if v < NEGATIVE_PROBABILITY_TOLERANCE {
            return Err(EdsntError::NegativeProbability(v));
        }
        sum += f64::from(v.max(0.0));
    }
    if sum <= 0.0 {
        return Err(EdsntError::ZeroMass(sum));
    }
    out.clear();
    out.extend(p.iter().map(|&v| (f64::from(v.max(0.0)) / sum) as f32));
    Ok(())
}

/// How [`confidence`] gets `ln p` of the heatmap.
#[derive(Debug, Clone, Copy)]
pub enum HeatmapLogs<'a> {
    /// The heatmap is `softmax(logits)`: `ln p_i = logits_i − ln_z` (`ln_z` as
    /// [`Edsnt::softmax_into`] returns it).
    Logits {
        /// The network's output.
        logits: &'a [f32],
        /// The softmax's log-normaliser.
        ln_z: f64,
    },
    /// Take the logarithm of each value.
    Computed,
}

/// `1 − JS(p ‖ q) / ln 2`, clamped to `[0, 1]`: `p` the heatmap, `q = N(μ, Σ)` point-sampled on
/// the grid (`rendered` is scratch for it); 0 when `q` cannot be rendered.
///
/// `JS = ½ Σ p ln(p/m) + q ln(q/m)`, `m = (p + q)/2` (Eq. 17), exactly, with no ε: both
/// log-densities are known in closed form — `ln p` from the softmax (see [`HeatmapLogs`]),
/// `ln q = exponent − ln Z` from the renderer — so only `ln m` costs a logarithm, one per pixel
/// instead of the three of the generic [`crate::distances::js_divergence`]. The two agree to
/// ~1e-7, the f32 rounding of the heatmap (the generic one's ε only matters for values below
/// 1e-24, which softmax tails never reach). Mismatched lengths give 0. `heatmap` is a
/// probability map (non-negative; the pipeline's softmax or clamped normalisation makes it so);
/// a NaN or infinite value gives 0. With `HeatmapLogs::Computed` each pixel takes a second `ln`,
/// of `p`. The per-pixel terms are computed only in `support_box`, the 8.9-σ box of `q`,
/// when the rendered `q` has at most 1e-15 of its mass outside it; there each term is `p·ln 2`
/// (to 4e-14 in all), summed in closed form.
pub fn confidence(
    heatmap: &[f32],
    logs: HeatmapLogs<'_>,
    g_net: &Gaussian2,
    w: usize,
    h: usize,
    rendered: &mut Vec<f64>,
) -> f64 {
    let Ok(ln_zq) = labels::render_gaussian_into(g_net, w, h, rendered) else {
        return 0.0;
    };
    let logits_fit = match logs {
        HeatmapLogs::Logits { logits, .. } => logits.len() == heatmap.len(),
        HeatmapLogs::Computed => true,
    };
    if heatmap.len() != w * h || !logits_fit {
        return 0.0;
    }
    let exponent = labels::GaussianExponent::new(g_net);
    let (mut cols, mut rows) = support_box(g_net, w, h);
    // Outside the box the plane Gaussian has mass e^−40; but `q` is normalised over the grid and
    // point-sampled, so for a mean far off the grid or a sub-pixel-thin Gaussian its mass there
    // can be anything. Check it (the rendering is at hand) and fall back to the whole grid.
    if mass_outside(rendered, w, h, cols, rows) > Q_OUTSIDE_MAX {
        (cols, rows) = ((0, w), (0, h));
    }
    let js_in = js_sum(heatmap, logs, rendered, &exponent, ln_zq, w, (cols, rows));
    // With q's mass outside the box Q ≤ 1e−15, each pixel's term there differs from p·ln 2 by
    // −p·ln(1 + q/p) + q·ln(2q/(p + q)), in all at most Q·(1 + ln 2 + ln(1/Q)) < 4e−14 (the
    // log-sum inequality): the rest of the grid adds ln 2 · (its mass of p). A NaN or ∞ there
    // propagates through the sum, as inside through the loop.
    let p_out = mass_outside(heatmap, w, h, cols, rows);
    let js = 0.5 * (js_in + std::f64::consts::LN_2 * p_out);
    if js.is_finite() {
        (1.0 - js / std::f64::consts::LN_2).clamp(0.0, 1.0)
    } else {
        0.0
    }
}

/// Lanes of [`js_sum`]'s accumulators: eight f64 fill an AVX-512 register.
const JS_LANES: usize = 8;

/// Half the squared Mahalanobis radius of [`support_box`]: `q = N(μ, Σ)` has mass e^−40
/// (4e−18) outside the ellipse `dᵀΣ⁻¹d = 80` (8.9 σ).
const SUPPORT_EXPONENT: f64 = 40.0;

/// The most mass of the rendered `q` that [`confidence`] leaves outside its support box.
const Q_OUTSIDE_MAX: f64 = 1e-15;

/// The columns `[x0, x1)` and rows `[y0, y1)` of the grid holding the 8.9-σ ellipse of
/// `g` (the bounding box of `dᵀΣ⁻¹d ≤ 2·40`), `x0` a multiple of [`JS_LANES`] so the lanes
/// line up with the grid's columns; the whole grid if `g` is not finite.
///
/// Why: [`confidence`] computes the JS terms exactly only there — for a target a few pixels
/// wide on a 256×160 grid that is a tenth of the pixels — and the rest in closed form.
fn support_box(g: &Gaussian2, w: usize, h: usize) -> ((usize, usize), (usize, usize)) {
    let c = &g.covariance;
    let r = 2.0 * SUPPORT_EXPONENT;
    let (sx, sy) = ((r * c[(0, 0)]).sqrt(), (r * c[(1, 1)]).sqrt());
    let span = |m: f64, s: f64, n: usize| -> (usize, usize) {
        let (lo, hi) = ((m - s).floor(), (m + s).ceil() + 1.0);
        if !(lo.is_finite() && hi.is_finite()) {
            return (0, n);
        }
        // Saturating float → integer casts; clamped to the grid.
        ((lo.max(0.0) as usize).min(n), (hi.max(0.0) as usize).min(n))
    };
    let (x0, x1) = span(g.mean.x, sx, w);
    let (y0, y1) = span(g.mean.y, sy, h);
    ((x0 / JS_LANES * JS_LANES, x1), (y0, y1))
}

/// `Σ p` over the grid outside columns `cols` × rows `rows` (`w` columns a row).
fn mass_outside<T: Copy + Into<f64>>(
    p: &[T],
    w: usize,
    h: usize,
    cols: (usize, usize),
    rows: (usize, usize),
) -> f64 {
    let (y0, y1) = (rows.0.min(h), rows.1.min(h).max(rows.0.min(h)));
    let (x0, x1) = (cols.0.min(w), cols.1.min(w).max(cols.0.min(w)));
    let mut sum = sum_to_f64(&p[..y0 * w]) + sum_to_f64(&p[y1 * w..h * w]);
    for y in y0..y1 {
        let row = &p[y * w..(y + 1) * w];
        sum += sum_to_f64(&row[..x0]) + sum_to_f64(&row[x1..]);
    }
    sum
}

/// `Σ p` in f64, eight lanes summed in a fixed order (deterministic, vectorised).
fn sum_to_f64<T: Copy + Into<f64>>(p: &[T]) -> f64 {
    let mut lanes = [0.0f64; JS_LANES];
    let chunks = p.chunks_exact(JS_LANES);
    let tail: f64 = chunks.remainder().iter().map(|&v| v.into()).sum();
    for c in chunks {
        for (l, &v) in lanes.iter_mut().zip(c) {
            *l += v.into();
        }
    }
    crate::edsnt::sum_lanes(&lanes) + tail
}

/// `Σ p (ln p − ln m) + q (ln q − ln m)` over columns `cols` and rows `rows` of the grid
/// (`cols.0` a multiple of [`JS_LANES`]): [`confidence`]'s inner loop.
///
/// Written as plain per-lane f64 arithmetic over blocks of [`JS_LANES`] pixels, with the
/// logarithm [`ln_lanewise`] instead of libm's scalar call (which was most of this function's
/// time), so that the compiler vectorises the whole block; it is compiled for AVX-512, AVX2,
/// SSE4.1 and baseline x86-64 and the best one is picked at run time. Every version does the same IEEE operations per lane
/// (no fused multiply-add, the lane sums added in a fixed order), so the result does not depend
/// on the CPU. Branch-free: a zero density contributes `0 · (finite log)` = 0 and `ln m` is
/// taken of `max(m, MIN_POSITIVE)`, so a pixel where both vanish adds nothing (a NaN still
/// propagates through `p` or `q`); the row tail is padded with zero densities.
#[multiversion(targets("x86_64+avx512f+avx512dq", "x86_64+avx2", "x86_64+sse4.1"))]
fn js_sum(
    heatmap: &[f32],
    logs: HeatmapLogs<'_>,
    rendered: &[f64],
    exponent: &labels::GaussianExponent,
    ln_zq: f64,
    w: usize,
    (cols, rows): ((usize, usize), (usize, usize)),
) -> f64 {
    const L: usize = JS_LANES;
    let (ia, ib, ic, (mx, my)) = exponent.coefficients();
    let mut acc = [0.0f64; L];
    let (mut p, mut q, mut lp) = ([0.0f64; L], [0.0f64; L], [0.0f64; L]);
    let x_end = cols.1.min(w);
    for y in rows.0..rows.1 {
        let row = y * w;
        let dy = y as f64 - my;
        // The exponent's terms constant along the row.
        let (bdy, cdy2) = (ib * dy, ic * dy * dy);
        for x0 in (cols.0..x_end).step_by(L) {
            let n = (x_end - x0).min(L);
            let k = row + x0;
            p.fill(0.0);
            q.fill(0.0);
            lp.fill(0.0);
            for i in 0..n {
                p[i] = f64::from(heatmap[k + i]);
                q[i] = rendered[k + i];
            }
            match logs {
                HeatmapLogs::Logits { logits, ln_z } => {
                    for i in 0..n {
                        lp[i] = f64::from(logits[k + i]) - ln_z;
                    }
                }
                HeatmapLogs::Computed => {
                    for i in 0..L {
                        lp[i] = ln_lanewise(p[i].max(f64::MIN_POSITIVE));
                    }
                }
            }
            for i in 0..L {
                let dx = (x0 + i) as i32 as f64 - mx;
                let ln_q = ia * dx * dx + bdy * dx + cdy2 - ln_zq;
                let ln_m = ln_lanewise((0.5 * (p[i] + q[i])).max(f64::MIN_POSITIVE));
                acc[i] += p[i] * (lp[i] - ln_m) + q[i] * (ln_q - ln_m);
            }
        }
    }
    crate::edsnt::sum_lanes(&acc)
}

/// Natural logarithm of a positive normal `x` (≥ `f64::MIN_POSITIVE`, finite), within 1 ulp:
/// fdlibm's `__ieee754_log` (Sun Microsystems, 1993) made branch-free — the same reduction
/// `x = 2^k · z`, `z ∈ [√½, √2)` (done with integer arithmetic on the bits, as musl's `log`
/// does), `s = (z − 1)/(z + 1)` and the same degree-14 minimax polynomial `Lg1…Lg7`.
/// Hand-written because libm's `ln` is one scalar call per value and `wide`'s vector `ln` picks
/// its instructions when the crate is compiled (two SSE2 lanes in a baseline build); this
/// compiles to whatever the calling (multiversioned) function is built for. Other inputs give
/// garbage, not a panic: callers clamp.
#[inline(always)]
#[allow(clippy::excessive_precision)] // fdlibm's constants, kept digit for digit
fn ln_lanewise(x: f64) -> f64 {
    const LN2_HI: f64 = 6.931_471_803_691_238_164_90e-01;
    const LN2_LO: f64 = 1.908_214_929_270_587_700_02e-10;
    const LG1: f64 = 6.666_666_666_666_735_130e-01;
    const LG2: f64 = 3.999_999_999_940_941_908e-01;
    const LG3: f64 = 2.857_142_874_366_239_149e-01;
    const LG4: f64 = 2.222_219_843_214_978_396e-01;
    const LG5: f64 = 1.818_357_216_161_805_012e-01;
    const LG6: f64 = 1.531_383_769_920_937_332e-01;
    const LG7: f64 = 1.479_819_860_511_658_591e-01;
    /// The bits of √½: `x`'s bits minus these have, in their top 12 bits, the exponent `k`.
    const SQRT_HALF_BITS: u64 = 0x3fe6_a09e_667f_3bcd;
    let bits = x.to_bits();
    let t = bits.wrapping_sub(SQRT_HALF_BITS);
    let k = (t as i64 >> 52) as i32;
    let z = f64::from_bits(bits.wrapping_sub(t & (0xfff << 52)));
    let f = z - 1.0;
    let s = f / (2.0 + f);
    let kf = f64::from(k);
    let hfsq = 0.5 * f * f;
    let z2 = s * s;
    let w4 = z2 * z2;
    let t1 = w4 * (LG2 + w4 * (LG4 + w4 * LG6));
    let t2 = z2 * (LG1 + w4 * (LG3 + w4 * (LG5 + w4 * LG7)));
    let r = t2 + t1;
    kf * LN2_HI - ((hfsq - (s * (hfsq + r) + kf * LN2_LO)) - f)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::distances;
    use crate::transform::pixel_gaussian_to_normalized;

    /// The centre's covariance: C of the grid's Gaussian for the ellipse's kind, mapped by the
    /// transform's scales (a stretch: one per axis); Σ without an uncertainty.
    /// A probability output is normalised in f64 (a sum far below or above f32's reciprocal
    /// range still gives a heatmap summing to 1) and a clearly negative value is refused by
    /// name, rounding just below 0 clamped; before, negatives were clamped silently (logits
    /// declared as probabilities gave a wrong heatmap) and 1e-39 of mass gave NaN.
    #[test]
    fn probability_outputs_are_checked_and_normalised_in_f64() {
        let mut out = Vec::new();
        for scale in [1e-40f32, 1e-3, 1.0, 1e37] {
            let p: Vec<f32> = (0..100).map(|i| scale * (1 + i % 7) as f32).collect();
            normalise_probabilities(&p, &mut out).unwrap();
            let sum: f64 = out.iter().map(|&v| f64::from(v)).sum();
            assert!((sum - 1.0).abs() < 1e-5, "scale {scale}: sum {sum}");
            assert!(
                out.iter().all(|v| v.is_finite() && *v > 0.0),
                "scale {scale}"
            );
        }
        let mut rounding = vec![0.5f32, 0.5, -1e-7];
        normalise_probabilities(&rounding, &mut out).unwrap();
        assert_eq!(out[2], 0.0);
        rounding[2] = -1.0;
        let e = normalise_probabilities(&rounding, &mut out).unwrap_err();
        assert_eq!(e, EdsntError::NegativeProbability(-1.0));
        assert!(e.to_string().contains("is it logits?"), "{e}");
    }

    #[test]
    fn centre_covariance_is_c_of_its_kind_in_source_pixels() {
        let t = NetTransform::new((1920, 1200), (512, 320), ResizeMode::Stretch).unwrap();
        let net = Gaussian2::from_arrays([100.0, 80.0], [[400.0, 30.0], [30.0, 100.0]]).unwrap();
        let source = t.gaussian_to_source(&net).unwrap();
        let u = CentreUncertainty::new(0.2, 0.5, 1.0).unwrap();
        let (sx, sy) = (1920.0 / 512.0, 1200.0 / 320.0);
        for (truncated, k) in [(false, 0.2), (true, 0.5)] {
            let c = centre_covariance(Some(&u), &net, &source, truncated, &t);
            let grid = net.covariance * (k * k) + Matrix2::identity();
            let want = Matrix2::new(
                grid[(0, 0)] * sx * sx,
                grid[(0, 1)] * sx * sy,
                grid[(1, 0)] * sx * sy,
                grid[(1, 1)] * sy * sy,
            );
            assert!(
                (c - want).abs().max() < 1e-9 * want.abs().max(),
                "{c} vs {want}"
            );
        }
        assert_eq!(
            centre_covariance(None, &net, &source, true, &t),
            source.covariance
        );
        // A C that is no covariance (which `CentreUncertainty::new` refuses to build): Σ.
        let singular = CentreUncertainty {
            scale: 0.0,
            scale_truncated: 0.0,
            floor_px: 0.0,
            fitted_with: None,
        };
        assert_eq!(
            centre_covariance(Some(&singular), &net, &source, false, &t),
            source.covariance
        );
    }

    fn normalized(mean: [f64; 2], sigma: f64) -> Gaussian2 {
        let g = Gaussian2::from_arrays(mean, [[sigma * sigma, 0.0], [0.0, sigma * sigma]]).unwrap();
        pixel_gaussian_to_normalized(&g, 256, 160).unwrap()
    }

    #[test]
    fn border_test_uses_the_three_sigma_box() {
        assert!(!reaches_border(&normalized([128.0, 80.0], 10.0), 256, 160));
        // 3σ = 30 px: a mean 29 px from the left edge (x = −0.5) reaches it, 31 px does not.
        assert!(reaches_border(&normalized([28.5, 80.0], 10.0), 256, 160));
        assert!(!reaches_border(&normalized([30.6, 80.0], 10.0), 256, 160));
        assert!(reaches_border(&normalized([128.0, 150.0], 10.0), 256, 160));
    }

    /// The closed-form-log confidence equals `1 − JS/ln 2` from the generic ε-regularised
    /// divergence, for both ways of getting `ln p`.
    #[test]
    fn confidence_equals_the_generic_js() {
        // 64 wide: whole vectors; 63: every row ends in a padded partial vector.
        for w in [64usize, 63] {
            confidence_equals_the_generic_js_on(w, 40);
        }
    }

    /// The lane-wise logarithm is within 1 ulp of libm's over the whole normal range, densely
    /// around 1 (where `ln` → 0) and at the reduction's boundaries (powers of two, √½·2^k).
    #[test]
    fn ln_lanewise_matches_libm() {
        let ulps = |x: f64| {
            let (a, b) = (ln_lanewise(x), x.ln());
            if a == b {
                return 0.0;
            }
            let ulp = f64::from_bits(b.abs().to_bits() + 1) - b.abs();
            (a - b).abs() / ulp
        };
        let mut worst = 0.0f64;
        let mut x = f64::MIN_POSITIVE;
        while x < 1e308 {
            worst = worst.max(ulps(x));
            x *= 1.000_731;
        }
        for i in 0..200_000 {
            let x = 0.5 + 1.5 * (i as f64) / 200_000.0;
            worst = worst.max(ulps(x));
            worst = worst.max(ulps(1.0 + (i as f64 - 100_000.0) * 1e-12));
        }
        for k in -1020..1020 {
            for base in [1.0, std::f64::consts::FRAC_1_SQRT_2] {
                let x = base * 2f64.powi(k);
                for y in [
                    x,
                    f64::from_bits(x.to_bits() - 1),
                    f64::from_bits(x.to_bits() + 1),
                ] {
                    worst = worst.max(ulps(y));
                }
            }
        }
        assert!(worst <= 1.0, "worst {worst} ulp");
        assert_eq!(ln_lanewise(1.0), 0.0);
    }

    /// The dispatched (AVX-512 / AVX2 / SSE4.1) JS sum is bit for bit the plain per-pixel
    /// expression summed into the same eight lanes, so the confidence does not depend on the CPU.
    #[test]
    fn js_sum_is_bitwise_the_scalar_expression() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let (w, h) = (61usize, 7usize);
        // σ ≈ 0.8 px: far from the mean the rendering underflows to exactly 0.
        let g = Gaussian2::from_arrays([25.0, 3.0], [[0.64, 0.1], [0.1, 0.5]]).unwrap();
        let mut rendered = Vec::new();
        let ln_zq = labels::render_gaussian_into(&g, w, h, &mut rendered).unwrap();
        assert!(rendered.contains(&0.0));
        // Logits down to −120: their softmax underflows to exactly 0 in f32 (the zero-density
        // path).
        let logits: Vec<f32> = (0..w * h)
            .map(|k| {
                if k % 5 == 0 {
                    -120.0
                } else {
                    rng.random_range(-30.0..0.0)
                }
            })
            .collect();
        let mut p = Vec::new();
        let ln_z = Edsnt::softmax_into(&logits, &mut p).unwrap();
        assert!(p.contains(&0.0));
        let e = labels::GaussianExponent::new(&g);
        let (ia, ib, ic, (mx, my)) = e.coefficients();
        for logs in [
            HeatmapLogs::Logits {
                logits: &logits,
                ln_z,
            },
            HeatmapLogs::Computed,
        ] {
            let mut acc = [0.0f64; JS_LANES];
            for y in 0..h {
                let dy = y as f64 - my;
                for x in 0..w {
                    let k = y * w + x;
                    let (pk, qk) = (f64::from(p[k]), rendered[k]);
                    let lp = match logs {
                        HeatmapLogs::Logits { .. } => f64::from(logits[k]) - ln_z,
                        HeatmapLogs::Computed => ln_lanewise(pk.max(f64::MIN_POSITIVE)),
                    };
                    let dx = x as f64 - mx;
                    let ln_q = ia * dx * dx + (ib * dy) * dx + (ic * dy * dy) - ln_zq;
                    let ln_m = ln_lanewise((0.5 * (pk + qk)).max(f64::MIN_POSITIVE));
                    acc[x % JS_LANES] += pk * (lp - ln_m) + qk * (ln_q - ln_m);
                }
            }
            let sum8 =
                |a: [f64; 8]| ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7]));
            let got = js_sum(&p, logs, &rendered, &e, ln_zq, w, ((0, w), (0, h)));
            assert_eq!(got.to_bits(), sum8(acc).to_bits(), "{got} vs {}", sum8(acc));
        }
    }

    /// A NaN or infinite heatmap value gives confidence 0 on both paths (the branch-free loop
    /// must let it through, not clamp it away).
    #[test]
    fn non_finite_heatmap_gives_zero_confidence() {
        let (w, h) = (20usize, 12usize);
        let g = Gaussian2::from_arrays([9.0, 6.0], [[8.0, 1.0], [1.0, 5.0]]).unwrap();
        let q = labels::render_gaussian(&g, w, h).unwrap().to_f32();
        let logits: Vec<f32> = q.iter().map(|&v| v.max(1e-30).ln()).collect();
        let mut scratch = Vec::new();
        for bad in [f32::NAN, f32::INFINITY] {
            for at in [0, 7 * w + 9, w * h - 1] {
                let mut p = q.clone();
                p[at] = bad;
                let logs = HeatmapLogs::Logits {
                    logits: &logits,
                    ln_z: 0.0,
                };
                assert_eq!(
                    confidence(&p, logs, &g, w, h, &mut scratch),
                    0.0,
                    "{bad} at {at}"
                );
                assert_eq!(
                    confidence(&p, HeatmapLogs::Computed, &g, w, h, &mut scratch),
                    0.0,
                    "{bad} at {at}"
                );
            }
        }
    }

    /// A sharp Gaussian's tails reach 1e-300 and below (and f32 subnormals in the heatmap): the
    /// logarithm must stay finite there (an earlier vector `ln`, wide 0.7's, returned NaN below
    /// 1.2e-38, which made every confidence 0).
    #[test]
    fn confidence_survives_tiny_densities() {
        let (w, h) = (64usize, 40usize);
        let g = Gaussian2::from_arrays([20.0, 15.0], [[1.5, 0.2], [0.2, 1.0]]).unwrap();
        let q = labels::render_gaussian(&g, w, h).unwrap();
        assert!(q.data.iter().any(|&v| v > 0.0 && v < 1e-300));
        let p = q.to_f32();
        assert!(p.iter().any(|&v| v > 0.0 && v < 1e-38));
        let mut scratch = Vec::new();
        let c = confidence(&p, HeatmapLogs::Computed, &g, w, h, &mut scratch);
        assert!((c - 1.0).abs() < 1e-6, "{c}");
        let shifted = Gaussian2::from_arrays([21.0, 15.0], [[1.5, 0.2], [0.2, 1.0]]).unwrap();
        let pd: Vec<f64> = p.iter().map(|&v| f64::from(v)).collect();
        let qd = labels::render_gaussian(&shifted, w, h).unwrap();
        let want = 1.0 - distances::js_divergence(&pd, &qd.data).unwrap() / std::f64::consts::LN_2;
        let c = confidence(&p, HeatmapLogs::Computed, &shifted, w, h, &mut scratch);
        assert!((c - want).abs() < 1e-6, "{c} vs {want}");
    }

    fn confidence_equals_the_generic_js_on(w: usize, h: usize) {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let truth = Gaussian2::from_arrays([30.0, 18.0], [[60.0, 20.0], [20.0, 40.0]]).unwrap();
        let heat = labels::render_gaussian(&truth, w, h).unwrap();
        for noise in [0.0, 0.5, 3.0] {
            // Logits of a noisy Gaussian heatmap (the network's kind of output).
            let logits: Vec<f32> = heat
                .data
                .iter()
                .map(|&v| (v.ln() + noise * rng.random::<f64>()) as f32)
                .collect();
            let mut p = Vec::new();
            let ln_z = Edsnt::softmax_into(&logits, &mut p).unwrap();
            let fitted =
                Gaussian2::from_arrays([31.0, 17.5], [[55.0, 18.0], [18.0, 45.0]]).unwrap();
            let q = labels::render_gaussian(&fitted, w, h).unwrap();
            let js = distances::js_divergence(&p, &q.data).unwrap();
            let want = (1.0 - js / std::f64::consts::LN_2).clamp(0.0, 1.0);
            let mut scratch = Vec::new();
            let a = confidence(
                &p,
                HeatmapLogs::Logits {
                    logits: &logits,
                    ln_z,
                },
                &fitted,
                w,
                h,
                &mut scratch,
            );
            let b = confidence(&p, HeatmapLogs::Computed, &fitted, w, h, &mut scratch);
            assert!((a - want).abs() < 1e-7, "noise {noise}: {a} vs {want}");
            assert!((b - want).abs() < 1e-9, "noise {noise}: {b} vs {want}");
        }
        // The heatmap of the fitted Gaussian itself: confidence 1; a wrong size is 0.
        let q = labels::render_gaussian(&truth, w, h).unwrap().to_f32();
        let mut scratch = Vec::new();
        let c = confidence(&q, HeatmapLogs::Computed, &truth, w, h, &mut scratch);
        assert!((c - 1.0).abs() < 1e-6, "{c}");
        assert_eq!(
            confidence(&q[1..], HeatmapLogs::Computed, &truth, w, h, &mut scratch),
            0.0
        );
        let short = HeatmapLogs::Logits {
            logits: &[0.0; 3],
            ln_z: 0.0,
        };
        assert_eq!(confidence(&q, short, &truth, w, h, &mut scratch), 0.0);
    }

    /// The support box agrees with the whole-grid sum for a small target (box a fraction of
    /// the grid), one at the border and a tiny one; a mean far off the grid (whose rendered mass
    /// is not in the box) falls back to the whole grid; a NaN outside the box still gives 0.
    /// Not to
    /// 1e-15: outside the box the whole-grid loop computes `p·(ln p_exact − ln(p_f32/2))`,
    /// which differs from `p·ln 2` by the f32 rounding of `p` (≤ 6e-8 relative) — the box's
    /// closed form is the consistent one. Both are within the ~1e-7 of the generic JS.
    #[test]
    fn support_box_agrees_with_the_whole_grid() {
        let (w, h) = (256usize, 160usize);
        for (mean, cov) in [
            ([100.3, 60.7], [[9.0, 2.0], [2.0, 4.0]]),
            ([2.0, 150.0], [[30.0, -5.0], [-5.0, 12.0]]),
            ([128.0, 80.0], [[0.3, 0.0], [0.0, 0.2]]),
        ] {
            let g = Gaussian2::from_arrays(mean, cov).unwrap();
            // A heatmap near but not equal to g, with mass everywhere (softmax of a noisy bowl).
            let logits: Vec<f32> = (0..w * h)
                .map(|k| {
                    let (x, y) = ((k % w) as f64, (k / w) as f64);
                    let d = ((x - mean[0] - 1.0).powi(2) + (y - mean[1]).powi(2)).sqrt();
                    (-0.3 * d + 0.01 * ((k * 7919) % 13) as f64) as f32
                })
                .collect();
            let mut p = Vec::new();
            let ln_z = Edsnt::softmax_into(&logits, &mut p).unwrap();
            let logs = HeatmapLogs::Logits {
                logits: &logits,
                ln_z,
            };
            let mut rendered = Vec::new();
            let got = confidence(&p, logs, &g, w, h, &mut rendered);
            let ln_zq = labels::render_gaussian_into(&g, w, h, &mut rendered).unwrap();
            let e = labels::GaussianExponent::new(&g);
            let js = js_sum(&p, logs, &rendered, &e, ln_zq, w, ((0, w), (0, h)));
            let want = (1.0 - 0.5 * js / std::f64::consts::LN_2).clamp(0.0, 1.0);
            // |Σ p·(ln p_exact − ln p_f32)| ≤ 2^-24 → ≤ ½·6e-8/ln 2 = 4.3e-8 in the confidence.
            assert!((got - want).abs() < 5e-8, "{mean:?}: {got} vs {want}");
            assert!(got > 0.05 && got < 0.99, "{mean:?}: {got}");
            let ((x0, x1), (y0, y1)) = support_box(&g, w, h);
            assert!(
                (x1 - x0) * (y1 - y0) < w * h / 4,
                "{mean:?}: box {x0}..{x1} × {y0}..{y1}"
            );
            assert_eq!(x0 % JS_LANES, 0);
        }
        // Rendered mass outside the box: a mean 12 σ off the grid (the box is empty). The
        // fallback makes it the whole-grid sum, bit for bit.
        for (mean, cov) in [([-50.0, 80.0], [[16.0, 0.0], [0.0, 16.0]])] {
            let g = Gaussian2::from_arrays(mean, cov).unwrap();
            let p = vec![1.0 / (w * h) as f32; w * h];
            let logs = HeatmapLogs::Computed;
            let mut rendered = Vec::new();
            let Ok(ln_zq) = labels::render_gaussian_into(&g, w, h, &mut rendered) else {
                continue;
            };
            let (cols, rows) = support_box(&g, w, h);
            assert!(mass_outside(&rendered, w, h, cols, rows) > Q_OUTSIDE_MAX);
            let got = confidence(&p, logs, &g, w, h, &mut rendered);
            let e = labels::GaussianExponent::new(&g);
            let js = js_sum(&p, logs, &rendered, &e, ln_zq, w, ((0, w), (0, h)));
            let want = (1.0 - 0.5 * js / std::f64::consts::LN_2).clamp(0.0, 1.0);
            assert_eq!(got.to_bits(), want.to_bits(), "{mean:?}: {got} vs {want}");
        }

        // The outside mass is the whole grid's minus the box's.
        let p: Vec<f32> = (0..w * h).map(|k| (k % 97) as f32).collect();
        let total: f64 = p.iter().map(|&v| f64::from(v)).sum();
        let inside: f64 = (20..50)
            .flat_map(|y| (16..70).map(move |x| y * w + x))
            .map(|k| f64::from(p[k]))
            .sum();
        assert_eq!(mass_outside(&p, w, h, (16, 70), (20, 50)), total - inside);
        assert_eq!(mass_outside(&p, w, h, (0, w), (0, h)), 0.0);
        // A NaN outside the box still makes the confidence 0.
        let g = Gaussian2::from_arrays([50.0, 50.0], [[4.0, 0.0], [0.0, 4.0]]).unwrap();
        let mut p = vec![1.0 / (w * h) as f32; w * h];
        p[w * h - 1] = f32::NAN;
        let mut scratch = Vec::new();
        assert_eq!(
            confidence(&p, HeatmapLogs::Computed, &g, w, h, &mut scratch),
            0.0
        );
    }
}
