//! The operator bridge actor: the ground-station link
//! (`mxd_operator::OperatorServer`) as a child of the tree.
//!
//! Inbound, it turns what the server verified into executor events: a
//! heartbeat feeds the lost-link ladder (F10), a verified command becomes
//! the core's `OperatorCommand`, and a decision about a target candidate
//! (confirm, reject, follow, release) goes to the scan controller, whose
//! answer (taken, or refused and why) is sent back and audited here. Signature, counter, time window and
//! size checks, and the audit of every refusal, happen in the server before
//! anything reaches this actor. What a signature is bound to is checked
//! here, before the executor: a launch must name the mission the daemon
//! flies (its file's SHA-256, [`Bindings`]), an acknowledgement the BIT
//! report last published, and a target decision a candidate id of this
//! vehicle and this flight (`VEHICLE/FLIGHT-N`).
//!
//! Outbound, everything that must not be lost (state transitions, BIT
//! reports, alerts, health changes, command decisions, the plan for the
//! operator's map at start and after every upload) arrives through one
//! unbounded channel that the tree owns and that outlives any one bridge:
//! the running bridge drains it into the server's on-disk queue, which
//! delivers in order, exactly once, whenever a ground station is there. A
//! bridge that fails leaves what it had not taken in the channel for the
//! next one. Telemetry is different: the overlay is a 5 Hz sample from the
//! telemetry stream, newest wins, never queued.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use mxd_core::executor::{Event, FlightState, Notice, OperatorCommand};
use mxd_core::health::{Component, ComponentHealth};
use mxd_core::telemetry::Telemetry;
use mxd_operator::core_conv::{
    bit_report_event, event_from_notice, health_event, overlay_from_core, plan_event,
};
use mxd_operator::events::Severity;
use mxd_operator::{
    ExecutorDecision, Inbound, OperatorHandle, OperatorServer, OutboundEvent, ServerConfig,
};
use ractor::{Actor, ActorProcessingErr, ActorRef, RpcReplyPort};
use tokio::sync::{Mutex, mpsc};
use tokio::task::JoinHandle;

use crate::executor::ExecutorMsg;
use crate::scan::ScanMsg;
use crate::telemetry::TelemetryMsg;
use mxd_core::scan::{
    CandidateId, CandidateStatus, Decision, candidate_id_text, parse_candidate_id,
};
use mxd_operator::{Action, VerifiedCommand};

/// What goes to the ground station without loss.
#[derive(Clone, Debug)]
pub enum BridgeEvent {
    /// An executor command: state changes, alerts, BIT reports, health and
    /// audit records go out; the rest is not the operator's business.
    Executor(Notice),
    /// A component's health changed.
    Health(ComponentHealth),
    /// A target candidate from the scan controller (proposed or confirmed).
    Target(Box<mxd_core::scan::Candidate>),
    /// The mission and a plan for the operator's map: `source` is
    /// `"planned"` when an executor starts, `"uploading"` for each upload as it starts.
    Plan {
        mission: Arc<mxd_core::mission::Mission>,
        plan: Arc<mxd_core::mission::MissionPlan>,
        source: &'static str,
    },
    /// From the supervisor (restarts, escalations).
    Alert {
        severity: Severity,
        alert: String,
        message: String,
    },
}

/// What the bridge needs of its siblings, wired up by the tree
/// (`crate::peers::Peers`): their current addresses, looked up at each use
/// (`None`: not running now).
pub trait BridgePeers: Send + Sync + std::fmt::Debug + 'static {
    fn executor(&self) -> Option<ActorRef<ExecutorMsg>>;
    fn scan(&self) -> Option<ActorRef<ScanMsg>>;
    fn telemetry(&self) -> Option<ActorRef<TelemetryMsg>>;
}

/// The tree's end of the lossless outbound path, shared by every bridge
/// incarnation.
pub type BridgeEvents = Arc<Mutex<mpsc::UnboundedReceiver<BridgeEvent>>>;

