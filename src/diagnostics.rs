//! The node's health as ROS diagnostics: one `diagnostic_msgs/DiagnosticArray` per period on
//! `/diagnostics`, with a status for the 2-D pipeline and one for the ellipsoid estimator.
//!
//! This is what `diagnostic_updater` gives a C++ or Python node and what a GNC stack's
//! monitoring reads (the diagnostic aggregator, `rqt_robot_monitor`, Foxglove's *Diagnostics*
//! panel): a level (OK / WARN / ERROR), a one-line message and key–value details. Status names
//! follow the updater's `"<node>: <task>"` convention, so an aggregator's analyzer can match
//! them by prefix.
//!
//! [`Health`] is plain bookkeeping, free of DDS: the node feeds it events (an image arrived, a
//! frame was processed or refused, an estimate was published or refused) and asks it for a
//! report every period; time is passed in, so every rule is unit-tested with made-up clocks.
//! The report is about the running process (rates, wall-clock latencies), so it is not part of
//! the deterministic output: `gaussloc replay` writes no diagnostics.

use std::fmt::Display;
use std::time::Duration;

use crate::estimator::ImageSizeMismatch;
use crate::graph::Problem;
use crate::msgs::{DiagnosticStatus, EllipsoidEstimate, GaussianEllipse, Header, KeyValue, Time};
use crate::pipeline::StageTimings;
use crate::triangulation::MIN_VIEWS;

/// Counters of a node run (cumulative; also printed every 10 s and at shutdown).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NodeStats {
    /// Image samples taken from DDS.
    pub received: u64,
    /// Frames processed (the newest of each drain).
    pub processed: u64,
    /// Samples skipped because a newer one was waiting.
    pub dropped: u64,
    /// Frames the pipeline refused.
    pub failed: u64,
    /// Image samples discarded unprocessed while `enabled` was false.
    pub paused: u64,
    /// Ellipses published.
    pub published: u64,
}

/// What the estimator holds at report time ([`crate::estimator::EllipsoidEstimator`]'s
/// accessors).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EstimatorState {
    /// A `CameraInfo` was received (without it no ellipse is paired with a pose).
    pub has_intrinsics: bool,
    /// Views (ellipse + pose) in the window.
    pub views: usize,
    /// Ellipses waiting for a pose within the tolerance.
    pub waiting_for_pose: usize,
    /// Camera poses held for pairing.
    pub poses: usize,
    /// Ellipses left out (truncated, below `ellipsoid.min_confidence`, or beyond the lens
    /// model's field).
    pub skipped: u64,
    /// Of those, the ones the lens model could not undistort.
    pub outside_lens: u64,
    /// Times the stamps went back and the estimator started over (a looped recording).
    pub restarts: u64,
    /// The images are not of the size their `CameraInfo` describes (the last case, while it
    /// lasts), and the ellipses left out for it so far.
    pub size_mismatch: Option<ImageSizeMismatch>,
    pub size_mismatches: u64,
    /// The least interval between two estimates (`ellipsoid.rate`): an estimate older than
    /// three of them (and than `diagnostics.image_timeout`) while images arrive is late.
    pub estimate_interval: Duration,
}

/// The node's configuration as the report names it.
#[derive(Debug, Clone, Copy)]
pub struct ReportContext<'a> {
    /// Fully qualified node name (`/ns/gaussloc`): the statuses are `"<node>: pipeline"` and
    /// `"<node>: ellipsoid"`.
    pub node: &'a str,
    /// The image (or compressed image) topic subscribed.
    pub image_topic: &'a str,
    /// The `CameraInfo` topic.
    pub camera_info_topic: &'a str,
    /// Where the camera poses come from: the pose topic, or the TF topics and the target frame.
    pub pose_topic: &'a str,
    /// Why the last camera pose could not be had (a TF lookup's error), if any.
    pub pose_error: Option<&'a str>,
    /// The model file.
    pub model: &'a str,
    /// What the detections' pose covariance is
    /// ([`crate::calibration::centre_covariance_text`]; no model loaded: `None`).
    pub centre_covariance: Option<&'a str>,
    /// The execution provider's name.
    pub execution_provider: &'a str,
    /// The `enabled` parameter (false: paused).
    pub enabled: bool,
    /// A managed node's lifecycle state label (`None`: an unmanaged node, always active).
    pub lifecycle: Option<&'a str>,
    /// No image for this long is a warning (`diagnostics.image_timeout`).
    pub image_timeout: Duration,
    /// The estimator's state; `None` with `ellipsoid.enabled: false` (no ellipsoid status).
    pub estimator: Option<EstimatorState>,
    /// Other endpoints on the node's topics that cannot connect to it (a QoS mismatch or
    /// another type: [`crate::graph`]).
    pub graph_problems: &'a [Problem],
}

impl ReportContext<'_> {
    /// A managed node's state when it is not active (nothing is processed, by design).
    fn inactive_state(&self) -> Option<&str> {
        self.lifecycle.filter(|s| *s != "active")
    }
}

/// Most frame timings kept per period (a 10 kHz stream over a 1-s period); beyond it the
/// period's latency figures are those of its first frames.
const MAX_TIMINGS: usize = 10_000;

/// The last published estimate, as the report shows it.
#[derive(Debug, Clone, Copy, PartialEq)]
struct EstimateSummary {
    stamp: Time,
    num_views: u32,
    residual: f64,
    baseline_angle: f64,
}

