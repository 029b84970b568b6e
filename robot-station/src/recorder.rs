//! MCAP recording, off the control thread.
//!
//! The control thread pushes one [`TickRecord`] per tick into a bounded lock-free queue; the
//! recorder thread drains it, encodes JSON (Foxglove-readable, with JSON schemas) and writes
//! an MCAP file in chunks, flushed about once a second, so a `kill -9` loses at most the
//! last second. A full queue is counted (`dropped`), never silent.
//!
//! Channels: `/dexlink/tick` (every field of the tick, schema `dexlink.Tick`),
//! `/dexlink/scene` (`foxglove.SceneUpdate`: fingertips, contact normals, object), at 25 Hz,
//! `/dexlink/session` (what operator stations declared: their calibrations),
//! `/dexlink/frames` (every operator frame the ingress accepted, with its arrival time: the
//! stream as the network delivered it, before the jitter buffer),
//! `/dexlink/log` (the station's events, `foxglove.Log`, which Foxglove's Log panel shows)
//! and `/dexlink/status` (the station's status at 10 Hz, as published: lease holder and
//! every counter of refused, suppressed and dropped input).

use crossbeam_queue::ArrayQueue;
use serde::Serialize;
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

pub use dexlink_common::record::TickRecord;

/// Recorder statistics.
#[derive(Debug, Default)]
pub struct RecorderStats {
    pub written: AtomicU64,
    pub dropped: AtomicU64,
}

/// A session record: what an operator station declared at the start of its session (its
/// calibration file), recorded on `/dexlink/session`.
#[derive(Clone, Debug, Serialize)]
pub struct SessionNote {
    pub time_ns: u64,
    pub operator: String,
    pub kind: &'static str,
    pub text: String,
}

/// One accepted operator frame as it arrived, recorded on `/dexlink/frames`: with the ticks'
/// `x_o_played`, what a replay of the jitter buffer (or of another buffer) needs.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct FrameNote {
    /// Arrival, station clock (the ticks' `time_ns`), ns.
    pub arrival_ns: u64,
    /// Arrival on this host's wall clock, ns.
    pub arrival_wall_ns: u64,
    pub epoch: u32,
    pub seq: u64,
    /// Capture, operator clock, ns.
    pub capture_ns: u64,
    /// Capture → arrival, operator clock corrected by the clock-sync offset, µs; none
    /// where the offset is not known yet.
    pub latency_us: Option<f64>,
    /// Fingertips (palm frame, mm) and whether the glove had each.
    pub position_mm: [[f64; 3]; dexlink_common::MAX_FINGERS],
    pub valid: [bool; dexlink_common::MAX_FINGERS],
    /// How many of the fingers are in use.
    pub n: usize,
}

impl FrameNote {
    pub fn new(a: &crate::station::ingress::Arrival, arrival_wall_ns: u64) -> FrameNote {
        let f = &a.frame;
        FrameNote {
            arrival_ns: a.arrival_ns,
            arrival_wall_ns,
            epoch: f.epoch,
            seq: f.seq,
            capture_ns: f.capture_ns,
            latency_us: a.latency_us.is_finite().then_some(a.latency_us),
            position_mm: std::array::from_fn(|i| [f.pos[i][0], f.pos[i][1], f.pos[i][2]]),
            valid: f.valid,
            n: f.n,
        }
    }
}

/// Handle the control thread (ticks) and the Zenoh callbacks (session notes) use.
#[derive(Clone, Debug)]
pub struct RecordSink {
    queue: Arc<ArrayQueue<TickRecord>>,
    notes: Arc<ArrayQueue<SessionNote>>,
    logs: Arc<ArrayQueue<dexlink_common::wire::LogRecord>>,
    statuses: Arc<ArrayQueue<dexlink_common::wire::StationStatus>>,
    frames: Arc<ArrayQueue<FrameNote>>,
    pub stats: Arc<RecorderStats>,
}

