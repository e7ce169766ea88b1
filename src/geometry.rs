//! Ellipsoids, their dual quadrics, and their projections: dual conics, ellipses and the
//! equivalent 2-D Gaussians (paper §II).
//!
//! The three image-side representations are one object seen three ways:
//! - [`Gaussian2`] `N(μ, Σ)` in pixels — what the network regresses (paper Eq. 3);
//! - [`Ellipse`] `(centre, a ≥ b, θ)` — its 1-σ contour, `Σ = R(θ) diag(a², b²) R(θ)ᵀ` (Eq. 10);
//! - [`DualConic`] `C* = [[Σ − μμᵀ, −μ], [−μᵀ, −1]]` — what the camera produces, `C* = P Q* Pᵀ`
//!   (Eq. 5–6). The centred conic `T C* Tᵀ` has `Σ` as its upper-left block (Eq. 8–9).
//!
//! ```
//! use gaussloc::camera::{Camera, Pose};
//! use gaussloc::geometry::{Ellipsoid, project_ellipsoid};
//!
//! let tango = Ellipsoid::from_dimensions([0.80, 0.75, 0.32]).unwrap();
//! let pose = Pose::from_speed([1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 10.0]).unwrap();
//! let label = project_ellipsoid(&tango, &Camera::speed(), &pose).unwrap();
//! let ellipse = label.to_ellipse();
//! assert!((ellipse.center[0] - 960.0).abs() < 1e-9);
//! // semi-major = f·a/Z for a target facing the camera: 3003.4 · 0.4 / 10 ≈ 120.6 px
//! assert!((ellipse.semi_major - 120.5).abs() < 0.5);
//! ```

use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{
    Matrix2, Matrix3, Matrix3x4, Matrix4, Point2, Point3, Rotation3, SymmetricEigen, Vector2,
    Vector3,
};
use serde::{Deserialize, Serialize};

use crate::camera::{Camera, Pose};

/// Errors of the geometric constructions.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeometryError {
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
    #[error("ellipsoid dimensions must be positive, got {0:?}")]
    NonPositiveDimension([f64; 3]),
    #[error("ellipse semi-axes must be positive, got ({0}, {1})")]
    NonPositiveAxis(f64, f64),
    #[error(
        "the ellipsoid is behind the camera (centre depth {depth:.4} m, half-extent {half_extent:.4} m)"
    )]
    BehindCamera { depth: f64, half_extent: f64 },
    #[error(
        "the ellipsoid straddles the camera's principal plane (centre depth {depth:.4} m, half-extent {half_extent:.4} m): its image is no ellipse"
    )]
    StraddlesCamera { depth: f64, half_extent: f64 },
    #[error("the conic is not an ellipse (covariance block not positive definite)")]
    NotAnEllipse,
    #[error("the covariance is not symmetric positive definite")]
    NotPositiveDefinite,
    #[error("the quadric is not an ellipsoid")]
    NotAnEllipsoid,
    #[error(
        "the lens model cannot be inverted at pixel ({x:.1}, {y:.1}): it lies outside the model's valid field"
    )]
    LensNotInvertible { x: f64, y: f64 },
}

fn check_finite<'a>(
    what: &'static str,
    values: impl IntoIterator<Item = &'a f64>,
) -> Result<(), GeometryError> {
    if values.into_iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(GeometryError::NonFinite(what))
    }
}

/// An ellipsoid in the target body frame: semi-axes along the columns of `orientation`,
/// centred at `center`. Built from the target's coarse dimensions (paper §II-C: `2a', 2b', 2c'`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Ellipsoid {
    /// Semi-axes (m), along the local x, y, z axes.
    pub semi_axes: Vector3<f64>,
    /// Centre in the body frame (m).
    pub center: Point3<f64>,
    /// Rotation from the ellipsoid's local axes to the body frame.
    pub orientation: Rotation3<f64>,
}

impl Ellipsoid {
    /// The ellipsoid of an object with dimensions `dims = (2a', 2b', 2c')`, centred at the
    /// body origin and aligned with the body axes.
    pub fn from_dimensions(dims: [f64; 3]) -> Result<Self, GeometryError> {
        check_finite("ellipsoid dimensions", &dims)?;
        if dims.iter().any(|&d| d <= 0.0) {
            return Err(GeometryError::NonPositiveDimension(dims));
        }
        Ok(Self {
            semi_axes: Vector3::new(dims[0], dims[1], dims[2]) / 2.0,
            center: Point3::origin(),
            orientation: Rotation3::identity(),
        })
    }

    /// Moves the centre (body frame, m).
    pub fn with_center(mut self, center: Point3<f64>) -> Result<Self, GeometryError> {
        check_finite("ellipsoid centre", center.iter())?;
        self.center = center;
        Ok(self)
    }

    /// Sets the orientation of the principal axes in the body frame.
    pub fn with_orientation(mut self, orientation: Rotation3<f64>) -> Result<Self, GeometryError> {
        check_finite("ellipsoid orientation", orientation.matrix().iter())?;
        self.orientation = orientation;
        Ok(self)
    }

