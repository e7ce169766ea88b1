//! Property tests of the foundation: the label ellipse is the exact silhouette of the
//! ellipsoid, the Gaussian ⇄ ellipse ⇄ conic round trips, E-DSNT's recovery of rendered
//! Gaussians, W2 against the eigen/sqrtm route, and the metrics' pixel counting.

use std::f64::consts::PI;

use approx::relative_eq;
use nalgebra::{Matrix2, Point2, Point3, Rotation3, SymmetricEigen, Vector2, Vector3};
use proptest::prelude::*;

use gaussloc::camera::{Camera, Pose};
use gaussloc::distances::wasserstein2_squared;
use gaussloc::edsnt::edsnt;
use gaussloc::geometry::{Ellipse, Ellipsoid, Gaussian2, project_ellipsoid};
use gaussloc::labels::render_gaussian;
use gaussloc::metrics::{ImageGrid, region_counts};
use gaussloc::transform::normalized_gaussian_to_pixels;

fn rotation() -> impl Strategy<Value = Rotation3<f64>> {
    (-PI..PI, -PI..PI, -PI..PI).prop_map(|(r, p, y)| Rotation3::from_euler_angles(r, p, y))
}

fn ellipsoid() -> impl Strategy<Value = Ellipsoid> {
    (
        (0.1..2.0f64, 0.1..2.0f64, 0.1..2.0f64),
        (-0.3..0.3f64, -0.3..0.3f64, -0.3..0.3f64),
        rotation(),
    )
        .prop_map(|((a, b, c), (x, y, z), r)| {
            Ellipsoid::from_dimensions([a, b, c])
                .unwrap()
                .with_center(Point3::new(x, y, z))
                .unwrap()
                .with_orientation(r)
                .unwrap()
        })
}

/// A camera pose looking roughly at the target from 3–40 m, any attitude about its line of sight.
fn pose() -> impl Strategy<Value = Pose> {
    (rotation(), 3.0..40.0f64, -0.15..0.15f64, -0.1..0.1f64)
        .prop_map(|(r, z, u, v)| Pose::new(r, Vector3::new(u * z, v * z, z)).unwrap())
}

