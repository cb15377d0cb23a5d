//! The live machinery the live commands (`camera`, `watch`, `demo`, `bench`, `fuzz`, `soak`)
//! call: the frames to send ([`frames`]), the send loop and its pacing ([`sender`]), the
//! service as a child process ([`service`]), and the tally of results ([`tally`]). Each command
//! parses its arguments, calls these and prints.

pub mod device;
pub mod frames;
pub mod hands_tally;
pub mod recorder;
pub mod sender;
pub mod service;
pub mod tally;
#[cfg(feature = "rerun")]
pub mod viewer;

pub use device::send_camera;
pub use frames::FrameLoop;
pub use hands_tally::HandsTally;
pub use recorder::{recording_metadata, Recorder};
pub use sender::{stop_on_signals, AnswerCounter, FrameSender, Limits, Pace, SendReport};
pub use service::{cpu_seconds, resolve_model, wait_for_service, ServiceArgs, ServiceProcess};
pub use tally::{Tally, Watcher};
