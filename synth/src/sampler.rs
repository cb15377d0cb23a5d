//! Deterministic samplers of subjects (hand shapes), poses (gestures with anatomical
//! couplings) and viewpoints, from integer seeds.
//!
//! # Subjects
//!
//! [`subject_shape`]`(seed, subject)` is a pure function: subject k of dataset seed S is the
//! same hand in every call and every process. The shape is [`HandShape::typical_adult`]
//! (185 mm from wrist to middle fingertip) scaled by an overall factor, every bone length
//! varied by U(±6 %) and every base-vector coordinate by U(±6 %) of itself plus U(±1.5 mm).
//! The factor comes from the [`Population`]: U(0.8, 1.2) for [`Population::Adults`] (148 to
//! 222 mm, the round-1 sampler, the default), U(0.6, 1.15) for [`Population::ChildrenToAdults`]
//! (111 to 213 mm: a 3–4-year-old's hand to a 95th-percentile man's; docs/HAND_MODEL.md gives
//! the anthropometry), U(0.6, 1.2) for [`Population::All`] (both). [`subject_shape_spread`]
//! puts subject k of n at the k-th of n evenly spaced factors instead, so a test set spans the
//! whole range, smallest and largest included.
//!
//! # Poses
//!
//! A [`Gesture`] (a kind of pose: a gesture or a grasp) is drawn by the weights of the
//! [`PosePrior`] times [`SamplerConfig::gesture_weights`], then its angles:
//!
//! - Each finger I, M, R, P gets a *curl* c (0 straight, 1 a full fist: MCP 85°, PIP 100°).
//!   The gesture sets the mean curls; the deviations are an AR(1) chain across the fingers
//!   (ρ = 0.7), so neighbouring fingers flex together. A split term shared by the fingers
//!   moves flexion between MCP and PIP (hook vs. flat grips), about a mean the kind sets
//!   (0 for the gestures; a fixed hook bends at PIP, a parallel extension at the MCPs).
//! - DIP = ⅔·PIP + N(0, 3°) (the tendon coupling of the distal joints).
//! - Abduction: a spread s spreads the fingers (index +15°, middle +2°, ring −10°,
//!   pinky −20° at s = 1), reduced by 70 % when a finger is curled; flexed fingers converge
//!   through the MCP twist (index −10°, ring +6°, pinky +12° at c = 1).
//! - The thumb follows the gesture: straight and open, laid over the middle phalanges of
//!   the curled fingers (fist, point, peace), touching the index tip pad to pad (pinch, OK,
//!   solved per frame for the subject's shape by a few Gauss–Newton steps), raised
//!   (thumbs-up), or random within a relaxed box; the wide prior's kinds add thumbs held
//!   out, folded across the palm, pad to pad with two or three fingertips, on the side of
//!   the index, opposite the fingertips across an object, or round the far side of a
//!   wrapped cylinder, those with a target solved per frame like the pinch.
//! - Small Gaussian noise on every angle, then every angle is clamped to
//!   [`JointLimits::default`](kinehand_hand::limits::JointLimits).
//!
//! # Priors
//!
//! [`PosePrior::Gestures`] (the default, every data set made before the wide prior) draws the
//! eight gestures open, fist, point, pinch, OK, peace, thumbs-up (1 each) and relaxed (2).
//!
//! [`PosePrior::Wide`] draws, for training data (the evaluation sets keep the default):
//!
//! - 30 %: the eight gestures in the same proportions (counting one, two and five are point,
//!   peace and open);
//! - 20 %: six everyday gestures they lack, equally often: counting three (index, middle,
//!   ring; and thumb, index, middle), counting four (the thumb across the palm), "call me",
//!   "rock", an L of thumb and index;
//! - 50 %: nineteen of the 33 grasp types of the GRASP taxonomy, T. Feix, J. Romero,
//!   H.-B. Schmiedmayer, A. M. Dollar, D. Kragic, "The GRASP Taxonomy of Human Grasp Types",
//!   IEEE Transactions on Human-Machine Systems 46(1), 66–77, 2016, equally often, named and
//!   numbered as there ([`Gesture::feix_grasp`] gives the number, the class and whether the
//!   thumb is abducted): power — large diameter (1), small diameter (2), medium wrap (3),
//!   adducted thumb (4), light tool (5), power disk (10), power sphere (11), fixed hook (15),
//!   index finger extension (17), extension type (18); intermediate — lateral (16), writing
//!   tripod (20); precision — palmar pinch (9), precision disk (12), precision sphere (13),
//!   tripod (14), parallel extension (22), tip pinch (24), quadpod (27).
//!
//! A grasp is a posture of this model, not a simulation of contact with an object: mean
//! curls, spread and MCP/PIP split chosen from the taxonomy's pictures and descriptions, and a
//! thumb target (an object's size varies ±15 % per frame). Every kind goes through the same
//! couplings, noise and clamping as the gestures: DIP with PIP, the AR(1) chain across the
//! fingers, every angle inside the limits. [`SamplerConfig::with_prior`] also sets the front
//! views' tilt bound to the prior's ([`PosePrior::max_tilt_deg`]: 35°, or 80° for the wide
//! prior, whose palm normals are then a median 58° from the camera axis, 27 % beyond 70°:
//! side-on hands, and fingers pointing at the camera).
//!
//! # Views
//!
//! A [`ViewKind`]: the palm or the back of the hand toward the camera (tilted by up to
//! [`SamplerConfig::max_tilt_rad`] about both image axes, any in-plane rotation), or
//! egocentric (a head-mounted camera behind the hand: back of the hand visible, fingers
//! pointing up and away by a pitch of 20°–70°, in-plane rotation within ±90° of fingers-up).
//! The MMCP depth is U(250, 900) mm; the image position is uniform among those that keep
//! every joint (plus a radius of 15 mm and a pixel margin) inside the image. When no
//! position fits at that depth, the hand is moved back in steps of 6 %.
//!
//! # Frames
//!
//! [`FrameSampler::sample`]`(seed, subject, frame_seed, index)`: the shape from
//! `(seed, subject)`, the gesture, angles, view and wrist from `(seed, frame_seed, index)`.
//! The same `(frame_seed, index)` with another subject gives the same draws on another hand
//! (only the placement and the thumb's contacts adapt to the size), which pairs frames across
//! subjects.

use crate::error::{Result, SynthError};
use crate::render::{hand_size, validate_intrinsics, ArmPose, HandDimensions};
use crate::rng::{stream, SynthRng};
use kinehand_depth::Intrinsics;
use kinehand_hand::fkine::{HandModel, Joints};
use kinehand_hand::joints::{Finger, Joint};
use kinehand_hand::limits::JointLimits;
use kinehand_hand::params::{angle_index, HandParams, HandPose, HandShape, N_ANGLES};
use nalgebra::{Matrix3, Matrix5, Rotation3, SMatrix, Vector3, Vector5};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use std::f64::consts::PI;

/// Overall scale range of subjects relative to the typical adult hand ([`Population::Adults`]).
pub const SUBJECT_SCALE_RANGE: (f64, f64) = (0.8, 1.2);
/// Relative per-bone (and per base-vector coordinate) variation of subjects.
pub const SUBJECT_BONE_VARIATION: f64 = 0.06;

/// Whose hands a dataset's subjects are: the range of their overall scale.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub enum Population {
    /// Small to large adult hands, 0.8–1.2 × the typical adult (the round-1 sampler).
    #[default]
    Adults,
    /// Young children to large adults, 0.6–1.15 × the typical adult.
    ChildrenToAdults,
    /// Young children to the largest adults, 0.6–1.2 × (both ranges above: training sets
    /// for a model that must serve every hand, 111–222 mm).
    All,
}

impl Population {
    /// The overall scale range, relative to [`HandShape::typical_adult`].
    pub fn scale_range(self) -> (f64, f64) {
        match self {
            Population::Adults => SUBJECT_SCALE_RANGE,
            Population::ChildrenToAdults => (0.6, 1.15),
            Population::All => (0.6, SUBJECT_SCALE_RANGE.1),
        }
    }

    /// A short kebab-case name (`adults`, `children-to-adults`, `all`).
    pub fn name(self) -> &'static str {
        match self {
            Population::Adults => "adults",
            Population::ChildrenToAdults => "children-to-adults",
            Population::All => "all",
        }
    }
}

