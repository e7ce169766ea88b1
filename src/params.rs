//! The node's parameters: a typed [`NodeParams`] with defaults, ROS 2 parameter files and the
//! `--ros-args` command-line subset.
//!
//! # Parameter files
//!
//! The ROS 2 YAML layout: top-level keys are node names, each with a `ros__parameters` map;
//! nested maps flatten to dotted names (`image_qos: {depth: 1}` is `image_qos.depth`).
//! Entries apply in this order: the wildcard `/**` first, then the entries naming this node, in
//! file order (so a node entry overrides the wildcard). A key matches the node when it is its
//! fully qualified name (`/ns/gaussloc`), `/**/gaussloc`, `/ns/*`, or the bare base name
//! `gaussloc` (in any namespace).
//!
//! # `--ros-args`
//!
//! After `--ros-args` (up to `--` or the end): `--params-file FILE`, `-p|--param NAME:=VALUE`
//! (VALUE parsed as YAML, as ROS does), `-r|--remap [NODE:]FROM:=TO` with `__ns:=/x`,
//! `__node:=n` (`__name` too) or a topic remap (applied to the topic parameters that resolve
//! to FROM's name, after all parameters), `--log-level [NAME:=]LEVEL`; `--enclave`/`-e VALUE`
//! and the `--enable-/--disable-` logging flags are accepted and ignored. As in ROS (rcl): a
//! later `-p` overrides an earlier one and `-p` overrides files regardless of order; of the
//! remap rules, the *first* that matches a name is used, and a rule with a `NODE:` prefix
//! applies only to that node (the name it was started as for `__node`, its remapped name for
//! `__ns` and topics).
//!
//! ```
//! use gaussloc::params::RosArgs;
//! let args: Vec<String> = ["--ros-args", "-p", "threads:=2", "-r", "__ns:=/chaser"]
//!     .iter().map(|s| s.to_string()).collect();
//! let ros = RosArgs::parse(&args).unwrap();
//! let (params, names) = ros.resolve("gaussloc").unwrap();
//! assert_eq!(params.threads, 2);
//! assert_eq!(names.namespace, "/chaser");
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::inference::{DEFAULT_MODEL_PATH, ExecutionProvider};
use crate::qos::QosSpec;
use crate::transform::ResizeMode;

/// Errors of reading parameters.
#[derive(Debug, thiserror::Error)]
pub enum ParamsError {
    /// A parameter file could not be read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A parameter file is not valid YAML or not in the ROS 2 layout.
    #[error("{}: {reason}", path.display())]
    File {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// No parameter of this name.
    #[error("unknown parameter {0:?}")]
    Unknown(String),
    /// A parameter of the wrong type.
    #[error("parameter {name:?} must be {expected}, got {got}")]
    WrongType {
        /// The parameter.
        name: String,
        /// The expected type.
        expected: &'static str,
        /// What was given.
        got: String,
    },
    /// A parameter value out of range or not understood.
    #[error("parameter {name:?}: invalid value {value:?}: {reason}")]
    Invalid {
        /// The parameter.
        name: String,
        /// The value.
        value: String,
        /// What is wrong.
        reason: String,
    },
    /// A malformed `--ros-args` argument.
    #[error("--ros-args: {0}")]
    RosArgs(String),
}

/// A parameter value, as ROS 2 types them.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamValue {
    /// `bool`.
    Bool(bool),
    /// `integer` (i64).
    Integer(i64),
    /// `double`.
    Double(f64),
    /// `string`.
    String(String),
    /// Arrays.
    BoolArray(Vec<bool>),
    /// Arrays.
    IntegerArray(Vec<i64>),
    /// Arrays.
    DoubleArray(Vec<f64>),
    /// Arrays.
    StringArray(Vec<String>),
}

impl std::fmt::Display for ParamValue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Bool(b) => write!(f, "{b}"),
            Self::Integer(i) => write!(f, "{i}"),
            Self::Double(d) => write!(f, "{d}"),
            Self::String(s) => write!(f, "{s:?}"),
            Self::BoolArray(v) => write!(f, "{v:?}"),
            Self::IntegerArray(v) => write!(f, "{v:?}"),
            Self::DoubleArray(v) => write!(f, "{v:?}"),
            Self::StringArray(v) => write!(f, "{v:?}"),
        }
    }
}

impl ParamValue {
    /// Converts a YAML scalar or sequence (a map is an error; `null` is `None`).
    pub fn from_yaml(v: &serde_yaml::Value) -> Result<Option<Self>, String> {
        use serde_yaml::Value as Y;
        Ok(Some(match v {
            Y::Null => return Ok(None),
            Y::Bool(b) => Self::Bool(*b),
            Y::Number(n) => {
                if let Some(i) = n.as_i64() {
                    Self::Integer(i)
                } else {
                    Self::Double(n.as_f64().ok_or("number out of range")?)
                }
            }
            Y::String(s) => Self::String(s.clone()),
            Y::Sequence(items) => {
                let vals: Result<Vec<_>, _> = items.iter().map(Self::from_yaml).collect();
                let vals: Vec<Self> = vals?.into_iter().flatten().collect();
                if vals.iter().all(|v| matches!(v, Self::Bool(_))) {
                    Self::BoolArray(
                        vals.iter()
                            .filter_map(|v| {
                                if let Self::Bool(b) = v {
                                    Some(*b)
                                } else {
                                    None
                                }
                            })
                            .collect(),
                    )
                } else if vals.iter().all(|v| matches!(v, Self::Integer(_))) {
                    Self::IntegerArray(
                        vals.iter()
                            .filter_map(|v| {
                                if let Self::Integer(i) = v {
                                    Some(*i)
                                } else {
                                    None
                                }
                            })
                            .collect(),
                    )
                } else if vals
                    .iter()
                    .all(|v| matches!(v, Self::Integer(_) | Self::Double(_)))
                {
                    Self::DoubleArray(
                        vals.iter()
                            .filter_map(|v| match v {
                                Self::Integer(i) => Some(*i as f64),
                                Self::Double(d) => Some(*d),
                                _ => None,
                            })
                            .collect(),
                    )
                } else if vals.iter().all(|v| matches!(v, Self::String(_))) {
                    Self::StringArray(
                        vals.iter()
                            .filter_map(|v| {
                                if let Self::String(s) = v {
                                    Some(s.clone())
                                } else {
                                    None
                                }
                            })
                            .collect(),
                    )
                } else {
                    return Err("arrays must hold values of one type".into());
                }
            }
            Y::Mapping(_) => return Err("a map is not a parameter value".into()),
            Y::Tagged(t) => return Self::from_yaml(&t.value),
        }))
    }

    /// Parses a `-p name:=value` value as YAML, as ROS does (`2` is an integer, `true` a bool,
    /// `abc` a string).
    pub fn parse(text: &str) -> Result<Self, String> {
        let y: serde_yaml::Value = serde_yaml::from_str(text).map_err(|e| e.to_string())?;
        Ok(Self::from_yaml(&y)?.unwrap_or(Self::String(String::new())))
    }

    fn type_name(&self) -> String {
        match self {
            Self::Bool(_) => "a bool",
            Self::Integer(_) => "an integer",
            Self::Double(_) => "a double",
            Self::String(_) => "a string",
            _ => "an array",
        }
        .to_string()
            + &format!(" ({self})")
    }
}

/// Parameters of the node (and of the replay), with their ROS names and defaults.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeParams {
    /// `model_path` (default `models/gaussloc.onnx`).
    pub model_path: String,
    /// `enabled` (default true): process images. A running node set to false (`ros2 param set
    /// /gaussloc enabled false`) takes and discards every image without running the network and
    /// publishes nothing (no ellipse, no ellipsoid estimate) until it is set true again (camera
    /// poses and `CameraInfo` are still read, and the ellipsoid window keeps its views). Node only: the replay processes every
    /// frame whatever it says.
    pub enabled: bool,
    /// `lifecycle` (default false; start-up): make the node a ROS 2 managed node
    /// ([`crate::lifecycle`]): it starts unconfigured, `configure` loads the model, `activate`
    /// subscribes to the camera, `deactivate` unsubscribes, `cleanup` unloads. Node only.
    pub lifecycle: bool,
    /// `bond_heartbeat_period` (default 0.1 s, Nav2's; start-up): with `lifecycle`, the
    /// period of the `bond/msg/Status` heartbeat on `bond` while active, which Nav2's lifecycle
    /// manager waits for; 0 sends none.
    pub bond_heartbeat_period: f64,
    /// `image_topic` (default `/camera/image_raw`).
    pub image_topic: String,
    /// `use_compressed` (default false): subscribe the compressed topic instead.
    pub use_compressed: bool,
    /// `compressed_topic` (default `/camera/image_raw/compressed`).
    pub compressed_topic: String,
    /// `camera_info_topic` (default `/camera/camera_info`), used for the marker.
    pub camera_info_topic: String,
    /// `pose_topic` (default `/camera/pose`): the camera pose, forwarded for triangulation
    /// (not used by the 2-D pipeline).
    pub pose_topic: String,
    /// `ellipse_topic` (default `/gaussloc/ellipse`).
    pub ellipse_topic: String,
    /// `debug_image_topic` (default `/gaussloc/debug_image`).
    pub debug_image_topic: String,
    /// `marker_topic` (default `/gaussloc/marker`).
    pub marker_topic: String,
    /// `image_marker_topic` (default `/gaussloc/image_marker`): the ellipse as a
    /// `visualization_msgs/ImageMarker` over the image (with `marker_qos`).
    pub image_marker_topic: String,
    /// `detections_topic` (default `/gaussloc/detections`): the ellipse as a
    /// `vision_msgs/Detection2DArray` (with `ellipse_qos`).
    pub detections_topic: String,
    /// `detection_class_id` (default `target`): the class id of those detections.
    pub detection_class_id: String,
    /// `image_qos.{reliability,durability,depth}` (default sensor data: best effort, volatile, 5).
    pub image_qos: QosSpec,
    /// `camera_info_qos.*` (default best effort, volatile, 5).
    pub camera_info_qos: QosSpec,
    /// `ellipse_qos.*` (default reliable, volatile, 10).
    pub ellipse_qos: QosSpec,
    /// `debug_image_qos.*` (default reliable, volatile, 1).
    pub debug_image_qos: QosSpec,
    /// `marker_qos.*` (default reliable, volatile, 10).
    pub marker_qos: QosSpec,
    /// `diagnostics_topic` (default `/diagnostics`, absolute as `diagnostic_updater`'s): the
    /// node's health ([`crate::diagnostics`]).
    pub diagnostics_topic: String,
    /// `diagnostics_qos.*` (default reliable, volatile, 10).
    pub diagnostics_qos: QosSpec,
    /// `diagnostics.period` (default 1.0 s, `diagnostic_updater`'s): time between two
    /// diagnostics reports; 0 publishes none.
    pub diagnostics_period: f64,
    /// `diagnostics.image_timeout` (default 5.0 s): no image for longer is a warning.
    pub diagnostics_image_timeout: f64,
    /// `threads`: ONNX Runtime intra-op threads (default 0 = ONNX Runtime's default).
    pub threads: usize,
    /// `execution_provider`: `cpu` (default), `cuda` or `tensorrt`.
    pub execution_provider: ExecutionProvider,
    /// `tensorrt.fp16` (default false): TensorRT may use half-precision kernels.
    pub tensorrt_fp16: bool,
    /// `tensorrt.engine_cache_path` (default `""`: none): a folder for TensorRT's engine and
    /// timing caches, so that only the first start builds the engine.
    pub tensorrt_engine_cache_path: String,
    /// `resize`: `""` (default: the model's), `letterbox` or `stretch`.
    pub resize: Option<ResizeMode>,
    /// `confidence` (default true): compute the JS confidence.
    pub confidence: bool,
    /// `truncation_aware` (default true): when the extracted Gaussian reaches the grid border,
    /// invert the cut by moment matching ([`crate::edsnt::Edsnt::untruncate`]).
    pub truncation_aware: bool,
    /// `adaptive_sigmas` (default [`crate::pipeline::DEFAULT_ADAPTIVE_SIGMAS`]; 0 = off): width,
    /// in σ of the estimate, of the Gaussian weight of the adaptive moments
    /// ([`crate::edsnt::Edsnt::adaptive`]), so a faint second blob on a distractor does not pull
    /// the ellipse.
    pub adaptive_sigmas: f64,
    /// `flip_average` (default false): also run the network on the mirrored image and average
    /// the two outputs (test-time augmentation; twice the inference time).
    pub flip_average: bool,
    /// `ellipse_calibration` (default true): apply the model's ellipse calibration, where it
    /// carries one (the correction of its shape bias, [`crate::calibration`]); false: E-DSNT's
    /// Gaussian as extracted.
    pub ellipse_calibration: bool,
    /// `marker_depth` (default 10.0 m): distance of the marker's ellipse from the camera.
    pub marker_depth: f64,
    /// `ground_truth_topic` (default `/gaussloc/ground_truth`): replay only, for metrics.
    pub ground_truth_topic: String,
    /// `ellipsoid_topic` (default `/gaussloc/ellipsoid`): `EllipsoidEstimate` output.
    pub ellipsoid_topic: String,
    /// `ellipsoid_marker_topic` (default `/gaussloc/ellipsoid_marker`): its RViz `SPHERE`.
    pub ellipsoid_marker_topic: String,
    /// `ellipsoid_pose_topic` (default `/gaussloc/ellipsoid_pose`): the estimate's centre and
    /// orientation as `geometry_msgs/PoseWithCovarianceStamped`, for pose filters and RViz.
    pub ellipsoid_pose_topic: String,
    /// `ellipsoid.enabled` (default true), `ellipsoid.window` (200), `ellipsoid.max_views`
    /// (50), `ellipsoid.rate` (Hz, 1.0), `ellipsoid.pose_tolerance` (s, 0.005),
    /// `ellipsoid.pose_history` (s, 2.0), `ellipsoid.min_baseline_deg` (30),
    /// `ellipsoid.min_confidence` (0.0), `ellipsoid.robust_scale_px` (3.0),
    /// `ellipsoid.known_dimensions` (`[]`: estimate the size), `ellipsoid.covariance_scale`
    /// (1.0): the multi-view triangulation.
    pub ellipsoid_enabled: bool,
    pub ellipsoid: crate::estimator::EstimatorConfig,
    /// `ellipsoid.target_frame` (default `""`): where the camera poses come from. `""`: the
    /// `PoseStamped`s on `pose_topic`. A frame name: TF ([`crate::tf`]), the image's `frame_id`
    /// (the camera's optical frame) in this frame at the image's stamp; the estimates are then
    /// in this frame.
    pub ellipsoid_target_frame: String,
    /// `ellipsoid.tf_frame` (default `""`: none): also broadcast each estimate on `tf_topic`,
    /// as this frame (the target's principal axes at its centre) in the estimate's frame.
    pub ellipsoid_tf_frame: String,
    /// `tf_topic` (default `/tf`) and `tf_static_topic` (`/tf_static`): the TF topics, absolute
    /// as tf2_ros's.
    pub tf_topic: String,
    pub tf_static_topic: String,
}

