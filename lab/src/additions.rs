//! Each of dexlink's additions to the paper's controller, measured one at a time (issue 22):
//! the defaults without it, and the paper's method as written (`ControlConfig::paper`) with
//! it alone, on the same operator trajectories. `lab additions` prints the table; the
//! reasoning behind each addition is in the findings, "What dexlink's controller adds".

use crate::experiment::{
    Method, TrialResult, default_control, record_trajectory, replay_trial, summarize,
};
use crate::operator::Task;
use dexlink_robot_station::control::ControlConfig;
use dexlink_robot_station::sim::ObjectSpec;
use serde::Serialize;

/// One addition: its name and the settings it is made of.
#[derive(Clone, Copy, Debug)]
pub struct Addition {
    pub name: &'static str,
    /// Copy the addition's settings from `from` into `to`.
    pub copy: fn(from: &ControlConfig, to: &mut ControlConfig),
}

/// Every setting in which dexlink's defaults (the experiments': `default_control`) differ
/// from the paper's method as written, one addition each.
pub const ADDITIONS: [Addition; 8] = [
    Addition {
        name: "admittance damping (admittance_tau_s)",
        copy: |f, t| t.admittance_tau_s = f.admittance_tau_s,
    },
    Addition {
        name: "contact grace (contact_grace_s)",
        copy: |f, t| t.contact_grace_s = f.contact_grace_s,
    },
    Addition {
        name: "force ramp (force_ramp_s)",
        copy: |f, t| t.force_ramp_s = f.force_ramp_s,
    },
    Addition {
        name: "force feed-forward",
        copy: |f, t| t.force_feedforward = f.force_feedforward,
    },
    Addition {
        name: "carried normal (normal_follow_s)",
        copy: |f, t| t.normal_follow_s = f.normal_follow_s,
    },
    Addition {
        name: "load compensation (load_compensation_s)",
        copy: |f, t| t.load_compensation_s = f.load_compensation_s,
    },
    Addition {
        name: "gravity compensation",
        copy: |f, t| t.gravity_compensation = f.gravity_compensation,
    },
    Addition {
        name: "index settle (iop_index_settle_s)",
        copy: |f, t| t.iop_index_settle_s = f.iop_index_settle_s,
    },
];

/// The two settings of a row: the defaults without `a`, the paper's method with `a` alone;
/// `gravity` (the hand's mounting) in both.
pub fn variants(a: &Addition, gravity: [f64; 3]) -> (ControlConfig, ControlConfig) {
    let defaults = ControlConfig {
        gravity_mps2: gravity,
        ..default_control()
    };
    let paper = ControlConfig {
        gravity_mps2: gravity,
        ..ControlConfig::paper()
    };
    let mut without = defaults.clone();
    (a.copy)(&paper, &mut without);
    let mut with = paper;
    (a.copy)(&defaults, &mut with);
    (without, with)
}

/// One cell of the table: a setting's trials.
#[derive(Clone, Debug, Serialize)]
pub struct Cell {
    pub successes: usize,
    pub trials: usize,
    pub dropped: usize,
    /// Steady-state error of the headline phase (the last with a command: the pivot in the
    /// sequence), mean and max over the trials (deg or mm), as `lab experiment` prints it.
    pub error_mean: f64,
    pub error_max: f64,
}

impl Cell {
    fn of(trials: &[TrialResult]) -> Cell {
        let s = summarize(trials);
        Cell {
            successes: s.successes,
            trials: s.trials,
            dropped: trials.iter().filter(|t| t.dropped).count(),
            error_mean: s.steady_state_error_mean,
            error_max: s.steady_state_error_max,
        }
    }
}

/// One row: an addition (or, named `None`, the defaults and the paper as written).
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    pub addition: Option<&'static str>,
    pub defaults_without: Cell,
    pub paper_with: Cell,
}

