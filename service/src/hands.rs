//! Several hands per stream (docs/DESIGN.md §5, "Two hands"): the tracks of a stream's hands,
//! their ids, and their handedness.
//!
//! A stream has up to `max-hands` tracks. Each frame, every fresh track seeds a crop of its
//! own; a frame without one localizes automatically, and while fewer hands than allowed are
//! tracked the worker also looks for a new hand (automatic localization with the tracked hands
//! and their forearms masked out) at most every `detect-interval-ms`, once the frame is
//! answered: a hand found there is assigned beside the frame's (`claimed` of
//! [`StreamHands::assign`]) and cropped from the next frame on. When the frame's poses come
//! back they are matched to the tracks by their centres: a hand within
//! [`MATCH_MM`] of a track's last centre, seen at most [`ID_KEEP_NS`] ago, keeps that
//! track's id (so an id survives the hand leaving the view for half a second), any other
//! hand gets a new id.
//!
//! Handedness, per hand: the stream's configuration, else the frame's hint, else estimated.
//! The estimate runs the right-hand model on the crop as it is and mirrored during a hand's
//! first [`HANDEDNESS_VOTES`] frames; each frame votes with the model's handedness classifier's
//! logit, or, for a model without one, with the margin by which one run agrees better with the
//! depth (`depth_agreement`), and that side's run is the frame's pose. Two estimated hands of one
//! stream are decided together: the one whose summed margin leans further toward right is
//! the right hand.

use kinehand_proto::{Handedness, HandednessSource, NUM_JOINTS};
use nalgebra::Vector3;

/// Most hands per stream ([`kinehand_proto::MAX_HANDS`]).
pub const MAX_HANDS: usize = kinehand_proto::MAX_HANDS;
/// A hand's id survives this long without a pose (capture to capture).
pub const ID_KEEP_NS: u64 = 500_000_000;
/// A pose whose centre lies within this of a track's last centre is that track's hand, mm.
pub const MATCH_MM: f64 = 150.0;
/// Two poses of one frame closer than this are one hand found twice, mm.
pub const SAME_HAND_MM: f64 = 60.0;
/// Frames of a new hand run both ways for the handedness estimate (a single frame's vote is
/// right on about nine crops in ten with the default model's classifier, on about three in four
/// with the depth agreement alone, and a moving hand's frames err together).
pub const HANDEDNESS_VOTES: u32 = 10;
/// A new hand found beside tracked ones must agree with the depth at least this well
/// (`confidence`), or it is taken for something else (a forearm, the body) and dropped.
pub const NEW_HAND_MIN_CONFIDENCE: f32 = 0.5;

/// One tracked hand.
#[derive(Debug, Clone, Copy)]
pub(crate) struct HandTrack {
    pub id: u32,
    /// Which shape lock-in slot of the stream the hand uses (0..MAX_HANDS).
    pub lock_slot: usize,
    /// Arrival index of the frame of the last pose (only a newer frame updates it).
    pub arrival: u64,
    pub capture_ns: u64,
    /// The last pose's centre and joints, camera mm.
    pub com: Vector3<f64>,
    pub joints: [Vector3<f64>; NUM_JOINTS],
    pub side: Handedness,
    pub source: HandednessSource,
    /// Handedness votes so far (estimated hands): for right, and in all. The side is decided
    /// by `margin` alone; the counts only say how sure (`vote_confidence`, the result's
    /// `handedness_confidence`: the share of frames that agreed) and when to stop voting.
    pub votes_right: u32,
    pub votes: u32,
    /// The votes' margins summed: confidence as a right hand minus as a left hand. Its sign
    /// decides (a clear frame outweighs several close ones).
    pub margin: f32,
    /// The last pose seeds the next frame's crop (false after a frame found no hand).
    pub seeding: bool,
}

impl HandTrack {
    /// Whether the handedness is still being estimated (the next frame runs both ways).
    pub fn estimating(&self) -> bool {
        self.source == HandednessSource::ESTIMATED && self.votes < HANDEDNESS_VOTES
    }

