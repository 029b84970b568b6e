//! Section III-C in the lab: imitation learning from teleoperation data.
//!
//! `collect` teleoperates the sequence (b)→(e) of Fig. 5 (the regrasp: gaiting, sliding,
//! pivoting from a thumb-middle pinch) on the screwdriver with the scripted operator,
//! through the station's pipeline with the proposed method, and records each demonstration
//! with the robot station's own recorder (the MCAP `robot-station run --record` writes);
//! `train` reads them back (`dexlink_learn::dataset`) and fits two behavior-cloning
//! policies, one on the IK of the operator's commands x_o, one on the IK of the constrained
//! commands x_g; `evaluate` runs them in the simulator in the paper's three combinations
//! (C1: x_o policy, pipeline without the constraint; C2: x_g policy, without; C3: x_g
//! policy, the whole pipeline), the policy's output being the operator command, and
//! measures the paper's figures; `report` prints them beside the paper's and draws the
//! boxplots.
//!
//! Seeds are kept apart: demonstrations from [`DEMO_SEEDS`], the split and the training
//! from [`TRAIN_SEED`], the headline evaluation runs from [`EVAL_SEEDS`], the development
//! runs (where the design was chosen) from [`DEV_EVAL_SEED`]: collection and training never
//! see an evaluation seed.

use crate::experiment::{self, Drive, FRAME_S, Sample};
use crate::operator::{ScriptedOperator, TASK_START_S, Task};
use anyhow::{Context, Result, bail};
use dexlink_common::record::TickRecord;
use dexlink_common::wire::{ControlMode, Staleness};
use dexlink_common::{FingerId, FingerMap, HandModel, Vec3};
use dexlink_learn::dataset::{self, Demo, InputSpec};
use dexlink_learn::features::{self, ACTION_LEN, ActionSource, FINGERS, FRAME_LEN};
use dexlink_learn::policy::Policy;
use dexlink_learn::stats;
use dexlink_learn::train::{TrainConfig, TrainReport};
use dexlink_robot_station::lockstep::OperatorSample;
use dexlink_robot_station::scene::Scene;
use dexlink_robot_station::sim::{ObjectSpec, SimConfig};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// Seeds of the demonstrations (operator variation, placement, sensor noise): tried in
/// order until [`DEMOS`] of them succeed.
pub const DEMO_SEEDS: std::ops::Range<u64> = crate::seeds::DEMONSTRATIONS;
/// Demonstrations collected, as the paper's 30 trajectories.
pub const DEMOS: usize = 30;
/// Demonstrations held out for validation.
pub const VALIDATION_DEMOS: usize = 5;
/// The split's and the training's seed.
pub const TRAIN_SEED: u64 = crate::seeds::TRAINING;
/// Evaluation runs' seeds (placement, sensor noise and bias): never used before; run k
/// uses the first + k.
pub const EVAL_SEEDS: std::ops::Range<u64> = crate::seeds::LEARNING_HELD_OUT;
/// The development block of evaluation seeds: the input history and the end condition were
/// chosen on runs from here, never on [`EVAL_SEEDS`].
pub const DEV_EVAL_SEED: u64 = crate::seeds::LEARNING_DEVELOPMENT.start;
/// The policy's input: the frames 0, 0.1, 0.2, 0.5, 1.0 and 1.5 s back, longer than the
/// demonstrations' 1 s holds (the findings, "Imitation learning", have the single frame and
/// the shorter histories measured against it).
pub const DEFAULT_LAGS: [usize; 6] = [0, 25, 50, 125, 250, 375];
/// Largest placement error of the object, mm (x and y, uniform): a person puts it in the
/// fixture by hand.
pub const PLACEMENT_MM: f64 = 1.0;
/// Where (b) is: the pinch made, the operator's first motion. The policies learn from here
/// on, and take over from the scripted operator here in the evaluation (the paper's policies
/// ran (b)→(e), the hand already pinching the screwdriver).
pub const POLICY_START_S: f64 = TASK_START_S;
/// Bootstrap resamples, as the paper.
pub const RESAMPLES: usize = 5000;

/// The object as placed for run `seed`.
pub fn placed(object: &ObjectSpec, seed: u64) -> ObjectSpec {
    let mut rng = dexlink_common::rng::Rng::new(seed ^ 0x5EED_0F91_ACE0_0000);
    let mut o = object.clone();
    for k in 0..2 {
        o.start_position_mm[k] += PLACEMENT_MM * (2.0 * rng.uniform() - 1.0);
    }
    o
}

/// The longitudinal axis of the object at its pose in `r`, palm frame.
pub fn axis_of(r: &TickRecord, axis: &Vec3) -> Vec3 {
    let [x, y, z, w] = r.object_quat_xyzw;
    let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
    q * axis.normalize()
}

