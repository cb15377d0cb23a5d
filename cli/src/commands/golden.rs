//! `kinehand golden`: the golden FKINE vectors that pin the model. The Rust and the Python
//! test suites both read the file; a change in them means the parameter layout or the DH
//! tables changed, which is a model migration, not a file to regenerate casually.

use anyhow::{Context, Result};
use clap::Args;
use kinehand_hand::dh;
use kinehand_hand::fkine::HandModel;
use kinehand_hand::limits::JointLimits;
use kinehand_hand::params::{HandParams, HandPose, LAYOUT_VERSION};
use kinehand_hand::sample::random_params;
use rand::SeedableRng;
use serde::Serialize;
use std::path::PathBuf;

#[derive(Args)]
pub struct GoldenArgs {
    /// Output JSON file.
    #[arg(long, default_value = "hand/tests/golden/fkine.json")]
    out: PathBuf,
    /// Number of random hands (the rest pose and two hands outside the limits are added).
    #[arg(long, default_value_t = 32)]
    count: usize,
    #[arg(long, default_value_t = 2017)]
    seed: u64,
}

#[derive(Serialize)]
pub struct GoldenFile {
    pub layout_version: u32,
    pub thumb_rest_direction_rad: f64,
    pub thumb_pronation_rad: f64,
    pub seed: u64,
    /// Λ per case (61 values).
    pub params: Vec<Vec<f64>>,
    /// 21 joints per case, (x, y, z) each, mm.
    pub joints: Vec<Vec<[f64; 3]>>,
}

pub fn run(args: GoldenArgs) -> Result<()> {
    let model = HandModel::default();
    let limits = JointLimits::default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(args.seed);
    let mut cases: Vec<HandParams> = vec![HandParams::from_parts(
        &kinehand_hand::params::HandShape::typical_adult(),
        &HandPose::default(),
    )];
    for _ in 0..args.count {
        cases.push(random_params(&mut rng, &limits, 0.0));
    }
    // Two hands far outside the limits: FKINE must agree there too.
    for k in 0..2 {
        let mut p = random_params(&mut rng, &limits, 0.0);
        for a in p.angles_mut() {
            *a *= 2.5 + k as f64;
        }
        cases.push(p);
    }
    let file = GoldenFile {
        layout_version: LAYOUT_VERSION,
        thumb_rest_direction_rad: dh::THUMB_REST_DIRECTION_RAD,
        thumb_pronation_rad: dh::THUMB_PRONATION_RAD,
        seed: args.seed,
        params: cases.iter().map(|p| p.0.to_vec()).collect(),
        joints: cases
            .iter()
            .map(|p| model.fkine(p).iter().map(|j| [j.x, j.y, j.z]).collect())
            .collect(),
    };
    if let Some(dir) = args.out.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let text = serde_json::to_string_pretty(&file)?;
    std::fs::write(&args.out, text + "\n")
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    println!("wrote {} cases to {}", cases.len(), args.out.display());
    Ok(())
}