    /// The same ellipsoid with the axis directions closest to `reference`: of the four proper
    /// rotations `R diag(±1, ±1, ±1)` (two axes reversed, or none) that describe it, the one
    /// nearest to `reference` in angle. An eigen-decomposition's signs are arbitrary, so
    /// successive estimates of one target would otherwise jump by 180° about an axis.
    ///
    /// ```
    /// # use gaussloc::geometry::Ellipsoid;
    /// # use nalgebra::{Matrix3, Rotation3, Vector3};
    /// let e = Ellipsoid::from_dimensions([0.8, 0.75, 0.32]).unwrap();
    /// let flip = Rotation3::from_matrix_unchecked(Matrix3::from_diagonal(&Vector3::new(-1.0, -1.0, 1.0)));
    /// let reference = Rotation3::from_euler_angles(0.0, 0.0, 0.1) * flip;
    /// let aligned = e.aligned_to(&reference);
    /// assert!(aligned.orientation.angle_to(&reference) < 0.11);
    /// assert_eq!(aligned.dual_quadric(), e.dual_quadric());
    /// ```
    pub fn aligned_to(&self, reference: &Rotation3<f64>) -> Self {
        let orientation = [
            [1.0, 1.0, 1.0],
            [1.0, -1.0, -1.0],
            [-1.0, 1.0, -1.0],
            [-1.0, -1.0, 1.0],
        ]
        .iter()
        .map(|f| {
            // Reversing two columns: exactly the same numbers, negated, so the quadric is
            // bit-for-bit the same.
            let flip = Matrix3::from_diagonal(&Vector3::from(*f));
            Rotation3::from_matrix_unchecked(self.orientation.matrix() * flip)
        })
        .min_by(|a, b| a.angle_to(reference).total_cmp(&b.angle_to(reference)))
        .unwrap_or(self.orientation);
        Self {
            orientation,
            ..*self
        }
    }

    /// `M = R diag(a², b², c²) Rᵀ`: the shape matrix, `(X − c)ᵀ M⁻¹ (X − c) = 1` on the surface.
    pub fn shape_matrix(&self) -> Matrix3<f64> {
        let r = self.orientation.matrix();
        r * Matrix3::from_diagonal(&self.semi_axes.component_mul(&self.semi_axes)) * r.transpose()
    }

    /// The dual quadric `Q* = T diag(a², b², c², −1) Tᵀ`, `T = [[R, c], [0, 1]]` (paper Eq. 4,
    /// moved to the ellipsoid's pose). Normalised so that `Q*[3][3] = −1`.
    pub fn dual_quadric(&self) -> Matrix4<f64> {
        let m = self.shape_matrix();
        let c = self.center.coords;
        let mut q = Matrix4::zeros();
        q.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(m - c * c.transpose()));
        q.fixed_view_mut::<3, 1>(0, 3).copy_from(&(-c));
        q.fixed_view_mut::<1, 3>(3, 0).copy_from(&(-c.transpose()));
        q[(3, 3)] = -1.0;
        q
    }

    /// Recovers the ellipsoid from a dual quadric (any scale). Semi-axes are sorted in
    /// decreasing order; `orientation` is a proper rotation.
    pub fn from_dual_quadric(q: &Matrix4<f64>) -> Result<Self, GeometryError> {
        check_finite("dual quadric", q.iter())?;
        let s = -q[(3, 3)];
        if s.abs() <= f64::EPSILON * q.abs().max() {
            return Err(GeometryError::NotAnEllipsoid);
        }
        let q = (q + q.transpose()) / (2.0 * s);
        let c = -q.fixed_view::<3, 1>(0, 3).into_owned();
        let m = q.fixed_view::<3, 3>(0, 0).into_owned() + c * c.transpose();
        let eig = SymmetricEigen::new(m);
        let mut order = [0usize, 1, 2];
        order.sort_by(|&i, &j| eig.eigenvalues[j].total_cmp(&eig.eigenvalues[i]));
        if eig.eigenvalues[order[2]] <= 0.0 {
            return Err(GeometryError::NotAnEllipsoid);
        }
        let mut r = Matrix3::zeros();
        for (k, &i) in order.iter().enumerate() {
            r.set_column(k, &eig.eigenvectors.column(i));
        }
        if r.determinant() < 0.0 {
            r.set_column(2, &(-r.column(2)));
        }
        Ok(Self {
            semi_axes: Vector3::new(
                eig.eigenvalues[order[0]].sqrt(),
                eig.eigenvalues[order[1]].sqrt(),
                eig.eigenvalues[order[2]].sqrt(),
            ),
            center: Point3::from(c),
            orientation: Rotation3::from_matrix_unchecked(r),
        })
    }

    /// The surface point at spherical parameters (polar `theta` from local +z, azimuth `phi`).
    pub fn surface_point(&self, theta: f64, phi: f64) -> Point3<f64> {
        let s = Vector3::new(
            theta.sin() * phi.cos(),
            theta.sin() * phi.sin(),
            theta.cos(),
        );
        self.center + self.orientation * s.component_mul(&self.semi_axes)
    }

    /// Half-extent of the ellipsoid along a unit direction `n`: `√(nᵀ M n)` (support function).
    pub fn half_extent_along(&self, n: &Vector3<f64>) -> f64 {
        (n.transpose() * self.shape_matrix() * n)[(0, 0)]
            .max(0.0)
            .sqrt()
    }

    /// Points of the contour generator (rim) seen from `eye` (body frame): the surface points
    /// whose tangent plane contains `eye`. Their images are the exact silhouette. Returns an
    /// empty vector when `eye` is inside the ellipsoid.
    ///
    /// In the coordinates where the ellipsoid is the unit sphere, `s = L⁻¹(X − c)` with
    /// `L = R diag(a, b, c)`, the rim seen from `e` is the circle `s·e = 1`.
    pub fn rim_points(&self, eye: &Point3<f64>, n: usize) -> Vec<Point3<f64>> {
        let l = self.orientation.matrix() * Matrix3::from_diagonal(&self.semi_axes);
        let Some(l_inv) = l.try_inverse() else {
            return Vec::new();
        };
        let e = l_inv * (eye - self.center);
        let e2 = e.norm_squared();
        if e2 <= 1.0 {
            return Vec::new();
        }
        let base = e / e2;
        let radius = (1.0 - 1.0 / e2).sqrt();
        let en = e / e2.sqrt();
        let helper = if en.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let u = en.cross(&helper).normalize();
        let v = en.cross(&u);
        (0..n)
            .map(|k| {
                let t = 2.0 * PI * k as f64 / n as f64;
                let s = base + radius * (t.cos() * u + t.sin() * v);
                self.center + l * s
            })
            .collect()
    }
}

