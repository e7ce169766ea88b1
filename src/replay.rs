//! Offline replay: an MCAP recording's images through the [`Pipeline`] into a new
//! rosbag2-compatible MCAP with one `gaussloc_msgs/GaussianEllipse` per processed image (and
//! the same ellipse as a `visualization_msgs/ImageMarker`, for a viewer to draw over the input's
//! images, and as a `vision_msgs/Detection2DArray`).
//!
//! Each ellipse carries its image's header and is written with the image's log and publish
//! times, so the output lines up with the input in any viewer. Bad frames are reported (with
//! their stamp) and skipped. The output bytes depend only on the input and the model: the writer
//! is deterministic and the pipeline does not depend on the thread count.
//!
//! When the recording has a ground-truth topic (`GaussianEllipse`, default
//! `/gaussloc/ground_truth`), the predictions are matched to it by header stamp and the paper's
//! metrics (IoU, Overlap, Dice, RVD, MHD) are summarised ([`ReplayReport::metrics`]).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::time::Duration;

use nalgebra::{Matrix2, Vector2};

use crate::calibration::CentreCoverage;
use crate::debug_image::image_marker;
use crate::estimator::{
    CameraModel, EllipsoidEstimator, EstimatorConfig, EstimatorError, FrameMismatch,
    ImageSizeMismatch, camera_from_camera_info, clock_ns, estimate_marker, estimate_message,
    estimate_pose_message, pose_from_camera_in_target,
};
use crate::geometry::Gaussian2;
use crate::metrics::{ImageGrid, MetricsSummary, PairMetrics, evaluate_pair};
use crate::msgs::{
    CameraInfo, CompressedImage, Detection2DArray, EllipsoidEstimate, GaussianEllipse, Image,
    ImageMarker, Marker, PoseStamped, PoseWithCovarianceStamped, RosMessage, TFMessage, Time,
};
use crate::params::{NodeParams, fully_qualified};
use crate::pipeline::{Pipeline, PipelineError, StageTimings};
use crate::qos::QosSpec;
use crate::recording::{
    RecordedMessage, RecordingError, RecordingReader, RecordingWriter, Rosbag2Version, TopicId,
    WriterOptions,
};
use crate::tf::{TF_QOS, TfPoses, add_image_view, estimate_transform};

/// Errors that stop a replay (bad frames do not).
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// Reading the input or writing the output failed.
    #[error(transparent)]
    Recording(#[from] RecordingError),
    /// The input and output are the same file.
    #[error("the output {} is the input", .0.display())]
    SameFile(PathBuf),
}

/// What to read and write.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayConfig {
    /// Raw image topic (`sensor_msgs/Image`).
    pub image_topic: String,
    /// Compressed image topic, when enabled.
    pub compressed_topic: Option<String>,
    /// Output topic.
    pub ellipse_topic: String,
    /// QoS recorded for the output topic.
    pub ellipse_qos: QosSpec,
    /// Each ellipse also as a `visualization_msgs/ImageMarker` on this topic (the node's
    /// `image_marker_topic`, [`crate::debug_image::image_marker`]), so that a viewer draws it
    /// over the input recording's images; `None`: not written.
    pub image_marker_topic: Option<String>,
    /// QoS recorded for the image marker (the node's `marker_qos`).
    pub image_marker_qos: QosSpec,
    /// Each ellipse also as a `vision_msgs/Detection2DArray` of class `detection_class_id` on
    /// this topic (the node's `detections_topic`, with `ellipse_qos`); `None`: not written.
    pub detections_topic: Option<String>,
    pub detection_class_id: String,
    /// Ground-truth topic (`GaussianEllipse`).
    pub ground_truth_topic: String,
    /// `sensor_msgs/CameraInfo` and `geometry_msgs/PoseStamped` (camera in target) inputs of
    /// the ellipsoid estimator.
    pub camera_info_topic: String,
    pub pose_topic: String,
    /// `EllipsoidEstimate` and `Marker` outputs; `None` disables the estimator.
    pub ellipsoid: Option<EllipsoidOutput>,
    /// The bag format of the output recording (default [`Rosbag2Version::compiled`]).
    pub rosbag2_version: Rosbag2Version,
}

