//! The simulated fingers move exactly as the hand model's forward kinematics says.
use dexlink_common::{FingerId, FingerMap, HandModel};
use dexlink_sim::{FingerCommand, SensorConfig, SimConfig, SimHand};

#[test]
fn sim_fingertips_follow_the_hand_models_fk() {
    let hand = HandModel::default_hand();
    let cfg = SimConfig {
        gravity_mps2: [0.0; 3],
        sensor: SensorConfig::ideal(),
        ..SimConfig::default()
    };
    let mut sim = SimHand::new(&hand, None, cfg).unwrap();
    for q in [[0.0, 0.0, 0.0], [0.2, 0.5, 0.5], [-0.1, 0.9, 0.3]] {
        let cmd = FingerMap::splat(3, FingerCommand::hold(q));
        sim.set_joint_positions(&FingerMap::splat(3, q));
        for _ in 0..200 {
            sim.step(&cmd).unwrap();
        }
        for f in FingerId::all(3) {
            let r = sim.reading().fingers[f];
            let fk = hand.finger(f).fk(&r.q);
            let tip = sim.true_tip_mm(f);
            assert!(
                (fk - tip).norm() < 0.05,
                "{f} q {:?}: FK {fk:?} sim {tip:?}",
                r.q
            );
            for k in 0..3 {
                assert!(
                    (r.q[k] - q[k]).abs() < 0.02,
                    "{f} joint {k}: {} vs {}",
                    r.q[k],
                    q[k]
                );
            }
        }
    }
}
