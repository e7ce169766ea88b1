//! The TF tree: camera poses from `/tf` and `/tf_static`, and the ellipsoid estimate as a TF
//! frame.
//!
//! A ROS 2 stack says where its camera is through TF (`tf2_msgs/TFMessage`): the navigation
//! filter broadcasts the chaser's body in some frame, a static transform mounts the camera's
//! optical frame on the body. [`TfBuffer`] keeps those transforms, with their history, and looks
//! one up between any two frames at a stamp as tf2's `lookupTransform(target, source, stamp)`
//! does (the chain through the tree composed, each edge interpolated between its samples,
//! never extrapolated). [`TfPoses`] turns that into the estimator's input: for each ellipse,
//! the pose of its image's `frame_id` in the target frame at its stamp, waiting for the
//! transforms when they arrive after the image, as they often do.
//!
//! The frame tree, its history and the interpolation (linear for translations, slerp for
//! rotations) are the `transforms` crate's ([`transforms::Registry`]); this module is the
//! ROS side: messages in, validation with errors that name the frames and the stamp, and
//! poses out. It is pure (no DDS), so the node and the replay share it.
//!
//! ```
//! use gaussloc::msgs::{Header, TFMessage, Time, Transform, TransformStamped, Vector3, Quaternion};
//! use gaussloc::tf::TfBuffer;
//!
//! let edge = |parent: &str, child: &str, sec, x| TransformStamped {
//!     header: Header::new(Time::new(sec, 0), parent),
//!     child_frame_id: child.into(),
//!     transform: Transform { translation: Vector3::new(x, 0.0, 0.0), rotation: Quaternion::IDENTITY },
//! };
//! let mut tf = TfBuffer::default();
//! // The chaser moves along x in the target's frame; the camera is mounted 0.5 m ahead of it.
//! tf.add(&TFMessage { transforms: vec![edge("target", "chaser", 10, -20.0), edge("target", "chaser", 11, -18.0)] }, false);
//! tf.add(&TFMessage { transforms: vec![edge("chaser", "camera", 0, 0.5)] }, true);
//! let t = tf.lookup("target", "camera", 10_500_000_000).unwrap();
//! assert!((t.translation.x - (-18.5)).abs() < 1e-12);
//! // After the newest sample there is nothing to look up yet.
//! assert!(tf.lookup("target", "camera", 11_500_000_000).is_err());
//! ```

use std::collections::BTreeMap;

use transforms::Registry;
use transforms::errors::RegistryError;
use transforms::geometry::{
    Quaternion as TfQuaternion, Transform as TfTransform, Vector3 as TfVector3,
};
use transforms::time::{Stamp, Timestamp};

use crate::camera::Pose;
use crate::estimator::{
    EllipsoidEstimator, EstimatorError, TimeJump, clock_ns, pose_from_camera_in_target,
    time_jump_threshold,
};
use crate::geometry::Gaussian2;
use crate::msgs::{self, EllipsoidEstimate, Header, TFMessage, Time, TransformStamped};
use crate::qos::{Durability, QosSpec};

/// How long a dynamic transform's history is kept (before the edge's newest sample): tf2's
/// default cache time, 10 s.
pub const DEFAULT_CACHE_NS: u64 = 10_000_000_000;

/// A rotation whose quaternion norm is within this of 1 is normalised (float32 sources and
/// rounding); a farther one is refused (tf2 too refuses a denormalised quaternion).
pub const QUATERNION_TOLERANCE: f64 = 0.01;

/// QoS of `/tf`, publisher and subscriber, as tf2_ros's: reliable, volatile, keep last 100.
pub const TF_QOS: QosSpec = QosSpec::reliable(100);

/// QoS of a `/tf_static` subscriber, as tf2_ros's: reliable, transient local (so that the
/// static broadcasters' latched transforms reach a node started after them), keep last 100.
pub const TF_STATIC_QOS: QosSpec =
    QosSpec::reliable(100).with_durability(Durability::TransientLocal);

/// At most this many ellipses wait for their transform in [`TfPoses`] (the oldest go first).
pub const MAX_WAITING: usize = 1_000;

/// Errors of the TF buffer. Each names the frames and the stamp.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TfError {
    /// A transform of a `/tf` or `/tf_static` message was not stored.
    #[error("transform {parent} → {child} at {stamp} refused: {reason}")]
    Refused {
        parent: String,
        child: String,
        stamp: Time,
        reason: String,
    },
    /// No transform between the two frames at that stamp.
    #[error("no transform from {source_frame} into {target_frame} at {}: {reason}", Time::from_nanos(*.stamp_ns))]
    Lookup {
        target_frame: String,
        source_frame: String,
        stamp_ns: u64,
        reason: String,
    },
}

/// A frame id as tf2 stores it: without a leading `/` (ROS 1 style names are accepted).
pub fn strip_slash(frame: &str) -> &str {
    frame.trim_start_matches('/')
}

/// The TF tree with its history (see the [module docs](self)).
#[derive(Debug)]
pub struct TfBuffer {
    registry: Registry,
    cache_ns: u64,
    /// The static transforms stored, by child frame (kept by [`TfBuffer::clear_dynamic`]).
    statics: BTreeMap<String, TransformStamped>,
}