fn angle_deg(a: &Vec3, b: &Vec3) -> f64 {
    a.normalize()
        .dot(&b.normalize())
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

fn controller(mode: ControlMode) -> dexlink_robot_station::control::ControlConfig {
    let mut c = experiment::default_control();
    c.mode = mode;
    c
}

/// One demonstration as collected.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Collected {
    pub seed: u64,
    pub file: Option<PathBuf>,
    pub ticks: u64,
    /// The object kept to the end (a demonstration that dropped it is rejected). The lab's
    /// sequence judgement (every phase at 80 % of its command) is not asked of a
    /// demonstration: its operator did what it did, as a person's would.
    pub success: bool,
}

/// Teleoperate one demonstration (seed `seed`) with the proposed method and record it to
/// `path` with the robot station's recorder.
pub fn collect_demo(object: &ObjectSpec, seed: u64, path: &Path) -> Result<(u64, bool)> {
    let obj = placed(object, seed);
    let hand = HandModel::default_hand();
    let centre = Vec3::from(obj.start_position_mm);
    let mut op =
        ScriptedOperator::new(Task::Regrasp, seed, centre, hand.clone()).with_layout(obj.operator);
    let duration_s = op.duration();
    let judge = op.clone();
    let stop = Arc::new(AtomicBool::new(false));
    let wall0_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    let rec = dexlink_robot_station::recorder::start(
        dexlink_robot_station::recorder::RecorderConfig {
            path: Some(path.to_path_buf()),
            live: None,
            wall0_ns,
            model: dexlink_robot_station::recorder::view::SceneModel::new(&obj, &hand),
        },
        stop.clone(),
    )?;
    let start_rotation = obj.start_rotation();
    let mut record = TickRecord::empty(hand.n_fingers());
    let mut tick = 0u64;
    let samples = experiment::drive(
        &obj,
        SimConfig {
            seed,
            ..SimConfig::default()
        },
        controller(ControlMode::Proposed),
        Drive {
            frame: &mut |k, scene: &Scene| {
                experiment::watched_frame(&mut op, &start_rotation, k, scene)
            },
            tick: &mut |scene: &Scene, ops: &FingerMap<OperatorSample>| {
                tick += 1;
                fill(&mut record, scene, ops, tick, wall0_ns);
                rec.sink.push_wait(record);
                true
            },
            duration_s,
        },
    );
    stop.store(true, std::sync::atomic::Ordering::Release);
    let written = rec.join()?;
    let samples = samples?;
    let trial = experiment::judge(&judge, seed, samples, centre, Vec3::from(obj.axis));
    Ok((written, !trial.dropped))
}

/// The tick's record, filled as the station fills it (no network here: nothing received,
/// no jitter buffer, no latency: those fields stay 0, the operator's command reaching the
/// controller in the same tick).
fn fill(
    r: &mut TickRecord,
    scene: &Scene,
    ops: &FingerMap<OperatorSample>,
    tick: u64,
    wall0_ns: u64,
) {
    let played = ops.map(|o| o.x_o);
    dexlink_robot_station::station::core::fill_record(r, &scene.lock, &played);
    r.time_ns = scene.lock.state.time_ns;
    r.wall_ns = wall0_ns + r.time_ns;
    r.tick = tick;
    r.staleness = Staleness::Live;
}

/// Collect [`DEMOS`] demonstrations into `dir` (`demo-<seed>.mcap`); one that dropped the
/// object is kept as `demo-<seed>.mcap.rejected` and another seed is tried.
pub fn collect(
    object: &ObjectSpec,
    dir: &Path,
    n: usize,
    progress: &dyn Fn(usize),
) -> Result<Vec<Collected>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut out = Vec::new();
    let mut good = 0;
    for seed in DEMO_SEEDS {
        if good == n {
            break;
        }
        let path = dir.join(format!("demo-{seed}.mcap"));
        let (ticks, success) = collect_demo(object, seed, &path)?;
        let file = if success {
            good += 1;
            progress(good);
            Some(path)
        } else {
            let rejected = path.with_extension("mcap.rejected");
            std::fs::rename(&path, &rejected)?;
            None
        };
        out.push(Collected {
            seed,
            file,
            ticks,
            success,
        });
    }
    if good < n {
        bail!(
            "only {good} of {n} demonstrations succeeded in {} seeds",
            out.len()
        );
    }
    Ok(out)
}

/// What `train` leaves: both policies and their reports.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Trained {
    pub x_o: TrainReport,
    pub x_g: TrainReport,
    pub counts: dataset::Counts,
    pub train_demos: Vec<String>,
    pub validation_demos: Vec<String>,
    pub lags: Vec<usize>,
    pub clock: bool,
    pub config: TrainConfig,
}

/// The policy file of each action source in `dir`.
pub fn policy_path(dir: &Path, a: ActionSource) -> PathBuf {
    dir.join(format!("policy-{}.safetensors", a.name()))
}

