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
//!
//! # The centre's uncertainty
//!
//! Also beyond the paper, and fitted on the same split: [`CentreUncertainty`] (metadata key
//! [`CENTRE_METADATA_KEY`]), the covariance of the error of the mean `μ`, which a tracker or an
//! angles-only navigation filter fuses as measurement noise. `Σ` itself is the target's
//! *spread* (the projected ellipsoid), hundreds of px² up close, while `μ` is off by a fraction
//! of the ellipse's size: the network's centre errors scale with the target's image size
//! (docs/ACCURACY.md). So the model is a scaled spread plus a floor, on the network grid:
//!
//! `C = k² Σ + f² I`,
//!
//! with its own `k` for ellipses cut by the image border (the target partly out of frame: its
//! centre is extrapolated; on the validation split, the frames with part of the target out of
//! frame have about twice the centre error of the others in units of Σ),
//! fitted by maximum likelihood of the true means under `N(μ, C)` over every frame of the split,
//! gross misses included: the errors are heavy-tailed (more of them than a Gaussian's inside
//! the 1-σ ellipse, and more beyond 3 σ), and no one Gaussian fits both the core and the tail.
//! Fitting all of them gives the errors' true second moments (mean NEES ≈ 2), which is what a
//! Kalman filter needs to be the best linear estimator; trimming the misses would make `C`
//! over-confident exactly where the filter is hurt. [`CentreCoverage`] says how the split's
//! errors fall against it.

// `!(x > t)` is deliberate: it is also true for NaN, which must be rejected.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};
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

/// The model metadata key carrying the centre's uncertainty (its [`CentreUncertainty::to_json`]).
pub const CENTRE_METADATA_KEY: &str = "gaussloc.centre_uncertainty";
/// The form name of [`CentreUncertainty`]'s JSON: `C = k² Σ + f² I`.
pub const CENTRE_FORM: &str = "scaled_spread";
/// Why a calibration could not be fitted, read or applied.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    #[error("{0} pairs are too few to fit (at least {MIN_FIT_PAIRS})")]
    TooFewPairs(usize),
    #[error("the predicted ellipses do not vary enough to fit a calibration (singular regression)")]
    Singular,
    #[error("ellipse calibration {0}")]
    Invalid(String),
    #[error("centre uncertainty {0}")]
    InvalidCentre(String),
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

/// The covariance of the centre's error (module docs, "The centre's uncertainty"):
/// `C = k² Σ + f² I` in the network grid's pixels, with `k = scale` or, for an ellipse cut by
/// the image border ([`crate::msgs::GaussianEllipse::truncated`]), `k = scale_truncated`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CentreUncertainty {
    /// `k` of an ellipse inside the image: the centre's error in units of its own spread.
    pub scale: f64,
    /// `k` of a truncated ellipse: part of the target is out of frame, and its centre is
    /// extrapolated (module docs).
    pub scale_truncated: f64,
    /// `f`: an error every frame has whatever the target's size (px of the network grid, so
    /// in source pixels it grows with the source image's resolution, as Σ does).
    pub floor_px: f64,
    /// The ellipse calibration of the ellipses it was fitted on (`None`: uncalibrated ones): `C`
    /// scales the published Σ, so a model must carry this same calibration
    /// ([`crate::inference::ModelSpec`] refuses another).
    pub fitted_with: Option<EllipseCalibration>,
}

/// The largest `k` accepted: a centre off by 100 ellipses is no measurement.
const MAX_CENTRE_SCALE: f64 = 100.0;
/// The largest floor accepted, px of the grid (a grid is at most 16384 px a side).
const MAX_CENTRE_FLOOR_PX: f64 = 1e4;
/// The smallest non-zero parameter accepted: below it `k²` or `f²` underflow towards the
/// subnormals, and `C` could be singular.
const MIN_CENTRE_PARAMETER: f64 = 1e-6;

/// The coefficients of an [`EllipseCalibration`] as [`StoredCentre`] records them.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct StoredCoefficients {
    a0: f64,
    a1: f64,
    a2: f64,
    b: f64,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct StoredCentre {
    form: String,
    scale: f64,
    scale_truncated: f64,
    floor_px: f64,
    /// `null`: fitted on uncalibrated ellipses.
    ellipse_calibration: Option<StoredCoefficients>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    fitted_on: Option<String>,
}

