//! The experiments of section III-B: both methods on the same operator trajectory, in
//! lockstep simulation through the station's own pipeline, with the paper's metrics.

use crate::operator::{Intent, RELEASE_S, ScriptedOperator, Task};
use dexlink_common::wire::ControlMode;
use dexlink_common::{FingerId, FingerMap, HandModel, Vec3};
use dexlink_robot_station::control::{ControlConfig, IopTranslation};
use dexlink_robot_station::lockstep::OperatorSample;
use dexlink_robot_station::scene::Scene;
use dexlink_robot_station::sim::{ContactBody, ObjectSpec, SimConfig};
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
    pub x_g: [[f64; 3]; 3],
    pub x_cmd: [[f64; 3]; 3],
    pub f_act: [[f64; 3]; 3],
    pub f_cmd: [[f64; 3]; 3],
    /// Contact normal toward the object (the last known one out of contact; zero before
    /// the first), palm frame.
    pub normal: [[f64; 3]; 3],
    pub object: [f64; 3],
    /// Object orientation (motion capture), rows of the rotation matrix, palm frame.
    pub object_rotation: [[f64; 3]; 3],
    /// Total force on the object from bodies without a force sensor (palm, finger links
    /// other than the fingertip, the object description's supports), N.
    pub unsensed_n: f64,
    /// The palm's part of that force, N.
    pub palm_n: f64,
    /// Ground truth of each fingertip's contact (the simulator's; the controller never
    /// sees it), for the failure analysis: in contact, point (palm frame, mm), normal from
    /// the fingertip toward the object, force of the object on the fingertip (N).
    pub truth: [TrueTip; 3],
}

#[cfg(test)]
impl Sample {
    /// A test sample: every finger grasping, everything else zero, the object at `centre`
    /// turned by `r`.
    pub(crate) fn still(t: f64, centre: [f64; 3], r: &nalgebra::Rotation3<f64>) -> Sample {
        let m = r.matrix();
        Sample {
            t,
            p_xo: [0.0; 3],
            p_xg: [0.0; 3],
            grasping: [true; 3],
            x_o: [[0.0; 3]; 3],
            x_r: [[0.0; 3]; 3],
            x_g: [[0.0; 3]; 3],
            x_cmd: [[0.0; 3]; 3],
            f_act: [[0.0; 3]; 3],
            f_cmd: [[0.0; 3]; 3],
            normal: [[0.0; 3]; 3],
            object: centre,
            object_rotation: [0, 1, 2].map(|i| [m[(i, 0)], m[(i, 1)], m[(i, 2)]]),
            unsensed_n: 0.0,
            palm_n: 0.0,
            truth: [TrueTip::default(); 3],
        }
    }
}

/// One fingertip's true contact (see [`Sample::truth`]).
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct TrueTip {
    pub in_contact: bool,
    pub point: [f64; 3],
    pub normal: [f64; 3],
    pub force: [f64; 3],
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
    /// Sliding: how far the thumb-middle midpoint moved along the object's own axis (from
    /// motion capture), mm: the slide on the object, as the paper's section III-C measures
    /// it. The fingertip metric above cannot tell a pinch that slides on the object from
    /// one that drags the object along while the index slides on it. 0 for other phases;
    /// NaN (null in JSON) when the object was dropped.
    pub object_slide_mm: f64,
    /// How far the object's centre moved over the phase (motion capture), mm: from the
    /// phase's first sample to the mean of its steady state. Gaiting and sliding should
    /// leave the object where it is; a large value is the grasp shoving or dragging it.
    pub object_moved_mm: f64,
    /// How far the object's own axis turned over the phase, deg (same samples). In-grasp
    /// and pivoting turn it on purpose; gaiting and sliding should not.
    pub object_axis_turn_deg: f64,
    /// Sliding: the index's normal force over the pinch's (thumb + middle), mean over the
    /// slide's motion while all three touch the object. With one friction coefficient at
    /// every contact, the index can hold the grip against the kinetic friction of the
    /// sliding pinch (μ N_th + μ N_mi) only with μ N_in at least that: a ratio of 1 or more
    /// (less with the object's weight or a push pointing against the drag; the grip's inertia
    /// is negligible). Below 1 the pinch drags the grip along instead of sliding on it. That
    /// bound is for an index on the grip's side; an index on an end face (the `[operator]`
    /// table's `end-face`) holds with its normal force itself, from a ratio of μ. NaN
    /// (null in JSON) for other phases and when the three never touched together.
    pub slide_hold_ratio: f64,
    /// Share of the phase's motion (its start to the end of the operator's motion) in which
    /// the index touches the object: its sensed normal force at least [`INDEX_TOUCH_N`].
    /// In the slide this is what the hold ratio above cannot show: that ratio counts only
    /// the samples where all three touch, so an index that is off the grip for most of the
    /// slide (nothing holds the grip but the sliding pinch) still gets a ratio from the rest.
    /// 0 for a phase with no motion samples.
    pub index_contact_share: f64,
    /// The robot's share of the command over the steady state, `robot / command` (NaN for
    /// gaiting, which has no command).
    pub reached_share: f64,
    /// A motion phase is reached at [`REACHED_SHARE`] of its command (gaiting: the index
    /// grasping through the steady state), two fingers or more grasping throughout.
    pub reached: bool,
}