/// Train the x_o and the x_g policy on the demonstrations in `demos_dir`, into `out`.
pub fn train(
    demos_dir: &Path,
    out: &Path,
    lags: &[usize],
    clock: bool,
    cfg: &TrainConfig,
    progress: &mut dyn FnMut(ActionSource, usize, f64),
) -> Result<Trained> {
    let demos = dataset::read_dir(demos_dir)?;
    let hand = HandModel::default_hand();
    let (tr, va) = dataset::split(demos.len(), VALIDATION_DEMOS, cfg.seed);
    let spec = InputSpec {
        lags: lags.to_vec(),
        from_s: POLICY_START_S,
        clock,
    };
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut reports = Vec::new();
    let mut counts = dataset::Counts::default();
    for a in [ActionSource::Operator, ActionSource::Constrained] {
        let (train_set, c) = dataset::build(&demos, &tr, &spec, a, &hand)?;
        let (val_set, _) = dataset::build(&demos, &va, &spec, a, &hand)?;
        counts = c;
        let (policy, report) =
            dexlink_learn::train::train(&train_set, &val_set, &spec, cfg, &mut |s, l| {
                progress(a, s, l)
            })?;
        policy.save(&policy_path(out, a))?;
        reports.push(report);
    }
    let names = |v: &[usize]| v.iter().map(|i| demos[*i].name.clone()).collect();
    let x_g = reports.pop().expect("two reports");
    let x_o = reports.pop().expect("two reports");
    Ok(Trained {
        x_o,
        x_g,
        counts,
        train_demos: names(&tr),
        validation_demos: names(&va),
        lags: lags.to_vec(),
        clock,
        config: cfg.clone(),
    })
}

/// The paper's three combinations.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Condition {
    C1,
    C2,
    C3,
}

impl Condition {
    pub const ALL: [Condition; 3] = [Condition::C1, Condition::C2, Condition::C3];
    pub fn action(self) -> ActionSource {
        match self {
            Condition::C1 => ActionSource::Operator,
            _ => ActionSource::Constrained,
        }
    }
    pub fn mode(self) -> ControlMode {
        match self {
            Condition::C3 => ControlMode::Proposed,
            _ => ControlMode::NoConstraint,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Condition::C1 => "C1",
            Condition::C2 => "C2",
            Condition::C3 => "C3",
        }
    }
}

/// The end condition, carried from the paper to the lab (see the findings, "Imitation
/// learning"): the object's axis within `threshold_deg` of `axis` (the demonstrations'
/// mean final axis, palm frame) while the hand holds it (two fingers or more grasping) for
/// [`END_HOLD_S`],
/// `threshold_deg` chosen as the paper chose its 30 deg, as the angle within which most
/// ([`MOST`]) of the demonstrations end; or the action not changing by more than
/// [`STILL_RAD`] for [`STILL_S`], or [`TIME_LIMIT`] times the longest demonstration.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Goal {
    pub axis: [f64; 3],
    pub threshold_deg: f64,
    /// The demonstrations' final angle to `axis`, deg, and their start's.
    pub demo_end_deg: Vec<f64>,
    pub demo_start_deg: Vec<f64>,
    pub longest_demo_s: f64,
    /// The demonstrations' sliding amount, mm (see [`sliding_mm`]).
    pub demo_sliding_mm: Vec<f64>,
}

/// The action is "no longer changing" when no joint command moved more than this over
/// [`STILL_S`], rad (0.3 deg).
pub const STILL_RAD: f64 = 0.005;
/// The end pose counts once held this long, s: an object tumbling through it does not.
pub const END_HOLD_S: f64 = 0.5;
pub const STILL_S: f64 = 1.5;
pub const TIME_LIMIT: f64 = 1.5;
/// The paper's threshold, deg: reported beside ours (see [`Goal`]).
pub const PAPER_THRESHOLD_DEG: f64 = 30.0;
/// "Most of the demonstrations": the end threshold is the angle this share of them end
/// within.
pub const MOST: f64 = 0.9;

/// The sliding amount of a run: how far the thumb-middle midpoint moved along the object's
/// longitudinal axis (in the object's frame, motion capture), from (b)
/// ([`POLICY_START_S`]) to the end, mm.
pub fn sliding_mm(records: &[TickRecord], axis: &Vec3) -> f64 {
    let along = |r: &TickRecord| -> f64 {
        let [x, y, z, w] = r.object_quat_xyzw;
        let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
        let mid = (Vec3::from(r.x_r.as_slice()[0]) + Vec3::from(r.x_r.as_slice()[2])) * 0.5;
        (q.inverse() * (mid - Vec3::from(r.object_position_mm))).dot(&axis.normalize())
    };
    let start = records
        .iter()
        .find(|r| r.time_ns as f64 * 1e-9 >= POLICY_START_S)
        .unwrap_or(&records[0]);
    (along(&records[records.len() - 1]) - along(start)).abs()
}

