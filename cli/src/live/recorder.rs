//! Recording a live stream: a thread that subscribes to one stream's frames (beside the
//! service: the frames service has a subscriber slot for a recorder) and results, and writes
//! both into a [`RecordingWriter`] as they come. A recorder that falls behind loses frames
//! from its own subscriber buffer, never the service's; the gaps are counted.

use anyhow::{Context, Result};
use kinehand_client::transport::{self as tp, FrameReceiver};
use kinehand_client::Consumer;
use kinehand_proto::monotonic_ns;
use kinehand_recording::{Counts, RecordingWriter};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long one wait for frames lasts (results are taken between waits).
const WAIT: Duration = Duration::from_millis(2);

/// What a recorder wrote.
#[derive(Debug, Clone, Copy)]
pub struct RecordReport {
    pub counts: Counts,
    /// Frames missing from the recorder's subscription (sequence gaps): lost before the
    /// service too, or overwritten in the recorder's buffer because it fell behind.
    pub frame_gaps: u64,
    /// Results the recorder's consumer missed (its buffer overflowed).
    pub results_missed: u64,
}

impl RecordReport {
    pub fn describe(&self, path: &std::path::Path) -> String {
        format!(
            "recorded {} frames and {} results into {} (frames missed by the recorder {}, results missed {})",
            self.counts.frames,
            self.counts.results,
            path.display(),
            self.frame_gaps,
            self.results_missed
        )
    }
}

/// The recording's own metadata: what it holds and where it came from.
pub fn recording_metadata(source: &str, prefix: &str, stream: u32) -> BTreeMap<String, String> {
    let unix = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or_default();
    BTreeMap::from([
        ("source".into(), source.into()),
        ("prefix".into(), prefix.into()),
        ("streams".into(), stream.to_string()),
        ("started_unix_s".into(), unix.to_string()),
        (
            "tool".into(),
            concat!("kinehand ", env!("CARGO_PKG_VERSION")).into(),
        ),
        (
            "clock".into(),
            "CLOCK_MONOTONIC ns (log_time, publish_time)".into(),
        ),
    ])
}

/// A recorder thread; [`Recorder::finish`] stops it and ends the file.
pub struct Recorder {
    stop: Arc<AtomicBool>,
    thread: JoinHandle<Result<RecordReport>>,
    pub path: PathBuf,
}

impl Recorder {
    /// Subscribes to `stream` under `prefix` and returns once subscribed (frames sent after
    /// this are recorded).
    pub fn start(
        prefix: &str,
        stream: u32,
        writer: RecordingWriter,
        path: PathBuf,
        grace: Duration,
    ) -> Result<Recorder> {
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = mpsc::channel::<Result<()>>();
        let (prefix, flag) = (prefix.to_string(), Arc::clone(&stop));
        let thread = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || record(&prefix, stream, writer, &flag, grace, ready_tx))?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(Recorder { stop, thread, path }),
            Ok(Err(e)) => {
                let _ = thread.join();
                Err(e)
            }
            Err(_) => match thread.join() {
                Ok(Err(e)) => Err(e),
                _ => anyhow::bail!("the recorder thread ended before subscribing"),
            },
        }
    }

    /// Stops recording: what is queued is still taken, and results are waited for (at most
    /// the grace time) until every recorded frame has its answer; then the file is ended.
    pub fn finish(self) -> Result<RecordReport> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread
            .join()
            .map_err(|_| anyhow::anyhow!("the recorder thread panicked"))?
    }
}

fn record(
    prefix: &str,
    stream: u32,
    mut writer: RecordingWriter,
    stop: &AtomicBool,
    grace: Duration,
    ready: mpsc::Sender<Result<()>>,
) -> Result<RecordReport> {
    let ports = (|| -> Result<_> {
        let node = tp::node("kinehand-recorder")?;
        let frames = FrameReceiver::new(&node, prefix, stream)
            .with_context(|| format!("cannot subscribe to the frames of stream {stream}"))?;
        let results = Consumer::new(prefix, stream)
            .with_context(|| format!("cannot subscribe to the results of stream {stream}"))?;
        Ok((node, frames, results))
    })();
    let (_node, frames, results) = match ports {
        Ok(p) => {
            let _ = ready.send(Ok(()));
            p
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            anyhow::bail!("the recorder could not subscribe");
        }
    };
    let mut last_sequence: Option<u64> = None;
    let mut gaps = 0u64;
    let mut stopping: Option<Instant> = None;
    let mut take = |sample: kinehand_client::transport::FrameSample,
                    writer: &mut RecordingWriter|
     -> Result<()> {
        let header = *sample.user_header();
        if let Some(last) = last_sequence {
            if header.sequence > last.saturating_add(1) {
                gaps += header.sequence - last - 1;
            }
        }
        last_sequence = Some(header.sequence);
        writer.write_frame(&header, sample.payload(), monotonic_ns())?;
        Ok(())
    };
    loop {
        let mut any = false;
        while let Some(sample) = frames.try_receive()? {
            take(sample, &mut writer)?;
            any = true;
        }
        while let Some(r) = results.try_next()? {
            writer.write_result(&r, monotonic_ns())?;
            any = true;
        }
        if stop.load(Ordering::Relaxed) {
            let since = *stopping.get_or_insert_with(Instant::now);
            let c = writer.counts();
            if !any && (c.results >= c.frames || since.elapsed() >= grace) {
                break;
            }
        }
        if !any {
            if let Some(sample) = frames.receive(WAIT)? {
                take(sample, &mut writer)?;
            }
        }
    }
    let results_missed = results.missed();
    let counts = writer.finish()?;
    Ok(RecordReport {
        counts,
        frame_gaps: gaps,
        results_missed,
    })
}
