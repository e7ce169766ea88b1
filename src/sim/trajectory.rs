//! Rendezvous scenarios: camera and target motion in a local orbital frame.
//!
//! World frame W (LVLH-like, centred on the target's centre of mass): +x along-track (V-bar),
//! +z towards the Earth's centre (nadir), +y completing the right-handed frame. The Earth's
//! centre is at `(0, 0, R + h)`, so it shows in frames whose camera looks down far enough.
//!
//! - **approach**: V-bar approach from ~30 m to ~3 m (range decreasing geometrically), from a
//!   few degrees above or below the V-bar, the camera pointing at the target with a small
//!   smooth attitude jitter; in the last fifth of the frames the pointing drifts off the target
//!   so that the last frames have it partly out of frame.
//! - **flyaround**: an inclined circle of radius 8–12 m around the target, covering 200–270°,
//!   the camera looking at the target.
//! - **tumbling**: a static camera at ~10 m; the target tumbles torque-free as a symmetric top:
//!   constant spin about its body z axis while that axis cones (nutation angle 10–25°) about
//!   the fixed angular momentum, i.e. a constant angular-velocity magnitude about an axis that
//!   is not a principal axis.

use std::f64::consts::PI;

use nalgebra::{Rotation3, Unit, Vector3};
use rand::Rng;

use super::SimError;
use super::randomize::{normal, uniform, uniform_rotation, unit_vector};
use crate::camera::Pose;

/// A scenario of `gaussloc simulate recording`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scenario {
    Approach,
    Flyaround,
    Tumbling,
}

impl Scenario {
    pub fn name(self) -> &'static str {
        match self {
            Scenario::Approach => "approach",
            Scenario::Flyaround => "flyaround",
            Scenario::Tumbling => "tumbling",
        }
    }
}

/// The state of one frame, in the world frame W.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    /// Time since the start (s).
    pub time: f64,
    /// Target body → world.
    pub body_to_world: Rotation3<f64>,
    /// Camera (optical frame) → world.
    pub camera_to_world: Rotation3<f64>,
    /// Camera centre in W (m).
    pub camera_position: Vector3<f64>,
}

impl State {
    /// The target-body → camera pose: `X_cam = R_wcᵀ (R_wb X_body − c)`.
    pub fn pose(&self) -> Pose {
        let r_cw = self.camera_to_world.inverse();
        Pose {
            rotation: r_cw * self.body_to_world,
            translation: -(r_cw * self.camera_position),
        }
    }

    /// A world-frame direction in the camera frame.
    pub fn to_camera(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.camera_to_world.inverse() * v
    }
}

/// The camera → world rotation of a camera at `eye` looking at `target`, image "down" as close
/// to `down` as possible (optical frame: z forward, x right, y down).
pub fn look_at(eye: &Vector3<f64>, target: &Vector3<f64>, down: &Vector3<f64>) -> Rotation3<f64> {
    let z = (target - eye)
        .try_normalize(1e-12)
        .unwrap_or_else(Vector3::x);
    let x = down
        .cross(&z)
        .try_normalize(1e-9)
        .or_else(|| Vector3::y().cross(&z).try_normalize(1e-9))
        .unwrap_or_else(Vector3::x);
    let y = z.cross(&x);
    Rotation3::from_basis_unchecked(&[x, y, z])
}

/// A smooth random jitter: a sum of a few sinusoids per axis, amplitude `sigma` (rad) overall.
struct Jitter {
    terms: Vec<(Vector3<f64>, f64, f64)>,
}

impl Jitter {
    fn new<R: Rng + ?Sized>(rng: &mut R, sigma: f64, duration: f64) -> Self {
        let terms = (0..3)
            .map(|_| {
                let amp =
                    Vector3::new(normal(rng), normal(rng), normal(rng)) * (sigma / 3f64.sqrt());
                let freq = uniform(rng, 0.5, 4.0) / duration.max(1e-3);
                (amp, 2.0 * PI * freq, uniform(rng, 0.0, 2.0 * PI))
            })
            .collect();
        Self { terms }
    }

