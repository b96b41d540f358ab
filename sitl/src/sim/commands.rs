//! Command execution (COMMAND_LONG / COMMAND_INT), arming and mode changes, with the firmware's
//! refusals and the STATUSTEXTs that explain them. [`Arming`] holds what arming starts and the
//! land detector and auto-disarm read back.

use super::*;

/// Arming and the flight it starts: when it armed, took off, touched down and was declared
/// landed, and the motors' spool-up.
#[derive(Debug, Default)]
pub(super) struct Arming {
    pub(super) armed: bool,
    pub(super) armed_at_ms: u64,
    pub(super) airborne_since_arm: bool,
    pub(super) touchdown_ms: Option<u64>,
    /// When the land detector declared the vehicle landed after its last flight.
    pub(super) landed_ms: Option<u64>,
    pub(super) disarmed_once: bool,
    /// A multirotor's take-off holds on the ground until its motors have spooled up.
    pub(super) spool_until_ms: u64,
}

impl Sim {
    pub(super) fn command(&mut self, from: MavHeader, c: Command) {
        let id = c.command as u32 as u16;
        if let Some(r) = self.scripted.take_denial(id) {
            self.outbox.push(cmd_ack(c.command, r, from));
            return;
        }
        if let Some(delay_ms) = self.scripted.take_in_progress(id) {
            let due = self.now_ms + delay_ms;
            self.outbox
                .push(cmd_ack(c.command, MavResult::MAV_RESULT_IN_PROGRESS, from));
            self.scripted.slow_commands.push((due, from, c));
            return;
        }
        self.execute_and_answer(from, c);
    }

