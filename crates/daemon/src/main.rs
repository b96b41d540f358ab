//! The `mxd` binary: the daemon (`mxd run`), the SITL flight runner
//! (`mxd sitl`), a mission checker (`mxd check-mission`), the flight report
//! from a tlog (`mxd report`) and the audit log verifier (`mxd audit verify`).
//!
//! Exit codes (sysexits): 0 stopped by SIGTERM/SIGINT or check passed;
//! 1 a SITL flight was judged failed; 2 bad command line (clap); 65 the
//! audit chain does not verify; 69 something needed is unavailable (a port
//! in use, a locked state folder, a missing device); 70 the supervision
//! tree stopped by itself; 78 the configuration is wrong.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Result;
use clap::{Parser, Subcommand};
use mxd::daemon::{Ended, Overrides, StartFailure};
use mxd::load::{check_mission, load};
use mxd::sitl::{SitlOptions, SitlVehicle, fly};
use mxd_sitl::Timing;

#[derive(Parser, Debug)]
#[command(
    name = "mxd",
    version,
    about = "Mission executor daemon for ArduPilot / PX4 companion computers"
)]
struct Cli {
    /// `human` (default on a terminal) or `json` (one object per line).
    #[arg(long, global = true)]
    log_format: Option<LogFormat>,
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, clap::ValueEnum)]
enum LogFormat {
    Human,
    Json,
}

#[derive(Subcommand, Debug)]
enum AuditCmd {
    /// Check the hash chain of an audit log; prints the summary.
    Verify { file: PathBuf },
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
        /// Override `health.listen` (`/health`, `/metrics`).
        #[arg(long)]
        health_listen: Option<String>,
        /// Override `operator.listen`.
        #[arg(long)]
        operator_listen: Option<String>,
        /// Override `flight_log.dir` (and the default operator state folder under it).
        #[arg(long)]
        data_dir: Option<PathBuf>,
        /// MapObjects file for the BIT's pre-flight pull when no `[mission_client]` is configured.
        #[arg(long)]
        map_objects: Option<PathBuf>,
        /// Replaces `scan.feed`: where the detection feed is received (runs the
        /// scan controller with default rules when the config has no `[scan]`).
        #[arg(long)]
        scan_feed: Option<String>,
        /// Replaces `mission_client.server`: the ground server's base URL (runs
        /// the mission client with its defaults when the config has none).
        #[arg(long)]
        ground_server: Option<String>,
    },
    /// The operator audit log.
    Audit {
        #[command(subcommand)]
        command: AuditCmd,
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
        /// Accept a DEGRADED pre-flight BIT (a plan without an inclusion
        /// fence, say) as the operator would with `mxd-operator ack-bit`.
        #[arg(long)]
        acknowledge_degraded: bool,
    },
    /// `just sitl`: the daemon process against the simulated vehicle and the
    /// reference ground server, with a scripted operator (signed launch, an
    /// operator-link outage, DONE), or with `--scenario` a scripted detector
    /// and the operator's target decisions.
    SitlDaemon {
        /// Simulated vehicle: sim seconds per wall second.
        #[arg(long, default_value_t = 5.0)]
        speedup: f64,
        /// The scripted operator-link outage (wall time; degraded after 5 s, lost after 30 s).
        #[arg(long, default_value = "8s", value_parser = humantime_duration)]
        outage: Duration,
        #[arg(long, default_value = "10m", value_parser = humantime_duration)]
        timeout: Duration,
        /// A target scenario: `target-follow`, `inspect-target`
        /// (`sitl/targets/NAME.toml`) or a path to one.
        #[arg(long)]
        scenario: Option<String>,
        /// MAVLink 2 signing on the autopilot link (a fresh key, set on the vehicle first).
        #[arg(long)]
        signing: bool,
        /// The daemon listens on UDP (`udpin:`) and the vehicle sends to it.
        #[arg(long)]
        link_udpin: bool,
        /// The run's folder (emptied first; default `flights/daemon`, or
        /// `flights/NAME` for a scenario).
        #[arg(long)]
        data_dir: Option<PathBuf>,
    },
    /// Build the flight report (map, GeoJSON, timeline, safety verdicts) from a
    /// tlog: mxd's, QGroundControl's or MAVProxy's.
    Report {
        tlog: PathBuf,
        /// The mission as planned (JSON, .plan, .waypoints), for a tlog
        /// that does not carry its upload.
        #[arg(long)]
        mission: Option<PathBuf>,
        /// Its mission limits (default: as `check-mission`).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Default: `NAME.report/` beside the tlog.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Validate a mission file (mxd JSON, QGroundControl .plan or QGC WPL 110,
    /// told by its content) and print every problem.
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

fn init_logging(format: Option<LogFormat>) {
    use std::io::IsTerminal;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| "warn,mxd=info,mxd_actors=info".into());
    let format = format.unwrap_or(if std::io::stderr().is_terminal() {
        LogFormat::Human
    } else {
        LogFormat::Json
    });
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false);
    match format {
        LogFormat::Human => builder.init(),
        LogFormat::Json => builder.json().flatten_event(true).init(),
    }
}

