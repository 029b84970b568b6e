//! Zenoh key expressions and the identifiers that go into them.
//!
//! Every key dexlink uses is built here, from a validated [`RobotId`] (and [`OperatorId`]),
//! so no id can inject a wildcard (`*`, `**`), a chunk separator (`/`), a selector (`?`),
//! or Zenoh's reserved `$`/`#` characters.
//!
//! Layout (one robot = one prefix):
//! - `dexlink/<robot>/cmd/<op>/fingertips` operator → robot, fingertip commands (100 Hz)
//! - `dexlink/<robot>/state/contact`    robot → anyone, contact state (100 Hz)
//! - `dexlink/<robot>/state/status`     robot → anyone, station status (10 Hz)
//! - `dexlink/<robot>/state/log`        robot → anyone, event log records
//! - `dexlink/<robot>/clock/sync`       robot ⇄ operator clock-sync queryable
//! - `dexlink/<robot>/lease/<op>`       control-lease queries of operator `<op>`
//! - `dexlink/<robot>/operator/<op>`    operator liveliness token
//! - `dexlink/*/state/**`               what monitors subscribe to
//!
//! The operator's id is a chunk of every key it writes, so that Zenoh access control can
//! allow each authenticated identity only its own keys (`deploy/zenoh/`): the robot station
//! then trusts the id in the key, and refuses a payload that names anyone else.

use serde::{Deserialize, Serialize};

/// Root of every dexlink key.
pub const ROOT: &str = "dexlink";
/// Longest id accepted.
pub const MAX_ID_LEN: usize = 64;

/// Why an id was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IdError {
    #[error("id is empty")]
    Empty,
    #[error("id is {0} bytes long; at most {MAX_ID_LEN} are allowed")]
    TooLong(usize),
    #[error(
        "id {id:?} contains {ch:?}: only ASCII letters, digits, '-' and '_' are allowed, so that no id can inject Zenoh wildcards or separators"
    )]
    BadChar { id: String, ch: char },
}

fn validate(id: &str) -> Result<(), IdError> {
    if id.is_empty() {
        return Err(IdError::Empty);
    }
    if id.len() > MAX_ID_LEN {
        return Err(IdError::TooLong(id.len()));
    }
    if let Some(ch) = id
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || *c == '-' || *c == '_'))
    {
        return Err(IdError::BadChar { id: id.into(), ch });
    }
    Ok(())
}

macro_rules! id_type {
    ($(#[$m:meta])* $name:ident) => {
        $(#[$m])*
        #[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
        #[serde(try_from = "String", into = "String")]
        pub struct $name(String);

        impl $name {
            pub fn new(id: impl Into<String>) -> Result<Self, IdError> {
                let id = id.into();
                validate(&id)?;
                Ok(Self(id))
            }
            pub fn as_str(&self) -> &str {
                &self.0
            }
        }
        impl TryFrom<String> for $name {
            type Error = IdError;
            fn try_from(s: String) -> Result<Self, IdError> {
                Self::new(s)
            }
        }
        impl From<$name> for String {
            fn from(id: $name) -> String {
                id.0
            }
        }
        impl std::str::FromStr for $name {
            type Err = IdError;
            fn from_str(s: &str) -> Result<Self, IdError> {
                Self::new(s)
            }
        }
        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(&self.0)
            }
        }
    };
}

id_type!(
    /// A robot's id: one chunk of a key expression.
    RobotId
);
id_type!(
    /// An operator's id: one chunk of a key expression.
    OperatorId
);

impl RobotId {
    /// Where operator `op` publishes its fingertip commands.
    pub fn cmd_fingertips(&self, op: &OperatorId) -> String {
        format!("{ROOT}/{}/cmd/{}/fingertips", self.0, op.0)
    }
    /// Every operator's fingertip commands (what the robot subscribes to).
    pub fn cmds_fingertips(&self) -> String {
        format!("{ROOT}/{}/cmd/*/fingertips", self.0)
    }
    pub fn state_contact(&self) -> String {
        format!("{ROOT}/{}/state/contact", self.0)
    }
    pub fn state_status(&self) -> String {
        format!("{ROOT}/{}/state/status", self.0)
    }
    pub fn state_log(&self) -> String {
        format!("{ROOT}/{}/state/log", self.0)
    }
    /// The operator station's clock-sync queryable (answers the robot's exchanges).
    pub fn clock_sync(&self, op: &OperatorId) -> String {
        format!("{ROOT}/{}/clock/{}", self.0, op.0)
    }
    /// Where operator `op` sends its lease requests.
    pub fn lease(&self, op: &OperatorId) -> String {
        format!("{ROOT}/{}/lease/{}", self.0, op.0)
    }
    /// Every operator's lease requests (the robot's queryable).
    pub fn leases(&self) -> String {
        format!("{ROOT}/{}/lease/*", self.0)
    }
    pub fn operator_liveliness(&self, op: &OperatorId) -> String {
        format!("{ROOT}/{}/operator/{}", self.0, op.0)
    }
    /// Liveliness of every operator of this robot.
    pub fn operators_liveliness(&self) -> String {
        format!("{ROOT}/{}/operator/*", self.0)
    }
    /// Where an operator station puts its calibration file's text at the start of a session
    /// (the robot records it).
    pub fn session_calibration(&self, op: &OperatorId) -> String {
        format!("{ROOT}/{}/session/{}/calibration", self.0, op.0)
    }
    /// Every operator's session calibration for this robot.
    pub fn sessions_calibration(&self) -> String {
        format!("{ROOT}/{}/session/*/calibration", self.0)
    }
}

