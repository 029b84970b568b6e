//! Glove sources.
//!
//! ## CSV format (replay)
//! ```text
//! # comment lines start with '#'
//! t_s,th_x,th_y,th_z,in_x,in_y,in_z,mi_x,mi_y,mi_z
//! 0.000,-13.2,0.0,-55.0,...
//! ```
//! One row per glove frame: time in seconds from the start (strictly increasing), then the
//! fingertip positions of thumb, index and middle in the robot hand (palm) frame, mm, after
//! retargeting and calibration. An empty cell marks a finger the glove lost in that frame.
//!
//! Or, with this header, the operator's finger **joint angles** in degrees (abduction, MCP
//! flexion, PIP flexion per finger; the DIP follows the PIP by the hand model's ratio):
//! ```text
//! t_s,th_abd,th_mcp,th_pip,in_abd,in_mcp,in_pip,mi_abd,mi_mcp,mi_pip
//! ```
//! They become fingertip positions through the *operator hand model* (a hand TOML, the
//! format of `common/assets/default_hand.toml`; by default that bundled human hand): the
//! forward kinematics of the operator's own fingers, in the frame the calibration then maps
//! into the robot hand. Angles outside the model's joint limits by more than
//! [`JOINT_MARGIN_DEG`] are refused; within that margin they are clamped to the limits.

//!
//! ## UDP datagram format (live bridge)
//! An external glove SDK process (e.g. a MANUS SDK bridge) sends one UDP datagram per glove
//! frame to the operator station (`operator-station live --udp ADDR`). A datagram is one
//! line of ASCII, fields separated by single spaces, at most [`MAX_DATAGRAM`] bytes:
//! ```text
//! DXG1 <seq> <t_s> <n> <x y z> × n
//! DXG1 42 12.345 3 -13.2 0.0 -55.0 38.1 11.0 -55.0 - - -
//! ```
//! The joint-angle variant carries the operator's finger joint angles instead, degrees
//! (abduction, MCP, PIP per finger), turned into fingertips by the operator hand model (as
//! the joint-angle CSV, limits and margin alike):
//! ```text
//! DXQ1 <seq> <t_s> <n> <abd mcp pip> × n
//! ```
//! `DXG1` names the format and its version (anything else is refused); `seq` is the
//! bridge's frame counter (u64, increasing; a repeated or older one is dropped as a
//! duplicate or a reordered frame); `t_s` is the bridge's capture time in seconds
//! (increasing; only differences are used); `n` is the number of fingers, 1 to 5, in the
//! hand's order (thumb, index, middle, ring, little); then one fingertip position per finger
//! in the robot hand (palm) frame, mm, after the bridge's retargeting and calibration, or
//! `- - -` for a finger the glove lost in this frame. Numbers must be finite and within
//! [`MAX_ABS_MM`] of the palm. Every refused datagram is counted by reason
//! ([`UdpStats`]) and the stream goes on.

use dexlink_common::{FingerId, HandModel, MAX_FINGERS, Vec3};
use std::net::{ToSocketAddrs, UdpSocket};
use std::time::{Duration, Instant};

/// One glove frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GloveFrame {
    pub t_s: f64,
    pub n: usize,
    pub pos: [Vec3; MAX_FINGERS],
    pub valid: [bool; MAX_FINGERS],
}

/// Anything that yields glove frames in time order.
pub trait GloveSource: Send {
    /// The next frame, or `None` at the end of the stream.
    fn next_frame(&mut self) -> Option<GloveFrame>;
}

/// Why a CSV recording was refused.
#[derive(Debug, thiserror::Error)]
pub enum CsvError {
    #[error("line {line}: {what}")]
    Bad { line: usize, what: String },
    #[error("the recording has no frames")]
    Empty,
}

/// Replay of a CSV recording.
#[derive(Clone, Debug)]
pub struct CsvReplay {
    frames: Vec<GloveFrame>,
    next: usize,
}

/// Positions farther than this from the palm are refused, mm.
pub const MAX_ABS_MM: f64 = 500.0;

/// Joint angles this far outside the operator hand model's limits are refused (closer ones
/// are clamped), deg.
pub const JOINT_MARGIN_DEG: f64 = 5.0;

/// Fingertip of finger `k` of the operator hand model `hand` at joint angles `deg`
/// (abduction, MCP, PIP, degrees): refused beyond the limits by more than
/// [`JOINT_MARGIN_DEG`], clamped within that margin.
pub fn joint_angles_to_tip(hand: &HandModel, k: usize, deg: [f64; 3]) -> Result<Vec3, String> {
    let f = FingerId::new(k)
        .filter(|f| f.index() < hand.n_fingers())
        .ok_or_else(|| format!("finger {k} is not in the operator hand model"))?;
    let model = hand.finger(f);
    let mut q = [0.0; 3];
    for j in 0..3 {
        let [lo, hi] = model.limits[j];
        let m = JOINT_MARGIN_DEG.to_radians();
        let a = deg[j].to_radians();
        if !(a.is_finite() && a >= lo - m && a <= hi + m) {
            return Err(format!(
                "finger {k} joint {j} = {} deg is outside the operator hand's limits {:.0}..{:.0} deg",
                deg[j],
                lo.to_degrees(),
                hi.to_degrees()
            ));
        }
        q[j] = a.clamp(lo, hi);
    }
    Ok(model.fk(&q))
}

