//! The executor actor: the flight state machine as an actor.
//!
//! Each message becomes one `Executor::step(now, event)`; each command that
//! comes back goes where it belongs: autopilot commands and uploads to the
//! link actor, BIT and post-flight requests to the daemon's services (in a
//! task, answered later by message), and every output, commands and
//! notices alike, to the notice channel the daemon logs and reports from. The
//! 10 Hz tick is a ractor interval timer, never a sleep in a handler.
//!
//! With a flight record (`record`), the plan the vehicle holds is written
//! whenever the executor's changes, and an upload's plan before the upload
//! is sent, so a restart adopts the mission the vehicle flies.

use std::sync::{Arc, RwLock};
use std::time::Duration;

use mxd_core::bit::params::AutopilotParams;
use mxd_core::executor::{
    Command, CommandOutcome, Event, Executor, ExecutorMetrics, FlightState, Output, UploadOutcome,
};
use mxd_core::health::{Component, ComponentHealth};
use mxd_core::mission::{Mission, MissionPlan};
use mxd_core::telemetry::Telemetry;
use mxd_core::time::MonoTime;
use ractor::concurrency::JoinHandle;
use ractor::{Actor, ActorProcessingErr, ActorRef, RpcReplyPort};
use tokio::sync::mpsc;

use crate::clock::ShellClock;
use crate::link::LinkMsg;
use crate::record::RecordStore;
use crate::services::FlightServices;

/// Messages the executor actor accepts.
#[derive(Debug)]
pub enum ExecutorMsg {
    /// Anything that happened: from the link, the operator, the services.
    Event(Event),
    Metrics(RpcReplyPort<ExecutorMetrics>),
    State(RpcReplyPort<FlightState>),
    /// The mission as flown so far, patches worked in (the flight report's).
    Flown(RpcReplyPort<Mission>),
    /// The executor's health and metrics now (the health aggregator asks
    /// periodically; an executor that does not answer goes stale).
    Health(RpcReplyPort<(ComponentHealth, ExecutorMetrics)>),
    /// Fault injection: panic in the handler, as a bug would.
    Crash(String),
}

/// Where the executor sends autopilot work: the link actor of the moment.
/// The supervisor swaps it when the link restarts; while it is empty the
/// executor's operations fail at once (and are retried by its own rules).
#[derive(Clone, Debug, Default)]
pub struct LinkRef(Arc<RwLock<Option<ActorRef<LinkMsg>>>>);

impl LinkRef {
    pub fn new(link: Option<ActorRef<LinkMsg>>) -> LinkRef {
        LinkRef(Arc::new(RwLock::new(link)))
    }

    pub fn set(&self, link: Option<ActorRef<LinkMsg>>) {
        *self.0.write().unwrap_or_else(|p| p.into_inner()) = link;
    }

    pub fn get(&self) -> Option<ActorRef<LinkMsg>> {
        self.0.read().unwrap_or_else(|p| p.into_inner()).clone()
    }
}

/// Core events reach the executor through a `DerivedActorRef<Event>`, so
/// the link actor publishes them without knowing this message type.
impl From<Event> for ExecutorMsg {
    fn from(event: Event) -> ExecutorMsg {
        ExecutorMsg::Event(event)
    }
}

impl TryFrom<ExecutorMsg> for Event {
    type Error = ExecutorMsg;

    fn try_from(msg: ExecutorMsg) -> Result<Event, ExecutorMsg> {
        match msg {
            ExecutorMsg::Event(event) => Ok(event),
            other => Err(other),
        }
    }
}

/// One output the executor produced (a command or a notice), with when.
#[derive(Clone, Debug, PartialEq)]
pub struct FlightNotice {
    pub at: MonoTime,
    pub output: Output,
}

pub struct ExecutorArgs {
    pub executor: Executor,
    pub link: LinkRef,
    pub services: Arc<dyn FlightServices>,
    pub notices: mpsc::UnboundedSender<FlightNotice>,
    pub clock: ShellClock,
    /// How often `Event::Tick` is fed in.
    pub tick: Duration,
    /// Where the plan on board is recorded; `None`: nowhere.
    pub record: Option<RecordStore>,
}