    /// Carries out a command and answers it (unless the scenario loses the answer).
    fn execute_and_answer(&mut self, from: MavHeader, c: Command) {
        let id = c.command as u32 as u16;
        let result = self.execute(from, &c);
        if !self.scripted.take_lost_ack(id) {
            self.outbox.push(cmd_ack(c.command, result, from));
        }
        if c.command == MavCmd::MAV_CMD_REQUEST_MESSAGE && result == MavResult::MAV_RESULT_ACCEPTED
        {
            self.send_message_by_id(c.p[0] as u32);
        }
        if c.command == MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
            && result == MavResult::MAV_RESULT_ACCEPTED
        {
            self.send_message_by_id(streams::ID_AUTOPILOT_VERSION);
        }
        if c.command == MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL
            && result == MavResult::MAV_RESULT_ACCEPTED
        {
            let mid = c.p[0] as u32;
            self.outbox
                .push(MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
                    interval_us: self.telemetry.streams.interval_us(mid),
                    message_id: mid as u16,
                }));
        }
    }

    pub(super) fn execute(&mut self, _from: MavHeader, c: &Command) -> MavResult {
        use MavResult::*;
        match c.command {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                if c.p[0] >= 0.5 {
                    match self.try_arm() {
                        Ok(()) => MAV_RESULT_ACCEPTED,
                        Err(r) => r,
                    }
                } else {
                    self.try_disarm(c.p[1] == FORCE_DISARM_MAGIC)
                }
            }
            MavCmd::MAV_CMD_DO_SET_MODE => {
                let custom = if self.profile == Profile::Px4Quad {
                    ((c.p[1] as u32) << 16) | ((c.p[2] as u32) << 24)
                } else {
                    c.p[1] as u32
                };
                match FlightMode::from_custom(self.profile, custom) {
                    Some(m) => match self.set_mode(m) {
                        Ok(()) => MAV_RESULT_ACCEPTED,
                        Err(r) => r,
                    },
                    // PX4 acknowledges a mode it does not have and stays where it is.
                    None if self.profile == Profile::Px4Quad => MAV_RESULT_ACCEPTED,
                    None => {
                        self.text(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &format!("No such mode {custom}"),
                        );
                        MAV_RESULT_FAILED
                    }
                }
            }
            MavCmd::MAV_CMD_NAV_TAKEOFF => self.cmd_takeoff(c),
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => self
                .set_mode(FlightMode::Rtl)
                .map_or_else(|r| r, |()| MAV_RESULT_ACCEPTED),
            MavCmd::MAV_CMD_NAV_LAND => {
                if self.profile == Profile::ArduPlane {
                    return MAV_RESULT_UNSUPPORTED;
                }
                self.set_mode(FlightMode::Land)
                    .map_or_else(|r| r, |()| MAV_RESULT_ACCEPTED)
            }
            MavCmd::MAV_CMD_MISSION_START => self.cmd_mission_start(c),
            MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT => {
                if self.set_current(c.p[0].max(0.0) as u16) {
                    MAV_RESULT_ACCEPTED
                } else {
                    MAV_RESULT_DENIED
                }
            }
            MavCmd::MAV_CMD_DO_LAND_START => {
                let idx = self
                    .missions
                    .list(ListKind::Mission)
                    .iter()
                    .position(|i| i.command == MavCmd::MAV_CMD_DO_LAND_START);
                match idx {
                    Some(i) if self.arming.armed && !self.kin.on_ground => {
                        if self.set_mode(FlightMode::Auto).is_err() {
                            return MAV_RESULT_FAILED;
                        }
                        self.jump_to(i as u16);
                        MAV_RESULT_ACCEPTED
                    }
                    _ => MAV_RESULT_FAILED,
                }
            }
            MavCmd::MAV_CMD_DO_CHANGE_SPEED => {
                let speed = f64::from(c.p[1]);
                if speed > 0.0 {
                    self.auto.speed_override_m_s = Some(speed);
                    self.nav.guided_speed_m_s = Some(speed);
                }
                MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_DO_REPOSITION => self.cmd_reposition(c),
            MavCmd::MAV_CMD_DO_SET_HOME => {
                if c.p[0] >= 0.5 {
                    let (lat, lon) =
                        to_global_deg(&self.place.origin, self.kin.north_m, self.kin.east_m);
                    self.place.home = GeoPoint {
                        lat_deg: lat,
                        lon_deg: lon,
                        alt_amsl_m: self.place.origin.alt_amsl_m + self.kin.alt_m,
                    };
                } else {
                    self.place.home = GeoPoint {
                        lat_deg: c.lat_deg,
                        lon_deg: c.lon_deg,
                        alt_amsl_m: f64::from(c.alt),
                    };
                }
                MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                if self
                    .telemetry
                    .streams
                    .set_interval(c.p[0] as u32, c.p[1], self.now_ms)
                {
                    MAV_RESULT_ACCEPTED
                } else {
                    MAV_RESULT_FAILED
                }
            }
            MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL => {
                if self.telemetry.streams.can_send(c.p[0] as u32) {
                    MAV_RESULT_ACCEPTED
                } else {
                    MAV_RESULT_FAILED
                }
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                let id = c.p[0] as u32;
                if self.telemetry.streams.can_send(id) || id == streams::ID_AUTOPILOT_VERSION {
                    MAV_RESULT_ACCEPTED
                } else {
                    firmware::cannot_send_result(self.profile)
                }
            }
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => MAV_RESULT_ACCEPTED,
            _ => MAV_RESULT_UNSUPPORTED,
        }
    }

    /// Carries out the IN_PROGRESS commands whose time has come.
    pub(super) fn slow_commands_due(&mut self) {
        let now = self.now_ms;
        let (due, later): (Vec<_>, Vec<_>) = std::mem::take(&mut self.scripted.slow_commands)
            .into_iter()
            .partition(|(t, _, _)| *t <= now);
        self.scripted.slow_commands = later;
        for (_, from, c) in due {
            self.execute_and_answer(from, c);
        }
    }

    pub(super) fn cmd_takeoff(&mut self, c: &Command) -> MavResult {
        match self.profile {
            Profile::ArduCopter => {
                if !self.arming.armed || self.nav.mode != FlightMode::Guided || !self.kin.on_ground
                {
                    return MavResult::MAV_RESULT_FAILED;
                }
                let alt = f64::from(c.alt);
                if alt <= 0.0 {
                    return MavResult::MAV_RESULT_FAILED;
                }
                let alt_m = alt + (self.place.home.alt_amsl_m - self.place.origin.alt_amsl_m);
                self.nav.guided = Some(GuidedTarget::Takeoff { alt_m });
                self.arming.spool_until_ms =
                    self.now_ms + (firmware::takeoff_spool_s(self.profile) * 1000.0) as u64;
                MavResult::MAV_RESULT_ACCEPTED
            }
            Profile::ArduPlane => MavResult::MAV_RESULT_FAILED,
            Profile::Px4Quad => {
                // PX4 takes the command as a switch to AUTO.TAKEOFF, armed or not.
                if self.arming.armed && !self.kin.on_ground {
                    return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
                }
                let alt_m = if c.alt.is_finite() {
                    f64::from(c.alt) - self.place.origin.alt_amsl_m
                } else {
                    self.params.get_or("MIS_TAKEOFF_ALT", 2.5)
                        + (self.place.home.alt_amsl_m - self.place.origin.alt_amsl_m)
                };
                self.nav.mode = FlightMode::Takeoff;
                self.nav.guided = Some(GuidedTarget::Takeoff { alt_m });
                self.arming.spool_until_ms =
                    self.now_ms + (firmware::takeoff_spool_s(self.profile) * 1000.0) as u64;
                MavResult::MAV_RESULT_ACCEPTED
            }
        }
    }

    pub(super) fn cmd_mission_start(&mut self, c: &Command) -> MavResult {
        if self.profile == Profile::Px4Quad {
            let valid = self
                .auto
                .px4_mission_valid_at_ms
                .is_some_and(|t| self.now_ms >= t)
                && !self.missions.list(ListKind::Mission).is_empty();
            if !valid {
                self.text(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Mission start denied! No valid mission",
                );
                return MavResult::MAV_RESULT_DENIED;
            }
        }
        let first = c.p[0].max(0.0) as u16;
        if self.auto.complete {
            self.auto.current = 0;
            self.auto.complete = false;
        }
        match self.set_mode(FlightMode::Auto) {
            Ok(()) => {
                if first > 0 {
                    self.jump_to(first);
                }
                MavResult::MAV_RESULT_ACCEPTED
            }
            Err(r) => r,
        }
    }

    pub(super) fn cmd_reposition(&mut self, c: &Command) -> MavResult {
        if !self.arming.armed || self.kin.on_ground {
            return MavResult::MAV_RESULT_FAILED;
        }
        let (n, e) = to_local_m(&self.place.origin, c.lat_deg, c.lon_deg);
        if !self.fence_allows((n, e)) {
            self.text(
                MavSeverity::MAV_SEVERITY_WARNING,
                "Guided: destination outside fence",
            );
            return MavResult::MAV_RESULT_FAILED;
        }
        let alt_m = if c.alt.is_finite() {
            self.place.alt_from_frame(c.frame, f64::from(c.alt))
        } else {
            self.kin.alt_m
        };
        let guided_mode = firmware::reposition_mode(self.profile);
        if self.nav.mode != guided_mode && self.set_mode(guided_mode).is_err() {
            return MavResult::MAV_RESULT_FAILED;
        }
        if c.p[0] > 0.0 {
            self.nav.guided_speed_m_s = Some(f64::from(c.p[0]));
        }
        self.nav.guided = Some(GuidedTarget::GoTo {
            north_m: n,
            east_m: e,
            alt_m,
        });
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// What the firmware's arming checks look at now.
    pub(super) fn arm_check(&self) -> firmware::ArmCheck {
        let list = self.missions.list(ListKind::Mission);
        let mission_items = if self.is_ap() {
            usize::from(self.missions.wire_count(ListKind::Mission)).saturating_sub(1)
        } else {
            list.len()
        };
        firmware::ArmCheck {
            time_s: self.time_s(),
            readiness: self.boot.readiness,
            mode: self.nav.mode,
            gps_ok: self.gps_ok(),
            mission_items,
            mission_has_land_start: list
                .iter()
                .any(|i| i.command == MavCmd::MAV_CMD_DO_LAND_START),
            rtl_autoland: self.params.get_or("RTL_AUTOLAND", 0.0),
        }
    }

    /// The texts of the arming checks that fail now, if any.
    pub(super) fn arm_refusal(&self) -> Option<Vec<&'static str>> {
        firmware::arm_refusal(self.profile, &self.arm_check())
    }

    pub(super) fn try_arm(&mut self) -> Result<(), MavResult> {
        if self.arming.armed {
            return Ok(());
        }
        if let Some(reasons) = self.arm_refusal() {
            for r in reasons {
                self.text(MavSeverity::MAV_SEVERITY_CRITICAL, r);
            }
            return Err(firmware::arm_refused_result(self.profile));
        }
        self.arming.armed = true;
        self.arming.armed_at_ms = self.now_ms;
        self.arming.airborne_since_arm = false;
        self.arming.touchdown_ms = None;
        self.arming.landed_ms = None;
        self.nav.guided = None;
        if self.scripted.first_arm_ms.is_none() {
            self.scripted.first_arm_ms = Some(self.now_ms);
        }
        if self.profile == Profile::ArduPlane {
            self.kin.heading_rad = 0.0;
        }
        if let Some(t) = firmware::armed_text(self.profile) {
            self.text(MavSeverity::MAV_SEVERITY_INFO, t);
        }
        Ok(())
    }

    pub(super) fn try_disarm(&mut self, force: bool) -> MavResult {
        if !self.arming.armed {
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        if !self.kin.on_ground && !force {
            self.text(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Disarm: vehicle is flying",
            );
            return MavResult::MAV_RESULT_FAILED;
        }
        self.disarm();
        MavResult::MAV_RESULT_ACCEPTED
    }

    pub(super) fn disarm(&mut self) {
        self.arming.armed = false;
        self.arming.disarmed_once = true;
        self.nav.guided = None;
        self.arming.touchdown_ms = None;
        self.arming.airborne_since_arm = false;
        if self.auto.run.is_some()
            && matches!(
                self.auto.run,
                Some(ItemRun::Rtl) | Some(ItemRun::Active(Guidance::Land { .. }))
            )
        {
            self.auto.run = None;
        }
    }

    /// Changes mode with the firmware's rules. Refusals speak a STATUSTEXT.
    pub(super) fn set_mode(&mut self, mode: FlightMode) -> Result<(), MavResult> {
        let needs_position = matches!(
            mode,
            FlightMode::Guided | FlightMode::Auto | FlightMode::Loiter | FlightMode::Rtl
        );
        match self.profile {
            Profile::ArduCopter | Profile::Px4Quad => {
                if needs_position && !self.prearm_ready() {
                    self.text(
                        MavSeverity::MAV_SEVERITY_WARNING,
                        &format!("Mode change to {} failed: requires position", mode.name()),
                    );
                    return Err(if self.profile == Profile::Px4Quad {
                        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                    } else {
                        MavResult::MAV_RESULT_FAILED
                    });
                }
            }
            Profile::ArduPlane => {
                if self.nav.mode == FlightMode::Initialising {
                    return Err(MavResult::MAV_RESULT_FAILED);
                }
            }
        }
        if mode == FlightMode::Auto
            && self.profile == Profile::ArduCopter
            && self.arming.armed
            && self.kin.on_ground
            && !self.mission_starts_with_takeoff()
        {
            self.text(
                MavSeverity::MAV_SEVERITY_WARNING,
                "Auto: Missing Takeoff Cmd",
            );
            return Err(MavResult::MAV_RESULT_FAILED);
        }
        // A push stands for a ground station's GUIDED reposition on the
        // real vehicles (mxd-tests' push-outs), which a mode someone selects
        // replaces: mxd's RTL flies home instead of being dragged on out of
        // the fence. So does every mode the vehicle enters (`enter_mode`).
        self.scripted.push = None;
        if mode == self.nav.mode {
            return Ok(());
        }
        self.enter_mode(mode);
        if mode == FlightMode::Auto
            && self.profile == Profile::ArduPlane
            && self.missions.wire_count(ListKind::Mission) <= 1
        {
            // A plane in AUTO with nothing to fly ends the mission at once, armed or not.
            self.text(
                MavSeverity::MAV_SEVERITY_INFO,
                "Mission complete, changing mode to RTL",
            );
            self.enter_mode(FlightMode::Rtl);
        }
        Ok(())
    }

    pub(super) fn mission_starts_with_takeoff(&self) -> bool {
        let first = usize::from(firmware::first_mission_seq(self.profile));
        self.missions
            .list(ListKind::Mission)
            .iter()
            .skip(first)
            .find(|i| is_nav(i.command as u32))
            .is_some_and(|i| i.command == MavCmd::MAV_CMD_NAV_TAKEOFF)
    }

    pub(super) fn enter_mode(&mut self, mode: FlightMode) {
        // The vehicle's own failsafes (fence, EKF, GCS) replace a ground
        // station's GUIDED reposition on real ArduPilot as a selected mode
        // does: chaos seed 24's copter was dragged 200 m out in the sim's
        // own fence RTL.
        self.scripted.push = None;
        self.nav.mode = mode;
        self.nav.hold_point = (self.kin.north_m, self.kin.east_m, self.kin.alt_m);
        self.nav.rtl = None;
        if mode != FlightMode::Takeoff {
            self.nav.guided = None;
        }
        self.nav.plane_mem = PlaneMemory::default();
        match mode {
            FlightMode::Rtl => {
                self.scripted.first_rtl_ms.get_or_insert(self.now_ms);
                self.nav.rtl = Some(self.new_rtl());
                if self.profile == Profile::Px4Quad && self.arming.armed && !self.kin.on_ground {
                    self.px4_rtl_texts();
                }
            }
            FlightMode::Auto => {
                if self.auto.complete {
                    self.auto.current = 0;
                    self.auto.complete = false;
                }
                self.auto.run = None;
                self.auto.started = false;
                self.auto.do_queue.clear();
                self.auto.do_active = None;
            }
            _ => {}
        }
    }
}
