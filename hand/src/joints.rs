//! The 21 hand joints in the HANDS 2017 order (DESIGN.md §1) and the five digits.

/// Number of joints the model produces.
pub const N_JOINTS: usize = 21;

/// The five digits, in the order the parameter vector uses (T, I, M, R, P).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Finger {
    Thumb = 0,
    Index = 1,
    Middle = 2,
    Ring = 3,
    Pinky = 4,
}

impl Finger {
    pub const ALL: [Finger; 5] = [
        Finger::Thumb,
        Finger::Index,
        Finger::Middle,
        Finger::Ring,
        Finger::Pinky,
    ];

    pub fn index(self) -> usize {
        self as usize
    }

    /// One-letter name used in the joint names (T, I, M, R, P; docs/DESIGN.md §1).
    pub fn letter(self) -> char {
        ['T', 'I', 'M', 'R', 'P'][self as usize]
    }

    /// The finger's base joint (the thumb's TMCP, the others' MCP).
    pub fn base_joint(self) -> Joint {
        Joint::ALL[1 + self as usize]
    }

    /// The three joints after the base, proximal to distal (PIP, DIP, TIP).
    pub fn chain_joints(self) -> [Joint; 3] {
        let k = 6 + 3 * self as usize;
        [Joint::ALL[k], Joint::ALL[k + 1], Joint::ALL[k + 2]]
    }
}

/// A joint of the 21-joint skeleton; the discriminant is its index in HANDS 2017 order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Joint {
    W = 0,
    TMCP,
    IMCP,
    MMCP,
    RMCP,
    PMCP,
    TPIP,
    TDIP,
    TTIP,
    IPIP,
    IDIP,
    ITIP,
    MPIP,
    MDIP,
    MTIP,
    RPIP,
    RDIP,
    RTIP,
    PPIP,
    PDIP,
    PTIP,
}

impl Joint {
    pub const ALL: [Joint; N_JOINTS] = [
        Joint::W,
        Joint::TMCP,
        Joint::IMCP,
        Joint::MMCP,
        Joint::RMCP,
        Joint::PMCP,
        Joint::TPIP,
        Joint::TDIP,
        Joint::TTIP,
        Joint::IPIP,
        Joint::IDIP,
        Joint::ITIP,
        Joint::MPIP,
        Joint::MDIP,
        Joint::MTIP,
        Joint::RPIP,
        Joint::RDIP,
        Joint::RTIP,
        Joint::PPIP,
        Joint::PDIP,
        Joint::PTIP,
    ];

    pub const NAMES: [&'static str; N_JOINTS] = [
        "W", "TMCP", "IMCP", "MMCP", "RMCP", "PMCP", "TPIP", "TDIP", "TTIP", "IPIP", "IDIP",
        "ITIP", "MPIP", "MDIP", "MTIP", "RPIP", "RDIP", "RTIP", "PPIP", "PDIP", "PTIP",
    ];

    pub fn index(self) -> usize {
        self as usize
    }

    pub fn name(self) -> &'static str {
        Self::NAMES[self as usize]
    }

    pub fn from_name(name: &str) -> Option<Joint> {
        Self::NAMES
            .iter()
            .position(|n| n.eq_ignore_ascii_case(name))
            .map(|i| Self::ALL[i])
    }

    /// The joint one step closer to the wrist (`None` for the wrist itself).
    pub fn parent(self) -> Option<Joint> {
        let i = self as usize;
        match i {
            0 => None,
            1..=5 => Some(Joint::W),
            _ => {
                let finger = (i - 6) / 3;
                let k = (i - 6) % 3;
                Some(if k == 0 {
                    Joint::ALL[1 + finger]
                } else {
                    Joint::ALL[i - 1]
                })
            }
        }
    }

    /// The digit the joint belongs to (`None` for the wrist).
    pub fn finger(self) -> Option<Finger> {
        let i = self as usize;
        match i {
            0 => None,
            1..=5 => Some(Finger::ALL[i - 1]),
            _ => Some(Finger::ALL[(i - 6) / 3]),
        }
    }
}

/// The 20 bones as (parent, child) joint indices: wrist to the five bases, then the
/// 15 finger bones, finger by finger in T, I, M, R, P order.
pub const BONES: [(usize, usize); 20] = {
    let mut b = [(0, 0); 20];
    let mut i = 0;
    while i < 5 {
        b[i] = (0, 1 + i);
        i += 1;
    }
    let mut f = 0;
    while f < 5 {
        let base = 1 + f;
        let k = 6 + 3 * f;
        b[5 + 3 * f] = (base, k);
        b[5 + 3 * f + 1] = (k, k + 1);
        b[5 + 3 * f + 2] = (k + 1, k + 2);
        f += 1;
    }
    b
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parents_follow_the_hands17_tree() {
        assert_eq!(Joint::TPIP.parent(), Some(Joint::TMCP));
        assert_eq!(Joint::TDIP.parent(), Some(Joint::TPIP));
        assert_eq!(Joint::PTIP.parent(), Some(Joint::PDIP));
        assert_eq!(Joint::PPIP.parent(), Some(Joint::PMCP));
        assert_eq!(Joint::RMCP.parent(), Some(Joint::W));
        assert_eq!(Joint::W.parent(), None);
        for (p, c) in BONES {
            assert_eq!(Joint::ALL[c].parent(), Some(Joint::ALL[p]));
        }
    }

    #[test]
    fn names_round_trip() {
        for j in Joint::ALL {
            assert_eq!(Joint::from_name(j.name()), Some(j));
        }
        assert_eq!(
            Finger::Ring.chain_joints(),
            [Joint::RPIP, Joint::RDIP, Joint::RTIP]
        );
        assert_eq!(Finger::Thumb.base_joint(), Joint::TMCP);
    }
}
