//! The telemetry stream actor: the link's telemetry snapshot, forwarded to
//! each subscriber at the subscriber's own rate.
//!
//! The link publishes every snapshot into a `watch` channel; this actor
//! samples it for each subscriber on that subscriber's interval and puts
//! the sample into the subscriber's own `watch` slot. A slow subscriber
//! therefore loses old samples (the slot holds the newest only) and can
//! never hold up the link or another subscriber: nothing here waits for a
//! reader. The operator overlay (5 Hz by default) is one subscriber; the
//! scan controller and the movement detector are others.
//!
//! When the link restarts, the supervisor hands this actor the new link's
//! channel (`TelemetryMsg::Source`) and every subscriber keeps its slot.

use std::time::Duration;

use mxd_core::telemetry::Telemetry;
use ractor::{Actor, ActorProcessingErr, ActorRef, RpcReplyPort};
use tokio::sync::watch;
use tokio::task::JoinHandle;

/// Messages the telemetry stream accepts.
#[derive(Debug)]
pub enum TelemetryMsg {
    /// The link's snapshot channel (at start, and after a link restart).
    Source(watch::Receiver<Telemetry>),
    /// Receive the newest snapshot at most `rate_hz` times a second.
    Subscribe {
        name: String,
        rate_hz: f64,
        reply: RpcReplyPort<watch::Receiver<Telemetry>>,
    },
    /// Samples forwarded so far, per subscriber.
    Stats(RpcReplyPort<Vec<(String, u64)>>),
    /// Answered at once: the health aggregator's liveness probe.
    Ping(RpcReplyPort<()>),
    /// Fault injection: panic in the handler, as a bug would.
    Crash(String),
}

#[derive(Debug)]
pub struct TelemetryActor;

/// Fastest rate a subscriber may ask for (the link's own stream is 10–50 Hz).
pub const RATE_HZ_MAX: f64 = 100.0;

#[derive(Debug)]
struct Subscriber {
    name: String,
    slot: watch::Sender<Telemetry>,
    forwarded: std::sync::Arc<std::sync::atomic::AtomicU64>,
    task: JoinHandle<()>,
}

#[derive(Debug)]
pub struct TelemetryState {
    /// Replaced when the link restarts; subscriber tasks read the newest.
    source: watch::Sender<watch::Receiver<Telemetry>>,
    subscribers: Vec<Subscriber>,
}

impl Drop for TelemetryState {
    fn drop(&mut self) {
        for s in &self.subscribers {
            s.task.abort();
        }
    }
}

impl Actor for TelemetryActor {
    type Msg = TelemetryMsg;
    type State = TelemetryState;
    type Arguments = Option<watch::Receiver<Telemetry>>;

    async fn pre_start(
        &self,
        _myself: ActorRef<TelemetryMsg>,
        source: Option<watch::Receiver<Telemetry>>,
    ) -> Result<TelemetryState, ActorProcessingErr> {
        let source = source.unwrap_or_else(|| watch::channel(Telemetry::default()).1);
        Ok(TelemetryState {
            source: watch::channel(source).0,
            subscribers: Vec::new(),
        })
    }

    async fn handle(
        &self,
        _myself: ActorRef<TelemetryMsg>,
        msg: TelemetryMsg,
        state: &mut TelemetryState,
    ) -> Result<(), ActorProcessingErr> {
        match msg {
            TelemetryMsg::Source(source) => {
                state.source.send_replace(source);
            }
            TelemetryMsg::Subscribe {
                name,
                rate_hz,
                reply,
            } => {
                let rate_hz = if rate_hz.is_finite() && rate_hz > 0.0 {
                    rate_hz.min(RATE_HZ_MAX)
                } else {
                    1.0
                };
                let period = Duration::from_secs_f64(1.0 / rate_hz);
                let initial = state.source.borrow().borrow().clone();
                let (slot, rx) = watch::channel(initial);
                let forwarded = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
                let task = tokio::spawn(sample(
                    state.source.subscribe(),
                    slot.clone(),
                    period,
                    std::sync::Arc::clone(&forwarded),
                ));
                state.subscribers.retain(|s| {
                    let keep = !s.slot.is_closed();
                    if !keep {
                        s.task.abort();
                    }
                    keep
                });
                tracing::debug!(%name, ?period, "telemetry subscriber");
                state.subscribers.push(Subscriber {
                    name,
                    slot,
                    forwarded,
                    task,
                });
                let _ = reply.send(rx);
            }
            TelemetryMsg::Stats(reply) => {
                let stats = state
                    .subscribers
                    .iter()
                    .map(|s| {
                        (
                            s.name.clone(),
                            s.forwarded.load(std::sync::atomic::Ordering::Relaxed),
                        )
                    })
                    .collect();
                let _ = reply.send(stats);
            }
            TelemetryMsg::Ping(reply) => {
                let _ = reply.send(());
            }
            TelemetryMsg::Crash(why) => panic!("injected fault: {why}"),
        }
        Ok(())
    }
}