/// A 2-D Gaussian `N(μ, Σ)` in pixel (or other planar) coordinates — the paper's Gaussian
/// occupancy label `[μx, μy, Σxx, Σyy, Σxy]` (Eq. 3).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Gaussian2 {
    pub mean: Vector2<f64>,
    pub covariance: Matrix2<f64>,
}

impl Gaussian2 {
    /// Validates (finite, symmetric positive definite) and symmetrises.
    pub fn new(mean: Vector2<f64>, covariance: Matrix2<f64>) -> Result<Self, GeometryError> {
        check_finite("Gaussian mean", mean.iter())?;
        check_finite("Gaussian covariance", covariance.iter())?;
        let off = 0.5 * (covariance[(0, 1)] + covariance[(1, 0)]);
        let cov = Matrix2::new(covariance[(0, 0)], off, off, covariance[(1, 1)]);
        let det = cov[(0, 0)] * cov[(1, 1)] - off * off;
        if !(cov[(0, 0)] > 0.0 && cov[(1, 1)] > 0.0 && det > 0.0) {
            return Err(GeometryError::NotPositiveDefinite);
        }
        // A determinant that overflows (variances beyond ~1e154) would give an infinite axis
        // downstream (`to_ellipse`), not an error.
        check_finite("Gaussian covariance determinant", [det].iter())?;
        Ok(Self {
            mean,
            covariance: cov,
        })
    }

    /// The Gaussian of a silhouette: centroid and 4 × covariance of the uniform region inside a
    /// simple closed polygon (either orientation), by Green's theorem — the Gaussian whose 1-σ
    /// ellipse is the polygon, when it is an ellipse (a uniform elliptical region has
    /// covariance Σ/4).
    ///
    /// ```
    /// # use gaussloc::geometry::Gaussian2;
    /// # use nalgebra::Point2;
    /// let square = [(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0)].map(|(x, y)| Point2::new(x, y));
    /// let g = Gaussian2::of_polygon(&square).unwrap();
    /// assert_eq!(g.mean, nalgebra::Vector2::new(1.0, 1.0));
    /// assert!((g.covariance[(0, 0)] - 4.0 / 3.0).abs() < 1e-12); // 4 · (side² / 12)
    /// ```
    pub fn of_polygon(points: &[Point2<f64>]) -> Result<Self, GeometryError> {
        let Some(&origin) = points.first() else {
            return Err(GeometryError::NotPositiveDefinite);
        };
        // Moments about the first vertex: a small silhouette far from (0, 0) keeps its digits.
        let local = |p: &Point2<f64>| p - origin.coords;
        let (mut a, mut cx, mut cy, mut ixx, mut iyy, mut ixy) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        for (i, p) in points.iter().enumerate() {
            let (p, q) = (local(p), local(&points[(i + 1) % points.len()]));
            let c = p.x * q.y - q.x * p.y;
            a += c / 2.0;
            cx += (p.x + q.x) * c / 6.0;
            cy += (p.y + q.y) * c / 6.0;
            ixx += (p.x * p.x + p.x * q.x + q.x * q.x) * c / 12.0;
            iyy += (p.y * p.y + p.y * q.y + q.y * q.y) * c / 12.0;
            ixy += (p.x * q.y + 2.0 * p.x * p.y + 2.0 * q.x * q.y + q.x * p.y) * c / 24.0;
        }
        // Sums of signed areas: a clockwise polygon has every one negated, so the ratios hold.
        if a == 0.0 || !a.is_finite() {
            return Err(GeometryError::NotPositiveDefinite);
        }
        let (mx, my) = (cx / a, cy / a);
        let cxy = ixy / a - mx * my;
        let cov = Matrix2::new(ixx / a - mx * mx, cxy, cxy, iyy / a - my * my);
        Self::new(Vector2::new(mx, my) + origin.coords, cov * 4.0)
    }