impl std::fmt::Debug for ExecutorArgs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ExecutorArgs")
            .field("tick", &self.tick)
            .finish_non_exhaustive()
    }
}

#[derive(Debug)]
pub struct ExecutorActor;

pub struct ExecutorState {
    executor: Executor,
    link: LinkRef,
    services: Arc<dyn FlightServices>,
    notices: mpsc::UnboundedSender<FlightNotice>,
    clock: ShellClock,
    latest_telemetry: Telemetry,
    ticker: JoinHandle<()>,
    record: Option<RecordStore>,
    /// The executor's `on_board_version` last written to the record.
    recorded: u64,
}

impl std::fmt::Debug for ExecutorState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ExecutorState")
            .field("state", &self.executor.state())
            .finish_non_exhaustive()
    }
}

impl Actor for ExecutorActor {
    type Msg = ExecutorMsg;
    type State = ExecutorState;
    type Arguments = ExecutorArgs;

    async fn pre_start(
        &self,
        myself: ActorRef<ExecutorMsg>,
        args: ExecutorArgs,
    ) -> Result<ExecutorState, ActorProcessingErr> {
        let ticker = myself.send_interval(args.tick, || ExecutorMsg::Event(Event::Tick));
        Ok(ExecutorState {
            executor: args.executor,
            link: args.link,
            services: args.services,
            notices: args.notices,
            clock: args.clock,
            latest_telemetry: Telemetry::default(),
            ticker,
            record: args.record,
            recorded: 0,
        })
    }

    async fn post_stop(
        &self,
        _myself: ActorRef<ExecutorMsg>,
        state: &mut ExecutorState,
    ) -> Result<(), ActorProcessingErr> {
        state.ticker.abort();
        Ok(())
    }

    async fn handle(
        &self,
        myself: ActorRef<ExecutorMsg>,
        msg: ExecutorMsg,
        state: &mut ExecutorState,
    ) -> Result<(), ActorProcessingErr> {
        match msg {
            ExecutorMsg::Metrics(reply) => {
                let _ = reply.send(state.executor.metrics());
            }
            ExecutorMsg::State(reply) => {
                let _ = reply.send(state.executor.state());
            }
            ExecutorMsg::Flown(reply) => {
                let _ = reply.send(state.executor.flown().clone());
            }
            ExecutorMsg::Health(reply) => {
                let now = state.clock.now();
                let color = state.executor.health();
                let reason = state.executor.health_reason().to_string();
                let health = ComponentHealth {
                    component: Component::Executor,
                    color,
                    reason: Some(reason),
                };
                let _ = reply.send((health, state.executor.metrics_at(now)));
            }
            ExecutorMsg::Crash(why) => panic!("injected fault: {why}"),
            ExecutorMsg::Event(event) => {
                if let Event::Telemetry(t) = &event {
                    state.latest_telemetry = (**t).clone();
                }
                let now = state.clock.now();
                let outputs = state.executor.step(now, event);
                state.record_on_board();
                for output in outputs {
                    if matches!(output, Output::Command(Command::UploadMission { .. })) {
                        state.record_uploading();
                    }
                    state.dispatch(&myself, now, output);
                }
            }
        }
        Ok(())
    }
}

/// Sets `set`, then reads `names`, through the link actor; a name it could not read maps to
/// `None`, and so does every name if the link actor does not answer.
async fn read_params(
    link: &LinkRef,
    fences: Option<Arc<MissionPlan>>,
    set: Vec<(String, f32)>,
    names: Vec<String>,
) -> (AutopilotParams, Option<String>) {
    if names.is_empty() {
        return (AutopilotParams::new(), None);
    }
    let fallback: AutopilotParams = names.iter().map(|n| (n.clone(), None)).collect();
    let Some(link) = link.get() else {
        return (fallback, None);
    };
    ractor::call_t!(
        link,
        LinkMsg::ReadParams,
        READ_PARAMS_TIMEOUT_MS,
        fences,
        set,
        names
    )
    .unwrap_or((fallback, None))
}