/// The key layouts that carry an operator's id, each as its builder on [`RobotId`] makes it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OperatorKey {
    /// `dexlink/<robot>/cmd/<op>/fingertips` ([`RobotId::cmd_fingertips`]).
    Fingertips,
    /// `dexlink/<robot>/lease/<op>` ([`RobotId::lease`]).
    Lease,
    /// `dexlink/<robot>/operator/<op>` ([`RobotId::operator_liveliness`]).
    Liveliness,
    /// `dexlink/<robot>/session/<op>/calibration` ([`RobotId::session_calibration`]).
    Calibration,
}

impl RobotId {
    /// The operator chunk of `key`, as it came (the caller validates it as an id), if `key`
    /// has this robot's `layout`; `None` for any other key.
    pub fn operator_in<'k>(&self, key: &'k str, layout: OperatorKey) -> Option<&'k str> {
        let (middle, tail) = match layout {
            OperatorKey::Fingertips => ("cmd", Some("fingertips")),
            OperatorKey::Lease => ("lease", None),
            OperatorKey::Liveliness => ("operator", None),
            OperatorKey::Calibration => ("session", Some("calibration")),
        };
        let mut parts = key.split('/');
        let ok = parts.next() == Some(ROOT)
            && parts.next() == Some(self.as_str())
            && parts.next() == Some(middle);
        let op = parts.next().filter(|_| ok)?;
        (parts.next() == tail && parts.next().is_none()).then_some(op)
    }
}

/// What a monitor subscribes to: every robot's state.
pub fn all_states() -> String {
    format!("{ROOT}/*/state/**")
}

/// The robot id in a key of the form `dexlink/<robot>/...`, if it is one.
pub fn robot_of_key(key: &str) -> Option<RobotId> {
    let mut parts = key.split('/');
    if parts.next()? != ROOT {
        return None;
    }
    RobotId::new(parts.next()?).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builds_keys() {
        let r = RobotId::new("hand-01").unwrap();
        let op = OperatorId::new("alice").unwrap();
        assert_eq!(
            r.cmd_fingertips(&op),
            "dexlink/hand-01/cmd/alice/fingertips"
        );
        assert_eq!(r.state_contact(), "dexlink/hand-01/state/contact");
        assert_eq!(r.operator_liveliness(&op), "dexlink/hand-01/operator/alice");
        assert_eq!(robot_of_key(&r.state_status()), Some(r.clone()));
        // each layout parsed as it is built, and nothing else
        use OperatorKey::*;
        assert_eq!(
            r.operator_in(&r.cmd_fingertips(&op), Fingertips),
            Some("alice")
        );
        assert_eq!(r.operator_in(&r.lease(&op), Lease), Some("alice"));
        assert_eq!(
            r.operator_in(&r.operator_liveliness(&op), Liveliness),
            Some("alice")
        );
        assert_eq!(
            r.operator_in(&r.session_calibration(&op), Calibration),
            Some("alice")
        );
        assert_eq!(
            r.operator_in("dexlink/hand-01/cmd/a*b/fingertips", Fingertips),
            Some("a*b")
        );
        for (key, layout) in [
            ("dexlink/hand-01/cmd/alice/fingertips/x", Fingertips),
            ("dexlink/hand-02/cmd/alice/fingertips", Fingertips),
            ("dexlink/hand-01/cmd/alice", Fingertips),
            ("dexlink/hand-01/lease/alice/x", Lease),
            ("dexlink/hand-01/lease/alice", Liveliness),
            ("other/hand-01/operator/alice", Liveliness),
        ] {
            assert_eq!(r.operator_in(key, layout), None, "{key}");
        }
        assert_eq!(robot_of_key("other/hand-01/state"), None);
    }

    #[test]
    fn rejects_injection() {
        for bad in [
            "*",
            "**",
            "a/b",
            "a?x",
            "$x",
            "#",
            "",
            "a b",
            "é",
            &"x".repeat(65),
        ] {
            assert!(RobotId::new(bad).is_err(), "{bad:?} accepted");
        }
        // and through serde, as decode would see it
        let json_like: Result<RobotId, _> = RobotId::try_from("x/**".to_string());
        assert!(json_like.is_err());
    }
}
