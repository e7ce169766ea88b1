//! `gaussloc_msgs`: our own ROS 2 interface package, defined by the `.msg` files in the
//! repository's `msg/msg/` folder (which are the definitions returned here, verbatim).

use serde::{Deserialize, Serialize};

use super::{Header, Pose, Vector3, ros_message};

/// `gaussloc_msgs/msg/GaussianEllipse`: the 2-D Gaussian `N(mean, covariance)` of the target in
/// one image and its 1-σ ellipse.
///
/// Pixel coordinates of the source image: origin at the centre of the top-left pixel, x right,
/// y down. See `msg/msg/GaussianEllipse.msg` for the authoritative field documentation.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct GaussianEllipse {
    /// The source image's header, unchanged.
    pub header: Header,
    /// Mean `[x, y]`, px.
    pub mean: [f64; 2],
    /// Covariance, row-major 2×2 `[xx, xy, yx, yy]`, px².
    pub covariance: [f64; 4],
    /// Semi-major axis of the 1-σ contour, px.
    pub semi_major: f64,
    /// Semi-minor axis of the 1-σ contour, px.
    pub semi_minor: f64,
    /// Angle of the major axis from +x towards +y, rad, in (−π/2, π/2].
    pub angle: f64,
    /// `1 − JS(heatmap ‖ fitted Gaussian) / ln 2`, in `[0, 1]`; 1 for ground truth.
    pub confidence: f64,
    /// Whether the ellipse's bounding box leaves the image.
    pub truncated: bool,
    /// Source image width, px.
    pub image_width: u32,
    /// Source image height, px.
    pub image_height: u32,
}

ros_message!(
    GaussianEllipse,
    "gaussloc_msgs/msg/GaussianEllipse",
    "../../msg/msg/GaussianEllipse.msg",
    [Header],
    |m| 128 + m.header.frame_id.len()
);

impl GaussianEllipse {
    /// Builds the message from a Gaussian, deriving the 1-σ ellipse (`semi_major`,
    /// `semi_minor`, `angle`) from the eigen-decomposition of the covariance and `truncated`
    /// from its bounding box (half-extents `√Σxx`, `√Σyy`) against the image, which spans
    /// `[-0.5, width - 0.5] × [-0.5, height - 0.5]` in these coordinates.
    ///
    /// The off-diagonal is taken as the mean of `covariance[1]` and `covariance[2]`; negative
    /// eigenvalues (an invalid covariance) give a zero axis.
    ///
    /// ```
    /// # use gaussloc::msgs::{GaussianEllipse, Header};
    /// let e = GaussianEllipse::from_gaussian(
    ///     Header::default(), [100.0, 50.0], [16.0, 0.0, 0.0, 4.0], 1.0, 640, 480);
    /// assert_eq!((e.semi_major, e.semi_minor, e.angle), (4.0, 2.0, 0.0));
    /// assert!(!e.truncated);
    /// let rotated = GaussianEllipse::from_gaussian(
    ///     Header::default(), [100.0, 50.0], [4.0, 0.0, 0.0, 16.0], 1.0, 640, 480);
    /// assert!((rotated.angle - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    /// ```
    pub fn from_gaussian(
        header: Header,
        mean: [f64; 2],
        covariance: [f64; 4],
        confidence: f64,
        image_width: u32,
        image_height: u32,
    ) -> Self {
        let (a, b, c) = (
            covariance[0],
            0.5 * (covariance[1] + covariance[2]),
            covariance[3],
        );
        let half_trace = 0.5 * (a + c);
        let radius = (0.25 * (a - c) * (a - c) + b * b).sqrt();
        let semi_major = (half_trace + radius).max(0.0).sqrt();
        let semi_minor = (half_trace - radius).max(0.0).sqrt();
        let mut angle = 0.5 * (2.0 * b).atan2(a - c);
        if angle <= -std::f64::consts::FRAC_PI_2 {
            angle += std::f64::consts::PI;
        }
        let (hx, hy) = (a.max(0.0).sqrt(), c.max(0.0).sqrt());
        let (w, h) = (f64::from(image_width), f64::from(image_height));
        let truncated = mean[0] - hx < -0.5
            || mean[0] + hx > w - 0.5
            || mean[1] - hy < -0.5
            || mean[1] + hy > h - 0.5;
        Self {
            header,
            mean,
            covariance,
            semi_major,
            semi_minor,
            angle,
            confidence,
            truncated,
            image_width,
            image_height,
        }
    }
}

/// `gaussloc_msgs/msg/EllipsoidEstimate`: a 3-D ellipsoid of the target triangulated from the
/// ellipses of several views.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct EllipsoidEstimate {
    /// Frame of the estimate (= frame of the camera poses); stamp of the newest view in the
    /// window when the estimate was made (it increases from estimate to estimate, and starts
    /// over only when the estimator does: time going back, a reset).
    pub header: Header,
    /// Centre (m) and orientation of the principal axes: the rotation's columns are the
    /// directions of `semi_axes.x`, `.y`, `.z`.
    pub pose: Pose,
    /// Semi-axis lengths, m.
    pub semi_axes: Vector3,
    /// Number of views used.
    pub num_views: u32,
    /// Covariance of the centre, row-major 3×3, m²; element 0 is −1 when unknown.
    pub position_covariance: [f64; 9],
    /// Covariance of the orientation (rotation vector about the header frame's axes, applied
    /// from the left), row-major 3×3, rad²; element 0 is −1 when unknown.
    pub orientation_covariance: [f64; 9],
    /// RMS per-view residual, px.
    pub residual: f64,
    /// Widest angle between the viewing directions used, rad.
    pub baseline_angle: f64,
}

ros_message!(
    EllipsoidEstimate,
    "gaussloc_msgs/msg/EllipsoidEstimate",
    "../../msg/msg/EllipsoidEstimate.msg",
    [Header, Pose, Vector3],
    |m| 256 + m.header.frame_id.len()
);
