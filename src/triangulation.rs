//! Ellipsoid triangulation: the 3-D ellipsoid whose projections best match ellipses observed
//! in ≥ 3 calibrated views (paper §IV "3D Reconstruction", Table III).
//!
//! Three layers:
//! - [`triangulate_closed_form`]: the linear, closed-form solution of Rubino, Crocco and Del Bue,
//!   "3D Object Localisation from Multi-View Image Detections" (TPAMI 2018), with the per-ellipse
//!   preconditioning and the two-pass 3-D centring of their code (reference notes §3);
//! - [`refine`]: a Levenberg–Marquardt refinement of the 9 ellipsoid parameters minimising a
//!   Wasserstein-2-like distance between projected and observed Gaussians (beyond the paper);
//! - [`triangulate`]: both, with the degeneracy checks, returning an [`Estimate`].
//!
//! [`select_views`] and [`baseline_angle`] help choose well-spread views, and
//! [`reconstruction_experiment`] runs the paper's Table III protocol (random subsets of views,
//! mean / median position, orientation and size errors).
//!
//! Accuracy (test `noise_sweep_grows_smoothly_and_refinement_does_not_hurt`: TANGO's ellipsoid,
//! 8 SPEED views at 5–15 m in random directions, Gaussian noise σ on the ellipse centre and
//! semi-axes, σ/a on the angle, mean over 12 seeds; closed form → refined):
//!
//! | σ (px) | centre error (mm) | semi-axis error ‖Δa‖ (mm) | orientation (°) |
//! |---|---|---|---|
//! | 0.1 | 0.25 → 0.20 | 0.33 → 0.28 | 0.22 → 0.15 |
//! | 0.5 | 1.24 → 1.00 | 1.67 → 1.42 | 1.09 → 0.72 |
//! | 1   | 2.48 → 1.99 | 3.37 → 2.84 | 2.14 → 1.41 |
//! | 2   | 4.97 → 3.99 | 6.84 → 5.69 | 4.11 → 2.72 |
//!
//! Errors grow linearly with the noise; the refinement removes about 20 % of the position and
//! 35 % of the orientation error. (The orientation error is large compared with the others
//! because TANGO's two largest semi-axes, 0.400 and 0.375 m, are close.)
//!
//! Conventions: a [`View`] holds the observed ellipse as the Gaussian `N(μ, Σ)` of its 1-σ
//! contour (in *undistorted* pixels) and the 3×4 camera matrix `P` that maps homogeneous world
//! points to those pixels. `P` and `−P` are the same projective camera; which side of the
//! camera is "in front" is decided by `sign(det P[:, 0:3])` (Hartley & Zisserman §6.2.3), so
//! `P = K [R | t]` with `det K > 0` is in front where `R·X + t` has positive depth.

// `!(x > 0.0)` is deliberate throughout: it is also true for NaN, which must be rejected.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use nalgebra::{
    DMatrix, Matrix3, Matrix3x4, Matrix4, Matrix6, Point3, Rotation3, SMatrix, SVD, SVector,
    Vector3, Vector4,
};
use serde::{Deserialize, Serialize};

use crate::camera::{Camera, Pose};
use crate::distances::wasserstein2_squared;
use crate::geometry::{DualConic, Ellipsoid, Gaussian2};

/// The fewest views for which the closed form is determined (Rubino et al.; their LfD code
/// skips objects seen in fewer than 3 views, notes §3).
pub const MIN_VIEWS: usize = 3;

/// Errors of the triangulation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TriangulationError {
    #[error("at least {min} views are needed, got {got}")]
    TooFewViews { got: usize, min: usize },
    #[error("non-finite value in view {view}")]
    NonFinite { view: usize },
    #[error("view {view} is invalid: {reason}")]
    InvalidView { view: usize, reason: &'static str },
    #[error(
        "baseline too small: the viewing lines span at most {angle_deg:.3}° (at least {min_deg}° needed)"
    )]
    SmallBaseline { angle_deg: f64, min_deg: f64 },
    #[error(
        "ill-conditioned system: σ_min/σ_next = {ratio:.3e} (at most {max:.3e} allowed), the solution is not isolated"
    )]
    IllConditioned { ratio: f64, max: f64 },
    #[error("the singular value decomposition did not converge")]
    SvdFailed,
    #[error("the solution is not an ellipsoid")]
    NotAnEllipsoid,
    /// The refinement flattened the ellipsoid into a disc or a needle: its axes span more
    /// than [`MAX_ASPECT_RATIO`] (an axis may have collapsed to 0). The views do not constrain
    /// the shape (cameras nearly in one plane, few views); the closed form is no better there.
    #[error(
        "degenerate solution: semi-axes {:.3e}, {:.3e}, {:.3e} m (longest / shortest above {MAX_ASPECT_RATIO:e}); the views do not constrain the shape",
        .semi_axes[0], .semi_axes[1], .semi_axes[2]
    )]
    Degenerate { semi_axes: [f64; 3] },
    #[error("the solution is not entirely in front of camera {view}")]
    NotInFront { view: usize },
    #[error("invalid options: {0}")]
    InvalidOptions(&'static str),
    #[error("invalid initial ellipsoid: {0}")]
    InvalidInitial(&'static str),
}

impl TriangulationError {
    /// The view (its index in the slice given) the error is about, where it is about one.
    pub fn view(&self) -> Option<usize> {
        match self {
            Self::NonFinite { view }
            | Self::InvalidView { view, .. }
            | Self::NotInFront { view } => Some(*view),
            _ => None,
        }
    }
}

/// Whether the Gauss–Newton matrix of the free parameters (centre 0–2, rotation 3–5, then
/// the log semi-axes), as its eigen-decomposition `eig`, leaves the three parameters from
/// `first` undetermined: a null direction (an eigenvalue at rounding level, 1e-12 of the
/// largest) with a component among them, or no curvature at all.
fn unobservable(eig: &nalgebra::SymmetricEigen<f64, nalgebra::Dyn>, first: usize) -> bool {
    let largest = eig.eigenvalues.iter().copied().fold(0.0, f64::max);
    !(largest.is_finite() && largest > 0.0)
        || (0..eig.eigenvalues.len()).any(|k| {
            eig.eigenvalues[k] <= 1e-12 * largest
                && eig.eigenvectors.column(k).rows(first, 3).norm() > 0.1
        })
}

/// Longest over shortest semi-axis beyond which a solution is [`TriangulationError::Degenerate`]:
/// no target's enclosing ellipsoid is 10⁴ times longer than it is thick, while an ill-posed
/// refinement drives a log semi-axis down without bound (seen on a 10-view window of the
/// tumbling recording, where a 10⁻¹⁶ change of the poses decided between a fit and an axis of
/// exactly 0 m).
pub const MAX_ASPECT_RATIO: f64 = 1e4;

/// Refuses a solution that cannot be published: non-finite or non-positive (extreme input
/// scales overflow, e.g. exp of a log semi-axis; found by a property test) or degenerate.
fn check_usable(e: &Ellipsoid) -> Result<(), TriangulationError> {
    let a = e.semi_axes;
    if !(a.iter().all(|v| v.is_finite()) && e.center.iter().all(|c| c.is_finite())) {
        return Err(TriangulationError::NotAnEllipsoid);
    }
    let (longest, shortest) = (a.max(), a.min());
    if !(shortest > 0.0 && longest <= MAX_ASPECT_RATIO * shortest) {
        return Err(TriangulationError::Degenerate {
            semi_axes: [a[0], a[1], a[2]],
        });
    }
    Ok(())
}

/// One observation: the ellipse seen in an image, as the Gaussian `N(μ, Σ)` whose 1-σ contour it
/// is (undistorted pixels), and the 3×4 camera matrix `P` of that image.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct View {
    pub observation: Gaussian2,
    pub projection: Matrix3x4<f64>,
}

impl View {
    /// A view from its observation and camera matrix.
    pub fn new(observation: Gaussian2, projection: Matrix3x4<f64>) -> Self {
        Self {
            observation,
            projection,
        }
    }

    /// A view from an observed dual conic `C*` (any scale and sign) and its camera matrix.
    /// Errors (as [`TriangulationError::InvalidView`] with index 0) when `C*` is no ellipse.
    pub fn from_dual_conic(
        conic: &DualConic,
        projection: Matrix3x4<f64>,
    ) -> Result<Self, TriangulationError> {
        let observation = conic
            .to_gaussian()
            .map_err(|_| TriangulationError::InvalidView {
                view: 0,
                reason: "the dual conic is not a finite ellipse",
            })?;
        Ok(Self::new(observation, projection))
    }

    /// A view from a pinhole camera at `pose` (world → camera): `P = K [R | t]`. Lens
    /// distortion is ignored: `observation` must be in undistorted pixels.
    pub fn from_camera(observation: Gaussian2, camera: &Camera, pose: &Pose) -> Self {
        Self::new(observation, camera.projection_matrix(pose))
    }

    /// The camera centre `C` (world), the right null vector of `P`: `−M⁻¹ p₄` with
    /// `P = [M | p₄]`. `None` for a camera at infinity (singular `M`) or non-finite `P`.
    pub fn camera_center(&self) -> Option<Point3<f64>> {
        let (m, p4) = split_projection(&self.projection);
        let m_inv = invertible_3x3(&m)?;
        let c = -(m_inv * p4);
        c.iter().all(|v| v.is_finite()).then_some(Point3::from(c))
    }

    /// The unit viewing direction (world) of the ray through the observed ellipse centre,
    /// pointing forward: `sign(det M) · M⁻¹ (μx, μy, 1)`. `None` as for [`View::camera_center`].
    pub fn viewing_direction(&self) -> Option<Vector3<f64>> {
        let (m, _) = split_projection(&self.projection);
        let m_inv = invertible_3x3(&m)?;
        let mu = self.observation.mean;
        let d = m_inv * Vector3::new(mu.x, mu.y, 1.0) * m.determinant().signum();
        let n = d.norm();
        (n.is_finite() && n > 0.0).then(|| d / n)
    }
}

fn split_projection(p: &Matrix3x4<f64>) -> (Matrix3<f64>, Vector3<f64>) {
    (
        p.fixed_view::<3, 3>(0, 0).into_owned(),
        p.column(3).into_owned(),
    )
}

/// `M⁻¹` when `M` is finite and far enough from singular (relative to its scale).
fn invertible_3x3(m: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    if !m.iter().all(|v| v.is_finite()) {
        return None;
    }
    let scale = m.norm();
    let det = m.determinant();
    if !(scale > 0.0) || det.abs() <= 1e-12 * scale.powi(3) {
        return None;
    }
    m.try_inverse()
}

// ---------------------------------------------------------------------------------------------
// Half-vectorisation and the B matrix (Rubino et al.; reference notes §3 "The linear system").
// ---------------------------------------------------------------------------------------------

/// vech order of a symmetric 4×4 quadric: the row-wise upper triangle
/// `[Q00 Q01 Q02 Q03 Q11 Q12 Q13 Q22 Q23 Q33]` (LfD; Matlab `sym2vec`).
const QUADRIC_VECH: [(usize, usize); 10] = [
    (0, 0),
    (0, 1),
    (0, 2),
    (0, 3),
    (1, 1),
    (1, 2),
    (1, 3),
    (2, 2),
    (2, 3),
    (3, 3),
];

/// vech order of a symmetric 3×3 conic: `[C00 C01 C02 C11 C12 C22]`.
const CONIC_VECH: [(usize, usize); 6] = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)];

fn vech_conic(c: &Matrix3<f64>) -> SVector<f64, 6> {
    SVector::<f64, 6>::from_fn(|r, _| {
        let (i, j) = CONIC_VECH[r];
        c[(i, j)]
    })
}

