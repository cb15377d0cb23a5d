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

/// The environment variable naming the folder of the public hand data (NYU, ICVL, MSRA 2015,
/// HANDS 2017 files, read in place, never copied into the repository). `scripts/env.sh` sets
/// it to `../shared/data` beside the checkout when it is not set.
pub const DATA_VAR: &str = "KINEHAND_DATA";

/// Why the public data a test or a tool needs is not there: one line that says what is
/// missing and how to get it.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MissingData {
    #[error(
        "KINEHAND_DATA is not set: point it at the folder of the public hand data (`source \
         scripts/env.sh` sets ../shared/data beside the checkout)"
    )]
    Unset,
    #[error(
        "{} is missing: KINEHAND_DATA ({}) does not hold {what} (point KINEHAND_DATA at the \
         folder of the public hand data)",
        path.display(),
        dir.display()
    )]
    Missing {
        path: std::path::PathBuf,
        dir: std::path::PathBuf,
        what: String,
    },
}

/// The folder of the public hand data: `$KINEHAND_DATA`.
pub fn shared_data_dir() -> Result<std::path::PathBuf, MissingData> {
    std::env::var_os(DATA_VAR)
        .map(std::path::PathBuf::from)
        .ok_or(MissingData::Unset)
}

/// `rel` (e.g. `nyu/test_labels_uvd.txt`) inside the public data folder, if it is there.
pub fn data_path(rel: &str) -> Result<std::path::PathBuf, MissingData> {
    let dir = shared_data_dir()?;
    let path = dir.join(rel);
    if path.exists() {
        Ok(path)
    } else {
        Err(MissingData::Missing {
            path,
            dir,
            what: rel.to_string(),
        })
    }
}

/// [`data_path`] for tests and benches: the path, or a panic with the one-line reason.
pub fn require_data(rel: &str) -> std::path::PathBuf {
    data_path(rel).unwrap_or_else(|e| panic!("{e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_data_says_in_one_line_what_is_missing_and_how_to_get_it() {
        // (the error's text, as a test that needs the data prints it)
        let e = MissingData::Missing {
            path: "/nowhere/nyu/x.txt".into(),
            dir: "/nowhere".into(),
            what: "nyu/x.txt".into(),
        };
        let line = e.to_string();
        assert!(!line.contains('\n'), "{line}");
        assert!(line.starts_with("/nowhere/nyu/x.txt is missing: KINEHAND_DATA (/nowhere)"));
        assert!(line.contains("point KINEHAND_DATA at"), "{line}");
        let unset = MissingData::Unset.to_string();
        assert!(
            !unset.contains('\n') && unset.contains("scripts/env.sh"),
            "{unset}"
        );
    }

    #[test]
    fn a_path_that_is_there_is_found() {
        if let Ok(dir) = shared_data_dir() {
            let name = std::fs::read_dir(&dir)
                .ok()
                .and_then(|mut d| d.next())
                .and_then(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned());
            if let Some(name) = name {
                assert_eq!(data_path(&name).unwrap(), dir.join(&name));
            }
            assert!(matches!(
                data_path("no/such/file"),
                Err(MissingData::Missing { .. })
            ));
        }
    }
}
