//! The control lease: one operator commands a robot at a time.
//!
//! Protocol (queryable `dexlink/<robot>/lease/<op>`, payloads are [`LeaseRequest`] /
//! [`LeaseReply`] through the one codec). The requester is the operator of the key, which
//! Zenoh access control binds to an authenticated identity (`deploy/zenoh/`); a request
//! whose payload names anyone else is denied. `Acquire` is granted when the lease is free,
//! expired, or already the caller's; `Renew` extends the caller's lease; `Release` frees it;
//! `HandOver` passes it from the holder to another operator, who then acquires it. A grant
//! of a lease that was not the caller's draws a fresh random token that the holder's frames
//! must carry: a frame of an earlier grant, replayed or late, is refused. An `Acquire` by
//! the live holder is a renewal when it names her grant's epoch (it keeps her token) and is
//! denied when it names another (a restarted station of hers waits until the old lease
//! expires or its liveliness goes): no acquire under her key (on an unauthenticated
//! loopback, anyone's) can cut her stream off with a new token. Frames
//! from the holder renew the lease implicitly; it expires after `timeout` without frames or
//! renewals, and is revoked at once when the holder's liveliness token disappears.

use dexlink_common::OperatorId;
use dexlink_common::wire::{LeaseReply, LeaseRequest};

/// Lease state (robot side).
#[derive(Clone, Debug)]
pub struct LeaseTable {
    holder: Option<OperatorId>,
    /// The current grant's token (0: none drawn yet; a hand-over leaves none until the new
    /// holder acquires).
    token: u64,
    /// The epoch the current grant's `Acquire` named.
    epoch: u32,
    expires_ns: u64,
    timeout_ns: u64,
    pub grants: u64,
    pub denials: u64,
    /// Requests whose payload named another operator than their key.
    pub spoofed: u64,
}

/// A fresh token from the operating system's randomness (never 0).
fn fresh_token() -> Option<u64> {
    let mut b = [0u8; 8];
    getrandom::getrandom(&mut b).ok()?;
    Some(u64::from_le_bytes(b).max(1))
}

/// Who a request says it is from.
fn requester(req: &LeaseRequest) -> &OperatorId {
    match req {
        LeaseRequest::Acquire { operator, .. }
        | LeaseRequest::Renew { operator, .. }
        | LeaseRequest::Release { operator } => operator,
        LeaseRequest::HandOver { from, .. } => from,
    }
}

impl LeaseTable {
    pub fn new(timeout_ms: u64) -> LeaseTable {
        LeaseTable {
            holder: None,
            token: 0,
            epoch: 0,
            expires_ns: 0,
            timeout_ns: timeout_ms.saturating_mul(1_000_000),
            grants: 0,
            denials: 0,
            spoofed: 0,
        }
    }

    /// The current holder (expired leases are free).
    pub fn holder(&self, now_ns: u64) -> Option<&OperatorId> {
        self.holder.as_ref().filter(|_| now_ns < self.expires_ns)
    }

    /// The current holder and its grant's token (0 before a handed-over lease is acquired).
    pub fn holder_token(&self, now_ns: u64) -> Option<(OperatorId, u64)> {
        self.holder(now_ns).map(|h| (h.clone(), self.token))
    }

    /// Grant to `op`; `token`: the token to hand out (a fresh one, or the kept one).
    fn grant(&mut self, op: &OperatorId, now_ns: u64, token: Option<u64>) -> LeaseReply {
        let Some(token) = token else {
            return self.deny(now_ns);
        };
        self.holder = Some(op.clone());
        self.token = token;
        self.expires_ns = now_ns.saturating_add(self.timeout_ns);
        self.grants += 1;
        LeaseReply::Granted {
            holder: op.clone(),
            expires_in_ms: (self.timeout_ns / 1_000_000).min(u32::MAX as u64) as u32,
            token,
        }
    }

    fn deny(&mut self, now_ns: u64) -> LeaseReply {
        self.denials += 1;
        LeaseReply::Denied {
            holder: self.holder(now_ns).cloned(),
        }
    }

    /// Answer a request that came under operator `key_op`'s key.
    pub fn handle(&mut self, key_op: &OperatorId, req: &LeaseRequest, now_ns: u64) -> LeaseReply {
        if requester(req) != key_op {
            self.spoofed += 1;
            return self.deny(now_ns);
        }
        let holds = self.holder(now_ns) == Some(key_op);
        match req {
            LeaseRequest::Acquire { operator, epoch } => {
                if holds && self.token != 0 {
                    if *epoch == self.epoch {
                        self.grant(operator, now_ns, Some(self.token))
                    } else {
                        self.deny(now_ns)
                    }
                } else if holds || self.holder(now_ns).is_none() {
                    self.epoch = *epoch;
                    self.grant(operator, now_ns, fresh_token())
                } else {
                    self.deny(now_ns)
                }
            }
            LeaseRequest::Renew { operator, .. } if holds && self.token != 0 => {
                self.grant(operator, now_ns, Some(self.token))
            }
            LeaseRequest::Release { .. } if holds => {
                self.holder = None;
                self.token = 0;
                LeaseReply::Released
            }
            LeaseRequest::HandOver { to, .. } if holds => {
                // `to` holds it from now, and acquires it to learn a token
                self.grant(to, now_ns, Some(0))
            }
            _ => self.deny(now_ns),
        }
    }

    /// A frame from `op` carrying `token` arrived: accepted (and the lease renewed) only
    /// from the holder with the current grant's token. `Err(true)`: the holder, with a
    /// token that is not the current one.
    pub fn accepts(&mut self, op: &OperatorId, token: u64, now_ns: u64) -> Result<(), bool> {
        if self.holder(now_ns) != Some(op) {
            return Err(false);
        }
        if token == 0 || token != self.token {
            return Err(true);
        }
        self.expires_ns = now_ns.saturating_add(self.timeout_ns);
        Ok(())
    }

