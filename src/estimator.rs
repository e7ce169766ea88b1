//! Online ellipsoid estimation for the node and the replay: pairs each ellipse with the camera
//! pose of the same stamp (or the nearest within a tolerance) and the intrinsics from
//! `CameraInfo`, keeps a sliding window of views, selects a well-spread subset and triangulates
//! it ([`crate::triangulation`]) at a configurable rate.
//!
//! Images from a camera with lens distortion (`CameraInfo.d`, `plumb_bob`) give ellipses in
//! distorted pixels; each is mapped into the pinhole image before it joins the window
//! ([`crate::geometry::undistort_gaussian`]), since the triangulation's projection holds there.
//! With `rectified` images the intrinsics are `CameraInfo.p`'s, as ROS's image pipeline means.
//! A camera that bins or crops its images says so in `CameraInfo` (`binning_x`, `binning_y`,
//! `roi`), whose `k`, `d` and `p` stay the full sensor's: the model is then the images'
//! ([`image_intrinsics`]), and an image of another size than the `CameraInfo` describes is left
//! out ([`ImageSizeMismatch`]).
//!
//! Stamps are nanoseconds (`builtin_interfaces/Time` as `u64`). Poses are world (target) →
//! camera, `X_cam = R X + t`; [`pose_from_camera_in_target`] converts the `/camera/pose`
//! message convention (the camera's optical frame in the target frame).
//!
//! **Time going back.** A stamp well before the newest one seen (more than
//! [`EstimatorConfig::time_jump_ns`]) means the source started again — `ros2 bag play --loop`,
//! a simulator reset, another recording — rather than a late message: the poses, views and
//! rate limit of the old timeline would refuse every new one (the poses are kept relative to
//! the newest; the next estimate would wait for the old timeline's time). The estimator then
//! starts over, keeping the camera, as tf2_ros clears its buffer on a jump back in time, and
//! reports it ([`EllipsoidEstimator::take_time_jump`]).

use std::collections::{BTreeMap, VecDeque};

use nalgebra::{Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::camera::{Camera, Distortion, Pose};
use crate::geometry::{Gaussian2, undistort_gaussian};
use crate::msgs::{
    self, EllipsoidEstimate, GaussianEllipse, Header, Marker, PoseWithCovariance,
    PoseWithCovarianceStamped, Time,
};
use crate::triangulation::{self, Estimate, Options, TriangulationError, View};

/// Settings of the estimator (node parameters `ellipsoid.*`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EstimatorConfig {
    /// Views kept in the sliding window (the newest).
    pub window: usize,
    /// Views used per estimate, chosen from the window for spread of viewing direction.
    pub max_views: usize,
    /// Largest |ellipse stamp − pose stamp| for a pair (ns).
    pub pose_tolerance_ns: u64,
    /// How far back from the newest pose poses are kept for pairing (ns). Poses usually arrive
    /// ahead of the ellipse of the same stamp (the ellipse waits for inference), so this must
    /// exceed the pipeline's latency plus any camera-to-pose delay.
    pub pose_history_ns: u64,
    /// Least time between two estimates (ns); 0 estimates on every new view.
    pub min_interval_ns: u64,
    /// Leave out ellipses whose box leaves the image (their Gaussian is truncated, so biased).
    pub skip_truncated: bool,
    /// Leave out ellipses whose `confidence` (1 − JS divergence between the heatmap and its
    /// Gaussian) is below this; 0 keeps all. A NaN confidence (not computed) is never gated.
    pub min_confidence: f64,
    /// The images are rectified (e.g. `image_rect` from `image_proc`): the intrinsics are the
    /// 3×3 part of `CameraInfo.p` and the lens distortion is ignored. False (raw images): `k`
    /// and the distortion `d`, through which each ellipse is undistorted.
    pub rectified: bool,
    /// Triangulation options.
    pub options: Options,
}

impl EstimatorConfig {
    /// How far back a stamp must go to count as time starting over:
    /// [`time_jump_threshold`] of `pose_history_ns` (which already bounds how late a message
    /// may be).
    pub fn time_jump_ns(&self) -> u64 {
        time_jump_threshold(self.pose_history_ns)
    }
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            window: 200,
            max_views: 50,
            pose_tolerance_ns: 5_000_000,
            pose_history_ns: 2_000_000_000,
            min_interval_ns: 1_000_000_000,
            skip_truncated: true,
            min_confidence: 0.0,
            rectified: false,
            options: Options::default(),
        }
    }
}

/// Errors of the estimator.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EstimatorError {
    #[error("no CameraInfo received yet")]
    NoIntrinsics,
    #[error("invalid CameraInfo: {0}")]
    BadIntrinsics(String),
    #[error("invalid camera pose at {stamp_ns} ns: {reason}")]
    BadPose { stamp_ns: u64, reason: String },
    #[error(
        "stamp {0} is before the epoch: left out of the ellipsoid estimate (rclcpp refuses a \
         negative time too)"
    )]
    BeforeEpoch(Time),
    /// The triangulation failed on one view (non-finite, invalid, or behind the solution):
    /// that view is dropped from the window, so that one bad pose or ellipse does not fail
    /// every estimate until it leaves the window.
    #[error("{source} (the view of {stamp}, which is dropped from the window)")]
    View {
        stamp: Time,
        #[source]
        source: TriangulationError,
    },
    #[error(transparent)]
    Triangulation(#[from] TriangulationError),
}

/// A message's stamp on the estimator's clock (ns since the epoch), or
/// [`EstimatorError::BeforeEpoch`] for a negative one: the node and the replay leave such an
/// ellipse or pose out rather than take it as 0, where every such stamp would be one instant.
pub fn clock_ns(stamp: Time) -> Result<u64, EstimatorError> {
    stamp
        .checked_nanos()
        .ok_or(EstimatorError::BeforeEpoch(stamp))
}

/// An estimate with what it was made from.
#[derive(Debug, Clone, PartialEq)]
pub struct WindowEstimate {
    pub estimate: Estimate,
    /// Stamp of the newest view in the window when it was made (ns): the estimate is
    /// conditioned on the views up to it (those chosen for spread were used). Stamps strictly
    /// increase from estimate to estimate until a [`EllipsoidEstimator::restart`].
    pub stamp_ns: u64,
    pub num_views: usize,
}

/// The pose `X_cam = R X + t` of a camera whose optical frame sits at `position` with
/// orientation `orientation` (camera → target) in the target frame.
pub fn pose_from_camera_in_target(m: &msgs::Pose) -> Result<Pose, String> {
    let q = nalgebra::Quaternion::new(
        m.orientation.w,
        m.orientation.x,
        m.orientation.y,
        m.orientation.z,
    );
    let values = [q.w, q.i, q.j, q.k, m.position.x, m.position.y, m.position.z];
    if values.iter().any(|v| !v.is_finite()) {
        return Err("non-finite pose".into());
    }
    // As on TF (and in tf2): a norm near 1 is normalised, another refused. A huge quaternion
    // (norm overflowing to ∞) would otherwise normalise to 0 and give a zero rotation.
    let norm = q.norm();
    if !norm.is_finite() || (norm - 1.0).abs() > crate::tf::QUATERNION_TOLERANCE {
        return Err(format!(
            "invalid quaternion ({}, {}, {}, {}), norm {norm}",
            q.i, q.j, q.k, q.w
        ));
    }
    let r_ct = UnitQuaternion::from_quaternion(q).to_rotation_matrix();
    let c = Vector3::new(m.position.x, m.position.y, m.position.z);
    let r = r_ct.inverse();
    Pose::new(r, -(r * c)).map_err(|e| e.to_string())
}

/// The camera model the estimator needs: the intrinsics and, when the images are seen through
/// a lens, the camera with its distortion, both in the pixels of the images received (a
/// `CameraInfo`'s binning and region of interest applied: [`camera_from_camera_info`]).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraModel {
    /// `K` of the pinhole image the triangulation works in.
    pub k: Matrix3<f64>,
    /// The camera with its lens distortion; `None` for a pinhole (or rectified images).
    pub lens: Option<Camera>,
    /// The size (width, height) of the images this model is for: a `CameraInfo`'s `width` ×
    /// `height`, reduced by its region of interest and binning. `None` where it gives none;
    /// then any image size is taken.
    pub image_size: Option<ImageSize>,
    /// The optical frame the `CameraInfo` is for (its `header.frame_id`); `""` where unknown.
    pub frame_id: String,
}

impl CameraModel {
    /// A pinhole camera `K` for images of any size.
    pub fn pinhole(k: Matrix3<f64>) -> Self {
        Self {
            k,
            lens: None,
            image_size: None,
            frame_id: String::new(),
        }
    }

    /// Whether an image of `size` (width, height), stamped `stamp_ns`, is one this model
    /// describes; `Err` says what it expected.
    pub fn check_image_size(
        &self,
        stamp_ns: u64,
        size: ImageSize,
    ) -> Result<(), ImageSizeMismatch> {
        match self.image_size {
            Some(expected) if expected != size => Err(ImageSizeMismatch {
                stamp_ns,
                image: size,
                camera_info: expected,
            }),
            _ => Ok(()),
        }
    }

    /// An observed ellipse in the pinhole image: undistorted through the lens, if any.
    pub fn undistort(&self, g: &Gaussian2) -> Result<Gaussian2, crate::geometry::GeometryError> {
        match &self.lens {
            None => Ok(*g),
            Some(camera) => undistort_gaussian(camera, g),
        }
    }
}