/// Where and how the replay triangulates the target's ellipsoid.
#[derive(Debug, Clone, PartialEq)]
pub struct EllipsoidOutput {
    pub topic: String,
    pub marker_topic: String,
    /// `PoseWithCovarianceStamped` of each estimate.
    pub pose_topic: String,
    /// QoS of the marker topic (the node's `marker_qos`); the estimate and its pose are
    /// written with [`ReplayConfig::ellipse_qos`].
    pub marker_qos: QosSpec,
    pub config: EstimatorConfig,
    /// Camera poses from the recording's TF (`tf_topic`, `tf_static_topic`) in this frame,
    /// instead of `pose_topic` (the node's `ellipsoid.target_frame`).
    pub target_frame: Option<String>,
    /// Each estimate also written on `tf_topic` as this frame (`ellipsoid.tf_frame`).
    pub tf_frame: Option<String>,
    /// The TF topics read (with `target_frame`) and written (with `tf_frame`).
    pub tf_topic: String,
    pub tf_static_topic: String,
}

impl ReplayConfig {
    /// From the node's parameters: the image topic, plus the compressed topic when
    /// `use_compressed` is set. Topics are resolved as for a node in `/` (a recording's topics
    /// are absolute, as rosbag2 writes them), so a parameter file with relative names
    /// (`image_topic: camera/image_raw`) reads `/camera/image_raw`.
    pub fn from_params(p: &NodeParams) -> Self {
        let topic = |t: &str| fully_qualified("/", t);
        Self {
            image_topic: topic(&p.image_topic),
            compressed_topic: p.use_compressed.then(|| topic(&p.compressed_topic)),
            ellipse_topic: topic(&p.ellipse_topic),
            ellipse_qos: p.ellipse_qos,
            image_marker_topic: Some(topic(&p.image_marker_topic)),
            image_marker_qos: p.marker_qos,
            detections_topic: Some(topic(&p.detections_topic)),
            detection_class_id: p.detection_class_id.clone(),
            ground_truth_topic: topic(&p.ground_truth_topic),
            camera_info_topic: topic(&p.camera_info_topic),
            pose_topic: topic(&p.pose_topic),
            ellipsoid: p.ellipsoid_enabled.then(|| EllipsoidOutput {
                topic: topic(&p.ellipsoid_topic),
                marker_topic: topic(&p.ellipsoid_marker_topic),
                pose_topic: topic(&p.ellipsoid_pose_topic),
                marker_qos: p.marker_qos,
                config: p.ellipsoid,
                target_frame: non_empty(&p.ellipsoid_target_frame),
                tf_frame: non_empty(&p.ellipsoid_tf_frame),
                tf_topic: topic(&p.tf_topic),
                tf_static_topic: topic(&p.tf_static_topic),
            }),
            rosbag2_version: Rosbag2Version::compiled(),
        }
    }
}

fn non_empty(s: &str) -> Option<String> {
    (!s.is_empty()).then(|| s.to_owned())
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self::from_params(&NodeParams::default())
    }
}

/// One image of the replay.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameOutcome {
    /// Index among the images (0-based).
    pub index: u64,
    /// Topic it came from.
    pub topic: String,
    /// Its header stamp.
    pub stamp: Time,
    /// Its log time, ns.
    pub log_time: u64,
    /// The ellipse, or why the frame was skipped.
    pub result: Result<GaussianEllipse, String>,
    /// Stage timings (zero for failed frames).
    pub timings: StageTimings,
}

