//! Starting and stopping the real autopilot SITL binaries (`/work/shared/autopilots`, or
//! `$MXD_AUTOPILOTS`) for a recording. Each runs in a fresh run directory, is reached on its
//! instance's port and is stopped with SIGTERM by its own PID when the recording ends.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use super::link::{LinkError, NetLink, NetTarget};
use crate::config::Profile;

pub const DEFAULT_AUTOPILOTS: &str = "/work/shared/autopilots";

/// Where the real binaries live: `$MXD_AUTOPILOTS` or [`DEFAULT_AUTOPILOTS`].
pub fn autopilots_dir() -> PathBuf {
    std::env::var_os("MXD_AUTOPILOTS")
        .map_or_else(|| PathBuf::from(DEFAULT_AUTOPILOTS), PathBuf::from)
}

#[derive(Debug, thiserror::Error)]
pub enum RealError {
    #[error(
        "the real {what} SITL is not installed: {path} is missing (the recipe needs the autopilot \
         binaries under {dir}; set MXD_AUTOPILOTS to another directory that has ardupilot/ and px4/)"
    )]
    Missing {
        what: &'static str,
        path: PathBuf,
        dir: PathBuf,
    },
    #[error("starting {script}: {source}")]
    Spawn {
        script: PathBuf,
        source: std::io::Error,
    },
    #[error("{what} SITL exited during start-up ({status}); its output is in {log}")]
    Exited {
        what: &'static str,
        status: std::process::ExitStatus,
        log: PathBuf,
    },
    #[error("connecting to {what} SITL: {source}")]
    Link {
        what: &'static str,
        source: LinkError,
    },
}

/// How to run one real autopilot.
#[derive(Debug, Clone, Copy)]
pub struct RealConfig {
    pub profile: Profile,
    pub instance: u16,
    pub speedup: f64,
}

impl RealConfig {
    pub fn what(&self) -> &'static str {
        match self.profile {
            Profile::ArduCopter => "ArduCopter",
            Profile::ArduPlane => "ArduPlane",
            Profile::Px4Quad => "PX4",
        }
    }
}

/// A running real autopilot. Dropping it stops the process and removes its run directory.
#[derive(Debug)]
pub struct RealAutopilot {
    child: Child,
    run_dir: PathBuf,
    pub log: PathBuf,
    pub description: String,
}

fn require(path: &Path, what: &'static str, dir: &Path) -> Result<(), RealError> {
    if path.exists() {
        Ok(())
    } else {
        Err(RealError::Missing {
            what,
            path: path.to_path_buf(),
            dir: dir.to_path_buf(),
        })
    }
}

/// Checks that the binaries for `profile` are present.
pub fn check_installed(dir: &Path, profile: Profile) -> Result<(), RealError> {
    match profile {
        Profile::ArduCopter => {
            require(&dir.join("ardupilot/start.sh"), "ArduPilot", dir)?;
            require(&dir.join("ardupilot/bin/arducopter"), "ArduCopter", dir)
        }
        Profile::ArduPlane => {
            require(&dir.join("ardupilot/start.sh"), "ArduPilot", dir)?;
            require(&dir.join("ardupilot/bin/arduplane"), "ArduPlane", dir)
        }
        Profile::Px4Quad => {
            require(&dir.join("px4/start.sh"), "PX4", dir)?;
            require(&dir.join("px4/bin/px4"), "PX4", dir)
        }
    }
}

/// Starts the autopilot and opens the link to it (for PX4 the listening socket is bound before
/// PX4 starts, so nothing it sends is lost).
pub fn start(dir: &Path, cfg: RealConfig) -> Result<(RealAutopilot, NetLink), RealError> {
    check_installed(dir, cfg.profile)?;
    let what = cfg.what();
    let run_dir = std::env::temp_dir().join(format!(
        "mxd-conformance-{}-{}-{}",
        super::profile_key(cfg.profile),
        cfg.instance,
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&run_dir);
    std::fs::create_dir_all(&run_dir).map_err(|source| RealError::Spawn {
        script: run_dir.clone(),
        source,
    })?;
    let log = run_dir.join("sitl.log");
    let log_file = std::fs::File::create(&log).map_err(|source| RealError::Spawn {
        script: log.clone(),
        source,
    })?;
    let err_file = log_file.try_clone().map_err(|source| RealError::Spawn {
        script: log.clone(),
        source,
    })?;
    let speed = format_speedup(cfg.speedup);
    let (script, args, env_key, target) = match cfg.profile {
        Profile::ArduCopter | Profile::ArduPlane => {
            let v = if cfg.profile == Profile::ArduCopter {
                "copter"
            } else {
                "plane"
            };
            let port = 5760 + 10 * cfg.instance;
            (
                dir.join("ardupilot/start.sh"),
                vec![v.to_string(), cfg.instance.to_string(), speed.clone()],
                "ARDUPILOT_RUN_DIR",
                NetTarget::TcpConnect(([127, 0, 0, 1], port).into()),
            )
        }
        Profile::Px4Quad => (
            dir.join("px4/start.sh"),
            vec![cfg.instance.to_string(), speed.clone()],
            "PX4_RUN_DIR",
            NetTarget::UdpListen(([127, 0, 0, 1], 14540 + cfg.instance).into()),
        ),
    };
    let link_first = matches!(target, NetTarget::UdpListen(_));
    let mut early_link = None;
    if link_first {
        early_link = Some(
            NetLink::open(target, Duration::from_secs(60))
                .map_err(|source| RealError::Link { what, source })?,
        );
    }
    let child = Command::new(&script)
        .args(&args)
        .env(env_key, run_dir.join("run"))
        .current_dir(&run_dir)
        .stdin(Stdio::null())
        .stdout(Stdio::from(log_file))
        .stderr(Stdio::from(err_file))
        .spawn()
        .map_err(|source| RealError::Spawn {
            script: script.clone(),
            source,
        })?;
    let mut ap = RealAutopilot {
        child,
        run_dir,
        log: log.clone(),
        description: format!(
            "real {what} SITL ({}), instance {}, speed-up {speed}",
            script.display(),
            cfg.instance
        ),
    };
    std::thread::sleep(Duration::from_millis(500));
    if let Ok(Some(status)) = ap.child.try_wait() {
        return Err(RealError::Exited { what, status, log });
    }
    let link = match early_link {
        Some(l) => l,
        None => NetLink::open(target, Duration::from_secs(30))
            .map_err(|source| RealError::Link { what, source })?,
    };
    Ok((ap, link))
}

fn format_speedup(s: f64) -> String {
    if s.fract() == 0.0 {
        format!("{}", s as u64)
    } else {
        format!("{s}")
    }
}

impl Drop for RealAutopilot {
    fn drop(&mut self) {
        let pid = self.child.id();
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(pid.to_string())
            .status();
        for _ in 0..50 {
            if let Ok(Some(_)) = self.child.try_wait() {
                break;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        if std::env::var_os("MXD_CONFORMANCE_KEEP").is_none() {
            let _ = std::fs::remove_dir_all(&self.run_dir);
        }
    }
}
