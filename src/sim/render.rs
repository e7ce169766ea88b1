//! A deterministic CPU ray caster for the target, an Earth-like background and a simple sensor.
//!
//! Per pixel, a fixed rotated-grid pattern of 4 sub-samples (offsets ±1/8, ±3/8 px around the
//! pixel centre) is traced. The ray of image point `(u, v)` goes through the normalised point
//! `K⁻¹(u, v, 1)` (pixel centres at integer coordinates), undistorted with the camera's
//! distortion model when it has one. Each sample either hits the target (Lambert + Blinn–Phong
//! for the sun, a small ambient, one shadow ray towards the sun against the target), the Earth
//! sphere, or black space. The linear radiance is then blurred (small Gaussian), exposed,
//! given shot + read noise from a counter-based hash of `(noise_seed, pixel)`, gamma-encoded
//! and quantised. Every stage is a pure function of the pixel and the scene, so the output is
//! byte-identical for a given scene whatever the number of threads.

use nalgebra::{Point2, Point3, Rotation3, Vector3};
use rayon::prelude::*;

use super::SimError;
use super::scene::{Material, Materials, PartKind, Ray, Target};
use crate::camera::{Camera, Pose};

/// Sub-sample offsets (pixels) of the rotated-grid supersampling pattern.
pub const SAMPLE_OFFSETS: [[f64; 2]; 4] = [
    [-0.375, -0.125],
    [0.125, -0.375],
    [0.375, 0.125],
    [-0.125, 0.375],
];
/// Number of sub-samples per pixel.
pub const SAMPLES: u8 = SAMPLE_OFFSETS.len() as u8;

/// Output pixel format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Encoding {
    /// 8-bit grey (as SPEED+).
    #[default]
    Mono8,
    /// 8-bit RGB.
    Rgb8,
}

impl Encoding {
    pub fn channels(self) -> usize {
        match self {
            Encoding::Mono8 => 1,
            Encoding::Rgb8 => 3,
        }
    }

    /// The ROS `sensor_msgs/Image` encoding name.
    pub fn ros_name(self) -> &'static str {
        match self {
            Encoding::Mono8 => "mono8",
            Encoding::Rgb8 => "rgb8",
        }
    }
}

/// The sun, in the camera frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lighting {
    /// Unit vector towards the sun (camera frame).
    pub sun_direction: Vector3<f64>,
    /// Irradiance scale (1 ≈ nominal).
    pub sun_intensity: f64,
    /// Ambient term (fraction of albedo).
    pub ambient: f64,
}

/// An Earth-like sphere behind the target, in the camera frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Earth {
    /// Centre in the camera frame (m).
    pub center: Vector3<f64>,
    /// Radius (m).
    pub radius: f64,
    /// Camera frame → Earth-fixed frame, for the texture.
    pub to_fixed: Rotation3<f64>,
    /// Seed of the cloud / land texture.
    pub texture_seed: u64,
    /// Cloud cover in [0, 1].
    pub clouds: f64,
    /// Strength of the atmosphere glow at the limb.
    pub atmosphere: f64,
}

impl Earth {
    pub const RADIUS: f64 = 6_371_000.0;
    /// Thickness scale of the glowing atmosphere (m).
    pub const ATMOSPHERE_HEIGHT: f64 = 60_000.0;
}

/// Sensor and post-processing parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sensor {
    /// Multiplies the linear radiance.
    pub exposure: f64,
    /// Encoding gamma (1 = linear).
    pub gamma: f64,
    /// σ of the Gaussian blur (pixels); 0 for none.
    pub blur_sigma: f64,
    /// Shot noise: σ² = `shot_noise · value` (value in [0, 1] full scale).
    pub shot_noise: f64,
    /// Read noise σ (full scale).
    pub read_noise: f64,
}

impl Sensor {
    /// No blur, no noise, linear.
    pub fn ideal() -> Self {
        Self {
            exposure: 1.0,
            gamma: 1.0,
            blur_sigma: 0.0,
            shot_noise: 0.0,
            read_noise: 0.0,
        }
    }
}

