//! The recording and the live view, off the control thread.
//!
//! The control thread pushes one [`TickRecord`] per tick into a bounded lock-free queue (the
//! Zenoh callbacks and the publisher push session notes, frames, events and statuses into
//! theirs); the recorder thread drains them and logs every message on the channels of one
//! Foxglove SDK context, whose sinks are the MCAP file (`--record`) and the Foxglove
//! WebSocket server (`--foxglove HOST:PORT`): the same channels, the same messages. A full
//! queue is counted (`dropped`), never silent, and never blocks the loop.
//!
//! One time base: every message's `log_time` (and its stamp) is the robot's wall clock, ns
//! since the Unix epoch: the station's start on the wall clock plus its monotonic time, so
//! a recording's ticks, scene and log share one timeline; the monotonic time stays inside
//! the records (`time_ns`).
//!
//! The file: zstd chunks, built whole in memory and written whole, at least once a second;
//! after a `kill -9` the file holds every chunk but the last second's, which a streaming
//! reader reads without an error and [`recover`] turns into a complete, indexed file.
//!
//! Channels (`foxglove.*` in protobuf, with their descriptors; `dexlink.*` in JSON with
//! JSON schemas that Foxglove's parser takes):
//! - `/dexlink/tick` `dexlink.Tick`: every field of the tick, 250 Hz;
//! - `/dexlink/scene` `foxglove.SceneUpdate`: object parts, fingertips, x_o, x_g, forces, 25 Hz;
//! - `/dexlink/tf` `foxglove.FrameTransforms`: palm → object, palm → fingertips, 50 Hz;
//! - `/dexlink/joints` `dexlink.JointState`: positions, commands, torques, 50 Hz;
//! - `/dexlink/log` `foxglove.Log`: the station's events;
//! - `/dexlink/status` `dexlink.StationStatus`: the published status, 10 Hz;
//! - `/dexlink/session` `dexlink.SessionNote`: what operator stations declared (calibrations);
//! - `/dexlink/frames` `dexlink.Frame`: every accepted operator frame as it arrived.

pub mod file;
pub mod recover;
pub mod view;

