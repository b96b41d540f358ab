//! How fast a geofence breach becomes an RTL command on the wire: the seed
//! allows 500 ms from the telemetry that shows the breach to the command.
//!
//! The vehicle end is written here with the `mavlink` crate on a plain UDP
//! socket in its own OS thread, so its timestamps do not wait on the
//! daemon's runtime. It plays an ArduCopter already flying the mission: 1 Hz
//! HEARTBEAT (armed, AUTO), and at 10 Hz SYS_STATUS (battery 80 %),
//! EXTENDED_SYS_STATE (IN_AIR) and GLOBAL_POSITION_INT on the first waypoint
//! of `config/missions/copter-survey.json`, inside its inclusion fence. The
//! daemon side is the real thing: `Flight::start` (link actor and executor
//! actor under the flight supervisor) over loopback UDP, configured from
//! `config/sitl-copter.toml`. The executor adopts the airborne flight in
//! FLY_MISSION; then, at the vehicle's next 10 Hz slot, one breaching
//! GLOBAL_POSITION_INT goes out (alternately inside the exclusion circle and
//! south of the inclusion polygon) and the figure is the time from just
//! before its `send_to` to the moment the COMMAND_LONG
//! MAV_CMD_NAV_RETURN_TO_LAUNCH is read off the same socket: socket to
//! socket, including the link's receive loop, the actor hops and the
//! executor step. The RTL latches (the executor enters LAND), so every
//! sample is a fresh flight. A flight the executor does not adopt in
//! FLY_MISSION is no sample; how many there were, and what the executor said
//! about the first, is printed. The same is then measured through the
//! daemon's whole supervision tree (`Tree::start`: the executor and link
//! under the root supervisor with the health aggregator polling, the
//! telemetry stream and an operator bridge on loopback), which is what
//! `mxd run` starts. Run with `cargo bench -p mxd --bench
//! geofence_response`.

use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::mpsc as std_mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use mavlink::dialects::ardupilotmega::*;
use mavlink::{MavHeader, MavlinkReader};
use mxd::load::link_config;
use mxd::services::{DaemonServices, PeerReadiness};
use mxd_actors::clock::ShellClock;
use mxd_actors::executor::ExecutorMsg;
use mxd_actors::executor::FlightNotice;
use mxd_actors::flight::{Flight, FlightSpec};
use mxd_actors::tree::{HealthSpec, Tree, TreeSpec};
use mxd_core::config::Config;
use mxd_core::executor::{AlertKind, Command, Event, Executor, FlightState, Notice, Output};
use mxd_core::intent::Intent;
use mxd_core::mission::{FenceKind, FenceShape, Mission, parse_json};
use mxd_core::position::LatLon;
use mxd_link::ConnectionSpec;
use tokio::sync::oneshot;

const FLIGHTS: usize = 240;
/// Fresh trees for the whole-tree figure (each starts five actors and an
/// operator server).
const TREE_FLIGHTS: usize = 60;

/// The daemon side of one sample: the flight actors alone, or the tree.
enum Runner {
    Flight(Flight),
    Tree(Tree),
}

impl Runner {
    fn notices(&mut self) -> &mut tokio::sync::mpsc::UnboundedReceiver<FlightNotice> {
        match self {
            Runner::Flight(f) => &mut f.notices,
            Runner::Tree(t) => &mut t.notices,
        }
    }

    fn heartbeat(&self) -> Result<()> {
        let executor = match self {
            Runner::Flight(f) => f.executor.clone(),
            Runner::Tree(t) => t.peers.executor().context("no executor")?,
        };
        executor.cast(ExecutorMsg::Event(Event::OperatorHeartbeat))?;
        Ok(())
    }

    async fn stop(self) {
        match self {
            Runner::Flight(f) => f.stop().await,
            Runner::Tree(t) => t.stop().await,
        }
    }
}
const HOME_AMSL_M: f64 = 584.0;
const ALT_REL_M: f64 = 30.0;
const TELEMETRY_PERIOD: Duration = Duration::from_millis(100);
const HEARTBEAT_PERIOD: Duration = Duration::from_secs(1);
/// No wait in one sample may take longer than this.
const STEP_TIMEOUT: Duration = Duration::from_secs(5);