/// Everything that defines one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameScene {
    /// Target body → camera.
    pub pose: Pose,
    pub materials: Materials,
    pub lighting: Lighting,
    pub earth: Option<Earth>,
    pub sensor: Sensor,
    /// Seed of this frame's sensor noise.
    pub noise_seed: u64,
}

/// A rendered frame.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderedFrame {
    pub width: u32,
    pub height: u32,
    pub encoding: Encoding,
    /// Row-major pixels, `channels` bytes each.
    pub data: Vec<u8>,
    /// Per pixel, the number of sub-samples (0..=[`SAMPLES`]) that hit the target.
    pub coverage: Vec<u8>,
}

impl RenderedFrame {
    /// The tight box `[xmin, ymin, xmax, ymax]` (pixel indices, inclusive) of the pixels the
    /// target covers (coverage > 0); `None` if it covers none.
    pub fn silhouette_bbox(&self) -> Option<[u32; 4]> {
        silhouette_bbox(&self.coverage, self.width, self.height)
    }

    /// True when the silhouette touches the image border.
    pub fn touches_border(&self) -> bool {
        self.silhouette_bbox().is_some_and(|b| {
            b[0] == 0 || b[1] == 0 || b[2] + 1 == self.width || b[3] + 1 == self.height
        })
    }
}

/// See [`RenderedFrame::silhouette_bbox`].
pub fn silhouette_bbox(coverage: &[u8], width: u32, height: u32) -> Option<[u32; 4]> {
    let (w, h) = (width as usize, height as usize);
    let mut b: Option<[u32; 4]> = None;
    for y in 0..h {
        let row = &coverage[y * w..(y + 1) * w];
        let Some(x0) = row.iter().position(|&c| c > 0) else {
            continue;
        };
        let x1 = row.iter().rposition(|&c| c > 0).unwrap_or(x0);
        let (x0, x1, y) = (x0 as u32, x1 as u32, y as u32);
        b = Some(match b {
            None => [x0, y, x1, y],
            Some([a, by, c, _]) => [a.min(x0), by, c.max(x1), y],
        });
    }
    b
}

/// The target's coverage only (as [`RenderedFrame::coverage`], identical to what [`render`]
/// computes, but without shading or sensor): per pixel the number of sub-samples hitting the
/// target. Cheap: rays are cast only inside the target's projected bounding box (pinhole).
pub fn render_coverage(
    target: &Target,
    camera: &Camera,
    scene: &FrameScene,
) -> Result<Vec<u8>, SimError> {
    let prep = Prepared::new(target, camera, scene)?;
    let w = camera.width as usize;
    let rect = target_screen_rect(target, camera, &scene.pose);
    let mut coverage = vec![0u8; w * camera.height as usize];
    coverage.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let yf = y as f64;
        if !(yf + 0.5 >= rect[1] && yf - 0.5 <= rect[3]) {
            return;
        }
        for (x, c) in row.iter_mut().enumerate() {
            let xf = x as f64;
            if !(xf + 0.5 >= rect[0] && xf - 0.5 <= rect[2]) {
                continue;
            }
            *c = SAMPLE_OFFSETS
                .iter()
                .filter(|off| {
                    let d = prep.ray_dir(xf + off[0], yf + off[1]);
                    prep.hit_target(&(d / d.norm())).is_some()
                })
                .count() as u8;
        }
    });
    Ok(coverage)
}

/// Per-frame quantities derived once.
struct Prepared<'a> {
    target: &'a Target,
    camera: &'a Camera,
    scene: &'a FrameScene,
    /// Camera centre in the body frame.
    eye_body: Point3<f64>,
    /// Camera → body rotation.
    cam_to_body: Rotation3<f64>,
    sun_body: Vector3<f64>,
    /// Bounding sphere of the target in the camera frame.
    sphere_center: Vector3<f64>,
    sphere_radius2: f64,
    panel_min: [f64; 2],
    /// Unit vector towards the sun, camera frame.
    sun_cam: Vector3<f64>,
}

