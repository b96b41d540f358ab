//! Fences, the GCS and GPS-loss failsafes, the land detector's auto-disarm and the battery.
//! [`Failsafe`] holds what they watch (the fence shapes, the battery's draw, the last GCS
//! heartbeat), apart from the arming state they act on.

use super::*;

#[derive(Debug, Clone)]
pub(super) enum FenceShape {
    Polygon {
        inclusion: bool,
        vertices: Vec<(f64, f64)>,
    },
    Circle {
        inclusion: bool,
        centre: (f64, f64),
        radius_m: f64,
    },
}

/// What the failsafes watch: the fence and its breach, the battery's draw, the GCS
/// heartbeat and the GPS outage.
#[derive(Debug)]
pub(super) struct Failsafe {
    pub(super) fence: Vec<FenceShape>,
    pub(super) fence_breached: bool,
    pub(super) consumed_mah: f64,
    pub(super) current_a: f64,
    pub(super) last_gcs_heartbeat_ms: Option<u64>,
    pub(super) gcs_failsafe: bool,
    pub(super) gps_lost_since_ms: Option<u64>,
}

impl Failsafe {
    pub(super) fn new(sc: &Scenario) -> Self {
        Failsafe {
            fence: Vec::new(),
            fence_breached: false,
            consumed_mah: sc.battery.consumed_at_boot_mah.unwrap_or(0.0),
            current_a: 0.0,
            last_gcs_heartbeat_ms: None,
            gcs_failsafe: false,
            gps_lost_since_ms: None,
        }
    }

    /// Takes the stored fence list as shapes in the local frame; a new fence is not breached.
    pub(super) fn load_fence(&mut self, items: &[Item], origin: &GeoPoint) {
        let mut out = Vec::new();
        let mut i = 0;
        while i < items.len() {
            let it = &items[i];
            let ne = to_local_m(origin, geo::e7_to_deg(it.x), geo::e7_to_deg(it.y));
            match it.command {
                MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
                | MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION => {
                    let n = (it.param1 as usize).max(1);
                    let vertices = items[i..(i + n).min(items.len())]
                        .iter()
                        .map(|v| to_local_m(origin, geo::e7_to_deg(v.x), geo::e7_to_deg(v.y)))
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
        self.fence = out;
        self.fence_breached = false;
    }

    /// True when `p` is inside every inclusion zone and outside every exclusion zone.
    fn allows(&self, p: (f64, f64)) -> bool {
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
}

impl Sim {
    /// ArduPilot enforces the uploaded fences with FENCE_ENABLE and
    /// FENCE_TYPE's polygon bit (4, which covers uploaded circles too);
    /// PX4 whenever GF_ACTION is not 0 (none).
    pub(super) fn fence_enabled(&self) -> bool {
        if self.failsafe.fence.is_empty() {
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
        self.failsafe.allows(p)
    }

    pub(super) fn failsafes(&mut self) {
        let flying = self.arming.armed && !self.kin.on_ground;
        // Fence.
        if flying && self.fence_enabled() {
            let ok = self.fence_allows(self.kin.pos_ne());
            if !ok && !self.failsafe.fence_breached {
                self.failsafe.fence_breached = true;
                self.text(MavSeverity::MAV_SEVERITY_CRITICAL, "Fence Breached");
                let action = if self.profile == Profile::Px4Quad {
                    self.params.get_or("GF_ACTION", 2.0)
                } else {
                    self.params.get_or("FENCE_ACTION", 1.0)
                };
                if let Some(mode) = firmware::fence_breach_mode(self.profile, action as u32)
                    && !matches!(self.nav.mode, FlightMode::Rtl | FlightMode::Land)
                {
                    self.enter_mode(mode);
                }
            } else if ok {
                self.failsafe.fence_breached = false;
            }
        }
        // GCS heartbeat failsafe: only MAV_GCS_SYSID traffic counts.
        if flying
            && let Some(timeout_s) = firmware::gcs_failsafe_timeout_s(self.profile, &self.params)
            && let Some(last) = self.failsafe.last_gcs_heartbeat_ms
        {
            let lost = self.now_ms.saturating_sub(last) as f64 > timeout_s * 1000.0;
            if lost && !self.failsafe.gcs_failsafe {
                self.failsafe.gcs_failsafe = true;
                self.text(MavSeverity::MAV_SEVERITY_CRITICAL, "GCS Failsafe On");
                if !matches!(self.nav.mode, FlightMode::Rtl | FlightMode::Land) {
                    self.enter_mode(FlightMode::Rtl);
                }
            } else if !lost && self.failsafe.gcs_failsafe {
                self.failsafe.gcs_failsafe = false;
                self.text(MavSeverity::MAV_SEVERITY_CRITICAL, "GCS Failsafe Cleared");
            }
        }
        // GPS loss: multirotors lose position hold and land after 5 s without GPS.
        if self.gps_ok() {
            self.failsafe.gps_lost_since_ms = None;
        } else {
            let since = *self.failsafe.gps_lost_since_ms.get_or_insert(self.now_ms);
            if flying
                && self.profile.is_multirotor()
                && self.now_ms >= since + 5000
                && self.nav.mode != FlightMode::Land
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
        if !self.arming.armed {
            return;
        }
        if self.kin.alt_m > 1.0 && !self.kin.on_ground && !self.arming.airborne_since_arm {
            self.arming.airborne_since_arm = true;
            if self.profile == Profile::Px4Quad {
                self.text(MavSeverity::MAV_SEVERITY_INFO, "Takeoff detected");
            }
        }
        // Touchdown after flight: the land detector says landed a moment after the vehicle
        // stops, and disarms a moment (ArduPlane: LAND_DISARMDELAY) after that.
        if self.kin.on_ground && self.arming.airborne_since_arm {
            let stopped = self.kin.ground_speed_m_s() < 0.5;
            if stopped && self.arming.touchdown_ms.is_none() {
                self.arming.touchdown_ms = Some(self.now_ms);
            }
            let (detect_s, disarm_s) = firmware::landed_disarm_s(self.profile, &self.params);
            if let Some(t) = self.arming.touchdown_ms
                && self.arming.landed_ms.is_none()
                && self.now_ms >= t + (detect_s * 1000.0) as u64
            {
                self.arming.landed_ms = Some(self.now_ms);
                if self.profile == Profile::Px4Quad {
                    self.text(MavSeverity::MAV_SEVERITY_INFO, "Landing detected");
                }
            }
            if let Some(l) = self.arming.landed_ms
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
        if self.kin.on_ground && !self.arming.airborne_since_arm && self.kin.vu_m_s <= 0.0 {
            let delay_s = firmware::preflight_disarm_s(self.profile, &self.params);
            let taking_off = matches!(self.nav.guided, Some(GuidedTarget::Takeoff { .. }))
                || (self.nav.mode == FlightMode::Auto && self.auto.run.is_some());
            if taking_off {
                self.arming.armed_at_ms = self.now_ms;
            }
            if delay_s > 0.0 && self.now_ms >= self.arming.armed_at_ms + (delay_s * 1000.0) as u64 {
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
        let base_a = if !self.arming.armed {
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
        self.failsafe.current_a = base_a
            * self
                .scripted
                .scenario
                .battery
                .drain_multiplier
                .unwrap_or(1.0);
        self.failsafe.consumed_mah += self.failsafe.current_a * STEP_S / 3.6;
    }
}
