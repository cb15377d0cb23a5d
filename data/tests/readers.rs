//! The dataset readers: small files of every format written to a temporary folder and read
//! back exactly, the error cases, and the real NYU test frame 1.

use image::{ImageBuffer, Luma, Rgb, RgbImage};
use kinehand_data::readers::{open_dataset, read_msra_bin, ReadError};
use kinehand_data::{read_labels, DataError};
use kinehand_depth::Intrinsics;
use kinehand_hand::joint_map::DatasetFormat;
use nalgebra::Vector3;
use std::fs;
use std::path::Path;

/// A depth pattern that exercises both bytes, includes zeros and the u16 extremes.
fn pattern(w: u32, h: u32, seed: u32) -> Vec<u16> {
    (0..w * h)
        .map(|i| {
            let (u, v) = (i % w, i / w);
            match (u + v + seed) % 97 {
                0 => 0,
                1 => u16::MAX,
                _ => ((u * 7 + v * 131 + seed * 1013) % 65536) as u16,
            }
        })
        .collect()
}

fn write_nyu_png(path: &Path, w: u32, h: u32, depth: &[u16]) {
    fs::create_dir_all(path.parent().unwrap()).unwrap();
    // R carries junk: the reader must use only G·256 + B.
    let img = RgbImage::from_fn(w, h, |u, v| {
        let d = depth[(v * w + u) as usize];
        Rgb([(u % 251) as u8, (d >> 8) as u8, (d & 0xff) as u8])
    });
    img.save(path).unwrap();
}

fn write_png16(path: &Path, w: u32, h: u32, depth: &[u16]) {
    fs::create_dir_all(path.parent().unwrap()).unwrap();
    let img: ImageBuffer<Luma<u16>, Vec<u16>> =
        ImageBuffer::from_raw(w, h, depth.to_vec()).unwrap();
    img.save(path).unwrap();
}