/// The parameters a running node accepts from `ros2 param set` (and applies from the next
/// frame). The others — model, topics, QoS, threads, execution provider, resize, window size —
/// build the node's entities at start-up; changing them is refused with a message that says so.
pub const RUNTIME_PARAMETERS: &[&str] = &[
    "enabled",
    "confidence",
    "truncation_aware",
    "adaptive_sigmas",
    "flip_average",
    "ellipse_calibration",
    "marker_depth",
    "ellipsoid.rate",
    "ellipsoid.max_views",
    "ellipsoid.pose_tolerance",
    "ellipsoid.pose_history",
    "ellipsoid.min_baseline_deg",
    "ellipsoid.min_confidence",
    "ellipsoid.robust_scale_px",
    "ellipsoid.known_dimensions",
    "ellipsoid.covariance_scale",
    "diagnostics.period",
    "diagnostics.image_timeout",
];

/// A numeric parameter's inclusive range, for `ros2 param describe` and rqt_reconfigure's
/// sliders (`rcl_interfaces/ParameterDescriptor`'s `integer_range` / `floating_point_range`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ParamRange {
    Integer { from: i64, to: i64 },
    Double { from: f64, to: f64 },
}

/// What `ros2 param describe` says of a parameter: a one-line description, the constraints a
/// range cannot express (checked when the value is set), and the range where both ends are
/// bounded. Whether it is read-only depends on the node (start-up parameters are, unless the
/// node is managed: [`is_runtime_parameter`]).
#[derive(Debug, Clone, PartialEq)]
pub struct ParamInfo {
    pub description: &'static str,
    pub additional_constraints: &'static str,
    pub range: Option<ParamRange>,
}

/// The description of parameter `name`; `None` for a name the node does not have.
///
/// ```
/// use gaussloc::params::{describe_parameter, NodeParams, ParamRange};
/// let threads = describe_parameter("threads").unwrap();
/// assert_eq!(threads.range, Some(ParamRange::Integer { from: 0, to: 1024 }));
/// // Every parameter the node declares is described.
/// for (name, _) in NodeParams::default().to_parameters() {
///     assert!(describe_parameter(&name).is_some(), "{name}");
/// }
/// assert!(describe_parameter("no_such").is_none());
/// ```
pub fn describe_parameter(name: &str) -> Option<ParamInfo> {
    use ParamRange::{Double, Integer};
    let info = |description, additional_constraints, range| {
        Some(ParamInfo {
            description,
            additional_constraints,
            range,
        })
    };
    let topic = "a topic name (relative names resolve in the node's namespace)";
    let at_least_0 = "≥ 0";
    if let Some((prefix, field)) = name.split_once('.')
        && QOS_NAMES.contains(&prefix)
    {
        return match field {
            "reliability" => info(
                "QoS reliability of the topic this prefix names",
                "reliable or best_effort",
                None,
            ),
            "durability" => info(
                "QoS durability of the topic this prefix names",
                "volatile or transient_local",
                None,
            ),
            "depth" => info(
                "QoS keep-last depth of the topic this prefix names",
                "",
                Some(Integer {
                    from: 1,
                    to: 10_000,
                }),
            ),
            _ => None,
        };
    }
    match name {
        "model_path" => info(
            "ONNX model (gaussloc's export contract, its metadata checked)",
            "",
            None,
        ),
        "image_topic" => info("raw images in (sensor_msgs/Image)", topic, None),
        "use_compressed" => info(
            "subscribe compressed_topic instead of image_topic",
            "",
            None,
        ),
        "compressed_topic" => info(
            "compressed images in (sensor_msgs/CompressedImage, JPEG or PNG), with use_compressed",
            topic,
            None,
        ),
        "camera_info_topic" => info(
            "intrinsics and lens in (sensor_msgs/CameraInfo: k, d, p, binning, roi) for the marker and the ellipsoid estimator",
            topic,
            None,
        ),
        "pose_topic" => info(
            "camera poses in (geometry_msgs/PoseStamped: the optical frame in the target frame), unless ellipsoid.target_frame",
            topic,
            None,
        ),
        "ellipse_topic" => info(
            "ellipses out (gaussloc_msgs/GaussianEllipse), with each image's header",
            topic,
            None,
        ),
        "debug_image_topic" => info(
            "debug image out (rgb8: heatmap and ellipse), while subscribed",
            topic,
            None,
        ),
        "marker_topic" => info(
            "the ellipse as an RViz Marker in the camera frame, while subscribed",
            topic,
            None,
        ),
        "image_marker_topic" => info(
            "the ellipse as a visualization_msgs/ImageMarker over the image, while subscribed",
            topic,
            None,
        ),
        "detections_topic" => info("the ellipse as a vision_msgs/Detection2DArray", topic, None),
        "detection_class_id" => info("class_id of those detections", "", None),
        "ground_truth_topic" => info(
            "replay only: ground truth (GaussianEllipse) for the metrics",
            topic,
            None,
        ),
        "diagnostics_topic" => info(
            "health reports out (diagnostic_msgs/DiagnosticArray)",
            topic,
            None,
        ),
        "diagnostics.period" => info(
            "seconds between two health reports",
            "0 (none) or 0.001–86400 s",
            Some(Double {
                from: 0.0,
                to: MAX_DIAGNOSTICS_S,
            }),
        ),
        "diagnostics.image_timeout" => info(
            "seconds without an image before the pipeline status warns",
            "",
            Some(Double {
                from: MIN_DIAGNOSTICS_S,
                to: MAX_DIAGNOSTICS_S,
            }),
        ),
        "threads" => info(
            "ONNX Runtime intra-op threads (0: one per core); outputs do not depend on it",
            "",
            Some(Integer { from: 0, to: 1024 }),
        ),
        "execution_provider" => info(
            "where the network runs",
            "cpu, cuda or tensorrt (the last two need their cargo feature and a GPU build of ONNX Runtime)",
            None,
        ),
        "tensorrt.fp16" => info(
            "with execution_provider tensorrt: half-precision kernels where faster (outputs change)",
            "",
            None,
        ),
        "tensorrt.engine_cache_path" => info(
            "with execution_provider tensorrt: a folder for the engine and timing caches, created if missing ('' = none: the engine is built at every start)",
            "",
            None,
        ),
        "resize" => info(
            "how the image is fitted into the network input",
            "'' (the model's), letterbox or stretch",
            None,
        ),
        "enabled" => info(
            "process images (false: pause, nothing published; also the ~/enable service)",
            "",
            None,
        ),
        "lifecycle" => info(
            "a managed (lifecycle) node; read when the process starts",
            "",
            None,
        ),
        "bond_heartbeat_period" => info(
            "seconds between bond heartbeats while active (managed node; 0: none)",
            "0 or 0.01–10 s",
            Some(Double {
                from: 0.0,
                to: 10.0,
            }),
        ),
        "confidence" => info("compute each ellipse's JS confidence", "", None),
        "truncation_aware" => info(
            "at the image border, recover the uncut Gaussian by moment matching",
            "",
            None,
        ),
        "adaptive_sigmas" => info(
            "distractor-robust extraction: the width (in σ) of the Gaussian weight about the estimate (0: off)",
            "0 or ≥ 0.5",
            None,
        ),
        "flip_average" => info(
            "average the network's output with its run on the mirrored image (twice the inference time)",
            "",
            None,
        ),
        "ellipse_calibration" => info(
            "apply the model's ellipse calibration (its shape-bias correction), where its file has one",
            "",
            None,
        ),
        "marker_depth" => info(
            "distance (m) of the marker's ellipse plane from the camera",
            "> 0",
            None,
        ),
        "ellipsoid_topic" => info(
            "ellipsoid estimates out (gaussloc_msgs/EllipsoidEstimate)",
            topic,
            None,
        ),
        "ellipsoid_marker_topic" => info("the estimate as an RViz SPHERE marker", topic, None),
        "ellipsoid_pose_topic" => info(
            "the estimate as a geometry_msgs/PoseWithCovarianceStamped",
            topic,
            None,
        ),
        "ellipsoid.enabled" => info(
            "triangulate the target's ellipsoid from the ellipses and the camera poses",
            "",
            None,
        ),
        "ellipsoid.rectified" => info(
            "the images are rectified: the intrinsics are CameraInfo.p's and the lens is ignored",
            "",
            None,
        ),
        "ellipsoid.target_frame" => info(
            "'': camera poses from pose_topic; a frame: from TF, each image's frame in it",
            "",
            None,
        ),
        "ellipsoid.tf_frame" => info(
            "'': none; a frame: each estimate also broadcast on TF as this frame",
            "not ellipsoid.target_frame",
            None,
        ),
        "tf_topic" => info("the TF topic", topic, None),
        "tf_static_topic" => info(
            "the static TF topic",
            "a topic name other than tf_topic",
            None,
        ),
        "ellipsoid.window" => info("views kept (the newest)", "≥ 3", None),
        "ellipsoid.max_views" => info(
            "views per estimate, chosen for spread of viewing direction",
            "≥ 3",
            None,
        ),
        "ellipsoid.rate" => info(
            "estimates per second of stamp time at most (0: one per new view)",
            at_least_0,
            None,
        ),
        "ellipsoid.pose_tolerance" => info(
            "largest stamp difference (s) between an ellipse and its camera pose",
            at_least_0,
            None,
        ),
        "ellipsoid.pose_history" => info(
            "seconds of poses kept for ellipses still in inference; also how far (≥ 1 s) stamps must go back to restart",
            at_least_0,
            None,
        ),
        "ellipsoid.min_confidence" => info(
            "leave out views whose ellipse confidence is below this (0: keep all)",
            "",
            Some(Double { from: 0.0, to: 1.0 }),
        ),
        "ellipsoid.min_baseline_deg" => info(
            "smallest angle (deg) between viewing lines before triangulating",
            at_least_0,
            None,
        ),
        "ellipsoid.robust_scale_px" => info(
            "scale (px) of the refinement's Cauchy loss (0: plain least squares)",
            at_least_0,
            None,
        ),
        "ellipsoid.covariance_scale" => info(
            "factor on every covariance of the estimate (calibrate it with gaussloc triangulate's NEES)",
            "> 0",
            None,
        ),
        "ellipsoid.known_dimensions" => info(
            "the target's full extents (m) along its principal axes, held by the refinement ([]: estimate the size)",
            "[] or three lengths > 0",
            None,
        ),
        _ => None,
    }
}

/// Shortest and longest `diagnostics.period` (other than 0, off) and
/// `diagnostics.image_timeout`, s: a millisecond, a day.
pub const MIN_DIAGNOSTICS_S: f64 = 0.001;
/// See [`MIN_DIAGNOSTICS_S`].
pub const MAX_DIAGNOSTICS_S: f64 = 86_400.0;

/// Whether a running node applies changes of `name` ([`RUNTIME_PARAMETERS`]).
pub fn is_runtime_parameter(name: &str) -> bool {
    RUNTIME_PARAMETERS.contains(&name)
}

impl Default for NodeParams {
    fn default() -> Self {
        Self {
            model_path: DEFAULT_MODEL_PATH.to_string(),
            enabled: true,
            lifecycle: false,
            bond_heartbeat_period: 0.1,
            image_topic: "/camera/image_raw".into(),
            use_compressed: false,
            compressed_topic: "/camera/image_raw/compressed".into(),
            camera_info_topic: "/camera/camera_info".into(),
            pose_topic: "/camera/pose".into(),
            ellipse_topic: "/gaussloc/ellipse".into(),
            debug_image_topic: "/gaussloc/debug_image".into(),
            marker_topic: "/gaussloc/marker".into(),
            image_marker_topic: "/gaussloc/image_marker".into(),
            detections_topic: "/gaussloc/detections".into(),
            detection_class_id: "target".into(),
            image_qos: QosSpec::sensor_data(),
            camera_info_qos: QosSpec::sensor_data(),
            ellipse_qos: QosSpec::reliable(10),
            debug_image_qos: QosSpec::reliable(1),
            marker_qos: QosSpec::reliable(10),
            diagnostics_topic: "/diagnostics".into(),
            diagnostics_qos: QosSpec::reliable(10),
            diagnostics_period: 1.0,
            diagnostics_image_timeout: 5.0,
            threads: 0,
            execution_provider: ExecutionProvider::Cpu,
            tensorrt_fp16: false,
            tensorrt_engine_cache_path: String::new(),
            resize: None,
            confidence: true,
            truncation_aware: true,
            adaptive_sigmas: crate::pipeline::DEFAULT_ADAPTIVE_SIGMAS,
            flip_average: false,
            ellipse_calibration: true,
            marker_depth: 10.0,
            ground_truth_topic: "/gaussloc/ground_truth".into(),
            ellipsoid_topic: "/gaussloc/ellipsoid".into(),
            ellipsoid_marker_topic: "/gaussloc/ellipsoid_marker".into(),
            ellipsoid_pose_topic: "/gaussloc/ellipsoid_pose".into(),
            ellipsoid_enabled: true,
            ellipsoid: crate::estimator::EstimatorConfig::default(),
            ellipsoid_target_frame: String::new(),
            ellipsoid_tf_frame: String::new(),
            tf_topic: "/tf".into(),
            tf_static_topic: "/tf_static".into(),
        }
    }
}

