//! The clock exchange with real Zenoh sessions over loopback: a forger answering under the
//! operator's key beside the operator herself (issue 31's +5 h replies) makes every exchange
//! unusable, whichever reply comes first or last; the operator alone is believed.

use dexlink_common::{OperatorId, RobotId};
use dexlink_link::{HostClock, SessionConfig};
use std::time::Duration;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
fn a_forger_beside_the_operator_leaves_no_exchange_to_believe() {
    let robot = RobotId::new("hand-01").unwrap();
    let alice = OperatorId::new("alice").unwrap();
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let r = SessionConfig::endpoints(vec![ep.clone()], vec![])
        .open()
        .unwrap();
    let a = SessionConfig::endpoints(vec![], vec![ep.clone()])
        .open()
        .unwrap();
    let _hers = dexlink_link::clock::serve(&a, &robot, &alice, HostClock::real()).unwrap();
    let timeout = Duration::from_millis(500);
    // alone, she is answered and her offset is this host's own (0 within the round trip)
    let mut alone = None;
    for _ in 0..20 {
        alone = dexlink_link::clock::exchange(&r, &robot, &alice, timeout);
        if alone.is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let x = alone.expect("alice's station answers");
    assert!(x.offset_ns().abs() <= x.delay_ns().max(1e6), "{x:?}");
    // mallory serves the same key 5 h ahead, from a session of her own
    let m = SessionConfig::endpoints(vec![], vec![ep]).open().unwrap();
    let five_hours = 5 * 3600 * 1_000_000_000i64;
    let _forged =
        dexlink_link::clock::serve(&m, &robot, &alice, HostClock::skewed(five_hours, 0.0)).unwrap();
    std::thread::sleep(Duration::from_millis(500));
    for k in 0..10 {
        let got = dexlink_link::clock::exchange(&r, &robot, &alice, timeout);
        assert!(
            got.is_none_or(|x| x.offset_ns().abs() < 1e9),
            "exchange {k}: a +5 h reply was believed: {got:?}"
        );
    }
}