    /// The share of votes for the side taken, Laplace-smoothed (one vote: 2/3).
    pub fn vote_confidence(&self) -> f32 {
        let agree = if self.side == Handedness::RIGHT {
            self.votes_right
        } else {
            self.votes - self.votes_right
        };
        (agree + 1) as f32 / (self.votes + 2) as f32
    }

    fn decide(&mut self) {
        self.side = if self.margin >= 0.0 {
            Handedness::RIGHT
        } else {
            Handedness::LEFT
        };
    }
}

/// The hands of one stream.
#[derive(Debug, Default)]
pub(crate) struct StreamHands {
    pub tracks: Vec<HandTrack>,
    next_id: u32,
    /// Capture time of the last frame that looked for a new hand.
    pub last_detect_ns: u64,
}

/// A hand of a frame as the worker found it, before matching.
#[derive(Debug, Clone, Copy)]
pub(crate) struct FoundHand {
    pub com: Vector3<f64>,
    pub joints: [Vector3<f64>; NUM_JOINTS],
    pub confidence: f32,
    /// The id of the track that seeded its crop, if one did.
    pub seeded_by: Option<u32>,
    /// Found by the search for more hands beside tracked ones (must pass
    /// [`NEW_HAND_MIN_CONFIDENCE`]).
    pub extra: bool,
    /// Side known from the config or the hint.
    pub given: Option<(Handedness, HandednessSource)>,
    /// This frame's handedness vote, when it ran both ways: its confidence as a right hand
    /// minus as a left hand.
    pub vote: Option<f32>,
    /// The side the pose was computed with (mirrored for left).
    pub ran_as: Handedness,
}

/// What a found hand became.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Assigned {
    pub id: u32,
    pub lock_slot: usize,
    /// The slot was taken over from another hand: its lock-in starts again.
    pub new_lock: bool,
    pub side: Handedness,
    pub source: HandednessSource,
    pub side_confidence: f32,
}

impl StreamHands {
    /// Tracks whose last pose is at most `max_age_ns` older than `capture_ns`.
    pub fn fresh(&self, capture_ns: u64, max_age_ns: u64) -> impl Iterator<Item = &HandTrack> {
        self.tracks
            .iter()
            .filter(move |t| t.seeding && capture_ns.saturating_sub(t.capture_ns) <= max_age_ns)
    }

    /// A frame found no hand: the tracks older than it stop seeding crops (their ids stay
    /// for a hand that comes back).
    pub fn lost_all(&mut self, arrival: u64) {
        for t in &mut self.tracks {
            if arrival >= t.arrival {
                t.seeding = false;
            }
        }
    }

