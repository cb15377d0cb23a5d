/// What can go wrong in the client library.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An iceoryx2 call failed; `op` says which step, `source` is iceoryx2's error.
    #[error("{op}: {source}")]
    Transport {
        /// The step that failed, e.g. "open frames service".
        op: &'static str,
        /// iceoryx2's error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync + 'static>,
    },
    /// The prefix makes an invalid iceoryx2 service name (empty or over 255 bytes).
    #[error("invalid service name {0:?}")]
    ServiceName(String),
    /// A frame size of zero or over the wire maximum
    /// ([`MAX_WIDTH`](kinehand_proto::MAX_WIDTH) × [`MAX_HEIGHT`](kinehand_proto::MAX_HEIGHT)).
    #[error("frame size {width}x{height} is outside 1x1..={max_width}x{max_height}")]
    FrameSize {
        /// Requested width.
        width: u32,
        /// Requested height.
        height: u32,
        /// Largest width accepted.
        max_width: u32,
        /// Largest height accepted.
        max_height: u32,
    },
    /// A result written by a peer of another wire version (the same layout with another
    /// meaning; a peer of another layout cannot open the service at all).
    #[error("result of wire version {found}, this client reads version {expected}: update the client or the service")]
    WireVersion {
        /// The result's version.
        found: u32,
        /// [`WIRE_VERSION`](kinehand_proto::WIRE_VERSION).
        expected: u32,
    },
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
}

/// The client library's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Wraps an iceoryx2 error with the step that failed.
pub(crate) fn transport<E>(op: &'static str) -> impl FnOnce(E) -> Error
where
    E: std::error::Error + Send + Sync + 'static,
{
    move |e| Error::Transport {
        op,
        source: Box::new(e),
    }
}