impl<'a> Prepared<'a> {
    fn new(
        target: &'a Target,
        camera: &'a Camera,
        scene: &'a FrameScene,
    ) -> Result<Self, SimError> {
        let pose = &scene.pose;
        let finite = pose
            .rotation
            .matrix()
            .iter()
            .chain(pose.translation.iter())
            .chain(scene.lighting.sun_direction.iter())
            .all(|v| v.is_finite())
            && scene.lighting.sun_intensity.is_finite()
            && scene.lighting.ambient.is_finite();
        if !finite {
            return Err(SimError::NonFinite("frame scene"));
        }
        let bounds = target.bounds();
        let cam_to_body = pose.rotation.inverse();
        let sun = scene
            .lighting
            .sun_direction
            .try_normalize(0.0)
            .unwrap_or(Vector3::z());
        Ok(Prepared {
            target,
            camera,
            scene,
            eye_body: pose.camera_center(),
            cam_to_body,
            sun_body: cam_to_body * sun,
            sphere_center: pose.rotation * bounds.center().coords + pose.translation,
            sphere_radius2: (bounds.radius() * 1.0001).powi(2),
            panel_min: [
                -super::scene::PANEL_SIZE[0] / 2.0,
                -super::scene::PANEL_SIZE[1] / 2.0,
            ],
            sun_cam: sun,
        })
    }
}

/// Renders a frame. Errors only on inconsistent input (non-finite pose or lighting).
pub fn render(
    target: &Target,
    camera: &Camera,
    scene: &FrameScene,
    encoding: Encoding,
) -> Result<RenderedFrame, SimError> {
    let pose = &scene.pose;
    let prep = Prepared::new(target, camera, scene)?;
    let w = camera.width as usize;
    let h = camera.height as usize;
    let sun = prep.sun_cam;
    let sun_cam = sun;
    let target_rect = target_screen_rect(target, camera, pose);

    // 1. Trace: linear radiance (averaged over sub-samples; luminance for mono8, RGB for
    //    rgb8) and coverage.
    let ch = encoding.channels();
    let mut radiance = vec![0f32; w * h * ch];
    let mut coverage = vec![0u8; w * h];
    radiance
        .par_chunks_mut(w * ch)
        .zip(coverage.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, (rad_row, cov_row))| {
            let yf = y as f64;
            let row_hit = yf + 0.5 >= target_rect[1] && yf - 0.5 <= target_rect[3];
            if !row_hit && scene.earth.is_none() {
                return;
            }
            for x in 0..w {
                let xf = x as f64;
                let may_hit = row_hit && xf + 0.5 >= target_rect[0] && xf - 0.5 <= target_rect[2];
                if !may_hit && scene.earth.is_none() {
                    continue;
                }
                let (rgb, hits) = prep.pixel(xf, yf, &sun_cam, may_hit);
                match encoding {
                    Encoding::Mono8 => {
                        rad_row[x] = 0.2126 * rgb[0] + 0.7152 * rgb[1] + 0.0722 * rgb[2];
                    }
                    Encoding::Rgb8 => rad_row[3 * x..3 * x + 3].copy_from_slice(&rgb),
                }
                cov_row[x] = hits;
            }
        });

    // 2. Optical blur.
    if scene.sensor.blur_sigma > 0.0 && scene.sensor.blur_sigma.is_finite() {
        radiance = gaussian_blur(&radiance, w, h, ch, scene.sensor.blur_sigma);
    }

    // 3. Sensor: exposure, noise, gamma, quantisation.
    let mut data = vec![0u8; w * h * ch];
    let sensor = scene.sensor;
    let seed = scene.noise_seed;
    let quant = Quantizer::new(sensor.gamma);
    data.par_chunks_mut(w * ch)
        .zip(radiance.par_chunks(w * ch))
        .enumerate()
        .for_each(|(y, (out, rad))| {
            let base = (y * w * ch) as u64;
            for (i, (o, &v)) in out.iter_mut().zip(rad).enumerate() {
                *o = sense(v as f64, &sensor, &quant, seed, base + i as u64);
            }
        });
    Ok(RenderedFrame {
        width: camera.width,
        height: camera.height,
        encoding,
        data,
        coverage,
    })
}

