//! What a stream's results add up to: per-status counts, capture → received latency
//! (hdrhistogram), the error against ground truth, and the once-a-second watcher that prints
//! them (`watch`, `demo`, `bench`).

use anyhow::Result;
use hdrhistogram::Histogram;
use kinehand_client::prelude::*;
use kinehand_proto::{LatencySummary, STATS_STATUS_SLOTS};
use std::fmt::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Counts, latencies and ground-truth errors of received results.
pub struct Tally {
    /// Capture → received, ns, of the ok results.
    latency_ns: Histogram<u64>,
    by_status: [u64; STATS_STATUS_SLOTS],
    received: u64,
    gt_sum_mm: f64,
    gt_count: u64,
    gt_max_mm: f32,
    /// Per confidence bin (width 1 / [`CONFIDENCE_BINS`]): results with a ground-truth error
    /// and the sum of their errors, for [`Tally::confidence_ranking`].
    by_confidence: Box<[(u64, f64); CONFIDENCE_BINS + 1]>,
}

/// Bins of [`Tally`]'s confidence histogram: 0.001 wide.
const CONFIDENCE_BINS: usize = 1000;

/// How a confidence ranks frames: the mean error of the most confident 90 % and of the least
/// confident 10 % of the results with ground truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConfidenceRanking {
    pub top_90_mm: f64,
    pub bottom_10_mm: f64,
    pub results: u64,
}

impl Default for Tally {
    fn default() -> Self {
        Tally {
            // 1 ns to 60 s at 3 significant digits: allocated once.
            latency_ns: Histogram::new_with_bounds(1, 60_000_000_000, 3)
                .expect("valid histogram bounds"),
            by_status: [0; STATS_STATUS_SLOTS],
            received: 0,
            gt_sum_mm: 0.0,
            gt_count: 0,
            gt_max_mm: 0.0,
            by_confidence: Box::new([(0, 0.0); CONFIDENCE_BINS + 1]),
        }
    }
}

impl Tally {
    /// Counts a result received at `received_ns` (`CLOCK_MONOTONIC`).
    pub fn record(&mut self, r: &PoseResult, received_ns: u64) {
        self.received += 1;
        self.by_status[Stats::out_slot(r.status)] += 1;
        if r.status == Status::OK {
            self.latency_ns
                .saturating_record(r.age_ns(received_ns).max(1));
        }
        // The hand the service scored (with two hands, the labelled one).
        let scored = r
            .hands()
            .find_map(|h| h.gt_error_mm.map(|e| (e, h.confidence)));
        if let Some((e, confidence)) = scored.filter(|(e, _)| e.is_finite()) {
            self.gt_sum_mm += f64::from(e);
            self.gt_count += 1;
            self.gt_max_mm = self.gt_max_mm.max(e);
            if confidence.is_finite() {
                let bin = (confidence.clamp(0.0, 1.0) * CONFIDENCE_BINS as f32).round() as usize;
                let b = &mut self.by_confidence[bin];
                b.0 += 1;
                b.1 += f64::from(e);
            }
        }
    }

    pub fn reset(&mut self) {
        self.latency_ns.reset();
        self.by_status = [0; STATS_STATUS_SLOTS];
        self.received = 0;
        self.gt_sum_mm = 0.0;
        self.gt_count = 0;
        self.gt_max_mm = 0.0;
        self.by_confidence.fill((0, 0.0));
    }

    /// The mean error of the most confident 90 % of the results with ground truth against the
    /// least confident 10 % (results in the bin on the boundary are split between both at the
    /// bin's mean error); `None` below ten such results.
    pub fn confidence_ranking(&self) -> Option<ConfidenceRanking> {
        let n: u64 = self.by_confidence.iter().map(|b| b.0).sum();
        if n < 10 {
            return None;
        }
        let bottom_n = n as f64 * 0.1;
        let (mut taken, mut bottom_sum, mut all_sum) = (0.0f64, 0.0f64, 0.0f64);
        for &(count, sum) in self.by_confidence.iter() {
            all_sum += sum;
            if count == 0 || taken >= bottom_n {
                continue;
            }
            let part = (bottom_n - taken).min(count as f64);
            bottom_sum += sum * part / count as f64;
            taken += part;
        }
        Some(ConfidenceRanking {
            top_90_mm: (all_sum - bottom_sum) / (n as f64 - bottom_n),
            bottom_10_mm: bottom_sum / bottom_n,
            results: n,
        })
    }

