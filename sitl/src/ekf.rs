//! The estimator's health as ArduPilot reports it in EKF_STATUS_REPORT. A
//! companion cannot arm a copter in GUIDED until the EKF uses GPS, which happens
//! well after the SYS_STATUS pre-arm bit, so the flags are the readiness signal
//! it has to watch. This is a stage model of EKF3's `updateFilterStatus`, not a
//! filter: the stage follows from sim time, the readiness profile and GPS loss.

use mavlink::dialects::ardupilotmega::EkfStatusFlags as F;

use crate::config::Readiness;

/// EKF3 `posRetryTimeNoVel_ms`: GPS position times out after this without velocity aiding.
pub const POS_TIMEOUT_NO_VEL_S: f64 = 7.0;
/// EKF3 `posRetryTimeUseVel_ms`: the same when airspeed still aids velocity.
pub const POS_TIMEOUT_USE_VEL_S: f64 = 10.0;
/// EKF3 `tiltDriftTimeMax_ms`: with no aiding at all the EKF falls back to constant-position mode.
pub const TILT_DRIFT_MAX_S: f64 = 15.0;

const HEALTHY_VELOCITY_VARIANCE: f32 = 0.05;
const HEALTHY_POS_HORIZ_VARIANCE: f32 = 0.03;
const HEALTHY_POS_VERT_VARIANCE: f32 = 0.04;
const HEALTHY_COMPASS_VARIANCE: f32 = 0.02;
const HEALTHY_AIRSPEED_VARIANCE: f32 = 0.02;
const VARIANCE_GROWTH_PER_S: f32 = 0.1;
const VARIANCE_MAX: f32 = 1.0;

/// What the estimator model needs to know about the vehicle at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EkfInputs {
    pub time_s: f64,
    pub readiness: Readiness,
    /// Seconds since a scenario GPS loss began, while it lasts.
    pub gps_lost_for_s: Option<f64>,
    /// A fixed-wing in flight: airspeed fusion keeps velocity and relative position (dead reckoning).
    pub airspeed_aiding: bool,
}

/// Which of EKF3's aiding situations the vehicle is in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EkfStage {
    /// Not started: only UNINITIALIZED.
    Uninitialised,
    /// Started, tilt and yaw not aligned yet: no flags at all (ArduPlane shows this for a second).
    Aligning,
    /// Aligned without an origin (AID_NONE): constant-position mode, no horizontal position.
    ConstPos,
    /// Using GPS (AID_ABSOLUTE): absolute position, predicted positions valid.
    Absolute,
    /// GPS lost but not yet timed out: still claims absolute position, variances growing.
    GpsLostCoasting,
    /// GPS timed out, airspeed still fused: relative position only.
    DeadReckoning,
    /// GPS timed out without velocity aiding: no horizontal velocity or position.
    NoHorizontal,
}

/// The report's flags and variances (variances are EKF3's test-ratio square roots; <1 passes).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EkfReport {
    pub stage: EkfStage,
    pub flags: F,
    pub velocity_variance: f32,
    pub pos_horiz_variance: f32,
    pub pos_vert_variance: f32,
    pub compass_variance: f32,
    pub airspeed_variance: f32,
}

impl EkfReport {
    /// What Copter's `ekf_has_absolute_position` would say.
    pub fn has_absolute_position(&self) -> bool {
        self.flags.contains(F::EKF_POS_HORIZ_ABS) && !self.flags.contains(F::EKF_CONST_POS_MODE)
    }
}

pub fn stage(inp: &EkfInputs) -> EkfStage {
    if inp.time_s < inp.readiness.ekf_start_s {
        return EkfStage::Uninitialised;
    }
    if inp.time_s < inp.readiness.ekf_aligned_s {
        return EkfStage::Aligning;
    }
    let using_gps_from_s = inp.readiness.position_s;
    match inp.gps_lost_for_s {
        None if inp.time_s < using_gps_from_s => EkfStage::ConstPos,
        // GPS lost before the EKF ever used it: it simply stays without an origin.
        Some(lost_s) if inp.time_s - lost_s < using_gps_from_s => EkfStage::ConstPos,
        None => EkfStage::Absolute,
        Some(lost_s) => {
            let timeout_s = if inp.airspeed_aiding {
                POS_TIMEOUT_USE_VEL_S
            } else {
                POS_TIMEOUT_NO_VEL_S
            };
            if lost_s < timeout_s {
                EkfStage::GpsLostCoasting
            } else if inp.airspeed_aiding {
                EkfStage::DeadReckoning
            } else if lost_s < TILT_DRIFT_MAX_S {
                EkfStage::NoHorizontal
            } else {
                EkfStage::ConstPos
            }
        }
    }
}

