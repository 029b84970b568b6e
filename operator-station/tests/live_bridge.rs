//! The live glove bridge end to end on the operator side: UDP datagrams from a bridge
//! process → validation → the declared Zenoh publisher → a subscriber that decodes them.
//! Bounded: the bridge sends 100 frames and goes quiet, the publisher stops by itself.

use dexlink_common::codec::decode;
use dexlink_common::wire::Message;
use dexlink_operator_station::publish::{PublishConfig, live_udp};
use dexlink_system_tests::free_port;
use std::net::UdpSocket;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use zenoh::Wait;

/// (publisher sequence number, index fingertip position) per decoded frame.
type Received = Vec<(u64, [f64; 3])>;

/// The robot side: a Zenoh session listening on a free loopback port with a plain
/// subscriber on `robot`'s command key; its endpoint, what it has decoded, and the session
/// and subscriber to keep alive.
fn robot_side(
    robot: &str,
) -> (
    String,
    Arc<Mutex<Received>>,
    (zenoh::Session, zenoh::pubsub::Subscriber<()>),
) {
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let session = dexlink_link::SessionConfig::endpoints(vec![ep.clone()], vec![])
        .open()
        .unwrap();
    let got: Arc<Mutex<Received>> = Arc::default();
    let sink = got.clone();
    let key = dexlink_common::RobotId::new(robot)
        .unwrap()
        .cmds_fingertips();
    let sub = session
        .declare_subscriber(&key)
        .callback(move |s| {
            if let Ok(Message::Fingertips(c)) = decode(&s.payload().to_bytes()) {
                sink.lock().unwrap().push((c.seq, c.fingers[1].position_mm));
            }
        })
        .wait()
        .unwrap();
    (ep, got, (session, sub))
}

#[test]
fn bridge_datagrams_reach_zenoh_in_order_and_bad_ones_are_counted() {
    let _machine = dexlink_system_tests::alone();
    let (ep, got, _robot) = robot_side("hand-01");
    let udp_port = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let cfg =
        PublishConfig::new("hand-01", "operator-01", vec![ep], vec![], Some(1), false).unwrap();
    let station = std::thread::spawn(move || {
        live_udp(
            &format!("127.0.0.1:{udp_port}"),
            Duration::from_millis(700),
            &cfg,
        )
    });
    std::thread::sleep(Duration::from_millis(300));
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    for k in 0..100u64 {
        let x = 30.0 + k as f64 * 0.1;
        let d = format!(
            "DXG1 {} {:.3} 3 -13 0 -55 {x:.1} 11 -55 - - -",
            1000 + k,
            5.0 + k as f64 * 0.01
        );
        tx.send_to(d.as_bytes(), ("127.0.0.1", udp_port)).unwrap();
        if k % 10 == 5 {
            tx.send_to(b"DXG1 oops", ("127.0.0.1", udp_port)).unwrap();
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let (sent, stats) = station.join().unwrap().unwrap();
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(sent.frames, 100);
    assert_eq!(stats.accepted, 100);
    assert_eq!(stats.malformed, 10);
    let got = got.lock().unwrap();
    // loopback on a loaded machine may drop a frame (the publisher drops on congestion)
    assert!(got.len() >= 90, "received {} of 100", got.len());
    for w in got.windows(2) {
        assert!(w[1].0 > w[0].0, "in order");
    }
    for (seq, p) in got.iter() {
        let want = 30.0 + *seq as f64 * 0.1;
        assert!(
            (p[0] - want).abs() < 1e-9,
            "seq {seq}: x {} vs {want}",
            p[0]
        );
    }
}

#[test]
fn the_scripted_operator_streams_its_task_over_zenoh() {
    let _machine = dexlink_system_tests::alone();
    use dexlink_common::{HandModel, Vec3};
    use dexlink_operator_station::scripted::{ScriptedOperator, ScriptedSource, Task};
    let (ep, got, _robot) = robot_side("hand-02");
    let centre = Vec3::new(10.0, 0.0, -55.0);
    let src = ScriptedSource::new(Task::Gaiting, 3, centre, HandModel::default_hand());
    let frames = (src.duration_s() / 0.01).floor() as u64 + 1;
    let cfg =
        PublishConfig::new("hand-02", "operator-01", vec![ep], vec![], Some(1), false).unwrap();
    let sent = dexlink_operator_station::publish::scripted(src, &cfg).unwrap();
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(sent.frames, frames);
    let got = got.lock().unwrap();
    assert!(
        got.len() as f64 >= 0.95 * frames as f64,
        "received {} of {frames}",
        got.len()
    );
    // each frame is the scripted operator's index fingertip at its time
    let mut op = ScriptedOperator::new(Task::Gaiting, 3, centre, HandModel::default_hand());
    let mut expected = Vec::new();
    for k in 0..frames {
        expected.push(op.sample(k as f64 * 0.01)[dexlink_common::FingerId::INDEX].x_o);
    }
    for w in got.windows(2) {
        assert!(w[1].0 > w[0].0, "in order");
    }
    // sequence numbers count frames from the start of the stream: frame k is seq0 + k
    let seq0 = got
        .iter()
        .find_map(|(seq, p)| {
            (0..frames).find_map(|k| {
                ((Vec3::from(*p) - expected[k as usize]).norm() < 1e-6).then(|| seq - k)
            })
        })
        .expect("a received frame matches the script");
    for (seq, p) in got.iter() {
        let k = (seq - seq0) as usize;
        assert!(
            (Vec3::from(*p) - expected[k]).norm() < 1e-6,
            "frame {k}: {p:?} vs {:?}",
            expected[k]
        );
    }
}
