//! `kinehand-echo`: try the client library without the service or a model, and drive the
//! multi-process tests (`tests/`). The program lives here, in the library, so that a test
//! package can build it as a binary of its own (Cargo sets `CARGO_BIN_EXE_*` only for a
//! package's own binaries); `src/bin/kinehand-echo.rs` only calls [`cli_main`].
//!
//! ```text
//! kinehand-echo serve   [--prefix P] [--stream S] [--exit-after N] [--max-seconds T]
//! kinehand-echo produce [--prefix P] [--stream S] [--frames N] [--width W] [--height H]
//!                       [--interval-us U] [--lockstep] [--linger-s S]
//! kinehand-echo consume [--prefix P] [--stream S] [--count N] [--timeout-s T]
//! ```
//!
//! - `serve` stands in for the service: it answers every frame with one result of the same
//!   sequence — `bad-frame` with the reason when validation fails, otherwise `ok` with the
//!   frame's ground truth as the "pose" (or the hint's centre for every joint). It tracks
//!   nothing; it exercises the transport and the wire types.
//! - `produce` sends synthetic 640×480 frames; with `--lockstep` it waits for each frame's
//!   result before sending the next and prints the round-trip times
//!   (`rtt n=… p50=…us p99=…us max=…us`). It prints `sent N` after the last send and then
//!   exits, its [`Producer`] lingering on drop until the last frame is answered (at most
//!   `--linger-s`, default [`Producer::DEFAULT_LINGER`]; 0 leaves at once).
//! - `consume` prints `result SEQ STATUS` per result and exits 0 after `--count` of them, or
//!   1 when none comes for `--timeout-s`.
//!
//! Every mode prints `ready` once its ports exist, so a test can order the processes.

use std::collections::HashMap;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use crate::prelude::*;
use crate::transport::{self, FrameReceiver, ResultSender};

type AnyResult<T> = std::result::Result<T, Box<dyn std::error::Error>>;

/// `--key value` options and bare `--flag`s.
struct Args {
    values: HashMap<String, String>,
}

impl Args {
    fn parse(raw: &[String]) -> AnyResult<Self> {
        let mut values = HashMap::new();
        let mut i = 0;
        while i < raw.len() {
            let key = raw[i]
                .strip_prefix("--")
                .ok_or_else(|| format!("expected an option, got {:?}", raw[i]))?;
            match raw.get(i + 1).filter(|v| !v.starts_with("--")) {
                Some(v) => {
                    values.insert(key.to_owned(), v.clone());
                    i += 2;
                }
                None => {
                    values.insert(key.to_owned(), String::new());
                    i += 1;
                }
            }
        }
        Ok(Self { values })
    }

    fn get<T: std::str::FromStr>(&self, key: &str, default: T) -> AnyResult<T> {
        match self.values.get(key) {
            None => Ok(default),
            Some(v) => v
                .parse()
                .map_err(|_| format!("--{key}: cannot parse {v:?}").into()),
        }
    }

    fn flag(&self, key: &str) -> bool {
        self.values.contains_key(key)
    }

    fn prefix(&self) -> String {
        self.values
            .get("prefix")
            .cloned()
            .unwrap_or_else(|| DEFAULT_PREFIX.to_owned())
    }
}

/// The `kinehand-echo` program: `std::env::args` in, exit code out.
pub fn cli_main() -> ExitCode {
    // iceoryx2 warns on stderr that no config file exists; IOX2_LOG_LEVEL=info brings it back.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let raw: Vec<String> = std::env::args().skip(1).collect();
    let Some((mode, rest)) = raw.split_first() else {
        eprintln!("usage: kinehand-echo serve|produce|consume [--prefix P] [--stream S] ...");
        return ExitCode::from(2);
    };
    let run = Args::parse(rest).and_then(|args| match mode.as_str() {
        "serve" => serve(&args),
        "produce" => produce(&args),
        "consume" => consume(&args),
        other => Err(format!("unknown mode {other:?}").into()),
    });
    match run {
        Ok(code) => code,
        Err(e) => {
            eprintln!("kinehand-echo {mode}: {e}");
            ExitCode::from(2)
        }
    }
}

/// The stand-in service.
fn serve(args: &Args) -> AnyResult<ExitCode> {
    let prefix = args.prefix();
    let stream: u32 = args.get("stream", 0)?;
    let exit_after: u64 = args.get("exit-after", u64::MAX)?;
    // A hard cap so an orphaned test helper never lingers.
    let max_seconds: f64 = args.get("max-seconds", 600.0)?;
    let node = transport::node("kinehand-echo")?;
    let frames = FrameReceiver::new(&node, &prefix, stream)?;
    let results = ResultSender::new(&node, &prefix, stream)?;
    println!("ready");

    let started = Instant::now();
    let mut answered = 0u64;
    while answered < exit_after && started.elapsed().as_secs_f64() < max_seconds {
        let Some(frame) = frames.receive(Duration::from_millis(200))? else {
            continue;
        };
        let received = monotonic_ns();
        let mut result = answer(frame.user_header(), frame.payload(), stream, received);
        drop(frame); // release the shared memory before publishing
        let now = monotonic_ns();
        result.timings.total_ns = now.saturating_sub(received);
        result.published_ns = now;
        result.answer_index = answered;
        results.send(&result)?;
        answered += 1;
    }
    Ok(ExitCode::SUCCESS)
}

