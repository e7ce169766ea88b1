//! Image → network input tensor: validation, decoding, resampling and normalisation.
//!
//! [`ImageView`] is a checked view of raw pixels (`sensor_msgs/Image` or a decoded
//! `CompressedImage`): every size is validated **before** anything is allocated. [`Preprocessor`]
//! writes the network input straight into a reusable `f32` buffer (planar `C·H·W`), in one
//! separable pass over the source with one row of scratch: for each network row the vertical
//! filter sums the source rows it covers (raw samples, straight from the message's bytes), that
//! row is converted to the network's colour model (gray or RGB; no intermediate RGB image for
//! mono input), and the horizontal filter writes the normalised values
//! `x = (p · pixel_scale − mean[c]) / std[c]`.
//!
//! # Resampling
//!
//! The map is [`NetTransform`]'s: network pixel `x_net` samples the source at
//! `x_src = (x_net + ½ − o)/s − ½` (content of size `round(s·W)` at offset `o`; letterbox padding
//! is pixel value 0, normalised like any pixel, i.e. `−mean/std`). The filter is bilinear — a
//! triangle of support 1 when enlarging — widened to support `1/s` when shrinking, so that a
//! downscale averages every source pixel instead of aliasing. This is PIL's `Image.BILINEAR`
//! resize, which the training pipeline uses; windows are clipped to the image and renormalised
//! at its borders. Unlike PIL, intermediate values are kept in `f32` (PIL rounds to 8 bits after
//! each pass), so the two differ by at most about one grey level.
//!
//! Pixel values are in 8-bit units: `mono16` values are divided by 257 (65535 → 255); colour to
//! gray is the luma `0.299 R + 0.587 G + 0.114 B`; alpha is ignored.

use std::io::Cursor;

use image::{ColorType, ImageDecoder};
use multiversion::multiversion;

use crate::inference::{ColorMode, ModelSpec};
use crate::msgs::{CompressedImage, Image};
use crate::transform::{NetTransform, ResizeMode, TransformError};

/// Largest accepted image side, px.
pub const MAX_IMAGE_SIDE: u32 = 16384;
/// Largest accepted image area, pixels (256 MPixel).
pub const MAX_IMAGE_PIXELS: u64 = 256 << 20;
/// Most bytes a PNG whose decoder expands its pixels (a palette to RGB or RGBA, 1, 2 or 4 bits
/// to 8) may decode to: 256 MiB. The compression bound ([`MAX_PIXEL_BYTES_PER_BYTE`])
/// applies to what a PNG stores, and a 1-bit palette PNG with transparency expands 32× on
/// decoding (to RGBA8): a 33 KB file declaring 16384² px would have been decoded into a
/// gigabyte. A PNG stored at 8 or 16 bits per sample, and any JPEG, decodes to what it stores
/// and is bounded by the image-size limits alone, as a raw `Image` is.
pub const MAX_DECODED_BYTES: u64 = 256 << 20;

/// Why an image could not be turned into a network input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PreprocessError {
    /// `sensor_msgs/Image.encoding` is not one this node reads.
    #[error(
        "unsupported image encoding {0:?} (supported: mono8, mono16, rgb8, bgr8, rgba8, bgra8, and OpenCV's 8UC1, 16UC1, 8UC3 as bgr8, 8UC4 as bgra8)"
    )]
    UnknownEncoding(String),
    /// Zero or absurd dimensions.
    #[error("image size {width}×{height} is {reason}")]
    Dimensions {
        /// Width, px.
        width: u32,
        /// Height, px.
        height: u32,
        /// What is wrong.
        reason: &'static str,
    },
    /// `step` is smaller than a row of pixels.
    #[error("image step {step} is smaller than width {width} × {bytes_per_pixel} bytes per pixel")]
    StepTooSmall {
        /// The row stride given, bytes.
        step: u64,
        /// Width, px.
        width: u32,
        /// Bytes per pixel of the encoding.
        bytes_per_pixel: usize,
    },
    /// `data` is shorter than `step × height`.
    #[error("image data has {len} bytes, expected step × height = {expected}")]
    DataTooShort {
        /// Bytes present.
        len: usize,
        /// Bytes needed.
        expected: u64,
    },
    /// `CompressedImage.format` names no format this node decodes.
    #[error("unsupported compressed image format {0:?} (supported: jpeg, png)")]
    UnknownCompressedFormat(String),
    /// The compressed data declares more pixels than it could hold.
    #[error(
        "{format} image declares {width}×{height} px in {len} bytes, more than any {format} encoder compresses (at most {MAX_PIXEL_BYTES_PER_BYTE} bytes of pixels per byte): corrupt or forged"
    )]
    ImplausibleSize {
        /// "jpeg" or "png".
        format: &'static str,
        /// Declared width, px.
        width: u32,
        /// Declared height, px.
        height: u32,
        /// Bytes of compressed data.
        len: usize,
    },
    /// The compressed data is corrupt.
    #[error("cannot decode {format} image: {detail}")]
    Decode {
        /// "jpeg" or "png".
        format: &'static str,
        /// The decoder's message.
        detail: String,
    },
    /// The decoded image has a pixel type this node does not read.
    #[error("decoded image has unsupported pixel type {0}")]
    UnsupportedPixelType(String),
    /// The network transform could not be built.
    #[error(transparent)]
    Transform(#[from] TransformError),
}

/// The raw pixel layouts read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PixelFormat {
    /// 8-bit gray.
    Mono8,
    /// 16-bit gray, in the given byte order.
    Mono16 {
        /// Big-endian samples.
        big_endian: bool,
    },
    /// 8-bit gray + alpha (decoded PNGs only).
    MonoAlpha8,
    /// 8-bit R, G, B.
    Rgb8,
    /// 8-bit B, G, R.
    Bgr8,
    /// 8-bit R, G, B, A.
    Rgba8,
    /// 8-bit B, G, R, A.
    Bgra8,
}

