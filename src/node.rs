//! The ROS 2 node (ros2-client on RustDDS): images in, `gaussloc_msgs/GaussianEllipse` out.
//!
//! * **DDS set-up**: `ROS_DOMAIN_ID` (default 0) selects the domain;
//!   `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST` or `ROS_LOCALHOST_ONLY=1` restricts the
//!   participant to the loopback interface ([`DdsEnv::from_env`]). ros2-client reads neither, so
//!   the node builds the `DomainParticipant` itself.
//! * **Parameters** ([`crate::params::NodeParams`]) are declared on the node, so `ros2 param
//!   list/get` shows them. `ros2 param set` applies the
//!   [`RUNTIME_PARAMETERS`] from the next frame (validated
//!   first); the others are read once at start-up and a `set` of them is refused. `enabled`
//!   false pauses the node: images are taken and discarded, nothing is published. The
//!   `~/enable` service (`std_srvs/SetBool`) sets that parameter.
//! * **Images**: one subscription (raw, or compressed with `use_compressed`), QoS from
//!   `image_qos` (sensor data by default). The node always processes the *latest* frame: after
//!   each wake-up it drains the queue, keeps the newest sample and counts the others as dropped.
//! * **Outputs**: `ellipse_topic` for every processed frame, with the image's header; the debug
//!   image and the marker only while someone subscribes to them (the marker also needs a
//!   `CameraInfo` on `camera_info_topic`).
//! * **Health**: a `diagnostic_msgs/DiagnosticArray` on `diagnostics_topic` every
//!   `diagnostics.period` ([`crate::diagnostics`]), checked on every wake-up of the loop.
//! * **Logging**: `/rosout` (through `rosout!`, which also emits a `tracing` event) plus
//!   `tracing` on stderr.
//! * **Shutdown**: SIGINT/SIGTERM set a flag; the loop exits within 100 ms, the spinner is stopped
//!   and the DDS entities are dropped in order so that RustDDS announces the node's departure.

use std::net::{IpAddr, Ipv4Addr};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ros2_client::dds::rustdds::{DomainParticipantBuilder, Topic};
use ros2_client::log::LogLevel;
use ros2_client::{
    Context, MessageTypeName, Name, Node, NodeName, NodeOptions, ParameterValue, Publisher,
    QosProfile, Server, ServiceMapping, ServiceTypeName, Subscription, rosout,
};

use crate::debug_image;
use crate::diagnostics::{EstimatorState, Health, ReportContext};
use crate::estimator::{
    CameraModel, EllipsoidEstimator, EstimatorError, camera_from_camera_info, estimate_marker,
    estimate_message, estimate_pose_message, pose_from_camera_in_target,
};
use crate::msgs::{
    CameraInfo, CompressedImage, DiagnosticArray, EllipsoidEstimate, GaussianEllipse, Header,
    Image, Marker, PoseStamped, PoseWithCovarianceStamped, SetBoolRequest, SetBoolResponse, Time,
};
use crate::params::{NodeNames, NodeParams, ParamValue, RUNTIME_PARAMETERS, is_runtime_parameter};
use crate::pipeline::{FrameResult, Pipeline, PipelineError, PipelineOptions};
use crate::preprocess::{Decoder, ImageView};
use crate::qos::{Durability, QosSpec, Reliability};

/// Errors that stop the node.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    /// A ROS environment variable has an invalid value.
    #[error("environment variable {name}={value:?}: {reason}")]
    Env {
        /// The variable.
        name: &'static str,
        /// Its value.
        value: String,
        /// What is wrong.
        reason: &'static str,
    },
    /// DDS / ROS entities could not be created.
    #[error("cannot create {what}: {detail}")]
    Create {
        /// What.
        what: String,
        /// Why.
        detail: String,
    },
}

/// The DDS settings taken from the ROS environment variables.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DdsEnv {
    /// `ROS_DOMAIN_ID` (0–232).
    pub domain_id: u16,
    /// Loopback only.
    pub localhost_only: bool,
}

impl DdsEnv {
    /// Reads `ROS_DOMAIN_ID`, `ROS_AUTOMATIC_DISCOVERY_RANGE` and `ROS_LOCALHOST_ONLY`.
    pub fn from_env() -> Result<Self, NodeError> {
        Self::from_vars(|k| std::env::var(k).ok())
    }

