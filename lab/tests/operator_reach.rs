//! The scripted operator's trajectories are (nearly) reachable by the hand: the glove frames
//! it produces stay within 5 mm of its intended fingertip positions on the single tasks and
//! within 10 mm on the whole sequence (the index's retracted pose and the end of the pivot
//! sit at the edge of the default hand's workspace).
use dexlink_common::{FingerId, HandModel, Vec3};
use dexlink_lab::operator::{ScriptedOperator, Task};

#[test]
fn operator_targets_are_reachable() {
    for task in [
        Task::InGrasp,
        Task::Gaiting,
        Task::Sliding,
        Task::Pivoting,
        Task::Sequence,
    ] {
        for seed in 1..4 {
            let mut op = ScriptedOperator::new(
                task,
                seed,
                Vec3::new(10.0, 0.0, -55.0),
                HandModel::default_hand(),
            );
            let mut worst = [0.0f64; 3];
            let mut when = [0.0f64; 3];
            let mut t = 0.0;
            while t < op.duration() {
                let targets = op.targets(t);
                let s = op.sample(t);
                for f in FingerId::all(3) {
                    let g = (s[f].x_o - targets[f]).norm();
                    if g > worst[f.index()] {
                        worst[f.index()] = g;
                        when[f.index()] = t;
                    }
                }
                t += 0.01;
            }
            println!(
                "{task:?} seed {seed}: worst IK gap per finger {worst:.2?} mm at {when:.2?} s"
            );
            let bound = if task == Task::Sequence { 10.0 } else { 5.0 };
            {
                assert!(
                    worst.iter().all(|w| *w < bound),
                    "{task:?} seed {seed}: {worst:?}"
                );
            }
        }
    }
}
