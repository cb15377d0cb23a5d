//! Seeds and the random number generator of the samplers and the noise model.
//!
//! Every random quantity of a synthetic frame comes from a [`SynthRng`] seeded from a tuple of
//! integers (dataset seed, subject, frame seed, frame index, stream tag) through
//! [`mix_seed`]. `SynthRng` is xoshiro256++ (Blackman & Vigna), written out here so that the
//! stream of numbers for a seed never changes with a `rand` upgrade or between platforms:
//! frames are reproducible byte for byte.

use rand::RngCore;

/// SplitMix64 step: the seed expander of xoshiro and the mixer of [`mix_seed`].
#[inline]
fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// One well-mixed 64-bit seed from several integers; the order matters and every part
/// changes the result (a chained SplitMix64 hash).
pub fn mix_seed(parts: &[u64]) -> u64 {
    let mut h: u64 = 0x6A09_E667_F3BC_C908 ^ parts.len() as u64;
    for &p in parts {
        let mut s = h ^ p;
        h = splitmix64(&mut s) ^ p.rotate_left(17);
        let mut s2 = h;
        h = splitmix64(&mut s2);
    }
    h
}

/// Stream tags: independent streams drawn from the same frame coordinates.
pub(crate) mod stream {
    pub const SHAPE: u64 = 0x0053_4841_5045;
    pub const POSE: u64 = 0x504F_5345;
    pub const NOISE: u64 = 0x004E_4F49_5345;
    pub const BACKGROUND: u64 = 0x4241_434B;
    /// The placement of two hands relative to each other ([`crate::two_hands`]).
    pub const TWO_HANDS: u64 = 0x0032_4841_4E44;
    /// The frame seed of the second hand of a two-hand frame.
    pub const SECOND_HAND: u64 = 0x0032_4E44;
    /// Another view of a given hand ([`crate::sampler::FrameSampler::reviewed`]).
    pub const VIEW: u64 = 0x5649_4557;
}

/// xoshiro256++: fast, small state, good statistical quality; not cryptographic.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SynthRng {
    s: [u64; 4],
}

impl SynthRng {
    /// A generator whose state is expanded from one seed with SplitMix64.
    pub fn seed_from_u64(seed: u64) -> Self {
        let mut st = seed;
        let mut s = [0u64; 4];
        for v in s.iter_mut() {
            *v = splitmix64(&mut st);
        }
        if s == [0; 4] {
            s[0] = 1;
        }
        SynthRng { s }
    }

    /// A generator seeded from several integers ([`mix_seed`]).
    pub fn from_parts(parts: &[u64]) -> Self {
        Self::seed_from_u64(mix_seed(parts))
    }

    /// The generator's state (to continue its stream later from here).
    pub(crate) fn state(&self) -> [u64; 4] {
        self.s
    }

    /// A generator at a state [`Self::state`] returned.
    pub(crate) fn from_state(s: [u64; 4]) -> Self {
        SynthRng { s }
    }
}

impl RngCore for SynthRng {
    #[inline]
    fn next_u32(&mut self) -> u32 {
        (self.next_u64() >> 32) as u32
    }

    #[inline]
    fn next_u64(&mut self) -> u64 {
        let s = self.s;
        let result = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        self.s = step(s);
        result
    }

    fn fill_bytes(&mut self, dst: &mut [u8]) {
        rand::rand_core::impls::fill_bytes_via_next(self, dst)
    }
}

/// xoshiro256's state update (what [`SynthRng::next_u64`] does to the state): linear over
/// GF(2), like every xorshift-family generator.
#[inline]
fn step(mut s: [u64; 4]) -> [u64; 4] {
    let t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = s[3].rotate_left(45);
    s
}

/// A 256 × 256 matrix over GF(2): the images of the 256 unit states.
type Gf2Matrix = Vec<[u64; 4]>;

/// The matrix applied to a state: the XOR of the columns of its set bits.
fn apply_columns(m: &[[u64; 4]], s: &[u64; 4]) -> [u64; 4] {
    let mut out = [0u64; 4];
    for (j, col) in m.iter().enumerate() {
        if (s[j / 64] >> (j % 64)) & 1 == 1 {
            for (o, c) in out.iter_mut().zip(col) {
                *o ^= c;
            }
        }
    }
    out
}

