//! dexlink's state as Foxglove shows it, for both stations: what the robot station's
//! recorder and live view draw from its ticks, and what the operator station's monitor draws
//! from a robot's published contact state (neither station depends on the other).
//!
//! - [`fingertips`]: the scene entity of the hand (frame `palm`): each fingertip sphere at
//!   x_r (orange grasping, green in contact, grey otherwise), x_o (white) and x_g (blue)
//!   markers, the measured force on the object as an arrow ([`MM_PER_N`]);
//! - [`tip_transforms`]: palm → `<finger>_tip` frames;
//! - [`log`]: a station event as `foxglove.Log`; [`STATUS_SCHEMA`] and [`status_json`]:
//!   the station's status as a JSON channel;
//! - [`Live`]: Foxglove's WebSocket server on its own one-worker runtime, read-only, behind
//!   the [`door`] that bounds its connections.
//!
//! Foxglove works in metres: every length here is mm × [`M`].

use anyhow::Context as _;
use dexlink_common::wire::{LogRecord, StationStatus};
use foxglove::messages::{
    ArrowPrimitive, Color, FrameTransform, Log, Pose, Quaternion, SceneEntity, SpherePrimitive,
    Timestamp, Vector3,
};
use nalgebra::{UnitQuaternion, Vector3 as V};
use std::sync::Arc;

pub mod door;

/// Metres per millimetre.
pub const M: f64 = 1e-3;
/// Force arrows: 10 mm per N.
pub const MM_PER_N: f64 = 10.0;

/// Wall-clock ns as a Foxglove timestamp.
pub fn stamp(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

/// `p × scale` as a Foxglove vector.
pub fn v3(p: [f64; 3], scale: f64) -> Vector3 {
    Vector3 {
        x: p[0] * scale,
        y: p[1] * scale,
        z: p[2] * scale,
    }
}

pub fn quat(q: UnitQuaternion<f64>) -> Quaternion {
    Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    }
}

/// A pose at `p_mm`, orientation `q`.
pub fn pose(p_mm: [f64; 3], q: UnitQuaternion<f64>) -> Option<Pose> {
    Some(Pose {
        position: Some(v3(p_mm, M)),
        orientation: Some(quat(q)),
    })
}

pub fn color(r: f64, g: f64, b: f64, a: f64) -> Option<Color> {
    Some(Color { r, g, b, a })
}

/// An arrow from `from_mm` along `dir` (any length), `len_mm` long; none for a zero
/// direction or a length under half a millimetre.
pub fn arrow(
    from_mm: [f64; 3],
    dir: [f64; 3],
    len_mm: f64,
    c: Option<Color>,
) -> Option<ArrowPrimitive> {
    let d = V::from(dir);
    let n = d.norm();
    if !(n > 1e-9) || !(len_mm > 0.5) {
        return None;
    }
    let q = UnitQuaternion::rotation_between(&V::x(), &(d / n))
        .unwrap_or_else(|| UnitQuaternion::from_axis_angle(&V::z_axis(), std::f64::consts::PI));
    let head = (0.3 * len_mm).min(6.0);
    Some(ArrowPrimitive {
        pose: pose(from_mm, q),
        shaft_length: (len_mm - head) * M,
        shaft_diameter: 1.5 * M,
        head_length: head * M,
        head_diameter: 4.0 * M,
        color: c,
    })
}

/// One fingertip as drawn (palm frame, mm, N).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tip {
    pub name: &'static str,
    pub radius_mm: f64,
    pub x_r: [f64; 3],
    pub x_o: [f64; 3],
    pub x_g: [f64; 3],
    pub f_act: [f64; 3],
    pub grasping: bool,
    pub in_contact: bool,
}

/// The hand's scene entity (id `fingertips`, frame `palm`).
pub fn fingertips(tips: &[Tip], wall_ns: u64) -> SceneEntity {
    let mut hand = SceneEntity {
        timestamp: Some(stamp(wall_ns)),
        frame_id: "palm".into(),
        id: "fingertips".into(),
        frame_locked: true,
        ..Default::default()
    };
    let id = UnitQuaternion::identity();
    for t in tips {
        let c = if t.grasping {
            color(0.95, 0.45, 0.15, 0.85)
        } else if t.in_contact {
            color(0.3, 0.75, 0.35, 0.85)
        } else {
            color(0.6, 0.6, 0.6, 0.6)
        };
        hand.spheres.push(SpherePrimitive {
            pose: pose(t.x_r, id),
            size: Some(v3([2.0 * t.radius_mm; 3], M)),
            color: c,
        });
        for (p, c) in [
            (t.x_o, color(1.0, 1.0, 1.0, 0.9)),
            (t.x_g, color(0.15, 0.4, 1.0, 1.0)),
        ] {
            hand.spheres.push(SpherePrimitive {
                pose: pose(p, id),
                size: Some(v3([5.0; 3], M)),
                color: c,
            });
        }
        let n = V::from(t.f_act).norm();
        hand.arrows.extend(arrow(
            t.x_r,
            t.f_act,
            n * MM_PER_N,
            color(1.0, 0.85, 0.1, 1.0),
        ));
    }
    hand
}

