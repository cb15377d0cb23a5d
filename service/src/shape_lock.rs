//! Per-user shape lock-in (docs/DESIGN.md §5, "Shape lock-in"): the cascade estimates the
//! hand anew every frame, so bone lengths that are one person's wobble from frame to frame.
//! After `lock-shape-after` confident frames of a hand, its shape is fixed to the
//! per-parameter median of those frames' shapes, and every later frame of that hand is re-posed
//! with it:
//! - `ik` (the default): the shapes are measured from the cascade's 21 joints
//!   (`shape_from_joints`), and each frame's pose is fitted to its joints with the locked shape
//!   held (a few Levenberg–Marquardt steps from the stream's last fit, a full fit from a rigid
//!   start when there is none);
//! - `fkine`: the shapes are the regressed Λ[6..36], and each frame keeps its regressed pose
//!   with the locked shape. Measured worse by far: the network's Λ splits shape and pose in ways
//!   that only hold together (bones of negative length with angles turned to match), so a
//!   median shape does not fit another frame's pose.
//!
//! A hand not seen for [`NEW_HAND_AFTER_NS`] is a new hand and starts again; a stored shape (a
//! known user) is locked from the start and after every restart.

use std::sync::{Arc, Mutex};

use kinehand_hand::params::{HandPose, HandShape, N_SHAPE};
use serde::{Deserialize, Serialize};

/// A hand whose last pose is older than this (capture to capture) is taken for a new hand:
/// it may be someone else's, so its shape is collected again.
pub const NEW_HAND_AFTER_NS: u64 = 500_000_000;

/// How a locked shape is applied to a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum LockRefine {
    /// The median of the regressed shapes, FKINE of each frame's regressed pose with it.
    Fkine,
    /// The median of the shapes measured from the cascade's joints; each frame's pose fitted
    /// to its joints with that shape held.
    #[default]
    Ik,
}

/// One stream's lock-in state.
#[derive(Debug)]
pub(crate) struct ShapeLock {
    /// Confident shapes collected so far (capacity: the lock-in count, so no allocation per
    /// frame).
    samples: Vec<[f64; N_SHAPE]>,
    after: usize,
    locked: Option<HandShape>,
    /// A known user's shape: locked from the start and again after every new hand.
    stored: Option<HandShape>,
    last_pose_ns: Option<u64>,
    /// The newest pose fitted with the locked shape and its capture time (the warm start of
    /// the next fit).
    last_fit: Option<(u64, HandPose)>,
}

/// The lock-in states of all streams, [`MAX_HANDS`](crate::hands::MAX_HANDS) per stream (a
/// hand's lock slot), shared by the workers.
pub(crate) type ShapeLocks = Arc<Vec<Mutex<ShapeLock>>>;

impl ShapeLock {
    /// Lock-in after `after` confident frames (0: never, unless `stored` is given).
    pub fn new(after: usize, stored: Option<HandShape>) -> Self {
        ShapeLock {
            samples: Vec::with_capacity(after),
            after,
            locked: stored,
            stored,
            last_pose_ns: None,
            last_fit: None,
        }
    }

    /// Starts again for a new hand (a new hand id takes this slot): the stored shape or
    /// nothing.
    pub fn restart(&mut self) {
        self.samples.clear();
        self.locked = self.stored;
        self.last_pose_ns = None;
        self.last_fit = None;
    }

    /// The shape locked for this hand, if any.
    #[cfg(test)]
    pub fn locked(&self) -> Option<&HandShape> {
        self.locked.as_ref()
    }

    /// Notes a pose of this stream captured at `capture_ns` with its regressed `shape`, and
    /// returns the shape to use for it: the locked one, or `None` (its own). A frame counts
    /// toward the lock when it is `confident`. Frames may come out of order (several
    /// workers); only a pose newer than the last by [`NEW_HAND_AFTER_NS`] restarts.
    pub fn observe(
        &mut self,
        capture_ns: u64,
        shape: &HandShape,
        confident: bool,
    ) -> Option<HandShape> {
        if let Some(last) = self.last_pose_ns {
            if capture_ns > last.saturating_add(NEW_HAND_AFTER_NS) {
                self.samples.clear();
                self.locked = self.stored;
                self.last_fit = None;
            }
        }
        self.last_pose_ns = Some(self.last_pose_ns.map_or(capture_ns, |l| l.max(capture_ns)));
        if let Some(locked) = self.locked {
            return Some(locked);
        }
        if confident && self.after > 0 && shape.0.iter().all(|v| v.is_finite()) {
            self.samples.push(shape.0);
            if self.samples.len() >= self.after {
                self.locked = Some(median_shape(&self.samples));
            }
        }
        None
    }

    /// The last fitted pose, if it is at most [`WARM_START_NS`] from `capture_ns`.
    pub fn warm_start(&self, capture_ns: u64) -> Option<HandPose> {
        let (t, pose) = self.last_fit?;
        (t.abs_diff(capture_ns) <= WARM_START_NS).then_some(pose)
    }

