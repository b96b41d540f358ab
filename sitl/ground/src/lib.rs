//! `mxd-ground`: a reference ground server for the mission client (F8).
//!
//! It serves missions (the project's JSON and QGroundControl `.plan`),
//! answers the pre-flight MapObjects pull for an area, and applies
//! post-flight diffs exactly once per idempotency key, durably (SQLite, WAL,
//! `synchronous=FULL`). Tests and `just ground` start it on a loopback port;
//! its fault switches (down, slow, 500s, dropped connections before or after
//! commit) are the failures the client must survive. `docs/ground-server.md`
//! is the contract; the code follows it.
//!
//! - [`model`]: the MapObjects wire format, read strictly.
//! - `db`: the store and the one-transaction diff application.
//! - `http`: routes and the fault middleware.
//! - `serve`: the accept loop that can go down and come back on the same
//!   port, and drop a connection on request.

pub mod db;
mod http;
pub mod model;
mod serve;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use mxd_core::mission::{Mission, MissionLimits, import_plan, parse_json};
use serde::{Deserialize, Serialize};
use tokio::sync::watch;

pub use db::{KeyRecord, StoredMission};

/// A failure the server plays, switched at run time.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "fault", rename_all = "snake_case", deny_unknown_fields)]
pub enum Fault {
    /// Behave.
    #[default]
    None,
    /// Close the listening socket and every open connection: connecting is
    /// refused until the fault is lifted (the same port comes back).
    Down,
    /// Do the work at once, then hold every answer back this long.
    Slow {
        #[serde(with = "humantime_serde")]
        delay: Duration,
    },
    /// Answer every request with 500 and do nothing.
    #[serde(rename = "status_500")]
    Status500,
    /// Read the whole request, then close the connection without answering
    /// and without applying anything.
    DropBeforeCommit,
    /// Read the whole request, apply it (commit), then close the connection
    /// without answering: the client cannot know it was applied.
    DropAfterCommit,
}

/// How to start a server.
#[derive(Clone, Debug)]
pub struct GroundConfig {
    /// The API's address; port 0 picks a free one.
    pub listen: SocketAddr,
    /// The fault-switch endpoint's address, separate so that it answers
    /// while the API is down. `None`: no admin endpoint (use the handle).
    pub admin_listen: Option<SocketAddr>,
    /// The SQLite file (created if missing).
    pub database: PathBuf,
    /// `*.json` and `*.plan` missions loaded (and replaced) at start.
    pub missions_dir: Option<PathBuf>,
    /// What a mission must satisfy to be stored (unless `?unchecked=true`).
    pub mission_limits: MissionLimits,
    /// The fault in force from the start.
    pub fault: Fault,
}

