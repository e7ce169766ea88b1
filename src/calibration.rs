//! Ellipse calibration: a correction of the network's systematic shape bias, fitted on a
//! validation split and carried by the model (metadata key [`METADATA_KEY`]).
//!
//! Beyond the paper. A heatmap regressor is biased towards round ellipses: the bundled model's
//! semi-major axes are a median 7.5 % short and its semi-minor axes 3 % long on the validation
//! split (docs/ACCURACY.md, "Ellipse calibration"), and the triangulated ellipsoid inherits that
//! as a size error. The map is written in two scale-free coordinates of the covariance,
//! `s = ½ ln det Σ` (log size) and `r = ½ ln(λ₁/λ₂) ≥ 0` (log anisotropy):
//!
//! `s' = a₀ + a₁ s + a₂ r`,  `r' = b r`,  principal axes unchanged,
//!
//! i.e. `ln Σ' = s' I + (r'/r)(ln Σ − s I)`. It leaves the mean alone (it is a shape bias), keeps a
//! circle a circle (`r = 0 ⇒ r' = 0`: no direction is invented where the estimate has none) and
//! is continuous everywhere. It is applied on the network grid, in its pixels, after E-DSNT and
//! before the map to the source image: the bias is the heatmap's, so one model's calibration
//! holds at any source resolution.
//!
//! [`EllipseCalibration::fit`] is a robust (Huber) linear regression of the true `s`, `r` on the
//! predicted ones, so the gross misses that give the test split its MHD tail do not set the map.

// `!(x > t)` is deliberate: it is also true for NaN, which must be rejected.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use nalgebra::{Matrix2, Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::geometry::{Gaussian2, GeometryError};

/// The model metadata key carrying the calibration (its [`EllipseCalibration::to_json`]).
pub const METADATA_KEY: &str = "gaussloc.ellipse_calibration";
/// The form name written in the JSON, so a later form cannot be misread as this one.
pub const FORM: &str = "log_size_anisotropy";
/// Fewer pairs than this are refused by [`EllipseCalibration::fit`] (4 coefficients, robustly).
pub const MIN_FIT_PAIRS: usize = 20;
/// Huber's threshold in robust standard deviations (95 % efficiency on Gaussian residuals).
const HUBER_K: f64 = 1.345;
/// Iterations of the reweighted least squares (the weights settle in under ten).
const IRLS_ITERATIONS: usize = 30;

/// Why a calibration could not be fitted, read or applied.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    #[error("{0} pairs are too few to fit an ellipse calibration (at least {MIN_FIT_PAIRS})")]
    TooFewPairs(usize),
    #[error("the predicted ellipses do not vary enough to fit a calibration (singular regression)")]
    Singular,
    #[error("ellipse calibration {0}")]
    Invalid(String),
    #[error(transparent)]
    Geometry(#[from] GeometryError),
}

/// The coefficients of the map (module docs): `s' = a0 + a1 s + a2 r`, `r' = b r`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EllipseCalibration {
    pub a0: f64,
    pub a1: f64,
    pub a2: f64,
    pub b: f64,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Stored {
    form: String,
    a0: f64,
    a1: f64,
    a2: f64,
    b: f64,
    /// What it was fitted on (informational).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    fitted_on: Option<String>,
}

/// `(s, r)` of a covariance (module docs) and, for [`EllipseCalibration::apply`], `m = tr Σ / 2`
/// and `d = (λ₁ − λ₂) / 2`.
fn log_size_anisotropy(c: &Matrix2<f64>) -> (f64, f64, f64, f64) {
    let m = 0.5 * (c[(0, 0)] + c[(1, 1)]);
    let d = (0.5 * (c[(0, 0)] - c[(1, 1)])).hypot(c[(0, 1)]);
    let det = c[(0, 0)] * c[(1, 1)] - c[(0, 1)] * c[(1, 0)];
    // r = atanh(d/m) = ½ ln((m+d)/(m−d)); det keeps the small eigenvalue's relative precision.
    let r = 0.5 * ((m + d) * (m + d) / det).ln();
    (0.5 * det.ln(), r.max(0.0), m, d)
}

