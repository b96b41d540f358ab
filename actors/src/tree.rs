//! The daemon's supervision tree: one root supervisor and its children.
//!
//! Children: the executor, the MAVLink link, the health aggregator, the
//! telemetry stream and the operator bridge (the mission client and the
//! scan controller take their places in [`Child`] in the next step). Each
//! child is meant to run for the daemon's life, so when one fails (a panic,
//! an error) or stops, the root asks `mxd_core::restart` what to do: start
//! it again with its arguments after a growing backoff, or, after too many
//! restarts in the window, escalate (leave it down, pin its health red,
//! alert the operator). The policy is that one pure function; this file
//! only carries it out. Why our own supervisor and not `ractor-supervisor`:
//! `docs/architecture.md` § Supervision.
//!
//! What survives a restart: children reach each other through [`Peers`],
//! which the root updates, so nobody holds a dead address. The executor's
//! flight state lives in the executor alone and is untouched when another
//! child restarts. A link restart pauses it (`AutopilotLinkLost`; it
//! resumes on the new link's first heartbeat); an executor restart starts
//! a fresh machine that adopts the flight from the vehicle (never re-arms).
//! Events that must not be lost travel on unbounded channels the tree owns
//! (the executor's notices, the operator's outbound events), never on
//! ractor's lossy `OutputPort`.

use std::collections::{BTreeMap, HashMap};
use std::net::SocketAddr;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use mxd_core::executor::{Alert, AlertKind, AlertSeverity, Command, Event, Executor};
use mxd_core::health::Component;
use mxd_core::restart::{ChildExit, RestartDecision, RestartPolicy, RestartState};
use mxd_core::time::MonoTime;
use mxd_link::{ConnectionSpec, LinkConfig, LinkHandle};
use mxd_operator::ServerConfig;
use mxd_operator::events::Severity;
use ractor::{Actor, ActorCell, ActorId, ActorProcessingErr, ActorRef, SupervisionEvent, call_t};
use tokio::sync::mpsc;

use crate::clock::ShellClock;
use crate::executor::{ExecutorActor, ExecutorArgs, ExecutorMsg, FlightNotice, LinkRef};
use crate::health::{ChildRestarts, HealthActor, HealthArgs, HealthMsg};
use crate::link::{LinkActor, LinkArgs, LinkMsg};
use crate::operator::{BridgeEvent, BridgeEvents, OperatorActor, OperatorArgs, OperatorMsg};
use crate::services::FlightServices;
use crate::telemetry::{TelemetryActor, TelemetryMsg};

/// The root's children.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Child {
    Executor,
    MavlinkLink,
    HealthAggregator,
    TelemetryStream,
    OperatorBridge,
    // Places left for the next issue: MissionClient, ScanController.
}

impl Child {
    pub fn component(self) -> Component {
        match self {
            Child::Executor => Component::Executor,
            Child::MavlinkLink => Component::MavlinkLink,
            Child::HealthAggregator => Component::HealthAggregator,
            Child::TelemetryStream => Component::TelemetryStream,
            Child::OperatorBridge => Component::OperatorBridge,
        }
    }

    pub fn name(self) -> &'static str {
        self.component().name()
    }
}

/// Builds a fresh executor (at start, and when the executor restarts: the
/// new one adopts whatever the vehicle is doing).
pub type ExecutorFactory = Arc<dyn Fn(MonoTime) -> Executor + Send + Sync>;

/// The health aggregator's settings.
#[derive(Clone, Debug)]
pub struct HealthSpec {
    /// `/health` and `/metrics`; `None`: no HTTP server.
    pub listen: Option<SocketAddr>,
    /// How often every child is asked for its health.
    pub poll: Duration,
    /// A child silent this long is yellow, twice this long red.
    pub deadline: Duration,
}

impl Default for HealthSpec {
    fn default() -> Self {
        HealthSpec {
            listen: None,
            poll: Duration::from_secs(1),
            deadline: Duration::from_secs(3),
        }
    }
}

/// Everything the tree needs; kept by the root so a child restarted gets
/// its arguments again.
pub struct TreeSpec {
    pub connection: ConnectionSpec,
    pub link: LinkConfig,
    pub executor: ExecutorFactory,
    pub services: Arc<dyn FlightServices>,
    pub clock: ShellClock,
    pub tick: Duration,
    pub restart: RestartPolicy,
    pub health: HealthSpec,
    /// The operator link; `None` runs without one (the BIT then fails on
    /// the operator link item, so the daemon never arms by itself).
    pub operator: Option<ServerConfig>,
    /// The overlay's rate over the operator link.
    pub overlay_rate_hz: f64,
    /// Set by the operator bridge while a ground station is connected; the
    /// services read it for the BIT.
    pub operator_link_up: Arc<AtomicBool>,
}

