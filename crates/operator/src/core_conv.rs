//! Conversions between the operator link and `mxd-core`'s executor types,
//! the only place the two meet.
//!
//! The core's command and audit types are about to gain a command id.
//! These conversions go through the core types' serde form instead of
//! struct literals, so they compile and work both before and after: an
//! `id` field is filled with the command's counter when the core has one,
//! and read back when present.

use mxd_core::bit::BitReport;
use mxd_core::executor::{
    AlertSeverity, AuditRecord as CoreAuditRecord, FlightState, Notice, OperatorAction,
    OperatorCommand,
};
use mxd_core::health::ComponentHealth;
use mxd_core::mission::{FenceShape, Mission, MissionPlan, PlanItem};
use mxd_core::position::Location;
use mxd_core::telemetry::Telemetry;
use serde::Serialize;
use serde_json::{Value, json};
use thiserror::Error;

use crate::command::{Action, CommandId};
use crate::events::{
    BitLine, OutboundEvent, PlanFence, PlanGeometry, PlanPoint, Severity, TelemetryOverlay,
};
use crate::keys::hex_encode;
use crate::server::ExecutorDecision;
use crate::verify::VerifiedCommand;
use sha2::{Digest, Sha256};

/// A conversion the core cannot take yet, or a core value we cannot read.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum ConversionError {
    #[error("the executor has no equivalent of {0:?} yet")]
    NotInCore(&'static str),
    #[error("unexpected core value: {0}")]
    Unexpected(String),
}

/// The serde name of a core enum value, e.g. `"geofence_breach"`.
fn serde_name<T: Serialize>(value: &T) -> String {
    match serde_json::to_value(value) {
        Ok(Value::String(s)) => s,
        Ok(other) => other.to_string(),
        Err(e) => format!("<{e}>"),
    }
}

/// Our action as the core's, when it has one.
pub fn core_action(action: &Action) -> Result<OperatorAction, ConversionError> {
    Ok(match action {
        Action::Launch { .. } => OperatorAction::Launch,
        Action::AcknowledgeDegradedBit { .. } => OperatorAction::AcknowledgeDegraded,
        Action::OverrideBattery { floor_pct } => OperatorAction::OverrideBattery {
            floor_pct: *floor_pct,
        },
        Action::Abort => OperatorAction::Abort,
        Action::Rtl => OperatorAction::ReturnToLaunch,
        other => return Err(ConversionError::NotInCore(other.name())),
    })
}

/// The core's action as ours. The core does not keep what a launch or an
/// acknowledgement was bound to (the bridge checked it), so those come back
/// with an empty binding: match them by [`Action::name`].
pub fn action_from_core(action: &OperatorAction) -> Action {
    match action {
        OperatorAction::Launch => Action::Launch {
            mission_sha256: String::new(),
        },
        OperatorAction::AcknowledgeDegraded => Action::AcknowledgeDegradedBit {
            bit_report_id: String::new(),
        },
        OperatorAction::OverrideBattery { floor_pct } => Action::OverrideBattery {
            floor_pct: *floor_pct,
        },
        OperatorAction::Abort => Action::Abort,
        OperatorAction::ReturnToLaunch => Action::Rtl,
    }
}

impl TryFrom<&VerifiedCommand> for OperatorCommand {
    type Error = ConversionError;

    /// The counter becomes the core's `id` once it has one.
    fn try_from(command: &VerifiedCommand) -> Result<Self, Self::Error> {
        let action = core_action(command.action())?;
        serde_json::from_value(json!({
            "id": command.counter(),
            "operator_id": command.operator_id(),
            "rationale": command.rationale(),
            "action": action,
        }))
        .map_err(|e| ConversionError::Unexpected(e.to_string()))
    }
}

impl TryFrom<&CoreAuditRecord> for ExecutorDecision {
    type Error = ConversionError;

    /// The record's `id`, when the core has one, is the command's counter.
    fn try_from(record: &CoreAuditRecord) -> Result<Self, Self::Error> {
        let value =
            serde_json::to_value(record).map_err(|e| ConversionError::Unexpected(e.to_string()))?;
        let command_id = value
            .get("id")
            .and_then(Value::as_u64)
            .map(|counter| CommandId {
                operator_id: record.operator_id.clone(),
                counter,
            });
        Ok(ExecutorDecision {
            command_id,
            operator_id: record.operator_id.clone(),
            action: Some(action_from_core(&record.command)),
            accepted: record.accepted,
            reason: record.reason.clone(),
        })
    }
}

fn severity(s: AlertSeverity) -> Severity {
    match s {
        AlertSeverity::Info => Severity::Info,
        AlertSeverity::Warning => Severity::Warning,
        AlertSeverity::Critical => Severity::Critical,
    }
}

