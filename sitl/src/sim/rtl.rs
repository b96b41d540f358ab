//! Return to launch: the climb, return, loiter-above and descent stages (a plane circles).
//! The [`Rtl`] in progress sits in [`Nav`] beside the other mode targets.

use super::*;

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum RtlStage {
    Climb,
    Return,
    LoiterAbove {
        until_ms: u64,
    },
    Descend,
    /// Fixed-wing: circle the return point forever.
    Circle,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Rtl {
    pub(super) stage: RtlStage,
    pub(super) target: (f64, f64),
    pub(super) alt_m: f64,
    pub(super) start: (f64, f64),
}

impl Sim {
    pub(super) fn new_rtl(&mut self) -> Rtl {
        let here = self.kin.pos_ne();
        let mut target = self.place.home_local();
        let mut dest_off = self.place.home.alt_amsl_m - self.place.origin.alt_amsl_m;
        if self.is_ap() {
            let include_home = self.params.get_or("RALLY_INCL_HOME", 1.0) != 0.0;
            let mut best = if include_home {
                Some(dist_m(here, target))
            } else {
                None
            };
            for r in self.missions.list(ListKind::Rally) {
                let p = to_local_m(&self.place.origin, geo::e7_to_deg(r.x), geo::e7_to_deg(r.y));
                let d = dist_m(here, p);
                if best.is_none_or(|b| d < b) {
                    best = Some(d);
                    target = p;
                }
            }
        } else if let Some((p, off)) = self.px4_safe_point(here, target) {
            (target, dest_off) = (p, off);
        }
        let (alt_m, circles) =
            firmware::rtl_altitude_m(self.profile, &self.params, dest_off, self.kin.alt_m);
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
        let Some(mut rtl) = self.nav.rtl else {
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
        self.nav.rtl = Some(rtl);
        if descending && self.profile == Profile::Px4Quad {
            self.text(MavSeverity::MAV_SEVERITY_INFO, "RTL: land at destination");
        }
        g
    }

    /// PX4's RTL (`RTL::findRtlDestination`, RTL_TYPE 0): the nearest rally
    /// point more than 10 m from home wins when it is 2 m nearer than home.
    /// PX4 reads a rally point's position only in frame GLOBAL or
    /// GLOBAL_RELATIVE_ALT, as stored from the upload; for any other frame it
    /// says "RTL: unsupported MAV_FRAME" for each such point it weighs, and
    /// when that point wins it flies to a destination it never set (real PX4
    /// flew 1.3 km off). The simulated vehicle cannot follow stale memory: it
    /// says the same and goes home, so a flight that expected the rally point
    /// still fails. Returns the destination and its altitude above the origin.
    fn px4_safe_point(&mut self, here: (f64, f64), home: (f64, f64)) -> Option<((f64, f64), f64)> {
        let mut best = dist_m(here, home);
        let mut chosen = None;
        let mut unsupported = 0;
        for r in self.missions.list(ListKind::Rally).to_vec() {
            if r.command != MavCmd::MAV_CMD_NAV_RALLY_POINT {
                continue;
            }
            let p = to_local_m(&self.place.origin, geo::e7_to_deg(r.x), geo::e7_to_deg(r.y));
            if dist_m(p, home) <= 10.0 {
                continue;
            }
            let readable = matches!(
                r.frame,
                MavFrame::MAV_FRAME_GLOBAL | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
            );
            if !readable {
                unsupported += 1;
            }
            let d = dist_m(here, p);
            if d + 2.0 < best {
                best = d;
                chosen = readable.then(|| (p, self.place.alt_from_frame(r.frame, f64::from(r.z))));
            }
        }
        for _ in 0..unsupported {
            self.text(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "RTL: unsupported MAV_FRAME",
            );
        }
        chosen
    }

    /// PX4's RTL announcements.
    pub(super) fn px4_rtl_texts(&mut self) {
        let Some(rtl) = self.nav.rtl else { return };
        let home_off = self.place.home.alt_amsl_m - self.place.origin.alt_amsl_m;
        let above = (rtl.alt_m - home_off).round() as i64;
        let amsl = (self.place.origin.alt_amsl_m + rtl.alt_m).round() as i64;
        self.text(MavSeverity::MAV_SEVERITY_INFO, "Returning to launch");
        self.text(
            MavSeverity::MAV_SEVERITY_INFO,
            &format!("RTL: start return at {amsl} m ({above} m above destination)"),
        );
    }
}
