//! The paper's localisation metrics (§IV): IoU, Overlap, Dice, RVD over the pixels inside the
//! predicted and true ellipses, and the Modified Hausdorff Distance between their boundaries.
//!
//! **Regions.** `P` and `G` are the sets of source-image pixels (centres at integer
//! coordinates, `0 ≤ x < W`, `0 ≤ y < H`) whose centre lies inside the ellipse
//! (`(p − μ)ᵀ Σ⁻¹ (p − μ) ≤ 1`). They are counted row by row from each ellipse's exact chord,
//! so the cost is O(H), not O(W·H). Parts of an ellipse outside the image do not count: a
//! target partly out of frame is scored on what the image shows.
//!
//! **Boundaries.** MHD (Dubuisson & Jain) uses each whole ellipse (not clipped to the image),
//! discretised at equal parameter steps with at most [`MHD_SPACING_PX`] between neighbours
//! (`N = ⌈2π a / spacing⌉` points for semi-major `a`), and exact nearest neighbours (k-d tree).
//!
//! ```
//! use gaussloc::geometry::Ellipse;
//! use gaussloc::metrics::{ImageGrid, evaluate_pair};
//! let grid = ImageGrid::new(200, 200);
//! let e = Ellipse { center: [100.0, 100.0], semi_major: 50.0, semi_minor: 30.0, angle: 0.3 };
//! let m = evaluate_pair(&e, &e, grid).unwrap();
//! assert_eq!((m.iou, m.rvd, m.mhd), (1.0, 0.0, 0.0));
//! ```

use std::f64::consts::PI;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use serde::{Deserialize, Serialize};

use crate::geometry::{Ellipse, Gaussian2, GeometryError};

/// Largest distance between neighbouring boundary points in [`mhd`], in pixels.
pub const MHD_SPACING_PX: f64 = 1.0;

/// Most points per boundary: the spacing bound holds up to a semi-major axis of ≈ 167 000 px;
/// beyond (a prediction gone wild) the boundary is sampled more coarsely rather than
/// allocating without bound.
pub const MAX_BOUNDARY_POINTS: usize = 1 << 20;

/// Errors computing metrics.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricError {
    #[error(transparent)]
    Geometry(#[from] GeometryError),
    #[error("the true ellipse covers no pixel of the {0}×{1} image")]
    EmptyTruth(u32, u32),
    #[error("an image of {0}×{1} px is too large to score (each side at most {MAX_GRID_SIDE} px)")]
    GridTooLarge(u32, u32),
}

/// The largest image side a pair is scored on: the regions are counted row by row, so an image
/// size from a corrupt message (2³² − 1 rows) would take minutes a pair.
pub const MAX_GRID_SIDE: u32 = crate::transform::MAX_SIZE_SIDE;

/// The source-image pixel grid the regions are counted on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ImageGrid {
    pub width: u32,
    pub height: u32,
}

impl ImageGrid {
    pub fn new(width: u32, height: u32) -> Self {
        Self { width, height }
    }
}

/// The metrics of one predicted/true pair.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PairMetrics {
    /// `|P∩G| / |P∪G|`.
    pub iou: f64,
    /// `|P∩G| / min(|P|, |G|)`.
    pub overlap: f64,
    /// `2|P∩G| / (|P| + |G|)`.
    pub dice: f64,
    /// `| |P| − |G| | / |G|`.
    pub rvd: f64,
    /// Modified Hausdorff distance between the boundaries (px).
    pub mhd: f64,
}

/// Pixel counts of the two regions and of their intersection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RegionCounts {
    pub pred: u64,
    pub truth: u64,
    pub intersection: u64,
}

/// The inclusive integer x-range of row `y` inside the ellipse, clipped to `[0, width)`.
fn row_span(inv: &(f64, f64, f64), mean: (f64, f64), y: f64, width: u32) -> Option<(i64, i64)> {
    // Inside: p·dx² + 2q·dx·dy + r·dy² ≤ 1 with (p, q, r) the entries of Σ⁻¹.
    let (p, q, r) = *inv;
    let dy = y - mean.1;
    let disc = (q * dy) * (q * dy) - p * (r * dy * dy - 1.0);
    if disc < 0.0 {
        return None;
    }
    let root = disc.sqrt();
    // A needle ellipse can have an infinite entry of Σ⁻¹; the bounds would then be NaN, which
    // `max` and `min` below turn into the whole row.
    if !(p.is_finite() && q.is_finite() && r.is_finite() && root.is_finite()) {
        return None;
    }
    let lo = (mean.0 + (-q * dy - root) / p).ceil().max(0.0);
    let hi = (mean.0 + (-q * dy + root) / p)
        .floor()
        .min(width as f64 - 1.0);
    (lo <= hi).then_some((lo as i64, hi as i64))
}