impl EllipseCalibration {
    /// The map that changes nothing.
    pub const IDENTITY: Self = Self {
        a0: 0.0,
        a1: 1.0,
        a2: 0.0,
        b: 1.0,
    };

    /// Checks the coefficients: finite, and a map that keeps larger ellipses larger
    /// (`a1 > 0`) and does not flip the major axis (`b ≥ 0`).
    pub fn new(a0: f64, a1: f64, a2: f64, b: f64) -> Result<Self, CalibrationError> {
        if ![a0, a1, a2, b].iter().all(|v| v.is_finite()) {
            return Err(CalibrationError::Invalid(
                "coefficients must be finite".into(),
            ));
        }
        if a1 <= 0.0 || b < 0.0 {
            return Err(CalibrationError::Invalid(format!(
                "needs a1 > 0 and b ≥ 0 (a1 = {a1}, b = {b})"
            )));
        }
        Ok(Self { a0, a1, a2, b })
    }

    /// The calibrated Gaussian: the same mean, the covariance mapped (module docs).
    ///
    /// ```
    /// use gaussloc::calibration::EllipseCalibration;
    /// use gaussloc::geometry::Gaussian2;
    /// let g = Gaussian2::from_arrays([10.0, 5.0], [[9.0, 0.0], [0.0, 4.0]]).unwrap();
    /// // b = 2 doubles the log anisotropy: axes 3 and 2 become 3·√1.5 and 2/√1.5.
    /// let c = EllipseCalibration::new(0.0, 1.0, 0.0, 2.0).unwrap().apply(&g).unwrap();
    /// assert_eq!(c.mean, g.mean);
    /// assert!((c.covariance[(0, 0)] - 13.5).abs() < 1e-12);
    /// assert!((c.covariance[(1, 1)] - 4.0 / 1.5).abs() < 1e-12);
    /// ```
    pub fn apply(&self, g: &Gaussian2) -> Result<Gaussian2, CalibrationError> {
        let c = g.covariance;
        let (s, r, m, d) = log_size_anisotropy(&c);
        let s2 = self.a0 + self.a1 * s + self.a2 * r;
        let r2 = self.b * r;
        // Σ = m I + d U with U traceless, eigenvalues ±1; Σ' = e^{s'} (cosh r' I + sinh r' U).
        // sinh(r')/d → b/m as d → 0 (r ≈ d/m), which keeps a circle a circle without 0/0.
        let k = if d > 1e-12 * m {
            r2.sinh() / d
        } else {
            self.b / m
        };
        let u = c - Matrix2::identity() * m;
        let cov = (Matrix2::identity() * r2.cosh() + u * k) * s2.exp();
        Ok(Gaussian2::new(g.mean, cov)?)
    }

    /// Fits the map on `(predicted, true)` pairs in the same coordinates (the network grid's
    /// pixels): Huber-weighted least squares of the true `s` on `1, s, r` and of the true `r`
    /// on `r`.
    pub fn fit(pairs: &[(Gaussian2, Gaussian2)]) -> Result<Self, CalibrationError> {
        if pairs.len() < MIN_FIT_PAIRS {
            return Err(CalibrationError::TooFewPairs(pairs.len()));
        }
        let rows: Vec<([f64; 2], [f64; 2])> = pairs
            .iter()
            .map(|(p, t)| {
                let (s, r, _, _) = log_size_anisotropy(&p.covariance);
                let (st, rt, _, _) = log_size_anisotropy(&t.covariance);
                ([s, r], [st, rt])
            })
            .collect();
        let size = huber_regression(&rows, |([s, r], _)| [1.0, *s, *r], |(_, [st, _])| *st, 3)?;
        let shape = huber_regression(&rows, |([_, r], _)| [*r, 0.0, 0.0], |(_, [_, rt])| *rt, 1)?;
        Self::new(size[0], size[1], size[2], shape[0])
    }

