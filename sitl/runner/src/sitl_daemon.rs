//! `mxd-sitl daemon` (what `just sitl` runs): the daemon as a process
//! against the simulated vehicle, with a scripted ground station.
//!
//! It starts the simulated vehicle, then `mxd run --config
//! config/sitl-daemon.toml` as a child process (the flight binary beside
//! this one, the same code path as on the drone), and plays the operator over the real
//! operator link (`crate::station`): waits for BIT_OK, sends a signed
//! Launch, goes silent for longer than `lost_link.degraded_after` but
//! shorter than `lost_after` in the middle of the mission (events queue,
//! nothing is lost), comes back, and waits for DONE. Then it stops the
//! daemon with SIGTERM, checks its exit code and the audit chain, checks
//! the flight report the daemon wrote at DONE is there, judges the flight
//! at the vehicle's speed-up, and says what happened and where the map is. While it runs, anyone can watch with
//! `mxd-operator watch` and read `/metrics`.
//!
//! The reference ground server runs in-process beside it (the mission
//! client's pull and post-flight push go there; the diff must arrive once).
//! With `--scenario` the operator plays a target scenario instead of the
//! outage (`crate::sitl_scenario`, `crate::sitl_targets`), on free ports
//! and in the scenario's own folder. A DEGRADED BIT is acknowledged by the
//! scripted operator. With `--console ADDR` the browser console
//! (`mxd-operator console`) is served there and the scripted operator
//! does nothing: the BIT acknowledgement, the launch, the target decisions
//! and RTL are whoever clicks; the station only waits for DONE (the
//! detector still plays the scenario's targets).

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use mxd_operator::OutboundEvent;
use mxd_operator::client::{CounterFile, Signer};
use mxd_operator::keys::read_key_file;
use mxd_sitl::{Endpoint, SimConfig, Timing};

use crate::station::{Station, accepted};

/// How to run it.
#[derive(Clone, Debug)]
pub struct SitlDaemonOptions {
    pub root: PathBuf,
    pub speedup: f64,
    /// The scripted operator-link outage, wall time (the plain run only).
    pub outage: Duration,
    pub timeout: Duration,
    /// A target scenario, `NAME` (`sitl/targets/NAME.toml`) or a path.
    pub scenario: Option<String>,
    /// The run's folder; default `flights/daemon`, or `flights/<scenario>`.
    pub data_dir: Option<PathBuf>,
    /// Serve the browser console (`mxd-operator console`) here, and leave
    /// every operator decision to whoever clicks in it.
    pub console: Option<String>,
    /// The operator link's and the health endpoint's addresses instead of
    /// the configuration's (`just attack` takes free ones).
    pub operator_listen: Option<String>,
    pub health_listen: Option<String>,
    /// Merged over `config/sitl-daemon.toml` (`merge_overlay`).
    pub config_overlay: Option<PathBuf>,
    /// MAVLink 2 signing on the autopilot link: a fresh key in the run's
    /// folder (`link.signing_key_file`), set on the simulated vehicle as a
    /// ground station would over its USB port before the daemon starts.
    pub signing: bool,
    /// The daemon listens (`udpin:`) and the vehicle sends to it, as a
    /// companion wired to a telemetry radio's UDP bridge; default the
    /// daemon connects out to the vehicle (`udpout:`).
    pub link_udpin: bool,
}

/// The operator id and key checked in for SITL only.
const OPERATOR: &str = "sitl-operator";

/// The flight binary this tool runs: `$MXD_BIN`, or `mxd` beside this
/// executable (cargo builds both into the same `target/` folder).
fn daemon_binary() -> Result<PathBuf> {
    let exe = match std::env::var_os("MXD_BIN") {
        Some(path) => PathBuf::from(path),
        None => std::env::current_exe()
            .context("finding the mxd binary")?
            .with_file_name("mxd"),
    };
    if !exe.is_file() {
        bail!(
            "{} is missing: build the flight binary first (`cargo build -p mxd`) or set MXD_BIN",
            exe.display()
        );
    }
    Ok(exe)
}

