//! E-DSNT: the mean and covariance of a heatmap (paper §III-B, Eq. 11–15).
//!
//! With `Ẑ` the normalised heatmap (sum 1) and `X`, `Y` the DSNT coordinate grids
//! `X_j = (2j − (W+1))/W`, `Y_i = (2i − (H+1))/H` (`j`, `i` from 1):
//! `μ = (⟨Ẑ, X⟩_F, ⟨Ẑ, Y⟩_F)` and `Σ_xx = ⟨Ẑ, (X−μx)⊙(X−μx)⟩_F`, `Σ_yy`, `Σ_xy` likewise.
//!
//! This is the node's hot path. It makes one pass over the heatmap that builds its two
//! marginals — the column masses `c_j = Σ_i z_ij` and the row masses `r_i = Σ_j z_ij` — and the
//! row moments `u_i = Σ_j z_ij X_j`, all accumulated in f64. Everything else is done on those
//! W + 2H numbers, in two passes (mean first, then central moments):
//! `Σ_xx = Σ_j c_j (X_j − μx)²`, `Σ_yy = Σ_i r_i (Y_i − μy)²` and
//! `Σ_xy = Σ_i (Y_i − μy)(u_i − μx r_i)`. The variances are thus exact two-pass central moments
//! (no `E[x²] − E[x]²` cancellation); the covariance term's only cancellation, in
//! `u_i − μx r_i`, is bounded by `ε·max|X|/σ_x` relative, i.e. below 1e-12 for any heatmap
//! wider than a third of a pixel. The result does not depend on the heatmap's total mass (it
//! is divided out), so unnormalised input is fine.
//!
//! ```
//! use gaussloc::edsnt::edsnt;
//! // A uniform 4×2 heatmap: the grid is X = (−¾, −¼, ¼, ¾), Y = (−½, ½).
//! let g = edsnt(&[1.0f32; 8], 4, 2).unwrap();
//! assert_eq!((g.mean.x, g.mean.y), (0.0, 0.0));
//! assert!((g.covariance[(0, 0)] - 0.3125).abs() < 1e-15); // mean of X²
//! assert!((g.covariance[(1, 1)] - 0.25).abs() < 1e-15);
//! ```

use nalgebra::{Matrix2, Vector2};

use crate::geometry::{Gaussian2, GeometryError};
use crate::transform::{NetTransform, normalized_gaussian_to_pixels, pixel_gaussian_to_normalized};

/// Largest moment mismatch (relative to the observed spread) at which a correction by
/// [`Edsnt::untruncate`] is accepted.
pub const UNTRUNCATE_ACCEPT: f64 = 1e-3;
/// Largest growth of `tr Σ` that a correction may make.
pub const UNTRUNCATE_MAX_GROWTH: f64 = 4.0;
/// Largest shift of the mean that a correction may make, in observed standard deviations.
pub const UNTRUNCATE_MAX_SHIFT: f64 = 3.0;

fn pixel_to_normalized_gaussian(g: &Gaussian2, w: u32, h: u32) -> Result<Gaussian2, EdsntError> {
    pixel_gaussian_to_normalized(g, w, h).map_err(|_| EdsntError::Degenerate)
}

/// Why E-DSNT could not extract a Gaussian.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EdsntError {
    #[error("heatmap has {got} values, expected {width}×{height} = {}", width * height)]
    ShapeMismatch {
        width: usize,
        height: usize,
        got: usize,
    },
    #[error("heatmap is empty")]
    Empty,
    #[error("heatmap has non-finite values")]
    NonFinite,
    #[error("heatmap has no mass (sum {0:e})")]
    ZeroMass(f64),
    #[error("heatmap covariance is degenerate (not positive definite)")]
    Degenerate,
}

/// A reusable E-DSNT layer for one grid size: holds the coordinate grids and the scratch
/// buffers (marginals, flat softmax), so a per-frame call allocates nothing.
#[derive(Debug, Clone)]
pub struct Edsnt {
    width: usize,
    height: usize,
    xs: Vec<f64>,
    ys: Vec<f64>,
    scratch: Vec<f32>,
    col_mass: Vec<f64>,
    row_mass: Vec<f64>,
    row_moment: Vec<f64>,
}

