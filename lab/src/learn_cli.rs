//! `lab learn collect|train|evaluate|report|all`: the command line of section III-C's
//! imitation learning (`dexlink_lab::learn`), its progress bars, its table beside the
//! paper's and its boxplots.

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use dexlink_lab::learn::{self, Condition, DEFAULT_LAGS, Evaluation};
use dexlink_lab::plot::BoxChart;
use dexlink_learn::features::ActionSource;
use dexlink_learn::train::TrainConfig;
use dexlink_robot_station::sim::ObjectSpec;
use std::path::{Path, PathBuf};

#[derive(Subcommand, Debug)]
pub enum LearnCmd {
    /// Teleoperate the demonstrations (the scripted operator, the proposed method) and
    /// record each with the robot station's recorder: DIR/demos/demo-<seed>.mcap.
    Collect {
        #[command(flatten)]
        common: Common,
    },
    /// Train the x_o and the x_g policy on DIR/demos: DIR/models/policy-x_o.safetensors,
    /// policy-x_g.safetensors, DIR/training.json.
    Train {
        #[command(flatten)]
        common: Common,
        #[command(flatten)]
        train: TrainArgs,
    },
    /// Run C1, C2 and C3 in the simulator on the evaluation seeds: DIR/evaluation.json.
    Evaluate {
        #[command(flatten)]
        common: Common,
        #[command(flatten)]
        eval: EvalArgs,
    },
    /// Print the evaluation beside the paper's figures and draw the boxplots
    /// (DIR/penetration.svg|png, DIR/sliding.svg|png).
    Report {
        #[command(flatten)]
        common: Common,
        /// Also write the figures as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Report DIR/replay.json (`evaluate --replay`) instead.
        #[arg(long)]
        replay: bool,
    },
    /// collect, train, evaluate and report in one go.
    All {
        #[command(flatten)]
        common: Common,
        #[command(flatten)]
        train: TrainArgs,
        #[command(flatten)]
        eval: EvalArgs,
    },
}

#[derive(Args, Debug)]
pub struct Common {
    /// Working folder: demos/, models/, training.json, evaluation.json, the plots.
    #[arg(long, default_value = "target/learn")]
    dir: PathBuf,
    /// Demonstrations to collect.
    #[arg(long, default_value_t = learn::DEMOS)]
    demos: usize,
}

#[derive(Args, Debug)]
pub struct TrainArgs {
    /// The policy's input frames, ticks back (4 ms each), comma-separated: 0 alone is a
    /// single-frame policy.
    #[arg(long, value_delimiter = ',', default_values_t = DEFAULT_LAGS)]
    lags: Vec<usize>,
    /// Give the policy the phase clock (seconds since (b)) besides the frames.
    #[arg(long)]
    clock: bool,
    /// Adam steps per policy.
    #[arg(long, default_value_t = TrainConfig::default().steps)]
    steps: usize,
    /// Gaussian noise on the normalised inputs while training (standard deviation).
    #[arg(long, default_value_t = TrainConfig::default().input_noise)]
    input_noise: f64,
    /// Hidden layer widths, comma-separated.
    #[arg(long, value_delimiter = ',', default_values_t = TrainConfig::default().hidden)]
    hidden: Vec<usize>,
}

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Runs per combination.
    #[arg(long, default_value_t = 5)]
    runs: usize,
    /// The first run's seed (run k uses it + k). The default is the held-out block the
    /// headline figures come from; the input history and the end condition were chosen on
    /// the development block from `dexlink_lab::learn::DEV_EVAL_SEED`.
    #[arg(long, default_value_t = learn::EVAL_SEEDS.start)]
    first_seed: u64,
    /// Write the evaluation's figures as JSON here too.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Threads for the runs (0: one per CPU); the results do not depend on it.
    #[arg(long, default_value_t = 0)]
    jobs: usize,
    /// Instead of the policies, replay the first --runs demonstrations' own recorded
    /// actions open loop on their own seeds (what the data can do with nothing learned);
    /// written to DIR/replay.json, not evaluation.json.
    #[arg(long)]
    replay: bool,
}

fn screwdriver() -> Result<ObjectSpec> {
    ObjectSpec::load("screwdriver").context("loading the screwdriver")
}

fn collect(c: &Common) -> Result<()> {
    if c.demos < learn::VALIDATION_DEMOS + 1 {
        bail!("--demos must be at least {}", learn::VALIDATION_DEMOS + 1);
    }
    let dir = c.dir.join("demos");
    // a collection is one set: the old one's files go, not mixed with the new (only the
    // files a collection writes: nothing else in the folder is touched)
    if let Ok(entries) = std::fs::read_dir(&dir) {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with("demo-")
                && (name.ends_with(".mcap") || name.ends_with(".mcap.rejected"))
            {
                std::fs::remove_file(e.path())
                    .with_context(|| format!("removing {}", e.path().display()))?;
            }
        }
    }
    let bar = crate::progress_bar(c.demos);
    bar.set_message("collecting demonstrations");
    let t0 = std::time::Instant::now();
    let got = learn::collect(&screwdriver()?, &dir, c.demos, &|k| {
        bar.set_position(k as u64)
    })?;
    bar.finish_and_clear();
    let rejected: Vec<u64> = got.iter().filter(|d| !d.success).map(|d| d.seed).collect();
    let ticks: u64 = got.iter().filter(|d| d.success).map(|d| d.ticks).sum();
    println!(
        "{} demonstrations ({} ticks) in {} in {:.1} s; {} rejected (seeds {:?}: the object dropped)",
        c.demos,
        ticks,
        dir.display(),
        t0.elapsed().as_secs_f64(),
        rejected.len(),
        rejected
    );
    write_json(&c.dir.join("collection.json"), &got)
}