fn numbers(values: &[f64]) -> String {
    values
        .iter()
        .map(|v| format!("{v}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// `n` points of frame `f` as flat triples.
fn triples(n: usize, f: usize, z: f64) -> Vec<f64> {
    (0..n)
        .flat_map(|j| {
            [
                100.0 + 3.5 * j as f64 + f as f64,
                80.0 + 2.25 * j as f64,
                z + j as f64,
            ]
        })
        .collect()
}

fn points_of(c: &[f64], f: impl Fn(f64, f64, f64) -> Vector3<f64>) -> Vec<Vector3<f64>> {
    c.chunks_exact(3).map(|c| f(c[0], c[1], c[2])).collect()
}

// ---------------------------------------------------------------- NYU

fn nyu_dataset(root: &Path, frames: usize) -> Vec<Vec<f64>> {
    let labels: Vec<Vec<f64>> = (0..frames).map(|f| triples(14, f, 700.0)).collect();
    let text: String = labels.iter().map(|l| numbers(l) + "\n").collect();
    fs::write(root.join("test_labels_uvd.txt"), text).unwrap();
    let list: String = (0..frames)
        .map(|f| format!("test/depth_1_{:07}.png\n", f + 1))
        .collect();
    fs::write(root.join("test_list.txt"), list).unwrap();
    labels
}

#[test]
fn nyu_frames_read_back_exactly_from_the_listed_path_or_the_root() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let labels = nyu_dataset(root, 2);
    let d0 = pattern(640, 480, 0);
    let d1 = pattern(640, 480, 1);
    write_nyu_png(&root.join("test/depth_1_0000001.png"), 640, 480, &d0);
    // Frame 2 lies directly in the root, as in the shared data folder.
    write_nyu_png(&root.join("depth_1_0000002.png"), 640, 480, &d1);

    let r = open_dataset(DatasetFormat::Nyu, root).unwrap();
    assert_eq!(r.format(), DatasetFormat::Nyu);
    assert_eq!(r.len(), 2);
    assert_eq!(r.intrinsics(), Intrinsics::NYU);
    for (i, depth) in [d0, d1].iter().enumerate() {
        let s = r.frame(i).unwrap();
        assert_eq!(s.name, format!("test/depth_1_{:07}.png", i + 1));
        assert_eq!(s.frame.intrinsics, Intrinsics::NYU);
        assert_eq!(s.frame.depth_unit_mm, 1.0);
        assert_eq!(&s.frame.pixels, depth);
        let expected = points_of(&labels[i], |u, v, d| Intrinsics::NYU.uvd_to_xyz(u, v, d));
        assert_eq!(s.points, expected);
        assert_eq!(s.points.as_slice(), r.labels().frame(i));
    }
    let all: Vec<_> = r.samples().collect::<Result<_, _>>().unwrap();
    assert_eq!(all.len(), 2);
    assert!(matches!(
        r.frame(2),
        Err(ReadError::Index { index: 2, len: 2 })
    ));
}

#[test]
fn a_missing_nyu_image_is_an_error_naming_the_paths() {
    let dir = tempfile::tempdir().unwrap();
    nyu_dataset(dir.path(), 2);
    write_nyu_png(
        &dir.path().join("test/depth_1_0000001.png"),
        640,
        480,
        &pattern(640, 480, 0),
    );
    let r = open_dataset(DatasetFormat::Nyu, dir.path()).unwrap();
    r.frame(0).unwrap();
    let err = r.frame(1).unwrap_err();
    match &err {
        ReadError::MissingImage { index, name, tried } => {
            assert_eq!(*index, 1);
            assert_eq!(name, "test/depth_1_0000002.png");
            assert_eq!(
                tried,
                &vec![
                    dir.path().join("test/depth_1_0000002.png"),
                    dir.path().join("depth_1_0000002.png"),
                ]
            );
        }
        other => panic!("unexpected {other:?}"),
    }
    let msg = err.to_string();
    assert!(msg.contains("depth_1_0000002.png"), "{msg}");
    assert!(msg.contains(&dir.path().display().to_string()), "{msg}");
}

#[test]
fn nyu_checks_size_pixel_type_and_the_frame_count() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    nyu_dataset(root, 2);
    write_nyu_png(
        &root.join("test/depth_1_0000001.png"),
        320,
        240,
        &pattern(320, 240, 0),
    );
    write_png16(
        &root.join("test/depth_1_0000002.png"),
        640,
        480,
        &pattern(640, 480, 0),
    );
    let r = open_dataset(DatasetFormat::Nyu, root).unwrap();
    match r.frame(0) {
        Err(ReadError::ImageSize {
            expected, found, ..
        }) => {
            assert_eq!(expected, (640, 480));
            assert_eq!(found, (320, 240));
        }
        other => panic!("unexpected {other:?}"),
    }
    assert!(matches!(r.frame(1), Err(ReadError::PixelFormat { .. })));

    // A list shorter than the labels.
    fs::write(root.join("test_list.txt"), "test/depth_1_0000001.png\n").unwrap();
    match open_dataset(DatasetFormat::Nyu, root) {
        Err(ReadError::FrameCount {
            label_frames: 2,
            found: 1,
            ..
        }) => {}
        Err(e) => panic!("unexpected {e:?}"),
        Ok(_) => panic!("a count mismatch was accepted"),
    }
    // No list at all.
    fs::remove_file(root.join("test_list.txt")).unwrap();
    assert!(matches!(
        open_dataset(DatasetFormat::Nyu, root),
        Err(ReadError::Io { .. })
    ));
}

#[test]
fn an_empty_folder_has_no_label_file() {
    let dir = tempfile::tempdir().unwrap();
    for format in DatasetFormat::ALL {
        match open_dataset(format, dir.path()) {
            Err(ReadError::NoLabelFile { tried, .. }) => assert!(!tried.is_empty()),
            Err(e) => panic!("{format:?}: unexpected {e:?}"),
            Ok(_) => panic!("{format:?}: opened an empty folder"),
        }
    }
}

#[test]
fn a_malformed_label_file_passes_the_label_error_on() {
    let dir = tempfile::tempdir().unwrap();
    nyu_dataset(dir.path(), 1);
    fs::write(dir.path().join("test_labels_uvd.txt"), "1 2 3\n").unwrap();
    assert!(matches!(
        open_dataset(DatasetFormat::Nyu, dir.path()),
        Err(ReadError::Labels(DataError::FieldCount { .. }))
    ));
}

// ---------------------------------------------------------------- ICVL

#[test]
fn icvl_frames_read_back_exactly_from_root_or_depth_folder() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let names = ["201403121135/image_0000.png", "201403121135/image_0001.png"];
    let labels: Vec<Vec<f64>> = (0..2).map(|f| triples(16, f, 350.0)).collect();
    let text: String = names
        .iter()
        .zip(&labels)
        .map(|(n, l)| format!("{n} {}\n", numbers(l)))
        .collect();
    fs::write(root.join("labels.txt"), text).unwrap();
    let d0 = pattern(320, 240, 3);
    let d1 = pattern(320, 240, 4);
    write_png16(&root.join("Depth").join(names[0]), 320, 240, &d0);
    write_png16(&root.join(names[1]), 320, 240, &d1);

    for opened_by in [root.to_path_buf(), root.join("labels.txt")] {
        let r = open_dataset(DatasetFormat::Icvl, &opened_by).unwrap();
        assert_eq!(r.len(), 2);
        for (i, depth) in [&d0, &d1].into_iter().enumerate() {
            let s = r.frame(i).unwrap();
            assert_eq!(s.name, names[i]);
            assert_eq!(s.frame.intrinsics, Intrinsics::ICVL);
            assert_eq!(&s.frame.pixels, depth);
            let expected = points_of(&labels[i], |u, v, d| Intrinsics::ICVL.uvd_to_xyz(u, v, d));
            assert_eq!(s.points, expected);
        }
    }
}