impl Edsnt {
    /// A layer for `width × height` heatmaps (row-major, `height` rows of `width` values).
    pub fn new(width: usize, height: usize) -> Self {
        let grid = |n: usize| {
            (1..=n)
                .map(|j| (2.0 * j as f64 - (n as f64 + 1.0)) / n as f64)
                .collect()
        };
        Self {
            width,
            height,
            xs: grid(width),
            ys: grid(height),
            scratch: Vec::new(),
            col_mass: Vec::with_capacity(width),
            row_mass: Vec::with_capacity(height),
            row_moment: Vec::with_capacity(height),
        }
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    fn check_shape(&self, len: usize) -> Result<(), EdsntError> {
        if self.width == 0 || self.height == 0 {
            return Err(EdsntError::Empty);
        }
        if len != self.width * self.height {
            return Err(EdsntError::ShapeMismatch {
                width: self.width,
                height: self.height,
                got: len,
            });
        }
        Ok(())
    }

    /// μ and Σ, in DSNT normalised coordinates, of a non-negative heatmap (any total mass).
    pub fn extract<T: Copy + Into<f64>>(&mut self, heatmap: &[T]) -> Result<Gaussian2, EdsntError> {
        self.check_shape(heatmap.len())?;
        self.col_mass.clear();
        self.col_mass.resize(self.width, 0.0);
        self.row_mass.clear();
        self.row_moment.clear();
        for row in heatmap.chunks_exact(self.width) {
            let (mass, moment) = accumulate_row(row, &self.xs, &mut self.col_mass);
            self.row_mass.push(mass);
            self.row_moment.push(moment);
        }
        moments_from_marginals(
            &self.xs,
            &self.ys,
            &self.col_mass,
            &self.row_mass,
            &self.row_moment,
        )
    }

    /// μ and Σ of `flat_softmax(logits)` (softmax over all H·W positions, as dsntnn's
    /// `flat_softmax`): the heatmap regressed by the network's last layer (paper §III-A).
    pub fn extract_logits(&mut self, logits: &[f32]) -> Result<Gaussian2, EdsntError> {
        self.check_shape(logits.len())?;
        let max = finite_max(logits)?;
        exp_shifted(logits, max, &mut self.scratch);
        let scratch = std::mem::take(&mut self.scratch);
        let result = self.extract(&scratch);
        self.scratch = scratch;
        result
    }

    /// Fills `out` with `flat_softmax(logits)` (normalised to sum 1) — for the debug image and
    /// for confidence measures; [`Edsnt::extract_logits`] does not need it. Returns the log of
    /// the normaliser, `ln Z = ln Σ exp(l)`, so that `ln p_i = l_i − ln Z` needs no logarithm.
    pub fn softmax_into(logits: &[f32], out: &mut Vec<f32>) -> Result<f64, EdsntError> {
        let max = finite_max(logits)?;
        let sum = exp_shifted(logits, max, out);
        if sum <= 0.0 {
            return Err(EdsntError::ZeroMass(sum));
        }
        let inv = (1.0 / sum) as f32;
        out.iter_mut().for_each(|v| *v *= inv);
        Ok(f64::from(max) + sum.ln())
    }

    /// Truncation-aware extraction: the Gaussian `N(μ, Σ)` whose restriction to this grid has
    /// the moments `observed` (normalised coordinates, as [`Edsnt::extract`] returns them).
    ///
    /// E-DSNT gives the moments of the heatmap *on the grid*. When the target is partly out of
    /// frame, its label heatmap is a Gaussian cut by the border, whose moments are biased
    /// towards the inside (the paper's stated weakness on SPEED+, §IV). This inverts the cut by
    /// moment matching: find θ = (μ, Σ) with `F(θ) = observed`, where `F` renders `N(θ)`
    /// point-sampled on the grid and takes its E-DSNT moments. It is solved with Broyden's
    /// method from θ₀ = `observed` and `J₀ = I` (exact without truncation, so an untruncated
    /// heatmap costs one rendering), in units of the observed spread; steps that would leave Σ
    /// not positive definite are halved. Stops when the moments agree to `tol` (relative to
    /// the observed spread) or after `max_iter` renderings.
    ///
    /// The correction is kept only if it matches the moments (to [`UNTRUNCATE_ACCEPT`]) and is
    /// a plausible cut (`tr Σ` grows at most [`UNTRUNCATE_MAX_GROWTH`]×, the mean moves at most
    /// [`UNTRUNCATE_MAX_SHIFT`] observed σ); otherwise `observed` is returned unchanged.
    ///
    /// Returns the corrected Gaussian (normalised coordinates) and the renderings used.
    pub fn untruncate(
        &mut self,
        observed: &Gaussian2,
        max_iter: usize,
        tol: f64,
    ) -> Result<(Gaussian2, usize), EdsntError> {
        use nalgebra::{SMatrix, SVector};
        let (w, h) = (self.width as u32, self.height as u32);
        let to_px = |g: &Gaussian2| {
            normalized_gaussian_to_pixels(g, w, h).map_err(|_| EdsntError::Degenerate)
        };
        let target = to_px(observed)?;
        // θ in units of the observed spread: means / s, covariances / s².
        let s = (0.5 * target.covariance.trace())
            .sqrt()
            .max(f64::MIN_POSITIVE);
        let pack = |g: &Gaussian2| {
            let c = &g.covariance;
            SVector::<f64, 5>::new(
                g.mean.x / s,
                g.mean.y / s,
                c[(0, 0)] / (s * s),
                c[(0, 1)] / (s * s),
                c[(1, 1)] / (s * s),
            )
        };
        let unpack = |v: &SVector<f64, 5>| {
            Gaussian2::new(
                Vector2::new(v[0] * s, v[1] * s),
                Matrix2::new(v[2], v[3], v[3], v[4]) * (s * s),
            )
        };
        let goal = pack(&target);
        let mut theta = goal;
        let mut current = target;
        let mut jac = SMatrix::<f64, 5, 5>::identity();
        let mut buffer = Vec::new();
        let mut residual = |g: &Gaussian2, this: &mut Self| -> Option<SVector<f64, 5>> {
            crate::labels::render_gaussian_into(g, this.width, this.height, &mut buffer).ok()?;
            let m = to_px(&this.extract(&buffer).ok()?).ok()?;
            Some(pack(&m) - goal)
        };
        let Some(mut r) = residual(&current, self) else {
            return Ok((*observed, 1));
        };
        let mut renders = 1;
        // A candidate far larger than the grid means the heatmap is no cut Gaussian (e.g. a
        // near-uniform one): the moments would be matched by an ever wider Gaussian.
        let max_trace = 2.0 * (10.0 * self.width.max(self.height) as f64).powi(2);
        let mut best = (r.norm(), current);
        while renders < max_iter && r.norm() > tol {
            let Some(step) = jac.lu().solve(&(-r)) else {
                break;
            };
            let mut t = 1.0;
            let mut accepted = None;
            while t > 1e-3 && renders < max_iter {
                let candidate = theta + step * t;
                if let Ok(g) = unpack(&candidate)
                    && g.covariance.trace() <= max_trace
                {
                    renders += 1;
                    if let Some(r_new) = residual(&g, self) {
                        accepted = Some((candidate, g, r_new));
                        break;
                    }
                }
                t *= 0.5;
            }
            let Some((candidate, g, r_new)) = accepted else {
                break;
            };
            let ds = candidate - theta;
            let dr = r_new - r;
            let denom = ds.norm_squared();
            if denom > 0.0 {
                jac += (dr - jac * ds) * ds.transpose() / denom;
            }
            theta = candidate;
            current = g;
            r = r_new;
            if r.norm() < best.0 {
                best = (r.norm(), current);
            }
        }
        // Accept the correction only when it explains the heatmap (the moments matched) with a
        // plausible cut: a heatmap that is no cut Gaussian (a poor prediction) could otherwise
        // be "explained" by a far larger or displaced one. Else keep the observed moments.
        let spread = target.covariance.trace();
        let plausible = best.0 <= UNTRUNCATE_ACCEPT
            && best.1.covariance.trace() <= UNTRUNCATE_MAX_GROWTH * spread
            && (best.1.mean - target.mean).norm() <= UNTRUNCATE_MAX_SHIFT * spread.sqrt();
        if !plausible {
            return Ok((*observed, renders));
        }
        Ok((pixel_to_normalized_gaussian(&best.1, w, h)?, renders))
    }

    /// A normalised-coordinate Gaussian of this grid in source-image pixels, through the
    /// image→network `transform` that produced the network input.
    pub fn to_source_pixels(
        &self,
        g: &Gaussian2,
        transform: &NetTransform,
    ) -> Result<Gaussian2, GeometryError> {
        let net = normalized_gaussian_to_pixels(g, self.width as u32, self.height as u32)?;
        transform.gaussian_to_source(&net)
    }
}

/// E-DSNT of a row-major `width × height` heatmap, in normalised coordinates.
/// See [`Edsnt`] to reuse the grids across calls.
pub fn edsnt<T: Copy + Into<f64>>(
    heatmap: &[T],
    width: usize,
    height: usize,
) -> Result<Gaussian2, EdsntError> {
    Edsnt::new(width, height).extract(heatmap)
}

/// Number of independent accumulators in the row pass: enough lanes for the compiler to
/// vectorise the f64 reductions (IEEE addition is not associative, so it will not split one sum).
const LANES: usize = 8;

/// Adds one row into the column masses and returns its mass `r_i` and moment `u_i = Σ z·X`.
#[inline]
fn accumulate_row<T: Copy + Into<f64>>(row: &[T], xs: &[f64], col_mass: &mut [f64]) -> (f64, f64) {
    let mut m = [0.0f64; LANES];
    let mut u = [0.0f64; LANES];
    let mut zc = row.chunks_exact(LANES);
    let mut xc = xs.chunks_exact(LANES);
    let mut cc = col_mass.chunks_exact_mut(LANES);
    for ((z, x), c) in (&mut zc).zip(&mut xc).zip(&mut cc) {
        for k in 0..LANES {
            let v: f64 = z[k].into();
            c[k] += v;
            m[k] += v;
            u[k] += v * x[k];
        }
    }
    let (mut mass, mut moment) = (m.iter().sum::<f64>(), u.iter().sum::<f64>());
    for ((&z, &x), c) in zc
        .remainder()
        .iter()
        .zip(xc.remainder())
        .zip(cc.into_remainder())
    {
        let v: f64 = z.into();
        *c += v;
        mass += v;
        moment += v * x;
    }
    (mass, moment)
}

/// μ and Σ from the marginals (see the module documentation).
fn moments_from_marginals(
    xs: &[f64],
    ys: &[f64],
    col_mass: &[f64],
    row_mass: &[f64],
    row_moment: &[f64],
) -> Result<Gaussian2, EdsntError> {
    let mass: f64 = row_mass.iter().sum();
    let col_total: f64 = col_mass.iter().sum();
    if !mass.is_finite() || !col_total.is_finite() || row_moment.iter().any(|u| !u.is_finite()) {
        return Err(EdsntError::NonFinite);
    }
    if mass <= f64::MIN_POSITIVE {
        return Err(EdsntError::ZeroMass(mass));
    }
    let inv = 1.0 / mass;
    let mx = xs.iter().zip(col_mass).map(|(x, c)| x * c).sum::<f64>() * inv;
    let my = ys.iter().zip(row_mass).map(|(y, r)| y * r).sum::<f64>() * inv;
    let sxx = xs
        .iter()
        .zip(col_mass)
        .map(|(x, c)| c * (x - mx) * (x - mx))
        .sum::<f64>()
        * inv;
    let syy = ys
        .iter()
        .zip(row_mass)
        .map(|(y, r)| r * (y - my) * (y - my))
        .sum::<f64>()
        * inv;
    let sxy = ys
        .iter()
        .zip(row_mass)
        .zip(row_moment)
        .map(|((y, r), u)| (y - my) * (u - mx * r))
        .sum::<f64>()
        * inv;
    if ![mx, my, sxx, syy, sxy].iter().all(|v| v.is_finite()) {
        return Err(EdsntError::NonFinite);
    }
    Gaussian2::new(Vector2::new(mx, my), Matrix2::new(sxx, sxy, sxy, syy))
        .map_err(|_| EdsntError::Degenerate)
}

/// `out = exp(logits − max)`, eight at a time with `wide`'s vector exponential (Cephes' expf
/// polynomial): the scalar libm call per cell was most of the softmax's time. `wide` picks its
/// instructions when the crate is compiled, so one binary gives the same bits on every x86-64
/// CPU. The tail is padded into one more vector so every cell takes the same path. Returns the
/// sum of `out` in f64, in eight lane sums (one running sum is a serial chain of adds).
fn exp_shifted(logits: &[f32], max: f32, out: &mut Vec<f32>) -> f64 {
    use wide::f32x8;
    let shift = f32x8::splat(max);
    out.clear();
    out.reserve(logits.len());
    let mut sums = [0.0f64; 8];
    let mut push = |v: [f32; 8], n: usize| {
        let e = (f32x8::from(v) - shift).exp().to_array();
        for (s, &x) in sums.iter_mut().zip(&e[..n]) {
            *s += f64::from(x);
        }
        out.extend_from_slice(&e[..n]);
    };
    let chunks = logits.chunks_exact(8);
    let tail = chunks.remainder();
    for c in chunks {
        push([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]], 8);
    }
    if !tail.is_empty() {
        let mut v = [max; 8];
        v[..tail.len()].copy_from_slice(tail);
        push(v, tail.len());
    }
    sum_lanes(&sums)
}

