//! The AUTO executor: walks the stored mission item by item, starts and verifies each one,
//! reports MISSION_CURRENT and MISSION_ITEM_REACHED the way the firmware does, and ends the mission.

use super::*;

impl Sim {
    pub(super) fn first_index(&self) -> u16 {
        if self.is_ap() { 1 } else { 0 }
    }

    pub(super) fn set_current(&mut self, seq: u16) -> bool {
        let count = self.missions.wire_count(ListKind::Mission);
        if seq >= count || count == 0 {
            return false;
        }
        self.jump_to(seq.max(self.first_index()));
        true
    }

    pub(super) fn jump_to(&mut self, seq: u16) {
        self.auto.current = seq;
        self.auto.run = None;
        self.auto.complete = false;
        self.auto.px4_repeat_reached = None;
        self.rtl = None;
    }

    pub(super) fn item_target(&self, it: &Item) -> (f64, f64, f64) {
        let (n, e) = if it.x == 0 && it.y == 0 {
            self.kin.pos_ne()
        } else {
            to_local_m(&self.origin, geo::e7_to_deg(it.x), geo::e7_to_deg(it.y))
        };
        let alt = if it.z == 0.0 && it.command != MavCmd::MAV_CMD_NAV_LAND {
            self.kin.alt_m
        } else {
            self.alt_from_frame(it.frame, f64::from(it.z))
        };
        (n, e, alt)
    }

    pub(super) fn cruise_speed(&self) -> f64 {
        match self.profile {
            Profile::ArduCopter => self.params.get_or("WPNAV_SPEED", 1000.0) / 100.0,
            Profile::ArduPlane => self.params.get_or("AIRSPEED_CRUISE", 22.0),
            Profile::Px4Quad => self.params.get_or("MPC_XY_CRUISE", 5.0),
        }
    }

    pub(super) fn wp_radius(&self, it: &Item) -> f64 {
        if it.param2 > 0.0 && self.profile != Profile::Px4Quad {
            return f64::from(it.param2);
        }
        match self.profile {
            Profile::ArduCopter => self.params.get_or("WPNAV_RADIUS", 200.0) / 100.0,
            Profile::ArduPlane => self.params.get_or("WP_RADIUS", 90.0),
            Profile::Px4Quad => self.params.get_or("NAV_ACC_RAD", 2.0),
        }
    }

    pub(super) fn loiter_radius(&self, it: Option<&Item>) -> f64 {
        if let Some(it) = it
            && it.param3.abs() > 1.0
        {
            return f64::from(it.param3.abs());
        }
        self.params.get_or("WP_LOITER_RAD", 80.0)
    }

    pub(super) fn hold_guidance(&self, n: f64, e: f64, alt: f64, it: Option<&Item>) -> Guidance {
        if self.profile == Profile::ArduPlane {
            Guidance::Loiter {
                north_m: n,
                east_m: e,
                alt_m: alt,
                radius_m: self.loiter_radius(it),
            }
        } else {
            Guidance::GoTo {
                north_m: n,
                east_m: e,
                alt_m: alt,
                speed_m_s: self.cruise_speed(),
            }
        }
    }

    pub(super) fn send_reached(&mut self, seq: u16) {
        self.outbox.push(MavMessage::MISSION_ITEM_REACHED(
            MISSION_ITEM_REACHED_DATA { seq },
        ));
    }

    pub(super) fn auto_guidance(&mut self) -> Guidance {
        if !self.armed {
            return Guidance::Idle;
        }
        let items: Vec<Item> = self.missions.list(ListKind::Mission).to_vec();
        if self.auto.current < self.first_index() {
            self.auto.current = self.first_index();
        }
        for _ in 0..64 {
            if self.auto.complete {
                return self.hold_guidance(
                    self.hold_point.0,
                    self.hold_point.1,
                    self.hold_point.2,
                    None,
                );
            }
            let cur = self.auto.current;
            let Some(it) = items.get(usize::from(cur)).cloned() else {
                self.mission_end(items.len());
                if self.mode != FlightMode::Auto {
                    return self.mode_guidance_simple();
                }
                continue;
            };
            let cmd = it.command as u32;
            if !is_nav(cmd) {
                self.do_command(&it);
                if self.auto.current == cur {
                    self.auto.current = cur + 1;
                }
                continue;
            }
            if self.auto.run.is_none() {
                let run = self.start_item(&it);
                self.auto.run = Some(run);
            }
            match self.verify_item(&it) {
                Some(g) => return g,
                None => {
                    self.send_reached(cur);
                    self.auto.run = None;
                    self.rtl = None;
                    if self.auto.current == cur {
                        self.auto.current = cur + 1;
                    }
                    if !self.armed {
                        return Guidance::Idle;
                    }
                }
            }
        }
        self.hold_guidance(self.kin.north_m, self.kin.east_m, self.kin.alt_m, None)
    }

