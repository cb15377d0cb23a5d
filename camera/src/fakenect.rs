//! fakenect dumps: libfreenect's replay format, which its fakenect library plays back in
//! place of a Kinect (`LD_LIBRARY_PATH=…/fakenect FAKENECT_PATH=DIR`), and the Kinect v1's
//! raw 11-bit disparity ↔ mm conversion.
//!
//! A dump is a folder with `INDEX.txt`, one file name per line, and one file per frame named
//! `d-TIME-TIMESTAMP.pgm` (`TIME`: seconds, which fakenect uses to reproduce the spacing;
//! `TIMESTAMP`: the device's 32-bit frame clock). Each depth file is a one-line PGM header
//! `P5 640 480 65535` and then 640 × 480 raw `u16` values, little-endian, as libfreenect's
//! `FREENECT_DEPTH_11BIT` mode delivers them (2047: no measurement). fakenect 0.5 plays only
//! that mode at 640 × 480 (its `fakenect.c`).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// fakenect's only frame size.
pub const WIDTH: u32 = 640;
pub const HEIGHT: u32 = 480;
/// The raw value of a pixel without a measurement.
pub const RAW_NO_VALUE: u16 = 2047;
/// The Kinect v1 measures from about 0.3 m (raw 0 is 305 mm); beyond 10 m libfreenect reports nothing
/// (`FREENECT_DEPTH_MM_MAX_VALUE`).
pub const MAX_MM: f64 = 10_000.0;

// Raw disparity to depth: d = A · tan(raw / B + C), the fit of S. Magnenat for the Kinect v1
// (OpenKinect wiki, "Imaging Information"), in mm.
const A_MM: f64 = 123.6;
const B: f64 = 2842.5;
const C: f64 = 1.1863;

/// Depth in mm of a raw 11-bit value (0: none or out of range).
pub fn raw_to_mm(raw: u16) -> u16 {
    if raw >= RAW_NO_VALUE {
        return 0;
    }
    let d = A_MM * (f64::from(raw) / B + C).tan();
    if d > 0.0 && d <= MAX_MM {
        d.round() as u16
    } else {
        0
    }
}

/// The raw value whose depth is nearest to `mm` ([`RAW_NO_VALUE`] for 0 or out of range).
pub fn mm_to_raw(mm: f64) -> u16 {
    let lowest = A_MM * C.tan();
    if !(lowest..=MAX_MM).contains(&mm) {
        return RAW_NO_VALUE;
    }
    let raw = (((mm / A_MM).atan() - C) * B).round();
    raw.clamp(0.0, f64::from(RAW_NO_VALUE - 1)) as u16
}

/// The 2048-entry raw → mm table the freenect source uses for fakenect's raw frames.
pub fn raw_to_mm_table() -> Vec<u16> {
    (0..=RAW_NO_VALUE).map(raw_to_mm).collect()
}

/// Writes a fakenect dump, one depth frame at a time.
pub struct DumpWriter {
    dir: PathBuf,
    index: BufWriter<File>,
    frames: u64,
    bytes: Vec<u8>,
}

