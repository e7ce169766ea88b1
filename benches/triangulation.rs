//! Triangulation timings: the closed form of Rubino et al. and closed form + LM refinement,
//! 50 views of TANGO's ellipsoid at 5–15 m with 1 px noise on the ellipse parameters; and the
//! undistortion of one ellipse through SPEED+'s lens (what the estimator adds per view of a
//! camera with distortion).

use criterion::{Criterion, black_box, criterion_group, criterion_main};
use gaussloc::camera::{Camera, Pose};
use gaussloc::geometry::{Ellipse, Ellipsoid, Gaussian2, project_ellipsoid, undistort_gaussian};
use gaussloc::triangulation::{Options, View, select_views, triangulate, triangulate_closed_form};
use nalgebra::{Matrix3, Point3, Rotation3, Vector3};

/// SplitMix64 uniforms and Box–Muller normals (deterministic scene).
struct Rng(u64);

impl Rng {
    fn u(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let (a, b) = (self.u().max(1e-300), self.u());
        (-2.0 * a.ln()).sqrt() * (2.0 * std::f64::consts::PI * b).cos()
    }
    fn unit(&mut self) -> Vector3<f64> {
        Vector3::new(self.normal(), self.normal(), self.normal()).normalize()
    }
}

fn look_at(eye: Point3<f64>, target: Point3<f64>, roll: f64) -> Pose {
    let z = (target - eye).normalize();
    let up = if z.z.abs() < 0.9 {
        Vector3::z()
    } else {
        Vector3::x()
    };
    let x = up.cross(&z).normalize();
    let y = z.cross(&x);
    let (s, c) = roll.sin_cos();
    let (x, y) = (c * x + s * y, -s * x + c * y);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_rows(&[
        x.transpose(),
        y.transpose(),
        z.transpose(),
    ]));
    Pose::new(r, -(r * eye.coords)).unwrap()
}

fn scene(n: usize, sigma: f64) -> Vec<View> {
    let truth = Ellipsoid::from_dimensions([0.80, 0.75, 0.32])
        .unwrap()
        .with_center(Point3::new(0.12, -0.07, 0.25))
        .unwrap()
        .with_orientation(Rotation3::from_euler_angles(0.4, -0.3, 1.2))
        .unwrap();
    let cam = Camera::speed();
    let mut rng = Rng(2024);
    (0..n)
        .map(|_| {
            let eye = truth.center + rng.unit() * (5.0 + 10.0 * rng.u());
            let aim = truth.center + rng.unit() * 0.3 * rng.u();
            let pose = look_at(eye, aim, 2.0 * std::f64::consts::PI * rng.u());
            let e = project_ellipsoid(&truth, &cam, &pose).unwrap().to_ellipse();
            let noisy = Ellipse {
                center: [
                    e.center[0] + sigma * rng.normal(),
                    e.center[1] + sigma * rng.normal(),
                ],
                semi_major: e.semi_major + sigma * rng.normal(),
                semi_minor: e.semi_minor + sigma * rng.normal(),
                angle: e.angle + sigma / e.semi_major * rng.normal(),
            };
            View::from_camera(noisy.to_gaussian().unwrap(), &cam, &pose)
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let views = scene(50, 1.0);
    c.bench_function("triangulation/closed_form_50_views", |b| {
        b.iter(|| triangulate_closed_form(black_box(&views)).unwrap())
    });
    let options = Options::default();
    c.bench_function("triangulation/closed_form_plus_refinement_50_views", |b| {
        b.iter(|| triangulate(black_box(&views), &options).unwrap())
    });
    // The same with the refinement as plain least squares (the default is a 3-px Cauchy loss).
    let least_squares = Options {
        robust_scale_px: 0.0,
        ..Options::default()
    };
    // What the time difference comes from (docs/PERFORMANCE.md quotes it): LM iterations.
    for (name, o) in [("Cauchy 3 px", &options), ("least squares", &least_squares)] {
        let iterations = triangulate(&views, o)
            .ok()
            .and_then(|e| e.refined)
            .map(|r| r.iterations);
        println!("refinement iterations, {name}: {iterations:?}");
    }
    c.bench_function(
        "triangulation/closed_form_plus_least_squares_refinement_50_views",
        |b| b.iter(|| triangulate(black_box(&views), &least_squares).unwrap()),
    );
    // Known dimensions: 6 parameters per step, but up to 6 starts (one per axis order).
    let known = Options {
        known_dimensions: Some([0.80, 0.75, 0.32]),
        ..Options::default()
    };
    c.bench_function(
        "triangulation/closed_form_plus_known_size_refinement_50_views",
        |b| b.iter(|| triangulate(black_box(&views), &known).unwrap()),
    );
    let many = scene(500, 1.0);
    c.bench_function("triangulation/select_50_of_500_views", |b| {
        b.iter(|| select_views(black_box(&many), 50))
    });
    // A 200 × 120 px ellipse near the lower-right corner of SPEED+'s 1920×1200 image, and the
    // 128 outline points alone through the lens (the part the region's moments add to).
    let lens = Camera::speed_plus();
    let seen =
        Gaussian2::from_arrays([1650.0, 1000.0], [[10000.0, 1500.0], [1500.0, 3600.0]]).unwrap();
    c.bench_function("triangulation/undistort_gaussian_speed_plus", |b| {
        b.iter(|| undistort_gaussian(&lens, black_box(&seen)).unwrap())
    });
    let outline = seen.to_ellipse().outline(128);
    c.bench_function("triangulation/undistort_pixel_x128_speed_plus", |b| {
        b.iter(|| {
            black_box(&outline)
                .iter()
                .map(|p| lens.undistort_pixel(p).x)
                .sum::<f64>()
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