/// Summary of a replay.
#[derive(Debug, Clone, Default)]
pub struct ReplayReport {
    /// Images seen.
    pub frames: u64,
    /// Ellipses written.
    pub written: u64,
    /// Skipped frames: stamp (or log time if undecodable) and reason.
    pub failures: Vec<(Time, String)>,
    /// Ground-truth messages read.
    pub ground_truth: u64,
    /// Metrics over the predictions matched to ground truth by stamp (`None` without ground
    /// truth); with the number of pairs that could not be evaluated.
    pub metrics: Option<(MetricsSummary, usize)>,
    /// Of the scored predictions, those first undistorted through their `CameraInfo`'s lens
    /// (see [`replay`]).
    pub scored_undistorted: usize,
    /// How the true centres fall against the published centre covariances (the detections'
    /// pose covariance, [`crate::pipeline::FrameResult::centre_covariance`]), over the same
    /// matched predictions (`None` without ground truth).
    pub centre_coverage: Option<CentreCoverage>,
    /// Total pipeline time.
    pub pipeline_time: Duration,
    /// Ellipsoid estimates written.
    pub ellipsoids: u64,
    /// Triangulation attempts that failed (stamp, reason): e.g. too small a baseline yet.
    pub ellipsoid_failures: Vec<(Time, String)>,
    /// Inputs of the ellipsoid estimator refused (log time, reason naming the topic): a
    /// `CameraInfo` (an unsupported lens, an invalid `k`), a pose or a `/tf` message that does
    /// not decode or is no rigid transform, a pose or an image stamped before the epoch (the
    /// image's ellipse is still written). The estimator goes on without them.
    pub estimator_input_failures: Vec<(Time, String)>,
    /// Ground-truth messages that do not decode (log time, reason naming the topic): left out
    /// of the metrics.
    pub ground_truth_failures: Vec<(Time, String)>,
    /// Stamps carried by two different ground-truth messages or by two images on one topic
    /// (e.g. two recordings joined end to end, both starting at the same time): their
    /// predictions cannot be paired with their truths, so they are left out of the metrics.
    /// (A raw and a compressed image of one stamp are one frame: the later one is scored.)
    pub ambiguous_stamps: Vec<Time>,
    /// The input's read errors, in file order: a recording cut short (a recorder that
    /// crashed) ends with one, after which nothing more could be read; a damaged chunk of a
    /// file with a chunk index is one, and the replay went on with the chunks after it.
    /// Everything else was processed and written, and the output is a complete recording of it.
    pub input_errors: Vec<String>,
    /// Each time the stamps went back and the estimator (or the TF buffer) started over, as
    /// the node logs it (e.g. two recordings one after the other).
    pub time_jumps: Vec<String>,
    /// Each case of images of another size than their `CameraInfo` describes (their ellipses
    /// were left out of the estimate), as the node logs it.
    pub size_mismatches: Vec<ImageSizeMismatch>,
    /// The ellipses left out for it.
    pub size_mismatched: u64,
    /// Ellipses the estimator left out, by its settings (truncated with
    /// `ellipsoid.skip_truncated`, below `ellipsoid.min_confidence`) or because the lens model
    /// could not undistort them ([`EllipsoidEstimator::skipped`]).
    pub estimator_skipped: u64,
    /// Of those, the ones the lens model could not undistort
    /// ([`EllipsoidEstimator::outside_lens`]).
    pub outside_lens: u64,
    /// Each case of images in another frame than their `CameraInfo`'s, as the node logs it.
    pub frame_mismatches: Vec<FrameMismatch>,
    /// Images stamped 0 (a camera driver that set no stamp; every output carries the stamp).
    pub unstamped: u64,
}

