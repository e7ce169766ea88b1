//! Pinhole cameras, OpenCV lens distortion and rigid poses.
//!
//! Conventions used throughout the crate:
//! - A [`Pose`] maps world (target body) points into the camera frame: `X_cam = R·X_world + t`.
//!   The camera frame is the optical frame: z forward, x right, y down.
//! - Pixel coordinates have their origin at the **centre** of the top-left pixel, x right, y down.
//! - SPEED / SPEED+ give the pose as a scalar-first quaternion `q` and a translation `r` with
//!   `X_cam = dcm(q)ᵀ·X_body + r`, so `P = K [dcm(q)ᵀ | r]` ([`Pose::from_speed`]).

use nalgebra::{
    Matrix3, Matrix3x4, Point2, Point3, Quaternion, Rotation3, UnitQuaternion, Vector3,
};
use serde::{Deserialize, Serialize};

/// Errors from camera and pose construction.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
    #[error("quaternion has zero norm")]
    ZeroQuaternion,
    #[error("invalid intrinsics: {0}")]
    InvalidIntrinsics(String),
    #[error("point is behind the camera (depth {0})")]
    BehindCamera(f64),
}

/// OpenCV's 5-coefficient ("plumb_bob") radial-tangential distortion, in OpenCV's order
/// `(k1, k2, p1, p2, k3)`, acting on normalised image coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Distortion {
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
    pub k3: f64,
}

impl Distortion {
    /// From OpenCV's coefficient order `[k1, k2, p1, p2, k3]`.
    pub fn from_opencv(d: [f64; 5]) -> Self {
        Self {
            k1: d[0],
            k2: d[1],
            p1: d[2],
            p2: d[3],
            k3: d[4],
        }
    }

    /// The coefficients in OpenCV's order.
    pub fn to_opencv(&self) -> [f64; 5] {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
    }

    /// True when every coefficient is zero (a pure pinhole).
    pub fn is_zero(&self) -> bool {
        self.to_opencv().iter().all(|&c| c == 0.0)
    }

    /// Distorts a normalised point `(x, y) = (X/Z, Y/Z)` (OpenCV `projectPoints` model).
    pub fn distort(&self, p: Point2<f64>) -> Point2<f64> {
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
        Point2::new(xd, yd)
    }

    /// Inverts [`Distortion::distort`] by fixed-point iteration (as OpenCV's `undistortPoints`),
    /// run to convergence (|Δ| < 1e-14) or 100 iterations.
    pub fn undistort(&self, pd: Point2<f64>) -> Point2<f64> {
        let mut p = pd;
        for _ in 0..100 {
            let (x, y) = (p.x, p.y);
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
            let dx = 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
            let dy = self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
            let next = Point2::new((pd.x - dx) / radial, (pd.y - dy) / radial);
            let step = (next - p).norm();
            p = next;
            if step < 1e-14 {
                break;
            }
        }
        p
    }
}

/// A pinhole camera with optional lens distortion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Intrinsic matrix `K` (row-major in serde form).
    pub k: Matrix3<f64>,
    /// Lens distortion; `None` for a pure pinhole.
    pub distortion: Option<Distortion>,
}

impl Camera {
    /// A pinhole camera `K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`.
    pub fn pinhole(
        width: u32,
        height: u32,
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
    ) -> Result<Self, CameraError> {
        let k = Matrix3::new(fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0);
        Self::new(width, height, k, None)
    }

    /// Validates and builds a camera.
    pub fn new(
        width: u32,
        height: u32,
        k: Matrix3<f64>,
        distortion: Option<Distortion>,
    ) -> Result<Self, CameraError> {
        if k.iter().any(|v| !v.is_finite()) {
            return Err(CameraError::NonFinite("camera matrix"));
        }
        if let Some(d) = &distortion
            && d.to_opencv().iter().any(|v| !v.is_finite())
        {
            return Err(CameraError::NonFinite("distortion coefficients"));
        }
        if width == 0 || height == 0 {
            return Err(CameraError::InvalidIntrinsics(format!(
                "image size {width}x{height}"
            )));
        }
        if k[(0, 0)] <= 0.0 || k[(1, 1)] <= 0.0 {
            return Err(CameraError::InvalidIntrinsics(format!(
                "focal lengths must be positive (fx={}, fy={})",
                k[(0, 0)],
                k[(1, 1)]
            )));
        }
        if k[(1, 0)] != 0.0 || k[(2, 0)] != 0.0 || k[(2, 1)] != 0.0 || k[(2, 2)] != 1.0 {
            return Err(CameraError::InvalidIntrinsics(
                "K must be upper triangular with K[2][2] = 1".into(),
            ));
        }
        let distortion = distortion.filter(|d| !d.is_zero());
        Ok(Self {
            width,
            height,
            k,
            distortion,
        })
    }