impl std::fmt::Debug for TreeSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TreeSpec")
            .field("connection", &self.connection)
            .field("restart", &self.restart)
            .finish_non_exhaustive()
    }
}

#[derive(Debug, Default)]
struct Refs {
    executor: Option<ActorRef<ExecutorMsg>>,
    link: Option<ActorRef<LinkMsg>>,
    link_handle: Option<LinkHandle>,
    health: Option<ActorRef<HealthMsg>>,
    telemetry: Option<ActorRef<TelemetryMsg>>,
    operator: Option<ActorRef<OperatorMsg>>,
    health_addr: Option<SocketAddr>,
}

/// The children's current addresses, and what they share. Cheap to clone;
/// the root updates it when a child (re)starts or ends.
#[derive(Clone, Debug)]
pub struct Peers {
    refs: Arc<Mutex<Refs>>,
    /// The executor's way to the link, swapped on a link restart.
    pub link_ref: LinkRef,
    /// Set while a ground station is connected (a BIT fact).
    pub operator_link_up: Arc<AtomicBool>,
    events: Option<mpsc::UnboundedSender<BridgeEvent>>,
    restarts: Arc<Mutex<BTreeMap<String, ChildRestarts>>>,
}

impl Peers {
    fn refs(&self) -> std::sync::MutexGuard<'_, Refs> {
        self.refs.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub fn executor(&self) -> Option<ActorRef<ExecutorMsg>> {
        self.refs().executor.clone()
    }

    pub fn link(&self) -> Option<ActorRef<LinkMsg>> {
        self.refs().link.clone()
    }

    pub fn link_handle(&self) -> Option<LinkHandle> {
        self.refs().link_handle.clone()
    }

    pub fn health(&self) -> Option<ActorRef<HealthMsg>> {
        self.refs().health.clone()
    }

    pub fn telemetry(&self) -> Option<ActorRef<TelemetryMsg>> {
        self.refs().telemetry.clone()
    }

    pub fn operator(&self) -> Option<ActorRef<OperatorMsg>> {
        self.refs().operator.clone()
    }

    /// Where `/health` and `/metrics` are served, once they are.
    pub fn health_addr(&self) -> Option<SocketAddr> {
        self.refs().health_addr
    }

    pub(crate) fn set_health_addr(&self, addr: Option<SocketAddr>) {
        self.refs().health_addr = addr;
    }

    /// Queues an event for the ground station (a no-op without an
    /// operator link).
    pub fn tell_operator(&self, event: BridgeEvent) {
        if let Some(events) = &self.events {
            let _ = events.send(event);
        }
    }

    /// Restarts per child so far.
    pub fn restarts(&self) -> BTreeMap<String, ChildRestarts> {
        self.restarts
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    fn count_restart(&self, child: Child, escalated: bool) {
        let mut r = self.restarts.lock().unwrap_or_else(|p| p.into_inner());
        let entry = r.entry(child.name().to_string()).or_default();
        if escalated {
            entry.escalated = true;
        } else {
            entry.restarts += 1;
        }
    }
}

/// Messages the root accepts.
#[derive(Debug)]
pub enum TreeMsg {
    /// A backoff ended: start this child again.
    Restart(Child),
    /// Stop every child in order (executor, link, telemetry, health, then
    /// the operator bridge, so the last events reach its queue), then the
    /// root.
    Shutdown(ractor::RpcReplyPort<()>),
}

/// A running tree.
#[derive(Debug)]
pub struct Tree {
    pub root: ActorRef<TreeMsg>,
    pub peers: Peers,
    /// Every command the executor produced, in order, and the root's
    /// restart and escalation alerts.
    pub notices: mpsc::UnboundedReceiver<FlightNotice>,
    join: ractor::concurrency::JoinHandle<()>,
}

#[derive(Debug, thiserror::Error)]
pub enum TreeStartError {
    #[error("starting the supervision tree: {0}")]
    Spawn(#[from] ractor::SpawnErr),
    #[error("the supervision tree stopped during start")]
    Stopped,
}

impl Tree {
    /// Starts the root and every child; fails with the first child's reason
    /// if one cannot start (a bad connection string, a busy port).
    pub async fn start(spec: TreeSpec) -> Result<Tree, TreeStartError> {
        let (out_tx, notices) = mpsc::unbounded_channel();
        let (events_tx, events_rx) = mpsc::unbounded_channel();
        let with_operator = spec.operator.is_some();
        let peers = Peers {
            refs: Arc::default(),
            link_ref: LinkRef::default(),
            operator_link_up: Arc::clone(&spec.operator_link_up),
            events: with_operator.then_some(events_tx),
            restarts: Arc::default(),
        };
        let (ready_tx, ready_rx) = tokio::sync::oneshot::channel();
        let args = RootArgs {
            spec,
            peers: peers.clone(),
            out: out_tx,
            events: Arc::new(tokio::sync::Mutex::new(events_rx)),
            ready: ready_tx,
        };
        let (root, join) = Actor::spawn(None, Root, args).await?;
        ready_rx.await.map_err(|_| TreeStartError::Stopped)?;
        Ok(Tree {
            root,
            peers,
            notices,
            join,
        })
    }