/// The node's health bookkeeping between two reports.
///
/// ```
/// use std::time::Duration;
/// use gaussloc::diagnostics::{Health, NodeStats, ReportContext};
/// use gaussloc::msgs::{DiagnosticStatus, Header, Time};
/// use gaussloc::pipeline::StageTimings;
///
/// let ctx = ReportContext {
///     node: "/gaussloc", image_topic: "/camera/image_raw", camera_info_topic: "/camera/camera_info",
///     pose_topic: "/camera/pose", pose_error: None, model: "models/gaussloc.onnx", centre_covariance: None,
///     execution_provider: "cpu",
///     enabled: true, lifecycle: None, image_timeout: Duration::from_secs(5), estimator: None,
///     graph_problems: &[],
/// };
/// let mut health = Health::new(Duration::ZERO);
/// let mut stats = NodeStats::default();
/// let status = &health.report(Duration::from_secs(1), &stats, &ctx)[0];
/// assert_eq!(status.level, DiagnosticStatus::WARN); // no image yet
///
/// for i in 0..10 {
///     health.image_received(Duration::from_millis(1000 + 100 * i), &Header::new(Time::new(7, 0), "cam"));
///     health.frame_processed(StageTimings { inference: Duration::from_millis(40), ..Default::default() });
/// }
/// stats.received = 10;
/// stats.processed = 10;
/// let status = &health.report(Duration::from_secs(2), &stats, &ctx)[0];
/// assert_eq!(status.level, DiagnosticStatus::OK);
/// assert_eq!(status.name, "/gaussloc: pipeline");
/// assert_eq!(status.value("processing rate (Hz)"), Some("10.0"));
/// assert_eq!(status.value("inference median (ms)"), Some("40.0"));
/// ```
#[derive(Debug, Clone)]
pub struct Health {
    period_start: Duration,
    at_period_start: NodeStats,
    timings: Vec<StageTimings>,
    last_image: Option<(Duration, Time)>,
    frame_id: String,
    last_error: Option<String>,
    estimates: u64,
    last_estimate: Option<EstimateSummary>,
    /// When (the last image's arrival before it) the last estimate was published.
    last_estimate_at: Option<Duration>,
    estimate_refusal: Option<String>,
    camera_refusal: Option<String>,
    /// Images received stamped 0 (a camera driver that sets no stamp), over the run.
    unstamped: u64,
    /// The period's ellipses: confidence (NaN when not computed) and `truncated`.
    ellipses: Vec<(f64, bool)>,
}

impl Health {
    /// Forgets what it said of the ellipsoid estimator's CameraInfo and triangulations (a
    /// managed node's `configure` makes a new estimator); the counters and the last estimate
    /// stay.
    pub fn estimator_replaced(&mut self) {
        self.camera_refusal = None;
        self.estimate_refusal = None;
    }

    /// Starts the bookkeeping at `now` (any monotonic clock, e.g. the time since the node
    /// started).
    pub fn new(now: Duration) -> Self {
        Self {
            period_start: now,
            at_period_start: NodeStats::default(),
            timings: Vec::new(),
            last_image: None,
            frame_id: String::new(),
            last_error: None,
            estimates: 0,
            last_estimate: None,
            last_estimate_at: None,
            estimate_refusal: None,
            camera_refusal: None,
            unstamped: 0,
            ellipses: Vec::new(),
        }
    }

    /// Whether a report is due: `period` has passed since the last one (never for a zero
    /// period: diagnostics off).
    pub fn due(&self, now: Duration, period: Duration) -> bool {
        !period.is_zero() && now.saturating_sub(self.period_start) >= period
    }

    /// An image arrived at `now` with `header` (its frame id names the camera: the statuses'
    /// `hardware_id`). True when it is stamped 0 and the image before was not (or there was
    /// none): a camera driver that sets no stamp, for the node to say once.
    pub fn image_received(&mut self, now: Duration, header: &Header) -> bool {
        let unstamped = header.stamp == Time::default();
        let newly = unstamped && self.last_image.is_none_or(|(_, t)| t != Time::default());
        self.unstamped += u64::from(unstamped);
        self.last_image = Some((now, header.stamp));
        if self.frame_id != header.frame_id {
            self.frame_id.clone_from(&header.frame_id);
        }
        newly
    }

    /// A frame went through the pipeline in `timings`.
    pub fn frame_processed(&mut self, timings: StageTimings) {
        if self.timings.len() < MAX_TIMINGS {
            self.timings.push(timings);
        }
    }

    /// An ellipse was published: its confidence and whether it is truncated go into the
    /// period's figures (a confidence that falls, or ellipses cut by the border, are what
    /// losing the target looks like: docs/NODE.md, "No target in view").
    pub fn ellipse_published(&mut self, e: &GaussianEllipse) {
        if self.ellipses.len() < MAX_TIMINGS {
            self.ellipses.push((e.confidence, e.truncated));
        }
    }

    /// The pipeline refused a frame (the report quotes the last reason).
    pub fn frame_failed(&mut self, reason: impl Display) {
        self.last_error = Some(reason.to_string());
    }

    /// An ellipsoid estimate was published.
    pub fn estimate_published(&mut self, m: &EllipsoidEstimate) {
        self.estimates += 1;
        self.estimate_refusal = None;
        self.last_estimate_at = self.last_image.map(|(t, _)| t);
        self.last_estimate = Some(EstimateSummary {
            stamp: m.header.stamp,
            num_views: m.num_views,
            residual: m.residual,
            baseline_angle: m.baseline_angle,
        });
    }

    /// The estimator took (`Ok`) or refused a `CameraInfo` (e.g. an unsupported distortion
    /// model); a refusal is the estimator's warning until one is taken. Returns whether that
    /// changed (a new reason, or taken again), so that the node logs it once, not at the
    /// camera's rate.
    pub fn camera_info(&mut self, result: Result<(), impl Display>) -> bool {
        let refusal = result.err().map(|e| e.to_string());
        let changed = refusal != self.camera_refusal;
        self.camera_refusal = refusal;
        changed
    }

    /// Why the last `CameraInfo` was refused, if it was.
    pub fn camera_refusal(&self) -> Option<&str> {
        self.camera_refusal.as_deref()
    }

    /// The estimator could not triangulate its window (too small a baseline, no ellipsoid, …).
    pub fn estimate_refused(&mut self, reason: impl Display) {
        self.estimate_refusal = Some(reason.to_string());
    }

