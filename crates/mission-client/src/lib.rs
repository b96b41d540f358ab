//! `mxd-mission-client`: the mission client's storage and HTTP core (F8).
//!
//! Everything the mission client actor will do, without the actor: load a
//! mission from a file or URL and keep the last good one; pull the map
//! objects for the mission's area before flight, with an on-disk cache the
//! BIT falls back on; push the flight's diff after landing under an
//! idempotency key, write-ahead, retried with bounded backoff, and
//! delivered on a later start if need be. Every file it writes is replaced
//! atomically and fsync'd, so a SIGKILL or a power cut at any instant
//! leaves no torn file, loses no diff that was reported kept, and applies
//! none twice. `docs/mission-client.md` (F8) says why each fsync is where
//! it is.
//!
//! - [`MissionClient`]: what the actor calls.
//! - [`model`]: MapObjects and the diff, the client's reading of
//!   `docs/ground-server.md`.
//! - [`recorder`]: the flight's diff as it grows, and its key.
//! - [`push`]: the outbox and the retry rules ([`push::Pusher`]).
//! - [`mission`], [`pull`]: mission load and the MapObjects pull.
//! - [`durable`]: atomic replace, durable remove.
//!
//! On-disk layout under the state folder: `mission/last-good.json`,
//! `map-objects/cache.json`, `pending/<key>.json`, `rejected/<key>.json`
//! (+ `.reason.txt`), and `lock`, held while a client has the folder open.
//!
//! A file that does not read back at open (a flipped bit, garbage, an empty
//! file) never stops the client: the cache and the last good mission are
//! moved aside as `NAME.corrupt-TIME.json`, a pending diff to `rejected/`,
//! and [`MissionClient::recovered`] lists each with the reason, for the
//! daemon's critical alert. Without its cache the pull answers as if there
//! never was one.

pub mod durable;
mod http;
pub mod mission;
pub mod model;
pub mod pull;
pub mod push;
pub mod recorder;

use std::path::{Path, PathBuf};
use std::time::Duration;

use mxd_core::executor::SyncOutcome;
use mxd_core::mission::{Mission, MissionId, MissionLimits};
use mxd_core::retry::{RetryPolicy, RetryPolicyError};
use reqwest::Url;
use serde::{Deserialize, Serialize};

pub use http::HttpDelivery;
pub use mission::{LoadedMission, MissionLoadError, MissionSource};
pub use model::{
    Bbox, DiffReceipt, MapObject, MapObjectsDiff, ObjectStatus, Position, mission_bbox,
};
pub use pull::{MapObjectsCache, PullReport};
pub use push::{PendingStatus, PushError, PushEvent, Pusher, Recovered};
pub use recorder::FlightRecorder;

/// The mission client's settings (the daemon's `[mission_client]` section).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MissionClientConfig {
    /// Cache, pending diffs and the last good mission live here.
    pub state_dir: PathBuf,
    /// The MapObjects server's base URL (`http://host:port/`); `None`: no
    /// server, pulls use the cache and diffs stay pending.
    #[serde(default)]
    pub server: Option<String>,
    #[serde(default = "default_connect_timeout", with = "humantime_serde")]
    pub connect_timeout: Duration,
    /// For one whole request, answer included.
    #[serde(default = "default_request_timeout", with = "humantime_serde")]
    pub request_timeout: Duration,
    #[serde(default = "default_push_retry")]
    pub push_retry: RetryPolicy,
    #[serde(default)]
    pub mission_limits: MissionLimits,
    /// The pulled area is the mission's extent grown by this much.
    #[serde(default = "default_margin_m")]
    pub bbox_margin_m: f64,
}

fn default_connect_timeout() -> Duration {
    Duration::from_secs(3)
}
fn default_request_timeout() -> Duration {
    Duration::from_secs(10)
}
fn default_margin_m() -> f64 {
    100.0
}
/// 2 s, 4 s, 8 s, 16 s, 32 s between six attempts, about a minute in all;
/// after that the diff waits for a later start.
pub fn default_push_retry() -> RetryPolicy {
    RetryPolicy {
        base: Duration::from_secs(2),
        factor: 2.0,
        cap: Duration::from_secs(60),
        max_attempts: 6,
        jitter_pct: 10,
    }
}

impl MissionClientConfig {
    /// Defaults for everything but the folder and the server.
    pub fn new(state_dir: impl Into<PathBuf>, server: Option<String>) -> MissionClientConfig {
        MissionClientConfig {
            state_dir: state_dir.into(),
            server,
            connect_timeout: default_connect_timeout(),
            request_timeout: default_request_timeout(),
            push_retry: default_push_retry(),
            mission_limits: MissionLimits::default(),
            bbox_margin_m: default_margin_m(),
        }
    }
}

/// Why the client could not start.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    #[error("mission client state {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("mission client state {path} is in use by another process")]
    Locked { path: PathBuf },
    #[error("mission_client.server {url:?}: {reason}")]
    BadServer { url: String, reason: String },
    #[error("mission_client.push_retry: {0}")]
    BadRetry(#[from] RetryPolicyError),
    #[error("mission_client.bbox_margin_m ({0}) must be a finite number of metres, at least 0")]
    BadMargin(f64),
    #[error("building the HTTP client: {0}")]
    Http(String),
}

