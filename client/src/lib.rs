//! The kinehand client library: send depth frames to the hand-tracking service and receive
//! hand poses, over iceoryx2 shared memory (the wire types of `kinehand-proto`;
//! docs/ARCHITECTURE.md).
//!
//! It links iceoryx2 and the wire types ([`kinehand_proto`]) and nothing heavier — no
//! libtorch, no hand model — so an application stays small.
//!
//! - [`Producer`] (camera side): loan a frame buffer in shared memory, fill header and pixels
//!   in place, send. Sequence numbers and capture times are filled in unless set.
//! - [`Consumer`] (application side): results of one stream in frame order — blocking
//!   [`Consumer::next`] with a timeout, [`Consumer::try_next`], [`Consumer::latest`].
//! - [`smoothing`]: a One Euro filter for the joints, and poses at a requested time
//!   ([`Consumer::pose_at`]: interpolated between results or extrapolated forward).
//! - [`StatsConsumer`]: the service's once-a-second [`Stats`](kinehand_proto::Stats).
//! - [`transport`]: the service names, quality-of-service settings and the service-side
//!   ports ([`FrameReceiver`](transport::FrameReceiver),
//!   [`ResultSender`](transport::ResultSender)), shared by every side so they always agree.
//!
//! Every frame gets exactly one [`PoseResult`](kinehand_proto::PoseResult) with the frame's
//! sequence number and a [`Status`](kinehand_proto::Status); all times are `CLOCK_MONOTONIC`
//! nanoseconds, so `monotonic_ns() - result.capture_ns` is the end-to-end latency.
//!
//! # Two processes
//!
//! A camera process:
//!
//! ```no_run
//! use kinehand_client::prelude::*;
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let mut producer = Producer::new(DEFAULT_PREFIX, 0, 640, 480)?;
//! producer.set_intrinsics(475.065948, 475.065857, 315.944855, 245.287079);
//! loop {
//!     let mut frame = producer.loan(640, 480)?;
//!     // The camera driver writes straight into shared memory.
//!     frame.pixels_mut().fill(800);
//!     frame.header_mut().hint = HandHint::com_uvd(320.0, 240.0, 800.0);
//!     let sequence = producer.send(frame)?;
//!     # if sequence > 10 { break; }
//! }
//! # Ok(())
//! # }
//! ```
//!
//! An application process:
//!
//! ```no_run
//! use std::time::Duration;
//! use kinehand_client::prelude::*;
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let consumer = Consumer::new(DEFAULT_PREFIX, 0)?;
//! while let Some(result) = consumer.next(Duration::from_secs(1))? {
//!     let latency_ms = result.age_ns(monotonic_ns()) as f64 * 1e-6;
//!     match result.pose() {
//!         Some(joints) => println!("#{} wrist at {:?} mm, {latency_ms:.2} ms", result.sequence, joints[0]),
//!         None => println!("#{} {}: {}", result.sequence, result.status, result.reason_text()),
//!     }
//! }
//! # Ok(())
//! # }
//! ```
//!
//! Between them runs the service — or, for trying the library without a model,
//! `kinehand-echo serve` (this crate's binary, the program in [`echo`]), which answers every
//! frame after validating it (ground truth or the hint's centre stands in for the pose).
//! `examples/pipeline.rs` is this example runnable (`-- producer` / `-- consumer`, one
//! terminal each, with `cargo run -p kinehand-client --bin kinehand-echo -- serve` in a
//! third); `client/tests/example.rs` runs it so, as three real processes, and the workspace's
//! `tests/tests/client_processes.rs` also kills a consumer with SIGKILL to show that the
//! others carry on and a new consumer attaches.
//!
//! # Behaviour worth knowing
//!
//! - Nobody waits for anybody: buffers overflow safely (oldest sample dropped), so a slow
//!   consumer cannot stall the service and a stalled service cannot stall the camera. The
//!   [`transport`] docs give the buffer sizes and why.
//! - A producer that exits right after sending loses nothing: it waits, on drop, for the
//!   service's answer to its last frame (bounded; [`Producer::flush`] does it on demand),
//!   because iceoryx2 removes a publisher's unread frames with it.
//! - Start order does not matter and restarts need no clean-up: whichever side comes first
//!   creates the services, creating a node removes what killed processes left behind
//!   (iceoryx2 dead-node clean-up), and ports reconnect to new peers by themselves.
//! - Nodes are created with iceoryx2's signal handling disabled, so the library never takes
//!   Ctrl-C away from the application.
//! - [`Producer`], [`Consumer`] and the transport ports are `Send` (iceoryx2's thread-safe
//!   `ipc_threadsafe` service type), so they can live on a camera or render thread.
#![forbid(unsafe_code)]

mod consumer;
pub mod echo;
mod error;
mod producer;
pub mod smoothing;
pub mod transport;

pub use consumer::{Consumer, StatsConsumer};
pub use error::{Error, Result};
pub use producer::{FrameLoan, Producer};

pub use kinehand_proto as proto;

/// The common imports: the client types and the wire types.
pub mod prelude {
    pub use crate::smoothing::{JointFilter, OneEuro, PosePredictor};
    pub use crate::{Consumer, Error, FrameLoan, Producer, StatsConsumer};
    pub use kinehand_proto::{
        monotonic_ns, unique_prefix, BadFrameReason, FrameHeader, GroundTruth, HandHint, Hint,
        PoseResult, Reason, Stats, Status, DEFAULT_PREFIX, JOINT_NAMES, NUM_JOINTS, WIRE_VERSION,
    };
}
