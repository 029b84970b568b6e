//! Two sites on loopback with the files of `deploy/` as they are (the secrets made by
//! `deploy/make-secrets.sh`, `zenohd` at site A, the robot's, and at site B, the
//! operators', router to router over TLS with mutual authentication), optionally with an
//! emulated link between the routers: what the across-sites tests and the `netem` binary
//! run. The router is the workspace's own `dexlink-router` (Zenoh's router mode with
//! `zenohd`'s command line), or the `zenohd` that `ZENOHD` names ([`router_bin`]).

use crate::{Kill, free_port, station_bin};
use dexlink_common::RobotId;
use dexlink_link::SessionConfig;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// The router binary the tests run: the `zenohd` that `ZENOHD` names (1.10.2, as `.ci/run`
/// sets it for a second run of these tests), else this build's `dexlink-router`.
pub fn router_bin() -> PathBuf {
    match std::env::var_os("ZENOHD").filter(|v| !v.is_empty()) {
        Some(p) => p.into(),
        None => station_bin("dexlink-router"),
    }
}

/// The repository's `deploy/` folder.
pub fn deploy() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy")
}

/// A router ([`router_bin`]) with `config` and `args`, its log (stderr) to `log`.
pub fn router(config: &Path, args: &[String], log: &Path) -> Kill {
    Kill(
        Command::new(router_bin())
            .arg("-c")
            .arg(config)
            .args(args)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(log).unwrap())
            .spawn()
            .unwrap(),
    )
}

/// Wait (bounded) until the robot's status reaches site B (`secrets`' monitor user at
/// `b_ep`): the robot is up and both routers carry its state.
pub fn wait_for_robot(secrets: &Path, b_ep: &str) {
    let m = session(&secrets.join("site-b/monitor-1.json5"), b_ep);
    let seen = Arc::new(AtomicU64::new(0));
    let s2 = seen.clone();
    let _sub = m
        .declare_subscriber(RobotId::new("hand-01").unwrap().state_status())
        .callback(move |_| {
            s2.fetch_add(1, Ordering::Relaxed);
        })
        .wait()
        .unwrap();
    let start = Instant::now();
    while seen.load(Ordering::Relaxed) == 0 {
        assert!(
            start.elapsed() < Duration::from_secs(15),
            "the robot's status never reached site B"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Wait (bounded) until something listens on 127.0.0.1:`port`.
pub fn wait_for_port(port: u16) {
    let start = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            start.elapsed() < Duration::from_secs(15),
            "nothing listens on {port}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A session with the Zenoh config `file`, connected to `connect`.
pub fn session(file: &Path, connect: &str) -> zenoh::Session {
    let c = SessionConfig {
        file: Some(file.to_path_buf()),
        connect: vec![connect.to_string()],
        ..Default::default()
    };
    c.open().unwrap()
}

/// Both sites' routers running on loopback with fresh secrets.
#[derive(Debug)]
pub struct Sites {
    /// The secrets folder (`make-secrets.sh`'s output: configs, dictionaries, certificates).
    pub s: PathBuf,
    /// Site A's TLS listener (for site B's router), and where site B's router connects to
    /// reach it: the same port, or an emulated link's ([`Sites::with_link`]).
    pub a_tls: u16,
    pub a_link: u16,
    /// Site A's loopback endpoint (the robot station's), site B's (operators', monitors'),
    /// and site B's TLS endpoint (the operators' certificate-and-password login).
    pub a_ep: String,
    pub b_ep: String,
    pub b_tls: String,
    _a: Kill,
    pub b: Option<Kill>,
    /// The emulated link between the routers, if any.
    pub link: Option<Arc<crate::DelayProxy>>,
}

impl Sites {
    /// Both routers, site B's connected straight to site A's.
    pub fn start(dir: &Path) -> Sites {
        Sites::with_link(dir, None)
    }

    /// Both routers, site B's reaching site A's through the user-space link emulator with
    /// `link`'s profile and seed (its TLS runs through it unchanged), if given.
    pub fn with_link(dir: &Path, link: Option<(crate::Profile, u64)>) -> Sites {
        let s = dir.join("secrets");
        let made = Command::new("bash")
            .arg(deploy().join("make-secrets.sh"))
            .arg(&s)
            .output()
            .unwrap();
        assert!(
            made.status.success(),
            "{}",
            String::from_utf8_lossy(&made.stderr)
        );
        for f in [
            "site-a/robot.json5",
            "site-b/alice.json5",
            "site-b/monitor-1.json5",
        ] {
            zenoh::Config::from_file(s.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        }
        let (a_tls, a_tcp, b_tcp) = (free_port(), free_port(), free_port());
        let a_ep = format!("tcp/127.0.0.1:{a_tcp}");
        let b_ep = format!("tcp/127.0.0.1:{b_tcp}");
        let a = router(
            &s.join("site-a/router.json5"),
            &[
                "-l".into(),
                format!("tls/127.0.0.1:{a_tls}"),
                "-l".into(),
                a_ep.clone(),
            ],
            &dir.join("router-a.log"),
        );
        wait_for_port(a_tcp);
        let link = link.map(|(p, seed)| {
            Arc::new(crate::DelayProxy::with_profile(a_tls, p, seed).expect("the link emulator"))
        });
        let mut sites = Sites {
            s,
            a_tls,
            a_link: link.as_ref().map_or(a_tls, |l| l.port()),
            a_ep,
            b_ep,
            b_tls: format!("tls/localhost:{}", free_port()),
            _a: a,
            b: None,
            link,
        };
        sites.start_b(&dir.join("router-b.log"));
        sites
    }

    /// (Re)start site B's router.
    pub fn start_b(&mut self, log: &Path) {
        self.b = Some(router(
            &self.s.join("site-b/router.json5"),
            &[
                "-l".into(),
                self.b_ep.clone(),
                "-l".into(),
                self.b_tls.replace("localhost", "127.0.0.1"),
                "-e".into(),
                format!("tls/localhost:{}", self.a_link),
            ],
            log,
        ));
        let port = self.b_ep.rsplit(':').next().unwrap().parse().unwrap();
        wait_for_port(port);
    }

    /// [`wait_for_robot`] at these sites.
    pub fn wait_for_robot(&self) {
        wait_for_robot(&self.s, &self.b_ep);
    }

    /// The robot station binary at site A for `duration` s, its summary, recording and
    /// stderr in `dir`.
    pub fn robot(&self, dir: &Path, duration: &str) -> Kill {
        Kill(
            Command::new(station_bin("robot-station"))
                .args(["run", "--robot", "hand-01", "--duration", duration])
                .arg("--zenoh-config")
                .arg(self.s.join("site-a/robot.json5"))
                .args(["--connect", &self.a_ep])
                .arg("--json")
                .arg(dir.join("robot.json"))
                .arg("--record")
                .arg(dir.join("robot.mcap"))
                .stdout(Stdio::null())
                .stderr(std::fs::File::create(dir.join("robot.err")).unwrap())
                .spawn()
                .unwrap(),
        )
    }

    /// The operator station binary replaying the bundled recording as `who` at site B.
    pub fn operator(&self, dir: &Path, who: &str) -> Kill {
        Kill(
            Command::new(station_bin("operator-station"))
                .args(["replay", "--robot", "hand-01", "--operator", who])
                .arg("--zenoh-config")
                .arg(self.s.join(format!("site-b/{who}.json5")))
                .args(["--connect", &self.b_ep])
                .stdout(Stdio::piped())
                .stderr(std::fs::File::create(dir.join(format!("{who}.err"))).unwrap())
                .spawn()
                .unwrap(),
        )
    }
}
