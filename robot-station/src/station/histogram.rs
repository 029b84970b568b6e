//! The station's latency and loop-timing histograms, on `hdrhistogram`: allocated once with
//! fixed bounds before the loop starts, so recording a sample on the control thread never
//! allocates and memory stays bounded however long the station runs.

/// Microseconds from 1 µs to [`Self::MAX_US`] (10 s; larger values count as 10 s, a value
/// that is not finite or not above 0 as 0), three significant digits (0.1 %).
#[derive(Clone, Debug)]
pub struct Histogram {
    h: hdrhistogram::Histogram<u64>,
}

impl Histogram {
    /// The largest value told apart.
    pub const MAX_US: u64 = 10_000_000;

    pub fn new() -> Histogram {
        Histogram {
            h: hdrhistogram::Histogram::new_with_bounds(1, Self::MAX_US, 3)
                .expect("fixed, valid bounds"),
        }
    }

    pub fn record(&mut self, us: f64) {
        let v = if us.is_finite() && us > 0.0 {
            us.round().min(Self::MAX_US as f64) as u64
        } else {
            0
        };
        self.h.saturating_record(v);
    }

    /// The q-quantile, µs (to 0.1 %), 0 without samples.
    pub fn quantile(&self, q: f64) -> f64 {
        if self.h.is_empty() {
            return 0.0;
        }
        self.h.value_at_quantile(q) as f64
    }
}

impl Default for Histogram {
    fn default() -> Self {
        Histogram::new()
    }
}

#[cfg(test)]
mod tests {
    use super::Histogram;

    #[test]
    fn histogram_quantiles() {
        let mut h = Histogram::new();
        assert_eq!(h.quantile(0.5), 0.0);
        for us in 1..=1000 {
            h.record(us as f64);
        }
        assert_eq!(h.quantile(0.5), 500.0);
        assert_eq!(h.quantile(0.99), 990.0);
        h.record(1e9);
        h.record(f64::NAN);
        let top = h.quantile(1.0);
        assert!(
            (top - Histogram::MAX_US as f64).abs() <= 1e-3 * Histogram::MAX_US as f64,
            "overflow counts as the bound: {top}"
        );
        // three significant digits: 150.2 ms reads within 0.1 %
        let mut slow = Histogram::new();
        for _ in 0..10 {
            slow.record(150_200.0);
        }
        assert!((slow.quantile(0.5) - 150_200.0).abs() <= 150.0);
    }
}
