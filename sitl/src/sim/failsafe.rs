//! Fences, the GCS and GPS-loss failsafes, the land detector's auto-disarm and the battery.

use super::*;

impl Sim {
    pub(super) fn parse_fence(&self) -> Vec<FenceShape> {
        let items = self.missions.list(ListKind::Fence);
        let mut out = Vec::new();
        let mut i = 0;
        while i < items.len() {
            let it = &items[i];
            let ne = to_local_m(&self.origin, geo::e7_to_deg(it.x), geo::e7_to_deg(it.y));
            match it.command {
                MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
                | MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION => {
                    let n = (it.param1 as usize).max(1);
                    let vertices = items[i..(i + n).min(items.len())]
                        .iter()
                        .map(|v| to_local_m(&self.origin, geo::e7_to_deg(v.x), geo::e7_to_deg(v.y)))
                        .collect();
                    out.push(FenceShape::Polygon {
                        inclusion: it.command == MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                        vertices,
                    });
                    i += n;
                }
                MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
                | MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION => {
                    out.push(FenceShape::Circle {
                        inclusion: it.command == MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
                        centre: ne,
                        radius_m: f64::from(it.param1),
                    });
                    i += 1;
                }
                _ => i += 1,
            }
        }
        out
    }

    /// ArduPilot enforces the uploaded fences with FENCE_ENABLE and
    /// FENCE_TYPE's polygon bit (4, which covers uploaded circles too);
    /// PX4 whenever GF_ACTION is not 0 (none).
    pub(super) fn fence_enabled(&self) -> bool {
        if self.fence.is_empty() {
            return false;
        }
        if self.profile == Profile::Px4Quad {
            return self.params.get_or("GF_ACTION", 2.0) != 0.0;
        }
        self.params.get_or("FENCE_ENABLE", 0.0) != 0.0
            && (self.params.get_or("FENCE_TYPE", 7.0) as u32) & 4 != 0
    }

    /// True when `p` violates no fence (inside every inclusion zone, outside every exclusion zone).
    pub(super) fn fence_allows(&self, p: (f64, f64)) -> bool {
        if !self.fence_enabled() {
            return true;
        }
        self.fence.iter().all(|f| match f {
            FenceShape::Polygon {
                inclusion,
                vertices,
            } => point_in_polygon(p, vertices) == *inclusion,
            FenceShape::Circle {
                inclusion,
                centre,
                radius_m,
            } => (dist_m(p, *centre) <= *radius_m) == *inclusion,
        })
    }

    pub(super) fn failsafes(&mut self) {
        let flying = self.armed && !self.kin.on_ground;
        // Fence.
        if flying && self.fence_enabled() {
            let ok = self.fence_allows(self.kin.pos_ne());
            if !ok && !self.fence_breached {
                self.fence_breached = true;
                self.text(MavSeverity::MAV_SEVERITY_CRITICAL, "Fence Breached");
                let action = if self.profile == Profile::Px4Quad {
                    self.params.get_or("GF_ACTION", 2.0)
                } else {
                    self.params.get_or("FENCE_ACTION", 1.0)
                };
                if let Some(mode) = firmware::fence_breach_mode(self.profile, action as u32)
                    && !matches!(self.mode, FlightMode::Rtl | FlightMode::Land)
                {
                    self.enter_mode(mode);
                }
            } else if ok {
                self.fence_breached = false;
            }
        }
        // GCS heartbeat failsafe: only MAV_GCS_SYSID traffic counts.
        if flying
            && let Some(timeout_s) = firmware::gcs_failsafe_timeout_s(self.profile, &self.params)
            && let Some(last) = self.last_gcs_heartbeat_ms
        {
            let lost = self.now_ms.saturating_sub(last) as f64 > timeout_s * 1000.0;
            if lost && !self.gcs_failsafe {
                self.gcs_failsafe = true;
                self.text(MavSeverity::MAV_SEVERITY_CRITICAL, "GCS Failsafe On");
                if !matches!(self.mode, FlightMode::Rtl | FlightMode::Land) {
                    self.enter_mode(FlightMode::Rtl);
                }
            } else if !lost && self.gcs_failsafe {
                self.gcs_failsafe = false;
                self.text(MavSeverity::MAV_SEVERITY_CRITICAL, "GCS Failsafe Cleared");
            }
        }
        // GPS loss: multirotors lose position hold and land after 5 s without GPS.
        if self.gps_ok() {
            self.gps_lost_since_ms = None;
        } else {
            let since = *self.gps_lost_since_ms.get_or_insert(self.now_ms);
            if flying
                && self.profile.is_multirotor()
                && self.now_ms >= since + 5000
                && self.mode != FlightMode::Land
            {
                self.text(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "EKF Failsafe: changed to LAND Mode",
                );
                self.enter_mode(FlightMode::Land);
            }
        }
    }

