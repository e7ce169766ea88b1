//! The map between source-image pixels and the network's input grid.
//!
//! A network sees the image resized to its input size, either stretched (independent x and y
//! scales) or letterboxed (one scale, content centred, the rest padded). Both are axis-aligned
//! affine maps of the *continuous* image plane, where pixel `x` covers `[x − ½, x + ½]`:
//! `x_net = s_x·(x_src + ½) + o_x − ½` (and the same for y). Gaussians map exactly:
//! `μ' = S μ + b`, `Σ' = S Σ S` with `S = diag(s_x, s_y)`.
//!
//! The letterbox content size is rounded to whole pixels (`round(s·W)`) and its offset floored,
//! so that the transform describes exactly the resize-and-pad the pre-processing performs.
//!
//! ```
//! use gaussloc::transform::{NetTransform, ResizeMode};
//! let t = NetTransform::new((1920, 1200), (512, 320), ResizeMode::Stretch).unwrap();
//! let (x, y) = t.source_to_net(959.5, 599.5);       // the image centre ...
//! assert!((x - 255.5).abs() < 1e-12 && (y - 159.5).abs() < 1e-12); // ... maps to the grid centre
//! ```

use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

use crate::geometry::{Gaussian2, GeometryError};

/// How an image is fitted into the network input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ResizeMode {
    /// Independent scales in x and y; no padding.
    Stretch,
    /// Uniform scale, content centred, padded with zeros.
    Letterbox,
}

impl std::str::FromStr for ResizeMode {
    type Err = TransformError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "stretch" | "resize" => Ok(Self::Stretch),
            "letterbox" => Ok(Self::Letterbox),
            other => Err(TransformError::UnknownMode(other.to_string())),
        }
    }
}

impl std::fmt::Display for ResizeMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Stretch => "stretch",
            Self::Letterbox => "letterbox",
        })
    }
}

/// Errors building a transform.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TransformError {
    #[error("image sizes must be positive (source {src:?}, network {net:?})")]
    EmptySize { src: (u32, u32), net: (u32, u32) },
    #[error("unknown resize mode {0:?} (expected \"stretch\" or \"letterbox\")")]
    UnknownMode(String),
    #[error("invalid size {0:?} (expected WIDTHxHEIGHT, e.g. 512x320)")]
    BadSize(String),
    #[error("size {0:?} is too large (each side at most {MAX_SIZE_SIDE} pixels)")]
    SizeTooLarge(String),
    #[error(
        "network input {}x{} is too large (each side at most {MAX_NET_SIDE} cells)",
        .0.0, .0.1
    )]
    NetTooLarge((u32, u32)),
}

/// The largest side [`parse_size`] takes: past any camera's sensor, and small enough that a
/// raster of that size (a metric's rows, a heatmap) is not an absurd allocation or loop.
pub const MAX_SIZE_SIDE: u32 = 65_536;

/// The largest network-grid side a transform is built for, as for a model's input
/// ([`crate::inference::MAX_NET_SIDE`]): a typo in `--net-size` (100000x100000) would otherwise
/// abort on the heatmap's allocation.
pub const MAX_NET_SIDE: u32 = crate::inference::MAX_NET_SIDE;

/// Parses `"512x320"` into `(512, 320)`.
pub fn parse_size(s: &str) -> Result<(u32, u32), TransformError> {
    let bad = || TransformError::BadSize(s.to_string());
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let (w, h): (u32, u32) = (
        w.trim().parse().map_err(|_| bad())?,
        h.trim().parse().map_err(|_| bad())?,
    );
    if w == 0 || h == 0 {
        return Err(bad());
    }
    if w > MAX_SIZE_SIDE || h > MAX_SIZE_SIDE {
        return Err(TransformError::SizeTooLarge(s.to_string()));
    }
    Ok((w, h))
}

