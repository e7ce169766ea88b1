//! ONNX model loading and inference (ONNX Runtime through the `ort` crate, loaded dynamically).
//!
//! # The model contract
//!
//! The training package exports ONNX opset 17 (IR ≤ 10) models with one input (`image`,
//! float32 `[1, C, H, W]`) and one output (`logits`, float32 `[1, 1, H, W]`), described by
//! `metadata_props` ([`ModelSpec::from_metadata`] lists the keys). [`Model::load`] reads and
//! validates that metadata and checks it against the graph: a missing key, an unknown value or a
//! contradiction (input size, channel count, names) is refused with an [`InferenceError`] that
//! names the key.
//!
//! # Finding ONNX Runtime
//!
//! The library (`libonnxruntime.so*`, ONNX Runtime ≥ 1.17; the project pins the Python wheel
//! `onnxruntime==1.31.1`) is found without configuration, in this order
//! ([`locate_onnxruntime`]):
//! 1. `ORT_DYLIB_PATH` (a file);
//! 2. `site-packages/onnxruntime/capi/libonnxruntime.so*` in the virtual environment
//!    `$GAUSSLOC_VENV`, then `<repo>/.venv` (the source tree this crate was built from, and the
//!    current directory), then `<exe dir>/../../.venv` (for `target/<profile>/gaussloc`);
//! 3. the system loader (`libonnxruntime.so` on `LD_LIBRARY_PATH` / ld.so.cache).
//!
//! Failing all, the error names every place it looked. ONNX Runtime is initialised once per
//! process (it allows one environment); the first library found is used for all models.
//!
//! # Determinism
//!
//! Sessions are created with all graph optimisations (`ORT_ENABLE_ALL`, which on CPU includes
//! the NCHWc layout transformation), deterministic compute on, sequential execution (one
//! inter-op thread) and `threads` intra-op threads (0 = ONNX Runtime's default, one per core).
//! ONNX Runtime has no switch for single-threaded reductions; what was measured instead:
//! with the training package's tiny MA-Net, ONNX Runtime 1.31.1's logits differ by up to
//! 4·10⁻⁷ between 1, 2 and 4 threads at optimisation levels ≤ "extended", and are bit-identical
//! at "all" (the level used here). `tests/inference.rs` checks 1 vs 2 vs default threads bit
//! for bit on the test model, and on any model given in `GAUSSLOC_TINY_MODEL`.
//!
//! That holds on one kind of CPU. ONNX Runtime picks its kernels (MLAS's GEMMs, the NCHWc
//! block size) from the instruction set found at run time, so the logits of one model and
//! image may differ in their last bits between, say, an AVX2 and an AVX-512 machine, and so
//! then may a replay's output; everything after the network (E-DSNT, the calibration, the
//! estimator, the recording) is the same on any x86-64 or ARM CPU. A replay is reproducible
//! byte for byte on machines of one instruction set (docs/NODE.md, "Offline replay").

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::OnceLock;

use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::{TensorElementType, TensorRef, ValueType};

use crate::calibration::{self, CentreUncertainty, EllipseCalibration};
use crate::transform::ResizeMode;

/// The default location of the bundled model, relative to the repository (or working directory).
pub const DEFAULT_MODEL_PATH: &str = "models/gaussloc.onnx";

/// The metadata format version this crate reads.
pub const FORMAT_VERSION: &str = "1";

/// Largest accepted network input side, px.
pub const MAX_NET_SIDE: u32 = 16384;

/// Errors of loading a model and running it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InferenceError {
    /// The model file does not exist.
    #[error(
        "model file {} not found (set the `model_path` parameter or --model; the bundled model is {DEFAULT_MODEL_PATH})",
        .0.display()
    )]
    ModelNotFound(PathBuf),
    /// The model path names something that is no file (a folder).
    #[error("model path {} is not a file (a folder?): give the .onnx file", .0.display())]
    ModelNotAFile(PathBuf),
    /// No ONNX Runtime library was found.
    #[error(
        "ONNX Runtime library not found; looked in: {}; set ORT_DYLIB_PATH to libonnxruntime.so, or install the wheel (onnxruntime==1.31.1) into <repo>/.venv (scripts/setup_python.sh) [{detail}]",
        searched.join(", ")
    )]
    RuntimeNotFound {
        /// Every place looked at.
        searched: Vec<String>,
        /// The system loader's error.
        detail: String,
    },
    /// The ONNX Runtime library was found but could not be loaded or initialised.
    #[error("cannot initialise ONNX Runtime from {}: {detail}", path.display())]
    RuntimeLoad {
        /// The library.
        path: PathBuf,
        /// Why.
        detail: String,
    },
    /// An execution provider name that does not exist.
    #[error("unknown execution provider {0:?} (expected \"cpu\", \"cuda\" or \"tensorrt\")")]
    UnknownProvider(String),
    /// An execution provider this build does not include.
    #[error("execution provider {0:?} is not compiled in (rebuild with `--features {0}`)")]
    ProviderNotCompiled(&'static str),
    /// ONNX Runtime refused the model or the session options.
    #[error("{}: ONNX Runtime: {detail}", path.display())]
    Session {
        /// The model.
        path: PathBuf,
        /// ONNX Runtime's message.
        detail: String,
    },
    /// A required `metadata_props` key is absent.
    #[error("model metadata key {key:?} is missing (not a gaussloc export?)")]
    MissingMetadata {
        /// The key.
        key: &'static str,
    },
    /// A metadata value is not understood.
    #[error("model metadata key {key:?} has invalid value {value:?}: {reason}")]
    InvalidMetadata {
        /// The key.
        key: &'static str,
        /// Its value.
        value: String,
        /// What is wrong.
        reason: String,
    },
    /// The metadata contradicts the graph.
    #[error("model metadata key {key:?} = {metadata:?} contradicts the graph ({graph})")]
    GraphMismatch {
        /// The key.
        key: &'static str,
        /// Its value.
        metadata: String,
        /// What the graph says.
        graph: String,
    },
    /// [`Model::run`] was given an input of the wrong length.
    #[error("input tensor has {got} values, the model expects {expected}")]
    InputLength {
        /// `C·H·W`.
        expected: usize,
        /// Given.
        got: usize,
    },
    /// Running the model failed, or its output is not what the metadata says.
    #[error("inference failed: {0}")]
    Run(String),
    /// The TensorRT engine cache folder cannot be created.
    #[error("TensorRT engine cache {}: {detail} (the `tensorrt.engine_cache_path` parameter)", path.display())]
    EngineCache {
        /// The folder.
        path: PathBuf,
        /// Why.
        detail: String,
    },
    /// More intra-op threads than [`MAX_THREADS`] (ONNX Runtime takes an `int`: a larger
    /// count would wrap to a negative one).
    #[error("{0} threads asked for; at most {MAX_THREADS}")]
    TooManyThreads(usize),
}

