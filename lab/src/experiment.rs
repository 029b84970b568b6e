//! The experiments of section III-B: both methods on the same operator trajectory, in
//! lockstep simulation through the station's own pipeline, with the paper's metrics.

use crate::operator::{Intent, RELEASE_S, ScriptedOperator, Task};
use dexlink_common::wire::ControlMode;
use dexlink_common::{FingerId, FingerMap, Vec3};
use dexlink_robot_station::control::{ControlConfig, IopTranslation};
use dexlink_robot_station::lockstep::OperatorSample;
use dexlink_robot_station::scene::Scene;
use dexlink_robot_station::sim::{ObjectSpec, SimConfig};
use serde::Serialize;

/// Which pipeline runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// The paper's method (with its experimental IOP translation d_k = x_o^in).
    Proposed,
    /// Pure joint impedance following the operator's joint angles.
    Baseline,
}

/// One control tick as the metrics need it.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Sample {
    pub t: f64,
    pub p_xo: [f64; 3],
    pub p_xg: [f64; 3],
    pub grasping: [bool; 3],
    pub x_o: [[f64; 3]; 3],
    pub x_r: [[f64; 3]; 3],
    pub object: [f64; 3],
}

/// Metrics of one phase of one trial.
#[derive(Clone, Debug, Serialize)]
pub struct PhaseMetrics {
    pub task: Task,
    /// deg (in-grasp, pivoting) or mm (sliding); 0 for gaiting.
    pub command: f64,
    pub robot: f64,
    pub steady_state_error: f64,
    pub xo_penetration_max_mm: f64,
    pub xg_penetration_min_mm: f64,
    pub xg_penetration_max_mm: f64,
    pub reached: bool,
}

/// One trial.
#[derive(Clone, Debug, Serialize)]
pub struct TrialResult {
    pub seed: u64,
    pub method: Method,
    pub phases: Vec<PhaseMetrics>,
    pub dropped: bool,
    pub success: bool,
    #[serde(skip)]
    pub samples: Vec<Sample>,
    #[serde(skip)]
    pub operator_metric: Vec<(f64, f64, f64)>,
}

fn arr(v: &Vec3) -> [f64; 3] {
    [v.x, v.y, v.z]
}

/// Run one trial of `task` on `object` with `method`.
pub fn run_trial(
    task: Task,
    object: &ObjectSpec,
    seed: u64,
    method: Method,
) -> anyhow::Result<TrialResult> {
    run_trial_with(task, object, seed, method, &default_control())
}

/// The controller settings of the experiments: the station's defaults with the paper's
/// experimental IOP translation (`d_k = x_o^in`).
pub fn default_control() -> ControlConfig {
    ControlConfig {
        iop_translation: IopTranslation::Index,
        ..ControlConfig::default()
    }
}

/// [`run_trial`] with the given controller settings (`mode` is set from `method`).
pub fn run_trial_with(
    task: Task,
    object: &ObjectSpec,
    seed: u64,
    method: Method,
    base: &ControlConfig,
) -> anyhow::Result<TrialResult> {
    let control = ControlConfig {
        mode: match method {
            Method::Proposed => ControlMode::Proposed,
            Method::Baseline => ControlMode::Baseline,
        },
        ..base.clone()
    };
    let sim = SimConfig {
        seed,
        ..SimConfig::default()
    };
    let fingers = [FingerId::THUMB, FingerId::INDEX, FingerId::MIDDLE];
    let mut scene = Scene::new(object, crate::operator::GRIP_RADIUS, &fingers, sim, control)?;
    let centre = Vec3::from(object.start_position_mm);
    let mut op = ScriptedOperator::new(task, seed, centre, scene.lock.controller.hand().clone());
    let duration = op.duration();
    // the glove runs at 100 Hz; between frames the robot interpolates linearly, as its
    // jitter buffer does
    let mut frame_t = 0.0;
    let mut prev = op.sample(0.0);
    let mut next = op.sample(0.01);
    let mut samples = Vec::new();
    let mut released = false;
    let n = scene.lock.controller.n_fingers();
    let mut ops = FingerMap::splat(
        n,
        OperatorSample {
            x_o: Vec3::zeros(),
            valid: true,
            q_o: None,
        },
    );
    loop {
        let t = scene.time_s();
        if t >= duration - 1e-9 {
            break;
        }
        if !released && t >= RELEASE_S {
            scene.release();
            released = true;
        }
        while t >= frame_t + 0.01 - 1e-12 {
            frame_t += 0.01;
            prev = next;
            next = op.sample(frame_t + 0.01);
        }
        let a = ((t - frame_t) / 0.01).clamp(0.0, 1.0);
        for i in 0..n {
            let (p, q) = (prev.as_slice()[i], next.as_slice()[i]);
            let q_o = match (p.q_o, q.q_o) {
                (Some(a0), Some(b0)) => Some([0, 1, 2].map(|k| a0[k] + a * (b0[k] - a0[k]))),
                _ => None,
            };
            ops.as_mut_slice()[i] = OperatorSample {
                x_o: p.x_o + (q.x_o - p.x_o) * a,
                valid: true,
                q_o,
            };
        }
        let out = *scene.lock.step(&ops)?;
        let obj = scene.lock.driver.sim.reading().object_position_mm;
        let f = out.fingers.as_slice();
        samples.push(Sample {
            t,
            p_xo: [0, 1, 2].map(|i| f[i].p_xo),
            p_xg: [0, 1, 2].map(|i| f[i].p_xg),
            grasping: [0, 1, 2].map(|i| f[i].grasping),
            x_o: [0, 1, 2].map(|i| arr(&f[i].x_o)),
            x_r: [0, 1, 2].map(|i| arr(&f[i].x_r)),
            object: arr(&obj),
        });
    }
    Ok(evaluate(&op, seed, method, samples, centre))
}

