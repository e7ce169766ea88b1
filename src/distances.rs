//! Distances between Gaussians and between heatmaps: the paper's loss terms (§III-C).
//!
//! - [`wasserstein2_squared`]: `L_W`, the squared 2-Wasserstein distance between 2-D Gaussians
//!   (Eq. 16), in closed form without a matrix square root.
//! - [`kl_divergence`], [`js_divergence`]: `L_JS` between heatmaps (Eq. 17–18), natural log,
//!   with DSNT's `ε = 1e-24` inside the logarithms.
//!
//! ```
//! use gaussloc::distances::wasserstein2;
//! use gaussloc::geometry::Gaussian2;
//! let a = Gaussian2::from_arrays([0.0, 0.0], [[4.0, 0.0], [0.0, 1.0]]).unwrap();
//! let b = Gaussian2::from_arrays([3.0, 4.0], [[4.0, 0.0], [0.0, 1.0]]).unwrap();
//! assert!((wasserstein2(&a, &b) - 5.0).abs() < 1e-12); // equal shapes: the mean distance
//! ```

use crate::geometry::Gaussian2;

/// DSNT's guard inside the logarithms (`dsntnn`'s `_kl`).
pub const LOG_EPS: f64 = 1e-24;

/// Errors comparing heatmaps.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DistanceError {
    #[error("heatmaps differ in size ({0} vs {1} values)")]
    SizeMismatch(usize, usize),
    #[error("heatmap has non-finite values")]
    NonFinite,
}

/// `W2² = |μ₁ − μ₂|² + tr Σ₁ + tr Σ₂ − 2 tr (Σ₂^½ Σ₁ Σ₂^½)^½` (Eq. 16).
///
/// For 2×2 SPD matrices `tr Z^½ = √(tr Z + 2√det Z)`, and `Z = Σ₂^½ Σ₁ Σ₂^½` has
/// `tr Z = tr(Σ₁Σ₂)` and `det Z = det Σ₁ · det Σ₂`, so no square root of a matrix is needed
/// (algorithms.md §1.3). Every square-root argument is clamped at 0, which keeps the result
/// finite as a determinant goes to 0; the total is clamped at 0 against rounding. Where the
/// determinants' product overflows (variances beyond ~1e77) their roots are taken one by one
/// (only there: elsewhere the product's root keeps the results of earlier versions to the
/// bit), and a total that is not finite stays so, not clamped to a confident 0.
pub fn wasserstein2_squared(a: &Gaussian2, b: &Gaussian2) -> f64 {
    let dm = (a.mean - b.mean).norm_squared();
    let (sa, sb) = (&a.covariance, &b.covariance);
    let tr_prod = (sa * sb).trace();
    let (det_a, det_b) = (sa.determinant(), sb.determinant());
    let root_dets = match det_a * det_b {
        p if p.is_finite() => p.max(0.0).sqrt(),
        _ => det_a.max(0.0).sqrt() * det_b.max(0.0).sqrt(),
    };
    let cross = (tr_prod + 2.0 * root_dets).max(0.0).sqrt();
    let total = dm + sa.trace() + sb.trace() - 2.0 * cross;
    if total.is_finite() {
        total.max(0.0)
    } else {
        f64::NAN
    }
}

/// `W2`, in the units of the Gaussians' coordinates.
pub fn wasserstein2(a: &Gaussian2, b: &Gaussian2) -> f64 {
    wasserstein2_squared(a, b).sqrt()
}

fn check<P: Copy + Into<f64>, Q: Copy + Into<f64>>(p: &[P], q: &[Q]) -> Result<(), DistanceError> {
    if p.len() != q.len() {
        Err(DistanceError::SizeMismatch(p.len(), q.len()))
    } else {
        Ok(())
    }
}

/// `KL(p‖q) = Σ p (ln(p + ε) − ln(q + ε))` over all cells (normalised heatmaps).
pub fn kl_divergence<P: Copy + Into<f64>, Q: Copy + Into<f64>>(
    p: &[P],
    q: &[Q],
) -> Result<f64, DistanceError> {
    check(p, q)?;
    let mut sum = 0.0;
    for (&pi, &qi) in p.iter().zip(q) {
        let (pi, qi): (f64, f64) = (pi.into(), qi.into());
        sum += pi * ((pi + LOG_EPS).ln() - (qi + LOG_EPS).ln());
    }
    if sum.is_finite() {
        Ok(sum)
    } else {
        Err(DistanceError::NonFinite)
    }
}

