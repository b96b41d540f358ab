//! The WebSocket server ground stations connect to.
//!
//! One OS thread, the hub, owns everything with a file behind it (the
//! verifier's replay state, the audit log, the event queue) and makes
//! every decision in arrival order, so fsyncs never stall the async
//! runtime and no two connections race on a counter. Each connection is a
//! tokio task that frames, size-checks and forwards what its client sends,
//! and writes what the hub gives it. Events flow to a connection in a
//! window of `window` unacknowledged events, so a slow or silent client
//! costs memory for at most that many. Telemetry bypasses the hub: the
//! newest overlay sits in a `watch` channel and each connection samples it
//! at `telemetry_interval`.
//!
//! Accepted means on disk, with as few fsyncs as that takes. A command's
//! counter is journalled in its bridge audit line: one fsync makes it
//! replay-safe and audited before it goes to [`Inbound`]. `replay.json` is
//! a checkpoint of the counters (written at start, after each new audit
//! segment and at shutdown), and start-up raises it by the bridge lines of
//! the newest two segments; when the audit log had to be restarted, the
//! counters since the checkpoint are lost with it and every command stamped
//! before the start is refused, as for a lost replay file. A decision's
//! audit line is written, its `command_result` event queued (fsync), the
//! line synced (the event's fsync has done most of its work), and only then
//! is the sender answered and the event sent. An abort's or RTL's own line
//! waits up to [`SAFETY_LINGER`] for the decision, so one sync covers both.
//!
//! Safety commands have a lane of their own. A verified `abort` or `rtl`
//! is never refused as `busy` or `not_persisted`: its counter is raised in
//! memory (a replay is refused from that instant), it goes to [`Inbound`]
//! first, and then its audit line is written. What the disk refuses is
//! kept in memory, retried every
//! [`RETRY_DISK`] and before anything else is audited, and written marked
//! `late`, in its place in the chain. Every executor decision, of any
//! command, is kept the same way: it has already taken effect. A counter
//! that could not be made durable before a crash can be reopened for the
//! time window (`max_age`) at most; the replay would be an abort again.
//!
//! At start an unreadable replay file, audit log or event queue is moved
//! aside and the server starts anyway, with a critical alert to the
//! operator and the log (`verify`, `audit`, `queue` say how each recovers).
//!
//! The server knows nothing of the executor or of ractor: it hands out
//! [`Inbound`] messages and takes [`OutboundEvent`]s, telemetry and
//! decisions through [`OperatorHandle`]; `core_conv` maps the core's types.

use std::collections::{BTreeMap, VecDeque};
use std::fs::{File, OpenOptions};
use std::future::{Future, IntoFuture};
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc as std_mpsc;
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use thiserror::Error;
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{mpsc, oneshot, watch};
use tokio::task::JoinSet;
use tokio::time::{Instant, MissedTickBehavior};
use tokio_tungstenite::tungstenite::protocol::WebSocketConfig;
use tokio_tungstenite::tungstenite::protocol::frame::CloseFrame;
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;
use tokio_tungstenite::tungstenite::{Error as WsError, Message};
use tracing::{debug, info, warn};

use crate::audit::{AuditError, AuditLog, AuditRecord, AuditRecovery, LateWrite};
use crate::command::{Action, CommandId};
use crate::config::ServerConfig;
use crate::events::{CommandStatus, OutboundEvent, Severity, Stage, TelemetryOverlay};
use crate::keys::KeyError;
use crate::queue::{EventQueue, PublishError, QueueError, QueueRecovery};
use crate::verify::{
    ClaimedCommand, RejectReason, Rejection, ReplayRecovery, ReplayStore, ReplayStoreError,
    VerifiedCommand, Verifier,
};
use crate::wire::{
    self, Challenge, ClientMessage, CommandResult, ErrorMessage, EventMessage, HelloMessage,
    PROTOCOL_VERSION, ServerMessage, TelemetryMessage, Welcome,
};

pub use crate::clock::unix_ms;

/// Identifies one WebSocket connection for its lifetime.
pub type ConnectionId = u64;

/// What the operator link tells the daemon.
#[derive(Clone, Debug, PartialEq)]
pub enum Inbound {
    /// A ground station said hello as this operator.
    Connected {
        connection: ConnectionId,
        operator_id: String,
    },
    /// That connection ended.
    Disconnected {
        connection: ConnectionId,
        operator_id: String,
        reason: String,
    },
    /// A heartbeat: feed the lost-link ladder.
    Heartbeat { operator_id: String },
    /// A verified command, audited as such, waiting for a decision
    /// ([`OperatorHandle::command_result`] or [`OperatorHandle::audit`]).
    Command(VerifiedCommand),
}

/// The executor's decision about a verified command.
#[derive(Clone, Debug, PartialEq)]
pub struct ExecutorDecision {
    /// The command decided; `None` when the executor's record carries no id
    /// yet, in which case the oldest waiting command of this operator with
    /// this action is meant.
    pub command_id: Option<CommandId>,
    pub operator_id: String,
    pub action: Option<Action>,
    pub accepted: bool,
    /// Why it was refused, or what accepting it did.
    pub reason: String,
}