/// One frame for [`CentreUncertainty::fit`] and [`CentreUncertainty::coverage`]: the predicted
/// and the true Gaussian (network grid) and whether the predicted ellipse is truncated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CentreSample {
    pub pred: Gaussian2,
    pub truth: Gaussian2,
    pub truncated: bool,
}

/// Fewer truncated frames than this, and [`CentreUncertainty::fit`] fits one `k` for all.
pub const MIN_TRUNCATED_SAMPLES: usize = 10;

/// How a set of frames' centre errors fall against a [`CentreUncertainty`]: the fractions of
/// true means inside its 1-, 2- and 3-σ ellipses ([`COVERAGE_OF_A_GAUSSIAN`] for a true 2-D
/// Gaussian) and their mean squared Mahalanobis distance (the NEES: 2 for an honest covariance).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CentreCoverage {
    pub frames: usize,
    pub within: [f64; 3],
    pub mean_nees: f64,
}

/// A 2-D Gaussian's mass inside its 1-, 2- and 3-σ ellipses: `1 − e^{−k²/2}`.
pub const COVERAGE_OF_A_GAUSSIAN: [f64; 3] = [0.3935, 0.8647, 0.9889];

impl CentreCoverage {
    /// How centre errors `e` fall against their covariances `C`, given as `(e, C)` in any one
    /// set of pixels (a singular `C` counts as outside every ellipse, with an infinite NEES).
    /// Empty: NaN fractions.
    pub fn of(errors: impl IntoIterator<Item = (Vector2<f64>, Matrix2<f64>)>) -> Self {
        let d2: Vec<f64> = errors
            .into_iter()
            .map(|(e, c)| {
                c.try_inverse()
                    .map_or(f64::INFINITY, |inv| (e.transpose() * inv * e)[(0, 0)])
            })
            .collect();
        let n = d2.len() as f64;
        Self {
            frames: d2.len(),
            within: [1.0, 4.0, 9.0].map(|k2| d2.iter().filter(|&&d| d <= k2).count() as f64 / n),
            mean_nees: d2.iter().sum::<f64>() / n,
        }
    }
}

impl CentreUncertainty {
    /// Checks the parameters: the scales in `[0, 100]`, the floor in `[0, 10⁴]` px, each 0 or
    /// at least 10⁻⁶, and a covariance that is regular for every ellipse (`floor_px > 0`, or
    /// both scales > 0). Fitted on uncalibrated ellipses ([`with_calibration`](Self::with_calibration)
    /// names the calibration).
    pub fn new(scale: f64, scale_truncated: f64, floor_px: f64) -> Result<Self, CalibrationError> {
        let in_range = |v: f64, max: f64| v == 0.0 || (MIN_CENTRE_PARAMETER..=max).contains(&v);
        if !(in_range(scale, MAX_CENTRE_SCALE)
            && in_range(scale_truncated, MAX_CENTRE_SCALE)
            && in_range(floor_px, MAX_CENTRE_FLOOR_PX))
        {
            return Err(CalibrationError::InvalidCentre(format!(
                "needs scale, scale_truncated in [0, {MAX_CENTRE_SCALE}] and floor_px in [0, \
                 {MAX_CENTRE_FLOOR_PX}], each 0 or at least {MIN_CENTRE_PARAMETER:e} (scale = \
                 {scale}, scale_truncated = {scale_truncated}, floor_px = {floor_px})"
            )));
        }
        if floor_px == 0.0 && (scale == 0.0 || scale_truncated == 0.0) {
            return Err(CalibrationError::InvalidCentre(
                "with floor_px 0 and a scale 0 is no covariance".into(),
            ));
        }
        Ok(Self {
            scale,
            scale_truncated,
            floor_px,
            fitted_with: None,
        })
    }

    /// The same, fitted on ellipses calibrated by `calibration`.
    pub fn with_calibration(self, calibration: Option<EllipseCalibration>) -> Self {
        Self {
            fitted_with: calibration,
            ..self
        }
    }

