//! `kinehand data stream` (and `kinehand-datagen stream`): synthetic training frames on
//! standard output, for a trainer that takes fresh frames instead of stored shards
//! (`training/kinehand_training/stream.py`).
//!
//! Frame i of base seed B is a hand of its own: subject `i % 1000` of seed `B + i / 1000`
//! (id `B·1000 + i`), its pose and view drawn from `(that seed, frame seed, i)`, rendered and
//! pre-processed exactly as `data synth` renders a frame, then pooled by 2 and by 4 as the
//! service pools a crop (`kinehand_depth::window::pool_depth2`). Every frame is a pure function
//! of its index and the options, so a trainer that resumes at frame i asks for `--start i` and
//! gets the same frames again.
//!
//! The output, little-endian: a 32-byte header (`KHSTREAM`, then u32 format version, record
//! bytes, half side, quarter side, crop side or 0 without `--crops`, and 0), then one record
//! per frame in index order:
//!
//! | field | type |
//! |---|---|
//! | index | u64 |
//! | subject id | i32 |
//! | has Λ | u32 (1) |
//! | joints, cube frame mm | 21 × 3 f32 |
//! | Λ, camera frame | 61 f32 |
//! | the crop pooled by 2 | 88 × 88 f32 |
//! | the crop pooled by 4 | 44 × 44 f32 |
//! | the crop (`--crops`) | 176 × 176 f32 |
//!
//! The stream ends after `--count` frames, or when the reader closes the pipe (not an error).

use crate::args::SceneArgs;
use crate::SampleMaker;
use anyhow::{bail, Context, Result};
use clap::Args;
use kinehand_data::shards::ShardSample;
use kinehand_depth::preprocess::CubeConfig;
use kinehand_depth::window::{pool_depth2, HALF_PX, INPUT_LEN, INPUT_PX, QUARTER_PX};
use rayon::prelude::*;
use std::io::{ErrorKind, Write};

/// The header's first eight bytes.
pub const MAGIC: &[u8; 8] = b"KHSTREAM";
/// The record layout's version (bump it with any change of the table above).
pub const FORMAT_VERSION: u32 = 1;
/// Subjects per seed (ids seed·1000 + k, as `data synth` numbers them).
const PER_SEED: u64 = crate::SUBJECTS_PER_SEED as u64;

#[derive(Args)]
pub struct StreamArgs {
    /// Base seed: frame i is subject i % 1000 of seed base + i / 1000.
    #[arg(long)]
    base_seed: u64,
    /// Frame seed: poses, views and noise.
    #[arg(long, default_value_t = 0)]
    frame_seed: u64,
    /// The first frame's index.
    #[arg(long, default_value_t = 0)]
    start: u64,
    /// Frames to write (default: until the reader stops).
    #[arg(long)]
    count: Option<u64>,
    /// Add the 176×176 crop itself to every record.
    #[arg(long)]
    crops: bool,
    #[command(flatten)]
    scene: SceneArgs,
    /// Rendering threads (default: rayon's, one per core).
    #[arg(long)]
    threads: Option<usize>,
    /// Frames rendered together before they are written (in order).
    #[arg(long, default_value_t = 256)]
    chunk: u64,
}

/// Bytes of one record.
pub fn record_len(crops: bool) -> usize {
    8 + 4
        + 4
        + 4 * (63 + 61 + HALF_PX * HALF_PX + QUARTER_PX * QUARTER_PX)
        + if crops { 4 * INPUT_LEN } else { 0 }
}

