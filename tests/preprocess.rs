//! Pre-processing of every encoding against hand computations, and every bad input.

use gaussloc::inference::ColorMode;
use gaussloc::msgs::{CompressedImage, Header, Image};
use gaussloc::preprocess::{Decoder, ImageView, PixelFormat, PreprocessError, Preprocessor};
use gaussloc::transform::ResizeMode;

const SCALE: f32 = 1.0 / 255.0;

fn gray_pre(net: (u32, u32), mode: ResizeMode) -> Preprocessor {
    Preprocessor::with_params(net, mode, ColorMode::Gray, SCALE, &[0.5], &[0.25])
}

fn rgb_pre(net: (u32, u32)) -> Preprocessor {
    Preprocessor::with_params(
        net,
        ResizeMode::Stretch,
        ColorMode::Rgb,
        SCALE,
        &[0.4, 0.5, 0.6],
        &[0.2, 0.25, 0.3],
    )
}

/// `(p/255 − 0.5)/0.25`.
fn g(p: f64) -> f64 {
    (p / 255.0 - 0.5) / 0.25
}

fn luma(r: f64, gr: f64, b: f64) -> f64 {
    0.299 * r + 0.587 * gr + 0.114 * b
}

fn assert_close(got: &[f32], want: &[f64]) {
    assert_eq!(got.len(), want.len());
    for (i, (a, b)) in got.iter().zip(want).enumerate() {
        assert!(
            (*a as f64 - b).abs() < 2e-5,
            "element {i}: got {a}, want {b}"
        );
    }
}

fn run(pre: &mut Preprocessor, img: &Image) -> Vec<f32> {
    let mut out = vec![123.0; 3]; // stale contents must be overwritten
    pre.run(&ImageView::from_image(img).unwrap(), &mut out)
        .unwrap();
    out
}

fn image(encoding: &str, w: u32, h: u32, step: u32, data: Vec<u8>) -> Image {
    Image {
        header: Header::default(),
        height: h,
        width: w,
        encoding: encoding.into(),
        is_bigendian: 0,
        step,
        data,
    }
}

#[test]
fn mono8_identity_honours_step() {
    // 3×2, step 4: the padding byte (255) must not leak in.
    let img = image("mono8", 3, 2, 4, vec![0, 51, 102, 255, 153, 204, 255, 255]);
    let out = run(&mut gray_pre((3, 2), ResizeMode::Stretch), &img);
    assert_close(&out, &[g(0.), g(51.), g(102.), g(153.), g(204.), g(255.)]);
}

#[test]
fn mono16_both_byte_orders() {
    let vals = [0u16, 257 * 100, 65535, 257 * 3];
    let le: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
    let be: Vec<u8> = vals.iter().flat_map(|v| v.to_be_bytes()).collect();
    let want = [g(0.), g(100.), g(255.), g(3.)];
    let mut pre = gray_pre((2, 2), ResizeMode::Stretch);
    assert_close(&run(&mut pre, &image("mono16", 2, 2, 4, le)), &want);
    let mut img = image("mono16", 2, 2, 4, be);
    img.is_bigendian = 1;
    assert_close(&run(&mut pre, &img), &want);
}

#[test]
fn colour_encodings_to_gray() {
    let px = [(10.0, 200.0, 30.0), (255.0, 0.0, 128.0)];
    let want: Vec<f64> = px.iter().map(|&(r, gr, b)| g(luma(r, gr, b))).collect();
    let mut pre = gray_pre((2, 1), ResizeMode::Stretch);
    let bytes = |order: &[usize], alpha: bool| -> Vec<u8> {
        px.iter()
            .flat_map(|&(r, gr, b)| {
                let c = [r as u8, gr as u8, b as u8];
                let mut v: Vec<u8> = order.iter().map(|&i| c[i]).collect();
                if alpha {
                    v.push(7);
                }
                v
            })
            .collect()
    };
    assert_close(
        &run(&mut pre, &image("rgb8", 2, 1, 6, bytes(&[0, 1, 2], false))),
        &want,
    );
    assert_close(
        &run(&mut pre, &image("bgr8", 2, 1, 6, bytes(&[2, 1, 0], false))),
        &want,
    );
    assert_close(
        &run(&mut pre, &image("rgba8", 2, 1, 8, bytes(&[0, 1, 2], true))),
        &want,
    );
    assert_close(
        &run(&mut pre, &image("bgra8", 2, 1, 8, bytes(&[2, 1, 0], true))),
        &want,
    );
}

