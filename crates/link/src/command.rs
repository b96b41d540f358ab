//! The command protocol: COMMAND_LONG / COMMAND_INT and their COMMAND_ACK.
//!
//! The executor speaks in intents (`mxd_core::intent::Intent`); this module turns them
//! into the parameters each autopilot expects (PX4 wants an AMSL takeoff
//! altitude, ArduPilot a relative one) and runs one command as a pure state
//! machine: send, match the ACK on command id, resend with `confirmation`
//! incremented on timeout, wait longer on IN_PROGRESS, and attach the
//! STATUSTEXT an ArduPilot sends around a refusal ("PreArm: ...") so a
//! denial says why. PX4 sends no such text on the API link, so the typed
//! MAV_RESULT alone must already be useful.

use std::time::Duration;

use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::{
    COMMAND_INT_DATA, COMMAND_LONG_DATA, MavCmd, MavFrame, MavMessage, MavResult, MavSeverity,
};
use mxd_core::intent::Intent;
use mxd_core::telemetry::{AutopilotKind, FlightMode, LandedState, Telemetry};
use mxd_core::time::MonoTime;

use crate::identity::{Endpoints, VehicleIdentity};
use crate::modes::{ModeError, set_mode_params};

/// A command ready for the wire.
#[derive(Copy, Clone, Debug, PartialEq)]
pub enum OutgoingCommand {
    Long {
        command: MavCmd,
        params: [f32; 7],
    },
    Int {
        command: MavCmd,
        frame: MavFrame,
        params: [f32; 4],
        x: i32,
        y: i32,
        z: f32,
    },
}

impl OutgoingCommand {
    pub fn command(&self) -> MavCmd {
        match self {
            OutgoingCommand::Long { command, .. } | OutgoingCommand::Int { command, .. } => {
                *command
            }
        }
    }

    pub fn long(command: MavCmd, params: [f32; 7]) -> OutgoingCommand {
        OutgoingCommand::Long { command, params }
    }

    pub fn to_message(
        &self,
        target_system: u8,
        target_component: u8,
        confirmation: u8,
    ) -> MavMessage {
        match *self {
            OutgoingCommand::Long { command, params } => {
                MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                    param1: params[0],
                    param2: params[1],
                    param3: params[2],
                    param4: params[3],
                    param5: params[4],
                    param6: params[5],
                    param7: params[6],
                    command,
                    target_system,
                    target_component,
                    confirmation,
                })
            }
            OutgoingCommand::Int {
                command,
                frame,
                params,
                x,
                y,
                z,
            } => MavMessage::COMMAND_INT(COMMAND_INT_DATA {
                param1: params[0],
                param2: params[1],
                param3: params[2],
                param4: params[3],
                x,
                y,
                z,
                command,
                target_system,
                target_component,
                frame,
                current: 0,
                autocontinue: 0,
            }),
        }
    }
}

/// MAV_RESULT values other than ACCEPTED and IN_PROGRESS.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
pub enum CommandDenial {
    TemporarilyRejected,
    Denied,
    Unsupported,
    Failed,
    Cancelled,
    CommandLongOnly,
    CommandIntOnly,
    UnsupportedFrame,
    NotInControl,
}

impl CommandDenial {
    fn from_result(result: MavResult) -> Option<CommandDenial> {
        Some(match result {
            MavResult::MAV_RESULT_ACCEPTED | MavResult::MAV_RESULT_IN_PROGRESS => return None,
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED => CommandDenial::TemporarilyRejected,
            MavResult::MAV_RESULT_DENIED => CommandDenial::Denied,
            MavResult::MAV_RESULT_UNSUPPORTED => CommandDenial::Unsupported,
            MavResult::MAV_RESULT_FAILED => CommandDenial::Failed,
            MavResult::MAV_RESULT_CANCELLED => CommandDenial::Cancelled,
            MavResult::MAV_RESULT_COMMAND_LONG_ONLY => CommandDenial::CommandLongOnly,
            MavResult::MAV_RESULT_COMMAND_INT_ONLY => CommandDenial::CommandIntOnly,
            MavResult::MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME => CommandDenial::UnsupportedFrame,
            MavResult::MAV_RESULT_NOT_IN_CONTROL => CommandDenial::NotInControl,
        })
    }
}

