//! `gaussloc node [--model M] [--ros-args …]`: the ROS 2 node.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result};
use clap::Args;

use gaussloc::inference::resolve_model_path;
use gaussloc::node::{DdsEnv, Start, load_pipeline, run};
use gaussloc::params::RosArgs;

#[derive(Args, Debug)]
pub struct NodeArgs {
    /// Model (overrides the `model_path` parameter; default: the bundled models/gaussloc.onnx).
    #[arg(long)]
    model: Option<PathBuf>,
    /// ROS arguments: `--ros-args --params-file F -p name:=value -r __ns:=/x -r __node:=n`.
    #[arg(
        trailing_var_arg = true,
        allow_hyphen_values = true,
        value_name = "ROS_ARGS"
    )]
    ros_args: Vec<String>,
}

impl NodeArgs {
    /// The node logger's `--log-level`, read before logging starts (a bad command line is
    /// reported by [`run_node`]).
    pub fn log_level(&self) -> Option<gaussloc::params::LogSeverity> {
        let ros = RosArgs::parse(&self.ros_args).ok()?;
        ros.log_level(&ros.names("gaussloc").ok()?)
    }
}

pub fn run_node(a: NodeArgs) -> Result<std::process::ExitCode> {
    let ros = RosArgs::parse(&a.ros_args)?;
    if let Some(extra) = ros.other.first() {
        anyhow::bail!("unexpected argument {extra:?} (ROS arguments go after --ros-args)");
    }
    let (mut params, names) = ros.resolve("gaussloc")?;
    if let Some(level) = ros.log_level(&names) {
        gaussloc::node::set_rosout_level(level);
    }
    for rule in ros.unsupported_remaps(&names.name) {
        tracing::warn!("remap {rule} ignored: service remaps are not supported");
    }
    if let Some(m) = &a.model {
        params.model_path = m.display().to_string();
    }
    let env = DdsEnv::from_env()?;
    let start = if params.lifecycle {
        // Managed: `configure` loads the model (and says so on /rosout when it cannot).
        Start::Managed
    } else {
        let model_path = resolve_model_path(&params.model_path);
        let pipeline = load_pipeline(&params)
            .with_context(|| format!("loading the model {}", model_path.display()))?;
        let spec = pipeline.spec();
        tracing::info!(
            model = %model_path.display(),
            input = %format!("{}x{}", spec.width, spec.height),
            ellipse_calibration = spec.ellipse_calibration.is_some() && params.ellipse_calibration,
            detections_covariance = %gaussloc::calibration::centre_covariance_text(
                spec.centre_uncertainty.as_ref()
            ),
            "model loaded"
        );
        Start::Loaded(Box::new(pipeline))
    };
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            // Second signal: leave now.
            std::process::exit(130);
        }
    })
    .context("installing the SIGINT/SIGTERM handler")?;
    tracing::info!(node = %names.fully_qualified(), domain = env.domain_id, localhost_only = env.localhost_only, "starting");
    let stats = run(&params, &names, &env, start, stop)?;
    tracing::info!(?stats, "stopped");
    Ok(std::process::ExitCode::SUCCESS)
}
