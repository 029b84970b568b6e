//! `lab`: dexlink's offline research tool.
//!
//! `lab experiment --task <in-grasp|gaiting|sliding|pivoting|sequence|regrasp> [--object NAME|FILE.toml]
//! [--trials N] [--seed S] [--json FILE] [--plots DIR]` runs the paper's section III-B
//! comparison in lockstep simulation and prints it side by side with the paper's figures.
//! `lab suite [--trials N] [--seed S] [--json FILE]` runs every task (the sequence on each
//! bundled object) and checks the acceptance against the figures it measured.
//! `lab learn collect|train|evaluate|report|all` is section III-C's imitation learning
//! (`learn_cli.rs`, `dexlink_lab::learn`); `lab perf` the performance guard.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use dexlink_lab::experiment::{
    Method, Summary, Trajectory, TrialResult, default_control, record_trajectory, replay_trial,
    summarize,
};
use dexlink_lab::operator::Task;
use dexlink_lab::plot::{BLUE, Chart, GREEN, ORANGE, PINK, Series};
use dexlink_robot_station::control::ControlConfig;
use dexlink_robot_station::sim::ObjectSpec;
use std::path::PathBuf;
use std::time::Instant;

mod learn_cli;

#[derive(Parser, Debug)]
#[command(
    name = "lab",
    version,
    about = "dexlink lab: the paper's experiments in simulation"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Record the scripted operator's glove stream as the operator station's CSV (100 Hz):
    /// live, with the proposed method in the simulator, the operator watching the object
    /// (as the experiments record their trajectories).
    Record {
        #[arg(long, default_value = "sequence")]
        task: String,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value = "screwdriver")]
        object: String,
        #[arg(long)]
        out: PathBuf,
    },
    /// Run a task of Fig. 5 with the proposed method and the baseline on the same operator
    /// trajectories; print the paper's metrics beside its figures.
    Experiment {
        /// in-grasp | gaiting | sliding | pivoting | sequence | regrasp ((b)-(e))
        #[arg(long)]
        task: String,
        /// Built-in object (screwdriver, textured-grip, wavy-grip, plug-adapter) or a .toml file.
        #[arg(long, default_value = "screwdriver")]
        object: String,
        #[command(flatten)]
        run: RunArgs,
        /// Write Fig. 6/7-like plots (SVG and PNG) of the first trial into this folder.
        #[arg(long)]
        plots: Option<PathBuf>,
        /// Replay this recorded glove stream (the operator station's CSV, fingertips or
        /// joint angles, or a robot station's MCAP) in every trial instead of recording the
        /// scripted operator; the metrics take their phases from --task and --seed's
        /// scripted timing.
        #[arg(long)]
        trajectory: Option<PathBuf>,
    },
    /// The whole suite: in-grasp, gaiting, sliding and pivoting on the screwdriver, and the
    /// sequence on each bundled object, each with both methods; prints every table, then the
    /// issue's acceptance checks against the measured figures and the suite's wall time.
    Suite {
        #[command(flatten)]
        run: RunArgs,
    },
    /// Each of dexlink's additions to the paper's controller, one at a time: the defaults
    /// without it, and the paper's method as written with it alone, on the same operator
    /// trajectories (recorded with the defaults, the operator watching the object).
    Additions {
        /// in-grasp | gaiting | sliding | pivoting | sequence | regrasp
        #[arg(long, default_value = "sequence")]
        task: String,
        /// Built-in object or a .toml file.
        #[arg(long, default_value = "screwdriver")]
        object: String,
        #[arg(long, default_value_t = 10)]
        trials: usize,
        /// Seed of the first trial (default: the held-out block).
        #[arg(long, default_value_t = dexlink_lab::seeds::HELD_OUT.start)]
        seed: u64,
        /// Write the rows as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Threads (0: one per CPU).
        #[arg(long, default_value_t = 0)]
        jobs: usize,
        /// Which way the palm faces (see `experiment --palm`).
        #[arg(long, value_enum, default_value_t = Palm::Down)]
        palm: Palm,
        /// Each setting records its own trajectory, the operator watching the object it
        /// moves (default: every setting replays the defaults' trajectory).
        #[arg(long)]
        live: bool,
    },
    /// Objects nobody tuned for: a generated family of cylinders, capsules and boxes (several
    /// rolls), 24-36 mm across, 30-100 g, friction 0.5-1.0, each through the sequence with
    /// the proposed method; the success rate per shape, and the phase and the cause of each
    /// failure.
    Family {
        /// Objects per shape.
        #[arg(long, default_value_t = 6)]
        per_kind: usize,
        /// The seed the objects are drawn from (`dexlink_lab::seeds::FAMILY`).
        #[arg(long, default_value_t = dexlink_lab::seeds::FAMILY.start)]
        family_seed: u64,
        #[command(flatten)]
        run: RunArgs,
        /// Write each object's description (TOML) into this folder, to run one with
        /// `lab experiment --object FILE`.
        #[arg(long)]
        write_objects: Option<PathBuf>,
    },
    /// Imitation learning from teleoperation data (section III-C): collect, train,
    /// evaluate (C1, C2, C3), report; `all` runs the chain.
    Learn {
        #[command(subcommand)]
        cmd: learn_cli::LearnCmd,
    },
    /// The performance guard: the control tick, the simulator and the station's loop
    /// against their goals and the committed baseline (a time more than 25 % above its
    /// baseline is reported as a slowdown). Run it on a release build.
    Perf {
        /// Shorter measurements (about 1 minute instead of 3): what CI prints.
        #[arg(long)]
        quick: bool,
        /// Also measure what each of the simulator's features costs.
        #[arg(long)]
        features: bool,
        /// Leave out the station's loop (it needs Zenoh on loopback and SCHED_FIFO).
        #[arg(long)]
        no_loop: bool,
        /// The baseline to compare with.
        #[arg(long, default_value = "lab/perf-baseline.json")]
        baseline: PathBuf,
        /// Write this run's figures as the new baseline here.
        #[arg(long)]
        save_baseline: Option<PathBuf>,
        /// Write the figures as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

/// What `experiment` and `suite` share.
#[derive(clap::Args, Debug)]
struct RunArgs {
    /// Trials per method (per run, in the suite).
    #[arg(long, default_value_t = 5)]
    trials: usize,
    /// Seed of the first trial (of every run, in the suite); trial k uses seed + k. The
    /// default is the held-out block (`dexlink_lab::seeds::HELD_OUT`); the defaults were
    /// developed on `seeds::DEVELOPMENT` (from 1).
    #[arg(long, default_value_t = dexlink_lab::seeds::HELD_OUT.start)]
    seed: u64,
    /// Write the results as JSON here (the suite: every run's summaries and checks).
    #[arg(long)]
    json: Option<PathBuf>,
    /// Controller settings: `paper` (the paper's method as written, none of dexlink's
    /// additions), or a robot station settings file (station.toml format), whose [control]
    /// section is used; default: the station's defaults with the paper's IOP translation
    /// `index`.
    #[arg(long)]
    control: Option<PathBuf>,
    /// Threads for the trials (0: one per CPU); the results do not depend on it.
    #[arg(long, default_value_t = 0)]
    jobs: usize,
    /// Which way the palm faces, for gravity in the simulator and the controller: `down`
    /// (gravity along the palm's −z) or `up` (along +z: the object's weight toward the palm;
    /// the layout study in the findings). Default: the controller settings' gravity (the
    /// station's default, palm down).
    #[arg(long, value_enum)]
    palm: Option<Palm>,
}

impl RunArgs {
    /// What every command that runs trials checks first (so that a bad argument fails now,
    /// not after the trials): at least one trial, the `--json` path writable; and the
    /// controller settings it runs, `--control` on a hand mounted `--palm`.
    fn prepare(&self) -> Result<ControlConfig> {
        if self.trials == 0 {
            bail!("--trials must be at least 1");
        }
        writable(self.json.as_deref())?;
        Ok(with_palm(load_control(self.control.clone())?, self.palm))
    }
}

/// The hand's mounting: which way the palm faces.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum Palm {
    Down,
    Up,
}