#[test]
fn rgb_model_planar_channels() {
    let (mean, std) = ([0.4, 0.5, 0.6], [0.2, 0.25, 0.3]);
    let n = |p: f64, c: usize| (p / 255.0 - mean[c]) / std[c];
    let mut pre = rgb_pre((2, 1));
    // rgb8: R plane, G plane, B plane.
    let rgb = image("rgb8", 2, 1, 6, vec![10, 20, 30, 40, 50, 60]);
    let want = [
        n(10., 0),
        n(40., 0),
        n(20., 1),
        n(50., 1),
        n(30., 2),
        n(60., 2),
    ];
    assert_close(&run(&mut pre, &rgb), &want);
    let bgr = image("bgr8", 2, 1, 6, vec![30, 20, 10, 60, 50, 40]);
    assert_close(&run(&mut pre, &bgr), &want);
    let bgra = image("bgra8", 2, 1, 8, vec![30, 20, 10, 0, 60, 50, 40, 0]);
    assert_close(&run(&mut pre, &bgra), &want);
    // mono8: gray replicated into the three channels.
    let mono = image("mono8", 2, 1, 2, vec![100, 200]);
    let want = [
        n(100., 0),
        n(200., 0),
        n(100., 1),
        n(200., 1),
        n(100., 2),
        n(200., 2),
    ];
    assert_close(&run(&mut pre, &mono), &want);
}

#[test]
fn downscale_is_the_widened_triangle_filter() {
    // 4×2 → 2×1. Horizontal weights (support 2, PIL's bilinear): output 0 is centred at source
    // x = 0.5 → pixels 0, 1, 2 with 0.75, 0.75, 0.25 (÷ 1.75); output 1 at x = 2.5 → pixels
    // 1, 2, 3 with 0.25, 0.75, 0.75 (÷ 1.75). Vertically both rows with ½.
    let p = [[0.0, 40.0, 80.0, 120.0], [20.0, 60.0, 100.0, 140.0]];
    let data: Vec<u8> = p.iter().flatten().map(|&v| v as u8).collect();
    let col = |x: usize| (p[0][x] + p[1][x]) / 2.0;
    let o0 = (0.75 * col(0) + 0.75 * col(1) + 0.25 * col(2)) / 1.75;
    let o1 = (0.25 * col(1) + 0.75 * col(2) + 0.75 * col(3)) / 1.75;
    let out = run(
        &mut gray_pre((2, 1), ResizeMode::Stretch),
        &image("mono8", 4, 2, 4, data),
    );
    assert_close(&out, &[g(o0), g(o1)]);
}

#[test]
fn upscale_is_bilinear_at_pixel_centres() {
    // 2×1 → 4×1: x_src = (x_net + ½)/2 − ½ = −0.25, 0.25, 0.75, 1.25 (clamped at the ends).
    let out = run(
        &mut gray_pre((4, 1), ResizeMode::Stretch),
        &image("mono8", 2, 1, 2, vec![0, 200]),
    );
    assert_close(&out, &[g(0.), g(50.), g(150.), g(200.)]);
}

