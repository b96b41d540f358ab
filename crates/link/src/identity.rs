//! Who is on the link and whether it is still there.
//!
//! A companion computer takes the vehicle's system id and speaks as
//! MAV_COMP_ID_ONBOARD_COMPUTER, so the autopilot routes its replies to us.
//! Only the autopilot component's HEARTBEAT counts as "the vehicle": a GCS
//! or our own echo on a shared UDP port must not keep a dead link looking
//! alive. Link liveness is a pure function of heartbeat arrival times, so
//! the LinkLost/LinkUp transitions are tested by arithmetic on `MonoTime`.
//!
//! The first autopilot heartbeat names the vehicle for the daemon's life
//! ([`VehicleLock`], shared by every link the daemon opens): a heartbeat
//! from any other system, autopilot or airframe is an impostor, while the
//! link is down as much as while it is up, since otherwise whoever speaks
//! first after a loss becomes the vehicle mxd commands.

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::{
    HEARTBEAT_DATA, MavAutopilot, MavComponent, MavMessage, MavModeFlag, MavState, MavType,
};
use mxd_core::telemetry::AutopilotKind;
use mxd_core::time::MonoTime;

use crate::modes::{VehicleClass, autopilot_kind, vehicle_class};

/// MAV_COMP_ID_AUTOPILOT1: the only component we treat as the vehicle.
pub const AUTOPILOT_COMPONENT_ID: u8 = MavComponent::MAV_COMP_ID_AUTOPILOT1 as u8;
/// MAV_COMP_ID_ONBOARD_COMPUTER: the component we speak as.
pub const OUR_COMPONENT_ID: u8 = MavComponent::MAV_COMP_ID_ONBOARD_COMPUTER as u8;

/// The vehicle as learned from its HEARTBEAT.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct VehicleIdentity {
    pub system_id: u8,
    pub component_id: u8,
    pub autopilot: AutopilotKind,
    pub vehicle: VehicleClass,
}

impl VehicleIdentity {
    /// ArduPilot keeps HOME at mission seq 0; PX4 does not.
    pub fn mission_home_offset(&self) -> u16 {
        u16::from(self.autopilot == AutopilotKind::ArduPilot)
    }
}

/// Both ends of a protocol exchange: the vehicle's ids and ours.
///
/// A reply counts only when it comes from the vehicle and is addressed to us
/// (or to everyone, target 0): on a shared link a GCS's mission transfer or
/// command must not be taken for ours, because the protocols carry no
/// transaction id.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct Endpoints {
    pub vehicle_system: u8,
    pub vehicle_component: u8,
    pub our_system: u8,
    pub our_component: u8,
}

impl Endpoints {
    pub fn new(vehicle: (u8, u8), us: (u8, u8)) -> Endpoints {
        Endpoints {
            vehicle_system: vehicle.0,
            vehicle_component: vehicle.1,
            our_system: us.0,
            our_component: us.1,
        }
    }

    /// Whether a frame with this header and these target fields is the vehicle talking to us.
    pub fn is_reply(&self, header: &MavHeader, target_system: u8, target_component: u8) -> bool {
        header.system_id == u32::from(self.vehicle_system)
            && header.component_id == self.vehicle_component
            && (target_system == 0 || target_system == self.our_system)
            && (target_component == 0 || target_component == self.our_component)
    }
}

/// A change of link state.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum LinkTransition {
    Up(VehicleIdentity),
    Lost,
    /// An autopilot heartbeat that is not the locked vehicle's: ignored.
    Impostor(VehicleIdentity),
}

/// What a daemon learned of its vehicle and keeps for its life: the
/// vehicle's identity from its first heartbeat and, over `udpin`, the
/// address that heartbeat came from. Clones share one lock, so a link the
/// supervisor restarts (its `LinkConfig` cloned again) keeps both.
#[derive(Clone, Debug, Default)]
pub struct VehicleLock(Arc<Mutex<Locked>>);

#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
struct Locked {
    vehicle: Option<VehicleIdentity>,
    udp_peer: Option<SocketAddr>,
}