impl Palm {
    /// Gravity in the palm frame, m/s².
    fn gravity(self) -> [f64; 3] {
        match self {
            Palm::Down => [0.0, 0.0, -9.81],
            Palm::Up => [0.0, 0.0, 9.81],
        }
    }
}

/// The paper's reported figures (section III-B), for the side-by-side table.
struct Paper {
    xo_max: &'static str,
    xg_range: &'static str,
    command: &'static str,
    method_err: &'static str,
    baseline_err: &'static str,
    unit: &'static str,
}

fn paper(task: Task) -> Paper {
    match task {
        Task::InGrasp => Paper {
            xo_max: "14 th / 12 mi",
            xg_range: "+/-2",
            command: "37 (max 40)",
            method_err: "2 (max 3)",
            baseline_err: "15 (max 20)",
            unit: "deg",
        },
        Task::Sliding => Paper {
            xo_max: "12 th / 5 mi",
            xg_range: "-3..2",
            command: "17 (max 18)",
            method_err: "2 (max 3)",
            baseline_err: "15 (max 16)",
            unit: "mm",
        },
        Task::Pivoting => Paper {
            xo_max: "6 th / 4 mi",
            xg_range: "+/-2",
            command: "35 (max 40)",
            method_err: "1 (max 2)",
            baseline_err: "-",
            unit: "deg",
        },
        // the paper reports no figures for these
        Task::Gaiting | Task::Sequence | Task::Regrasp => Paper {
            xo_max: "-",
            xg_range: "-",
            command: "-",
            method_err: "-",
            baseline_err: "-",
            unit: "",
        },
    }
}

/// A progress bar on stderr (`indicatif`; hidden when stderr is not a terminal).
fn progress_bar(total: usize) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::with_draw_target(
        Some(total as u64),
        indicatif::ProgressDrawTarget::stderr(),
    );
    bar.set_style(
        indicatif::ProgressStyle::with_template("[{bar:30}] {pos}/{len} {elapsed:>4} {msg}")
            .expect("a valid template")
            .progress_chars("#>."),
    );
    bar
}