/// The hand of subject `subject` in the dataset of seed `seed` ([`Population::Adults`]);
/// always the same.
pub fn subject_shape(seed: u64, subject: u32) -> HandShape {
    subject_shape_of(Population::Adults, seed, subject)
}

/// The hand of subject `subject` of seed `seed` drawn from `population`; always the same.
pub fn subject_shape_of(population: Population, seed: u64, subject: u32) -> HandShape {
    let (lo, hi) = population.scale_range();
    shape_with_scale(seed, subject, |rng| rng.random_range(lo..hi))
}

/// Subject `subject` of `count` with the overall scale at the subject's place among `count`
/// evenly spaced values from the population's smallest to its largest (the variations of
/// the bones still come from `(seed, subject)`).
pub fn subject_shape_spread(
    population: Population,
    seed: u64,
    subject: u32,
    count: u32,
) -> HandShape {
    let (lo, hi) = population.scale_range();
    let u = if count > 1 {
        f64::from(subject.min(count - 1)) / f64::from(count - 1)
    } else {
        0.5
    };
    shape_with_scale(seed, subject, |rng| {
        // Draw (and drop) the random scale, so the variations match the random subject's.
        let _: f64 = rng.random_range(0.0..1.0);
        lo + (hi - lo) * u
    })
}

fn shape_with_scale(
    seed: u64,
    subject: u32,
    scale: impl FnOnce(&mut SynthRng) -> f64,
) -> HandShape {
    let mut rng = SynthRng::from_parts(&[stream::SHAPE, seed, u64::from(subject)]);
    let typical = HandShape::typical_adult();
    let scale = scale(&mut rng);
    let var = SUBJECT_BONE_VARIATION;
    let mut s = typical;
    for (i, v) in s.0.iter_mut().enumerate() {
        let rel = 1.0 + rng.random_range(-var..var);
        *v = if i < 15 {
            scale * (typical.0[i] * rel + rng.random_range(-1.5..1.5))
        } else {
            scale * typical.0[i] * rel
        };
    }
    s
}

/// The hand poses the pose sampler draws from: the gestures of [`PosePrior::Gestures`] (the
/// first eight, round 1's data), everyday gestures they lack and grasp types of the GRASP
/// taxonomy (Feix et al. 2016, with the grasp's number there), which only
/// [`PosePrior::Wide`] draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Gesture {
    /// Flat open hand, fingers spread (counting five).
    Open,
    /// Closed fist, the thumb over the middle phalanges.
    Fist,
    /// Index extended, the others curled (counting one).
    Point,
    /// Thumb tip on the index tip, the other fingers relaxed.
    Pinch,
    /// Thumb and index forming a ring, the other fingers extended and spread.
    Ok,
    /// Index and middle extended in a V, ring and pinky curled (counting two).
    Peace,
    /// Fist with the thumb raised.
    ThumbsUp,
    /// Random relaxed flexion of all digits.
    Relaxed,
    /// Counting three: index, middle and ring extended, the thumb holding the pinky down.
    CountThree,
    /// Counting three with the thumb: thumb, index and middle out, ring and pinky curled.
    CountThreeThumb,
    /// Counting four: the four fingers extended, the thumb folded across the palm.
    CountFour,
    /// "Call me": thumb and pinky out, the other three curled.
    CallMe,
    /// "Rock": index and pinky extended, the thumb over the curled middle and ring.
    Rock,
    /// An L: thumb and index out, the other three curled.
    ThumbIndexL,
    /// Feix grasp 1: large diameter (power, thumb abducted): the fingers half round a thick
    /// cylinder, the thumb opposite them.
    LargeDiameter,
    /// Feix grasp 2: small diameter (power, abducted): the fingers closed round a thin rod, the
    /// thumb over them.
    SmallDiameter,
    /// Feix grasp 3: medium wrap (power, abducted): round a medium cylinder, the thumb over the
    /// index.
    MediumWrap,
    /// Feix grasp 4: adducted thumb (power, adducted): a wrap with the thumb pressed against the
    /// side of the index.
    AdductedThumb,
    /// Feix grasp 5: light tool (power, adducted): a handle held by the fingers, more flexed toward
    /// the pinky, the thumb along the index.
    LightTool,
    /// Feix grasp 9: palmar pinch (precision, abducted): the thumb and index pads together, the
    /// other fingers extended.
    PalmarPinch,
    /// Feix grasp 10: power disk (power, abducted): the palm on a disk (a lid), the fingers spread
    /// round its rim, the thumb opposite.
    PowerDisk,
    /// Feix grasp 11: power sphere (power, abducted): the hand round a ball, fingers spread.
    PowerSphere,
    /// Feix grasp 12: precision disk (precision, abducted): five fingertips on a disk's rim.
    PrecisionDisk,
    /// Feix grasp 13: precision sphere (precision, abducted): five fingertips on a ball.
    PrecisionSphere,
    /// Feix grasp 14: tripod (precision, abducted): the thumb on the index and middle tips.
    Tripod,
    /// Feix grasp 15: fixed hook (power, adducted): the fingers hooked at PIP and DIP (a bag's
    /// handle), the MCPs straight, the thumb idle.
    FixedHook,
    /// Feix grasp 16: lateral, the key pinch (intermediate, adducted): the thumb pad on the side of
    /// the curled index.
    Lateral,
    /// Feix grasp 17: index finger extension (power, adducted): a handle in the curled fingers, the
    /// index extended along it (a knife).
    IndexFingerExtension,
    /// Feix grasp 18: extension type (power, abducted): fingers nearly straight, a thick flat
    /// object between their pads and the thumb's.
    ExtensionType,
    /// Feix grasp 20: writing tripod (intermediate, abducted): a pen between thumb, index and the
    /// side of the middle finger, ring and pinky flexed.
    WritingTripod,
    /// Feix grasp 22: parallel extension (precision, adducted): the fingers straight and flexed at
    /// the MCPs, a thin plate between their pads and the thumb's.
    ParallelExtension,
    /// Feix grasp 24: tip pinch (precision, abducted): thumb and index tips, the index flexed, the
    /// others curled.
    TipPinch,
    /// Feix grasp 27: quadpod (precision, abducted): the thumb on the index, middle and ring tips.
    Quadpod,
}

/// Which group of the wide prior a [`Gesture`] belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum GestureFamily {
    /// The eight gestures of [`PosePrior::Gestures`].
    Gestures,
    /// Everyday gestures (counting, call me, rock, L).
    Everyday,
    /// Grasp types of the GRASP taxonomy (Feix et al. 2016).
    Grasps,
}

/// A grasp's class in the GRASP taxonomy (Feix et al. 2016).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum GraspClass {
    Power,
    Intermediate,
    Precision,
}

impl Gesture {
    pub const COUNT: usize = 33;
    pub const ALL: [Gesture; Gesture::COUNT] = [
        Gesture::Open,
        Gesture::Fist,
        Gesture::Point,
        Gesture::Pinch,
        Gesture::Ok,
        Gesture::Peace,
        Gesture::ThumbsUp,
        Gesture::Relaxed,
        Gesture::CountThree,
        Gesture::CountThreeThumb,
        Gesture::CountFour,
        Gesture::CallMe,
        Gesture::Rock,
        Gesture::ThumbIndexL,
        Gesture::LargeDiameter,
        Gesture::SmallDiameter,
        Gesture::MediumWrap,
        Gesture::AdductedThumb,
        Gesture::LightTool,
        Gesture::PalmarPinch,
        Gesture::PowerDisk,
        Gesture::PowerSphere,
        Gesture::PrecisionDisk,
        Gesture::PrecisionSphere,
        Gesture::Tripod,
        Gesture::FixedHook,
        Gesture::Lateral,
        Gesture::IndexFingerExtension,
        Gesture::ExtensionType,
        Gesture::WritingTripod,
        Gesture::ParallelExtension,
        Gesture::TipPinch,
        Gesture::Quadpod,
    ];

    pub fn index(self) -> usize {
        self as usize
    }

