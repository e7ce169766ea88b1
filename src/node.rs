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
//!   `~/enable` service (`std_srvs/SetBool`) sets that parameter. The `~/reset_ellipsoid`
//!   service (`std_srvs/Trigger`) starts the ellipsoid estimator over.
//! * **Images**: one subscription (raw, or compressed with `use_compressed`), QoS from
//!   `image_qos` (sensor data by default). The node always processes the *latest* frame: after
//!   each wake-up it drains the queue, keeps the newest sample and counts the others as dropped.
//! * **Outputs**: `ellipse_topic` for every processed frame, with the image's header; the debug
//!   image, the image marker and the marker only while someone subscribes to them (the marker
//!   also needs a `CameraInfo` on `camera_info_topic`).
//! * **Lifecycle** (`lifecycle: true`): a managed node ([`crate::lifecycle`]), unconfigured at
//!   start; `configure` loads the model and creates the publishers ([`load_pipeline`]),
//!   `activate` subscribes, `deactivate` unsubscribes, `cleanup` drops it all, `shutdown` ends
//!   [`run`]. The `~/change_state`, `~/get_state`, `~/get_available_states`,
//!   `~/get_available_transitions` and `~/get_transition_graph` services and
//!   `~/transition_event` are rclcpp's; while active, a bond heartbeat on `bond` for Nav2's
//!   lifecycle manager. Unmanaged (the default), the node is configured and active from the
//!   start.
//! * **Health**: a `diagnostic_msgs/DiagnosticArray` on `diagnostics_topic` every
//!   `diagnostics.period` ([`crate::diagnostics`]), checked on every wake-up of the loop.
//! * **Logging**: `/rosout` (through `ros_log!`: ros2-client's `rosout!`, which also emits a
//!   `tracing` event, for messages at or above `--log-level`, [`set_rosout_level`]) plus
//!   `tracing` on stderr.
//! * **Shutdown**: SIGINT/SIGTERM set a flag; the loop exits within 100 ms, the spinner is stopped
//!   and the DDS entities are dropped in order so that RustDDS announces the node's departure.

use std::net::{IpAddr, Ipv4Addr};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ros2_client::dds::rustdds::{DomainParticipant, DomainParticipantBuilder, Topic};

/// The least severity published on `/rosout` (as `LogLevel`'s number; ROS 2's default, `info`).
/// Process-wide, as rcl's logger levels are: set once from `--log-level` before the node runs.
static ROSOUT_LEVEL: std::sync::atomic::AtomicU8 =
    std::sync::atomic::AtomicU8::new(LogLevel::Info as u8);

/// Sets the least severity the node publishes on `/rosout` (`--log-level`): messages below it
/// are left out, as rcl leaves out those below a logger's level.
pub fn set_rosout_level(level: crate::params::LogSeverity) {
    use crate::params::LogSeverity;
    let level = match level {
        LogSeverity::Debug => LogLevel::Debug,
        LogSeverity::Info => LogLevel::Info,
        LogSeverity::Warn => LogLevel::Warn,
        LogSeverity::Error => LogLevel::Error,
        LogSeverity::Fatal => LogLevel::Fatal,
    };
    ROSOUT_LEVEL.store(level as u8, Ordering::Relaxed);
}

/// Whether a message of `level` goes to `/rosout` ([`set_rosout_level`]).
fn rosout_enabled(level: LogLevel) -> bool {
    level as u8 >= ROSOUT_LEVEL.load(Ordering::Relaxed)
}

/// ros2-client's `rosout!` (a `/rosout` message and a `tracing` event) for messages at or
/// above the node's `--log-level`; below it, the `tracing` event only, so that `RUST_LOG`,
/// when set, still decides what stderr shows.
macro_rules! ros_log {
    ($node:expr, $lvl:expr, $($arg:tt)+) => {
        if rosout_enabled($lvl) {
            rosout!($node, $lvl, $($arg)+)
        } else {
            trace_only(
                $lvl,
                ros2_client::rosout::RosoutRaw::base_name(&$node),
                &format!($($arg)+),
            );
        }
    };
}

/// The `tracing` event of a message left out of `/rosout` ([`ros_log!`]): the target and
/// text ros2-client's `rosout!` gives it, so that one `RUST_LOG` filter shows or hides a
/// message whichever side of `--log-level` it is.
fn trace_only(level: LogLevel, name: &str, msg: &str) {
    const TARGET: &str = "ros2_client::rosout";
    let span = tracing::span!(tracing::Level::ERROR, "rosout_raw");
    let _inside = span.enter();
    match level {
        LogLevel::Fatal | LogLevel::Error => {
            tracing::error!(target: TARGET, "[rosout] ({name}) {msg}")
        }
        LogLevel::Warn => tracing::warn!(target: TARGET, "[rosout] ({name}) {msg}"),
        LogLevel::Info => tracing::info!(target: TARGET, "[rosout] ({name}) {msg}"),
        LogLevel::Debug => tracing::debug!(target: TARGET, "[rosout] ({name}) {msg}"),
    }
}
use ros2_client::log::LogLevel;
use ros2_client::{
    Context, MessageTypeName, Name, Node, NodeName, NodeOptions, ParameterValue, Publisher,
    QosProfile, Server, ServiceMapping, ServiceTypeName, Subscription, rosout,
};