/// A phase is reached when the robot does this share of its command.
pub const REACHED_SHARE: f64 = 0.8;

/// The index touches the object when its sensed normal force is at least this, N: the
/// controller's default contact threshold (`contact_on_n`).
pub const INDEX_TOUCH_N: f64 = 0.3;

/// One trial.
#[derive(Clone, Debug, Serialize)]
pub struct TrialResult {
    pub seed: u64,
    pub method: Method,
    pub phases: Vec<PhaseMetrics>,
    pub dropped: bool,
    pub success: bool,
    /// Angle of the object's axis to the vertical (the gravity line) at the trial's end,
    /// deg: section III-C ends a run when it is 30 or less.
    pub final_axis_to_vertical_deg: f64,
    /// Share of the samples after the fixture lets go in which the palm presses on the
    /// object with [`INDEX_TOUCH_N`] or more: how much of the run the palm helps hold it.
    pub palm_contact_share: f64,
    /// When the palm first presses so after the fixture lets go, s (null: never).
    pub palm_first_contact_s: Option<f64>,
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

/// The operator's glove stream of one trial: one frame per 10 ms from t = 0, each the
/// operator's fingertips and joint angles for thumb, index, middle (and the rest, if the
/// hand has more fingers).
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory {
    pub frames: Vec<FingerMap<OperatorSample>>,
}

/// Glove frame period, s.
pub const FRAME_S: f64 = 0.01;

impl Trajectory {
    /// The frame at time t (the last one past the end).
    fn frame(&self, k: usize) -> &FingerMap<OperatorSample> {
        &self.frames[k.min(self.frames.len() - 1)]
    }

    /// A recorded glove stream (the operator station's CSV, fingertips or joint angles;
    /// see `dexlink_operator_station::source`), resampled at 100 Hz by linear
    /// interpolation from t = 0. `hand` is both the operator hand model (for a joint-angle
    /// CSV) and the robot's: the operator's joint angles for the baseline are the IK of the
    /// fingertips on it (warm-started frame to frame, as a glove retargeter would); a finger
    /// the glove lost holds its last position.
    pub fn from_csv(text: &str, hand: &HandModel) -> anyhow::Result<Trajectory> {
        Trajectory::from_recording(text.as_bytes(), hand)
    }

