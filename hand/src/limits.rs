//! Joint-angle limits θ_low, θ_up for the 25 angles, the physical-constraint loss
//! L_constr (paper eq. 6) and the violation statistics of the paper's Table II.
//!
//! Signs follow [`crate::dh`]: flexion > 0 toward the palm, abduction > 0 toward the thumb,
//! twist by the right-hand rule about the finger's rest direction.
//!
//! Sources for the ranges:
//! - [LWH00] J. Lin, Y. Wu, T. Huang, "Modeling the constraints of human hand motion",
//!   Workshop on Human Motion 2000: MCP flexion 0..90°, PIP 0..110°, DIP 0..90°, MCP
//!   abduction −15..15°.
//! - [HUM90] M. C. Hume et al., "Functional range of motion of the joints of the hand",
//!   J. Hand Surg. 15A, 1990: active thumb MCP flexion about 56°, thumb IP about 73°.
//! - [TPT16] A. Tkach, M. Pauly, A. Tagliasacchi, "Sphere-meshes for real-time hand modeling
//!   and tracking", SIGGRAPH Asia 2016 (hmodel, public code): MCP flexion about −74..92°,
//!   PIP/DIP −6..115°, index abduction about −17..20°.
//!
//! Where the sources differ we take the wider active range with the passive hyperextension
//! hmodel allows; the twist band is kinehand's own choice (the axial rotation that lets
//! flexed fingers converge), see each entry's `source`.

use crate::joints::Finger;
use crate::params::N_ANGLES;

/// Limits of one angle, radians.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AngleLimit {
    pub name: &'static str,
    pub low_rad: f64,
    pub up_rad: f64,
    pub source: &'static str,
}

const fn deg(d: f64) -> f64 {
    d * std::f64::consts::PI / 180.0
}

const fn lim(name: &'static str, low: f64, up: f64, source: &'static str) -> AngleLimit {
    AngleLimit {
        name,
        low_rad: deg(low),
        up_rad: deg(up),
        source,
    }
}

/// The 25 limits in Λ order (T, I, M, R, P; 5 each in DH order).
pub const LIMITS: [AngleLimit; N_ANGLES] = [
    lim(
        "T CMC abduction",
        -40.0,
        40.0,
        "HUM90/TPT16 thumb ranges of similar size",
    ),
    lim(
        "T CMC flexion",
        -30.0,
        60.0,
        "HUM90/TPT16 thumb ranges of similar size",
    ),
    lim("T MCP abduction", -20.0, 20.0, "LWH00 abduction band"),
    lim(
        "T MCP flexion",
        -20.0,
        70.0,
        "HUM90 56° active + TPT16 hyperextension",
    ),
    lim(
        "T IP flexion",
        -20.0,
        90.0,
        "HUM90 73° active + hyperextension",
    ),
    lim(
        "I MCP abduction",
        -20.0,
        25.0,
        "LWH00 ±15° + TPT16 −17..20° about natural splay",
    ),
    lim("I MCP twist", -20.0, 20.0, "kinehand choice"),
    lim(
        "I MCP flexion",
        -30.0,
        92.0,
        "LWH00 0..90° + TPT16 92° and hyperextension",
    ),
    lim("I PIP flexion", -6.0, 115.0, "TPT16"),
    lim("I DIP flexion", -6.0, 100.0, "LWH00 90° / TPT16 115°"),
    lim("M MCP abduction", -20.0, 20.0, "LWH00 ±15° + margin"),
    lim("M MCP twist", -20.0, 20.0, "kinehand choice"),
    lim(
        "M MCP flexion",
        -30.0,
        92.0,
        "LWH00 0..90° + TPT16 92° and hyperextension",
    ),
    lim("M PIP flexion", -6.0, 115.0, "TPT16"),
    lim("M DIP flexion", -6.0, 100.0, "LWH00 90° / TPT16 115°"),
    lim(
        "R MCP abduction",
        -25.0,
        15.0,
        "LWH00 ±15° toward the ulnar side",
    ),
    lim("R MCP twist", -20.0, 20.0, "kinehand choice"),
    lim(
        "R MCP flexion",
        -30.0,
        92.0,
        "LWH00 0..90° + TPT16 92° and hyperextension",
    ),
    lim("R PIP flexion", -6.0, 115.0, "TPT16"),
    lim("R DIP flexion", -6.0, 100.0, "LWH00 90° / TPT16 115°"),
    lim(
        "P MCP abduction",
        -35.0,
        15.0,
        "LWH00 ±15° + the pinky's wider abduction",
    ),
    lim("P MCP twist", -20.0, 20.0, "kinehand choice"),
    lim(
        "P MCP flexion",
        -30.0,
        92.0,
        "LWH00 0..90° + TPT16 92° and hyperextension",
    ),
    lim("P PIP flexion", -6.0, 115.0, "TPT16"),
    lim("P DIP flexion", -6.0, 100.0, "LWH00 90° / TPT16 115°"),
];

/// The limits as arrays.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    pub low_rad: [f64; N_ANGLES],
    pub up_rad: [f64; N_ANGLES],
}

impl Default for JointLimits {
    fn default() -> Self {
        JointLimits {
            low_rad: LIMITS.map(|l| l.low_rad),
            up_rad: LIMITS.map(|l| l.up_rad),
        }
    }
}

impl JointLimits {
    /// Index of angle `n` of a finger within the 25 angles.
    pub fn slot(finger: Finger, n: usize) -> usize {
        5 * finger.index() + n
    }