/// The camera model of a `CameraInfo` for triangulation: `k` and the lens distortion `d` of
/// raw images, or, for `rectified` ones, the 3×3 part of `p` without distortion (the ROS
/// convention: `p` holds the rectified image's intrinsics). Supported distortion models:
/// `plumb_bob` (OpenCV's k1, k2, p1, p2, k3), `rational_polynomial` whose k4…k6 are zero, and
/// either of them or an empty model name with all coefficients zero (a pinhole, for which only
/// `k` is checked, as before lenses were read: the image size may be 0). Any other model is
/// refused, whatever its coefficients (an `equidistant` fisheye's zero coefficients are still a
/// fisheye). `k` must be upper triangular, with positive focal lengths and `k[2][2] = 1`.
///
/// `k`, `d` and `p` describe the sensor at full resolution; a camera driver that bins or crops
/// says so in `binning_x`, `binning_y` and `roi` (REP 104), and its images are smaller. The
/// model is then the one of those images: see [`image_intrinsics`]. For rectified images `p`
/// is offset by the raw `roi`, as image_geometry's `PinholeCameraModel` does (its "@todo
/// Adjust P by rectified ROI instead": the rectified region's corner differs from the raw
/// one's by the lens's displacement there), so that both read one `CameraInfo` alike.
pub fn camera_from_camera_info(
    info: &msgs::CameraInfo,
    rectified: bool,
) -> Result<CameraModel, EstimatorError> {
    let bad = |what: String| EstimatorError::BadIntrinsics(what);
    let k = if rectified {
        let p = &info.p;
        Matrix3::new(p[0], p[1], p[2], p[4], p[5], p[6], p[8], p[9], p[10])
    } else {
        Matrix3::from_row_slice(&info.k)
    };
    let name = if rectified { "p" } else { "k" };
    // A pinhole K is upper triangular (fx, skew, cx; fy, cy; 1): anything below the diagonal
    // is a corrupt or transposed matrix, not a camera.
    if k.iter().any(|v| !v.is_finite())
        || k[(0, 0)] <= 0.0
        || k[(1, 1)] <= 0.0
        || k[(2, 2)] != 1.0
        || k[(1, 0)] != 0.0
        || k[(2, 0)] != 0.0
        || k[(2, 1)] != 0.0
    {
        return Err(bad(format!(
            "{name} = {k:?} (a pinhole matrix [fx s cx; 0 fy cy; 0 0 1] with fx, fy > 0 is \
             expected)",
            k = k.transpose().as_slice()
        )));
    }
    let (k, image_size) = image_intrinsics(&k, info)?;
    let d = &info.d;
    let model = info.distortion_model.as_str();
    let distortion = if rectified {
        None
    } else {
        match (model, d.len()) {
            // No distortion: zero coefficients of a model that is a pinhole without them. (An
            // equidistant fisheye with zero coefficients is still a fisheye, r = f·θ.)
            ("" | "plumb_bob" | "rational_polynomial", _) if d.iter().all(|&c| c == 0.0) => None,
            ("plumb_bob", 5) => Some([d[0], d[1], d[2], d[3], d[4]]),
            ("rational_polynomial", 8) if d[5..].iter().all(|&c| c == 0.0) => {
                Some([d[0], d[1], d[2], d[3], d[4]])
            }
            (model, _) => {
                return Err(bad(format!(
                    "distortion model {model:?} with d = {d:?} is not supported (plumb_bob, or \
                     rational_polynomial with k4 = k5 = k6 = 0); publish rectified images with \
                     their CameraInfo and set ellipsoid.rectified"
                )));
            }
        }
    };
    let (width, height) = image_size.unwrap_or((info.width, info.height));
    let lens = distortion
        .map(|d| {
            Camera::new(width, height, k, Some(Distortion::from_opencv(d)))
                .map_err(|e| bad(e.to_string()))
        })
        .transpose()?;
    Ok(CameraModel {
        k,
        lens,
        image_size,
        frame_id: info.header.frame_id.clone(),
    })
}

/// An image's (width, height), px.
pub type ImageSize = (u32, u32);

/// Most binning a `CameraInfo` may give per axis (drivers bin 2×, 4×, sometimes 8×).
pub const MAX_BINNING: u32 = 64;

/// The intrinsics `K` (of the full-resolution sensor) as they are in the pixels of the images
/// a `CameraInfo` describes, and those images' size (`None` where it gives no `width` ×
/// `height`): its region of interest (`roi`, in full-resolution pixels; all zero = the whole
/// sensor) cut out, then `binning_x` × `binning_y` sensor pixels to an image pixel (0 = 1).
///
/// With the pixel origin at the centre of the top-left pixel (the crate's convention, and
/// OpenCV's calibration's), image pixel `u` is the centre of sensor pixels `x_offset + b·u …
/// x_offset + b·u + b − 1`, i.e. `u_sensor = b·u + (b − 1)/2 + x_offset`, so
/// `fx' = fx/b` and `cx' = (cx − x_offset − (b − 1)/2)/b` (and the skew `s/b`). Since a lens
/// acts on normalised coordinates, which this affine map leaves as they are, the same `K'`
/// serves the distortion model too. (image_geometry's `PinholeCameraModel` leaves out the
/// `(b − 1)/2`: half a sensor pixel at 2× binning.) Refused, by name: a region of interest
/// of zero size or outside the sensor, a binning above [`MAX_BINNING`], or one that leaves
/// no pixel.
pub fn image_intrinsics(
    k: &Matrix3<f64>,
    info: &msgs::CameraInfo,
) -> Result<(Matrix3<f64>, Option<ImageSize>), EstimatorError> {
    let bad = |what: String| EstimatorError::BadIntrinsics(what);
    let (bx, by) = (info.binning_x.max(1), info.binning_y.max(1));
    if bx > MAX_BINNING || by > MAX_BINNING {
        return Err(bad(format!(
            "binning {bx}×{by}: at most {MAX_BINNING} per axis"
        )));
    }
    let roi = &info.roi;
    let whole = roi.x_offset == 0 && roi.y_offset == 0 && roi.width == 0 && roi.height == 0;
    let region = if whole {
        (info.width > 0 && info.height > 0).then_some((info.width, info.height))
    } else {
        if roi.width == 0 || roi.height == 0 {
            return Err(bad(format!(
                "roi {}×{} at ({}, {}) has no pixels",
                roi.width, roi.height, roi.x_offset, roi.y_offset
            )));
        }
        let beyond = |offset: u32, size: u32, sensor: u32| {
            sensor > 0 && u64::from(offset) + u64::from(size) > u64::from(sensor)
        };
        if beyond(roi.x_offset, roi.width, info.width)
            || beyond(roi.y_offset, roi.height, info.height)
        {
            return Err(bad(format!(
                "roi {}×{} at ({}, {}) leaves the {}×{} sensor",
                roi.width, roi.height, roi.x_offset, roi.y_offset, info.width, info.height
            )));
        }
        Some((roi.width, roi.height))
    };
    let image_size = region.map(|(w, h)| (w / bx, h / by));
    if let (Some((rw, rh)), Some((w, h))) = (region, image_size)
        && (w == 0 || h == 0)
    {
        return Err(bad(format!(
            "binning {bx}×{by} of a {rw}×{rh} region leaves no pixel"
        )));
    }
    let (ox, oy) = if whole {
        (0.0, 0.0)
    } else {
        (f64::from(roi.x_offset), f64::from(roi.y_offset))
    };
    let (bx, by) = (f64::from(bx), f64::from(by));
    // K' = A⁻¹ K with A the map from image to sensor pixels: [[bx, 0, cx0], [0, by, cy0], [0, 0, 1]].
    let to_image = Matrix3::new(
        1.0 / bx,
        0.0,
        -(ox + (bx - 1.0) / 2.0) / bx,
        0.0,
        1.0 / by,
        -(oy + (by - 1.0) / 2.0) / by,
        0.0,
        0.0,
        1.0,
    );
    Ok((to_image * k, image_size))
}

/// Images of another size than their `CameraInfo` describes: the intrinsics do not apply to
/// them (a driver that bins or crops without saying so in `binning_x`/`binning_y`/`roi`, or
/// the CameraInfo of another camera or mode), so their ellipses are left out of the estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageSizeMismatch {
    /// The stamp of the first image of this size (ns).
    pub stamp_ns: u64,
    /// The image's width × height.
    pub image: ImageSize,
    /// What the `CameraInfo` describes (its size, region of interest and binning).
    pub camera_info: ImageSize,
}

impl ImageSizeMismatch {
    /// The same sizes (whatever the stamp).
    pub fn same_case(&self, other: &Self) -> bool {
        (self.image, self.camera_info) == (other.image, other.camera_info)
    }
}

impl std::fmt::Display for ImageSizeMismatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the images are {}×{} (from stamp {}) but their CameraInfo describes {}×{} (width \
             × height, after its roi and binning): its intrinsics do not apply, so their \
             ellipses are left out of the ellipsoid estimate (fix the camera driver's \
             CameraInfo: width, height, binning_x, binning_y, roi)",
            self.image.0,
            self.image.1,
            Time::from_nanos(self.stamp_ns),
            self.camera_info.0,
            self.camera_info.1
        )
    }
}

/// Images whose `frame_id` is not their `CameraInfo`'s: is `camera_info_topic` the images'
/// camera? Their views are kept (the intrinsics may be right under another frame name).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameMismatch {
    /// The stamp of the first image of the case (ns).
    pub stamp_ns: u64,
    pub image_frame: String,
    pub camera_frame: String,
}

impl FrameMismatch {
    /// The same frames (whatever the stamp).
    pub fn same_case(&self, other: &Self) -> bool {
        (&self.image_frame, &self.camera_frame) == (&other.image_frame, &other.camera_frame)
    }
}

impl std::fmt::Display for FrameMismatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the images are in frame {:?} (from stamp {}) but their CameraInfo is for frame {:?}: \
             is camera_info_topic the images' camera? (the ellipsoid estimator uses its \
             intrinsics all the same)",
            self.image_frame,
            Time::from_nanos(self.stamp_ns),
            self.camera_frame
        )
    }
}

/// Most poses the estimator keeps (10 s of a 1 kHz pose stream).
pub const MAX_POSES: usize = 10_000;

/// The least jump back in stamps taken for a restart of time (ns), whatever
/// `pose_history_ns`: images and poses out of order by less are late, not a new timeline.
pub const MIN_TIME_JUMP_NS: u64 = 1_000_000_000;

/// How far back a stamp must go, before the newest one of its stream, to count as time
/// starting over rather than a late message, for a stream whose messages may be late by up to
/// `history_ns` (the estimator's `pose_history_ns`, [`crate::tf::TfPoses`]'s wait): that, at
/// least [`MIN_TIME_JUMP_NS`].
pub fn time_jump_threshold(history_ns: u64) -> u64 {
    history_ns.max(MIN_TIME_JUMP_NS)
}

/// Time went back: a stamp `to_ns` arrived after one at `from_ns`, further back than
/// [`EstimatorConfig::time_jump_ns`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TimeJump {
    /// The newest stamp before the jump (ns).
    pub from_ns: u64,
    /// The stamp that went back (ns).
    pub to_ns: u64,
}

impl std::fmt::Display for TimeJump {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "time jumped back from {} to {} ({:.3} s)",
            Time::from_nanos(self.from_ns),
            Time::from_nanos(self.to_ns),
            (self.from_ns - self.to_ns) as f64 * 1e-9
        )
    }
}

