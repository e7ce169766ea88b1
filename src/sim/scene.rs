//! The simulated target: a TANGO-like spacecraft in its body frame, its materials and the
//! ray–primitive intersections the renderer needs.
//!
//! Body frame: origin at the centre of the body box, axes along its edges. The box is
//! 0.80 × 0.75 × 0.32 m (x, y, z), so the target's ellipsoid
//! ([`Target::ellipsoid`], semi-axes 0.40, 0.375, 0.16 m) is centred at the origin too.
//! A solar panel (a thin slab with a cell texture) lies slightly above the +z face, and three
//! rod antennas stick out of the ±y faces, their tips where TANGO's are (algorithms.md §6:
//! x ±0.5427, y +0.4877 and y −0.579, about 0.09 m above the body centre; TANGO's body origin
//! is on its bottom face, 0.16 m below our centre).

use nalgebra::{Point3, Rotation3, Vector3};
use rand::Rng;

use crate::geometry::Ellipsoid;

/// The target's coarse dimensions (m), the ones its ellipsoid is built from.
pub const TANGO_DIMENSIONS: [f64; 3] = [0.80, 0.75, 0.32];

/// A ray `origin + t·dir` (dir need not be unit length; `t` is then in units of `|dir|`).
#[derive(Debug, Clone, Copy)]
pub struct Ray {
    pub origin: Point3<f64>,
    pub dir: Vector3<f64>,
}

impl Ray {
    pub fn at(&self, t: f64) -> Point3<f64> {
        self.origin + self.dir * t
    }
}

/// An axis-aligned box in the body frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    pub min: Point3<f64>,
    pub max: Point3<f64>,
}

impl Aabb {
    pub fn empty() -> Self {
        Self {
            min: Point3::new(f64::INFINITY, f64::INFINITY, f64::INFINITY),
            max: Point3::new(f64::NEG_INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY),
        }
    }

    pub fn union(&self, o: &Aabb) -> Aabb {
        Aabb {
            min: self.min.inf(&o.min),
            max: self.max.sup(&o.max),
        }
    }

    pub fn center(&self) -> Point3<f64> {
        nalgebra::center(&self.min, &self.max)
    }

    /// The 8 corners.
    pub fn corners(&self) -> [Point3<f64>; 8] {
        let (a, b) = (self.min, self.max);
        let mut out = [a; 8];
        for (i, c) in out.iter_mut().enumerate() {
            *c = Point3::new(
                if i & 1 == 0 { a.x } else { b.x },
                if i & 2 == 0 { a.y } else { b.y },
                if i & 4 == 0 { a.z } else { b.z },
            );
        }
        out
    }

    /// Radius of the bounding sphere about [`Aabb::center`].
    pub fn radius(&self) -> f64 {
        (self.max - self.min).norm() / 2.0
    }
}

/// A box with centre, half extents and orientation (local → body) in the body frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrientedBox {
    pub center: Point3<f64>,
    pub half: Vector3<f64>,
    pub rotation: Rotation3<f64>,
}

impl OrientedBox {
    pub fn axis_aligned(center: Point3<f64>, size: Vector3<f64>) -> Self {
        Self {
            center,
            half: size / 2.0,
            rotation: Rotation3::identity(),
        }
    }

    /// Slab test: the entry distance and outward normal (body frame) of the nearest hit with
    /// `t > t_min`, if any.
    pub fn intersect(&self, ray: &Ray, t_min: f64) -> Option<(f64, Vector3<f64>)> {
        let rt = self.rotation.inverse();
        let o = rt * (ray.origin - self.center);
        let d = rt * ray.dir;
        let mut t0 = f64::NEG_INFINITY;
        let mut t1 = f64::INFINITY;
        let mut axis0 = 0usize;
        let mut axis1 = 0usize;
        for i in 0..3 {
            let h = self.half[i];
            if d[i].abs() < 1e-300 {
                if o[i] < -h || o[i] > h {
                    return None;
                }
                continue;
            }
            let inv = 1.0 / d[i];
            let (mut a, mut b) = ((-h - o[i]) * inv, (h - o[i]) * inv);
            if a > b {
                std::mem::swap(&mut a, &mut b);
            }
            if a > t0 {
                t0 = a;
                axis0 = i;
            }
            if b < t1 {
                t1 = b;
                axis1 = i;
            }
            if t0 > t1 {
                return None;
            }
        }
        let (t, axis, sign) = if t0 > t_min {
            (t0, axis0, -d[axis0].signum())
        } else if t1 > t_min {
            // Origin inside the box (only shadow rays starting on a face get here).
            (t1, axis1, d[axis1].signum())
        } else {
            return None;
        };
        let mut n = Vector3::zeros();
        n[axis] = sign;
        Some((t, self.rotation * n))
    }