#[cfg(test)]
fn vech_quadric(q: &Matrix4<f64>) -> SVector<f64, 10> {
    SVector::<f64, 10>::from_fn(|r, _| {
        let (i, j) = QUADRIC_VECH[r];
        q[(i, j)]
    })
}

fn unvech_quadric(w: &[f64]) -> Matrix4<f64> {
    let mut q = Matrix4::zeros();
    for (k, &(i, j)) in QUADRIC_VECH.iter().enumerate() {
        q[(i, j)] = w[k];
        q[(j, i)] = w[k];
    }
    q
}

/// `B` (6×10) with `vech(P Q Pᵀ) = B vech(Q)` for every symmetric `Q`, built from the
/// definition: `(P Q Pᵀ)ᵢⱼ = Σₖₗ Pᵢₖ Qₖₗ Pⱼₗ`, where an off-diagonal `Qₖₗ = Qₗₖ` appears twice.
/// Equal to LfD's `compute_B` (notes §3).
fn b_matrix(p: &Matrix3x4<f64>) -> SMatrix<f64, 6, 10> {
    SMatrix::<f64, 6, 10>::from_fn(|r, c| {
        let (i, j) = CONIC_VECH[r];
        let (k, l) = QUADRIC_VECH[c];
        if k == l {
            p[(i, k)] * p[(j, k)]
        } else {
            p[(i, k)] * p[(j, l)] + p[(i, l)] * p[(j, k)]
        }
    })
}

// ---------------------------------------------------------------------------------------------
// Validation and preconditioning.
// ---------------------------------------------------------------------------------------------

/// A validated view with its preconditioned data.
struct Prepared {
    /// `P' = H⁻¹ P` (before the 3-D centring), scaled to unit Frobenius norm.
    p_pre: Matrix3x4<f64>,
    /// `vech(C')`, `C' = H⁻¹ C H⁻ᵀ`, normalised so that its last element is −1.
    c_pre: SVector<f64, 6>,
}

fn validate_view(index: usize, view: &View) -> Result<Gaussian2, TriangulationError> {
    let obs = &view.observation;
    if !obs
        .mean
        .iter()
        .chain(obs.covariance.iter())
        .chain(view.projection.iter())
        .all(|v| v.is_finite())
    {
        return Err(TriangulationError::NonFinite { view: index });
    }
    // The fields are public, so re-validate (symmetric positive definite covariance).
    let obs =
        Gaussian2::new(obs.mean, obs.covariance).map_err(|_| TriangulationError::InvalidView {
            view: index,
            reason: "the observed covariance is not symmetric positive definite",
        })?;
    let (m, _) = split_projection(&view.projection);
    if invertible_3x3(&m).is_none() {
        return Err(TriangulationError::InvalidView {
            view: index,
            reason: "the camera matrix has a singular left 3×3 block (camera at infinity)",
        });
    }
    Ok(obs)
}

/// Per-ellipse preconditioning (Rubino et al.; notes §3): with `m` the ellipse centre and
/// `l = √(a² + b²)`, `H = [[l, 0, mx], [0, l, my], [0, 0, 1]]` maps a unit-size conic at the
/// origin onto the observed one, so `C' = H⁻¹ C H⁻ᵀ` has entries of order 1 whatever the
/// ellipse's position and size in pixels, and `P' = H⁻¹ P` keeps `C' = P' Q Pᵀ'`.
///
/// `P'` is further scaled to unit Frobenius norm: `B` is quadratic in `P`, so this only rescales
/// the view's unknown scale `sᵢ` in the exact case, and balances the views' rows otherwise.
fn precondition(obs: &Gaussian2, p: &Matrix3x4<f64>) -> Prepared {
    let e = obs.to_ellipse();
    let l = e.semi_major.hypot(e.semi_minor);
    let (mx, my) = (obs.mean.x, obs.mean.y);
    let h_inv = Matrix3::new(1.0 / l, 0.0, -mx / l, 0.0, 1.0 / l, -my / l, 0.0, 0.0, 1.0);
    let c = obs.to_dual_conic().0;
    let c_pre = h_inv * c * h_inv.transpose();
    let c_pre = (c_pre + c_pre.transpose()) * 0.5;
    // H⁻¹ leaves the (2, 2) entry at −1; normalise anyway, as the notes prescribe.
    let c_vech = vech_conic(&c_pre) / -c_pre[(2, 2)];
    let p_pre = h_inv * p;
    Prepared {
        p_pre: p_pre / p_pre.norm(),
        c_pre: c_vech,
    }
}

// ---------------------------------------------------------------------------------------------
// The closed form.
// ---------------------------------------------------------------------------------------------

/// Result of one linear solve.
struct Pass {
    /// The dual quadric in world coordinates, normalised so that `Q[3][3] = −1`.
    dual_quadric: Matrix4<f64>,
    /// `σ_min / σ_next` of the system matrix: ≈ 0 when the solution is an isolated null vector.
    null_ratio: f64,
    /// The solution `Q''` in the pass's own frame (before `T · Tᵀ`), unnormalised.
    #[cfg_attr(not(test), allow(dead_code))]
    local: Matrix4<f64>,
    /// `σ_max / σ_min`, the condition number of the system matrix.
    #[cfg_attr(not(test), allow(dead_code))]
    condition: f64,
}

/// Solves `M w = 0`, `M` the 6n × (10 + n) matrix whose block row i is
/// `[Bᵢ, 0, …, −vech(C'ᵢ) (column 10 + i), …, 0]` (Rubino et al.), for cameras `P'ᵢ T`:
/// the quadric `Q''` is then expressed in the frame `X = T X''` and `Q = T Q'' Tᵀ`.
/// Iterations allowed to the SVD of the stacked system (it converges in a few hundred).
const SVD_MAX_ITERATIONS: usize = 10_000;

fn solve_pass(views: &[Prepared], t: &Matrix4<f64>) -> Result<Pass, TriangulationError> {
    let n = views.len();
    let cols = 10 + n;
    let mut m = DMatrix::<f64>::zeros(6 * n, cols);
    for (i, v) in views.iter().enumerate() {
        let p = v.p_pre * t;
        let p = p / p.norm();
        m.view_mut((6 * i, 0), (6, 10)).copy_from(&b_matrix(&p));
        m.view_mut((6 * i, 10 + i), (6, 1)).copy_from(&(-v.c_pre));
    }
    // Non-finite entries (extreme input scales overflow) never converge: refuse them, and cap
    // the iterations (nalgebra's 0 means "until convergence", which denormal-ridden matrices
    // may not reach: a hang found by the `extreme_scales_never_panic` property test).
    if !m.iter().all(|v| v.is_finite()) {
        return Err(TriangulationError::SvdFailed);
    }
    let svd = SVD::try_new(m, false, true, f64::EPSILON, SVD_MAX_ITERATIONS)
        .ok_or(TriangulationError::SvdFailed)?;
    let v_t = svd.v_t.as_ref().ok_or(TriangulationError::SvdFailed)?;
    let sv = &svd.singular_values;
    let k = sv.len();
    // n ≥ 3 ⇒ 6n ≥ 10 + n, so V has all 10 + n right singular vectors and sv is sorted.
    if k != cols || v_t.nrows() != cols {
        return Err(TriangulationError::SvdFailed);
    }
    let (s_min, s_next) = (sv[k - 1], sv[k - 2]);
    // A second (numerically) null direction means the data fit a whole family of quadrics:
    // report the ratio as 1 then, whatever the rounding noise makes of σ_min / σ_next.
    let null_ratio = if s_next > 1e-10 * sv[0] {
        s_min / s_next
    } else {
        1.0
    };
    let w: Vec<f64> = (0..10).map(|j| v_t[(k - 1, j)]).collect();
    let local = unvech_quadric(&w);
    let q = t * local * t.transpose();
    let q = (q + q.transpose()) * 0.5;
    let s = -q[(3, 3)];
    if !(s.abs() > 1e-14 * q.abs().max()) || !q.iter().all(|v| v.is_finite()) {
        return Err(TriangulationError::NotAnEllipsoid);
    }
    Ok(Pass {
        dual_quadric: q / s,
        null_ratio,
        local,
        condition: sv[0] / s_min,
    })
}

/// `T = [[s I, c], [0, 1]]`: the frame centred on `c` with unit `s` (`X = T X''`).
fn centring(c: &Vector3<f64>, s: f64) -> Matrix4<f64> {
    let mut t = Matrix4::identity() * s;
    t[(3, 3)] = 1.0;
    t.fixed_view_mut::<3, 1>(0, 3).copy_from(c);
    t
}

/// The closed form with its diagnostics (used by [`triangulate`]).
struct ClosedForm {
    ellipsoid: Ellipsoid,
    null_ratio: f64,
    baseline_deg: f64,
}

fn closed_form(views: &[View], options: &Options) -> Result<ClosedForm, TriangulationError> {
    options.validate()?;
    if views.len() < MIN_VIEWS {
        return Err(TriangulationError::TooFewViews {
            got: views.len(),
            min: MIN_VIEWS,
        });
    }
    let mut prepared = Vec::with_capacity(views.len());
    for (i, v) in views.iter().enumerate() {
        let obs = validate_view(i, v)?;
        prepared.push(precondition(&obs, &v.projection));
    }
    let angle_deg = baseline_angle(views);
    if !(angle_deg >= options.min_baseline_deg) {
        return Err(TriangulationError::SmallBaseline {
            angle_deg,
            min_deg: options.min_baseline_deg,
        });
    }

    // Pass 1: the world frame as is.
    let first = solve_pass(&prepared, &Matrix4::identity())?;
    // Pass 2 (LfD `compute_estimates`, with the sign fixed as in the notes): re-solve in a frame
    // centred on the first-pass centre c, X = T X'' with T = [[s I, c], [0, 1]], i.e. cameras
    // P'·T, then Q = T Q'' Tᵀ. (LfD and Zins use P'·[[I, −c], [0, 1]], which puts the ellipsoid
    // at 2c instead of at the origin; exact data give the same answer either way, but with noise
    // the +c form is much better conditioned — notes §3.) Beyond the notes, the frame is also
    // scaled by the first-pass size s (Hartley-style isotropic normalisation), so that Q'' is
    // close to diag(1, 1, 1, −1) and its 10 entries are of comparable size.
    let q1 = &first.dual_quadric;
    let c1 = -q1.fixed_view::<3, 1>(0, 3).into_owned();
    let shape1 = q1.fixed_view::<3, 3>(0, 0).into_owned() + c1 * c1.transpose();
    let size1 = (shape1.trace().abs() / 3.0).sqrt();
    let scale = if size1.is_finite() && size1 > 0.0 {
        size1
    } else {
        1.0
    };
    if !c1.iter().all(|v| v.is_finite()) {
        return Err(TriangulationError::NotAnEllipsoid);
    }
    let second = solve_pass(&prepared, &centring(&c1, scale))?;

    if !(second.null_ratio <= options.max_null_ratio) {
        return Err(TriangulationError::IllConditioned {
            ratio: second.null_ratio,
            max: options.max_null_ratio,
        });
    }
    let ellipsoid = Ellipsoid::from_dual_quadric(&second.dual_quadric)
        .map_err(|_| TriangulationError::NotAnEllipsoid)?;
    check_in_front(views, &ellipsoid)?;
    Ok(ClosedForm {
        ellipsoid,
        null_ratio: second.null_ratio,
        baseline_deg: angle_deg,
    })
}