/// The result for one frame: validation as the service does it, then a pretend pose.
fn answer(header: &FrameHeader, pixels: &[u16], stream: u32, received: u64) -> PoseResult {
    if header.stream != stream {
        let mut r = PoseResult::for_frame(header, received);
        let text = format!("stream {} on the service of stream {stream}", header.stream);
        r.set_status(Status::BAD_FRAME, Reason::STREAM_MISMATCH, &text);
        return r;
    }
    if let Err(why) = header.validate_frame(pixels) {
        return PoseResult::bad_frame(header, received, &why);
    }
    let mut r = PoseResult::for_frame(header, received);
    let com = match header.hint.get() {
        Ok(Some(Hint::ComUvd { u, v, depth_mm })) => {
            // Back-projection with the frame's own intrinsics (docs/ARCHITECTURE.md,
            // "Agreements": x right, y down, z forward).
            let x = (f64::from(u) - header.cx) / header.fx * f64::from(depth_mm);
            let y = (f64::from(v) - header.cy) / header.fy * f64::from(depth_mm);
            [x as f32, y as f32, depth_mm]
        }
        _ => [0.0; 3],
    };
    r.com = com;
    r.joints = header.ground_truth().copied().unwrap_or([com; NUM_JOINTS]);
    r.scale = 1.0;
    r.has_pose = 1;
    r.set_status(Status::OK, Reason::NONE, "echo");
    r
}

/// Synthetic frames: a 700 mm square in the middle, hint at its centre, user tag = index.
fn produce(args: &Args) -> AnyResult<ExitCode> {
    let prefix = args.prefix();
    let stream: u32 = args.get("stream", 0)?;
    let frames: u64 = args.get("frames", 100)?;
    let width: u32 = args.get("width", 640)?;
    let height: u32 = args.get("height", 480)?;
    let interval = Duration::from_micros(args.get("interval-us", 0)?);
    let lockstep = args.flag("lockstep");
    let linger =
        Duration::from_secs_f64(args.get("linger-s", Producer::DEFAULT_LINGER.as_secs_f64())?);

    let mut producer = Producer::builder(&prefix)
        .stream(stream)
        .max_size(width, height)
        .intrinsics(Intrinsics::new(
            475.065948, 475.065857, 315.944855, 245.287079,
        ))
        .linger(linger)
        .create()?;
    // Created before the first frame so that no result can pass unseen.
    let consumer = if lockstep {
        Some(Consumer::new(&prefix, stream)?)
    } else {
        None
    };
    println!("ready");

    let (w, h) = (width as usize, height as usize);
    let mut rtts = Vec::with_capacity(frames as usize);
    for i in 0..frames {
        let mut frame = producer.loan(width, height)?;
        for row in frame
            .pixels_mut()
            .chunks_exact_mut(w)
            .skip(h / 3)
            .take(h / 3)
        {
            row[w / 3..2 * w / 3].fill(700);
        }
        frame.set_tag(i).set_hint(HandHint::com_uvd(
            width as f32 / 2.0,
            height as f32 / 2.0,
            700.0,
        ));
        let sequence = producer.send(frame)?;
        if let Some(consumer) = &consumer {
            let deadline = Instant::now() + Duration::from_secs(10);
            loop {
                let left = deadline.saturating_duration_since(Instant::now());
                let result = consumer
                    .next(left)?
                    .result()
                    .ok_or_else(|| format!("no result for frame {sequence} within 10 s"))?;
                if result.sequence == sequence {
                    rtts.push(result.age_ns(monotonic_ns()));
                    break;
                }
            }
        }
        if !interval.is_zero() {
            std::thread::sleep(interval);
        }
    }
    if !rtts.is_empty() {
        rtts.sort_unstable();
        let pick = |q: f64| rtts[((rtts.len() - 1) as f64 * q).round() as usize] as f64 * 1e-3;
        println!(
            "rtt n={} p50={:.1}us p99={:.1}us max={:.1}us",
            rtts.len(),
            pick(0.5),
            pick(0.99),
            pick(1.0)
        );
    }
    println!("sent {frames}");
    Ok(ExitCode::SUCCESS)
}

fn consume(args: &Args) -> AnyResult<ExitCode> {
    let prefix = args.prefix();
    let stream: u32 = args.get("stream", 0)?;
    let count: u64 = args.get("count", u64::MAX)?;
    let timeout = Duration::from_secs_f64(args.get("timeout-s", 10.0)?);
    let consumer = Consumer::new(&prefix, stream)?;
    println!("ready");
    let mut got = 0u64;
    while got < count {
        match consumer.next(timeout)?.result() {
            Some(r) => {
                println!("result {} {}", r.sequence, r.status);
                got += 1;
            }
            None => {
                eprintln!("no result for {timeout:?} after {got}");
                return Ok(ExitCode::FAILURE);
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}