impl PixelFormat {
    /// The format of a `sensor_msgs/Image` encoding (`is_bigendian` matters for `mono16` only).
    pub fn from_encoding(encoding: &str, is_bigendian: u8) -> Result<Self, PreprocessError> {
        Ok(match encoding {
            "mono8" | "8UC1" => Self::Mono8,
            "mono16" | "16UC1" => Self::Mono16 {
                big_endian: is_bigendian != 0,
            },
            "rgb8" => Self::Rgb8,
            "bgr8" | "8UC3" => Self::Bgr8,
            "rgba8" => Self::Rgba8,
            "bgra8" | "8UC4" => Self::Bgra8,
            other => return Err(PreprocessError::UnknownEncoding(other.to_string())),
        })
    }

    /// Bytes per pixel.
    pub const fn bytes_per_pixel(self) -> usize {
        match self {
            Self::Mono8 => 1,
            Self::Mono16 { .. } | Self::MonoAlpha8 => 2,
            Self::Rgb8 | Self::Bgr8 => 3,
            Self::Rgba8 | Self::Bgra8 => 4,
        }
    }

    /// Whether the pixels are gray.
    pub const fn is_mono(self) -> bool {
        matches!(self, Self::Mono8 | Self::Mono16 { .. } | Self::MonoAlpha8)
    }
}

/// Checks an image size against zero and the limits.
pub fn check_dimensions(width: u32, height: u32) -> Result<(), PreprocessError> {
    let err = |reason| {
        Err(PreprocessError::Dimensions {
            width,
            height,
            reason,
        })
    };
    if width == 0 || height == 0 {
        return err("empty");
    }
    if width > MAX_IMAGE_SIDE || height > MAX_IMAGE_SIDE {
        return err("too large (a side exceeds 16384 px)");
    }
    if u64::from(width) * u64::from(height) > MAX_IMAGE_PIXELS {
        return err("too large (more than 256 MPixel)");
    }
    Ok(())
}

/// A validated view of raw pixels: row `y` starts at byte `y·step`.
#[derive(Debug, Clone, Copy)]
pub struct ImageView<'a> {
    data: &'a [u8],
    width: u32,
    height: u32,
    step: usize,
    format: PixelFormat,
}

impl<'a> ImageView<'a> {
    /// Checks sizes: non-zero and within the limits, `step ≥ width · bytes_per_pixel`,
    /// `data.len() ≥ step · height`.
    pub fn new(
        data: &'a [u8],
        width: u32,
        height: u32,
        step: u64,
        format: PixelFormat,
    ) -> Result<Self, PreprocessError> {
        check_dimensions(width, height)?;
        let bpp = format.bytes_per_pixel();
        if step < u64::from(width) * bpp as u64 {
            return Err(PreprocessError::StepTooSmall {
                step,
                width,
                bytes_per_pixel: bpp,
            });
        }
        let expected = step.saturating_mul(u64::from(height));
        if (data.len() as u64) < expected {
            return Err(PreprocessError::DataTooShort {
                len: data.len(),
                expected,
            });
        }
        Ok(Self {
            data,
            width,
            height,
            step: step as usize,
            format,
        })
    }

    /// A view of a `sensor_msgs/Image`.
    pub fn from_image(img: &'a Image) -> Result<Self, PreprocessError> {
        let format = PixelFormat::from_encoding(&img.encoding, img.is_bigendian)?;
        Self::new(
            &img.data,
            img.width,
            img.height,
            u64::from(img.step),
            format,
        )
    }

    /// Width, px.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height, px.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// Pixel format.
    pub fn format(&self) -> PixelFormat {
        self.format
    }

    /// Row `y`'s pixel bytes (`width · bytes_per_pixel`).
    pub fn row(&self, y: u32) -> &'a [u8] {
        let start = y as usize * self.step;
        &self.data[start..start + self.width as usize * self.format.bytes_per_pixel()]
    }

    /// The pixel at `(x, y)` as 8-bit-unit RGB (gray replicated).
    pub fn rgb(&self, x: u32, y: u32) -> [f32; 3] {
        let bpp = self.format.bytes_per_pixel();
        let bytes = &self.row(y)[x as usize * bpp..(x as usize + 1) * bpp];
        let mut samples = [0.0f32; 4];
        let spp = samples_per_pixel(self.format);
        accumulate_row(bytes, self.format, 1.0, &mut samples[..spp]);
        let mut px = [0.0f32; 3];
        samples_to_rgb(&samples[..spp], self.format, &mut px);
        px
    }
}

/// A decoded compressed image (owns its pixels; the buffer is reused across calls).
#[derive(Debug, Default, Clone)]
pub struct Decoder {
    buf: Vec<u8>,
    width: u32,
    height: u32,
    format: Option<PixelFormat>,
}

/// The most bytes of stored pixels one byte of PNG or JPEG data can stand for (plus
/// 64 KiB of headroom for tiny images): deflate's limit is about 1032:1 (a 258-byte match in ~2 bits), and
/// JPEG's is lower (at least ~2 bits per 8×8 block and component). A header that claims more —
/// a 57-byte PNG declaring 16384² RGBA pixels — would have the decoder allocate and fill a
/// gigabyte for nothing, so it is refused before any allocation.
pub const MAX_PIXEL_BYTES_PER_BYTE: u64 = 1200;
/// Headroom of [`MAX_PIXEL_BYTES_PER_BYTE`] for tiny images (headers, per-row filter bytes).
const DECODE_SLACK_BYTES: u64 = 1 << 16;