    /// `C = k² Σ + f² I` for an ellipse of spread `spread` (both on the network grid),
    /// truncated or not.
    ///
    /// ```
    /// use gaussloc::calibration::CentreUncertainty;
    /// use nalgebra::Matrix2;
    /// let c = CentreUncertainty::new(0.1, 0.2, 0.5).unwrap();
    /// let spread = Matrix2::new(400.0, 0.0, 0.0, 100.0);
    /// // σx = √(0.01·400 + 0.25), σy = √(0.01·100 + 0.25)
    /// assert!((c.covariance(&spread, false) - Matrix2::new(4.25, 0.0, 0.0, 1.25)).abs().max() < 1e-12);
    /// assert!((c.covariance(&spread, true) - Matrix2::new(16.25, 0.0, 0.0, 4.25)).abs().max() < 1e-12);
    /// ```
    pub fn covariance(&self, spread: &Matrix2<f64>, truncated: bool) -> Matrix2<f64> {
        let k = if truncated {
            self.scale_truncated
        } else {
            self.scale
        };
        spread * (k * k) + Matrix2::identity() * (self.floor_px * self.floor_px)
    }

    /// Fits `k`, `k_truncated` and `f` on samples on the network grid (module docs): the
    /// likelihood's maximum, searched on grids of `ln f` and, for each, of `ln k` of either
    /// kind of frame (the likelihood separates into the two given `f`). With fewer than
    /// [`MIN_TRUNCATED_SAMPLES`] truncated frames, or fewer than that many inside the image,
    /// one `k` is fitted to all and used for both. A sample that is not finite, or a fit that
    /// reaches the search's upper bounds, is an error.
    pub fn fit(samples: &[CentreSample]) -> Result<Self, CalibrationError> {
        if samples.len() < MIN_FIT_PAIRS {
            return Err(CalibrationError::TooFewPairs(samples.len()));
        }
        let finite = |g: &Gaussian2| {
            g.mean
                .iter()
                .chain(g.covariance.iter())
                .all(|v| v.is_finite())
        };
        if let Some(i) = samples
            .iter()
            .position(|s| !(finite(&s.pred) && finite(&s.truth)))
        {
            return Err(CalibrationError::InvalidCentre(format!(
                "cannot be fitted: sample {i} is not finite"
            )));
        }
        let row = |s: &CentreSample| (s.pred.covariance, s.truth.mean - s.pred.mean);
        let truncated: Vec<_> = samples.iter().filter(|s| s.truncated).map(row).collect();
        let inside: Vec<_> = samples.iter().filter(|s| !s.truncated).map(row).collect();
        if truncated.len() < MIN_TRUNCATED_SAMPLES || inside.len() < MIN_TRUNCATED_SAMPLES {
            let all: Vec<_> = samples.iter().map(row).collect();
            let (k, f) = maximum_likelihood(&[&all])?;
            return Self::new(k[0], k[0], f);
        }
        let (k, f) = maximum_likelihood(&[&inside, &truncated])?;
        Self::new(k[0], k[1], f)
    }

    /// How the samples' centre errors fall against this ([`CentreCoverage`]).
    pub fn coverage(&self, samples: &[CentreSample]) -> CentreCoverage {
        CentreCoverage::of(samples.iter().map(|s| {
            (
                s.truth.mean - s.pred.mean,
                self.covariance(&s.pred.covariance, s.truncated),
            )
        }))
    }

    /// The metadata value: a JSON object with the form name, the three parameters, the
    /// ellipse calibration it was fitted with (`null`: none) and, optionally, what it was
    /// fitted on.
    pub fn to_json(&self, fitted_on: Option<&str>) -> String {
        let stored = StoredCentre {
            form: CENTRE_FORM.into(),
            scale: self.scale,
            scale_truncated: self.scale_truncated,
            floor_px: self.floor_px,
            ellipse_calibration: self.fitted_with.map(|c| StoredCoefficients {
                a0: c.a0,
                a1: c.a1,
                a2: c.a2,
                b: c.b,
            }),
            fitted_on: fitted_on.map(str::to_string),
        };
        serde_json::to_string_pretty(&stored).expect("plain struct serialises")
    }

    /// Reads a [`to_json`](Self::to_json) value; another form, a missing or unknown field, or
    /// values [`new`](Self::new) refuses are errors.
    pub fn from_json(text: &str) -> Result<Self, CalibrationError> {
        let s: StoredCentre = serde_json::from_str(text).map_err(|e| {
            CalibrationError::InvalidCentre(format!("is not valid JSON of it: {e}"))
        })?;
        if s.form != CENTRE_FORM {
            return Err(CalibrationError::InvalidCentre(format!(
                "has form {:?}; this version reads {CENTRE_FORM:?}",
                s.form
            )));
        }
        let calibration = s
            .ellipse_calibration
            .map(|c| EllipseCalibration::new(c.a0, c.a1, c.a2, c.b))
            .transpose()
            .map_err(|e| CalibrationError::InvalidCentre(format!("fitted with an {e}")))?;
        Ok(Self::new(s.scale, s.scale_truncated, s.floor_px)?.with_calibration(calibration))
    }
}

