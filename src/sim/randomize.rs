//! Domain randomisation from seeded, portable RNGs (ChaCha8): lighting, Earth background,
//! sensor, and target poses for data sets.

use std::f64::consts::PI;

use nalgebra::{Point2, Point3, Rotation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::SimError;
use super::render::{Earth, Lighting, Sensor};
use super::scene::{Materials, Target};
use crate::camera::{Camera, Pose};

/// The RNG of item `index` of stream `purpose` under `seed`: independent streams, so that frame
/// k's randomness does not depend on how many frames were drawn before it.
pub fn rng_for(seed: u64, purpose: u64, index: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ purpose.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    rng.set_stream(index);
    rng
}

pub fn uniform<R: Rng + ?Sized>(rng: &mut R, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

/// A standard normal deviate (Box–Muller).
pub fn normal<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
}

/// A uniformly distributed unit vector.
pub fn unit_vector<R: Rng + ?Sized>(rng: &mut R) -> Vector3<f64> {
    let z = uniform(rng, -1.0, 1.0);
    let phi = uniform(rng, 0.0, 2.0 * PI);
    let r = (1.0 - z * z).max(0.0).sqrt();
    Vector3::new(r * phi.cos(), r * phi.sin(), z)
}

/// A rotation uniform on SO(3) (Shoemake).
pub fn uniform_rotation<R: Rng + ?Sized>(rng: &mut R) -> Rotation3<f64> {
    let (u1, u2, u3): (f64, f64, f64) = (rng.random(), rng.random(), rng.random());
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    let q = nalgebra::Quaternion::new(
        b * (2.0 * PI * u3).cos(),
        a * (2.0 * PI * u2).sin(),
        a * (2.0 * PI * u2).cos(),
        b * (2.0 * PI * u3).sin(),
    );
    UnitQuaternion::from_quaternion(q).to_rotation_matrix()
}

/// Sun direction (biased towards the camera's side, so most frames are front-lit), intensity
/// and ambient. `view_axis` is the camera's viewing direction in the frame the sun is
/// expressed in.
pub fn random_lighting<R: Rng + ?Sized>(rng: &mut R, view_axis: &Vector3<f64>) -> Lighting {
    let u = unit_vector(rng);
    let dir = (u - view_axis.normalize() * 0.6)
        .try_normalize(1e-9)
        .unwrap_or(-*view_axis);
    Lighting {
        sun_direction: dir,
        sun_intensity: uniform(rng, 0.7, 1.5),
        ambient: uniform(rng, 0.005, 0.04),
    }
}

/// Sensor randomisation: exposure, gamma, small blur, shot + read noise.
pub fn random_sensor<R: Rng + ?Sized>(rng: &mut R) -> Sensor {
    let blur = if rng.random::<f64>() < 0.3 {
        0.0
    } else {
        uniform(rng, 0.3, 0.9)
    };
    Sensor {
        exposure: uniform(rng, 0.6, 1.6),
        gamma: uniform(rng, 1.0, 1.8),
        blur_sigma: blur,
        shot_noise: uniform(rng, 0.0, 0.003),
        read_noise: uniform(rng, 0.002, 0.01),
    }
}

/// Auto-exposure: sets `sensor.exposure` so that a sunlit, face-on patch of the body's foil
/// reaches `level` (linear, full scale 1), within [0.5, 4].
pub fn auto_expose(sensor: &mut Sensor, materials: &Materials, lighting: &Lighting, level: f64) {
    let a = materials.body.albedo;
    let lum = 0.2126 * a[0] + 0.7152 * a[1] + 0.0722 * a[2];
    let lit = (lum * lighting.sun_intensity).max(1e-6);
    sensor.exposure = (level / lit).clamp(0.5, 4.0);
}

/// Earth parameters with the nadir direction and altitude given (frame of `nadir`).
pub fn random_earth_params<R: Rng + ?Sized>(rng: &mut R) -> (Rotation3<f64>, u64, f64, f64) {
    (
        uniform_rotation(rng),
        rng.random(),
        uniform(rng, 0.2, 0.7),
        uniform(rng, 0.2, 0.8),
    )
}

/// An Earth in the camera frame whose limb crosses or fills the field of view: nadir at 25–85°
/// from the optical axis, altitude 400–800 km.
pub fn random_earth_camera<R: Rng + ?Sized>(rng: &mut R) -> Earth {
    let alpha = uniform(rng, 25f64.to_radians(), 85f64.to_radians());
    let az = uniform(rng, 0.0, 2.0 * PI);
    let nadir = Vector3::new(alpha.sin() * az.cos(), alpha.sin() * az.sin(), alpha.cos());
    let altitude = uniform(rng, 400e3, 800e3);
    let (to_fixed, texture_seed, clouds, atmosphere) = random_earth_params(rng);
    Earth {
        center: nadir * (Earth::RADIUS + altitude),
        radius: Earth::RADIUS,
        to_fixed,
        texture_seed,
        clouds,
        atmosphere,
    }
}

/// Range and placement options for data-set poses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlacementOptions {
    /// Distance from the camera to the body origin (m), drawn log-uniformly.
    pub min_range: f64,
    pub max_range: f64,
    /// Margin (pixels) kept between the projected 3-D bounding box and the border for
    /// frames that must be fully in view.
    pub margin: f64,
}

impl Default for PlacementOptions {
    fn default() -> Self {
        Self {
            min_range: 3.0,
            max_range: 30.0,
            margin: 1.0,
        }
    }
}