    pub fn bounds(&self) -> Aabb {
        let m = self.rotation.matrix();
        let ext =
            Vector3::from_fn(|i, _| (0..3).map(|j| m[(i, j)].abs() * self.half[j]).sum::<f64>());
        Aabb {
            min: self.center - ext,
            max: self.center + ext,
        }
    }
}

/// A capped cylinder from `a` to `b`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cylinder {
    pub a: Point3<f64>,
    pub b: Point3<f64>,
    pub radius: f64,
}

impl Cylinder {
    pub fn intersect(&self, ray: &Ray, t_min: f64) -> Option<(f64, Vector3<f64>)> {
        let axis = self.b - self.a;
        let len = axis.norm();
        if len <= 0.0 {
            return None;
        }
        let u = axis / len;
        let w = ray.origin - self.a;
        let du = ray.dir.dot(&u);
        let wu = w.dot(&u);
        let dp = ray.dir - u * du;
        let wp = w - u * wu;
        let r2 = self.radius * self.radius;
        let mut best: Option<(f64, Vector3<f64>)> = None;
        let mut consider = |t: f64, n: Vector3<f64>| {
            if t > t_min && best.is_none_or(|(bt, _)| t < bt) {
                best = Some((t, n));
            }
        };
        let qa = dp.norm_squared();
        if qa > 1e-300 {
            let qb = dp.dot(&wp);
            let qc = wp.norm_squared() - r2;
            let disc = qb * qb - qa * qc;
            if disc >= 0.0 {
                let sq = disc.sqrt();
                for t in [(-qb - sq) / qa, (-qb + sq) / qa] {
                    let s = wu + t * du;
                    if (0.0..=len).contains(&s) {
                        let n = wp + dp * t;
                        let nn = n.norm();
                        if nn > 0.0 {
                            consider(t, n / nn);
                        }
                    }
                }
            }
        }
        if du.abs() > 1e-300 {
            for (s_cap, n) in [(0.0, -u), (len, u)] {
                let t = (s_cap - wu) / du;
                let radial = wp + dp * t;
                if radial.norm_squared() <= r2 {
                    consider(t, n);
                }
            }
        }
        best
    }

    pub fn bounds(&self) -> Aabb {
        let axis = self.b - self.a;
        let len2 = axis.norm_squared();
        let ext = Vector3::from_fn(|i, _| {
            let di2 = if len2 > 0.0 {
                axis[i] * axis[i] / len2
            } else {
                0.0
            };
            self.radius * (1.0 - di2).max(0.0).sqrt()
        });
        Aabb {
            min: self.a.inf(&self.b) - ext,
            max: self.a.sup(&self.b) + ext,
        }
    }
}

/// A primitive of the target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    Box(OrientedBox),
    Cylinder(Cylinder),
}

impl Shape {
    pub fn intersect(&self, ray: &Ray, t_min: f64) -> Option<(f64, Vector3<f64>)> {
        match self {
            Shape::Box(b) => b.intersect(ray, t_min),
            Shape::Cylinder(c) => c.intersect(ray, t_min),
        }
    }

    pub fn bounds(&self) -> Aabb {
        match self {
            Shape::Box(b) => b.bounds(),
            Shape::Cylinder(c) => c.bounds(),
        }
    }
}

/// Which material a part uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PartKind {
    /// The body box, wrapped in MLI foil.
    Body,
    /// The solar panel (cells on its +z face).
    Panel,
    /// A rod antenna.
    Antenna,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Part {
    pub shape: Shape,
    pub kind: PartKind,
}

/// A hit on the target (body frame).
#[derive(Debug, Clone, Copy)]
pub struct Hit {
    pub t: f64,
    pub normal: Vector3<f64>,
    pub part: usize,
}

/// The target's exact geometry in its body frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Target {
    pub parts: Vec<Part>,
    bounds: Aabb,
}

/// Solar panel: top face of the body is 0.80 × 0.75 m; the panel is 0.78 × 0.73 × 0.01 m, its
/// underside 5 mm above the top face.
pub const PANEL_SIZE: [f64; 3] = [0.78, 0.73, 0.01];
/// Height of the panel's centre above the body centre (m).
pub const PANEL_Z: f64 = 0.16 + 0.005 + 0.005;
/// Antenna radius (m).
pub const ANTENNA_RADIUS: f64 = 0.007;

