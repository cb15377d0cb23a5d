//! The offline datasets: what training, evaluation and the tools read and write, never the
//! live service.
//!
//! [`labels`] reads the label files of NYU, ICVL, MSRA 2015 and HANDS 2017 into 3D points in
//! kinehand's camera frame (x right, y down, z forward, mm); [`readers`] loads their depth
//! frames; [`shards`] is the training-set format; [`picture`] draws frames and crops for
//! people. The depth frame, the intrinsics, localization and pre-processing are the realtime
//! crate's (`kinehand-depth`).

/// Label files of the public datasets.
pub mod labels;
/// Pictures of frames and crops with skeletons, for people.
pub mod picture;
/// Dataset readers: depth frames with their labels, one interface for all formats.
pub mod readers;
/// The training-set shard format (`.npy` arrays in a folder).
pub mod shards;

pub use labels::{read_labels, DataError, Labels};

/// Where the shared public data lives: `$KINEHAND_DATA`, else `../shared/data` relative to
/// the workspace root.
pub fn shared_data_dir() -> std::path::PathBuf {
    match std::env::var_os("KINEHAND_DATA") {
        Some(p) => p.into(),
        None => std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data"),
    }
}
