//! Outgoing telemetry: the stream scheduler's due messages and each message's builder.
//! [`Telemetry`] holds the scheduler and what the vehicle last said (text id, MISSION_CURRENT).

use super::*;

/// The stream scheduler, the chunked-STATUSTEXT id and the MISSION_CURRENT last reported.
#[derive(Debug)]
pub(super) struct Telemetry {
    pub(super) streams: Streams,
    pub(super) text_id: u16,
    pub(super) last_reported_current: Option<u16>,
}

impl Telemetry {
    pub(super) fn new(profile: Profile) -> Self {
        Telemetry {
            streams: Streams::new(profile),
            text_id: 0,
            last_reported_current: None,
        }
    }
}

impl Sim {
    pub(super) fn periodic(&mut self) {
        for id in self.telemetry.streams.due(self.now_ms) {
            self.send_message_by_id(id);
        }
        if let Some(every) = firmware::disarmed_home_resend_ms(self.profile)
            && !self.arming.armed
            && self.now_ms.is_multiple_of(every)
        {
            // Before home is set the builder sends nothing, as for the stream.
            self.send_message_by_id(streams::ID_HOME_POSITION);
        }
        if self.is_ap() && self.now_ms.is_multiple_of(10_000) {
            self.outbox.push(MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: 0,
                ts1: (self.now_ms * 1_000_000) as i64,
                target_system: 0,
                target_component: 0,
            }));
        }
    }

    pub(super) fn send_message_by_id(&mut self, id: u32) {
        if let Some(m) = self.build(id) {
            self.outbox.push(m);
        }
    }

    pub(super) fn sensors(&self) -> (MavSysStatusSensor, MavSysStatusSensor, MavSysStatusSensor) {
        firmware::sys_status(
            self.profile,
            &firmware::SensorInputs {
                time_s: self.time_s(),
                readiness: self.boot.readiness,
                gps_lost: !self.gps_ok(),
                mode: self.nav.mode,
                armed: self.arming.armed,
                prearm_ok: self.arm_refusal().is_none(),
                fence_uploaded: !self.failsafe.fence.is_empty(),
                fence_enabled: self.fence_enabled(),
                fence_breached: self.failsafe.fence_breached,
                logging: self.arming.armed || !self.arming.disarmed_once,
            },
        )
    }

    /// The message with this id as the vehicle would send it now, or none where the firmware
    /// sends nothing yet (or never).
    pub(super) fn build(&self, id: u32) -> Option<MavMessage> {
        Some(match id {
            streams::ID_HEARTBEAT => self.heartbeat(),
            streams::ID_SYS_STATUS => self.sys_status(),
            streams::ID_SYSTEM_TIME => MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
                time_unix_usec: self.boot.unix_us + self.now_ms * 1000,
                time_boot_ms: self.now_ms as u32,
            }),
            streams::ID_GPS_RAW_INT => self.gps_raw_int(),
            streams::ID_ATTITUDE => self.attitude(),
            streams::ID_GLOBAL_POSITION_INT => self.global_position_int()?,
            streams::ID_MISSION_CURRENT => self.mission_current(),
            streams::ID_VFR_HUD => self.vfr_hud(),
            streams::ID_BATTERY_STATUS => self.battery_status(),
            streams::ID_HOME_POSITION => self.home_position()?,
            streams::ID_LOCAL_POSITION_NED => self.local_position_ned()?,
            streams::ID_EXTENDED_SYS_STATE => self.extended_sys_state(),
            streams::ID_EKF_STATUS_REPORT => self.ekf_status_report()?,
            streams::ID_WIND => self.wind_estimate()?,
            streams::ID_AUTOPILOT_VERSION => self.autopilot_version(),
            _ => return None,
        })
    }

    /// Latitude, longitude (degrees) and altitude above mean sea level.
    fn position(&self) -> (f64, f64, f64) {
        let (lat, lon) = to_global_deg(&self.place.origin, self.kin.north_m, self.kin.east_m);
        (lat, lon, self.place.origin.alt_amsl_m + self.kin.alt_m)
    }

    fn heading_deg(&self) -> f64 {
        self.kin.heading_rad.to_degrees().rem_euclid(360.0)
    }

    fn voltage_mv(&self) -> u16 {
        (self.battery_voltage_v() * 1000.0) as u16
    }

    fn current_ca(&self) -> i16 {
        (self.failsafe.current_a * 100.0) as i16
    }

    fn heartbeat(&self) -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: self.nav.mode.custom_mode(self.profile),
            mavtype: firmware::identity(self.profile).0,
            autopilot: firmware::identity(self.profile).1,
            base_mode: self.nav.mode.base_mode(self.profile, self.arming.armed),
            system_status: if self.arming.armed {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
            mavlink_version: 3,
        })
    }

    fn sys_status(&self) -> MavMessage {
        let (present, enabled, health) = self.sensors();
        MavMessage::SYS_STATUS(SYS_STATUS_DATA {
            onboard_control_sensors_present: present,
            onboard_control_sensors_enabled: enabled,
            onboard_control_sensors_health: health,
            load: 200,
            voltage_battery: self.voltage_mv(),
            current_battery: self.current_ca(),
            battery_remaining: self.battery_remaining_pct() as i8,
            ..Default::default()
        })
    }

    fn gps_raw_int(&self) -> MavMessage {
        let (lat, lon, alt_amsl) = self.position();
        let fix = firmware::gps_fix_type(
            self.profile,
            self.time_s(),
            &self.boot.readiness,
            !self.gps_ok(),
        );
        let ok = fix as u8 >= GpsFixType::GPS_FIX_TYPE_3D_FIX as u8;
        MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
            time_usec: self.now_ms * 1000,
            lat: if ok { deg_to_e7(lat) } else { 0 },
            lon: if ok { deg_to_e7(lon) } else { 0 },
            alt: if ok { (alt_amsl * 1000.0) as i32 } else { 0 },
            eph: if ok { 121 } else { u16::MAX },
            epv: if ok { 200 } else { u16::MAX },
            vel: (self.kin.ground_speed_m_s() * 100.0) as u16,
            cog: (self
                .kin
                .ve_m_s
                .atan2(self.kin.vn_m_s)
                .to_degrees()
                .rem_euclid(360.0)
                * 100.0) as u16,
            fix_type: fix,
            satellites_visible: if ok { 10 } else { 0 },
            ..Default::default()
        })
    }

    fn attitude(&self) -> MavMessage {
        MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: self.now_ms as u32,
            roll: self.kin.roll_rad as f32,
            pitch: self.kin.pitch_rad as f32,
            yaw: geo::wrap_pi(self.kin.heading_rad) as f32,
            rollspeed: 0.0,
            pitchspeed: 0.0,
            yawspeed: self.kin.yaw_rate_rad_s as f32,
        })
    }

    fn global_position_int(&self) -> Option<MavMessage> {
        let time_boot_ms = self.now_ms as u32;
        if self.time_s() < self.boot.readiness.position_shown_s {
            // Before it has a position PX4 sends nothing, ArduPilot zeros.
            if !self.is_ap() {
                return None;
            }
            return Some(MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                time_boot_ms,
                hdg: u16::MAX,
                ..Default::default()
            }));
        }
        let (lat, lon, alt_amsl) = self.position();
        Some(MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms,
            lat: deg_to_e7(lat),
            lon: deg_to_e7(lon),
            alt: (alt_amsl * 1000.0).round() as i32,
            relative_alt: (self.rel_home_alt() * 1000.0).round() as i32,
            vx: (self.kin.vn_m_s * 100.0) as i16,
            vy: (self.kin.ve_m_s * 100.0) as i16,
            vz: (-self.kin.vu_m_s * 100.0) as i16,
            hdg: (self.heading_deg() * 100.0) as u16,
        }))
    }

    fn mission_current(&self) -> MavMessage {
        let count = self.missions.wire_count(ListKind::Mission);
        let state = if !self.is_ap() {
            // PX4 leaves the state unfilled.
            MissionState::MISSION_STATE_UNKNOWN
        } else if count <= 1 {
            MissionState::MISSION_STATE_NO_MISSION
        } else if self.auto.complete {
            MissionState::MISSION_STATE_COMPLETE
        } else if self.nav.mode == FlightMode::Auto && self.auto.started {
            MissionState::MISSION_STATE_ACTIVE
        } else if self.auto.current > self.first_index() {
            MissionState::MISSION_STATE_PAUSED
        } else {
            MissionState::MISSION_STATE_NOT_STARTED
        };
        MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
            seq: self.auto.current,
            total: count,
            mission_state: state,
            mission_mode: u8::from(self.nav.mode == FlightMode::Auto),
            ..Default::default()
        })
    }

    fn vfr_hud(&self) -> MavMessage {
        let (_, _, alt_amsl) = self.position();
        MavMessage::VFR_HUD(VFR_HUD_DATA {
            airspeed: self.kin.airspeed_m_s as f32,
            groundspeed: self.kin.ground_speed_m_s() as f32,
            alt: alt_amsl as f32,
            climb: self.kin.vu_m_s as f32,
            heading: self.heading_deg() as i16,
            throttle: if self.arming.armed && !self.kin.on_ground {
                45
            } else {
                0
            },
        })
    }

    fn battery_status(&self) -> MavMessage {
        let remaining = self.battery_remaining_pct() as i8;
        let mut voltages = [u16::MAX; 10];
        voltages[0] = self.voltage_mv();
        MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
            current_consumed: self.failsafe.consumed_mah as i32,
            energy_consumed: (self.failsafe.consumed_mah * 12.6 * 3.6 / 100.0) as i32,
            temperature: i16::MAX,
            voltages,
            current_battery: self.current_ca(),
            id: 0,
            battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
            mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
            battery_remaining: remaining,
            charge_state: match remaining {
                r if r <= 10 => MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_CRITICAL,
                r if r <= 20 => MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_LOW,
                _ => MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_OK,
            },
            ..Default::default()
        })
    }

    /// A local position once there is a position fix (ArduPilot: its GPS fix).
    fn local_position_ned(&self) -> Option<MavMessage> {
        let fix_s = if self.is_ap() {
            self.boot.readiness.gps_fix_s
        } else {
            0.0
        };
        if self.time_s() < self.boot.readiness.position_shown_s.max(fix_s) {
            return None;
        }
        Some(MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: self.now_ms as u32,
            x: self.kin.north_m as f32,
            y: self.kin.east_m as f32,
            z: -self.kin.alt_m as f32,
            vx: self.kin.vn_m_s as f32,
            vy: self.kin.ve_m_s as f32,
            vz: -self.kin.vu_m_s as f32,
        }))
    }

    fn home_position(&self) -> Option<MavMessage> {
        if self.time_s() < self.boot.readiness.home_s {
            return None;
        }
        let (hn, he) = self.place.home_local();
        let home = self.place.home;
        Some(MavMessage::HOME_POSITION(HOME_POSITION_DATA {
            latitude: deg_to_e7(home.lat_deg),
            longitude: deg_to_e7(home.lon_deg),
            altitude: (home.alt_amsl_m * 1000.0).round() as i32,
            x: hn as f32,
            y: he as f32,
            z: -(home.alt_amsl_m - self.place.origin.alt_amsl_m) as f32,
            q: [1.0, 0.0, 0.0, 0.0],
            time_usec: self.now_ms * 1000,
            ..Default::default()
        }))
    }

    fn extended_sys_state(&self) -> MavMessage {
        MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
            vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
            landed_state: match self.landed_state() {
                LandedState::OnGround => MavLandedState::MAV_LANDED_STATE_ON_GROUND,
                LandedState::Takeoff => MavLandedState::MAV_LANDED_STATE_TAKEOFF,
                LandedState::InAir => MavLandedState::MAV_LANDED_STATE_IN_AIR,
                LandedState::Landing => MavLandedState::MAV_LANDED_STATE_LANDING,
            },
        })
    }

    fn ekf_status_report(&self) -> Option<MavMessage> {
        if !self.is_ap() {
            return None;
        }
        let r = self.ekf_report();
        Some(MavMessage::EKF_STATUS_REPORT(EKF_STATUS_REPORT_DATA {
            velocity_variance: r.velocity_variance,
            pos_horiz_variance: r.pos_horiz_variance,
            pos_vert_variance: r.pos_vert_variance,
            compass_variance: r.compass_variance,
            terrain_alt_variance: 0.0,
            flags: r.flags,
            airspeed_variance: r.airspeed_variance,
        }))
    }

    /// ArduPilot's estimate: nothing to go on until it flies, then the wind itself, as the
    /// direction it blows from in -180..180.
    fn wind_estimate(&self) -> Option<MavMessage> {
        if !self.is_ap() {
            return None;
        }
        let w = self.wind().filter(|_| !self.kin.on_ground);
        let from = w.map_or(0.0, |w| w.from_deg);
        Some(MavMessage::WIND(WIND_DATA {
            direction: (if from > 180.0 { from - 360.0 } else { from }) as f32,
            speed: w.map_or(0.0, |w| w.speed_m_s) as f32,
            speed_z: 0.0,
        }))
    }

    fn autopilot_version(&self) -> MavMessage {
        use MavProtocolCapability as C;
        MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
            capabilities: C::MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                | C::MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | C::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | C::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                | C::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | C::MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                | C::MAV_PROTOCOL_CAPABILITY_MISSION_RALLY,
            flight_sw_version: firmware::identity(self.profile).2,
            ..Default::default()
        })
    }

    pub(super) fn push_param(&mut self, index: usize) {
        let Some(p) = self.params.by_index(index) else {
            return;
        };
        // PX4 sends an integer bytewise (PARAM_ENCODE_BYTEWISE), ArduPilot
        // the number.
        let param_value = if self.profile == Profile::Px4Quad && p.integer {
            f32::from_bits(p.value as i32 as u32)
        } else {
            p.value
        };
        let msg = MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value,
            param_count: self.params.len() as u16,
            param_index: index as u16,
            param_id: p.name.into(),
            param_type: if p.integer {
                MavParamType::MAV_PARAM_TYPE_INT32
            } else {
                MavParamType::MAV_PARAM_TYPE_REAL32
            },
        });
        self.outbox.push(msg);
    }
}