    /// [`Trajectory::from_csv`] for either kind of recording: the CSV, or a robot station's
    /// MCAP (the operator command it played out, see
    /// `dexlink_operator_station::source::CsvReplay::from_mcap`).
    pub fn from_recording(bytes: &[u8], hand: &HandModel) -> anyhow::Result<Trajectory> {
        use dexlink_operator_station::source::{CsvReplay, GloveSource};
        let mut src = CsvReplay::load(bytes, hand)?;
        let mut raw = Vec::new();
        while let Some(f) = src.next_frame() {
            raw.push(f);
        }
        let n = hand.n_fingers().min(3);
        let times: Vec<f64> = raw.iter().map(|f| f.t_s).collect();
        // the last position seen of each finger (the recording holds thumb, index, middle)
        let mut last: Vec<Option<Vec3>> = vec![None; hand.n_fingers()];
        let mut q_prev: Vec<[f64; 3]> = (0..hand.n_fingers())
            .map(|i| hand.finger(FingerId::new(i).expect("finger")).mid_range())
            .collect();
        let mut frames = Vec::new();
        for g in dexlink_common::resample::uniform(&times, 0.0, FRAME_S) {
            let (a, b, w) = (&raw[g.a], &raw[g.b], g.w);
            let mut out = FingerMap::splat(
                hand.n_fingers(),
                OperatorSample {
                    x_o: Vec3::zeros(),
                    valid: false,
                    q_o: None,
                },
            );
            for i in 0..hand.n_fingers() {
                let f = FingerId::new(i).expect("finger");
                let model = hand.finger(f);
                if i < n && a.valid[i] {
                    last[i] = Some(if b.valid[i] {
                        a.pos[i] + (b.pos[i] - a.pos[i]) * w
                    } else {
                        a.pos[i]
                    });
                }
                out[f] = match last[i] {
                    Some(x) => {
                        let r =
                            dexlink_common::ik::solve(model, &x, &q_prev[i], &Default::default());
                        q_prev[i] = r.q;
                        OperatorSample {
                            x_o: x,
                            valid: true,
                            q_o: Some(r.q),
                        }
                    }
                    // a finger never seen: rest where the hand starts
                    None => OperatorSample {
                        x_o: model.fk(&q_prev[i]),
                        valid: true,
                        q_o: Some(q_prev[i]),
                    },
                };
            }
            frames.push(out);
        }
        if frames.is_empty() {
            anyhow::bail!("the recording has no frames");
        }
        Ok(Trajectory { frames })
    }

