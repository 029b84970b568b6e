//! The sequence's slide with the defaults and without the force feed-forward: successes,
//! the mean sensed normal force of the pinch (thumb + middle) and of the index over the
//! slide's motion, and the slide on the object (motion capture), seeds 1001-1010
//! (lab/FINDINGS.md, "The paper's method as written, and each of dexlink's additions").
//!
//! `cargo run --release -p dexlink-lab --example slide_forces -- [OBJECT]` (default: the plug adapter)

use dexlink_common::{HandModel, Vec3};
use dexlink_lab::experiment::{Method, default_control, record_trajectory, replay_trial};
use dexlink_lab::operator::{ScriptedOperator, Task};
use dexlink_lab::seeds::HELD_OUT;
use dexlink_robot_station::control::ControlConfig;
use dexlink_robot_station::sim::ObjectSpec;

fn main() -> anyhow::Result<()> {
    let object = std::env::args().nth(1).unwrap_or("plug-adapter".into());
    let spec = ObjectSpec::load(&object)?;
    let defaults = default_control();
    let no_ff = ControlConfig {
        force_feedforward: false,
        ..defaults.clone()
    };
    for (name, c) in [
        ("defaults", &defaults),
        ("without force feed-forward", &no_ff),
    ] {
        let (mut pinch, mut index, mut n) = (0.0, 0.0, 0usize);
        let (mut slid, mut successes) = (Vec::new(), 0);
        for seed in HELD_OUT {
            let traj = record_trajectory(Task::Sequence, &spec, seed, c)?;
            let t = replay_trial(Task::Sequence, &spec, seed, Method::Proposed, c, &traj)?;
            let centre = Vec3::from(spec.start_position_mm);
            let op = ScriptedOperator::new(Task::Sequence, seed, centre, HandModel::default_hand())
                .with_layout(spec.operator);
            let Some(ph) = op.phases.iter().find(|p| p.task == Task::Sliding) else {
                continue;
            };
            for s in t
                .samples
                .iter()
                .filter(|s| s.t >= ph.start && s.t <= ph.motion_end)
            {
                let normal = |i: usize| Vec3::from(s.f_act[i]).dot(&Vec3::from(s.normal[i]));
                pinch += normal(0) + normal(2);
                index += normal(1);
                n += 1;
            }
            if let Some(p) = t.phases.iter().find(|p| p.task == Task::Sliding) {
                slid.push(p.object_slide_mm);
            }
            successes += usize::from(t.success);
        }
        let kept: Vec<f64> = slid.iter().copied().filter(|x| x.is_finite()).collect();
        let on_object = if kept.is_empty() {
            "every trial dropped it".to_string()
        } else {
            format!(
                "the pinch slides {:.2} mm on the object (mean of the {} trials that kept it)",
                kept.iter().sum::<f64>() / kept.len() as f64,
                kept.len()
            )
        };
        println!(
            "{} {name}: successes {successes}/{}, over the slide's motion the pinch presses {:.2} N and the index {:.2} N (mean); {on_object}",
            spec.name,
            HELD_OUT.end - HELD_OUT.start,
            pinch / n.max(1) as f64,
            index / n.max(1) as f64,
        );
    }
    Ok(())
}
