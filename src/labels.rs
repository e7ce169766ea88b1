//! 3-D-aware Gaussian occupancy labels (paper §II) and their heatmaps.
//!
//! A label is the projection of the target's ellipsoid ([`crate::geometry::project_ellipsoid`])
//! as `N(μ, Σ)` in source-image pixels. Its heatmap is that Gaussian seen on the network grid
//! (after a [`NetTransform`]), **point-sampled at the pixel centres** and normalised to sum 1.
//! Point sampling (not integrating over each pixel) is what makes E-DSNT recover μ and Σ with
//! no Sheppard-type bias (algorithms.md §1.2).

use std::io::Write;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::geometry::{Ellipse, Gaussian2, GeometryError};
use crate::transform::NetTransform;

/// Errors making or saving label heatmaps.
#[derive(Debug, thiserror::Error)]
pub enum LabelError {
    #[error(transparent)]
    Geometry(#[from] GeometryError),
    #[error("the label Gaussian has no mass on the {width}×{height} grid (it lies far outside)")]
    ZeroMass { width: usize, height: usize },
    #[error("grid size must be positive")]
    EmptyGrid,
    #[error("the Gaussian's covariance [[{a}, {b}], [{b}, {c}]] is not positive definite")]
    NotPositiveDefinite { a: f64, b: f64, c: f64 },
    #[error("writing {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("encoding PNG {path}: {source}")]
    Png {
        path: String,
        source: png::EncodingError,
    },
}

/// One row of `LABELS.json`, in source-image pixels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelRecord {
    pub filename: String,
    /// μ (px).
    pub mean: [f64; 2],
    /// Σ (px², row-major).
    pub covariance: [[f64; 2]; 2],
    /// The 1-σ ellipse of the Gaussian.
    pub ellipse: Ellipse,
    /// Bounding box of the ellipse `[xmin, ymin, xmax, ymax]`.
    pub bbox: [f64; 4],
}

impl LabelRecord {
    pub fn new(filename: impl Into<String>, g: &Gaussian2) -> Self {
        let c = &g.covariance;
        Self {
            filename: filename.into(),
            mean: [g.mean.x, g.mean.y],
            covariance: [[c[(0, 0)], c[(0, 1)]], [c[(1, 0)], c[(1, 1)]]],
            ellipse: g.to_ellipse(),
            bbox: g.bbox(),
        }
    }

    /// The label's Gaussian (validated).
    pub fn gaussian(&self) -> Result<Gaussian2, GeometryError> {
        Gaussian2::from_arrays(self.mean, self.covariance)
    }
}

/// A row-major `width × height` heatmap.
#[derive(Debug, Clone, PartialEq)]
pub struct Heatmap {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f64>,
}

impl Heatmap {
    /// The values as f32 (the network's precision).
    pub fn to_f32(&self) -> Vec<f32> {
        self.data.iter().map(|&v| v as f32).collect()
    }

    /// Saves as `.npy`: float32, shape `(height, width)`, C order, sum 1.
    pub fn save_npy(&self, path: &Path) -> Result<(), LabelError> {
        use npyz::WriterBuilder;
        let io = |source| LabelError::Io {
            path: path.display().to_string(),
            source,
        };
        // Encoded in memory, then written whole or not at all (`atomic_file`).
        let mut file = Vec::with_capacity(128 + 4 * self.data.len());
        let mut w = npyz::WriteOptions::new()
            .default_dtype()
            .shape(&[self.height as u64, self.width as u64])
            .writer(&mut file)
            .begin_nd()
            .map_err(io)?;
        w.extend(self.data.iter().map(|&v| v as f32)).map_err(io)?;
        w.finish().map_err(io)?;
        crate::atomic_file::write(path, &file).map_err(io)
    }

