//! The shard format: 2.5 shards written and read back exactly, checked with numpy too.

use kinehand_data::shards::{
    read_shard, shard_indices, shard_path, ShardError, ShardSample, ShardSummary, ShardWriter,
    ARRAYS, IMAGE_SIZE, PARAMS,
};
use std::path::{Path, PathBuf};
use std::process::Command;

fn sample(k: usize) -> ShardSample {
    let f = k as f32;
    ShardSample {
        image: (0..IMAGE_SIZE * IMAGE_SIZE)
            .map(|i| ((i * 31 + k * 7) % 2001) as f32 / 1000.0 - 1.0)
            .collect(),
        joints_cube: std::array::from_fn(|j| [f + j as f32 * 0.5, -f * 0.25, 1e-3 * j as f32]),
        com: [f * 1.5, -20.0 + f, 600.0 + f],
        r_cam: std::array::from_fn(|r| std::array::from_fn(|c| (r * 3 + c) as f32 * 0.1 + f)),
        subject: (k % 3) as i32 - 1,
        t: [f, f * 2.0, -f],
        alpha_z: f * 0.01 - 3.0,
        scale: 1.0 + f * 1e-3,
        params: (k % 4 != 1).then(|| std::array::from_fn(|p| p as f32 * 0.01 + f)),
    }
}

fn python() -> PathBuf {
    match std::env::var_os("KINEHAND_PYTHON") {
        Some(p) => p.into(),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python"),
    }
}

#[test]
fn two_and_a_half_shards_read_back_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("train");
    let k = 4;
    let mut w = ShardWriter::create(&out, k).unwrap();
    let samples: Vec<ShardSample> = (0..10).map(sample).collect();
    for (i, s) in samples.iter().enumerate() {
        w.push(s.clone()).unwrap();
        assert_eq!(w.shards_written(), (i + 1) / k);
    }
    let summary = w.finish().unwrap();
    assert_eq!(
        summary,
        ShardSummary {
            shards: 3,
            samples: 10,
            shard_size: 4
        }
    );
    assert_eq!(shard_indices(&out).unwrap(), vec![0, 1, 2]);
    let mut back = Vec::new();
    for i in 0..3 {
        let shard = read_shard(&out, i).unwrap();
        assert_eq!(shard.len(), if i < 2 { 4 } else { 2 });
        back.extend(shard);
    }
    assert_eq!(back, samples);
    // Bit-exact, and the unknown params row is NaN on disk.
    assert!(back
        .iter()
        .flat_map(|s| s.image.iter())
        .zip(samples.iter().flat_map(|s| s.image.iter()))
        .all(|(a, b)| a.to_bits() == b.to_bits()));
    assert!(back[1].params.is_none() && back[5].params.is_none());
    let readme = std::fs::read_to_string(out.join("README.txt")).unwrap();
    assert!(readme.contains("samples: 10"), "{readme}");
    assert!(readme.contains("has_params"), "{readme}");
    // No partial files left behind.
    for e in std::fs::read_dir(&out).unwrap() {
        let name = e.unwrap().file_name();
        assert!(!name.to_string_lossy().ends_with(".partial"), "{name:?}");
    }
    assert!(matches!(read_shard(&out, 3), Err(ShardError::Io { .. })));
}

