//! `kinehand-datagen`: the data tools that need no libtorch (the same code as `kinehand data
//! stream`), for machines that only render.
//!
//!     kinehand-datagen data stream --base-seed 100000 --count 8192 --background > frames.bin
//!
//! (`data stream`, as the `kinehand` binary names it, so the trainer takes either as
//! `KINEHAND_BIN`.)

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "kinehand-datagen", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Training data.
    #[command(subcommand)]
    Data(Data),
}

#[derive(Subcommand)]
enum Data {
    /// Synthetic training frames on standard output, each a hand of its own, pre-processed and
    /// pooled (the trainer's fresh data: training/kinehand_training/stream.py).
    Stream(kinehand_datagen::stream::StreamArgs),
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Data(Data::Stream(a)) => kinehand_datagen::stream::run(a),
    }
}
