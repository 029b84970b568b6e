//! `dexlink-router`: a Zenoh router built from this workspace, for a site that has no
//! `zenohd`. It is Zenoh's own router mode (the `zenoh` crate's, as `zenohd` opens it) with
//! dexlink's lean features (TCP, TLS, user/password authentication; no plugins, no REST),
//! and it takes `zenohd`'s command line for what `deploy/` uses: `-c FILE` (a JSON5 Zenoh
//! config, e.g. `deploy/site-a/router.json5` as it is), `-l ENDPOINT` and `-e ENDPOINT`
//! (replace the file's listen and connect endpoints, repeatable). The across-sites tests
//! run it (or `zenohd` 1.10.2 where `ZENOHD` names one, as `.ci/run` does after the tests).
//!
//! Like the stations, and unlike `zenohd`, it refuses to listen beyond loopback without
//! authentication unless `--insecure` (`dexlink_link::secure::check_exposure`).

use clap::Parser;
use dexlink_link::cli::endpoint;
use zenoh::Wait;

#[derive(Debug, Parser)]
#[command(
    name = "dexlink-router",
    about = "A Zenoh router (Zenoh's router mode) with zenohd's -c/-l/-e, for deploy/'s router configs"
)]
struct Args {
    /// Zenoh JSON5 config file (e.g. deploy/site-a/router.json5); its `mode` defaults to
    /// router.
    #[arg(short = 'c', long = "config")]
    config: Option<std::path::PathBuf>,
    /// Endpoint to listen on, e.g. tls/0.0.0.0:7448 (repeatable; replaces the file's).
    #[arg(short = 'l', long = "listen", value_parser = endpoint)]
    listen: Vec<String>,
    /// Endpoint to connect to, e.g. tls/site-a.example:7448 (repeatable; replaces the
    /// file's).
    #[arg(short = 'e', long = "connect", value_parser = endpoint)]
    connect: Vec<String>,
    /// Listen beyond loopback even without authentication (logged as a warning).
    #[arg(long)]
    insecure: bool,
}

fn main() -> std::process::ExitCode {
    dexlink_link::init_logging();
    let args = Args::parse();
    match open(&args) {
        Ok(session) => {
            tracing::info!(target: "dexlink::router", zid = %session.zid(), "router up");
            // Serve until a signal ends the process: a router keeps no state to finish.
            loop {
                std::thread::park();
            }
        }
        Err(e) => {
            eprintln!("dexlink-router: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn open(args: &Args) -> anyhow::Result<zenoh::Session> {
    use anyhow::Context;
    let mut c = match &args.config {
        Some(p) => zenoh::Config::from_file(p)
            .map_err(anyhow::Error::from_boxed)
            .with_context(|| format!("reading the Zenoh config {}", p.display()))?,
        None => zenoh::Config::default(),
    };
    let set = |c: &mut zenoh::Config, key: &str, value: &str| {
        c.insert_json5(key, value)
            .map_err(anyhow::Error::from_boxed)
            .with_context(|| format!("Zenoh config: setting {key}"))
    };
    // zenohd's rule: a file that names no mode is a router's
    if !matches!(c.get_json("mode").as_deref(), Ok(m) if m != "null") {
        set(&mut c, "mode", r#""router""#)?;
    }
    let json = |v: &[String]| serde_json::to_string(v).expect("strings serialize");
    if !args.listen.is_empty() {
        set(&mut c, "listen/endpoints", &json(&args.listen))?;
    }
    if !args.connect.is_empty() {
        set(&mut c, "connect/endpoints", &json(&args.connect))?;
    }
    if let Err(e) = dexlink_link::secure::check_exposure(&c) {
        if !args.insecure {
            return Err(e).context("refusing to start (pass --insecure to override)");
        }
        tracing::warn!(target: "dexlink::router", "--insecure: {e}");
    }
    zenoh::open(c)
        .wait()
        .map_err(anyhow::Error::from_boxed)
        .context("opening the router's Zenoh session")
}
