//! # dexlink-system-tests
//!
//! System tests across the stations (end to end, network emulation, faults) live in
//! `tests/tests/`; the demo's, which needs the launcher's binary, in `launcher/tests/`. This
//! library holds their shared helpers: [`station_bin`] finds the station binaries.
//!
//! [`DelayProxy`]: user-space network emulation for TCP (this kernel has no `netem`): a
//! loopback proxy that holds every chunk it forwards for its [`Profile`]'s delay (jitter
//! from a distribution, loss as a retransmission stall, partitions, a bandwidth limit),
//! released in order (TCP cannot reorder or lose), so a Zenoh link through it sees latency
//! with jitter and the bunching that jitter causes on a stream; [`udp::UdpProxy`] is its
//! datagram counterpart. Bounded: their threads stop when the proxy is dropped or either
//! side closes. [`free_port`]: a free loopback port, for the tests of every crate.
//! [`lab_json`]: run the lab's commands as a user does.
//! [`netem`]: one run of the Fig. 5 sequence over an emulated link, with its figures;
//! [`sites`]: both sites' routers with `deploy/`'s files; [`tracking`]: the tracking
//! figures.

pub mod netem;
pub mod sites;
pub mod tracking;
pub mod udp;

use dexlink_common::rng::Rng;
use std::io::{Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// A station binary (`robot-station`, `operator-station`) of this build, in the target
/// folder beside the test's own executable (`target/<profile>/deps/..`). `cargo test
/// --workspace` builds both, for the station crates' own integration tests.
pub fn station_bin(name: &str) -> std::path::PathBuf {
    let exe = std::env::current_exe().expect("the test's own path");
    // a test runs from target/<profile>/deps, a binary (netem) from target/<profile>
    let here = exe.parent().expect("the executable's folder");
    let dir = match here.file_name() {
        Some(n) if n == "deps" => here.parent().expect("target/<profile>"),
        _ => here,
    };
    let p = dir.join(name);
    assert!(
        p.exists(),
        "{} is not built: run the tests with `cargo test --workspace` (or `cargo build --bins` first)",
        p.display()
    );
    p
}

static MACHINE: std::sync::RwLock<()> = std::sync::RwLock::new(());

/// Hold the machine alone while the guard lives: what a multi-process system test takes
/// first. `cargo test` runs a binary's tests on parallel threads (binaries one after
/// another), and these tests measure real timing (loop deadlines, loopback latency, a
/// publisher that drops on congestion), so none of them runs beside another test of its
/// binary. A test that panicked while holding it does not stop the others (the lock's
/// poison is ignored: each test asserts its own outcome).
pub fn alone() -> std::sync::RwLockWriteGuard<'static, ()> {
    MACHINE
        .write()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// A child process killed (and reaped) when dropped, so no test leaves one behind.
#[derive(Debug)]
pub struct Kill(pub std::process::Child);

impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Run the `lab` binary as a user does, with `args` and `--json` into a temporary file,
/// its output discarded, within `deadline` (panics if it fails or overruns): the JSON it
/// wrote.
pub fn lab_json(args: &[&std::ffi::OsStr], deadline: Duration) -> serde_json::Value {
    let dir = tempfile::tempdir().expect("a temporary folder");
    let json = dir.path().join("out.json");
    let child = Kill(
        std::process::Command::new(station_bin("lab"))
            .args(args)
            .arg("--json")
            .arg(&json)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("starting lab"),
    );
    let (st, _) = wait(child, deadline);
    assert!(st.success(), "lab {args:?} failed: {st}");
    let text = std::fs::read_to_string(&json).expect("lab's JSON");
    serde_json::from_str(&text).expect("lab's JSON parses")
}

/// Wait for a child with a deadline (panics past it); its exit status and stdout.
pub fn wait(mut k: Kill, deadline: Duration) -> (std::process::ExitStatus, String) {
    let start = Instant::now();
    let status = loop {
        if let Some(s) = k.0.try_wait().expect("polling the child") {
            break s;
        }
        assert!(
            start.elapsed() < deadline,
            "process did not finish in {deadline:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut out = String::new();
    if let Some(mut o) = k.0.stdout.take() {
        o.read_to_string(&mut out).expect("the child's stdout");
    }
    (status, out)
}

/// End a station as Ctrl-C does (SIGINT: it finishes its recording and writes its summary)
/// once the test holds what it proves, rather than waiting out its fixed `--duration`; then
/// [`wait`] for it.
pub fn interrupt(k: Kill, deadline: Duration) -> (std::process::ExitStatus, String) {
    let sent = std::process::Command::new("kill")
        .arg("-INT")
        .arg(k.0.id().to_string())
        .status()
        .expect("running kill");
    assert!(sent.success(), "SIGINT could not be sent");
    wait(k, deadline)
}

/// [`wait`], its stdout only.
pub fn finish(k: Kill, deadline: Duration) -> String {
    wait(k, deadline).1
}

/// The largest step of a played fingertip between consecutive ticks, mm.
pub fn largest_played_step_mm(ticks: &[dexlink_common::record::TickRecord]) -> f64 {
    let mut largest: f64 = 0.0;
    for w in ticks.windows(2) {
        for (a, b) in w[0]
            .x_o_played
            .as_slice()
            .iter()
            .zip(w[1].x_o_played.as_slice())
        {
            let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
            largest = largest.max(d);
        }
    }
    largest
}

/// The staleness machine's blend, as a speed: 0.5 mm per 4 ms tick, mm/s. "No step in the
/// played command" is no fingertip faster than this between two ticks (the recorded
/// stream itself stays well under it), judged by [`largest_played_speed_mm_s`].
pub const BLEND_MM_S: f64 = 0.5 / 0.004;

/// The largest speed of a played fingertip between consecutive ticks (the step over the
/// time between them), mm/s.
pub fn largest_played_speed_mm_s(ticks: &[dexlink_common::record::TickRecord]) -> f64 {
    ticks
        .windows(2)
        .map(|w| {
            let dt = (w[1].time_ns.saturating_sub(w[0].time_ns) as f64 * 1e-9).max(1e-6);
            largest_played_step_mm(w) / dt
        })
        .fold(0.0, f64::max)
}

/// Panics, listing every offending tick ([`speeds_over`]), if a played fingertip moved
/// faster than the blend ([`BLEND_MM_S`], to 0.1 %) between two of `ticks`: the system
/// tests' "no step in the played command".
pub fn assert_no_step(ticks: &[dexlink_common::record::TickRecord]) {
    let fastest = largest_played_speed_mm_s(ticks);
    let bound = BLEND_MM_S * 1.001;
    assert!(
        fastest <= bound,
        "the played command moved at {fastest} mm/s: {:#?}",
        speeds_over(ticks, bound)
    );
}

/// An interruption of a recorded stream: the first LIVE tick, the first tick after it not
/// LIVE, and the first LIVE tick after that, if any (panics if never LIVE, or never left).
pub fn outage(ticks: &[dexlink_common::record::TickRecord]) -> (usize, usize, Option<usize>) {
    use dexlink_common::wire::Staleness;
    let live = |i: usize| ticks[i].staleness == Staleness::Live;
    let first = (0..ticks.len()).find(|&i| live(i)).expect("went LIVE");
    let cut = (first..ticks.len()).find(|&i| !live(i)).expect("left LIVE");
    (first, cut, (cut..ticks.len()).find(|&i| live(i)))
}

/// How many of `ticks` are LIVE.
pub fn live_ticks(ticks: &[dexlink_common::record::TickRecord]) -> usize {
    use dexlink_common::wire::Staleness;
    ticks
        .iter()
        .filter(|t| t.staleness == Staleness::Live)
        .count()
}

/// Every tick where a played fingertip moved faster than `mm_s` since the tick before,
/// described (tick, states, the jitter buffer's target and delay, the tick's lateness):
/// what a failed "no step" assertion prints.
pub fn speeds_over(ticks: &[dexlink_common::record::TickRecord], mm_s: f64) -> Vec<String> {
    ticks
        .windows(2)
        .filter_map(|w| {
            let speed = largest_played_speed_mm_s(w);
            (speed > mm_s).then(|| {
                format!(
                    "tick {} {:?} -> {:?}: {:.3} mm at {speed:.0} mm/s, target {:.1} ms, delay {:.1} ms, period error {:.0} us, {:.1} ms after the tick before",
                    w[1].tick,
                    w[0].staleness,
                    w[1].staleness,
                    largest_played_step_mm(w),
                    w[1].buffer_target_ms,
                    w[1].buffer_delay_ms,
                    w[1].period_error_us,
                    (w[1].time_ns - w[0].time_ns) as f64 * 1e-6
                )
            })
        })
        .collect()
}

/// A robot station around the simulated hand holding the screwdriver, listening on
/// 127.0.0.1:`port`, recording to `mcap`, stopped after `duration_s` at the latest (what the
/// network-emulation tests and the `netem` binary run in-process).
pub fn sim_station(
    robot: &str,
    port: u16,
    mcap: &std::path::Path,
    duration_s: f64,
) -> dexlink_robot_station::station::StationConfig {
    dexlink_robot_station::station::StationConfig {
        live: None,
        robot: dexlink_common::RobotId::new(robot).expect("a valid robot id"),
        link: dexlink_link::SessionConfig::endpoints(vec![format!("tcp/127.0.0.1:{port}")], vec![]),
        object: dexlink_sim::ObjectSpec::load("screwdriver").expect("the bundled screwdriver"),
        record: Some(mcap.to_path_buf()),
        settings: Default::default(),
        hand: dexlink_common::HandModel::default_hand(),
        duration_s: Some(duration_s),
        realtime: false,
    }
}

/// The typed tick records of a robot station's MCAP file and its schema names, read
/// linearly (so a file cut short by a kill reads up to its last whole record).
pub fn mcap_ticks(
    path: &std::path::Path,
) -> (Vec<dexlink_common::record::TickRecord>, Vec<String>) {
    let bytes = std::fs::read(path).expect("reading the MCAP file");
    let mut out = Vec::new();
    let mut schemas = Vec::new();
    for m in mcap::MessageStream::new(&bytes).expect("an MCAP file") {
        let Ok(m) = m else { break };
        if let Some(s) = m
            .channel
            .schema
            .as_ref()
            .filter(|s| !schemas.contains(&s.name))
        {
            schemas.push(s.name.clone());
        }
        if m.channel.topic == "/dexlink/tick" {
            out.push(serde_json::from_slice(&m.data).expect("a dexlink tick record"));
        }
    }
    (out, schemas)
}

/// Every message on `topic` of a robot station's MCAP file, as JSON, read linearly: the
/// JSON channels as they are, `foxglove.Log` (protobuf) decoded into its JSON form
/// (`timestamp {sec, nsec}`, `level` 1-5, `message`, `name`).
pub fn mcap_topic(path: &std::path::Path, topic: &str) -> Vec<serde_json::Value> {
    use foxglove::Decode;
    let bytes = std::fs::read(path).expect("reading the MCAP file");
    let mut out = Vec::new();
    for m in mcap::MessageStream::new(&bytes).expect("an MCAP file") {
        let Ok(m) = m else { break };
        if m.channel.topic != topic {
            continue;
        }
        let schema = m.channel.schema.as_ref().map(|s| s.name.as_str());
        if m.channel.message_encoding == "protobuf" && schema == Some("foxglove.Log") {
            let l = foxglove::messages::Log::decode(&m.data[..]).expect("a foxglove.Log");
            let ts = l.timestamp.unwrap_or_default();
            out.push(serde_json::json!({
                "timestamp": {"sec": ts.sec(), "nsec": ts.nsec()},
                "level": l.level,
                "message": l.message,
                "name": l.name,
            }));
        } else {
            out.push(serde_json::from_slice(&m.data).expect("a JSON message"));
        }
    }
    out
}

/// A process's resident memory now and at its peak (`VmRSS`, `VmHWM` in /proc), kB.
pub fn rss_kb(pid: u32) -> Option<(u64, u64)> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let field = |name: &str| -> Option<u64> {
        let line = text.lines().find(|l| l.starts_with(name))?;
        line.split_whitespace().nth(1)?.parse().ok()
    };
    Some((field("VmRSS:")?, field("VmHWM:")?))
}

/// A TCP port on 127.0.0.1 that was free a moment ago (bound, read and released), for a
/// test's Zenoh endpoint.
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("bind a loopback port")
}

/// One-way delay of every forwarded chunk: `base_ms` ± `jitter_ms`, uniform.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Delay {
    pub base_ms: f64,
    pub jitter_ms: f64,
}

