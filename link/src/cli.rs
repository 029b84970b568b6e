//! Command-line values every dexlink binary takes, checked when they are parsed (clap's
//! `value_parser`), so a bad one fails at once with one line saying what is wrong, before
//! anything starts: a Zenoh endpoint, a duration, a socket address.

/// The Zenoh transports an endpoint may name (those this build or a router may carry).
const PROTOCOLS: &[&str] = &["tcp", "tls", "udp", "quic", "ws", "unixsock-stream"];

/// A Zenoh endpoint `PROTO/HOST:PORT` (`unixsock-stream/PATH`), optionally with
/// `?metadata` or `#config` after it: the protocol one Zenoh knows, the port a number in
/// 1-65535 (0 too, for a listener: the OS chooses), the host an IP address (IPv6 in
/// brackets) or a DNS name.
pub fn endpoint(s: &str) -> Result<String, String> {
    let hint = "expected PROTO/HOST:PORT, e.g. tcp/192.168.1.5:7447 or tls/robot.lab:7448";
    let (proto, rest) = s
        .split_once('/')
        .ok_or_else(|| format!("{s:?} is not a Zenoh endpoint ({hint})"))?;
    if !PROTOCOLS.contains(&proto) {
        return Err(format!(
            "{s:?}: unknown protocol {proto:?} (one of {})",
            PROTOCOLS.join(", ")
        ));
    }
    let addr = rest.split(['?', '#']).next().unwrap_or("");
    if proto == "unixsock-stream" {
        return if addr.is_empty() {
            Err(format!("{s:?}: no socket path"))
        } else {
            Ok(s.to_string())
        };
    }
    let (host, port) = addr
        .rsplit_once(':')
        .ok_or_else(|| format!("{s:?}: no port ({hint})"))?;
    port.parse::<u16>()
        .map_err(|_| format!("{s:?}: port {port:?} is not a number in 0-65535"))?;
    let ok_host = if let Some(v6) = host.strip_prefix('[').and_then(|h| h.strip_suffix(']')) {
        v6.parse::<std::net::Ipv6Addr>().is_ok()
    } else if host.bytes().all(|b| b.is_ascii_digit() || b == b'.') {
        host.parse::<std::net::Ipv4Addr>().is_ok()
    } else {
        !host.is_empty()
            && host.len() <= 253
            && host.split('.').all(|l| {
                !l.is_empty()
                    && l.len() <= 63
                    && l.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-')
                    && !l.starts_with('-')
                    && !l.ends_with('-')
            })
    };
    if !ok_host {
        return Err(format!(
            "{s:?}: {host:?} is not an IP address or a host name (IPv6 in brackets: tcp/[::1]:7447)"
        ));
    }
    Ok(s.to_string())
}

/// A duration in seconds: a finite number above 0.
pub fn seconds(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .parse()
        .map_err(|_| format!("{s:?} is not a number of seconds"))?;
    if !(v.is_finite() && v > 0.0) {
        return Err(format!(
            "{s:?}: a duration must be a finite number of seconds above 0"
        ));
    }
    Ok(v)
}

/// `HOST:PORT` with HOST an IP address (`[::1]:8765` for IPv6) or `localhost`.
pub fn socket_addr(s: &str) -> Result<std::net::SocketAddr, String> {
    let t = s.replacen("localhost:", "127.0.0.1:", 1);
    t.parse()
        .map_err(|_| format!("{s:?} is not HOST:PORT (e.g. 127.0.0.1:8765)"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_that_zenoh_would_take_pass_and_the_rest_say_why() {
        for ok in [
            "tcp/127.0.0.1:7447",
            "tcp/0.0.0.0:0",
            "tls/robot.lab:7448",
            "tcp/[::1]:7447",
            "tls/[::]:7449?iface=eth0",
            "udp/10.0.0.2:7447#rel=0",
            "unixsock-stream//tmp/z.sock",
        ] {
            assert_eq!(endpoint(ok).as_deref(), Ok(ok), "{ok}");
        }
        for (bad, why) in [
            ("bogus", "not a Zenoh endpoint"),
            ("tcp/256.1.1.1:7447", "not an IP address"),
            ("tcp/127.0.0.1:99999", "port \"99999\""),
            ("tcp/127.0.0.1", "no port"),
            ("smtp/mail:25", "unknown protocol"),
            ("tcp/-bad-.lab:1", "not an IP address"),
            ("tcp/[zz]:1", "not an IP address"),
        ] {
            let e = endpoint(bad).unwrap_err();
            assert!(e.contains(why), "{bad}: {e}");
            assert!(!e.contains('\n'), "one line: {e}");
        }
    }

    #[test]
    fn durations_are_finite_and_positive() {
        assert_eq!(seconds("2.5"), Ok(2.5));
        for bad in ["-5", "0", "nan", "inf", "1e999", "ten"] {
            assert!(seconds(bad).is_err(), "{bad}");
        }
        assert!(socket_addr("localhost:8765").unwrap().ip().is_loopback());
        assert!(socket_addr("0.0.0.0:1").is_ok());
        assert!(socket_addr("8765").is_err());
    }
}
