//! `mxd run`: the configuration turned into a running supervision tree.
//!
//! [`start`] builds the tree's specification from the loaded configuration
//! (link, executor, restart policy, health endpoints, telemetry overlay,
//! the `[operator]` section) and starts it; [`Daemon::run_until_signal`]
//! logs what the executor does and stops everything in order on SIGTERM or
//! SIGINT, so the tlog, the audit log and the event queue are flushed and
//! closed, never left half-written. SIGHUP reloads the operator list from
//! the configuration file (revocation, expiry, roles) without a restart; a
//! file that does not load is refused with the reason and the old list
//! stays. The same function runs under `mxd
//! run`, in the end-to-end tests, and under the SITL daemon scenario.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::{Context, Result};
use mxd_actors::clock::ShellClock;
use mxd_actors::executor::FlightNotice;
use mxd_actors::tree::{HealthSpec, MissionClientSpec, ScanSpec, Tree, TreeSpec};
use mxd_core::config::ScanSection;
use mxd_core::executor::{Executor, FlightState, Notice, Output};
use mxd_core::scan::feed::FeedLimits;
use mxd_link::ConnectionSpec;
use mxd_mission_client::{MissionClient, MissionClientConfig};
use mxd_operator::{OperatorSection, ServerConfig};

use crate::load::{Loaded, link_config};
use crate::services::{DaemonServices, PeerReadiness, Readiness};

/// What `mxd run` may override on the command line.
#[derive(Clone, Debug, Default)]
pub struct Overrides {
    pub connect: Option<String>,
    /// Replaces `health.listen` (`127.0.0.1:0` picks a free port).
    pub health_listen: Option<String>,
    /// Replaces `operator.listen`.
    pub operator_listen: Option<String>,
    /// Replaces `flight_log.dir` and, unless the section names one,
    /// the operator state folder (`<dir>/operator`).
    pub data_dir: Option<PathBuf>,
    /// The MapObjects file the BIT's pre-flight pull reads and caches when
    /// no `[mission_client]` is configured (without either, the BIT item
    /// fails unless a cache is there).
    pub map_objects: Option<PathBuf>,
    /// Replaces `scan.feed` (`127.0.0.1:0` picks a free port); without a
    /// `[scan]` section, runs the scan controller with default rules.
    pub scan_feed: Option<String>,
    /// Replaces `mission_client.server`; without a `[mission_client]`
    /// section, runs the mission client with its defaults.
    pub ground_server: Option<String>,
    /// `mxd run --sitl`: against the simulator, so the simulator's
    /// checked-in operator keys may be enrolled. Never set on a vehicle.
    pub sitl: bool,
}

/// The `[scan]` section as the tree takes it.
fn scan_spec(loaded: &Loaded, overrides: &Overrides) -> Result<Option<ScanSpec>, StartFailure> {
    let default = ScanSection::default();
    let section = match (&loaded.config.scan, &overrides.scan_feed) {
        (Some(section), _) => section,
        // `--scan-feed` alone runs the scan controller with default rules.
        (None, Some(_)) => &default,
        (None, None) => return Ok(None),
    };
    let feed = overrides.scan_feed.as_deref().unwrap_or(&section.feed);
    Ok(Some(ScanSpec {
        config: section.rules.clone(),
        feed: parse_addr("scan.feed", feed)?,
        limits: FeedLimits::default(),
    }))
}