/// Angle (deg) about world z of x_mi − x_th.
fn yaw_deg(x: &[[f64; 3]; 3]) -> f64 {
    let d = Vec3::from(x[2]) - Vec3::from(x[0]);
    d.y.atan2(d.x).to_degrees()
}

/// Distance (mm) from the thumb-middle midpoint to the index.
fn slide_mm(x: &[[f64; 3]; 3]) -> f64 {
    let mid = (Vec3::from(x[0]) + Vec3::from(x[2])) * 0.5;
    (Vec3::from(x[1]) - mid).norm()
}

/// Rotation (deg) of the IOP e_z (eq. 5) about the pinch axis `axis`.
fn pivot_deg(x: &[[f64; 3]; 3], axis: &Vec3, reference: &Vec3) -> f64 {
    let th = Vec3::from(x[0]);
    let ez = (Vec3::from(x[2]) - th)
        .cross(&(Vec3::from(x[1]) - th))
        .normalize();
    let e = ez - axis * ez.dot(axis);
    let r = reference - axis * reference.dot(axis);
    let ang = r.cross(&e).dot(axis).atan2(r.dot(&e));
    ang.to_degrees()
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 { 0.0 } else { s / n as f64 }
}

fn evaluate(
    op: &ScriptedOperator,
    seed: u64,
    method: Method,
    samples: Vec<Sample>,
    centre: Vec3,
) -> TrialResult {
    let mut phases = Vec::new();
    let mut dropped = false;
    for s in &samples {
        let o = Vec3::from(s.object);
        if (o - centre).norm() > 40.0 || o.z < centre.z - 20.0 {
            dropped = true;
        }
    }
    let mut operator_metric = Vec::new();
    for ph in &op.phases {
        let in_phase: Vec<&Sample> = samples
            .iter()
            .filter(|s| s.t >= ph.start && s.t < ph.end)
            .collect();
        if in_phase.is_empty() {
            continue;
        }
        let first = in_phase[0];
        let steady: Vec<&&Sample> = in_phase.iter().filter(|s| s.t >= ph.end - 0.5).collect();
        let intent: Intent = op.intent(ph.start);
        // pinch axis after the yaw so far
        let axis = nalgebra::Rotation3::from_axis_angle(&Vec3::z_axis(), intent.yaw) * Vec3::x();
        let z_ref = {
            let th = Vec3::from(first.x_o[0]);
            (Vec3::from(first.x_o[2]) - th)
                .cross(&(Vec3::from(first.x_o[1]) - th))
                .normalize()
        };
        let metric = |x: &[[f64; 3]; 3]| -> f64 {
            match ph.task {
                Task::InGrasp => yaw_deg(x),
                Task::Sliding => slide_mm(x),
                Task::Pivoting => pivot_deg(x, &axis, &z_ref),
                _ => 0.0,
            }
        };
        let base_o = metric(&first.x_o);
        let base_r = metric(&first.x_r);
        for s in &in_phase {
            operator_metric.push((s.t, metric(&s.x_o) - base_o, metric(&s.x_r) - base_r));
        }
        let cmd = mean(steady.iter().map(|s| metric(&s.x_o) - base_o));
        let rob = mean(steady.iter().map(|s| metric(&s.x_r) - base_r));
        // penetration: thumb and middle, as the paper reports
        let mut xo_max = f64::NEG_INFINITY;
        let mut xg_min = f64::INFINITY;
        let mut xg_max = f64::NEG_INFINITY;
        for s in &in_phase {
            for i in [0, 2] {
                if s.grasping[i] {
                    xo_max = xo_max.max(s.p_xo[i]);
                    xg_min = xg_min.min(s.p_xg[i]);
                    xg_max = xg_max.max(s.p_xg[i]);
                }
            }
        }
        if !xo_max.is_finite() {
            xo_max = 0.0;
            xg_min = 0.0;
            xg_max = 0.0;
        }
        let reached = match ph.task {
            Task::Gaiting => steady.iter().all(|s| s.grasping[1]),
            _ => cmd.abs() > 1e-6 && rob / cmd > 0.5,
        } && steady
            .iter()
            .all(|s| s.grasping.iter().filter(|g| **g).count() >= 2);
        phases.push(PhaseMetrics {
            task: ph.task,
            command: cmd,
            robot: rob,
            steady_state_error: (cmd - rob).abs(),
            xo_penetration_max_mm: xo_max,
            xg_penetration_min_mm: xg_min,
            xg_penetration_max_mm: xg_max,
            reached,
        });
    }
    let success = !dropped && phases.iter().all(|p| p.reached);
    TrialResult {
        seed,
        method,
        phases,
        dropped,
        success,
        samples,
        operator_metric,
    }
}

