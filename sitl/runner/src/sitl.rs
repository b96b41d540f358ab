//! `mxd-sitl fly`: fly one whole mission and judge it.
//!
//! The runner starts the simulated vehicle (or connects to an external
//! autopilot SITL), starts the daemon's flight actors against it exactly as
//! the daemon would, plays the operator console (ground-station heartbeats
//! for the lost-link ladder), prints live progress, and at the end writes
//! the flight report. A flight passes only if the executor reached DONE and
//! the autopilot reported every mission waypoint reached, in order.

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use mxd_actors::clock::ShellClock;
use mxd_actors::executor::ExecutorMsg;
use mxd_actors::flight::{Flight, FlightSpec};
use mxd_actors::link::LinkMsg;
use mxd_core::executor::{
    AlertKind, Command, Event, Executor, ExecutorMetrics, FlightState, Notice, OperatorAction,
    OperatorCommand, Output, Variant,
};
use mxd_core::mission::build::{build_plan, reached_navigation_index};
use mxd_core::mission::{Mission, MissionPlan};
use mxd_core::telemetry::Telemetry;
use mxd_link::{ConnectionSpec, LinkEvent, LinkStats};
use mxd_sitl::proxy::{Proxy, ProxyConfig, ProxyEndpoint, ProxyHandle};
use mxd_sitl::{Endpoint, Profile, Scenario, SimConfig, SimSummary, Timing};
use ractor::call_t;
use tokio::sync::mpsc;

use mxd::load::{find_root_holding, link_config, load};
use mxd::report::{
    FlightRecord, SafetyInputs, TimelineEntry, TrackPoint, judge_tlog, safety_limits, write_report,
};
use mxd::services::{DaemonServices, PeerReadiness};

/// Which simulated vehicle to fly.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum SitlVehicle {
    Copter,
    Plane,
    Px4,
}

impl FromStr for SitlVehicle {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        Ok(match s {
            "copter" | "multirotor" => SitlVehicle::Copter,
            "plane" | "fixed_wing" => SitlVehicle::Plane,
            "px4" => SitlVehicle::Px4,
            other => bail!("unknown vehicle {other:?}: expected copter, plane or px4"),
        })
    }
}

impl SitlVehicle {
    fn name(self) -> &'static str {
        match self {
            SitlVehicle::Copter => "copter",
            SitlVehicle::Plane => "plane",
            SitlVehicle::Px4 => "px4",
        }
    }

    fn default_config(self) -> &'static str {
        match self {
            SitlVehicle::Copter | SitlVehicle::Px4 => "config/sitl-copter.toml",
            SitlVehicle::Plane => "config/sitl-plane.toml",
        }
    }

    /// The bench set-up each vehicle gets before a `mxd-sitl fly` flight: a
    /// plane flying our landing sequence needs `RTL_AUTOLAND` set, or
    /// ArduPlane refuses to arm (the BIT checks it, the runner sets it).
    pub fn default_params(self) -> Vec<(String, f32)> {
        match self {
            SitlVehicle::Plane => vec![("RTL_AUTOLAND".to_string(), 2.0)],
            SitlVehicle::Copter | SitlVehicle::Px4 => Vec::new(),
        }
    }

    fn profile(self) -> Profile {
        match self {
            SitlVehicle::Copter => Profile::ArduCopter,
            SitlVehicle::Plane => Profile::ArduPlane,
            SitlVehicle::Px4 => Profile::Px4Quad,
        }
    }
}