/// The source-image → network-grid map (and its inverse).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NetTransform {
    /// Source image size `(width, height)`.
    pub source: (u32, u32),
    /// Network input size `(width, height)`.
    pub net: (u32, u32),
    pub mode: ResizeMode,
    /// Scales of the continuous image plane.
    pub scale: (f64, f64),
    /// Offsets of the content in the network grid (whole pixels; zero when stretched).
    pub offset: (u32, u32),
    /// Content size in the network grid (= `net` when stretched).
    pub content: (u32, u32),
}

impl NetTransform {
    pub fn new(
        source: (u32, u32),
        net: (u32, u32),
        mode: ResizeMode,
    ) -> Result<Self, TransformError> {
        if source.0 == 0 || source.1 == 0 || net.0 == 0 || net.1 == 0 {
            return Err(TransformError::EmptySize { src: source, net });
        }
        if net.0 > MAX_NET_SIDE || net.1 > MAX_NET_SIDE {
            return Err(TransformError::NetTooLarge(net));
        }
        let (content, offset) = match mode {
            ResizeMode::Stretch => (net, (0, 0)),
            ResizeMode::Letterbox => {
                let s = (net.0 as f64 / source.0 as f64).min(net.1 as f64 / source.1 as f64);
                let cw = ((s * source.0 as f64).round() as u32).clamp(1, net.0);
                let ch = ((s * source.1 as f64).round() as u32).clamp(1, net.1);
                ((cw, ch), ((net.0 - cw) / 2, (net.1 - ch) / 2))
            }
        };
        let scale = (
            content.0 as f64 / source.0 as f64,
            content.1 as f64 / source.1 as f64,
        );
        Ok(Self {
            source,
            net,
            mode,
            scale,
            offset,
            content,
        })
    }

    /// Source pixel → network pixel.
    pub fn source_to_net(&self, x: f64, y: f64) -> (f64, f64) {
        (
            self.scale.0 * (x + 0.5) + self.offset.0 as f64 - 0.5,
            self.scale.1 * (y + 0.5) + self.offset.1 as f64 - 0.5,
        )
    }

    /// Network pixel → source pixel.
    pub fn net_to_source(&self, x: f64, y: f64) -> (f64, f64) {
        (
            (x + 0.5 - self.offset.0 as f64) / self.scale.0 - 0.5,
            (y + 0.5 - self.offset.1 as f64) / self.scale.1 - 0.5,
        )
    }

    /// A source-pixel Gaussian in network pixels.
    pub fn gaussian_to_net(&self, g: &Gaussian2) -> Result<Gaussian2, GeometryError> {
        let s = Matrix2::new(self.scale.0, 0.0, 0.0, self.scale.1);
        let (bx, by) = self.source_to_net(0.0, 0.0);
        g.affine(&s, &Vector2::new(bx, by))
    }

    /// A network-pixel Gaussian in source pixels.
    pub fn gaussian_to_source(&self, g: &Gaussian2) -> Result<Gaussian2, GeometryError> {
        let s = Matrix2::new(1.0 / self.scale.0, 0.0, 0.0, 1.0 / self.scale.1);
        let (bx, by) = self.net_to_source(0.0, 0.0);
        g.affine(&s, &Vector2::new(bx, by))
    }
}

/// DSNT normalised coordinate of 0-based pixel `x` on an axis of `n` pixels:
/// `(2x + 1)/n − 1`, i.e. `X_j = (2j − (n+1))/n` for 1-based `j` (dsntnn's `normalized_linspace`).
pub fn pixel_to_normalized(x: f64, n: u32) -> f64 {
    (2.0 * x + 1.0) / n as f64 - 1.0
}

/// Inverse of [`pixel_to_normalized`]: `((X + 1)·n − 1)/2`.
pub fn normalized_to_pixel(x: f64, n: u32) -> f64 {
    ((x + 1.0) * n as f64 - 1.0) / 2.0
}

