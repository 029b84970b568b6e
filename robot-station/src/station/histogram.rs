//! A fixed, allocation-free latency histogram for the control thread.

/// A fixed histogram of 1 µs bins up to `MAX_US` (larger values land in the last bin):
/// allocated once before the loop starts, so recording a sample on the control thread never
/// allocates and memory stays bounded however long the station runs.
#[derive(Debug)]
pub struct Histogram {
    bins: Vec<u64>,
    n: u64,
}

impl Histogram {
    pub const MAX_US: usize = 100_000;

    pub fn new() -> Histogram {
        Histogram {
            bins: vec![0; Self::MAX_US + 1],
            n: 0,
        }
    }

    pub fn record(&mut self, us: f64) {
        let b = if us.is_finite() && us > 0.0 {
            (us.round() as usize).min(Self::MAX_US)
        } else {
            0
        };
        self.bins[b] += 1;
        self.n += 1;
    }

    /// The q-quantile, µs (to the bin), 0 without samples.
    pub fn quantile(&self, q: f64) -> f64 {
        if self.n == 0 {
            return 0.0;
        }
        let rank = ((self.n - 1) as f64 * q).round() as u64;
        let mut acc = 0u64;
        for (i, c) in self.bins.iter().enumerate() {
            acc += c;
            if acc > rank {
                return i as f64;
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
    }
}
