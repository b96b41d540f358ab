//! The parameter protocol: read one parameter by name, set one and see the
//! vehicle confirm it.
//!
//! The BIT reads the autopilot parameters a mission depends on (ArduPlane
//! refuses to arm with a DO_LAND_START while `RTL_AUTOLAND` is 0, and says
//! only that), so the operator gets the reason before arming rather than a
//! refusal. Both directions are request/answer over a lossy link: a
//! PARAM_VALUE with our name ends the call, silence is resent a bounded
//! number of times, and a parameter the vehicle does not have stays silent
//! (ArduPilot answers nothing), which ends as `ParamError::NoAnswer`.
//! PX4 encodes integer parameters bytewise in the float field
//! (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); ArduPilot sends the
//! number itself.

use std::time::Duration;

use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::{
    MavMessage, MavParamType, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA, PARAM_VALUE_DATA,
};
use mxd_core::telemetry::AutopilotKind;
use mxd_core::time::MonoTime;
use thiserror::Error;

use crate::mission::Step;

/// A parameter name as the vehicle knows it: at most 16 ASCII characters.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ParamName(String);

impl ParamName {
    pub fn new(name: &str) -> Result<ParamName, ParamError> {
        if name.is_empty() || name.len() > 16 || !name.is_ascii() {
            return Err(ParamError::BadName {
                name: name.to_string(),
            });
        }
        Ok(ParamName(name.to_string()))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

#[derive(Clone, Debug, PartialEq, Error)]
pub enum ParamError {
    #[error("{name:?} is not a parameter name (1 to 16 ASCII characters)")]
    BadName { name: String },
    #[error("no PARAM_VALUE for {name} after every resend (the vehicle may not have it)")]
    NoAnswer { name: String },
    #[error("{name} was set to {wanted} but the vehicle keeps {kept}")]
    NotTaken {
        name: String,
        wanted: f32,
        kept: f32,
    },
    #[error("no vehicle heartbeat seen yet")]
    NoVehicle,
    #[error("the link task has stopped")]
    LinkClosed,
}

#[derive(Copy, Clone, Debug, PartialEq)]
pub struct ParamConfig {
    /// Wait this long for PARAM_VALUE before sending again.
    pub answer_timeout: Duration,
    /// Sends of one request (the first plus resends).
    pub attempts: u8,
}

impl Default for ParamConfig {
    fn default() -> ParamConfig {
        ParamConfig {
            answer_timeout: Duration::from_millis(1000),
            attempts: 3,
        }
    }
}

/// The value of a PARAM_VALUE, decoded for the autopilot that sent it.
pub fn decode_value(autopilot: AutopilotKind, value: &PARAM_VALUE_DATA) -> f32 {
    use MavParamType::*;
    if autopilot != AutopilotKind::Px4 {
        return value.param_value;
    }
    let bits = value.param_value.to_bits();
    match value.param_type {
        MAV_PARAM_TYPE_UINT8 => f32::from(bits as u8),
        MAV_PARAM_TYPE_INT8 => f32::from(bits as u8 as i8),
        MAV_PARAM_TYPE_UINT16 => f32::from(bits as u16),
        MAV_PARAM_TYPE_INT16 => f32::from(bits as u16 as i16),
        MAV_PARAM_TYPE_UINT32 => bits as f32,
        MAV_PARAM_TYPE_INT32 => bits as i32 as f32,
        _ => value.param_value,
    }
}

/// The float field a PARAM_SET carries for `value` of `param_type`.
fn encode_value(autopilot: AutopilotKind, param_type: MavParamType, value: f32) -> f32 {
    use MavParamType::*;
    if autopilot != AutopilotKind::Px4 {
        return value;
    }
    match param_type {
        MAV_PARAM_TYPE_UINT8 | MAV_PARAM_TYPE_UINT16 | MAV_PARAM_TYPE_UINT32 => {
            f32::from_bits(value.max(0.0) as u32)
        }
        MAV_PARAM_TYPE_INT8 | MAV_PARAM_TYPE_INT16 | MAV_PARAM_TYPE_INT32 => {
            f32::from_bits(value as i32 as u32)
        }
        _ => value,
    }
}

/// What a read or a confirmed write returns.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct ParamValue {
    pub value: f32,
    pub param_type: MavParamType,
}

#[derive(Clone, Debug)]
struct Target {
    system: u8,
    component: u8,
    autopilot: AutopilotKind,
}

/// Reads one parameter: PARAM_REQUEST_READ until its PARAM_VALUE arrives.
#[derive(Debug)]
pub struct ParamRead {
    name: ParamName,
    target: Target,
    config: ParamConfig,
    sends: u8,
    deadline: MonoTime,
}

fn answer_for(
    name: &ParamName,
    target: &Target,
    header: &MavHeader,
    msg: &MavMessage,
) -> Option<ParamValue> {
    let MavMessage::PARAM_VALUE(v) = msg else {
        return None;
    };
    let from_vehicle =
        header.system_id == u32::from(target.system) && header.component_id == target.component;
    let named = v.param_id.to_str().is_ok_and(|id| id == name.as_str());
    (from_vehicle && named).then(|| ParamValue {
        value: decode_value(target.autopilot, v),
        param_type: v.param_type,
    })
}

impl ParamRead {
    pub fn new(
        name: ParamName,
        target_system: u8,
        target_component: u8,
        autopilot: AutopilotKind,
        config: ParamConfig,
    ) -> ParamRead {
        ParamRead {
            name,
            target: Target {
                system: target_system,
                component: target_component,
                autopilot,
            },
            config,
            sends: 0,
            deadline: MonoTime::ZERO,
        }
    }

