/// `CLOCK_MONOTONIC` in nanoseconds: the one clock of every timestamp that crosses a process
/// boundary (DESIGN.md §1). `std::time::Instant` is the same clock on Linux but opaque, so it cannot
/// travel between processes; rustix reads it through the vDSO without `unsafe`.
pub fn monotonic_ns() -> u64 {
    let ts = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    // CLOCK_MONOTONIC is never negative; u64 nanoseconds last 584 years of uptime.
    (ts.tv_sec as u64)
        .wrapping_mul(1_000_000_000)
        .wrapping_add(ts.tv_nsec as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_is_non_decreasing_and_ticks() {
        let a = monotonic_ns();
        let b = monotonic_ns();
        assert!(b >= a);
        std::thread::sleep(std::time::Duration::from_millis(2));
        assert!(monotonic_ns() > a);
    }
}