/// The sum of eight lane accumulators, pairwise in a fixed order: what keeps the vectorised
/// loops here and in the pipeline's JS confidence deterministic whatever the vector width.
#[inline(always)]
pub(crate) fn sum_lanes(a: &[f64; 8]) -> f64 {
    ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7]))
}

/// The largest logit, or `NonFinite` if any is NaN or infinite — in eight lanes (a single
/// running `max` is a serial chain, as slow as the exponentials).
fn finite_max(logits: &[f32]) -> Result<f32, EdsntError> {
    const EXPONENT: u32 = 0x7f80_0000;
    let mut lanes = [f32::NEG_INFINITY; 8];
    // Any all-ones exponent (NaN or ±∞) sets this.
    let mut non_finite = 0u32;
    let chunks = logits.chunks_exact(8);
    let tail = chunks.remainder();
    for c in chunks {
        for (m, &l) in lanes.iter_mut().zip(c) {
            *m = m.max(l);
            non_finite |= u32::from(l.to_bits() & EXPONENT == EXPONENT);
        }
    }
    for &l in tail {
        lanes[0] = lanes[0].max(l);
        non_finite |= u32::from(l.to_bits() & EXPONENT == EXPONENT);
    }
    if non_finite != 0 {
        return Err(EdsntError::NonFinite);
    }
    Ok(lanes.into_iter().fold(f32::NEG_INFINITY, f32::max))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    /// The textbook two-pass formula over all pixels, as a reference.
    fn naive(z: &[f64], w: usize, h: usize) -> (Vector2<f64>, Matrix2<f64>) {
        let xs: Vec<f64> = (1..=w)
            .map(|j| (2.0 * j as f64 - (w as f64 + 1.0)) / w as f64)
            .collect();
        let ys: Vec<f64> = (1..=h)
            .map(|i| (2.0 * i as f64 - (h as f64 + 1.0)) / h as f64)
            .collect();
        let m: f64 = z.iter().sum();
        let (mut mx, mut my) = (0.0, 0.0);
        for i in 0..h {
            for j in 0..w {
                mx += z[i * w + j] * xs[j] / m;
                my += z[i * w + j] * ys[i] / m;
            }
        }
        let mut c = Matrix2::zeros();
        for i in 0..h {
            for j in 0..w {
                let d = Vector2::new(xs[j] - mx, ys[i] - my);
                c += z[i * w + j] / m * d * d.transpose();
            }
        }
        (Vector2::new(mx, my), c)
    }

    #[test]
    fn matches_naive_two_pass_on_odd_sizes() {
        let (w, h) = (37, 23);
        let z: Vec<f64> = (0..w * h)
            .map(|k| ((k * 7919) % 101) as f64 / 101.0)
            .collect();
        let g = edsnt(&z, w, h).unwrap();
        let (mu, cov) = naive(&z, w, h);
        assert_relative_eq!(g.mean, mu, epsilon = 1e-13);
        assert_relative_eq!(g.covariance, cov, epsilon = 1e-13);
    }

    #[test]
    fn errors_not_nan() {
        assert_eq!(edsnt(&[0.0f32; 12], 4, 3), Err(EdsntError::ZeroMass(0.0)));
        let mut z = vec![1.0f32; 12];
        z[5] = f32::NAN;
        assert_eq!(edsnt(&z, 4, 3), Err(EdsntError::NonFinite));
        z[5] = f32::INFINITY;
        assert_eq!(edsnt(&z, 4, 3), Err(EdsntError::NonFinite));
        assert!(matches!(
            edsnt(&[1.0f32; 11], 4, 3),
            Err(EdsntError::ShapeMismatch { .. })
        ));
        assert_eq!(edsnt::<f32>(&[], 0, 0), Err(EdsntError::Empty));
        // A single hot pixel has zero covariance: no Gaussian.
        let mut one = vec![0.0f32; 12];
        one[3] = 1.0;
        assert_eq!(edsnt(&one, 4, 3), Err(EdsntError::Degenerate));
        let mut layer = Edsnt::new(4, 3);
        assert_eq!(
            layer.extract_logits(&[f32::NAN; 12]),
            Err(EdsntError::NonFinite)
        );
    }

    #[test]
    fn logits_equal_softmax_then_extract() {
        let (w, h) = (16, 10);
        let logits: Vec<f32> = (0..w * h)
            .map(|k| ((k as f32) * 0.37).sin() * 3.0)
            .collect();
        let mut layer = Edsnt::new(w, h);
        let a = layer.extract_logits(&logits).unwrap();
        let mut p = Vec::new();
        let ln_z = Edsnt::softmax_into(&logits, &mut p).unwrap();
        for (&l, &pi) in logits.iter().zip(&p) {
            assert_relative_eq!(
                (f64::from(l) - ln_z).exp(),
                f64::from(pi),
                max_relative = 1e-6
            );
        }
        assert_relative_eq!(
            p.iter().map(|&v| v as f64).sum::<f64>(),
            1.0,
            epsilon = 1e-6
        );
        let b = layer.extract(&p).unwrap();
        assert_relative_eq!(a.mean, b.mean, epsilon = 1e-6);
        assert_relative_eq!(a.covariance, b.covariance, epsilon = 1e-6);
    }

    #[test]
    fn mass_is_divided_out() {
        let z: Vec<f32> = (0..64).map(|k| 1.0 + (k % 5) as f32).collect();
        let a = edsnt(&z, 8, 8).unwrap();
        let z3: Vec<f32> = z.iter().map(|v| v * 1e-20).collect();
        let b = edsnt(&z3, 8, 8).unwrap();
        assert_relative_eq!(a.mean, b.mean, epsilon = 1e-9);
        assert_relative_eq!(a.covariance, b.covariance, epsilon = 1e-9);
    }
}