const QOS_NAMES: [&str; 6] = [
    "image_qos",
    "camera_info_qos",
    "ellipse_qos",
    "debug_image_qos",
    "marker_qos",
    "diagnostics_qos",
];

impl NodeParams {
    fn qos_mut(&mut self, prefix: &str) -> Option<&mut QosSpec> {
        Some(match prefix {
            "image_qos" => &mut self.image_qos,
            "camera_info_qos" => &mut self.camera_info_qos,
            "ellipse_qos" => &mut self.ellipse_qos,
            "debug_image_qos" => &mut self.debug_image_qos,
            "marker_qos" => &mut self.marker_qos,
            "diagnostics_qos" => &mut self.diagnostics_qos,
            _ => return None,
        })
    }

    fn qos(&self, prefix: &str) -> QosSpec {
        match prefix {
            "image_qos" => self.image_qos,
            "camera_info_qos" => self.camera_info_qos,
            "ellipse_qos" => self.ellipse_qos,
            "debug_image_qos" => self.debug_image_qos,
            "diagnostics_qos" => self.diagnostics_qos,
            _ => self.marker_qos,
        }
    }

    /// Sets one parameter by its ROS name.
    pub fn set(&mut self, name: &str, value: &ParamValue) -> Result<(), ParamsError> {
        let wrong = |expected: &'static str| ParamsError::WrongType {
            name: name.to_string(),
            expected,
            got: value.type_name(),
        };
        let invalid = |v: &str, reason: String| ParamsError::Invalid {
            name: name.to_string(),
            value: v.to_string(),
            reason,
        };
        let string = || match value {
            ParamValue::String(s) => Ok(s.clone()),
            _ => Err(wrong("a string")),
        };
        let topic = || {
            let s = string()?;
            check_topic_name(&s).map_err(|why| invalid(&s, why))?;
            Ok(s)
        };
        // A TF frame id: any name without whitespace ("" = none); a leading `/` is dropped,
        // as tf2 does.
        let frame = || {
            let s = string()?;
            if s.contains(char::is_whitespace) {
                return Err(invalid(&s, "not a frame id".into()));
            }
            Ok(crate::tf::strip_slash(&s).to_owned())
        };
        let boolean = || match value {
            ParamValue::Bool(b) => Ok(*b),
            _ => Err(wrong("a bool")),
        };
        // A double parameter also accepts an integer (YAML `5` for `5.0`).
        let double = || match value {
            ParamValue::Double(d) => Ok(*d),
            ParamValue::Integer(i) => Ok(*i as f64),
            _ => Err(wrong("a double")),
        };
        let integer = || match value {
            ParamValue::Integer(i) => Ok(*i),
            _ => Err(wrong("an integer")),
        };
        if let Some((prefix, field)) = name.split_once('.')
            && QOS_NAMES.contains(&prefix)
        {
            let mut q = self.qos(prefix);
            match field {
                "reliability" => {
                    let s = string()?;
                    q.reliability = s
                        .parse()
                        .map_err(|e: crate::qos::QosError| invalid(&s, e.to_string()))?;
                }
                "durability" => {
                    let s = string()?;
                    q.durability = s
                        .parse()
                        .map_err(|e: crate::qos::QosError| invalid(&s, e.to_string()))?;
                }
                "depth" => {
                    let d = integer()?;
                    if !(1..=10_000).contains(&d) {
                        return Err(invalid(&d.to_string(), "depth must be in 1..=10000".into()));
                    }
                    q.depth = d as u32;
                }
                _ => return Err(ParamsError::Unknown(name.to_string())),
            }
            *self.qos_mut(prefix).expect("known prefix") = q;
            return Ok(());
        }
        match name {
            "model_path" => self.model_path = string()?,
            "image_topic" => self.image_topic = topic()?,
            "use_compressed" => self.use_compressed = boolean()?,
            "lifecycle" => self.lifecycle = boolean()?,
            "bond_heartbeat_period" => {
                let d = double()?;
                if !(d == 0.0 || (0.01..=10.0).contains(&d)) {
                    return Err(invalid(
                        &d.to_string(),
                        "must be 0 (off) or in [0.01, 10] s".into(),
                    ));
                }
                self.bond_heartbeat_period = d;
            }
            "compressed_topic" => self.compressed_topic = topic()?,
            "camera_info_topic" => self.camera_info_topic = topic()?,
            "pose_topic" => self.pose_topic = topic()?,
            "ellipse_topic" => self.ellipse_topic = topic()?,
            "debug_image_topic" => self.debug_image_topic = topic()?,
            "marker_topic" => self.marker_topic = topic()?,
            "image_marker_topic" => self.image_marker_topic = topic()?,
            "detections_topic" => self.detections_topic = topic()?,
            "detection_class_id" => self.detection_class_id = string()?,
            "ground_truth_topic" => self.ground_truth_topic = topic()?,
            "diagnostics_topic" => self.diagnostics_topic = topic()?,
            "diagnostics.period" => {
                let d = double()?;
                if !(d == 0.0 || (MIN_DIAGNOSTICS_S..=MAX_DIAGNOSTICS_S).contains(&d)) {
                    return Err(invalid(
                        &d.to_string(),
                        format!(
                            "must be 0 (off) or in [{MIN_DIAGNOSTICS_S}, {MAX_DIAGNOSTICS_S}] s"
                        ),
                    ));
                }
                self.diagnostics_period = d;
            }
            "diagnostics.image_timeout" => {
                let d = double()?;
                if !(MIN_DIAGNOSTICS_S..=MAX_DIAGNOSTICS_S).contains(&d) {
                    return Err(invalid(
                        &d.to_string(),
                        format!("must be in [{MIN_DIAGNOSTICS_S}, {MAX_DIAGNOSTICS_S}] s"),
                    ));
                }
                self.diagnostics_image_timeout = d;
            }
            "threads" => {
                let t = integer()?;
                if !(0..=1024).contains(&t) {
                    return Err(invalid(
                        &t.to_string(),
                        "threads must be in 0..=1024".into(),
                    ));
                }
                self.threads = t as usize;
            }
            "execution_provider" => {
                let s = string()?;
                self.execution_provider = s
                    .parse()
                    .map_err(|e: crate::inference::InferenceError| invalid(&s, e.to_string()))?;
            }
            "tensorrt.fp16" => self.tensorrt_fp16 = boolean()?,
            "tensorrt.engine_cache_path" => self.tensorrt_engine_cache_path = string()?,
            "resize" => {
                let s = string()?;
                self.resize = match s.as_str() {
                    "" | "model" | "auto" => None,
                    other => Some(other.parse().map_err(
                        |e: crate::transform::TransformError| invalid(&s, e.to_string()),
                    )?),
                };
            }
            "confidence" => self.confidence = boolean()?,
            "truncation_aware" => self.truncation_aware = boolean()?,
            "flip_average" => self.flip_average = boolean()?,
            "ellipse_calibration" => self.ellipse_calibration = boolean()?,
            "enabled" => self.enabled = boolean()?,
            "ellipsoid_topic" => self.ellipsoid_topic = topic()?,
            "ellipsoid_marker_topic" => self.ellipsoid_marker_topic = topic()?,
            "ellipsoid_pose_topic" => self.ellipsoid_pose_topic = topic()?,
            "ellipsoid.enabled" => self.ellipsoid_enabled = boolean()?,
            "ellipsoid.rectified" => self.ellipsoid.rectified = boolean()?,
            "ellipsoid.target_frame" => self.ellipsoid_target_frame = frame()?,
            "ellipsoid.tf_frame" => self.ellipsoid_tf_frame = frame()?,
            "tf_topic" => self.tf_topic = topic()?,
            "tf_static_topic" => self.tf_static_topic = topic()?,
            "ellipsoid.window" | "ellipsoid.max_views" => {
                let n = match value {
                    ParamValue::Integer(i) if *i >= 3 => *i as usize,
                    _ => return Err(wrong("an integer ≥ 3")),
                };
                if name == "ellipsoid.window" {
                    self.ellipsoid.window = n;
                } else {
                    self.ellipsoid.max_views = n;
                }
            }
            "ellipsoid.rate"
            | "ellipsoid.pose_tolerance"
            | "ellipsoid.pose_history"
            | "ellipsoid.min_confidence"
            | "ellipsoid.robust_scale_px"
            | "ellipsoid.min_baseline_deg" => {
                let d = double()?;
                if !(d.is_finite() && d >= 0.0) {
                    return Err(invalid(&d.to_string(), "must be ≥ 0".into()));
                }
                match name {
                    "ellipsoid.rate" => {
                        self.ellipsoid.min_interval_ns =
                            if d > 0.0 { (1e9 / d).round() as u64 } else { 0 }
                    }
                    "ellipsoid.pose_tolerance" => {
                        // Rounded: 0.0157 s × 1e9 is 15 699 999.99… in binary floating point.
                        self.ellipsoid.pose_tolerance_ns = (d * 1e9).round() as u64
                    }
                    "ellipsoid.pose_history" => {
                        self.ellipsoid.pose_history_ns = (d * 1e9).round() as u64
                    }
                    "ellipsoid.min_confidence" if d > 1.0 => {
                        return Err(invalid(&d.to_string(), "must be in [0, 1]".into()));
                    }
                    "ellipsoid.min_confidence" => self.ellipsoid.min_confidence = d,
                    "ellipsoid.robust_scale_px" => self.ellipsoid.options.robust_scale_px = d,
                    _ => self.ellipsoid.options.min_baseline_deg = d,
                }
            }
            "ellipsoid.covariance_scale" => {
                // What makes a factor valid is the triangulation's (`Options::validate`: > 0).
                let d = double()?;
                let options = crate::triangulation::Options {
                    covariance_scale: d,
                    ..self.ellipsoid.options
                };
                options
                    .validate()
                    .map_err(|e| invalid(&d.to_string(), e.to_string()))?;
                self.ellipsoid.options = options;
            }
            "ellipsoid.known_dimensions" => {
                // `[]` (of any element type: YAML cannot tell) = unknown; else 3 lengths, m.
                let v: Vec<f64> = match value {
                    ParamValue::DoubleArray(v) => v.clone(),
                    ParamValue::IntegerArray(v) => v.iter().map(|&i| i as f64).collect(),
                    ParamValue::BoolArray(v) if v.is_empty() => Vec::new(),
                    ParamValue::StringArray(v) if v.is_empty() => Vec::new(),
                    _ => return Err(wrong("a double array")),
                };
                // The array's shape is this parameter's concern; what makes lengths valid is the
                // triangulation's (`Options::validate`), checked here before anything is set.
                let mut options = self.ellipsoid.options;
                options.known_dimensions = match v.as_slice() {
                    [] => None,
                    &[a, b, c] => Some([a, b, c]),
                    _ => {
                        return Err(invalid(
                            &format!("{v:?}"),
                            "must be [] or three lengths > 0 (m)".into(),
                        ));
                    }
                };
                options
                    .validate()
                    .map_err(|e| invalid(&format!("{v:?}"), e.to_string()))?;
                self.ellipsoid.options = options;
            }
            "adaptive_sigmas" => {
                let d = double()?;
                crate::pipeline::check_adaptive_sigmas(d)
                    .map_err(|e| invalid(&d.to_string(), e))?;
                self.adaptive_sigmas = d;
            }
            "marker_depth" => {
                let d = double()?;
                if !(d.is_finite() && d > 0.0) {
                    return Err(invalid(&d.to_string(), "must be > 0".into()));
                }
                self.marker_depth = d;
            }
            "use_sim_time" => {
                boolean()?;
            }
            _ => return Err(ParamsError::Unknown(name.to_string())),
        }
        Ok(())
    }

    /// The pipeline options these parameters select (node and replay build their pipeline
    /// from them, and a running node re-applies them after `ros2 param set`).
    pub fn pipeline_options(&self) -> crate::pipeline::PipelineOptions {
        crate::pipeline::PipelineOptions {
            resize: self.resize,
            confidence: self.confidence,
            truncation_aware: self.truncation_aware,
            adaptive_sigmas: self.adaptive_sigmas,
            flip_average: self.flip_average,
            ellipse_calibration: self.ellipse_calibration,
        }
    }

    /// All parameters with their current values, by ROS name (for declaring them on the node).
    pub fn to_parameters(&self) -> Vec<(String, ParamValue)> {
        let s = |v: &str| ParamValue::String(v.to_string());
        let mut v = vec![
            ("model_path".to_string(), s(&self.model_path)),
            ("image_topic".into(), s(&self.image_topic)),
            (
                "use_compressed".into(),
                ParamValue::Bool(self.use_compressed),
            ),
            ("compressed_topic".into(), s(&self.compressed_topic)),
            ("camera_info_topic".into(), s(&self.camera_info_topic)),
            ("pose_topic".into(), s(&self.pose_topic)),
            ("ellipse_topic".into(), s(&self.ellipse_topic)),
            ("debug_image_topic".into(), s(&self.debug_image_topic)),
            ("marker_topic".into(), s(&self.marker_topic)),
            ("image_marker_topic".into(), s(&self.image_marker_topic)),
            ("detections_topic".into(), s(&self.detections_topic)),
            ("detection_class_id".into(), s(&self.detection_class_id)),
            ("ground_truth_topic".into(), s(&self.ground_truth_topic)),
            ("diagnostics_topic".into(), s(&self.diagnostics_topic)),
            (
                "diagnostics.period".into(),
                ParamValue::Double(self.diagnostics_period),
            ),
            (
                "diagnostics.image_timeout".into(),
                ParamValue::Double(self.diagnostics_image_timeout),
            ),
            ("threads".into(), ParamValue::Integer(self.threads as i64)),
            (
                "execution_provider".into(),
                s(&self.execution_provider.to_string()),
            ),
            ("tensorrt.fp16".into(), ParamValue::Bool(self.tensorrt_fp16)),
            (
                "tensorrt.engine_cache_path".into(),
                s(&self.tensorrt_engine_cache_path),
            ),
            (
                "resize".into(),
                s(&self.resize.map(|r| r.to_string()).unwrap_or_default()),
            ),
            ("enabled".into(), ParamValue::Bool(self.enabled)),
            ("lifecycle".into(), ParamValue::Bool(self.lifecycle)),
            (
                "bond_heartbeat_period".into(),
                ParamValue::Double(self.bond_heartbeat_period),
            ),
            ("confidence".into(), ParamValue::Bool(self.confidence)),
            (
                "truncation_aware".into(),
                ParamValue::Bool(self.truncation_aware),
            ),
            (
                "adaptive_sigmas".into(),
                ParamValue::Double(self.adaptive_sigmas),
            ),
            ("flip_average".into(), ParamValue::Bool(self.flip_average)),
            (
                "ellipse_calibration".into(),
                ParamValue::Bool(self.ellipse_calibration),
            ),
            ("marker_depth".into(), ParamValue::Double(self.marker_depth)),
            ("ellipsoid_topic".into(), s(&self.ellipsoid_topic)),
            (
                "ellipsoid_marker_topic".into(),
                s(&self.ellipsoid_marker_topic),
            ),
            ("ellipsoid_pose_topic".into(), s(&self.ellipsoid_pose_topic)),
            (
                "ellipsoid.enabled".into(),
                ParamValue::Bool(self.ellipsoid_enabled),
            ),
            (
                "ellipsoid.rectified".into(),
                ParamValue::Bool(self.ellipsoid.rectified),
            ),
            (
                "ellipsoid.target_frame".into(),
                s(&self.ellipsoid_target_frame),
            ),
            ("ellipsoid.tf_frame".into(), s(&self.ellipsoid_tf_frame)),
            ("tf_topic".into(), s(&self.tf_topic)),
            ("tf_static_topic".into(), s(&self.tf_static_topic)),
            (
                "ellipsoid.window".into(),
                ParamValue::Integer(self.ellipsoid.window as i64),
            ),
            (
                "ellipsoid.max_views".into(),
                ParamValue::Integer(self.ellipsoid.max_views as i64),
            ),
            (
                "ellipsoid.rate".into(),
                ParamValue::Double(if self.ellipsoid.min_interval_ns > 0 {
                    1e9 / self.ellipsoid.min_interval_ns as f64
                } else {
                    0.0
                }),
            ),
            (
                "ellipsoid.pose_tolerance".into(),
                ParamValue::Double(self.ellipsoid.pose_tolerance_ns as f64 * 1e-9),
            ),
            (
                "ellipsoid.pose_history".into(),
                ParamValue::Double(self.ellipsoid.pose_history_ns as f64 * 1e-9),
            ),
            (
                "ellipsoid.min_confidence".into(),
                ParamValue::Double(self.ellipsoid.min_confidence),
            ),
            (
                "ellipsoid.min_baseline_deg".into(),
                ParamValue::Double(self.ellipsoid.options.min_baseline_deg),
            ),
            (
                "ellipsoid.robust_scale_px".into(),
                ParamValue::Double(self.ellipsoid.options.robust_scale_px),
            ),
            (
                "ellipsoid.covariance_scale".into(),
                ParamValue::Double(self.ellipsoid.options.covariance_scale),
            ),
            (
                "ellipsoid.known_dimensions".into(),
                ParamValue::DoubleArray(
                    self.ellipsoid
                        .options
                        .known_dimensions
                        .map_or_else(Vec::new, |d| d.to_vec()),
                ),
            ),
        ];
        for prefix in QOS_NAMES {
            let q = self.qos(prefix);
            v.push((format!("{prefix}.reliability"), s(q.reliability.as_str())));
            v.push((format!("{prefix}.durability"), s(q.durability.as_str())));
            v.push((
                format!("{prefix}.depth"),
                ParamValue::Integer(q.depth.into()),
            ));
        }
        v
    }

    /// Applies a parameter file for node `fq_name` (`/ns/name`).
    pub fn apply_file(&mut self, path: &Path, fq_name: &str) -> Result<(), ParamsError> {
        let text = std::fs::read_to_string(path).map_err(|source| ParamsError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        for (name, value) in
            parse_params_yaml(&text, fq_name).map_err(|reason| ParamsError::File {
                path: path.to_path_buf(),
                reason,
            })?
        {
            self.set(&name, &value).map_err(|e| ParamsError::File {
                path: path.to_path_buf(),
                reason: e.to_string(),
            })?;
        }
        Ok(())
    }

    /// Loads a parameter file for the node `gaussloc` in `/` (defaults for the rest).
    pub fn from_file(path: &Path) -> Result<Self, ParamsError> {
        let mut p = Self::default();
        p.apply_file(path, "/gaussloc")?;
        p.check()?;
        Ok(p)
    }

    /// The ONNX Runtime session options these parameters give (`threads`,
    /// `execution_provider`, `tensorrt.*`).
    pub fn inference_options(&self) -> crate::inference::InferenceOptions {
        crate::inference::InferenceOptions {
            threads: self.threads,
            execution_provider: self.execution_provider,
            tensorrt: crate::inference::TensorRtOptions {
                fp16: self.tensorrt_fp16,
                engine_cache: (!self.tensorrt_engine_cache_path.is_empty())
                    .then(|| PathBuf::from(&self.tensorrt_engine_cache_path)),
            },
        }
    }

    /// [`check_in`](Self::check_in) for a node in the root namespace `/` (as the replay
    /// resolves its topics).
    pub fn check(&self) -> Result<(), ParamsError> {
        self.check_in("/")
    }

    /// What no single parameter's check can see, for a node in `namespace`: the estimate's TF
    /// frame must not be the target frame it is published in (a frame cannot be its own parent:
    /// tf2 would refuse the broadcast), and no two topic parameters may name one topic (below).
    pub fn check_in(&self, namespace: &str) -> Result<(), ParamsError> {
        if !self.ellipsoid_tf_frame.is_empty()
            && self.ellipsoid_tf_frame == self.ellipsoid_target_frame
        {
            return Err(ParamsError::Invalid {
                name: "ellipsoid.tf_frame".into(),
                value: self.ellipsoid_tf_frame.clone(),
                reason: "it is also ellipsoid.target_frame, the frame the estimate is in".into(),
            });
        }
        // Two parameters naming one topic: an input shared with anything else has its messages
        // taken for the other's (camera_info_topic set to the image topic had every image
        // refused as a bad CameraInfo) or fed back (an output into the image topic); two
        // outputs may share a topic only if they are of one type (the ellipse's and the
        // ellipsoid's RViz markers on one `/visualization_marker`, told apart by their
        // namespaces). Names are compared as resolved in the node's namespace (`image` and
        // `/image` are one topic in `/`). The ground truth is read from recordings only, so it
        // clashes only with the other inputs.
        #[derive(PartialEq)]
        enum Use {
            Input,
            GroundTruth,
            Output(&'static str),
        }
        let mut topics = vec![
            ("image_topic", &self.image_topic, Use::Input),
            ("camera_info_topic", &self.camera_info_topic, Use::Input),
            ("pose_topic", &self.pose_topic, Use::Input),
            (
                "ground_truth_topic",
                &self.ground_truth_topic,
                Use::GroundTruth,
            ),
            ("tf_topic", &self.tf_topic, Use::Input),
            ("tf_static_topic", &self.tf_static_topic, Use::Input),
            (
                "ellipse_topic",
                &self.ellipse_topic,
                Use::Output("GaussianEllipse"),
            ),
            (
                "debug_image_topic",
                &self.debug_image_topic,
                Use::Output("Image"),
            ),
            ("marker_topic", &self.marker_topic, Use::Output("Marker")),
            (
                "image_marker_topic",
                &self.image_marker_topic,
                Use::Output("ImageMarker"),
            ),
            (
                "detections_topic",
                &self.detections_topic,
                Use::Output("Detection2DArray"),
            ),
            (
                "ellipsoid_topic",
                &self.ellipsoid_topic,
                Use::Output("EllipsoidEstimate"),
            ),
            (
                "ellipsoid_marker_topic",
                &self.ellipsoid_marker_topic,
                Use::Output("Marker"),
            ),
            (
                "ellipsoid_pose_topic",
                &self.ellipsoid_pose_topic,
                Use::Output("PoseWithCovarianceStamped"),
            ),
            (
                "diagnostics_topic",
                &self.diagnostics_topic,
                Use::Output("DiagnosticArray"),
            ),
        ];
        if self.use_compressed {
            topics.insert(1, ("compressed_topic", &self.compressed_topic, Use::Input));
        }
        let resolved: Vec<String> = topics
            .iter()
            .map(|(_, t, _)| fully_qualified(namespace, t))
            .collect();
        for (i, (name, topic, this)) in topics.iter().enumerate() {
            let clash = topics[..i]
                .iter()
                .zip(&resolved)
                .find(|((_, _, other), t)| {
                    **t == resolved[i]
                        && match (this, other) {
                            (Use::Output(a), Use::Output(b)) => a != b,
                            (Use::GroundTruth, Use::Output(_))
                            | (Use::Output(_), Use::GroundTruth) => false,
                            _ => true,
                        }
                });
            if let Some(((other, given, _), _)) = clash {
                let both = if given == topic && **topic == resolved[i] {
                    String::new()
                } else {
                    format!(" ({given:?}; both are {})", resolved[i])
                };
                return Err(ParamsError::Invalid {
                    name: (*name).into(),
                    value: (*topic).clone(),
                    reason: format!(
                        "it is also {other}{both}: the two would take each other's messages"
                    ),
                });
            }
        }
        Ok(())
    }

    /// The parameters with the node's topic remaps applied: the topics it opens.
    pub fn wired(&self, names: &NodeNames) -> NodeParams {
        let mut wired = self.clone();
        wired.remap_topics(&names.topic_remaps, &names.namespace);
        wired
    }

    /// [`check_in`](Self::check_in) for the node `names`, of the parameters as set and as
    /// [`wired`](Self::wired): a remap can make two topics one.
    pub fn check_for(&self, names: &NodeNames) -> Result<(), ParamsError> {
        self.check_in(&names.namespace)?;
        if !names.topic_remaps.is_empty() {
            self.wired(names).check_in(&names.namespace)?;
        }
        Ok(())
    }

    /// Applies topic remaps (`FROM:=TO`) to the topic parameters of a node in `namespace`:
    /// a rule applies to a topic when both resolve to one name (as ROS 2 matches them: the
    /// rule `image:=/cam0/image` remaps the parameter `/image` of a node in `/`), and the
    /// first rule that applies is used, once (as rcl: `a:=b b:=c` remaps `a` to `b`).
    pub fn remap_topics(&mut self, remaps: &[(String, String)], namespace: &str) {
        for topic in [
            &mut self.image_topic,
            &mut self.compressed_topic,
            &mut self.camera_info_topic,
            &mut self.pose_topic,
            &mut self.ellipse_topic,
            &mut self.debug_image_topic,
            &mut self.marker_topic,
            &mut self.image_marker_topic,
            &mut self.detections_topic,
            &mut self.ground_truth_topic,
            &mut self.ellipsoid_topic,
            &mut self.ellipsoid_marker_topic,
            &mut self.ellipsoid_pose_topic,
            &mut self.diagnostics_topic,
            &mut self.tf_topic,
            &mut self.tf_static_topic,
        ] {
            let resolved = fully_qualified(namespace, topic);
            if let Some((_, to)) = remaps
                .iter()
                .find(|(from, _)| fully_qualified(namespace, from) == resolved)
            {
                *topic = to.clone();
            }
        }
    }
}

/// A `__ns` rule's namespace as the node takes it, by rcl's rule for it: fully qualified (a
/// leading `/`: rcl refuses `chaser` with "Namespace not remapped to a fully qualified
/// name"), one trailing `/` allowed and dropped (`/chaser/` is `/chaser`), each part a
/// [`valid_node_name`]; `None` otherwise.
fn normalized_namespace(ns: &str) -> Option<String> {
    let inner = ns.strip_prefix('/').filter(|rest| !rest.starts_with('/'))?;
    let inner = inner.strip_suffix('/').unwrap_or(inner);
    if !inner.is_empty() && !inner.split('/').all(valid_node_name) {
        return None;
    }
    Some(format!("/{inner}"))
}

/// A node name or namespace token: ASCII letters, digits and `_`, not starting with a digit.
fn valid_node_name(s: &str) -> bool {
    let mut c = s.chars();
    c.next()
        .is_some_and(|f| f.is_ascii_alphabetic() || f == '_')
        && c.all(|ch| ch.is_ascii_alphanumeric() || ch == '_')
}

/// Whether `name` is a topic name the node can open, by the rules of ROS 2 (and of
/// ros2-client's `Name`, which would otherwise refuse it only when the node configures):
/// slash-separated tokens of ASCII letters, digits and `_`, each starting with a letter or `_`,
/// no `__`, no empty token (`//`, a trailing `/`), an optional leading `/`. A private name
/// (`~/x`) is not supported: the node's own name is not known where topics are resolved.
///
/// ```
/// use gaussloc::params::check_topic_name;
/// assert!(check_topic_name("/camera/image_raw").is_ok());
/// assert!(check_topic_name("camera/image_raw").is_ok());
/// for bad in ["", "/", "/camera/", "a//b", "a b", "image-raw", "/2d/image", "a__b", "~/ellipse"] {
///     assert!(check_topic_name(bad).is_err(), "{bad}");
/// }
/// ```
pub fn check_topic_name(name: &str) -> Result<(), String> {
    if name.starts_with('~') {
        return Err("a private (~) name, which is not supported: write the namespace out".into());
    }
    let relative = name.strip_prefix('/').unwrap_or(name);
    if relative.is_empty() {
        return Err("not a topic name (it is empty)".into());
    }
    for token in relative.split('/') {
        let why = if token.is_empty() {
            "an empty part (`//` or a trailing `/`)".to_string()
        } else if let Some(c) = token
            .chars()
            .find(|c| !(c.is_ascii_alphanumeric() || *c == '_'))
        {
            format!("the character {c:?} (a topic name has letters, digits, `_` and `/`)")
        } else if token.starts_with(|c: char| c.is_ascii_digit()) {
            format!("a part that starts with a digit ({token:?})")
        } else if token.contains("__") {
            format!("`__` ({token:?}), which ROS 2 reserves")
        } else {
            continue;
        };
        return Err(format!("not a topic name: {why}"));
    }
    Ok(())
}

/// A topic name as ROS 2 resolves it for a node in `namespace` (`/` or `/a/b`): an absolute
/// name as it is, a relative one under the namespace. (Private `~` names are refused by the
/// topic parameters.)
///
/// ```
/// use gaussloc::params::fully_qualified;
/// assert_eq!(fully_qualified("/", "camera/image_raw"), "/camera/image_raw");
/// assert_eq!(fully_qualified("/chaser", "camera/image_raw"), "/chaser/camera/image_raw");
/// assert_eq!(fully_qualified("/chaser", "/tf"), "/tf");
/// ```
pub fn fully_qualified(namespace: &str, topic: &str) -> String {
    if topic.starts_with('/') {
        topic.to_string()
    } else if namespace == "/" {
        format!("/{topic}")
    } else {
        format!("{namespace}/{topic}")
    }
}

/// Whether a parameter-file key applies to the node `fq_name` (`/ns/name`).
fn key_matches(key: &str, fq_name: &str) -> bool {
    let key = key.trim();
    if key == "/**" || key == "**" {
        return true;
    }
    let base = fq_name.rsplit('/').next().unwrap_or(fq_name);
    let ns = match fq_name.rfind('/') {
        Some(0) | None => "/",
        Some(i) => &fq_name[..i],
    };
    if key == fq_name || key == base {
        return true;
    }
    if let Some(rest) = key.strip_prefix("/**/") {
        return rest == base;
    }
    if let Some(prefix) = key.strip_suffix("/*") {
        let prefix = if prefix.is_empty() { "/" } else { prefix };
        return prefix == ns;
    }
    false
}

fn flatten(
    prefix: &str,
    v: &serde_yaml::Value,
    out: &mut Vec<(String, ParamValue)>,
) -> Result<(), String> {
    if let serde_yaml::Value::Mapping(m) = v {
        for (k, v) in m {
            let k = match k {
                serde_yaml::Value::String(s) => s.clone(),
                other => serde_yaml::to_string(other)
                    .map_err(|e| e.to_string())?
                    .trim()
                    .to_string(),
            };
            let name = if prefix.is_empty() {
                k
            } else {
                format!("{prefix}.{k}")
            };
            flatten(&name, v, out)?;
        }
        return Ok(());
    }
    match ParamValue::from_yaml(v) {
        Ok(Some(p)) => out.push((prefix.to_string(), p)),
        Ok(None) => {}
        Err(e) => return Err(format!("parameter {prefix:?}: {e}")),
    }
    Ok(())
}

/// The parameters a ROS 2 parameter file gives node `fq_name`, in application order
/// (wildcard entries first).
pub fn parse_params_yaml(text: &str, fq_name: &str) -> Result<Vec<(String, ParamValue)>, String> {
    let doc: serde_yaml::Value = serde_yaml::from_str(text).map_err(|e| e.to_string())?;
    let serde_yaml::Value::Mapping(top) = doc else {
        if doc.is_null() {
            return Ok(Vec::new());
        }
        return Err("expected a map of node names at the top level".into());
    };
    let mut wildcard = Vec::new();
    let mut specific = Vec::new();
    for (key, entry) in &top {
        let serde_yaml::Value::String(key) = key else {
            return Err("node names must be strings".into());
        };
        if !key_matches(key, fq_name) {
            continue;
        }
        let params = entry
            .get("ros__parameters")
            .ok_or_else(|| format!("entry {key:?} has no `ros__parameters` map"))?;
        let target = if key.trim_start_matches('/') == "**" {
            &mut wildcard
        } else {
            &mut specific
        };
        flatten("", params, target)?;
    }
    wildcard.extend(specific);
    Ok(wildcard)
}

/// The node's name and namespace after remapping, and the topic remaps that apply to it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeNames {
    /// Namespace (`/` or `/a/b`).
    pub namespace: String,
    /// Base name.
    pub name: String,
    /// The `-r` topic rules for this node, `(from, to)` in order: applied where the node
    /// opens its topics ([`NodeParams::wired`]), as rcl applies them when a publisher or
    /// subscription is created, so that the topic parameters keep their values (`ros2 param
    /// get image_topic` gives the name set, not the remapped one) and a value set later (on an
    /// unconfigured managed node) is remapped too.
    pub topic_remaps: Vec<(String, String)>,
}

