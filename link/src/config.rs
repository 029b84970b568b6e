//! The Zenoh session configuration of every dexlink process.
//!
//! A Zenoh JSON5 file (`--zenoh-config FILE`, or the `ZENOH_CONFIG` environment variable,
//! the name Zenoh's own tools read) is taken as the whole Zenoh configuration (TLS,
//! authentication, access control, timeouts: `deploy/` has examples); without one, dexlink's
//! defaults apply: peer mode and multicast scouting off. The 64 KiB largest message holds
//! either way: a file that allows more (Zenoh's own default is 1 GiB, reassembled before
//! anything can refuse it) is lowered to it. The endpoints given on the command line
//! (`--listen`, `--connect`) then replace the file's, where any are given.

use dexlink_common::RobotId;
use std::path::{Path, PathBuf};

/// Why a link could not be set up or a query not be answered.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("reading the Zenoh config {path}")]
    ConfigFile {
        path: PathBuf,
        #[source]
        source: zenoh::Error,
    },
    #[error("Zenoh config: setting {key}")]
    ConfigKey {
        key: &'static str,
        #[source]
        source: zenoh::Error,
    },
    #[error("opening the Zenoh session")]
    Open(#[source] zenoh::Error),
    #[error("declaring {what}")]
    Declare {
        what: &'static str,
        #[source]
        source: zenoh::Error,
    },
    #[error("encoding a message")]
    Codec(#[from] dexlink_common::CodecError),
    #[error(
        "robot {0} did not answer the lease request within {1:?} (is its station running and reachable?)"
    )]
    NoLeaseReply(RobotId, std::time::Duration),
    #[error("{0}")]
    Secure(String),
    #[error(transparent)]
    Exposed(#[from] crate::secure::Exposed),
}

