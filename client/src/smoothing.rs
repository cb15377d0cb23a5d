//! Smoothing and prediction of joints for rendering: the One Euro filter (Casiez, Roussel &
//! Vogel, "1€ Filter: A Simple Speed-based Low-pass Filter for Noisy Input in Interactive
//! Systems", CHI 2012) and a pose at any requested time (interpolated between results, or
//! extrapolated forward), like OpenXR's locate-at-time.
//!
//! The One Euro filter is a first-order low-pass whose cutoff rises with the speed: a hand
//! held still is smoothed hard (little jitter), a moving one lightly (little lag). Per
//! coordinate, with Tₑ the time since the last sample:
//! `α(f) = 1 / (1 + 1/(2π f Tₑ))`, the speed `ẋ` low-passed at `d_cutoff_hz`, the cutoff
//! `f = min_cutoff_hz + beta · |ẋ|`, and `x̂ = α(f) x + (1 − α(f)) x̂₋₁`.

use kinehand_proto::{WireJoints, NUM_JOINTS};

/// The One Euro filter's settings. Units: the joints are millimetres, so `beta` is per
/// (mm/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OneEuro {
    /// Cutoff of a still hand, Hz: lower is smoother and slower.
    pub min_cutoff_hz: f64,
    /// How fast the cutoff rises with the speed, Hz per (mm/s).
    pub beta: f64,
    /// Cutoff of the speed estimate, Hz.
    pub d_cutoff_hz: f64,
    /// A gap longer than this between two samples (s) starts the filter again (the hand was
    /// lost: its old state would drag the new pose).
    pub reset_after_s: f64,
}

impl Default for OneEuro {
    /// Settings chosen on synthetic motion with sensor noise at 90 FPS (motion seed 0) and
    /// measured on other motion (docs/SMOOTHING.md).
    fn default() -> Self {
        OneEuro {
            min_cutoff_hz: 1.0,
            beta: 0.1,
            d_cutoff_hz: 1.0,
            reset_after_s: 0.5,
        }
    }
}

fn alpha(cutoff_hz: f64, dt_s: f64) -> f64 {
    let tau = 1.0 / (2.0 * std::f64::consts::PI * cutoff_hz.max(1e-9));
    1.0 / (1.0 + tau / dt_s)
}

/// The state of one coordinate: the filtered value, the last raw one (the speed comes from
/// raw differences, as in the paper's reference code) and the filtered speed.
#[derive(Debug, Clone, Copy, Default)]
struct Coordinate {
    x: f64,
    raw: f64,
    dx: f64,
}

/// A One Euro filter over the 21 joints (63 coordinates), keyed by capture time.
#[derive(Debug, Clone)]
pub struct JointFilter {
    settings: OneEuro,
    state: [Coordinate; NUM_JOINTS * 3],
    last_ns: Option<u64>,
}

impl JointFilter {
    pub fn new(settings: OneEuro) -> Self {
        JointFilter {
            settings,
            state: [Coordinate::default(); NUM_JOINTS * 3],
            last_ns: None,
        }
    }

    /// Forgets the past: the next sample passes through unchanged.
    pub fn reset(&mut self) {
        self.last_ns = None;
    }

    /// Filters the joints captured at `t_ns` (`CLOCK_MONOTONIC`). A sample not newer than the
    /// last one gives the last output again.
    pub fn filter(&mut self, t_ns: u64, joints: &WireJoints) -> WireJoints {
        let dt = match self.last_ns {
            Some(last) if t_ns <= last => return self.current(),
            Some(last) => (t_ns - last) as f64 * 1e-9,
            None => f64::INFINITY,
        };
        let fresh = !dt.is_finite() || dt > self.settings.reset_after_s;
        let s = self.settings;
        for (c, &v) in self.state.iter_mut().zip(joints.iter().flatten()) {
            let v = f64::from(v);
            if fresh || !v.is_finite() || !c.x.is_finite() {
                *c = Coordinate {
                    x: v,
                    raw: v,
                    dx: 0.0,
                };
                continue;
            }
            let dx = (v - c.raw) / dt;
            c.raw = v;
            let a_d = alpha(s.d_cutoff_hz, dt);
            c.dx = a_d * dx + (1.0 - a_d) * c.dx;
            let a = alpha(s.min_cutoff_hz + s.beta * c.dx.abs(), dt);
            c.x = a * v + (1.0 - a) * c.x;
        }
        self.last_ns = Some(t_ns);
        self.current()
    }