    /// Convenience constructor from plain arrays (`cov` row-major).
    pub fn from_arrays(mean: [f64; 2], cov: [[f64; 2]; 2]) -> Result<Self, GeometryError> {
        Self::new(
            Vector2::from(mean),
            Matrix2::new(cov[0][0], cov[0][1], cov[1][0], cov[1][1]),
        )
    }

    /// The 1-σ ellipse (Eq. 10): centre μ, semi-axes √λ of Σ, angle of the major axis.
    ///
    /// Closed-form 2×2 eigen-decomposition; the small eigenvalue is `det/λ₁` so that thin
    /// ellipses keep their relative precision. The angle is `½·atan2(2Σxy, Σxx − Σyy)`, folded
    /// into (−π/2, π/2].
    pub fn to_ellipse(&self) -> Ellipse {
        let (a, b, c) = (
            self.covariance[(0, 0)],
            self.covariance[(0, 1)],
            self.covariance[(1, 1)],
        );
        let half_diff = 0.5 * (a - c);
        let l1 = 0.5 * (a + c) + half_diff.hypot(b);
        let l2 = ((a * c - b * b) / l1).max(0.0);
        let mut angle = 0.5 * (2.0 * b).atan2(a - c);
        if angle <= -FRAC_PI_2 {
            angle += PI;
        }
        Ellipse {
            center: [self.mean.x, self.mean.y],
            semi_major: l1.sqrt(),
            semi_minor: l2.sqrt(),
            angle,
        }
    }

    /// The normalised dual conic `[[Σ − μμᵀ, −μ], [−μᵀ, −1]]` (Eq. 6 with s = 1).
    pub fn to_dual_conic(&self) -> DualConic {
        let m = self.mean;
        let a = self.covariance - m * m.transpose();
        DualConic(Matrix3::new(
            a[(0, 0)],
            a[(0, 1)],
            -m.x,
            a[(1, 0)],
            a[(1, 1)],
            -m.y,
            -m.x,
            -m.y,
            -1.0,
        ))
    }

    /// Squared Mahalanobis distance `(p − μ)ᵀ Σ⁻¹ (p − μ)`; 1 on the ellipse.
    pub fn mahalanobis_sq(&self, p: &Point2<f64>) -> f64 {
        let d = p.coords - self.mean;
        let (a, b, c) = (
            self.covariance[(0, 0)],
            self.covariance[(0, 1)],
            self.covariance[(1, 1)],
        );
        let det = a * c - b * b;
        (c * d.x * d.x - 2.0 * b * d.x * d.y + a * d.y * d.y) / det
    }

    /// Axis-aligned bounding box of the 1-σ ellipse: `[xmin, ymin, xmax, ymax]`.
    pub fn bbox(&self) -> [f64; 4] {
        let wx = self.covariance[(0, 0)].sqrt();
        let wy = self.covariance[(1, 1)].sqrt();
        [
            self.mean.x - wx,
            self.mean.y - wy,
            self.mean.x + wx,
            self.mean.y + wy,
        ]
    }

    /// Whether the 1-σ ellipse's bounding box leaves a `width × height` image (which spans
    /// `[−½, width − ½] × [−½, height − ½]` in pixel coordinates): the target is partly out of
    /// frame, and its Gaussian is cut by the border.
    pub fn leaves_image(&self, width: u32, height: u32) -> bool {
        let b = self.bbox();
        b[0] < -0.5 || b[1] < -0.5 || b[2] > width as f64 - 0.5 || b[3] > height as f64 - 0.5
    }

    /// The image of the Gaussian under `x ↦ A x + b`: `N(Aμ + b, A Σ Aᵀ)`.
    pub fn affine(&self, a: &Matrix2<f64>, b: &Vector2<f64>) -> Result<Self, GeometryError> {
        Self::new(a * self.mean + b, a * self.covariance * a.transpose())
    }
}

/// An ellipse by its geometric parameters; in pixels: origin at the centre of the top-left
/// pixel, x right, y down, `angle` of the major axis from +x towards +y, in (−π/2, π/2].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Ellipse {
    pub center: [f64; 2],
    pub semi_major: f64,
    pub semi_minor: f64,
    pub angle: f64,
}

impl Ellipse {
    /// The Gaussian whose 1-σ contour this is: `Σ = R(θ) diag(a², b²) R(θ)ᵀ` (Eq. 10).
    /// The axes may be given in either order.
    pub fn to_gaussian(&self) -> Result<Gaussian2, GeometryError> {
        check_finite(
            "ellipse",
            [
                self.center[0],
                self.center[1],
                self.semi_major,
                self.semi_minor,
                self.angle,
            ]
            .iter(),
        )?;
        if !(self.semi_major > 0.0 && self.semi_minor > 0.0) {
            return Err(GeometryError::NonPositiveAxis(
                self.semi_major,
                self.semi_minor,
            ));
        }
        let (s, c) = self.angle.sin_cos();
        let r = Matrix2::new(c, -s, s, c);
        let d = Matrix2::new(
            self.semi_major * self.semi_major,
            0.0,
            0.0,
            self.semi_minor * self.semi_minor,
        );
        Gaussian2::new(Vector2::from(self.center), r * d * r.transpose())
    }

