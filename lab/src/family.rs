//! Objects nobody tuned for (issue 22): a family of cylinders, capsules and boxes drawn from a
//! seed (24-36 mm across, boxes at several rolls about their axis so that edges face the
//! fingers, 30-100 g, friction 0.5-1.0), each run through the sequence of Fig. 5 with the
//! lab's pipeline ([`crate::experiment`]); per shape, the success rate, and for every
//! failure the phase it failed in and the figures that say why: an edge under a fingertip,
//! the contact normal's estimate against the true one, a finger at its friction limit.
//! `lab family` prints the tables and writes the JSON and, on request, the objects' TOML.

use crate::experiment::{
    Method, Sample, TrialResult, left_the_hand, record_trajectory, replay_trial,
};
use crate::operator::{RELEASE_S, ScriptedOperator, Task};
use dexlink_common::layout::OperatorLayout;
use dexlink_common::rng::Rng;
use dexlink_common::{HandModel, Mat3, Vec3};
use dexlink_robot_station::control::ControlConfig;
use dexlink_robot_station::sim::ObjectSpec;
use dexlink_robot_station::sim::object::{Part, Shape};
use nalgebra::Rotation3;
use serde::Serialize;

/// The shapes of the family; a box's roll turns its square cross-section about its axis
/// (0: faces toward the pinch, 45: an edge toward the pinch).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(tag = "shape", rename_all = "snake_case")]
pub enum Kind {
    Cylinder,
    Capsule,
    Box { roll_deg: f64 },
}

/// The family's kinds, in the table's order.
pub const KINDS: [Kind; 5] = [
    Kind::Cylinder,
    Kind::Capsule,
    Kind::Box { roll_deg: 0.0 },
    Kind::Box { roll_deg: 22.5 },
    Kind::Box { roll_deg: 45.0 },
];

/// Every member's length along its axis, mm: the bundled grips' (the issue draws width,
/// mass and friction; the length sets the weight's lever about the pinch and is kept).
pub const LENGTH_MM: f64 = 100.0;

/// A fingertip contact within this of a box edge (in the cross-section) is on the edge, mm.
pub const EDGE_MM: f64 = 2.0;
/// A failure is put down to the normal estimate when the controller's normal is this far
/// from the true one on average over the failing window, deg.
pub const NORMAL_ERROR_DEG: f64 = 20.0;
/// A finger is at its friction limit when its true tangential force is this share of
/// μ times its normal force or more.
pub const AT_LIMIT: f64 = 0.95;
/// An edge, a slipping finger: the cause when it holds in this share of the window.
pub const CAUSE_SHARE: f64 = 0.2;

impl Kind {
    pub fn name(self) -> String {
        match self {
            Kind::Cylinder => "cylinder".into(),
            Kind::Capsule => "capsule".into(),
            Kind::Box { roll_deg } => format!("box, roll {roll_deg} deg"),
        }
    }

    /// Distance from the axis to the surface along the cross-section direction `theta`
    /// (rad, from the pinch direction +x toward the back of the hand +z), for a member
    /// `across_mm` wide.
    pub fn radius_along(self, across_mm: f64, theta: f64) -> f64 {
        let h = across_mm / 2.0;
        match self {
            Kind::Cylinder | Kind::Capsule => h,
            Kind::Box { roll_deg } => {
                let a = theta - roll_deg.to_radians();
                h / a.cos().abs().max(a.sin().abs())
            }
        }
    }
}

/// One generated object.
#[derive(Clone, Debug, Serialize)]
pub struct Member {
    pub kind: Kind,
    pub name: String,
    pub across_mm: f64,
    pub mass_kg: f64,
    pub friction: f64,
    #[serde(skip)]
    pub spec: ObjectSpec,
}

