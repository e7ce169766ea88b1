//! The bundled model (`models/gaussloc.onnx`): its metadata contract, thread-count invariance,
//! and golden results of the replay over the bundled tumbling recording (regenerate with
//! `GAUSSLOC_UPDATE_GOLDEN=1 cargo test --test bundled_model` after retraining or
//! recalibrating).

mod common;

use std::path::{Path, PathBuf};

use gaussloc::inference::{ColorMode, InferenceOptions, Model, OutputKind};
use gaussloc::msgs::GaussianEllipse;
use gaussloc::pipeline::{Pipeline, PipelineOptions};
use gaussloc::recording::RecordingReader;
use gaussloc::replay::{ReplayConfig, replay};
use gaussloc::transform::ResizeMode;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn bundled() -> PathBuf {
    root().join("models/gaussloc.onnx")
}

#[test]
fn bundled_model_metadata() {
    if !common::ort_available() {
        return;
    }
    let m = Model::load(bundled(), &InferenceOptions::default()).unwrap();
    let s = m.spec();
    assert_eq!((s.width, s.height), (288, 192));
    assert_eq!(s.color, ColorMode::Gray);
    assert_eq!(s.output, OutputKind::Logits);
    assert_eq!(s.resize, ResizeMode::Letterbox);
    // Its ellipse calibration (training/jobs/bundled.sh, last step): the network's ellipses are
    // rounder than the truth, so the fitted map makes them more elongated.
    let c = s
        .ellipse_calibration
        .expect("the bundled model carries its ellipse calibration");
    assert!(c.b > 1.0, "{c:?}");
    // And the centre's uncertainty (the same step): a fraction of the spread, plus a floor.
    let u = s
        .centre_uncertainty
        .expect("the bundled model carries its centre uncertainty");
    assert!(u.scale > 0.05 && u.scale < 0.5 && u.floor_px < 3.0, "{u:?}");
    // A target cut by the border is further off (docs/ACCURACY.md): its own, larger k.
    assert!(u.scale_truncated > u.scale, "{u:?}");
    assert_eq!(
        u.fitted_with,
        Some(c),
        "fitted on this calibration's ellipses"
    );
    assert!(
        std::fs::metadata(bundled()).unwrap().len() <= 32 << 20,
        "bundled model over 32 MB"
    );
}

#[test]
fn bundled_model_output_independent_of_thread_count() {
    if !common::ort_available() {
        return;
    }
    let outs = common::outputs_by_thread_count(&bundled(), &[1, 2, 0]);
    assert!(
        outs.iter().all(|o| o == &outs[0]),
        "the thread count changes the output"
    );
}

#[test]
fn golden_replay_of_the_tumbling_recording() {
    if !common::ort_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.mcap");
    let model = Model::load(
        bundled(),
        &InferenceOptions {
            threads: 1,
            ..Default::default()
        },
    )
    .unwrap();
    let mut pipeline = Pipeline::new(model, PipelineOptions::default());
    let report = replay(
        &root().join("recordings/tumbling.mcap"),
        &out,
        &mut pipeline,
        &ReplayConfig::default(),
        |_| {},
    )
    .unwrap();
    assert_eq!(report.written, 90);
    let ellipses: Vec<[f64; 6]> = RecordingReader::open(&out)
        .unwrap()
        .filter_map(|m| {
            let m = m.unwrap();
            (m.topic == "/gaussloc/ellipse").then(|| {
                let e: GaussianEllipse = m.decode().unwrap();
                [
                    e.mean[0],
                    e.mean[1],
                    e.covariance[0],
                    e.covariance[1],
                    e.covariance[3],
                    e.confidence,
                ]
            })
        })
        .collect();
    let golden = root().join("tests/fixtures/golden/tumbling_ellipses.json");
    if std::env::var_os("GAUSSLOC_UPDATE_GOLDEN").is_some() {
        std::fs::write(
            &golden,
            serde_json::to_string_pretty(&ellipses).unwrap() + "\n",
        )
        .unwrap();
    }
    let expected: Vec<[f64; 6]> =
        serde_json::from_str(&std::fs::read_to_string(&golden).unwrap()).unwrap();
    assert_eq!(ellipses.len(), expected.len());
    // Relative to max(|golden|, 1). Not bit-exact: ONNX Runtime's CPU kernels take different SIMD
    // paths on different CPUs (AVX2, AVX-512, ...), so a golden written on one machine differs in
    // the last digits on another (measured: 1.1e-6 between an AMD EPYC and an Intel Xeon). Any
    // change to the pipeline or the model moves these values by orders of magnitude more; the
    // byte identity of outputs on one machine is `tests/replay.rs`'s and `tests/pipeline.rs`'s.
    const TOLERANCE: f64 = 1e-4;
    let mut worst = (0.0, 0, 0, 0.0, 0.0); // (relative deviation, frame, value, replay, golden)
    for (k, (a, b)) in ellipses.iter().zip(&expected).enumerate() {
        for i in 0..6 {
            let rel = (a[i] - b[i]).abs() / b[i].abs().max(1.0);
            if rel.is_nan() || rel > worst.0 {
                worst = (rel, k, i, a[i], b[i]);
            }
        }
    }
    let (rel, k, i, a, b) = worst;
    assert!(
        rel <= TOLERANCE,
        "frame {k}, value {i}: {a} vs golden {b} (relative deviation {rel:.2e}, the largest)"
    );
}