impl std::fmt::Display for CentreUncertainty {
    /// `C = k² Σ + f² I (k 0.2031, 0.3642 truncated; f 0.849 px of the network grid)`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "C = k² Σ + f² I (k {:.4}, {:.4} truncated; f {:.3} px of the network grid)",
            self.scale, self.scale_truncated, self.floor_px
        )
    }
}

/// What a model's detections carry as their pose covariance, in words (the node's start-up
/// log and `/diagnostics`).
pub fn centre_covariance_text(uncertainty: Option<&CentreUncertainty>) -> String {
    match uncertainty {
        Some(u) => format!("the model's centre uncertainty {u}"),
        None => "the spread Σ (the model has no centre uncertainty)".into(),
    }
}

/// The minimum of `f` over `[lo, hi]`: a 0.25 grid, then 0.05, 0.01 and 0.001 grids of ±10
/// steps about the best point (for smooth costs with one basin, as the likelihoods here are in
/// log parameters). A search, not a gradient method: the costs are cheap, and a search has no
/// starting point to get wrong.
fn grid_minimum(f: impl Fn(f64) -> f64, lo: f64, hi: f64) -> (f64, f64) {
    let search = |a: f64, b: f64, step: f64| {
        let n = ((b - a) / step).round() as i64;
        (0..=n)
            .map(|i| a + i as f64 * step)
            .map(|x| (x, f(x)))
            .fold(
                (a, f64::INFINITY),
                |best, p| if p.1 < best.1 { p } else { best },
            )
    };
    let mut best = search(lo, hi, 0.25);
    for step in [0.05, 0.01, 0.001] {
        best = search(best.0 - 10.0 * step, best.0 + 10.0 * step, step);
    }
    best
}