/// What the columns of a CSV recording hold.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CsvKind {
    /// Fingertip positions, palm frame, mm.
    Positions,
    /// Operator joint angles, deg, through the operator hand model.
    JointAngles,
}

impl CsvReplay {
    /// Parse a recording; joint angles go through the bundled default (human) hand model.
    pub fn parse(text: &str) -> Result<CsvReplay, CsvError> {
        CsvReplay::parse_with_hand(text, &HandModel::default_hand())
    }

    /// Parse a recording; joint angles go through the operator hand model `hand` (its first
    /// three fingers: thumb, index, middle).
    pub fn parse_with_hand(text: &str, hand: &HandModel) -> Result<CsvReplay, CsvError> {
        let mut kind = CsvKind::Positions;
        let mut frames: Vec<GloveFrame> = Vec::new();
        let mut header_seen = false;
        for (i, raw) in text.lines().enumerate() {
            let line = i + 1;
            let l = raw.trim();
            if l.is_empty() || l.starts_with('#') {
                continue;
            }
            if !header_seen {
                kind = if l.starts_with("t_s,th_x,") {
                    CsvKind::Positions
                } else if l.starts_with("t_s,th_abd,") {
                    CsvKind::JointAngles
                } else {
                    return Err(CsvError::Bad {
                        line,
                        what: "expected the header t_s,th_x,th_y,th_z,... (fingertips) or \
                               t_s,th_abd,th_mcp,th_pip,... (joint angles)"
                            .into(),
                    });
                };
                if kind == CsvKind::JointAngles && hand.n_fingers() < 3 {
                    return Err(CsvError::Bad {
                        line,
                        what: "joint angles need an operator hand model with 3 fingers".into(),
                    });
                }
                header_seen = true;
                continue;
            }
            let cells: Vec<&str> = l.split(',').collect();
            if cells.len() != 10 {
                return Err(CsvError::Bad {
                    line,
                    what: format!("{} cells, expected 10", cells.len()),
                });
            }
            let t_s: f64 = cells[0].trim().parse().map_err(|_| CsvError::Bad {
                line,
                what: "time is not a number".into(),
            })?;
            if !t_s.is_finite() || frames.last().is_some_and(|f| f.t_s >= t_s) {
                return Err(CsvError::Bad {
                    line,
                    what: "times must be finite and strictly increasing".into(),
                });
            }
            let mut f = GloveFrame {
                t_s,
                n: 3,
                pos: [Vec3::zeros(); MAX_FINGERS],
                valid: [false; MAX_FINGERS],
            };
            for k in 0..3 {
                let c = &cells[1 + 3 * k..4 + 3 * k];
                if c.iter().all(|s| s.trim().is_empty()) {
                    continue;
                }
                let mut v = [0.0f64; 3];
                for (j, s) in c.iter().enumerate() {
                    v[j] = s.trim().parse().map_err(|_| CsvError::Bad {
                        line,
                        what: format!("finger {k} axis {j} is not a number"),
                    })?;
                    if kind == CsvKind::JointAngles {
                        continue;
                    }
                    if !v[j].is_finite() || v[j].abs() > MAX_ABS_MM {
                        return Err(CsvError::Bad {
                            line,
                            what: format!(
                                "finger {k} axis {j} = {} is not a plausible position in mm",
                                v[j]
                            ),
                        });
                    }
                }
                f.pos[k] = match kind {
                    CsvKind::Positions => Vec3::from(v),
                    CsvKind::JointAngles => joint_angles_to_tip(hand, k, v)
                        .map_err(|what| CsvError::Bad { line, what })?,
                };
                f.valid[k] = true;
            }
            frames.push(f);
        }
        if frames.is_empty() {
            return Err(CsvError::Empty);
        }
        Ok(CsvReplay { frames, next: 0 })
    }

    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    pub fn duration_s(&self) -> f64 {
        self.frames.last().map(|f| f.t_s).unwrap_or(0.0)
    }
}

impl GloveSource for CsvReplay {
    fn next_frame(&mut self) -> Option<GloveFrame> {
        let f = self.frames.get(self.next).copied();
        self.next += 1;
        f
    }
}

/// Why a dexlink MCAP recording could not be replayed.
#[derive(Debug, thiserror::Error)]
pub enum McapError {
    #[error("not a readable MCAP file: {0}")]
    Mcap(String),
    #[error("no /dexlink/tick record was followed (LIVE): nothing to replay")]
    NothingLive,
    #[error("tick record {0}: {1}")]
    Bad(usize, String),
}

/// Magic bytes an MCAP file starts with.
pub const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