/// The operator-facing event for an executor notice, if it is one
/// (state changes, alerts, the executor's health). `Audit` goes to
/// [`OperatorHandle::audit`](crate::server::OperatorHandle::audit) instead.
pub fn event_from_notice(notice: &Notice) -> Option<OutboundEvent> {
    Some(match notice {
        Notice::StateChanged { from, to, .. } => OutboundEvent::StateChanged {
            from: from.as_str().into(),
            to: to.as_str().into(),
        },
        Notice::Alert(alert) => OutboundEvent::Alert {
            severity: severity(alert.severity),
            alert: serde_name(&alert.kind),
            message: alert.message.clone(),
        },
        Notice::HealthChanged { color, reason } => OutboundEvent::HealthChanged {
            component: "executor".into(),
            color: serde_name(color),
            reason: reason.clone(),
        },
        _ => return None,
    })
}

/// A BIT report as an event, with the mission it judged and its id: the
/// first 16 hex digits of SHA-256 over `salt` (the bridge's: vehicle and
/// start time, so two flights never share an id), NUL and the report's
/// lines, so an acknowledgement names exactly this report.
pub fn bit_report_event(report: &BitReport, mission_sha256: &str, salt: &str) -> OutboundEvent {
    let lines: Vec<BitLine> = report
        .items
        .iter()
        .map(|i| BitLine {
            item: serde_name(&i.id),
            verdict: i.verdict.to_string(),
            reason: i.reason.clone(),
        })
        .collect();
    let overall = report.overall().to_string();
    let mut hasher = Sha256::new();
    hasher.update(salt.as_bytes());
    hasher.update([0]);
    hasher.update(overall.as_bytes());
    hasher.update(serde_json::to_vec(&lines).expect("BIT lines serialise"));
    let report_id = hex_encode(&hasher.finalize()[..8]);
    OutboundEvent::BitReport {
        overall,
        lines,
        report_id,
        mission_sha256: mission_sha256.to_string(),
    }
}

/// The map's part of a mission and the plan the vehicle holds (or will):
/// `source` says which (`"planned"`, `"uploading"`).
pub fn plan_event(mission: &Mission, plan: &MissionPlan, source: &str) -> OutboundEvent {
    let point = |id: Option<u32>, l: &Location| PlanPoint {
        id,
        lat_deg: l.lat_deg,
        lon_deg: l.lon_deg,
        alt_m: Some(l.alt_m),
    };
    let route = plan
        .items
        .iter()
        .filter_map(|item| {
            let id = item.waypoint_id();
            match item {
                PlanItem::Waypoint { location, .. }
                | PlanItem::LoiterTime { location, .. }
                | PlanItem::Land { location } => Some(point(id, location)),
                PlanItem::Planned { item, .. } if item.is_waypoint() => {
                    item.location().map(|l| point(id, &l))
                }
                PlanItem::ReturnToLaunch => Some(point(None, &mission.return_point)),
                _ => None,
            }
        })
        .collect();
    OutboundEvent::Plan(PlanGeometry {
        mission_id: mission.id.0.clone(),
        source: source.to_string(),
        waypoints: mission
            .waypoints
            .iter()
            .map(|w| point(Some(w.id), &w.location))
            .collect(),
        route,
        fences: mission
            .fences
            .iter()
            .map(|f| {
                let kind = serde_name(&f.kind);
                match &f.shape {
                    FenceShape::Polygon { vertices } => PlanFence {
                        kind,
                        vertices: Some(vertices.iter().map(|v| [v.lat_deg, v.lon_deg]).collect()),
                        center: None,
                        radius_m: None,
                    },
                    FenceShape::Circle { center, radius_m } => PlanFence {
                        kind,
                        vertices: None,
                        center: Some([center.lat_deg, center.lon_deg]),
                        radius_m: Some(*radius_m),
                    },
                }
            })
            .collect(),
        return_point: point(None, &mission.return_point),
        rally: plan.rally.iter().map(|l| point(None, l)).collect(),
    })
}

/// A peer's health change as an event.
pub fn health_event(health: &ComponentHealth) -> OutboundEvent {
    OutboundEvent::HealthChanged {
        component: serde_name(&health.component),
        color: serde_name(&health.color),
        reason: health.reason.clone().unwrap_or_default(),
    }
}