/// The maximum of the Gaussian likelihood of the groups' centre errors `(Σ, e)` under
/// `C = k_g² Σ + f² I`, one `k_g` per group and one `f`: minimises
/// `Σ ln det C + eᵀ C⁻¹ e` over `ln f ∈ [−9, 5]` and, for each `f`, over each group's
/// `ln k_g ∈ [−9, 3]` (given `f` the groups' terms are independent).
fn maximum_likelihood(
    groups: &[&[(Matrix2<f64>, Vector2<f64>)]],
) -> Result<(Vec<f64>, f64), CalibrationError> {
    const U_MAX: f64 = 3.0;
    const V_MAX: f64 = 5.0;
    // Each row as plain numbers: Σxx, Σxy, Σyy and the products of e (the search evaluates
    // the cost millions of times; scalar arithmetic keeps debug builds quick too).
    let groups: Vec<Vec<[f64; 6]>> = groups
        .iter()
        .map(|rows| {
            rows.iter()
                .map(|(s, e)| {
                    let sxy = 0.5 * (s[(0, 1)] + s[(1, 0)]);
                    [s[(0, 0)], sxy, s[(1, 1)], e.x * e.x, e.x * e.y, e.y * e.y]
                })
                .collect()
        })
        .collect();
    let cost = |rows: &[[f64; 6]], u: f64, v: f64| -> f64 {
        let (k2, f2) = ((2.0 * u).exp(), (2.0 * v).exp());
        rows.iter()
            .map(|&[sxx, sxy, syy, exx, exy, eyy]| {
                let (cxx, cxy, cyy) = (k2 * sxx + f2, k2 * sxy, k2 * syy + f2);
                let det = cxx * cyy - cxy * cxy;
                // eᵀ C⁻¹ e with the adjugate: C⁻¹ = adj(C) / det.
                det.ln() + (exx * cyy - 2.0 * exy * cxy + eyy * cxx) / det
            })
            .sum()
    };
    let best_k = |v: f64| -> Vec<(f64, f64)> {
        groups
            .iter()
            .map(|rows| grid_minimum(|u| cost(rows, u, v), -9.0, U_MAX))
            .collect()
    };
    let (v, total) = grid_minimum(|v| best_k(v).iter().map(|(_, c)| c).sum(), -9.0, V_MAX);
    if !total.is_finite() {
        return Err(CalibrationError::Singular);
    }
    let u: Vec<f64> = best_k(v).iter().map(|(u, _)| *u).collect();
    // A best point at an upper bound means the likelihood would still grow beyond it: errors
    // hundreds of px, or of ellipses, off — labels that do not belong to the images.
    if v >= V_MAX - 0.25 || u.iter().any(|&u| u >= U_MAX - 0.25) {
        return Err(CalibrationError::InvalidCentre(format!(
            "fit reached its search bound (k ≤ e^{U_MAX}, f ≤ e^{V_MAX} px): do the labels belong to the images?"
        )));
    }
    Ok((u.iter().map(|u| u.exp()).collect(), v.exp()))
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

    /// `n` centre errors drawn from `N(0, C)` of `truth` for ellipses of many sizes and
    /// shapes, one in `every` of them truncated.
    fn centre_samples(
        truth: CentreUncertainty,
        n: usize,
        every: usize,
        seed: u64,
    ) -> Vec<CentreSample> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|i| {
                let t = i as f64;
                let pred = g(2.0 + (t * 0.37) % 60.0, 1.0 + (t * 0.71) % 15.0, t * 0.13);
                let truncated = i % every == 0;
                let c = truth
                    .covariance(&pred.covariance, truncated)
                    .cholesky()
                    .unwrap()
                    .l();
                // Box–Muller: two independent standard normals.
                let (u1, u2): (f64, f64) = (rng.random::<f64>().max(1e-300), rng.random());
                let (r, a) = ((-2.0 * u1.ln()).sqrt(), std::f64::consts::TAU * u2);
                let mut truth = pred;
                truth.mean += c * Vector2::new(r * a.cos(), r * a.sin());
                CentreSample {
                    pred,
                    truth,
                    truncated,
                }
            })
            .collect()
    }

    #[test]
    fn centre_uncertainty_fit_recovers_its_parameters() {
        let truth = CentreUncertainty::new(0.15, 0.35, 0.8).unwrap();
        let samples = centre_samples(truth, 1500, 4, 1);
        let fit = CentreUncertainty::fit(&samples).unwrap();
        for (got, want, tol) in [
            (fit.scale, 0.15, 0.06),
            (fit.scale_truncated, 0.35, 0.08),
            (fit.floor_px, 0.8, 0.12),
        ] {
            assert!((got / want - 1.0).abs() < tol, "{fit:?}");
        }
        // At the likelihood's maximum over a family closed under scaling, the mean NEES is 2.
        assert!((fit.coverage(&samples).mean_nees - 2.0).abs() < 0.01);
        // Errors drawn from it fall as a Gaussian's do, on a sample it was not fitted on.
        let c = fit.coverage(&centre_samples(truth, 1500, 4, 2));
        assert_eq!(c.frames, 1500);
        for (got, want) in c.within.iter().zip(COVERAGE_OF_A_GAUSSIAN) {
            assert!((got - want).abs() < 0.04, "{c:?}");
        }
        assert!((c.mean_nees - 2.0).abs() < 0.2, "{c:?}");
        // A floor-only truth: the scale goes to (nearly) nothing.
        let floor_only = CentreUncertainty::new(0.0, 0.0, 1.5).unwrap();
        let fit = CentreUncertainty::fit(&centre_samples(floor_only, 800, 4, 3)).unwrap();
        assert!(
            fit.scale < 0.02 && (fit.floor_px / 1.5 - 1.0).abs() < 0.1,
            "{fit:?}"
        );
        // Too few truncated frames to fit their own k: one k for all.
        let few = centre_samples(CentreUncertainty::new(0.2, 0.2, 0.5).unwrap(), 200, 50, 4);
        let fit = CentreUncertainty::fit(&few).unwrap();
        assert_eq!(fit.scale, fit.scale_truncated);
        assert!((fit.scale / 0.2 - 1.0).abs() < 0.15, "{fit:?}");
        // And too few inside the image (every frame but one in 50 truncated): the same.
        let mostly: Vec<CentreSample> = few
            .iter()
            .map(|s| CentreSample {
                truncated: !s.truncated,
                ..*s
            })
            .collect();
        let fit = CentreUncertainty::fit(&mostly).unwrap();
        assert_eq!(fit.scale, fit.scale_truncated);
        // A sample that is not finite is refused by index; errors of thousands of ellipses
        // (labels of other images) reach the search's bound and are refused too.
        let mut bad = few.clone();
        bad[7].truth.mean.x = f64::NAN;
        let e = CentreUncertainty::fit(&bad).unwrap_err();
        assert!(e.to_string().contains("sample 7"), "{e}");
        let mut far = few.clone();
        for s in &mut far {
            s.truth.mean *= 1e6;
        }
        let e = CentreUncertainty::fit(&far).unwrap_err();
        assert!(e.to_string().contains("search bound"), "{e}");
        assert_eq!(
            CentreUncertainty::fit(&samples[..5]),
            Err(CalibrationError::TooFewPairs(5))
        );
    }

    #[test]
    fn centre_uncertainty_is_scaled_spread_plus_floor_and_refuses_bad_values() {
        let e = g(12.0, 5.0, 0.7);
        let u = CentreUncertainty::new(0.5, 1.0, 2.0).unwrap();
        let want = e.covariance * 0.25 + Matrix2::identity() * 4.0;
        assert!((u.covariance(&e.covariance, false) - want).abs().max() < 1e-12);
        let want = e.covariance + Matrix2::identity() * 4.0;
        assert!((u.covariance(&e.covariance, true) - want).abs().max() < 1e-12);
        // An exact centre is at distance 0; one 1 σ off along x (a diagonal C) at 1.
        let diag = g(4.0, 2.0, 0.0);
        let c = CentreUncertainty::new(0.5, 0.5, 0.0).unwrap();
        let mut off = diag;
        off.mean.x += 2.0;
        let sample = |truth| CentreSample {
            pred: diag,
            truth,
            truncated: false,
        };
        assert_eq!(c.coverage(&[sample(diag)]).mean_nees, 0.0);
        let one = c.coverage(&[sample(off)]);
        assert!((one.mean_nees - 1.0).abs() < 1e-12);
        assert_eq!(one.within, [1.0, 1.0, 1.0]);
        // Singular covariances count as outside.
        let singular = CentreCoverage::of([(Vector2::new(1.0, 0.0), Matrix2::zeros())]);
        assert_eq!(
            (singular.within, singular.mean_nees),
            ([0.0; 3], f64::INFINITY)
        );
        for (k, kt, f) in [
            (f64::NAN, 1.0, 1.0),
            (1.0, 1.0, f64::INFINITY),
            (-0.1, 1.0, 1.0),
            (0.1, -0.1, 1.0),
            (0.1, 0.1, -1.0),
            (0.0, 1.0, 0.0),
            (1.0, 0.0, 0.0),
            (1e-100, 1.0, 1.0),
            (1.0, 1.0, 1e-100),
            (1e160, 1.0, 1.0),
            (1.0, 1.0, 1e5),
        ] {
            assert!(
                matches!(
                    CentreUncertainty::new(k, kt, f),
                    Err(CalibrationError::InvalidCentre(_))
                ),
                "{k} {kt} {f}"
            );
        }
        let text = u.to_json(Some("validation"));
        assert_eq!(CentreUncertainty::from_json(&text).unwrap(), u);
        assert_eq!(u.fitted_with, None);
        // The calibration it was fitted with travels with it, to the last bit.
        let k = EllipseCalibration::new(-0.076811429, 1.0388239160643702, -0.16, 1.2161).unwrap();
        let with = u.with_calibration(Some(k));
        assert_eq!(
            CentreUncertainty::from_json(&with.to_json(None)).unwrap(),
            with
        );
        let bad_cal = with.to_json(None).replace("1.2161", "-1.0");
        assert!(CentreUncertainty::from_json(&bad_cal).is_err());
        assert!(
            CentreUncertainty::from_json(&text.replace(CENTRE_FORM, "student_t"))
                .unwrap_err()
                .to_string()
                .contains("student_t")
        );
        assert!(CentreUncertainty::from_json(&text.replace("0.5", "-0.5")).is_err());
        let no_truncated = r#"{"form": "scaled_spread", "scale": 1, "floor_px": 1}"#;
        assert!(CentreUncertainty::from_json(no_truncated).is_err());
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