    /// Saves as a 16-bit grayscale PNG scaled so that the maximum is 65535. The scale is lost
    /// in the pixels, so it is stored in a `tEXt` chunk `gaussloc:max` (the maximum of the
    /// normalised heatmap); a reader that only wants the density renormalises to sum 1.
    pub fn save_png16(&self, path: &Path) -> Result<(), LabelError> {
        let io = |source| LabelError::Io {
            path: path.display().to_string(),
            source,
        };
        let png_err = |source| LabelError::Png {
            path: path.display().to_string(),
            source,
        };
        let max = self.data.iter().copied().fold(0.0f64, f64::max);
        let scale = if max > 0.0 { 65535.0 / max } else { 0.0 };
        let mut bytes = Vec::with_capacity(self.data.len() * 2);
        for &v in &self.data {
            bytes
                .extend_from_slice(&((v * scale).round().clamp(0.0, 65535.0) as u16).to_be_bytes());
        }
        let mut file = Vec::new();
        let mut enc = png::Encoder::new(&mut file, self.width as u32, self.height as u32);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Sixteen);
        enc.add_text_chunk("gaussloc:max".into(), format!("{max:e}"))
            .map_err(png_err)?;
        let mut writer = enc.write_header().map_err(png_err)?;
        writer.write_image_data(&bytes).map_err(png_err)?;
        writer.finish().map_err(png_err)?;
        crate::atomic_file::write(path, &file).map_err(io)
    }

    /// Writes raw little-endian f32 values (for tools without an npy reader).
    pub fn write_f32_le<W: Write>(&self, mut w: W) -> std::io::Result<()> {
        for &v in &self.data {
            w.write_all(&(v as f32).to_le_bytes())?;
        }
        Ok(())
    }
}

/// `N(μ, Σ)` (network pixels) point-sampled at the pixel centres of a `width × height` grid,
/// `exp(−½ dᵀ Σ⁻¹ d)`, normalised to sum 1.
///
/// The exponent is shifted by its maximum over the grid before `exp` (as the Python renderer
/// does): the normalised result is unchanged, and a Gaussian centred far outside the grid gives
/// its (tiny, but well-defined) tail instead of underflowing to zero.
pub fn render_gaussian(g: &Gaussian2, width: usize, height: usize) -> Result<Heatmap, LabelError> {
    let mut data = Vec::new();
    render_gaussian_into(g, width, height, &mut data)?;
    Ok(Heatmap {
        width,
        height,
        data,
    })
}

/// The exponent `−½ (x − μ)ᵀ Σ⁻¹ (x − μ)` of a Gaussian, at any point of the grid.
#[derive(Debug, Clone, Copy)]
pub struct GaussianExponent {
    /// `−½ Σ⁻¹` as `ia·dx² + ib·dx·dy + ic·dy²`.
    ia: f64,
    ib: f64,
    ic: f64,
    mean: (f64, f64),
}

impl GaussianExponent {
    /// The exponent of `g` (non-finite coefficients if `Σ` is singular).
    pub fn new(g: &Gaussian2) -> Self {
        let (a, b, c) = (
            g.covariance[(0, 0)],
            g.covariance[(0, 1)],
            g.covariance[(1, 1)],
        );
        let det = a * c - b * b;
        // Σ⁻¹ = [[c, −b], [−b, a]] / det; the −½ folded in.
        Self {
            ia: -0.5 * c / det,
            ib: b / det,
            ic: -0.5 * a / det,
            mean: (g.mean.x, g.mean.y),
        }
    }

    /// The exponent at `(x, y)`.
    #[inline]
    pub fn at(&self, x: f64, y: f64) -> f64 {
        let (dx, dy) = (x - self.mean.0, y - self.mean.1);
        self.ia * dx * dx + self.ib * dx * dy + self.ic * dy * dy
    }

    /// `(a, b, c, mean)` with the exponent `a·dx² + b·dx·dy + c·dy²`, `dx = x − mean.0`,
    /// `dy = y − mean.1` (for loops that evaluate it in their own order).
    pub fn coefficients(&self) -> (f64, f64, f64, (f64, f64)) {
        (self.ia, self.ib, self.ic, self.mean)
    }
}

/// Independent recurrences per row walk (see [`render_gaussian_into`]).
const LANES: usize = 4;
/// Steps of each recurrence between direct evaluations of `exp`.
const EXP_REFRESH: usize = 32;