/// What the bench tells the vehicle thread.
enum Control {
    /// Send this position at the next telemetry slot, and keep sending it.
    Breach(LatLon),
    Stop,
}

/// What the vehicle thread measured.
#[derive(Debug)]
struct Timing {
    breach_sent: Instant,
    rtl_received: Instant,
}

/// The vehicle end: see the module documentation.
struct Vehicle {
    sock: UdpSocket,
    peer: Option<SocketAddr>,
    seq: u8,
    boot: Instant,
    position: LatLon,
}

impl Vehicle {
    fn send(&mut self, msg: &MavMessage) -> Result<()> {
        let Some(peer) = self.peer else {
            return Ok(());
        };
        let header = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        let mut buf = Vec::with_capacity(280);
        mavlink::write_v2_msg(&mut buf, header, msg)?;
        self.sock.send_to(&buf, peer)?;
        Ok(())
    }

    fn heartbeat(&mut self) -> Result<()> {
        self.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 3,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                | MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
                | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED
                | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED
                | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }))
    }

    fn status(&mut self) -> Result<()> {
        self.send(&MavMessage::SYS_STATUS(SYS_STATUS_DATA {
            voltage_battery: 12_400,
            battery_remaining: 80,
            ..Default::default()
        }))?;
        self.send(&MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
            landed_state: MavLandedState::MAV_LANDED_STATE_IN_AIR,
            ..Default::default()
        }))
    }

    fn position_msg(&self) -> MavMessage {
        MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms: u32::try_from(self.boot.elapsed().as_millis()).unwrap_or(u32::MAX),
            lat: (self.position.lat_deg * 1e7).round() as i32,
            lon: (self.position.lon_deg * 1e7).round() as i32,
            alt: ((HOME_AMSL_M + ALT_REL_M) * 1e3) as i32,
            relative_alt: (ALT_REL_M * 1e3) as i32,
            vx: 500,
            vy: 0,
            vz: 0,
            hdg: 9_000,
        })
    }

    /// Reads what arrived; answers every COMMAND_LONG with ACCEPTED and
    /// returns when one of them was RTL.
    fn receive(&mut self, buf: &mut [u8]) -> Result<Option<Instant>> {
        let (n, from) = match self.sock.recv_from(buf) {
            Ok(got) => got,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                return Ok(None);
            }
            Err(e) => return Err(e.into()),
        };
        let at = Instant::now();
        let first_contact = self.peer.is_none();
        self.peer = Some(from);
        if first_contact {
            self.heartbeat()?;
        }
        let mut rtl = None;
        let mut reader = MavlinkReader::new(&buf[..n]);
        loop {
            match reader.read_any_message::<MavMessage>() {
                Ok((_, MavMessage::COMMAND_LONG(cmd))) => {
                    if cmd.command == MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH {
                        rtl = Some(at);
                    }
                    self.send(&MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                        command: cmd.command,
                        result: MavResult::MAV_RESULT_ACCEPTED,
                        target_system: 255,
                        ..Default::default()
                    }))?;
                }
                Ok(_) => {}
                Err(mavlink::error::MessageReadError::Io(_)) => break,
                Err(_) => continue,
            }
        }
        Ok(rtl)
    }

    /// Sends the first measurement on `measured` and keeps flying until told to stop.
    fn run(
        mut self,
        control: std_mpsc::Receiver<Control>,
        measured: oneshot::Sender<Timing>,
    ) -> Result<()> {
        let mut measured = Some(measured);
        self.sock.set_read_timeout(Some(Duration::from_millis(2)))?;
        let mut buf = vec![0u8; 65_536];
        let mut next_heartbeat = Instant::now() + HEARTBEAT_PERIOD;
        let mut next_telemetry = Instant::now();
        let mut pending_breach: Option<LatLon> = None;
        let mut breach_sent: Option<Instant> = None;
        loop {
            match control.try_recv() {
                Ok(Control::Breach(at)) => pending_breach = Some(at),
                Ok(Control::Stop) | Err(std_mpsc::TryRecvError::Disconnected) => break,
                Err(std_mpsc::TryRecvError::Empty) => {}
            }
            if let Some(rtl_received) = self.receive(&mut buf)? {
                let Some(breach_sent) = breach_sent else {
                    bail!("the daemon sent RTL before any breach");
                };
                // Re-sends of the same failsafe are not new samples.
                if let Some(measured) = measured.take() {
                    let _ = measured.send(Timing {
                        breach_sent,
                        rtl_received,
                    });
                }
            }
            if self.peer.is_none() {
                continue;
            }
            let now = Instant::now();
            if now >= next_heartbeat {
                self.heartbeat()?;
                next_heartbeat += HEARTBEAT_PERIOD;
            }
            if now >= next_telemetry {
                self.status()?;
                if let Some(breach) = pending_breach.take() {
                    self.position = breach;
                    let msg = self.position_msg();
                    breach_sent = Some(Instant::now());
                    self.send(&msg)?;
                } else {
                    let msg = self.position_msg();
                    self.send(&msg)?;
                }
                next_telemetry += TELEMETRY_PERIOD;
            }
        }
        Ok(())
    }
}