impl Default for TfBuffer {
    fn default() -> Self {
        Self::new(DEFAULT_CACHE_NS)
    }
}

impl TfBuffer {
    /// A buffer keeping each dynamic edge's last `cache_ns` of samples.
    pub fn new(cache_ns: u64) -> Self {
        Self {
            registry: Registry::with_max_age(core::time::Duration::from_nanos(cache_ns)),
            cache_ns,
            statics: BTreeMap::new(),
        }
    }

    /// The history kept of each dynamic edge, ns.
    pub fn cache_ns(&self) -> u64 {
        self.cache_ns
    }

    /// Keeps `cache_ns` of history from now on. The buffer's store cannot change its age limit
    /// in place, so this starts the dynamic transforms afresh (the static ones kept).
    pub fn set_cache(&mut self, cache_ns: u64) {
        self.cache_ns = cache_ns;
        self.clear_dynamic();
    }

    /// Forgets every dynamic transform and keeps the static ones, as tf2 does when time jumps
    /// back: the history of the old timeline would refuse the new one's samples (each edge
    /// keeps `cache_ns` before its newest sample).
    pub fn clear_dynamic(&mut self) {
        self.registry = Registry::with_max_age(core::time::Duration::from_nanos(self.cache_ns));
        for t in std::mem::take(&mut self.statics).into_values() {
            // They were accepted before, on their own: they are again.
            let _ = self.add_one(&t, true);
        }
    }

    /// Stores the transforms of a `/tf` message (`is_static: false`) or a `/tf_static` one
    /// (valid at every time). Each transform stands alone: the bad ones are returned, the others
    /// are stored. A frame that moves to another parent is re-parented (its history under the
    /// old one is dropped), as a map switch does in tf2.
    pub fn add(&mut self, msg: &TFMessage, is_static: bool) -> Vec<TfError> {
        let checked = msg
            .transforms
            .iter()
            .map(|t| (t, Self::checked(t, is_static)))
            .collect();
        self.store(checked, is_static)
    }

    /// Stores the transforms [`checked`](Self::checked) accepted; returns the refusals, its
    /// and the store's, in message order.
    fn store(
        &mut self,
        checked: Vec<(&TransformStamped, Result<TfTransform, TfError>)>,
        is_static: bool,
    ) -> Vec<TfError> {
        checked
            .into_iter()
            .filter_map(|(t, c)| c.and_then(|c| self.store_one(t, c, is_static)).err())
            .collect()
    }

    fn add_one(&mut self, t: &TransformStamped, is_static: bool) -> Result<(), TfError> {
        let transform = Self::checked(t, is_static)?;
        self.store_one(t, transform, is_static)
    }

    /// `t` refused by name (the frames, the stamp and why), for a reason of its own.
    fn refusal(t: &TransformStamped, reason: String) -> TfError {
        TfError::Refused {
            parent: strip_slash(&t.header.frame_id).to_owned(),
            child: strip_slash(&t.child_frame_id).to_owned(),
            stamp: t.header.stamp,
            reason,
        }
    }

    /// `t` as the buffer stores it, or why it is refused on its own (frames, quaternion,
    /// stamp, translation), whatever the buffer holds.
    fn checked(t: &TransformStamped, is_static: bool) -> Result<TfTransform, TfError> {
        let parent = strip_slash(&t.header.frame_id);
        let child = strip_slash(&t.child_frame_id);
        let refused = |reason: String| Self::refusal(t, reason);
        if parent.is_empty() || child.is_empty() {
            return Err(refused("empty frame id".into()));
        }
        let q = t.transform.rotation;
        let norm = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt();
        if !norm.is_finite() || (norm - 1.0).abs() > QUATERNION_TOLERANCE {
            return Err(refused(format!(
                "invalid quaternion ({}, {}, {}, {}), norm {norm}",
                q.x, q.y, q.z, q.w
            )));
        }
        let rotation = TfQuaternion::from_wxyz(q.w / norm, q.x / norm, q.y / norm, q.z / norm);
        let v = t.transform.translation;
        let stamp = if is_static {
            Stamp::Static
        } else {
            // tf2 (rclcpp::Time) refuses a negative time too; taken as 0, it would read as
            // time starting over.
            let ns = t
                .header
                .stamp
                .checked_nanos()
                .ok_or_else(|| refused("stamp before the epoch (negative sec)".to_owned()))?;
            Stamp::At(Timestamp::from_nanos(ns))
        };
        TfTransform::new(
            parent,
            child,
            TfVector3::new(v.x, v.y, v.z),
            rotation,
            stamp,
        )
        .map_err(|e| refused(e.to_string()))
    }

    /// Stores `transform` (`t` [`checked`](Self::checked)); refused if the buffer's history
    /// does not take it.
    fn store_one(
        &mut self,
        t: &TransformStamped,
        transform: TfTransform,
        is_static: bool,
    ) -> Result<(), TfError> {
        let refused = |reason: String| Self::refusal(t, reason);
        match self.registry.add_transform(transform.clone()) {
            Ok(()) => Ok(()),
            Err(RegistryError::ReparentingNotSupported { .. }) => self
                .registry
                .reparent_frame(transform)
                .map_err(|e| refused(e.to_string())),
            Err(e) => Err(refused(e.to_string())),
        }?;
        if is_static {
            self.statics
                .insert(strip_slash(&t.child_frame_id).to_owned(), t.clone());
        }
        Ok(())
    }

