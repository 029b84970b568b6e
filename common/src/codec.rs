//! The one codec entry point: [`encode`] and [`decode`].
//!
//! Frame = postcard(`u16` protocol version) ‖ postcard([`Message`]). Decode checks, in
//! order: size bound, version (before parsing a body whose layout may differ), body parse,
//! no trailing bytes, then [`Validate`] (finite numbers, finger counts, ids).

use crate::wire::{InvalidMessage, Message, Validate};

/// The protocol version this build speaks. Bump on any change of a wire type.
pub const PROTOCOL_VERSION: u16 = 3;
/// Largest frame accepted or produced.
pub const MAX_MESSAGE_BYTES: usize = 4096;

/// Why a frame was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CodecError {
    #[error("frame is {0} bytes; at most {MAX_MESSAGE_BYTES} are accepted")]
    TooLarge(usize),
    #[error("frame is empty")]
    Empty,
    #[error("protocol version {got}, this station speaks {PROTOCOL_VERSION}")]
    Version { got: u16 },
    #[error("malformed frame: {0}")]
    Malformed(String),
    #[error("{0} trailing bytes after the message")]
    TrailingBytes(usize),
    #[error("invalid message: {0}")]
    Invalid(#[from] InvalidMessage),
}

/// Encode a message with the protocol version. Refuses what decode would refuse.
pub fn encode(msg: &Message) -> Result<Vec<u8>, CodecError> {
    msg.validate()?;
    let mut out =
        postcard::to_stdvec(&PROTOCOL_VERSION).map_err(|e| CodecError::Malformed(e.to_string()))?;
    let body = postcard::to_stdvec(msg).map_err(|e| CodecError::Malformed(e.to_string()))?;
    out.extend_from_slice(&body);
    if out.len() > MAX_MESSAGE_BYTES {
        return Err(CodecError::TooLarge(out.len()));
    }
    Ok(out)
}