/// The `[mission_client]` section: its state folder defaults to
/// `<data dir>/mission-client`; the client is opened (folder locked,
/// interrupted writes swept, pending diffs loaded) before the tree starts.
async fn mission_client_spec(
    loaded: &Loaded,
    overrides: &Overrides,
) -> Result<Option<MissionClientSpec>, StartFailure> {
    // `--ground-server` alone runs the mission client with its defaults.
    let mut table = match (&loaded.config.mission_client, &overrides.ground_server) {
        (Some(table), _) => table.clone(),
        (None, Some(_)) => toml::Table::new(),
        (None, None) => return Ok(None),
    };
    let base = loaded.config_path.parent().unwrap_or(Path::new("."));
    let state_dir = match table.get("state_dir").and_then(|v| v.as_str()) {
        Some(dir) => base.join(dir),
        None => flight_dir(loaded, overrides).join("mission-client"),
    };
    table.insert(
        "state_dir".into(),
        toml::Value::String(state_dir.display().to_string()),
    );
    if let Some(server) = &overrides.ground_server {
        table.insert("server".into(), toml::Value::String(server.clone()));
    }
    let config: MissionClientConfig = table
        .try_into()
        .map_err(|e| StartFailure::Config(anyhow::anyhow!("[mission_client]: {e}")))?;
    let client = MissionClient::open(config)
        .await
        .map_err(|e| StartFailure::Unavailable(anyhow::anyhow!("mission client: {e}")))?;
    Ok(Some(MissionClientSpec {
        client: Arc::new(client),
        mission: Arc::new(loaded.mission.clone()),
        retry_check: Duration::from_secs(1),
    }))
}

/// Why the daemon could not start, sorted for the exit code.
#[derive(Debug, thiserror::Error)]
pub enum StartFailure {
    /// The configuration is wrong (exit 78, EX_CONFIG).
    #[error("{0:#}")]
    Config(anyhow::Error),
    /// Something it needs is not there (exit 69, EX_UNAVAILABLE): a port
    /// in use, a serial device missing, a locked state folder.
    #[error("{0:#}")]
    Unavailable(anyhow::Error),
}

/// A running daemon.
#[derive(Debug)]
pub struct Daemon {
    pub tree: Tree,
    pub flight_dir: PathBuf,
    /// The operator link's URL, when there is one.
    pub operator_url: Option<String>,
    report: ReportSpec,
    /// Where SIGHUP reads the operator list again.
    reload: Reload,
}

/// What a reload needs: the file and the command line it was read with,
/// and the vehicle id in force (a reload may not rename the vehicle).
#[derive(Clone, Debug)]
struct Reload {
    config_path: PathBuf,
    overrides: Overrides,
    vehicle_id: Option<String>,
}

/// What the flight report written at DONE needs besides the flight folder.
#[derive(Clone, Debug)]
struct ReportSpec {
    mission: mxd_core::mission::Mission,
    limits: mxd_core::safety::SafetyLimits,
    /// How long the tlog may hold frames unwritten.
    tlog_flush: Duration,
}

/// The `[operator]` section, validated, with its state folder resolved
/// against the configuration's folder.
pub fn operator_config(
    loaded: &Loaded,
    overrides: &Overrides,
) -> Result<Option<ServerConfig>, StartFailure> {
    operator_config_of(&loaded.config, &loaded.config_path, overrides)
}

fn operator_config_of(
    config: &mxd_core::config::Config,
    config_path: &Path,
    overrides: &Overrides,
) -> Result<Option<ServerConfig>, StartFailure> {
    let Some(table) = &config.operator else {
        return Ok(None);
    };
    let explicit_dir = table.contains_key("state_dir");
    let mut section: OperatorSection = table
        .clone()
        .try_into()
        .map_err(|e| StartFailure::Config(anyhow::anyhow!("[operator]: {e}")))?;
    if let Some(listen) = &overrides.operator_listen {
        section.listen = listen.clone();
    }
    section.sitl = overrides.sitl;
    let base = config_path.parent().unwrap_or(Path::new("."));
    if !explicit_dir {
        section.state_dir = flight_dir_of(config, config_path, overrides).join("operator");
    } else if section.state_dir.is_relative() {
        section.state_dir = base.join(&section.state_dir);
    }
    let config = section
        .validate()
        .map_err(|e| StartFailure::Config(anyhow::anyhow!("{e}")))?;
    Ok(Some(config))
}

fn flight_dir(loaded: &Loaded, overrides: &Overrides) -> PathBuf {
    flight_dir_of(&loaded.config, &loaded.config_path, overrides)
}

