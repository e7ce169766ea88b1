//! Command-line front end (clap). Each subcommand lives in its own file; errors are reported
//! here, at the binary's edge, with their `anyhow` context chain.
use std::io::Write;
use std::process::ExitCode;
use std::sync::atomic::{AtomicU8, Ordering};

use clap::{Parser, Subcommand};

/// `println!` for the commands' tables and frame lines, through [`stdout_line`].
macro_rules! outln {
    () => {
        $crate::cli::stdout_line(format_args!(""))
    };
    ($($arg:tt)*) => {
        $crate::cli::stdout_line(format_args!($($arg)*))
    };
}

mod calibrate;
mod evaluate;
mod labels;
mod node;
mod predict;
mod replay;
mod simulate;
mod triangulate;

#[derive(Parser)]
#[command(
    name = "gaussloc",
    version,
    about = "3-D-aware spacecraft localisation with Gaussian occupancy"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Extend a SPEED/SPEED+ pose list with 3-D-aware Gaussian labels (and heatmaps).
    Labels(labels::LabelsArgs),
    /// Score predicted ellipses against ground truth: the paper's metrics table.
    Evaluate(evaluate::EvaluateArgs),
    /// Triangulate the target's ellipsoid from many views; the paper's Table III experiment.
    Triangulate(triangulate::TriangulateArgs),
    /// Render synthetic data sets and recordings of a TANGO-like target.
    Simulate(simulate::SimulateArgs),
    /// Run the pipeline over a data-set split's images; write the ellipses in the labels format.
    Predict(predict::PredictArgs),
    /// Fit a model's ellipse calibration (its shape-bias correction) on a labelled split.
    Calibrate(calibrate::CalibrateArgs),
    /// Run the localisation pipeline over an MCAP recording, writing the ellipses to a new MCAP.
    Replay(replay::ReplayArgs),
    /// Run the ROS 2 node (images in, ellipses out).
    Node(node::NodeArgs),
}

pub fn main() -> ExitCode {
    let cli = Cli::parse();
    // The node's `--log-level` sets the level of its logs, on stderr as on /rosout.
    let log_level = match &cli.command {
        Command::Node(a) => a.log_level(),
        _ => None,
    };
    init_tracing(log_level);
    let result = match cli.command {
        Command::Labels(a) => labels::run(a),
        Command::Evaluate(a) => evaluate::run(a),
        Command::Triangulate(a) => triangulate::run(a),
        Command::Simulate(a) => Ok(simulate::run(a)),
        Command::Replay(a) => replay::run(a),
        Command::Node(a) => node::run_node(a),
        Command::Predict(a) => predict::run(a),
        Command::Calibrate(a) => calibrate::run(a),
    };
    match result {
        Ok(_) if STDOUT_STATE.load(Ordering::Relaxed) == STDOUT_FAILED => ExitCode::FAILURE,
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {}", error_line(&e));
            ExitCode::FAILURE
        }
    }
}

/// Writes `text` and a final newline to `path`, whole or not at all
/// ([`gaussloc::atomic_file`]); an error names the file. Every JSON output of the CLI goes
/// through it.
pub(crate) fn write_text_file(path: &std::path::Path, text: String) -> anyhow::Result<()> {
    use anyhow::Context;
    gaussloc::atomic_file::write(path, (text + "\n").as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}

/// Refuses to run a command one of whose `outputs` is one of its `inputs`, the same file by
/// any path (a hard or symbolic link too): written whole in its place, the output would replace
/// the input it was made from (`labels --poses train.json --out train.json`). Checked before
/// any work; an output that does not exist yet is no input.
pub(crate) fn check_outputs_are_not_inputs(
    outputs: &[&std::path::Path],
    inputs: &[(&str, &std::path::Path)],
) -> anyhow::Result<()> {
    for out in outputs {
        for (what, input) in inputs {
            // `is_same_file` compares device and inode; an error means one does not exist.
            if same_file::is_same_file(out, input).unwrap_or(false) {
                anyhow::bail!(
                    "the output {} is the {what} {}: it would be overwritten; choose another \
                     output path",
                    out.display(),
                    input.display()
                );
            }
        }
    }
    Ok(())
}

/// Reads `what` (the truth, a prediction set, the ellipses to triangulate) with
/// [`gaussloc::evaluation::read_ellipses`], warning of each row or message skipped and of each
/// damaged chunk of a recording (counted into `read_errors`, for the exit status); an error
/// names `what` and the file.
pub(crate) fn read_ellipse_file(
    path: &std::path::Path,
    topic: &str,
    what: &str,
    read_errors: &mut usize,
) -> anyhow::Result<Vec<gaussloc::evaluation::KeyedEllipse>> {
    use anyhow::Context;
    // A recording's topics are absolute, as rosbag2 writes them: `gaussloc/ellipse` is the
    // `/gaussloc/ellipse` a node in `/` publishes.
    let topic = gaussloc::params::fully_qualified("/", topic);
    let file = gaussloc::evaluation::read_ellipses(path, &topic)
        .with_context(|| format!("reading {what}, {}", path.display()))?;
    for skipped in &file.skipped {
        eprintln!("warning: skipped in {what}: {skipped}");
    }
    for e in &file.read_errors {
        eprintln!("warning: reading {what}: {e}");
    }
    *read_errors += file.read_errors.len();
    Ok(file.ellipses)
}

/// The last line of a command that read on past damage in its inputs: what it printed stands
/// for what could be read, and the exit status (1) says that was not everything.
pub(crate) fn damaged_inputs_status(read_errors: usize) -> std::process::ExitCode {
    if read_errors == 0 {
        return std::process::ExitCode::SUCCESS;
    }
    eprintln!(
        "error: {read_errors} read error{} in the inputs (above): the results are from what \
         could be read",
        if read_errors == 1 { "" } else { "s" }
    );
    std::process::ExitCode::FAILURE
}

/// An error and its causes on one line, as anyhow's `{:#}` writes them, less each cause whose
/// text the error before it already contains. The library's errors name their source in their
/// own message (so that a report that keeps only `to_string()` loses nothing) and also expose it
/// as `source()`, for callers that walk the chain; printed as a chain, it would come twice
/// ("x.mcap: No such file or directory: No such file or directory").
pub(crate) fn error_line(e: &anyhow::Error) -> String {
    let mut line = String::new();
    let mut previous = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if previous.is_empty() || !previous.contains(&text) {
            if !line.is_empty() {
                line.push_str(": ");
            }
            line.push_str(&text);
        }
        previous = text;
    }
    line
}