/// Why a command never went on the wire.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum NotSentReason {
    #[error("no vehicle heartbeat seen yet")]
    NoVehicle,
    #[error(transparent)]
    UnsupportedMode(#[from] ModeError),
    #[error(
        "PX4 takeoff needs the home altitude (HOME_POSITION or GLOBAL_POSITION_INT) and none has arrived"
    )]
    NoHomeAltitude,
    #[error("the link task has stopped")]
    LinkClosed,
}

/// The outcome of one command.
#[derive(Clone, Debug, PartialEq)]
pub enum CommandReply {
    Accepted,
    Denied {
        result: CommandDenial,
        status_text: Option<String>,
    },
    /// No final COMMAND_ACK after every attempt.
    TimedOut,
    NotSent(NotSentReason),
}

impl CommandReply {
    pub fn is_accepted(&self) -> bool {
        matches!(self, CommandReply::Accepted)
    }
}

#[derive(Copy, Clone, Debug, PartialEq)]
pub struct CommandConfig {
    /// How long to wait for an ACK before resending.
    pub ack_timeout: Duration,
    /// Sends in total, the first included.
    pub attempts: u8,
    /// How long to wait for the final ACK after IN_PROGRESS. Kept below the
    /// executor's default command timeout (5 s) so the link has given its
    /// answer before the executor sends the next attempt; a later answer
    /// would be ignored anyway, as it carries the earlier attempt's id.
    pub in_progress_timeout: Duration,
    /// STATUSTEXT this close before or after a refusal is attached to it.
    pub status_text_window: Duration,
    /// Bounded retries of MISSION_START / AUTO on PX4 while it still says "no valid mission".
    pub mission_start_retries: u8,
    pub mission_start_backoff: Duration,
}

impl Default for CommandConfig {
    fn default() -> CommandConfig {
        CommandConfig {
            ack_timeout: Duration::from_millis(1000),
            attempts: 3,
            in_progress_timeout: Duration::from_secs(3),
            status_text_window: Duration::from_millis(300),
            mission_start_retries: 4,
            mission_start_backoff: Duration::from_millis(250),
        }
    }
}

/// What the driver knows about the vehicle when it turns an intent into a command.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct CommandContext {
    pub vehicle: VehicleIdentity,
    /// Home altitude above mean sea level, if known.
    pub home_amsl_m: Option<f64>,
}

fn deg_e7(deg: f64) -> i32 {
    (deg * 1e7).round() as i32
}