    /// As [`DdsEnv::from_env`], from any variable lookup.
    pub fn from_vars(get: impl Fn(&str) -> Option<String>) -> Result<Self, NodeError> {
        let domain_id = match get("ROS_DOMAIN_ID").filter(|s| !s.trim().is_empty()) {
            None => 0,
            Some(v) => match v.trim().parse::<u16>() {
                Ok(d) if d <= 232 => d,
                _ => {
                    return Err(NodeError::Env {
                        name: "ROS_DOMAIN_ID",
                        value: v,
                        reason: "expected an integer in 0..=232",
                    });
                }
            },
        };
        let range = get("ROS_AUTOMATIC_DISCOVERY_RANGE").map(|s| s.trim().to_ascii_uppercase());
        let localhost_only = match range.as_deref() {
            Some("LOCALHOST") => true,
            Some("SUBNET") | Some("SYSTEM_DEFAULT") | Some("OFF") => false,
            _ => get("ROS_LOCALHOST_ONLY").is_some_and(|v| v.trim() == "1"),
        };
        Ok(Self {
            domain_id,
            localhost_only,
        })
    }
}

pub use crate::diagnostics::NodeStats;

// The `~/enable` service's halves (ros2-client's servers want its marker trait).
impl ros2_client::Message for SetBoolRequest {}
impl ros2_client::Message for SetBoolResponse {}

/// The base name of the node's `std_srvs/srv/SetBool` service, under the node's name:
/// `/<ns>/<node>/enable`.
pub const ENABLE_SERVICE: &str = "enable";

/// Answers the `~/enable` requests waiting: each sets the `enabled` parameter (so `ros2 param
/// get` agrees and the change takes the parameter's path: validated, logged, applied at the
/// loop's next turn).
fn serve_enable(node: &Node, server: &Server<SetBoolRequest, SetBoolResponse>) {
    while let Ok(Some((id, request))) = server.receive_request() {
        let response = match node.set_parameter("enabled", ParameterValue::Boolean(request.data)) {
            Ok(()) => SetBoolResponse {
                success: true,
                message: if request.data {
                    "enabled: processing images".into()
                } else {
                    "paused: images are discarded unprocessed".into()
                },
            },
            Err(e) => SetBoolResponse {
                success: false,
                message: e,
            },
        };
        if let Err(e) = server.send_response(id, response) {
            tracing::warn!("cannot answer the {ENABLE_SERVICE} service: {e:?}");
        }
    }
}

/// Converts a [`QosSpec`] to ros2-client's profile.
pub fn qos_profile(q: &QosSpec) -> QosProfile {
    use ros2_client::qos::{Durability as D, History, WhenFull};
    let p = QosProfile::subscription_default().history(History::KeepLast {
        depth: q.depth.max(1) as usize,
    });
    let p = match q.reliability {
        Reliability::BestEffort => p.reliability_best_effort(),
        Reliability::Reliable => p.reliability_reliable(WhenFull::DEFAULT),
    };
    p.durability(match q.durability {
        Durability::Volatile => D::Volatile,
        Durability::TransientLocal => D::TransientLocal,
    })
}

fn to_ros_value(v: &ParamValue) -> ParameterValue {
    match v {
        ParamValue::Bool(b) => ParameterValue::Boolean(*b),
        ParamValue::Integer(i) => ParameterValue::Integer(*i),
        ParamValue::Double(d) => ParameterValue::Double(*d),
        ParamValue::String(s) => ParameterValue::String(s.clone()),
        ParamValue::BoolArray(v) => ParameterValue::BooleanArray(v.clone()),
        ParamValue::IntegerArray(v) => ParameterValue::IntegerArray(v.clone()),
        ParamValue::DoubleArray(v) => ParameterValue::DoubleArray(v.clone()),
        ParamValue::StringArray(v) => ParameterValue::StringArray(v.clone()),
    }
}

/// A ROS parameter value as ours; `None` for the types no parameter of the node has.
fn from_ros_value(v: &ParameterValue) -> Option<ParamValue> {
    Some(match v {
        ParameterValue::Boolean(b) => ParamValue::Bool(*b),
        ParameterValue::Integer(i) => ParamValue::Integer(*i),
        ParameterValue::Double(d) => ParamValue::Double(*d),
        ParameterValue::String(s) => ParamValue::String(s.clone()),
        ParameterValue::BooleanArray(v) => ParamValue::BoolArray(v.clone()),
        ParameterValue::IntegerArray(v) => ParamValue::IntegerArray(v.clone()),
        ParameterValue::DoubleArray(v) => ParamValue::DoubleArray(v.clone()),
        ParameterValue::StringArray(v) => ParamValue::StringArray(v.clone()),
        ParameterValue::NotSet | ParameterValue::ByteArray(_) => return None,
    })
}

