//! Health colours and the per-component health record.
//!
//! Every component reports green, yellow or red with a reason; the health
//! aggregator serves the worst of them as the daemon's overall colour. The
//! vocabulary lives in the core so the executor's rules (lost link → yellow,
//! retries exhausted → red) are decided here, not in an actor.

use std::fmt;

use serde::{Deserialize, Serialize};

/// Green < Yellow < Red: the derived `Ord` makes the worst the greatest.
#[derive(
    Copy, Clone, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum HealthColor {
    #[default]
    Green,
    /// Working, with something the operator should know about.
    Yellow,
    /// Not working; needs attention.
    Red,
}

impl fmt::Display for HealthColor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            HealthColor::Green => "green",
            HealthColor::Yellow => "yellow",
            HealthColor::Red => "red",
        })
    }
}

/// The worst of `colors`; green when there are none.
pub fn worst(colors: impl IntoIterator<Item = HealthColor>) -> HealthColor {
    colors.into_iter().max().unwrap_or(HealthColor::Green)
}

/// The components that report health.
#[derive(Copy, Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Component {
    Executor,
    MavlinkLink,
    HealthAggregator,
    ScanController,
    MissionClient,
    TelemetryStream,
    OperatorBridge,
}

impl Component {
    pub const ALL: [Component; 7] = [
        Component::Executor,
        Component::MavlinkLink,
        Component::HealthAggregator,
        Component::ScanController,
        Component::MissionClient,
        Component::TelemetryStream,
        Component::OperatorBridge,
    ];

    /// The snake_case name used in `/health` JSON and metrics labels.
    pub fn name(self) -> &'static str {
        match self {
            Component::Executor => "executor",
            Component::MavlinkLink => "mavlink_link",
            Component::HealthAggregator => "health_aggregator",
            Component::ScanController => "scan_controller",
            Component::MissionClient => "mission_client",
            Component::TelemetryStream => "telemetry_stream",
            Component::OperatorBridge => "operator_bridge",
        }
    }
}

impl fmt::Display for Component {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One component's latest health report.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ComponentHealth {
    pub component: Component,
    pub color: HealthColor,
    /// Why the colour is not green (or a note when it is).
    pub reason: Option<String>,
}

impl ComponentHealth {
    pub fn green(component: Component) -> Self {
        ComponentHealth {
            component,
            color: HealthColor::Green,
            reason: None,
        }
    }

    pub fn yellow(component: Component, reason: impl Into<String>) -> Self {
        ComponentHealth {
            component,
            color: HealthColor::Yellow,
            reason: Some(reason.into()),
        }
    }

    pub fn red(component: Component, reason: impl Into<String>) -> Self {
        ComponentHealth {
            component,
            color: HealthColor::Red,
            reason: Some(reason.into()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worst_colour_wins_and_empty_is_green() {
        assert_eq!(worst([]), HealthColor::Green);
        assert_eq!(
            worst([HealthColor::Green, HealthColor::Yellow]),
            HealthColor::Yellow
        );
        assert_eq!(
            worst([HealthColor::Red, HealthColor::Yellow, HealthColor::Green]),
            HealthColor::Red
        );
    }

    #[test]
    fn serialises_in_snake_case() {
        let h = ComponentHealth::yellow(Component::MavlinkLink, "heartbeat 4 s old");
        assert_eq!(
            serde_json::to_string(&h).unwrap(),
            r#"{"component":"mavlink_link","color":"yellow","reason":"heartbeat 4 s old"}"#
        );
        for c in Component::ALL {
            assert_eq!(
                serde_json::to_string(&c).unwrap(),
                format!("\"{}\"", c.name())
            );
        }
    }
}