/// Why the server did not start.
#[derive(Debug, Error)]
pub enum StartError {
    #[error("operator link: cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("operator state {path}: {source}")]
    StateDir {
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("operator state {path} is in use by another process")]
    Locked { path: std::path::PathBuf },
    #[error(transparent)]
    Keys(#[from] KeyError),
    #[error(transparent)]
    Replay(#[from] ReplayStoreError),
    #[error(transparent)]
    Audit(#[from] AuditError),
    #[error(transparent)]
    Queue(#[from] QueueError),
}

/// How often records the disk refused are tried again.
pub const RETRY_DISK: Duration = Duration::from_millis(250);

/// How long an abort's or RTL's audit line may wait unsynced for the
/// executor's decision, so that one fsync covers both.
pub const SAFETY_LINGER: Duration = Duration::from_millis(5);

/// Commands that no disk, audit or back-pressure failure may refuse.
pub fn is_safety(action: &Action) -> bool {
    matches!(action, Action::Abort | Action::Rtl)
}

/// The critical alert for a quarantined replay file.
fn replay_alert(path: &std::path::Path, r: &ReplayRecovery) -> String {
    let kept = match &r.kept_at {
        Some(p) => format!("kept at {}", p.display()),
        None => "could not be copied aside".to_string(),
    };
    let saved = match &r.save_error {
        None => String::new(),
        Some(e) => format!(" (the fence is in memory only: {e})"),
    };
    format!(
        "replay counters {} unreadable ({}); {kept}. Counters start again, and every command stamped at or before {} is refused as possibly replayed: sign commands again{saved}",
        path.display(),
        r.reason,
        r.not_before_ms
    )
}

/// The critical alert for a quarantined event queue.
fn queue_alert(path: &std::path::Path, r: &QueueRecovery) -> String {
    format!(
        "event queue {} line {} unreadable ({}); {} bad line(s), file kept at {}. Numbering resumes at seq {}; {} readable unacknowledged event(s) queued again, events before that seq may be missing",
        path.display(),
        r.line,
        r.reason,
        r.bad_lines,
        r.moved_to.display(),
        r.resumed_at,
        r.requeued
    )
}

/// How often, and how far apart, a held state-directory lock is tried.
const LOCK_TRIES: u32 = 50;
const LOCK_RETRY: std::time::Duration = std::time::Duration::from_millis(10);

/// The server's entry point.
#[derive(Debug)]
pub struct OperatorServer;

impl OperatorServer {
    /// Opens the state in `config.state_dir` (replay counters, audit log,
    /// event queue), binds `config.listen` and starts serving. Read the
    /// receiver in a task of its own: commands and connection changes wait
    /// for room in it (heartbeats are dropped when it is full).
    pub async fn start(
        config: ServerConfig,
    ) -> Result<(OperatorHandle, mpsc::Receiver<Inbound>), StartError> {
        let dir = config.state_dir.clone();
        let state_err = |source| StartError::StateDir {
            path: dir.clone(),
            source,
        };
        let lock = lock_state_dir(&dir).await?;
        let State {
            replay_store,
            verifier,
            replay_dirty,
            audit,
            queue,
        } = open_state(&config)?;
        let verifier = std::sync::Arc::new(std::sync::Mutex::new(verifier));

        let listener =
            TcpListener::bind(config.listen)
                .await
                .map_err(|source| StartError::Bind {
                    addr: config.listen,
                    source,
                })?;
        let local_addr = listener.local_addr().map_err(|source| StartError::Bind {
            addr: config.listen,
            source,
        })?;
        info!(%local_addr, "operator link listening");

        let (inbound_tx, inbound_rx) = mpsc::channel(config.inbound_capacity);
        let (hub_tx, hub_rx) = std_mpsc::channel();
        let (safety_tx, safety_rx) = std_mpsc::channel();
        let counts = std::sync::Arc::new(Counters::default());
        let (telemetry_tx, telemetry_rx) = watch::channel(None);
        let (shutdown_tx, shutdown_rx) = watch::channel(false);
        let (hub_done_tx, hub_done_rx) = oneshot::channel();

        let inbound_for_tasks = inbound_tx.clone();
        let hub = Hub {
            config: config.clone(),
            verifier: verifier.clone(),
            replay_store,
            audit,
            queue,
            conns: BTreeMap::new(),
            pending: BTreeMap::new(),
            inbound: inbound_tx,
            late: VecDeque::new(),
            unsynced: Vec::new(),
            flush_due: None,
            replay_dirty,
            counts: counts.clone(),
            last_beat: BTreeMap::new(),
            summarised: Refused::default(),
            summary_due: std::time::Instant::now() + config.limits.refused_summary_interval,
            _lock: lock,
        };
        std::thread::Builder::new()
            .name("operator-hub".into())
            .spawn(move || {
                hub.run(hub_rx, safety_rx);
                let _ = hub_done_tx.send(());
            })
            .map_err(state_err)?;

        let accept = tokio::spawn(accept_loop(
            listener,
            Ctx {
                hub: HubTx {
                    main: hub_tx.clone(),
                    safety: safety_tx,
                },
                config: std::sync::Arc::new(config),
                verifier,
                inbound: inbound_for_tasks,
                counts: counts.clone(),
                telemetry: telemetry_rx,
                shutdown: shutdown_rx,
            },
        ));
        let handle = OperatorHandle {
            hub: hub_tx,
            counts,
            telemetry: std::sync::Arc::new(telemetry_tx),
            local_addr,
            stop: std::sync::Arc::new(std::sync::Mutex::new(Some(Stop {
                shutdown: shutdown_tx,
                accept,
                hub_done: hub_done_rx,
            }))),
        };
        Ok((handle, inbound_rx))
    }
}

/// Creates and locks the state directory: one server at a time.
async fn lock_state_dir(dir: &std::path::Path) -> Result<File, StartError> {
    let state_err = |source| StartError::StateDir {
        path: dir.to_path_buf(),
        source,
    };
    std::fs::create_dir_all(dir).map_err(state_err)?;
    let lock_path = dir.join("lock");
    let lock = OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&lock_path)
        .map_err(state_err)?;
    // A server stopped a moment ago in this process can still hold the
    // lock through a child forked meanwhile (flock is shared with it
    // until its exec closes the descriptor), so a held lock is tried
    // again for a short while before another server is assumed.
    let mut tries = 0;
    while lock.try_lock().is_err() {
        tries += 1;
        if tries >= LOCK_TRIES {
            return Err(StartError::Locked {
                path: dir.to_path_buf(),
            });
        }
        tokio::time::sleep(LOCK_RETRY).await;
    }
    Ok(lock)
}

/// What the hub owns from the state directory.
struct State {
    replay_store: ReplayStore,
    verifier: Verifier,
    replay_dirty: bool,
    audit: AuditLog,
    queue: EventQueue,
}

/// Opens the replay checkpoint, the audit log and the event queue, raises
/// the counters from the audit log, and queues an alert for each state
/// file that had to be repaired or moved aside.
fn open_state(config: &ServerConfig) -> Result<State, StartError> {
    let dir = &config.state_dir;
    let now = unix_ms();
    let mut alerts = Vec::new();
    let replay_store = ReplayStore::with_disk(dir.join("replay.json"), config.disk.clone());
    let (mut replay, replay_recovery) = replay_store.load_or_quarantine(now)?;
    if let Some(r) = replay_recovery {
        alerts.push((
            Severity::Critical,
            "state_file",
            replay_alert(replay_store.path(), &r),
        ));
    }
    let (audit, recovery) = AuditLog::open_segmented(
        &dir.join("audit.jsonl"),
        now,
        config.disk.clone(),
        config.audit_segment_bytes,
    )?;
    // `replay.json` is a checkpoint; the audit log's bridge lines are
    // the counters' journal (see the module documentation).
    let checkpoint = replay.clone();
    for (operator, counter) in audit.verified_counters() {
        let highest = replay.highest.entry(operator.clone()).or_default();
        *highest = (*highest).max(*counter);
    }
    if matches!(recovery, Some(AuditRecovery::ChainRestarted { .. })) {
        // The journal since the last checkpoint is gone with the old
        // chain: fence as for a lost replay file.
        replay.not_before_ms = Some(replay.not_before_ms.unwrap_or(0).max(now));
    }
    let replay_dirty = replay != checkpoint && replay_store.save(&replay).is_err();
    let verifier = Verifier::new(&config.operators, config.policy.clone(), replay)?;
    let (mut queue, queue_recovery) =
        EventQueue::open_with(&dir.join("queue"), config.queue, config.disk.clone())?;
    if let Some(r) = queue_recovery {
        alerts.push((
            Severity::Critical,
            "state_file",
            queue_alert(queue.path(), &r),
        ));
    }
    if let Some(recovery) = recovery {
        let (severity, message) = match recovery {
            AuditRecovery::TornTail { bytes } => (
                Severity::Warning,
                format!(
                    "audit log: an unfinished last line of {bytes} bytes (crash) was cut off and kept in a note"
                ),
            ),
            AuditRecovery::ChainRestarted { moved_to, reason } => (
                Severity::Critical,
                format!(
                    "audit log did not verify ({reason}); moved to {} and a new chain started",
                    moved_to.display()
                ),
            ),
        };
        alerts.push((severity, "audit_log", message));
    }
    for (severity, alert, message) in alerts {
        match severity {
            Severity::Critical => tracing::error!(alert, "{message}"),
            _ => warn!(alert, "{message}"),
        }
        let _ = queue.publish(
            now,
            OutboundEvent::Alert {
                severity,
                alert: alert.into(),
                message,
            },
        );
    }

    Ok(State {
        replay_store,
        verifier,
        replay_dirty,
        audit,
        queue,
    })
}

#[derive(Debug)]
struct Stop {
    shutdown: watch::Sender<bool>,
    accept: tokio::task::JoinHandle<()>,
    hub_done: oneshot::Receiver<()>,
}

/// How the daemon drives the operator link. Cheap to clone.
#[derive(Clone, Debug)]
pub struct OperatorHandle {
    hub: std_mpsc::Sender<HubMsg>,
    counts: std::sync::Arc<Counters>,
    telemetry: std::sync::Arc<watch::Sender<Option<TelemetryMessage>>>,
    local_addr: SocketAddr,
    stop: std::sync::Arc<std::sync::Mutex<Option<Stop>>>,
}

/// A queued publication. The event's place in the sequence is fixed when
/// [`OperatorHandle::publish`] returns; awaiting this says whether it was
/// stored (its `seq`) or refused at the bound. Dropping it is fine.
#[derive(Debug)]
pub struct Publish(oneshot::Receiver<Result<u64, PublishError>>);

impl IntoFuture for Publish {
    type Output = Result<u64, PublishError>;
    type IntoFuture = Pin<Box<dyn Future<Output = Self::Output> + Send>>;
    fn into_future(self) -> Self::IntoFuture {
        Box::pin(async move { self.0.await.unwrap_or(Err(PublishError::Stopped)) })
    }
}

/// The answer to a decision: the audit line's hash, once it is on disk.
#[derive(Debug)]
pub struct Decided(oneshot::Receiver<Result<String, String>>);

impl IntoFuture for Decided {
    type Output = Result<String, String>;
    type IntoFuture = Pin<Box<dyn Future<Output = Self::Output> + Send>>;
    fn into_future(self) -> Self::IntoFuture {
        Box::pin(async move {
            self.0
                .await
                .unwrap_or_else(|_| Err("the operator server has stopped".into()))
        })
    }
}

impl OperatorHandle {
    /// The address actually bound (useful with port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// The URL ground stations connect to.
    pub fn url(&self) -> String {
        format!("ws://{}/", self.local_addr)
    }

    /// Refused input and coalesced heartbeats since the start.
    pub fn refused(&self) -> Refused {
        self.counts.snapshot()
    }

    /// Queues a durable event for every ground station.
    pub fn publish(&self, event: OutboundEvent) -> Publish {
        let (reply, rx) = oneshot::channel();
        let _ = self.hub.send(HubMsg::Publish {
            time_ms: unix_ms(),
            event,
            reply,
        });
        Publish(rx)
    }

    /// Replaces the telemetry overlay; connections send the newest one at
    /// their telemetry rate.
    pub fn telemetry(&self, overlay: TelemetryOverlay) {
        self.telemetry.send_replace(Some(TelemetryMessage {
            v: PROTOCOL_VERSION,
            time_ms: unix_ms(),
            overlay,
        }));
    }

    /// The executor decided a verified command: `Ok(what it did)` or
    /// `Err(why not)`. Audited, answered to the sender, published.
    pub fn command_result(&self, command_id: CommandId, result: Result<String, String>) -> Decided {
        let (accepted, reason) = match result {
            Ok(r) => (true, r),
            Err(r) => (false, r),
        };
        self.audit(ExecutorDecision {
            operator_id: command_id.operator_id.clone(),
            command_id: Some(command_id),
            action: None,
            accepted,
            reason,
        })
    }

    /// Records the executor's decision in the audit log, answers the
    /// client that sent the command and publishes a `command_result` event.
    pub fn audit(&self, decision: ExecutorDecision) -> Decided {
        let (reply, rx) = oneshot::channel();
        let _ = self.hub.send(HubMsg::Decide {
            time_ms: unix_ms(),
            decision,
            reply,
        });
        Decided(rx)
    }

    /// Replaces the operator list (a reload: revocation, expiry, roles)
    /// without a restart. A list that does not load is refused with the
    /// reason and the old one stays; otherwise the change is audited and
    /// sessions of operators no longer enrolled (or expired) are closed.
    pub async fn replace_operators(
        &self,
        operators: Vec<crate::keys::AuthorizedOperator>,
    ) -> Result<String, String> {
        let (reply, rx) = oneshot::channel();
        let _ = self.hub.send(HubMsg::ReplaceOperators { operators, reply });
        rx.await
            .unwrap_or_else(|_| Err("the operator server has stopped".into()))
    }

    /// Closes every connection, stops listening and releases the state
    /// directory once everything is on disk. Idempotent.
    pub async fn shutdown(&self) {
        let stop = self.stop.lock().expect("stop lock").take();
        let Some(stop) = stop else { return };
        let _ = stop.shutdown.send(true);
        let _ = stop.accept.await;
        let _ = self.hub.send(HubMsg::Shutdown);
        let _ = stop.hub_done.await;
    }
}

type SharedVerifier = std::sync::Arc<std::sync::Mutex<Verifier>>;

fn lock(v: &SharedVerifier) -> std::sync::MutexGuard<'_, Verifier> {
    v.lock().unwrap_or_else(|e| e.into_inner())
}

/// What a connection task is told to write.
#[derive(Debug)]
enum Outgoing {
    Text(String),
    /// The welcome: the session is open from here on, and what the
    /// client sends must be signed by this key.
    Welcome(String, Box<ed25519_dalek::VerifyingKey>),
    Close(CloseCode, String),
}

/// Refused input, by kind, since the server started. Counted, never
/// written line by line: a flood must not cost an fsync per message.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Refused {
    /// Unauthenticated connections closed for a newer one (the caps).
    pub evicted: u64,
    /// Browser pages from an origin not allowed.
    pub origins: u64,
    /// WebSocket handshakes that failed or no hello in time.
    pub handshakes: u64,
    /// Hellos that did not verify (no or a bad signature, unknown
    /// operator, another vehicle's) or found every session taken.
    pub hellos: u64,
    /// Messages before the session was authenticated.
    pub unauthenticated: u64,
    /// Heartbeats and acks not signed for the session, or replayed.
    pub session_signatures: u64,
    /// Connections closed for their message rate.
    pub rate_limited: u64,
    /// Connections closed for filling their queue to the hub or from it.
    pub overflowed: u64,
    /// Connections closed because a write did not complete in time.
    pub write_timeouts: u64,
    /// Malformed or oversize messages on an authenticated session.
    pub messages: u64,
    /// Commands refused before their signature verified (malformed,
    /// unknown operator, bad signature).
    pub commands: u64,
    /// Heartbeats not passed on, because one of the same operator's went
    /// to the executor less than `heartbeat_coalesce` before.
    pub heartbeats_coalesced: u64,
}

/// The atomic form of [`Refused`], shared by the connection tasks and the hub.
#[derive(Debug, Default)]
struct Counters {
    evicted: AtomicU64,
    origins: AtomicU64,
    handshakes: AtomicU64,
    hellos: AtomicU64,
    unauthenticated: AtomicU64,
    session_signatures: AtomicU64,
    rate_limited: AtomicU64,
    overflowed: AtomicU64,
    write_timeouts: AtomicU64,
    messages: AtomicU64,
    commands: AtomicU64,
    heartbeats_coalesced: AtomicU64,
}

impl Counters {
    fn bump(counter: &AtomicU64) {
        counter.fetch_add(1, Ordering::Relaxed);
    }