/// Exposure, shot + read noise, gamma and 8-bit quantisation of one linear value. Shot and
/// read noise are independent Gaussians, so their sum is one Gaussian of variance
/// `shot·v + read²`.
fn sense(v: f64, s: &Sensor, q: &Quantizer, seed: u64, idx: u64) -> u8 {
    let mut v = v * s.exposure;
    if s.shot_noise > 0.0 || s.read_noise > 0.0 {
        let var = v.max(0.0) * s.shot_noise + s.read_noise * s.read_noise;
        v += var.sqrt() * approx_normal(seed, idx);
    }
    q.quantize(v)
}

/// An approximately standard normal deviate from a counter-based hash: the sum of four
/// 16-bit uniforms, centred and scaled to unit variance (Irwin–Hall, tails cut at ±3.46σ).
fn approx_normal(seed: u64, idx: u64) -> f64 {
    let h = splitmix64(seed ^ splitmix64(idx));
    let sum = (h & 0xFFFF) + ((h >> 16) & 0xFFFF) + ((h >> 32) & 0xFFFF) + (h >> 48);
    // Each uniform is (k + ½)/65536: mean ½, variance ≈ 1/12.
    ((sum as f64 + 2.0) / 65536.0 - 2.0) * 3f64.sqrt()
}

/// Gamma encoding and rounding to 8 bits, `round(255 · v^(1/γ))`, by comparing the linear
/// value with the 255 decision thresholds `((j − ½)/255)^γ`.
struct Quantizer {
    thresholds: [f64; 255],
}

impl Quantizer {
    fn new(gamma: f64) -> Self {
        let g = if gamma > 0.0 && gamma.is_finite() {
            gamma
        } else {
            1.0
        };
        let mut thresholds = [0.0; 255];
        for (j, t) in thresholds.iter_mut().enumerate() {
            *t = ((j as f64 + 0.5) / 255.0).powf(g);
        }
        Self { thresholds }
    }

    fn quantize(&self, v: f64) -> u8 {
        if v.is_nan() || v < self.thresholds[0] {
            return 0;
        }
        self.thresholds.partition_point(|&t| t <= v) as u8
    }
}