fn inverse_entries(g: &Gaussian2) -> (f64, f64, f64) {
    let (a, b, c) = (
        g.covariance[(0, 0)],
        g.covariance[(0, 1)],
        g.covariance[(1, 1)],
    );
    let det = a * c - b * b;
    (c / det, -b / det, a / det)
}

/// Counts `|P|`, `|G|` and `|P∩G|` on `grid`.
pub fn region_counts(pred: &Gaussian2, truth: &Gaussian2, grid: ImageGrid) -> RegionCounts {
    let (ip, it) = (inverse_entries(pred), inverse_entries(truth));
    let (mp, mt) = ((pred.mean.x, pred.mean.y), (truth.mean.x, truth.mean.y));
    let rows = |g: &Gaussian2| {
        let h = g.covariance[(1, 1)].sqrt();
        let lo = (g.mean.y - h).ceil().max(0.0);
        let hi = (g.mean.y + h).floor().min(grid.height as f64 - 1.0);
        (lo, hi)
    };
    let (pl, ph) = rows(pred);
    let (tl, th) = rows(truth);
    let mut counts = RegionCounts {
        pred: 0,
        truth: 0,
        intersection: 0,
    };
    if grid.width == 0 || grid.height == 0 {
        return counts;
    }
    let (lo, hi) = (pl.min(tl), ph.max(th));
    // Also false for NaN bounds.
    if lo.partial_cmp(&hi).is_none_or(|o| o.is_gt()) {
        return counts;
    }
    for y in lo as i64..=hi as i64 {
        let yf = y as f64;
        let sp = row_span(&ip, mp, yf, grid.width);
        let st = row_span(&it, mt, yf, grid.width);
        if let Some((a, b)) = sp {
            counts.pred += (b - a + 1) as u64;
        }
        if let Some((a, b)) = st {
            counts.truth += (b - a + 1) as u64;
        }
        if let (Some((a0, a1)), Some((b0, b1))) = (sp, st) {
            let (l, r) = (a0.max(b0), a1.min(b1));
            if l <= r {
                counts.intersection += (r - l + 1) as u64;
            }
        }
    }
    counts
}

/// Points on the ellipse at equal parameter steps, at most `spacing` apart.
pub fn boundary_points(e: &Ellipse, spacing: f64) -> Vec<[f64; 2]> {
    let wanted = (2.0 * PI * e.semi_major.max(e.semi_minor) / spacing).ceil();
    // `as usize` saturates (NaN → 0), so the clamp bounds every case.
    let n = (wanted as usize).clamp(8, MAX_BOUNDARY_POINTS);
    (0..n)
        .map(|k| {
            let p = e.point_at(2.0 * PI * k as f64 / n as f64);
            [p.x, p.y]
        })
        .collect()
}

/// Mean distance from each point of `from` to its nearest point of `to` (`mhd(∂P, ∂G)`).
fn directed_mean_distance(from: &[[f64; 2]], to: &[[f64; 2]]) -> f64 {
    // The immutable tree is built balanced from the whole slice (the mutable one, fed points
    // in boundary order, degenerates into a deep, stack-hungry tree on large boundaries).
    let tree: ImmutableKdTree<f64, 2> = ImmutableKdTree::new_from_slice(to);
    let sum: f64 = from
        .iter()
        .map(|p| tree.nearest_one::<SquaredEuclidean>(p).distance.sqrt())
        .sum();
    sum / from.len() as f64
}

/// Modified Hausdorff distance `max(mhd(∂P, ∂G), mhd(∂G, ∂P))` between the discretised
/// boundaries of two ellipses (px).
pub fn mhd(pred: &Ellipse, truth: &Ellipse) -> f64 {
    let p = boundary_points(pred, MHD_SPACING_PX);
    let g = boundary_points(truth, MHD_SPACING_PX);
    directed_mean_distance(&p, &g).max(directed_mean_distance(&g, &p))
}

/// All five metrics of a predicted ellipse against the truth on `grid`.
pub fn evaluate_pair(
    pred: &Ellipse,
    truth: &Ellipse,
    grid: ImageGrid,
) -> Result<PairMetrics, MetricError> {
    if grid.width > MAX_GRID_SIDE || grid.height > MAX_GRID_SIDE {
        return Err(MetricError::GridTooLarge(grid.width, grid.height));
    }
    let (gp, gt) = (pred.to_gaussian()?, truth.to_gaussian()?);
    let c = region_counts(&gp, &gt, grid);
    if c.truth == 0 {
        return Err(MetricError::EmptyTruth(grid.width, grid.height));
    }
    let (p, t, i) = (c.pred as f64, c.truth as f64, c.intersection as f64);
    Ok(PairMetrics {
        iou: i / (p + t - i),
        overlap: i / p.min(t).max(1.0),
        dice: 2.0 * i / (p + t),
        rvd: (p - t).abs() / t,
        mhd: mhd(pred, truth),
    })
}