/// Signed clearance of the ellipsoid in front of the camera's principal plane, relative to its
/// half-extent: > 0 iff the whole ellipsoid is in front (its image is then an ellipse).
fn front_clearance(p: &Matrix3x4<f64>, e: &Ellipsoid) -> f64 {
    let (m, _) = split_projection(p);
    let sign = m.determinant().signum();
    let row = p.row(2).transpose() * sign;
    let normal = Vector3::new(row[0], row[1], row[2]);
    let depth = row.dot(&Vector4::new(e.center.x, e.center.y, e.center.z, 1.0));
    depth
        - (normal.transpose() * e.shape_matrix() * normal)[(0, 0)]
            .max(0.0)
            .sqrt()
}

fn check_in_front(views: &[View], e: &Ellipsoid) -> Result<(), TriangulationError> {
    for (i, v) in views.iter().enumerate() {
        if !(front_clearance(&v.projection, e) > 0.0) {
            return Err(TriangulationError::NotInFront { view: i });
        }
    }
    Ok(())
}

/// The closed-form ellipsoid of Rubino et al. (TPAMI 2018) from ≥ 3 views, with the default
/// degeneracy thresholds of [`Options`].
///
/// Each view gives `s_i vech(C_i) = B_i vech(Q)` (6 equations, one extra unknown scale); the
/// stacked 6n × (10 + n) homogeneous system is solved by SVD, after per-ellipse preconditioning
/// and a second, centred pass (see the module notes and [`Options`] for the checks).
pub fn triangulate_closed_form(views: &[View]) -> Result<Ellipsoid, TriangulationError> {
    closed_form(views, &Options::default()).map(|c| c.ellipsoid)
}

/// The largest angle (degrees, in [0, 90]) between two viewing *lines* — the rays through the
/// observed ellipse centres (see [`View::viewing_direction`]). Lines, not directions: two views
/// from opposite sides along the same axis see nearly the same silhouette, and constrain the
/// extent along that axis only through perspective. 0 for fewer than two usable views.
pub fn baseline_angle(views: &[View]) -> f64 {
    let dirs: Vec<Vector3<f64>> = views.iter().filter_map(View::viewing_direction).collect();
    let mut min_abs_cos: f64 = 1.0;
    for (i, a) in dirs.iter().enumerate() {
        for b in &dirs[i + 1..] {
            min_abs_cos = min_abs_cos.min(a.dot(b).abs());
        }
    }
    min_abs_cos.clamp(0.0, 1.0).acos().to_degrees()
}

// ---------------------------------------------------------------------------------------------
// Options and the full pipeline.
// ---------------------------------------------------------------------------------------------

/// Thresholds and refinement settings (missing fields deserialise to their defaults).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Options {
    /// Smallest accepted [`baseline_angle`] (degrees). Default 30°.
    ///
    /// When all views look along nearly the same line, the silhouettes hardly constrain the
    /// ellipsoid's extent along that line (their cones differ only by perspective): exact
    /// ellipses still give the exact answer, but with pixel noise the closed form returns
    /// arbitrary extents. Measured on TANGO (10 views at 5–15 m within a cone of directions,
    /// 20 seeds, ellipses with Gaussian noise on their parameters, closed form, subsets passing
    /// the `max_null_ratio` check): mean centre error at 0.5 / 1 / 2 px of 0.09 / 0.02 / 0.07 m
    /// for a 4.7° baseline, 0.004 / 0.55 / 0.77 m at 15.5°, 0.003 / 0.007 / 0.57 m at 23°,
    /// 0.003 / 0.005 / 0.010 m at 31° and 0.002 / 0.003 / 0.007 m at 62°. Lower it for precise
    /// ellipses; this is a geometric check done before solving.
    pub min_baseline_deg: f64,
    /// Largest accepted `σ_min / σ_next` of the (preconditioned, centred) system matrix
    /// (taken as 1 when `σ_next ≤ 1e-10 σ_max`: a second null vector). The solution is the
    /// right singular vector of `σ_min`; when `σ_next` is about as small, another direction
    /// fits the data almost as well and the solution is not determined. Default 0.5: in the
    /// measurements above, well-spread views gave ratios ≤ 0.4 at 2 px noise, while
    /// ambiguous configurations reached 0.5–0.9. Noise-free data give ≈ 1e-13.
    pub max_null_ratio: f64,
    /// Run the Levenberg–Marquardt refinement after the closed form. Default true.
    pub refine: bool,
    /// Iteration cap of the refinement. Default 100.
    pub max_iterations: usize,
    /// Relative decrease of the cost below which the refinement stops. Default 1e-10.
    pub tolerance: f64,
    /// Scale `k` (px) of a Cauchy loss on each view's residual in the refinement: the cost is
    /// `Σᵢ k² ln(1 + ‖rᵢ‖²/k²)` instead of `Σᵢ ‖rᵢ‖²`, so a view whose ellipse is off by many
    /// `k` (a gross miss of the network) pulls with a force that falls as `1/‖rᵢ‖` instead of
    /// growing with it. 0: plain least squares. Default 3 px: with the bundled model's ellipses
    /// (Table III in docs/ACCURACY.md) it halves the fly-around's centre error (11.8 → 5.7 cm)
    /// and costs the tumbling recording 1.5 → 1.6 cm; exact ellipses are unaffected (zero
    /// residuals are where the loss is quadratic).
    pub robust_scale_px: f64,
    /// The target's known dimensions (full extents along its principal axes, m, as in
    /// [`Ellipsoid::from_dimensions`]), or `None` (the default) to estimate them.
    ///
    /// The paper models the target by an ellipsoid built from its coarse dimensions (§III-A),
    /// so a GNC user usually knows them. With them the refinement holds the semi-axes at these
    /// values and fits the centre and the orientation only (6 parameters instead of 9): ellipse
    /// errors can no longer be traded between axis lengths and axis directions (Table III in
    /// docs/ACCURACY.md: the orientation error halves with the bundled model's ellipses). Which of
    /// the closed form's principal axes carries which known axis is not known either (with
    /// TANGO's 0.400 and 0.375 m semi-axes noise swaps them), so the refinement starts from
    /// every distinct assignment and keeps the lowest cost (see [`refine`]). The closed form is
    /// unchanged, and so is the reported closed-form ellipsoid.
    pub known_dimensions: Option<[f64; 3]>,
    /// Factor on every covariance the refinement reports (centre, orientation and their cross
    /// block; variances, so the standard deviations grow by its square root). Default 1: the
    /// covariance as the refinement derives it, which assumes the views' ellipse errors to be
    /// independent. The network's are not (nearby views see the target alike, and a bias
    /// common to all views cannot show in the residuals at all), so on a recording with
    /// ground truth `gaussloc triangulate` prints the NEES (see [`nees`]): the mean centre
    /// NEES over 3 is about the factor that makes the centre's covariance honest there
    /// (docs/ACCURACY.md, bundled model: about 13 on the fly-around, 3 on the tumbling recording).
    pub covariance_scale: f64,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            min_baseline_deg: 30.0,
            max_null_ratio: 0.5,
            refine: true,
            max_iterations: 100,
            tolerance: 1e-10,
            robust_scale_px: 3.0,
            known_dimensions: None,
            covariance_scale: 1.0,
        }
    }
}

impl Options {
    /// Checks every option's range ([`TriangulationError::InvalidOptions`] names the first one
    /// out of it); [`triangulate`], [`refine`] and the node's parameters call it.
    pub(crate) fn validate(&self) -> Result<(), TriangulationError> {
        if !(self.min_baseline_deg.is_finite() && self.min_baseline_deg >= 0.0) {
            return Err(TriangulationError::InvalidOptions(
                "min_baseline_deg must be finite and ≥ 0",
            ));
        }
        if !(self.max_null_ratio.is_finite() && self.max_null_ratio > 0.0) {
            return Err(TriangulationError::InvalidOptions(
                "max_null_ratio must be finite and > 0",
            ));
        }
        if !(self.tolerance.is_finite() && self.tolerance >= 0.0) {
            return Err(TriangulationError::InvalidOptions(
                "tolerance must be finite and ≥ 0",
            ));
        }
        if !(self.robust_scale_px.is_finite() && self.robust_scale_px >= 0.0) {
            return Err(TriangulationError::InvalidOptions(
                "robust_scale_px must be finite and ≥ 0",
            ));
        }
        if !(self.covariance_scale.is_finite() && self.covariance_scale > 0.0) {
            return Err(TriangulationError::InvalidOptions(
                "covariance_scale must be finite and > 0",
            ));
        }
        if let Some(d) = self.known_dimensions
            && !d.iter().all(|v| v.is_finite() && *v > 0.0)
        {
            return Err(TriangulationError::InvalidOptions(
                "known_dimensions must be finite and > 0",
            ));
        }
        Ok(())
    }
}

/// A refined ellipsoid with its uncertainty.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Refined {
    /// The refined ellipsoid (semi-axes sorted in decreasing order).
    pub ellipsoid: Ellipsoid,
    /// Covariance of the centre (m²): the centre block of `σ² (JᵀJ)⁻¹` at the optimum, with
    /// `σ² = cost / (5n − p)` the residual variance, `p` the parameters fitted (9, or 6 with
    /// [`Options::known_dimensions`]) (Gauss–Newton / Cramér–Rao approximation), times
    /// [`Options::covariance_scale`].
    pub center_covariance: Matrix3<f64>,
    /// Covariance of the orientation (rad²): of a small rotation vector `ω` about the axes of
    /// the poses' frame, the estimate being `exp([ω]ₓ) R` (the rotation block of ROS'
    /// `PoseWithCovariance`), from the same `σ² (JᵀJ)⁻¹`. `None` when `JᵀJ` is singular in a
    /// direction with a rotation part: an orientation the views cannot determine (e.g. a
    /// rotation about an axis of symmetry, where a pseudo-inverse would claim zero variance).
    /// For TANGO, whose two long axes differ by 6 %, the variance about the short axis is
    /// the largest by far: the views hardly tell the long axes apart (docs/ACCURACY.md).
    pub orientation_covariance: Option<Matrix3<f64>>,
    /// Cross-covariance of the centre and that rotation vector, `E[δc ωᵀ]` (m·rad), from the
    /// same `σ² (JᵀJ)⁻¹`; `None` exactly when [`Refined::orientation_covariance`] is.
    pub center_orientation_covariance: Option<Matrix3<f64>>,
    /// `√(Σᵢ ‖rᵢ‖² / n)`: RMS over views of the per-view residual norm (px), see [`refine`].
    pub rms_residual_px: f64,
    /// `√(Σᵢ W2²ᵢ / n)`: RMS over views of the exact Wasserstein-2 distance between the
    /// projected and the observed Gaussians (px).
    pub rms_w2_px: f64,
    /// Levenberg–Marquardt iterations run (Jacobian evaluations after the first).
    pub iterations: usize,
    /// Number of views in the cost.
    pub views_used: usize,
}

impl Refined {
    /// The 6×6 covariance of `(centre, rotation vector)` in the order and frame of ROS'
    /// `PoseWithCovariance` (`x, y, z`, then the rotations about the fixed `X, Y, Z` axes);
    /// `None` without an orientation covariance.
    pub fn pose_covariance(&self) -> Option<Matrix6<f64>> {
        let (oo, co) = (
            self.orientation_covariance?,
            self.center_orientation_covariance?,
        );
        let mut m = Matrix6::zeros();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&self.center_covariance);
        m.fixed_view_mut::<3, 3>(0, 3).copy_from(&co);
        m.fixed_view_mut::<3, 3>(3, 0).copy_from(&co.transpose());
        m.fixed_view_mut::<3, 3>(3, 3).copy_from(&oo);
        Some(m)
    }

    /// The orientation's 1-σ about each principal axis (degrees, longest axis first): the
    /// square roots of `uₖᵀ Σ_ω uₖ` for the axis directions `uₖ`; `None` with no covariance.
    pub fn orientation_sigma_deg(&self) -> Option<[f64; 3]> {
        let cov = self.orientation_covariance?;
        let axes = self.ellipsoid.orientation.matrix();
        Some([0, 1, 2].map(|k| {
            let u = axes.column(k);
            u.dot(&(cov * u)).max(0.0).sqrt().to_degrees()
        }))
    }
}