/// How a chunk's delay varies about the base.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Jitter {
    /// ± this, uniform, ms.
    Uniform(f64),
    /// Normal with this standard deviation, clipped at ± `clip`, ms.
    Normal { sd: f64, clip: f64 },
    /// Heavy-tailed (Pareto, shape 1.5): mostly about `scale`, now and then up to `cap`, ms.
    HeavyTail { scale: f64, cap: f64 },
}

/// A one-way link: delay, jitter, and loss as TCP shows it (a lost segment is resent once the
/// sender sees it lost, and everything behind it waits: a stall, not a gap; see
/// [`Profile::recovery_ms`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Profile {
    pub name: &'static str,
    pub base_ms: f64,
    pub jitter: Jitter,
    /// Probability that a chunk is lost once and resent after [`Profile::recovery_ms`].
    pub loss: f64,
    /// Partitions: the link goes silent for `min..max` s about every `every_s` s.
    pub partitions: Option<(f64, f64, f64)>,
    /// A bandwidth limit, bytes/s: each chunk waits until the link has sent the ones
    /// ahead of it (`n / rate` each), as a bottleneck's queue does.
    pub rate_bytes_s: Option<f64>,
}

impl Profile {
    /// The named profiles of issue 18: `lan`, `wifi`, `cross-continent`, `lossy`, `flaky`.
    pub fn named(name: &str) -> Option<Profile> {
        let p = |name, base_ms, jitter, loss| Profile {
            name,
            base_ms,
            jitter,
            loss,
            partitions: None,
            rate_bytes_s: None,
        };
        Some(match name {
            "lan" => p("lan", 0.2, Jitter::Uniform(0.05), 0.0),
            "wifi" => p(
                "wifi",
                3.0,
                Jitter::HeavyTail {
                    scale: 1.0,
                    cap: 50.0,
                },
                0.01,
            ),
            "cross-continent" => p(
                "cross-continent",
                80.0,
                Jitter::Normal {
                    sd: 10.0,
                    clip: 20.0,
                },
                0.005,
            ),
            "lossy" => p("lossy", 20.0, Jitter::Uniform(2.0), 0.05),
            "flaky" => Profile {
                partitions: Some((0.5, 3.0, 6.0)),
                ..p("flaky", 0.2, Jitter::Uniform(0.05), 0.0)
            },
            _ => return None,
        })
    }