/// Pixel rectangle `[xmin, ymin, xmax, ymax]` outside which no ray can hit the target (the
/// projected corners of its 3-D box, for a pinhole camera); the whole plane when that is not
/// known (lens distortion, box across the camera plane); empty when the target is behind.
fn target_screen_rect(target: &Target, camera: &Camera, pose: &Pose) -> [f64; 4] {
    let all = [
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::INFINITY,
    ];
    if camera.distortion.is_some() {
        return all;
    }
    let corners = target.bounds().corners().map(|c| pose.transform_point(&c));
    if corners.iter().all(|c| c.z <= 0.0) {
        return [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
    }
    if corners.iter().any(|c| c.z < 1e-6) {
        return all;
    }
    let mut r = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for c in corners {
        let p = camera.normalized_to_pixel(&Point2::new(c.x / c.z, c.y / c.z));
        r = [r[0].min(p.x), r[1].min(p.y), r[2].max(p.x), r[3].max(p.y)];
    }
    [r[0] - 1.0, r[1] - 1.0, r[2] + 1.0, r[3] + 1.0]
}

/// SplitMix64.
pub(crate) fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Separable Gaussian blur of an interleaved `ch`-channel image (clamped borders).
fn gaussian_blur(img: &[f32], w: usize, h: usize, ch: usize, sigma: f64) -> Vec<f32> {
    let radius = (3.0 * sigma).ceil().clamp(1.0, 16.0) as isize;
    let mut kernel: Vec<f32> = (-radius..=radius)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp() as f32)
        .collect();
    let sum: f32 = kernel.iter().sum();
    kernel.iter_mut().for_each(|k| *k /= sum);
    let (wi, hi) = (w as isize, h as isize);
    let mut tmp = vec![0f32; w * h * ch];
    tmp.par_chunks_mut(w * ch).enumerate().for_each(|(y, row)| {
        let src = &img[y * w * ch..(y + 1) * w * ch];
        for x in 0..w {
            for c in 0..ch {
                let mut acc = 0f32;
                for (k, kv) in kernel.iter().enumerate() {
                    let xx = (x as isize + k as isize - radius).clamp(0, wi - 1) as usize;
                    acc += kv * src[xx * ch + c];
                }
                row[x * ch + c] = acc;
            }
        }
    });
    let mut out = vec![0f32; w * h * ch];
    out.par_chunks_mut(w * ch).enumerate().for_each(|(y, row)| {
        for (k, kv) in kernel.iter().enumerate() {
            let yy = (y as isize + k as isize - radius).clamp(0, hi - 1) as usize;
            let src = &tmp[yy * w * ch..(yy + 1) * w * ch];
            for (o, s) in row.iter_mut().zip(src) {
                *o += kv * s;
            }
        }
    });
    out
}

