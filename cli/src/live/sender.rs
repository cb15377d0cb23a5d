//! Sending a [`FrameLoop`] through a producer: pacing against absolute deadlines or by the
//! answers in flight, the stop conditions, the report, and an answer counter.

use super::frames::FrameLoop;
use anyhow::{Context, Result};
use kinehand_client::prelude::*;
use std::num::NonZeroU64;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How fast [`FrameSender::run`] sends.
pub enum Pace {
    /// This many frames per second against absolute deadlines.
    Fixed { fps: f64 },
    /// At the recorded capture times ([`FrameLoop::offsets_ns`]), against absolute deadlines;
    /// a loop starts again one mean frame interval after its last frame.
    Recorded,
    /// As fast as answered: at most `window` frames sent since `base_sequence` and not yet
    /// counted in `answered` (which counts from when the sender's sequence was
    /// `base_sequence`).
    InFlight {
        window: u64,
        answered: Arc<AtomicU64>,
        base_sequence: u64,
        base_answered: u64,
    },
}

impl Pace {
    /// [`Pace::InFlight`] starting now.
    pub fn in_flight(window: u64, answered: Arc<AtomicU64>, next_sequence: u64) -> Pace {
        let base_answered = answered.load(Ordering::Acquire);
        Pace::InFlight {
            window,
            answered,
            base_sequence: next_sequence,
            base_answered,
        }
    }

    pub fn describe(&self) -> String {
        match self {
            Pace::Fixed { fps } => format!("{fps} frames/s"),
            Pace::Recorded => "the recorded capture times".to_string(),
            Pace::InFlight { window, .. } => {
                format!("as fast as answered (at most {window} frames unanswered)")
            }
        }
    }
}

/// When [`FrameSender::run`] stops: whichever comes first.
pub struct Limits {
    pub seconds: Option<f64>,
    pub frames: Option<u64>,
    pub stop: Arc<AtomicBool>,
}

/// What one [`FrameSender::run`] did.
#[derive(Debug, Clone, Copy)]
pub struct SendReport {
    pub sent: u64,
    /// First send to the end of the last.
    pub seconds: f64,
    /// Fixed rate: frame slots skipped because the sender fell more than [`CATCH_UP_LIMIT`]
    /// behind (a camera drops frames rather than bursting).
    pub skipped_slots: u64,
    /// Rate 0: waits for an answer given up after [`IN_FLIGHT_PATIENCE`].
    pub gave_up_waiting: u64,
}

impl SendReport {
    /// Frames per second actually sent.
    pub fn fps(&self) -> f64 {
        if self.seconds > 0.0 {
            self.sent as f64 / self.seconds
        } else {
            0.0
        }
    }

    pub fn describe(&self) -> String {
        let mut s = format!(
            "sent {} frames in {:.2} s ({:.1} frames/s)",
            self.sent,
            self.seconds,
            self.fps()
        );
        if self.skipped_slots > 0 {
            s += &format!(
                ", {} frame slots skipped (sender behind schedule)",
                self.skipped_slots
            );
        }
        if self.gave_up_waiting > 0 {
            s += &format!(
                ", {} times sent without waiting longer for answers",
                self.gave_up_waiting
            );
        }
        s
    }
}

/// With [`Pace::InFlight`]: how long to wait for an answer before sending anyway (answers
/// can be lost, and the window must not stall for good).
pub const IN_FLIGHT_PATIENCE: Duration = Duration::from_millis(200);
/// A fixed-rate sender this far behind its schedule skips the missed frame slots rather than
/// sending them in a burst (longer bursts could overflow the service's 40-frame buffer).
const CATCH_UP_LIMIT: Duration = Duration::from_millis(10);
/// Sleeps end this long before a deadline; the rest is spun (a sleep overshoots by tens of
/// µs even with a 1 µs timer slack on a loaded machine). Short: the capture time is stamped
/// at the send, so a late send costs no measured latency, while spinning costs the CPU the
/// service shares with the camera (at 3000 frames/s a 120 µs spin took a third of a core).
const SPIN_BEFORE_DEADLINE: Duration = Duration::from_micros(30);