/// Mean and (population, ddof = 0, as numpy's default) standard deviation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub mean: f64,
    pub std: f64,
    pub count: usize,
}

impl Summary {
    /// Summary of `values` (NaN mean and std for an empty set).
    pub fn of(values: &[f64]) -> Self {
        let n = values.len();
        if n == 0 {
            return Self {
                mean: f64::NAN,
                std: f64::NAN,
                count: 0,
            };
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let var = values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n as f64;
        Self {
            mean,
            std: var.sqrt(),
            count: n,
        }
    }
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let prec = f.precision().unwrap_or(2);
        write!(f, "{:.prec$}±{:.prec$}", self.mean, self.std)
    }
}

/// Mean ± std of each metric over a set of pairs: one row of the paper's Tables I–II.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MetricsSummary {
    pub iou: Summary,
    pub overlap: Summary,
    pub dice: Summary,
    pub rvd: Summary,
    pub mhd: Summary,
}

impl MetricsSummary {
    pub fn of(pairs: &[PairMetrics]) -> Self {
        let col =
            |f: fn(&PairMetrics) -> f64| Summary::of(&pairs.iter().map(f).collect::<Vec<_>>());
        Self {
            iou: col(|m| m.iou),
            overlap: col(|m| m.overlap),
            dice: col(|m| m.dice),
            rvd: col(|m| m.rvd),
            mhd: col(|m| m.mhd),
        }
    }

