//! The AUTO executor: walks the stored mission item by item, starts and verifies each one,
//! reports MISSION_CURRENT and MISSION_ITEM_REACHED the way the firmware does, and ends the mission.
//! Its state is [`AutoExec`], reset when the mission is replaced or cleared; the [`Leg`] inside it
//! survives a clear, as the vehicle's position and heading do.

use super::*;

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum ItemRun {
    /// Flying to / doing the item.
    Active(Guidance),
    /// Arrived; waiting until the hold time is over.
    Holding { until_ms: u64, g: Guidance },
    /// Copter NAV_LAND with a position: fly there first, then descend.
    Approach { n: f64, e: f64 },
    /// Nested RTL (NAV_RETURN_TO_LAUNCH).
    Rtl,
}

#[derive(Debug, Clone, Default)]
pub(super) struct AutoExec {
    /// The NAV item being flown (what MISSION_CURRENT reports); DO items never become current.
    pub(super) current: u16,
    pub(super) run: Option<ItemRun>,
    /// A NAV item is loaded (ArduPilot `nav_cmd_loaded`); false until AUTO starts or resumes.
    pub(super) started: bool,
    pub(super) complete: bool,
    pub(super) jumps_done: HashMap<u16, u16>,
    pub(super) speed_override_m_s: Option<f64>,
    /// DO items after the first one between two NAV items: started one per step.
    pub(super) do_queue: std::collections::VecDeque<u16>,
    /// The DO / CONDITION item started and not yet verified.
    pub(super) do_active: Option<DoRun>,
    /// MISSION_ITEM_REACHED to send at the end of this step: one slot, the last one wins
    /// (ArduPilot's deferred message; PX4's mission_result).
    pub(super) reached_slot: Option<u16>,
    /// PX4 repeats the last REACHED at 1 Hz, ten times: (seq, sent, next send).
    pub(super) reached_repeat: Option<(u16, u8, u64)>,
    /// PX4 flies a mission RTL item in RTL mode and shows MISSION again once it has landed.
    pub(super) px4_rtl_item: bool,
    /// When PX4 takes the uploaded mission for MISSION_START.
    pub(super) px4_mission_valid_at_ms: Option<u64>,
    pub(super) leg: Leg,
}

#[derive(Debug, Clone, Copy)]
pub(super) struct DoRun {
    pub(super) seq: u16,
    /// CONDITION_DELAY: done at this time.
    pub(super) until_ms: Option<u64>,
    /// CONDITION_DISTANCE: done within this distance of the NAV item's target.
    pub(super) within_m: Option<f64>,
}

/// Where the current leg began, and PX4's turn towards it; kept when the mission is cleared.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Leg {
    /// Horizontal position and altitude above the origin where the leg began.
    pub(super) start: (f64, f64),
    pub(super) start_alt_m: f64,
    /// PX4 holds while it yaws towards a new waypoint; the heading it last faced.
    pub(super) px4_yaw_until_ms: u64,
    pub(super) px4_heading_rad: f64,
}

impl Sim {
    pub(super) fn first_index(&self) -> u16 {
        firmware::first_mission_seq(self.profile)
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
        self.auto.started = false;
        self.auto.do_queue.clear();
        self.auto.do_active = None;
        self.nav.rtl = None;
    }

    pub(super) fn item_target(&self, it: &Item) -> (f64, f64, f64) {
        let (n, e) = if it.x == 0 && it.y == 0 {
            self.kin.pos_ne()
        } else {
            to_local_m(
                &self.place.origin,
                geo::e7_to_deg(it.x),
                geo::e7_to_deg(it.y),
            )
        };
        let alt = if it.z == 0.0 && it.command != MavCmd::MAV_CMD_NAV_LAND {
            self.kin.alt_m
        } else {
            self.place.alt_from_frame(it.frame, f64::from(it.z))
        };
        (n, e, alt)
    }

    pub(super) fn cruise_speed(&self) -> f64 {
        firmware::cruise_speed_m_s(self.profile, &self.params)
    }