/// How a process opens its Zenoh session.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct SessionConfig {
    /// A Zenoh JSON5 config file; `None`: dexlink's defaults (peer, multicast scouting off).
    pub file: Option<PathBuf>,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447`; empty: the file's (or none).
    pub listen: Vec<String>,
    /// Endpoints to connect to (a router or the other station); empty: the file's (or none).
    pub connect: Vec<String>,
    /// Open even when listening beyond loopback without authentication (`--insecure`;
    /// logged as a warning). Off: such a session is refused, see
    /// [`crate::secure::check_exposure`].
    pub insecure: bool,
}

/// The largest message a dexlink session reassembles, bytes (16 times the codec's
/// [`dexlink_common::MAX_MESSAGE_BYTES`]): a larger one is dropped by Zenoh. A config file
/// may set less, never more.
pub const MAX_ZENOH_MESSAGE_BYTES: usize = 64 * 1024;

/// The environment variable naming a Zenoh config file when `--zenoh-config` is not given.
pub const ZENOH_CONFIG_ENV: &str = "ZENOH_CONFIG";

impl SessionConfig {
    /// Endpoints only, dexlink's defaults for the rest.
    pub fn endpoints(listen: Vec<String>, connect: Vec<String>) -> SessionConfig {
        SessionConfig {
            file: None,
            listen,
            connect,
            insecure: false,
        }
    }

    /// The file of `--zenoh-config`, else the one `ZENOH_CONFIG` names (an empty variable
    /// counts as unset).
    pub fn with_file(mut self, flag: Option<PathBuf>) -> SessionConfig {
        self.file = flag.or_else(|| {
            std::env::var_os(ZENOH_CONFIG_ENV)
                .filter(|v| !v.is_empty())
                .map(PathBuf::from)
        });
        self
    }

    /// The Zenoh configuration this describes.
    pub fn zenoh_config(&self) -> Result<zenoh::Config, LinkError> {
        let mut c = match &self.file {
            Some(p) => load_file(p)?,
            None => {
                let mut c = zenoh::Config::default();
                set(&mut c, "mode", r#""peer""#)?;
                set(&mut c, "scouting/multicast/enabled", "false")?;
                c
            }
        };
        // Zenoh reassembles up to 1 GiB by default before anything can refuse it; nothing
        // dexlink sends is over the codec's 4 KiB
        let rx = "transport/link/rx/max_message_size";
        let allowed = c
            .get_json(rx)
            .ok()
            .and_then(|v| v.trim().parse::<usize>().ok());
        if allowed.is_none_or(|n| n > MAX_ZENOH_MESSAGE_BYTES) {
            set(&mut c, rx, &MAX_ZENOH_MESSAGE_BYTES.to_string())?;
        }
        let json = |v: &[String]| serde_json::to_string(v).expect("strings serialize");
        if !self.listen.is_empty() || self.file.is_none() {
            set(&mut c, "listen/endpoints", &json(&self.listen))?;
        }
        if !self.connect.is_empty() || self.file.is_none() {
            set(&mut c, "connect/endpoints", &json(&self.connect))?;
        }
        Ok(c)
    }

    /// Open the session: refused when it would listen beyond loopback with no
    /// authentication ([`crate::secure::check_exposure`]) unless [`Self::insecure`], which
    /// is then logged as a warning.
    pub fn open(&self) -> Result<zenoh::Session, LinkError> {
        use zenoh::Wait;
        let c = self.zenoh_config()?;
        if let Err(e) = crate::secure::check_exposure(&c) {
            if !self.insecure {
                return Err(e.into());
            }
            tracing::warn!(target: "dexlink::link", "--insecure: {e}");
        }
        zenoh::open(c).wait().map_err(LinkError::Open)
    }
}

fn load_file(p: &Path) -> Result<zenoh::Config, LinkError> {
    zenoh::Config::from_file(p).map_err(|source| LinkError::ConfigFile {
        path: p.to_path_buf(),
        source,
    })
}

fn set(c: &mut zenoh::Config, key: &'static str, value: &str) -> Result<(), LinkError> {
    c.insert_json5(key, value)
        .map_err(|source| LinkError::ConfigKey { key, source })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn get(c: &zenoh::Config, key: &str) -> String {
        c.get_json(key).unwrap()
    }

    #[test]
    fn defaults_are_peer_without_multicast_with_the_given_endpoints() {
        let c = SessionConfig::endpoints(vec!["tcp/127.0.0.1:7447".into()], vec![])
            .zenoh_config()
            .unwrap();
        assert_eq!(get(&c, "mode"), r#""peer""#);
        assert_eq!(get(&c, "scouting/multicast/enabled"), "false");
        assert!(get(&c, "listen/endpoints").contains("tcp/127.0.0.1:7447"));
        assert_eq!(get(&c, "transport/link/rx/max_message_size"), "65536");
    }

    /// Two sessions on loopback, the receiver's from a hand-written config file that says
    /// nothing of message sizes (the campaign's case): a 1 MiB put is dropped by the
    /// receiver's Zenoh, never reassembled or delivered; a small one after it arrives.
    #[test]
    fn an_oversized_message_is_dropped_by_the_transport() {
        use std::sync::{Arc, Mutex};
        use zenoh::Wait;
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let ep = format!("tcp/127.0.0.1:{port}");
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("hand-written.json5");
        std::fs::write(
            &file,
            format!(
                r#"{{ mode: "peer", listen: {{ endpoints: ["{ep}"] }}, scouting: {{ multicast: {{ enabled: false }} }} }}"#
            ),
        )
        .unwrap();
        let rx = SessionConfig {
            file: Some(file),
            ..Default::default()
        }
        .open()
        .unwrap();
        let tx = SessionConfig::endpoints(vec![], vec![ep]).open().unwrap();
        let got: Arc<Mutex<Vec<usize>>> = Arc::default();
        let g = got.clone();
        let _sub = rx
            .declare_subscriber("dexlink/test/big")
            .callback(move |s| g.lock().unwrap().push(s.payload().len()))
            .wait()
            .unwrap();
        std::thread::sleep(std::time::Duration::from_millis(500));
        tx.put("dexlink/test/big", vec![7u8; 1 << 20])
            .wait()
            .unwrap();
        tx.put("dexlink/test/big", vec![1u8; 100]).wait().unwrap();
        let until = std::time::Instant::now() + std::time::Duration::from_secs(5);
        while got.lock().unwrap().is_empty() && std::time::Instant::now() < until {
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        std::thread::sleep(std::time::Duration::from_millis(300));
        assert_eq!(
            *got.lock().unwrap(),
            vec![100],
            "only the small message arrives"
        );
    }

    #[test]
    fn a_file_is_read_and_command_line_endpoints_go_on_top() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("z.json5");
        std::fs::write(
            &p,
            r#"{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:1"] },
                 listen: { endpoints: ["tcp/127.0.0.1:2"] } }"#,
        )
        .unwrap();
        let file_only = SessionConfig {
            file: Some(p.clone()),
            ..Default::default()
        };
        let c = file_only.zenoh_config().unwrap();
        assert_eq!(get(&c, "mode"), r#""client""#);
        // the file says nothing of the largest message: dexlink's bound, not Zenoh's 1 GiB
        let rx = "transport/link/rx/max_message_size";
        assert_eq!(get(&c, rx), MAX_ZENOH_MESSAGE_BYTES.to_string());
        assert!(get(&c, "connect/endpoints").contains("tcp/127.0.0.1:1"));
        let over = SessionConfig {
            file: Some(p),
            listen: vec![],
            connect: vec!["tcp/127.0.0.1:3".into()],
            ..Default::default()
        };
        let c = over.zenoh_config().unwrap();
        let connect = get(&c, "connect/endpoints");
        assert!(
            connect.contains(":3") && !connect.contains(":1"),
            "{connect}"
        );
        assert!(
            get(&c, "listen/endpoints").contains(":2"),
            "the file's listen stays"
        );
    }

    /// A file may lower the largest message, never raise it.
    #[test]
    fn a_file_cannot_raise_the_message_bound() {
        let dir = tempfile::tempdir().unwrap();
        let rx = "transport/link/rx/max_message_size";
        for (asked, held) in [(1usize << 28, MAX_ZENOH_MESSAGE_BYTES), (8192, 8192)] {
            let p = dir.path().join("z.json5");
            std::fs::write(
                &p,
                format!("{{ transport: {{ link: {{ rx: {{ max_message_size: {asked} }} }} }} }}"),
            )
            .unwrap();
            let c = SessionConfig {
                file: Some(p),
                ..Default::default()
            };
            assert_eq!(get(&c.zenoh_config().unwrap(), rx), held.to_string());
        }
    }

    #[test]
    fn listening_exposed_without_authentication_is_refused() {
        let exposed = SessionConfig::endpoints(vec!["tcp/0.0.0.0:7447".into()], vec![]);
        let e = exposed.open().unwrap_err();
        assert!(matches!(e, LinkError::Exposed(_)), "{e}");
        assert!(e.to_string().contains("--insecure"), "{e}");
    }

    #[test]
    fn a_missing_or_broken_file_is_a_clear_error() {
        let missing = SessionConfig {
            file: Some("/nonexistent/dexlink.json5".into()),
            ..Default::default()
        };
        let e = missing.zenoh_config().unwrap_err();
        assert!(e.to_string().contains("/nonexistent/dexlink.json5"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.json5");
        std::fs::write(&p, "{ mode: ").unwrap();
        let broken = SessionConfig {
            file: Some(p),
            ..Default::default()
        };
        assert!(matches!(
            broken.zenoh_config(),
            Err(LinkError::ConfigFile { .. })
        ));
    }
}
