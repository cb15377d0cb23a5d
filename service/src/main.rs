//! `kinehand-service`: parses the command line, sets up logging and runs the service.
//!
//! ```text
//! kinehand-service [--config FILE] [--model-dir DIR] [--prefix P] [--streams 0,1] [--workers N]
//!                  [--max-batch N] [--batch-window-us US] [--latency-budget-ms MS]
//!                  [--device cpu|cuda] [--torch-threads N] [--spin] [--stats-interval-ms MS]
//!                  [--run-seconds S]
//! ```
//!
//! Prints `ready` on stdout once it serves and a summary table at exit; logs go to stderr
//! (`KINEHAND_LOG=debug` for more). Exit codes: 0 after a clean stop (SIGINT, SIGTERM,
//! `--run-seconds`), 2 when the configuration, the model or the device is unusable, 1 when
//! the transport fails while running.

use std::process::ExitCode;

use clap::Parser;
use kinehand_service::{run, Cli};

fn main() -> ExitCode {
    // iceoryx2 warns on stderr that no config file exists; IOX2_LOG_LEVEL=info brings it back.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let filter = tracing_subscriber::EnvFilter::try_from_env("KINEHAND_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .init();

    let cli = Cli::parse();
    let config = match cli.config() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("kinehand-service: {e}");
            return ExitCode::from(2);
        }
    };
    match run(config) {
        Ok(summary) => {
            print!("{summary}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("kinehand-service: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
