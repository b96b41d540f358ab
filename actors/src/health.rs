//! The health aggregator actor: every component's health, the overall
//! colour, the daemon's metrics, and the HTTP endpoints that serve them.
//!
//! Components report on change (the executor's `HealthChanged` reaches it
//! through the tree's notice fan-out) and periodically: every `poll`
//! interval the aggregator asks each running child for its health with a
//! short timeout, and a child that does not answer simply does not report,
//! so `mxd_core::health::HealthAggregate` turns it yellow after one
//! deadline and red after two. An escalated child is pinned red by its
//! supervisor. The rule (staleness, worst colour wins) is the core's; this
//! actor only gathers and serves.
//!
//! What it computes goes two ways: a peer's colour change to whoever the
//! tree wired up ([`HealthPeers::peer_changed`]: the executor, whose health
//! gate refuses to take off while a peer is red, and the operator), and a
//! snapshot in a `watch` channel that the HTTP server reads, so a slow HTTP
//! client never holds up the actor. `/health` is JSON, `/metrics`
//! Prometheus text.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use mxd_core::executor::ExecutorMetrics;
use mxd_core::health::{AggregateHealth, Component, ComponentHealth, HealthAggregate, HealthColor};
use mxd_link::{LinkHandle, LinkStats};
use ractor::{Actor, ActorProcessingErr, ActorRef, RpcReplyPort, call_t};
use serde::Serialize;
use tokio::sync::watch;
use tokio::task::JoinHandle;

use crate::clock::ShellClock;
use crate::executor::ExecutorMsg;
use crate::link::LinkMsg;
use crate::mission::MissionMsg;
use crate::operator::OperatorMsg;
use crate::scan::ScanMsg;
use crate::telemetry::TelemetryMsg;

/// What the aggregator needs of its siblings, wired up by the tree
/// (`crate::peers::Peers`): each child's current address, looked up at
/// every poll (`None`: not running now), and where its findings go.
pub trait HealthPeers: Send + Sync + std::fmt::Debug + 'static {
    fn executor(&self) -> Option<ActorRef<ExecutorMsg>>;
    fn link(&self) -> Option<ActorRef<LinkMsg>>;
    fn link_handle(&self) -> Option<LinkHandle>;
    fn telemetry(&self) -> Option<ActorRef<TelemetryMsg>>;
    fn operator(&self) -> Option<ActorRef<OperatorMsg>>;
    fn scan(&self) -> Option<ActorRef<ScanMsg>>;
    fn mission_client(&self) -> Option<ActorRef<MissionMsg>>;
    /// Restarts per supervised child so far.
    fn restarts(&self) -> BTreeMap<String, ChildRestarts>;
    /// The HTTP server listens here.
    fn serving_at(&self, addr: SocketAddr);
    /// A component other than the executor changed colour.
    fn peer_changed(&self, health: &ComponentHealth);
}

/// Messages the health aggregator accepts.
#[derive(Debug)]
pub enum HealthMsg {
    /// A component's health, on change or when asked.
    Report(ComponentHealth),
    /// Metrics gathered by a poll.
    Polled(Box<Polled>),
    /// Its supervisor gave up on this component: red from now on.
    Pin {
        component: Component,
        reason: String,
    },
    /// Time to ask everyone.
    Poll,
    /// The current snapshot.
    Snapshot(RpcReplyPort<HealthSnapshot>),
    /// Fault injection: panic in the handler, as a bug would.
    Crash(String),
}

/// What one poll found besides colours.
#[derive(Debug, Default)]
pub struct Polled {
    pub executor: Option<ExecutorMetrics>,
    pub link: Option<LinkReport>,
    pub telemetry_forwarded: Option<Vec<(String, u64)>>,
}

/// The MAVLink link's figures.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct LinkReport {
    pub up: bool,
    pub frames_in: u64,
    pub frames_out: u64,
    pub crc_errors: u64,
    pub unknown_ids: u64,
    pub undecodable: u64,
    pub tx_failed: u64,
    pub command_rtt_ms_last: Option<u64>,
}