impl CsvReplay {
    /// Replay of a dexlink robot station's own MCAP recording: the operator command the
    /// robot played out (`x_o_played` of every `/dexlink/tick` record, 250 Hz, after its
    /// jitter buffer), from its first to its last LIVE tick, resampled at 100 Hz by linear
    /// interpolation. It is the stream as that robot followed it: the original session's
    /// network jitter is already removed. Validated like a CSV (finite, within
    /// [`MAX_ABS_MM`]); a file cut short by a kill replays up to its last readable record.
    pub fn from_mcap(bytes: &[u8]) -> Result<CsvReplay, McapError> {
        use dexlink_common::record::TickRecord;
        use dexlink_common::wire::Staleness;
        let stream = mcap::MessageStream::new(bytes).map_err(|e| McapError::Mcap(e.to_string()))?;
        let mut ticks: Vec<(f64, bool, [Option<Vec3>; 3])> = Vec::new();
        for (k, m) in stream.enumerate() {
            let Ok(m) = m else { break };
            if m.channel.topic != "/dexlink/tick" {
                continue;
            }
            let r: TickRecord = serde_json::from_slice(&m.data)
                .map_err(|e| McapError::Bad(k, format!("not a dexlink tick record: {e}")))?;
            let t = r.time_ns as f64 * 1e-9;
            let mut pos = [None; 3];
            for (i, p) in pos.iter_mut().enumerate() {
                if let Some(xyz) = r.x_o_played.as_slice().get(i) {
                    let q = Vec3::from(*xyz);
                    if !q.iter().all(|c| c.is_finite() && c.abs() <= MAX_ABS_MM) {
                        return Err(McapError::Bad(k, format!("finger {i} at {q:?}")));
                    }
                    *p = Some(q);
                }
            }
            if ticks.last().is_some_and(|l| l.0 >= t) {
                return Err(McapError::Bad(k, "time going backwards".into()));
            }
            ticks.push((t, r.staleness == Staleness::Live, pos));
        }
        let first = ticks
            .iter()
            .position(|t| t.1)
            .ok_or(McapError::NothingLive)?;
        let last = ticks
            .iter()
            .rposition(|t| t.1)
            .ok_or(McapError::NothingLive)?;
        let ticks = &ticks[first..=last];
        let times: Vec<f64> = ticks.iter().map(|t| t.0).collect();
        let mut frames = Vec::new();
        for g in dexlink_common::resample::uniform(&times, times[0], 0.01) {
            let (a, b) = (&ticks[g.a], &ticks[g.b]);
            let mut f = GloveFrame {
                t_s: g.k as f64 * 0.01,
                n: 3,
                pos: [Vec3::zeros(); MAX_FINGERS],
                valid: [false; MAX_FINGERS],
            };
            for i in 0..3 {
                if let (Some(p), Some(q)) = (a.2[i], b.2[i]) {
                    f.pos[i] = p + (q - p) * g.w;
                    f.valid[i] = true;
                }
            }
            frames.push(f);
        }
        Ok(CsvReplay { frames, next: 0 })
    }

    /// A recording of either kind, told apart by its first bytes: dexlink's MCAP, or the CSV
    /// (fingertips or joint angles through `hand`).
    pub fn load(bytes: &[u8], hand: &HandModel) -> anyhow::Result<CsvReplay> {
        if bytes.starts_with(MCAP_MAGIC) {
            Ok(CsvReplay::from_mcap(bytes)?)
        } else {
            let text = std::str::from_utf8(bytes)
                .map_err(|_| anyhow::anyhow!("neither an MCAP file nor a UTF-8 CSV"))?;
            Ok(CsvReplay::parse_with_hand(text, hand)?)
        }
    }

    /// The frames, in order.
    pub fn frames(&self) -> &[GloveFrame] {
        &self.frames
    }
}

/// Largest datagram accepted, bytes.
pub const MAX_DATAGRAM: usize = 512;

/// Why a datagram was refused.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum DatagramError {
    #[error("datagram of {0} bytes, more than {MAX_DATAGRAM}")]
    TooLong(usize),
    #[error("not ASCII text")]
    NotText,
    #[error("unknown format or version {0:?} (this station reads DXG1)")]
    Version(String),
    #[error("{0}")]
    Malformed(String),
    #[error("a position is not finite or farther than {MAX_ABS_MM} mm from the palm")]
    OutOfRange,
}

/// Parse one datagram: `(seq, t_s, frame)`; the frame's `t_s` is the bridge's.
pub fn parse_datagram(bytes: &[u8]) -> Result<(u64, GloveFrame), DatagramError> {
    static DEFAULT_HAND: std::sync::OnceLock<HandModel> = std::sync::OnceLock::new();
    parse_datagram_with(bytes, DEFAULT_HAND.get_or_init(HandModel::default_hand))
}

/// [`parse_datagram`] with the operator hand model `hand` for `DXQ1` (joint angles).
pub fn parse_datagram_with(
    bytes: &[u8],
    hand: &HandModel,
) -> Result<(u64, GloveFrame), DatagramError> {
    if bytes.len() > MAX_DATAGRAM {
        return Err(DatagramError::TooLong(bytes.len()));
    }
    let text = std::str::from_utf8(bytes)
        .ok()
        .filter(|t| t.is_ascii())
        .ok_or(DatagramError::NotText)?;
    let mut it = text.trim_end_matches(['\n', '\r']).split(' ');
    let magic = it.next().unwrap_or("");
    let joints = match magic {
        "DXG1" => false,
        "DXQ1" => true,
        _ => return Err(DatagramError::Version(magic.chars().take(16).collect())),
    };
    let bad = |w: &str| DatagramError::Malformed(w.to_string());
    let seq: u64 = it
        .next()
        .and_then(|v| v.parse().ok())
        .ok_or_else(|| bad("seq is not an unsigned integer"))?;
    let t_s: f64 = it
        .next()
        .and_then(|v| v.parse().ok())
        .filter(|v: &f64| v.is_finite())
        .ok_or_else(|| bad("t_s is not a finite number"))?;
    let n: usize = it
        .next()
        .and_then(|v| v.parse().ok())
        .filter(|n| (1..=MAX_FINGERS).contains(n))
        .ok_or_else(|| bad("n is not a finger count from 1 to 5"))?;
    let mut frame = GloveFrame {
        t_s,
        n,
        pos: [Vec3::zeros(); MAX_FINGERS],
        valid: [false; MAX_FINGERS],
    };
    for k in 0..n {
        let cells: Vec<&str> = (0..3).filter_map(|_| it.next()).collect();
        if cells.len() != 3 {
            return Err(bad("fewer positions than n fingers"));
        }
        if cells.iter().all(|c| *c == "-") {
            continue;
        }
        let mut v = [0.0f64; 3];
        for (a, c) in cells.iter().enumerate() {
            v[a] = c.parse().map_err(|_| bad("a coordinate is not a number"))?;
        }
        frame.pos[k] = if joints {
            joint_angles_to_tip(hand, k, v).map_err(|_| DatagramError::OutOfRange)?
        } else {
            if !v.iter().all(|x| x.is_finite() && x.abs() <= MAX_ABS_MM) {
                return Err(DatagramError::OutOfRange);
            }
            Vec3::from(v)
        };
        frame.valid[k] = true;
    }
    if it.next().is_some() {
        return Err(bad("more fields than n fingers"));
    }
    Ok((seq, frame))
}

