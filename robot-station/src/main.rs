//! `robot-station`: the robot side of dexlink.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use dexlink_common::{HandModel, RobotId};
use dexlink_robot_station::control::ControlConfig;
use dexlink_robot_station::jitter::JitterConfig;
use dexlink_robot_station::sim::{ObjectSpec, SimConfig};
use dexlink_robot_station::staleness::StalenessConfig;
use dexlink_robot_station::station::{self, Counters, StationConfig};
use std::io::{BufRead, Write};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[derive(Parser, Debug)]
#[command(
    name = "robot-station",
    version,
    about = "dexlink robot station: the hand's 250 Hz loop, teleoperated over Zenoh"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// The one-command demo: this station with the simulated hand and an operator station
    /// replaying the bundled Fig. 5 recording, two processes talking over Zenoh on this machine.
    Demo {
        /// Built-in object (screwdriver, textured-grip, wavy-grip, plug-adapter) or a .toml file.
        #[arg(long, default_value = "screwdriver")]
        object: String,
        /// Write the summary as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// MCAP recording (default: dexlink-demo.mcap in the current folder).
        #[arg(long)]
        record: Option<PathBuf>,
    },
    /// Run the station: simulated hand (default driver), waiting for an operator over Zenoh.
    Run {
        #[arg(long, default_value = "hand-01")]
        robot: String,
        /// Zenoh endpoint to listen on (repeatable), e.g. tcp/0.0.0.0:7447.
        #[arg(long)]
        listen: Vec<String>,
        /// Zenoh endpoint to connect to (a router or the operator), repeatable.
        #[arg(long)]
        connect: Vec<String>,
        #[arg(long, default_value = "screwdriver")]
        object: String,
        #[arg(long)]
        record: Option<PathBuf>,
        /// Stop after this many seconds (default: until Ctrl-C).
        #[arg(long)]
        duration: Option<f64>,
        /// Control config TOML (default: config/control.toml's defaults).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Do not ask for SCHED_FIFO and CPU pinning for the control thread.
        #[arg(long)]
        no_realtime: bool,
    },
    /// Measure the station: publish→queue latency against raw Zenoh, loop timing, and the
    /// jitter buffer against latest-value-wins. Prints the figures (and JSON with --json).
    Bench {
        #[arg(long)]
        json: Option<PathBuf>,
        /// Frames for the latency figure (100 Hz).
        #[arg(long, default_value_t = 2000)]
        frames: usize,
        /// Seconds of loop timing.
        #[arg(long, default_value_t = 60.0)]
        loop_seconds: f64,
    },
    /// Load and check a hand description and a control config; print what they hold.
    Check {
        #[arg(long)]
        hand: Option<PathBuf>,
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// The demo's operator process (the operator station's replay, bundled recording).
    #[command(hide = true)]
    Operator {
        #[arg(long)]
        connect: Vec<String>,
        #[arg(long, default_value = "hand-01")]
        robot: String,
        #[arg(long, default_value = "operator-01")]
        operator: String,
        #[arg(long)]
        file: Option<PathBuf>,
        #[arg(long)]
        no_lease: bool,
        #[arg(long)]
        calibration: Option<PathBuf>,
    },
}

fn load_config(path: &Option<PathBuf>) -> Result<ControlConfig> {
    match path {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            Ok(ControlConfig::from_toml(&text).with_context(|| format!("in {}", p.display()))?)
        }
        None => Ok(ControlConfig::default()),
    }
}

fn free_port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("finding a free local port")?;
    Ok(l.local_addr()?.port())
}