    fn at(&self, t: f64) -> Rotation3<f64> {
        let v: Vector3<f64> = self
            .terms
            .iter()
            .map(|(a, w, p)| a * (w * t + p).sin())
            .sum();
        Rotation3::from_scaled_axis(v)
    }
}

/// Most frames of a scenario (`--frames`): their states and scenes are all drawn before the
/// first frame is rendered, about 1 KB each.
pub const MAX_FRAMES: usize = 1_000_000;

/// The frames of a scenario, drawn from `rng`.
pub fn scenario_states<R: Rng + ?Sized>(
    scenario: Scenario,
    frames: usize,
    rate: f64,
    rng: &mut R,
) -> Result<Vec<State>, SimError> {
    if !(rate.is_finite() && (1e-3..=1e4).contains(&rate)) {
        return Err(SimError::InvalidArgument(format!(
            "rate {rate} Hz (must be within 0.001-10000 Hz)"
        )));
    }
    if frames == 0 {
        return Err(SimError::InvalidArgument("zero frames".into()));
    }
    if frames > MAX_FRAMES {
        // Every frame's state (and scene) is drawn before the first is rendered.
        return Err(SimError::InvalidArgument(format!(
            "--frames {frames}: at most {MAX_FRAMES} frames"
        )));
    }
    let duration = (frames.max(2) - 1) as f64 / rate;
    let down = Vector3::z();
    let origin = Vector3::zeros();
    let states = match scenario {
        Scenario::Approach => {
            let (r0, r1) = (uniform(rng, 27.0, 33.0), uniform(rng, 2.8, 3.2));
            // Elevation of the approach line above (−z) or below the V-bar.
            let elev = uniform(rng, -8f64, 22f64).to_radians();
            let side = uniform(rng, -6f64, 6f64).to_radians();
            let dir = Vector3::new(
                -elev.cos() * side.cos(),
                elev.cos() * side.sin(),
                -elev.sin(),
            );
            let body0 = uniform_rotation(rng);
            let drift_axis = Unit::new_normalize(unit_vector(rng));
            let drift_rate = uniform(rng, 0.2, 1.0).to_radians();
            let jitter = Jitter::new(rng, 0.4f64.to_radians(), duration);
            // Final pointing error (a yaw): the body centre ends at 85-95 % of the way from the
            // image centre to its side (SPEED+'s half field of view: tan = 960 / 2988.6, at any
            // scale), so the target is cut by the border but still in view.
            let exit_axis = if rng.random::<bool>() {
                Vector3::y_axis()
            } else {
                -Vector3::y_axis()
            };
            let exit_angle = (uniform(rng, 0.85, 0.95) * 960.0 / 2988.58).atan();
            (0..frames)
                .map(|k| {
                    let s = if frames > 1 {
                        k as f64 / (frames - 1) as f64
                    } else {
                        0.0
                    };
                    let t = k as f64 / rate;
                    let range = r0 * (r1 / r0).powf(s);
                    let eye = dir * range;
                    let look = look_at(&eye, &origin, &down);
                    let ramp = ((s - 0.8) / 0.2).clamp(0.0, 1.0);
                    let ramp = ramp * ramp * (3.0 - 2.0 * ramp);
                    let exit = Rotation3::from_axis_angle(&exit_axis, exit_angle * ramp);
                    State {
                        time: t,
                        body_to_world: Rotation3::from_axis_angle(&drift_axis, drift_rate * t)
                            * body0,
                        camera_to_world: look * exit * jitter.at(t),
                        camera_position: eye,
                    }
                })
                .collect()
        }
        Scenario::Flyaround => {
            let radius = uniform(rng, 8.0, 12.0);
            let incl = uniform(rng, 5f64, 35f64).to_radians();
            let sweep = uniform(rng, 200f64, 270f64).to_radians();
            let start = uniform(rng, 0.0, 2.0 * PI);
            let dirn = if rng.random::<bool>() { 1.0 } else { -1.0 };
            let body0 = uniform_rotation(rng);
            let jitter = Jitter::new(rng, 0.3f64.to_radians(), duration);
            (0..frames)
                .map(|k| {
                    let s = if frames > 1 {
                        k as f64 / (frames - 1) as f64
                    } else {
                        0.0
                    };
                    let t = k as f64 / rate;
                    let th = start + dirn * sweep * s;
                    let eye = Vector3::new(th.cos(), th.sin() * incl.cos(), th.sin() * incl.sin())
                        * radius;
                    State {
                        time: t,
                        body_to_world: body0,
                        camera_to_world: look_at(&eye, &origin, &down) * jitter.at(t),
                        camera_position: eye,
                    }
                })
                .collect()
        }
        Scenario::Tumbling => {
            let range = uniform(rng, 9.0, 11.0);
            let elev = uniform(rng, -10f64, 25f64).to_radians();
            let eye = Vector3::new(-elev.cos(), 0.0, -elev.sin()) * range;
            let camera = look_at(&eye, &origin, &down);
            // Symmetric top: R_wb(t) = R_L · Rz(φ̇ t) · Rx(θ) · Rz(ψ̇ t).
            let l_frame = uniform_rotation(rng);
            let nutation = uniform(rng, 10f64, 25f64).to_radians();
            let precession = uniform(rng, 4f64, 10f64).to_radians()
                * if rng.random::<bool>() { 1.0 } else { -1.0 };
            let spin = uniform(rng, 2f64, 8f64).to_radians()
                * if rng.random::<bool>() { 1.0 } else { -1.0 };
            let phase = uniform(rng, 0.0, 2.0 * PI);
            (0..frames)
                .map(|k| {
                    let t = k as f64 / rate;
                    let body = l_frame
                        * Rotation3::from_axis_angle(&Vector3::z_axis(), precession * t + phase)
                        * Rotation3::from_axis_angle(&Vector3::x_axis(), nutation)
                        * Rotation3::from_axis_angle(&Vector3::z_axis(), spin * t);
                    State {
                        time: t,
                        body_to_world: body,
                        camera_to_world: camera,
                        camera_position: eye,
                    }
                })
                .collect()
        }
    };
    Ok(states)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::randomize::rng_for;
    use nalgebra::Point3;

    #[test]
    fn look_at_points_the_optical_axis() {
        let eye = Vector3::new(-10.0, 1.0, -2.0);
        let r = look_at(&eye, &Vector3::zeros(), &Vector3::z());
        let fwd = r * Vector3::z();
        assert!((fwd - (-eye).normalize()).norm() < 1e-12);
        assert!((r.matrix().determinant() - 1.0).abs() < 1e-12);
        // Image "down" points towards +z (nadir).
        assert!((r * Vector3::y()).z > 0.0);
    }

    #[test]
    fn scenarios_keep_the_target_in_front() {
        for sc in [Scenario::Approach, Scenario::Flyaround, Scenario::Tumbling] {
            let mut rng = rng_for(3, 1, 0);
            let states = scenario_states(sc, 40, 2.0, &mut rng).unwrap();
            for s in &states {
                let p = s.pose().transform_point(&Point3::origin());
                assert!(p.z > 2.0, "{sc:?} depth {}", p.z);
            }
            let d0 = states[0].camera_position.norm();
            let d1 = states[39].camera_position.norm();
            match sc {
                Scenario::Approach => assert!(d0 > 25.0 && d1 < 3.5),
                Scenario::Flyaround => {
                    assert!((d0 - d1).abs() < 1e-9 && (8.0..=12.0).contains(&d0))
                }
                Scenario::Tumbling => assert!((d0 - d1).abs() < 1e-12),
            }
        }
    }
}
