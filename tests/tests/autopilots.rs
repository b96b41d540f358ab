//! Real autopilots as test peers: ArduPilot's own SITL builds
//! (`arducopter`, `arduplane`) and PX4 SIH, started from
//! `../shared/autopilots` (or `$MXD_AUTOPILOTS`) exactly as a user would with
//! their `start.sh`, on an instance number no other test or session holds,
//! and killed when the test lets go of them.
//!
//! A missing binary is a test failure with the path it looked for, never a
//! skip: `just test-ardupilot` and `just test-px4` exist to fly the real
//! thing.
//!
//! Time: `--speedup N` runs the vehicle's clock N times faster than the
//! wall clock, and every timeout of the vehicle (mission re-request 1 s,
//! upload cancel 8 s, arming checks, failsafes) is in its own sim time,
//! while mxd's timeouts are wall time. At N = [`SPEEDUP`] mxd is N times
//! more patient than on real hardware and the vehicle N times less: a 100 ms
//! scheduling hiccup on a loaded 2-core machine looks like 400 ms to the
//! vehicle, still far inside its 1 s and 8 s mission-protocol timers. Under
//! heavy load the SITL's lockstep simply runs slower than N; it never skips
//! time, so flights are judged by what happened, not how long it took.

#![allow(dead_code)]

use std::fs::File;
use std::net::{TcpListener, UdpSocket};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use mxd_core::intent::Intent;
use mxd_core::telemetry::FlightMode;
use mxd_link::{CommandReply, ConnectionSpec, Link, LinkConfig, LinkHandle};

/// Sim seconds per wall second for real-SITL flights.
pub const SPEEDUP: f64 = 4.0;

/// Which real autopilot.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum RealVehicle {
    ArduCopter,
    ArduPlane,
    Px4,
}

impl RealVehicle {
    fn family(self) -> &'static str {
        match self {
            RealVehicle::ArduCopter | RealVehicle::ArduPlane => "ardupilot",
            RealVehicle::Px4 => "px4",
        }
    }
}

/// Where the binaries are: `$MXD_AUTOPILOTS`, else `../shared/autopilots`
/// next to the checkout.
pub fn autopilots_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("MXD_AUTOPILOTS") {
        return PathBuf::from(dir);
    }
    crate::util::root().join("../shared/autopilots")
}

fn start_script(vehicle: RealVehicle) -> PathBuf {
    let dir = autopilots_dir().join(vehicle.family());
    let script = dir.join("start.sh");
    let binary = dir.join("bin").join(match vehicle {
        RealVehicle::ArduCopter => "arducopter",
        RealVehicle::ArduPlane => "arduplane",
        RealVehicle::Px4 => "px4",
    });
    assert!(
        script.is_file() && binary.is_file(),
        "real autopilot SITL not found: {} and {} must exist (set MXD_AUTOPILOTS to the \
         folder holding ardupilot/ and px4/; `just test-ardupilot` and `just test-px4` need them)",
        script.display(),
        binary.display()
    );
    script
}

/// The ports instance `n` uses, all on 127.0.0.1.
fn ports_free(vehicle: RealVehicle, n: u16) -> bool {
    match vehicle {
        RealVehicle::ArduCopter | RealVehicle::ArduPlane => {
            let base = 5760 + 10 * n;
            [base, base + 2, base + 3]
                .iter()
                .all(|p| TcpListener::bind(("127.0.0.1", *p)).is_ok())
                && UdpSocket::bind(("127.0.0.1", 5501 + 10 * n)).is_ok()
        }
        RealVehicle::Px4 => [14540 + n, 14580 + n, 18570 + n]
            .iter()
            .all(|p| UdpSocket::bind(("127.0.0.1", *p)).is_ok()),
    }
}

/// A running real SITL, killed on drop.
#[derive(Debug)]
pub struct RealSitl {
    pub vehicle: RealVehicle,
    pub instance: u16,
    pub speedup: f64,
    child: Child,
    run_dir: PathBuf,
    /// Held for the vehicle's life so no other test takes the instance.
    _claim: File,
}

impl RealSitl {
    /// Starts `vehicle` on the first free instance at `speedup`.
    pub fn start(vehicle: RealVehicle, speedup: f64) -> RealSitl {
        let script = start_script(vehicle);
        let max = match vehicle {
            RealVehicle::Px4 => 10,
            _ => 40,
        };
        // Where the search starts, to keep clear of instances another
        // session on the machine uses by number.
        let first: u16 = std::env::var("MXD_SITL_FIRST_INSTANCE")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(0);
        for n in first..max {
            let claim_path =
                std::env::temp_dir().join(format!("mxd-sitl-{}-{n}.claim", vehicle.family()));
            let Ok(claim) = File::create(&claim_path) else {
                continue;
            };
            if claim.try_lock().is_err() || !ports_free(vehicle, n) {
                continue;
            }
            let run_dir = std::env::temp_dir().join("mxd-tests").join(format!(
                "{}-I{n}-{}",
                vehicle.family(),
                std::process::id()
            ));
            let _ = std::fs::remove_dir_all(&run_dir);
            std::fs::create_dir_all(&run_dir).expect("creating the SITL run dir");
            let log = File::create(run_dir.join("sitl.log")).expect("creating the SITL log");
            let mut cmd = Command::new("bash");
            cmd.arg(&script);
            let speed = format!("{speedup}");
            match vehicle {
                RealVehicle::ArduCopter => cmd.args(["copter", &n.to_string(), &speed]),
                RealVehicle::ArduPlane => cmd.args(["plane", &n.to_string(), &speed]),
                RealVehicle::Px4 => cmd.args([&n.to_string(), &speed]),
            };
            let env_dir = match vehicle {
                RealVehicle::Px4 => "PX4_RUN_DIR",
                _ => "ARDUPILOT_RUN_DIR",
            };
            cmd.env(env_dir, run_dir.join("vehicle"))
                .stdin(Stdio::null())
                .stdout(log.try_clone().expect("log handle"))
                .stderr(log);
            let child = cmd
                .spawn()
                .unwrap_or_else(|e| panic!("starting {}: {e}", script.display()));
            eprintln!(
                "real {vehicle:?} SITL instance {n} at speedup {speedup}, pid {}, log {}",
                child.id(),
                run_dir.join("sitl.log").display()
            );
            return RealSitl {
                vehicle,
                instance: n,
                speedup,
                child,
                run_dir,
                _claim: claim,
            };
        }
        panic!("no free {vehicle:?} SITL instance among {first}..{max}");
    }