/// Notes in `report` the time jumps the estimator and the TF poses saw since the last call,
/// and a new case of images of another size than their `CameraInfo`'s.
fn note_estimator_events(
    estimator: Option<&mut EllipsoidEstimator>,
    tf: Option<&mut TfPoses>,
    report: &mut ReplayReport,
) {
    if let Some(j) = tf.and_then(TfPoses::take_time_jump) {
        report.time_jumps.push(format!(
            "/tf: {j}: the dynamic transforms are forgotten, the static ones kept"
        ));
    }
    let Some(est) = estimator else {
        return;
    };
    if let Some(j) = est.take_time_jump() {
        report
            .time_jumps
            .push(format!("{j}: the ellipsoid estimator starts over"));
    }
    // The estimator keeps each case's first image, so a case seen again compares equal.
    if let Some(m) = est.size_mismatch()
        && report.size_mismatches.last() != Some(&m)
    {
        report.size_mismatches.push(m);
    }
    report.size_mismatched = est.size_mismatches();
    report.estimator_skipped = est.skipped();
    report.outside_lens = est.outside_lens();
    if let Some(m) = est.frame_mismatch()
        && report.frame_mismatches.last() != Some(m)
    {
        report.frame_mismatches.push(m.clone());
    }
}

enum Input {
    Raw(Image),
    Compressed(CompressedImage),
}

/// Counts the image messages of a recording from its summary (for a progress bar).
pub fn count_images(input: &Path, config: &ReplayConfig) -> Option<u64> {
    let s = crate::recording::summary(input).ok()?;
    Some(
        s.topics
            .iter()
            .filter(|t| {
                t.topic == config.image_topic
                    || config.compressed_topic.as_deref() == Some(t.topic.as_str())
            })
            .map(|t| t.message_count)
            .sum(),
    )
}

fn decode_input(msg: &RecordedMessage, config: &ReplayConfig) -> Option<Result<Input, String>> {
    if msg.topic == config.image_topic {
        Some(
            msg.decode::<Image>()
                .map(Input::Raw)
                .map_err(|e| e.to_string()),
        )
    } else if config.compressed_topic.as_deref() == Some(msg.topic.as_str()) {
        Some(
            msg.decode::<CompressedImage>()
                .map(Input::Compressed)
                .map_err(|e| e.to_string()),
        )
    } else {
        None
    }
}

/// The output topics of the ellipsoid estimate (as the node's [`crate::node`] publishers).
struct EstimateTopics {
    estimate: TopicId,
    marker: TopicId,
    pose: TopicId,
    /// `tf_topic` and the estimate's child frame, with `ellipsoid.tf_frame`.
    tf: Option<(TopicId, String)>,
}

/// Triangulates if due at the stamp `now_ns` (the estimator's clock) and writes the estimate,
/// its marker and its pose at `msg`'s log and publish times.
fn write_estimate(
    est: &mut EllipsoidEstimator,
    now_ns: u64,
    writer: &mut RecordingWriter,
    topics: Option<&EstimateTopics>,
    msg: &RecordedMessage,
    frame: &str,
    report: &mut ReplayReport,
) -> Result<(), ReplayError> {
    let Some(topics) = topics else {
        return Ok(());
    };
    match est.maybe_estimate(now_ns) {
        Ok(Some(e)) => {
            let m = estimate_message(&e, frame);
            let (log, publish) = (msg.log_time, msg.publish_time);
            writer.write(&topics.estimate, log, publish, &m)?;
            writer.write(&topics.marker, log, publish, &estimate_marker(&m))?;
            writer.write(&topics.pose, log, publish, &estimate_pose_message(&e, &m))?;
            if let Some((tf, child)) = &topics.tf {
                writer.write(tf, log, publish, &estimate_transform(&m, child))?;
            }
            report.ellipsoids += 1;
        }
        Ok(None) | Err(EstimatorError::NoIntrinsics) => {}
        Err(e) => report
            .ellipsoid_failures
            .push((Time::from_nanos(now_ns), e.to_string())),
    }
    Ok(())
}

