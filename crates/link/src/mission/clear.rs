//! MISSION_CLEAR_ALL for one list, resent until the vehicle ACKs it.

use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::{MISSION_CLEAR_ALL_DATA, MavMessage};
use mxd_core::time::MonoTime;

use super::{
    Endpoints, MissionAckError, MissionConfig, MissionError, MissionKind, MissionStage, Step,
};

#[derive(Debug)]
pub struct Clear {
    kind: MissionKind,
    peers: Endpoints,
    config: MissionConfig,
    timeouts_in_a_row: u8,
    deadline: MonoTime,
}

impl Clear {
    pub fn new(kind: MissionKind, peers: Endpoints, config: MissionConfig) -> Clear {
        Clear {
            kind,
            peers,
            config,
            timeouts_in_a_row: 0,
            deadline: MonoTime::ZERO,
        }
    }

    fn message(&self) -> MavMessage {
        MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
            target_system: self.peers.vehicle_system,
            target_component: self.peers.vehicle_component,
            mission_type: self.kind.wire(),
        })
    }

    pub fn start(&mut self, now: MonoTime) -> MavMessage {
        self.deadline = now + self.config.first_reply_timeout;
        self.message()
    }

    pub fn deadline(&self) -> MonoTime {
        self.deadline
    }

    pub fn on_message(
        &mut self,
        header: &MavHeader,
        msg: &MavMessage,
        _now: MonoTime,
    ) -> Step<Result<(), MissionError>> {
        match msg {
            MavMessage::MISSION_ACK(a)
                if a.mission_type == self.kind.wire()
                    && self
                        .peers
                        .is_reply(header, a.target_system, a.target_component) =>
            {
                match MissionAckError::from_wire(a.mavtype) {
                    None => Step::Finish(Ok(())),
                    Some(code) => Step::Finish(Err(MissionError::Nack {
                        kind: self.kind,
                        code,
                    })),
                }
            }
            _ => Step::Wait,
        }
    }

    pub fn on_timeout(&mut self, now: MonoTime) -> Step<Result<(), MissionError>> {
        self.timeouts_in_a_row = self.timeouts_in_a_row.saturating_add(1);
        if self.timeouts_in_a_row > self.config.retries {
            return Step::Finish(Err(MissionError::TimedOut {
                kind: self.kind,
                stage: MissionStage::Clear,
            }));
        }
        self.deadline = now + self.config.first_reply_timeout;
        Step::Send(self.message())
    }
}