impl Prepared<'_> {
    /// The camera-frame direction (not normalised, z = 1) of image point (u, v).
    fn ray_dir(&self, u: f64, v: f64) -> Vector3<f64> {
        let n = self.camera.pixel_to_normalized(&Point2::new(u, v));
        let n = match self.camera.distortion {
            Some(d) => d.undistort(n),
            None => n,
        };
        Vector3::new(n.x, n.y, 1.0)
    }

    fn pixel(&self, x: f64, y: f64, sun_cam: &Vector3<f64>, may_hit: bool) -> ([f32; 3], u8) {
        let mut acc = [0f64; 3];
        let mut hits = 0u8;
        let mut earth_albedo: Option<[f64; 3]> = None;
        for off in SAMPLE_OFFSETS {
            let d = self.ray_dir(x + off[0], y + off[1]);
            let d = d / d.norm();
            let target = if may_hit { self.trace_target(&d) } else { None };
            let rgb = if let Some(rgb) = target {
                hits += 1;
                rgb
            } else if let Some(e) = &self.scene.earth {
                self.shade_earth(e, &d, sun_cam, &mut earth_albedo)
            } else {
                [0.0; 3]
            };
            for c in 0..3 {
                acc[c] += rgb[c];
            }
        }
        let n = SAMPLES as f64;
        ([0, 1, 2].map(|c| (acc[c] / n) as f32), hits)
    }

    /// Shades the target along the unit camera-frame direction `d`, if the ray hits it.
    /// The ray (body frame) and the nearest target hit along the unit camera-frame direction.
    fn hit_target(&self, d: &Vector3<f64>) -> Option<(Ray, super::scene::Hit)> {
        // Bounding-sphere rejection in the camera frame (ray from the origin).
        let b = d.dot(&self.sphere_center);
        let c2 = self.sphere_center.norm_squared() - b * b;
        if c2 > self.sphere_radius2 || b < -self.sphere_radius2.sqrt() {
            return None;
        }
        let ray = Ray {
            origin: self.eye_body,
            dir: self.cam_to_body * d,
        };
        let hit = self.target.intersect(&ray, 1e-9)?;
        Some((ray, hit))
    }

    fn trace_target(&self, d: &Vector3<f64>) -> Option<[f64; 3]> {
        let (ray, hit) = self.hit_target(d)?;
        let p = ray.at(hit.t);
        let kind = self.target.parts[hit.part].kind;
        let m = &self.scene.materials;
        let mut n = hit.normal;
        let (mat, albedo_scale) = match kind {
            PartKind::Body => {
                let f = m.foil_frequency;
                let s = m.texture_seed;
                let q = p.coords * f;
                let a = fbm(&q, s, 3);
                // Crinkles: perturb the normal with three decorrelated noise values.
                let pert = Vector3::new(
                    value_noise(&(q * 2.3), s ^ 0x51) - 0.5,
                    value_noise(&(q * 2.3), s ^ 0xA7) - 0.5,
                    value_noise(&(q * 2.3), s ^ 0x3C) - 0.5,
                );
                n = (n + pert * (m.foil_noise * 1.2)).normalize();
                if n.dot(&hit.normal) <= 0.1 {
                    n = hit.normal;
                }
                (m.body, 1.0 + m.foil_noise * (a - 0.5) * 1.5)
            }
            PartKind::Panel => {
                if hit.normal.z > 0.5 {
                    let u = (p.x - self.panel_min[0]) / m.cell_size[0];
                    let v = (p.y - self.panel_min[1]) / m.cell_size[1];
                    let gap = 0.06;
                    let (fu, fv) = (u - u.floor(), v - v.floor());
                    if fu < gap || fv < gap {
                        (m.cell_gap, 1.0)
                    } else {
                        // Slight per-cell variation.
                        let cell = splitmix64(
                            m.texture_seed
                                ^ ((u.floor() as i64 as u64) << 20)
                                ^ (v.floor() as i64 as u64),
                        );
                        (
                            m.cell,
                            0.85 + 0.3 * ((cell >> 11) as f64 / (1u64 << 53) as f64),
                        )
                    }
                } else {
                    (m.cell_gap, 0.8)
                }
            }
            PartKind::Antenna => (m.antenna, 1.0),
        };
        let view = -ray.dir;
        // Back-facing perturbed normals: fall back to the geometric one.
        if n.dot(&view) <= 0.0 {
            n = hit.normal;
        }
        Some(self.shade(&mat, albedo_scale, &p, &hit.normal, &n, &view))
    }

    fn shade(
        &self,
        mat: &Material,
        albedo_scale: f64,
        p: &Point3<f64>,
        geo_n: &Vector3<f64>,
        n: &Vector3<f64>,
        view: &Vector3<f64>,
    ) -> [f64; 3] {
        let l = &self.sun_body;
        let light = &self.scene.lighting;
        let albedo = mat.albedo.map(|a| (a * albedo_scale).clamp(0.0, 1.0));
        let mut out = albedo.map(|a| a * light.ambient);
        let ndl = n.dot(l);
        if ndl > 0.0 && geo_n.dot(l) > 0.0 {
            let shadow = Ray {
                origin: p + geo_n * 1e-6,
                dir: *l,
            };
            if !self.target.occluded(&shadow, 1e-9) {
                let half = (l + view).normalize();
                let s = mat.shininess();
                let spec = mat.specular * (s + 8.0) / (8.0 * std::f64::consts::PI)
                    * n.dot(&half).max(0.0).powf(s);
                for c in 0..3 {
                    out[c] += light.sun_intensity * ndl * (albedo[c] + spec);
                }
            }
        }
        out
    }

    fn shade_earth(
        &self,
        e: &Earth,
        d: &Vector3<f64>,
        sun: &Vector3<f64>,
        albedo_cache: &mut Option<[f64; 3]>,
    ) -> [f64; 3] {
        let c = &e.center;
        let dist = c.norm();
        let b = d.dot(c);
        let alt = dist - e.radius;
        // |c|² − R² computed stably.
        let cc = alt * (dist + e.radius);
        let disc = b * b - cc;
        let light = &self.scene.lighting;
        if b > 0.0 && disc >= 0.0 {
            let t = cc / (b + disc.sqrt());
            let p = d * t;
            let n = (p - c) / e.radius;
            let albedo = *albedo_cache.get_or_insert_with(|| earth_albedo(e, &n));
            let ndl = n.dot(sun);
            let lit = ndl.max(0.0) * light.sun_intensity;
            // Haze towards the limb.
            let grazing = (1.0 - (-n.dot(d)).clamp(0.0, 1.0)).powi(4);
            let glow = e.atmosphere * grazing * (ndl + 0.2).clamp(0.0, 1.0) * light.sun_intensity;
            [
                albedo[0] * lit + glow * 0.35,
                albedo[1] * lit + glow * 0.55,
                albedo[2] * lit + glow * 1.0,
            ]
        } else if b > 0.0 {
            // Missed: atmosphere glow by the closest approach above the surface.
            let closest = (dist * dist - b * b).max(0.0).sqrt();
            let height = closest - e.radius;
            if height > 8.0 * Earth::ATMOSPHERE_HEIGHT {
                return [0.0; 3];
            }
            let limb_n = (d * b - c) / closest.max(1.0);
            let day = (limb_n.dot(sun) + 0.2).clamp(0.0, 1.0);
            let g = e.atmosphere
                * (-height.max(0.0) / Earth::ATMOSPHERE_HEIGHT).exp()
                * day
                * light.sun_intensity;
            [g * 0.35, g * 0.55, g * 1.0]
        } else {
            [0.0; 3]
        }
    }
}