/// sysexits codes.
const EX_DATAERR: i32 = 65;
const EX_UNAVAILABLE: i32 = 69;
const EX_SOFTWARE: i32 = 70;
const EX_CONFIG: i32 = 78;

#[tokio::main]
async fn main() -> Result<()> {
    let cli = Cli::parse();
    init_logging(cli.log_format);
    match cli.command {
        Cmd::Run {
            config,
            connect,
            mission,
            health_listen,
            operator_listen,
            data_dir,
            map_objects,
            scan_feed,
            ground_server,
        } => {
            let overrides = Overrides {
                connect,
                health_listen,
                operator_listen,
                data_dir,
                map_objects,
                scan_feed,
                ground_server,
            };
            let code = run_daemon(config, mission, overrides).await;
            std::process::exit(code);
        }
        Cmd::Audit {
            command: AuditCmd::Verify { file },
        } => match mxd_operator::verify_audit(&file) {
            Ok(summary) => {
                println!("{}: chain verifies: {summary:?}", file.display());
                Ok(())
            }
            Err(e) => {
                eprintln!("{}: {e}", file.display());
                std::process::exit(EX_DATAERR);
            }
        },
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
        Cmd::SitlDaemon {
            speedup,
            outage,
            timeout,
            scenario,
            data_dir,
            signing,
            link_udpin,
        } => {
            let root =
                mxd::load::find_root_holding(std::path::Path::new("config/sitl-daemon.toml"))?;
            mxd::sitl_daemon::run(mxd::sitl_daemon::SitlDaemonOptions {
                root,
                speedup,
                outage,
                timeout,
                scenario,
                data_dir,
                signing,
                link_udpin,
            })
            .await
        }
        Cmd::Report {
            tlog,
            mission,
            config,
            out,
        } => {
            let (dir, report) = mxd::report::from_tlog::report_command(
                &tlog,
                mission.as_deref(),
                config.as_deref(),
                out,
            )?;
            println!(
                "{}: report in {}: {}",
                tlog.display(),
                dir.display(),
                report.summary
            );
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

/// Runs the daemon until a signal; the exit code says how it ended.
async fn run_daemon(
    config: Option<PathBuf>,
    mission: Option<PathBuf>,
    overrides: Overrides,
) -> i32 {
    let loaded = match daemon_config(config).and_then(|path| load(&path, mission.as_deref())) {
        Ok(loaded) => loaded,
        Err(e) => {
            tracing::error!("{e:#}");
            return EX_CONFIG;
        }
    };
    let daemon = match mxd::daemon::start(loaded, overrides).await {
        Ok(d) => d,
        Err(e) => {
            let code = match e {
                StartFailure::Config(_) => EX_CONFIG,
                StartFailure::Unavailable(_) => EX_UNAVAILABLE,
            };
            tracing::error!("{e}");
            return code;
        }
    };
    tracing::info!(
        flight_dir = %daemon.flight_dir.display(),
        health = ?daemon.tree.peers.health_addr(),
        operator = daemon.operator_url.as_deref().unwrap_or("none"),
        "mxd running"
    );
    match daemon.run_until_signal().await {
        Ok(Ended::Signal(_)) => 0,
        Ok(Ended::TreeStopped) => EX_SOFTWARE,
        Err(e) => {
            tracing::error!("{e:#}");
            EX_SOFTWARE
        }
    }
}
