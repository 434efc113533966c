//! Wake-up latency histograms: 1 µs bins from 0 up to a fixed limit plus an overflow count,
//! allocated once before the run so recording a sample never allocates.

use serde::Serialize;

/// Counts of latencies in 1 µs bins (`bins[k]` counts latencies in `[k, k+1)` µs), the
/// samples past the last bin, and the exact worst latency when it is known.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Histogram {
    bins: Vec<u64>,
    overflow: u64,
    total: u64,
    /// Worst latency, ns (0 when no sample). For cyclictest histograms this is its reported
    /// maximum in µs times 1000.
    max_ns: u64,
}

/// p50, p99 and max of a histogram, µs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Summary {
    /// Samples.
    pub samples: u64,
    /// Median latency, µs (bin floor; past the last bin it is the limit).
    pub p50_us: u64,
    /// 99th percentile, µs.
    pub p99_us: u64,
    /// Worst latency, µs (truncated, as cyclictest reports it).
    pub max_us: u64,
    /// Mean, µs, from bin floors (overflowed samples count at the limit).
    pub mean_us: f64,
    /// Samples past the last bin.
    pub overflow: u64,
}

impl Histogram {
    /// An empty histogram of `max_us` bins of 1 µs.
    pub fn new(max_us: usize) -> Self {
        Histogram {
            bins: vec![0; max_us.max(1)],
            overflow: 0,
            total: 0,
            max_ns: 0,
        }
    }

    /// Built from counts per 1 µs bin, an overflow count and the worst latency in µs (what
    /// cyclictest prints).
    pub fn from_counts(bins: Vec<u64>, overflow: u64, max_us: u64) -> Self {
        let total = bins.iter().sum::<u64>() + overflow;
        Histogram {
            bins,
            overflow,
            total,
            max_ns: max_us.saturating_mul(1000),
        }
    }

    /// Record one latency. Never allocates.
    pub fn record_ns(&mut self, ns: u64) {
        let us = (ns / 1000) as usize;
        match self.bins.get_mut(us) {
            Some(b) => *b += 1,
            None => self.overflow += 1,
        }
        self.total += 1;
        self.max_ns = self.max_ns.max(ns);
    }

    /// Number of 1 µs bins.
    pub fn limit_us(&self) -> usize {
        self.bins.len()
    }

    /// Samples past the last bin.
    pub fn overflow(&self) -> u64 {
        self.overflow
    }

    /// Every sample.
    pub fn total(&self) -> u64 {
        self.total
    }

    /// Worst latency, ns.
    pub fn max_ns(&self) -> u64 {
        self.max_ns
    }

    /// The smallest latency (bin floor, µs) at or below which at least `q` of the samples
    /// lie; the limit when that falls among the overflowed samples; 0 when empty.
    pub fn quantile_us(&self, q: f64) -> u64 {
        if self.total == 0 {
            return 0;
        }
        let wanted = ((q.clamp(0.0, 1.0) * self.total as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (us, count) in self.bins.iter().enumerate() {
            seen += count;
            if seen >= wanted {
                return us as u64;
            }
        }
        self.bins.len() as u64
    }

    /// p50, p99, max and mean.
    pub fn summary(&self) -> Summary {
        let limit = self.bins.len() as u64;
        let weighted: f64 = self
            .bins
            .iter()
            .enumerate()
            .map(|(us, c)| us as f64 * *c as f64)
            .sum::<f64>()
            + limit as f64 * self.overflow as f64;
        Summary {
            samples: self.total,
            p50_us: self.quantile_us(0.50),
            p99_us: self.quantile_us(0.99),
            max_us: self.max_ns / 1000,
            mean_us: if self.total == 0 {
                0.0
            } else {
                weighted / self.total as f64
            },
            overflow: self.overflow,
        }
    }

    /// The non-empty bins as `(µs, count)` pairs.
    pub fn nonzero(&self) -> Vec<(u64, u64)> {
        self.bins
            .iter()
            .enumerate()
            .filter(|(_, c)| **c > 0)
            .map(|(us, c)| (us as u64, *c))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_are_bin_floors_and_overflow_counts_at_the_limit() {
        let mut h = Histogram::new(100);
        for ns in [10_400, 10_900, 11_000, 12_999, 50_000] {
            h.record_ns(ns);
        }
        assert_eq!(h.quantile_us(0.5), 11);
        assert_eq!(h.quantile_us(0.2), 10);
        assert_eq!(h.quantile_us(1.0), 50);
        let s = h.summary();
        assert_eq!((s.samples, s.p50_us, s.p99_us, s.max_us), (5, 11, 50, 50));
        h.record_ns(2_000_000);
        assert_eq!(h.overflow(), 1);
        assert_eq!(h.quantile_us(1.0), 100);
        assert_eq!(h.summary().max_us, 2000);
        assert_eq!(h.nonzero()[0], (10, 2));
    }

    #[test]
    fn an_empty_histogram_has_zero_figures() {
        let s = Histogram::new(10).summary();
        assert_eq!((s.samples, s.p50_us, s.p99_us, s.max_us), (0, 0, 0, 0));
        assert_eq!(s.mean_us, 0.0);
    }
}
