//! ROS 2 MCAP recordings of a scenario (see [`super::trajectory`]), with exact ground truth.
//!
//! Topics (all messages of frame k share the stamp `START_SEC + k / rate`):
//! - `/camera/image_raw` — `sensor_msgs/msg/Image` (`mono8` or `rgb8`), frame
//!   `camera_optical_frame`, sensor-data QoS;
//! - `/camera/camera_info` — `sensor_msgs/msg/CameraInfo`, `plumb_bob`, `d` the distortion
//!   (zeros for the default ideal pinhole), `k`, `r` = I, `p` = [K | 0]; reliable;
//! - `/camera/pose` — `geometry_msgs/msg/PoseStamped`, frame `target`: the camera's optical
//!   frame in the target body frame (`pose.inverse()`: position = camera centre in target
//!   coordinates, orientation = rotation camera → target); reliable;
//! - `/gaussloc/ground_truth` — `gaussloc_msgs/msg/GaussianEllipse`, the image's header, the
//!   projection of the target's ellipsoid (`project_ellipsoid`, pinhole), confidence 1,
//!   `truncated` when the ellipse's box leaves the image; reliable. Frames where the
//!   projection fails get none (logged).
//!
//! A metadata record `gaussloc_simulation` holds the scenario, seed and settings.

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::{UnitQuaternion, Vector3};
use rand::Rng;
use rayon::prelude::*;

use super::SimError;
use super::dataset::sim_camera;
use super::randomize::{auto_expose, random_earth_params, random_lighting, random_sensor, rng_for};
use super::render::{Earth, Encoding, FrameScene, RenderedFrame, render};
use super::scene::{Materials, Target};
use super::trajectory::{Scenario, State, scenario_states};
use crate::camera::{Camera, Pose};
use crate::geometry::project_ellipsoid;
use crate::msgs::{
    CameraInfo, GaussianEllipse, Header, Image, Point, PoseStamped, Quaternion, Time,
};
use crate::qos::QosSpec;
use crate::recording::RecordingWriter;

/// Stamp of the first frame: 2026-01-01T00:00:00Z.
pub const START_SEC: u64 = 1_767_225_600;
pub const IMAGE_TOPIC: &str = "/camera/image_raw";
pub const CAMERA_INFO_TOPIC: &str = "/camera/camera_info";
pub const POSE_TOPIC: &str = "/camera/pose";
pub const GROUND_TRUTH_TOPIC: &str = "/gaussloc/ground_truth";
pub const CAMERA_FRAME: &str = "camera_optical_frame";
pub const TARGET_FRAME: &str = "target";
/// RNG stream id of recordings.
pub const RECORDING_STREAM: u64 = 0x2EC0;

/// Options of `gaussloc simulate recording`.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingOptions {
    pub scenario: Scenario,
    pub seed: u64,
    pub frames: usize,
    pub rate: f64,
    pub scale: f64,
    pub encoding: Encoding,
    pub distortion: bool,
    /// Write only the first `n` frames of the `frames`-frame scenario (for quick checks of a
    /// long recording's beginning); `None` for all.
    pub only_first: Option<usize>,
    /// The bag format written ([`crate::recording::Rosbag2Version`]).
    pub rosbag2_version: crate::recording::Rosbag2Version,
}

/// Everything about a recording except the rendering: camera, per-frame states and scenes.
#[derive(Debug, Clone)]
pub struct RecordingPlan {
    pub camera: Camera,
    pub states: Vec<State>,
    pub scenes: Vec<FrameScene>,
}

/// Stamp (ns since the epoch) of frame `k`.
pub fn stamp_ns(k: usize, rate: f64) -> u64 {
    (START_SEC * 1_000_000_000).saturating_add((k as f64 * 1e9 / rate).round() as u64)
}