/// Decode one frame.
pub fn decode(bytes: &[u8]) -> Result<Message, CodecError> {
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(CodecError::TooLarge(bytes.len()));
    }
    if bytes.is_empty() {
        return Err(CodecError::Empty);
    }
    let (version, rest): (u16, &[u8]) =
        postcard::take_from_bytes(bytes).map_err(|e| CodecError::Malformed(e.to_string()))?;
    if version != PROTOCOL_VERSION {
        return Err(CodecError::Version { got: version });
    }
    let (msg, rest): (Message, &[u8]) =
        postcard::take_from_bytes(rest).map_err(|e| CodecError::Malformed(e.to_string()))?;
    if !rest.is_empty() {
        return Err(CodecError::TrailingBytes(rest.len()));
    }
    msg.validate()?;
    Ok(msg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::finger::FingerId;
    use crate::keyexpr::{OperatorId, RobotId};
    use crate::wire::*;
    use proptest::prelude::*;

    fn cmd(seq: u64, pos: [f64; 3]) -> Message {
        Message::Fingertips(FingertipCommand {
            robot: RobotId::new("hand-01").unwrap(),
            operator: OperatorId::new("alice").unwrap(),
            epoch: 3,
            seq,
            capture_time_ns: seq.wrapping_mul(1_000_000),
            lease_token: 0x5eed,
            fingers: vec![
                FingertipTarget {
                    finger: FingerId::THUMB,
                    position_mm: pos,
                    valid: true,
                },
                FingertipTarget {
                    finger: FingerId::INDEX,
                    position_mm: [1.0, 2.0, 3.0],
                    valid: false,
                },
            ],
        })
    }

    #[test]
    fn round_trip_every_kind() {
        let robot = RobotId::new("r").unwrap();
        let msgs = vec![
            cmd(7, [10.0, -2.5, -60.0]),
            Message::Contact(ContactState {
                robot: robot.clone(),
                time_ns: 5,
                tick: 9,
                fingers: vec![FingerContact {
                    finger: FingerId::MIDDLE,
                    in_contact: true,
                    grasping: true,
                    x_r: [1.0; 3],
                    x_o: [2.0; 3],
                    x_g: [3.0; 3],
                    normal: [0.0, 0.0, 1.0],
                    f_act: [0.1; 3],
                    f_cmd: [0.2; 3],
                    p_xo: 4.0,
                    p_xg: -0.5,
                }],
            }),
            Message::Clock(ClockSync {
                t0_ns: 1,
                t1_ns: 2,
                t2_ns: 3,
            }),
            Message::LeaseRequest(LeaseRequest::Acquire {
                operator: OperatorId::new("bob").unwrap(),
                epoch: 1,
            }),
            Message::LeaseReply(LeaseReply::Denied { holder: None }),
            Message::Log(LogRecord {
                time_ns: 1,
                level: Level::Warn,
                text: "late frame".into(),
            }),
        ];
        for m in msgs {
            let b = encode(&m).unwrap();
            assert_eq!(decode(&b).unwrap(), m);
        }
    }

    #[test]
    fn rejects_trailing_bytes() {
        let mut b = encode(&cmd(1, [0.0; 3])).unwrap();
        b.push(0);
        assert_eq!(decode(&b), Err(CodecError::TrailingBytes(1)));
    }

    #[test]
    fn rejects_other_versions() {
        let good = encode(&cmd(1, [0.0; 3])).unwrap();
        let mut other = postcard::to_stdvec(&(PROTOCOL_VERSION + 1)).unwrap();
        other.extend_from_slice(&good[1..]);
        assert_eq!(
            decode(&other),
            Err(CodecError::Version {
                got: PROTOCOL_VERSION + 1
            })
        );
    }

    #[test]
    fn rejects_non_finite_both_ways() {
        assert!(matches!(
            encode(&cmd(1, [f64::NAN, 0.0, 0.0])),
            Err(CodecError::Invalid(_))
        ));
        // Forge a NaN frame by hand (encode refuses to), decode must refuse it too.
        let good = encode(&cmd(1, [1.0, 0.0, 0.0])).unwrap();
        let one = 1.0f64.to_le_bytes();
        let at = good.windows(8).position(|w| w == one).unwrap();
        let mut bad = good.clone();
        bad[at..at + 8].copy_from_slice(&f64::INFINITY.to_le_bytes());
        assert_eq!(
            decode(&bad),
            Err(CodecError::Invalid(InvalidMessage::NonFinite(
                "fingers.position_mm"
            )))
        );
    }

    #[test]
    fn rejects_oversize_empty_and_wildcard_ids() {
        assert_eq!(
            decode(&vec![1u8; MAX_MESSAGE_BYTES + 1]),
            Err(CodecError::TooLarge(MAX_MESSAGE_BYTES + 1))
        );
        assert_eq!(decode(&[]), Err(CodecError::Empty));
        let good = encode(&cmd(1, [1.0, 0.0, 0.0])).unwrap();
        // robot id "hand-01" -> "hand/**" is the same length: forge it.
        let at = good.windows(7).position(|w| w == b"hand-01").unwrap();
        let mut bad = good.clone();
        bad[at..at + 7].copy_from_slice(b"hand/**");
        assert!(matches!(decode(&bad), Err(CodecError::Malformed(_))));
    }

    #[test]
    fn rejects_duplicate_fingers() {
        let mut m = match cmd(1, [0.0; 3]) {
            Message::Fingertips(c) => c,
            _ => unreachable!(),
        };
        m.fingers[1].finger = FingerId::THUMB;
        assert!(matches!(
            encode(&Message::Fingertips(m)),
            Err(CodecError::Invalid(InvalidMessage::DuplicateFinger(_)))
        ));
    }

    proptest! {
        #[test]
        fn garbage_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
            let _ = decode(&bytes);
        }

        #[test]
        fn commands_round_trip(seq in any::<u64>(), x in -500.0f64..500.0, y in -500.0f64..500.0, z in -500.0f64..500.0) {
            let m = cmd(seq, [x, y, z]);
            prop_assert_eq!(decode(&encode(&m).unwrap()).unwrap(), m);
        }
    }
}