/// Everything `mxd-sitl fly` can be told.
#[derive(Clone, Debug)]
pub struct SitlOptions {
    pub vehicle: SitlVehicle,
    /// Fly an external autopilot SITL at this connection instead of ours.
    pub connect: Option<String>,
    pub config: Option<PathBuf>,
    pub mission: Option<PathBuf>,
    /// The vehicle's sim seconds per wall second: our simulated vehicle
    /// runs at it; for an external SITL (`connect`), what it was started
    /// with, so the safety judge reads the vehicle's physics at that rate.
    pub speedup: f64,
    pub seed: u64,
    pub timing: Timing,
    pub scenario: Option<PathBuf>,
    /// Report folder; by default `<flight_log.dir>/<mission>-<vehicle>`.
    pub out_dir: Option<PathBuf>,
    /// Give up after this much wall time.
    pub timeout: Duration,
    /// Print a progress line every second.
    pub progress: bool,
    /// After the executor halts, keep watching (and recording its
    /// commands) this long before ending the flight, to show what the
    /// vehicle and the executor do once the retries are spent.
    pub watch_after_halt: Duration,
    /// Folder the default config, scenario and map-object paths are
    /// relative to; `None` looks for the checkout or install
    /// (`load::find_root_holding`), so `mxd-sitl fly` works from anywhere.
    pub root: Option<PathBuf>,
    /// Autopilot parameters the runner sets before the flight, as an
    /// operator preparing the vehicle would (`mxd run` never sets any).
    pub vehicle_params: Vec<(String, f32)>,
    /// Operator-confirmed targets the runner hands the executor as
    /// middle-waypoint hints, each once its trigger waypoint is reached.
    pub hints: Vec<ScriptedHint>,
    /// Every state the executor enters is also sent here (a scripted
    /// pilot watching the operator console, for instance).
    pub state_observer: Option<mpsc::UnboundedSender<FlightState>>,
    /// Fly through a lossy MAVLink proxy (`mxd_sitl::proxy`) between mxd
    /// and the vehicle, ours or an external SITL reached by `tcpout:` or
    /// `udpout:`.
    pub link_faults: Option<LinkFaults>,
    /// A scripted operator accepts a DEGRADED pre-flight BIT (a plan
    /// without an inclusion fence, say), as the console's operator would.
    pub acknowledge_degraded: bool,
}

impl SitlOptions {
    pub fn new(vehicle: SitlVehicle) -> SitlOptions {
        SitlOptions {
            vehicle,
            connect: None,
            config: None,
            mission: None,
            speedup: 10.0,
            seed: 1,
            timing: Timing::ArduPilot,
            scenario: None,
            out_dir: None,
            timeout: Duration::from_secs(600),
            progress: true,
            watch_after_halt: Duration::ZERO,
            root: None,
            vehicle_params: vehicle.default_params(),
            hints: Vec::new(),
            state_observer: None,
            link_faults: None,
            acknowledge_degraded: false,
        }
    }
}

/// Said when a DEGRADED BIT waits for an acknowledgement nobody here will
/// give: this runner is the operator console, so only its flag can.
pub const DEGRADED_HINT: &str = "mxd sitl: the BIT is DEGRADED and waits for the operator's \
acknowledgement; run again with --acknowledge-degraded to accept it (under `mxd run` the \
operator sends `mxd-operator ack-bit URL --key KEY --operator ID --rationale WHY`)";

/// What the proxy between mxd and the vehicle does to the link.
#[derive(Clone, Debug, PartialEq)]
pub struct LinkFaults {
    /// Probability that a whole frame is dropped, each direction.
    pub loss_to_vehicle: f64,
    pub loss_from_vehicle: f64,
    pub seed: u64,
    /// Outages (nothing passes either way), each started once its trigger
    /// waypoint is reported reached.
    pub outages: Vec<ScriptedOutage>,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct ScriptedOutage {
    pub after_waypoint: u32,
    /// Wall time, like the daemon's own link timeout it is meant to trip.
    pub duration: Duration,
}

/// A middle-waypoint hint the runner plays as the operator's confirm.
#[derive(Clone, Debug, PartialEq)]
pub struct ScriptedHint {
    /// Sent once the autopilot reports this mission waypoint reached.
    pub after_waypoint: u32,
    pub target: mxd_core::position::Location,
}

/// How a flight ended.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// DONE with every waypoint reached in order.
    Completed,
    /// DONE, but not every waypoint was reported reached in order.
    MissedWaypoints {
        reached: Vec<u32>,
        planned: Vec<u32>,
    },
    /// The executor ran out of retries somewhere and is waiting for an operator.
    Halted(String),
    /// A flight actor stopped.
    Stopped(String),
    TimedOut {
        state: FlightState,
    },
}

impl Outcome {
    pub fn passed(&self) -> bool {
        *self == Outcome::Completed
    }

    fn describe(&self) -> String {
        match self {
            Outcome::Completed => "completed: DONE, every waypoint reached".into(),
            Outcome::MissedWaypoints { reached, planned } => {
                format!("DONE but waypoints reached {reached:?} of planned {planned:?}")
            }
            Outcome::Halted(reason) => format!("halted: {reason}"),
            Outcome::Stopped(reason) => format!("stopped: {reason}"),
            Outcome::TimedOut { state } => format!("timed out in {state:?}"),
        }
    }
}