impl DumpWriter {
    /// Creates `dir` (and its parents) with an empty `INDEX.txt`.
    pub fn create(dir: &Path) -> std::io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let index = BufWriter::new(File::create(dir.join("INDEX.txt"))?);
        Ok(DumpWriter {
            dir: dir.to_path_buf(),
            index,
            frames: 0,
            bytes: Vec::with_capacity((WIDTH * HEIGHT * 2) as usize + 32),
        })
    }

    /// One 640 × 480 frame of depth `pixels` in units of `depth_unit_mm`, at `time_s`
    /// seconds (fakenect sleeps the differences) with device timestamp `timestamp`.
    pub fn write_depth(
        &mut self,
        pixels: &[u16],
        depth_unit_mm: f64,
        time_s: f64,
        timestamp: u32,
    ) -> std::io::Result<()> {
        if pixels.len() != (WIDTH * HEIGHT) as usize {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!(
                    "fakenect plays {WIDTH}×{HEIGHT} frames only; this one has {} pixels",
                    pixels.len()
                ),
            ));
        }
        let name = format!("d-{time_s:.6}-{timestamp}.pgm");
        self.bytes.clear();
        self.bytes
            .extend_from_slice(format!("P5 {WIDTH} {HEIGHT} 65535\n").as_bytes());
        for &d in pixels {
            let raw = if d == 0 {
                RAW_NO_VALUE
            } else {
                mm_to_raw(f64::from(d) * depth_unit_mm)
            };
            self.bytes.extend_from_slice(&raw.to_le_bytes());
        }
        std::fs::write(self.dir.join(&name), &self.bytes)?;
        writeln!(self.index, "{name}")?;
        self.frames += 1;
        Ok(())
    }

    /// Flushes the index; returns the frames written.
    pub fn finish(mut self) -> std::io::Result<u64> {
        self.index.flush()?;
        Ok(self.frames)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_survives_raw_within_the_kinects_own_step() {
        for mm in [400.0, 500.0, 700.0, 1000.0, 2000.0, 4000.0] {
            let raw = mm_to_raw(mm);
            let back = f64::from(raw_to_mm(raw));
            // One raw step at this depth: the Kinect's own quantization.
            let step = f64::from(raw_to_mm(raw + 1)) - back;
            assert!(
                (back - mm).abs() <= step / 2.0 + 1.0,
                "{mm}: raw {raw}, back {back}, step {step}"
            );
        }
        // About 1.7 mm per step at 0.7 m, as the Kinect v1 measures there.
        let r = mm_to_raw(700.0);
        let step = raw_to_mm(r + 1) - raw_to_mm(r);
        assert!((1..=3).contains(&step), "{step}");
    }

    #[test]
    fn out_of_range_depths_have_no_value() {
        assert_eq!(mm_to_raw(0.0), RAW_NO_VALUE);
        assert_eq!(mm_to_raw(100.0), RAW_NO_VALUE);
        assert_eq!(mm_to_raw(20_000.0), RAW_NO_VALUE);
        assert_eq!(raw_to_mm(RAW_NO_VALUE), 0);
        assert_eq!(raw_to_mm(2000), 0); // beyond 10 m
        assert_eq!(raw_to_mm(0), 305);
        let table = raw_to_mm_table();
        assert_eq!(table.len(), 2048);
        assert!(table.windows(2).all(|w| w[1] >= w[0] || w[1] == 0));
    }

    #[test]
    fn a_dump_is_an_index_and_raw_pgm_files() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("dump");
        let mut w = DumpWriter::create(&out).unwrap();
        let mut px = vec![0u16; (WIDTH * HEIGHT) as usize];
        px[5] = 700;
        w.write_depth(&px, 1.0, 0.0, 0).unwrap();
        w.write_depth(&px, 1.0, 1.0 / 30.0, 2_000_000).unwrap();
        assert!(w.write_depth(&px[1..], 1.0, 0.1, 1).is_err());
        assert_eq!(w.finish().unwrap(), 2);
        let index = std::fs::read_to_string(out.join("INDEX.txt")).unwrap();
        let names: Vec<&str> = index.lines().collect();
        assert_eq!(names, ["d-0.000000-0.pgm", "d-0.033333-2000000.pgm"]);
        let bytes = std::fs::read(out.join(names[0])).unwrap();
        let header = b"P5 640 480 65535\n";
        assert_eq!(&bytes[..header.len()], header);
        let raw: Vec<u16> = bytes[header.len()..]
            .chunks_exact(2)
            .map(|b| u16::from_le_bytes([b[0], b[1]]))
            .collect();
        assert_eq!(raw.len(), px.len());
        assert_eq!(raw[0], RAW_NO_VALUE);
        assert_eq!(raw[5], mm_to_raw(700.0));
    }
}