/// Member `k` of `kind` in the family of `seed`: width, mass and friction drawn uniformly
/// from the ranges; held like the bundled grips (axis along palm y at the bundled
/// pinch point), the operator closing on its surface (`[operator]` radii from its shape).
pub fn member(kind: Kind, k: usize, seed: u64) -> Member {
    let kind_index = KINDS.iter().position(|x| *x == kind).unwrap_or(KINDS.len()) as u64;
    let mut rng = Rng::new(
        seed.wrapping_mul(1000)
            .wrapping_add(kind_index * 100 + k as u64),
    );
    let mut u = |lo: f64, hi: f64| lo + (hi - lo) * rng.uniform();
    let across_mm = u(24.0, 36.0);
    let mass_kg = u(0.030, 0.100);
    let friction = u(0.5, 1.0);
    let r = across_mm / 2.0;
    let part = match kind {
        Kind::Cylinder => Part {
            shape: Shape::Cylinder,
            radius_mm: r,
            length_mm: LENGTH_MM,
            size_mm: [0.0; 3],
            position_mm: [0.0; 3],
            rpy_deg: [0.0; 3],
        },
        Kind::Capsule => Part {
            shape: Shape::Capsule,
            radius_mm: r,
            length_mm: LENGTH_MM - across_mm,
            size_mm: [0.0; 3],
            position_mm: [0.0; 3],
            rpy_deg: [0.0; 3],
        },
        Kind::Box { roll_deg } => Part {
            shape: Shape::Box,
            radius_mm: 0.0,
            length_mm: 0.0,
            size_mm: [across_mm, across_mm, LENGTH_MM],
            position_mm: [0.0; 3],
            rpy_deg: [0.0, 0.0, roll_deg],
        },
    };
    let layout = OperatorLayout::default();
    let operator = OperatorLayout {
        pinch_radius_mm: kind.radius_along(across_mm, 0.0),
        index_radius_mm: kind.radius_along(across_mm, layout.index_elevation_deg.to_radians()),
        ..layout
    };
    let tag = match kind {
        Kind::Cylinder => "cylinder".to_string(),
        Kind::Capsule => "capsule".to_string(),
        Kind::Box { roll_deg } => format!("box-r{roll_deg}"),
    };
    let name = format!("{tag}-{seed}-{k}");
    let spec = ObjectSpec {
        name: name.clone(),
        mass_kg,
        friction,
        start_position_mm: [10.0, 0.0, -55.0],
        start_rpy_deg: [90.0, 0.0, 0.0],
        axis: [0.0, 0.0, 1.0],
        parts: vec![part],
        supports: Vec::new(),
        operator,
    };
    Member {
        kind,
        name,
        across_mm,
        mass_kg,
        friction,
        spec,
    }
}

/// The member as an object description a user can run (`lab experiment --object FILE`).
pub fn to_toml(m: &Member) -> String {
    let s = &m.spec;
    let p = &s.parts[0];
    let v = |a: [f64; 3]| format!("[{}, {}, {}]", a[0], a[1], a[2]);
    let shape = match p.shape {
        Shape::Cylinder => "cylinder",
        Shape::Capsule => "capsule",
        Shape::Box => "box",
        Shape::Sphere => "sphere",
    };
    let dims = match p.shape {
        Shape::Box => format!("size_mm = {}\n", v(p.size_mm)),
        _ => format!("radius_mm = {}\nlength_mm = {}\n", p.radius_mm, p.length_mm),
    };
    format!(
        "# dexlink object description, generated by `lab family` ({}: {:.1} mm across, {:.0} g, friction {:.2}).\n\
         # Fields: see sim/assets/objects/screwdriver.toml.\n\n\
         name = \"{}\"\nmass_kg = {}\nfriction = {}\nstart_position_mm = {}\nstart_rpy_deg = {}\naxis = {}\n\n\
         [[part]]\nshape = \"{shape}\"\n{dims}rpy_deg = {}\n\n\
         [operator]\npinch_radius_mm = {}\nindex_radius_mm = {}\n",
        m.kind.name(),
        m.across_mm,
        m.mass_kg * 1000.0,
        m.friction,
        s.name,
        s.mass_kg,
        s.friction,
        v(s.start_position_mm),
        v(s.start_rpy_deg),
        v(s.axis),
        v(p.rpy_deg),
        s.operator.pinch_radius_mm,
        s.operator.index_radius_mm,
    )
}

/// Why one trial failed.
#[derive(Clone, Debug, Serialize)]
pub struct Failure {
    pub seed: u64,
    /// The phase the trial failed in: the one the object left the hand in, else the first
    /// not reached; `None` (null): dropped before the first phase, as the fixture let go.
    pub phase: Option<Task>,
    pub dropped: bool,
    /// When the object left the hand, s (null: it did not).
    pub drop_s: Option<f64>,
    /// The figures over the failing window (the 0.5 s before the drop, or the whole failing
    /// phase), worst finger of those grasping and touching:
    /// mean angle between the controller's contact normal and the true one, deg;
    pub normal_error_deg: f64,
    /// share of the window with a finger at its friction limit ([`AT_LIMIT`]; in the slide,
    /// where the pinch slides on purpose, the index only);
    pub at_limit_share: f64,
    /// share of the window with a fingertip on a box edge ([`EDGE_MM`]); null for round
    /// shapes.
    pub edge_share: Option<f64>,
    /// The causes the figures point to: `edge`, `normal`, `slip` (each past its threshold),
    /// or `command` when none is (the phase fell short of its command with the grasp intact).
    pub causes: Vec<&'static str>,
}