/// The output of [`triangulate`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    /// The closed form of Rubino et al.
    pub closed_form: Ellipsoid,
    /// The refinement, when [`Options::refine`] is set.
    pub refined: Option<Refined>,
    /// [`baseline_angle`] of the views (degrees).
    pub baseline_deg: f64,
    /// `σ_min / σ_next` of the closed-form system (see [`Options::max_null_ratio`]).
    pub null_ratio: f64,
}

impl Estimate {
    /// The best available ellipsoid: the refined one if any, else the closed form.
    pub fn ellipsoid(&self) -> &Ellipsoid {
        self.refined
            .as_ref()
            .map_or(&self.closed_form, |r| &r.ellipsoid)
    }
}

/// Triangulates an ellipsoid from ≥ 3 views: the closed form of Rubino et al., then (if
/// `options.refine`) the Levenberg–Marquardt refinement of [`refine`].
///
/// Errors ([`TriangulationError`]): fewer than 3 views, non-finite or invalid views, a baseline
/// below `options.min_baseline_deg`, an ill-conditioned system, a solution that is no ellipsoid
/// or not in front of every camera.
///
/// ```
/// use gaussloc::camera::{Camera, Pose};
/// use gaussloc::geometry::{Ellipsoid, project_ellipsoid};
/// use gaussloc::triangulation::{triangulate, Options, View};
/// use nalgebra::{Point3, Rotation3, Vector3};
///
/// let tango = Ellipsoid::from_dimensions([0.80, 0.75, 0.32]).unwrap()
///     .with_center(Point3::new(0.1, -0.05, 0.2)).unwrap();
/// let camera = Camera::speed();
/// // Three cameras 8 m away, looking at the origin along −x, −y and −z of the body.
/// let views: Vec<View> = [
///     Rotation3::face_towards(&-Vector3::x(), &Vector3::z()),
///     Rotation3::face_towards(&-Vector3::y(), &Vector3::z()),
///     Rotation3::face_towards(&-Vector3::z(), &Vector3::y()),
/// ]
/// .iter()
/// .map(|cam_to_world| {
///     let rotation = cam_to_world.inverse();
///     let centre = -(cam_to_world * Vector3::new(0.0, 0.0, 8.0));
///     let pose = Pose::new(rotation, -(rotation * centre)).unwrap();
///     let ellipse = project_ellipsoid(&tango, &camera, &pose).unwrap();
///     View::from_camera(ellipse, &camera, &pose)
/// })
/// .collect();
/// let estimate = triangulate(&views, &Options::default()).unwrap();
/// let e = estimate.ellipsoid();
/// assert!((e.center - tango.center).norm() < 1e-6);
/// assert!((e.semi_axes - Vector3::new(0.40, 0.375, 0.16)).norm() < 1e-6);
/// ```
pub fn triangulate(views: &[View], options: &Options) -> Result<Estimate, TriangulationError> {
    let cf = closed_form(views, options)?;
    let refined = if options.refine {
        Some(refine(views, &cf.ellipsoid, options)?)
    } else {
        None
    };
    check_usable(&cf.ellipsoid)?;
    if let Some(r) = &refined {
        check_usable(&r.ellipsoid)?;
    }
    Ok(Estimate {
        closed_form: cf.ellipsoid,
        refined,
        baseline_deg: cf.baseline_deg,
        null_ratio: cf.null_ratio,
    })
}

// ---------------------------------------------------------------------------------------------
// Refinement (beyond the paper).
// ---------------------------------------------------------------------------------------------

/// `Σ^{1/2}` of a 2×2 SPD matrix in closed form: `(Σ + √det Σ · I) / √(tr Σ + 2√det Σ)`
/// (Cayley–Hamilton; the same identity as the notes' §1.3 W2 formula).
fn sqrt_spd2(s: &nalgebra::Matrix2<f64>) -> nalgebra::Matrix2<f64> {
    let det = (s[(0, 0)] * s[(1, 1)] - s[(0, 1)] * s[(1, 0)]).max(0.0);
    let sd = det.sqrt();
    let t = (s.trace() + 2.0 * sd).max(f64::MIN_POSITIVE).sqrt();
    (s + nalgebra::Matrix2::identity() * sd) / t
}

/// The 9 parameters: centre (3), rotation-vector increment about `base` (3), log semi-axes (3).
type Params = SVector<f64, 9>;

fn ellipsoid_at(base: &Rotation3<f64>, x: &Params) -> Ellipsoid {
    Ellipsoid {
        semi_axes: Vector3::new(x[6].exp(), x[7].exp(), x[8].exp()),
        center: Point3::new(x[0], x[1], x[2]),
        orientation: base * Rotation3::new(Vector3::new(x[3], x[4], x[5])),
    }
}

/// `P Q* Pᵀ` as a Gaussian, when the ellipsoid is entirely in front of the camera.
fn project_with(p: &Matrix3x4<f64>, e: &Ellipsoid) -> Option<Gaussian2> {
    if !(front_clearance(p, e) > 0.0) {
        return None;
    }
    DualConic::project(p, &e.dual_quadric()).to_gaussian().ok()
}

/// An observation with its precomputed covariance square root.
struct Target {
    obs: Gaussian2,
    root: nalgebra::Matrix2<f64>,
}

/// Per-view residual (5): `μ_p − μ_o`, and `Σ_p^{1/2} − Σ_o^{1/2}` as `(d₀₀, √2 d₀₁, d₁₁)`, so
/// that `‖r‖² = |Δμ|² + ‖Σ_p^{1/2} − Σ_o^{1/2}‖²_F`. That is W2² exactly when the covariances
/// commute, and an upper bound close to it otherwise (W2's covariance part is the Bures
/// distance, `min_U ‖Σ_p^{1/2} − Σ_o^{1/2} U‖_F` over rotations U). Unlike W2 itself it is a
/// smooth sum of squares, which Gauss–Newton needs.
///
/// With a robust scale `k > 0` each view's block is scaled by `√(ρ(s)/s)`, `s = ‖rᵢ‖²`,
/// `ρ(s) = k² ln(1 + s/k²)` (Cauchy), so that the block's squared norm is `ρ(s)`: least squares
/// on the scaled residuals minimises the robust cost exactly, and the numeric Jacobian of
/// [`jacobian`] differentiates the scaling too (the "square-rooted ρ" form of a robust loss,
/// rather than iteratively reweighted least squares, which would need its own convergence test).
fn residuals(
    views: &[View],
    targets: &[Target],
    e: &Ellipsoid,
    robust_scale_px: f64,
) -> Option<nalgebra::DVector<f64>> {
    let mut r = nalgebra::DVector::zeros(5 * views.len());
    for (i, (v, t)) in views.iter().zip(targets).enumerate() {
        let g = project_with(&v.projection, e)?;
        let d_mu = g.mean - t.obs.mean;
        let d_root = sqrt_spd2(&g.covariance) - t.root;
        let ri = [
            d_mu.x,
            d_mu.y,
            d_root[(0, 0)],
            std::f64::consts::SQRT_2 * d_root[(0, 1)],
            d_root[(1, 1)],
        ];
        let mut block = nalgebra::SVector::<f64, 5>::from(ri);
        block *= cauchy_scale_of(&block, robust_scale_px);
        r.rows_mut(5 * i, 5).copy_from(&block);
    }
    r.iter().all(|v| v.is_finite()).then_some(r)
}

/// `√(ρ(s)/s)` of the Cauchy loss `ρ(s) = k² ln(1 + s/k²)`; 1 for `k = 0` (no robust loss).
/// Near `s = 0` it is `√(1 − s/(2k²) + …)`: `ln_1p` keeps it accurate there.
fn cauchy_scale(s: f64, k: f64) -> f64 {
    if k == 0.0 || s == 0.0 {
        return 1.0;
    }
    let k2 = k * k;
    (k2 * (s / k2).ln_1p() / s).sqrt()
}

/// [`cauchy_scale`] of a residual block, also when `‖r‖²` overflows although `r` is finite (a
/// view absurdly far off): then `ρ(s)/s` is taken through `ln s = 2 ln m + ln ‖r/m‖²`, `m` the
/// largest |rᵢ| (and `ln(1 + s/k²) = ln s − ln k²` to double precision once `s/k² > e⁴⁰`), so
/// the robust loss still discounts the view instead of turning the whole residual non-finite.
/// A non-finite entry gives NaN, which [`residuals`] reports as no residual.
fn cauchy_scale_of(block: &nalgebra::SVector<f64, 5>, k: f64) -> f64 {
    let s = block.norm_squared();
    if s.is_finite() || k == 0.0 {
        return cauchy_scale(s, k);
    }
    let m = block.amax();
    let t = (block / m).norm_squared();
    let ln_x = 2.0 * (m / k).ln() + t.ln(); // ln(s/k²)
    let ln_term = if ln_x > 40.0 {
        ln_x
    } else {
        ln_x.exp().ln_1p()
    };
    k * ln_term.sqrt() / (m * t.sqrt())
}

/// Central-difference Jacobian (5n × 9) in the first `free` parameters (the other columns
/// zero); one-sided where a perturbed ellipsoid leaves the view of a camera, zero column if
/// both sides do.
fn jacobian(
    views: &[View],
    targets: &[Target],
    base: &Rotation3<f64>,
    x: &Params,
    r0: &nalgebra::DVector<f64>,
    robust: f64,
    free: usize,
) -> DMatrix<f64> {
    let mean_axis = (x[6].exp() + x[7].exp() + x[8].exp()) / 3.0;
    let mut j = DMatrix::zeros(r0.len(), 9);
    for k in 0..free {
        // Centre steps relative to the ellipsoid size; angles and log-axes are dimensionless.
        let h = if k < 3 { 1e-6 * mean_axis } else { 1e-6 };
        let mut xp = *x;
        xp[k] += h;
        let mut xm = *x;
        xm[k] -= h;
        let rp = residuals(views, targets, &ellipsoid_at(base, &xp), robust);
        let rm = residuals(views, targets, &ellipsoid_at(base, &xm), robust);
        let col = match (rp, rm) {
            (Some(p), Some(m)) => (p - m) / (2.0 * h),
            (Some(p), None) => (p - r0) / h,
            (None, Some(m)) => (r0 - m) / h,
            (None, None) => continue,
        };
        j.set_column(k, &col);
    }
    j
}