    /// The holder's liveliness disappeared: revoke. Returns whether `op` held the lease.
    pub fn revoke(&mut self, op: &str) -> bool {
        if self.holder.as_ref().is_some_and(|h| h.as_str() == op) {
            self.holder = None;
            self.token = 0;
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

    const MS: u64 = 1_000_000;

    fn acquire(l: &mut LeaseTable, o: &OperatorId, now: u64) -> LeaseReply {
        let req = LeaseRequest::Acquire {
            operator: o.clone(),
            epoch: 1,
        };
        l.handle(o, &req, now)
    }

    fn token(r: &LeaseReply) -> u64 {
        match r {
            LeaseReply::Granted { token, .. } => *token,
            other => panic!("not granted: {other:?}"),
        }
    }

    #[test]
    fn acquire_renew_release_hand_over_expire_revoke() {
        let mut l = LeaseTable::new(2000);
        let (a, b) = (op("alice"), op("bob"));
        let ta = token(&acquire(&mut l, &a, 0));
        assert_ne!(ta, 0);
        assert_eq!(
            acquire(&mut l, &b, MS),
            LeaseReply::Denied {
                holder: Some(a.clone())
            }
        );
        assert_eq!(l.accepts(&a, ta, 100 * MS), Ok(()));
        // an acquire under the holder's key while her lease is live renews it when it names
        // her grant's epoch (her token stays, her frames go on), and is denied otherwise
        assert_eq!(token(&acquire(&mut l, &a, 50 * MS)), ta, "a renewal");
        let other_epoch = LeaseRequest::Acquire {
            operator: a.clone(),
            epoch: 2,
        };
        assert_eq!(
            l.handle(&a, &other_epoch, 60 * MS),
            LeaseReply::Denied {
                holder: Some(a.clone())
            }
        );
        assert_eq!(l.accepts(&a, ta, 100 * MS), Ok(()));
        assert_eq!(l.accepts(&b, ta, 100 * MS), Err(false), "not the holder");
        assert_eq!(l.accepts(&a, ta ^ 1, 100 * MS), Err(true), "wrong token");
        assert_eq!(l.accepts(&a, 0, 100 * MS), Err(true), "no token");
        // frames renew: still held at 2.05 s
        assert_eq!(l.accepts(&a, ta, 2050 * MS), Ok(()));
        let renew = |o: &OperatorId| LeaseRequest::Renew {
            operator: o.clone(),
            epoch: 1,
        };
        assert_eq!(token(&l.handle(&a, &renew(&a), 3000 * MS)), ta, "kept");
        assert!(matches!(
            l.handle(&b, &renew(&b), 3000 * MS),
            LeaseReply::Denied { .. }
        ));
        // hand-over: only the holder may; the new holder acquires to learn a token
        let hand = |from: &OperatorId, to: &OperatorId| LeaseRequest::HandOver {
            from: from.clone(),
            to: to.clone(),
        };
        assert!(matches!(
            l.handle(&b, &hand(&b, &b), 3100 * MS),
            LeaseReply::Denied { .. }
        ));
        assert!(matches!(
            l.handle(&a, &hand(&a, &b), 3100 * MS),
            LeaseReply::Granted { .. }
        ));
        assert_eq!(l.holder(3150 * MS), Some(&b));
        assert_eq!(l.accepts(&b, 0, 3150 * MS), Err(true), "no token yet");
        assert_eq!(l.accepts(&a, ta, 3150 * MS), Err(false));
        let tb = token(&acquire(&mut l, &b, 3200 * MS));
        assert_ne!(tb, ta);
        assert_eq!(l.accepts(&b, tb, 3200 * MS), Ok(()));
        let release = |o: &OperatorId| LeaseRequest::Release {
            operator: o.clone(),
        };
        assert!(matches!(
            l.handle(&a, &release(&a), 3300 * MS),
            LeaseReply::Denied { .. }
        ));
        assert_eq!(l.handle(&b, &release(&b), 3300 * MS), LeaseReply::Released);
        assert_eq!(l.holder(3300 * MS), None);
        // expiry
        let ta2 = token(&acquire(&mut l, &a, 4000 * MS));
        assert_ne!(
            ta2, ta,
            "a new grant, a new token: the old session's frames are refused"
        );
        assert_eq!(l.accepts(&a, ta, 4001 * MS), Err(true));
        assert_eq!(l.holder(5999 * MS), Some(&a));
        assert_eq!(l.holder(6001 * MS), None);
        token(&acquire(&mut l, &b, 6001 * MS));
        // liveliness revocation
        assert!(!l.revoke("alice"));
        assert!(l.revoke("bob"));
        assert_eq!(l.holder(6002 * MS), None);
    }

    #[test]
    fn a_request_naming_another_operator_than_its_key_is_denied() {
        let mut l = LeaseTable::new(2000);
        let (a, m) = (op("alice"), op("mallory"));
        token(&acquire(&mut l, &a, 0));
        for req in [
            LeaseRequest::HandOver {
                from: a.clone(),
                to: m.clone(),
            },
            LeaseRequest::Release {
                operator: a.clone(),
            },
            LeaseRequest::Renew {
                operator: a.clone(),
                epoch: 1,
            },
            LeaseRequest::Acquire {
                operator: a.clone(),
                epoch: 9,
            },
        ] {
            assert!(
                matches!(l.handle(&m, &req, MS), LeaseReply::Denied { .. }),
                "{req:?} under mallory's key"
            );
        }
        assert_eq!(l.spoofed, 4);
        assert_eq!(l.holder(2 * MS), Some(&a), "still alice's");
    }
}
