//! The pre-flight MapObjects pull and its on-disk cache.
//!
//! A successful pull replaces `map-objects/cache.json` atomically; a failed
//! one falls back to the cache if it covers the mission's area, and the
//! answer maps onto `mxd_core::bit::MapObjectsPull` for the BIT: `Fresh`
//! (PASS), `Cached { age }` (DEGRADED), `Unavailable { reason }` (FAIL). The
//! cache's age is counted from the wall-clock time stored in it, not from
//! the file's mtime, which a copy or restore would change.

use std::path::Path;
use std::time::Duration;

use mxd_core::bit::MapObjectsPull;
use reqwest::Url;
use serde::{Deserialize, Serialize};

use crate::durable;
use crate::http::{body_excerpt, error_chain};
use crate::model::{Bbox, MapObject, OBJECTS_FORMAT, ObjectsInArea, VERSION, human};
use crate::recorder::now_unix_ms;

pub const CACHE_FORMAT: &str = "mxd-map-objects-cache";

/// `map-objects/cache.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapObjectsCache {
    pub format: String,
    pub version: u32,
    pub pulled_unix_ms: u64,
    /// The server it came from.
    pub server: String,
    /// The area pulled; the cache answers only for areas inside it.
    pub bbox: Bbox,
    pub objects: Vec<MapObject>,
}

/// The pull's result: the BIT's view and the objects themselves.
#[derive(Clone, Debug, PartialEq)]
pub struct PullReport {
    pub pull: MapObjectsPull,
    pub bbox: Bbox,
    /// The objects in `bbox`, fresh or from the cache; empty if unavailable.
    pub objects: Vec<MapObject>,
    /// A fresh pull that could not be cached (the pull itself is good).
    pub cache_error: Option<String>,
}

pub(crate) fn read_cache(path: &Path) -> Result<Option<MapObjectsCache>, String> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(format!("{}: {e}", path.display())),
    };
    let cache: MapObjectsCache = serde_json::from_slice(&bytes)
        .map_err(|e| format!("{}: not a MapObjects cache: {e}", path.display()))?;
    if cache.format != CACHE_FORMAT || cache.version != VERSION {
        return Err(format!(
            "{}: format {:?} version {}, expected {CACHE_FORMAT:?} version {VERSION}",
            path.display(),
            cache.format,
            cache.version
        ));
    }
    Ok(Some(cache))
}

/// `Err(why)` when the cache file is there but does not read back as one.
pub(crate) fn check_cache(path: &Path) -> Result<(), String> {
    match std::fs::read(path) {
        Err(_) => Ok(()),
        Ok(_) => read_cache(path).map(|_| ()),
    }
}

pub(crate) async fn fetch_area(
    client: &reqwest::Client,
    server: Option<&Url>,
    bbox: &Bbox,
    timeout: Duration,
) -> Result<(String, ObjectsInArea), String> {
    let Some(server) = server else {
        return Err("no MapObjects server configured".to_string());
    };
    let mut url = server
        .join("map-objects")
        .map_err(|e| format!("{server}: {e}"))?;
    url.query_pairs_mut().append_pair("bbox", &bbox.to_query());
    let response = client
        .get(url.clone())
        .timeout(timeout)
        .send()
        .await
        .map_err(|e| format!("pulling {url}: {}", error_chain(&e)))?;
    let status = response.status();
    if !status.is_success() {
        return Err(format!(
            "pulling {url}: answered {status}: {}",
            body_excerpt(response).await
        ));
    }
    let bytes = response
        .bytes()
        .await
        .map_err(|e| format!("pulling {url}: {}", error_chain(&e)))?;
    let area: ObjectsInArea = serde_json::from_slice(&bytes)
        .map_err(|e| format!("pulling {url}: not a MapObjects answer: {e}"))?;
    if area.format != OBJECTS_FORMAT || area.version != VERSION {
        return Err(format!(
            "pulling {url}: format {:?} version {}, expected {OBJECTS_FORMAT:?} version {VERSION}",
            area.format, area.version
        ));
    }
    Ok((server.to_string(), area))
}

pub(crate) fn write_cache(path: &Path, server: &str, area: &ObjectsInArea) -> std::io::Result<()> {
    let cache = MapObjectsCache {
        format: CACHE_FORMAT.to_string(),
        version: VERSION,
        pulled_unix_ms: now_unix_ms(),
        server: server.to_string(),
        bbox: area.bbox,
        objects: area.objects.clone(),
    };
    let bytes = serde_json::to_vec(&cache).unwrap_or_default();
    durable::write_atomically(path, &bytes)
}

/// The answer when the pull failed with `failure`.
pub(crate) fn from_cache(path: &Path, bbox: Bbox, failure: String) -> PullReport {
    let unavailable = |reason: String| PullReport {
        pull: MapObjectsPull::Unavailable { reason },
        bbox,
        objects: Vec::new(),
        cache_error: None,
    };
    match read_cache(path) {
        Ok(Some(cache)) if cache.bbox.contains(&bbox) => {
            let age = Duration::from_millis(now_unix_ms().saturating_sub(cache.pulled_unix_ms));
            tracing::warn!("{failure}; using the cache, {} old", human(age));
            PullReport {
                pull: MapObjectsPull::Cached { age },
                bbox,
                objects: cache
                    .objects
                    .into_iter()
                    .filter(|o| bbox.contains_point(&o.position))
                    .collect(),
                cache_error: None,
            }
        }
        Ok(Some(cache)) => unavailable(format!(
            "{failure}; the cache at {} covers another area ({})",
            path.display(),
            cache.bbox.to_query()
        )),
        Ok(None) => unavailable(format!("{failure}; no cache at {}", path.display())),
        Err(e) => unavailable(format!("{failure}; the cache is unusable: {e}")),
    }
}