    pub(super) fn mode_guidance_simple(&self) -> Guidance {
        self.hold_guidance(self.kin.north_m, self.kin.east_m, self.kin.alt_m, None)
    }

    pub(super) fn do_command(&mut self, it: &Item) {
        match it.command {
            MavCmd::MAV_CMD_DO_CHANGE_SPEED => {
                if it.param2 > 0.0 {
                    self.auto.speed_override_m_s = Some(f64::from(it.param2));
                }
            }
            MavCmd::MAV_CMD_DO_JUMP => {
                let target = it.param1.max(0.0) as u16;
                let repeat = it.param2 as i32;
                let done = self.auto.jumps_done.entry(it.seq).or_insert(0);
                if repeat < 0 || i32::from(*done) < repeat {
                    *done += 1;
                    self.auto.current = target.max(self.first_index());
                    self.auto.run = None;
                }
            }
            _ => {}
        }
    }

    pub(super) fn start_item(&mut self, it: &Item) -> ItemRun {
        let (n, e, alt) = self.item_target(it);
        let speed = self
            .auto
            .speed_override_m_s
            .unwrap_or_else(|| self.cruise_speed());
        match it.command {
            MavCmd::MAV_CMD_NAV_TAKEOFF => {
                self.plane_mem = PlaneMemory::default();
                let alt = self.alt_from_frame(it.frame, f64::from(it.z));
                ItemRun::Active(Guidance::Takeoff { alt_m: alt })
            }
            MavCmd::MAV_CMD_NAV_LAND => {
                self.plane_mem = PlaneMemory::default();
                if self.profile.is_multirotor() && dist_m(self.kin.pos_ne(), (n, e)) > 2.0 {
                    ItemRun::Approach { n, e }
                } else {
                    ItemRun::Active(Guidance::Land {
                        north_m: n,
                        east_m: e,
                    })
                }
            }
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => {
                self.rtl = Some(self.new_rtl());
                ItemRun::Rtl
            }
            MavCmd::MAV_CMD_NAV_LOITER_UNLIM
            | MavCmd::MAV_CMD_NAV_LOITER_TIME
            | MavCmd::MAV_CMD_NAV_LOITER_TURNS
            | MavCmd::MAV_CMD_NAV_WAYPOINT => ItemRun::Active(Guidance::GoTo {
                north_m: n,
                east_m: e,
                alt_m: alt,
                speed_m_s: speed,
            }),
            MavCmd::MAV_CMD_NAV_DELAY => ItemRun::Holding {
                until_ms: self.now_ms + (it.param1.max(0.0) * 1000.0) as u64,
                g: self.hold_guidance(self.kin.north_m, self.kin.east_m, self.kin.alt_m, None),
            },
            _ => ItemRun::Active(Guidance::GoTo {
                north_m: n,
                east_m: e,
                alt_m: alt,
                speed_m_s: speed,
            }),
        }
    }

