//! The dataset: demonstrations read from the robot station's MCAP recordings (the ticks of
//! `/dexlink/tick`), turned into state-action pairs, split by demonstration.
//!
//! A tick recorded in HOLD or SAFE (the operator's stream stalled or lost) is flagged and
//! left out as a training pair: what the robot did then was not the operator's command. Its
//! state still serves as history for the ticks after it.

use crate::features::{self, ACTION_LEN, ActionSource, FINGERS, FRAME_LEN};
use anyhow::{Context, Result, bail};
use dexlink_common::record::TickRecord;
use dexlink_common::wire::Staleness;
use dexlink_common::{FingerId, HandModel, Vec3};
use std::path::{Path, PathBuf};

/// One demonstration: its ticks in order.
#[derive(Clone, Debug)]
pub struct Demo {
    pub name: String,
    pub records: Vec<TickRecord>,
    /// Whether the file ended in a cut-off message (a recording killed mid-write): the
    /// ticks before it are kept.
    pub truncated: bool,
}

/// Read the ticks of one recording (the file `robot-station run --record` writes, or the
/// lab's collection). A file cut short is read up to its last whole message.
pub fn read_demo(path: &Path) -> Result<Demo> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let mut records = Vec::new();
    let mut truncated = false;
    let stream = mcap::MessageStream::new(&bytes)
        .with_context(|| format!("{}: not an MCAP file", path.display()))?;
    for m in stream {
        let Ok(m) = m else {
            truncated = true;
            break;
        };
        if m.channel.topic != "/dexlink/tick" {
            continue;
        }
        let r: TickRecord = serde_json::from_slice(&m.data).with_context(|| {
            format!(
                "{}: a /dexlink/tick message is not a tick record",
                path.display()
            )
        })?;
        if records
            .last()
            .is_some_and(|l: &TickRecord| l.time_ns >= r.time_ns)
        {
            bail!(
                "{}: tick time going backwards at tick {}",
                path.display(),
                r.tick
            );
        }
        records.push(r);
    }
    if records.is_empty() {
        if truncated {
            bail!(
                "{}: not an MCAP recording, or cut off before its first tick",
                path.display()
            );
        }
        bail!("{}: no /dexlink/tick messages", path.display());
    }
    let name = path.file_stem().map_or_else(
        || path.display().to_string(),
        |s| s.to_string_lossy().into(),
    );
    Ok(Demo {
        name,
        records,
        truncated,
    })
}

/// Every `.mcap` file in `dir`, in name order.
pub fn read_dir(dir: &Path) -> Result<Vec<Demo>> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    paths.sort();
    if paths.is_empty() {
        bail!("{}: no .mcap recordings", dir.display());
    }
    paths.iter().map(|p| read_demo(p)).collect()
}

/// What the policy's input is made of.
#[derive(Clone, Debug, PartialEq)]
pub struct InputSpec {
    /// Frames this many ticks back, concatenated (0: the current tick).
    pub lags: Vec<usize>,
    /// The learned part of each recording starts this long after its first tick, s (0: all
    /// of it); the ticks before it serve only as history.
    pub from_s: f64,
    /// Append the phase clock: seconds since the learned part began (`from_s` after the
    /// first tick). In a hold every frame is the same; the clock is what tells the policy
    /// how long it has held.
    pub clock: bool,
}

impl InputSpec {
    pub fn input_len(&self) -> usize {
        self.lags.len() * FRAME_LEN + usize::from(self.clock)
    }
}

/// The phase clock of a tick at `time_ns` in a recording that began at `t0_ns` (its first
/// tick), the learned part starting `from_s` later, s.
pub fn clock_s(time_ns: u64, t0_ns: u64, from_s: f64) -> f32 {
    (time_ns.saturating_sub(t0_ns) as f64 * 1e-9 - from_s) as f32
}

/// State-action pairs, row-major.
#[derive(Clone, Debug, Default)]
pub struct Samples {
    /// Inputs, `n × d`.
    pub x: Vec<f32>,
    /// Actions, `n × ACTION_LEN`: the joint angle commands, rad (absolute: a policy that
    /// predicted the command relative to the measured angles integrated its own bias into
    /// a drift, see the findings, "Imitation learning").
    pub y: Vec<f32>,
    /// Eq. (8)'s weight of each pair, `N / (M H_j)`: each demonstration counts as much as
    /// any other whatever its length; their mean is 1.
    pub w: Vec<f32>,
    pub d: usize,
    /// Which demonstration each pair came from (its index in the demos given).
    pub demo: Vec<usize>,
}