impl Target {
    /// The TANGO-like target (see the module docs).
    pub fn tango() -> Self {
        let [dx, dy, dz] = TANGO_DIMENSIONS;
        let mut parts = vec![
            Part {
                shape: Shape::Box(OrientedBox::axis_aligned(
                    Point3::origin(),
                    Vector3::new(dx, dy, dz),
                )),
                kind: PartKind::Body,
            },
            Part {
                shape: Shape::Box(OrientedBox::axis_aligned(
                    Point3::new(0.0, 0.0, PANEL_Z),
                    Vector3::from(PANEL_SIZE),
                )),
                kind: PartKind::Panel,
            },
        ];
        // TANGO's antenna tips, moved from its bottom-face origin to our centred body (−0.16 m
        // in z). Roots lie inside the body so that the rods leave its faces with no gap.
        let antennas = [
            (
                Point3::new(-0.30, 0.30, 0.094),
                Point3::new(-0.5427, 0.4877, 0.094),
            ),
            (
                Point3::new(0.30, 0.30, 0.099),
                Point3::new(0.5427, 0.4877, 0.099),
            ),
            (
                Point3::new(0.305, -0.30, 0.092),
                Point3::new(0.305, -0.579, 0.092),
            ),
        ];
        for (a, b) in antennas {
            parts.push(Part {
                shape: Shape::Cylinder(Cylinder {
                    a,
                    b,
                    radius: ANTENNA_RADIUS,
                }),
                kind: PartKind::Antenna,
            });
        }
        Self::from_parts(parts)
    }

    pub fn from_parts(parts: Vec<Part>) -> Self {
        let bounds = parts
            .iter()
            .fold(Aabb::empty(), |acc, p| acc.union(&p.shape.bounds()));
        Self { parts, bounds }
    }

    /// The exact axis-aligned bounding box of all parts (body frame).
    pub fn bounds(&self) -> Aabb {
        self.bounds
    }

    /// The target's ellipsoid, `Ellipsoid::from_dimensions([0.80, 0.75, 0.32])`, centred at the
    /// body origin.
    pub fn ellipsoid() -> Ellipsoid {
        Ellipsoid::from_dimensions(TANGO_DIMENSIONS).expect("constant dimensions are valid")
    }

    /// The nearest hit with `t > t_min`.
    pub fn intersect(&self, ray: &Ray, t_min: f64) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        for (i, p) in self.parts.iter().enumerate() {
            if let Some((t, n)) = p.shape.intersect(ray, t_min)
                && best.is_none_or(|b| t < b.t)
            {
                best = Some(Hit {
                    t,
                    normal: n,
                    part: i,
                });
            }
        }
        best
    }

    /// True when the ray hits any part with `t_min < t`.
    pub fn occluded(&self, ray: &Ray, t_min: f64) -> bool {
        self.parts
            .iter()
            .any(|p| p.shape.intersect(ray, t_min).is_some())
    }
}

/// A surface material: linear RGB albedo, specular weight and roughness (Blinn–Phong).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Material {
    pub albedo: [f64; 3],
    pub specular: f64,
    /// Roughness in (0, 1]; Blinn–Phong exponent `2/r² − 2`.
    pub roughness: f64,
}

impl Material {
    pub fn shininess(&self) -> f64 {
        let r = self.roughness.clamp(0.02, 1.0);
        (2.0 / (r * r) - 2.0).max(1.0)
    }
}

/// The randomised appearance of the target's parts and textures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Materials {
    /// MLI foil of the body.
    pub body: Material,
    /// Strength of the foil's crinkle noise (albedo modulation and normal perturbation).
    pub foil_noise: f64,
    /// Spatial frequency of the foil noise (1/m).
    pub foil_frequency: f64,
    /// Solar cells.
    pub cell: Material,
    /// Gaps between cells, and the panel's edges.
    pub cell_gap: Material,
    /// Cell pitch (m) along x and y.
    pub cell_size: [f64; 2],
    pub antenna: Material,
    /// Seed of the procedural textures.
    pub texture_seed: u64,
}