/// Turns an intent into the command the vehicle's autopilot expects.
pub fn plan_command(
    intent: Intent,
    ctx: &CommandContext,
) -> Result<OutgoingCommand, NotSentReason> {
    let ap = ctx.vehicle.autopilot;
    let px4 = ap == AutopilotKind::Px4;
    let nan = f32::NAN;
    let here = if px4 { nan } else { 0.0 };
    Ok(match intent {
        Intent::Arm => OutgoingCommand::long(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0., 0., 0., 0., 0., 0.],
        ),
        Intent::SetMode(mode) => {
            let p = set_mode_params(ap, ctx.vehicle.vehicle, mode)?;
            OutgoingCommand::long(
                MavCmd::MAV_CMD_DO_SET_MODE,
                [p.param1, p.param2, p.param3, 0., 0., 0., 0.],
            )
        }
        Intent::Takeoff { alt_m } => {
            let alt = if px4 {
                ctx.home_amsl_m.ok_or(NotSentReason::NoHomeAltitude)? + alt_m
            } else {
                alt_m
            };
            let yaw = if px4 { nan } else { 0.0 };
            OutgoingCommand::long(
                MavCmd::MAV_CMD_NAV_TAKEOFF,
                [0., 0., 0., yaw, here, here, alt as f32],
            )
        }
        Intent::ReturnToLaunch => OutgoingCommand::long(
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH,
            [0., 0., 0., 0., 0., 0., 0.],
        ),
        Intent::Land => {
            OutgoingCommand::long(MavCmd::MAV_CMD_NAV_LAND, [0., 0., 0., here, here, here, 0.])
        }
        Intent::StartLanding => {
            OutgoingCommand::long(MavCmd::MAV_CMD_DO_LAND_START, [0., 0., 0., 0., 0., 0., 0.])
        }
        Intent::SetCurrent { plan_index } => {
            let seq = plan_index.saturating_add(ctx.vehicle.mission_home_offset());
            OutgoingCommand::long(
                MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT,
                [f32::from(seq), 0., 0., 0., 0., 0., 0.],
            )
        }
        Intent::StartMission => {
            OutgoingCommand::long(MavCmd::MAV_CMD_MISSION_START, [0., 0., 0., 0., 0., 0., 0.])
        }
        Intent::Reposition {
            lat_deg,
            lon_deg,
            alt_rel_m,
        } => {
            #[allow(deprecated)]
            let frame = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT;
            OutgoingCommand::Int {
                command: MavCmd::MAV_CMD_DO_REPOSITION,
                frame,
                params: [-1.0, 1.0, 0.0, nan],
                x: deg_e7(lat_deg),
                y: deg_e7(lon_deg),
                z: alt_rel_m as f32,
            }
        }
    })
}

/// Whether a refused command is worth retrying after a short wait: PX4 denies
/// MISSION_START and AUTO for about a second after an upload while it checks
/// the new mission.
pub fn retry_after_denial(
    intent: Intent,
    autopilot: AutopilotKind,
    result: &CommandReply,
    retries_done: u8,
    config: &CommandConfig,
) -> Option<Duration> {
    let starts_mission = matches!(
        intent,
        Intent::StartMission | Intent::SetMode(FlightMode::Auto)
    );
    let refused = matches!(
        result,
        CommandReply::Denied {
            result: CommandDenial::Denied
                | CommandDenial::TemporarilyRejected
                | CommandDenial::Failed,
            ..
        }
    );
    if autopilot != AutopilotKind::Px4
        || !starts_mission
        || !refused
        || retries_done >= config.mission_start_retries
    {
        return None;
    }
    Some(config.mission_start_backoff * 2u32.pow(u32::from(retries_done)))
}

/// What telemetry shows once a command has taken effect. When its ACK is
/// lost, the vehicle may still have done it: a resend then goes to a vehicle
/// already armed, or already climbing, and ArduCopter answers a second
/// take-off in the air with FAILED. The resend is not sent once the effect
/// is seen; the command counts as accepted (chaos seeds 3, 10 and 12 sent
/// Arm and Takeoff again to a copter in the air).
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Effect {
    Armed,
    Airborne,
    Mode(FlightMode),
}

impl Effect {
    /// The effect of `intent`, where telemetry shows it unmistakably.
    pub fn of(intent: &Intent) -> Option<Effect> {
        match intent {
            Intent::Arm => Some(Effect::Armed),
            Intent::Takeoff { .. } => Some(Effect::Airborne),
            Intent::SetMode(mode) => Some(Effect::Mode(*mode)),
            Intent::ReturnToLaunch => Some(Effect::Mode(FlightMode::Rtl)),
            Intent::Land => Some(Effect::Mode(FlightMode::Land)),
            _ => None,
        }
    }