impl NodeNames {
    /// The node's logger name, as rclcpp names it: the namespace and name joined by `.`
    /// (`chaser.loc` for `/chaser/loc`, `gaussloc` in `/`), for `--log-level NAME:=LEVEL`.
    pub fn logger_name(&self) -> String {
        let fq = self.fully_qualified();
        fq.strip_prefix('/').unwrap_or(&fq).replace('/', ".")
    }

    /// `/ns/name`.
    pub fn fully_qualified(&self) -> String {
        if self.namespace == "/" {
            format!("/{}", self.name)
        } else {
            format!("{}/{}", self.namespace, self.name)
        }
    }
}

/// A logger severity, as `--log-level` names it (rcl's names, in any case).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum LogSeverity {
    Debug,
    Info,
    Warn,
    Error,
    Fatal,
}

impl LogSeverity {
    /// `debug`, `info`, `warn`, `error` or `fatal`, in any case.
    pub fn parse(s: &str) -> Option<Self> {
        Some(match s.to_ascii_lowercase().as_str() {
            "debug" => Self::Debug,
            "info" => Self::Info,
            "warn" => Self::Warn,
            "error" => Self::Error,
            "fatal" => Self::Fatal,
            _ => return None,
        })
    }

    /// The `tracing` level that shows the same messages (`tracing` has no `fatal`).
    pub fn tracing_level(self) -> tracing::Level {
        match self {
            Self::Debug => tracing::Level::DEBUG,
            Self::Info => tracing::Level::INFO,
            Self::Warn => tracing::Level::WARN,
            Self::Error | Self::Fatal => tracing::Level::ERROR,
        }
    }
}

