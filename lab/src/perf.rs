//! `lab perf`: the performance guard. Measures the figures the performance issue set goals
//! for, prints each beside its goal and beside the committed baseline
//! (`lab/perf-baseline.json`), and says so when a time got more than 25 % worse.
//!
//! - the control tick (three fingers, five fingers): median over batches of ticks of the
//!   benchmark's grasp scene ([`dexlink_robot_station::control::fixture`]);
//! - the simulator: wall time per simulated second of the held screwdriver, with the
//!   controller in the loop and physics alone (as `cargo bench --bench sim`);
//! - the station's loop against a bare loop of the same priority, CPU and period
//!   ([`dexlink_robot_station::station::loop_timing`]);
//! - with `--features`, what each of the simulator's features costs (each changed alone).
//!
//! Timing is noisy on shared machines: medians of repeated measurements, and the verdict is
//! printed, never a failure (CI prints the summary; its pass or fail does not depend on it).

use anyhow::{Context, Result};
use dexlink_common::HandModel;
use dexlink_robot_station::control::{ControlConfig, Controller, TickOutput, fixture};
use dexlink_robot_station::scene::Scene;
use dexlink_robot_station::sim::SimConfig;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::hint::black_box;
use std::path::Path;
use std::time::Instant;

/// A time more than this much above its baseline is reported as a slowdown.
pub const SLOWDOWN: f64 = 0.25;

/// How long to measure.
#[derive(Clone, Copy, Debug)]
pub struct Effort {
    /// Batches of ticks (each 200 ticks) per tick figure.
    pub tick_batches: usize,
    /// Simulated seconds per simulator figure.
    pub sim_seconds: usize,
    /// Seconds of each of the two loops.
    pub loop_seconds: f64,
}

impl Effort {
    pub const FULL: Effort = Effort {
        tick_batches: 1000,
        sim_seconds: 15,
        loop_seconds: 60.0,
    };
    pub const QUICK: Effort = Effort {
        tick_batches: 300,
        sim_seconds: 5,
        // shorter than this, the loop's p99 is a handful of wake-ups: 1.2-1.7x run to run
        loop_seconds: 20.0,
    };
}

/// Whether smaller or larger is better, and the goal if the issue set one.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Goal {
    AtMost(f64),
    AtLeast(f64),
    None,
}

/// One measured figure.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Figure {
    pub key: String,
    pub label: String,
    pub value: f64,
    pub unit: String,
    pub goal: Goal,
    /// A time: compared with its baseline (more than [`SLOWDOWN`] above it is a slowdown).
    pub timed: bool,
}

/// The committed baseline: the figures of a run, with where they were measured.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Baseline {
    pub commit: String,
    pub machine: String,
    pub note: String,
    pub figures: BTreeMap<String, f64>,
}

impl Baseline {
    pub fn load(path: &Path) -> Result<Baseline> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the baseline {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
    }
}

/// Median of `v` (sorted in place).
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Median time of one control tick of `hand` on the benchmark scene, µs.
pub fn tick_us(hand: HandModel, batches: usize) -> Result<f64> {
    let n = hand.n_fingers();
    let mut ctl = Controller::new(hand, ControlConfig::default())?;
    let inputs: Vec<_> = (0..1000).map(|k| fixture::grasp_input(&ctl, k)).collect();
    let mut out = TickOutput::new(n);
    for inp in &inputs[..100] {
        ctl.tick(inp, &mut out);
    }
    const BATCH: usize = 200;
    let mut per = Vec::with_capacity(batches);
    let mut k = 100;
    for _ in 0..batches {
        let t = Instant::now();
        for _ in 0..BATCH {
            ctl.tick(black_box(&inputs[k % inputs.len()]), &mut out);
            k += 1;
        }
        per.push(t.elapsed().as_secs_f64() * 1e6 / BATCH as f64);
    }
    Ok(median(&mut per))
}

