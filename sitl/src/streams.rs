//! Telemetry stream scheduler: which message ids go out at which interval, in
//! sim time. Defaults differ per profile exactly where the real firmware
//! differs (ArduCopter's SITL port streams nothing until asked; ArduPlane and
//! PX4 stream at their default rates). SET_MESSAGE_INTERVAL edits the table.

use std::collections::BTreeMap;

use crate::config::Profile;

pub const ID_HEARTBEAT: u32 = 0;
pub const ID_SYS_STATUS: u32 = 1;
pub const ID_SYSTEM_TIME: u32 = 2;
pub const ID_GPS_RAW_INT: u32 = 24;
pub const ID_ATTITUDE: u32 = 30;
pub const ID_LOCAL_POSITION_NED: u32 = 32;
pub const ID_GLOBAL_POSITION_INT: u32 = 33;
pub const ID_MISSION_CURRENT: u32 = 42;
pub const ID_VFR_HUD: u32 = 74;
pub const ID_AUTOPILOT_VERSION: u32 = 148;
pub const ID_BATTERY_STATUS: u32 = 147;
pub const ID_EKF_STATUS_REPORT: u32 = 193;
pub const ID_HOME_POSITION: u32 = 242;
pub const ID_EXTENDED_SYS_STATE: u32 = 245;
pub const ID_WIND: u32 = 168;

/// Message ids the vehicle can stream (SET_MESSAGE_INTERVAL) or send once (REQUEST_MESSAGE).
/// EKF_STATUS_REPORT and WIND are ArduPilot-only; the sim refuses them on PX4 (see [`Streams::set_interval`]).
pub const STREAMABLE: [u32; 14] = [
    ID_HEARTBEAT,
    ID_SYS_STATUS,
    ID_SYSTEM_TIME,
    ID_GPS_RAW_INT,
    ID_ATTITUDE,
    ID_LOCAL_POSITION_NED,
    ID_GLOBAL_POSITION_INT,
    ID_MISSION_CURRENT,
    ID_VFR_HUD,
    ID_BATTERY_STATUS,
    ID_HOME_POSITION,
    ID_EXTENDED_SYS_STATE,
    ID_EKF_STATUS_REPORT,
    ID_WIND,
];

#[derive(Debug, Clone, Copy)]
struct Entry {
    interval_ms: u64,
    next_due_ms: u64,
}

#[derive(Debug, Clone)]
pub struct Streams {
    profile: Profile,
    defaults: BTreeMap<u32, u64>,
    active: BTreeMap<u32, Entry>,
}

impl Streams {
    pub fn new(profile: Profile) -> Self {
        let mut defaults = BTreeMap::new();
        defaults.insert(ID_HEARTBEAT, 1000);
        match profile {
            Profile::ArduCopter => {}
            Profile::ArduPlane => {
                for id in [
                    ID_SYS_STATUS,
                    ID_SYSTEM_TIME,
                    ID_GPS_RAW_INT,
                    ID_ATTITUDE,
                    ID_LOCAL_POSITION_NED,
                    ID_GLOBAL_POSITION_INT,
                    ID_MISSION_CURRENT,
                    ID_VFR_HUD,
                    ID_BATTERY_STATUS,
                    ID_EKF_STATUS_REPORT,
                ] {
                    defaults.insert(id, 1000);
                }
            }
            // PX4's onboard link (mavlink mode "onboard"), as measured.
            Profile::Px4Quad => {
                for (id, ms) in [
                    (ID_SYS_STATUS, 200),
                    (ID_SYSTEM_TIME, 1000),
                    (ID_GPS_RAW_INT, 125),
                    (ID_ATTITUDE, 10),
                    (ID_LOCAL_POSITION_NED, 33),
                    (ID_GLOBAL_POSITION_INT, 20),
                    (ID_MISSION_CURRENT, 1000),
                    (ID_VFR_HUD, 100),
                    (ID_BATTERY_STATUS, 2000),
                    (ID_HOME_POSITION, 2000),
                    (ID_EXTENDED_SYS_STATE, 200),
                ] {
                    defaults.insert(id, ms);
                }
            }
        }
        let active = defaults
            .iter()
            .map(|(&id, &ms)| {
                (
                    id,
                    Entry {
                        interval_ms: ms,
                        next_due_ms: 0,
                    },
                )
            })
            .collect();
        Streams {
            profile,
            defaults,
            active,
        }
    }

    /// Applies MAV_CMD_SET_MESSAGE_INTERVAL semantics: `interval_us` -1 stops,
    /// 0 restores the default, >0 sets. Returns false for an id that cannot stream.
    pub fn set_interval(&mut self, id: u32, interval_us: f32, now_ms: u64) -> bool {
        // PX4 sends MISSION_CURRENT from its mission manager, not as a configurable stream.
        if !self.can_send(id) || (self.profile == Profile::Px4Quad && id == ID_MISSION_CURRENT) {
            return false;
        }
        if interval_us < 0.0 {
            self.active.remove(&id);
        } else if interval_us == 0.0 {
            match self.defaults.get(&id) {
                Some(&ms) => {
                    self.active.insert(
                        id,
                        Entry {
                            interval_ms: ms,
                            next_due_ms: now_ms,
                        },
                    );
                }
                None => {
                    self.active.remove(&id);
                }
            }
        } else {
            let ms = ((f64::from(interval_us) / 1000.0).round() as u64).max(1);
            // The first goes out at the next step, one period before the
            // second: due at the command's own step, it went out with the
            // next one as a pair of the same time_boot_ms, which real
            // ArduCopter never sends (measured at 10, 50 and 100 Hz).
            self.active.insert(
                id,
                Entry {
                    interval_ms: ms,
                    next_due_ms: now_ms + 1,
                },
            );
        }
        true
    }

    /// Whether this firmware can stream or send `id` at all.
    pub fn can_send(&self, id: u32) -> bool {
        STREAMABLE.contains(&id)
            && (!matches!(id, ID_EKF_STATUS_REPORT | ID_WIND) || self.profile.is_ardupilot())
    }

    /// The interval in µs currently in force for `id` (-1 if not streamed) — MESSAGE_INTERVAL.
    pub fn interval_us(&self, id: u32) -> i32 {
        self.active
            .get(&id)
            .map_or(-1, |e| (e.interval_ms * 1000) as i32)
    }

    /// Ids due at `now_ms`, advancing their schedules; a stream faster than the caller's step
    /// is due several times (PX4 streams ATTITUDE at 100 Hz).
    pub fn due(&mut self, now_ms: u64) -> Vec<u32> {
        let mut out = Vec::new();
        for (&id, e) in self.active.iter_mut() {
            if now_ms < e.next_due_ms {
                continue;
            }
            if now_ms - e.next_due_ms > 4 * e.interval_ms.max(20) {
                // Far behind (a new interval, a long gap): send once and restart the schedule.
                out.push(id);
                e.next_due_ms = now_ms + e.interval_ms;
                continue;
            }
            while now_ms >= e.next_due_ms {
                out.push(id);
                e.next_due_ms += e.interval_ms;
            }
        }
        out
    }
}
