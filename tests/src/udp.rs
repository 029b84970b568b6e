//! [`UdpProxy`]: user-space network emulation for UDP (this kernel has no `netem`), the
//! datagram counterpart of [`crate::DelayProxy`]: every datagram is held for its profile's
//! delay and released when due (so jitter reorders them, as on a real path), lost with the
//! profile's loss probability (a gap, not a stall: nothing resends it), duplicated with
//! `dup`, and dropped while a partition lasts. One upstream socket per client address, so
//! the server tells its peers apart. Bounded: its threads stop when it is dropped.

use crate::Profile;
use dexlink_common::rng::Rng;
use std::collections::{BinaryHeap, HashMap};
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// A datagram on its way: when it is due, where it goes, by which socket.
struct Due {
    at: Instant,
    seq: u64,
    bytes: Vec<u8>,
    to: SocketAddr,
    via: Arc<UdpSocket>,
}

impl PartialEq for Due {
    fn eq(&self, o: &Self) -> bool {
        (self.at, self.seq) == (o.at, o.seq)
    }
}
impl Eq for Due {}
impl PartialOrd for Due {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Due {
    // the earliest first out of the max-heap
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        (o.at, o.seq).cmp(&(self.at, self.seq))
    }
}

/// What the proxy did, both directions.
#[derive(Debug, Default)]
pub struct UdpCounts {
    pub forwarded: AtomicU64,
    pub lost: AtomicU64,
    pub duplicated: AtomicU64,
    /// Datagrams overtaken by a later one (released before it).
    pub reordered: AtomicU64,
}

/// A UDP proxy on 127.0.0.1 in front of 127.0.0.1:`upstream`, impairing both directions.
#[derive(Debug)]
pub struct UdpProxy {
    port: u16,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
    pub counts: Arc<UdpCounts>,
    silent_until: Arc<Mutex<Option<Instant>>>,
}