/// Runs the replay, calling `on_frame` after each image.
pub fn replay(
    input: &Path,
    output: &Path,
    pipeline: &mut Pipeline,
    config: &ReplayConfig,
    mut on_frame: impl FnMut(&FrameOutcome),
) -> Result<ReplayReport, ReplayError> {
    // `is_same_file` compares device and inode: it also sees a hard link or a symbolic link
    // to the input (an error means the output does not exist yet).
    if same_file::is_same_file(input, output).unwrap_or(false) {
        return Err(ReplayError::SameFile(output.to_path_buf()));
    }
    let reader = RecordingReader::open(input)?;
    // Renamed into place at the end: a replay that fails leaves an earlier output untouched.
    let options = WriterOptions {
        rosbag2_version: config.rosbag2_version,
        ..WriterOptions::default()
    };
    let mut writer = RecordingWriter::create_atomic(output, options)?;
    let topic = writer.add_topic::<GaussianEllipse>(&config.ellipse_topic, &config.ellipse_qos)?;
    let image_marker_topic = (config.image_marker_topic.as_ref())
        .map(|t| writer.add_topic::<ImageMarker>(t, &config.image_marker_qos))
        .transpose()?;
    let detections_topic = (config.detections_topic.as_ref())
        .map(|t| writer.add_topic::<Detection2DArray>(t, &config.ellipse_qos))
        .transpose()?;
    let mut report = ReplayReport::default();
    // Each image's ellipse as it is scored (`scored_ellipse`), with its centre covariance.
    let mut predictions: BTreeMap<Time, (Scored, Matrix2<f64>)> = BTreeMap::new();
    let mut truths: BTreeMap<Time, GaussianEllipse> = BTreeMap::new();
    // Stamps whose truth or prediction is not one: two different ground-truth messages, or two
    // different ellipses from one topic (a raw and a compressed topic carrying the same frames,
    // as image_transport publishes them, are one frame seen twice: the later is scored; a
    // recording played twice over gives the same messages again, which is no ambiguity).
    let mut ambiguous: BTreeSet<Time> = BTreeSet::new();
    let mut predicted: BTreeMap<(String, Time), GaussianEllipse> = BTreeMap::new();
    let mut estimator = config
        .ellipsoid
        .as_ref()
        .map(|e| EllipsoidEstimator::new(e.config));
    // The lens of the last `CameraInfo`, for scoring (images rectified as the estimator's
    // setting says): the ground truth is a pinhole projection (the simulator's), the network's
    // ellipses are in the image's pixels, so each is undistorted, as the estimator does, before
    // it is scored against its truth.
    let rectified = config
        .ellipsoid
        .as_ref()
        .is_some_and(|e| e.config.rectified);
    let mut scoring_lens: Option<CameraModel> = None;
    let ellipsoid_topics = match &config.ellipsoid {
        Some(e) => Some(EstimateTopics {
            estimate: writer.add_topic::<EllipsoidEstimate>(&e.topic, &config.ellipse_qos)?,
            marker: writer.add_topic::<Marker>(&e.marker_topic, &e.marker_qos)?,
            pose: writer
                .add_topic::<PoseWithCovarianceStamped>(&e.pose_topic, &config.ellipse_qos)?,
            tf: match &e.tf_frame {
                Some(frame) => Some((
                    writer.add_topic::<TFMessage>(&e.tf_topic, &TF_QOS)?,
                    frame.clone(),
                )),
                None => None,
            },
        }),
        None => None,
    };
    let ellipsoid_topics = ellipsoid_topics.as_ref();
    // Camera poses from TF, when asked for (the same pairing as the node's), with the topics
    // they are read from.
    let mut tf_input = config.ellipsoid.as_ref().and_then(|e| {
        let poses = TfPoses::new(e.target_frame.as_deref()?, e.config.pose_history_ns)
            .ignoring_child(e.tf_frame.as_deref().unwrap_or(""));
        Some((poses, e.tf_topic.as_str(), e.tf_static_topic.as_str()))
    });
    let mut pose_frame = tf_input.as_ref().map_or_else(
        || String::from("target"),
        |(t, _, _)| t.target_frame().to_owned(),
    );
    // The first read error, returned if the file yields no message at all.
    let mut first_error = None;
    let mut messages_read = 0_u64;
    for msg in reader {
        note_estimator_events(
            estimator.as_mut(),
            tf_input.as_mut().map(|(t, _, _)| t),
            &mut report,
        );
        let msg = match msg {
            Ok(m) => m,
            // A recording cut short, or a damaged chunk: what is intact is kept, and the
            // report says what was lost (the reader goes on where it can).
            Err(e) => {
                report.input_errors.push(e.to_string());
                first_error.get_or_insert(e);
                continue;
            }
        };
        messages_read += 1;
        if msg.topic == config.camera_info_topic {
            // One camera model for both of its uses: the estimator's, and the scoring's lens.
            // (A decode error names the topic itself.) A refused one keeps the last.
            match msg
                .decode::<CameraInfo>()
                .map_err(|e| e.to_string())
                .and_then(|info| {
                    camera_from_camera_info(&info, rectified)
                        .map_err(|e| format!("{}: {e}", msg.topic))
                }) {
                Ok(model) => {
                    if let Some(est) = estimator.as_mut() {
                        est.set_camera(model.clone());
                    }
                    scoring_lens = Some(model);
                }
                Err(e) if estimator.is_some() => report
                    .estimator_input_failures
                    .push((Time::from_nanos(msg.log_time), e)),
                Err(_) => {}
            }
            continue;
        }
        if let Some(est) = estimator.as_mut() {
            // The stamp of the views this message completes, if it completes any: the
            // estimator's clock (its rate limit), as in the node, which goes by the stamps, not
            // by when messages were logged.
            let mut completed = None;
            if let Some((tf, tf_topic, tf_static_topic)) = tf_input.as_mut()
                && (msg.topic == *tf_topic || msg.topic == *tf_static_topic)
            {
                match msg.decode::<TFMessage>() {
                    Ok(m) => {
                        for e in tf.add(&m, msg.topic == *tf_static_topic) {
                            report.estimator_input_failures.push((
                                Time::from_nanos(msg.log_time),
                                format!("{}: {e}", msg.topic),
                            ));
                        }
                    }
                    Err(e) => report
                        .estimator_input_failures
                        .push((Time::from_nanos(msg.log_time), e.to_string())),
                }
                completed = tf.resolve_into(est);
            } else if msg.topic == config.pose_topic && tf_input.is_none() {
                match msg
                    .decode::<PoseStamped>()
                    .map_err(|e| e.to_string())
                    .and_then(|p| {
                        pose_from_camera_in_target(&p.pose)
                            .map_err(|e| e.to_string())
                            .and_then(|pose| {
                                let ns = clock_ns(p.header.stamp).map_err(|e| e.to_string())?;
                                Ok((p.header, ns, pose))
                            })
                            .map_err(|e| format!("{}: {e}", msg.topic))
                    }) {
                    Ok((header, stamp_ns, pose)) => {
                        pose_frame = header.frame_id.clone();
                        est.add_pose(stamp_ns, pose);
                        completed = Some(stamp_ns);
                    }
                    Err(e) => report
                        .estimator_input_failures
                        .push((Time::from_nanos(msg.log_time), e)),
                }
            }
            if let Some(now_ns) = completed {
                write_estimate(
                    est,
                    now_ns,
                    &mut writer,
                    ellipsoid_topics,
                    &msg,
                    &pose_frame,
                    &mut report,
                )?;
                continue;
            }
        }
        if msg.topic == config.ground_truth_topic {
            match msg.decode::<GaussianEllipse>() {
                Ok(gt) => {
                    report.ground_truth += 1;
                    let stamp = gt.header.stamp;
                    // (The same message delivered twice is no ambiguity.)
                    if truths.get(&stamp).is_some_and(|old| *old != gt) {
                        ambiguous.insert(stamp);
                    }
                    truths.insert(stamp, gt);
                }
                Err(e) => report
                    .ground_truth_failures
                    .push((Time::from_nanos(msg.log_time), e.to_string())),
            }
            continue;
        }
        let Some(decoded) = decode_input(&msg, config) else {
            continue;
        };
        let index = report.frames;
        report.frames += 1;
        let header = match &decoded {
            Ok(Input::Raw(img)) => Some(&img.header),
            Ok(Input::Compressed(c)) => Some(&c.header),
            Err(_) => None,
        };
        if header.is_some_and(|h| h.stamp == Time::default()) {
            report.unstamped += 1;
        }
        let (stamp, result) = match decoded {
            Err(e) => (Time::from_nanos(msg.log_time), Err(PipelineErrorText(e))),
            Ok(Input::Raw(img)) => (
                img.header.stamp,
                pipeline
                    .process_image(&img)
                    .map_err(PipelineErrorText::from),
            ),
            Ok(Input::Compressed(c)) => (
                c.header.stamp,
                pipeline
                    .process_compressed(&c)
                    .map_err(PipelineErrorText::from),
            ),
        };
        let (result, timings) = match result {
            Ok(frame) => {
                writer.write(&topic, msg.log_time, msg.publish_time, &frame.ellipse)?;
                if let Some(t) = &image_marker_topic {
                    let marker = image_marker(&frame.ellipse);
                    writer.write(t, msg.log_time, msg.publish_time, &marker)?;
                }
                if let Some(t) = &detections_topic {
                    let d = frame.detections(&config.detection_class_id);
                    writer.write(t, msg.log_time, msg.publish_time, &d)?;
                }
                report.written += 1;
                report.pipeline_time += frame.timings.total();
                let scored = scored_ellipse(&frame.ellipse, scoring_lens.as_ref());
                predictions.insert(stamp, (scored, frame.centre_covariance));
                if predicted
                    .insert((msg.topic.clone(), stamp), frame.ellipse.clone())
                    .is_some_and(|old| old != frame.ellipse)
                {
                    ambiguous.insert(stamp);
                }
                let tf = tf_input.as_mut().map(|(tf, _, _)| tf);
                match estimator.as_mut().map(|est| {
                    let added = add_image_view(est, tf, frame.gaussian, &frame.ellipse);
                    (est, added)
                }) {
                    None => {}
                    Some((est, Ok(stamp_ns))) => {
                        write_estimate(
                            est,
                            stamp_ns,
                            &mut writer,
                            ellipsoid_topics,
                            &msg,
                            &pose_frame,
                            &mut report,
                        )?;
                    }
                    // The ellipse is written (with its stamp); only the estimate leaves it out.
                    Some((_, Err(e))) => report.estimator_input_failures.push((
                        Time::from_nanos(msg.log_time),
                        format!("{}: {e}", msg.topic),
                    )),
                }
                (Ok(frame.ellipse), frame.timings)
            }
            Err(e) => {
                report.failures.push((stamp, e.0.clone()));
                (Err(e.0), StageTimings::default())
            }
        };
        on_frame(&FrameOutcome {
            index,
            topic: msg.topic.clone(),
            stamp,
            log_time: msg.log_time,
            result,
            timings,
        });
    }
    // A file that yields no message at all is not a recording: nothing is written.
    if let (0, Some(e)) = (messages_read, first_error) {
        return Err(e.into());
    }
    note_estimator_events(
        estimator.as_mut(),
        tf_input.as_mut().map(|(t, _, _)| t),
        &mut report,
    );
    writer.finish()?;
    if !truths.is_empty() {
        let mut pairs: Vec<PairMetrics> = Vec::new();
        let mut centre_errors = Vec::new();
        let mut unevaluated = 0;
        for (stamp, (scored, centre_covariance)) in &predictions {
            let Some(truth) = truths.get(stamp).filter(|_| !ambiguous.contains(stamp)) else {
                continue;
            };
            let Some((pred, undistorted)) = scored else {
                // Outside the lens model's field: no pinhole ellipse to score.
                unevaluated += 1;
                continue;
            };
            report.scored_undistorted += usize::from(*undistorted);
            match evaluate(pred, truth) {
                Some(m) => {
                    pairs.push(m);
                    let error = Vector2::from(truth.mean) - Vector2::from(pred.mean);
                    if error.iter().all(|v| v.is_finite()) {
                        centre_errors.push((error, *centre_covariance));
                    }
                }
                None => unevaluated += 1,
            }
        }
        report.metrics = Some((MetricsSummary::of(&pairs), unevaluated));
        report.ambiguous_stamps = ambiguous.into_iter().collect();
        report.centre_coverage = Some(CentreCoverage::of(centre_errors));
    }
    Ok(report)
}