    fn request(&self) -> MavMessage {
        MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: self.target.system,
            target_component: self.target.component,
            param_id: self.name.as_str().into(),
        })
    }

    pub fn start(&mut self, now: MonoTime) -> MavMessage {
        self.sends = 1;
        self.deadline = now + self.config.answer_timeout;
        self.request()
    }

    pub fn deadline(&self) -> MonoTime {
        self.deadline
    }

    pub fn on_message(
        &mut self,
        header: &MavHeader,
        msg: &MavMessage,
        _now: MonoTime,
    ) -> Step<Result<ParamValue, ParamError>> {
        match answer_for(&self.name, &self.target, header, msg) {
            Some(v) => Step::Finish(Ok(v)),
            None => Step::Wait,
        }
    }

    pub fn on_timeout(&mut self, now: MonoTime) -> Step<Result<ParamValue, ParamError>> {
        if self.sends >= self.config.attempts.max(1) {
            return Step::Finish(Err(ParamError::NoAnswer {
                name: self.name.as_str().to_string(),
            }));
        }
        self.sends += 1;
        self.deadline = now + self.config.answer_timeout;
        Step::Send(self.request())
    }
}

/// Sets one parameter of a known type and waits for the vehicle to echo it.
#[derive(Debug)]
pub struct ParamWrite {
    name: ParamName,
    value: f32,
    param_type: MavParamType,
    target: Target,
    config: ParamConfig,
    sends: u8,
    deadline: MonoTime,
}

impl ParamWrite {
    /// `param_type` is the type the vehicle reported for the parameter (read it first).
    pub fn new(
        name: ParamName,
        value: f32,
        param_type: MavParamType,
        target_system: u8,
        target_component: u8,
        autopilot: AutopilotKind,
        config: ParamConfig,
    ) -> ParamWrite {
        ParamWrite {
            name,
            value,
            param_type,
            target: Target {
                system: target_system,
                component: target_component,
                autopilot,
            },
            config,
            sends: 0,
            deadline: MonoTime::ZERO,
        }
    }