#[cfg(test)]
mod untruncate_tests {
    use super::*;
    use crate::labels::render_gaussian;
    use crate::transform::pixel_gaussian_to_normalized;

    #[test]
    fn a_heatmap_that_is_no_cut_gaussian_is_left_alone() {
        // Uniform mass over the grid: its moments would be "explained" by an ever wider
        // Gaussian; the correction must be refused.
        let mut layer = Edsnt::new(64, 40);
        let uniform = vec![1.0f32; 64 * 40];
        let observed = layer.extract(&uniform).unwrap();
        let (out, _) = layer.untruncate(&observed, 30, 1e-7).unwrap();
        assert_eq!(out, observed);
    }

    #[test]
    fn a_cut_gaussian_is_recovered() {
        let (w, h) = (64usize, 40usize);
        let truth = Gaussian2::from_arrays([60.0, 20.0], [[36.0, 6.0], [6.0, 25.0]]).unwrap();
        let heat = render_gaussian(&truth, w, h).unwrap();
        let mut layer = Edsnt::new(w, h);
        let observed = layer.extract(&heat.data).unwrap();
        let (out, renders) = layer.untruncate(&observed, 30, 1e-9).unwrap();
        let expected = pixel_gaussian_to_normalized(&truth, w as u32, h as u32).unwrap();
        assert!(
            (out.mean - expected.mean).norm() < 1e-8,
            "{out:?} vs {expected:?} ({renders})"
        );
        assert!(
            (out.covariance - expected.covariance).norm()
                < 1e-8 * expected.covariance.norm() + 1e-12
        );
        assert!(
            (observed.mean - expected.mean).norm() > 1e-3,
            "the case is truncated"
        );
    }
}

