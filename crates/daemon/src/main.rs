//! The `mxd` binary, what runs on the drone: the daemon (`mxd run`), a
//! mission checker (`mxd check-mission`), the flight report from a tlog
//! (`mxd report`) and the audit log verifier (`mxd audit verify`). The SITL
//! tooling is `mxd-sitl` (`sitl/runner`), so none of it is linked in here.
//!
//! Exit codes (sysexits): 0 stopped by SIGTERM/SIGINT or check passed;
//! 2 bad command line (clap); 65 the
//! audit chain does not verify; 69 something needed is unavailable (a port
//! in use, a locked state folder, a missing device); 70 the supervision
//! tree stopped by itself; 78 the configuration is wrong.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Parser, Subcommand};
use mxd::daemon::{Ended, Overrides, StartFailure};
use mxd::load::{check_mission, load};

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
    /// Check the hash chain of an audit log (every segment); prints the summary.
    Verify {
        /// The active file, `<state_dir>/audit.jsonl`; its rotated
        /// segments beside it are read too.
        file: PathBuf,
        /// `N:HEAD` from an event's `audit` field (kept by the ground):
        /// the log must hold line N with that hash, so nothing the ground
        /// was told of was rewritten or removed.
        #[arg(long, value_name = "N:HEAD")]
        anchor: Option<mxd_operator::audit::AuditAnchor>,
    },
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
        /// Against the simulator only: lets the configuration enrol the
        /// simulator's operator keys, whose private halves are in the
        /// repository. A vehicle's daemon never gets this flag.
        #[arg(long)]
        sitl: bool,
    },
    /// The operator audit log.
    Audit {
        #[command(subcommand)]
        command: AuditCmd,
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
    /// The systemd unit's drop-in for a configuration: `IPAddressAllow=` for
    /// each peer it names, `ReadWritePaths=` for state folders outside
    /// `/var/lib/mxd` (`config/systemd/mxd.service`).
    SystemdDropIn {
        /// Default: `config/mxd.toml` in the checkout or `/etc/mxd/mxd.toml`.
        #[arg(long)]
        config: Option<PathBuf>,
        /// A network the configuration's listeners (a wildcard operator
        /// link, say) are reached from: an address or CIDR (repeatable).
        #[arg(long)]
        allow: Vec<mxd::systemd::Allow>,
        /// Write it here, e.g. `/etc/systemd/system/mxd.service.d/network.conf`
        /// (default: standard output).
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
            sitl,
        } => {
            let overrides = Overrides {
                connect,
                health_listen,
                operator_listen,
                data_dir,
                map_objects,
                scan_feed,
                ground_server,
                sitl,
            };
            let code = run_daemon(config, mission, overrides).await;
            std::process::exit(code);
        }
        Cmd::Audit {
            command: AuditCmd::Verify { file, anchor },
        } => match mxd_operator::audit::verify_audit_to(&file, anchor.as_ref()) {
            Ok(summary) => {
                let anchored = anchor.map_or(String::new(), |a| {
                    format!("; line {} matches the anchor {a}", a.n)
                });
                println!(
                    "{}: chain verifies: {} lines in {} segment(s), head {}{anchored}",
                    file.display(),
                    summary.lines,
                    summary.segments,
                    summary.head
                );
                Ok(())
            }
            Err(e) => {
                eprintln!("{}: {e}", file.display());
                std::process::exit(EX_DATAERR);
            }
        },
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
        Cmd::SystemdDropIn { config, allow, out } => {
            let path = daemon_config(config)?;
            let dropin = std::fs::read_to_string(&path)
                .map_err(|e| e.to_string())
                .and_then(|text| {
                    mxd_core::config::Config::from_toml_str(&text).map_err(|e| e.to_string())
                })
                .and_then(|c| mxd::systemd::drop_in(&c, &path, &allow).map_err(|e| e.to_string()));
            match (dropin, out) {
                (Err(e), _) => {
                    eprintln!("{}: {e}", path.display());
                    std::process::exit(EX_CONFIG);
                }
                (Ok(text), None) => print!("{text}"),
                (Ok(text), Some(out)) => std::fs::write(&out, text)
                    .map_err(|e| anyhow::anyhow!("writing {}: {e}", out.display()))?,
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
