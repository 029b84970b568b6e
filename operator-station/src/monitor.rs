//! `operator-station monitor`: read-only view of every robot's live state, on any site.
//! Subscribes `dexlink/*/state/**` and redraws a table in place.
//!
//! Whatever arrives is untrusted: robot ids come only from keys that are valid ids, the
//! table holds at most [`MAX_ROBOTS`] (a robot silent for [`STALE`] gives its row to a new
//! one; others are counted, not shown), and log text is shown with control characters
//! replaced, so no sample can grow the monitor without bound or drive the terminal. Only a
//! sample that decodes, and names the robot of its key, makes a row or keeps it alive: an
//! undecodable one is counted against a row that exists, never seen as the robot. Robots
//! named with `--robot` ([`Table::watching`]) always have their row, outside the bound, so
//! no number of fake robots can hide them (first come is all an open network allows the
//! rest).
//!
//! With `--foxglove HOST:PORT` ([`LiveView`]) it also serves what it sees over Foxglove's
//! WebSocket protocol, per robot: `/dexlink/<robot>/scene` (the hand, as
//! [`dexlink_view::fingertips`] draws it from the published contact state; the object's pose
//! is not published, so no object), `/dexlink/<robot>/tf` (palm → fingertips),
//! `/dexlink/<robot>/status` and `/dexlink/<robot>/log`. Its time base is this monitor's
//! wall clock at arrival (a log record keeps the robot's time in its stamp). Channels exist
//! only for robots the table holds, so they are bounded the same way.

use anyhow::{Context as _, Result};
use dexlink_common::wire::{ContactState, LogRecord, Message, StationStatus};
use dexlink_common::{decode, keyexpr};
use std::collections::BTreeMap;
use std::io::Write;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// What the monitor knows of one robot.
#[derive(Clone, Debug, Default)]
pub struct RobotView {
    pub contact: Option<ContactState>,
    pub status: Option<StationStatus>,
    pub last_seen: Option<Instant>,
    pub undecodable: u64,
    /// The robot's latest events (its log records), newest last, at most [`EVENTS_SHOWN`].
    pub events: std::collections::VecDeque<LogRecord>,
}

/// Events kept and shown per robot.
pub const EVENTS_SHOWN: usize = 3;

impl RobotView {
    /// Take in one decoded sample of the robot's state keys (`None`: undecodable, which
    /// does not count as the robot seen).
    pub fn apply(&mut self, msg: Option<Message>, now: Instant) {
        if msg.is_some() {
            self.last_seen = Some(now);
        }
        match msg {
            Some(Message::Contact(c)) => self.contact = Some(c),
            Some(Message::Status(st)) => self.status = Some(st),
            Some(Message::Log(r)) => {
                if self.events.len() == EVENTS_SHOWN {
                    self.events.pop_front();
                }
                self.events.push_back(r);
            }
            Some(_) => {}
            None => self.undecodable += 1,
        }
    }
}

/// Robots the table holds, at most.
pub const MAX_ROBOTS: usize = 64;
/// A robot silent this long may give its row to a new one.
pub const STALE: Duration = Duration::from_secs(30);

/// Latest state of the robots seen, by robot id, bounded.
#[derive(Debug, Default)]
pub struct Table {
    pub robots: BTreeMap<String, RobotView>,
    /// Robots always shown (`--robot`), outside the [`MAX_ROBOTS`] bound.
    pub watching: std::collections::BTreeSet<String>,
    /// Samples of robots that found the table full.
    pub not_shown: u64,
}

impl std::ops::Deref for Table {
    type Target = BTreeMap<String, RobotView>;
    fn deref(&self) -> &Self::Target {
        &self.robots
    }
}

impl Table {
    /// The row of `robot` at `now`: made if there is room (evicting the stalest row
    /// silent for [`STALE`] when full; a watched robot's row is always made and never
    /// evicted); `None` when full.
    pub fn row(&mut self, robot: &str, now: Instant) -> Option<&mut RobotView> {
        let others = self
            .robots
            .keys()
            .filter(|k| !self.watching.contains(*k))
            .count();
        if !self.robots.contains_key(robot)
            && !self.watching.contains(robot)
            && others >= MAX_ROBOTS
        {
            let stalest = self
                .robots
                .iter()
                .filter(|(k, _)| !self.watching.contains(*k))
                .filter(|(_, v)| v.last_seen.is_none_or(|t| now.duration_since(t) >= STALE))
                .min_by_key(|(_, v)| v.last_seen)
                .map(|(k, _)| k.clone());
            match stalest {
                Some(k) => {
                    self.robots.remove(&k);
                }
                None => {
                    self.not_shown += 1;
                    return None;
                }
            }
        }
        Some(
            self.robots
                .entry(robot.to_string())
                .or_insert_with(|| RobotView {
                    last_seen: Some(now),
                    ..RobotView::default()
                }),
        )
    }
}