#[allow(clippy::too_many_lines)] // the CLI's dispatch; to split per subcommand
fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.cmd {
        Cmd::Record {
            task,
            seed,
            object,
            out,
        } => {
            let task = Task::parse(&task).with_context(|| format!("unknown task {task:?}"))?;
            let spec =
                ObjectSpec::load(&object).with_context(|| format!("loading object {object:?}"))?;
            let traj =
                dexlink_lab::experiment::record_trajectory(task, &spec, seed, &default_control())?;
            let comment = format!(
                "dexlink glove recording: the lab's scripted operator, task {}, seed {seed}, 100 Hz,\nrecorded live with the proposed method on the simulated {} (the operator watching it).\nFingertip positions of thumb, index, middle in the default hand's palm frame, mm.\nGenerated by: lab record --task {} --seed {seed} --object {}",
                task.name(),
                spec.name,
                task.name(),
                spec.name
            );
            std::fs::write(&out, traj.to_csv(&comment))
                .with_context(|| format!("writing {}", out.display()))?;
            println!(
                "{} frames ({:.1} s) in {}",
                traj.frames.len(),
                (traj.frames.len() - 1) as f64 * dexlink_lab::experiment::FRAME_S,
                out.display()
            );
            Ok(())
        }
        Cmd::Suite { run } => suite(run),
        Cmd::Additions {
            task,
            object,
            trials,
            seed,
            json,
            jobs: n_jobs,
            palm,
            live,
        } => additions(&task, &object, trials, seed, json, jobs(n_jobs), palm, live),
        Cmd::Family {
            per_kind,
            family_seed,
            run,
            write_objects,
        } => family(per_kind, family_seed, run, write_objects),
        Cmd::Learn { cmd } => learn_cli::run(cmd),
        Cmd::Perf {
            quick,
            features,
            no_loop,
            baseline,
            save_baseline,
            json,
        } => perf(quick, features, no_loop, &baseline, save_baseline, json),
        Cmd::Experiment {
            task,
            object,
            run,
            plots,
            trajectory,
        } => {
            // the output paths fail now, not after the trials
            let control = run.prepare()?;
            let RunArgs {
                trials,
                seed,
                json,
                jobs: n_jobs,
                ..
            } = run;
            let task = Task::parse(&task).with_context(|| {
                format!("unknown task {task:?}: in-grasp, gaiting, sliding, pivoting, sequence or regrasp")
            })?;
            if let Some(dir) = &plots {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("--plots {}", dir.display()))?;
                dexlink_lab::plot::font().map_err(anyhow::Error::msg)?;
            }
            let spec =
                ObjectSpec::load(&object).with_context(|| format!("loading object {object:?}"))?;
            let started = Instant::now();
            let recorded = match &trajectory {
                Some(p) => {
                    let bytes =
                        std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
                    Some(
                        Trajectory::from_recording(
                            &bytes,
                            &dexlink_common::HandModel::default_hand(),
                        )
                        .with_context(|| format!("trajectory {}", p.display()))?,
                    )
                }
                None => None,
            };
            let (method, baseline, _) = run_trials(
                task,
                &spec,
                trials,
                seed,
                &control,
                recorded.as_ref(),
                "",
                jobs(n_jobs),
                false,
            )?;
            let m = summarize(&method);
            let b = summarize(&baseline);
            print_table(task, &spec.name, &[("proposed", &m), ("baseline", &b)]);
            println!(
                "{} trials per method in {:.1} s",
                trials,
                started.elapsed().as_secs_f64()
            );
            if let Some(dir) = plots {
                std::fs::create_dir_all(&dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
                write_plots(&dir, task, &method[0], &baseline[0])?;
                println!("plots in {}", dir.display());
            }
            if let Some(path) = json {
                let doc = serde_json::json!({
                    "task": task.name(),
                    "object": spec.name,
                    "trials": trials,
                    "seed": seed,
                    "method": m,
                    "baseline": b,
                    "method_trials": method,
                    "baseline_trials": baseline,
                    "wall_s": started.elapsed().as_secs_f64(),
                });
                json_out(&path, &doc)?;
            }
            Ok(())
        }
    }
}

/// The controller settings of `--control`: `paper` (the paper's method without dexlink's
/// additions, `ControlConfig::paper`), a station settings file, or the lab's default (the
/// station's defaults with the paper's IOP translation `index`).
fn load_control(path: Option<PathBuf>) -> Result<ControlConfig> {
    match path {
        Some(p) if p.as_os_str() == "paper" => Ok(ControlConfig::paper()),
        Some(p) => {
            let text =
                std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
            dexlink_robot_station::settings::StationSettings::from_toml(&text)
                .map(|s| s.control)
                .with_context(|| format!("station settings {}", p.display()))
        }
        None => Ok(default_control()),
    }
}

