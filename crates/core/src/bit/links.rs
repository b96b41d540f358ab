//! The two links the flight depends on: the flight controller's MAVLink link
//! and the operator's ground-station link.

use super::{BitConfig, BitInputs, BitItem, BitItemId, human_duration};
use crate::telemetry::LinkSigning;

/// The autopilot's latest HEARTBEAT must be fresh: without it nothing we
/// command reaches the vehicle. The line says whether the link is signed:
/// unsigned, anything on it can speak as the vehicle; with signing on and
/// an autopilot that does not sign, nothing it says is taken.
pub(super) fn fc_link(inputs: &BitInputs<'_>, cfg: &BitConfig) -> BitItem {
    let id = BitItemId::FcLink;
    let signing = match inputs.telemetry.link_signing {
        LinkSigning::Off => "unsigned (no link.signing_key_file)",
        LinkSigning::Signed => "signed",
        LinkSigning::AutopilotUnsigned => {
            return BitItem::fail(
                id,
                "the autopilot does not sign its frames and link signing is on: they are \
                 refused; set mxd's key on it (SETUP_SIGNING) or remove link.signing_key_file",
            );
        }
    };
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
        BitItem::pass(
            id,
            format!("heartbeat {} ago, {signing}", human_duration(age)),
        )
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