    fn snapshot(&self) -> Refused {
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        Refused {
            evicted: get(&self.evicted),
            origins: get(&self.origins),
            handshakes: get(&self.handshakes),
            hellos: get(&self.hellos),
            unauthenticated: get(&self.unauthenticated),
            session_signatures: get(&self.session_signatures),
            rate_limited: get(&self.rate_limited),
            overflowed: get(&self.overflowed),
            write_timeouts: get(&self.write_timeouts),
            messages: get(&self.messages),
            commands: get(&self.commands),
            heartbeats_coalesced: get(&self.heartbeats_coalesced),
        }
    }
}

impl Refused {
    /// Everything refused (coalesced heartbeats are not refusals).
    pub fn total(&self) -> u64 {
        self.evicted
            + self.origins
            + self.handshakes
            + self.hellos
            + self.unauthenticated
            + self.session_signatures
            + self.rate_limited
            + self.overflowed
            + self.write_timeouts
            + self.messages
            + self.commands
    }
}

/// The connection tasks' way into the hub: abort and RTL take a lane the
/// hub drains before anything else.
#[derive(Clone, Debug)]
struct HubTx {
    main: std_mpsc::Sender<HubMsg>,
    safety: std_mpsc::Sender<HubMsg>,
}

impl HubTx {
    fn send(&self, msg: HubMsg) {
        let _ = self.main.send(msg);
    }

    fn send_safety(&self, msg: HubMsg) {
        let _ = self.safety.send(msg);
        // Wakes a hub blocked on the main lane.
        let _ = self.main.send(HubMsg::Wake);
    }
}

/// Rejection codes raised before a command's signature verified: junk
/// anyone can send, counted rather than audited one by one.
const UNSIGNED_CODES: &[&str] = &[
    "oversize",
    "malformed",
    "unsupported_version",
    "unknown_operator",
    "bad_signature",
];

/// Room kept in the inbound channel for what heartbeats must never crowd
/// out (commands, abort and RTL above all).
const INBOUND_RESERVE: usize = 64;

#[derive(Debug)]
enum HubMsg {
    Hello {
        conn: ConnectionId,
        hello: HelloMessage,
        nonce: crate::session::Nonce,
        out: mpsc::Sender<Outgoing>,
        queued: std::sync::Arc<AtomicUsize>,
    },
    Heartbeat {
        conn: ConnectionId,
    },
    Ack {
        conn: ConnectionId,
        seq: u64,
    },
    Command {
        conn: ConnectionId,
        bytes: Vec<u8>,
    },
    Closed {
        conn: ConnectionId,
        reason: String,
    },
    Publish {
        time_ms: u64,
        event: OutboundEvent,
        reply: oneshot::Sender<Result<u64, PublishError>>,
    },
    Decide {
        time_ms: u64,
        decision: ExecutorDecision,
        reply: oneshot::Sender<Result<String, String>>,
    },
    ReplaceOperators {
        operators: Vec<crate::keys::AuthorizedOperator>,
        reply: oneshot::Sender<Result<String, String>>,
    },
    /// An abort or RTL a connection task verified and passed on itself:
    /// the hub records it (pending, counter, audit) as soon as it can.
    SafetyVerified {
        conn: ConnectionId,
        time_ms: u64,
        command: VerifiedCommand,
    },
    /// Something waits in the safety lane.
    Wake,
    Shutdown,
}

struct Conn {
    operator_id: String,
    out: mpsc::Sender<Outgoing>,
    /// This connection's messages waiting in the hub's lanes.
    queued: std::sync::Arc<AtomicUsize>,
    subscribe: bool,
    /// The last `seq` handed to this connection.
    sent: u64,
    /// The highest `seq` this connection has acknowledged (or resumed after).
    acked: u64,
}

struct Pending {
    command: VerifiedCommand,
    conn: ConnectionId,
}

struct Hub {
    config: ServerConfig,
    /// Shared with the connection tasks, which verify abort and RTL
    /// themselves so they never wait behind the hub's disk writes.
    verifier: SharedVerifier,
    replay_store: ReplayStore,
    audit: AuditLog,
    queue: EventQueue,
    conns: BTreeMap<ConnectionId, Conn>,
    pending: BTreeMap<CommandId, Pending>,
    inbound: mpsc::Sender<Inbound>,
    /// Audit records the disk refused, oldest first, with the first error.
    late: VecDeque<(AuditRecord, String)>,
    /// Audit records written and not yet synced, and when they must be.
    unsynced: Vec<AuditRecord>,
    flush_due: Option<std::time::Instant>,
    /// The verifier's counters are ahead of `replay.json`, and writing it
    /// failed (it is written at start, after each new audit segment and at
    /// shutdown; the audit log holds the counters meanwhile).
    replay_dirty: bool,
    counts: std::sync::Arc<Counters>,
    /// When each operator's last heartbeat went to the executor.
    last_beat: BTreeMap<String, std::time::Instant>,
    /// The counts the last summary line reported.
    summarised: Refused,
    summary_due: std::time::Instant,
    _lock: File,
}

fn error_text(code: &str, reason: String) -> String {
    wire::encode(&ServerMessage::Error(ErrorMessage {
        v: PROTOCOL_VERSION,
        code: code.into(),
        reason,
    }))
}

impl Hub {
    fn run(mut self, rx: std_mpsc::Receiver<HubMsg>, safety: std_mpsc::Receiver<HubMsg>) {
        loop {
            while let Ok(m) = safety.try_recv() {
                self.handle(m);
            }
            let now = std::time::Instant::now();
            if self.flush_due.is_some_and(|t| now >= t) {
                let _ = self.flush();
            }
            if now >= self.summary_due {
                self.summarise();
            }
            let mut wait = self.summary_due.saturating_duration_since(now);
            if !self.late.is_empty() || self.replay_dirty {
                wait = wait.min(RETRY_DISK);
            }
            if let Some(t) = self.flush_due {
                wait = wait.min(t.saturating_duration_since(now));
            }
            let msg = match rx.recv_timeout(wait) {
                Ok(m) => m,
                Err(std_mpsc::RecvTimeoutError::Timeout) => {
                    self.catch_up();
                    continue;
                }
                Err(std_mpsc::RecvTimeoutError::Disconnected) => {
                    let _ = self.flush();
                    break;
                }
            };
            // A safety command that came in meanwhile goes first.
            while let Ok(m) = safety.try_recv() {
                self.handle(m);
            }
            if let HubMsg::Shutdown = msg {
                self.summarise();
                self.replay_dirty = true;
                self.catch_up();
                if !self.late.is_empty() {
                    tracing::error!(
                        "{} audit records never reached the disk: {:?}",
                        self.late.len(),
                        self.late
                    );
                }
                break;
            }
            self.handle(msg);
        }
    }