/// `lab additions`: the table of each addition's effect.
#[allow(clippy::too_many_arguments)]
fn additions(
    task: &str,
    object: &str,
    trials: usize,
    seed: u64,
    json: Option<PathBuf>,
    jobs: usize,
    palm: Palm,
    live: bool,
) -> Result<()> {
    let task = Task::parse(task).with_context(|| format!("unknown task {task:?}"))?;
    let spec = ObjectSpec::load(object).with_context(|| format!("loading object {object:?}"))?;
    writable(json.as_deref())?;
    if trials == 0 {
        bail!("--trials must be at least 1");
    }
    let started = Instant::now();
    let bar = progress_bar(trials);
    bar.set_message(format!("{} on {}, 18 settings", task.name(), spec.name));
    let rows = dexlink_lab::additions::run(
        task,
        &spec,
        trials,
        seed,
        palm.gravity(),
        live,
        jobs,
        &|| bar.inc(1),
    )?;
    bar.finish_and_clear();
    println!(
        "{} on {}, seeds {seed}-{} ({}): successes, the headline error mean (max) as `experiment` prints it, dropped",
        task.name(),
        spec.name,
        seed + trials as u64 - 1,
        if live {
            "each setting's own trajectory"
        } else {
            "the defaults' trajectories replayed"
        }
    );
    let cell = |c: &dexlink_lab::additions::Cell| {
        format!(
            "{}/{}, {:.1} ({:.1}), {} dropped",
            c.successes, c.trials, c.error_mean, c.error_max, c.dropped
        )
    };
    println!(
        "{:<42} {:>30} {:>30}",
        "addition", "defaults without it", "the paper's method with it"
    );
    for r in &rows {
        println!(
            "{:<42} {:>30} {:>30}",
            r.addition
                .unwrap_or("(none: the defaults / the paper as written)"),
            cell(&r.defaults_without),
            cell(&r.paper_with)
        );
    }
    let wall_s = started.elapsed().as_secs_f64();
    println!("{} replays in {wall_s:.1} s", trials * rows.len() * 2);
    if let Some(path) = json {
        let doc = serde_json::json!({
            "task": task.name(),
            "object": spec.name,
            "seed": seed,
            "trials": trials,
            "live": live,
            "rows": rows,
            "wall_s": wall_s,
        });
        json_out(&path, &doc)?;
    }
    Ok(())
}

/// `lab family`: generate, run, print per shape, write the JSON (and the objects).
#[allow(clippy::too_many_lines)] // one study's table; to split
fn family(
    per_kind: usize,
    family_seed: u64,
    args: RunArgs,
    write_objects: Option<PathBuf>,
) -> Result<()> {
    use dexlink_lab::family::{self, KINDS};
    let control = args.prepare()?;
    let RunArgs {
        trials,
        seed,
        json,
        jobs: n_jobs,
        ..
    } = args;
    if per_kind == 0 {
        bail!("--per-kind must be at least 1");
    }
    let members: Vec<_> = KINDS
        .iter()
        .flat_map(|&k| (0..per_kind).map(move |i| family::member(k, i, family_seed)))
        .collect();
    if let Some(dir) = &write_objects {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for m in &members {
            let path = dir.join(format!("{}.toml", m.name));
            std::fs::write(&path, family::to_toml(m))
                .with_context(|| format!("writing {}", path.display()))?;
        }
    }
    let started = Instant::now();
    let bar = progress_bar(members.len() * trials);
    bar.set_message(format!("object family ({} threads)", jobs(n_jobs)));
    let results = family::run(&members, trials, seed, &control, jobs(n_jobs), &|| {
        bar.inc(1)
    })?;
    bar.finish_and_clear();
    let wall_s = started.elapsed().as_secs_f64();
    println!(
        "object family {family_seed}: {per_kind} objects per shape, the sequence {trials} times each (seeds {seed}-{}), the proposed method",
        seed + trials as u64 - 1
    );
    let phases = [
        (None, "pinch"),
        (Some(Task::InGrasp), "in-grasp"),
        (Some(Task::Gaiting), "gaiting"),
        (Some(Task::Sliding), "sliding"),
        (Some(Task::Pivoting), "pivoting"),
    ];
    let causes = ["edge", "normal", "slip", "command"];
    println!(
        "{:<18} {:>14} {:>8}   failed in: {}   cause: {}",
        "shape",
        "successes",
        "dropped",
        phases.map(|p| p.1).join(" "),
        causes.join(" ")
    );
    let mut kinds_json = Vec::new();
    for kind in KINDS {
        let rs: Vec<_> = results.iter().filter(|r| r.member.kind == kind).collect();
        let n: usize = rs.iter().map(|r| r.trials).sum();
        let ok: usize = rs.iter().map(|r| r.successes).sum();
        let fails: Vec<_> = rs.iter().flat_map(|r| &r.failures).collect();
        let dropped = fails.iter().filter(|f| f.dropped).count();
        let by_phase = phases.map(|(p, _)| fails.iter().filter(|f| f.phase == p).count());
        let by_cause = causes.map(|c| fails.iter().filter(|f| f.causes.contains(&c)).count());
        println!(
            "{:<18} {:>6}/{:<3} {:>3} % {:>8}   failed in: {}   cause: {}",
            kind.name(),
            ok,
            n,
            (100.0 * ok as f64 / n.max(1) as f64).round(),
            dropped,
            by_phase.map(|c| c.to_string()).join(" "),
            by_cause.map(|c| c.to_string()).join(" "),
        );
        kinds_json.push(serde_json::json!({
            "kind": kind,
            "name": kind.name(),
            "trials": n,
            "successes": ok,
            "dropped": dropped,
            "failed_in": phases.iter().zip(by_phase).map(|((_, name), c)| (name.to_string(), c)).collect::<std::collections::BTreeMap<_, _>>(),
            "causes": causes.iter().zip(by_cause).map(|(name, c)| (name.to_string(), c)).collect::<std::collections::BTreeMap<_, _>>(),
        }));
    }
    println!("per object (across mm, g, friction: successes; failures as phase/cause):");
    for r in &results {
        let m = &r.member;
        let f: Vec<String> = r
            .failures
            .iter()
            .map(|f| {
                let ph = f.phase.map_or("pinch", |p| p.name());
                format!("{ph}/{}", f.causes.join("+"))
            })
            .collect();
        println!(
            "  {:<22} {:>5.1} {:>4.0} {:>5.2}: {}/{}  {}",
            m.name,
            m.across_mm,
            m.mass_kg * 1000.0,
            m.friction,
            r.successes,
            r.trials,
            f.join(", ")
        );
    }
    println!("{} trials in {wall_s:.1} s", members.len() * trials);
    if let Some(path) = json {
        let doc = serde_json::json!({
            "family_seed": family_seed,
            "per_kind": per_kind,
            "first_seed": seed,
            "trials": trials,
            "kinds": kinds_json,
            "members": results,
            "wall_s": wall_s,
        });
        json_out(&path, &doc)?;
    }
    Ok(())
}