/// Analyse a failed trial of the sequence on `m` (its samples).
#[allow(clippy::too_many_lines)] // one failure analysis read top to bottom; to split
pub fn analyse(m: &Member, trial: &TrialResult, gravity: Vec3) -> Failure {
    let hand = HandModel::default_hand();
    let centre = Vec3::from(m.spec.start_position_mm);
    let op = ScriptedOperator::new(Task::Sequence, trial.seed, centre, hand)
        .with_layout(m.spec.operator);
    let down = gravity.try_normalize(1e-9).unwrap_or(-Vec3::z());
    let drop_s = trial
        .samples
        .iter()
        .find(|s| left_the_hand(Vec3::from(s.object), centre, down))
        .map(|s| s.t);
    let (phase, window) = match drop_s {
        Some(t) => {
            let ph = op.phases.iter().find(|p| t >= p.start && t < p.end);
            (ph.map(|p| p.task), ((t - 0.5).max(RELEASE_S), t))
        }
        None => {
            let k = trial.phases.iter().position(|p| !p.reached).unwrap_or(0);
            let ph = &op.phases[k.min(op.phases.len() - 1)];
            (Some(ph.task), (ph.start, ph.end))
        }
    };
    let win: Vec<&Sample> = trial
        .samples
        .iter()
        .filter(|s| s.t >= window.0 && s.t <= window.1)
        .collect();
    let normal_error_deg = (0..3)
        .map(|i| {
            let errs: Vec<f64> = win
                .iter()
                .filter(|s| s.grasping[i] && s.truth[i].in_contact)
                .map(|s| angle_deg(Vec3::from(s.normal[i]), Vec3::from(s.truth[i].normal)))
                .collect();
            if errs.is_empty() {
                0.0
            } else {
                errs.iter().sum::<f64>() / errs.len() as f64
            }
        })
        .fold(0.0, f64::max);
    let share = |fingers: &[usize], pred: &dyn Fn(&Sample, usize) -> bool| -> f64 {
        if win.is_empty() {
            return 0.0;
        }
        let hits = win
            .iter()
            .filter(|s| {
                fingers
                    .iter()
                    .any(|&i| s.grasping[i] && s.truth[i].in_contact && pred(s, i))
            })
            .count();
        hits as f64 / win.len() as f64
    };
    // in the slide the pinch slides on purpose: only the index, the anchor, counts
    let slipping: &[usize] = if phase == Some(Task::Sliding) {
        &[1]
    } else {
        &[0, 1, 2]
    };
    let mu = m.friction;
    let at_limit_share = share(slipping, &|s, i| {
        let n = Vec3::from(s.truth[i].normal);
        let f = Vec3::from(s.truth[i].force);
        let fn_ = f.dot(&n).abs();
        let ft = (f - n * f.dot(&n)).norm();
        fn_ > 1e-6 && ft >= AT_LIMIT * mu * fn_
    });
    let edge_share = match m.kind {
        Kind::Box { roll_deg } => {
            let h = m.across_mm / 2.0;
            let part = *Rotation3::from_axis_angle(&Vec3::z_axis(), roll_deg.to_radians()).matrix();
            Some(share(&[0, 1, 2], &|s, i| {
                let r = Mat3::from_fn(|a, b| s.object_rotation[a][b]);
                let q = part.transpose()
                    * (r.transpose() * (Vec3::from(s.truth[i].point) - Vec3::from(s.object)));
                let edge = (h - q.x.abs()).max(h - q.y.abs());
                edge <= EDGE_MM
            }))
        }
        _ => None,
    };
    let mut causes = Vec::new();
    if edge_share.is_some_and(|e| e >= CAUSE_SHARE) {
        causes.push("edge");
    }
    if normal_error_deg >= NORMAL_ERROR_DEG {
        causes.push("normal");
    }
    if at_limit_share >= CAUSE_SHARE {
        causes.push("slip");
    }
    if causes.is_empty() {
        causes.push("command");
    }
    Failure {
        seed: trial.seed,
        phase,
        dropped: trial.dropped,
        drop_s,
        normal_error_deg,
        at_limit_share,
        edge_share,
        causes,
    }
}

