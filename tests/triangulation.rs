//! Integration tests of the ellipsoid triangulation (Rubino et al. closed form + LM refinement).

use gaussloc::camera::{Camera, Pose};
use gaussloc::geometry::{DualConic, Ellipse, Ellipsoid, Gaussian2, project_ellipsoid};
use gaussloc::triangulation::{
    ExperimentConfig, Options, TriangulationError, View, baseline_angle, nees,
    reconstruction_errors, reconstruction_experiment, refine, rotation_error, select_views,
    triangulate, triangulate_closed_form,
};
use nalgebra::{Matrix2, Matrix3, Matrix4, Matrix6, Point3, Rotation3, Vector2, Vector3, Vector6};

/// Small deterministic RNG for the test scenes (xorshift-multiply; Box–Muller normals).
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
        loop {
            let v = Vector3::new(self.normal(), self.normal(), self.normal());
            if v.norm() > 1e-6 {
                return v.normalize();
            }
        }
    }
}

/// TANGO's ellipsoid (semi-axes 0.40, 0.375, 0.16 m), off-centre and rotated.
fn tango() -> Ellipsoid {
    Ellipsoid::from_dimensions([0.80, 0.75, 0.32])
        .unwrap()
        .with_center(Point3::new(0.12, -0.07, 0.25))
        .unwrap()
        .with_orientation(Rotation3::from_euler_angles(0.4, -0.3, 1.2))
        .unwrap()
}

/// A camera at `eye` looking at `target`, rolled by `roll` about its optical axis.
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

/// `n` SPEED cameras 5–15 m from the target in random directions, aimed within ±0.3 m of it.
fn poses(rng: &mut Rng, target: &Ellipsoid, n: usize) -> Vec<Pose> {
    (0..n)
        .map(|_| {
            let eye = target.center + rng.unit() * (5.0 + 10.0 * rng.u());
            let aim = target.center + rng.unit() * 0.3 * rng.u();
            look_at(eye, aim, 2.0 * std::f64::consts::PI * rng.u())
        })
        .collect()
}

/// Gaussian noise of `sigma` px on the ellipse parameters: centre, semi-axes, and the angle by
/// `sigma / semi_major` rad (a `sigma`-px displacement of the major-axis end).
fn perturb(g: &Gaussian2, sigma: f64, rng: &mut Rng) -> Gaussian2 {
    if sigma == 0.0 {
        return *g;
    }
    let e = g.to_ellipse();
    let noisy = Ellipse {
        center: [
            e.center[0] + sigma * rng.normal(),
            e.center[1] + sigma * rng.normal(),
        ],
        semi_major: (e.semi_major + sigma * rng.normal()).max(0.5),
        semi_minor: (e.semi_minor + sigma * rng.normal()).max(0.5),
        angle: e.angle + sigma / e.semi_major * rng.normal(),
    };
    noisy.to_gaussian().unwrap()
}

fn views_of(truth: &Ellipsoid, poses: &[Pose], sigma: f64, rng: &mut Rng) -> Vec<View> {
    let cam = Camera::speed();
    poses
        .iter()
        .map(|p| {
            let g = project_ellipsoid(truth, &cam, p).unwrap();
            View::from_camera(perturb(&g, sigma, rng), &cam, p)
        })
        .collect()
}

fn scene(seed: u64, n: usize, sigma: f64) -> (Ellipsoid, Vec<View>) {
    let mut rng = Rng(seed);
    let truth = tango();
    let poses = poses(&mut rng, &truth, n);
    let views = views_of(&truth, &poses, sigma, &mut rng);
    (truth, views)
}

#[allow(dead_code)]
fn closed_only() -> Options {
    Options {
        refine: false,
        ..Options::default()
    }
}

#[test]
fn exact_recovery_closed_form_and_refined() {
    for (seed, n) in [(1, 3), (2, 4), (3, 8), (4, 20)] {
        let (truth, views) = scene(seed, n, 0.0);
        let e = triangulate_closed_form(&views).unwrap();
        let err = reconstruction_errors(&e, &truth);
        assert!(err.position_m < 1e-6, "n={n}: {err:?}");
        assert!(err.size_m < 1e-6 * 0.4, "n={n}: {err:?}");
        assert!(err.orientation_deg < 1e-4, "n={n}: {err:?}");
        assert!(((e.semi_axes - Vector3::new(0.40, 0.375, 0.16)).abs().max()) < 1e-6);
        let est = triangulate(&views, &Options::default()).unwrap();
        let r = est.refined.unwrap();
        let err = reconstruction_errors(&r.ellipsoid, &truth);
        assert!(err.position_m < 1e-6, "refined n={n}: {err:?}");
        assert!(err.orientation_deg < 1e-4, "refined n={n}: {err:?}");
        assert!(r.rms_residual_px < 1e-5, "{}", r.rms_residual_px);
        assert_eq!(r.views_used, n);
    }
}

#[test]
fn two_views_are_too_few() {
    let (_, views) = scene(5, 2, 0.0);
    assert_eq!(
        triangulate_closed_form(&views),
        Err(TriangulationError::TooFewViews { got: 2, min: 3 })
    );
    assert!(matches!(
        triangulate(&[], &Options::default()),
        Err(TriangulationError::TooFewViews { got: 0, .. })
    ));
}

/// Cameras within `half_angle_deg` of one direction, 5–15 m away.
fn cone_poses(rng: &mut Rng, target: &Ellipsoid, n: usize, half_angle_deg: f64) -> Vec<Pose> {
    let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
    let u = axis.cross(&Vector3::x()).normalize();
    let v = axis.cross(&u);
    (0..n)
        .map(|_| {
            let a = half_angle_deg.to_radians() * rng.u();
            let phi = 2.0 * std::f64::consts::PI * rng.u();
            let d = axis * a.cos() + (u * phi.cos() + v * phi.sin()) * a.sin();
            let eye = target.center + d * (5.0 + 10.0 * rng.u());
            let aim = target.center + rng.unit() * 0.3 * rng.u();
            look_at(eye, aim, 2.0 * std::f64::consts::PI * rng.u())
        })
        .collect()
}

