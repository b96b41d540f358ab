//! systemd's notification protocol (`sd_notify(3)`) from the supervision
//! tree, without libsystemd: one datagram per state to `$NOTIFY_SOCKET`.
//!
//! `READY=1` once the tree is up, `WATCHDOG=1` only while the tree is alive
//! (its root supervisor answers, the executor answers, no child escalated),
//! `STOPPING=1` when a signal starts the ordered stop. A stuck or dead tree
//! stops the pings, and systemd (`WatchdogSec=`) restarts the daemon, which
//! adopts the flight: systemd is the supervisor above the root. Outside
//! systemd (no `$NOTIFY_SOCKET`) every call is a no-op.

use std::io;
use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::time::Duration;

use mxd_actors::executor::ExecutorMsg;
use mxd_actors::peers::Peers;
use mxd_actors::tree::TreeMsg;
use ractor::ActorRef;

/// Where systemd listens for this service's notifications.
#[derive(Debug)]
pub struct Notifier {
    socket: UnixDatagram,
    addr: SocketAddr,
}

impl Notifier {
    /// From `$NOTIFY_SOCKET` (a path, or `@name` in the abstract
    /// namespace); `None` when the daemon does not run under systemd.
    pub fn from_env() -> io::Result<Option<Notifier>> {
        match std::env::var_os("NOTIFY_SOCKET") {
            Some(path) if !path.is_empty() => Notifier::connect(&path.to_string_lossy()).map(Some),
            _ => Ok(None),
        }
    }

    pub fn connect(notify_socket: &str) -> io::Result<Notifier> {
        let addr = match notify_socket.strip_prefix('@') {
            Some(name) => {
                use std::os::linux::net::SocketAddrExt;
                SocketAddr::from_abstract_name(name.as_bytes())?
            }
            None => SocketAddr::from_pathname(notify_socket)?,
        };
        let socket = UnixDatagram::unbound()?;
        // A full receive queue must never block a runtime thread.
        socket.set_nonblocking(true)?;
        Ok(Notifier { socket, addr })
    }

    /// Sends one notification (`READY=1`, `STATUS=...`, newline-separated
    /// assignments).
    pub fn send(&self, state: &str) -> io::Result<()> {
        self.socket
            .send_to_addr(state.as_bytes(), &self.addr)
            .map(|_| ())
    }
}

/// How often systemd wants `WATCHDOG=1`: `$WATCHDOG_USEC`, when
/// `$WATCHDOG_PID` is unset or this process.
pub fn watchdog_from_env() -> Option<Duration> {
    watchdog_period(
        std::env::var("WATCHDOG_USEC").ok().as_deref(),
        std::env::var("WATCHDOG_PID").ok().as_deref(),
        std::process::id(),
    )
}

/// `WATCHDOG_USEC` and `WATCHDOG_PID` as systemd sets them.
pub fn watchdog_period(usec: Option<&str>, pid: Option<&str>, me: u32) -> Option<Duration> {
    if let Some(pid) = pid
        && pid.trim().parse::<u32>().ok() != Some(me)
    {
        return None;
    }
    match usec?.trim().parse::<u64>() {
        Ok(0) | Err(_) => None,
        Ok(us) => Some(Duration::from_micros(us)),
    }
}

/// Why the tree does not earn a watchdog ping.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum Unhealthy {
    #[error("the root supervisor did not answer within {0:?}")]
    RootSilent(Duration),
    #[error("the executor did not answer within {0:?}")]
    ExecutorSilent(Duration),
    #[error("escalated (left down by the supervisor): {0}")]
    Escalated(String),
}

/// Whether the supervision tree is alive: the root answers a ping, the
/// executor (when running; it may be in a restart backoff) answers a
/// query in time, and no child was left down after too many restarts. Each
/// answer must come within `deadline`.
pub async fn tree_alive(
    root: &ActorRef<TreeMsg>,
    peers: &Peers,
    deadline: Duration,
) -> Result<(), Unhealthy> {
    let ms = deadline.as_millis() as u64;
    ractor::call_t!(root, TreeMsg::Ping, ms).map_err(|_| Unhealthy::RootSilent(deadline))?;
    // One that died since is the root's to restart or escalate.
    if let Some(executor) = peers.executor()
        && let Err(ractor::RactorErr::Timeout) = ractor::call_t!(executor, ExecutorMsg::State, ms)
    {
        return Err(Unhealthy::ExecutorSilent(deadline));
    }
    let escalated: Vec<String> = peers
        .restarts()
        .into_iter()
        .filter(|(_, r)| r.escalated)
        .map(|(child, _)| child)
        .collect();
    if !escalated.is_empty() {
        return Err(Unhealthy::Escalated(escalated.join(", ")));
    }
    Ok(())
}

