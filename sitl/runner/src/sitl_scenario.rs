//! The target scenario file of `mxd-sitl daemon --scenario` (what `just sitl
//! --scenario NAME` flies): the targets a scripted detector sees, and what
//! the scripted operator decides about each one.
//!
//! A scenario is data only; `crate::sitl_targets` plays it. Times in it are
//! the simulated vehicle's (sim seconds from the moment the executor enters
//! FLY_MISSION), so a scenario reads the same at any speed-up; the `[scan]`
//! rules go to the daemon unchanged and are the daemon's own (wall) time.
//! A bad file is refused before anything starts, with the file and the
//! field named.

use std::path::{Path, PathBuf};
use std::time::Duration;

use mxd_core::scan::ScanConfig;
use mxd_sitl::detector::{DetectorSpec, TargetScript};
use serde::Deserialize;

/// One scenario file.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TargetScenario {
    /// One line for the run's output.
    pub description: String,
    /// Another mission than the SITL configuration's (relative to the
    /// repository root).
    #[serde(default)]
    pub mission: Option<PathBuf>,
    #[serde(default)]
    pub detector: DetectorSpec,
    /// The daemon's `[scan.rules]` for this flight.
    #[serde(default)]
    pub scan: ScanConfig,
    #[serde(rename = "target")]
    pub targets: Vec<TargetScript>,
    /// What the operator does when a target's candidate is shown.
    #[serde(default, rename = "decision")]
    pub decisions: Vec<DecisionScript>,
}

/// The operator's answer to the candidate of one target.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DecisionScript {
    pub track_id: u64,
    pub action: DecisionAction,
    /// Follow only: send Release this long (sim time) after the follow was
    /// accepted. Without it the follow must end by the target being lost
    /// (the target needs a `gone_after`).
    #[serde(default, with = "humantime_serde")]
    pub release_after: Option<Duration>,
}

#[derive(Copy, Clone, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum DecisionAction {
    /// Confirm: a middle waypoint over the target, then the rest of the route.
    Confirm,
    /// Target-follow, ended by Release or by the target being lost.
    Follow,
    /// Reject: nothing moves, and it is not in the post-flight diff.
    Reject,
}

impl DecisionAction {
    pub fn as_str(self) -> &'static str {
        match self {
            DecisionAction::Confirm => "confirm",
            DecisionAction::Follow => "follow",
            DecisionAction::Reject => "reject",
        }
    }
}

/// Why a scenario file was refused.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("reading scenario {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("scenario {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("scenario {path}: {field}: {reason}")]
    Invalid {
        path: PathBuf,
        field: String,
        reason: String,
    },
    #[error(
        "no scenario {name:?}: neither a file nor {looked}; the scenarios are {known}",
        looked = .looked.display()
    )]
    NotFound {
        name: String,
        looked: PathBuf,
        known: String,
    },
}

/// The folder of the named scenarios, under the repository root.
pub const SCENARIO_DIR: &str = "sitl/targets";

/// `NAME` (`sitl/targets/NAME.toml`) or a path to a file.
pub fn resolve(root: &Path, name_or_path: &str) -> Result<PathBuf, ScenarioError> {
    let as_path = PathBuf::from(name_or_path);
    if as_path.is_file() {
        return Ok(as_path);
    }
    let named = root.join(SCENARIO_DIR).join(format!("{name_or_path}.toml"));
    if named.is_file() {
        return Ok(named);
    }
    Err(ScenarioError::NotFound {
        name: name_or_path.to_string(),
        looked: named,
        known: "target-follow, inspect-target, console".to_string(),
    })
}

/// Reads and checks one scenario file.
pub fn load(path: &Path) -> Result<TargetScenario, ScenarioError> {
    let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse(path, &text)
}