    pub fn seen(self, t: &Telemetry) -> bool {
        match self {
            Effect::Armed => t.armed,
            Effect::Airborne => {
                t.armed
                    && (matches!(t.landed, LandedState::InAir | LandedState::Takeoff)
                        || t.position.is_some_and(|p| p.alt_rel_m > 1.0))
            }
            Effect::Mode(mode) => t.mode == Some(mode),
        }
    }
}

#[derive(Debug)]
enum Phase {
    AwaitingAck,
    InProgress,
    /// Refused; collecting STATUSTEXT until the window closes.
    Refused(CommandDenial),
}

/// What the driver must do after a timeout.
#[allow(clippy::large_enum_variant)] // short-lived, handed straight to the driver
#[derive(Clone, Debug, PartialEq)]
pub enum TimeoutStep {
    Resend(MavMessage),
    Done(CommandReply),
}

/// One command in flight.
#[derive(Debug)]
pub struct CommandTransaction {
    command: OutgoingCommand,
    peers: Endpoints,
    config: CommandConfig,
    sends: u8,
    phase: Phase,
    deadline: MonoTime,
    texts: Vec<(MonoTime, String)>,
    refused_at: Option<MonoTime>,
    effect: Option<Effect>,
}

impl CommandTransaction {
    pub fn new(command: OutgoingCommand, peers: Endpoints, config: CommandConfig) -> Self {
        CommandTransaction {
            command,
            peers,
            config,
            sends: 0,
            phase: Phase::AwaitingAck,
            deadline: MonoTime::ZERO,
            texts: Vec::new(),
            refused_at: None,
            effect: None,
        }
    }

    /// Resend only while telemetry does not yet show `effect`.
    pub fn expecting(mut self, effect: Option<Effect>) -> Self {
        self.effect = effect;
        self
    }

    /// The first send.
    pub fn start(&mut self, now: MonoTime) -> MavMessage {
        self.next_send(now)
    }

    fn next_send(&mut self, now: MonoTime) -> MavMessage {
        let confirmation = self.sends;
        self.sends = self.sends.saturating_add(1);
        self.deadline = now + self.config.ack_timeout;
        self.command.to_message(
            self.peers.vehicle_system,
            self.peers.vehicle_component,
            confirmation,
        )
    }

    pub fn deadline(&self) -> MonoTime {
        self.deadline
    }

    /// Feeds one received message; `Some` when the command is finished.
    pub fn on_message(
        &mut self,
        header: &MavHeader,
        msg: &MavMessage,
        now: MonoTime,
    ) -> Option<CommandReply> {
        if header.system_id != u32::from(self.peers.vehicle_system) {
            return None;
        }
        match msg {
            MavMessage::STATUSTEXT(st) => {
                if (st.severity as u8) <= MavSeverity::MAV_SEVERITY_NOTICE as u8 {
                    let text = String::from_utf8_lossy(st.text.as_slice())
                        .trim_end_matches('\0')
                        .trim()
                        .to_string();
                    if !text.is_empty() {
                        self.texts.push((now, text));
                    }
                }
                None
            }
            // Matched on the command and on who it is for: a GCS's command
            // of the same id on a shared link is answered to the GCS.
            MavMessage::COMMAND_ACK(ack)
                if ack.command == self.command.command()
                    && self
                        .peers
                        .is_reply(header, ack.target_system, ack.target_component) =>
            {
                if matches!(self.phase, Phase::Refused(_)) {
                    return None;
                }
                match ack.result {
                    MavResult::MAV_RESULT_ACCEPTED => Some(CommandReply::Accepted),
                    MavResult::MAV_RESULT_IN_PROGRESS => {
                        self.phase = Phase::InProgress;
                        self.deadline = now + self.config.in_progress_timeout;
                        None
                    }
                    other => {
                        let denial =
                            CommandDenial::from_result(other).unwrap_or(CommandDenial::Failed);
                        self.phase = Phase::Refused(denial);
                        self.refused_at = Some(now);
                        self.deadline = now + self.config.status_text_window;
                        None
                    }
                }
            }
            _ => None,
        }
    }

