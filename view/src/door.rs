//! The live view's door: the address the user names (`--foxglove HOST:PORT`) is bound here,
//! not by Foxglove's server, which listens on a loopback port of its own. A connection to the
//! user's address is passed through to the server only while fewer than [`MAX_CLIENTS`] are
//! open and only once it has sent its first bytes (the WebSocket upgrade) within
//! [`FIRST_BYTES`]; any other is closed at once. foxglove 0.30 has no connection limit and no
//! hook to refuse a client, and each connection it accepts costs memory (a hostile peer's 300
//! sockets grew a station by 46 MB, issue 31), so the bound is kept in front of it.
//!
//! Dataflow: client ⇄ door (this module, on the live view's runtime) ⇄ Foxglove's server.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;
use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::Semaphore;

/// Connections passed through to the live view at once; the next is closed on arrival.
pub const MAX_CLIENTS: usize = 16;
/// How long a new connection may stay silent before it is closed (a Foxglove client sends
/// its upgrade request at once).
pub const FIRST_BYTES: Duration = Duration::from_secs(3);

/// What the door turned away, since it opened.
#[derive(Debug, Default)]
pub struct Refused {
    /// Closed on arrival: [`MAX_CLIENTS`] were open.
    pub full: AtomicU64,
    /// Closed after [`FIRST_BYTES`] of silence.
    pub silent: AtomicU64,
}

/// The open door: its port and what it refused. It closes with its runtime.
#[derive(Debug)]
pub struct Door {
    pub port: u16,
    pub refused: Arc<Refused>,
    task: tokio::task::JoinHandle<()>,
}

impl Door {
    /// Bind `addr` on `rt` and pass what it accepts to the server on loopback port `inner`.
    pub fn open(
        rt: &tokio::runtime::Runtime,
        addr: SocketAddr,
        inner: u16,
    ) -> std::io::Result<Door> {
        let listener = rt.block_on(TcpListener::bind(addr))?;
        let port = listener.local_addr()?.port();
        let refused = Arc::new(Refused::default());
        let inner = SocketAddr::from(([127, 0, 0, 1], inner));
        let task = rt.spawn(accept(listener, inner, refused.clone()));
        Ok(Door {
            port,
            refused,
            task,
        })
    }

    /// Stop accepting (the connections passed through end with the runtime).
    pub fn close(self) {
        self.task.abort();
    }
}

async fn accept(listener: TcpListener, inner: SocketAddr, refused: Arc<Refused>) {
    let open = Arc::new(Semaphore::new(MAX_CLIENTS));
    loop {
        let stream = match listener.accept().await {
            Ok((s, _)) => s,
            // out of descriptors or a connection reset before accept: wait, then go on
            Err(_) => {
                tokio::time::sleep(Duration::from_millis(50)).await;
                continue;
            }
        };
        let Ok(slot) = open.clone().try_acquire_owned() else {
            refused.full.fetch_add(1, Ordering::Relaxed);
            drop(stream);
            continue;
        };
        let refused = refused.clone();
        tokio::spawn(async move {
            let _slot = slot;
            if let Pass::Silent = pass(stream, inner).await {
                refused.silent.fetch_add(1, Ordering::Relaxed);
            }
        });
    }
}

enum Pass {
    Silent,
    Done,
}

/// Wait for the client's first bytes, then copy both ways until either side closes.
async fn pass(mut client: TcpStream, inner: SocketAddr) -> Pass {
    let mut first = [0u8; 2048];
    let n = match tokio::time::timeout(FIRST_BYTES, client.read(&mut first)).await {
        Ok(Ok(n)) if n > 0 => n,
        Ok(_) => return Pass::Done,
        Err(_) => return Pass::Silent,
    };
    let Ok(mut server) = TcpStream::connect(inner).await else {
        return Pass::Done;
    };
    if server.write_all(&first[..n]).await.is_ok() {
        // an error here is one side going away: the connection is over either way
        let _ = tokio::io::copy_bidirectional(&mut client, &mut server).await;
    }
    Pass::Done
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{ErrorKind, Read as _, Write as _};
    use std::net::TcpStream as Std;

    /// Whether the door closed `s` (EOF or reset) rather than leaving it open and silent.
    fn closed(s: &mut Std) -> bool {
        s.set_read_timeout(Some(Duration::from_millis(150)))
            .unwrap();
        let mut b = [0u8; 1];
        match s.read(&mut b) {
            Ok(0) => true,
            Ok(_) => false,
            Err(e) => !matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut),
        }
    }

    fn upgrade(port: u16) -> String {
        let mut s = Std::connect(("127.0.0.1", port)).unwrap();
        s.write_all(
            b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
              Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\
              Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n",
        )
        .unwrap();
        s.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        let mut b = [0u8; 256];
        let n = s.read(&mut b).unwrap_or(0);
        String::from_utf8_lossy(&b[..n]).into_owned()
    }

    /// The campaign's 300 sockets: 16 are let in, the rest closed on arrival; the silent 16
    /// are closed after FIRST_BYTES, and then a Foxglove client's upgrade reaches the server.
    #[test]
    fn three_hundred_sockets_get_sixteen_slots_and_silence_loses_them() {
        let ctx = foxglove::Context::new();
        let live = crate::Live::serve(&ctx, "127.0.0.1:0".parse().unwrap(), "door test").unwrap();
        let port = live.port();
        let mut socks: Vec<Std> = (0..300)
            .map(|_| Std::connect(("127.0.0.1", port)).unwrap())
            .collect();
        std::thread::sleep(Duration::from_millis(300));
        let open = socks.iter_mut().map(closed).filter(|c| !c).count();
        assert_eq!(open, MAX_CLIENTS, "slots held by the silent sockets");
        assert_eq!(
            live.refused().full.load(Ordering::Relaxed),
            300 - MAX_CLIENTS as u64
        );
        assert!(
            !upgrade(port).starts_with("HTTP/1.1 101"),
            "a client finds the door full while the silent hold every slot"
        );
        std::thread::sleep(FIRST_BYTES + Duration::from_millis(500));
        assert!(socks.iter_mut().all(closed), "silence loses the slot");
        assert_eq!(
            live.refused().silent.load(Ordering::Relaxed),
            MAX_CLIENTS as u64
        );
        let reply = upgrade(port);
        assert!(
            reply.starts_with("HTTP/1.1 101"),
            "the upgrade passed through to Foxglove's server: {reply:?}"
        );
        live.stop();
    }
}
