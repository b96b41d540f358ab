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
//! Safety commands have a lane of their own. A verified `abort` or `rtl`
//! is never refused as `busy`, `not_persisted` or `not_audited`: its
//! counter is raised in memory (a replay is refused from that instant),
//! it goes to [`Inbound`] first, and then its counter and audit line are
//! written. What the disk refuses is kept in memory, retried every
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
use std::sync::mpsc as std_mpsc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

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
    self, Ack, ClientMessage, CommandResult, ErrorMessage, EventMessage, FrameError, Hello,
    PROTOCOL_VERSION, ServerMessage, TelemetryMessage, Welcome,
};

/// Unix time in milliseconds; the server's only clock.
pub fn unix_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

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
        std::fs::create_dir_all(&dir).map_err(state_err)?;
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
                return Err(StartError::Locked { path: dir.clone() });
            }
            tokio::time::sleep(LOCK_RETRY).await;
        }

        let now = unix_ms();
        let mut alerts = Vec::new();
        let replay_store = ReplayStore::with_disk(dir.join("replay.json"), config.disk.clone());
        let (replay, replay_recovery) = replay_store.load_or_quarantine(now)?;
        if let Some(r) = replay_recovery {
            alerts.push((
                Severity::Critical,
                "state_file",
                replay_alert(replay_store.path(), &r),
            ));
        }
        let verifier = Verifier::new(&config.operators, config.policy.clone(), replay)?;
        let (audit, recovery) = AuditLog::open_segmented(
            &dir.join("audit.jsonl"),
            now,
            config.disk.clone(),
            config.audit_segment_bytes,
        )?;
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
        let (telemetry_tx, telemetry_rx) = watch::channel(None);
        let (shutdown_tx, shutdown_rx) = watch::channel(false);
        let (hub_done_tx, hub_done_rx) = oneshot::channel();

        let hub = Hub {
            config: config.clone(),
            verifier,
            replay_store,
            audit,
            queue,
            conns: BTreeMap::new(),
            pending: BTreeMap::new(),
            inbound: inbound_tx,
            late: VecDeque::new(),
            replay_dirty: false,
            _lock: lock,
        };
        std::thread::Builder::new()
            .name("operator-hub".into())
            .spawn(move || {
                hub.run(hub_rx);
                let _ = hub_done_tx.send(());
            })
            .map_err(state_err)?;

        let accept = tokio::spawn(accept_loop(
            listener,
            hub_tx.clone(),
            config,
            telemetry_rx,
            shutdown_rx,
        ));
        let handle = OperatorHandle {
            hub: hub_tx,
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

/// What a connection task is told to write.
#[derive(Debug)]
enum Outgoing {
    Text(String),
    /// The welcome: the session is open from here on.
    Welcome(String),
    Close(CloseCode, String),
}

#[derive(Debug)]
enum HubMsg {
    Hello {
        conn: ConnectionId,
        hello: Hello,
        out: mpsc::UnboundedSender<Outgoing>,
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
    Shutdown,
}

struct Conn {
    operator_id: String,
    out: mpsc::UnboundedSender<Outgoing>,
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
    verifier: Verifier,
    replay_store: ReplayStore,
    audit: AuditLog,
    queue: EventQueue,
    conns: BTreeMap<ConnectionId, Conn>,
    pending: BTreeMap<CommandId, Pending>,
    inbound: mpsc::Sender<Inbound>,
    /// Audit records the disk refused, oldest first, with the first error.
    late: VecDeque<(AuditRecord, String)>,
    /// The verifier's counters are ahead of `replay.json`.
    replay_dirty: bool,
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
    fn run(mut self, rx: std_mpsc::Receiver<HubMsg>) {
        loop {
            let msg = if self.late.is_empty() && !self.replay_dirty {
                match rx.recv() {
                    Ok(m) => m,
                    Err(_) => break,
                }
            } else {
                match rx.recv_timeout(RETRY_DISK) {
                    Ok(m) => m,
                    Err(std_mpsc::RecvTimeoutError::Timeout) => {
                        self.catch_up();
                        continue;
                    }
                    Err(std_mpsc::RecvTimeoutError::Disconnected) => break,
                }
            };
            match msg {
                HubMsg::Hello { conn, hello, out } => self.on_hello(conn, hello, out),
                HubMsg::Heartbeat { conn } => {
                    if let Some(c) = self.conns.get(&conn) {
                        let operator_id = c.operator_id.clone();
                        if self
                            .inbound
                            .try_send(Inbound::Heartbeat { operator_id })
                            .is_err()
                        {
                            debug!("inbound channel full: heartbeat dropped");
                        }
                    }
                }
                HubMsg::Ack { conn, seq } => self.on_ack(conn, seq),
                HubMsg::Command { conn, bytes } => self.on_command(conn, &bytes),
                HubMsg::Closed { conn, reason } => {
                    if let Some(c) = self.conns.remove(&conn) {
                        let _ = self.inbound.blocking_send(Inbound::Disconnected {
                            connection: conn,
                            operator_id: c.operator_id,
                            reason,
                        });
                    }
                }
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
                HubMsg::Shutdown => {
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
            }
        }
    }

    /// Writes what the disk refused before, oldest first; stops at the
    /// first failure.
    fn catch_up(&mut self) {
        if self.replay_dirty && self.replay_store.save(self.verifier.replay_state()).is_ok() {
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
        self.audit.append(record)
    }

    /// Appends `record`, or keeps it to write when the disk allows.
    fn record_or_keep(&mut self, record: AuditRecord) -> Result<String, String> {
        match self.record(&record) {
            Ok(hash) => Ok(hash),
            Err(e) => {
                // Behind a record the disk refused, this one waits for the
                // same reason.
                let error = match (&e, self.late.front()) {
                    (AuditError::Backlog(_), Some((_, first))) => first.clone(),
                    _ => e.to_string(),
                };
                tracing::error!(
                    "audit log: {error}; the record is kept in memory and written when the disk allows"
                );
                self.late.push_back((record, error.clone()));
                Err(error)
            }
        }
    }

    fn on_replace_operators(
        &mut self,
        operators: Vec<crate::keys::AuthorizedOperator>,
    ) -> Result<String, String> {
        self.verifier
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
            .filter(|(_, c)| !self.verifier.is_current(&c.operator_id, now))
            .map(|(id, _)| *id)
            .collect();
        for id in gone {
            if let Some(c) = self.conns.get(&id) {
                let reason = format!("operator {:?} is no longer authorised", c.operator_id);
                let _ = c.out.send(Outgoing::Close(CloseCode::Policy, reason));
            }
        }
        info!("{summary}");
        Ok(summary)
    }

    fn on_hello(&mut self, conn: ConnectionId, hello: Hello, out: mpsc::UnboundedSender<Outgoing>) {
        if !self.verifier.is_current(&hello.operator_id, unix_ms()) {
            let reason = format!("operator {:?} is not authorised", hello.operator_id);
            let _ = out.send(Outgoing::Text(error_text(
                "unknown_operator",
                reason.clone(),
            )));
            let _ = out.send(Outgoing::Close(CloseCode::Policy, reason));
            return;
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
        let _ = out.send(Outgoing::Welcome(wire::encode(&ServerMessage::Welcome(
            welcome,
        ))));
        self.conns.insert(
            conn,
            Conn {
                operator_id: hello.operator_id.clone(),
                out,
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
            let _ = c.out.send(Outgoing::Text(error_text(
                "protocol",
                format!(
                    "ack of seq {seq}, but this connection was sent up to {}",
                    c.sent
                ),
            )));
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
            if c.out.send(Outgoing::Text(text)).is_err() {
                break;
            }
            c.sent = e.seq;
        }
    }

    fn reply(&self, conn: ConnectionId, result: CommandResult) {
        if let Some(c) = self.conns.get(&conn) {
            let _ = c
                .out
                .send(Outgoing::Text(wire::encode(&ServerMessage::CommandResult(
                    result,
                ))));
        }
    }

    fn reject(&mut self, conn: ConnectionId, now: u64, rejection: Rejection) {
        info!("operator command rejected: {rejection}");
        let hash = match self.record(&AuditRecord::bridge_rejected(now, &rejection)) {
            Ok(h) => Some(h),
            Err(e) => {
                warn!("audit log: {e}");
                None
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
                if let Some(c) = self.conns.get(&conn) {
                    let _ = c.out.send(Outgoing::Text(error_text(
                        rejection.reason.code(),
                        rejection.reason.to_string(),
                    )));
                }
            }
        }
    }

    fn on_command(&mut self, conn: ConnectionId, bytes: &[u8]) {
        if !self.conns.contains_key(&conn) {
            // Its hello was refused; the connection is closing.
            return;
        }
        let now = unix_ms();
        let command = match self.verifier.verify(bytes, now) {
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
        let next = self.verifier.state_after(&command);
        if let Err(e) = self.replay_store.save(&next) {
            let rejection = Rejection {
                claimed: claimed(&command),
                reason: RejectReason::NotPersisted(e.to_string()),
            };
            return self.reject(conn, now, rejection);
        }
        self.verifier.commit(next);
        self.replay_dirty = false;
        if let Err(e) = self.record(&AuditRecord::bridge_verified(now, &command)) {
            // Not recorded, so not acted on; the counter stays used.
            warn!("audit log: {e}");
            self.reply(
                conn,
                CommandResult {
                    v: PROTOCOL_VERSION,
                    command_id: command.id().clone(),
                    status: CommandStatus::Rejected,
                    stage: Stage::Bridge,
                    reason: format!("the audit log could not record the command: {e}"),
                    code: Some("not_audited".into()),
                    audit_hash: None,
                },
            );
            return;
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
        let next = self.verifier.state_after(&command);
        self.verifier.commit(next);
        self.pending.insert(
            command.id().clone(),
            Pending {
                command: command.clone(),
                conn,
            },
        );
        info!(command = ?command.id(), action = ?command.action(), "safety command verified");
        let _ = self
            .inbound
            .blocking_send(Inbound::Command(command.clone()));
        match self.replay_store.save(self.verifier.replay_state()) {
            Ok(()) => self.replay_dirty = false,
            Err(e) => {
                tracing::error!(
                    "{e}; the safety command goes on, the counter is written when the disk allows"
                );
                self.replay_dirty = true;
            }
        }
        let _ = self.record_or_keep(AuditRecord::bridge_verified(now, &command));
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
        // The decision has taken effect: keep its record if the disk
        // refuses it now, and answer the operator either way.
        let hash = self.record_or_keep(record);
        let status = if d.accepted {
            CommandStatus::Accepted
        } else {
            CommandStatus::Rejected
        };
        if let Some(id) = id {
            if let Some(p) = &pending {
                self.reply(
                    p.conn,
                    CommandResult {
                        v: PROTOCOL_VERSION,
                        command_id: id.clone(),
                        status,
                        stage: Stage::Executor,
                        reason: d.reason.clone(),
                        code: None,
                        audit_hash: hash.clone().ok(),
                    },
                );
            }
            let event = OutboundEvent::CommandResult {
                command_id: id,
                status,
                stage: Stage::Executor,
                reason: d.reason,
            };
            if let Err(e) = self.queue.publish(time_ms, event) {
                warn!("operator event not queued: {e}");
            }
            self.pump_all();
        }
        hash.map_err(|e| format!("not audited yet ({e}); written when the disk allows"))
    }
}

async fn accept_loop(
    listener: TcpListener,
    hub: std_mpsc::Sender<HubMsg>,
    config: ServerConfig,
    telemetry: watch::Receiver<Option<TelemetryMessage>>,
    mut shutdown: watch::Receiver<bool>,
) {
    let mut tasks = JoinSet::new();
    let mut next_id: ConnectionId = 1;
    loop {
        tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok((stream, peer)) => {
                    let _ = stream.set_nodelay(true);
                    debug!(%peer, conn = next_id, "ground station connected");
                    tasks.spawn(connection(
                        stream,
                        next_id,
                        hub.clone(),
                        config.clone(),
                        telemetry.clone(),
                        shutdown.clone(),
                    ));
                    next_id += 1;
                }
                Err(e) => {
                    warn!("operator link accept: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            },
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

async fn connection(
    stream: TcpStream,
    conn: ConnectionId,
    hub: std_mpsc::Sender<HubMsg>,
    config: ServerConfig,
    mut telemetry: watch::Receiver<Option<TelemetryMessage>>,
    mut shutdown: watch::Receiver<bool>,
) {
    let limit = config.policy.max_message_bytes;
    let ws_config = WebSocketConfig::default()
        .max_message_size(Some(transport_limit(limit)))
        .max_frame_size(Some(transport_limit(limit)));
    let ws = match tokio::time::timeout(
        config.hello_timeout,
        tokio_tungstenite::accept_async_with_config(stream, Some(ws_config)),
    )
    .await
    {
        Ok(Ok(ws)) => ws,
        Ok(Err(e)) => return debug!(conn, "websocket handshake failed: {e}"),
        Err(_) => return debug!(conn, "websocket handshake timed out"),
    };
    let (mut sink, mut source) = ws.split();
    let (out_tx, mut out_rx) = mpsc::unbounded_channel();
    let mut said_hello = false;
    let mut open = false;
    let mut subscribed = false;
    let mut deadline = Instant::now() + config.hello_timeout;
    let mut tick = tokio::time::interval(config.telemetry_interval);
    tick.set_missed_tick_behavior(MissedTickBehavior::Delay);
    telemetry.mark_changed();

    let close = |code: CloseCode, reason: String| {
        Message::Close(Some(CloseFrame {
            code,
            reason: reason.chars().take(120).collect::<String>().into(),
        }))
    };
    let reason: String = loop {
        tokio::select! {
            frame = source.next() => {
                let frame = match frame {
                    Some(Ok(f)) => f,
                    Some(Err(WsError::Capacity(e))) => {
                        let reason = format!("message larger than the transport limit of {} bytes: {e}", transport_limit(limit));
                        let _ = sink.send(close(CloseCode::Size, reason.clone())).await;
                        break reason;
                    }
                    Some(Err(e)) => break format!("websocket error: {e}"),
                    None => break "connection closed".into(),
                };
                if open {
                    deadline = Instant::now() + config.idle_timeout;
                }
                let text = match frame {
                    Message::Text(t) => t,
                    Message::Close(_) => break "client closed the connection".into(),
                    Message::Binary(_) => {
                        let _ = sink.send(Message::text(error_text("protocol", "binary frames are not part of the protocol; send JSON text".into()))).await;
                        continue;
                    }
                    _ => continue,
                };
                let bytes = text.as_bytes();
                let kind = match wire::peek_envelope(bytes, limit) {
                    Ok(k) => k,
                    Err(e) => {
                        let _ = sink.send(Message::text(error_text(e.code(), e.to_string()))).await;
                        continue;
                    }
                };
                if kind == "command" {
                    if !said_hello {
                        let _ = sink.send(Message::text(error_text("protocol", "say hello first".into()))).await;
                        continue;
                    }
                    let _ = hub.send(HubMsg::Command { conn, bytes: bytes.to_vec() });
                    continue;
                }
                let message = match wire::parse_client_message(bytes) {
                    Ok(m) => m,
                    Err(e) => {
                        let _ = sink.send(Message::text(error_text(e.code(), e.to_string()))).await;
                        continue;
                    }
                };
                match message {
                    ClientMessage::Hello(hello) if !said_hello => {
                        if let Err(reason) = crate::command::validate_operator_id(&hello.operator_id) {
                            let e = FrameError::Malformed(format!("operator_id: {reason}"));
                            let _ = sink.send(Message::text(error_text(e.code(), e.to_string()))).await;
                            continue;
                        }
                        said_hello = true;
                        subscribed = hello.subscribe;
                        let _ = hub.send(HubMsg::Hello { conn, hello, out: out_tx.clone() });
                    }
                    ClientMessage::Hello(_) => {
                        let _ = sink.send(Message::text(error_text("protocol", "hello was already received on this connection".into()))).await;
                    }
                    _ if !said_hello => {
                        let _ = sink.send(Message::text(error_text("protocol", "say hello first".into()))).await;
                    }
                    ClientMessage::Heartbeat(_) => {
                        let _ = hub.send(HubMsg::Heartbeat { conn });
                    }
                    ClientMessage::Ack(Ack { seq, .. }) => {
                        let _ = hub.send(HubMsg::Ack { conn, seq });
                    }
                    ClientMessage::Command(_) => unreachable!("commands are forwarded above"),
                }
            }
            out = out_rx.recv() => {
                let Some(out) = out else { break "server stopped".into() };
                match out {
                    Outgoing::Text(t) => {
                        if let Err(e) = sink.send(Message::text(t)).await {
                            break format!("write failed: {e}");
                        }
                    }
                    Outgoing::Welcome(t) => {
                        if let Err(e) = sink.send(Message::text(t)).await {
                            break format!("write failed: {e}");
                        }
                        open = true;
                        deadline = Instant::now() + config.idle_timeout;
                    }
                    Outgoing::Close(code, reason) => {
                        let _ = sink.send(close(code, reason.clone())).await;
                        break reason;
                    }
                }
            }
            _ = tick.tick(), if open && subscribed => {
                if telemetry.has_changed().unwrap_or(false) {
                    let latest = telemetry.borrow_and_update().clone();
                    if let Some(t) = latest
                        && let Err(e) = sink.send(Message::text(wire::encode(&ServerMessage::Telemetry(t)))).await
                    {
                        break format!("write failed: {e}");
                    }
                }
            }
            _ = tokio::time::sleep_until(deadline) => {
                let reason = if open {
                    format!("nothing received for {:?}", config.idle_timeout)
                } else {
                    format!("no hello within {:?}", config.hello_timeout)
                };
                let _ = sink.send(close(CloseCode::Policy, reason.clone())).await;
                break reason;
            }
            _ = shutdown.changed() => {
                let _ = sink.send(close(CloseCode::Away, "daemon shutting down".into())).await;
                break "daemon shutting down".into();
            }
        }
    };
    debug!(conn, %reason, "ground station disconnected");
    let _ = hub.send(HubMsg::Closed { conn, reason });
}
