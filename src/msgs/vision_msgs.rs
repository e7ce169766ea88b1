//! `vision_msgs` (4.x, Humble and later): [`Detection2DArray`] and what it is made of — the
//! ROS message for detections that trackers, fusion nodes and perception tooling read.
//!
//! [`Detection2DArray::from_ellipse`] states the node's ellipse in its terms: the hypothesis
//! carries the mean `μ` with the covariance of its error (the part a tracker or filter fuses:
//! [`crate::calibration::CentreUncertainty`]), the bounding box is the 1-σ ellipse's own
//! rotated box (the spread `Σ`).

use serde::{Deserialize, Serialize};

use super::{GaussianEllipse, Header, Point, Pose, PoseWithCovariance, Quaternion, ros_message};

/// `vision_msgs/msg/Point2D`: a point in an image, px.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Point2D {
    /// Column, px.
    pub x: f64,
    /// Row, px.
    pub y: f64,
}

ros_message!(
    Point2D,
    "vision_msgs/msg/Point2D",
    "definitions/vision_msgs__Point2D.msg",
    []
);

/// `vision_msgs/msg/Pose2D`: a position in an image and an angle.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose2D {
    /// Position, px.
    pub position: Point2D,
    /// Angle, rad.
    pub theta: f64,
}

ros_message!(
    Pose2D,
    "vision_msgs/msg/Pose2D",
    "definitions/vision_msgs__Pose2D.msg",
    [Point2D]
);

/// `vision_msgs/msg/BoundingBox2D`: a box that may be rotated about its centre, px.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct BoundingBox2D {
    /// Centre, and the rotation of the box's x side from the image's x axis.
    pub center: Pose2D,
    /// Full size along the box's own x, px.
    pub size_x: f64,
    /// Full size along the box's own y, px.
    pub size_y: f64,
}

ros_message!(
    BoundingBox2D,
    "vision_msgs/msg/BoundingBox2D",
    "definitions/vision_msgs__BoundingBox2D.msg",
    [Pose2D]
);

/// `vision_msgs/msg/ObjectHypothesis`: a class and its score.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ObjectHypothesis {
    /// The class (free text, or an id a `VisionInfo` database resolves).
    pub class_id: String,
    /// Its score, conventionally in `[0, 1]`.
    pub score: f64,
}

ros_message!(
    ObjectHypothesis,
    "vision_msgs/msg/ObjectHypothesis",
    "definitions/vision_msgs__ObjectHypothesis.msg",
    [],
    |m| 16 + m.class_id.len()
);

/// `vision_msgs/msg/ObjectHypothesisWithPose`: a hypothesis and where it is, with covariance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectHypothesisWithPose {
    /// The class and score.
    pub hypothesis: ObjectHypothesis,
    /// Where the object is, with the covariance (for a 2-D detection: in pixels).
    pub pose: PoseWithCovariance,
}

impl Default for ObjectHypothesisWithPose {
    fn default() -> Self {
        Self {
            hypothesis: ObjectHypothesis::default(),
            pose: PoseWithCovariance {
                pose: Pose::default(),
                covariance: [0.0; 36],
            },
        }
    }
}

ros_message!(
    ObjectHypothesisWithPose,
    "vision_msgs/msg/ObjectHypothesisWithPose",
    "definitions/vision_msgs__ObjectHypothesisWithPose.msg",
    [ObjectHypothesis, PoseWithCovariance],
    |m| 360 + m.hypothesis.class_id.len()
);

/// `vision_msgs/msg/Detection2D`: one detection in an image.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Detection2D {
    /// The image's header.
    pub header: Header,
    /// The class hypotheses, each with its position.
    pub results: Vec<ObjectHypothesisWithPose>,
    /// The box around it.
    pub bbox: BoundingBox2D,
    /// A tracking id (empty: none).
    pub id: String,
}

ros_message!(
    Detection2D,
    "vision_msgs/msg/Detection2D",
    "definitions/vision_msgs__Detection2D.msg",
    [Header, ObjectHypothesisWithPose, BoundingBox2D],
    |m| 96 + m.header.frame_id.len() + m.id.len() + 400 * m.results.len()
);

/// `vision_msgs/msg/Detection2DArray`: the detections of one image.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Detection2DArray {
    /// The image's header.
    pub header: Header,
    /// The detections.
    pub detections: Vec<Detection2D>,
}

ros_message!(
    Detection2DArray,
    "vision_msgs/msg/Detection2DArray",
    "definitions/vision_msgs__Detection2DArray.msg",
    [Header, Detection2D],
    |m| 16
        + m.header.frame_id.len()
        + m.detections
            .iter()
            .map(super::RosMessage::encoded_size_hint)
            .sum::<usize>()
);