/// A file that marks a folder as a run's, so that a fresh run may empty it.
const RUN_MARKER: &str = ".mxd-sitl-run";

pub async fn run(opts: SitlDaemonOptions) -> Result<()> {
    let run = Prepared::new(&opts)?;
    let ground = mxd_ground::GroundServer::start(mxd_ground::GroundConfig::loopback(
        run.data.join("ground.sqlite"),
    ))
    .await
    .context("starting the ground server")?;
    println!(
        "mxd sitl: ground server at {} ({})",
        ground.base_url(),
        run.data.join("ground.sqlite").display()
    );
    let home = mxd_sitl::GeoPoint::CMAC;
    let (sim, connect) = start_vehicle(&opts, home, run.signing_key.as_ref()).await?;
    let feed = run.scenario.as_ref().map(|_| crate::ports::addr());
    let (mut daemon, log_path) = start_daemon(&opts, &run, &ground, &connect, feed)?;

    let mut console = match &opts.console {
        Some(listen) => Some(start_console(&opts.root, &run.data, &run.url, listen).await?),
        None => None,
    };
    let result = match (&run.scenario, feed) {
        (Some((path, s)), Some(feed)) => {
            println!("mxd sitl: scenario {}: {}", path.display(), s.description);
            let play = Targets {
                opts: &opts,
                scenario: s,
                mission: &run.loaded.mission,
                home,
                sim: &sim,
                feed,
                ground: &ground,
            };
            script_targets(play, &run.url, &run.data).await
        }
        _ if console.is_some() => script_console(&opts, &run.url, &run.data).await,
        _ => script(&opts, &run.url, &run.data, &ground).await,
    };
    if console.is_some() {
        // Long enough for the person at the console to see DONE arrive.
        tokio::time::sleep(Duration::from_secs(3)).await;
    }
    // SIGTERM, as systemd would.
    if let Some(pid) = daemon.id() {
        let _ = std::process::Command::new("kill")
            .args(["-TERM", &pid.to_string()])
            .status();
    }
    let status = tokio::time::timeout(Duration::from_secs(20), daemon.wait())
        .await
        .context("the daemon did not stop within 20 s of SIGTERM")??;
    let _ = sim.stop().await;
    ground.stop().await;
    let summary = match result {
        Ok(summary) => summary,
        Err(e) => bail!("{e:#} (the daemon's log: {})", log_path.display()),
    };
    println!("mxd sitl: daemon exited with {status} after SIGTERM");
    verify_audit(&run.data)?;
    println!("mxd sitl: {summary}");
    if let Some(c) = console.as_mut() {
        let _ = c.kill().await;
    }
    judge_safety(&run.data, &run.loaded, opts.speedup)?;
    if status.code() != Some(0) {
        bail!("mxd run exited with {status}");
    }
    Ok(())
}

/// A run's folder, configuration and addresses, before anything starts.
struct Prepared {
    /// The target scenario's file and contents, for a scenario run.
    scenario: Option<(PathBuf, crate::sitl_scenario::TargetScenario)>,
    data: PathBuf,
    /// The scenario's mission, instead of the configuration's.
    mission: Option<PathBuf>,
    config: PathBuf,
    signing_key: Option<mxd_link::signing::SigningKey>,
    loaded: mxd::load::Loaded,
    operator_listen: String,
    health: String,
    /// The operator link's URL.
    url: String,
}

