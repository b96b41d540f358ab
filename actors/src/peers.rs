//! How the tree's children reach each other: [`Peers`], every child's
//! current address, updated by the root on every start and exit, so nobody
//! holds a dead address after a restart.
//!
//! The two children that need their siblings do not see this type: the
//! health aggregator and the operator bridge each name what they need as a
//! trait of their own (`health::HealthPeers`, `operator::BridgePeers`),
//! implemented here. So neither depends on the tree nor on the other, and
//! where the aggregator's colour changes go is the tree's decision.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex, MutexGuard};

use mxd_core::executor::Event;
use mxd_core::health::ComponentHealth;
use mxd_link::LinkHandle;
use ractor::ActorRef;
use tokio::sync::mpsc;

use crate::executor::{ExecutorMsg, LinkRef};
use crate::health::{ChildRestarts, HealthMsg, HealthPeers};
use crate::link::LinkMsg;
use crate::mission::MissionMsg;
use crate::operator::{BridgeEvent, BridgePeers, OperatorMsg};
use crate::scan::ScanMsg;
use crate::telemetry::TelemetryMsg;

/// The running children's addresses (`None`: not running now).
#[derive(Debug, Default)]
pub(crate) struct Refs {
    pub(crate) executor: Option<ActorRef<ExecutorMsg>>,
    pub(crate) link: Option<ActorRef<LinkMsg>>,
    pub(crate) link_handle: Option<LinkHandle>,
    pub(crate) health: Option<ActorRef<HealthMsg>>,
    pub(crate) telemetry: Option<ActorRef<TelemetryMsg>>,
    pub(crate) operator: Option<ActorRef<OperatorMsg>>,
    pub(crate) scan: Option<ActorRef<ScanMsg>>,
    pub(crate) mission: Option<ActorRef<MissionMsg>>,
    pub(crate) health_addr: Option<SocketAddr>,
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
    /// No child running yet; `events` is the operator bridge's lossless
    /// path (`None`: no operator link).
    pub(crate) fn new(
        operator_link_up: Arc<AtomicBool>,
        events: Option<mpsc::UnboundedSender<BridgeEvent>>,
    ) -> Peers {
        Peers {
            refs: Arc::default(),
            link_ref: LinkRef::default(),
            operator_link_up,
            events,
            restarts: Arc::default(),
        }
    }

    pub(crate) fn refs(&self) -> MutexGuard<'_, Refs> {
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

    pub fn scan(&self) -> Option<ActorRef<ScanMsg>> {
        self.refs().scan.clone()
    }

    pub fn mission_client(&self) -> Option<ActorRef<MissionMsg>> {
        self.refs().mission.clone()
    }

    /// Sends `event` to whichever executor is running.
    pub fn to_executor(&self, event: Event) -> bool {
        self.executor()
            .is_some_and(|e| e.cast(ExecutorMsg::Event(event)).is_ok())
    }

    /// Where `/health` and `/metrics` are served, once they are.
    pub fn health_addr(&self) -> Option<SocketAddr> {
        self.refs().health_addr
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

    pub(crate) fn count_restart(&self, child: &str, escalated: bool) {
        let mut r = self.restarts.lock().unwrap_or_else(|p| p.into_inner());
        let entry = r.entry(child.to_string()).or_default();
        if escalated {
            entry.escalated = true;
        } else {
            entry.restarts += 1;
        }
    }
}

impl HealthPeers for Peers {
    fn executor(&self) -> Option<ActorRef<ExecutorMsg>> {
        Peers::executor(self)
    }

    fn link(&self) -> Option<ActorRef<LinkMsg>> {
        Peers::link(self)
    }

    fn link_handle(&self) -> Option<LinkHandle> {
        Peers::link_handle(self)
    }

    fn telemetry(&self) -> Option<ActorRef<TelemetryMsg>> {
        Peers::telemetry(self)
    }

    fn operator(&self) -> Option<ActorRef<OperatorMsg>> {
        Peers::operator(self)
    }

    fn scan(&self) -> Option<ActorRef<ScanMsg>> {
        Peers::scan(self)
    }

    fn mission_client(&self) -> Option<ActorRef<MissionMsg>> {
        Peers::mission_client(self)
    }

    fn restarts(&self) -> BTreeMap<String, ChildRestarts> {
        Peers::restarts(self)
    }

    fn serving_at(&self, addr: SocketAddr) {
        self.refs().health_addr = Some(addr);
    }

    /// To the executor's health gate, and to the operator.
    fn peer_changed(&self, health: &ComponentHealth) {
        if let Some(executor) = Peers::executor(self) {
            let _ = executor.cast(ExecutorMsg::Event(Event::PeerHealth(health.clone())));
        }
        self.tell_operator(BridgeEvent::Health(health.clone()));
    }
}

impl BridgePeers for Peers {
    fn executor(&self) -> Option<ActorRef<ExecutorMsg>> {
        Peers::executor(self)
    }

    fn scan(&self) -> Option<ActorRef<ScanMsg>> {
        Peers::scan(self)
    }

    fn telemetry(&self) -> Option<ActorRef<TelemetryMsg>> {
        Peers::telemetry(self)
    }
}
