//! The bridge's accept loop: plain TCP or TLS (rustls), on hyper's HTTP/1.1 server (axum's
//! own serving stack), with the connections bounded so that nobody can crowd out the e-stop.
//!
//! - **Caps.** At most [`Limits::max_connections`] connections in all and
//!   [`Limits::max_per_peer`] from one address (not for loopback, where every local process
//!   shares the address). At a cap, the oldest connection that is neither a WebSocket nor
//!   answering a request (a slow or idle HTTP connection: a slowloris, a flood of half-open
//!   requests) is closed to make room; only if there is none is the new one refused (closed at
//!   once). So a new page, or someone wanting to press e-stop, gets in past a slowloris, and
//!   an operator's open connection is never closed to make room.
//! - **Timeouts.** A connection must finish its TLS handshake within
//!   [`Limits::handshake_timeout`] and each request's headers within
//!   [`Limits::header_timeout`], or it is closed.
//! - **Descriptors.** The default total cap stays under the process's open-file limit (the
//!   soft `RLIMIT_NOFILE` less a reserve for the run log, the rig's sockets and the page's
//!   files); if `accept` still fails for want of descriptors, the oldest evictable connection
//!   is closed and the loop goes on.

use std::collections::HashMap;
use std::convert::Infallible;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::Router;
use axum::extract::ConnectInfo;
use hyper_util::rt::{TokioIo, TokioTimer};
use tokio::io::{AsyncRead, AsyncWrite};
use tokio::net::TcpListener;
use tokio::sync::{Notify, watch};
use tokio_rustls::TlsAcceptor;
use tokio_rustls::rustls;

/// Bounds on connections.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limits {
    /// Connections at once, in all.
    pub max_connections: usize,
    /// Connections at once from one IP address.
    pub max_per_peer: usize,
    /// Longest wait for a request's headers.
    pub header_timeout: Duration,
    /// Longest wait for a TLS handshake.
    pub handshake_timeout: Duration,
}

/// Descriptors kept free of connections: the run log (database, WAL, shared memory), the
/// rig's CAN sockets, files of the page being served, the runtime's own.
const FD_RESERVE: usize = 128;

impl Default for Limits {
    /// 512 connections (fewer when the open-file limit is low: its soft value less 128), 64
    /// per address, 5 s for headers and for the TLS handshake.
    fn default() -> Self {
        let fd_cap = open_file_limit().map_or(usize::MAX, |n| n.saturating_sub(FD_RESERVE));
        Self {
            max_connections: 512.min(fd_cap).max(16),
            max_per_peer: 64,
            header_timeout: Duration::from_secs(5),
            handshake_timeout: Duration::from_secs(5),
        }
    }
}

/// The soft limit on open files (Linux: from `/proc/self/limits`), if known.
#[must_use]
pub fn open_file_limit() -> Option<usize> {
    let text = std::fs::read_to_string("/proc/self/limits").ok()?;
    let line = text.lines().find(|l| l.starts_with("Max open files"))?;
    line.split_whitespace().nth(3)?.parse().ok()
}

/// Reads a PEM certificate chain and private key into a TLS acceptor.
///
/// # Errors
/// A message naming the file and what is wrong with it.
pub fn tls_acceptor(cert: &Path, key: &Path) -> Result<TlsAcceptor, String> {
    use rustls_pki_types::pem::PemObject;
    use rustls_pki_types::{CertificateDer, PrivateKeyDer};
    let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_file_iter(cert)
        .map_err(|e| format!("--tls-cert {}: {e}", cert.display()))?
        .collect::<Result<_, _>>()
        .map_err(|e| format!("--tls-cert {}: {e}", cert.display()))?;
    if certs.is_empty() {
        return Err(format!(
            "--tls-cert {}: no certificate in the file",
            cert.display()
        ));
    }
    let key = PrivateKeyDer::from_pem_file(key)
        .map_err(|e| format!("--tls-key {}: {e}", key.display()))?;
    // ring, not aws-lc-rs: it builds with the Rust toolchain alone (no cmake, no NASM) on the
    // robot PC; rustls marks it deprecated only for its lack of post-quantum key exchange.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let mut config = rustls::ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| e.to_string())?
        .with_no_client_auth()
        .with_single_cert(certs, key)
        .map_err(|e| format!("the TLS certificate and key: {e}"))?;
    config.alpn_protocols = vec![b"http/1.1".to_vec()];
    Ok(TlsAcceptor::from(Arc::new(config)))
}

/// One connection, as the server's handlers see it (a request extension).
#[derive(Debug)]
pub struct ConnState {
    id: u64,
    peer: SocketAddr,
    websocket: AtomicBool,
    /// Requests whose headers have arrived and whose response is not yet made.
    in_flight: AtomicU32,
    evict: Notify,
}

