//! Latency histograms (hdrhistogram) per stage and end to end, status counts, and the
//! summary table printed at exit.
//!
//! Stage latencies are recorded for the results that carry a pose (`ok`): those are the
//! latencies an application lives with. Frames answered without a pose (late, bad frame,
//! no hand) are counted by status and reason, and their end-to-end latency goes into one
//! more histogram ([`Histograms::end_to_end_all`]) shown in the summary.

use std::collections::BTreeMap;
use std::fmt;

use hdrhistogram::Histogram;
use kinehand_proto::{LatencySummary, PoseResult, Reason, StageLatencies, Stats, Status};

/// Highest value a histogram tracks, ns (one minute; larger values are clamped to it).
const HIGHEST_NS: u64 = 60_000_000_000;

fn histogram() -> Histogram<u64> {
    // 3 significant figures over 1 ns … 60 s: fixed size, so recording never allocates.
    Histogram::new_with_bounds(1, HIGHEST_NS, 3).expect("valid histogram bounds")
}

/// Summary numbers of one histogram, ns (all zero for an empty one).
pub fn summarize(h: &Histogram<u64>) -> LatencySummary {
    if h.is_empty() {
        return LatencySummary::default();
    }
    LatencySummary {
        count: h.len(),
        mean_ns: h.mean() as u64,
        p50_ns: h.value_at_quantile(0.5),
        p99_ns: h.value_at_quantile(0.99),
        p999_ns: h.value_at_quantile(0.999),
        max_ns: h.max(),
    }
}

/// One set of histograms: the stages of [`kinehand_proto::StageTimings`] and end to end.
pub struct Histograms {
    /// Received → worker start.
    pub queue: Histogram<u64>,
    /// Localization and pre-processing.
    pub preprocess: Histogram<u64>,
    /// The cascade per batch (incl. FKINE and the back-transform).
    pub inference: Histogram<u64>,
    /// Result assembly.
    pub postprocess: Histogram<u64>,
    /// Received → published.
    pub total: Histogram<u64>,
    /// Capture → published, `ok` results.
    pub end_to_end: Histogram<u64>,
    /// Capture → published, every result whatever its status.
    pub end_to_end_all: Histogram<u64>,
}

impl Default for Histograms {
    fn default() -> Self {
        Histograms {
            queue: histogram(),
            preprocess: histogram(),
            inference: histogram(),
            postprocess: histogram(),
            total: histogram(),
            end_to_end: histogram(),
            end_to_end_all: histogram(),
        }
    }
}

impl Histograms {
    /// Records one published result.
    pub fn record(&mut self, r: &PoseResult) {
        let e2e = r.published_ns.saturating_sub(r.capture_ns).max(1);
        self.end_to_end_all.saturating_record(e2e);
        if r.status != Status::OK {
            return;
        }
        let t = &r.timings;
        self.queue.saturating_record(t.queue_ns.max(1));
        self.preprocess.saturating_record(t.preprocess_ns.max(1));
        self.inference.saturating_record(t.inference_ns.max(1));
        self.postprocess.saturating_record(t.postprocess_ns.max(1));
        self.total.saturating_record(t.total_ns.max(1));
        self.end_to_end.saturating_record(e2e);
    }

    /// Empties every histogram (keeps their memory).
    pub fn reset(&mut self) {
        for h in self.all_mut() {
            h.reset();
        }
    }

    /// Adds `other` into these.
    pub fn add(&mut self, other: &Histograms) {
        for (a, b) in self.all_mut().into_iter().zip(other.all()) {
            // Same bounds on both sides, so this cannot fail.
            let _ = a.add(b);
        }
    }

    fn all(&self) -> [&Histogram<u64>; 7] {
        [
            &self.queue,
            &self.preprocess,
            &self.inference,
            &self.postprocess,
            &self.total,
            &self.end_to_end,
            &self.end_to_end_all,
        ]
    }

    fn all_mut(&mut self) -> [&mut Histogram<u64>; 7] {
        [
            &mut self.queue,
            &mut self.preprocess,
            &mut self.inference,
            &mut self.postprocess,
            &mut self.total,
            &mut self.end_to_end,
            &mut self.end_to_end_all,
        ]
    }

    /// The wire form of the stage latencies.
    pub fn latencies(&self) -> StageLatencies {
        StageLatencies {
            queue: summarize(&self.queue),
            preprocess: summarize(&self.preprocess),
            inference: summarize(&self.inference),
            postprocess: summarize(&self.postprocess),
            total: summarize(&self.total),
            end_to_end: summarize(&self.end_to_end),
        }
    }

    fn rows(&self) -> [(&'static str, LatencySummary); 7] {
        [
            ("queue", summarize(&self.queue)),
            ("preprocess", summarize(&self.preprocess)),
            ("inference (batch)", summarize(&self.inference)),
            ("postprocess", summarize(&self.postprocess)),
            ("service total", summarize(&self.total)),
            ("end to end (ok)", summarize(&self.end_to_end)),
            ("end to end (all)", summarize(&self.end_to_end_all)),
        ]
    }
}

/// Counts per status and per reason.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Counts {
    /// Results published, by [`Stats::out_slot`].
    pub by_status: [u64; kinehand_proto::STATS_STATUS_SLOTS],
    /// Results published by reason code (entries appear once per code, then are updated in
    /// place).
    pub by_reason: BTreeMap<u32, u64>,
}

