//! Who may talk to the bridge: the `Host` and `Origin` allowlists (DNS rebinding, cross-site
//! WebSocket hijacking), the class code for viewers on a network bind, and the throttling of
//! token guesses. Pure logic, no I/O: the server asks, this module answers.
//!
//! - **Host.** A request whose `Host` is not the bridge's own gets `421 Misdirected Request`
//!   (RFC 9110 §15.5.20: "this server does not answer for that name"), on every path, the
//!   WebSocket upgrade included. Allowed: an IP literal (a DNS-rebinding page can only send a
//!   name it controls, never the victim's IP), `localhost`, and the names of `--allow-host`;
//!   each with the bridge's port (or none, on port 80/443).
//! - **Origin.** A WebSocket upgrade that carries an `Origin` gets `403 Forbidden` (RFC 6455
//!   §10.2) unless the origin is the bridge's own — `scheme://` and the request's own allowed
//!   `Host`, i.e. the page the bridge served — or on `--allow-origin`. Clients that send no
//!   `Origin` (the command line, scripts, the tests) are allowed: browsers always send one.
//! - **Class code.** With a non-loopback bind and a `--viewer-token`, watching (`/ws`, `/runs`,
//!   `/audit`) needs `?code=` (or the operator token); loopback binds need nothing.
//! - **Token guesses.** After [`Throttle::MAX_FAILURES`] wrong tokens from one peer address
//!   within the lockout, token attempts from it are refused for the lockout (the right token
//!   included); watching and the e-stop are never locked.

use std::collections::{HashMap, HashSet};
use std::net::{IpAddr, SocketAddr};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Which requests the bridge answers, by `Host` and `Origin`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AccessPolicy {
    /// `http` or `https`: the scheme the bridge serves.
    pub scheme: &'static str,
    /// The port it listens on.
    pub port: u16,
    /// Host names (lower case, no port) it answers to besides IP literals and `localhost`.
    pub hosts: Vec<String>,
    /// Origins (`scheme://host[:port]`, lower case) allowed besides the bridge's own.
    pub origins: Vec<String>,
}

impl AccessPolicy {
    /// The default policy of a bridge serving `scheme` on `port`, with the extra names and
    /// origins of `--allow-host` and `--allow-origin` (normalised to lower case, a trailing `/`
    /// dropped).
    #[must_use]
    pub fn new(scheme: &'static str, port: u16, hosts: &[String], origins: &[String]) -> Self {
        Self {
            scheme,
            port,
            hosts: hosts
                .iter()
                .map(|h| h.trim().trim_end_matches('.').to_ascii_lowercase())
                .collect(),
            origins: origins
                .iter()
                .map(|o| o.trim().trim_end_matches('/').to_ascii_lowercase())
                .collect(),
        }
    }

    /// Whether a request with this `Host` header is for the bridge (`None`: no header, as an
    /// HTTP/1.0 client or a raw script sends; allowed, since a browser always sends one).
    #[must_use]
    pub fn host_allowed(&self, host: Option<&str>) -> bool {
        let Some(host) = host else { return true };
        let Some((name, port)) = split_host(host) else {
            return false;
        };
        let default_port = match self.scheme {
            "https" => 443,
            _ => 80,
        };
        let port_ok = match port {
            Some(p) => p == self.port,
            None => self.port == default_port,
        };
        port_ok
            && (name.parse::<IpAddr>().is_ok() || name == "localhost" || self.hosts.contains(&name))
    }

    /// Whether a WebSocket upgrade with this `Origin` (and `Host`) may connect: no origin, the
    /// bridge's own (`scheme://` + the allowed `Host` the request names), or a listed one.
    #[must_use]
    pub fn origin_allowed(&self, origin: Option<&str>, host: Option<&str>) -> bool {
        let Some(origin) = origin else { return true };
        let origin = origin.trim().trim_end_matches('/').to_ascii_lowercase();
        if self.origins.contains(&origin) {
            return true;
        }
        let Some(host) = host else { return false };
        let own = format!("{}://{}", self.scheme, host.trim().to_ascii_lowercase());
        origin == own && self.host_allowed(Some(host))
    }
}