/// Pairs ellipses with poses and triangulates over a sliding window.
#[derive(Debug, Clone)]
pub struct EllipsoidEstimator {
    config: EstimatorConfig,
    /// `K`, and the lens through which ellipses are undistorted.
    camera: Option<CameraModel>,
    poses: BTreeMap<u64, Pose>,
    /// Ellipses waiting for their pose, with their image's size where known.
    pending: BTreeMap<u64, (Gaussian2, Option<ImageSize>)>,
    window: VecDeque<(u64, View)>,
    last_estimate_ns: Option<u64>,
    /// The stamp of the last estimate (the next one's must be later).
    last_stamp_ns: Option<u64>,
    new_views: usize,
    /// Ellipses left out (truncated, below `min_confidence`, or not undistortable).
    skipped: u64,
    /// Of `skipped`, those the lens model could not undistort.
    outside_lens: u64,
    /// Ellipses left out because their image is not of the camera's size, and the last case.
    size_mismatches: u64,
    size_mismatch: Option<ImageSizeMismatch>,
    /// The images' frame when it is not their CameraInfo's (the last case, until they agree).
    frame_mismatch: Option<FrameMismatch>,
    /// Orientation of the last estimate: the next one's axis directions are chosen nearest to
    /// it ([`crate::geometry::Ellipsoid::aligned_to`]).
    last_orientation: Option<Rotation3<f64>>,
    /// The newest pose and ellipse stamps seen (a stamp far before them is a time jump).
    newest_pose_ns: Option<u64>,
    newest_ellipse_ns: Option<u64>,
    /// The last time jump, until taken.
    time_jump: Option<TimeJump>,
    /// Restarts on a time jump so far.
    restarts: u64,
}

impl EllipsoidEstimator {
    pub fn new(config: EstimatorConfig) -> Self {
        Self {
            config,
            camera: None,
            poses: BTreeMap::new(),
            pending: BTreeMap::new(),
            window: VecDeque::new(),
            last_estimate_ns: None,
            last_stamp_ns: None,
            new_views: 0,
            skipped: 0,
            outside_lens: 0,
            size_mismatches: 0,
            size_mismatch: None,
            frame_mismatch: None,
            last_orientation: None,
            newest_pose_ns: None,
            newest_ellipse_ns: None,
            time_jump: None,
            restarts: 0,
        }
    }

    /// Forgets the poses, views and pending ellipses, the rate limit and the last orientation:
    /// a new timeline (the camera, the settings and the `skipped` count stay).
    pub fn restart(&mut self) {
        *self = Self {
            camera: self.camera.take(),
            skipped: self.skipped,
            outside_lens: self.outside_lens,
            size_mismatches: self.size_mismatches,
            size_mismatch: self.size_mismatch,
            frame_mismatch: self.frame_mismatch.take(),
            time_jump: self.time_jump,
            restarts: self.restarts,
            ..Self::new(self.config)
        };
    }

    /// How many times the stamps went back and the estimator started over.
    pub fn restarts(&self) -> u64 {
        self.restarts
    }

    /// The last time the stamps went back (and the estimator restarted), once.
    pub fn take_time_jump(&mut self) -> Option<TimeJump> {
        self.time_jump.take()
    }

    /// Restarts if `stamp_ns` is a jump back from `newest` (see the [module docs](self)).
    fn follow_time(&mut self, newest: Option<u64>, stamp_ns: u64) {
        if let Some(from_ns) = newest
            && stamp_ns.saturating_add(self.config.time_jump_ns()) < from_ns
        {
            self.restart();
            self.restarts += 1;
            self.time_jump = Some(TimeJump {
                from_ns,
                to_ns: stamp_ns,
            });
        }
    }

    pub fn config(&self) -> &EstimatorConfig {
        &self.config
    }

    /// Changes the settings (a running node's `ros2 param set`); the window and the poses are
    /// kept, so the next estimate uses the new settings on the views already gathered.
    pub fn set_config(&mut self, config: EstimatorConfig) {
        self.config = config;
        while self.window.len() > self.config.window {
            self.window.pop_front();
        }
    }

    /// Views currently in the window.
    pub fn window_len(&self) -> usize {
        self.window.len()
    }

    /// Ellipses waiting for a pose within the tolerance.
    pub fn pending_len(&self) -> usize {
        self.pending.len()
    }

    /// Camera poses held for pairing.
    pub fn poses_len(&self) -> usize {
        self.poses.len()
    }

    /// Whether intrinsics (a `CameraInfo`) are known; without them no ellipse is paired.
    pub fn has_intrinsics(&self) -> bool {
        self.camera.is_some()
    }

    /// Ellipses left out so far: truncated ones (with [`EstimatorConfig::skip_truncated`]),
    /// those below [`EstimatorConfig::min_confidence`] and those the lens model cannot
    /// undistort.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }

    /// Of the [`skipped`](Self::skipped) ellipses, those the lens model could not undistort
    /// (reaching where it folds over: far outside its field, or a `CameraInfo.d` that is not
    /// this camera's).
    pub fn outside_lens(&self) -> u64 {
        self.outside_lens
    }

    /// Ellipses left out because their image's size is not the one the camera describes
    /// ([`CameraModel::check_image_size`]).
    pub fn size_mismatches(&self) -> u64 {
        self.size_mismatches
    }

    /// The last image-size mismatch, until an ellipse of the camera's size comes (or a new
    /// camera is set).
    pub fn size_mismatch(&self) -> Option<ImageSizeMismatch> {
        self.size_mismatch
    }

    /// Sets pinhole intrinsics (no distortion), for images of any size.
    pub fn set_intrinsics(&mut self, k: Matrix3<f64>) {
        self.set_camera(CameraModel::pinhole(k));
    }

    /// Sets the camera: its `K`, and its lens, through which ellipses paired from now on are
    /// undistorted.
    pub fn set_camera(&mut self, camera: CameraModel) {
        if self.camera.as_ref() != Some(&camera) {
            self.size_mismatch = None;
        }
        self.camera = Some(camera);
    }

    /// Sets the camera from a `CameraInfo` ([`camera_from_camera_info`], raw or rectified as
    /// [`EstimatorConfig::rectified`] says). A refused one leaves the previous camera.
    pub fn set_camera_info(&mut self, info: &msgs::CameraInfo) -> Result<(), EstimatorError> {
        let camera = camera_from_camera_info(info, self.config.rectified)?;
        self.set_camera(camera);
        Ok(())
    }

    /// Adds a camera pose (world → camera) at `stamp_ns`.
    pub fn add_pose(&mut self, stamp_ns: u64, pose: Pose) {
        self.follow_time(self.newest_pose_ns, stamp_ns);
        self.newest_pose_ns = Some(self.newest_pose_ns.map_or(stamp_ns, |n| n.max(stamp_ns)));
        self.poses.insert(stamp_ns, pose);
        self.pair_pending();
        // Keep the poses of the last `pose_history_ns` before the newest one: an ellipse whose
        // inference is still running will look for its pose among them. Bounded in count too,
        // so that a pose stream with a stalled image stream cannot grow memory.
        let newest = self.poses.keys().next_back().copied().unwrap_or(stamp_ns);
        let cut = newest.saturating_sub(
            self.config
                .pose_history_ns
                .max(self.config.pose_tolerance_ns),
        );
        self.poses = self.poses.split_off(&cut);
        while self.poses.len() > MAX_POSES {
            self.poses.pop_first();
        }
    }

    /// Adds an observed ellipse (source pixels) at `stamp_ns`; it joins the window once a pose
    /// within the tolerance is known. A `truncated` one (its box leaves the image) is ignored
    /// when [`EstimatorConfig::skip_truncated`] is set, one whose `confidence` is below
    /// [`EstimatorConfig::min_confidence`] always.
    ///
    /// Its image's size is not known here, so it is not checked against the camera's; the
    /// node and the replay use [`EllipsoidEstimator::add_frame_ellipse`].
    pub fn add_ellipse(&mut self, stamp_ns: u64, g: Gaussian2, truncated: bool, confidence: f64) {
        self.add(stamp_ns, g, truncated, confidence, None);
    }

    /// Adds the ellipse of a processed frame: `g` (source pixels, f64) and the published
    /// `ellipse`, whose `truncated`, `confidence` and image size are read. As
    /// [`EllipsoidEstimator::add_ellipse`], and the ellipse is left out if its image is not of
    /// the size the camera describes ([`EllipsoidEstimator::size_mismatch`]).
    pub fn add_frame_ellipse(&mut self, stamp_ns: u64, g: Gaussian2, ellipse: &GaussianEllipse) {
        self.check_frame(stamp_ns, &ellipse.header.frame_id);
        let size = (ellipse.image_width, ellipse.image_height);
        self.add(
            stamp_ns,
            g,
            ellipse.truncated,
            ellipse.confidence,
            Some(size),
        );
    }

    /// Notes an image whose `frame_id` is not the camera's (both known): the intrinsics may be
    /// another camera's (a `camera_info_topic` of the wrong camera of a rig). The view is kept:
    /// a renamed frame is as likely, and the node says it rather than guessing.
    fn check_frame(&mut self, stamp_ns: u64, image_frame: &str) {
        let Some(camera) = &self.camera else {
            return;
        };
        if camera.frame_id.is_empty() || image_frame.is_empty() || camera.frame_id == image_frame {
            self.frame_mismatch = None;
            return;
        }
        let case = FrameMismatch {
            stamp_ns,
            image_frame: image_frame.to_string(),
            camera_frame: camera.frame_id.clone(),
        };
        if !self
            .frame_mismatch
            .as_ref()
            .is_some_and(|m| m.same_case(&case))
        {
            self.frame_mismatch = Some(case);
        }
    }

    /// The images' frame when it differs from their `CameraInfo`'s (the first image of the
    /// case), until an image of the camera's frame comes.
    pub fn frame_mismatch(&self) -> Option<&FrameMismatch> {
        self.frame_mismatch.as_ref()
    }

    fn add(
        &mut self,
        stamp_ns: u64,
        g: Gaussian2,
        truncated: bool,
        confidence: f64,
        image_size: Option<ImageSize>,
    ) {
        self.follow_time(self.newest_ellipse_ns, stamp_ns);
        self.newest_ellipse_ns = Some(self.newest_ellipse_ns.map_or(stamp_ns, |n| n.max(stamp_ns)));
        if (truncated && self.config.skip_truncated) || confidence < self.config.min_confidence {
            self.skipped += 1;
            return;
        }
        self.pending.insert(stamp_ns, (g, image_size));
        // Bound the pending set: an ellipse that no pose matched after `window` newer ones is dropped.
        while self.pending.len() > self.config.window {
            self.pending.pop_first();
        }
        self.pair_pending();
    }

    fn nearest_pose(&self, stamp_ns: u64) -> Option<&Pose> {
        let tol = self.config.pose_tolerance_ns;
        let lo = stamp_ns.saturating_sub(tol);
        let hi = stamp_ns.saturating_add(tol);
        self.poses
            .range(lo..=hi)
            .min_by_key(|(s, _)| s.abs_diff(stamp_ns))
            .map(|(_, p)| p)
    }

