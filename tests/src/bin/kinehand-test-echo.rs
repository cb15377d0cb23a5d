//! `kinehand-echo` (the client library's stand-in service), built in this package for the
//! multi-process tests.

fn main() -> std::process::ExitCode {
    kinehand_client::echo::cli_main()
}
