//! The daemon's supervision tree: one root supervisor and its children.
//!
//! Children: the executor, the MAVLink link, the health aggregator, the
//! telemetry stream, the operator bridge, and where configured the mission
//! client and the scan controller. Each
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
//! a fresh machine that adopts the flight from the vehicle (never re-arms),
//! against the mission the flight record says the vehicle holds (a patch
//! included), as the daemon's own restart does.
//! Events that must not be lost travel on unbounded channels the tree owns
//! (the executor's notices, the operator's outbound events), never on
//! ractor's lossy `OutputPort`.

use std::collections::{BTreeMap, HashMap};
use std::net::SocketAddr;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use mxd_core::executor::{
    Alert, AlertKind, AlertSeverity, Command, Event, Executor, Notice, Output, on_board,
};
use mxd_core::health::Component;
use mxd_core::restart::{ChildExit, RestartDecision, RestartPolicy, RestartState};
use mxd_core::time::MonoTime;
use mxd_link::{ConnectionSpec, LinkConfig};
use mxd_operator::ServerConfig;
use mxd_operator::events::Severity;
use ractor::{Actor, ActorCell, ActorId, ActorProcessingErr, ActorRef, SupervisionEvent, call_t};
use tokio::sync::mpsc;

use crate::clock::ShellClock;
use crate::executor::{ExecutorActor, ExecutorArgs, ExecutorMsg, FlightNotice};
use crate::health::{HealthActor, HealthArgs, HealthMsg};
use crate::link::{LinkActor, LinkArgs, LinkMsg};
use crate::mission::{MissionArgs, MissionClientActor, MissionMsg, MissionNotice};
use crate::operator::{BridgeEvent, BridgeEvents, OperatorActor, OperatorArgs};
use crate::peers::Peers;
use crate::record::RecordStore;
use crate::scan::{EventSink, ScanActor, ScanArgs, ScanMsg, ScanNotice};
use crate::services::{BoxFuture, FlightServices};
use crate::telemetry::{TelemetryActor, TelemetryMsg};
use mxd_core::bit::BitEnvironment;
use mxd_core::executor::{FlightState, SyncOutcome};
use mxd_core::mission::{Mission, MissionId};
use mxd_core::scan::feed::FeedLimits;
use mxd_core::scan::{Candidate, KnownObject, ScanConfig};
use mxd_core::telemetry::Telemetry;
use mxd_mission_client::{MissionClient, PushEvent};

/// The root's children.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Child {
    Executor,
    MavlinkLink,
    HealthAggregator,
    TelemetryStream,
    OperatorBridge,
    MissionClient,
    ScanController,
}