/// Datagram counters of a live bridge.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct UdpStats {
    pub accepted: u64,
    /// Unknown format or version.
    pub version: u64,
    /// Too long, not text, malformed, out of range.
    pub malformed: u64,
    /// Sequence number not above the last accepted one (duplicate or reordered), or time
    /// not after it.
    pub stale: u64,
}

/// Live glove frames from a bridge process over UDP (format above). `next_frame` waits for
/// the next valid datagram and ends the stream (`None`) when none has come for the idle
/// timeout: the bridge is gone, the robot's staleness handling takes it from there.
#[derive(Debug)]
pub struct UdpGlove {
    socket: UdpSocket,
    idle_timeout: Duration,
    /// The stream's time base: the bridge's time at its start, and when that was here.
    /// Every datagram is judged against it, so no run of datagrams can ratchet it ahead.
    anchor: Option<(f64, Instant)>,
    /// The last accepted datagram's sequence number and time.
    last: Option<(u64, f64)>,
    /// Consecutive refused datagrams that agree with each other: how many, the last one's
    /// sequence number and time, and when it came.
    run: (u32, u64, f64, Instant),
    hand: HandModel,
    pub stats: UdpStats,
}

/// A datagram whose sequence number is more than this ahead of the last accepted one is a
/// jump, refused (100 s of datagrams lost at 100 Hz; one with `seq = 2^64 - 1` would make
/// every later datagram stale).
pub const MAX_SEQ_JUMP: u64 = 10_000;
/// A datagram whose time runs more than this ahead of the stream's time base, beyond the
/// time that really passed here, s, is a jump, refused (one with `t_s = 1e300` would stall
/// the publisher for ever; many of 0.99 s each once stalled it past its idle timeout).
pub const MAX_TIME_LEAD_S: f64 = 1.0;
/// Consecutive refused datagrams agreeing with each other (each a little ahead of the one
/// before, in sequence and time) after which the stream follows them: the bridge restarted,
/// or a datagram that was accepted had jumped (50 ms of a 100 Hz bridge).
pub const RESYNC_DATAGRAMS: u32 = 5;

impl UdpGlove {
    pub fn bind(addr: impl ToSocketAddrs, idle_timeout: Duration) -> std::io::Result<UdpGlove> {
        let socket = UdpSocket::bind(addr)?;
        Ok(UdpGlove {
            socket,
            idle_timeout,
            anchor: None,
            last: None,
            run: (0, 0, 0.0, Instant::now()),
            hand: HandModel::default_hand(),
            stats: UdpStats::default(),
        })
    }

    /// Use `hand` as the operator hand model for `DXQ1` (joint-angle) datagrams.
    pub fn with_hand(mut self, hand: HandModel) -> UdpGlove {
        self.hand = hand;
        self
    }

    pub fn local_addr(&self) -> std::io::Result<std::net::SocketAddr> {
        self.socket.local_addr()
    }

    fn refuse(&mut self, e: &DatagramError) {
        let c = match e {
            DatagramError::Version(_) => &mut self.stats.version,
            _ => &mut self.stats.malformed,
        };
        *c += 1;
        // a clear line for the first refusals, then one per hundred
        let total = self.stats.version + self.stats.malformed;
        if total <= 5 || total.is_multiple_of(100) {
            eprintln!("glove bridge: datagram refused ({total} so far): {e}");
        }
    }
}

impl GloveSource for UdpGlove {
    fn next_frame(&mut self) -> Option<GloveFrame> {
        let mut buf = [0u8; MAX_DATAGRAM + 1];
        let deadline = Instant::now() + self.idle_timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                eprintln!(
                    "glove bridge: no valid datagram for {:.1} s, ending the stream",
                    self.idle_timeout.as_secs_f64()
                );
                return None;
            }
            if self.socket.set_read_timeout(Some(left)).is_err() {
                return None;
            }
            let len = match self.socket.recv(&mut buf) {
                Ok(len) => len,
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    continue;
                }
                Err(e) => {
                    eprintln!("glove bridge: socket error, ending the stream: {e}");
                    return None;
                }
            };
            match parse_datagram_with(&buf[..len], &self.hand) {
                Err(e) => self.refuse(&e),
                Ok((seq, mut f)) => {
                    if let Some(why) = self.misfit(seq, f.t_s)
                        && !self.resync(seq, f.t_s)
                    {
                        match why {
                            Misfit::Stale => self.stats.stale += 1,
                            Misfit::Jump => self.refuse(&DatagramError::Malformed(format!(
                                "seq {seq} or t_s {} jumps ahead of the stream ({:?})",
                                f.t_s, self.last
                            ))),
                        }
                        continue;
                    }
                    self.run.0 = 0;
                    self.last = Some((seq, f.t_s));
                    let (t0, _) = *self.anchor.get_or_insert((f.t_s, Instant::now()));
                    f.t_s -= t0;
                    self.stats.accepted += 1;
                    return Some(f);
                }
            }
        }
    }
}