/// The most intra-op threads a session is given (the node's `threads` parameter's range).
pub const MAX_THREADS: usize = 1024;

/// Where the network runs.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum ExecutionProvider {
    /// ONNX Runtime's CPU provider (always available).
    #[default]
    Cpu,
    /// CUDA (cargo feature `cuda`, and an ONNX Runtime built with it).
    Cuda,
    /// TensorRT (cargo feature `tensorrt`, and an ONNX Runtime built with it).
    #[serde(rename = "tensorrt")]
    TensorRt,
}

impl FromStr for ExecutionProvider {
    type Err = InferenceError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "cpu" => Ok(Self::Cpu),
            "cuda" => Ok(Self::Cuda),
            "tensorrt" | "trt" => Ok(Self::TensorRt),
            _ => Err(InferenceError::UnknownProvider(s.to_string())),
        }
    }
}

impl std::fmt::Display for ExecutionProvider {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Cpu => "cpu",
            Self::Cuda => "cuda",
            Self::TensorRt => "tensorrt",
        })
    }
}

/// Session options.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct InferenceOptions {
    /// Intra-op threads; 0 = ONNX Runtime's default.
    pub threads: usize,
    /// Execution provider.
    pub execution_provider: ExecutionProvider,
    /// The TensorRT provider's options (used only with [`ExecutionProvider::TensorRt`]).
    pub tensorrt: TensorRtOptions,
}

/// Options of the TensorRT execution provider.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct TensorRtOptions {
    /// Half-precision kernels where TensorRT finds them faster (`trt_fp16_enable`).
    pub fp16: bool,
    /// A folder for TensorRT's engine and timing caches (`trt_engine_cache_path`,
    /// `trt_timing_cache_path`; created if missing; a relative path is taken from the working
    /// directory). TensorRT builds an engine for the model at every start otherwise, which
    /// takes minutes on an embedded GPU; with a cache, only the first start does. `None`: no
    /// cache.
    pub engine_cache: Option<PathBuf>,
}

/// Where a model's TensorRT engines are cached ([`TensorRtOptions::prepare_engine_cache`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EngineCache {
    /// The folder, absolute.
    pub dir: String,
    /// The engines' file-name prefix (`trt_engine_cache_prefix`): the model file's CRC-32
    /// and length. ONNX Runtime's own cache key covers the graph's names and shapes and the
    /// library versions, not the weights, so a retrained model of the same layout would load
    /// the engine of the one before it.
    pub prefix: String,
}

impl TensorRtOptions {
    /// Creates the engine cache folder (if any) and names `model`'s engines in it. Done
    /// before the session is built, so that a cache path that cannot be a folder is named
    /// instead of failing inside the provider.
    pub fn prepare_engine_cache(
        &self,
        model: &Path,
    ) -> Result<Option<EngineCache>, InferenceError> {
        let Some(dir) = &self.engine_cache else {
            return Ok(None);
        };
        let bad = |detail: String| InferenceError::EngineCache {
            path: dir.clone(),
            detail,
        };
        std::fs::create_dir_all(dir).map_err(|e| bad(e.to_string()))?;
        let absolute = std::path::absolute(dir).map_err(|e| bad(e.to_string()))?;
        let dir = (absolute.to_str())
            .ok_or_else(|| bad("the path is not UTF-8".into()))?
            .to_string();
        let bytes = std::fs::read(model).map_err(|e| InferenceError::Session {
            path: model.to_path_buf(),
            detail: format!("reading it for its TensorRT cache key: {e}"),
        })?;
        let prefix = format!("gaussloc_{:08x}_{}", crc32fast::hash(&bytes), bytes.len());
        Ok(Some(EngineCache { dir, prefix }))
    }
}

