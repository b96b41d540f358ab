//! The link actor: the flight-controller connection as an actor.
//!
//! It owns an `mxd_link` connection and does three things: forwards what the
//! vehicle says (link up/lost, telemetry snapshots, waypoint reached) to its
//! subscribers as core `Event`s; runs autopilot commands and uploads, each in
//! its own task so a slow mission transfer never holds up telemetry; and
//! answers every one of them with a typed outcome that echoes the request's
//! id. The translation between intents and `mxd_link`'s calls is the only
//! logic here. An operation the requester gave up on is cancelled by its
//! id: its task is aborted, which drops the protocol transaction inside
//! the receive loop, so the vehicle is sent nothing more for it and a late
//! success is never reported.
//!
//! Subscribers are `DerivedActorRef<Event>`s: the link knows that someone
//! takes core events, not who, so it does not depend on the executor actor
//! (the executor sending `LinkMsg` here is the one allowed direction). A
//! derived ref rather than a channel because the event lands straight in
//! the subscriber's own mailbox, unbounded and in order with its timer
//! ticks and operator messages, with no forwarding task to keep alive, and
//! a stopped subscriber shows up as a failed send and is dropped. Nothing
//! goes through ractor's `OutputPort`, which drops messages for a slow
//! subscriber.

use std::sync::Arc;
use std::time::Duration;

use mxd_core::bit::params::AutopilotParams;
use mxd_core::executor::{CommandOutcome, Event, LinkQuality, MissionRejection, UploadOutcome};
use mxd_core::intent::{Intent, OpId};
use mxd_core::mission::MissionPlan;
use mxd_core::telemetry::Telemetry;
use mxd_link::param::ParamName;
use mxd_link::{
    CommandReply, ConnectionSpec, Link, LinkConfig, LinkEvent, LinkEvents, LinkHandle,
    MissionAckError, MissionError, UploadError, UploadResult,
};
use ractor::{Actor, ActorProcessingErr, ActorRef, DerivedActorRef, RpcReplyPort};
use tokio::sync::mpsc;
use tokio::task::JoinHandle;

/// Messages the link actor accepts.
#[derive(Debug)]
pub enum LinkMsg {
    /// Send this subscriber every vehicle event and telemetry snapshot, and
    /// the outcome of every command and upload.
    Subscribe(DerivedActorRef<Event>),
    /// Ask the autopilot; answered by `Event::CommandFinished` with `id`.
    Command { id: OpId, intent: Intent },
    /// Upload mission, fence and rally, then read the mission back;
    /// answered by `Event::MissionUploadFinished` with `id`.
    Upload {
        id: OpId,
        plan: Arc<MissionPlan>,
        /// Make this plan index current before the read-back (a patch).
        current_first: Option<u16>,
    },
    /// Read the vehicle's mission and say which of these plans it is;
    /// answered by `Event::MissionIdentified` with `id`.
    Identify {
        id: OpId,
        candidates: Vec<Arc<MissionPlan>>,
    },
    /// The requester gave up on operation `id`: abort its task, which
    /// drops its protocol transaction (no more frames for it), and send
    /// no outcome for it.
    Cancel { id: OpId },
    /// Also send every raw link event (including STATUSTEXT) here, for
    /// progress displays and flight records.
    Observe(mpsc::UnboundedSender<LinkEvent>),
    /// The underlying handle, for callers that watch telemetry or stats.
    Handle(RpcReplyPort<LinkHandle>),
    /// Put the plan's fence and rally lists on the vehicle, if one is
    /// given, and only then set the first list's parameters (a refusal is
    /// logged: the read says what the vehicle kept); then read the second's.
    /// A name that could not be read (or is not a parameter name) comes
    /// back as `None`; a list that did not go up, as its reason, with
    /// nothing set.
    ReadParams(
        Option<Arc<MissionPlan>>,
        Vec<(String, f32)>,
        Vec<String>,
        RpcReplyPort<(AutopilotParams, Option<String>)>,
    ),
    /// From the actor's own forwarding task.
    Inbound(Inbound),
    /// Answered at once: the health aggregator's liveness probe, with the
    /// last autopilot command's round trip.
    Ping(RpcReplyPort<LinkProbe>),
    /// Fault injection: panic in the handler, as a bug would.
    Crash(String),
}