    /// The fingertip stream as the operator station's CSV (thumb, index, middle).
    pub fn to_csv(&self, comment: &str) -> String {
        use dexlink_common::MAX_FINGERS;
        use dexlink_operator_station::source::{GloveFrame, to_csv};
        let frames: Vec<GloveFrame> = self
            .frames
            .iter()
            .enumerate()
            .map(|(k, s)| {
                let mut f = GloveFrame {
                    t_s: k as f64 * FRAME_S,
                    n: 3,
                    pos: [Vec3::zeros(); MAX_FINGERS],
                    valid: [false; MAX_FINGERS],
                };
                for i in 0..s.len().min(3) {
                    f.pos[i] = s.as_slice()[i].x_o;
                    f.valid[i] = s.as_slice()[i].valid;
                }
                f
            })
            .collect();
        to_csv(&frames, comment)
    }
}

/// Record the scripted operator's trajectory for `task` on `object` (seed `seed`), as the
/// paper recorded its operators: live, with the proposed method, the operator watching the
/// object. Both methods then replay the same trajectory ([`replay_trial`]).
pub fn record_trajectory(
    task: Task,
    object: &ObjectSpec,
    seed: u64,
    base: &ControlConfig,
) -> anyhow::Result<Trajectory> {
    let hand = dexlink_common::HandModel::default_hand();
    let mut op = ScriptedOperator::new(task, seed, Vec3::from(object.start_position_mm), hand)
        .with_layout(object.operator);
    let mut frames = Vec::new();
    let start_rotation = object.start_rotation();
    let duration_s = op.duration();
    drive(
        object,
        sim_config(seed, base),
        control_for(Method::Proposed, base),
        Drive {
            frame: &mut |k, scene: &Scene| {
                let f = watched_frame(&mut op, &start_rotation, k, scene);
                frames.push(f);
                f
            },
            tick: &mut |_, _| true,
            duration_s,
        },
    )?;
    Ok(Trajectory { frames })
}

/// The scripted operator's glove frame for time `k` · [`FRAME_S`], the operator watching
/// the object in `scene` (its rotation since `start_rotation`, the object's start pose):
/// how the experiments record their trajectories and the learning its demonstrations.
pub fn watched_frame(
    op: &mut ScriptedOperator,
    start_rotation: &nalgebra::Matrix3<f64>,
    k: usize,
    scene: &Scene,
) -> FingerMap<OperatorSample> {
    let reading = scene.sim().reading();
    op.observe(
        reading.object_position_mm,
        reading.object_rotation * start_rotation.transpose(),
        FRAME_S,
    );
    op.sample(k as f64 * FRAME_S)
}

/// [`run_trial`] with the given controller settings (`mode` is set from `method`): records
/// the operator's trajectory ([`record_trajectory`]) and replays it with `method`.
pub fn run_trial_with(
    task: Task,
    object: &ObjectSpec,
    seed: u64,
    method: Method,
    base: &ControlConfig,
) -> anyhow::Result<TrialResult> {
    let traj = record_trajectory(task, object, seed, base)?;
    replay_trial(task, object, seed, method, base, &traj)
}

/// Run `method` on a recorded operator trajectory. `task` and `seed` give the phases the
/// metrics are taken over (the scripted operator's timing for that task and seed).
pub fn replay_trial(
    task: Task,
    object: &ObjectSpec,
    seed: u64,
    method: Method,
    base: &ControlConfig,
    traj: &Trajectory,
) -> anyhow::Result<TrialResult> {
    if traj.frames.is_empty() {
        anyhow::bail!("the operator trajectory has no frames");
    }
    let hand = dexlink_common::HandModel::default_hand();
    let centre = Vec3::from(object.start_position_mm);
    let op = ScriptedOperator::new(task, seed, centre, hand).with_layout(object.operator);
    let samples = drive(
        object,
        sim_config(seed, base),
        control_for(method, base),
        Drive {
            frame: &mut |k, _: &Scene| *traj.frame(k),
            tick: &mut |_, _| true,
            duration_s: op.duration(),
        },
    )?;
    Ok(evaluate(
        &op,
        seed,
        method,
        samples,
        centre,
        Vec3::from(object.axis),
        Vec3::from(base.gravity_mps2),
    ))
}

/// The lab's judgement of a run of the scripted operator `op` (its phases, the object kept)
/// with the proposed method: what [`replay_trial`] reports.
pub fn judge(
    op: &ScriptedOperator,
    seed: u64,
    samples: Vec<Sample>,
    centre: Vec3,
    axis: Vec3,
) -> TrialResult {
    let gravity = Vec3::from(ControlConfig::default().gravity_mps2);
    evaluate(op, seed, Method::Proposed, samples, centre, axis, gravity)
}

/// The simulator of a run: the controller's gravity (the hand's mounting, which the station
/// is told) is the world's.
fn sim_config(seed: u64, control: &ControlConfig) -> SimConfig {
    SimConfig {
        seed,
        gravity_mps2: control.gravity_mps2,
        ..SimConfig::default()
    }
}

/// `base` with the mode of `method`.
fn control_for(method: Method, base: &ControlConfig) -> ControlConfig {
    ControlConfig {
        mode: match method {
            Method::Proposed => ControlMode::Proposed,
            Method::Baseline => ControlMode::Baseline,
        },
        ..base.clone()
    }
}

/// How a run is driven.
pub struct Drive<'a> {
    /// The glove frame for time `k` · [`FRAME_S`], asked for one frame period ahead (at
    /// `(k − 1)` · [`FRAME_S`], the scene as it is then): the robot interpolates linearly
    /// from the frame before it, as its jitter buffer does.
    pub frame: &'a mut dyn FnMut(usize, &Scene) -> FingerMap<OperatorSample>,
    /// After each tick, with the operator command the controller was given; `false` ends
    /// the run.
    pub tick: &'a mut dyn FnMut(&Scene, &FingerMap<OperatorSample>) -> bool,
    /// The run ends here at the latest, s.
    pub duration_s: f64,
}

impl std::fmt::Debug for Drive<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Drive")
            .field("duration_s", &self.duration_s)
            .finish_non_exhaustive()
    }
}