impl ConnState {
    /// Whether it may be closed to make room: not a WebSocket, no request being answered.
    fn evictable(&self) -> bool {
        !self.websocket.load(Ordering::Acquire) && self.in_flight.load(Ordering::Acquire) == 0
    }
}

/// A handle on the connection a request came on.
#[derive(Clone, Debug)]
pub struct Conn(pub Arc<ConnState>);

impl Conn {
    /// Marks the connection as an established WebSocket: it is never closed to make room.
    pub fn mark_websocket(&self) {
        self.0.websocket.store(true, Ordering::Release);
    }
}

/// Counters of the accept loop.
#[derive(Debug, Default)]
pub struct ListenStats {
    /// Connections accepted.
    pub accepted: AtomicU64,
    /// Connections closed to make room for a new one.
    pub evicted: AtomicU64,
    /// New connections refused (every slot an established WebSocket).
    pub refused: AtomicU64,
    /// Connections closed for a slow TLS handshake.
    pub handshake_timeouts: AtomicU64,
}

#[derive(Debug, Default)]
struct Registry {
    conns: Mutex<HashMap<u64, Arc<ConnState>>>,
    next: AtomicU64,
}

impl Registry {
    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<u64, Arc<ConnState>>> {
        self.conns
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Admits a connection from `peer`, closing the oldest evictable one at a cap; `None` if
    /// there is no room.
    fn admit(
        &self,
        peer: SocketAddr,
        limits: &Limits,
        stats: &ListenStats,
    ) -> Option<Arc<ConnState>> {
        let mut conns = self.lock();
        // On loopback every local process shares the address: only the total cap applies.
        let same_peer = conns.values().filter(|c| c.peer.ip() == peer.ip()).count();
        if !peer.ip().is_loopback()
            && same_peer >= limits.max_per_peer
            && !evict_oldest(&mut conns, Some(peer), stats)
        {
            return None;
        }
        if conns.len() >= limits.max_connections && !evict_oldest(&mut conns, None, stats) {
            return None;
        }
        let state = Arc::new(ConnState {
            id: self.next.fetch_add(1, Ordering::Relaxed),
            peer,
            websocket: AtomicBool::new(false),
            in_flight: AtomicU32::new(0),
            evict: Notify::new(),
        });
        conns.insert(state.id, Arc::clone(&state));
        Some(state)
    }

    /// Closes the oldest evictable connection (to make room after `accept` ran out of
    /// descriptors); whether there was one.
    fn evict_any(&self, stats: &ListenStats) -> bool {
        evict_oldest(&mut self.lock(), None, stats)
    }

    fn remove(&self, id: u64) {
        self.lock().remove(&id);
    }
}

/// Closes the oldest connection that is not a WebSocket (of `peer`'s address, if given).
fn evict_oldest(
    conns: &mut HashMap<u64, Arc<ConnState>>,
    peer: Option<SocketAddr>,
    stats: &ListenStats,
) -> bool {
    let oldest = conns
        .values()
        .filter(|c| c.evictable())
        .filter(|c| peer.is_none_or(|p| c.peer.ip() == p.ip()))
        .min_by_key(|c| c.id)
        .map(|c| c.id);
    match oldest.and_then(|id| conns.remove(&id)) {
        Some(victim) => {
            // `notify_one` keeps the permit if the task is not waiting yet.
            victim.evict.notify_one();
            stats.evicted.fetch_add(1, Ordering::Relaxed);
            true
        }
        None => false,
    }
}

/// Serves `router` on `listener` until `shutdown` turns true.
pub async fn serve(
    listener: TcpListener,
    router: Router,
    tls: Option<TlsAcceptor>,
    limits: Limits,
    stats: Arc<ListenStats>,
    mut shutdown: watch::Receiver<bool>,
    on_accept: impl Fn(&tokio::net::TcpStream) + Send + 'static,
) {
    let registry = Arc::new(Registry::default());
    loop {
        let accepted = tokio::select! {
            accepted = listener.accept() => accepted,
            _ = shutdown.wait_for(|&s| s) => break,
        };
        let (tcp, peer) = match accepted {
            Ok(pair) => pair,
            Err(e) => {
                // Out of descriptors (EMFILE/ENFILE) or a connection reset before accept:
                // make room, and do not spin.
                tracing::debug!("accept: {e}");
                registry.evict_any(&stats);
                tokio::time::sleep(Duration::from_millis(5)).await;
                continue;
            }
        };
        let Some(state) = registry.admit(peer, &limits, &stats) else {
            stats.refused.fetch_add(1, Ordering::Relaxed);
            drop(tcp);
            continue;
        };
        stats.accepted.fetch_add(1, Ordering::Relaxed);
        on_accept(&tcp);
        let router = router.clone();
        let tls = tls.clone();
        let registry = Arc::clone(&registry);
        let stats = Arc::clone(&stats);
        let shutdown = shutdown.clone();
        tokio::spawn(async move {
            let id = state.id;
            match tls {
                None => serve_connection(tcp, router, Arc::clone(&state), limits, shutdown).await,
                Some(acceptor) => {
                    let handshake = tokio::select! {
                        result = tokio::time::timeout(limits.handshake_timeout, acceptor.accept(tcp)) => result,
                        () = state.evict.notified() => {
                            registry.remove(id);
                            return;
                        }
                    };
                    match handshake {
                        Ok(Ok(stream)) => {
                            serve_connection(stream, router, Arc::clone(&state), limits, shutdown)
                                .await;
                        }
                        Ok(Err(e)) => tracing::debug!("TLS handshake with {peer}: {e}"),
                        Err(_) => {
                            stats.handshake_timeouts.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                }
            }
            registry.remove(id);
        });
    }
}

/// Serves one connection until it ends, is evicted, or the bridge shuts down.
async fn serve_connection<S>(
    io: S,
    router: Router,
    state: Arc<ConnState>,
    limits: Limits,
    mut shutdown: watch::Receiver<bool>,
) where
    S: AsyncRead + AsyncWrite + Unpin + Send + 'static,
{
    let peer = state.peer;
    let conn = Conn(Arc::clone(&state));
    let service = hyper::service::service_fn(move |mut request: hyper::Request<_>| {
        request.extensions_mut().insert(ConnectInfo(peer));
        request.extensions_mut().insert(conn.clone());
        let router = router.clone();
        // Headers complete: a request being answered is never closed to make room.
        let state = Arc::clone(&conn.0);
        state.in_flight.fetch_add(1, Ordering::AcqRel);
        async move {
            let response = tower::ServiceExt::oneshot(router, request).await;
            state.in_flight.fetch_sub(1, Ordering::AcqRel);
            Ok::<_, Infallible>(response.unwrap_or_else(|e: Infallible| match e {}))
        }
    });
    let connection = hyper::server::conn::http1::Builder::new()
        .timer(TokioTimer::new())
        .header_read_timeout(limits.header_timeout)
        .serve_connection(TokioIo::new(io), service)
        .with_upgrades();
    tokio::pin!(connection);
    let started = Instant::now();
    tokio::select! {
        result = connection.as_mut() => {
            if let Err(e) = result {
                tracing::trace!("connection from {peer} after {:?}: {e}", started.elapsed());
            }
        }
        () = state.evict.notified() => {}
        () = async { let _ = shutdown.wait_for(|&s| s).await; } => {
            connection.as_mut().graceful_shutdown();
            let _ = tokio::time::timeout(Duration::from_millis(200), connection).await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits(total: usize, per_peer: usize) -> Limits {
        Limits {
            max_connections: total,
            max_per_peer: per_peer,
            ..Limits::default()
        }
    }

    #[test]
    fn at_a_cap_the_oldest_non_websocket_makes_room() {
        let registry = Registry::default();
        let stats = ListenStats::default();
        let l = limits(3, 10);
        let a: SocketAddr = "10.0.0.1:1000".parse().unwrap();
        let b: SocketAddr = "10.0.0.2:1000".parse().unwrap();
        let first = registry.admit(a, &l, &stats).unwrap();
        Conn(Arc::clone(&first)).mark_websocket();
        let second = registry.admit(a, &l, &stats).unwrap();
        let _third = registry.admit(b, &l, &stats).unwrap();
        // Full: the oldest that is not a WebSocket (the second) goes.
        let _fourth = registry.admit(b, &l, &stats).unwrap();
        assert_eq!(stats.evicted.load(Ordering::Relaxed), 1);
        let conns = registry.lock();
        assert!(conns.contains_key(&first.id) && !conns.contains_key(&second.id));
    }

    #[test]
    fn per_peer_caps_evict_that_peers_own_and_refuse_when_all_are_websockets() {
        let registry = Registry::default();
        let stats = ListenStats::default();
        let l = limits(100, 2);
        let a: SocketAddr = "10.0.0.1:1000".parse().unwrap();
        let b: SocketAddr = "10.0.0.2:1000".parse().unwrap();
        let other = registry.admit(b, &l, &stats).unwrap();
        for _ in 0..2 {
            let c = registry.admit(a, &l, &stats).unwrap();
            Conn(c).mark_websocket();
        }
        assert!(
            registry.admit(a, &l, &stats).is_none(),
            "a's slots are WebSockets"
        );
        assert!(
            registry.lock().contains_key(&other.id),
            "b's is not a's to evict"
        );
        assert!(registry.admit(b, &l, &stats).is_some());
    }

    #[test]
    fn the_open_file_limit_is_read() {
        if cfg!(target_os = "linux") {
            assert!(open_file_limit().is_some_and(|n| n > 0));
        }
        assert!(Limits::default().max_connections >= 16);
    }
}