    pub fn name(self) -> &'static str {
        [
            "open",
            "fist",
            "point",
            "pinch",
            "ok",
            "peace",
            "thumbs-up",
            "relaxed",
            "count-three",
            "count-three-thumb",
            "count-four",
            "call-me",
            "rock",
            "thumb-index-l",
            "large-diameter",
            "small-diameter",
            "medium-wrap",
            "adducted-thumb",
            "light-tool",
            "palmar-pinch",
            "power-disk",
            "power-sphere",
            "precision-disk",
            "precision-sphere",
            "tripod",
            "fixed-hook",
            "lateral",
            "index-finger-extension",
            "extension-type",
            "writing-tripod",
            "parallel-extension",
            "tip-pinch",
            "quadpod",
        ][self as usize]
    }

    pub fn family(self) -> GestureFamily {
        match self.index() {
            0..=7 => GestureFamily::Gestures,
            8..=13 => GestureFamily::Everyday,
            _ => GestureFamily::Grasps,
        }
    }

    /// A grasp's number in the GRASP taxonomy (Feix et al. 2016, 1–33), its class and
    /// whether its thumb is abducted; `None` for the gestures.
    pub fn feix_grasp(self) -> Option<(u8, GraspClass, bool)> {
        use GraspClass::*;
        Some(match self {
            Gesture::LargeDiameter => (1, Power, true),
            Gesture::SmallDiameter => (2, Power, true),
            Gesture::MediumWrap => (3, Power, true),
            Gesture::AdductedThumb => (4, Power, false),
            Gesture::LightTool => (5, Power, false),
            Gesture::PalmarPinch => (9, Precision, true),
            Gesture::PowerDisk => (10, Power, true),
            Gesture::PowerSphere => (11, Power, true),
            Gesture::PrecisionDisk => (12, Precision, true),
            Gesture::PrecisionSphere => (13, Precision, true),
            Gesture::Tripod => (14, Precision, true),
            Gesture::FixedHook => (15, Power, false),
            Gesture::Lateral => (16, Intermediate, false),
            Gesture::IndexFingerExtension => (17, Power, false),
            Gesture::ExtensionType => (18, Power, true),
            Gesture::WritingTripod => (20, Intermediate, true),
            Gesture::ParallelExtension => (22, Precision, false),
            Gesture::TipPinch => (24, Precision, true),
            Gesture::Quadpod => (27, Precision, true),
            _ => return None,
        })
    }
}

/// Which hand poses and views a [`FrameSampler`] draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub enum PosePrior {
    /// The eight gestures (open, fist, point, pinch, OK, peace, thumbs-up, relaxed ×2):
    /// round 1's sampler, the default; every data set made before the wide prior.
    #[default]
    Gestures,
    /// The gestures (30 % of the draws), the everyday gestures (20 %) and the grasp types of
    /// the GRASP taxonomy (50 %), each group's kinds equally often (the gestures in their
    /// own proportions); [`SamplerConfig::with_prior`] also widens the front views' tilt to
    /// [`WIDE_MAX_TILT_DEG`].
    Wide,
}

/// The front views' largest tilt that goes with [`PosePrior::Wide`], degrees: side-on hands.
pub const WIDE_MAX_TILT_DEG: f64 = 80.0;
/// Shares of the wide prior's draws: the gestures, the everyday gestures, the grasps.
pub const WIDE_FAMILY_SHARES: [f64; 3] = [0.3, 0.2, 0.5];
/// The relative weights of the eight gestures (relaxed twice as often).
const GESTURE_WEIGHTS: [f64; 8] = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 2.0];

impl PosePrior {
    /// A short kebab-case name (`gestures`, `wide`).
    pub fn name(self) -> &'static str {
        match self {
            PosePrior::Gestures => "gestures",
            PosePrior::Wide => "wide",
        }
    }

    /// The relative weight of every kind, in [`Gesture::ALL`] order (0: never drawn).
    pub fn weights(self) -> [f64; Gesture::COUNT] {
        let mut w = [0.0; Gesture::COUNT];
        match self {
            PosePrior::Gestures => w[..8].copy_from_slice(&GESTURE_WEIGHTS),
            PosePrior::Wide => {
                let total: f64 = GESTURE_WEIGHTS.iter().sum();
                let count =
                    |f: GestureFamily| Gesture::ALL.iter().filter(|g| g.family() == f).count();
                let (everyday, grasps) =
                    (count(GestureFamily::Everyday), count(GestureFamily::Grasps));
                for g in Gesture::ALL {
                    w[g.index()] = match g.family() {
                        GestureFamily::Gestures => {
                            WIDE_FAMILY_SHARES[0] * GESTURE_WEIGHTS[g.index()] / total
                        }
                        GestureFamily::Everyday => WIDE_FAMILY_SHARES[1] / everyday as f64,
                        GestureFamily::Grasps => WIDE_FAMILY_SHARES[2] / grasps as f64,
                    };
                }
            }
        }
        w
    }

    /// The front views' largest tilt that goes with the prior, degrees: 35 or
    /// [`WIDE_MAX_TILT_DEG`].
    pub fn max_tilt_deg(self) -> f64 {
        match self {
            PosePrior::Gestures => 35.0,
            PosePrior::Wide => WIDE_MAX_TILT_DEG,
        }
    }

    /// [`PosePrior::max_tilt_deg`] in radians.
    pub fn max_tilt_rad(self) -> f64 {
        self.max_tilt_deg().to_radians()
    }
}

/// Where the camera sees the hand from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ViewKind {
    /// The palm faces the camera.
    PalmFront,
    /// The back of the hand faces the camera.
    BackFront,
    /// A head-mounted camera behind the hand.
    Egocentric,
}

impl ViewKind {
    pub const ALL: [ViewKind; 3] = [
        ViewKind::PalmFront,
        ViewKind::BackFront,
        ViewKind::Egocentric,
    ];

    pub fn index(self) -> usize {
        self as usize
    }
}

/// Options of the frame sampler.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SamplerConfig {
    /// The camera the hand must stay inside of.
    pub intrinsics: Intrinsics,
    /// Range of the MMCP depth, mm (uniform).
    pub distance_mm: (f64, f64),
    /// Which poses are drawn: the kinds' weights ([`PosePrior::weights`]). The front
    /// views' tilt bound that goes with it is [`PosePrior::max_tilt_rad`], which
    /// [`SamplerConfig::with_prior`] sets with it; `max_tilt_rad` decides.
    pub prior: PosePrior,
    /// A factor on the prior's weight of each kind, in [`Gesture::ALL`] order (1: as the
    /// prior has it, 0: never; all 1 by default).
    pub gesture_weights: [f64; Gesture::COUNT],
    /// Relative weights of the views, in [`ViewKind::ALL`] order.
    pub view_weights: [f64; 3],
    /// Largest out-of-plane tilt of the front views about each image axis.
    pub max_tilt_rad: f64,
    /// Range of the egocentric pitch (fingers away from the camera).
    pub egocentric_pitch_rad: (f64, f64),
    /// Standard deviation of the noise added to every angle.
    pub angle_noise_rad: f64,
    /// Margin between the outermost joint (plus 15 mm) and the image border, pixels.
    pub margin_px: f64,
    /// Range of the wrist flexion of the rendered forearm.
    pub wrist_flexion_rad: (f64, f64),
    /// Range of the wrist deviation of the rendered forearm.
    pub wrist_deviation_rad: (f64, f64),
    /// Whose hands the subjects are.
    pub population: Population,
    /// `Some(n)`: subject k's overall scale is the k-th of n evenly spaced values of the
    /// population's range ([`subject_shape_spread`]), not a random one.
    pub spread_over: Option<u32>,
}

impl SamplerConfig {
    /// The defaults for a camera.
    pub fn new(intrinsics: Intrinsics) -> Self {
        SamplerConfig {
            intrinsics,
            distance_mm: (250.0, 900.0),
            prior: PosePrior::Gestures,
            gesture_weights: [1.0; Gesture::COUNT],
            view_weights: [0.4, 0.4, 0.2],
            max_tilt_rad: 35f64.to_radians(),
            egocentric_pitch_rad: (20f64.to_radians(), 70f64.to_radians()),
            angle_noise_rad: 3f64.to_radians(),
            margin_px: 4.0,
            wrist_flexion_rad: (-30f64.to_radians(), 40f64.to_radians()),
            wrist_deviation_rad: (-15f64.to_radians(), 15f64.to_radians()),
            population: Population::Adults,
            spread_over: None,
        }
    }

    /// The same with another pose prior and the front views' tilt bound that goes with it.
    pub fn with_prior(mut self, prior: PosePrior) -> Self {
        self.prior = prior;
        self.max_tilt_rad = prior.max_tilt_rad();
        self
    }