impl Child {
    pub fn component(self) -> Component {
        match self {
            Child::Executor => Component::Executor,
            Child::MavlinkLink => Component::MavlinkLink,
            Child::HealthAggregator => Component::HealthAggregator,
            Child::TelemetryStream => Component::TelemetryStream,
            Child::OperatorBridge => Component::OperatorBridge,
            Child::MissionClient => Component::MissionClient,
            Child::ScanController => Component::ScanController,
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

/// The scan controller's settings.
#[derive(Clone, Debug)]
pub struct ScanSpec {
    pub config: ScanConfig,
    /// The detection feed's UDP address; `None`: no socket.
    pub feed: Option<SocketAddr>,
    pub limits: FeedLimits,
}

/// The mission client and the mission it pulls and pushes for.
#[derive(Clone, Debug)]
pub struct MissionClientSpec {
    pub client: Arc<MissionClient>,
    pub mission: Arc<Mission>,
    /// How often pending diffs are checked for a due retry.
    pub retry_check: Duration,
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
    /// What a signed launch and acknowledgement must name.
    pub bindings: Arc<crate::operator::Bindings>,
    /// Set by the operator bridge while a ground station is connected; the
    /// services read it for the BIT.
    pub operator_link_up: Arc<AtomicBool>,
    /// The scan controller; `None`: this airframe flies without one.
    pub scan: Option<ScanSpec>,
    /// The mission client; `None`: the services pull and push themselves.
    pub mission_client: Option<MissionClientSpec>,
    /// The flight record (`record`): which mission the vehicle holds, read
    /// by every executor start so a restart adopts the flight against it;
    /// `None`: not kept (a restart reads progress against the loaded one).
    pub flight_record: Option<std::path::PathBuf>,
}

impl std::fmt::Debug for TreeSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TreeSpec")
            .field("connection", &self.connection)
            .field("restart", &self.restart)
            .finish_non_exhaustive()
    }
}

/// What a restarted scan controller or mission client must be told again
/// (the executor's state, the pulled map objects, the targets confirmed
/// this flight), and the running executor's mission, for the plan each
/// upload publishes. The root and its notice routes share it.
#[derive(Debug, Default)]
struct Kept {
    state: Option<FlightState>,
    flying: Option<Arc<Mission>>,
    known: Vec<KnownObject>,
    confirmed: Vec<Candidate>,
}

#[derive(Clone, Debug, Default)]
struct Memory(Arc<Mutex<Kept>>);

impl Memory {
    fn lock(&self) -> std::sync::MutexGuard<'_, Kept> {
        self.0.lock().unwrap_or_else(|p| p.into_inner())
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
    /// Answered at once: the root's mailbox is being served (systemd's
    /// watchdog, `mxd::notify`).
    Ping(ractor::RpcReplyPort<()>),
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
        let peers = Peers::new(
            Arc::clone(&spec.operator_link_up),
            with_operator.then_some(events_tx),
        );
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
    scan_notices: mpsc::UnboundedSender<ScanNotice>,
    mission_notices: mpsc::UnboundedSender<MissionNotice>,
    notice_tasks: Vec<tokio::task::JoinHandle<()>>,
    peers: Peers,
    memory: Memory,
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
        for t in &self.notice_tasks {
            t.abort();
        }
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
        let memory = Memory::default();
        let (notices, notices_rx) = mpsc::unbounded_channel();
        let fanout = tokio::spawn(fan_out(
            notices_rx,
            args.out.clone(),
            args.peers.clone(),
            memory.clone(),
        ));
        let (scan_notices, scan_rx) = mpsc::unbounded_channel();
        let (mission_notices, mission_rx) = mpsc::unbounded_channel();
        let notice_tasks = vec![
            tokio::spawn(route_scan_notices(
                scan_rx,
                args.peers.clone(),
                memory.clone(),
            )),
            tokio::spawn(route_mission_notices(
                mission_rx,
                args.out.clone(),
                args.peers.clone(),
                args.spec.clock,
            )),
        ];
        let mut state = RootState {
            scan_notices,
            mission_notices,
            notice_tasks,
            spec: args.spec,
            peers: args.peers,
            memory,
            out: args.out,
            events: args.events,
            notices,
            fanout,
            running: HashMap::new(),
            history: BTreeMap::new(),
            stopping: false,
        };
        // State files the mission client found unreadable and moved aside
        // at open (it logged each): the operator hears of them first.
        if let Some(mc) = &state.spec.mission_client {
            for (path, reason) in &mc.client.recovered().quarantined {
                state.peers.tell_operator(BridgeEvent::Alert {
                    severity: Severity::Critical,
                    alert: "state_file".into(),
                    message: format!(
                        "mission client state file unreadable ({reason}); moved to {}",
                        path.display()
                    ),
                });
            }
        }
        let mut order = vec![Child::TelemetryStream, Child::MavlinkLink, Child::Executor];
        if state.spec.mission_client.is_some() {
            order.push(Child::MissionClient);
        }
        if state.spec.scan.is_some() {
            order.push(Child::ScanController);
        }
        order.push(Child::HealthAggregator);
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
                    Child::ScanController,
                    Child::Executor,
                    Child::MissionClient,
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
            TreeMsg::Ping(reply) => {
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
            Child::MissionClient => p.mission_client().map(|a| a.get_cell()),
            Child::ScanController => p.scan().map(|a| a.get_cell()),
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
            Child::MissionClient => refs.mission = None,
            Child::ScanController => refs.scan = None,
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
                self.peers.count_restart(child.name(), false);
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
                self.peers.count_restart(child.name(), true);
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
            output: Output::Notice(Notice::Alert(alert)),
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
            Child::MavlinkLink => self.start_link(sup).await,
            Child::Executor => self.start_executor(sup, restart).await,
            Child::HealthAggregator => self.start_health(sup).await,
            Child::TelemetryStream => self.start_telemetry(sup).await,
            Child::OperatorBridge => self.start_operator(sup).await,
            Child::MissionClient => self.start_mission_client(sup).await,
            Child::ScanController => self.start_scan(sup).await,
        }
    }

