//! The daemon process at steady state, and the operator command round trip.
//!
//! Starts the simulated ArduCopter (in this process, real time) and `mxd
//! run --config config/sitl-daemon.toml` as a child process with
//! `link.position_rate_hz` at 50 (a copy of the config), so the autopilot
//! streams GLOBAL_POSITION_INT at 50 Hz besides its other messages; a
//! scripted ground station stays connected (heartbeats, the 5 Hz overlay).
//! The vehicle sits on the ground, BIT passed, waiting for launch: every
//! actor is running and telemetry flows, which is the daemon's steady
//! state between flights and much like its steady state in cruise.
//!
//! 1. RSS and CPU over 60 s: `/proc/PID/status` VmRSS sampled every second
//!    (min/mean/max), CPU as the delta of utime+stime in `/proc/PID/stat`
//!    over the window, in percent of one core; frames in per second from
//!    `/metrics` over the same window.
//! 2. Operator command round trip: 300 signed `override_battery` commands,
//!    one at a time, from the ground station's send of the `command` frame
//!    to its receipt of the `command_result`: parse and size check, ed25519
//!    `verify_strict`, the replay check, the bridge's audit line that is
//!    also the counter's record (fsync), the hop to the executor and its
//!    decision, the executor's audit line and the `command_result` event
//!    (fsync each), and the answer. p50/p90/p99/max. The copy of the config
//!    lifts the per-session message rate, which 300 back-to-back commands
//!    would exceed.
//!
//! Run with `cargo bench -p mxd --bench daemon_steady`.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use mxd_operator::Action;
use mxd_operator::client::{CounterFile, Signer};
use mxd_operator::keys::read_key_file;
use mxd_sitl::{Endpoint, SimConfig, Timing};
use mxd_sitl_runner::station::Station;

const WINDOW: Duration = Duration::from_secs(60);
const COMMANDS: usize = 300;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

fn rss_kib(pid: u32) -> Result<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status"))?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .context("no VmRSS")
}

/// utime + stime in clock ticks.
fn cpu_ticks(pid: u32) -> Result<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat"))?;
    let after = stat.rsplit_once(')').context("stat")?.1;
    let fields: Vec<&str> = after.split_whitespace().collect();
    Ok(fields[11].parse::<u64>()? + fields[12].parse::<u64>()?)
}

async fn metric(addr: &str, name: &str) -> Result<f64> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = tokio::net::TcpStream::connect(addr).await?;
    s.write_all(b"GET /metrics HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        .await?;
    let mut body = String::new();
    s.read_to_string(&mut body).await?;
    body.lines()
        .find_map(|l| l.strip_prefix(&format!("{name} ")))
        .and_then(|v| v.trim().parse().ok())
        .with_context(|| format!("{name} not in /metrics"))
}

/// Kills the daemon if the bench stops early.
struct Guard(std::process::Child);