/// Parsed `--ros-args`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RosArgs {
    /// `--params-file` files, in order.
    pub params_files: Vec<PathBuf>,
    /// `-p` parameters, in order.
    pub params: Vec<(String, ParamValue)>,
    /// `-r` rules (`__ns`, `__node` and topic remaps), in order.
    pub remaps: Vec<RemapRule>,
    /// `--log-level [NAME:=]LEVEL` settings, in order: the logger name (`None`: the default
    /// level) and the severity (`None`: `unset`).
    pub log_levels: Vec<(Option<String>, Option<LogSeverity>)>,
    /// Arguments outside `--ros-args … --`.
    pub other: Vec<String>,
}

/// One `-r [NODE:]FROM:=TO` rule.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RemapRule {
    /// The node the rule is for (`NODE:`); `None`: every node.
    pub node: Option<String>,
    /// `__ns`, `__node` (`__name` is read as it) or a topic name.
    pub from: String,
    /// The replacement.
    pub to: String,
}

impl RemapRule {
    /// A `-r` value, `[node:][rostopic://|rosservice://]from:=to`, checked here whether or not
    /// it is the rule used, as rcl checks a rule when it parses it (`flag` names the option in
    /// the error).
    fn parse(rule: &str, flag: &str) -> Result<Self, ParamsError> {
        let (from, to) = split_assign(rule, flag)?;
        let bad = |why: String| ParamsError::RosArgs(format!("remap {rule}: {why}"));
        // A node-specific rule `node:from:=to` (a name has no `:` otherwise).
        let (node, from) = match from.find(':') {
            Some(i) if !from[i..].starts_with("://") => {
                let node = &from[..i];
                if !valid_node_name(node) {
                    return Err(bad(format!("{node:?} is not a node name")));
                }
                (Some(node.to_string()), from[i + 1..].to_string())
            }
            _ => (None, from),
        };
        let from = match from.strip_prefix("rostopic://").unwrap_or(&from) {
            "__name" => "__node".to_string(),
            other => other.to_string(),
        };
        let topics = |from: &str| {
            [from, to.as_str()].into_iter().try_for_each(|side| {
                check_topic_name(side).map_err(|why| bad(format!("{side:?} is {why}")))
            })
        };
        match from.as_str() {
            "__node" if !valid_node_name(&to) => {
                return Err(bad(format!("{to:?} is not a node name")));
            }
            "__ns" if normalized_namespace(&to).is_none() => {
                let why = if to.starts_with('/') {
                    ""
                } else {
                    " (it must start with \"/\")"
                };
                return Err(bad(format!(
                    "{to:?} is not a fully qualified namespace{why}"
                )));
            }
            "__node" | "__ns" => {}
            // A service rule: checked and kept, not applied (the node's services keep their
            // names; `unsupported_remaps` names it). Refusing it would stop the node for a
            // rule a launch file sets on a whole group.
            _ if from.starts_with("rosservice://") => topics(&from["rosservice://".len()..])?,
            // The same rule as a topic parameter's value, for both sides.
            _ => topics(&from)?,
        }
        Ok(Self { node, from, to })
    }

    fn applies_to(&self, node: &str) -> bool {
        self.node.as_deref().is_none_or(|n| n == node)
    }

    fn is_service(&self) -> bool {
        self.from.starts_with("rosservice://")
    }

    fn is_topic(&self) -> bool {
        !matches!(self.from.as_str(), "__ns" | "__node") && !self.is_service()
    }
}

fn split_assign(s: &str, flag: &str) -> Result<(String, String), ParamsError> {
    s.split_once(":=")
        .map(|(a, b)| (a.to_string(), b.to_string()))
        .filter(|(a, _)| !a.is_empty())
        .ok_or_else(|| ParamsError::RosArgs(format!("{flag} expects NAME:=VALUE, got {s:?}")))
}

/// A `-p NAME:=VALUE` assignment: the name and the value, parsed as YAML as ROS does
/// ([`ParamValue::parse`]).
///
/// ```
/// use gaussloc::params::{parse_param_assignment, ParamValue};
/// assert_eq!(
///     parse_param_assignment("adaptive_sigmas:=2.0").unwrap(),
///     ("adaptive_sigmas".to_string(), ParamValue::Double(2.0))
/// );
/// assert!(parse_param_assignment("threads=2").is_err());
/// ```
pub fn parse_param_assignment(text: &str) -> Result<(String, ParamValue), ParamsError> {
    let (name, v) = split_assign(text, "-p")?;
    let pv =
        ParamValue::parse(&v).map_err(|e| ParamsError::RosArgs(format!("-p {name}:={v}: {e}")))?;
    Ok((name, pv))
}

impl RosArgs {
    /// Parses a command line (without the program name); arguments outside `--ros-args`
    /// sections are kept in [`RosArgs::other`].
    pub fn parse(args: &[String]) -> Result<Self, ParamsError> {
        let mut r = Self::default();
        let mut i = 0;
        let mut in_ros = false;
        let value = |i: &mut usize, flag: &str| -> Result<String, ParamsError> {
            *i += 1;
            args.get(*i)
                .cloned()
                .ok_or_else(|| ParamsError::RosArgs(format!("{flag} needs a value")))
        };
        while i < args.len() {
            let a = args[i].as_str();
            if !in_ros {
                if a == "--ros-args" {
                    in_ros = true;
                } else {
                    r.other.push(a.to_string());
                }
                i += 1;
                continue;
            }
            match a {
                "--" => in_ros = false,
                "--ros-args" => {}
                "--params-file" => r.params_files.push(PathBuf::from(value(&mut i, a)?)),
                "-p" | "--param" => r.params.push(parse_param_assignment(&value(&mut i, a)?)?),
                "-r" | "--remap" => r.remaps.push(RemapRule::parse(&value(&mut i, a)?, a)?),
                "--log-level" => {
                    let arg = value(&mut i, a)?;
                    let (name, level) = match arg.split_once(":=") {
                        Some((name, level)) => (Some(name.to_string()), level),
                        None => (None, arg.as_str()),
                    };
                    let severity = match level.to_ascii_lowercase().as_str() {
                        "unset" => None,
                        other => Some(LogSeverity::parse(other).ok_or_else(|| {
                            ParamsError::RosArgs(format!(
                                "--log-level {arg}: {level:?} is not a level (debug, info, warn, \
                                 error, fatal or unset)"
                            ))
                        })?),
                    };
                    r.log_levels.push((name, severity));
                }
                "-e" | "--enclave" | "--log-config-file" => {
                    value(&mut i, a)?;
                }
                s if s.starts_with("--enable-") || s.starts_with("--disable-") => {}
                other => {
                    return Err(ParamsError::RosArgs(format!(
                        "unsupported argument {other:?}"
                    )));
                }
            }
            i += 1;
        }
        Ok(r)
    }