    /// Keeps `pose` as the warm start when it is the newest fit.
    pub fn set_fit(&mut self, capture_ns: u64, pose: HandPose) {
        if self.last_fit.is_none_or(|(t, _)| t <= capture_ns) {
            self.last_fit = Some((capture_ns, pose));
        }
    }
}

/// A fit this close (capture times) to a frame starts that frame's fit: the hand moves little
/// in 100 ms.
pub const WARM_START_NS: u64 = 100_000_000;

/// The per-parameter median of the samples (robust to a few frames whose shape is off).
fn median_shape(samples: &[[f64; N_SHAPE]]) -> HandShape {
    let mut out = HandShape::default();
    let n = samples.len();
    for k in 0..N_SHAPE {
        // Column k, sorted in a scratch array (no allocation).
        let mut col = [0.0f64; MAX_LOCK_FRAMES];
        let m = n.min(col.len());
        for (c, s) in col.iter_mut().zip(samples.iter()) {
            *c = s[k];
        }
        let col = &mut col[..m];
        col.sort_unstable_by(f64::total_cmp);
        out.0[k] = if m % 2 == 1 {
            col[m / 2]
        } else {
            0.5 * (col[m / 2 - 1] + col[m / 2])
        };
    }
    out
}

/// Most frames a lock-in may collect (the median's scratch space).
pub const MAX_LOCK_FRAMES: usize = 256;

/// Levenberg–Marquardt steps of the `ik` re-posing from the last frame's fit (a few suffice;
/// each costs about one FKINE with its Jacobian).
pub const IK_ITERATIONS: usize = 5;

#[cfg(test)]
mod tests {
    use super::*;

    fn shape(v: f64) -> HandShape {
        HandShape([v; N_SHAPE])
    }

    #[test]
    fn locks_on_the_median_after_k_confident_frames_only() {
        let mut lock = ShapeLock::new(5, None);
        let ms = 1_000_000;
        // Unconfident frames do not count; an outlier does not move the median.
        assert_eq!(lock.observe(0, &shape(99.0), false), None);
        for (i, v) in [10.0, 11.0, 500.0, 12.0].into_iter().enumerate() {
            assert_eq!(
                lock.observe((i as u64 + 1) * 10 * ms, &shape(v), true),
                None
            );
        }
        assert!(lock.locked().is_none(), "four of five");
        assert_eq!(
            lock.observe(50 * ms, &shape(13.0), true),
            None,
            "the fifth locks"
        );
        assert_eq!(
            lock.locked(),
            Some(&shape(12.0)),
            "median of 10, 11, 500, 12, 13"
        );
        assert_eq!(lock.observe(60 * ms, &shape(40.0), true), Some(shape(12.0)));
        // An older frame finished late is still this hand.
        assert_eq!(lock.observe(20 * ms, &shape(40.0), true), Some(shape(12.0)));
    }

    #[test]
    fn a_hand_gone_for_half_a_second_starts_again_or_returns_to_the_stored_shape() {
        let ms = 1_000_000;
        let mut lock = ShapeLock::new(1, None);
        assert_eq!(lock.observe(0, &shape(10.0), true), None);
        assert_eq!(
            lock.observe(400 * ms, &shape(20.0), true),
            Some(shape(10.0))
        );
        // 501 ms after the last pose: a new hand, collected again.
        assert_eq!(lock.observe(901 * ms, &shape(30.0), true), None);
        assert_eq!(lock.locked(), Some(&shape(30.0)));

        let stored = shape(7.0);
        let mut known = ShapeLock::new(0, Some(stored));
        assert_eq!(known.observe(0, &shape(10.0), true), Some(stored));
        assert_eq!(known.observe(2000 * ms, &shape(10.0), true), Some(stored));
        let mut off = ShapeLock::new(0, None);
        assert_eq!(off.observe(0, &shape(10.0), true), None);
        assert!(off.locked().is_none(), "0 frames: lock-in off");
    }

    #[test]
    fn the_warm_start_is_the_newest_fit_within_100_ms_and_a_new_hand_has_none() {
        let ms = 1_000_000;
        let mut lock = ShapeLock::new(1, None);
        let pose = |v: f64| HandPose([v; kinehand_hand::params::N_POSE]);
        assert_eq!(lock.warm_start(0), None);
        lock.set_fit(10 * ms, pose(1.0));
        lock.set_fit(5 * ms, pose(2.0)); // older: ignored
        assert_eq!(lock.warm_start(60 * ms), Some(pose(1.0)));
        assert_eq!(lock.warm_start(111 * ms), None, "too old to start from");
        lock.observe(10 * ms, &shape(1.0), true);
        lock.observe(700 * ms, &shape(1.0), true); // a new hand
        assert_eq!(lock.warm_start(700 * ms), None);
    }

    #[test]
    fn non_finite_shapes_are_never_collected() {
        let mut lock = ShapeLock::new(2, None);
        lock.observe(0, &shape(f64::NAN), true);
        lock.observe(1, &shape(5.0), true);
        assert!(lock.locked().is_none());
        lock.observe(2, &shape(7.0), true);
        assert_eq!(lock.locked(), Some(&shape(6.0)));
    }
}
