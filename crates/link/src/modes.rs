//! Which autopilot and airframe is on the link, and its flight modes.
//!
//! ArduPilot numbers its modes per vehicle (copter AUTO is 3, plane AUTO is
//! 10) while PX4 packs a main and a sub mode into the custom mode's upper
//! bytes. Both directions of that mapping live here, as pure functions, so
//! the rest of the project speaks only `FlightMode` and a wrong number can
//! be caught by a unit test instead of by a vehicle in the wrong mode.

use mavlink::dialects::ardupilotmega::{MavAutopilot, MavType};
use mxd_core::telemetry::{AutopilotKind, FlightMode};
use thiserror::Error;

/// The airframe family, as far as mode numbering and commands care.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
pub enum VehicleClass {
    Copter,
    FixedWing,
    Other,
}

pub fn autopilot_kind(autopilot: MavAutopilot) -> AutopilotKind {
    match autopilot {
        MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => AutopilotKind::ArduPilot,
        MavAutopilot::MAV_AUTOPILOT_PX4 => AutopilotKind::Px4,
        _ => AutopilotKind::Other,
    }
}

pub fn vehicle_class(mav_type: MavType) -> VehicleClass {
    match mav_type {
        MavType::MAV_TYPE_QUADROTOR
        | MavType::MAV_TYPE_HEXAROTOR
        | MavType::MAV_TYPE_OCTOROTOR
        | MavType::MAV_TYPE_TRICOPTER
        | MavType::MAV_TYPE_HELICOPTER
        | MavType::MAV_TYPE_COAXIAL
        | MavType::MAV_TYPE_DODECAROTOR
        | MavType::MAV_TYPE_DECAROTOR => VehicleClass::Copter,
        MavType::MAV_TYPE_FIXED_WING => VehicleClass::FixedWing,
        _ => VehicleClass::Other,
    }
}

/// The parameters of a MAV_CMD_DO_SET_MODE that selects a mode.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct SetModeParams {
    /// MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.
    pub param1: f32,
    /// ArduPilot: the custom mode. PX4: the main mode.
    pub param2: f32,
    /// PX4: the sub mode. ArduPilot: unused (0).
    pub param3: f32,
}

#[derive(Clone, Debug, PartialEq, Eq, Error)]
pub enum ModeError {
    #[error("{autopilot:?} {vehicle:?} has no mode for {mode:?}")]
    Unsupported {
        autopilot: AutopilotKind,
        vehicle: VehicleClass,
        mode: FlightMode,
    },
}

const COPTER_MODES: &[(u32, FlightMode)] = &[
    (0, FlightMode::Manual),
    (3, FlightMode::Auto),
    (4, FlightMode::Guided),
    (5, FlightMode::Loiter),
    (6, FlightMode::Rtl),
    (9, FlightMode::Land),
];

const PLANE_MODES: &[(u32, FlightMode)] = &[
    (0, FlightMode::Manual),
    (10, FlightMode::Auto),
    (11, FlightMode::Rtl),
    (12, FlightMode::Loiter),
    (13, FlightMode::Takeoff),
    (15, FlightMode::Guided),
    (16, FlightMode::Initialising),
];

pub const PX4_MAIN_MANUAL: u8 = 1;
pub const PX4_MAIN_AUTO: u8 = 4;
pub const PX4_MAIN_OFFBOARD: u8 = 6;
pub const PX4_SUB_AUTO_TAKEOFF: u8 = 2;
pub const PX4_SUB_AUTO_LOITER: u8 = 3;
pub const PX4_SUB_AUTO_MISSION: u8 = 4;
pub const PX4_SUB_AUTO_RTL: u8 = 5;
pub const PX4_SUB_AUTO_LAND: u8 = 6;

const PX4_MODES: &[((u8, u8), FlightMode)] = &[
    ((PX4_MAIN_MANUAL, 0), FlightMode::Manual),
    ((PX4_MAIN_OFFBOARD, 0), FlightMode::Guided),
    ((PX4_MAIN_AUTO, PX4_SUB_AUTO_TAKEOFF), FlightMode::Takeoff),
    ((PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER), FlightMode::Loiter),
    ((PX4_MAIN_AUTO, PX4_SUB_AUTO_MISSION), FlightMode::Auto),
    ((PX4_MAIN_AUTO, PX4_SUB_AUTO_RTL), FlightMode::Rtl),
    ((PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND), FlightMode::Land),
];