/// palm → `<finger>_tip` at x_r (no fingertip orientation is known: the palm's).
pub fn tip_transforms(tips: &[Tip], wall_ns: u64) -> Vec<FrameTransform> {
    tips.iter()
        .map(|t| FrameTransform {
            timestamp: Some(stamp(wall_ns)),
            parent_frame_id: "palm".into(),
            child_frame_id: format!("{}_tip", t.name),
            translation: Some(v3(t.x_r, M)),
            rotation: Some(quat(UnitQuaternion::identity())),
        })
        .collect()
}

/// A station event as a `foxglove.Log`, stamped with its own (robot wall-clock) time.
pub fn log(r: &LogRecord) -> Log {
    use dexlink_common::wire::Level;
    use foxglove::messages::log::Level as L;
    Log {
        timestamp: Some(stamp(r.time_ns)),
        level: match r.level {
            Level::Info => L::Info,
            Level::Warn => L::Warning,
            Level::Error => L::Error,
        } as i32,
        message: r.text.clone(),
        name: "dexlink-robot-station".into(),
        file: String::new(),
        line: 0,
    }
}

pub const STATUS_SCHEMA: &str = r#"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"dexlink.StationStatus","type":"object","description":"The robot station's status as it publishes it at 10 Hz on dexlink/<robot>/state/status: staleness, lease holder (absent when none), loop timing, and every count of refused, suppressed and dropped input.","properties":{"robot":{"type":"string"},"time_ns":{"type":"integer","description":"station monotonic time, ns"},"staleness":{"type":"string","enum":["Live","Hold","Safe"]},"mode":{"type":"string"},"lease_holder":{"type":"string"},"epoch":{"type":"integer"},"ticks":{"type":"integer"},"missed_deadlines":{"type":"integer"},"loop_period_error_p99_us":{"type":"number"},"frames_received":{"type":"integer"},"frames_rejected":{"type":"integer"},"frames_late":{"type":"integer"},"buffer_target_ms":{"type":"number"},"latency_p50_us":{"type":"number"},"latency_p99_us":{"type":"number"},"dropped_records":{"type":"integer"},"frames_queue_full":{"type":"integer"},"events_suppressed":{"type":"integer"},"events_dropped":{"type":"integer"},"events_dropped_safety":{"type":"integer"},"holder_proof":{"type":"integer","description":"the lease holder's check that the robot sent this status: HMAC-SHA256 keyed by its lease token, first 8 bytes; 0 with no holder"}},"required":["robot","time_ns","staleness","mode","epoch","ticks","missed_deadlines","frames_received","frames_rejected"]}"#;

/// The status's JSON form: what is not there (no lease holder) is left out, not `null`.
pub fn status_json(s: &StationStatus) -> serde_json::Result<serde_json::Value> {
    let mut v = serde_json::to_value(s)?;
    if let Some(o) = v.as_object_mut() {
        o.retain(|_, x| !x.is_null());
    }
    Ok(v)
}

/// A JSON channel of `ctx` with its JSON schema.
pub fn json_channel(
    ctx: &Arc<foxglove::Context>,
    topic: &str,
    name: &str,
    schema: &str,
) -> anyhow::Result<Arc<foxglove::RawChannel>> {
    Ok(ctx
        .channel_builder(topic)
        .message_encoding("json")
        .schema(foxglove::Schema::new(
            name,
            "jsonschema",
            schema.as_bytes().to_vec(),
        ))
        .build_raw()?)
}

/// `log_time` metadata.
pub fn at(ns: u64) -> foxglove::PartialMetadata {
    foxglove::PartialMetadata { log_time: Some(ns) }
}

/// Foxglove's WebSocket server serving `ctx`'s channels, on its own one-worker tokio
/// runtime (off the caller's threads): read-only, no client publishing, no services. The
/// server listens on a loopback port of its own; the address asked for is the [`door`]'s,
/// which bounds the connections it passes through.
#[derive(Debug)]
pub struct Live {
    rt: tokio::runtime::Runtime,
    server: foxglove::WebSocketServerHandle,
    door: door::Door,
}