#[test]
fn icvl_needs_image_names_and_the_icvl_size() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let l = numbers(&triples(16, 0, 350.0));
    // The evaluation collection's files carry no image path: nothing to read images from.
    fs::write(root.join("test.txt"), format!("a.png {l}\n{l}\n")).unwrap();
    match open_dataset(DatasetFormat::Icvl, root) {
        Err(ReadError::MissingNames {
            frames: 2,
            names: 1,
            ..
        }) => {}
        Err(e) => panic!("unexpected {e:?}"),
        Ok(_) => panic!("accepted lines without names"),
    }
    fs::write(root.join("test.txt"), format!("a.png {l}\n")).unwrap();
    write_png16(&root.join("a.png"), 640, 480, &pattern(640, 480, 0));
    let r = open_dataset(DatasetFormat::Icvl, root).unwrap();
    assert!(matches!(
        r.frame(0),
        Err(ReadError::ImageSize {
            expected: (320, 240),
            found: (640, 480),
            ..
        })
    ));
    // An 8-bit grey PNG of the right size is not a depth image.
    image::GrayImage::new(320, 240)
        .save(root.join("a.png"))
        .unwrap();
    assert!(matches!(r.frame(0), Err(ReadError::PixelFormat { .. })));
}

// ---------------------------------------------------------------- HANDS 2017

#[test]
fn hands17_frames_read_back_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let labels: Vec<Vec<f64>> = (0..3).map(|f| triples(21, f, 420.0)).collect();
    let text: String = labels
        .iter()
        .enumerate()
        .map(|(f, l)| format!("image_D{:08}.png {}\n", f + 1, numbers(l)))
        .collect();
    fs::write(root.join("Training_Annotation.txt"), text).unwrap();
    let depths: Vec<Vec<u16>> = (0..3).map(|f| pattern(640, 480, 10 + f)).collect();
    for (f, d) in depths.iter().enumerate() {
        let sub = if f == 1 { "." } else { "images" };
        write_png16(
            &root.join(sub).join(format!("image_D{:08}.png", f + 1)),
            640,
            480,
            d,
        );
    }
    let r = open_dataset(DatasetFormat::Hands17, root).unwrap();
    assert_eq!(r.len(), 3);
    assert_eq!(r.name(2).unwrap(), "image_D00000003.png");
    for (f, d) in depths.iter().enumerate() {
        let s = r.frame(f).unwrap();
        assert_eq!(s.frame.intrinsics, Intrinsics::HANDS17);
        assert_eq!(&s.frame.pixels, d);
        assert_eq!(s.points, points_of(&labels[f], Vector3::new));
    }
    fs::remove_file(root.join("images/image_D00000003.png")).unwrap();
    assert!(matches!(
        r.frame(2),
        Err(ReadError::MissingImage { index: 2, .. })
    ));
}