impl LinkReport {
    fn new(up: bool, stats: &LinkStats, rtt: Option<u64>) -> LinkReport {
        LinkReport {
            up,
            frames_in: stats.rx.frames_ok,
            frames_out: stats.tx_frames,
            crc_errors: stats.rx.bad_crc,
            unknown_ids: stats.rx.unknown_id,
            undecodable: stats.rx.undecodable,
            tx_failed: stats.tx_failed,
            command_rtt_ms_last: rtt,
        }
    }
}

/// Restarts of one supervised child.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct ChildRestarts {
    pub restarts: u64,
    pub escalated: bool,
}

/// Everything `/health` and `/metrics` serve.
#[derive(Clone, Debug, Serialize)]
pub struct HealthSnapshot {
    pub health: AggregateHealth,
    pub executor: Option<ExecutorMetrics>,
    pub link: Option<LinkReport>,
    pub telemetry_forwarded: Vec<(String, u64)>,
    pub restarts: BTreeMap<String, ChildRestarts>,
    pub uptime_ms: u64,
}

/// How the aggregator runs.
#[derive(Clone, Debug)]
pub struct HealthArgs {
    pub peers: Arc<dyn HealthPeers>,
    pub clock: ShellClock,
    /// The components it expects reports from, each with its deadline.
    pub expected: Vec<(Component, Duration)>,
    pub poll: Duration,
    /// `/health` and `/metrics`; `None`: no HTTP server.
    pub listen: Option<SocketAddr>,
}

#[derive(Debug)]
pub struct HealthActor;

#[derive(Debug)]
pub struct HealthState {
    args: HealthArgs,
    aggregate: HealthAggregate,
    /// Last colour told to the executor and the operator, per component.
    told: BTreeMap<Component, HealthColor>,
    told_overall: Option<HealthColor>,
    polled: Polled,
    snapshot: watch::Sender<HealthSnapshot>,
    ticker: JoinHandle<()>,
    server: Option<JoinHandle<()>>,
}

impl Drop for HealthState {
    fn drop(&mut self) {
        self.ticker.abort();
        if let Some(s) = &self.server {
            s.abort();
        }
    }
}

/// Where the HTTP server ended up listening (port 0 picks one).
pub type BoundAddr = Option<SocketAddr>;

impl Actor for HealthActor {
    type Msg = HealthMsg;
    type State = HealthState;
    type Arguments = HealthArgs;

    async fn pre_start(
        &self,
        myself: ActorRef<HealthMsg>,
        args: HealthArgs,
    ) -> Result<HealthState, ActorProcessingErr> {
        let now = args.clock.now();
        let mut aggregate = HealthAggregate::new(&args.expected, now);
        aggregate.report(ComponentHealth::green(Component::HealthAggregator), now);
        let snapshot = watch::channel(HealthSnapshot {
            health: aggregate.evaluate(now),
            executor: None,
            link: None,
            telemetry_forwarded: Vec::new(),
            restarts: args.peers.restarts(),
            uptime_ms: now.as_ms(),
        })
        .0;
        let server = match args.listen {
            Some(addr) => {
                let listener = tokio::net::TcpListener::bind(addr)
                    .await
                    .map_err(|e| format!("health.listen {addr}: {e}"))?;
                let bound = listener.local_addr()?;
                args.peers.serving_at(bound);
                tracing::info!(%bound, "health endpoints /health and /metrics");
                Some(tokio::spawn(serve(listener, snapshot.subscribe())))
            }
            None => None,
        };
        let ticker = myself.send_interval(args.poll, || HealthMsg::Poll);
        Ok(HealthState {
            args,
            aggregate,
            told: BTreeMap::new(),
            told_overall: None,
            polled: Polled::default(),
            snapshot,
            ticker,
            server,
        })
    }

