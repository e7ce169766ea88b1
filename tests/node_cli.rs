//! `gaussloc node` refuses bad arguments, environment and models before creating any DDS
//! entity (so these tests send no network traffic).

mod common;

use std::process::Command;

use common::model_path;

fn node(args: &[&str], env: &[(&str, &str)]) -> (bool, String) {
    let mut c = Command::new(env!("CARGO_BIN_EXE_gaussloc"));
    c.arg("node").args(args);
    for (k, v) in env {
        c.env(k, v);
    }
    let o = c.output().unwrap();
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn refuses_before_touching_dds() {
    let (ok, err) = node(&["--ros-args", "-p", "bogus:=1"], &[]);
    assert!(!ok && err.contains("unknown parameter \"bogus\""), "{err}");
    let (ok, err) = node(&["--ros-args", "-p", "threads:=many"], &[]);
    assert!(
        !ok && err.contains("parameter \"threads\" must be an integer"),
        "{err}"
    );
    let (ok, err) = node(&["--ros-args", "--params-file", "/nonexistent.yaml"], &[]);
    assert!(!ok && err.contains("/nonexistent.yaml"), "{err}");
    let (ok, err) = node(&["--ros-args", "--log-level", "verbose"], &[]);
    assert!(
        !ok && err.contains("--log-level verbose: \"verbose\" is not a level"),
        "{err}"
    );
    let (ok, err) = node(&["stray"], &[]);
    assert!(
        !ok && err.contains("unexpected argument \"stray\""),
        "{err}"
    );
    let good = format!(
        "model_path:={}",
        model_path("gray_letterbox.onnx").display()
    );
    let (ok, err) = node(&["--ros-args", "-p", &good], &[("ROS_DOMAIN_ID", "999")]);
    assert!(!ok && err.contains("ROS_DOMAIN_ID"), "{err}");
    let bad = format!(
        "model_path:={}",
        model_path("bad_missing_mean.onnx").display()
    );
    let (ok, err) = node(&["--ros-args", "-p", &bad], &[]);
    assert!(!ok && err.contains("gaussloc.mean"), "{err}");
    let (ok, err) = node(&["--model", "/nonexistent/m.onnx"], &[]);
    assert!(
        !ok && err.contains("model file /nonexistent/m.onnx not found"),
        "{err}"
    );
    // Only without the feature: with it, a working CUDA build would go on to start DDS.
    if !cfg!(feature = "cuda") {
        let (ok, err) = node(
            &["--ros-args", "-p", &good, "-p", "execution_provider:=cuda"],
            &[],
        );
        assert!(!ok && err.contains("not compiled in"), "{err}");
    }
}