/// `host[:port]` → (lower-case name or IP without brackets, port). `None` if malformed.
fn split_host(host: &str) -> Option<(String, Option<u16>)> {
    let host = host.trim().to_ascii_lowercase();
    if host.is_empty() {
        return None;
    }
    if let Some(rest) = host.strip_prefix('[') {
        // [v6]:port
        let (ip, after) = rest.split_once(']')?;
        let port = match after.strip_prefix(':') {
            Some(p) => Some(p.parse().ok()?),
            None if after.is_empty() => None,
            None => return None,
        };
        return Some((ip.to_owned(), port));
    }
    match host.rsplit_once(':') {
        Some((name, port)) if !name.contains(':') => Some((
            name.trim_end_matches('.').to_owned(),
            Some(port.parse().ok()?),
        )),
        Some(_) => None, // an unbracketed IPv6 address is not a valid Host
        None => Some((host.trim_end_matches('.').to_owned(), None)),
    }
}

/// Refusals of token attempts after too many wrong ones from one peer address.
#[derive(Debug)]
pub struct Throttle {
    lockout: Duration,
    peers: Mutex<HashMap<IpAddr, PeerFailures>>,
}

#[derive(Clone, Copy, Debug)]
struct PeerFailures {
    /// Wrong tokens since the last success or lockout.
    count: u32,
    /// The last wrong token.
    last: Instant,
    /// Token attempts refused until then.
    locked_until: Option<Instant>,
}

/// A token attempt refused by the throttle.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LockedOut {
    /// How long the refusal lasts from now.
    pub remaining: Duration,
}

impl Throttle {
    /// Wrong tokens from one address before its token attempts are refused.
    pub const MAX_FAILURES: u32 = 5;
    /// Peers remembered at most (the oldest entries are forgotten beyond it).
    const MAX_PEERS: usize = 4096;

    /// A throttle that locks a peer's token attempts out for `lockout`.
    #[must_use]
    pub fn new(lockout: Duration) -> Self {
        Self {
            lockout,
            peers: Mutex::new(HashMap::new()),
        }
    }

    fn peers(&self) -> std::sync::MutexGuard<'_, HashMap<IpAddr, PeerFailures>> {
        self.peers
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Whether `peer` may present a token now.
    ///
    /// # Errors
    /// [`LockedOut`] while its lockout lasts.
    pub fn check(&self, peer: IpAddr, now: Instant) -> Result<(), LockedOut> {
        let mut peers = self.peers();
        if let Some(entry) = peers.get_mut(&peer)
            && let Some(until) = entry.locked_until
        {
            if now < until {
                return Err(LockedOut {
                    remaining: until - now,
                });
            }
            entry.locked_until = None;
            entry.count = 0;
        }
        Ok(())
    }

    /// Records a wrong token from `peer`; returns the lockout it starts, if it starts one.
    pub fn failed(&self, peer: IpAddr, now: Instant) -> Option<LockedOut> {
        let mut peers = self.peers();
        if peers.len() >= Self::MAX_PEERS && !peers.contains_key(&peer) {
            // Forget the longest-quiet peer that is not locked out.
            if let Some(oldest) = peers
                .iter()
                .filter(|(_, f)| f.locked_until.is_none_or(|u| u <= now))
                .min_by_key(|(_, f)| f.last)
                .map(|(ip, _)| *ip)
            {
                peers.remove(&oldest);
            }
        }
        let entry = peers.entry(peer).or_insert(PeerFailures {
            count: 0,
            last: now,
            locked_until: None,
        });
        // Failures older than a lockout are forgiven.
        if now.duration_since(entry.last) > self.lockout {
            entry.count = 0;
        }
        entry.count += 1;
        entry.last = now;
        if entry.count >= Self::MAX_FAILURES {
            entry.locked_until = Some(now + self.lockout);
            entry.count = 0;
            return Some(LockedOut {
                remaining: self.lockout,
            });
        }
        None
    }

