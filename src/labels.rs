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
        let file = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
        let mut w = npyz::WriteOptions::new()
            .default_dtype()
            .shape(&[self.height as u64, self.width as u64])
            .writer(file)
            .begin_nd()
            .map_err(io)?;
        w.extend(self.data.iter().map(|&v| v as f32)).map_err(io)?;
        w.finish().map_err(io)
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
        let file = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
        let mut enc = png::Encoder::new(file, self.width as u32, self.height as u32);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Sixteen);
        enc.add_text_chunk("gaussloc:max".into(), format!("{max:e}"))
            .map_err(png_err)?;
        let mut writer = enc.write_header().map_err(png_err)?;
        writer.write_image_data(&bytes).map_err(png_err)?;
        writer.finish().map_err(png_err)?;
        Ok(())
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
    if width == 0 || height == 0 {
        return Err(LabelError::EmptyGrid);
    }
    let (a, b, c) = (
        g.covariance[(0, 0)],
        g.covariance[(0, 1)],
        g.covariance[(1, 1)],
    );
    let det = a * c - b * b;
    // Σ⁻¹ = [[c, −b], [−b, a]] / det; the −½ folded in.
    let (ia, ib, ic) = (-0.5 * c / det, b / det, -0.5 * a / det);
    let mut data = Vec::with_capacity(width * height);
    let mut max = f64::NEG_INFINITY;
    for y in 0..height {
        let dy = y as f64 - g.mean.y;
        for x in 0..width {
            let dx = x as f64 - g.mean.x;
            let e = ia * dx * dx + ib * dx * dy + ic * dy * dy;
            max = max.max(e);
            data.push(e);
        }
    }
    let mut sum = 0.0;
    for v in &mut data {
        *v = (*v - max).exp();
        sum += *v;
    }
    if !(sum > 0.0 && sum.is_finite()) {
        return Err(LabelError::ZeroMass { width, height });
    }
    let inv = 1.0 / sum;
    data.iter_mut().for_each(|v| *v *= inv);
    Ok(Heatmap {
        width,
        height,
        data,
    })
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
