//! The policy's state and action vectors (section III-C: "the robot's current joint angles,
//! six-axis force-torque sensor data, and the object's position and orientation"; the
//! action: "the joint angle commands converted from the expert fingertip positions using
//! inverse kinematics"), for the thumb, index and middle.

use dexlink_common::record::TickRecord;

/// Fingers the policy drives: thumb, index, middle.
pub const FINGERS: usize = 3;
/// One frame of state: joint angles (9, rad), sensor force (9, N), sensor moment (9, N·mm),
/// object position (3, mm), object orientation as the first two columns of its rotation
/// matrix (6: continuous, unlike a quaternion's sign or Euler angles).
pub const FRAME_LEN: usize = 9 + 9 + 9 + 3 + 6;
/// Joint angle commands: abduction, MCP, PIP of each finger, rad.
pub const ACTION_LEN: usize = 3 * FINGERS;

/// Which command the action is the IK of.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionSource {
    /// The operator's fingertips as the controller was given them (`x_o_played`).
    Operator,
    /// The constrained command x_g of eq. (7).
    Constrained,
}

impl ActionSource {
    /// The command's fingertip positions in `r` (palm frame, mm).
    pub fn targets(self, r: &TickRecord) -> &[[f64; 3]] {
        match self {
            ActionSource::Operator => r.x_o_played.as_slice(),
            ActionSource::Constrained => r.x_g.as_slice(),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            ActionSource::Operator => "x_o",
            ActionSource::Constrained => "x_g",
        }
    }
}

/// Why a record gives no state.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum FeatureError {
    #[error("the record has {0} fingers; the policy needs thumb, index and middle")]
    TooFewFingers(usize),
    #[error(
        "the record has no fingertip sensor readings (ft_force/ft_torque): it was made before dexlink recorded them"
    )]
    NoSensors,
    #[error("a state value is not finite")]
    NotFinite,
}

/// The state frame of one record, written into `out` (length [`FRAME_LEN`]).
pub fn frame(r: &TickRecord, out: &mut [f32]) -> Result<(), FeatureError> {
    assert_eq!(out.len(), FRAME_LEN, "state frame length");
    if r.q.len() < FINGERS {
        return Err(FeatureError::TooFewFingers(r.q.len()));
    }
    if r.ft_force.len() < FINGERS || r.ft_torque.len() < FINGERS {
        return Err(FeatureError::NoSensors);
    }
    let mut k = 0;
    let mut put = |v: f64| {
        out[k] = v as f32;
        k += 1;
    };
    for m in [&r.q, &r.ft_force, &r.ft_torque] {
        for v in &m.as_slice()[..FINGERS] {
            v.iter().for_each(|c| put(*c));
        }
    }
    r.object_position_mm.iter().for_each(|c| put(*c));
    let [x, y, z, w] = r.object_quat_xyzw;
    let n = (x * x + y * y + z * z + w * w).sqrt();
    let (x, y, z, w) = (x / n, y / n, z / n, w / n);
    // columns 0 and 1 of the rotation matrix of the unit quaternion
    for c in [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y + w * z),
            2.0 * (x * z - w * y),
        ],
        [
            2.0 * (x * y - w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z + w * x),
        ],
    ] {
        c.iter().for_each(|v| put(*v));
    }
    if out.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(FeatureError::NotFinite)
    }
}

/// The policy's input: the frames `lags` ticks back from `h` in `frames` (each
/// [`FRAME_LEN`] long, one per tick), concatenated; a lag before the first frame takes the
/// first. `lags[0]` is normally 0 (the current frame).
pub fn stack(frames: &[[f32; FRAME_LEN]], h: usize, lags: &[usize], out: &mut Vec<f32>) {
    out.clear();
    for &l in lags {
        out.extend_from_slice(&frames[h.saturating_sub(l)]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_frame_carries_each_part_where_it_is_documented() {
        let mut r = TickRecord::empty(3);
        r.q.as_mut_slice()[1] = [0.1, 0.2, 0.3];
        r.ft_force.as_mut_slice()[2] = [1.0, 2.0, 3.0];
        r.ft_torque.as_mut_slice()[0] = [4.0, 5.0, 6.0];
        r.object_position_mm = [7.0, 8.0, 9.0];
        // 90 deg about z: column 0 is +y, column 1 is -x
        let h = std::f64::consts::FRAC_PI_4;
        r.object_quat_xyzw = [0.0, 0.0, h.sin(), h.cos()];
        let mut f = [0f32; FRAME_LEN];
        frame(&r, &mut f).unwrap();
        assert_eq!(&f[3..6], &[0.1, 0.2, 0.3]);
        assert_eq!(&f[9 + 6..9 + 9], &[1.0, 2.0, 3.0]);
        assert_eq!(&f[18..21], &[4.0, 5.0, 6.0]);
        assert_eq!(&f[27..30], &[7.0, 8.0, 9.0]);
        let near = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6);
        assert!(near(&f[30..33], &[0.0, 1.0, 0.0]), "{:?}", &f[30..33]);
        assert!(near(&f[33..36], &[-1.0, 0.0, 0.0]), "{:?}", &f[33..36]);
    }

    #[test]
    fn records_without_sensors_or_with_nan_are_refused() {
        let mut r = TickRecord::empty(3);
        r.ft_force = dexlink_common::FingerMap::splat(0, [0.0; 3]);
        let mut f = [0f32; FRAME_LEN];
        assert_eq!(frame(&r, &mut f), Err(FeatureError::NoSensors));
        let mut r = TickRecord::empty(3);
        r.q.as_mut_slice()[0][1] = f64::NAN;
        assert_eq!(frame(&r, &mut f), Err(FeatureError::NotFinite));
        assert_eq!(
            frame(&TickRecord::empty(2), &mut f),
            Err(FeatureError::TooFewFingers(2))
        );
    }

    #[test]
    fn a_stack_takes_the_lagged_frames_and_clamps_at_the_start() {
        let frames: Vec<[f32; FRAME_LEN]> = (0..5).map(|k| [k as f32; FRAME_LEN]).collect();
        let mut out = Vec::new();
        stack(&frames, 3, &[0, 2, 10], &mut out);
        assert_eq!(out.len(), 3 * FRAME_LEN);
        assert_eq!(
            (out[0], out[FRAME_LEN], out[2 * FRAME_LEN]),
            (3.0, 1.0, 0.0)
        );
    }
}