/// Draws the trajectory and the per-recording randomisation: one sun, one material set, one
/// sensor setting and one Earth per recording; noise seeds per frame.
pub fn plan(opts: &RecordingOptions) -> Result<RecordingPlan, SimError> {
    let camera = sim_camera(opts.scale, opts.distortion)?;
    let scenario_id = opts.scenario as u64;
    let mut rng = rng_for(opts.seed, RECORDING_STREAM, scenario_id);
    // (Checks --rate and --frames first.)
    let states = scenario_states(opts.scenario, opts.frames, opts.rate, &mut rng)?;
    // A ROS stamp's seconds are an i32: later frames would all be stamped its largest value.
    let last_s = opts.frames.saturating_sub(1) as f64 / opts.rate;
    if last_s > (i32::MAX as u64 - START_SEC) as f64 {
        return Err(SimError::InvalidArgument(format!(
            "--frames {} at --rate {} Hz lasts {last_s:.0} s: the last stamps would pass 2038, \
             which a ROS stamp cannot hold",
            opts.frames, opts.rate
        )));
    }
    let materials = Materials::random(&mut rng);
    // The sun, fixed in the world frame: biased towards the cameras' side, and lighting the
    // Earth's visible (upper) side when the cameras look down.
    let mean_view: Vector3<f64> = states
        .iter()
        .map(|s| s.camera_to_world * Vector3::z())
        .sum::<Vector3<f64>>()
        .try_normalize(1e-9)
        .unwrap_or_else(Vector3::x);
    let mut lighting = random_lighting(&mut rng, &mean_view);
    for _ in 0..32 {
        if lighting.sun_direction.z < 0.1 {
            break;
        }
        lighting = random_lighting(&mut rng, &mean_view);
    }
    let altitude = 400e3 + 400e3 * rng.random::<f64>();
    let (to_fixed, texture_seed, clouds, atmosphere) = random_earth_params(&mut rng);
    let earth_world = Vector3::new(0.0, 0.0, Earth::RADIUS + altitude);
    let mut sensor = random_sensor(&mut rng);
    let level = 0.45 + 0.35 * rng.random::<f64>();
    auto_expose(&mut sensor, &materials, &lighting, level);
    // Recordings are meant to be small: keep the noise moderate.
    sensor.read_noise = sensor.read_noise.min(0.004);
    sensor.shot_noise = sensor.shot_noise.min(0.0015);
    let scenes = states
        .iter()
        .enumerate()
        .map(|(k, s)| {
            let r_cw = s.camera_to_world.inverse();
            FrameScene {
                pose: s.pose(),
                materials,
                lighting: super::render::Lighting {
                    sun_direction: r_cw * lighting.sun_direction,
                    ..lighting
                },
                earth: Some(Earth {
                    center: r_cw * (earth_world - s.camera_position),
                    radius: Earth::RADIUS,
                    to_fixed: to_fixed * s.camera_to_world,
                    texture_seed,
                    clouds,
                    atmosphere,
                }),
                sensor,
                noise_seed: rng_for(opts.seed, RECORDING_STREAM ^ 0xF00, k as u64).random(),
            }
        })
        .collect();
    Ok(RecordingPlan {
        camera,
        states,
        scenes,
    })
}

/// What was written.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingSummary {
    pub frames: usize,
    pub ground_truth: usize,
    pub truncated: usize,
    pub min_range: f64,
    pub max_range: f64,
    pub width: u32,
    pub height: u32,
}

/// The `sensor_msgs/CameraInfo` of a camera.
pub fn camera_info(camera: &Camera, header: Header) -> CameraInfo {
    let k = camera.k;
    let mut info = CameraInfo::pinhole(
        header,
        camera.width,
        camera.height,
        k[(0, 0)],
        k[(1, 1)],
        k[(0, 2)],
        k[(1, 2)],
    );
    info.k[1] = k[(0, 1)];
    info.p[1] = k[(0, 1)];
    info.d = camera.distortion.unwrap_or_default().to_opencv().to_vec();
    info
}

/// The `/camera/pose` message: the camera's optical frame in the target frame.
pub fn pose_message(pose: &Pose, stamp: Time) -> PoseStamped {
    let inv = pose.inverse();
    let q = UnitQuaternion::from_rotation_matrix(&inv.rotation);
    PoseStamped {
        header: Header::new(stamp, TARGET_FRAME),
        pose: crate::msgs::Pose {
            position: Point {
                x: inv.translation.x,
                y: inv.translation.y,
                z: inv.translation.z,
            },
            orientation: Quaternion::new(q.i, q.j, q.k, q.w),
        },
    }
}

/// The ground-truth ellipse of a frame, or the reason there is none.
pub fn ground_truth(
    camera: &Camera,
    pose: &Pose,
    header: Header,
) -> Result<GaussianEllipse, SimError> {
    let pinhole = Camera::new(camera.width, camera.height, camera.k, None)?;
    let g = project_ellipsoid(&Target::ellipsoid(), &pinhole, pose)?;
    let c = g.covariance;
    Ok(GaussianEllipse::from_gaussian(
        header,
        [g.mean.x, g.mean.y],
        [c[(0, 0)], c[(0, 1)], c[(1, 0)], c[(1, 1)]],
        1.0,
        camera.width,
        camera.height,
    ))
}

