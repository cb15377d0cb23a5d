//! The kinehand client library: send depth frames to the hand-tracking service and receive
//! hand poses, over iceoryx2 shared memory (the wire types of `kinehand-proto`;
//! docs/ARCHITECTURE.md).
//!
//! It links iceoryx2 and the wire types ([`kinehand_proto`]) and nothing heavier — no
//! libtorch, no hand model — so an application stays small.
//!
//! - [`Producer`] (camera side, [`Producer::builder`]): loan a frame buffer in shared memory,
//!   fill the pixels in place and set what the application knows (hint, ground truth, tag,
//!   capture time), send. Sequence numbers and capture times are filled in unless set.
//! - [`Consumer`] (application side): results of one stream in frame order — blocking
//!   [`Consumer::next`] with a timeout ([`Next`]: a result, a timeout or an interrupt),
//!   [`Consumer::try_next`], [`Consumer::latest`]; [`Decode::outcome`] turns a result into an
//!   [`Outcome`] (a pose, or why not).
//! - Both wait for the service with `wait_for_service(timeout)`; each operation has its own
//!   error type ([`CreateError`], [`SendError`], [`ReceiveError`]).
//! - `openxr` (cargo feature `openxr`): the 26 OpenXR joints of a result, with orientations
//!   and radii, from its Λ through the hand model.
//! - [`smoothing`]: a One Euro filter for the joints, and poses at a requested time
//!   ([`Consumer::pose_at`]: interpolated between results or extrapolated forward).
//! - [`StatsConsumer`]: the service's once-a-second [`Stats`](kinehand_proto::Stats).
//! - [`transport`]: the services' quality-of-service settings, shared by every side so they
//!   always agree. The service-side ports (`FrameReceiver`, `ResultSender`, `StatsSender`),
//!   node tools, the raw header of a loan and the `echo` stand-in are not part of an
//!   application's API: they come with the cargo feature `service-side`, which the service
//!   and the tools turn on.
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
//! use std::time::Duration;
//! use kinehand_client::prelude::*;
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let mut producer = Producer::builder(DEFAULT_PREFIX)
//!     .stream(0)
//!     .max_size(640, 480)
//!     .intrinsics(Intrinsics::new(475.065948, 475.065857, 315.944855, 245.287079))
//!     .create()?;
//! producer.wait_for_service(Duration::from_secs(5));
//! loop {
//!     let mut frame = producer.loan(640, 480)?;
//!     // The camera driver writes straight into shared memory.
//!     frame.pixels_mut().fill(800);
//!     frame.set_hint(HandHint::com_uvd(320.0, 240.0, 800.0));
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
//! if !consumer.wait_for_service(Duration::from_secs(5)) {
//!     eprintln!("no kinehand service is running yet");
//! }
//! while let Next::Result(result) = consumer.next(Duration::from_secs(1))? {
//!     let latency_ms = result.age_ns(monotonic_ns()) as f64 * 1e-6;
//!     match result.outcome() {
//!         Outcome::Pose(p) => println!(
//!             "#{} wrist at {:?} mm, confidence {:.2}, {latency_ms:.2} ms",
//!             result.sequence, p.joints[0], p.confidence
//!         ),
//!         other => println!("#{} no pose: {:?}", result.sequence, other.why()),
//!     }
//! }
//! # Ok(())
//! # }
//! ```
//!
//! Between them runs the service — or, for trying the library without a model,
//! `kinehand-echo serve` (this crate's binary with the `service-side` feature), which answers every
//! frame after validating it (ground truth or the hint's centre stands in for the pose).
//! `examples/pipeline.rs` is this example runnable (`-- producer` / `-- consumer`, one
//! terminal each, with `cargo run -p kinehand-client --features service-side --bin kinehand-echo -- serve` in a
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
#[cfg(feature = "service-side")]
pub mod echo;
mod error;
#[cfg(feature = "openxr")]
pub mod openxr;
mod outcome;
mod producer;
pub mod smoothing;
pub mod transport;

pub use consumer::{Consumer, Next, StatsConsumer};
pub use error::{
    CreateError, Error, FrameSizeError, ReceiveError, Result, SendError, TransportError,
};
pub use outcome::{Decode, Outcome, Pose, Why};
pub use producer::{FrameLoan, Intrinsics, Producer, ProducerBuilder};

pub use kinehand_proto as proto;

/// The common imports: the client types and the wire types.
pub mod prelude {
    pub use crate::smoothing::{JointFilter, OneEuro, PosePredictor};
    pub use crate::{
        Consumer, Decode, Error, FrameLoan, Intrinsics, Next, Outcome, Producer, StatsConsumer,
    };
    pub use kinehand_proto::{
        monotonic_ns, unique_prefix, BadFrameReason, FrameHeader, GroundTruth, HandHint, HandPose,
        HandView, Handedness, HandednessSource, Hint, PoseResult, Reason, Stats, Status,
        DEFAULT_PREFIX, JOINT_NAMES, MAX_HANDS, NUM_JOINTS, WIRE_VERSION,
    };
}