/// The colour model the network expects.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ColorMode {
    /// One channel, luma `0.299 R + 0.587 G + 0.114 B` of colour images.
    Gray,
    /// Three channels R, G, B (planar).
    Rgb,
}

/// What the network's output is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum OutputKind {
    /// Logits; the heatmap is their flat softmax.
    Logits,
    /// Already a heatmap (non-negative; normalised by its sum).
    Probabilities,
}

/// The pre-processing and I/O description of a model, from its `metadata_props`.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelSpec {
    /// Graph input name.
    pub input_name: String,
    /// Graph output name.
    pub output_name: String,
    /// Network input width, px.
    pub width: u32,
    /// Network input height, px.
    pub height: u32,
    /// Gray or RGB.
    pub color: ColorMode,
    /// `x = (p · pixel_scale − mean[c]) / std[c]`, `p` in 8-bit units.
    pub pixel_scale: f32,
    /// Per-channel means (one per channel).
    pub mean: Vec<f32>,
    /// Per-channel standard deviations (one per channel, > 0).
    pub std: Vec<f32>,
    /// How images are fitted into the input.
    pub resize: ResizeMode,
    /// Logits or probabilities.
    pub output: OutputKind,
    /// The shape-bias correction fitted for this model (optional key
    /// `gaussloc.ellipse_calibration`, [`crate::calibration`]); `None`: the model has none.
    pub ellipse_calibration: Option<EllipseCalibration>,
    /// The covariance of the centre's error fitted for this model (optional key
    /// `gaussloc.centre_uncertainty`, [`crate::calibration::CentreUncertainty`]); `None`: the
    /// model has none.
    pub centre_uncertainty: Option<CentreUncertainty>,
    /// All `metadata_props` (including the informational keys).
    pub metadata: BTreeMap<String, String>,
}

impl ModelSpec {
    /// Number of input channels (1 or 3).
    pub fn channels(&self) -> usize {
        match self.color {
            ColorMode::Gray => 1,
            ColorMode::Rgb => 3,
        }
    }

    /// Length of the input tensor, `C·H·W`.
    pub fn input_len(&self) -> usize {
        self.channels() * self.width as usize * self.height as usize
    }

