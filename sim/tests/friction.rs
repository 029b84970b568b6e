//! Coulomb friction at a fingertip: a tangential push beyond μ times the normal force slides
//! the finger along the object; below it, the finger sticks.

use dexlink_common::{FingerId, FingerMap, HandModel, Vec3};
use dexlink_sim::{FingerCommand, ObjectSpec, SensorConfig, SimConfig, SimHand};

/// Press the middle fingertip on the fixed screwdriver grip with `fn_` newtons along −x and
/// push it along the grip's axis (+y) with `ft` newtons, by joint torques J^T f alone.
/// Returns the tip's travel along y in the last 0.5 s, mm.
fn push(fn_: f64, ft: f64) -> f64 {
    let hand = HandModel::default_hand();
    let spec = ObjectSpec::load("screwdriver").unwrap();
    let cfg = SimConfig {
        gravity_mps2: [0.0; 3],
        sensor: SensorConfig::ideal(),
        ..SimConfig::default()
    };
    let mut sim = SimHand::new(&hand, Some(&spec), cfg).unwrap();
    let m = hand.finger(FingerId::MIDDLE);
    let c = Vec3::from(spec.start_position_mm);
    // start just touching: tip centre at the surface + radius
    let start = c + Vec3::new(15.0 + m.contact_radius() + 0.2, -11.0, 0.0);
    let mut q = m.mid_range();
    for _ in 0..5000 {
        let (p, j) = m.fk_jacobian(&q);
        let dq = j.transpose() * (start - p) * 2e-4;
        q = m.clamp([q[0] + dq[0], q[1] + dq[1], q[2] + dq[2]]);
    }
    let mut q0 = FingerMap::splat(3, [0.0; 3]);
    q0[FingerId::MIDDLE] = q;
    sim.set_joint_positions(&q0);
    let mut cmd = FingerMap::splat(3, FingerCommand::hold([0.0; 3]));
    let mut y_at = Vec::new();
    for k in 0..500 {
        let r = sim.reading().fingers[FingerId::MIDDLE];
        let (_, j) = m.fk_jacobian(&r.q);
        // tangential push only after the normal force is established
        let f = Vec3::new(-fn_, if k > 125 { ft } else { 0.0 }, 0.0);
        let tau = j.transpose() * f * 1e-3;
        cmd[FingerId::MIDDLE] = FingerCommand {
            q_target: r.q,
            stiffness: [0.0; 3],
            damping: [0.002; 3],
            tau_ff: [tau[0], tau[1], tau[2]],
        };
        sim.step(&cmd).unwrap();
        y_at.push(sim.true_tip_mm(FingerId::MIDDLE).y);
    }
    y_at[499] - y_at[374]
}

#[test]
fn sliding_needs_more_than_mu_times_the_normal_force() {
    let mu = 0.8; // the screwdriver's friction (fingertip friction 1.0, combined by min)
    let fn_ = 1.5;
    let stick = push(fn_, 0.6 * mu * fn_);
    let slide = push(fn_, 1.4 * mu * fn_);
    println!("travel in 0.5 s: {stick:.3} mm at 0.6 mu Fn, {slide:.3} mm at 1.4 mu Fn");
    assert!(stick.abs() < 0.2, "stuck finger moved {stick} mm");
    assert!(slide > 1.0, "sliding finger moved only {slide} mm");
}