impl UdpProxy {
    /// Listen on a free loopback port; `dup`: the probability that a datagram is sent twice.
    pub fn with_profile(
        upstream: u16,
        profile: Profile,
        dup: f64,
        seed: u64,
    ) -> std::io::Result<UdpProxy> {
        let front = Arc::new(UdpSocket::bind("127.0.0.1:0")?);
        front.set_read_timeout(Some(Duration::from_millis(50)))?;
        let port = front.local_addr()?.port();
        let stop = Arc::new(AtomicBool::new(false));
        let counts = Arc::new(UdpCounts::default());
        let silent_until: Arc<Mutex<Option<Instant>>> = Arc::default();
        let (tx, rx) = mpsc::channel::<Due>();
        let mut threads = Vec::new();
        // the releaser: one heap for both directions, each datagram sent when due
        {
            let (stop, counts) = (stop.clone(), counts.clone());
            threads.push(std::thread::spawn(move || {
                let mut heap = BinaryHeap::new();
                let mut last_seq = [0u64; 2];
                while !stop.load(Ordering::Acquire) {
                    let wait = heap
                        .peek()
                        .map_or(Duration::from_millis(20), |d: &Due| {
                            d.at.saturating_duration_since(Instant::now())
                        })
                        .min(Duration::from_millis(20));
                    match rx.recv_timeout(wait) {
                        Ok(d) => heap.push(d),
                        Err(mpsc::RecvTimeoutError::Timeout) => {}
                        Err(mpsc::RecvTimeoutError::Disconnected) => break,
                    }
                    while heap.peek().is_some_and(|d| d.at <= Instant::now()) {
                        let d = heap.pop().expect("peeked");
                        // sequence numbers are per direction: even upstream, odd back
                        let dir = (d.seq & 1) as usize;
                        if d.seq < last_seq[dir] {
                            counts.reordered.fetch_add(1, Ordering::Relaxed);
                        }
                        last_seq[dir] = last_seq[dir].max(d.seq);
                        if d.via.send_to(&d.bytes, d.to).is_ok() {
                            counts.forwarded.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                }
            }));
        }
        // the front: client datagrams upstream, each client with its own upstream socket
        // whose replies go back through the front
        {
            let (stop, counts, q) = (stop.clone(), counts.clone(), silent_until.clone());
            threads.push(std::thread::spawn(move || {
                let mut rng = Rng::new(seed);
                let mut seq = 0u64;
                let mut clients: HashMap<SocketAddr, Arc<UdpSocket>> = HashMap::new();
                let mut back: Vec<JoinHandle<()>> = Vec::new();
                let mut buf = vec![0u8; 65_536];
                let up: SocketAddr = ([127, 0, 0, 1], upstream).into();
                while !stop.load(Ordering::Acquire) {
                    let Ok((n, from)) = front.recv_from(&mut buf) else {
                        continue;
                    };
                    let sock = match clients.get(&from) {
                        Some(s) => s.clone(),
                        None => {
                            let Ok(s) = UdpSocket::bind("127.0.0.1:0") else {
                                continue;
                            };
                            let _ = s.set_read_timeout(Some(Duration::from_millis(50)));
                            let s = Arc::new(s);
                            clients.insert(from, s.clone());
                            back.push(replies(
                                s.clone(),
                                front.clone(),
                                from,
                                (profile, dup, seed ^ from.port() as u64),
                                (stop.clone(), counts.clone(), q.clone(), tx.clone()),
                            ));
                            s
                        }
                    };
                    seq += 2;
                    impair(
                        &buf[..n],
                        (up, sock),
                        (&profile, dup, &mut rng),
                        seq,
                        (&counts, &q, &tx),
                    );
                }
                for b in back {
                    let _ = b.join();
                }
            }));
        }
        Ok(UdpProxy {
            port,
            stop,
            threads,
            counts,
            silent_until,
        })
    }

    /// The port to send to instead of the upstream one.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// Drop everything both ways for `d` from now (a partition: UDP keeps nothing).
    pub fn partition(&self, d: Duration) {
        *self.silent_until.lock().unwrap() = Some(Instant::now() + d);
    }
}

impl Drop for UdpProxy {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

type Shared = (
    Arc<AtomicBool>,
    Arc<UdpCounts>,
    Arc<Mutex<Option<Instant>>>,
    mpsc::Sender<Due>,
);

/// The server's replies to one client: read from its upstream socket, impaired, sent back
/// through the front socket.
fn replies(
    up: Arc<UdpSocket>,
    front: Arc<UdpSocket>,
    client: SocketAddr,
    (profile, dup, seed): (Profile, f64, u64),
    (stop, counts, silent, tx): Shared,
) -> JoinHandle<()> {
    std::thread::spawn(move || {
        let mut rng = Rng::new(seed);
        let mut buf = vec![0u8; 65_536];
        let mut seq = 1u64;
        while !stop.load(Ordering::Acquire) {
            let Ok(n) = up.recv(&mut buf) else {
                continue;
            };
            seq += 2;
            impair(
                &buf[..n],
                (client, front.clone()),
                (&profile, dup, &mut rng),
                seq,
                (&counts, &silent, &tx),
            );
        }
    })
}

/// Lose, delay and duplicate one datagram on its way to `to` by `via`.
fn impair(
    bytes: &[u8],
    (to, via): (SocketAddr, Arc<UdpSocket>),
    (profile, dup, rng): (&Profile, f64, &mut Rng),
    seq: u64,
    (counts, silent, tx): (&UdpCounts, &Mutex<Option<Instant>>, &mpsc::Sender<Due>),
) {
    let now = Instant::now();
    let cut = silent.lock().unwrap().is_some_and(|u| now < u);
    // the profile's loss, as a missing datagram (its delay sample without the stall)
    let (delay_ms, lost) = profile.sample(rng);
    if cut || lost {
        counts.lost.fetch_add(1, Ordering::Relaxed);
        return;
    }
    let delay_ms = delay_ms.max(0.0);
    let copies = if rng.uniform() < dup { 2 } else { 1 };
    if copies == 2 {
        counts.duplicated.fetch_add(1, Ordering::Relaxed);
    }
    for _ in 0..copies {
        let _ = tx.send(Due {
            at: now + Duration::from_secs_f64(delay_ms * 1e-3),
            seq,
            bytes: bytes.to_vec(),
            to,
            via: via.clone(),
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_udp_proxy_loses_reorders_and_duplicates() {
        // an echo server behind a lossy, jittered proxy
        let echo = UdpSocket::bind("127.0.0.1:0").unwrap();
        echo.set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        let up = echo.local_addr().unwrap().port();
        let stop = Arc::new(AtomicBool::new(false));
        let s2 = stop.clone();
        let server = std::thread::spawn(move || {
            let mut buf = [0u8; 64];
            while !s2.load(Ordering::Acquire) {
                if let Ok((n, from)) = echo.recv_from(&mut buf) {
                    let _ = echo.send_to(&buf[..n], from);
                }
            }
        });
        let p = Profile {
            loss: 0.1,
            ..Profile::named("cross-continent").unwrap()
        };
        let proxy = UdpProxy::with_profile(up, p, 0.05, 3).unwrap();
        let client = UdpSocket::bind("127.0.0.1:0").unwrap();
        client
            .set_read_timeout(Some(Duration::from_millis(400)))
            .unwrap();
        let n = 400u32;
        for k in 0..n {
            client
                .send_to(&k.to_le_bytes(), ("127.0.0.1", proxy.port()))
                .unwrap();
            std::thread::sleep(Duration::from_millis(1));
        }
        let mut got = Vec::new();
        let mut buf = [0u8; 4];
        while let Ok(4) = client.recv(&mut buf) {
            got.push(u32::from_le_bytes(buf));
        }
        stop.store(true, Ordering::Release);
        server.join().unwrap();
        // each way 10 % lost: about 81 % come back, some twice, some out of order
        let unique: std::collections::BTreeSet<_> = got.iter().collect();
        let share = unique.len() as f64 / n as f64;
        assert!((0.7..0.9).contains(&share), "{share}");
        assert!(got.len() > unique.len(), "no duplicate");
        assert!(got.windows(2).any(|w| w[1] < w[0]), "no reordering");
        assert!(proxy.counts.lost.load(Ordering::Relaxed) > 0);
    }
}
