//! Health colours, the per-component health record, and how the health
//! aggregator combines them.
//!
//! Every component reports green, yellow or red with a reason, when it
//! changes and periodically; the aggregator serves the worst of them as the
//! daemon's overall colour. A component that stops reporting is not
//! trusted: yellow once its report is older than its deadline, red once it
//! is older than two ([`HealthAggregate`]). The vocabulary and that rule
//! live in the core so they are decided here, with time passed in, not in
//! an actor.

use std::collections::BTreeMap;
use std::fmt;
use std::time::Duration;

use crate::time::MonoTime;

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

/// One component's place in the aggregate.
#[derive(Clone, Debug, PartialEq, Eq)]
struct Tracked {
    deadline: Duration,
    /// When reports were first expected (the aggregate's start).
    expected_since: MonoTime,
    last: Option<(ComponentHealth, MonoTime)>,
    /// Set when its supervisor gave up on it: red whatever it said last.
    pinned: Option<String>,
}

/// The daemon's health as the aggregator computes it: each expected
/// component's latest report, aged against its deadline.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct HealthAggregate {
    components: BTreeMap<Component, Tracked>,
}

/// The overall colour and every component's effective health.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct AggregateHealth {
    pub overall: HealthColor,
    pub components: Vec<ComponentHealth>,
}

impl AggregateHealth {
    pub fn get(&self, component: Component) -> Option<&ComponentHealth> {
        self.components.iter().find(|h| h.component == component)
    }
}

impl HealthAggregate {
    /// Expects a report from each component within its deadline, from `now`.
    pub fn new(expected: &[(Component, Duration)], now: MonoTime) -> HealthAggregate {
        HealthAggregate {
            components: expected
                .iter()
                .map(|(c, deadline)| {
                    (
                        *c,
                        Tracked {
                            deadline: *deadline,
                            expected_since: now,
                            last: None,
                            pinned: None,
                        },
                    )
                })
                .collect(),
        }
    }

    /// A component's report; one not expected is ignored (and says so).
    pub fn report(&mut self, health: ComponentHealth, now: MonoTime) -> bool {
        match self.components.get_mut(&health.component) {
            Some(t) => {
                t.last = Some((health, now));
                true
            }
            None => false,
        }
    }

    /// The component's supervisor gave up on it: red from now on.
    pub fn pin_red(&mut self, component: Component, reason: impl Into<String>) {
        if let Some(t) = self.components.get_mut(&component) {
            t.pinned = Some(reason.into());
        }
    }

    /// When the component last reported.
    pub fn last_report(&self, component: Component) -> Option<MonoTime> {
        self.components
            .get(&component)
            .and_then(|t| t.last.as_ref().map(|(_, at)| *at))
    }

    /// Every expected component's effective health at `now`, and the worst.
    pub fn evaluate(&self, now: MonoTime) -> AggregateHealth {
        let components: Vec<ComponentHealth> = self
            .components
            .iter()
            .map(|(c, t)| effective(*c, t, now))
            .collect();
        AggregateHealth {
            overall: worst(components.iter().map(|h| h.color)),
            components,
        }
    }
}

/// A report aged against its deadline: yellow after one, red after two,
/// never better than what the component said; a pin is red.
fn effective(component: Component, t: &Tracked, now: MonoTime) -> ComponentHealth {
    if let Some(reason) = &t.pinned {
        return ComponentHealth::red(component, reason.clone());
    }
    let since = t.last.as_ref().map_or(t.expected_since, |(_, at)| *at);
    let age = now.saturating_since(since);
    let stale = if age > t.deadline.saturating_mul(2) {
        Some(HealthColor::Red)
    } else if age > t.deadline {
        Some(HealthColor::Yellow)
    } else {
        None
    };
    match (&t.last, stale) {
        (Some((h, _)), None) => h.clone(),
        (Some((h, _)), Some(color)) => ComponentHealth {
            component,
            color: color.max(h.color),
            reason: Some(format!(
                "no report for {} ms (deadline {} ms); last: {} {}",
                age.as_millis(),
                t.deadline.as_millis(),
                h.color,
                h.reason.as_deref().unwrap_or("")
            )),
        },
        (None, stale) => ComponentHealth {
            component,
            color: stale.unwrap_or(HealthColor::Yellow),
            reason: Some(format!("no report yet after {} ms", age.as_millis())),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(ms: u64) -> MonoTime {
        MonoTime::from_ms(ms)
    }

    #[test]
    fn a_silent_reporter_turns_yellow_after_one_deadline_and_red_after_two() {
        let d = Duration::from_secs(3);
        let mut agg = HealthAggregate::new(
            &[(Component::MavlinkLink, d), (Component::Executor, d)],
            at(0),
        );
        agg.report(ComponentHealth::green(Component::MavlinkLink), at(100));
        agg.report(ComponentHealth::green(Component::Executor), at(100));
        assert_eq!(agg.evaluate(at(3_100)).overall, HealthColor::Green);
        let h = agg.evaluate(at(3_101));
        assert_eq!(h.overall, HealthColor::Yellow);
        assert!(
            h.get(Component::MavlinkLink)
                .unwrap()
                .reason
                .as_ref()
                .unwrap()
                .contains("no report for 3001 ms"),
            "{h:?}"
        );
        agg.report(ComponentHealth::green(Component::Executor), at(6_000));
        let h = agg.evaluate(at(6_101));
        assert_eq!(
            h.get(Component::MavlinkLink).unwrap().color,
            HealthColor::Red
        );
        assert_eq!(
            h.get(Component::Executor).unwrap().color,
            HealthColor::Green
        );
        assert_eq!(h.overall, HealthColor::Red);
        agg.report(ComponentHealth::green(Component::MavlinkLink), at(6_200));
        assert_eq!(agg.evaluate(at(6_200)).overall, HealthColor::Green);
    }

    #[test]
    fn staleness_never_improves_a_colour_and_a_pin_is_red_for_good() {
        let d = Duration::from_secs(1);
        let mut agg = HealthAggregate::new(&[(Component::OperatorBridge, d)], at(0));
        assert_eq!(
            agg.evaluate(at(0)).overall,
            HealthColor::Yellow,
            "no report yet"
        );
        agg.report(
            ComponentHealth::red(Component::OperatorBridge, "down"),
            at(10),
        );
        assert_eq!(agg.evaluate(at(1_500)).overall, HealthColor::Red);
        agg.pin_red(Component::OperatorBridge, "escalated");
        agg.report(ComponentHealth::green(Component::OperatorBridge), at(2_000));
        let h = agg.evaluate(at(2_000));
        assert_eq!(h.overall, HealthColor::Red);
        assert_eq!(h.components[0].reason.as_deref(), Some("escalated"));
        assert!(!agg.report(ComponentHealth::green(Component::ScanController), at(1)));
    }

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
