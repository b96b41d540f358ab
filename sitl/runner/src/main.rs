//! `mxd-sitl`: the SITL workshop around the flight binary. `fly` runs one
//! whole flight in-process against the simulated vehicle (or an external
//! autopilot SITL) and judges it; `daemon` (`just sitl`) runs the `mxd`
//! binary beside this one as a process, with the simulated vehicle, the
//! reference ground server and a scripted operator.
//!
//! Exit codes: 0 the flight passed; 1 it was judged failed (or could not
//! run); 2 bad command line (clap).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Result;
use clap::{Parser, Subcommand};
use mxd_sitl::Timing;
use mxd_sitl_runner::sitl::{SitlOptions, SitlVehicle, fly};

#[derive(Parser, Debug)]
#[command(
    name = "mxd-sitl",
    version,
    about = "Fly mxd against the simulated vehicle or an autopilot SITL and judge the flight"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Fly one mission against the simulated vehicle (or an external SITL) and judge it.
    Fly {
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
        /// Accept a DEGRADED pre-flight BIT (a plan without an inclusion
        /// fence, say) as the operator would with `mxd-operator ack-bit`.
        #[arg(long)]
        acknowledge_degraded: bool,
    },
    /// `just sitl`: the daemon process against the simulated vehicle and the
    /// reference ground server, with a scripted operator (signed launch, an
    /// operator-link outage, DONE), or with `--scenario` a scripted detector
    /// and the operator's target decisions.
    Daemon {
        /// Simulated vehicle: sim seconds per wall second.
        #[arg(long, default_value_t = 5.0)]
        speedup: f64,
        /// The scripted operator-link outage (wall time; degraded after 5 s, lost after 30 s).
        #[arg(long, default_value = "8s", value_parser = humantime_duration)]
        outage: Duration,
        #[arg(long, default_value = "10m", value_parser = humantime_duration)]
        timeout: Duration,
        /// A target scenario: `target-follow`, `inspect-target`, `console`
        /// (`sitl/targets/NAME.toml`) or a path to one.
        #[arg(long)]
        scenario: Option<String>,
        /// The run's folder (emptied first; default `flights/daemon`, or
        /// `flights/NAME` for a scenario).
        #[arg(long)]
        data_dir: Option<PathBuf>,
        /// Serve the browser console here (`mxd-operator console`; default
        /// 127.0.0.1:8700) and leave the operator's decisions to it: BIT
        /// acknowledgement, launch, target decisions, RTL.
        #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:8700")]
        console: Option<String>,
        /// The operator link's address instead of the configuration's.
        #[arg(long)]
        operator_listen: Option<String>,
        /// The health endpoint's address instead of the configuration's.
        #[arg(long)]
        health_listen: Option<String>,
        /// A TOML merged over `config/sitl-daemon.toml` for this run (tables
        /// merge, arrays append, values replace): `just attack`'s daemon.
        #[arg(long)]
        config_overlay: Option<PathBuf>,
        /// MAVLink 2 signing on the autopilot link (a fresh key, set on the vehicle first).
        #[arg(long)]
        signing: bool,
        /// The daemon listens on UDP (`udpin:`) and the vehicle sends to it.
        #[arg(long)]
        link_udpin: bool,
    },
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

fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| "warn,mxd=info,mxd_actors=info,mxd_sitl_runner=info".into());
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .init();
}

#[tokio::main]
async fn main() -> Result<()> {
    let cli = Cli::parse();
    init_logging();
    match cli.command {
        Cmd::Fly {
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
            acknowledge_degraded,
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
            opts.acknowledge_degraded = acknowledge_degraded;
            let result = fly(opts).await?;
            if !result.outcome.passed() {
                std::process::exit(1);
            }
            Ok(())
        }
        Cmd::Daemon {
            speedup,
            outage,
            timeout,
            scenario,
            data_dir,
            console,
            operator_listen,
            health_listen,
            config_overlay,
            signing,
            link_udpin,
        } => {
            let root =
                mxd::load::find_root_holding(std::path::Path::new("config/sitl-daemon.toml"))?;
            mxd_sitl_runner::sitl_daemon::run(mxd_sitl_runner::sitl_daemon::SitlDaemonOptions {
                root,
                speedup,
                outage,
                timeout,
                scenario,
                data_dir,
                console,
                operator_listen,
                health_listen,
                config_overlay,
                signing,
                link_udpin,
            })
            .await
        }
    }
}