    /// Call when `deadline()` has passed, with the vehicle's telemetry now.
    pub fn on_timeout(&mut self, now: MonoTime, telemetry: &Telemetry) -> TimeoutStep {
        match self.phase {
            Phase::Refused(result) => {
                let refused_at = self.refused_at.unwrap_or(now);
                let window = self.config.status_text_window;
                let texts: Vec<&str> = self
                    .texts
                    .iter()
                    .filter(|(t, _)| {
                        refused_at.saturating_since(*t) <= window
                            && t.saturating_since(refused_at) <= window
                    })
                    .map(|(_, s)| s.as_str())
                    .collect();
                let status_text = (!texts.is_empty()).then(|| texts.join("; "));
                TimeoutStep::Done(CommandReply::Denied {
                    result,
                    status_text,
                })
            }
            Phase::InProgress => TimeoutStep::Done(CommandReply::TimedOut),
            Phase::AwaitingAck if self.effect.is_some_and(|e| e.seen(telemetry)) => {
                TimeoutStep::Done(CommandReply::Accepted)
            }
            Phase::AwaitingAck if self.sends < self.config.attempts => {
                TimeoutStep::Resend(self.next_send(now))
            }
            Phase::AwaitingAck => TimeoutStep::Done(CommandReply::TimedOut),
        }
    }
}

#[cfg(test)]
mod tests {
    use mavlink::dialects::ardupilotmega::{COMMAND_ACK_DATA, STATUSTEXT_DATA};

    use super::*;
    use crate::modes::VehicleClass;

    fn ctx(autopilot: AutopilotKind) -> CommandContext {
        CommandContext {
            vehicle: VehicleIdentity {
                system_id: 1,
                component_id: 1,
                autopilot,
                vehicle: VehicleClass::Copter,
            },
            home_amsl_m: Some(584.0),
        }
    }

