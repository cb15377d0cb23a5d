//! Helpers shared by the cross-component tests in `tests/` (and the estimator and CLI tests):
//! the project's Python, an exported test model, and [`process::Proc`] for the multi-process
//! tests.

use std::path::{Path, PathBuf};
use std::process::Command;

/// The workspace root.
pub fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits in the workspace")
        .to_path_buf()
}

/// The project's Python: `$KINEHAND_PYTHON`, else the project-local venv.
pub fn python() -> PathBuf {
    match std::env::var_os("KINEHAND_PYTHON") {
        Some(p) => p.into(),
        None => workspace_root().join(".venv/bin/python"),
    }
}

/// Export an untrained cascade of `kind` with `stages` ("box,rot,scale" or "none") into `dir`,
/// exactly as training exports one (`python -m kinehand_training.export_test_model`).
pub fn export_test_model(dir: &Path, kind: &str, stages: &str) {
    let status = Command::new(python())
        .args(["-m", "kinehand_training.export_test_model", "--out"])
        .arg(dir)
        .args(["--kind", kind, "--stages", stages])
        .current_dir(workspace_root().join("training"))
        .status()
        .expect("run the project's python (scripts/env.sh makes .venv)");
    assert!(
        status.success(),
        "export of a {kind} {stages} test model failed"
    );
}

pub mod process {
    //! A child process for the multi-process tests: stdout lines on a channel, stderr kept
    //! (and echoed, tagged), every wait bounded, and SIGKILL plus reaping on drop, so a test
    //! that fails half-way leaves no process behind.

    use std::io::{BufRead, BufReader, Read};
    use std::process::{Child, Command, ExitStatus, Stdio};
    use std::sync::mpsc::{channel, Receiver, RecvTimeoutError};
    use std::sync::{Arc, Mutex};
    use std::time::{Duration, Instant};

    /// A running child; see the module docs.
    pub struct Proc {
        name: String,
        child: Child,
        lines: Receiver<String>,
        stderr: Arc<Mutex<Vec<String>>>,
        /// One message per output pipe at its end of file: the event that the process is gone.
        closed: Receiver<()>,
        open_pipes: usize,
    }

    fn forward(
        pipe: impl Read + Send + 'static,
        mut each: impl FnMut(String) + Send + 'static,
        closed: std::sync::mpsc::Sender<()>,
    ) {
        std::thread::spawn(move || {
            for line in BufReader::new(pipe).lines().map_while(Result::ok) {
                each(line);
            }
            let _ = closed.send(());
        });
    }

    impl Proc {
        /// Starts `command` with stdin closed and stdout and stderr piped.
        pub fn spawn(name: &str, mut command: Command) -> Proc {
            let mut child = command
                .stdin(Stdio::null())
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap_or_else(|e| panic!("spawn {name} ({command:?}): {e}"));
            let (closed_tx, closed) = channel();
            let (tx, lines) = channel();
            forward(
                child.stdout.take().expect("piped stdout"),
                move |line| {
                    // The receiver may be gone at the end of a test; the line is not needed then.
                    let _ = tx.send(line);
                },
                closed_tx.clone(),
            );
            let stderr = Arc::new(Mutex::new(Vec::new()));
            let sink = Arc::clone(&stderr);
            let tag = name.to_owned();
            forward(
                child.stderr.take().expect("piped stderr"),
                move |line| {
                    eprintln!("[{tag}] {line}");
                    sink.lock().unwrap().push(line);
                },
                closed_tx,
            );
            Proc {
                name: name.to_owned(),
                child,
                lines,
                stderr,
                closed,
                open_pipes: 2,
            }
        }

        /// The process id.
        pub fn pid(&self) -> u32 {
            self.child.id()
        }

        /// The next stdout line, or `None` at the end of output or after `timeout`.
        pub fn line(&self, timeout: Duration) -> Option<String> {
            self.lines.recv_timeout(timeout).ok()
        }

        /// Waits for a stdout line starting with `start` (others are skipped) and returns it;
        /// panics with the process's stderr when none comes within `timeout`.
        pub fn expect(&mut self, start: &str, timeout: Duration) -> String {
            let deadline = Instant::now() + timeout;
            loop {
                let left = deadline.saturating_duration_since(Instant::now());
                match self.line(left) {
                    Some(l) if l.starts_with(start) => return l,
                    Some(_) => continue,
                    None => {
                        let status = self.child.try_wait().ok().flatten();
                        panic!(
                            "{}: no line starting {start:?} within {timeout:?} (exit: {status:?}); stderr:\n{}",
                            self.name,
                            self.stderr_text()
                        )
                    }
                }
            }
        }

        /// Everything the process wrote on stderr so far.
        pub fn stderr_text(&self) -> String {
            self.stderr.lock().unwrap().join("\n")
        }

        /// Whether the process still runs.
        pub fn is_running(&mut self) -> bool {
            matches!(self.child.try_wait(), Ok(None))
        }

        /// Waits up to `timeout` for the process to end; `None` when it still runs. Its
        /// output stays readable ([`Proc::line`], [`Proc::stderr_text`], complete once this
        /// returns `Some`).
        pub fn wait_timeout(&mut self, timeout: Duration) -> Option<ExitStatus> {
            let deadline = Instant::now() + timeout;
            // Both pipes closing is the event; the exit status follows at once.
            while self.open_pipes > 0 {
                let left = deadline.saturating_duration_since(Instant::now());
                match self.closed.recv_timeout(left) {
                    Ok(()) => self.open_pipes -= 1,
                    Err(RecvTimeoutError::Timeout) => return None,
                    Err(RecvTimeoutError::Disconnected) => break,
                }
            }
            loop {
                if let Some(status) = self.child.try_wait().expect("try_wait") {
                    return Some(status);
                }
                if Instant::now() >= deadline {
                    return None;
                }
                // Pipes closed but not yet reaped: the kernel is finishing the exit.
                std::thread::sleep(Duration::from_millis(5));
            }
        }

        /// Waits up to `timeout` for the process to end; panics when it does not.
        pub fn wait(&mut self, timeout: Duration) -> ExitStatus {
            match self.wait_timeout(timeout) {
                Some(status) => status,
                None => panic!(
                    "{} did not exit within {timeout:?}; stderr:\n{}",
                    self.name,
                    self.stderr_text()
                ),
            }
        }

        /// Sends `signal` (a `kill` name: `TERM`, `STOP`, `CONT`, …).
        pub fn signal(&self, signal: &str) {
            let pid = self.child.id().to_string();
            let ok = Command::new("kill")
                .args([&format!("-{signal}"), &pid])
                .status()
                .is_ok_and(|s| s.success());
            assert!(ok, "kill -{signal} {pid} ({})", self.name);
        }

        /// SIGKILL and reap.
        pub fn kill(&mut self) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }

    impl Drop for Proc {
        fn drop(&mut self) {
            self.kill();
        }
    }
}