fn flight_dir_of(
    config: &mxd_core::config::Config,
    config_path: &Path,
    overrides: &Overrides,
) -> PathBuf {
    let base = config_path.parent().unwrap_or(Path::new("."));
    match &overrides.data_dir {
        Some(dir) => dir.clone(),
        None if config.flight_log.dir.is_relative() => base.join(&config.flight_log.dir),
        None => config.flight_log.dir.clone(),
    }
}

fn parse_addr(key: &str, s: &str) -> Result<Option<SocketAddr>, StartFailure> {
    if s.trim().is_empty() {
        return Ok(None);
    }
    s.parse()
        .map(Some)
        .map_err(|e| StartFailure::Config(anyhow::anyhow!("{key} = {s:?}: {e}")))
}

/// The flight record's file in the flight-log folder: which mission the
/// vehicle holds, for an executor or daemon restart (`mxd_actors::record`).
pub const FLIGHT_RECORD: &str = "flight-record.json";

/// Starts the supervision tree the configuration describes.
pub async fn start(loaded: Loaded, overrides: Overrides) -> Result<Daemon, StartFailure> {
    let config = loaded.config.clone();
    let connection = overrides
        .connect
        .clone()
        .unwrap_or_else(|| config.link.connection.clone());
    let connection = ConnectionSpec::parse(&connection)
        .context("link.connection")
        .map_err(StartFailure::Config)?;
    let operator = operator_config(&loaded, &overrides)?;
    let reload = Reload {
        config_path: loaded.config_path.clone(),
        overrides: overrides.clone(),
        vehicle_id: operator.as_ref().map(|o| o.policy.vehicle_id.clone()),
    };
    let scan = scan_spec(&loaded, &overrides)?;
    let mission_client = mission_client_spec(&loaded, &overrides).await?;
    let health_listen = parse_addr(
        "health.listen",
        overrides
            .health_listen
            .as_deref()
            .unwrap_or(&config.health.listen),
    )?;
    let flight_dir = flight_dir(&loaded, &overrides);
    std::fs::create_dir_all(&flight_dir)
        .with_context(|| format!("creating flight_log.dir {}", flight_dir.display()))
        .map_err(StartFailure::Unavailable)?;
    let tlog = config.flight_log.tlog.then(|| tlog_path(&flight_dir));
    let report = ReportSpec {
        mission: loaded.mission.clone(),
        limits: crate::report::safety_limits(&config),
        tlog_flush: link_config(&config, None).tlog_flush_interval,
    };
    let clock = ShellClock::start();
    let operator_link_up = Arc::new(AtomicBool::new(false));
    let services = DaemonServices {
        store_dir: flight_dir.clone(),
        map_objects_source: overrides.map_objects.clone(),
        peers: PeerReadiness {
            operator_link_up: Readiness(Arc::clone(&operator_link_up)),
            // The tree answers for its scan controller when it has one.
            scan_controller_ready: false,
            telemetry_stream_ready: true,
        },
    };
    let executor_config = config.executor.clone();
    let mission = loaded.mission.clone();
    let spec = TreeSpec {
        connection,
        link: link_config(&config, tlog),
        executor: Arc::new(move |now| Executor::new(executor_config.clone(), mission.clone(), now)),
        services: Arc::new(services),
        clock,
        tick: Duration::from_millis(100),
        restart: config.supervisor.clone(),
        health: HealthSpec {
            listen: health_listen,
            poll: config.health.poll,
            deadline: config.health.report_deadline,
        },
        operator,
        overlay_rate_hz: config.telemetry.overlay_rate_hz,
        bindings: mxd_actors::operator::Bindings::new(loaded.mission_sha256.clone()),
        operator_link_up,
        scan,
        mission_client,
        flight_record: Some(flight_dir.join(FLIGHT_RECORD)),
    };
    let tree = Tree::start(spec)
        .await
        .map_err(|e| StartFailure::Unavailable(anyhow::anyhow!("{e}: {}", root_cause(&e))))?;
    let operator_url = match tree.peers.operator() {
        Some(op) => ractor::call_t!(op, mxd_actors::operator::OperatorMsg::Url, 2_000).ok(),
        None => None,
    };
    Ok(Daemon {
        tree,
        flight_dir,
        operator_url,
        report,
        reload,
    })
}