impl Prepared {
    fn new(opts: &SitlDaemonOptions) -> Result<Prepared> {
        let scenario = match &opts.scenario {
            Some(name) => {
                let path = crate::sitl_scenario::resolve(&opts.root, name)?;
                let scenario = crate::sitl_scenario::load(&path)?;
                Some((path, scenario))
            }
            None => None,
        };
        let data = match (&opts.data_dir, &scenario) {
            (Some(dir), _) => dir.clone(),
            (None, Some((path, _))) => opts.root.join("flights").join(
                path.file_stem()
                    .map_or("scenario".into(), |s| s.to_string_lossy().into_owned()),
            ),
            (None, None) => opts.root.join("flights/daemon"),
        };
        fresh_run_dir(&data)?;
        let mission = scenario
            .as_ref()
            .and_then(|(_, s)| s.mission.as_ref())
            .map(|m| opts.root.join(m));
        let config = write_config(
            &opts.root,
            &data,
            scenario.as_ref().map(|(_, s)| s),
            opts.config_overlay.as_deref(),
        )?;
        let signing_key = if opts.signing {
            Some(with_signing_key(&config, &data)?)
        } else {
            None
        };
        let loaded = mxd::load::load(&config, mission.as_deref())?;
        // The plain run keeps the configuration's well-known ports (the
        // README watches them); a scenario takes free ones so runs can
        // share a machine.
        let (operator_listen, health) =
            if let (Some(op), Some(health)) = (&opts.operator_listen, &opts.health_listen) {
                (op.clone(), health.clone())
            } else if scenario.is_some() {
                (crate::ports::addr().to_string(), "127.0.0.1:0".to_string())
            } else {
                let operator = loaded
                    .config
                    .operator
                    .as_ref()
                    .and_then(|t| t.get("listen"))
                    .and_then(|v| v.as_str())
                    .unwrap_or("127.0.0.1:7700")
                    .to_string();
                (operator, loaded.config.health.listen.clone())
            };
        let url = format!("ws://{operator_listen}/");
        Ok(Prepared {
            scenario,
            data,
            mission,
            config,
            signing_key,
            loaded,
            operator_listen,
            health,
            url,
        })
    }
}

/// The simulated ArduCopter (signing set on it first when asked); returns
/// it and the connection string the daemon uses.
async fn start_vehicle(
    opts: &SitlDaemonOptions,
    home: mxd_sitl::GeoPoint,
    signing_key: Option<&mxd_link::signing::SigningKey>,
) -> Result<(mxd_sitl::SimHandle, String)> {
    let mxd_udp = crate::ports::addr();
    let endpoint = if opts.link_udpin {
        Endpoint::UdpOut(mxd_udp)
    } else {
        Endpoint::UdpIn("127.0.0.1:0".parse()?)
    };
    let sim = mxd_sitl::spawn(
        SimConfig {
            profile: mxd_sitl::Profile::ArduCopter,
            timing: Timing::ArduPilot,
            speedup: opts.speedup,
            seed: 1,
            home,
            scenario: Default::default(),
            boot_unix_us: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_micros() as u64),
        },
        endpoint,
    )
    .await?;
    if let Some(key) = signing_key {
        sim.setup_signing(*key.bytes(), mxd_link::signing::timestamp_now())
            .await;
        println!("mxd sitl: MAVLink 2 signing on (key set on the vehicle)");
    }
    let connect = if opts.link_udpin {
        println!("mxd sitl: autopilot link udpin:{mxd_udp} (the daemon listens)");
        format!("udpin:{mxd_udp}")
    } else {
        format!("udpout:{}", sim.local_addr())
    };
    println!(
        "mxd sitl: simulated ArduCopter at {} ({}x)",
        sim.local_addr(),
        opts.speedup
    );
    Ok((sim, connect))
}