    /// The link, with the running executor, scan controller and telemetry
    /// stream pointed at it.
    async fn start_link(&mut self, sup: ActorCell) -> Result<(), ActorProcessingErr> {
        let args = LinkArgs {
            spec: self.spec.connection.clone(),
            config: self.spec.link.clone(),
        };
        let (link, _) = Actor::spawn_linked(None, LinkActor, args, sup).await?;
        self.running.insert(link.get_id(), Child::MavlinkLink);
        let handle = call_t!(link, LinkMsg::Handle, 5_000)?;
        if let Some(executor) = self.peers.executor() {
            link.cast(LinkMsg::Subscribe(executor.get_derived()))?;
        }
        if let Some(scan) = self.peers.scan() {
            link.cast(LinkMsg::Subscribe(scan.get_derived()))?;
        }
        if let Some(t) = self.peers.telemetry() {
            let _ = t.cast(TelemetryMsg::Source(handle.telemetry()));
        }
        self.peers.link_ref.set(Some(link.clone()));
        let mut refs = self.peers.refs();
        refs.link = Some(link);
        refs.link_handle = Some(handle);
        Ok(())
    }

    /// A fresh executor against the mission the flight record says the
    /// vehicle holds; its plan to the operator, the link's events to it,
    /// and after a restart the link's state it missed.
    async fn start_executor(
        &mut self,
        sup: ActorCell,
        restart: bool,
    ) -> Result<(), ActorProcessingErr> {
        let services: Arc<dyn FlightServices> = match &self.spec.mission_client {
            Some(m) => Arc::new(TreeServices {
                inner: Arc::clone(&self.spec.services),
                peers: self.peers.clone(),
                memory: self.memory.clone(),
                mission: Arc::clone(&m.mission),
                with_scan: self.spec.scan.is_some(),
            }),
            None => Arc::clone(&self.spec.services),
        };
        let mut executor = (self.spec.executor)(self.now());
        let record = self.spec.flight_record.as_ref().map(|path| {
            let (store, read) = RecordStore::open(path.clone(), &executor.mission().id);
            if let Err(why) = &read {
                tracing::warn!("flight record unreadable ({why}); an adopted flight reads the vehicle's mission");
            }
            executor.resume_with(on_board::resume(read, executor.mission()));
            store
        });
        let mission = Arc::new(executor.mission().clone());
        self.memory.lock().flying = Some(Arc::clone(&mission));
        self.peers.tell_operator(BridgeEvent::Plan {
            mission,
            plan: Arc::clone(executor.plan()),
            source: "planned",
        });
        let args = ExecutorArgs {
            executor,
            record,
            link: self.peers.link_ref.clone(),
            services,
            notices: self.notices.clone(),
            clock: self.spec.clock,
            tick: self.spec.tick,
        };
        let (executor, _) = Actor::spawn_linked(None, ExecutorActor, args, sup).await?;
        self.running.insert(executor.get_id(), Child::Executor);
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
        Ok(())
    }

    /// The aggregator, expecting a report from every configured child,
    /// told again which children were given up on.
    async fn start_health(&mut self, sup: ActorCell) -> Result<(), ActorProcessingErr> {
        let deadline = self.spec.health.deadline;
        let mut expected = vec![
            (Component::Executor, deadline),
            (Component::MavlinkLink, deadline),
            (Component::TelemetryStream, deadline),
        ];
        if self.spec.operator.is_some() {
            expected.push((Component::OperatorBridge, deadline));
        }
        if self.spec.mission_client.is_some() {
            expected.push((Component::MissionClient, deadline));
        }
        if self.spec.scan.is_some() {
            expected.push((Component::ScanController, deadline));
        }
        let args = HealthArgs {
            peers: Arc::new(self.peers.clone()),
            clock: self.spec.clock,
            expected,
            poll: self.spec.health.poll,
            listen: self.spec.health.listen,
        };
        let (health, _) = Actor::spawn_linked(None, HealthActor, args, sup).await?;
        self.running
            .insert(health.get_id(), Child::HealthAggregator);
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
        Ok(())
    }

    async fn start_telemetry(&mut self, sup: ActorCell) -> Result<(), ActorProcessingErr> {
        let source = self.peers.link_handle().map(|h| h.telemetry());
        let (t, _) = Actor::spawn_linked(None, TelemetryActor, source, sup).await?;
        self.running.insert(t.get_id(), Child::TelemetryStream);
        self.peers.refs().telemetry = Some(t);
        Ok(())
    }

    async fn start_operator(&mut self, sup: ActorCell) -> Result<(), ActorProcessingErr> {
        let Some(config) = self.spec.operator.clone() else {
            return Ok(());
        };
        let args = OperatorArgs {
            config,
            peers: Arc::new(self.peers.clone()),
            link_up: Arc::clone(&self.peers.operator_link_up),
            events: Arc::clone(&self.events),
            overlay_rate_hz: self.spec.overlay_rate_hz,
            bindings: Arc::clone(&self.spec.bindings),
        };
        let (op, _) = Actor::spawn_linked(None, OperatorActor, args, sup).await?;
        self.running.insert(op.get_id(), Child::OperatorBridge);
        self.peers.refs().operator = Some(op);
        Ok(())
    }