pub fn run(args: StreamArgs) -> Result<()> {
    // ids base·1000 + i must stay within i32: frames below `end_of_ids`
    let first_id = args
        .base_seed
        .checked_mul(PER_SEED)
        .filter(|&id| id <= i32::MAX as u64)
        .with_context(|| format!("--base-seed {} gives ids beyond i32", args.base_seed))?;
    let end_of_ids = i32::MAX as u64 - first_id + 1;
    let last = match args.count {
        Some(c) if args.start.saturating_add(c) > end_of_ids => bail!(
            "frames {}..{} of base seed {} give subject ids beyond i32 (base·1000 + index)",
            args.start,
            args.start.saturating_add(c),
            args.base_seed
        ),
        Some(c) => args.start + c,
        None => end_of_ids,
    };
    let config = args.scene.config(args.base_seed)?;
    let intrinsics = config.sampler.intrinsics;
    let pool = match args.threads {
        Some(n) => rayon::ThreadPoolBuilder::new().num_threads(n).build()?,
        None => rayon::ThreadPoolBuilder::new().build()?,
    };
    let cube = CubeConfig::default();
    // The scale reference of `ShardSample`'s t, α, s, which the record does not carry.
    let reference = kinehand_hand::params::HandShape::typical_adult().total_bone_length();
    let out = std::io::stdout();
    let mut out = std::io::BufWriter::with_capacity(1 << 20, out.lock());
    let mut header = Vec::with_capacity(32);
    header.extend_from_slice(MAGIC);
    for v in [
        FORMAT_VERSION,
        record_len(args.crops) as u32,
        HALF_PX as u32,
        QUARTER_PX as u32,
        if args.crops { INPUT_PX as u32 } else { 0 },
        0,
    ] {
        header.extend_from_slice(&v.to_le_bytes());
    }
    if !write_or_closed(&mut out, &header)? {
        return Ok(());
    }
    let mut next = args.start;
    while next < last {
        let end = next.saturating_add(args.chunk.max(1)).min(last);
        let records = pool.install(|| {
            (next..end)
                .into_par_iter()
                .map_init(
                    || SampleMaker::new(&config, intrinsics, cube),
                    |w, i| {
                        let w = w.as_mut().map_err(|e| anyhow::anyhow!("{e}"))?;
                        let (seed, k) = (args.base_seed + i / PER_SEED, (i % PER_SEED) as u32);
                        let id = (args.base_seed * PER_SEED + i) as i32;
                        let hand = w.synth.sampler().sample(seed, k, args.frame_seed, i);
                        let s = w
                            .sample(
                                k,
                                id,
                                args.frame_seed,
                                i,
                                reference,
                                Some((&hand.params, hand.arm)),
                            )
                            .with_context(|| {
                                format!("frame {i} of base seed {}", args.base_seed)
                            })?;
                        Ok(record(i, &s, args.crops))
                    },
                )
                .collect::<Result<Vec<Vec<u8>>>>()
        })?;
        for r in records {
            if !write_or_closed(&mut out, &r)? {
                return Ok(());
            }
        }
        next = end;
    }
    match out.flush() {
        Err(e) if e.kind() == ErrorKind::BrokenPipe => Ok(()),
        r => Ok(r?),
    }
}

/// Writes `bytes`; false when the reader has closed the pipe.
fn write_or_closed(out: &mut impl Write, bytes: &[u8]) -> Result<bool> {
    match out.write_all(bytes) {
        Ok(()) => Ok(true),
        Err(e) if e.kind() == ErrorKind::BrokenPipe => Ok(false),
        Err(e) => Err(e).context("cannot write the stream"),
    }
}

/// One frame's record (the table in the module doc).
fn record(index: u64, s: &ShardSample, crops: bool) -> Vec<u8> {
    let mut half = vec![0f32; HALF_PX * HALF_PX];
    let mut quarter = vec![0f32; QUARTER_PX * QUARTER_PX];
    pool_depth2(&s.image, INPUT_PX, &mut half);
    pool_depth2(&half, HALF_PX, &mut quarter);
    let mut r = Vec::with_capacity(record_len(crops));
    r.extend_from_slice(&index.to_le_bytes());
    r.extend_from_slice(&s.subject.to_le_bytes());
    r.extend_from_slice(&1u32.to_le_bytes());
    let params = s.params.unwrap_or([f32::NAN; 61]);
    let floats = s
        .joints_cube
        .iter()
        .flatten()
        .chain(&params)
        .chain(&half)
        .chain(&quarter)
        .chain(if crops { &s.image[..] } else { &[][..] });
    for v in floats {
        r.extend_from_slice(&v.to_le_bytes());
    }
    debug_assert_eq!(r.len(), record_len(crops));
    r
}