    /// Area `π a b`.
    pub fn area(&self) -> f64 {
        PI * self.semi_major * self.semi_minor
    }

    /// `n` points of the outline at equal parameter steps from `t = 0` (the vertices of an
    /// inscribed polygon, counter-clockwise in a y-up frame).
    pub fn outline(&self, n: usize) -> Vec<Point2<f64>> {
        (0..n)
            .map(|i| self.point_at(i as f64 * 2.0 * PI / n as f64))
            .collect()
    }

    /// The point at parameter `t`: `c + a cos t · u + b sin t · v` (u the major axis).
    pub fn point_at(&self, t: f64) -> Point2<f64> {
        let (s, c) = self.angle.sin_cos();
        let (x, y) = (self.semi_major * t.cos(), self.semi_minor * t.sin());
        Point2::new(
            self.center[0] + c * x - s * y,
            self.center[1] + s * x + c * y,
        )
    }

    /// The ellipse inscribed in an axis-aligned box `[xmin, ymin, xmax, ymax]`: the Rubino et
    /// al. baseline (centre of the box, semi-axes half the width and height).
    pub fn inscribed_in_bbox(bbox: [f64; 4]) -> Result<Self, GeometryError> {
        check_finite("bounding box", bbox.iter())?;
        let (hw, hh) = ((bbox[2] - bbox[0]) / 2.0, (bbox[3] - bbox[1]) / 2.0);
        if !(hw > 0.0 && hh > 0.0) {
            return Err(GeometryError::NonPositiveAxis(hw, hh));
        }
        let center = [(bbox[0] + bbox[2]) / 2.0, (bbox[1] + bbox[3]) / 2.0];
        Ok(if hw >= hh {
            Self {
                center,
                semi_major: hw,
                semi_minor: hh,
                angle: 0.0,
            }
        } else {
            Self {
                center,
                semi_major: hh,
                semi_minor: hw,
                angle: FRAC_PI_2,
            }
        })
    }
}

/// A dual conic `C*` (3×3, symmetric, defined up to scale): the set of lines tangent to a conic.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DualConic(pub Matrix3<f64>);

impl DualConic {
    /// The Gaussian of an ellipse's dual conic (any scale and sign): normalise so that
    /// `C*[2][2] = −1`, then `μ = −C*[0:2, 2]` and `Σ = C*[0:2, 0:2] + μμᵀ` (Eq. 6–9).
    pub fn to_gaussian(&self) -> Result<Gaussian2, GeometryError> {
        let c = &self.0;
        check_finite("dual conic", c.iter())?;
        let s = -c[(2, 2)];
        if s.abs() <= f64::EPSILON * c.abs().max() || s == 0.0 {
            return Err(GeometryError::NotAnEllipse);
        }
        let c = (c + c.transpose()) / (2.0 * s);
        let mu = Vector2::new(-c[(0, 2)], -c[(1, 2)]);
        let sigma = c.fixed_view::<2, 2>(0, 0).into_owned() + mu * mu.transpose();
        Gaussian2::new(mu, sigma).map_err(|e| match e {
            GeometryError::NotPositiveDefinite => GeometryError::NotAnEllipse,
            other => other,
        })
    }

    /// `C* = P Q* Pᵀ`: the image of a dual quadric by a 3×4 camera matrix (Eq. 5).
    pub fn project(p: &Matrix3x4<f64>, dual_quadric: &Matrix4<f64>) -> Self {
        Self(p * dual_quadric * p.transpose())
    }

    /// Scaled so that `C*[2][2] = −1` (leaves it unchanged if that entry is zero).
    pub fn normalized(&self) -> Self {
        let s = -self.0[(2, 2)];
        if s == 0.0 { *self } else { Self(self.0 / s) }
    }
}

/// The 3-D-aware Gaussian label of a target (paper §II-C): the projection of `ellipsoid`
/// (body frame) by a pinhole `camera` at `pose`, as `N(μ, Σ)` in source-image pixels.
///
/// Lens distortion is not applied: the label is exact for undistorted (or distortion-free)
/// images, as in the paper's `C* = P Q* Pᵀ`.
///
/// Errors when the ellipsoid is behind the camera or straddles its principal plane (z = 0 in
/// the camera frame): the projection is then a hyperbola or parabola, not an ellipse.
pub fn project_ellipsoid(
    ellipsoid: &Ellipsoid,
    camera: &Camera,
    pose: &Pose,
) -> Result<Gaussian2, GeometryError> {
    check_finite(
        "pose",
        pose.rotation.matrix().iter().chain(pose.translation.iter()),
    )?;
    // Depth of the centre and half-extent of the ellipsoid along the optical axis, in the body
    // frame: the principal plane is {X : r₃·X + t₃ = 0}.
    let r3 = pose.rotation.matrix().row(2).transpose();
    let depth = r3.dot(&ellipsoid.center.coords) + pose.translation.z;
    let half_extent = ellipsoid.half_extent_along(&r3);
    if depth + half_extent <= 0.0 {
        return Err(GeometryError::BehindCamera { depth, half_extent });
    }
    if depth - half_extent <= 1e-12 * (depth.abs() + half_extent) {
        return Err(GeometryError::StraddlesCamera { depth, half_extent });
    }
    let p = camera.projection_matrix(pose);
    DualConic::project(&p, &ellipsoid.dual_quadric()).to_gaussian()
}

