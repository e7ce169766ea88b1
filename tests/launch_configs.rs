//! The shipped parameter files load, and `default.yaml` is exactly the defaults.

use std::path::PathBuf;

use gaussloc::params::NodeParams;

fn config(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("launch-configs")
        .join(name)
}

#[test]
fn default_yaml_is_the_defaults() {
    assert_eq!(
        NodeParams::from_file(&config("default.yaml")).unwrap(),
        NodeParams::default()
    );
}

#[test]
fn scenario_files_load() {
    for name in ["approach.yaml", "flyaround.yaml", "tumbling.yaml"] {
        let p = NodeParams::from_file(&config(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(p.image_topic, "/camera/image_raw", "{name}");
        // The simulator's target is TANGO, whose size the triangulation may then take as known.
        assert_eq!(
            p.ellipsoid.options.known_dimensions,
            Some([0.80, 0.75, 0.32]),
            "{name}"
        );
    }
    assert_eq!(
        NodeParams::from_file(&config("approach.yaml"))
            .unwrap()
            .image_qos
            .depth,
        1
    );
}

#[test]
fn launch_file_passes_the_params_file() {
    let text = std::fs::read_to_string(config("gaussloc.launch.py")).unwrap();
    assert!(
        text.contains("ExecuteProcess")
            && text.contains("--params-file")
            && text.contains("\"params\"")
    );
    // The managed-node switch reaches the node as its parameter, only when given (`-p` would
    // override a params file's `lifecycle: true`).
    assert!(text.contains("if lifecycle:") && text.contains("f\"lifecycle:={lifecycle}\""));
    // The log level as the ROS argument (a RUST_LOG set by the launch file would override
    // it on stderr).
    assert!(
        text.contains("cmd += [\"--log-level\", log_level]")
            && text.contains("env[\"RUST_LOG\"] = log_level")
    );
}

/// `default.yaml` is the user's template: it spells out every declared parameter, not only the
/// ones whose defaults happen to be written down (a missing one would still load as its default
/// and pass `default_yaml_is_the_defaults`).
#[test]
fn default_yaml_names_every_parameter() {
    let text = std::fs::read_to_string(config("default.yaml")).unwrap();
    let in_file: std::collections::BTreeSet<String> =
        gaussloc::params::parse_params_yaml(&text, "/gaussloc")
            .unwrap()
            .into_iter()
            .map(|(name, _)| name)
            .collect();
    let missing: Vec<String> = NodeParams::default()
        .to_parameters()
        .into_iter()
        .map(|(name, _)| name)
        .filter(|name| !in_file.contains(name))
        .collect();
    assert!(missing.is_empty(), "default.yaml lacks {missing:?}");
}