/// Messages the bridge accepts.
#[derive(Debug)]
pub enum OperatorMsg {
    Inbound(Inbound),
    /// Its health: green with a ground station connected, yellow without.
    Health(RpcReplyPort<ComponentHealth>),
    /// Where ground stations connect.
    Url(RpcReplyPort<String>),
    /// Fault injection: panic in the handler, as a bug would.
    Crash(String),
    /// Replace the operator list (SIGHUP): what is in force now, or why
    /// the list was refused and the old one kept.
    ReplaceOperators(
        Vec<mxd_operator::keys::AuthorizedOperator>,
        RpcReplyPort<Result<String, String>>,
    ),
}

pub struct OperatorArgs {
    pub config: ServerConfig,
    pub peers: Arc<dyn BridgePeers>,
    /// Set while a ground station is connected (a BIT fact).
    pub link_up: Arc<AtomicBool>,
    pub events: BridgeEvents,
    pub overlay_rate_hz: f64,
    pub bindings: Arc<Bindings>,
}

/// What a launch and an acknowledgement must name; shared by every bridge
/// incarnation, so a restarted bridge still knows the report it published.
#[derive(Debug)]
pub struct Bindings {
    /// SHA-256 (hex) of the mission file the daemon flies.
    pub mission_sha256: String,
    /// Makes BIT report ids unique to this daemon run.
    started_ms: u64,
    last_report: std::sync::Mutex<Option<String>>,
}

impl Bindings {
    pub fn new(mission_sha256: impl Into<String>) -> Arc<Bindings> {
        Arc::new(Bindings {
            mission_sha256: mission_sha256.into(),
            started_ms: crate::clock::unix_now_ms(),
            last_report: std::sync::Mutex::new(None),
        })
    }

    fn salt(&self, vehicle_id: &str) -> String {
        format!("{vehicle_id}/{}", self.started_ms)
    }

    /// Why `action` is not bound to what this vehicle holds, if it is not.
    fn check(&self, action: &Action) -> Result<(), String> {
        match action {
            Action::Launch { mission_sha256 } if *mission_sha256 != self.mission_sha256 => {
                Err(format!(
                    "launch signed for mission sha256 {mission_sha256}; this vehicle flies {} (the BIT report names it): nothing was done",
                    self.mission_sha256
                ))
            }
            Action::AcknowledgeDegradedBit { bit_report_id } => {
                let last = self.last_report.lock().ok().and_then(|l| l.clone());
                match last {
                    Some(last) if last == *bit_report_id => Ok(()),
                    Some(last) => Err(format!(
                        "acknowledgement signed for BIT report {bit_report_id}; the report waiting is {last}: nothing was acknowledged"
                    )),
                    None => Err(format!(
                        "acknowledgement signed for BIT report {bit_report_id}; no BIT report has been published"
                    )),
                }
            }
            _ => Ok(()),
        }
    }
}

impl std::fmt::Debug for OperatorArgs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OperatorArgs")
            .field("listen", &self.config.listen)
            .finish_non_exhaustive()
    }
}

#[derive(Debug)]
pub struct OperatorActor;

#[derive(Debug)]
pub struct OperatorState {
    handle: OperatorHandle,
    peers: Arc<dyn BridgePeers>,
    link_up: Arc<AtomicBool>,
    vehicle_id: String,
    bindings: Arc<Bindings>,
    connections: u32,
    tasks: Vec<JoinHandle<()>>,
    /// `post_stop` shut the server down cleanly; otherwise `Drop` does.
    shut_down: bool,
}

impl Drop for OperatorState {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
        self.link_up.store(false, Ordering::Relaxed);
        if !self.shut_down {
            let handle = self.handle.clone();
            if let Ok(rt) = tokio::runtime::Handle::try_current() {
                rt.spawn(async move { handle.shutdown().await });
            }
        }
    }
}