    /// The weight of every kind, in [`Gesture::ALL`] order: the prior's times
    /// `gesture_weights`.
    pub fn kind_weights(&self) -> [f64; Gesture::COUNT] {
        let prior = self.prior.weights();
        std::array::from_fn(|i| prior[i] * self.gesture_weights[i])
    }

    pub fn validate(&self) -> Result<()> {
        validate_intrinsics(&self.intrinsics)?;
        let bad = |name, reason| Err(SynthError::InvalidOption { name, reason });
        let range = |r: (f64, f64)| r.0.is_finite() && r.1.is_finite() && r.0 <= r.1;
        if !range(self.distance_mm) || self.distance_mm.0 <= 50.0 {
            return bad("distance_mm", "must be 50 < min <= max");
        }
        let weights_ok =
            |w: &[f64]| w.iter().all(|v| v.is_finite() && *v >= 0.0) && w.iter().sum::<f64>() > 0.0;
        if !self
            .gesture_weights
            .iter()
            .all(|v| v.is_finite() && *v >= 0.0)
            || !weights_ok(&self.kind_weights())
        {
            return bad(
                "gesture_weights",
                "must be >= 0 and leave a kind of the prior with a positive weight",
            );
        }
        if !weights_ok(&self.view_weights) {
            return bad("view_weights", "must be >= 0 with a positive sum");
        }
        if !(self.max_tilt_rad.is_finite() && (0.0..=PI / 2.0).contains(&self.max_tilt_rad)) {
            return bad("max_tilt_rad", "must be in [0, π/2]");
        }
        for (name, r) in [
            ("egocentric_pitch_rad", self.egocentric_pitch_rad),
            ("wrist_flexion_rad", self.wrist_flexion_rad),
            ("wrist_deviation_rad", self.wrist_deviation_rad),
        ] {
            if !range(r) {
                return bad(name, "must be a finite range min <= max");
            }
        }
        if !(self.angle_noise_rad.is_finite() && self.angle_noise_rad >= 0.0) {
            return bad("angle_noise_rad", "must be finite and >= 0");
        }
        if !(self.margin_px.is_finite() && self.margin_px >= 0.0) {
            return bad("margin_px", "must be finite and >= 0");
        }
        Ok(())
    }
}

/// One sampled hand: Λ and how it was drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampledHand {
    pub params: HandParams,
    pub gesture: Gesture,
    pub view: ViewKind,
    /// Wrist angles of the rendered forearm (not part of Λ).
    pub arm: ArmPose,
}

