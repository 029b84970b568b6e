//! `dexlink demo`: both real stations as two processes over Zenoh on this machine.
//!
//! The robot station listens on a free loopback port with the simulated hand and records
//! MCAP; the operator station connects, takes the lease and replays the bundled Fig. 5
//! recording at 100 Hz. While it runs, the launcher follows the robot's status over Zenoh
//! (as any monitor would) for a progress line. When the replay ends the operator leaves,
//! the robot goes SAFE holding the object, and 1.5 s later the launcher closes the robot
//! station's stdin, its stop signal; the robot finishes its recording and writes its
//! summary, which the launcher prints.

use anyhow::{Context, Result, bail};
use dexlink_common::wire::{Message, StationStatus};
use dexlink_common::{RobotId, decode};
use dexlink_link::SessionConfig;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

#[derive(clap::Args, Debug)]
pub struct DemoArgs {
    /// Built-in object (screwdriver, textured-grip, wavy-grip, plug-adapter) or a .toml file.
    #[arg(long, default_value = "screwdriver")]
    object: String,
    /// Write the summary as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// MCAP recording (default: dexlink-demo.mcap in the current folder).
    #[arg(long)]
    record: Option<PathBuf>,
    /// Station settings for the robot (station.toml format); default: the bundled ones.
    #[arg(long)]
    settings: Option<PathBuf>,
    /// Serve the robot's channels live to Foxglove on HOST:PORT (loopback), as
    /// `robot-station run --foxglove`.
    #[arg(long, value_name = "HOST:PORT", value_parser = dexlink_link::cli::socket_addr)]
    foxglove: Option<std::net::SocketAddr>,
    /// Folder holding the robot-station and operator-station binaries (default: beside this
    /// one, built first when run through cargo).
    #[arg(long)]
    bin_dir: Option<PathBuf>,
}

/// Whether `cargo run` sets the variable `k` for the binary it runs (the package's, not the
/// user's: CARGO, CARGO_HOME and CARGO_TARGET_DIR stay).
fn from_cargo_run(k: &str) -> bool {
    k.starts_with("CARGO_PKG_")
        || k.starts_with("CARGO_MANIFEST_")
        || matches!(
            k,
            "CARGO_CRATE_NAME" | "CARGO_BIN_NAME" | "CARGO_PRIMARY_PACKAGE" | "OUT_DIR"
        )
}

/// Where the station binaries are, building them first under `cargo run`.
fn station_binaries(bin_dir: Option<PathBuf>) -> Result<PathBuf> {
    if let Some(d) = bin_dir {
        return Ok(d);
    }
    let exe = std::env::current_exe().context("locating this binary")?;
    let dir = exe.parent().context("this binary's folder")?.to_path_buf();
    if let Some(cargo) = std::env::var_os("CARGO") {
        let release = dir.file_name().is_some_and(|n| n == "release");
        // the workspace this launcher was built from (the launcher's folder's parent)
        let manifest = Path::new(env!("CARGO_MANIFEST_DIR"))
            .parent()
            .map(|w| w.join("Cargo.toml"))
            .context("the workspace's manifest")?;
        let mut c = Command::new(cargo);
        // `cargo run` gave this process the package's variables (CARGO_MANIFEST_DIR,
        // CARGO_PKG_NAME, ...); build scripts that watch them (ring's does) would see them
        // change and rebuild, with all above them (rustls, Zenoh), here and again in the
        // next build from a shell: the inner build runs with the shell's environment
        for (k, _) in std::env::vars_os() {
            if k.to_str().is_some_and(from_cargo_run) {
                c.env_remove(&k);
            }
        }
        c.arg("build").arg("--manifest-path").arg(&manifest).args([
            "-p",
            "dexlink-robot-station",
            "-p",
            "dexlink-operator-station",
            "--bins",
        ]);
        if release {
            c.arg("--release");
        }
        let st = c.status().context("building the station binaries")?;
        if !st.success() {
            bail!("building the station binaries failed: {st}");
        }
    }
    for b in ["robot-station", "operator-station"] {
        if !dir.join(b).exists() {
            bail!(
                "{} not found; build it (cargo build --release --bins) or pass --bin-dir",
                dir.join(b).display()
            );
        }
    }
    Ok(dir)
}

fn free_port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("finding a free local port")?;
    Ok(l.local_addr()?.port())
}

