//! `kinehand`: one tool, one subcommand module each.
//!
//! Started under the name `kinehand-service` (argv[0]), the binary is the service program
//! itself ([`kinehand_service::cli_main`]): `demo` and `bench` start their service that way,
//! so it is always the same build as the tool (same wire version) and needs no second binary.

use clap::{Parser, Subcommand};

mod args;
mod commands;
mod live;
mod plot;

#[derive(Parser)]
#[command(
    name = "kinehand",
    version,
    about = "Model-based hand pose estimation: tools"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Fit the hand model to a dataset's joint labels (inverse kinematics).
    Fit(commands::fit::FitArgs),
    /// Evaluate predictions against labels: mean 3D error, per joint, within-D curve.
    Score(commands::score::ScoreArgs),
    /// Run exported models over prepared test shards: the paper's tables, seen / unseen.
    Eval(commands::eval::EvalArgs),
    /// The live demo: the service, a synthetic camera and a watcher for a few seconds; a
    /// summary and PNG snapshots of the estimated skeletons.
    Demo(commands::demo::DemoArgs),
    /// Plot `kinehand eval` reports: error against the number of training subjects.
    StudyPlot(commands::study::StudyPlotArgs),
    /// Hand-model demo: random hands through FKINE and back through IK.
    HandDemo(commands::hand_demo::HandDemoArgs),
    /// Send depth frames to the service: synthetic motion or a dataset replay.
    #[command(subcommand)]
    Camera(commands::camera::CameraCommand),
    /// Print a stream's results once a second: rate, latency, statuses, error vs ground truth.
    Watch(commands::watch::WatchArgs),
    /// Load generator: offered vs sustained frames/s, latency, lost, late, CPU.
    Bench(commands::bench::BenchArgs),
    /// Fuzz the service end to end: mutated frames over iceoryx2, every one answered.
    Fuzz(commands::fuzz::FuzzArgs),
    /// Soak: service, camera and consumer for minutes; memory, fds and shared memory watched.
    Soak(commands::soak::SoakArgs),
    /// Shape lock-in: the mean joint error and the bone-length wobble of unseen subjects'
    /// synthetic motion through the service, without lock-in and with it (FKINE or IK).
    LockIn(commands::lockin::LockInArgs),
    /// Smoothing and prediction: the client's One Euro filter and pose_at measured on a still
    /// and a moving synthetic hand through the service (jitter, lag, prediction error).
    Smoothing(commands::smoothing::SmoothingArgs),
    /// Record a live stream (frames, results, settings, model) or convert a dataset folder
    /// into an MCAP recording.
    Record(commands::record::RecordArgs),
    /// Recordings: read one back and check it.
    #[command(subcommand)]
    Recording(commands::record::RecordingCommand),
    /// Write the golden FKINE vectors both test suites read.
    Golden(commands::golden::GoldenArgs),
    /// A PNG of a frame or its pre-processed crop with the labels drawn on it.
    View(commands::view::ViewArgs),
    /// Training sets as pre-processed `.npy` shards: synthetic subjects, or a real dataset.
    #[command(subcommand)]
    Data(commands::data::DataCommand),
}

/// The argv[0] under which this binary runs the service.
pub const SERVICE_ARG0: &str = "kinehand-service";

fn main() -> std::process::ExitCode {
    let arg0 = std::env::args_os().next().unwrap_or_default();
    if std::path::Path::new(&arg0).file_name() == Some(std::ffi::OsStr::new(SERVICE_ARG0)) {
        return kinehand_service::cli_main();
    }
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // What `main() -> anyhow::Result` prints: the error and its causes.
            eprintln!("Error: {e:?}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> anyhow::Result<()> {
    // iceoryx2 warns on stderr that no config file exists; IOX2_LOG_LEVEL=info brings it back.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    match Cli::parse().command {
        Command::Fit(a) => commands::fit::run(a),
        Command::Score(a) => commands::score::run(a),
        Command::Eval(a) => commands::eval::run(a),
        Command::Demo(a) => commands::demo::run(a),
        Command::HandDemo(a) => commands::hand_demo::run(a),
        Command::StudyPlot(a) => commands::study::run(a),
        Command::Camera(c) => commands::camera::run(c),
        Command::Watch(a) => commands::watch::run(a),
        Command::Bench(a) => commands::bench::run(a),
        Command::Fuzz(a) => commands::fuzz::run(a),
        Command::Soak(a) => commands::soak::run(a),
        Command::LockIn(a) => commands::lockin::run(a),
        Command::Smoothing(a) => commands::smoothing::run(a),
        Command::Record(a) => commands::record::run(a),
        Command::Recording(c) => commands::record::run_recording(c),
        Command::Golden(a) => commands::golden::run(a),
        Command::View(a) => commands::view::run(a),
        Command::Data(c) => commands::data::run(c),
    }
}