/// What one flight produced.
#[derive(Debug)]
pub struct FlightResult {
    pub outcome: Outcome,
    pub timeline: Vec<TimelineEntry>,
    /// Waypoint ids in the order the autopilot reported them reached.
    pub waypoints_reached: Vec<u32>,
    pub commands: Vec<(u64, Output)>,
    pub metrics: Option<ExecutorMetrics>,
    pub final_telemetry: Telemetry,
    pub track: Vec<TrackPoint>,
    pub link_stats: LinkStats,
    pub sim: Option<SimSummary>,
    /// What the link-fault proxy did, when the flight had one.
    pub proxy_stats: Option<mxd_sitl::proxy::ProxyStats>,
    pub report_dir: PathBuf,
    /// The mission as flown, with any in-flight patch worked in (as the
    /// executor tells it when the flight ends).
    pub flown: Option<Mission>,
    /// The safety judge's verdicts on the flight's tlog (`safety.json`).
    pub safety: Option<Vec<mxd_core::safety::Verdict>>,
}

impl FlightResult {
    pub fn states(&self) -> Vec<FlightState> {
        self.timeline.iter().map(|e| e.state).collect()
    }
}

fn scenario_for(opts: &SitlOptions, root: &Path) -> Result<Scenario> {
    if let Some(path) = &opts.scenario {
        return Scenario::from_file(path).with_context(|| format!("scenario {}", path.display()));
    }
    if opts.vehicle == SitlVehicle::Plane {
        let path = root.join("sitl/scenarios/plane_wait_auto.toml");
        return Scenario::from_file(&path).with_context(|| format!("scenario {}", path.display()));
    }
    Ok(Scenario::default())
}

/// Flies one mission and writes its report.
pub async fn fly(opts: SitlOptions) -> Result<FlightResult> {
    let root = match &opts.root {
        Some(root) => root.clone(),
        None => find_root_holding(Path::new(opts.vehicle.default_config()))?,
    };
    let config_path = opts
        .config
        .clone()
        .unwrap_or_else(|| root.join(opts.vehicle.default_config()));
    let loaded = load(&config_path, opts.mission.as_deref())?;
    let (config, mission) = (loaded.config, loaded.mission);
    let variant = config.executor.variant;

    let report_dir = opts.out_dir.clone().unwrap_or_else(|| {
        root.join(&config.flight_log.dir)
            .join(format!("{}-{}", mission.id.0, opts.vehicle.name()))
    });
    std::fs::create_dir_all(&report_dir)
        .with_context(|| format!("creating {}", report_dir.display()))?;
    let tlog = config
        .flight_log
        .tlog
        .then(|| report_dir.join("flight.tlog"));

    let (sim, connection) = start_vehicle(&opts, &root).await?;
    let (connection, proxy) = match &opts.link_faults {
        Some(faults) => {
            let (connection, proxy) = through_proxy(&connection, faults).await?;
            (connection, Some(proxy))
        }
        None => (connection, None),
    };
    if opts.progress {
        println!(
            "mxd sitl: mission {} ({} waypoints), {:?} via {}, report in {}",
            mission.id.0,
            mission.waypoints.len(),
            variant,
            connection,
            report_dir.display()
        );
    }

    let clock = ShellClock::start();
    let services = DaemonServices {
        store_dir: report_dir.clone(),
        map_objects_source: Some(root.join("config/map-objects.json")),
        peers: PeerReadiness {
            operator_link_up: true.into(),
            scan_controller_ready: true,
            telemetry_stream_ready: true,
        },
    };
    let spec = FlightSpec {
        connection,
        // Stamped by tokio's clock: on a paused one the tlog holds the
        // flight's virtual times, which the safety judge reads.
        link: mxd_link::LinkConfig {
            tlog_clock: mxd_link::tlog::TlogClock::Runtime,
            ..link_config(&config, tlog.clone())
        },
        executor: Executor::new(config.executor.clone(), mission.clone(), clock.now()),
        services: Arc::new(services),
        clock,
        tick: Duration::from_millis(100),
    };
    let flight = Flight::start(spec)
        .await
        .context("starting the flight actors")?;
    let link_closed = flight.link_handle.closed();
    let run = supervise(flight, &mission, variant, &opts, clock, proxy.as_ref()).await;
    // The safety judge reads the whole tlog: wait for the link to close it.
    if !link_closed.wait(Duration::from_secs(5)).await {
        tracing::warn!("the link did not close its tlog within 5 s; judging what is on disk");
    }
    let proxy_stats = match proxy {
        Some(proxy) => {
            let stats = proxy.stats();
            if opts.progress {
                println!("mxd sitl: link-fault proxy {stats:?}");
            }
            proxy.shutdown().await;
            Some(stats)
        }
        None => None,
    };
    let sim = match sim {
        Some(sim) => Some(sim.stop().await?),
        None => None,
    };
    let mut result = run?;
    result.sim = sim;
    result.proxy_stats = proxy_stats;
    result.report_dir = report_dir.clone();

    let description = result.outcome.describe();
    let commands: Vec<_> = result.commands.iter().map(|(_, c)| c.clone()).collect();
    let safety = match &tlog {
        Some(path) => Some(judge_tlog(
            path,
            &SafetyInputs {
                mission: &mission,
                limits: mxd_core::safety::SafetyLimits {
                    vehicle_time_scale: opts.speedup,
                    ..safety_limits(&config)
                },
                executor: &commands,
            },
        )?),
        None => None,
    };
    if opts.progress {
        for verdict in safety.iter().flatten() {
            println!("mxd sitl: safety {verdict}");
        }
    }
    result.safety = safety.clone();
    let record = FlightRecord {
        mission: &mission,
        flown: result.flown.as_ref().unwrap_or(&mission),
        home: None,
        timeline: &result.timeline,
        track: &result.track,
        waypoints_reached: &result.waypoints_reached,
        outcome: &description,
        safety: safety.as_deref(),
    };
    write_report(&report_dir, &record)?;
    if opts.progress {
        println!("mxd sitl: {description}");
        println!("mxd sitl: report written to {}", report_dir.display());
    }
    Ok(result)
}