    pub fn received(&self) -> u64 {
        self.received
    }

    pub fn count(&self, status: Status) -> u64 {
        self.by_status[Stats::out_slot(status)]
    }

    /// Latency of the ok results (capture → received), in the wire's own summary type;
    /// `None` when there were none.
    pub fn latency(&self) -> Option<LatencySummary> {
        (!self.latency_ns.is_empty()).then(|| kinehand_service::stats::summarize(&self.latency_ns))
    }

    /// Mean and max ground-truth error, mm, and over how many results.
    pub fn gt_error(&self) -> Option<(f64, f32, u64)> {
        (self.gt_count > 0).then(|| {
            (
                self.gt_sum_mm / self.gt_count as f64,
                self.gt_max_mm,
                self.gt_count,
            )
        })
    }

    /// `ok 990, late 10`: the statuses seen.
    pub fn statuses(&self) -> String {
        let mut s = String::new();
        for (slot, &n) in self.by_status.iter().enumerate() {
            if n > 0 {
                if !s.is_empty() {
                    s.push_str(", ");
                }
                let name = if slot + 1 == STATS_STATUS_SLOTS {
                    "other".to_owned()
                } else {
                    Status(slot as u32).to_string()
                };
                let _ = write!(s, "{name} {n}");
            }
        }
        if s.is_empty() {
            s.push_str("no results");
        }
        s
    }

    /// One line for `seconds` of results.
    pub fn line(&self, seconds: f64) -> String {
        let mut s = format!("{:7.1} results/s", self.received as f64 / seconds.max(1e-9));
        match self.latency() {
            Some(l) => {
                let _ = write!(
                    s,
                    "  latency ms p50 {:.2} p99 {:.2} p99.9 {:.2} max {:.2}",
                    l.p50_ms(),
                    l.p99_ms(),
                    l.p999_ms(),
                    l.max_ms()
                );
            }
            None => s.push_str("  latency: no ok results"),
        }
        let _ = write!(s, "  [{}]", self.statuses());
        if let Some((mean, _, _)) = self.gt_error() {
            let _ = write!(s, "  gt error {mean:.1} mm");
        }
        s
    }

    /// The summary table over `seconds`.
    pub fn table(&self, seconds: f64) -> String {
        let mut s = String::new();
        let total = self.received;
        let _ = writeln!(
            s,
            "summary: {total} results in {seconds:.1} s ({:.1} results/s)",
            total as f64 / seconds.max(1e-9)
        );
        let _ = writeln!(s, "  {:<12} {:>10} {:>8}", "status", "results", "share");
        for (slot, &n) in self.by_status.iter().enumerate() {
            let known = slot < Status::ALL.len();
            if known || n > 0 {
                let name = if known {
                    Status(slot as u32).name().to_owned()
                } else {
                    "other".into()
                };
                let share = if total > 0 {
                    100.0 * n as f64 / total as f64
                } else {
                    0.0
                };
                let _ = writeln!(s, "  {name:<12} {n:>10} {share:>7.2}%");
            }
        }
        match self.latency() {
            Some(l) => {
                let _ = writeln!(
                    s,
                    "  latency (capture → received, ok results): p50 {:.2} ms, p99 {:.2} ms, p99.9 {:.2} ms, max {:.2} ms",
                    l.p50_ms(), l.p99_ms(), l.p999_ms(), l.max_ms()
                );
            }
            None => s.push_str("  latency: no ok results\n"),
        }
        match self.gt_error() {
            Some((mean, max, n)) => {
                let _ = writeln!(
                    s,
                    "  mean joint error vs ground truth: {mean:.1} mm over {n} results (worst frame {max:.1} mm)"
                );
            }
            None => s.push_str("  mean joint error vs ground truth: no frames with ground truth\n"),
        }
        if let Some(c) = self.confidence_ranking() {
            let _ = writeln!(
                s,
                "  confidence: mean error of the most confident 90 % {:.1} mm, of the least confident 10 % {:.1} mm ({} results)",
                c.top_90_mm, c.bottom_10_mm, c.results
            );
        }
        s
    }
}

