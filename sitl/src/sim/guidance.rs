//! What the vehicle is trying to do this step in its current mode, for the kinematic model.

use super::*;

impl Sim {
    pub(super) fn guidance(&mut self) -> Guidance {
        if !self.armed {
            return Guidance::Idle;
        }
        let speed = self.guided_speed_m_s.unwrap_or_else(|| self.cruise_speed());
        match self.mode {
            FlightMode::Stabilize | FlightMode::Initialising => {
                if self.kin.on_ground {
                    Guidance::Idle
                } else {
                    self.hold_guidance(
                        self.hold_point.0,
                        self.hold_point.1,
                        self.hold_point.2,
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
            | FlightMode::Position => match self.guided {
                Some(GuidedTarget::Takeoff { alt_m }) => {
                    if !self.kin.on_ground && self.kin.alt_m >= alt_m - 0.3 {
                        self.guided = None;
                        self.hold_point = (self.kin.north_m, self.kin.east_m, alt_m);
                        if self.mode == FlightMode::Takeoff {
                            self.mode = FlightMode::Loiter;
                        }
                        self.hold_guidance(self.hold_point.0, self.hold_point.1, alt_m, None)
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
                            self.hold_point.0,
                            self.hold_point.1,
                            self.hold_point.2,
                            None,
                        )
                    }
                }
            },
            FlightMode::Land => {
                if self.profile == Profile::ArduPlane {
                    self.hold_guidance(
                        self.hold_point.0,
                        self.hold_point.1,
                        self.hold_point.2,
                        None,
                    )
                } else if self.kin.on_ground && !self.airborne_since_arm {
                    Guidance::Idle
                } else {
                    Guidance::Land {
                        north_m: self.hold_point.0,
                        east_m: self.hold_point.1,
                    }
                }
            }
            FlightMode::Rtl => {
                if self.kin.on_ground && !self.airborne_since_arm {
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
        self.scenario.wind.or(from_params)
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
