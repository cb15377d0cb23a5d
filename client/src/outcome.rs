//! A result decoded for an application: what became of the frame, as an enum, instead of the
//! wire's status, reason code and flags.

use kinehand_proto::{
    Handedness, HandednessSource, PoseResult, Reason, Status, WireJoints, NUM_PARAMS,
};

/// Why a frame got no pose: the service's reason code and its text.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Why<'a> {
    /// The reason code ([`Reason::name`] names it).
    pub reason: Reason,
    /// The service's text, e.g. "hint depth 1e9 mm is outside 1..=100000".
    pub text: &'a str,
}

impl std::fmt::Display for Why<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.text.is_empty() {
            write!(f, "{}", self.reason.name())
        } else {
            write!(f, "{}: {}", self.reason.name(), self.text)
        }
    }
}

/// A hand's pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose<'a> {
    /// The 21 joints, camera mm (DESIGN.md §1 order, [`JOINT_NAMES`](kinehand_proto::JOINT_NAMES)).
    pub joints: &'a WireJoints,
    /// The hand parameters Λ (camera frame, DESIGN.md §2), when the network regressed them
    /// (`None` for a network that regresses joints directly).
    pub params: Option<&'a [f32; NUM_PARAMS]>,
    /// How well the pose agrees with the depth, in [0, 1]: it ranks frames, it is not a
    /// probability ([`PoseResult::confidence`]).
    pub confidence: f32,
    /// The hand's id on its stream (stable while tracked, docs/DESIGN.md §5).
    pub hand_id: u32,
    /// Left or right, and where that came from (config, hint, estimated).
    pub handedness: Handedness,
    pub handedness_source: HandednessSource,
}