impl Samples {
    pub fn len(&self) -> usize {
        self.w.len()
    }
    pub fn is_empty(&self) -> bool {
        self.w.is_empty()
    }
}

/// What building the pairs left out.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Counts {
    pub pairs: usize,
    /// Ticks recorded in HOLD or SAFE.
    pub hold_or_safe: usize,
    /// Ticks whose state or command was not finite.
    pub not_finite: usize,
}

/// The joint angles of the command `targets` for thumb, index, middle: IK on the robot
/// hand, warm-started from `warm` (the previous command's angles: a continuous stream).
pub fn command_angles(hand: &HandModel, targets: &[[f64; 3]], warm: &mut [[f64; 3]; FINGERS]) {
    for (i, w) in warm.iter_mut().enumerate() {
        let f = FingerId::new(i).expect("finger");
        let r = dexlink_common::ik::solve(
            hand.finger(f),
            &Vec3::from(targets[i]),
            w,
            &Default::default(),
        );
        *w = r.q;
    }
}

/// The pairs of `demos` (those listed in `which`), the action being the IK of `action`.
pub fn build(
    demos: &[Demo],
    which: &[usize],
    spec: &InputSpec,
    action: ActionSource,
    hand: &HandModel,
) -> Result<(Samples, Counts)> {
    let mut s = Samples {
        d: spec.input_len(),
        ..Samples::default()
    };
    let mut counts = Counts::default();
    let mut row = Vec::with_capacity(s.d);
    for &j in which {
        let demo = &demos[j];
        let mut frames = vec![[0f32; FRAME_LEN]; demo.records.len()];
        let mut ok = vec![true; demo.records.len()];
        for (k, r) in demo.records.iter().enumerate() {
            match features::frame(r, &mut frames[k]) {
                Ok(()) => {}
                Err(features::FeatureError::NotFinite) => ok[k] = false,
                Err(e) => bail!("{}: tick {}: {e}", demo.name, r.tick),
            }
        }
        let first = s.len();
        let mut warm = [[0.0; 3]; FINGERS];
        for (i, w) in warm.iter_mut().enumerate() {
            *w = demo.records[0].q.as_slice()[i];
        }
        let t0 = demo.records[0].time_ns;
        for (h, r) in demo.records.iter().enumerate() {
            let targets = action.targets(r);
            let finite = targets[..FINGERS].iter().flatten().all(|v| v.is_finite());
            if finite {
                command_angles(hand, targets, &mut warm);
            }
            if (r.time_ns - t0) as f64 * 1e-9 < spec.from_s {
                continue;
            }
            if r.staleness != Staleness::Live {
                counts.hold_or_safe += 1;
                continue;
            }
            let lagged_ok = spec.lags.iter().all(|&l| ok[h.saturating_sub(l)]);
            if !finite || !lagged_ok {
                counts.not_finite += 1;
                continue;
            }
            features::stack(&frames, h, &spec.lags, &mut row);
            if spec.clock {
                row.push(clock_s(r.time_ns, t0, spec.from_s));
            }
            s.x.extend_from_slice(&row);
            for i in 0..FINGERS {
                for k in 0..3 {
                    s.y.push(warm[i][k] as f32);
                }
            }
            s.demo.push(j);
            s.w.push(1.0);
        }
        // eq. (8): 1/H_j for this demonstration's pairs (scaled below)
        let h = (s.len() - first) as f32;
        for w in &mut s.w[first..] {
            *w = 1.0 / h;
        }
    }
    counts.pairs = s.len();
    if s.is_empty() {
        bail!("no state-action pairs (every tick flagged or not finite)");
    }
    let m = which.len() as f32;
    let n = s.len() as f32;
    for w in &mut s.w {
        *w *= n / m;
    }
    debug_assert_eq!(s.y.len(), s.len() * ACTION_LEN);
    Ok((s, counts))
}

