//! What mxd asks of an autopilot, said once for every layer.
//!
//! The executor decides on an [`Intent`], the link turns it into the
//! COMMAND_LONG/INT each autopilot expects, and the outcome comes back under
//! the [`OpId`] the executor gave that one attempt. The id is the only thing
//! that ties an answer to a question: the MAVLink command protocol carries
//! no transaction id, and the link may still be waiting for an ACK after the
//! executor has timed the attempt out and sent another, so matching answers
//! by their kind would credit a late answer to the retry.

use serde::{Deserialize, Serialize};

use crate::telemetry::FlightMode;

/// One thing mxd asks the autopilot to do. Altitudes are above home.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Intent {
    Arm,
    SetMode(FlightMode),
    /// Climb to `alt_m` in GUIDED (ArduPilot) or from HOLD (PX4).
    Takeoff {
        alt_m: f64,
    },
    ReturnToLaunch,
    /// Land where the vehicle is.
    Land,
    /// Jump to the mission's landing sequence (DO_LAND_START, fixed-wing).
    StartLanding,
    /// Make this plan item the current mission item.
    SetCurrent {
        plan_index: u16,
    },
    /// Start the mission from its first item.
    StartMission,
    /// Fly to a point and hold there: a ground station taking the vehicle
    /// somewhere.
    Reposition {
        lat_deg: f64,
        lon_deg: f64,
        alt_rel_m: f64,
    },
}

/// The id of one attempt at one operation (an autopilot command, an
/// upload, a BIT request, a post-flight push). Every attempt gets a fresh
/// one, a retry included; its outcome carries it back.
#[derive(
    Copy, Clone, Debug, Default, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize,
)]
pub struct OpId(pub u64);

impl std::fmt::Display for OpId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "op#{}", self.0)
    }
}

/// Hands out ids in order, starting at 1, so a replayed event sequence
/// produces the same ids.
#[derive(Clone, Debug, Default)]
pub struct OpIds {
    last: u64,
}

impl OpIds {
    pub fn new() -> OpIds {
        OpIds::default()
    }

    /// A fresh id, never handed out before by this source.
    pub fn mint(&mut self) -> OpId {
        self.last += 1;
        OpId(self.last)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_are_fresh_and_in_order() {
        let mut ids = OpIds::new();
        let a = ids.mint();
        let b = ids.mint();
        assert_eq!(a, OpId(1));
        assert!(b > a);
        assert_eq!(b.to_string(), "op#2");
    }
}
