//! `mxd sitl-daemon` (what `just sitl` runs): the daemon as a process
//! against the simulated vehicle, with a scripted ground station.
//!
//! It starts the simulated vehicle, then `mxd run --config
//! config/sitl-daemon.toml` as a child process (the same binary, the same
//! code path as on the drone), and plays the operator over the real
//! operator link (`crate::station`): waits for BIT_OK, sends a signed
//! Launch, goes silent for longer than `lost_link.degraded_after` but
//! shorter than `lost_after` in the middle of the mission (events queue,
//! nothing is lost), comes back, and waits for DONE. Then it stops the
//! daemon with SIGTERM, checks its exit code and the audit chain, and
//! says what happened. While it runs, anyone can watch with
//! `mxd-operator watch` and read `/metrics`.

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use mxd_operator::client::{CounterFile, Signer};
use mxd_operator::keys::read_key_file;
use mxd_operator::{Action, OutboundEvent};
use mxd_sitl::{Endpoint, SimConfig, Timing};

use crate::station::{Station, accepted};

/// How to run it.
#[derive(Clone, Debug)]
pub struct SitlDaemonOptions {
    pub root: PathBuf,
    pub speedup: f64,
    /// The scripted operator-link outage, wall time.
    pub outage: Duration,
    pub timeout: Duration,
}

/// The operator id and key checked in for SITL only.
const OPERATOR: &str = "sitl-operator";

pub async fn run(opts: SitlDaemonOptions) -> Result<()> {
    let config = opts.root.join("config/sitl-daemon.toml");
    let loaded = crate::load::load(&config, None)?;
    let health = loaded.config.health.listen.clone();
    let operator_listen = loaded
        .config
        .operator
        .as_ref()
        .and_then(|t| t.get("listen"))
        .and_then(|v| v.as_str())
        .unwrap_or("127.0.0.1:7700")
        .to_string();
    let url = format!("ws://{operator_listen}/");
    let data = opts.root.join("flights/daemon");
    // A fresh run: last run's queue and audit log would be replayed to us.
    let _ = std::fs::remove_dir_all(&data);
    std::fs::create_dir_all(&data)?;

    let sim = mxd_sitl::spawn(
        SimConfig {
            profile: mxd_sitl::Profile::ArduCopter,
            timing: Timing::ArduPilot,
            speedup: opts.speedup,
            seed: 1,
            home: mxd_sitl::GeoPoint::CMAC,
            scenario: Default::default(),
            boot_unix_us: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_micros() as u64),
        },
        Endpoint::UdpIn("127.0.0.1:0".parse()?),
    )
    .await?;
    let connect = format!("udpout:{}", sim.local_addr());
    println!(
        "mxd sitl: simulated ArduCopter at {} ({}x)",
        sim.local_addr(),
        opts.speedup
    );
    let exe = std::env::current_exe().context("finding the mxd binary")?;
    let log_path = data.join("mxd.log");
    let log = std::fs::File::create(&log_path)?;
    let mut daemon = tokio::process::Command::new(exe)
        .args(["run", "--log-format", "json", "--config"])
        .arg(&config)
        .args(["--connect", &connect, "--data-dir"])
        .arg(&data)
        .arg("--map-objects")
        .arg(opts.root.join("config/map-objects.json"))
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
        "mxd sitl: watch live:  cargo run -p mxd-operator -- watch {url} --operator {OPERATOR}"
    );
    println!(
        "mxd sitl: health:      curl http://{health}/health   metrics: curl http://{health}/metrics"
    );

    let result = script(&opts, &url, &data).await;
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
    let summary = result?;
    println!("mxd sitl: daemon exited with {status} after SIGTERM");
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
    println!("mxd sitl: {summary}");
    if status.code() != Some(0) {
        bail!("mxd run exited with {status}");
    }
    Ok(())
}

/// The operator's part; returns a one-line summary.
async fn script(opts: &SitlDaemonOptions, url: &str, data: &Path) -> Result<String> {
    let started = Instant::now();
    let signer = || -> Result<Signer> {
        let key = read_key_file(&sitl_operator_key(&opts.root)?)?;
        Ok(Signer::new(
            key,
            OPERATOR,
            CounterFile::new(data.join("operator.counter")),
        ))
    };
    let station = loop {
        match Station::connect(url, signer()?).await {
            Ok(s) => break s,
            Err(_) if started.elapsed() < Duration::from_secs(20) => {
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
            Err(e) => return Err(e),
        }
    };
    let left = |o: &SitlDaemonOptions| o.timeout.saturating_sub(started.elapsed());
    println!("mxd sitl: operator connected, waiting for BIT_OK");
    station.wait_state("BIT_OK", left(opts)).await?;
    let r = station.command(Action::Launch, "just sitl").await?;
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
    station.outage(opts.outage).await?;
    println!("mxd sitl: operator link back");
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
    Ok(summary)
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