/// Run the pipeline with `control` on the default hand around `object` (thumb, index and
/// middle; the fixture lets go at [`RELEASE_S`]), in lockstep: the experiments, the
/// learning's collection and its evaluation all run this way.
pub fn drive(
    object: &ObjectSpec,
    sim: SimConfig,
    control: ControlConfig,
    d: Drive<'_>,
) -> anyhow::Result<Vec<Sample>> {
    let fingers = [FingerId::THUMB, FingerId::INDEX, FingerId::MIDDLE];
    let radius = object.operator.pinch_radius_mm;
    let mut scene = Scene::new(object, radius, &fingers, sim, control)?;
    let Drive {
        frame,
        tick,
        duration_s: duration,
    } = d;
    let n = scene.lock.controller.n_fingers();
    // the glove runs at 100 Hz; between frames the robot interpolates linearly, as its
    // jitter buffer does
    let mut k = 0usize;
    let mut prev = frame(0, &scene);
    let mut next = frame(1, &scene);
    let mut samples = Vec::new();
    let mut released = false;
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
        while t >= (k + 1) as f64 * FRAME_S - 1e-12 {
            k += 1;
            prev = next;
            next = frame(k + 1, &scene);
        }
        let a = ((t - k as f64 * FRAME_S) / FRAME_S).clamp(0.0, 1.0);
        for i in 0..n {
            let (p, q) = (prev.as_slice()[i], next.as_slice()[i]);
            let q_o = match (p.q_o, q.q_o) {
                (Some(a0), Some(b0)) => Some([0, 1, 2].map(|k| a0[k] + a * (b0[k] - a0[k]))),
                _ => None,
            };
            ops.as_mut_slice()[i] = OperatorSample {
                x_o: p.x_o + (q.x_o - p.x_o) * a,
                valid: p.valid && q.valid,
                q_o,
            };
        }
        let out = *scene.lock.step(&ops)?;
        let reading = scene.sim().reading();
        let unsensed = scene.sim().unsensed_contacts();
        let obj = reading.object_position_mm;
        let rot = reading.object_rotation;
        let f = out.fingers.as_slice();
        samples.push(Sample {
            t,
            p_xo: [0, 1, 2].map(|i| f[i].p_xo),
            p_xg: [0, 1, 2].map(|i| f[i].p_xg),
            grasping: [0, 1, 2].map(|i| f[i].grasping),
            x_o: [0, 1, 2].map(|i| arr(&f[i].x_o)),
            x_r: [0, 1, 2].map(|i| arr(&f[i].x_r)),
            x_g: [0, 1, 2].map(|i| arr(&f[i].x_g)),
            x_cmd: [0, 1, 2].map(|i| arr(&f[i].x_cmd)),
            f_act: [0, 1, 2].map(|i| arr(&f[i].f_act)),
            f_cmd: [0, 1, 2].map(|i| arr(&f[i].f_cmd)),
            normal: [0, 1, 2].map(|i| arr(&f[i].normal)),
            object: arr(&obj),
            object_rotation: [0, 1, 2].map(|i| [rot[(i, 0)], rot[(i, 1)], rot[(i, 2)]]),
            unsensed_n: unsensed.iter().map(|c| c.force_n.norm()).sum(),
            palm_n: unsensed
                .iter()
                .filter(|c| c.body == ContactBody::Palm)
                .map(|c| c.force_n.norm())
                .sum(),
            truth: [0, 1, 2].map(|i| {
                let t = reading.fingers.as_slice()[i].truth;
                TrueTip {
                    in_contact: t.in_contact,
                    point: arr(&t.point_mm),
                    normal: arr(&t.normal),
                    force: arr(&t.force_n),
                }
            }),
        });
        if !tick(&scene, &ops) {
            break;
        }
    }
    Ok(samples)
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

/// Mean of the finite values; NaN when there are none.
fn finite_mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v
        .filter(|x| x.is_finite())
        .fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 { f64::NAN } else { s / n as f64 }
}

/// The index's normal force over the pinch's, mean over the samples where all three
/// fingers press on the object (see [`PhaseMetrics::slide_hold_ratio`]); NaN when none do.
fn hold_ratio(samples: &[&&Sample]) -> f64 {
    finite_mean(samples.iter().map(|s| {
        let n = |i: usize| Vec3::from(s.f_act[i]).dot(&Vec3::from(s.normal[i]));
        let (th, ix, mi) = (n(0), n(1), n(2));
        if th > 0.0 && ix > 0.0 && mi > 0.0 {
            ix / (th + mi)
        } else {
            f64::NAN
        }
    }))
}

/// Share of `samples` in which the index presses on the object with at least
/// [`INDEX_TOUCH_N`] along its contact normal (see [`PhaseMetrics::index_contact_share`]);
/// 0 when there are no samples.
fn index_contact_share(samples: &[&&Sample]) -> f64 {
    if samples.is_empty() {
        return 0.0;
    }
    let touching = samples
        .iter()
        .filter(|s| Vec3::from(s.f_act[1]).dot(&Vec3::from(s.normal[1])) >= INDEX_TOUCH_N)
        .count();
    touching as f64 / samples.len() as f64
}