/// What the forwarding task hands to the actor.
#[derive(Debug)]
pub enum Inbound {
    Vehicle(LinkEvent),
    Telemetry(Box<Telemetry>),
    /// What the link measured of itself over the last window.
    Quality(LinkQuality),
    /// The link's event channel closed: the receive loop has stopped.
    Closed,
}

/// The link actor's answer to a probe.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LinkProbe {
    /// Request to final answer of the last autopilot command the autopilot
    /// accepted (COMMAND_LONG out, COMMAND_ACK ACCEPTED in), milliseconds.
    pub command_rtt_ms_last: Option<u64>,
}

/// How to open the connection.
#[derive(Clone, Debug)]
pub struct LinkArgs {
    pub spec: ConnectionSpec,
    pub config: LinkConfig,
}

#[derive(Debug)]
pub struct LinkActor;

#[derive(Debug)]
pub struct LinkActorState {
    handle: LinkHandle,
    subscribers: Vec<DerivedActorRef<Event>>,
    observers: Vec<mpsc::UnboundedSender<LinkEvent>>,
    /// What the vehicle said before anyone subscribed (the first HEARTBEAT
    /// can beat the executor's subscription), delivered on `Subscribe`.
    early: Vec<Event>,
    forwarder: JoinHandle<()>,
    /// Milliseconds + 1 of the last accepted command's round trip (0: none yet).
    rtt_ms_plus_one: Arc<std::sync::atomic::AtomicU64>,
    /// The task of every operation still running, by id, for `Cancel`.
    tasks: std::collections::HashMap<OpId, tokio::task::AbortHandle>,
}

/// Early events kept at most; telemetry snapshots supersede each other, so
/// only link and waypoint events really need the room.
const EARLY_EVENTS_MAX: usize = 256;

impl Actor for LinkActor {
    type Msg = LinkMsg;
    type State = LinkActorState;
    type Arguments = LinkArgs;

    async fn pre_start(
        &self,
        myself: ActorRef<LinkMsg>,
        args: LinkArgs,
    ) -> Result<LinkActorState, ActorProcessingErr> {
        let (handle, events) = Link::connect(&args.spec, args.config).await?;
        let rtt_ms_plus_one = Arc::default();
        let forwarder = tokio::spawn(forward(
            handle.clone(),
            events,
            myself,
            Arc::clone(&rtt_ms_plus_one),
        ));
        Ok(LinkActorState {
            handle,
            subscribers: Vec::new(),
            observers: Vec::new(),
            early: Vec::new(),
            forwarder,
            rtt_ms_plus_one,
            tasks: std::collections::HashMap::new(),
        })
    }

    async fn post_stop(
        &self,
        _myself: ActorRef<LinkMsg>,
        state: &mut LinkActorState,
    ) -> Result<(), ActorProcessingErr> {
        state.forwarder.abort();
        state.handle.shutdown().await;
        Ok(())
    }

