//! `geometry_msgs`: [`Point`], [`Quaternion`], [`Pose`], [`PoseStamped`],
//! [`PoseWithCovariance`], [`PoseWithCovarianceStamped`], [`Vector3`], [`Transform`] and
//! [`TransformStamped`].

use serde::{Deserialize, Serialize};
use serde_big_array::BigArray;

use super::{Header, ros_message};

/// `geometry_msgs/msg/Point`: a position, m.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Point {
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// z, m.
    pub z: f64,
}

ros_message!(
    Point,
    "geometry_msgs/msg/Point",
    "definitions/geometry_msgs__Point.msg",
    []
);

impl Point {
    /// Creates a point.
    pub const fn new(x: f64, y: f64, z: f64) -> Self {
        Self { x, y, z }
    }
}

/// `geometry_msgs/msg/Quaternion`: an orientation as a unit quaternion `(x, y, z, w)`, `w`
/// the scalar part. The default is the identity (`w = 1`), as in the `.msg` defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// Vector part, x.
    pub x: f64,
    /// Vector part, y.
    pub y: f64,
    /// Vector part, z.
    pub z: f64,
    /// Scalar part.
    pub w: f64,
}

ros_message!(
    Quaternion,
    "geometry_msgs/msg/Quaternion",
    "definitions/geometry_msgs__Quaternion.msg",
    []
);

impl Quaternion {
    /// The identity rotation.
    pub const IDENTITY: Self = Self::new(0.0, 0.0, 0.0, 1.0);

    /// Creates a quaternion from its vector part and scalar part.
    pub const fn new(x: f64, y: f64, z: f64, w: f64) -> Self {
        Self { x, y, z, w }
    }
}

impl Default for Quaternion {
    /// The identity rotation.
    ///
    /// ```
    /// # use gaussloc::msgs::Quaternion;
    /// assert_eq!(Quaternion::default().w, 1.0);
    /// ```
    fn default() -> Self {
        Self::IDENTITY
    }
}

/// `geometry_msgs/msg/Pose`: a position and an orientation.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose {
    /// Position, m.
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}

ros_message!(
    Pose,
    "geometry_msgs/msg/Pose",
    "definitions/geometry_msgs__Pose.msg",
    [Point, Quaternion]
);

/// `geometry_msgs/msg/PoseStamped`: a pose with a frame and a time.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseStamped {
    /// Frame the pose is expressed in and its time.
    pub header: Header,
    /// The pose.
    pub pose: Pose,
}

ros_message!(
    PoseStamped,
    "geometry_msgs/msg/PoseStamped",
    "definitions/geometry_msgs__PoseStamped.msg",
    [Header, Pose]
);

/// `geometry_msgs/msg/PoseWithCovariance`: a pose and its 6×6 covariance.
///
/// The covariance is row-major over `(x, y, z, rotation about X, rotation about Y, rotation
/// about Z)`, the rotations about the fixed axes of the header's frame (a small rotation
/// vector `ω` applied from the left: `exp([ω]ₓ) R`); m², m·rad, rad².
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    /// The pose.
    pub pose: Pose,
    /// Row-major 6×6 covariance of `(x, y, z, rot_x, rot_y, rot_z)`.
    #[serde(with = "BigArray")]
    pub covariance: [f64; 36],
}

ros_message!(
    PoseWithCovariance,
    "geometry_msgs/msg/PoseWithCovariance",
    "definitions/geometry_msgs__PoseWithCovariance.msg",
    [Pose]
);

impl Default for PoseWithCovariance {
    /// The identity pose with an all-zero covariance (as a default-constructed ROS message).
    fn default() -> Self {
        Self {
            pose: Pose::default(),
            covariance: [0.0; 36],
        }
    }
}

/// `geometry_msgs/msg/PoseWithCovarianceStamped`: a pose with its covariance, a frame and a
/// time (what `robot_localization`-style filters take as a pose measurement, and what RViz
/// draws with its covariance ellipsoids).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseWithCovarianceStamped {
    /// Frame the pose is expressed in and its time.
    pub header: Header,
    /// The pose and its covariance.
    pub pose: PoseWithCovariance,
}

ros_message!(
    PoseWithCovarianceStamped,
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "definitions/geometry_msgs__PoseWithCovarianceStamped.msg",
    [Header, PoseWithCovariance],
    |m| 368 + m.header.frame_id.len()
);

/// `geometry_msgs/msg/Vector3`: a free vector (units depend on the field: m, m/s, …).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Vector3 {
    /// x component.
    pub x: f64,
    /// y component.
    pub y: f64,
    /// z component.
    pub z: f64,
}

ros_message!(
    Vector3,
    "geometry_msgs/msg/Vector3",
    "definitions/geometry_msgs__Vector3.msg",
    []
);

impl Vector3 {
    /// Creates a vector.
    pub const fn new(x: f64, y: f64, z: f64) -> Self {
        Self { x, y, z }
    }
}

/// `geometry_msgs/msg/Transform`: a rigid transform, the child frame's origin (`translation`)
/// and axes (`rotation`) in the parent frame: it maps child coordinates into the parent's.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Transform {
    /// The child frame's origin in the parent frame, m.
    pub translation: Vector3,
    /// The child frame's orientation in the parent frame (child → parent).
    pub rotation: Quaternion,
}

ros_message!(
    Transform,
    "geometry_msgs/msg/Transform",
    "definitions/geometry_msgs__Transform.msg",
    [Vector3, Quaternion]
);

/// `geometry_msgs/msg/TransformStamped`: a [`Transform`] from `header.frame_id` (parent) to
/// `child_frame_id` at `header.stamp`, the element of a TF tree.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TransformStamped {
    /// The parent frame and the time.
    pub header: Header,
    /// The child frame.
    pub child_frame_id: String,
    /// The child frame in the parent frame.
    pub transform: Transform,
}

ros_message!(
    TransformStamped,
    "geometry_msgs/msg/TransformStamped",
    "definitions/geometry_msgs__TransformStamped.msg",
    [Header, Transform],
    |m| 80 + m.header.frame_id.len() + m.child_frame_id.len()
);