    /// The statuses of the period ending at `now` (the pipeline's, then the estimator's when
    /// it runs), with `stats` the node's counters; starts the next period.
    pub fn report(
        &mut self,
        now: Duration,
        stats: &NodeStats,
        ctx: &ReportContext<'_>,
    ) -> Vec<DiagnosticStatus> {
        let mut out = vec![self.pipeline_status(now, stats, ctx)];
        if let Some(state) = &ctx.estimator {
            out.push(self.estimator_status(now, state, ctx));
        }
        self.period_start = now;
        self.at_period_start = *stats;
        self.timings.clear();
        self.ellipses.clear();
        out
    }

    fn pipeline_status(
        &self,
        now: Duration,
        stats: &NodeStats,
        ctx: &ReportContext<'_>,
    ) -> DiagnosticStatus {
        let period = now.saturating_sub(self.period_start).as_secs_f64();
        let before = &self.at_period_start;
        let processed = stats.processed.saturating_sub(before.processed);
        let failed = stats.failed.saturating_sub(before.failed);
        let received = stats.received.saturating_sub(before.received);
        let rate = |n: u64| {
            if period > 0.0 {
                format!("{:.1}", n as f64 / period)
            } else {
                "n/a".to_string()
            }
        };
        let since_image = self
            .last_image
            .map(|(at, _)| now.saturating_sub(at).as_secs_f64());
        let last_error = self.last_error.as_deref().unwrap_or("");
        let median_total = median_ms(&self.timings, StageTimings::total);

        let image_problem = ctx
            .graph_problems
            .iter()
            .find(|p| p.input && p.topic == ctx.image_topic);
        let (level, message) = if let Some(state) = ctx.inactive_state() {
            (
                DiagnosticStatus::OK,
                format!(
                    "{state} (managed node): not subscribed to {}",
                    ctx.image_topic
                ),
            )
        } else if !ctx.enabled {
            (
                DiagnosticStatus::OK,
                "paused (enabled: false): images are discarded unprocessed".to_string(),
            )
        } else if since_image.is_none() {
            (
                DiagnosticStatus::WARN,
                match image_problem {
                    Some(p) => format!("no image received on {} yet: {}", ctx.image_topic, p.text),
                    None => format!(
                        "no image received on {} yet (if one is published, check that its QoS is compatible: ros2 topic info -v)",
                        ctx.image_topic
                    ),
                },
            )
        } else if let Some(s) = since_image.filter(|&s| s > ctx.image_timeout.as_secs_f64()) {
            (
                DiagnosticStatus::WARN,
                match image_problem {
                    Some(p) => format!("no image on {} for {s:.1} s: {}", ctx.image_topic, p.text),
                    None => format!("no image on {} for {s:.1} s", ctx.image_topic),
                },
            )
        } else if failed > 0 && processed == 0 {
            (
                DiagnosticStatus::ERROR,
                format!("every frame of the last {period:.1} s failed: {last_error}"),
            )
        } else if failed > 0 {
            (
                DiagnosticStatus::WARN,
                format!(
                    "{failed} of {} frames failed in the last {period:.1} s: {last_error}",
                    failed + processed
                ),
            )
        } else {
            (
                DiagnosticStatus::OK,
                match median_total {
                    Some(ms) => format!(
                        "processing: {} Hz in, {} Hz processed, {ms:.1} ms a frame (median)",
                        rate(received),
                        rate(processed)
                    ),
                    None => "processing".to_string(),
                },
            )
        };

        // Images stamped 0 flow, but every output carries that stamp: worth a warning.
        let (level, message) = match self.last_image {
            Some((_, stamp))
                if stamp == Time::default()
                    && level == DiagnosticStatus::OK
                    && ctx.enabled
                    && ctx.inactive_state().is_none() =>
            {
                (
                    DiagnosticStatus::WARN,
                    format!("{message}; {}", unstamped_text(ctx.image_topic)),
                )
            }
            _ => (level, message),
        };
        // An endpoint that cannot connect is worth a warning even while frames flow (another
        // camera, or a subscriber of the outputs that receives nothing).
        let (level, message) = match ctx.graph_problems.first() {
            Some(p) if level == DiagnosticStatus::OK && ctx.inactive_state().is_none() => (
                DiagnosticStatus::WARN,
                format!(
                    "{message}; {} endpoint(s) cannot connect: {}",
                    ctx.graph_problems.len(),
                    p.text
                ),
            ),
            _ => (level, message),
        };
        let ms = |v: Option<f64>| v.map_or_else(|| "n/a".to_string(), |v| format!("{v:.1}"));
        let three_digits =
            |v: Option<f64>| v.map_or_else(|| "n/a".to_string(), |v| format!("{v:.3}"));
        let mut confidences: Vec<f64> = self
            .ellipses
            .iter()
            .map(|(c, _)| *c)
            .filter(|c| !c.is_nan())
            .collect();
        confidences.sort_by(f64::total_cmp);
        let confidence_median = median(&confidences);
        let confidence_min = confidences.first().copied();
        let max_total = self
            .timings
            .iter()
            .map(|t| t.total().as_secs_f64() * 1e3)
            .reduce(f64::max);
        let stage = |name: &str, time: fn(&StageTimings) -> Duration| {
            KeyValue::new(
                format!("{name} median (ms)"),
                ms(median_ms(&self.timings, time)),
            )
        };
        let values = vec![
            KeyValue::new("enabled", ctx.enabled.to_string()),
            KeyValue::new("lifecycle state", ctx.lifecycle.unwrap_or("unmanaged")),
            KeyValue::new("image topic", ctx.image_topic),
            KeyValue::new("input rate (Hz)", rate(received)),
            KeyValue::new("processing rate (Hz)", rate(processed)),
            KeyValue::new("frame time median (ms)", ms(median_total)),
            KeyValue::new("frame time max (ms)", ms(max_total)),
            stage("decode", |t| t.decode),
            stage("preprocess", |t| t.preprocess),
            stage("inference", |t| t.inference),
            stage("E-DSNT", |t| t.edsnt),
            stage("postprocess", |t| t.postprocess),
            KeyValue::new(
                "last image stamp",
                self.last_image
                    .map_or_else(String::new, |(_, t)| t.to_string()),
            ),
            KeyValue::new(
                "seconds since last image",
                since_image.map_or_else(String::new, |s| format!("{s:.1}")),
            ),
            KeyValue::new("frames received", stats.received.to_string()),
            KeyValue::new("frames processed", stats.processed.to_string()),
            KeyValue::new(
                "frames dropped (newer frame waiting)",
                stats.dropped.to_string(),
            ),
            KeyValue::new("frames failed", stats.failed.to_string()),
            KeyValue::new("frames discarded while paused", stats.paused.to_string()),
            KeyValue::new("images stamped 0", self.unstamped.to_string()),
            KeyValue::new("ellipses published", stats.published.to_string()),
            KeyValue::new("confidence median", three_digits(confidence_median)),
            KeyValue::new("confidence min", three_digits(confidence_min)),
            KeyValue::new(
                "ellipses truncated",
                self.ellipses.iter().filter(|(_, t)| *t).count().to_string(),
            ),
            KeyValue::new("last error", last_error),
            KeyValue::new("model", ctx.model),
            KeyValue::new(
                "detections' pose covariance",
                ctx.centre_covariance.unwrap_or("(no model loaded)"),
            ),
            KeyValue::new("execution provider", ctx.execution_provider),
            KeyValue::new(
                "endpoints that cannot connect",
                if ctx.graph_problems.is_empty() {
                    "none".to_string()
                } else {
                    ctx.graph_problems
                        .iter()
                        .map(|p| p.text.as_str())
                        .collect::<Vec<_>>()
                        .join(" | ")
                },
            ),
        ];
        DiagnosticStatus {
            level,
            name: format!("{}: pipeline", ctx.node),
            message,
            hardware_id: self.frame_id.clone(),
            values,
        }
    }