    /// The mission client, begun on this flight's diff with the targets a
    /// predecessor had confirmed.
    async fn start_mission_client(&mut self, sup: ActorCell) -> Result<(), ActorProcessingErr> {
        let Some(m) = self.spec.mission_client.clone() else {
            return Ok(());
        };
        let args = MissionArgs {
            client: m.client,
            notices: self.mission_notices.clone(),
            clock: self.spec.clock,
            retry_check: m.retry_check,
        };
        let (mc, _) = Actor::spawn_linked(None, MissionClientActor, args, sup).await?;
        self.running.insert(mc.get_id(), Child::MissionClient);
        // A fresh diff for this flight, with what a predecessor had.
        mc.cast(MissionMsg::BeginFlight(m.mission.id.clone()))?;
        let confirmed = self.memory.lock().confirmed.clone();
        for c in confirmed {
            mc.cast(MissionMsg::Confirmed(Box::new(c)))?;
        }
        self.peers.refs().mission = Some(mc);
        Ok(())
    }

    /// The scan controller, on the link's events, told the known objects
    /// and the executor's state a predecessor had.
    async fn start_scan(&mut self, sup: ActorCell) -> Result<(), ActorProcessingErr> {
        let Some(scan) = self.spec.scan.clone() else {
            return Ok(());
        };
        let peers = self.peers.clone();
        let executor: EventSink = Arc::new(move |event| peers.to_executor(event));
        let args = ScanArgs {
            config: scan.config,
            feed: scan.feed,
            limits: scan.limits,
            executor,
            notices: self.scan_notices.clone(),
            clock: self.spec.clock,
            tick: Duration::from_millis(200),
        };
        let (sc, _) = Actor::spawn_linked(None, ScanActor, args, sup).await?;
        self.running.insert(sc.get_id(), Child::ScanController);
        if let Some(link) = self.peers.link() {
            link.cast(LinkMsg::Subscribe(sc.get_derived()))?;
        }
        let (state, known) = {
            let kept = self.memory.lock();
            (kept.state, kept.known.clone())
        };
        if !known.is_empty() {
            sc.cast(ScanMsg::KnownObjects(known))?;
        }
        if let Some(s) = state {
            sc.cast(ScanMsg::FlightState(s))?;
        }
        self.peers.refs().scan = Some(sc);
        Ok(())
    }
}

/// The executor's notices, to the tree's reader, the health aggregator
/// (the executor's own colour, on change) and the operator.
async fn fan_out(
    mut notices: mpsc::UnboundedReceiver<FlightNotice>,
    out: mpsc::UnboundedSender<FlightNotice>,
    peers: Peers,
    memory: Memory,
) {
    while let Some(notice) = notices.recv().await {
        match &notice.output {
            Output::Notice(n @ Notice::HealthChanged { color, reason }) => {
                if let Some(health) = peers.health() {
                    let _ = health.cast(HealthMsg::Report(mxd_core::health::ComponentHealth {
                        component: Component::Executor,
                        color: *color,
                        reason: Some(reason.clone()),
                    }));
                }
                peers.tell_operator(BridgeEvent::Executor(n.clone()));
            }
            Output::Notice(n @ Notice::StateChanged { to, .. }) => {
                memory.lock().state = Some(*to);
                if let Some(scan) = peers.scan() {
                    let _ = scan.cast(ScanMsg::FlightState(*to));
                }
                peers.tell_operator(BridgeEvent::Executor(n.clone()));
            }
            Output::Notice(n @ (Notice::Alert(_) | Notice::BitReported(_) | Notice::Audit(_))) => {
                peers.tell_operator(BridgeEvent::Executor(n.clone()));
            }
            Output::Command(Command::UploadMission { plan, .. }) => {
                let mission = memory.lock().flying.clone();
                if let Some(mission) = mission {
                    peers.tell_operator(BridgeEvent::Plan {
                        mission,
                        plan: Arc::clone(plan),
                        source: "uploading",
                    });
                }
            }
            _ => {}
        }
        let _ = out.send(notice);
    }
}