/// The paths under the state folder.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StateLayout {
    pub root: PathBuf,
}

impl StateLayout {
    pub fn last_good_mission(&self) -> PathBuf {
        self.root.join("mission").join("last-good.json")
    }
    pub fn cache(&self) -> PathBuf {
        self.root.join("map-objects").join("cache.json")
    }
    pub fn pending_dir(&self) -> PathBuf {
        self.root.join("pending")
    }
    pub fn rejected_dir(&self) -> PathBuf {
        self.root.join("rejected")
    }
    pub fn lock(&self) -> PathBuf {
        self.root.join("lock")
    }
}

/// The push's result for the executor, and what happened.
#[derive(Clone, Debug, PartialEq)]
pub struct PushReport {
    pub outcome: SyncOutcome,
    /// `None` when the diff was refused before any attempt (a key already
    /// pending).
    pub event: Option<PushEvent>,
}

/// The mission client's core. Cheap to share behind an `Arc`; every method
/// takes `&self`.
#[derive(Debug)]
pub struct MissionClient {
    config: MissionClientConfig,
    layout: StateLayout,
    server: Option<Url>,
    http: reqwest::Client,
    pusher: Pusher<HttpDelivery>,
    recovered: Recovered,
    _lock: std::fs::File,
}

fn io_at(path: &Path) -> impl FnOnce(std::io::Error) -> OpenError + '_ {
    move |source| OpenError::Io {
        path: path.to_path_buf(),
        source,
    }
}

impl MissionClient {
    /// Takes the state folder (creating it, locking it against a second
    /// process), sweeps interrupted writes, and loads every pending diff as
    /// due now: call [`MissionClient::retry_due`] to deliver them.
    pub async fn open(config: MissionClientConfig) -> Result<MissionClient, OpenError> {
        config.push_retry.validate()?;
        if !(config.bbox_margin_m.is_finite() && config.bbox_margin_m >= 0.0) {
            return Err(OpenError::BadMargin(config.bbox_margin_m));
        }
        let server = match &config.server {
            None => None,
            Some(text) => {
                let mut url = Url::parse(text).map_err(|e| OpenError::BadServer {
                    url: text.clone(),
                    reason: e.to_string(),
                })?;
                if !matches!(url.scheme(), "http" | "https") {
                    return Err(OpenError::BadServer {
                        url: text.clone(),
                        reason: "expected an http:// or https:// URL".to_string(),
                    });
                }
                if !url.path().ends_with('/') {
                    let path = format!("{}/", url.path());
                    url.set_path(&path);
                }
                Some(url)
            }
        };
        let layout = StateLayout {
            root: config.state_dir.clone(),
        };
        let (lock, quarantined) = {
            let layout = layout.clone();
            tokio::task::spawn_blocking(
                move || -> Result<(std::fs::File, Vec<(PathBuf, String)>), OpenError> {
                    durable::create_dir_durably(&layout.root).map_err(io_at(&layout.root))?;
                    let lock_path = layout.lock();
                    let lock = std::fs::OpenOptions::new()
                        .create(true)
                        .truncate(false)
                        .write(true)
                        .open(&lock_path)
                        .map_err(io_at(&lock_path))?;
                    match lock.try_lock() {
                        Ok(()) => {}
                        Err(std::fs::TryLockError::WouldBlock) => {
                            return Err(OpenError::Locked { path: layout.root });
                        }
                        Err(std::fs::TryLockError::Error(e)) => return Err(io_at(&lock_path)(e)),
                    }
                    for dir in [layout.root.join("mission"), layout.root.join("map-objects")] {
                        durable::create_dir_durably(&dir).map_err(io_at(&dir))?;
                        durable::sweep_temporaries(&dir).map_err(io_at(&dir))?;
                    }
                    let mut quarantined = Vec::new();
                    let unreadable = [
                        (layout.cache(), pull::check_cache(&layout.cache())),
                        (
                            layout.last_good_mission(),
                            mission::check_last_good(&layout.last_good_mission()),
                        ),
                    ];
                    for (path, check) in unreadable {
                        if let Err(reason) = check {
                            let kept = durable::quarantine(&path).map_err(io_at(&path))?;
                            quarantined.push((kept, reason));
                        }
                    }
                    Ok((lock, quarantined))
                },
            )
            .await
            .map_err(|e| OpenError::Http(e.to_string()))??
        };
        let http =
            http::client(config.connect_timeout).map_err(|e| OpenError::Http(e.to_string()))?;
        let delivery = HttpDelivery::new(http.clone(), server.as_ref(), config.request_timeout);
        let (pusher, mut recovered) = Pusher::open(
            layout.pending_dir(),
            layout.rejected_dir(),
            config.push_retry.clone(),
            delivery,
        )
        .await
        .map_err(io_at(&layout.pending_dir()))?;
        if !recovered.pending.is_empty() {
            tracing::info!(
                "{} MapObjects diff(s) pending from an earlier run",
                recovered.pending.len()
            );
        }
        recovered.quarantined.extend(quarantined);
        for (path, reason) in &recovered.quarantined {
            tracing::error!(
                "unreadable mission client state moved to {}: {reason}",
                path.display()
            );
        }
        Ok(MissionClient {
            config,
            layout,
            server,
            http,
            pusher,
            recovered,
            _lock: lock,
        })
    }