/// A disc (a target a million times wider than thick, seen from around its normal) fits the
/// ellipses exactly, but is no ellipsoid to publish: the error says so and names the axes.
#[test]
fn a_flat_solution_is_degenerate() {
    let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
    let disc = Ellipsoid::from_dimensions([2.0, 1.2, 2e-6])
        .unwrap()
        .with_orientation(Rotation3::rotation_between(&Vector3::z(), &axis).unwrap())
        .unwrap();
    let mut rng = Rng(11);
    let poses = cone_poses(&mut rng, &disc, 8, 40.0);
    let views = views_of(&disc, &poses, 0.0, &mut rng);
    match triangulate(&views, &Options::default()) {
        Err(TriangulationError::Degenerate { semi_axes }) => {
            let (long, short) = (
                semi_axes[0].max(semi_axes[1]).max(semi_axes[2]),
                semi_axes[0].min(semi_axes[1]).min(semi_axes[2]),
            );
            assert!(long > 0.5 && short < 1e-4, "{semi_axes:?}");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn nearly_one_line_of_sight_is_a_small_baseline() {
    let mut rng = Rng(7);
    let truth = tango();
    let p = cone_poses(&mut rng, &truth, 10, 0.5);
    let views = views_of(&truth, &p, 0.0, &mut rng);
    let angle = baseline_angle(&views);
    assert!(angle < 1.5, "{angle}");
    match triangulate_closed_form(&views) {
        Err(TriangulationError::SmallBaseline { angle_deg, min_deg }) => {
            assert_eq!(angle_deg, angle);
            assert_eq!(min_deg, Options::default().min_baseline_deg);
        }
        other => panic!("{other:?}"),
    }
    // Well-spread views pass the check.
    let (_, spread) = scene(8, 10, 0.0);
    assert!(baseline_angle(&spread) > 60.0);
}

#[test]
fn one_camera_centre_is_ill_conditioned() {
    // Different orientations, same centre: every view gives the same cone, so a whole family
    // of quadrics fits (null space of dimension > 1), whatever the baseline threshold.
    let mut rng = Rng(9);
    let truth = tango();
    let eye = truth.center + Vector3::new(2.0, -6.0, 5.0);
    let cam = Camera::speed();
    let views: Vec<View> = (0..6)
        .map(|k| {
            let aim = truth.center + rng.unit() * 0.3;
            let pose = look_at(eye, aim, k as f64);
            View::from_camera(project_ellipsoid(&truth, &cam, &pose).unwrap(), &cam, &pose)
        })
        .collect();
    let options = Options {
        min_baseline_deg: 0.0,
        ..Options::default()
    };
    match triangulate(&views, &options) {
        Err(TriangulationError::IllConditioned { ratio, max }) => {
            assert!(ratio > max, "{ratio}");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn forged_hyperboloid_is_not_an_ellipsoid() {
    // Dual quadric of the one-sheet hyperboloid x²/0.16 + y²/0.14 − z²/0.0256 = 1: seen from
    // within ~60° of its axis its outline is an ellipse, so every view is valid, and the exact
    // solution of the linear system is that hyperboloid.
    let q = nalgebra::Matrix4::from_diagonal(&nalgebra::Vector4::new(0.16, 0.14, -0.0256, -1.0));
    let cam = Camera::speed();
    let dirs = [
        Vector3::new(0.0, 0.0, 1.0),
        Vector3::new(0.6, 0.0, 0.8),
        Vector3::new(0.0, 0.6, 0.8),
        Vector3::new(-0.5, -0.4, 0.77),
        Vector3::new(0.3, -0.5, -0.81),
    ];
    let views: Vec<View> = dirs
        .iter()
        .enumerate()
        .map(|(k, d)| {
            let pose = look_at(
                Point3::from(d.normalize() * 10.0),
                Point3::origin(),
                k as f64,
            );
            let p = cam.projection_matrix(&pose);
            let g = gaussloc::geometry::DualConic::project(&p, &q)
                .to_gaussian()
                .unwrap();
            View::new(g, p)
        })
        .collect();
    assert_eq!(
        triangulate(&views, &Options::default()),
        Err(TriangulationError::NotAnEllipsoid)
    );
}

#[test]
fn ellipsoid_behind_a_camera_is_rejected() {
    // Turning a camera around its centre leaves its dual conic unchanged (same cone), so the
    // data stay consistent, but the solution is then behind that camera.
    let (truth, mut views) = scene(11, 5, 0.0);
    let flip = Rotation3::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI);
    let p = views[2].projection;
    let c = views[2].camera_center().unwrap();
    let k = Camera::speed().k;
    let r_old = k.try_inverse().unwrap() * p.fixed_view::<3, 3>(0, 0);
    let r = flip * Rotation3::from_matrix_unchecked(r_old);
    let pose = Pose::new(r, -(r * c.coords)).unwrap();
    let p_new = Camera::speed().projection_matrix(&pose);
    let g = gaussloc::geometry::DualConic::project(&p_new, &truth.dual_quadric())
        .to_gaussian()
        .unwrap();
    views[2] = View::new(g, p_new);
    assert_eq!(
        triangulate(&views, &Options::default()),
        Err(TriangulationError::NotInFront { view: 2 })
    );
}

#[test]
fn non_finite_and_invalid_inputs_are_typed_errors() {
    let (truth, views) = scene(12, 4, 0.0);
    let mut bad = views.clone();
    bad[1].projection[(0, 3)] = f64::NAN;
    assert_eq!(
        triangulate_closed_form(&bad),
        Err(TriangulationError::NonFinite { view: 1 })
    );
    let mut bad = views.clone();
    bad[3].observation.mean.x = f64::INFINITY;
    assert_eq!(
        triangulate(&bad, &Options::default()),
        Err(TriangulationError::NonFinite { view: 3 })
    );
    let mut bad = views.clone();
    bad[0].observation.covariance = Matrix2::new(1.0, 2.0, 2.0, 1.0);
    assert!(matches!(
        triangulate_closed_form(&bad),
        Err(TriangulationError::InvalidView { view: 0, .. })
    ));
    let mut bad = views.clone();
    bad[2].projection.fixed_view_mut::<3, 3>(0, 0).fill(0.0);
    assert!(matches!(
        triangulate_closed_form(&bad),
        Err(TriangulationError::InvalidView { view: 2, .. })
    ));
    let nan_options = Options {
        max_null_ratio: f64::NAN,
        ..Options::default()
    };
    assert!(matches!(
        triangulate(&views, &nan_options),
        Err(TriangulationError::InvalidOptions(_))
    ));
    let mut bad_initial = truth;
    bad_initial.semi_axes.x = -1.0;
    assert!(matches!(
        refine(&views, &bad_initial, &Options::default()),
        Err(TriangulationError::InvalidInitial(_))
    ));
}

#[test]
fn refinement_converges_from_a_perturbed_start() {
    let (truth, views) = scene(14, 6, 0.0);
    let mut start = truth;
    start.center += Vector3::new(0.05, -0.04, 0.03);
    start.orientation *= Rotation3::from_euler_angles(0.1, -0.08, 0.15);
    start
        .semi_axes
        .component_mul_assign(&Vector3::new(1.2, 0.85, 1.1));
    let before = refine(
        &views,
        &start,
        &Options {
            max_iterations: 0,
            ..Options::default()
        },
    )
    .unwrap();
    assert_eq!(before.iterations, 0);
    assert!(before.rms_residual_px > 1.0);
    let r = refine(&views, &start, &Options::default()).unwrap();
    let err = reconstruction_errors(&r.ellipsoid, &truth);
    assert!(err.position_m < 1e-6 && err.size_m < 1e-6, "{err:?}");
    assert!(err.orientation_deg < 1e-4, "{err:?}");
    assert!(r.rms_residual_px < 1e-6 && r.iterations > 1);
}

#[test]
fn refinement_never_raises_the_cost() {
    // Least squares, so that the reported RMS residual is the cost it minimises.
    let ls = Options {
        robust_scale_px: 0.0,
        ..Options::default()
    };
    for seed in 0..6 {
        let (_, views) = scene(1500 + seed, 5, 2.0);
        let cf = triangulate_closed_form(&views).unwrap();
        let at_cf = refine(
            &views,
            &cf,
            &Options {
                max_iterations: 0,
                ..ls
            },
        )
        .unwrap();
        let r = refine(&views, &cf, &ls).unwrap();
        assert!(r.rms_residual_px <= at_cf.rms_residual_px);
        println!(
            "seed {seed}: rms residual closed form {:.3} px → refined {:.3} px ({} iterations)",
            at_cf.rms_residual_px, r.rms_residual_px, r.iterations
        );
    }
}

/// The refinement's Cauchy loss (`robust_scale_px`, default 3 px) discounts gross misses —
/// a network locking onto the Earth's limb — which pull the least-squares solution away.
#[test]
fn robust_loss_discounts_gross_misses() {
    let mut rng = Rng(4000);
    let truth = tango();
    let poses = poses(&mut rng, &truth, 30);
    let mut views = views_of(&truth, &poses, 0.5, &mut rng);
    // 5 of 30 views off by 40 px, their ellipses 30 % too large.
    for v in views.iter_mut().take(5) {
        v.observation.mean += Vector2::new(40.0, -25.0);
        v.observation.covariance *= 1.3 * 1.3;
    }
    let options = Options {
        min_baseline_deg: 0.0,
        ..Options::default()
    };
    let ls = triangulate(
        &views,
        &Options {
            robust_scale_px: 0.0,
            ..options
        },
    )
    .unwrap();
    let robust = triangulate(&views, &options).unwrap();
    assert_eq!(ls.closed_form, robust.closed_form);
    let cf = reconstruction_errors(&ls.closed_form, &truth);
    let ls = reconstruction_errors(&ls.refined.unwrap().ellipsoid, &truth);
    let rb = robust.refined.unwrap();
    let robust = reconstruction_errors(&rb.ellipsoid, &truth);
    println!("closed form {cf:?}\nleast squares {ls:?}\nCauchy 3 px {robust:?}");
    assert!(
        robust.position_m < 0.2 * ls.position_m,
        "{robust:?} vs {ls:?}"
    );
    assert!(robust.size_m < 0.2 * ls.size_m, "{robust:?} vs {ls:?}");
    assert!(robust.position_m < 0.005, "{robust:?}");
    // The reported RMS residual stays the plain one: the outliers' 40+ px are in it.
    assert!(
        rb.rms_residual_px > 40.0 * (5.0f64 / 30.0).sqrt(),
        "{}",
        rb.rms_residual_px
    );
}

/// A view whose residual's squared norm overflows f64 (an observation ~1e200 px off: finite,
/// so it passes validation) is discounted by the robust loss like any gross miss, instead of
/// making the whole residual non-finite; least squares cannot move from such a start.
#[test]
fn robust_refinement_survives_an_overflowing_residual() {
    let (truth, mut views) = scene(14, 6, 0.0);
    views[3].observation.mean += Vector2::new(1e200, -1e200);
    let mut start = truth;
    start.center += Vector3::new(0.05, -0.04, 0.03);
    start
        .semi_axes
        .component_mul_assign(&Vector3::new(1.2, 0.85, 1.1));
    let r = refine(&views, &start, &Options::default()).unwrap();
    let err = reconstruction_errors(&r.ellipsoid, &truth);
    assert!(err.position_m < 1e-6 && err.size_m < 1e-6, "{err:?}");
    assert!(r.iterations > 1);
    assert!(r.center_covariance.iter().all(|v| v.is_finite()));
    // The plain RMS residual is honest about the absurd view: it overflows.
    assert!(r.rms_residual_px.is_infinite());
    let ls = refine(
        &views,
        &start,
        &Options {
            robust_scale_px: 0.0,
            ..Options::default()
        },
    );
    assert!(
        ls.as_ref().map_or(true, |r| r.iterations == 0),
        "least squares moved: {ls:?}"
    );
}

#[test]
fn negative_robust_scale_is_refused() {
    let (_, views) = scene(5, 6, 0.0);
    for bad in [-1.0, f64::NAN, f64::INFINITY] {
        let r = triangulate(
            &views,
            &Options {
                robust_scale_px: bad,
                ..Options::default()
            },
        );
        assert!(
            matches!(r, Err(TriangulationError::InvalidOptions(_))),
            "{bad}: {r:?}"
        );
    }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn noise_sweep_grows_smoothly_and_refinement_does_not_hurt() {
    let sigmas = [0.1, 0.5, 1.0, 2.0];
    let seeds = 12;
    let mut rows = Vec::new();
    for &sigma in &sigmas {
        let (mut cf_pos, mut rf_pos, mut cf_size, mut rf_size, mut cf_rot, mut rf_rot) =
            (vec![], vec![], vec![], vec![], vec![], vec![]);
        for seed in 0..seeds {
            let (truth, views) = scene(1000 + seed, 8, sigma);
            let est = triangulate(&views, &Options::default()).unwrap();
            let c = reconstruction_errors(&est.closed_form, &truth);
            let refined = est.refined.unwrap();
            let r = reconstruction_errors(&refined.ellipsoid, &truth);
            assert!(refined.rms_residual_px.is_finite());
            cf_pos.push(c.position_m);
            rf_pos.push(r.position_m);
            cf_size.push(c.size_m);
            rf_size.push(r.size_m);
            cf_rot.push(c.orientation_deg);
            rf_rot.push(r.orientation_deg);
        }
        let row = [
            mean(&cf_pos),
            mean(&rf_pos),
            mean(&cf_size),
            mean(&rf_size),
            mean(&cf_rot),
            mean(&rf_rot),
        ];
        println!(
            "sigma {sigma:>4} px: position cf {:.5} m, refined {:.5} m | size cf {:.5} m, refined {:.5} m | orientation cf {:.3}°, refined {:.3}°",
            row[0], row[1], row[2], row[3], row[4], row[5]
        );
        rows.push(row);
    }
    for k in 0..sigmas.len() {
        // Refinement no worse than the closed form on average (position and size).
        assert!(rows[k][1] <= rows[k][0] * 1.02, "{:?}", rows[k]);
        assert!(rows[k][3] <= rows[k][2] * 1.02, "{:?}", rows[k]);
        if k > 0 {
            // Smooth growth: monotone, and roughly linear in sigma (ratio within 0.4×–2.5× of
            // the ratio of the noise levels).
            let noise_ratio = sigmas[k] / sigmas[k - 1];
            for col in [0, 1, 2, 3] {
                let ratio = rows[k][col] / rows[k - 1][col];
                assert!(
                    ratio > 1.0 && ratio > 0.4 * noise_ratio && ratio < 2.5 * noise_ratio,
                    "sigma {} col {col}: ratio {ratio}",
                    sigmas[k]
                );
            }
        }
    }
    // Small noise, small errors: 0.1 px → well under a centimetre.
    assert!(rows[0][0] < 0.002 && rows[0][1] < 0.002);
}

const TANGO_DIMS: [f64; 3] = [0.80, 0.75, 0.32];

fn known_size() -> Options {
    Options {
        known_dimensions: Some(TANGO_DIMS),
        ..Options::default()
    }
}

/// With the target's dimensions known, the refinement fits centre and orientation only: exact
/// ellipses give the exact ellipsoid, with exactly the known semi-axes, also from a start whose
/// two long axes are swapped (TANGO's 0.400 and 0.375 m; another of the refinement's starts).
#[test]
fn known_dimensions_recover_exactly_and_undo_an_axis_swap() {
    for (seed, n) in [(1, 3), (3, 8), (4, 20)] {
        let (truth, views) = scene(seed, n, 0.0);
        let r = triangulate(&views, &known_size()).unwrap().refined.unwrap();
        let err = reconstruction_errors(&r.ellipsoid, &truth);
        assert!(err.position_m < 1e-6, "n={n}: {err:?}");
        assert!(err.orientation_deg < 1e-4, "n={n}: {err:?}");
        assert_eq!(r.ellipsoid.semi_axes, Vector3::new(0.40, 0.375, 0.16));
        assert!(r.rms_residual_px < 1e-5, "{}", r.rms_residual_px);
    }
    let (truth, views) = scene(14, 8, 0.0);
    // The truth's frame with its first two principal axes exchanged (a proper rotation: the
    // third axis flips), 2 cm off: the long axes' lengths sit on the wrong directions.
    let swap = Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0,
    ));
    let mut start = truth;
    start.orientation = truth.orientation * swap;
    start.center += Vector3::new(0.02, -0.01, 0.015);
    let r = refine(&views, &start, &known_size()).unwrap();
    let err = reconstruction_errors(&r.ellipsoid, &truth);
    assert!(
        err.position_m < 1e-6 && err.orientation_deg < 1e-4,
        "{err:?}"
    );
    // The free refinement could rescale the axes instead; held, only another start undoes it.
    assert_eq!(r.ellipsoid.semi_axes, Vector3::new(0.40, 0.375, 0.16));
}

/// Knowing the size helps under noise: over a noise sweep the orientation error with the known
/// dimensions is below that of the 9-parameter refinement (measured: 0.64 → 0.52° at 0.5 px,
/// 2.49 → 1.70° at 2 px), the centre error about level, and the centre covariance (6 free
/// parameters) stays finite and calibrated to within a factor of a few.
#[test]
fn known_dimensions_lower_the_errors_under_noise() {
    for sigma in [0.5, 2.0] {
        let (mut free_pos, mut known_pos, mut free_rot, mut known_rot) =
            (vec![], vec![], vec![], vec![]);
        let (mut err2, mut tr) = (0.0, 0.0);
        for seed in 0..12 {
            let (truth, views) = scene(4000 + seed, 8, sigma);
            let free = triangulate(&views, &Options::default())
                .unwrap()
                .refined
                .unwrap();
            let known = triangulate(&views, &known_size()).unwrap().refined.unwrap();
            let (f, k) = (
                reconstruction_errors(&free.ellipsoid, &truth),
                reconstruction_errors(&known.ellipsoid, &truth),
            );
            assert_eq!(known.ellipsoid.semi_axes, Vector3::new(0.40, 0.375, 0.16));
            assert!(known.center_covariance.iter().all(|v| v.is_finite()));
            free_pos.push(f.position_m);
            known_pos.push(k.position_m);
            free_rot.push(f.orientation_deg);
            known_rot.push(k.orientation_deg);
            err2 += (known.ellipsoid.center - truth.center).norm_squared();
            tr += known.center_covariance.trace();
        }
        println!(
            "sigma {sigma} px: position free {:.5} m, known size {:.5} m | orientation free {:.3}°, known size {:.3}°",
            mean(&free_pos),
            mean(&known_pos),
            mean(&free_rot),
            mean(&known_rot)
        );
        // Unbiased noise on each ellipse hardly moves the centre either way; the orientation,
        // which the size's freedom lets noise trade against the axes, gains.
        assert!(mean(&known_pos) < 1.1 * mean(&free_pos), "sigma {sigma}");
        assert!(mean(&known_rot) < 0.9 * mean(&free_rot), "sigma {sigma}");
        let ratio = err2 / tr;
        assert!((0.1..10.0).contains(&ratio), "sigma {sigma}: {ratio}");
    }
}

#[test]
fn invalid_known_dimensions_are_refused() {
    let (_, views) = scene(5, 6, 0.0);
    for bad in [
        [0.8, 0.0, 0.3],
        [0.8, -0.7, 0.3],
        [f64::NAN, 0.7, 0.3],
        [0.8, f64::INFINITY, 0.3],
    ] {
        let r = triangulate(
            &views,
            &Options {
                known_dimensions: Some(bad),
                ..Options::default()
            },
        );
        assert!(
            matches!(r, Err(TriangulationError::InvalidOptions(_))),
            "{bad:?}: {r:?}"
        );
    }
    // Dimensions so large that every start reaches behind the cameras (5–15 m away): no start
    // can be projected, and the first start's error is returned, not a panic or a bogus fit.
    let r = triangulate(
        &views,
        &Options {
            known_dimensions: Some([40.0, 40.0, 40.0]),
            ..Options::default()
        },
    );
    assert!(
        matches!(r, Err(TriangulationError::NotInFront { .. })),
        "{r:?}"
    );
}

#[test]
fn centre_covariance_is_calibrated() {
    // E‖ĉ − c‖² ≈ tr Σ_c over seeds when the noise model holds (here: roughly).
    let (mut err2, mut tr) = (0.0, 0.0);
    for seed in 0..16 {
        let (truth, views) = scene(2000 + seed, 10, 1.0);
        let r = triangulate(&views, &Options::default())
            .unwrap()
            .refined
            .unwrap();
        err2 += (r.ellipsoid.center - truth.center).norm_squared();
        tr += r.center_covariance.trace();
        assert!(r.center_covariance.iter().all(|v| v.is_finite()));
        assert!(r.iterations >= 1);
        assert!(r.rms_w2_px > 0.0 && r.rms_w2_px <= r.rms_residual_px * 1.0001);
    }
    let ratio = err2 / tr;
    assert!((0.1..10.0).contains(&ratio), "{ratio}");
}

#[test]
fn orientation_covariance_is_calibrated_and_names_the_weak_rotation() {
    // E‖ω‖² ≈ tr Σ_ω over seeds (as for the centre), with and without the known dimensions;
    // and for TANGO the variance about the short axis (the two long axes, 6 % apart, trading
    // places) is the largest, as it is in the errors themselves.
    for known in [None, Some([0.80, 0.75, 0.32])] {
        let options = Options {
            known_dimensions: known,
            ..Options::default()
        };
        let (mut err2, mut tr) = (0.0, 0.0);
        let (mut short_err2, mut other_err2) = (0.0, 0.0);
        let (mut short_var, mut other_var) = (0.0, 0.0);
        for seed in 0..16 {
            let (truth, views) = scene(2000 + seed, 10, 1.0);
            let r = triangulate(&views, &options).unwrap().refined.unwrap();
            let cov = r
                .orientation_covariance
                .expect("TANGO's orientation is observable");
            assert!(cov.iter().all(|v| v.is_finite()), "{cov}");
            assert!((cov - cov.transpose()).abs().max() <= 1e-12 * cov.abs().max());
            let w = rotation_error(&r.ellipsoid, &truth);
            err2 += w.norm_squared();
            tr += cov.trace();
            let axes = truth.orientation.matrix();
            let short = axes.column(2).into_owned();
            short_err2 += w.dot(&short).powi(2);
            short_var += (short.transpose() * cov * short)[(0, 0)];
            for k in 0..2 {
                let u = axes.column(k).into_owned();
                other_err2 += w.dot(&u).powi(2) / 2.0;
                other_var += (u.transpose() * cov * u)[(0, 0)] / 2.0;
            }
        }
        let ratio = err2 / tr;
        assert!((0.1..10.0).contains(&ratio), "{known:?}: {ratio}");
        let (_, views) = scene(2000, 10, 1.0);
        let r = triangulate(&views, &options).unwrap().refined.unwrap();
        let s = r.orientation_sigma_deg().unwrap();
        assert!(s[2] > 3.0 * s[0].max(s[1]), "{s:?}");
        assert!(
            short_var > 3.0 * other_var,
            "{known:?}: {short_var} vs {other_var}"
        );
        assert!(
            short_err2 > 3.0 * other_err2,
            "{known:?}: {short_err2} vs {other_err2}"
        );
        eprintln!(
            "known {known:?}: E|w|^2 / tr = {ratio:.2}; short-axis var {short_var:.3e} (err² {short_err2:.3e}), others {other_var:.3e} ({other_err2:.3e})"
        );
    }
    // Exact ellipses: zero residuals, zero covariance.
    let (_, views) = scene(2100, 10, 0.0);
    let r = triangulate(&views, &Options::default())
        .unwrap()
        .refined
        .unwrap();
    assert!(r.orientation_covariance.unwrap().abs().max() < 1e-12);
}

/// The scene moved by the rigid map `X ↦ Q X + t` (the same images, the cameras moved along).
fn moved(views: &[View], q: &Rotation3<f64>, t: &Vector3<f64>) -> Vec<View> {
    let mut inverse = Matrix4::identity();
    inverse
        .fixed_view_mut::<3, 3>(0, 0)
        .copy_from(q.inverse().matrix());
    inverse
        .fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&-(q.inverse() * t));
    views
        .iter()
        .map(|v| View::new(v.observation, v.projection * inverse))
        .collect()
}

#[test]
fn pose_covariance_moves_with_the_frame_and_is_calibrated() {
    // The 6×6 (centre, rotation vector) covariance of `PoseWithCovariance` is in the poses'
    // frame: moving the whole scene by (Q, t) turns every block into Q · Qᵀ (a cross block left
    // in the body frame, or missing its Rᵀ, would not), and the Mahalanobis distance of the
    // actual errors averages about the dimension, 6, over seeds (8.4 and 8.2 when written:
    // slightly optimistic, as E‖ω‖² / tr Σ_ω is slightly pessimistic, above).
    let q = Rotation3::from_euler_angles(0.7, -1.1, 2.3);
    let t = Vector3::new(3.0, -40.0, 12.5);
    for known in [None, Some([0.80, 0.75, 0.32])] {
        let options = Options {
            known_dimensions: known,
            ..Options::default()
        };
        let mut mahalanobis = 0.0;
        let seeds = 24;
        for seed in 0..seeds {
            let (truth, views) = scene(3000 + seed, 10, 1.0);
            let r = triangulate(&views, &options).unwrap().refined.unwrap();
            let cov = r.pose_covariance().expect("TANGO's pose is observable");
            assert!((cov - cov.transpose()).abs().max() <= 1e-12 * cov.abs().max());
            assert_eq!(cov.fixed_view::<3, 3>(0, 0), r.center_covariance);
            assert_eq!(
                cov.fixed_view::<3, 3>(3, 3),
                r.orientation_covariance.unwrap()
            );
            let mut e = Vector6::zeros();
            e.fixed_rows_mut::<3>(0)
                .copy_from(&(r.ellipsoid.center - truth.center));
            e.fixed_rows_mut::<3>(3)
                .copy_from(&rotation_error(&r.ellipsoid, &truth));
            let inv = cov.try_inverse().unwrap();
            mahalanobis += (e.transpose() * inv * e)[(0, 0)] / seeds as f64;
            if seed < 3 {
                let there = triangulate(&moved(&views, &q, &t), &options)
                    .unwrap()
                    .refined
                    .unwrap();
                let expected = {
                    let mut b = Matrix6::zeros();
                    b.fixed_view_mut::<3, 3>(0, 0).copy_from(q.matrix());
                    b.fixed_view_mut::<3, 3>(3, 3).copy_from(q.matrix());
                    b * cov * b.transpose()
                };
                let got = there.pose_covariance().unwrap();
                assert!(
                    (got - expected).abs().max() <= 1e-3 * expected.abs().max(),
                    "{known:?} seed {seed}: {got} vs {expected}"
                );
            }
        }
        eprintln!("known {known:?}: mean Mahalanobis² {mahalanobis:.2}");
        assert!(
            (2.0..15.0).contains(&mahalanobis),
            "{known:?}: {mahalanobis}"
        );
    }
}

#[test]
fn a_sphere_has_no_orientation_covariance() {
    // A rotation of a sphere changes no projection: JᵀJ is singular in those columns, and the
    // refinement says "unknown" rather than a pseudo-inverse's zero variance.
    let sphere = Ellipsoid::from_dimensions([0.6, 0.6, 0.6])
        .unwrap()
        .with_center(Point3::new(0.1, 0.0, -0.1))
        .unwrap();
    let mut rng = Rng(77);
    let poses = poses(&mut rng, &sphere, 8);
    let views = views_of(&sphere, &poses, 0.0, &mut rng);
    for known in [None, Some([0.6, 0.6, 0.6])] {
        let options = Options {
            known_dimensions: known,
            ..Options::default()
        };
        let r = triangulate(&views, &options).unwrap().refined.unwrap();
        assert_eq!(r.orientation_covariance, None, "{known:?}");
        assert_eq!(r.center_orientation_covariance, None, "{known:?}");
        assert_eq!(r.pose_covariance(), None, "{known:?}");
        assert!(r.center_covariance.iter().all(|v| v.is_finite()));
        assert!((r.ellipsoid.center - sphere.center).norm() < 1e-6);
    }
}

#[test]
fn table_iii_control_exact_ellipses() {
    let (truth, views) = scene(3000, 60, 0.0);
    let config = ExperimentConfig {
        subsets: 8,
        size: 20,
        seed: 42,
        ..ExperimentConfig::default()
    };
    let report = reconstruction_experiment(&views, &truth, &config).unwrap();
    assert_eq!((report.succeeded, report.failed), (8, 0));
    let cf = report.closed_form.unwrap();
    assert!(cf.mean.position_m <= 1e-6, "{cf:?}");
    assert!(cf.median.position_m <= 1e-6);
    assert!(cf.mean.size_m <= 1e-6 && cf.mean.orientation_deg <= 1e-4);
    assert!(report.refined.is_none());
    // Refined on exact ellipses: errors and covariance are both rounding, so no NEES.
    let refined = ExperimentConfig {
        options: Options::default(),
        ..config
    };
    let r = reconstruction_experiment(&views, &truth, &refined).unwrap();
    assert!(r.refined.unwrap().mean.position_m <= 1e-6);
    assert_eq!(r.refined_nees, None);
    // Reproducible, and serialisable.
    let again = reconstruction_experiment(&views, &truth, &config).unwrap();
    assert_eq!(report, again);
    let json = serde_json::to_string(&report).unwrap();
    let back: gaussloc::triangulation::ExperimentReport = serde_json::from_str(&json).unwrap();
    assert_eq!(back.succeeded, report.succeeded);
    assert_eq!(back.config, report.config);
    // Partial configurations take the defaults.
    let partial: ExperimentConfig = serde_json::from_str(r#"{"subsets": 5}"#).unwrap();
    assert_eq!(partial.size, 50);
    assert!(!partial.options.refine);
    let options: Options = serde_json::from_str(r#"{"min_baseline_deg": 10.0}"#).unwrap();
    assert_eq!(options.max_iterations, Options::default().max_iterations);
}

#[test]
fn table_iii_with_noise_and_refinement() {
    let (truth, views) = scene(3100, 40, 1.0);
    let config = ExperimentConfig {
        subsets: 6,
        size: 15,
        seed: 1,
        options: Options::default(),
    };
    let report = reconstruction_experiment(&views, &truth, &config).unwrap();
    let (cf, rf) = (report.closed_form.unwrap(), report.refined.unwrap());
    println!("Table III (1 px, 6 × 15 views): closed form {cf:?}\nrefined {rf:?}");
    assert!(cf.mean.position_m < 0.01 && rf.mean.position_m < 0.01);
    assert!(matches!(
        reconstruction_experiment(&views, &truth, &ExperimentConfig { size: 2, ..config }),
        Err(TriangulationError::TooFewViews { .. })
    ));
    assert!(matches!(
        reconstruction_experiment(&views, &truth, &ExperimentConfig { size: 41, ..config }),
        Err(TriangulationError::TooFewViews { .. })
    ));
}

#[test]
fn select_views_spreads_directions() {
    let truth = tango();
    let cam = Camera::speed();
    let mut rng = Rng(77);
    // Clutter near one direction, then the six axis directions.
    let mut poses = cone_poses(&mut rng, &truth, 20, 10.0);
    let axes = [
        Vector3::x(),
        -Vector3::x(),
        Vector3::y(),
        -Vector3::y(),
        Vector3::z(),
        -Vector3::z(),
    ];
    for (k, a) in axes.iter().enumerate() {
        poses.push(look_at(truth.center + a * 8.0, truth.center, k as f64));
    }
    let views: Vec<View> = poses
        .iter()
        .map(|p| View::from_camera(project_ellipsoid(&truth, &cam, p).unwrap(), &cam, p))
        .collect();
    let mut picked = select_views(&views, 6);
    picked.sort();
    assert_eq!(picked, (20..26).collect::<Vec<_>>());
    let picked3 = select_views(&views, 3);
    assert_eq!(picked3.len(), 3);
    let sub: Vec<View> = picked3.iter().map(|&i| views[i]).collect();
    assert!(baseline_angle(&sub) > 80.0);
    assert!(select_views(&views, 0).is_empty());
    let all = select_views(&views, 100);
    assert_eq!(all.len(), views.len());
    let mut dedup = all.clone();
    dedup.sort();
    dedup.dedup();
    assert_eq!(dedup.len(), views.len());
}

#[test]
fn camera_centre_and_direction_of_a_view() {
    let (truth, views) = scene(13, 3, 0.0);
    for v in &views {
        let c = v.camera_center().unwrap();
        let d = v.viewing_direction().unwrap();
        let to_target = (truth.center - c).normalize();
        // The ray through the ellipse centre passes close to the ellipsoid centre.
        assert!(d.dot(&to_target) > 0.99);
        // From the dual conic (any scale), the same view.
        let from_conic = View::from_dual_conic(
            &DualConic(v.observation.to_dual_conic().0 * -3.0),
            v.projection,
        )
        .unwrap();
        assert!((from_conic.observation.mean - v.observation.mean).norm() < 1e-9);
        // −P is the same camera.
        let neg = View::new(v.observation, -v.projection);
        assert!((neg.viewing_direction().unwrap() - d).norm() < 1e-12);
    }
}

mod properties {
    use super::*;
    use proptest::prelude::*;

    /// Regression (found by `extreme_scales_never_panic` with more cases): at these scales the
    /// solution overflowed into an "ellipsoid" with non-finite or zero semi-axes.
    #[test]
    fn overflowing_solution_is_a_typed_error() {
        let (_, views) = scene(87, 4, 0.5);
        let (sp, sc) = (1e-80f64, 1e-15f64);
        let scaled: Vec<View> = views
            .iter()
            .map(|v| View {
                observation: Gaussian2 {
                    mean: v.observation.mean * sc.sqrt(),
                    covariance: v.observation.covariance * sc,
                },
                projection: v.projection * sp,
            })
            .collect();
        if let Ok(est) = triangulate(&scaled, &Options::default()) {
            let e = est.ellipsoid();
            assert!(
                e.semi_axes.iter().all(|x| x.is_finite() && *x > 0.0),
                "{e:?}"
            );
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 24, failure_persistence: None, ..ProptestConfig::default() })]

        /// Any ellipsoid with distinct axes, seen exactly from 4 random cameras, is recovered.
        #[test]
        fn exact_recovery_of_random_ellipsoids(
            a in 0.2f64..1.0, b_frac in 0.3f64..0.9, c_frac in 0.2f64..0.9,
            cx in -0.5f64..0.5, cy in -0.5f64..0.5, cz in -0.5f64..0.5,
            r1 in -3.0f64..3.0, r2 in -1.5f64..1.5, r3 in -3.0f64..3.0,
            seed in 0u64..10_000,
        ) {
            let axes = [2.0 * a, 2.0 * a * b_frac, 2.0 * a * b_frac * c_frac];
            let truth = Ellipsoid::from_dimensions(axes).unwrap()
                .with_center(Point3::new(cx, cy, cz)).unwrap()
                .with_orientation(Rotation3::from_euler_angles(r1, r2, r3)).unwrap();
            let mut rng = Rng(seed);
            let poses = poses(&mut rng, &truth, 4);
            let views = views_of(&truth, &poses, 0.0, &mut rng);
            let options = Options { refine: false, min_baseline_deg: 10.0, ..Options::default() };
            match triangulate(&views, &options) {
                Ok(est) => {
                    let err = reconstruction_errors(&est.closed_form, &truth);
                    prop_assert!(err.position_m < 1e-6, "{:?}", err);
                    prop_assert!(err.size_m < 1e-6, "{:?}", err);
                }
                // Four random directions can, rarely, all lie within 10° of one line.
                Err(TriangulationError::SmallBaseline { .. }) => {}
                Err(e) => prop_assert!(false, "{}", e),
            }
        }

        /// Extreme magnitudes: typed errors or valid ellipsoids, never a panic or a hang.
        #[test]
        fn extreme_scales_never_panic(exp_p in -150i32..150, exp_c in -140i32..140, seed in 0u64..1000) {
            let (_, views) = scene(seed, 4, 0.5);
            let sp = 10f64.powi(exp_p);
            let sc = 10f64.powi(exp_c);
            let scaled: Vec<View> = views.iter().map(|v| View {
                observation: Gaussian2 {
                    mean: v.observation.mean * sc.sqrt(),
                    covariance: v.observation.covariance * sc,
                },
                projection: v.projection * sp,
            }).collect();
            if let Ok(est) = triangulate(&scaled, &Options::default()) {
                prop_assert!(est.ellipsoid().semi_axes.iter().all(|x| x.is_finite() && *x > 0.0));
            }
        }

        /// Garbage in, typed error (or a valid ellipsoid) out: never a panic.
        #[test]
        fn arbitrary_views_never_panic(
            vals in proptest::collection::vec(-1e3f64..1e3, 3 * 17),
        ) {
            let views: Vec<View> = vals.chunks(17).map(|v| View {
                observation: Gaussian2 {
                    mean: Vector2::new(v[0], v[1]),
                    covariance: Matrix2::new(v[2].abs() + 1.0, v[3] * 0.01, v[3] * 0.01, v[4].abs() + 1.0),
                },
                projection: nalgebra::Matrix3x4::from_iterator(v[5..17].iter().copied()),
            }).collect();
            if let Ok(est) = triangulate(&views, &Options { min_baseline_deg: 0.0, ..Options::default() }) {
                prop_assert!(est.ellipsoid().semi_axes.iter().all(|x| x.is_finite() && *x > 0.0));
            }
        }
    }
}

#[test]
fn centre_rotation_cross_covariance_matches_monte_carlo() {
    // Six views within ~30° of one direction couple the centre and the rotation (correlations
    // up to 0.3); with small independent noise (the linear regime) the predicted correlations
    // must match those of 300 noisy reconstructions of the same scene, entry by entry. The
    // cross block put as E[ω δcᵀ] (R C_cδ, a transposition the frame-move test cannot see)
    // misses by up to 0.4 here, and so would fail.
    let truth = tango();
    let mut rng = Rng(4242);
    let poses: Vec<Pose> = (0..6)
        .map(|_| {
            let dir = (Vector3::new(1.0, 0.0, 0.0) + 0.5 * rng.unit()).normalize();
            let eye = truth.center + dir * (6.0 + 2.0 * rng.u());
            look_at(eye, truth.center, 2.0 * std::f64::consts::PI * rng.u())
        })
        .collect();
    let (mut predicted, mut sample) = (Matrix6::zeros(), Matrix6::zeros());
    let draws = 300;
    for _ in 0..draws {
        let views = views_of(&truth, &poses, 0.25, &mut rng);
        let r = triangulate(&views, &Options::default())
            .unwrap()
            .refined
            .unwrap();
        let mut e = Vector6::zeros();
        e.fixed_rows_mut::<3>(0)
            .copy_from(&(r.ellipsoid.center - truth.center));
        e.fixed_rows_mut::<3>(3)
            .copy_from(&rotation_error(&r.ellipsoid, &truth));
        predicted += r.pose_covariance().unwrap() / draws as f64;
        sample += e * e.transpose() / draws as f64;
    }
    let corr = |m: &Matrix6<f64>, i: usize, j: usize| {
        m[(i, j)] / (predicted[(i, i)] * predicted[(j, j)]).sqrt()
    };
    for k in 0..6 {
        let ratio = sample[(k, k)] / predicted[(k, k)];
        assert!((0.75..1.35).contains(&ratio), "variance {k}: {ratio}");
    }
    let (mut miss, mut transposed_miss): (f64, f64) = (0.0, 0.0);
    for i in 0..3 {
        for j in 3..6 {
            miss = miss.max((corr(&sample, i, j) - corr(&predicted, i, j)).abs());
            transposed_miss =
                transposed_miss.max((corr(&sample, i, j) - corr(&predicted, j - 3, i + 3)).abs());
        }
    }
    assert!(miss < 0.15, "cross correlations off by {miss}");
    assert!(
        transposed_miss > 0.3,
        "the scene does not tell the layouts apart ({transposed_miss})"
    );
}

/// `n` views along a 180° arc of an orbit 8 m from the target (a fly-around), with ellipse
/// errors that are an AR(1) sequence along the arc: each parameter's error is `ρ` times the
/// previous view's plus fresh noise, stationary at `sigma` px (as `perturb`'s), so that
/// neighbouring views err alike, as the network's do.
fn correlated_arc(seed: u64, n: usize, sigma: f64, rho: f64) -> (Ellipsoid, Vec<View>) {
    let mut rng = Rng(seed);
    let truth = tango();
    let cam = Camera::speed();
    let (u, v) = (
        Vector3::new(1.0, 0.2, 0.1).normalize(),
        Vector3::new(-0.1, 0.3, 1.0),
    );
    let v = (v - u * u.dot(&v)).normalize();
    let fresh = (1.0 - rho * rho).sqrt();
    let mut err = [0.0f64; 5];
    let views = (0..n)
        .map(|i| {
            let phi = std::f64::consts::PI * i as f64 / (n - 1) as f64;
            let eye = truth.center + (u * phi.cos() + v * phi.sin()) * 8.0;
            let pose = look_at(eye, truth.center, 0.3 * phi);
            for e in &mut err {
                *e = rho * *e + fresh * sigma * rng.normal();
            }
            let g = project_ellipsoid(&truth, &cam, &pose).unwrap().to_ellipse();
            let noisy = Ellipse {
                center: [g.center[0] + err[0], g.center[1] + err[1]],
                semi_major: g.semi_major + err[2],
                semi_minor: g.semi_minor + err[3],
                angle: g.angle + err[4] / g.semi_major,
            };
            View::from_camera(noisy.to_gaussian().unwrap(), &cam, &pose)
        })
        .collect();
    (truth, views)
}

/// Mean centre and orientation NEES of the refinement over `seeds` correlated arcs.
fn mean_nees(options: &Options, seeds: u64, rho: f64) -> (f64, f64) {
    let (mut c, mut o) = (0.0, 0.0);
    for seed in 0..seeds {
        let (truth, views) = correlated_arc(4000 + seed, 40, 1.0, rho);
        let r = triangulate(&views, options).unwrap().refined.unwrap();
        let n = nees(&r, &truth).expect("an invertible centre covariance");
        c += n.center / seeds as f64;
        o += n.orientation.expect("TANGO's orientation is observable") / seeds as f64;
    }
    (c, o)
}

#[test]
fn nees_tells_an_honest_covariance_from_an_over_confident_one() {
    // Independent ellipse errors: the refinement's covariance is about honest, NEES ≈ 3 for
    // centre and orientation (3.5 and 2.5 when written). Errors correlated along the arc
    // (ρ = 0.9, neighbouring views err alike, as the network's do): the same covariance,
    // which assumes independent views, is over-confident many times over (50 and 29), and
    // the NEES says so. `covariance_scale` multiplies every block, so the NEES divide by it
    // (16, a power of two: to the last bit) and the estimate does not move.
    let seeds = 24;
    let independent = mean_nees(&Options::default(), seeds, 0.0);
    let correlated = mean_nees(&Options::default(), seeds, 0.9);
    eprintln!("NEES (centre, orientation): ρ 0 {independent:.2?}, ρ 0.9 {correlated:.2?}");
    assert!((1.5..6.0).contains(&independent.0), "{independent:?}");
    assert!((1.5..6.0).contains(&independent.1), "{independent:?}");
    assert!(correlated.0 > 4.0 * independent.0, "{correlated:?}");
    assert!(correlated.1 > 4.0 * independent.1, "{correlated:?}");

    let (truth, views) = correlated_arc(4100, 40, 1.0, 0.9);
    let plain = triangulate(&views, &Options::default())
        .unwrap()
        .refined
        .unwrap();
    let scaled = triangulate(
        &views,
        &Options {
            covariance_scale: 16.0,
            ..Options::default()
        },
    )
    .unwrap()
    .refined
    .unwrap();
    assert_eq!(plain.ellipsoid, scaled.ellipsoid);
    assert_eq!(scaled.center_covariance, plain.center_covariance * 16.0);
    assert_eq!(
        scaled.pose_covariance().unwrap(),
        plain.pose_covariance().unwrap() * 16.0
    );
    let (a, b) = (
        nees(&plain, &truth).unwrap(),
        nees(&scaled, &truth).unwrap(),
    );
    assert!(
        (a.center / b.center - 16.0).abs() < 1e-9 * 16.0,
        "{a:?} {b:?}"
    );
    let (ao, bo) = (a.orientation.unwrap(), b.orientation.unwrap());
    assert!((ao / bo - 16.0).abs() < 1e-9 * 16.0, "{a:?} {b:?}");

    // No NEES without an invertible centre covariance; none for the orientation without one.
    let mut singular = plain;
    singular.orientation_covariance = None;
    assert_eq!(nees(&singular, &truth).unwrap().orientation, None);
    singular.center_covariance = Matrix3::zeros();
    assert_eq!(nees(&singular, &truth), None);

    // The Table III experiment reports them for every refined subset.
    let config = ExperimentConfig {
        subsets: 5,
        size: 20,
        seed: 2,
        options: Options::default(),
    };
    let report = reconstruction_experiment(&views, &truth, &config).unwrap();
    let summary = report.refined_nees.expect("refined subsets have a NEES");
    assert_eq!(summary.count, report.succeeded);
    assert_eq!(summary.orientation_count, report.succeeded);
    assert!(summary.mean.center > 0.0 && summary.median.orientation.unwrap() > 0.0);
    let closed = ExperimentConfig {
        options: closed_only(),
        ..config
    };
    assert_eq!(
        reconstruction_experiment(&views, &truth, &closed)
            .unwrap()
            .refined_nees,
        None
    );

    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let options = Options {
            covariance_scale: bad,
            ..Options::default()
        };
        assert!(
            matches!(
                triangulate(&views, &options),
                Err(TriangulationError::InvalidOptions(_))
            ),
            "{bad}"
        );
    }
}
