//! The scan controller actor: the detection feed and the operator's target
//! decisions in, middle-waypoint hints and target-follow out.
//!
//! The rules are `mxd_core::scan::ScanController`'s; this shell owns the
//! UDP socket of the detection feed (`docs/detection-feed.md`), decodes each
//! datagram with the core's decoder (a bad line is logged and counted, the
//! feed goes on), reads the clocks, and routes what the controller asks
//! for: hints and follow changes to the executor as core `Event`s through an
//! [`EventSink`] (so this actor does not know the executor's message type,
//! and the tree can route to whichever executor is running), and candidates, refusals and confirmed targets to a
//! notice channel for the operator bridge and the post-flight diff. It
//! takes core events too, so it can subscribe to the link for the vehicle's
//! position. Nothing goes through a lossy broadcast: a proposal or a
//! confirmed target must reach the operator and the diff.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use mxd_core::executor::{Event, FlightState};
use mxd_core::scan::feed::{FeedError, FeedLimits, decode_datagram};
use mxd_core::scan::{
    Candidate, Decision, KnownObject, ScanConfig, ScanController, ScanInput, ScanOutput,
};
use ractor::concurrency::JoinHandle;
use ractor::{Actor, ActorProcessingErr, ActorRef, RpcReplyPort};
use tokio::net::UdpSocket;
use tokio::sync::mpsc;

use crate::clock::{ShellClock, unix_now_ms};

/// Messages the scan controller actor accepts.
#[derive(Debug)]
pub enum ScanMsg {
    /// A core event (telemetry gives the vehicle's position; the rest is
    /// ignored), so the actor can subscribe to the link.
    Event(Event),
    /// The executor entered a state.
    FlightState(FlightState),
    /// A verified operator decision.
    Decision(Decision),
    /// A verified operator decision, answered with whether the scan
    /// controller took it (and why not). `flight` is the flight its
    /// candidate id named (`None`: release).
    Decide {
        flight: Option<u64>,
        decision: Decision,
        reply: RpcReplyPort<Result<(), String>>,
    },
    /// The map objects pulled for the mission.
    KnownObjects(Vec<KnownObject>),
    /// One datagram of the detection feed, with the wall clock (Unix ms)
    /// when it arrived.
    Feed {
        bytes: Vec<u8>,
        received_unix_ms: u64,
    },
    /// The candidates, nearest to the flown track first.
    Candidates(RpcReplyPort<Vec<Candidate>>),
    /// How many feed lines were taken and refused so far.
    FeedStats(RpcReplyPort<FeedStats>),
    /// Where the feed socket is bound (a port 0 in the config is chosen
    /// by the system).
    FeedAddr(RpcReplyPort<Option<SocketAddr>>),
    Tick,
}

impl From<Event> for ScanMsg {
    fn from(event: Event) -> ScanMsg {
        ScanMsg::Event(event)
    }
}

impl TryFrom<ScanMsg> for Event {
    type Error = ScanMsg;

    fn try_from(msg: ScanMsg) -> Result<Event, ScanMsg> {
        match msg {
            ScanMsg::Event(event) => Ok(event),
            other => Err(other),
        }
    }
}

/// What the operator bridge and the mission client hear from the scan
/// controller.
#[derive(Clone, Debug, PartialEq)]
pub enum ScanNotice {
    /// A new target for the operator to decide on.
    Proposed(Candidate),
    /// A decision that could not be carried out.
    DecisionRefused { decision: Decision, reason: String },
    /// A confirmed target, for the post-flight MapObjects diff.
    Confirmed(Candidate),
    /// A feed line refused, and why.
    FeedRejected(FeedError),
}

/// Lines of the detection feed taken and refused.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
pub struct FeedStats {
    pub accepted: u64,
    pub rejected: u64,
}

/// Where events for the executor go; `false` when nobody took it.
pub type EventSink = Arc<dyn Fn(Event) -> bool + Send + Sync>;

pub struct ScanArgs {
    pub config: ScanConfig,
    /// Where the detection feed is received; `None` for none (the feed
    /// then comes only as `ScanMsg::Feed`).
    pub feed: Option<SocketAddr>,
    pub limits: FeedLimits,
    /// Hints and follow changes go here.
    pub executor: EventSink,
    pub notices: mpsc::UnboundedSender<ScanNotice>,
    pub clock: ShellClock,
    /// How often follow timeouts and target loss are checked.
    pub tick: Duration,
}

impl std::fmt::Debug for ScanArgs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ScanArgs")
            .field("feed", &self.feed)
            .finish_non_exhaustive()
    }
}

#[derive(Debug)]
pub struct ScanActor;

pub struct ScanState {
    controller: ScanController,
    limits: FeedLimits,
    executor: EventSink,
    notices: mpsc::UnboundedSender<ScanNotice>,
    clock: ShellClock,
    stats: FeedStats,
    ticker: JoinHandle<()>,
    receiver: Option<tokio::task::JoinHandle<()>>,
    feed_addr: Option<SocketAddr>,
}

