//! The scripted conversation. Each probe is a plain function of a [`Conversation`] that writes its
//! facts into one section of the recording; [`run_all`] runs them in order against one boot of
//! the vehicle (boot, commands, items, transfer, flight), so a recording costs one boot.

pub mod boot;
pub mod commands;
pub mod flight;
pub mod items;
pub mod transfer;

use serde_json::{Map, Value, json};

use super::conv::{Conversation, Result};
use crate::config::Profile;

/// The custom_mode numbers a probe needs, per autopilot.
#[derive(Debug, Clone)]
pub struct Modes {
    /// Modes set by DO_SET_MODE in the commands probe (name, custom_mode); the last is invalid.
    pub all: Vec<(&'static str, u32)>,
    /// The disarmed mode the probes return to.
    pub ground: u32,
    /// The mode to arm in for a multirotor take-off, if not the ground mode.
    pub arm_mode: Option<u32>,
    pub takeoff_mode: Option<u32>,
    pub takeoff_alt: f32,
    pub auto: u32,
    pub loiter: u32,
    /// Modes that count as "returning" for the landing profile.
    pub returning: Vec<u32>,
}

const fn px4(main: u32, sub: u32) -> u32 {
    (main << 16) | (sub << 24)
}

impl Modes {
    pub fn of(profile: Profile) -> Self {
        match profile {
            Profile::ArduCopter => Modes {
                all: vec![
                    ("STABILIZE", 0),
                    ("GUIDED", 4),
                    ("LOITER", 5),
                    ("AUTO", 3),
                    ("RTL", 6),
                    ("LAND", 9),
                    ("invalid 99", 99),
                ],
                ground: 0,
                arm_mode: Some(4),
                takeoff_mode: Some(4),
                takeoff_alt: 10.0,
                auto: 3,
                loiter: 5,
                returning: vec![6],
            },
            Profile::ArduPlane => Modes {
                all: vec![
                    ("MANUAL", 0),
                    ("GUIDED", 15),
                    ("LOITER", 12),
                    ("AUTO", 10),
                    ("RTL", 11),
                    ("invalid 99", 99),
                ],
                ground: 0,
                arm_mode: None,
                takeoff_mode: None,
                takeoff_alt: 30.0,
                auto: 10,
                loiter: 12,
                returning: vec![11],
            },
            Profile::Px4Quad => Modes {
                all: vec![
                    ("HOLD", px4(4, 3)),
                    ("MISSION", px4(4, 4)),
                    ("RTL", px4(4, 5)),
                    ("LAND", px4(4, 6)),
                    ("TAKEOFF", px4(4, 2)),
                    ("POSCTL", px4(3, 0)),
                    ("invalid main 99", px4(99, 0)),
                ],
                ground: px4(4, 3),
                arm_mode: None,
                takeoff_mode: None,
                takeoff_alt: f32::NAN,
                auto: px4(4, 4),
                loiter: px4(4, 3),
                returning: vec![px4(4, 5)],
            },
        }
    }

    /// The name of a custom_mode as the commands probe calls it, or its number.
    pub fn name(&self, custom_mode: u32) -> String {
        self.all
            .iter()
            .find(|(_, m)| *m == custom_mode)
            .map_or_else(|| format!("mode {custom_mode:#x}"), |(n, _)| n.to_string())
    }

    pub fn is_return(&self, custom_mode: u32) -> bool {
        self.returning.contains(&custom_mode)
    }
}

/// Sensor-driver and estimator chatter that can land in any window; everything else a vehicle
/// says around a refused command is kept.
pub fn is_refusal_text(t: &str) -> bool {
    const CHATTER: [&str; 15] = [
        "Flight plan received",
        "[logger]",
        "SIM ",
        "EKF3 IMU",
        "AHRS:",
        "GPS 1:",
        "Barometer",
        "Field Elevation",
        "RCInput",
        "Calibrating",
        "ArduPilot Ready",
        "Frame:",
        "RC7:",
        "u-blox",
        "Throttle",
    ];
    !CHATTER.iter().any(|c| t.starts_with(c))
}

/// Horizontal distance of a degE7 position from CMAC (the probes' home), in metres.
pub fn dist_from_home_m(lat: i32, lon: i32) -> f64 {
    let n = f64::from(lat - items::HOME_LAT) * 0.011_131_95;
    let e = f64::from(lon - items::HOME_LON)
        * 0.011_131_95
        * (f64::from(items::HOME_LAT) * 1e-7).to_radians().cos();
    (n * n + e * e).sqrt()
}

/// A text with its measured numbers blanked (`dist 51m` → `dist Nm`, `0.93` → `N`), so texts
/// that carry measurements compare by what they say.
pub fn normalise_text(t: &str) -> String {
    let b = t.as_bytes();
    let mut out = String::new();
    let mut i = 0;
    while i < b.len() {
        let c = b[i] as char;
        let starts_number = c.is_ascii_digit()
            && (i == 0 || !(b[i - 1] as char).is_ascii_alphanumeric() && b[i - 1] != b'#');
        if !starts_number {
            out.push(c);
            i += 1;
            continue;
        }
        let mut j = i;
        while j < b.len() && ((b[j] as char).is_ascii_digit() || b[j] == b'.') {
            j += 1;
        }
        let token = &t[i..j];
        let rest = t[j..].trim_start();
        let measured = token.contains('.') || rest.starts_with('m') || rest.starts_with("deg");
        if measured {
            out.push('N');
        } else {
            out.push_str(token);
        }
        i = j;
    }
    out
}

/// The sections of a recording, in the order the probes run.
pub const SECTIONS: [&str; 5] = ["boot", "commands", "items", "transfer", "flight"];

/// Runs every probe against one freshly booted vehicle and returns the recording's sections.
pub fn run_all(c: &mut Conversation) -> Result<Map<String, Value>> {
    let modes = Modes::of(c.profile);
    let mut out = Map::new();
    for section in SECTIONS {
        let mut rec = Map::new();
        let started = std::time::Instant::now();
        let r = match section {
            "boot" => boot::run(c, &modes, &mut rec),
            "commands" => commands::run(c, &modes, &mut rec),
            "items" => items::run(c, &mut rec),
            "transfer" => transfer::run(c, &mut rec),
            _ => flight::run(c, &modes, &mut rec),
        };
        tracing::info!(
            section,
            wall_s = started.elapsed().as_secs_f64(),
            vehicle_s = c.now_ms() / 1000,
            "probe done"
        );
        if let Err(e) = r {
            rec.insert("error".into(), json!(e.to_string()));
            out.insert(section.into(), Value::Object(rec));
            return Ok(out);
        }
        out.insert(section.into(), Value::Object(rec));
    }
    Ok(out)
}