/// The goal the demonstrations in `demos` set.
pub fn goal(demos: &[Demo], object: &ObjectSpec) -> Goal {
    let a = Vec3::from(object.axis);
    let ends: Vec<Vec3> = demos
        .iter()
        .map(|d| axis_of(&d.records[d.records.len() - 1], &a))
        .collect();
    let mean = ends.iter().fold(Vec3::zeros(), |s, v| s + v).normalize();
    let demo_end_deg: Vec<f64> = ends.iter().map(|e| angle_deg(e, &mean)).collect();
    let demo_start_deg = demos
        .iter()
        .map(|d| {
            let b = d
                .records
                .iter()
                .find(|r| r.time_ns as f64 * 1e-9 >= POLICY_START_S)
                .unwrap_or(&d.records[0]);
            angle_deg(&axis_of(b, &a), &mean)
        })
        .collect();
    Goal {
        axis: [mean.x, mean.y, mean.z],
        threshold_deg: stats::quantile(&demo_end_deg, MOST),
        demo_end_deg,
        demo_start_deg,
        longest_demo_s: demos
            .iter()
            .map(|d| d.records[d.records.len() - 1].time_ns as f64 * 1e-9)
            .fold(0.0, f64::max),
        demo_sliding_mm: demos.iter().map(|d| sliding_mm(&d.records, &a)).collect(),
    }
}

/// How a run ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum End {
    Reached,
    ActionStill,
    TimeLimit,
    Dropped,
}

/// One evaluation run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunResult {
    pub condition: Condition,
    pub seed: u64,
    pub success: bool,
    pub end: End,
    pub duration_s: f64,
    /// Mean over the run's time steps from (b) of the thumb's and middle's mean P(x_g) (the command
    /// the pipeline executed: with the constraint off, x_g = x_o), grasping fingers only, mm.
    #[serde(with = "nan_as_null")]
    pub penetration_mean_mm: f64,
    #[serde(with = "nan_as_null")]
    pub sliding_mm: f64,
    #[serde(with = "nan_as_null")]
    pub final_axis_deg: f64,
    /// The smallest angle of the axis to the goal while the hand held the object, deg: the
    /// run would have ended "reached" at any threshold above it (the paper's literal 30 deg
    /// is met by [`PAPER_THRESHOLD_DEG`] `>=` this).
    #[serde(with = "nan_as_null")]
    pub min_held_axis_deg: f64,
    /// Per time step, for the boxplots and the bootstrap.
    #[serde(skip)]
    pub penetration_steps: Vec<f64>,
}