    /// Length of the output heatmap, `H·W`.
    pub fn output_len(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Reads and checks the metadata. Required keys: `gaussloc.format_version` (= "1"),
    /// `gaussloc.input_name`, `gaussloc.output_name`, `gaussloc.input_width`,
    /// `gaussloc.input_height`, `gaussloc.input_channels` ("1" | "3"), `gaussloc.color`
    /// ("gray" | "rgb", consistent with the channels), `gaussloc.layout` (= "NCHW"),
    /// `gaussloc.pixel_scale` (> 0), `gaussloc.mean`, `gaussloc.std` (comma-separated, one per
    /// channel, std > 0), `gaussloc.resize` ("letterbox" | "stretch"), `gaussloc.output`
    /// ("logits" | "probabilities"). Optional: `gaussloc.ellipse_calibration` and
    /// `gaussloc.centre_uncertainty` ([`crate::calibration`]; present but unreadable is an
    /// error, as for the others). Other
    /// keys are kept in [`ModelSpec::metadata`].
    ///
    /// ```
    /// # use std::collections::BTreeMap;
    /// # use gaussloc::inference::{InferenceError, ModelSpec};
    /// let meta = BTreeMap::from([("gaussloc.format_version".to_string(), "1".to_string())]);
    /// let err = ModelSpec::from_metadata(&meta).unwrap_err();
    /// assert_eq!(err, InferenceError::MissingMetadata { key: "gaussloc.input_name" });
    /// ```
    pub fn from_metadata(meta: &BTreeMap<String, String>) -> Result<Self, InferenceError> {
        let get = |key: &'static str| -> Result<&str, InferenceError> {
            meta.get(key)
                .map(|v| v.trim())
                .ok_or(InferenceError::MissingMetadata { key })
        };
        let invalid =
            |key: &'static str, value: &str, reason: &str| InferenceError::InvalidMetadata {
                key,
                value: value.to_string(),
                reason: reason.to_string(),
            };
        let version = get("gaussloc.format_version")?;
        if version != FORMAT_VERSION {
            return Err(invalid(
                "gaussloc.format_version",
                version,
                "this build reads format version 1",
            ));
        }
        let input_name = get("gaussloc.input_name")?.to_string();
        let output_name = get("gaussloc.output_name")?.to_string();
        let side = |key: &'static str| -> Result<u32, InferenceError> {
            let v = get(key)?;
            match v.parse::<u32>() {
                Ok(n) if n > 0 && n <= MAX_NET_SIDE => Ok(n),
                _ => Err(invalid(
                    key,
                    v,
                    "expected a whole number of pixels in 1..=16384",
                )),
            }
        };
        let width = side("gaussloc.input_width")?;
        let height = side("gaussloc.input_height")?;
        let channels_s = get("gaussloc.input_channels")?;
        let channels = match channels_s {
            "1" => 1,
            "3" => 3,
            v => {
                return Err(invalid(
                    "gaussloc.input_channels",
                    v,
                    "expected \"1\" or \"3\"",
                ));
            }
        };
        let color_s = get("gaussloc.color")?;
        let color = match color_s.to_ascii_lowercase().as_str() {
            "gray" | "grey" | "mono" => ColorMode::Gray,
            "rgb" => ColorMode::Rgb,
            _ => {
                return Err(invalid(
                    "gaussloc.color",
                    color_s,
                    "expected \"gray\" or \"rgb\"",
                ));
            }
        };
        let expected_channels = if color == ColorMode::Gray { 1 } else { 3 };
        if channels != expected_channels {
            return Err(invalid(
                "gaussloc.color",
                color_s,
                &format!("contradicts gaussloc.input_channels = {channels}"),
            ));
        }
        let layout = get("gaussloc.layout")?;
        if layout != "NCHW" {
            return Err(invalid(
                "gaussloc.layout",
                layout,
                "only \"NCHW\" is supported",
            ));
        }
        let scale_s = get("gaussloc.pixel_scale")?;
        let pixel_scale = match scale_s.parse::<f32>() {
            Ok(s) if s.is_finite() && s > 0.0 => s,
            _ => {
                return Err(invalid(
                    "gaussloc.pixel_scale",
                    scale_s,
                    "expected a positive number",
                ));
            }
        };
        let list = |key: &'static str, positive: bool| -> Result<Vec<f32>, InferenceError> {
            let v = get(key)?;
            let values: Result<Vec<f32>, _> =
                v.split(',').map(|s| s.trim().parse::<f32>()).collect();
            let values = values.map_err(|_| invalid(key, v, "expected comma-separated numbers"))?;
            if values.len() != channels {
                return Err(invalid(
                    key,
                    v,
                    &format!("expected {channels} value(s), one per channel"),
                ));
            }
            if values
                .iter()
                .any(|x| !x.is_finite() || (positive && *x <= 0.0))
            {
                return Err(invalid(
                    key,
                    v,
                    if positive {
                        "values must be finite and > 0"
                    } else {
                        "values must be finite"
                    },
                ));
            }
            Ok(values)
        };
        let mean = list("gaussloc.mean", false)?;
        let std = list("gaussloc.std", true)?;
        let resize_s = get("gaussloc.resize")?;
        let resize = match resize_s {
            "letterbox" => ResizeMode::Letterbox,
            "stretch" => ResizeMode::Stretch,
            v => {
                return Err(invalid(
                    "gaussloc.resize",
                    v,
                    "expected \"letterbox\" or \"stretch\"",
                ));
            }
        };
        let output_s = get("gaussloc.output")?;
        let output = match output_s {
            "logits" => OutputKind::Logits,
            "probabilities" => OutputKind::Probabilities,
            v => {
                return Err(invalid(
                    "gaussloc.output",
                    v,
                    "expected \"logits\" or \"probabilities\"",
                ));
            }
        };
        let ellipse_calibration = match meta.get(calibration::METADATA_KEY) {
            None => None,
            Some(v) => Some(
                EllipseCalibration::from_json(v)
                    .map_err(|e| invalid(calibration::METADATA_KEY, v, &e.to_string()))?,
            ),
        };
        let centre_uncertainty = match meta.get(calibration::CENTRE_METADATA_KEY) {
            None => None,
            Some(v) => {
                let u = CentreUncertainty::from_json(v)
                    .map_err(|e| invalid(calibration::CENTRE_METADATA_KEY, v, &e.to_string()))?;
                // C scales the published Σ: fitted on other ellipses than the model publishes,
                // it would be another model's uncertainty.
                if u.fitted_with != ellipse_calibration {
                    return Err(invalid(
                        calibration::CENTRE_METADATA_KEY,
                        v,
                        &format!(
                            "fitted on ellipses of another calibration ({:?}) than the model's \
                             gaussloc.ellipse_calibration ({:?}): refit both with gaussloc calibrate",
                            u.fitted_with, ellipse_calibration
                        ),
                    ));
                }
                Some(u)
            }
        };
        Ok(Self {
            input_name,
            output_name,
            width,
            height,
            color,
            pixel_scale,
            mean,
            std,
            resize,
            output,
            ellipse_calibration,
            centre_uncertainty,
            metadata: meta.clone(),
        })
    }

    /// Checks the spec against the graph's single input and output (name, float32, shape
    /// `[1, C, H, W]` / `[1, 1, H, W]`; dynamic dimensions accepted).
    fn check_graph(
        &self,
        inputs: &[(String, Option<Vec<i64>>)],
        outputs: &[(String, Option<Vec<i64>>)],
    ) -> Result<(), InferenceError> {
        let names = |v: &[(String, Option<Vec<i64>>)]| {
            v.iter()
                .map(|(n, _)| n.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        };
        let mismatch = |key: &'static str, metadata: String, graph: String| {
            Err(InferenceError::GraphMismatch {
                key,
                metadata,
                graph,
            })
        };
        let Some((_, in_shape)) = inputs.iter().find(|(n, _)| *n == self.input_name) else {
            return mismatch(
                "gaussloc.input_name",
                self.input_name.clone(),
                format!("graph inputs: [{}]", names(inputs)),
            );
        };
        if inputs.len() != 1 {
            return mismatch(
                "gaussloc.input_name",
                self.input_name.clone(),
                format!("the graph has {} inputs: [{}]", inputs.len(), names(inputs)),
            );
        }
        let Some((_, out_shape)) = outputs.iter().find(|(n, _)| *n == self.output_name) else {
            return mismatch(
                "gaussloc.output_name",
                self.output_name.clone(),
                format!("graph outputs: [{}]", names(outputs)),
            );
        };
        let Some(in_shape) = in_shape else {
            return mismatch(
                "gaussloc.input_name",
                self.input_name.clone(),
                "the input is not a float32 tensor".into(),
            );
        };
        let Some(out_shape) = out_shape else {
            return mismatch(
                "gaussloc.output_name",
                self.output_name.clone(),
                "the output is not a float32 tensor".into(),
            );
        };
        let ok = |dim: i64, want: i64| dim < 0 || dim == want;
        let fmt = |s: &[i64]| format!("{s:?}");
        if in_shape.len() != 4 || !ok(in_shape[0], 1) {
            return mismatch(
                "gaussloc.layout",
                "NCHW".into(),
                format!("input shape {}", fmt(in_shape)),
            );
        }
        if !ok(in_shape[1], self.channels() as i64) {
            return mismatch(
                "gaussloc.input_channels",
                self.channels().to_string(),
                format!("input shape {}", fmt(in_shape)),
            );
        }
        if !ok(in_shape[2], self.height.into()) {
            return mismatch(
                "gaussloc.input_height",
                self.height.to_string(),
                format!("input shape {}", fmt(in_shape)),
            );
        }
        if !ok(in_shape[3], self.width.into()) {
            return mismatch(
                "gaussloc.input_width",
                self.width.to_string(),
                format!("input shape {}", fmt(in_shape)),
            );
        }
        let out_ok = out_shape.len() == 4
            && ok(out_shape[0], 1)
            && ok(out_shape[1], 1)
            && ok(out_shape[2], self.height.into())
            && ok(out_shape[3], self.width.into());
        if !out_ok {
            return mismatch(
                "gaussloc.output_name",
                self.output_name.clone(),
                format!(
                    "output shape {}, expected [1, 1, {}, {}]",
                    fmt(out_shape),
                    self.height,
                    self.width
                ),
            );
        }
        Ok(())
    }
}

