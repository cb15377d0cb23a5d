//! `kinehand data labels`: label files in a dataset's convention made from hands whose shape
//! is known — synthetic subjects, or the per-frame Λ of a `kinehand fit --out` report — to test
//! the fit on labels of that convention (e.g. ICVL's MCP, PIP and TIP only) against the truth.
//!
//! Output: one line per frame, the dataset's joints as `u v d` in its camera (no image names),
//! with optional Gaussian noise on every 3D point first. With `--truth FILE`, the true shapes
//! per subject (JSON) are written too.

use anyhow::{bail, ensure, Context, Result};
use clap::{Args, ValueEnum};
use kinehand_data::readers::intrinsics_of;
use kinehand_hand::fkine::{HandModel, Joints};
use kinehand_hand::joint_map::DatasetFormat;
use kinehand_hand::joints::Joint;
use kinehand_hand::params::{HandParams, N_PARAMS};
use kinehand_synth::{FrameSampler, Population, SamplerConfig, SynthRng};
use nalgebra::Vector3;
use rand_distr::{Distribution, Normal};
use serde::Serialize;
use std::fmt::Write as _;
use std::path::PathBuf;

#[derive(Clone, Copy, PartialEq, ValueEnum)]
pub enum Convention {
    /// ICVL: Palm, then Thumb, Index, Middle, Ring, Pinky, each Root, Mid, Tip (16 joints;
    /// fingers at MCP, PIP, TIP, the thumb at its MCP, IP, tip).
    Icvl,
}

#[derive(Args)]
pub struct LabelsArgs {
    #[arg(long, value_enum, default_value = "icvl")]
    convention: Convention,
    /// Synthetic hands: subjects of this seed (as `data synth --seed`).
    #[arg(long, conflicts_with = "from_fit")]
    seed: Option<u64>,
    /// With --seed: how many subjects.
    #[arg(long, default_value_t = 3)]
    subjects: u32,
    /// With --seed: frames per subject.
    #[arg(long, default_value_t = 200)]
    frames_per_subject: u64,
    /// With --seed: the frame seed (poses and views).
    #[arg(long, default_value_t = 0)]
    frame_seed: u64,
    /// With --seed: whose hands (adults or children-to-adults).
    #[arg(long, value_enum, default_value = "adults")]
    population: crate::args::PopulationArg,
    /// The per-frame Λ of a `kinehand fit --out` report (e.g. the NYU fit: real poses and
    /// shapes), one subject per subject range of that fit.
    #[arg(long)]
    from_fit: Option<PathBuf>,
    /// Standard deviation of Gaussian noise on every 3D point, mm (annotation noise).
    #[arg(long, default_value_t = 0.0)]
    noise_mm: f64,
    /// Seed of the noise.
    #[arg(long, default_value_t = 0)]
    noise_seed: u64,
    /// The label file to write.
    #[arg(long)]
    out: PathBuf,
    /// Also write the true shape of every subject and the subject ranges (JSON).
    #[arg(long)]
    truth: Option<PathBuf>,
}

#[derive(Serialize)]
struct Truth {
    convention: &'static str,
    frames: usize,
    /// Half-open frame ranges, one per subject (`kinehand fit --subjects`).
    subjects: Vec<(usize, usize)>,
    /// Λ[6..36] of each subject.
    shapes: Vec<Vec<f64>>,
    noise_mm: f64,
}

