//! `operator-station monitor`: read-only view of every robot's live state, any number of
//! them, on any site. Subscribes `dexlink/*/state/**` and redraws a table in place.

use anyhow::{Result, anyhow};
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
    /// Take in one decoded sample of the robot's state keys (`None`: undecodable).
    pub fn apply(&mut self, msg: Option<Message>) {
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

/// Latest state of every robot seen, by robot id.
pub type Views = Arc<Mutex<BTreeMap<String, RobotView>>>;

/// Subscribe and keep `views` up to date; returns the subscriber (drop it to stop).
pub fn watch(session: &zenoh::Session, views: Views) -> Result<zenoh::pubsub::Subscriber<()>> {
    session
        .declare_subscriber(keyexpr::all_states())
        .callback(move |s| {
            let key = s.key_expr().as_str();
            let Some(robot) = keyexpr::robot_of_key(key) else {
                return;
            };
            let mut v = views.lock().unwrap_or_else(|p| p.into_inner());
            let e = v.entry(robot.to_string()).or_default();
            e.last_seen = Some(Instant::now());
            e.apply(decode(&s.payload().to_bytes()).ok());
        })
        .wait()
        .map_err(|e| anyhow!("subscribing to {}: {e}", keyexpr::all_states()))
}

/// The table as text.
pub fn render(views: &BTreeMap<String, RobotView>) -> String {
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
            s.push_str(&format!("{:>14} [{:?}] {}\n", "", ev.level, ev.text));
        }
        if v.undecodable > 0 {
            s.push_str(&format!(
                "{:>14} {} undecodable samples\n",
                "", v.undecodable
            ));
        }
    }
    s
}

/// Run the monitor: redraw every `refresh`; stop after `duration` if given.
pub fn run(
    link: &dexlink_link::SessionConfig,
    refresh: Duration,
    duration: Option<Duration>,
) -> Result<()> {
    let session = link.open()?;
    let views: Views = Arc::new(Mutex::new(BTreeMap::new()));
    let _sub = watch(&session, views.clone())?;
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
    fn the_table_shows_each_robots_latest_events() {
        let mut views = BTreeMap::new();
        let mut v = RobotView::default();
        for k in 0..5 {
            v.apply(Some(Message::Log(LogRecord {
                time_ns: k,
                level: if k == 4 { Level::Warn } else { Level::Info },
                text: format!("event {k}"),
            })));
        }
        v.apply(None);
        views.insert("hand-01".to_string(), v);
        let text = render(&views);
        assert!(text.contains("[Warn] event 4"), "{text}");
        assert!(text.contains("[Info] event 2"));
        assert!(!text.contains("event 1"), "only the latest {EVENTS_SHOWN}");
        assert!(text.contains("hand-01"));
        assert!(text.contains("1 undecodable"), "{text}");
    }
}
