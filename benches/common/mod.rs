//! Inputs shared by the benches: the synthetic 1920×1200 (SPEED+ size) frame and the model.
#![allow(dead_code)]

use std::path::PathBuf;

use gaussloc::msgs::{Header, Image, Time};

pub const W: u32 = 1920;
pub const H: u32 = 1200;

/// `GAUSSLOC_BENCH_MODEL`, else `default` (relative to the repository root).
pub fn model_path(default: &str) -> PathBuf {
    std::env::var_os("GAUSSLOC_BENCH_MODEL")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(default))
}

/// The test fixture model: a 64×48 box filter (near-zero network cost).
pub const FIXTURE_MODEL: &str = "tests/fixtures/models/gray_letterbox.onnx";

/// A W×H mono8 frame: a Gaussian blob of standard deviations (`sx`, `sy`) px at (`cx`, `cy`)
/// over 3-bit xorshift noise.
pub fn blob_frame(cx: f32, cy: f32, sx: f32, sy: f32) -> Image {
    let mut data = Vec::with_capacity((W * H) as usize);
    let mut rng = 0x2545_f491_u32;
    for y in 0..H {
        for x in 0..W {
            rng ^= rng << 13;
            rng ^= rng >> 17;
            rng ^= rng << 5;
            let (dx, dy) = ((x as f32 - cx) / sx, (y as f32 - cy) / sy);
            let v = 20.0 + 200.0 * (-(dx * dx + dy * dy)).exp() + (rng % 8) as f32;
            data.push(v as u8);
        }
    }
    Image::mono8(Header::new(Time::new(1, 0), "camera_optical"), W, H, data)
}

/// The standard bench frame (blob at (1100, 500), σ = 300 × 180 px).
pub fn frame() -> Image {
    blob_frame(1100.0, 500.0, 300.0, 180.0)
}

/// An rgb8 version of a mono8 frame (distinct channels).
pub fn rgb(img: &Image) -> Image {
    let data = img
        .data
        .iter()
        .flat_map(|&v| [v, v / 2 + 10, 255 - v])
        .collect();
    Image::rgb8(img.header.clone(), img.width, img.height, data)
}