impl VehicleLock {
    fn get(&self) -> Locked {
        *self.0.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn update(&self, f: impl FnOnce(&mut Locked)) {
        f(&mut self.0.lock().unwrap_or_else(|p| p.into_inner()));
    }

    /// The vehicle, once its first heartbeat came.
    pub fn vehicle(&self) -> Option<VehicleIdentity> {
        self.get().vehicle
    }

    /// Locks `vehicle` unless one is locked already; returns the locked one.
    pub fn lock_vehicle(&self, vehicle: VehicleIdentity) -> VehicleIdentity {
        let mut locked = vehicle;
        self.update(|l| locked = *l.vehicle.get_or_insert(vehicle));
        locked
    }

    /// The UDP address the vehicle's first heartbeat came from (`udpin`).
    pub fn udp_peer(&self) -> Option<SocketAddr> {
        self.get().udp_peer
    }

    /// Pins `addr` unless one is pinned already; returns the pinned one.
    pub fn pin_udp_peer(&self, addr: SocketAddr) -> SocketAddr {
        let mut pinned = addr;
        self.update(|l| pinned = *l.udp_peer.get_or_insert(addr));
        pinned
    }
}

/// Tracks the vehicle's heartbeats.
#[derive(Debug)]
pub struct LinkMonitor {
    timeout: Duration,
    default_system_id: u8,
    /// A companion shares its vehicle's system id (MAVLink's convention).
    adopt_vehicle_system_id: bool,
    vehicle: Option<VehicleIdentity>,
    last_heartbeat: Option<MonoTime>,
    up: bool,
    lock: VehicleLock,
}

impl LinkMonitor {
    pub fn new(timeout: Duration, default_system_id: u8) -> LinkMonitor {
        LinkMonitor {
            timeout,
            default_system_id,
            adopt_vehicle_system_id: true,
            vehicle: None,
            last_heartbeat: None,
            up: false,
            lock: VehicleLock::default(),
        }
    }

    /// Takes the vehicle from `lock` (a restarted link's) and locks the
    /// first one seen there.
    pub fn with_lock(mut self, lock: VehicleLock) -> LinkMonitor {
        self.vehicle = lock.vehicle();
        self.lock = lock;
        self
    }

    pub fn is_up(&self) -> bool {
        self.up
    }

    pub fn vehicle(&self) -> Option<VehicleIdentity> {
        self.vehicle
    }

    /// The system id we send as: the vehicle's once known, else the configured default.
    pub fn our_system_id(&self) -> u8 {
        if !self.adopt_vehicle_system_id {
            return self.default_system_id;
        }
        self.vehicle.map_or(self.default_system_id, |v| v.system_id)
    }

    /// Keep `default_system_id` even once the vehicle is known: a ground
    /// station (sysid 255), or a companion configured with its own id.
    pub fn with_fixed_system_id(mut self) -> LinkMonitor {
        self.adopt_vehicle_system_id = false;
        self
    }

    /// Whether a HEARTBEAT comes from an autopilot (not a GCS, not a companion like us).
    pub fn is_vehicle_heartbeat(header: &MavHeader, hb: &HEARTBEAT_DATA) -> bool {
        header.component_id == AUTOPILOT_COMPONENT_ID
            && hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID
            && !matches!(
                hb.mavtype,
                MavType::MAV_TYPE_GCS | MavType::MAV_TYPE_ONBOARD_CONTROLLER
            )
    }

    pub fn on_heartbeat(
        &mut self,
        header: &MavHeader,
        hb: &HEARTBEAT_DATA,
        now: MonoTime,
    ) -> Option<LinkTransition> {
        if !Self::is_vehicle_heartbeat(header, hb) {
            return None;
        }
        let Ok(system_id) = u8::try_from(header.system_id) else {
            return None;
        };
        let identity = VehicleIdentity {
            system_id,
            component_id: AUTOPILOT_COMPONENT_ID,
            autopilot: autopilot_kind(hb.autopilot),
            vehicle: vehicle_class(hb.mavtype),
        };
        if self.lock.lock_vehicle(identity) != identity {
            return Some(LinkTransition::Impostor(identity));
        }
        self.last_heartbeat = Some(now);
        self.vehicle = Some(identity);
        if !self.up {
            self.up = true;
            return Some(LinkTransition::Up(identity));
        }
        None
    }

    /// Call periodically; reports `Lost` once when the heartbeat is overdue.
    pub fn tick(&mut self, now: MonoTime) -> Option<LinkTransition> {
        let last = self.last_heartbeat?;
        if self.up && now.saturating_since(last) >= self.timeout {
            self.up = false;
            return Some(LinkTransition::Lost);
        }
        None
    }

    /// When `tick` next needs to run to notice a timeout.
    pub fn deadline(&self) -> Option<MonoTime> {
        if self.up {
            self.last_heartbeat.map(|t| t + self.timeout)
        } else {
            None
        }
    }
}

/// Our own 1 Hz HEARTBEAT: an onboard controller, not an autopilot.
pub fn our_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hb(mavtype: MavType, autopilot: MavAutopilot) -> HEARTBEAT_DATA {
        HEARTBEAT_DATA {
            mavtype,
            autopilot,
            ..HEARTBEAT_DATA::default()
        }
    }

    fn h(sys: u32, comp: u8) -> MavHeader {
        MavHeader {
            system_id: sys,
            component_id: comp,
            sequence: 0,
        }
    }