    fn estimator_status(
        &self,
        now: Duration,
        s: &EstimatorState,
        ctx: &ReportContext<'_>,
    ) -> DiagnosticStatus {
        // Estimates that stopped while images still arrive (the poses or the TF broadcaster
        // stopped, say): the window keeps its views, so nothing else would say it.
        let late = self.last_estimate_at.and_then(|at| {
            let (seen, _) = self.last_image?;
            let allowed = (s.estimate_interval * 3).max(ctx.image_timeout);
            let age = now.saturating_sub(at);
            (seen > at && now.saturating_sub(seen) <= ctx.image_timeout && age > allowed)
                .then_some(age)
        });
        let (level, message) = if let Some(state) = ctx.inactive_state() {
            (DiagnosticStatus::OK, format!("{state} (managed node)"))
        } else if !ctx.enabled {
            (DiagnosticStatus::OK, "paused (enabled: false)".to_string())
        } else if let Some(reason) = &self.camera_refusal {
            (
                DiagnosticStatus::WARN,
                format!("CameraInfo on {} refused: {reason}", ctx.camera_info_topic),
            )
        } else if let Some(m) = &s.size_mismatch {
            (DiagnosticStatus::WARN, m.to_string())
        } else if !s.has_intrinsics {
            (
                DiagnosticStatus::WARN,
                format!(
                    "no CameraInfo on {} yet: ellipses cannot be paired with poses",
                    ctx.camera_info_topic
                ),
            )
        } else if s.poses == 0 && s.views == 0 {
            (
                DiagnosticStatus::WARN,
                match ctx.pose_error {
                    Some(e) => format!("no camera pose on {} yet: {e}", ctx.pose_topic),
                    None => format!("no camera pose on {} yet", ctx.pose_topic),
                },
            )
        } else if s.views < MIN_VIEWS {
            let why = match ctx.pose_error {
                Some(e) if s.waiting_for_pose > 0 => format!("; last: {e}"),
                _ => String::new(),
            };
            (
                DiagnosticStatus::WARN,
                format!(
                    "{} of {MIN_VIEWS} views paired ({} ellipses waiting for a pose, {} left out: truncated, below min_confidence or beyond the lens model){why}",
                    s.views, s.waiting_for_pose, s.skipped
                ),
            )
        } else if let Some(reason) = &self.estimate_refusal {
            (DiagnosticStatus::WARN, format!("no estimate: {reason}"))
        } else if let (Some(age), Some(e)) = (late, &self.last_estimate) {
            let why = match ctx.pose_error {
                Some(err) if s.waiting_for_pose > 0 => format!("; last: {err}"),
                _ => String::new(),
            };
            (
                DiagnosticStatus::WARN,
                format!(
                    "no estimate for {:.1} s while images arrive ({} ellipses waiting for a pose on {}{why}); the last, of {}, from {} views",
                    age.as_secs_f64(),
                    s.waiting_for_pose,
                    ctx.pose_topic,
                    e.stamp,
                    e.num_views
                ),
            )
        } else if let Some(e) = &self.last_estimate {
            (
                DiagnosticStatus::OK,
                format!(
                    "estimate from {} views, residual {:.2} px",
                    e.num_views, e.residual
                ),
            )
        } else {
            (DiagnosticStatus::OK, "gathering views".to_string())
        };
        let last = self.last_estimate.as_ref();
        let values = vec![
            KeyValue::new("views in window", s.views.to_string()),
            KeyValue::new(
                "ellipses waiting for a pose",
                s.waiting_for_pose.to_string(),
            ),
            KeyValue::new("ellipses left out", s.skipped.to_string()),
            KeyValue::new(
                "ellipses the lens model cannot undistort",
                s.outside_lens.to_string(),
            ),
            KeyValue::new("restarts (time went back)", s.restarts.to_string()),
            KeyValue::new(
                "ellipses of another image size than the CameraInfo's",
                s.size_mismatches.to_string(),
            ),
            KeyValue::new("poses held", s.poses.to_string()),
            KeyValue::new("estimates published", self.estimates.to_string()),
            KeyValue::new(
                "last estimate stamp",
                last.map_or_else(String::new, |e| e.stamp.to_string()),
            ),
            KeyValue::new(
                "last estimate views",
                last.map_or_else(String::new, |e| e.num_views.to_string()),
            ),
            KeyValue::new(
                "last estimate residual (px)",
                last.map_or_else(String::new, |e| format!("{:.3}", e.residual)),
            ),
            KeyValue::new(
                "last estimate baseline (deg)",
                last.map_or_else(String::new, |e| {
                    format!("{:.1}", e.baseline_angle.to_degrees())
                }),
            ),
            KeyValue::new(
                "last refusal",
                self.estimate_refusal.as_deref().unwrap_or(""),
            ),
        ];
        DiagnosticStatus {
            level,
            name: format!("{}: ellipsoid", ctx.node),
            message,
            hardware_id: self.frame_id.clone(),
            values,
        }
    }
}

