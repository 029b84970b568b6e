//! Resampling a time series onto a uniform grid: the one loop the operator station's MCAP
//! replay (250 Hz ticks → 100 Hz frames), the lab's recording reader (a glove stream → its
//! 100 Hz trajectory) and the benchmarks share. It yields, for each grid time, the two
//! samples around it and the weight of the later one; what is interpolated (and what a
//! missing value does) stays with the caller.

/// One grid point: `t = t0 + k · period`, between samples `a` and `b` (`b = a` at the end),
/// the value there being `(1 − w) · v[a] + w · v[b]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bracket {
    pub k: usize,
    pub t: f64,
    pub a: usize,
    pub b: usize,
    pub w: f64,
}

/// The grid from `t0` every `period` up to the last sample's time (within 1 ns), over
/// sample times `times` (non-decreasing). Nothing for an empty series.
pub fn uniform(times: &[f64], t0: f64, period: f64) -> impl Iterator<Item = Bracket> + '_ {
    let end = times.last().copied().unwrap_or(f64::NEG_INFINITY);
    let mut j = 0usize;
    (0usize..)
        .map(move |k| (k, t0 + k as f64 * period))
        .take_while(move |&(_, t)| !times.is_empty() && t <= end + 1e-9)
        .map(move |(k, t)| {
            while j + 1 < times.len() && times[j + 1] <= t {
                j += 1;
            }
            let b = (j + 1).min(times.len() - 1);
            Bracket {
                k,
                t,
                a: j,
                b,
                w: weight(times[j], times[b], t),
            }
        })
}

/// The bracket of one time `t` within `[times[0], last]`, `None` outside (for random access).
pub fn at(times: &[f64], t: f64) -> Option<Bracket> {
    if times.is_empty() || t < times[0] || t > times[times.len() - 1] {
        return None;
    }
    let a = times.partition_point(|&s| s <= t).saturating_sub(1);
    let b = (a + 1).min(times.len() - 1);
    Some(Bracket {
        k: 0,
        t,
        a,
        b,
        w: weight(times[a], times[b], t),
    })
}

fn weight(ta: f64, tb: f64, t: f64) -> f64 {
    if tb > ta {
        ((t - ta) / (tb - ta)).clamp(0.0, 1.0)
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_grid_brackets_every_point_and_stops_at_the_last_sample() {
        let times = [0.0, 0.004, 0.008, 0.012, 0.016, 0.020, 0.0245];
        let g: Vec<Bracket> = uniform(&times, 0.0, 0.01).collect();
        assert_eq!(g.len(), 3, "0, 10 and 20 ms; 30 ms is past the end");
        assert_eq!((g[1].a, g[1].b), (2, 3));
        assert!((g[1].w - 0.5).abs() < 1e-9);
        assert_eq!((g[2].a, g[2].w), (5, 0.0), "exactly on a sample");
        let v: Vec<f64> = times.iter().map(|t| 2.0 * t).collect();
        for b in &g {
            let x = v[b.a] + (v[b.b] - v[b.a]) * b.w;
            assert!((x - 2.0 * b.t).abs() < 1e-12, "linear data is reproduced");
        }
        assert_eq!(uniform(&[], 0.0, 0.01).count(), 0);
        let last = uniform(&[0.0, 0.01], 0.0, 0.01).last().unwrap();
        assert_eq!(
            (last.a, last.b, last.w),
            (1, 1, 0.0),
            "the end holds its sample"
        );
    }

    #[test]
    fn random_access_agrees_with_the_grid_and_refuses_outside() {
        let times = [0.0, 0.01, 0.02, 0.035];
        for b in uniform(&times, 0.0, 0.005) {
            let r = at(&times, b.t).unwrap();
            let (x, y) = (r.a as f64 + r.w, b.a as f64 + b.w);
            assert!((x - y).abs() < 1e-9, "{r:?} vs {b:?}");
        }
        assert!(at(&times, -0.001).is_none() && at(&times, 0.036).is_none());
    }
}