/// Every parameter read is bounded by the link's own resends; this bounds
/// the whole call if the link actor is gone.
const READ_PARAMS_TIMEOUT_MS: u64 = 15_000;

impl ExecutorState {
    /// Writes the plan on board when it changed. A failed write cannot
    /// stop the flight: it is logged, and a restart then finds the older
    /// record (or none) and reads the vehicle where it must.
    fn record_on_board(&mut self) {
        let version = self.executor.on_board_version();
        let Some(record) = self.record.as_mut() else {
            return;
        };
        if version == self.recorded {
            return;
        }
        self.recorded = version;
        if let Err(e) = record.on_board(self.executor.on_board()) {
            tracing::error!("writing the flight record {}: {e}", record.path().display());
        }
    }

    /// Writes the plan about to be uploaded, before it is sent.
    fn record_uploading(&mut self) {
        let (Some(record), Some(uploading)) = (self.record.as_mut(), self.executor.uploading())
        else {
            return;
        };
        if let Err(e) = record.uploading(uploading) {
            tracing::error!("writing the flight record {}: {e}", record.path().display());
        }
    }

    fn dispatch(&self, myself: &ActorRef<ExecutorMsg>, at: MonoTime, output: Output) {
        let _ = self.notices.send(FlightNotice {
            at,
            output: output.clone(),
        });
        let Output::Command(command) = output else {
            return;
        };
        match command {
            Command::Autopilot { id, intent } => {
                let sent = self
                    .link
                    .get()
                    .is_some_and(|l| l.cast(LinkMsg::Command { id, intent }).is_ok());
                if !sent {
                    let outcome = CommandOutcome::Failed {
                        reason: "the MAVLink link actor is restarting".into(),
                    };
                    let _ = myself.cast(ExecutorMsg::Event(Event::CommandFinished { id, outcome }));
                }
            }
            Command::UploadMission {
                id,
                plan,
                current_first,
            } => {
                let sent = self.link.get().is_some_and(|l| {
                    l.cast(LinkMsg::Upload {
                        id,
                        plan,
                        current_first,
                    })
                    .is_ok()
                });
                if !sent {
                    let outcome = UploadOutcome::TimedOut;
                    let _ = myself.cast(ExecutorMsg::Event(Event::MissionUploadFinished {
                        id,
                        outcome,
                    }));
                }
            }
            Command::IdentifyMission { id, candidates } => {
                let sent = self
                    .link
                    .get()
                    .is_some_and(|l| l.cast(LinkMsg::Identify { id, candidates }).is_ok());
                if !sent {
                    let matched = Err("the MAVLink link actor is restarting".to_string());
                    let _ =
                        myself.cast(ExecutorMsg::Event(Event::MissionIdentified { id, matched }));
                }
            }
            Command::Cancel { id } => {
                if let Some(l) = self.link.get() {
                    let _ = l.cast(LinkMsg::Cancel { id });
                }
            }
            Command::RequestBitEnvironment {
                id,
                autopilot_params,
                set_params,
                fences,
            } => {
                let services = Arc::clone(&self.services);
                let telemetry = self.latest_telemetry.clone();
                let myself = myself.clone();
                let link = self.link.clone();
                tokio::spawn(async move {
                    let (mut env, (params, refused)) = tokio::join!(
                        services.bit_environment(telemetry),
                        read_params(&link, fences, set_params, autopilot_params)
                    );
                    env.autopilot_params = params;
                    env.backup_fence_refused = refused;
                    let env = Box::new(env);
                    let _ = myself.cast(ExecutorMsg::Event(Event::BitEnvironment { id, env }));
                });
            }
            Command::PushMapObjects { id, mission_id } => {
                let services = Arc::clone(&self.services);
                let myself = myself.clone();
                tokio::spawn(async move {
                    let outcome = services.push_map_objects(mission_id).await;
                    let _ = myself.cast(ExecutorMsg::Event(Event::PostFlightSync { id, outcome }));
                });
            }
        }
    }
}
