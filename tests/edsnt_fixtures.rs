//! The Rust E-DSNT and label renderer against the torch implementation, on the fixtures that
//! `training/tools/make_edsnt_fixtures.py` writes (`tests/fixtures/edsnt/`).

use std::path::Path;

use serde_json::Value;

use gaussloc::edsnt::Edsnt;
use gaussloc::geometry::Gaussian2;
use gaussloc::labels::render_gaussian;

fn load(name: &str) -> (Vec<f32>, usize, usize) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/edsnt")
        .join(name);
    let bytes = std::fs::read(&path).unwrap();
    let npy = npyz::NpyFile::new(&bytes[..]).unwrap();
    let shape = npy.shape().to_vec();
    (
        npy.into_vec().unwrap(),
        shape[1] as usize,
        shape[0] as usize,
    )
}

fn arr2(v: &Value) -> [f64; 2] {
    [v[0].as_f64().unwrap(), v[1].as_f64().unwrap()]
}

fn mat2(v: &Value) -> [[f64; 2]; 2] {
    [arr2(&v[0]), arr2(&v[1])]
}

fn assert_close(got: &Gaussian2, mean: [f64; 2], cov: [[f64; 2]; 2], rel: f64, what: &str) {
    let scale = cov[0][0].abs().max(cov[1][1].abs());
    for i in 0..2 {
        assert!(
            (got.mean[i] - mean[i]).abs() <= rel * mean[i].abs().max(1e-3),
            "{what}: mean {got:?} vs {mean:?}"
        );
        for j in 0..2 {
            assert!(
                (got.covariance[(i, j)] - cov[i][j]).abs() <= rel * scale,
                "{what}: cov {got:?} vs {cov:?}"
            );
        }
    }
}

#[test]
fn rust_edsnt_equals_torch_edsnt() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/edsnt/expected.json");
    let expected: Vec<Value> =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    assert_eq!(expected.len(), 4);
    for case in &expected {
        let file = case["file"].as_str().unwrap();
        let (data, w, h) = load(file);
        assert_eq!(
            (w as u64, h as u64),
            (
                case["width"].as_u64().unwrap(),
                case["height"].as_u64().unwrap()
            )
        );
        let mut layer = Edsnt::new(w, h);
        let got = match case["kind"].as_str().unwrap() {
            "probabilities" => layer.extract(&data).unwrap(),
            "logits" => layer.extract_logits(&data).unwrap(),
            other => panic!("unknown kind {other}"),
        };
        // torch computes in float64 from the same float32 values, but normalises the heatmap
        // first and sums in another order (≈ 1e-9 relative); the logits case also differs by
        // Rust's float32 exp in the flat softmax.
        let rel = if case["kind"] == "logits" { 1e-6 } else { 1e-8 };
        assert_close(
            &got,
            arr2(&case["mean"]),
            mat2(&case["covariance"]),
            rel,
            file,
        );
    }
}

#[test]
fn rust_label_renderer_equals_python_renderer() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/edsnt/expected.json");
    let expected: Vec<Value> =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let mut checked = 0;
    for case in expected.iter().filter(|c| c.get("rendered_from").is_some()) {
        let (data, w, h) = load(case["file"].as_str().unwrap());
        let src = &case["rendered_from"];
        let g = Gaussian2::from_arrays(arr2(&src["mean_px"]), mat2(&src["covariance_px"])).unwrap();
        let ours = render_gaussian(&g, w, h).unwrap().to_f32();
        let max = data.iter().copied().fold(0.0f32, f32::max);
        for (a, b) in ours.iter().zip(&data) {
            assert!((a - b).abs() <= 1e-6 * max, "{a} vs {b}");
        }
        checked += 1;
    }
    assert_eq!(checked, 2);
}

/// The truncation-aware extraction recovers the Gaussian that was cut by the border, where
/// plain E-DSNT is biased towards the inside.
#[test]
fn untruncate_recovers_the_cut_gaussian() {
    use gaussloc::transform::normalized_gaussian_to_pixels;
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/edsnt/expected.json");
    let expected: Vec<Value> =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    for case in expected.iter().filter(|c| c.get("rendered_from").is_some()) {
        let (data, w, h) = load(case["file"].as_str().unwrap());
        let src = &case["rendered_from"];
        let truth =
            Gaussian2::from_arrays(arr2(&src["mean_px"]), mat2(&src["covariance_px"])).unwrap();
        let mut layer = Edsnt::new(w, h);
        let plain = layer.extract(&data).unwrap();
        let (fixed, iterations) = layer.untruncate(&plain, 30, 1e-7).unwrap();
        let plain_px = normalized_gaussian_to_pixels(&plain, w as u32, h as u32).unwrap();
        let fixed_px = normalized_gaussian_to_pixels(&fixed, w as u32, h as u32).unwrap();
        // Relative to the spread (the heatmaps are stored as float32).
        let spread = truth.covariance.trace();
        let err = |g: &Gaussian2| {
            (g.mean - truth.mean).norm() / spread.sqrt()
                + (g.covariance - truth.covariance).norm() / spread
        };
        assert!(
            err(&fixed_px) < 1e-6,
            "{}: {fixed_px:?} vs {truth:?} after {iterations}",
            case["file"]
        );
        if case["file"] == "gauss_truncated_128x80.npy" {
            assert!(
                err(&plain_px) > 0.1,
                "the fixture is truncated: {plain_px:?}"
            );
            assert!(iterations > 2 && iterations < 30, "{iterations} renderings");
        } else {
            assert!(
                iterations <= 2,
                "untruncated input needs (almost) no iteration ({iterations})"
            );
        }
    }
}