#[test]
fn letterbox_pads_with_normalised_zero() {
    // 4×2 into 4×4: scale 1, content 4×2 at offset (0, 1); rows 0 and 3 are padding.
    let data = vec![0, 50, 100, 150, 200, 250, 10, 20];
    let mut pre = gray_pre((4, 4), ResizeMode::Letterbox);
    let mut out = Vec::new();
    let img = image("mono8", 4, 2, 4, data.clone());
    let t = pre
        .run(&ImageView::from_image(&img).unwrap(), &mut out)
        .unwrap();
    assert_eq!((t.content, t.offset), ((4, 2), (0, 1)));
    let mut want = vec![g(0.); 16];
    for (i, &p) in data.iter().enumerate() {
        want[4 + i] = g(p as f64);
    }
    assert_close(&out, &want);
}

#[test]
fn reuses_its_plan_across_sizes() {
    let mut pre = gray_pre((4, 4), ResizeMode::Stretch);
    let a = run(&mut pre, &image("mono8", 4, 4, 4, vec![100; 16]));
    let b = run(&mut pre, &image("mono8", 8, 2, 8, vec![100; 16]));
    let c = run(&mut pre, &image("mono8", 4, 4, 4, vec![100; 16]));
    assert_close(&a, &[g(100.); 16]);
    assert_close(&b, &[g(100.); 16]);
    assert_eq!(a, c);
}

/// A frame's tensor does not depend on the frames before it: earlier, larger or colour frames
/// leave values in the reused row buffers, past the end of this frame's rows, where the
/// horizontal pass reads its zero-weighted padding taps.
#[test]
fn output_does_not_depend_on_earlier_frames() {
    let data = (0..48u32).map(|i| (i * 37 % 251) as u8).collect();
    let frame = image("mono16", 6, 4, 12, data);
    let fresh = run(&mut gray_pre((3, 2), ResizeMode::Letterbox), &frame);
    let mut pre = gray_pre((3, 2), ResizeMode::Letterbox);
    run(&mut pre, &image("rgb8", 9, 4, 27, vec![255; 108]));
    run(&mut pre, &image("mono8", 7, 3, 7, vec![200; 21]));
    let after = run(&mut pre, &frame);
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&fresh), bits(&after));
}

#[test]
fn bad_raw_images() {
    let e = |img: Image| ImageView::from_image(&img).map(|_| ()).unwrap_err();
    assert_eq!(
        e(image("yuv422", 2, 2, 4, vec![0; 8])),
        PreprocessError::UnknownEncoding("yuv422".into())
    );
    assert!(matches!(
        e(image("mono8", 0, 2, 0, vec![])),
        PreprocessError::Dimensions { .. }
    ));
    assert!(matches!(
        e(image("mono8", 2, 0, 2, vec![])),
        PreprocessError::Dimensions { .. }
    ));
    // Absurd sizes are refused before anything is allocated (no data needed).
    assert!(matches!(
        e(image("mono8", 100_000, 10, 100_000, vec![])),
        PreprocessError::Dimensions { .. }
    ));
    assert!(matches!(
        e(image("rgb8", 16384, 16385, 49152, vec![])),
        PreprocessError::Dimensions { .. }
    ));
    assert_eq!(
        e(image("rgb8", 4, 2, 11, vec![0; 24])),
        PreprocessError::StepTooSmall {
            step: 11,
            width: 4,
            bytes_per_pixel: 3
        }
    );
    assert_eq!(
        e(image("mono8", 4, 2, 4, vec![0; 7])),
        PreprocessError::DataTooShort {
            len: 7,
            expected: 8
        }
    );
    assert!(matches!(
        e(image("mono16", u32::MAX, 1, u32::MAX, vec![])),
        PreprocessError::Dimensions { .. }
    ));
}

fn png(w: u32, h: u32, pixels: &[u8], color: image::ExtendedColorType) -> Vec<u8> {
    use image::ImageEncoder;
    let mut buf = Vec::new();
    image::codecs::png::PngEncoder::new(&mut buf)
        .write_image(pixels, w, h, color)
        .unwrap();
    buf
}

fn compressed(format: &str, data: Vec<u8>) -> CompressedImage {
    CompressedImage {
        header: Header::default(),
        format: format.into(),
        data,
    }
}