    async fn handle(
        &self,
        _myself: ActorRef<LinkMsg>,
        msg: LinkMsg,
        state: &mut LinkActorState,
    ) -> Result<(), ActorProcessingErr> {
        match msg {
            LinkMsg::Subscribe(subscriber) => {
                for event in state.early.drain(..) {
                    let _ = subscriber.send_message(event);
                }
                state.subscribers.push(subscriber);
            }
            LinkMsg::Observe(observer) => state.observers.push(observer),
            LinkMsg::Handle(reply) => {
                let _ = reply.send(state.handle.clone());
            }
            LinkMsg::Ping(reply) => {
                let v = state
                    .rtt_ms_plus_one
                    .load(std::sync::atomic::Ordering::Relaxed);
                let _ = reply.send(LinkProbe {
                    command_rtt_ms_last: v.checked_sub(1),
                });
            }
            LinkMsg::Crash(why) => panic!("injected fault: {why}"),
            LinkMsg::Inbound(Inbound::Closed) => {
                return Err("the MAVLink receive loop stopped".into());
            }
            LinkMsg::Inbound(inbound) => {
                if let Inbound::Vehicle(event) = &inbound {
                    state.observers.retain(|o| o.send(event.clone()).is_ok());
                }
                if let Some(event) = vehicle_event(inbound) {
                    state.publish(event);
                }
            }
            LinkMsg::Command { id, intent } => {
                let handle = state.handle.clone();
                let subscribers = state.subscribers.clone();
                let rtt = Arc::clone(&state.rtt_ms_plus_one);
                let task = tokio::spawn(async move {
                    let sent = tokio::time::Instant::now();
                    let outcome = command_outcome(handle.command(intent).await);
                    if outcome == CommandOutcome::Accepted {
                        let ms = u64::try_from(sent.elapsed().as_millis()).unwrap_or(u64::MAX);
                        rtt.store(ms.saturating_add(1), std::sync::atomic::Ordering::Relaxed);
                    }
                    publish_to(&subscribers, Event::CommandFinished { id, outcome });
                });
                state.track(id, &task);
            }
            LinkMsg::ReadParams(fences, mut set, names, reply) => {
                let handle = state.handle.clone();
                tokio::spawn(async move {
                    let mut refused = None;
                    if let Some(plan) = fences {
                        match handle.upload_fence_and_rally(&plan).await {
                            Ok((fence, rally)) => tracing::info!(
                                "{fence} fence and {rally} rally items on the vehicle for its own fence"
                            ),
                            Err(e) => {
                                tracing::warn!("the backup fence's lists: {e}");
                                refused = Some(e.to_string());
                                set.clear();
                            }
                        }
                    }
                    for (name, value) in set {
                        let done = match ParamName::new(&name) {
                            Ok(param) => handle.set_param(&param, value).await.map(|_| ()),
                            Err(e) => Err(e),
                        };
                        match done {
                            Ok(()) => tracing::info!("set {name} to {value}"),
                            Err(e) => tracing::warn!("setting {name} to {value}: {e}"),
                        }
                    }
                    let mut read = AutopilotParams::new();
                    for name in names {
                        let value = match ParamName::new(&name) {
                            Ok(param) => match handle.read_param(&param).await {
                                Ok(v) => Some(v.value),
                                Err(e) => {
                                    tracing::warn!("reading {name}: {e}");
                                    None
                                }
                            },
                            Err(e) => {
                                tracing::warn!("{e}");
                                None
                            }
                        };
                        read.insert(name, value);
                    }
                    let _ = reply.send((read, refused));
                });
            }
            LinkMsg::Upload {
                id,
                plan,
                current_first,
            } => {
                let handle = state.handle.clone();
                let subscribers = state.subscribers.clone();
                let task = tokio::spawn(async move {
                    let outcome = upload_outcome(
                        handle.upload_plan_current_first(&plan, current_first).await,
                    );
                    publish_to(&subscribers, Event::MissionUploadFinished { id, outcome });
                });
                state.track(id, &task);
            }
            LinkMsg::Identify { id, candidates } => {
                let handle = state.handle.clone();
                let subscribers = state.subscribers.clone();
                let task = tokio::spawn(async move {
                    let plans: Vec<&MissionPlan> = candidates.iter().map(AsRef::as_ref).collect();
                    let matched = handle
                        .identify_mission(&plans)
                        .await
                        .map_err(|e| e.to_string());
                    publish_to(&subscribers, Event::MissionIdentified { id, matched });
                });
                state.track(id, &task);
            }
            LinkMsg::Cancel { id } => {
                if let Some(task) = state.tasks.remove(&id) {
                    task.abort();
                    tracing::info!("operation {id:?} cancelled by the executor");
                }
            }
        }
        Ok(())
    }
}