    /// Stops every child in order and waits for the root.
    pub async fn stop(self) {
        let _ = call_t!(self.root, TreeMsg::Shutdown, 15_000);
        self.root.stop(Some("shutdown".into()));
        let _ = self.join.await;
    }

    /// Whether the root is still running.
    pub fn is_running(&self) -> bool {
        !self.join.is_finished()
    }
}

struct RootArgs {
    spec: TreeSpec,
    peers: Peers,
    out: mpsc::UnboundedSender<FlightNotice>,
    events: BridgeEvents,
    ready: tokio::sync::oneshot::Sender<()>,
}

struct Root;

struct RootState {
    spec: TreeSpec,
    peers: Peers,
    out: mpsc::UnboundedSender<FlightNotice>,
    events: BridgeEvents,
    /// The executor's notices go here; a fan-out task forwards them.
    notices: mpsc::UnboundedSender<FlightNotice>,
    fanout: tokio::task::JoinHandle<()>,
    running: HashMap<ActorId, Child>,
    history: BTreeMap<Child, RestartState>,
    stopping: bool,
}

impl Drop for RootState {
    fn drop(&mut self) {
        self.fanout.abort();
    }
}

impl Actor for Root {
    type Msg = TreeMsg;
    type State = RootState;
    type Arguments = RootArgs;

    async fn pre_start(
        &self,
        myself: ActorRef<TreeMsg>,
        args: RootArgs,
    ) -> Result<RootState, ActorProcessingErr> {
        let (notices, notices_rx) = mpsc::unbounded_channel();
        let fanout = tokio::spawn(fan_out(notices_rx, args.out.clone(), args.peers.clone()));
        let mut state = RootState {
            spec: args.spec,
            peers: args.peers,
            out: args.out,
            events: args.events,
            notices,
            fanout,
            running: HashMap::new(),
            history: BTreeMap::new(),
            stopping: false,
        };
        let mut order = vec![
            Child::TelemetryStream,
            Child::MavlinkLink,
            Child::Executor,
            Child::HealthAggregator,
        ];
        if state.spec.operator.is_some() {
            order.push(Child::OperatorBridge);
        }
        for child in order {
            if let Err(e) = state.start(&myself, child, false).await {
                // Stop what did start, then fail the tree with the reason.
                for cell in myself.get_children() {
                    cell.stop(None);
                }
                return Err(format!("starting {}: {e}", child.name()).into());
            }
        }
        let _ = args.ready.send(());
        Ok(state)
    }

    async fn handle(
        &self,
        myself: ActorRef<TreeMsg>,
        msg: TreeMsg,
        state: &mut RootState,
    ) -> Result<(), ActorProcessingErr> {
        match msg {
            TreeMsg::Restart(child) => {
                if state.stopping {
                    return Ok(());
                }
                match state.start(&myself, child, true).await {
                    Ok(()) => tracing::warn!(child = child.name(), "restarted"),
                    Err(e) => {
                        let reason = format!("{} failed to restart: {e}", child.name());
                        state.on_exit(&myself, child, ChildExit::Failed, reason);
                    }
                }
            }
            TreeMsg::Shutdown(reply) => {
                state.stopping = true;
                for child in [
                    Child::Executor,
                    Child::MavlinkLink,
                    Child::TelemetryStream,
                    Child::HealthAggregator,
                    Child::OperatorBridge,
                ] {
                    if let Some(cell) = state.cell(child) {
                        let _ = cell
                            .stop_and_wait(Some("shutdown".into()), Some(Duration::from_secs(5)))
                            .await;
                    }
                }
                let _ = reply.send(());
            }
        }
        Ok(())
    }

