//! Transport round trip of one depth frame: header and pixels to a responder thread that
//! answers with a result-sized reply, through kinehand's iceoryx2 ports (what producer,
//! service and consumer use) next to the same bytes over a Unix domain socket.
//!
//! - `iceoryx2, copy frame in`: [`Producer::loan_copy`] (loan, copy the frame in), send and
//!   notify; the responder wakes on the frames event, reads the header and the centre pixel
//!   in place, publishes a [`PoseResult`] with [`ResultSender`] and notifies; the
//!   [`Consumer`] wakes and copies it out.
//! - `iceoryx2, fill in place`: the same, the camera writing into the loan ([`Producer::loan`],
//!   which zeroes it, plus one pixel), so no frame copy of ours.
//! - `iceoryx2, fill in place, busy-poll`: the same, but the responder and the consumer spin
//!   on `try_receive` / `try_next` instead of sleeping on the events (the service's `--spin`),
//!   so no thread wake-up is on the path; two cores stay busy while it runs.
//! - `unix socket`: write the header's bytes and the pixels, the responder reads them all
//!   and writes back the result's bytes, read in full.
//!
//! Every run uses its own iceoryx2 prefix and socket path.

use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use kinehand_client::prelude::*;
use kinehand_client::transport::{self, FrameReceiver, ResultSender};

const HEADER_LEN: usize = size_of::<FrameHeader>();
const REPLY_LEN: usize = size_of::<PoseResult>();
const WAIT: Duration = Duration::from_secs(10);

/// A frame as a camera driver holds it before sending: a wall at 900 mm.
fn source(w: u32, h: u32) -> Vec<u16> {
    vec![900; (w * h) as usize]
}

/// How the iceoryx2 readers wait for the next sample.
#[derive(Clone, Copy, PartialEq)]
enum Wait {
    /// Sleep on the event service until notified.
    Events,
    /// Poll without sleeping.
    Spin,
}

/// The iceoryx2 responder: answers every frame with one result until `stop`.
fn iceoryx2_responder(
    prefix: String,
    wait: Wait,
    stop: Arc<AtomicBool>,
    ready: std::sync::mpsc::Sender<()>,
) {
    let node = transport::node("bench-responder").expect("node");
    let frames = FrameReceiver::new(&node, &prefix, 0).expect("frames receiver");
    let results = ResultSender::new(&node, &prefix, 0).expect("results sender");
    ready.send(()).expect("bench thread");
    while !stop.load(Ordering::Relaxed) {
        let frame = match wait {
            Wait::Events => frames.receive(Duration::from_millis(50)),
            Wait::Spin => frames.try_receive(),
        };
        let Some(frame) = frame.expect("receive") else {
            if wait == Wait::Spin {
                std::hint::spin_loop();
            }
            continue;
        };
        let header = *frame.user_header();
        let centre = frame.payload()[frame.payload().len() / 2];
        drop(frame);
        let mut r = PoseResult::for_frame(&header, monotonic_ns());
        r.com[2] = f32::from(centre);
        results.send(&r).expect("send result");
    }
}

/// The next result: slept for on the event, or polled for until [`WAIT`].
fn next_result(consumer: &Consumer, wait: Wait) -> PoseResult {
    match wait {
        Wait::Events => consumer
            .next(WAIT)
            .expect("receive")
            .result()
            .expect("a reply"),
        Wait::Spin => {
            let start = Instant::now();
            loop {
                if let Some(r) = consumer.try_next().expect("receive") {
                    return r;
                }
                assert!(start.elapsed() < WAIT, "a reply");
                std::hint::spin_loop();
            }
        }
    }
}

