//! The typed per-tick record: what the robot station's recorder writes (one per 250 Hz
//! tick, `/dexlink/tick`), and what the operator station's replay, the lab and the tests
//! read back, as this same type. N fingers: every per-finger field is a [`FingerMap`] of
//! the hand's fingers (JSON: an array with one entry per finger).
//!
//! Plain data and `Copy`, so the control thread hands one over without allocating.

use crate::FingerMap;
use crate::wire::Staleness;
use serde::{Deserialize, Serialize};

/// A 3-vector as recorded, `[x, y, z]` (mm, N or rad by field).
pub type Xyz = [f64; 3];

/// Everything recorded about one tick.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TickRecord {
    /// The station's monotonic time of the tick, ns since its start.
    pub time_ns: u64,
    pub tick: u64,
    pub staleness: Staleness,
    /// Operator fingertips as received (newest accepted frame), palm frame, mm.
    pub x_o_received: FingerMap<Xyz>,
    /// Operator fingertips as played out by the jitter buffer and staleness machine, mm.
    pub x_o_played: FingerMap<Xyz>,
    /// Constrained command x_g, eq. (7), mm.
    pub x_g: FingerMap<Xyz>,
    /// Robot fingertip x_r (forward kinematics of the measured joints), mm.
    pub x_r: FingerMap<Xyz>,
    /// Contact normal toward the object (the last known one out of contact).
    pub normal: FingerMap<Xyz>,
    /// Measured and commanded fingertip force on the object, N.
    pub f_act: FingerMap<Xyz>,
    pub f_cmd: FingerMap<Xyz>,
    /// Eq. (1) for x_o and x_g, mm.
    pub p_xo: FingerMap<f64>,
    pub p_xg: FingerMap<f64>,
    pub grasping: FingerMap<bool>,
    pub in_contact: FingerMap<bool>,
    /// Measured and commanded joint angles (abduction, MCP, PIP), rad.
    pub q: FingerMap<Xyz>,
    pub q_cmd: FingerMap<Xyz>,
    /// Joint torques, N·m.
    pub tau: FingerMap<Xyz>,
    /// Jitter buffer's target and actual playout delay, ms.
    pub buffer_target_ms: f64,
    pub buffer_delay_ms: f64,
    /// Publish → loop pick-up latency of the newest frame, µs (operator clock corrected by
    /// the clock-offset estimate; 0 without one).
    pub latency_us: f64,
    /// Lateness of this tick's wake-up against its schedule, µs (0 in lockstep).
    pub period_error_us: f64,
    /// Motion capture of the object, where the driver has it (the simulator does), mm.
    pub object_position_mm: Xyz,
    pub object_quat_xyzw: [f64; 4],
}

impl TickRecord {
    /// A record of `n` fingers, everything zero, staleness HOLD.
    pub fn empty(n: usize) -> TickRecord {
        let v = FingerMap::splat(n, [0.0; 3]);
        TickRecord {
            time_ns: 0,
            tick: 0,
            staleness: Staleness::Hold,
            x_o_received: v,
            x_o_played: v,
            x_g: v,
            x_r: v,
            normal: v,
            f_act: v,
            f_cmd: v,
            p_xo: FingerMap::splat(n, 0.0),
            p_xg: FingerMap::splat(n, 0.0),
            grasping: FingerMap::splat(n, false),
            in_contact: FingerMap::splat(n, false),
            q: v,
            q_cmd: v,
            tau: v,
            buffer_target_ms: 0.0,
            buffer_delay_ms: 0.0,
            latency_us: 0.0,
            period_error_us: 0.0,
            object_position_mm: [0.0; 3],
            object_quat_xyzw: [0.0, 0.0, 0.0, 1.0],
        }
    }

    /// The number of fingers recorded.
    pub fn n_fingers(&self) -> usize {
        self.x_o_played.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_record_round_trips_through_json_for_any_hand() {
        for n in [3, 5] {
            let mut r = TickRecord::empty(n);
            r.tick = 7;
            r.staleness = Staleness::Live;
            r.x_o_played.as_mut_slice()[n - 1] = [1.5, -2.0, 3.25];
            r.grasping.as_mut_slice()[0] = true;
            let json = serde_json::to_string(&r).unwrap();
            let back: TickRecord = serde_json::from_str(&json).unwrap();
            assert_eq!(back, r);
            assert_eq!(back.n_fingers(), n);
        }
        let bad = serde_json::to_string(&TickRecord::empty(3))
            .unwrap()
            .replace("\"tick\":0", "\"tick\":0,\"spare\":1");
        assert!(
            serde_json::from_str::<TickRecord>(&bad).is_err(),
            "unknown fields refused"
        );
    }
}