use crate::debug_image;
use crate::diagnostics::{EstimatorState, Health, ReportContext};
use crate::estimator::{
    CameraModel, EllipsoidEstimator, EstimatorError, FrameMismatch, ImageSizeMismatch,
    camera_from_camera_info, clock_ns, estimate_marker, estimate_message, estimate_pose_message,
    pose_from_camera_in_target,
};
use crate::graph::{GraphWatch, Watched, remote_endpoints};
use crate::inference::{InferenceError, Model, resolve_model_path};
use crate::lifecycle::{self, Change, Edge, NotAvailable, Outcome, State, StateMachine};
use crate::msgs::{
    BondStatus, CameraInfo, ChangeStateRequest, ChangeStateResponse, CompressedImage,
    Detection2DArray, DiagnosticArray, EllipsoidEstimate, EmptyRequest, GaussianEllipse,
    GetAvailableStatesResponse, GetAvailableTransitionsResponse, GetStateResponse, Header, Image,
    ImageMarker, Marker, PoseStamped, PoseWithCovarianceStamped, RosMessage, SetBoolRequest,
    SetBoolResponse, TFMessage, Time, TransitionEvent, TriggerRequest, TriggerResponse,
};
use crate::param_services::ParameterServices;
use crate::params::{NodeNames, NodeParams, ParamValue, RUNTIME_PARAMETERS, is_runtime_parameter};
use crate::pipeline::{FrameResult, Pipeline, PipelineError, PipelineOptions};
use crate::preprocess::{Decoder, ImageView};
use crate::qos::{Durability, QosSpec, Reliability};
use crate::tf::{TF_QOS, TF_STATIC_QOS, TfError, TfPoses, add_image_view, estimate_transform};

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
/// loop's next turn). `inactive`: a managed node not active, whose images are not taken
/// whatever the parameter (the answer says so).
fn serve_enable(
    node: &Node,
    server: &Server<SetBoolRequest, SetBoolResponse>,
    inactive: Option<State>,
) {
    while let Ok(Some((id, request))) = server.receive_request() {
        let response = match node.set_parameter("enabled", ParameterValue::Boolean(request.data)) {
            Ok(()) => SetBoolResponse {
                success: true,
                message: match (request.data, inactive) {
                    (true, None) => "enabled: processing images".into(),
                    (true, Some(state)) => format!(
                        "enabled: images are processed once the node is active (it is {})",
                        state.label()
                    ),
                    (false, _) => "paused: images are discarded unprocessed".into(),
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

// The `~/reset_ellipsoid` service's halves.
impl ros2_client::Message for TriggerRequest {}
impl ros2_client::Message for TriggerResponse {}

/// The base name of the node's `std_srvs/srv/Trigger` service that starts the ellipsoid
/// estimator over: `/<ns>/<node>/reset_ellipsoid`.
pub const RESET_ELLIPSOID_SERVICE: &str = "reset_ellipsoid";

/// Answers the `~/reset_ellipsoid` requests waiting: the estimator of `configured` (`None`: a
/// managed node not configured) forgets its views, waiting ellipses, poses and rate limit
/// ([`Configured::reset_ellipsoid`]); each reset is logged.
fn serve_reset_ellipsoid(
    node: &Node,
    server: &Server<TriggerRequest, TriggerResponse>,
    mut configured: Option<&mut Configured>,
) {
    while let Ok(Some((id, _))) = server.receive_request() {
        let result = match configured.as_deref_mut() {
            Some(c) => c.reset_ellipsoid(),
            None => Err("the node is not configured (managed node): no estimator to reset".into()),
        };
        let response = match result {
            Ok(message) => {
                ros_log!(
                    *node,
                    LogLevel::Info,
                    "{RESET_ELLIPSOID_SERVICE}: {message}"
                );
                TriggerResponse {
                    success: true,
                    message,
                }
            }
            Err(message) => TriggerResponse {
                success: false,
                message,
            },
        };
        if let Err(e) = server.send_response(id, response) {
            tracing::warn!("cannot answer the {RESET_ELLIPSOID_SERVICE} service: {e:?}");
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

/// The topic `name` of ROS type `package/type_name`, `name` resolved in the node's
/// namespace here: ros2-client's DDS name of a relative name in `/` has a double slash
/// (`rt//camera/image_raw`), a topic no other node opens.
fn topic(
    node: &mut Node,
    name: &str,
    (package, type_name): (&str, &str),
    qos: &QosProfile,
) -> Result<Topic, NodeError> {
    let resolved = fully_qualified(node.namespace(), name);
    node.create_topic(
        &topic_name(&resolved)?,
        MessageTypeName::new(package, type_name),
        qos,
    )
    .map_err(|e| create_err(format!("topic {name}"))(format!("{e:?}")))
}

/// `package/msg/Name` as ros2-client's (package, name) of a message type.
fn message_type<M: RosMessage>() -> (&'static str, &'static str) {
    let (package, rest) = M::TYPE_NAME.split_once('/').unwrap_or(("", M::TYPE_NAME));
    (package, rest.rsplit('/').next().unwrap_or(rest))
}

/// A publisher on topic `name` of `M`'s ROS type with QoS `q` (the type named once, by the
/// message struct, as the graph check names it).
fn publisher<M: serde::Serialize + RosMessage>(
    node: &mut Node,
    name: &str,
    q: &QosSpec,
) -> Result<Publisher<M>, NodeError> {
    let qos = qos_profile(q);
    let t = topic(node, name, message_type::<M>(), &qos)?;
    node.create_publisher(&t, Some(qos))
        .map_err(|e| create_err(format!("the publisher on {name}"))(format!("{e:?}")))
}

/// A subscription to topic `name` of `M`'s ROS type with QoS `q`.
fn subscription<M: 'static + RosMessage>(
    node: &mut Node,
    name: &str,
    q: &QosSpec,
) -> Result<Subscription<M>, NodeError> {
    let qos = qos_profile(q);
    let t = topic(node, name, message_type::<M>(), &qos)?;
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

pub use crate::params::fully_qualified;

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

/// Logs the parameter changes accepted while the node is unconfigured: they are in the
/// accepted set that `configure` reads, nothing else to apply.
fn log_unconfigured_changes(changes: &Mutex<Vec<(String, ParamValue)>>, node: &ros2_client::Node) {
    let pending = match changes.lock() {
        Ok(mut q) if !q.is_empty() => std::mem::take(&mut *q),
        _ => return,
    };
    for (name, value) in &pending {
        ros_log!(
            *node,
            LogLevel::Info,
            "parameter {name} set to {value:?} (taken at configure)"
        );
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
        ros_log!(*node, LogLevel::Info, "enabled: processing images again");
    } else {
        ros_log!(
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
    /// `tf_topic` and the estimate's frame there, with `ellipsoid.tf_frame`.
    tf: Option<(Publisher<TFMessage>, String)>,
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
            let tf = publishers
                .tf
                .as_ref()
                .map(|(publisher, child)| (publisher, estimate_transform(&m, child)));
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
            if let Some((publisher, transform)) = tf
                && let Err(e) = publisher.publish(transform)
            {
                tracing::warn!("cannot publish the ellipsoid's transform: {e:?}");
            }
        }
        Ok(None) | Err(EstimatorError::NoIntrinsics) => {}
        Err(e) => {
            tracing::debug!("no ellipsoid estimate yet: {e}");
            health.estimate_refused(&e);
        }
    }
}

/// Logs a transform of `/tf` or `/tf_static` that was not stored, once per reason (parent, child
/// and why, not the stamp): a broadcaster that keeps sending a bad transform is reported once
/// to `/rosout`, and at debug level each time.
/// `now`, when it is a case other than the one last logged (which it then becomes); `None` when
/// it is the same, and none when the case is over (the next one is new again).
fn new_case<T: PartialEq + Clone>(now: Option<T>, logged: &mut Option<T>) -> Option<T> {
    if now == *logged {
        return None;
    }
    logged.clone_from(&now);
    now
}

/// Restarts the estimator (`None`: `ellipsoid.enabled` false) and says what it forgot.
fn reset_estimator(est: Option<&mut EllipsoidEstimator>) -> Result<String, String> {
    let Some(est) = est else {
        return Err("ellipsoid.enabled is false: no estimator to reset".into());
    };
    let (views, waiting, poses) = (est.window_len(), est.pending_len(), est.poses_len());
    est.restart();
    Ok(format!(
        "the ellipsoid estimator starts over: {views} views, {waiting} ellipses waiting for a \
         pose and {poses} poses forgotten"
    ))
}

fn log_tf_refusal(node: &Node, logged: &mut Option<String>, e: &TfError) {
    if is_new_refusal(logged, e) {
        ros_log!(*node, LogLevel::Warn, "{e}");
    } else {
        tracing::debug!("{e}");
    }
}

/// Whether `e` differs from the refusal last logged (by frames and reason, not by stamp); if
/// so it becomes the last one.
fn is_new_refusal(logged: &mut Option<String>, e: &TfError) -> bool {
    let key = match e {
        TfError::Refused {
            parent,
            child,
            reason,
            ..
        } => format!("{parent} → {child}: {reason}"),
        TfError::Lookup { .. } => e.to_string(),
    };
    if logged.as_deref() == Some(key.as_str()) {
        return false;
    }
    *logged = Some(key);
    true
}

/// The wall-clock time, nanoseconds since the Unix epoch (0 before it): the stamp of what is
/// about the process rather than an image (diagnostics, transition events, bond statuses).
fn wall_clock_nanos() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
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
    let wall = wall_clock_nanos();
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

/// Loads the parameters' model (`model_path`, `threads`, `execution_provider`) into a pipeline
/// with the parameters' options: what the caller of an unmanaged node does before [`run`] (so
/// that a bad model is reported before any DDS traffic), and a managed node's `configure`.
pub fn load_pipeline(params: &NodeParams) -> Result<Pipeline, InferenceError> {
    let model = Model::load(
        resolve_model_path(&params.model_path),
        &params.inference_options(),
    )?;
    Ok(Pipeline::new(model, params.pipeline_options()))
}

/// How [`run`] starts the node.
pub enum Start {
    /// Unmanaged (`lifecycle: false`): the pipeline is loaded, the node subscribes and
    /// processes at once.
    Loaded(Box<Pipeline>),
    /// Managed (`lifecycle: true`): the node starts unconfigured and waits for the lifecycle
    /// transitions ([`crate::lifecycle`]); `configure` loads the model.
    Managed,
}

// The lifecycle services' halves (ros2-client's servers want its marker trait).
impl ros2_client::Message for ChangeStateRequest {}
impl ros2_client::Message for ChangeStateResponse {}
impl ros2_client::Message for EmptyRequest {}
impl ros2_client::Message for GetStateResponse {}
impl ros2_client::Message for GetAvailableStatesResponse {}
impl ros2_client::Message for GetAvailableTransitionsResponse {}

/// A service `/<ns>/<node>/<base>` of type `package/srv/type_name`, with the service mapping of
/// the parameter services (that of rmw_fastrtps, which `ros2 service call` uses by default).
pub(crate) fn server<Q, A>(
    node: &mut Node,
    names: &NodeNames,
    base: &str,
    (package, type_name): (&str, &str),
) -> Result<Server<Q, A>, NodeError>
where
    Q: ros2_client::Message + Clone + 'static,
    A: ros2_client::Message + Clone + 'static,
{
    let qos = qos_profile(&QosSpec::reliable(10));
    let name = Name::new(&names.fully_qualified(), base)
        .map_err(|e| create_err(format!("the {base} service name"))(format!("{e:?}")))?;
    node.create_server(
        ServiceMapping::Enhanced,
        &name,
        &ServiceTypeName::new(package, type_name),
        qos.clone(),
        qos,
    )
    .map_err(|e| create_err(format!("the {base} service"))(format!("{e:?}")))
}

/// Parameters read once, when the process starts, in every state: the diagnostics and bond
/// publishers exist before `configure` and after `cleanup`, and `lifecycle` makes the node
/// what it is.
const PROCESS_PARAMETERS: [&str; 4] = [
    "lifecycle",
    "bond_heartbeat_period",
    "diagnostics_topic",
    "diagnostics_qos.",
];

pub(crate) fn is_process_parameter(name: &str) -> bool {
    PROCESS_PARAMETERS
        .iter()
        .any(|p| name == *p || (p.ends_with('.') && name.starts_with(p)))
}

/// The parameters as the parameter services accepted them, and whether the start-up ones may
/// still change (a managed node while unconfigured): one lock for both, so that a `set`
/// either lands before `configure` reads the parameters or is refused.
struct Accepted {
    params: NodeParams,
    unconfigured: bool,
}

impl Accepted {
    /// Whether the changes `batch` would all be taken together: each as the validator checks
    /// it, then the checks across parameters on the parameters with all of them; why not,
    /// naming the parameter.
    fn check_batch(
        &self,
        batch: &[ros2_client::Parameter],
        names: &NodeNames,
    ) -> Result<(), String> {
        let mut trial = self.params.clone();
        for p in batch.iter().filter(|p| p.name != "use_sim_time") {
            trial = (self.with_change(trial, &p.name, &p.value))
                .map_err(|why| format!("{}: {why}", p.name))?
                .0;
        }
        trial.check_for(names).map_err(|e| e.to_string())
    }

    /// The parameters with the change `name := v`, as the validator and the set action take
    /// it (see [`Accepted::with_change`]), then, with `across`, checked across parameters (as
    /// on the command line; left out while a batch checked as a whole is set); and the value.
    fn changed(
        &self,
        name: &str,
        v: &ros2_client::ParameterValue,
        names: &NodeNames,
        across: bool,
    ) -> Result<(NodeParams, ParamValue), String> {
        let (trial, value) = self.with_change(self.params.clone(), name, v)?;
        if across {
            trial.check_for(names).map_err(|e| e.to_string())?;
        }
        Ok((trial, value))
    }

    /// `trial` with `name := v`, if the change is one this state takes on its own: settable
    /// now, a value of the node's kinds, valid for the parameter.
    fn with_change(
        &self,
        mut trial: NodeParams,
        name: &str,
        v: &ros2_client::ParameterValue,
    ) -> Result<(NodeParams, ParamValue), String> {
        self.settable(name)?;
        let value = from_ros_value(v)
            .ok_or_else(|| format!("parameter {name}: unsupported value {v:?}"))?;
        trial.set(name, &value).map_err(|e| e.to_string())?;
        Ok((trial, value))
    }

    /// Whether `name` may be set now; why not.
    fn settable(&self, name: &str) -> Result<(), String> {
        if is_runtime_parameter(name) || (self.unconfigured && !is_process_parameter(name)) {
            return Ok(());
        }
        let hint = if self.params.lifecycle && !is_process_parameter(name) {
            ", or set it while the node is unconfigured (ros2 lifecycle set NODE cleanup)"
        } else {
            ""
        };
        Err(format!(
            "parameter {name} is read at start-up only; restart the node (with -p {name}:=…) to change it{hint} \
             (changeable while running: {})",
            RUNTIME_PARAMETERS.join(", ")
        ))
    }
}

/// A managed node's lifecycle interface, as rclcpp's `LifecycleNode` offers it: the state
/// machine, the five `~/…` services `ros2 lifecycle` and Nav2's lifecycle manager call, and
/// `~/transition_event`.
struct LifecycleInterface {
    machine: StateMachine,
    /// The parameters `configure` reads, and whether the node is unconfigured (when the
    /// start-up parameters may be set).
    accepted: Arc<Mutex<Accepted>>,
    change_state: Server<ChangeStateRequest, ChangeStateResponse>,
    get_state: Server<EmptyRequest, GetStateResponse>,
    get_available_states: Server<EmptyRequest, GetAvailableStatesResponse>,
    get_available_transitions: Server<EmptyRequest, GetAvailableTransitionsResponse>,
    get_transition_graph: Server<EmptyRequest, GetAvailableTransitionsResponse>,
    events: Publisher<TransitionEvent>,
}

impl LifecycleInterface {
    fn new(
        node: &mut Node,
        names: &NodeNames,
        accepted: Arc<Mutex<Accepted>>,
    ) -> Result<Self, NodeError> {
        let pkg = "lifecycle_msgs";
        Ok(Self {
            machine: StateMachine::default(),
            accepted,
            change_state: server(node, names, "change_state", (pkg, "ChangeState"))?,
            get_state: server(node, names, "get_state", (pkg, "GetState"))?,
            get_available_states: server(
                node,
                names,
                "get_available_states",
                (pkg, "GetAvailableStates"),
            )?,
            get_available_transitions: server(
                node,
                names,
                "get_available_transitions",
                (pkg, "GetAvailableTransitions"),
            )?,
            get_transition_graph: server(
                node,
                names,
                "get_transition_graph",
                // (rclcpp serves it with GetAvailableTransitions: there is no
                // GetTransitionGraph service type.)
                (pkg, "GetAvailableTransitions"),
            )?,
            events: publisher(
                node,
                &format!("{}/transition_event", names.fully_qualified()),
                &QosSpec::reliable(10),
            )?,
        })
    }

    /// Answers the read-only services' waiting requests.
    fn serve_queries(&self) {
        fn answer<A: ros2_client::Message + Clone + 'static>(
            server: &Server<EmptyRequest, A>,
            name: &str,
            reply: impl Fn() -> A,
        ) {
            while let Ok(Some((id, _))) = server.receive_request() {
                if let Err(e) = server.send_response(id, reply()) {
                    tracing::warn!("cannot answer the {name} service: {e:?}");
                }
            }
        }
        let state = self.machine.state();
        answer(&self.get_state, "get_state", || GetStateResponse {
            current_state: state.to_msg(),
        });
        answer(&self.get_available_states, "get_available_states", || {
            GetAvailableStatesResponse {
                available_states: lifecycle::registered_states(),
            }
        });
        answer(
            &self.get_available_transitions,
            "get_available_transitions",
            || GetAvailableTransitionsResponse {
                available_transitions: lifecycle::available(state).map(Edge::to_msg).collect(),
            },
        );
        answer(&self.get_transition_graph, "get_transition_graph", || {
            GetAvailableTransitionsResponse {
                available_transitions: lifecycle::GRAPH.iter().map(Edge::to_msg).collect(),
            }
        });
    }

    /// Takes the requested transition with `work` for its transition state (see
    /// [`StateMachine::change`]). Each step is published on `~/transition_event`, and the
    /// parameter callbacks learn at once whether the node is (still) unconfigured.
    fn change(
        &mut self,
        request: &ChangeStateRequest,
        work: impl FnMut(State) -> Outcome,
    ) -> Result<Change, NotAvailable> {
        let (events, accepted) = (&self.events, &self.accepted);
        self.machine.change(
            request.transition.id,
            &request.transition.label,
            work,
            |edge| {
                if let Ok(mut a) = accepted.lock() {
                    a.unconfigured = edge.goal == State::Unconfigured;
                }
                publish_transition_event(events, edge);
            },
        )
    }
}

/// Publishes one step of a lifecycle transition on `~/transition_event`.
fn publish_transition_event(events: &Publisher<TransitionEvent>, edge: &Edge) {
    let timestamp = wall_clock_nanos();
    let event = TransitionEvent {
        timestamp,
        transition: edge.transition(),
        start_state: edge.start.to_msg(),
        goal_state: edge.goal.to_msg(),
    };
    if let Err(e) = events.publish(event) {
        tracing::warn!("cannot publish the transition event: {e:?}");
    }
}

/// The heartbeat timeout a bond announces, s (that of Nav2's managed nodes).
const BOND_HEARTBEAT_TIMEOUT_S: f32 = 4.0;

/// A managed node's side of a *bond* with Nav2's lifecycle manager, in bondcpp's protocol: on
/// the topic `bond` (in the node's namespace), with the node's name as the bond's id, a
/// `bond/msg/Status` with `active: true` every `bond_heartbeat_period` while the node is
/// active, and one with `active: false` when it leaves the active state, to say the bond was
/// broken on purpose; each activation is a new instance id. The manager waits for the first
/// heartbeat after `activate` and resets the stack when they stop. (Its own heartbeats are not
/// read: the node has nothing to do when it goes.)
///
/// The heartbeats come from a thread of their own, so that a slow frame (a first TensorRT
/// run, a slow CPU) does not stop them; it owns the publisher until the node ends, so that
/// the last status is delivered.
struct Bond {
    shared: Arc<Mutex<BondState>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// What the main loop tells the heartbeat thread.
#[derive(Default)]
struct BondState {
    /// This side's id while the bond is formed (the node active).
    instance_id: Option<String>,
    /// An instance whose break is still to be sent.
    broken: Option<String>,
    /// The node is ending: send what is pending and stop.
    stop: bool,
}

impl Bond {
    /// The bond, unless `period_s` is 0 (none).
    fn new(node: &mut Node, names: &NodeNames, period_s: f64) -> Result<Option<Self>, NodeError> {
        if period_s == 0.0 {
            return Ok(None);
        }
        let publisher: Publisher<BondStatus> = publisher(
            node,
            &fully_qualified(&names.namespace, "bond"),
            &QosSpec::reliable(5),
        )?;
        let shared = Arc::new(Mutex::new(BondState::default()));
        let (state, id) = (Arc::clone(&shared), names.name.clone());
        let period = Duration::from_secs_f64(period_s);
        let thread = std::thread::Builder::new()
            .name("bond-heartbeat".into())
            .spawn(move || heartbeat(&publisher, &state, &id, period))
            .map_err(|e| create_err("the bond heartbeat thread")(e.to_string()))?;
        Ok(Some(Self {
            shared,
            thread: Some(thread),
        }))
    }

    /// Forms the bond when the node becomes active, breaks it when it stops being so.
    fn follow(&self, active: bool) {
        let Ok(mut s) = self.shared.lock() else {
            return;
        };
        match (s.instance_id.is_some(), active) {
            (false, true) => {
                let id = uuid::Builder::from_random_bytes(rand::random()).into_uuid();
                s.instance_id = Some(id.to_string());
            }
            (true, false) => s.broken = s.instance_id.take(),
            _ => {}
        }
    }
}

impl Drop for Bond {
    /// Breaks a formed bond and waits for the thread to send it.
    fn drop(&mut self) {
        self.follow(false);
        if let Ok(mut s) = self.shared.lock() {
            s.stop = true;
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The heartbeat thread: a status every `period` while formed, a break as soon as one is
/// pending (checked every 10 ms).
fn heartbeat(
    publisher: &Publisher<BondStatus>,
    state: &Mutex<BondState>,
    id: &str,
    period: Duration,
) {
    let status = |instance_id: &str, active: bool| {
        let wall = wall_clock_nanos();
        BondStatus {
            header: Header::new(Time::from_nanos(wall), ""),
            id: id.to_string(),
            instance_id: instance_id.to_string(),
            active,
            heartbeat_timeout: BOND_HEARTBEAT_TIMEOUT_S,
            heartbeat_period: period.as_secs_f32(),
        }
    };
    let mut last: Option<(String, Instant)> = None;
    loop {
        let (broken, alive, stop) = match state.lock() {
            Ok(mut s) => (s.broken.take(), s.instance_id.clone(), s.stop),
            Err(_) => return,
        };
        let mut out = Vec::new();
        if let Some(b) = broken {
            out.push(status(&b, false));
        }
        if let Some(a) = alive
            && last
                .as_ref()
                .is_none_or(|(i, t)| *i != a || t.elapsed() >= period)
        {
            out.push(status(&a, true));
            last = Some((a, Instant::now()));
        }
        for msg in out {
            if let Err(e) = publisher.publish(msg) {
                tracing::debug!("bond status not published: {e:?}");
            }
        }
        if stop {
            // (Leave the break a moment to go out, as bondcpp's destructor waits.)
            std::thread::sleep(Duration::from_millis(100));
            return;
        }
        std::thread::sleep(Duration::from_millis(10).min(period));
    }
}

/// The output publishers (created at configure).
struct Outputs {
    ellipse: Publisher<GaussianEllipse>,
    debug: Publisher<Image>,
    marker: Publisher<Marker>,
    image_marker: Publisher<ImageMarker>,
    detections: Publisher<Detection2DArray>,
    estimate: EstimatePublishers,
}

/// The input subscriptions (created at activate, dropped at deactivate, so an inactive node
/// receives no image at all).
struct Inputs {
    image: ImageSub,
    camera_info: Subscription<CameraInfo>,
    /// The camera poses: `pose_topic`, or TF with `ellipsoid.target_frame`.
    poses: PoseInput,
}

/// Where the camera poses come from.
#[expect(
    clippy::large_enum_variant,
    reason = "one per active node, made once at activation"
)]
enum PoseInput {
    Topic(Subscription<PoseStamped>),
    Tf {
        dynamic: Subscription<TFMessage>,
        fixed: Subscription<TFMessage>,
    },
}

/// The topics resolved against the node's namespace: for the debug outputs' subscriber counts
/// and the diagnostics.
struct TopicNames {
    image: String,
    camera_info: String,
    pose: String,
    debug: String,
    marker: String,
    image_marker: String,
}

impl TopicNames {
    fn new(namespace: &str, p: &NodeParams) -> Self {
        let image = if p.use_compressed {
            &p.compressed_topic
        } else {
            &p.image_topic
        };
        let pose = if p.ellipsoid_target_frame.is_empty() {
            fully_qualified(namespace, &p.pose_topic)
        } else {
            format!(
                "{} / {} (the images' frame in {})",
                fully_qualified(namespace, &p.tf_topic),
                fully_qualified(namespace, &p.tf_static_topic),
                p.ellipsoid_target_frame
            )
        };
        Self {
            image: fully_qualified(namespace, image),
            camera_info: fully_qualified(namespace, &p.camera_info_topic),
            pose,
            debug: fully_qualified(namespace, &p.debug_image_topic),
            marker: fully_qualified(namespace, &p.marker_topic),
            image_marker: fully_qualified(namespace, &p.image_marker_topic),
        }
    }
}

/// How often the node compares its topics with what discovery knows of the other endpoints.
const GRAPH_CHECK_PERIOD: Duration = Duration::from_secs(1);

/// This node's publishers and subscriptions, as [`GraphWatch`] checks them: each topic with
/// its message type, QoS and the parameter that sets it (as [`Configured::new`] and
/// `activate` create them, and the diagnostics publisher).
fn watched_topics(namespace: &str, p: &NodeParams) -> Vec<Watched> {
    fn sub<M: RosMessage>(ns: &str, t: &str, q: QosSpec, param: Option<&'static str>) -> Watched {
        Watched::subscription(&fully_qualified(ns, t), M::TYPE_NAME, q, param)
    }
    fn publ<M: RosMessage>(ns: &str, t: &str, q: QosSpec, param: Option<&'static str>) -> Watched {
        Watched::publisher(&fully_qualified(ns, t), M::TYPE_NAME, q, param)
    }
    let ns = namespace;
    let mut w = vec![
        if p.use_compressed {
            sub::<CompressedImage>(ns, &p.compressed_topic, p.image_qos, Some("image_qos"))
        } else {
            sub::<Image>(ns, &p.image_topic, p.image_qos, Some("image_qos"))
        },
        sub::<CameraInfo>(
            ns,
            &p.camera_info_topic,
            p.camera_info_qos,
            Some("camera_info_qos"),
        ),
    ];
    if p.ellipsoid_enabled && !p.ellipsoid_target_frame.is_empty() {
        w.push(sub::<TFMessage>(ns, &p.tf_topic, TF_QOS, None));
        w.push(sub::<TFMessage>(
            ns,
            &p.tf_static_topic,
            TF_STATIC_QOS,
            None,
        ));
    } else {
        w.push(sub::<PoseStamped>(
            ns,
            &p.pose_topic,
            p.camera_info_qos,
            Some("camera_info_qos"),
        ));
    }
    let (ellipse, marker) = (Some("ellipse_qos"), Some("marker_qos"));
    w.extend([
        publ::<GaussianEllipse>(ns, &p.ellipse_topic, p.ellipse_qos, ellipse),
        publ::<Image>(
            ns,
            &p.debug_image_topic,
            p.debug_image_qos,
            Some("debug_image_qos"),
        ),
        publ::<Marker>(ns, &p.marker_topic, p.marker_qos, marker),
        publ::<ImageMarker>(ns, &p.image_marker_topic, p.marker_qos, marker),
        publ::<Detection2DArray>(ns, &p.detections_topic, p.ellipse_qos, ellipse),
        publ::<EllipsoidEstimate>(ns, &p.ellipsoid_topic, p.ellipse_qos, ellipse),
        publ::<Marker>(ns, &p.ellipsoid_marker_topic, p.marker_qos, marker),
        publ::<PoseWithCovarianceStamped>(ns, &p.ellipsoid_pose_topic, p.ellipse_qos, ellipse),
        publ::<DiagnosticArray>(
            ns,
            &p.diagnostics_topic,
            p.diagnostics_qos,
            Some("diagnostics_qos"),
        ),
    ]);
    if p.ellipsoid_enabled && !p.ellipsoid_tf_frame.is_empty() {
        w.push(publ::<TFMessage>(ns, &p.tf_topic, TF_QOS, None));
    }
    w
}

/// The bookkeeping shared by every state: counters, health, the clocks of the reports.
struct Monitor {
    stats: NodeStats,
    health: Health,
    started: Instant,
    last_report: Instant,
}

/// A configured node: what `configure` makes and `cleanup` drops (an unmanaged node is
/// configured and activated at start-up).
struct Configured {
    /// The parameters as configured (the start-up ones are fixed from here on).
    params: NodeParams,
    /// The same with the runtime changes since.
    live: NodeParams,
    /// The start-up parameters with the node's topic remaps applied: the topics it opens
    /// ([`NodeParams::wired`]).
    wired: NodeParams,
    pipeline: Pipeline,
    outputs: Outputs,
    /// Present while active.
    inputs: Option<Inputs>,
    estimator: Option<EllipsoidEstimator>,
    /// Camera poses from TF (with `ellipsoid.target_frame`; kept while inactive, as the
    /// estimator's window is).
    tf_poses: Option<TfPoses>,
    /// The last TF refusal logged (each new reason is logged once, not at the TF rate).
    tf_refusal_logged: Option<String>,
    /// The image-size mismatch last logged (each new one is logged once, not per frame).
    size_mismatch_logged: Option<ImageSizeMismatch>,
    /// Likewise the images' frame against their CameraInfo's.
    frame_mismatch_logged: Option<FrameMismatch>,
    /// Whether the last image's stamp was before the epoch and said so (said once per run of
    /// such images, not per frame).
    before_epoch_logged: bool,
    /// The frame of the last pose (the estimate's frame).
    pose_frame: String,
    /// The last CameraInfo as a camera model (for the marker; the estimator keeps its own).
    camera: Option<CameraModel>,
    debug_decoder: Decoder,
    topics: TopicNames,
    /// Our topics checked against the other endpoints discovery reports.
    graph: GraphWatch,
    /// When (since the node started) the graph is next checked.
    next_graph_check: Duration,
}

impl Configured {
    fn new(
        node: &mut Node,
        names: &NodeNames,
        params: NodeParams,
        pipeline: Pipeline,
    ) -> Result<Self, NodeError> {
        let namespace = names.namespace.as_str();
        // The topics are opened remapped; the parameters keep the names set.
        let wired = params.wired(names);
        let p = &wired;
        let outputs = Outputs {
            ellipse: publisher(node, &p.ellipse_topic, &p.ellipse_qos)?,
            debug: publisher(node, &p.debug_image_topic, &p.debug_image_qos)?,
            marker: publisher(node, &p.marker_topic, &p.marker_qos)?,
            image_marker: publisher(node, &p.image_marker_topic, &p.marker_qos)?,
            detections: publisher(node, &p.detections_topic, &p.ellipse_qos)?,
            estimate: EstimatePublishers {
                estimate: publisher(node, &p.ellipsoid_topic, &p.ellipse_qos)?,
                marker: publisher(node, &p.ellipsoid_marker_topic, &p.marker_qos)?,
                pose: publisher(node, &p.ellipsoid_pose_topic, &p.ellipse_qos)?,
                tf: if p.ellipsoid_enabled && !p.ellipsoid_tf_frame.is_empty() {
                    Some((
                        publisher(node, &p.tf_topic, &TF_QOS)?,
                        p.ellipsoid_tf_frame.clone(),
                    ))
                } else {
                    None
                },
            },
        };
        let tf_poses = (p.ellipsoid_enabled && !p.ellipsoid_target_frame.is_empty()).then(|| {
            TfPoses::new(&p.ellipsoid_target_frame, p.ellipsoid.pose_history_ns)
                .ignoring_child(&p.ellipsoid_tf_frame)
        });
        Ok(Self {
            topics: TopicNames::new(namespace, p),
            graph: GraphWatch::new(watched_topics(namespace, p)),
            next_graph_check: Duration::ZERO,
            estimator: p
                .ellipsoid_enabled
                .then(|| EllipsoidEstimator::new(p.ellipsoid)),
            wired,
            live: params.clone(),
            params,
            pipeline,
            outputs,
            inputs: None,
            pose_frame: tf_poses
                .as_ref()
                .map_or_else(|| String::from("target"), |t| t.target_frame().to_owned()),
            tf_poses,
            tf_refusal_logged: None,
            size_mismatch_logged: None,
            frame_mismatch_logged: None,
            before_epoch_logged: false,
            camera: None,
            debug_decoder: Decoder::new(),
        })
    }

    /// Checks our topics against the endpoints discovered so far (every
    /// [`GRAPH_CHECK_PERIOD`]) and logs each new problem once.
    fn check_graph(&mut self, node: &Node, participant: &DomainParticipant, now: Duration) {
        if now < self.next_graph_check {
            return;
        }
        self.next_graph_check = now + GRAPH_CHECK_PERIOD;
        let remotes = remote_endpoints(participant);
        for p in self.graph.update(&remotes, self.inputs.is_some()) {
            ros_log!(*node, LogLevel::Warn, "{}", p.text);
        }
    }

    /// Subscribes the image, the CameraInfo and the camera poses.
    fn activate(&mut self, node: &mut Node) -> Result<(), NodeError> {
        let p = &self.wired;
        let image = if p.use_compressed {
            ImageSub::Compressed(subscription(node, &p.compressed_topic, &p.image_qos)?)
        } else {
            ImageSub::Raw(subscription(node, &p.image_topic, &p.image_qos)?)
        };
        let camera_info = subscription(node, &p.camera_info_topic, &p.camera_info_qos)?;
        // Camera poses (the camera's optical frame in the target frame) for the ellipsoid
        // estimator: PoseStamped with the camera_info QoS, or TF with tf2_ros's QoS.
        let poses = if self.tf_poses.is_some() {
            PoseInput::Tf {
                dynamic: subscription(node, &p.tf_topic, &TF_QOS)?,
                fixed: subscription(node, &p.tf_static_topic, &TF_STATIC_QOS)?,
            }
        } else {
            PoseInput::Topic(subscription(node, &p.pose_topic, &p.camera_info_qos)?)
        };
        self.inputs = Some(Inputs {
            image,
            camera_info,
            poses,
        });
        Ok(())
    }

    /// Applies the parameter changes accepted since the last turn (see [`RUNTIME_PARAMETERS`]).
    fn apply_parameter_changes(
        &mut self,
        changes: &Mutex<Vec<(String, ParamValue)>>,
        node: &ros2_client::Node,
    ) {
        let pending = match changes.lock() {
            Ok(mut q) if !q.is_empty() => std::mem::take(&mut *q),
            _ => return,
        };
        let was_enabled = self.live.enabled;
        for (name, value) in &pending {
            match self.live.set(name, value) {
                Ok(()) => ros_log!(*node, LogLevel::Info, "parameter {name} set to {value:?}"),
                Err(e) => ros_log!(*node, LogLevel::Warn, "parameter change refused: {e}"),
            }
        }
        if self.live.enabled != was_enabled {
            log_pause_state(node, self.live.enabled);
        }
        // (The resize mode is fixed at start-up: keep the one in force.)
        self.pipeline.set_options(PipelineOptions {
            resize: self.pipeline.options().resize,
            ..self.live.pipeline_options()
        });
        if let Some(est) = self.estimator.as_mut() {
            est.set_config(self.live.ellipsoid);
        }
        if let Some(tf) = self.tf_poses.as_mut() {
            tf.set_wait(self.live.ellipsoid.pose_history_ns);
        }
    }

    /// Takes the CameraInfos and poses waiting.
    fn take_camera_and_poses(&mut self, node: &Node, health: &mut Health) {
        let Some(inputs) = &self.inputs else {
            return;
        };
        while let Ok(Some((info, _))) = inputs.camera_info.take() {
            // Parsed once per message, for the estimator and the marker alike.
            let parsed = camera_from_camera_info(&info, self.params.ellipsoid.rectified);
            if let Some(est) = self.estimator.as_mut() {
                if let Ok(model) = &parsed {
                    est.set_camera(model.clone());
                }
                // Said once per reason, not at the camera's rate; the diagnostics repeat it.
                if health.camera_info(parsed.as_ref().map(|_| ()).map_err(|e| e.to_string())) {
                    match health.camera_refusal() {
                        Some(e) => ros_log!(
                            *node,
                            LogLevel::Warn,
                            "camera_info ignored by the ellipsoid estimator: {e}"
                        ),
                        None => ros_log!(
                            *node,
                            LogLevel::Info,
                            "camera_info taken by the ellipsoid estimator"
                        ),
                    }
                }
            }
            self.camera = parsed.ok();
        }
        let (pose, dynamic, fixed) = match &inputs.poses {
            PoseInput::Topic(pose) => (Some(pose), None, None),
            PoseInput::Tf { dynamic, fixed } => (None, Some(dynamic), Some(fixed)),
        };
        // TF: the static transforms first (a camera mount), then the moving ones.
        for (sub, is_static) in [(fixed, true), (dynamic, false)] {
            let Some(sub) = sub else {
                continue;
            };
            while let Ok(Some((m, _))) = sub.take() {
                let (Some(est), Some(tf)) = (self.estimator.as_mut(), self.tf_poses.as_mut())
                else {
                    continue;
                };
                for e in tf.add(&m, is_static) {
                    log_tf_refusal(node, &mut self.tf_refusal_logged, &e);
                }
                // As for a pose on the topic (below): the views this message completes now, in
                // one estimate (as the replay makes one per message).
                if let Some(stamp) = tf.resolve_into(est)
                    && self.live.enabled
                {
                    publish_estimate(est, stamp, &self.pose_frame, &self.outputs.estimate, health);
                }
            }
        }
        while let Some(Ok(Some((p, _)))) = pose.map(Subscription::take) {
            let Some(est) = self.estimator.as_mut() else {
                continue;
            };
            let checked = pose_from_camera_in_target(&p.pose)
                .map_err(|e| e.to_string())
                .and_then(|pose| Ok((clock_ns(p.header.stamp).map_err(|e| e.to_string())?, pose)));
            match checked {
                Ok((stamp, pose)) => {
                    self.pose_frame.clone_from(&p.header.frame_id);
                    est.add_pose(stamp, pose);
                    // A pose that arrives after its ellipse completes a view now (as in the
                    // replay), not at the next image. Paused, the node publishes nothing: the
                    // views this pose completes (or that the rate held back) go into the first
                    // estimate after it is enabled again.
                    if self.live.enabled {
                        publish_estimate(
                            est,
                            stamp,
                            &self.pose_frame,
                            &self.outputs.estimate,
                            health,
                        );
                    }
                }
                Err(e) => tracing::warn!("pose {} ignored: {e}", p.header.stamp),
            }
        }
    }

    /// One turn of the processing loop: waits (at most 100 ms, so that the caller notices the
    /// stop flag, the services and the diagnostics' period) for an image, takes the CameraInfos
    /// and poses waiting, and processes the newest image. Inactive, it only waits.
    fn turn(&mut self, node: &Node, m: &mut Monitor) {
        self.process_inputs(node, m);
        self.log_time_jumps(node);
        self.log_size_mismatch(node);
    }

    /// `~/reset_ellipsoid`: the estimator starts over — its views, the ellipses waiting for a
    /// pose, the poses and the rate limit go, its camera stays — as when the stamps go back
    /// (for a navigation filter that re-initialised its poses, or a new target). The TF
    /// buffer keeps its transforms: they are no estimate. Says what was forgotten.
    fn reset_ellipsoid(&mut self) -> Result<String, String> {
        reset_estimator(self.estimator.as_mut())
    }

    /// Says on `/rosout`, once per case, when the images are not of the size their
    /// `CameraInfo` describes (their ellipses are then left out of the ellipsoid estimate), or
    /// not in its frame.
    fn log_size_mismatch(&mut self, node: &Node) {
        let Some(est) = self.estimator.as_ref() else {
            return;
        };
        if let Some(m) = new_case(est.size_mismatch(), &mut self.size_mismatch_logged) {
            ros_log!(*node, LogLevel::Warn, "{m}");
        }
        if let Some(m) = new_case(
            est.frame_mismatch().cloned(),
            &mut self.frame_mismatch_logged,
        ) {
            ros_log!(*node, LogLevel::Warn, "{m}");
        }
    }

    /// Says on `/rosout` when the stamps went back and the estimator (or the TF buffer)
    /// started over ([`crate::estimator`]'s module docs).
    fn log_time_jumps(&mut self, node: &Node) {
        if let Some(j) = self.tf_poses.as_mut().and_then(TfPoses::take_time_jump) {
            ros_log!(
                *node,
                LogLevel::Warn,
                "/tf: {j} (a recording looped, or a simulator restarted?): the dynamic transforms are forgotten, the static ones kept"
            );
        }
        if let Some(j) = self
            .estimator
            .as_mut()
            .and_then(EllipsoidEstimator::take_time_jump)
        {
            ros_log!(
                *node,
                LogLevel::Warn,
                "{j} (a recording looped, or a simulator restarted?): the ellipsoid estimator starts over (its views, poses and rate limit)"
            );
        }
    }

    /// One turn's inputs: the camera info and poses, then the newest image.
    fn process_inputs(&mut self, node: &Node, m: &mut Monitor) {
        let Some(inputs) = &self.inputs else {
            smol::block_on(smol::Timer::after(Duration::from_millis(100)));
            return;
        };
        let first = smol::block_on(smol::future::or(
            async { Some(inputs.image.wait().await) },
            async {
                smol::Timer::after(Duration::from_millis(100)).await;
                None
            },
        ));
        self.take_camera_and_poses(node, &mut m.health);
        let Some(inputs) = &self.inputs else {
            return;
        };
        let mut latest = match first {
            None => return,
            Some(Err(e)) => {
                ros_log!(*node, LogLevel::Warn, "cannot read an image sample: {e}");
                return;
            }
            Some(Ok(f)) => f,
        };
        let stats = &mut m.stats;
        stats.received += 1;
        let (newest, dropped, err) = keep_latest(latest, || inputs.image.take());
        latest = newest;
        stats.received += dropped;
        if m.health
            .image_received(m.started.elapsed(), latest.header())
        {
            ros_log!(
                *node,
                LogLevel::Warn,
                "{}",
                crate::diagnostics::unstamped_text(&self.topics.image)
            );
        }
        if let Some(e) = err {
            ros_log!(*node, LogLevel::Warn, "cannot read an image sample: {e}");
        }
        if !self.live.enabled {
            // Paused: the samples are taken (so that the queue holds no stale frame when the
            // node is enabled again) and discarded.
            stats.paused += 1 + dropped;
            drop(latest);
            report_status(&mut m.last_report, stats);
            return;
        }
        stats.dropped += dropped;
        let result: Result<FrameResult, PipelineError> = match &latest {
            Frame::Raw(img) => self.pipeline.process_image(img),
            Frame::Compressed(c) => self.pipeline.process_compressed(c),
        };
        let frame = match result {
            Ok(f) => f,
            Err(e) => {
                stats.failed += 1;
                // (Named by its topic too: the pipeline status is read without the logs.)
                let failure = format!(
                    "frame {} on {}: {e}",
                    latest.header().stamp,
                    self.topics.image
                );
                ros_log!(*node, LogLevel::Error, "{failure}; skipped");
                m.health.frame_failed(failure);
                report_status(&mut m.last_report, stats);
                return;
            }
        };
        stats.processed += 1;
        m.health.frame_processed(frame.timings);
        m.health.ellipse_published(&frame.ellipse);
        match self.outputs.ellipse.publish(frame.ellipse.clone()) {
            Ok(()) => stats.published += 1,
            Err(e) => tracing::warn!("cannot publish the ellipse: {e:?}"),
        }
        let detections = frame.detections(&self.params.detection_class_id);
        if let Err(e) = self.outputs.detections.publish(detections) {
            tracing::warn!("cannot publish the detections: {e:?}");
        }
        if let Some(est) = self.estimator.as_mut() {
            let tf = self.tf_poses.as_mut();
            match add_image_view(est, tf, frame.gaussian, &frame.ellipse) {
                Ok(stamp) => {
                    self.before_epoch_logged = false;
                    publish_estimate(
                        est,
                        stamp,
                        &self.pose_frame,
                        &self.outputs.estimate,
                        &mut m.health,
                    );
                }
                // The ellipse is published (with its stamp); only the estimate leaves it out.
                Err(e) if !self.before_epoch_logged => {
                    self.before_epoch_logged = true;
                    ros_log!(*node, LogLevel::Warn, "image on {}: {e}", self.topics.image);
                }
                Err(e) => tracing::debug!("image on {}: {e}", self.topics.image),
            }
        }
        if node.subscription_count(&self.topics.debug) > 0 {
            let (hm, hw, hh) = self.pipeline.heatmap();
            let view = match &latest {
                Frame::Raw(img) => ImageView::from_image(img).ok(),
                Frame::Compressed(c) => self.debug_decoder.decode(c).ok(),
            };
            if let Some(view) = view {
                let img = debug_image::render(&view, &frame.ellipse, hm, hw, hh);
                if let Err(e) = self.outputs.debug.publish(img) {
                    tracing::debug!("debug image not published: {e:?}");
                }
            }
        }
        if node.subscription_count(&self.topics.image_marker) > 0
            && let Err(e) = self
                .outputs
                .image_marker
                .publish(debug_image::image_marker(&frame.ellipse))
        {
            tracing::debug!("image marker not published: {e:?}");
        }
        // None for images of another size than the CameraInfo describes (the estimator's
        // status says so).
        if node.subscription_count(&self.topics.marker) > 0
            && let Some(model) = &self.camera
            && let Some(marker) = debug_image::marker(&frame.ellipse, model, self.live.marker_depth)
            && let Err(e) = self.outputs.marker.publish(marker)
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
        report_status(&mut m.last_report, &m.stats);
    }

    /// Says on `/rosout` what the node now listens to.
    fn log_listening(&self, node: &Node, env: &DdsEnv) {
        let spec = self.pipeline.spec();
        ros_log!(
            *node,
            LogLevel::Info,
            "gaussloc {} ({}): model {} ({}×{} {:?}, {}), domain {}{}, listening on {}",
            env!("CARGO_PKG_VERSION"),
            ros2_client::COMPILED_ROS_DISTRO,
            self.params.model_path,
            spec.width,
            spec.height,
            spec.color,
            self.pipeline.resize_mode(),
            env.domain_id,
            if env.localhost_only {
                " (localhost only)"
            } else {
                ""
            },
            self.topics.image
        );
    }
}

/// The work of a lifecycle transition state on the node's configuration (see
/// [`crate::lifecycle`]): configuring loads the model and creates the publishers, activating
/// subscribes, deactivating unsubscribes, cleaning up, shutting down and error processing drop
/// everything. `why` receives the reason of a failure.
fn transition_work(
    state: State,
    configured: &mut Option<Configured>,
    node: &mut Node,
    names: &NodeNames,
    accepted: &Mutex<Accepted>,
    why: &mut Option<String>,
) -> Outcome {
    match state {
        State::Configuring => {
            let Ok(params) = accepted.lock().map(|a| a.params.clone()) else {
                *why = Some("parameter state poisoned".into());
                return Outcome::Error;
            };
            // (The parameter services check every change; this keeps `configure` from
            // building a node the command line would have refused, whatever the path.)
            if let Err(e) = params.check_for(names) {
                *why = Some(e.to_string());
                return Outcome::Failure;
            }
            let model = resolve_model_path(&params.model_path);
            let made = load_pipeline(&params)
                .map_err(|e| format!("loading the model {}: {e}", model.display()))
                .and_then(|pipeline| {
                    Configured::new(node, names, params, pipeline).map_err(|e| e.to_string())
                });
            match made {
                Ok(c) => {
                    *configured = Some(c);
                    Outcome::Success
                }
                Err(e) => {
                    *why = Some(e);
                    Outcome::Failure
                }
            }
        }
        State::Activating => match configured.as_mut().map(|c| c.activate(node)) {
            Some(Ok(())) => Outcome::Success,
            Some(Err(e)) => {
                *why = Some(e.to_string());
                Outcome::Failure
            }
            None => {
                *why = Some("not configured".into());
                Outcome::Error
            }
        },
        State::Deactivating => {
            if let Some(c) = configured.as_mut() {
                c.inputs = None;
            }
            Outcome::Success
        }
        State::CleaningUp | State::ShuttingDown | State::ErrorProcessing => {
            *configured = None;
            Outcome::Success
        }
        // Primary states do no work (the machine never asks for it).
        State::Unconfigured | State::Inactive | State::Active | State::Finalized => {
            Outcome::Success
        }
    }
}

/// Who reports: the node's full name, its namespace, its lifecycle state (managed only).
struct HealthContext<'a> {
    node: &'a str,
    names: &'a NodeNames,
    state: Option<State>,
}

/// Publishes the health report with the parameters in force `p` (unconfigured: those
/// `configure` would take) and the configured node's estimator, if any.
fn report_health(
    monitor: &mut Monitor,
    now: Duration,
    p: &NodeParams,
    configured: Option<&Configured>,
    who: &HealthContext<'_>,
    publisher: &Publisher<DiagnosticArray>,
) {
    // The topics as opened, remapped: those the graph watch names its problems by.
    let topics = TopicNames::new(&who.names.namespace, &p.wired(who.names));
    let execution_provider = p.execution_provider.to_string();
    let centre_covariance = configured.map(|c| {
        crate::calibration::centre_covariance_text(c.pipeline.spec().centre_uncertainty.as_ref())
    });
    let estimator = configured.and_then(|c| c.estimator.as_ref());
    let pose_error = configured
        .and_then(|c| c.tf_poses.as_ref())
        .and_then(TfPoses::last_error)
        .map(ToString::to_string);
    let ctx = ReportContext {
        node: who.node,
        image_topic: &topics.image,
        camera_info_topic: &topics.camera_info,
        pose_topic: &topics.pose,
        pose_error: pose_error.as_deref(),
        model: &p.model_path,
        centre_covariance: centre_covariance.as_deref(),
        execution_provider: &execution_provider,
        enabled: p.enabled,
        lifecycle: who.state.map(State::label),
        image_timeout: Duration::from_secs_f64(p.diagnostics_image_timeout),
        estimator: p.ellipsoid_enabled.then(|| match estimator {
            Some(e) => EstimatorState {
                has_intrinsics: e.has_intrinsics(),
                views: e.window_len(),
                waiting_for_pose: e.pending_len(),
                poses: e.poses_len(),
                skipped: e.skipped(),
                outside_lens: e.outside_lens(),
                restarts: e.restarts(),
                size_mismatch: e.size_mismatch(),
                size_mismatches: e.size_mismatches(),
                estimate_interval: Duration::from_nanos(p.ellipsoid.min_interval_ns),
            },
            None => EstimatorState::default(),
        }),
        graph_problems: configured.map_or(&[], |c| c.graph.current()),
    };
    publish_diagnostics(&mut monitor.health, now, &monitor.stats, &ctx, publisher);
}

/// How long the writers outlive the node's last turn at shutdown, for reliable readers to
/// recover the last samples.
const LAST_OUTPUTS_GRACE: Duration = Duration::from_millis(250);

/// How long a managed node, once finalized (`shutdown`), goes on answering `get_state` and the
/// other queries before it exits: Nav2's lifecycle manager asks for the state after each
/// transition, with a 2 s timeout.
const FINALIZED_LINGER: Duration = Duration::from_secs(5);

/// Runs the node until `stop` is set (or, managed, until it is shut down). An unmanaged node's
/// pipeline must have been built with the parameters' model ([`load_pipeline`]).
pub fn run(
    params: &NodeParams,
    names: &NodeNames,
    env: &DdsEnv,
    start: Start,
    stop: Arc<AtomicBool>,
) -> Result<NodeStats, NodeError> {
    let ctx = context(env)?;
    let managed = matches!(start, Start::Managed);
    // The parameter services are the node's own (crate::param_services: descriptors with
    // descriptions and ranges); ros2-client keeps the values, the validator and the events.
    let mut options = NodeOptions::new()
        .enable_rosout(true)
        .start_parameter_services(false);
    for (name, value) in params.to_parameters() {
        options = options.declare_parameter(&name, to_ros_value(&value));
    }
    // `ros2 param set`: the validator checks a change against a copy of the parameters (so a
    // bad value is refused with the same message as on the command line), the set action queues
    // it for the processing loop. Both also see the declarations: accept them until the node
    // exists. A managed node takes the start-up parameters too while unconfigured
    // (`configure` reads them), only the runtime ones once configured.
    let locked = Arc::new(AtomicBool::new(false));
    let accepted = Arc::new(Mutex::new(Accepted {
        params: params.clone(),
        unconfigured: managed,
    }));
    let changes: Arc<Mutex<Vec<(String, ParamValue)>>> = Arc::default();
    // Set by the parameter services while they set a batch checked as a whole
    // (`set_parameters_atomically`): the checks across parameters were done on the batch.
    let batch_applying = Arc::new(AtomicBool::new(false));
    let (lock, view) = (Arc::clone(&locked), Arc::clone(&accepted));
    let checked_names = names.clone();
    let applying = Arc::clone(&batch_applying);
    options = options.parameter_validator(Box::new(move |name: &str, v: &ParameterValue| {
        if name == "use_sim_time" || !lock.load(Ordering::SeqCst) {
            return Ok(());
        }
        let view = view
            .lock()
            .map_err(|_| "parameter state poisoned".to_string())?;
        // (The checks across parameters too: a managed node's start-up parameters change
        // while it is unconfigured.)
        view.changed(name, v, &checked_names, !applying.load(Ordering::SeqCst))
            .map(drop)
    }));
    let (lock, view, queue) = (
        Arc::clone(&locked),
        Arc::clone(&accepted),
        Arc::clone(&changes),
    );
    let checked_names = names.clone();
    let applying = Arc::clone(&batch_applying);
    options = options.parameter_set_action(Box::new(move |name: &str, v: &ParameterValue| {
        if name == "use_sim_time" || !lock.load(Ordering::SeqCst) {
            return Ok(());
        }
        // Checked again under the lock `configure` takes to read the parameters: a change
        // validated just before the node left the unconfigured state is refused, not lost.
        let mut view = view
            .lock()
            .map_err(|_| "parameter state poisoned".to_string())?;
        let (trial, value) =
            view.changed(name, v, &checked_names, !applying.load(Ordering::SeqCst))?;
        view.params = trial;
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

    let diagnostics_pub: Publisher<DiagnosticArray> = publisher(
        &mut node,
        &params.wired(names).diagnostics_topic,
        &params.diagnostics_qos,
    )?;
    let (view, checked_names) = (Arc::clone(&accepted), names.clone());
    let batch_check: crate::param_services::BatchCheck = Box::new(move |batch| {
        let view = view
            .lock()
            .map_err(|_| "parameter state poisoned".to_string())?;
        view.check_batch(batch, &checked_names)
    });
    let parameter_services =
        ParameterServices::new(&mut node, names, managed, batch_check, batch_applying)?;
    // `~/enable` (std_srvs/SetBool).
    let enable_server: Server<SetBoolRequest, SetBoolResponse> =
        server(&mut node, names, ENABLE_SERVICE, ("std_srvs", "SetBool"))?;
    // `~/reset_ellipsoid` (std_srvs/Trigger).
    let reset_server: Server<TriggerRequest, TriggerResponse> = server(
        &mut node,
        names,
        RESET_ELLIPSOID_SERVICE,
        ("std_srvs", "Trigger"),
    )?;
    let mut lifecycle = if managed {
        Some(LifecycleInterface::new(
            &mut node,
            names,
            Arc::clone(&accepted),
        )?)
    } else {
        None
    };
    let bond = if managed {
        Bond::new(&mut node, names, params.bond_heartbeat_period)?
    } else {
        None
    };
    let mut configured = match start {
        Start::Loaded(pipeline) => {
            let mut c = Configured::new(&mut node, names, params.clone(), *pipeline)?;
            c.activate(&mut node)?;
            Some(c)
        }
        Start::Managed => None,
    };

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

    let node_fq = names.fully_qualified();
    match &configured {
        Some(c) => c.log_listening(&node, env),
        None => ros_log!(
            node,
            LogLevel::Info,
            "gaussloc {} ({}): managed node {node_fq}, unconfigured; `ros2 lifecycle set {node_fq} configure` loads the model ({}), `activate` then subscribes to the camera",
            env!("CARGO_PKG_VERSION"),
            ros2_client::COMPILED_ROS_DISTRO,
            params.model_path
        ),
    }
    if !params.enabled {
        log_pause_state(&node, false);
    }

    // For the endpoints discovery knows of (the graph check).
    let participant = ctx.domain_participant();
    let mut monitor = Monitor {
        stats: NodeStats::default(),
        health: Health::new(Duration::ZERO),
        started: Instant::now(),
        last_report: Instant::now(),
    };
    while !stop.load(Ordering::SeqCst) {
        parameter_services.serve(&node);
        let inactive =
            (lifecycle.as_ref().map(|lc| lc.machine.state())).filter(|s| *s != State::Active);
        serve_enable(&node, &enable_server, inactive);
        serve_reset_ellipsoid(&node, &reset_server, configured.as_mut());
        if let Some(lc) = lifecycle.as_mut() {
            lc.serve_queries();
            while let Ok(Some((id, request))) = lc.change_state.receive_request() {
                let mut why = None;
                let result = lc.change(&request, |state| {
                    transition_work(
                        state,
                        &mut configured,
                        &mut node,
                        names,
                        &accepted,
                        &mut why,
                    )
                });
                if let Some(b) = &bond {
                    // Before the answer, as Nav2 nodes break their bond in on_deactivate.
                    b.follow(lc.machine.state() == State::Active);
                }
                let success = match &result {
                    Ok(c) if c.outcome == Outcome::Success => {
                        ros_log!(
                            node,
                            LogLevel::Info,
                            "lifecycle: {} done, now {}",
                            c.requested.label,
                            c.state.label()
                        );
                        if c.state == State::Active
                            && let Some(conf) = &configured
                        {
                            conf.log_listening(&node, env);
                        }
                        if c.requested.id == 1 {
                            // A new estimator: what the health said of the last one's
                            // CameraInfo and triangulations no longer holds.
                            monitor.health.estimator_replaced();
                        }
                        true
                    }
                    Ok(c) => {
                        ros_log!(
                            node,
                            LogLevel::Error,
                            "lifecycle: {} failed ({}), now {}",
                            c.requested.label,
                            why.as_deref().unwrap_or("no reason given"),
                            c.state.label()
                        );
                        false
                    }
                    Err(e) => {
                        ros_log!(node, LogLevel::Warn, "lifecycle: {e}");
                        false
                    }
                };
                if let Err(e) = lc
                    .change_state
                    .send_response(id, ChangeStateResponse { success })
                {
                    tracing::warn!("cannot answer the change_state service: {e:?}");
                }
            }
            if lc.machine.state() == State::Finalized {
                // Nav2's lifecycle manager asks `get_state` right after each `change_state`
                // (2 s timeout) and, unanswered, stops its shutdown sequence at this node,
                // leaving the nodes after it running. So the finalized node goes on answering
                // the lifecycle queries and the parameter services for `FINALIZED_LINGER` (or
                // until SIGINT), refusing any transition, and then exits. (This also leaves the
                // answer and the last transition event time to go out.)
                let until = Instant::now() + FINALIZED_LINGER;
                while Instant::now() < until && !stop.load(Ordering::SeqCst) {
                    lc.serve_queries();
                    parameter_services.serve(&node);
                    while let Ok(Some((id, _))) = lc.change_state.receive_request() {
                        let refused = ChangeStateResponse { success: false };
                        if let Err(e) = lc.change_state.send_response(id, refused) {
                            tracing::warn!("cannot answer the change_state service: {e:?}");
                        }
                    }
                    std::thread::sleep(Duration::from_millis(20));
                }
                break;
            }
        }
        match configured.as_mut() {
            Some(c) => c.apply_parameter_changes(&changes, &node),
            None => log_unconfigured_changes(&changes, &node),
        }
        // Checked on every turn (at least every 100 ms), so reports keep coming while paused,
        // inactive, while frames fail and while no image arrives.
        let now = monitor.started.elapsed();
        if let Some(c) = configured.as_mut() {
            c.check_graph(&node, &participant, now);
        }
        let period = match &configured {
            Some(c) => c.live.diagnostics_period,
            None => accepted
                .lock()
                .map_or(params.diagnostics_period, |a| a.params.diagnostics_period),
        };
        if monitor.health.due(now, Duration::from_secs_f64(period)) {
            // Unconfigured, the report names what `configure` would take.
            let idle;
            let p = match &configured {
                Some(c) => &c.live,
                None => {
                    idle = accepted
                        .lock()
                        .map_or_else(|_| params.clone(), |a| a.params.clone());
                    &idle
                }
            };
            let ctx = HealthContext {
                node: &node_fq,
                names,
                state: lifecycle.as_ref().map(|lc| lc.machine.state()),
            };
            report_health(
                &mut monitor,
                now,
                p,
                configured.as_ref(),
                &ctx,
                &diagnostics_pub,
            );
        }
        match configured.as_mut() {
            Some(c) => c.turn(&node, &mut monitor),
            None => {
                smol::block_on(smol::Timer::after(Duration::from_millis(100)));
            }
        }
    }
    let stats = monitor.stats;
    ros_log!(
        node,
        LogLevel::Info,
        "shutting down: {} images received, {} processed, {} dropped (newer frame waiting), {} failed, {} discarded while paused",
        stats.received,
        stats.processed,
        stats.dropped,
        stats.failed,
        stats.paused
    );
    // A formed bond is broken (SIGINT while active), before the node's entities go.
    drop(bond);
    node.stop_spinner();
    let _ = spin_thread.join();
    // Subscriptions first, then publishers, services, the node, the context.
    if let Some(c) = configured.as_mut() {
        c.inputs = None;
    }
    // The last outputs (the frame in flight at SIGINT, the shutdown message) go out now, but a
    // reliable reader repairs a lost packet only while the writer lives: give it a moment
    // (ros2-client has no wait for acknowledgements).
    std::thread::sleep(LAST_OUTPUTS_GRACE);
    drop(configured);
    drop(lifecycle);
    drop(diagnostics_pub);
    drop(enable_server);
    drop(parameter_services);
    drop(reset_server);
    drop(node);
    drop(ctx);
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each case once, and again after it was over.
    #[test]
    fn new_cases_are_said_once() {
        let mut logged = None;
        let said: Vec<Option<u8>> = [Some(1), Some(1), Some(2), None, None, Some(2)]
            .into_iter()
            .map(|now| new_case(now, &mut logged))
            .collect();
        assert_eq!(said, [Some(1), None, Some(2), None, None, Some(2)]);
    }

    /// `~/reset_ellipsoid`'s answers: what was forgotten, and the estimator empty; without
    /// an estimator, the reason.
    #[test]
    fn reset_says_what_the_estimator_forgot() {
        use crate::camera::Pose;
        let mut est = EllipsoidEstimator::new(Default::default());
        est.add_pose(1_000, Pose::identity());
        est.add_pose(2_000, Pose::identity());
        let answer = reset_estimator(Some(&mut est)).unwrap();
        assert_eq!(
            answer,
            "the ellipsoid estimator starts over: 0 views, 0 ellipses waiting for a pose and 2 \
             poses forgotten"
        );
        assert_eq!(est.poses_len(), 0);
        let refused = reset_estimator(None).unwrap_err();
        assert!(refused.contains("ellipsoid.enabled is false"), "{refused}");
    }

    #[test]
    fn message_types_come_from_the_message_structs() {
        assert_eq!(message_type::<TFMessage>(), ("tf2_msgs", "TFMessage"));
        assert_eq!(
            message_type::<Detection2DArray>(),
            ("vision_msgs", "Detection2DArray")
        );
        assert_eq!(message_type::<BondStatus>(), ("bond", "Status"));
        assert_eq!(
            MessageTypeName::new(message_type::<Image>().0, message_type::<Image>().1)
                .dds_msg_type(),
            "sensor_msgs::msg::dds_::Image_"
        );
    }

    /// The graph check covers every topic the node publishes or subscribes (all the `*_topic`
    /// parameters but the replay's ground truth), with the types the node creates them with.
    #[test]
    fn every_topic_of_the_node_is_watched() {
        let topics = |p: &NodeParams| -> std::collections::BTreeSet<String> {
            watched_topics("/", p)
                .into_iter()
                .map(|w| w.topic)
                .collect()
        };
        let defaults = NodeParams::default();
        let mut other = defaults.clone();
        other.use_compressed = true;
        other.ellipsoid_target_frame = "target".into();
        other.ellipsoid_tf_frame = "gaussloc_target".into();
        let watched: std::collections::BTreeSet<String> =
            topics(&defaults).union(&topics(&other)).cloned().collect();
        let every: std::collections::BTreeSet<String> = defaults
            .to_parameters()
            .into_iter()
            .filter(|(name, _)| name.ends_with("_topic") && name != "ground_truth_topic")
            .map(|(_, v)| match v {
                ParamValue::String(s) => s,
                other => panic!("{other:?}"),
            })
            .collect();
        assert_eq!(watched, every);
        let image = |p: &NodeParams| watched_topics("/", p).remove(0);
        assert_eq!(image(&defaults).type_name, Image::TYPE_NAME);
        assert_eq!(image(&other).type_name, CompressedImage::TYPE_NAME);
        assert_eq!(image(&other).qos_param, Some("image_qos"));
        // With TF in and out, /tf is both a subscription and a publisher.
        let tf: Vec<_> = watched_topics("/", &other)
            .into_iter()
            .filter(|w| w.topic == "/tf")
            .map(|w| w.direction)
            .collect();
        assert_eq!(
            tf,
            [
                crate::graph::Direction::Subscription,
                crate::graph::Direction::Publisher
            ]
        );
        // Relative names are resolved in the node's namespace, as the node creates them.
        let mut relative = defaults.clone();
        relative.image_topic = "image".into();
        assert_eq!(
            watched_topics("/chaser", &relative)[0].topic,
            "/chaser/image"
        );
    }

    /// `--log-level` sets the least severity published on `/rosout`: `warn` leaves `info`
    /// out (as rcl leaves out messages below the logger's level), `error` the warnings too.
    #[test]
    fn rosout_follows_the_log_level() {
        use crate::params::LogSeverity;
        assert!(rosout_enabled(LogLevel::Info) && !rosout_enabled(LogLevel::Debug));
        set_rosout_level(LogSeverity::Warn);
        let warn = [LogLevel::Info, LogLevel::Warn, LogLevel::Error].map(rosout_enabled);
        set_rosout_level(LogSeverity::Error);
        let error = [LogLevel::Warn, LogLevel::Error, LogLevel::Fatal].map(rosout_enabled);
        set_rosout_level(LogSeverity::Debug);
        let debug = rosout_enabled(LogLevel::Debug);
        set_rosout_level(LogSeverity::Info);
        assert_eq!(warn, [false, true, true]);
        assert_eq!(error, [false, true, true]);
        assert!(debug);
    }

    /// A message below `--log-level` still gives the `tracing` event `rosout!` would (its
    /// target and text), so that one `RUST_LOG` filter treats the node's messages alike.
    #[test]
    fn a_message_left_out_of_rosout_is_still_traced_as_rosout() {
        #[derive(Clone, Default)]
        struct Buffer(Arc<Mutex<Vec<u8>>>);
        impl std::io::Write for Buffer {
            fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
                self.0.lock().unwrap().extend_from_slice(b);
                Ok(b.len())
            }
            fn flush(&mut self) -> std::io::Result<()> {
                Ok(())
            }
        }
        let buffer = Buffer::default();
        let writer = buffer.clone();
        let subscriber = tracing_subscriber::fmt()
            .with_env_filter(tracing_subscriber::EnvFilter::new(
                "ros2_client::rosout=info",
            ))
            .with_writer(move || writer.clone())
            .with_ansi(false)
            .finish();
        tracing::subscriber::with_default(subscriber, || {
            trace_only(LogLevel::Info, "loc", "parameter threads set");
            trace_only(LogLevel::Debug, "loc", "filtered out");
        });
        let text = String::from_utf8(buffer.0.lock().unwrap().clone()).unwrap();
        assert!(
            text.contains("INFO")
                && text.contains("ros2_client::rosout: [rosout] (loc) parameter threads set"),
            "{text}"
        );
        assert!(!text.contains("filtered out"), "{text}");
    }

    /// A broadcaster that keeps sending the same bad transform is logged once, whatever the
    /// stamps; another reason, or another edge, is logged again.
    #[test]
    fn each_tf_refusal_is_logged_once() {
        let refused = |child: &str, sec, reason: &str| TfError::Refused {
            parent: "target".into(),
            child: child.into(),
            stamp: Time::new(sec, 0),
            reason: reason.into(),
        };
        let mut logged = None;
        assert!(is_new_refusal(
            &mut logged,
            &refused("chaser", 1, "invalid quaternion")
        ));
        assert!(!is_new_refusal(
            &mut logged,
            &refused("chaser", 2, "invalid quaternion")
        ));
        assert!(is_new_refusal(
            &mut logged,
            &refused("chaser", 3, "empty frame id")
        ));
        assert!(is_new_refusal(
            &mut logged,
            &refused("mount", 3, "empty frame id")
        ));
        assert!(is_new_refusal(
            &mut logged,
            &refused("chaser", 4, "invalid quaternion")
        ));
    }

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
    fn which_parameters_may_be_set_in_which_state() {
        let unmanaged = Accepted {
            params: NodeParams::default(),
            unconfigured: false,
        };
        assert!(unmanaged.settable("confidence").is_ok());
        let refused = unmanaged.settable("model_path").unwrap_err();
        assert!(refused.contains("start-up only") && !refused.contains("unconfigured"));
        let mut managed = Accepted {
            params: NodeParams {
                lifecycle: true,
                ..NodeParams::default()
            },
            unconfigured: true,
        };
        assert!(managed.settable("model_path").is_ok());
        assert!(managed.settable("image_qos.depth").is_ok());
        for fixed in [
            "lifecycle",
            "bond_heartbeat_period",
            "diagnostics_topic",
            "diagnostics_qos.depth",
        ] {
            let e = managed.settable(fixed).unwrap_err();
            assert!(!e.contains("unconfigured"), "{fixed}: {e}");
        }
        managed.unconfigured = false;
        assert!(managed.settable("confidence").is_ok());
        let e = managed.settable("model_path").unwrap_err();
        assert!(e.contains("while the node is unconfigured"), "{e}");
    }

    /// `set_parameters_atomically` checks the batch as a whole before it sets any (rclcpp's
    /// order: a refused batch publishes no parameter event): one start-up parameter refuses the
    /// lot, by name; the checks across parameters see the result of all of them, so two topics
    /// may swap names in one batch although neither change alone would pass (helper-37's
    /// review: each was set, and set back on the first refusal).
    #[test]
    fn a_batch_is_checked_as_a_whole() {
        let names = NodeNames {
            namespace: "/".into(),
            name: "gaussloc".into(),
            topic_remaps: Vec::new(),
        };
        let p = |name: &str, value: ParameterValue| ros2_client::Parameter {
            name: name.into(),
            value,
        };
        let running = Accepted {
            params: NodeParams::default(),
            unconfigured: false,
        };
        assert!(
            running
                .check_batch(&[p("confidence", ParameterValue::Boolean(false))], &names)
                .is_ok()
        );
        let e = running
            .check_batch(
                &[
                    p("confidence", ParameterValue::Boolean(false)),
                    p("threads", ParameterValue::Integer(3)),
                ],
                &names,
            )
            .unwrap_err();
        assert!(
            e.starts_with("threads: ") && e.contains("start-up only"),
            "{e}"
        );
        let e = running
            .check_batch(&[p("ellipsoid.rate", ParameterValue::Double(-1.0))], &names)
            .unwrap_err();
        assert!(e.starts_with("ellipsoid.rate: "), "{e}");
        let unconfigured = Accepted {
            params: NodeParams {
                lifecycle: true,
                ..NodeParams::default()
            },
            unconfigured: true,
        };
        let (image, ellipse) = (
            unconfigured.params.image_topic.clone(),
            unconfigured.params.ellipse_topic.clone(),
        );
        let swap = [
            p("image_topic", ParameterValue::String(ellipse.clone())),
            p("ellipse_topic", ParameterValue::String(image)),
        ];
        assert!(unconfigured.check_batch(&swap, &names).is_ok());
        let e = unconfigured.check_batch(&swap[..1], &names).unwrap_err();
        assert!(
            e.contains("image_topic") && e.contains("ellipse_topic"),
            "{e}"
        );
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