/// `mxd run` as a child process, its log in the run's folder; says how to
/// watch it. Returns the process and its log's path.
fn start_daemon(
    opts: &SitlDaemonOptions,
    run: &Prepared,
    ground: &mxd_ground::GroundHandle,
    connect: &str,
    feed: Option<std::net::SocketAddr>,
) -> Result<(tokio::process::Child, PathBuf)> {
    let exe = daemon_binary()?;
    let log_path = run.data.join("mxd.log");
    let log = std::fs::File::create(&log_path)?;
    let mut command = tokio::process::Command::new(exe);
    command
        .args(["run", "--sitl", "--log-format", "json", "--config"])
        .arg(&run.config)
        .args(["--connect", connect, "--data-dir"])
        .arg(&run.data)
        .arg("--map-objects")
        .arg(opts.root.join("config/map-objects.json"))
        .args(["--ground-server", &ground.base_url()])
        .args(["--operator-listen", &run.operator_listen])
        .args(["--health-listen", &run.health]);
    if let Some(mission) = &run.mission {
        command.arg("--mission").arg(mission);
    }
    if let Some(feed) = feed {
        command.args(["--scan-feed", &feed.to_string()]);
    }
    let daemon = command
        .stdout(Stdio::null())
        .stderr(log)
        .kill_on_drop(true)
        .spawn()
        .context("starting mxd run")?;
    println!(
        "mxd sitl: daemon pid {} (log {})",
        daemon.id().unwrap_or(0),
        log_path.display()
    );
    println!(
        "mxd sitl: watch live:  cargo run -p mxd-operator -- watch {} --operator {OPERATOR} --key config/sitl-operator.key",
        run.url
    );
    if run.scenario.is_none() {
        println!(
            "mxd sitl: health:      curl http://{health}/health   metrics: curl http://{health}/metrics",
            health = run.health
        );
    }
    Ok((daemon, log_path))
}

/// The daemon's audit chain verifies; says how many lines it holds.
fn verify_audit(data: &Path) -> Result<()> {
    let audit = data.join("operator/audit.jsonl");
    let verified = mxd_operator::verify_audit(&audit)
        .with_context(|| format!("verifying {}", audit.display()))?;
    println!(
        "mxd sitl: audit log {} verifies: {} lines, {} accepted, {} rejected",
        audit.display(),
        verified.lines,
        verified.accepted,
        verified.rejected
    );
    Ok(())
}

/// The flight report the daemon wrote at DONE, written again with the
/// safety judge at the simulated vehicle's speed-up (the daemon judges on
/// wall time): its path printed, each verdict printed, and the run fails
/// on a broken rule or a report the daemon did not write. The daemon's own
/// command stream is not at hand here, so the arm-after-BIT_OK ordering
/// reads "not exercised"; every wire rule is judged.
fn judge_safety(data: &Path, loaded: &mxd::load::Loaded, speedup: f64) -> Result<()> {
    let missing: Vec<&str> = ["flight.geojson", "map.svg", "summary.json"]
        .into_iter()
        .filter(|f| !data.join(f).is_file())
        .collect();
    if !missing.is_empty() {
        bail!(
            "the daemon wrote no flight report at DONE ({} missing in {}; its log says why)",
            missing.join(", "),
            data.display()
        );
    }
    let report = mxd::report::from_tlog::write_daemon_report(
        data,
        &loaded.mission,
        mxd_core::safety::SafetyLimits {
            vehicle_time_scale: speedup,
            ..mxd::report::safety_limits(&loaded.config)
        },
    )?;
    for verdict in &report.verdicts {
        println!("mxd sitl: safety {verdict}");
    }
    println!(
        "mxd sitl: flight report {} (flight.geojson, summary.json, timeline.jsonl beside it): {}",
        data.join("map.svg").display(),
        report.summary
    );
    let broken = mxd_core::safety::broken(&report.verdicts, &[]);
    if !broken.is_empty() {
        bail!("the flight broke safety rules: {}", broken.join("; "));
    }
    Ok(())
}

/// Empties the run's folder for a fresh run (last run's queue and audit log
/// would be replayed to us), but only a folder an earlier run made.
fn fresh_run_dir(data: &Path) -> Result<()> {
    let ours = data.join(RUN_MARKER).is_file();
    let empty = std::fs::read_dir(data).map_or(true, |mut d| d.next().is_none());
    // `flights/daemon` predates the marker: a run made it.
    let legacy = data.ends_with("flights/daemon") && data.join("mxd.log").is_file();
    if !(ours || empty || legacy) {
        bail!(
            "{} is not empty and was not made by `mxd-sitl daemon` (no {RUN_MARKER}): refusing to empty it",
            data.display()
        );
    }
    let _ = std::fs::remove_dir_all(data);
    std::fs::create_dir_all(data).with_context(|| format!("creating {}", data.display()))?;
    std::fs::write(data.join(RUN_MARKER), b"")?;
    Ok(())
}