    /// The metadata value: a JSON object with the form name, the coefficients and, optionally,
    /// what it was fitted on.
    pub fn to_json(&self, fitted_on: Option<&str>) -> String {
        let stored = Stored {
            form: FORM.into(),
            a0: self.a0,
            a1: self.a1,
            a2: self.a2,
            b: self.b,
            fitted_on: fitted_on.map(str::to_string),
        };
        serde_json::to_string_pretty(&stored).expect("plain struct serialises")
    }

    /// Reads a [`to_json`](Self::to_json) value; another form, a missing or unknown field, or
    /// coefficients [`new`](Self::new) refuses are errors.
    pub fn from_json(text: &str) -> Result<Self, CalibrationError> {
        let s: Stored = serde_json::from_str(text)
            .map_err(|e| CalibrationError::Invalid(format!("is not valid JSON of it: {e}")))?;
        if s.form != FORM {
            return Err(CalibrationError::Invalid(format!(
                "has form {:?}; this version reads {FORM:?}",
                s.form
            )));
        }
        Self::new(s.a0, s.a1, s.a2, s.b)
    }
}

/// Huber IRLS for `y ≈ xᵀβ` with the first `n` (≤ 3) of the regressors `x(row)`; the scale is
/// re-estimated each pass from the residuals' median absolute deviation. Written here because
/// it is 30 lines on nalgebra, where a statistics crate would be a large dependency for it.
fn huber_regression<R>(
    rows: &[R],
    x: impl Fn(&R) -> [f64; 3],
    y: impl Fn(&R) -> f64,
    n: usize,
) -> Result<[f64; 3], CalibrationError> {
    let mut weights = vec![1.0; rows.len()];
    let mut beta = [0.0; 3];
    for _ in 0..IRLS_ITERATIONS {
        let mut ata = Matrix3::<f64>::zeros();
        let mut atb = Vector3::<f64>::zeros();
        for (row, &w) in rows.iter().zip(&weights) {
            let xv = Vector3::from(x(row));
            ata += xv * xv.transpose() * w;
            atb += xv * (w * y(row));
        }
        // Unused regressors: an identity block, so the solve is of the n × n system.
        for i in n..3 {
            ata[(i, i)] = 1.0;
        }
        // Scale-free rank test (regressors of very different sizes must not read as singular).
        let d = Vector3::from_fn(|i, _| 1.0 / ata[(i, i)].sqrt());
        let scaled = Matrix3::from_fn(|i, j| ata[(i, j)] * d[i] * d[j]);
        if !(scaled.symmetric_eigenvalues().min() > 1e-10) {
            return Err(CalibrationError::Singular);
        }
        let sol = ata
            .cholesky()
            .ok_or(CalibrationError::Singular)?
            .solve(&atb);
        beta = [sol[0], sol[1], sol[2]];
        let mut residuals: Vec<f64> = rows
            .iter()
            .map(|row| y(row) - Vector3::from(x(row)).dot(&sol))
            .collect();
        let mut abs: Vec<f64> = residuals.iter().map(|e| e.abs()).collect();
        abs.sort_by(f64::total_cmp);
        let mad = 1.4826 * abs[abs.len() / 2];
        if !(mad > 0.0) {
            break; // an exact fit: every weight would be 1
        }
        let k = HUBER_K * mad;
        for (w, e) in weights.iter_mut().zip(residuals.iter_mut()) {
            *w = if e.abs() <= k { 1.0 } else { k / e.abs() };
        }
    }
    if beta.iter().all(|b| b.is_finite()) {
        Ok(beta)
    } else {
        Err(CalibrationError::Singular)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;

    fn g(a: f64, b: f64, angle: f64) -> Gaussian2 {
        let (c, s) = (angle.cos(), angle.sin());
        let r = Matrix2::new(c, -s, s, c);
        let cov = r * Matrix2::new(a * a, 0.0, 0.0, b * b) * r.transpose();
        Gaussian2::new(Vector2::new(1.0, 2.0), cov).unwrap()
    }

    #[test]
    fn identity_changes_nothing_and_circles_stay_circles() {
        let e = g(12.0, 5.0, 0.7);
        let c = EllipseCalibration::IDENTITY.apply(&e).unwrap();
        assert!((c.covariance - e.covariance).abs().max() < 1e-12);
        let k = EllipseCalibration::new(-0.2, 1.05, -0.16, 1.23).unwrap();
        let circle = k.apply(&g(7.0, 7.0, 0.3)).unwrap();
        assert_eq!(circle.covariance[(0, 1)], 0.0);
        assert_eq!(circle.covariance[(0, 0)], circle.covariance[(1, 1)]);
        // Nearly round: continuous, no jump to a spurious direction.
        let near = k.apply(&g(7.0 * (1.0 + 1e-9), 7.0, 0.3)).unwrap();
        assert!((near.covariance - circle.covariance).abs().max() < 1e-6);
    }

    #[test]
    fn apply_keeps_the_axes_and_maps_size_and_anisotropy() {
        let k = EllipseCalibration::new(0.1, 1.0, 0.0, 1.5).unwrap();
        let e = g(20.0, 5.0, 0.4);
        let c = k.apply(&e).unwrap();
        let (ce, cc) = (e.to_ellipse(), c.to_ellipse());
        assert!((ce.angle - cc.angle).abs() < 1e-12);
        assert_eq!(c.mean, e.mean);
        // s' = s + 0.1: the axes' product grows by e^0.1; r' = 1.5 r: their ratio 4 → 8.
        let prod = cc.semi_major * cc.semi_minor;
        assert!((prod - 100.0 * 0.1f64.exp()).abs() < 1e-9);
        assert!((cc.semi_major / cc.semi_minor - 8.0).abs() < 1e-9);
    }

    #[test]
    fn fit_recovers_a_known_bias_despite_gross_misses() {
        let truth = EllipseCalibration::new(-0.2, 1.04, -0.15, 1.25).unwrap();
        let mut pairs = Vec::new();
        for i in 0..200 {
            let t = i as f64;
            let p = g(4.0 + (t * 0.37) % 40.0, 3.0 + (t * 0.71) % 12.0, t * 0.13);
            let mut true_g = truth.apply(&p).unwrap();
            if i % 10 == 0 {
                // one pair in ten a gross miss, three times too large
                true_g.covariance *= 9.0;
            }
            pairs.push((p, true_g));
        }
        let fit = EllipseCalibration::fit(&pairs).unwrap();
        for (a, b) in [
            (fit.a0, truth.a0),
            (fit.a1, truth.a1),
            (fit.a2, truth.a2),
            (fit.b, truth.b),
        ] {
            assert!((a - b).abs() < 1e-6, "{fit:?} vs {truth:?}");
        }
    }

    #[test]
    fn fit_refuses_too_few_or_degenerate_pairs() {
        let p = g(10.0, 5.0, 0.0);
        assert_eq!(
            EllipseCalibration::fit(&vec![(p, p); 5]),
            Err(CalibrationError::TooFewPairs(5))
        );
        // every prediction the same: s and 1 are collinear
        assert_eq!(
            EllipseCalibration::fit(&vec![(p, p); 30]),
            Err(CalibrationError::Singular)
        );
    }

    #[test]
    fn json_round_trips_and_refuses_other_forms() {
        let k = EllipseCalibration::new(-0.2, 1.04, -0.15, 1.25).unwrap();
        let text = k.to_json(Some("validation, 600 images"));
        assert_eq!(EllipseCalibration::from_json(&text).unwrap(), k);
        let other = text.replace(FORM, "polynomial");
        assert!(
            EllipseCalibration::from_json(&other)
                .unwrap_err()
                .to_string()
                .contains("polynomial")
        );
        assert!(EllipseCalibration::from_json("{\"form\": 1}").is_err());
        let bad = k.to_json(None).replace("1.25", "-1.0");
        assert!(EllipseCalibration::from_json(&bad).is_err());
        for bad in [f64::NAN, f64::INFINITY] {
            assert!(matches!(
                EllipseCalibration::new(bad, 1.0, 0.0, 1.0),
                Err(CalibrationError::Invalid(_))
            ));
        }
        assert!(
            EllipseCalibration::new(0.0, 0.0, 0.0, 1.0).is_err(),
            "a1 = 0"
        );
    }
}
