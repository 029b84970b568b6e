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

/// The hand model's gravity torques are what holds the simulated fingers up: the
/// simulator builds the links from the same solids and density. With them fed forward a
/// finger held by its joint springs stays where it is put; without them it sags.
#[test]
fn the_hand_models_gravity_torques_hold_the_simulated_fingers_up() {
    let hand = HandModel::default_hand();
    let cfg = SimConfig {
        sensor: SensorConfig::ideal(),
        ..SimConfig::default()
    };
    let g = dexlink_common::Vec3::from(cfg.gravity_mps2);
    let q = [0.1, 0.6, 0.5];
    let settle = |compensate: bool| -> f64 {
        let mut sim = SimHand::new(&hand, None, cfg.clone()).unwrap();
        sim.set_joint_positions(&FingerMap::splat(3, q));
        let mut worst: f64 = 0.0;
        for _ in 0..1000 {
            let mut cmd = FingerMap::splat(3, FingerCommand::hold(q));
            if compensate {
                for f in FingerId::all(3) {
                    let r = sim.reading().fingers[f];
                    cmd[f].tau_ff = hand.finger(f).gravity_torques(&r.q, &g);
                }
            }
            sim.step(&cmd).unwrap();
        }
        for f in FingerId::all(3) {
            let tip = sim.true_tip_mm(f);
            worst = worst.max((tip - hand.finger(f).fk(&q)).norm());
        }
        worst
    };
    let held = settle(true);
    let sagged = settle(false);
    println!("fingertip offset after 1 s: {held:.4} mm compensated, {sagged:.3} mm not");
    assert!(
        sagged > 0.3,
        "without compensation the fingers sag: {sagged} mm"
    );
    assert!(held < 0.02, "with it they stay put: {held} mm");
}