/// The shared table.
pub type Views = Arc<Mutex<Table>>;

/// `text` with every control character (terminal escapes, newlines) replaced by `?`.
pub fn printable(text: &str) -> String {
    text.chars()
        .map(|c| if c.is_control() { '?' } else { c })
        .collect()
}

/// One robot's channels in the live view.
struct RobotChannels {
    scene: foxglove::Channel<foxglove::messages::SceneUpdate>,
    tf: foxglove::Channel<foxglove::messages::FrameTransforms>,
    status: Arc<foxglove::RawChannel>,
    log: foxglove::Channel<foxglove::messages::Log>,
}

impl RobotChannels {
    fn close(&self) {
        self.scene.close();
        self.tf.close();
        self.status.close();
        self.log.close();
    }
}

/// The monitor's live view (see the module doc).
pub struct LiveView {
    ctx: Arc<foxglove::Context>,
    live: Mutex<Option<dexlink_view::Live>>,
    robots: Mutex<BTreeMap<String, RobotChannels>>,
    /// Fingertip radii by finger, mm: the default hand's (the robot's hand is not published).
    tip_radius_mm: Vec<f64>,
}

impl std::fmt::Debug for LiveView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveView").finish_non_exhaustive()
    }
}

impl LiveView {
    /// Serve on `addr` (port 0: the OS chooses).
    pub fn serve(addr: std::net::SocketAddr) -> Result<Arc<LiveView>> {
        let ctx = foxglove::Context::new();
        let live = dexlink_view::Live::serve(&ctx, addr, "dexlink monitor")?;
        let hand = dexlink_common::HandModel::default_hand();
        Ok(Arc::new(LiveView {
            ctx,
            live: Mutex::new(Some(live)),
            robots: Mutex::default(),
            tip_radius_mm: hand.fingers().iter().map(|f| f.tip_radius).collect(),
        }))
    }

    /// The port it listens on.
    pub fn port(&self) -> Option<u16> {
        let l = self.live.lock().unwrap_or_else(|p| p.into_inner());
        l.as_ref().map(dexlink_view::Live::port)
    }

    /// Stop serving.
    pub fn stop(&self) {
        if let Some(l) = self.live.lock().unwrap_or_else(|p| p.into_inner()).take() {
            l.stop();
        }
    }

    /// Show one decoded sample of `robot`, a robot `table` holds.
    fn show(&self, robot: &str, msg: &Message, table: &Table) -> Result<()> {
        let mut robots = self.robots.lock().unwrap_or_else(|p| p.into_inner());
        if !robots.contains_key(robot) {
            // the channels follow the table: robots it gave up close theirs
            robots.retain(|k, c| {
                let keep = table.contains_key(k);
                if !keep {
                    c.close();
                }
                keep
            });
            let t = |what: &str| format!("/dexlink/{robot}/{what}");
            let ch = RobotChannels {
                scene: self.ctx.channel_builder(t("scene")).build(),
                tf: self.ctx.channel_builder(t("tf")).build(),
                status: dexlink_view::json_channel(
                    &self.ctx,
                    &t("status"),
                    "dexlink.StationStatus",
                    dexlink_view::STATUS_SCHEMA,
                )?,
                log: self.ctx.channel_builder(t("log")).build(),
            };
            robots.insert(robot.to_string(), ch);
        }
        let ch = &robots[robot];
        let now = dexlink_link::wall_ns();
        let at = dexlink_view::at(now);
        match msg {
            Message::Contact(c) => {
                let tips: Vec<dexlink_view::Tip> = c
                    .fingers
                    .iter()
                    .map(|f| dexlink_view::Tip {
                        name: f.finger.name(),
                        radius_mm: self
                            .tip_radius_mm
                            .get(f.finger.index())
                            .copied()
                            .unwrap_or(10.0),
                        x_r: f.x_r,
                        x_o: f.x_o,
                        x_g: f.x_g,
                        f_act: f.f_act,
                        grasping: f.grasping,
                        in_contact: f.in_contact,
                    })
                    .collect();
                let scene = foxglove::messages::SceneUpdate {
                    deletions: vec![],
                    entities: vec![dexlink_view::fingertips(&tips, now)],
                };
                ch.scene.log_with_meta(&scene, at);
                let tf = foxglove::messages::FrameTransforms {
                    transforms: dexlink_view::tip_transforms(&tips, now),
                };
                ch.tf.log_with_meta(&tf, at);
            }
            Message::Status(st) => {
                let v = dexlink_view::status_json(st)?;
                ch.status.log_with_meta(&serde_json::to_vec(&v)?, at);
            }
            Message::Log(r) => ch.log.log_with_meta(&dexlink_view::log(r), at),
            _ => {}
        }
        Ok(())
    }
}