/// The per-step penetration of a tick: the mean P(x_g) of thumb and middle where grasping.
fn step_penetration(s: &Sample) -> Option<f64> {
    let v: Vec<f64> = [0, 2]
        .into_iter()
        .filter(|&i| s.grasping[i] && s.p_xg[i].is_finite())
        .map(|i| s.p_xg[i])
        .collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// What acts from (b) on.
#[derive(Clone, Copy, Debug)]
pub enum Actor<'a> {
    /// A trained policy, closed loop.
    Policy(&'a Policy),
    /// A demonstration's own recorded action, open loop: (time s, joint angle commands),
    /// in time order. The check of what the data holds: a run that fails with it fails for
    /// the pipeline and the physics, not for the learning.
    Replay(&'a [(f64, [f32; ACTION_LEN])]),
}

impl Actor<'_> {
    /// The action for the frame at `t_s` given the input; `None` while there is none.
    fn act(&self, t_s: f64, input: &[f32]) -> Option<Result<[f32; ACTION_LEN]>> {
        match self {
            Actor::Policy(p) => Some(p.act(input)),
            Actor::Replay(a) => {
                let k = a.partition_point(|(t, _)| *t <= t_s + 1e-9);
                (k > 0).then(|| Ok(a[k - 1].1))
            }
        }
    }

    fn lags(&self) -> &[usize] {
        match self {
            Actor::Policy(p) => &p.lags,
            Actor::Replay(_) => &[0],
        }
    }

    fn clock(&self) -> bool {
        matches!(self, Actor::Policy(p) if p.clock)
    }
}

/// The recorded actions of `demo` (`action`'s IK, see [`dataset::command_angles`]).
pub fn recorded_actions(demo: &Demo, action: ActionSource) -> Vec<(f64, [f32; ACTION_LEN])> {
    let hand = HandModel::default_hand();
    let mut warm = [[0.0; 3]; FINGERS];
    for (i, w) in warm.iter_mut().enumerate() {
        *w = demo.records[0].q.as_slice()[i];
    }
    demo.records
        .iter()
        .map(|r| {
            dataset::command_angles(&hand, action.targets(r), &mut warm);
            let mut a = [0f32; ACTION_LEN];
            for k in 0..ACTION_LEN {
                a[k] = warm[k / 3][k % 3] as f32;
            }
            (r.time_ns as f64 * 1e-9, a)
        })
        .collect()
}

/// Run `actor` in `condition` on the object placed by `seed`.
#[allow(clippy::too_many_lines)] // one evaluation run, phase by phase; to split
pub fn evaluate_run(
    actor: Actor<'_>,
    condition: Condition,
    object: &ObjectSpec,
    goal: &Goal,
    seed: u64,
) -> Result<RunResult> {
    let obj = placed(object, seed);
    let hand = HandModel::default_hand();
    let axis = Vec3::from(obj.axis);
    let target = Vec3::from(goal.axis);
    let centre = Vec3::from(obj.start_position_mm);
    // the setup, (a) to (b): the scripted operator of this seed closes the pinch
    let start_rotation = obj.start_rotation();
    let mut setup =
        ScriptedOperator::new(Task::Regrasp, seed, centre, hand.clone()).with_layout(obj.operator);
    // what the policy's frames and the tick's checks share
    struct Run {
        records: Vec<TickRecord>,
        frames: Vec<[f32; FRAME_LEN]>,
        actions: Vec<(f64, [f64; ACTION_LEN])>,
        last_cmd: Option<FingerMap<OperatorSample>>,
        input: Vec<f32>,
        end: End,
        err: Option<anyhow::Error>,
        record: TickRecord,
        min_held: f64,
        /// Since when the end pose has been held (s), while it is.
        at_goal_since: Option<f64>,
    }
    let run = std::cell::RefCell::new(Run {
        records: Vec::new(),
        frames: Vec::new(),
        actions: Vec::new(),
        last_cmd: None,
        input: Vec::new(),
        end: End::TimeLimit,
        err: None,
        record: TickRecord::empty(hand.n_fingers()),
        min_held: f64::INFINITY,
        at_goal_since: None,
    });
    let samples = experiment::drive(
        &obj,
        SimConfig {
            seed,
            ..SimConfig::default()
        },
        controller(condition.mode()),
        Drive {
            frame: &mut |k, scene: &Scene| {
                let r = &mut *run.borrow_mut();
                if (k as f64) * FRAME_S < POLICY_START_S - 1e-9 {
                    let f = experiment::watched_frame(&mut setup, &start_rotation, k, scene);
                    r.last_cmd = Some(f);
                    return f;
                }
                let reading = scene.sim().reading();
                let q_now: Vec<[f64; 3]> = match r.records.last() {
                    Some(rec) => rec.q.as_slice().to_vec(),
                    None => reading.fingers.as_slice().iter().map(|f| f.q).collect(),
                };
                let y = if r.frames.is_empty() {
                    None
                } else {
                    features::stack(&r.frames, r.frames.len() - 1, actor.lags(), &mut r.input);
                    if actor.clock() {
                        let (first, last) = (&r.records[0], &r.records[r.records.len() - 1]);
                        r.input.push(dataset::clock_s(
                            last.time_ns,
                            first.time_ns,
                            POLICY_START_S,
                        ));
                    }
                    match actor.act(k as f64 * FRAME_S, &r.input) {
                        Some(Ok(y)) => Some(y),
                        Some(Err(e)) => {
                            r.err.get_or_insert(e);
                            None
                        }
                        None => None,
                    }
                };
                let cmd = command(&hand, &q_now, y.as_ref(), r.last_cmd.as_ref());
                if let Some(y) = y {
                    r.actions.push((scene.time_s(), y.map(f64::from)));
                }
                r.last_cmd = Some(cmd);
                cmd
            },
            tick: &mut |scene: &Scene, ops: &FingerMap<OperatorSample>| {
                let r = &mut *run.borrow_mut();
                let n = r.records.len() as u64 + 1;
                fill(&mut r.record, scene, ops, n, 0);
                let mut f = [0f32; FRAME_LEN];
                if features::frame(&r.record, &mut f).is_err() {
                    // a non-finite reading: the last good frame stands
                    f = r.frames.last().copied().unwrap_or(f);
                }
                r.frames.push(f);
                let record = r.record;
                r.records.push(record);
                let t = scene.time_s();
                let o = Vec3::from(record.object_position_mm);
                let held = record.grasping.as_slice().iter().filter(|g| **g).count() >= 2;
                let off = angle_deg(&axis_of(&record, &axis), &target);
                if held && t > POLICY_START_S {
                    r.min_held = r.min_held.min(off);
                }
                let dropped = (o - centre).norm() > 40.0 || o.z < centre.z - 20.0;
                let at_goal = t > POLICY_START_S && held && off <= goal.threshold_deg;
                match end_of(&mut r.at_goal_since, t, dropped, at_goal, &r.actions) {
                    Some(e) => {
                        r.end = e;
                        false
                    }
                    None => true,
                }
            },
            duration_s: TIME_LIMIT * goal.longest_demo_s,
        },
    )?;
    let Run {
        records,
        end,
        err,
        min_held,
        ..
    } = run.into_inner();
    if let Some(e) = err {
        return Err(e.context("the policy failed to act"));
    }
    let steps: Vec<f64> = samples
        .iter()
        .filter(|s| s.t >= POLICY_START_S)
        .filter_map(step_penetration)
        .collect();
    let last = records.last().context("the run has no ticks")?;
    Ok(RunResult {
        condition,
        seed,
        success: end == End::Reached,
        end,
        duration_s: last.time_ns as f64 * 1e-9,
        penetration_mean_mm: if steps.is_empty() {
            f64::NAN
        } else {
            stats::mean(&steps)
        },
        sliding_mm: sliding_mm(&records, &axis),
        final_axis_deg: angle_deg(&axis_of(last, &axis), &target),
        min_held_axis_deg: min_held,
        penetration_steps: steps,
    })
}

/// The operator command of the policy's action `y` (the joint angle commands): `q_o = y`
/// and `x_o` its fingertips; without an action yet, the last command (or the hand where it
/// is, `q_now`).
fn command(
    hand: &HandModel,
    q_now: &[[f64; 3]],
    y: Option<&[f32; ACTION_LEN]>,
    last: Option<&FingerMap<OperatorSample>>,
) -> FingerMap<OperatorSample> {
    let n = hand.n_fingers();
    let mut out = FingerMap::splat(
        n,
        OperatorSample {
            x_o: Vec3::zeros(),
            valid: true,
            q_o: None,
        },
    );
    for i in 0..n {
        let f = FingerId::new(i).expect("finger");
        let q = match (y, last) {
            (Some(y), _) if i < FINGERS => [0, 1, 2].map(|k| f64::from(y[3 * i + k])),
            (_, Some(l)) => {
                out[f] = l[f];
                continue;
            }
            _ => q_now[i],
        };
        out[f] = OperatorSample {
            x_o: hand.finger(f).fk(&q),
            valid: true,
            q_o: Some(q),
        };
    }
    out
}

/// How the run ends at this tick, if it does: dropped, the end pose held for
/// [`END_HOLD_S`] (`at_goal_since` tracks since when it has been), or the action still.
fn end_of(
    at_goal_since: &mut Option<f64>,
    t: f64,
    dropped: bool,
    at_goal: bool,
    actions: &[(f64, [f64; ACTION_LEN])],
) -> Option<End> {
    if at_goal {
        at_goal_since.get_or_insert(t);
    } else {
        *at_goal_since = None;
    }
    if dropped {
        Some(End::Dropped)
    } else if at_goal_since.is_some_and(|s| t - s >= END_HOLD_S - 1e-9) {
        Some(End::Reached)
    } else if still(actions, t) {
        Some(End::ActionStill)
    } else {
        None
    }
}

/// Whether no action moved more than [`STILL_RAD`] over the last [`STILL_S`] (and the
/// policy has acted for that long after the release).
fn still(actions: &[(f64, [f64; ACTION_LEN])], t: f64) -> bool {
    if t < POLICY_START_S + STILL_S || actions.is_empty() {
        return false;
    }
    let from = actions.partition_point(|(ta, _)| *ta < t - STILL_S);
    if from == 0 {
        return false;
    }
    let base = actions[from].1;
    actions[from..]
        .iter()
        .all(|(_, a)| a.iter().zip(&base).all(|(x, b)| (x - b).abs() <= STILL_RAD))
}

/// Figures of one condition.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ConditionSummary {
    pub successes: usize,
    pub runs: usize,
    /// Runs whose axis came within the goal's threshold while held, for however short a
    /// time: the paper's instantaneous form of the condition (from the same runs).
    pub successes_without_hold: usize,
    /// Runs that met the paper's literal condition (the axis within 30 deg of the goal,
    /// held) at some point: mid-task here, see [`Goal`].
    pub successes_at_30_deg: usize,
    #[serde(with = "nan_as_null")]
    pub penetration_mean_mm: f64,
    /// Mean over the successful runs (the paper plots only those), mm; NaN when none.
    #[serde(with = "nan_as_null")]
    pub sliding_mean_mm: f64,
    #[serde(with = "nan_as_null")]
    pub sliding_all_runs_mean_mm: f64,
    pub runs_detail: Vec<RunResult>,
}