pub fn run(args: LabelsArgs) -> Result<()> {
    ensure!(
        args.noise_mm.is_finite() && args.noise_mm >= 0.0,
        "--noise-mm must be 0 or more"
    );
    let model = HandModel::default();
    // Per subject, Λ of its frames.
    let subjects: Vec<Vec<HandParams>> = match (args.seed, &args.from_fit) {
        (Some(seed), None) => {
            ensure!(
                args.subjects >= 1 && args.frames_per_subject >= 1,
                "--subjects and --frames-per-subject must be at least 1"
            );
            let mut config = SamplerConfig::new(intrinsics_of(DatasetFormat::Icvl));
            config.population = Population::from(args.population);
            // ICVL's sensor is close: keep the hands within its 320×240 view.
            config.distance_mm = (300.0, 600.0);
            let sampler = FrameSampler::new(config)?;
            (0..args.subjects)
                .map(|k| {
                    (0..args.frames_per_subject)
                        .map(|i| sampler.sample(seed, k, args.frame_seed, i).params)
                        .collect()
                })
                .collect()
        }
        (None, Some(path)) => fit_params(path)?,
        _ => bail!("give --seed (synthetic hands) or --from-fit (a fit report)"),
    };
    let k = intrinsics_of(DatasetFormat::Icvl);
    let mut rng = SynthRng::seed_from_u64(args.noise_seed);
    let noise = Normal::new(0.0, args.noise_mm.max(1e-12)).expect("a valid deviation");
    let mut text = String::new();
    let mut ranges = Vec::new();
    let mut frames = 0;
    for params in &subjects {
        let start = frames;
        for p in params {
            let j = model.fkine(p);
            let mut line = String::new();
            for point in icvl_points(&j) {
                let mut q = point;
                if args.noise_mm > 0.0 {
                    for c in 0..3 {
                        q[c] += noise.sample(&mut rng);
                    }
                }
                let uvd = k.xyz_to_uvd(&q);
                let _ = write!(line, "{:.4} {:.4} {:.4} ", uvd.x, uvd.y, uvd.z);
            }
            text.push_str(line.trim_end());
            text.push('\n');
            frames += 1;
        }
        ranges.push((start, frames));
    }
    std::fs::write(&args.out, text)
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    if let Some(path) = &args.truth {
        let truth = Truth {
            convention: "icvl",
            frames,
            subjects: ranges.clone(),
            shapes: subjects.iter().map(|ps| ps[0].shape().0.to_vec()).collect(),
            noise_mm: args.noise_mm,
        };
        std::fs::write(path, serde_json::to_string_pretty(&truth)? + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    let spans: Vec<String> = ranges.iter().map(|(a, b)| format!("{a}..{b}")).collect();
    println!(
        "wrote {} ({frames} frames of {} subject(s) in ICVL's convention, noise {} mm; subjects {})",
        args.out.display(),
        subjects.len(),
        args.noise_mm,
        spans.join(",")
    );
    Ok(())
}

/// ICVL's 16 points of a hand: the palm (the centre of the wrist and the four finger MCPs),
/// then per digit its root, middle and tip joint.
fn icvl_points(j: &Joints) -> [Vector3<f64>; 16] {
    use Joint::*;
    let palm =
        (j[W.index()] + j[IMCP.index()] + j[MMCP.index()] + j[RMCP.index()] + j[PMCP.index()])
            / 5.0;
    let order = [
        TPIP, TDIP, TTIP, IMCP, IPIP, ITIP, MMCP, MPIP, MTIP, RMCP, RPIP, RTIP, PMCP, PPIP, PTIP,
    ];
    let mut out = [palm; 16];
    for (o, joint) in out[1..].iter_mut().zip(order) {
        *o = j[joint.index()];
    }
    out
}

/// Λ per frame from a `kinehand fit --out` report, grouped by its subject ranges.
pub fn fit_params(path: &PathBuf) -> Result<Vec<Vec<HandParams>>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    let params: Vec<HandParams> = v["params"]
        .as_array()
        .context("the report has no \"params\"")?
        .iter()
        .map(|row| -> Result<HandParams> {
            let row = row.as_array().context("a params row is not an array")?;
            ensure!(
                row.len() == N_PARAMS,
                "a params row has {} values",
                row.len()
            );
            let mut p = HandParams::default();
            for (d, x) in p.0.iter_mut().zip(row) {
                *d = x.as_f64().context("a params value is not a number")?;
            }
            Ok(p)
        })
        .collect::<Result<_>>()?;
    // `params` holds the subjects' frames one after the other; a subject's start and end are
    // frame numbers of the labels file (a fit of 2440..8252 has 5812 rows from row 0).
    let mut out = Vec::new();
    let mut row = 0;
    for s in v["subjects"]
        .as_array()
        .context("the report has no \"subjects\"")?
    {
        let (a, b) = (
            s["start"].as_u64().context("subject start")? as usize,
            s["end"].as_u64().context("subject end")? as usize,
        );
        ensure!(
            a < b && row + (b - a) <= params.len(),
            "subject range {a}..{b} out of the report's {} frames",
            params.len()
        );
        out.push(params[row..row + (b - a)].to_vec());
        row += b - a;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fit_of_later_frames_gives_each_subject_its_own_rows() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("fit.json");
        // Three rows: frames 2440..2442 (subject 0) and 5000..5001 (subject 1).
        let rows: Vec<Vec<f64>> = (0..3).map(|i| vec![i as f64; N_PARAMS]).collect();
        let report = serde_json::json!({
            "subjects": [{"start": 2440, "end": 2442}, {"start": 5000, "end": 5001}],
            "params": rows,
        });
        std::fs::write(&path, report.to_string()).unwrap();
        let got = fit_params(&path).unwrap();
        let firsts: Vec<Vec<f64>> = got
            .iter()
            .map(|s| s.iter().map(|p| p.0[0]).collect())
            .collect();
        assert_eq!(firsts, [vec![0.0, 1.0], vec![2.0]]);
        // One subject more than the rows hold.
        let report = serde_json::json!({
            "subjects": [{"start": 0, "end": 2}, {"start": 2, "end": 4}],
            "params": rows,
        });
        std::fs::write(&path, report.to_string()).unwrap();
        let e = fit_params(&path).unwrap_err().to_string();
        assert!(e.contains("2..4 out of the report's 3 frames"), "{e}");
    }
}