/// Our simulated vehicle, or the external SITL `--connect` names (then
/// `None`); returns it and the connection mxd uses.
async fn start_vehicle(
    opts: &SitlOptions,
    root: &Path,
) -> Result<(Option<mxd_sitl::SimHandle>, ConnectionSpec)> {
    Ok(match &opts.connect {
        Some(spec) => (None, ConnectionSpec::parse(spec)?),
        None => {
            let sim_config = SimConfig {
                profile: opts.vehicle.profile(),
                timing: opts.timing,
                speedup: opts.speedup,
                seed: opts.seed,
                home: mxd_sitl::GeoPoint::CMAC,
                scenario: scenario_for(opts, root)?,
                // GPS time from the host clock, as ArduPilot SITL does.
                boot_unix_us: std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map(|d| d.as_micros() as u64)
                    .unwrap_or(mxd_sitl::config::DEFAULT_BOOT_UNIX_US),
            };
            let sim = mxd_sitl::spawn(sim_config, Endpoint::UdpIn("127.0.0.1:0".parse()?)).await?;
            let spec = ConnectionSpec::parse(&format!("udpout:{}", sim.local_addr()))?;
            (Some(sim), spec)
        }
    })
}

/// Puts a lossy proxy in front of the vehicle `connection` reaches;
/// returns the connection mxd uses instead.
async fn through_proxy(
    connection: &ConnectionSpec,
    faults: &LinkFaults,
) -> Result<(ConnectionSpec, ProxyHandle)> {
    let resolve = |hp: &mxd_link::conn::HostPort| -> Result<std::net::SocketAddr> {
        use std::net::ToSocketAddrs;
        hp.to_socket_string()
            .to_socket_addrs()?
            .next()
            .with_context(|| format!("{hp} does not resolve"))
    };
    let loopback = "127.0.0.1:0".parse()?;
    let (listen, upstream, scheme) = match connection {
        ConnectionSpec::TcpOut { remote } => (
            ProxyEndpoint::Tcp(loopback),
            ProxyEndpoint::Tcp(resolve(remote)?),
            "tcpout",
        ),
        ConnectionSpec::UdpOut { remote } => (
            ProxyEndpoint::Udp(loopback),
            ProxyEndpoint::Udp(resolve(remote)?),
            "udpout",
        ),
        other => {
            bail!("link faults need a vehicle mxd connects to (tcpout: or udpout:), not {other}")
        }
    };
    let proxy = Proxy::spawn(ProxyConfig {
        listen,
        upstream,
        loss_to_vehicle: faults.loss_to_vehicle,
        loss_from_vehicle: faults.loss_from_vehicle,
        seed: faults.seed,
    })
    .await
    .context("starting the link-fault proxy")?;
    let spec = ConnectionSpec::parse(&format!("{scheme}:{}", proxy.local_addr()))?;
    Ok((spec, proxy))
}