impl Drop for Guard {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

fn ms(d: Duration) -> String {
    format!("{:.2} ms", d.as_secs_f64() * 1e3)
}

async fn run() -> Result<()> {
    let dir = std::env::temp_dir().join(format!("mxd-bench-steady-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let config_text = std::fs::read_to_string(root().join("config/sitl-daemon.toml"))?
        .replace("[link]\n", "[link]\nposition_rate_hz = 50.0\n")
        // The commands go back to back, faster than an operator's 20/s
        // allowance: the figure is their cost, not the rate limit's.
        .replace(
            "[operator]\n",
            "[operator]\nmessage_rate = 1000000.0\nmessage_burst = 1000000\n",
        )
        .replace(
            "path = \"missions/copter-survey.json\"",
            &format!(
                "path = {:?}",
                root().join("config/missions/copter-survey.json")
            ),
        );
    let config = dir.join("mxd.toml");
    std::fs::write(&config, config_text)?;
    let sim = mxd_sitl::spawn(
        SimConfig {
            profile: mxd_sitl::Profile::ArduCopter,
            timing: Timing::Fast,
            speedup: 1.0,
            seed: 1,
            home: mxd_sitl::GeoPoint::CMAC,
            scenario: Default::default(),
            boot_unix_us: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)?
                .as_micros() as u64,
        },
        Endpoint::UdpIn("127.0.0.1:0".parse()?),
    )
    .await?;
    let operator_port = free_port()?;
    let health_port = free_port()?;
    let health = format!("127.0.0.1:{health_port}");
    let mut daemon = Command::new(env!("CARGO_BIN_EXE_mxd"))
        .args(["run", "--sitl", "--log-format", "json", "--config"])
        .arg(&config)
        .args(["--connect", &format!("udpout:{}", sim.local_addr())])
        .args(["--health-listen", &health])
        .args(["--operator-listen", &format!("127.0.0.1:{operator_port}")])
        .arg("--data-dir")
        .arg(dir.join("data"))
        .arg("--map-objects")
        .arg(root().join("config/map-objects.json"))
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("mxd.log"))?)
        .spawn()
        .map(Guard)?;
    let pid = daemon.0.id();
    let url = format!("ws://127.0.0.1:{operator_port}/");
    let signer = || -> Result<Signer> {
        Ok(Signer::new(
            read_key_file(&mxd_sitl_runner::sitl_daemon::sitl_operator_key(&root())?)?,
            "sitl-operator",
            CounterFile::new(dir.join("counter")),
        ))
    };
    let started = Instant::now();
    let station = loop {
        match Station::connect(&url, signer()?).await {
            Ok(s) => break s,
            Err(_) if started.elapsed() < Duration::from_secs(20) => {
                tokio::time::sleep(Duration::from_millis(100)).await
            }
            Err(e) => return Err(e),
        }
    };
    station
        .wait_state("BIT_OK", Duration::from_secs(120))
        .await
        .context("the daemon never passed BIT")?;
    // Settle, then measure.
    tokio::time::sleep(Duration::from_secs(5)).await;
    let ticks_per_s = 100.0; // USER_HZ on Linux
    let cpu0 = cpu_ticks(pid)?;
    let frames0 = metric(&health, "mxd_link_frames_in_total").await?;
    let overlays0 = station.log.lock().map(|l| l.overlays).unwrap_or(0);
    let t0 = Instant::now();
    let mut rss = Vec::new();
    while t0.elapsed() < WINDOW {
        rss.push(rss_kib(pid)?);
        tokio::time::sleep(Duration::from_secs(1)).await;
    }
    let elapsed = t0.elapsed().as_secs_f64();
    let cpu_pct = (cpu_ticks(pid)? - cpu0) as f64 / ticks_per_s / elapsed * 100.0;
    let frames = (metric(&health, "mxd_link_frames_in_total").await? - frames0) / elapsed;
    let overlays =
        (station.log.lock().map(|l| l.overlays).unwrap_or(0) - overlays0) as f64 / elapsed;
    let mean = rss.iter().sum::<u64>() as f64 / rss.len() as f64;
    println!(
        "daemon steady state ({:.0} s, mxd run process, simulated ArduCopter on the ground after BIT at 1x, \
         GLOBAL_POSITION_INT asked at 50 Hz, {frames:.0} MAVLink frames/s in, one ground station with the \
         overlay at {overlays:.1} Hz): RSS min {} / mean {:.0} / max {} KiB (VmRSS each second); \
         CPU {cpu_pct:.1} % of one core (utime+stime delta)",
        elapsed,
        rss.iter().min().unwrap(),
        mean,
        rss.iter().max().unwrap()
    );

    let mut samples = Vec::with_capacity(COMMANDS);
    let mut accepted = 0;
    for i in 0..COMMANDS {
        let floor = 16.0 + (i % 8) as f64;
        let signed = station
            .signer()
            .sign(Action::OverrideBattery { floor_pct: floor }, "bench")?;
        let t = Instant::now();
        let r = station.send(signed).await?;
        samples.push(t.elapsed());
        if r.status == mxd_operator::events::CommandStatus::Accepted {
            accepted += 1;
        }
        if r.stage != mxd_operator::events::Stage::Executor {
            bail!("command {i} stopped at the bridge: {r:?}");
        }
    }
    samples.sort();
    println!(
        "operator command round trip ({COMMANDS} signed override_battery, one at a time, ground station \
         send → command_result received, through verify_strict, the bridge's audit line (the counter's record), \
         the executor, its audit line and the queued result, each fsync'd; {accepted} accepted): p50 {} p90 {} p99 {} max {}",
        ms(percentile(&samples, 50.0)),
        ms(percentile(&samples, 90.0)),
        ms(percentile(&samples, 99.0)),
        ms(*samples.last().unwrap())
    );
    station.stop().await;
    Command::new("kill")
        .args(["-TERM", &pid.to_string()])
        .status()?;
    let status = daemon.0.wait()?;
    let _ = sim.stop().await;
    if status.code() != Some(0) {
        bail!("mxd run exited with {status}");
    }
    Ok(())
}

fn main() -> Result<()> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?
        .block_on(run())
}