/// Vertices of the outline [`undistort_gaussian`] carries through the lens.
const OUTLINE_VERTICES: usize = 128;

/// The Gaussian of a target seen through `camera`'s lens (distorted pixels, where the network
/// measures it), mapped into the ideal pinhole image (undistorted pixels), where the
/// projection `C* = P Q* Pᵀ` (Eq. 5–6) and so the triangulation hold. Identity for a camera
/// without distortion. Beyond the paper (its images are undistorted).
///
/// The 1-σ ellipse is the silhouette's outline: its points are undistorted one by one (the
/// lens maps outlines to outlines), and the Gaussian of the region they enclose
/// ([`Gaussian2::of_polygon`], 128 vertices, corrected for the inscribed polygon's smaller
/// moments) is the pinhole one. For the projection of an ellipsoid seen through SPEED+'s lens
/// this recovers the pinhole ellipse to < 0.01 px where the distorted one is up to 23 px off
/// (`geometry::tests::undistortion_recovers_the_pinhole_ellipse`, which prints them). Carrying
/// the moments through the lens's Jacobian at μ leaves 0.27–2.3 px on the same targets (the
/// same test), and an unscented transform did not close the gap (tried, not kept): the
/// silhouette's area is stretched unevenly across the lens, which moments of the observed
/// region cannot see and its outline can.
///
/// ```
/// use gaussloc::camera::Camera;
/// use gaussloc::geometry::{Gaussian2, undistort_gaussian};
///
/// let g = Gaussian2::from_arrays([1700.0, 1050.0], [[900.0, 120.0], [120.0, 400.0]]).unwrap();
/// // SPEED+'s lens pulls the image corners in (barrel distortion): undistorted, the target
/// // moves out from the centre (960, 600) and grows.
/// let u = undistort_gaussian(&Camera::speed_plus(), &g).unwrap();
/// assert!(u.mean.x > g.mean.x && u.mean.y > g.mean.y);
/// assert!(u.covariance.determinant() > g.covariance.determinant());
/// assert_eq!(undistort_gaussian(&Camera::speed(), &g).unwrap(), g);
/// ```
pub fn undistort_gaussian(camera: &Camera, g: &Gaussian2) -> Result<Gaussian2, GeometryError> {
    if camera.distortion.is_none() {
        return Ok(*g);
    }
    let mut outline = g.to_ellipse().outline(OUTLINE_VERTICES);
    for p in &mut outline {
        let u = camera.undistort_pixel(p);
        // The inversion is a fixed-point iteration, which diverges where the polynomial lens
        // model folds over (far outside the calibrated field): check it round-trips.
        let round_trip = (camera.distort_pixel(&u) - *p).norm();
        if round_trip.is_nan() || round_trip >= 1e-6 * (1.0 + p.coords.norm()) {
            return Err(GeometryError::LensNotInvertible { x: p.x, y: p.y });
        }
        *p = u;
    }
    let inscribed = Gaussian2::of_polygon(&outline)?;
    Gaussian2::new(
        inscribed.mean,
        inscribed.covariance / inscribed_shortfall(OUTLINE_VERTICES),
    )
}