/// Levenberg–Marquardt refinement of `initial` over the 9 ellipsoid parameters (centre,
/// rotation-vector increment, log semi-axes — log so that the axes stay positive), minimising
/// `Σᵢ ‖rᵢ‖²` with the per-view residual `rᵢ = (μ_p − μ_o, Σ_p^{1/2} − Σ_o^{1/2})`, a
/// sum-of-squares form of the Wasserstein-2 distance between the projected Gaussian
/// `P Q* Pᵀ` and the observed one (px).
///
/// The algebraic closed form weights views by conic entries; this minimises a geometric image
/// error instead, and so approaches the maximum-likelihood estimate under pixel noise.
///
/// With `options.robust_scale_px = k > 0` (the default, 3 px) the cost is `Σᵢ ρ(‖rᵢ‖²)` with
/// the Cauchy loss `ρ(s) = k² ln(1 + s/k²)`: quadratic for residuals well below `k`, so small
/// Gaussian noise is treated as above, logarithmic far beyond it, so that a few grossly wrong
/// ellipses do not drag the estimate (the network's error tail; docs/ACCURACY.md Table III).
///
/// With `options.known_dimensions` the semi-axes are held at the known ones and only the
/// centre and orientation are fitted (6 parameters). The known semi-axes are put on
/// `initial`'s principal axes in each distinct order (up to 6), each start gets 5 iterations,
/// and the one of lowest cost then runs to convergence (the first on a tie, so the result is
/// deterministic): an axis swap of the closed form is then a different start, not a local
/// minimum to be stuck in.
///
/// Damping: Marquardt's scaled `λ diag(JᵀJ)` with Nielsen's update (λ shrinks by up to 3× on a
/// good step, doubles-and-more on a rejected one); a step is only accepted if it lowers the
/// cost, so the result is never worse (in cost) than its start. Stops when the relative
/// decrease falls below `options.tolerance`, the step below 1e-12 of the parameters, the cost
/// reaches zero, λ blows up, or after `options.max_iterations`.
pub fn refine(
    views: &[View],
    initial: &Ellipsoid,
    options: &Options,
) -> Result<Refined, TriangulationError> {
    options.validate()?;
    if views.len() < MIN_VIEWS {
        return Err(TriangulationError::TooFewViews {
            got: views.len(),
            min: MIN_VIEWS,
        });
    }
    let mut targets = Vec::with_capacity(views.len());
    for (i, v) in views.iter().enumerate() {
        let obs = validate_view(i, v)?;
        targets.push(Target {
            root: sqrt_spd2(&obs.covariance),
            obs,
        });
    }
    let init_ok = initial
        .semi_axes
        .iter()
        .chain(initial.center.iter())
        .chain(initial.orientation.matrix().iter())
        .all(|v| v.is_finite())
        && initial.semi_axes.iter().all(|&a| a > 0.0);
    if !init_ok {
        return Err(TriangulationError::InvalidInitial(
            "it must be finite with positive semi-axes",
        ));
    }
    check_in_front(views, initial)?;

    let robust = options.robust_scale_px;
    let fit = match options.known_dimensions {
        None => levenberg_marquardt(views, &targets, initial, 9, options)?,
        Some(dims) => {
            // Every start gets a few iterations (enough to fall into its basin), and only the
            // best is run to convergence: running every start to convergence cost several
            // times as much (on a development build), for the same Table III figures; with
            // this `triangulate` takes 2× the free refinement's time (docs/PERFORMANCE.md).
            let scout = Options {
                max_iterations: options.max_iterations.min(SCOUT_ITERATIONS),
                ..*options
            };
            let mut best: Option<Fit> = None;
            let mut first_error = None;
            for start in known_axis_starts(initial, dims) {
                // A start whose axes reach behind a camera cannot be projected: skip it (the
                // error is reported only if every start fails).
                let fit = check_in_front(views, &start)
                    .and_then(|()| levenberg_marquardt(views, &targets, &start, 6, &scout));
                match fit {
                    Ok(f) if best.as_ref().is_none_or(|b| f.cost < b.cost) => best = Some(f),
                    Ok(_) => {}
                    Err(e) => {
                        first_error.get_or_insert(e);
                    }
                }
            }
            // There is always at least one start, so no start at all cannot happen.
            let mut fit =
                best.ok_or_else(|| first_error.unwrap_or(TriangulationError::NotAnEllipsoid))?;
            if fit.iterations == scout.max_iterations && options.max_iterations > fit.iterations {
                let rest = Options {
                    max_iterations: options.max_iterations - fit.iterations,
                    ..*options
                };
                let more = levenberg_marquardt(views, &targets, &fit.ellipsoid, 6, &rest)?;
                fit = Fit {
                    iterations: fit.iterations + more.iterations,
                    ..more
                };
            }
            fit
        }
    };

    let n = views.len();
    let dof = (5 * n).saturating_sub(fit.free).max(1) as f64;
    // With a robust loss, `cost` and `j` are those of the scaled residuals: σ² (JᵀJ)⁻¹ is then
    // the usual first-order covariance of the M-estimate (views far out count as the few
    // pixels they are allowed to pull with), and the RMS residual below is the plain one.
    let sigma2 = fit.cost / dof;
    let mut jtj = fit.j.transpose() * &fit.j;
    // Fixed parameters have zero columns; a unit diagonal there leaves the free block's
    // inverse as it is (the matrix is block-diagonal) and keeps the Cholesky factor defined.
    for k in fit.free..9 {
        jtj[(k, k)] = 1.0;
    }
    let chol_inv = jtj.clone().cholesky().map(|c| c.inverse());
    // An orientation the views cannot determine (a rotation about an axis of symmetry) shows
    // as a null direction of the fitted block of JᵀJ with a rotation component; finite
    // differences leave its eigenvalue at rounding level (`a_sphere_has_no_orientation_covariance`),
    // where Cholesky may or may not fail, so it is checked here; a rotation the views do
    // determine, even TANGO's weak one about its short axis, sits orders of magnitude above
    // the 1e-12 threshold (`orientation_covariance_is_calibrated_and_names_the_weak_rotation`
    // would fail otherwise).
    let block = jtj.view((0, 0), (fit.free, fit.free)).into_owned();
    let eig = block.symmetric_eigen();
    let rotation_unobservable = unobservable(&eig, 3);
    let singular = chol_inv.is_none() || rotation_unobservable;
    // The pseudo-inverse gives a null direction zero variance: right for the centre when only
    // the rotation is undetermined (the centre's block is then the observable part's), wrong
    // when the centre itself is (a view's Jacobian column vanishing): then it has none
    // (infinite, published as unknown), not a "perfectly known" direction.
    let center_known = chol_inv.is_some() || !unobservable(&eig, 0);
    let inv = chol_inv
        .or_else(|| jtj.pseudo_inverse(1e-12).ok())
        .unwrap_or_else(|| DMatrix::from_element(9, 9, f64::INFINITY));
    let cov = inv * (sigma2 * options.covariance_scale);
    let center_covariance = if center_known {
        Matrix3::from_fn(|r, c| cov[(r, c)])
    } else {
        Matrix3::from_element(f64::INFINITY)
    };
    let e = fit.ellipsoid;
    // The rotation parameters are body-frame increments, `R exp([δ]ₓ)`, about the final
    // orientation (the loop re-bases after every step); `R exp([δ]ₓ) = exp([Rδ]ₓ) R`, so the
    // covariance in the poses' frame is `R C_δ Rᵀ`. A pseudo-inverse would give an unobservable
    // rotation zero variance, so then there is none.
    let rot = e.orientation.matrix();
    let orientation_covariance = (!singular).then(|| {
        let body = Matrix3::from_fn(|r, c| cov[(3 + r, 3 + c)]);
        let world = rot * body * rot.transpose();
        (world + world.transpose()) / 2.0
    });
    // ω = R δ, so E[δc ωᵀ] = E[δc δᵀ] Rᵀ.
    let center_orientation_covariance =
        (!singular).then(|| Matrix3::from_fn(|r, c| cov[(r, 3 + c)]) * rot.transpose());

    // Canonical form: sorted semi-axes, proper rotation (known axes: sorted as they are, so
    // that they come out exactly as given).
    let ellipsoid = if options.known_dimensions.is_some() {
        sort_axes(&e)
    } else {
        Ellipsoid::from_dual_quadric(&e.dual_quadric()).unwrap_or(e)
    };
    let plain_cost = if robust > 0.0 {
        residuals(views, &targets, &e, 0.0).map_or(f64::INFINITY, |r| r.norm_squared())
    } else {
        fit.cost
    };
    let rms_residual_px = (plain_cost / n as f64).sqrt();
    let w2_sum: f64 = views
        .iter()
        .zip(&targets)
        .map(|(v, t)| {
            project_with(&v.projection, &ellipsoid)
                .map_or(f64::INFINITY, |g| wasserstein2_squared(&g, &t.obs))
        })
        .sum();
    Ok(Refined {
        ellipsoid,
        center_covariance,
        orientation_covariance,
        center_orientation_covariance,
        rms_residual_px,
        rms_w2_px: (w2_sum / n as f64).sqrt(),
        iterations: fit.iterations,
        views_used: n,
    })
}

/// Iterations each start of the known-dimensions refinement gets before the best is chosen.
const SCOUT_ITERATIONS: usize = 5;

/// The starts of the known-dimensions refinement: `initial`'s centre and principal axes, with
/// the known semi-axes (`dims / 2`) in each distinct order along those axes.
fn known_axis_starts(initial: &Ellipsoid, dims: [f64; 3]) -> Vec<Ellipsoid> {
    const ORDERS: [[usize; 3]; 6] = [
        [0, 1, 2],
        [1, 0, 2],
        [0, 2, 1],
        [2, 1, 0],
        [1, 2, 0],
        [2, 0, 1],
    ];
    let mut starts: Vec<Ellipsoid> = Vec::with_capacity(6);
    for order in ORDERS {
        let semi_axes = Vector3::from_fn(|k, _| dims[order[k]] / 2.0);
        if starts.iter().all(|s| s.semi_axes != semi_axes) {
            starts.push(Ellipsoid {
                semi_axes,
                ..*initial
            });
        }
    }
    starts
}

/// `e` with its semi-axes in decreasing order, the orientation's columns permuted with them
/// (and the last one negated if that made the frame left-handed): the same ellipsoid.
fn sort_axes(e: &Ellipsoid) -> Ellipsoid {
    let mut order = [0, 1, 2];
    order.sort_by(|&i, &j| e.semi_axes[j].total_cmp(&e.semi_axes[i]));
    let m = e.orientation.matrix();
    let mut r = Matrix3::from_fn(|row, col| m[(row, order[col])]);
    if r.determinant() < 0.0 {
        r.set_column(2, &-r.column(2));
    }
    Ellipsoid {
        semi_axes: Vector3::from_fn(|k, _| e.semi_axes[order[k]]),
        center: e.center,
        orientation: Rotation3::from_matrix_unchecked(r),
    }
}

/// The outcome of one [`levenberg_marquardt`] run.
struct Fit {
    ellipsoid: Ellipsoid,
    /// The (robust) cost at the optimum.
    cost: f64,
    /// The Jacobian of the (scaled) residuals at the optimum (5n × 9; zero columns for fixed
    /// parameters).
    j: DMatrix<f64>,
    iterations: usize,
    /// Parameters fitted: 9, or 6 when the semi-axes are held.
    free: usize,
}