/// Write a command's JSON document and say where.
fn json_out(path: &std::path::Path, doc: &serde_json::Value) -> Result<()> {
    learn_cli::write_json(path, doc)?;
    println!("json in {}", path.display());
    Ok(())
}

/// `control` on a hand mounted with its palm `palm` (as it is without).
fn with_palm(control: ControlConfig, palm: Option<Palm>) -> ControlConfig {
    match palm {
        Some(p) => ControlConfig {
            gravity_mps2: p.gravity(),
            ..control
        },
        None => control,
    }
}

/// `trials` trials of `task` on `spec` from `seed`, each with both methods on the same
/// operator trajectory: recorded live with the proposed method (the operator watching the
/// object), or `recorded` in every trial. Trials run on `jobs` threads (each its own
/// simulator; every trial's result depends only on its seed, so the results, in trial order,
/// are the same for any `jobs`). A progress bar on stderr, its label prefixed by `label`.
/// With `paper`, each trajectory is also replayed with the paper's method as written
/// (`ControlConfig::paper`), the third list (empty without).
#[allow(clippy::too_many_arguments)]
fn run_trials(
    task: Task,
    spec: &ObjectSpec,
    trials: usize,
    seed: u64,
    control: &ControlConfig,
    recorded: Option<&Trajectory>,
    label: &str,
    jobs: usize,
    paper: bool,
) -> Result<TrialLists> {
    let bar = progress_bar((2 + usize::from(paper)) * trials);
    bar.set_message(format!(
        "{label}{} ({} threads)",
        task.name(),
        jobs.min(trials)
    ));
    let paper_control = ControlConfig {
        gravity_mps2: control.gravity_mps2,
        ..ControlConfig::paper()
    };
    let one = |k: usize| -> Result<(TrialResult, TrialResult, Option<TrialResult>)> {
        let s = seed + k as u64;
        let live;
        let traj = match recorded {
            Some(t) => t,
            None => {
                live = record_trajectory(task, spec, s, control)?;
                &live
            }
        };
        let m = replay_trial(task, spec, s, Method::Proposed, control, traj)?;
        bar.inc(1);
        let b = replay_trial(task, spec, s, Method::Baseline, control, traj)?;
        bar.inc(1);
        let p = if paper {
            let p = replay_trial(task, spec, s, Method::Proposed, &paper_control, traj)?;
            bar.inc(1);
            Some(p)
        } else {
            None
        };
        Ok((m, b, p))
    };
    let ks: Vec<usize> = (0..trials).collect();
    let results = dexlink_lab::parallel::map(&ks, jobs, |&k| one(k));
    bar.finish_and_clear();
    let mut lists = (Vec::new(), Vec::new(), Vec::new());
    for (k, r) in results.into_iter().enumerate() {
        let (m, b, p) = r.with_context(|| format!("trial {} (seed {})", k + 1, seed + k as u64))?;
        lists.0.push(m);
        lists.1.push(b);
        lists.2.extend(p);
    }
    Ok(lists)
}

/// What [`run_trials`] gives: the proposed method's trials, the baseline's, the paper's.
type TrialLists = (Vec<TrialResult>, Vec<TrialResult>, Vec<TrialResult>);

use dexlink_lab::parallel::jobs;

/// The suite's three columns side by side: the paper's method as written, dexlink's
/// defaults, the baseline; each run's headline error mean (max) and successes.
fn print_columns(columns: &[(String, Summary, Summary, Summary)]) {
    println!(
        "
three columns: the paper's method as written (--control paper), dexlink's defaults, the baseline"
    );
    println!(
        "{:<28} {:>24} {:>24} {:>24}",
        "run: error mean (max), successes", "paper-literal", "dexlink", "baseline"
    );
    let cell = |s: &Summary| {
        format!(
            "{:.1} ({:.1}), {}/{}",
            s.steady_state_error_mean, s.steady_state_error_max, s.successes, s.trials
        )
    };
    for (run, p, m, b) in columns {
        println!("{run:<28} {:>24} {:>24} {:>24}", cell(p), cell(m), cell(b));
    }
}

