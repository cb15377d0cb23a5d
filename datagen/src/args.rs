use anyhow::{bail, Result};
use clap::{Args, ValueEnum};
use kinehand_data::readers::intrinsics_of;
use kinehand_hand::joint_map::DatasetFormat;
use kinehand_synth::{Population, PosePrior, SynthConfig};

/// The synthetic frames' scene, as `data synth` and `data stream` take it: the camera, the
/// background, whose hands, the views' tilt and the pose prior.
#[derive(Args, Clone)]
pub struct SceneArgs {
    /// The sensor to simulate (that dataset's camera).
    #[arg(long, value_enum, default_value = "hands17")]
    pub camera: Format,
    /// Add a wall and a body behind the hand.
    #[arg(long)]
    pub background: bool,
    /// Whose hands: adults (0.8–1.2 × a typical adult hand, 148–222 mm long; round 1's
    /// data), children-to-adults (0.6–1.15 ×, 111–213 mm) or all (0.6–1.2 ×, 111–222 mm).
    #[arg(long, value_enum, default_value = "adults")]
    pub population: PopulationArg,
    /// Largest tilt of the palm-front and back-front views out of the image plane, about
    /// each image axis, degrees: 35 keeps the palm or back facing the camera (round 1's
    /// sets; the default); up to 90 adds side-on hands and fingers pointing at the camera
    /// (80 is the default with --prior wide).
    #[arg(long)]
    pub max_tilt_deg: Option<f64>,
    /// Pose prior: gestures (eight gestures, round 1's data) or wide (those, everyday
    /// gestures and grasp types of the GRASP taxonomy, with side-on views: docs/TRAINING.md).
    #[arg(long, value_enum, default_value = "gestures")]
    pub prior: PriorArg,
}

impl SceneArgs {
    /// The views' tilt bound, degrees: the given one, else the prior's own.
    pub fn max_tilt_deg(&self) -> f64 {
        let prior: PosePrior = self.prior.into();
        self.max_tilt_deg.unwrap_or(prior.max_tilt_deg())
    }

    /// The synthesizer's configuration for dataset seed `seed`.
    pub fn config(&self, seed: u64) -> Result<SynthConfig> {
        let max_tilt_deg = self.max_tilt_deg();
        if !(0.0..=90.0).contains(&max_tilt_deg) {
            bail!("--max-tilt-deg {max_tilt_deg} must be within 0 to 90 degrees");
        }
        let mut config = SynthConfig::new(seed, intrinsics_of(self.camera.into()));
        if self.background {
            config = config.with_background();
        }
        config.sampler.population = self.population.into();
        config.sampler.prior = self.prior.into();
        config.sampler.max_tilt_rad = max_tilt_deg.to_radians();
        Ok(config)
    }
}

/// A dataset format on the command line.
#[derive(Clone, Copy, ValueEnum)]
pub enum Format {
    Nyu,
    Icvl,
    Msra,
    Hands17,
}

impl From<Format> for DatasetFormat {
    fn from(f: Format) -> Self {
        match f {
            Format::Nyu => DatasetFormat::Nyu,
            Format::Icvl => DatasetFormat::Icvl,
            Format::Msra => DatasetFormat::Msra,
            Format::Hands17 => DatasetFormat::Hands17,
        }
    }
}

/// `--population`.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PopulationArg {
    Adults,
    ChildrenToAdults,
    All,
}

impl From<PopulationArg> for Population {
    fn from(p: PopulationArg) -> Self {
        match p {
            PopulationArg::Adults => Population::Adults,
            PopulationArg::ChildrenToAdults => Population::ChildrenToAdults,
            PopulationArg::All => Population::All,
        }
    }
}

/// `--prior`: the synthetic hands' pose prior.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PriorArg {
    Gestures,
    Wide,
}

impl From<PriorArg> for PosePrior {
    fn from(p: PriorArg) -> Self {
        match p {
            PriorArg::Gestures => PosePrior::Gestures,
            PriorArg::Wide => PosePrior::Wide,
        }
    }
}
