use iceoryx2::prelude::ZeroCopySend;

/// What became of a frame. A `u32` newtype rather than a Rust `enum`: a value from a newer peer
/// is just an unknown code ([`Status::is_known`] is false), never undefined behaviour.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, ZeroCopySend)]
#[type_name("kinehand::Status")]
pub struct Status(pub u32);

impl Status {
    /// A pose was estimated: joints, Λ and the cascade's transforms are valid.
    pub const OK: Status = Status(0);
    /// The frame was fine but no hand was found in it.
    pub const NO_HAND: Status = Status(1);
    /// The frame was malformed; [`Reason`] says how.
    pub const BAD_FRAME: Status = Status(2);
    /// Answered without inference: the frame was older than the latency budget when it would
    /// have started, or could not be queued.
    pub const LATE: Status = Status(3);
    /// The model failed on this frame (inference error, non-finite output).
    pub const MODEL_ERROR: Status = Status(4);

    /// Every status this version knows, in code order.
    pub const ALL: [Status; 5] = [
        Status::OK,
        Status::NO_HAND,
        Status::BAD_FRAME,
        Status::LATE,
        Status::MODEL_ERROR,
    ];

    /// Whether this version knows the code.
    pub fn is_known(self) -> bool {
        self.0 < Self::ALL.len() as u32
    }

    /// A short kebab-case name (`ok`, `no-hand`, `bad-frame`, `late`, `model-error`), or
    /// `unknown` for a code this version does not know.
    pub fn name(self) -> &'static str {
        match self {
            Status::OK => "ok",
            Status::NO_HAND => "no-hand",
            Status::BAD_FRAME => "bad-frame",
            Status::LATE => "late",
            Status::MODEL_ERROR => "model-error",
            _ => "unknown",
        }
    }

    /// The status of a [`Status::name`].
    pub fn from_name(name: &str) -> Option<Status> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }
}

impl std::fmt::Display for Status {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.is_known() {
            f.write_str(self.name())
        } else {
            write!(f, "unknown({})", self.0)
        }
    }
}

/// Why a frame got its [`Status`]: a machine-readable code next to the human-readable
/// [`PoseResult::reason_text`](crate::PoseResult::reason_text). Codes are grouped by status
/// (1xx bad frame, 2xx no hand, 3xx late, 4xx model error) so a consumer can tell the family
/// of a code it does not know; [`Reason::NONE`] goes with [`Status::OK`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, ZeroCopySend)]
#[type_name("kinehand::Reason")]
pub struct Reason(pub u32);

impl Reason {
    /// No reason: the frame was answered `ok`.
    pub const NONE: Reason = Reason(0);

    /// Bad frame: the pixel count is not `width × height`.
    pub const LENGTH_MISMATCH: Reason = Reason(101);
    /// Bad frame: width or height is zero.
    pub const ZERO_SIZE: Reason = Reason(102);
    /// Bad frame: width or height exceeds [`MAX_WIDTH`](crate::MAX_WIDTH) /
    /// [`MAX_HEIGHT`](crate::MAX_HEIGHT).
    pub const TOO_LARGE: Reason = Reason(103);
    /// Bad frame: every pixel is 0 (no measurement anywhere).
    pub const ALL_ZERO_DEPTH: Reason = Reason(104);
    /// Bad frame: the header's wire version is not [`WIRE_VERSION`](crate::WIRE_VERSION).
    pub const WIRE_VERSION: Reason = Reason(105);
    /// Bad frame: fx or fy not finite and positive, or cx / cy not finite.
    pub const BAD_INTRINSICS: Reason = Reason(106);
    /// Bad frame: depth unit not finite and positive.
    pub const BAD_DEPTH_UNIT: Reason = Reason(107);
    /// Bad frame: unknown hint kind, non-finite hint values, or an empty / inverted box.
    pub const BAD_HINT: Reason = Reason(108);
    /// Bad frame: ground-truth flag neither 0 nor 1, or non-finite joints.
    pub const BAD_GROUND_TRUTH: Reason = Reason(109);
    /// Bad frame: the header's stream id is not the stream of the service it came in on.
    pub const STREAM_MISMATCH: Reason = Reason(110);
    /// Bad frame: the capture time lies ahead of the moment the service received the frame
    /// (by more than [`FUTURE_CAPTURE_TOLERANCE_NS`](crate::FUTURE_CAPTURE_TOLERANCE_NS)):
    /// the producer's clock is not `CLOCK_MONOTONIC`.
    pub const CAPTURE_IN_FUTURE: Reason = Reason(111);