fn angle_deg(a: Vec3, b: Vec3) -> f64 {
    match (a.try_normalize(1e-9), b.try_normalize(1e-9)) {
        (Some(a), Some(b)) => a.dot(&b).clamp(-1.0, 1.0).acos().to_degrees(),
        _ => 0.0,
    }
}

/// One member's trials.
#[derive(Clone, Debug, Serialize)]
pub struct MemberResult {
    #[serde(flatten)]
    pub member: Member,
    pub trials: usize,
    pub successes: usize,
    pub failures: Vec<Failure>,
}

/// Run the sequence `trials` times (seeds from `first_seed`) on every member, `jobs`
/// threads; `progress` after each trial.
pub fn run(
    members: &[Member],
    trials: usize,
    first_seed: u64,
    control: &ControlConfig,
    jobs: usize,
    progress: &(dyn Fn() + Sync),
) -> anyhow::Result<Vec<MemberResult>> {
    let work: Vec<(usize, u64)> = (0..members.len())
        .flat_map(|m| (0..trials as u64).map(move |k| (m, first_seed + k)))
        .collect();
    let gravity = Vec3::from(control.gravity_mps2);
    let results = crate::parallel::map(&work, jobs, |&(mi, seed)| {
        let m = &members[mi];
        let traj = record_trajectory(Task::Sequence, &m.spec, seed, control)?;
        let t = replay_trial(
            Task::Sequence,
            &m.spec,
            seed,
            Method::Proposed,
            control,
            &traj,
        )?;
        progress();
        let failure = (!t.success).then(|| analyse(m, &t, gravity));
        anyhow::Ok(failure)
    });
    let mut out: Vec<MemberResult> = members
        .iter()
        .map(|m| MemberResult {
            member: m.clone(),
            trials: 0,
            successes: 0,
            failures: Vec::new(),
        })
        .collect();
    for ((mi, seed), r) in work.iter().zip(results) {
        let failure = r.map_err(|e| e.context(format!("{} seed {seed}", members[*mi].name)))?;
        let o = &mut out[*mi];
        o.trials += 1;
        match failure {
            Some(f) => o.failures.push(f),
            None => o.successes += 1,
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::TrueTip;

    #[test]
    fn members_are_drawn_in_range_and_read_back_from_their_toml() {
        for kind in KINDS {
            for k in 0..4 {
                let m = member(kind, k, 5001);
                assert!((24.0..=36.0).contains(&m.across_mm), "{}", m.across_mm);
                assert!((0.03..=0.1).contains(&m.mass_kg) && (0.5..=1.0).contains(&m.friction));
                m.spec.validate().unwrap();
                let back = ObjectSpec::from_toml(&to_toml(&m)).unwrap();
                assert_eq!(back, m.spec, "{}", m.name);
                // the same seed draws the same member, another seed another
                assert_eq!(member(kind, k, 5001).across_mm, m.across_mm);
                assert_ne!(member(kind, k, 5002).across_mm, m.across_mm);
            }
        }
    }

    fn sample(t: f64, object: [f64; 3]) -> Sample {
        Sample {
            normal: [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]],
            truth: [
                // thumb on the -x face, middle on the +x face, index on the top, each at a
                // face's middle, pressing 1 N with no friction force
                tip(object, [-15.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0; 3]),
                tip(object, [0.0, 0.0, 15.0], [0.0, 0.0, -1.0], [0.0; 3]),
                tip(object, [15.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0; 3]),
            ],
            ..Sample::still(t, object, &Rotation3::identity())
        }
    }

    fn tip(o: [f64; 3], at: [f64; 3], n: [f64; 3], tangential: [f64; 3]) -> TrueTip {
        TrueTip {
            in_contact: true,
            point: [0, 1, 2].map(|i| o[i] + at[i]),
            normal: n,
            force: [0, 1, 2].map(|i| -n[i] + tangential[i]),
        }
    }

    fn phase(task: Task, reached: bool) -> crate::experiment::PhaseMetrics {
        crate::experiment::PhaseMetrics {
            task,
            command: 1.0,
            robot: 1.0,
            steady_state_error: 0.0,
            xo_penetration_max_mm: 0.0,
            xg_penetration_min_mm: 0.0,
            xg_penetration_max_mm: 0.0,
            object_slide_mm: 0.0,
            object_moved_mm: 0.0,
            object_axis_turn_deg: 0.0,
            slide_hold_ratio: f64::NAN,
            index_contact_share: 1.0,
            reached_share: 1.0,
            reached,
        }
    }

    fn trial(samples: Vec<Sample>, reached: [bool; 4], dropped: bool) -> TrialResult {
        let tasks = [Task::InGrasp, Task::Gaiting, Task::Sliding, Task::Pivoting];
        TrialResult {
            seed: 1001,
            method: Method::Proposed,
            phases: (0..4).map(|k| phase(tasks[k], reached[k])).collect(),
            dropped,
            success: false,
            final_axis_to_vertical_deg: f64::NAN,
            palm_contact_share: 0.0,
            palm_first_contact_s: None,
            samples,
            operator_metric: Vec::new(),
        }
    }

    #[test]
    fn a_drop_is_put_in_its_phase_and_on_the_edge_and_slip_it_shows() {
        let m = member(Kind::Box { roll_deg: 0.0 }, 0, 5001);
        let m = Member {
            across_mm: 30.0,
            ..m
        };
        let op = ScriptedOperator::new(
            Task::Sequence,
            1001,
            Vec3::from(m.spec.start_position_mm),
            HandModel::default_hand(),
        );
        let in_grasp = op.phases[0];
        let drop_at = in_grasp.start + 1.0;
        let o = m.spec.start_position_mm;
        let mut samples = Vec::new();
        let mut t = RELEASE_S;
        while t < in_grasp.end {
            let moved = if t >= drop_at {
                [o[0], o[1], o[2] - 50.0]
            } else {
                o
            };
            let mut s = sample(t, moved);
            // the thumb at the -x face's edge (0.5 mm from it), sliding at μ
            s.truth[0] = tip(
                moved,
                [-15.0, 14.5, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, m.friction, 0.0],
            );
            samples.push(s);
            t += 0.004;
        }
        let f = analyse(
            &m,
            &trial(samples, [false; 4], true),
            Vec3::new(0.0, 0.0, -9.81),
        );
        assert_eq!(f.phase, Some(Task::InGrasp));
        assert!(
            (f.drop_s.unwrap() - drop_at).abs() < 0.005,
            "{:?}",
            f.drop_s
        );
        assert!(
            f.edge_share.unwrap() > 0.9 && f.at_limit_share > 0.9,
            "{f:?}"
        );
        assert_eq!(f.causes, vec!["edge", "slip"]);
        assert!(f.normal_error_deg < 1e-6);
    }

    #[test]
    fn a_phase_not_reached_is_put_on_the_normal_and_a_sliding_pinch_is_not_a_slip() {
        let m = member(Kind::Cylinder, 0, 5001);
        let op = ScriptedOperator::new(
            Task::Sequence,
            1001,
            Vec3::from(m.spec.start_position_mm),
            HandModel::default_hand(),
        );
        let o = m.spec.start_position_mm;
        let samples: Vec<Sample> = (0..(op.duration() / 0.004) as usize)
            .map(|k| {
                let mut s = sample(k as f64 * 0.004, o);
                // the pinch slides at μ (on purpose, in the slide); the middle's estimate is
                // 30 deg off the true normal
                s.truth[0] = tip(
                    o,
                    [-15.0, 0.0, 0.0],
                    [1.0, 0.0, 0.0],
                    [0.0, m.friction, 0.0],
                );
                let a = 30f64.to_radians();
                s.normal[2] = [-a.cos(), 0.0, a.sin()];
                s
            })
            .collect();
        let f = analyse(
            &m,
            &trial(samples, [true, true, false, true], false),
            Vec3::new(0.0, 0.0, -9.81),
        );
        assert_eq!(f.phase, Some(Task::Sliding));
        assert!(f.drop_s.is_none() && f.edge_share.is_none());
        assert!((f.normal_error_deg - 30.0).abs() < 0.01, "{f:?}");
        assert_eq!(f.at_limit_share, 0.0);
        assert_eq!(f.causes, vec!["normal"]);
    }

    #[test]
    fn a_box_is_wider_toward_its_edges() {
        let b = Kind::Box { roll_deg: 45.0 };
        // rolled 45 deg, the pinch meets an edge: half the diagonal
        assert!((b.radius_along(30.0, 0.0) - 15.0 * 2f64.sqrt()).abs() < 1e-9);
        // a face toward the pinch: half the side
        let flat = Kind::Box { roll_deg: 0.0 };
        assert!((flat.radius_along(30.0, 0.0) - 15.0).abs() < 1e-9);
        assert!(
            (flat.radius_along(30.0, 70f64.to_radians()) - 15.0 / 70f64.to_radians().sin()).abs()
                < 1e-9
        );
        assert_eq!(Kind::Cylinder.radius_along(30.0, 1.0), 15.0);
    }
}