/// Resolves a model path: as given if it exists (or is absolute), else relative to the
/// repository this binary was built from, else relative to `<exe dir>/../..` (the repository of
/// `target/<profile>/gaussloc`). Returns the path as given when none exists, for the error.
pub fn resolve_model_path(path: impl AsRef<Path>) -> PathBuf {
    let p = path.as_ref();
    if p.is_absolute() || p.exists() {
        return p.to_path_buf();
    }
    let mut candidates = vec![Path::new(env!("CARGO_MANIFEST_DIR")).join(p)];
    if let Ok(exe) = std::env::current_exe()
        && let Some(dir) = exe.parent()
    {
        candidates.push(dir.join("../..").join(p));
    }
    candidates
        .into_iter()
        .find(|c| c.exists())
        .unwrap_or_else(|| p.to_path_buf())
}

/// A loaded model: an ONNX Runtime session and its [`ModelSpec`].
pub struct Model {
    session: Session,
    spec: ModelSpec,
    path: PathBuf,
    options: InferenceOptions,
}

impl std::fmt::Debug for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Model")
            .field("path", &self.path)
            .field("spec", &self.spec)
            .field("options", &self.options)
            .finish_non_exhaustive()
    }
}

struct Runtime {
    env: ort::environment::Environment,
    library: PathBuf,
}

static RUNTIME: OnceLock<Result<Runtime, InferenceError>> = OnceLock::new();

/// The virtual environments searched for ONNX Runtime, in order.
fn venv_candidates() -> Vec<PathBuf> {
    let mut v = Vec::new();
    if let Some(p) = std::env::var_os("GAUSSLOC_VENV").filter(|p| !p.is_empty()) {
        v.push(PathBuf::from(p));
    }
    v.push(Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv"));
    if let Ok(cwd) = std::env::current_dir() {
        v.push(cwd.join(".venv"));
    }
    if let Ok(exe) = std::env::current_exe()
        && let Some(dir) = exe.parent()
    {
        v.push(dir.join("../../.venv"));
        // Test and bench binaries live one level deeper, in target/<profile>/deps.
        v.push(dir.join("../../../.venv"));
    }
    v
}

/// `libonnxruntime.so*` files in a venv's `lib/python3*/site-packages/onnxruntime/capi`.
fn find_in_venv(venv: &Path) -> Option<PathBuf> {
    let lib = venv.join("lib");
    let mut pythons: Vec<PathBuf> = std::fs::read_dir(&lib)
        .ok()?
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("python3"))
        })
        .collect();
    pythons.sort();
    for py in pythons {
        let capi = py.join("site-packages/onnxruntime/capi");
        let Ok(entries) = std::fs::read_dir(&capi) else {
            continue;
        };
        let mut libs: Vec<PathBuf> = entries
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .filter(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("libonnxruntime.so"))
            })
            .collect();
        // The versioned name (libonnxruntime.so.1.31.1) sorts last; prefer it.
        libs.sort();
        if let Some(l) = libs.pop() {
            return Some(l);
        }
    }
    None
}