    /// The last filtered joints (zeros before the first sample).
    pub fn current(&self) -> WireJoints {
        let mut out = [[0.0f32; 3]; NUM_JOINTS];
        for (o, c) in out.iter_mut().flatten().zip(&self.state) {
            *o = c.x as f32;
        }
        out
    }

    /// The filter's speed estimate per coordinate, mm/s (low-passed at `d_cutoff_hz`).
    pub fn velocity(&self) -> [[f32; 3]; NUM_JOINTS] {
        let mut out = [[0.0f32; 3]; NUM_JOINTS];
        for (o, c) in out.iter_mut().flatten().zip(&self.state) {
            *o = c.dx as f32;
        }
        out
    }
}

/// Poses at any time from the results so far: between the last two results it interpolates
/// linearly (by capture time); after the last one it extrapolates with the last velocity, at
/// most `max_ahead_s` ahead (beyond that it holds the pose there); before the last two it gives
/// the older one.
///
/// The velocity is the One Euro filter's speed estimate when a filter is set (smooth), else
/// the difference of the last two results (noisy).
#[derive(Debug, Clone)]
pub struct PosePredictor {
    filter: Option<JointFilter>,
    /// (capture ns, joints) of the newest two poses, newest last.
    poses: [Option<(u64, WireJoints)>; 2],
    velocity: [[f32; 3]; NUM_JOINTS],
    /// How far ahead extrapolation goes, s.
    pub max_ahead_s: f64,
}

impl PosePredictor {
    /// A predictor on raw poses (`None`) or on One Euro filtered ones.
    pub fn new(filter: Option<OneEuro>) -> Self {
        PosePredictor {
            filter: filter.map(JointFilter::new),
            poses: [None, None],
            velocity: [[0.0; 3]; NUM_JOINTS],
            max_ahead_s: 0.05,
        }
    }

    /// Forgets every pose (a new hand).
    pub fn reset(&mut self) {
        self.poses = [None, None];
        if let Some(f) = &mut self.filter {
            f.reset();
        }
    }

    /// Adds the pose captured at `t_ns`; an older or repeated time is ignored.
    pub fn push(&mut self, t_ns: u64, joints: &WireJoints) {
        if let Some((last, _)) = self.poses[1] {
            if t_ns <= last {
                return;
            }
        }
        let gap_reset = self.poses[1].is_some_and(|(last, _)| {
            let reset_s = self
                .filter
                .as_ref()
                .map_or(0.5, |f| f.settings.reset_after_s);
            (t_ns - last) as f64 * 1e-9 > reset_s
        });
        if gap_reset {
            self.poses = [None, None];
        }
        let pose = match &mut self.filter {
            Some(f) => f.filter(t_ns, joints),
            None => *joints,
        };
        self.poses = [self.poses[1], Some((t_ns, pose))];
        self.velocity = match (&self.filter, self.poses) {
            (Some(f), _) => f.velocity(),
            (None, [Some((t0, a)), Some((t1, b))]) => {
                let dt = (t1 - t0) as f64 * 1e-9;
                let mut v = [[0.0f32; 3]; NUM_JOINTS];
                for ((v, a), b) in v
                    .iter_mut()
                    .flatten()
                    .zip(a.iter().flatten())
                    .zip(b.iter().flatten())
                {
                    *v = ((f64::from(*b) - f64::from(*a)) / dt) as f32;
                }
                v
            }
            _ => [[0.0; 3]; NUM_JOINTS],
        };
    }

    /// The newest pose and its capture time.
    pub fn latest(&self) -> Option<(u64, WireJoints)> {
        self.poses[1]
    }