    /// Returns the guidance while the item runs, or None when it is complete.
    pub(super) fn verify_item(&mut self, it: &Item) -> Option<Guidance> {
        let run = self.auto.run?;
        let (n, e, alt) = self.item_target_fixed(it);
        match run {
            ItemRun::Active(g) => match it.command {
                MavCmd::MAV_CMD_NAV_TAKEOFF => {
                    let Guidance::Takeoff { alt_m } = g else {
                        return None;
                    };
                    let tol = if self.profile == Profile::ArduPlane {
                        1.0
                    } else {
                        0.3
                    };
                    if !self.kin.on_ground && self.kin.alt_m >= alt_m - tol {
                        None
                    } else {
                        Some(g)
                    }
                }
                MavCmd::MAV_CMD_NAV_LAND => {
                    if self.kin.on_ground
                        && self.airborne_since_arm
                        && self.kin.ground_speed_m_s() < 0.5
                    {
                        None
                    } else {
                        Some(g)
                    }
                }
                MavCmd::MAV_CMD_NAV_LOITER_UNLIM => {
                    if self.arrived(it, n, e, alt) {
                        let hg = self.hold_guidance(n, e, alt, Some(it));
                        self.auto.run = Some(ItemRun::Holding {
                            until_ms: u64::MAX,
                            g: hg,
                        });
                        Some(hg)
                    } else {
                        Some(g)
                    }
                }
                _ => {
                    if self.arrived(it, n, e, alt) {
                        let hold_s = match it.command {
                            MavCmd::MAV_CMD_NAV_WAYPOINT if self.profile != Profile::ArduPlane => {
                                f64::from(it.param1.max(0.0))
                            }
                            MavCmd::MAV_CMD_NAV_LOITER_TIME => f64::from(it.param1.max(0.0)),
                            MavCmd::MAV_CMD_NAV_LOITER_TURNS => {
                                let r = self.loiter_radius(Some(it));
                                let v = self.cruise_speed().max(1.0);
                                f64::from(it.param1.max(0.0)) * std::f64::consts::TAU * r / v
                            }
                            _ => 0.0,
                        };
                        if hold_s <= 0.0 {
                            return None;
                        }
                        let hg = self.hold_guidance(n, e, alt, Some(it));
                        self.auto.run = Some(ItemRun::Holding {
                            until_ms: self.now_ms + (hold_s * 1000.0) as u64,
                            g: hg,
                        });
                        Some(hg)
                    } else {
                        Some(g)
                    }
                }
            },
            ItemRun::Holding { until_ms, g } => {
                if self.now_ms >= until_ms {
                    None
                } else {
                    Some(g)
                }
            }
            ItemRun::Approach { n, e } => {
                if dist_m(self.kin.pos_ne(), (n, e)) <= 1.0 {
                    let g = Guidance::Land {
                        north_m: n,
                        east_m: e,
                    };
                    self.auto.run = Some(ItemRun::Active(g));
                    Some(g)
                } else {
                    Some(Guidance::GoTo {
                        north_m: n,
                        east_m: e,
                        alt_m: self.kin.alt_m,
                        speed_m_s: self.cruise_speed(),
                    })
                }
            }
            ItemRun::Rtl => {
                if !self.armed {
                    return None;
                }
                Some(self.rtl_guidance())
            }
        }
    }

    /// Item target with `0,0` / zero altitude frozen at item start (stored in the run's guidance).
    pub(super) fn item_target_fixed(&self, it: &Item) -> (f64, f64, f64) {
        if let Some(ItemRun::Active(Guidance::GoTo {
            north_m,
            east_m,
            alt_m,
            ..
        })) = self.auto.run
        {
            return (north_m, east_m, alt_m);
        }
        if let Some(ItemRun::Holding {
            g:
                Guidance::GoTo {
                    north_m,
                    east_m,
                    alt_m,
                    ..
                },
            ..
        }) = self.auto.run
        {
            return (north_m, east_m, alt_m);
        }
        if let Some(ItemRun::Holding {
            g:
                Guidance::Loiter {
                    north_m,
                    east_m,
                    alt_m,
                    ..
                },
            ..
        }) = self.auto.run
        {
            return (north_m, east_m, alt_m);
        }
        self.item_target(it)
    }

    pub(super) fn arrived(&self, it: &Item, n: f64, e: f64, alt: f64) -> bool {
        let r = self.wp_radius(it);
        let dh = dist_m(self.kin.pos_ne(), (n, e));
        if self.profile == Profile::ArduPlane {
            dh <= r
        } else {
            (dh * dh + (alt - self.kin.alt_m).powi(2)).sqrt() <= r
        }
    }

    pub(super) fn mission_end(&mut self, len: usize) {
        self.auto.complete = true;
        self.auto.run = None;
        self.hold_point = (self.kin.north_m, self.kin.east_m, self.kin.alt_m);
        if self.auto.current as usize >= len && len > 0 {
            self.auto.current = (len - 1) as u16;
        }
        match self.profile {
            Profile::ArduCopter => {}
            Profile::ArduPlane => {
                if self.armed && !self.kin.on_ground {
                    self.text(
                        MavSeverity::MAV_SEVERITY_INFO,
                        "Mission complete, changing mode to RTL",
                    );
                    self.enter_mode(FlightMode::Rtl);
                }
            }
            Profile::Px4Quad => {
                if len > 0 {
                    self.auto.px4_repeat_reached = Some((len - 1) as u16);
                    self.auto.px4_last_repeat_ms = self.now_ms;
                }
                if self.armed && !self.kin.on_ground {
                    self.enter_mode(FlightMode::Loiter);
                }
            }
        }
    }

    pub(super) fn report_current(&mut self) {
        let cur = self.auto.current;
        if self.last_reported_current != Some(cur) {
            self.last_reported_current = Some(cur);
            if !self.missions.list(ListKind::Mission).is_empty() {
                self.send_message_by_id(streams::ID_MISSION_CURRENT);
            }
        }
        if let Some(seq) = self.auto.px4_repeat_reached
            && self.now_ms >= self.auto.px4_last_repeat_ms + 1000
        {
            self.auto.px4_last_repeat_ms = self.now_ms;
            self.send_reached(seq);
        }
    }
}