    /// The transform that maps `source` coordinates into `target` at `stamp_ns` (tf2's
    /// `lookupTransform(target, source, stamp)`): `source`'s origin and axes in `target`.
    pub fn lookup(
        &self,
        target: &str,
        source: &str,
        stamp_ns: u64,
    ) -> Result<msgs::Transform, TfError> {
        let (target, source) = (strip_slash(target), strip_slash(source));
        if target.is_empty() || source.is_empty() {
            return Err(TfError::Lookup {
                target_frame: target.to_owned(),
                source_frame: source.to_owned(),
                stamp_ns,
                reason: "empty frame id (an image without a header frame_id?)".into(),
            });
        }
        let t = self
            .registry
            .get_transform(target, source, Timestamp::from_nanos(stamp_ns))
            .map_err(|e| TfError::Lookup {
                target_frame: target.to_owned(),
                source_frame: source.to_owned(),
                stamp_ns,
                reason: e.to_string(),
            })?;
        let (v, q) = (t.translation(), t.rotation());
        Ok(msgs::Transform {
            translation: msgs::Vector3::new(v.x, v.y, v.z),
            rotation: msgs::Quaternion::new(q.x, q.y, q.z, q.w),
        })
    }

    /// The pose (`X_cam = R X + t`, [`crate::camera::Pose`]) of the camera whose optical frame
    /// is `camera_frame`, in `target_frame`, at `stamp_ns`: the lookup of the camera frame into
    /// the target frame is the camera's pose there, as `/camera/pose` would carry it.
    pub fn camera_pose(
        &self,
        target_frame: &str,
        camera_frame: &str,
        stamp_ns: u64,
    ) -> Result<Pose, TfError> {
        let t = self.lookup(target_frame, camera_frame, stamp_ns)?;
        let pose = msgs::Pose {
            position: msgs::Point::new(t.translation.x, t.translation.y, t.translation.z),
            orientation: t.rotation,
        };
        pose_from_camera_in_target(&pose).map_err(|reason| TfError::Lookup {
            target_frame: strip_slash(target_frame).to_owned(),
            source_frame: strip_slash(camera_frame).to_owned(),
            stamp_ns,
            reason,
        })
    }
}

/// Camera poses from TF for the ellipsoid estimator: each ellipse asks for its image's frame in
/// the target frame at its stamp ([`TfPoses::request`]); the poses come out as soon as the
/// buffer holds the transforms ([`TfPoses::resolve`]), at once or after later `/tf` messages.
#[derive(Debug)]
pub struct TfPoses {
    buffer: TfBuffer,
    target_frame: String,
    /// Frames whose transforms are not stored: the estimator's own output frame, which the node
    /// also receives on `/tf` and which must not feed back into its input.
    ignored_child: Option<String>,
    /// How long a request waits (ns before the newest request).
    wait_ns: u64,
    waiting: BTreeMap<u64, String>,
    last_error: Option<TfError>,
    /// Each dynamic edge's newest stamp, by child frame (an edge going far back is time
    /// starting over).
    newest: BTreeMap<String, u64>,
    /// The last time jump, until taken.
    time_jump: Option<TimeJump>,
}

impl TfPoses {
    /// Poses in `target_frame`; a request waits up to `wait_ns` (stamp time, before the newest
    /// request) for its transforms. The buffer keeps at least tf2's 10 s of history.
    pub fn new(target_frame: &str, wait_ns: u64) -> Self {
        Self {
            buffer: TfBuffer::new(DEFAULT_CACHE_NS.max(wait_ns)),
            target_frame: strip_slash(target_frame).to_owned(),
            ignored_child: None,
            wait_ns,
            waiting: BTreeMap::new(),
            last_error: None,
            newest: BTreeMap::new(),
            time_jump: None,
        }
    }

    /// Changes how long a request waits (`ellipsoid.pose_history` set on a running node), and
    /// with it the time-jump threshold, as the estimator's. A wait longer than the buffer's
    /// history grows the history ([`TfBuffer::set_cache`]: the dynamic transforms start
    /// afresh); the requests waiting keep waiting.
    pub fn set_wait(&mut self, wait_ns: u64) {
        self.wait_ns = wait_ns;
        if wait_ns > self.buffer.cache_ns() {
            self.buffer.set_cache(wait_ns);
        }
    }

    /// How far back a stamp must go to be time starting over: the estimator's rule
    /// ([`time_jump_threshold`]) for requests that wait up to `wait_ns`.
    fn time_jump_ns(&self) -> u64 {
        time_jump_threshold(self.wait_ns)
    }

    /// The last time `/tf`'s stamps went back (and the dynamic transforms were forgotten),
    /// once.
    pub fn take_time_jump(&mut self) -> Option<TimeJump> {
        self.time_jump.take()
    }

    /// Drops the requests of the old timeline: those after `to_ns` by more than the jump
    /// threshold.
    fn forget_requests_after(&mut self, to_ns: u64) {
        let keep = to_ns.saturating_add(self.time_jump_ns());
        self.waiting.retain(|&s, _| s <= keep);
    }