/// Median, in ms, of one stage over the period's frames (`None` without frames). For an even
/// count, the mean of the two middle values.
/// What images stamped 0 on `topic` mean, for the driver's owner.
pub fn unstamped_text(topic: &str) -> String {
    format!(
        "the images on {topic} are stamped 0: the camera driver sets no stamp, and every output \
         carries the image's (time synchronisation downstream fails, and the ellipsoid \
         estimator cannot pair views with poses)"
    )
}

fn median_ms(timings: &[StageTimings], stage: impl Fn(&StageTimings) -> Duration) -> Option<f64> {
    let mut v: Vec<f64> = timings
        .iter()
        .map(|t| stage(t).as_secs_f64() * 1e3)
        .collect();
    v.sort_by(f64::total_cmp);
    median(&v)
}

/// The median of sorted values; `None` for none.
fn median(v: &[f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ctx(estimator: Option<EstimatorState>) -> ReportContext<'static> {
        ReportContext {
            node: "/chaser/gaussloc",
            image_topic: "/camera/image_raw",
            camera_info_topic: "/camera/camera_info",
            pose_topic: "/camera/pose",
            pose_error: None,
            model: "m.onnx",
            centre_covariance: None,
            execution_provider: "cpu",
            enabled: true,
            lifecycle: None,
            image_timeout: Duration::from_secs(5),
            estimator,
            graph_problems: &[],
        }
    }

    fn s(secs: f64) -> Duration {
        Duration::from_secs_f64(secs)
    }

    fn header() -> Header {
        Header::new(Time::new(12, 5), "cam0_optical")
    }

    fn timings(ms: u64) -> StageTimings {
        StageTimings {
            preprocess: Duration::from_millis(1),
            inference: Duration::from_millis(ms),
            ..Default::default()
        }
    }

    /// A health that received and processed `n` frames of `ms` inference in [0, 1) s.
    fn processing(n: u64, ms: u64) -> (Health, NodeStats) {
        let mut h = Health::new(Duration::ZERO);
        for i in 0..n {
            h.image_received(s(i as f64 / n as f64), &header());
            h.frame_processed(timings(ms));
        }
        let stats = NodeStats {
            received: n,
            processed: n,
            published: n,
            ..Default::default()
        };
        (h, stats)
    }

    #[test]
    fn waiting_for_the_first_image_is_a_warning_that_names_the_topic() {
        let mut h = Health::new(Duration::ZERO);
        let st = h.report(s(1.0), &NodeStats::default(), &ctx(None));
        assert_eq!(st.len(), 1, "no estimator status without the estimator");
        assert_eq!(st[0].level, DiagnosticStatus::WARN);
        assert!(
            st[0].message.contains("/camera/image_raw"),
            "{}",
            st[0].message
        );
        assert!(st[0].message.contains("QoS"), "{}", st[0].message);
        assert_eq!(st[0].name, "/chaser/gaussloc: pipeline");
        assert_eq!(st[0].value("frame time median (ms)"), Some("n/a"));
    }

    #[test]
    fn the_detections_covariance_is_named() {
        let (mut h, stats) = processing(10, 40);
        let st = h.report(s(2.0), &stats, &ctx(None)).remove(0);
        assert_eq!(
            st.value("detections' pose covariance"),
            Some("(no model loaded)")
        );
        let u = crate::calibration::CentreUncertainty::new(0.2, 0.4, 0.5).unwrap();
        let text = crate::calibration::centre_covariance_text(Some(&u));
        assert_eq!(
            text,
            "the model's centre uncertainty C = k² Σ + f² I (k 0.2000, 0.4000 truncated; f 0.500 px of the network grid)"
        );
        let c = ReportContext {
            centre_covariance: Some(&text),
            ..ctx(None)
        };
        let st = h.report(s(3.0), &stats, &c).remove(0);
        assert_eq!(st.value("detections' pose covariance"), Some(text.as_str()));
    }

    #[test]
    fn an_endpoint_that_cannot_connect_is_named() {
        let problem = |topic: &str, input, text: &str| Problem {
            topic: topic.into(),
            remote: "r".into(),
            input,
            text: text.into(),
        };
        let camera = [problem(
            "/camera/image_raw",
            true,
            "a publisher on /camera/image_raw offers reliability best_effort, …",
        )];
        // No image yet: the warning says why none can come.
        let mut h = Health::new(Duration::ZERO);
        let c = ReportContext {
            graph_problems: &camera,
            ..ctx(None)
        };
        let st = h.report(s(1.0), &NodeStats::default(), &c).remove(0);
        assert_eq!(st.level, DiagnosticStatus::WARN);
        assert_eq!(
            st.message,
            "no image received on /camera/image_raw yet: a publisher on /camera/image_raw offers reliability best_effort, …"
        );
        assert_eq!(
            st.value("endpoints that cannot connect"),
            Some(camera[0].text.as_str())
        );
        // Frames flowing (from another publisher), or a subscriber of the outputs that gets
        // nothing: still a warning, after what the pipeline does.
        let (mut h, stats) = processing(10, 40);
        let two = [
            problem(
                "/gaussloc/ellipse",
                false,
                "a subscription on /gaussloc/ellipse …",
            ),
            camera[0].clone(),
        ];
        let c = ReportContext {
            graph_problems: &two,
            ..ctx(None)
        };
        let st = h.report(s(1.0), &stats, &c).remove(0);
        assert_eq!(st.level, DiagnosticStatus::WARN);
        assert!(
            st.message.starts_with("processing: ")
                && st.message.ends_with(
                    "; 2 endpoint(s) cannot connect: a subscription on /gaussloc/ellipse …"
                ),
            "{}",
            st.message
        );
        assert_eq!(
            st.value("endpoints that cannot connect"),
            Some(
                "a subscription on /gaussloc/ellipse … | a publisher on /camera/image_raw offers reliability best_effort, …"
            )
        );
        // None: OK, and the value says so.
        let (mut h, stats) = processing(10, 40);
        let st = h.report(s(1.0), &stats, &ctx(None)).remove(0);
        assert_eq!(st.level, DiagnosticStatus::OK);
        assert_eq!(st.value("endpoints that cannot connect"), Some("none"));
    }

    #[test]
    fn a_healthy_period_reports_rates_and_stage_medians() {
        let (mut h, stats) = processing(10, 40);
        let st = h.report(s(1.0), &stats, &ctx(None)).remove(0);
        assert_eq!(st.level, DiagnosticStatus::OK, "{}", st.message);
        assert_eq!(st.hardware_id, "cam0_optical");
        assert_eq!(st.value("input rate (Hz)"), Some("10.0"));
        assert_eq!(st.value("processing rate (Hz)"), Some("10.0"));
        assert_eq!(st.value("inference median (ms)"), Some("40.0"));
        assert_eq!(st.value("preprocess median (ms)"), Some("1.0"));
        assert_eq!(st.value("frame time median (ms)"), Some("41.0"));
        assert_eq!(st.value("last image stamp"), Some("12.000000005"));
        assert_eq!(st.value("frames processed"), Some("10"));
        assert!(st.message.contains("41.0 ms"), "{}", st.message);
    }

    #[test]
    fn rates_count_only_the_period() {
        let (mut h, mut stats) = processing(10, 40);
        h.report(s(1.0), &stats, &ctx(None));
        // The next 2 s: 4 frames.
        for i in 0..4 {
            h.image_received(s(1.0 + 0.5 * i as f64), &header());
            h.frame_processed(timings(20));
        }
        stats.received += 4;
        stats.processed += 4;
        let st = h.report(s(3.0), &stats, &ctx(None)).remove(0);
        assert_eq!(st.value("processing rate (Hz)"), Some("2.0"));
        assert_eq!(st.value("inference median (ms)"), Some("20.0"));
        assert_eq!(
            st.value("frames processed"),
            Some("14"),
            "counters are cumulative"
        );
    }

    #[test]
    fn stale_input_is_a_warning_after_the_timeout() {
        let (mut h, stats) = processing(10, 40);
        let st = h.report(s(5.5), &stats, &ctx(None)).remove(0);
        assert_eq!(st.level, DiagnosticStatus::OK, "within the timeout");
        let st = h.report(s(7.0), &stats, &ctx(None)).remove(0);
        assert_eq!(st.level, DiagnosticStatus::WARN);
        assert!(st.message.contains("for 6.1 s"), "{}", st.message);
        assert_eq!(st.value("seconds since last image"), Some("6.1"));
    }

    #[test]
    fn failures_are_a_warning_and_all_failures_an_error() {
        let (mut h, mut stats) = processing(3, 40);
        h.image_received(s(0.9), &header());
        h.frame_failed("unsupported encoding 32FC1");
        stats.failed += 1;
        let st = h.report(s(1.0), &stats, &ctx(None)).remove(0);
        assert_eq!(st.level, DiagnosticStatus::WARN);
        assert!(
            st.message.starts_with("1 of 4 frames failed") && st.message.contains("32FC1"),
            "{}",
            st.message
        );
        // A period with nothing but failures.
        h.image_received(s(1.5), &header());
        h.frame_failed("data shorter than step x height");
        stats.failed += 1;
        let st = h.report(s(2.0), &stats, &ctx(None)).remove(0);
        assert_eq!(st.level, DiagnosticStatus::ERROR);
        assert!(st.message.contains("step x height"), "{}", st.message);
        assert_eq!(st.value("frames failed"), Some("2"));
        // Recovered: the last error stays among the values, the level is OK again.
        h.image_received(s(2.5), &header());
        h.frame_processed(timings(40));
        stats.processed += 1;
        let st = h.report(s(3.0), &stats, &ctx(None)).remove(0);
        assert_eq!(st.level, DiagnosticStatus::OK);
        assert!(st.value("last error").unwrap().contains("step x height"));
    }

    #[test]
    fn a_managed_node_not_active_is_ok_and_says_its_state() {
        let mut h = Health::new(Duration::ZERO);
        let mut c = ctx(Some(EstimatorState::default()));
        c.lifecycle = Some("inactive");
        let st = h.report(s(2.0), &NodeStats::default(), &c);
        for status in &st {
            assert_eq!(status.level, DiagnosticStatus::OK, "{}", status.message);
            assert!(
                status.message.starts_with("inactive (managed node)"),
                "{}",
                status.message
            );
        }
        assert_eq!(st[0].value("lifecycle state"), Some("inactive"));
        // Active, the usual rules: no image yet is a warning.
        c.lifecycle = Some("active");
        let st = h.report(s(4.0), &NodeStats::default(), &c);
        assert_eq!(st[0].level, DiagnosticStatus::WARN);
        assert_eq!(st[0].value("lifecycle state"), Some("active"));
        c.lifecycle = None;
        let st = h.report(s(6.0), &NodeStats::default(), &c);
        assert_eq!(st[0].value("lifecycle state"), Some("unmanaged"));
    }

    #[test]
    fn a_new_estimator_forgets_the_old_ones_refusals() {
        let mut h = Health::new(Duration::ZERO);
        assert!(h.camera_info(Err("distortion model equidistant")));
        h.estimate_refused("too small a baseline");
        h.estimator_replaced();
        assert_eq!(h.camera_refusal(), None);
        let st = h.report(
            s(2.0),
            &NodeStats::default(),
            &ctx(Some(EstimatorState::default())),
        );
        assert!(
            st[1].message.starts_with("no CameraInfo"),
            "{}",
            st[1].message
        );
        assert_eq!(st[1].value("last refusal"), Some(""));
    }

    /// Estimates that stop while images still arrive (the poses or the TF broadcaster
    /// stopped) are a warning once older than three estimate intervals and the image timeout;
    /// before, the status stayed OK "estimate from N views" for good (helper-38's review).
    #[test]
    fn estimates_that_stop_while_images_arrive_are_late() {
        let mut h = Health::new(Duration::ZERO);
        let state = EstimatorState {
            has_intrinsics: true,
            views: 40,
            poses: 40,
            waiting_for_pose: 12,
            estimate_interval: Duration::from_secs(1),
            ..EstimatorState::default()
        };
        h.image_received(s(1.0), &header());
        h.estimate_published(&EllipsoidEstimate {
            header: Header::new(Time::new(30, 0), "target"),
            num_views: 40,
            ..Default::default()
        });
        let at = |h: &mut Health, t: f64| {
            h.image_received(s(t), &header());
            h.report(s(t), &NodeStats::default(), &ctx(Some(state)))
                .remove(1)
        };
        let fresh = at(&mut h, 4.0);
        assert_eq!(fresh.level, DiagnosticStatus::OK, "{}", fresh.message);
        let late = at(&mut h, 9.0);
        assert_eq!(late.level, DiagnosticStatus::WARN);
        assert!(
            late.message.starts_with("no estimate for 8.0 s while images arrive (12 ellipses waiting for a pose on /camera/pose)")
                && late.message.contains("of 30.000000000, from 40 views"),
            "{}",
            late.message
        );
        // No images either: the pipeline status says that; this one does not blame the poses.
        let quiet = h
            .report(s(30.0), &NodeStats::default(), &ctx(Some(state)))
            .remove(1);
        assert_eq!(quiet.level, DiagnosticStatus::OK, "{}", quiet.message);
    }

    #[test]
    fn paused_is_ok_and_says_so() {
        let mut h = Health::new(Duration::ZERO);
        let mut c = ctx(Some(EstimatorState::default()));
        c.enabled = false;
        let st = h.report(s(60.0), &NodeStats::default(), &c);
        assert_eq!(st.len(), 2);
        for status in &st {
            assert_eq!(status.level, DiagnosticStatus::OK);
            assert!(status.message.starts_with("paused"), "{}", status.message);
        }
        assert_eq!(st[0].value("enabled"), Some("false"));
    }

    #[test]
    fn estimator_status_follows_what_it_lacks() {
        let (mut h, stats) = processing(10, 40);
        let mut state = EstimatorState::default();
        let msg = |h: &mut Health, state: EstimatorState| {
            let st = h.report(s(1.0), &stats, &ctx(Some(state))).remove(1);
            assert_eq!(st.name, "/chaser/gaussloc: ellipsoid");
            (st.level, st.message)
        };
        let (level, m) = msg(&mut h, state);
        assert_eq!(level, DiagnosticStatus::WARN);
        assert!(
            m.contains("CameraInfo") && m.contains("/camera/camera_info"),
            "{m}"
        );
        state.has_intrinsics = true;
        let (level, m) = msg(&mut h, state);
        assert_eq!(level, DiagnosticStatus::WARN);
        assert!(m.contains("/camera/pose"), "{m}");
        // With poses from TF, the report says why the lookup failed.
        let tf = ReportContext {
            pose_topic: "/tf / /tf_static (the images' frame in target)",
            pose_error: Some("no transform from camera into target at 1.000000000: unknown frame"),
            ..ctx(Some(state))
        };
        let m = h.report(s(1.0), &stats, &tf).remove(1).message;
        assert!(
            m.contains("/tf_static") && m.contains("no transform from camera into target"),
            "{m}"
        );
        state.poses = 20;
        state.views = 2;
        state.waiting_for_pose = 1;
        state.skipped = 4;
        state.outside_lens = 1;
        let (level, m) = msg(&mut h, state);
        assert_eq!(level, DiagnosticStatus::WARN);
        assert!(
            m.starts_with("2 of 3 views") && m.contains("4 left out"),
            "{m}"
        );
        state.views = 3;
        state.restarts = 2;
        let (level, m) = msg(&mut h, state);
        assert_eq!(
            (level, m.as_str()),
            (DiagnosticStatus::OK, "gathering views")
        );
        let st = h.report(s(1.0), &stats, &ctx(Some(state))).remove(1);
        assert_eq!(st.value("restarts (time went back)"), Some("2"));
        assert_eq!(
            st.value("ellipses the lens model cannot undistort"),
            Some("1")
        );
        // Images of another size than the CameraInfo's: said, and counted.
        let mut mismatched = state;
        mismatched.size_mismatch = Some(ImageSizeMismatch {
            stamp_ns: 5_000_000_000,
            image: (1920, 1200),
            camera_info: (960, 600),
        });
        mismatched.size_mismatches = 7;
        let st = h.report(s(1.0), &stats, &ctx(Some(mismatched))).remove(1);
        assert_eq!(st.level, DiagnosticStatus::WARN);
        assert!(
            st.message.contains("1920×1200") && st.message.contains("960×600"),
            "{}",
            st.message
        );
        assert_eq!(
            st.value("ellipses of another image size than the CameraInfo's"),
            Some("7")
        );
        assert!(h.camera_info(Err("distortion model \"equidistant\" is not supported")));
        assert!(
            !h.camera_info(Err("distortion model \"equidistant\" is not supported")),
            "the same reason again is no change"
        );
        assert!(h.camera_refusal().unwrap().contains("equidistant"));
        let (level, m) = msg(&mut h, state);
        assert_eq!(level, DiagnosticStatus::WARN);
        assert!(m.contains("refused") && m.contains("equidistant"), "{m}");
        assert!(h.camera_info(Ok::<(), String>(())), "taken again");
        assert!(!h.camera_info(Ok::<(), String>(())));
        h.estimate_refused("baseline 4.0° below 30°");
        let (level, m) = msg(&mut h, state);
        assert_eq!(level, DiagnosticStatus::WARN);
        assert!(m.contains("baseline 4.0°"), "{m}");
        let estimate = EllipsoidEstimate {
            header: Header::new(Time::new(30, 0), "target"),
            num_views: 3,
            residual: 0.25,
            baseline_angle: 1.0,
            ..Default::default()
        };
        h.estimate_published(&estimate);
        let st = h.report(s(1.0), &stats, &ctx(Some(state))).remove(1);
        assert_eq!(st.level, DiagnosticStatus::OK);
        assert_eq!(st.message, "estimate from 3 views, residual 0.25 px");
        assert_eq!(st.value("estimates published"), Some("1"));
        assert_eq!(st.value("last estimate stamp"), Some("30.000000000"));
        assert_eq!(st.value("last estimate baseline (deg)"), Some("57.3"));
        assert_eq!(
            st.value("last refusal"),
            Some(""),
            "a success clears the refusal"
        );
    }

    /// A camera driver that sets no stamp: frames flow, but the pipeline status warns (after
    /// its processing message), counts the images, and `image_received` says it once.
    #[test]
    fn images_stamped_0_are_a_warning() {
        let mut h = Health::new(Duration::ZERO);
        let unstamped = Header::new(Time::default(), "cam0_optical");
        let said: Vec<bool> = (0..10)
            .map(|i| {
                let said = h.image_received(s(i as f64 / 10.0), &unstamped);
                h.frame_processed(timings(40));
                said
            })
            .collect();
        assert_eq!(
            said,
            [
                true, false, false, false, false, false, false, false, false, false
            ]
        );
        let stats = NodeStats {
            received: 10,
            processed: 10,
            published: 10,
            ..Default::default()
        };
        let st = h.report(s(1.0), &stats, &ctx(None)).remove(0);
        assert_eq!(st.level, DiagnosticStatus::WARN);
        assert!(
            st.message.starts_with("processing: ")
                && st
                    .message
                    .contains("the images on /camera/image_raw are stamped 0"),
            "{}",
            st.message
        );
        assert_eq!(st.value("images stamped 0"), Some("10"));
        // Stamped again: OK, the count stays; stamp 0 once more is said again.
        assert!(!h.image_received(s(1.1), &header()));
        h.frame_processed(timings(40));
        let st = h.report(s(2.0), &stats, &ctx(None)).remove(0);
        assert_eq!(st.level, DiagnosticStatus::OK, "{}", st.message);
        assert_eq!(st.value("images stamped 0"), Some("10"));
        assert!(h.image_received(s(2.1), &unstamped));
    }

    /// The period's ellipses: the median and least confidence (NaN ones, not computed, left
    /// out) and how many were truncated; a period without ellipses says n/a and 0.
    #[test]
    fn the_periods_confidence_and_truncated_ellipses() {
        let (mut h, stats) = processing(4, 40);
        for (confidence, truncated) in [(0.9, false), (0.5, true), (f64::NAN, false), (0.7, false)]
        {
            h.ellipse_published(&GaussianEllipse {
                confidence,
                truncated,
                ..Default::default()
            });
        }
        let st = h.report(s(1.0), &stats, &ctx(None)).remove(0);
        assert_eq!(st.value("confidence median"), Some("0.700"));
        assert_eq!(st.value("confidence min"), Some("0.500"));
        assert_eq!(st.value("ellipses truncated"), Some("1"));
        let st = h.report(s(2.0), &stats, &ctx(None)).remove(0);
        assert_eq!(st.value("confidence median"), Some("n/a"));
        assert_eq!(st.value("confidence min"), Some("n/a"));
        assert_eq!(st.value("ellipses truncated"), Some("0"));
    }

    #[test]
    fn every_report_has_the_same_keys() {
        // Foxglove and the aggregator plot values by key: they must not come and go.
        let keys = |st: &DiagnosticStatus| -> Vec<String> {
            st.values.iter().map(|kv| kv.key.clone()).collect()
        };
        let mut empty = Health::new(Duration::ZERO);
        let a = empty.report(
            s(1.0),
            &NodeStats::default(),
            &ctx(Some(EstimatorState::default())),
        );
        let (mut busy, stats) = processing(10, 40);
        busy.frame_failed("x");
        busy.estimate_published(&EllipsoidEstimate::default());
        let b = busy.report(s(1.0), &stats, &ctx(Some(EstimatorState::default())));
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(keys(x), keys(y));
        }
    }

    #[test]
    fn reports_are_due_by_period_and_never_when_off() {
        let mut h = Health::new(s(10.0));
        assert!(!h.due(s(10.5), s(1.0)));
        assert!(h.due(s(11.0), s(1.0)));
        assert!(!h.due(s(1000.0), Duration::ZERO));
        h.report(s(11.0), &NodeStats::default(), &ctx(None));
        assert!(!h.due(s(11.5), s(1.0)));
    }

    #[test]
    fn medians() {
        let t = |ms: u64| timings(ms);
        let inference = |v: &[StageTimings]| median_ms(v, |t| t.inference);
        assert_eq!(inference(&[]), None);
        assert_eq!(inference(&[t(5), t(1), t(3)]), Some(3.0));
        assert_eq!(inference(&[t(4), t(1), t(3), t(2)]), Some(2.5));
    }

    #[test]
    fn timings_are_bounded() {
        let mut h = Health::new(Duration::ZERO);
        for _ in 0..MAX_TIMINGS + 10 {
            h.frame_processed(timings(1));
        }
        assert_eq!(h.timings.len(), MAX_TIMINGS);
    }
}
