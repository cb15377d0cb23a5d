//! Depth-camera geometry and dataset readers.
//!
//! [`camera`] holds the intrinsics of the known sensors and the uvd ↔ xyz conversions;
//! [`labels`] reads the label files of NYU, ICVL, MSRA 2015 and HANDS 2017 into 3D points in
//! kinehand's camera frame (x right, y down, z forward, mm).

/// Intrinsics and projections.
pub mod camera;
/// Depth frames.
pub mod depth;
/// Label files of the public datasets.
pub mod labels;
/// Hand localization: the hand centre from labels, a hint, a previous pose or the frame itself.
pub mod localize;
/// Pictures of frames and crops with skeletons, for people.
pub mod picture;
/// The paper's pre-processing: R_CAM, the cube, the 176×176 crop, and its inverse.
pub mod preprocess;
/// Dataset readers: depth frames with their labels, one interface for all formats.
pub mod readers;
/// The training-set shard format (`.npy` arrays in a folder).
pub mod shards;

pub use camera::Intrinsics;
pub use depth::DepthFrame;
pub use labels::{read_labels, DataError, Labels};

/// Where the shared public data lives: `$KINEHAND_DATA`, else `../shared/data` relative to
/// the workspace root.
pub fn shared_data_dir() -> std::path::PathBuf {
    match std::env::var_os("KINEHAND_DATA") {
        Some(p) => p.into(),
        None => std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data"),
    }
}