fn train(c: &Common, t: &TrainArgs) -> Result<learn::Trained> {
    if t.lags.is_empty() || t.hidden.contains(&0) || t.steps == 0 {
        bail!("--lags, --hidden and --steps need values above zero");
    }
    if !(t.input_noise >= 0.0 && t.input_noise <= 10.0) {
        bail!("--input-noise must be 0 to 10");
    }
    let cfg = TrainConfig {
        hidden: t.hidden.clone(),
        steps: t.steps,
        input_noise: t.input_noise,
        seed: learn::TRAIN_SEED,
        ..TrainConfig::default()
    };
    let bar = crate::progress_bar(2 * t.steps);
    let mut lasts = 0.0;
    let trained = learn::train(
        &c.dir.join("demos"),
        &c.dir.join("models"),
        &t.lags,
        t.clock,
        &cfg,
        &mut |a, s, l| {
            lasts = 0.98 * lasts + 0.02 * l;
            if s % 50 == 0 {
                let off = if a == ActionSource::Operator {
                    0
                } else {
                    t.steps
                };
                bar.set_position((off + s) as u64);
                bar.set_message(format!("policy on {}: loss {lasts:.4}", a.name()));
            }
        },
    )?;
    bar.finish_and_clear();
    for (name, r) in [("x_o", &trained.x_o), ("x_g", &trained.x_g)] {
        println!(
            "policy on {name}: {} training / {} validation pairs, loss (eq. 8, normalised) training {:.4}, validation {:.4}, {:.1} s",
            r.train_pairs,
            r.validation_pairs,
            r.final_train_loss,
            r.final_validation_loss,
            r.wall_s
        );
    }
    println!(
        "left out: {} ticks in HOLD or SAFE, {} not finite; validation demonstrations {:?}",
        trained.counts.hold_or_safe, trained.counts.not_finite, trained.validation_demos
    );
    write_json(&c.dir.join("training.json"), &trained)?;
    Ok(trained)
}

fn evaluate(c: &Common, e: &EvalArgs, trained: Option<learn::Trained>) -> Result<Evaluation> {
    if e.runs == 0 || e.runs > 100 {
        bail!("--runs must be 1 to 100");
    }
    if let Some(p) = &e.json {
        std::fs::File::create(p).with_context(|| format!("--json {}", p.display()))?;
    }
    let seeds: Vec<u64> = (e.first_seed..).take(e.runs).collect();
    if seeds.iter().any(|s| learn::DEMO_SEEDS.contains(s)) {
        bail!(
            "--first-seed: evaluation seeds must not be demonstration seeds ({:?})",
            learn::DEMO_SEEDS
        );
    }
    let bar = crate::progress_bar(3 * e.runs);
    bar.set_message("evaluating C1, C2, C3");
    let mut ev = if e.replay {
        learn::evaluate_replay(
            &c.dir.join("demos"),
            &screwdriver()?,
            e.runs,
            crate::jobs(e.jobs),
            &|| bar.inc(1),
        )?
    } else {
        learn::evaluate(
            &c.dir.join("demos"),
            &c.dir.join("models"),
            &screwdriver()?,
            &seeds,
            crate::jobs(e.jobs),
            &|| bar.inc(1),
        )?
    };
    bar.finish_and_clear();
    if e.replay {
        write_json(&c.dir.join("replay.json"), &ev)?;
        if let Some(p) = &e.json {
            write_json(p, &ev)?;
        }
        return Ok(ev);
    }
    // what the policies were trained with, kept beside what they did
    ev.training = match trained {
        Some(t) => Some(t),
        None => std::fs::read_to_string(c.dir.join("training.json"))
            .ok()
            .and_then(|s| serde_json::from_str::<learn::Trained>(&s).ok()),
    };
    write_json(&c.dir.join("evaluation.json"), &ev)?;
    if let Some(p) = &e.json {
        write_json(p, &ev)?;
    }
    Ok(ev)
}

