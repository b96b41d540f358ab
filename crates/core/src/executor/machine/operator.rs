//! Operator commands (already verified by the bridge): whether each makes
//! sense in the current state, what it does, and the audit record either way.

use crate::executor::adopt;
use crate::executor::commands::{AlertKind, AlertSeverity, AuditRecord, Notice, Output};
use crate::executor::events::{OperatorAction, OperatorCommand};
use crate::executor::state::{FlightState, Variant};
use crate::failsafe::{BatteryOverride, FailsafeAction};
use crate::intent::Intent;
use crate::time::MonoTime;

use super::{Executor, LinkStatus, Out};

impl Executor {
    pub(super) fn on_operator(&mut self, now: MonoTime, cmd: OperatorCommand, out: &mut Out) {
        let verdict: Result<String, String> = match &cmd.action {
            OperatorAction::Launch => self.operator_launch(),
            OperatorAction::AcknowledgeDegraded => self.operator_ack(now, out),
            OperatorAction::OverrideBattery { floor_pct } => {
                let o = BatteryOverride {
                    operator_id: cmd.operator_id.clone(),
                    rationale: cmd.rationale.clone(),
                    granted_at: now,
                    floor_pct: *floor_pct,
                };
                match self.failsafe.ladders.apply_battery_override(o) {
                    Ok(()) => Ok(format!(
                        "battery floor lowered to {floor_pct} % for this flight"
                    )),
                    Err(e) => Err(e.to_string()),
                }
            }
            OperatorAction::Abort => self.operator_abort(now, out),
            OperatorAction::ReturnToLaunch => self.operator_rtl(now, out),
        };
        match verdict {
            Ok(reason) => self.audit(&cmd, true, reason, out),
            Err(reason) => {
                self.alert(
                    AlertSeverity::Warning,
                    AlertKind::OperatorCommandRejected,
                    format!(
                        "{:?} from {} refused: {reason}",
                        cmd.action, cmd.operator_id
                    ),
                    out,
                );
                self.audit(&cmd, false, reason, out);
            }
        }
    }

    fn operator_launch(&mut self) -> Result<String, String> {
        if self.cfg.variant == Variant::FixedWing {
            return Err("a fixed-wing is armed and launched by its pilot in AUTO".to_string());
        }
        if self.gate.launch_granted {
            return Err("launch already granted".to_string());
        }
        if self.ops.halted.is_some() {
            return Err("the executor is halted; abort first".to_string());
        }
        match self.state {
            FlightState::BitOk => {
                self.gate.launch_granted = true;
                Ok("arming and taking off".to_string())
            }
            s => Err(format!("launch is only accepted in BIT_OK, not in {s}")),
        }
    }

    fn operator_ack(&mut self, now: MonoTime, out: &mut Out) -> Result<String, String> {
        if self.state != FlightState::HealthOk {
            return Err(format!(
                "no DEGRADED BIT report to acknowledge in {}",
                self.state
            ));
        }
        match self.gate.bit_awaiting_ack.take() {
            Some(report) => {
                self.enter(FlightState::BitOk, now, out);
                Ok(format!("DEGRADED BIT acknowledged:\n{report}"))
            }
            None => Err("no DEGRADED BIT report is waiting for acknowledgement".to_string()),
        }
    }

    fn operator_abort(&mut self, now: MonoTime, out: &mut Out) -> Result<String, String> {
        if matches!(self.state, FlightState::PostFlightSync | FlightState::Done) {
            return Err(format!("the flight is already over ({})", self.state));
        }
        if self.vehicle.link == LinkStatus::Lost {
            return Err("the autopilot link is down; its own failsafe is in charge".to_string());
        }
        self.ops.halted = None;
        self.gate.launch_granted = false;
        if adopt::is_airborne(&self.vehicle.telemetry, self.cfg.airborne_alt_m) {
            if self.state == FlightState::Land {
                return Ok("already landing".to_string());
            }
            self.command_failsafe(FailsafeAction::Rtl, "operator abort".to_string(), now, out);
            return Ok("returning to launch, then landing".to_string());
        }
        self.ops.op = None;
        if self.vehicle.telemetry.armed {
            if self.cfg.variant == Variant::Multirotor {
                self.ops.command_direct(Intent::Land, out);
            }
            self.enter(FlightState::Land, now, out);
            Ok("armed on the ground: landing mode, waiting for disarm".to_string())
        } else {
            self.enter(FlightState::PostFlightSync, now, out);
            Ok("mission aborted on the ground".to_string())
        }
    }

    fn operator_rtl(&mut self, now: MonoTime, out: &mut Out) -> Result<String, String> {
        if self.vehicle.link != LinkStatus::Up {
            return Err("the autopilot link is not up".to_string());
        }
        if !adopt::is_airborne(&self.vehicle.telemetry, self.cfg.airborne_alt_m) {
            return Err("the vehicle is not in the air".to_string());
        }
        self.ops.halted = None;
        if self.state == FlightState::Land || self.failsafe.command.commanded >= FailsafeAction::Rtl
        {
            return Ok("already returning or landing".to_string());
        }
        self.command_failsafe(FailsafeAction::Rtl, "operator RTL".to_string(), now, out);
        Ok("returning to launch".to_string())
    }

    pub(super) fn audit(
        &self,
        cmd: &OperatorCommand,
        accepted: bool,
        reason: String,
        out: &mut Out,
    ) {
        out.push(Output::Notice(Notice::Audit(AuditRecord {
            operator_id: cmd.operator_id.clone(),
            command: cmd.action.clone(),
            rationale: cmd.rationale.clone(),
            accepted,
            reason,
        })));
    }
}