/// Split demonstration indices `0..n` into (training, validation), `validation` of them
/// held out, drawn by `seed`: whole demonstrations, never ticks of one on both sides.
pub fn split(n: usize, validation: usize, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let mut idx: Vec<usize> = (0..n).collect();
    let mut rng = dexlink_common::rng::Rng::new(seed);
    for i in (1..n).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        idx.swap(i, j);
    }
    let v = validation.min(n.saturating_sub(1));
    let mut val = idx[..v].to_vec();
    let mut train = idx[v..].to_vec();
    val.sort_unstable();
    train.sort_unstable();
    (train, val)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn demo(n: usize, hold_at: &[usize]) -> Demo {
        let hand = HandModel::default_hand();
        let mut records = Vec::new();
        for k in 0..n {
            let mut r = TickRecord::empty(3);
            r.time_ns = k as u64 * 4_000_000;
            r.tick = k as u64;
            r.staleness = if hold_at.contains(&k) {
                Staleness::Hold
            } else {
                Staleness::Live
            };
            for i in 0..3 {
                let f = hand.finger(FingerId::new(i).unwrap());
                let q = f.mid_range();
                r.q.as_mut_slice()[i] = q;
                let qc = [q[0], q[1] + 0.01 * k as f64, q[2]];
                let x = f.fk(&qc);
                r.x_o_played.as_mut_slice()[i] = [x.x, x.y, x.z];
                r.x_g.as_mut_slice()[i] = [x.x, x.y, x.z];
            }
            records.push(r);
        }
        Demo {
            name: "t".into(),
            records,
            truncated: false,
        }
    }

    #[test]
    fn hold_ticks_are_left_out_and_each_demo_weighs_the_same() {
        let hand = HandModel::default_hand();
        let demos = [demo(10, &[3, 4]), demo(30, &[])];
        let spec = InputSpec {
            lags: vec![0, 2],
            from_s: 0.0,
            clock: false,
        };
        let (s, c) = build(&demos, &[0, 1], &spec, ActionSource::Operator, &hand).unwrap();
        assert_eq!(c.hold_or_safe, 2);
        assert_eq!(s.len(), 8 + 30);
        assert_eq!(s.x.len(), s.len() * 2 * FRAME_LEN);
        // eq. (8): both demonstrations weigh the same in sum, the weights average to 1
        let w0: f32 = s.w[..8].iter().sum();
        let w1: f32 = s.w[8..].iter().sum();
        assert!((w0 - w1).abs() < 1e-3, "{w0} vs {w1}");
        let mean = s.w.iter().sum::<f32>() / s.len() as f32;
        assert!((mean - 1.0).abs() < 1e-5);
    }

    #[test]
    fn the_action_is_the_ik_of_the_command() {
        let hand = HandModel::default_hand();
        let demos = [demo(20, &[])];
        let spec = InputSpec {
            lags: vec![0],
            from_s: 0.0,
            clock: false,
        };
        let (s, _) = build(&demos, &[0], &spec, ActionSource::Constrained, &hand).unwrap();
        // the segment: ticks from 40 ms (the 11th) on
        let late = InputSpec {
            lags: vec![0],
            from_s: 0.04,
            clock: true,
        };
        let (s2, _) = build(&demos, &[0], &late, ActionSource::Constrained, &hand).unwrap();
        assert_eq!(s2.len(), 10);
        assert_eq!(s2.y[..ACTION_LEN], s.y[10 * ACTION_LEN..11 * ACTION_LEN]);
        // the clock: 0 at the segment's start, in seconds
        assert_eq!(s2.d, FRAME_LEN + 1);
        assert!(s2.x[FRAME_LEN].abs() < 1e-6);
        assert!((s2.x[2 * s2.d - 1] - 0.004).abs() < 1e-6);
        // tick k commanded MCP + 0.01 k on top of the mid-range angles
        for k in [0usize, 7, 19] {
            let y = &s.y[k * ACTION_LEN..(k + 1) * ACTION_LEN];
            for i in 0..3 {
                let q = hand.finger(FingerId::new(i).unwrap()).mid_range();
                let want = [q[0], q[1] + 0.01 * k as f64, q[2]];
                for j in 0..3 {
                    assert!(
                        (y[3 * i + j] as f64 - want[j]).abs() < 1e-4,
                        "{y:?} vs {want:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_split_is_by_whole_demonstration_and_seeded() {
        let (t, v) = split(30, 5, 7);
        assert_eq!((t.len(), v.len()), (25, 5));
        assert!(t.iter().all(|i| !v.contains(i)));
        assert_eq!(split(30, 5, 7), (t.clone(), v.clone()));
        assert_ne!(split(30, 5, 8).1, v);
    }

    #[test]
    fn a_file_that_is_not_mcap_is_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.mcap");
        std::fs::write(&p, b"not an mcap file").unwrap();
        let e = read_demo(&p).unwrap_err().to_string();
        assert!(e.contains("not an MCAP"), "{e}");
        assert!(read_dir(&dir.path().join("missing")).is_err());
    }
}
