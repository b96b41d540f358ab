//! Scenario-driven events: injected upload rejections, the pilot's actions, intruder pushes
//! and the readiness announcements. [`Scripted`] holds the scenario and what is left of its
//! faults (each one-shot fault counts down); [`Boot`] the start-up times and what was announced.

use super::*;

#[derive(Debug, Clone, Copy)]
pub(super) struct Push {
    pub(super) target: (f64, f64),
    pub(super) speed_m_s: f64,
}

/// The scenario and what is left of its faults: upload rejections, denied, lost and slow
/// command answers, pushes and the pilot's actions, and the first times their triggers wait for.
#[derive(Debug)]
pub(super) struct Scripted {
    pub(super) scenario: Scenario,
    pub(super) reject_uploads: Vec<(MissionKind, u32, MavMissionResult, RejectStage)>,
    pub(super) deny_commands: Vec<(u16, u32, MavResult)>,
    /// (command, times) whose COMMAND_ACK is lost.
    pub(super) acks_lost: Vec<(u16, u32)>,
    /// (command, times, delay ms) answered IN_PROGRESS first.
    pub(super) in_progress: Vec<(u16, u32, u64)>,
    /// Commands answered IN_PROGRESS, carried out at the time given.
    pub(super) slow_commands: Vec<(u64, MavHeader, Command)>,
    pub(super) pending_pushes: Vec<crate::scenario::Push>,
    pub(super) push: Option<Push>,
    pub(super) pilot_fired: Vec<bool>,
    pub(super) first_upload_ms: Option<u64>,
    pub(super) first_arm_ms: Option<u64>,
    /// When the vehicle first entered RTL, for `rtl+…` triggers.
    pub(super) first_rtl_ms: Option<u64>,
}

impl Scripted {
    pub(super) fn new(sc: &Scenario) -> Self {
        Scripted {
            scenario: sc.clone(),
            reject_uploads: sc
                .mission_reject
                .iter()
                .map(|r| (r.kind, r.times, mission_result_from_u8(r.ack), r.stage))
                .collect(),
            deny_commands: sc
                .deny_command
                .iter()
                .map(|d| {
                    let r = match d.result {
                        DenyResult::Denied => MavResult::MAV_RESULT_DENIED,
                        DenyResult::Failed => MavResult::MAV_RESULT_FAILED,
                        DenyResult::TemporarilyRejected => {
                            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                        }
                    };
                    (d.command, d.times, r)
                })
                .collect(),
            acks_lost: sc
                .command_ack_lost
                .iter()
                .map(|c| (c.command, c.times))
                .collect(),
            in_progress: sc
                .command_in_progress
                .iter()
                .map(|c| (c.command, c.times, c.after.as_millis() as u64))
                .collect(),
            slow_commands: Vec::new(),
            pending_pushes: sc.push.clone(),
            push: None,
            pilot_fired: vec![false; sc.pilot.len()],
            first_upload_ms: None,
            first_arm_ms: None,
            first_rtl_ms: None,
        }
    }

    /// The scripted refusal of the next upload of this list, if any is left.
    pub(super) fn take_reject(
        &mut self,
        kind: ListKind,
    ) -> Option<(MavMissionResult, RejectStage)> {
        let want = match kind {
            ListKind::Mission => MissionKind::Mission,
            ListKind::Fence => MissionKind::Fence,
            ListKind::Rally => MissionKind::Rally,
        };
        let r = self
            .reject_uploads
            .iter_mut()
            .find(|(k, times, _, _)| *k == want && *times > 0)?;
        r.1 -= 1;
        Some((r.2, r.3))
    }

    /// The scripted answer to this command instead of carrying it out, if any is left.
    pub(super) fn take_denial(&mut self, command: u16) -> Option<MavResult> {
        let d = self
            .deny_commands
            .iter_mut()
            .find(|(cmd, times, _)| *cmd == command && *times > 0)?;
        d.1 -= 1;
        Some(d.2)
    }

    /// How long this command is to stay IN_PROGRESS, if the scenario slows it.
    pub(super) fn take_in_progress(&mut self, command: u16) -> Option<u64> {
        let d = self
            .in_progress
            .iter_mut()
            .find(|(cmd, times, _)| *cmd == command && *times > 0)?;
        d.1 -= 1;
        Some(d.2)
    }