impl RecordSink {
    /// Never blocks: a full queue drops the record and counts it.
    pub fn push(&self, r: TickRecord) {
        if self.queue.push(r).is_err() {
            self.stats.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Never blocks: a full queue drops the note and counts it.
    pub fn note(&self, n: SessionNote) {
        if self.notes.push(n).is_err() {
            self.stats.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// One of the station's events, for `/dexlink/log`. Never blocks (counted if dropped).
    pub fn log(&self, r: dexlink_common::wire::LogRecord) {
        if self.logs.push(r).is_err() {
            self.stats.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// An accepted operator frame, for `/dexlink/frames`. Never blocks (counted if dropped).
    pub fn frame(&self, f: FrameNote) {
        if self.frames.push(f).is_err() {
            self.stats.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// The station's status, for `/dexlink/status`. Never blocks (counted if dropped).
    pub fn status(&self, s: dexlink_common::wire::StationStatus) {
        if self.statuses.push(s).is_err() {
            self.stats.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

const SESSION_SCHEMA: &str = r#"{"title":"dexlink.SessionNote","type":"object","description":"What an operator station declared at the start of its session: kind 'calibration' holds its calibration file (TOML).","properties":{"time_ns":{"type":"integer"},"operator":{"type":"string"},"kind":{"type":"string"},"text":{"type":"string"}}}"#;

const TICK_SCHEMA: &str = r#"{"title":"dexlink.Tick","type":"object","description":"One 250 Hz control tick of the dexlink robot station: operator commands (received, played out), constrained commands x_g, robot fingertips x_r, contact normals, forces (N), penetrations (mm), joints (rad, N m), staleness, jitter buffer and latency.","properties":{"time_ns":{"type":"integer"},"tick":{"type":"integer"},"staleness":{"type":"string"},"x_o_received":{"type":"array"},"x_o_played":{"type":"array"},"x_g":{"type":"array"},"x_r":{"type":"array"},"normal":{"type":"array"},"f_act":{"type":"array"},"f_cmd":{"type":"array"},"p_xo":{"type":"array"},"p_xg":{"type":"array"},"grasping":{"type":"array"},"in_contact":{"type":"array"},"q":{"type":"array"},"q_cmd":{"type":"array"},"tau":{"type":"array"},"buffer_target_ms":{"type":"number"},"buffer_delay_ms":{"type":"number"},"latency_us":{"type":"number"},"period_error_us":{"type":"number"},"object_position_mm":{"type":"array"},"object_quat_xyzw":{"type":"array"}}}"#;

const LOG_SCHEMA: &str = r#"{"title":"foxglove.Log","type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"level":{"type":"integer","description":"1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL"},"message":{"type":"string"},"name":{"type":"string"},"file":{"type":"string"},"line":{"type":"integer"}}}"#;

/// A station event as a `foxglove.Log` message.
fn log_json(r: &dexlink_common::wire::LogRecord) -> serde_json::Value {
    use dexlink_common::wire::Level;
    serde_json::json!({
        "timestamp": {"sec": r.time_ns / 1_000_000_000, "nsec": r.time_ns % 1_000_000_000},
        "level": match r.level { Level::Info => 2, Level::Warn => 3, Level::Error => 4 },
        "message": r.text,
        "name": "dexlink-robot-station",
        "file": "",
        "line": 0,
    })
}

const STATUS_SCHEMA: &str = r#"{"title":"dexlink.StationStatus","type":"object","description":"The robot station's status as it publishes it at 10 Hz on dexlink/<robot>/state/status: staleness, lease holder, loop timing, and every count of refused, suppressed and dropped input.","properties":{"time_ns":{"type":"integer"},"staleness":{"type":"string"},"lease_holder":{"type":["string","null"]},"frames_received":{"type":"integer"},"frames_rejected":{"type":"integer"},"dropped_records":{"type":"integer"},"frames_queue_full":{"type":"integer"},"events_suppressed":{"type":"integer"},"events_dropped":{"type":"integer"},"events_dropped_safety":{"type":"integer"}}}"#;

const FRAME_SCHEMA: &str = r#"{"title":"dexlink.Frame","type":"object","description":"One operator fingertip frame the robot station accepted, as it arrived (before the jitter buffer): arrival on the station clock (the ticks' time_ns) and the wall clock, capture on the operator's clock, ns; positions in the palm frame, mm.","properties":{"arrival_ns":{"type":"integer"},"arrival_wall_ns":{"type":"integer"},"epoch":{"type":"integer"},"seq":{"type":"integer"},"capture_ns":{"type":"integer"},"latency_us":{"type":["number","null"]},"position_mm":{"type":"array","items":{"type":"array","items":{"type":"number"}}},"valid":{"type":"array","items":{"type":"boolean"}},"n":{"type":"integer"}}}"#;

const SCENE_SCHEMA: &str = r#"{"title":"foxglove.SceneUpdate","type":"object","properties":{"deletions":{"type":"array"},"entities":{"type":"array"}}}"#;

/// The recording's channel ids.
struct Channels {
    tick: u16,
    scene: u16,
    session: u16,
    log: u16,
    status: u16,
    frames: u16,
}

impl Channels {
    fn add<W: std::io::Write + std::io::Seek>(w: &mut mcap::Writer<W>) -> anyhow::Result<Channels> {
        let meta = BTreeMap::new();
        let mut channel = |schema: &str, text: &str, topic: &str| -> anyhow::Result<u16> {
            let id = w.add_schema(schema, "jsonschema", text.as_bytes())?;
            Ok(w.add_channel(id, topic, "json", &meta)?)
        };
        Ok(Channels {
            tick: channel("dexlink.Tick", TICK_SCHEMA, "/dexlink/tick")?,
            scene: channel("foxglove.SceneUpdate", SCENE_SCHEMA, "/dexlink/scene")?,
            session: channel("dexlink.SessionNote", SESSION_SCHEMA, "/dexlink/session")?,
            log: channel("foxglove.Log", LOG_SCHEMA, "/dexlink/log")?,
            status: channel("dexlink.StationStatus", STATUS_SCHEMA, "/dexlink/status")?,
            frames: channel("dexlink.Frame", FRAME_SCHEMA, "/dexlink/frames")?,
        })
    }
}

/// Start the recorder thread writing to `path`. Returns the sink and the thread handle; the
/// thread ends (finishing the file) when `stop` is set and the queue is drained.
pub fn start(
    path: &std::path::Path,
    stop: Arc<AtomicBool>,
) -> anyhow::Result<(RecordSink, std::thread::JoinHandle<anyhow::Result<u64>>)> {
    let file = std::fs::File::create(path)
        .map_err(|e| anyhow::anyhow!("creating {}: {e}", path.display()))?;
    let queue = Arc::new(ArrayQueue::new(4096));
    let notes = Arc::new(ArrayQueue::new(64));
    let logs = Arc::new(ArrayQueue::new(1024));
    let statuses = Arc::new(ArrayQueue::new(64));
    let frames = Arc::new(ArrayQueue::new(1024));
    let stats = Arc::new(RecorderStats::default());
    let sink = RecordSink {
        queue: queue.clone(),
        notes: notes.clone(),
        logs: logs.clone(),
        statuses: statuses.clone(),
        frames: frames.clone(),
        stats: stats.clone(),
    };
    let handle = std::thread::Builder::new()
        .name("dexlink-recorder".into())
        .spawn(move || -> anyhow::Result<u64> {
            let opts = mcap::WriteOptions::new()
                .compression(None)
                .chunk_size(Some(1 << 20))
                .profile("dexlink");
            let mut w = opts.create(BufWriter::new(file))?;
            let ch = Channels::add(&mut w)?;
            let mut seq = 0u32;
            let mut last_flush = Instant::now();
            let mut n = 0u64;
            loop {
                let mut got = false;
                while let Some(note) = notes.pop() {
                    got = true;
                    let h = header(ch.session, seq, note.time_ns);
                    w.write_to_known_channel(&h, &serde_json::to_vec(&note)?)?;
                    seq = seq.wrapping_add(1);
                }
                while let Some(r) = logs.pop() {
                    got = true;
                    let h = header(ch.log, seq, r.time_ns);
                    w.write_to_known_channel(&h, &serde_json::to_vec(&log_json(&r))?)?;
                    seq = seq.wrapping_add(1);
                }
                while let Some(st) = statuses.pop() {
                    got = true;
                    let h = header(ch.status, seq, st.time_ns);
                    w.write_to_known_channel(&h, &serde_json::to_vec(&st)?)?;
                    seq = seq.wrapping_add(1);
                }
                while let Some(f) = frames.pop() {
                    got = true;
                    let h = header(ch.frames, seq, f.arrival_ns);
                    w.write_to_known_channel(&h, &serde_json::to_vec(&f)?)?;
                    seq = seq.wrapping_add(1);
                }
                while let Some(r) = queue.pop() {
                    got = true;
                    let data = serde_json::to_vec(&r)?;
                    let h = header(ch.tick, seq, r.time_ns);
                    w.write_to_known_channel(&h, &data)?;
                    seq = seq.wrapping_add(1);
                    if r.tick % 10 == 0 {
                        let scene = scene_json(&r);
                        let h = header(ch.scene, seq, r.time_ns);
                        w.write_to_known_channel(&h, scene.as_bytes())?;
                        seq = seq.wrapping_add(1);
                    }
                    n += 1;
                    stats.written.fetch_add(1, Ordering::Relaxed);
                }
                if last_flush.elapsed() >= Duration::from_secs(1) {
                    w.flush()?;
                    last_flush = Instant::now();
                }
                if !got {
                    if stop.load(Ordering::Acquire)
                        && queue.is_empty()
                        && notes.is_empty()
                        && logs.is_empty()
                        && statuses.is_empty()
                        && frames.is_empty()
                    {
                        break;
                    }
                    std::thread::sleep(Duration::from_millis(5));
                }
            }
            w.finish()?;
            Ok(n)
        })?;
    Ok((sink, handle))
}

/// The header of one message on `channel` at `time_ns` (log and publish time alike).
fn header(channel: u16, seq: u32, time_ns: u64) -> mcap::records::MessageHeader {
    mcap::records::MessageHeader {
        channel_id: channel,
        sequence: seq,
        log_time: time_ns,
        publish_time: time_ns,
    }
}

fn scene_json(r: &TickRecord) -> String {
    let ts = format!(
        r#"{{"sec":{},"nsec":{}}}"#,
        r.time_ns / 1_000_000_000,
        r.time_ns % 1_000_000_000
    );
    let mm = |v: f64| v * 1e-3;
    let mut spheres = Vec::new();
    let mut arrows = Vec::new();
    for i in 0..r.n_fingers() {
        let [x, y, z] = r.x_r.as_slice()[i];
        let (cr, cg) = if r.grasping.as_slice()[i] {
            (0.9, 0.3)
        } else {
            (0.3, 0.6)
        };
        spheres.push(format!(
            r#"{{"pose":{{"position":{{"x":{},"y":{},"z":{}}},"orientation":{{"x":0,"y":0,"z":0,"w":1}}}},"size":{{"x":0.02,"y":0.02,"z":0.02}},"color":{{"r":{cr},"g":{cg},"b":0.3,"a":0.8}}}}"#,
            mm(x), mm(y), mm(z)
        ));
        let [gx, gy, gz] = r.x_g.as_slice()[i];
        spheres.push(format!(
            r#"{{"pose":{{"position":{{"x":{},"y":{},"z":{}}},"orientation":{{"x":0,"y":0,"z":0,"w":1}}}},"size":{{"x":0.006,"y":0.006,"z":0.006}},"color":{{"r":0.1,"g":0.4,"b":1.0,"a":1.0}}}}"#,
            mm(gx), mm(gy), mm(gz)
        ));
        let n = r.normal.as_slice()[i];
        if r.in_contact.as_slice()[i] {
            // arrow along +x of its pose: orientation rotating x onto n
            let (ax, ay, az) = (0.0, -n[2], n[1]);
            let w = 1.0 + n[0];
            let norm = (ax * ax + ay * ay + az * az + w * w).sqrt().max(1e-9);
            arrows.push(format!(
                r#"{{"pose":{{"position":{{"x":{},"y":{},"z":{}}},"orientation":{{"x":{},"y":{},"z":{},"w":{}}}}},"shaft_length":0.015,"shaft_diameter":0.002,"head_length":0.005,"head_diameter":0.004,"color":{{"r":1,"g":0.8,"b":0.1,"a":1}}}}"#,
                mm(x), mm(y), mm(z), ax / norm, ay / norm, az / norm, w / norm
            ));
        }
    }
    let [ox, oy, oz] = r.object_position_mm;
    let q = r.object_quat_xyzw;
    let object = format!(
        r#"{{"pose":{{"position":{{"x":{},"y":{},"z":{}}},"orientation":{{"x":{},"y":{},"z":{},"w":{}}}}},"size":{{"x":0.03,"y":0.03,"z":0.1}},"bottom_scale":1,"top_scale":1,"color":{{"r":0.6,"g":0.6,"b":0.65,"a":0.6}}}}"#,
        mm(ox),
        mm(oy),
        mm(oz),
        q[0],
        q[1],
        q[2],
        q[3]
    );
    format!(
        r#"{{"deletions":[],"entities":[{{"timestamp":{ts},"frame_id":"palm","id":"dexlink-hand","lifetime":{{"sec":0,"nsec":0}},"frame_locked":false,"metadata":[],"arrows":[{}],"cubes":[],"spheres":[{}],"cylinders":[{object}],"lines":[],"triangles":[],"texts":[],"models":[]}}]}}"#,
        arrows.join(","),
        spheres.join(",")
    )
}