/// Plays the operator console and watches the flight until it ends.
async fn supervise(
    flight: Flight,
    mission: &Mission,
    variant: Variant,
    opts: &SitlOptions,
    clock: ShellClock,
    proxy: Option<&ProxyHandle>,
) -> Result<FlightResult> {
    let (observer, link_events) = mpsc::unbounded_channel();
    flight
        .link
        .cast(LinkMsg::Observe(observer))
        .context("observing the link")?;
    let mut watch = Watch::new(flight, link_events, mission, variant, opts, clock, proxy);
    let mut ticker = tokio::time::interval(Duration::from_millis(100));
    let outcome = loop {
        ticker.tick().await;
        let wall = tokio::time::Instant::now();
        watch.heartbeat(wall);
        watch.read_notices();
        watch.read_link_events();
        watch.bench_setup();
        let telemetry = watch.flight.telemetry.borrow().clone();
        watch.follow_mission_current(&telemetry);
        watch.play_outages(wall);
        watch.record_track(&telemetry);
        if let Some(outcome) = watch.ended(wall) {
            break outcome;
        }
        watch.status(wall, &telemetry).await;
    };
    Ok(watch.finish(outcome).await)
}

/// The runner's view of one flight while it flies: what it has seen, and
/// what the scripted operator has done.
struct Watch<'a> {
    flight: Flight,
    link_events: mpsc::UnboundedReceiver<LinkEvent>,
    opts: &'a SitlOptions,
    clock: ShellClock,
    proxy: Option<&'a ProxyHandle>,
    /// The plan the vehicle holds (each upload replaces it), and its
    /// progress as MISSION_CURRENT shows it.
    plan: MissionPlan,
    progress: MissionProgress,
    /// The mission's waypoints the plan flies to; a landing ends the flight
    /// instead.
    planned: Vec<u32>,
    seen: Seen,
    /// Waypoints newly reached this tick, for the outage triggers.
    on_reached: Vec<u32>,
    link_up: bool,
    script: Script,
    started: tokio::time::Instant,
    last_heartbeat: Option<tokio::time::Instant>,
    last_status: Option<tokio::time::Instant>,
    /// The executor's halt reason, and when the runner saw it.
    halted: Option<(String, tokio::time::Instant)>,
}

/// What the flight produced, for its result.
struct Seen {
    timeline: Vec<TimelineEntry>,
    /// Mission waypoints in the order reached.
    reached: Vec<u32>,
    commands: Vec<(u64, Output)>,
    track: Vec<TrackPoint>,
}

/// The scripted operator's acts so far.
#[derive(Default)]
struct Script {
    /// The bench set-up was started.
    params_set: bool,
    /// Indices into `SitlOptions::hints`.
    hints_sent: Vec<usize>,
    /// Indices into `LinkFaults::outages`, with when each started.
    outages_started: Vec<(usize, tokio::time::Instant)>,
    /// The DEGRADED hint was printed.
    hinted: bool,
}