/// Pixel extent `[xmin, ymin, xmax, ymax]` of the projected corners of the target's 3-D box,
/// or `None` if a corner is not in front of the camera.
pub fn projected_bounds(target: &Target, camera: &Camera, pose: &Pose) -> Option<[f64; 4]> {
    let mut b = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for c in target.bounds().corners() {
        if pose.transform_point(&c).z < 0.05 {
            return None;
        }
        let p = camera.project(pose, &c).ok()?;
        b = [b[0].min(p.x), b[1].min(p.y), b[2].max(p.x), b[3].max(p.y)];
    }
    Some(b)
}

/// Samples a data-set pose: uniform orientation, log-uniform range, centre uniformly in the
/// field of view. With `truncated`, the target is placed across the image border: some corner
/// of the body box (a true surface point) projects outside the image while the body origin
/// projects inside it, so the silhouette is cut but never empty. Otherwise the projected 3-D
/// bounding box lies inside the image with `margin` pixels to spare.
pub fn sample_pose<R: Rng + ?Sized>(
    rng: &mut R,
    target: &Target,
    camera: &Camera,
    opts: &PlacementOptions,
    truncated: bool,
) -> Result<Pose, SimError> {
    if !(opts.min_range > 0.0 && opts.max_range >= opts.min_range && opts.max_range.is_finite()) {
        return Err(SimError::InvalidArgument(format!(
            "range [{}, {}]",
            opts.min_range, opts.max_range
        )));
    }
    let (w, h) = (camera.width as f64, camera.height as f64);
    let (lmin, lmax) = (opts.min_range.ln(), opts.max_range.ln());
    let body = target.parts.first().map(|p| p.shape.bounds());
    let body_corners = body.map(|b| b.corners()).unwrap_or_default();
    let mut range_floor = lmin;
    for attempt in 0..2000 {
        // After many failures (ranges too short to fit the target), raise the lower bound.
        if attempt > 0 && attempt % 200 == 0 {
            range_floor = (range_floor + 0.25 * (lmax - range_floor)).min(lmax);
        }
        let range = uniform(rng, range_floor, lmax).exp();
        let rotation = uniform_rotation(rng);
        let (u, v) = (uniform(rng, -0.5, w - 0.5), uniform(rng, -0.5, h - 0.5));
        let n = camera.undistort_pixel(&Point2::new(u, v));
        let n = camera.pixel_to_normalized(&n);
        let dir = Vector3::new(n.x, n.y, 1.0).normalize();
        let pose = Pose::new(rotation, dir * range)?;
        let Some(b) = projected_bounds(target, camera, &pose) else {
            continue;
        };
        let m = opts.margin;
        let inside = b[0] >= m && b[1] >= m && b[2] <= w - 1.0 - m && b[3] <= h - 1.0 - m;
        if !truncated {
            if inside {
                return Ok(pose);
            }
            continue;
        }
        // Truncated: the body origin in view (by a pixel), some body corner out of view.
        let Ok(c) = camera.project(&pose, &Point3::origin()) else {
            continue;
        };
        if !(c.x >= 1.0 && c.y >= 1.0 && c.x <= w - 2.0 && c.y <= h - 2.0) {
            continue;
        }
        let cut = body_corners.iter().any(|p| {
            camera
                .project(&pose, p)
                .map(|q| q.x < -0.5 || q.y < -0.5 || q.x > w - 0.5 || q.y > h - 0.5)
                .unwrap_or(true)
        });
        if cut {
            return Ok(pose);
        }
    }
    Err(SimError::Placement(format!(
        "no {} pose found in range [{}, {}] m for a {}x{} image",
        if truncated { "truncated" } else { "in-view" },
        opts.min_range,
        opts.max_range,
        camera.width,
        camera.height
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_rotations_have_zero_mean() {
        // For the Haar measure on SO(3), E[R] = 0 and E[R₀₀²] = 1/3.
        let mut rng = rng_for(1, 2, 3);
        let n = 4000;
        let mut mean = nalgebra::Matrix3::<f64>::zeros();
        let mut sq = 0.0;
        for _ in 0..n {
            let r = uniform_rotation(&mut rng);
            mean += r.matrix();
            sq += r.matrix()[(0, 0)].powi(2);
        }
        mean /= n as f64;
        assert!(mean.abs().max() < 0.05, "{mean}");
        assert!((sq / n as f64 - 1.0 / 3.0).abs() < 0.02);
    }

    #[test]
    fn streams_are_independent_of_each_other() {
        let a: u64 = rng_for(5, 1, 7).random();
        let b: u64 = rng_for(5, 1, 8).random();
        let c: u64 = rng_for(5, 2, 7).random();
        let a2: u64 = rng_for(5, 1, 7).random();
        assert_eq!(a, a2);
        assert!(a != b && a != c && b != c);
    }

    #[test]
    fn impossible_placements_are_errors_not_panics() {
        let target = Target::tango();
        let camera = Camera::pinhole(16, 16, 10.0, 10.0, 7.5, 7.5).unwrap();
        let mut rng = rng_for(0, 0, 0);
        let opts = PlacementOptions {
            min_range: 0.5,
            max_range: 0.6,
            margin: 1.0,
        };
        assert!(matches!(
            sample_pose(&mut rng, &target, &camera, &opts, false),
            Err(SimError::Placement(_))
        ));
        let bad = PlacementOptions {
            min_range: f64::NAN,
            ..opts
        };
        assert!(sample_pose(&mut rng, &target, &camera, &bad, false).is_err());
    }
}
