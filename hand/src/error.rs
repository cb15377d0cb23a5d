//! Errors of the hand-model crate.

use thiserror::Error;

pub type Result<T> = std::result::Result<T, HandError>;

#[derive(Debug, Error, PartialEq)]
#[non_exhaustive]
pub enum HandError {
    #[error("batch buffers do not match: {params_len} parameter values need a multiple of 61 and 63 joint values per hand, got {joints_len}")]
    BatchShape {
        params_len: usize,
        joints_len: usize,
    },
    #[error("joint {joint} is not finite")]
    NonFiniteJoint { joint: usize },
    #[error("expected {expected} target points, got {got}")]
    TargetCount { expected: usize, got: usize },
    #[error("the points of joints {a} and {b} coincide; the hand-base frame is undefined")]
    DegenerateFrame { a: &'static str, b: &'static str },
    #[error("subject range {start}..{end} is empty or outside 0..{frames}")]
    SubjectRange {
        start: usize,
        end: usize,
        frames: usize,
    },
    #[error("no frames to fit")]
    NoFrames,
}