/// PX4's custom_mode layout: main mode in byte 2, sub mode in byte 3.
pub fn px4_custom_mode(main_mode: u8, sub_mode: u8) -> u32 {
    (u32::from(main_mode) << 16) | (u32::from(sub_mode) << 24)
}

fn px4_split(custom_mode: u32) -> (u8, u8) {
    (
        ((custom_mode >> 16) & 0xff) as u8,
        ((custom_mode >> 24) & 0xff) as u8,
    )
}

fn ardupilot_table(vehicle: VehicleClass) -> Option<&'static [(u32, FlightMode)]> {
    match vehicle {
        VehicleClass::Copter => Some(COPTER_MODES),
        VehicleClass::FixedWing => Some(PLANE_MODES),
        VehicleClass::Other => None,
    }
}

/// HEARTBEAT.custom_mode → `FlightMode`.
pub fn decode_mode(
    autopilot: AutopilotKind,
    vehicle: VehicleClass,
    custom_mode: u32,
) -> FlightMode {
    let other = FlightMode::Other { custom_mode };
    match autopilot {
        AutopilotKind::ArduPilot => ardupilot_table(vehicle)
            .and_then(|t| t.iter().find(|(n, _)| *n == custom_mode))
            .map_or(other, |(_, m)| *m),
        AutopilotKind::Px4 => {
            let (main, sub) = px4_split(custom_mode);
            if main == PX4_MAIN_MANUAL {
                return FlightMode::Manual;
            }
            if main == PX4_MAIN_OFFBOARD {
                return FlightMode::Guided;
            }
            PX4_MODES
                .iter()
                .find(|(k, _)| *k == (main, sub))
                .map_or(other, |(_, m)| *m)
        }
        AutopilotKind::Other => other,
    }
}

/// `FlightMode` → the custom mode number the autopilot reports for it.
pub fn encode_custom_mode(
    autopilot: AutopilotKind,
    vehicle: VehicleClass,
    mode: FlightMode,
) -> Result<u32, ModeError> {
    let unsupported = ModeError::Unsupported {
        autopilot,
        vehicle,
        mode,
    };
    if let FlightMode::Other { custom_mode } = mode {
        return Ok(custom_mode);
    }
    match autopilot {
        AutopilotKind::ArduPilot => ardupilot_table(vehicle)
            .and_then(|t| t.iter().find(|(_, m)| *m == mode))
            .map(|(n, _)| *n)
            .ok_or(unsupported),
        AutopilotKind::Px4 => PX4_MODES
            .iter()
            .find(|(_, m)| *m == mode)
            .map(|((main, sub), _)| px4_custom_mode(*main, *sub))
            .ok_or(unsupported),
        AutopilotKind::Other => Err(unsupported),
    }
}