impl Live {
    /// Bind `addr` (port 0: the OS chooses); `who` names the server to its clients.
    pub fn serve(
        ctx: &Arc<foxglove::Context>,
        addr: std::net::SocketAddr,
        who: &str,
    ) -> anyhow::Result<Live> {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("dexlink-foxglove")
            .enable_all()
            .build()
            .context("starting the live view's runtime")?;
        let server = foxglove::WebSocketServer::new()
            .name(who)
            .bind("127.0.0.1", 0)
            .context(ctx)
            .tokio_runtime(rt.handle())
            .start_blocking()
            .context("starting the live view's server on loopback")?;
        let door = door::Door::open(&rt, addr, server.port())
            .with_context(|| format!("serving the live view on {addr}"))?;
        Ok(Live { rt, server, door })
    }

    /// The port clients connect to (the door's).
    pub fn port(&self) -> u16 {
        self.door.port
    }

    /// The connections the door turned away.
    pub fn refused(&self) -> &door::Refused {
        &self.door.refused
    }

    /// Close the clients' connections and the runtime (at most a second).
    pub fn stop(self) {
        self.door.close();
        drop(self.server.stop());
        self.rt.shutdown_timeout(std::time::Duration::from_secs(1));
    }
}

/// The live view has no authentication: loopback only unless the user said `--insecure`.
pub fn check_live_addr(addr: std::net::SocketAddr, insecure: bool) -> anyhow::Result<()> {
    anyhow::ensure!(
        addr.ip().is_loopback() || insecure,
        "--foxglove {addr}: the live view has no authentication, so it serves loopback \
         only (reach it across hosts through an SSH tunnel), or anywhere with --insecure"
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pushing_fingertip_draws_its_force_and_its_frame() {
        let tip = Tip {
            name: "index",
            radius_mm: 10.0,
            x_r: [80.0, 11.0, -55.0],
            x_o: [79.0, 11.0, -55.0],
            x_g: [81.0, 11.0, -55.0],
            f_act: [-2.0, 0.0, 0.0],
            grasping: true,
            in_contact: true,
        };
        let free = Tip {
            f_act: [0.0; 3],
            grasping: false,
            in_contact: false,
            name: "thumb",
            ..tip
        };
        let e = fingertips(&[tip, free], 1_700_000_000_123_456_789);
        assert_eq!(e.spheres.len(), 6, "x_r, x_o and x_g per finger");
        assert_eq!(e.arrows.len(), 1, "one finger pushes");
        let a = &e.arrows[0];
        assert!(
            (a.shaft_length + a.head_length - 0.020).abs() < 1e-12,
            "2 N: 20 mm"
        );
        let q = a.pose.as_ref().unwrap().orientation.as_ref().unwrap();
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z));
        assert!((q * V::x() - V::new(-1.0, 0.0, 0.0)).norm() < 1e-9);
        assert_eq!(e.timestamp, Some(stamp(1_700_000_000_123_456_789)));
        let t = tip_transforms(&[tip], 5);
        assert_eq!(t[0].child_frame_id, "index_tip");
        assert!((t[0].translation.as_ref().unwrap().x - 0.080).abs() < 1e-12);
        assert!(check_live_addr("0.0.0.0:1".parse().unwrap(), false).is_err());
        assert!(check_live_addr("0.0.0.0:1".parse().unwrap(), true).is_ok());
        assert!(check_live_addr("127.0.0.1:1".parse().unwrap(), false).is_ok());
    }

    #[test]
    fn the_status_schema_names_every_field_of_the_published_status() {
        use dexlink_common::wire::*;
        let st = StationStatus {
            robot: "hand-a".parse().unwrap(),
            time_ns: 1,
            staleness: Staleness::Live,
            mode: ControlMode::Proposed,
            lease_holder: Some("alice".parse().unwrap()),
            epoch: 1,
            ticks: 2,
            missed_deadlines: 0,
            loop_period_error_p99_us: 1.0,
            frames_received: 1,
            frames_rejected: 0,
            frames_late: 0,
            buffer_target_ms: 1.0,
            latency_p50_us: 1.0,
            latency_p99_us: 1.0,
            dropped_records: 0,
            frames_queue_full: 0,
            events_suppressed: 0,
            events_dropped: 0,
            events_dropped_safety: 0,
            holder_proof: 0,
        };
        let schema: serde_json::Value = serde_json::from_str(STATUS_SCHEMA).unwrap();
        let mut declared: Vec<&String> = schema["properties"].as_object().unwrap().keys().collect();
        let v = status_json(&st).unwrap();
        let mut written: Vec<&String> = v.as_object().unwrap().keys().collect();
        declared.sort();
        written.sort();
        assert_eq!(declared, written);
        let none = StationStatus {
            lease_holder: None,
            ..st
        };
        assert!(status_json(&none).unwrap().get("lease_holder").is_none());
    }
}