    async fn handle(
        &self,
        myself: ActorRef<HealthMsg>,
        msg: HealthMsg,
        state: &mut HealthState,
    ) -> Result<(), ActorProcessingErr> {
        let now = state.args.clock.now();
        match msg {
            HealthMsg::Report(h) => {
                state.aggregate.report(h, now);
            }
            HealthMsg::Polled(p) => {
                let p = *p;
                if p.executor.is_some() {
                    state.polled.executor = p.executor;
                }
                if p.link.is_some() {
                    state.polled.link = p.link;
                }
                if p.telemetry_forwarded.is_some() {
                    state.polled.telemetry_forwarded = p.telemetry_forwarded;
                }
            }
            HealthMsg::Pin { component, reason } => {
                state.aggregate.pin_red(component, reason);
            }
            HealthMsg::Poll => {
                state
                    .aggregate
                    .report(ComponentHealth::green(Component::HealthAggregator), now);
                tokio::spawn(poll(
                    state.args.peers.clone(),
                    myself.clone(),
                    state.args.poll,
                ));
            }
            HealthMsg::Snapshot(reply) => {
                let _ = reply.send(state.snapshot.borrow().clone());
            }
            HealthMsg::Crash(why) => panic!("injected fault: {why}"),
        }
        state.publish(now);
        Ok(())
    }
}

impl HealthState {
    /// Recomputes, tells the peers what changed, and refreshes the HTTP
    /// snapshot.
    fn publish(&mut self, now: mxd_core::time::MonoTime) {
        let health = self.aggregate.evaluate(now);
        for h in &health.components {
            if self.told.get(&h.component) == Some(&h.color) {
                continue;
            }
            self.told.insert(h.component, h.color);
            if h.component != Component::Executor {
                if h.color != HealthColor::Green {
                    tracing::warn!(component = %h.component, color = %h.color, reason = h.reason.as_deref().unwrap_or(""), "health");
                }
                self.args.peers.peer_changed(h);
            }
        }
        if self.told_overall != Some(health.overall) {
            self.told_overall = Some(health.overall);
            tracing::info!(overall = %health.overall, "daemon health");
        }
        self.snapshot.send_replace(HealthSnapshot {
            health,
            executor: self.polled.executor.clone(),
            link: self.polled.link,
            telemetry_forwarded: self.polled.telemetry_forwarded.clone().unwrap_or_default(),
            restarts: self.args.peers.restarts(),
            uptime_ms: now.as_ms(),
        });
    }
}

/// Asks every running child for its health, each within half a poll
/// interval; one that does not answer sends nothing.
async fn poll(peers: Arc<dyn HealthPeers>, health: ActorRef<HealthMsg>, interval: Duration) {
    let ms = u64::try_from((interval / 2).as_millis())
        .unwrap_or(500)
        .max(50);
    let mut polled = Polled::default();
    if let Some(executor) = peers.executor()
        && let Ok((h, metrics)) = call_t!(executor, ExecutorMsg::Health, ms)
    {
        let _ = health.cast(HealthMsg::Report(h));
        polled.executor = Some(metrics);
    }
    if let (Some(link), Some(handle)) = (peers.link(), peers.link_handle())
        && let Ok(probe) = call_t!(link, LinkMsg::Ping, ms)
    {
        let up = handle.link_state().borrow().up;
        let report = LinkReport::new(up, &handle.stats(), probe.command_rtt_ms_last);
        let h = if up {
            ComponentHealth::green(Component::MavlinkLink)
        } else {
            ComponentHealth::red(
                Component::MavlinkLink,
                "no heartbeat from the autopilot (the autopilot's own failsafe is in charge)",
            )
        };
        let _ = health.cast(HealthMsg::Report(h));
        polled.link = Some(report);
    }
    if let Some(telemetry) = peers.telemetry()
        && let Ok(stats) = call_t!(telemetry, TelemetryMsg::Stats, ms)
    {
        let _ = health.cast(HealthMsg::Report(ComponentHealth::green(
            Component::TelemetryStream,
        )));
        polled.telemetry_forwarded = Some(stats);
    }
    if let Some(operator) = peers.operator()
        && let Ok(h) = call_t!(operator, OperatorMsg::Health, ms)
    {
        let _ = health.cast(HealthMsg::Report(h));
    }
    if let Some(scan) = peers.scan()
        && call_t!(scan, ScanMsg::FeedStats, ms).is_ok()
    {
        let _ = health.cast(HealthMsg::Report(ComponentHealth::green(
            Component::ScanController,
        )));
    }
    if let Some(mc) = peers.mission_client()
        && let Ok(pending) = call_t!(mc, MissionMsg::Pending, ms)
    {
        // A diff given up on waits for the next start: worth a look, not a
        // reason to stop flying.
        let given_up = pending.iter().filter(|p| p.gave_up).count();
        let h = if given_up == 0 {
            ComponentHealth::green(Component::MissionClient)
        } else {
            ComponentHealth::yellow(
                Component::MissionClient,
                format!("{given_up} map objects diff(s) undelivered after every retry"),
            )
        };
        let _ = health.cast(HealthMsg::Report(h));
    }
    let _ = health.cast(HealthMsg::Polled(Box::new(polled)));
}