/// The DO_SET_MODE parameters that select `mode`.
pub fn set_mode_params(
    autopilot: AutopilotKind,
    vehicle: VehicleClass,
    mode: FlightMode,
) -> Result<SetModeParams, ModeError> {
    let custom_mode = encode_custom_mode(autopilot, vehicle, mode)?;
    Ok(match autopilot {
        AutopilotKind::Px4 => {
            let (main, sub) = px4_split(custom_mode);
            SetModeParams {
                param1: 1.0,
                param2: f32::from(main),
                param3: f32::from(sub),
            }
        }
        _ => SetModeParams {
            param1: 1.0,
            param2: custom_mode as f32,
            param3: 0.0,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const NAMED: [FlightMode; 8] = [
        FlightMode::Manual,
        FlightMode::Initialising,
        FlightMode::Guided,
        FlightMode::Takeoff,
        FlightMode::Auto,
        FlightMode::Loiter,
        FlightMode::Rtl,
        FlightMode::Land,
    ];

    #[test]
    fn ardupilot_numbers_match_the_firmware() {
        let ap = AutopilotKind::ArduPilot;
        let c = VehicleClass::Copter;
        let p = VehicleClass::FixedWing;
        assert_eq!(decode_mode(ap, c, 3), FlightMode::Auto);
        assert_eq!(decode_mode(ap, c, 4), FlightMode::Guided);
        assert_eq!(decode_mode(ap, c, 6), FlightMode::Rtl);
        assert_eq!(decode_mode(ap, c, 9), FlightMode::Land);
        assert_eq!(decode_mode(ap, c, 2), FlightMode::Other { custom_mode: 2 });
        assert_eq!(decode_mode(ap, p, 10), FlightMode::Auto);
        assert_eq!(decode_mode(ap, p, 15), FlightMode::Guided);
        assert_eq!(decode_mode(ap, p, 16), FlightMode::Initialising);
        assert_eq!(decode_mode(ap, p, 3), FlightMode::Other { custom_mode: 3 });
        assert_eq!(encode_custom_mode(ap, c, FlightMode::Loiter), Ok(5));
        assert_eq!(encode_custom_mode(ap, p, FlightMode::Loiter), Ok(12));
        assert_eq!(encode_custom_mode(ap, p, FlightMode::Rtl), Ok(11));
        assert!(encode_custom_mode(ap, p, FlightMode::Land).is_err());
        assert!(encode_custom_mode(ap, c, FlightMode::Takeoff).is_err());
    }

    #[test]
    fn px4_numbers_match_the_firmware() {
        let px = AutopilotKind::Px4;
        let c = VehicleClass::Copter;
        assert_eq!(decode_mode(px, c, 0x0304_0000), FlightMode::Loiter);
        assert_eq!(decode_mode(px, c, 0x0204_0000), FlightMode::Takeoff);
        assert_eq!(decode_mode(px, c, 0x0404_0000), FlightMode::Auto);
        assert_eq!(decode_mode(px, c, 0x0504_0000), FlightMode::Rtl);
        assert_eq!(decode_mode(px, c, 0x0604_0000), FlightMode::Land);
        assert_eq!(decode_mode(px, c, 0x0006_0000), FlightMode::Guided);
        assert_eq!(decode_mode(px, c, 0x0001_0000), FlightMode::Manual);
        assert_eq!(
            decode_mode(px, c, 0x0003_0000),
            FlightMode::Other {
                custom_mode: 0x0003_0000
            }
        );
        assert_eq!(encode_custom_mode(px, c, FlightMode::Auto), Ok(0x0404_0000));
        let p = set_mode_params(px, c, FlightMode::Rtl).unwrap();
        assert_eq!((p.param1, p.param2, p.param3), (1.0, 4.0, 5.0));
        let p = set_mode_params(AutopilotKind::ArduPilot, c, FlightMode::Guided).unwrap();
        assert_eq!((p.param1, p.param2, p.param3), (1.0, 4.0, 0.0));
    }

    #[test]
    fn every_encodable_mode_decodes_back_to_itself() {
        let combos = [
            (AutopilotKind::ArduPilot, VehicleClass::Copter, 6),
            (AutopilotKind::ArduPilot, VehicleClass::FixedWing, 7),
            (AutopilotKind::Px4, VehicleClass::Copter, 7),
            (AutopilotKind::Px4, VehicleClass::FixedWing, 7),
        ];
        for (ap, v, want_count) in combos {
            let mut n = 0;
            for mode in NAMED {
                if let Ok(custom) = encode_custom_mode(ap, v, mode) {
                    n += 1;
                    assert_eq!(
                        decode_mode(ap, v, custom),
                        mode,
                        "{ap:?} {v:?} {mode:?} = {custom:#x}"
                    );
                }
            }
            assert_eq!(n, want_count, "{ap:?} {v:?}");
        }
        for custom in 0..32u32 {
            for v in [VehicleClass::Copter, VehicleClass::FixedWing] {
                let m = decode_mode(AutopilotKind::ArduPilot, v, custom);
                assert_eq!(
                    encode_custom_mode(AutopilotKind::ArduPilot, v, m),
                    Ok(custom)
                );
            }
        }
    }

    #[test]
    fn heartbeat_fields_classify_the_vehicle() {
        assert_eq!(
            autopilot_kind(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA),
            AutopilotKind::ArduPilot
        );
        assert_eq!(
            autopilot_kind(MavAutopilot::MAV_AUTOPILOT_PX4),
            AutopilotKind::Px4
        );
        assert_eq!(
            autopilot_kind(MavAutopilot::MAV_AUTOPILOT_INVALID),
            AutopilotKind::Other
        );
        assert_eq!(
            vehicle_class(MavType::MAV_TYPE_QUADROTOR),
            VehicleClass::Copter
        );
        assert_eq!(
            vehicle_class(MavType::MAV_TYPE_HEXAROTOR),
            VehicleClass::Copter
        );
        assert_eq!(
            vehicle_class(MavType::MAV_TYPE_FIXED_WING),
            VehicleClass::FixedWing
        );
        assert_eq!(vehicle_class(MavType::MAV_TYPE_GCS), VehicleClass::Other);
    }
}