    /// One message from a lane; `Shutdown` is the caller's.
    fn handle(&mut self, msg: HubMsg) {
        match msg {
            HubMsg::Hello {
                conn,
                hello,
                nonce,
                out,
                queued,
            } => self.on_hello(conn, hello, nonce, out, queued),
            HubMsg::Heartbeat { conn } => {
                self.dequeued(conn);
                self.on_heartbeat(conn);
            }
            HubMsg::Ack { conn, seq } => {
                self.dequeued(conn);
                self.on_ack(conn, seq);
            }
            HubMsg::Command { conn, bytes } => {
                self.dequeued(conn);
                self.on_command(conn, &bytes);
            }
            HubMsg::Closed { conn, reason } => self.drop_conn(conn, reason),
            HubMsg::SafetyVerified {
                conn,
                time_ms,
                command,
            } => self.record_safety(conn, time_ms, command),
            HubMsg::Publish {
                time_ms,
                event,
                reply,
            } => {
                let result = self.queue.publish(time_ms, event);
                if let Err(e) = &result {
                    warn!("operator event not queued: {e}");
                }
                let _ = reply.send(result);
                self.pump_all();
            }
            HubMsg::Decide {
                time_ms,
                decision,
                reply,
            } => {
                let _ = reply.send(self.on_decision(time_ms, decision));
            }
            HubMsg::ReplaceOperators { operators, reply } => {
                let _ = reply.send(self.on_replace_operators(operators));
            }
            HubMsg::Wake | HubMsg::Shutdown => {}
        }
    }

    fn dequeued(&self, conn: ConnectionId) {
        if let Some(c) = self.conns.get(&conn) {
            c.queued.fetch_sub(1, Ordering::AcqRel);
        }
    }

    fn drop_conn(&mut self, conn: ConnectionId, reason: String) {
        if let Some(c) = self.conns.remove(&conn) {
            let _ = self.inbound.blocking_send(Inbound::Disconnected {
                connection: conn,
                operator_id: c.operator_id,
                reason,
            });
        }
    }

    /// Queues a frame for a connection; one that cannot take it (it reads
    /// slower than it is sent to) is closed.
    fn send_out(&mut self, conn: ConnectionId, out: Outgoing) -> bool {
        let Some(c) = self.conns.get(&conn) else {
            return false;
        };
        match c.out.try_send(out) {
            Ok(()) => true,
            Err(mpsc::error::TrySendError::Closed(_)) => false,
            Err(mpsc::error::TrySendError::Full(_)) => {
                Counters::bump(&self.counts.overflowed);
                let capacity = self.config.limits.outbound_capacity;
                warn!(conn, "operator connection closed: {capacity} frames unread");
                // Dropping its sender ends the connection task.
                self.drop_conn(
                    conn,
                    format!("{capacity} frames waiting to be written: the client reads too slowly"),
                );
                false
            }
        }
    }

    /// Passes an authenticated operator's heartbeat on, at most one per
    /// `heartbeat_coalesce`, and never into the room kept for commands.
    fn on_heartbeat(&mut self, conn: ConnectionId) {
        let Some(c) = self.conns.get(&conn) else {
            return;
        };
        // An observer watching does not mean someone can take over: only a
        // key that may RTL or abort holds the lost-link ladder at LinkOk.
        if lock(&self.verifier)
            .role(&c.operator_id)
            .is_none_or(|r| r < crate::keys::Role::Pilot)
        {
            return;
        }
        let now = std::time::Instant::now();
        let due = self
            .last_beat
            .get(&c.operator_id)
            .is_none_or(|t| now.duration_since(*t) >= self.config.limits.heartbeat_coalesce);
        let room = self.inbound.capacity() > INBOUND_RESERVE.min(self.config.inbound_capacity / 2);
        if !due || !room {
            Counters::bump(&self.counts.heartbeats_coalesced);
            return;
        }
        let operator_id = c.operator_id.clone();
        if self
            .inbound
            .try_send(Inbound::Heartbeat {
                operator_id: operator_id.clone(),
            })
            .is_ok()
        {
            self.last_beat.insert(operator_id, now);
        }
    }

    /// One audit line and one log line for what was refused since the last.
    fn summarise(&mut self) {
        self.summary_due = std::time::Instant::now() + self.config.limits.refused_summary_interval;
        let now = self.counts.snapshot();
        if now.total() == self.summarised.total() {
            return;
        }
        let before = std::mem::replace(&mut self.summarised, now.clone());
        let delta = |a: u64, b: u64| a.saturating_sub(b);
        let parts: Vec<String> = [
            ("evicted", delta(now.evicted, before.evicted)),
            ("origins", delta(now.origins, before.origins)),
            ("handshakes", delta(now.handshakes, before.handshakes)),
            ("hellos", delta(now.hellos, before.hellos)),
            (
                "unauthenticated",
                delta(now.unauthenticated, before.unauthenticated),
            ),
            (
                "session_signatures",
                delta(now.session_signatures, before.session_signatures),
            ),
            ("rate_limited", delta(now.rate_limited, before.rate_limited)),
            ("overflowed", delta(now.overflowed, before.overflowed)),
            (
                "write_timeouts",
                delta(now.write_timeouts, before.write_timeouts),
            ),
            ("messages", delta(now.messages, before.messages)),
            ("commands", delta(now.commands, before.commands)),
        ]
        .into_iter()
        .filter(|(_, n)| *n > 0)
        .map(|(k, n)| format!("{k}={n}"))
        .collect();
        let text = format!(
            "refused in the last {:?}: {}",
            self.config.limits.refused_summary_interval,
            parts.join(" ")
        );
        warn!(alert = "refused_input", "operator link {text}");
        let mut record = AuditRecord::bridge_rejected(
            unix_ms(),
            &Rejection {
                claimed: None,
                reason: RejectReason::Malformed(text),
            },
        );
        record.reason = record
            .reason
            .trim_start_matches("malformed command: ")
            .to_string();
        record.code = Some("refused_summary".into());
        record.detail = serde_json::to_string(&now).ok();
        if let Err(e) = self.record(&record) {
            warn!("audit log: refused-input summary not written: {e}");
        }
    }

    /// Writes what the disk refused before, oldest first; stops at the
    /// first failure.
    fn catch_up(&mut self) {
        let _ = self.flush();
        let state = lock(&self.verifier).replay_state().clone();
        if self.replay_dirty && self.replay_store.save(&state).is_ok() {
            self.replay_dirty = false;
            info!("replay counters written late");
        }
        while let Some((record, first_error)) = self.late.front() {
            let mut record = record.clone();
            record.late = Some(LateWrite {
                written_ms: unix_ms(),
                first_error: first_error.clone(),
            });
            match self.audit.append(&record) {
                Ok(_) => {
                    info!(command = ?record.command_id, "audit record written late");
                    self.late.pop_front();
                    if self.audit.take_rotated() {
                        self.replay_dirty = true;
                    }
                }
                Err(_) => return,
            }
        }
    }

    /// Appends `record` after any that wait for the disk.
    fn record(&mut self, record: &AuditRecord) -> Result<String, AuditError> {
        self.catch_up();
        if !self.late.is_empty() {
            return Err(AuditError::Backlog(self.late.len()));
        }
        let hash = self.audit.append(record)?;
        self.after_append();
        Ok(hash)
    }

    /// A new audit segment: the counters the old one journals go into
    /// `replay.json` now, so start-up never reads further back than the
    /// newest rotated segment.
    fn after_append(&mut self) {
        if self.audit.take_rotated() {
            self.replay_dirty = true;
            self.catch_up();
        }
    }

    /// Appends `record`, or keeps it to write when the disk allows.
    fn record_or_keep(&mut self, record: AuditRecord) -> Result<String, String> {
        match self.record(&record) {
            Ok(hash) => Ok(hash),
            Err(e) => Err(self.keep(record, e)),
        }
    }

    /// [`Hub::record_or_keep`] in two steps: the line is written here and
    /// made durable by [`Hub::flush`], with any written before it, so one
    /// fsync covers them, and another file's fsync can go first.
    fn write_or_keep(&mut self, record: AuditRecord) -> Result<String, String> {
        if !self.late.is_empty() || self.replay_dirty {
            self.catch_up();
        }
        let written = if self.late.is_empty() {
            self.audit.write(&record)
        } else {
            Err(AuditError::Backlog(self.late.len()))
        };
        match written {
            Ok(hash) => {
                self.unsynced.push(record);
                Ok(hash)
            }
            Err(e) => Err(self.keep(record, e)),
        }
    }

    /// Syncs the lines [`Hub::write_or_keep`] wrote; those the disk refuses
    /// are kept, in order, to write when it allows.
    fn flush(&mut self) -> Result<(), String> {
        self.flush_due = None;
        if self.unsynced.is_empty() {
            return Ok(());
        }
        match self.audit.sync() {
            Ok(()) => {
                self.unsynced.clear();
                self.after_append();
                Ok(())
            }
            Err(e) => {
                let error = e.to_string();
                tracing::error!(
                    "audit log: {error}; {} record(s) kept in memory and written when the disk allows",
                    self.unsynced.len()
                );
                for record in std::mem::take(&mut self.unsynced) {
                    self.late.push_back((record, error.clone()));
                }
                Err(error)
            }
        }
    }