/// The bytes of pixels a PNG stores before its decoder expands them (to 8 bits per sample, a
/// palette to RGB, a transparency chunk to an alpha channel), from its header: what the
/// compression bound applies to. `None` if the header cannot be read (the decoder then says
/// why).
fn png_stored_bytes(data: &[u8]) -> Option<u64> {
    // Signature (8 bytes), then IHDR: length, "IHDR", width, height, bit depth, colour type.
    let ihdr = data.get(8..26)?;
    if &ihdr[4..8] != b"IHDR" {
        return None;
    }
    let be = |b: &[u8]| u64::from(u32::from_be_bytes([b[0], b[1], b[2], b[3]]));
    let (w, h) = (be(&ihdr[8..12]), be(&ihdr[12..16]));
    let samples = match ihdr[17] {
        0 | 3 => 1, // gray, palette index
        2 => 3,     // RGB
        4 => 2,     // gray + alpha
        6 => 4,     // RGBA
        _ => return None,
    };
    let bits_per_pixel = u64::from(ihdr[16]) * samples;
    // Each row: its filter byte and its packed pixels. (Saturating: the size limits are
    // checked after this, and a forged header may declare 2³² − 1 px.)
    Some(h.saturating_mul(1 + w.saturating_mul(bits_per_pixel).div_ceil(8)))
}

/// Whether JPEG data holds its end-of-image marker `FF D9` within its last
/// [`JPEG_TRAILER_BYTES`] (padding or a few bytes of trailer after it, which some drivers add,
/// allowed). The `image` crate's JPEG decoder fills a cut-off scan in and reports success, so a
/// frame cut short in transit would give an ellipse from invented pixels; this catches that
/// (the entropy-coded data cannot hold `FF D9`: a 0xFF there is followed by 0x00). A stream
/// that omits the marker altogether (some MJPEG cameras) is refused with it. Fill bytes after
/// the marker (`00` or `FF`: a UVC / V4L2 driver that publishes its whole buffer, kilobytes
/// of it) are not counted in that distance; they cannot make a cut-off scan look complete
/// (what ends the scan is still looked for before them).
fn jpeg_is_complete(data: &[u8]) -> bool {
    let end = data
        .iter()
        .rposition(|&b| b != 0x00 && b != 0xFF)
        .map_or(0, |i| i + 1);
    let data = &data[..end];
    let tail = &data[data.len().saturating_sub(JPEG_TRAILER_BYTES)..];
    tail.windows(2).any(|w| w == [0xFF, 0xD9])
}

/// How far before the end of JPEG data its end-of-image marker may be.
const JPEG_TRAILER_BYTES: usize = 1024;

/// The compressed format named by `CompressedImage.format`, else sniffed from the data.
fn compressed_format(msg: &CompressedImage) -> Result<image::ImageFormat, PreprocessError> {
    let f = msg.format.to_ascii_lowercase();
    if f.contains("png") {
        return Ok(image::ImageFormat::Png);
    }
    if f.contains("jpeg") || f.contains("jpg") {
        return Ok(image::ImageFormat::Jpeg);
    }
    if f.trim().is_empty() {
        if msg.data.starts_with(b"\x89PNG") {
            return Ok(image::ImageFormat::Png);
        }
        if msg.data.starts_with(&[0xFF, 0xD8, 0xFF]) {
            return Ok(image::ImageFormat::Jpeg);
        }
    }
    Err(PreprocessError::UnknownCompressedFormat(msg.format.clone()))
}

impl Decoder {
    /// A decoder with an empty buffer.
    pub fn new() -> Self {
        Self::default()
    }

    /// Decodes a JPEG or PNG `CompressedImage`. The header is read first and the size checked
    /// before the pixel buffer is (re)allocated.
    pub fn decode(&mut self, msg: &CompressedImage) -> Result<ImageView<'_>, PreprocessError> {
        let format = compressed_format(msg)?;
        let name = if format == image::ImageFormat::Png {
            "png"
        } else {
            "jpeg"
        };
        let err = |e: image::ImageError| PreprocessError::Decode {
            format: name,
            detail: e.to_string(),
        };
        if format == image::ImageFormat::Jpeg && !jpeg_is_complete(&msg.data) {
            return Err(PreprocessError::Decode {
                format: name,
                detail: "no end-of-image marker (FF D9): the data is cut short".into(),
            });
        }
        let cursor = Cursor::new(msg.data.as_slice());
        let mut limits = image::Limits::default();
        limits.max_image_width = Some(MAX_IMAGE_SIDE);
        limits.max_image_height = Some(MAX_IMAGE_SIDE);
        limits.max_alloc = Some(MAX_IMAGE_PIXELS * 8);
        self.format = None;
        let (w, h, color) = match format {
            image::ImageFormat::Png => {
                let mut d = image::codecs::png::PngDecoder::new(cursor).map_err(err)?;
                d.set_limits(limits).map_err(err)?;
                let stored = png_stored_bytes(&msg.data);
                self.read(d, (name, msg.data.len(), stored), err)?
            }
            _ => {
                let mut d = image::codecs::jpeg::JpegDecoder::new(cursor).map_err(err)?;
                d.set_limits(limits).map_err(err)?;
                self.read(d, (name, msg.data.len(), None), err)?
            }
        };
        let pf = match color {
            ColorType::L8 => PixelFormat::Mono8,
            ColorType::L16 => PixelFormat::Mono16 {
                big_endian: cfg!(target_endian = "big"),
            },
            ColorType::La8 => PixelFormat::MonoAlpha8,
            ColorType::Rgb8 => PixelFormat::Rgb8,
            ColorType::Rgba8 => PixelFormat::Rgba8,
            other => return Err(PreprocessError::UnsupportedPixelType(format!("{other:?}"))),
        };
        self.width = w;
        self.height = h;
        self.format = Some(pf);
        ImageView::new(
            &self.buf,
            w,
            h,
            u64::from(w) * pf.bytes_per_pixel() as u64,
            pf,
        )
    }

    /// Reads `d`'s pixels into the buffer; `(format, len, stored)`: the compressed data's
    /// format name and length, against which the declared size is checked first, and the bytes
    /// the format stores before decoding expands them (`None`: the decoded size).
    fn read<D: ImageDecoder>(
        &mut self,
        d: D,
        (format, len, stored): (&'static str, usize, Option<u64>),
        err: impl Fn(image::ImageError) -> PreprocessError,
    ) -> Result<(u32, u32, ColorType), PreprocessError> {
        let (w, h) = d.dimensions();
        check_dimensions(w, h)?;
        let color = d.color_type();
        if !matches!(
            color,
            ColorType::L8 | ColorType::L16 | ColorType::La8 | ColorType::Rgb8 | ColorType::Rgba8
        ) {
            return Err(PreprocessError::UnsupportedPixelType(format!("{color:?}")));
        }
        let total = d.total_bytes();
        let plausible = (len as u64)
            .saturating_mul(MAX_PIXEL_BYTES_PER_BYTE)
            .saturating_add(DECODE_SLACK_BYTES);
        if stored.unwrap_or(total) > plausible {
            return Err(PreprocessError::ImplausibleSize {
                format,
                width: w,
                height: h,
                len,
            });
        }
        if stored.is_some_and(|stored| total > stored) && total > MAX_DECODED_BYTES {
            return Err(PreprocessError::Dimensions {
                width: w,
                height: h,
                reason: "too large to decode (its palette or low bit depth expands to more than \
                         256 MiB of pixels)",
            });
        }
        let total = usize::try_from(total).map_err(|_| PreprocessError::Dimensions {
            width: w,
            height: h,
            reason: "too large",
        })?;
        self.buf.clear();
        // A buffer grown for a much larger frame is given back, so that one large image does
        // not hold its memory for the node's lifetime.
        if self.buf.capacity() > 2 * total.max(1 << 20) {
            self.buf.shrink_to(total);
        }
        self.buf.resize(total, 0);
        d.read_image(&mut self.buf).map_err(err)?;
        Ok((w, h, color))
    }
}

