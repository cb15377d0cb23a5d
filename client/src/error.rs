//! What can go wrong, one error type per kind of operation: creating a port
//! ([`CreateError`]), sending a frame ([`SendError`]), receiving a result ([`ReceiveError`]).
//! [`Error`] holds any of them, for an application that handles them alike.

/// An iceoryx2 call failed; `op` says which step, `source` is iceoryx2's error.
#[derive(Debug, thiserror::Error)]
#[error("{op}: {source}")]
pub struct TransportError {
    /// The step that failed, e.g. "open frames service".
    pub op: &'static str,
    /// iceoryx2's error.
    #[source]
    pub source: Box<dyn std::error::Error + Send + Sync + 'static>,
}

/// A frame size of zero or over the wire maximum
/// ([`MAX_WIDTH`](kinehand_proto::MAX_WIDTH) × [`MAX_HEIGHT`](kinehand_proto::MAX_HEIGHT)).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("frame size {width}x{height} is outside 1x1..={max_width}x{max_height}")]
pub struct FrameSizeError {
    /// Requested width.
    pub width: u32,
    /// Requested height.
    pub height: u32,
    /// Largest width accepted.
    pub max_width: u32,
    /// Largest height accepted.
    pub max_height: u32,
}

/// Creating a producer, consumer or port failed.
#[derive(Debug, thiserror::Error)]
pub enum CreateError {
    /// The prefix makes an invalid iceoryx2 service name (empty or over 255 bytes).
    #[error("invalid service name {0:?}")]
    ServiceName(String),
    /// The producer's preallocated frame size is out of range.
    #[error(transparent)]
    FrameSize(#[from] FrameSizeError),
    /// The shared memory could not be set up: another peer holds the service with other
    /// settings or of another layout, the port limits are reached, or iceoryx2 failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
}

/// Loaning, sending or flushing a frame failed.
#[derive(Debug, thiserror::Error)]
pub enum SendError {
    /// The frame size is out of range.
    #[error(transparent)]
    FrameSize(#[from] FrameSizeError),
    /// A pixel slice whose length is not width × height.
    #[error("{got} pixels given for a {width}x{height} frame")]
    PixelCount {
        /// Pixels given.
        got: usize,
        /// Frame width.
        width: u32,
        /// Frame height.
        height: u32,
    },
    /// iceoryx2 could not loan or deliver the frame (e.g. every loan is taken).
    #[error(transparent)]
    Transport(#[from] TransportError),
}

/// Receiving a result failed.
#[derive(Debug, thiserror::Error)]
pub enum ReceiveError {
    /// A result written by a peer of another wire version (the same layout with another
    /// meaning; a peer of another layout cannot open the service at all). It is counted as
    /// taken, so the next call goes on with the next result.
    #[error("result of wire version {found}, this client reads version {expected}: update the client or the service")]
    WireVersion {
        /// The result's version.
        found: u32,
        /// [`WIRE_VERSION`](kinehand_proto::WIRE_VERSION).
        expected: u32,
    },
    /// iceoryx2 failed to receive or to wait.
    #[error(transparent)]
    Transport(#[from] TransportError),
}

/// Any error of the client library.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// See [`CreateError`].
    #[error(transparent)]
    Create(#[from] CreateError),
    /// See [`SendError`].
    #[error(transparent)]
    Send(#[from] SendError),
    /// See [`ReceiveError`].
    #[error(transparent)]
    Receive(#[from] ReceiveError),
    /// See [`TransportError`] (the service-side ports and node tools).
    #[error(transparent)]
    Transport(#[from] TransportError),
}

/// The client library's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Wraps an iceoryx2 error with the step that failed.
pub(crate) fn transport<E>(op: &'static str) -> impl FnOnce(E) -> TransportError
where
    E: std::error::Error + Send + Sync + 'static,
{
    move |e| TransportError {
        op,
        source: Box::new(e),
    }
}