/// [`render_gaussian`] into a reusable buffer (row-major, `width · height` values); returns
/// `ln Z`, the log of the normaliser: the value at a pixel is
/// `exp(GaussianExponent::at(x, y) − ln Z)`.
///
/// Along a row the exponent `e` is a quadratic in `x`, so values `d` pixels apart obey
/// `v(x + d) = v(x) · r(x)` with `r(x + d) = r(x) · exp(2a·d²)` (`a` the `x²` coefficient):
/// two multiplications per pixel instead of an `exp`, which is what the truncation-aware
/// extraction and the confidence spend their time on. Each row is walked outwards from its
/// peak, where values only decrease, so an underflow to 0 is the right answer; the walk runs
/// `LANES` interleaved recurrences (`d = LANES`), independent chains of multiplications the
/// CPU overlaps, each re-evaluated directly with `exp` every `EXP_REFRESH` steps, which
/// bounds the rounding to ~`EXP_REFRESH²` ulp (≈ 1e-13 relative).
pub fn render_gaussian_into(
    g: &Gaussian2,
    width: usize,
    height: usize,
    data: &mut Vec<f64>,
) -> Result<f64, LabelError> {
    if width == 0 || height == 0 {
        return Err(LabelError::EmptyGrid);
    }
    // `Gaussian2::new` validates, but the fields are public: an indefinite covariance would
    // render a saddle (normalised, finite — and meaningless) and a singular one NaN, so refuse.
    let (a, b, c) = (
        g.covariance[(0, 0)],
        g.covariance[(0, 1)],
        g.covariance[(1, 1)],
    );
    if !(a > 0.0 && c > 0.0 && a * c - b * b > 0.0 && a.is_finite() && c.is_finite()) {
        return Err(LabelError::NotPositiveDefinite { a, b, c });
    }
    let q = GaussianExponent::new(g);
    let (ia, ib) = (q.ia, q.ib);
    let (mx, my) = q.mean;
    // The row's peak: the grid column nearest the vertex of the (concave) row parabola.
    let last_x = (width - 1) as f64;
    let row_peak = |y: f64| -> usize {
        let x = mx - ib * (y - my) / (2.0 * ia);
        // NaN (a degenerate Gaussian) casts to 0 and fails the mass check below.
        x.round().clamp(0.0, last_x) as usize
    };
    let max = (0..height)
        .map(|y| q.at(row_peak(y as f64) as f64, y as f64))
        .fold(f64::NEG_INFINITY, f64::max);
    let d = LANES as f64;
    // Growth of the ratios per step: of the LANES-pixel ratio along a lane, and of the same
    // ratio from one lane to the next (r_{l+1} = r_l · exp(2a·d)).
    let (step_ratio, lane_ratio) = ((2.0 * ia * d * d).exp(), (2.0 * ia * d).exp());
    let unit_ratio = (2.0 * ia).exp();
    // `data` is fully overwritten below: no clearing pass.
    data.resize(width * height, 0.0);
    for (y, row) in data.chunks_exact_mut(width).enumerate() {
        let yf = y as f64;
        let dy = yf - my;
        let x0 = row_peak(yf);
        // e(x + s) − e(x) for a step of s pixels, written out (a difference of exponents
        // would cancel).
        let delta = |x: f64, s: f64| ia * (2.0 * (x - mx) * s + s * s) + ib * dy * s;
        // Pixels `start + dir·i`, i < n, walking away from the peak.
        let mut walk = |start: isize, n: usize, dir: isize| {
            let pos = |i: usize| (start + dir * i as isize) as usize;
            let (unit, step) = (dir as f64, d * dir as f64);
            let mut i = 0;
            while i < n {
                let block = (n - i).min(LANES * EXP_REFRESH);
                // Three exps start a block: the first value, the unit-step ratio (for the
                // other lanes' first values) and the first lane's LANES-step ratio. Pixels
                // past the row's end (not stored) are further from the peak: no overflow.
                let x = (start + dir * i as isize) as f64;
                let (mut v, mut r) = ([0.0f64; LANES], [0.0f64; LANES]);
                v[0] = (q.at(x, yf) - max).exp();
                r[0] = delta(x, step).exp();
                let mut r1 = delta(x, unit).exp();
                for l in 1..LANES {
                    v[l] = v[l - 1] * r1;
                    r1 *= unit_ratio;
                    r[l] = r[l - 1] * lane_ratio;
                }
                let full = block / LANES;
                for j in 0..full {
                    for l in 0..LANES {
                        row[pos(i + j * LANES + l)] = v[l];
                        v[l] *= r[l];
                        r[l] *= step_ratio;
                    }
                }
                for (l, &vl) in v.iter().enumerate().take(block % LANES) {
                    row[pos(i + full * LANES + l)] = vl;
                }
                i += block;
            }
        };
        walk(x0 as isize, width - x0, 1);
        walk(x0 as isize - 1, x0, -1);
    }
    // Four partial sums: a single running sum is one serial chain of adds, as slow as the
    // rendering itself.
    let mut lanes = [0.0f64; 4];
    let chunks = data.chunks_exact(4);
    let tail: f64 = chunks.remainder().iter().sum();
    for c in chunks {
        for (l, v) in lanes.iter_mut().zip(c) {
            *l += v;
        }
    }
    let sum = (lanes[0] + lanes[1]) + (lanes[2] + lanes[3]) + tail;
    if !(sum > 0.0 && sum.is_finite()) {
        return Err(LabelError::ZeroMass { width, height });
    }
    let inv = 1.0 / sum;
    data.iter_mut().for_each(|v| *v *= inv);
    Ok(max + sum.ln())
}