    /// The first rule for `from` that applies to `node`.
    fn first_rule(&self, from: &str, node: &str) -> Option<&RemapRule> {
        self.remaps
            .iter()
            .find(|r| r.from == from && r.applies_to(node))
    }

    /// The topic remaps that apply to the node `node` (its remapped name), in order.
    pub fn topic_remaps(&self, node: &str) -> Vec<(String, String)> {
        self.remaps
            .iter()
            .filter(|r| r.is_topic() && r.applies_to(node))
            .map(|r| (r.from.clone(), r.to.clone()))
            .collect()
    }

    /// The rules for the node `node` that are not applied (service remaps), as given, for a
    /// warning: the node's services keep their names.
    pub fn unsupported_remaps(&self, node: &str) -> Vec<String> {
        (self.remaps.iter())
            .filter(|r| r.is_service() && r.applies_to(node))
            .map(|r| match &r.node {
                Some(n) => format!("{n}:{}:={}", r.from, r.to),
                None => format!("{}:={}", r.from, r.to),
            })
            .collect()
    }

    /// The node's names (default base name `default_name`, namespace `/`), validated: the
    /// first `__node` rule for `default_name`, the name it is started as, then the first
    /// `__ns` rule for the name that gives (as rcl's `rcl_node_init` remaps the namespace
    /// with the remapped name).
    pub fn names(&self, default_name: &str) -> Result<NodeNames, ParamsError> {
        let name = self
            .first_rule("__node", default_name)
            .map_or_else(|| default_name.to_string(), |r| r.to.clone());
        if !valid_node_name(&name) {
            return Err(ParamsError::RosArgs(format!("invalid node name {name:?}")));
        }
        let ns = self
            .first_rule("__ns", &name)
            .map_or_else(|| "/".to_string(), |r| r.to.clone());
        let namespace = normalized_namespace(&ns)
            .ok_or_else(|| ParamsError::RosArgs(format!("invalid namespace {ns:?}")))?;
        let topic_remaps = self.topic_remaps(&name);
        Ok(NodeNames {
            namespace,
            name,
            topic_remaps,
        })
    }

    /// The severity of the node's logger, as rcutils finds it: the level set for its name
    /// ([`NodeNames::logger_name`], `chaser.loc`) or else for its nearest ancestor
    /// (`chaser`) by `--log-level NAME:=LEVEL`, else the default `--log-level LEVEL`; the last
    /// setting of a name counts, and `unset` leaves it to the next; `None` when none is given
    /// (ROS 2's default is `info`).
    pub fn log_level(&self, names: &NodeNames) -> Option<LogSeverity> {
        let last = |name: Option<&str>| {
            (self.log_levels.iter().rev())
                .find(|(n, _)| n.as_deref() == name)
                .and_then(|(_, severity)| *severity)
        };
        let logger = names.logger_name();
        let mut ancestor = logger.as_str();
        loop {
            if let Some(level) = last(Some(ancestor)) {
                return Some(level);
            }
            match ancestor.rsplit_once('.') {
                Some((parent, _)) => ancestor = parent,
                None => return last(None),
            }
        }
    }

    /// Defaults, then the parameter files in order, then `-p` values; checked as the node
    /// opens them, remapped ([`NodeParams::check_for`]). The topic remaps are kept in the
    /// names and applied where the topics are opened ([`NodeParams::wired`]).
    pub fn resolve(&self, default_name: &str) -> Result<(NodeParams, NodeNames), ParamsError> {
        let names = self.names(default_name)?;
        let fq = names.fully_qualified();
        let mut p = NodeParams::default();
        for f in &self.params_files {
            p.apply_file(f, &fq)?;
        }
        for (name, v) in &self.params {
            p.set(name, v)?;
        }
        p.check_for(&names)?;
        Ok((p, names))
    }
}

/// The parameters as a ROS 2 YAML file for node `name` (used by the docs and tests).
pub fn to_yaml(params: &NodeParams, name: &str) -> String {
    let mut out = format!("{name}:\n  ros__parameters:\n");
    let mut groups: BTreeMap<String, Vec<(String, ParamValue)>> = BTreeMap::new();
    for (k, v) in params.to_parameters() {
        match k.split_once('.') {
            Some((g, f)) => groups
                .entry(g.to_string())
                .or_default()
                .push((f.to_string(), v)),
            None => out.push_str(&format!("    {k}: {}\n", yaml_value(&v))),
        }
    }
    for (g, fields) in groups {
        out.push_str(&format!("    {g}:\n"));
        for (f, v) in fields {
            out.push_str(&format!("      {f}: {}\n", yaml_value(&v)));
        }
    }
    out
}

