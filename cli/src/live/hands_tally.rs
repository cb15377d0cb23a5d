//! `kinehand demo --hands 2` (and `--left`): each labelled hand of the loop matched to the
//! result's hands, for the per-hand error, the id switches and the handedness.

use kinehand_proto::{mean_joint_distance, Handedness, PoseResult, WireJoints, MAX_HANDS};

/// A result hand further than this from a labelled hand (mean joint distance) is not that
/// hand, mm: an estimate is within a few cm, the other hand tens of cm away.
pub const MATCH_MM: f64 = 80.0;

#[derive(Debug, Default, Clone, Copy)]
struct Side {
    error_sum: f64,
    matched: u64,
    labelled: u64,
    last_id: Option<u32>,
    switches: u64,
}

/// The tally over a run.
#[derive(Debug, Default)]
pub struct HandsTally {
    /// Left, right.
    sides: [Side; 2],
    /// Ok results by their number of hands (0..=MAX_HANDS).
    counts: [u64; MAX_HANDS + 1],
    side_correct: u64,
    side_judged: u64,
}

impl HandsTally {
    /// One result against its frame's labelled hands. A labelled hand is matched to the
    /// result hand that, of all one-to-one pairings, gives the least total distance (within
    /// [`MATCH_MM`]).
    pub fn add<'a>(
        &mut self,
        r: &PoseResult,
        truths: impl Iterator<Item = (Handedness, &'a WireJoints)>,
    ) {
        let truths: Vec<(Handedness, &WireJoints)> = truths.collect();
        for (side, _) in &truths {
            if let Some(k) = side.index() {
                self.sides[k].labelled += 1;
            }
        }
        let hands: Vec<_> = r.hands().collect();
        if r.pose().is_some() {
            self.counts[hands.len().min(MAX_HANDS)] += 1;
        }
        // d[t][h]: distance of labelled hand t to result hand h.
        let d: Vec<Vec<f64>> = truths
            .iter()
            .map(|(_, t)| {
                hands
                    .iter()
                    .map(|h| f64::from(mean_joint_distance(h.joints, t)))
                    .collect()
            })
            .collect();
        let mut best: Vec<Option<usize>> = vec![None; truths.len()];
        let mut best_cost = f64::INFINITY;
        // Every injective assignment of at most two labelled hands (a miss costs MATCH_MM).
        let options: Vec<Option<usize>> = std::iter::once(None)
            .chain((0..hands.len()).map(Some))
            .collect();
        let mut try_pick = |pick: Vec<Option<usize>>| {
            let mut used = [false; MAX_HANDS];
            let mut cost = 0.0;
            for (t, h) in pick.iter().enumerate() {
                match h {
                    Some(h) => {
                        if used[*h] || d[t][*h] > MATCH_MM {
                            return;
                        }
                        used[*h] = true;
                        cost += d[t][*h];
                    }
                    None => cost += MATCH_MM,
                }
            }
            if cost < best_cost {
                best_cost = cost;
                best = pick;
            }
        };
        match truths.len() {
            1 => options.iter().for_each(|&a| try_pick(vec![a])),
            2 => {
                for &a in &options {
                    for &b in &options {
                        try_pick(vec![a, b]);
                    }
                }
            }
            _ => {}
        }
        for (t, pick) in best.iter().enumerate() {
            let (side, _) = truths[t];
            let (Some(k), Some(h)) = (side.index(), pick) else {
                continue;
            };
            let hand = &hands[*h];
            let s = &mut self.sides[k];
            s.error_sum += d[t][*h];
            s.matched += 1;
            if s.last_id.is_some_and(|id| id != hand.hand_id) {
                s.switches += 1;
            }
            s.last_id = Some(hand.hand_id);
            self.side_judged += 1;
            self.side_correct += u64::from(hand.handedness == side);
        }
    }

    /// The number of hands most ok results had.
    pub fn typical_hands(&self) -> usize {
        (0..=MAX_HANDS).max_by_key(|&n| self.counts[n]).unwrap_or(0)
    }

    /// Details: how often each hand was found, and the spread of the hand counts.
    pub fn details(&self) -> String {
        let share = |s: &Side| 100.0 * s.matched as f64 / s.labelled.max(1) as f64;
        format!(
            "ok results with 0/1/2 hands: {}/{}/{}; left hand found in {:.1}% of its {} labelled frames, right hand in {:.1}% of {}",
            self.counts[0],
            self.counts[1],
            self.counts[2],
            share(&self.sides[0]),
            self.sides[0].labelled,
            share(&self.sides[1]),
            self.sides[1].labelled,
        )
    }

    /// `hands: 2 tracked, id switches N, handedness correct P%, left error A mm, right error
    /// B mm` (a side without a matched hand: `n/a`).
    pub fn line(&self) -> String {
        let error = |s: &Side| {
            if s.matched == 0 {
                "n/a".to_string()
            } else {
                format!("{:.1} mm", s.error_sum / s.matched as f64)
            }
        };
        format!(
            "hands: {} tracked, id switches {}, handedness correct {:.1}%, left error {}, right error {}",
            self.typical_hands(),
            self.sides[0].switches + self.sides[1].switches,
            100.0 * self.side_correct as f64 / self.side_judged.max(1) as f64,
            error(&self.sides[0]),
            error(&self.sides[1]),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use kinehand_proto::HandPose;

    fn hand_at(x: f32) -> WireJoints {
        [[x, 0.0, 400.0]; 21]
    }

    fn result(hands: &[(u32, Handedness, f32)]) -> PoseResult {
        let mut r = PoseResult {
            has_pose: 1,
            hands: hands.len() as u32,
            ..PoseResult::default()
        };
        let (id, side, x) = hands[0];
        (r.hand_id, r.handedness, r.joints) = (id, side, hand_at(x));
        if let Some(&(id, side, x)) = hands.get(1) {
            r.second = HandPose {
                hand_id: id,
                handedness: side,
                has_pose: 1,
                joints: hand_at(x),
                ..HandPose::default()
            };
        }
        r
    }

    #[test]
    fn hands_are_matched_by_distance_and_switches_and_sides_counted() {
        let (l, rt) = (hand_at(150.0), hand_at(-150.0));
        let truths = || [(Handedness::LEFT, &l), (Handedness::RIGHT, &rt)].into_iter();
        let mut t = HandsTally::default();
        // Listed in either order, 5 and 10 mm off: matched by place, not by order.
        t.add(
            &result(&[(1, Handedness::RIGHT, -145.0), (2, Handedness::LEFT, 160.0)]),
            truths(),
        );
        t.add(
            &result(&[(2, Handedness::LEFT, 160.0), (1, Handedness::RIGHT, -145.0)]),
            truths(),
        );
        // The right hand's id changes, and it is called left.
        t.add(
            &result(&[(2, Handedness::LEFT, 160.0), (3, Handedness::LEFT, -145.0)]),
            truths(),
        );
        // Only the left hand found; a result far from every label matches nothing.
        t.add(&result(&[(2, Handedness::LEFT, 150.0)]), truths());
        t.add(&result(&[(9, Handedness::LEFT, 900.0)]), truths());
        assert_eq!(
            t.line(),
            "hands: 2 tracked, id switches 1, handedness correct 85.7%, left error 7.5 mm, right error 5.0 mm"
        );
        assert!(t.details().contains("0/2/3"), "{}", t.details());
    }
}
