//! The pipeline end to end with the test models: localisation of a bright ellipse, the image
//! header copied, bad frames refused without breaking the pipeline, determinism.

mod common;

use common::{ellipse_image, header, ort_available, pipeline};
use gaussloc::msgs::{CompressedImage, Image, encode};
use gaussloc::pipeline::{PipelineError, PipelineOptions};
use gaussloc::preprocess::PreprocessError;

#[test]
fn localises_a_bright_ellipse() {
    if !ort_available() {
        return;
    }
    let mut p = pipeline("gray_letterbox.onnx", 1);
    let img = ellipse_image(3, 320, 200, (200.0, 90.0));
    let f = p.process_image(&img).unwrap();
    assert_eq!(f.ellipse.header, img.header);
    assert_eq!((f.ellipse.image_width, f.ellipse.image_height), (320, 200));
    let [x, y] = f.ellipse.mean;
    assert!(
        (x - 200.0).abs() < 8.0 && (y - 90.0).abs() < 8.0,
        "mean {x}, {y}"
    );
    assert!(f.ellipse.confidence > 0.0 && f.ellipse.confidence <= 1.0);
    let (hm, w, h) = p.heatmap();
    assert_eq!((w, h, hm.len()), (64, 48, 64 * 48));
    let sum: f64 = hm.iter().map(|&v| v as f64).sum();
    assert!((sum - 1.0).abs() < 1e-4);
    assert!(f.timings.inference > std::time::Duration::ZERO);
}

#[test]
fn rgb_probability_model_and_compressed_input() {
    if !ort_available() {
        return;
    }
    use image::ImageEncoder;
    let mut p = pipeline("rgb_stretch_prob.onnx", 1);
    let img = ellipse_image(1, 160, 120, (50.0, 70.0));
    let raw = p.process_image(&img).unwrap();
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png)
        .write_image(&img.data, 160, 120, image::ExtendedColorType::L8)
        .unwrap();
    let c = CompressedImage {
        header: img.header.clone(),
        format: "png".into(),
        data: png,
    };
    let comp = p.process_compressed(&c).unwrap();
    // Lossless: identical to the raw image.
    assert_eq!(encode(&raw.ellipse), encode(&comp.ellipse));
    let [x, y] = comp.ellipse.mean;
    assert!(
        (x - 50.0).abs() < 6.0 && (y - 70.0).abs() < 6.0,
        "mean {x}, {y}"
    );
    assert!(comp.timings.decode > std::time::Duration::ZERO);
}

#[test]
fn bad_frames_are_errors_and_the_pipeline_keeps_going() {
    if !ort_available() {
        return;
    }
    let mut p = pipeline("gray_letterbox.onnx", 1);
    let good = ellipse_image(0, 128, 96, (64.0, 40.0));
    let reference = encode(&p.process_image(&good).unwrap().ellipse);
    let mut bad = Vec::new();
    let mut b = good.clone();
    b.encoding = "yuv422".into();
    bad.push(b);
    let mut b = good.clone();
    b.data.truncate(100);
    bad.push(b);
    let mut b = good.clone();
    b.step = 3;
    bad.push(b);
    bad.push(Image {
        width: 0,
        ..good.clone()
    });
    bad.push(Image {
        width: 1 << 20,
        step: 1 << 20,
        ..good.clone()
    });
    for b in &bad {
        match p.process_image(b) {
            Err(PipelineError::Preprocess(_)) => {}
            other => panic!("{other:?}"),
        }
        assert!(p.heatmap().0.is_empty());
    }
    for c in [
        CompressedImage {
            header: header(1),
            format: "jpeg".into(),
            data: vec![0xFF, 0xD8, 1, 2],
        },
        CompressedImage {
            header: header(1),
            format: "tiff".into(),
            data: vec![1, 2, 3],
        },
        CompressedImage {
            header: header(1),
            format: "png".into(),
            data: vec![],
        },
    ] {
        assert!(matches!(
            p.process_compressed(&c),
            Err(PipelineError::Preprocess(
                PreprocessError::Decode { .. } | PreprocessError::UnknownCompressedFormat(_)
            ))
        ));
    }
    // Tiny images work too (1×1, 1×N).
    p.process_image(&Image::mono8(header(5), 1, 1, vec![9]))
        .unwrap();
    p.process_image(&Image::mono8(header(5), 1, 300, vec![9; 300]))
        .unwrap();
    assert_eq!(encode(&p.process_image(&good).unwrap().ellipse), reference);
}

