//! The secured configuration `secure::Setup` writes, tried with real Zenoh sessions over
//! loopback: the transport proves who an operator is, and access control keeps each one to
//! its own keys. Mallory is a valid user (an operator of her own) attacking alice's keys;
//! a monitor tries to command; strangers come without a password or with a wrong one.

use dexlink_common::{OperatorId, RobotId};
use dexlink_link::SessionConfig;
use dexlink_link::secure::{Setup, User};
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use zenoh::Wait;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn open(file: &Path, listen: Vec<String>, connect: Vec<String>) -> zenoh::Session {
    let mut c = SessionConfig::endpoints(listen, connect);
    c.file = Some(file.to_path_buf());
    c.open().unwrap()
}

#[test]
#[allow(clippy::too_many_lines)] // a test scenario read top to bottom
fn each_user_reaches_only_its_own_keys() {
    let dir = tempfile::tempdir().unwrap();
    let robot = RobotId::new("hand-01").unwrap();
    let id = |s: &str| OperatorId::new(s).unwrap();
    let (alice, mallory, watcher) = (id("alice"), id("mallory"), id("watcher"));
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let setup = Setup {
        robot: robot.clone(),
        listen: vec![ep.clone()],
        users: vec![
            User::new(alice.clone(), true).unwrap(),
            User::new(mallory.clone(), true).unwrap(),
            User::new(watcher.clone(), false).unwrap(),
        ],
    };
    setup.write(dir.path(), std::slice::from_ref(&ep)).unwrap();
    let r = open(&dir.path().join("robot.json5"), vec![], vec![]);
    // what reaches the robot: (key, payload)
    type Got = Arc<Mutex<Vec<(String, Vec<u8>)>>>;
    let got: Got = Arc::default();
    let sink = got.clone();
    let _sub = r
        .declare_subscriber(robot.cmds_fingertips())
        .callback(move |s| {
            sink.lock()
                .unwrap()
                .push((s.key_expr().to_string(), s.payload().to_bytes().to_vec()))
        })
        .wait()
        .unwrap();
    let _lease = r
        .declare_queryable(robot.leases())
        .callback(|q| {
            let _ = q.reply(q.key_expr().clone(), b"granted".to_vec()).wait();
        })
        .wait()
        .unwrap();
    let status = r.declare_publisher(robot.state_status()).wait().unwrap();

    let user = |name: &str| open(&dir.path().join(format!("{name}.json5")), vec![], vec![]);
    let a = user("alice");
    let m = user("mallory");
    let w = user("watcher");
    // strangers: no password, and alice's name with a wrong one
    let stranger = SessionConfig::endpoints(vec![], vec![ep.clone()])
        .open()
        .unwrap();
    let wrong = {
        let f = dir.path().join("wrong.json5");
        let text = std::fs::read_to_string(dir.path().join("alice.json5")).unwrap();
        let pw = &setup.users[0].password;
        std::fs::write(&f, text.replace(pw.as_str(), "0123456789abcdef")).unwrap();
        open(&f, vec![], vec![])
    };
    // the watcher may read the state, by the monitor's own key expression
    let seen: Arc<Mutex<u32>> = Arc::default();
    let s2 = seen.clone();
    let _watch = w
        .declare_subscriber(dexlink_common::keyexpr::all_states())
        .callback(move |_| *s2.lock().unwrap() += 1)
        .wait()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    for k in 0..20u8 {
        a.put(robot.cmd_fingertips(&alice), vec![b'a', k])
            .wait()
            .unwrap();
        m.put(robot.cmd_fingertips(&alice), vec![b'm', k])
            .wait()
            .unwrap();
        m.put(robot.cmds_fingertips(), vec![b'W', k])
            .wait()
            .unwrap();
        m.put(robot.cmd_fingertips(&mallory), vec![b'M', k])
            .wait()
            .unwrap();
        w.put(robot.cmd_fingertips(&watcher), vec![b'w', k])
            .wait()
            .unwrap();
        stranger
            .put(robot.cmd_fingertips(&alice), vec![b's', k])
            .wait()
            .unwrap();
        wrong
            .put(robot.cmd_fingertips(&alice), vec![b'x', k])
            .wait()
            .unwrap();
        status.put(vec![k]).wait().unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(500));
    let got = got.lock().unwrap().clone();
    let from = |tag: u8| got.iter().filter(|(_, p)| p[0] == tag).count();
    assert!(
        from(b'a') >= 18,
        "alice's own frames arrive: {}",
        from(b'a')
    );
    assert!(
        from(b'M') >= 18,
        "mallory's frames under her own key arrive: {}",
        from(b'M')
    );
    assert_eq!(from(b'm'), 0, "mallory under alice's key");
    assert_eq!(
        from(b'W'),
        0,
        "mallory under a wildcard over every operator"
    );
    assert_eq!(from(b'w'), 0, "a monitor commanding");
    assert_eq!(from(b's'), 0, "a stranger without a password");
    assert_eq!(from(b'x'), 0, "alice's name with a wrong password");
    for (k, p) in &got {
        if p[0] == b'a' {
            assert_eq!(k, &robot.cmd_fingertips(&alice));
        }
    }
    assert!(*seen.lock().unwrap() >= 18, "the monitor reads the status");
    // lease queries: only under one's own key
    let ask = |s: &zenoh::Session, op: &OperatorId| -> usize {
        let replies = s
            .get(robot.lease(op))
            .timeout(Duration::from_millis(800))
            .wait()
            .unwrap();
        let mut n = 0;
        while let Ok(r) = replies.recv() {
            n += usize::from(r.result().is_ok());
        }
        n
    };
    assert_eq!(ask(&a, &alice), 1, "alice asks under her key");
    assert_eq!(ask(&m, &alice), 0, "mallory asks under alice's key");
    assert_eq!(ask(&stranger, &alice), 0, "a stranger asks");
}
