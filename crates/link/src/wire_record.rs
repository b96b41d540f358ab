//! A tlog read back as the safety judge's record (`mxd_core::safety`):
//! the vehicle's reports and the commands mxd sent, decoded from the frames
//! exactly as they crossed the wire.
//!
//! The judge knows no MAVLink, so this is where frames become its domain
//! values. Frames that do not parse are skipped, as the receive loop skips
//! them; a position before the EKF has an origin (0, 0) is not a position.

#![allow(deprecated)]

use mavlink::dialects::ardupilotmega::{MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavType};
use mxd_core::safety::{Sent, VehicleReport, WireCommand, WireReport};
use mxd_core::telemetry::AutopilotKind;

use crate::frame::FrameParser;
use crate::identity::AUTOPILOT_COMPONENT_ID;
use crate::modes::{VehicleClass, autopilot_kind, decode_mode, px4_custom_mode, vehicle_class};
use crate::tlog::TlogRecord;

/// The reports and commands of one flight, in the order logged.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct WireRecord {
    pub reports: Vec<WireReport>,
    pub sent: Vec<WireCommand>,
}

/// Decodes `records`: the vehicle's frames are its autopilot component's,
/// mxd's are those from component `ours` (191 for mxd).
pub fn wire_record(records: &[TlogRecord], ours: u8) -> WireRecord {
    let mut out = WireRecord::default();
    let mut vehicle: Option<(AutopilotKind, VehicleClass)> = None;
    for r in records {
        let mut parser = FrameParser::new();
        parser.push(&r.frame);
        while let Some(frame) = parser.next_frame() {
            let Ok((header, msg)) = frame.result else {
                continue;
            };
            let t_us = r.unix_us;
            if header.component_id == AUTOPILOT_COMPONENT_ID {
                if let MavMessage::HEARTBEAT(hb) = &msg {
                    if hb.autopilot == MavAutopilot::MAV_AUTOPILOT_INVALID
                        || hb.mavtype == MavType::MAV_TYPE_GCS
                    {
                        continue;
                    }
                    vehicle
                        .get_or_insert((autopilot_kind(hb.autopilot), vehicle_class(hb.mavtype)));
                }
                if let Some(report) = vehicle_report(&msg, vehicle) {
                    out.reports.push(WireReport { t_us, report });
                }
            } else if header.component_id == ours
                && let Some(sent) = sent(&msg, vehicle)
            {
                out.sent.push(WireCommand { t_us, sent });
            }
        }
    }
    out
}

fn vehicle_report(
    msg: &MavMessage,
    vehicle: Option<(AutopilotKind, VehicleClass)>,
) -> Option<VehicleReport> {
    match msg {
        MavMessage::HEARTBEAT(hb) => {
            let (autopilot, class) = vehicle?;
            Some(VehicleReport::Heartbeat {
                armed: hb
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
                mode: decode_mode(autopilot, class, hb.custom_mode),
            })
        }
        MavMessage::GLOBAL_POSITION_INT(p) if p.lat != 0 || p.lon != 0 => {
            Some(VehicleReport::Position {
                at: mxd_core::position::LatLon::new(f64::from(p.lat) / 1e7, f64::from(p.lon) / 1e7),
                rel_alt_m: f64::from(p.relative_alt) / 1000.0,
                ground_speed_m_s: f64::from(p.vx).hypot(f64::from(p.vy)) / 100.0,
            })
        }
        MavMessage::SYS_STATUS(s) if (0..=100).contains(&s.battery_remaining) => {
            Some(VehicleReport::Battery {
                remaining_pct: f64::from(s.battery_remaining),
            })
        }
        _ => None,
    }
}

fn sent(msg: &MavMessage, vehicle: Option<(AutopilotKind, VehicleClass)>) -> Option<Sent> {
    let (command, p1, p2, p3) = match msg {
        MavMessage::COMMAND_LONG(c) => (c.command, c.param1, c.param2, c.param3),
        MavMessage::COMMAND_INT(c) => (c.command, c.param1, c.param2, c.param3),
        _ => return None,
    };
    Some(match command {
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM if p1 >= 0.5 => Sent::Arm,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => Sent::Disarm,
        MavCmd::MAV_CMD_NAV_TAKEOFF => Sent::Takeoff,
        MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => Sent::ReturnToLaunch,
        MavCmd::MAV_CMD_NAV_LAND => Sent::Land,
        MavCmd::MAV_CMD_DO_LAND_START => Sent::StartLanding,
        MavCmd::MAV_CMD_MISSION_START => Sent::StartMission,
        MavCmd::MAV_CMD_DO_REPOSITION => Sent::Reposition,
        MavCmd::MAV_CMD_DO_SET_MODE => {
            let (autopilot, class) = vehicle?;
            let custom = match autopilot {
                AutopilotKind::Px4 => px4_custom_mode(p2 as u8, p3 as u8),
                _ => p2 as u32,
            };
            Sent::SetMode(decode_mode(autopilot, class, custom))
        }
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use mavlink::MavHeader;
    use mavlink::dialects::ardupilotmega::{
        COMMAND_LONG_DATA, GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA,
    };
    use mxd_core::telemetry::FlightMode;

    use super::*;
    use crate::frame::encode_frame;

    fn rec(t_us: u64, compid: u8, msg: MavMessage) -> TlogRecord {
        let header = MavHeader {
            system_id: 1,
            component_id: compid,
            sequence: 0,
        };
        TlogRecord {
            unix_us: t_us,
            frame: encode_frame(header, &msg),
        }
    }

    #[test]
    fn a_copter_tlog_reads_as_reports_and_commands_with_modes_named() {
        let hb = |custom_mode, armed| {
            MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode,
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                base_mode: if armed {
                    MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                } else {
                    MavModeFlag::empty()
                },
                ..Default::default()
            })
        };
        let records = [
            rec(1, 1, hb(0, false)),
            rec(
                2,
                1,
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA::default()),
            ),
            rec(
                3,
                191,
                MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                    command: MavCmd::MAV_CMD_DO_SET_MODE,
                    param1: 1.0,
                    param2: 4.0,
                    ..Default::default()
                }),
            ),
            rec(
                4,
                191,
                MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                    command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                    param1: 1.0,
                    ..Default::default()
                }),
            ),
            rec(5, 1, hb(6, true)),
        ];
        let r = wire_record(&records, 191);
        assert_eq!(
            r.sent.iter().map(|c| c.sent).collect::<Vec<_>>(),
            [Sent::SetMode(FlightMode::Guided), Sent::Arm]
        );
        // The position at 0, 0 is no position.
        assert_eq!(r.reports.len(), 2);
        assert_eq!(
            r.reports[1].report,
            VehicleReport::Heartbeat {
                armed: true,
                mode: FlightMode::Rtl
            }
        );
    }
}
