//! A consistent grasp scene (three fingers, or every finger of a larger hand) for benchmarks and allocation tests: joint angles
//! with their FK, and fingertip wrenches of a convex object between the fingers. Public so
//! that benches and integration tests use exactly the scene the unit tests use.

use super::{Controller, FingerInput, TickInput, Wrench};
use dexlink_common::{FingerId, FingerMap, Vec3};

/// Mid-flexion pose of the default hand.
pub const POSE_Q: [[f64; 3]; 3] = [[0.0, 0.5, 0.5], [0.0, 0.6, 0.6], [0.0, 0.6, 0.6]];

/// A finger's pose in the scene: [`POSE_Q`] for the first three, the middle's beyond.
pub fn pose_q(i: usize) -> [f64; 3] {
    POSE_Q.get(i).copied().unwrap_or(POSE_Q[2])
}

/// Input for tick `k` of a grasp where every finger presses 2 N toward the centre of the
/// fingertips and the operator pushes 6 mm in while turning slowly (so the IOP,
/// constraint and IK all do real work every tick).
pub fn grasp_input(c: &Controller, k: u64) -> TickInput {
    let n = c.n_fingers();
    let hand = c.hand();
    let mut xr = [Vec3::zeros(); dexlink_common::MAX_FINGERS];
    for i in 0..n {
        xr[i] = hand.finger(FingerId::new(i).unwrap()).fk(&pose_q(i));
    }
    let centre = xr[..n].iter().sum::<Vec3>() / n as f64;
    let angle = 0.002 * k as f64;
    let rot = nalgebra::Rotation3::from_axis_angle(&Vec3::z_axis(), angle.sin() * 0.2);
    let mut fingers = FingerMap::splat(c.n_fingers(), FingerInput::default());
    for i in 0..n {
        let f = FingerId::new(i).unwrap();
        let m = hand.finger(f);
        let nrm = (centre - xr[i]).normalize();
        let rs = m.sensor_rotation(&pose_q(i));
        let n_s = rs.transpose() * nrm;
        let force = -n_s * 2.0;
        let point = m.sensor_offset + n_s * m.contact_radius();
        let x_o = centre + rot * (xr[i] + nrm * 6.0 - centre);
        fingers[f] = FingerInput {
            x_o,
            x_o_valid: true,
            q_o: None,
            q: pose_q(i),
            qd: [0.0; 3],
            wrench: Wrench {
                force,
                torque: point.cross(&force),
            },
        };
    }
    TickInput {
        time_ns: k * 4_000_000,
        fingers,
    }
}