impl<'a> Watch<'a> {
    fn new(
        flight: Flight,
        link_events: mpsc::UnboundedReceiver<LinkEvent>,
        mission: &Mission,
        variant: Variant,
        opts: &'a SitlOptions,
        clock: ShellClock,
        proxy: Option<&'a ProxyHandle>,
    ) -> Watch<'a> {
        let plan: MissionPlan = build_plan(mission, variant);
        let planned: Vec<u32> = mission
            .waypoints
            .iter()
            .map(|w| w.id)
            .filter(|id| plan.items.iter().any(|i| i.waypoint_id() == Some(*id)))
            .collect();
        Watch {
            flight,
            link_events,
            opts,
            clock,
            proxy,
            plan,
            progress: MissionProgress::default(),
            planned,
            seen: Seen {
                timeline: vec![TimelineEntry {
                    t_ms: 0,
                    state: FlightState::Disconnected,
                }],
                reached: Vec::new(),
                commands: Vec::new(),
                track: Vec::new(),
            },
            on_reached: Vec::new(),
            link_up: false,
            script: Script::default(),
            started: tokio::time::Instant::now(),
            last_heartbeat: None,
            last_status: None,
            halted: None,
        }
    }

    fn seconds(&self) -> f64 {
        self.clock.now().as_ms() as f64 / 1000.0
    }

    fn to_executor(&self, event: Event) {
        let _ = self.flight.executor.cast(ExecutorMsg::Event(event));
    }

    /// A ground-station heartbeat every second, for the lost-link ladder.
    fn heartbeat(&mut self, wall: tokio::time::Instant) {
        if self
            .last_heartbeat
            .is_none_or(|t| wall - t >= Duration::from_secs(1))
        {
            self.last_heartbeat = Some(wall);
            self.to_executor(Event::OperatorHeartbeat);
        }
    }

    /// The executor's notices: the DEGRADED BIT answered (or the hint
    /// printed), states, uploads and alerts recorded and printed.
    fn read_notices(&mut self) {
        let opts = self.opts;
        while let Ok(notice) = self.flight.notices.try_recv() {
            let degraded = matches!(&notice.output,
                Output::Notice(Notice::Alert(alert)) if alert.kind == AlertKind::BitDegraded);
            if degraded && !opts.acknowledge_degraded && !self.script.hinted {
                self.script.hinted = true;
                println!("{DEGRADED_HINT}");
            }
            if degraded && opts.acknowledge_degraded {
                self.to_executor(Event::Operator(OperatorCommand {
                    operator_id: "sitl-runner".to_string(),
                    rationale: "scripted operator: accepts the DEGRADED BIT".to_string(),
                    action: OperatorAction::AcknowledgeDegraded,
                }));
            }
            match &notice.output {
                Output::Notice(Notice::StateChanged { to, at, .. }) => {
                    self.seen.timeline.push(TimelineEntry {
                        t_ms: at.as_ms(),
                        state: *to,
                    });
                    if let Some(observer) = &opts.state_observer {
                        let _ = observer.send(*to);
                    }
                    if opts.progress {
                        println!("[{:>7.1} s] state {:?}", at.as_ms() as f64 / 1000.0, to);
                    }
                }
                Output::Command(Command::UploadMission { plan: new_plan, .. }) => {
                    self.plan = (**new_plan).clone();
                    self.progress = MissionProgress::default();
                }
                Output::Notice(Notice::Alert(alert)) if opts.progress => {
                    println!(
                        "[{:>7.1} s] alert {:?} {:?}: {}",
                        notice.at.as_ms() as f64 / 1000.0,
                        alert.severity,
                        alert.kind,
                        alert.message
                    );
                }
                Output::Notice(Notice::HealthChanged { color, reason }) if opts.progress => {
                    println!(
                        "[{:>7.1} s] health {color:?}: {reason}",
                        notice.at.as_ms() as f64 / 1000.0
                    );
                }
                _ => {}
            }
            self.seen.commands.push((notice.at.as_ms(), notice.output));
        }
    }

    /// Counts `id` reached; false if it already was.
    fn reach(&mut self, id: u32) -> bool {
        if self.seen.reached.contains(&id) {
            return false;
        }
        self.seen.reached.push(id);
        self.on_reached.push(id);
        true
    }

    /// The link's events: waypoints reached (and the hints they trigger),
    /// the autopilot's messages, the link going up and down.
    fn read_link_events(&mut self) {
        while let Ok(event) = self.link_events.try_recv() {
            match event {
                LinkEvent::WaypointReached { plan_index } => {
                    let id =
                        reached_navigation_index(&self.plan, plan_index, self.progress.current)
                            .and_then(|i| self.plan.items.get(usize::from(i)))
                            .and_then(|item| item.waypoint_id());
                    if let Some(id) = id
                        && self.reach(id)
                    {
                        self.send_hints(id);
                    }
                }
                LinkEvent::StatusText { text, .. } if self.opts.progress => {
                    println!("[{:>7.1} s] autopilot: {text}", self.seconds());
                }
                LinkEvent::Up { .. } => self.link_up = true,
                LinkEvent::Lost => self.link_up = false,
                _ => {}
            }
        }
    }

    /// The operator's middle-waypoint hints triggered by waypoint `id`.
    fn send_hints(&mut self, id: u32) {
        for (n, hint) in self.opts.hints.iter().enumerate() {
            if hint.after_waypoint == id && !self.script.hints_sent.contains(&n) {
                self.script.hints_sent.push(n);
                self.to_executor(Event::MiddleWaypointHint {
                    hint_id: n as u64 + 1,
                    target: hint.target,
                });
            }
        }
    }

    /// The vehicle's parameters, once the link is up. The link can be up
    /// before this observer was attached, so the bench set-up keys off the
    /// link state, not the Up event.
    fn bench_setup(&mut self) {
        if !self.script.params_set && self.flight.link_handle.link_state().borrow().up {
            self.script.params_set = true;
            if !self.opts.vehicle_params.is_empty() {
                tokio::spawn(set_vehicle_params(
                    self.flight.link_handle.clone(),
                    self.opts.vehicle_params.clone(),
                    self.opts.progress,
                ));
            }
        }
    }

    /// A MISSION_ITEM_REACHED lost on the link (ArduPilot sends each once)
    /// still shows as MISSION_CURRENT moving past the item.
    fn follow_mission_current(&mut self, telemetry: &Telemetry) {
        for id in self.progress.passed(&self.plan, telemetry.mission_current) {
            self.reach(id);
        }
    }

    /// The scripted link outages: each started by its waypoint, ended after
    /// its duration.
    fn play_outages(&mut self, wall: tokio::time::Instant) {
        if let (Some(proxy), Some(faults)) = (self.proxy, &self.opts.link_faults) {
            for id in std::mem::take(&mut self.on_reached) {
                for (n, outage) in faults.outages.iter().enumerate() {
                    if outage.after_waypoint == id
                        && !self.script.outages_started.iter().any(|(i, _)| *i == n)
                    {
                        proxy.set_outage(true);
                        self.script.outages_started.push((n, wall));
                        if self.opts.progress {
                            println!(
                                "[{:>7.1} s] link outage for {:?}",
                                self.seconds(),
                                outage.duration
                            );
                        }
                    }
                }
            }
            let ongoing = self
                .script
                .outages_started
                .iter()
                .any(|(n, at)| wall - *at < faults.outages[*n].duration);
            if proxy.outage() && !ongoing {
                proxy.set_outage(false);
            }
        }
        self.on_reached.clear();
    }

    /// A track point each time the vehicle moved a metre.
    fn record_track(&mut self, telemetry: &Telemetry) {
        if let Some(p) = telemetry.position {
            let moved = self.seen.track.last().is_none_or(|last: &TrackPoint| {
                let a = mxd_core::position::LatLon::new(last.lat_deg, last.lon_deg);
                a.distance_m(&mxd_core::position::LatLon::new(p.lat_deg, p.lon_deg)) > 1.0
                    || (last.alt_rel_m - p.alt_rel_m).abs() > 1.0
            });
            if moved {
                self.seen.track.push(TrackPoint {
                    t_ms: self.clock.now().as_ms(),
                    lat_deg: p.lat_deg,
                    lon_deg: p.lon_deg,
                    alt_rel_m: p.alt_rel_m,
                });
            }
        }
    }

    fn state(&self) -> FlightState {
        self.seen
            .timeline
            .last()
            .map(|e| e.state)
            .unwrap_or(FlightState::Disconnected)
    }

    /// How the flight ended, once it has: DONE, a flight actor stopped, a
    /// halt watched for long enough, or the runner's timeout.
    fn ended(&self, wall: tokio::time::Instant) -> Option<Outcome> {
        let state = self.state();
        if state == FlightState::Done {
            return Some(if let Some((reason, _)) = &self.halted {
                Outcome::Halted(reason.clone())
            } else if self
                .seen
                .reached
                .iter()
                .filter(|id| self.planned.contains(id))
                .eq(self.planned.iter())
            {
                // Middle waypoints an operator added are flown on the way;
                // the mission's own are what must all be reached, in order.
                Outcome::Completed
            } else {
                Outcome::MissedWaypoints {
                    reached: self.seen.reached.clone(),
                    planned: self.planned.clone(),
                }
            });
        }
        if let Some(reason) = self.flight.stop_reason.lock().ok().and_then(|r| r.clone()) {
            return Some(Outcome::Stopped(reason));
        }
        if let Some((reason, since)) = &self.halted
            && wall - *since >= self.opts.watch_after_halt
        {
            return Some(Outcome::Halted(reason.clone()));
        }
        if wall - self.started > self.opts.timeout {
            return Some(Outcome::TimedOut { state });
        }
        None
    }

    /// Every second: whether the executor halted, and the progress line.
    async fn status(&mut self, wall: tokio::time::Instant, telemetry: &Telemetry) {
        if self
            .last_status
            .is_none_or(|t| wall - t >= Duration::from_secs(1))
        {
            self.last_status = Some(wall);
            if let Ok(metrics) = call_t!(self.flight.executor, ExecutorMsg::Metrics, 1_000)
                && self.halted.is_none()
                && let Some(reason) = metrics.halted
            {
                self.halted = Some((reason, wall));
            }
            if self.opts.progress {
                println!(
                    "{}",
                    progress_line(
                        self.clock,
                        self.state(),
                        self.seen.reached.len(),
                        self.planned.len(),
                        telemetry,
                        self.link_up
                    )
                );
            }
        }
    }

    /// The executor's last word, and the flight stopped.
    async fn finish(self, outcome: Outcome) -> FlightResult {
        let flight = self.flight;
        let metrics = call_t!(flight.executor, ExecutorMsg::Metrics, 1_000).ok();
        let flown = call_t!(flight.executor, ExecutorMsg::Flown, 1_000).ok();
        let final_telemetry = flight.telemetry.borrow().clone();
        let link_stats = flight.link_handle.stats();
        flight.stop().await;
        FlightResult {
            outcome,
            timeline: self.seen.timeline,
            waypoints_reached: self.seen.reached,
            commands: self.seen.commands,
            metrics,
            final_telemetry,
            track: self.seen.track,
            link_stats,
            sim: None,
            proxy_stats: None,
            report_dir: PathBuf::new(),
            flown,
            safety: None,
        }
    }
}

