//! Criterion benchmarks live in `benches/`; run them with `cargo bench -p kinehand-benches`.
//! Inputs are made here so every benchmark uses the same deterministic hands.

use kinehand_hand::prelude::*;
use kinehand_hand::sample::random_params;
use rand::SeedableRng;

/// `n` random in-limit hands from a fixed seed.
pub fn hands(n: usize) -> Vec<HandParams> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(42);
    let limits = JointLimits::default();
    (0..n)
        .map(|_| random_params(&mut rng, &limits, 0.02))
        .collect()
}