    /// The pose at `t_ns` (`CLOCK_MONOTONIC`), `None` before any pose.
    pub fn pose_at(&self, t_ns: u64) -> Option<WireJoints> {
        let (t1, last) = self.poses[1]?;
        if t_ns >= t1 {
            let ahead = ((t_ns - t1) as f64 * 1e-9).min(self.max_ahead_s);
            let mut out = last;
            for (o, v) in out.iter_mut().flatten().zip(self.velocity.iter().flatten()) {
                *o += (f64::from(*v) * ahead) as f32;
            }
            return Some(out);
        }
        let Some((t0, prev)) = self.poses[0] else {
            return Some(last);
        };
        if t_ns <= t0 {
            return Some(prev);
        }
        let w = (t_ns - t0) as f64 / (t1 - t0) as f64;
        let mut out = prev;
        for (o, b) in out.iter_mut().flatten().zip(last.iter().flatten()) {
            *o = (f64::from(*o) + w * (f64::from(*b) - f64::from(*o))) as f32;
        }
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn joints(v: f32) -> WireJoints {
        [[v, 2.0 * v, 500.0 + v]; NUM_JOINTS]
    }

    const MS: u64 = 1_000_000;

    #[test]
    fn the_first_sample_passes_and_a_constant_stays_constant() {
        let mut f = JointFilter::new(OneEuro::default());
        assert_eq!(f.filter(10 * MS, &joints(3.0)), joints(3.0));
        for k in 1..50 {
            assert_eq!(f.filter((10 + 11 * k) * MS, &joints(3.0)), joints(3.0));
        }
    }

    #[test]
    fn a_step_is_followed_faster_with_a_higher_beta() {
        let step = |beta: f64| {
            let mut f = JointFilter::new(OneEuro {
                beta,
                ..OneEuro::default()
            });
            f.filter(0, &joints(0.0));
            let mut out = 0.0;
            for k in 1..=5 {
                out = f.filter(k * 11 * MS, &joints(100.0))[0][0];
            }
            out
        };
        let (slow, fast) = (step(0.0), step(0.05));
        assert!(slow > 0.0 && slow < fast && fast < 100.0, "{slow} {fast}");
        // beta 0: a plain low-pass at 1 Hz; after five 11 ms steps 1 − (1 − α)⁵ of the step.
        let a = alpha(1.0, 0.011);
        let expect = 100.0 * (1.0 - (1.0 - a).powi(5));
        assert!(
            (f64::from(slow) - expect).abs() < 1e-3,
            "{slow} vs {expect}"
        );
    }

    #[test]
    fn a_long_gap_or_an_old_sample_does_not_smear() {
        let mut f = JointFilter::new(OneEuro::default());
        f.filter(0, &joints(0.0));
        f.filter(11 * MS, &joints(5.0));
        let held = f.current();
        assert_eq!(
            f.filter(5 * MS, &joints(90.0)),
            held,
            "older sample ignored"
        );
        // Over 0.5 s later: a new hand, taken as it is.
        assert_eq!(f.filter(600 * MS, &joints(90.0)), joints(90.0));
    }

    #[test]
    fn pose_at_interpolates_and_extrapolates_a_linear_motion_exactly_without_a_filter() {
        let mut p = PosePredictor::new(None);
        assert_eq!(p.pose_at(0), None);
        p.push(100 * MS, &joints(10.0));
        assert_eq!(p.pose_at(50 * MS), Some(joints(10.0)), "one pose: held");
        assert_eq!(p.pose_at(120 * MS), Some(joints(10.0)), "no velocity yet");
        p.push(110 * MS, &joints(20.0)); // 1 mm per ms
        assert_eq!(p.pose_at(105 * MS), Some(joints(15.0)));
        assert_eq!(
            p.pose_at(90 * MS),
            Some(joints(10.0)),
            "before both: the older"
        );
        assert_eq!(p.pose_at(130 * MS), Some(joints(40.0)), "20 ms ahead");
        // At most 50 ms ahead.
        assert_eq!(p.pose_at(400 * MS), Some(joints(70.0)));
        // A repeated time changes nothing.
        p.push(110 * MS, &joints(99.0));
        assert_eq!(p.latest(), Some((110 * MS, joints(20.0))));
    }

    #[test]
    fn a_filtered_predictor_leads_a_steady_motion_by_its_velocity() {
        let mut p = PosePredictor::new(Some(OneEuro::default()));
        // 0.5 mm/ms = 500 mm/s for 2 s at 100 Hz: the filter's speed settles at 500 mm/s.
        for k in 0..200u64 {
            p.push(k * 10 * MS, &joints(0.5 * (10 * k) as f32));
        }
        let (t, now) = p.latest().unwrap();
        let ahead = p.pose_at(t + 20 * MS).unwrap();
        let lead = ahead[0][0] - now[0][0];
        assert!(
            (lead - 10.0).abs() < 0.2,
            "20 ms at 500 mm/s is 10 mm, got {lead}"
        );
    }
}