struct Bench {
    config: Config,
    mission: Mission,
    services: Arc<DaemonServices>,
    inside: LatLon,
    exclusion_entry: LatLon,
    inclusion_exit: LatLon,
}

/// One measured breach.
struct Sample {
    socket_to_socket: Duration,
    /// Until the bench saw the executor's ReturnToLaunch notice: the
    /// decision, without the link's way out.
    to_decision: Duration,
}

fn load(root: &Path) -> Result<Bench> {
    let config_path = root.join("config/sitl-copter.toml");
    let text = std::fs::read_to_string(&config_path)
        .with_context(|| format!("reading {}", config_path.display()))?;
    let config = Config::from_toml_str(&text)?;
    let mission_path = root.join("config/missions/copter-survey.json");
    let text = std::fs::read_to_string(&mission_path)
        .with_context(|| format!("reading {}", mission_path.display()))?;
    let mission = parse_json(&text, &config.executor.mission_limits)
        .map_err(|e| anyhow::anyhow!("{}: {e}", mission_path.display()))?;
    let first = mission
        .waypoints
        .first()
        .context("mission has no waypoints")?;
    let inside = LatLon::new(first.location.lat_deg, first.location.lon_deg);
    let exclusion_entry = mission
        .fences
        .iter()
        .find_map(|f| match (&f.kind, &f.shape) {
            (FenceKind::Exclusion, FenceShape::Circle { center, .. }) => Some(*center),
            _ => None,
        })
        .context("mission has no exclusion circle")?;
    let southmost = mission
        .fences
        .iter()
        .filter(|f| f.kind == FenceKind::Inclusion)
        .find_map(|f| match &f.shape {
            FenceShape::Polygon { vertices } => {
                vertices.iter().map(|v| v.lat_deg).min_by(f64::total_cmp)
            }
            _ => None,
        })
        .context("mission has no inclusion polygon")?;
    let inclusion_exit = LatLon::new(southmost - 0.0002, inside.lon_deg);
    let services = Arc::new(DaemonServices {
        store_dir: std::env::temp_dir(),
        map_objects_source: None,
        peers: PeerReadiness {
            operator_link_up: true.into(),
            scan_controller_ready: true,
            telemetry_stream_ready: true,
        },
    });
    Ok(Bench {
        config,
        mission,
        services,
        inside,
        exclusion_entry,
        inclusion_exit,
    })
}

async fn next_notice(flight: &mut Runner, what: &str) -> Result<Output> {
    match tokio::time::timeout(STEP_TIMEOUT, flight.notices().recv()).await {
        Ok(Some(notice)) => Ok(notice.output),
        Ok(None) => bail!("the executor stopped while waiting for {what}"),
        Err(_) => bail!("no {what} within {STEP_TIMEOUT:?}"),
    }
}

enum Outcome {
    Measured(Instant, Timing),
    NotAdopted(NotAdopted),
}

/// The executor did not adopt the flight in FLY_MISSION but went to `state`.
#[derive(Debug)]
struct NotAdopted {
    state: FlightState,
    /// What its adoption alert said, if it raised one.
    alert: Option<String>,
}

