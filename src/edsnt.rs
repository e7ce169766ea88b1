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

/// Smallest share of the heatmap's mass, relative to what a clean Gaussian gives, that the
/// weighted heatmap must keep for [`Edsnt::adaptive`] to trust it; below it the start is kept.
pub const ADAPTIVE_MIN_MASS: f64 = 0.25;
/// [`Edsnt::adaptive`] stops when a pass moves the estimate by less than this (mean in σ plus
/// covariance relative to its trace).
pub const ADAPTIVE_TOLERANCE: f64 = 1e-6;
/// Smallest σ, in grid cells, of a Gaussian that [`Edsnt::adaptive`] returns: the weighted
/// moments of a blob only a few cells wide are dominated by the grid's sampling (its peak cell)
/// and cannot be deconvolved, so a narrower result gives way to the start.
pub const ADAPTIVE_MIN_SIGMA_CELLS: f64 = 1.5;
/// Cells farther than this many σ of the weighted blob (at convergence, `Σ s²/(1 + s²)`) from
/// the centre get no weight: it loses `e^{−18}` ≈ 1.5e-8 of its mass.
const ADAPTIVE_CUTOFF_SIGMAS: f64 = 6.0;

/// `c(k)`: the covariance of a 2-D Gaussian restricted to its own k-σ ellipse, as a multiple of
/// Σ (used by [`Edsnt::windowed`]). With `r² ~ χ²₂` (density `e^{−r²/2}/2`),
/// `E[r² | r² ≤ k²] = 2 − k² e^{−k²/2}/(1 − e^{−k²/2})`, and the restriction keeps Σ's shape,
/// so `c(k) = E[r² | r² ≤ k²] / 2`.
pub fn window_covariance_factor(k: f64) -> f64 {
    let e = (-0.5 * k * k).exp();
    1.0 - 0.5 * k * k * e / (1.0 - e)
}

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
    /// A model whose metadata says its output is probabilities gave a clearly negative value:
    /// the output is no probability map (logits declared as probabilities, say).
    #[error(
        "the model's output holds {0:e}, which no probability is: is it logits? (its \
         metadata says probabilities)"
    )]
    NegativeProbability(f32),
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

    /// Distractor-robust extraction: Gaussian-weighted ("adaptive") moments of the heatmap,
    /// iterated from `start` (the whole heatmap's moments, [`Edsnt::extract`]).
    ///
    /// Beyond the paper. The flat softmax gives every cell some mass, and a network unsure of
    /// the target (the Earth behind it, a bright limb) puts a second, fainter blob on the
    /// distractor; the moments of the whole heatmap (Eq. 11–15) average the two, pulling μ and
    /// widening Σ, which is where much of the error behind the Earth comes from
    /// (docs/ACCURACY.md). As the adaptive moments of galaxy shapes (Bernstein & Jarvis 2002),
    /// each pass weights the heatmap by `w = exp(−½ (x − μₑ)ᵀ Σ_w⁻¹ (x − μₑ))`, a Gaussian of
    /// covariance `Σ_w = s² Σₑ` about the current estimate (μₑ, Σₑ), takes the E-DSNT moments
    /// (μₚ, Σₚ) of `heatmap · w`, and undoes the weighting exactly: the product of `N(μ, Σ)`
    /// and that weight is a Gaussian of covariance `Σₚ = (Σ⁻¹ + Σ_w⁻¹)⁻¹` and mean
    /// `Σₚ (Σ⁻¹ μ + Σ_w⁻¹ μₑ)`, so `Σ = (Σₚ⁻¹ − Σ_w⁻¹)⁻¹`, `μ = Σ (Σₚ⁻¹ μₚ − Σ_w⁻¹ μₑ)`. A
    /// clean Gaussian heatmap is therefore recovered in one pass (up to the grid's sampling,
    /// which smooth weights keep tiny), while a blob `d` estimate-σ away keeps only
    /// `e^{−d²/(2s²)}` of its pull. When the heatmap is no Gaussian and `Σₚ⁻¹ − Σ_w⁻¹` is not
    /// positive definite, the pass takes the damped update `Σ = Σₚ (1 + s²)/s²`, `μ = μₚ`
    /// (the same fixed point). It stops when a pass moves the estimate by less than
    /// [`ADAPTIVE_TOLERANCE`], or after `max_iter` passes.
    ///
    /// `start` is returned unchanged when the weighted heatmap keeps under
    /// [`ADAPTIVE_MIN_MASS`] of the share a clean Gaussian keeps (`s²/(1 + s²)`: the heatmap
    /// has no dominant blob), when a pass's moments are degenerate, when the result is
    /// narrower than [`ADAPTIVE_MIN_SIGMA_CELLS`] (a peak of a few cells: the weighting would
    /// keep the peak cell and drop the blob's skirt), or when `s` is not a positive number.
    /// Deterministic: the same heatmap gives the same bits. Returns the Gaussian (normalised
    /// coordinates) and the passes made. Visits only the cells near the estimate, so a pass
    /// costs what the target covers, not the grid.
    ///
    /// ```
    /// use gaussloc::edsnt::Edsnt;
    /// use gaussloc::geometry::Gaussian2;
    /// use gaussloc::labels::render_gaussian_into;
    /// use gaussloc::transform::normalized_gaussian_to_pixels;
    /// use nalgebra::{Matrix2, Vector2};
    /// // A Gaussian target at (40, 30) px plus a fainter, wide blob (a distractor) at (100, 60).
    /// let (w, h) = (128, 80);
    /// let (mut target, mut distractor) = (Vec::new(), Vec::new());
    /// let g = Gaussian2::new(Vector2::new(40.0, 30.0), Matrix2::new(36.0, 8.0, 8.0, 25.0)).unwrap();
    /// let d = Gaussian2::new(Vector2::new(100.0, 60.0), Matrix2::new(100.0, 0.0, 0.0, 100.0)).unwrap();
    /// render_gaussian_into(&g, w, h, &mut target).unwrap();
    /// render_gaussian_into(&d, w, h, &mut distractor).unwrap();
    /// let heatmap: Vec<f32> =
    ///     target.iter().zip(&distractor).map(|(t, d)| (0.8 * t + 0.2 * d) as f32).collect();
    /// let mut layer = Edsnt::new(w, h);
    /// let whole = layer.extract(&heatmap).unwrap();
    /// let (robust, passes) = layer.adaptive(&heatmap, &whole, 1.0, 20).unwrap();
    /// assert!(passes < 20);
    /// let px = |g| normalized_gaussian_to_pixels(&g, w as u32, h as u32).unwrap();
    /// let (whole, robust) = (px(whole), px(robust));
    /// assert!((whole.mean - g.mean).norm() > 10.0); // pulled 12 px towards the distractor
    /// assert!((robust.mean - g.mean).norm() < 0.1);
    /// assert!((robust.covariance - g.covariance).norm() < 0.5);
    /// ```
    pub fn adaptive(
        &self,
        heatmap: &[f32],
        start: &Gaussian2,
        s: f64,
        max_iter: usize,
    ) -> Result<(Gaussian2, usize), EdsntError> {
        self.check_shape(heatmap.len())?;
        if !(s.is_finite() && s > 0.0) {
            return Ok((*start, 0));
        }
        let beta = s * s;
        let total: f64 = heatmap.iter().map(|&v| f64::from(v)).sum();
        if !(total.is_finite() && total > 0.0) {
            return Ok((*start, 0));
        }
        let min_mass = ADAPTIVE_MIN_MASS * beta / (1.0 + beta) * total;
        // The weighted blob has σ = 1/√(1 + s²) weight-σ: the cutoff leaves it
        // ADAPTIVE_CUTOFF_SIGMAS of its own σ.
        let cutoff = ADAPTIVE_CUTOFF_SIGMAS / (1.0 + beta).sqrt();
        let mut estimate = *start;
        let mut passes = 0;
        let result = 'passes: {
            while passes < max_iter {
                passes += 1;
                let sw = estimate.covariance * beta;
                let Some(sw_inv) = sw.try_inverse() else {
                    break 'passes estimate;
                };
                let Some((mass, product)) =
                    self.local_moments(heatmap, &estimate.mean, &sw, &sw_inv, cutoff, true)
                else {
                    break 'passes *start;
                };
                if mass < min_mass {
                    break 'passes *start;
                }
                let Some(sp_inv) = product.covariance.try_inverse() else {
                    break 'passes *start;
                };
                let a = sp_inv - sw_inv;
                let deconvolved = a.try_inverse().and_then(|cov| {
                    let mean = cov * (sp_inv * product.mean - sw_inv * estimate.mean);
                    Gaussian2::new(mean, cov).ok()
                });
                let next = match deconvolved {
                    Some(g) => g,
                    None => match Gaussian2::new(
                        product.mean,
                        product.covariance * ((1.0 + beta) / beta),
                    ) {
                        Ok(g) => g,
                        Err(_) => break 'passes *start,
                    },
                };
                let trace = estimate.covariance.trace();
                let moved = (next.mean - estimate.mean).norm() / trace.sqrt()
                    + (next.covariance - estimate.covariance).norm() / trace;
                estimate = next;
                if moved < ADAPTIVE_TOLERANCE {
                    break;
                }
            }
            estimate
        };
        // The smallest σ in cells: the semi-minor axis of the result on the pixel grid.
        let narrow = normalized_gaussian_to_pixels(&result, self.width as u32, self.height as u32)
            .map_or(true, |px| {
                px.to_ellipse().semi_minor < ADAPTIVE_MIN_SIGMA_CELLS
            });
        if narrow {
            return Ok((*start, passes));
        }
        Ok((result, passes))
    }

    /// The moments of the heatmap within Mahalanobis distance `k` of `about` (cells beyond it
    /// get no weight), with Σ divided by [`window_covariance_factor`]`(k)` so that a Gaussian
    /// heatmap centred on `about` gives its own moments.
    ///
    /// What the pipeline measures after [`Edsnt::adaptive`] has located the target: the
    /// adaptive moments remove a distractor's pull but assume a Gaussian heatmap (their
    /// deconvolution inflates a flat-topped blob), while plain moments over a wide window
    /// (k = 4: c = 0.997) hold for any blob shape the window contains and still leave out what
    /// lies farther, where a distractor's pull on Σ, growing with the squared distance, is
    /// largest. Returns `about` when the window is empty or its moments are degenerate.
    pub fn windowed(
        &self,
        heatmap: &[f32],
        about: &Gaussian2,
        k: f64,
    ) -> Result<Gaussian2, EdsntError> {
        self.check_shape(heatmap.len())?;
        let Some(inv) = about.covariance.try_inverse() else {
            return Ok(*about);
        };
        if !(k.is_finite() && k > 0.0) {
            return Ok(*about);
        }
        Ok(self
            .local_moments(heatmap, &about.mean, &about.covariance, &inv, k, false)
            .and_then(|(_, m)| {
                Gaussian2::new(m.mean, m.covariance / window_covariance_factor(k)).ok()
            })
            .unwrap_or(*about))
    }

    /// Mass, mean and covariance of `heatmap · w` over the cells within Mahalanobis distance
    /// `cut` of `center` (`d²` under `cov`, whose inverse is `inv`), where `w = e^{−d²/2}` if
    /// `gaussian_weight`, else 1. Each row visits only its chord of that ellipse (solved from
    /// the quadratic `d² = cut²`), and the Gaussian weight follows the row by the recurrence
    /// `w_{j+1} = w_j r_j`, `r_{j+1} = r_j q` (d² is quadratic in j: three `exp` per row, as
    /// the label renderer), so a pass costs two multiplications and six multiply-adds per cell
    /// the target covers. The sums are taken about `center`, close to their mean, so the one
    /// pass keeps the central moments' precision (its cancellation is bounded by the squared
    /// offset of the mean in σ, a few at most). `None` without mass or for degenerate moments.
    fn local_moments(
        &self,
        heatmap: &[f32],
        center: &Vector2<f64>,
        cov: &Matrix2<f64>,
        inv: &Matrix2<f64>,
        cut: f64,
        gaussian_weight: bool,
    ) -> Option<(f64, Gaussian2)> {
        let (ia, ib, ic) = (inv[(0, 0)], inv[(0, 1)], inv[(1, 1)]);
        if !(ia > 0.0 && ia.is_finite()) {
            return None;
        }
        let (mx, my) = (center.x, center.y);
        let step = 2.0 / self.width as f64;
        let hy = cut * cov[(1, 1)].sqrt();
        let rows = cell_range(my - hy, my + hy, 2.0 / self.height as f64, self.height);
        let (mut m0, mut mx1, mut my1, mut mxx, mut mxy, mut myy) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        for i in rows {
            let dy = self.ys[i] - my;
            // The row's chord: ia·dx² + 2·ib·dy·dx + ic·dy² ≤ cut².
            let disc = (ib * dy) * (ib * dy) - ia * (ic * dy * dy - cut * cut);
            if disc < 0.0 {
                continue;
            }
            let half = disc.sqrt() / ia;
            let centre = mx - ib * dy / ia;
            let cols = cell_range(centre - half, centre + half, step, self.width);
            let Some(first) = cols.clone().next() else {
                continue;
            };
            let row = &heatmap[i * self.width..(i + 1) * self.width];
            let dx0 = self.xs[first] - mx;
            // −d²/2 at the first cell, its forward difference g, and g's constant difference.
            let (mut w, mut r, q) = if gaussian_weight {
                let f0 = -0.5 * (ia * dx0 * dx0 + 2.0 * ib * dx0 * dy + ic * dy * dy);
                let g0 = -0.5 * (ia * (2.0 * dx0 * step + step * step) + 2.0 * ib * dy * step);
                (f0.exp(), g0.exp(), (-ia * step * step).exp())
            } else {
                (1.0, 1.0, 1.0)
            };
            for (j, &z) in cols.clone().zip(&row[cols]) {
                let dx = self.xs[j] - mx;
                let v = f64::from(z) * w;
                m0 += v;
                mx1 += v * dx;
                my1 += v * dy;
                mxx += v * dx * dx;
                mxy += v * dx * dy;
                myy += v * dy * dy;
                w *= r;
                r *= q;
            }
        }
        if !(m0.is_finite() && m0 > f64::MIN_POSITIVE) {
            return None;
        }
        let (ox, oy) = (mx1 / m0, my1 / m0);
        let covariance = Matrix2::new(
            mxx / m0 - ox * ox,
            mxy / m0 - ox * oy,
            mxy / m0 - ox * oy,
            myy / m0 - oy * oy,
        );
        let g = Gaussian2::new(Vector2::new(mx + ox, my + oy), covariance).ok()?;
        Some((m0, g))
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

/// The cells of a DSNT axis of `n` cells (centres `(2j + 1)/n − 1`, `j` from 0, spacing `step`)
/// whose centres lie in `[lo, hi]` (normalised coordinates), clamped to the axis.
fn cell_range(lo: f64, hi: f64, step: f64, n: usize) -> std::ops::Range<usize> {
    if !(lo.is_finite() && hi.is_finite()) || lo > hi {
        return 0..0;
    }
    let index = |x: f64| (x + 1.0) / step - 0.5;
    let first = index(lo).ceil().clamp(0.0, n as f64) as usize;
    let end = (index(hi).floor() + 1.0).clamp(0.0, n as f64) as usize;
    first..end.max(first)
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
mod adaptive_tests {
    use super::*;

    /// A pixel-coordinate Gaussian rendered on a `w × h` grid, as f32 (the pipeline's type).
    fn rendered(mean: [f64; 2], cov: [f64; 3], w: usize, h: usize) -> (Gaussian2, Vec<f32>) {
        let g = Gaussian2::new(
            Vector2::new(mean[0], mean[1]),
            Matrix2::new(cov[0], cov[1], cov[1], cov[2]),
        )
        .unwrap();
        let mut data = Vec::new();
        crate::labels::render_gaussian_into(&g, w, h, &mut data).unwrap();
        (g, data.iter().map(|&v| v as f32).collect())
    }

    fn to_px(g: &Gaussian2, w: usize, h: usize) -> Gaussian2 {
        normalized_gaussian_to_pixels(g, w as u32, h as u32).unwrap()
    }

    /// Error of `g` against `truth`, relative to the truth's spread.
    fn rel_err(g: &Gaussian2, truth: &Gaussian2) -> f64 {
        let spread = truth.covariance.trace();
        (g.mean - truth.mean).norm() / spread.sqrt()
            + (g.covariance - truth.covariance).norm() / spread
    }

    #[test]
    fn window_covariance_factor_is_the_truncated_chi_square_mean() {
        // E[r² | r² ≤ k²] / 2 for r² ~ χ²₂, by the midpoint rule on the radial density r e^{−r²/2}.
        for k in [1.0, 1.5, 2.0, 3.0, 5.0] {
            let n = 200_000;
            let dr = k / n as f64;
            let (mut num, mut den) = (0.0, 0.0);
            for i in 0..n {
                let r = (i as f64 + 0.5) * dr;
                let p = r * (-0.5 * r * r).exp();
                num += r * r * p;
                den += p;
            }
            let c = window_covariance_factor(k);
            assert!((c - num / den / 2.0).abs() < 1e-8 * c, "k={k}: {c}");
        }
        assert!((window_covariance_factor(4.0) - 0.997_316).abs() < 1e-6);
        assert!(window_covariance_factor(40.0) == 1.0);
    }

    #[test]
    fn windowed_moments_of_a_gaussian_and_of_a_disk() {
        let (w, h) = (128, 80);
        let mut layer = Edsnt::new(w, h);
        // A Gaussian about its own moments: itself, whatever the window.
        let (truth, data) = rendered([50.3, 33.7], [60.0, 20.0, 30.0], w, h);
        let whole = layer.extract(&data).unwrap();
        for k in [2.0, 3.0, 4.0] {
            let g = to_px(&layer.windowed(&data, &whole, k).unwrap(), w, h);
            assert!(rel_err(&g, &truth) < 3e-2 / k.powi(2), "k={k}: {g:?}");
        }
        // A flat disk inside the window keeps its own moments (up to c(4) = 0.997), which the
        // adaptive moments, assuming a Gaussian, overstate.
        let mut disk = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let (dx, dy) = (x as f64 - 64.0, y as f64 - 40.0);
                if dx * dx + dy * dy <= 144.0 {
                    disk[y * w + x] = 1.0;
                }
            }
        }
        let whole = layer.extract(&disk).unwrap();
        let (adaptive, _) = layer.adaptive(&disk, &whole, 2.0, 20).unwrap();
        let windowed = layer.windowed(&disk, &adaptive, 4.0).unwrap();
        let (whole, adaptive, windowed) = (
            to_px(&whole, w, h),
            to_px(&adaptive, w, h),
            to_px(&windowed, w, h),
        );
        assert!(adaptive.covariance.trace() > 1.1 * whole.covariance.trace());
        assert!(
            rel_err(&windowed, &whole) < 4e-3,
            "{windowed:?} vs {whole:?}"
        );
        // An empty window, a singular centre or a bad radius leave `about` unchanged.
        let far =
            Gaussian2::new(Vector2::new(5.0, 5.0), Matrix2::new(1e-4, 0.0, 0.0, 1e-4)).unwrap();
        assert_eq!(layer.windowed(&disk, &far, 4.0).unwrap(), far);
        for k in [0.0, -1.0, f64::NAN] {
            assert_eq!(layer.windowed(&disk, &whole, k).unwrap(), whole);
        }
    }

    #[test]
    fn adaptive_keeps_a_clean_gaussian() {
        let (w, h) = (128, 80);
        // Round, elongated, tilted, small (σ ≈ 2 px): the weighted moments, deconvolved, are
        // the Gaussian's up to the grid's sampling (and the f32 heatmap).
        for (mean, cov, tol) in [
            ([64.0, 40.0], [36.0, 0.0, 36.0], 1e-5),
            ([50.3, 33.7], [120.0, 40.0, 30.0], 2e-4),
            ([70.0, 45.0], [20.0, -15.0, 25.0], 1e-5),
            ([60.5, 41.2], [4.0, 1.0, 5.0], 1e-3),
        ] {
            let (truth, data) = rendered(mean, cov, w, h);
            let mut layer = Edsnt::new(w, h);
            let whole = layer.extract(&data).unwrap();
            for s in [0.5, 1.0, 2.0, 4.0] {
                let (robust, passes) = layer.adaptive(&data, &whole, s, 20).unwrap();
                // Exact in one pass for a Gaussian: the next ones only confirm it.
                assert!(passes <= 4, "s={s}: {passes} passes");
                let robust = to_px(&robust, w, h);
                assert!(
                    rel_err(&robust, &truth) < tol,
                    "s={s}: {robust:?} vs {truth:?}"
                );
            }
        }
    }

    #[test]
    fn adaptive_discounts_a_distractor() {
        let (w, h) = (128, 80);
        let (truth, target) = rendered([40.0, 30.0], [36.0, 8.0, 25.0], w, h);
        let mut layer = Edsnt::new(w, h);
        for (at, spread) in [
            ([100.0, 60.0], 100.0),
            ([90.0, 20.0], 30.0),
            ([20.0, 70.0], 200.0),
        ] {
            let (_, blob) = rendered(at, [spread, 0.0, spread], w, h);
            // (At 40 % a distractor is a second target, not a faint blob: no longer discounted.)
            for weight in [0.1f32, 0.2, 0.3] {
                let data: Vec<f32> = target
                    .iter()
                    .zip(&blob)
                    .map(|(t, d)| (1.0 - weight) * t + weight * d)
                    .collect();
                let whole = layer.extract(&data).unwrap();
                let (robust, passes) = layer.adaptive(&data, &whole, 1.0, 20).unwrap();
                assert!(passes < 20, "converged: {passes} passes");
                let (whole, robust) = (to_px(&whole, w, h), to_px(&robust, w, h));
                assert!(rel_err(&whole, &truth) > 0.5, "{whole:?}");
                assert!(
                    rel_err(&robust, &truth) < 0.02,
                    "distractor at {at:?} weight {weight}: {robust:?} vs {truth:?}"
                );
            }
        }
    }

    #[test]
    fn adaptive_without_a_dominant_blob_keeps_the_start() {
        // Four equal point masses at (±a, ±a): the whole heatmap's Σ is a²·I and each mass lies
        // √2 σ out, so a weight of width ½ σ keeps e^{−4} of the mass, under a quarter of the
        // share s²/(1 + s²) = 0.2 a Gaussian would keep.
        let (w, h) = (16, 16);
        let mut data = vec![0.0f32; w * h];
        for (x, y) in [(3, 3), (12, 3), (3, 12), (12, 12)] {
            data[y * w + x] = 1.0;
        }
        let mut layer = Edsnt::new(w, h);
        let whole = layer.extract(&data).unwrap();
        assert_eq!(layer.adaptive(&data, &whole, 0.5, 20).unwrap().0, whole);
        // The same for a radius that is no radius, and for a heatmap without mass.
        for k in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert_eq!(layer.adaptive(&data, &whole, k, 20).unwrap().0, whole);
        }
        assert_eq!(
            layer.adaptive(&[0.0f32; 256], &whole, 2.0, 20).unwrap(),
            (whole, 0)
        );
        assert!(matches!(
            layer.adaptive(&data[..10], &whole, 2.0, 20),
            Err(EdsntError::ShapeMismatch { .. })
        ));
    }

    #[test]
    fn adaptive_leaves_a_peak_of_few_cells_alone() {
        // A blob of σ ≈ 0.8 cell on a sharper peak: its weighted moments are the peak cell's.
        let (w, h) = (64, 48);
        let (_, skirt) = rendered([30.0, 24.0], [2.5, 0.0, 1.2], w, h);
        let (_, peak) = rendered([30.0, 24.0], [0.3, 0.0, 0.3], w, h);
        let data: Vec<f32> = skirt
            .iter()
            .zip(&peak)
            .map(|(s, p)| 0.5 * s + 0.5 * p)
            .collect();
        let mut layer = Edsnt::new(w, h);
        let whole = layer.extract(&data).unwrap();
        assert_eq!(layer.adaptive(&data, &whole, 2.0, 20).unwrap().0, whole);
    }

    #[test]
    fn cell_range_keeps_the_centres_inside() {
        // Four cells: centres −¾, −¼, ¼, ¾.
        let step = 0.5;
        assert_eq!(cell_range(-0.25, 0.25, step, 4), 1..3);
        assert_eq!(cell_range(-0.2, 0.2, step, 4), 2..2);
        assert_eq!(cell_range(-5.0, 5.0, step, 4), 0..4);
        assert_eq!(cell_range(0.8, 5.0, step, 4), 4..4);
        assert!(cell_range(f64::NAN, 1.0, step, 4).is_empty());
        assert!(cell_range(0.5, -0.5, step, 4).is_empty());
    }

    #[test]
    fn adaptive_is_deterministic() {
        let (w, h) = (96, 64);
        let (_, a) = rendered([30.0, 30.0], [40.0, 10.0, 30.0], w, h);
        let (_, b) = rendered([70.0, 20.0], [150.0, 0.0, 150.0], w, h);
        let data: Vec<f32> = a.iter().zip(&b).map(|(a, b)| 0.7 * a + 0.3 * b).collect();
        let mut first = Edsnt::new(w, h);
        let whole = first.extract(&data).unwrap();
        let once = first.adaptive(&data, &whole, 2.0, 20).unwrap().0;
        // A fresh layer and a reused one give the same bits; a converged result stays put.
        assert_eq!(
            Edsnt::new(w, h).adaptive(&data, &whole, 2.0, 20).unwrap().0,
            once
        );
        assert_eq!(first.adaptive(&data, &whole, 2.0, 20).unwrap().0, once);
        let again = first.adaptive(&data, &once, 2.0, 20).unwrap().0;
        // (to within the stopping tolerance: the last pass moved it by less than that)
        assert!(rel_err(&to_px(&again, w, h), &to_px(&once, w, h)) < 10.0 * ADAPTIVE_TOLERANCE);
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