/// What the thumb does in a gesture.
#[derive(Debug, Clone, Copy, PartialEq)]
enum ThumbSpec {
    /// Fixed angles (degrees).
    Fixed([f64; 5]),
    /// Over the middle phalanx of a curled finger.
    Over(Finger),
    /// Tip to tip with a finger.
    Contact(Finger),
    /// Raised, straight.
    Up,
    /// Uniform in the relaxed box.
    Random,
    /// Pad to pad with the fingertips' centroid (tripod, quadpod).
    Pads(&'static [Finger]),
    /// Tip `gap_mm` (typical hand; scaled by the hand's size, ±15 % per frame) from the
    /// fingertips' centroid toward the thumb: an object of that size between them.
    Opposed(&'static [Finger], f64),
    /// Pad on the thumb-side face of a finger's phalanx (0 proximal, 1 middle, 2 distal).
    Side(Finger, usize),
    /// Tip at a finger's tip moved toward the fingers, the thumb and out of the palm by the
    /// given mm (typical hand; scaled by the hand's size): round the far side of an object
    /// the finger wraps.
    Beside(Finger, [f64; 3]),
    /// Folded across the palm, the tip at the base of the ring and pinky.
    Palm,
}

impl ThumbSpec {
    /// The kinds solved against the frame's fingers each frame (the wide prior's contacts).
    fn refit_each_frame(self) -> bool {
        matches!(
            self,
            ThumbSpec::Pads(_)
                | ThumbSpec::Opposed(..)
                | ThumbSpec::Side(..)
                | ThumbSpec::Beside(..)
                | ThumbSpec::Palm
        )
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct GestureSpec {
    curl: [f64; 4],
    curl_sd: f64,
    spread: (f64, f64),
    abduction_extra_deg: [f64; 4],
    /// Mean of the split of flexion between MCP (> 0) and PIP (< 0).
    split_mean: f64,
    thumb: ThumbSpec,
    /// The thumb angles (degrees) its solve starts from and is pulled toward; `None`: the
    /// thumb kind's own.
    thumb_prior_deg: Option<[f64; 5]>,
}

const RELAXED_THUMB_BOX_DEG: [(f64, f64); 5] = [
    (-25.0, 15.0),
    (-10.0, 35.0),
    (-10.0, 10.0),
    (0.0, 35.0),
    (0.0, 45.0),
];

fn gesture_spec(g: Gesture) -> GestureSpec {
    let base = GestureSpec {
        curl: [0.0; 4],
        curl_sd: 0.06,
        spread: (0.0, 0.2),
        abduction_extra_deg: [0.0; 4],
        split_mean: 0.0,
        thumb: ThumbSpec::Fixed([-5.0, 5.0, 0.0, 5.0, 10.0]),
        thumb_prior_deg: None,
    };
    use Finger::{Index, Middle, Pinky, Ring};
    match g {
        Gesture::Open => GestureSpec {
            curl: [0.02; 4],
            curl_sd: 0.05,
            spread: (0.3, 1.0),
            ..base
        },
        Gesture::Fist => GestureSpec {
            curl: [1.0; 4],
            thumb: ThumbSpec::Over(Finger::Middle),
            ..base
        },
        Gesture::Point => GestureSpec {
            curl: [0.0, 1.0, 1.0, 1.0],
            spread: (0.0, 0.3),
            thumb: ThumbSpec::Over(Finger::Middle),
            ..base
        },
        Gesture::Pinch => GestureSpec {
            curl: [0.45, 0.35, 0.38, 0.42],
            curl_sd: 0.08,
            spread: (0.1, 0.5),
            thumb: ThumbSpec::Contact(Finger::Index),
            ..base
        },
        Gesture::Ok => GestureSpec {
            curl: [0.6, 0.05, 0.1, 0.15],
            spread: (0.4, 1.0),
            thumb: ThumbSpec::Contact(Finger::Index),
            ..base
        },
        Gesture::Peace => GestureSpec {
            curl: [0.0, 0.0, 1.0, 1.0],
            spread: (0.8, 1.0),
            abduction_extra_deg: [5.0, -12.0, 0.0, 0.0],
            thumb: ThumbSpec::Over(Finger::Ring),
            ..base
        },
        Gesture::ThumbsUp => GestureSpec {
            curl: [1.0; 4],
            thumb: ThumbSpec::Up,
            ..base
        },
        Gesture::Relaxed => GestureSpec {
            curl: [0.3, 0.36, 0.42, 0.48],
            curl_sd: 0.15,
            spread: (0.0, 0.8),
            thumb: ThumbSpec::Random,
            ..base
        },
        // Everyday gestures.
        Gesture::CountThree => GestureSpec {
            curl: [0.0, 0.0, 0.0, 1.0],
            spread: (0.4, 1.0),
            thumb: ThumbSpec::Over(Pinky),
            ..base
        },
        Gesture::CountThreeThumb => GestureSpec {
            curl: [0.0, 0.0, 1.0, 1.0],
            spread: (0.4, 1.0),
            thumb: ThumbSpec::Fixed(THUMB_OUT_DEG),
            ..base
        },
        Gesture::CountFour => GestureSpec {
            curl: [0.0; 4],
            spread: (0.3, 1.0),
            thumb: ThumbSpec::Palm,
            ..base
        },
        Gesture::CallMe => GestureSpec {
            curl: [1.0, 1.0, 1.0, 0.0],
            spread: (0.5, 1.0),
            thumb: ThumbSpec::Fixed(THUMB_OUT_DEG),
            ..base
        },
        Gesture::Rock => GestureSpec {
            curl: [0.0, 1.0, 1.0, 0.0],
            spread: (0.3, 1.0),
            thumb: ThumbSpec::Over(Middle),
            ..base
        },
        Gesture::ThumbIndexL => GestureSpec {
            curl: [0.0, 1.0, 1.0, 1.0],
            spread: (0.0, 0.4),
            thumb: ThumbSpec::Fixed(THUMB_OUT_DEG),
            ..base
        },
        // Grasps (Feix et al. 2016).
        Gesture::LargeDiameter => GestureSpec {
            curl: [0.42, 0.45, 0.47, 0.5],
            curl_sd: 0.07,
            spread: (0.0, 0.3),
            thumb: ThumbSpec::Beside(Index, [-5.0, 26.0, 10.0]),
            thumb_prior_deg: Some(THUMB_OPPOSED_DEG),
            ..base
        },
        Gesture::SmallDiameter => GestureSpec {
            curl: [0.85, 0.88, 0.9, 0.92],
            spread: (0.0, 0.15),
            thumb: ThumbSpec::Over(Middle),
            ..base
        },
        Gesture::MediumWrap => GestureSpec {
            curl: [0.62, 0.66, 0.7, 0.74],
            curl_sd: 0.07,
            spread: (0.0, 0.2),
            thumb: ThumbSpec::Over(Index),
            ..base
        },
        Gesture::AdductedThumb => GestureSpec {
            curl: [0.65, 0.68, 0.72, 0.76],
            spread: (0.0, 0.15),
            thumb: ThumbSpec::Side(Index, 1),
            thumb_prior_deg: Some(THUMB_ADDUCTED_DEG),
            ..base
        },
        Gesture::LightTool => GestureSpec {
            curl: [0.55, 0.68, 0.78, 0.86],
            spread: (0.0, 0.15),
            thumb: ThumbSpec::Side(Index, 2),
            thumb_prior_deg: Some(THUMB_ADDUCTED_DEG),
            ..base
        },
        Gesture::PalmarPinch => GestureSpec {
            curl: [0.38, 0.2, 0.22, 0.25],
            curl_sd: 0.07,
            spread: (0.1, 0.6),
            split_mean: 0.2,
            thumb: ThumbSpec::Contact(Index),
            ..base
        },
        Gesture::PowerDisk => GestureSpec {
            curl: [0.32, 0.3, 0.32, 0.35],
            spread: (0.8, 1.0),
            abduction_extra_deg: [5.0, 0.0, -3.0, -6.0],
            split_mean: -0.4,
            thumb: ThumbSpec::Opposed(&[Index, Middle], 70.0),
            thumb_prior_deg: Some(THUMB_OPPOSED_DEG),
            ..base
        },
        Gesture::PowerSphere => GestureSpec {
            curl: [0.5, 0.52, 0.55, 0.58],
            curl_sd: 0.07,
            spread: (0.5, 0.9),
            thumb: ThumbSpec::Opposed(&[Index, Middle], 50.0),
            thumb_prior_deg: Some(THUMB_OPPOSED_DEG),
            ..base
        },
        Gesture::PrecisionDisk => GestureSpec {
            curl: [0.3, 0.28, 0.3, 0.33],
            spread: (0.8, 1.0),
            abduction_extra_deg: [5.0, 0.0, -3.0, -6.0],
            split_mean: 0.3,
            thumb: ThumbSpec::Opposed(&[Index, Middle, Ring], 75.0),
            thumb_prior_deg: Some(THUMB_OPPOSED_DEG),
            ..base
        },
        Gesture::PrecisionSphere => GestureSpec {
            curl: [0.42, 0.4, 0.42, 0.45],
            spread: (0.5, 0.9),
            thumb: ThumbSpec::Opposed(&[Index, Middle, Ring], 55.0),
            thumb_prior_deg: Some(THUMB_OPPOSED_DEG),
            ..base
        },
        Gesture::Tripod => GestureSpec {
            curl: [0.45, 0.45, 0.55, 0.6],
            curl_sd: 0.07,
            spread: (0.0, 0.3),
            thumb: ThumbSpec::Pads(&[Index, Middle]),
            ..base
        },
        Gesture::FixedHook => GestureSpec {
            curl: [0.48, 0.48, 0.48, 0.48],
            curl_sd: 0.05,
            spread: (0.0, 0.2),
            split_mean: -0.85,
            thumb: ThumbSpec::Fixed(THUMB_ADDUCTED_DEG),
            ..base
        },
        Gesture::Lateral => GestureSpec {
            curl: [0.62, 0.78, 0.85, 0.9],
            spread: (0.0, 0.15),
            thumb: ThumbSpec::Side(Index, 1),
            thumb_prior_deg: Some(THUMB_ADDUCTED_DEG),
            ..base
        },
        Gesture::IndexFingerExtension => GestureSpec {
            curl: [0.08, 0.72, 0.76, 0.8],
            spread: (0.0, 0.2),
            thumb: ThumbSpec::Over(Middle),
            ..base
        },
        Gesture::ExtensionType => GestureSpec {
            curl: [0.25, 0.25, 0.27, 0.3],
            curl_sd: 0.05,
            spread: (0.0, 0.4),
            split_mean: 0.55,
            thumb: ThumbSpec::Opposed(&[Index, Middle], 35.0),
            thumb_prior_deg: Some(THUMB_OPPOSED_DEG),
            ..base
        },
        Gesture::WritingTripod => GestureSpec {
            curl: [0.42, 0.55, 0.75, 0.85],
            spread: (0.0, 0.2),
            thumb: ThumbSpec::Opposed(&[Index], 12.0),
            ..base
        },
        Gesture::ParallelExtension => GestureSpec {
            curl: [0.38, 0.38, 0.38, 0.4],
            curl_sd: 0.04,
            spread: (0.0, 0.1),
            split_mean: 0.85,
            thumb: ThumbSpec::Opposed(&[Index, Middle], 12.0),
            thumb_prior_deg: Some(THUMB_ADDUCTED_DEG),
            ..base
        },
        Gesture::TipPinch => GestureSpec {
            curl: [0.62, 0.7, 0.75, 0.8],
            curl_sd: 0.05,
            spread: (0.0, 0.3),
            split_mean: -0.1,
            thumb: ThumbSpec::Contact(Index),
            ..base
        },
        Gesture::Quadpod => GestureSpec {
            curl: [0.45, 0.45, 0.48, 0.6],
            curl_sd: 0.07,
            spread: (0.0, 0.3),
            thumb: ThumbSpec::Pads(&[Index, Middle, Ring]),
            ..base
        },
    }
}

/// Thumb angles (degrees, T CMC abduction, CMC flexion, MCP abduction, MCP flexion, IP
/// flexion) held out from the hand (counting, call me, L).
const THUMB_OUT_DEG: [f64; 5] = [0.0, -25.0, 0.0, -5.0, 0.0];
/// An abducted thumb opposing the fingers: the start of the opposition grasps' solves.
const THUMB_OPPOSED_DEG: [f64; 5] = [25.0, 35.0, 0.0, 15.0, 10.0];
/// An adducted thumb along the index: the start of the adducted grasps' solves.
const THUMB_ADDUCTED_DEG: [f64; 5] = [-20.0, 35.0, 0.0, 5.0, 5.0];

const FINGERS: [Finger; 4] = [Finger::Index, Finger::Middle, Finger::Ring, Finger::Pinky];
const MCP_FULL_DEG: f64 = 85.0;
const PIP_FULL_DEG: f64 = 100.0;
const SPLAY_DEG: [f64; 4] = [15.0, 2.0, -10.0, -20.0];
const CONVERGE_TWIST_DEG: [f64; 4] = [-10.0, -2.0, 6.0, 12.0];
const NEIGHBOUR_CORRELATION: f64 = 0.7;
/// Pad-to-pad gap of a pinch as a share of the two distal radii.
const CONTACT_SHARE: f64 = 0.9;

fn normal<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    StandardNormal.sample(rng)
}

fn uniform<R: Rng + ?Sized>(rng: &mut R, r: (f64, f64)) -> f64 {
    if r.1 > r.0 {
        rng.random_range(r.0..r.1)
    } else {
        r.0
    }
}

fn weighted_choice<R: Rng + ?Sized>(rng: &mut R, weights: &[f64]) -> usize {
    let total: f64 = weights.iter().sum();
    let mut x = rng.random_range(0.0..total);
    for (i, w) in weights.iter().enumerate() {
        if x < *w {
            return i;
        }
        x -= w;
    }
    weights.iter().rposition(|w| *w > 0.0).unwrap_or(0)
}

/// Draws for [`finger_angles`]: random, or the mean pose (normals 0, ranges' midpoints).
fn draw_normal<R: Rng + ?Sized>(rng: &mut Option<&mut R>) -> f64 {
    match rng {
        Some(r) => normal(*r),
        None => 0.0,
    }
}

fn draw_uniform<R: Rng + ?Sized>(rng: &mut Option<&mut R>, range: (f64, f64)) -> f64 {
    match rng {
        Some(r) => uniform(*r, range),
        None => 0.5 * (range.0 + range.1),
    }
}

/// The four fingers' angles of a gesture: curls, coupling, spread (radians, into `angles`);
/// `rng = None` gives the gesture's mean pose.
fn finger_angles<R: Rng + ?Sized>(
    spec: &GestureSpec,
    mut rng: Option<&mut R>,
    angles: &mut [f64; N_ANGLES],
) {
    let rho = NEIGHBOUR_CORRELATION;
    let mut e = 0.0;
    let spread = draw_uniform(&mut rng, spec.spread);
    let relaxed_shift = if spec.thumb == ThumbSpec::Random {
        draw_uniform(&mut rng, (-0.3, 0.3))
    } else {
        0.0
    };
    let split_common = 0.12 * draw_normal(&mut rng);
    for (i, f) in FINGERS.iter().enumerate() {
        let n = draw_normal(&mut rng);
        e = if i == 0 {
            n
        } else {
            rho * e + (1.0 - rho * rho).sqrt() * n
        };
        let curl = spec.curl[i] + relaxed_shift + spec.curl_sd * e;
        let split = split_common + 0.05 * draw_normal(&mut rng) + spec.split_mean;
        let mcp = curl * MCP_FULL_DEG * (1.0 + split);
        let pip = curl * PIP_FULL_DEG * (1.0 - split);
        let dip = 2.0 / 3.0 * pip + 3.0 * draw_normal(&mut rng);
        let c = curl.clamp(0.0, 1.0);
        let abd = SPLAY_DEG[i] * spread * (1.0 - 0.7 * c)
            + spec.abduction_extra_deg[i]
            + 2.0 * draw_normal(&mut rng);
        let twist = CONVERGE_TWIST_DEG[i] * c + 2.0 * draw_normal(&mut rng);
        for (n, v) in [abd, twist, mcp, pip, dip].iter().enumerate() {
            angles[JointLimits::slot(*f, n)] = v.to_radians();
        }
    }
}

fn clamp_angles(limits: &JointLimits, angles: &mut [f64]) {
    for (i, a) in angles.iter_mut().enumerate() {
        *a = limits.clamp(i, *a);
    }
}

/// Gauss–Newton on the thumb's five angles: TTIP toward `target(joints)`, with a prior pull
/// toward `prior` (rad) of `w_prior` mm²/rad²; angles stay inside the limits.
fn fit_thumb<F: Fn(&Joints) -> Vector3<f64>>(
    model: &HandModel,
    limits: &JointLimits,
    params: &mut HandParams,
    target: F,
    prior: &[f64; 5],
    w_prior: f64,
    iterations: usize,
) {
    const H: f64 = 1e-5;
    let tip = Joint::TTIP.index();
    let idx: [usize; 5] = std::array::from_fn(|k| angle_index(Finger::Thumb, k));
    for _ in 0..iterations {
        let j0 = model.fkine(params);
        let r = j0[tip] - target(&j0);
        let mut jac = SMatrix::<f64, 3, 5>::zeros();
        for (k, &i) in idx.iter().enumerate() {
            let old = params.0[i];
            params.0[i] = old + H;
            let jk = model.fkine(params)[tip];
            params.0[i] = old;
            jac.set_column(k, &((jk - j0[tip]) / H));
        }
        let theta = Vector5::from_fn(|k, _| params.0[idx[k]]);
        let prior_v = Vector5::from_fn(|k, _| prior[k]);
        let damping = 20.0;
        let a: Matrix5<f64> = jac.transpose() * jac + Matrix5::identity() * (w_prior + damping);
        let g = jac.transpose() * r + (theta - prior_v) * w_prior;
        let Some(chol) = a.cholesky() else {
            return;
        };
        let delta = chol.solve(&(-g));
        for (k, &i) in idx.iter().enumerate() {
            params.0[i] = limits.clamp(i - 36, params.0[i] + delta[k]);
        }
    }
}

/// Deterministic sampler of whole frames' hand parameters.
#[derive(Debug, Clone)]
pub struct FrameSampler {
    config: SamplerConfig,
    model: HandModel,
    limits: JointLimits,
    /// Thumb angles (rad) per gesture, solved once on the typical hand.
    thumb_templates: [[f64; 5]; Gesture::COUNT],
}

impl FrameSampler {
    pub fn new(config: SamplerConfig) -> Result<Self> {
        config.validate()?;
        let model = HandModel::default();
        let limits = JointLimits::default();
        let mut thumb_templates = [[0.0; 5]; Gesture::COUNT];
        for g in Gesture::ALL {
            thumb_templates[g.index()] = solve_thumb_template(&model, &limits, g);
        }
        Ok(FrameSampler {
            config,
            model,
            limits,
            thumb_templates,
        })
    }

    pub fn config(&self) -> &SamplerConfig {
        &self.config
    }

    pub fn model(&self) -> &HandModel {
        &self.model
    }

    pub fn limits(&self) -> &JointLimits {
        &self.limits
    }

    /// The thumb angles (rad) a gesture starts from, before noise.
    pub fn thumb_template(&self, gesture: Gesture) -> [f64; 5] {
        self.thumb_templates[gesture.index()]
    }

    /// Subject `subject`'s shape ([`subject_shape_of`] the configured population, or
    /// [`subject_shape_spread`] over it).
    pub fn shape(&self, seed: u64, subject: u32) -> HandShape {
        match self.config.spread_over {
            Some(n) => subject_shape_spread(self.config.population, seed, subject, n),
            None => subject_shape_of(self.config.population, seed, subject),
        }
    }

    /// Λ of frame `index` of `frame_seed` for subject `subject` of dataset `seed`.
    pub fn params(&self, seed: u64, subject: u32, frame_seed: u64, index: u64) -> HandParams {
        self.sample(seed, subject, frame_seed, index).params
    }

    /// A hand for frame `index` of `frame_seed`, subject `subject`, dataset `seed`.
    pub fn sample(&self, seed: u64, subject: u32, frame_seed: u64, index: u64) -> SampledHand {
        let shape = self.shape(seed, subject);
        let mut rng = SynthRng::from_parts(&[stream::POSE, seed, frame_seed, index]);
        self.sample_with(&shape, &mut rng)
    }

    /// A hand of a given shape from a caller's RNG.
    pub fn sample_with<R: Rng + ?Sized>(&self, shape: &HandShape, rng: &mut R) -> SampledHand {
        let cfg = &self.config;
        let gesture = Gesture::ALL[weighted_choice(rng, &cfg.kind_weights())];
        let view = ViewKind::ALL[weighted_choice(rng, &cfg.view_weights)];
        let mut params = HandParams::from_parts(shape, &HandPose::default());
        let angles = self.gesture_angles(gesture, rng);
        params.angles_mut().copy_from_slice(&angles);
        let thumb = gesture_spec(gesture).thumb;
        if let ThumbSpec::Contact(f) = thumb {
            let prior = self.thumb_templates[gesture.index()];
            let dims = HandDimensions::for_shape(shape);
            fit_contact(&self.model, &self.limits, &mut params, f, &dims, &prior, 4);
        } else if thumb.refit_each_frame() {
            // The wide prior's contacts, solved on this hand; an object's size varies.
            let prior = self.thumb_templates[gesture.index()];
            let size = hand_size(shape);
            let scale = match thumb {
                ThumbSpec::Opposed(..) => size * uniform(rng, (0.85, 1.15)),
                _ => size,
            };
            let dims = HandDimensions::for_shape(shape);
            fit_thumb(
                &self.model,
                &self.limits,
                &mut params,
                |j| wide_thumb_target(j, thumb, &dims, scale),
                &prior,
                50.0,
                4,
            );
        }
        let arm = self.view_and_place(view, &mut params, rng);
        SampledHand {
            params,
            gesture,
            view,
            arm,
        }
    }

    /// Another view of a given hand: its shape and angles kept, its rotation and position
    /// (Λ[0..6]) drawn as [`Self::sample`] draws them, from `(seed, frame_seed, index)`; the
    /// forearm's wrist angles returned. For telling a test set's poses from its views (real
    /// poses, the sampler's views).
    pub fn reviewed(
        &self,
        params: &HandParams,
        seed: u64,
        frame_seed: u64,
        index: u64,
    ) -> (HandParams, ArmPose) {
        let mut rng = SynthRng::from_parts(&[stream::VIEW, seed, frame_seed, index]);
        let view = ViewKind::ALL[weighted_choice(&mut rng, &self.config.view_weights)];
        let mut p = *params;
        let arm = self.view_and_place(view, &mut p, &mut rng);
        (p, arm)
    }

    /// Draws a view of kind `view` and the wrist's angles, then sets Λ's rotation and places
    /// the hand in the image ([`Self::place`]).
    fn view_and_place<R: Rng + ?Sized>(
        &self,
        view: ViewKind,
        params: &mut HandParams,
        rng: &mut R,
    ) -> ArmPose {
        let cfg = &self.config;
        let mut draw = self.view_draw(view, rng);
        let mut arm = ArmPose {
            wrist_flexion_rad: uniform(rng, cfg.wrist_flexion_rad),
            wrist_deviation_rad: uniform(rng, cfg.wrist_deviation_rad),
        };
        // In the front views the person stands behind the hand: the forearm leaves away from
        // the camera. Mirror the tilt and the wrist flexion when it would come toward it.
        if view != ViewKind::Egocentric && (draw.rotation() * arm.forearm_direction_hand()).z < 0.0
        {
            draw.beta = -draw.beta;
            arm.wrist_flexion_rad = -arm.wrist_flexion_rad;
        }
        let rot = draw.rotation();
        params.0[3..6].copy_from_slice(rot.scaled_axis().as_slice());
        params.0[0..3].fill(0.0);
        let rel = self.model.fkine(params);
        let t = self.place(&rel, hand_size(&params.shape()), rng);
        params.0[0..3].copy_from_slice(t.as_slice());
        arm
    }

    /// The 25 angles (rad) of a gesture: template, couplings, noise, clamped to the limits.
    pub fn gesture_angles<R: Rng + ?Sized>(&self, gesture: Gesture, rng: &mut R) -> [f64; 25] {
        let spec = gesture_spec(gesture);
        let mut a = [0.0; N_ANGLES];
        finger_angles(&spec, Some(rng), &mut a);
        let thumb: [f64; 5] = match spec.thumb {
            ThumbSpec::Random => {
                std::array::from_fn(|k| uniform(rng, RELAXED_THUMB_BOX_DEG[k]).to_radians())
            }
            _ => self.thumb_templates[gesture.index()],
        };
        a[..5].copy_from_slice(&thumb);
        let sd = self.config.angle_noise_rad;
        for v in a.iter_mut() {
            *v += sd * normal(rng);
        }
        clamp_angles(&self.limits, &mut a);
        a
    }

    fn view_draw<R: Rng + ?Sized>(&self, view: ViewKind, rng: &mut R) -> ViewDraw {
        let t = self.config.max_tilt_rad;
        match view {
            ViewKind::PalmFront | ViewKind::BackFront => ViewDraw {
                view,
                gamma: rng.random_range(-PI..PI),
                alpha: uniform(rng, (-t, t)),
                beta: uniform(rng, (-t, t)),
            },
            ViewKind::Egocentric => ViewDraw {
                view,
                gamma: rng.random_range(-PI / 2.0..PI / 2.0),
                alpha: uniform(rng, self.config.egocentric_pitch_rad),
                beta: rng.random_range(-0.45..0.45),
            },
        }
    }

    /// b_t for joints computed with b_t = 0: MMCP depth from the range, image position
    /// uniform among those keeping the joints inside.
    fn place<R: Rng + ?Sized>(&self, rel: &Joints, size: f64, rng: &mut R) -> Vector3<f64> {
        let k = &self.config.intrinsics;
        let margin_mm = 15.0 * size;
        let mut z = uniform(rng, self.config.distance_mm);
        let (w, h) = (f64::from(k.width) - 1.0, f64::from(k.height) - 1.0);
        for _ in 0..60 {
            let mut b = [
                f64::NEG_INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::INFINITY,
            ];
            let mut in_front = true;
            for j in rel {
                let zj = z + j.z;
                if zj < 100.0 {
                    in_front = false;
                    break;
                }
                let mu = k.fx * margin_mm / zj + self.config.margin_px;
                let mv = k.fy * margin_mm / zj + self.config.margin_px;
                b[0] = b[0].max((mu - k.cx) * zj / k.fx - j.x);
                b[1] = b[1].min((w - mu - k.cx) * zj / k.fx - j.x);
                b[2] = b[2].max((mv - k.cy) * zj / k.fy - j.y);
                b[3] = b[3].min((h - mv - k.cy) * zj / k.fy - j.y);
            }
            if in_front && b[0] <= b[1] && b[2] <= b[3] {
                return Vector3::new(uniform(rng, (b[0], b[1])), uniform(rng, (b[2], b[3])), z);
            }
            z *= 1.06;
        }
        Vector3::new(0.0, 0.0, z)
    }
}

/// The random parts of a view: in-plane angle γ and two tilts (front views: about the image
/// x and y axes; egocentric: pitch away from the camera and roll about the fingers).
#[derive(Debug, Clone, Copy)]
struct ViewDraw {
    view: ViewKind,
    gamma: f64,
    alpha: f64,
    beta: f64,
}

impl ViewDraw {
    /// Hand-base → camera rotation.
    fn rotation(&self) -> Rotation3<f64> {
        let rx = |a: f64| Rotation3::from_axis_angle(&Vector3::x_axis(), a);
        let ry = |a: f64| Rotation3::from_axis_angle(&Vector3::y_axis(), a);
        let rz = |a: f64| Rotation3::from_axis_angle(&Vector3::z_axis(), a);
        match self.view {
            // b_r = 0 shows the palm, fingers to the right, thumb down.
            ViewKind::PalmFront => rz(self.gamma) * rx(self.alpha) * ry(self.beta),
            ViewKind::BackFront => rz(self.gamma) * rx(self.alpha) * ry(self.beta) * rx(PI),
            ViewKind::Egocentric => {
                // Back toward the camera, fingers up (−y), thumb to the image's left; then the
                // fingers pitch away from the camera.
                let back_up = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
                    -Vector3::y(),
                    -Vector3::x(),
                    -Vector3::z(),
                ]));
                rz(self.gamma) * rx(-self.alpha) * back_up * rx(self.beta)
            }
        }
    }
}