/// One fresh flight: a measured sample, or the state the executor went to
/// instead of adopting the flight in FLY_MISSION.
async fn sample(bench: &Bench, breach: LatLon, tree: bool) -> Result<Result<Sample, NotAdopted>> {
    let sock = UdpSocket::bind("127.0.0.1:0")?;
    let addr = sock.local_addr()?;
    let vehicle = Vehicle {
        sock,
        peer: None,
        seq: 0,
        boot: Instant::now(),
        position: bench.inside,
    };
    let (control, control_rx) = std_mpsc::channel();
    let (measured_tx, measured_rx) = oneshot::channel();
    let thread = std::thread::spawn(move || vehicle.run(control_rx, measured_tx));

    let clock = ShellClock::start();
    let connection = ConnectionSpec::parse(&format!("udpout:{addr}"))?;
    let mut flight = if tree {
        let state_dir = std::env::temp_dir().join(format!(
            "mxd-bench-tree-{}-{}",
            std::process::id(),
            addr.port()
        ));
        let operator =
            mxd_operator::ServerConfig::new("127.0.0.1:0".parse()?, state_dir, Vec::new());
        let executor_config = bench.config.executor.clone();
        let mission = bench.mission.clone();
        let spec = TreeSpec {
            connection,
            link: link_config(&bench.config, None),
            executor: Arc::new(move |now| {
                Executor::new(executor_config.clone(), mission.clone(), now)
            }),
            services: bench.services.clone(),
            clock,
            tick: Duration::from_millis(100),
            restart: bench.config.supervisor.clone(),
            health: HealthSpec::default(),
            operator: Some(operator),
            overlay_rate_hz: 5.0,
            bindings: mxd_actors::operator::Bindings::new(""),
            operator_link_up: Arc::default(),
            scan: None,
            mission_client: None,
            flight_record: None,
        };
        Runner::Tree(Tree::start(spec).await?)
    } else {
        let spec = FlightSpec {
            connection,
            link: link_config(&bench.config, None),
            executor: Executor::new(
                bench.config.executor.clone(),
                bench.mission.clone(),
                clock.now(),
            ),
            services: bench.services.clone(),
            clock,
            tick: Duration::from_millis(100),
        };
        Runner::Flight(Flight::start(spec).await?)
    };
    flight.heartbeat()?;
    let measured = async {
        let mut alert = None;
        loop {
            match next_notice(&mut flight, "adoption in FLY_MISSION").await? {
                Output::Notice(Notice::StateChanged {
                    to: FlightState::FlyMission,
                    ..
                }) => break,
                Output::Notice(Notice::StateChanged {
                    to: FlightState::Connected,
                    ..
                }) => {}
                Output::Notice(Notice::StateChanged { to, .. }) => {
                    return Ok(Outcome::NotAdopted(NotAdopted { state: to, alert }));
                }
                Output::Notice(Notice::Alert(a)) if a.kind == AlertKind::Adopted => {
                    alert = Some(a.message)
                }
                Output::Command(Command::Autopilot {
                    intent: Intent::ReturnToLaunch,
                    ..
                }) => bail!("RTL before the breach"),
                _ => {}
            }
        }
        control.send(Control::Breach(breach))?;
        let decided = loop {
            if let Output::Command(Command::Autopilot {
                intent: Intent::ReturnToLaunch,
                ..
            }) = next_notice(&mut flight, "the RTL command").await?
            {
                break Instant::now();
            }
        };
        let timing = tokio::time::timeout(STEP_TIMEOUT, measured_rx)
            .await
            .context("the RTL command never reached the vehicle")?
            .context("the vehicle stopped before the RTL command reached it")?;
        Ok(Outcome::Measured(decided, timing))
    }
    .await;
    flight.stop().await;
    let _ = control.send(Control::Stop);
    let vehicle_result = tokio::task::spawn_blocking(move || thread.join())
        .await?
        .map_err(|_| anyhow::anyhow!("the vehicle thread panicked"))?;
    let (decided, timing) = match (measured, vehicle_result) {
        (_, Err(e)) => return Err(e.context("the vehicle end failed")),
        (Err(e), Ok(())) => return Err(e),
        (Ok(Outcome::NotAdopted(not)), Ok(())) => return Ok(Err(not)),
        (Ok(Outcome::Measured(decided, timing)), Ok(())) => (decided, timing),
    };
    Ok(Ok(Sample {
        socket_to_socket: timing.rtl_received - timing.breach_sent,
        to_decision: decided.saturating_duration_since(timing.breach_sent),
    }))
}

