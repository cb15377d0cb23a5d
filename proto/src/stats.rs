use iceoryx2::prelude::ZeroCopySend;

use crate::{Status, WIRE_VERSION};

/// Slots of [`Stats::frames_out`]: one per status code 0..=6, the last for every code ≥ 7, so
/// a newer service's extra statuses still add up.
pub const STATS_STATUS_SLOTS: usize = 8;

/// Entries of [`Stats::per_stream`]: as many as a service may serve streams.
pub const STATS_STREAM_SLOTS: usize = 64;

/// What happened to one stream's frames before any answer ([`Stats::per_stream`]).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("kinehand::StreamCounters")]
pub struct StreamCounters {
    /// The stream id.
    pub stream: u32,
    /// 1 for an entry in use (the first [`Stats::streams`] entries), else 0.
    pub in_use: u32,
    /// Frames received on this stream.
    pub frames_in: u64,
    /// Frames the service never received: skipped sequence numbers (overwritten in a full
    /// subscriber buffer, or lost on the producer's side); see [`PoseResult::frames_lost`](crate::PoseResult::frames_lost).
    pub frames_lost: u64,
    /// Times the sequence went back: a producer restarted (or a second one joined).
    pub producer_restarts: u64,
}

/// Latency percentiles of one stage, nanoseconds (0 when `count` is 0).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("kinehand::LatencySummary")]
pub struct LatencySummary {
    /// Samples recorded.
    pub count: u64,
    /// Mean.
    pub mean_ns: u64,
    /// Median.
    pub p50_ns: u64,
    /// 99th percentile.
    pub p99_ns: u64,
    /// 99.9th percentile.
    pub p999_ns: u64,
    /// Maximum.
    pub max_ns: u64,
}

impl LatencySummary {
    /// The median, ms.
    pub fn p50_ms(&self) -> f64 {
        self.p50_ns as f64 * 1e-6
    }
    /// The 99th percentile, ms.
    pub fn p99_ms(&self) -> f64 {
        self.p99_ns as f64 * 1e-6
    }
    /// The 99.9th percentile, ms.
    pub fn p999_ms(&self) -> f64 {
        self.p999_ns as f64 * 1e-6
    }
    /// The maximum, ms.
    pub fn max_ms(&self) -> f64 {
        self.max_ns as f64 * 1e-6
    }
    /// The mean, ms.
    pub fn mean_ms(&self) -> f64 {
        self.mean_ns as f64 * 1e-6
    }
}

/// Latency summaries per stage (the stages of [`StageTimings`](crate::StageTimings) plus end to
/// end).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("kinehand::StageLatencies")]
pub struct StageLatencies {
    /// Received → worker start.
    pub queue: LatencySummary,
    /// Pre-processing.
    pub preprocess: LatencySummary,
    /// Cascade per batch.
    pub inference: LatencySummary,
    /// FKINE and assembly.
    pub postprocess: LatencySummary,
    /// Received → published.
    pub total: LatencySummary,
    /// Capture → published (includes the transport and the producer's clock).
    pub end_to_end: LatencySummary,
}

/// The payload of the stats service ([`stats_service`](crate::stats_service)), published by the
/// service once a second. Counters are cumulative since start; consumers get rates from the
/// difference of two messages. Size 2768 bytes, alignment 8.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("kinehand::Stats")]
pub struct Stats {
    /// [`WIRE_VERSION`] of the writer.
    pub wire_version: u32,
    /// Streams served.
    pub streams: u32,
    /// Inference workers.
    pub workers: u32,
    /// Written as 0.
    pub reserved: u32,
    /// When this message was published, `CLOCK_MONOTONIC` ns.
    pub published_ns: u64,
    /// Time since the service started, ns.
    pub uptime_ns: u64,
    /// Length of the window `interval` covers, ns (about 1 s).
    pub interval_ns: u64,
    /// Frames received, all streams.
    pub frames_in: u64,
    /// Results published, by status code ([`Stats::out_slot`]).
    pub frames_out: [u64; STATS_STATUS_SLOTS],
    /// Sequence numbers skipped by producers' streams: frames lost before the service saw
    /// them (e.g. overwritten in a full subscriber buffer). The sum of
    /// [`StreamCounters::frames_lost`].
    pub frames_gap: u64,
    /// Inference batches run.
    pub batches: u64,
    /// Results that could not be published (counted here, not as answered).
    pub publish_errors: u64,
    /// Frames refused because the frame memory budget was spent (answered `late`, reason
    /// `memory-budget`), all streams.
    pub memory_refused: u64,
    /// Latencies over the last `interval_ns`.
    pub interval: StageLatencies,
    /// Latencies since start.
    pub cumulative: StageLatencies,
    /// Per stream, in the service's configuration order; the first [`Stats::streams`]
    /// entries are in use.
    pub per_stream: [StreamCounters; STATS_STREAM_SLOTS],
}

impl Default for Stats {
    fn default() -> Self {
        Self {
            wire_version: WIRE_VERSION,
            streams: 0,
            workers: 0,
            reserved: 0,
            published_ns: 0,
            uptime_ns: 0,
            interval_ns: 0,
            frames_in: 0,
            frames_out: [0; STATS_STATUS_SLOTS],
            frames_gap: 0,
            batches: 0,
            publish_errors: 0,
            memory_refused: 0,
            interval: StageLatencies::default(),
            cumulative: StageLatencies::default(),
            per_stream: [StreamCounters::default(); STATS_STREAM_SLOTS],
        }
    }
}

impl Stats {
    /// The [`Stats::frames_out`] slot of a status.
    pub fn out_slot(status: Status) -> usize {
        (status.0 as usize).min(STATS_STATUS_SLOTS - 1)
    }

    /// Counts one published result of `status`.
    pub fn count_out(&mut self, status: Status) {
        let slot = Self::out_slot(status);
        self.frames_out[slot] = self.frames_out[slot].saturating_add(1);
    }

    /// Results published of `status`.
    pub fn out(&self, status: Status) -> u64 {
        self.frames_out[Self::out_slot(status)]
    }

    /// Results published, all statuses.
    pub fn frames_out_total(&self) -> u64 {
        self.frames_out.iter().sum()
    }

    /// The counters of `stream`, when the service serves it.
    pub fn stream(&self, stream: u32) -> Option<&StreamCounters> {
        self.per_stream
            .iter()
            .take(self.streams as usize)
            .find(|c| c.in_use == 1 && c.stream == stream)
    }
}
