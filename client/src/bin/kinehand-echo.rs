//! `kinehand-echo`: the stand-in service and helper processes of the client library; the
//! program is [`kinehand_client::echo`].

fn main() -> std::process::ExitCode {
    kinehand_client::echo::cli_main()
}