/// Filter taps of one axis: output `i` reads `len[i]` inputs from `start[i]` with weights
/// `weights[i·stride ..]`.
#[derive(Debug, Clone, Default)]
struct Taps {
    start: Vec<u32>,
    len: Vec<u32>,
    weights: Vec<f32>,
    stride: usize,
}

/// PIL's `precompute_coeffs` with the bilinear (triangle) filter: `n_out` samples of an axis of
/// `n_in` pixels.
fn taps(n_in: u32, n_out: u32) -> Taps {
    let scale = n_in as f64 / n_out as f64;
    let filterscale = scale.max(1.0);
    let support = filterscale; // the triangle's support is 1
    // Rounded up to whole lanes of the horizontal pass, whose dot products run over zero-padded
    // taps (see `horizontal_pass`); the padding weights stay 0.
    let stride = ((support.ceil() as usize) * 2 + 1).next_multiple_of(LANES);
    let ss = 1.0 / filterscale;
    let mut t = Taps {
        start: Vec::with_capacity(n_out as usize),
        len: Vec::with_capacity(n_out as usize),
        weights: vec![0.0; stride * n_out as usize],
        stride,
    };
    let mut w = vec![0.0f64; stride];
    for i in 0..n_out as usize {
        let center = (i as f64 + 0.5) * scale;
        // C casts truncate toward zero, like PIL's `(int)`.
        let xmin = ((center - support + 0.5) as i64).max(0);
        let xmax = ((center + support + 0.5) as i64).min(n_in as i64);
        let n = (xmax - xmin).clamp(0, stride as i64) as usize;
        let mut sum = 0.0;
        for (k, wk) in w.iter_mut().enumerate().take(n) {
            let d = ((k as i64 + xmin) as f64 - center + 0.5) * ss;
            let v = (1.0 - d.abs()).max(0.0);
            *wk = v;
            sum += v;
        }
        // Drop zero-weight taps at either end (e.g. the second tap of an identity resize).
        let first = w[..n].iter().position(|&v| v > 0.0).unwrap_or(0);
        let last = w[..n]
            .iter()
            .rposition(|&v| v > 0.0)
            .map_or(first, |l| l + 1);
        let row = &mut t.weights[i * stride..i * stride + (last - first)];
        for (dst, &v) in row.iter_mut().zip(&w[first..last]) {
            *dst = if sum > 0.0 { (v / sum) as f32 } else { 0.0 };
        }
        t.start.push((xmin as usize + first) as u32);
        t.len.push((last - first) as u32);
    }
    t
}

/// Samples per pixel of a raw format as [`accumulate_row`] sees it: one per byte, except
/// `mono16` (one per 16-bit value).
const fn samples_per_pixel(format: PixelFormat) -> usize {
    match format {
        PixelFormat::Mono16 { .. } => 1,
        f => f.bytes_per_pixel(),
    }
}

/// `acc += w · samples(row)`, the samples in raw byte order (`mono16` decoded to its value).
///
/// This is the vertical filter's inner loop: one weight over a contiguous row, which the
/// compiler vectorises. Filtering the raw samples before the colour conversion is exact because
/// the conversion is linear.
#[inline]
fn accumulate_row(row: &[u8], format: PixelFormat, w: f32, acc: &mut [f32]) {
    match format {
        PixelFormat::Mono16 { big_endian } => {
            for (a, p) in acc.iter_mut().zip(row.chunks_exact(2)) {
                let v = if big_endian {
                    u16::from_be_bytes([p[0], p[1]])
                } else {
                    u16::from_le_bytes([p[0], p[1]])
                };
                *a += w * f32::from(v);
            }
        }
        _ => {
            for (a, &p) in acc.iter_mut().zip(row) {
                *a += w * f32::from(p);
            }
        }
    }
}

