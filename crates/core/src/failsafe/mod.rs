//! The failsafe ladders and how their requests combine.
//!
//! Three ladders watch the flight: the operator lost-link ladder (F10), the
//! battery ladder and the geofence monitor. Each turns its input and the
//! current time into a [`FailsafeAction`]; [`Failsafes`] combines them. The
//! shape follows PX4's commander failsafe framework: time is an argument,
//! actions form an ordered scale and the most severe request always wins, so
//! a lost link cannot talk a low battery out of landing.
//!
//! # Latching
//!
//! RTL and Land latch for the rest of the flight, until
//! [`Failsafes::reset_for_new_flight`]: once a ladder has asked for them, the
//! combined action never drops below them again, even if the cause clears
//! (the battery reads higher after a sag, the link comes back, the vehicle
//! drifts back inside the fence). Warn and Hold do not latch; they last as
//! long as their cause. A latched action can still be raised (RTL to Land),
//! never lowered. Nothing here issues commands: the executor turns a
//! decision that [escalated](FailsafeDecision::escalated) into the matching
//! MAVLink command, and [`recovery`] watches what the autopilot does with
//! it: obeyed, refused, taken over by someone else, or getting worse.

pub mod battery;
pub mod geofence_monitor;
pub mod lost_link;
pub mod recovery;

pub use battery::{
    BatteryConfig, BatteryConfigError, BatteryLadder, BatteryOverride, OverrideRejected,
};
pub use geofence_monitor::{GEOFENCE_HISTORY_LEN, GeofenceMonitor, GeofenceViolation};
pub use lost_link::{LinkRung, LostLinkConfig, LostLinkConfigError, LostLinkLadder};
pub use recovery::{Recovery, RecoveryConfig, RecoveryConfigError, RecoveryLimits, Verdict};

use std::fmt;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::geofence::{FenceBreach, FenceSet};
use crate::position::LatLon;
use crate::time::MonoTime;

/// What a failsafe asks the vehicle to do, from least to most severe. The
/// derived `Ord` is the rule: when two requests meet, the greater wins.
#[derive(
    Copy, Clone, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum FailsafeAction {
    #[default]
    None,
    /// Tell the operator; the flight goes on.
    Warn,
    /// Return to the launch / return point.
    Rtl,
    /// Land where the vehicle is.
    Land,
}

impl FailsafeAction {
    /// Whether this action, once asked for, holds for the rest of the flight.
    pub fn latches(self) -> bool {
        self >= FailsafeAction::Rtl
    }
}

impl fmt::Display for FailsafeAction {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            FailsafeAction::None => "none",
            FailsafeAction::Warn => "warn",
            FailsafeAction::Rtl => "RTL",
            FailsafeAction::Land => "land",
        })
    }
}

/// The most severe of `actions`; `None` for none at all.
pub fn most_severe(actions: impl IntoIterator<Item = FailsafeAction>) -> FailsafeAction {
    actions.into_iter().max().unwrap_or(FailsafeAction::None)
}

/// Which ladder asked for an action, for alerts and metrics.
#[derive(Clone, Debug, PartialEq)]
pub enum FailsafeCause {
    OperatorLinkDegraded,
    OperatorLinkLost,
    OperatorLinkLostInFollow,
    /// At or below the RTL threshold (or an override's floor).
    BatteryLow,
    /// At or below the hard floor.
    BatteryCritical,
    GeofenceBreach(FenceBreach),
}

impl FailsafeCause {
    /// A stable snake_case name for metrics labels and log fields.
    pub fn name(&self) -> &'static str {
        match self {
            FailsafeCause::OperatorLinkDegraded => "operator_link_degraded",
            FailsafeCause::OperatorLinkLost => "operator_link_lost",
            FailsafeCause::OperatorLinkLostInFollow => "operator_link_lost_in_follow",
            FailsafeCause::BatteryLow => "battery_low",
            FailsafeCause::BatteryCritical => "battery_critical",
            FailsafeCause::GeofenceBreach(_) => "geofence_breach",
        }
    }
}