    /// The header of the paper's table, as Markdown.
    pub fn markdown_header() -> &'static str {
        "| | n | IoU (↑) | Overlap (↑) | Dice (↑) | RVD (↓) | MHD px (↓) |\n|---|---|---|---|---|---|---|"
    }

    /// One Markdown row, named `name`.
    pub fn markdown_row(&self, name: &str) -> String {
        format!(
            "| {name} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} |",
            self.iou.count, self.iou, self.overlap, self.dice, self.rvd, self.mhd
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::Point2;

    fn brute_counts(pred: &Gaussian2, truth: &Gaussian2, grid: ImageGrid) -> RegionCounts {
        let mut c = RegionCounts {
            pred: 0,
            truth: 0,
            intersection: 0,
        };
        for y in 0..grid.height {
            for x in 0..grid.width {
                let p = Point2::new(x as f64, y as f64);
                let (a, b) = (
                    pred.mahalanobis_sq(&p) <= 1.0,
                    truth.mahalanobis_sq(&p) <= 1.0,
                );
                c.pred += a as u64;
                c.truth += b as u64;
                c.intersection += (a && b) as u64;
            }
        }
        c
    }

    #[test]
    fn a_needle_ellipse_is_not_counted_as_whole_rows() {
        // Semi-axes ~3e-159 and 1e5 px: Σ⁻¹ has an infinite entry, and the chord's bounds
        // were NaN, which clipping turned into every pixel of every row.
        let needle = Gaussian2 {
            mean: nalgebra::Vector2::new(960.0, 600.0),
            covariance: nalgebra::Matrix2::new(1e-318, 0.0, 0.0, 1e10),
        };
        let grid = ImageGrid::new(1920, 1200);
        let c = region_counts(&needle, &needle, grid);
        assert!(c.pred <= 1200, "{c:?}");
    }

    #[test]
    fn row_counting_equals_brute_force() {
        let grid = ImageGrid::new(120, 90);
        let cases = [
            (
                [60.3, 40.1],
                30.2,
                12.7,
                0.4,
                [70.9, 45.5],
                25.0,
                20.0,
                -1.1,
            ),
            ([5.0, 5.0], 40.0, 10.0, 1.2, [110.0, 80.0], 35.0, 30.0, 0.0),
            ([-10.0, 45.0], 30.0, 20.0, 0.0, [0.0, 45.0], 31.0, 19.0, 0.2),
        ];
        for (c1, a1, b1, t1, c2, a2, b2, t2) in cases {
            let p = Ellipse {
                center: c1,
                semi_major: a1,
                semi_minor: b1,
                angle: t1,
            }
            .to_gaussian()
            .unwrap();
            let t = Ellipse {
                center: c2,
                semi_major: a2,
                semi_minor: b2,
                angle: t2,
            }
            .to_gaussian()
            .unwrap();
            assert_eq!(region_counts(&p, &t, grid), brute_counts(&p, &t, grid));
        }
    }

    #[test]
    fn known_answers() {
        let grid = ImageGrid::new(1000, 1000);
        let circle = |r: f64, cx: f64| Ellipse {
            center: [cx, 500.0],
            semi_major: r,
            semi_minor: r,
            angle: 0.0,
        };
        // Identical.
        let m = evaluate_pair(&circle(100.0, 500.0), &circle(100.0, 500.0), grid).unwrap();
        assert_eq!(
            (m.iou, m.overlap, m.dice, m.rvd, m.mhd),
            (1.0, 1.0, 1.0, 0.0, 0.0)
        );
        // Disjoint.
        let m = evaluate_pair(&circle(50.0, 200.0), &circle(50.0, 800.0), grid).unwrap();
        assert_eq!((m.iou, m.overlap, m.dice), (0.0, 0.0, 0.0));
        // Concentric circles: IoU → (r1/r2)², MHD = |r1 − r2|, Overlap = 1.
        let m = evaluate_pair(&circle(200.0, 500.0), &circle(300.0, 500.0), grid).unwrap();
        assert_relative_eq!(m.iou, (200.0f64 / 300.0).powi(2), max_relative = 5e-3);
        assert_eq!(m.overlap, 1.0);
        assert_relative_eq!(m.rvd, 1.0 - (200.0f64 / 300.0).powi(2), max_relative = 1e-2);
        assert_relative_eq!(m.mhd, 100.0, epsilon = 0.05);
    }

    #[test]
    fn truth_outside_image_is_an_error() {
        let grid = ImageGrid::new(100, 100);
        let e = Ellipse {
            center: [-500.0, -500.0],
            semi_major: 10.0,
            semi_minor: 5.0,
            angle: 0.0,
        };
        assert_eq!(
            evaluate_pair(&e, &e, grid),
            Err(MetricError::EmptyTruth(100, 100))
        );
    }

    /// An image size past [`MAX_GRID_SIDE`] (from a corrupt message) is refused, not counted
    /// row by row for minutes; the largest accepted one is scored.
    #[test]
    fn an_absurd_image_size_is_refused() {
        let e = Ellipse {
            center: [50.0, 50.0],
            semi_major: 1e12,
            semi_minor: 1e12,
            angle: 0.0,
        };
        assert_eq!(
            evaluate_pair(&e, &e, ImageGrid::new(u32::MAX, u32::MAX)),
            Err(MetricError::GridTooLarge(u32::MAX, u32::MAX))
        );
        let m = evaluate_pair(&e, &e, ImageGrid::new(MAX_GRID_SIDE, 10)).unwrap();
        assert_eq!(m.iou, 1.0);
    }

    #[test]
    fn boundary_spacing_is_at_most_one_pixel() {
        let e = Ellipse {
            center: [0.0, 0.0],
            semi_major: 321.0,
            semi_minor: 12.0,
            angle: 0.7,
        };
        let pts = boundary_points(&e, MHD_SPACING_PX);
        for w in pts.windows(2) {
            assert!(((w[0][0] - w[1][0]).powi(2) + (w[0][1] - w[1][1]).powi(2)).sqrt() <= 1.0);
        }
    }

    #[test]
    fn absurd_ellipses_do_not_allocate_without_bound() {
        let huge = Ellipse {
            center: [0.0, 0.0],
            semi_major: 1e12,
            semi_minor: 1e11,
            angle: 0.0,
        };
        assert_eq!(
            boundary_points(&huge, MHD_SPACING_PX).len(),
            MAX_BOUNDARY_POINTS
        );
        let nan = Ellipse {
            center: [0.0, 0.0],
            semi_major: f64::NAN,
            semi_minor: 1.0,
            angle: 0.0,
        };
        assert_eq!(boundary_points(&nan, MHD_SPACING_PX).len(), 8);
        let grid = ImageGrid::new(100, 100);
        let truth = Ellipse {
            center: [50.0, 50.0],
            semi_major: 20.0,
            semi_minor: 10.0,
            angle: 0.0,
        };
        let m = evaluate_pair(&huge, &truth, grid).unwrap();
        // The huge ellipse covers the whole grid: IoU = |G| / 100² ≈ 0.06.
        assert!(m.iou < 0.1 && m.mhd.is_finite());
    }

    #[test]
    fn summary_is_population_std() {
        let s = Summary::of(&[1.0, 2.0, 3.0, 4.0]);
        assert_relative_eq!(s.mean, 2.5);
        assert_relative_eq!(s.std, 1.25f64.sqrt());
        assert_eq!(format!("{s}"), "2.50±1.12");
        assert!(Summary::of(&[]).mean.is_nan());
    }
}