/// Aggregate over trials, as the paper reports (mean and max).
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    pub xo_penetration_max_mm: f64,
    pub xg_penetration_min_mm: f64,
    pub xg_penetration_max_mm: f64,
    pub command: f64,
    pub command_max: f64,
    pub steady_state_error_mean: f64,
    pub steady_state_error_max: f64,
    pub successes: usize,
    pub trials: usize,
    /// Per phase of the sequence (one entry for a single task).
    pub phases: Vec<PhaseSummary>,
}

#[derive(Clone, Debug, Serialize)]
pub struct PhaseSummary {
    pub task: Task,
    pub command: f64,
    pub steady_state_error_mean: f64,
    pub steady_state_error_max: f64,
    pub xo_penetration_max_mm: f64,
    pub xg_penetration_min_mm: f64,
    pub xg_penetration_max_mm: f64,
    pub reached: usize,
}

pub fn summarize(trials: &[TrialResult]) -> Summary {
    let n_phases = trials.iter().map(|t| t.phases.len()).max().unwrap_or(0);
    let mut phases = Vec::new();
    for k in 0..n_phases {
        let ps: Vec<&PhaseMetrics> = trials.iter().filter_map(|t| t.phases.get(k)).collect();
        phases.push(PhaseSummary {
            task: ps[0].task,
            command: mean(ps.iter().map(|p| p.command)),
            steady_state_error_mean: mean(ps.iter().map(|p| p.steady_state_error)),
            steady_state_error_max: ps.iter().map(|p| p.steady_state_error).fold(0.0, f64::max),
            xo_penetration_max_mm: ps
                .iter()
                .map(|p| p.xo_penetration_max_mm)
                .fold(f64::NEG_INFINITY, f64::max),
            xg_penetration_min_mm: ps
                .iter()
                .map(|p| p.xg_penetration_min_mm)
                .fold(f64::INFINITY, f64::min),
            xg_penetration_max_mm: ps
                .iter()
                .map(|p| p.xg_penetration_max_mm)
                .fold(f64::NEG_INFINITY, f64::max),
            reached: ps.iter().filter(|p| p.reached).count(),
        });
    }
    // the headline figures: the last motion phase that has a command (the task itself for
    // a single task)
    let head = phases
        .iter()
        .rev()
        .find(|p| p.task != Task::Gaiting)
        .or(phases.last());
    let all: Vec<&PhaseMetrics> = trials.iter().flat_map(|t| t.phases.iter()).collect();
    Summary {
        xo_penetration_max_mm: all
            .iter()
            .map(|p| p.xo_penetration_max_mm)
            .fold(f64::NEG_INFINITY, f64::max),
        xg_penetration_min_mm: all
            .iter()
            .map(|p| p.xg_penetration_min_mm)
            .fold(f64::INFINITY, f64::min),
        xg_penetration_max_mm: all
            .iter()
            .map(|p| p.xg_penetration_max_mm)
            .fold(f64::NEG_INFINITY, f64::max),
        command: head.map(|p| p.command).unwrap_or(0.0),
        command_max: {
            let task = head.map(|p| p.task);
            all.iter()
                .filter(|p| Some(p.task) == task)
                .map(|p| p.command.abs())
                .fold(0.0, f64::max)
        },
        steady_state_error_mean: head.map(|p| p.steady_state_error_mean).unwrap_or(0.0),
        steady_state_error_max: head.map(|p| p.steady_state_error_max).unwrap_or(0.0),
        successes: trials.iter().filter(|t| t.success).count(),
        trials: trials.len(),
        phases,
    }
}
