//! The mission client actor: F8 as an actor.
//!
//! `mxd_mission_client::MissionClient` does the work (HTTP, cache, the
//! write-ahead outbox); this shell gives it one owner and a timer. It
//! answers the pre-flight pull (for the BIT's MapObjects line and the scan
//! controller's known objects), keeps the flight's diff as confirmed
//! targets arrive, pushes it after landing and answers the executor's
//! post-flight step at once (delivered, or persisted with the reason: the
//! executor reaches DONE either way), then retries what is pending on the
//! outbox's own schedule. Every push event goes to the notice channel, so
//! the operator hears of a diff given up on or refused; none goes through
//! a lossy broadcast.

use std::sync::Arc;
use std::time::Duration;

use mxd_core::executor::SyncOutcome;
use mxd_core::mission::{Mission, MissionId};
use mxd_core::scan::Candidate;
use mxd_core::time::MonoTime;
use mxd_mission_client::{
    FlightRecorder, MapObject, MissionClient, ObjectStatus, PendingStatus, Position, PullReport,
    PushEvent,
};
use ractor::concurrency::JoinHandle;
use ractor::{Actor, ActorProcessingErr, ActorRef, RpcReplyPort};
use tokio::sync::mpsc;

use crate::clock::{ShellClock, unix_now_ms};

/// Messages the mission client actor accepts.
#[derive(Debug)]
pub enum MissionMsg {
    /// The pre-flight pull for the mission's area (fresh, else the cache).
    Pull {
        mission: Box<Mission>,
        reply: RpcReplyPort<PullReport>,
    },
    /// A flight of this mission begins: a fresh diff with its own key.
    BeginFlight(MissionId),
    /// The operator confirmed this target: it goes into the flight's diff.
    Confirmed(Box<Candidate>),
    /// The post-flight push of the flight's diff; answered once the diff
    /// is delivered or durably pending.
    Push(RpcReplyPort<SyncOutcome>),
    /// Every diff not yet acknowledged.
    Pending(RpcReplyPort<Vec<PendingStatus>>),
    /// From the actor's timer: retry what is due.
    RetryTick,
}

/// What the operator bridge and the logs hear from the mission client.
#[derive(Clone, Debug, PartialEq)]
pub enum MissionNotice {
    Push(PushEvent),
    /// A confirmed target the diff could not take, and why.
    ObjectRefused {
        candidate: u64,
        reason: String,
    },
}

pub struct MissionArgs {
    pub client: Arc<MissionClient>,
    pub notices: mpsc::UnboundedSender<MissionNotice>,
    pub clock: ShellClock,
    /// How often the outbox is checked for due retries.
    pub retry_check: Duration,
}

impl std::fmt::Debug for MissionArgs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MissionArgs")
            .field("retry_check", &self.retry_check)
            .finish_non_exhaustive()
    }
}

#[derive(Debug)]
pub struct MissionClientActor;

pub struct MissionState {
    client: Arc<MissionClient>,
    notices: mpsc::UnboundedSender<MissionNotice>,
    clock: ShellClock,
    flight: Option<FlightRecorder>,
    ticker: JoinHandle<()>,
}

impl std::fmt::Debug for MissionState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MissionState")
            .field("flight", &self.flight.as_ref().map(|r| r.idempotency_key()))
            .finish_non_exhaustive()
    }
}

impl Actor for MissionClientActor {
    type Msg = MissionMsg;
    type State = MissionState;
    type Arguments = MissionArgs;

    async fn pre_start(
        &self,
        myself: ActorRef<MissionMsg>,
        args: MissionArgs,
    ) -> Result<MissionState, ActorProcessingErr> {
        // Diffs left pending by an earlier run are due now.
        let _ = myself.send_message(MissionMsg::RetryTick);
        let ticker = myself.send_interval(args.retry_check, || MissionMsg::RetryTick);
        Ok(MissionState {
            client: args.client,
            notices: args.notices,
            clock: args.clock,
            flight: None,
            ticker,
        })
    }

    async fn post_stop(
        &self,
        _myself: ActorRef<MissionMsg>,
        state: &mut MissionState,
    ) -> Result<(), ActorProcessingErr> {
        state.ticker.abort();
        Ok(())
    }

    async fn handle(
        &self,
        _myself: ActorRef<MissionMsg>,
        msg: MissionMsg,
        state: &mut MissionState,
    ) -> Result<(), ActorProcessingErr> {
        match msg {
            MissionMsg::Pull { mission, reply } => {
                let report = state.client.pull_map_objects(&mission).await;
                if let Some(e) = &report.cache_error {
                    tracing::warn!("map objects pulled but not cached: {e}");
                }
                let _ = reply.send(report);
            }
            MissionMsg::BeginFlight(mission_id) => {
                state.flight = Some(state.client.begin_flight(&mission_id));
            }
            MissionMsg::Confirmed(candidate) => state.record(&candidate),
            MissionMsg::Push(reply) => {
                let Some(flight) = state.flight.take() else {
                    let _ = reply.send(SyncOutcome::Persisted {
                        reason: "no flight was begun: nothing to push".to_string(),
                    });
                    return Ok(());
                };
                let report = state.client.push_flight(flight.diff()).await;
                if let Some(event) = report.event {
                    state.notify(event);
                }
                let _ = reply.send(report.outcome);
            }
            MissionMsg::Pending(reply) => {
                let _ = reply.send(state.client.pending());
            }
            MissionMsg::RetryTick => {
                let due = state
                    .client
                    .next_retry_at()
                    .is_some_and(|at| at <= state.client.pusher().clock().now());
                if due {
                    for event in state.client.retry_due().await {
                        state.notify(event);
                    }
                }
            }
        }
        Ok(())
    }
}

impl MissionState {
    fn record(&mut self, c: &Candidate) {
        let Some(flight) = self.flight.as_mut() else {
            tracing::warn!(
                candidate = c.id.0,
                "a target was confirmed outside a flight"
            );
            return;
        };
        let now = self.clock.now();
        let unix =
            |at: MonoTime| unix_now_ms().saturating_sub(now.as_ms().saturating_sub(at.as_ms()));
        let object = MapObject {
            id: format!("{}.target-{}", flight.idempotency_key(), c.id.0),
            class: c.class.clone(),
            position: Position {
                lat: c.position.lat_deg,
                lon: c.position.lon_deg,
            },
            confidence: c.confidence,
            first_seen_unix_ms: unix(c.first_seen),
            last_seen_unix_ms: unix(c.last_seen),
            status: ObjectStatus::Confirmed,
            source_mission: flight.mission_id().0.clone(),
        };
        if let Err(e) = flight.record(object) {
            let _ = self.notices.send(MissionNotice::ObjectRefused {
                candidate: c.id.0,
                reason: e.to_string(),
            });
        }
    }

    fn notify(&self, event: PushEvent) {
        match &event {
            PushEvent::Delivered { key, attempts, .. } => {
                tracing::info!(key, attempts, "map objects diff delivered");
            }
            PushEvent::RetryScheduled { key, reason, .. } => {
                tracing::warn!(key, reason, "map objects push failed; retry scheduled");
            }
            PushEvent::GaveUp { key, reason, .. } | PushEvent::Rejected { key, reason, .. } => {
                tracing::error!(key, reason, "map objects diff not delivered; kept on disk");
            }
        }
        let _ = self.notices.send(MissionNotice::Push(event));
    }
}
