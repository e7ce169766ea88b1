//! Model loading (metadata validation, refusal cases) and inference determinism.

mod common;

use std::path::Path;

use common::{load, model_path, ort_available};
use gaussloc::inference::{
    ColorMode, ExecutionProvider, InferenceError, InferenceOptions, Model, OutputKind,
};
use gaussloc::transform::ResizeMode;

#[test]
fn loads_the_test_models() {
    if !ort_available() {
        return;
    }
    let m = load("gray_letterbox.onnx", 1);
    let s = m.spec();
    assert_eq!((s.width, s.height, s.channels()), (64, 48, 1));
    assert_eq!(
        (s.color, s.resize, s.output),
        (ColorMode::Gray, ResizeMode::Letterbox, OutputKind::Logits)
    );
    assert_eq!(
        s.metadata.get("gaussloc.encoder").map(String::as_str),
        Some("box5x5-test")
    );
    let m = load("rgb_stretch_prob.onnx", 1);
    let s = m.spec();
    assert_eq!(
        (s.color, s.resize, s.output),
        (
            ColorMode::Rgb,
            ResizeMode::Stretch,
            OutputKind::Probabilities
        )
    );
    assert_eq!(s.mean.len(), 3);
    assert_eq!(
        (s.ellipse_calibration, s.centre_uncertainty),
        (None, None),
        "a model without the keys has neither"
    );
    let m = load("gray_letterbox_calibrated.onnx", 1);
    assert_eq!(
        m.spec().ellipse_calibration,
        Some(gaussloc::calibration::EllipseCalibration::new(0.1, 1.0, 0.0, 1.5).unwrap())
    );
    assert_eq!(
        m.spec().centre_uncertainty,
        Some(
            gaussloc::calibration::CentreUncertainty::new(0.2, 0.4, 0.5)
                .unwrap()
                .with_calibration(m.spec().ellipse_calibration)
        )
    );
}

#[test]
fn refuses_bad_metadata() {
    if !ort_available() {
        return;
    }
    let err = |name: &str| Model::load(model_path(name), &InferenceOptions::default()).unwrap_err();
    assert_eq!(
        err("bad_missing_mean.onnx"),
        InferenceError::MissingMetadata {
            key: "gaussloc.mean"
        }
    );
    assert!(matches!(
        err("bad_width.onnx"),
        InferenceError::GraphMismatch {
            key: "gaussloc.input_width",
            ..
        }
    ));
    assert!(matches!(
        err("bad_channels.onnx"),
        InferenceError::GraphMismatch {
            key: "gaussloc.input_channels",
            ..
        }
    ));
    assert!(matches!(
        err("bad_output_name.onnx"),
        InferenceError::GraphMismatch {
            key: "gaussloc.output_name",
            ..
        }
    ));
    assert!(matches!(
        err("bad_color.onnx"),
        InferenceError::InvalidMetadata {
            key: "gaussloc.color",
            ..
        }
    ));
    assert!(matches!(
        err("bad_std.onnx"),
        InferenceError::InvalidMetadata {
            key: "gaussloc.std",
            ..
        }
    ));
    assert!(matches!(
        err("bad_version.onnx"),
        InferenceError::InvalidMetadata {
            key: "gaussloc.format_version",
            ..
        }
    ));
    // Refused by the key, with the reason in the message.
    for (file, key, says) in [
        (
            "bad_calibration.onnx",
            "gaussloc.ellipse_calibration",
            "b ≥ 0",
        ),
        (
            "bad_centre_uncertainty.onnx",
            "gaussloc.centre_uncertainty",
            "scale = -0.2",
        ),
        (
            "bad_centre_calibration.onnx",
            "gaussloc.centre_uncertainty",
            "another calibration",
        ),
    ] {
        let e = err(file);
        assert!(
            matches!(&e, InferenceError::InvalidMetadata { key: k, .. } if *k == key),
            "{file}: {e:?}"
        );
        assert!(e.to_string().contains(says), "{file}: {e}");
    }
    // The messages name the key.
    assert!(
        err("bad_width.onnx")
            .to_string()
            .contains("gaussloc.input_width")
    );
    assert!(matches!(
        err("does_not_exist.onnx"),
        InferenceError::ModelNotFound(_)
    ));
    // A folder is said to be one, not "not found".
    let folder = Model::load(model_path("."), &InferenceOptions::default()).err();
    assert!(
        matches!(folder, Some(InferenceError::ModelNotAFile(_))),
        "{folder:?}"
    );
    let not_onnx = Model::load(
        model_path("../cdr/../../../Cargo.toml"),
        &InferenceOptions::default(),
    );
    assert!(
        matches!(not_onnx, Err(InferenceError::Session { .. })),
        "{not_onnx:?}"
    );
}