    /// The SPEED camera: f = 17.6 mm, 5.86 µm pixels, 1920×1200, no distortion.
    pub fn speed() -> Self {
        let f = 0.0176 / 5.86e-6;
        Self::pinhole(1920, 1200, f, f, 960.0, 600.0).expect("constant intrinsics are valid")
    }

    /// The SPEED+ camera (`camera.json` of SPEED+), with its distortion.
    pub fn speed_plus() -> Self {
        let k = Matrix3::new(
            2988.5795163815555,
            0.0,
            960.0,
            0.0,
            2988.3401159176124,
            600.0,
            0.0,
            0.0,
            1.0,
        );
        let d = Distortion::from_opencv([
            -0.22383016606510672,
            0.514_097_970_891_063_8,
            -0.000_664_996_119_983_406_6,
            -0.00021404771667484594,
            -0.13124227429077406,
        ]);
        Self::new(1920, 1200, k, Some(d)).expect("constant intrinsics are valid")
    }

    /// The same camera for images resized by `scale` (e.g. 0.5 for 960×600 from 1920×1200).
    ///
    /// Pixel centres scale about the image corner: a continuous coordinate `u = x + 0.5` maps to
    /// `scale·u`, so `c' = scale·(c + 0.5) − 0.5` and `f' = scale·f`. Distortion acts on
    /// normalised coordinates and is unchanged.
    pub fn scaled(&self, scale: f64) -> Result<Self, CameraError> {
        if !(scale.is_finite() && scale > 0.0) {
            return Err(CameraError::InvalidIntrinsics(format!("scale {scale}")));
        }
        let w = (self.width as f64 * scale).round() as u32;
        let h = (self.height as f64 * scale).round() as u32;
        let sx = w as f64 / self.width as f64;
        let sy = h as f64 / self.height as f64;
        let mut k = self.k;
        k[(0, 0)] *= sx;
        k[(0, 1)] *= sx;
        k[(0, 2)] = sx * (k[(0, 2)] + 0.5) - 0.5;
        k[(1, 1)] *= sy;
        k[(1, 2)] = sy * (k[(1, 2)] + 0.5) - 0.5;
        Self::new(w, h, k, self.distortion)
    }

    /// The 3×4 projection matrix `P = K [R | t]` of a camera at `pose`.
    pub fn projection_matrix(&self, pose: &Pose) -> Matrix3x4<f64> {
        self.k * pose.extrinsic_matrix()
    }

    /// Projects a world point to pixels, applying lens distortion when the camera has one.
    pub fn project(&self, pose: &Pose, x_world: &Point3<f64>) -> Result<Point2<f64>, CameraError> {
        let xc = pose.transform_point(x_world);
        if xc.z <= 0.0 {
            return Err(CameraError::BehindCamera(xc.z));
        }
        let n = Point2::new(xc.x / xc.z, xc.y / xc.z);
        Ok(self.normalized_to_pixel(&self.distort_normalized(n)))
    }

    /// Applies the distortion model (identity for a pinhole) to a normalised point.
    pub fn distort_normalized(&self, n: Point2<f64>) -> Point2<f64> {
        self.distortion.map_or(n, |d| d.distort(n))
    }

    /// Pixel of a (distorted) normalised point: `K·(x, y, 1)`.
    pub fn normalized_to_pixel(&self, n: &Point2<f64>) -> Point2<f64> {
        let p = self.k * Vector3::new(n.x, n.y, 1.0);
        Point2::new(p.x, p.y)
    }

    /// Normalised point `K⁻¹·(u, v, 1)` of a pixel (no undistortion).
    pub fn pixel_to_normalized(&self, p: &Point2<f64>) -> Point2<f64> {
        let (fx, s, cx, fy, cy) = (
            self.k[(0, 0)],
            self.k[(0, 1)],
            self.k[(0, 2)],
            self.k[(1, 1)],
            self.k[(1, 2)],
        );
        let y = (p.y - cy) / fy;
        let x = (p.x - cx - s * y) / fx;
        Point2::new(x, y)
    }

    /// Maps a distorted (observed) pixel to where a pinhole camera would have seen it.
    pub fn undistort_pixel(&self, p: &Point2<f64>) -> Point2<f64> {
        match self.distortion {
            None => *p,
            Some(d) => self.normalized_to_pixel(&d.undistort(self.pixel_to_normalized(p))),
        }
    }

    /// Maps an ideal pinhole pixel to where the distorted camera sees it.
    pub fn distort_pixel(&self, p: &Point2<f64>) -> Point2<f64> {
        match self.distortion {
            None => *p,
            Some(d) => self.normalized_to_pixel(&d.distort(self.pixel_to_normalized(p))),
        }
    }

