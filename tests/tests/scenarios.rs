//! Whole-flight scenarios that fly on every peer: the simulated vehicle and
//! the real autopilots. A scenario says what the flight is (vehicle,
//! mission, bench parameters, operator hints) and what goes wrong; each peer
//! gets the fault the way it can take it (the simulated vehicle from its
//! scenario file, a real autopilot from a ground station on its second port
//! or its `SIM_*` parameters), and both flights are held to the same
//! judgement and the same state timeline.

#![allow(dead_code)]

use std::path::PathBuf;
use std::time::Duration;

use mxd_core::executor::FlightState;
use mxd_core::position::LatLon;
use mxd_core::telemetry::FlightMode;
use mxd_sitl_runner::sitl::{LinkFaults, ScriptedHint, SitlOptions, SitlVehicle};
use tokio::sync::mpsc;

use crate::autopilots::{GroundStation, RealSitl, RealVehicle, SPEEDUP};
use crate::util::{self, Flown};

/// Who flies the scenario.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Peer {
    Sim,
    Real(RealVehicle),
}

impl Peer {
    fn tag(self) -> &'static str {
        match self {
            Peer::Sim => "sim",
            Peer::Real(RealVehicle::ArduCopter) => "arducopter",
            Peer::Real(RealVehicle::ArduPlane) => "arduplane",
            Peer::Real(RealVehicle::Px4) => "px4",
        }
    }
}

/// A ground station takes the vehicle to `to` once the plan item
/// `when_current` is current: the real-autopilot side of the simulated
/// vehicle's `[[push]]`.
#[derive(Copy, Clone, Debug)]
pub struct PushOut {
    pub when_current: u16,
    pub to: LatLon,
    pub alt_rel_m: f64,
}

/// After the push-out, once the vehicle shows mxd's RTL, a pilot at the
/// ground station selects `mode`, holds it for `hold` (wall time), then
/// lands: the real-autopilot side of the simulated vehicle's `[[pilot]]`.
#[derive(Copy, Clone, Debug)]
pub struct Takeover {
    pub mode: FlightMode,
    pub hold: Duration,
}

#[derive(Clone, Debug)]
pub struct Scenario {
    pub name: &'static str,
    pub vehicle: SitlVehicle,
    pub mission: Option<PathBuf>,
    /// The simulated vehicle's own script (`sitl/scenarios/*.toml`).
    pub sim_scenario: Option<PathBuf>,
    /// Bench set-up for every peer, on top of the vehicle's defaults.
    pub vehicle_params: Vec<(String, f32)>,
    pub hints: Vec<ScriptedHint>,
    pub push_out: Option<PushOut>,
    pub takeover: Option<Takeover>,
    /// A lossy proxy between mxd and the vehicle, on every peer.
    pub link_faults: Option<LinkFaults>,
    /// The simulated vehicle's speed-up when wall-time faults (an outage)
    /// must mean the same sim time on both peers; default: the sim tests'.
    pub sim_speedup: Option<f64>,
    /// The daemon configuration, if not the vehicle's default.
    pub config: Option<PathBuf>,
    /// Keep watching after the executor halts, to see the vehicle home.
    pub watch_after_halt: Duration,
    /// A scripted operator accepts a DEGRADED BIT (a plan without fences).
    pub acknowledge_degraded: bool,
    /// Wall time for the flight on every peer, if longer than the default.
    pub real_timeout: Option<Duration>,
}

impl Scenario {
    pub fn new(name: &'static str, vehicle: SitlVehicle) -> Scenario {
        Scenario {
            name,
            vehicle,
            mission: None,
            sim_scenario: None,
            vehicle_params: Vec::new(),
            hints: Vec::new(),
            push_out: None,
            takeover: None,
            link_faults: None,
            sim_speedup: None,
            config: None,
            watch_after_halt: Duration::ZERO,
            acknowledge_degraded: false,
            real_timeout: None,
        }
    }
}

/// Real flights get this much wall time: a mission of a few hundred sim
/// seconds at [`SPEEDUP`], with room for a loaded machine.
const REAL_FLIGHT_TIMEOUT: Duration = Duration::from_secs(480);

/// Flies `scenario` on `peer` through the same runner `mxd-sitl fly` uses.
pub async fn fly_on(scenario: &Scenario, peer: Peer) -> Flown {
    let test = format!("{}-{:?}-{}", scenario.name, scenario.vehicle, peer.tag()).to_lowercase();
    let mut opts: SitlOptions = util::options(scenario.vehicle, &test);
    opts.mission = scenario.mission.clone();
    opts.vehicle_params
        .extend(scenario.vehicle_params.iter().cloned());
    opts.hints = scenario.hints.clone();
    opts.link_faults = scenario.link_faults.clone();
    opts.watch_after_halt = scenario.watch_after_halt;
    opts.acknowledge_degraded = scenario.acknowledge_degraded;
    if scenario.config.is_some() {
        opts.config = scenario.config.clone();
    }
    let Peer::Real(real) = peer else {
        if let Some(s) = &scenario.sim_scenario {
            opts.scenario = Some(s.clone());
        }
        if let Some(speedup) = scenario.sim_speedup {
            opts.speedup = speedup;
            opts.timeout = REAL_FLIGHT_TIMEOUT;
        }
        if let Some(timeout) = scenario.real_timeout {
            opts.timeout = timeout;
        }
        return util::fly(opts).await;
    };
    let sitl = RealSitl::start(real, SPEEDUP);
    opts.connect = Some(sitl.connection());
    opts.speedup = SPEEDUP;
    opts.timeout = scenario.real_timeout.unwrap_or(REAL_FLIGHT_TIMEOUT);
    let (states_tx, states) = mpsc::unbounded_channel();
    opts.state_observer = Some(states_tx);
    let ground = tokio::spawn(ground_station(
        sitl.gcs_connection(),
        scenario.vehicle == SitlVehicle::Plane,
        scenario.push_out,
        scenario.takeover,
        states,
    ));
    let flown = util::fly(opts).await;
    ground.abort();
    eprintln!(
        "{test}: real SITL log {}, flight report {}",
        sitl.log_path().display(),
        flown.result.report_dir.display()
    );
    drop(sitl);
    flown
}

/// What the ground station does during a real flight: a plane's pilot arms
/// and selects AUTO once the executor shows WAIT_AUTO; a push-out takes
/// the vehicle away in GUIDED after its trigger waypoint; a takeover
/// overrules mxd's RTL after it.
async fn ground_station(
    spec: Option<String>,
    pilot: bool,
    push_out: Option<PushOut>,
    takeover: Option<Takeover>,
    mut states: mpsc::UnboundedReceiver<FlightState>,
) {
    if !pilot && push_out.is_none() {
        return;
    }
    let spec = spec.expect("this autopilot has no ground-station port");
    let gcs = GroundStation::connect(&spec).await;
    if pilot {
        while let Some(state) = states.recv().await {
            if state == FlightState::WaitAuto {
                tokio::time::sleep(Duration::from_secs(1)).await;
                gcs.arm_and_auto().await;
                break;
            }
        }
    }
    if let Some(push) = push_out {
        gcs.push_out_after(push).await;
    }
    if let Some(t) = takeover {
        gcs.take_over_after_rtl(t).await;
    }
    // Stay connected (and heartbeating) until the flight is over.
    std::future::pending::<()>().await;
}