/// `trials` trials of `task` on `object` from `seed`; `jobs` threads, `progress` after each
/// trial. Each trajectory is recorded once with the defaults (the operator watching the
/// object) and replayed with every setting, the paper's fair comparison; with `live`, each
/// setting records its own (the operator watching the object that setting moves, as a
/// teleoperator would: `lab experiment --control FILE` does this).
#[allow(clippy::too_many_arguments)]
pub fn run(
    task: Task,
    object: &ObjectSpec,
    trials: usize,
    seed: u64,
    gravity: [f64; 3],
    live: bool,
    jobs: usize,
    progress: &(dyn Fn() + Sync),
) -> anyhow::Result<Vec<Row>> {
    let defaults = ControlConfig {
        gravity_mps2: gravity,
        ..default_control()
    };
    let paper = ControlConfig {
        gravity_mps2: gravity,
        ..ControlConfig::paper()
    };
    let mut settings = vec![(defaults.clone(), paper)];
    settings.extend(ADDITIONS.iter().map(|a| variants(a, gravity)));
    let seeds: Vec<u64> = (0..trials as u64).map(|k| seed + k).collect();
    let per_seed = crate::parallel::map(&seeds, jobs, |&s| {
        let recorded = record_trajectory(task, object, s, &defaults)?;
        let trial = |c: &ControlConfig| -> anyhow::Result<TrialResult> {
            let own;
            let traj = if live {
                own = record_trajectory(task, object, s, c)?;
                &own
            } else {
                &recorded
            };
            Ok(strip(replay_trial(
                task,
                object,
                s,
                Method::Proposed,
                c,
                traj,
            )?))
        };
        let mut out = Vec::new();
        for (without, with) in &settings {
            out.push((trial(without)?, trial(with)?));
        }
        progress();
        anyhow::Ok(out)
    });
    let mut per_seed = per_seed
        .into_iter()
        .zip(&seeds)
        .map(|(r, s)| r.map_err(|e| e.context(format!("seed {s}"))))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mut rows = Vec::new();
    for k in 0..settings.len() {
        let (a, b): (Vec<_>, Vec<_>) = per_seed
            .iter_mut()
            .map(|s| std::mem::replace(&mut s[k], (empty(), empty())))
            .unzip();
        rows.push(Row {
            addition: k.checked_sub(1).map(|i| ADDITIONS[i].name),
            defaults_without: Cell::of(&a),
            paper_with: Cell::of(&b),
        });
    }
    Ok(rows)
}

/// A trial without its samples (the table needs only its figures).
fn strip(mut t: TrialResult) -> TrialResult {
    t.samples = Vec::new();
    t.operator_metric = Vec::new();
    t
}

fn empty() -> TrialResult {
    TrialResult {
        seed: 0,
        method: Method::Proposed,
        phases: Vec::new(),
        dropped: false,
        success: false,
        final_axis_to_vertical_deg: f64::NAN,
        palm_contact_share: 0.0,
        palm_first_contact_s: None,
        samples: Vec::new(),
        operator_metric: Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_additions_are_every_difference_between_the_defaults_and_the_paper() {
        let g = [0.0, 0.0, -9.81];
        // every addition added to the paper's method gives the defaults, and every one
        // taken out of the defaults gives the paper's method
        let mut paper = ControlConfig::paper();
        let mut defaults = default_control();
        let (d0, p0) = (defaults.clone(), paper.clone());
        for a in &ADDITIONS {
            (a.copy)(&d0, &mut paper);
            (a.copy)(&p0, &mut defaults);
            // each one alone changes something
            let (without, with) = variants(a, g);
            assert_ne!(format!("{without:?}"), format!("{d0:?}"), "{}", a.name);
            assert_ne!(format!("{with:?}"), format!("{p0:?}"), "{}", a.name);
            without.validate().unwrap();
            with.validate().unwrap();
        }
        assert_eq!(format!("{paper:?}"), format!("{d0:?}"));
        assert_eq!(format!("{defaults:?}"), format!("{p0:?}"));
    }
}
