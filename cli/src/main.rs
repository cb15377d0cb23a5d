//! `kinehand`: one tool, one subcommand module each.

use clap::{Parser, Subcommand};

mod commands;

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
    /// Hand-model demo: random hands through FKINE and back through IK.
    Demo(commands::demo::DemoArgs),
    /// Write the golden FKINE vectors both test suites read.
    Golden(commands::golden::GoldenArgs),
    /// A PNG of a frame or its pre-processed crop with the labels drawn on it.
    View(commands::view::ViewArgs),
    /// Training sets as pre-processed `.npy` shards: synthetic subjects, or a real dataset.
    #[command(subcommand)]
    Data(commands::data::DataCommand),
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Fit(a) => commands::fit::run(a),
        Command::Score(a) => commands::score::run(a),
        Command::Eval(a) => commands::eval::run(a),
        Command::Demo(a) => commands::demo::run(a),
        Command::Golden(a) => commands::golden::run(a),
        Command::View(a) => commands::view::run(a),
        Command::Data(c) => commands::data::run(c),
    }
}
