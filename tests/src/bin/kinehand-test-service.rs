//! `kinehand-service`, built in this package for the multi-process tests.

fn main() -> std::process::ExitCode {
    kinehand_service::cli_main()
}
