//! Who may reach a station, and the Zenoh configuration that proves it.
//!
//! Identity is the transport's: each operator authenticates with its own Zenoh user and
//! password, and the robot station's Zenoh access control lets each user write only under
//! its own operator id (`dexlink/<robot>/cmd/<op>/…`, `…/lease/<op>`,
//! `…/operator/<op>`, `…/session/<op>/…`, see [`dexlink_common::keyexpr`]), so the id in a
//! key is proved and the station trusts it. Monitors may only read state.
//!
//! - [`Setup::write`] writes the robot's Zenoh config (user/password dictionary, access
//!   control with `deny` by default), the dictionary, and one config per operator and
//!   monitor (what `robot-station secure-config` prints).
//! - [`check_exposure`] is the secure default: a station listening beyond loopback without
//!   authentication refuses to start unless told `--insecure`.

use crate::LinkError;
use dexlink_common::{OperatorId, RobotId};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

/// Why a configuration is refused as exposed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "listening on {endpoints:?}, beyond loopback, with no authentication ({why}): anyone who reaches that port could command the hand. Give a --zenoh-config with user/password authentication and access control (`robot-station secure-config` writes one; or TLS with client certificates), listen on 127.0.0.1 only, or pass --insecure to accept the risk"
)]
pub struct Exposed {
    pub endpoints: Vec<String>,
    /// What is missing: no dictionary nor mTLS, or a dictionary that authenticates nobody.
    pub why: String,
}

/// The host of an endpoint `proto/host:port[#…|?…]`, brackets of an IPv6 address removed.
fn host_of(endpoint: &str) -> &str {
    let addr = endpoint
        .split_once('/')
        .map_or(endpoint, |(_, a)| a)
        .split(['#', '?'])
        .next()
        .unwrap_or("");
    addr.rsplit_once(':')
        .map_or(addr, |(h, _)| h)
        .trim_start_matches('[')
        .trim_end_matches(']')
}

/// Whether `endpoint` (`proto/host:port[...]`) listens on loopback only.
pub fn is_loopback(endpoint: &str) -> bool {
    let host = host_of(endpoint);
    host.eq_ignore_ascii_case("localhost")
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

/// Whether `endpoint` names the unspecified address (`0.0.0.0`, `[::]`: every interface).
pub fn is_unspecified(endpoint: &str) -> bool {
    host_of(endpoint)
        .parse::<std::net::IpAddr>()
        .is_ok_and(|ip| ip.is_unspecified())
}

/// The endpoints of a list, or of a per-mode map's entry for `mode` (Zenoh's defaults are
/// such a map: a peer without a `listen` listens on `tcp/[::]:0`, every interface).
fn strings(v: &Value, mode: &str) -> Vec<String> {
    match v {
        Value::Array(a) => a
            .iter()
            .filter_map(|e| e.as_str().map(String::from))
            .collect(),
        Value::Object(m) => m.get(mode).map_or_else(Vec::new, |e| strings(e, mode)),
        _ => Vec::new(),
    }
}

fn get(c: &zenoh::Config, key: &str) -> Value {
    c.get_json(key)
        .ok()
        .and_then(|s| serde_json::from_str(&s).ok())
        .unwrap_or(Value::Null)
}

/// Why the user/password dictionary at `path` authenticates nobody, if it does not: Zenoh
/// demands credentials only from a dictionary that holds a user, so a missing, unreadable
/// or empty file (or one with no `user:password` line) leaves the port open.
fn dictionary_gap(path: &str) -> Option<String> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) => return Some(format!("the password file {path} cannot be read: {e}")),
    };
    let users = text
        .lines()
        .filter_map(|l| l.split_once(':'))
        .filter(|(u, p)| !u.trim().is_empty() && !p.trim().is_empty())
        .count();
    (users == 0).then(|| format!("the password file {path} holds no user:password line"))
}

