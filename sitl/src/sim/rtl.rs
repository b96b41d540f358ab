//! Return to launch: the climb, return, loiter-above and descent stages (a plane circles).

use super::*;

impl Sim {
    pub(super) fn new_rtl(&self) -> Rtl {
        let here = self.kin.pos_ne();
        let mut target = self.home_local();
        if self.is_ap() {
            let include_home = self.params.get_or("RALLY_INCL_HOME", 1.0) != 0.0;
            let mut best = if include_home {
                Some(dist_m(here, target))
            } else {
                None
            };
            for r in self.missions.list(ListKind::Rally) {
                let p = to_local_m(&self.origin, geo::e7_to_deg(r.x), geo::e7_to_deg(r.y));
                let d = dist_m(here, p);
                if best.is_none_or(|b| d < b) {
                    best = Some(d);
                    target = p;
                }
            }
        }
        let home_off = self.home.alt_amsl_m - self.origin.alt_amsl_m;
        let (alt_m, circles) =
            firmware::rtl_altitude_m(self.profile, &self.params, home_off, self.kin.alt_m);
        let stage = if circles {
            RtlStage::Circle
        } else {
            RtlStage::Climb
        };
        Rtl {
            stage,
            target,
            alt_m,
            start: here,
        }
    }

    pub(super) fn rtl_guidance(&mut self) -> Guidance {
        let Some(mut rtl) = self.rtl else {
            return self.mode_guidance_simple();
        };
        let speed = self.cruise_speed();
        let mut descending = false;
        let g = loop {
            match rtl.stage {
                RtlStage::Climb => {
                    if self.kin.alt_m >= rtl.alt_m - 0.5 {
                        rtl.stage = RtlStage::Return;
                        continue;
                    }
                    break Guidance::GoTo {
                        north_m: rtl.start.0,
                        east_m: rtl.start.1,
                        alt_m: rtl.alt_m,
                        speed_m_s: speed,
                    };
                }
                RtlStage::Return => {
                    if dist_m(self.kin.pos_ne(), rtl.target) <= 2.0 {
                        let loiter_ms = firmware::rtl_loiter_ms(self.profile, &self.params);
                        rtl.stage = RtlStage::LoiterAbove {
                            until_ms: self.now_ms + loiter_ms,
                        };
                        continue;
                    }
                    break Guidance::GoTo {
                        north_m: rtl.target.0,
                        east_m: rtl.target.1,
                        alt_m: rtl.alt_m,
                        speed_m_s: speed,
                    };
                }
                RtlStage::LoiterAbove { until_ms } => {
                    if self.now_ms >= until_ms {
                        rtl.stage = RtlStage::Descend;
                        descending = true;
                        continue;
                    }
                    break Guidance::GoTo {
                        north_m: rtl.target.0,
                        east_m: rtl.target.1,
                        alt_m: rtl.alt_m,
                        speed_m_s: speed,
                    };
                }
                RtlStage::Descend => {
                    break Guidance::Land {
                        north_m: rtl.target.0,
                        east_m: rtl.target.1,
                    };
                }
                RtlStage::Circle => {
                    let r = match self.params.get_or("RTL_RADIUS", 0.0) {
                        x if x.abs() > 1.0 => x.abs(),
                        _ => self.params.get_or("WP_LOITER_RAD", 80.0),
                    };
                    break Guidance::Loiter {
                        north_m: rtl.target.0,
                        east_m: rtl.target.1,
                        alt_m: rtl.alt_m,
                        radius_m: r,
                    };
                }
            }
        };
        self.rtl = Some(rtl);
        if descending && self.profile == Profile::Px4Quad {
            self.text(MavSeverity::MAV_SEVERITY_INFO, "RTL: land at destination");
        }
        g
    }

    /// PX4's RTL announcements.
    pub(super) fn px4_rtl_texts(&mut self) {
        let Some(rtl) = self.rtl else { return };
        let home_off = self.home.alt_amsl_m - self.origin.alt_amsl_m;
        let above = (rtl.alt_m - home_off).round() as i64;
        let amsl = (self.origin.alt_amsl_m + rtl.alt_m).round() as i64;
        self.text(MavSeverity::MAV_SEVERITY_INFO, "Returning to launch");
        self.text(
            MavSeverity::MAV_SEVERITY_INFO,
            &format!("RTL: start return at {amsl} m ({above} m above destination)"),
        );
    }
}