    async fn handle_supervisor_evt(
        &self,
        myself: ActorRef<TreeMsg>,
        event: SupervisionEvent,
        state: &mut RootState,
    ) -> Result<(), ActorProcessingErr> {
        let (cell, exit, reason) = match event {
            SupervisionEvent::ActorFailed(cell, err) => (cell, ChildExit::Failed, err.to_string()),
            SupervisionEvent::ActorTerminated(cell, _, reason) => (
                cell,
                ChildExit::Stopped,
                reason.unwrap_or_else(|| "stopped with no reason".into()),
            ),
            _ => return Ok(()),
        };
        let Some(child) = state.running.remove(&cell.get_id()) else {
            return Ok(());
        };
        state.forget(child);
        if state.stopping {
            return Ok(());
        }
        state.on_exit(&myself, child, exit, reason);
        Ok(())
    }
}

impl RootState {
    fn cell(&self, child: Child) -> Option<ActorCell> {
        let p = &self.peers;
        match child {
            Child::Executor => p.executor().map(|a| a.get_cell()),
            Child::MavlinkLink => p.link().map(|a| a.get_cell()),
            Child::HealthAggregator => p.health().map(|a| a.get_cell()),
            Child::TelemetryStream => p.telemetry().map(|a| a.get_cell()),
            Child::OperatorBridge => p.operator().map(|a| a.get_cell()),
        }
    }

    /// The child is gone: nobody may reach it any more.
    fn forget(&mut self, child: Child) {
        let mut refs = self.peers.refs();
        match child {
            Child::Executor => refs.executor = None,
            Child::MavlinkLink => {
                refs.link = None;
                refs.link_handle = None;
                self.peers.link_ref.set(None);
                // The executor pauses until the new link hears the vehicle.
                if let Some(executor) = &refs.executor {
                    let _ = executor.cast(ExecutorMsg::Event(Event::AutopilotLinkLost));
                }
            }
            Child::HealthAggregator => {
                refs.health = None;
                refs.health_addr = None;
            }
            Child::TelemetryStream => refs.telemetry = None,
            Child::OperatorBridge => refs.operator = None,
        }
    }

    fn now(&self) -> MonoTime {
        self.spec.clock.now()
    }

    /// Carries out the core's decision about an exit.
    fn on_exit(
        &mut self,
        myself: &ActorRef<TreeMsg>,
        child: Child,
        exit: ChildExit,
        reason: String,
    ) {
        let now = self.now();
        let decision =
            self.history
                .entry(child)
                .or_default()
                .on_exit(&self.spec.restart, exit, now);
        match decision {
            RestartDecision::Restart { after, restart } => {
                let message = format!(
                    "{} ended ({reason}); restart {restart} of at most {} in {:?}, in {} ms",
                    child.name(),
                    self.spec.restart.max_restarts,
                    self.spec.restart.window,
                    after.as_millis()
                );
                tracing::error!("{message}");
                self.peers.count_restart(child, false);
                self.alert(AlertSeverity::Warning, message);
                myself.send_after(after, move || TreeMsg::Restart(child));
            }
            RestartDecision::Escalate { restarts, window } => {
                let message = format!(
                    "{} ended ({reason}) after {restarts} restarts within {window:?}; \
                     left down, health red",
                    child.name()
                );
                tracing::error!("{message}");
                self.peers.count_restart(child, true);
                if let Some(health) = self.peers.health() {
                    let _ = health.cast(HealthMsg::Pin {
                        component: child.component(),
                        reason: message.clone(),
                    });
                }
                self.alert(AlertSeverity::Critical, message);
            }
            RestartDecision::AlreadyEscalated => {}
        }
    }

    /// Tells whoever watches the notices, and the operator.
    fn alert(&self, severity: AlertSeverity, message: String) {
        let alert = Alert {
            severity,
            kind: AlertKind::Supervision,
            message: message.clone(),
        };
        let _ = self.out.send(FlightNotice {
            at: self.now(),
            command: Command::Alert(alert),
        });
        self.peers.tell_operator(BridgeEvent::Alert {
            severity: match severity {
                AlertSeverity::Info => Severity::Info,
                AlertSeverity::Warning => Severity::Warning,
                AlertSeverity::Critical => Severity::Critical,
            },
            alert: "supervision".into(),
            message,
        });
    }