/// A link actor that fails ends without `post_stop`: its state is dropped
/// instead, and with it the connection (so a restart can bind again).
impl Drop for LinkActorState {
    fn drop(&mut self) {
        self.forwarder.abort();
        let handle = self.handle.clone();
        if let Ok(rt) = tokio::runtime::Handle::try_current() {
            rt.spawn(async move { handle.shutdown().await });
        }
    }
}

impl LinkActorState {
    fn track(&mut self, id: OpId, task: &JoinHandle<()>) {
        self.tasks.retain(|_, t| !t.is_finished());
        self.tasks.insert(id, task.abort_handle());
    }

    fn publish(&mut self, event: Event) {
        if !self.subscribers.is_empty() {
            self.subscribers
                .retain(|s| s.send_message(event.clone()).is_ok());
            return;
        }
        if matches!(event, Event::Telemetry(_)) {
            self.early.retain(|e| !matches!(e, Event::Telemetry(_)));
        }
        if self.early.len() < EARLY_EVENTS_MAX {
            self.early.push(event);
        }
    }
}

fn publish_to(subscribers: &[DerivedActorRef<Event>], event: Event) {
    for subscriber in subscribers {
        let _ = subscriber.send_message(event.clone());
    }
}

/// Reads the link's events and telemetry and hands them to the actor, so
/// the actor's mailbox is the one ordered stream of what the vehicle said.
/// How often the link's round trip and loss are reported.
const QUALITY_EVERY: Duration = Duration::from_secs(2);

async fn forward(
    handle: LinkHandle,
    mut events: LinkEvents,
    myself: ActorRef<LinkMsg>,
    rtt_ms_plus_one: Arc<std::sync::atomic::AtomicU64>,
) {
    let mut telemetry = handle.telemetry();
    let mut quality = tokio::time::interval(QUALITY_EVERY);
    let mut window = handle.stats();
    loop {
        // In order, not at random, so a flight on a virtual clock replays.
        let inbound = tokio::select! {
            biased;
            _ = quality.tick() => {
                let now = handle.stats();
                let Some(loss) = now.loss_since(&window) else { continue };
                window = now;
                let rtt_ms = rtt_ms_plus_one
                    .load(std::sync::atomic::Ordering::Relaxed)
                    .saturating_sub(1);
                Inbound::Quality(LinkQuality {
                    rtt: Duration::from_millis(rtt_ms),
                    loss,
                })
            }
            event = events.recv() => match event {
                Some(event) => Inbound::Vehicle(event),
                None => Inbound::Closed,
            },
            changed = telemetry.changed() => match changed {
                Ok(()) => Inbound::Telemetry(Box::new(telemetry.borrow_and_update().clone())),
                Err(_) => Inbound::Closed,
            },
        };
        let closed = matches!(inbound, Inbound::Closed);
        if myself.cast(LinkMsg::Inbound(inbound)).is_err() || closed {
            return;
        }
    }
}

fn vehicle_event(inbound: Inbound) -> Option<Event> {
    match inbound {
        Inbound::Telemetry(t) => Some(Event::Telemetry(t)),
        Inbound::Quality(q) => Some(Event::LinkQuality(q)),
        Inbound::Vehicle(LinkEvent::Up { autopilot, .. }) => {
            Some(Event::AutopilotLinkUp { autopilot })
        }
        Inbound::Vehicle(LinkEvent::Lost) => Some(Event::AutopilotLinkLost),
        Inbound::Vehicle(LinkEvent::WaypointReached { plan_index }) => {
            Some(Event::WaypointReached { plan_index })
        }
        Inbound::Vehicle(LinkEvent::StatusText { severity, text }) => {
            tracing::info!(target: "autopilot", ?severity, "{text}");
            None
        }
        Inbound::Vehicle(LinkEvent::Refused { what }) => {
            tracing::warn!(target: "autopilot", "refused on the autopilot link: {what}");
            Some(Event::AutopilotLinkRefused { what })
        }
        Inbound::Closed => None,
    }
}