/// Fail now, with the path, if `path` cannot be written (it is created, empty).
fn writable(path: Option<&std::path::Path>) -> Result<()> {
    if let Some(p) = path {
        std::fs::File::create(p).with_context(|| format!("--json {}", p.display()))?;
    }
    Ok(())
}

/// `lab suite`: every run, its table, then the acceptance checks and the wall time.
fn suite(args: RunArgs) -> Result<()> {
    let control = args.prepare()?;
    let RunArgs {
        trials,
        seed,
        json,
        jobs: n_jobs,
        ..
    } = args;
    let mut runs: Vec<(Task, &str)> = [Task::InGrasp, Task::Gaiting, Task::Sliding, Task::Pivoting]
        .into_iter()
        .map(|t| (t, "screwdriver"))
        .collect();
    for o in ["screwdriver", "textured-grip", "wavy-grip", "plug-adapter"] {
        runs.push((Task::Sequence, o));
    }
    let started = Instant::now();
    let mut checks = Vec::new();
    let mut docs = Vec::new();
    let mut columns = Vec::new();
    for (k, &(task, object)) in runs.iter().enumerate() {
        let spec =
            ObjectSpec::load(object).with_context(|| format!("loading object {object:?}"))?;
        let t0 = Instant::now();
        let label = format!("run {}/{}: ", k + 1, runs.len());
        // the paper-literal column on the same operator trajectories
        let (method, baseline, paper_trials) = run_trials(
            task,
            &spec,
            trials,
            seed,
            &control,
            None,
            &label,
            jobs(n_jobs),
            true,
        )?;
        let (m, b) = (summarize(&method), summarize(&baseline));
        let p = summarize(&paper_trials);
        print_table(
            task,
            &spec.name,
            &[("paper-literal", &p), ("dexlink", &m), ("baseline", &b)],
        );
        let wall = t0.elapsed().as_secs_f64();
        println!("{trials} trials per method in {wall:.1} s");
        let run_checks = dexlink_lab::acceptance::checks(task, &spec.name, &m, &b);
        columns.push((
            format!("{} on {}", task.name(), spec.name),
            p.clone(),
            m.clone(),
            b.clone(),
        ));
        docs.push(serde_json::json!({
            "task": task.name(),
            "object": spec.name,
            "method": m,
            "paper": p,
            "baseline": b,
            "checks": run_checks,
            "wall_s": wall,
        }));
        checks.extend(run_checks);
    }
    let wall = started.elapsed().as_secs_f64();
    println!("\nacceptance (issue 4), {trials} trials per run from seed {seed}:");
    println!(
        "{:<28} {:<40} {:>40} {:>14}  verdict",
        "run", "check", "measured", "goal"
    );
    for c in &checks {
        println!(
            "{:<28} {:<40} {:>40} {:>14}  {}",
            c.run,
            c.what,
            c.measured,
            c.goal,
            if c.met { "met" } else { "MISSED" }
        );
    }
    let met = checks.iter().filter(|c| c.met).count();
    print_columns(&columns);
    println!(
        "{met} of {} checks met; the suite ran {} runs in {wall:.1} s",
        checks.len(),
        runs.len()
    );
    if let Some(path) = json {
        let doc = serde_json::json!({
            "trials": trials,
            "seed": seed,
            "runs": docs,
            "checks_met": met,
            "checks_total": checks.len(),
            "wall_s": wall,
        });
        json_out(&path, &doc)?;
    }
    Ok(())
}

/// One row of a comparison table: label, one figure per column, the paper's.
fn row(label: &str, values: &[String], paper: &str) {
    let mut line = format!("{label:<34}");
    for v in values {
        line += &format!(" {v:>16}");
    }
    println!("{line} {paper:>18}");
}

