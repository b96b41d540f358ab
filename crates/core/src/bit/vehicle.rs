//! What the autopilot reports about the vehicle: sensor health, GPS and
//! battery.

use super::{BitConfig, BitItem, BitItemId};
use crate::failsafe::BatteryConfig;
use crate::telemetry::{GpsFixType, Telemetry};

fn fix_name(fix: GpsFixType) -> &'static str {
    match fix {
        GpsFixType::NoFix => "no fix",
        GpsFixType::Fix2d => "2D",
        GpsFixType::Fix3d => "3D",
        GpsFixType::Dgps => "DGPS",
        GpsFixType::RtkFloat => "RTK float",
        GpsFixType::RtkFixed => "RTK fixed",
    }
}

/// SYS_STATUS health bits (and the EKF): every subsystem the flight depends
/// on ([`Sensor::blocks_takeoff`]) must be healthy; the others are named
/// without failing the item.
pub(super) fn autopilot_sensors(telemetry: &Telemetry) -> BitItem {
    let id = BitItemId::AutopilotSensors;
    if !telemetry.sys_status_seen {
        return BitItem::fail(id, "no SYS_STATUS from the autopilot yet");
    }
    let names = |blocking: bool| {
        let mut names: Vec<String> = telemetry
            .unhealthy_sensors
            .iter()
            .filter(|s| s.blocks_takeoff() == blocking)
            .map(|s| s.name().into_owned())
            .collect();
        names.sort_unstable();
        names.dedup();
        names.join(", ")
    };
    let (blocking, other) = (names(true), names(false));
    let also = if other.is_empty() {
        String::new()
    } else {
        format!(" (also reported unhealthy, not needed for flight: {other})")
    };
    if blocking.is_empty() {
        BitItem::pass(
            id,
            format!("all sensors the flight needs are healthy{also}"),
        )
    } else {
        BitItem::fail(id, format!("unhealthy: {blocking}{also}"))
    }
}

pub(super) fn gps(telemetry: &Telemetry, cfg: &BitConfig) -> BitItem {
    let id = BitItemId::Gps;
    let Some(gps) = telemetry.gps else {
        return BitItem::fail(id, "no GPS report yet");
    };
    let sats = gps.satellites_visible;
    if gps.fix < cfg.min_fix {
        return BitItem::fail(
            id,
            format!(
                "{} fix needed, have {} ({sats} satellites)",
                fix_name(cfg.min_fix),
                fix_name(gps.fix)
            ),
        );
    }
    if sats < cfg.min_satellites {
        return BitItem::fail(
            id,
            format!(
                "{} satellites needed, have {sats} ({} fix)",
                cfg.min_satellites,
                fix_name(gps.fix)
            ),
        );
    }
    BitItem::pass(id, format!("{} fix, {sats} satellites", fix_name(gps.fix)))
}

/// At least `takeoff_min_pct` remaining. A missing or nonsensical reading
/// is a FAIL: the battery ladder could not protect a flight it cannot read.
pub(super) fn battery(telemetry: &Telemetry, cfg: &BatteryConfig) -> BitItem {
    let id = BitItemId::Battery;
    let need = cfg.takeoff_min_pct;
    match telemetry.battery_remaining_pct {
        None => BitItem::fail(id, "battery remaining not reported"),
        Some(pct) if !(0.0..=100.0).contains(&pct) => BitItem::fail(
            id,
            format!("battery remaining reads {pct}, not a percentage"),
        ),
        Some(pct) if pct < need => BitItem::fail(
            id,
            format!("{pct:.0}% remaining, take-off needs {need:.0}%"),
        ),
        Some(pct) => BitItem::pass(
            id,
            format!("{pct:.0}% remaining (take-off needs {need:.0}%)"),
        ),
    }
}