/// Thumb target for "over the middle phalanx of `f`": the phalanx's midpoint moved outward
/// (away from the palm) by the two radii.
fn over_target(j: &Joints, f: Finger, dims: &HandDimensions) -> Vector3<f64> {
    let c = f.chain_joints();
    let (pip, dip) = (j[c[0].index()], j[c[1].index()]);
    let mid = (pip + dip) * 0.5;
    let bone = (dip - pip).normalize();
    let out = mid - j[Joint::MMCP.index()];
    let mut n = out - bone * out.dot(&bone);
    if n.norm() < 1e-6 {
        n = -Vector3::z();
    }
    let gap = dims.bone_radius_mm[f.index()][1] + dims.bone_radius_mm[0][2];
    mid + n.normalize() * gap
}

fn contact_target(j: &Joints, f: Finger, dims: &HandDimensions) -> Vector3<f64> {
    let tip = j[f.chain_joints()[2].index()];
    let d = j[Joint::TTIP.index()] - tip;
    let dir = if d.norm() > 1e-6 {
        d.normalize()
    } else {
        -Vector3::z()
    };
    let gap = CONTACT_SHARE * (dims.bone_radius_mm[f.index()][2] + dims.bone_radius_mm[0][2]);
    tip + dir * gap
}

/// The thumb tip's target of the wide prior's thumb kinds ([`ThumbSpec::refit_each_frame`]):
/// `scale` multiplies the typical hand's distances (the hand's size, an object's).
fn wide_thumb_target(
    j: &Joints,
    thumb: ThumbSpec,
    dims: &HandDimensions,
    scale: f64,
) -> Vector3<f64> {
    let ttip = j[Joint::TTIP.index()];
    let toward_thumb = |p: Vector3<f64>| {
        let d = ttip - p;
        if d.norm() > 1e-6 {
            d.normalize()
        } else {
            -Vector3::z()
        }
    };
    let centroid = |fs: &[Finger]| {
        fs.iter()
            .fold(Vector3::zeros(), |a, f| a + j[f.chain_joints()[2].index()])
            / fs.len() as f64
    };
    // The hand's axes from its joints: toward the fingers, toward the thumb, out of the palm.
    let distal = (j[Joint::MMCP.index()] - j[Joint::W.index()]).normalize();
    let radial = (j[Joint::IMCP.index()] - j[Joint::PMCP.index()]).normalize();
    let palmar = radial.cross(&distal).normalize();
    let thumb_pad = dims.bone_radius_mm[0][2];
    match thumb {
        ThumbSpec::Pads(fs) => {
            let c = centroid(fs);
            let r = fs
                .iter()
                .map(|f| dims.bone_radius_mm[f.index()][2])
                .sum::<f64>()
                / fs.len() as f64;
            c + toward_thumb(c) * (CONTACT_SHARE * (r + thumb_pad))
        }
        ThumbSpec::Opposed(fs, gap_mm) => {
            let c = centroid(fs);
            c + toward_thumb(c) * (gap_mm * scale)
        }
        ThumbSpec::Side(f, k) => {
            let c = f.chain_joints();
            let base = j[f.base_joint().index()];
            let points = [base, j[c[0].index()], j[c[1].index()], j[c[2].index()]];
            let mid = (points[k] + points[k + 1]) * 0.5;
            let r = dims.bone_radius_mm[f.index()][k] + thumb_pad;
            mid + radial * (CONTACT_SHARE * r)
        }
        ThumbSpec::Beside(f, [d, r, p]) => {
            j[f.chain_joints()[2].index()] + (distal * d + radial * r + palmar * p) * scale
        }
        ThumbSpec::Palm => {
            let base = (j[Joint::RMCP.index()] + j[Joint::PMCP.index()]) * 0.5;
            base - distal * (15.0 * scale)
                + palmar * (CONTACT_SHARE * (dims.palm_half_thickness_mm + thumb_pad))
        }
        _ => ttip,
    }
}