/// [`accumulate_row`] for four rows of 8-bit samples at once: a quarter of the accumulator's
/// loads and stores.
#[inline]
fn accumulate_rows4(rows: [&[u8]; 4], w: [f32; 4], acc: &mut [f32]) {
    let [r0, r1, r2, r3] = rows;
    for ((((a, &p0), &p1), &p2), &p3) in acc.iter_mut().zip(r0).zip(r1).zip(r2).zip(r3) {
        *a += w[0] * f32::from(p0)
            + w[1] * f32::from(p1)
            + w[2] * f32::from(p2)
            + w[3] * f32::from(p3);
    }
}

/// `acc = Σ_k weights[k] · samples(row start + k)`: one network row's vertical filter.
///
/// This is most of the pre-processing's time, bound by the u8 → f32 conversions, which SSE2 (the
/// x86-64 baseline) does in four instructions per four samples; it is compiled for AVX-512,
/// AVX2 and SSE4.1 too, the best one picked at run time (`multiversion`). The versions round identically
/// — separate multiply and add, never fused, in the same order per element — so outputs do not
/// depend on the CPU.
#[multiversion(targets("x86_64+avx512f+avx512bw", "x86_64+avx2", "x86_64+sse4.1"))]
fn vertical_sum(img: &ImageView<'_>, start: u32, weights: &[f32], acc: &mut [f32]) {
    acc.fill(0.0);
    let row = |k: usize| img.row(start + k as u32);
    let mut k = 0;
    if !matches!(img.format, PixelFormat::Mono16 { .. }) {
        while k + 4 <= weights.len() {
            let w = [weights[k], weights[k + 1], weights[k + 2], weights[k + 3]];
            accumulate_rows4([row(k), row(k + 1), row(k + 2), row(k + 3)], w, acc);
            k += 4;
        }
    }
    for (k, &w) in weights.iter().enumerate().skip(k) {
        accumulate_row(row(k), img.format, w, acc);
    }
}

/// Lanes of the horizontal pass's dot products (and the padding of its taps and rows).
const LANES: usize = 8;

/// The horizontal filter of one row: `out[x] = Σ_k w[x,k] · row[start[x] + k]` for each network
/// column, each a fixed-order eight-lane dot product over whole lanes of taps.
///
/// Why not a plain loop over each output's `len` taps (≈ 2 × the scale factor: 15–16 at 7.5×):
/// its trip count varies per output, so it compiled to one serial chain of scalar adds and was
/// ≈ 40 % of the pre-processing. Here `taps.weights` is zero beyond `len` up to whole lanes and
/// `row` carries `LANES` zeros past its end, so every output is `⌈len/8⌉` vector multiply-adds
/// with no remainder loop. Each lane is a separate multiply and add (never fused) in the same
/// order and the lanes are combined in a fixed tree, so the result does not depend on which
/// of the versions (AVX-512, AVX2, SSE4.1, baseline; picked at run time) runs.
#[multiversion(targets("x86_64+avx512f+avx512bw", "x86_64+avx2", "x86_64+sse4.1"))]
fn horizontal_pass(row: &[f32], taps: &Taps, out: &mut [f32]) {
    for (xo, o) in out.iter_mut().enumerate() {
        let s = taps.start[xo] as usize;
        let n = (taps.len[xo] as usize).div_ceil(LANES) * LANES;
        let w = &taps.weights[xo * taps.stride..][..n];
        let x = &row[s..s + n];
        let mut lanes = [0.0f32; LANES];
        for (wc, xc) in w.chunks_exact(LANES).zip(x.chunks_exact(LANES)) {
            for i in 0..LANES {
                lanes[i] += wc[i] * xc[i];
            }
        }
        *o = ((lanes[0] + lanes[4]) + (lanes[1] + lanes[5]))
            + ((lanes[2] + lanes[6]) + (lanes[3] + lanes[7]));
    }
}

/// Converts raw samples (as [`accumulate_row`] sums them) to 8-bit-unit gray, one per pixel.
#[inline]
fn samples_to_gray(samples: &[f32], format: PixelFormat, out: &mut [f32]) {
    const R: f32 = 0.299;
    const G: f32 = 0.587;
    const B: f32 = 0.114;
    let px = |spp: usize| samples.chunks_exact(spp);
    match format {
        PixelFormat::Mono8 => out.copy_from_slice(&samples[..out.len()]),
        PixelFormat::Mono16 { .. } => {
            for (o, &v) in out.iter_mut().zip(samples) {
                *o = v / 257.0;
            }
        }
        PixelFormat::MonoAlpha8 => {
            for (o, p) in out.iter_mut().zip(px(2)) {
                *o = p[0];
            }
        }
        PixelFormat::Rgb8 | PixelFormat::Rgba8 => {
            for (o, p) in out.iter_mut().zip(px(format.bytes_per_pixel())) {
                *o = R * p[0] + G * p[1] + B * p[2];
            }
        }
        PixelFormat::Bgr8 | PixelFormat::Bgra8 => {
            for (o, p) in out.iter_mut().zip(px(format.bytes_per_pixel())) {
                *o = R * p[2] + G * p[1] + B * p[0];
            }
        }
    }
}

/// Converts raw samples to interleaved 8-bit-unit R, G, B (`out.len() == 3 · pixels`); gray
/// formats are replicated.
#[inline]
fn samples_to_rgb(samples: &[f32], format: PixelFormat, out: &mut [f32]) {
    if format.is_mono() {
        let spp = samples_per_pixel(format);
        for (o, p) in out.chunks_exact_mut(3).zip(samples.chunks_exact(spp)) {
            let mut g = [0.0f32];
            samples_to_gray(&p[..spp.min(2)], format, &mut g);
            o.fill(g[0]);
        }
        return;
    }
    let (ri, gi, bi) = match format {
        PixelFormat::Bgr8 | PixelFormat::Bgra8 => (2, 1, 0),
        _ => (0, 1, 2),
    };
    for (o, p) in out
        .chunks_exact_mut(3)
        .zip(samples.chunks_exact(format.bytes_per_pixel()))
    {
        o[0] = p[ri];
        o[1] = p[gi];
        o[2] = p[bi];
    }
}