/// Sends a [`FrameLoop`] cyclically through a [`Producer`].
pub struct FrameSender<'a> {
    producer: Producer,
    frames: &'a FrameLoop,
    position: usize,
    /// The first send (the motion clock of [`FrameLoop::motion_fps`]).
    first_send: Option<Instant>,
}

impl<'a> FrameSender<'a> {
    pub fn new(frames: &'a FrameLoop, prefix: &str, stream: u32) -> Result<Self> {
        let k = frames.intrinsics;
        let producer = Producer::builder(prefix)
            .stream(stream)
            .max_size(k.width, k.height)
            .intrinsics(Intrinsics::new(k.fx, k.fy, k.cx, k.cy))
            .depth_unit_mm(frames.depth_unit_mm as f32)
            .create()
            .with_context(|| format!("cannot create a producer for prefix {prefix:?}"))?;
        Ok(FrameSender {
            producer,
            frames,
            position: 0,
            first_send: None,
        })
    }

    /// The producer the frames go through.
    pub fn producer(&self) -> &Producer {
        &self.producer
    }

    /// The sequence number the next frame gets.
    pub fn next_sequence(&self) -> u64 {
        self.producer.next_sequence()
    }

    /// Loan, copy the next stored frame, send (capture time stamped at send).
    fn send_one(&mut self) -> Result<u64> {
        let k = self.frames.intrinsics;
        let mut loan = self.producer.loan(k.width, k.height)?;
        if let Some(fps) = self.frames.motion_fps {
            let first = *self.first_send.get_or_insert_with(Instant::now);
            let frame = (first.elapsed().as_secs_f64() * fps) as usize;
            self.position = frame % self.frames.len();
        }
        self.frames.fill(self.position, &mut loan);
        if self.frames.motion_fps.is_none() {
            self.position = (self.position + 1) % self.frames.len();
        }
        Ok(self.producer.send(loan)?)
    }

