//! `kinehand lock-in`: measures per-user shape lock-in (docs/DESIGN.md §5, "Shape lock-in")
//! through the real service on synthetic motion of subjects no model was trained on. Per
//! subject, the same pre-rendered loop is sent at the camera rate to three fresh services:
//! without lock-in, with the shape locked and frames re-posed by FKINE, and re-posed by IK.
//! Reported per run, over the results with a pose after the first `--lock-after` of them
//! (the frames a lock needs; the same frames in every run):
//! - the mean joint error against the frame's ground truth;
//! - the bone-length wobble: the standard deviation over frames of each of the 20 bone lengths
//!   (wrist to each base, then along each digit) measured on the published joints, averaged
//!   over the bones (the subject's true bones do not change: 0 mm).

use crate::args::{check_rate, check_seconds, SynthLoopArgs};
use crate::commands::smoothing::{dist, joints_error, phase, Sample};
use crate::live::{resolve_model, stop_on_signals, FrameLoop, ServiceArgs, ServiceProcess};
use anyhow::{ensure, Result};
use clap::Args;
use kinehand_client::prelude::*;
use kinehand_client::proto::WireJoints;
use kinehand_service::shape_lock::LockRefine;
use std::path::PathBuf;

#[derive(Args)]
pub struct LockInArgs {
    /// Subjects of the seed (`--seed`), each its own loop: 0, 1, … .
    #[arg(long, default_value_t = 3)]
    pub subjects: u32,
    /// Seconds per run (three runs per subject).
    #[arg(long, default_value_t = 12.0)]
    pub seconds: f64,
    /// Camera frames per second.
    #[arg(long, default_value_t = 90.0)]
    pub rate: f64,
    /// Confident frames before the shape is locked.
    #[arg(long, default_value_t = 30)]
    pub lock_after: usize,
    /// Least confidence of a frame that counts toward the lock.
    #[arg(long, default_value_t = 0.5)]
    pub confidence: f32,
    /// The exported model (relative paths also resolve against the workspace root).
    #[arg(long, default_value = "models/default")]
    pub model: PathBuf,
    #[command(flatten)]
    pub synth: SynthLoopArgs,
    #[command(flatten)]
    pub service: ServiceArgs,
}

/// The 20 bones measured: (from, to) joint indices, DESIGN.md §1 order.
fn bones() -> [(usize, usize); 20] {
    let mut b = [(0, 0); 20];
    for f in 0..5 {
        let chain = [1 + f, 6 + 3 * f, 7 + 3 * f, 8 + 3 * f];
        b[4 * f] = (0, chain[0]);
        for k in 0..3 {
            b[4 * f + 1 + k] = (chain[k], chain[k + 1]);
        }
    }
    b
}

/// The mean over the 20 bones of the standard deviation of its length across `frames`, mm.
fn bone_wobble<'a>(frames: impl Iterator<Item = &'a WireJoints> + Clone) -> f64 {
    let n = frames.clone().count() as f64;
    let bones = bones();
    bones
        .iter()
        .map(|&(a, b)| {
            let lengths = frames.clone().map(|j| dist(&j[a], &j[b]));
            let mean = lengths.clone().sum::<f64>() / n;
            (lengths.map(|l| (l - mean).powi(2)).sum::<f64>() / n).sqrt()
        })
        .sum::<f64>()
        / bones.len() as f64
}

/// Error and bone wobble of one run, over its results after the first `skip`.
#[derive(Clone, Copy, Default)]
struct RunStats {
    error_mm: f64,
    wobble_mm: f64,
    truth_wobble_mm: f64,
    results: usize,
}

fn stats(samples: &[Sample], skip: usize) -> RunStats {
    let kept = &samples[skip.min(samples.len())..];
    let n = kept.len().max(1) as f64;
    RunStats {
        error_mm: kept
            .iter()
            .map(|s| joints_error(&s.estimate, &s.truth))
            .sum::<f64>()
            / n,
        wobble_mm: bone_wobble(kept.iter().map(|s| &s.estimate)),
        truth_wobble_mm: bone_wobble(kept.iter().map(|s| &s.truth)),
        results: kept.len(),
    }
}

const MODES: [(&str, Option<LockRefine>); 3] = [
    ("off", None),
    ("fkine", Some(LockRefine::Fkine)),
    ("ik", Some(LockRefine::Ik)),
];