/// Whether a state sample names `robot`, the robot of its key (a log record names none).
fn names_robot(m: &Message, robot: &str) -> bool {
    match m {
        Message::Status(st) => st.robot.as_str() == robot,
        Message::Contact(c) => c.robot.as_str() == robot,
        _ => true,
    }
}

/// Subscribe and keep `views` up to date, and `live` if given; returns the subscriber (drop
/// it to stop).
pub fn watch(
    session: &zenoh::Session,
    views: Views,
    live: Option<Arc<LiveView>>,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    session
        .declare_subscriber(keyexpr::all_states())
        .callback(move |s| {
            let key = s.key_expr().as_str();
            let Some(robot) = keyexpr::robot_of_key(key) else {
                return;
            };
            let now = Instant::now();
            let mut v = views.lock().unwrap_or_else(|p| p.into_inner());
            // a sample that names another robot than its key is no sample of that robot
            let msg: Option<Message> = decode(&s.payload().to_bytes())
                .ok()
                .filter(|m| names_robot(m, robot.as_str()));
            let Some(m) = msg else {
                if let Some(e) = v.robots.get_mut(robot.as_str()) {
                    e.apply(None, now);
                }
                return;
            };
            let Some(e) = v.row(robot.as_str(), now) else {
                return;
            };
            let shown = live.as_ref().map(|_| m.clone());
            e.apply(Some(m), now);
            if let (Some(l), Some(m)) = (&live, shown) {
                // a sample the view cannot encode is not worth more than a line
                if let Err(err) = l.show(robot.as_str(), &m, &v) {
                    tracing::warn!(target: "dexlink::monitor", "live view: {err}");
                }
            }
        })
        .wait()
        .map_err(anyhow::Error::from_boxed)
        .with_context(|| format!("subscribing to {}", keyexpr::all_states()))
}

/// The table as text.
pub fn render(table: &Table) -> String {
    let views = &table.robots;
    let mut s = String::new();
    s.push_str("robot          state  age   frames  rejected  buffer   missed | finger contact grasp  P(x_o)  P(x_g)   |f_act|\n");
    if views.is_empty() {
        s.push_str("(no robot seen yet)\n");
    }
    for (id, v) in views {
        let age = v
            .last_seen
            .map(|t| format!("{:.1}s", t.elapsed().as_secs_f64()))
            .unwrap_or_else(|| "-".into());
        let (state, frames, rejected, buffer, missed) = match &v.status {
            Some(st) => (
                format!("{:?}", st.staleness),
                st.frames_received,
                st.frames_rejected,
                format!("{:.0}ms", st.buffer_target_ms),
                st.missed_deadlines,
            ),
            None => ("?".into(), 0, 0, "-".into(), 0),
        };
        let head = format!(
            "{id:<14} {state:<6} {age:<5} {frames:>6}  {rejected:>8}  {buffer:>6}  {missed:>6} |"
        );
        match &v.contact {
            Some(c) if !c.fingers.is_empty() => {
                for (k, f) in c.fingers.iter().enumerate() {
                    let lead = if k == 0 {
                        head.clone()
                    } else {
                        format!("{:>w$}|", "", w = head.len() - 1)
                    };
                    let fa = (f.f_act[0].powi(2) + f.f_act[1].powi(2) + f.f_act[2].powi(2)).sqrt();
                    s.push_str(&format!(
                        "{lead} {:<6} {:<7} {:<5} {:>7.1} {:>7.1} {:>8.2}\n",
                        f.finger.to_string(),
                        if f.in_contact { "yes" } else { "no" },
                        if f.grasping { "yes" } else { "no" },
                        f.p_xo,
                        f.p_xg,
                        fa
                    ));
                }
            }
            _ => s.push_str(&format!("{head} (no contact state yet)\n")),
        }
        for ev in &v.events {
            s.push_str(&format!(
                "{:>14} [{:?}] {}\n",
                "",
                ev.level,
                printable(&ev.text)
            ));
        }
        if v.undecodable > 0 {
            s.push_str(&format!(
                "{:>14} {} undecodable samples\n",
                "", v.undecodable
            ));
        }
    }
    if table.not_shown > 0 {
        s.push_str(&format!(
            "(table full at {MAX_ROBOTS} robots: {} samples of others not shown)\n",
            table.not_shown
        ));
    }
    s
}