/// Finds the ONNX Runtime shared library (see the module documentation for the order).
/// Returns the path, or `Ok(None)` when only the system loader is left to try, with the list of
/// places searched.
pub fn locate_onnxruntime() -> (Option<PathBuf>, Vec<String>) {
    let mut searched = Vec::new();
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()) {
        return (Some(PathBuf::from(p)), vec!["ORT_DYLIB_PATH".into()]);
    }
    searched.push("ORT_DYLIB_PATH (unset)".to_string());
    for venv in venv_candidates() {
        searched.push(format!(
            "{}/lib/python3*/site-packages/onnxruntime/capi",
            venv.display()
        ));
        if let Some(lib) = find_in_venv(&venv) {
            return (Some(lib), searched);
        }
    }
    searched.push("the system loader (libonnxruntime.so)".to_string());
    (None, searched)
}

fn init_runtime() -> Result<Runtime, InferenceError> {
    let (found, searched) = locate_onnxruntime();
    let (path, system) = match found {
        Some(p) => (p, false),
        None => (PathBuf::from("libonnxruntime.so"), true),
    };
    let builder = ort::init_from(&path).map_err(|e| {
        if system {
            InferenceError::RuntimeNotFound {
                searched: searched.clone(),
                detail: e.to_string(),
            }
        } else {
            InferenceError::RuntimeLoad {
                path: path.clone(),
                detail: e.to_string(),
            }
        }
    })?;
    let env = builder
        .with_name("gaussloc")
        .with_telemetry(false)
        .build()
        .map_err(|e| InferenceError::RuntimeLoad {
            path: path.clone(),
            detail: e.to_string(),
        })?;
    tracing::debug!(library = %path.display(), "ONNX Runtime initialised");
    Ok(Runtime { env, library: path })
}

fn runtime() -> Result<&'static Runtime, InferenceError> {
    RUNTIME
        .get_or_init(init_runtime)
        .as_ref()
        .map_err(Clone::clone)
}

/// The ONNX Runtime library in use (initialising ONNX Runtime if needed).
pub fn onnxruntime_library() -> Result<PathBuf, InferenceError> {
    runtime().map(|r| r.library.clone())
}

fn tensor_shape(t: &ValueType) -> Option<Vec<i64>> {
    match t {
        ValueType::Tensor { ty, shape, .. } if *ty == TensorElementType::Float32 => {
            Some(shape.to_vec())
        }
        _ => None,
    }
}

impl Model {
    /// Loads and validates a model (see the module documentation).
    pub fn load(
        path: impl AsRef<Path>,
        options: &InferenceOptions,
    ) -> Result<Self, InferenceError> {
        let path = path.as_ref().to_path_buf();
        if !path.is_file() {
            return Err(if path.exists() {
                InferenceError::ModelNotAFile(path)
            } else {
                InferenceError::ModelNotFound(path)
            });
        }
        // Refuse unsupported providers (and thread counts) before touching ONNX Runtime.
        if options.threads > MAX_THREADS {
            return Err(InferenceError::TooManyThreads(options.threads));
        }
        let providers = providers(options.execution_provider, &options.tensorrt, &path)?;
        let rt = runtime()?;
        let session_err = |detail: String| InferenceError::Session {
            path: path.clone(),
            detail,
        };
        let mut builder = Session::builder(&rt.env).map_err(|e| session_err(e.to_string()))?;
        builder = builder
            .with_optimization_level(GraphOptimizationLevel::All)
            .map_err(|e| session_err(e.to_string()))?
            .with_deterministic_compute(true)
            .map_err(|e| session_err(e.to_string()))?
            .with_inter_threads(1)
            .map_err(|e| session_err(e.to_string()))?
            .with_parallel_execution(false)
            .map_err(|e| session_err(e.to_string()))?;
        if options.threads > 0 {
            builder = builder
                .with_intra_threads(options.threads)
                .map_err(|e| session_err(e.to_string()))?;
        }
        if !providers.is_empty() {
            builder = builder
                .with_execution_providers(providers)
                .map_err(|e| session_err(e.to_string()))?;
        }
        let session = builder
            .commit_from_file(&path)
            .map_err(|e| session_err(e.to_string()))?;
        let meta = session.metadata().map_err(|e| session_err(e.to_string()))?;
        let keys = meta.custom_keys().map_err(|e| session_err(e.to_string()))?;
        let mut map = BTreeMap::new();
        for k in keys {
            if let Some(v) = meta.custom(&k) {
                map.insert(k, v);
            }
        }
        drop(meta);
        let spec = ModelSpec::from_metadata(&map)?;
        let ios = |v: &[ort::value::Outlet]| {
            v.iter()
                .map(|o| (o.name().to_string(), tensor_shape(o.dtype())))
                .collect::<Vec<_>>()
        };
        let outputs = ios(session.outputs());
        spec.check_graph(&ios(session.inputs()), &outputs)?;
        // Output dims left dynamic pass that check whatever the graph makes of them (a heatmap
        // at a quarter of the input, or transposed): one run on a blank input tells, so that
        // such a model is refused here, by name, not at every frame of a node that started
        // "healthy". A static graph needs no run.
        let dynamic = outputs.iter().any(|(name, shape)| {
            *name == spec.output_name && shape.as_ref().is_some_and(|s| s.iter().any(|&d| d < 0))
        });
        let mut model = Self {
            session,
            spec,
            path,
            options: options.clone(),
        };
        if dynamic {
            let blank = vec![0.0; model.spec.input_len()];
            let mut out = Vec::new();
            model
                .run(&blank, &mut out)
                .map_err(|e| InferenceError::Session {
                    path: model.path.clone(),
                    detail: format!("a trial run (its output dims are dynamic): {e}"),
                })?;
        }
        Ok(model)
    }