    /// No hand: nothing in the working depth range of the automatic localization.
    pub const NOTHING_IN_RANGE: Reason = Reason(201);
    /// No hand: too few valid pixels around the hint or the tracked position.
    pub const TOO_FEW_POINTS: Reason = Reason(202);

    /// Late: older than the latency budget when it would have started.
    pub const OVER_BUDGET: Reason = Reason(301);
    /// Late: the bounded queue in front of the workers was full.
    pub const QUEUE_FULL: Reason = Reason(302);
    /// Late: the service was shutting down.
    pub const SHUTTING_DOWN: Reason = Reason(303);
    /// Late: a newer frame of the same stream was taken before any work on this one started
    /// (streams served newest-first).
    pub const SUPERSEDED: Reason = Reason(304);
    /// Late: the frames the service holds would exceed its frame memory budget (the
    /// stream's share of `frame-memory-mib`).
    pub const MEMORY_BUDGET: Reason = Reason(305);

    /// Model error: inference returned an error.
    pub const INFERENCE_FAILED: Reason = Reason(401);
    /// Model error: the model produced NaN or infinite values.
    pub const NON_FINITE_OUTPUT: Reason = Reason(402);

    /// Every reason this version knows.
    pub const ALL: [Reason; 21] = [
        Reason::NONE,
        Reason::LENGTH_MISMATCH,
        Reason::ZERO_SIZE,
        Reason::TOO_LARGE,
        Reason::ALL_ZERO_DEPTH,
        Reason::WIRE_VERSION,
        Reason::BAD_INTRINSICS,
        Reason::BAD_DEPTH_UNIT,
        Reason::BAD_HINT,
        Reason::BAD_GROUND_TRUTH,
        Reason::STREAM_MISMATCH,
        Reason::CAPTURE_IN_FUTURE,
        Reason::NOTHING_IN_RANGE,
        Reason::TOO_FEW_POINTS,
        Reason::OVER_BUDGET,
        Reason::QUEUE_FULL,
        Reason::SHUTTING_DOWN,
        Reason::SUPERSEDED,
        Reason::MEMORY_BUDGET,
        Reason::INFERENCE_FAILED,
        Reason::NON_FINITE_OUTPUT,
    ];

    /// Whether this version knows the code.
    pub fn is_known(self) -> bool {
        self.name() != "unknown"
    }

    /// A short kebab-case name, or `unknown`.
    pub fn name(self) -> &'static str {
        match self {
            Reason::NONE => "none",
            Reason::LENGTH_MISMATCH => "length-mismatch",
            Reason::ZERO_SIZE => "zero-size",
            Reason::TOO_LARGE => "too-large",
            Reason::ALL_ZERO_DEPTH => "all-zero-depth",
            Reason::WIRE_VERSION => "wire-version",
            Reason::BAD_INTRINSICS => "bad-intrinsics",
            Reason::BAD_DEPTH_UNIT => "bad-depth-unit",
            Reason::BAD_HINT => "bad-hint",
            Reason::BAD_GROUND_TRUTH => "bad-ground-truth",
            Reason::STREAM_MISMATCH => "stream-mismatch",
            Reason::CAPTURE_IN_FUTURE => "capture-in-future",
            Reason::NOTHING_IN_RANGE => "nothing-in-range",
            Reason::TOO_FEW_POINTS => "too-few-points",
            Reason::OVER_BUDGET => "over-budget",
            Reason::QUEUE_FULL => "queue-full",
            Reason::SHUTTING_DOWN => "shutting-down",
            Reason::SUPERSEDED => "superseded",
            Reason::MEMORY_BUDGET => "memory-budget",
            Reason::INFERENCE_FAILED => "inference-failed",
            Reason::NON_FINITE_OUTPUT => "non-finite-output",
            _ => "unknown",
        }
    }

    /// The reason of a [`Reason::name`].
    pub fn from_name(name: &str) -> Option<Reason> {
        Self::ALL.into_iter().find(|r| r.name() == name)
    }

    /// The status family of the code, also for codes this version does not know
    /// (by the hundreds digit); `None` for codes outside every family.
    pub fn status(self) -> Option<Status> {
        match self.0 {
            0 => Some(Status::OK),
            100..=199 => Some(Status::BAD_FRAME),
            200..=299 => Some(Status::NO_HAND),
            300..=399 => Some(Status::LATE),
            400..=499 => Some(Status::MODEL_ERROR),
            _ => None,
        }
    }
}

impl std::fmt::Display for Reason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.is_known() {
            f.write_str(self.name())
        } else {
            write!(f, "unknown({})", self.0)
        }
    }
}