/// An ellipse as it is scored, and whether it was undistorted first ([`scored_ellipse`]);
/// `None`: outside the lens model.
type Scored = Option<(GaussianEllipse, bool)>;

/// The ellipse scored against a pinhole ground truth: `ellipse` undistorted through `lens`
/// (its mean and covariance: [`crate::geometry::undistort_gaussian`]) when there is one, and
/// whether it was; `None` where the lens model cannot undistort it.
fn scored_ellipse(ellipse: &GaussianEllipse, lens: Option<&CameraModel>) -> Scored {
    let Some(lens) = lens.filter(|l| l.lens.is_some()) else {
        return Some((ellipse.clone(), false));
    };
    let Some(g) = gaussian_of(ellipse) else {
        // Degenerate: scored (and refused) as it is.
        return Some((ellipse.clone(), false));
    };
    let u = lens.undistort(&g).ok()?;
    let c = u.covariance;
    let mut scored = GaussianEllipse::from_gaussian(
        ellipse.header.clone(),
        [u.mean.x, u.mean.y],
        [c[(0, 0)], c[(0, 1)], c[(1, 0)], c[(1, 1)]],
        ellipse.confidence,
        ellipse.image_width,
        ellipse.image_height,
    );
    scored.truncated = ellipse.truncated;
    Some((scored, true))
}