impl Detection2DArray {
    /// The ellipse as one detection of class `class_id`, with the image's header:
    ///
    /// * the hypothesis: `score` = the ellipse's `confidence` (NaN when not computed), and the
    ///   pose = the mean `(μx, μy, 0)` in source pixels (origin at the top-left pixel's centre,
    ///   as [`GaussianEllipse`]'s) turned by the major axis' angle about z, with
    ///   `centre_covariance` (row-major 2×2, px²: the uncertainty of `μ`,
    ///   [`crate::pipeline::FrameResult::centre_covariance`]) in the x–y block of the 6×6
    ///   covariance and [`crate::estimator::UNKNOWN_VARIANCE`] on the diagonal of the rest (z and
    ///   the rotations: `PoseWithCovariance` has no "unknown");
    /// * the box: centred on `μ`, turned by the angle, `2a × 2b` (the 1-σ ellipse's box).
    ///
    /// ```
    /// use gaussloc::msgs::{Detection2DArray, GaussianEllipse, Header};
    ///
    /// let e = GaussianEllipse::from_gaussian(Header::default(), [240.0, 150.0], [64.0, 0.0, 0.0, 16.0], 0.9, 480, 300);
    /// let d = &Detection2DArray::from_ellipse(&e, [4.0, 0.5, 0.5, 2.0], "target").detections[0];
    /// assert_eq!((d.bbox.size_x, d.bbox.size_y), (16.0, 8.0));
    /// let h = &d.results[0];
    /// assert_eq!((h.hypothesis.class_id.as_str(), h.hypothesis.score), ("target", 0.9));
    /// assert_eq!((h.pose.covariance[0], h.pose.covariance[1], h.pose.covariance[7]), (4.0, 0.5, 2.0));
    /// ```
    pub fn from_ellipse(e: &GaussianEllipse, centre_covariance: [f64; 4], class_id: &str) -> Self {
        let [xx, xy, yx, yy] = centre_covariance;
        let mut covariance = [0.0; 36];
        for k in 2..6 {
            covariance[7 * k] = crate::estimator::UNKNOWN_VARIANCE;
        }
        (covariance[0], covariance[1], covariance[6], covariance[7]) = (xx, xy, yx, yy);
        let (s, c) = (e.angle / 2.0).sin_cos();
        let pose = Pose {
            position: Point::new(e.mean[0], e.mean[1], 0.0),
            orientation: Quaternion::new(0.0, 0.0, s, c),
        };
        let detection = Detection2D {
            header: e.header.clone(),
            results: vec![ObjectHypothesisWithPose {
                hypothesis: ObjectHypothesis {
                    class_id: class_id.to_owned(),
                    score: e.confidence,
                },
                pose: PoseWithCovariance { pose, covariance },
            }],
            bbox: BoundingBox2D {
                center: Pose2D {
                    position: Point2D {
                        x: e.mean[0],
                        y: e.mean[1],
                    },
                    theta: e.angle,
                },
                size_x: 2.0 * e.semi_major,
                size_y: 2.0 * e.semi_minor,
            },
            id: String::new(),
        };
        Self {
            header: e.header.clone(),
            detections: vec![detection],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::Time;

    #[test]
    fn the_detection_is_the_ellipse() {
        // A tilted ellipse: Σ with eigenvalues 100 and 25 along 30°.
        let (s, c) = (30f64.to_radians()).sin_cos();
        let (l1, l2) = (100.0, 25.0);
        let cov = [
            l1 * c * c + l2 * s * s,
            (l1 - l2) * s * c,
            (l1 - l2) * s * c,
            l1 * s * s + l2 * c * c,
        ];
        let header = Header::new(Time::new(5, 6), "camera_optical");
        let e = GaussianEllipse::from_gaussian(header.clone(), [100.0, 80.0], cov, 0.75, 480, 300);
        let centre = [4.0, 1.0, 1.0, 2.0];
        let a = Detection2DArray::from_ellipse(&e, centre, "tango");
        assert_eq!(a.header, header);
        assert_eq!(a.detections.len(), 1);
        let d = &a.detections[0];
        assert_eq!((&d.header, d.id.as_str()), (&header, ""));
        assert!((d.bbox.size_x - 20.0).abs() < 1e-9 && (d.bbox.size_y - 10.0).abs() < 1e-9);
        assert!((d.bbox.center.theta - 30f64.to_radians()).abs() < 1e-12);
        assert_eq!(
            (d.bbox.center.position.x, d.bbox.center.position.y),
            (100.0, 80.0)
        );
        let h = &d.results[0];
        assert_eq!(h.hypothesis.class_id, "tango");
        assert_eq!(h.hypothesis.score, 0.75);
        let p = h.pose.pose;
        assert_eq!(
            (p.position.x, p.position.y, p.position.z),
            (100.0, 80.0, 0.0)
        );
        // The orientation is the major axis' angle about z.
        let yaw = 2.0 * p.orientation.z.atan2(p.orientation.w);
        assert!((yaw - e.angle).abs() < 1e-12);
        let cv = h.pose.covariance;
        assert_eq!([cv[0], cv[1], cv[6], cv[7]], centre);
        for k in 2..6 {
            assert_eq!(cv[7 * k], crate::estimator::UNKNOWN_VARIANCE);
        }
        let off_diagonal_elsewhere = (0..36)
            .filter(|&i| ![0, 1, 6, 7].contains(&i) && i % 7 != 0)
            .all(|i| cv[i] == 0.0);
        assert!(off_diagonal_elsewhere);
    }
}