/// Everything `evaluate` measured, and the statistics on it.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Evaluation {
    #[serde(rename = "C1")]
    pub c1: ConditionSummary,
    #[serde(rename = "C2")]
    pub c2: ConditionSummary,
    #[serde(rename = "C3")]
    pub c3: ConditionSummary,
    #[serde(with = "nan_as_null::pair")]
    pub ci_penetration_c2_c3_mm: [f64; 2],
    #[serde(with = "nan_as_null::pair")]
    pub ci_penetration_c2_c1_mm: [f64; 2],
    #[serde(with = "nan_as_null::pair")]
    pub ci_sliding_c2_c3_mm: [f64; 2],
    pub goal: Goal,
    pub eval_seeds: Vec<u64>,
    /// What the policies were trained with (`training.json`), when known.
    pub training: Option<Trained>,
    pub wall_s: f64,
    /// The per-step penetration of each condition, for the boxplots.
    pub penetration_steps: [Vec<f64>; 3],
}

/// Every run's per-step penetration, pooled (the boxplots' and the bootstrap's data).
pub fn pooled_steps(runs: &[RunResult]) -> Vec<f64> {
    runs.iter()
        .flat_map(|r| r.penetration_steps.iter().copied())
        .collect()
}

/// The sliding amounts of the successful runs (the paper plots only those).
pub fn successful_slides(runs: &[RunResult]) -> Vec<f64> {
    runs.iter()
        .filter(|r| r.success)
        .map(|r| r.sliding_mm)
        .collect()
}