// ---------------------------------------------------------------- MSRA 2015

fn bin_bytes(header: [i32; 6], patch: &[f32]) -> Vec<u8> {
    let mut b: Vec<u8> = header.iter().flat_map(|v| v.to_le_bytes()).collect();
    b.extend(patch.iter().flat_map(|v| v.to_le_bytes()));
    b
}

/// A sequence of `frames` frames; frame f has the patch columns 10+f..40+f, rows 20..70.
fn msra_sequence(root: &Path, frames: usize) -> (Vec<Vec<f64>>, Vec<Vec<u16>>) {
    let labels: Vec<Vec<f64>> = (0..frames)
        .map(|f| {
            let mut l = triples(21, f, 0.0);
            for z in l.iter_mut().skip(2).step_by(3) {
                *z = -(300.0 + *z); // MSRA stores z negated
            }
            l
        })
        .collect();
    let mut text = format!("{frames}\n");
    for l in &labels {
        text += &numbers(l);
        text += "\n";
    }
    fs::write(root.join("joint.txt"), text).unwrap();
    let mut images = Vec::new();
    for f in 0..frames {
        let (left, top, right, bottom) = (10 + f as i32, 20, 40 + f as i32, 70);
        let pw = (right - left) as usize;
        let mut frame = vec![0u16; 320 * 240];
        let patch: Vec<f32> = (0..pw * (bottom - top) as usize)
            .map(|j| {
                let (row, col) = (top as usize + j / pw, left as usize + j % pw);
                let (value, stored) = match j % 11 {
                    0 => (0.0, 0), // no measurement
                    1 => (-5.0, 0),
                    2 => (f32::NAN, 0),
                    3 => (400.4, 400), // rounded to whole mm
                    4 => (400.6, 401),
                    _ => {
                        let d = 250 + (j % 300) as u16;
                        (f32::from(d), d)
                    }
                };
                frame[row * 320 + col] = stored;
                value
            })
            .collect();
        fs::write(
            root.join(format!("{f:06}_depth.bin")),
            bin_bytes([320, 240, left, top, right, bottom], &patch),
        )
        .unwrap();
        images.push(frame);
    }
    (labels, images)
}

#[test]
fn msra_frames_read_back_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let (labels, images) = msra_sequence(dir.path(), 2);
    let r = open_dataset(DatasetFormat::Msra, dir.path()).unwrap();
    assert_eq!(r.len(), 2);
    for f in 0..2 {
        let s = r.frame(f).unwrap();
        assert_eq!(s.name, format!("{f:06}_depth.bin"));
        assert_eq!(s.frame.intrinsics, Intrinsics::MSRA);
        assert_eq!(s.frame.pixels, images[f]);
        assert_eq!(
            s.points,
            points_of(&labels[f], |x, y, z| Vector3::new(x, -y, -z))
        );
        assert_eq!(
            s.points,
            read_labels(DatasetFormat::Msra, &dir.path().join("joint.txt"))
                .unwrap()
                .frame(f)
        );
    }
}