impl fmt::Display for FailsafeCause {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FailsafeCause::OperatorLinkDegraded => f.write_str("operator link degraded"),
            FailsafeCause::OperatorLinkLost => f.write_str("operator link lost"),
            FailsafeCause::OperatorLinkLostInFollow => {
                f.write_str("operator link lost during target-follow")
            }
            FailsafeCause::BatteryLow => f.write_str("battery low"),
            FailsafeCause::BatteryCritical => f.write_str("battery critical"),
            FailsafeCause::GeofenceBreach(b) => write!(f, "geofence breach: {b}"),
        }
    }
}

/// The combined answer of all ladders at one instant.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FailsafeDecision {
    /// The most severe action asked for now or latched earlier.
    pub action: FailsafeAction,
    /// Every cause asking for more than `None` now, in ladder order
    /// (link, battery, geofence), plus any cause whose RTL or Land is
    /// latched although it has since cleared.
    pub causes: Vec<FailsafeCause>,
    /// True exactly on the update where `action` became more severe than
    /// the previous update's: the moment to command it.
    pub escalated: bool,
    /// True on the update where a cause asking for RTL or Land appeared
    /// that the previous update did not have (a breach during a battery
    /// RTL): a moment to make sure the command already sent has taken.
    pub new_cause: bool,
}

/// The failsafe section of the configuration.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FailsafeConfig {
    pub lost_link: LostLinkConfig,
    pub battery: BatteryConfig,
}

/// What is wrong with a [`FailsafeConfig`].
#[derive(Clone, Debug, PartialEq, Error)]
pub enum FailsafeConfigError {
    #[error(transparent)]
    LostLink(#[from] LostLinkConfigError),
    #[error(transparent)]
    Battery(#[from] BatteryConfigError),
}

impl FailsafeConfig {
    pub fn validate(&self) -> Result<(), FailsafeConfigError> {
        self.lost_link.validate()?;
        self.battery.validate()?;
        Ok(())
    }
}

/// One tick's worth of vehicle state for the ladders. Operator heartbeats
/// and target-follow changes are events of their own
/// ([`Failsafes::operator_heartbeat`], [`Failsafes::set_target_follow`]).
#[derive(Clone, Copy, Debug)]
pub struct FailsafeInputs<'a> {
    /// SYS_STATUS battery remaining; `None` when not reported.
    pub battery_remaining_pct: Option<f64>,
    /// The vehicle's latest position; `None` when not known.
    pub position: Option<LatLon>,
    /// The active mission's fences.
    pub fences: &'a FenceSet,
}

/// The three ladders and the latch over them. See the module documentation.
#[derive(Clone, Debug, PartialEq)]
pub struct Failsafes {
    lost_link: LostLinkLadder,
    battery: BatteryLadder,
    geofence: GeofenceMonitor,
    /// The most severe latching action each ladder asked for this flight,
    /// with the cause at the moment it was asked. The battery ladder latches
    /// itself.
    link_latch: Option<(FailsafeAction, FailsafeCause)>,
    geofence_latch: Option<(FailsafeAction, FailsafeCause)>,
    last: FailsafeDecision,
}

fn latch(
    slot: &mut Option<(FailsafeAction, FailsafeCause)>,
    action: FailsafeAction,
    cause: Option<FailsafeCause>,
) {
    let Some(cause) = cause else { return };
    if action.latches() && slot.as_ref().is_none_or(|(held, _)| action > *held) {
        *slot = Some((action, cause));
    }
}

fn same_kind(a: &FailsafeCause, b: &FailsafeCause) -> bool {
    std::mem::discriminant(a) == std::mem::discriminant(b)
}

impl Failsafes {
    /// `now` starts the lost-link count as if a heartbeat had just arrived.
    pub fn new(cfg: FailsafeConfig, now: MonoTime) -> Self {
        Failsafes {
            lost_link: LostLinkLadder::new(cfg.lost_link, now),
            battery: BatteryLadder::new(cfg.battery),
            geofence: GeofenceMonitor::new(),
            link_latch: None,
            geofence_latch: None,
            last: FailsafeDecision::default(),
        }
    }

    pub fn operator_heartbeat(&mut self, now: MonoTime) {
        self.lost_link.heartbeat(now);
    }

    pub fn set_target_follow(&mut self, following: bool, now: MonoTime) {
        self.lost_link.set_target_follow(following, now);
    }