/// A Gaussian in DSNT normalised coordinates of a `w × h` grid, in that grid's pixels:
/// `μ_px = ((μ + 1)·size − 1)/2`, `Σ_px = D Σ D` with `D = diag(w/2, h/2)`.
pub fn normalized_gaussian_to_pixels(
    g: &Gaussian2,
    w: u32,
    h: u32,
) -> Result<Gaussian2, GeometryError> {
    let d = Matrix2::new(w as f64 / 2.0, 0.0, 0.0, h as f64 / 2.0);
    g.affine(
        &d,
        &Vector2::new((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0),
    )
}

/// Inverse of [`normalized_gaussian_to_pixels`].
pub fn pixel_gaussian_to_normalized(
    g: &Gaussian2,
    w: u32,
    h: u32,
) -> Result<Gaussian2, GeometryError> {
    let d = Matrix2::new(2.0 / w as f64, 0.0, 0.0, 2.0 / h as f64);
    g.affine(
        &d,
        &Vector2::new(1.0 / w as f64 - 1.0, 1.0 / h as f64 - 1.0),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn letterbox_geometry() {
        let t = NetTransform::new((1920, 1080), (512, 320), ResizeMode::Letterbox).unwrap();
        assert_eq!(t.content, (512, 288));
        assert_eq!(t.offset, (0, 16));
        let (x, y) = t.source_to_net(-0.5, -0.5);
        assert_relative_eq!(x, -0.5);
        assert_relative_eq!(y, 15.5);
        let (bx, by) = t.net_to_source(
            t.source_to_net(123.4, 567.8).0,
            t.source_to_net(123.4, 567.8).1,
        );
        assert_relative_eq!(bx, 123.4, epsilon = 1e-9);
        assert_relative_eq!(by, 567.8, epsilon = 1e-9);
    }

    #[test]
    fn gaussian_round_trip() {
        let g = Gaussian2::from_arrays([800.0, 300.0], [[900.0, 120.0], [120.0, 400.0]]).unwrap();
        for mode in [ResizeMode::Stretch, ResizeMode::Letterbox] {
            let t = NetTransform::new((1920, 1200), (256, 256), mode).unwrap();
            let back = t
                .gaussian_to_source(&t.gaussian_to_net(&g).unwrap())
                .unwrap();
            assert_relative_eq!(back.mean, g.mean, epsilon = 1e-9);
            assert_relative_eq!(back.covariance, g.covariance, epsilon = 1e-9);
        }
    }

    #[test]
    fn normalized_conventions_match_dsntnn() {
        // normalized_linspace(4) = [-0.75, -0.25, 0.25, 0.75]
        let xs: Vec<f64> = (0..4).map(|x| pixel_to_normalized(x as f64, 4)).collect();
        assert_eq!(xs, vec![-0.75, -0.25, 0.25, 0.75]);
        assert_relative_eq!(normalized_to_pixel(0.25, 4), 2.0);
        let g = Gaussian2::from_arrays([10.0, 20.0], [[4.0, 1.0], [1.0, 9.0]]).unwrap();
        let n = pixel_gaussian_to_normalized(&g, 64, 48).unwrap();
        let back = normalized_gaussian_to_pixels(&n, 64, 48).unwrap();
        assert_relative_eq!(back.mean, g.mean, epsilon = 1e-12);
        assert_relative_eq!(back.covariance, g.covariance, epsilon = 1e-12);
    }

    #[test]
    fn parse_sizes() {
        assert_eq!(parse_size("512x320").unwrap(), (512, 320));
        assert!(parse_size("512").is_err());
        assert!(parse_size("0x3").is_err());
        assert_eq!(parse_size("65536x1").unwrap(), (65536, 1));
        assert!(matches!(
            parse_size("65537x1"),
            Err(TransformError::SizeTooLarge(_))
        ));
        // A network grid past MAX_NET_SIDE is refused before anything is allocated for it.
        assert!(NetTransform::new((480, 300), (16384, 16), ResizeMode::Stretch).is_ok());
        assert!(NetTransform::new((480, 300), (16385, 16), ResizeMode::Stretch).is_err());
        assert_eq!(
            NetTransform::new((480, 300), (100_000, 100_000), ResizeMode::Letterbox),
            Err(TransformError::NetTooLarge((100_000, 100_000)))
        );
        assert!("bogus".parse::<ResizeMode>().is_err());
    }
}
