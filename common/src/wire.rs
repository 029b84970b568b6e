//! Wire messages. Units as everywhere in dexlink: mm, N, N·mm, ns.
//!
//! Encode and decode only through [`crate::codec`]: it adds the protocol version, bounds the
//! size, rejects trailing bytes and runs [`Validate`] on everything it decodes.

use crate::finger::{FingerId, MAX_FINGERS};
use crate::keyexpr::{OperatorId, RobotId};
use serde::{Deserialize, Serialize};

/// Why a decoded message is not acceptable even though it parsed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InvalidMessage {
    #[error("field {0} is not a finite number")]
    NonFinite(&'static str),
    #[error("{0} fingers in one message; at most {MAX_FINGERS}")]
    TooManyFingers(usize),
    #[error("finger {0} appears twice")]
    DuplicateFinger(FingerId),
    #[error("text field is {0} bytes; at most {1}")]
    TextTooLong(usize, usize),
}

/// Checked on every decode (and encode): structural limits and finiteness.
pub trait Validate {
    fn validate(&self) -> Result<(), InvalidMessage>;
}

fn finite3(v: &[f64; 3], name: &'static str) -> Result<(), InvalidMessage> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(InvalidMessage::NonFinite(name))
    }
}

fn finite(v: f64, name: &'static str) -> Result<(), InvalidMessage> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(InvalidMessage::NonFinite(name))
    }
}

fn unique_fingers(ids: impl Iterator<Item = FingerId>) -> Result<(), InvalidMessage> {
    let mut seen = [false; MAX_FINGERS];
    let mut n = 0;
    for f in ids {
        n += 1;
        if n > MAX_FINGERS {
            return Err(InvalidMessage::TooManyFingers(n));
        }
        if std::mem::replace(&mut seen[f.index()], true) {
            return Err(InvalidMessage::DuplicateFinger(f));
        }
    }
    Ok(())
}

/// One finger's commanded position from the operator, in the robot hand (palm) frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FingertipTarget {
    pub finger: FingerId,
    /// Fingertip sphere centre, mm.
    pub position_mm: [f64; 3],
    /// False when the glove lost this finger (occlusion, sensor fault): the robot holds it.
    pub valid: bool,
}

/// Operator → robot, at the glove rate (100 Hz).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FingertipCommand {
    pub robot: RobotId,
    pub operator: OperatorId,
    /// Incremented each time the operator (re)starts a session; sequence numbers restart.
    pub epoch: u32,
    /// Per epoch, strictly increasing by one per glove frame.
    pub seq: u64,
    /// Glove capture time on the operator's clock, ns.
    pub capture_time_ns: u64,
    /// The token of the operator's current lease grant ([`LeaseReply::Granted`]): a frame
    /// without the current one (a replay of an earlier session, a frame sent before the
    /// grant) is refused.
    pub lease_token: u64,
    pub fingers: Vec<FingertipTarget>,
}

impl Validate for FingertipCommand {
    fn validate(&self) -> Result<(), InvalidMessage> {
        unique_fingers(self.fingers.iter().map(|f| f.finger))?;
        for f in &self.fingers {
            finite3(&f.position_mm, "fingers.position_mm")?;
        }
        Ok(())
    }
}

/// One finger's contact and constraint state (robot → monitors), paper notation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FingerContact {
    pub finger: FingerId,
    pub in_contact: bool,
    /// Member of the grasping set N (eq. 2).
    pub grasping: bool,
    pub x_r: [f64; 3],
    pub x_o: [f64; 3],
    pub x_g: [f64; 3],
    /// Contact normal, toward the object (unit, or zero without contact).
    pub normal: [f64; 3],
    /// Fingertip force on the object, measured, N.
    pub f_act: [f64; 3],
    /// Fingertip force command, N.
    pub f_cmd: [f64; 3],
    /// Penetration of x_o and x_g, eq. (1), mm.
    pub p_xo: f64,
    pub p_xg: f64,
}

/// Robot → anyone, 100 Hz.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ContactState {
    pub robot: RobotId,
    /// Robot clock, ns.
    pub time_ns: u64,
    pub tick: u64,
    pub fingers: Vec<FingerContact>,
}

impl Validate for ContactState {
    fn validate(&self) -> Result<(), InvalidMessage> {
        unique_fingers(self.fingers.iter().map(|f| f.finger))?;
        for f in &self.fingers {
            for (v, n) in [
                (&f.x_r, "x_r"),
                (&f.x_o, "x_o"),
                (&f.x_g, "x_g"),
                (&f.normal, "normal"),
                (&f.f_act, "f_act"),
                (&f.f_cmd, "f_cmd"),
            ] {
                finite3(v, n)?;
            }
            finite(f.p_xo, "p_xo")?;
            finite(f.p_xg, "p_xg")?;
        }
        Ok(())
    }
}

/// How fresh the operator stream is, as the robot sees it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Staleness {
    /// Frames arrive; playing out the jitter buffer.
    Live,
    /// Short gap: the last command is frozen, the grasp is kept.
    Hold,
    /// Long gap, lost operator or revoked lease: grasp kept, operator not followed until re-armed.
    Safe,
}

/// Which pipeline the robot runs (see the controller).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum ControlMode {
    /// The paper's method: constraint, grasp forces, admittance, IK, joint impedance.
    Proposed,
    /// The pipeline with the constraint off (x_g = x_o).
    NoConstraint,
    /// Pure joint impedance following the operator's joint angles.
    Baseline,
}