    /// The model's description.
    pub fn spec(&self) -> &ModelSpec {
        &self.spec
    }

    /// The model file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The options it was loaded with.
    pub fn options(&self) -> &InferenceOptions {
        &self.options
    }

    /// Runs the network on an input tensor (`C·H·W` values, planar) and writes its output
    /// (`H·W` values, row-major) into `out` (cleared first; its capacity is reused).
    pub fn run(&mut self, input: &[f32], out: &mut Vec<f32>) -> Result<(), InferenceError> {
        let expected = self.spec.input_len();
        if input.len() != expected {
            return Err(InferenceError::InputLength {
                expected,
                got: input.len(),
            });
        }
        let (c, h, w) = (
            self.spec.channels(),
            self.spec.height as usize,
            self.spec.width as usize,
        );
        let run_err = |e: ort::Error| InferenceError::Run(e.to_string());
        let tensor = TensorRef::from_array_view(([1usize, c, h, w], input)).map_err(run_err)?;
        let outputs = self
            .session
            .run(ort::inputs![self.spec.input_name.as_str() => tensor])
            .map_err(run_err)?;
        let value = outputs.get(&self.spec.output_name).ok_or_else(|| {
            InferenceError::Run(format!("no output named {:?}", self.spec.output_name))
        })?;
        let (shape, data) = value.try_extract_tensor::<f32>().map_err(run_err)?;
        // The shape itself, not only the element count: a graph whose output dims are dynamic
        // passes the load-time check, and a [1, 1, W, H] heatmap read as H × W is garbage.
        if **shape != [1, 1, h as i64, w as i64] {
            return Err(InferenceError::Run(format!(
                "output shape {:?}, expected [1, 1, {h}, {w}]",
                &**shape
            )));
        }
        out.clear();
        out.extend_from_slice(data);
        Ok(())
    }
}