/// `JS(p, q) = ½ KL(p‖m) + ½ KL(q‖m)`, `m = (p + q)/2` (Eq. 17). In `[0, ln 2]`.
pub fn js_divergence<P: Copy + Into<f64>, Q: Copy + Into<f64>>(
    p: &[P],
    q: &[Q],
) -> Result<f64, DistanceError> {
    check(p, q)?;
    let mut sum = 0.0;
    for (&pi, &qi) in p.iter().zip(q) {
        let (pi, qi): (f64, f64) = (pi.into(), qi.into());
        let lm = (0.5 * (pi + qi) + LOG_EPS).ln();
        sum += 0.5 * pi * ((pi + LOG_EPS).ln() - lm) + 0.5 * qi * ((qi + LOG_EPS).ln() - lm);
    }
    if sum.is_finite() {
        Ok(sum)
    } else {
        Err(DistanceError::NonFinite)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::{Matrix2, SymmetricEigen};

    fn sqrtm(m: &Matrix2<f64>) -> Matrix2<f64> {
        let e = SymmetricEigen::new(*m);
        let d = Matrix2::from_diagonal(&e.eigenvalues.map(|l| l.max(0.0).sqrt()));
        e.eigenvectors * d * e.eigenvectors.transpose()
    }

    #[test]
    fn closed_form_equals_sqrtm_route() {
        let a = Gaussian2::from_arrays([1.0, 2.0], [[5.0, 1.2], [1.2, 0.7]]).unwrap();
        let b = Gaussian2::from_arrays([-0.5, 2.5], [[1.0, -0.3], [-0.3, 3.0]]).unwrap();
        let sb = sqrtm(&b.covariance);
        let inner = sqrtm(&(sb * a.covariance * sb));
        let expected =
            (a.mean - b.mean).norm_squared() + (a.covariance + b.covariance - 2.0 * inner).trace();
        assert_relative_eq!(wasserstein2_squared(&a, &b), expected, epsilon = 1e-12);
        assert_relative_eq!(wasserstein2_squared(&a, &a), 0.0, epsilon = 1e-12);
    }

    #[test]
    fn stable_as_determinant_vanishes() {
        let a = Gaussian2 {
            mean: nalgebra::Vector2::zeros(),
            covariance: Matrix2::new(1.0, 1.0, 1.0, 1.0),
        };
        let b = Gaussian2::from_arrays([0.0, 0.0], [[1.0, 0.0], [0.0, 1.0]]).unwrap();
        let w = wasserstein2_squared(&a, &b);
        assert!(w.is_finite() && w >= 0.0);
        // Degenerate vs itself: zero.
        assert_relative_eq!(wasserstein2_squared(&a, &a), 0.0, epsilon = 1e-12);
    }

    #[test]
    fn huge_variances_do_not_overflow_to_a_confident_zero() {
        // det a · det b = 1e312 overflows; the roots one by one do not.
        let a = Gaussian2::from_arrays([0.0, 0.0], [[1e80, 0.0], [0.0, 1e80]]).unwrap();
        let b = Gaussian2::from_arrays([0.0, 0.0], [[1e78, 0.0], [0.0, 1e78]]).unwrap();
        // Commuting covariances: W2² = Σ_k (σa_k − σb_k)² = 2 (1e40 − 1e39)².
        assert_relative_eq!(
            wasserstein2_squared(&a, &b),
            2.0 * (1e40f64 - 1e39).powi(2),
            max_relative = 1e-12
        );
        // A mean that is not finite (built past the checks) gives NaN, not 0.
        let nan = Gaussian2 {
            mean: nalgebra::Vector2::new(f64::NAN, 0.0),
            covariance: b.covariance,
        };
        assert!(wasserstein2_squared(&nan, &b).is_nan());
    }

    #[test]
    fn kl_and_js_on_hand_cases() {
        let p = [0.5f64, 0.5, 0.0];
        let q = [0.25f64, 0.25, 0.5];
        assert_relative_eq!(kl_divergence(&p, &q).unwrap(), 2f64.ln(), epsilon = 1e-12);
        assert_relative_eq!(js_divergence(&p, &p).unwrap(), 0.0, epsilon = 1e-15);
        // Disjoint supports: JS = ln 2.
        let a = [1.0f64, 0.0];
        let b = [0.0f64, 1.0];
        assert_relative_eq!(js_divergence(&a, &b).unwrap(), 2f64.ln(), epsilon = 1e-12);
        assert_relative_eq!(
            js_divergence(&p, &q).unwrap(),
            js_divergence(&q, &p).unwrap(),
            epsilon = 1e-15
        );
        assert!(matches!(
            kl_divergence(&p, &q[..2]),
            Err(DistanceError::SizeMismatch(3, 2))
        ));
        assert_eq!(
            js_divergence(&[f64::NAN], &[1.0f64]),
            Err(DistanceError::NonFinite)
        );
    }
}
