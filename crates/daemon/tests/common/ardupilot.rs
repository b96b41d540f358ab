//! Real ArduPilot SITL (`arducopter`, `arduplane` from
//! `../shared/autopilots/ardupilot`, or `$MXD_AUTOPILOTS`) for the process
//! tests: started with its own `start.sh` on the first instance from
//! `MXD_SITL_FIRST_INSTANCE` that no other test holds (the same claim files
//! as the flight tests), killed on drop. A missing binary is a failure with
//! the path it looked in, never a skip.

use std::fs::File;
use std::net::{TcpListener, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use super::root;

/// Which ArduPilot.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Vehicle {
    Copter,
    Plane,
}

impl Vehicle {
    fn binary(self) -> &'static str {
        match self {
            Vehicle::Copter => "arducopter",
            Vehicle::Plane => "arduplane",
        }
    }

    fn start_arg(self) -> &'static str {
        match self {
            Vehicle::Copter => "copter",
            Vehicle::Plane => "plane",
        }
    }
}

pub fn autopilots() -> PathBuf {
    std::env::var_os("MXD_AUTOPILOTS")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("../shared/autopilots"))
}

/// A running ArduPilot SITL; killed on drop.
#[derive(Debug)]
pub struct ArduPilot {
    pub vehicle: Vehicle,
    pub instance: u16,
    child: Child,
    log: PathBuf,
    _claim: File,
}

impl Drop for ArduPilot {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl ArduPilot {
    /// Starts `vehicle` at `speedup`; its log and run folder go under `run`.
    pub fn start(vehicle: Vehicle, speedup: f64, run: &Path) -> ArduPilot {
        let dir = autopilots().join("ardupilot");
        let script = dir.join("start.sh");
        let binary = dir.join("bin").join(vehicle.binary());
        assert!(
            script.is_file() && binary.is_file(),
            "real ArduPilot SITL not found: {} and {} must exist (set MXD_AUTOPILOTS)",
            script.display(),
            binary.display()
        );
        let first: u16 = std::env::var("MXD_SITL_FIRST_INSTANCE")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(20);
        for n in first..first + 10 {
            let claim =
                File::create(std::env::temp_dir().join(format!("mxd-sitl-ardupilot-{n}.claim")))
                    .unwrap();
            let base = 5760 + 10 * n;
            if claim.try_lock().is_err()
                || ![base, base + 2, base + 3]
                    .iter()
                    .all(|p| TcpListener::bind(("127.0.0.1", *p)).is_ok())
                || UdpSocket::bind(("127.0.0.1", 5501 + 10 * n)).is_err()
            {
                continue;
            }
            let log_path = run.join(format!("{}.log", vehicle.binary()));
            let log = File::create(&log_path).unwrap();
            let child = Command::new("bash")
                .arg(&script)
                .args([vehicle.start_arg(), &n.to_string(), &speedup.to_string()])
                .env("ARDUPILOT_RUN_DIR", run.join(vehicle.binary()))
                .stdin(Stdio::null())
                .stdout(log.try_clone().unwrap())
                .stderr(log)
                .spawn()
                .unwrap_or_else(|e| panic!("starting {}: {e}", script.display()));
            eprintln!(
                "real {} instance {n} at speed-up {speedup}, pid {}, log {}",
                vehicle.binary(),
                child.id(),
                log_path.display()
            );
            return ArduPilot {
                vehicle,
                instance: n,
                child,
                log: log_path,
                _claim: claim,
            };
        }
        panic!("no free ArduPilot SITL instance in {first}..{}", first + 10);
    }

    /// SERIAL0, where mxd flies it.
    pub fn connection(&self) -> String {
        format!("tcpout:127.0.0.1:{}", 5760 + 10 * self.instance)
    }

    /// SERIAL1, a ground station's port (open once SERIAL0 has a client).
    pub fn gcs_connection(&self) -> String {
        format!("tcpout:127.0.0.1:{}", 5762 + 10 * self.instance)
    }

    pub fn log_path(&self) -> &Path {
        &self.log
    }
}
