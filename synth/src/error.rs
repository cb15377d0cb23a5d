//! Typed errors of the synthetic-data crate.

use kinehand_hand::error::HandError;
use thiserror::Error;

/// Result with [`SynthError`].
pub type Result<T> = std::result::Result<T, SynthError>;

/// What can go wrong while sampling, rendering or corrupting a synthetic frame.
#[derive(Debug, Error, PartialEq)]
#[non_exhaustive]
pub enum SynthError {
    /// The camera cannot be rendered into (zero size, non-finite or non-positive focal length).
    #[error("invalid intrinsics: {reason}")]
    InvalidIntrinsics { reason: &'static str },
    /// A joint handed to the renderer is NaN or infinite.
    #[error("joint {joint} is not finite")]
    NonFiniteJoint { joint: usize },
    /// The joints do not span a hand-base frame (coinciding W/MMCP or IMCP/PMCP).
    #[error("the joints do not form a hand: {0}")]
    DegenerateHand(#[from] HandError),
    /// An option is out of its range.
    #[error("invalid option `{name}`: {reason}")]
    InvalidOption {
        name: &'static str,
        reason: &'static str,
    },
}