/// Why a datagram does not fit the stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Misfit {
    /// Not after the last accepted one, in sequence or time.
    Stale,
    /// Too far ahead of it in sequence, or of the time base in time.
    Jump,
}

impl UdpGlove {
    fn misfit(&self, seq: u64, t_s: f64) -> Option<Misfit> {
        let (Some((s, t)), Some((t0, start))) = (self.last, self.anchor) else {
            return None;
        };
        if seq <= s || t_s <= t {
            return Some(Misfit::Stale);
        }
        let lead = (t_s - t0) - start.elapsed().as_secs_f64();
        (seq - s > MAX_SEQ_JUMP || !(lead <= MAX_TIME_LEAD_S)).then_some(Misfit::Jump)
    }

    /// A refused datagram: whether it ends a run of [`RESYNC_DATAGRAMS`] that agree, after
    /// which the stream follows them (its time base moved so that its time goes on).
    fn resync(&mut self, seq: u64, t_s: f64) -> bool {
        let now = Instant::now();
        let (n, s, t, at) = self.run;
        let agrees = n > 0
            && seq > s
            && seq - s <= MAX_SEQ_JUMP
            && t_s > t
            && (t_s - t) - now.duration_since(at).as_secs_f64() <= MAX_TIME_LEAD_S;
        self.run = (if agrees { n + 1 } else { 1 }, seq, t_s, now);
        if self.run.0 < RESYNC_DATAGRAMS {
            return false;
        }
        // the output's time goes on from where it is (never back): t_s maps to the time
        // since the start
        let last_out = match (self.last, self.anchor) {
            (Some((_, t)), Some((t0, _))) => t - t0,
            _ => 0.0,
        };
        if let Some((t0, start)) = &mut self.anchor {
            *t0 = t_s - start.elapsed().as_secs_f64().max(last_out + 1e-3);
        }
        eprintln!("glove bridge: the stream restarted or jumped; following it from seq {seq}");
        true
    }
}