impl std::fmt::Debug for ScanState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ScanState")
            .field("feed_addr", &self.feed_addr)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl Actor for ScanActor {
    type Msg = ScanMsg;
    type State = ScanState;
    type Arguments = ScanArgs;

    async fn pre_start(
        &self,
        myself: ActorRef<ScanMsg>,
        args: ScanArgs,
    ) -> Result<ScanState, ActorProcessingErr> {
        let (receiver, feed_addr) = match args.feed {
            Some(addr) => {
                let sock = UdpSocket::bind(addr).await.map_err(|e| {
                    ActorProcessingErr::from(format!("detection feed: cannot bind {addr}: {e}"))
                })?;
                let bound = sock.local_addr().ok();
                (Some(tokio::spawn(receive(sock, myself.clone()))), bound)
            }
            None => (None, None),
        };
        let ticker = myself.send_interval(args.tick, || ScanMsg::Tick);
        Ok(ScanState {
            // Each incarnation numbers its candidates as a new flight, so an
            // id from before a restart names nothing now.
            controller: ScanController::for_flight(args.config, unix_now_ms()),
            limits: args.limits,
            executor: args.executor,
            notices: args.notices,
            clock: args.clock,
            stats: FeedStats::default(),
            ticker,
            receiver,
            feed_addr,
        })
    }

    async fn post_stop(
        &self,
        _myself: ActorRef<ScanMsg>,
        state: &mut ScanState,
    ) -> Result<(), ActorProcessingErr> {
        state.ticker.abort();
        if let Some(r) = state.receiver.take() {
            r.abort();
        }
        Ok(())
    }

    async fn handle(
        &self,
        _myself: ActorRef<ScanMsg>,
        msg: ScanMsg,
        state: &mut ScanState,
    ) -> Result<(), ActorProcessingErr> {
        let now = state.clock.now();
        match msg {
            ScanMsg::Event(Event::Telemetry(t)) => {
                if let Some(p) = t.position {
                    let input = ScanInput::Vehicle {
                        position: mxd_core::position::LatLon::new(p.lat_deg, p.lon_deg),
                        alt_rel_m: p.alt_rel_m,
                    };
                    state.step(now, input);
                }
            }
            ScanMsg::Event(_) => {}
            ScanMsg::FlightState(s) => {
                state.step(now, ScanInput::FlightState(s));
            }
            ScanMsg::Decision(d) => {
                state.step(now, ScanInput::Decision(d));
            }
            ScanMsg::Decide {
                flight,
                decision,
                reply,
            } => {
                let outputs = state.controller.decide(now, flight, decision);
                let refused = state.route(outputs);
                let _ = reply.send(refused.map_or(Ok(()), Err));
            }
            ScanMsg::KnownObjects(k) => {
                state.step(now, ScanInput::KnownObjects(k));
            }
            ScanMsg::Feed {
                bytes,
                received_unix_ms,
            } => {
                for line in decode_datagram(&bytes, now, received_unix_ms, state.limits) {
                    match line {
                        Ok(d) => {
                            state.stats.accepted += 1;
                            state.step(now, ScanInput::Detection(d));
                        }
                        Err(e) => {
                            state.stats.rejected += 1;
                            tracing::warn!(error = %e, "detection feed: line refused");
                            let _ = state.notices.send(ScanNotice::FeedRejected(e));
                        }
                    }
                }
            }
            ScanMsg::Candidates(reply) => {
                let _ = reply.send(state.controller.ranked().into_iter().cloned().collect());
            }
            ScanMsg::FeedStats(reply) => {
                let _ = reply.send(state.stats);
            }
            ScanMsg::FeedAddr(reply) => {
                let _ = reply.send(state.feed_addr);
            }
            ScanMsg::Tick => {
                state.step(now, ScanInput::Tick);
            }
        }
        Ok(())
    }
}

impl ScanState {
    /// Steps the controller and routes its outputs; returns the reason a
    /// decision was refused, if one was.
    fn step(&mut self, now: mxd_core::time::MonoTime, input: ScanInput) -> Option<String> {
        let outputs = self.controller.step(now, input);
        self.route(outputs)
    }

    fn route(&mut self, outputs: Vec<ScanOutput>) -> Option<String> {
        let mut refused = None;
        for output in outputs {
            let to_executor = match output {
                ScanOutput::Hint { hint_id, target } => {
                    Some(Event::MiddleWaypointHint { hint_id, target })
                }
                ScanOutput::Follow(e) => Some(Event::TargetFollow(e)),
                ScanOutput::FollowTarget(target) => Some(Event::FollowTarget { target }),
                ScanOutput::Proposed(c) => {
                    let _ = self.notices.send(ScanNotice::Proposed(c));
                    None
                }
                ScanOutput::DecisionRefused { decision, reason } => {
                    refused = Some(reason.clone());
                    let _ = self
                        .notices
                        .send(ScanNotice::DecisionRefused { decision, reason });
                    None
                }
                ScanOutput::Confirmed(c) => {
                    let _ = self.notices.send(ScanNotice::Confirmed(c));
                    None
                }
            };
            if let Some(event) = to_executor
                && !(self.executor)(event)
            {
                tracing::error!(
                    "scan controller: no executor; a hint or follow change was not delivered"
                );
            }
        }
        refused
    }
}

/// Hands every datagram to the actor; ends when the actor is gone.
async fn receive(sock: UdpSocket, actor: ActorRef<ScanMsg>) {
    let mut buf = vec![0u8; 65_536];
    loop {
        let n = match sock.recv(&mut buf).await {
            Ok(n) => n,
            Err(e) => {
                tracing::warn!(error = %e, "detection feed: receive failed");
                continue;
            }
        };
        let msg = ScanMsg::Feed {
            bytes: buf[..n].to_vec(),
            received_unix_ms: unix_now_ms(),
        };
        if actor.send_message(msg).is_err() {
            return;
        }
    }
}
