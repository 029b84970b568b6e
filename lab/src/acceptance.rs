//! The acceptance of the paper's experiments (issue 4), checked against measured figures:
//! what `lab suite` prints after its tables, and what its JSON holds under `checks`.
//!
//! With the proposed method:
//! - in-grasp and sliding: `P(x_g)` within ±2 mm while `P(x_o)` reaches 10 mm or more
//!   (which the scripted operator does by construction: its pushes are drawn from the
//!   paper's figures; the check says so); steady-state error at most 3 deg / 3 mm (the
//!   largest over the trials); the baseline's mean error at least 10 deg / 10 mm above the
//!   proposed method's (shown as a share of the command too);
//! - sliding also: the pinch slides on the object (the thumb-middle midpoint along the
//!   grip's axis, motion capture) by at least 80 % of the command, the paper's III-C measure
//!   of sliding: the fingertip metric alone passes a pinch that drags the grip along;
//! - pivoting: `P(x_g)` within ±2 mm (the paper's `P(x_o)` there is about 4-6 mm, which is
//!   reported, not checked); steady-state error at most 2 deg (the largest over the trials);
//! - the sequence: every trial a success (object kept, every phase reached at 80 % of its
//!   command, `experiment::REACHED_SHARE`), on each object.
//!
//! Gaiting has no figure of its own in the paper: it is run and reported, not checked.

use crate::experiment::Summary;
use crate::operator::Task;
use serde::Serialize;

/// Bound on |P(x_g)| while grasping, mm.
pub const XG_BOUND_MM: f64 = 2.0;
/// P(x_o) the operator must reach in-grasp and sliding for the P(x_g) bound to mean
/// something, mm.
pub const XO_REACH_MM: f64 = 10.0;
/// Largest steady-state error: in-grasp deg, sliding mm, pivoting deg.
pub const IN_GRASP_ERROR_DEG: f64 = 3.0;
pub const SLIDING_ERROR_MM: f64 = 3.0;
pub const PIVOTING_ERROR_DEG: f64 = 2.0;
/// How much worse the baseline's mean error must be, in-grasp deg and sliding mm.
pub const BASELINE_MARGIN: f64 = 10.0;
/// Share of the sliding command the pinch must slide on the object (motion capture).
pub const SLIDE_ON_OBJECT_SHARE: f64 = 0.8;

/// One acceptance check.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Check {
    /// Task and object, e.g. `sliding on screwdriver`.
    pub run: String,
    pub what: &'static str,
    pub measured: String,
    pub goal: String,
    pub met: bool,
}