/// How long a restarting bridge waits for its predecessor to release the
/// state directory (the old server flushes and unlocks in a task).
const STATE_LOCK_WAIT: Duration = Duration::from_secs(3);

impl Actor for OperatorActor {
    type Msg = OperatorMsg;
    type State = OperatorState;
    type Arguments = OperatorArgs;

    async fn pre_start(
        &self,
        myself: ActorRef<OperatorMsg>,
        args: OperatorArgs,
    ) -> Result<OperatorState, ActorProcessingErr> {
        let started = tokio::time::Instant::now();
        let (handle, mut inbound) = loop {
            match OperatorServer::start(args.config.clone()).await {
                Ok(v) => break v,
                Err(
                    e @ (mxd_operator::server::StartError::Locked { .. }
                    | mxd_operator::server::StartError::Bind { .. }),
                ) if started.elapsed() < STATE_LOCK_WAIT => {
                    tracing::debug!("operator bridge waiting for its predecessor: {e}");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
                Err(e) => return Err(e.into()),
            }
        };
        tracing::info!(url = %handle.url(), "operator link listening");
        let me = myself.clone();
        let pump_in = tokio::spawn(async move {
            while let Some(i) = inbound.recv().await {
                if me.cast(OperatorMsg::Inbound(i)).is_err() {
                    return;
                }
            }
        });
        let state_now = Arc::new(std::sync::Mutex::new(None::<FlightState>));
        let vehicle_id = args.config.policy.vehicle_id.clone();
        let pump_out = tokio::spawn(drain(
            Arc::clone(&args.events),
            handle.clone(),
            Arc::clone(&state_now),
            Arc::clone(&args.bindings),
            vehicle_id.clone(),
        ));
        let overlay = tokio::spawn(overlay(
            args.peers.clone(),
            handle.clone(),
            state_now,
            args.overlay_rate_hz,
        ));
        Ok(OperatorState {
            handle,
            peers: args.peers,
            link_up: args.link_up,
            vehicle_id,
            bindings: args.bindings,
            connections: 0,
            tasks: vec![pump_in, pump_out, overlay],
            shut_down: false,
        })
    }

    async fn post_stop(
        &self,
        _myself: ActorRef<OperatorMsg>,
        state: &mut OperatorState,
    ) -> Result<(), ActorProcessingErr> {
        // Let the drain take what is already in the channel, then flush.
        tokio::time::sleep(Duration::from_millis(50)).await;
        for t in &state.tasks {
            t.abort();
        }
        state.handle.shutdown().await;
        state.shut_down = true;
        Ok(())
    }

    async fn handle(
        &self,
        _myself: ActorRef<OperatorMsg>,
        msg: OperatorMsg,
        state: &mut OperatorState,
    ) -> Result<(), ActorProcessingErr> {
        match msg {
            OperatorMsg::Inbound(inbound) => state.on_inbound(inbound),
            OperatorMsg::Health(reply) => {
                let h = if state.connections > 0 {
                    ComponentHealth::green(Component::OperatorBridge)
                } else {
                    ComponentHealth::yellow(
                        Component::OperatorBridge,
                        "no ground station connected",
                    )
                };
                let _ = reply.send(h);
            }
            OperatorMsg::Url(reply) => {
                let _ = reply.send(state.handle.url());
            }
            OperatorMsg::Crash(why) => panic!("injected fault: {why}"),
            OperatorMsg::ReplaceOperators(operators, reply) => {
                let handle = state.handle.clone();
                tokio::spawn(async move {
                    let _ = reply.send(handle.replace_operators(operators).await);
                });
            }
        }
        Ok(())
    }
}

impl OperatorState {
    fn to_executor(&self, event: Event) {
        if let Some(executor) = self.peers.executor() {
            let _ = executor.cast(ExecutorMsg::Event(event));
        }
    }