    /// Apply a battery override built from a verified signed command. See
    /// [`BatteryOverride`] for what it grants and [`BatteryLadder::apply_override`]
    /// for when it is refused; it never lowers a latched action.
    pub fn apply_battery_override(&mut self, o: BatteryOverride) -> Result<(), OverrideRejected> {
        self.battery.apply_override(o)
    }

    /// Run every ladder at `now` and combine them.
    pub fn update(&mut self, inputs: &FailsafeInputs<'_>, now: MonoTime) -> FailsafeDecision {
        self.lost_link.update(now);
        let link_action = self.lost_link.action();
        let link_cause = match self.lost_link.rung() {
            LinkRung::LinkOk => None,
            LinkRung::LinkDegraded => Some(FailsafeCause::OperatorLinkDegraded),
            LinkRung::LinkLost => Some(FailsafeCause::OperatorLinkLost),
            LinkRung::LinkLostInFollow => Some(FailsafeCause::OperatorLinkLostInFollow),
        };
        latch(&mut self.link_latch, link_action, link_cause.clone());

        let battery_action = self.battery.update(inputs.battery_remaining_pct, now);
        let battery_cause = match battery_action {
            FailsafeAction::Land => Some(FailsafeCause::BatteryCritical),
            FailsafeAction::Rtl => Some(FailsafeCause::BatteryLow),
            _ => None,
        };

        let geofence_action = self.geofence.update(inputs.fences, inputs.position, now);
        let geofence_cause = self
            .geofence
            .current_breach()
            .cloned()
            .map(FailsafeCause::GeofenceBreach);
        latch(
            &mut self.geofence_latch,
            geofence_action,
            geofence_cause.clone(),
        );

        let action = most_severe([
            link_action,
            self.link_latch
                .as_ref()
                .map_or(FailsafeAction::None, |(a, _)| *a),
            battery_action,
            geofence_action,
            self.geofence_latch
                .as_ref()
                .map_or(FailsafeAction::None, |(a, _)| *a),
        ]);

        let new_cause = [
            (link_action, &link_cause),
            (battery_action, &battery_cause),
            (geofence_action, &geofence_cause),
        ]
        .iter()
        .any(|(action, cause)| {
            *action >= FailsafeAction::Rtl
                && cause
                    .as_ref()
                    .is_some_and(|c| !self.last.causes.iter().any(|l| same_kind(l, c)))
        });
        let mut causes = Vec::new();
        for (current, latched) in [
            (link_cause, self.link_latch.as_ref()),
            (battery_cause, None),
            (geofence_cause, self.geofence_latch.as_ref()),
        ] {
            let current_kind = current.clone();
            causes.extend(current);
            if let Some((_, latched)) = latched
                && current_kind.as_ref().is_none_or(|c| !same_kind(c, latched))
            {
                causes.push(latched.clone());
            }
        }

        let decision = FailsafeDecision {
            action,
            causes,
            escalated: action > self.last.action,
            new_cause,
        };
        self.last = decision.clone();
        decision
    }

    /// The decision of the latest update.
    pub fn last_decision(&self) -> &FailsafeDecision {
        &self.last
    }

    /// The latched part of the decision: the most severe RTL or Land asked
    /// for this flight, or `None`.
    pub fn latched(&self) -> FailsafeAction {
        most_severe(
            [
                self.link_latch.as_ref().map(|(a, _)| *a),
                self.geofence_latch.as_ref().map(|(a, _)| *a),
            ]
            .into_iter()
            .flatten()
            .chain([self.battery.action()].into_iter().filter(|a| a.latches())),
        )
    }

    pub fn lost_link(&self) -> &LostLinkLadder {
        &self.lost_link
    }

    pub fn battery(&self) -> &BatteryLadder {
        &self.battery
    }

    pub fn geofence(&self) -> &GeofenceMonitor {
        &self.geofence
    }

    /// A new flight begins: drop every latch, the battery timers and any
    /// battery override, and the current geofence breach. The lost-link
    /// ladder keeps counting (the link's state is real, not per flight) and
    /// the geofence violation count and history survive as diagnostics.
    pub fn reset_for_new_flight(&mut self) {
        self.link_latch = None;
        self.geofence_latch = None;
        self.battery.reset_for_new_flight();
        self.geofence.reset_for_new_flight();
        self.last = FailsafeDecision::default();
    }
}
