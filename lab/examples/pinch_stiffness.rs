//! The fingertip stiffness of the sliding pinch across and along the grip, and what the
//! paper's friction lock of its sliding baseline would need.
//!
//! `cargo run --release -p dexlink-lab --example pinch_stiffness [-- SETTINGS.toml]`
//! (with a station settings file: its `[control.impedance]` stiffness instead of the defaults)
//!
//! The baseline's pinch stops (the paper's 15 mm error) only if the friction of the normal
//! force its push makes, `μ K_n push`, beats the joint springs' pull along the slide,
//! `K_t slide`: `K_n / K_t > slide / (μ push)`. `K_n` and `K_t` are the fingertip's
//! stiffness across and along the grip, from the joint stiffness `K_q` of the controller's
//! defaults through the Jacobian: the compliance is `C = J K_q⁻¹ Jᵀ`, the stiffness along a
//! unit direction `d` is `1 / (dᵀ C d)`. Positions: the screwdriver's pinch at the slide's
//! start and end (palm frame, the lab's layout).

use dexlink_common::{FingerId, HandModel, Mat3, Vec3, ik};
use dexlink_lab::operator::GRIP_RADIUS;
use dexlink_robot_station::control::ControlConfig;
use dexlink_robot_station::sim::ObjectSpec;

fn main() {
    let hand = HandModel::default_hand();
    let control = match std::env::args().nth(1) {
        Some(path) => {
            let text = std::fs::read_to_string(&path).expect("reading the settings file");
            dexlink_robot_station::settings::StationSettings::from_toml(&text)
                .expect("a station settings file")
                .control
        }
        None => ControlConfig::default(),
    };
    let k_q = control.impedance.stiffness.map(|k| k * 1000.0); // N·mm/rad
    let compliance_q = Mat3::from_diagonal(&Vec3::from(k_q.map(|k| 1.0 / k)));
    let screwdriver = ObjectSpec::load("screwdriver").expect("the bundled screwdriver");
    let centre = Vec3::from(screwdriver.start_position_mm);
    // the paper's operator: slide 17 mm; pushes thumb 10-12, middle 5-6 mm; the object's μ
    let (slide, mu) = (17.0, 0.8);
    println!(
        "joint stiffness {:?} N·m/rad; slide {slide} mm, μ {mu}",
        k_q.map(|k| k / 1000.0)
    );
    for (f, side, push) in [
        (FingerId::THUMB, -1.0, 0.5 * (10.0 + 12.0)),
        (FingerId::MIDDLE, 1.0, 0.5 * (5.0 + 6.0)),
    ] {
        let m = hand.finger(f);
        for y in [0.0, -slide] {
            let x = centre + Vec3::new(side * (GRIP_RADIUS + m.tip_radius), y, 0.0);
            let r = ik::solve(m, &x, &m.mid_range(), &Default::default());
            let (_, j) = m.fk_jacobian(&r.q);
            let c = j * compliance_q * j.transpose();
            let k = |d: Vec3| 1.0 / (d.transpose() * c * d)[(0, 0)];
            let (k_n, k_t) = (k(Vec3::x()), k(Vec3::y()));
            println!(
                "{f} at y = {y:5.1} mm (IK off by {:.2} mm): across the grip {k_n:.2} N/mm, along it {k_t:.2} N/mm, ratio {:.2}; the lock needs > {:.2}",
                r.error_mm,
                k_n / k_t,
                slide / (mu * push)
            );
        }
    }
}