    /// Image diagonal in pixels (the scale of the MHD target, "1 % of the diagonal").
    pub fn diagonal(&self) -> f64 {
        (self.width as f64).hypot(self.height as f64)
    }
}

/// A rigid transform from the world (target body) frame to the camera frame:
/// `X_cam = rotation · X_world + translation`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub rotation: Rotation3<f64>,
    pub translation: Vector3<f64>,
}

impl Pose {
    /// Builds a pose, refusing non-finite input.
    pub fn new(rotation: Rotation3<f64>, translation: Vector3<f64>) -> Result<Self, CameraError> {
        if rotation
            .matrix()
            .iter()
            .chain(translation.iter())
            .any(|v| !v.is_finite())
        {
            return Err(CameraError::NonFinite("pose"));
        }
        Ok(Self {
            rotation,
            translation,
        })
    }

    /// The identity pose (camera frame = world frame).
    pub fn identity() -> Self {
        Self {
            rotation: Rotation3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// From the SPEED / SPEED+ labels: `q` scalar-first (`q_vbs2tango[_true]`, normalised
    /// here) and `r` (`r_Vo2To_vbs_true`, metres), with `X_cam = dcm(q)ᵀ·X_body + r`.
    pub fn from_speed(q: [f64; 4], r: [f64; 3]) -> Result<Self, CameraError> {
        if q.iter().chain(r.iter()).any(|v| !v.is_finite()) {
            return Err(CameraError::NonFinite("pose"));
        }
        let dcm = speed_dcm(q)?;
        Self::new(
            Rotation3::from_matrix_unchecked(dcm.transpose()),
            Vector3::from(r),
        )
    }

    /// The SPEED quaternion (scalar first) and translation of this pose: the inverse of
    /// [`Pose::from_speed`], with the sign chosen so that `q[0] ≥ 0`.
    pub fn to_speed(&self) -> ([f64; 4], [f64; 3]) {
        // dcm(q)ᵀ = R(q), the usual Hamilton rotation of q (see `speed_dcm`), so q is R's quaternion.
        let uq = UnitQuaternion::from_rotation_matrix(&self.rotation);
        let mut q = [uq.w, uq.i, uq.j, uq.k];
        if q[0] < 0.0 {
            q.iter_mut().for_each(|c| *c = -*c);
        }
        (
            q,
            [self.translation.x, self.translation.y, self.translation.z],
        )
    }

    /// `[R | t]`.
    pub fn extrinsic_matrix(&self) -> Matrix3x4<f64> {
        let mut m = Matrix3x4::zeros();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(self.rotation.matrix());
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    /// `R·x + t`.
    pub fn transform_point(&self, x: &Point3<f64>) -> Point3<f64> {
        self.rotation * x + self.translation
    }

    /// The inverse transform (camera → world): the camera's pose in the world frame.
    pub fn inverse(&self) -> Self {
        let r = self.rotation.inverse();
        Self {
            rotation: r,
            translation: -(r * self.translation),
        }
    }

    /// The camera centre in world coordinates, `−Rᵀt`.
    pub fn camera_center(&self) -> Point3<f64> {
        Point3::from(-(self.rotation.inverse() * self.translation))
    }

    /// Composition: `(self ∘ other)(x) = self(other(x))`.
    pub fn compose(&self, other: &Pose) -> Self {
        Self {
            rotation: self.rotation * other.rotation,
            translation: self.rotation * other.translation + self.translation,
        }
    }
}

/// The direction cosine matrix of a scalar-first quaternion as SPEED's `quat2dcm` computes it
/// (after normalising `q`). It equals the transpose of the Hamilton rotation matrix of `q`.
pub fn speed_dcm(q: [f64; 4]) -> Result<Matrix3<f64>, CameraError> {
    let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    if !norm.is_finite() {
        return Err(CameraError::NonFinite("quaternion"));
    }
    if norm < 1e-12 {
        return Err(CameraError::ZeroQuaternion);
    }
    let [q0, q1, q2, q3] = q.map(|c| c / norm);
    Ok(Matrix3::new(
        2.0 * q0 * q0 - 1.0 + 2.0 * q1 * q1,
        2.0 * q1 * q2 + 2.0 * q0 * q3,
        2.0 * q1 * q3 - 2.0 * q0 * q2,
        2.0 * q1 * q2 - 2.0 * q0 * q3,
        2.0 * q0 * q0 - 1.0 + 2.0 * q2 * q2,
        2.0 * q2 * q3 + 2.0 * q0 * q1,
        2.0 * q1 * q3 + 2.0 * q0 * q2,
        2.0 * q2 * q3 - 2.0 * q0 * q1,
        2.0 * q0 * q0 - 1.0 + 2.0 * q3 * q3,
    ))
}

/// A unit quaternion from a scalar-first array (normalised), as nalgebra's type.
pub fn unit_quaternion_wxyz(q: [f64; 4]) -> Result<UnitQuaternion<f64>, CameraError> {
    if q.iter().any(|v| !v.is_finite()) {
        return Err(CameraError::NonFinite("quaternion"));
    }
    let quat = Quaternion::new(q[0], q[1], q[2], q[3]);
    if quat.norm() < 1e-12 {
        return Err(CameraError::ZeroQuaternion);
    }
    Ok(UnitQuaternion::from_quaternion(quat))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn speed_dcm_is_transpose_of_hamilton_rotation() {
        let q = [0.3, -0.5, 0.7, 0.2];
        let dcm = speed_dcm(q).unwrap();
        let r = unit_quaternion_wxyz(q).unwrap().to_rotation_matrix();
        assert_relative_eq!(dcm.transpose(), *r.matrix(), epsilon = 1e-14);
    }

    #[test]
    fn speed_pose_round_trip() {
        let pose = Pose::from_speed([0.9, 0.1, -0.3, 0.2], [0.1, -0.2, 7.0]).unwrap();
        let (q, r) = pose.to_speed();
        let back = Pose::from_speed(q, r).unwrap();
        assert_relative_eq!(
            back.rotation.matrix(),
            pose.rotation.matrix(),
            epsilon = 1e-12
        );
        assert_relative_eq!(back.translation, pose.translation, epsilon = 1e-12);
    }

    #[test]
    fn zero_and_nan_quaternions_are_errors() {
        assert_eq!(
            Pose::from_speed([0.0; 4], [0.0, 0.0, 1.0]),
            Err(CameraError::ZeroQuaternion)
        );
        assert!(matches!(
            Pose::from_speed([f64::NAN, 0.0, 0.0, 1.0], [0.0; 3]),
            Err(CameraError::NonFinite(_))
        ));
    }

    #[test]
    fn distortion_round_trip_speed_plus() {
        let cam = Camera::speed_plus();
        for &(u, v) in &[
            (0.0, 0.0),
            (1919.0, 1199.0),
            (960.0, 600.0),
            (100.0, 1100.0),
        ] {
            let p = Point2::new(u, v);
            let und = cam.undistort_pixel(&p);
            let back = cam.distort_pixel(&und);
            assert_relative_eq!(back, p, epsilon = 1e-8);
        }
        // The corner moves by ~25 px (algorithms.md §6).
        let shift = (cam.undistort_pixel(&Point2::new(0.0, 0.0)) - Point2::new(0.0, 0.0)).norm();
        assert!(shift > 15.0 && shift < 40.0, "shift {shift}");
    }

    #[test]
    fn project_matches_projection_matrix_for_pinhole() {
        let cam = Camera::speed();
        let pose = Pose::from_speed([0.8, 0.2, 0.3, -0.1], [0.2, 0.1, 8.0]).unwrap();
        let x = Point3::new(0.3, -0.2, 0.1);
        let p = cam.project(&pose, &x).unwrap();
        let h = cam.projection_matrix(&pose) * x.to_homogeneous();
        assert_relative_eq!(p, Point2::new(h.x / h.z, h.y / h.z), epsilon = 1e-9);
    }

    #[test]
    fn scaled_camera_maps_pixel_centres() {
        let cam = Camera::speed();
        let half = cam.scaled(0.5).unwrap();
        assert_eq!((half.width, half.height), (960, 600));
        let pose = Pose::from_speed([1.0, 0.0, 0.0, 0.0], [0.1, 0.2, 5.0]).unwrap();
        let x = Point3::new(0.2, 0.1, 0.0);
        let p = cam.project(&pose, &x).unwrap();
        let q = half.project(&pose, &x).unwrap();
        assert_relative_eq!(q.x, 0.5 * (p.x + 0.5) - 0.5, epsilon = 1e-9);
        assert_relative_eq!(q.y, 0.5 * (p.y + 0.5) - 0.5, epsilon = 1e-9);
    }

    #[test]
    fn inverse_and_camera_center() {
        let pose = Pose::from_speed([0.7, 0.1, 0.6, 0.2], [1.0, 2.0, 3.0]).unwrap();
        let c = pose.camera_center();
        assert_relative_eq!(pose.transform_point(&c), Point3::origin(), epsilon = 1e-12);
        let id = pose.compose(&pose.inverse());
        assert_relative_eq!(id.translation, Vector3::zeros(), epsilon = 1e-12);
    }

    #[test]
    fn invalid_cameras_are_errors() {
        assert!(Camera::pinhole(0, 10, 1.0, 1.0, 0.0, 0.0).is_err());
        assert!(Camera::pinhole(10, 10, -1.0, 1.0, 0.0, 0.0).is_err());
        assert!(Camera::pinhole(10, 10, f64::NAN, 1.0, 0.0, 0.0).is_err());
    }
}