    /// Sends until a limit is reached, paced by `pace`.
    pub fn run(&mut self, pace: &Pace, limits: &Limits) -> Result<SendReport> {
        // A 1 µs timer slack (default 50 µs) keeps sleeps close to their deadline; failing
        // to set it only costs accuracy.
        let _ = rustix::thread::set_current_timer_slack(NonZeroU64::new(1_000));
        let start = Instant::now();
        let end = limits.seconds.map(|s| start + Duration::from_secs_f64(s));
        let mut report = SendReport {
            sent: 0,
            seconds: 0.0,
            skipped_slots: 0,
            gave_up_waiting: 0,
        };
        let period = match pace {
            Pace::Fixed { fps } => Some(Duration::from_secs_f64(1.0 / fps)),
            Pace::InFlight { .. } | Pace::Recorded => None,
        };
        let frames: &'a FrameLoop = self.frames;
        let recorded = match pace {
            Pace::Recorded => {
                let offsets = frames
                    .offsets_ns
                    .as_deref()
                    .context("--realtime needs frames with capture times (a recording)")?;
                let n = offsets.len() as u64;
                let last = offsets.last().copied().unwrap_or_default();
                // One lap: the last frame's offset plus one mean interval (30 FPS for one frame).
                let lap = if n > 1 {
                    last + last / (n - 1)
                } else {
                    33_333_333
                };
                Some((offsets, lap.max(1)))
            }
            _ => None,
        };
        let mut due = start;
        let mut first_send = None;
        let mut last_send = start;
        loop {
            if limits.stop.load(Ordering::Relaxed)
                || limits.frames.is_some_and(|n| report.sent >= n)
                || end.is_some_and(|e| Instant::now() >= e)
            {
                break;
            }
            match pace {
                Pace::Fixed { .. } => {
                    if end.is_some_and(|e| due >= e) {
                        break;
                    }
                    wait_until(due);
                }
                Pace::Recorded => {
                    let (offsets, lap) = recorded.expect("set for Pace::Recorded");
                    let n = offsets.len() as u64;
                    let (laps, i) = (report.sent / n, (report.sent % n) as usize);
                    let due = start + Duration::from_nanos(laps * lap + offsets[i]);
                    if end.is_some_and(|e| due >= e) {
                        break;
                    }
                    wait_until(due);
                }
                Pace::InFlight {
                    window,
                    answered,
                    base_sequence,
                    base_answered,
                } => {
                    let waiting_since = Instant::now();
                    loop {
                        let sent = self.next_sequence().wrapping_sub(*base_sequence);
                        let got = answered
                            .load(Ordering::Acquire)
                            .wrapping_sub(*base_answered);
                        if sent.saturating_sub(got) < *window || limits.stop.load(Ordering::Relaxed)
                        {
                            break;
                        }
                        if waiting_since.elapsed() > IN_FLIGHT_PATIENCE {
                            report.gave_up_waiting += 1;
                            break;
                        }
                        std::thread::sleep(Duration::from_micros(20));
                    }
                }
            }
            self.send_one()?;
            last_send = Instant::now();
            first_send.get_or_insert(last_send);
            report.sent += 1;
            if let Some(period) = period {
                // Absolute deadlines: a late wake-up is made up by sending the next frames at
                // once, so the rate holds over any window; beyond CATCH_UP_LIMIT behind, the
                // missed slots are dropped instead (as a camera drops frames).
                due += period;
                if last_send > due + CATCH_UP_LIMIT {
                    let behind = ((last_send - due).as_secs_f64() / period.as_secs_f64()).floor();
                    report.skipped_slots += behind as u64;
                    due += period.mul_f64(behind);
                }
            }
        }
        report.seconds = first_send.map_or(0.0, |f| (last_send - f).as_secs_f64());
        // n frames at a fixed rate span n − 1 periods from first to last send; count the
        // last period too so that fps() is the rate.
        if let Some(p) = period {
            if report.sent > 0 {
                report.seconds += p.as_secs_f64();
            }
        }
        Ok(report)
    }
}

/// Sleeps until just before `due`, then spins to it.
fn wait_until(due: Instant) {
    loop {
        let now = Instant::now();
        if now >= due {
            return;
        }
        let left = due - now;
        if left > SPIN_BEFORE_DEADLINE {
            std::thread::sleep(left - SPIN_BEFORE_DEADLINE);
        } else {
            std::hint::spin_loop();
        }
    }
}

/// Counts the results of a stream on a thread of its own (for [`Pace::InFlight`] when the
/// tool does not consume the results itself).
pub struct AnswerCounter {
    pub answered: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<Result<()>>,
}

impl AnswerCounter {
    pub fn start(prefix: &str, stream: u32) -> Result<Self> {
        let consumer = Consumer::new(prefix, stream)?;
        let answered = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let (a, s) = (Arc::clone(&answered), Arc::clone(&stop));
        let thread = std::thread::Builder::new()
            .name("answer-counter".into())
            .spawn(move || {
                while !s.load(Ordering::Relaxed) {
                    if consumer.next(Duration::from_millis(50))?.result().is_some() {
                        a.fetch_add(1, Ordering::AcqRel);
                    }
                }
                Ok(())
            })?;
        Ok(AnswerCounter {
            answered,
            stop,
            thread,
        })
    }

    pub fn stop(self) {
        self.stop.store(true, Ordering::Relaxed);
        let _ = self.thread.join();
    }
}

/// A flag that SIGINT and SIGTERM set, so a tool stops cleanly (and tells its child service).
pub fn stop_on_signals() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&stop))
            .with_context(|| format!("cannot handle signal {signal}"))?;
    }
    Ok(stop)
}