async fn serve(listener: tokio::net::TcpListener, snapshot: watch::Receiver<HealthSnapshot>) {
    use axum::routing::get;
    let health = snapshot.clone();
    let metrics = snapshot;
    let app = axum::Router::new()
        .route(
            "/health",
            get(move || {
                let s = health.borrow().clone();
                async move {
                    let code = if s.health.overall == HealthColor::Red {
                        axum::http::StatusCode::SERVICE_UNAVAILABLE
                    } else {
                        axum::http::StatusCode::OK
                    };
                    (code, axum::Json(s))
                }
            }),
        )
        .route(
            "/metrics",
            get(move || {
                let text = prometheus_text(&metrics.borrow());
                async move {
                    (
                        [(
                            axum::http::header::CONTENT_TYPE,
                            "text/plain; version=0.0.4; charset=utf-8",
                        )],
                        text,
                    )
                }
            }),
        );
    if let Err(e) = axum::serve(listener, app).await {
        tracing::error!("health HTTP server: {e}");
    }
}

fn color_value(c: HealthColor) -> u8 {
    match c {
        HealthColor::Green => 0,
        HealthColor::Yellow => 1,
        HealthColor::Red => 2,
    }
}

/// The snapshot in Prometheus text exposition format.
pub fn prometheus_text(s: &HealthSnapshot) -> String {
    let mut o = String::new();
    health_metrics(&mut o, s);
    if let Some(e) = &s.executor {
        executor_metrics(&mut o, e);
    }
    if let Some(l) = &s.link {
        link_metrics(&mut o, l);
    }
    family(
        &mut o,
        "mxd_telemetry_forwarded_total",
        "counter",
        "Telemetry samples forwarded per subscriber.",
    );
    for (name, n) in &s.telemetry_forwarded {
        let _ = writeln!(
            o,
            "mxd_telemetry_forwarded_total{{subscriber=\"{name}\"}} {n}"
        );
    }
    supervisor_metrics(&mut o, &s.restarts);
    o
}

/// A metric family's HELP and TYPE lines.
fn family(o: &mut String, name: &str, kind: &str, help: &str) {
    let _ = writeln!(o, "# HELP {name} {help}\n# TYPE {name} {kind}");
}

/// Each component's colour, the overall colour, the uptime.
fn health_metrics(o: &mut String, s: &HealthSnapshot) {
    family(
        o,
        "mxd_health",
        "gauge",
        "Component health: 0 green, 1 yellow, 2 red.",
    );
    for h in &s.health.components {
        let _ = writeln!(
            o,
            "mxd_health{{component=\"{}\"}} {}",
            h.component.name(),
            color_value(h.color)
        );
    }
    family(o, "mxd_health_overall", "gauge", "Worst component health.");
    let _ = writeln!(o, "mxd_health_overall {}", color_value(s.health.overall));
    family(
        o,
        "mxd_uptime_ms",
        "gauge",
        "Milliseconds since the daemon started.",
    );
    let _ = writeln!(o, "mxd_uptime_ms {}", s.uptime_ms);
}