/// Receives results and prints a [`Tally::line`] once a second; keeps the total.
pub struct Watcher {
    pub total: Tally,
    second: Tally,
    started: Instant,
    next_tick: Instant,
    tick_start: Instant,
    seconds_printed: u64,
    last_stats: Option<Stats>,
}

impl Default for Watcher {
    fn default() -> Self {
        Self::new()
    }
}

impl Watcher {
    pub fn new() -> Self {
        let now = Instant::now();
        Watcher {
            total: Tally::default(),
            second: Tally::default(),
            started: now,
            next_tick: now + Duration::from_secs(1),
            tick_start: now,
            seconds_printed: 0,
            last_stats: None,
        }
    }

    /// Seconds since the watcher started.
    pub fn seconds(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }

    /// Waits for one result (until the next once-a-second line, `end`, or a stop), counts
    /// it and hands it to `on_result`; prints the line when its second is over.
    pub fn step(
        &mut self,
        consumer: &Consumer,
        stats: Option<&StatsConsumer>,
        end: Option<Instant>,
        stop: &AtomicBool,
        mut on_result: impl FnMut(&PoseResult),
    ) -> Result<()> {
        let now = Instant::now();
        let until = end.map_or(self.next_tick, |e| e.min(self.next_tick));
        // Short waits, so that a stop flag is seen soon.
        let wait = until
            .saturating_duration_since(now)
            .min(Duration::from_millis(100));
        if let Some(r) = consumer.next(wait)?.result() {
            let received = monotonic_ns();
            self.total.record(&r, received);
            self.second.record(&r, received);
            on_result(&r);
        }
        if let Some(stats) = stats {
            if let Some(s) = stats.latest()? {
                self.last_stats = Some(s);
            }
        }
        let now = Instant::now();
        if now >= self.next_tick && !stop.load(Ordering::Relaxed) {
            self.seconds_printed += 1;
            let span = (now - self.tick_start).as_secs_f64();
            let mut line = format!("{:>4} s {}", self.seconds_printed, self.second.line(span));
            if let Some(s) = self.last_stats.take() {
                let e2e = &s.interval.end_to_end;
                let secs = s.interval_ns as f64 * 1e-9;
                if secs > 0.0 && e2e.count > 0 {
                    let _ = write!(
                        line,
                        "  (service: {:.0}/s, p99 {:.2} ms capture → published)",
                        e2e.count as f64 / secs,
                        e2e.p99_ns as f64 * 1e-6
                    );
                }
            }
            println!("{line}");
            self.second.reset();
            self.tick_start = now;
            self.next_tick += Duration::from_secs(1);
            if self.next_tick < now {
                self.next_tick = now + Duration::from_secs(1);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(confidence: f32, error_mm: f32) -> PoseResult {
        PoseResult {
            has_pose: 1,
            has_gt_error: 1,
            gt_error_mm: error_mm,
            confidence,
            ..PoseResult::default()
        }
    }

    #[test]
    fn the_confidence_ranking_splits_at_ten_percent() {
        let mut t = Tally::default();
        // 18 good frames (confidence 0.9, 10 mm) and 2 bad ones (0.2, 40 mm).
        for _ in 0..18 {
            t.record(&result(0.9, 10.0), 0);
        }
        for _ in 0..2 {
            t.record(&result(0.2, 40.0), 0);
        }
        let c = t.confidence_ranking().expect("20 results");
        assert_eq!(c.results, 20);
        assert!((c.bottom_10_mm - 40.0).abs() < 1e-9, "{c:?}");
        assert!((c.top_90_mm - 10.0).abs() < 1e-9, "{c:?}");
        // A confidence that does not rank: both halves have the mean error.
        let mut flat = Tally::default();
        for i in 0..20 {
            flat.record(&result(0.5, if i % 2 == 0 { 10.0 } else { 30.0 }), 0);
        }
        let c = flat.confidence_ranking().expect("20 results");
        assert!((c.bottom_10_mm - 20.0).abs() < 1e-9 && (c.top_90_mm - 20.0).abs() < 1e-9);
        // Too few results, or none without a pose.
        let mut few = Tally::default();
        few.record(&result(0.5, 10.0), 0);
        assert_eq!(few.confidence_ranking(), None);
        t.reset();
        assert_eq!(t.confidence_ranking(), None);
    }
}