    /// Matches a frame's hands to the tracks and updates them; `None` for a hand that is
    /// dropped (an extra hand below the confidence bar, or a hand found twice). `max_hands`
    /// bounds the tracks. Runs under the stream's lock for frames in any order: a track's
    /// pose is only replaced by a newer frame's. `claimed`: ids of tracks that take none of
    /// these hands (for a hand found after the frame's own were assigned, by the search for
    /// another hand that runs once the frame is answered: the tracks its hands went to).
    pub fn assign(
        &mut self,
        arrival: u64,
        capture_ns: u64,
        found: &[FoundHand],
        max_hands: usize,
        out: &mut [Option<Assigned>],
        claimed: &[u32],
    ) {
        self.tracks
            .retain(|t| capture_ns.saturating_sub(t.capture_ns) <= ID_KEEP_NS);
        let mut taken = [false; 8];
        for (k, t) in self.tracks.iter().enumerate().take(taken.len()) {
            taken[k] = claimed.contains(&t.id);
        }
        for (i, f) in found.iter().enumerate() {
            out[i] = None;
            let dup = found[..i]
                .iter()
                .zip(out.iter())
                .any(|(g, a)| a.is_some() && (g.com - f.com).norm() < SAME_HAND_MM);
            if dup || (f.extra && f.confidence < NEW_HAND_MIN_CONFIDENCE) {
                continue;
            }
            // The seeding track, else the nearest unclaimed track within reach.
            let pick = f
                .seeded_by
                .and_then(|id| self.tracks.iter().position(|t| t.id == id))
                .filter(|&k| !taken[k])
                .or_else(|| {
                    self.tracks
                        .iter()
                        .enumerate()
                        .filter(|&(k, t)| !taken[k] && (t.com - f.com).norm() <= MATCH_MM)
                        .filter(|(_, t)| match f.given {
                            Some((side, _)) => t.side == side || t.side == Handedness::UNKNOWN,
                            None => true,
                        })
                        .min_by(|a, b| {
                            let da = (a.1.com - f.com).norm();
                            let db = (b.1.com - f.com).norm();
                            da.total_cmp(&db)
                        })
                        .map(|(k, _)| k)
                });
            let mut new_lock = false;
            let k = match pick {
                Some(k) => k,
                None => {
                    if self.tracks.len() >= max_hands {
                        // Room for a new hand only by the oldest track's going.
                        let Some(oldest) = self
                            .tracks
                            .iter()
                            .enumerate()
                            .filter(|&(k, _)| !taken[k])
                            .min_by_key(|(_, t)| t.capture_ns)
                            .map(|(k, _)| k)
                        else {
                            continue;
                        };
                        if self.tracks[oldest].capture_ns >= capture_ns {
                            continue;
                        }
                        self.tracks.remove(oldest);
                        // Indices after `oldest` moved down by one.
                        for j in oldest..taken.len() - 1 {
                            taken[j] = taken[j + 1];
                        }
                    }
                    let used: Vec<usize> = self.tracks.iter().map(|t| t.lock_slot).collect();
                    let lock_slot = (0..MAX_HANDS).find(|s| !used.contains(s)).unwrap_or(0);
                    let (side, source) = f
                        .given
                        .unwrap_or((Handedness::UNKNOWN, HandednessSource::ESTIMATED));
                    self.next_id = self.next_id.wrapping_add(1).max(1);
                    self.tracks.push(HandTrack {
                        id: self.next_id,
                        lock_slot,
                        arrival,
                        capture_ns,
                        com: f.com,
                        joints: f.joints,
                        side,
                        source,
                        votes_right: 0,
                        votes: 0,
                        margin: 0.0,
                        seeding: true,
                    });
                    new_lock = true;
                    self.tracks.len() - 1
                }
            };
            taken[k] = true;
            let t = &mut self.tracks[k];
            if let Some((side, source)) = f.given {
                t.side = side;
                t.source = source;
            } else if let Some(margin) = f.vote {
                if t.estimating() {
                    t.votes += 1;
                    t.votes_right += u32::from(margin >= 0.0);
                    t.margin += margin;
                    t.decide();
                }
            }
            if arrival >= t.arrival {
                t.arrival = arrival;
                t.capture_ns = capture_ns;
                t.com = f.com;
                t.joints = f.joints;
                t.seeding = true;
            }
            out[i] = Some(Assigned {
                id: t.id,
                lock_slot: t.lock_slot,
                new_lock,
                side: t.side,
                source: t.source,
                side_confidence: if t.source == HandednessSource::ESTIMATED {
                    t.vote_confidence()
                } else {
                    1.0
                },
            });
        }
        self.split_sides(found, out);
    }

    /// Two estimated hands of one stream are decided together (people show one left and one
    /// right hand): the one whose summed margin leans further toward right is the right hand.
    /// Both hands' evidence counts, so a hand with weak votes of its own is placed by the other.
    fn split_sides(&mut self, found: &[FoundHand], out: &mut [Option<Assigned>]) {
        let est: Vec<usize> = (0..self.tracks.len())
            .filter(|&k| self.tracks[k].source == HandednessSource::ESTIMATED)
            .collect();
        let [a, b] = est[..] else {
            return;
        };
        if self.tracks[a].votes == 0 || self.tracks[b].votes == 0 {
            return;
        }
        let a_right = self.tracks[a].margin >= self.tracks[b].margin;
        let sides = if a_right {
            [Handedness::RIGHT, Handedness::LEFT]
        } else {
            [Handedness::LEFT, Handedness::RIGHT]
        };
        for (k, side) in [a, b].into_iter().zip(sides) {
            let t = &mut self.tracks[k];
            t.side = side;
            let (id, confidence) = (t.id, t.vote_confidence());
            for a in out.iter_mut().take(found.len()).flatten() {
                if a.id == id {
                    a.side = side;
                    a.side_confidence = confidence;
                }
            }
        }
    }