    /// Keeps a record the disk refused, to write when it allows.
    fn keep(&mut self, record: AuditRecord, e: AuditError) -> String {
        // Behind a record the disk refused, this one waits for the same
        // reason.
        let error = match (&e, self.late.front()) {
            (AuditError::Backlog(_), Some((_, first))) => first.clone(),
            _ => e.to_string(),
        };
        tracing::error!(
            "audit log: {error}; the record is kept in memory and written when the disk allows"
        );
        self.late.push_back((record, error.clone()));
        error
    }

    fn on_replace_operators(
        &mut self,
        operators: Vec<crate::keys::AuthorizedOperator>,
    ) -> Result<String, String> {
        lock(&self.verifier)
            .replace_operators(&operators)
            .map_err(|e| format!("operator list refused, the old one stays: {e}"))?;
        let now = unix_ms();
        let listing: Vec<String> = operators
            .iter()
            .map(|o| match &o.expires {
                Some(t) => format!("{} {} until {t}", o.id, o.role),
                None => format!("{} {}", o.id, o.role),
            })
            .collect();
        let summary = format!("{} operator(s): {}", operators.len(), listing.join(", "));
        let _ = self.record_or_keep(AuditRecord::operators_changed(
            now,
            "operator list reloaded".into(),
            summary.clone(),
        ));
        let gone: Vec<ConnectionId> = self
            .conns
            .iter()
            .filter(|(_, c)| !lock(&self.verifier).is_current(&c.operator_id, now))
            .map(|(id, _)| *id)
            .collect();
        for id in gone {
            if let Some(c) = self.conns.get(&id) {
                let reason = format!("operator {:?} is no longer authorised", c.operator_id);
                let _ = c.out.try_send(Outgoing::Close(CloseCode::Policy, reason));
            }
        }
        info!("{summary}");
        Ok(summary)
    }

    fn on_hello(
        &mut self,
        conn: ConnectionId,
        hello: HelloMessage,
        nonce: crate::session::Nonce,
        out: mpsc::Sender<Outgoing>,
        queued: std::sync::Arc<AtomicUsize>,
    ) {
        let refuse = |code: &str, reason: String| {
            Counters::bump(&self.counts.hellos);
            debug!(conn, "hello refused: {reason}");
            let _ = out.try_send(Outgoing::Text(error_text(code, reason.clone())));
            let _ = out.try_send(Outgoing::Close(CloseCode::Policy, reason));
        };
        // One answer for an unknown operator, a missing or a bad
        // signature: ids are not secrets, but they are not confirmed either.
        let bytes = crate::session::hello_bytes(
            &nonce,
            &self.config.vehicle_id,
            &hello.operator_id,
            hello.last_seq,
            hello.subscribe,
        );
        // An expired or revoked key opens no session either.
        let known = {
            let verifier = lock(&self.verifier);
            verifier
                .public_key(&hello.operator_id)
                .copied()
                .filter(|_| verifier.is_current(&hello.operator_id, unix_ms()))
        };
        let key = match (&hello.signature, known.as_ref()) {
            (Some(signature), Some(key))
                if crate::session::verify(key, &bytes, signature).is_ok() =>
            {
                *key
            }
            _ => {
                return refuse(
                    "unauthenticated",
                    format!(
                        "hello not signed over this connection's challenge by an authorised operator's key for vehicle {:?}",
                        self.config.vehicle_id
                    ),
                );
            }
        };
        if self.conns.len() >= self.config.limits.max_sessions {
            return refuse(
                "busy",
                format!(
                    "{} sessions are open, the most this daemon takes",
                    self.conns.len()
                ),
            );
        }
        let last = self.queue.last_seq();
        let first_available = self.queue.first_held().unwrap_or(last + 1);
        let mut after = hello.last_seq.unwrap_or(self.queue.acked()).min(last);
        let mut skipped = None;
        if after + 1 < first_available {
            skipped = Some((after + 1, first_available - 1));
            after = first_available - 1;
        }
        if hello.subscribe
            && let Some(seq) = hello.last_seq
            && seq <= last
            && let Err(e) = self.queue.ack(seq, unix_ms())
        {
            warn!("resume ack not stored: {e}");
        }
        let welcome = Welcome {
            v: PROTOCOL_VERSION,
            operator_id: hello.operator_id.clone(),
            vehicle_id: self.config.policy.vehicle_id.clone(),
            resume_from: after + 1,
            last_seq: last,
            acked: self.queue.acked(),
            skipped,
            refused_pending: self.queue.refused_pending().map_or(0, |r| r.count),
            window: self.config.window,
            max_message_bytes: self.config.policy.max_message_bytes as u32,
            heartbeat_interval_ms: self.config.heartbeat_interval.as_millis() as u64,
        };
        let _ = out.try_send(Outgoing::Welcome(
            wire::encode(&ServerMessage::Welcome(welcome)),
            Box::new(key),
        ));
        self.conns.insert(
            conn,
            Conn {
                operator_id: hello.operator_id.clone(),
                out,
                queued,
                subscribe: hello.subscribe,
                sent: after,
                acked: after,
            },
        );
        let _ = self.inbound.blocking_send(Inbound::Connected {
            connection: conn,
            operator_id: hello.operator_id,
        });
        self.pump(conn);
    }

    fn on_ack(&mut self, conn: ConnectionId, seq: u64) {
        let Some(c) = self.conns.get_mut(&conn) else {
            return;
        };
        if seq > c.sent {
            let text = error_text(
                "protocol",
                format!(
                    "ack of seq {seq}, but this connection was sent up to {}",
                    c.sent
                ),
            );
            self.send_out(conn, Outgoing::Text(text));
            return;
        }
        c.acked = c.acked.max(seq);
        if let Err(e) = self.queue.ack(seq, unix_ms()) {
            warn!("ack not stored: {e}");
        }
        // An overflow report may have been queued by the ack.
        self.pump_all();
    }

    fn pump_all(&mut self) {
        let ids: Vec<ConnectionId> = self.conns.keys().copied().collect();
        for id in ids {
            self.pump(id);
        }
    }

    /// Sends the connection what it may have within its window.
    fn pump(&mut self, conn: ConnectionId) {
        let Some(c) = self.conns.get_mut(&conn) else {
            return;
        };
        if !c.subscribe {
            return;
        }
        let window = u64::from(self.config.window);
        let mut overflowed = false;
        for e in self.queue.events_after(c.sent) {
            if e.seq - c.acked > window {
                break;
            }
            let text = wire::encode(&ServerMessage::Event(EventMessage {
                v: PROTOCOL_VERSION,
                seq: e.seq,
                time_ms: e.time_ms,
                event: e.event.clone(),
                audit: self.audit.anchor(),
            }));
            match c.out.try_send(Outgoing::Text(text)) {
                Ok(()) => c.sent = e.seq,
                Err(mpsc::error::TrySendError::Full(_)) => {
                    overflowed = true;
                    break;
                }
                Err(mpsc::error::TrySendError::Closed(_)) => break,
            }
        }
        if overflowed {
            Counters::bump(&self.counts.overflowed);
            self.drop_conn(
                conn,
                "the outbound queue is full: the client reads too slowly".into(),
            );
        }
    }

    fn reply(&mut self, conn: ConnectionId, result: CommandResult) {
        let text = wire::encode(&ServerMessage::CommandResult(result));
        self.send_out(conn, Outgoing::Text(text));
    }

    fn reject(&mut self, conn: ConnectionId, now: u64, rejection: Rejection) {
        let code = rejection.reason.code();
        let hash = if UNSIGNED_CODES.contains(&code) {
            // Anyone can send these: counted, summarised once per interval.
            debug!("operator command rejected: {rejection}");
            Counters::bump(&self.counts.commands);
            None
        } else {
            info!("operator command rejected: {rejection}");
            match self.record(&AuditRecord::bridge_rejected(now, &rejection)) {
                Ok(h) => Some(h),
                Err(e) => {
                    warn!("audit log: {e}");
                    None
                }
            }
        };
        match rejection.claimed {
            Some(claimed) => self.reply(
                conn,
                CommandResult {
                    v: PROTOCOL_VERSION,
                    command_id: claimed.id(),
                    status: CommandStatus::Rejected,
                    stage: Stage::Bridge,
                    reason: rejection.reason.to_string(),
                    code: Some(rejection.reason.code().into()),
                    audit_hash: hash,
                },
            ),
            None => {
                let text = error_text(rejection.reason.code(), rejection.reason.to_string());
                self.send_out(conn, Outgoing::Text(text));
            }
        }
    }

    fn on_command(&mut self, conn: ConnectionId, bytes: &[u8]) {
        if !self.conns.contains_key(&conn) {
            // Its hello was refused; the connection is closing.
            return;
        }
        let now = unix_ms();
        let verified = lock(&self.verifier).verify(bytes, now);
        let command = match verified {
            Ok(c) => c,
            Err(rejection) => return self.reject(conn, now, rejection),
        };
        if is_safety(command.action()) {
            return self.on_safety_command(conn, now, command);
        }
        let claimed = |c: &VerifiedCommand| {
            Some(Box::new(ClaimedCommand {
                operator_id: c.operator_id().into(),
                counter: c.counter(),
                timestamp_ms: c.timestamp_ms(),
                action: c.action().clone(),
                rationale: c.rationale().into(),
            }))
        };
        if self.pending.len() >= self.config.max_pending_commands {
            let rejection = Rejection {
                claimed: claimed(&command),
                reason: RejectReason::Busy {
                    pending: self.pending.len(),
                },
            };
            return self.reject(conn, now, rejection);
        }
        // The bridge's audit line is the counter's durable record: one
        // fsync makes the command replay-safe and audited.
        if let Err(e) = self.record(&AuditRecord::bridge_verified(now, &command)) {
            warn!("audit log: {e}");
            let rejection = Rejection {
                claimed: claimed(&command),
                reason: RejectReason::NotPersisted(format!(
                    "the audit log could not record the command: {e}"
                )),
            };
            return self.reject(conn, now, rejection);
        }
        {
            let mut v = lock(&self.verifier);
            let next = v.state_after(&command);
            v.commit(next);
        }
        self.pending.insert(
            command.id().clone(),
            Pending {
                command: command.clone(),
                conn,
            },
        );
        let _ = self.inbound.blocking_send(Inbound::Command(command));
    }