fn command_outcome(result: CommandReply) -> CommandOutcome {
    match result {
        CommandReply::Accepted => CommandOutcome::Accepted,
        CommandReply::Denied {
            result,
            status_text,
        } => CommandOutcome::Denied {
            reason: Some(match status_text {
                Some(text) => format!("{result:?}: {text}"),
                None => format!("{result:?}"),
            }),
        },
        CommandReply::TimedOut => CommandOutcome::TimedOut,
        CommandReply::NotSent(reason) => CommandOutcome::Failed {
            reason: reason.to_string(),
        },
    }
}

fn upload_outcome(result: UploadResult) -> UploadOutcome {
    let error = match result {
        Ok(_) => return UploadOutcome::Verified,
        Err(error) => error,
    };
    let reason = match error {
        UploadError::Mismatch(m) => MissionRejection::VerifyMismatch {
            difference: m.to_string(),
        },
        UploadError::Transfer(MissionError::Nack { code, .. }) => rejection(code),
        UploadError::Transfer(MissionError::TooManyItems { .. }) => MissionRejection::NoSpace,
        UploadError::Transfer(e @ (MissionError::Decode { .. } | MissionError::Encode { .. })) => {
            MissionRejection::VerifyMismatch {
                difference: e.to_string(),
            }
        }
        UploadError::Transfer(
            MissionError::TimedOut { .. } | MissionError::NoVehicle | MissionError::LinkClosed,
        ) => return UploadOutcome::TimedOut,
    };
    UploadOutcome::Rejected { reason }
}

fn rejection(code: MissionAckError) -> MissionRejection {
    match code {
        MissionAckError::Error => MissionRejection::Error,
        MissionAckError::UnsupportedFrame => MissionRejection::UnsupportedFrame,
        MissionAckError::Unsupported => MissionRejection::Unsupported,
        MissionAckError::NoSpace => MissionRejection::NoSpace,
        MissionAckError::InvalidSequence => MissionRejection::InvalidSequence,
        MissionAckError::Denied => MissionRejection::Denied,
        MissionAckError::OperationCancelled => MissionRejection::Cancelled,
        MissionAckError::Invalid => MissionRejection::Other(5),
        MissionAckError::InvalidParam { param } => MissionRejection::Other(5 + param),
    }
}

#[cfg(test)]
mod tests {
    use mxd_link::MissionKind;

    use super::*;

    #[test]
    fn nacks_keep_their_meaning() {
        let nack = |code| {
            upload_outcome(Err(UploadError::Transfer(MissionError::Nack {
                kind: MissionKind::Mission,
                code,
            })))
        };
        assert_eq!(
            nack(MissionAckError::NoSpace),
            UploadOutcome::Rejected {
                reason: MissionRejection::NoSpace
            }
        );
        assert_eq!(
            nack(MissionAckError::OperationCancelled),
            UploadOutcome::Rejected {
                reason: MissionRejection::Cancelled
            }
        );
        assert_eq!(
            upload_outcome(Err(UploadError::Transfer(MissionError::NoVehicle))),
            UploadOutcome::TimedOut
        );
    }

    #[test]
    fn denial_reason_carries_the_autopilot_text() {
        let outcome = command_outcome(CommandReply::Denied {
            result: mxd_link::CommandDenial::Failed,
            status_text: Some("Arm: Need Position Estimate".into()),
        });
        let CommandOutcome::Denied {
            reason: Some(reason),
        } = outcome
        else {
            panic!("{outcome:?}")
        };
        assert!(reason.contains("Need Position Estimate"), "{reason}");
    }
}
