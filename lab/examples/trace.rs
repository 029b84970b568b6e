//! One lab trial, traced: its phases, what each reached, when each finger joined the grasp,
//! each phase's `P(x_g)` range per finger, then one line every `EVERY` ticks.
//!
//! ```sh
//! OBJ=plug-adapter SEED=19 T0=6.0 T1=7.7 EVERY=10 \
//!   cargo run --release -p dexlink-lab --example trace
//! ```
//!
//! Settings (environment, all optional): `OBJ` (object name or TOML, default screwdriver),
//! `TASK` (default sequence), `SEED` (1), `BASE` (set: the baseline instead of the proposed
//! method), `CENTROID` (set: the centroid IOP translation instead of the lab's `index`),
//! `T0`, `T1` (the traced span, s), `EVERY` (ticks between lines, 5), `FORCES` (set: before
//! each line, one with each finger's contact normal, commanded and measured force on the
//! object, N, and how far each force leans off the normal, deg).
//!
//! A line: `t`; the object's centre (`obj`, palm frame, mm) and axis (`ax`); which fingers
//! grasp (`g`, thumb, index, middle); measured and commanded force magnitudes (`fa`, `fc`,
//! N); the force from unsensed bodies (`un`, N); the index's robot and operator fingertips
//! (`xr_in`, `xo_in`); `P(x_o)` per finger (`pxo`); the robot's and the operator's
//! thumb-middle midpoint (`mid_r`, `mid_o`).

use anyhow::Context;
use dexlink_common::Vec3;
use dexlink_lab::experiment::{Method, default_control, run_trial_with};
use dexlink_lab::operator::{ScriptedOperator, Task};
use dexlink_robot_station::control::IopTranslation;
use dexlink_robot_station::sim::ObjectSpec;

/// The environment variable `name` parsed, or `default` when it is not set.
fn env_or<T: std::str::FromStr>(name: &str, default: T) -> anyhow::Result<T> {
    match std::env::var(name) {
        Ok(v) => v
            .parse()
            .map_err(|_| anyhow::anyhow!("{name}={v:?} does not parse")),
        Err(_) => Ok(default),
    }
}

#[allow(clippy::too_many_lines)] // an example read top to bottom
fn main() -> anyhow::Result<()> {
    let obj: String = env_or("OBJ", "screwdriver".to_string())?;
    let task_name: String = env_or("TASK", "sequence".to_string())?;
    let seed: u64 = env_or("SEED", 1)?;
    let (t0, t1): (f64, f64) = (env_or("T0", 0.0)?, env_or("T1", f64::INFINITY)?);
    let every: usize = env_or::<usize>("EVERY", 5)?.max(1);
    let forces = std::env::var_os("FORCES").is_some();
    let spec = ObjectSpec::load(&obj).with_context(|| format!("loading object {obj:?}"))?;
    let task = Task::parse(&task_name).with_context(|| format!("unknown task {task_name:?}"))?;
    let method = if std::env::var_os("BASE").is_some() {
        Method::Baseline
    } else {
        Method::Proposed
    };
    let mut cfg = default_control();
    if std::env::var_os("CENTROID").is_some() {
        cfg.iop_translation = IopTranslation::Centroid;
    }
    let r = run_trial_with(task, &spec, seed, method, &cfg)?;
    let op = ScriptedOperator::new(
        task,
        seed,
        Vec3::from(spec.start_position_mm),
        dexlink_common::HandModel::default_hand(),
    )
    .with_layout(spec.operator);
    for p in &op.phases {
        println!(
            "{:?} {:.3} motion_end {:.3} end {:.3}",
            p.task, p.start, p.motion_end, p.end
        );
    }
    for p in &r.phases {
        println!(
            "{:?} reached {} err {:.2} moved {:.1} turn {:.1}",
            p.task, p.reached, p.steady_state_error, p.object_moved_mm, p.object_axis_turn_deg
        );
    }
    for w in r.samples.windows(2) {
        for i in 0..3 {
            if w[1].grasping[i] && !w[0].grasping[i] {
                println!("join {i} at {:.3}", w[1].t);
            }
        }
    }
    for ph in &op.phases {
        let mut lo = [(f64::INFINITY, 0.0); 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for s in r.samples.iter().filter(|s| s.t >= ph.start && s.t < ph.end) {
            for i in 0..3 {
                if s.grasping[i] {
                    if s.p_xg[i] < lo[i].0 {
                        lo[i] = (s.p_xg[i], s.t);
                    }
                    hi[i] = hi[i].max(s.p_xg[i]);
                }
            }
        }
        let f = |i: usize| format!("{:.1}..{:.1} (min at {:.2})", lo[i].0, hi[i], lo[i].1);
        println!("pxg {:?}: th {} in {} mi {}", ph.task, f(0), f(1), f(2));
    }
    let axis = Vec3::from(spec.axis).normalize();
    let v = |x: &[f64; 3]| Vec3::from(*x);
    let mid = |x: &[[f64; 3]; 3]| (v(&x[0]) + v(&x[2])) * 0.5;
    let p3 = |x: Vec3, w: usize, d: usize| format!("[{:w$.d$} {:w$.d$} {:w$.d$}]", x.x, x.y, x.z);
    for (i, s) in r.samples.iter().enumerate() {
        if s.t < t0 || s.t > t1 || i % every != 0 {
            continue;
        }
        let rot = nalgebra::Matrix3::from_fn(|i, j| s.object_rotation[i][j]);
        if forces {
            // each finger's contact normal, commanded and measured force on the object, and
            // how far each force leans off the normal, deg
            let lean = |f: Vec3, n: Vec3| (f - n * f.dot(&n)).norm().atan2(f.dot(&n)).to_degrees();
            let mut line = format!("t {:.3} forces", s.t);
            for (k, name) in ["th", "in", "mi"].iter().enumerate() {
                let (n, fc, fa) = (v(&s.normal[k]), v(&s.f_cmd[k]), v(&s.f_act[k]));
                line += &format!(
                    " {name} n {} fc {} {:.0} fa {} {:.0}",
                    p3(n, 5, 2),
                    p3(fc, 5, 2),
                    lean(fc, n),
                    p3(fa, 5, 2),
                    lean(fa, n)
                );
            }
            println!("{line}");
        }
        let n = |k: usize| (v(&s.f_act[k]).norm(), v(&s.f_cmd[k]).norm());
        println!(
            "t {:.3} obj {} ax {} g {:?} fa [{:4.2} {:4.2} {:4.2}] fc [{:4.2} {:4.2} {:4.2}] un {:4.2} xr_in {} xo_in {} pxo {} mid_r {} mid_o {}",
            s.t,
            p3(v(&s.object), 6, 1),
            p3(rot * axis, 5, 2),
            s.grasping.map(u8::from),
            n(0).0,
            n(1).0,
            n(2).0,
            n(0).1,
            n(1).1,
            n(2).1,
            s.unsensed_n,
            p3(v(&s.x_r[1]), 6, 1),
            p3(v(&s.x_o[1]), 6, 1),
            p3(v(&s.p_xo), 5, 1),
            p3(mid(&s.x_r), 6, 1),
            p3(mid(&s.x_o), 6, 1),
        );
    }
    Ok(())
}