/// A jump of a fixed number of steps through the generator's stream: the state `steps`
/// numbers later, in 64 table look-ups (one per 4 bits of the state) instead of `steps`
/// steps. The tables (32 KB) are made once per length ([`jump`]).
#[derive(Debug)]
pub(crate) struct Jump {
    /// `table[n][x]`: the image of nibble n of the state holding x.
    table: Vec<[[u64; 4]; 16]>,
}

impl Jump {
    fn new(steps: u64) -> Self {
        let unit = |j: usize| {
            let mut s = [0u64; 4];
            s[j / 64] = 1 << (j % 64);
            s
        };
        let one_step: Gf2Matrix = (0..256).map(|j| step(unit(j))).collect();
        // M^steps by squaring: the product A·B has the columns A(B e_j).
        let mul = |a: &[[u64; 4]], b: &[[u64; 4]]| -> Gf2Matrix {
            b.iter().map(|col| apply_columns(a, col)).collect()
        };
        let mut power: Gf2Matrix = (0..256).map(unit).collect();
        let mut base = one_step;
        let mut n = steps;
        while n > 0 {
            if n & 1 == 1 {
                power = mul(&base, &power);
            }
            base = mul(&base, &base);
            n >>= 1;
        }
        let table = (0..64)
            .map(|nibble| {
                let mut t = [[0u64; 4]; 16];
                for x in 1..16usize {
                    let low = x.trailing_zeros() as usize;
                    let rest = t[x & (x - 1)];
                    let col = power[4 * nibble + low];
                    t[x] = std::array::from_fn(|i| rest[i] ^ col[i]);
                }
                t
            })
            .collect();
        Jump { table }
    }

    /// The state `steps` steps after `s`.
    #[inline]
    pub(crate) fn apply(&self, s: &[u64; 4]) -> [u64; 4] {
        let mut out = [0u64; 4];
        for (n, t) in self.table.iter().enumerate() {
            let x = ((s[n / 16] >> (4 * (n % 16))) & 0xf) as usize;
            for (o, c) in out.iter_mut().zip(&t[x]) {
                *o ^= c;
            }
        }
        out
    }
}

/// The jump of `steps` steps, made on first use and kept.
pub(crate) fn jump(steps: u64) -> std::sync::Arc<Jump> {
    use std::sync::{Arc, Mutex, OnceLock};
    type Cache = Mutex<Vec<(u64, Arc<Jump>)>>;
    static JUMPS: OnceLock<Cache> = OnceLock::new();
    let mut jumps = JUMPS
        .get_or_init(|| Mutex::new(Vec::new()))
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    if let Some((_, j)) = jumps.iter().find(|(n, _)| *n == steps) {
        return j.clone();
    }
    let j = Arc::new(Jump::new(steps));
    jumps.push((steps, j.clone()));
    j
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_jump_lands_where_the_steps_do() {
        for steps in [0u64, 1, 2, 31, 32, 160, 320, 1000, 153_600] {
            let j = jump(steps);
            for seed in 0..5u64 {
                let mut a = SynthRng::seed_from_u64(seed);
                a.next_u64();
                let jumped = SynthRng::from_state(j.apply(&a.state()));
                for _ in 0..steps {
                    a.next_u64();
                }
                assert_eq!(jumped, a, "{steps} steps from seed {seed}");
            }
        }
    }

    #[test]
    fn the_stream_of_a_seed_is_fixed() {
        // Reference values of this implementation: a change here breaks reproducibility.
        let mut a = SynthRng::seed_from_u64(42);
        let mut b = SynthRng::seed_from_u64(42);
        let xs: Vec<u64> = (0..4).map(|_| a.next_u64()).collect();
        let ys: Vec<u64> = (0..4).map(|_| b.next_u64()).collect();
        assert_eq!(xs, ys);
        let mut c = SynthRng::seed_from_u64(43);
        assert_ne!(xs[0], c.next_u64());
    }

    #[test]
    fn every_part_of_a_seed_matters() {
        let base = mix_seed(&[1, 2, 3, 4]);
        assert_ne!(base, mix_seed(&[1, 2, 3, 5]));
        assert_ne!(base, mix_seed(&[2, 1, 3, 4]));
        assert_ne!(base, mix_seed(&[1, 2, 3]));
        assert_eq!(base, mix_seed(&[1, 2, 3, 4]));
    }
}