#[test]
fn decodes_png_and_jpeg() {
    let pixels: Vec<u8> = (0..48).map(|i| (i * 5) as u8).collect();
    let mut d = Decoder::new();
    let data = png(8, 6, &pixels, image::ExtendedColorType::L8);
    let v = d
        .decode(&compressed("mono8; png compressed ", data.clone()))
        .unwrap();
    assert_eq!(
        (v.width(), v.height(), v.format()),
        (8, 6, PixelFormat::Mono8)
    );
    assert_eq!(v.row(2), &pixels[16..24]);
    // Sniffed from the data when the format is empty.
    assert!(d.decode(&compressed("", data)).is_ok());
    let rgb: Vec<u8> = (0..8 * 6 * 3).map(|i| (i % 256) as u8).collect();
    let v = d
        .decode(&compressed(
            "png",
            png(8, 6, &rgb, image::ExtendedColorType::Rgb8),
        ))
        .unwrap();
    assert_eq!(v.format(), PixelFormat::Rgb8);
    assert_eq!(v.rgb(1, 0), [3.0, 4.0, 5.0]);
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 95)
        .encode(&[128u8; 16 * 8], 16, 8, image::ExtendedColorType::L8)
        .unwrap();
    let v = d.decode(&compressed("jpeg", jpeg)).unwrap();
    assert_eq!(
        (v.width(), v.height(), v.format()),
        (16, 8, PixelFormat::Mono8)
    );
    assert!((v.rgb(3, 3)[0] - 128.0).abs() <= 2.0);
}

#[test]
fn bad_compressed_images() {
    let mut d = Decoder::new();
    let mut e = |c: CompressedImage| d.decode(&c).map(|_| ()).unwrap_err();
    assert_eq!(
        e(compressed("bmp", vec![1, 2, 3])),
        PreprocessError::UnknownCompressedFormat("bmp".into())
    );
    assert!(matches!(
        e(compressed("", vec![1, 2, 3])),
        PreprocessError::UnknownCompressedFormat(_)
    ));
    assert!(matches!(
        e(compressed("png", b"\x89PNG\r\n\x1a\nxxxx".to_vec())),
        PreprocessError::Decode { format: "png", .. }
    ));
    assert!(matches!(
        e(compressed("jpeg", vec![0xFF, 0xD8, 0xFF, 0xE0, 0, 3])),
        PreprocessError::Decode { format: "jpeg", .. }
    ));
    assert!(matches!(
        e(compressed("png", vec![])),
        PreprocessError::Decode { .. }
    ));
    // A truncated PNG (header intact, data cut).
    let pixels = vec![7u8; 64 * 64];
    let mut data = png(64, 64, &pixels, image::ExtendedColorType::L8);
    data.truncate(data.len() / 2);
    assert!(matches!(
        e(compressed("png", data)),
        PreprocessError::Decode { .. }
    ));
    // A JPEG cut short: the decoder would fill the missing scan in and succeed; it is
    // refused by its missing end-of-image marker. Trailing zero padding is fine.
    let noise: Vec<u8> = (0..64 * 64u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 24) as u8)
        .collect();
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90)
        .encode(&noise, 64, 64, image::ExtendedColorType::L8)
        .unwrap();
    let mut padded = jpeg.clone();
    padded.extend_from_slice(&[0; 16]);
    assert!(d_ok(&padded));
    padded.extend_from_slice(b"a trailer a driver appended");
    assert!(d_ok(&padded));
    // A driver's whole buffer, the frame followed by kilobytes of fill (zeros, or 0xFF); before,
    // the marker was looked for in the last 1024 bytes only, and such frames were refused.
    for fill in [0x00, 0xFF] {
        let mut buffer = jpeg.clone();
        buffer.extend(std::iter::repeat_n(fill, 8192));
        assert!(d_ok(&buffer), "fill {fill:#04x}");
    }
    for cut in [jpeg.len() / 2, jpeg.len() - 2] {
        let mut filled = jpeg[..cut].to_vec();
        filled.extend(std::iter::repeat_n(0x00, 8192));
        assert!(!d_ok(&filled), "cut at {cut}, then fill");
    }
    for cut in [jpeg.len() / 2, jpeg.len() - 2] {
        match e(compressed("jpeg", jpeg[..cut].to_vec())) {
            PreprocessError::Decode {
                format: "jpeg",
                detail,
            } => {
                assert!(detail.contains("end-of-image"), "{detail}")
            }
            other => panic!("{other:?}"),
        }
    }
    // A header that declares far more pixels than the data could hold (here a JPEG whose
    // frame header says 16384×16384 in a few hundred bytes) is refused before the decoder
    // allocates a gigabyte for it.
    let mut forged = jpeg.clone();
    let sof = forged.windows(2).position(|w| w == [0xFF, 0xC0]).unwrap();
    forged[sof + 5..sof + 9].copy_from_slice(&[0x40, 0x00, 0x40, 0x00]); // height, width
    assert_eq!(
        e(compressed("jpeg", forged.clone())),
        PreprocessError::ImplausibleSize {
            format: "jpeg",
            width: 16384,
            height: 16384,
            len: forged.len()
        }
    );
}