/// Robot → anyone, 10 Hz.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StationStatus {
    pub robot: RobotId,
    pub time_ns: u64,
    pub staleness: Staleness,
    pub mode: ControlMode,
    pub lease_holder: Option<OperatorId>,
    pub epoch: u32,
    pub ticks: u64,
    pub missed_deadlines: u64,
    pub loop_period_error_p99_us: f64,
    pub frames_received: u64,
    pub frames_rejected: u64,
    pub frames_late: u64,
    pub buffer_target_ms: f64,
    pub latency_p50_us: f64,
    pub latency_p99_us: f64,
    /// Recording records dropped on a full queue.
    pub dropped_records: u64,
    /// Accepted frames dropped on a full queue to the control loop.
    pub frames_queue_full: u64,
    /// Log events over their kind's rate (refusals, denials: what a flood makes), counted
    /// and not logged; and events dropped on a full queue (of them, safety events).
    pub events_suppressed: u64,
    pub events_dropped: u64,
    pub events_dropped_safety: u64,
    /// Proof for the lease holder that the robot sent this status: the first 8 bytes
    /// (little-endian) of HMAC-SHA256 keyed by the holder's lease token over the encoded
    /// status with this field 0 ([`StationStatus::proof`]); 0 with no holder. The token
    /// travels only in the robot's grant and in the holder's own frames.
    #[serde(default)]
    pub holder_proof: u64,
}

impl StationStatus {
    /// The proof of this status for the holder of `token` (module doc of the field).
    pub fn proof(&self, token: u64) -> u64 {
        use hmac::Mac;
        let mut body = self.clone();
        body.holder_proof = 0;
        let bytes = postcard::to_stdvec(&body).expect("a status serializes");
        let mut mac = hmac::Hmac::<sha2::Sha256>::new_from_slice(&token.to_le_bytes())
            .expect("HMAC takes a key of any length");
        mac.update(&bytes);
        let tag = mac.finalize().into_bytes();
        u64::from_le_bytes(tag[..8].try_into().expect("a SHA-256 tag is 32 bytes"))
    }

    /// Whether this status names `holder` and carries the proof for its `token`.
    pub fn proves(&self, holder: &OperatorId, token: u64) -> bool {
        token != 0
            && self.lease_holder.as_ref() == Some(holder)
            && self.holder_proof == self.proof(token)
    }
}

impl Validate for StationStatus {
    fn validate(&self) -> Result<(), InvalidMessage> {
        finite(self.loop_period_error_p99_us, "loop_period_error_p99_us")?;
        finite(self.buffer_target_ms, "buffer_target_ms")?;
        finite(self.latency_p50_us, "latency_p50_us")?;
        finite(self.latency_p99_us, "latency_p99_us")
    }
}

/// NTP-style clock exchange: the robot sends `t0`, the operator fills `t1` (receive) and
/// `t2` (reply); the robot notes `t3` on arrival.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ClockSync {
    pub t0_ns: u64,
    pub t1_ns: u64,
    pub t2_ns: u64,
}

impl Validate for ClockSync {
    fn validate(&self) -> Result<(), InvalidMessage> {
        Ok(())
    }
}

/// Control-lease request (operator → robot).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum LeaseRequest {
    Acquire {
        operator: OperatorId,
        epoch: u32,
    },
    Renew {
        operator: OperatorId,
        epoch: u32,
    },
    Release {
        operator: OperatorId,
    },
    /// Give the lease to `to` (only the holder may).
    HandOver {
        from: OperatorId,
        to: OperatorId,
    },
}

/// Control-lease answer.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum LeaseReply {
    Granted {
        holder: OperatorId,
        expires_in_ms: u32,
        /// A fresh random nonce of this grant (kept by renewals): every frame must carry it.
        token: u64,
    },
    Denied {
        holder: Option<OperatorId>,
    },
    Released,
}

/// Severity of a log record.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Level {
    Info,
    Warn,
    Error,
}

/// Event log record (robot → anyone).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LogRecord {
    pub time_ns: u64,
    pub level: Level,
    pub text: String,
}

/// Longest log text.
pub const MAX_LOG_TEXT: usize = 1024;

impl Validate for LogRecord {
    fn validate(&self) -> Result<(), InvalidMessage> {
        if self.text.len() > MAX_LOG_TEXT {
            return Err(InvalidMessage::TextTooLong(self.text.len(), MAX_LOG_TEXT));
        }
        Ok(())
    }
}

/// Every message dexlink puts on the wire.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Message {
    Fingertips(FingertipCommand),
    Contact(ContactState),
    Status(StationStatus),
    Clock(ClockSync),
    LeaseRequest(LeaseRequest),
    LeaseReply(LeaseReply),
    Log(LogRecord),
}

impl Validate for Message {
    fn validate(&self) -> Result<(), InvalidMessage> {
        match self {
            Message::Fingertips(m) => m.validate(),
            Message::Contact(m) => m.validate(),
            Message::Status(m) => m.validate(),
            Message::Clock(m) => m.validate(),
            Message::LeaseRequest(_) | Message::LeaseReply(_) => Ok(()),
            Message::Log(m) => m.validate(),
        }
    }
}
