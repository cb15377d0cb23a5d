//! A child process for the multi-process tests: stdout lines on a channel, stderr kept
//! (and echoed, tagged), every wait bounded, and SIGKILL plus reaping on drop, so a test
//! that fails half-way leaves no process behind.

use std::io::{BufRead, BufReader, Read};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A running child; see the crate docs.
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

    /// Waits up to `limit` for the process to end (panics when it does not, and the drop
    /// kills it) and returns its exit and the output not read yet.
    pub fn finish(mut self, limit: Duration) -> Finished {
        let status = self.wait(limit);
        // Both pipes are closed: every line is in the channel.
        let stdout: Vec<String> = self.lines.try_iter().collect();
        Finished {
            status,
            stdout: stdout.join("\n"),
            stderr: self.stderr_text(),
        }
    }

    /// SIGTERM, then [`Proc::finish`] within `limit`.
    pub fn terminate(self, limit: Duration) -> Finished {
        self.signal("TERM");
        self.finish(limit)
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

    /// SIGSTOP, returning once every thread of the process has stopped (within 5 s): the
    /// signal only reaches a running thread when it next enters the kernel, so a test that
    /// sends frames right after `kill -STOP` could otherwise have some of them taken.
    pub fn stop(&self) {
        self.signal("STOP");
        let tasks = format!("/proc/{}/task", self.child.id());
        let stopped = || {
            std::fs::read_dir(&tasks).is_ok_and(|dir| {
                dir.flatten().all(|t| {
                    std::fs::read_to_string(t.path().join("stat")).is_ok_and(|stat| {
                        // The state follows the parenthesized command name.
                        stat.rsplit_once(')')
                            .is_some_and(|(_, rest)| rest.trim_start().starts_with('T'))
                    })
                })
            })
        };
        let deadline = Instant::now() + Duration::from_secs(5);
        while !stopped() {
            assert!(
                Instant::now() < deadline,
                "{} did not stop within 5 s",
                self.name
            );
            std::thread::sleep(Duration::from_millis(1));
        }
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

/// How a process ended ([`Proc::finish`]).
#[derive(Debug, Clone)]
pub struct Finished {
    /// The exit status.
    pub status: ExitStatus,
    /// The stdout lines not read before the finish, joined by newlines.
    pub stdout: String,
    /// All of stderr.
    pub stderr: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sh(script: &str) -> Command {
        let mut c = Command::new("sh");
        c.args(["-c", script]);
        c
    }

    #[test]
    fn finish_returns_the_exit_and_the_output_not_read_yet() {
        let mut p = Proc::spawn("sh", sh("echo one; echo two; echo oops >&2; exit 3"));
        assert_eq!(p.expect("one", Duration::from_secs(10)), "one");
        let f = p.finish(Duration::from_secs(10));
        assert_eq!(f.status.code(), Some(3));
        assert_eq!(f.stdout, "two");
        assert_eq!(f.stderr, "oops");
    }

    #[test]
    fn a_wait_is_bounded_and_the_drop_kills_the_process() {
        let mut p = Proc::spawn("sleep", sh("exec sleep 30"));
        let start = Instant::now();
        assert!(p.wait_timeout(Duration::from_millis(200)).is_none());
        assert!(start.elapsed() < Duration::from_secs(5));
        let proc_dir = format!("/proc/{}", p.pid());
        assert!(std::path::Path::new(&proc_dir).exists());
        drop(p);
        // Killed and reaped: the pid is gone.
        assert!(!std::path::Path::new(&proc_dir).exists());
    }

    #[test]
    fn terminate_sends_sigterm() {
        use std::os::unix::process::ExitStatusExt;
        let mut p = Proc::spawn("sleep", sh("echo up; exec sleep 30"));
        p.expect("up", Duration::from_secs(10));
        let f = p.terminate(Duration::from_secs(10));
        assert_eq!(f.status.signal(), Some(15));
        assert!(f.stdout.is_empty());
    }
}