fn iceoryx2_round_trip(c: &mut Criterion, sizes: &[(u32, u32)], wait: Wait) {
    let prefix = unique_prefix("bench-transport");
    let stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready) = std::sync::mpsc::channel();
    let responder = {
        let (prefix, stop) = (prefix.clone(), Arc::clone(&stop));
        std::thread::spawn(move || iceoryx2_responder(prefix, wait, stop, ready_tx))
    };
    ready.recv_timeout(WAIT).expect("responder ready");
    let consumer = Consumer::new(&prefix, 0).expect("consumer");
    let (max_w, max_h) = *sizes.iter().max().expect("sizes");
    let mut producer = Producer::builder(&prefix)
        .max_size(max_w, max_h)
        .intrinsics(Intrinsics::new(
            475.065948, 475.065857, 315.944855, 245.287079,
        ))
        .create()
        .expect("producer");

    let answer = |producer: &mut Producer, loan: FrameLoan| {
        let sequence = producer.send(loan).expect("send");
        let r = next_result(&consumer, wait);
        assert_eq!(r.sequence, sequence, "one reply per frame, in order");
        r
    };
    let mut g = c.benchmark_group("transport round trip");
    for &(w, h) in sizes {
        let frame = source(w, h);
        let label = format!("{w}x{h}");
        g.throughput(Throughput::Bytes((HEADER_LEN + 2 * frame.len()) as u64));
        if wait == Wait::Events {
            g.bench_function(BenchmarkId::new("iceoryx2, copy frame in", &label), |b| {
                b.iter(|| {
                    let loan = producer.loan_copy(w, h, &frame).expect("loan");
                    answer(&mut producer, loan)
                })
            });
        }
        let name = match wait {
            Wait::Events => "iceoryx2, fill in place",
            Wait::Spin => "iceoryx2, fill in place, busy-poll",
        };
        g.bench_function(BenchmarkId::new(name, &label), |b| {
            b.iter(|| {
                let mut loan = producer.loan(w, h).expect("loan");
                loan.pixels_mut()[(w * h / 2) as usize] = 650;
                answer(&mut producer, loan)
            })
        });
    }
    g.finish();
    // Every frame is answered, so the producer leaves at once.
    drop((producer, consumer));
    stop.store(true, Ordering::Relaxed);
    responder.join().expect("responder");
}

/// The socket responder: reads a header (width and height in its first 8 bytes) and the
/// pixels, writes a result-sized reply with the sequence (bytes 8..16), until the peer closes.
fn socket_responder(listener: UnixListener) {
    let (mut stream, _) = listener.accept().expect("accept");
    let mut header = [0u8; HEADER_LEN];
    let mut pixels = Vec::new();
    let mut reply = [0u8; REPLY_LEN];
    while stream.read_exact(&mut header).is_ok() {
        let w = u32::from_le_bytes(header[0..4].try_into().unwrap()) as usize;
        let h = u32::from_le_bytes(header[4..8].try_into().unwrap()) as usize;
        pixels.resize(2 * w * h, 0);
        stream.read_exact(&mut pixels).expect("pixels");
        reply[0..8].copy_from_slice(&header[8..16]);
        // The centre pixel, as the iceoryx2 responder reads it.
        reply[8..10].copy_from_slice(&pixels[w * h..w * h + 2]);
        stream.write_all(&reply).expect("reply");
    }
}

fn socket_round_trip(c: &mut Criterion, sizes: &[(u32, u32)]) {
    let path = std::env::temp_dir().join(format!("{}.sock", unique_prefix("bench-transport")));
    let listener = UnixListener::bind(&path).expect("bind");
    let responder = std::thread::spawn(move || socket_responder(listener));
    let mut stream = UnixStream::connect(&path).expect("connect");
    let _ = std::fs::remove_file(&path);

    let mut g = c.benchmark_group("transport round trip");
    let mut sequence = 0u64;
    for &(w, h) in sizes {
        // Pixels as the bytes a socket carries (little-endian u16), made once like the frame.
        let bytes: Vec<u8> = source(w, h).iter().flat_map(|p| p.to_le_bytes()).collect();
        let mut header = [0u8; HEADER_LEN];
        header[0..4].copy_from_slice(&w.to_le_bytes());
        header[4..8].copy_from_slice(&h.to_le_bytes());
        let mut reply = [0u8; REPLY_LEN];
        g.throughput(Throughput::Bytes((HEADER_LEN + bytes.len()) as u64));
        g.bench_function(BenchmarkId::new("unix socket", format!("{w}x{h}")), |b| {
            b.iter(|| {
                sequence += 1;
                header[8..16].copy_from_slice(&sequence.to_le_bytes());
                stream.write_all(&header).expect("header");
                stream.write_all(&bytes).expect("pixels");
                stream.read_exact(&mut reply).expect("reply");
                assert_eq!(reply[0..8], sequence.to_le_bytes(), "one reply per frame");
            })
        });
    }
    g.finish();
    drop(stream);
    responder.join().expect("responder");
}

fn transport(c: &mut Criterion) {
    // iceoryx2 warns on stderr that it runs without a config file.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    // The full frame, and a small one for the fixed cost per message.
    let sizes = [(64, 48), (640, 480)];
    iceoryx2_round_trip(c, &sizes, Wait::Events);
    iceoryx2_round_trip(c, &sizes, Wait::Spin);
    socket_round_trip(c, &sizes);
}

criterion_group!(benches, transport);
criterion_main!(benches);