/// The resampling plan for one source size.
#[derive(Debug, Clone)]
struct Plan {
    transform: NetTransform,
    x: Taps,
    y: Taps,
}

/// Writes network inputs for one model (see the module documentation).
#[derive(Debug, Clone)]
pub struct Preprocessor {
    net: (u32, u32),
    mode: ResizeMode,
    color: ColorMode,
    /// `x = p·gain[c] + bias[c]`.
    gain: Vec<f32>,
    bias: Vec<f32>,
    plan: Option<Plan>,
    /// One output row's vertical sum, raw samples of the full source width (and `LANES`
    /// zeros past it: for `mono8` this is the gray row the horizontal pass reads).
    acc: Vec<f32>,
    /// The same row in working channels (gray or RGB; gray with `LANES` zeros past it).
    row: Vec<f32>,
    /// One output row of the gray horizontal pass, before the normalisation.
    filtered: Vec<f32>,
}

impl Preprocessor {
    /// A pre-processor for a model; `resize` overrides the model's resize mode.
    pub fn new(spec: &ModelSpec, resize: Option<ResizeMode>) -> Self {
        Self::with_params(
            (spec.width, spec.height),
            resize.unwrap_or(spec.resize),
            spec.color,
            spec.pixel_scale,
            &spec.mean,
            &spec.std,
        )
    }

    /// A pre-processor from explicit parameters (`mean`/`std` one per channel of `color`; a
    /// single value is used for every channel).
    pub fn with_params(
        net: (u32, u32),
        mode: ResizeMode,
        color: ColorMode,
        pixel_scale: f32,
        mean: &[f32],
        std: &[f32],
    ) -> Self {
        let n = match color {
            ColorMode::Gray => 1,
            ColorMode::Rgb => 3,
        };
        // One value per channel: a single value is broadcast; missing ones default to the
        // last given (or mean 0, std 1), so that no input can index out of range.
        let per_channel = |v: &[f32], default: f32| -> Vec<f32> {
            (0..n)
                .map(|c| v.get(c).or(v.last()).copied().unwrap_or(default))
                .collect()
        };
        let (mean, std) = (per_channel(mean, 0.0), per_channel(std, 1.0));
        let gain = std.iter().map(|s| pixel_scale / s).collect();
        let bias = mean.iter().zip(&std).map(|(m, s)| -m / s).collect();
        Self {
            net,
            mode,
            color,
            gain,
            bias,
            plan: None,
            acc: Vec::new(),
            row: Vec::new(),
            filtered: Vec::new(),
        }
    }

    /// The resize mode in use.
    pub fn mode(&self) -> ResizeMode {
        self.mode
    }

    /// Network input size.
    pub fn net_size(&self) -> (u32, u32) {
        self.net
    }

    fn channels(&self) -> usize {
        match self.color {
            ColorMode::Gray => 1,
            ColorMode::Rgb => 3,
        }
    }

    fn plan_for(&mut self, source: (u32, u32)) -> Result<&Plan, PreprocessError> {
        let stale = self
            .plan
            .as_ref()
            .is_none_or(|p| p.transform.source != source);
        if stale {
            let transform = NetTransform::new(source, self.net, self.mode)?;
            let x = taps(source.0, transform.content.0);
            let y = taps(source.1, transform.content.1);
            self.plan = Some(Plan { transform, x, y });
        }
        Ok(self.plan.as_ref().expect("plan set above"))
    }