/// What became of a frame ([`Decode::outcome`]). [`Outcome::Pose`] holds the frame's first
/// hand; [`Decode::poses`] gives every hand of the frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Outcome<'a> {
    /// A hand and its pose.
    Pose(Pose<'a>),
    /// The frame is fine but holds no hand the service could find.
    NoHand(Why<'a>),
    /// The frame itself is malformed (size, intrinsics, hint, version…): the producer's fault.
    BadFrame(Why<'a>),
    /// Answered without inference: over the latency budget, overtaken, the queue full, the
    /// service stopping.
    Late(Why<'a>),
    /// The network ran but failed or gave no usable pose.
    ModelError(Why<'a>),
    /// A status this client does not know (a newer service of the same wire version).
    Unknown {
        /// The raw status.
        status: Status,
        /// Its reason.
        why: Why<'a>,
    },
}

impl Outcome<'_> {
    /// The pose, if there is one.
    pub fn pose(&self) -> Option<&Pose<'_>> {
        match self {
            Outcome::Pose(p) => Some(p),
            _ => None,
        }
    }

    /// Why there is no pose; `None` for a pose.
    pub fn why(&self) -> Option<&Why<'_>> {
        match self {
            Outcome::Pose(_) => None,
            Outcome::NoHand(w)
            | Outcome::BadFrame(w)
            | Outcome::Late(w)
            | Outcome::ModelError(w)
            | Outcome::Unknown { why: w, .. } => Some(w),
        }
    }
}

/// Decodes a [`PoseResult`] (in the prelude, so `result.outcome()` works).
pub trait Decode {
    /// What became of the frame.
    fn outcome(&self) -> Outcome<'_>;
    /// Every hand's pose (none unless the frame's outcome is a pose), in hand-id order.
    fn poses(&self) -> impl Iterator<Item = Pose<'_>>;
}

impl Decode for PoseResult {
    fn outcome(&self) -> Outcome<'_> {
        let why = Why {
            reason: self.reason,
            text: self.reason_text(),
        };
        match self.status {
            // An ok result that carries no pose breaks the wire's contract; it is reported,
            // not trusted.
            Status::OK => match self.pose() {
                Some(_) => match self.poses().next() {
                    Some(p) => Outcome::Pose(p),
                    None => Outcome::Unknown {
                        status: self.status,
                        why,
                    },
                },
                None => Outcome::Unknown {
                    status: self.status,
                    why,
                },
            },
            Status::NO_HAND => Outcome::NoHand(why),
            Status::BAD_FRAME => Outcome::BadFrame(why),
            Status::LATE => Outcome::Late(why),
            Status::MODEL_ERROR => Outcome::ModelError(why),
            status => Outcome::Unknown { status, why },
        }
    }

    fn poses(&self) -> impl Iterator<Item = Pose<'_>> {
        self.hands().map(|h| Pose {
            joints: h.joints,
            params: h.params,
            confidence: h.confidence,
            hand_id: h.hand_id,
            handedness: h.handedness,
            handedness_source: h.handedness_source,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with_pose(has_params: u32) -> PoseResult {
        let mut r = PoseResult {
            has_pose: 1,
            has_params,
            confidence: 0.75,
            ..PoseResult::default()
        };
        r.joints[3] = [1.0, 2.0, 3.0];
        r.params[0] = 42.0;
        r
    }

    #[test]
    fn an_ok_result_decodes_to_its_pose_with_params_only_when_flagged() {
        let r = with_pose(1);
        let Outcome::Pose(p) = r.outcome() else {
            panic!("a pose: {:?}", r.outcome())
        };
        assert_eq!(p.joints[3], [1.0, 2.0, 3.0]);
        assert_eq!(p.params.map(|l| l[0]), Some(42.0));
        assert_eq!(p.confidence, 0.75);
        assert_eq!(r.outcome().why(), None);

        let direct = with_pose(0);
        assert_eq!(direct.outcome().pose().map(|p| p.params), Some(None));
    }

    #[test]
    fn each_status_decodes_to_its_variant_with_reason_and_text() {
        let cases = [
            (Status::NO_HAND, Reason::NOTHING_IN_RANGE),
            (Status::BAD_FRAME, Reason::BAD_HINT),
            (Status::LATE, Reason::SUPERSEDED),
            (Status::MODEL_ERROR, Reason::NON_FINITE_OUTPUT),
            (Status(99), Reason(999)),
        ];
        for (status, reason) in cases {
            let mut r = with_pose(1);
            r.set_status(status, reason, "why not");
            let o = r.outcome();
            let expected = Why {
                reason,
                text: "why not",
            };
            assert_eq!(o.why(), Some(&expected), "{status}");
            assert!(o.pose().is_none());
            let variant_ok = match (status, o) {
                (Status::NO_HAND, Outcome::NoHand(_))
                | (Status::BAD_FRAME, Outcome::BadFrame(_))
                | (Status::LATE, Outcome::Late(_))
                | (Status::MODEL_ERROR, Outcome::ModelError(_)) => true,
                (s, Outcome::Unknown { status, .. }) => s == status && !s.is_known(),
                _ => false,
            };
            assert!(variant_ok, "{status} decoded as {o:?}");
        }
        assert_eq!(
            Why {
                reason: Reason::BAD_HINT,
                text: "hint outside the image"
            }
            .to_string(),
            format!("{}: hint outside the image", Reason::BAD_HINT.name())
        );
    }

    #[test]
    fn every_hand_decodes_with_its_id_and_side() {
        let mut r = with_pose(1);
        r.hand_id = 3;
        r.handedness = Handedness::RIGHT;
        r.hands = 2;
        r.second.has_pose = 1;
        r.second.hand_id = 5;
        r.second.handedness = Handedness::LEFT;
        r.second.handedness_source = HandednessSource::HINT;
        r.second.joints[3] = [-1.0, 2.0, 3.0];
        let poses: Vec<Pose> = r.poses().collect();
        assert_eq!(poses.len(), 2);
        assert_eq!(
            (poses[0].hand_id, poses[0].handedness),
            (3, Handedness::RIGHT)
        );
        assert_eq!(
            (
                poses[1].hand_id,
                poses[1].handedness,
                poses[1].handedness_source
            ),
            (5, Handedness::LEFT, HandednessSource::HINT)
        );
        assert_eq!(poses[1].joints[3], [-1.0, 2.0, 3.0]);
        assert_eq!(poses[1].params, None, "the second hand's has_params is 0");
        assert_eq!(r.outcome().pose().map(|p| p.hand_id), Some(3));
        r.set_status(Status::LATE, Reason::OVER_BUDGET, "late");
        assert_eq!(r.poses().count(), 0);
    }

    #[test]
    fn an_ok_result_without_its_pose_flag_is_not_trusted() {
        let mut r = with_pose(1);
        r.has_pose = 0;
        assert!(matches!(
            r.outcome(),
            Outcome::Unknown {
                status: Status::OK,
                ..
            }
        ));
    }
}