/// Write `v` as pretty JSON to `path`.
pub(crate) fn write_json<T: serde::Serialize>(path: &Path, v: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(v)?;
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

fn ci(v: [f64; 2]) -> String {
    format!("[{:.2}, {:.2}]", v[0], v[1])
}

/// Print the evaluation beside the paper's figures, draw the boxplots.
#[allow(clippy::too_many_lines)] // the report's sections in order; to split
fn report(c: &Common, json: Option<&Path>, replay: bool) -> Result<()> {
    let path = c.dir.join(if replay {
        "replay.json"
    } else {
        "evaluation.json"
    });
    let v = learn::load_evaluation(&path)?;
    let conds = [&v.c1, &v.c2, &v.c3];
    let names = Condition::ALL.map(Condition::name);
    println!("imitation learning (section III-C), {}", path.display());
    println!(
        "{:<34}{:>12}{:>12}{:>12}{:>26}",
        "", "C1", "C2", "C3", "paper"
    );
    let row = |label: &str, f: &dyn Fn(&learn::ConditionSummary) -> String, paper: &str| {
        let cells: Vec<String> = conds.iter().map(|k| f(k)).collect();
        println!(
            "{label:<34}{:>12}{:>12}{:>12}{paper:>26}",
            cells[0], cells[1], cells[2]
        );
    };
    row(
        "successes",
        &|k| format!("{}/{}", k.successes, k.runs),
        "C1 0/5, C2 5/5, C3 5/5",
    );
    row(
        "  reached, not held",
        &|k| format!("{}/{}", k.successes_without_hold, k.runs),
        "",
    );
    row(
        "  at the paper's literal 30 deg",
        &|k| format!("{}/{}", k.successes_at_30_deg, k.runs),
        "",
    );
    row(
        "penetration mean, mm",
        &|k| format!("{:.2}", k.penetration_mean_mm),
        "-",
    );
    row(
        "sliding mean (successes), mm",
        &|k| format!("{:.1}", k.sliding_mean_mm),
        "-",
    );
    for (label, x, paper) in [
        (
            "CI95 penetration C2 - C3, mm",
            v.ci_penetration_c2_c3_mm,
            "[0.40, 0.43]",
        ),
        (
            "CI95 penetration C2 - C1, mm",
            v.ci_penetration_c2_c1_mm,
            "[-4.1, -4.0]",
        ),
        (
            "CI95 sliding C2 - C3, mm",
            v.ci_sliding_c2_c3_mm,
            "[-2.0, 5.3]",
        ),
    ] {
        println!("{label:<34}{:>36}{paper:>26}", ci(x));
    }
    for (k, s) in names.iter().zip(conds) {
        let ends: Vec<String> = s
            .runs_detail
            .iter()
            .map(|r| {
                format!(
                    "{} {:?} {:.1} s {:.1} deg",
                    r.seed, r.end, r.duration_s, r.final_axis_deg
                )
            })
            .collect();
        println!("  {k} runs: {}", ends.join("; "));
    }
    let g = &v.goal;
    let within = g
        .demo_end_deg
        .iter()
        .filter(|d| **d <= g.threshold_deg)
        .count();
    let lo = g
        .demo_start_deg
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    let hi = g
        .demo_start_deg
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    println!(
        "end condition: the object's axis within {:.1} deg of the demonstrations' mean final axis, held {} s ({} of {} demonstrations end within it; they start {lo:.0}-{hi:.0} deg from it), or the action still for {} s, or {}x the longest demonstration ({:.1} s)",
        g.threshold_deg,
        learn::END_HOLD_S,
        within,
        g.demo_end_deg.len(),
        learn::STILL_S,
        learn::TIME_LIMIT,
        g.longest_demo_s,
    );
    let pen = BoxChart {
        title: "Average penetration of thumb and middle per time step".into(),
        y_label: "P [mm]".into(),
        boxes: (0..3)
            .map(|k| (names[k].to_string(), v.penetration_steps[k].clone()))
            .collect(),
    };
    let sl = BoxChart {
        title: "Sliding amount on the object (successful runs)".into(),
        y_label: "sliding [mm]".into(),
        boxes: (0..3)
            .map(|k| {
                (
                    names[k].to_string(),
                    learn::successful_slides(&conds[k].runs_detail),
                )
            })
            .collect(),
    };
    for (chart, name) in [(pen, "penetration"), (sl, "sliding")] {
        let files = chart.save(&c.dir.join(name)).map_err(anyhow::Error::msg)?;
        println!("plot: {}", files[0].display());
    }
    if let Some(p) = json {
        std::fs::copy(&path, p).with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

pub fn run(cmd: LearnCmd) -> Result<()> {
    let t0 = std::time::Instant::now();
    match cmd {
        LearnCmd::Collect { common } => collect(&common),
        LearnCmd::Train { common, train: t } => train(&common, &t).map(|_| ()),
        LearnCmd::Evaluate { common, eval } => evaluate(&common, &eval, None).map(|_| ()),
        LearnCmd::Report {
            common,
            json,
            replay,
        } => report(&common, json.as_deref(), replay),
        LearnCmd::All {
            common,
            train: t,
            eval,
        } => {
            collect(&common)?;
            let trained = train(&common, &t)?;
            evaluate(&common, &eval, Some(trained))?;
            report(&common, eval.json.as_deref(), eval.replay)?;
            println!("the whole chain in {:.1} s", t0.elapsed().as_secs_f64());
            Ok(())
        }
    }
}