    /// The safety lane: acted on first, recorded as soon as the disk allows.
    fn on_safety_command(&mut self, conn: ConnectionId, now: u64, command: VerifiedCommand) {
        {
            let mut v = lock(&self.verifier);
            let next = v.state_after(&command);
            v.commit(next);
        }
        let _ = self
            .inbound
            .blocking_send(Inbound::Command(command.clone()));
        self.record_safety(conn, now, command);
    }

    /// Records an abort or RTL already passed on to the executor.
    fn record_safety(&mut self, conn: ConnectionId, now: u64, command: VerifiedCommand) {
        self.pending.insert(
            command.id().clone(),
            Pending {
                command: command.clone(),
                conn,
            },
        );
        info!(command = ?command.id(), action = ?command.action(), "safety command verified");
        // Its bridge line is its counter's durable record; one the disk
        // refuses is written late, and the counter holds in memory meanwhile.
        // Its sync waits up to SAFETY_LINGER for the executor's decision, so
        // one fsync covers both lines (the command is already acted on).
        if self
            .write_or_keep(AuditRecord::bridge_verified(now, &command))
            .is_ok()
        {
            self.flush_due = Some(std::time::Instant::now() + SAFETY_LINGER);
        }
    }

    fn on_decision(&mut self, time_ms: u64, d: ExecutorDecision) -> Result<String, String> {
        let id = match &d.command_id {
            Some(id) => Some(id.clone()),
            None => self
                .pending
                .iter()
                .find(|(id, p)| {
                    id.operator_id == d.operator_id
                        && d.action
                            .as_ref()
                            .is_none_or(|a| a.name() == p.command.action().name())
                })
                .map(|(id, _)| id.clone()),
        };
        let pending = id.as_ref().and_then(|id| self.pending.remove(id));
        let record = match &pending {
            Some(p) => AuditRecord::decided(
                time_ms,
                Stage::Executor,
                &p.command,
                d.accepted,
                d.reason.clone(),
            ),
            None => AuditRecord {
                time_ms,
                kind: crate::audit::AuditKind::Command,
                stage: Some(Stage::Executor),
                accepted: Some(d.accepted),
                command_id: id.clone(),
                operator_id: Some(d.operator_id.clone()),
                counter: id.as_ref().map(|i| i.counter),
                timestamp_ms: None,
                command: d.action.clone(),
                rationale: None,
                reason: d.reason.clone(),
                code: None,
                detail: Some("no waiting command matched this decision".into()),
                late: None,
            },
        };
        let status = if d.accepted {
            CommandStatus::Accepted
        } else {
            CommandStatus::Rejected
        };
        // The decision has taken effect: keep its record if the disk
        // refuses it now, and answer the operator either way, but only
        // once its audit line and its event are on disk. The line is
        // written first and synced after the event's fsync, which has
        // then done most of its work.
        let written = self.write_or_keep(record);
        if let Some(id) = &id {
            let event = OutboundEvent::CommandResult {
                command_id: id.clone(),
                status,
                stage: Stage::Executor,
                reason: d.reason.clone(),
            };
            if let Err(e) = self.queue.publish(time_ms, event) {
                warn!("operator event not queued: {e}");
            }
        }
        let hash = written.and_then(|hash| self.flush().map(|()| hash));
        if let Some(id) = id {
            if let Some(p) = &pending {
                self.reply(
                    p.conn,
                    CommandResult {
                        v: PROTOCOL_VERSION,
                        command_id: id,
                        status,
                        stage: Stage::Executor,
                        reason: d.reason.clone(),
                        code: None,
                        audit_hash: hash.clone().ok(),
                    },
                );
            }
            self.pump_all();
        }
        hash.map_err(|e| format!("not audited yet ({e}); written when the disk allows"))
    }
}

/// What every connection task shares.
#[derive(Clone, Debug)]
struct Ctx {
    hub: HubTx,
    config: std::sync::Arc<ServerConfig>,
    verifier: SharedVerifier,
    inbound: mpsc::Sender<Inbound>,
    counts: std::sync::Arc<Counters>,
    telemetry: watch::Receiver<Option<TelemetryMessage>>,
    shutdown: watch::Receiver<bool>,
}

/// What a connection task tells the accept loop about its slot.
#[derive(Debug)]
enum SlotEvent {
    Authenticated(ConnectionId),
    Closed(ConnectionId),
}

/// A connection that has not yet authenticated; the oldest that has not
/// sent its hello is evicted when a newcomer finds every slot taken.
#[derive(Debug)]
struct Slot {
    id: ConnectionId,
    ip: std::net::IpAddr,
    evict: std::sync::Arc<tokio::sync::Notify>,
    /// Its hello is with the hub: not evicted, it is about to be decided.
    hello_sent: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

async fn accept_loop(listener: TcpListener, ctx: Ctx) {
    let mut shutdown = ctx.shutdown.clone();
    let mut tasks = JoinSet::new();
    let (slot_tx, mut slot_rx) = mpsc::unbounded_channel();
    let mut pending: VecDeque<Slot> = VecDeque::new();
    let mut next_id: ConnectionId = 1;
    let limits = ctx.config.limits.clone();
    loop {
        tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok((stream, peer)) => {
                    let _ = stream.set_nodelay(true);
                    // Unauthenticated connections are capped per address and
                    // in all; a newcomer evicts the oldest, so a flood cannot
                    // keep a ground station from connecting, only make it
                    // hurry (a hello takes one round trip).
                    let evictable = |s: &Slot| !s.hello_sent.load(Ordering::Acquire);
                    let same = pending.iter().filter(|s| s.ip == peer.ip()).count();
                    let full = if same >= limits.max_pending_per_address {
                        Some(pending.iter().position(|s| s.ip == peer.ip() && evictable(s)))
                    } else if pending.len() >= limits.max_pending_connections {
                        Some(pending.iter().position(evictable))
                    } else {
                        None
                    };
                    match full {
                        Some(Some(i)) => {
                            if let Some(slot) = pending.remove(i) {
                                slot.evict.notify_one();
                            }
                            Counters::bump(&ctx.counts.evicted);
                        }
                        Some(None) => {
                            // Every slot holds a hello being verified.
                            Counters::bump(&ctx.counts.evicted);
                            drop(stream);
                            continue;
                        }
                        None => {}
                    }
                    let evict = std::sync::Arc::new(tokio::sync::Notify::new());
                    let hello_sent = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
                    pending.push_back(Slot {
                        id: next_id,
                        ip: peer.ip(),
                        evict: evict.clone(),
                        hello_sent: hello_sent.clone(),
                    });
                    tasks.spawn(connection(stream, peer, next_id, ctx.clone(), evict, hello_sent, slot_tx.clone()));
                    next_id += 1;
                }
                Err(e) => {
                    warn!("operator link accept: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            },
            Some(event) = slot_rx.recv() => {
                let (SlotEvent::Authenticated(id) | SlotEvent::Closed(id)) = event;
                pending.retain(|s| s.id != id);
            }
            Some(_) = tasks.join_next(), if !tasks.is_empty() => {}
            _ = shutdown.changed() => break,
        }
    }
    drop(listener);
    while tasks.join_next().await.is_some() {}
}

/// The transport's own ceiling: messages between the protocol limit and
/// this get an `error` reply; beyond it the connection is closed (1009).
fn transport_limit(max_message_bytes: usize) -> usize {
    max_message_bytes.saturating_mul(4).max(64 * 1024)
}

/// Refuses a browser page from an origin not configured; clients that
/// are not browsers send no `Origin`.
fn check_origin(
    allowed: &[String],
    request: &tokio_tungstenite::tungstenite::handshake::server::Request,
) -> Result<(), String> {
    let Some(origin) = request.headers().get("origin") else {
        return Ok(());
    };
    let origin = origin.to_str().unwrap_or("(not text)");
    if allowed.iter().any(|a| a.eq_ignore_ascii_case(origin)) {
        Ok(())
    } else {
        Err(format!(
            "origin {origin:?} may not open the operator link (operator.allowed_origins)"
        ))
    }
}

/// Writes one frame, or says why not within `timeout`.
async fn write<S>(sink: &mut S, message: Message, timeout: Duration) -> Result<(), String>
where
    S: futures_util::Sink<Message, Error = WsError> + Unpin,
{
    match tokio::time::timeout(timeout, sink.send(message)).await {
        Ok(Ok(())) => Ok(()),
        Ok(Err(e)) => Err(format!("write failed: {e}")),
        Err(_) => Err(format!("write did not complete within {timeout:?}")),
    }
}

/// A token bucket: `burst` messages at once, `rate` per second on average.
#[derive(Debug)]
struct Bucket {
    tokens: f64,
    rate: f64,
    burst: f64,
    at: Instant,
}

impl Bucket {
    fn new(rate: f64, burst: u32) -> Bucket {
        Bucket {
            tokens: f64::from(burst),
            rate,
            burst: f64::from(burst),
            at: Instant::now(),
        }
    }

    fn take(&mut self) -> bool {
        let now = Instant::now();
        self.tokens = (self.tokens + (now - self.at).as_secs_f64() * self.rate).min(self.burst);
        self.at = now;
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

/// Where a connection is in its session.
#[derive(Debug)]
enum Phase {
    /// Challenge sent; the first message must be a signed hello.
    Challenged,
    /// The hello is with the hub.
    Verifying,
    /// Authenticated as this key; heartbeats and acks must be signed by it.
    Open {
        key: Box<ed25519_dalek::VerifyingKey>,
        last_n: u64,
    },
}

/// Whether a command frame asks for abort or RTL (read before the hub
/// verifies it, to choose its lane; the hub checks everything again).
fn asks_for_safety(bytes: &[u8]) -> bool {
    #[derive(serde::Deserialize)]
    struct Peek {
        action: Option<PeekAction>,
    }
    #[derive(serde::Deserialize)]
    struct PeekAction {
        kind: Option<String>,
    }
    serde_json::from_slice::<Peek>(bytes)
        .ok()
        .and_then(|p| p.action)
        .and_then(|a| a.kind)
        .is_some_and(|k| k == Action::Abort.name() || k == Action::Rtl.name())
}

/// Verifies an abort or RTL here and passes it to the executor at once,
/// then to the hub to record: it never waits behind the hub's fsyncs.
/// `false` when it does not verify (the hub then refuses it with its reason).
async fn safety_lane(ctx: &Ctx, conn: ConnectionId, bytes: &[u8]) -> bool {
    let now = unix_ms();
    let command = {
        let mut v = lock(&ctx.verifier);
        match v.verify(bytes, now) {
            Ok(c) if is_safety(c.action()) => {
                let next = v.state_after(&c);
                v.commit(next);
                c
            }
            _ => return false,
        }
    };
    // The hub learns of it first, so the executor's decision finds it waiting.
    ctx.hub.send_safety(HubMsg::SafetyVerified {
        conn,
        time_ms: now,
        command: command.clone(),
    });
    if let Err(mpsc::error::TrySendError::Full(m)) = ctx.inbound.try_send(Inbound::Command(command))
    {
        let _ = ctx.inbound.send(m).await;
    }
    true
}

async fn connection(
    stream: TcpStream,
    peer: SocketAddr,
    conn: ConnectionId,
    ctx: Ctx,
    evict: std::sync::Arc<tokio::sync::Notify>,
    hello_sent: std::sync::Arc<std::sync::atomic::AtomicBool>,
    slots: mpsc::UnboundedSender<SlotEvent>,
) {
    let mut authenticated = false;
    let reason = serve(
        stream,
        conn,
        &ctx,
        &evict,
        &hello_sent,
        &slots,
        &mut authenticated,
    )
    .await;
    let _ = slots.send(SlotEvent::Closed(conn));
    debug!(conn, %peer, %reason, "ground station disconnected");
    if authenticated {
        ctx.hub.send(HubMsg::Closed { conn, reason });
    }
}

async fn serve(
    stream: TcpStream,
    conn: ConnectionId,
    ctx: &Ctx,
    evict: &tokio::sync::Notify,
    hello_sent: &std::sync::atomic::AtomicBool,
    slots: &mpsc::UnboundedSender<SlotEvent>,
    authenticated: &mut bool,
) -> String {
    let config = &ctx.config;
    let ws = match accept(stream, ctx).await {
        Ok(ws) => ws,
        Err(reason) => return reason,
    };
    let (sink, mut source) = ws.split();
    let (out_tx, mut out_rx) = mpsc::channel(config.limits.outbound_capacity);
    let mut c = match Connection::challenge(sink, conn, ctx, out_tx, hello_sent).await {
        Ok(c) => c,
        Err(reason) => return reason,
    };
    let mut tick = tokio::time::interval(config.telemetry_interval);
    tick.set_missed_tick_behavior(MissedTickBehavior::Delay);
    let mut telemetry = ctx.telemetry.clone();
    let mut shutdown = ctx.shutdown.clone();
    telemetry.mark_changed();
    loop {
        let open = matches!(c.phase, Phase::Open { .. });
        let step = tokio::select! {
            frame = source.next() => c.on_frame(frame).await,
            out = out_rx.recv() => c.on_outgoing(out, slots, authenticated).await,
            _ = tick.tick(), if c.subscribed && open => {
                if telemetry.has_changed().unwrap_or(false) {
                    let latest = telemetry.borrow_and_update().clone();
                    c.send_telemetry(latest).await
                } else {
                    Ok(())
                }
            }
            _ = tokio::time::sleep_until(c.deadline) => Err(c.timed_out().await),
            _ = evict.notified(), if matches!(c.phase, Phase::Challenged) => {
                let reason = "too many unauthenticated connections: the oldest is closed";
                c.close(CloseCode::Again, reason).await;
                Err(reason.to_string())
            }
            _ = shutdown.changed() => {
                c.close(CloseCode::Away, "daemon shutting down").await;
                Err("daemon shutting down".to_string())
            }
        };
        if let Err(reason) = step {
            break reason;
        }
    }
}

type WsSink =
    futures_util::stream::SplitSink<tokio_tungstenite::WebSocketStream<TcpStream>, Message>;

/// The WebSocket handshake, refused with 403 for an Origin not allowed and
/// bounded by the hello timeout; the error is why the connection ended.
async fn accept(
    stream: TcpStream,
    ctx: &Ctx,
) -> Result<tokio_tungstenite::WebSocketStream<TcpStream>, String> {
    let config = &ctx.config;
    let limit = transport_limit(config.policy.max_message_bytes);
    let ws_config = WebSocketConfig::default()
        .max_message_size(Some(limit))
        .max_frame_size(Some(limit));
    let mut origin_refused = None;
    let callback = |request: &tokio_tungstenite::tungstenite::handshake::server::Request,
                    response| {
        match check_origin(&config.allowed_origins, request) {
            Ok(()) => Ok(response),
            Err(reason) => {
                origin_refused = Some(reason.clone());
                let mut refusal =
                    tokio_tungstenite::tungstenite::handshake::server::ErrorResponse::new(Some(
                        reason,
                    ));
                *refusal.status_mut() = tokio_tungstenite::tungstenite::http::StatusCode::FORBIDDEN;
                Err(refusal)
            }
        }
    };
    let handshake = tokio::time::timeout(
        config.hello_timeout,
        tokio_tungstenite::accept_hdr_async_with_config(stream, callback, Some(ws_config)),
    )
    .await;
    match handshake {
        Ok(Ok(ws)) => Ok(ws),
        Ok(Err(e)) => {
            if let Some(reason) = origin_refused {
                Counters::bump(&ctx.counts.origins);
                return Err(reason);
            }
            Counters::bump(&ctx.counts.handshakes);
            Err(format!("websocket handshake failed: {e}"))
        }
        Err(_) => {
            Counters::bump(&ctx.counts.handshakes);
            Err("websocket handshake timed out".into())
        }
    }
}

/// One operator connection after its handshake: how far it has got
/// (challenged, verifying, open), its budget and its deadline. `serve`
/// keeps what it waits on (frames, the hub's answers, ticks), so each
/// handler here has the connection to itself. A handler's `Err` is why
/// the connection ends; its close frame is already written.
struct Connection<'a> {
    conn: ConnectionId,
    ctx: &'a Ctx,
    sink: WsSink,
    nonce: crate::session::Nonce,
    phase: Phase,
    subscribed: bool,
    deadline: Instant,
    bucket: Bucket,
    /// Handed to the hub with the hello: once the hub drops it, the
    /// connection is done.
    out_tx: Option<mpsc::Sender<Outgoing>>,
    /// This connection's messages waiting in the hub's queue.
    queued: std::sync::Arc<AtomicUsize>,
    hello_sent: &'a std::sync::atomic::AtomicBool,
}

impl<'a> Connection<'a> {
    /// Sends the challenge: the vehicle's id and a fresh nonce.
    async fn challenge(
        mut sink: WsSink,
        conn: ConnectionId,
        ctx: &'a Ctx,
        out_tx: mpsc::Sender<Outgoing>,
        hello_sent: &'a std::sync::atomic::AtomicBool,
    ) -> Result<Connection<'a>, String> {
        let config = &ctx.config;
        let write_timeout = config.limits.write_timeout;
        let nonce = match crate::session::Nonce::fresh() {
            Ok(n) => n,
            Err(e) => {
                let reason = format!("no random challenge: {e}");
                let _ = write(
                    &mut sink,
                    close_frame(CloseCode::Error, &reason),
                    write_timeout,
                )
                .await;
                return Err(reason);
            }
        };
        let challenge = wire::encode(&ServerMessage::Challenge(Challenge {
            v: PROTOCOL_VERSION,
            vehicle_id: config.vehicle_id.clone(),
            nonce: nonce.to_text(),
        }));
        write(&mut sink, Message::text(challenge), write_timeout).await?;
        Ok(Connection {
            conn,
            ctx,
            sink,
            nonce,
            phase: Phase::Challenged,
            subscribed: false,
            deadline: Instant::now() + config.hello_timeout,
            bucket: Bucket::new(config.limits.message_rate, config.limits.message_burst),
            out_tx: Some(out_tx),
            queued: std::sync::Arc::new(AtomicUsize::new(0)),
            hello_sent,
        })
    }

    async fn send(&mut self, message: Message) -> Result<(), String> {
        write(
            &mut self.sink,
            message,
            self.ctx.config.limits.write_timeout,
        )
        .await
    }

    async fn close(&mut self, code: CloseCode, reason: &str) {
        let _ = self.send(close_frame(code, reason)).await;
    }

    /// An error frame; the connection stays open.
    async fn answer(&mut self, code: &str, reason: String) -> Result<(), String> {
        self.send(Message::text(error_text(code, reason))).await
    }

    /// An error frame, then a policy close: returns the reason, for `Err`.
    async fn refuse(&mut self, code: &str, reason: String) -> String {
        let _ = self.answer(code, reason.clone()).await;
        self.close(CloseCode::Policy, &reason).await;
        reason
    }

    /// Sends to the hub within this connection's share of its queue; a
    /// safety command always goes.
    fn queue_for_hub(&self, msg: HubMsg, safety: bool) -> Result<(), String> {
        let limits = &self.ctx.config.limits;
        let waiting = self.queued.fetch_add(1, Ordering::AcqRel);
        if safety {
            self.ctx.hub.send_safety(msg);
            return Ok(());
        }
        if waiting >= limits.max_queued_per_connection {
            self.queued.fetch_sub(1, Ordering::AcqRel);
            Counters::bump(&self.ctx.counts.overflowed);
            return Err(format!(
                "more than {} messages of this connection wait for the daemon",
                limits.max_queued_per_connection
            ));
        }
        self.ctx.hub.send(msg);
        Ok(())
    }

    async fn queue_or_close(&mut self, msg: HubMsg, safety: bool) -> Result<(), String> {
        if let Err(reason) = self.queue_for_hub(msg, safety) {
            self.close(CloseCode::Policy, &reason).await;
            return Err(reason);
        }
        Ok(())
    }

    /// One frame from the client: the transport's and the rate's limits,
    /// then the envelope, then what the phase makes of it.
    async fn on_frame(&mut self, frame: Option<Result<Message, WsError>>) -> Result<(), String> {
        let counts = &self.ctx.counts;
        let limit = self.ctx.config.policy.max_message_bytes;
        let frame = match frame {
            Some(Ok(f)) => f,
            Some(Err(WsError::Capacity(e))) => {
                let reason = format!(
                    "message larger than the transport limit of {} bytes: {e}",
                    transport_limit(limit)
                );
                self.close(CloseCode::Size, &reason).await;
                return Err(reason);
            }
            Some(Err(e)) => return Err(format!("websocket error: {e}")),
            None => return Err("connection closed".into()),
        };
        if !self.bucket.take() {
            Counters::bump(&counts.rate_limited);
            let limits = &self.ctx.config.limits;
            let reason = format!(
                "more than {} messages at once or {}/s on average",
                limits.message_burst, limits.message_rate
            );
            return Err(self.refuse("rate_limited", reason).await);
        }
        let open = matches!(self.phase, Phase::Open { .. });
        let text = match frame {
            Message::Text(t) => t,
            Message::Close(_) => return Err("client closed the connection".into()),
            Message::Binary(_) if open => {
                Counters::bump(&counts.messages);
                let why = "binary frames are not part of the protocol; send JSON text";
                return self.answer("protocol", why.into()).await;
            }
            Message::Binary(_) => String::new().into(),
            _ => return Ok(()),
        };
        let bytes = text.as_bytes();
        let kind = match wire::peek_envelope(bytes, limit) {
            Ok(k) => k,
            Err(e) if !open => {
                Counters::bump(&counts.unauthenticated);
                let reason = format!("the first message must be a signed hello ({e})");
                return Err(self.refuse("unauthenticated", reason).await);
            }
            Err(e) => {
                Counters::bump(&counts.messages);
                return self.answer(e.code(), e.to_string()).await;
            }
        };
        match self.phase {
            Phase::Challenged => self.on_hello(&kind, bytes).await?,
            // Nothing counts before the welcome.
            Phase::Verifying => Counters::bump(&counts.unauthenticated),
            Phase::Open { .. } => self.on_session_message(&kind, bytes).await?,
        }
        Ok(())
    }

    /// The first message: a hello, handed to the hub to verify.
    async fn on_hello(&mut self, kind: &str, bytes: &[u8]) -> Result<(), String> {
        let hello = match (kind, wire::parse_client_message(bytes)) {
            ("hello", Ok(ClientMessage::Hello(h))) => h,
            (_, parsed) => {
                Counters::bump(&self.ctx.counts.unauthenticated);
                let reason = match parsed {
                    Err(e) => format!("the first message must be a signed hello ({e})"),
                    Ok(_) => format!("the first message must be a signed hello, not {kind:?}"),
                };
                return Err(self.refuse("unauthenticated", reason).await);
            }
        };
        self.subscribed = hello.subscribe;
        let Some(out) = self.out_tx.take() else {
            return Err("hello twice".into());
        };
        self.hello_sent.store(true, Ordering::Release);
        self.ctx.hub.send(HubMsg::Hello {
            conn: self.conn,
            hello,
            nonce: self.nonce,
            out,
            queued: self.queued.clone(),
        });
        self.phase = Phase::Verifying;
        Ok(())
    }

    /// A message of an open session: a command (abort and RTL by their
    /// own lane), or a heartbeat or ack signed for this session.
    async fn on_session_message(&mut self, kind: &str, bytes: &[u8]) -> Result<(), String> {
        let counts = &self.ctx.counts;
        if kind == "command" {
            let safety = asks_for_safety(bytes);
            if safety && safety_lane(self.ctx, self.conn, bytes).await {
                return Ok(());
            }
            let msg = HubMsg::Command {
                conn: self.conn,
                bytes: bytes.to_vec(),
            };
            return self.queue_or_close(msg, safety).await;
        }
        let message = match wire::parse_client_message(bytes) {
            Ok(m) => m,
            Err(e) => {
                Counters::bump(&counts.messages);
                return self.answer(e.code(), e.to_string()).await;
            }
        };
        let (n, signature, ack) = match &message {
            ClientMessage::Heartbeat(h) => (h.n, &h.signature, None),
            ClientMessage::Ack(a) => (a.n, &a.signature, Some(a.seq)),
            ClientMessage::Hello(_) => {
                Counters::bump(&counts.messages);
                let why = "hello was already received on this connection";
                return self.answer("protocol", why.into()).await;
            }
            ClientMessage::Command(_) => unreachable!("commands are forwarded above"),
        };
        let Phase::Open { key, last_n } = &self.phase else {
            unreachable!("session messages are read once the session is open")
        };
        let last = *last_n;
        let checked = if n <= last {
            Err(format!("message number {n} is not above {last}"))
        } else {
            crate::session::verify(
                key,
                &crate::session::beat_bytes(&self.nonce, n, ack),
                signature,
            )
        };
        if let Err(why) = checked {
            // Only an attacker on the path sends these.
            Counters::bump(&counts.session_signatures);
            let reason = format!("unsigned or replayed session message: {why}");
            return Err(self.refuse("unauthenticated", reason).await);
        }
        if let Phase::Open { last_n, .. } = &mut self.phase {
            *last_n = n;
        }
        let msg = match ack {
            None => HubMsg::Heartbeat { conn: self.conn },
            Some(seq) => HubMsg::Ack {
                conn: self.conn,
                seq,
            },
        };
        self.queue_or_close(msg, false).await?;
        // Only a message signed for the session keeps it from going idle.
        self.deadline = Instant::now() + self.ctx.config.idle_timeout;
        Ok(())
    }

    /// What the hub sends this connection: frames, the welcome that opens
    /// the session, or a close.
    async fn on_outgoing(
        &mut self,
        out: Option<Outgoing>,
        slots: &mpsc::UnboundedSender<SlotEvent>,
        authenticated: &mut bool,
    ) -> Result<(), String> {
        let Some(out) = out else {
            return Err(
                "closed by the daemon: the client did not keep up with what it was sent".into(),
            );
        };
        match out {
            Outgoing::Text(t) => {
                if let Err(e) = self.send(Message::text(t)).await {
                    Counters::bump(&self.ctx.counts.write_timeouts);
                    return Err(e);
                }
            }
            Outgoing::Welcome(t, key) => {
                self.send(Message::text(t)).await?;
                self.phase = Phase::Open { key, last_n: 0 };
                *authenticated = true;
                let _ = slots.send(SlotEvent::Authenticated(self.conn));
                self.deadline = Instant::now() + self.ctx.config.idle_timeout;
            }
            Outgoing::Close(code, reason) => {
                self.close(code, &reason).await;
                return Err(reason);
            }
        }
        Ok(())
    }

    async fn send_telemetry(&mut self, latest: Option<TelemetryMessage>) -> Result<(), String> {
        let Some(t) = latest else { return Ok(()) };
        let frame = Message::text(wire::encode(&ServerMessage::Telemetry(t)));
        if let Err(e) = self.send(frame).await {
            Counters::bump(&self.ctx.counts.write_timeouts);
            return Err(e);
        }
        Ok(())
    }

    /// The hello or idle deadline passed: closes, and says which.
    async fn timed_out(&mut self) -> String {
        let config = &self.ctx.config;
        let reason = if matches!(self.phase, Phase::Open { .. }) {
            format!("nothing received for {:?}", config.idle_timeout)
        } else {
            Counters::bump(&self.ctx.counts.handshakes);
            format!("no signed hello within {:?}", config.hello_timeout)
        };
        self.close(CloseCode::Policy, &reason).await;
        reason
    }
}

fn close_frame(code: CloseCode, reason: &str) -> Message {
    Message::Close(Some(CloseFrame {
        code,
        reason: reason.chars().take(120).collect::<String>().into(),
    }))
}