pub fn run(args: LockInArgs) -> Result<()> {
    check_seconds("--seconds", args.seconds)?;
    check_rate(args.rate)?;
    ensure!(args.rate > 0.0, "--rate must be above 0 (a camera's rate)");
    ensure!(args.subjects > 0, "--subjects must be at least 1");
    ensure!(
        (1..=kinehand_service::shape_lock::MAX_LOCK_FRAMES).contains(&args.lock_after),
        "--lock-after must be 1 to {}",
        kinehand_service::shape_lock::MAX_LOCK_FRAMES
    );
    let model = resolve_model(&args.model)?;
    let stop = stop_on_signals()?;
    println!(
        "lock-in: {} subjects of seed {}, {} s per run at {} frames/s, locked after {} frames of confidence ≥ {}; error and bone wobble over the results after the first {}",
        args.subjects, args.synth.seed, args.seconds, args.rate, args.lock_after, args.confidence, args.lock_after
    );
    let mut totals = [RunStats::default(); 3];
    for subject in 0..args.subjects {
        let synth = SynthLoopArgs {
            subject,
            ..args.synth.clone()
        };
        let frames = FrameLoop::synth(&synth)?;
        println!("subject {subject}: {}", frames.description);
        let mut line = Vec::new();
        for (k, (name, refine)) in MODES.iter().enumerate() {
            let mut service_args = ServiceArgs {
                tuning: args.service.tuning.clone(),
                service_config: args.service.service_config.clone(),
                service_bin: args.service.service_bin.clone(),
            };
            service_args.tuning.lock_shape_after = Some(refine.map_or(0, |_| args.lock_after));
            service_args.tuning.lock_shape_confidence = Some(args.confidence);
            service_args.tuning.lock_shape_refine = *refine;
            let prefix = unique_prefix("lock-in");
            let service = ServiceProcess::start(&model, &prefix, &service_args)?;
            let consumer = Consumer::new(&prefix, 0)?;
            let samples = phase(&frames, &consumer, &prefix, args.seconds, args.rate, &stop)?;
            service.stop()?;
            ensure!(
                samples.len() > args.lock_after + 20,
                "subject {subject}, {name}: only {} results with a pose",
                samples.len()
            );
            let s = stats(&samples, args.lock_after);
            line.push(format!(
                "{name} error {:.2} mm, bone wobble {:.2} mm",
                s.error_mm, s.wobble_mm
            ));
            let t = &mut totals[k];
            t.error_mm += s.error_mm / f64::from(args.subjects);
            t.wobble_mm += s.wobble_mm / f64::from(args.subjects);
            t.truth_wobble_mm = t.truth_wobble_mm.max(s.truth_wobble_mm);
            t.results += s.results;
        }
        println!("subject {subject}: {}", line.join("; "));
    }
    println!(
        "ground truth bone wobble at most {:.3} mm (one subject per run: its bones do not change)",
        totals.iter().map(|t| t.truth_wobble_mm).fold(0.0, f64::max)
    );
    let [off, fkine, ik] = totals;
    println!(
        "lock-in: error off {:.2} mm, fkine {:.2} mm, ik {:.2} mm; bone wobble off {:.2} mm, fkine {:.2} mm, ik {:.2} mm ({} subjects, {} results)",
        off.error_mm,
        fkine.error_mm,
        ik.error_mm,
        off.wobble_mm,
        fkine.wobble_mm,
        ik.wobble_mm,
        args.subjects,
        off.results + fkine.results + ik.results
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_twenty_bones_chain_every_joint_once_from_the_wrist() {
        let b = bones();
        let mut ends: Vec<usize> = b.iter().map(|&(_, to)| to).collect();
        ends.sort_unstable();
        assert_eq!(ends, (1..21).collect::<Vec<_>>());
        assert_eq!(b[0], (0, 1), "W → TMCP");
        assert_eq!(b[3], (7, 8), "TDIP → TTIP");
        assert_eq!(b[4 * 4 + 3], (19, 20), "PDIP → PTIP");
    }

    #[test]
    fn wobble_is_the_sd_of_bone_lengths() {
        let mut a = [[0.0f32; 3]; NUM_JOINTS];
        let mut b = a;
        for j in 1..NUM_JOINTS {
            a[j] = [j as f32 * 10.0, 0.0, 0.0];
            b[j] = [j as f32 * 10.0, 0.0, 0.0];
        }
        assert_eq!(bone_wobble([a, a].iter()), 0.0);
        // W → TMCP 10 mm in one frame, 14 mm in the other: sd 2 mm; the others unchanged
        // except TMCP → TPIP, which shortens by the same 4 mm.
        b[1] = [14.0, 0.0, 0.0];
        let w = bone_wobble([a, b].iter());
        assert!((w - 2.0 * 2.0 / 20.0).abs() < 1e-9, "{w}");
    }
}
