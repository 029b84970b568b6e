//! The typed per-tick record: what the robot station's recorder writes (one per 250 Hz
//! tick, `/dexlink/tick`), and what the operator station's replay, the lab and the tests
//! read back, as this same type. N fingers: every per-finger field is a [`FingerMap`] of
//! the hand's fingers (JSON: an array with one entry per finger).
//!
//! Plain data and `Copy`, so the control thread hands one over without allocating.
//!
//! The JSON form is the one Foxglove's JSON-schema parser takes (its schema is
//! [`tick_schema`]): a 3-vector is an object `{"x", "y", "z"}`, a finger's three joints
//! `{"abd", "mcp", "pip"}`, a quaternion `{"x", "y", "z", "w"}`; arrays hold objects or
//! numbers, never arrays. Real numbers are written at `f32` precision (7 significant
//! digits: 10 nm at 100 mm, 0.1 mN at 1 kN), which halves the compressed file against
//! `f64`'s 17 digits; a value that is not finite is written `null` and read back as NaN.

use crate::FingerMap;
use crate::wire::Staleness;
use serde::{Deserialize, Serialize};

/// A 3-vector as held in memory, `[x, y, z]` (mm, N or rad by field).
pub type Xyz = [f64; 3];

/// Everything recorded about one tick.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TickRecord {
    /// The station's monotonic time of the tick, ns since its start.
    pub time_ns: u64,
    /// The same instant on the robot's wall clock, ns since the Unix epoch: the station's
    /// start on the wall clock plus `time_ns` (so it never steps with NTP). The recording's
    /// `log_time`; 0 where nothing put the record on a wall clock (the lab's lockstep runs).
    pub wall_ns: u64,
    pub tick: u64,
    pub staleness: Staleness,
    /// Operator fingertips as received (newest accepted frame), palm frame, mm.
    #[serde(with = "form::v3s")]
    pub x_o_received: FingerMap<Xyz>,
    /// Operator fingertips as played out by the jitter buffer and staleness machine, mm.
    #[serde(with = "form::v3s")]
    pub x_o_played: FingerMap<Xyz>,
    /// Constrained command x_g, eq. (7), mm.
    #[serde(with = "form::v3s")]
    pub x_g: FingerMap<Xyz>,
    /// Robot fingertip x_r (forward kinematics of the measured joints), mm.
    #[serde(with = "form::v3s")]
    pub x_r: FingerMap<Xyz>,
    /// Contact normal toward the object (the last known one out of contact).
    #[serde(with = "form::v3s")]
    pub normal: FingerMap<Xyz>,
    /// Measured and commanded fingertip force on the object, N.
    #[serde(with = "form::v3s")]
    pub f_act: FingerMap<Xyz>,
    #[serde(with = "form::v3s")]
    pub f_cmd: FingerMap<Xyz>,
    /// Eq. (1) for x_o and x_g, mm.
    #[serde(with = "form::reals")]
    pub p_xo: FingerMap<f64>,
    #[serde(with = "form::reals")]
    pub p_xg: FingerMap<f64>,
    pub grasping: FingerMap<bool>,
    pub in_contact: FingerMap<bool>,
    /// Measured and commanded joint angles (abduction, MCP, PIP), rad.
    #[serde(with = "form::joints")]
    pub q: FingerMap<Xyz>,
    #[serde(with = "form::joints")]
    pub q_cmd: FingerMap<Xyz>,
    /// Joint torques, N·m.
    #[serde(with = "form::joints")]
    pub tau: FingerMap<Xyz>,
    /// Fingertip 6-axis sensor as read: force on the fingertip, sensor frame, N (absent,
    /// no fingers, in recordings made before it was recorded).
    #[serde(with = "form::v3s", default = "form::no_fingers")]
    pub ft_force: FingerMap<Xyz>,
    /// Fingertip 6-axis sensor as read: moment about the sensor origin, sensor frame, N·mm.
    #[serde(with = "form::v3s", default = "form::no_fingers")]
    pub ft_torque: FingerMap<Xyz>,
    /// Jitter buffer's target and actual playout delay, ms.
    #[serde(with = "form::real")]
    pub buffer_target_ms: f64,
    #[serde(with = "form::real")]
    pub buffer_delay_ms: f64,
    /// Publish → loop pick-up latency of the newest frame, µs (operator clock corrected by
    /// the clock-offset estimate; 0 without one).
    #[serde(with = "form::real")]
    pub latency_us: f64,
    /// Lateness of this tick's wake-up against its schedule, µs (0 in lockstep).
    #[serde(with = "form::real")]
    pub period_error_us: f64,
    /// Motion capture of the object, where the driver has it (the simulator does), mm.
    #[serde(with = "form::v3")]
    pub object_position_mm: Xyz,
    #[serde(with = "form::quat")]
    pub object_quat_xyzw: [f64; 4],
}