    /// Every named profile.
    pub fn all() -> Vec<Profile> {
        ["lan", "wifi", "cross-continent", "lossy", "flaky"]
            .iter()
            .filter_map(|n| Profile::named(n))
            .collect()
    }

    /// How long a lost segment stalls the stream, ms: Linux's loss detection on a stream
    /// that keeps sending (RACK-TLP, RFC 8985, the default since Linux 4.18) marks a segment
    /// lost once a later one is acknowledged and a round trip and a quarter (the reordering
    /// window) have passed since it was sent; the resent copy then takes the one-way delay,
    /// as the original would have. The glove's next frame follows 10 ms later, so the stall
    /// is `max(10 ms + RTT, 1.25 RTT)`, the RTT twice the base delay (a symmetric link):
    /// 16 ms on `wifi`, 50 on `lossy`, 200 on `cross-continent`. (The 200 ms minimum
    /// retransmission timeout applies only where nothing follows the lost segment: not to a
    /// 100 Hz stream.)
    pub fn recovery_ms(&self) -> f64 {
        let rtt = 2.0 * self.base_ms;
        (GLOVE_FRAME_MS + rtt).max(1.25 * rtt)
    }

    /// One chunk's delay, ms.
    pub fn sample_ms(&self, rng: &mut Rng) -> f64 {
        self.sample(rng).0
    }