/// The overlay for a telemetry snapshot and the executor's state.
pub fn overlay_from_core(telemetry: &Telemetry, state: Option<FlightState>) -> TelemetryOverlay {
    let p = telemetry.position.as_ref();
    TelemetryOverlay {
        lat_deg: p.map(|p| p.lat_deg),
        lon_deg: p.map(|p| p.lon_deg),
        alt_amsl_m: p.map(|p| p.alt_amsl_m),
        alt_rel_m: p.map(|p| p.alt_rel_m),
        mode: telemetry.mode.as_ref().map(serde_name),
        armed: telemetry.armed,
        battery_pct: telemetry.battery_remaining_pct,
        state: state.map(|s| s.as_str().to_string()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mxd_core::executor::{Alert, AlertKind};

    #[test]
    fn a_plan_carries_both_fence_kinds_and_the_route_flown() {
        use mxd_core::executor::Variant;
        use mxd_core::mission::{MissionLimits, build::build_plan, parse_json};
        let text = include_str!("../../../config/missions/copter-survey.json");
        let mission = parse_json(text, &MissionLimits::default()).unwrap();
        let plan = build_plan(&mission, Variant::Multirotor);
        let OutboundEvent::Plan(p) = plan_event(&mission, &plan, "planned") else {
            panic!("not a plan")
        };
        assert_eq!(p.mission_id, "copter-survey");
        let kinds: Vec<&str> = p.fences.iter().map(|f| f.kind.as_str()).collect();
        assert_eq!(kinds, ["inclusion", "exclusion"]);
        assert_eq!(p.fences[0].vertices.as_ref().map(Vec::len), Some(5));
        assert_eq!(p.fences[1].radius_m, Some(25.0));
        assert_eq!(p.waypoints.len(), 6);
        // Every waypoint in order, then the way home.
        let ids: Vec<Option<u32>> = p.route.iter().map(|q| q.id).collect();
        assert_eq!(
            &ids[..6],
            &[Some(1), Some(2), Some(3), Some(4), Some(5), Some(6)]
        );
        let last = p.route.last().unwrap();
        assert_eq!(
            (last.lat_deg, last.lon_deg),
            (p.return_point.lat_deg, p.return_point.lon_deg)
        );
        let text = serde_json::to_string(&OutboundEvent::Plan(p.clone())).unwrap();
        assert!(text.starts_with(r#"{"kind":"plan""#), "{text}");
        assert_eq!(
            serde_json::from_str::<OutboundEvent>(&text).unwrap(),
            OutboundEvent::Plan(p)
        );
    }

    #[test]
    fn every_core_action_maps_both_ways() {
        for a in [
            OperatorAction::Launch,
            OperatorAction::AcknowledgeDegraded,
            OperatorAction::OverrideBattery { floor_pct: 9.5 },
            OperatorAction::Abort,
            OperatorAction::ReturnToLaunch,
        ] {
            assert_eq!(core_action(&action_from_core(&a)).unwrap(), a);
        }
        assert_eq!(
            core_action(&Action::Release),
            Err(ConversionError::NotInCore("release"))
        );
    }

    #[test]
    fn a_verified_command_becomes_the_cores() {
        use crate::command::CommandBody;
        use crate::keys::{AuthorizedOperator, public_key_text};
        use crate::verify::{ReplayState, Verifier, VerifyPolicy};
        let key = ed25519_dalek::SigningKey::from_bytes(&[4; 32]);
        let ops = [AuthorizedOperator::new(
            "alice",
            public_key_text(&key.verifying_key()),
            crate::keys::Role::Command,
        )];
        let verifier =
            Verifier::new(&ops, VerifyPolicy::default(), ReplayState::default()).unwrap();
        let signed = CommandBody {
            vehicle_id: String::new(),
            operator_id: "alice".into(),
            counter: 7,
            timestamp_ms: 1_000,
            action: Action::OverrideBattery { floor_pct: 11.0 },
            rationale: "why".into(),
        }
        .sign(&key);
        let verified = verifier.verify_parsed(&signed, 1_000).unwrap();
        let core = OperatorCommand::try_from(&verified).unwrap();
        assert_eq!(core.operator_id, "alice");
        assert_eq!(core.rationale, "why");
        assert_eq!(
            core.action,
            OperatorAction::OverrideBattery { floor_pct: 11.0 }
        );
    }

    #[test]
    fn a_core_audit_record_becomes_a_decision() {
        let record = CoreAuditRecord {
            operator_id: "alice".into(),
            command: OperatorAction::OverrideBattery { floor_pct: 10.0 },
            rationale: "r".into(),
            accepted: false,
            reason: "not airborne".into(),
        };
        let d = ExecutorDecision::try_from(&record).unwrap();
        assert_eq!(d.operator_id, "alice");
        assert_eq!(d.action, Some(Action::OverrideBattery { floor_pct: 10.0 }));
        assert!(!d.accepted);
        assert_eq!(d.reason, "not airborne");
    }

    #[test]
    fn core_notices_become_events() {
        let e = event_from_notice(&Notice::Alert(Alert {
            severity: AlertSeverity::Critical,
            kind: AlertKind::GeofenceBreach,
            message: "out".into(),
        }))
        .unwrap();
        assert_eq!(
            e,
            OutboundEvent::Alert {
                severity: Severity::Critical,
                alert: "geofence_breach".into(),
                message: "out".into()
            }
        );
        let progress = Notice::MissionProgress {
            plan_index: 1,
            waypoint_id: Some(1),
        };
        assert!(event_from_notice(&progress).is_none());
    }
}