    /// Leaves out transforms whose child is `frame` (the node's own estimate, [`estimate_transform`]).
    pub fn ignoring_child(mut self, frame: &str) -> Self {
        let frame = strip_slash(frame);
        self.ignored_child = (!frame.is_empty()).then(|| frame.to_owned());
        self
    }

    /// The frame the poses are in (and the estimates are published in).
    pub fn target_frame(&self) -> &str {
        &self.target_frame
    }

    /// The buffer.
    pub fn buffer(&self) -> &TfBuffer {
        &self.buffer
    }

    /// Stores a `/tf` or `/tf_static` message; returns the transforms refused.
    ///
    /// A dynamic edge whose stamp goes back by more than the jump threshold (a recording
    /// looped, a simulator restarted; an edge always stamped alike, even 0, never does) makes
    /// the buffer forget every dynamic transform, keeping the static ones, as tf2_ros does on
    /// a jump back in time ([`TfPoses::take_time_jump`]).
    pub fn add(&mut self, msg: &TFMessage, is_static: bool) -> Vec<TfError> {
        // The node's own estimate is left out before anything else: it is the node's output,
        // not a camera pose, and its stamps follow the estimator's timeline (they start over
        // after the estimator's own restart, [`crate::estimator`]), which must not read as the
        // camera's time starting over.
        let kept;
        let msg = match &self.ignored_child {
            Some(own)
                if msg
                    .transforms
                    .iter()
                    .any(|t| strip_slash(&t.child_frame_id) == own) =>
            {
                kept = TFMessage {
                    transforms: msg
                        .transforms
                        .iter()
                        .filter(|t| strip_slash(&t.child_frame_id) != own)
                        .cloned()
                        .collect(),
                };
                &kept
            }
            _ => msg,
        };
        // Each transform is checked before its stamp is followed: one refused (a bad quaternion,
        // a stamp before the epoch) must not read as time starting over, which would drop
        // every dynamic transform.
        let checked: Vec<_> = msg
            .transforms
            .iter()
            .map(|t| (t, TfBuffer::checked(t, is_static)))
            .collect();
        if !is_static {
            self.follow_time(checked.iter().filter(|(_, c)| c.is_ok()).map(|(t, _)| *t));
        }
        self.buffer.store(checked, is_static)
    }

    fn follow_time<'a>(&mut self, transforms: impl Iterator<Item = &'a TransformStamped> + Clone) {
        let threshold = self.time_jump_ns();
        let jump = transforms.clone().find_map(|t| {
            // Checked, so stamped after the epoch.
            let to_ns = t.header.stamp.checked_nanos()?;
            let from_ns = *self.newest.get(strip_slash(&t.child_frame_id))?;
            (to_ns.saturating_add(threshold) < from_ns).then_some(TimeJump { from_ns, to_ns })
        });
        if let Some(jump) = jump {
            self.buffer.clear_dynamic();
            self.newest.clear();
            self.forget_requests_after(jump.to_ns);
            self.last_error = None;
            self.time_jump = Some(jump);
        }
        for t in transforms {
            let Some(stamp) = t.header.stamp.checked_nanos() else {
                continue;
            };
            let newest = self
                .newest
                .entry(strip_slash(&t.child_frame_id).to_owned())
                .or_insert(stamp);
            *newest = (*newest).max(stamp);
        }
    }

    /// Asks for the pose of `camera_frame` (an image's `frame_id`) at `stamp_ns`. A stamp far
    /// before the requests waiting (time starting over) drops them.
    pub fn request(&mut self, stamp_ns: u64, camera_frame: &str) {
        if self
            .waiting
            .keys()
            .next_back()
            .is_some_and(|&newest| stamp_ns.saturating_add(self.time_jump_ns()) < newest)
        {
            self.forget_requests_after(stamp_ns);
        }
        self.waiting
            .insert(stamp_ns, strip_slash(camera_frame).to_owned());
        let newest = self.waiting.keys().next_back().copied().unwrap_or(stamp_ns);
        self.waiting = self.waiting.split_off(&newest.saturating_sub(self.wait_ns));
        while self.waiting.len() > MAX_WAITING {
            self.waiting.pop_first();
        }
    }

    /// The requests the buffer can now answer, oldest first, as (stamp, pose); those it cannot
    /// keep waiting. The last failure is kept for the health report ([`TfPoses::last_error`]).
    pub fn resolve(&mut self) -> Vec<(u64, Pose)> {
        let mut out = Vec::new();
        let mut done = Vec::new();
        for (&stamp, frame) in &self.waiting {
            match self.buffer.camera_pose(&self.target_frame, frame, stamp) {
                Ok(pose) => {
                    out.push((stamp, pose));
                    done.push(stamp);
                }
                Err(e) => self.last_error = Some(e),
            }
        }
        for stamp in done {
            self.waiting.remove(&stamp);
        }
        out
    }

    /// [`TfPoses::resolve`] into the estimator (each pose at its ellipse's stamp); returns the
    /// newest stamp given a pose, if any (the time to triangulate at).
    pub fn resolve_into(&mut self, estimator: &mut EllipsoidEstimator) -> Option<u64> {
        let resolved = self.resolve();
        let newest = resolved.last().map(|&(stamp, _)| stamp);
        for (stamp, pose) in resolved {
            estimator.add_pose(stamp, pose);
        }
        newest
    }

    /// Ellipses still waiting for their transform.
    pub fn waiting_len(&self) -> usize {
        self.waiting.len()
    }

    /// Why the last lookup failed (it may have succeeded later).
    pub fn last_error(&self) -> Option<&TfError> {
        self.last_error.as_ref()
    }
}