/// Parses and checks scenario text; `path` only names it in errors.
pub fn parse(path: &Path, text: &str) -> Result<TargetScenario, ScenarioError> {
    let scenario: TargetScenario = toml::from_str(text).map_err(|e| ScenarioError::Parse {
        path: path.to_path_buf(),
        message: e.to_string().trim_end().to_string(),
    })?;
    let invalid = |field: String, reason: String| ScenarioError::Invalid {
        path: path.to_path_buf(),
        field,
        reason,
    };
    let spec = scenario.detector;
    if !(spec.range_m.is_finite() && spec.range_m > 0.0) {
        return Err(invalid(
            "detector.range_m".into(),
            format!("{} is not a positive distance", spec.range_m),
        ));
    }
    if !(spec.rate_hz.is_finite() && spec.rate_hz > 0.0 && spec.rate_hz <= 50.0) {
        return Err(invalid(
            "detector.rate_hz".into(),
            format!("{} is not between 0 and 50", spec.rate_hz),
        ));
    }
    if scenario.targets.is_empty() {
        return Err(invalid(
            "target".into(),
            "a scenario needs at least one [[target]]".into(),
        ));
    }
    for (i, t) in scenario.targets.iter().enumerate() {
        let field = |name: &str| format!("target[{i}].{name}");
        if scenario.targets[..i]
            .iter()
            .any(|o| o.track_id == t.track_id)
        {
            return Err(invalid(
                field("track_id"),
                format!("{} is used by an earlier target", t.track_id),
            ));
        }
        let numbers = [
            ("north_m", t.north_m),
            ("east_m", t.east_m),
            ("velocity_north_m_s", t.velocity_north_m_s),
            ("velocity_east_m_s", t.velocity_east_m_s),
        ];
        if let Some((name, v)) = numbers.iter().find(|(_, v)| !v.is_finite()) {
            return Err(invalid(field(name), format!("{v} is not a number")));
        }
        if !(0.0..=1.0).contains(&t.confidence) {
            return Err(invalid(
                field("confidence"),
                format!("{} is not between 0 and 1", t.confidence),
            ));
        }
        if t.class.is_empty() || t.class.len() > 64 {
            return Err(invalid(
                field("class"),
                "must be 1 to 64 characters (the detection feed's limit)".into(),
            ));
        }
        if let Some(gone) = t.gone_after
            && gone <= t.appears_after
        {
            return Err(invalid(
                field("gone_after"),
                format!(
                    "{} is not after appears_after ({})",
                    humantime::format_duration(gone),
                    humantime::format_duration(t.appears_after)
                ),
            ));
        }
    }
    let mut follows = 0;
    for (i, d) in scenario.decisions.iter().enumerate() {
        let field = |name: &str| format!("decision[{i}].{name}");
        let Some(target) = scenario.targets.iter().find(|t| t.track_id == d.track_id) else {
            return Err(invalid(
                field("track_id"),
                format!("no [[target]] has track_id {}", d.track_id),
            ));
        };
        if scenario.decisions[..i]
            .iter()
            .any(|o| o.track_id == d.track_id)
        {
            return Err(invalid(
                field("track_id"),
                format!("track {} already has a decision", d.track_id),
            ));
        }
        match (d.action, d.release_after) {
            (DecisionAction::Follow, None) if target.gone_after.is_none() => {
                return Err(invalid(
                    field("release_after"),
                    format!(
                        "a follow needs release_after, or target {} needs gone_after to be lost",
                        d.track_id
                    ),
                ));
            }
            (DecisionAction::Confirm | DecisionAction::Reject, Some(_)) => {
                return Err(invalid(
                    field("release_after"),
                    format!("only a follow is released, not a {}", d.action.as_str()),
                ));
            }
            _ => {}
        }
        if d.action == DecisionAction::Follow {
            follows += 1;
        }
    }
    if follows > 1 {
        return Err(invalid(
            "decision".into(),
            "at most one follow: the daemon follows one target at a time".into(),
        ));
    }
    Ok(scenario)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse_text(text: &str) -> Result<TargetScenario, ScenarioError> {
        parse(Path::new("sitl/targets/x.toml"), text)
    }

    const GOOD: &str = r#"
description = "one moving target, followed"
[detector]
range_m = 120.0
[scan]
follow_update_interval = "200ms"
[[target]]
track_id = 3
class = "vehicle"
north_m = 100.0
east_m = 150.0
velocity_east_m_s = 2.0
gone_after = "60s"
[[decision]]
track_id = 3
action = "follow"
release_after = "20s"
"#;

    #[test]
    fn a_scenario_names_targets_decisions_and_the_daemons_scan_rules() {
        let s = parse_text(GOOD).unwrap();
        assert_eq!(s.detector.range_m, 120.0);
        assert_eq!(s.detector.rate_hz, DetectorSpec::default().rate_hz);
        assert_eq!(s.scan.follow_update_interval, Duration::from_millis(200));
        assert_eq!(s.targets[0].gone_after, Some(Duration::from_secs(60)));
        assert_eq!(s.decisions[0].action, DecisionAction::Follow);
        assert_eq!(s.decisions[0].release_after, Some(Duration::from_secs(20)));
    }

    #[test]
    fn errors_name_the_file_and_the_field() {
        let unknown = parse_text(&GOOD.replace("range_m", "range")).unwrap_err();
        let text = unknown.to_string();
        assert!(text.contains("sitl/targets/x.toml"), "{text}");
        assert!(text.contains("range"), "{text}");

        let bad_duration =
            parse_text(&GOOD.replace("release_after = \"20s\"", "release_after = \"soon\""))
                .unwrap_err()
                .to_string();
        assert!(bad_duration.contains("release_after"), "{bad_duration}");

        let no_target = parse_text(&GOOD.replace("track_id = 3\naction", "track_id = 4\naction"))
            .unwrap_err()
            .to_string();
        assert!(
            no_target.contains("decision[0].track_id") && no_target.contains("4"),
            "{no_target}"
        );

        let never_ends = parse_text(
            &GOOD
                .replace("release_after = \"20s\"", "")
                .replace("gone_after = \"60s\"", ""),
        )
        .unwrap_err()
        .to_string();
        assert!(
            never_ends.contains("decision[0].release_after"),
            "{never_ends}"
        );

        let bad_action = parse_text(&GOOD.replace("\"follow\"", "\"circle\""))
            .unwrap_err()
            .to_string();
        assert!(bad_action.contains("circle"), "{bad_action}");
    }

    #[test]
    fn the_checked_in_scenarios_parse() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        for name in ["target-follow", "inspect-target"] {
            let path = resolve(&root, name).unwrap();
            load(&path).unwrap_or_else(|e| panic!("{e}"));
        }
        let missing = resolve(&root, "nope").unwrap_err().to_string();
        assert!(missing.contains("target-follow"), "{missing}");
    }
}
