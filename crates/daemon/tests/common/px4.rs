//! Real PX4 SIH (`../shared/autopilots/px4`, or `$MXD_AUTOPILOTS`) for the
//! process tests: started with its own `start.sh` on the first instance no
//! other test holds (the flight tests' claim files), killed on drop. A
//! missing binary is a failure with the path it looked in, never a skip.

use std::fs::File;
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use super::ardupilot::autopilots;

/// A running PX4 SIH quadrotor; killed on drop.
#[derive(Debug)]
pub struct Px4 {
    pub instance: u16,
    child: Child,
    log: PathBuf,
    _claim: File,
}

impl Drop for Px4 {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Px4 {
    /// Starts PX4 SIH at `speedup`; its log and run folder go under `run`.
    pub fn start(speedup: f64, run: &Path) -> Px4 {
        let dir = autopilots().join("px4");
        let script = dir.join("start.sh");
        let binary = dir.join("bin").join("px4");
        assert!(
            script.is_file() && binary.is_file(),
            "real PX4 SITL not found: {} and {} must exist (set MXD_AUTOPILOTS)",
            script.display(),
            binary.display()
        );
        for n in 0..10u16 {
            let claim =
                File::create(std::env::temp_dir().join(format!("mxd-sitl-px4-{n}.claim"))).unwrap();
            if claim.try_lock().is_err()
                || ![14540 + n, 14580 + n, 18570 + n]
                    .iter()
                    .all(|p| UdpSocket::bind(("127.0.0.1", *p)).is_ok())
            {
                continue;
            }
            let log_path = run.join("px4.log");
            let log = File::create(&log_path).unwrap();
            let child = Command::new("bash")
                .arg(&script)
                .args([&n.to_string(), &speedup.to_string()])
                .env("PX4_RUN_DIR", run.join("px4"))
                .stdin(Stdio::null())
                .stdout(log.try_clone().unwrap())
                .stderr(log)
                .spawn()
                .unwrap_or_else(|e| panic!("starting {}: {e}", script.display()));
            eprintln!(
                "real PX4 SIH instance {n} at speed-up {speedup}, pid {}, log {}",
                child.id(),
                log_path.display()
            );
            return Px4 {
                instance: n,
                child,
                log: log_path,
                _claim: claim,
            };
        }
        panic!("no free PX4 SITL instance in 0..10");
    }

    /// The onboard link mxd flies it on.
    pub fn connection(&self) -> String {
        format!("udpin:127.0.0.1:{}", 14540 + self.instance)
    }

    /// PX4's GCS link, for pymavlink (`udpout`: PX4 answers whoever talks).
    pub fn gcs_pymavlink(&self) -> String {
        format!("udpout:127.0.0.1:{}", 18570 + self.instance)
    }

    pub fn log_path(&self) -> &Path {
        &self.log
    }
}