    /// The connection string mxd flies it with, as a user would type it.
    pub fn connection(&self) -> String {
        match self.vehicle {
            RealVehicle::ArduCopter | RealVehicle::ArduPlane => {
                format!("tcpout:127.0.0.1:{}", 5760 + 10 * self.instance)
            }
            RealVehicle::Px4 => format!("udpin:127.0.0.1:{}", 14540 + self.instance),
        }
    }

    /// A second MAVLink port for a ground station: ArduPilot's SERIAL1,
    /// open once mxd holds SERIAL0; PX4's GCS link, which answers whoever
    /// sends to it.
    pub fn gcs_connection(&self) -> Option<String> {
        match self.vehicle {
            RealVehicle::ArduCopter | RealVehicle::ArduPlane => {
                Some(format!("tcpout:127.0.0.1:{}", 5762 + 10 * self.instance))
            }
            RealVehicle::Px4 => Some(format!("udpout:127.0.0.1:{}", 18570 + self.instance)),
        }
    }

    pub fn log_path(&self) -> PathBuf {
        self.run_dir.join("sitl.log")
    }
}

impl Drop for RealSitl {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A ground station on the vehicle's second port, as sysid 255 (the GCS
/// ArduPilot listens to), for what a pilot or a second operator does.
pub struct GroundStation {
    pub link: LinkHandle,
}

impl GroundStation {
    pub async fn connect(spec: &str) -> GroundStation {
        let spec = ConnectionSpec::parse(spec).expect("ground station connection");
        let config = LinkConfig {
            default_system_id: 255,
            fixed_system_id: true,
            component_id: 190,
            ..LinkConfig::default()
        };
        let (link, _events) = Link::connect(&spec, config)
            .await
            .expect("ground station link");
        let mut state = link.link_state();
        tokio::time::timeout(Duration::from_secs(120), state.wait_for(|s| s.up))
            .await
            .expect("the vehicle's heartbeat on the ground-station port")
            .expect("ground-station link state");
        GroundStation { link }
    }

    /// Arms and selects AUTO, as the pilot of a fixed-wing does after the
    /// upload; retries while the vehicle refuses (its checks can lag the
    /// executor's by a moment).
    pub async fn arm_and_auto(&self) {
        for (what, cmd) in [
            ("arm", Intent::Arm),
            ("AUTO", Intent::SetMode(FlightMode::Auto)),
        ] {
            let mut last = None;
            for _ in 0..10 {
                let result = self.link.command(cmd).await;
                if result == CommandReply::Accepted {
                    last = None;
                    break;
                }
                last = Some(result);
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
            if let Some(result) = last {
                panic!("the pilot could not {what}: {result:?}");
            }
        }
    }

    /// Once the vehicle shows mxd's failsafe RTL, takes it over in
    /// `t.mode` as a pilot at this ground station would, holds that for
    /// `t.hold` (wall time) and lands it.
    pub async fn take_over_after_rtl(&self, t: crate::scenarios::Takeover) {
        let mut telemetry = self.link.telemetry();
        telemetry
            .wait_for(|t| t.mode == Some(FlightMode::Rtl))
            .await
            .expect("ground-station telemetry");
        tokio::time::sleep(Duration::from_secs(1)).await;
        let result = self.link.command(Intent::SetMode(t.mode)).await;
        assert_eq!(
            result,
            CommandReply::Accepted,
            "the pilot could not select {:?}",
            t.mode
        );
        eprintln!("ground station: took over in {:?}", t.mode);
        tokio::time::sleep(t.hold).await;
        let result = self.link.command(Intent::SetMode(FlightMode::Land)).await;
        assert_eq!(result, CommandReply::Accepted, "the pilot could not land");
    }

    /// Waits until the vehicle's current mission item is at least
    /// `push.when_current` (a plan index), then takes it to `push.to` in
    /// GUIDED: a pilot or an intruding ground station flying it away.
    pub async fn push_out_after(&self, push: crate::scenarios::PushOut) {
        let mut telemetry = self.link.telemetry();
        telemetry
            .wait_for(|t| t.mission_current.is_some_and(|c| c >= push.when_current))
            .await
            .expect("ground-station telemetry");
        let cmd = Intent::Reposition {
            lat_deg: push.to.lat_deg,
            lon_deg: push.to.lon_deg,
            alt_rel_m: push.alt_rel_m,
        };
        let result = self.link.command(cmd).await;
        assert_eq!(
            result,
            CommandReply::Accepted,
            "the ground station could not take the vehicle away"
        );
    }
}