/// Refuse `c` when it listens beyond loopback and authenticates nobody: neither a
/// user/password dictionary holding at least one user nor TLS with client certificates on
/// every exposed endpoint.
pub fn check_exposure(c: &zenoh::Config) -> Result<(), Exposed> {
    let mode = get(c, "mode");
    let mode = mode.as_str().unwrap_or("peer");
    let exposed: Vec<String> = strings(&get(c, "listen/endpoints"), mode)
        .into_iter()
        .filter(|e| !is_loopback(e))
        .collect();
    if exposed.is_empty() {
        return Ok(());
    }
    let mtls = get(c, "transport/link/tls/enable_mtls") == Value::Bool(true)
        && exposed.iter().all(|e| e.starts_with("tls/"));
    if mtls {
        return Ok(());
    }
    let why = match get(c, "transport/auth/usrpwd/dictionary_file") {
        Value::String(path) => match dictionary_gap(&path) {
            None => return Ok(()),
            Some(why) => why,
        },
        _ => "neither a password file nor TLS with client certificates".to_string(),
    };
    Err(Exposed {
        endpoints: exposed,
        why,
    })
}

/// One user of a secured robot: an operator (may command) or a monitor (may only read).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct User {
    pub name: OperatorId,
    pub password: String,
    pub operator: bool,
}

impl User {
    /// A user with a fresh random password (32 hex digits from the OS).
    pub fn new(name: OperatorId, operator: bool) -> Result<User, LinkError> {
        let mut b = [0u8; 16];
        getrandom::getrandom(&mut b).map_err(|e| LinkError::Secure(format!("randomness: {e}")))?;
        let password = b.iter().map(|x| format!("{x:02x}")).collect();
        Ok(User {
            name,
            password,
            operator,
        })
    }
}

/// A secured robot: who may use it, and where it listens.
#[derive(Clone, Debug)]
pub struct Setup {
    pub robot: RobotId,
    pub listen: Vec<String>,
    pub users: Vec<User>,
}

/// The access-control rule `id`: `permission` for `messages` on `keys`, `flows`.
fn rule(id: &str, messages: &[&str], flows: &[&str], keys: Vec<String>) -> Value {
    json!({"id": id, "messages": messages, "flows": flows, "permission": "allow", "key_exprs": keys})
}

impl Setup {
    /// The robot station's Zenoh config, with the dictionary at `dictionary`.
    pub fn robot_config(&self, dictionary: &Path) -> Value {
        let r = &self.robot;
        let mut rules = Vec::new();
        let mut subjects = Vec::new();
        let mut policies = Vec::new();
        // what the station itself sends: its state, its own declarations, lease replies
        // and clock queries, to every authenticated user
        let all = format!("dexlink/{r}/**");
        rules.push(rule(
            "station-egress",
            &[
                "put",
                "delete",
                "declare_subscriber",
                "declare_queryable",
                "declare_liveliness_subscriber",
                "liveliness_token",
                "query",
                "reply",
                "liveliness_query",
            ],
            &["egress"],
            vec![all],
        ));
        // what anyone authenticated may ask for: the state (subscribe), by this robot's
        // keys or the monitor's `dexlink/*/state/**` (a declaration must lie inside a rule's
        // key expression to pass)
        rules.push(rule(
            "read-state",
            &["declare_subscriber", "liveliness_query"],
            &["ingress"],
            vec![
                format!("dexlink/{r}/state/**"),
                dexlink_common::keyexpr::all_states(),
            ],
        ));
        let mut everyone = Vec::new();
        for u in &self.users {
            let op = &u.name;
            let sid = format!("user-{op}");
            subjects.push(json!({"id": sid, "usernames": [op.as_str()]}));
            everyone.push(sid.clone());
            if u.operator {
                let rid = format!("operator-{op}");
                rules.push(rule(
                    &format!("{rid}-writes"),
                    &["put"],
                    &["ingress"],
                    vec![r.cmd_fingertips(op), r.session_calibration(op)],
                ));
                rules.push(rule(
                    &format!("{rid}-lease"),
                    &["query"],
                    &["ingress"],
                    vec![r.lease(op)],
                ));
                rules.push(rule(
                    &format!("{rid}-liveliness"),
                    &["liveliness_token"],
                    &["ingress"],
                    vec![r.operator_liveliness(op)],
                ));
                rules.push(rule(
                    &format!("{rid}-clock"),
                    &["declare_queryable", "reply"],
                    &["ingress"],
                    vec![r.clock_sync(op)],
                ));
                policies.push(json!({
                    "id": format!("{rid}-policy"),
                    "subjects": [sid],
                    "rules": [
                        format!("{rid}-writes"),
                        format!("{rid}-lease"),
                        format!("{rid}-liveliness"),
                        format!("{rid}-clock"),
                    ],
                }));
            }
        }
        policies.push(json!({
            "id": "everyone",
            "subjects": everyone,
            "rules": ["station-egress", "read-state"],
        }));
        json!({
            "mode": "peer",
            "listen": {"endpoints": self.listen},
            "scouting": {"multicast": {"enabled": false}},
            "transport": {
                "auth": {"usrpwd": {"dictionary_file": dictionary.display().to_string()}},
                "link": {"rx": {"max_message_size": crate::MAX_ZENOH_MESSAGE_BYTES}},
            },
            "access_control": {
                "enabled": true,
                "default_permission": "deny",
                "rules": rules,
                "subjects": subjects,
                "policies": policies,
            },
        })
    }