fn summarize(runs: Vec<RunResult>, threshold_deg: f64) -> ConditionSummary {
    let ok = successful_slides(&runs);
    let steps = pooled_steps(&runs);
    ConditionSummary {
        successes: ok.len(),
        runs: runs.len(),
        successes_without_hold: runs
            .iter()
            .filter(|r| r.min_held_axis_deg <= threshold_deg)
            .count(),
        successes_at_30_deg: runs
            .iter()
            .filter(|r| r.min_held_axis_deg <= PAPER_THRESHOLD_DEG)
            .count(),
        penetration_mean_mm: if steps.is_empty() {
            f64::NAN
        } else {
            stats::mean(&steps)
        },
        sliding_mean_mm: if ok.is_empty() {
            f64::NAN
        } else {
            stats::mean(&ok)
        },
        sliding_all_runs_mean_mm: stats::mean(
            &runs.iter().map(|r| r.sliding_mm).collect::<Vec<_>>(),
        ),
        runs_detail: runs,
    }
}

/// Evaluate the policies in `models` (both) on `seeds`, against the goal of the
/// demonstrations in `demos_dir`; runs on `jobs` threads.
pub fn evaluate(
    demos_dir: &Path,
    models: &Path,
    object: &ObjectSpec,
    seeds: &[u64],
    jobs: usize,
    progress: &(dyn Fn() + Sync),
) -> Result<Evaluation> {
    let t0 = std::time::Instant::now();
    let demos = dataset::read_dir(demos_dir)?;
    let goal = goal(&demos, object);
    let policies = [
        Policy::load(&policy_path(models, ActionSource::Operator))?,
        Policy::load(&policy_path(models, ActionSource::Constrained))?,
    ];
    let work: Vec<(Condition, u64)> = Condition::ALL
        .iter()
        .flat_map(|c| seeds.iter().map(move |s| (*c, *s)))
        .collect();
    let results = crate::parallel::map(&work, jobs, |&(c, s)| {
        let p = &policies[usize::from(c != Condition::C1)];
        let r = evaluate_run(Actor::Policy(p), c, object, &goal, s);
        progress();
        r
    });
    summarize_all(results, goal, seeds, t0)
}

/// [`evaluate`] with each demonstration's own recorded action in place of a policy (C1:
/// the IK of its x_o, C2 and C3: of its x_g), on its own seed, for the first `n`
/// demonstrations: what the data can do when nothing is learned.
pub fn evaluate_replay(
    demos_dir: &Path,
    object: &ObjectSpec,
    n: usize,
    jobs: usize,
    progress: &(dyn Fn() + Sync),
) -> Result<Evaluation> {
    let t0 = std::time::Instant::now();
    let demos = dataset::read_dir(demos_dir)?;
    let goal = goal(&demos, object);
    let seed_of = |d: &Demo| -> Result<u64> {
        d.name
            .strip_prefix("demo-")
            .and_then(|s| s.parse().ok())
            .with_context(|| format!("{}: not named demo-<seed>", d.name))
    };
    let mut work = Vec::new();
    for c in Condition::ALL {
        for d in demos.iter().take(n) {
            work.push((c, seed_of(d)?, recorded_actions(d, c.action())));
        }
    }
    let results = crate::parallel::map(&work, jobs, |(c, s, a)| {
        let r = evaluate_run(Actor::Replay(a), *c, object, &goal, *s);
        progress();
        r
    });
    let seeds: Vec<u64> = work.iter().take(n).map(|w| w.1).collect();
    summarize_all(results, goal, &seeds, t0)
}

fn summarize_all(
    results: Vec<Result<RunResult>>,
    goal: Goal,
    seeds: &[u64],
    t0: std::time::Instant,
) -> Result<Evaluation> {
    let mut by = [Vec::new(), Vec::new(), Vec::new()];
    for r in results {
        let r = r?;
        let k = Condition::ALL
            .iter()
            .position(|c| *c == r.condition)
            .expect("condition");
        by[k].push(r);
    }
    let [p1, p2, p3] = by.each_ref().map(|r| pooled_steps(r));
    let [_, s2, s3] = by.each_ref().map(|r| successful_slides(r));
    let [c1, c2, c3] = by.map(|r| summarize(r, goal.threshold_deg));
    Ok(Evaluation {
        ci_penetration_c2_c3_mm: stats::bootstrap_diff_ci(&p2, &p3, RESAMPLES, 23),
        ci_penetration_c2_c1_mm: stats::bootstrap_diff_ci(&p2, &p1, RESAMPLES, 21),
        ci_sliding_c2_c3_mm: stats::bootstrap_diff_ci(&s2, &s3, RESAMPLES, 32),
        penetration_steps: [p1, p2, p3],
        c1,
        c2,
        c3,
        goal,
        eval_seeds: seeds.to_vec(),
        training: None,
        wall_s: t0.elapsed().as_secs_f64(),
    })
}

/// Load the JSON `evaluate` wrote.
pub fn load_evaluation(path: &Path) -> Result<Evaluation> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| {
        format!(
            "{}: not an evaluation `lab learn evaluate` wrote",
            path.display()
        )
    })
}