    /// Writes the network input for `img` into `out` (resized to `C·H·W`) and returns the
    /// source → network transform used.
    pub fn run(
        &mut self,
        img: &ImageView<'_>,
        out: &mut Vec<f32>,
    ) -> Result<NetTransform, PreprocessError> {
        let (nw, nh) = (self.net.0 as usize, self.net.1 as usize);
        let channels = self.channels();
        // Working channels: 1 for gray models and for mono sources (replicated at the end).
        let wc = if self.color == ColorMode::Gray || img.format.is_mono() {
            1
        } else {
            3
        };
        self.plan_for((img.width, img.height))?;
        let plan = self.plan.as_ref().expect("plan set above");
        let (cw, ch) = (
            plan.transform.content.0 as usize,
            plan.transform.content.1 as usize,
        );
        let (ox, oy) = (
            plan.transform.offset.0 as usize,
            plan.transform.offset.1 as usize,
        );
        let width = img.width as usize;
        let spp = samples_per_pixel(img.format);

        // Padding: pixel value 0, normalised.
        out.clear();
        out.resize(channels * nw * nh, 0.0);
        for (c, plane) in out.chunks_exact_mut(nw * nh).enumerate() {
            plane.fill(self.bias[c]);
        }

        // Vertical pass first: each output row is a weighted sum of whole source rows (long,
        // contiguous, vectorised loops), taken over the raw samples; only then the colour
        // conversion and the horizontal pass, which run on `content height` rows instead of
        // every source row. (PIL filters horizontally first; the order changes only f32
        // rounding.)
        // The padding past each row is 0 (a resize can leave an earlier frame's values there)
        // and stays 0: `vertical_sum` and the colour conversions write only the first
        // `width · spp` (or `width · wc`) entries.
        self.acc.resize(width * spp + LANES, 0.0);
        self.acc[width * spp..].fill(0.0);
        self.row.resize(width * wc + LANES, 0.0);
        self.row[width * wc..].fill(0.0);
        self.filtered.resize(cw, 0.0);
        let (ty, tx) = (&plan.y, &plan.x);
        let plane_len = nw * nh;
        for yo in 0..ch {
            let n = ty.len[yo] as usize;
            let wy = &ty.weights[yo * ty.stride..yo * ty.stride + n];
            vertical_sum(img, ty.start[yo], wy, &mut self.acc[..width * spp]);
            let dst = (oy + yo) * nw + ox;
            if wc == 1 {
                // `mono8` samples are already gray: filter the vertical sum itself.
                let gray = if img.format == PixelFormat::Mono8 {
                    &self.acc[..]
                } else {
                    samples_to_gray(&self.acc, img.format, &mut self.row[..width]);
                    &self.row[..]
                };
                horizontal_pass(gray, tx, &mut self.filtered);
                for c in 0..channels {
                    let out = &mut out[c * plane_len + dst..][..cw];
                    let (gain, bias) = (self.gain[c], self.bias[c]);
                    for (o, &v) in out.iter_mut().zip(&self.filtered) {
                        *o = v * gain + bias;
                    }
                }
            } else {
                samples_to_rgb(&self.acc, img.format, &mut self.row[..width * 3]);
                for xo in 0..cw {
                    let s = tx.start[xo] as usize;
                    let n = tx.len[xo] as usize;
                    let wx = &tx.weights[xo * tx.stride..xo * tx.stride + n];
                    let mut acc = [0.0f32; 3];
                    for (a, p) in wx.iter().zip(self.row[s * 3..(s + n) * 3].chunks_exact(3)) {
                        acc[0] += a * p[0];
                        acc[1] += a * p[1];
                        acc[2] += a * p[2];
                    }
                    for (c, v) in acc.iter().enumerate().take(channels) {
                        out[c * plane_len + dst + xo] = v * self.gain[c] + self.bias[c];
                    }
                }
            }
        }
        Ok(plan.transform)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A buffer grown for one large frame shrinks back on the next small one.
    #[test]
    fn the_pixel_buffer_shrinks_after_a_large_frame() {
        use image::ImageEncoder;
        let png = |w: u32, h: u32| {
            let mut buf = Vec::new();
            image::codecs::png::PngEncoder::new(&mut buf)
                .write_image(
                    &vec![9u8; (w * h) as usize],
                    w,
                    h,
                    image::ExtendedColorType::L8,
                )
                .unwrap();
            CompressedImage {
                format: "png".into(),
                data: buf,
                ..Default::default()
            }
        };
        let mut d = Decoder::new();
        d.decode(&png(3000, 3000)).unwrap();
        assert!(d.buf.capacity() >= 9_000_000);
        d.decode(&png(480, 300)).unwrap();
        assert!(d.buf.capacity() < 1 << 21, "{}", d.buf.capacity());
        // Frames of about one size keep their buffer (no reallocation per frame).
        let before = d.buf.as_ptr();
        d.decode(&png(400, 300)).unwrap();
        assert_eq!(d.buf.as_ptr(), before);
    }

    #[test]
    fn taps_identity_and_halving() {
        let t = taps(4, 4);
        assert_eq!(t.start, vec![0, 1, 2, 3]);
        for i in 0..4 {
            assert_eq!(t.len[i], 1, "{i}");
            assert_eq!(t.weights[i * t.stride], 1.0);
        }
        // 4 → 2: output 0 is centred at source 0.5 (between pixels 0 and 1), support 2.
        let t = taps(4, 2);
        assert_eq!((t.start[0], t.len[0]), (0, 3));
        let w = &t.weights[0..3];
        let expect = [0.75 / 1.75, 0.75 / 1.75, 0.25 / 1.75];
        for (a, b) in w.iter().zip(expect) {
            assert!((a - b as f32).abs() < 1e-7);
        }
        // 2 → 4 (plain bilinear): output 1 samples x_src = (1 + ½)/2 − ½ = 0.25.
        let t = taps(2, 4);
        let (s, n) = (t.start[1] as usize, t.len[1] as usize);
        let w = &t.weights[t.stride..t.stride + n];
        let mut v = [0.0f32; 2];
        for (k, a) in w.iter().enumerate() {
            v[s + k] += a;
        }
        assert!(
            (v[0] - 0.75).abs() < 1e-7 && (v[1] - 0.25).abs() < 1e-7,
            "{v:?}"
        );
    }

    /// The resampling written out in f64 as a plain 2-D sum over the two tap tables:
    /// `out(c, y, x) = Σ_j Σ_i wy_j · wx_i · p_c(i, j) · gain + bias`, with PIL's order
    /// (horizontal, then vertical) and per-pixel colour conversion.
    fn reference(pre: &Preprocessor, img: &ImageView<'_>) -> Vec<f64> {
        let t = NetTransform::new((img.width(), img.height()), pre.net, pre.mode).unwrap();
        let (tx, ty) = (
            taps(img.width(), t.content.0),
            taps(img.height(), t.content.1),
        );
        let (nw, nh) = (pre.net.0 as usize, pre.net.1 as usize);
        let chans = pre.channels();
        let pixel = |x: u32, y: u32, c: usize| -> f64 {
            let [r, g, b] = img.rgb(x, y).map(f64::from);
            match pre.color {
                ColorMode::Rgb => [r, g, b][c],
                ColorMode::Gray if img.format().is_mono() => r,
                ColorMode::Gray => {
                    // Luma from the raw channels (img.rgb replicates gray; colour is R, G, B).
                    0.299 * r + 0.587 * g + 0.114 * b
                }
            }
        };
        let mut out: Vec<f64> = (0..chans * nw * nh)
            .map(|k| f64::from(pre.bias[k / (nw * nh)]))
            .collect();
        for yo in 0..t.content.1 as usize {
            for xo in 0..t.content.0 as usize {
                for c in 0..chans {
                    let mut acc = 0.0;
                    for j in 0..ty.len[yo] as usize {
                        let wy = f64::from(ty.weights[yo * ty.stride + j]);
                        let mut h = 0.0;
                        for i in 0..tx.len[xo] as usize {
                            let wx = f64::from(tx.weights[xo * tx.stride + i]);
                            h += wx * pixel(tx.start[xo] + i as u32, ty.start[yo] + j as u32, c);
                        }
                        acc += wy * h;
                    }
                    let k =
                        c * nw * nh + (t.offset.1 as usize + yo) * nw + t.offset.0 as usize + xo;
                    out[k] = acc * f64::from(pre.gain[c]) + f64::from(pre.bias[c]);
                }
            }
        }
        out
    }

    #[test]
    fn vertical_first_pass_equals_the_2d_reference() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let formats = [
            PixelFormat::Mono8,
            PixelFormat::Mono16 { big_endian: false },
            PixelFormat::Mono16 { big_endian: true },
            PixelFormat::MonoAlpha8,
            PixelFormat::Rgb8,
            PixelFormat::Bgr8,
            PixelFormat::Rgba8,
            PixelFormat::Bgra8,
        ];
        // Downscale (anisotropic), upscale, identity-ish; both resize modes; gray and RGB models.
        let sizes = [(97, 61), (13, 9), (64, 40), (200, 31)];
        for &format in &formats {
            for &(w, h) in &sizes {
                let step = w * format.bytes_per_pixel() as u32 + 3;
                let data: Vec<u8> = (0..step * h).map(|_| rng.random()).collect();
                let img = ImageView::new(&data, w, h, u64::from(step), format).unwrap();
                for mode in [ResizeMode::Stretch, ResizeMode::Letterbox] {
                    for color in [ColorMode::Gray, ColorMode::Rgb] {
                        let mut pre = Preprocessor::with_params(
                            (32, 20),
                            mode,
                            color,
                            1.0 / 255.0,
                            &[0.4, 0.5, 0.6],
                            &[0.2, 0.25, 0.3],
                        );
                        let mut out = Vec::new();
                        pre.run(&img, &mut out).unwrap();
                        let want = reference(&pre, &img);
                        assert_eq!(out.len(), want.len());
                        for (k, (a, b)) in out.iter().zip(&want).enumerate() {
                            assert!(
                                (f64::from(*a) - b).abs() < 2e-5,
                                "{format:?} {w}x{h} {mode:?} {color:?} [{k}]: {a} vs {b}"
                            );
                        }
                    }
                }
            }
        }
    }