/// Renders the scenario and writes the MCAP file. `progress(done, total)` after each frame.
pub fn write_recording(
    path: &Path,
    opts: &RecordingOptions,
    progress: &dyn Fn(usize, usize),
) -> Result<RecordingSummary, SimError> {
    if opts.only_first == Some(0) {
        // As --frames 0: a recording of nothing, whose summary's range would read inf–0.
        return Err(SimError::InvalidArgument(
            "--only-first 0: at least one frame".into(),
        ));
    }
    let mut plan = plan(opts)?;
    if let Some(n) = opts.only_first {
        plan.scenes.truncate(n);
        plan.states.truncate(n);
    }
    let rec_err = |e: crate::recording::RecordingError| SimError::Recording(e.to_string());
    let options = crate::recording::WriterOptions {
        rosbag2_version: opts.rosbag2_version,
        ..crate::recording::WriterOptions::default()
    };
    let mut w = RecordingWriter::create_atomic(path, options).map_err(rec_err)?;
    let reliable = QosSpec::reliable(10);
    let t_img = w
        .add_topic::<Image>(IMAGE_TOPIC, &QosSpec::sensor_data())
        .map_err(rec_err)?;
    let t_info = w
        .add_topic::<CameraInfo>(CAMERA_INFO_TOPIC, &reliable)
        .map_err(rec_err)?;
    let t_pose = w
        .add_topic::<PoseStamped>(POSE_TOPIC, &reliable)
        .map_err(rec_err)?;
    let t_gt = w
        .add_topic::<GaussianEllipse>(GROUND_TRUTH_TOPIC, &reliable)
        .map_err(rec_err)?;
    let target = Target::tango();
    let camera = &plan.camera;
    let n = plan.scenes.len();
    let mut summary = RecordingSummary {
        frames: n,
        ground_truth: 0,
        truncated: 0,
        min_range: f64::INFINITY,
        max_range: 0.0,
        width: camera.width,
        height: camera.height,
    };
    // Render in batches (in parallel), write in order.
    const BATCH: usize = 8;
    for start in (0..n).step_by(BATCH) {
        let end = (start + BATCH).min(n);
        let frames: Vec<RenderedFrame> = plan.scenes[start..end]
            .par_iter()
            .map(|s| render(&target, camera, s, opts.encoding))
            .collect::<Result<_, _>>()?;
        for (i, frame) in frames.into_iter().enumerate() {
            let k = start + i;
            let scene = &plan.scenes[k];
            let ns = stamp_ns(k, opts.rate);
            let stamp = Time::from_nanos(ns);
            let header = Header::new(stamp, CAMERA_FRAME);
            let img = match opts.encoding {
                Encoding::Mono8 => {
                    Image::mono8(header.clone(), frame.width, frame.height, frame.data)
                }
                Encoding::Rgb8 => {
                    Image::rgb8(header.clone(), frame.width, frame.height, frame.data)
                }
            };
            w.write(&t_img, ns, ns, &img).map_err(rec_err)?;
            w.write(&t_info, ns, ns, &camera_info(camera, header.clone()))
                .map_err(rec_err)?;
            w.write(&t_pose, ns, ns, &pose_message(&scene.pose, stamp))
                .map_err(rec_err)?;
            match ground_truth(camera, &scene.pose, header) {
                Ok(gt) => {
                    summary.ground_truth += 1;
                    summary.truncated += usize::from(gt.truncated);
                    w.write(&t_gt, ns, ns, &gt).map_err(rec_err)?;
                }
                Err(e) => tracing::warn!("frame {k}: no ground truth ({e})"),
            }
            let range = scene.pose.translation.norm();
            summary.min_range = summary.min_range.min(range);
            summary.max_range = summary.max_range.max(range);
            progress(k + 1, n);
        }
    }
    let meta = BTreeMap::from([
        ("scenario".to_string(), opts.scenario.name().to_string()),
        ("seed".to_string(), opts.seed.to_string()),
        ("frames".to_string(), opts.frames.to_string()),
        ("rate_hz".to_string(), opts.rate.to_string()),
        ("scale".to_string(), opts.scale.to_string()),
        ("width".to_string(), camera.width.to_string()),
        ("height".to_string(), camera.height.to_string()),
        ("encoding".to_string(), opts.encoding.ros_name().to_string()),
        ("distortion".to_string(), opts.distortion.to_string()),
        (
            "target_dimensions_m".to_string(),
            "0.80,0.75,0.32".to_string(),
        ),
    ]);
    w.write_metadata("gaussloc_simulation", meta)
        .map_err(rec_err)?;
    w.finish().map_err(rec_err)?;
    Ok(summary)
}
