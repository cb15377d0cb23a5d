//! The `kinehand-service` process that `demo` and `bench` start, watch and stop: spawned from
//! the binary next to this executable, ready when it prints `ready`, stopped with SIGTERM
//! (SIGKILL if it does not exit in time, or when the tool itself fails).

use anyhow::{bail, Context, Result};
use clap::Args;
use std::collections::VecDeque;
use std::ffi::OsString;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{mpsc, Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Options passed through to `kinehand-service` (unset: the service's defaults).
#[derive(Args, Clone, Default)]
pub struct ServiceArgs {
    /// The service's own tuning flags, under the same names.
    #[command(flatten, next_help_heading = "Service options")]
    pub tuning: kinehand_service::Tuning,
    /// A TOML config file for the service (the options above override it).
    #[arg(long, value_name = "FILE")]
    pub service_config: Option<PathBuf>,
    /// A `kinehand-service` binary to run (default: this executable, started as
    /// `kinehand-service`).
    #[arg(long, value_name = "FILE")]
    pub service_bin: Option<PathBuf>,
}

impl ServiceArgs {
    /// Whether any option was given.
    pub fn is_set(&self) -> bool {
        !self.tuning.is_empty() || self.service_config.is_some() || self.service_bin.is_some()
    }

    /// The options as the service's command line gets them (empty: its defaults).
    pub fn describe(&self) -> String {
        let args: Vec<String> = self
            .to_args()
            .iter()
            .map(|a| a.to_string_lossy().into_owned())
            .collect();
        args.join(" ")
    }

    fn to_args(&self) -> Vec<OsString> {
        let mut a: Vec<OsString> = self.tuning.to_args().into_iter().map(Into::into).collect();
        if let Some(c) = &self.service_config {
            a.push("--config".into());
            a.push(c.clone().into());
        }
        a
    }
}

/// The workspace root this binary was built from (for defaults like `models/default` when
/// the tool runs from elsewhere).
fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default()
}

/// A model folder: as given when it exists, else (for a relative path) under the workspace
/// root this binary was built from.
pub fn resolve_model(dir: &Path) -> Result<PathBuf> {
    if dir.join("manifest.json").is_file() {
        return Ok(dir.to_path_buf());
    }
    if dir.is_relative() {
        let in_root = workspace_root().join(dir);
        if in_root.join("manifest.json").is_file() {
            return Ok(in_root);
        }
    }
    bail!(
        "no exported model at {} (a folder with manifest.json and cascade.pt); pass --model DIR",
        dir.display()
    )
}

/// The service command: `--service-bin` when given, else this executable started as
/// `kinehand-service` (see `main.rs`), which is always the same build as the tool. A
/// separately built `kinehand-service` can be stale (an older wire version, refused by
/// iceoryx2's type check), and Cargo builds it for tests only where its package has
/// integration tests.
fn service_command(explicit: Option<&Path>) -> Result<(Command, String)> {
    if let Some(p) = explicit {
        if !p.is_file() {
            bail!("--service-bin {}: no such file", p.display());
        }
        return Ok((Command::new(p), p.display().to_string()));
    }
    let exe = std::env::current_exe().context("cannot find this executable")?;
    let mut command = Command::new(&exe);
    {
        use std::os::unix::process::CommandExt;
        command.arg0(crate::SERVICE_ARG0);
    }
    Ok((
        command,
        format!("{} as {}", exe.display(), crate::SERVICE_ARG0),
    ))
}

/// The last lines the service wrote on stderr, and its `serving …` line (its settings).
#[derive(Default)]
struct Log {
    tail: VecDeque<String>,
    serving: Option<String>,
    /// Lines that report a caught panic.
    panics: u64,
}

const LOG_TAIL_LINES: usize = 30;
/// Loading the model and warming every batch size up takes seconds; on a busy machine more.
const READY_TIMEOUT: Duration = Duration::from_secs(180);
const STOP_TIMEOUT: Duration = Duration::from_secs(20);

/// How long a tool waits, at most, for the service's ports after opening its own (the service
/// is ready by then: [`ServiceProcess`] waited for its ready line).
const CONNECT_TIMEOUT: Duration = Duration::from_secs(10);

/// Waits until the service takes the stream's frames and publishes its results, as seen from
/// both of the tool's ports; an error when it does not within [`CONNECT_TIMEOUT`].
pub fn wait_for_service(
    producer: &kinehand_client::Producer,
    consumer: &kinehand_client::Consumer,
) -> Result<()> {
    if !(producer.wait_for_service(CONNECT_TIMEOUT) && consumer.wait_for_service(CONNECT_TIMEOUT)) {
        bail!(
            "the service's ports for stream {} did not appear within {CONNECT_TIMEOUT:?}",
            producer.stream()
        );
    }
    Ok(())
}

/// A running `kinehand-service`.
pub struct ServiceProcess {
    child: Option<Child>,
    /// What runs: the binary (and the name it runs as).
    pub program: String,
    log: Arc<Mutex<Log>>,
    stdout: Option<JoinHandle<Vec<String>>>,
}

/// How the service ended.
pub struct ServiceExit {
    pub status: ExitStatus,
    /// What it printed on stdout after `ready` (its summary table).
    pub summary: Vec<String>,
    /// Whether it had to be killed after not stopping on SIGTERM in time.
    pub killed: bool,
    /// The last lines of its stderr ([`ServiceProcess::log_tail`]).
    pub log_tail: String,
}

impl ServiceProcess {
    /// Starts the service on `model` under `prefix` and waits for `ready`.
    pub fn start(model: &Path, prefix: &str, args: &ServiceArgs) -> Result<ServiceProcess> {
        let (mut command, program) = service_command(args.service_bin.as_deref())?;
        command
            .arg("--model-dir")
            .arg(model)
            .arg("--prefix")
            .arg(prefix)
            .args(args.to_args())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        // The service must not outlive this tool, even when the tool is killed: ask the
        // kernel to send it SIGTERM when its parent (this thread) exits.
        #[cfg(target_os = "linux")]
        {
            use std::os::unix::process::CommandExt;
            // SAFETY: the closure only makes the prctl system call, which is
            // async-signal-safe and touches no memory of the parent.
            unsafe {
                command.pre_exec(|| {
                    rustix::process::set_parent_process_death_signal(Some(
                        rustix::process::Signal::TERM,
                    ))
                    .map_err(std::io::Error::from)
                });
            }
        }
        let mut child = command
            .spawn()
            .with_context(|| format!("cannot start {program}"))?;
        let log = Arc::new(Mutex::new(Log::default()));
        let stderr = child.stderr.take().expect("piped stderr");
        let log_w = Arc::clone(&log);
        std::thread::Builder::new()
            .name("service-stderr".into())
            .spawn(move || {
                for line in BufReader::new(stderr).lines().map_while(|l| l.ok()) {
                    let mut log = log_w.lock().unwrap_or_else(|p| p.into_inner());
                    if log.serving.is_none() && line.contains("serving streams") {
                        log.serving = Some(line.clone());
                    }
                    if line.contains("panicked") {
                        log.panics += 1;
                    }
                    if log.tail.len() == LOG_TAIL_LINES {
                        log.tail.pop_front();
                    }
                    log.tail.push_back(line);
                }
            })?;
        let stdout = child.stdout.take().expect("piped stdout");
        let (ready_tx, ready_rx) = mpsc::channel();
        let stdout = std::thread::Builder::new()
            .name("service-stdout".into())
            .spawn(move || {
                let mut after = Vec::new();
                let mut ready = Some(ready_tx);
                for line in BufReader::new(stdout).lines().map_while(|l| l.ok()) {
                    if line.trim() == "ready" {
                        if let Some(tx) = ready.take() {
                            let _ = tx.send(());
                            continue;
                        }
                    }
                    after.push(line);
                }
                after
            })?;
        let mut process = ServiceProcess {
            child: Some(child),
            log,
            stdout: Some(stdout),
            program,
        };
        match ready_rx.recv_timeout(READY_TIMEOUT) {
            Ok(()) => {
                // The settings line comes before `ready`, but on the other pipe: give its
                // reader a moment.
                let until = Instant::now() + Duration::from_secs(2);
                while process.serving_line().is_none() && Instant::now() < until {
                    std::thread::sleep(Duration::from_millis(10));
                }
                Ok(process)
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                let status = process.child_mut().wait().ok();
                // The stderr thread may still be reading the last lines.
                std::thread::sleep(Duration::from_millis(100));
                bail!(
                    "kinehand-service exited before it was ready ({}):\n{}",
                    status.map_or("unknown status".into(), |s| s.to_string()),
                    process.log_tail()
                )
            }
            Err(mpsc::RecvTimeoutError::Timeout) => bail!(
                "kinehand-service was not ready after {} s:\n{}",
                READY_TIMEOUT.as_secs(),
                process.log_tail()
            ),
        }
    }

    fn child_mut(&mut self) -> &mut Child {
        self.child.as_mut().expect("the child is there until stop")
    }

    pub fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    /// The service's own log line with its settings (`serving streams … workers … budget …`).
    pub fn serving_line(&self) -> Option<String> {
        let log = self.log.lock().unwrap_or_else(|p| p.into_inner());
        log.serving.as_ref().map(|l| {
            // Without the log's timestamp and level.
            match l.find("serving streams") {
                Some(i) => l[i..].to_owned(),
                None => l.clone(),
            }
        })
    }

    /// How many of its log lines so far reported a caught panic.
    pub fn logged_panics(&self) -> u64 {
        self.log.lock().unwrap_or_else(|p| p.into_inner()).panics
    }

    /// The last lines of its stderr.
    pub fn log_tail(&self) -> String {
        let log = self.log.lock().unwrap_or_else(|p| p.into_inner());
        log.tail
            .iter()
            .map(|l| format!("  | {l}"))
            .collect::<Vec<_>>()
            .join("\n")
    }

    /// User + system CPU seconds the service used so far.
    pub fn cpu_seconds(&self) -> Result<f64> {
        cpu_seconds(&format!("/proc/{}/stat", self.pid()))
    }

    /// Whether it is still running.
    pub fn is_running(&mut self) -> bool {
        matches!(self.child_mut().try_wait(), Ok(None))
    }

    /// [`ServiceProcess::stop`], then prints the service's own summary under `heading`, each
    /// line after `indent`; an error with its last log lines when it had already exited
    /// (`during` says during what) or did not stop cleanly.
    pub fn finish(mut self, heading: &str, indent: &str, during: &str) -> Result<ServiceExit> {
        let alive = self.is_running();
        let exit = self.stop()?;
        if !exit.summary.is_empty() {
            println!("{heading}");
            for line in &exit.summary {
                println!("{indent}{line}");
            }
        }
        if !alive || !exit.status.success() {
            bail!(
                "kinehand-service {} ({}); its last log lines:\n{}",
                if alive {
                    "did not stop cleanly".to_string()
                } else {
                    format!("exited during the {during}")
                },
                exit.status,
                exit.log_tail
            );
        }
        Ok(exit)
    }

    /// SIGTERM, then waits for the exit (SIGKILL after [`STOP_TIMEOUT`]).
    pub fn stop(mut self) -> Result<ServiceExit> {
        let mut child = self.child.take().expect("stop is called once");
        let pid = rustix::process::Pid::from_child(&child);
        let _ = rustix::process::kill_process(pid, rustix::process::Signal::TERM);
        let deadline = Instant::now() + STOP_TIMEOUT;
        let mut killed = false;
        let status = loop {
            if let Some(s) = child.try_wait()? {
                break s;
            }
            if Instant::now() >= deadline {
                let _ = child.kill();
                killed = true;
                break child.wait()?;
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        let summary = self
            .stdout
            .take()
            .and_then(|t| t.join().ok())
            .unwrap_or_default();
        // The stderr thread may still be reading the last lines.
        std::thread::sleep(Duration::from_millis(50));
        Ok(ServiceExit {
            status,
            summary,
            killed,
            log_tail: self.log_tail(),
        })
    }
}

impl Drop for ServiceProcess {
    /// A tool that fails (or panics) still leaves no service behind.
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// User + system CPU seconds of a process from its `/proc/PID/stat`.
pub fn cpu_seconds(stat_path: &str) -> Result<f64> {
    let text =
        std::fs::read_to_string(stat_path).with_context(|| format!("cannot read {stat_path}"))?;
    // Fields after the command name, which is in parentheses and may hold spaces: state is
    // field 3, utime 14, stime 15 (proc(5)).
    let rest = text
        .rfind(')')
        .map(|i| &text[i + 1..])
        .with_context(|| format!("{stat_path}: no command field"))?;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| -> Result<u64> {
        fields
            .get(i)
            .and_then(|f| f.parse().ok())
            .with_context(|| format!("{stat_path}: field {} missing or not a number", i + 3))
    };
    let total = ticks(11)? + ticks(12)?;
    Ok(total as f64 / rustix::param::clock_ticks_per_second() as f64)
}