/// The Levenberg–Marquardt loop of [`refine`] from `initial` (which must be in front of every
/// camera), fitting the first `free` of the 9 parameters (9: all; 6: centre and orientation,
/// the log semi-axes held at `initial`'s).
fn levenberg_marquardt(
    views: &[View],
    targets: &[Target],
    initial: &Ellipsoid,
    free: usize,
    options: &Options,
) -> Result<Fit, TriangulationError> {
    let mut base = initial.orientation;
    let mut x = Params::zeros();
    x.fixed_rows_mut::<3>(0).copy_from(&initial.center.coords);
    for k in 0..3 {
        x[6 + k] = initial.semi_axes[k].ln();
    }
    let robust = options.robust_scale_px;
    let mut r = residuals(views, targets, &ellipsoid_at(&base, &x), robust)
        .ok_or(TriangulationError::NotAnEllipsoid)?;
    let mut cost = r.norm_squared();
    let mut j = jacobian(views, targets, &base, &x, &r, robust, free);
    let mut lambda = -1.0; // set from JᵀJ on the first iteration
    let mut iterations = 0;

    while iterations < options.max_iterations && cost > 0.0 {
        let mut a: SMatrix<f64, 9, 9> =
            SMatrix::from_iterator((j.transpose() * &j).iter().copied());
        let g: Params = Params::from_iterator((j.transpose() * &r).iter().copied());
        let diag_max = (0..9).map(|k| a[(k, k)]).fold(0.0, f64::max);
        let finite = a.iter().chain(g.iter()).all(|v| v.is_finite());
        if !finite || !(diag_max > 0.0) || !diag_max.is_finite() {
            break;
        }
        // Held parameters: zero rows and columns with g = 0, so their step is exactly 0; a
        // unit diagonal keeps the damped system positive definite.
        for k in free..9 {
            a[(k, k)] = 1.0;
        }
        if lambda < 0.0 {
            lambda = 1e-3;
        }
        let mut nu = 2.0;
        let mut accepted = None;
        let mut converged = false;
        while lambda < 1e16 {
            let mut lhs = a;
            for k in 0..9 {
                lhs[(k, k)] += lambda * a[(k, k)].max(1e-12 * diag_max);
            }
            let Some(chol) = lhs.cholesky() else {
                lambda *= nu;
                nu *= 2.0;
                continue;
            };
            let delta = chol.solve(&-g);
            if delta.norm() <= 1e-12 * (x.norm() + 1e-12) {
                converged = true;
                break;
            }
            let x_new = x + delta;
            let r_new = residuals(views, targets, &ellipsoid_at(&base, &x_new), robust);
            let cost_new = r_new.as_ref().map_or(f64::INFINITY, |v| v.norm_squared());
            let predicted = -(2.0 * g.dot(&delta) + (delta.transpose() * a * delta)[(0, 0)]);
            if cost_new < cost && predicted > 0.0 {
                let rho = (cost - cost_new) / predicted;
                lambda *= (1.0 - (2.0 * rho - 1.0).powi(3)).max(1.0 / 3.0);
                accepted = r_new.map(|rn| (x_new, rn, cost_new));
                break;
            }
            lambda *= nu;
            nu *= 2.0;
        }
        let Some((x_new, r_new, cost_new)) = accepted else {
            break;
        };
        iterations += 1;
        let decrease = (cost - cost_new) / cost;
        // Re-base the rotation so the increment stays small (and away from |ω| = π).
        base *= Rotation3::new(Vector3::new(x_new[3], x_new[4], x_new[5]));
        x = x_new;
        x[3] = 0.0;
        x[4] = 0.0;
        x[5] = 0.0;
        r = r_new;
        cost = cost_new;
        j = jacobian(views, targets, &base, &x, &r, robust, free);
        if converged || decrease < options.tolerance {
            break;
        }
    }
    let mut ellipsoid = ellipsoid_at(&base, &x);
    if free < 9 {
        // Held axes exactly as given, not through exp(ln a).
        ellipsoid.semi_axes = initial.semi_axes;
    }
    Ok(Fit {
        ellipsoid,
        cost,
        j,
        iterations,
        free,
    })
}

// ---------------------------------------------------------------------------------------------
// View selection.
// ---------------------------------------------------------------------------------------------

/// Picks up to `max_views` candidates spread in viewing direction: greedy farthest-point
/// sampling on the unit sphere of [`View::viewing_direction`]s (the rays through the observed
/// ellipse centres, i.e. from each camera centre towards the target). Starts from the view
/// farthest from the mean direction, then repeatedly adds the view whose smallest angle to the
/// views already chosen is largest (ties: lowest index). Returns indices into `candidates` in
/// the order chosen; candidates without a usable direction are skipped. Cost O(n · max_views).
pub fn select_views(candidates: &[View], max_views: usize) -> Vec<usize> {
    let dirs: Vec<(usize, Vector3<f64>)> = candidates
        .iter()
        .enumerate()
        .filter_map(|(i, v)| v.viewing_direction().map(|d| (i, d)))
        .collect();
    if max_views == 0 || dirs.is_empty() {
        return Vec::new();
    }
    let mean: Vector3<f64> = dirs.iter().map(|(_, d)| d).sum();
    let first = if mean.norm() > 1e-9 * dirs.len() as f64 {
        let m = mean.normalize();
        // Largest angle to the mean = smallest dot product (first index on ties).
        (0..dirs.len()).fold(0, |best, k| {
            if dirs[k].1.dot(&m) < dirs[best].1.dot(&m) {
                k
            } else {
                best
            }
        })
    } else {
        0
    };
    let mut chosen = vec![first];
    // Largest cosine to the chosen set (= smallest angle), per candidate.
    let mut max_cos: Vec<f64> = dirs.iter().map(|(_, d)| d.dot(&dirs[first].1)).collect();
    max_cos[first] = f64::INFINITY;
    while chosen.len() < max_views.min(dirs.len()) {
        let next = (0..dirs.len()).fold(None, |best: Option<usize>, k| {
            if max_cos[k].is_infinite() {
                return best;
            }
            match best {
                Some(b) if max_cos[b] <= max_cos[k] => Some(b),
                _ => Some(k),
            }
        });
        let Some(next) = next else { break };
        chosen.push(next);
        max_cos[next] = f64::INFINITY;
        for k in 0..dirs.len() {
            if max_cos[k].is_finite() {
                max_cos[k] = max_cos[k].max(dirs[k].1.dot(&dirs[next].1));
            }
        }
    }
    chosen.into_iter().map(|k| dirs[k].0).collect()
}

// ---------------------------------------------------------------------------------------------
// The Table III experiment.
// ---------------------------------------------------------------------------------------------

/// Errors of a reconstructed ellipsoid against the truth (Table III's columns).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReconstructionErrors {
    /// Distance between the centres (m).
    pub position_m: f64,
    /// Angle of the smallest rotation between the principal-axis frames (degrees), modulo the
    /// symmetries of an ellipsoid with distinct axes: both frames have their axes sorted by
    /// decreasing semi-axis, and the minimum is taken over the 4 proper sign flips
    /// `diag(±1, ±1, ±1)`, det = +1. (With nearly equal axes — TANGO's 0.400 / 0.375 m — noise
    /// can swap the sorted order and the error then jumps towards 90°; that is the metric.)
    pub orientation_deg: f64,
    /// The orientation error axis by axis (degrees): the angle between each estimated principal
    /// axis and the true one, longest first, ignoring the axis' sign (`acos |e_i · t_i|`). It
    /// says which rotation the error is: TANGO's two long axes swapping shows as about 90° on
    /// the first two with the short axis still pointing right.
    pub axis_deg: [f64; 3],
    /// `‖a_est − a_true‖₂` over the sorted semi-axes (m). The paper does not define "Size";
    /// this is our choice (the Euclidean norm of the semi-axis differences).
    pub size_m: f64,
}

/// [`ReconstructionErrors`] of `estimate` against `truth` (both canonicalised first: sorted
/// semi-axes, proper rotation).
pub fn reconstruction_errors(estimate: &Ellipsoid, truth: &Ellipsoid) -> ReconstructionErrors {
    let canon = |e: &Ellipsoid| Ellipsoid::from_dual_quadric(&e.dual_quadric()).unwrap_or(*e);
    let (e, t) = (canon(estimate), canon(truth));
    let rel = t.orientation.matrix().transpose() * e.orientation.matrix();
    let flips = [
        Vector3::new(1.0, 1.0, 1.0),
        Vector3::new(1.0, -1.0, -1.0),
        Vector3::new(-1.0, 1.0, -1.0),
        Vector3::new(-1.0, -1.0, 1.0),
    ];
    let orientation_deg = flips
        .iter()
        .map(|s| {
            let m = rel * Matrix3::from_diagonal(s);
            ((m.trace() - 1.0) / 2.0)
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees()
        })
        .fold(f64::INFINITY, f64::min);
    let (re, rt) = (e.orientation.matrix(), t.orientation.matrix());
    let axis_deg = [0, 1, 2].map(|i| {
        re.column(i)
            .dot(&rt.column(i))
            .abs()
            .min(1.0)
            .acos()
            .to_degrees()
    });
    ReconstructionErrors {
        position_m: (e.center - t.center).norm(),
        orientation_deg,
        axis_deg,
        size_m: (e.semi_axes - t.semi_axes).norm(),
    }
}

/// The rotation vector `ω` (poses' frame, rad) with `estimate ≈ exp([ω]ₓ) truth`, over the sign
/// flips of the principal axes (both canonicalised first: sorted axes, proper rotations): the
/// orientation error in the convention of [`Refined::orientation_covariance`].
pub fn rotation_error(estimate: &Ellipsoid, truth: &Ellipsoid) -> Vector3<f64> {
    let canon = |e: &Ellipsoid| Ellipsoid::from_dual_quadric(&e.dual_quadric()).unwrap_or(*e);
    let (e, t) = (canon(estimate), canon(truth));
    (e.aligned_to(&t.orientation).orientation * t.orientation.inverse()).scaled_axis()
}

/// Normalised estimation errors squared (NEES, the consistency test of a GNC filter's inputs):
/// the squared Mahalanobis distance of a refined estimate's centre error under its
/// [`Refined::center_covariance`], and of its [`rotation_error`] under its
/// [`Refined::orientation_covariance`]. Each averages 3 (its dimension) over estimates when the
/// covariance is honest; larger means the covariance is too small.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Nees {
    pub center: f64,
    /// `None` without an orientation covariance.
    pub orientation: Option<f64>,
}

/// [`Nees`] of `refined` against `truth`; `None` when the centre covariance is not invertible,
/// or when the residuals are at rounding level (exact ellipses, below 1e-9 px RMS): the errors
/// and the covariance are then both rounding, and their ratio means nothing.
pub fn nees(refined: &Refined, truth: &Ellipsoid) -> Option<Nees> {
    if !(refined.rms_residual_px > 1e-9) {
        return None;
    }
    let mahalanobis = |cov: &Matrix3<f64>, e: &Vector3<f64>| {
        let inv = cov.cholesky()?.inverse();
        let d = (e.transpose() * inv * e)[(0, 0)];
        d.is_finite().then_some(d)
    };
    let center = mahalanobis(
        &refined.center_covariance,
        &(refined.ellipsoid.center - truth.center),
    )?;
    let orientation = refined
        .orientation_covariance
        .and_then(|c| mahalanobis(&c, &rotation_error(&refined.ellipsoid, truth)));
    Some(Nees {
        center,
        orientation,
    })
}

/// Mean and median of the [`Nees`] over the refined subsets of [`reconstruction_experiment`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NeesSummary {
    pub mean: Nees,
    pub median: Nees,
    /// Estimates with a centre NEES / with an orientation NEES.
    pub count: usize,
    pub orientation_count: usize,
}

/// Mean and median of `v` (`None` when empty).
fn mean_median(mut v: Vec<f64>) -> Option<(f64, f64)> {
    if v.is_empty() {
        return None;
    }
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    v.sort_by(f64::total_cmp);
    let k = v.len() / 2;
    let median = if v.len() % 2 == 1 {
        v[k]
    } else {
        0.5 * (v[k - 1] + v[k])
    };
    Some((mean, median))
}

