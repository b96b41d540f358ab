//! What the vehicle is trying to do this step in its current mode, for the kinematic model.
//! [`Nav`] holds the mode and every target outside AUTO (guided, hold, RTL), which the commands
//! set and this module reads.

use super::*;

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum GuidedTarget {
    Takeoff {
        alt_m: f64,
    },
    GoTo {
        north_m: f64,
        east_m: f64,
        alt_m: f64,
    },
}

/// The flight mode and what it steers towards outside AUTO: the guided target, the hold
/// point, the RTL, and the airframe's limits and memory for the kinematic model.
#[derive(Debug)]
pub(super) struct Nav {
    pub(super) mode: FlightMode,
    pub(super) guided: Option<GuidedTarget>,
    pub(super) guided_speed_m_s: Option<f64>,
    pub(super) hold_point: (f64, f64, f64),
    pub(super) rtl: Option<Rtl>,
    pub(super) plane_mem: PlaneMemory,
    pub(super) limits: Limits,
}

impl Nav {
    pub(super) fn new(profile: Profile, mode: FlightMode) -> Self {
        Nav {
            mode,
            guided: None,
            guided_speed_m_s: None,
            hold_point: (0.0, 0.0, 0.0),
            rtl: None,
            plane_mem: PlaneMemory::default(),
            limits: if profile == Profile::ArduPlane {
                Limits::plane()
            } else {
                Limits::copter()
            },
        }
    }
}

impl Sim {
    pub(super) fn guidance(&mut self) -> Guidance {
        if !self.arming.armed {
            return Guidance::Idle;
        }
        let speed = self
            .nav
            .guided_speed_m_s
            .unwrap_or_else(|| self.cruise_speed());
        match self.nav.mode {
            FlightMode::Stabilize | FlightMode::Initialising => {
                if self.kin.on_ground {
                    Guidance::Idle
                } else {
                    self.hold_guidance(
                        self.nav.hold_point.0,
                        self.nav.hold_point.1,
                        self.nav.hold_point.2,
                        None,
                    )
                }
            }
            FlightMode::Manual => {
                if self.kin.on_ground {
                    Guidance::Idle
                } else {
                    let h = self.kin.heading_rad;
                    Guidance::GoTo {
                        north_m: self.kin.north_m + 1000.0 * h.cos(),
                        east_m: self.kin.east_m + 1000.0 * h.sin(),
                        alt_m: self.kin.alt_m,
                        speed_m_s: self.cruise_speed(),
                    }
                }
            }
            FlightMode::Guided
            | FlightMode::Loiter
            | FlightMode::Takeoff
            | FlightMode::Position => match self.nav.guided {
                Some(GuidedTarget::Takeoff { alt_m }) => {
                    if !self.kin.on_ground && self.kin.alt_m >= alt_m - 0.3 {
                        self.nav.guided = None;
                        self.nav.hold_point = (self.kin.north_m, self.kin.east_m, alt_m);
                        if self.nav.mode == FlightMode::Takeoff {
                            self.nav.mode = FlightMode::Loiter;
                        }
                        self.hold_guidance(
                            self.nav.hold_point.0,
                            self.nav.hold_point.1,
                            alt_m,
                            None,
                        )
                    } else {
                        Guidance::Takeoff { alt_m }
                    }
                }
                Some(GuidedTarget::GoTo {
                    north_m,
                    east_m,
                    alt_m,
                }) => {
                    if self.kin.on_ground {
                        Guidance::Idle
                    } else if self.profile == Profile::ArduPlane {
                        Guidance::Loiter {
                            north_m,
                            east_m,
                            alt_m,
                            radius_m: self.loiter_radius(None),
                        }
                    } else {
                        Guidance::GoTo {
                            north_m,
                            east_m,
                            alt_m,
                            speed_m_s: speed,
                        }
                    }
                }
                None => {
                    if self.kin.on_ground {
                        Guidance::Idle
                    } else {
                        self.hold_guidance(
                            self.nav.hold_point.0,
                            self.nav.hold_point.1,
                            self.nav.hold_point.2,
                            None,
                        )
                    }
                }
            },
            FlightMode::Land => {
                if self.profile == Profile::ArduPlane {
                    self.hold_guidance(
                        self.nav.hold_point.0,
                        self.nav.hold_point.1,
                        self.nav.hold_point.2,
                        None,
                    )
                } else if self.kin.on_ground && !self.arming.airborne_since_arm {
                    Guidance::Idle
                } else {
                    Guidance::Land {
                        north_m: self.nav.hold_point.0,
                        east_m: self.nav.hold_point.1,
                    }
                }
            }
            FlightMode::Rtl => {
                if self.kin.on_ground && !self.arming.airborne_since_arm {
                    Guidance::Idle
                } else {
                    self.rtl_guidance()
                }
            }
            FlightMode::Auto => self.auto_guidance(),
        }
    }

    /// The scenario's wind, else ArduPilot SITL's SIM_WIND_SPD and
    /// SIM_WIND_DIR as the bench set them.
    pub(super) fn wind(&self) -> Option<crate::scenario::Wind> {
        let from_params = Some(crate::scenario::Wind {
            speed_m_s: self.params.get_or("SIM_WIND_SPD", 0.0),
            from_deg: self.params.get_or("SIM_WIND_DIR", 180.0),
        })
        .filter(|w| w.speed_m_s > 0.0);
        self.scripted.scenario.wind.or(from_params)
    }

    pub(super) fn drift(&self) -> Drift {
        let Some(w) = self.wind() else {
            return Drift::default();
        };
        let to = (w.from_deg + 180.0).to_radians();
        let d = Drift {
            vn_m_s: w.speed_m_s * to.cos(),
            ve_m_s: w.speed_m_s * to.sin(),
        };
        let position_hold = self.gps_ok();
        if self.profile == Profile::ArduPlane || !position_hold {
            if self.kin.on_ground {
                Drift::default()
            } else {
                d
            }
        } else {
            Drift::default()
        }
    }
}