#[test]
fn numpy_loads_every_array_with_the_documented_shape_and_dtype() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = ShardWriter::create(dir.path(), 3).unwrap();
    for k in 0..5 {
        w.push(sample(k)).unwrap();
    }
    w.finish().unwrap();
    let py = python();
    assert!(
        py.exists(),
        "no python at {} (set KINEHAND_PYTHON or source scripts/env.sh)",
        py.display()
    );
    for (shard, n) in [(0usize, 3usize), (1, 2)] {
        let expected = [
            ("images", format!("({n}, 176, 176) float32")),
            ("joints_cube", format!("({n}, 21, 3) float32")),
            ("com", format!("({n}, 3) float32")),
            ("r_cam", format!("({n}, 3, 3) float32")),
            ("subject", format!("({n},) int32")),
            ("t", format!("({n}, 3) float32")),
            ("alpha_z", format!("({n},) float32")),
            ("scale", format!("({n},) float32")),
            ("params", format!("({n}, 61) float32")),
            ("has_params", format!("({n},) uint8")),
        ];
        assert_eq!(expected.len(), ARRAYS.len());
        let paths: Vec<PathBuf> = expected
            .iter()
            .map(|(array, _)| shard_path(dir.path(), shard, array))
            .collect();
        let out = Command::new(&py)
            .arg("-c")
            .arg(
                "import sys, numpy as np\n\
                 for p in sys.argv[1:]:\n    a = np.load(p); print(a.shape, a.dtype)",
            )
            .args(&paths)
            .output()
            .unwrap_or_else(|e| panic!("cannot run {}: {e}", py.display()));
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = String::from_utf8_lossy(&out.stdout);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), expected.len(), "{text}");
        for ((array, want), got) in expected.iter().zip(lines) {
            assert_eq!(got.trim(), want, "shard {shard} {array}");
        }
    }
    // Values too: numpy sees the same numbers, NaN rows where params are unknown.
    let script = "import sys, numpy as np
d = sys.argv[1]
p = np.load(d + '/shard_00000_params.npy'); h = np.load(d + '/shard_00000_has_params.npy')
j = np.load(d + '/shard_00000_joints_cube.npy'); r = np.load(d + '/shard_00000_r_cam.npy')
print(h.tolist(), bool(np.isnan(p[1]).all()), float(p[2, 60]), float(j[2, 20, 0]), float(r[1, 2, 1]))";
    let out = Command::new(&py)
        .arg("-c")
        .arg(script)
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let words: Vec<&str> = text.split_whitespace().collect();
    assert_eq!(words[..4].join(" "), "[1, 0, 1] True", "{text}");
    // Python prints the f32 values widened to f64, shortest round-trip form: compare exactly.
    let got: Vec<f64> = words[4..].iter().map(|w| w.parse().unwrap()).collect();
    let s2 = sample(2);
    let want = [
        f64::from(s2.params.unwrap()[PARAMS - 1]),
        f64::from(s2.joints_cube[20][0]),
        f64::from(sample(1).r_cam[2][1]),
    ];
    assert_eq!(got, want, "{text}");
}

#[test]
fn the_writer_refuses_bad_input_and_used_folders() {
    let dir = tempfile::tempdir().unwrap();
    assert!(matches!(
        ShardWriter::create(dir.path(), 0),
        Err(ShardError::ZeroShardSize)
    ));
    let mut w = ShardWriter::create(dir.path(), 2).unwrap();
    let mut bad = sample(0);
    bad.image.pop();
    assert!(matches!(
        w.push(bad),
        Err(ShardError::ImageLength {
            expected: 30976,
            found: 30975
        })
    ));
    w.push(sample(0)).unwrap();
    w.push(sample(1)).unwrap();
    assert_eq!(w.finish().unwrap().shards, 1);
    assert!(matches!(
        ShardWriter::create(dir.path(), 2),
        Err(ShardError::NotEmpty { .. })
    ));
    // A wrong dtype or shape on disk is reported with the path.
    std::fs::copy(
        shard_path(dir.path(), 0, "has_params"),
        shard_path(dir.path(), 0, "subject"),
    )
    .unwrap();
    assert!(matches!(
        read_shard(dir.path(), 0),
        Err(ShardError::Dtype { .. })
    ));
    std::fs::copy(
        shard_path(dir.path(), 0, "alpha_z"),
        shard_path(dir.path(), 0, "com"),
    )
    .unwrap();
    match read_shard(dir.path(), 0) {
        Err(ShardError::Shape {
            expected, found, ..
        }) => {
            assert_eq!(expected, vec![2, 3]);
            assert_eq!(found, vec![2]);
        }
        other => panic!("unexpected {other:?}"),
    }
}

#[test]
fn an_empty_writer_writes_no_shard() {
    let dir = tempfile::tempdir().unwrap();
    let w = ShardWriter::create(dir.path(), 8).unwrap();
    let s = w.finish().unwrap();
    assert_eq!((s.shards, s.samples), (0, 0));
    assert!(shard_indices(dir.path()).unwrap().is_empty());
}
