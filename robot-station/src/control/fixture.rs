//! A consistent three-finger grasp scene for benchmarks and allocation tests: joint angles
//! with their FK, and fingertip wrenches of a convex object between the fingers. Public so
//! that benches and integration tests use exactly the scene the unit tests use.

use super::{Controller, FingerInput, TickInput, Wrench};
use dexlink_common::{FingerId, FingerMap, Vec3};

/// Mid-flexion pose of the default hand.
pub const POSE_Q: [[f64; 3]; 3] = [[0.0, 0.5, 0.5], [0.0, 0.6, 0.6], [0.0, 0.6, 0.6]];

/// Input for tick `k` of a grasp where every finger presses 2 N toward the centre of the
/// three fingertips and the operator pushes 6 mm in while turning slowly (so the IOP,
/// constraint and IK all do real work every tick).
pub fn grasp_input(c: &Controller, k: u64) -> TickInput {
    let n = c.n_fingers().min(3);
    let hand = c.hand();
    let xr: [Vec3; 3] = [0, 1, 2].map(|i| hand.finger(FingerId::new(i).unwrap()).fk(&POSE_Q[i]));
    let centre = (xr[0] + xr[1] + xr[2]) / 3.0;
    let angle = 0.002 * k as f64;
    let rot = nalgebra::Rotation3::from_axis_angle(&Vec3::z_axis(), angle.sin() * 0.2);
    let mut fingers = FingerMap::splat(c.n_fingers(), FingerInput::default());
    for i in 0..n {
        let f = FingerId::new(i).unwrap();
        let m = hand.finger(f);
        let nrm = (centre - xr[i]).normalize();
        let rs = m.sensor_rotation(&POSE_Q[i]);
        let n_s = rs.transpose() * nrm;
        let force = -n_s * 2.0;
        let point = m.sensor_offset + n_s * m.contact_radius();
        let x_o = centre + rot * (xr[i] + nrm * 6.0 - centre);
        fingers[f] = FingerInput {
            x_o,
            x_o_valid: true,
            q_o: None,
            q: POSE_Q[i],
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