    fn set(&self) -> MavMessage {
        MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: encode_value(self.target.autopilot, self.param_type, self.value),
            target_system: self.target.system,
            target_component: self.target.component,
            param_id: self.name.as_str().into(),
            param_type: self.param_type,
        })
    }

    pub fn start(&mut self, now: MonoTime) -> MavMessage {
        self.sends = 1;
        self.deadline = now + self.config.answer_timeout;
        self.set()
    }

    pub fn deadline(&self) -> MonoTime {
        self.deadline
    }

    pub fn on_message(
        &mut self,
        header: &MavHeader,
        msg: &MavMessage,
        _now: MonoTime,
    ) -> Step<Result<ParamValue, ParamError>> {
        let Some(v) = answer_for(&self.name, &self.target, header, msg) else {
            return Step::Wait;
        };
        let integer = !matches!(
            self.param_type,
            MavParamType::MAV_PARAM_TYPE_REAL32 | MavParamType::MAV_PARAM_TYPE_REAL64
        );
        let wanted = if integer {
            self.value.round()
        } else {
            self.value
        };
        if (v.value - wanted).abs() <= 1e-6 * wanted.abs().max(1.0) {
            Step::Finish(Ok(v))
        } else {
            Step::Finish(Err(ParamError::NotTaken {
                name: self.name.as_str().to_string(),
                wanted,
                kept: v.value,
            }))
        }
    }

    pub fn on_timeout(&mut self, now: MonoTime) -> Step<Result<ParamValue, ParamError>> {
        if self.sends >= self.config.attempts.max(1) {
            return Step::Finish(Err(ParamError::NoAnswer {
                name: self.name.as_str().to_string(),
            }));
        }
        self.sends += 1;
        self.deadline = now + self.config.answer_timeout;
        Step::Send(self.set())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn h(system_id: u32, component_id: u8) -> MavHeader {
        MavHeader {
            system_id,
            component_id,
            sequence: 0,
        }
    }

    fn value(name: &str, param_value: f32, param_type: MavParamType) -> MavMessage {
        MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value,
            param_count: 900,
            param_index: 12,
            param_id: name.into(),
            param_type,
        })
    }

    fn name(s: &str) -> ParamName {
        ParamName::new(s).unwrap()
    }

    #[test]
    fn a_read_ends_on_its_own_name_from_the_vehicle_only() {
        let cfg = ParamConfig::default();
        let mut read = ParamRead::new(name("RTL_AUTOLAND"), 1, 1, AutopilotKind::ArduPilot, cfg);
        let MavMessage::PARAM_REQUEST_READ(req) = read.start(MonoTime::ZERO) else {
            panic!("a read starts with PARAM_REQUEST_READ")
        };
        assert_eq!(req.param_index, -1);
        assert_eq!(req.param_id.to_str(), Ok("RTL_AUTOLAND"));
        let t = MonoTime::from_ms(10);
        let int8 = MavParamType::MAV_PARAM_TYPE_INT8;
        assert_eq!(
            read.on_message(&h(1, 1), &value("RTL_ALTITUDE", 100.0, int8), t),
            Step::Wait
        );
        assert_eq!(
            read.on_message(&h(2, 1), &value("RTL_AUTOLAND", 2.0, int8), t),
            Step::Wait,
            "another vehicle"
        );
        assert_eq!(
            read.on_message(&h(1, 1), &value("RTL_AUTOLAND", 0.0, int8), t),
            Step::Finish(Ok(ParamValue {
                value: 0.0,
                param_type: int8
            }))
        );
    }

    #[test]
    fn silence_is_resent_then_reported_as_no_answer() {
        let cfg = ParamConfig::default();
        let mut read = ParamRead::new(name("NO_SUCH"), 1, 1, AutopilotKind::ArduPilot, cfg);
        read.start(MonoTime::ZERO);
        for _ in 1..cfg.attempts {
            assert!(matches!(
                read.on_timeout(read.deadline()),
                Step::Send(MavMessage::PARAM_REQUEST_READ(_))
            ));
        }
        assert_eq!(
            read.on_timeout(read.deadline()),
            Step::Finish(Err(ParamError::NoAnswer {
                name: "NO_SUCH".into()
            }))
        );
    }

    #[test]
    fn px4_integers_travel_bytewise() {
        let int32 = MavParamType::MAV_PARAM_TYPE_INT32;
        let wire = PARAM_VALUE_DATA {
            param_value: f32::from_bits(3),
            param_type: int32,
            ..Default::default()
        };
        assert_eq!(decode_value(AutopilotKind::Px4, &wire), 3.0);
        assert_eq!(
            encode_value(AutopilotKind::Px4, int32, -1.0).to_bits(),
            -1i32 as u32
        );
        assert_eq!(encode_value(AutopilotKind::ArduPilot, int32, 2.0), 2.0);
    }

    #[test]
    fn a_write_is_done_when_the_vehicle_echoes_the_value() {
        let cfg = ParamConfig::default();
        let int8 = MavParamType::MAV_PARAM_TYPE_INT8;
        let mut write = ParamWrite::new(
            name("RTL_AUTOLAND"),
            2.0,
            int8,
            1,
            1,
            AutopilotKind::ArduPilot,
            cfg,
        );
        assert!(matches!(
            write.start(MonoTime::ZERO),
            MavMessage::PARAM_SET(PARAM_SET_DATA {
                param_value: 2.0,
                ..
            })
        ));
        assert_eq!(
            write.on_message(&h(1, 1), &value("RTL_AUTOLAND", 2.0, int8), MonoTime::ZERO),
            Step::Finish(Ok(ParamValue {
                value: 2.0,
                param_type: int8
            }))
        );
        let mut refused = ParamWrite::new(
            name("RTL_AUTOLAND"),
            9.0,
            int8,
            1,
            1,
            AutopilotKind::ArduPilot,
            cfg,
        );
        refused.start(MonoTime::ZERO);
        assert_eq!(
            refused.on_message(&h(1, 1), &value("RTL_AUTOLAND", 0.0, int8), MonoTime::ZERO),
            Step::Finish(Err(ParamError::NotTaken {
                name: "RTL_AUTOLAND".into(),
                wanted: 9.0,
                kept: 0.0
            }))
        );
    }

    #[test]
    fn names_are_checked() {
        assert!(ParamName::new("A_VERY_LONG_PARAMETER").is_err());
        assert!(ParamName::new("").is_err());
        assert_eq!(name("FENCE_ENABLE").as_str(), "FENCE_ENABLE");
    }
}