    pub(super) fn after_physics(&mut self) {
        if !self.armed {
            return;
        }
        if self.kin.alt_m > 1.0 && !self.kin.on_ground && !self.airborne_since_arm {
            self.airborne_since_arm = true;
            if self.profile == Profile::Px4Quad {
                self.text(MavSeverity::MAV_SEVERITY_INFO, "Takeoff detected");
            }
        }
        // Touchdown after flight: the land detector says landed a moment after the vehicle
        // stops, and disarms a moment (ArduPlane: LAND_DISARMDELAY) after that.
        if self.kin.on_ground && self.airborne_since_arm {
            let stopped = self.kin.ground_speed_m_s() < 0.5;
            if stopped && self.touchdown_ms.is_none() {
                self.touchdown_ms = Some(self.now_ms);
            }
            let (detect_s, disarm_s) = firmware::landed_disarm_s(self.profile, &self.params);
            if let Some(t) = self.touchdown_ms
                && self.landed_ms.is_none()
                && self.now_ms >= t + (detect_s * 1000.0) as u64
            {
                self.landed_ms = Some(self.now_ms);
                if self.profile == Profile::Px4Quad {
                    self.text(MavSeverity::MAV_SEVERITY_INFO, "Landing detected");
                }
            }
            if let Some(l) = self.landed_ms
                && self.now_ms >= l + (disarm_s * 1000.0) as u64
            {
                self.disarm();
                for t in firmware::auto_disarm_texts(self.profile, true) {
                    self.text(MavSeverity::MAV_SEVERITY_INFO, t);
                }
                self.landed_in_auto();
            }
            return;
        }
        // Armed on the ground without taking off: DISARM_DELAY (copter) / COM_DISARM_PRFLT (PX4).
        if self.kin.on_ground && !self.airborne_since_arm && self.kin.vu_m_s <= 0.0 {
            let delay_s = firmware::preflight_disarm_s(self.profile, &self.params);
            let taking_off = matches!(self.guided, Some(GuidedTarget::Takeoff { .. }))
                || (self.mode == FlightMode::Auto && self.auto.run.is_some());
            if taking_off {
                self.armed_at_ms = self.now_ms;
            }
            if delay_s > 0.0 && self.now_ms >= self.armed_at_ms + (delay_s * 1000.0) as u64 {
                self.disarm();
                for t in firmware::auto_disarm_texts(self.profile, false) {
                    self.text(MavSeverity::MAV_SEVERITY_INFO, t);
                }
            }
        }
    }

    /// Battery current as real SITL draws it (BATTERY_STATUS of recorded
    /// flights): ArduCopter ~28 A in the air; ArduPlane ~47 A on its
    /// take-off run, ~5.2 A in level cruise and up to ~11 A climbing.
    pub(super) fn battery(&mut self) {
        let base_a = if !self.armed {
            0.0
        } else if self.kin.on_ground {
            if self.profile == Profile::ArduPlane && self.kin.airspeed_m_s > 0.5 {
                47.0
            } else {
                2.0
            }
        } else if self.profile == Profile::ArduPlane {
            5.2 + 6.0 * (self.kin.vu_m_s / 3.0).clamp(0.0, 1.0)
        } else {
            28.0
        };
        self.current_a = base_a * self.scenario.battery.drain_multiplier.unwrap_or(1.0);
        self.consumed_mah += self.current_a * STEP_S / 3.6;
    }
}
