//! iceoryx2 service names. Frames and results are per stream; stats are per service instance.
//! Each pub-sub service has an event service of the same name (iceoryx2 keys services by name
//! *and* messaging pattern) whose notifications wake the receiving side.

/// The prefix of a production deployment. Tests pass a unique one ([`unique_prefix`]) so that
/// parallel runs never see each other's services.
pub const DEFAULT_PREFIX: &str = "kinehand";

/// Name of the frames service of `stream`: payload `[u16]` pixels, user header
/// [`FrameHeader`](crate::FrameHeader).
pub fn frames_service(prefix: &str, stream: u32) -> String {
    format!("{prefix}/stream/{stream}/frames")
}

/// Name of the results service of `stream`: payload [`PoseResult`](crate::PoseResult).
pub fn results_service(prefix: &str, stream: u32) -> String {
    format!("{prefix}/stream/{stream}/results")
}

/// Name of the stats service: payload [`Stats`](crate::Stats), published once a second.
pub fn stats_service(prefix: &str) -> String {
    format!("{prefix}/stats")
}

/// A prefix no other process uses: `kinehand-{tag}-{pid}-{monotonic ns}`. For tests and
/// benchmarks that must not meet a running service or a parallel test.
pub fn unique_prefix(tag: &str) -> String {
    format!(
        "kinehand-{tag}-{}-{}",
        std::process::id(),
        crate::monotonic_ns()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_distinct_per_stream_and_prefix() {
        assert_eq!(frames_service("kinehand", 0), "kinehand/stream/0/frames");
        assert_eq!(results_service("kinehand", 3), "kinehand/stream/3/results");
        assert_eq!(stats_service("kinehand"), "kinehand/stats");
        assert_ne!(frames_service("a", 1), frames_service("a", 2));
        assert_ne!(frames_service("a", 1), results_service("a", 1));
        assert_ne!(unique_prefix("t"), unique_prefix("t"));
    }
}