    /// Records a right token from `peer`: its failures are forgotten.
    pub fn succeeded(&self, peer: IpAddr) {
        self.peers().remove(&peer);
    }
}

/// Logs each kind of refusal once per peer address (so that a flood does not flood the log).
#[derive(Debug, Default)]
pub struct LogOnce {
    seen: Mutex<HashSet<(IpAddr, &'static str)>>,
}

impl LogOnce {
    /// At most this many (peer, kind) pairs are remembered; beyond, refusals are not logged.
    const MAX: usize = 4096;

    /// Whether this is the first `kind` refusal of `peer` (and so should be logged).
    pub fn first(&self, peer: SocketAddr, kind: &'static str) -> bool {
        let mut seen = self
            .seen
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        seen.len() < Self::MAX && seen.insert((peer.ip(), kind))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn policy() -> AccessPolicy {
        AccessPolicy::new(
            "http",
            8080,
            &["Lab-PC.local".into()],
            &["https://cdcr.example/".into()],
        )
    }

    #[test]
    fn hosts_are_ip_literals_localhost_or_listed_with_our_port() {
        let p = policy();
        for ok in [
            "127.0.0.1:8080",
            "localhost:8080",
            "LOCALHOST:8080",
            "[::1]:8080",
            "192.168.1.20:8080",
            "lab-pc.local:8080",
        ] {
            assert!(p.host_allowed(Some(ok)), "{ok}");
        }
        for bad in [
            "evil.example:8080",
            "evil.example",
            "127.0.0.1:9090",
            "localhost",
            "",
            "::1:8080",
            "[::1]x",
            "localhost:99999",
        ] {
            assert!(!p.host_allowed(Some(bad)), "{bad}");
        }
        assert!(p.host_allowed(None));
        let https = AccessPolicy::new("https", 443, &[], &[]);
        assert!(https.host_allowed(Some("localhost")));
        assert!(https.host_allowed(Some("10.0.0.2:443")));
    }

    #[test]
    fn origins_are_our_own_page_or_listed() {
        let p = policy();
        let host = Some("127.0.0.1:8080");
        assert!(p.origin_allowed(None, host));
        assert!(p.origin_allowed(Some("http://127.0.0.1:8080"), host));
        assert!(p.origin_allowed(Some("https://cdcr.example"), host));
        for bad in [
            "http://evil.example",
            "null",
            "file://",
            "http://127.0.0.1:9090",
            "https://127.0.0.1:8080",
            "http://localhost:8080", // not the Host this request names
        ] {
            assert!(!p.origin_allowed(Some(bad), host), "{bad}");
        }
        // A rebinding page: its origin matches its Host, but the Host is not ours.
        assert!(!p.origin_allowed(Some("http://evil.example:8080"), Some("evil.example:8080")));
        assert!(!p.origin_allowed(Some("http://127.0.0.1:8080"), None));
    }

    #[test]
    fn the_throttle_locks_token_attempts_out_then_forgives() {
        let t = Throttle::new(Duration::from_secs(60));
        let peer: IpAddr = [10, 0, 0, 7].into();
        let other: IpAddr = [10, 0, 0, 8].into();
        let t0 = Instant::now();
        for i in 1..Throttle::MAX_FAILURES {
            assert!(t.check(peer, t0).is_ok());
            assert_eq!(t.failed(peer, t0), None, "failure {i}");
        }
        assert!(t.failed(peer, t0).is_some(), "the fifth starts the lockout");
        let locked = t.check(peer, t0 + Duration::from_secs(30)).unwrap_err();
        assert_eq!(locked.remaining, Duration::from_secs(30));
        assert!(t.check(other, t0).is_ok(), "per peer");
        assert!(t.check(peer, t0 + Duration::from_secs(61)).is_ok());
        // A success forgets the failures.
        t.failed(other, t0);
        t.succeeded(other);
        for _ in 1..Throttle::MAX_FAILURES {
            assert_eq!(t.failed(other, t0), None);
        }
    }
}