/// The object's motion over a phase (motion capture): how far its centre moved, mm, and how
/// far its own axis `axis` (object frame, unit) turned, deg, from the phase's `first` sample
/// to the mean of its `steady` samples.
fn object_motion(first: &Sample, steady: &[&&Sample], axis: &Vec3) -> (f64, f64) {
    if steady.is_empty() {
        return (0.0, 0.0);
    }
    let world_axis = |s: &Sample| nalgebra::Matrix3::from_fn(|i, j| s.object_rotation[i][j]) * axis;
    let centre = steady
        .iter()
        .fold(Vec3::zeros(), |a, s| a + Vec3::from(s.object))
        / steady.len() as f64;
    let moved = (centre - Vec3::from(first.object)).norm();
    let end = steady
        .iter()
        .fold(Vec3::zeros(), |a, s| a + world_axis(s))
        .try_normalize(1e-12)
        .unwrap_or_else(|| world_axis(steady[steady.len() - 1]));
    let start = world_axis(first);
    let turn = start.cross(&end).norm().atan2(start.dot(&end)).to_degrees();
    (moved, turn)
}

/// The object has left the hand (dropped): its centre more than 40 mm from where it
/// started, or more than 20 mm down along gravity (`down`, a unit vector).
pub fn left_the_hand(object: Vec3, centre: Vec3, down: Vec3) -> bool {
    (object - centre).norm() > 40.0 || (object - centre).dot(&down) > 20.0
}

