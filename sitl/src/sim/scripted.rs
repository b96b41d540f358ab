//! Scenario-driven events: injected upload rejections, the pilot's actions, intruder pushes
//! and the readiness announcements.

use super::*;

impl Sim {
    pub(super) fn take_reject(
        &mut self,
        kind: ListKind,
    ) -> Option<(MavMissionResult, crate::scenario::RejectStage)> {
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

    pub(super) fn pilot_actions(&mut self) {
        for i in 0..self.scenario.pilot.len() {
            if self.pilot_fired[i] {
                continue;
            }
            let action = self.scenario.pilot[i].clone();
            let base_ms = match action.at {
                Trigger::Boot(_) => Some(0),
                Trigger::Ready(_) => Some((self.readiness.position_s * 1000.0) as u64),
                Trigger::MissionUploaded(_) => self.first_upload_ms,
                Trigger::Armed(_) => self.first_arm_ms,
                Trigger::Rtl(_) => self.first_rtl_ms,
            };
            let Some(base) = base_ms else { continue };
            if self.now_ms < base + action.at.delay().as_millis() as u64 {
                continue;
            }
            self.pilot_fired[i] = true;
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
        while i < self.pending_pushes.len() {
            if now >= self.pending_pushes[i].at.as_millis() as u64 {
                let p = self.pending_pushes.remove(i);
                // A ground station's reposition selects the mode it flies
                // in (ArduPilot GUIDED, PX4 Hold), so mxd sees someone else
                // take the vehicle, as on the real ones.
                let reposition = if self.profile == Profile::Px4Quad {
                    FlightMode::Loiter
                } else {
                    FlightMode::Guided
                };
                if self.armed && !self.kin.on_ground && self.mode != reposition {
                    self.enter_mode(reposition);
                }
                self.push = Some(Push {
                    target: to_local_m(&self.origin, p.lat, p.lon),
                    speed_m_s: p.speed_m_s.max(0.1),
                });
            } else {
                i += 1;
            }
        }
    }

    pub(super) fn readiness_events(&mut self) {
        if self.profile == Profile::ArduPlane
            && self.mode == FlightMode::Initialising
            && self.now_ms >= PLANE_INIT_MS
        {
            self.mode = FlightMode::Manual;
        }
        if !self.is_ap() {
            return;
        }
        let t = self.time_s();
        if !self.announced_boot && self.readiness.boot_text_s.is_some_and(|b| t >= b) {
            self.announced_boot = true;
            self.text(MavSeverity::MAV_SEVERITY_INFO, "ArduPilot Ready");
        }
        if !self.announced_prearm && t >= self.readiness.origin_s {
            self.announced_prearm = true;
            self.text(MavSeverity::MAV_SEVERITY_INFO, "EKF3 IMU0 origin set");
        }
        if !self.announced_position && t >= self.readiness.position_s {
            self.announced_position = true;
            self.text(MavSeverity::MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS");
        }
    }
}