/// The executor's state, failures, retries and counters.
fn executor_metrics(o: &mut String, e: &ExecutorMetrics) {
    family(
        o,
        "mxd_executor_state",
        "gauge",
        "1 for the executor's current state.",
    );
    let _ = writeln!(o, "mxd_executor_state{{state=\"{}\"}} 1", e.state.as_str());
    family(
        o,
        "mxd_executor_state_duration_ms",
        "gauge",
        "Time in the current state.",
    );
    let _ = writeln!(o, "mxd_executor_state_duration_ms {}", e.state_duration_ms);
    family(
        o,
        "mxd_executor_transition_failures_total",
        "counter",
        "Failed attempts per state.",
    );
    for (state, n) in &e.transition_failures_by_state {
        let _ = writeln!(
            o,
            "mxd_executor_transition_failures_total{{state=\"{}\"}} {n}",
            state.as_str()
        );
    }
    family(
        o,
        "mxd_executor_retries_total",
        "counter",
        "Re-sends after a failure, per transition.",
    );
    for (t, n) in &e.retry_counts {
        let _ = writeln!(
            o,
            "mxd_executor_retries_total{{transition=\"{}\"}} {n}",
            t.as_str()
        );
    }
    family(
        o,
        "mxd_executor_geofence_violations_total",
        "counter",
        "Telemetry samples outside an inclusion or inside an exclusion fence.",
    );
    let _ = writeln!(
        o,
        "mxd_executor_geofence_violations_total {}",
        e.geofence_violations
    );
    family(
        o,
        "mxd_executor_failsafe_resends_total",
        "counter",
        "Failsafe commands re-sent because the mode did not obey.",
    );
    let _ = writeln!(
        o,
        "mxd_executor_failsafe_resends_total {}",
        e.failsafe_resends
    );
    family(
        o,
        "mxd_executor_late_outcomes_total",
        "counter",
        "Outcomes for an operation no longer awaited.",
    );
    let _ = writeln!(o, "mxd_executor_late_outcomes_total {}", e.late_outcomes);
    family(
        o,
        "mxd_executor_adopted",
        "gauge",
        "1 if the executor adopted a flight in progress.",
    );
    let _ = writeln!(o, "mxd_executor_adopted {}", u8::from(e.adopted));
}

/// The MAVLink link's state and frame counters.
fn link_metrics(o: &mut String, l: &LinkReport) {
    family(
        o,
        "mxd_link_up",
        "gauge",
        "1 while the autopilot's heartbeat is fresh.",
    );
    let _ = writeln!(o, "mxd_link_up {}", u8::from(l.up));
    for (name, help, v) in [
        (
            "mxd_link_frames_in_total",
            "Frames received with a good CRC.",
            l.frames_in,
        ),
        ("mxd_link_frames_out_total", "Frames sent.", l.frames_out),
        (
            "mxd_link_crc_errors_total",
            "Frames dropped for a bad CRC.",
            l.crc_errors,
        ),
        (
            "mxd_link_unknown_ids_total",
            "Frames with a message id outside the dialect.",
            l.unknown_ids,
        ),
        (
            "mxd_link_undecodable_total",
            "Frames whose payload did not decode.",
            l.undecodable,
        ),
        (
            "mxd_link_tx_failed_total",
            "Frames that could not be sent.",
            l.tx_failed,
        ),
    ] {
        family(o, name, "counter", help);
        let _ = writeln!(o, "{name} {v}");
    }
    if let Some(rtt) = l.command_rtt_ms_last {
        family(
            o,
            "mxd_link_command_rtt_ms",
            "gauge",
            "Round trip of the last accepted autopilot command (COMMAND_LONG to COMMAND_ACK).",
        );
        let _ = writeln!(o, "mxd_link_command_rtt_ms {rtt}");
    }
}

/// Restarts and escalations per supervised child.
fn supervisor_metrics(o: &mut String, restarts: &BTreeMap<String, ChildRestarts>) {
    family(
        o,
        "mxd_supervisor_restarts_total",
        "counter",
        "Restarts per supervised child.",
    );
    for (child, r) in restarts {
        let _ = writeln!(
            o,
            "mxd_supervisor_restarts_total{{child=\"{child}\"}} {}",
            r.restarts
        );
    }
    family(
        o,
        "mxd_supervisor_escalated",
        "gauge",
        "1 once a child's supervisor gave up on it.",
    );
    for (child, r) in restarts {
        let _ = writeln!(
            o,
            "mxd_supervisor_escalated{{child=\"{child}\"}} {}",
            u8::from(r.escalated)
        );
    }
}