fn uniform<R: Rng + ?Sized>(rng: &mut R, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

impl Materials {
    /// A fixed, neutral material set (golden foil, blue cells).
    pub fn nominal() -> Self {
        Self {
            body: Material {
                albedo: [0.55, 0.45, 0.25],
                specular: 0.5,
                roughness: 0.3,
            },
            foil_noise: 0.4,
            foil_frequency: 18.0,
            cell: Material {
                albedo: [0.05, 0.07, 0.16],
                specular: 0.6,
                roughness: 0.15,
            },
            cell_gap: Material {
                albedo: [0.5, 0.5, 0.5],
                specular: 0.3,
                roughness: 0.4,
            },
            cell_size: [0.078, 0.0608],
            antenna: Material {
                albedo: [0.6, 0.6, 0.6],
                specular: 0.5,
                roughness: 0.25,
            },
            texture_seed: 0,
        }
    }

    /// Domain randomisation of materials and textures.
    pub fn random<R: Rng + ?Sized>(rng: &mut R) -> Self {
        // Foil: gold, silver or dark (black Kapton), with a random tint.
        let foil = rng.random_range(0..3);
        let base: [f64; 3] = match foil {
            0 => [0.60, 0.47, 0.22],
            1 => [0.62, 0.62, 0.64],
            _ => [0.10, 0.10, 0.11],
        };
        let brightness = uniform(rng, 0.6, 1.3);
        let tint = [
            uniform(rng, 0.9, 1.1),
            uniform(rng, 0.9, 1.1),
            uniform(rng, 0.9, 1.1),
        ];
        let body = Material {
            albedo: [0, 1, 2].map(|i| (base[i] * brightness * tint[i]).min(1.0)),
            specular: uniform(rng, 0.2, 1.0),
            roughness: uniform(rng, 0.1, 0.6),
        };
        let cell_blue = uniform(rng, 0.08, 0.25);
        let cell = Material {
            albedo: [uniform(rng, 0.02, 0.08), uniform(rng, 0.03, 0.1), cell_blue],
            specular: uniform(rng, 0.3, 1.0),
            roughness: uniform(rng, 0.05, 0.3),
        };
        let gap = uniform(rng, 0.3, 0.8);
        let cell_gap = Material {
            albedo: [gap, gap, gap * uniform(rng, 0.9, 1.05)],
            specular: uniform(rng, 0.1, 0.5),
            roughness: uniform(rng, 0.2, 0.6),
        };
        let rows = rng.random_range(8..=14) as f64;
        let cols = rng.random_range(8..=14) as f64;
        let grey = uniform(rng, 0.4, 0.85);
        let antenna = Material {
            albedo: [grey, grey, grey],
            specular: uniform(rng, 0.2, 0.9),
            roughness: uniform(rng, 0.1, 0.5),
        };
        Self {
            body,
            foil_noise: uniform(rng, 0.1, 0.7),
            foil_frequency: uniform(rng, 8.0, 30.0),
            cell,
            cell_gap,
            cell_size: [PANEL_SIZE[0] / cols, PANEL_SIZE[1] / rows],
            antenna,
            texture_seed: rng.random(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_cover_all_parts() {
        let t = Target::tango();
        let b = t.bounds();
        // Tilted rods: the tip's end cap adds between 0 and one radius.
        assert!(b.min.x <= -0.5427 - 0.5 * ANTENNA_RADIUS && b.min.x >= -0.5427 - ANTENNA_RADIUS);
        assert!(b.max.x >= 0.5427 + 0.5 * ANTENNA_RADIUS && b.max.x <= 0.5427 + ANTENNA_RADIUS);
        assert!((b.min.y + 0.579).abs() < 1e-9);
        assert!((b.max.y - 0.4877).abs() < ANTENNA_RADIUS + 1e-9);
        assert!((b.min.z + 0.16).abs() < 1e-12);
        assert!((b.max.z - (PANEL_Z + 0.005)).abs() < 1e-12);
    }

    #[test]
    fn box_and_cylinder_hits() {
        let b = OrientedBox::axis_aligned(Point3::origin(), Vector3::new(2.0, 2.0, 2.0));
        let ray = Ray {
            origin: Point3::new(0.0, 0.0, -5.0),
            dir: Vector3::z(),
        };
        let (t, n) = b.intersect(&ray, 1e-9).unwrap();
        assert!((t - 4.0).abs() < 1e-12 && n == -Vector3::z());
        let c = Cylinder {
            a: Point3::new(0.0, 0.0, 0.0),
            b: Point3::new(1.0, 0.0, 0.0),
            radius: 0.1,
        };
        let ray = Ray {
            origin: Point3::new(0.5, 0.0, -5.0),
            dir: Vector3::z(),
        };
        let (t, n) = c.intersect(&ray, 1e-9).unwrap();
        assert!((t - 4.9).abs() < 1e-12 && (n + Vector3::z()).norm() < 1e-12);
        // Cap hit along the axis.
        let ray = Ray {
            origin: Point3::new(-3.0, 0.0, 0.0),
            dir: Vector3::x(),
        };
        let (t, n) = c.intersect(&ray, 1e-9).unwrap();
        assert!((t - 3.0).abs() < 1e-12 && n == -Vector3::x());
        // Miss beyond the end.
        let ray = Ray {
            origin: Point3::new(1.2, 0.0, -5.0),
            dir: Vector3::z(),
        };
        assert!(c.intersect(&ray, 1e-9).is_none());
    }

    #[test]
    fn target_hit_from_front() {
        let t = Target::tango();
        let ray = Ray {
            origin: Point3::new(0.0, 0.0, 10.0),
            dir: -Vector3::z(),
        };
        let h = t.intersect(&ray, 1e-9).unwrap();
        assert_eq!(t.parts[h.part].kind, PartKind::Panel);
        assert!((h.t - (10.0 - PANEL_Z - 0.005)).abs() < 1e-12);
    }
}