/// One subscriber's sampler: every `period`, the newest snapshot if it
/// changed since the last sample. `send_replace` never waits for the reader.
async fn sample(
    mut source: watch::Receiver<watch::Receiver<Telemetry>>,
    slot: watch::Sender<Telemetry>,
    period: Duration,
    forwarded: std::sync::Arc<std::sync::atomic::AtomicU64>,
) {
    let mut link = source.borrow_and_update().clone();
    let mut ticker = tokio::time::interval(period);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        ticker.tick().await;
        if slot.is_closed() {
            return;
        }
        if source.has_changed().unwrap_or(false) {
            link = source.borrow_and_update().clone();
            link.mark_changed();
        }
        if link.has_changed().unwrap_or(false) {
            let t = link.borrow_and_update().clone();
            slot.send_replace(t);
            forwarded.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ractor::call_t;

    fn at(alt: f64) -> Telemetry {
        Telemetry {
            battery_remaining_pct: Some(alt),
            ..Telemetry::default()
        }
    }

    #[tokio::test(start_paused = true)]
    async fn each_subscriber_gets_its_rate_and_a_slow_one_only_loses_old_samples() {
        let (link_tx, link_rx) = watch::channel(Telemetry::default());
        let (actor, _) = Actor::spawn(None, TelemetryActor, Some(link_rx))
            .await
            .unwrap();
        let mut fast = call_t!(
            actor,
            |reply| TelemetryMsg::Subscribe {
                name: "fast".into(),
                rate_hz: 50.0,
                reply
            },
            1000
        )
        .unwrap();
        let slow = call_t!(
            actor,
            |reply| TelemetryMsg::Subscribe {
                name: "overlay".into(),
                rate_hz: 5.0,
                reply
            },
            1000
        )
        .unwrap();
        // The link publishes at 50 Hz for 2 s; `slow` never reads until the end.
        let mut fast_seen = 0;
        for i in 0..100 {
            link_tx.send_replace(at(f64::from(i)));
            tokio::time::sleep(Duration::from_millis(20)).await;
            if fast.has_changed().unwrap() {
                fast.borrow_and_update();
                fast_seen += 1;
            }
        }
        assert!(fast_seen >= 90, "fast subscriber saw {fast_seen} of 100");
        let stats = call_t!(actor, TelemetryMsg::Stats, 1000).unwrap();
        let overlay = stats.iter().find(|(n, _)| n == "overlay").unwrap().1;
        assert!(
            (9..=11).contains(&overlay),
            "5 Hz for 2 s forwarded {overlay}"
        );
        // The slow reader finds the newest sample, not the first.
        assert!(slow.borrow().battery_remaining_pct.unwrap() >= 95.0);
        actor.stop(None);
    }

    #[tokio::test(start_paused = true)]
    async fn a_new_source_after_a_link_restart_keeps_the_subscribers() {
        let (_old_tx, old_rx) = watch::channel(Telemetry::default());
        let (actor, _) = Actor::spawn(None, TelemetryActor, Some(old_rx))
            .await
            .unwrap();
        let mut sub = call_t!(
            actor,
            |reply| TelemetryMsg::Subscribe {
                name: "s".into(),
                rate_hz: 10.0,
                reply
            },
            1000
        )
        .unwrap();
        let (new_tx, new_rx) = watch::channel(at(42.0));
        actor.cast(TelemetryMsg::Source(new_rx)).unwrap();
        tokio::time::sleep(Duration::from_millis(250)).await;
        assert_eq!(sub.borrow_and_update().battery_remaining_pct, Some(42.0));
        new_tx.send_replace(at(43.0));
        tokio::time::sleep(Duration::from_millis(250)).await;
        assert_eq!(sub.borrow_and_update().battery_remaining_pct, Some(43.0));
        actor.stop(None);
    }
}
