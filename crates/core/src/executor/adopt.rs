//! Adopting a flight already in progress when the daemon (re)starts.
//!
//! A companion computer can reboot mid-flight. The executor must then never
//! arm or take off again: it reads the vehicle's first telemetry after link
//! up and picks the state that supervises what the vehicle is already doing.
//! This module is only that decision, so it can be tested on its own.

use crate::executor::state::Variant;
use crate::telemetry::{FlightMode, LandedState, Telemetry};

/// What the first telemetry says about a flight already under way.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Adoption {
    /// Disarmed: start the normal lifecycle.
    NotNeeded,
    /// Airborne in AUTO: supervise the mission on board as ours.
    FlyMission,
    /// Airborne in RTL or LAND: supervise the landing.
    Land,
    /// Airborne in GUIDED, LOITER or PX4 TAKEOFF: upload our plan, then
    /// switch to AUTO.
    UploadThenAuto,
    /// Airborne under a pilot (MANUAL or an unknown mode): upload our plan
    /// but leave the switch to AUTO to the pilot.
    UploadThenWaitForPilot,
    /// Armed on the ground: not a flight yet. The normal lifecycle runs,
    /// BIT included; its arming step finds the vehicle armed and sends no
    /// Arm.
    ArmedOnGround,
}

impl Adoption {
    pub fn airborne(self) -> bool {
        !matches!(self, Adoption::NotNeeded | Adoption::ArmedOnGround)
    }
}

/// Whether `t` shows an armed vehicle in the air: the landed state says so,
/// or it is unknown and the vehicle is above `airborne_alt_m`.
pub fn is_airborne(t: &Telemetry, airborne_alt_m: f64) -> bool {
    if !t.armed {
        return false;
    }
    match t.landed {
        LandedState::InAir | LandedState::Takeoff | LandedState::Landing => true,
        LandedState::OnGround => false,
        LandedState::Unknown => t.position.is_some_and(|p| p.alt_rel_m > airborne_alt_m),
    }
}

/// Whether `t` holds enough to judge [`is_airborne`]: a disarmed vehicle
/// needs nothing more; an armed one needs a landed state or a position.
/// The first snapshot after link up often has only the HEARTBEAT's
/// armed flag and mode, and must not be read as "armed on the ground".
pub fn can_tell_airborne(t: &Telemetry) -> bool {
    !t.armed || t.landed != LandedState::Unknown || t.position.is_some()
}

/// The adoption the first telemetry after link up calls for.
pub fn classify(t: &Telemetry, _variant: Variant, airborne_alt_m: f64) -> Adoption {
    if !t.armed {
        return Adoption::NotNeeded;
    }
    if !is_airborne(t, airborne_alt_m) {
        return Adoption::ArmedOnGround;
    }
    match t.mode {
        Some(FlightMode::Auto) => Adoption::FlyMission,
        Some(FlightMode::Rtl | FlightMode::Land) => Adoption::Land,
        Some(FlightMode::Guided | FlightMode::Loiter | FlightMode::Takeoff) => {
            Adoption::UploadThenAuto
        }
        Some(FlightMode::Manual | FlightMode::Initialising | FlightMode::Other { .. }) | None => {
            Adoption::UploadThenWaitForPilot
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::telemetry::GlobalPosition;

    fn telemetry(armed: bool, landed: LandedState, alt_rel_m: f64, mode: FlightMode) -> Telemetry {
        Telemetry {
            armed,
            landed,
            mode: Some(mode),
            position: Some(GlobalPosition {
                lat_deg: -35.0,
                lon_deg: 149.0,
                alt_amsl_m: 600.0 + alt_rel_m,
                alt_rel_m,
                vel_north_m_s: 0.0,
                vel_east_m_s: 0.0,
                vel_down_m_s: 0.0,
                heading_deg: None,
            }),
            ..Telemetry::default()
        }
    }

    #[test]
    fn mode_picks_the_adopted_state() {
        let v = Variant::Multirotor;
        let air = |m| classify(&telemetry(true, LandedState::InAir, 30.0, m), v, 2.0);
        assert_eq!(air(FlightMode::Auto), Adoption::FlyMission);
        assert_eq!(air(FlightMode::Rtl), Adoption::Land);
        assert_eq!(air(FlightMode::Land), Adoption::Land);
        assert_eq!(air(FlightMode::Guided), Adoption::UploadThenAuto);
        assert_eq!(air(FlightMode::Loiter), Adoption::UploadThenAuto);
        assert_eq!(air(FlightMode::Manual), Adoption::UploadThenWaitForPilot);
    }

    #[test]
    fn unknown_landed_state_falls_back_to_altitude() {
        let v = Variant::FixedWing;
        assert_eq!(
            classify(
                &telemetry(true, LandedState::Unknown, 10.0, FlightMode::Auto),
                v,
                2.0
            ),
            Adoption::FlyMission
        );
        assert_eq!(
            classify(
                &telemetry(true, LandedState::Unknown, 0.5, FlightMode::Auto),
                v,
                2.0
            ),
            Adoption::ArmedOnGround
        );
        assert_eq!(
            classify(
                &telemetry(false, LandedState::InAir, 30.0, FlightMode::Auto),
                v,
                2.0
            ),
            Adoption::NotNeeded
        );
    }
}