impl NeesSummary {
    fn of(values: &[Nees]) -> Option<Self> {
        let (cm, cd) = mean_median(values.iter().map(|n| n.center).collect())?;
        let orientation: Vec<f64> = values.iter().filter_map(|n| n.orientation).collect();
        let orientation_count = orientation.len();
        let o = mean_median(orientation);
        Some(Self {
            mean: Nees {
                center: cm,
                orientation: o.map(|o| o.0),
            },
            median: Nees {
                center: cd,
                orientation: o.map(|o| o.1),
            },
            count: values.len(),
            orientation_count,
        })
    }
}

/// Mean and median of a set of [`ReconstructionErrors`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ErrorSummary {
    pub mean: ReconstructionErrors,
    pub median: ReconstructionErrors,
    /// Number of reconstructions summarised.
    pub count: usize,
}

impl ErrorSummary {
    fn of(errors: &[ReconstructionErrors]) -> Option<Self> {
        if errors.is_empty() {
            return None;
        }
        let stat = |f: fn(&ReconstructionErrors) -> f64| {
            mean_median(errors.iter().map(f).collect()).unwrap_or((f64::NAN, f64::NAN))
        };
        let (pm, pd) = stat(|e| e.position_m);
        let (om, od) = stat(|e| e.orientation_deg);
        let axes = [
            stat(|e| e.axis_deg[0]),
            stat(|e| e.axis_deg[1]),
            stat(|e| e.axis_deg[2]),
        ];
        let (sm, sd) = stat(|e| e.size_m);
        Some(Self {
            mean: ReconstructionErrors {
                position_m: pm,
                orientation_deg: om,
                axis_deg: axes.map(|a| a.0),
                size_m: sm,
            },
            median: ReconstructionErrors {
                position_m: pd,
                orientation_deg: od,
                axis_deg: axes.map(|a| a.1),
                size_m: sd,
            },
            count: errors.len(),
        })
    }
}

/// Settings of [`reconstruction_experiment`]. The paper (§IV, Table III): 200 subsets of 50
/// images, closed form of Rubino et al. only.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ExperimentConfig {
    /// Number of random subsets.
    pub subsets: usize,
    /// Views per subset (≥ 3, ≤ the number of views).
    pub size: usize,
    /// Seed of the subset sampler.
    pub seed: u64,
    /// Triangulation options; with `refine` the refined errors are reported as well.
    pub options: Options,
}

impl Default for ExperimentConfig {
    fn default() -> Self {
        Self {
            subsets: 200,
            size: 50,
            seed: 0,
            options: Options {
                refine: false,
                ..Options::default()
            },
        }
    }
}

/// The outcome of [`reconstruction_experiment`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExperimentReport {
    pub config: ExperimentConfig,
    /// Subsets whose triangulation succeeded / failed (failures are left out of the stats).
    pub succeeded: usize,
    pub failed: usize,
    /// Errors of the closed form (`None` if every subset failed).
    pub closed_form: Option<ErrorSummary>,
    /// Errors after refinement (`None` unless `options.refine`).
    pub refined: Option<ErrorSummary>,
    /// The refined estimates' [`Nees`]: whether their covariances are honest (`None` unless
    /// `options.refine`, or when no centre covariance was invertible).
    pub refined_nees: Option<NeesSummary>,
}

/// SplitMix64 (Steele, Lea & Flood 2014): hand-written rather than `rand`, so that a seed gives
/// the same subsets on every platform and with every dependency version (the experiment is a
/// reproducible protocol), and without a new dependency.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (n ≥ 1), unbiased by rejection.
    fn below(&mut self, n: usize) -> usize {
        let n = n as u64;
        let zone = u64::MAX - (u64::MAX % n);
        loop {
            let v = self.next_u64();
            if v < zone {
                return (v % n) as usize;
            }
        }
    }
}

