//! Mission load from a file or an http(s) URL, and the last good mission.
//!
//! Whatever the source, the text goes through `mxd_core::mission`
//! (`import_plan` for a QGroundControl `.plan`, `parse_json` otherwise, both
//! running every `validate` check with the configured `MissionLimits`). A
//! mission that passes replaces `mission/last-good.json` atomically; one
//! that fails is refused with the validator's errors and leaves the last
//! good one as it was.

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use mxd_core::mission::{Mission, MissionErrors, MissionLimits, import_plan, parse_json, to_json};
use reqwest::Url;

use crate::durable;
use crate::http::{body_excerpt, error_chain};

/// Where a mission comes from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum MissionSource {
    File(PathBuf),
    Http(Url),
}

impl MissionSource {
    /// `http://…` and `https://…` are URLs, `file://…` and anything else a
    /// path.
    pub fn parse(text: &str) -> Result<MissionSource, String> {
        if text.starts_with("http://") || text.starts_with("https://") {
            Url::parse(text)
                .map(MissionSource::Http)
                .map_err(|e| format!("mission source {text:?}: {e}"))
        } else if let Some(path) = text.strip_prefix("file://") {
            Ok(MissionSource::File(PathBuf::from(path)))
        } else if text.is_empty() {
            Err("mission source is empty".to_string())
        } else {
            Ok(MissionSource::File(PathBuf::from(text)))
        }
    }

    /// The id a `.plan` (which has none) gets: the file name or the URL's
    /// last path segment, without extension.
    fn plan_id(&self) -> String {
        let name = match self {
            MissionSource::File(p) => p
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default(),
            MissionSource::Http(u) => u
                .path_segments()
                .and_then(|mut s| s.next_back().map(str::to_string))
                .unwrap_or_default(),
        };
        let name = name.strip_suffix(".plan").unwrap_or(&name).to_string();
        if name.is_empty() {
            "qgc-plan".to_string()
        } else {
            name
        }
    }

    fn says_plan(&self) -> bool {
        match self {
            MissionSource::File(p) => p.extension().is_some_and(|e| e == "plan"),
            MissionSource::Http(u) => {
                u.path().ends_with(".plan")
                    || u.query_pairs().any(|(k, v)| k == "format" && v == "plan")
            }
        }
    }
}

impl fmt::Display for MissionSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MissionSource::File(p) => write!(f, "{}", p.display()),
            MissionSource::Http(u) => write!(f, "{u}"),
        }
    }
}

/// Why a mission was not loaded. The last good mission is untouched.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum MissionLoadError {
    #[error("mission {from}: {reason}")]
    Fetch { from: String, reason: String },
    #[error("mission from {from} is not valid:\n{errors}")]
    Invalid { from: String, errors: MissionErrors },
    #[error("the last good mission {path}: {reason}")]
    LastGood { path: PathBuf, reason: String },
}

/// A mission that passed validation.
#[derive(Clone, Debug, PartialEq)]
pub struct LoadedMission {
    pub mission: Mission,
    /// Set if it could not be kept as the last good mission (it is valid
    /// and may still be flown).
    pub last_good_error: Option<String>,
}

pub(crate) async fn fetch_text(
    source: &MissionSource,
    client: &reqwest::Client,
    timeout: Duration,
) -> Result<String, MissionLoadError> {
    let fail = |reason: String| MissionLoadError::Fetch {
        from: source.to_string(),
        reason,
    };
    match source {
        MissionSource::File(path) => tokio::fs::read_to_string(path)
            .await
            .map_err(|e| fail(e.to_string())),
        MissionSource::Http(url) => {
            let response = client
                .get(url.clone())
                .timeout(timeout)
                .header(reqwest::header::ACCEPT, "application/json")
                .send()
                .await
                .map_err(|e| fail(error_chain(&e)))?;
            let status = response.status();
            if !status.is_success() {
                return Err(fail(format!(
                    "answered {status}: {}",
                    body_excerpt(response).await
                )));
            }
            response.text().await.map_err(|e| fail(error_chain(&e)))
        }
    }
}

/// Parses and validates `text` from `source`.
pub fn parse_mission(
    source: &MissionSource,
    text: &str,
    limits: &MissionLimits,
) -> Result<Mission, MissionLoadError> {
    let is_plan = source.says_plan()
        || serde_json::from_str::<serde_json::Value>(text)
            .is_ok_and(|v| v.get("fileType").is_some());
    let parsed = if is_plan {
        import_plan(text, &source.plan_id(), limits)
    } else {
        parse_json(text, limits)
    };
    parsed.map_err(|errors| MissionLoadError::Invalid {
        from: source.to_string(),
        errors,
    })
}

pub(crate) fn store_last_good(path: &Path, mission: &Mission) -> std::io::Result<()> {
    durable::write_atomically(path, to_json(mission).as_bytes())
}

/// `Err(why)` when the last good mission is there but is not JSON any
/// more (a file damaged on disk). JSON that no longer validates, as after
/// a change of limits, is left for [`read_last_good`] to report.
pub(crate) fn check_last_good(path: &Path) -> Result<(), String> {
    let Ok(bytes) = std::fs::read(path) else {
        return Ok(());
    };
    serde_json::from_slice::<serde_json::Value>(&bytes)
        .map(|_| ())
        .map_err(|e| format!("not a mission file: {e}"))
}

pub(crate) fn read_last_good(
    path: &Path,
    limits: &MissionLimits,
) -> Result<Option<Mission>, MissionLoadError> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => {
            return Err(MissionLoadError::LastGood {
                path: path.to_path_buf(),
                reason: e.to_string(),
            });
        }
    };
    parse_json(&text, limits)
        .map(Some)
        .map_err(|errors| MissionLoadError::LastGood {
            path: path.to_path_buf(),
            reason: format!("no longer valid:\n{errors}"),
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sources_parse_by_scheme() {
        assert!(matches!(
            MissionSource::parse("https://ground/missions/a").unwrap(),
            MissionSource::Http(_)
        ));
        assert_eq!(
            MissionSource::parse("file:///etc/m.plan").unwrap(),
            MissionSource::File("/etc/m.plan".into())
        );
        assert!(MissionSource::parse("").is_err());
        let plan = MissionSource::parse("http://g/missions/north?format=plan").unwrap();
        assert!(plan.says_plan());
        assert_eq!(plan.plan_id(), "north");
    }
}