fn providers(
    ep: ExecutionProvider,
    #[cfg_attr(not(feature = "tensorrt"), allow(unused_variables))] tensorrt: &TensorRtOptions,
    #[cfg_attr(not(feature = "tensorrt"), allow(unused_variables))] model: &Path,
) -> Result<Vec<ort::ep::ExecutionProviderDispatch>, InferenceError> {
    match ep {
        ExecutionProvider::Cpu => Ok(Vec::new()),
        ExecutionProvider::Cuda => {
            #[cfg(feature = "cuda")]
            {
                Ok(vec![ort::ep::CUDA::default().build().error_on_failure()])
            }
            #[cfg(not(feature = "cuda"))]
            {
                Err(InferenceError::ProviderNotCompiled("cuda"))
            }
        }
        ExecutionProvider::TensorRt => {
            #[cfg(feature = "tensorrt")]
            {
                let mut trt = ort::ep::TensorRT::default().with_fp16(tensorrt.fp16);
                if let Some(cache) = tensorrt.prepare_engine_cache(model)? {
                    trt = trt
                        .with_engine_cache(true)
                        .with_engine_cache_path(&cache.dir)
                        .with_engine_cache_prefix(&cache.prefix)
                        .with_timing_cache(true)
                        .with_timing_cache_path(&cache.dir);
                }
                Ok(vec![
                    trt.build().error_on_failure(),
                    #[cfg(feature = "cuda")]
                    ort::ep::CUDA::default().build(),
                ])
            }
            #[cfg(not(feature = "tensorrt"))]
            {
                Err(InferenceError::ProviderNotCompiled("tensorrt"))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The TensorRT cache folder is created (nested too) and given to ONNX Runtime as a
    /// string; a path that cannot be a folder is refused naming it and the parameter; none
    /// means no cache.
    #[test]
    fn engine_cache_folder_is_prepared_or_named() {
        let dir = tempfile::tempdir().unwrap();
        let model = dir.path().join("m.onnx");
        std::fs::write(&model, "weights").unwrap();
        assert_eq!(
            TensorRtOptions::default().prepare_engine_cache(&model),
            Ok(None)
        );
        let cache = dir.path().join("trt/engines");
        let options = TensorRtOptions {
            fp16: false,
            engine_cache: Some(cache.clone()),
        };
        let prepared = options.prepare_engine_cache(&model).unwrap().unwrap();
        assert_eq!(prepared.dir, cache.display().to_string());
        assert!(cache.is_dir());
        // The engines are named by the model's bytes: a retrained model of the same layout
        // does not load the engine of the one before it.
        assert_eq!(
            prepared.prefix,
            format!("gaussloc_{:08x}_7", crc32fast::hash(b"weights"))
        );
        std::fs::write(&model, "weighs!").unwrap();
        let retrained = options.prepare_engine_cache(&model).unwrap().unwrap();
        assert_ne!(retrained.prefix, prepared.prefix);
        let file = dir.path().join("a_file");
        std::fs::write(&file, "x").unwrap();
        let e = TensorRtOptions {
            fp16: false,
            engine_cache: Some(file.join("sub")),
        }
        .prepare_engine_cache(&model)
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("a_file/sub") && e.contains("tensorrt.engine_cache_path"),
            "{e}"
        );
    }

    pub(crate) fn gray_meta() -> BTreeMap<String, String> {
        [
            ("gaussloc.format_version", "1"),
            ("gaussloc.input_name", "image"),
            ("gaussloc.output_name", "logits"),
            ("gaussloc.input_width", "64"),
            ("gaussloc.input_height", "48"),
            ("gaussloc.input_channels", "1"),
            ("gaussloc.color", "gray"),
            ("gaussloc.layout", "NCHW"),
            ("gaussloc.pixel_scale", "0.00392156862745098"),
            ("gaussloc.mean", "0.5"),
            ("gaussloc.std", "0.25"),
            ("gaussloc.resize", "letterbox"),
            ("gaussloc.output", "logits"),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
    }

    #[test]
    fn reads_the_contract() {
        let s = ModelSpec::from_metadata(&gray_meta()).unwrap();
        assert_eq!((s.width, s.height, s.channels()), (64, 48, 1));
        assert_eq!(s.resize, ResizeMode::Letterbox);
        assert_eq!(s.output, OutputKind::Logits);
        assert_eq!(s.input_len(), 64 * 48);
    }

    #[test]
    fn every_required_key_is_checked() {
        for key in gray_meta().keys() {
            let mut m = gray_meta();
            m.remove(key);
            match ModelSpec::from_metadata(&m) {
                Err(InferenceError::MissingMetadata { key: k }) => assert_eq!(k, key),
                other => panic!("{key}: {other:?}"),
            }
        }
    }

    #[test]
    fn bad_values_name_their_key() {
        let cases = [
            ("gaussloc.format_version", "2"),
            ("gaussloc.input_width", "0"),
            ("gaussloc.input_width", "abc"),
            ("gaussloc.input_height", "99999"),
            ("gaussloc.input_channels", "2"),
            ("gaussloc.color", "cmyk"),
            ("gaussloc.layout", "NHWC"),
            ("gaussloc.pixel_scale", "-1"),
            ("gaussloc.mean", "0.5,0.5"),
            ("gaussloc.std", "0"),
            ("gaussloc.std", "x"),
            ("gaussloc.resize", "crop"),
            ("gaussloc.output", "heatmap"),
        ];
        for (key, value) in cases {
            let mut m = gray_meta();
            m.insert(key.to_string(), value.to_string());
            match ModelSpec::from_metadata(&m) {
                Err(InferenceError::InvalidMetadata { key: k, .. }) => {
                    assert_eq!(k, key, "{value}")
                }
                other => panic!("{key}={value}: {other:?}"),
            }
        }
        let mut m = gray_meta();
        m.insert("gaussloc.input_channels".into(), "3".into());
        assert!(matches!(
            ModelSpec::from_metadata(&m),
            Err(InferenceError::InvalidMetadata {
                key: "gaussloc.color",
                ..
            })
        ));
    }

    #[test]
    fn graph_contradictions() {
        let s = ModelSpec::from_metadata(&gray_meta()).unwrap();
        let io = |n: &str, s: &[i64]| vec![(n.to_string(), Some(s.to_vec()))];
        let good_in = io("image", &[1, 1, 48, 64]);
        let good_out = io("logits", &[1, 1, 48, 64]);
        assert!(s.check_graph(&good_in, &good_out).is_ok());
        assert!(
            s.check_graph(&io("image", &[-1, 1, 48, 64]), &good_out)
                .is_ok()
        );
        let key = |r: Result<(), InferenceError>| match r {
            Err(InferenceError::GraphMismatch { key, .. }) => key,
            other => panic!("{other:?}"),
        };
        assert_eq!(
            key(s.check_graph(&io("image", &[1, 1, 48, 80]), &good_out)),
            "gaussloc.input_width"
        );
        assert_eq!(
            key(s.check_graph(&io("image", &[1, 1, 40, 64]), &good_out)),
            "gaussloc.input_height"
        );
        assert_eq!(
            key(s.check_graph(&io("image", &[1, 3, 48, 64]), &good_out)),
            "gaussloc.input_channels"
        );
        assert_eq!(
            key(s.check_graph(&io("input", &[1, 1, 48, 64]), &good_out)),
            "gaussloc.input_name"
        );
        assert_eq!(
            key(s.check_graph(&good_in, &io("heat", &[1, 1, 48, 64]))),
            "gaussloc.output_name"
        );
        assert_eq!(
            key(s.check_graph(&good_in, &io("logits", &[1, 2, 48, 64]))),
            "gaussloc.output_name"
        );
    }

    #[test]
    fn providers_parse() {
        assert_eq!(
            "CUDA".parse::<ExecutionProvider>().unwrap(),
            ExecutionProvider::Cuda
        );
        assert!("npu".parse::<ExecutionProvider>().is_err());
        #[cfg(not(feature = "cuda"))]
        assert_eq!(
            providers(
                ExecutionProvider::Cuda,
                &TensorRtOptions::default(),
                Path::new("m.onnx")
            )
            .err(),
            Some(InferenceError::ProviderNotCompiled("cuda"))
        );
    }
}
