//! The control loop's timing (lateness and work time per tick, deadline misses) and the
//! histogram behind its quantiles.

use std::time::Duration;

use crate::protocol::LoopStatus;

fn micros(d: Duration) -> f64 {
    d.as_secs_f64() * 1e6
}

/// Lateness and work-time histogram: 1 µs bins to 1 ms, 10 µs to 11 ms, 1 ms to 1 s.
#[derive(Clone, Debug)]
struct Histogram {
    bins: Vec<u64>,
    count: u64,
    max_us: f64,
}

impl Histogram {
    const BINS: usize = 1000 + 1000 + 990 + 1;

    fn new() -> Self {
        Self {
            bins: vec![0; Self::BINS],
            count: 0,
            max_us: 0.0,
        }
    }

    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
    fn bin(us: f64) -> usize {
        let us = us.max(0.0);
        if us < 1000.0 {
            us as usize
        } else if us < 11_000.0 {
            1000 + ((us - 1000.0) / 10.0) as usize
        } else if us < 1_001_000.0 {
            2000 + ((us - 11_000.0) / 1000.0) as usize
        } else {
            Self::BINS - 1
        }
    }

    #[allow(clippy::cast_precision_loss)]
    fn bin_floor(bin: usize) -> f64 {
        if bin < 1000 {
            bin as f64
        } else if bin < 2000 {
            1000.0 + 10.0 * (bin - 1000) as f64
        } else {
            11_000.0 + 1000.0 * (bin - 2000) as f64
        }
    }

    fn record(&mut self, us: f64) {
        self.bins[Self::bin(us)] += 1;
        self.count += 1;
        self.max_us = self.max_us.max(us);
    }

    /// The `q` quantile, to the bin's lower edge, µs.
    #[allow(
        clippy::cast_precision_loss,
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss
    )]
    fn quantile(&self, q: f64) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let rank = ((self.count as f64 * q).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, &n) in self.bins.iter().enumerate() {
            seen += n;
            if seen >= rank {
                return Self::bin_floor(i).min(self.max_us);
            }
        }
        self.max_us
    }
}

/// The control loop's timing: how late each tick woke after its deadline, how long its work
/// took, and the deadlines it missed (a tick whose work ran past the next deadline).
#[derive(Debug)]
pub(super) struct Timing {
    late: Histogram,
    busy: Histogram,
    ticks: u64,
    misses: u64,
    last_late_us: f64,
    last_busy_us: f64,
    status: LoopStatus,
}

impl Timing {
    /// No ticks yet; `realtime`: whether the loop runs at a real-time priority.
    pub(super) fn new(realtime: bool) -> Self {
        Self {
            late: Histogram::new(),
            busy: Histogram::new(),
            ticks: 0,
            misses: 0,
            last_late_us: 0.0,
            last_busy_us: 0.0,
            status: LoopStatus {
                realtime,
                ..LoopStatus::default()
            },
        }
    }

    /// A tick woke `late` after its deadline (the tick's telemetry reports it).
    pub(super) fn woke(&mut self, late: Duration) {
        self.last_late_us = micros(late);
    }

    /// The tick's work took `busy`; `missed`: it ran past the next deadline.
    pub(super) fn worked(&mut self, busy: Duration, missed: bool) {
        self.last_busy_us = micros(busy);
        self.late.record(self.last_late_us);
        self.busy.record(self.last_busy_us);
        self.ticks += 1;
        if missed {
            self.misses += 1;
        }
    }

    /// How late the latest tick woke, µs.
    pub(super) fn last_late_us(&self) -> f64 {
        self.last_late_us
    }

    /// The deadlines missed so far.
    pub(super) fn misses(&self) -> u64 {
        self.misses
    }

    /// The loop's status for telemetry at `period` s.
    pub(super) fn status(&mut self, period: f64) -> LoopStatus {
        // Quantiles scan the histogram: refresh them a few times a second, not every tick.
        if self.ticks % 16 == 1 || self.status.ticks == 0 {
            self.status.late_p50_us = self.late.quantile(0.5);
            self.status.late_p99_us = self.late.quantile(0.99);
            self.status.busy_p99_us = self.busy.quantile(0.99);
        }
        self.status.period_s = period;
        self.status.ticks = self.ticks;
        self.status.deadline_misses = self.misses;
        self.status.late_us = self.last_late_us;
        self.status.late_max_us = self.late.max_us;
        self.status.busy_us = self.last_busy_us;
        self.status
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_histogram_finds_quantiles() {
        let mut h = Histogram::new();
        for us in 0..1000 {
            h.record(f64::from(us));
        }
        assert_eq!(h.quantile(0.5), 499.0);
        assert_eq!(h.quantile(0.99), 989.0);
        h.record(5000.0);
        h.record(50_000.0);
        assert_eq!(h.max_us, 50_000.0);
        assert_eq!(h.quantile(1.0), 50_000.0);
        assert_eq!(Histogram::bin_floor(Histogram::bin(5_005.0)), 5_000.0);
        assert_eq!(Histogram::bin(1e9), Histogram::BINS - 1);
    }
}