/// Pings `WATCHDOG=1` every third of `period` while [`tree_alive`] holds;
/// logs the first failure of each unhealthy spell.
pub fn spawn_watchdog(
    notifier: std::sync::Arc<Notifier>,
    period: Duration,
    root: ActorRef<TreeMsg>,
    peers: Peers,
) -> tokio::task::JoinHandle<()> {
    let every = period / 3;
    let deadline = (period / 4).min(Duration::from_secs(2));
    tokio::spawn(async move {
        let mut tick = tokio::time::interval(every);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut healthy = true;
        loop {
            tick.tick().await;
            match tree_alive(&root, &peers, deadline).await {
                Ok(()) => {
                    if !healthy {
                        tracing::warn!("supervision tree alive again: watchdog pings resume");
                    }
                    healthy = true;
                    if let Err(e) = notifier.send("WATCHDOG=1") {
                        tracing::warn!("systemd watchdog ping: {e}");
                    }
                }
                Err(why) => {
                    if healthy {
                        tracing::error!(
                            "supervision tree unhealthy ({why}): watchdog pings stop, \
                             systemd restarts the daemon after WatchdogSec"
                        );
                    }
                    healthy = false;
                }
            }
        }
    })
}

/// The daemon's side of the protocol for one run: ready, watchdog, stop.
#[derive(Debug, Default)]
pub struct Systemd {
    notifier: Option<std::sync::Arc<Notifier>>,
    watchdog: Option<tokio::task::JoinHandle<()>>,
}

impl Systemd {
    /// Says `READY=1` and starts the watchdog when systemd asked for one.
    pub fn ready(root: &ActorRef<TreeMsg>, peers: &Peers) -> Systemd {
        let notifier = match Notifier::from_env() {
            Ok(Some(n)) => std::sync::Arc::new(n),
            Ok(None) => return Systemd::default(),
            Err(e) => {
                tracing::warn!("NOTIFY_SOCKET: {e}; systemd is not told of readiness");
                return Systemd::default();
            }
        };
        let mut me = Systemd {
            notifier: Some(std::sync::Arc::clone(&notifier)),
            watchdog: None,
        };
        me.send("READY=1");
        me.watchdog = watchdog_from_env()
            .map(|period| spawn_watchdog(notifier, period, root.clone(), peers.clone()));
        me
    }

    /// `STATUS=`, shown by `systemctl status mxd`.
    pub fn status(&self, status: &str) {
        self.send(&format!("STATUS={status}"));
    }

    /// `STOPPING=1`; the watchdog stops with it.
    pub fn stopping(&mut self) {
        if let Some(w) = self.watchdog.take() {
            w.abort();
        }
        self.send("STOPPING=1");
    }

    fn send(&self, state: &str) {
        if let Some(n) = &self.notifier
            && let Err(e) = n.send(state)
        {
            tracing::warn!("systemd notification {state:?}: {e}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_watchdog_period_is_systemds_for_this_process_only() {
        assert_eq!(
            watchdog_period(Some("10000000"), None, 7),
            Some(Duration::from_secs(10))
        );
        assert_eq!(
            watchdog_period(Some("500000"), Some("7"), 7),
            Some(Duration::from_millis(500))
        );
        assert_eq!(watchdog_period(Some("500000"), Some("8"), 7), None);
        assert_eq!(watchdog_period(Some("0"), None, 7), None);
        assert_eq!(watchdog_period(Some("soon"), None, 7), None);
        assert_eq!(watchdog_period(None, Some("7"), 7), None);
    }

    #[test]
    fn notifications_reach_a_path_and_an_abstract_socket() {
        let dir = std::env::temp_dir().join(format!("mxd-notify-unit-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("notify.sock");
        let listener = UnixDatagram::bind(&path).unwrap();
        Notifier::connect(path.to_str().unwrap())
            .unwrap()
            .send("READY=1")
            .unwrap();
        let mut buf = [0u8; 64];
        let n = listener.recv(&mut buf).unwrap();
        assert_eq!(&buf[..n], b"READY=1");

        use std::os::linux::net::SocketAddrExt;
        let name = format!("mxd-notify-unit-{}", std::process::id());
        let abstract_listener =
            UnixDatagram::bind_addr(&SocketAddr::from_abstract_name(name.as_bytes()).unwrap())
                .unwrap();
        Notifier::connect(&format!("@{name}"))
            .unwrap()
            .send("STOPPING=1")
            .unwrap();
        let n = abstract_listener.recv(&mut buf).unwrap();
        assert_eq!(&buf[..n], b"STOPPING=1");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