fn main() -> Result<()> {
    match Cli::parse().cmd {
        Cmd::Check { hand, config } => {
            let hand = match hand {
                Some(p) => {
                    let text = std::fs::read_to_string(&p)
                        .with_context(|| format!("reading {}", p.display()))?;
                    HandModel::from_toml(&text).with_context(|| format!("in {}", p.display()))?
                }
                None => HandModel::default_hand(),
            };
            let cfg = load_config(&config)?;
            println!("hand {:?}: {} fingers", hand.name, hand.n_fingers());
            for f in hand.fingers() {
                let tip = f.fk(&f.mid_range());
                println!(
                    "  {:<2} links {:?} mm, contact radius {:.1} mm, tip at mid-range ({:.1}, {:.1}, {:.1}) mm",
                    f.id,
                    f.links,
                    f.contact_radius(),
                    tip.x,
                    tip.y,
                    tip.z
                );
            }
            println!("control: {cfg:?}");
            Ok(())
        }
        Cmd::Operator {
            connect,
            robot,
            operator,
            file,
            no_lease,
            calibration,
        } => {
            let mut cfg = dexlink_operator_station::publish::PublishConfig::new(
                &robot,
                &operator,
                connect,
                vec![],
                None,
                !no_lease,
            )?;
            if let Some(p) = calibration {
                cfg.calibration =
                    dexlink_operator_station::calibration::Calibration::load(&p, &operator)?;
            }
            let n = dexlink_operator_station::publish::replay(file.as_deref(), None, &cfg)?;
            println!("frames_sent {n}");
            Ok(())
        }
        Cmd::Run {
            robot,
            listen,
            connect,
            object,
            record,
            duration,
            config,
            no_realtime,
        } => {
            let cfg = StationConfig {
                robot: RobotId::new(robot)?,
                listen: if listen.is_empty() && connect.is_empty() {
                    vec!["tcp/127.0.0.1:7447".into()]
                } else {
                    listen
                },
                connect,
                object: ObjectSpec::load(&object)?,
                record,
                control: load_config(&config)?,
                jitter: JitterConfig::default(),
                staleness: StalenessConfig::default(),
                sim: SimConfig::default(),
                duration_s: duration,
                realtime: !no_realtime,
            };
            eprintln!(
                "robot-station {} listening on {:?}, connecting to {:?}; Ctrl-C stops",
                cfg.robot, cfg.listen, cfg.connect
            );
            let stop = Arc::new(AtomicBool::new(false));
            let s = station::run(cfg, stop, Arc::new(Counters::default()))?;
            println!("{}", serde_json::to_string_pretty(&s)?);
            Ok(())
        }
        Cmd::Demo {
            object,
            json,
            record,
        } => demo(&object, json, record),
        Cmd::Bench {
            json,
            frames,
            loop_seconds,
        } => {
            let r = dexlink_robot_station::bench::run(frames, loop_seconds)?;
            println!(
                "latency publish -> queued ({} frames): dexlink p50 {:.0} us p99 {:.0} us; raw zenoh p50 {:.0} us p99 {:.0} us; ratio p50 {:.2} p99 {:.2}",
                r.frames,
                r.dexlink_p50_us,
                r.dexlink_p99_us,
                r.raw_p50_us,
                r.raw_p99_us,
                r.latency_ratio_p50,
                r.latency_ratio_p99
            );
            println!(
                "loop timing ({:.0} s): period error p50 {:.0} us, p99 {:.0} us, p99.9 {:.0} us; {} missed deadlines; tick work p99 {:.0} us, max {:.0} us",
                r.loop_seconds,
                r.loop_period_error_p50_us,
                r.loop_period_error_p99_us,
                r.loop_period_error_p999_us,
                r.missed_deadlines,
                r.tick_work_p99_us,
                r.tick_work_max_us
            );
            println!(
                "platform, a bare 250 Hz absolute-time sleep loop ({:.0} s, {}): period error p50 {:.0} us, p99 {:.0} us, p99.9 {:.0} us, max {:.0} us; {} missed deadlines",
                r.loop_seconds,
                r.realtime,
                r.platform_period_error_p50_us,
                r.platform_period_error_p99_us,
                r.platform_period_error_p999_us,
                r.platform_period_error_max_us,
                r.platform_missed_deadlines
            );
            println!(
                "jitter 40+/-15 ms, 2 % loss: RMS jitter buffer {:.3} mm (at {:.0} ms), latest-value-wins {:.3} mm (at {:.0} ms): ratio {:.1}",
                r.rms_jitter_buffer_mm,
                r.best_delay_jitter_buffer_ms,
                r.rms_latest_value_wins_mm,
                r.best_delay_latest_value_wins_ms,
                r.jitter_rms_ratio
            );
            if let Some(p) = json {
                std::fs::write(&p, serde_json::to_vec_pretty(&r)?)
                    .with_context(|| format!("writing {}", p.display()))?;
            }
            Ok(())
        }
    }
}