    /// Whether this command's COMMAND_ACK is to be lost.
    pub(super) fn take_lost_ack(&mut self, command: u16) -> bool {
        match self
            .acks_lost
            .iter_mut()
            .find(|(cmd, times)| *cmd == command && *times > 0)
        {
            Some(lost) => {
                lost.1 -= 1;
                true
            }
            None => false,
        }
    }
}

/// When the vehicle booted and becomes ready, and which readiness texts it has announced.
#[derive(Debug)]
pub(super) struct Boot {
    pub(super) unix_us: u64,
    pub(super) readiness: Readiness,
    pub(super) announced_boot: bool,
    pub(super) announced_prearm: bool,
    pub(super) announced_position: bool,
}

impl Boot {
    pub(super) fn new(unix_us: u64, readiness: Readiness) -> Self {
        Boot {
            unix_us,
            readiness,
            announced_boot: false,
            announced_prearm: false,
            announced_position: false,
        }
    }
}

impl Sim {
    pub(super) fn pilot_actions(&mut self) {
        for i in 0..self.scripted.scenario.pilot.len() {
            if self.scripted.pilot_fired[i] {
                continue;
            }
            let action = self.scripted.scenario.pilot[i].clone();
            let base_ms = match action.at {
                Trigger::Boot(_) => Some(0),
                Trigger::Ready(_) => Some((self.boot.readiness.position_s * 1000.0) as u64),
                Trigger::MissionUploaded(_) => self.scripted.first_upload_ms,
                Trigger::Armed(_) => self.scripted.first_arm_ms,
                Trigger::Rtl(_) => self.scripted.first_rtl_ms,
            };
            let Some(base) = base_ms else { continue };
            if self.now_ms < base + action.at.delay().as_millis() as u64 {
                continue;
            }
            self.scripted.pilot_fired[i] = true;
            match action.action {
                PilotKind::Arm => {
                    let _ = self.try_arm();
                }
                PilotKind::Disarm => {
                    let _ = self.try_disarm(false);
                }
                PilotKind::Mode => {
                    if let Some(m) = action.mode.as_deref().and_then(FlightMode::from_name) {
                        let _ = self.set_mode(m);
                    }
                }
            }
        }
    }

    pub(super) fn scenario_pushes(&mut self) {
        let now = self.now_ms;
        let mut i = 0;
        while i < self.scripted.pending_pushes.len() {
            if now >= self.scripted.pending_pushes[i].at.as_millis() as u64 {
                let p = self.scripted.pending_pushes.remove(i);
                // A ground station's reposition selects the mode it flies
                // in (ArduPilot GUIDED, PX4 Hold), so mxd sees someone else
                // take the vehicle, as on the real ones.
                let reposition = if self.profile == Profile::Px4Quad {
                    FlightMode::Loiter
                } else {
                    FlightMode::Guided
                };
                if self.arming.armed && !self.kin.on_ground && self.nav.mode != reposition {
                    self.enter_mode(reposition);
                }
                self.scripted.push = Some(Push {
                    target: to_local_m(&self.place.origin, p.lat, p.lon),
                    speed_m_s: p.speed_m_s.max(0.1),
                });
            } else {
                i += 1;
            }
        }
    }

    pub(super) fn readiness_events(&mut self) {
        if self.profile == Profile::ArduPlane
            && self.nav.mode == FlightMode::Initialising
            && self.now_ms >= PLANE_INIT_MS
        {
            self.nav.mode = FlightMode::Manual;
        }
        if !self.is_ap() {
            return;
        }
        let t = self.time_s();
        if !self.boot.announced_boot && self.boot.readiness.boot_text_s.is_some_and(|b| t >= b) {
            self.boot.announced_boot = true;
            self.text(MavSeverity::MAV_SEVERITY_INFO, "ArduPilot Ready");
        }
        if !self.boot.announced_prearm && t >= self.boot.readiness.origin_s {
            self.boot.announced_prearm = true;
            self.text(MavSeverity::MAV_SEVERITY_INFO, "EKF3 IMU0 origin set");
        }
        if !self.boot.announced_position && t >= self.boot.readiness.position_s {
            self.boot.announced_position = true;
            self.text(MavSeverity::MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS");
        }
    }
}