/// The label heatmap of a source-pixel Gaussian on the network grid of `transform`.
pub fn render_label_heatmap(
    label: &Gaussian2,
    transform: &NetTransform,
) -> Result<Heatmap, LabelError> {
    let g = transform.gaussian_to_net(label)?;
    render_gaussian(&g, transform.net.0 as usize, transform.net.1 as usize)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::edsnt::edsnt;
    use crate::transform::{ResizeMode, normalized_gaussian_to_pixels};
    use approx::assert_relative_eq;

    #[test]
    fn rendered_gaussian_sums_to_one_and_edsnt_recovers_it() {
        let g = Gaussian2::from_arrays([40.3, 22.7], [[30.0, 8.0], [8.0, 12.0]]).unwrap();
        let h = render_gaussian(&g, 96, 64).unwrap();
        assert_relative_eq!(h.data.iter().sum::<f64>(), 1.0, epsilon = 1e-12);
        let n = edsnt(&h.data, 96, 64).unwrap();
        let back = normalized_gaussian_to_pixels(&n, 96, 64).unwrap();
        assert_relative_eq!(back.mean, g.mean, max_relative = 1e-9);
        assert_relative_eq!(back.covariance, g.covariance, max_relative = 1e-9);
    }

    /// The direct formula, one `exp` per pixel.
    fn render_direct(g: &Gaussian2, w: usize, h: usize) -> Vec<f64> {
        let inv = g.covariance.try_inverse().unwrap();
        let e: Vec<f64> = (0..w * h)
            .map(|k| {
                let d = nalgebra::Vector2::new((k % w) as f64, (k / w) as f64) - g.mean;
                -0.5 * (d.transpose() * inv * d)[0]
            })
            .collect();
        let max = e.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let v: Vec<f64> = e.iter().map(|e| (e - max).exp()).collect();
        let sum: f64 = v.iter().sum();
        v.iter().map(|v| v / sum).collect()
    }

    #[test]
    fn recurrence_equals_direct_exp() {
        // Wide, narrow, tilted, far outside, on the border; rows longer than EXP_REFRESH.
        let cases = [
            ([40.3, 22.7], [[30.0, 8.0], [8.0, 12.0]]),
            ([100.0, 50.0], [[4000.0, -2500.0], [-2500.0, 2000.0]]),
            ([3.2, 70.1], [[0.3, 0.1], [0.1, 0.2]]),
            ([-40.0, 200.0], [[90.0, 60.0], [60.0, 50.0]]),
            ([255.5, 0.0], [[800.0, 0.0], [0.0, 300.0]]),
        ];
        for (mean, cov) in cases {
            let g = Gaussian2::from_arrays(mean, cov).unwrap();
            let mut got = Vec::new();
            let ln_z = render_gaussian_into(&g, 256, 160, &mut got).unwrap();
            let want = render_direct(&g, 256, 160);
            let e = GaussianExponent::new(&g);
            let k = want
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .unwrap()
                .0;
            let at_peak = (e.at((k % 256) as f64, (k / 256) as f64) - ln_z).exp();
            assert!((at_peak / want[k] - 1.0).abs() < 1e-12, "ln Z {ln_z}");
            let peak = want.iter().copied().fold(0.0, f64::max);
            for (k, (a, b)) in got.iter().zip(&want).enumerate() {
                assert!(
                    (a - b).abs() <= 1e-11 * b + 1e-300 && (a - b).abs() <= 1e-13 * peak,
                    "{mean:?} {cov:?} pixel {k}: {a:e} vs {b:e}"
                );
            }
        }
    }

    #[test]
    fn far_away_label_keeps_its_tail() {
        // Centred far to the right: the heatmap is the tail, heaviest in the last column.
        let g = Gaussian2::from_arrays([1e3, 4.0], [[1.0, 0.0], [0.0, 1.0]]).unwrap();
        let h = render_gaussian(&g, 8, 8).unwrap();
        assert_relative_eq!(h.data.iter().sum::<f64>(), 1.0, epsilon = 1e-12);
        assert!(h.data[4 * 8 + 7] > h.data[4 * 8 + 6]);
        let nan = Gaussian2 {
            mean: nalgebra::Vector2::new(f64::NAN, 0.0),
            covariance: g.covariance,
        };
        assert!(matches!(
            render_gaussian(&nan, 8, 8),
            Err(LabelError::ZeroMass { .. })
        ));
    }

    /// A covariance set through the public fields that is not positive definite — indefinite
    /// (a saddle, which would otherwise render as a finite, normalised, meaningless heatmap),
    /// singular, negative or NaN — is a typed error, never a panic or a NaN heatmap.
    #[test]
    fn non_positive_definite_covariance_is_refused() {
        let with = |c: [[f64; 2]; 2]| Gaussian2 {
            mean: nalgebra::Vector2::new(4.0, 4.0),
            covariance: nalgebra::Matrix2::new(c[0][0], c[0][1], c[1][0], c[1][1]),
        };
        for c in [
            [[1.0, 0.0], [0.0, -1.0]],
            [[-1.0, 0.0], [0.0, 1.0]],
            [[1.0, 2.0], [2.0, 1.0]],
            [[1.0, 1.0], [1.0, 1.0]],
            [[-1.0, 0.0], [0.0, -1.0]],
            [[f64::NAN, 0.0], [0.0, 1.0]],
            [[f64::INFINITY, 0.0], [0.0, 1.0]],
        ] {
            let mut buf = Vec::new();
            assert!(
                matches!(
                    render_gaussian_into(&with(c), 8, 8, &mut buf),
                    Err(LabelError::NotPositiveDefinite { .. })
                ),
                "{c:?}"
            );
        }
        let mut buf = Vec::new();
        assert!(render_gaussian_into(&with([[2.0, 0.5], [0.5, 1.0]]), 8, 8, &mut buf).is_ok());
    }

    #[test]
    fn label_heatmap_files() {
        let dir = tempfile::tempdir().unwrap();
        let t = NetTransform::new((1920, 1200), (64, 40), ResizeMode::Letterbox).unwrap();
        let g = Gaussian2::from_arrays([900.0, 500.0], [[9000.0, 100.0], [100.0, 4000.0]]).unwrap();
        let h = render_label_heatmap(&g, &t).unwrap();
        let npy = dir.path().join("a.npy");
        h.save_npy(&npy).unwrap();
        let bytes = std::fs::read(&npy).unwrap();
        let file = npyz::NpyFile::new(&bytes[..]).unwrap();
        assert_eq!(file.shape(), &[40, 64]);
        let back: Vec<f32> = file.into_vec().unwrap();
        assert_eq!(back, h.to_f32());
        let png = dir.path().join("a.png");
        h.save_png16(&png).unwrap();
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&png).unwrap()));
        let reader = decoder.read_info().unwrap();
        let info = reader.info();
        assert_eq!(
            (info.width, info.height, info.bit_depth),
            (64, 40, png::BitDepth::Sixteen)
        );
        assert!(
            info.uncompressed_latin1_text
                .iter()
                .any(|t| t.keyword == "gaussloc:max")
        );
    }
}