fn yaml_value(v: &ParamValue) -> String {
    match v {
        ParamValue::String(s) => format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\"")),
        ParamValue::Double(d) if d.fract() == 0.0 => format!("{d:.1}"),
        other => other.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::qos::{Durability, Reliability};

    fn args(s: &[&str]) -> Vec<String> {
        s.iter().map(|s| s.to_string()).collect()
    }

    /// The TensorRT options are start-up parameters that reach the session options; an empty
    /// cache path is no cache.
    #[test]
    fn tensorrt_parameters_reach_the_session_options() {
        let mut p = NodeParams::default();
        assert_eq!(
            p.inference_options().tensorrt,
            crate::inference::TensorRtOptions::default()
        );
        p.set("execution_provider", &ParamValue::String("tensorrt".into()))
            .unwrap();
        p.set("tensorrt.fp16", &ParamValue::Bool(true)).unwrap();
        p.set(
            "tensorrt.engine_cache_path",
            &ParamValue::String("/var/cache/gaussloc".into()),
        )
        .unwrap();
        let o = p.inference_options();
        assert_eq!(o.execution_provider, ExecutionProvider::TensorRt);
        assert!(o.tensorrt.fp16);
        assert_eq!(
            o.tensorrt.engine_cache.as_deref(),
            Some(Path::new("/var/cache/gaussloc"))
        );
        assert!(p.set("tensorrt.fp16", &ParamValue::Integer(1)).is_err());
        for name in ["tensorrt.fp16", "tensorrt.engine_cache_path"] {
            assert!(!is_runtime_parameter(name), "{name}");
        }
        let listed = p.to_parameters();
        assert!(listed.contains(&("tensorrt.fp16".to_string(), ParamValue::Bool(true))));
    }

    #[test]
    fn rectified_is_a_start_up_boolean_of_the_estimator() {
        let mut p = NodeParams::default();
        assert!(!p.ellipsoid.rectified);
        p.set("ellipsoid.rectified", &ParamValue::Bool(true))
            .unwrap();
        assert!(p.ellipsoid.rectified);
        assert!(
            p.set("ellipsoid.rectified", &ParamValue::Integer(1))
                .is_err()
        );
        // Start-up only: it describes `image_topic`, and the window's views were paired with
        // the camera model of the images they came from.
        assert!(!is_runtime_parameter("ellipsoid.rectified"));
        assert!(
            p.to_parameters()
                .contains(&("ellipsoid.rectified".to_string(), ParamValue::Bool(true)))
        );
    }

    /// Two parameters naming one topic are refused, naming both (`camera_info_topic` set to
    /// the image topic had every image refused as a bad CameraInfo), unless both are outputs of
    /// one type; the compressed topic unused clashes with nothing.
    #[test]
    fn two_parameters_may_not_name_one_topic() {
        let p = NodeParams::default();
        assert!(p.check().is_ok());
        for (name, value, other) in [
            ("camera_info_topic", "/camera/image_raw", "image_topic"),
            ("ground_truth_topic", "/camera/image_raw", "image_topic"),
            ("detections_topic", "/gaussloc/ellipse", "ellipse_topic"),
            ("tf_static_topic", "/tf", "tf_topic"),
        ] {
            let mut clash = p.clone();
            clash.set(name, &ParamValue::String(value.into())).unwrap();
            let e = clash.check().unwrap_err().to_string();
            assert!(
                e.contains(name) && e.contains(&format!("it is also {other}")),
                "{name}: {e}"
            );
        }
        let mut compressed = p.clone();
        compressed.compressed_topic = p.image_topic.clone();
        assert!(compressed.check().is_ok(), "unused, so no clash");
        compressed.use_compressed = true;
        let e = compressed.check().unwrap_err().to_string();
        assert!(
            e.contains("image_topic") && e.contains("compressed_topic"),
            "{e}"
        );
        // Two outputs of one type may share a topic (both RViz markers on one topic), and the
        // ground truth (read from recordings) an output's.
        let mut shared = p.clone();
        shared.marker_topic = "/visualization_marker".into();
        shared.ellipsoid_marker_topic = "/visualization_marker".into();
        shared.ground_truth_topic = p.ellipse_topic.clone();
        assert!(shared.check().is_ok());
    }

    /// Topic names are compared as ROS 2 resolves them: in `/`, `camera/camera_info` is the
    /// absolute `/camera/camera_info`; in `/chaser` it is not, but `/chaser/x` and `x` are one
    /// topic. A remap rule matches by resolved name too. Before, both were compared as given.
    #[test]
    fn topics_clash_and_remap_by_their_resolved_names() {
        let p = NodeParams::default();
        let mut relative = p.clone();
        relative.camera_info_topic = "camera/image_raw".into();
        let e = relative.check().unwrap_err().to_string();
        assert!(
            e.contains("camera_info_topic")
                && e.contains("it is also image_topic")
                && e.contains("both are /camera/image_raw"),
            "{e}"
        );
        assert!(
            relative.check_in("/chaser").is_ok(),
            "/chaser/camera/image_raw"
        );
        let mut chaser = p.clone();
        chaser.pose_topic = "/chaser/gaussloc/ellipse".into();
        chaser.ellipse_topic = "gaussloc/ellipse".into();
        assert!(chaser.check().is_ok());
        let e = chaser.check_in("/chaser").unwrap_err().to_string();
        assert!(
            e.contains("ellipse_topic") && e.contains("pose_topic"),
            "{e}"
        );
        // Through --ros-args: the namespace is the one the node gets.
        let ros = RosArgs::parse(&args(&[
            "--ros-args",
            "-r",
            "__ns:=/chaser",
            "-p",
            "pose_topic:=/chaser/pose",
            "-p",
            "camera_info_topic:=pose",
        ]))
        .unwrap();
        let e = ros.resolve("gaussloc").unwrap_err().to_string();
        assert!(e.contains("both are /chaser/pose"), "{e}");
        // A relative rule remaps the absolute default it resolves to (and not in /chaser).
        let remaps = [("camera/image_raw".to_string(), "/cam0/image".to_string())];
        let mut root = p.clone();
        root.remap_topics(&remaps, "/");
        assert_eq!(root.image_topic, "/cam0/image");
        let mut other = p.clone();
        other.remap_topics(&remaps, "/chaser");
        assert_eq!(other.image_topic, "/camera/image_raw");
        other.image_topic = "camera/image_raw".into();
        other.remap_topics(
            &[("/chaser/camera/image_raw".into(), "image".into())],
            "/chaser",
        );
        assert_eq!(other.image_topic, "image");
    }

    /// Remap rules as rcl applies them: the first rule that matches a name is used (a later
    /// `__node:=` or topic rule does not override an earlier one), once (`a:=b b:=c` gives
    /// `b`), and a `NODE:` rule only for that node — the name it is started as for `__node`,
    /// its remapped name for `__ns` and topics. Before, the last rule won and a `NODE:`
    /// prefix was dropped (another node's rule applied to this one). Every rule is checked
    /// when parsed, used or not; `rostopic://` is a topic rule, service rules are refused.
    #[test]
    fn remap_rules_first_match_and_node_prefix() {
        let resolve = |a: &[&str]| {
            let mut full = vec!["--ros-args"];
            full.extend_from_slice(a);
            let (p, names) = RosArgs::parse(&args(&full))
                .unwrap()
                .resolve("gaussloc")
                .unwrap();
            (p.wired(&names), names)
        };
        let (p, names) = resolve(&["-r", "__node:=first", "-r", "__node:=second"]);
        assert_eq!(names.name, "first");
        assert_eq!(p.image_topic, "/camera/image_raw");
        let (p, _) = resolve(&[
            "-r",
            "/camera/image_raw:=/cam0/image",
            "-r",
            "/camera/image_raw:=/cam1/image",
            "-r",
            "/cam0/image:=/cam2/image",
        ]);
        assert_eq!(p.image_topic, "/cam0/image");
        // Another node's rules do not apply; this node's do.
        let (p, names) = resolve(&[
            "-r",
            "other:__ns:=/elsewhere",
            "-r",
            "other:/camera/image_raw:=/wrong",
            "-r",
            "gaussloc:__ns:=/chaser",
        ]);
        assert_eq!(
            (names.namespace.as_str(), p.image_topic.as_str()),
            ("/chaser", "/camera/image_raw")
        );
        // __node matches the name the node is started as; __ns and topic rules its new name.
        let (p, names) = resolve(&[
            "-r",
            "gaussloc:__node:=loc",
            "-r",
            "gaussloc:__ns:=/wrong",
            "-r",
            "loc:__ns:=/chaser",
            "-r",
            "gaussloc:/camera/image_raw:=/wrong",
            "-r",
            "loc:rostopic:///camera/image_raw:=/cam0/image",
        ]);
        assert_eq!(
            (
                names.name.as_str(),
                names.namespace.as_str(),
                p.image_topic.as_str()
            ),
            ("loc", "/chaser", "/cam0/image")
        );
        let (_, names) = resolve(&["-r", "__ns:=/chaser/"]);
        assert_eq!(names.namespace, "/chaser");
        let (_, names) = resolve(&["-r", "__ns:=/"]);
        assert_eq!(names.namespace, "/");
        // Service rules are kept, not applied, and named for this node only (a launch
        // file's group-wide rule must not stop the node).
        let r = RosArgs::parse(&args(&[
            "--ros-args",
            "-r",
            "rosservice://reset_ellipsoid:=reset",
            "-r",
            "other:rosservice://x:=y",
            "-r",
            "rostopic:///camera/image_raw:=/cam0/image",
        ]))
        .unwrap();
        let (p, names) = r.resolve("gaussloc").unwrap();
        assert_eq!(p.wired(&names).image_topic, "/cam0/image");
        assert_eq!(
            r.unsupported_remaps(&names.name),
            ["rosservice://reset_ellipsoid:=reset"]
        );
        assert!(
            RosArgs::parse(&args(&["--ros-args", "-r", "rosservice://a-b:=c"]))
                .unwrap_err()
                .to_string()
                .contains("\"a-b\" is not a topic name")
        );
        for (rule, why) in [
            ("__node:=9x", "\"9x\" is not a node name"),
            ("other:__node:=a-b", "\"a-b\" is not a node name"),
            (
                "__ns:=/a//b",
                "\"/a//b\" is not a fully qualified namespace",
            ),
            // rcl refuses a relative namespace ("Namespace not remapped to a fully
            // qualified name"); before, `chaser` was taken as `/chaser`.
            (
                "__ns:=chaser",
                "\"chaser\" is not a fully qualified namespace (it must start with \"/\")",
            ),
            (
                "__ns:=chaser/",
                "\"chaser/\" is not a fully qualified namespace",
            ),
            (
                "__ns:=/chaser//",
                "\"/chaser//\" is not a fully qualified namespace",
            ),
            ("__ns:=//", "\"//\" is not a fully qualified namespace"),
        ] {
            let e = RosArgs::parse(&args(&["--ros-args", "-r", "__node:=ok", "-r", rule]))
                .unwrap_err()
                .to_string();
            assert!(e.contains(why), "{rule}: {e}");
        }
        let e = RosArgs::parse(&args(&["--ros-args", "-r", "9bad:image:=/x"]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("\"9bad\" is not a node name"), "{e}");
    }

    /// `--log-level LEVEL` sets the default, `NAME:=LEVEL` a logger, the node's (its rclcpp
    /// name, `chaser.loc` for `/chaser/loc`) winning over the default; the last setting of
    /// each counts, `unset` drops one; another logger's name changes nothing; a level that is
    /// none is refused by name.
    #[test]
    fn log_level_of_the_node_logger() {
        let level = |a: &[&str]| {
            let mut full = vec!["--ros-args"];
            full.extend_from_slice(a);
            let r = RosArgs::parse(&args(&full)).unwrap();
            r.log_level(&r.names("gaussloc").unwrap())
        };
        assert_eq!(level(&[]), None);
        assert_eq!(level(&["--log-level", "WARN"]), Some(LogSeverity::Warn));
        assert_eq!(
            level(&["--log-level", "debug", "--log-level", "error"]),
            Some(LogSeverity::Error)
        );
        assert_eq!(
            level(&["--log-level", "gaussloc:=debug", "--log-level", "error"]),
            Some(LogSeverity::Debug)
        );
        assert_eq!(level(&["--log-level", "rcl:=debug"]), None);
        assert_eq!(
            level(&["--log-level", "info", "--log-level", "gaussloc:=unset"]),
            Some(LogSeverity::Info)
        );
        let ns = [
            "-r",
            "__ns:=/chaser",
            "-r",
            "__node:=loc",
            "--log-level",
            "chaser.loc:=fatal",
        ];
        assert_eq!(level(&ns), Some(LogSeverity::Fatal));
        // The nearest ancestor's level, as rcutils: `chaser` for `chaser.loc`.
        let ancestor = [
            "-r",
            "__ns:=/chaser",
            "-r",
            "__node:=loc",
            "--log-level",
            "error",
            "--log-level",
            "chaser:=debug",
        ];
        assert_eq!(level(&ancestor), Some(LogSeverity::Debug));
        let unset = [&ancestor[..], &["--log-level", "chaser:=unset"]].concat();
        assert_eq!(level(&unset), Some(LogSeverity::Error));
        let other = [&ancestor[..4], &["--log-level", "chase:=fatal"]].concat();
        assert_eq!(level(&other), None);
        let e = RosArgs::parse(&args(&["--ros-args", "--log-level", "verbose"]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("\"verbose\" is not a level"), "{e}");
    }

    /// A topic name the node could not open is refused when it is set (it failed only when
    /// the node configured, in ros2-client's `Name`), on the command line as in a remap.
    #[test]
    fn topic_names_follow_the_ros_rules() {
        let mut p = NodeParams::default();
        for good in ["/camera/image_raw", "camera/image_raw", "/_x/y_2", "/a/B"] {
            p.set("image_topic", &ParamValue::String(good.into()))
                .unwrap();
            assert_eq!(p.image_topic, good);
        }
        for (bad, why) in [
            ("", "empty"),
            ("/", "empty"),
            ("/camera/", "empty part"),
            ("/a//b", "empty part"),
            ("/camera/image-raw", "'-'"),
            ("/camera/image raw", "' '"),
            ("/2d/image", "digit"),
            ("/a__b", "`__`"),
            ("~/ellipse", "private"),
        ] {
            let e = p
                .set("ellipse_topic", &ParamValue::String(bad.into()))
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("ellipse_topic") && e.contains(why),
                "{bad:?}: {e}"
            );
            let rule = format!("/gaussloc/ellipse:={bad}");
            let e = RosArgs::parse(&args(&["--ros-args", "-r", &rule]))
                .unwrap_err()
                .to_string();
            assert!(e.contains(why), "{bad:?}: {e}");
        }
        let e = RosArgs::parse(&args(&["--ros-args", "-r", "image-raw:=/cam0/image"]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("\"image-raw\" is not a topic name"), "{e}");
    }

    #[test]
    fn tf_parameters_are_start_up_frames_and_topics() {
        let mut p = NodeParams::default();
        assert_eq!(
            (
                p.ellipsoid_target_frame.as_str(),
                p.ellipsoid_tf_frame.as_str()
            ),
            ("", "")
        );
        assert_eq!(
            (p.tf_topic.as_str(), p.tf_static_topic.as_str()),
            ("/tf", "/tf_static")
        );
        // A leading slash is dropped, as tf2 stores frame ids.
        p.set(
            "ellipsoid.target_frame",
            &ParamValue::String("/target".into()),
        )
        .unwrap();
        assert_eq!(p.ellipsoid_target_frame, "target");
        p.set(
            "ellipsoid.tf_frame",
            &ParamValue::String("gaussloc_target".into()),
        )
        .unwrap();
        for (name, bad) in [
            ("ellipsoid.target_frame", ParamValue::String("a b".into())),
            ("ellipsoid.tf_frame", ParamValue::Bool(true)),
            ("tf_topic", ParamValue::String(String::new())),
        ] {
            let e = p.set(name, &bad).unwrap_err().to_string();
            assert!(e.contains(name), "{e}");
        }
        for name in [
            "ellipsoid.target_frame",
            "ellipsoid.tf_frame",
            "tf_topic",
            "tf_static_topic",
        ] {
            assert!(!is_runtime_parameter(name), "{name}");
        }
        assert!(p.check().is_ok());
        // The estimate's frame cannot be the frame it is in, nor /tf the static topic.
        let mut same = p.clone();
        same.ellipsoid_tf_frame = "target".into();
        let e = same.check().unwrap_err().to_string();
        assert!(
            e.contains("ellipsoid.tf_frame") && e.contains("target_frame"),
            "{e}"
        );
        let ros = RosArgs::parse(&args(&[
            "--ros-args",
            "-p",
            "ellipsoid.target_frame:=target",
            "-p",
            "ellipsoid.tf_frame:=/target",
        ]))
        .unwrap();
        assert!(ros.resolve("gaussloc").is_err());
        let mut topics = p.clone();
        topics.remap_topics(&[("/tf_static".into(), "/tf".into())], "/");
        assert!(
            topics
                .check()
                .unwrap_err()
                .to_string()
                .contains("tf_static_topic")
        );
        let listed = p.to_parameters();
        assert!(listed.contains(&(
            "ellipsoid.target_frame".to_string(),
            ParamValue::String("target".into())
        )));
        assert!(listed.contains(&(
            "ellipsoid.tf_frame".to_string(),
            ParamValue::String("gaussloc_target".into())
        )));
    }

    /// The topic parameters keep the names set; the remaps apply where the node opens them
    /// (`wired`), as rcl applies them when a subscription is made: a value set after start-up
    /// (an unconfigured managed node's `ros2 param set`) is remapped too, and a remap that makes
    /// two topics one is refused as the command line refuses two equal names. Before, the
    /// remaps were written into the parameters at start-up: `ros2 param get` showed the
    /// remapped name and a later value was not remapped.
    #[test]
    fn remaps_apply_where_the_topics_are_opened() {
        let ros = RosArgs::parse(&args(&[
            "--ros-args",
            "-r",
            "__ns:=/chaser",
            "-r",
            "cam1/image:=/cam1/image_rect",
        ]))
        .unwrap();
        let (mut p, names) = ros.resolve("gaussloc").unwrap();
        assert_eq!(p.wired(&names).image_topic, "/camera/image_raw");
        p.set("image_topic", &ParamValue::String("cam1/image".into()))
            .unwrap();
        assert_eq!(p.image_topic, "cam1/image");
        assert!(p.check_for(&names).is_ok());
        assert_eq!(p.wired(&names).image_topic, "/cam1/image_rect");
        // The ellipse topic remapped onto the image topic: one topic, refused by name.
        let clash = RosArgs::parse(&args(&[
            "--ros-args",
            "-r",
            "/gaussloc/ellipse:=/camera/image_raw",
        ]))
        .unwrap();
        let e = clash.resolve("gaussloc").unwrap_err().to_string();
        assert!(
            e.contains("ellipse_topic") && e.contains("image_topic"),
            "{e}"
        );
        assert!(NodeParams::default().check_in("/").is_ok());
    }

    #[test]
    fn durations_in_seconds_round_to_the_nearest_nanosecond() {
        let mut p = NodeParams::default();
        // 0.0157 × 1e9 = 15 699 999.999…: truncated, a pose exactly 15.7 ms away was refused.
        p.set("ellipsoid.pose_tolerance", &ParamValue::Double(0.0157))
            .unwrap();
        assert_eq!(p.ellipsoid.pose_tolerance_ns, 15_700_000);
        p.set("ellipsoid.pose_history", &ParamValue::Double(2.3))
            .unwrap();
        assert_eq!(p.ellipsoid.pose_history_ns, 2_300_000_000);
        p.set("ellipsoid.rate", &ParamValue::Double(3.0)).unwrap();
        assert_eq!(p.ellipsoid.min_interval_ns, 333_333_333);
    }

    #[test]
    fn diagnostics_parameters() {
        let mut p = NodeParams::default();
        assert_eq!(
            (
                p.diagnostics_topic.as_str(),
                p.diagnostics_period,
                p.diagnostics_image_timeout
            ),
            ("/diagnostics", 1.0, 5.0)
        );
        assert_eq!(p.diagnostics_qos, QosSpec::reliable(10));
        p.set("diagnostics.period", &ParamValue::Integer(0))
            .unwrap();
        assert_eq!(p.diagnostics_period, 0.0, "0 turns the reports off");
        p.set("diagnostics.image_timeout", &ParamValue::Double(0.5))
            .unwrap();
        assert_eq!(p.diagnostics_image_timeout, 0.5);
        for (name, bad) in [
            ("diagnostics.period", -1.0),
            ("diagnostics.period", f64::NAN),
            ("diagnostics.period", 1e-12), // would round to "off"
            ("diagnostics.period", 1e20),  // would not fit a Duration
            ("diagnostics.image_timeout", 0.0),
            ("diagnostics.image_timeout", f64::INFINITY),
            ("diagnostics.image_timeout", 1e20),
        ] {
            let e = p.set(name, &ParamValue::Double(bad)).unwrap_err();
            assert!(e.to_string().contains(name), "{e}");
        }
        assert_eq!(
            (p.diagnostics_period, p.diagnostics_image_timeout),
            (0.0, 0.5)
        );
        assert!(is_runtime_parameter("diagnostics.period"));
        assert!(is_runtime_parameter("diagnostics.image_timeout"));
        assert!(!is_runtime_parameter("diagnostics_topic"));
        p.set("diagnostics_qos.depth", &ParamValue::Integer(1))
            .unwrap();
        assert_eq!(p.diagnostics_qos.depth, 1);
        assert!(
            p.set("diagnostics_topic", &ParamValue::String("a b".into()))
                .is_err()
        );
    }

    #[test]
    fn adaptive_sigmas_is_a_checked_double() {
        let mut p = NodeParams::default();
        assert_eq!(p.adaptive_sigmas, crate::pipeline::DEFAULT_ADAPTIVE_SIGMAS);
        p.set("adaptive_sigmas", &ParamValue::Double(0.0)).unwrap();
        assert_eq!(p.adaptive_sigmas, 0.0);
        p.set("adaptive_sigmas", &ParamValue::Integer(2)).unwrap();
        assert_eq!(p.adaptive_sigmas, 2.0);
        for bad in [0.2, -1.0, f64::NAN, f64::INFINITY] {
            let e = p
                .set("adaptive_sigmas", &ParamValue::Double(bad))
                .unwrap_err();
            assert!(e.to_string().contains("adaptive_sigmas"), "{e}");
        }
        assert!(p.set("adaptive_sigmas", &ParamValue::Bool(true)).is_err());
        assert_eq!(p.adaptive_sigmas, 2.0, "a refused value changes nothing");
        assert!(is_runtime_parameter("adaptive_sigmas"));
        assert!(
            p.to_parameters()
                .iter()
                .any(|(n, v)| n == "adaptive_sigmas" && *v == ParamValue::Double(2.0))
        );
    }

    #[test]
    fn flip_average_is_a_runtime_boolean_that_reaches_the_pipeline() {
        let mut p = NodeParams::default();
        assert!(!p.flip_average && !p.pipeline_options().flip_average);
        p.set("flip_average", &ParamValue::Bool(true)).unwrap();
        assert!(p.pipeline_options().flip_average);
        assert!(p.set("flip_average", &ParamValue::Integer(1)).is_err());
        assert!(p.flip_average, "a refused value changes nothing");
        assert!(is_runtime_parameter("flip_average"));
        assert!(
            p.to_parameters()
                .iter()
                .any(|(n, v)| n == "flip_average" && *v == ParamValue::Bool(true))
        );
    }

    #[test]
    fn enabled_is_a_runtime_boolean() {
        let mut p = NodeParams::default();
        assert!(p.enabled);
        p.set("enabled", &ParamValue::Bool(false)).unwrap();
        assert!(!p.enabled);
        assert!(p.set("enabled", &ParamValue::Integer(1)).is_err());
        assert!(!p.enabled, "a refused value changes nothing");
        assert!(is_runtime_parameter("enabled"));
        assert!(
            p.to_parameters()
                .iter()
                .any(|(n, v)| n == "enabled" && *v == ParamValue::Bool(false))
        );
    }

    #[test]
    fn lifecycle_is_a_start_up_boolean() {
        let mut p = NodeParams::default();
        assert!(!p.lifecycle);
        p.set("lifecycle", &ParamValue::Bool(true)).unwrap();
        assert!(p.lifecycle);
        assert!(
            p.set("lifecycle", &ParamValue::String("yes".into()))
                .is_err()
        );
        assert!(!is_runtime_parameter("lifecycle"));
        assert_eq!(p.bond_heartbeat_period, 0.1);
        p.set("bond_heartbeat_period", &ParamValue::Double(0.0))
            .unwrap();
        assert_eq!(p.bond_heartbeat_period, 0.0, "0 turns the bond off");
        for bad in [-0.1, 0.001, 60.0, f64::NAN] {
            assert!(
                p.set("bond_heartbeat_period", &ParamValue::Double(bad))
                    .is_err(),
                "{bad}"
            );
        }
        assert_eq!(
            p.bond_heartbeat_period, 0.0,
            "a refused value changes nothing"
        );
        assert!(
            p.to_parameters()
                .iter()
                .any(|(n, v)| n == "lifecycle" && *v == ParamValue::Bool(true))
        );
    }

    #[test]
    fn ellipse_calibration_is_a_runtime_boolean_that_reaches_the_pipeline() {
        let mut p = NodeParams::default();
        assert!(p.ellipse_calibration && p.pipeline_options().ellipse_calibration);
        p.set("ellipse_calibration", &ParamValue::Bool(false))
            .unwrap();
        assert!(!p.pipeline_options().ellipse_calibration);
        assert!(
            p.set("ellipse_calibration", &ParamValue::String("on".into()))
                .is_err()
        );
        assert!(!p.ellipse_calibration, "a refused value changes nothing");
        assert!(is_runtime_parameter("ellipse_calibration"));
        assert!(
            p.to_parameters()
                .iter()
                .any(|(n, v)| n == "ellipse_calibration" && *v == ParamValue::Bool(false))
        );
    }

    #[test]
    fn truncation_aware_is_a_boolean_parameter() {
        let mut p = NodeParams::default();
        assert!(p.truncation_aware);
        p.set("truncation_aware", &ParamValue::Bool(false)).unwrap();
        assert!(!p.truncation_aware);
        assert!(p.set("truncation_aware", &ParamValue::Integer(1)).is_err());
        assert!(
            p.to_parameters()
                .iter()
                .any(|(n, v)| n == "truncation_aware" && *v == ParamValue::Bool(false))
        );
    }

    #[test]
    fn yaml_file_wildcard_then_node() {
        let text = r#"
/**:
  ros__parameters:
    threads: 4
    image_topic: /wild
gaussloc:
  ros__parameters:
    image_topic: /cam/image
    use_compressed: true
    image_qos:
      reliability: reliable
      depth: 1
other_node:
  ros__parameters:
    threads: 9
"#;
        let list = parse_params_yaml(text, "/gaussloc").unwrap();
        let mut p = NodeParams::default();
        for (k, v) in &list {
            p.set(k, v).unwrap();
        }
        assert_eq!(p.threads, 4);
        assert_eq!(p.image_topic, "/cam/image");
        assert!(p.use_compressed);
        assert_eq!(p.image_qos.reliability, Reliability::Reliable);
        assert_eq!(p.image_qos.durability, Durability::Volatile);
        assert_eq!(p.image_qos.depth, 1);
    }

    /// Every run-time parameter is a declared parameter that `set` accepts (a typo in the list
    /// would make it silently unsettable), and start-up ones are not in it.
    #[test]
    fn runtime_parameters_are_declared_and_settable() {
        let declared: std::collections::BTreeMap<String, ParamValue> =
            NodeParams::default().to_parameters().into_iter().collect();
        for name in RUNTIME_PARAMETERS {
            let value = declared
                .get(*name)
                .unwrap_or_else(|| panic!("{name} not declared"));
            NodeParams::default().set(name, value).unwrap();
        }
        let mut p = NodeParams::default();
        p.set("ellipsoid.robust_scale_px", &ParamValue::Double(0.0))
            .unwrap();
        assert_eq!(p.ellipsoid.options.robust_scale_px, 0.0);
        assert!(
            p.set("ellipsoid.robust_scale_px", &ParamValue::Double(-1.0))
                .is_err()
        );
        // The covariance factor: > 0, applied to the triangulation's options.
        p.set("ellipsoid.covariance_scale", &ParamValue::Double(25.0))
            .unwrap();
        assert_eq!(p.ellipsoid.options.covariance_scale, 25.0);
        for bad in [0.0, -2.0, f64::NAN, f64::INFINITY] {
            let err = p
                .set("ellipsoid.covariance_scale", &ParamValue::Double(bad))
                .unwrap_err()
                .to_string();
            assert!(err.contains("ellipsoid.covariance_scale"), "{err}");
        }
        assert_eq!(p.ellipsoid.options.covariance_scale, 25.0);
        assert!(
            p.set("ellipsoid.covariance_scale", &ParamValue::Integer(4))
                .is_ok_and(|()| p.ellipsoid.options.covariance_scale == 4.0)
        );
        // The known dimensions: `[]` (also as YAML's untyped empty list) or three lengths.
        p.set(
            "ellipsoid.known_dimensions",
            &ParamValue::DoubleArray(vec![0.8, 0.75, 0.32]),
        )
        .unwrap();
        assert_eq!(
            p.ellipsoid.options.known_dimensions,
            Some([0.8, 0.75, 0.32])
        );
        p.set(
            "ellipsoid.known_dimensions",
            &ParamValue::IntegerArray(vec![1, 2, 3]),
        )
        .unwrap();
        assert_eq!(p.ellipsoid.options.known_dimensions, Some([1.0, 2.0, 3.0]));
        p.set("ellipsoid.known_dimensions", &ParamValue::BoolArray(vec![]))
            .unwrap();
        assert_eq!(p.ellipsoid.options.known_dimensions, None);
        for bad in [
            ParamValue::DoubleArray(vec![0.8, 0.75]),
            ParamValue::DoubleArray(vec![0.8, -0.75, 0.32]),
            ParamValue::DoubleArray(vec![0.8, f64::NAN, 0.32]),
            ParamValue::Double(0.8),
        ] {
            assert!(p.set("ellipsoid.known_dimensions", &bad).is_err(), "{bad}");
        }
        assert_eq!(p.ellipsoid.options.known_dimensions, None);
        for name in [
            "model_path",
            "image_topic",
            "threads",
            "image_qos.depth",
            "ellipsoid.window",
        ] {
            assert!(!is_runtime_parameter(name), "{name}");
        }
    }

    #[test]
    fn key_matching() {
        assert!(key_matches("/**", "/a/gaussloc"));
        assert!(key_matches("gaussloc", "/a/gaussloc"));
        assert!(key_matches("/a/gaussloc", "/a/gaussloc"));
        assert!(!key_matches("/b/gaussloc", "/a/gaussloc"));
        assert!(key_matches("/**/gaussloc", "/a/gaussloc"));
        assert!(key_matches("/a/*", "/a/gaussloc"));
        assert!(!key_matches("other", "/gaussloc"));
    }

    #[test]
    fn ros_args_subset() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("p.yaml");
        std::fs::write(
            &f,
            "/**:\n  ros__parameters:\n    threads: 3\n    marker_depth: 5\n    resize: stretch\n",
        )
        .unwrap();
        let a = args(&[
            "extra",
            "--ros-args",
            "-p",
            "threads:=1",
            "--params-file",
            f.to_str().unwrap(),
            "-r",
            "__ns:=/chaser/",
            "-r",
            "__node:=loc",
            "-r",
            "/camera/image_raw:=/cam0/image",
            "-p",
            "execution_provider:=cpu",
            "--log-level",
            "debug",
            "--",
            "tail",
        ]);
        let r = RosArgs::parse(&a).unwrap();
        assert_eq!(r.other, vec!["extra", "tail"]);
        let (p, names) = r.resolve("gaussloc").unwrap();
        // -p wins over the file, regardless of order.
        assert_eq!(p.threads, 1);
        assert_eq!(p.marker_depth, 5.0);
        assert_eq!(p.resize, Some(ResizeMode::Stretch));
        // The parameter keeps the name set (`ros2 param get` shows it); the node opens the
        // remapped one, as rcl remaps where a subscription is created.
        assert_eq!(p.image_topic, "/camera/image_raw");
        assert_eq!(p.wired(&names).image_topic, "/cam0/image");
        assert_eq!(names.fully_qualified(), "/chaser/loc");
        assert_eq!(r.log_levels, vec![(None, Some(LogSeverity::Debug))]);
        assert_eq!(r.log_level(&names), Some(LogSeverity::Debug));
    }

    #[test]
    fn every_topic_parameter_is_remapped() {
        // `-r FROM:=TO` reaches every topic the node uses, inputs and outputs alike.
        let defaults = NodeParams::default();
        let topics = |p: &NodeParams| {
            [
                &p.image_topic,
                &p.compressed_topic,
                &p.camera_info_topic,
                &p.pose_topic,
                &p.ellipse_topic,
                &p.debug_image_topic,
                &p.marker_topic,
                &p.image_marker_topic,
                &p.detections_topic,
                &p.ground_truth_topic,
                &p.ellipsoid_topic,
                &p.ellipsoid_marker_topic,
                &p.ellipsoid_pose_topic,
                &p.diagnostics_topic,
                &p.tf_topic,
                &p.tf_static_topic,
            ]
            .map(String::clone)
        };
        // Every string parameter whose name ends in `_topic` is in the list above.
        let named = defaults
            .to_parameters()
            .into_iter()
            .filter(|(name, _)| name.ends_with("_topic"))
            .count();
        assert_eq!(named, topics(&defaults).len());
        let remaps: Vec<(String, String)> = topics(&defaults)
            .iter()
            .map(|t| (t.clone(), format!("/chaser{t}")))
            .collect();
        let mut p = defaults.clone();
        p.remap_topics(&remaps, "/");
        for (before, after) in topics(&defaults).iter().zip(topics(&p)) {
            assert_eq!(after, format!("/chaser{before}"));
        }
    }

    #[test]
    fn errors() {
        let bad =
            |a: &[&str]| RosArgs::parse(&args(a)).and_then(|r| r.resolve("gaussloc").map(|_| ()));
        assert!(matches!(
            bad(&["--ros-args", "-p"]),
            Err(ParamsError::RosArgs(_))
        ));
        assert!(matches!(
            bad(&["--ros-args", "-p", "threads"]),
            Err(ParamsError::RosArgs(_))
        ));
        assert!(matches!(
            bad(&["--ros-args", "--frobnicate"]),
            Err(ParamsError::RosArgs(_))
        ));
        assert!(matches!(
            bad(&["--ros-args", "-p", "nope:=1"]),
            Err(ParamsError::Unknown(_))
        ));
        assert!(matches!(
            bad(&["--ros-args", "-p", "threads:=abc"]),
            Err(ParamsError::WrongType { .. })
        ));
        assert!(matches!(
            bad(&["--ros-args", "-p", "image_qos.reliability:=sometimes"]),
            Err(ParamsError::Invalid { .. })
        ));
        assert!(matches!(
            bad(&["--ros-args", "-p", "execution_provider:=npu"]),
            Err(ParamsError::Invalid { .. })
        ));
        // Output topics are topic names too (an empty one would fail only at start-up).
        for name in [
            "image_marker_topic",
            "detections_topic",
            "ellipsoid_topic",
            "ellipsoid_marker_topic",
            "ellipsoid_pose_topic",
        ] {
            assert!(matches!(
                bad(&["--ros-args", "-p", &format!("{name}:=''")]),
                Err(ParamsError::Invalid { .. })
            ));
        }
        assert!(matches!(
            bad(&["--ros-args", "-r", "/gaussloc/ellipsoid_pose:="]),
            Err(ParamsError::RosArgs(_))
        ));
        assert!(matches!(
            bad(&["--ros-args", "-r", "__node:=9x"]),
            Err(ParamsError::RosArgs(_))
        ));
        assert!(matches!(
            bad(&["--ros-args", "--params-file", "/nonexistent.yaml"]),
            Err(ParamsError::Io { .. })
        ));
    }

    #[test]
    fn yaml_round_trip() {
        let p = NodeParams {
            threads: 2,
            resize: Some(ResizeMode::Letterbox),
            ellipse_qos: QosSpec::reliable(3).with_durability(Durability::TransientLocal),
            ..Default::default()
        };
        let text = to_yaml(&p, "gaussloc");
        let mut q = NodeParams::default();
        for (k, v) in parse_params_yaml(&text, "/gaussloc").unwrap() {
            q.set(&k, &v).unwrap();
        }
        assert_eq!(p, q);
    }
}