    /// One chunk's delay, ms, and whether it was lost once (and stalled).
    pub fn sample(&self, rng: &mut Rng) -> (f64, bool) {
        let j = match self.jitter {
            Jitter::Uniform(j) => j * (2.0 * rng.uniform() - 1.0),
            Jitter::Normal { sd, clip } => (sd * rng.normal()).clamp(-clip, clip),
            Jitter::HeavyTail { scale, cap } => {
                let u = rng.uniform().max(1e-12);
                (scale * (u.powf(-1.0 / 1.5) - 1.0)).min(cap)
            }
        };
        let lost = rng.uniform() < self.loss;
        let stall = if lost { self.recovery_ms() } else { 0.0 };
        ((self.base_ms + j).max(0.0) + stall, lost)
    }
}

/// The glove's frame interval, ms (100 Hz).
const GLOVE_FRAME_MS: f64 = 10.0;

impl From<Delay> for Profile {
    fn from(d: Delay) -> Profile {
        Profile {
            name: "custom",
            base_ms: d.base_ms,
            jitter: Jitter::Uniform(d.jitter_ms),
            loss: 0.0,
            partitions: None,
            rate_bytes_s: None,
        }
    }
}

/// A TCP proxy on 127.0.0.1 that delays what it forwards, both ways.
#[derive(Debug)]
pub struct DelayProxy {
    port: u16,
    stop: Arc<AtomicBool>,
    threads: Arc<Mutex<Vec<JoinHandle<()>>>>,
    acceptor: Option<JoinHandle<()>>,
    /// Chunks forwarded, both directions.
    pub chunks: Arc<std::sync::atomic::AtomicU64>,
    /// Until when the link is silent (a partition): nothing is forwarded before it, what
    /// was sent meanwhile is delivered after it, as TCP does after a stall.
    silent_until: Arc<Mutex<Option<Instant>>>,
    /// Bumped by [`DelayProxy::cut`]: every connection older than it is closed.
    cuts: Arc<std::sync::atomic::AtomicU64>,
}