#[test]
fn msra_rejects_truncated_and_bad_bins_and_count_mismatches() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    msra_sequence(root, 2);
    let path = root.join("000001_depth.bin");
    let full = fs::read(&path).unwrap();

    fs::write(&path, &full[..full.len() - 4]).unwrap();
    match read_msra_bin(&path) {
        Err(ReadError::BinSize {
            expected, found, ..
        }) => {
            assert_eq!(expected, full.len() as u64);
            assert_eq!(found, full.len() as u64 - 4);
        }
        other => panic!("unexpected {other:?}"),
    }
    let r = open_dataset(DatasetFormat::Msra, root).unwrap();
    assert!(matches!(r.frame(1), Err(ReadError::BinSize { .. })));
    r.frame(0).unwrap();

    fs::write(&path, &full[..10]).unwrap();
    assert!(matches!(
        read_msra_bin(&path),
        Err(ReadError::BinHeaderTruncated { found: 10, .. })
    ));
    for header in [
        [640, 480, 0, 0, 10, 10],  // not the MSRA size
        [320, 240, 30, 0, 10, 10], // left > right
        [320, 240, 0, 0, 321, 10], // beyond the image
        [320, 240, 0, -1, 10, 10], // negative
    ] {
        fs::write(&path, bin_bytes(header, &[])).unwrap();
        assert!(
            matches!(read_msra_bin(&path), Err(ReadError::BinHeader { .. })),
            "{header:?}"
        );
    }
    fs::write(&path, bin_bytes([320, 240, 0, 0, 1, 1], &[70000.0])).unwrap();
    assert!(matches!(
        read_msra_bin(&path),
        Err(ReadError::DepthRange { index: 0, .. })
    ));
    // An empty patch is an empty frame.
    fs::write(&path, bin_bytes([320, 240, 5, 5, 5, 5], &[])).unwrap();
    assert!(read_msra_bin(&path).unwrap().pixels.iter().all(|&p| p == 0));

    // joint.txt says 2 frames, the folder holds 1 bin.
    fs::remove_file(&path).unwrap();
    match open_dataset(DatasetFormat::Msra, root) {
        Err(ReadError::FrameCount {
            label_frames: 2,
            found: 1,
            ..
        }) => {}
        Err(e) => panic!("unexpected {e:?}"),
        Ok(_) => panic!("a count mismatch was accepted"),
    }
    // Two bins again, but numbered with a gap: frame 1 is missing.
    fs::write(root.join("000007_depth.bin"), &full).unwrap();
    let r = open_dataset(DatasetFormat::Msra, root).unwrap();
    assert!(matches!(
        r.frame(1),
        Err(ReadError::MissingImage { index: 1, .. })
    ));
}

// ---------------------------------------------------------------- the real NYU frame

#[test]
fn the_real_nyu_test_frame_1_matches_its_label() {
    let root = kinehand_data::require_data("nyu");
    let r = open_dataset(DatasetFormat::Nyu, &root)
        .unwrap_or_else(|e| panic!("{e} (set KINEHAND_DATA to the shared data folder)"));
    assert_eq!(r.len(), 8252);
    let s = r.frame(0).unwrap();
    assert_eq!(s.name, "test/depth_1_0000001.png");
    assert_eq!((s.frame.width(), s.frame.height()), (640, 480));
    assert_eq!(s.frame.pixels.len(), 640 * 480);
    assert_eq!(s.points.len(), 14);

    // Label line 1, point 13 (Palm), as stored: u, v, d.
    let text = fs::read_to_string(root.join("test_labels_uvd.txt")).unwrap();
    let line: Vec<f64> = text
        .lines()
        .next()
        .unwrap()
        .split_whitespace()
        .map(|t| t.parse().unwrap())
        .collect();
    let (u, v, d) = (line[39], line[40], line[41]);
    let at = s
        .frame
        .depth_mm(u.round() as usize, v.round() as usize)
        .expect("a measurement at the palm centre");
    // The surface lies in front of the palm centre: 754 mm against 778.3 mm.
    assert!((at - d).abs() < 50.0, "depth {at} mm, label {d} mm");
    assert!(at < d);
    // The reader's point is the same label in kinehand's frame (y down).
    let palm = Intrinsics::NYU.uvd_to_xyz(u, v, d);
    assert!((s.points[13] - palm).norm() < 1e-9);

    // Background: exactly 2001 mm, the corners and most of the frame; no zeros.
    let w = s.frame.width();
    for (cu, cv) in [(0, 0), (639, 0), (0, 479), (639, 479)] {
        assert_eq!(s.frame.pixels[cv * w + cu], 2001);
    }
    let background = s.frame.pixels.iter().filter(|&&p| p == 2001).count();
    assert!(background > s.frame.pixels.len() / 2, "{background}");
    assert!(s.frame.pixels.iter().all(|&p| p > 0 && p <= 2001));
    let nearest = *s.frame.pixels.iter().min().unwrap();
    assert!((700..760).contains(&nearest), "nearest {nearest} mm");

    // Only frame 1 ships: frame 2 is a clear error.
    assert!(matches!(
        r.frame(1),
        Err(ReadError::MissingImage { index: 1, .. })
    ));
}