    pub fn clamp(&self, i: usize, value: f64) -> f64 {
        value.clamp(self.low_rad[i], self.up_rad[i])
    }

    /// How far angle `i` lies outside its limits (0 inside), radians.
    pub fn violation(&self, i: usize, value: f64) -> f64 {
        if value < self.low_rad[i] {
            self.low_rad[i] - value
        } else if value > self.up_rad[i] {
            value - self.up_rad[i]
        } else {
            0.0
        }
    }

    /// L_constr of one hand: ‖min(θ − θ_low, 0)‖² + ‖max(θ − θ_up, 0)‖² (rad²).
    pub fn l_constr(&self, angles: &[f64]) -> f64 {
        assert_eq!(angles.len(), N_ANGLES, "L_constr needs the 25 angles");
        angles
            .iter()
            .enumerate()
            .map(|(i, &a)| self.violation(i, a).powi(2))
            .sum()
    }

    /// L_constr summed over a batch of hands (`angles.len()` = 25 · B).
    pub fn l_constr_batch(&self, angles: &[f64]) -> f64 {
        angles
            .chunks_exact(N_ANGLES)
            .map(|a| self.l_constr(a))
            .sum()
    }
}

/// Accumulates the Table II statistics over hands.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ViolationStats {
    pub hands: usize,
    pub hands_violating: usize,
    pub angles: usize,
    pub angles_violating: usize,
    pub violation_sum_rad: f64,
}

impl ViolationStats {
    pub fn add(&mut self, limits: &JointLimits, angles: &[f64]) {
        assert_eq!(
            angles.len(),
            N_ANGLES,
            "violation statistics need the 25 angles"
        );
        let mut any = false;
        for (i, &a) in angles.iter().enumerate() {
            let v = limits.violation(i, a);
            self.angles += 1;
            if v > 0.0 {
                any = true;
                self.angles_violating += 1;
                self.violation_sum_rad += v;
            }
        }
        self.hands += 1;
        if any {
            self.hands_violating += 1;
        }
    }

    pub fn merge(&mut self, other: &ViolationStats) {
        self.hands += other.hands;
        self.hands_violating += other.hands_violating;
        self.angles += other.angles;
        self.angles_violating += other.angles_violating;
        self.violation_sum_rad += other.violation_sum_rad;
    }

    /// Share of angles outside the limits, percent ("violated joint limits").
    pub fn violated_percent(&self) -> f64 {
        percent(self.angles_violating, self.angles)
    }

    /// Share of hands with at least one angle outside the limits, percent.
    pub fn hands_violating_percent(&self) -> f64 {
        percent(self.hands_violating, self.hands)
    }

    /// Mean violation where violated, degrees.
    pub fn mean_violation_when_violated_deg(&self) -> f64 {
        if self.angles_violating == 0 {
            0.0
        } else {
            self.violation_sum_rad.to_degrees() / self.angles_violating as f64
        }
    }

    /// Mean violation over all angles, degrees.
    pub fn mean_violation_deg(&self) -> f64 {
        if self.angles == 0 {
            0.0
        } else {
            self.violation_sum_rad.to_degrees() / self.angles as f64
        }
    }
}

fn percent(n: usize, d: usize) -> f64 {
    if d == 0 {
        0.0
    } else {
        100.0 * n as f64 / d as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_limit_is_an_interval_around_the_rest_pose() {
        for l in LIMITS {
            assert!(l.low_rad < 0.0 && l.up_rad > 0.0, "{}", l.name);
        }
    }

    #[test]
    fn l_constr_squares_the_distance_outside_the_limits() {
        let lim = JointLimits::default();
        let mut a = [0.0; N_ANGLES];
        assert_eq!(lim.l_constr(&a), 0.0);
        // PIP of the index 0.1 rad beyond its upper limit, DIP of the pinky 0.2 rad below.
        let pip = JointLimits::slot(Finger::Index, 3);
        let dip = JointLimits::slot(Finger::Pinky, 4);
        a[pip] = lim.up_rad[pip] + 0.1;
        a[dip] = lim.low_rad[dip] - 0.2;
        let expected = 0.1f64.powi(2) + 0.2f64.powi(2);
        assert!((lim.l_constr(&a) - expected).abs() < 1e-12);
        let mut batch = a.to_vec();
        batch.extend_from_slice(&a);
        assert!((lim.l_constr_batch(&batch) - 2.0 * expected).abs() < 1e-12);
    }

    #[test]
    fn violation_statistics_match_a_hand_count() {
        let lim = JointLimits::default();
        let mut stats = ViolationStats::default();
        let inside = [0.0; N_ANGLES];
        let mut outside = [0.0; N_ANGLES];
        let i = JointLimits::slot(Finger::Middle, 2);
        outside[i] = lim.up_rad[i] + 10f64.to_radians();
        let j = JointLimits::slot(Finger::Thumb, 0);
        outside[j] = lim.low_rad[j] - 20f64.to_radians();
        stats.add(&lim, &inside);
        stats.add(&lim, &outside);
        assert_eq!(stats.hands, 2);
        assert_eq!(stats.hands_violating, 1);
        assert_eq!(stats.angles, 50);
        assert_eq!(stats.angles_violating, 2);
        assert!((stats.violated_percent() - 4.0).abs() < 1e-12);
        assert!((stats.hands_violating_percent() - 50.0).abs() < 1e-12);
        assert!((stats.mean_violation_when_violated_deg() - 15.0).abs() < 1e-9);
        assert!((stats.mean_violation_deg() - 30.0 / 50.0).abs() < 1e-9);
    }
}