/// The runner's bench set-up: sets each parameter and says what the
/// vehicle kept. A failure is only reported; the BIT judges the outcome.
async fn set_vehicle_params(link: mxd_link::LinkHandle, params: Vec<(String, f32)>, say: bool) {
    for (name, value) in params {
        let result = match mxd_link::param::ParamName::new(&name) {
            Ok(param) => link.set_param(&param, value).await.map(|v| v.value),
            Err(e) => Err(e),
        };
        match result {
            Ok(kept) if say => println!("mxd sitl: vehicle parameter {name} set to {kept}"),
            Ok(_) => {}
            Err(e) => eprintln!("mxd sitl: could not set vehicle parameter {name}: {e}"),
        }
    }
}

/// Mission progress as MISSION_CURRENT shows it.
#[derive(Debug, Default)]
struct MissionProgress {
    current: Option<u16>,
}

impl MissionProgress {
    /// The waypoint the current item moved on from, when it moved to the
    /// next navigation item (past any DO items): a MISSION_ITEM_REACHED
    /// lost on the link. A jump over navigation items (to the landing
    /// sequence, a patch's set-current, several reports lost at once) and
    /// going back (a new mission, the end-of-mission reset) pass nothing.
    fn passed(&mut self, plan: &MissionPlan, current: Option<u16>) -> Vec<u32> {
        let Some(now) = current else {
            return Vec::new();
        };
        let Some(before) = self.current.replace(now) else {
            return Vec::new();
        };
        let (before, now) = (usize::from(before), usize::from(now));
        if now <= before || now > plan.items.len() {
            return Vec::new();
        }
        let between = &plan.items[before..now];
        let navigation = between.iter().filter(|i| i.is_navigation()).count();
        match (&between[0], navigation) {
            (item, 1) if item.is_navigation() => item.waypoint_id().into_iter().collect(),
            _ => Vec::new(),
        }
    }
}

