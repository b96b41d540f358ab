//! Readiness of the other actors the mission needs.
//!
//! Both are FAIL when not ready rather than DEGRADED: they are dependencies
//! of the mission (the scan is why it flies, the stream is the operator's
//! view), a not-ready actor is normally still starting, and the BIT is
//! simply run again once it is.

use super::{BitItem, BitItemId};

pub(super) fn scan_controller(ready: bool, required: bool) -> BitItem {
    let id = BitItemId::ScanController;
    if !required {
        BitItem::pass(
            id,
            "not required on this airframe (bit.require_scan_controller = false)",
        )
    } else if ready {
        BitItem::pass(id, "ready")
    } else {
        BitItem::fail(id, "scan controller not ready")
    }
}

pub(super) fn telemetry_stream(ready: bool) -> BitItem {
    let id = BitItemId::TelemetryStream;
    if ready {
        BitItem::pass(id, "ready")
    } else {
        BitItem::fail(id, "telemetry stream to the operator not ready")
    }
}