/// The checks for one run of `task` on `object`, proposed `m` against baseline `b`.
pub fn checks(task: Task, object: &str, m: &Summary, b: &Summary) -> Vec<Check> {
    let run = format!("{} on {}", task.name(), object);
    let check = |what, measured: String, goal: String, met| Check {
        run: run.clone(),
        what,
        measured,
        goal,
        met,
    };
    let xg = || {
        check(
            "P(x_g) range while grasping, mm",
            format!(
                "{:.1}..{:.1}",
                m.xg_penetration_min_mm, m.xg_penetration_max_mm
            ),
            format!("within ±{XG_BOUND_MM}"),
            m.xg_penetration_min_mm >= -XG_BOUND_MM && m.xg_penetration_max_mm <= XG_BOUND_MM,
        )
    };
    let xo = || {
        check(
            "P(x_o) max, mm (by construction)",
            format!("{:.1}", m.xo_penetration_max_mm),
            format!(">= {XO_REACH_MM}"),
            m.xo_penetration_max_mm >= XO_REACH_MM,
        )
    };
    let error = |unit: &str, bound: f64| {
        check(
            "steady-state error max",
            format!("{:.1} {unit}", m.steady_state_error_max),
            format!("<= {bound} {unit}"),
            m.steady_state_error_max <= bound,
        )
    };
    let margin = |unit: &str| {
        let d = b.steady_state_error_mean - m.steady_state_error_mean;
        check(
            "baseline error mean minus proposed",
            format!(
                "{d:.1} {unit} ({:.1} - {:.1}; {:.0} % of the command)",
                b.steady_state_error_mean,
                m.steady_state_error_mean,
                100.0 * d / m.command.abs().max(1e-9)
            ),
            format!(">= {BASELINE_MARGIN} {unit}"),
            d >= BASELINE_MARGIN,
        )
    };
    let on_object = || {
        let slide = m.phases.first().map_or(f64::NAN, |p| p.object_slide_mm);
        let share = slide / m.command.abs().max(1e-9);
        check(
            "slide on the object, mocap",
            format!("{:.0} % ({slide:.1} of {:.1} mm)", 100.0 * share, m.command),
            format!(">= {:.0} %", 100.0 * SLIDE_ON_OBJECT_SHARE),
            share >= SLIDE_ON_OBJECT_SHARE,
        )
    };
    match task {
        Task::InGrasp => vec![xg(), xo(), error("deg", IN_GRASP_ERROR_DEG), margin("deg")],
        Task::Sliding => vec![
            xg(),
            xo(),
            error("mm", SLIDING_ERROR_MM),
            margin("mm"),
            on_object(),
        ],
        Task::Pivoting => vec![xg(), error("deg", PIVOTING_ERROR_DEG)],
        Task::Sequence | Task::Regrasp => vec![check(
            "successes",
            format!("{}/{}", m.successes, m.trials),
            format!("{}/{}", m.trials, m.trials),
            m.trials > 0 && m.successes == m.trials,
        )],
        Task::Gaiting => Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary(xo: f64, xg: (f64, f64), err_mean: f64, err_max: f64) -> Summary {
        Summary {
            xo_penetration_max_mm: xo,
            xg_penetration_min_mm: xg.0,
            xg_penetration_max_mm: xg.1,
            command: 37.0,
            command_max: 40.0,
            steady_state_error_mean: err_mean,
            steady_state_error_max: err_max,
            successes: 5,
            trials: 5,
            phases: Vec::new(),
        }
    }

    fn phase(task: Task, command: f64, slide: f64) -> crate::experiment::PhaseSummary {
        crate::experiment::PhaseSummary {
            task,
            command,
            steady_state_error_mean: 0.0,
            steady_state_error_max: 0.0,
            xo_penetration_max_mm: 0.0,
            xg_penetration_min_mm: 0.0,
            xg_penetration_max_mm: 0.0,
            object_slide_mm: slide,
            object_moved_mm: 0.0,
            object_axis_turn_deg: 0.0,
            slide_hold_ratio: f64::NAN,
            index_contact_share: 1.0,
            reached_share: 1.0,
            reached: 5,
        }
    }

    fn met(cs: &[Check]) -> Vec<bool> {
        cs.iter().map(|c| c.met).collect()
    }

    #[test]
    fn each_bound_is_checked_at_its_edge() {
        let base = summary(16.0, (0.0, 16.0), 13.0, 15.0);
        // the paper's in-grasp: all met, the error and the margin exactly at their bounds
        let m = summary(10.0, (-2.0, 2.0), 3.0, 3.0);
        let cs = checks(Task::InGrasp, "screwdriver", &m, &base);
        assert_eq!(met(&cs), [true, true, true, true]);
        assert_eq!(cs[0].run, "in-grasp on screwdriver");
        // each one just past its bound fails alone
        let cases = [
            (
                summary(10.0, (-2.01, 2.0), 3.0, 3.0),
                13.0,
                [false, true, true, true],
            ),
            (
                summary(10.0, (-2.0, 2.01), 3.0, 3.0),
                13.0,
                [false, true, true, true],
            ),
            (
                summary(9.99, (-2.0, 2.0), 3.0, 3.0),
                13.0,
                [true, false, true, true],
            ),
            (
                summary(10.0, (-2.0, 2.0), 2.0, 3.01),
                13.0,
                [true, true, false, true],
            ),
            (
                summary(10.0, (-2.0, 2.0), 3.0, 3.0),
                12.99,
                [true, true, true, false],
            ),
        ];
        for (m, base_mean, want) in cases {
            let b = summary(16.0, (0.0, 16.0), base_mean, 15.0);
            let got = met(&checks(Task::InGrasp, "screwdriver", &m, &b));
            assert_eq!(got, want, "{m:?} against a baseline mean of {base_mean}");
        }
        // this lab's sliding: the baseline only 2.1 mm worse
        let m = summary(13.4, (-1.4, 1.8), 2.0, 2.6);
        let b = summary(13.7, (0.1, 13.7), 4.1, 4.7);
        let cs = checks(Task::Sliding, "screwdriver", &m, &b);
        // ... and no slide on the object measured: that check fails too
        assert_eq!(met(&cs), [true, true, true, false, false]);
        assert!(cs[3].measured.starts_with("2.1 mm"), "{}", cs[3].measured);
        // the slide on the object: met from 80 % of the command (37 here) on
        for (slide, want) in [(29.6, true), (29.5, false), (40.0, true)] {
            let mut m = m.clone();
            m.phases = vec![phase(Task::Sliding, 37.0, slide)];
            let cs = checks(Task::Sliding, "screwdriver", &m, &b);
            assert_eq!(cs[4].met, want, "{slide} mm: {}", cs[4].measured);
        }
        // pivoting: 2 deg, and no P(x_o) check (the paper's is 4-6 mm)
        let m = summary(5.0, (-0.7, 1.0), 1.4, 2.0);
        assert_eq!(
            met(&checks(Task::Pivoting, "screwdriver", &m, &b)),
            [true, true]
        );
        let m = summary(5.0, (-0.7, 1.0), 1.4, 2.01);
        assert_eq!(
            met(&checks(Task::Pivoting, "screwdriver", &m, &b)),
            [true, false]
        );
    }

    #[test]
    fn a_sequence_passes_only_with_every_trial() {
        let b = summary(16.0, (0.0, 16.0), 0.0, 0.0);
        let mut m = summary(16.0, (-3.0, 2.0), 0.0, 0.0);
        assert_eq!(met(&checks(Task::Sequence, "wavy-grip", &m, &b)), [true]);
        m.successes = 4;
        let cs = checks(Task::Sequence, "wavy-grip", &m, &b);
        assert_eq!(met(&cs), [false]);
        assert_eq!(cs[0].measured, "4/5");
        m.trials = 0;
        m.successes = 0;
        assert_eq!(met(&checks(Task::Sequence, "wavy-grip", &m, &b)), [false]);
        assert!(checks(Task::Gaiting, "screwdriver", &m, &b).is_empty());
    }
}