struct PipelineErrorText(String);

impl From<PipelineError> for PipelineErrorText {
    fn from(e: PipelineError) -> Self {
        Self(e.to_string())
    }
}

fn gaussian_of(e: &GaussianEllipse) -> Option<Gaussian2> {
    let c = e.covariance;
    Gaussian2::from_arrays(e.mean, [[c[0], c[1]], [c[2], c[3]]]).ok()
}

/// The paper's metrics of one prediction against its ground truth (`None` if either is
/// degenerate or the truth covers no pixel).
pub fn evaluate(pred: &GaussianEllipse, truth: &GaussianEllipse) -> Option<PairMetrics> {
    let (p, t) = (gaussian_of(pred)?, gaussian_of(truth)?);
    let (w, h) = if truth.image_width > 0 && truth.image_height > 0 {
        (truth.image_width, truth.image_height)
    } else {
        (pred.image_width, pred.image_height)
    };
    evaluate_pair(&p.to_ellipse(), &t.to_ellipse(), ImageGrid::new(w, h)).ok()
}

/// A one-line description of a frame (for the per-frame log).
pub fn frame_line(f: &FrameOutcome) -> String {
    let stamp = f.stamp;
    match &f.result {
        Ok(e) => format!(
            "frame {} stamp {stamp}: mean ({:.2}, {:.2}) px, axes {:.2} × {:.2} px, angle {:.1}°, confidence {:.3}{} [{:.1} ms]",
            f.index,
            e.mean[0],
            e.mean[1],
            e.semi_major,
            e.semi_minor,
            e.angle.to_degrees(),
            e.confidence,
            if e.truncated { ", truncated" } else { "" },
            f.timings.total().as_secs_f64() * 1e3
        ),
        Err(reason) => format!(
            "error: frame {} stamp {stamp} ({}): {reason}; skipped",
            f.index, f.topic
        ),
    }
}

/// The input topics a recording must have for a replay to do anything.
pub fn input_type_names() -> [&'static str; 2] {
    [Image::TYPE_NAME, CompressedImage::TYPE_NAME]
}