fn fit_contact(
    model: &HandModel,
    limits: &JointLimits,
    params: &mut HandParams,
    f: Finger,
    dims: &HandDimensions,
    prior: &[f64; 5],
    iterations: usize,
) {
    fit_thumb(
        model,
        limits,
        params,
        |j| contact_target(j, f, dims),
        prior,
        50.0,
        iterations,
    );
}

/// The thumb angles of a gesture on the typical hand with the gesture's mean finger pose.
fn solve_thumb_template(model: &HandModel, limits: &JointLimits, g: Gesture) -> [f64; 5] {
    let spec = gesture_spec(g);
    let deg = |a: [f64; 5]| a.map(f64::to_radians);
    let start = match spec.thumb {
        ThumbSpec::Fixed(a) => return deg(a),
        ThumbSpec::Random => {
            return RELAXED_THUMB_BOX_DEG.map(|(lo, hi)| (0.5 * (lo + hi)).to_radians())
        }
        ThumbSpec::Over(_) => deg(spec
            .thumb_prior_deg
            .unwrap_or([15.0, 40.0, 0.0, 35.0, 30.0])),
        ThumbSpec::Contact(_) => deg(spec.thumb_prior_deg.unwrap_or([0.0, 35.0, 0.0, 30.0, 30.0])),
        ThumbSpec::Up => deg([-10.0, 0.0, 0.0, 0.0, 0.0]),
        ThumbSpec::Pads(_)
        | ThumbSpec::Opposed(..)
        | ThumbSpec::Side(..)
        | ThumbSpec::Beside(..)
        | ThumbSpec::Palm => deg(spec.thumb_prior_deg.unwrap_or([0.0, 35.0, 0.0, 30.0, 30.0])),
    };
    let shape = HandShape::typical_adult();
    let dims = HandDimensions::typical_adult();
    let mut p = HandParams::from_parts(&shape, &HandPose::default());
    // The gesture's mean finger pose.
    let mut a = [0.0; N_ANGLES];
    finger_angles(&spec, None::<&mut SynthRng>, &mut a);
    a[..5].copy_from_slice(&start);
    clamp_angles(limits, &mut a);
    p.angles_mut().copy_from_slice(&a);
    match spec.thumb {
        ThumbSpec::Over(f) => fit_thumb(
            model,
            limits,
            &mut p,
            |j| over_target(j, f, &dims),
            &start,
            50.0,
            60,
        ),
        ThumbSpec::Contact(f) => {
            fit_contact(model, limits, &mut p, f, &dims, &start, 60);
        }
        ThumbSpec::Up => {
            let length: f64 = (0..3).map(|k| shape.bone(Finger::Thumb, k)).sum();
            let dir = Vector3::new(0.2, 1.0, 0.15).normalize();
            fit_thumb(
                model,
                limits,
                &mut p,
                |j| j[Joint::TMCP.index()] + dir * (0.97 * length),
                &start,
                50.0,
                60,
            );
        }
        t if t.refit_each_frame() => fit_thumb(
            model,
            limits,
            &mut p,
            |j| wide_thumb_target(j, t, &dims, 1.0),
            &start,
            50.0,
            60,
        ),
        _ => {}
    }
    std::array::from_fn(|k| p.0[angle_index(Finger::Thumb, k)])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn another_view_of_a_hand_keeps_its_shape_and_angles_and_keeps_it_in_the_image() {
        let k = Intrinsics::NYU;
        let s = FrameSampler::new(SamplerConfig::new(k)).unwrap();
        for i in 0..50 {
            let hand = s.sample(3, i % 5, 0, u64::from(i)).params;
            let (p, _) = s.reviewed(&hand, 3, 0, u64::from(i));
            assert_eq!(p.0[6..], hand.0[6..], "shape and angles kept");
            assert_ne!(p.0[..6], hand.0[..6], "a view of its own");
            assert_eq!(
                s.reviewed(&hand, 3, 0, u64::from(i)).0 .0,
                p.0,
                "the same draw"
            );
            for j in s.model().fkine(&p).iter() {
                let (u, v) = (k.fx * j.x / j.z + k.cx, k.fy * j.y / j.z + k.cy);
                assert!(j.z > 100.0, "{j:?}");
                assert!((0.0..f64::from(k.width)).contains(&u), "u {u}");
                assert!((0.0..f64::from(k.height)).contains(&v), "v {v}");
            }
        }
    }

    #[test]
    fn contact_gestures_bring_the_thumb_to_the_index_tip() {
        let s = FrameSampler::new(SamplerConfig::new(Intrinsics::NYU)).unwrap();
        let mut sum = 0.0;
        let mut n = 0;
        for i in 0..200 {
            let h = s.sample(1, i % 7, 3, u64::from(i));
            if h.gesture == Gesture::Pinch || h.gesture == Gesture::Ok {
                let j = s.model().fkine(&h.params);
                sum += (j[Joint::TTIP.index()] - j[Joint::ITIP.index()]).norm();
                n += 1;
            }
        }
        assert!(n > 10);
        let mean = sum / n as f64;
        // The pads touch: tip joints about 14 mm apart, not the 100+ mm of an open hand.
        assert!(mean < 30.0, "mean thumb–index tip distance {mean:.1} mm");
    }

    #[test]
    fn fist_thumb_lies_near_the_middle_finger() {
        let s = FrameSampler::new(SamplerConfig::new(Intrinsics::NYU)).unwrap();
        let spec = gesture_spec(Gesture::Fist);
        let mut a = [0.0; N_ANGLES];
        finger_angles(&spec, None::<&mut SynthRng>, &mut a);
        a[..5].copy_from_slice(&s.thumb_template(Gesture::Fist));
        let mut p = HandParams::from_parts(&HandShape::typical_adult(), &HandPose::default());
        p.angles_mut().copy_from_slice(&a);
        let j = s.model().fkine(&p);
        let target = over_target(&j, Finger::Middle, &HandDimensions::typical_adult());
        let d = (j[Joint::TTIP.index()] - target).norm();
        assert!(d < 15.0, "thumb tip {d:.1} mm from its fist target");
    }
}