impl TickRecord {
    /// A record of `n` fingers, everything zero, staleness HOLD.
    pub fn empty(n: usize) -> TickRecord {
        let v = FingerMap::splat(n, [0.0; 3]);
        TickRecord {
            time_ns: 0,
            wall_ns: 0,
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
            ft_force: v,
            ft_torque: v,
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

/// The JSON schema (draft 2020-12 subset that Foxglove's parser takes: every array has
/// `items`, no array of arrays) of [`TickRecord`]'s JSON form, for `/dexlink/tick`.
pub fn tick_schema() -> String {
    let v3 = |d: &str| {
        format!(
            r#"{{"type":"array","description":"{d}, one per finger","items":{{"type":"object","properties":{{"x":{{"type":"number"}},"y":{{"type":"number"}},"z":{{"type":"number"}}}}}}}}"#
        )
    };
    let joints = |d: &str| {
        format!(
            r#"{{"type":"array","description":"{d}, one per finger: abduction, MCP, PIP","items":{{"type":"object","properties":{{"abd":{{"type":"number"}},"mcp":{{"type":"number"}},"pip":{{"type":"number"}}}}}}}}"#
        )
    };
    let reals = |d: &str| {
        format!(
            r#"{{"type":"array","description":"{d}, one per finger","items":{{"type":"number"}}}}"#
        )
    };
    let flags = |d: &str| {
        format!(
            r#"{{"type":"array","description":"{d}, one per finger","items":{{"type":"boolean"}}}}"#
        )
    };
    let num = |d: &str| format!(r#"{{"type":"number","description":"{d}"}}"#);
    let props = [
        ("time_ns", r#"{"type":"integer","description":"station monotonic time, ns since its start"}"#.to_string()),
        ("wall_ns", r#"{"type":"integer","description":"robot wall clock, ns since the Unix epoch (the log time)"}"#.to_string()),
        ("tick", r#"{"type":"integer"}"#.to_string()),
        ("staleness", r#"{"type":"string","enum":["Live","Hold","Safe"]}"#.to_string()),
        ("x_o_received", v3("operator fingertip as received, palm frame, mm")),
        ("x_o_played", v3("operator fingertip as played out, mm")),
        ("x_g", v3("constrained command x_g (eq. 7), mm")),
        ("x_r", v3("robot fingertip x_r, mm")),
        ("normal", v3("contact normal toward the object")),
        ("f_act", v3("measured fingertip force on the object, N")),
        ("f_cmd", v3("commanded fingertip force, N")),
        ("p_xo", reals("P(x_o), eq. 1, mm")),
        ("p_xg", reals("P(x_g), eq. 1, mm")),
        ("grasping", flags("grasp judged")),
        ("in_contact", flags("in contact")),
        ("q", joints("measured joint angles, rad")),
        ("q_cmd", joints("commanded joint angles, rad")),
        ("tau", joints("joint torques, N m")),
        ("ft_force", v3("fingertip 6-axis sensor force as read, sensor frame, N")),
        ("ft_torque", v3("fingertip 6-axis sensor moment about its origin as read, sensor frame, N mm")),
        ("buffer_target_ms", num("jitter buffer target delay, ms")),
        ("buffer_delay_ms", num("jitter buffer playout delay, ms")),
        ("latency_us", num("publish to pick-up latency of the newest frame, us")),
        ("period_error_us", num("tick wake-up lateness, us")),
        ("object_position_mm", r#"{"type":"object","description":"object position (motion capture), palm frame, mm","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}}"#.to_string()),
        ("object_quat_xyzw", r#"{"type":"object","description":"object orientation, palm frame","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}"#.to_string()),
    ];
    let body: Vec<String> = props.iter().map(|(k, v)| format!(r#""{k}":{v}"#)).collect();
    format!(
        r#"{{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"dexlink.Tick","type":"object","description":"One 250 Hz control tick of the dexlink robot station (palm frame, mm, N, rad).","properties":{{{}}},"required":[{}]}}"#,
        body.join(","),
        props
            .iter()
            .map(|(k, _)| format!(r#""{k}""#))
            .collect::<Vec<_>>()
            .join(",")
    )
}

/// The record's JSON forms (see the module doc).
mod form {
    use super::{FingerMap, Xyz};
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    /// A real, written at `f32` precision (its shortest decimal form), `null` for a value
    /// that is not finite; read back as the decimal written (`f64`), NaN for `null`.
    #[derive(Clone, Copy, Debug, Default)]
    pub struct R(f64);

    impl Serialize for R {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            if self.0.is_finite() {
                s.serialize_f32(self.0 as f32)
            } else {
                s.serialize_none()
            }
        }
    }
    impl<'de> Deserialize<'de> for R {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<R, D::Error> {
            Ok(R(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN)))
        }
    }

    impl From<f64> for R {
        fn from(v: f64) -> R {
            R(v)
        }
    }
    impl From<R> for f64 {
        fn from(r: R) -> f64 {
            r.0
        }
    }

    #[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct V3 {
        x: R,
        y: R,
        z: R,
    }
    impl From<&Xyz> for V3 {
        fn from(v: &Xyz) -> V3 {
            V3 {
                x: v[0].into(),
                y: v[1].into(),
                z: v[2].into(),
            }
        }
    }
    impl From<&V3> for Xyz {
        fn from(v: &V3) -> Xyz {
            [v.x.into(), v.y.into(), v.z.into()]
        }
    }

    #[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct J3 {
        abd: R,
        mcp: R,
        pip: R,
    }

    #[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Q4 {
        x: R,
        y: R,
        z: R,
        w: R,
    }

    /// A finger map with no fingers: the value of a field a recording does not have.
    pub fn no_fingers() -> FingerMap<Xyz> {
        FingerMap::splat(0, [0.0; 3])
    }

    pub mod v3s {
        use super::*;
        pub fn serialize<S: Serializer>(m: &FingerMap<Xyz>, s: S) -> Result<S::Ok, S::Error> {
            m.map(|v| V3::from(v)).serialize(s)
        }
        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<FingerMap<Xyz>, D::Error> {
            Ok(FingerMap::<V3>::deserialize(d)?.map(|v| Xyz::from(v)))
        }
    }

    pub mod joints {
        use super::*;
        pub fn serialize<S: Serializer>(m: &FingerMap<Xyz>, s: S) -> Result<S::Ok, S::Error> {
            m.map(|q| J3 {
                abd: q[0].into(),
                mcp: q[1].into(),
                pip: q[2].into(),
            })
            .serialize(s)
        }
        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<FingerMap<Xyz>, D::Error> {
            Ok(
                FingerMap::<J3>::deserialize(d)?
                    .map(|j| [j.abd.into(), j.mcp.into(), j.pip.into()]),
            )
        }
    }

    pub mod reals {
        use super::*;
        pub fn serialize<S: Serializer>(m: &FingerMap<f64>, s: S) -> Result<S::Ok, S::Error> {
            m.map(|v| R::from(*v)).serialize(s)
        }
        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<FingerMap<f64>, D::Error> {
            Ok(FingerMap::<R>::deserialize(d)?.map(|r| f64::from(*r)))
        }
    }

    pub mod real {
        use super::*;
        pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
            R::from(*v).serialize(s)
        }
        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
            Ok(R::deserialize(d)?.into())
        }
    }

    pub mod v3 {
        use super::*;
        pub fn serialize<S: Serializer>(v: &Xyz, s: S) -> Result<S::Ok, S::Error> {
            V3::from(v).serialize(s)
        }
        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Xyz, D::Error> {
            Ok(Xyz::from(&V3::deserialize(d)?))
        }
    }

    pub mod quat {
        use super::*;
        pub fn serialize<S: Serializer>(q: &[f64; 4], s: S) -> Result<S::Ok, S::Error> {
            Q4 {
                x: q[0].into(),
                y: q[1].into(),
                z: q[2].into(),
                w: q[3].into(),
            }
            .serialize(s)
        }
        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 4], D::Error> {
            let q = Q4::deserialize(d)?;
            Ok([q.x.into(), q.y.into(), q.z.into(), q.w.into()])
        }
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
        let mut r = TickRecord::empty(3);
        r.x_r.as_mut_slice()[1] = [87.999_999_99, -1e-7, 123.456_789_1];
        r.latency_us = f64::NAN;
        r.q.as_mut_slice()[2] = [0.1, -0.2, 1.3];
        let json = serde_json::to_string(&r).unwrap();
        assert!(json.contains(r#""latency_us":null"#), "{json}");
        assert!(
            json.contains(r#"{"abd":0.1,"mcp":-0.2,"pip":1.3}"#),
            "{json}"
        );
        let back: TickRecord = serde_json::from_str(&json).unwrap();
        assert!(back.latency_us.is_nan());
        for k in 0..3 {
            let (a, b) = (back.x_r.as_slice()[1][k], r.x_r.as_slice()[1][k]);
            assert!((a - b).abs() <= 1e-6 * b.abs().max(1.0), "{a} vs {b}");
        }
        let bad = serde_json::to_string(&TickRecord::empty(3))
            .unwrap()
            .replace("\"tick\":0", "\"tick\":0,\"spare\":1");
        assert!(
            serde_json::from_str::<TickRecord>(&bad).is_err(),
            "unknown fields refused"
        );
    }

    /// What Foxglove's JSON-schema parser refuses (it dropped `/dexlink/tick` before):
    /// an array without `items`, an array of arrays, a property without a type. And the
    /// schema names exactly the fields a record writes.
    #[test]
    fn the_tick_schema_is_one_foxglove_parses_and_matches_the_record() {
        fn walk(v: &serde_json::Value, path: &str) {
            let t = v["type"]
                .as_str()
                .unwrap_or_else(|| panic!("{path}: no type"));
            match t {
                "array" => {
                    let items = &v["items"];
                    assert!(items.is_object(), "{path}: an array without items");
                    assert_ne!(items["type"], "array", "{path}: an array of arrays");
                    walk(items, &format!("{path}[]"));
                }
                "object" => {
                    for (k, p) in v["properties"].as_object().expect("properties") {
                        walk(p, &format!("{path}.{k}"));
                    }
                }
                "number" | "integer" | "string" | "boolean" => {}
                other => panic!("{path}: type {other}"),
            }
        }
        let schema: serde_json::Value = serde_json::from_str(&tick_schema()).unwrap();
        walk(&schema, "tick");
        let rec = serde_json::to_value(TickRecord::empty(5)).unwrap();
        let mut written: Vec<&String> = rec.as_object().unwrap().keys().collect();
        let mut declared: Vec<&String> = schema["properties"].as_object().unwrap().keys().collect();
        written.sort();
        declared.sort();
        assert_eq!(written, declared);
        for (k, v) in rec.as_object().unwrap() {
            if let Some(first) = v.as_array().and_then(|a| a.first()) {
                let item = &schema["properties"][k]["items"];
                if let Some(o) = first.as_object() {
                    let mut a: Vec<&String> = o.keys().collect();
                    let mut b: Vec<&String> =
                        item["properties"].as_object().unwrap().keys().collect();
                    a.sort();
                    b.sort();
                    assert_eq!(a, b, "{k}");
                }
            }
        }
    }
}