/// Write frames as the CSV format above.
pub fn to_csv(frames: &[GloveFrame], comment: &str) -> String {
    let mut s = String::new();
    for l in comment.lines() {
        s.push_str("# ");
        s.push_str(l);
        s.push('\n');
    }
    s.push_str("t_s,th_x,th_y,th_z,in_x,in_y,in_z,mi_x,mi_y,mi_z\n");
    for f in frames {
        s.push_str(&format!("{:.3}", f.t_s));
        for k in 0..3 {
            if f.valid[k] {
                s.push_str(&format!(
                    ",{:.4},{:.4},{:.4}",
                    f.pos[k].x, f.pos[k].y, f.pos[k].z
                ));
            } else {
                s.push_str(",,,");
            }
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_refusals() {
        let f = GloveFrame {
            t_s: 0.0,
            n: 3,
            pos: [Vec3::new(1.0, 2.0, 3.0); MAX_FINGERS],
            valid: [true; MAX_FINGERS],
        };
        let mut g = f;
        g.t_s = 0.01;
        g.valid[1] = false;
        let text = to_csv(&[f, g], "test");
        let mut r = CsvReplay::parse(&text).unwrap();
        assert_eq!(r.len(), 2);
        assert_eq!(r.next_frame().unwrap().pos[0], Vec3::new(1.0, 2.0, 3.0));
        assert!(!r.next_frame().unwrap().valid[1]);
        assert!(r.next_frame().is_none());
        assert!(matches!(
            CsvReplay::parse("t_s,th_x,th_y,th_z\n"),
            Err(CsvError::Empty)
        ));
        assert!(matches!(
            CsvReplay::parse("t_s,a\n"),
            Err(CsvError::Bad { line: 1, .. })
        ));
        assert!(CsvReplay::parse("nonsense\n1,2").is_err());
        let bad = text.replace("1.0000,2.0000,3.0000", "1e9,2,3");
        assert!(matches!(CsvReplay::parse(&bad), Err(CsvError::Bad { .. })));
        let nan = text.replacen("1.0000", "NaN", 1);
        assert!(CsvReplay::parse(&nan).is_err());
        let back = format!("{text}0.005,1,1,1,1,1,1,1,1,1\n");
        assert!(CsvReplay::parse(&back).is_err(), "time going backwards");
    }

    #[test]
    fn joint_angles_go_through_the_operator_hand_model() {
        let hand = HandModel::default_hand();
        let q = [[5.0, 30.0, 40.0], [-3.0, 45.0, 20.0], [0.0, 60.0, 10.0]];
        let row = |t: f64, q: &[[f64; 3]; 3]| {
            let v: Vec<String> = q.iter().flatten().map(|a| format!("{a}")).collect();
            format!("{t},{}\n", v.join(","))
        };
        let text = format!(
            "# joint angles\nt_s,th_abd,th_mcp,th_pip,in_abd,in_mcp,in_pip,mi_abd,mi_mcp,mi_pip\n{}{}",
            row(0.0, &q),
            row(0.01, &[[0.0; 3]; 3])
        );
        let mut r = CsvReplay::parse_with_hand(&text, &hand).unwrap();
        let f = r.next_frame().unwrap();
        for k in 0..3 {
            let m = hand.finger(FingerId::new(k).unwrap());
            let expected = m.fk(&q[k].map(f64::to_radians));
            assert!((f.pos[k] - expected).norm() < 1e-9, "finger {k}");
            assert!(f.valid[k]);
        }
        // a longer operator finger puts the same angles farther out
        let mut spec_text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../common/assets/default_hand.toml"
        ))
        .unwrap();
        spec_text = spec_text.replacen("[45.0, 25.0, 18.0]", "[50.0, 28.0, 20.0]", 1);
        let long = HandModel::from_toml(&spec_text).unwrap();
        let g = CsvReplay::parse_with_hand(&text, &long)
            .unwrap()
            .next_frame()
            .unwrap();
        assert!(
            (g.pos[1] - f.pos[1]).norm() > 3.0,
            "index moved with the model"
        );
        assert_eq!(g.pos[0], f.pos[0], "thumb unchanged");
        // 3 deg past a limit is clamped; 20 deg is refused, with the line
        let lim = hand.finger(FingerId::MIDDLE).limits[1][1].to_degrees();
        let near = text.replacen("0,60,10", &format!("0,{},10", lim + 3.0), 1);
        let c = CsvReplay::parse_with_hand(&near, &hand)
            .unwrap()
            .next_frame()
            .unwrap();
        let m = hand.finger(FingerId::MIDDLE);
        let at_limit = m.fk(&[0.0, m.limits[1][1], 10f64.to_radians()]);
        assert!((c.pos[2] - at_limit).norm() < 1e-9);
        let far = text.replacen("0,60,10", &format!("0,{},10", lim + 20.0), 1);
        assert!(matches!(
            CsvReplay::parse_with_hand(&far, &hand),
            Err(CsvError::Bad { line: 3, .. })
        ));
        let nan = text.replacen("0,60,10", "0,NaN,10", 1);
        assert!(CsvReplay::parse_with_hand(&nan, &hand).is_err());
    }

    /// A dexlink-shaped MCAP: `/dexlink/tick` JSON records at 250 Hz, uncompressed (so that
    /// cutting the file at a fraction of its length cuts into its messages).
    fn tick_mcap(ticks: &[(u64, &str, [[f64; 3]; 3])]) -> Vec<u8> {
        let mut buf = std::io::Cursor::new(Vec::new());
        {
            let mut w = mcap::WriteOptions::new()
                .compression(None)
                .create(&mut buf)
                .unwrap();
            let schema = w.add_schema("dexlink.Tick", "jsonschema", b"{}").unwrap();
            let ch = w
                .add_channel(schema, "/dexlink/tick", "json", &Default::default())
                .unwrap();
            for (k, (t, st, x)) in ticks.iter().enumerate() {
                // a full typed record, as the robot's recorder writes it
                let mut r = dexlink_common::record::TickRecord::empty(3);
                r.time_ns = *t;
                r.tick = k as u64;
                r.staleness = serde_json::from_value(serde_json::json!(st)).unwrap();
                r.x_o_played.as_mut_slice().copy_from_slice(x);
                let v = serde_json::to_value(r).unwrap();
                w.write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: ch,
                        sequence: k as u32,
                        log_time: *t,
                        publish_time: *t,
                    },
                    &serde_json::to_vec(&v).unwrap(),
                )
                .unwrap();
            }
            w.finish().unwrap();
        }
        buf.into_inner()
    }

    #[test]
    fn a_robot_mcap_replays_what_the_robot_played_out() {
        // 1 s of ticks: HOLD for 0.2 s, LIVE with the index moving 1 mm per 10 ms, SAFE after
        let mut ticks = Vec::new();
        for k in 0..250u64 {
            let t = k * 4_000_000;
            let st = if k < 50 {
                "Hold"
            } else if k < 200 {
                "Live"
            } else {
                "Safe"
            };
            let x = t as f64 * 1e-7; // 1 mm per 10 ms
            ticks.push((
                t,
                st,
                [[-20.0, 0.0, -55.0], [x, 11.0, -55.0], [40.0, 0.0, -55.0]],
            ));
        }
        let bytes = tick_mcap(&ticks);
        let r = CsvReplay::load(&bytes, &HandModel::default_hand()).unwrap();
        // LIVE from 0.2 s to 0.796 s: 60 frames at 100 Hz
        assert_eq!(r.len(), 60);
        for (k, f) in r.frames().iter().enumerate() {
            assert!((f.t_s - k as f64 * 0.01).abs() < 1e-9);
            let want = (0.2 + k as f64 * 0.01) * 100.0;
            assert!(
                (f.pos[1].x - want).abs() < 1e-6,
                "frame {k}: {}",
                f.pos[1].x
            );
            assert!(f.valid[0] && f.valid[1] && f.valid[2]);
        }
        // never LIVE: refused; garbage: refused; a cut file replays what it has
        let hold: Vec<_> = ticks.iter().map(|&(t, _, x)| (t, "Hold", x)).collect();
        assert!(matches!(
            CsvReplay::from_mcap(&tick_mcap(&hold)),
            Err(McapError::NothingLive)
        ));
        assert!(CsvReplay::load(b"\x89MCAP0\r\ngarbage", &HandModel::default_hand()).is_err());
        let cut = &bytes[..bytes.len() * 2 / 3];
        let c = CsvReplay::from_mcap(cut).unwrap();
        assert!(
            c.len() > 10 && c.len() < 60,
            "{} frames from a cut file",
            c.len()
        );
        let mut bad = ticks.clone();
        bad[100].2[1][0] = 1e9;
        assert!(matches!(
            CsvReplay::from_mcap(&tick_mcap(&bad)),
            Err(McapError::Bad(100, _))
        ));
    }

    #[test]
    fn bundled_recording_parses() {
        let r = CsvReplay::parse(crate::BUNDLED_RECORDING).unwrap();
        assert!(r.len() > 1000, "{} frames", r.len());
        assert!(r.duration_s() > 10.0);
    }

    #[test]
    fn joint_angle_datagrams_go_through_the_operator_hand_model() {
        let hand = HandModel::default_hand();
        let (seq, f) = parse_datagram_with(b"DXQ1 7 1.25 3 5 30 40 - - - 0 60 10", &hand).unwrap();
        assert_eq!(seq, 7);
        assert!(f.valid[0] && !f.valid[1] && f.valid[2]);
        let th = hand
            .finger(FingerId::THUMB)
            .fk(&[5f64, 30.0, 40.0].map(f64::to_radians));
        assert!((f.pos[0] - th).norm() < 1e-9);
        let mi = hand
            .finger(FingerId::MIDDLE)
            .fk(&[0f64, 60.0, 10.0].map(f64::to_radians));
        assert!((f.pos[2] - mi).norm() < 1e-9);
        // 40 deg past a limit, or a finger the model does not have: out of range
        assert_eq!(
            parse_datagram_with(b"DXQ1 8 1.26 1 0 200 0", &hand).unwrap_err(),
            DatagramError::OutOfRange
        );
        assert_eq!(
            parse_datagram_with(b"DXQ1 8 1.26 5 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0", &hand).unwrap_err(),
            DatagramError::OutOfRange,
            "the default hand has 3 fingers"
        );
        // the same angles on a longer operator index land farther out
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../common/assets/default_hand.toml"
        ))
        .unwrap()
        .replacen("[45.0, 25.0, 18.0]", "[50.0, 28.0, 20.0]", 1);
        let long = HandModel::from_toml(&text).unwrap();
        let d = b"DXQ1 9 1.27 2 0 0 0 0 45 20";
        let a = parse_datagram_with(d, &hand).unwrap().1.pos[1];
        let b = parse_datagram_with(d, &long).unwrap().1.pos[1];
        assert!((a - b).norm() > 3.0);
    }

    #[test]
    fn datagrams_parse_and_refusals_are_typed() {
        let (seq, f) = parse_datagram(b"DXG1 42 12.5 3 -13.2 0 -55 38.1 11 -55 - - -\n").unwrap();
        assert_eq!(seq, 42);
        assert_eq!(f.n, 3);
        assert_eq!(f.t_s, 12.5);
        assert_eq!(f.pos[1], Vec3::new(38.1, 11.0, -55.0));
        assert!(f.valid[0] && f.valid[1] && !f.valid[2]);
        let five = b"DXG1 1 0 5 1 1 1 2 2 2 3 3 3 4 4 4 5 5 5";
        assert_eq!(parse_datagram(five).unwrap().1.n, 5);
        for (d, want) in [
            (&b"DXG2 1 0 1 1 1 1"[..], "version"),
            (b"hello", "version"),
            (b"DXG1 x 0 1 1 1 1", "malformed"),
            (b"DXG1 1 nan 1 1 1 1", "malformed"),
            (b"DXG1 1 0 6 1 1 1", "malformed"),
            (b"DXG1 1 0 2 1 1 1", "malformed"),
            (b"DXG1 1 0 1 1 1 1 9", "malformed"),
            (b"DXG1 1 0 1 1 NaN 1", "range"),
            (b"DXG1 1 0 1 1 1e9 1", "range"),
            (b"DXG1 1 0 1 1 - 1", "malformed"),
            (&[0xff, 0xfe, 0x00][..], "text"),
        ] {
            let e = parse_datagram(d).unwrap_err();
            let ok = match want {
                "version" => matches!(e, DatagramError::Version(_)),
                "range" => e == DatagramError::OutOfRange,
                "text" => e == DatagramError::NotText,
                _ => matches!(e, DatagramError::Malformed(_)),
            };
            assert!(ok, "{:?}: {e:?}", String::from_utf8_lossy(d));
        }
        assert!(matches!(
            parse_datagram(&[b'A'; MAX_DATAGRAM + 1]),
            Err(DatagramError::TooLong(_))
        ));
    }

    /// A glove source on a loopback port (300 ms idle timeout) and a socket to send from.
    fn bridge() -> (UdpGlove, UdpSocket) {
        let g = UdpGlove::bind("127.0.0.1:0", Duration::from_millis(300)).unwrap();
        (g, UdpSocket::bind("127.0.0.1:0").unwrap())
    }

    /// A bridge on loopback: frames come out in order, rebased to the first one's time;
    /// garbage, other versions, duplicates and reordered frames are counted and skipped; the
    /// stream ends when the bridge goes quiet.
    #[test]
    fn udp_bridge_on_loopback() {
        let (mut g, tx) = bridge();
        let to = g.local_addr().unwrap();
        let send = |d: &[u8]| {
            tx.send_to(d, to).unwrap();
        };
        send(b"DXG1 10 100.00 1 1 2 3");
        send(b"garbage");
        send(b"DXG9 11 100.01 1 1 2 3");
        send(b"DXG1 10 100.00 1 1 2 3"); // duplicate
        send(b"DXG1 12 100.02 1 4 5 6");
        send(b"DXG1 11 100.01 1 9 9 9"); // late, reordered
        send(b"DXG1 13 100.03 1 1 2 nan");
        send(b"DXG1 14 100.04 1 7 8 9");
        let a = g.next_frame().unwrap();
        let b = g.next_frame().unwrap();
        let c = g.next_frame().unwrap();
        assert_eq!(a.t_s, 0.0);
        assert_eq!(b.pos[0], Vec3::new(4.0, 5.0, 6.0));
        assert!((b.t_s - 0.02).abs() < 1e-9);
        assert_eq!(c.pos[0], Vec3::new(7.0, 8.0, 9.0));
        let started = Instant::now();
        assert!(g.next_frame().is_none(), "the bridge went quiet");
        assert!(started.elapsed() >= Duration::from_millis(250));
        assert_eq!(
            g.stats,
            UdpStats {
                accepted: 3,
                version: 2,
                malformed: 1,
                stale: 2,
            }
        );
    }

    /// Datagrams that jump far ahead in sequence or time are refused and do not poison the
    /// stream: the bridge's next honest datagram is accepted.
    #[test]
    fn udp_bridge_refuses_jumps_in_sequence_and_time() {
        let (mut g, tx) = bridge();
        let to = g.local_addr().unwrap();
        let send = |d: &[u8]| {
            tx.send_to(d, to).unwrap();
        };
        send(b"DXG1 10 100.00 1 1 2 3");
        send(b"DXG1 18446744073709551615 100.01 1 1 2 3"); // seq 2^64 - 1
        send(b"DXG1 11 1e300 1 1 2 3"); // t_s far ahead
        send(b"DXG1 12 200.02 1 1 2 3"); // 100 s ahead in 0 s
        send(b"DXG1 13 100.03 1 4 5 6");
        let a = g.next_frame().unwrap();
        let b = g.next_frame().unwrap();
        assert_eq!(a.t_s, 0.0);
        assert_eq!(b.pos[0], Vec3::new(4.0, 5.0, 6.0));
        assert!((b.t_s - 0.03).abs() < 1e-9);
        assert!(g.next_frame().is_none());
        assert_eq!((g.stats.accepted, g.stats.malformed), (2, 3));
    }

    /// The campaign's two datagrams: a sequence jump of 999,999 (refused, not taken as the
    /// stream), and a sender leading by 0.99 s per datagram (refused once the lead passes
    /// 1 s over the stream's time base, so the publisher is never paced seconds ahead). A
    /// jump small enough to be taken is followed by the honest stream after
    /// RESYNC_DATAGRAMS datagrams, its time going on.
    #[test]
    fn no_datagram_ratchets_the_stream_ahead() {
        let (mut g, tx) = bridge();
        let to = g.local_addr().unwrap();
        let send = |d: String| {
            tx.send_to(d.as_bytes(), to).unwrap();
        };
        send("DXG1 1 10.00 1 1 2 3".into());
        send("DXG1 1000000 10.01 1 1 2 3".into());
        for k in 2..6u64 {
            send(format!("DXG1 {k} {:.2} 1 1 2 3", 10.0 + k as f64 * 0.01));
        }
        for _ in 0..5 {
            g.next_frame().unwrap();
        }
        assert_eq!((g.stats.accepted, g.stats.malformed), (5, 1));
        // 0.99 s of lead per datagram, sent at once: the first two fit, then refused
        for k in 6..12u64 {
            send(format!(
                "DXG1 {k} {:.2} 1 1 2 3",
                10.05 + (k - 5) as f64 * 0.99
            ));
        }
        let mut t_max = 0.0f64;
        while let Some(f) = g.next_frame() {
            t_max = t_max.max(f.t_s);
        }
        assert!(t_max < 1.5, "paced at most 1 s ahead: {t_max}");
        assert!(g.stats.malformed >= 5, "{:?}", g.stats);
        // a jump of 5000 that fits is taken; the honest stream is followed again
        let (mut g, tx) = bridge();
        let to = g.local_addr().unwrap();
        let send = |d: String| {
            tx.send_to(d.as_bytes(), to).unwrap();
        };
        send("DXG1 1 10.00 1 1 2 3".into());
        send("DXG1 5001 10.01 1 1 2 3".into());
        for k in 2..12u64 {
            send(format!("DXG1 {k} {:.3} 1 1 2 3", 10.01 + k as f64 * 0.001));
        }
        let mut out = Vec::new();
        while let Some(f) = g.next_frame() {
            out.push(f.t_s);
        }
        assert_eq!(
            out.len(),
            2 + 10 - (RESYNC_DATAGRAMS as usize - 1),
            "{out:?}"
        );
        assert!(out.windows(2).all(|w| w[1] > w[0]), "time goes on: {out:?}");
    }
}