impl DelayProxy {
    /// Listen on a free loopback port and forward every connection to 127.0.0.1:`upstream`.
    pub fn start(upstream: u16, delay: Delay, seed: u64) -> std::io::Result<DelayProxy> {
        DelayProxy::with_profile(upstream, delay.into(), seed)
    }

    /// [`DelayProxy::start`] with a link profile (its partitions are the caller's to make,
    /// with [`DelayProxy::partition`]).
    pub fn with_profile(upstream: u16, delay: Profile, seed: u64) -> std::io::Result<DelayProxy> {
        let listener = TcpListener::bind("127.0.0.1:0")?;
        let port = listener.local_addr()?.port();
        listener.set_nonblocking(true)?;
        let stop = Arc::new(AtomicBool::new(false));
        let threads: Arc<Mutex<Vec<JoinHandle<()>>>> = Arc::default();
        let chunks = Arc::new(std::sync::atomic::AtomicU64::new(0));
        let silent_until: Arc<Mutex<Option<Instant>>> = Arc::default();
        let cuts = Arc::new(std::sync::atomic::AtomicU64::new(0));
        let (s, t, c, q, x) = (
            stop.clone(),
            threads.clone(),
            chunks.clone(),
            silent_until.clone(),
            cuts.clone(),
        );
        let acceptor = std::thread::spawn(move || {
            let mut k = 0u64;
            while !s.load(Ordering::Acquire) {
                match listener.accept() {
                    Ok((down, _)) => {
                        let Ok(up) = TcpStream::connect(("127.0.0.1", upstream)) else {
                            continue;
                        };
                        // as Zenoh's own sockets: without it, Nagle's algorithm holds each
                        // small write for the peer's delayed ACK (a 34 ms stall every
                        // 100 ms on a 0.2 ms link, found by the netem binary's arrivals)
                        let _ = down.set_nodelay(true);
                        let _ = up.set_nodelay(true);
                        for (from, to) in [
                            (down.try_clone(), up.try_clone()),
                            (up.try_clone(), down.try_clone()),
                        ] {
                            if let (Ok(from), Ok(to)) = (from, to) {
                                k += 1;
                                let rng = Rng::new(seed.wrapping_add(k));
                                t.lock().unwrap().extend(pump(
                                    (from, to),
                                    delay,
                                    rng,
                                    s.clone(),
                                    (c.clone(), q.clone()),
                                    (x.clone(), x.load(Ordering::Acquire)),
                                ));
                            }
                        }
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                        std::thread::sleep(Duration::from_millis(5));
                    }
                    Err(_) => break,
                }
            }
        });
        Ok(DelayProxy {
            port,
            stop,
            threads,
            acceptor: Some(acceptor),
            chunks,
            silent_until,
            cuts,
        })
    }