/// Run the monitor: redraw every `refresh`; stop after `duration` if given.
pub fn run(
    link: &dexlink_link::SessionConfig,
    watching: &[dexlink_common::RobotId],
    refresh: Duration,
    duration: Option<Duration>,
    live: Option<std::net::SocketAddr>,
) -> Result<()> {
    let live = live.map(LiveView::serve).transpose()?;
    if let Some(p) = live.as_ref().and_then(|l| l.port()) {
        tracing::info!(target: "dexlink::monitor", "live view: Foxglove WebSocket on port {p}");
    }
    let session = link.open()?;
    let views: Views = Arc::default();
    views.lock().unwrap_or_else(|p| p.into_inner()).watching =
        watching.iter().map(|r| r.as_str().to_string()).collect();
    let _sub = watch(&session, views.clone(), live.clone())?;
    let start = Instant::now();
    let tty = std::io::IsTerminal::is_terminal(&std::io::stdout());
    loop {
        let text = render(&views.lock().unwrap_or_else(|p| p.into_inner()));
        let mut out = std::io::stdout();
        if tty {
            let _ = write!(out, "\x1b[H\x1b[2J{text}");
        } else {
            let _ = writeln!(out, "{text}");
        }
        let _ = out.flush();
        if duration.is_some_and(|d| start.elapsed() >= d) {
            if let Some(l) = &live {
                l.stop();
            }
            return Ok(());
        }
        std::thread::sleep(refresh);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dexlink_common::wire::Level;

    #[test]
    fn the_table_is_bounded_and_log_text_cannot_drive_the_terminal() {
        let mut t = Table::default();
        let t0 = Instant::now();
        for k in 0..200_000u32 {
            let _ = t.row(&format!("fake-{k}"), t0);
        }
        assert_eq!(t.robots.len(), MAX_ROBOTS);
        assert_eq!(t.not_shown, 200_000 - MAX_ROBOTS as u64);
        let not_shown = t.not_shown;
        // a silent row gives way to a new robot
        let later = t0 + STALE + Duration::from_secs(1);
        for v in t.robots.values_mut() {
            v.apply(
                Some(Message::Log(LogRecord {
                    time_ns: 0,
                    level: Level::Info,
                    text: "alive".into(),
                })),
                later,
            );
        }
        assert!(t.row("hand-01", later).is_none(), "every row is fresh");
        t.robots.get_mut("fake-7").unwrap().last_seen = Some(t0);
        assert!(t.row("hand-01", later).is_some());
        assert!(t.contains_key("hand-01") && !t.contains_key("fake-7"));
        assert_eq!(t.not_shown, not_shown + 1);
        // undecodable samples are counted, and do not keep a dead robot's row alive
        let dead = later + STALE;
        t.robots.get_mut("fake-8").unwrap().apply(None, dead);
        assert_eq!(t.robots["fake-8"].last_seen, Some(later));
        assert!(
            t.row("hand-03", dead).is_some(),
            "fake-8's row went to hand-03"
        );
        // a watched robot always has its row, however many others fill the table
        t.watching.insert("hand-09".into());
        assert!(t.row("hand-09", dead).is_some());
        assert!(t.contains_key("hand-09"));
        assert!(t.row("hand-10", t0).is_none(), "the others stay bounded");
        let mut v = RobotView::default();
        v.apply(
            Some(Message::Log(LogRecord {
                time_ns: 0,
                level: Level::Warn,
                text: "\u{1b}[2Jgone\nfake line".into(),
            })),
            t0,
        );
        t.robots.insert("hand-02".into(), v);
        let text = render(&t);
        assert!(!text.contains('\u{1b}'), "{text:?}");
        assert!(text.contains("?[2Jgone?fake line"), "{text}");
        assert!(text.contains("samples of others not shown"), "{text}");
    }

    #[test]
    fn the_table_shows_each_robots_latest_events() {
        let mut views = Table::default();
        let mut v = RobotView::default();
        for k in 0..5 {
            v.apply(
                Some(Message::Log(LogRecord {
                    time_ns: k,
                    level: if k == 4 { Level::Warn } else { Level::Info },
                    text: format!("event {k}"),
                })),
                Instant::now(),
            );
        }
        v.apply(None, Instant::now());
        views.robots.insert("hand-01".to_string(), v);
        let text = render(&views);
        assert!(text.contains("[Warn] event 4"), "{text}");
        assert!(text.contains("[Info] event 2"));
        assert!(!text.contains("event 1"), "only the latest {EVENTS_SHOWN}");
        assert!(text.contains("hand-01"));
        assert!(text.contains("1 undecodable"), "{text}");
    }
}