    fn pair_pending(&mut self) {
        let Some(camera) = &self.camera else {
            return;
        };
        let k = camera.k;
        let newest_pose = self.poses.keys().next_back().copied();
        let stamps: Vec<u64> = self.pending.keys().copied().collect();
        for stamp in stamps {
            // An image of another size than the camera's is left out at once, pose or not, so
            // that the node says so even before the first pose.
            if let Some((_, Some(size))) = self.pending.get(&stamp) {
                match camera.check_image_size(stamp, *size) {
                    Ok(()) => self.size_mismatch = None,
                    Err(mismatch) => {
                        self.pending.remove(&stamp);
                        self.size_mismatches += 1;
                        // The first image of a case names it (the node logs each case once).
                        if !self.size_mismatch.is_some_and(|m| m.same_case(&mismatch)) {
                            self.size_mismatch = Some(mismatch);
                        }
                        continue;
                    }
                }
            }
            // Which pose is nearest is known only once one at or after the stamp is in (poses
            // come in stamp order): before it, a nearer one may still come — the TF path
            // resolves the poses of several waiting images at once, oldest first, and a fast
            // pose stream runs ahead of inference.
            if newest_pose.is_none_or(|n| n < stamp) {
                continue;
            }
            let Some(pose) = self.nearest_pose(stamp).copied() else {
                continue;
            };
            let Some((g, _)) = self.pending.remove(&stamp) else {
                continue;
            };
            let Ok(g) = camera.undistort(&g) else {
                // An ellipse reaching where the lens model folds over (far outside its field).
                self.skipped += 1;
                self.outside_lens += 1;
                continue;
            };
            let view = View::new(g, k * pose.extrinsic_matrix());
            // One view per stamp: an image sent again (or one frame both raw and compressed)
            // replaces its view, as the replay scores the later one; two would weigh it twice
            // and narrow the covariance.
            match self.window.iter_mut().find(|(s, _)| *s == stamp) {
                Some(slot) => slot.1 = view,
                None => self.window.push_back((stamp, view)),
            }
            self.new_views += 1;
            while self.window.len() > self.config.window {
                self.window.pop_front();
            }
        }
    }

    /// Triangulates the window if a new view arrived and the rate allows (`now_ns` is the
    /// newest stamp seen). `Ok(None)`: nothing to do yet.
    pub fn maybe_estimate(
        &mut self,
        now_ns: u64,
    ) -> Result<Option<WindowEstimate>, EstimatorError> {
        if self.camera.is_none() {
            return Err(EstimatorError::NoIntrinsics);
        }
        if self.new_views == 0 || self.window.len() < triangulation::MIN_VIEWS {
            return Ok(None);
        }
        if let Some(last) = self.last_estimate_ns
            && now_ns.saturating_sub(last) < self.config.min_interval_ns
        {
            return Ok(None);
        }
        // The estimate's stamp: the newest view it could use. Not that of the newest view the
        // selection chose, which can be earlier than the last estimate's: a filter or a tf2
        // buffer fed the estimates expects their stamps to move forward. A view that came in
        // late (older than the last estimate) waits, with the rest, for a newer one.
        let stamp_ns = self.window.iter().map(|(t, _)| *t).max().unwrap_or(now_ns);
        if self.last_stamp_ns.is_some_and(|last| stamp_ns <= last) {
            return Ok(None);
        }
        self.last_estimate_ns = Some(now_ns);
        self.last_stamp_ns = Some(stamp_ns);
        self.new_views = 0;
        let views: Vec<View> = self.window.iter().map(|(_, v)| *v).collect();
        let chosen = triangulation::select_views(&views, self.config.max_views);
        let subset: Vec<View> = chosen.iter().map(|&i| views[i]).collect();
        let mut estimate = match triangulation::triangulate(&subset, &self.config.options) {
            Ok(e) => e,
            Err(source) => {
                let at = source.view().and_then(|i| chosen.get(i));
                let Some((stamp, _)) = at.and_then(|&at| self.window.remove(at)) else {
                    return Err(source.into());
                };
                return Err(EstimatorError::View {
                    stamp: Time::from_nanos(stamp),
                    source,
                });
            }
        };
        // The published orientation moves continuously from estimate to estimate (a filter
        // fed the pose would see a 180° jump otherwise); the world-frame covariances do not
        // depend on which of the equivalent axis directions is reported.
        if let Some(previous) = &self.last_orientation {
            estimate.closed_form = estimate.closed_form.aligned_to(previous);
            if let Some(r) = estimate.refined.as_mut() {
                r.ellipsoid = r.ellipsoid.aligned_to(previous);
            }
        }
        self.last_orientation = Some(estimate.ellipsoid().orientation);
        Ok(Some(WindowEstimate {
            estimate,
            stamp_ns,
            num_views: subset.len(),
        }))
    }
}

/// Proper rotation of an ellipsoid's axes as a ROS quaternion.
fn quaternion_of(r: &Rotation3<f64>) -> msgs::Quaternion {
    let q = UnitQuaternion::from_rotation_matrix(r);
    msgs::Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    }
}

/// A 3×3 covariance as a message's row-major `float64[9]`; `None` (no estimate) as element 0
/// = −1, the other elements 0 (the `sensor_msgs/Imu` convention).
fn row_major(m: Option<&Matrix3<f64>>) -> [f64; 9] {
    let mut flat = [0.0; 9];
    match m {
        Some(m) => {
            for i in 0..3 {
                for j in 0..3 {
                    flat[3 * i + j] = m[(i, j)];
                }
            }
        }
        None => flat[0] = -1.0,
    }
    flat
}

/// The refinement's centre covariance, unless a degenerate fit left it non-finite (then it is
/// published as unknown, not as infinities).
fn center_covariance(r: &triangulation::Refined) -> Option<Matrix3<f64>> {
    r.center_covariance
        .iter()
        .all(|v| v.is_finite())
        .then_some(r.center_covariance)
}

/// The `EllipsoidEstimate` message of an estimate, in `frame_id` (the poses' frame).
pub fn estimate_message(e: &WindowEstimate, frame_id: &str) -> EllipsoidEstimate {
    let ellipsoid = e.estimate.ellipsoid();
    let c: Point3<f64> = ellipsoid.center;
    let (position_covariance, orientation_covariance, residual) = match &e.estimate.refined {
        Some(r) => (
            row_major(center_covariance(r).as_ref()),
            row_major(r.orientation_covariance.as_ref()),
            r.rms_w2_px,
        ),
        None => (row_major(None), row_major(None), f64::NAN),
    };
    EllipsoidEstimate {
        header: Header::new(Time::from_nanos(e.stamp_ns), frame_id),
        pose: msgs::Pose {
            position: msgs::Point {
                x: c.x,
                y: c.y,
                z: c.z,
            },
            orientation: quaternion_of(&ellipsoid.orientation),
        },
        semi_axes: msgs::Vector3 {
            x: ellipsoid.semi_axes.x,
            y: ellipsoid.semi_axes.y,
            z: ellipsoid.semi_axes.z,
        },
        num_views: e.num_views as u32,
        position_covariance,
        orientation_covariance,
        residual,
        baseline_angle: e.estimate.baseline_deg.to_radians(),
    }
}

/// The variance (m² or rad²) that [`estimate_pose_message`] gives a block of the pose it has no
/// covariance for. `PoseWithCovariance` has no "unknown" flag (the −1 of `EllipsoidEstimate`
/// would be read as a variance); a pose filter fed a huge variance gives that part no weight,
/// where zeros would make it "perfectly known".
pub const UNKNOWN_VARIANCE: f64 = 1e6;

/// The estimate's centre and principal-axes orientation as a `PoseWithCovarianceStamped` (the
/// header and pose of its `EllipsoidEstimate` message `m`), for `robot_localization`-style
/// filters and RViz's covariance display. The covariance is the refinement's 6×6 (centre,
/// rotation vector about the header frame's axes, with their cross terms,
/// [`triangulation::Refined::pose_covariance`]); a part with none (no refinement, or an
/// orientation the views cannot determine) is uncorrelated with [`UNKNOWN_VARIANCE`].
pub fn estimate_pose_message(
    e: &WindowEstimate,
    m: &EllipsoidEstimate,
) -> PoseWithCovarianceStamped {
    let mut cov = nalgebra::Matrix6::from_diagonal_element(UNKNOWN_VARIANCE);
    if let Some(r) = &e.estimate.refined {
        match (r.pose_covariance(), center_covariance(r)) {
            (Some(full), Some(_)) if full.iter().all(|v| v.is_finite()) => cov = full,
            (_, Some(center)) => cov.fixed_view_mut::<3, 3>(0, 0).copy_from(&center),
            (_, None) => {}
        }
    }
    PoseWithCovarianceStamped {
        header: m.header.clone(),
        pose: PoseWithCovariance {
            pose: m.pose,
            // Row-major: nalgebra stores column-major, and the matrix is symmetric only up
            // to rounding, so index it explicitly.
            covariance: std::array::from_fn(|k| cov[(k / 6, k % 6)]),
        },
    }
}