fn create_err(what: impl Into<String>) -> impl FnOnce(String) -> NodeError {
    let what = what.into();
    move |detail| NodeError::Create { what, detail }
}

/// The topic `name` of ROS type `package/type_name`.
fn topic(
    node: &mut Node,
    name: &str,
    (package, type_name): (&str, &str),
    qos: &QosProfile,
) -> Result<Topic, NodeError> {
    node.create_topic(
        &topic_name(name)?,
        MessageTypeName::new(package, type_name),
        qos,
    )
    .map_err(|e| create_err(format!("topic {name}"))(format!("{e:?}")))
}

/// A publisher on topic `name` of ROS type `ty` with QoS `q`.
fn publisher<M: serde::Serialize>(
    node: &mut Node,
    name: &str,
    ty: (&str, &str),
    q: &QosSpec,
) -> Result<Publisher<M>, NodeError> {
    let qos = qos_profile(q);
    let t = topic(node, name, ty, &qos)?;
    node.create_publisher(&t, Some(qos))
        .map_err(|e| create_err(format!("the publisher on {name}"))(format!("{e:?}")))
}

/// A subscription to topic `name` of ROS type `ty` with QoS `q`.
fn subscription<M: 'static>(
    node: &mut Node,
    name: &str,
    ty: (&str, &str),
    q: &QosSpec,
) -> Result<Subscription<M>, NodeError> {
    let qos = qos_profile(q);
    let t = topic(node, name, ty, &qos)?;
    node.create_subscription(&t, Some(qos))
        .map_err(|e| create_err(format!("the subscription to {name}"))(format!("{e:?}")))
}

/// Creates the DDS context for `env` (loopback-only participant when asked).
pub fn context(env: &DdsEnv) -> Result<Context, NodeError> {
    let mut b = DomainParticipantBuilder::new(env.domain_id);
    if env.localhost_only {
        b = b.with_only_networks([IpAddr::V4(Ipv4Addr::LOCALHOST)]);
    }
    let dp = b
        .build()
        .map_err(|e| create_err("the DDS participant")(e.to_string()))?;
    Context::from_domain_participant(dp).map_err(|e| create_err("the ROS context")(e.to_string()))
}

/// A topic name resolved against the node's namespace (`~` is not supported).
pub fn fully_qualified(namespace: &str, topic: &str) -> String {
    if topic.starts_with('/') {
        topic.to_string()
    } else if namespace == "/" {
        format!("/{topic}")
    } else {
        format!("{namespace}/{topic}")
    }
}

fn topic_name(name: &str) -> Result<Name, NodeError> {
    Name::parse(name).map_err(|e| create_err(format!("topic {name:?}"))(format!("{e:?}")))
}

enum ImageSub {
    Raw(Subscription<Image>),
    Compressed(Subscription<CompressedImage>),
}

enum Frame {
    Raw(Image),
    Compressed(CompressedImage),
}

impl Frame {
    fn header(&self) -> &crate::msgs::Header {
        match self {
            Self::Raw(i) => &i.header,
            Self::Compressed(c) => &c.header,
        }
    }
}

impl ImageSub {
    fn take(&self) -> Result<Option<Frame>, String> {
        match self {
            Self::Raw(s) => s
                .take()
                .map(|o| o.map(|(m, _)| Frame::Raw(m)))
                .map_err(|e| format!("{e:?}")),
            Self::Compressed(s) => s
                .take()
                .map(|o| o.map(|(m, _)| Frame::Compressed(m)))
                .map_err(|e| format!("{e:?}")),
        }
    }

    async fn wait(&self) -> Result<Frame, String> {
        match self {
            Self::Raw(s) => s
                .async_take()
                .await
                .map(|(m, _)| Frame::Raw(m))
                .map_err(|e| format!("{e:?}")),
            Self::Compressed(s) => s
                .async_take()
                .await
                .map(|(m, _)| Frame::Compressed(m))
                .map_err(|e| format!("{e:?}")),
        }
    }
}