/// The scan controller's notices: candidates to the operator, confirmed
/// targets to the flight's diff (kept here too, for a restarted mission
/// client).
async fn route_scan_notices(
    mut rx: mpsc::UnboundedReceiver<ScanNotice>,
    peers: Peers,
    memory: Memory,
) {
    while let Some(notice) = rx.recv().await {
        match notice {
            ScanNotice::Proposed(c) => peers.tell_operator(BridgeEvent::Target(Box::new(c))),
            ScanNotice::Confirmed(c) => {
                memory.lock().confirmed.push(c.clone());
                if let Some(mc) = peers.mission_client() {
                    let _ = mc.cast(MissionMsg::Confirmed(Box::new(c.clone())));
                }
                peers.tell_operator(BridgeEvent::Target(Box::new(c)));
            }
            ScanNotice::DecisionRefused { .. } | ScanNotice::FeedRejected(_) => {}
        }
    }
}

/// The mission client's notices: a diff given up on or refused is the
/// operator's business (and the log's); the rest is the log's.
async fn route_mission_notices(
    mut rx: mpsc::UnboundedReceiver<MissionNotice>,
    out: mpsc::UnboundedSender<FlightNotice>,
    peers: Peers,
    clock: ShellClock,
) {
    while let Some(notice) = rx.recv().await {
        let message = match &notice {
            MissionNotice::Push(PushEvent::GaveUp {
                key,
                attempts,
                reason,
                path,
            }) => format!(
                "map objects diff {key} not delivered after {attempts} attempts ({reason}); kept at {} and tried again on the next start",
                path.display()
            ),
            MissionNotice::Push(PushEvent::Rejected { key, reason, path }) => format!(
                "map objects diff {key} refused by the server ({reason}); kept at {}",
                path.display()
            ),
            MissionNotice::ObjectRefused { candidate, reason } => {
                format!("confirmed target {candidate} left out of the diff: {reason}")
            }
            MissionNotice::Push(_) => continue,
        };
        let alert = Alert {
            severity: AlertSeverity::Warning,
            kind: AlertKind::PostFlightSync,
            message: message.clone(),
        };
        let _ = out.send(FlightNotice {
            at: clock.now(),
            output: Output::Notice(Notice::Alert(alert)),
        });
        peers.tell_operator(BridgeEvent::Alert {
            severity: Severity::Warning,
            alert: "map_objects_sync".into(),
            message,
        });
    }
}

/// The daemon's services with the mission client's part done by the
/// mission client actor: the pre-flight pull (its result is the BIT's
/// MapObjects line, its objects the scan controller's known ones) and the
/// post-flight push.
struct TreeServices {
    inner: Arc<dyn FlightServices>,
    peers: Peers,
    memory: Memory,
    mission: Arc<Mission>,
    with_scan: bool,
}

/// How long the post-flight step waits for the mission client's answer
/// (one attempt; the diff is durable before it is sent).
const PUSH_ANSWER: Duration = Duration::from_secs(60);

impl FlightServices for TreeServices {
    fn bit_environment(&self, telemetry: Telemetry) -> BoxFuture<'_, BitEnvironment> {
        Box::pin(async move {
            let mut env = self.inner.bit_environment(telemetry).await;
            if self.with_scan {
                env.scan_controller_ready = self.peers.scan().is_some();
            }
            let Some(mc) = self.peers.mission_client() else {
                env.map_objects = mxd_core::bit::MapObjectsPull::Unavailable {
                    reason: "the mission client is not running".into(),
                };
                return env;
            };
            let mission = Box::new((*self.mission).clone());
            match ractor::call!(mc, |reply| MissionMsg::Pull { mission, reply }) {
                Ok(report) => {
                    let known: Vec<KnownObject> = report
                        .objects
                        .iter()
                        .map(|o| KnownObject {
                            id: o.id.clone(),
                            class: o.class.clone(),
                            position: mxd_core::position::LatLon::new(
                                o.position.lat,
                                o.position.lon,
                            ),
                        })
                        .collect();
                    self.memory.lock().known = known.clone();
                    if let Some(scan) = self.peers.scan() {
                        let _ = scan.cast(ScanMsg::KnownObjects(known));
                    }
                    env.map_objects = report.pull;
                }
                Err(e) => {
                    env.map_objects = mxd_core::bit::MapObjectsPull::Unavailable {
                        reason: format!("the mission client did not answer: {e}"),
                    };
                }
            }
            env
        })
    }

    fn push_map_objects(&self, mission_id: MissionId) -> BoxFuture<'_, SyncOutcome> {
        Box::pin(async move {
            let Some(mc) = self.peers.mission_client() else {
                return self.inner.push_map_objects(mission_id).await;
            };
            let ms = u64::try_from(PUSH_ANSWER.as_millis()).unwrap_or(u64::MAX);
            match call_t!(mc, MissionMsg::Push, ms) {
                Ok(outcome) => outcome,
                Err(e) => SyncOutcome::Persisted {
                    reason: format!("the mission client did not answer the push: {e}"),
                },
            }
        })
    }
}