/// Earth texture at the unit surface normal `n` (camera frame): ocean, land, clouds.
fn earth_albedo(e: &Earth, n: &Vector3<f64>) -> [f64; 3] {
    let q = e.to_fixed * n;
    let s = e.texture_seed;
    let land = fbm(&(q * 6.0), s ^ 0x1111, 4);
    let mut col = if land > 0.58 {
        let t = fbm(&(q * 40.0), s ^ 0x2222, 2);
        [0.18 + 0.1 * t, 0.17 + 0.08 * t, 0.10 + 0.05 * t]
    } else {
        [0.02, 0.05, 0.11]
    };
    let cloud = fbm(&(q * 25.0), s ^ 0x3333, 5);
    let thr = 1.0 - e.clouds;
    let cover = ((cloud - thr) / 0.12).clamp(0.0, 1.0);
    for (c, cv) in col.iter_mut().zip([0.85, 0.86, 0.9]) {
        *c = *c * (1.0 - cover) + cv * cover;
    }
    col
}

fn lattice(i: i64, j: i64, k: i64, seed: u64) -> f64 {
    let h = splitmix64(
        seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
            ^ (k as u64).wrapping_mul(0x1656_67B1_9E37_79F9),
    );
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// 3-D value noise in [0, 1].
pub(crate) fn value_noise(p: &Vector3<f64>, seed: u64) -> f64 {
    let f = p.map(f64::floor);
    let t = p - f;
    let s = t.map(|x| x * x * (3.0 - 2.0 * x));
    let (i, j, k) = (f.x as i64, f.y as i64, f.z as i64);
    let mut acc = 0.0;
    for dz in 0..2 {
        for dy in 0..2 {
            for dx in 0..2 {
                let wx = if dx == 0 { 1.0 - s.x } else { s.x };
                let wy = if dy == 0 { 1.0 - s.y } else { s.y };
                let wz = if dz == 0 { 1.0 - s.z } else { s.z };
                acc += wx * wy * wz * lattice(i + dx, j + dy, k + dz, seed);
            }
        }
    }
    acc
}

/// Fractal sum of `octaves` value noises, normalised to [0, 1].
pub(crate) fn fbm(p: &Vector3<f64>, seed: u64, octaves: u32) -> f64 {
    let (mut sum, mut amp, mut norm, mut q) = (0.0, 1.0, 0.0, *p);
    for o in 0..octaves {
        sum += amp * value_noise(&q, seed.wrapping_add(o as u64));
        norm += amp;
        amp *= 0.5;
        q *= 2.03;
    }
    sum / norm
}