    /// A user's Zenoh config: its credentials, connecting to `connect`, listening nowhere
    /// (a Zenoh peer's default is every interface).
    pub fn user_config(&self, u: &User, connect: &[String]) -> Value {
        json!({
            "mode": "peer",
            "connect": {"endpoints": connect},
            "listen": {"endpoints": []},
            "scouting": {"multicast": {"enabled": false}},
            "transport": {
                "auth": {"usrpwd": {"user": u.name.as_str(), "password": u.password}},
                "link": {"rx": {"max_message_size": crate::MAX_ZENOH_MESSAGE_BYTES}},
            },
        })
    }

    /// Write `robot.json5`, `users.txt` (the dictionary) and `<user>.json5` per user into
    /// `dir` (created; files readable by their owner only), the users' configs connecting
    /// to `connect`. Returns the paths written.
    /// Refused: a user named twice (the station could not open its dictionary), or a
    /// `connect` endpoint on an unspecified address (`0.0.0.0`, `[::]`: where a station
    /// listens, never where a user can reach it).
    pub fn write(&self, dir: &Path, connect: &[String]) -> Result<Vec<PathBuf>, LinkError> {
        let mut names: Vec<&str> = self.users.iter().map(|u| u.name.as_str()).collect();
        names.sort_unstable();
        if let Some(w) = names.windows(2).find(|w| w[0] == w[1]) {
            return Err(LinkError::Secure(format!(
                "the user {} is named twice",
                w[0]
            )));
        }
        if let Some(e) = connect.iter().find(|e| is_unspecified(e)) {
            return Err(LinkError::Secure(format!(
                "the users would connect to {e}, an address to listen on, not to reach: give --connect with the address they reach the robot at"
            )));
        }
        let io = |e: std::io::Error| LinkError::Secure(format!("writing {}: {e}", dir.display()));
        std::fs::create_dir_all(dir).map_err(io)?;
        let dir = dir.canonicalize().map_err(io)?;
        let dictionary = dir.join("users.txt");
        let mut written = Vec::new();
        let mut put = |name: &str, text: String| -> Result<(), LinkError> {
            let p = dir.join(name);
            write_private(&p, &text).map_err(io)?;
            written.push(p);
            Ok(())
        };
        let dict: String = self
            .users
            .iter()
            .map(|u| format!("{}:{}\n", u.name, u.password))
            .collect();
        put("users.txt", dict)?;
        let pretty = |v: &Value| serde_json::to_string_pretty(v).expect("json serializes");
        put("robot.json5", pretty(&self.robot_config(&dictionary)))?;
        for u in &self.users {
            put(
                &format!("{}.json5", u.name),
                pretty(&self.user_config(u, connect)),
            )?;
        }
        Ok(written)
    }
}