/// The ellipsoid estimate as a TF frame: `child_frame` (the target's principal axes, at its
/// centre) in the estimate's frame at its stamp, for RViz's TF display and any node that wants
/// the target's frame through tf2.
pub fn estimate_transform(estimate: &EllipsoidEstimate, child_frame: &str) -> TFMessage {
    let p = estimate.pose;
    TFMessage {
        transforms: vec![TransformStamped {
            header: Header {
                stamp: estimate.header.stamp,
                frame_id: estimate.header.frame_id.clone(),
            },
            child_frame_id: child_frame.to_owned(),
            transform: msgs::Transform {
                translation: msgs::Vector3::new(p.position.x, p.position.y, p.position.z),
                rotation: p.orientation,
            },
        }],
    }
}

/// An image's ellipse (`g`, from `ellipse`) into the estimator, as the node and the replay
/// add it: on the estimator's clock ([`clock_ns`]: a stamp before the epoch is refused), with
/// TF poses (`tf`) the camera's pose at its stamp asked for first, so that the view pairs now
/// or when its transforms come. Returns the stamp (ns), the time to triangulate at.
pub fn add_image_view(
    estimator: &mut EllipsoidEstimator,
    tf: Option<&mut TfPoses>,
    g: Gaussian2,
    ellipse: &msgs::GaussianEllipse,
) -> Result<u64, EstimatorError> {
    let stamp = clock_ns(ellipse.header.stamp)?;
    if let Some(tf) = tf {
        tf.request(stamp, &ellipse.header.frame_id);
        tf.resolve_into(estimator);
    }
    estimator.add_frame_ellipse(stamp, g, ellipse);
    Ok(stamp)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::{Quaternion, Transform};
    use nalgebra::{Point3, Rotation3, UnitQuaternion, Vector3};

    fn edge(
        parent: &str,
        child: &str,
        stamp_ns: u64,
        xyz: [f64; 3],
        q: UnitQuaternion<f64>,
    ) -> TransformStamped {
        TransformStamped {
            header: Header::new(Time::from_nanos(stamp_ns), parent),
            child_frame_id: child.into(),
            transform: Transform {
                translation: msgs::Vector3::new(xyz[0], xyz[1], xyz[2]),
                rotation: Quaternion::new(q.i, q.j, q.k, q.w),
            },
        }
    }

    /// The centre of a transform's child frame in its parent.
    fn origin(t: &msgs::Transform) -> Vector3<f64> {
        Vector3::new(t.translation.x, t.translation.y, t.translation.z)
    }

    fn msg(transforms: Vec<TransformStamped>) -> TFMessage {
        TFMessage { transforms }
    }

    const S: u64 = 1_000_000_000;

    #[test]
    fn a_chain_is_composed_and_interpolated() {
        let mut tf = TfBuffer::default();
        let yaw = |a: f64| UnitQuaternion::from_euler_angles(0.0, 0.0, a);
        // The chaser turns 0.2 rad about z and moves 2 m along x between 10 s and 11 s; the
        // camera is mounted 1 m along the chaser's y axis.
        assert!(
            tf.add(
                &msg(vec![edge(
                    "target",
                    "chaser",
                    10 * S,
                    [-20.0, 0.0, 0.0],
                    yaw(0.0)
                )]),
                false
            )
            .is_empty()
        );
        assert!(
            tf.add(
                &msg(vec![edge(
                    "target",
                    "chaser",
                    11 * S,
                    [-18.0, 0.0, 0.0],
                    yaw(0.2)
                )]),
                false
            )
            .is_empty()
        );
        assert!(
            tf.add(
                &msg(vec![edge(
                    "/chaser",
                    "camera",
                    0,
                    [0.0, 1.0, 0.0],
                    yaw(0.0)
                )]),
                true
            )
            .is_empty()
        );
        let t = tf.lookup("target", "camera", 10 * S + S / 2).unwrap();
        // Halfway: at x = −19 and turned 0.1 rad, so the mount points along (−sin, cos).
        let expected = Vector3::new(-19.0 - 0.1f64.sin(), 0.1f64.cos(), 0.0);
        assert!((origin(&t) - expected).norm() < 1e-12, "{t:?}");
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            t.rotation.w,
            t.rotation.x,
            t.rotation.y,
            t.rotation.z,
        ));
        assert!((q.angle_to(&yaw(0.1))).abs() < 1e-12);
        // The inverse lookup is the inverse transform.
        let back = tf.lookup("camera", "target", 10 * S + S / 2).unwrap();
        let qb = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            back.rotation.w,
            back.rotation.x,
            back.rotation.y,
            back.rotation.z,
        ));
        assert!((qb * expected + origin(&back)).norm() < 1e-12);
    }

    #[test]
    fn no_extrapolation_and_errors_name_the_frames() {
        let mut tf = TfBuffer::default();
        tf.add(
            &msg(vec![edge(
                "target",
                "camera",
                10 * S,
                [1.0, 0.0, 0.0],
                UnitQuaternion::identity(),
            )]),
            false,
        );
        tf.add(
            &msg(vec![edge(
                "target",
                "camera",
                11 * S,
                [2.0, 0.0, 0.0],
                UnitQuaternion::identity(),
            )]),
            false,
        );
        for stamp in [9 * S, 12 * S] {
            let e = tf
                .lookup("target", "camera", stamp)
                .unwrap_err()
                .to_string();
            assert!(e.contains("camera") && e.contains("target"), "{e}");
            assert!(e.contains(&Time::from_nanos(stamp).to_string()), "{e}");
        }
        let e = tf
            .lookup("target", "lidar", 10 * S)
            .unwrap_err()
            .to_string();
        assert!(e.contains("lidar"), "{e}");
        let e = tf.lookup("target", "", 10 * S).unwrap_err().to_string();
        assert!(e.contains("empty frame id"), "{e}");
        // The samples themselves are exact.
        assert_eq!(
            tf.lookup("target", "camera", 11 * S).unwrap().translation.x,
            2.0
        );
    }

    #[test]
    fn bad_transforms_are_refused_by_name_and_the_rest_stored() {
        let mut tf = TfBuffer::default();
        let mut bad_q = edge("target", "a", S, [0.0; 3], UnitQuaternion::identity());
        bad_q.transform.rotation = Quaternion::new(0.0, 0.0, 0.0, 0.5);
        let mut nan = edge("target", "b", S, [0.0; 3], UnitQuaternion::identity());
        nan.transform.translation.y = f64::NAN;
        let empty = edge("", "c", S, [0.0; 3], UnitQuaternion::identity());
        let self_loop = edge("d", "d", S, [0.0; 3], UnitQuaternion::identity());
        // Slightly denormalised (a float32 source): normalised and kept.
        let mut near = edge(
            "target",
            "e",
            S,
            [0.0, 0.0, 3.0],
            UnitQuaternion::identity(),
        );
        near.transform.rotation = Quaternion::new(0.0, 0.0, 0.0, 1.004);
        let errors = tf.add(&msg(vec![bad_q, nan, empty, self_loop, near]), false);
        assert_eq!(errors.len(), 4, "{errors:?}");
        let text: Vec<String> = errors.iter().map(ToString::to_string).collect();
        assert!(
            text[0].contains("target → a") && text[0].contains("quaternion"),
            "{}",
            text[0]
        );
        assert!(text[1].contains("target → b"), "{}", text[1]);
        assert!(text[2].contains("empty frame id"), "{}", text[2]);
        assert!(text[3].contains("d → d"), "{}", text[3]);
        assert!(
            text.iter()
                .all(|t| t.contains(&Time::from_nanos(S).to_string()))
        );
        let kept = tf.lookup("target", "e", S).unwrap();
        assert_eq!(kept.translation.z, 3.0);
        assert_eq!(kept.rotation.w, 1.0);
        // A cycle is refused too.
        let cycle = tf.add(
            &msg(vec![edge(
                "e",
                "target",
                S,
                [0.0; 3],
                UnitQuaternion::identity(),
            )]),
            false,
        );
        assert_eq!(cycle.len(), 1, "{cycle:?}");
    }

    #[test]
    fn a_frame_can_change_parent() {
        let mut tf = TfBuffer::default();
        tf.add(
            &msg(vec![edge(
                "map_a",
                "camera",
                S,
                [1.0, 0.0, 0.0],
                UnitQuaternion::identity(),
            )]),
            false,
        );
        assert!(
            tf.add(
                &msg(vec![edge(
                    "map_b",
                    "camera",
                    2 * S,
                    [5.0, 0.0, 0.0],
                    UnitQuaternion::identity()
                )]),
                false
            )
            .is_empty()
        );
        assert_eq!(
            tf.lookup("map_b", "camera", 2 * S).unwrap().translation.x,
            5.0
        );
        assert!(tf.lookup("map_a", "camera", 2 * S).is_err());
    }

    #[test]
    fn history_is_bounded_by_the_cache_time() {
        let mut tf = TfBuffer::new(2 * S);
        for k in 0..10 {
            tf.add(
                &msg(vec![edge(
                    "target",
                    "camera",
                    k * S,
                    [k as f64, 0.0, 0.0],
                    UnitQuaternion::identity(),
                )]),
                false,
            );
        }
        assert!(tf.lookup("target", "camera", 7 * S).is_ok());
        assert!(tf.lookup("target", "camera", 6 * S).is_err());
    }

    /// A recording played in a loop: `/tf` starts again from its first stamps. tf2_ros clears
    /// its buffer on a jump back in time; so does this one, keeping the static mount, and the
    /// new timeline's poses come out as the first pass's did (the old history would refuse
    /// every sample older than its newest minus the cache time).
    #[test]
    fn time_going_back_forgets_the_dynamic_transforms_and_keeps_the_static_ones() {
        let mut poses = TfPoses::new("target", 2 * S);
        let mount = edge(
            "chaser",
            "camera",
            0,
            [0.0, 0.0, 0.5],
            UnitQuaternion::identity(),
        );
        poses.add(&msg(vec![mount]), true);
        let body = |k: u64| {
            msg(vec![edge(
                "target",
                "chaser",
                k * S,
                [0.0, 0.0, -20.0 + k as f64],
                UnitQuaternion::identity(),
            )])
        };
        // A broadcaster that always stamps alike (even 0) is no jump.
        let fixed = msg(vec![edge(
            "target",
            "beacon",
            0,
            [1.0, 0.0, 0.0],
            UnitQuaternion::identity(),
        )]);
        // Twenty seconds of the body's motion, and an image at 3.5 s.
        let pass = |poses: &mut TfPoses| {
            let mut resolved = Vec::new();
            for k in 0..=20 {
                poses.add(&body(k), false);
                poses.add(&fixed, false);
                if k == 4 {
                    poses.request(3 * S + S / 2, "camera");
                    resolved = poses.resolve();
                }
            }
            resolved
        };
        let first = pass(&mut poses);
        assert_eq!(first.len(), 1);
        assert_eq!(poses.take_time_jump(), None);
        // (Without the restart, 0–4 s are beyond the 10-s history of the newest sample, 20 s.)
        let second = pass(&mut poses);
        assert_eq!(
            poses.take_time_jump(),
            Some(TimeJump {
                from_ns: 20 * S,
                to_ns: 0
            })
        );
        assert_eq!(poses.take_time_jump(), None);
        assert_eq!(second, first);
        // The mount survived: the chain still composes.
        assert!(poses.buffer().lookup("target", "camera", 10 * S).is_ok());
    }

    #[test]
    fn a_request_far_before_the_others_drops_them() {
        let mut poses = TfPoses::new("target", 2 * S);
        poses.request(100 * S, "camera");
        poses.request(100 * S + 1, "camera");
        poses.request(50 * S, "camera");
        assert_eq!(poses.waiting_len(), 1);
        // A late image (less than the threshold back) waits with the others.
        poses.request(50 * S + S, "camera");
        assert_eq!(poses.waiting_len(), 2);
    }

    #[test]
    fn camera_pose_is_the_pose_topic_convention() {
        // A camera at c looking with rotation R_ct (camera → target): the TF lookup of the
        // camera frame into the target frame is exactly the `/camera/pose` message.
        let r_ct = UnitQuaternion::from_euler_angles(0.3, -1.1, 2.0);
        let c = [3.0, -4.0, 12.0];
        let mut tf = TfBuffer::default();
        tf.add(
            &msg(vec![edge("target", "camera_optical", 5 * S, c, r_ct)]),
            false,
        );
        let from_tf = tf.camera_pose("target", "camera_optical", 5 * S).unwrap();
        let from_topic = pose_from_camera_in_target(&msgs::Pose {
            position: msgs::Point::new(c[0], c[1], c[2]),
            orientation: Quaternion::new(r_ct.i, r_ct.j, r_ct.k, r_ct.w),
        })
        .unwrap();
        assert!((from_tf.rotation.matrix() - from_topic.rotation.matrix()).norm() < 1e-15);
        assert!((from_tf.translation - from_topic.translation).norm() < 1e-12);
        // And it maps the camera centre to the origin of the camera frame.
        let centre = Point3::new(c[0], c[1], c[2]);
        assert!((from_tf.rotation * centre.coords + from_tf.translation).norm() < 1e-12);
        let _: Rotation3<f64> = from_tf.rotation;
    }

    #[test]
    fn a_longer_wait_set_at_run_time_keeps_the_requests_longer() {
        let camera = |t| {
            msg(vec![edge(
                "target",
                "camera",
                t,
                [0.0, 0.0, -20.0],
                UnitQuaternion::identity(),
            )])
        };
        let mut poses = TfPoses::new("target", 2 * S);
        poses.request(10 * S, "camera");
        // An image 3 s later: the first request has waited longer than 2 s and goes.
        poses.request(13 * S, "camera");
        assert_eq!(poses.waiting_len(), 1);
        poses.set_wait(5 * S);
        poses.request(14 * S, "camera");
        poses.request(18 * S, "camera");
        assert_eq!(poses.waiting_len(), 3, "14 s, 18 s and 13 s all within 5 s");
        // Time going back by 4 s is no jump under a 5 s wait (it was under 2 s).
        poses.add(&camera(20 * S), false);
        poses.add(&camera(16 * S), false);
        assert_eq!(poses.take_time_jump(), None);
        // Longer than the buffer's history: it grows, and keeps what is added after.
        poses.set_wait(30 * S);
        assert_eq!(poses.buffer().cache_ns(), 30 * S);
        poses.add(&camera(13 * S), false);
        poses.add(&camera(19 * S), false);
        let resolved: Vec<u64> = poses.resolve().into_iter().map(|(t, _)| t).collect();
        assert_eq!(resolved, vec![13 * S, 14 * S, 18 * S]);
    }

    #[test]
    fn requests_wait_for_their_transforms() {
        let mut poses = TfPoses::new("target", 2 * S).ignoring_child("gaussloc_target");
        poses.add(
            &msg(vec![edge(
                "chaser",
                "camera",
                0,
                [0.0, 0.0, 0.5],
                UnitQuaternion::identity(),
            )]),
            true,
        );
        poses.add(
            &msg(vec![edge(
                "target",
                "chaser",
                10 * S,
                [0.0, 0.0, -20.0],
                UnitQuaternion::identity(),
            )]),
            false,
        );
        // An image at 10.5 s: the chaser's pose after it has not arrived yet.
        poses.request(10 * S + S / 2, "camera");
        assert!(poses.resolve().is_empty());
        assert_eq!(poses.waiting_len(), 1);
        let e = poses.last_error().unwrap().to_string();
        assert!(e.contains("camera") && e.contains("target"), "{e}");
        // Our own output frame is not stored (it would feed back).
        poses.add(
            &msg(vec![edge(
                "target",
                "gaussloc_target",
                11 * S,
                [0.0; 3],
                UnitQuaternion::identity(),
            )]),
            false,
        );
        assert!(
            poses
                .buffer()
                .lookup("target", "gaussloc_target", 11 * S)
                .is_err()
        );
        // Nor is its stamp followed: the next estimate may be stamped seconds earlier (the
        // newest of the views it chose), which is no time jump.
        poses.add(
            &msg(vec![edge(
                "target",
                "gaussloc_target",
                S,
                [0.0; 3],
                UnitQuaternion::identity(),
            )]),
            false,
        );
        assert_eq!(poses.take_time_jump(), None);
        assert_eq!(poses.waiting_len(), 1);
        poses.add(
            &msg(vec![edge(
                "target",
                "chaser",
                11 * S,
                [0.0, 0.0, -18.0],
                UnitQuaternion::identity(),
            )]),
            false,
        );
        let out = poses.resolve();
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].0, 10 * S + S / 2);
        // The camera at z = −19 + 0.5 in the target frame: X_cam = X − c.
        assert!((out[0].1.translation - Vector3::new(0.0, 0.0, 18.5)).norm() < 1e-12);
        assert_eq!(poses.waiting_len(), 0);
        // Requests older than the wait before the newest are given up.
        poses.request(20 * S, "camera");
        poses.request(30 * S, "camera");
        assert_eq!(poses.waiting_len(), 1);
    }

    /// A transform stamped before the epoch is refused by name (tf2 refuses a negative time
    /// too), and no refused transform's stamp is followed. Before, a refused transform stamped
    /// 0 (or before the epoch, taken as 0) read as time starting over, which dropped the whole
    /// dynamic history and the requests waiting.
    #[test]
    fn a_stamp_before_the_epoch_is_refused_and_is_no_time_jump() {
        let mut poses = TfPoses::new("target", 2 * S);
        let at = |stamp_ns| {
            msg(vec![edge(
                "target",
                "camera",
                stamp_ns,
                [0.0, 0.0, -20.0],
                UnitQuaternion::identity(),
            )])
        };
        assert!(poses.add(&at(100 * S), false).is_empty());
        poses.request(100 * S + S / 2, "camera");
        let mut negative = at(0);
        negative.transforms[0].header.stamp = Time::new(-3, 0);
        let refused = poses.add(&negative, false);
        assert_eq!(refused.len(), 1);
        let e = refused[0].to_string();
        assert!(
            e.contains("before the epoch") && e.contains("-3 s + 0 ns"),
            "{e}"
        );
        assert_eq!(poses.take_time_jump(), None);
        // Nor is any other transform refused on its own (here a zero quaternion stamped 0): its
        // stamp is not followed.
        let mut zero = at(0);
        zero.transforms[0].transform.rotation = Quaternion::new(0.0, 0.0, 0.0, 0.0);
        assert_eq!(poses.add(&zero, false).len(), 1);
        assert_eq!(poses.take_time_jump(), None);
        assert_eq!(poses.waiting_len(), 1);
        assert!(poses.buffer().lookup("target", "camera", 100 * S).is_ok());
        // The request is answered by the next transform, as if the bad one never came.
        assert!(poses.add(&at(101 * S), false).is_empty());
        assert_eq!(poses.resolve().len(), 1);
    }

    #[test]
    fn the_estimate_becomes_a_tf_frame() {
        let mut e = EllipsoidEstimate {
            header: Header::new(Time::new(7, 5), "target"),
            ..Default::default()
        };
        e.pose.position = msgs::Point::new(0.1, 0.2, 0.3);
        e.pose.orientation = Quaternion::new(0.0, 0.0, 1.0, 0.0);
        let m = estimate_transform(&e, "gaussloc_target");
        assert_eq!(m.transforms.len(), 1);
        let t = &m.transforms[0];
        assert_eq!(
            (t.header.frame_id.as_str(), t.child_frame_id.as_str()),
            ("target", "gaussloc_target")
        );
        assert_eq!(t.header.stamp, Time::new(7, 5));
        assert_eq!(origin(&t.transform), Vector3::new(0.1, 0.2, 0.3));
        assert_eq!(t.transform.rotation, e.pose.orientation);
    }
}
