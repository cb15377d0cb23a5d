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
//! the transport fails while running. All of it is [`kinehand_service::cli_main`], which the
//! multi-process tests build as their own binary.

fn main() -> std::process::ExitCode {
    kinehand_service::cli_main()
}