#[test]
fn deterministic_across_runs_and_thread_counts() {
    if !ort_available() {
        return;
    }
    let frames: Vec<Image> = (0..4)
        .map(|i| {
            ellipse_image(
                i,
                640,
                400,
                (100.0 + 90.0 * i as f64, 150.0 + 20.0 * i as f64),
            )
        })
        .collect();
    let run = |threads| {
        let mut p = pipeline("gray_letterbox.onnx", threads);
        frames
            .iter()
            .map(|f| encode(&p.process_image(f).unwrap().ellipse))
            .collect::<Vec<_>>()
    };
    let one = run(1);
    assert_eq!(one, run(1));
    assert_eq!(one, run(2));
}

/// `ros2 param set` on a running node goes through `set_options`: the change applies from the
/// next frame, and a resize change rebuilds the resampling plan (same as a new pipeline).
#[test]
fn set_options_applies_from_the_next_frame() {
    if !ort_available() {
        return;
    }
    use gaussloc::pipeline::PipelineOptions;
    use gaussloc::transform::ResizeMode;
    let img = ellipse_image(1, 320, 200, (200.0, 90.0));
    let mut p = pipeline("gray_letterbox.onnx", 1);
    let before = p.process_image(&img).unwrap();
    assert!(before.ellipse.confidence.is_finite());
    p.set_options(PipelineOptions {
        confidence: false,
        ..p.options()
    });
    let after = p.process_image(&img).unwrap();
    assert!(after.ellipse.confidence.is_nan());
    assert_eq!(after.ellipse.mean, before.ellipse.mean);

    let stretch = PipelineOptions {
        resize: Some(ResizeMode::Stretch),
        ..p.options()
    };
    p.set_options(stretch);
    assert_eq!(p.resize_mode(), ResizeMode::Stretch);
    let mut fresh =
        gaussloc::pipeline::Pipeline::new(common::load("gray_letterbox.onnx", 1), stretch);
    assert_eq!(
        encode(&p.process_image(&img).unwrap().ellipse),
        encode(&fresh.process_image(&img).unwrap().ellipse)
    );
}

/// `adaptive_sigmas` selects the extraction: 0 gives plain E-DSNT of the heatmap, a width
/// gives `Edsnt::adaptive` from it measured by `Edsnt::windowed` (4 σ); `ros2 param set`
/// reaches it through `set_options`.
#[test]
fn adaptive_sigmas_selects_the_extraction() {
    if !ort_available() {
        return;
    }
    use gaussloc::edsnt::Edsnt;
    use gaussloc::pipeline::PipelineOptions;
    use gaussloc::transform::normalized_gaussian_to_pixels;
    // A large target (18 × 10 grid cells), so that the adaptive step engages.
    let pixels = common::ellipse_pixels(320, 200, (150.0, 100.0), (90.0, 50.0), 0.3);
    let img = Image::mono8(header(2), 320, 200, pixels);
    let mut p = pipeline("gray_letterbox.onnx", 1);
    let expect = |p: &gaussloc::pipeline::Pipeline, sigmas: f64| {
        let (hm, w, h) = p.heatmap();
        let mut layer = Edsnt::new(w, h);
        let whole = layer.extract(hm).unwrap();
        let g = if sigmas > 0.0 {
            let located = layer.adaptive(hm, &whole, sigmas, 20).unwrap().0;
            assert_ne!(located, whole, "the adaptive step engaged");
            layer.windowed(hm, &located, 4.0).unwrap()
        } else {
            whole
        };
        normalized_gaussian_to_pixels(&g, w as u32, h as u32).unwrap()
    };
    assert_eq!(p.options().adaptive_sigmas, 0.0, "off by default");
    for sigmas in [2.0, 0.0, 1.0] {
        p.set_options(PipelineOptions {
            adaptive_sigmas: sigmas,
            ..p.options()
        });
        let f = p.process_image(&img).unwrap();
        assert_eq!(
            f.gaussian_net,
            expect(&p, sigmas),
            "adaptive_sigmas {sigmas}"
        );
    }
}