pub fn report(inp: &EkfInputs) -> EkfReport {
    let stage = stage(inp);
    let aligned = F::EKF_ATTITUDE | F::EKF_VELOCITY_VERT | F::EKF_POS_VERT_ABS;
    let absolute = aligned
        | F::EKF_VELOCITY_HORIZ
        | F::EKF_POS_HORIZ_REL
        | F::EKF_POS_HORIZ_ABS
        | F::EKF_PRED_POS_HORIZ_REL
        | F::EKF_PRED_POS_HORIZ_ABS;
    let flags = match stage {
        EkfStage::Uninitialised => F::EKF_UNINITIALIZED,
        EkfStage::Aligning => F::empty(),
        EkfStage::ConstPos => aligned | F::EKF_VELOCITY_HORIZ | F::EKF_CONST_POS_MODE,
        EkfStage::Absolute | EkfStage::GpsLostCoasting => absolute,
        EkfStage::DeadReckoning => {
            aligned | F::EKF_VELOCITY_HORIZ | F::EKF_POS_HORIZ_REL | F::EKF_PRED_POS_HORIZ_REL
        }
        EkfStage::NoHorizontal => aligned,
    };
    let grown = |base: f32| {
        let lost_s = inp.gps_lost_for_s.unwrap_or(0.0) as f32;
        (base + VARIANCE_GROWTH_PER_S * lost_s).min(VARIANCE_MAX)
    };
    let (velocity_variance, pos_horiz_variance) = match stage {
        EkfStage::Uninitialised | EkfStage::Aligning => (0.0, 0.0),
        EkfStage::ConstPos | EkfStage::Absolute => {
            (HEALTHY_VELOCITY_VARIANCE, HEALTHY_POS_HORIZ_VARIANCE)
        }
        EkfStage::GpsLostCoasting | EkfStage::DeadReckoning | EkfStage::NoHorizontal => (
            grown(HEALTHY_VELOCITY_VARIANCE),
            grown(HEALTHY_POS_HORIZ_VARIANCE),
        ),
    };
    let initialised = !matches!(stage, EkfStage::Uninitialised | EkfStage::Aligning);
    EkfReport {
        stage,
        flags,
        velocity_variance,
        pos_horiz_variance,
        pos_vert_variance: if initialised {
            HEALTHY_POS_VERT_VARIANCE
        } else {
            0.0
        },
        compass_variance: if initialised {
            HEALTHY_COMPASS_VARIANCE
        } else {
            0.0
        },
        airspeed_variance: if inp.airspeed_aiding {
            HEALTHY_AIRSPEED_VARIANCE
        } else {
            0.0
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(time_s: f64, lost: Option<f64>, airspeed: bool) -> EkfReport {
        report(&EkfInputs {
            time_s,
            readiness: Readiness {
                ekf_start_s: 3.5,
                ekf_aligned_s: 4.8,
                position_s: 43.0,
                ..crate::firmware::readiness(
                    crate::config::Timing::ArduPilot,
                    crate::config::Profile::ArduCopter,
                )
            },
            gps_lost_for_s: lost,
            airspeed_aiding: airspeed,
        })
    }

    #[test]
    fn stages_match_the_values_ardupilot_sitl_shows() {
        assert_eq!(at(1.0, None, false).flags.bits(), 0x400);
        assert_eq!(at(4.0, None, false).flags.bits(), 0);
        assert_eq!(at(30.0, None, false).flags.bits(), 0xA7);
        assert_eq!(at(50.0, None, false).flags.bits(), 0x33F);
        assert!(at(50.0, None, false).has_absolute_position());
        assert!(!at(30.0, None, false).has_absolute_position());
    }

    #[test]
    fn gps_loss_times_out_like_ekf3() {
        assert!(at(60.0, Some(6.9), false).has_absolute_position());
        assert_eq!(at(60.0, Some(7.0), false).stage, EkfStage::NoHorizontal);
        assert_eq!(at(60.0, Some(15.0), false).flags.bits(), 0xA7);
        let plane = at(60.0, Some(12.0), true);
        assert_eq!(plane.stage, EkfStage::DeadReckoning);
        assert!(plane.flags.contains(F::EKF_POS_HORIZ_REL));
        assert!(!plane.flags.contains(F::EKF_POS_HORIZ_ABS));
        assert!(at(60.0, Some(12.0), false).pos_horiz_variance > 0.8);
        assert_eq!(at(50.0, Some(8.0), false).stage, EkfStage::ConstPos);
    }
}