/// Write `text` to `p`, readable and writable by its owner only (it holds passwords).
fn write_private(p: &Path, text: &str) -> std::io::Result<()> {
    use std::io::Write;
    let mut o = std::fs::OpenOptions::new();
    o.write(true).create(true).truncate(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        o.mode(0o600);
    }
    o.open(p)?.write_all(text.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loopback_endpoints() {
        for e in [
            "tcp/127.0.0.1:7447",
            "tcp/localhost:7447",
            "tcp/[::1]:7447",
            "tls/127.0.0.2:7447#iface=lo",
        ] {
            assert!(is_loopback(e), "{e}");
        }
        for e in [
            "tcp/0.0.0.0:7447",
            "tcp/[::]:7447",
            "tcp/10.0.0.5:7447",
            "tcp/robot.lab:7447",
        ] {
            assert!(!is_loopback(e), "{e}");
        }
    }

    fn config(json: Value) -> zenoh::Config {
        zenoh::Config::from_json5(&json.to_string()).unwrap()
    }

    #[test]
    fn exposure_needs_authentication() {
        let open = config(json!({"listen": {"endpoints": ["tcp/0.0.0.0:7447"]}}));
        assert_eq!(
            check_exposure(&open).map_err(|e| e.endpoints),
            Err(vec!["tcp/0.0.0.0:7447".to_string()])
        );
        let local = config(json!({"listen": {"endpoints": ["tcp/127.0.0.1:7447"]}}));
        assert_eq!(check_exposure(&local), Ok(()));
        // Zenoh's own default: a peer listens on every interface
        let default = config(json!({"mode": "peer"}));
        assert!(
            check_exposure(&default).is_err(),
            "{:?}",
            check_exposure(&default)
        );
        let dir = tempfile::tempdir().unwrap();
        let setup = Setup {
            robot: RobotId::new("hand-01").unwrap(),
            listen: vec!["tcp/0.0.0.0:7447".into()],
            users: vec![User::new(OperatorId::new("alice").unwrap(), true).unwrap()],
        };
        let secured = config(setup.robot_config(&dir.path().join("users.txt")));
        // the dictionary must exist and hold a user: an empty one authenticates nobody
        let missing = check_exposure(&secured).unwrap_err();
        assert!(missing.why.contains("cannot be read"), "{missing}");
        std::fs::write(dir.path().join("users.txt"), "").unwrap();
        let empty = check_exposure(&secured).unwrap_err();
        assert!(empty.why.contains("no user:password line"), "{empty}");
        std::fs::write(dir.path().join("users.txt"), "\n:nopassword\nnouser:\n").unwrap();
        assert!(check_exposure(&secured).is_err(), "no whole line");
        std::fs::write(dir.path().join("users.txt"), "alice:secret\n").unwrap();
        assert_eq!(check_exposure(&secured), Ok(()));
        // TLS without client certificates authenticates nobody
        let tls = config(json!({
            "listen": {"endpoints": ["tls/0.0.0.0:7447"]},
            "transport": {"link": {"tls": {"enable_mtls": false}}},
        }));
        assert!(check_exposure(&tls).is_err());
        let mtls = config(json!({
            "listen": {"endpoints": ["tls/0.0.0.0:7447"]},
            "transport": {"link": {"tls": {"enable_mtls": true}}},
        }));
        assert_eq!(check_exposure(&mtls), Ok(()));
    }

    #[test]
    fn written_files_are_private_and_load() {
        let dir = tempfile::tempdir().unwrap();
        let setup = Setup {
            robot: RobotId::new("hand-01").unwrap(),
            listen: vec!["tcp/127.0.0.1:7447".into()],
            users: vec![
                User::new(OperatorId::new("alice").unwrap(), true).unwrap(),
                User::new(OperatorId::new("watcher").unwrap(), false).unwrap(),
            ],
        };
        let files = setup
            .write(dir.path(), &["tcp/127.0.0.1:7447".into()])
            .unwrap();
        assert_eq!(files.len(), 4);
        for f in &files {
            #[cfg(unix)]
            {
                use std::os::unix::fs::PermissionsExt;
                let mode = std::fs::metadata(f).unwrap().permissions().mode() & 0o777;
                assert_eq!(mode, 0o600, "{}", f.display());
            }
            if f.extension().is_some_and(|e| e == "json5") {
                zenoh::Config::from_file(f).unwrap();
            }
        }
        let dict = std::fs::read_to_string(dir.path().join("users.txt")).unwrap();
        assert!(
            dict.starts_with("alice:") && dict.contains("\nwatcher:"),
            "{dict}"
        );
        assert_ne!(setup.users[0].password, setup.users[1].password);
        // connecting users to where the robot listens on every interface is refused
        let e = setup
            .write(dir.path(), &["tcp/0.0.0.0:7447".into()])
            .unwrap_err();
        assert!(e.to_string().contains("--connect"), "{e}");
        assert!(is_unspecified("tcp/[::]:7447") && !is_unspecified("tcp/10.0.0.5:7447"));
        // a user named twice is refused
        let mut twice = setup.clone();
        twice
            .users
            .push(User::new(OperatorId::new("alice").unwrap(), false).unwrap());
        let e = twice
            .write(dir.path(), &["tcp/127.0.0.1:7447".into()])
            .unwrap_err();
        assert!(e.to_string().contains("alice is named twice"), "{e}");
    }
}