    pub(super) fn wp_radius(&self, it: &Item) -> f64 {
        firmware::wp_radius_m(self.profile, &self.params, it.param2)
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

    pub(super) fn mode_guidance_simple(&self) -> Guidance {
        self.hold_guidance(self.kin.north_m, self.kin.east_m, self.kin.alt_m, None)
    }

    pub(super) fn start_item(&mut self, it: &Item) -> ItemRun {
        let (n, e, alt) = self.item_target(it);
        self.auto.leg.start = self.kin.pos_ne();
        self.auto.leg.start_alt_m = self.kin.alt_m;
        if self.profile == Profile::Px4Quad
            && !self.kin.on_ground
            && matches!(it.command as u32, 16 | 17 | 19 | 31)
            && dist_m(self.kin.pos_ne(), (n, e)) > 1.0
        {
            // PX4 turns to face the next waypoint before it flies there (MPC_YAWRAUTO_MAX 45°/s).
            let turn = geo::wrap_pi(
                geo::bearing_rad(self.kin.pos_ne(), (n, e)) - self.auto.leg.px4_heading_rad,
            )
            .abs();
            self.auto.leg.px4_yaw_until_ms =
                self.now_ms + (turn.to_degrees() / 45.0 * 1000.0) as u64;
            self.auto.leg.px4_heading_rad = geo::bearing_rad(self.kin.pos_ne(), (n, e));
        }
        let speed = self
            .auto
            .speed_override_m_s
            .unwrap_or_else(|| self.cruise_speed());
        match it.command {
            MavCmd::MAV_CMD_NAV_TAKEOFF => {
                self.nav.plane_mem = PlaneMemory::default();
                if self.kin.on_ground {
                    self.arming.spool_until_ms =
                        self.now_ms + (firmware::takeoff_spool_s(self.profile) * 1000.0) as u64;
                }
                let alt = self.place.alt_from_frame(it.frame, f64::from(it.z));
                ItemRun::Active(Guidance::Takeoff { alt_m: alt })
            }
            MavCmd::MAV_CMD_NAV_LAND => {
                self.nav.plane_mem = PlaneMemory::default();
                if self.profile == Profile::ArduPlane {
                    let alt = self.rel_home_alt();
                    let d =
                        (dist_m(self.kin.pos_ne(), (n, e)) - physics::PLANE_AIM_SHORT_M).max(1.0);
                    let slope = (alt / d).atan().to_degrees();
                    self.text(
                        MavSeverity::MAV_SEVERITY_INFO,
                        &format!("Landing approach start at {alt:.1}m"),
                    );
                    self.text(
                        MavSeverity::MAV_SEVERITY_INFO,
                        &format!("Landing glide slope {slope:.1} degrees"),
                    );
                }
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
                self.nav.rtl = Some(self.new_rtl());
                if self.profile == Profile::Px4Quad {
                    // PX4 flies the item in its RTL mode.
                    self.nav.mode = FlightMode::Rtl;
                    self.auto.px4_rtl_item = true;
                    self.px4_rtl_texts();
                }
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
                        if self.profile == Profile::Px4Quad {
                            // PX4 flies on to the take-off's position once it has
                            // climbed (real PX4 headed for null island from 0, 0).
                            let to = to_local_m(
                                &self.place.origin,
                                geo::e7_to_deg(it.x),
                                geo::e7_to_deg(it.y),
                            );
                            if dist_m(self.kin.pos_ne(), to) > self.wp_radius(it) {
                                return Some(Guidance::GoTo {
                                    north_m: to.0,
                                    east_m: to.1,
                                    alt_m,
                                    speed_m_s: self.cruise_speed(),
                                });
                            }
                        }
                        None
                    } else {
                        Some(g)
                    }
                }
                MavCmd::MAV_CMD_NAV_LAND => {
                    // ArduPlane's landing never completes: the mission stops when it disarms.
                    // A multirotor's completes when the land detector disarms it.
                    Some(g)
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
                            MavCmd::MAV_CMD_NAV_WAYPOINT | MavCmd::MAV_CMD_NAV_SPLINE_WAYPOINT
                                if self.profile != Profile::ArduPlane =>
                            {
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
                if !self.arming.armed {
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

    pub(super) fn send_reached(&mut self, seq: u16) {
        self.outbox.push(MavMessage::MISSION_ITEM_REACHED(
            MISSION_ITEM_REACHED_DATA { seq },
        ));
    }

    /// Queues MISSION_ITEM_REACHED for the end of this step (one slot: the last one wins).
    fn reach(&mut self, seq: u16) {
        self.auto.reached_slot = Some(seq);
    }

    pub(super) fn auto_guidance(&mut self) -> Guidance {
        if !self.arming.armed {
            return Guidance::Idle;
        }
        if self.auto.complete {
            return self.hold_guidance(
                self.nav.hold_point.0,
                self.nav.hold_point.1,
                self.nav.hold_point.2,
                None,
            );
        }
        if self.auto.started {
            self.run_do_items();
        } else {
            let from = self.auto.current.max(self.first_index());
            self.advance_nav(from);
            self.verify_do_item();
        }
        for _ in 0..4 {
            if !self.auto.started {
                break;
            }
            let cur = self.auto.current;
            let Some(it) = self
                .missions
                .list(ListKind::Mission)
                .get(usize::from(cur))
                .cloned()
            else {
                break;
            };
            if let Some(g) = self.verify_item(&it) {
                return self.along_leg(g, &it);
            }
            self.nav_completed(&it);
            if !self.arming.armed {
                return Guidance::Idle;
            }
            self.advance_nav(cur + 1);
            self.verify_do_item();
        }
        if self.nav.mode != FlightMode::Auto {
            return self.mode_guidance_simple();
        }
        self.hold_guidance(
            self.nav.hold_point.0,
            self.nav.hold_point.1,
            self.nav.hold_point.2,
            None,
        )
    }

    /// Finds the next NAV item from `from` on (following DO_JUMPs) and starts it. ArduPilot
    /// starts the first DO item on the way at once and queues the others; PX4 runs them all as
    /// it passes them.
    fn advance_nav(&mut self, from: u16) {
        let items: Vec<Item> = self.missions.list(ListKind::Mission).to_vec();
        self.auto.do_queue.clear();
        self.auto.do_active = None;
        let first = usize::from(self.first_index());
        let mut i = usize::from(from);
        for _ in 0..256 {
            let Some(it) = items.get(i) else {
                self.mission_end(items.len());
                return;
            };
            let cmd = it.command as u32;
            if cmd == 177 {
                let target = it.param1.max(0.0) as usize;
                let times = it.param2 as i32;
                let done = self.auto.jumps_done.entry(i as u16).or_insert(0);
                if times < 0 || i32::from(*done) < times {
                    *done += 1;
                    let d = *done;
                    if self.is_ap() {
                        self.text(
                            MavSeverity::MAV_SEVERITY_INFO,
                            &format!("Mission: {i} Jump {d}/{times}"),
                        );
                    }
                    i = target.max(first);
                } else {
                    i += 1;
                }
                continue;
            }
            if is_nav(cmd) {
                self.auto.current = i as u16;
                self.auto.started = true;
                if self.is_ap() {
                    let name = firmware::ap_item_name(cmd);
                    self.text(
                        MavSeverity::MAV_SEVERITY_INFO,
                        &format!("Mission: {i} {name}"),
                    );
                }
                let run = self.start_item(it);
                self.auto.run = Some(run);
                return;
            }
            if !self.is_ap() {
                self.do_item_effect(it);
                self.reach(i as u16);
            } else if self.auto.do_active.is_none() {
                self.start_do_item(i as u16, it);
            } else {
                self.auto.do_queue.push_back(i as u16);
            }
            i += 1;
        }
        self.mission_end(items.len());
    }

    fn start_do_item(&mut self, seq: u16, it: &Item) {
        let name = firmware::ap_item_name(it.command as u32);
        self.text(
            MavSeverity::MAV_SEVERITY_INFO,
            &format!("Mission: {seq} {name}"),
        );
        self.do_item_effect(it);
        let until_ms = (it.command == MavCmd::MAV_CMD_CONDITION_DELAY)
            .then(|| self.now_ms + (it.param1.max(0.0) * 1000.0) as u64);
        let within_m =
            (it.command == MavCmd::MAV_CMD_CONDITION_DISTANCE).then(|| f64::from(it.param1));
        self.auto.do_active = Some(DoRun {
            seq,
            until_ms,
            within_m,
        });
    }

    fn do_item_effect(&mut self, it: &Item) {
        if it.command == MavCmd::MAV_CMD_DO_CHANGE_SPEED && it.param2 > 0.0 {
            self.auto.speed_override_m_s = Some(f64::from(it.param2));
            if self.profile == Profile::ArduPlane && it.param1 == 0.0 {
                self.text(
                    MavSeverity::MAV_SEVERITY_INFO,
                    &format!("Set airspeed {} m/s", it.param2 as i32),
                );
            }
        }
    }

    /// Verifies the DO item started, reporting it when done.
    fn verify_do_item(&mut self) {
        let Some(d) = self.auto.do_active else {
            return;
        };
        let done = match (d.until_ms, d.within_m) {
            (Some(t), _) => self.now_ms >= t,
            (_, Some(m)) => {
                let target = self
                    .missions
                    .list(ListKind::Mission)
                    .get(usize::from(self.auto.current))
                    .cloned()
                    .map(|it| self.item_target_fixed(&it));
                target.is_some_and(|(n, e, _)| dist_m(self.kin.pos_ne(), (n, e)) <= m)
            }
            _ => true,
        };
        if done {
            self.auto.do_active = None;
            let cmd = self
                .missions
                .list(ListKind::Mission)
                .get(usize::from(d.seq))
                .map_or(0, |i| i.command as u32);
            if firmware::do_item_reports_reached(self.profile, cmd) {
                self.reach(d.seq);
            }
        }
    }

    /// One step of the DO items queued behind the current NAV item.
    fn run_do_items(&mut self) {
        if self.auto.do_active.is_some() {
            self.verify_do_item();
        } else if let Some(seq) = self.auto.do_queue.pop_front()
            && let Some(it) = self
                .missions
                .list(ListKind::Mission)
                .get(usize::from(seq))
                .cloned()
        {
            self.start_do_item(seq, &it);
        }
    }

    /// A NAV item finished: the firmware's texts and REACHED.
    fn nav_completed(&mut self, it: &Item) {
        let cmd = it.command as u32;
        let seq = it.seq;
        match (self.profile, cmd) {
            (Profile::ArduCopter, 16 | 82) => {
                self.text(
                    MavSeverity::MAV_SEVERITY_INFO,
                    &format!("Reached command #{seq}"),
                );
            }
            (Profile::ArduPlane, 16) => {
                let (n, e, _) = self.item_target_fixed(it);
                let d = dist_m(self.kin.pos_ne(), (n, e));
                let verb = if d <= self.plane_acceptance_m(it) + 1.0 {
                    "Reached"
                } else {
                    "Passed"
                };
                self.text(
                    MavSeverity::MAV_SEVERITY_INFO,
                    &format!("{verb} waypoint #{seq} dist {}m", d.round() as i64),
                );
            }
            (Profile::ArduPlane, 22) => {
                let alt = self.rel_home_alt();
                self.text(
                    MavSeverity::MAV_SEVERITY_INFO,
                    &format!("Takeoff complete at {alt:.2}m"),
                );
            }
            _ => {}
        }
        if firmware::nav_item_reports_reached(self.profile, cmd) {
            self.reach(seq);
        }
        self.auto.run = None;
        self.auto.started = false;
        self.auto.do_queue.clear();
        self.auto.do_active = None;
        if cmd == 20 {
            self.nav.rtl = None;
        }
    }

    /// The land detector disarmed the vehicle: a multirotor's RTL or LAND item is done with it.
    pub(super) fn landed_in_auto(&mut self) {
        if self.auto.px4_rtl_item {
            self.auto.px4_rtl_item = false;
            self.nav.mode = FlightMode::Auto;
        }
        if !self.profile.is_multirotor() || !self.auto.started {
            return;
        }
        let cur = self.auto.current;
        let Some(it) = self
            .missions
            .list(ListKind::Mission)
            .get(usize::from(cur))
            .cloned()
        else {
            return;
        };
        if matches!(
            it.command,
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH | MavCmd::MAV_CMD_NAV_LAND
        ) {
            self.nav_completed(&it);
            self.advance_nav(cur + 1);
        }
    }

    pub(super) fn mission_end(&mut self, len: usize) {
        self.auto.complete = true;
        self.auto.run = None;
        self.auto.started = false;
        self.nav.hold_point = (self.kin.north_m, self.kin.east_m, self.kin.alt_m);
        match self.profile {
            // ArduCopter reports seq 0 once its mission is complete.
            Profile::ArduCopter => self.auto.current = 0,
            Profile::ArduPlane => {
                if self.arming.armed && !self.kin.on_ground {
                    self.text(
                        MavSeverity::MAV_SEVERITY_INFO,
                        "Mission complete, changing mode to RTL",
                    );
                    self.enter_mode(FlightMode::Rtl);
                }
            }
            Profile::Px4Quad => {
                if len > 0 && usize::from(self.auto.current) >= len {
                    self.auto.current = (len - 1) as u16;
                }
                if self.arming.armed && !self.kin.on_ground {
                    self.enter_mode(FlightMode::Loiter);
                }
            }
        }
    }

    /// End of step: REACHED (and PX4's repeats of it), MISSION_CURRENT when it changed.
    pub(super) fn report_current(&mut self) {
        if let Some(seq) = self.auto.reached_slot.take() {
            self.send_reached(seq);
            if self.profile == Profile::Px4Quad {
                self.auto.reached_repeat = Some((seq, 0, self.now_ms + 1000));
            }
        } else if let Some((seq, sent, next)) = self.auto.reached_repeat
            && self.now_ms >= next
        {
            self.send_reached(seq);
            self.auto.reached_repeat = (sent + 1 < 10).then_some((seq, sent + 1, next + 1000));
        }
        let cur = self.auto.current;
        if self.telemetry.last_reported_current != Some(cur) {
            self.telemetry.last_reported_current = Some(cur);
            if !self.missions.list(ListKind::Mission).is_empty() {
                self.send_message_by_id(streams::ID_MISSION_CURRENT);
            }
        }
    }

    /// ArduPlane's waypoint acceptance: its L1 turn distance, the WP_RADIUS for a turn of 90°
    /// or more and less in proportion; a straight-through waypoint is only "passed".
    pub(super) fn plane_acceptance_m(&self, it: &Item) -> f64 {
        let radius = self.wp_radius(it);
        let Some(turn) = self.turn_angle_at(it) else {
            return radius;
        };
        radius * (turn / std::f64::consts::FRAC_PI_2).min(1.0)
    }

    /// The turn at a waypoint, from the leg that arrives to the leg to the next NAV item.
    fn turn_angle_at(&self, it: &Item) -> Option<f64> {
        let items = self.missions.list(ListKind::Mission);
        let next = items
            .iter()
            .skip(usize::from(it.seq) + 1)
            .find(|i| is_nav(i.command as u32) && (i.x != 0 || i.y != 0))?;
        let here = to_local_m(
            &self.place.origin,
            geo::e7_to_deg(it.x),
            geo::e7_to_deg(it.y),
        );
        let there = to_local_m(
            &self.place.origin,
            geo::e7_to_deg(next.x),
            geo::e7_to_deg(next.y),
        );
        let inbound = geo::bearing_rad(self.auto.leg.start, here);
        let outbound = geo::bearing_rad(here, there);
        Some(geo::wrap_pi(outbound - inbound).abs())
    }

    /// All three autopilots fly a leg as a straight line in 3-D: the altitude target moves from
    /// the leg's start to its end in step with the horizontal progress.
    fn along_leg(&self, g: Guidance, it: &Item) -> Guidance {
        let Guidance::GoTo {
            north_m,
            east_m,
            alt_m,
            speed_m_s,
        } = g
        else {
            return g;
        };
        if !matches!(it.command as u32, 16 | 17 | 18 | 19 | 82)
            || !matches!(self.auto.run, Some(ItemRun::Active(_)))
        {
            return g;
        }
        if self.now_ms < self.auto.leg.px4_yaw_until_ms {
            let (hn, he) = self.auto.leg.start;
            return Guidance::GoTo {
                north_m: hn,
                east_m: he,
                alt_m: self.auto.leg.start_alt_m,
                speed_m_s,
            };
        }
        let total = dist_m(self.auto.leg.start, (north_m, east_m));
        if total < 1.0 {
            return g;
        }
        let left = dist_m(self.kin.pos_ne(), (north_m, east_m));
        let progress = (1.0 - left / total).clamp(0.0, 1.0);
        // Aim a little ahead so the climb keeps pace with the track.
        let ahead = (progress + 0.1).min(1.0);
        let alt = self.auto.leg.start_alt_m + (alt_m - self.auto.leg.start_alt_m) * ahead;
        Guidance::GoTo {
            north_m,
            east_m,
            alt_m: alt,
            speed_m_s,
        }
    }
}