/// How much smaller the covariance of a polygon inscribed in an ellipse at `n` equal parameter
/// steps is than the ellipse's: the affine image of a regular `n`-gon in the unit circle, whose
/// second moment over its area is `(2 + cos(2π/n)) / 12` against the disc's `1/4`.
fn inscribed_shortfall(n: usize) -> f64 {
    (2.0 + (2.0 * PI / n as f64).cos()) / 3.0
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use approx::assert_relative_eq;

    /// The distorted silhouette of the pinhole ellipse `g` (its outline through the lens).
    pub(crate) fn distorted_silhouette(camera: &Camera, g: &Gaussian2) -> Gaussian2 {
        let outline: Vec<Point2<f64>> = g
            .to_ellipse()
            .outline(4000)
            .iter()
            .map(|p| camera.distort_pixel(p))
            .collect();
        Gaussian2::of_polygon(&outline).unwrap()
    }

    #[test]
    fn region_gaussian_of_an_ellipse_is_its_gaussian() {
        let g = Gaussian2::from_arrays([300.0, 200.0], [[900.0, 300.0], [300.0, 400.0]]).unwrap();
        let r = Gaussian2::of_polygon(&g.to_ellipse().outline(4000)).unwrap();
        assert!((r.mean - g.mean).norm() < 1e-9);
        assert!((r.covariance - g.covariance).norm() / g.covariance.norm() < 1e-5);
    }

    #[test]
    fn inscribed_shortfall_is_the_regular_polygons() {
        for n in [3, 8, 128] {
            let unit = Ellipse {
                center: [0.0, 0.0],
                semi_major: 1.0,
                semi_minor: 1.0,
                angle: 0.0,
            };
            let g = Gaussian2::of_polygon(&unit.outline(n)).unwrap();
            assert!(
                (g.covariance[(0, 0)] - inscribed_shortfall(n)).abs() < 1e-12,
                "{n}"
            );
            assert!(
                (g.covariance[(1, 1)] - inscribed_shortfall(n)).abs() < 1e-12,
                "{n}"
            );
        }
    }

    #[test]
    fn of_polygon_keeps_its_digits_far_from_the_origin() {
        let g =
            Gaussian2::from_arrays([1.0e6 + 0.25, -2.0e6], [[0.04, 0.01], [0.01, 0.09]]).unwrap();
        let r = Gaussian2::of_polygon(&g.to_ellipse().outline(512)).unwrap();
        assert!((r.mean - g.mean).norm() < 1e-9, "{:?}", r.mean);
        let expected = g.covariance * inscribed_shortfall(512);
        assert!((r.covariance - expected).norm() < 1e-9 * g.covariance.norm());
        assert!(Gaussian2::of_polygon(&[]).is_err());
        assert!(Gaussian2::of_polygon(&[Point2::new(1.0, 1.0); 3]).is_err());
    }

    /// Where the lens polynomial folds over, the undistortion is refused, not made up.
    #[test]
    fn undistortion_outside_the_lens_field_is_an_error() {
        let cam = Camera::speed_plus();
        // SPEED+'s k3 < 0 folds the model over well outside its 1920×1200 field.
        let far = Gaussian2::from_arrays([9000.0, 7000.0], [[900.0, 0.0], [0.0, 900.0]]).unwrap();
        assert!(matches!(
            undistort_gaussian(&cam, &far),
            Err(GeometryError::LensNotInvertible { .. })
        ));
    }

    /// Targets across SPEED+'s image, through its lens: the undistorted Gaussian of the
    /// distorted silhouette is the pinhole one, many times closer than the silhouette's own.
    #[test]
    fn undistortion_recovers_the_pinhole_ellipse() {
        let cam = Camera::speed_plus();
        let tango = Ellipsoid::from_dimensions([0.80, 0.75, 0.32]).unwrap();
        let mut worst: f64 = 0.0;
        for (u, v, range) in [
            (960.0, 600.0, 8.0),
            (1500.0, 900.0, 10.0),
            (1800.0, 1100.0, 6.0),
            (150.0, 100.0, 12.0),
            (300.0, 1000.0, 5.0),
            (1850.0, 1150.0, 3.0),
        ] {
            let n = cam.pixel_to_normalized(&Point2::new(u, v));
            let dir = Vector3::new(n.x, n.y, 1.0).normalize();
            let pose =
                Pose::new(Rotation3::from_euler_angles(0.4, -0.3, 0.9), dir * range).unwrap();
            let pinhole = project_ellipsoid(
                &tango,
                &Camera::new(cam.width, cam.height, cam.k, None).unwrap(),
                &pose,
            )
            .unwrap();
            let seen = distorted_silhouette(&cam, &pinhole);
            let fixed = undistort_gaussian(&cam, &seen).unwrap();
            let err = |g: &Gaussian2| {
                let (a, b) = (g.to_ellipse(), pinhole.to_ellipse());
                (g.mean - pinhole.mean)
                    .norm()
                    .max((a.semi_major - b.semi_major).abs())
                    .max((a.semi_minor - b.semi_minor).abs())
            };
            // The alternative not taken: the moments through the lens's Jacobian at μ
            // (central differences, 0.5 px).
            let f = |x: f64, y: f64| cam.undistort_pixel(&Point2::new(x, y)).coords;
            let (mx, my, h) = (seen.mean.x, seen.mean.y, 0.5);
            let jacobian = Matrix2::from_columns(&[
                (f(mx + h, my) - f(mx - h, my)) / (2.0 * h),
                (f(mx, my + h) - f(mx, my - h)) / (2.0 * h),
            ]);
            let linearised =
                Gaussian2::new(f(mx, my), jacobian * seen.covariance * jacobian.transpose())
                    .unwrap();
            let (before, after, jac) = (err(&seen), err(&fixed), err(&linearised));
            // `cargo test --lib undistortion_recovers_the_pinhole_ellipse -- --nocapture`
            // prints the figures docs/ACCURACY.md quotes.
            eprintln!(
                "target at ({u}, {v}), {range} m: distorted {before:.5} px, undistorted {after:.5} px, Jacobian {jac:.5} px"
            );
            if before > 1.0 {
                assert!(
                    after < jac / 10.0,
                    "({u}, {v}): outline {after} px, Jacobian {jac} px"
                );
                assert!(
                    after < before / 1000.0,
                    "({u}, {v}): {before} px -> {after} px"
                );
            }
            assert!(after < 0.01, "({u}, {v}): {before} px -> {after} px");
            worst = worst.max(before);
        }
        assert!(
            worst > 20.0,
            "the lens moves the corner targets by {worst} px"
        );
    }

    #[test]
    fn ellipse_angle_range_and_axes() {
        let g = Gaussian2::from_arrays([0.0, 0.0], [[4.0, 0.0], [0.0, 9.0]]).unwrap();
        let e = g.to_ellipse();
        assert_relative_eq!(e.semi_major, 3.0, epsilon = 1e-12);
        assert_relative_eq!(e.semi_minor, 2.0, epsilon = 1e-12);
        assert_relative_eq!(e.angle, FRAC_PI_2, epsilon = 1e-12);
        // −0.0 off-diagonal must not give −π/2.
        let g = Gaussian2 {
            mean: Vector2::zeros(),
            covariance: Matrix2::new(1.0, -0.0, -0.0, 2.0),
        };
        assert!(g.to_ellipse().angle > 0.0);
    }

    #[test]
    fn dual_conic_round_trip_any_scale() {
        let g = Gaussian2::from_arrays([10.0, -3.0], [[5.0, 1.5], [1.5, 2.0]]).unwrap();
        let c = g.to_dual_conic();
        let back = DualConic(c.0 * -7.5).to_gaussian().unwrap();
        assert_relative_eq!(back.mean, g.mean, epsilon = 1e-12);
        assert_relative_eq!(back.covariance, g.covariance, epsilon = 1e-10);
    }

    #[test]
    fn hyperbola_is_not_an_ellipse() {
        let c = DualConic(Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0));
        assert_eq!(c.to_gaussian(), Err(GeometryError::NotAnEllipse));
    }

    #[test]
    fn dual_quadric_round_trip() {
        let e = Ellipsoid::from_dimensions([0.8, 0.6, 0.3])
            .unwrap()
            .with_center(Point3::new(0.1, -0.2, 0.3))
            .unwrap()
            .with_orientation(Rotation3::from_euler_angles(0.3, -0.2, 1.1))
            .unwrap();
        let back = Ellipsoid::from_dual_quadric(&(e.dual_quadric() * 3.0)).unwrap();
        assert_relative_eq!(back.semi_axes, e.semi_axes, epsilon = 1e-12);
        assert_relative_eq!(back.center, e.center, epsilon = 1e-12);
        assert_relative_eq!(back.shape_matrix(), e.shape_matrix(), epsilon = 1e-12);
    }

    #[test]
    fn behind_and_straddling_are_errors() {
        let e = Ellipsoid::from_dimensions([0.8, 0.75, 0.32]).unwrap();
        let cam = Camera::speed();
        let behind = Pose::from_speed([1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -5.0]).unwrap();
        assert!(matches!(
            project_ellipsoid(&e, &cam, &behind),
            Err(GeometryError::BehindCamera { .. })
        ));
        let straddle = Pose::from_speed([1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.1]).unwrap();
        assert!(matches!(
            project_ellipsoid(&e, &cam, &straddle),
            Err(GeometryError::StraddlesCamera { .. })
        ));
    }

    #[test]
    fn dimensions_are_validated() {
        assert!(matches!(
            Ellipsoid::from_dimensions([0.8, 0.0, 0.3]),
            Err(GeometryError::NonPositiveDimension(_))
        ));
        assert!(matches!(
            Ellipsoid::from_dimensions([0.8, f64::NAN, 0.3]),
            Err(GeometryError::NonFinite(_))
        ));
    }

    #[test]
    fn a_covariance_whose_determinant_overflows_is_refused() {
        // 1e300 · I: det = 1e600 would have made the minor axis infinite (and longer than the
        // major one) in `to_ellipse`.
        assert!(matches!(
            Gaussian2::from_arrays([0.0, 0.0], [[1e300, 0.0], [0.0, 1e300]]),
            Err(GeometryError::NonFinite(_))
        ));
        let g = Gaussian2::from_arrays([0.0, 0.0], [[1e150, 0.0], [0.0, 1e150]]).unwrap();
        let e = g.to_ellipse();
        assert!(
            e.semi_major.is_finite() && e.semi_minor.is_finite(),
            "{e:?}"
        );
    }

    #[test]
    fn leaves_image_uses_the_pixel_extent() {
        let g = Gaussian2::from_arrays([10.0, 10.0], [[100.0, 0.0], [0.0, 4.0]]).unwrap();
        assert!(!g.leaves_image(21, 13)); // bbox [0, 8, 20, 12] within [−½, 20½] × [−½, 12½]
        assert!(g.leaves_image(20, 13));
        assert!(g.leaves_image(21, 12));
    }

    #[test]
    fn bbox_ellipse_baseline() {
        let e = Ellipse::inscribed_in_bbox([10.0, 20.0, 30.0, 60.0]).unwrap();
        assert_eq!(e.center, [20.0, 40.0]);
        assert_eq!((e.semi_major, e.semi_minor), (20.0, 10.0));
        assert_relative_eq!(e.angle, FRAC_PI_2);
        let g = e.to_gaussian().unwrap();
        let b = g.bbox();
        for (x, y) in b.iter().zip([10.0, 20.0, 30.0, 60.0]) {
            assert_relative_eq!(*x, y, epsilon = 1e-9);
        }
    }
}
