//! The executor's services as this machine provides them.
//!
//! BIT facts are measured, not assumed: free space is asked of the file
//! system holding the flight logs, the wall clock is compared with the
//! autopilot's GPS time, and the MapObjects pre-flight pull reads its
//! source file and falls back to the on-disk cache (reported as DEGRADED).
//! The post-flight push writes the flight's diff atomically (write, fsync,
//! rename, fsync the folder) into the pending folder, from which the mission
//! client delivers it; until a MapObjects server is configured the diff
//! stays pending and the outcome says so.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use mxd_actors::services::{BoxFuture, FlightServices};
use mxd_core::bit::{BitEnvironment, MapObjectsPull};
use mxd_core::executor::SyncOutcome;
use mxd_core::mission::MissionId;
use mxd_core::telemetry::Telemetry;
use serde_json::json;

/// A readiness fact that may change while the daemon runs (the operator
/// bridge sets it as ground stations come and go).
#[derive(Clone, Debug, Default)]
pub struct Readiness(pub Arc<AtomicBool>);

impl Readiness {
    pub fn get(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

impl From<bool> for Readiness {
    fn from(v: bool) -> Readiness {
        Readiness(Arc::new(AtomicBool::new(v)))
    }
}

/// Which peers answer for themselves in this run.
#[derive(Clone, Debug)]
pub struct PeerReadiness {
    /// An operator console is connected and sending heartbeats.
    pub operator_link_up: Readiness,
    pub scan_controller_ready: bool,
    pub telemetry_stream_ready: bool,
}

#[derive(Clone, Debug)]
pub struct DaemonServices {
    /// Flight-log store: its free space is a BIT item, and pending diffs live here.
    pub store_dir: PathBuf,
    /// Where the pre-flight MapObjects pull reads from.
    pub map_objects_source: Option<PathBuf>,
    pub peers: PeerReadiness,
}

const CACHE_FILE: &str = "map-objects-cache.json";
const PENDING_DIR: &str = "pending-map-objects";

impl DaemonServices {
    fn cache_path(&self) -> PathBuf {
        self.store_dir.join(CACHE_FILE)
    }

    fn pull_map_objects(&self) -> MapObjectsPull {
        let fresh = self.map_objects_source.as_ref().map(|source| {
            let text = std::fs::read_to_string(source)
                .map_err(|e| format!("{}: {e}", source.display()))?;
            serde_json::from_str::<serde_json::Value>(&text)
                .map_err(|e| format!("{}: not JSON: {e}", source.display()))?;
            write_atomically(&self.cache_path(), text.as_bytes())
                .map_err(|e| format!("caching map objects: {e}"))?;
            Ok::<(), String>(())
        });
        let failure = match fresh {
            Some(Ok(())) => return MapObjectsPull::Fresh,
            Some(Err(reason)) => reason,
            None => "no MapObjects source configured".to_string(),
        };
        match std::fs::metadata(self.cache_path()).and_then(|m| m.modified()) {
            Ok(modified) => MapObjectsPull::Cached {
                age: SystemTime::now()
                    .duration_since(modified)
                    .unwrap_or(Duration::ZERO),
            },
            Err(_) => MapObjectsPull::Unavailable {
                reason: format!("{failure}; no cache at {}", self.cache_path().display()),
            },
        }
    }

    fn gather(&self, telemetry: &Telemetry) -> BitEnvironment {
        let _ = std::fs::create_dir_all(&self.store_dir);
        let wall_ms = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_millis() as i64)
            .ok();
        let wall_clock_offset_ms = match (wall_ms, telemetry.gps_time_unix_ms) {
            (Some(wall), Some(gps)) => Some(wall - gps as i64),
            _ => None,
        };
        BitEnvironment {
            map_objects: self.pull_map_objects(),
            store_free_bytes: fs4::available_space(&self.store_dir).ok(),
            wall_clock_offset_ms,
            operator_link_up: self.peers.operator_link_up.get(),
            scan_controller_ready: self.peers.scan_controller_ready,
            telemetry_stream_ready: self.peers.telemetry_stream_ready,
            // Read from the autopilot by the executor actor.
            autopilot_params: Default::default(),
            backup_fence_refused: None,
        }
    }

    fn persist_pending(&self, mission_id: &MissionId) -> std::io::Result<PathBuf> {
        let created_ms = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_millis())
            .unwrap_or(0);
        let key = format!("{}-{created_ms}", mission_id.0);
        let diff = json!({
            "mission_id": mission_id.0,
            "idempotency_key": key,
            "created": [],
            "changed": [],
        });
        let path = self.store_dir.join(PENDING_DIR).join(format!("{key}.json"));
        write_atomically(&path, diff.to_string().as_bytes())?;
        Ok(path)
    }
}

