//! # kinehand-datagen: training data from the synthesizer
//!
//! A [`SampleMaker`] renders a synthetic frame (`kinehand-synth`), finds its centre from the
//! labels and pre-processes it as the service does (`kinehand-data`'s `SampleBuilder`):
//! one training sample, byte for byte what `kinehand data synth` stores in its shards.
//! [`stream`] writes such frames, pooled as the service pools a crop, to any writer: the
//! trainer's fresh data (`kinehand data stream`, `training/kinehand_training/stream.py`).
//!
//! The crate has no libtorch: its binary `kinehand-datagen stream ...` runs where only the
//! renderer is needed (a GPU machine whose Python has another torch, `scripts/train_device.sh`).

/// The command-line enums of the data tools (camera, population, prior).
pub mod args;
/// Pooled training frames as a byte stream.
pub mod stream;

use anyhow::{Context, Result};
use kinehand_data::shards::{SampleBuilder, ShardSample};
use kinehand_depth::preprocess::CubeConfig;
use kinehand_depth::Intrinsics;
use kinehand_hand::params::HandParams;
use kinehand_synth::{ArmPose, SynthConfig, SynthFrame, Synthesizer};

/// Subject ids in synthetic shards are `seed · SUBJECTS_PER_SEED + k`: unique across seeds, so
/// seen/unseen splits can be decided from the ids alone.
pub const SUBJECTS_PER_SEED: u32 = 1000;

/// One thread's synthesizer, localizer and pre-processor: synthetic frames made into
/// training samples exactly as `data synth` stores them.
pub struct SampleMaker {
    /// The synthesizer (its sampler draws the hands of `sample`'s callers).
    pub synth: Synthesizer,
    frame: SynthFrame,
    builder: SampleBuilder,
}

impl SampleMaker {
    pub fn new(
        config: &SynthConfig,
        intrinsics: Intrinsics,
        cube: CubeConfig,
    ) -> Result<SampleMaker> {
        Ok(SampleMaker {
            synth: Synthesizer::new(config.clone())?,
            frame: SynthFrame::empty(intrinsics),
            builder: SampleBuilder::new(cube),
        })
    }

    /// Frame `index` of `subject`: sampled, or the given hand (`given`, camera frame) with a
    /// straight forearm.
    pub fn sample(
        &mut self,
        subject: u32,
        subject_id: i32,
        frame_seed: u64,
        index: u64,
        reference: f64,
        given: Option<(&HandParams, ArmPose)>,
    ) -> Result<ShardSample> {
        // Deferred frames: with a background only the pixels the sample reads are computed
        // (the same values as a whole frame's, so the same samples).
        match given {
            Some((p, arm)) => {
                self.synth
                    .render_deferred(p, &arm, subject, frame_seed, index, &mut self.frame)?
            }
            None => self
                .synth
                .synth_frame_deferred(subject, frame_seed, index, &mut self.frame)?,
        }
        let (synth, f) = (&mut self.synth, &mut self.frame);
        self.builder
            .build_lazy(
                &mut f.frame,
                |frame, cols, rows| {
                    let rect = kinehand_synth::PixelRect {
                        u0: cols.start,
                        u1: cols.end,
                        v0: rows.start,
                        v1: rows.end,
                    };
                    synth.complete(frame, rect)
                },
                &f.joints,
                &f.joints,
                subject_id,
                Some(&f.params),
                reference,
            )
            .with_context(|| format!("subject {subject}, frame seed {frame_seed}, frame {index}"))
    }
}