/// The run's configuration: `config/sitl-daemon.toml` with its mission
/// path made absolute, a mission client for the ground server, and for a
/// scenario the scan controller with the scenario's rules (its feed port
/// comes on the command line). Written into the run's folder.
fn write_config(
    root: &Path,
    data: &Path,
    scenario: Option<&crate::sitl_scenario::TargetScenario>,
    overlay: Option<&Path>,
) -> Result<PathBuf> {
    let base = root.join("config/sitl-daemon.toml");
    let text =
        std::fs::read_to_string(&base).with_context(|| format!("reading {}", base.display()))?;
    let mut table: toml::Table =
        toml::from_str(&text).with_context(|| format!("in {}", base.display()))?;
    if let Some(toml::Value::Table(mission)) = table.get_mut("mission")
        && let Some(toml::Value::String(path)) = mission.get_mut("path")
    {
        *path = root.join("config").join(&*path).display().to_string();
    }
    let mut client = toml::Table::new();
    // Replaced by --ground-server.
    client.insert("server".into(), "http://127.0.0.1:1/".into());
    client.insert("connect_timeout".into(), "1s".into());
    client.insert("request_timeout".into(), "5s".into());
    table.insert("mission_client".into(), toml::Value::Table(client));
    if let Some(s) = scenario {
        let mut scan = toml::Table::new();
        scan.insert("feed".into(), "127.0.0.1:0".into());
        scan.insert(
            "rules".into(),
            toml::Value::try_from(&s.scan).context("the scenario's [scan] rules")?,
        );
        table.insert("scan".into(), toml::Value::Table(scan));
        if let Some(toml::Value::Table(executor)) = table.get_mut("executor")
            && let Some(toml::Value::Table(bit)) = executor.get_mut("bit")
        {
            bit.insert("require_scan_controller".into(), true.into());
        }
    }
    if let Some(overlay) = overlay {
        let text = std::fs::read_to_string(overlay)
            .with_context(|| format!("reading {}", overlay.display()))?;
        let over: toml::Table =
            toml::from_str(&text).with_context(|| format!("in {}", overlay.display()))?;
        merge_overlay(&mut table, over);
    }
    let path = data.join("mxd.toml");
    let header = format!(
        "# Written by `mxd-sitl daemon` from {} for this run.\n",
        base.display()
    );
    std::fs::write(&path, header + &toml::to_string(&table)?)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

/// Tables merge key by key, arrays append, anything else replaces.
fn merge_overlay(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge_overlay(b, o),
            (Some(toml::Value::Array(b)), toml::Value::Array(o)) => b.extend(o),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

/// Writes a fresh signing key (mode 0600) into the run's folder and names it
/// in the run's configuration's `[link]`.
fn with_signing_key(config: &Path, data: &Path) -> Result<mxd_link::signing::SigningKey> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let secret = mxd_operator::keys::generate_key()
        .map_err(|e| anyhow::anyhow!("a random signing key: {e}"))?
        .to_bytes();
    let key_file = data.join("signing.key");
    let hex: String = secret.iter().map(|b| format!("{b:02x}")).collect();
    std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .open(&key_file)
        .and_then(|mut f| writeln!(f, "{hex}"))
        .with_context(|| format!("writing {}", key_file.display()))?;
    let text = std::fs::read_to_string(config)?;
    let mut table: toml::Table = toml::from_str(&text)?;
    let link = table
        .entry("link")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    if let toml::Value::Table(link) = link {
        link.insert(
            "signing_key_file".into(),
            key_file.display().to_string().into(),
        );
    }
    std::fs::write(config, toml::to_string(&table)?)?;
    Ok(mxd_link::signing::SigningKey::from_bytes(secret))
}

/// What the target scenario's operator needs.
struct Targets<'a> {
    opts: &'a SitlDaemonOptions,
    scenario: &'a crate::sitl_scenario::TargetScenario,
    mission: &'a mxd_core::mission::Mission,
    home: mxd_sitl::GeoPoint,
    sim: &'a mxd_sitl::SimHandle,
    feed: std::net::SocketAddr,
    ground: &'a mxd_ground::GroundHandle,
}