/// The compression bound applies to what a PNG stores, not to what its decoder expands it to:
/// a uniform 1-bit palette image of 1920×1200 (a few hundred bytes, 6.9 MB as RGB) is read.
#[test]
fn a_highly_compressed_palette_png_is_read() {
    let (w, h) = (1920u32, 1200u32);
    let mut data = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut data, w, h);
        enc.set_color(png::ColorType::Indexed);
        enc.set_depth(png::BitDepth::One);
        enc.set_palette(vec![10, 20, 30, 200, 210, 220]);
        enc.set_compression(png::Compression::High);
        let mut writer = enc.write_header().unwrap();
        writer
            .write_image_data(&vec![0u8; (w as usize).div_ceil(8) * h as usize])
            .unwrap();
    }
    assert!(
        data.len() * 1200 < (w * h * 3) as usize,
        "{} bytes",
        data.len()
    );
    let mut d = Decoder::new();
    let v = d.decode(&compressed("png", data)).unwrap();
    assert_eq!(
        (v.width(), v.height(), v.format()),
        (w, h, PixelFormat::Rgb8)
    );
    assert_eq!(v.rgb(5, 7), [10.0, 20.0, 30.0]);
}

fn d_ok(jpeg: &[u8]) -> bool {
    Decoder::new()
        .decode(&compressed("jpeg", jpeg.to_vec()))
        .is_ok()
}

/// What a PNG decodes to is bounded too: a 1-bit palette PNG with a transparency chunk of
/// 16384² px (tens of kilobytes, within the compression bound of what it stores) would expand
/// to a gigabyte of RGBA; it is refused by its decoded size, before the buffer is allocated.
#[test]
fn a_png_that_decodes_to_too_much_is_refused() {
    let (w, h) = (16384u32, 16384u32);
    let mut data = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut data, w, h);
        enc.set_color(png::ColorType::Indexed);
        enc.set_depth(png::BitDepth::One);
        enc.set_palette(vec![0, 0, 0, 255, 255, 255]);
        enc.set_trns(vec![0u8, 255]);
        enc.set_compression(png::Compression::High);
        let mut writer = enc.write_header().unwrap();
        let mut stream = writer.stream_writer().unwrap();
        let row = vec![0u8; (w as usize).div_ceil(8)];
        for _ in 0..h {
            std::io::Write::write_all(&mut stream, &row).unwrap();
        }
        stream.finish().unwrap();
    }
    assert!(data.len() < 100_000, "{} bytes", data.len());
    match Decoder::new().decode(&compressed("png", data)) {
        Err(PreprocessError::Dimensions {
            width: 16384,
            height: 16384,
            reason,
        }) => assert!(reason.contains("256 MiB"), "{reason}"),
        other => panic!("{other:?}"),
    }
}
