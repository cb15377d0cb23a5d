//! The realtime depth path: what runs on every live frame, and nothing else.
//!
//! [`camera`] holds the intrinsics of the known sensors and the uvd ↔ xyz conversions,
//! [`depth`] the depth frame, [`localize`] finds the hand centre (from labels, a hint, the
//! previous pose or the frame itself), and [`preprocess`] is the paper's pre-processing (R_CAM,
//! the cube, the 176×176 crop) and its inverse (docs/DESIGN.md, "Pre-processing"). The service
//! links this crate and not the offline datasets (`kinehand-data`: readers, labels, shards,
//! pictures), so the realtime binary carries no image decoder or array format.

/// Intrinsics and projections.
pub mod camera;
/// A pose's confidence from the crop: do its joints lie on the hand, just behind its surface?
pub mod confidence;
/// Depth frames.
pub mod depth;
/// Hand localization: the hand centre from labels, a hint, a previous pose or the frame itself.
pub mod localize;
/// The paper's pre-processing: R_CAM, the cube, the 176×176 crop, and its inverse.
pub mod preprocess;
/// The cascade's input planes: the crop pooled by 2 and 4, and the normalization windows.
pub mod window;

pub use camera::Intrinsics;
pub use depth::DepthFrame;