/// The paper's metrics of `task` on `object` for each of `cols` (name, summary: the same
/// operator trajectories), beside the paper's reported figures.
#[allow(clippy::too_many_lines)] // one table's rows; to split
fn print_table(task: Task, object: &str, cols: &[(&str, &Summary)]) {
    let p = paper(task);
    let trials = cols.first().map_or(0, |c| c.1.trials);
    println!("\n{} on {} ({} trials)", task.name(), object, trials);
    let each = |f: &dyn Fn(&Summary) -> String| -> Vec<String> {
        cols.iter().map(|(_, s)| f(s)).collect()
    };
    let names: Vec<String> = cols.iter().map(|c| c.0.to_string()).collect();
    row("", &names, "paper");
    row(
        "P(x_o) max, mm",
        &each(&|s| format!("{:.1}", s.xo_penetration_max_mm)),
        p.xo_max,
    );
    row(
        "P(x_g) range while grasping, mm",
        &each(&|s| {
            format!(
                "{:.1}..{:.1}",
                s.xg_penetration_min_mm, s.xg_penetration_max_mm
            )
        }),
        p.xg_range,
    );
    row(
        &format!("command, {} (mean)", p.unit),
        &each(&|s| format!("{:.1}", s.command)),
        p.command,
    );
    row(
        &format!("steady-state error, {} mean (max)", p.unit),
        &each(&|s| {
            format!(
                "{:.1} ({:.1})",
                s.steady_state_error_mean, s.steady_state_error_max
            )
        }),
        &format!("{} / {}", p.method_err, p.baseline_err),
    );
    // a figure to `d` decimals; "-" where it is undefined (NaN)
    let f = |v: f64, d: usize| {
        if v.is_finite() {
            format!("{v:.d$}")
        } else {
            "-".to_string()
        }
    };
    let sliding = |s: &Summary| s.phases.iter().find(|p| p.task == Task::Sliding).cloned();
    if cols.iter().all(|(_, s)| sliding(s).is_some()) {
        let slide = |g: &dyn Fn(&dexlink_lab::experiment::PhaseSummary) -> String| {
            each(&|s| sliding(s).map(|p| g(&p)).unwrap_or_default())
        };
        row(
            "slide on the object (mocap), mm",
            &slide(&|p| f(p.object_slide_mm, 1)),
            "-",
        );
        row(
            "slide: index / pinch normal force",
            &slide(&|p| f(p.slide_hold_ratio, 2)),
            "hold needs >= 1",
        );
        row(
            "slide: index touching, share",
            &slide(&|p| f(p.index_contact_share, 2)),
            "-",
        );
    }
    row(
        "successes",
        &each(&|s| format!("{}/{}", s.successes, s.trials)),
        "-",
    );
    // what the grasp did to the object itself (motion capture), mean over the trials
    let moved = |p: &dexlink_lab::experiment::PhaseSummary| {
        format!("{:.1} / {:.1}", p.object_moved_mm, p.object_axis_turn_deg)
    };
    if cols.iter().all(|(_, s)| s.phases.len() == 1) {
        row(
            "object moved mm / axis turned deg",
            &each(&|s| moved(&s.phases[0])),
            "-",
        );
    }
    if cols.iter().any(|(_, s)| s.phases.len() > 1) {
        println!(
            "phases: command, error mean (max), P(x_g) range, reached (>= {:.0} % of the \
             command; mean share), object moved mm / axis turned deg",
            100.0 * dexlink_lab::experiment::REACHED_SHARE
        );
        let share = |x: f64| {
            if x.is_finite() {
                format!("{:.0}%", 100.0 * x)
            } else {
                "-".to_string()
            }
        };
        let n = cols.iter().map(|c| c.1.phases.len()).max().unwrap_or(0);
        for k in 0..n {
            for (name, s) in cols {
                let Some(pm) = s.phases.get(k) else { continue };
                println!(
                    "  {:<10} {:<14} {:>6.1} {:>5.1} ({:>4.1}) {:>5.1}..{:<5.1} {:>2}/{} {:>5} {:>13}",
                    format!("{:?}", pm.task),
                    name,
                    pm.command,
                    pm.steady_state_error_mean,
                    pm.steady_state_error_max,
                    pm.xg_penetration_min_mm,
                    pm.xg_penetration_max_mm,
                    pm.reached,
                    s.trials,
                    share(pm.reached_share),
                    moved(pm),
                );
            }
        }
    }
}

fn write_plots(dir: &std::path::Path, task: Task, m: &TrialResult, b: &TrialResult) -> Result<()> {
    let pen = |r: &TrialResult, i: usize, g: bool| -> Vec<(f64, f64)> {
        r.samples
            .iter()
            .map(|s| {
                (
                    s.t,
                    if s.grasping[i] {
                        if g { s.p_xg[i] } else { s.p_xo[i] }
                    } else {
                        f64::NAN
                    },
                )
            })
            .collect()
    };
    for (i, name) in [(0usize, "thumb"), (2, "middle")] {
        let chart = Chart {
            title: format!("{}: penetration of the {name} (Fig. 6/7 a)", task.name()),
            x_label: "t [s]".into(),
            y_label: "P [mm]".into(),
            band: Some((-2.0, 2.0)),
            series: vec![
                Series {
                    name: "P(x_o)".into(),
                    color: BLUE,
                    points: pen(m, i, false),
                    dashed: false,
                },
                Series {
                    name: "P(x_g) proposed".into(),
                    color: PINK,
                    points: pen(m, i, true),
                    dashed: false,
                },
                Series {
                    name: "P baseline".into(),
                    color: ORANGE,
                    points: pen(b, i, false),
                    dashed: true,
                },
            ],
        };
        chart
            .save(&dir.join(format!("{}-penetration-{}", task.name(), name)))
            .map_err(anyhow::Error::msg)?;
    }
    let quantity = if task == Task::Sliding {
        "displacement [mm]"
    } else {
        "rotation [deg]"
    };
    let chart = Chart {
        title: format!("{}: operator and robot (Fig. 6/7 b)", task.name()),
        x_label: "t [s]".into(),
        y_label: quantity.into(),
        band: None,
        series: vec![
            Series {
                name: "operator x_o".into(),
                color: BLUE,
                points: m.operator_metric.iter().map(|&(t, o, _)| (t, o)).collect(),
                dashed: false,
            },
            Series {
                name: "robot x_r proposed".into(),
                color: PINK,
                points: m.operator_metric.iter().map(|&(t, _, r)| (t, r)).collect(),
                dashed: false,
            },
            Series {
                name: "robot x_r baseline".into(),
                color: GREEN,
                points: b.operator_metric.iter().map(|&(t, _, r)| (t, r)).collect(),
                dashed: true,
            },
        ],
    };
    chart
        .save(&dir.join(format!("{}-tracking", task.name())))
        .map_err(anyhow::Error::msg)?;
    Ok(())
}