    /// Starts one child with its arguments and wires it to the others.
    async fn start(
        &mut self,
        myself: &ActorRef<TreeMsg>,
        child: Child,
        restart: bool,
    ) -> Result<(), ActorProcessingErr> {
        let sup = myself.get_cell();
        match child {
            Child::MavlinkLink => {
                let args = LinkArgs {
                    spec: self.spec.connection.clone(),
                    config: self.spec.link.clone(),
                };
                let (link, _) = Actor::spawn_linked(None, LinkActor, args, sup).await?;
                self.running.insert(link.get_id(), child);
                let handle = call_t!(link, LinkMsg::Handle, 5_000)?;
                if let Some(executor) = self.peers.executor() {
                    link.cast(LinkMsg::Subscribe(executor.get_derived()))?;
                }
                if let Some(t) = self.peers.telemetry() {
                    let _ = t.cast(TelemetryMsg::Source(handle.telemetry()));
                }
                self.peers.link_ref.set(Some(link.clone()));
                let mut refs = self.peers.refs();
                refs.link = Some(link);
                refs.link_handle = Some(handle);
            }
            Child::Executor => {
                let args = ExecutorArgs {
                    executor: (self.spec.executor)(self.now()),
                    link: self.peers.link_ref.clone(),
                    services: Arc::clone(&self.spec.services),
                    notices: self.notices.clone(),
                    clock: self.spec.clock,
                    tick: self.spec.tick,
                };
                let (executor, _) = Actor::spawn_linked(None, ExecutorActor, args, sup).await?;
                self.running.insert(executor.get_id(), child);
                if let Some(link) = self.peers.link() {
                    link.cast(LinkMsg::Subscribe(executor.get_derived()))?;
                    // A restarted executor missed the link's first heartbeat.
                    let up = self.peers.link_handle().and_then(|h| {
                        let s = *h.link_state().borrow();
                        s.up.then_some(s.vehicle).flatten()
                    });
                    if restart && let Some(v) = up {
                        executor.cast(ExecutorMsg::Event(Event::AutopilotLinkUp {
                            autopilot: v.autopilot,
                        }))?;
                    }
                }
                self.peers.refs().executor = Some(executor);
            }
            Child::HealthAggregator => {
                let mut expected = vec![
                    (Component::Executor, self.spec.health.deadline),
                    (Component::MavlinkLink, self.spec.health.deadline),
                    (Component::TelemetryStream, self.spec.health.deadline),
                ];
                if self.spec.operator.is_some() {
                    expected.push((Component::OperatorBridge, self.spec.health.deadline));
                }
                let args = HealthArgs {
                    peers: self.peers.clone(),
                    clock: self.spec.clock,
                    expected,
                    poll: self.spec.health.poll,
                    listen: self.spec.health.listen,
                };
                let (health, _) = Actor::spawn_linked(None, HealthActor, args, sup).await?;
                self.running.insert(health.get_id(), child);
                // A new aggregator knows nothing: tell it who was given up on.
                for (c, h) in &self.history {
                    if h.escalated() {
                        let _ = health.cast(HealthMsg::Pin {
                            component: c.component(),
                            reason: format!("{} was given up on by its supervisor", c.name()),
                        });
                    }
                }
                self.peers.refs().health = Some(health);
            }
            Child::TelemetryStream => {
                let source = self.peers.link_handle().map(|h| h.telemetry());
                let (t, _) = Actor::spawn_linked(None, TelemetryActor, source, sup).await?;
                self.running.insert(t.get_id(), child);
                self.peers.refs().telemetry = Some(t);
            }
            Child::OperatorBridge => {
                let Some(config) = self.spec.operator.clone() else {
                    return Ok(());
                };
                let args = OperatorArgs {
                    config,
                    peers: self.peers.clone(),
                    events: Arc::clone(&self.events),
                    overlay_rate_hz: self.spec.overlay_rate_hz,
                };
                let (op, _) = Actor::spawn_linked(None, OperatorActor, args, sup).await?;
                self.running.insert(op.get_id(), child);
                self.peers.refs().operator = Some(op);
            }
        }
        Ok(())
    }
}

/// The executor's notices, to the tree's reader, the health aggregator
/// (the executor's own colour, on change) and the operator.
async fn fan_out(
    mut notices: mpsc::UnboundedReceiver<FlightNotice>,
    out: mpsc::UnboundedSender<FlightNotice>,
    peers: Peers,
) {
    while let Some(notice) = notices.recv().await {
        match &notice.command {
            Command::HealthChanged { color, reason } => {
                if let Some(health) = peers.health() {
                    let _ = health.cast(HealthMsg::Report(mxd_core::health::ComponentHealth {
                        component: Component::Executor,
                        color: *color,
                        reason: Some(reason.clone()),
                    }));
                }
                peers.tell_operator(BridgeEvent::Executor(notice.command.clone()));
            }
            Command::StateChanged { .. }
            | Command::Alert(_)
            | Command::BitReported(_)
            | Command::Audit(_) => {
                peers.tell_operator(BridgeEvent::Executor(notice.command.clone()));
            }
            _ => {}
        }
        let _ = out.send(notice);
    }
}