/// Wait (bounded) until something listens on `port`.
fn wait_listening(port: u16, robot: &mut Child) -> Result<()> {
    let until = Instant::now() + Duration::from_secs(20);
    while Instant::now() < until {
        if std::net::TcpStream::connect(("127.0.0.1", port)).is_ok() {
            return Ok(());
        }
        if let Some(st) = robot.try_wait()? {
            bail!("the robot station exited before it listened: {st}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    bail!("the robot station did not listen on port {port} within 20 s")
}

pub fn run(a: DemoArgs) -> Result<()> {
    // the output files fail now, before two stations start
    for p in [a.record.as_ref(), a.json.as_ref()].into_iter().flatten() {
        std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?;
    }
    let bins = station_binaries(a.bin_dir)?;
    let port = free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let record = a
        .record
        .unwrap_or_else(|| PathBuf::from("dexlink-demo.mcap"));
    let robot = RobotId::new("hand-01")?;
    let summary_path =
        std::env::temp_dir().join(format!("dexlink-demo-{}.json", std::process::id()));
    let mut robot_cmd = Command::new(bins.join("robot-station"));
    robot_cmd.arg("run");
    if let Some(p) = &a.settings {
        robot_cmd.arg("--settings").arg(p);
    }
    if let Some(addr) = a.foxglove {
        robot_cmd.arg("--foxglove").arg(addr.to_string());
    }
    let mut station = robot_cmd
        .args([
            "--robot",
            robot.as_str(),
            "--listen",
            &endpoint,
            "--object",
            &a.object,
        ])
        .arg("--record")
        .arg(&record)
        .arg("--json")
        .arg(&summary_path)
        .args(["--duration", "60", "--stop-on-stdin-eof"])
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .context("starting the robot station")?;
    wait_listening(port, &mut station)?;
    let stream = OperatorStream::for_settings(a.settings.as_deref())?;
    let mut operator = Command::new(bins.join("operator-station"))
        .args(stream.args())
        .args(["--robot", robot.as_str(), "--connect", &endpoint])
        .stdout(Stdio::piped())
        .spawn()
        .context("starting the operator station")?;
    let stdout = operator.stdout.take().context("the operator's stdout")?;
    let reader = std::thread::spawn(move || frames_sent(stdout));
    let status = follow(&endpoint, &robot, &mut operator)?;
    // let the station see the operator go (liveliness, SAFE) and hold the object a moment
    std::thread::sleep(Duration::from_millis(1500));
    drop(station.stdin.take());
    let st = station.wait().context("waiting for the robot station")?;
    let frames_sent = reader.join().unwrap_or(0);
    if !status.success() {
        bail!("the operator station failed: {status}");
    }
    if !st.success() {
        bail!("the robot station failed: {st}");
    }
    let text = std::fs::read_to_string(&summary_path)
        .with_context(|| format!("reading the robot's summary {}", summary_path.display()))?;
    let _ = std::fs::remove_file(&summary_path);
    let mut v: serde_json::Value = serde_json::from_str(&text).context("the robot's summary")?;
    v["frames_sent"] = serde_json::json!(frames_sent);
    print(&a.object, &stream, &endpoint, &v, &record);
    if let Some(path) = a.json {
        std::fs::write(&path, serde_json::to_vec_pretty(&v)?)
            .with_context(|| format!("writing {}", path.display()))?;
        println!("  JSON                          {}", path.display());
    }
    Ok(())
}

/// The operator's `frames_sent N` line.
fn frames_sent(stdout: std::process::ChildStdout) -> u64 {
    let mut sent = 0;
    for line in std::io::BufReader::new(stdout)
        .lines()
        .map_while(Result::ok)
    {
        if let Some(n) = line.strip_prefix("frames_sent ") {
            sent = n
                .split_whitespace()
                .next()
                .and_then(|n| n.parse().ok())
                .unwrap_or(0);
        }
    }
    sent
}

/// Show a progress line from the robot's status (over Zenoh) until the operator exits.
fn follow(
    endpoint: &str,
    robot: &RobotId,
    operator: &mut Child,
) -> Result<std::process::ExitStatus> {
    let session = SessionConfig::endpoints(vec![], vec![endpoint.to_string()]).open()?;
    let latest: Arc<Mutex<Option<StationStatus>>> = Arc::default();
    let l = latest.clone();
    let _sub = session
        .declare_subscriber(robot.state_status())
        .callback(move |s| {
            if let Ok(Message::Status(st)) = decode(&s.payload().to_bytes()) {
                *l.lock().unwrap_or_else(|p| p.into_inner()) = Some(st);
            }
        })
        .wait()
        .map_err(anyhow::Error::from_boxed)
        .context("subscribing to the robot's status")?;
    let total_s = dexlink_operator_station::source::CsvReplay::parse(
        dexlink_operator_station::BUNDLED_RECORDING,
    )?
    .duration_s()
        + 0.5;
    let tty = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let started = Instant::now();
    let mut k = 0u64;
    let status = loop {
        if let Some(st) = operator.try_wait()? {
            break st;
        }
        let t = started.elapsed().as_secs_f64();
        if tty || k.is_multiple_of(10) {
            let done = ((t / total_s) * 30.0).min(30.0) as usize;
            let s = latest.lock().unwrap_or_else(|p| p.into_inner()).clone();
            let (state, frames, ticks) = s.map_or(("-".into(), 0, 0), |s| {
                (
                    format!("{:?}", s.staleness).to_uppercase(),
                    s.frames_received,
                    s.ticks,
                )
            });
            eprint!(
                "{}[{}{}] {t:>5.1}/{total_s:.1} s  {state}  frames {frames}  ticks {ticks}{}",
                if tty { "\r" } else { "" },
                "#".repeat(done),
                ".".repeat(30 - done),
                if tty { "" } else { "\n" }
            );
            let _ = std::io::stderr().flush();
        }
        k += 1;
        std::thread::sleep(Duration::from_millis(200));
    };
    eprintln!();
    Ok(status)
}

/// What the demo's operator sends: the bundled Fig. 5 recording, made on the bundled
/// three-finger hand, or, for a hand the settings name, the scripted operator of the same
/// sequence on that hand (one stream finger per hand finger).
#[derive(Debug, PartialEq)]
enum OperatorStream {
    Recording,
    Scripted { hand: PathBuf, fingers: usize },
}

impl OperatorStream {
    fn for_settings(settings: Option<&Path>) -> Result<OperatorStream> {
        let Some(p) = settings else {
            return Ok(OperatorStream::Recording);
        };
        let loaded = dexlink_robot_station::settings::StationSettings::load(Some(p))?;
        Ok(match &loaded.settings.hand.file {
            None => OperatorStream::Recording,
            Some(f) => OperatorStream::Scripted {
                hand: p.parent().unwrap_or(Path::new(".")).join(f),
                fingers: loaded.hand.n_fingers(),
            },
        })
    }

    fn args(&self) -> Vec<std::ffi::OsString> {
        match self {
            OperatorStream::Recording => vec!["replay".into()],
            OperatorStream::Scripted { hand, .. } => vec![
                "scripted".into(),
                "--task".into(),
                "sequence".into(),
                "--hand".into(),
                hand.clone().into_os_string(),
            ],
        }
    }

    fn describe(&self) -> String {
        match self {
            OperatorStream::Recording => "bundled Fig. 5 recording".into(),
            OperatorStream::Scripted { fingers, .. } => {
                format!("scripted Fig. 5 sequence, {fingers} fingers")
            }
        }
    }
}

fn print(
    object: &str,
    stream: &OperatorStream,
    endpoint: &str,
    v: &serde_json::Value,
    record: &Path,
) {
    let f = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    let u = |k: &str| v[k].as_u64().unwrap_or(0);
    println!(
        "dexlink demo: simulated hand ({object}), {}, over Zenoh ({endpoint})",
        stream.describe()
    );
    println!(
        "  frames sent / received        {} / {} ({} rejected)",
        u("frames_sent"),
        u("frames_received"),
        u("frames_rejected")
    );
    println!(
        "  P(x_o) max (thumb, middle)    {:.1} mm",
        f("xo_penetration_max_mm")
    );
    println!(
        "  P(x_g) range while grasping   {:.1} .. {:.1} mm",
        f("xg_penetration_min_mm"),
        f("xg_penetration_max_mm")
    );
    println!(
        "  publish -> queued latency     p50 {:.0} us, p99 {:.0} us",
        f("latency_p50_us"),
        f("latency_p99_us")
    );
    println!(
        "  loop period error             p50 {:.0} us, p99 {:.0} us, p99.9 {:.0} us, {} missed deadlines",
        f("loop_period_error_p50_us"),
        f("loop_period_error_p99_us"),
        f("loop_period_error_p999_us"),
        u("missed_deadlines")
    );
    println!(
        "  staleness events              {} (final state {})",
        u("staleness_events"),
        v["final_state"].as_str().unwrap_or("?")
    );
    println!("  object dropped                {}", v["object_dropped"]);
    println!(
        "  records written / dropped     {} / {}",
        u("records_written"),
        u("dropped_records")
    );
    println!("  MCAP                          {}", record.display());
}

#[cfg(test)]
mod tests {
    /// The package's variables go, the user's stay.
    #[test]
    fn only_the_packages_variables_are_removed() {
        for k in [
            "CARGO_PKG_NAME",
            "CARGO_PKG_VERSION_MAJOR",
            "CARGO_MANIFEST_DIR",
            "OUT_DIR",
        ] {
            assert!(super::from_cargo_run(k), "{k}");
        }
        for k in [
            "CARGO",
            "CARGO_HOME",
            "CARGO_TARGET_DIR",
            "PATH",
            "RUSTFLAGS",
        ] {
            assert!(!super::from_cargo_run(k), "{k}");
        }
    }
}
