pub mod bench;
pub mod camera;
pub mod data;
pub mod demo;
pub mod eval;
pub mod fit;
pub mod fuzz;
pub mod golden;
pub mod hand_demo;
pub mod labels;
pub mod prepare;
pub mod score;
pub mod service;
pub mod soak;
pub mod study;
pub mod view;
pub mod watch;

use clap::ValueEnum;
use kinehand_hand::joint_map::DatasetFormat;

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