    pub fn config(&self) -> &MissionClientConfig {
        &self.config
    }

    pub fn layout(&self) -> &StateLayout {
        &self.layout
    }

    /// What [`MissionClient::open`] found in the pending folder.
    pub fn recovered(&self) -> &Recovered {
        &self.recovered
    }

    /// Fetches, parses and validates a mission; on success it becomes the
    /// last good mission. On failure nothing on disk changes.
    pub async fn load_mission(
        &self,
        source: &MissionSource,
    ) -> Result<LoadedMission, MissionLoadError> {
        let text = mission::fetch_text(source, &self.http, self.config.request_timeout).await?;
        let m = mission::parse_mission(source, &text, &self.config.mission_limits)?;
        let path = self.layout.last_good_mission();
        let stored = m.clone();
        let last_good_error = tokio::task::spawn_blocking(move || {
            mission::store_last_good(&path, &stored)
                .map_err(|e| format!("keeping it at {}: {e}", path.display()))
        })
        .await
        .map_err(|e| e.to_string())
        .and_then(|r| r)
        .err();
        Ok(LoadedMission {
            mission: m,
            last_good_error,
        })
    }

    /// The last mission that passed validation, checked again against the
    /// current limits.
    pub fn last_good_mission(&self) -> Result<Option<Mission>, MissionLoadError> {
        mission::read_last_good(
            &self.layout.last_good_mission(),
            &self.config.mission_limits,
        )
    }

    /// The area pulled for `m`: its extent plus the configured margin.
    pub fn area_of(&self, m: &Mission) -> Bbox {
        mission_bbox(m, self.config.bbox_margin_m)
    }

    /// The pre-flight pull for the mission's area.
    pub async fn pull_map_objects(&self, m: &Mission) -> PullReport {
        self.pull_area(self.area_of(m)).await
    }

    /// Pulls the objects in `bbox`; on failure answers from the cache.
    pub async fn pull_area(&self, bbox: Bbox) -> PullReport {
        let fetched = pull::fetch_area(
            &self.http,
            self.server.as_ref(),
            &bbox,
            self.config.request_timeout,
        )
        .await;
        let path = self.layout.cache();
        match fetched {
            Ok((server, area)) => {
                let objects = area.objects.clone();
                let p = path.clone();
                let cache_error =
                    tokio::task::spawn_blocking(move || pull::write_cache(&p, &server, &area))
                        .await
                        .map_err(|e| e.to_string())
                        .and_then(|r| r.map_err(|e| e.to_string()))
                        .err()
                        .map(|e| format!("caching at {}: {e}", path.display()));
                PullReport {
                    pull: mxd_core::bit::MapObjectsPull::Fresh,
                    bbox,
                    objects,
                    cache_error,
                }
            }
            Err(failure) => {
                tokio::task::spawn_blocking(move || pull::from_cache(&path, bbox, failure))
                    .await
                    .unwrap_or_else(|e| PullReport {
                        pull: mxd_core::bit::MapObjectsPull::Unavailable {
                            reason: format!("reading the cache failed: {e}"),
                        },
                        bbox,
                        objects: Vec::new(),
                        cache_error: None,
                    })
            }
        }
    }

    /// The cache as it is on disk.
    pub fn cached_map_objects(&self) -> Result<Option<MapObjectsCache>, String> {
        pull::read_cache(&self.layout.cache())
    }

    /// A new flight's recorder, with its idempotency key.
    pub fn begin_flight(&self, mission_id: &MissionId) -> FlightRecorder {
        FlightRecorder::begin(mission_id)
    }

    /// The post-flight push: the diff is made durable, then sent once.
    /// `Delivered`, or `Persisted` with the reason and what happens next;
    /// retries are [`MissionClient::retry_due`]'s.
    pub async fn push_flight(&self, diff: MapObjectsDiff) -> PushReport {
        let (outcome, event) = self.pusher.push(diff).await;
        PushReport { outcome, event }
    }

    /// Attempts every pending diff that is due.
    pub async fn retry_due(&self) -> Vec<PushEvent> {
        self.pusher.retry_due().await
    }

    /// When to call [`MissionClient::retry_due`] next, on
    /// [`MissionClient::pusher`]'s clock.
    pub fn next_retry_at(&self) -> Option<mxd_core::time::MonoTime> {
        self.pusher.next_attempt_at()
    }

    /// The outbox itself, for finer control (enqueue and attempt apart).
    pub fn pusher(&self) -> &Pusher<HttpDelivery> {
        &self.pusher
    }

    /// Every diff not yet acknowledged.
    pub fn pending(&self) -> Vec<PendingStatus> {
        self.pusher.status()
    }
}