use anyhow::Context as _;
use crossbeam_queue::ArrayQueue;
use dexlink_view::at;
use serde::Serialize;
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
    /// Capture → arrival, operator clock corrected by the clock-sync offset, µs; absent
    /// where the offset is not known yet.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub latency_us: Option<f64>,
    /// Fingertips (palm frame, mm) and whether the glove had each (recorded for the first
    /// `n`, as `{x, y, z}` objects).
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
    /// Never blocks: a full queue drops the item and counts it (`dropped`).
    fn put<T>(&self, q: &ArrayQueue<T>, v: T) {
        if q.push(v).is_err() {
            self.stats.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// A tick, for `/dexlink/tick` and the views drawn from it.
    pub fn push(&self, r: TickRecord) {
        self.put(&self.queue, r);
    }

    /// A tick, waiting while the queue is full: for offline recordings (the lab's), which
    /// run faster than real time and must lose nothing. Never call it from a real-time loop.
    pub fn push_wait(&self, mut r: TickRecord) {
        while let Err(back) = self.queue.push(r) {
            r = back;
            std::thread::sleep(std::time::Duration::from_micros(200));
        }
    }

    /// An operator station's declaration, for `/dexlink/session`.
    pub fn note(&self, n: SessionNote) {
        self.put(&self.notes, n);
    }

    /// One of the station's events, for `/dexlink/log`.
    pub fn log(&self, r: dexlink_common::wire::LogRecord) {
        self.put(&self.logs, r);
    }

    /// An accepted operator frame, for `/dexlink/frames`.
    pub fn frame(&self, f: FrameNote) {
        self.put(&self.frames, f);
    }

    /// The station's status, for `/dexlink/status`.
    pub fn status(&self, s: dexlink_common::wire::StationStatus) {
        self.put(&self.statuses, s);
    }
}

const SESSION_SCHEMA: &str = r#"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"dexlink.SessionNote","type":"object","description":"What an operator station declared at the start of its session: kind 'calibration' holds its calibration file (TOML).","properties":{"time_ns":{"type":"integer","description":"robot wall clock, ns"},"operator":{"type":"string"},"kind":{"type":"string"},"text":{"type":"string"}},"required":["time_ns","operator","kind","text"]}"#;

const FRAME_SCHEMA: &str = r#"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"dexlink.Frame","type":"object","description":"One operator fingertip frame the robot station accepted, as it arrived (before the jitter buffer): arrival on the station clock (the ticks' time_ns) and this host's wall clock, capture on the operator's clock, ns; latency absent while the clock offset is unknown; positions in the palm frame, mm.","properties":{"arrival_ns":{"type":"integer"},"arrival_wall_ns":{"type":"integer"},"epoch":{"type":"integer"},"seq":{"type":"integer"},"capture_ns":{"type":"integer"},"latency_us":{"type":"number"},"position_mm":{"type":"array","items":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}}},"valid":{"type":"array","items":{"type":"boolean"}}},"required":["arrival_ns","arrival_wall_ns","epoch","seq","capture_ns","position_mm","valid"]}"#;

/// A frame's JSON form: positions as `{x, y, z}` objects, the fingers in use only.
fn frame_json(f: &FrameNote) -> serde_json::Value {
    let n = f.n.min(dexlink_common::MAX_FINGERS);
    let mut v = serde_json::json!({
        "arrival_ns": f.arrival_ns,
        "arrival_wall_ns": f.arrival_wall_ns,
        "epoch": f.epoch,
        "seq": f.seq,
        "capture_ns": f.capture_ns,
        "position_mm": f.position_mm[..n].iter().map(|p| serde_json::json!({"x": p[0], "y": p[1], "z": p[2]})).collect::<Vec<_>>(),
        "valid": &f.valid[..n],
    });
    if let Some(l) = f.latency_us {
        v["latency_us"] = l.into();
    }
    v
}

/// What the recorder writes to and serves.
#[derive(Clone, Debug)]
pub struct RecorderConfig {
    /// The MCAP file to write (`--record`), if any.
    pub path: Option<std::path::PathBuf>,
    /// Serve the channels over Foxglove's WebSocket protocol on `HOST:PORT` (`--foxglove`).
    pub live: Option<std::net::SocketAddr>,
    /// The wall clock at station time 0 (ns since the epoch): `log_time = wall0_ns + time_ns`.
    pub wall0_ns: u64,
    /// What the scene draws.
    pub model: view::SceneModel,
}

/// The running recorder: its sink, the port its live view listens on, and its thread.
#[derive(Debug)]
pub struct Recorder {
    pub sink: RecordSink,
    /// The live view's port (the one asked for, or the one the OS chose for port 0).
    pub live_port: Option<u16>,
    handle: std::thread::JoinHandle<anyhow::Result<u64>>,
}

impl Recorder {
    /// Wait for the thread (it ends, finishing the file, once stopped and drained); the
    /// number of ticks recorded.
    pub fn join(self) -> anyhow::Result<u64> {
        self.handle
            .join()
            .map_err(|_| anyhow::anyhow!("the recorder panicked"))?
    }
}

/// Chunks are closed at this size or after a second, whichever comes first.
const CHUNK_BYTES: u64 = 512 << 10;

/// The file's MCAP writer options: zstd chunks, each built in memory and written whole
/// (`disable_seeking`), so the file never holds a chunk with a placeholder length.
pub fn write_options() -> mcap::WriteOptions {
    mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        // zstd 9: 12 % smaller than its default 3 on a recording of `run`, well under a
        // millisecond of the recorder thread's time per tick
        .compression_level(9)
        // on the recorder thread itself: no zstd worker threads (its default is one per
        // physical CPU, competing with the control loop's CPU on a small machine)
        .compression_threads(0)
        .chunk_size(Some(CHUNK_BYTES))
        .disable_seeking(true)
        .profile("dexlink")
        .library(concat!("dexlink-robot-station ", env!("CARGO_PKG_VERSION")))
}

type FileSink = mcap::write::NoSeek<file::TailFile>;

/// The channels of one context.
struct Channels {
    tick: Arc<foxglove::RawChannel>,
    scene: foxglove::Channel<foxglove::messages::SceneUpdate>,
    tf: foxglove::Channel<foxglove::messages::FrameTransforms>,
    joints: Arc<foxglove::RawChannel>,
    log: foxglove::Channel<foxglove::messages::Log>,
    status: Arc<foxglove::RawChannel>,
    session: Arc<foxglove::RawChannel>,
    frames: Arc<foxglove::RawChannel>,
}

impl Channels {
    fn new(ctx: &Arc<foxglove::Context>) -> anyhow::Result<Channels> {
        let json = |topic: &str, name: &str, schema: &str| {
            dexlink_view::json_channel(ctx, topic, name, schema)
        };
        Ok(Channels {
            tick: json(
                "/dexlink/tick",
                "dexlink.Tick",
                &dexlink_common::record::tick_schema(),
            )?,
            scene: ctx.channel_builder("/dexlink/scene").build(),
            tf: ctx.channel_builder("/dexlink/tf").build(),
            joints: json(
                "/dexlink/joints",
                "dexlink.JointState",
                view::JOINT_STATE_SCHEMA,
            )?,
            log: ctx.channel_builder("/dexlink/log").build(),
            status: json(
                "/dexlink/status",
                "dexlink.StationStatus",
                dexlink_view::STATUS_SCHEMA,
            )?,
            session: json("/dexlink/session", "dexlink.SessionNote", SESSION_SCHEMA)?,
            frames: json("/dexlink/frames", "dexlink.Frame", FRAME_SCHEMA)?,
        })
    }
}

/// Start the recorder thread. The file is created and the live view bound before it
/// returns (so a path that cannot be written or a port in use fails the start, not the
/// run); the thread ends, finishing the file, when `stop` is set and the queues are drained.
pub fn start(cfg: RecorderConfig, stop: Arc<AtomicBool>) -> anyhow::Result<Recorder> {
    let ctx = foxglove::Context::new();
    let mcap = match &cfg.path {
        Some(path) => {
            let file = std::fs::File::create(path)
                .with_context(|| format!("creating {}", path.display()))?;
            let w: FileSink = mcap::write::NoSeek::new(file::TailFile::new(file));
            Some(
                foxglove::McapWriter::with_options(write_options())
                    .context(&ctx)
                    .create(w)
                    .with_context(|| format!("starting the MCAP file {}", path.display()))?,
            )
        }
        None => None,
    };
    let live = match cfg.live {
        Some(addr) => Some(dexlink_view::Live::serve(
            &ctx,
            addr,
            "dexlink robot station",
        )?),
        None => None,
    };
    let live_port = live.as_ref().map(dexlink_view::Live::port);
    let ch = Channels::new(&ctx)?;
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
    let queues = Queues {
        ticks: queue,
        notes,
        logs,
        statuses,
        frames,
    };
    let (wall0, model) = (cfg.wall0_ns, cfg.model);
    let handle = std::thread::Builder::new()
        .name("dexlink-recorder".into())
        .spawn(move || -> anyhow::Result<u64> {
            // the channels log through the context while it lives: this thread holds it
            let _ctx = ctx;
            let n = record(&queues, &ch, &stats, wall0, &model, mcap.as_ref(), &stop)?;
            if let Some(m) = mcap {
                m.close()?.into_inner().finish()?;
            }
            if let Some(l) = live {
                l.stop();
            }
            Ok(n)
        })?;
    Ok(Recorder {
        sink,
        live_port,
        handle,
    })
}

/// The recorder thread's inputs.
struct Queues {
    ticks: Arc<ArrayQueue<TickRecord>>,
    notes: Arc<ArrayQueue<SessionNote>>,
    logs: Arc<ArrayQueue<dexlink_common::wire::LogRecord>>,
    statuses: Arc<ArrayQueue<dexlink_common::wire::StationStatus>>,
    frames: Arc<ArrayQueue<FrameNote>>,
}

impl Queues {
    fn is_empty(&self) -> bool {
        self.ticks.is_empty()
            && self.notes.is_empty()
            && self.logs.is_empty()
            && self.statuses.is_empty()
            && self.frames.is_empty()
    }
}

/// Drain the queues onto the channels until stopped and drained, flushing the file once a
/// second; the number of ticks recorded.
fn record(
    q: &Queues,
    ch: &Channels,
    stats: &RecorderStats,
    wall0: u64,
    model: &view::SceneModel,
    mcap: Option<&foxglove::McapWriterHandle<FileSink>>,
    stop: &AtomicBool,
) -> anyhow::Result<u64> {
    let mut last_flush = Instant::now();
    let mut n = 0u64;
    let mut buf = Vec::with_capacity(4096);
    let mut json = |c: &foxglove::RawChannel, v: &dyn erased::Json, t: u64| -> anyhow::Result<()> {
        buf.clear();
        v.write(&mut buf)?;
        c.log_with_meta(&buf, at(t));
        Ok(())
    };
    loop {
        let mut got = false;
        while let Some(note) = q.notes.pop() {
            got = true;
            json(&ch.session, &note, note.time_ns)?;
        }
        while let Some(r) = q.logs.pop() {
            got = true;
            ch.log.log_with_meta(&dexlink_view::log(&r), at(r.time_ns));
        }
        while let Some(st) = q.statuses.pop() {
            got = true;
            json(
                &ch.status,
                &dexlink_view::status_json(&st)?,
                wall0 + st.time_ns,
            )?;
        }
        while let Some(f) = q.frames.pop() {
            got = true;
            json(&ch.frames, &frame_json(&f), wall0 + f.arrival_ns)?;
        }
        while let Some(mut r) = q.ticks.pop() {
            got = true;
            let t = wall0 + r.time_ns;
            r.wall_ns = t;
            json(&ch.tick, &r, t)?;
            if r.tick % 5 == 0 {
                ch.tf.log_with_meta(&view::transforms(&r, model, t), at(t));
                json(&ch.joints, &view::joints(&r, model, t), t)?;
            }
            if r.tick % 10 == 0 {
                ch.scene.log_with_meta(&view::scene(&r, model, t), at(t));
            }
            n += 1;
            stats.written.fetch_add(1, Ordering::Relaxed);
        }
        if last_flush.elapsed() >= Duration::from_secs(1) {
            if let Some(m) = mcap {
                m.flush()?;
            }
            last_flush = Instant::now();
        }
        if !got {
            if stop.load(Ordering::Acquire) && q.is_empty() {
                return Ok(n);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

/// Serialize any record into a reused buffer without naming its type.
mod erased {
    pub trait Json {
        fn write(&self, out: &mut Vec<u8>) -> serde_json::Result<()>;
    }
    impl<T: serde::Serialize> Json for T {
        fn write(&self, out: &mut Vec<u8>) -> serde_json::Result<()> {
            serde_json::to_writer(out, self)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The JSON schemas' properties are the fields the records write, and every one is a
    /// shape Foxglove's JSON-schema parser takes (see `dexlink_common::record`'s test).
    fn same_keys(schema: &str, sample: &serde_json::Value) {
        let s: serde_json::Value = serde_json::from_str(schema).unwrap();
        let mut declared: Vec<&String> = s["properties"].as_object().unwrap().keys().collect();
        let mut written: Vec<&String> = sample.as_object().unwrap().keys().collect();
        declared.sort();
        written.sort();
        assert_eq!(declared, written, "{}", s["title"]);
        for (k, p) in s["properties"].as_object().unwrap() {
            assert!(p["type"].is_string(), "{k}: one type");
            if p["type"] == "array" {
                assert!(
                    p["items"]["type"].is_string() && p["items"]["type"] != "array",
                    "{k}"
                );
            }
        }
    }

    #[test]
    fn every_json_channels_schema_describes_what_it_carries() {
        let note = SessionNote {
            time_ns: 1,
            operator: "alice".into(),
            kind: "calibration",
            text: "x".into(),
        };
        same_keys(SESSION_SCHEMA, &serde_json::to_value(&note).unwrap());
        let mut f = FrameNote {
            arrival_ns: 1,
            arrival_wall_ns: 2,
            epoch: 3,
            seq: 4,
            capture_ns: 5,
            latency_us: Some(6.0),
            position_mm: [[1.0, 2.0, 3.0]; dexlink_common::MAX_FINGERS],
            valid: [true; dexlink_common::MAX_FINGERS],
            n: 3,
        };
        let j = frame_json(&f);
        same_keys(FRAME_SCHEMA, &j);
        assert_eq!(j["position_mm"].as_array().unwrap().len(), 3);
        assert_eq!(j["position_mm"][2]["z"], 3.0);
        f.latency_us = None;
        assert!(
            frame_json(&f).get("latency_us").is_none(),
            "unknown latency left out"
        );
        let m = view::SceneModel::new(
            &dexlink_sim::ObjectSpec::load("screwdriver").unwrap(),
            &dexlink_common::HandModel::default_hand(),
        );
        let js = view::joints(&TickRecord::empty(3), &m, 7);
        same_keys(
            view::JOINT_STATE_SCHEMA,
            &serde_json::to_value(&js).unwrap(),
        );
    }
}
