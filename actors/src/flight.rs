//! One flight's actors: the link and the executor under a supervisor.
//!
//! The supervisor starts the link first (so a bad connection string or a
//! busy port fails the start with its reason), then the executor wired to
//! it, and subscribes the executor to the link's core events (as a
//! `DerivedActorRef<Event>`, so the link never names the executor). A child
//! that fails or stops stops the flight with the reason recorded:
//! restarting a flight-critical actor mid-air is a policy decision, and that
//! policy is written once, in the pure core, not improvised here.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use mxd_core::executor::Executor;
use mxd_core::telemetry::Telemetry;
use mxd_link::{ConnectionSpec, LinkConfig, LinkHandle};
use ractor::{Actor, ActorProcessingErr, ActorRef, SupervisionEvent, call_t};
use tokio::sync::{mpsc, watch};

use crate::clock::ShellClock;
use crate::executor::{ExecutorActor, ExecutorArgs, ExecutorMsg, FlightNotice};
use crate::link::{LinkActor, LinkArgs, LinkMsg};
use crate::services::FlightServices;

/// Everything needed to start one flight.
pub struct FlightSpec {
    pub connection: ConnectionSpec,
    pub link: LinkConfig,
    pub executor: Executor,
    pub services: Arc<dyn FlightServices>,
    pub clock: ShellClock,
    pub tick: Duration,
}

impl std::fmt::Debug for FlightSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FlightSpec")
            .field("connection", &self.connection)
            .finish_non_exhaustive()
    }
}

/// A running flight.
#[derive(Debug)]
pub struct Flight {
    pub supervisor: ActorRef<()>,
    pub executor: ActorRef<ExecutorMsg>,
    pub link: ActorRef<LinkMsg>,
    pub link_handle: LinkHandle,
    /// Every command the executor produced, in order.
    pub notices: mpsc::UnboundedReceiver<FlightNotice>,
    pub telemetry: watch::Receiver<Telemetry>,
    /// Why the supervisor stopped, once it has.
    pub stop_reason: Arc<Mutex<Option<String>>>,
    join: ractor::concurrency::JoinHandle<()>,
}

#[derive(Debug, thiserror::Error)]
pub enum FlightStartError {
    #[error("starting the flight supervisor: {0}")]
    Spawn(#[from] ractor::SpawnErr),
    #[error("asking the link for its handle: {0}")]
    Handle(String),
}

impl Flight {
    /// Starts the supervisor, the link and the executor.
    pub async fn start(spec: FlightSpec) -> Result<Flight, FlightStartError> {
        let (notices_tx, notices) = mpsc::unbounded_channel();
        let stop_reason = Arc::new(Mutex::new(None));
        let (ready_tx, ready_rx) = tokio::sync::oneshot::channel();
        let args = SupervisorArgs {
            spec: Mutex::new(Some(spec)),
            notices: notices_tx,
            stop_reason: Arc::clone(&stop_reason),
            ready: Mutex::new(Some(ready_tx)),
        };
        let (supervisor, join) = Actor::spawn(None, FlightSupervisor, args).await?;
        let (link, executor) = ready_rx
            .await
            .map_err(|_| FlightStartError::Handle("supervisor stopped during start".into()))?;
        let link_handle = call_t!(link, LinkMsg::Handle, 5_000)
            .map_err(|e| FlightStartError::Handle(e.to_string()))?;
        let telemetry = link_handle.telemetry();
        Ok(Flight {
            supervisor,
            executor,
            link,
            link_handle,
            notices,
            telemetry,
            stop_reason,
            join,
        })
    }

    /// Stops every actor of the flight and waits for them.
    pub async fn stop(self) {
        self.supervisor.stop(Some("flight finished".into()));
        let _ = self.join.await;
    }
}

/// Tells `Flight::start` the children's addresses once both are up.
type ReadySender = tokio::sync::oneshot::Sender<(ActorRef<LinkMsg>, ActorRef<ExecutorMsg>)>;

struct SupervisorArgs {
    spec: Mutex<Option<FlightSpec>>,
    notices: mpsc::UnboundedSender<FlightNotice>,
    stop_reason: Arc<Mutex<Option<String>>>,
    ready: Mutex<Option<ReadySender>>,
}

struct FlightSupervisor;

struct SupervisorState {
    stop_reason: Arc<Mutex<Option<String>>>,
}

impl Actor for FlightSupervisor {
    type Msg = ();
    type State = SupervisorState;
    type Arguments = SupervisorArgs;

    async fn pre_start(
        &self,
        myself: ActorRef<()>,
        args: SupervisorArgs,
    ) -> Result<SupervisorState, ActorProcessingErr> {
        let spec = args
            .spec
            .lock()
            .map_err(|_| "flight spec lock poisoned")?
            .take()
            .ok_or("flight spec already used")?;
        let link_args = LinkArgs {
            spec: spec.connection,
            config: spec.link,
        };
        let (link, _) = Actor::spawn_linked(None, LinkActor, link_args, myself.get_cell()).await?;
        let executor_args = ExecutorArgs {
            executor: spec.executor,
            link: crate::executor::LinkRef::new(Some(link.clone())),
            services: spec.services,
            notices: args.notices,
            clock: spec.clock,
            tick: spec.tick,
            record: None,
        };
        let (executor, _) =
            Actor::spawn_linked(None, ExecutorActor, executor_args, myself.get_cell()).await?;
        link.cast(LinkMsg::Subscribe(executor.get_derived()))?;
        if let Some(ready) = args.ready.lock().map_err(|_| "ready lock poisoned")?.take() {
            let _ = ready.send((link, executor));
        }
        Ok(SupervisorState {
            stop_reason: args.stop_reason,
        })
    }

    async fn handle_supervisor_evt(
        &self,
        myself: ActorRef<()>,
        event: SupervisionEvent,
        state: &mut SupervisorState,
    ) -> Result<(), ActorProcessingErr> {
        let reason = match event {
            SupervisionEvent::ActorFailed(cell, err) => {
                Some(format!("actor {} failed: {err}", cell.get_id()))
            }
            SupervisionEvent::ActorTerminated(cell, _, reason) => Some(format!(
                "actor {} stopped: {}",
                cell.get_id(),
                reason.unwrap_or_else(|| "no reason given".into())
            )),
            _ => None,
        };
        if let Some(reason) = reason {
            tracing::error!("{reason}; stopping the flight");
            if let Ok(mut slot) = state.stop_reason.lock() {
                slot.get_or_insert(reason.clone());
            }
            myself.stop(Some(reason));
        }
        Ok(())
    }
}