#[test]
fn provider_not_compiled_in() {
    if cfg!(feature = "cuda") {
        return;
    }
    let e = Model::load(
        model_path("gray_letterbox.onnx"),
        &InferenceOptions {
            threads: 0,
            execution_provider: ExecutionProvider::Cuda,
            ..Default::default()
        },
    )
    .unwrap_err();
    assert_eq!(e, InferenceError::ProviderNotCompiled("cuda"));
}

/// A thread count ONNX Runtime's `int` would wrap (`--threads 4294967295`) is refused, before
/// ONNX Runtime is touched.
#[test]
fn too_many_threads_are_refused() {
    let e = Model::load(
        model_path("gray_letterbox.onnx"),
        &InferenceOptions {
            threads: u32::MAX as usize,
            ..Default::default()
        },
    )
    .unwrap_err();
    assert_eq!(e, InferenceError::TooManyThreads(u32::MAX as usize));
}

#[test]
fn wrong_input_length_is_an_error() {
    if !ort_available() {
        return;
    }
    let mut m = load("gray_letterbox.onnx", 1);
    let mut out = Vec::new();
    assert_eq!(
        m.run(&[0.0; 10], &mut out).unwrap_err(),
        InferenceError::InputLength {
            expected: 64 * 48,
            got: 10
        }
    );
    // Still usable.
    m.run(&vec![0.5; 64 * 48], &mut out).unwrap();
    assert_eq!(out.len(), 64 * 48);
}

/// An output of the right size but the wrong shape (a graph with dynamic output dims that
/// transposes the heatmap) is refused when the model is loaded (a trial run on a blank
/// input), naming the shape, not read as a garbled heatmap; before, it loaded and every frame
/// failed.
#[test]
fn an_output_of_the_wrong_shape_is_an_error() {
    if !ort_available() {
        return;
    }
    let path = common::model_path("bad_transposed_output.onnx");
    let e = gaussloc::inference::Model::load(
        &path,
        &gaussloc::inference::InferenceOptions {
            threads: 1,
            ..Default::default()
        },
    )
    .expect_err("refused at load");
    let text = e.to_string();
    assert!(
        text.contains("bad_transposed_output.onnx")
            && text.contains("output shape [1, 1, 64, 48], expected [1, 1, 48, 64]"),
        "{text}"
    );
}

#[test]
fn output_independent_of_thread_count() {
    if !ort_available() {
        return;
    }
    let input: Vec<f32> = (0..64 * 48)
        .map(|i| ((i * 7919) % 251) as f32 / 251.0 - 0.5)
        .collect();
    let mut outs = Vec::new();
    for threads in [1, 2, 0] {
        let mut m = load("gray_letterbox.onnx", threads);
        let mut out = Vec::new();
        m.run(&input, &mut out).unwrap();
        outs.push(out.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
    }
    assert_eq!(outs[0], outs[1]);
    assert_eq!(outs[0], outs[2]);
    // A box filter: the centre value is GAIN × the 5×5 mean of the input.
    let (x, y) = (30usize, 20usize);
    let mut sum = 0.0f64;
    for dy in 0..5 {
        for dx in 0..5 {
            sum += input[(y + dy - 2) * 64 + x + dx - 2] as f64;
        }
    }
    let got = f32::from_bits(outs[0][y * 64 + x]) as f64;
    assert!((got - 6.0 * sum / 25.0).abs() < 1e-5, "{got}");
}

/// Thread-count invariance of a real network (e.g. `python -m gaussloc_train.tiny --out DIR`,
/// then `GAUSSLOC_TINY_MODEL=DIR/tiny.onnx`); skipped without it.
#[test]
fn real_model_output_independent_of_thread_count() {
    let Some(path) = std::env::var_os("GAUSSLOC_TINY_MODEL") else {
        eprintln!("SKIPPED: set GAUSSLOC_TINY_MODEL to an exported model to run this check");
        return;
    };
    if !ort_available() {
        return;
    }
    let outs = common::outputs_by_thread_count(Path::new(&path), &[1, 2, 4, 0]);
    for (k, o) in outs.iter().enumerate().skip(1) {
        assert!(o == &outs[0], "thread setting #{k} changes the output");
    }
}