/// Nearest-rank percentile of sorted samples.
fn percentile(sorted: &[Duration], p: f64) -> Duration {
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

fn ms(d: Duration) -> String {
    format!("{:.2} ms", d.as_secs_f64() * 1e3)
}

fn summary(mut samples: Vec<Duration>) -> String {
    samples.sort();
    format!(
        "N={} p50 {} p99 {} max {}",
        samples.len(),
        ms(percentile(&samples, 50.0)),
        ms(percentile(&samples, 99.0)),
        ms(samples[samples.len() - 1])
    )
}

async fn run() -> Result<()> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let bench = load(&root)?;
    let started = Instant::now();
    let (mut exclusion, mut inclusion, mut decision) = (Vec::new(), Vec::new(), Vec::new());
    let mut not_adopted = Vec::new();
    for i in 0..FLIGHTS {
        let (breach, into) = if i % 2 == 0 {
            (bench.exclusion_entry, &mut exclusion)
        } else {
            (bench.inclusion_exit, &mut inclusion)
        };
        match sample(&bench, breach, false)
            .await
            .with_context(|| format!("flight {i}"))?
        {
            Ok(s) => {
                into.push(s.socket_to_socket);
                decision.push(s.to_decision);
            }
            Err(not) => not_adopted.push(not),
        }
    }
    if let Some(first) = not_adopted.first() {
        println!(
            "geofence response: {} of {FLIGHTS} flights were not adopted in FLY_MISSION and are not samples; the first went to {:?}, saying {:?}",
            not_adopted.len(),
            first.state,
            first.alert.as_deref().unwrap_or("nothing"),
        );
    }
    if exclusion.is_empty() || inclusion.is_empty() {
        bail!("no samples of one fence kind");
    }
    let all: Vec<Duration> = exclusion.iter().chain(&inclusion).copied().collect();
    let worst = all.iter().max().copied().unwrap_or_default();
    println!(
        "geofence response (breaching GLOBAL_POSITION_INT sent -> COMMAND_LONG NAV_RETURN_TO_LAUNCH received, socket to socket on loopback UDP through the link and executor actors, one fresh adopted flight per sample, {:.0} s): {}",
        started.elapsed().as_secs_f64(),
        summary(all)
    );
    println!(
        "geofence response by fence: exclusion entry {}; inclusion exit {}",
        summary(exclusion),
        summary(inclusion)
    );
    println!(
        "geofence response, breach sent -> executor's RTL notice seen by the bench: {}",
        summary(decision)
    );
    let mut tree_samples = Vec::new();
    let tree_started = Instant::now();
    for i in 0..TREE_FLIGHTS {
        let breach = if i % 2 == 0 {
            bench.exclusion_entry
        } else {
            bench.inclusion_exit
        };
        if let Ok(s) = sample(&bench, breach, true)
            .await
            .with_context(|| format!("tree flight {i}"))?
        {
            tree_samples.push(s.socket_to_socket);
        }
    }
    if tree_samples.is_empty() {
        bail!("no whole-tree samples");
    }
    let tree_worst = tree_samples.iter().max().copied().unwrap_or_default();
    println!(
        "geofence response through the whole supervision tree (Tree::start: root supervisor, executor, link, health aggregator polling at 1 Hz, telemetry stream, operator bridge; same socket-to-socket measure, {} fresh trees, {:.0} s): {}",
        tree_samples.len(),
        tree_started.elapsed().as_secs_f64(),
        summary(tree_samples)
    );
    let worst = worst.max(tree_worst);
    println!(
        "geofence response: seed target 500 ms, worst sample {} ({})",
        ms(worst),
        if worst <= Duration::from_millis(500) {
            "met"
        } else {
            "MISSED"
        }
    );
    Ok(())
}

fn main() -> Result<()> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?
        .block_on(run())
}