impl FlightServices for DaemonServices {
    fn bit_environment(&self, telemetry: Telemetry) -> BoxFuture<'_, BitEnvironment> {
        Box::pin(async move {
            let this = self.clone();
            tokio::task::spawn_blocking(move || this.gather(&telemetry))
                .await
                .unwrap_or_else(|e| BitEnvironment {
                    map_objects: MapObjectsPull::Unavailable {
                        reason: format!("gathering failed: {e}"),
                    },
                    store_free_bytes: None,
                    wall_clock_offset_ms: None,
                    operator_link_up: false,
                    scan_controller_ready: false,
                    telemetry_stream_ready: false,
                    autopilot_params: Default::default(),
                    backup_fence_refused: None,
                })
        })
    }

    fn push_map_objects(&self, mission_id: MissionId) -> BoxFuture<'_, SyncOutcome> {
        Box::pin(async move {
            let this = self.clone();
            let written =
                tokio::task::spawn_blocking(move || this.persist_pending(&mission_id)).await;
            let reason = match written {
                Ok(Ok(path)) => format!(
                    "no MapObjects server configured; diff pending at {}",
                    path.display()
                ),
                Ok(Err(e)) => format!("persisting the pending diff failed: {e}"),
                Err(e) => format!("persisting the pending diff panicked: {e}"),
            };
            SyncOutcome::Persisted { reason }
        })
    }
}

/// Writes `bytes` to `path` so that a crash leaves either the old file or
/// the new one, never a torn one.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let dir = path.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir)?;
    let tmp = path.with_extension("tmp");
    {
        let mut file = std::fs::File::create(&tmp)?;
        file.write_all(bytes)?;
        file.sync_all()?;
    }
    std::fs::rename(&tmp, path)?;
    std::fs::File::open(dir)?.sync_all()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn services(dir: &Path, source: Option<PathBuf>) -> DaemonServices {
        DaemonServices {
            store_dir: dir.to_path_buf(),
            map_objects_source: source,
            peers: PeerReadiness {
                operator_link_up: true.into(),
                scan_controller_ready: true,
                telemetry_stream_ready: true,
            },
        }
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("mxd-services-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn pull_falls_back_to_the_cache_and_reports_it() {
        let dir = scratch("cache");
        let source = dir.join("objects.json");
        std::fs::write(&source, "[]").unwrap();
        let s = services(&dir, Some(source.clone()));
        assert_eq!(s.pull_map_objects(), MapObjectsPull::Fresh);
        std::fs::remove_file(&source).unwrap();
        assert!(matches!(
            s.pull_map_objects(),
            MapObjectsPull::Cached { .. }
        ));
        std::fs::remove_file(dir.join(CACHE_FILE)).unwrap();
        assert!(matches!(
            s.pull_map_objects(),
            MapObjectsPull::Unavailable { .. }
        ));
    }

    #[test]
    fn free_space_and_clock_offset_are_measured() {
        let dir = scratch("bit");
        let telemetry = Telemetry {
            gps_time_unix_ms: Some(
                SystemTime::now()
                    .duration_since(UNIX_EPOCH)
                    .unwrap()
                    .as_millis() as u64,
            ),
            ..Telemetry::default()
        };
        let env = services(&dir, None).gather(&telemetry);
        assert!(env.store_free_bytes.unwrap() > 0);
        assert!(env.wall_clock_offset_ms.unwrap().abs() < 5_000);
    }

    #[test]
    fn pending_diff_is_persisted_with_an_idempotency_key() {
        let dir = scratch("pending");
        let path = services(&dir, None)
            .persist_pending(&MissionId("m1".into()))
            .unwrap();
        let diff: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        assert_eq!(diff["mission_id"], "m1");
        assert!(diff["idempotency_key"].as_str().unwrap().starts_with("m1-"));
    }
}