fn spd() -> impl Strategy<Value = Matrix2<f64>> {
    (0.05..50.0f64, 0.05..50.0f64, -PI..PI).prop_map(|(a, b, t)| {
        let (s, c) = t.sin_cos();
        let r = Matrix2::new(c, -s, s, c);
        r * Matrix2::new(a * a, 0.0, 0.0, b * b) * r.transpose()
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// Every projected surface point has Mahalanobis distance ≤ 1 (+1e-9) from the label, and the
    /// rim (contour generator) reaches 1: the ellipse is the exact silhouette.
    #[test]
    fn label_ellipse_is_the_exact_silhouette(e in ellipsoid(), pose in pose()) {
        let cam = Camera::speed();
        let label = match project_ellipsoid(&e, &cam, &pose) {
            Ok(g) => g,
            Err(_) => return Ok(()), // straddling poses are legitimately refused
        };
        let p = cam.projection_matrix(&pose);
        let image = |x: &Point3<f64>| {
            let h = p * x.to_homogeneous();
            Point2::new(h.x / h.z, h.y / h.z)
        };
        for i in 0..24 {
            for j in 0..48 {
                let x = e.surface_point(PI * (i as f64 + 0.5) / 24.0, 2.0 * PI * j as f64 / 48.0);
                let d = label.mahalanobis_sq(&image(&x));
                prop_assert!(d <= 1.0 + 1e-9, "surface point at Mahalanobis² {d}");
            }
        }
        let rim = e.rim_points(&pose.camera_center(), 64);
        prop_assert_eq!(rim.len(), 64);
        let mut max = 0.0f64;
        for x in &rim {
            let d = label.mahalanobis_sq(&image(x));
            prop_assert!(d <= 1.0 + 1e-9, "rim point at Mahalanobis² {d}");
            max = max.max(d);
        }
        prop_assert!(max >= 1.0 - 1e-6, "rim maximum {max}");
    }

    #[test]
    fn gaussian_ellipse_conic_round_trips(mx in -1e3..1e3f64, my in -1e3..1e3f64, cov in spd()) {
        let g = Gaussian2::new(Vector2::new(mx, my), cov).unwrap();
        let e = g.to_ellipse();
        prop_assert!(e.semi_major >= e.semi_minor);
        prop_assert!(e.angle > -PI / 2.0 && e.angle <= PI / 2.0);
        let back = e.to_gaussian().unwrap();
        prop_assert!(relative_eq!(back.mean, g.mean, epsilon = 1e-12));
        prop_assert!(relative_eq!(back.covariance, g.covariance, epsilon = 1e-9 * cov.norm(), max_relative = 1e-9));
        let c = g.to_dual_conic();
        let back = c.to_gaussian().unwrap();
        prop_assert!(relative_eq!(back.mean, g.mean, epsilon = 1e-9, max_relative = 1e-12));
        let scale = (g.mean.norm_squared() + cov.norm()).max(1.0);
        prop_assert!(relative_eq!(back.covariance, g.covariance, epsilon = 1e-12 * scale));
    }

    /// E-DSNT recovers μ and Σ of a Gaussian point-sampled on the grid (untruncated: at least
    /// 8 σ from every border) to 1e-6 relative.
    #[test]
    fn edsnt_recovers_rendered_gaussian(sa in 1.0..8.0f64, sb in 1.0..8.0f64, t in -PI..PI, u in 0.0..1.0f64, v in 0.0..1.0f64) {
        let (w, h) = (160usize, 128usize);
        let (s, c) = t.sin_cos();
        let r = Matrix2::new(c, -s, s, c);
        let cov = r * Matrix2::new(sa * sa, 0.0, 0.0, sb * sb) * r.transpose();
        let m = 8.0 * sa.max(sb);
        let mean = Vector2::new(m + u * (w as f64 - 1.0 - 2.0 * m), m + v * (h as f64 - 1.0 - 2.0 * m));
        let g = Gaussian2::new(mean, cov).unwrap();
        let heat = render_gaussian(&g, w, h).unwrap();
        let got = normalized_gaussian_to_pixels(&edsnt(&heat.data, w, h).unwrap(), w as u32, h as u32).unwrap();
        prop_assert!(relative_eq!(got.mean, g.mean, max_relative = 1e-6));
        prop_assert!((got.covariance - g.covariance).norm() <= 1e-6 * g.covariance.norm(),
            "{} vs {}", got.covariance, g.covariance);
        // The same through f32 storage, as the network outputs.
        let got32 = normalized_gaussian_to_pixels(&edsnt(&heat.to_f32(), w, h).unwrap(), w as u32, h as u32).unwrap();
        prop_assert!((got32.covariance - g.covariance).norm() <= 1e-5 * g.covariance.norm());
    }

    #[test]
    fn w2_equals_sqrtm_route(m1 in prop::array::uniform2(-10.0..10.0f64), m2 in prop::array::uniform2(-10.0..10.0f64), s1 in spd(), s2 in spd()) {
        let a = Gaussian2::new(Vector2::from(m1), s1).unwrap();
        let b = Gaussian2::new(Vector2::from(m2), s2).unwrap();
        let sqrtm = |m: &Matrix2<f64>| {
            let e = SymmetricEigen::new(*m);
            e.eigenvectors * Matrix2::from_diagonal(&e.eigenvalues.map(|l| l.max(0.0).sqrt())) * e.eigenvectors.transpose()
        };
        let r2 = sqrtm(&s2);
        let expected = (a.mean - b.mean).norm_squared() + (s1 + s2 - 2.0 * sqrtm(&(r2 * s1 * r2))).trace();
        let got = wasserstein2_squared(&a, &b);
        prop_assert!((got - expected).abs() <= 1e-9 * (s1.trace() + s2.trace() + (a.mean - b.mean).norm_squared()),
            "{got} vs {expected}");
    }

    /// The row-chord pixel counts equal a per-pixel test.
    #[test]
    fn region_counts_equal_brute_force(
        c1 in prop::array::uniform2(-20.0..100.0f64), c2 in prop::array::uniform2(-20.0..100.0f64),
        a1 in 1.0..60.0f64, b1 in 1.0..60.0f64, t1 in -PI..PI, a2 in 1.0..60.0f64, b2 in 1.0..60.0f64, t2 in -PI..PI,
    ) {
        let grid = ImageGrid::new(90, 70);
        let p = Ellipse { center: c1, semi_major: a1, semi_minor: b1, angle: t1 }.to_gaussian().unwrap();
        let t = Ellipse { center: c2, semi_major: a2, semi_minor: b2, angle: t2 }.to_gaussian().unwrap();
        let c = region_counts(&p, &t, grid);
        let (mut np, mut nt, mut ni) = (0u64, 0u64, 0u64);
        for y in 0..grid.height {
            for x in 0..grid.width {
                let q = Point2::new(x as f64, y as f64);
                let (ip, it) = (p.mahalanobis_sq(&q) <= 1.0, t.mahalanobis_sq(&q) <= 1.0);
                np += ip as u64;
                nt += it as u64;
                ni += (ip && it) as u64;
            }
        }
        // Pixels exactly on a boundary may fall either way by rounding; allow a couple.
        prop_assert!(c.pred.abs_diff(np) <= 2 && c.truth.abs_diff(nt) <= 2 && c.intersection.abs_diff(ni) <= 2,
            "{c:?} vs ({np}, {nt}, {ni})");
    }
}
