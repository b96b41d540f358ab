//! Flight modes and their wire encoding per profile (ArduCopter/ArduPlane
//! `custom_mode` numbers from `ArduCopter/mode.h` and `ArduPlane/mode.h`; PX4's
//! `main_mode << 16 | sub_mode << 24`), plus the HEARTBEAT base_mode flags.

use mavlink::dialects::ardupilotmega::MavModeFlag;

use crate::profile::Profile;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FlightMode {
    /// ArduCopter STABILIZE (boot mode).
    Stabilize,
    /// ArduPlane MANUAL.
    Manual,
    /// ArduPlane INITIALISING (boot, then MANUAL).
    Initialising,
    Guided,
    /// ArduPilot AUTO / PX4 AUTO.MISSION.
    Auto,
    /// ArduPilot LOITER / PX4 AUTO.LOITER (hold).
    Loiter,
    Rtl,
    Land,
    /// PX4 AUTO.TAKEOFF.
    Takeoff,
    /// PX4 POSCTL (position hold under the pilot's sticks; with none, a hold).
    Position,
}

const PX4_AUTO: u32 = 4;
const PX4_POSCTL: u32 = 3;
fn px4(sub: u32) -> u32 {
    (PX4_AUTO << 16) | (sub << 24)
}

impl FlightMode {
    pub fn custom_mode(self, profile: Profile) -> u32 {
        match profile {
            Profile::ArduCopter => match self {
                FlightMode::Stabilize | FlightMode::Manual | FlightMode::Initialising => 0,
                FlightMode::Auto => 3,
                FlightMode::Guided | FlightMode::Takeoff => 4,
                FlightMode::Loiter | FlightMode::Position => 5,
                FlightMode::Rtl => 6,
                FlightMode::Land => 9,
            },
            Profile::ArduPlane => match self {
                FlightMode::Manual | FlightMode::Stabilize => 0,
                FlightMode::Auto | FlightMode::Land => 10,
                FlightMode::Rtl => 11,
                FlightMode::Loiter | FlightMode::Position => 12,
                FlightMode::Guided | FlightMode::Takeoff => 15,
                FlightMode::Initialising => 16,
            },
            Profile::Px4Quad => match self {
                FlightMode::Position => PX4_POSCTL << 16,
                FlightMode::Takeoff => px4(2),
                FlightMode::Auto => px4(4),
                FlightMode::Rtl => px4(5),
                FlightMode::Land => px4(6),
                _ => px4(3),
            },
        }
    }

    pub fn from_custom(profile: Profile, custom_mode: u32) -> Option<Self> {
        match profile {
            Profile::ArduCopter => match custom_mode {
                0 => Some(FlightMode::Stabilize),
                3 => Some(FlightMode::Auto),
                4 => Some(FlightMode::Guided),
                5 => Some(FlightMode::Loiter),
                6 => Some(FlightMode::Rtl),
                9 => Some(FlightMode::Land),
                _ => None,
            },
            Profile::ArduPlane => match custom_mode {
                0 => Some(FlightMode::Manual),
                10 => Some(FlightMode::Auto),
                11 => Some(FlightMode::Rtl),
                12 => Some(FlightMode::Loiter),
                15 => Some(FlightMode::Guided),
                _ => None,
            },
            Profile::Px4Quad => {
                let main = (custom_mode >> 16) & 0xff;
                let sub = (custom_mode >> 24) & 0xff;
                if main == PX4_POSCTL {
                    return Some(FlightMode::Position);
                }
                if main != PX4_AUTO {
                    return None;
                }
                match sub {
                    2 => Some(FlightMode::Takeoff),
                    3 => Some(FlightMode::Loiter),
                    4 => Some(FlightMode::Auto),
                    5 => Some(FlightMode::Rtl),
                    6 => Some(FlightMode::Land),
                    _ => None,
                }
            }
        }
    }

    /// Parses a mode name as a pilot would call it (scenario files).
    pub fn from_name(name: &str) -> Option<Self> {
        match name.to_ascii_uppercase().as_str() {
            "STABILIZE" => Some(FlightMode::Stabilize),
            "MANUAL" => Some(FlightMode::Manual),
            "GUIDED" => Some(FlightMode::Guided),
            "AUTO" | "MISSION" | "AUTO.MISSION" => Some(FlightMode::Auto),
            "LOITER" | "HOLD" | "AUTO.LOITER" => Some(FlightMode::Loiter),
            "RTL" | "AUTO.RTL" => Some(FlightMode::Rtl),
            "LAND" | "AUTO.LAND" => Some(FlightMode::Land),
            "TAKEOFF" | "AUTO.TAKEOFF" => Some(FlightMode::Takeoff),
            "POSCTL" | "POSITION" => Some(FlightMode::Position),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            FlightMode::Stabilize => "STABILIZE",
            FlightMode::Manual => "MANUAL",
            FlightMode::Initialising => "INITIALISING",
            FlightMode::Guided => "GUIDED",
            FlightMode::Auto => "AUTO",
            FlightMode::Loiter => "LOITER",
            FlightMode::Rtl => "RTL",
            FlightMode::Land => "LAND",
            FlightMode::Takeoff => "TAKEOFF",
            FlightMode::Position => "POSCTL",
        }
    }

    /// HEARTBEAT base_mode as each firmware fills it.
    pub fn base_mode(self, profile: Profile, armed: bool) -> MavModeFlag {
        let mut bits: u8 = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits();
        let guided = MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED.bits();
        let stabilize = MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED.bits();
        let manual = MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED.bits();
        match profile {
            Profile::ArduCopter => {
                bits |= manual | stabilize;
                if matches!(
                    self,
                    FlightMode::Auto | FlightMode::Guided | FlightMode::Loiter | FlightMode::Rtl
                ) {
                    bits |= guided;
                }
            }
            Profile::ArduPlane => {
                bits |= manual;
                if matches!(
                    self,
                    FlightMode::Auto | FlightMode::Guided | FlightMode::Loiter | FlightMode::Rtl
                ) {
                    bits |= guided | stabilize;
                }
            }
            Profile::Px4Quad => {
                bits = 0x1d;
            }
        }
        if armed {
            bits |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED.bits();
        }
        MavModeFlag::from_bits_truncate(bits)
    }
}
