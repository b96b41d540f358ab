//! What the process-level tests share: the checkout, free ports, `mxd run`
//! as a child process, the scripted operator's signer.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use mxd_operator::client::{CounterFile, Signer};
use mxd_operator::keys::read_key_file;

pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .nth(2)
        .unwrap()
        .to_path_buf()
}

pub fn free_port() -> u16 {
    mxd_sitl_runner::ports::port()
}

/// Starts `mxd run` as a child process; its log goes to `dir/mxd-N.log`.
/// `mxd run` as a child process, killed (SIGKILL) on drop if still
/// running: a test that fails must not leave a daemon behind that would
/// reconnect to the next test's vehicle on the same port.
#[derive(Debug)]
pub struct DaemonProcess(pub Child);

impl std::ops::Deref for DaemonProcess {
    type Target = Child;
    fn deref(&self) -> &Child {
        &self.0
    }
}

impl std::ops::DerefMut for DaemonProcess {
    fn deref_mut(&mut self) -> &mut Child {
        &mut self.0
    }
}

impl Drop for DaemonProcess {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

pub fn spawn_daemon(dir: &Path, connect: &str, operator_port: u16, n: u32) -> DaemonProcess {
    spawn_daemon_with_health(dir, connect, operator_port, 0, n)
}

/// As [`spawn_daemon`], with `/health` on `health_port` (0: any).
pub fn spawn_daemon_with_health(
    dir: &Path,
    connect: &str,
    operator_port: u16,
    health_port: u16,
    n: u32,
) -> DaemonProcess {
    spawn_daemon_with_config(
        dir,
        &root().join("config/sitl-daemon.toml"),
        connect,
        operator_port,
        health_port,
        n,
    )
}

/// As [`spawn_daemon_with_health`], with another configuration file.
pub fn spawn_daemon_with_config(
    dir: &Path,
    config: &Path,
    connect: &str,
    operator_port: u16,
    health_port: u16,
    n: u32,
) -> DaemonProcess {
    let log = std::fs::File::create(dir.join(format!("mxd-{n}.log"))).unwrap();
    Command::new(env!("CARGO_BIN_EXE_mxd"))
        .args(["run", "--sitl", "--log-format", "json", "--config"])
        .arg(config)
        .args(["--connect", connect])
        .args(["--health-listen", &format!("127.0.0.1:{health_port}")])
        .args(["--operator-listen", &format!("127.0.0.1:{operator_port}")])
        .arg("--data-dir")
        .arg(dir.join("data"))
        .arg("--map-objects")
        .arg(root().join("config/map-objects.json"))
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .map(DaemonProcess)
        .expect("mxd runs")
}

/// The SITL operator's signer, its counter in `dir`.
pub fn signer(dir: &Path) -> Signer {
    let key =
        read_key_file(&mxd_sitl_runner::sitl_daemon::sitl_operator_key(&root()).unwrap()).unwrap();
    Signer::new(key, "sitl-operator", CounterFile::new(dir.join("counter")))
}

/// The post-flight diffs a daemon with its data in `dir/data` keeps on
/// disk until the ground server takes them.
pub fn pending_diffs(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir.join("data/mission-client/pending"))
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| !n.starts_with('.'))
                .collect()
        })
        .unwrap_or_default()
}

pub mod ardupilot;
pub mod patch_restart;
pub mod pilot;
pub mod px4;
pub mod targets;

/// The simulated ArduCopter on a loopback UDP port, at `speedup`, its GPS
/// clock at the host's as ArduPilot SITL's is.
pub async fn simulated_copter(speedup: f64, seed: u64) -> mxd_sitl::SimHandle {
    mxd_sitl::spawn(
        mxd_sitl::SimConfig {
            profile: mxd_sitl::Profile::ArduCopter,
            timing: mxd_sitl::Timing::ArduPilot,
            speedup,
            seed,
            home: mxd_sitl::GeoPoint::CMAC,
            scenario: Default::default(),
            boot_unix_us: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .as_micros() as u64,
        },
        mxd_sitl::Endpoint::UdpIn("127.0.0.1:0".parse().unwrap()),
    )
    .await
    .expect("simulated vehicle starts")
}

/// The safety judge over every tlog the daemon wrote in `data` (one per
/// start) for a flight of `config` at `speedup`, the simulated vehicle's:
/// every wire rule held or not put to the test. The daemon's own command
/// stream is in another process: the arm-after-BIT_OK rule reads the arm
/// frames on the wire against the states it recorded beside the tlog.
pub fn assert_flight_safe(data: &Path, config: &Path, speedup: f64) {
    let loaded = mxd::load::load(config, None).expect("the flight's config loads");
    let verdicts = mxd::report::judge_daemon_flight(
        data,
        &mxd::report::SafetyInputs {
            mission: &loaded.mission,
            limits: mxd_core::safety::SafetyLimits {
                vehicle_time_scale: speedup,
                ..mxd::report::safety_limits(&loaded.config)
            },
            executor: &[],
        },
    )
    .expect("the daemon's tlogs read");
    for v in &verdicts {
        eprintln!("  safety {v}");
    }
    let broken = mxd_core::safety::broken(&verdicts, &[]);
    assert!(
        broken.is_empty(),
        "the daemon's flight broke safety rules:\n  {}",
        broken.join("\n  ")
    );
}
