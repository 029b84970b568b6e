//! A fixed, allocation-free latency histogram for the control thread.

/// A fixed histogram: 1 µs bins up to [`Self::FINE_US`] (100 ms), then 1 ms bins up to
/// [`Self::MAX_US`] (10 s; larger values land in the last bin). Allocated once before the
/// loop starts, so recording a sample on the control thread never allocates and memory
/// stays bounded (110k counters) however long the station runs.
#[derive(Debug)]
pub struct Histogram {
    bins: Vec<u64>,
    n: u64,
}

impl Histogram {
    /// Where the 1 µs bins end.
    pub const FINE_US: usize = 100_000;
    /// The last bin.
    pub const MAX_US: usize = 10_000_000;
    const COARSE_US: usize = 1000;
    const BINS: usize = Self::FINE_US + (Self::MAX_US - Self::FINE_US) / Self::COARSE_US + 1;

    pub fn new() -> Histogram {
        Histogram {
            bins: vec![0; Self::BINS],
            n: 0,
        }
    }

    fn bin(us: f64) -> usize {
        if !(us.is_finite() && us > 0.0) {
            return 0;
        }
        let us = us.round().min(Self::MAX_US as f64) as usize;
        if us <= Self::FINE_US {
            us
        } else {
            Self::FINE_US + (us - Self::FINE_US).div_ceil(Self::COARSE_US)
        }
    }

    /// The value a bin stands for, µs (its upper edge).
    fn value(bin: usize) -> f64 {
        if bin <= Self::FINE_US {
            bin as f64
        } else {
            (Self::FINE_US + (bin - Self::FINE_US) * Self::COARSE_US) as f64
        }
    }

    pub fn record(&mut self, us: f64) {
        self.bins[Self::bin(us)] += 1;
        self.n += 1;
    }

    /// The q-quantile, µs (to the bin: 1 µs up to 100 ms, 1 ms above), 0 without samples.
    pub fn quantile(&self, q: f64) -> f64 {
        if self.n == 0 {
            return 0.0;
        }
        let rank = ((self.n - 1) as f64 * q).round() as u64;
        let mut acc = 0u64;
        for (i, c) in self.bins.iter().enumerate() {
            acc += c;
            if acc > rank {
                return Self::value(i);
            }
        }
        Self::MAX_US as f64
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
        assert_eq!(h.quantile(0.5), 501.0);
        assert_eq!(h.quantile(0.99), 990.0);
        h.record(1e9);
        h.record(f64::NAN);
        assert_eq!(
            h.quantile(1.0),
            Histogram::MAX_US as f64,
            "overflow lands in the last bin"
        );
        // above 100 ms, 1 ms bins: 150.2 ms reads 151 ms
        let mut slow = Histogram::new();
        for _ in 0..10 {
            slow.record(150_200.0);
        }
        assert_eq!(slow.quantile(0.5), 151_000.0);
        slow.record(100_000.0);
        assert_eq!(slow.quantile(0.0), 100_000.0);
    }
}