    fn h() -> MavHeader {
        MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        }
    }

    fn ack(command: MavCmd, result: MavResult) -> MavMessage {
        MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command,
            result,
            ..COMMAND_ACK_DATA::default()
        })
    }

    fn text(s: &str) -> MavMessage {
        MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity: MavSeverity::MAV_SEVERITY_CRITICAL,
            text: s.into(),
            ..STATUSTEXT_DATA::default()
        })
    }

    fn arm_tx() -> CommandTransaction {
        let out = plan_command(Intent::Arm, &ctx(AutopilotKind::ArduPilot)).unwrap();
        CommandTransaction::new(out, peers(), CommandConfig::default())
    }

    fn peers() -> Endpoints {
        Endpoints::new((1, 1), (1, 191))
    }

    fn confirmation(m: &MavMessage) -> u8 {
        match m {
            MavMessage::COMMAND_LONG(c) => c.confirmation,
            other => panic!("not a COMMAND_LONG: {other:?}"),
        }
    }

    #[test]
    fn takeoff_altitude_is_relative_on_ardupilot_and_amsl_on_px4() {
        let ap = plan_command(
            Intent::Takeoff { alt_m: 20.0 },
            &ctx(AutopilotKind::ArduPilot),
        )
        .unwrap();
        let px = plan_command(Intent::Takeoff { alt_m: 20.0 }, &ctx(AutopilotKind::Px4)).unwrap();
        assert!(matches!(ap, OutgoingCommand::Long { params, .. } if params[6] == 20.0));
        assert!(matches!(px, OutgoingCommand::Long { params, .. } if params[6] == 604.0));
        let mut no_home = ctx(AutopilotKind::Px4);
        no_home.home_amsl_m = None;
        assert_eq!(
            plan_command(Intent::Takeoff { alt_m: 20.0 }, &no_home),
            Err(NotSentReason::NoHomeAltitude)
        );
    }

    #[test]
    fn set_current_adds_ardupilot_home_offset() {
        let cmd = Intent::SetCurrent { plan_index: 2 };
        let ap = plan_command(cmd, &ctx(AutopilotKind::ArduPilot)).unwrap();
        let px = plan_command(cmd, &ctx(AutopilotKind::Px4)).unwrap();
        assert!(matches!(ap, OutgoingCommand::Long { params, .. } if params[0] == 3.0));
        assert!(matches!(px, OutgoingCommand::Long { params, .. } if params[0] == 2.0));
    }

    #[test]
    fn accepted_ack_finishes() {
        let mut tx = arm_tx();
        let sent = tx.start(MonoTime::ZERO);
        assert_eq!(confirmation(&sent), 0);
        let other = ack(MavCmd::MAV_CMD_NAV_TAKEOFF, MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(
            tx.on_message(&h(), &other, MonoTime::from_ms(10)),
            None,
            "ack for another command"
        );
        let ok = ack(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            MavResult::MAV_RESULT_ACCEPTED,
        );
        assert_eq!(
            tx.on_message(&h(), &ok, MonoTime::from_ms(20)),
            Some(CommandReply::Accepted)
        );
    }

    #[test]
    fn ack_addressed_to_another_client_or_from_another_component_is_not_ours() {
        let mut tx = arm_tx();
        tx.start(MonoTime::ZERO);
        let for_gcs = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            result: MavResult::MAV_RESULT_DENIED,
            target_system: 255,
            target_component: 190,
            ..COMMAND_ACK_DATA::default()
        });
        assert_eq!(tx.on_message(&h(), &for_gcs, MonoTime::from_ms(5)), None);
        let gimbal = MavHeader {
            component_id: 154,
            ..h()
        };
        let ok_for_us = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            result: MavResult::MAV_RESULT_ACCEPTED,
            target_system: 1,
            target_component: 191,
            ..COMMAND_ACK_DATA::default()
        });
        assert_eq!(
            tx.on_message(&gimbal, &ok_for_us, MonoTime::from_ms(6)),
            None
        );
        assert_eq!(tx.deadline(), MonoTime::from_ms(1000), "still waiting");
        assert_eq!(
            tx.on_message(&h(), &ok_for_us, MonoTime::from_ms(7)),
            Some(CommandReply::Accepted)
        );
    }

    #[test]
    fn denial_carries_statustext_seen_around_it() {
        let mut tx = arm_tx();
        tx.start(MonoTime::ZERO);
        tx.on_message(&h(), &text("PreArm: Need 3D Fix"), MonoTime::from_ms(5));
        let failed = ack(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            MavResult::MAV_RESULT_FAILED,
        );
        assert_eq!(tx.on_message(&h(), &failed, MonoTime::from_ms(6)), None);
        tx.on_message(&h(), &text("Arm: Throttle too high"), MonoTime::from_ms(50));
        assert_eq!(tx.deadline(), MonoTime::from_ms(306));
        let done = tx.on_timeout(MonoTime::from_ms(306), &Telemetry::default());
        assert_eq!(
            done,
            TimeoutStep::Done(CommandReply::Denied {
                result: CommandDenial::Failed,
                status_text: Some("PreArm: Need 3D Fix; Arm: Throttle too high".into()),
            })
        );
    }

    #[test]
    fn denial_without_text_is_still_typed() {
        let mut tx = arm_tx();
        tx.start(MonoTime::ZERO);
        let denied = ack(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            MavResult::MAV_RESULT_DENIED,
        );
        tx.on_message(&h(), &denied, MonoTime::from_ms(3));
        assert_eq!(
            tx.on_timeout(tx.deadline(), &Telemetry::default()),
            TimeoutStep::Done(CommandReply::Denied {
                result: CommandDenial::Denied,
                status_text: None
            })
        );
    }

    #[test]
    fn silence_resends_with_confirmation_then_times_out() {
        let mut tx = arm_tx();
        tx.start(MonoTime::ZERO);
        let TimeoutStep::Resend(second) =
            tx.on_timeout(MonoTime::from_ms(1000), &Telemetry::default())
        else {
            panic!("no resend")
        };
        assert_eq!(confirmation(&second), 1);
        assert_eq!(tx.deadline(), MonoTime::from_ms(2000));
        let TimeoutStep::Resend(third) =
            tx.on_timeout(MonoTime::from_ms(2000), &Telemetry::default())
        else {
            panic!("no resend")
        };
        assert_eq!(confirmation(&third), 2);
        assert_eq!(
            tx.on_timeout(MonoTime::from_ms(3000), &Telemetry::default()),
            TimeoutStep::Done(CommandReply::TimedOut)
        );
    }

    #[test]
    fn a_resend_is_not_sent_once_telemetry_shows_the_command_took_effect() {
        let mut tx = arm_tx().expecting(Effect::of(&Intent::Arm));
        tx.start(MonoTime::ZERO);
        let disarmed = Telemetry::default();
        assert!(matches!(
            tx.on_timeout(MonoTime::from_ms(1000), &disarmed),
            TimeoutStep::Resend(_)
        ));
        let armed = Telemetry {
            armed: true,
            ..Telemetry::default()
        };
        assert_eq!(
            tx.on_timeout(MonoTime::from_ms(2000), &armed),
            TimeoutStep::Done(CommandReply::Accepted)
        );

        let takeoff = plan_command(
            Intent::Takeoff { alt_m: 20.0 },
            &ctx(AutopilotKind::ArduPilot),
        )
        .unwrap();
        let mut tx = CommandTransaction::new(takeoff, peers(), CommandConfig::default())
            .expecting(Effect::of(&Intent::Takeoff { alt_m: 20.0 }));
        tx.start(MonoTime::ZERO);
        let climbing = Telemetry {
            armed: true,
            landed: LandedState::InAir,
            ..Telemetry::default()
        };
        assert_eq!(
            tx.on_timeout(MonoTime::from_ms(1000), &climbing),
            TimeoutStep::Done(CommandReply::Accepted)
        );
        // An effect that needs no telemetry check keeps the plain resends.
        assert_eq!(Effect::of(&Intent::StartMission), None);
    }

    #[test]
    fn in_progress_extends_the_wait_without_resending() {
        let mut tx = arm_tx();
        tx.start(MonoTime::ZERO);
        let progress = ack(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            MavResult::MAV_RESULT_IN_PROGRESS,
        );
        assert_eq!(tx.on_message(&h(), &progress, MonoTime::from_ms(500)), None);
        assert_eq!(tx.deadline(), MonoTime::from_ms(3_500));
        let ok = ack(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            MavResult::MAV_RESULT_ACCEPTED,
        );
        assert_eq!(
            tx.on_message(&h(), &ok, MonoTime::from_ms(3_000)),
            Some(CommandReply::Accepted)
        );
    }

    #[test]
    fn px4_mission_start_denials_retry_with_bounded_backoff() {
        let cfg = CommandConfig::default();
        let denied = CommandReply::Denied {
            result: CommandDenial::Denied,
            status_text: None,
        };
        let cmd = Intent::StartMission;
        assert_eq!(
            retry_after_denial(cmd, AutopilotKind::Px4, &denied, 0, &cfg),
            Some(Duration::from_millis(250))
        );
        assert_eq!(
            retry_after_denial(cmd, AutopilotKind::Px4, &denied, 2, &cfg),
            Some(Duration::from_millis(1000))
        );
        assert_eq!(
            retry_after_denial(cmd, AutopilotKind::Px4, &denied, 4, &cfg),
            None
        );
        assert_eq!(
            retry_after_denial(cmd, AutopilotKind::ArduPilot, &denied, 0, &cfg),
            None
        );
        assert_eq!(
            retry_after_denial(Intent::Arm, AutopilotKind::Px4, &denied, 0, &cfg),
            None
        );
    }
}