/// The Table III protocol: `config.subsets` random subsets of `config.size` distinct views
/// (partial Fisher–Yates with a seeded SplitMix64), each triangulated with `config.options`;
/// reports the mean and median position, orientation and size errors against `truth` (see
/// [`ReconstructionErrors`] for the definitions).
pub fn reconstruction_experiment(
    views: &[View],
    truth: &Ellipsoid,
    config: &ExperimentConfig,
) -> Result<ExperimentReport, TriangulationError> {
    config.options.validate()?;
    if config.size < MIN_VIEWS {
        return Err(TriangulationError::TooFewViews {
            got: config.size,
            min: MIN_VIEWS,
        });
    }
    if views.len() < config.size {
        return Err(TriangulationError::TooFewViews {
            got: views.len(),
            min: config.size,
        });
    }
    if config.subsets == 0 {
        return Err(TriangulationError::InvalidOptions("subsets must be ≥ 1"));
    }
    let mut rng = SplitMix64(config.seed);
    let mut indices: Vec<usize> = (0..views.len()).collect();
    let mut subset = Vec::with_capacity(config.size);
    let (mut cf_errors, mut ref_errors, mut failed) = (Vec::new(), Vec::new(), 0);
    let mut ref_nees = Vec::new();
    for _ in 0..config.subsets {
        for k in 0..config.size {
            let pick = k + rng.below(indices.len() - k);
            indices.swap(k, pick);
        }
        subset.clear();
        subset.extend(indices[..config.size].iter().map(|&i| views[i]));
        match triangulate(&subset, &config.options) {
            Ok(est) => {
                cf_errors.push(reconstruction_errors(&est.closed_form, truth));
                if let Some(r) = &est.refined {
                    ref_errors.push(reconstruction_errors(&r.ellipsoid, truth));
                    ref_nees.extend(nees(r, truth));
                }
            }
            Err(_) => failed += 1,
        }
    }
    Ok(ExperimentReport {
        config: *config,
        succeeded: cf_errors.len(),
        failed,
        closed_form: ErrorSummary::of(&cf_errors),
        refined: ErrorSummary::of(&ref_errors),
        refined_nees: NeesSummary::of(&ref_nees),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::Vector2;

    /// Which parameters a Gauss–Newton matrix leaves undetermined: a null direction along the
    /// rotation is the rotation's, not the centre's (a sphere's: its centre covariance comes
    /// from the pseudo-inverse), and one along the centre is the centre's, which then has no
    /// covariance (helper-34's review: the pseudo-inverse gave that direction zero variance,
    /// published as perfectly known).
    #[test]
    fn unobservable_names_the_parameters_of_a_null_direction() {
        let with_null = |k: usize| {
            let mut d = nalgebra::DVector::from_element(9, 4.0);
            d[k] = 1e-15;
            nalgebra::DMatrix::from_diagonal(&d).symmetric_eigen()
        };
        let rotation_null = with_null(4);
        assert!(unobservable(&rotation_null, 3) && !unobservable(&rotation_null, 0));
        let centre_null = with_null(1);
        assert!(unobservable(&centre_null, 0) && !unobservable(&centre_null, 3));
        let full = with_null(8);
        assert!(!unobservable(&full, 0) && !unobservable(&full, 3));
        let none = nalgebra::DMatrix::<f64>::zeros(9, 9).symmetric_eigen();
        assert!(unobservable(&none, 0) && unobservable(&none, 3));
    }

    /// A collapsed or needle-like solution is refused as degenerate, naming its axes; a
    /// non-finite one is no ellipsoid; an elongated but real one (a solar array's 10:1) passes.
    #[test]
    fn degenerate_solutions_are_refused() {
        let with_axes = |a: [f64; 3]| Ellipsoid {
            semi_axes: Vector3::from(a),
            center: nalgebra::Point3::new(0.1, 0.2, 0.3),
            orientation: Rotation3::identity(),
        };
        assert_eq!(check_usable(&with_axes([2.0, 0.4, 0.2])), Ok(()));
        assert_eq!(
            check_usable(&with_axes([1.0, 1.0, 1.0 / MAX_ASPECT_RATIO])),
            Ok(())
        );
        for a in [[1.867, 5.219, 0.0], [1.0, 2.0, 1e-200], [1e5, 1.0, 2.0]] {
            let e = check_usable(&with_axes(a)).unwrap_err();
            assert_eq!(e, TriangulationError::Degenerate { semi_axes: a });
            assert!(
                e.to_string()
                    .contains("the views do not constrain the shape"),
                "{e}"
            );
        }
        assert!(e_msg(&check_usable(&with_axes([1.0, 2.0, 0.0]))).contains("0.000e0"));
        for a in [[f64::INFINITY, 1.0, 1.0], [f64::NAN, 1.0, 1.0]] {
            assert_eq!(
                check_usable(&with_axes(a)),
                Err(TriangulationError::NotAnEllipsoid)
            );
        }
        let mut e = with_axes([1.0, 1.0, 1.0]);
        e.center.x = f64::NAN;
        assert_eq!(check_usable(&e), Err(TriangulationError::NotAnEllipsoid));
    }

    fn e_msg(r: &Result<(), TriangulationError>) -> String {
        r.as_ref().unwrap_err().to_string()
    }

    /// `cauchy_scale(s)² · s` is the Cauchy loss `k² ln(1 + s/k²)`; quadratic near 0 (so exact
    /// ellipses keep their exact solution), logarithmic far out; `k = 0` is least squares.
    #[test]
    fn cauchy_scale_gives_the_cauchy_loss() {
        for k in [0.5, 3.0, 10.0] {
            for s in [1e-12, 1e-3, 0.7, 9.0, 1e4, 1e12] {
                let rho = cauchy_scale(s, k).powi(2) * s;
                let want = k * k * (s / (k * k)).ln_1p();
                assert_relative_eq!(rho, want, max_relative = 1e-12);
            }
            assert_eq!(cauchy_scale(0.0, k), 1.0);
            assert_relative_eq!(cauchy_scale(1e-10, k), 1.0, max_relative = 1e-9);
            // A view 100 k out weighs like ln(1e4) ≈ 9 k², not 1e4 k².
            assert!(cauchy_scale(1e4 * k * k, k).powi(2) * 1e4 < 10.0);
        }
        assert_eq!(cauchy_scale(123.0, 0.0), 1.0);
        // A block whose squared norm overflows: its scaled norm² is still the Cauchy loss.
        let k: f64 = 3.0;
        let block = nalgebra::SVector::<f64, 5>::from([1e200, -2e200, 0.0, 1.0, 0.0]);
        assert!(block.norm_squared().is_infinite());
        let scaled = block * cauchy_scale_of(&block, k);
        let ln_s = 2.0 * 1e200f64.ln() + 5.0f64.ln();
        assert_relative_eq!(
            scaled.norm_squared(),
            k * k * (ln_s - 2.0 * k.ln()),
            max_relative = 1e-12
        );
        // Continuous across the overflow: just below it (plain formula) and just above it.
        let rho = |m: f64| {
            let b = nalgebra::SVector::<f64, 5>::from([m, -2.0 * m, 0.0, 0.0, 0.0]);
            (b * cauchy_scale_of(&b, k)).norm_squared()
        };
        assert!(5.0 * 5e153f64.powi(2) < f64::MAX && 5.0 * 1e155f64.powi(2) > f64::MAX);
        assert_relative_eq!(rho(5e153), rho(1e155), max_relative = 0.02);
        assert!(rho(5e153) < rho(1e155));
        // A scale far beyond the residual: quadratic, scale 1, even where ‖r‖² overflows.
        assert_relative_eq!(cauchy_scale_of(&block, 1e250), 1.0, max_relative = 1e-12);
        let inf = nalgebra::SVector::<f64, 5>::from([f64::INFINITY, 0.0, 0.0, 0.0, 0.0]);
        assert!(cauchy_scale_of(&inf, k).is_nan());
    }

    fn some_projection() -> Matrix3x4<f64> {
        let k = Matrix3::new(3000.0, 0.0, 960.0, 0.0, 3000.0, 600.0, 0.0, 0.0, 1.0);
        let r = Rotation3::from_euler_angles(0.3, -0.7, 1.9);
        let mut rt = Matrix3x4::zeros();
        rt.fixed_view_mut::<3, 3>(0, 0).copy_from(r.matrix());
        rt.set_column(3, &Vector3::new(0.4, -0.2, 9.0));
        k * rt
    }

    #[test]
    fn b_matrix_matches_direct_projection() {
        let p = some_projection();
        let q = Matrix4::new(
            0.3, 0.1, -0.2, 0.05, 0.1, 0.7, 0.4, -0.3, -0.2, 0.4, 0.2, 0.6, 0.05, -0.3, 0.6, -1.0,
        );
        let direct = vech_conic(&(p * q * p.transpose()));
        let via_b = b_matrix(&p) * vech_quadric(&q);
        assert_relative_eq!(direct, via_b, max_relative = 1e-12);
        assert_relative_eq!(unvech_quadric(vech_quadric(&q).as_slice()), q);
    }

    #[test]
    fn b_first_row_is_lfd_compute_b() {
        // LfD `compute_B`: first row from the column-major entries r = P(1:9), t = P(10:12).
        let p = some_projection();
        let (r1, r4, r7, t1) = (p[(0, 0)], p[(0, 1)], p[(0, 2)], p[(0, 3)]);
        let lfd = [
            r1 * r1,
            2.0 * r1 * r4,
            2.0 * r1 * r7,
            2.0 * r1 * t1,
            r4 * r4,
            2.0 * r4 * r7,
            2.0 * r4 * t1,
            r7 * r7,
            2.0 * r7 * t1,
            t1 * t1,
        ];
        let b = b_matrix(&p);
        for (k, v) in lfd.iter().enumerate() {
            assert_relative_eq!(b[(0, k)], *v, max_relative = 1e-14);
        }
    }

    #[test]
    fn preconditioned_conic_is_unit_and_consistent() {
        let p = some_projection();
        let e = Ellipsoid::from_dimensions([0.8, 0.75, 0.32]).unwrap();
        let g = DualConic::project(&p, &e.dual_quadric())
            .to_gaussian()
            .unwrap();
        let pre = precondition(&g, &p);
        assert_relative_eq!(pre.c_pre[5], -1.0);
        assert_relative_eq!(pre.c_pre[2], 0.0, epsilon = 1e-12);
        assert_relative_eq!(pre.c_pre[4], 0.0, epsilon = 1e-12);
        // C' ∝ P' Q Pᵀ'.
        let c = vech_conic(&(pre.p_pre * e.dual_quadric() * pre.p_pre.transpose()));
        let c = c / -c[5];
        assert_relative_eq!(c, pre.c_pre, epsilon = 1e-9);
        // Unit-size: tr Σ' = (a² + b²)/l² = 1.
        assert_relative_eq!(pre.c_pre[0] + pre.c_pre[3], 1.0, epsilon = 1e-12);
    }

    /// Exact (or noisy) preconditioned views of `e` from `n` cameras 5–15 m away, plus the
    /// ellipse-centre noise in px; a minimal generator so the unit tests stay self-contained.
    fn prepared_views(e: &Ellipsoid, n: usize, sigma: f64, seed: u64) -> Vec<Prepared> {
        let mut rng = SplitMix64(seed);
        let mut u = move || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        let k = Matrix3::new(3003.4, 0.0, 960.0, 0.0, 3003.4, 600.0, 0.0, 0.0, 1.0);
        (0..n)
            .map(|_| {
                let d = Vector3::new(u() - 0.5, u() - 0.5, u() - 0.5).normalize();
                let eye = e.center + d * (5.0 + 10.0 * u());
                let rot = Rotation3::face_towards(&(e.center - eye), &Vector3::new(u(), u(), 1.0));
                let r = rot.inverse();
                let mut rt = Matrix3x4::zeros();
                rt.fixed_view_mut::<3, 3>(0, 0).copy_from(r.matrix());
                rt.set_column(3, &-(r * eye.coords));
                let p = k * rt;
                let mut g = DualConic::project(&p, &e.dual_quadric())
                    .to_gaussian()
                    .unwrap();
                // Box–Muller-free noise: uniform with standard deviation sigma.
                let s12 = 12f64.sqrt() * sigma;
                g.mean += Vector2::new(s12 * (u() - 0.5), s12 * (u() - 0.5));
                g.covariance[(0, 0)] *= 1.0 + 0.02 * sigma * (u() - 0.5);
                precondition(&g, &p)
            })
            .collect()
    }

    fn local_centre(q: &Matrix4<f64>) -> Vector3<f64> {
        -q.fixed_view::<3, 1>(0, 3).into_owned() / -q[(3, 3)]
    }

    #[test]
    fn centring_sign_puts_the_ellipsoid_at_the_local_origin() {
        // Notes §3 sign caveat: with cameras P'·[[I, +c], [0, 1]] the ellipsoid sits at the
        // origin of the pass's frame; LfD / Zins's P'·[[I, −c], [0, 1]] puts it at 2c.
        let c = Vector3::new(3.0, -2.0, 5.0);
        let e = Ellipsoid::from_dimensions([0.8, 0.75, 0.32])
            .unwrap()
            .with_center(Point3::from(c))
            .unwrap()
            .with_orientation(Rotation3::from_euler_angles(0.4, -0.3, 1.2))
            .unwrap();
        let views = prepared_views(&e, 5, 0.0, 3);
        let plus = solve_pass(&views, &centring(&c, 1.0)).unwrap();
        assert!(local_centre(&plus.local).norm() < 1e-8);
        let minus = solve_pass(&views, &centring(&-c, 1.0)).unwrap();
        assert!((local_centre(&minus.local) - 2.0 * c).norm() < 1e-6);
        // Same world answer either way for exact data.
        assert_relative_eq!(plus.dual_quadric, minus.dual_quadric, epsilon = 1e-6);
        let scaled = solve_pass(&views, &centring(&c, 0.4)).unwrap();
        assert_relative_eq!(plus.dual_quadric, scaled.dual_quadric, epsilon = 1e-6);
    }

    #[test]
    fn centred_pass_is_better_conditioned_than_the_origin_pass() {
        // Far from the origin, the first pass mixes entries of very different sizes; the
        // centred, scaled pass is much better conditioned (notes §3: cond(M) 8.9e4 with +c
        // against 8.2e6 at the origin) and gives a smaller centre error on average.
        let c = Vector3::new(20.0, -15.0, 30.0);
        let e = Ellipsoid::from_dimensions([0.8, 0.75, 0.32])
            .unwrap()
            .with_center(Point3::from(c))
            .unwrap();
        let (mut err_origin, mut err_centred, mut r_origin, mut r_centred) = (0.0, 0.0, 0.0, 0.0);
        for seed in 0..10 {
            let views = prepared_views(&e, 8, 1.0, 100 + seed);
            let first = solve_pass(&views, &Matrix4::identity()).unwrap();
            let c1 = local_centre(&first.dual_quadric);
            let second = solve_pass(&views, &centring(&c1, 0.3)).unwrap();
            err_origin += (local_centre(&first.dual_quadric) - c).norm();
            err_centred += (local_centre(&second.dual_quadric) - c).norm();
            r_origin += first.condition.log10();
            r_centred += second.condition.log10();
        }
        assert!(err_centred <= err_origin, "{err_centred} vs {err_origin}");
        // Measured: mean log10 cond 8.6 at the origin, 2.6 centred; centre error 4.7 mm
        // against 2.5 mm. Require four orders of magnitude on average.
        assert!(r_centred < r_origin - 40.0, "{r_centred} vs {r_origin}");
    }

    #[test]
    fn sqrt_closed_form_and_residual_versus_w2() {
        let s = nalgebra::Matrix2::new(5.0, 1.5, 1.5, 2.0);
        let r = sqrt_spd2(&s);
        assert_relative_eq!(r * r, s, epsilon = 1e-12);
        // The residual's squared norm is W2² for commuting covariances, an upper bound otherwise.
        let res2 = |a: &Gaussian2, b: &Gaussian2| {
            let d = sqrt_spd2(&a.covariance) - sqrt_spd2(&b.covariance);
            (a.mean - b.mean).norm_squared() + d.norm_squared()
        };
        let a = Gaussian2::from_arrays([1.0, 2.0], [[5.0, 1.5], [1.5, 2.0]]).unwrap();
        let b = Gaussian2::from_arrays([-1.0, 0.5], [[10.0, 3.0], [3.0, 4.0]]).unwrap();
        assert_relative_eq!(res2(&a, &b), wasserstein2_squared(&a, &b), epsilon = 1e-10);
        let c = Gaussian2::from_arrays([-1.0, 0.5], [[3.0, -0.4], [-0.4, 1.0]]).unwrap();
        let (r2, w2) = (res2(&a, &c), wasserstein2_squared(&a, &c));
        assert!(r2 >= w2 && r2 < 1.2 * w2, "{r2} {w2}");
    }

    #[test]
    fn splitmix_is_reproducible_and_in_range() {
        // First outputs of SplitMix64 with seed 0 (reference implementation by Vigna).
        let mut r = SplitMix64(0);
        assert_eq!(r.next_u64(), 0xE220_A839_7B1D_CDAF);
        assert_eq!(r.next_u64(), 0x6E78_9E6A_A1B9_65F4);
        let mut r = SplitMix64(42);
        assert!((0..1000).all(|_| r.below(7) < 7));
    }

    #[test]
    fn orientation_error_ignores_axis_signs() {
        let t = Ellipsoid::from_dimensions([0.8, 0.6, 0.3]).unwrap();
        let mut e = t;
        e.orientation = Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let err = reconstruction_errors(&e, &t);
        assert!(err.orientation_deg < 1e-6);
        e.orientation = Rotation3::from_axis_angle(&Vector3::z_axis(), 0.1);
        assert_relative_eq!(
            reconstruction_errors(&e, &t).orientation_deg,
            0.1f64.to_degrees(),
            epsilon = 1e-9
        );
    }

    #[test]
    fn axis_errors_say_which_rotation_it_is() {
        let t = Ellipsoid::from_dimensions([0.8, 0.6, 0.3]).unwrap();
        let mut e = t;
        // 0.1 rad about the short (z) axis: the two long axes turn by it, the short one not at all.
        e.orientation = Rotation3::from_axis_angle(&Vector3::z_axis(), 0.1);
        let deg = 0.1f64.to_degrees();
        let a = reconstruction_errors(&e, &t).axis_deg;
        assert_relative_eq!(a[0], deg, epsilon = 1e-9);
        assert_relative_eq!(a[1], deg, epsilon = 1e-9);
        assert!(a[2] < 1e-6, "{a:?}");
        // Signs do not count: a half turn about the long axis leaves every axis on its line.
        e.orientation = Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        assert!(
            reconstruction_errors(&e, &t)
                .axis_deg
                .iter()
                .all(|&d| d < 1e-6)
        );
        // The long and middle axes swapped (a quarter turn about the short axis): 90° on both,
        // the short axis right. The total is the quarter turn.
        e.semi_axes = Vector3::new(0.3, 0.4, 0.15);
        e.orientation = Rotation3::identity();
        let err = reconstruction_errors(&e, &t);
        assert_relative_eq!(err.axis_deg[0], 90.0, epsilon = 1e-6);
        assert_relative_eq!(err.axis_deg[1], 90.0, epsilon = 1e-6);
        assert!(err.axis_deg[2] < 1e-6, "{err:?}");
        assert_relative_eq!(err.orientation_deg, 90.0, epsilon = 1e-6);
    }
}
