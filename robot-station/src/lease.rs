//! The control lease: one operator commands a robot at a time.
//!
//! Protocol (queryable `dexlink/<robot>/lease`, payloads are [`LeaseRequest`] /
//! [`LeaseReply`] through the one codec): `Acquire` is granted when the lease is free,
//! expired, or already the caller's; `Renew` extends the caller's lease; `Release` frees it;
//! `HandOver` passes it from the holder to another operator. Frames from the holder renew it
//! implicitly; it expires after `timeout` without frames or renewals, and is revoked at once
//! when the holder's liveliness token disappears. Frames from anyone else are refused.

use dexlink_common::OperatorId;
use dexlink_common::wire::{LeaseReply, LeaseRequest};

/// Lease state (robot side).
#[derive(Clone, Debug)]
pub struct LeaseTable {
    holder: Option<OperatorId>,
    expires_ns: u64,
    timeout_ns: u64,
    pub grants: u64,
    pub denials: u64,
}

impl LeaseTable {
    pub fn new(timeout_ms: u64) -> LeaseTable {
        LeaseTable {
            holder: None,
            expires_ns: 0,
            timeout_ns: timeout_ms * 1_000_000,
            grants: 0,
            denials: 0,
        }
    }

    /// The current holder (expired leases are free).
    pub fn holder(&self, now_ns: u64) -> Option<&OperatorId> {
        self.holder.as_ref().filter(|_| now_ns < self.expires_ns)
    }

    fn grant(&mut self, op: &OperatorId, now_ns: u64) -> LeaseReply {
        self.holder = Some(op.clone());
        self.expires_ns = now_ns + self.timeout_ns;
        self.grants += 1;
        LeaseReply::Granted {
            holder: op.clone(),
            expires_in_ms: (self.timeout_ns / 1_000_000) as u32,
        }
    }

    fn deny(&mut self, now_ns: u64) -> LeaseReply {
        self.denials += 1;
        LeaseReply::Denied {
            holder: self.holder(now_ns).cloned(),
        }
    }

    /// Answer a request.
    pub fn handle(&mut self, req: &LeaseRequest, now_ns: u64) -> LeaseReply {
        match req {
            LeaseRequest::Acquire { operator, .. } => match self.holder(now_ns) {
                None => self.grant(operator, now_ns),
                Some(h) if h == operator => self.grant(operator, now_ns),
                Some(_) => self.deny(now_ns),
            },
            LeaseRequest::Renew { operator, .. } => match self.holder(now_ns) {
                Some(h) if h == operator => self.grant(operator, now_ns),
                _ => self.deny(now_ns),
            },
            LeaseRequest::Release { operator } => {
                if self.holder(now_ns) == Some(operator) {
                    self.holder = None;
                    LeaseReply::Released
                } else {
                    self.deny(now_ns)
                }
            }
            LeaseRequest::HandOver { from, to } => {
                if self.holder(now_ns) == Some(from) {
                    self.grant(to, now_ns)
                } else {
                    self.deny(now_ns)
                }
            }
        }
    }

    /// A frame from `op` arrived: accepted (and the lease renewed) only from the holder.
    pub fn accepts(&mut self, op: &OperatorId, now_ns: u64) -> bool {
        if self.holder(now_ns) == Some(op) {
            self.expires_ns = now_ns + self.timeout_ns;
            true
        } else {
            false
        }
    }

    /// The holder's liveliness disappeared: revoke. Returns whether `op` held the lease.
    pub fn revoke(&mut self, op: &str) -> bool {
        if self.holder.as_ref().is_some_and(|h| h.as_str() == op) {
            self.holder = None;
            true
        } else {
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn op(s: &str) -> OperatorId {
        OperatorId::new(s).unwrap()
    }

    #[test]
    fn acquire_renew_release_hand_over_expire_revoke() {
        let mut l = LeaseTable::new(2000);
        let (a, b) = (op("alice"), op("bob"));
        let ms = 1_000_000u64;
        assert!(matches!(
            l.handle(
                &LeaseRequest::Acquire {
                    operator: a.clone(),
                    epoch: 1
                },
                0
            ),
            LeaseReply::Granted { .. }
        ));
        assert_eq!(
            l.handle(
                &LeaseRequest::Acquire {
                    operator: b.clone(),
                    epoch: 1
                },
                ms
            ),
            LeaseReply::Denied {
                holder: Some(a.clone())
            }
        );
        assert!(l.accepts(&a, 100 * ms) && !l.accepts(&b, 100 * ms));
        // frames renew: still held at 2.05 s
        assert!(l.accepts(&a, 2050 * ms));
        assert!(matches!(
            l.handle(
                &LeaseRequest::Renew {
                    operator: a.clone(),
                    epoch: 1
                },
                3000 * ms
            ),
            LeaseReply::Granted { .. }
        ));
        assert!(matches!(
            l.handle(
                &LeaseRequest::Renew {
                    operator: b.clone(),
                    epoch: 1
                },
                3000 * ms
            ),
            LeaseReply::Denied { .. }
        ));
        // hand-over: only the holder may
        assert!(matches!(
            l.handle(
                &LeaseRequest::HandOver {
                    from: b.clone(),
                    to: b.clone()
                },
                3100 * ms
            ),
            LeaseReply::Denied { .. }
        ));
        assert!(matches!(
            l.handle(
                &LeaseRequest::HandOver {
                    from: a.clone(),
                    to: b.clone()
                },
                3100 * ms
            ),
            LeaseReply::Granted { .. }
        ));
        assert!(l.accepts(&b, 3200 * ms) && !l.accepts(&a, 3200 * ms));
        assert_eq!(
            l.handle(
                &LeaseRequest::Release {
                    operator: b.clone()
                },
                3300 * ms
            ),
            LeaseReply::Released
        );
        assert_eq!(l.holder(3300 * ms), None);
        // expiry
        l.handle(
            &LeaseRequest::Acquire {
                operator: a.clone(),
                epoch: 2,
            },
            4000 * ms,
        );
        assert_eq!(l.holder(5999 * ms), Some(&a));
        assert_eq!(l.holder(6001 * ms), None);
        assert!(matches!(
            l.handle(
                &LeaseRequest::Acquire {
                    operator: b.clone(),
                    epoch: 1
                },
                6001 * ms
            ),
            LeaseReply::Granted { .. }
        ));
        // liveliness revocation
        assert!(!l.revoke("alice"));
        assert!(l.revoke("bob"));
        assert_eq!(l.holder(6002 * ms), None);
    }
}