    /// Records that a frame captured at `capture_ns` looked for a new hand.
    pub fn detected(&mut self, capture_ns: u64) {
        self.last_detect_ns = self.last_detect_ns.max(capture_ns);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn found(x: f64, seeded_by: Option<u32>) -> FoundHand {
        FoundHand {
            com: Vector3::new(x, 0.0, 400.0),
            joints: [Vector3::new(x, 0.0, 400.0); NUM_JOINTS],
            confidence: 0.8,
            seeded_by,
            extra: false,
            given: None,
            vote: Some(0.1),
            ran_as: Handedness::RIGHT,
        }
    }

    const MS: u64 = 1_000_000;

    #[test]
    fn ids_are_kept_while_tracked_and_for_half_a_second_after() {
        let mut s = StreamHands::default();
        let mut out = [None; 2];
        s.assign(
            0,
            0,
            &[found(0.0, None), found(300.0, None)],
            2,
            &mut out,
            &[],
        );
        let (a, b) = (out[0].unwrap().id, out[1].unwrap().id);
        assert_ne!(a, b);
        // Moved 50 mm, seeded by its track: same ids.
        s.assign(
            1,
            33 * MS,
            &[found(50.0, Some(a)), found(320.0, Some(b))],
            2,
            &mut out,
            &[],
        );
        assert_eq!((out[0].unwrap().id, out[1].unwrap().id), (a, b));
        // Hand b gone for 400 ms, back near where it was: its id again.
        s.assign(2, 200 * MS, &[found(60.0, Some(a))], 2, &mut out, &[]);
        s.assign(
            3,
            433 * MS,
            &[found(60.0, Some(a)), found(310.0, None)],
            2,
            &mut out,
            &[],
        );
        assert_eq!(out[1].unwrap().id, b);
        // Gone for longer than 0.5 s: a new id.
        s.assign(4, 500 * MS, &[found(60.0, Some(a))], 2, &mut out, &[]);
        s.assign(
            5,
            1000 * MS,
            &[found(60.0, Some(a)), found(310.0, None)],
            2,
            &mut out,
            &[],
        );
        let c = out[1].unwrap().id;
        assert!(c != a && c != b);
        assert!(out[1].unwrap().new_lock);
    }

    #[test]
    fn a_weak_extra_hand_and_a_hand_found_twice_are_dropped() {
        let mut s = StreamHands::default();
        let mut out = [None; 2];
        let mut weak = found(300.0, None);
        weak.extra = true;
        weak.confidence = NEW_HAND_MIN_CONFIDENCE - 0.01;
        s.assign(0, 0, &[found(0.0, None), weak], 2, &mut out, &[]);
        assert!(out[0].is_some() && out[1].is_none());
        assert_eq!(s.tracks.len(), 1);
        s.assign(
            1,
            MS,
            &[found(0.0, None), found(30.0, None)],
            2,
            &mut out,
            &[],
        );
        assert!(out[0].is_some() && out[1].is_none());
        assert_eq!(s.tracks.len(), 1);
    }

    #[test]
    fn handedness_is_voted_and_two_hands_take_opposite_sides() {
        let mut s = StreamHands::default();
        let mut out = [None; 2];
        let mut l = found(300.0, None);
        l.vote = Some(-0.1);
        let r = found(0.0, None);
        for i in 0..HANDEDNESS_VOTES as u64 + 2 {
            s.assign(i, i * MS, &[r, l], 2, &mut out, &[]);
        }
        assert_eq!(out[0].unwrap().side, Handedness::RIGHT);
        assert_eq!(out[1].unwrap().side, Handedness::LEFT);
        assert_eq!(out[0].unwrap().source, HandednessSource::ESTIMATED);
        // Votes stop after HANDEDNESS_VOTES, all agreeing: (V + 1) / (V + 2).
        let v = HANDEDNESS_VOTES as f32;
        assert!((out[0].unwrap().side_confidence - (v + 1.0) / (v + 2.0)).abs() < 1e-6);
        // Both voting right: decided together, the one leaning less toward right is left.
        let mut s = StreamHands::default();
        let mut r2 = found(300.0, None);
        r2.vote = Some(0.05);
        s.assign(0, 0, &[r, r2], 2, &mut out, &[]);
        assert_eq!(out[0].unwrap().side, Handedness::RIGHT);
        assert_eq!(out[1].unwrap().side, Handedness::LEFT);
        // A clear frame outweighs two close ones: -0.3 after +0.1 + 0.1 is left.
        let mut s = StreamHands::default();
        let mut h = found(0.0, None);
        for (i, m) in [0.1, 0.1, -0.3].into_iter().enumerate() {
            h.vote = Some(m);
            s.assign(i as u64, i as u64 * MS, &[h], 2, &mut out, &[]);
        }
        assert_eq!(out[0].unwrap().side, Handedness::LEFT);
        // One of three votes agrees: (1 + 1) / (3 + 2).
        assert!((out[0].unwrap().side_confidence - 0.4).abs() < 1e-6);
    }

    #[test]
    fn a_hand_found_after_the_frame_takes_no_track_its_hands_went_to() {
        let mut extra = found(110.0, None);
        extra.extra = true;
        let start = |s: &mut StreamHands, out: &mut [Option<Assigned>; 2]| {
            s.assign(0, 0, &[found(0.0, None)], 2, out, &[]);
            let a = out[0].unwrap().id;
            s.assign(1, 33 * MS, &[found(10.0, Some(a))], 2, out, &[]);
            a
        };
        // Unclaimed, the hand 100 mm from track a (within MATCH_MM) would be taken for it.
        let mut s = StreamHands::default();
        let mut out = [None; 2];
        let a = start(&mut s, &mut out);
        s.assign(1, 33 * MS, &[extra], 2, &mut out, &[]);
        assert_eq!(out[0].unwrap().id, a);
        // Claimed by the frame's own hand: a new hand with an id and a lock-in of its own, and
        // track a keeps the frame's pose.
        let mut s = StreamHands::default();
        let a = start(&mut s, &mut out);
        s.assign(1, 33 * MS, &[extra], 2, &mut out, &[a]);
        let b = out[0].unwrap();
        assert_ne!(b.id, a);
        assert!(b.new_lock);
        assert_eq!(s.tracks.len(), 2);
        let track_a = s.tracks.iter().find(|t| t.id == a).unwrap();
        assert_eq!(track_a.com.x, 10.0);
        // Every track claimed and no room for more: the hand is dropped.
        let mut far = found(400.0, None);
        far.extra = true;
        s.assign(2, 66 * MS, &[far], 2, &mut out, &[a, b.id]);
        assert!(out[0].is_none());
        assert_eq!(s.tracks.len(), 2);
    }

    #[test]
    fn a_given_side_wins_and_the_hand_count_is_bounded() {
        let mut s = StreamHands::default();
        let mut out = [None; 2];
        let mut h = found(0.0, None);
        h.given = Some((Handedness::LEFT, HandednessSource::CONFIG));
        s.assign(0, 0, &[h], 1, &mut out, &[]);
        let a = out[0].unwrap();
        assert_eq!(
            (a.side, a.source, a.side_confidence),
            (Handedness::LEFT, HandednessSource::CONFIG, 1.0)
        );
        // One hand allowed: a far hand in a later frame replaces the track (new id).
        s.assign(1, 40 * MS, &[found(400.0, None)], 1, &mut out, &[]);
        assert_ne!(out[0].unwrap().id, a.id);
        assert_eq!(s.tracks.len(), 1);
    }
}