    /// Cut the link: every connection through it is closed now (both ends see it reset
    /// or end); new connections are accepted as before.
    pub fn cut(&self) {
        self.cuts.fetch_add(1, Ordering::AcqRel);
    }

    /// Make the link silent for `d` from now, both ways (a partition that heals).
    pub fn partition(&self, d: Duration) {
        *self.silent_until.lock().unwrap() = Some(Instant::now() + d);
    }

    /// The port to connect to instead of the upstream one.
    pub fn port(&self) -> u16 {
        self.port
    }
}

impl Drop for DelayProxy {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(a) = self.acceptor.take() {
            let _ = a.join();
        }
        for t in self.threads.lock().unwrap().drain(..) {
            let _ = t.join();
        }
    }
}

/// Forward `from` → `to`: a reader stamps each chunk with its release time, a writer sends
/// it then, never before the chunk ahead of it.
type Cuts = (Arc<std::sync::atomic::AtomicU64>, u64);
type Counted = (
    Arc<std::sync::atomic::AtomicU64>,
    Arc<Mutex<Option<Instant>>>,
);

fn pump(
    (mut from, mut to): (TcpStream, TcpStream),
    delay: Profile,
    mut rng: Rng,
    stop: Arc<AtomicBool>,
    (chunks, silent_until): Counted,
    (cuts, born): Cuts,
) -> Vec<JoinHandle<()>> {
    let cut = move || cuts.load(Ordering::Acquire) != born;
    let (tx, rx) = mpsc::channel::<(Instant, Vec<u8>)>();
    let _ = from.set_read_timeout(Some(Duration::from_millis(50)));
    let s = stop.clone();
    let cut2 = cut.clone();
    let reader = std::thread::spawn(move || {
        let mut buf = vec![0u8; 64 * 1024];
        while !s.load(Ordering::Acquire) && !cut2() {
            match from.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => {
                    let d = delay.sample_ms(&mut rng);
                    let due = Instant::now() + Duration::from_secs_f64(d * 1e-3);
                    if tx.send((due, buf[..n].to_vec())).is_err() {
                        break;
                    }
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(_) => break,
            }
        }
    });
    let writer = std::thread::spawn(move || {
        let mut release = Instant::now();
        let mut link_free = Instant::now();
        loop {
            if stop.load(Ordering::Acquire) || cut() {
                break;
            }
            let (due, bytes) = match rx.recv_timeout(Duration::from_millis(50)) {
                Ok(c) => c,
                Err(mpsc::RecvTimeoutError::Timeout) => continue,
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            };
            release = release.max(due);
            if let Some(until) = *silent_until.lock().unwrap() {
                release = release.max(until);
            }
            if let Some(rate) = delay.rate_bytes_s {
                // a bottleneck: this chunk leaves once the ones ahead of it have
                release = release.max(link_free);
                link_free = release + Duration::from_secs_f64(bytes.len() as f64 / rate);
            }
            let now = Instant::now();
            if release > now {
                std::thread::sleep(release - now);
            }
            if to.write_all(&bytes).is_err() {
                break;
            }
            chunks.fetch_add(1, Ordering::Relaxed);
        }
        let _ = to.shutdown(Shutdown::Both);
    });
    vec![reader, writer]
}