/// With adaptive moments and a target at the border, the truncation-aware step keeps the
/// adaptive estimate where it declines (the heatmap, with a distractor, is no cut Gaussian);
/// before, the whole heatmap's moments replaced it, undoing the adaptive step in the frames it
/// is for (helper-35's review).
#[test]
fn adaptive_moments_stand_where_the_border_correction_declines() {
    if !ort_available() {
        return;
    }
    use gaussloc::edsnt::Edsnt;
    use gaussloc::pipeline::PipelineOptions;
    use gaussloc::transform::normalized_gaussian_to_pixels;
    let (w, h) = (320u32, 200u32);
    // The target cut by the left border, and a fainter blob (the Earth's limb, say) far off.
    let target = common::ellipse_pixels(w, h, (10.0, 100.0), (60.0, 45.0), 0.2);
    let other = common::ellipse_pixels(w, h, (200.0, 100.0), (80.0, 60.0), 0.0);
    let pixels: Vec<u8> = (target.iter().zip(&other))
        .map(|(&t, &o)| {
            if t > 20 {
                t
            } else if o > 20 {
                180
            } else {
                20
            }
        })
        .collect();
    let img = Image::mono8(header(5), w, h, pixels);
    let mut p = pipeline("gray_letterbox.onnx", 1);
    p.set_options(PipelineOptions {
        adaptive_sigmas: 2.0,
        ..p.options()
    });
    let f = p.process_image(&img).unwrap();
    let (hm, gw, gh) = p.heatmap();
    let mut layer = Edsnt::new(gw, gh);
    let whole = layer.extract(hm).unwrap();
    let located = layer.adaptive(hm, &whole, 2.0, 20).unwrap().0;
    assert_ne!(located, whole, "the adaptive step engaged");
    let adaptive = layer.windowed(hm, &located, 4.0).unwrap();
    let px = normalized_gaussian_to_pixels(&adaptive, gw as u32, gh as u32).unwrap();
    assert!(
        px.mean.x - 3.0 * px.covariance[(0, 0)].sqrt() < -0.5,
        "the adaptive estimate reaches the border: {px:?}"
    );
    let (recovered, _) = layer.untruncate(&whole, 30, 1e-6).unwrap();
    assert_eq!(recovered, whole, "the border correction declined here");
    assert_eq!(
        f.gaussian_net,
        normalized_gaussian_to_pixels(&adaptive, gw as u32, gh as u32).unwrap()
    );
}

/// `flip_average` averages the network's output on the image with its output on the mirrored
/// image, mirrored back: the heatmap is that average's softmax, and an image and its mirror
/// image give mirrored Gaussians (which the network alone does not guarantee).
#[test]
fn flip_average_averages_the_mirrored_output() {
    if !ort_available() {
        return;
    }
    use gaussloc::edsnt::Edsnt;
    use gaussloc::pipeline::PipelineOptions;
    // 320 × 240 on the model's 64 × 48 grid: no letterbox padding, so mirroring the image
    // mirrors the network input exactly.
    let (w, h) = (320u32, 240u32);
    let pixels = common::ellipse_pixels(w, h, (120.0, 110.0), (30.0, 15.0), 0.5);
    let mirrored: Vec<u8> = pixels
        .chunks_exact(w as usize)
        .flat_map(|row| row.iter().rev().copied())
        .collect();
    let img = Image::mono8(header(3), w, h, pixels);
    let mirror_img = Image::mono8(header(4), w, h, mirrored);
    let mut p = pipeline("gray_letterbox.onnx", 1);
    assert!(!p.options().flip_average, "off by default");
    let plain = p.process_image(&img).unwrap();
    p.set_options(PipelineOptions {
        flip_average: true,
        ..p.options()
    });
    let f = p.process_image(&img).unwrap();
    assert_ne!(f.gaussian_net, plain.gaussian_net);

    // The heatmap is the softmax of the two outputs averaged.
    let (gw, gh) = (64usize, 48usize);
    let input = p.input_tensor().to_vec();
    let mirror_input: Vec<f32> = input
        .chunks_exact(gw)
        .flat_map(|row| row.iter().rev().copied())
        .collect();
    let (mut a, mut b) = (Vec::new(), Vec::new());
    p.model_mut().run(&input, &mut a).unwrap();
    p.model_mut().run(&mirror_input, &mut b).unwrap();
    let averaged: Vec<f32> = (0..gw * gh)
        .map(|i| (a[i] + b[i - i % gw + gw - 1 - i % gw]) * 0.5)
        .collect();
    let mut expected = Vec::new();
    Edsnt::softmax_into(&averaged, &mut expected).unwrap();
    assert_eq!(p.heatmap().0, expected.as_slice());

    // Mirror equivariance: x ↦ (w − 1) − x on the grid, the covariance's x–y term negated, up
    // to the rounding of the softmax's sums in the other order (≈ 3e-9 cells here; this small
    // test network alone is off by 1e-7–2e-7 cells, the bundled one by far more).
    let m = p.process_image(&mirror_img).unwrap();
    let (g, gm) = (f.gaussian_net, m.gaussian_net);
    let tol = 2e-8;
    assert!(
        (gm.mean.x - (gw as f64 - 1.0 - g.mean.x)).abs() < tol,
        "{g:?} {gm:?}"
    );
    assert!((gm.mean.y - g.mean.y).abs() < tol, "{g:?} {gm:?}");
    for (i, j, sign) in [(0, 0, 1.0), (1, 1, 1.0), (0, 1, -1.0)] {
        let (c, cm) = (g.covariance[(i, j)], gm.covariance[(i, j)]);
        assert!((cm - sign * c).abs() < tol, "({i},{j}): {c} {cm}");
    }
}