const STDOUT_OPEN: u8 = 0;
const STDOUT_CLOSED: u8 = 1;
const STDOUT_FAILED: u8 = 2;
static STDOUT_STATE: AtomicU8 = AtomicU8::new(STDOUT_OPEN);

/// Writes one line to standard output. `println!` panics when the reader has gone
/// (`gaussloc evaluate ... | head`); a closed pipe only means nobody wants more lines, so the rest
/// are dropped and the command carries on (a replay still writes its whole output MCAP). Any
/// other write error (a full disk behind `>`) is reported once, and the command then exits
/// non-zero, its other outputs written.
pub(crate) fn stdout_line(line: std::fmt::Arguments) {
    if STDOUT_STATE.load(Ordering::Relaxed) != STDOUT_OPEN {
        return;
    }
    let mut out = std::io::stdout().lock();
    if let Err(e) = writeln!(out, "{line}").and_then(|()| out.flush()) {
        if e.kind() == std::io::ErrorKind::BrokenPipe {
            STDOUT_STATE.store(STDOUT_CLOSED, Ordering::Relaxed);
        } else {
            STDOUT_STATE.store(STDOUT_FAILED, Ordering::Relaxed);
            eprintln!("error: writing to standard output: {e}");
        }
    }
}

/// Logs go to stderr through `tracing`; `RUST_LOG` sets the filter, else the node's
/// `--log-level` (default `info`), with RustDDS's chatty discovery logs at `warn` at most.
/// Colours only on a terminal: a log file or a `2>&1 | grep` gets plain text.
fn init_tracing(log_level: Option<gaussloc::params::LogSeverity>) {
    use std::io::IsTerminal;
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| EnvFilter::new(default_filter(log_level)));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
}

/// The `tracing` filter for a `--log-level` (none: `info`): RustDDS's own logs no lower than
/// `warn`, which at `info` and `debug` are its discovery chatter.
fn default_filter(log_level: Option<gaussloc::params::LogSeverity>) -> String {
    let level = log_level.map_or(tracing::Level::INFO, |l| l.tracing_level());
    if level > tracing::Level::WARN {
        format!("{level},rustdds=warn")
    } else {
        level.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::error_line;

    #[test]
    fn the_log_level_sets_the_filter() {
        use gaussloc::params::LogSeverity;
        assert_eq!(super::default_filter(None), "INFO,rustdds=warn");
        assert_eq!(
            super::default_filter(Some(LogSeverity::Debug)),
            "DEBUG,rustdds=warn"
        );
        assert_eq!(super::default_filter(Some(LogSeverity::Warn)), "WARN");
        assert_eq!(super::default_filter(Some(LogSeverity::Fatal)), "ERROR");
    }
    use anyhow::Context;

    #[test]
    fn error_line_writes_each_cause_once() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "No such file");
        let err = gaussloc::recording::RecordingError::Io {
            path: "x.mcap".into(),
            source: io,
        };
        let e = anyhow::Error::new(err).context("replaying x.mcap");
        assert_eq!(
            format!("{e:#}"),
            "replaying x.mcap: x.mcap: No such file: No such file"
        );
        assert_eq!(error_line(&e), "replaying x.mcap: x.mcap: No such file");
        // A cause its parent does not spell out is kept.
        let e = Err::<(), _>(std::io::Error::other("disk full"))
            .context("writing out.json")
            .unwrap_err();
        assert_eq!(error_line(&e), "writing out.json: disk full");
    }
}