fn root_cause(e: &dyn std::error::Error) -> String {
    let mut cause = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        cause = s.to_string();
        source = s.source();
    }
    cause
}

/// A new tlog per start, so a restart after a crash never overwrites the
/// record of the flight it interrupted.
fn tlog_path(dir: &Path) -> PathBuf {
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis());
    dir.join(format!("flight-{stamp}.tlog"))
}

/// How the daemon ended.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Ended {
    /// SIGTERM or SIGINT: everything stopped in order (exit 0).
    Signal(&'static str),
    /// The tree stopped by itself (exit 70, EX_SOFTWARE).
    TreeStopped,
}

impl Daemon {
    /// Reads the configuration file again and puts its operator list in
    /// force (what SIGHUP does). Anything wrong with the file, or a renamed
    /// vehicle, refuses the reload and the list in force stays.
    pub async fn reload_operators(&self) -> Result<String> {
        let refused = "operator list not reloaded, the old one stays";
        let path = &self.reload.config_path;
        let config = crate::load::load_config(path).with_context(|| refused.to_string())?;
        let fresh = operator_config_of(&config, path, &self.reload.overrides)
            .map_err(|e| anyhow::anyhow!("{refused}: {e}"))?;
        let Some(fresh) = fresh else {
            anyhow::bail!(
                "{refused}: {} has no [operator] section now",
                path.display()
            );
        };
        if self.reload.vehicle_id.as_deref() != Some(fresh.policy.vehicle_id.as_str()) {
            anyhow::bail!(
                "{refused}: operator.vehicle_id changed to {:?}; renaming the vehicle needs a restart",
                fresh.policy.vehicle_id
            );
        }
        let Some(op) = self.tree.peers.operator() else {
            anyhow::bail!("{refused}: the operator bridge is not running");
        };
        let operators = fresh.operators;
        match ractor::call_t!(
            op,
            |reply| mxd_actors::operator::OperatorMsg::ReplaceOperators(operators, reply),
            5_000
        ) {
            Ok(Ok(summary)) => Ok(summary),
            Ok(Err(e)) => Err(anyhow::anyhow!(e)),
            Err(e) => Err(anyhow::anyhow!("{refused}: the bridge did not answer: {e}")),
        }
    }

    /// Logs the executor's notices until SIGTERM/SIGINT, then stops every
    /// child in order. States and alerts also go to the flight folder's
    /// record (`report::events`), and at DONE the flight report is written
    /// there from the tlogs, beside the flight: a failure to write either
    /// is a warning.
    pub async fn run_until_signal(mut self) -> Result<Ended> {
        let mut systemd = crate::notify::Systemd::ready(&self.tree.root, &self.tree.peers);
        let mut events = crate::report::events::EventLog::new(&self.flight_dir);
        let mut events_failed = false;
        let mut report: Option<tokio::task::JoinHandle<()>> = None;
        #[cfg(unix)]
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
            .context("installing the SIGTERM handler")?;
        #[cfg(unix)]
        let mut hup = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::hangup())
            .context("installing the SIGHUP handler")?;
        let ended = loop {
            #[cfg(unix)]
            let sigterm = term.recv();
            #[cfg(not(unix))]
            let sigterm = std::future::pending::<Option<()>>();
            #[cfg(unix)]
            let sighup = hup.recv();
            #[cfg(not(unix))]
            let sighup = std::future::pending::<Option<()>>();
            tokio::select! {
                _ = tokio::signal::ctrl_c() => break Ended::Signal("SIGINT"),
                _ = sigterm => break Ended::Signal("SIGTERM"),
                _ = sighup => match self.reload_operators().await {
                    Ok(summary) => tracing::info!("SIGHUP: operator list reloaded: {summary}"),
                    Err(e) => tracing::error!("SIGHUP: {e:#}"),
                },
                notice = self.tree.notices.recv() => match notice {
                    Some(notice) => {
                        log_notice(&notice);
                        if let Err(e) = events.record(mxd_link::tlog::unix_now_us(), &notice.output)
                            && !std::mem::replace(&mut events_failed, true)
                        {
                            tracing::warn!("the flight's event record: {e}");
                        }
                        if let Output::Notice(Notice::StateChanged { to, .. }) = &notice.output {
                            systemd.status(&format!("flight state {}", to.as_str()));
                        }
                        if matches!(notice.output, Output::Notice(Notice::StateChanged { to: FlightState::Done, .. })) {
                            report = Some(self.spawn_report());
                        }
                    }
                    None => break Ended::TreeStopped,
                },
            }
        };
        tracing::info!(?ended, "stopping");
        systemd.stopping();
        self.tree.stop().await;
        if let Some(task) = report
            && tokio::time::timeout(Duration::from_secs(15), task)
                .await
                .is_err()
        {
            tracing::warn!("the flight report was not written within 15 s of stopping");
        }
        tracing::info!("stopped; tlog, audit log and event queue closed");
        Ok(ended)
    }
}