#[allow(clippy::too_many_lines)] // the lab's per-trial verdicts in one reading; to split
fn evaluate(
    op: &ScriptedOperator,
    seed: u64,
    method: Method,
    samples: Vec<Sample>,
    centre: Vec3,
    axis: Vec3,
    gravity: Vec3,
) -> TrialResult {
    let down = gravity.try_normalize(1e-9).unwrap_or(-Vec3::z());
    let axis_obj = axis.try_normalize(1e-9).unwrap_or(Vec3::z());
    // the robot's thumb-middle midpoint along the object's own axis (motion capture), mm
    let along_object = |s: &Sample| -> f64 {
        let r = nalgebra::Matrix3::from_fn(|i, j| s.object_rotation[i][j]);
        let mid = (Vec3::from(s.x_r[0]) + Vec3::from(s.x_r[2])) * 0.5;
        (r.transpose() * (mid - Vec3::from(s.object))).dot(&axis_obj)
    };
    let mut phases = Vec::new();
    let mut dropped = false;
    for s in &samples {
        if left_the_hand(Vec3::from(s.object), centre, down) {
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
        let object_slide = if ph.task == Task::Sliding && dropped {
            f64::NAN // an object that left the hand has no slide on it
        } else if ph.task == Task::Sliding {
            (mean(steady.iter().map(|s| along_object(s))) - along_object(first)).abs()
        } else {
            0.0
        };
        let rob = mean(steady.iter().map(|s| metric(&s.x_r) - base_r));
        let (object_moved, object_axis_turn) = object_motion(first, &steady, &axis_obj);
        let motion: Vec<&&Sample> = in_phase.iter().filter(|s| s.t <= ph.motion_end).collect();
        let slide_hold_ratio = if ph.task == Task::Sliding {
            hold_ratio(&motion)
        } else {
            f64::NAN
        };
        let index_contact_share = index_contact_share(&motion);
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
        let reached_share = if ph.task == Task::Gaiting || cmd.abs() <= 1e-6 {
            f64::NAN
        } else {
            rob / cmd
        };
        let reached = match ph.task {
            Task::Gaiting => steady.iter().all(|s| s.grasping[1]),
            _ => reached_share >= REACHED_SHARE,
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
            object_slide_mm: object_slide,
            object_moved_mm: object_moved,
            object_axis_turn_deg: object_axis_turn,
            slide_hold_ratio,
            index_contact_share,
            reached_share,
            reached,
        });
    }
    let success = !dropped && phases.iter().all(|p| p.reached);
    // the object's axis at the end against the vertical (section III-C's end condition)
    let final_axis_to_vertical_deg = samples.last().map_or(f64::NAN, |s| {
        let r = nalgebra::Matrix3::from_fn(|i, j| s.object_rotation[i][j]);
        (r * axis_obj)
            .dot(&down)
            .abs()
            .clamp(0.0, 1.0)
            .acos()
            .to_degrees()
    });
    let free: Vec<&Sample> = samples.iter().filter(|s| s.t >= RELEASE_S).collect();
    let palm_contact_share = if free.is_empty() {
        0.0
    } else {
        free.iter().filter(|s| s.palm_n >= INDEX_TOUCH_N).count() as f64 / free.len() as f64
    };
    let palm_first_contact_s = free.iter().find(|s| s.palm_n >= INDEX_TOUCH_N).map(|s| s.t);
    TrialResult {
        seed,
        method,
        phases,
        dropped,
        success,
        final_axis_to_vertical_deg,
        palm_contact_share,
        palm_first_contact_s,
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
    /// Mean of [`PhaseMetrics::object_slide_mm`] over the trials that kept the object
    /// (NaN, null in JSON, when none did).
    pub object_slide_mm: f64,
    /// Means of [`PhaseMetrics::object_moved_mm`] and [`PhaseMetrics::object_axis_turn_deg`].
    pub object_moved_mm: f64,
    pub object_axis_turn_deg: f64,
    /// Mean of [`PhaseMetrics::slide_hold_ratio`] over the trials where it is defined (NaN,
    /// null in JSON, when none).
    pub slide_hold_ratio: f64,
    /// Mean of [`PhaseMetrics::index_contact_share`] over the trials.
    pub index_contact_share: f64,
    /// Mean of [`PhaseMetrics::reached_share`] (NaN, null in JSON, for gaiting).
    pub reached_share: f64,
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
            object_slide_mm: finite_mean(ps.iter().map(|p| p.object_slide_mm)),
            object_moved_mm: mean(ps.iter().map(|p| p.object_moved_mm)),
            object_axis_turn_deg: mean(ps.iter().map(|p| p.object_axis_turn_deg)),
            slide_hold_ratio: finite_mean(ps.iter().map(|p| p.slide_hold_ratio)),
            index_contact_share: mean(ps.iter().map(|p| p.index_contact_share)),
            reached_share: finite_mean(ps.iter().map(|p| p.reached_share)),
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

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t: f64, centre: [f64; 3], r: &nalgebra::Rotation3<f64>) -> Sample {
        Sample::still(t, centre, r)
    }

    #[test]
    fn an_object_is_dropped_when_it_falls_along_gravity_or_leaves_the_hand() {
        let c = Vec3::new(10.0, 0.0, -55.0);
        let (down, up) = (-Vec3::z(), Vec3::z());
        // palm down: 25 mm down is a drop, 25 mm up (toward the palm) is not
        assert!(left_the_hand(c - Vec3::z() * 25.0, c, down));
        assert!(!left_the_hand(c + Vec3::z() * 25.0, c, down));
        // palm up, gravity along +z: the other way round
        assert!(left_the_hand(c + Vec3::z() * 25.0, c, up));
        assert!(!left_the_hand(c - Vec3::z() * 25.0, c, up));
        // 41 mm sideways is out of the hand either way
        assert!(left_the_hand(c + Vec3::x() * 41.0, c, down));
        assert!(!left_the_hand(c + Vec3::x() * 39.0, c, up));
    }

    #[test]
    fn object_motion_is_the_centres_travel_and_the_axis_turn() {
        use nalgebra::Rotation3;
        // the object's axis (its z) starts along palm y, as the grips lie in the hand
        let start = Rotation3::from_axis_angle(&Vec3::x_axis(), -std::f64::consts::FRAC_PI_2);
        let first = sample(0.0, [10.0, 0.0, -55.0], &start);
        // it ends 3 mm over and 4 mm up (5 mm), its axis turned 30 deg about palm z; a turn
        // about its own axis (a roll) does not count
        let yaw = Rotation3::from_axis_angle(&Vec3::z_axis(), 30f64.to_radians());
        let roll = Rotation3::from_axis_angle(&Vec3::z_axis(), 1.0);
        let end = yaw * start * roll;
        let steady = [
            sample(1.0, [13.0, 0.0, -51.0], &end),
            sample(1.1, [13.0, 0.0, -51.0], &end),
        ];
        let refs: Vec<&Sample> = steady.iter().collect();
        let refs: Vec<&&Sample> = refs.iter().collect();
        let (moved, turned) = object_motion(&first, &refs, &Vec3::z());
        assert!((moved - 5.0).abs() < 1e-9, "moved {moved}");
        assert!((turned - 30.0).abs() < 1e-9, "turned {turned}");
        // nothing moves: zero
        let still = [sample(1.0, [10.0, 0.0, -55.0], &(start * roll))];
        let refs: Vec<&Sample> = still.iter().collect();
        let refs: Vec<&&Sample> = refs.iter().collect();
        let (moved, turned) = object_motion(&first, &refs, &Vec3::z());
        assert!(
            moved.abs() < 1e-12 && turned.abs() < 1e-6,
            "{moved} {turned}"
        );
    }

    #[test]
    fn the_hold_ratio_is_the_index_normal_force_over_the_pinchs() {
        let id = nalgebra::Rotation3::identity();
        // a pinch across x (thumb pushing +x, middle -x) and the index pressing down
        let pressing = |f_th: f64, f_in: f64, f_mi: f64| {
            let mut s = sample(0.0, [0.0; 3], &id);
            s.normal = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]];
            // each with a tangential (friction) part along the axis, which must not count
            s.f_act = [[f_th, -0.8, 0.0], [0.0, 0.5, -f_in], [-f_mi, -0.8, 0.0]];
            s
        };
        let a = pressing(3.0, 1.5, 3.0); // 1.5 / 6 = 0.25
        let b = pressing(4.0, 4.0, 4.0); // 4 / 8 = 0.5
        // the index off the object (pulling, or no force): not a sample of the slide
        let off = pressing(3.0, 0.0, 3.0);
        let lifted = pressing(3.0, -1.0, 3.0);
        let all = [&a, &b, &off, &lifted];
        let refs: Vec<&&Sample> = all.iter().collect();
        let r = hold_ratio(&refs);
        assert!((r - 0.375).abs() < 1e-12, "ratio {r}");
        // an index that carries the whole drag: 1
        let full = pressing(2.0, 5.0, 3.0);
        let one = [&full];
        let refs: Vec<&&Sample> = one.iter().collect();
        assert!((hold_ratio(&refs) - 1.0).abs() < 1e-12);
        // none of the three together: undefined, not zero
        let none = [&off, &lifted];
        let refs: Vec<&&Sample> = none.iter().collect();
        assert!(hold_ratio(&refs).is_nan());
    }

    #[test]
    fn the_index_contact_share_counts_the_samples_the_index_presses_in() {
        let id = nalgebra::Rotation3::identity();
        let index = |normal: [f64; 3], f: [f64; 3]| {
            let mut s = sample(0.0, [0.0; 3], &id);
            s.normal[1] = normal;
            s.f_act[1] = f;
            // thumb and middle press hard throughout: they must not count
            s.normal[0] = [1.0, 0.0, 0.0];
            s.f_act[0] = [5.0, 0.0, 0.0];
            s
        };
        let down = [0.0, 0.0, -1.0];
        let pressing = index(down, [0.0, 0.9, -1.2]); // 1.2 N along the normal
        let at_threshold = index(down, [0.0, 0.0, -INDEX_TOUCH_N]);
        let light = index(down, [0.0, 2.0, -0.1]); // a large tangential part, 0.1 N normal
        let pulling = index(down, [0.0, 0.0, 1.0]);
        let never = index([0.0; 3], [0.0; 3]); // no normal yet: never touched
        let all = [&pressing, &at_threshold, &light, &pulling, &never];
        let refs: Vec<&&Sample> = all.iter().collect();
        let share = index_contact_share(&refs);
        assert!((share - 0.4).abs() < 1e-12, "share {share}");
        assert_eq!(index_contact_share(&[]), 0.0);
        // the threshold is the controller's default contact threshold
        let cfg = dexlink_robot_station::control::ControlConfig::default();
        assert_eq!(INDEX_TOUCH_N, cfg.contact_on_n);
    }
}
