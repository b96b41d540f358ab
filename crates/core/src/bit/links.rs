//! The two links the flight depends on: the flight controller's MAVLink link
//! and the operator's ground-station link.

use super::{BitConfig, BitInputs, BitItem, BitItemId, human_duration};

/// The autopilot's latest HEARTBEAT must be fresh: without it nothing we
/// command reaches the vehicle.
pub(super) fn fc_link(inputs: &BitInputs<'_>, cfg: &BitConfig) -> BitItem {
    let id = BitItemId::FcLink;
    let Some(last) = inputs.last_autopilot_heartbeat else {
        return BitItem::fail(id, "no heartbeat from the flight controller yet");
    };
    let age = inputs.now.saturating_since(last);
    if age > cfg.fc_link_max_age {
        BitItem::fail(
            id,
            format!(
                "last heartbeat {} ago, limit {}",
                human_duration(age),
                human_duration(cfg.fc_link_max_age)
            ),
        )
    } else {
        BitItem::pass(id, format!("heartbeat {} ago", human_duration(age)))
    }
}

/// A FAIL, not a DEGRADED: a DEGRADED item waits for a signed operator
/// acknowledgement, and with the operator link down nobody can give one,
/// nor command the vehicle once it is airborne.
pub(super) fn operator_link(up: bool) -> BitItem {
    let id = BitItemId::OperatorLink;
    if up {
        BitItem::pass(id, "operator link up")
    } else {
        BitItem::fail(
            id,
            "operator link down: no one can acknowledge or command the flight",
        )
    }
}
