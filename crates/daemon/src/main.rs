//! The `mxd` binary: the daemon (`mxd run`), the SITL flight runner
//! (`mxd sitl`) and a mission checker (`mxd check-mission`).

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use mxd::load::{check_mission, link_config, load};
use mxd::services::{DaemonServices, PeerReadiness};
use mxd::sitl::{SitlOptions, SitlVehicle, fly};
use mxd_actors::clock::ShellClock;
use mxd_actors::flight::{Flight, FlightSpec};
use mxd_core::executor::Executor;
use mxd_link::ConnectionSpec;
use mxd_sitl::Timing;

#[derive(Parser, Debug)]
#[command(
    name = "mxd",
    version,
    about = "Mission executor daemon for ArduPilot / PX4 companion computers"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Run the daemon against the flight controller named in the configuration.
    Run {
        /// Default: `config/mxd.toml` in the checkout or `/etc/mxd/mxd.toml`.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Override `link.connection`, e.g. `serial:/dev/ttyACM0:57600`.
        #[arg(long)]
        connect: Option<String>,
        #[arg(long)]
        mission: Option<PathBuf>,
    },
    /// Fly one mission against the simulated vehicle (or an external SITL) and judge it.
    Sitl {
        /// copter, plane or px4.
        #[arg(default_value = "copter")]
        vehicle: SitlVehicle,
        /// Fly an external autopilot SITL instead, e.g. `tcpout:127.0.0.1:5760`.
        #[arg(long)]
        connect: Option<String>,
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long)]
        mission: Option<PathBuf>,
        /// Simulated vehicle: sim seconds per wall second.
        #[arg(long, default_value_t = 10.0)]
        speedup: f64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// ardupilot (real boot-to-ready times) or fast.
        #[arg(long, default_value = "ardupilot")]
        timing: Timing,
        /// Fault-injection scenario for the simulated vehicle (sitl/scenarios/*.toml).
        #[arg(long)]
        scenario: Option<PathBuf>,
        /// Report folder.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Give up after this long (wall time), e.g. `10m`.
        #[arg(long, default_value = "10m", value_parser = humantime_duration)]
        timeout: Duration,
        /// Set an autopilot parameter before the flight, e.g.
        /// `--param SIM_BATT_CAP_AH=1` (repeatable; added to the vehicle's
        /// bench set-up, which for a plane is `RTL_AUTOLAND=2`).
        #[arg(long = "param", value_parser = param_assignment)]
        params: Vec<(String, f32)>,
    },
    /// Validate a mission file (JSON or QGroundControl .plan) and print every problem.
    CheckMission {
        path: PathBuf,
        /// Default: `config/mxd.toml` in the checkout or `/etc/mxd/mxd.toml`.
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

/// `--config`, or the default `load::default_daemon_config` finds.
fn daemon_config(explicit: Option<PathBuf>) -> Result<PathBuf> {
    match explicit {
        Some(path) => Ok(path),
        None => mxd::load::default_daemon_config(),
    }
}

fn param_assignment(s: &str) -> Result<(String, f32), String> {
    let (name, value) = s
        .split_once('=')
        .ok_or_else(|| format!("{s:?}: expected NAME=VALUE, e.g. RTL_AUTOLAND=2"))?;
    let value: f32 = value
        .trim()
        .parse()
        .map_err(|e| format!("{s:?}: {value:?} is not a number: {e}"))?;
    Ok((name.trim().to_string(), value))
}

fn humantime_duration(s: &str) -> Result<Duration, String> {
    humantime::parse_duration(s).map_err(|e| e.to_string())
}

#[tokio::main]
async fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .with_target(false)
        .init();
    match Cli::parse().command {
        Cmd::Run {
            config,
            connect,
            mission,
        } => run_daemon(daemon_config(config)?, connect, mission).await,
        Cmd::Sitl {
            vehicle,
            connect,
            config,
            mission,
            speedup,
            seed,
            timing,
            scenario,
            out,
            timeout,
            params,
        } => {
            let mut opts = SitlOptions::new(vehicle);
            opts.connect = connect;
            opts.config = config;
            opts.mission = mission;
            opts.speedup = speedup;
            opts.seed = seed;
            opts.timing = timing;
            opts.scenario = scenario;
            opts.out_dir = out;
            opts.timeout = timeout;
            opts.vehicle_params.extend(params);
            let result = fly(opts).await?;
            if !result.outcome.passed() {
                std::process::exit(1);
            }
            Ok(())
        }
        Cmd::CheckMission { path, config } => {
            let mission = check_mission(&path, &daemon_config(config)?)?;
            println!(
                "{}: mission {} is valid ({} waypoints, {} fences)",
                path.display(),
                mission.id.0,
                mission.waypoints.len(),
                mission.fences.len()
            );
            Ok(())
        }
    }
}

async fn run_daemon(
    config_path: PathBuf,
    connect: Option<String>,
    mission: Option<PathBuf>,
) -> Result<()> {
    let loaded = load(&config_path, mission.as_deref())?;
    let config = loaded.config;
    let connection = connect.unwrap_or_else(|| config.link.connection.clone());
    let connection = ConnectionSpec::parse(&connection).context("link.connection")?;
    let flight_dir = config.flight_log.dir.clone();
    std::fs::create_dir_all(&flight_dir)
        .with_context(|| format!("creating {}", flight_dir.display()))?;
    let tlog = config
        .flight_log
        .tlog
        .then(|| flight_dir.join("flight.tlog"));
    let clock = ShellClock::start();
    // The operator bridge, scan controller and telemetry stream are not part
    // of this build yet, so the BIT reports them as not ready and the daemon
    // never arms on its own; it still adopts and supervises a flight in progress.
    let services = DaemonServices {
        store_dir: flight_dir,
        map_objects_source: None,
        peers: PeerReadiness {
            operator_link_up: false,
            scan_controller_ready: false,
            telemetry_stream_ready: false,
        },
    };
    let spec = FlightSpec {
        connection,
        link: link_config(&config, tlog),
        executor: Executor::new(config.executor.clone(), loaded.mission, clock.now()),
        services: Arc::new(services),
        clock,
        tick: Duration::from_millis(100),
    };
    let mut flight = Flight::start(spec).await?;
    tracing::warn!("mxd running; Ctrl-C to stop");
    loop {
        tokio::select! {
            _ = tokio::signal::ctrl_c() => break,
            notice = flight.notices.recv() => match notice {
                Some(notice) => tracing::info!(at_ms = notice.at.as_ms(), "{:?}", notice.command),
                None => break,
            },
        }
    }
    flight.stop().await;
    Ok(())
}