#[cfg(test)]
mod exp_tests {
    use super::exp_shifted;

    /// The vector exponential agrees with f64 `exp` to f32 precision over the softmax's whole
    /// range, in full vectors and in the padded tail alike.
    #[test]
    fn exp_shifted_matches_f64_exp() {
        for n in 0..=17 {
            let logits: Vec<f32> = (0..n).map(|i| 3.0 - 5.4 * i as f32).collect();
            let mut out = vec![9.0; 3];
            let sum = exp_shifted(&logits, 3.0, &mut out);
            assert_eq!(out.len(), n);
            let plain: f64 = out.iter().map(|&v| f64::from(v)).sum();
            assert!(
                (sum - plain).abs() <= 1e-15 * plain.max(1.0),
                "n {n}: {sum} vs {plain}"
            );
            for (&l, &e) in logits.iter().zip(&out) {
                let want = f64::from(l - 3.0).exp();
                assert!(
                    ((f64::from(e) - want) / want).abs() < 4e-7,
                    "n {n}: {l} → {e} vs {want}"
                );
            }
        }
        let dense: Vec<f32> = (0..8000).map(|i| -87.0 * i as f32 / 8000.0).collect();
        let mut out = Vec::new();
        exp_shifted(&dense, 0.0, &mut out);
        for (&l, &e) in dense.iter().zip(&out) {
            let want = f64::from(l).exp();
            assert!(
                ((f64::from(e) - want) / want).abs() < 4e-7,
                "{l} → {e} vs {want}"
            );
        }
        // Far below the maximum (under f32's smallest subnormal) the result is 0.
        exp_shifted(&[-200.0, 0.0], 0.0, &mut out);
        assert_eq!(out, vec![0.0, 1.0]);
    }

    /// The eight-lane maximum finds the largest logit wherever it sits (any lane, the tail) and
    /// refuses NaN and ±∞ anywhere.
    #[test]
    fn finite_max_finds_the_maximum_and_refuses_non_finite() {
        use super::{EdsntError, finite_max};
        for n in 1..=19 {
            for at in 0..n {
                let mut v: Vec<f32> = (0..n).map(|i| -(i as f32) - 1.0).collect();
                v[at] = 5.0;
                assert_eq!(finite_max(&v).unwrap(), 5.0, "n {n} at {at}");
                for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
                    let mut w = v.clone();
                    w[at] = bad;
                    assert_eq!(finite_max(&w), Err(EdsntError::NonFinite), "n {n} at {at}");
                }
            }
        }
    }
}