/// Wall time per simulated second, ms (median over `seconds` simulated seconds): with the
/// controller in the loop, and physics alone with the joint targets frozen.
pub fn sim_ms_per_s(cfg: SimConfig, seconds: usize) -> Result<(f64, f64)> {
    let mut sc = Scene::held_tripod_screwdriver(cfg.clone())?;
    let mut with = Vec::with_capacity(seconds);
    for _ in 0..seconds {
        let t_end = sc.time_s() + 1.0;
        let t = Instant::now();
        sc.run_until(t_end, 5.0, |_, _, _| {})?;
        with.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let mut sc = Scene::held_tripod_screwdriver(cfg)?;
    let cmd = sc.frozen_command();
    let steps = (1.0 / sc.sim().config().control_dt_s).round() as usize;
    let mut alone = Vec::with_capacity(seconds);
    for _ in 0..seconds {
        let t = Instant::now();
        for _ in 0..steps {
            sc.sim_mut().step(&cmd)?;
        }
        alone.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok((median(&mut with), median(&mut alone)))
}

/// Each of the simulator's features changed alone from the defaults, and what it costs:
/// (what changed, ms per simulated second with the controller, physics alone).
pub fn sim_features(seconds: usize) -> Result<Vec<(String, f64, f64)>> {
    let d = SimConfig::default();
    let with = |f: &dyn Fn(&mut SimConfig)| {
        let mut c = d.clone();
        f(&mut c);
        c
    };
    let (s, it) = (d.substeps, d.solver_iterations);
    let variants = [
        ("defaults".to_string(), d.clone()),
        (
            format!("substeps {} (from {s})", s * 2),
            with(&|c| c.substeps = s * 2),
        ),
        (
            format!("substeps {} (from {s})", (s / 2).max(1)),
            with(&|c| c.substeps = (s / 2).max(1)),
        ),
        (
            format!("solver iterations {} (from {it})", it * 2),
            with(&|c| c.solver_iterations = it * 2),
        ),
        (
            format!("solver iterations {} (from {it})", it + 1),
            with(&|c| c.solver_iterations = it + 1),
        ),
        (
            format!("solver iterations {} (from {it})", (it - 1).max(1)),
            with(&|c| c.solver_iterations = (it - 1).max(1)),
        ),
        (
            format!("solver iterations {} (from {it})", (it / 2).max(1)),
            with(&|c| c.solver_iterations = (it / 2).max(1)),
        ),
        (
            "torsional stick off (torsion_stick 0)".to_string(),
            with(&|c| c.torsion_stick = 0.0),
        ),
        (
            "torsional friction off (torsion_patch_mm 0)".to_string(),
            with(&|c| c.torsion_patch_mm = 0.0),
        ),
    ];
    let mut rows = Vec::new();
    for (name, cfg) in variants {
        let (w, p) = sim_ms_per_s(cfg, seconds)?;
        rows.push((name, w, p));
    }
    Ok(rows)
}

/// Run `f` on a thread of its own pinned to the last CPU (where it can be; the CPU the
/// station's control thread takes), so that the tick and simulator figures do not migrate.
pub fn pinned<T: Send>(f: impl FnOnce() -> T + Send) -> T {
    std::thread::scope(|s| {
        s.spawn(|| {
            let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
            let _ = dexlink_robot_station::realtime::pin_only(cpus - 1);
            f()
        })
        .join()
        .expect("the measuring thread panicked")
    })
}

/// Measure every figure.
pub fn measure(effort: Effort, with_loop: bool) -> Result<Vec<Figure>> {
    let mut out = pinned(|| measure_compute(effort))?;
    if with_loop {
        out.extend(measure_loop(effort)?);
    }
    Ok(out)
}

fn fig(key: &str, label: &str, value: f64, unit: &str, goal: Goal, timed: bool) -> Figure {
    Figure {
        key: key.into(),
        label: label.into(),
        value,
        unit: unit.into(),
        goal,
        timed,
    }
}

/// The tick and the simulator.
fn measure_compute(effort: Effort) -> Result<Vec<Figure>> {
    let mut out = Vec::new();
    eprintln!("tick ...");
    let t3 = tick_us(HandModel::default_hand(), effort.tick_batches)?;
    out.push(fig(
        "tick_3_us",
        "control tick, 3 fingers, median",
        t3,
        "us",
        Goal::AtMost(2.0),
        true,
    ));
    let five = HandModel::from_toml(dexlink_common::hand::FIVE_FINGER_HAND_TOML)?;
    let t5 = tick_us(five, effort.tick_batches)?;
    out.push(fig(
        "tick_5_us",
        "control tick, 5 fingers, median",
        t5,
        "us",
        Goal::None,
        true,
    ));
    eprintln!("simulator ...");
    let (w, p) = sim_ms_per_s(SimConfig::default(), effort.sim_seconds)?;
    out.push(fig(
        "sim_ms_per_s",
        "simulated second with the controller, median",
        w,
        "ms",
        Goal::AtMost(20.0),
        true,
    ));
    out.push(fig(
        "sim_realtime_x",
        "  = real-time factor",
        1e3 / w,
        "x",
        Goal::AtLeast(50.0),
        false,
    ));
    out.push(fig(
        "sim_physics_ms_per_s",
        "simulated second, physics alone, median",
        p,
        "ms",
        Goal::None,
        true,
    ));
    Ok(out)
}

/// The station's loop and the bare loop (not pinned: the station pins its own threads).
fn measure_loop(effort: Effort) -> Result<Vec<Figure>> {
    let mut out = Vec::new();
    {
        eprintln!(
            "station loop and bare loop, {} s each ...",
            effort.loop_seconds
        );
        let lt = dexlink_robot_station::station::loop_timing::measure(effort.loop_seconds)?;
        let s = &lt.station;
        out.push(fig(
            "loop_p99_us",
            "station loop period error p99",
            s.loop_period_error_p99_us,
            "us",
            Goal::None,
            false,
        ));
        out.push(fig(
            "platform_p99_us",
            "bare loop period error p99",
            lt.platform_period_error_p99_us,
            "us",
            Goal::None,
            false,
        ));
        out.push(fig(
            "loop_p99_ratio",
            "  station / bare, p99",
            lt.p99_ratio(),
            "x",
            Goal::AtMost(1.2),
            false,
        ));
        out.push(fig(
            "loop_missed",
            "station loop missed deadlines",
            s.missed_deadlines as f64,
            "",
            Goal::None,
            false,
        ));
        out.push(fig(
            "platform_missed",
            "bare loop missed deadlines",
            lt.platform_missed_deadlines as f64,
            "",
            Goal::None,
            false,
        ));
        let allowed = (1.2 * lt.platform_missed_deadlines as f64).floor();
        out.push(fig(
            "loop_missed_over_allowed",
            "  station missed beyond 1.2 x bare",
            (s.missed_deadlines as f64 - allowed).max(0.0),
            "",
            Goal::AtMost(0.0),
            false,
        ));
        out.push(fig(
            "tick_work_p99_us",
            "station tick work p99",
            s.tick_work_p99_us,
            "us",
            Goal::None,
            false,
        ));
        out.push(fig(
            "sim_stale_reads",
            "ticks that read a stale simulator sample",
            s.driver.stale_reads as f64,
            "",
            Goal::None,
            false,
        ));
    }
    Ok(out)
}

fn goal_text(g: Goal, unit: &str) -> String {
    match g {
        Goal::AtMost(v) => format!("<= {v} {unit}"),
        Goal::AtLeast(v) => format!(">= {v} {unit}"),
        Goal::None => String::new(),
    }
}

/// A figure's verdicts: whether it meets its goal, and its change against the baseline.
pub fn verdicts(f: &Figure, base: Option<&Baseline>) -> (Option<bool>, Option<f64>, bool) {
    let met = match f.goal {
        Goal::AtMost(v) => Some(f.value <= v),
        Goal::AtLeast(v) => Some(f.value >= v),
        Goal::None => None,
    };
    let change = base
        .and_then(|b| b.figures.get(&f.key))
        .filter(|b| **b > 0.0)
        .map(|b| f.value / b - 1.0);
    let slower = f.timed && change.is_some_and(|c| c > SLOWDOWN);
    (met, change, slower)
}

/// The table; returns the number of times that got more than [`SLOWDOWN`] slower.
pub fn print(figures: &[Figure], base: Option<&Baseline>) -> usize {
    println!(
        "{:<48} {:>10} {:>12} {:>10} {:>8}  verdict",
        "figure", "measured", "goal", "baseline", "change"
    );
    let mut slow = 0;
    for f in figures {
        let (met, change, slower) = verdicts(f, base);
        let b = base
            .and_then(|b| b.figures.get(&f.key))
            .map_or(String::new(), |v| format!("{v:.3}"));
        let c = change.map_or(String::new(), |c| format!("{:+.0} %", c * 100.0));
        let mut verdict = match met {
            Some(true) => "goal met".to_string(),
            Some(false) => "GOAL MISSED".to_string(),
            None => String::new(),
        };
        if slower {
            slow += 1;
            verdict.push_str(&format!(
                "{}SLOWER than the baseline by more than {:.0} %",
                if verdict.is_empty() { "" } else { "; " },
                SLOWDOWN * 100.0
            ));
        }
        println!(
            "{:<48} {:>10} {:>12} {:>10} {:>8}  {verdict}",
            f.label,
            format!("{:.3} {}", f.value, f.unit),
            goal_text(f.goal, &f.unit),
            b,
            c
        );
    }
    slow
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base(v: f64) -> Baseline {
        Baseline {
            commit: "x".into(),
            machine: "m".into(),
            note: String::new(),
            figures: [("tick_3_us".to_string(), v)].into_iter().collect(),
        }
    }

    fn tick(v: f64) -> Figure {
        Figure {
            key: "tick_3_us".into(),
            label: "tick".into(),
            value: v,
            unit: "us".into(),
            goal: Goal::AtMost(2.0),
            timed: true,
        }
    }

    #[test]
    fn a_time_more_than_a_quarter_over_its_baseline_is_a_slowdown() {
        let b = base(1.6);
        assert_eq!(
            verdicts(&tick(1.9), Some(&b)),
            (Some(true), Some(1.9 / 1.6 - 1.0), false)
        );
        let (met, change, slower) = verdicts(&tick(2.1), Some(&b));
        assert_eq!(met, Some(false));
        assert!(slower, "{change:?}");
        // no baseline, no verdict on the change
        assert!(!verdicts(&tick(2.1), None).2);
        // not a time: never a slowdown
        let mut f = tick(9.0);
        f.timed = false;
        assert!(!verdicts(&f, Some(&b)).2);
    }

    #[test]
    fn the_committed_baseline_loads_and_has_every_timed_figure() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("perf-baseline.json");
        let b = Baseline::load(&path).unwrap();
        for key in [
            "tick_3_us",
            "tick_5_us",
            "sim_ms_per_s",
            "sim_physics_ms_per_s",
        ] {
            assert!(
                b.figures.get(key).is_some_and(|v| *v > 0.0),
                "{key} missing"
            );
        }
    }

    #[test]
    fn the_tick_figure_measures_ticks() {
        let t = tick_us(HandModel::default_hand(), 3).unwrap();
        assert!(t.is_finite() && t > 0.0 && t < 10_000.0, "{t}");
    }
}