/// The workspace's folder.
fn workspace() -> &'static std::path::Path {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the workspace")
}

/// The Python of the independent checks (`target/pyenv`, from `tests/python/requirements.txt`),
/// made by `tests/python/venv` the first time a test needs it (`.ci/run` makes it first).
pub fn python() -> std::path::PathBuf {
    let root = workspace();
    let py = root.join("target/pyenv/bin/python");
    let st = std::process::Command::new(root.join("tests/python/venv"))
        .status()
        .expect("running tests/python/venv");
    assert!(
        st.success() && py.exists(),
        "tests/python/venv could not make {} (python3 -m venv, pip from PyPI): {st}",
        py.display()
    );
    py
}

/// Run `tests/python/<script>` with `args` under [`python`]; its one JSON line of output.
/// Panics with the script's stderr when it fails (what an assertion there said).
pub fn python_check(script: &str, args: &[&std::ffi::OsStr]) -> serde_json::Value {
    let root = workspace();
    let out = std::process::Command::new(python())
        .arg(root.join("tests/python").join(script))
        .args(args)
        .output()
        .expect("running a Python check");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{script} failed:\n{stderr}");
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{script} printed no JSON ({e}):\n{stderr}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `deploy/netem/profile.sh` applies the same figures to a real interface as the
    /// emulator uses (its dry run, since this kernel has no netem).
    #[test]
    fn the_tc_netem_script_matches_the_emulated_profiles() {
        let script =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/netem/profile.sh");
        for p in Profile::all() {
            let out = std::process::Command::new("bash")
                .arg(&script)
                .args([p.name, "eth9", "--dry-run"])
                .output()
                .unwrap();
            assert!(out.status.success(), "{}", p.name);
            let text = String::from_utf8(out.stdout).unwrap();
            // the first line is the link; a second says the partitions
            let words: Vec<&str> = text
                .lines()
                .next()
                .unwrap_or("")
                .split_whitespace()
                .collect();
            let after = |w: &str, k: usize| {
                words
                    .iter()
                    .position(|x| *x == w)
                    .map(|i| words[i + k].trim_end_matches("ms").trim_end_matches('%'))
                    .and_then(|v| v.parse::<f64>().ok())
            };
            assert_eq!(after("delay", 1), Some(p.base_ms), "{}: {text}", p.name);
            let spread = match p.jitter {
                Jitter::Uniform(j) => j,
                Jitter::Normal { sd, .. } => sd,
                Jitter::HeavyTail { scale, .. } => scale,
            };
            assert_eq!(after("delay", 2), Some(spread), "{}: {text}", p.name);
            let dist = words
                .iter()
                .position(|x| *x == "distribution")
                .map(|i| words[i + 1]);
            let want = match p.jitter {
                Jitter::Uniform(_) => None,
                Jitter::Normal { .. } => Some("normal"),
                Jitter::HeavyTail { .. } => Some("pareto"),
            };
            assert_eq!(dist, want, "{}: {text}", p.name);
            assert_eq!(
                after("loss", 1).unwrap_or(0.0) / 100.0,
                p.loss,
                "{}: {text}",
                p.name
            );
            assert_eq!(
                text.contains("for 0.5-3 s about every 6 s"),
                p.partitions == Some((0.5, 3.0, 6.0)),
                "{}: {text}",
                p.name
            );
        }
    }

    #[test]
    fn profiles_give_their_delays() {
        let mut rng = Rng::new(1);
        for p in Profile::all() {
            let samples: Vec<(f64, bool)> = (0..100_000).map(|_| p.sample(&mut rng)).collect();
            let mut d: Vec<f64> = samples.iter().map(|s| s.0).collect();
            d.sort_by(f64::total_cmp);
            let q = |x: f64| d[((d.len() - 1) as f64 * x) as usize];
            let stalled = samples.iter().filter(|s| s.1).count() as f64 / d.len() as f64;
            // a stalled chunk waits its recovery on top of its delay
            assert!(
                samples.iter().all(|s| !s.1 || s.0 >= p.recovery_ms()),
                "{}",
                p.name
            );
            assert!(
                (stalled - p.loss).abs() < 0.003,
                "{}: stalls {stalled}",
                p.name
            );
            assert!(q(0.01) >= 0.0 && q(0.5) >= 0.5 * p.base_ms, "{}", p.name);
            match p.name {
                "wifi" => assert!(
                    q(0.5) < 4.0 && q(0.985) > 8.0 && q(0.98) <= 53.0,
                    "{:?}",
                    (q(0.5), q(0.985))
                ),
                "cross-continent" => {
                    assert!((q(0.5) - 80.0).abs() < 1.0 && q(0.99) <= 100.0 + 1e-9)
                }
                _ => {}
            }
        }
        assert!(Profile::named("flaky").unwrap().partitions.is_some());
        let recovery = |n: &str| Profile::named(n).unwrap().recovery_ms();
        assert_eq!(
            (
                recovery("wifi"),
                recovery("lossy"),
                recovery("cross-continent")
            ),
            (16.0, 50.0, 200.0)
        );
        assert!(Profile::named("nope").is_none());
    }

    #[test]
    fn the_proxy_delays_in_order() {
        // an echo server behind the proxy
        let echo = TcpListener::bind("127.0.0.1:0").unwrap();
        let up = echo.local_addr().unwrap().port();
        let server = std::thread::spawn(move || {
            let (mut s, _) = echo.accept().unwrap();
            let mut buf = [0u8; 8];
            for _ in 0..20 {
                s.read_exact(&mut buf).unwrap();
                s.write_all(&buf).unwrap();
            }
        });
        let proxy = DelayProxy::start(
            up,
            Delay {
                base_ms: 30.0,
                jitter_ms: 10.0,
            },
            7,
        )
        .unwrap();
        let mut c = TcpStream::connect(("127.0.0.1", proxy.port())).unwrap();
        c.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        let mut rtts = Vec::new();
        for k in 0..20u64 {
            let t = Instant::now();
            c.write_all(&k.to_le_bytes()).unwrap();
            let mut buf = [0u8; 8];
            c.read_exact(&mut buf).unwrap();
            assert_eq!(u64::from_le_bytes(buf), k, "in order, intact");
            rtts.push(t.elapsed().as_secs_f64() * 1e3);
        }
        server.join().unwrap();
        let min = rtts.iter().copied().fold(f64::INFINITY, f64::min);
        let max = rtts.iter().copied().fold(0.0, f64::max);
        // two one-way delays of 20..40 ms each
        assert!(
            min >= 40.0,
            "round trip {min} ms, below twice the smallest delay"
        );
        assert!(max > min + 2.0, "no jitter: {min}..{max} ms");
        drop(c);
    }

    #[test]
    fn a_bandwidth_limit_queues_what_exceeds_it() {
        // a sink behind a 100 kB/s link: 60 kB written at once take 0.6 s to come through
        let sink = TcpListener::bind("127.0.0.1:0").unwrap();
        let up = sink.local_addr().unwrap().port();
        let server = std::thread::spawn(move || {
            let (mut s, _) = sink.accept().unwrap();
            let mut buf = vec![0u8; 60_000];
            s.read_exact(&mut buf).unwrap();
            Instant::now()
        });
        let p = Profile {
            rate_bytes_s: Some(100_000.0),
            ..Profile::named("lan").unwrap()
        };
        let proxy = DelayProxy::with_profile(up, p, 1).unwrap();
        let mut c = TcpStream::connect(("127.0.0.1", proxy.port())).unwrap();
        let start = Instant::now();
        for chunk in vec![7u8; 60_000].chunks(1000) {
            c.write_all(chunk).unwrap();
        }
        let took = server.join().unwrap().duration_since(start).as_secs_f64();
        assert!((0.5..1.5).contains(&took), "{took} s");
        drop(c);
    }
}
