//! The flight states and airframe variants of the executor.
//!
//! The two variants walk different sequences (a multirotor arms and takes
//! off under our command; a plane is armed by its pilot and takes off inside
//! AUTO), so the sequences are written down here once and everything else,
//! including the tests, asks this module what comes next.

use serde::{Deserialize, Serialize};

pub use crate::vocab::Variant;

/// Where the executor is in the mission lifecycle (seed §4).
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum FlightState {
    Disconnected,
    Connected,
    HealthOk,
    BitOk,
    Armed,
    TakeOff,
    MissionUploaded,
    WaitAuto,
    FlyMission,
    Land,
    PostFlightSync,
    Done,
}

impl FlightState {
    /// Every state, in declaration order.
    pub const ALL: [FlightState; 12] = [
        FlightState::Disconnected,
        FlightState::Connected,
        FlightState::HealthOk,
        FlightState::BitOk,
        FlightState::Armed,
        FlightState::TakeOff,
        FlightState::MissionUploaded,
        FlightState::WaitAuto,
        FlightState::FlyMission,
        FlightState::Land,
        FlightState::PostFlightSync,
        FlightState::Done,
    ];

    /// The seed's spelling, e.g. `"FLY_MISSION"`.
    pub const fn as_str(self) -> &'static str {
        match self {
            FlightState::Disconnected => "DISCONNECTED",
            FlightState::Connected => "CONNECTED",
            FlightState::HealthOk => "HEALTH_OK",
            FlightState::BitOk => "BIT_OK",
            FlightState::Armed => "ARMED",
            FlightState::TakeOff => "TAKE_OFF",
            FlightState::MissionUploaded => "MISSION_UPLOADED",
            FlightState::WaitAuto => "WAIT_AUTO",
            FlightState::FlyMission => "FLY_MISSION",
            FlightState::Land => "LAND",
            FlightState::PostFlightSync => "POST_FLIGHT_SYNC",
            FlightState::Done => "DONE",
        }
    }
}

impl std::fmt::Display for FlightState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl Variant {
    /// The nominal state sequence of a whole flight on this variant.
    pub const fn sequence(self) -> &'static [FlightState] {
        use FlightState::*;
        match self {
            Variant::Multirotor => &[
                Disconnected,
                Connected,
                HealthOk,
                BitOk,
                Armed,
                TakeOff,
                MissionUploaded,
                FlyMission,
                Land,
                PostFlightSync,
                Done,
            ],
            Variant::FixedWing => &[
                Disconnected,
                Connected,
                HealthOk,
                BitOk,
                MissionUploaded,
                WaitAuto,
                FlyMission,
                Land,
                PostFlightSync,
                Done,
            ],
        }
    }

    /// Position of `state` in this variant's sequence, or `None` for a state
    /// the variant never enters (ARMED/TAKE_OFF on a plane, WAIT_AUTO on a
    /// multirotor).
    pub fn rank(self, state: FlightState) -> Option<usize> {
        self.sequence().iter().position(|s| *s == state)
    }

    /// Whether `state` lies at or past BIT_OK in this variant's sequence.
    pub fn is_past_bit(self, state: FlightState) -> bool {
        match (self.rank(state), self.rank(FlightState::BitOk)) {
            (Some(s), Some(b)) => s >= b,
            _ => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequences_follow_the_seed() {
        let names = |v: Variant| {
            v.sequence()
                .iter()
                .map(|s| s.as_str())
                .collect::<Vec<_>>()
                .join(" → ")
        };
        assert_eq!(
            names(Variant::Multirotor),
            "DISCONNECTED → CONNECTED → HEALTH_OK → BIT_OK → ARMED → TAKE_OFF → MISSION_UPLOADED → FLY_MISSION → LAND → POST_FLIGHT_SYNC → DONE"
        );
        assert_eq!(
            names(Variant::FixedWing),
            "DISCONNECTED → CONNECTED → HEALTH_OK → BIT_OK → MISSION_UPLOADED → WAIT_AUTO → FLY_MISSION → LAND → POST_FLIGHT_SYNC → DONE"
        );
        assert_eq!(Variant::FixedWing.rank(FlightState::Armed), None);
        assert!(Variant::Multirotor.is_past_bit(FlightState::Armed));
        assert!(!Variant::Multirotor.is_past_bit(FlightState::HealthOk));
    }
}