    fn on_inbound(&mut self, inbound: Inbound) {
        match inbound {
            Inbound::Connected { operator_id, .. } => {
                self.connections += 1;
                self.link_up.store(true, Ordering::Relaxed);
                tracing::info!(%operator_id, "ground station connected");
            }
            Inbound::Disconnected {
                operator_id,
                reason,
                ..
            } => {
                self.connections = self.connections.saturating_sub(1);
                if self.connections == 0 {
                    self.link_up.store(false, Ordering::Relaxed);
                }
                tracing::warn!(%operator_id, %reason, "ground station disconnected");
            }
            Inbound::Heartbeat { .. } => self.to_executor(Event::OperatorHeartbeat),
            Inbound::Command(verified) => {
                match target_decision(&self.vehicle_id, verified.action()) {
                    Some(decision) => self.decide_target(&verified, decision),
                    None => match self.bindings.check(verified.action()).and_then(|()| {
                        OperatorCommand::try_from(&verified).map_err(|e| e.to_string())
                    }) {
                        Ok(command) => {
                            tracing::info!(operator = command.operator_id, counter = verified.counter(), action = ?command.action, "operator command");
                            self.to_executor(Event::Operator(command));
                        }
                        Err(e) => {
                            tracing::warn!(command = %verified.id(), "operator command refused: {e}");
                            let _ = self.handle.command_result(verified.id().clone(), Err(e));
                        }
                    },
                }
            }
        }
    }
}

/// A target decision: the flight its candidate id names (`None` for
/// release) and the scan controller's decision.
type TargetDecision = (Option<u64>, Decision);

/// The scan controller's decision a target action asks for; `Err` holds
/// why the candidate id is not one of this vehicle's.
fn target_decision(vehicle_id: &str, action: &Action) -> Option<Result<TargetDecision, String>> {
    let id = |text: &str| -> Result<(u64, CandidateId), String> {
        let rest = text
            .strip_prefix(vehicle_id)
            .and_then(|r| r.strip_prefix('/'))
            .ok_or_else(|| {
                format!("candidate_id {text:?} is not a candidate vehicle {vehicle_id:?} proposed")
            })?;
        parse_candidate_id(rest)
    };
    let with = |text: &str, make: fn(CandidateId) -> Decision| {
        id(text).map(|(flight, n)| (Some(flight), make(n)))
    };
    Some(match action {
        Action::ConfirmTarget { candidate_id } => with(candidate_id, Decision::Confirm),
        Action::RejectTarget { candidate_id } => with(candidate_id, Decision::Reject),
        Action::Follow { candidate_id } => with(candidate_id, Decision::Follow),
        Action::Release => Ok((None, Decision::Release)),
        _ => return None,
    })
}

impl OperatorState {
    /// Hands a target decision to the scan controller off the bridge's
    /// mailbox and answers the operator with its verdict.
    fn decide_target(&self, verified: &VerifiedCommand, decision: Result<TargetDecision, String>) {
        let handle = self.handle.clone();
        let scan = self.peers.scan();
        let id = verified.id().clone();
        tokio::spawn(async move {
            let result = match (decision, scan) {
                (Err(e), _) => Err(e),
                (_, None) => Err("no scan controller is running on this airframe".to_string()),
                (Ok((flight, decision)), Some(scan)) => {
                    match ractor::call_t!(
                        scan,
                        |reply| ScanMsg::Decide {
                            flight,
                            decision,
                            reply
                        },
                        2_000
                    ) {
                        Ok(Ok(())) => Ok(format!("{decision:?} taken")),
                        Ok(Err(reason)) => Err(reason),
                        Err(e) => Err(format!("the scan controller did not answer: {e}")),
                    }
                }
            };
            drop(handle.command_result(id, result));
        });
    }
}

/// A candidate as the protocol shows it: `VEHICLE/FLIGHT-N`.
fn candidate_event(vehicle_id: &str, c: &mxd_core::scan::Candidate) -> OutboundEvent {
    OutboundEvent::TargetCandidate(mxd_operator::events::TargetCandidate {
        candidate_id: format!("{vehicle_id}/{}", candidate_id_text(c.flight, c.id)),
        class: c.class.clone(),
        lat_deg: c.position.lat_deg,
        lon_deg: c.position.lon_deg,
        alt_amsl_m: None,
        confidence: c.confidence,
        first_seen_ms: c.first_seen.as_ms(),
        last_seen_ms: c.last_seen.as_ms(),
        status: match c.status {
            CandidateStatus::Confirmed | CandidateStatus::Following => "confirmed",
            CandidateStatus::Rejected => "rejected",
            CandidateStatus::Proposed => "candidate",
        }
        .to_string(),
    })
}

/// Takes the lossless events one by one and hands each to the server's
/// queue. `publish` fixes the event's place synchronously, so an abort
/// between two events loses neither.
async fn drain(
    events: BridgeEvents,
    handle: OperatorHandle,
    state_now: Arc<std::sync::Mutex<Option<FlightState>>>,
    bindings: Arc<Bindings>,
    vehicle_id: String,
) {
    let salt = bindings.salt(&vehicle_id);
    let mut events = events.lock().await;
    while let Some(event) = events.recv().await {
        match event {
            BridgeEvent::Executor(Notice::Audit(record)) => {
                match ExecutorDecision::try_from(&record) {
                    Ok(decision) => drop(handle.audit(decision)),
                    Err(e) => tracing::error!("audit record {record:?}: {e}"),
                }
            }
            BridgeEvent::Executor(Notice::BitReported(report)) => {
                let event = bit_report_event(&report, &bindings.mission_sha256, &salt);
                if let OutboundEvent::BitReport { report_id, .. } = &event
                    && let Ok(mut last) = bindings.last_report.lock()
                {
                    *last = Some(report_id.clone());
                }
                drop(handle.publish(event));
            }
            BridgeEvent::Executor(notice) => {
                if let Notice::StateChanged { to, .. } = &notice
                    && let Ok(mut s) = state_now.lock()
                {
                    *s = Some(*to);
                }
                if let Some(event) = event_from_notice(&notice) {
                    drop(handle.publish(event));
                }
            }
            BridgeEvent::Health(h) => drop(handle.publish(health_event(&h))),
            BridgeEvent::Target(c) => drop(handle.publish(candidate_event(&vehicle_id, &c))),
            BridgeEvent::Plan {
                mission,
                plan,
                source,
            } => drop(handle.publish(plan_event(&mission, &plan, source))),
            BridgeEvent::Alert {
                severity,
                alert,
                message,
            } => drop(handle.publish(OutboundEvent::Alert {
                severity,
                alert,
                message,
            })),
        }
    }
}

/// The overlay: a sample of the telemetry stream at `rate_hz` with the
/// executor's state, handed to the server (newest wins). Resubscribes when
/// the telemetry stream restarts.
async fn overlay(
    peers: Arc<dyn BridgePeers>,
    handle: OperatorHandle,
    state_now: Arc<std::sync::Mutex<Option<FlightState>>>,
    rate_hz: f64,
) {
    loop {
        let sub = match peers.telemetry() {
            Some(t) => ractor::call_t!(
                t,
                |reply| TelemetryMsg::Subscribe {
                    name: "operator_overlay".into(),
                    rate_hz,
                    reply
                },
                1_000
            )
            .ok(),
            None => None,
        };
        let Some(mut rx) = sub else {
            tokio::time::sleep(Duration::from_millis(200)).await;
            continue;
        };
        while rx.changed().await.is_ok() {
            let t: Telemetry = rx.borrow_and_update().clone();
            let state = state_now.lock().ok().and_then(|s| *s);
            handle.telemetry(overlay_from_core(&t, state));
        }
    }
}