/// A figure that may be NaN (no successful run, an empty set) as a JSON number or `null`,
/// and back; infinities too are `null`.
mod nan_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else {
            s.serialize_none()
        }
    }
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }

    /// The same for a `[low, high]` interval.
    pub mod pair {
        use serde::{Deserialize, Deserializer, Serialize, Serializer};

        pub fn serialize<S: Serializer>(v: &[f64; 2], s: S) -> Result<S::Ok, S::Error> {
            v.map(|x| x.is_finite().then_some(x)).serialize(s)
        }
        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 2], D::Error> {
            Ok(<[Option<f64>; 2]>::deserialize(d)?.map(|x| x.unwrap_or(f64::NAN)))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_still_action_is_one_that_stayed_within_its_band_for_the_window() {
        let mut a = Vec::new();
        for k in 0..400 {
            let t = k as f64 * 0.01;
            let mut v = [0.0; ACTION_LEN];
            // moves until 2 s, then jitters by 1 mrad
            v[0] = if t < 2.0 {
                t
            } else {
                2.0 + 0.001 * (k % 2) as f64
            };
            a.push((t, v));
        }
        assert!(!still(&a[..300], 2.99), "moving until 2 s");
        assert!(still(&a, 3.99), "still since 2 s");
        assert!(!still(&a[..50], 0.49), "too early");
    }

    #[test]
    fn the_end_pose_counts_once_held_and_a_pass_through_does_not() {
        let mut since = None;
        let none: Vec<(f64, [f64; ACTION_LEN])> = Vec::new();
        let at = |since: &mut Option<f64>, t: f64, g: bool| end_of(since, t, false, g, &none);
        assert_eq!(at(&mut since, 5.0, true), None);
        assert_eq!(at(&mut since, 5.3, true), None);
        // it left the pose before END_HOLD_S: the clock starts again
        assert_eq!(at(&mut since, 5.4, false), None);
        assert_eq!(at(&mut since, 5.5, true), None);
        assert_eq!(at(&mut since, 5.9, true), None);
        assert_eq!(at(&mut since, 6.0, true), Some(End::Reached));
        assert_eq!(
            end_of(&mut None, 6.0, true, true, &none),
            Some(End::Dropped)
        );
    }

    #[test]
    fn the_command_holds_until_the_policy_acts_then_follows_it() {
        let hand = HandModel::default_hand();
        let q = vec![hand.finger(FingerId::THUMB).mid_range(); 3];
        let hold = command(&hand, &q, None, None);
        assert_eq!(hold[FingerId::THUMB].q_o, Some(q[0]));
        let mut y = [0f32; ACTION_LEN];
        for k in 0..ACTION_LEN {
            y[k] = q[k / 3][k % 3] as f32;
        }
        y[4] += 0.1; // index MCP
        let c = command(&hand, &q, Some(&y), Some(&hold));
        let qi = c[FingerId::INDEX].q_o.unwrap();
        assert!((qi[1] - q[1][1] - 0.1).abs() < 1e-6);
        let x = hand.finger(FingerId::INDEX).fk(&qi);
        assert!(
            (c[FingerId::INDEX].x_o - x).norm() < 1e-9,
            "x_o is the FK of q_o"
        );
        let again = command(&hand, &q, None, Some(&c));
        assert_eq!(
            again[FingerId::INDEX].q_o,
            Some(qi),
            "no action: the last command"
        );
    }

    #[test]
    fn an_evaluation_reads_back_as_written_nan_included() {
        let run = RunResult {
            condition: Condition::C1,
            seed: 3001,
            success: false,
            end: End::Dropped,
            duration_s: 3.1,
            penetration_mean_mm: 5.5,
            sliding_mm: 4.0,
            final_axis_deg: 50.0,
            min_held_axis_deg: f64::INFINITY,
            penetration_steps: vec![5.0, 6.0],
        };
        let c = summarize(vec![run], 1.8);
        assert!(c.sliding_mean_mm.is_nan(), "no success: no sliding mean");
        let text = serde_json::to_string(&c).unwrap();
        assert!(text.contains(r#""sliding_mean_mm":null"#), "{text}");
        let back: ConditionSummary = serde_json::from_str(&text).unwrap();
        assert!(back.sliding_mean_mm.is_nan());
        assert!(back.runs_detail[0].min_held_axis_deg.is_nan());
        assert_eq!(back.penetration_mean_mm, 5.5);
        assert_eq!((back.successes, back.successes_without_hold), (0, 0));
    }

    #[test]
    fn sliding_is_the_midpoints_travel_along_the_object_axis() {
        let mut a = TickRecord::empty(3);
        a.time_ns = 1_600_000_000;
        // the object's axis (its z) along palm y: a 90 deg turn about x
        let h = std::f64::consts::FRAC_PI_4;
        a.object_quat_xyzw = [-h.sin(), 0.0, 0.0, h.cos()];
        a.x_r.as_mut_slice()[0] = [-25.0, 0.0, -50.0];
        a.x_r.as_mut_slice()[2] = [25.0, 0.0, -50.0];
        let mut b = a;
        b.time_ns = 5_000_000_000;
        b.x_r.as_mut_slice()[0] = [-25.0, 12.0, -50.0];
        b.x_r.as_mut_slice()[2] = [25.0, 14.0, -48.0];
        let s = sliding_mm(&[a, b], &Vec3::z());
        assert!((s - 13.0).abs() < 1e-9, "{s}");
    }
}