    /// The dispatched (AVX2 / SSE4.1) vertical filter rounds exactly like the plain expression,
    /// bit for bit, so the network input does not depend on the CPU.
    #[test]
    fn vertical_sum_is_bitwise_the_scalar_expression() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let n = 1937; // not a multiple of any vector width
        let rows: Vec<Vec<u8>> = (0..4)
            .map(|_| (0..n).map(|_| rng.random()).collect())
            .collect();
        let w = [0.123_456_7f32, 0.3, 1.0 / 3.0, 0.05];
        // Rows 0..4 then 4 (a group of four and a single tap), through the dispatcher.
        let mut data = rows.concat();
        data.extend_from_slice(&rows[0]);
        let img = ImageView::new(&data, n as u32, 5, n as u64, PixelFormat::Mono8).unwrap();
        let w5 = [w[0], w[1], w[2], w[3], w[0]];
        let mut acc = vec![0.0f32; n];
        vertical_sum(&img, 0, &w5, &mut acc);
        for x in 0..n {
            let p = |r: usize| f32::from(rows[r][x]);
            let four = 0.0 + (w[0] * p(0) + w[1] * p(1) + w[2] * p(2) + w[3] * p(3));
            let want = four + w[0] * p(0);
            assert_eq!(acc[x].to_bits(), want.to_bits(), "x = {x}");
        }
    }

    /// The multiversioned horizontal pass gives, bit for bit, its scalar expression: per lane
    /// `Σ` over whole lanes of zero-padded taps in tap order, the lanes combined in the fixed
    /// tree. Run in a release build too (`scripts/test.sh`), where the vector versions are used.
    #[test]
    fn horizontal_pass_is_bitwise_the_scalar_expression() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
        // 1937 → 259 (7.48×: 15–16 taps, two lanes) and 1937 → 2003 (upsampling: one lane).
        for n_out in [259u32, 2003] {
            let n = 1937usize;
            let t = taps(n as u32, n_out);
            assert_eq!(t.stride % LANES, 0);
            let mut row: Vec<f32> = (0..n).map(|_| rng.random_range(0.0..255.0)).collect();
            row.resize(n + LANES, 0.0);
            let mut out = vec![0.0f32; n_out as usize];
            horizontal_pass(&row, &t, &mut out);
            for (xo, &got) in out.iter().enumerate() {
                let (s, len) = (t.start[xo] as usize, t.len[xo] as usize);
                let mut lanes = [0.0f32; LANES];
                for k in 0..len.div_ceil(LANES) * LANES {
                    lanes[k % LANES] += t.weights[xo * t.stride + k] * row[s + k];
                }
                let want = ((lanes[0] + lanes[4]) + (lanes[1] + lanes[5]))
                    + ((lanes[2] + lanes[6]) + (lanes[3] + lanes[7]));
                assert_eq!(got.to_bits(), want.to_bits(), "n_out = {n_out}, x = {xo}");
                // The padding taps are zero: the same sum as over the `len` taps alone.
                let plain: f64 = (0..len)
                    .map(|k| f64::from(t.weights[xo * t.stride + k]) * f64::from(row[s + k]))
                    .sum();
                assert!((f64::from(got) - plain).abs() <= 1e-4 * plain.abs().max(1.0));
            }
        }
    }
}