/// A model that carries an ellipse calibration gets it applied on the network grid, after
/// E-DSNT and before the map to the source image; `ellipse_calibration: false` gives the
/// extracted Gaussian, the same as the model without the key; the confidence is the extracted
/// Gaussian's either way.
#[test]
fn the_models_ellipse_calibration_is_applied_on_the_grid() {
    if !ort_available() {
        return;
    }
    use gaussloc::pipeline::PipelineOptions;
    let pixels = common::ellipse_pixels(320, 200, (150.0, 90.0), (60.0, 25.0), 0.4);
    let img = Image::mono8(header(5), 320, 200, pixels);
    let mut plain = pipeline("gray_letterbox.onnx", 1);
    let mut calibrated = pipeline("gray_letterbox_calibrated.onnx", 1);
    assert!(calibrated.options().ellipse_calibration, "on by default");
    let p = plain.process_image(&img).unwrap();
    let c = calibrated.process_image(&img).unwrap();
    let k = calibrated.spec().ellipse_calibration.unwrap();
    assert_eq!(c.gaussian_net, k.apply(&p.gaussian_net).unwrap());
    assert_eq!(
        c.gaussian,
        c.transform.gaussian_to_source(&c.gaussian_net).unwrap()
    );
    assert_eq!(c.ellipse.mean, p.ellipse.mean, "the mean is left alone");
    assert!(
        c.ellipse.semi_major / c.ellipse.semi_minor > p.ellipse.semi_major / p.ellipse.semi_minor
    );
    assert_eq!(c.ellipse.confidence, p.ellipse.confidence);
    // Off: the extracted Gaussian, bit for bit the uncalibrated model's message.
    calibrated.set_options(PipelineOptions {
        ellipse_calibration: false,
        ..calibrated.options()
    });
    let off = calibrated.process_image(&img).unwrap();
    assert_eq!(encode(&off.ellipse), encode(&p.ellipse));
}

/// The centre's covariance is the model's `C = k² Σ + f² I` of the grid's Gaussian, mapped to
/// the source image as Σ is; without the key it is Σ itself. The detections carry it as their
/// pose's covariance, the spread staying in their box.
#[test]
fn the_centre_covariance_is_the_models_centre_uncertainty_in_source_pixels() {
    if !ort_available() {
        return;
    }
    let pixels = common::ellipse_pixels(320, 200, (150.0, 90.0), (60.0, 25.0), 0.4);
    let img = Image::mono8(header(6), 320, 200, pixels);
    let plain = pipeline("gray_letterbox.onnx", 1)
        .process_image(&img)
        .unwrap();
    assert_eq!(plain.centre_covariance, plain.gaussian.covariance);
    let mut calibrated = pipeline("gray_letterbox_calibrated.onnx", 1);
    let u = calibrated.spec().centre_uncertainty.unwrap();
    let c = calibrated.process_image(&img).unwrap();
    // The letterbox scales both axes alike, by s (source px per grid px): C_src = s² C_net.
    let s = c.gaussian.covariance[(0, 0)] / c.gaussian_net.covariance[(0, 0)];
    assert!(!c.ellipse.truncated);
    let want = u.covariance(&c.gaussian_net.covariance, false) * s;
    assert!(
        (c.centre_covariance - want).abs().max() < 1e-9 * want.abs().max(),
        "{} vs {want}",
        c.centre_covariance
    );
    // k = 0.2: about 0.04 Σ, plus the floor.
    let ratio = c.centre_covariance[(0, 0)] / c.gaussian.covariance[(0, 0)];
    assert!(ratio > 0.04 && ratio < 0.06, "{ratio}");
    let d = &c.detections("target").detections[0];
    let cv = d.results[0].pose.covariance;
    assert_eq!(
        [cv[0], cv[1], cv[6], cv[7]],
        [
            c.centre_covariance[(0, 0)],
            c.centre_covariance[(0, 1)],
            c.centre_covariance[(1, 0)],
            c.centre_covariance[(1, 1)]
        ]
    );
    assert_eq!(
        (d.bbox.size_x, d.bbox.size_y),
        (2.0 * c.ellipse.semi_major, 2.0 * c.ellipse.semi_minor)
    );
    // The uncertainty was fitted on the calibrated ellipses at the model's resize: with the
    // calibration switched off at run time (`ros2 param set ellipse_calibration false`), or
    // another resize, it no longer holds and the detections carry Σ. Before, C of the
    // uncalibrated Σ was published as if fitted (helper-35's review).
    for options in [
        PipelineOptions {
            ellipse_calibration: false,
            ..calibrated.options()
        },
        PipelineOptions {
            resize: Some(gaussloc::transform::ResizeMode::Stretch),
            ..calibrated.options()
        },
    ] {
        calibrated.set_options(options);
        let off = calibrated.process_image(&img).unwrap();
        assert_eq!(
            off.centre_covariance, off.gaussian.covariance,
            "{options:?}"
        );
    }
}