impl Counts {
    /// Counts one published result.
    pub fn count(&mut self, r: &PoseResult) {
        let slot = Stats::out_slot(r.status);
        self.by_status[slot] += 1;
        *self.by_reason.entry(r.reason.0).or_insert(0) += 1;
    }

    /// Results of `status`.
    pub fn of(&self, status: Status) -> u64 {
        self.by_status[Stats::out_slot(status)]
    }

    /// All results.
    pub fn total(&self) -> u64 {
        self.by_status.iter().sum()
    }
}

/// What the service did, for the table printed at exit.
pub struct Summary {
    /// Seconds served.
    pub seconds: f64,
    /// Frames received, all streams.
    pub frames_in: u64,
    /// Frames lost before the service saw them (sequence gaps).
    pub frames_gap: u64,
    /// Inference batches run.
    pub batches: u64,
    /// Results that could not be published (transport errors).
    pub publish_errors: u64,
    /// Results published by status / reason.
    pub counts: Counts,
    /// Latencies since start.
    pub histograms: Histograms,
}

impl Summary {
    /// Results published of `status`.
    pub fn count(&self, status: Status) -> u64 {
        self.counts.of(status)
    }
}

impl fmt::Debug for Summary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Summary")
            .field("seconds", &self.seconds)
            .field("frames_in", &self.frames_in)
            .field("counts", &self.counts)
            .finish_non_exhaustive()
    }
}

fn ms(ns: u64) -> f64 {
    ns as f64 * 1e-6
}

impl fmt::Display for Summary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let out = self.counts.total();
        let rate = if self.seconds > 0.0 {
            out as f64 / self.seconds
        } else {
            0.0
        };
        writeln!(
            f,
            "kinehand-service summary: {:.1} s, {} frames in, {} results out ({rate:.1}/s), {} batches ({:.2} frames/batch), {} lost before the service (sequence gaps), {} publish errors",
            self.seconds,
            self.frames_in,
            out,
            self.batches,
            if self.batches > 0 {
                self.counts.of(Status::OK) as f64 / self.batches as f64
            } else {
                0.0
            },
            self.frames_gap,
            self.publish_errors,
        )?;
        writeln!(f, "{:<14} {:>10} {:>8}", "status", "frames", "share")?;
        for status in Status::ALL {
            let n = self.counts.of(status);
            let share = if out > 0 {
                100.0 * n as f64 / out as f64
            } else {
                0.0
            };
            writeln!(f, "{:<14} {:>10} {:>7.2}%", status.name(), n, share)?;
        }
        let unknown = self.counts.by_status[kinehand_proto::STATS_STATUS_SLOTS - 1];
        if unknown > 0 {
            writeln!(f, "{:<14} {:>10}", "other", unknown)?;
        }
        for (&code, &n) in &self.counts.by_reason {
            if code != 0 {
                writeln!(f, "  reason {:<20} {:>10}", Reason(code).name(), n)?;
            }
        }
        writeln!(
            f,
            "{:<18} {:>9} {:>10} {:>10} {:>10} {:>10} {:>10}",
            "stage (ms)", "count", "mean", "p50", "p99", "p99.9", "max"
        )?;
        for (name, s) in self.histograms.rows() {
            writeln!(
                f,
                "{:<18} {:>9} {:>10.3} {:>10.3} {:>10.3} {:>10.3} {:>10.3}",
                name,
                s.count,
                ms(s.mean_ns),
                ms(s.p50_ns),
                ms(s.p99_ns),
                ms(s.p999_ns),
                ms(s.max_ns)
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_ok_stages_and_every_end_to_end() {
        let mut h = Histograms::default();
        let mut c = Counts::default();
        let mut r = PoseResult {
            capture_ns: 1_000,
            published_ns: 3_001_000,
            ..PoseResult::default()
        };
        r.timings.queue_ns = 500_000;
        r.timings.total_ns = 2_000_000;
        h.record(&r);
        c.count(&r);
        let mut late = r;
        late.set_status(Status::LATE, Reason::OVER_BUDGET, "late");
        h.record(&late);
        c.count(&late);
        let l = h.latencies();
        assert_eq!(l.queue.count, 1);
        assert_eq!(l.end_to_end.count, 1);
        assert!((l.end_to_end.p50_ns as f64 - 3e6).abs() < 3e6 * 1e-3);
        assert_eq!(h.end_to_end_all.len(), 2);
        assert_eq!(c.of(Status::OK), 1);
        assert_eq!(c.of(Status::LATE), 1);
        assert_eq!(c.by_reason[&Reason::OVER_BUDGET.0], 1);
        let mut sum = Histograms::default();
        sum.add(&h);
        sum.add(&h);
        assert_eq!(sum.end_to_end_all.len(), 4);
        h.reset();
        assert_eq!(h.latencies(), StageLatencies::default());
        let text = Summary {
            seconds: 1.0,
            frames_in: 2,
            frames_gap: 0,
            batches: 1,
            publish_errors: 0,
            counts: c,
            histograms: sum,
        }
        .to_string();
        assert!(text.contains("late"), "{text}");
        assert!(text.contains("p99.9"), "{text}");
        assert!(text.contains("over-budget"), "{text}");
    }
}