/// Applies the parameter changes accepted since the last frame (see [`RUNTIME_PARAMETERS`]).
fn apply_parameter_changes(
    changes: &Mutex<Vec<(String, ParamValue)>>,
    live: &mut NodeParams,
    pipeline: &mut Pipeline,
    estimator: Option<&mut EllipsoidEstimator>,
    node: &ros2_client::Node,
) {
    let pending = match changes.lock() {
        Ok(mut q) if !q.is_empty() => std::mem::take(&mut *q),
        _ => return,
    };
    let was_enabled = live.enabled;
    for (name, value) in &pending {
        match live.set(name, value) {
            Ok(()) => rosout!(*node, LogLevel::Info, "parameter {name} set to {value:?}"),
            Err(e) => rosout!(*node, LogLevel::Warn, "parameter change refused: {e}"),
        }
    }
    if live.enabled != was_enabled {
        log_pause_state(node, live.enabled);
    }
    // (The resize mode is fixed at start-up: keep the one in force.)
    pipeline.set_options(PipelineOptions {
        resize: pipeline.options().resize,
        ..live.pipeline_options()
    });
    if let Some(est) = estimator {
        est.set_config(live.ellipsoid);
    }
}

/// The counters on stderr, at most every 10 s (called after each frame, processed or not).
fn report_status(last_report: &mut Instant, stats: &NodeStats) {
    if last_report.elapsed() > Duration::from_secs(10) {
        *last_report = Instant::now();
        tracing::info!(
            received = stats.received,
            processed = stats.processed,
            dropped = stats.dropped,
            failed = stats.failed,
            paused = stats.paused,
            "status"
        );
    }
}

/// Says on `/rosout` whether images are processed (`enabled`) or discarded.
fn log_pause_state(node: &ros2_client::Node, enabled: bool) {
    if enabled {
        rosout!(*node, LogLevel::Info, "enabled: processing images again");
    } else {
        rosout!(
            *node,
            LogLevel::Info,
            "paused (enabled: false): images are discarded unprocessed and nothing is published until `enabled` is true"
        );
    }
}

/// The publishers of the ellipsoid estimate: the estimate itself, its RViz marker and its pose
/// with covariance.
struct EstimatePublishers {
    estimate: Publisher<EllipsoidEstimate>,
    marker: Publisher<Marker>,
    pose: Publisher<PoseWithCovarianceStamped>,
}

/// Triangulates the window if the estimator has a new view and the rate allows, and publishes
/// the estimate with its RViz marker and its pose (shared by the ellipse and the pose paths).
fn publish_estimate(
    est: &mut EllipsoidEstimator,
    now_ns: u64,
    frame_id: &str,
    publishers: &EstimatePublishers,
    health: &mut Health,
) {
    match est.maybe_estimate(now_ns) {
        Ok(Some(e)) => {
            let m = estimate_message(&e, frame_id);
            let marker = estimate_marker(&m);
            let pose = estimate_pose_message(&e, &m);
            health.estimate_published(&m);
            if let Err(e) = publishers.estimate.publish(m) {
                tracing::warn!("cannot publish the ellipsoid: {e:?}");
            }
            if let Err(e) = publishers.marker.publish(marker) {
                tracing::debug!("ellipsoid marker not published: {e:?}");
            }
            if let Err(e) = publishers.pose.publish(pose) {
                tracing::warn!("cannot publish the ellipsoid's pose: {e:?}");
            }
        }
        Ok(None) | Err(EstimatorError::NoIntrinsics) => {}
        Err(e) => {
            tracing::debug!("no ellipsoid estimate yet: {e}");
            health.estimate_refused(&e);
        }
    }
}

/// Publishes the node's health on `diagnostics_topic` (see [`crate::diagnostics`]). The header
/// is the wall-clock time of the report: diagnostics are about the process, not about an image.
fn publish_diagnostics(
    health: &mut Health,
    now: Duration,
    stats: &NodeStats,
    ctx: &ReportContext<'_>,
    publisher: &Publisher<DiagnosticArray>,
) {
    let status = health.report(now, stats, ctx);
    let wall = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
    let msg = DiagnosticArray {
        header: Header::new(Time::from_nanos(wall), ""),
        status,
    };
    if let Err(e) = publisher.publish(msg) {
        tracing::debug!("diagnostics not published: {e:?}");
    }
}

/// Drains a queue after its first sample `first`: returns the newest sample, how many older
/// ones were skipped, and the read error that stopped the drain, if any.
pub fn keep_latest<T, E>(
    first: T,
    mut take: impl FnMut() -> Result<Option<T>, E>,
) -> (T, u64, Option<E>) {
    let (mut latest, mut dropped) = (first, 0);
    loop {
        match take() {
            Ok(Some(next)) => {
                latest = next;
                dropped += 1;
            }
            Ok(None) => return (latest, dropped, None),
            Err(e) => return (latest, dropped, Some(e)),
        }
    }
}