impl GroundConfig {
    /// A free loopback port, no admin endpoint, no missions, no fault.
    pub fn loopback(database: impl Into<PathBuf>) -> GroundConfig {
        GroundConfig {
            listen: SocketAddr::from(([127, 0, 0, 1], 0)),
            admin_listen: None,
            database: database.into(),
            missions_dir: None,
            mission_limits: MissionLimits::default(),
            fault: Fault::None,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum GroundError {
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("database {path}: {source}")]
    Database {
        path: PathBuf,
        source: rusqlite::Error,
    },
    #[error("missions folder {path}: {source}")]
    MissionsDir {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("mission {path} is not valid:\n{errors}")]
    Mission { path: PathBuf, errors: String },
    #[error("the server has stopped")]
    Stopped,
}

/// State every request handler sees.
#[derive(Debug)]
pub(crate) struct Shared {
    pub db: db::Db,
    pub limits: MissionLimits,
    pub fault: Mutex<Fault>,
}

impl Shared {
    pub fn fault(&self) -> Fault {
        self.fault.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }
}

/// Switches faults: the API's accept loop listens, the admin endpoint and
/// the handle send.
#[derive(Clone, Debug)]
pub(crate) struct FaultSwitch {
    shared: Arc<Shared>,
    /// Generation requested and the fault with it.
    requested: watch::Sender<(u64, Fault)>,
    /// Generation the accept loop has put into effect.
    applied: watch::Receiver<u64>,
}

impl FaultSwitch {
    /// Sets the fault and returns once it is in effect (for `Down`: the
    /// port refuses connections).
    pub async fn set(&self, fault: Fault) -> Result<(), GroundError> {
        *self.shared.fault.lock().unwrap_or_else(|p| p.into_inner()) = fault.clone();
        let mut generation = 0;
        self.requested.send_modify(|(g, f)| {
            *g += 1;
            generation = *g;
            *f = fault;
        });
        let mut applied = self.applied.clone();
        applied
            .wait_for(|g| *g >= generation)
            .await
            .map(|_| ())
            .map_err(|_| GroundError::Stopped)
    }
}

/// A running server.
#[derive(Debug)]
pub struct GroundHandle {
    local_addr: SocketAddr,
    admin_addr: Option<SocketAddr>,
    switch: FaultSwitch,
    stop: watch::Sender<bool>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

/// The server itself; see [`GroundServer::start`].
#[derive(Debug)]
pub struct GroundServer;

impl GroundServer {
    /// Opens the database, loads the missions folder, binds, and serves in
    /// the background until [`GroundHandle::stop`] (or the handle is dropped
    /// and the runtime ends).
    pub async fn start(config: GroundConfig) -> Result<GroundHandle, GroundError> {
        let db = db::Db::open(&config.database).map_err(|source| GroundError::Database {
            path: config.database.clone(),
            source,
        })?;
        if let Some(dir) = &config.missions_dir {
            load_missions_dir(&db, dir, &config.mission_limits)?;
        }
        let shared = Arc::new(Shared {
            db,
            limits: config.mission_limits.clone(),
            fault: Mutex::new(config.fault.clone()),
        });
        let (requested_tx, requested_rx) = watch::channel((0, config.fault.clone()));
        let (applied_tx, applied_rx) = watch::channel(0u64);
        let (stop_tx, stop_rx) = watch::channel(false);
        let switch = FaultSwitch {
            shared: shared.clone(),
            requested: requested_tx,
            applied: applied_rx,
        };
        let listener = tokio::net::TcpListener::bind(config.listen)
            .await
            .map_err(|source| GroundError::Bind {
                addr: config.listen,
                source,
            })?;
        let local_addr = listener.local_addr().map_err(|source| GroundError::Bind {
            addr: config.listen,
            source,
        })?;
        let api = http::api_router(shared.clone());
        let mut tasks = vec![tokio::spawn(serve::serve_api(
            listener,
            local_addr,
            api,
            requested_rx,
            applied_tx,
            stop_rx.clone(),
        ))];
        let mut admin_addr = None;
        if let Some(addr) = config.admin_listen {
            let admin = tokio::net::TcpListener::bind(addr)
                .await
                .map_err(|source| GroundError::Bind { addr, source })?;
            admin_addr = Some(
                admin
                    .local_addr()
                    .map_err(|source| GroundError::Bind { addr, source })?,
            );
            tasks.push(tokio::spawn(serve::serve_plain(
                admin,
                http::admin_router(switch.clone()),
                stop_rx,
            )));
        }
        Ok(GroundHandle {
            local_addr,
            admin_addr,
            switch,
            stop: stop_tx,
            tasks,
        })
    }
}

impl GroundHandle {
    /// Where the API listens.
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// `http://127.0.0.1:PORT`, no trailing slash.
    pub fn base_url(&self) -> String {
        format!("http://{}", self.local_addr)
    }

    /// Where the fault switch listens, if it was asked for.
    pub fn admin_addr(&self) -> Option<SocketAddr> {
        self.admin_addr
    }

    /// Sets the fault; returns once it is in effect.
    pub async fn set_fault(&self, fault: Fault) -> Result<(), GroundError> {
        self.switch.set(fault).await
    }

    pub fn fault(&self) -> Fault {
        self.switch.shared.fault()
    }

    /// What the database holds for one idempotency key.
    pub fn key_record(&self, key: &str) -> Result<Option<KeyRecord>, rusqlite::Error> {
        self.switch.shared.db.key_record(key)
    }

    /// Every key the server has seen.
    pub fn key_records(&self) -> Result<Vec<KeyRecord>, rusqlite::Error> {
        self.switch.shared.db.key_records()
    }

    /// Stores a mission as if it had been PUT.
    pub fn put_mission(&self, mission: &StoredMission, id: &str) -> Result<(), rusqlite::Error> {
        self.switch.shared.db.put_mission(id, mission)
    }

    /// Stops serving and closes every connection.
    pub async fn stop(mut self) {
        let _ = self.stop.send(true);
        for t in self.tasks.drain(..) {
            let _ = t.await;
        }
    }
}

impl Drop for GroundHandle {
    fn drop(&mut self) {
        let _ = self.stop.send(true);
        for t in &self.tasks {
            t.abort();
        }
    }
}

/// Reads one mission in either format; `.plan` takes its id from the file name.
pub fn read_mission_file(path: &Path, limits: &MissionLimits) -> Result<Mission, GroundError> {
    let text = std::fs::read_to_string(path).map_err(|e| GroundError::Mission {
        path: path.to_path_buf(),
        errors: e.to_string(),
    })?;
    let parsed = if path.extension().is_some_and(|e| e == "plan") {
        let id = path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("qgc-plan");
        import_plan(&text, id, limits)
    } else {
        parse_json(&text, limits)
    };
    parsed.map_err(|errors| GroundError::Mission {
        path: path.to_path_buf(),
        errors: errors.to_string(),
    })
}

fn load_missions_dir(db: &db::Db, dir: &Path, limits: &MissionLimits) -> Result<(), GroundError> {
    let entries = std::fs::read_dir(dir).map_err(|source| GroundError::MissionsDir {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut paths: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "json" || e == "plan"))
        .collect();
    paths.sort();
    for path in paths {
        let mission = read_mission_file(&path, limits)?;
        let id = mission.id.0.clone();
        db.put_mission(&id, &StoredMission::Checked(Box::new(mission)))
            .map_err(|source| GroundError::Database {
                path: path.clone(),
                source,
            })?;
        tracing::info!(mission = %id, file = %path.display(), "mission loaded");
    }
    Ok(())
}