fn progress_line(
    clock: ShellClock,
    state: FlightState,
    reached: usize,
    planned: usize,
    t: &Telemetry,
    link_up: bool,
) -> String {
    let alt = t
        .position
        .map(|p| format!("{:6.1} m", p.alt_rel_m))
        .unwrap_or_else(|| "     - m".into());
    let battery = t
        .battery_remaining_pct
        .map(|b| format!("{b:3.0} %"))
        .unwrap_or_else(|| "  - %".into());
    format!(
        "[{:>7.1} s] {:<16} wp {reached}/{planned}  alt {alt}  batt {battery}  mode {:<10}  link {}",
        clock.now().as_ms() as f64 / 1000.0,
        format!("{state:?}"),
        t.mode
            .map(|m| format!("{m:?}"))
            .unwrap_or_else(|| "-".into()),
        if link_up { "up" } else { "down" },
    )
}

#[cfg(test)]
mod tests {
    use mxd_core::mission::PlanItem;
    use mxd_core::position::{AltFrame, Location};

    use super::*;

    fn wp(id: u32) -> PlanItem {
        PlanItem::Waypoint {
            waypoint_id: Some(id),
            location: Location::new(-35.36, 149.16, 30.0, AltFrame::Relative),
            hold: Duration::ZERO,
            acceptance_radius_m: 2.0,
        }
    }

    #[test]
    fn mission_current_moving_to_the_next_item_passes_the_one_before() {
        let plan = MissionPlan {
            items: vec![wp(1), PlanItem::LandStart, wp(2), wp(3), wp(4), wp(5)],
            fences: vec![],
            rally: vec![],
        };
        let mut p = MissionProgress::default();
        assert!(
            p.passed(&plan, Some(0)).is_empty(),
            "the first sample only sets the start"
        );
        assert!(p.passed(&plan, None).is_empty());
        // Its report lost: current moves from wp 1 past a DO item to wp 2.
        assert_eq!(p.passed(&plan, Some(2)), vec![1]);
        assert!(p.passed(&plan, Some(2)).is_empty());
        assert_eq!(p.passed(&plan, Some(3)), vec![2]);
        // A jump over wp 4 (a landing sequence, a set-current) reaches nothing.
        assert!(p.passed(&plan, Some(5)).is_empty());
        // Nor does the end-of-mission reset to the first item.
        assert!(p.passed(&plan, Some(1)).is_empty());
    }
}