/// The station's connection, retried while the daemon starts.
async fn connect_station(opts: &SitlDaemonOptions, url: &str, data: &Path) -> Result<Station> {
    let started = Instant::now();
    let signer = || -> Result<Signer> {
        let key = read_key_file(&sitl_operator_key(&opts.root)?)?;
        Ok(Signer::new(
            key,
            OPERATOR,
            CounterFile::new(data.join("operator.counter")),
        ))
    };
    loop {
        match Station::connect(url, signer()?).await {
            Ok(s) => return Ok(s),
            Err(_) if started.elapsed() < Duration::from_secs(20) => {
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
            Err(e) => return Err(e),
        }
    }
}

/// The scenario's operator: launch, then the scenario's decisions on the
/// candidates until DONE, then the judgement.
async fn script_targets(t: Targets<'_>, url: &str, data: &Path) -> Result<String> {
    let started = Instant::now();
    let deadline = started + t.opts.timeout;
    let station = connect_station(t.opts, url, data).await?;
    let left = || deadline.saturating_duration_since(Instant::now());
    let decide = t.opts.console.is_none();
    if decide {
        println!("mxd sitl: operator connected, waiting for BIT_OK");
        wait_bit_ok(&station, left()).await?;
        let r = station.launch("just sitl --scenario").await?;
        if !accepted(&r) {
            bail!("launch refused: {}", r.reason);
        }
    } else {
        println!(
            "mxd sitl: waiting for the console's operator (BIT acknowledgement, launch, targets, RTL)"
        );
    }
    station.wait_state("FLY_MISSION", left()).await?;
    println!("mxd sitl: FLY_MISSION: the detector starts (t+0 s, vehicle time)");
    let verdict = crate::sitl_targets::play(crate::sitl_targets::Play {
        scenario: t.scenario,
        mission: t.mission,
        home: t.home,
        vehicle: t.sim.state(),
        feed: t.feed,
        station: &station,
        ground: t.ground,
        speedup: t.opts.speedup,
        deadline,
        decide,
    })
    .await;
    let (states, alerts) = station
        .log
        .lock()
        .map(|l| {
            let alerts: Vec<String> = l
                .events
                .iter()
                .filter_map(|r| match &r.event {
                    OutboundEvent::Alert { alert, message, .. } => {
                        Some(format!("{alert}: {message}"))
                    }
                    _ => None,
                })
                .collect();
            (l.states().join(" → "), alerts)
        })
        .unwrap_or_default();
    station.stop().await;
    for alert in &alerts {
        println!("mxd sitl: daemon alert: {alert}");
    }
    let verdict = verdict?;
    for line in &verdict.lines {
        println!("mxd sitl: {line}");
    }
    if !verdict.failures.is_empty() {
        for line in &verdict.failures {
            eprintln!("mxd sitl: FAILED: {line}");
        }
        bail!(
            "scenario failed: {}; states {states}",
            verdict.failures.join("; ")
        );
    }
    Ok(format!(
        "scenario passed: DONE in {:.0} s; states {states}",
        started.elapsed().as_secs_f64()
    ))
}

/// The operator's part; returns a one-line summary.
async fn script(
    opts: &SitlDaemonOptions,
    url: &str,
    data: &Path,
    ground: &mxd_ground::GroundHandle,
) -> Result<String> {
    let started = Instant::now();
    let station = connect_station(opts, url, data).await?;
    let left = |o: &SitlDaemonOptions| o.timeout.saturating_sub(started.elapsed());
    println!("mxd sitl: operator connected, waiting for BIT_OK");
    wait_bit_ok(&station, left(opts)).await?;
    let r = station.launch("just sitl").await?;
    if !accepted(&r) {
        bail!("launch refused: {}", r.reason);
    }
    println!(
        "mxd sitl: signed launch accepted (audit {})",
        r.audit_hash.as_deref().unwrap_or("-")
    );
    station.wait_state("FLY_MISSION", left(opts)).await?;
    tokio::time::sleep(Duration::from_secs(2)).await;
    let queued_from = station.log.lock().map(|l| l.events.len()).unwrap_or(0);
    println!("mxd sitl: operator link outage for {:?}", opts.outage);
    let outage_from = mxd_operator::server::unix_ms();
    station.outage(opts.outage).await?;
    println!("mxd sitl: operator link back");
    // F10 must have noticed the silence, whoever else is connected.
    let waited = Instant::now();
    let degraded_at = loop {
        let found = station.log.lock().ok().and_then(|l| {
            l.events.iter().find_map(|r| match &r.event {
                OutboundEvent::Alert { message, .. }
                    if message.contains("degraded") && r.time_ms >= outage_from =>
                {
                    Some(r.time_ms)
                }
                _ => None,
            })
        });
        if found.is_some() || waited.elapsed() > Duration::from_secs(5) {
            break found;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    match degraded_at {
        Some(t) => println!(
            "mxd sitl: LinkDegraded {:.1} s into the outage",
            (t - outage_from) as f64 / 1000.0
        ),
        None => {
            println!("mxd sitl: LinkDegraded missing during the outage");
            bail!(
                "the operator-link outage of {:?} raised no LinkDegraded alert",
                opts.outage
            );
        }
    }
    station.wait_state("DONE", left(opts)).await?;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let summary = {
        let log = station
            .log
            .lock()
            .map_err(|_| anyhow::anyhow!("station log"))?;
        let degraded = log.events.iter().any(|r| {
            matches!(&r.event, OutboundEvent::Alert { message, .. } if message.contains("degraded"))
        });
        if !log.gapless() || log.duplicates > 0 {
            bail!(
                "events lost or repeated: {:?}",
                log.events.iter().map(|r| r.seq).collect::<Vec<_>>()
            );
        }
        format!(
            "DONE in {:.0} s; states {}; {} events in order, none lost or repeated ({} after the outage began, degraded alert {}), {} overlays, {} connections",
            started.elapsed().as_secs_f64(),
            log.states().join(" → "),
            log.events.len(),
            log.events.len() - queued_from,
            if degraded { "seen" } else { "missing" },
            log.overlays,
            log.connections
        )
    };
    station.stop().await;
    Ok(format!("{summary}; {}", diff_delivered(ground).await?))
}

/// Waits for BIT_OK; a DEGRADED report on the way is acknowledged, signed,
/// as the operator running `just sitl` would (and said so).
async fn wait_bit_ok(station: &Station, timeout: Duration) -> Result<()> {
    let deadline = Instant::now() + timeout;
    let mut acked = 0;
    loop {
        let (bit_ok, degraded) = {
            let log = station
                .log
                .lock()
                .map_err(|_| anyhow::anyhow!("station log"))?;
            let degraded: Vec<String> = log
                .events
                .iter()
                .filter_map(|r| match &r.event {
                    OutboundEvent::BitReport { overall, lines, .. } if overall == "DEGRADED" => {
                        Some(
                            lines
                                .iter()
                                .filter(|l| l.verdict == "DEGRADED")
                                .map(|l| format!("{}: {}", l.item, l.reason))
                                .collect::<Vec<_>>()
                                .join("; "),
                        )
                    }
                    _ => None,
                })
                .collect();
            (log.states().iter().any(|s| s == "BIT_OK"), degraded)
        };
        if bit_ok {
            return Ok(());
        }
        if degraded.len() > acked {
            acked = degraded.len();
            let r = station
                .acknowledge_bit("just sitl: scripted operator")
                .await?;
            println!(
                "mxd sitl: BIT DEGRADED ({}); the scripted operator acknowledged it: {}",
                degraded[acked - 1],
                if accepted(&r) { "accepted" } else { &r.reason }
            );
        }
        if Instant::now() >= deadline {
            bail!("no BIT_OK within {timeout:?}");
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// The console's run without a scenario: the person at the console flies
/// it; the station only waits for DONE.
async fn script_console(opts: &SitlDaemonOptions, url: &str, data: &Path) -> Result<String> {
    let started = Instant::now();
    let station = connect_station(opts, url, data).await?;
    println!(
        "mxd sitl: waiting for the console's operator (BIT acknowledgement, launch, RTL, …) and DONE"
    );
    station.wait_state("DONE", opts.timeout).await?;
    let states = station
        .log
        .lock()
        .map(|l| l.states().join(" → "))
        .unwrap_or_default();
    station.stop().await;
    Ok(format!(
        "DONE in {:.0} s; states the station saw {states}",
        started.elapsed().as_secs_f64()
    ))
}

/// Starts `mxd-operator console` (beside this binary) with a private copy
/// of the SITL operator's key in the run's folder, and waits until its
/// link to the daemon is up, so it, not the station, gets every event
/// from the first.
async fn start_console(
    root: &Path,
    data: &Path,
    url: &str,
    listen: &str,
) -> Result<tokio::process::Child> {
    let exe = std::env::current_exe()
        .context("finding the mxd binary")?
        .with_file_name("mxd-operator");
    if !exe.is_file() {
        bail!(
            "{} is missing: build it (cargo build -p mxd-operator)",
            exe.display()
        );
    }
    let key = data.join("console-operator.key");
    std::fs::copy(sitl_operator_key(root)?, &key)
        .with_context(|| format!("copying the SITL key to {}", key.display()))?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600))?;
    }
    let log = std::fs::File::create(data.join("console.log"))?;
    let child = tokio::process::Command::new(&exe)
        .args([
            "console",
            url,
            "--operator",
            OPERATOR,
            "--listen",
            listen,
            "--key",
        ])
        .arg(&key)
        .stdout(log.try_clone()?)
        .stderr(log)
        .kill_on_drop(true)
        .spawn()
        .with_context(|| format!("starting {}", exe.display()))?;
    let link = format!("http://{listen}/api/link");
    let started = Instant::now();
    loop {
        if let Ok(r) = reqwest::get(&link).await
            && let Ok(text) = r.text().await
            && let Ok(v) = serde_json::from_str::<serde_json::Value>(&text)
            && v["connected"] == true
        {
            break;
        }
        if started.elapsed() > Duration::from_secs(20) {
            bail!(
                "the console at {listen} did not reach the daemon within 20 s (its log: {})",
                data.join("console.log").display()
            );
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    println!("mxd sitl: console: open http://{listen}/ (the operator's decisions are yours)");
    Ok(child)
}

/// The post-flight diff as the ground server has it: exactly once, or an error.
async fn diff_delivered(ground: &mxd_ground::GroundHandle) -> Result<String> {
    let waited = Instant::now();
    loop {
        let records = ground.key_records()?;
        match records.as_slice() {
            [r] if r.applications == 1 => {
                return Ok(format!(
                    "post-flight diff applied once by the ground server ({} object(s))",
                    r.receipt.as_ref().map_or(0, |x| x.created + x.updated)
                ));
            }
            [] if waited.elapsed() < Duration::from_secs(10) => {
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            other => bail!("the ground server's diffs after the flight: {other:?}"),
        }
    }
}

/// The SITL-only operator key, private to this user as the key reader
/// demands: git keeps no mode but the executable bit, so a fresh clone has
/// it world-readable. It signs nothing but simulated flights.
pub fn sitl_operator_key(root: &Path) -> Result<PathBuf> {
    let path = root.join("config/sitl-operator.key");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600))
            .with_context(|| format!("making {} private", path.display()))?;
    }
    Ok(path)
}