/// An RViz `SPHERE` marker of the estimate: scaled to the full axis lengths, oriented by the
/// principal axes.
pub fn estimate_marker(m: &EllipsoidEstimate) -> Marker {
    Marker {
        header: m.header.clone(),
        ns: "gaussloc/ellipsoid".into(),
        id: 0,
        r#type: Marker::SPHERE,
        action: Marker::ADD,
        pose: m.pose,
        scale: msgs::Vector3 {
            x: 2.0 * m.semi_axes.x,
            y: 2.0 * m.semi_axes.y,
            z: 2.0 * m.semi_axes.z,
        },
        color: msgs::ColorRGBA {
            r: 1.0,
            g: 0.3,
            b: 0.1,
            a: 0.5,
        },
        frame_locked: false,
        ..Marker::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Camera;
    use crate::geometry::{Ellipsoid, project_ellipsoid};
    use nalgebra::Point2;

    fn camera_in_target(pose: &Pose) -> msgs::Pose {
        let inv = pose.inverse();
        let q = UnitQuaternion::from_rotation_matrix(&inv.rotation);
        msgs::Pose {
            position: msgs::Point {
                x: inv.translation.x,
                y: inv.translation.y,
                z: inv.translation.z,
            },
            orientation: msgs::Quaternion {
                x: q.i,
                y: q.j,
                z: q.k,
                w: q.w,
            },
        }
    }

    #[test]
    fn pose_message_convention_round_trips() {
        let pose = Pose::from_speed([0.8, 0.1, -0.5, 0.3], [0.2, -0.1, 9.0]).unwrap();
        let back = pose_from_camera_in_target(&camera_in_target(&pose)).unwrap();
        approx::assert_relative_eq!(
            back.rotation.matrix(),
            pose.rotation.matrix(),
            epsilon = 1e-12
        );
        approx::assert_relative_eq!(back.translation, pose.translation, epsilon = 1e-12);
    }

    /// Twelve exact views of TANGO at the origin from a rising circle 9 m out, one per second,
    /// each pose arriving 2 ms after its ellipse.
    fn feed_twelve_views(est: &mut EllipsoidEstimator) {
        let cam = Camera::speed();
        let tango = Ellipsoid::from_dimensions([0.8, 0.75, 0.32]).unwrap();
        est.set_intrinsics(cam.k);
        for k in 0..12u64 {
            let a = k as f64 * 0.25;
            let eye = Point3::new(9.0 * a.cos(), 9.0 * a.sin(), 2.0 + 0.3 * k as f64);
            let r = Rotation3::face_towards(&(Point3::origin() - eye), &Vector3::z());
            // face_towards gives camera→world with +z along the view; our pose is world→camera.
            let pose = Pose::new(r.inverse(), -(r.inverse() * eye.coords)).unwrap();
            let stamp = 1_000_000_000 * k;
            est.add_ellipse(
                stamp,
                project_ellipsoid(&tango, &cam, &pose).unwrap(),
                false,
                f64::NAN,
            );
            // The pose arrives 2 ms late (and after its ellipse): still paired.
            est.add_pose(stamp + 2_000_000, pose);
        }
    }

    /// An ellipsoid's axes can be reported reversed two at a time; the estimator reports the
    /// choice nearest to its previous estimate, so the published orientation does not jump.
    #[test]
    fn orientation_follows_the_previous_estimate() {
        let mut est = twelve_views_every_one_estimated();
        let first = est.maybe_estimate(11_000_000_000).unwrap().unwrap();
        let raw = first.estimate.ellipsoid().orientation;
        for f in [[1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]] {
            // As if the previous estimate had reported the axes reversed (and a little turned).
            let flip = Rotation3::from_matrix_unchecked(Matrix3::from_diagonal(&Vector3::from(f)));
            let previous = Rotation3::from_euler_angles(0.05, -0.03, 0.02) * raw * flip;
            est.last_orientation = Some(previous);
            est.new_views = 1;
            est.last_stamp_ns = None; // the same window again
            let next = est.maybe_estimate(11_000_000_000).unwrap().unwrap();
            let published = estimate_message(&next, "target").pose.orientation;
            let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                published.w,
                published.x,
                published.y,
                published.z,
            ));
            assert!(
                q.angle_to(&UnitQuaternion::from_rotation_matrix(&previous)) < 0.1,
                "{f:?}"
            );
            assert!(next.estimate.closed_form.orientation.angle_to(&previous) < 0.1);
            // The same ellipsoid, only described the other way.
            let (a, b) = (next.estimate.ellipsoid(), first.estimate.ellipsoid());
            assert!((a.dual_quadric() - b.dual_quadric()).abs().max() < 1e-9);
            assert_eq!(est.last_orientation, Some(a.orientation));
        }
    }

    /// What the diagnostics report of the estimator: intrinsics, pending ellipses, poses,
    /// views, and the ellipses left out.
    #[test]
    fn state_accessors_count_what_the_estimator_holds() {
        let mut est = EllipsoidEstimator::new(EstimatorConfig {
            min_confidence: 0.5,
            ..Default::default()
        });
        assert!(!est.has_intrinsics());
        let g = Gaussian2::new(
            nalgebra::Vector2::new(100.0, 80.0),
            nalgebra::Matrix2::new(40.0, 5.0, 5.0, 20.0),
        )
        .unwrap();
        // Without intrinsics an ellipse waits, even with its pose.
        est.add_ellipse(1_000, g, false, 0.9);
        est.add_pose(1_000, Pose::identity());
        assert_eq!(
            (est.pending_len(), est.poses_len(), est.window_len()),
            (1, 1, 0)
        );
        est.set_intrinsics(Camera::speed().k);
        est.add_pose(2_000, Pose::identity()); // pairing runs on the next pose or ellipse
        assert!(est.has_intrinsics());
        assert_eq!((est.pending_len(), est.window_len()), (0, 1));
        // Left out: a truncated ellipse and one below min_confidence; a NaN one is kept.
        est.add_ellipse(3_000, g, true, 0.9);
        est.add_ellipse(4_000, g, false, 0.2);
        est.add_ellipse(50_000_000, g, false, f64::NAN);
        assert_eq!(est.skipped(), 2);
        assert_eq!(est.pending_len(), 1, "no pose within the tolerance yet");
    }

    /// Twelve views of TANGO through SPEED+'s lens, the target off-centre (near the image's
    /// corner, where the lens moves it by ~10–20 px): the ellipse each view measures is the
    /// Gaussian of the distorted silhouette. The estimate from `set_camera` (undistorting each
    /// ellipse) and from the pinhole `K` alone (the lens ignored).
    fn through_the_lens(use_lens: bool) -> Point3<f64> {
        let cam = Camera::speed_plus();
        let pinhole = Camera::new(cam.width, cam.height, cam.k, None).unwrap();
        let tango = Ellipsoid::from_dimensions([0.8, 0.75, 0.32]).unwrap();
        let mut est = EllipsoidEstimator::new(EstimatorConfig {
            min_interval_ns: 0,
            ..Default::default()
        });
        if use_lens {
            est.set_camera(CameraModel {
                k: cam.k,
                lens: Some(cam.clone()),
                image_size: None,
                frame_id: String::new(),
            });
        } else {
            est.set_intrinsics(cam.k);
        }
        // Look 13° right of and 9° below the target: it sits near the lower-right corner.
        let off = Rotation3::from_euler_angles(-0.16, 0.23, 0.0);
        for k in 0..12u64 {
            let a = k as f64 * 0.25;
            let eye = Point3::new(9.0 * a.cos(), 9.0 * a.sin(), 2.0 + 0.3 * k as f64);
            let r = Rotation3::face_towards(&(Point3::origin() - eye), &Vector3::z()) * off;
            let pose = Pose::new(r.inverse(), -(r.inverse() * eye.coords)).unwrap();
            let ideal = project_ellipsoid(&tango, &pinhole, &pose).unwrap();
            let seen = crate::geometry::tests::distorted_silhouette(&cam, &ideal);
            assert!(
                (seen.mean - ideal.mean).norm() > 5.0,
                "the lens must matter: {:?}",
                seen.mean
            );
            let stamp = 1_000_000_000 * k;
            est.add_ellipse(stamp, seen, false, f64::NAN);
            est.add_pose(stamp, pose);
        }
        let e = est.maybe_estimate(11_000_000_000).unwrap().unwrap();
        e.estimate.ellipsoid().center
    }

    #[test]
    fn ellipses_seen_through_a_lens_are_undistorted_before_triangulation() {
        let with_lens = through_the_lens(true).coords.norm();
        let without = through_the_lens(false).coords.norm();
        // `-- --nocapture` prints the figures docs/ACCURACY.md quotes.
        eprintln!("centre error: {with_lens:.3e} m with the lens, {without:.3e} m without");
        assert!(
            with_lens < 1e-3,
            "centre off by {with_lens} m with the lens"
        );
        assert!(
            without > 20.0 * with_lens && without > 0.01,
            "ignoring the lens: {without} m (with it: {with_lens} m)"
        );
    }

    /// An ellipse where the lens model cannot be inverted is left out (counted), not paired.
    #[test]
    fn an_ellipse_beyond_the_lens_field_is_left_out() {
        let cam = Camera::speed_plus();
        let mut est = EllipsoidEstimator::new(EstimatorConfig::default());
        est.set_camera(CameraModel {
            k: cam.k,
            lens: Some(cam),
            image_size: None,
            frame_id: String::new(),
        });
        let far = Gaussian2::new(
            nalgebra::Vector2::new(9000.0, 7000.0),
            nalgebra::Matrix2::new(900.0, 0.0, 0.0, 900.0),
        )
        .unwrap();
        est.add_pose(1_000, Pose::identity());
        est.add_ellipse(1_000, far, false, f64::NAN);
        assert_eq!(
            (
                est.skipped(),
                est.outside_lens(),
                est.window_len(),
                est.pending_len()
            ),
            (1, 1, 0, 0)
        );
    }

    #[test]
    fn camera_info_models() {
        let mut info =
            msgs::CameraInfo::pinhole(Header::default(), 1920, 1200, 2988.6, 2988.3, 960.0, 600.0);
        let speed_plus = Camera::speed_plus().distortion.unwrap().to_opencv();
        // No distortion: zero coefficients (or none) of a model that is a pinhole without
        // them; a fisheye with zero coefficients (r = f·θ) or an unknown model is refused.
        for (model, n) in [
            ("plumb_bob", 5),
            ("rational_polynomial", 8),
            ("", 0),
            ("", 5),
        ] {
            info.distortion_model = model.into();
            info.d = vec![0.0; n];
            assert_eq!(camera_from_camera_info(&info, false).unwrap().lens, None);
        }
        for model in ["equidistant", "fisheye", "xyz"] {
            info.distortion_model = model.into();
            info.d = vec![0.0; 4];
            let e = camera_from_camera_info(&info, false)
                .unwrap_err()
                .to_string();
            assert!(e.contains(model) && e.contains("not supported"), "{e}");
        }
        info.distortion_model = "plumb_bob".into();
        info.d = vec![0.0; 5];
        // K must be upper triangular: garbage below the diagonal is refused.
        for (i, v) in [(3, 50.0), (6, 0.01), (7, 0.02)] {
            let mut bad = info.clone();
            bad.k[i] = v;
            let e = camera_from_camera_info(&bad, false)
                .unwrap_err()
                .to_string();
            assert!(e.contains("pinhole matrix"), "{e}");
        }
        // A pinhole needs only k (the size may be missing, as before lenses were read).
        let mut sizeless = info.clone();
        (sizeless.width, sizeless.height) = (0, 0);
        assert!(camera_from_camera_info(&sizeless, false).is_ok());
        info.distortion_model = "plumb_bob".into();
        info.d = speed_plus.to_vec();
        let cam = camera_from_camera_info(&info, false).unwrap();
        assert_eq!(
            cam.lens.unwrap().distortion.unwrap().to_opencv(),
            speed_plus
        );
        assert_eq!(cam.k[(0, 0)], 2988.6);
        info.distortion_model = "rational_polynomial".into();
        info.d.extend([0.0; 3]);
        assert!(
            camera_from_camera_info(&info, false)
                .unwrap()
                .lens
                .is_some()
        );
        info.d[6] = 0.01;
        let e = camera_from_camera_info(&info, false)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("rational_polynomial") && e.contains("ellipsoid.rectified"),
            "{e}"
        );
        info.distortion_model = "equidistant".into();
        info.d = vec![0.1, 0.01, 0.0, 0.0];
        let e = camera_from_camera_info(&info, false)
            .unwrap_err()
            .to_string();
        assert!(e.contains("equidistant"), "{e}");
        // Rectified: the intrinsics are p's, the distortion is left out.
        info.p[0] = 2500.0;
        info.p[5] = 2400.0;
        let cam = camera_from_camera_info(&info, true).unwrap();
        assert_eq!(
            (cam.k[(0, 0)], cam.k[(1, 1)], cam.k[(0, 2)]),
            (2500.0, 2400.0, 960.0)
        );
        assert_eq!(cam.lens, None);
        info.p = [0.0; 12];
        assert!(
            camera_from_camera_info(&info, true).is_err(),
            "an uncalibrated p"
        );
        // set_camera_info follows the config; a refused one keeps the camera it had.
        let mut est = EllipsoidEstimator::new(EstimatorConfig {
            rectified: true,
            ..Default::default()
        });
        assert!(est.set_camera_info(&info).is_err());
        assert!(!est.has_intrinsics());
        info.p[0] = 2500.0;
        info.p[5] = 2400.0;
        info.p[10] = 1.0;
        est.set_camera_info(&info).unwrap();
        assert!(est.has_intrinsics());
    }

    /// SPEED+'s 1920×1200 sensor, read out as a 1792×1120 region at (64, 40), binned 2×2:
    /// 896×560 images. (`binning` 0 = 1, as `CameraInfo` says.)
    fn binned_info(binning: u32) -> msgs::CameraInfo {
        let cam = Camera::speed_plus();
        let k = cam.k;
        let mut info = msgs::CameraInfo::pinhole(
            Header::default(),
            cam.width,
            cam.height,
            k[(0, 0)],
            k[(1, 1)],
            k[(0, 2)],
            k[(1, 2)],
        );
        info.d = cam.distortion.unwrap().to_opencv().to_vec();
        (info.binning_x, info.binning_y) = (binning, binning);
        info.roi = msgs::RegionOfInterest {
            x_offset: 64,
            y_offset: 40,
            width: 1792,
            height: 1120,
            do_rectify: false,
        };
        info
    }

    /// A camera that bins and crops: `k` and `d` are the full-resolution sensor's, the images
    /// are its binned region of interest. The model is the images': every world point projects
    /// (through the lens) to the image pixel whose block of sensor pixels sees it, and an
    /// image pixel's centre is the centre of its 2×2 block.
    #[test]
    fn camera_info_binning_and_roi_give_the_images_intrinsics() {
        let sensor = Camera::speed_plus();
        let info = binned_info(2);
        let model = camera_from_camera_info(&info, false).unwrap();
        assert_eq!(model.image_size, Some((896, 560)));
        let lens = model.lens.as_ref().unwrap();
        assert_eq!((lens.width, lens.height), (896, 560));
        // Image pixel (0, 0) is the block of sensor pixels (64..=65, 40..=41): its centre is
        // the sensor's (64.5, 40.5), whose ray K' maps back to (0, 0).
        let ray = sensor.k.try_inverse().unwrap() * Vector3::new(64.5, 40.5, 1.0);
        let uv = model.k * ray;
        assert!(uv.x.abs() < 1e-12 && uv.y.abs() < 1e-12, "{uv:?}");
        // Points all over the field, through the lens: sensor pixel = 2·image pixel + ½ + offset.
        let pose = Pose::identity();
        for (x, y) in [(0.0, 0.0), (-0.3, -0.2), (0.35, 0.2), (0.1, -0.15)] {
            let world = Point3::new(x, y, 1.0);
            let on_sensor = sensor.project(&pose, &world).unwrap();
            let in_image = lens.project(&pose, &world).unwrap();
            let expected = Point2::new(
                (on_sensor.x - 64.0 - 0.5) / 2.0,
                (on_sensor.y - 40.0 - 0.5) / 2.0,
            );
            assert!(
                (in_image - expected).norm() < 1e-9,
                "{in_image} vs {expected}"
            );
            // Undistorted in the image's pixels as in the sensor's.
            let ideal = sensor.undistort_pixel(&on_sensor);
            let ideal_image = lens.undistort_pixel(&in_image);
            assert!(
                (ideal_image - Point2::new((ideal.x - 64.5) / 2.0, (ideal.y - 40.5) / 2.0)).norm()
                    < 1e-9
            );
        }
        // Binning alone (no roi): the whole sensor at half the resolution, as Camera::scaled.
        let mut whole = binned_info(2);
        whole.roi = msgs::RegionOfInterest::default();
        let half = camera_from_camera_info(&whole, false).unwrap();
        let scaled = sensor.scaled(0.5).unwrap();
        assert_eq!(half.image_size, Some((960, 600)));
        assert!((half.k - scaled.k).abs().max() < 1e-12);
        // Rectified images: p scaled and shifted alike.
        let rectified = camera_from_camera_info(&info, true).unwrap();
        assert!((rectified.k - model.k).abs().max() < 1e-12);
        assert_eq!(rectified.image_size, Some((896, 560)));
        // No binning, no roi: k as it is.
        let mut plain = binned_info(0);
        plain.roi = msgs::RegionOfInterest::default();
        let plain = camera_from_camera_info(&plain, false).unwrap();
        assert_eq!((plain.k, plain.image_size), (sensor.k, Some((1920, 1200))));
    }

    #[test]
    fn camera_info_binning_and_roi_are_checked() {
        let refused = |edit: &dyn Fn(&mut msgs::CameraInfo)| {
            let mut info = binned_info(2);
            edit(&mut info);
            camera_from_camera_info(&info, false)
                .unwrap_err()
                .to_string()
        };
        let e = refused(&|i| i.roi.x_offset = 200);
        assert!(
            e.contains("roi 1792×1120 at (200, 40) leaves the 1920×1200 sensor"),
            "{e}"
        );
        let e = refused(&|i| i.roi.height = 0);
        assert!(e.contains("has no pixels"), "{e}");
        let e = refused(&|i| i.binning_y = 65);
        assert!(e.contains("binning 2×65"), "{e}");
        let e = refused(&|i| {
            i.roi.width = 3;
            i.binning_x = 4;
        });
        assert!(
            e.contains("binning 4×2 of a 3×1120 region leaves no pixel"),
            "{e}"
        );
        // A sizeless CameraInfo: the region is taken as given, and any image size is accepted.
        let mut sizeless = binned_info(2);
        (sizeless.width, sizeless.height) = (0, 0);
        sizeless.d = vec![0.0; 5];
        let model = camera_from_camera_info(&sizeless, false).unwrap();
        assert_eq!(model.image_size, Some((896, 560)));
        sizeless.roi = msgs::RegionOfInterest::default();
        let model = camera_from_camera_info(&sizeless, false).unwrap();
        assert_eq!(model.image_size, None);
        assert!(model.check_image_size(0, (123, 45)).is_ok());
    }

    /// Images of another size than their CameraInfo describes: their ellipses are left out,
    /// counted, and the first of the case named (until one of the right size pairs).
    #[test]
    fn ellipses_of_another_image_size_are_left_out() {
        let mut est = EllipsoidEstimator::new(EstimatorConfig::default());
        let mut info = binned_info(2);
        info.d = vec![0.0; 5];
        est.set_camera_info(&info).unwrap();
        let g = Gaussian2::new(
            nalgebra::Vector2::new(400.0, 300.0),
            nalgebra::Matrix2::new(40.0, 5.0, 5.0, 20.0),
        )
        .unwrap();
        let ellipse = |w: u32, h: u32| GaussianEllipse {
            image_width: w,
            image_height: h,
            confidence: 0.9,
            ..Default::default()
        };
        // Said at once, before any pose.
        est.add_frame_ellipse(1_000, g, &ellipse(1792, 1120));
        assert_eq!((est.size_mismatches(), est.pending_len()), (1, 0));
        est.add_pose(2_000, Pose::identity());
        est.add_frame_ellipse(2_000, g, &ellipse(1792, 1120));
        assert_eq!((est.size_mismatches(), est.window_len()), (2, 0));
        let m = est.size_mismatch().unwrap();
        assert_eq!(
            (m.stamp_ns, m.image, m.camera_info),
            (1_000, (1792, 1120), (896, 560))
        );
        let text = m.to_string();
        assert!(
            text.contains("1792×1120") && text.contains("896×560") && text.contains("binning_x"),
            "{text}"
        );
        // The right size pairs, and the case is over.
        est.add_pose(3_000, Pose::identity());
        est.add_frame_ellipse(3_000, g, &ellipse(896, 560));
        assert_eq!((est.size_mismatches(), est.window_len()), (2, 1));
        assert_eq!(est.size_mismatch(), None);
        // add_ellipse (size unknown) is not checked.
        est.add_pose(4_000, Pose::identity());
        est.add_ellipse(4_000, g, false, 0.9);
        assert_eq!(est.window_len(), 2);
        // A new camera forgets the case.
        est.add_pose(5_000, Pose::identity());
        est.add_frame_ellipse(5_000, g, &ellipse(10, 10));
        assert!(est.size_mismatch().is_some());
        info.binning_x = 1;
        est.set_camera_info(&info).unwrap();
        assert_eq!(est.size_mismatch(), None);
    }

    /// An image in another frame than its CameraInfo's is said (the first of the case) but
    /// kept; an image in the camera's frame ends the case; an unknown frame is no case.
    #[test]
    fn images_in_another_frame_than_the_camera_info_are_said() {
        let mut est = EllipsoidEstimator::new(EstimatorConfig::default());
        let mut info = binned_info(0);
        (info.d, info.roi) = (vec![0.0; 5], msgs::RegionOfInterest::default());
        info.header.frame_id = "cam_left_optical".into();
        est.set_camera_info(&info).unwrap();
        let g = Gaussian2::new(
            nalgebra::Vector2::new(400.0, 300.0),
            nalgebra::Matrix2::new(40.0, 5.0, 5.0, 20.0),
        )
        .unwrap();
        let ellipse = |frame: &str| GaussianEllipse {
            header: Header::new(Time::default(), frame),
            image_width: 1920,
            image_height: 1200,
            confidence: 0.9,
            ..Default::default()
        };
        for stamp in [1_000, 2_000] {
            est.add_pose(stamp, Pose::identity());
            est.add_frame_ellipse(stamp, g, &ellipse("cam_right_optical"));
        }
        assert_eq!(est.window_len(), 2, "kept");
        let m = est.frame_mismatch().unwrap();
        assert_eq!(m.stamp_ns, 1_000);
        let text = m.to_string();
        assert!(
            text.contains("\"cam_right_optical\"") && text.contains("\"cam_left_optical\""),
            "{text}"
        );
        est.add_frame_ellipse(3_000, g, &ellipse("cam_left_optical"));
        assert_eq!(est.frame_mismatch(), None);
        est.add_frame_ellipse(4_000, g, &ellipse(""));
        assert_eq!(est.frame_mismatch(), None);
    }

    /// An estimator that estimates at every view, fed [`feed_twelve_views`].
    fn twelve_views_every_one_estimated() -> EllipsoidEstimator {
        let mut est = EllipsoidEstimator::new(EstimatorConfig {
            min_interval_ns: 0,
            ..Default::default()
        });
        feed_twelve_views(&mut est);
        est
    }

    /// One view per stamp: an ellipse of a stamp already in the window (an image sent again)
    /// replaces its view. Before, both stayed: the view weighed twice and the covariance,
    /// counting it as another, came out too narrow.
    #[test]
    fn an_ellipse_of_a_stamp_in_the_window_replaces_its_view() {
        let mut est = twelve_views_every_one_estimated();
        assert_eq!(est.window_len(), 12);
        let before = est.maybe_estimate(11_000_000_000).unwrap().unwrap();
        let (stamp, view) = est.window[11];
        let pose = *est
            .poses
            .values()
            .next_back()
            .expect("the last view's pose");
        est.add_ellipse(stamp, view.observation, false, f64::NAN);
        est.add_pose(stamp + 2_000_000, pose);
        assert_eq!(est.window_len(), 12);
        est.last_stamp_ns = None; // the same window again
        let again = est.maybe_estimate(11_000_000_000).unwrap().unwrap();
        assert_eq!(again.num_views, before.num_views);
    }

    /// A view the triangulation fails on (here a pose turned away from the target, behind
    /// which the solution lies) is named by its stamp and dropped from the window; the next
    /// view gives an estimate again. Before, the error named only its index among the views
    /// chosen, and it failed every estimate until the view left the window.
    #[test]
    fn a_view_the_triangulation_fails_on_is_named_and_dropped() {
        let cam = Camera::speed();
        let tango = Ellipsoid::from_dimensions([0.8, 0.75, 0.32]).unwrap();
        let mut est = twelve_views_every_one_estimated();
        assert!(est.maybe_estimate(11_000_000_000).unwrap().is_some());
        let view_at = |k: u64| {
            let a = k as f64 * 0.25;
            let eye = Point3::new(9.0 * a.cos(), 9.0 * a.sin(), 2.0 + 0.3 * k as f64);
            let r = Rotation3::face_towards(&(Point3::origin() - eye), &Vector3::z());
            Pose::new(r.inverse(), -(r.inverse() * eye.coords)).unwrap()
        };
        let good = view_at(12);
        let g = project_ellipsoid(&tango, &cam, &good).unwrap();
        // The same camera turned half a turn about its y axis: the target behind it.
        let turned = Rotation3::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI);
        let away = Pose::new(turned * good.rotation, turned * good.translation).unwrap();
        est.add_ellipse(12_000_000_000, g, false, f64::NAN);
        est.add_pose(12_000_000_000, away);
        assert_eq!(est.window_len(), 13);
        let e = est.maybe_estimate(12_000_000_000).unwrap_err();
        assert!(
            matches!(&e, EstimatorError::View { stamp, .. } if *stamp == Time::new(12, 0)),
            "{e:?}"
        );
        assert!(e.to_string().contains("the view of 12.000000000"), "{e}");
        assert_eq!(est.window_len(), 12);
        let next = view_at(13);
        est.add_ellipse(
            13_000_000_000,
            project_ellipsoid(&tango, &cam, &next).unwrap(),
            false,
            f64::NAN,
        );
        est.add_pose(13_000_000_000, next);
        assert!(est.maybe_estimate(13_000_000_000).unwrap().is_some());
    }

    /// The estimates' stamps move forward: each is the newest view's in the window, even when
    /// the views chosen for spread leave it out; a view
    /// that comes in late gives no estimate of an earlier or repeated stamp.
    #[test]
    fn estimate_stamps_move_forward() {
        let cam = Camera::speed();
        let tango = Ellipsoid::from_dimensions([0.8, 0.75, 0.32]).unwrap();
        let mut est = EllipsoidEstimator::new(EstimatorConfig {
            min_interval_ns: 0,
            max_views: 3,
            ..Default::default()
        });
        est.set_intrinsics(cam.k);
        // Out to 1.8 rad round the target and back: the views of the way back lie between
        // those already in, and the selection for spread leaves them out.
        let view = |k: u64| {
            let a = 0.3 * (if k <= 6 { k } else { 12 - k.min(12) }) as f64;
            let eye = Point3::new(9.0 * a.cos(), 9.0 * a.sin(), 2.0 + 0.3 * k as f64);
            let r = Rotation3::face_towards(&(Point3::origin() - eye), &Vector3::z());
            let pose = Pose::new(r.inverse(), -(r.inverse() * eye.coords)).unwrap();
            (project_ellipsoid(&tango, &cam, &pose).unwrap(), pose)
        };
        let add = |est: &mut EllipsoidEstimator, k: u64, stamp: u64| {
            let (g, pose) = view(k);
            est.add_pose(stamp, pose);
            est.add_ellipse(stamp, g, false, f64::NAN);
        };
        let mut stamps = Vec::new();
        let mut left_out_newest = 0;
        for k in 0..12u64 {
            let stamp = 1_000_000_000 * k;
            add(&mut est, k, stamp);
            // (The first windows' baseline is too small: refused, and no estimate.)
            if let Ok(Some(e)) = est.maybe_estimate(stamp) {
                assert_eq!(e.stamp_ns, stamp, "the newest view's stamp");
                let views: Vec<View> = est.window.iter().map(|(_, v)| *v).collect();
                let chosen = triangulation::select_views(&views, 3);
                if !chosen.contains(&(views.len() - 1)) {
                    left_out_newest += 1;
                }
                stamps.push(e.stamp_ns);
            }
        }
        assert!(stamps.len() >= 6, "{stamps:?}");
        assert!(
            left_out_newest > 0,
            "the case where the chosen views are older"
        );
        assert!(stamps.windows(2).all(|w| w[0] < w[1]), "{stamps:?}");
        // A view stamped between two earlier ones: no estimate until a newer view comes.
        add(&mut est, 20, 10_500_000_000);
        assert_eq!(est.window_len(), 13);
        assert_eq!(est.maybe_estimate(11_000_000_000).unwrap(), None);
        add(&mut est, 12, 12_000_000_000);
        let e = est.maybe_estimate(12_000_000_000).unwrap().unwrap();
        assert_eq!(e.stamp_ns, 12_000_000_000);
    }

    /// An ellipse pairs with the nearest pose within the tolerance, not the first one to come:
    /// it waits for a pose at or after its stamp.
    #[test]
    fn an_ellipse_pairs_with_the_nearest_pose_not_the_first() {
        let mut est = EllipsoidEstimator::new(EstimatorConfig::default()); // tolerance 5 ms
        est.set_intrinsics(Camera::speed().k);
        let g = Gaussian2::new(
            nalgebra::Vector2::new(100.0, 80.0),
            nalgebra::Matrix2::new(40.0, 5.0, 5.0, 20.0),
        )
        .unwrap();
        let at = |x: f64| Pose::new(Rotation3::identity(), Vector3::new(x, 0.0, 10.0)).unwrap();
        const MS: u64 = 1_000_000;
        est.add_ellipse(100 * MS, g, false, 0.9);
        est.add_ellipse(103 * MS, g, false, 0.9);
        est.add_pose(96 * MS, at(1.0)); // within 5 ms of the first, but a nearer one may come
        assert_eq!((est.pending_len(), est.window_len()), (2, 0));
        est.add_pose(100 * MS, at(2.0)); // the first's own stamp
        est.add_pose(103 * MS, at(3.0)); // the second's
        assert_eq!((est.pending_len(), est.window_len()), (0, 2));
        // Which pose each view took: its translation, K⁻¹ times the projection's last column.
        let k_inv = Camera::speed().k.try_inverse().unwrap();
        let x = |v: &View| (k_inv * v.projection.column(3)).x;
        let taken: Vec<f64> = est.window.iter().map(|(_, v)| x(v).round()).collect();
        assert_eq!(taken, vec![2.0, 3.0]);
        // A pose after the stamp settles it: of 104 and 109 ms, 104 is nearer 105.
        est.add_ellipse(105 * MS, g, false, 0.9);
        est.add_pose(104 * MS, at(4.0));
        assert_eq!(est.pending_len(), 1);
        est.add_pose(109 * MS, at(5.0));
        assert_eq!((est.pending_len(), est.window_len()), (0, 3));
        let (_, v) = est.window.back().unwrap();
        assert_eq!(x(v).round(), 4.0);
    }

    #[test]
    fn pairs_within_tolerance_and_recovers_the_ellipsoid() {
        let mut est = EllipsoidEstimator::new(EstimatorConfig {
            min_interval_ns: 0,
            ..Default::default()
        });
        assert_eq!(
            est.maybe_estimate(0).unwrap_err(),
            EstimatorError::NoIntrinsics
        );
        est.set_intrinsics(Camera::speed().k);
        assert_eq!(est.maybe_estimate(0).unwrap(), None);
        feed_twelve_views(&mut est);
        assert_eq!(est.window_len(), 12);
        let e = est.maybe_estimate(11_000_000_000).unwrap().unwrap();
        assert_eq!(e.num_views, 12);
        let got = e.estimate.ellipsoid();
        assert!(got.center.coords.norm() < 1e-6, "{:?}", got.center);
        approx::assert_relative_eq!(
            got.semi_axes,
            Vector3::new(0.4, 0.375, 0.16),
            epsilon = 1e-6
        );
        let msg = estimate_message(&e, "target");
        assert_eq!(msg.header.frame_id, "target");
        assert_eq!(msg.num_views, 12);
        let marker = estimate_marker(&msg);
        assert_eq!(marker.r#type, Marker::SPHERE);
        approx::assert_relative_eq!(marker.scale.x, 0.8, epsilon = 1e-6);
        // No new view: nothing to do.
        assert_eq!(est.maybe_estimate(12_000_000_000).unwrap(), None);
    }

    /// The covariances reach the message row-major; without the refinement there are none,
    /// which the message says with element 0 = −1 (not with a zero "perfectly known" matrix).
    #[test]
    fn covariances_are_published_or_marked_unknown() {
        for refine in [true, false] {
            let mut config = EstimatorConfig {
                min_interval_ns: 0,
                ..Default::default()
            };
            config.options.refine = refine;
            let mut est = EllipsoidEstimator::new(config);
            feed_twelve_views(&mut est);
            let e = est.maybe_estimate(11_000_000_000).unwrap().unwrap();
            let msg = estimate_message(&e, "target");
            for cov in [msg.position_covariance, msg.orientation_covariance] {
                if refine {
                    // Exact views: a zero residual, so a zero (not unknown) covariance.
                    assert!(
                        cov.iter().all(|v| v.is_finite() && v.abs() < 1e-9),
                        "{cov:?}"
                    );
                } else {
                    assert_eq!(cov, [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
                }
            }
        }
        let m = Matrix3::new(1.0, 2.0, 3.0, 2.0, 5.0, 6.0, 3.0, 6.0, 9.0);
        assert_eq!(
            row_major(Some(&m)),
            [1.0, 2.0, 3.0, 2.0, 5.0, 6.0, 3.0, 6.0, 9.0]
        );
    }

    /// The pose message carries the estimate's pose and its 6×6 covariance row-major in ROS'
    /// order (x, y, z, rot X, rot Y, rot Z); the parts without a covariance are uncorrelated
    /// with the "unknown" variance, never zero.
    #[test]
    fn pose_message_carries_the_six_by_six_covariance() {
        let mut est = twelve_views_every_one_estimated();
        let mut e = est.maybe_estimate(11_000_000_000).unwrap().unwrap();
        let r = e.estimate.refined.as_mut().unwrap();
        // Distinct, asymmetric-looking blocks so that a transposed or shifted layout shows.
        r.center_covariance = Matrix3::new(1.0, 2.0, 3.0, 2.0, 4.0, 5.0, 3.0, 5.0, 6.0);
        r.orientation_covariance = Some(Matrix3::new(
            10.0, 20.0, 30.0, 20.0, 40.0, 50.0, 30.0, 50.0, 60.0,
        ));
        r.center_orientation_covariance =
            Some(Matrix3::new(0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9));
        let m = estimate_message(&e, "target");
        let p = estimate_pose_message(&e, &m);
        assert_eq!(p.header, m.header);
        assert_eq!(p.pose.pose, m.pose);
        #[rustfmt::skip]
        let expected = [
            1.0, 2.0, 3.0, 0.1, 0.2, 0.3,
            2.0, 4.0, 5.0, 0.4, 0.5, 0.6,
            3.0, 5.0, 6.0, 0.7, 0.8, 0.9,
            0.1, 0.4, 0.7, 10.0, 20.0, 30.0,
            0.2, 0.5, 0.8, 20.0, 40.0, 50.0,
            0.3, 0.6, 0.9, 30.0, 50.0, 60.0,
        ];
        assert_eq!(p.pose.covariance, expected);

        // An undetermined orientation: the centre block alone, the rest unknown.
        let r = e.estimate.refined.as_mut().unwrap();
        r.orientation_covariance = None;
        r.center_orientation_covariance = None;
        let c = estimate_pose_message(&e, &m).pose.covariance;
        for i in 0..6 {
            for j in 0..6 {
                let want = match (i, j) {
                    (0..3, 0..3) => expected[6 * i + j],
                    _ if i == j => UNKNOWN_VARIANCE,
                    _ => 0.0,
                };
                assert_eq!(c[6 * i + j], want, "({i}, {j})");
            }
        }
        // A degenerate fit's non-finite centre covariance: unknown in both messages.
        let unknown: [f64; 36] =
            std::array::from_fn(|k| if k % 7 == 0 { UNKNOWN_VARIANCE } else { 0.0 });
        let r = e.estimate.refined.as_mut().unwrap();
        r.center_covariance[(1, 1)] = f64::INFINITY;
        assert_eq!(estimate_pose_message(&e, &m).pose.covariance, unknown);
        assert_eq!(estimate_message(&e, "target").position_covariance[0], -1.0);
        // No refinement: all unknown.
        e.estimate.refined = None;
        assert_eq!(estimate_pose_message(&e, &m).pose.covariance, unknown);
    }

    /// `ellipsoid.known_dimensions` reaches the triangulation: the message carries exactly the
    /// known semi-axes, and the centre is still recovered.
    #[test]
    fn known_dimensions_are_published_as_given() {
        let mut config = EstimatorConfig {
            min_interval_ns: 0,
            ..Default::default()
        };
        config.options.known_dimensions = Some([0.8, 0.75, 0.32]);
        let mut est = EllipsoidEstimator::new(config);
        feed_twelve_views(&mut est);
        let e = est.maybe_estimate(11_000_000_000).unwrap().unwrap();
        let msg = estimate_message(&e, "target");
        assert_eq!(
            [msg.semi_axes.x, msg.semi_axes.y, msg.semi_axes.z],
            [0.4, 0.375, 0.16]
        );
        let c = &msg.pose.position;
        assert!(Vector3::new(c.x, c.y, c.z).norm() < 1e-6, "{c:?}");
        assert!(msg.position_covariance.iter().all(|v| v.is_finite()));
    }

    /// Regression: poses arriving ahead of their image's ellipse (the usual order in a node,
    /// where the ellipse waits for inference) were pruned before they could pair.
    /// A recording played in a loop (`ros2 bag play --loop`): the second pass's stamps start
    /// again from the first's. The estimator starts over and estimates as it did the first
    /// time, instead of holding the old timeline's poses and rate limit (which refused every
    /// new view: no estimate after the first pass).
    #[test]
    fn time_going_back_starts_the_estimator_over() {
        let mut est = EllipsoidEstimator::new(EstimatorConfig::default());
        feed_twelve_views(&mut est);
        let first = est.maybe_estimate(11_000_000_000).unwrap().unwrap();
        assert_eq!(est.take_time_jump(), None);
        feed_twelve_views(&mut est);
        let jump = est.take_time_jump().expect("a time jump");
        assert_eq!(
            jump,
            TimeJump {
                from_ns: 11_000_000_000,
                to_ns: 0
            }
        );
        assert!(jump.to_string().contains("time jumped back"), "{jump}");
        assert_eq!(est.take_time_jump(), None, "taken once");
        assert_eq!(est.restarts(), 1);
        assert_eq!(est.window_len(), 12, "the old pass's views are gone");
        let again = est.maybe_estimate(11_000_000_000).unwrap().unwrap();
        assert_eq!(again, first);
        // Late messages (less than the threshold back) are not a new timeline.
        let late = 11_002_000_000 - est.config().time_jump_ns() + 1; // the newest pose: 11.002 s
        let cam = Camera::speed();
        let pose = Pose::from_speed([0.8, 0.1, -0.5, 0.3], [0.2, -0.1, 9.0]).unwrap();
        est.add_pose(late, pose);
        let g = project_ellipsoid(
            &Ellipsoid::from_dimensions([0.8, 0.75, 0.32]).unwrap(),
            &cam,
            &pose,
        )
        .unwrap();
        est.add_ellipse(late, g, false, f64::NAN);
        assert_eq!(est.take_time_jump(), None);
        assert_eq!(est.window_len(), 13);
        // A restart keeps the camera.
        est.restart();
        assert!(est.has_intrinsics());
        assert_eq!(
            (est.window_len(), est.poses_len(), est.pending_len()),
            (0, 0, 0)
        );
    }

    #[test]
    fn poses_that_arrive_before_their_ellipse_still_pair() {
        let cam = Camera::speed();
        let tango = Ellipsoid::from_dimensions([0.8, 0.75, 0.32]).unwrap();
        let mut est = EllipsoidEstimator::new(EstimatorConfig::default());
        est.set_intrinsics(cam.k);
        let pose = Pose::from_speed([0.8, 0.1, -0.5, 0.3], [0.2, -0.1, 9.0]).unwrap();
        // A 100 Hz pose stream runs 50 ms ahead of the images.
        for i in 0..=10u64 {
            est.add_pose(i * 10_000_000, pose);
        }
        let g = project_ellipsoid(&tango, &cam, &pose).unwrap();
        est.add_ellipse(0, g, false, 0.9);
        est.add_ellipse(50_000_000, g, false, 0.9);
        assert_eq!(est.window_len(), 2);
        // Poses older than the history are dropped: an ellipse that old finds none.
        est.add_pose(10_000_000_000, pose);
        est.add_ellipse(40_000_000, g, false, 0.9);
        assert_eq!(est.window_len(), 2);
        // The pose buffer is bounded in count.
        for i in 0..(MAX_POSES as u64 + 10) {
            est.add_pose(10_000_000_000 + i, pose);
        }
        assert_eq!(est.poses.len(), MAX_POSES);
    }

    #[test]
    fn unpaired_ellipses_wait_and_bad_input_is_an_error() {
        let mut est = EllipsoidEstimator::new(EstimatorConfig::default());
        assert_eq!(est.maybe_estimate(0), Err(EstimatorError::NoIntrinsics));
        est.set_intrinsics(Camera::speed().k);
        let g = Gaussian2::from_arrays([960.0, 600.0], [[100.0, 0.0], [0.0, 50.0]]).unwrap();
        est.add_ellipse(10_000_000_000, g, false, 0.9);
        // Truncated ellipses are left out by default.
        est.add_ellipse(20_000_000_000, g, true, 0.9);
        est.add_pose(20_000_000_000, Pose::identity());
        assert_eq!(est.window_len(), 0);
        // Confidence gating: below the threshold left out, NaN (not computed) kept.
        let mut gated = EllipsoidEstimator::new(EstimatorConfig {
            min_confidence: 0.95,
            ..Default::default()
        });
        gated.set_intrinsics(Camera::speed().k);
        gated.add_pose(1_000, Pose::identity());
        gated.add_ellipse(1_000, g, false, 0.94);
        assert_eq!(gated.window_len(), 0);
        gated.add_ellipse(1_000, g, false, 0.96);
        gated.add_ellipse(999, g, false, f64::NAN);
        assert_eq!(gated.window_len(), 2);
        let bad = msgs::Pose {
            orientation: msgs::Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 0.0,
            },
            ..Default::default()
        };
        assert!(pose_from_camera_in_target(&bad).is_err());
        // Refused as TF refuses it: far from unit, or overflowing (which normalised to a zero
        // rotation before); near 1 is normalised.
        for (w, refused) in [(1e200, true), (0.5, true), (3.0, true), (1.005, false)] {
            let q = msgs::Pose {
                orientation: msgs::Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    w,
                },
                ..Default::default()
            };
            let got = pose_from_camera_in_target(&q);
            assert_eq!(got.is_err(), refused, "w = {w}: {got:?}");
            if let Err(e) = got {
                assert!(e.contains("invalid quaternion"), "{e}");
            }
        }
        let info = msgs::CameraInfo::default();
        assert!(camera_from_camera_info(&info, false).is_err());
    }
}