    #[test]
    fn a_fixed_system_id_is_kept_when_the_vehicle_is_known() {
        let mut m = LinkMonitor::new(Duration::from_secs(3), 255).with_fixed_system_id();
        let quad = hb(
            MavType::MAV_TYPE_QUADROTOR,
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        );
        m.on_heartbeat(&h(7, 1), &quad, MonoTime::from_ms(0));
        assert_eq!(m.our_system_id(), 255);
    }

    #[test]
    fn link_goes_up_on_vehicle_heartbeat_and_lost_after_timeout() {
        let mut m = LinkMonitor::new(Duration::from_secs(3), 1);
        let quad = hb(
            MavType::MAV_TYPE_QUADROTOR,
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        );
        assert_eq!(m.our_system_id(), 1);
        let up = m.on_heartbeat(&h(7, 1), &quad, MonoTime::from_ms(0));
        assert!(
            matches!(up, Some(LinkTransition::Up(v)) if v.system_id == 7 && v.vehicle == VehicleClass::Copter)
        );
        assert_eq!(m.our_system_id(), 7);
        assert_eq!(
            m.on_heartbeat(&h(7, 1), &quad, MonoTime::from_ms(1000)),
            None
        );
        assert_eq!(m.tick(MonoTime::from_ms(3999)), None);
        assert_eq!(m.tick(MonoTime::from_ms(4000)), Some(LinkTransition::Lost));
        assert_eq!(
            m.tick(MonoTime::from_ms(9000)),
            None,
            "Lost is reported once"
        );
        assert!(matches!(
            m.on_heartbeat(&h(7, 1), &quad, MonoTime::from_ms(9500)),
            Some(LinkTransition::Up(_))
        ));
    }

    #[test]
    fn gcs_own_and_other_component_heartbeats_do_not_count() {
        let mut m = LinkMonitor::new(Duration::from_secs(3), 1);
        let gcs = hb(MavType::MAV_TYPE_GCS, MavAutopilot::MAV_AUTOPILOT_INVALID);
        let quad = hb(MavType::MAV_TYPE_QUADROTOR, MavAutopilot::MAV_AUTOPILOT_PX4);
        assert_eq!(m.on_heartbeat(&h(255, 190), &gcs, MonoTime::ZERO), None);
        if let MavMessage::HEARTBEAT(ours) = our_heartbeat() {
            assert_eq!(m.on_heartbeat(&h(1, 191), &ours, MonoTime::ZERO), None);
            assert_eq!(m.on_heartbeat(&h(1, 1), &ours, MonoTime::ZERO), None);
        }
        assert_eq!(
            m.on_heartbeat(&h(1, 100), &quad, MonoTime::ZERO),
            None,
            "a camera is not the vehicle"
        );
        assert!(!m.is_up());
        assert!(m.on_heartbeat(&h(1, 1), &quad, MonoTime::ZERO).is_some());
        assert!(
            matches!(
                m.on_heartbeat(&h(2, 1), &quad, MonoTime::ZERO),
                Some(LinkTransition::Impostor(v)) if v.system_id == 2
            ),
            "a second vehicle is ignored while up"
        );
    }

    #[test]
    fn the_first_vehicle_stays_the_vehicle_after_a_loss_and_across_links() {
        let lock = VehicleLock::default();
        let quad = hb(
            MavType::MAV_TYPE_QUADROTOR,
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        );
        let plane = hb(
            MavType::MAV_TYPE_FIXED_WING,
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        );
        let mut m = LinkMonitor::new(Duration::from_secs(3), 1).with_lock(lock.clone());
        assert!(matches!(
            m.on_heartbeat(&h(1, 1), &quad, MonoTime::ZERO),
            Some(LinkTransition::Up(_))
        ));
        assert_eq!(m.tick(MonoTime::from_ms(5000)), Some(LinkTransition::Lost));
        for (who, header, hb) in [
            ("another system id", h(9, 1), &quad),
            ("the same id as another airframe", h(1, 1), &plane),
        ] {
            assert!(
                matches!(
                    m.on_heartbeat(&header, hb, MonoTime::from_ms(5100)),
                    Some(LinkTransition::Impostor(_))
                ),
                "{who} does not become the vehicle while the link is down"
            );
            assert!(!m.is_up());
        }
        // The supervisor's new link shares the lock.
        let mut restarted = LinkMonitor::new(Duration::from_secs(3), 1).with_lock(lock);
        assert_eq!(restarted.our_system_id(), 1);
        assert!(matches!(
            restarted.on_heartbeat(&h(9, 1), &quad, MonoTime::ZERO),
            Some(LinkTransition::Impostor(_))
        ));
        assert!(matches!(
            restarted.on_heartbeat(&h(1, 1), &quad, MonoTime::ZERO),
            Some(LinkTransition::Up(v)) if v.system_id == 1
        ));
    }
}
