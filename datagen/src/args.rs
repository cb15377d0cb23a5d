use clap::ValueEnum;
use kinehand_hand::joint_map::DatasetFormat;
use kinehand_synth::{Population, PosePrior};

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