impl Daemon {
    /// Writes the flight report once the tlog has had time to flush what
    /// the flight's end sent, on a blocking thread.
    fn spawn_report(&self) -> tokio::task::JoinHandle<()> {
        let dir = self.flight_dir.clone();
        let spec = self.report.clone();
        tokio::spawn(async move {
            tokio::time::sleep(spec.tlog_flush + Duration::from_millis(200)).await;
            let written = tokio::task::spawn_blocking(move || {
                crate::report::from_tlog::write_daemon_report(&dir, &spec.mission, spec.limits)
                    .map(|r| (dir, r))
            })
            .await;
            match written {
                Ok(Ok((dir, r))) => {
                    tracing::info!(dir = %dir.display(), "flight report written: {}", r.summary)
                }
                Ok(Err(e)) => tracing::warn!("the flight report was not written: {e:#}"),
                Err(e) => tracing::warn!("the flight report was not written: {e}"),
            }
        })
    }
}

/// One notice as a log line: what an operator reading the journal needs.
pub fn log_notice(notice: &FlightNotice) {
    let at_ms = notice.at.as_ms();
    match &notice.output {
        Output::Notice(Notice::StateChanged { from, to, .. }) => {
            tracing::info!(at_ms, from = from.as_str(), to = to.as_str(), "state")
        }
        Output::Notice(Notice::Alert(a)) => {
            tracing::warn!(at_ms, kind = ?a.kind, severity = ?a.severity, "{}", a.message)
        }
        Output::Notice(Notice::HealthChanged { color, reason }) => {
            tracing::info!(at_ms, %color, "executor health: {reason}")
        }
        Output::Notice(Notice::BitReported(r)) => {
            tracing::info!(at_ms, overall = %r.overall(), "BIT report")
        }
        Output::Notice(Notice::MissionProgress {
            plan_index,
            waypoint_id,
        }) => tracing::info!(at_ms, plan_index, waypoint_id = ?waypoint_id, "mission progress"),
        Output::Notice(Notice::Audit(a)) => tracing::info!(
            at_ms,
            operator = a.operator_id,
            accepted = a.accepted,
            "operator command {:?}: {}",
            a.command,
            a.reason
        ),
        other => tracing::debug!(at_ms, "{other:?}"),
    }
}

#[cfg(test)]
mod section_tests {
    use super::*;

    #[test]
    fn the_drone_configs_scan_and_mission_client_sections_parse() {
        let text = include_str!("../../../config/mxd.toml");
        let config = mxd_core::config::Config::from_toml_str(text).unwrap();
        let scan = config.scan.expect("[scan]");
        assert!(parse_addr("scan.feed", &scan.feed).unwrap().is_some());
        let mc: MissionClientConfig = config
            .mission_client
            .expect("[mission_client]")
            .try_into()
            .expect("[mission_client] is the mission client's");
        assert!(mc.server.is_some());
        let mut bad = toml::Table::new();
        bad.insert("state_dir".into(), "x".into());
        bad.insert("servr".into(), "http://x/".into());
        let err = bad
            .try_into::<MissionClientConfig>()
            .unwrap_err()
            .to_string();
        assert!(err.contains("servr"), "{err}");
    }
}