fn perf(
    quick: bool,
    features: bool,
    no_loop: bool,
    baseline: &std::path::Path,
    save: Option<PathBuf>,
    json: Option<PathBuf>,
) -> Result<()> {
    use dexlink_lab::perf;
    if cfg!(debug_assertions) {
        eprintln!("warning: a debug build; its figures are not comparable (cargo run --release)");
    }
    for p in save.iter().chain(json.iter()) {
        // checked before minutes of measuring; append: the baseline itself may be the target
        std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(p)
            .with_context(|| format!("cannot write {}", p.display()))?;
    }
    let base = match perf::Baseline::load(baseline) {
        Ok(b) => Some(b),
        Err(e) => {
            eprintln!("no baseline to compare with: {e:#}");
            None
        }
    };
    let effort = if quick {
        perf::Effort::QUICK
    } else {
        perf::Effort::FULL
    };
    let figures = perf::measure(effort, !no_loop)?;
    if let Some(b) = &base {
        println!("baseline: {} on {} ({})", b.commit, b.machine, b.note);
    }
    let slow = perf::print(&figures, base.as_ref());
    if features {
        println!("\nthe simulator's features, each changed alone (ms per simulated second):");
        println!(
            "{:<48} {:>16} {:>14}",
            "change", "with controller", "physics alone"
        );
        for (name, w, p) in perf::pinned(|| perf::sim_features(effort.sim_seconds))? {
            println!("{name:<48} {w:>13.1} ms {p:>11.1} ms");
        }
    }
    println!(
        "perf: {} figure(s) more than {:.0} % slower than the baseline",
        slow,
        perf::SLOWDOWN * 100.0
    );
    if let Some(p) = json {
        std::fs::write(&p, serde_json::to_string_pretty(&figures)?)?;
    }
    if let Some(p) = save {
        let commit = std::process::Command::new("git")
            .args(["rev-parse", "--short", "HEAD"])
            .output()
            .ok()
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
            .unwrap_or_default();
        let b = perf::Baseline {
            commit,
            machine: format!(
                "{} CPUs",
                std::thread::available_parallelism().map_or(1, |n| n.get())
            ),
            note: format!("lab perf{}", if quick { " --quick" } else { "" }),
            figures: figures.iter().map(|f| (f.key.clone(), f.value)).collect(),
        };
        std::fs::write(&p, serde_json::to_string_pretty(&b)? + "\n")?;
        println!("baseline written to {}", p.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn palm_sets_the_gravity_and_without_it_the_settings_keep_theirs() {
        let mut c = ControlConfig::paper();
        c.gravity_mps2 = [0.0, -9.81, 0.0];
        assert_eq!(with_palm(c.clone(), None).gravity_mps2, [0.0, -9.81, 0.0]);
        let up = with_palm(c.clone(), Some(Palm::Up));
        assert_eq!(up.gravity_mps2, [0.0, 0.0, 9.81]);
        // nothing else changes
        assert_eq!(
            format!(
                "{:?}",
                ControlConfig {
                    gravity_mps2: c.gravity_mps2,
                    ..up
                }
            ),
            format!("{c:?}")
        );
        assert_eq!(
            with_palm(c, Some(Palm::Down)).gravity_mps2,
            [0.0, 0.0, -9.81]
        );
    }

    #[test]
    fn control_paper_is_the_preset_and_a_file_is_read() {
        let p = load_control(Some(PathBuf::from("paper"))).unwrap();
        assert_eq!(format!("{p:?}"), format!("{:?}", ControlConfig::paper()));
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("s.toml");
        std::fs::write(&f, "[control]\nnormal_follow_s = 0.0\n").unwrap();
        assert_eq!(load_control(Some(f)).unwrap().normal_follow_s, 0.0);
        assert!(load_control(Some(dir.path().join("missing.toml"))).is_err());
        assert_eq!(
            format!("{:?}", load_control(None).unwrap()),
            format!("{:?}", default_control())
        );
    }

    /// Trials on two threads give what they give on one, in the same order: each trial's
    /// result depends on its seed alone.
    #[test]
    fn trials_on_two_threads_are_the_trials_on_one() {
        let spec = ObjectSpec::load("screwdriver").unwrap();
        let control = default_control();
        let run = |jobs| {
            let (m, b, _) =
                run_trials(Task::InGrasp, &spec, 3, 5, &control, None, "", jobs, false).unwrap();
            serde_json::to_string(&(m, b)).unwrap()
        };
        let one = run(1);
        assert_eq!(one, run(2));
        // and the trials differ from each other (the seed matters), so order is checked
        let (m, _, _) =
            run_trials(Task::InGrasp, &spec, 2, 5, &control, None, "", 2, false).unwrap();
        assert_ne!(
            serde_json::to_string(&m[0]).unwrap(),
            serde_json::to_string(&m[1]).unwrap()
        );
    }
}