/// Runs the node until `stop` is set. `pipeline` must have been built with the parameters'
/// model (the caller loads it, so that a bad model is reported before any DDS traffic).
pub fn run(
    params: &NodeParams,
    names: &NodeNames,
    env: &DdsEnv,
    mut pipeline: Pipeline,
    stop: Arc<AtomicBool>,
) -> Result<NodeStats, NodeError> {
    let ctx = context(env)?;
    let mut options = NodeOptions::new()
        .enable_rosout(true)
        .start_parameter_services(true);
    for (name, value) in params.to_parameters() {
        options = options.declare_parameter(&name, to_ros_value(&value));
    }
    // `ros2 param set`: the validator checks a change against a copy of the parameters (so a
    // bad value is refused with the same message as on the command line), the set action queues
    // it for the processing loop. Both also see the declarations: accept them until the node
    // exists.
    let locked = Arc::new(AtomicBool::new(false));
    let accepted = Arc::new(Mutex::new(params.clone()));
    let changes: Arc<Mutex<Vec<(String, ParamValue)>>> = Arc::default();
    let (lock, view) = (Arc::clone(&locked), Arc::clone(&accepted));
    options = options.parameter_validator(Box::new(move |name: &str, v: &ParameterValue| {
        if name == "use_sim_time" || !lock.load(Ordering::SeqCst) {
            return Ok(());
        }
        if !is_runtime_parameter(name) {
            return Err(format!(
                "parameter {name} is read at start-up only; restart the node (with -p {name}:=…) to change it \
                 (changeable while running: {})",
                RUNTIME_PARAMETERS.join(", ")
            ));
        }
        let value = from_ros_value(v).ok_or_else(|| format!("parameter {name}: unsupported value {v:?}"))?;
        let mut trial = view.lock().map_err(|_| "parameter state poisoned".to_string())?.clone();
        trial.set(name, &value).map_err(|e| e.to_string())
    }));
    let (lock, view, queue) = (
        Arc::clone(&locked),
        Arc::clone(&accepted),
        Arc::clone(&changes),
    );
    options = options.parameter_set_action(Box::new(move |name: &str, v: &ParameterValue| {
        if !lock.load(Ordering::SeqCst) || !is_runtime_parameter(name) {
            return Ok(());
        }
        let value = from_ros_value(v)
            .ok_or_else(|| format!("parameter {name}: unsupported value {v:?}"))?;
        if let Ok(mut p) = view.lock() {
            p.set(name, &value).map_err(|e| e.to_string())?;
        }
        if let Ok(mut q) = queue.lock() {
            q.push((name.to_string(), value));
        }
        Ok(())
    }));
    let node_name = NodeName::new(&names.namespace, &names.name)
        .map_err(|e| create_err("the node name")(format!("{e:?}")))?;
    let mut node = ctx
        .new_node(node_name, options)
        .map_err(|e| create_err("the node")(format!("{e:?}")))?;
    locked.store(true, Ordering::SeqCst);

    let image_sub = if params.use_compressed {
        ImageSub::Compressed(subscription(
            &mut node,
            &params.compressed_topic,
            ("sensor_msgs", "CompressedImage"),
            &params.image_qos,
        )?)
    } else {
        ImageSub::Raw(subscription(
            &mut node,
            &params.image_topic,
            ("sensor_msgs", "Image"),
            &params.image_qos,
        )?)
    };
    let info_sub: Subscription<CameraInfo> = subscription(
        &mut node,
        &params.camera_info_topic,
        ("sensor_msgs", "CameraInfo"),
        &params.camera_info_qos,
    )?;
    // Camera poses (the camera's optical frame in the target frame) for the ellipsoid
    // estimator, with the camera_info QoS.
    let pose_sub: Subscription<PoseStamped> = subscription(
        &mut node,
        &params.pose_topic,
        ("geometry_msgs", "PoseStamped"),
        &params.camera_info_qos,
    )?;
    let ellipse_pub: Publisher<GaussianEllipse> = publisher(
        &mut node,
        &params.ellipse_topic,
        ("gaussloc_msgs", "GaussianEllipse"),
        &params.ellipse_qos,
    )?;
    let debug_pub: Publisher<Image> = publisher(
        &mut node,
        &params.debug_image_topic,
        ("sensor_msgs", "Image"),
        &params.debug_image_qos,
    )?;
    let marker_pub: Publisher<Marker> = publisher(
        &mut node,
        &params.marker_topic,
        ("visualization_msgs", "Marker"),
        &params.marker_qos,
    )?;
    let ellipsoid_pubs = EstimatePublishers {
        estimate: publisher(
            &mut node,
            &params.ellipsoid_topic,
            ("gaussloc_msgs", "EllipsoidEstimate"),
            &params.ellipse_qos,
        )?,
        marker: publisher(
            &mut node,
            &params.ellipsoid_marker_topic,
            ("visualization_msgs", "Marker"),
            &params.marker_qos,
        )?,
        pose: publisher(
            &mut node,
            &params.ellipsoid_pose_topic,
            ("geometry_msgs", "PoseWithCovarianceStamped"),
            &params.ellipse_qos,
        )?,
    };
    let diagnostics_pub: Publisher<DiagnosticArray> = publisher(
        &mut node,
        &params.diagnostics_topic,
        ("diagnostic_msgs", "DiagnosticArray"),
        &params.diagnostics_qos,
    )?;
    // `~/enable` (std_srvs/SetBool), with the service mapping of the parameter services.
    let service_qos = qos_profile(&QosSpec::reliable(10));
    let enable_server: Server<SetBoolRequest, SetBoolResponse> = node
        .create_server(
            ServiceMapping::Enhanced,
            &Name::new(&names.fully_qualified(), ENABLE_SERVICE)
                .map_err(|e| create_err("the enable service name")(format!("{e:?}")))?,
            &ServiceTypeName::new("std_srvs", "SetBool"),
            service_qos.clone(),
            service_qos,
        )
        .map_err(|e| create_err("the enable service")(format!("{e:?}")))?;
    let mut estimator = params
        .ellipsoid_enabled
        .then(|| EllipsoidEstimator::new(params.ellipsoid));
    let mut pose_frame = String::from("target");

    let spinner = node
        .spinner()
        .map_err(|e| create_err("the spinner")(format!("{e:?}")))?;
    let spin_thread = std::thread::Builder::new()
        .name("ros2-spinner".into())
        .spawn(move || {
            if let Err(e) = smol::block_on(spinner.spin()) {
                tracing::error!("spinner stopped: {e:?}");
            }
        })
        .map_err(|e| create_err("the spinner thread")(e.to_string()))?;

    let spec = pipeline.spec().clone();
    rosout!(
        node,
        LogLevel::Info,
        "gaussloc {} ({}): model {} ({}×{} {:?}, {}), domain {}{}, listening on {}",
        env!("CARGO_PKG_VERSION"),
        ros2_client::COMPILED_ROS_DISTRO,
        params.model_path,
        spec.width,
        spec.height,
        spec.color,
        pipeline.resize_mode(),
        env.domain_id,
        if env.localhost_only {
            " (localhost only)"
        } else {
            ""
        },
        if params.use_compressed {
            &params.compressed_topic
        } else {
            &params.image_topic
        }
    );

    if !params.enabled {
        log_pause_state(&node, false);
    }

    // Publisher::get_subscription_count logs an error until a reader matched; count the
    // discovered readers of the topic instead.
    let debug_fq = fully_qualified(&names.namespace, &params.debug_image_topic);
    let marker_fq = fully_qualified(&names.namespace, &params.marker_topic);
    let mut stats = NodeStats::default();
    // The last CameraInfo as a camera model (for the marker; the estimator keeps its own).
    let mut camera: Option<CameraModel> = None;
    let mut debug_decoder = Decoder::new();
    let mut last_report = Instant::now();
    let mut live = params.clone();
    let started = Instant::now();
    let mut health = Health::new(Duration::ZERO);
    let node_fq = names.fully_qualified();
    let image_topic_fq = fully_qualified(
        &names.namespace,
        if params.use_compressed {
            &params.compressed_topic
        } else {
            &params.image_topic
        },
    );
    let camera_info_fq = fully_qualified(&names.namespace, &params.camera_info_topic);
    let pose_fq = fully_qualified(&names.namespace, &params.pose_topic);
    let execution_provider = params.execution_provider.to_string();
    while !stop.load(Ordering::SeqCst) {
        serve_enable(&node, &enable_server);
        apply_parameter_changes(
            &changes,
            &mut live,
            &mut pipeline,
            estimator.as_mut(),
            &node,
        );
        // Checked on every wake-up (at least every 100 ms), so reports keep coming while
        // paused, while frames fail and while no image arrives.
        let now = started.elapsed();
        if health.due(now, Duration::from_secs_f64(live.diagnostics_period)) {
            let ctx = ReportContext {
                node: &node_fq,
                image_topic: &image_topic_fq,
                camera_info_topic: &camera_info_fq,
                pose_topic: &pose_fq,
                model: &params.model_path,
                execution_provider: &execution_provider,
                enabled: live.enabled,
                image_timeout: Duration::from_secs_f64(live.diagnostics_image_timeout),
                estimator: estimator.as_ref().map(|e| EstimatorState {
                    has_intrinsics: e.has_intrinsics(),
                    views: e.window_len(),
                    waiting_for_pose: e.pending_len(),
                    poses: e.poses_len(),
                    skipped: e.skipped(),
                }),
            };
            publish_diagnostics(&mut health, now, &stats, &ctx, &diagnostics_pub);
        }
        // Wait for a sample (at most 100 ms, to notice the stop flag).
        let first = smol::block_on(smol::future::or(
            async { Some(image_sub.wait().await) },
            async {
                smol::Timer::after(Duration::from_millis(100)).await;
                None
            },
        ));
        while let Ok(Some((info, _))) = info_sub.take() {
            // Parsed once per message, for the estimator and the marker alike.
            let parsed = camera_from_camera_info(&info, params.ellipsoid.rectified);
            if let Some(est) = estimator.as_mut() {
                if let Ok(model) = &parsed {
                    est.set_camera(model.clone());
                }
                // Said once per reason, not at the camera's rate; the diagnostics repeat it.
                if health.camera_info(parsed.as_ref().map(|_| ()).map_err(|e| e.to_string())) {
                    match health.camera_refusal() {
                        Some(e) => rosout!(
                            node,
                            LogLevel::Warn,
                            "camera_info ignored by the ellipsoid estimator: {e}"
                        ),
                        None => rosout!(
                            node,
                            LogLevel::Info,
                            "camera_info taken by the ellipsoid estimator"
                        ),
                    }
                }
            }
            camera = parsed.ok();
        }
        while let Ok(Some((p, _))) = pose_sub.take() {
            let Some(est) = estimator.as_mut() else {
                continue;
            };
            match pose_from_camera_in_target(&p.pose) {
                Ok(pose) => {
                    pose_frame.clone_from(&p.header.frame_id);
                    let stamp = p.header.stamp.to_nanos();
                    est.add_pose(stamp, pose);
                    // A pose that arrives after its ellipse completes a view now (as in the
                    // replay), not at the next image. Paused, the node publishes nothing: the
                    // views this pose completes (or that the rate held back) go into the first
                    // estimate after it is enabled again.
                    if live.enabled {
                        publish_estimate(est, stamp, &pose_frame, &ellipsoid_pubs, &mut health);
                    }
                }
                Err(e) => tracing::warn!("pose {} ignored: {e}", p.header.stamp),
            }
        }
        let mut latest = match first {
            None => continue,
            Some(Err(e)) => {
                rosout!(node, LogLevel::Warn, "cannot read an image sample: {e}");
                continue;
            }
            Some(Ok(f)) => f,
        };
        stats.received += 1;
        let (newest, dropped, err) = keep_latest(latest, || image_sub.take());
        latest = newest;
        stats.received += dropped;
        health.image_received(started.elapsed(), latest.header());
        if let Some(e) = err {
            rosout!(node, LogLevel::Warn, "cannot read an image sample: {e}");
        }
        if !live.enabled {
            // Paused: the samples are taken (so that the queue holds no stale frame when the
            // node is enabled again) and discarded.
            stats.paused += 1 + dropped;
            drop(latest);
            report_status(&mut last_report, &stats);
            continue;
        }
        stats.dropped += dropped;
        let result: Result<FrameResult, PipelineError> = match &latest {
            Frame::Raw(img) => pipeline.process_image(img),
            Frame::Compressed(c) => pipeline.process_compressed(c),
        };
        let frame = match result {
            Ok(f) => f,
            Err(e) => {
                stats.failed += 1;
                let failure = format!("frame {}: {e}", latest.header().stamp);
                rosout!(node, LogLevel::Error, "{failure}; skipped");
                health.frame_failed(failure);
                report_status(&mut last_report, &stats);
                continue;
            }
        };
        stats.processed += 1;
        health.frame_processed(frame.timings);
        match ellipse_pub.publish(frame.ellipse.clone()) {
            Ok(()) => stats.published += 1,
            Err(e) => tracing::warn!("cannot publish the ellipse: {e:?}"),
        }
        if let Some(est) = estimator.as_mut() {
            let stamp = frame.ellipse.header.stamp.to_nanos();
            est.add_ellipse(
                stamp,
                frame.gaussian,
                frame.ellipse.truncated,
                frame.ellipse.confidence,
            );
            publish_estimate(est, stamp, &pose_frame, &ellipsoid_pubs, &mut health);
        }
        if node.subscription_count(&debug_fq) > 0 {
            let (hm, hw, hh) = pipeline.heatmap();
            let view = match &latest {
                Frame::Raw(img) => ImageView::from_image(img).ok(),
                Frame::Compressed(c) => debug_decoder.decode(c).ok(),
            };
            if let Some(view) = view {
                let img = debug_image::render(&view, &frame.ellipse, hm, hw, hh);
                if let Err(e) = debug_pub.publish(img) {
                    tracing::debug!("debug image not published: {e:?}");
                }
            }
        }
        if node.subscription_count(&marker_fq) > 0
            && let Some(model) = &camera
            && let Err(e) = marker_pub.publish(debug_image::marker(
                &frame.ellipse,
                model,
                live.marker_depth,
            ))
        {
            tracing::debug!("marker not published: {e:?}");
        }
        tracing::debug!(
            stamp = %frame.ellipse.header.stamp,
            mean_x = frame.ellipse.mean[0],
            mean_y = frame.ellipse.mean[1],
            confidence = frame.ellipse.confidence,
            ms = frame.timings.total().as_secs_f64() * 1e3,
            "frame"
        );
        report_status(&mut last_report, &stats);
    }
    rosout!(
        node,
        LogLevel::Info,
        "shutting down: {} images received, {} processed, {} dropped (newer frame waiting), {} failed, {} discarded while paused",
        stats.received,
        stats.processed,
        stats.dropped,
        stats.failed,
        stats.paused
    );
    node.stop_spinner();
    let _ = spin_thread.join();
    drop(image_sub);
    drop(info_sub);
    drop(pose_sub);
    drop(ellipsoid_pubs);
    drop(ellipse_pub);
    drop(debug_pub);
    drop(marker_pub);
    drop(diagnostics_pub);
    drop(enable_server);
    drop(node);
    drop(ctx);
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn environment() {
        let env = |pairs: &'static [(&'static str, &'static str)]| {
            DdsEnv::from_vars(move |k| {
                pairs
                    .iter()
                    .find(|(n, _)| *n == k)
                    .map(|(_, v)| v.to_string())
            })
        };
        assert_eq!(
            env(&[]).unwrap(),
            DdsEnv {
                domain_id: 0,
                localhost_only: false
            }
        );
        assert_eq!(
            env(&[("ROS_DOMAIN_ID", "42"), ("ROS_LOCALHOST_ONLY", "1")]).unwrap(),
            DdsEnv {
                domain_id: 42,
                localhost_only: true
            }
        );
        assert!(
            env(&[("ROS_AUTOMATIC_DISCOVERY_RANGE", "localhost")])
                .unwrap()
                .localhost_only
        );
        assert!(
            !env(&[
                ("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET"),
                ("ROS_LOCALHOST_ONLY", "1")
            ])
            .unwrap()
            .localhost_only
        );
        assert!(env(&[("ROS_DOMAIN_ID", "300")]).is_err());
        assert!(env(&[("ROS_DOMAIN_ID", "x")]).is_err());
    }

    #[test]
    fn keeps_the_newest_sample() {
        let mut queue = vec![3, 2, 1]; // popped from the end: 1, 2, 3
        let (latest, dropped, err) = keep_latest(0, || Ok::<_, ()>(queue.pop()));
        assert_eq!((latest, dropped, err), (3, 3, None));
        let (latest, dropped, err) = keep_latest(7, || Ok::<Option<i32>, ()>(None));
        assert_eq!((latest, dropped, err), (7, 0, None));
        let mut n = 0;
        let (latest, dropped, err) = keep_latest(0, || {
            n += 1;
            if n < 3 { Ok(Some(n)) } else { Err("gone") }
        });
        assert_eq!((latest, dropped, err), (2, 2, Some("gone")));
    }

    #[test]
    fn qos_conversion() {
        use ros2_client::qos::{History, Reliability as R};
        let p = qos_profile(&QosSpec::sensor_data());
        assert_eq!(p.reliability, R::BestEffort);
        assert_eq!(p.history, History::KeepLast { depth: 5 });
        let p = qos_profile(&QosSpec::reliable(1).with_durability(Durability::TransientLocal));
        assert!(matches!(p.reliability, R::Reliable { .. }));
        assert_eq!(p.durability, ros2_client::qos::Durability::TransientLocal);
    }
}