fn demo(object: &str, json: Option<PathBuf>, record: Option<PathBuf>) -> Result<()> {
    let port = free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let record = record.unwrap_or_else(|| PathBuf::from("dexlink-demo.mcap"));
    let robot = RobotId::new("hand-01")?;
    let cfg = StationConfig {
        robot: robot.clone(),
        listen: vec![endpoint.clone()],
        connect: vec![],
        object: ObjectSpec::load(object)?,
        record: Some(record.clone()),
        control: ControlConfig::default(),
        jitter: JitterConfig::default(),
        staleness: StalenessConfig::default(),
        sim: SimConfig::default(),
        duration_s: Some(60.0),
        realtime: true,
    };
    let stop = Arc::new(AtomicBool::new(false));
    let counters = Arc::new(Counters::default());
    let station = {
        let stop = stop.clone();
        let counters = counters.clone();
        std::thread::spawn(move || station::run(cfg, stop, counters))
    };
    // the operator: a second process, the operator station's replay of the bundled recording
    std::thread::sleep(Duration::from_millis(300));
    let exe = std::env::current_exe().context("locating this binary")?;
    let mut child = std::process::Command::new(exe)
        .args([
            "operator",
            "--connect",
            &endpoint,
            "--robot",
            robot.as_str(),
        ])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .context("starting the operator process")?;
    let stdout = child.stdout.take().expect("piped");
    let reader = std::thread::spawn(move || {
        let mut sent = 0u64;
        for line in std::io::BufReader::new(stdout)
            .lines()
            .map_while(Result::ok)
        {
            if let Some(n) = line.strip_prefix("frames_sent ") {
                sent = n.trim().parse().unwrap_or(0);
            }
        }
        sent
    });
    let started = Instant::now();
    let total_s = dexlink_operator_station::source::CsvReplay::parse(
        dexlink_operator_station::BUNDLED_RECORDING,
    )?
    .duration_s()
        + 0.5;
    let states = ["LIVE", "HOLD", "SAFE"];
    let status = loop {
        if let Some(st) = child.try_wait()? {
            break st;
        }
        let t = started.elapsed().as_secs_f64();
        let done = ((t / total_s) * 30.0).min(30.0) as usize;
        let tty = std::io::IsTerminal::is_terminal(&std::io::stderr());
        let tick_no = (t / 0.2).round() as u64;
        if !tty && !tick_no.is_multiple_of(10) {
            std::thread::sleep(Duration::from_millis(200));
            continue;
        }
        eprint!(
            "{}[{}{}] {:>5.1}/{:.1} s  {}  frames {}  ticks {}{}",
            if tty { "\r" } else { "" },
            "#".repeat(done),
            ".".repeat(30 - done),
            t,
            total_s,
            states[counters.state.load(Ordering::Relaxed).min(2) as usize],
            counters.frames_received.load(Ordering::Relaxed),
            counters.ticks.load(Ordering::Relaxed),
            if tty { "" } else { "\n" }
        );
        let _ = std::io::stderr().flush();
        std::thread::sleep(Duration::from_millis(200));
    };
    eprintln!();
    // let the station see the operator go (liveliness, SAFE) and hold the object a moment
    std::thread::sleep(Duration::from_millis(1500));
    stop.store(true, Ordering::Release);
    let summary = station
        .join()
        .map_err(|_| anyhow::anyhow!("the station thread panicked"))??;
    let frames_sent = reader.join().unwrap_or(0);
    if !status.success() {
        bail!("the operator process failed: {status}");
    }
    println!(
        "dexlink demo: simulated hand ({object}), bundled Fig. 5 recording, over Zenoh ({endpoint})"
    );
    println!(
        "  frames sent / received        {} / {} ({} rejected)",
        frames_sent, summary.frames_received, summary.frames_rejected
    );
    println!(
        "  P(x_o) max (thumb, middle)    {:.1} mm",
        summary.xo_penetration_max_mm
    );
    println!(
        "  P(x_g) range while grasping   {:.1} .. {:.1} mm",
        summary.xg_penetration_min_mm, summary.xg_penetration_max_mm
    );
    println!(
        "  publish -> queued latency     p50 {:.0} us, p99 {:.0} us",
        summary.latency_p50_us, summary.latency_p99_us
    );
    println!(
        "  loop period error             p50 {:.0} us, p99 {:.0} us, p99.9 {:.0} us, {} missed deadlines",
        summary.loop_period_error_p50_us,
        summary.loop_period_error_p99_us,
        summary.loop_period_error_p999_us,
        summary.missed_deadlines
    );
    println!(
        "  staleness events              {} (final state {})",
        summary.staleness_events, summary.final_state
    );
    println!("  object dropped                {}", summary.object_dropped);
    println!(
        "  records written / dropped     {} / {}",
        summary.records_written, summary.dropped_records
    );
    println!("  MCAP                          {}", record.display());
    if let Some(path) = json {
        let mut v = serde_json::to_value(&summary)?;
        v["frames_sent"] = serde_json::json!(frames_sent);
        std::fs::write(&path, serde_json::to_vec_pretty(&v)?)
            .with_context(|| format!("writing {}", path.display()))?;
        println!("  JSON                          {}", path.display());
    }
    Ok(())
}
