//! How `mxd-operator watch` shows the daemon to a person: local wall-clock
//! times instead of epoch milliseconds, units on every number, each target
//! candidate with the commands that answer it, and the live telemetry as
//! one status line. On a terminal that line is redrawn in place (an event
//! is printed above it); anywhere else (a pipe, a log file, a test) it is a
//! plain line, written when the state, mode or arming changes and otherwise
//! at most once a second, and only when it reads differently.
//! `--json` bypasses all of this.

use crate::events::{
    CommandStatus, OutboundEvent, Severity, Stage, TargetCandidate, TelemetryOverlay,
};
use crate::wire::{CommandResult, EventMessage, TelemetryMessage};

/// Clears the terminal line the cursor is on and returns to its start.
const CLEAR_LINE: &str = "\r\x1b[2K";

/// The system's offset of local time from UTC, in seconds (`TZ`
/// included), as `date +%z` says it; 0 (UTC) when it cannot be asked.
/// Asked once when the watch starts: a session across a change to or from
/// summer time keeps the offset it started with.
pub fn local_offset_s() -> i64 {
    std::process::Command::new("date")
        .arg("+%z")
        .output()
        .ok()
        .and_then(|o| parse_utc_offset(String::from_utf8_lossy(&o.stdout).trim()))
        .unwrap_or(0)
}

/// `+0130` → 5400 s, `-0500` → -18000 s.
pub fn parse_utc_offset(text: &str) -> Option<i64> {
    let (sign, digits) = match text.as_bytes().first()? {
        b'+' => (1, &text[1..]),
        b'-' => (-1, &text[1..]),
        _ => return None,
    };
    if digits.len() != 4 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let hours: i64 = digits[..2].parse().ok()?;
    let minutes: i64 = digits[2..].parse().ok()?;
    Some(sign * (hours * 3600 + minutes * 60))
}

/// `HH:MM:SS.mmm` at `unix_ms` shifted by `offset_s`.
pub fn clock_time(unix_ms: u64, offset_s: i64) -> String {
    let local_ms = unix_ms as i64 + offset_s * 1000;
    let day_ms = local_ms.rem_euclid(86_400_000);
    format!(
        "{:02}:{:02}:{:02}.{:03}",
        day_ms / 3_600_000,
        day_ms / 60_000 % 60,
        day_ms / 1000 % 60,
        day_ms % 1000
    )
}

fn or_dash(v: Option<f64>, digits: usize, unit: &str) -> String {
    v.map_or_else(|| "-".to_string(), |v| format!("{v:.digits$} {unit}"))
}

/// The telemetry overlay as one line with units.
pub fn telemetry_line(o: &TelemetryOverlay) -> String {
    let position = match (o.lat_deg, o.lon_deg) {
        (Some(lat), Some(lon)) => format!("{lat:.6}, {lon:.6}"),
        _ => "no position".to_string(),
    };
    format!(
        "{} | {} | {} | alt {} above home | battery {} | {position}",
        o.state.as_deref().unwrap_or("-"),
        o.mode.as_deref().unwrap_or("-"),
        if o.armed { "ARMED" } else { "disarmed" },
        or_dash(o.alt_rel_m, 1, "m"),
        or_dash(o.battery_pct, 0, "%"),
    )
}

/// Distance (m) and compass direction from `from` to `to`, on a sphere.
fn distance_and_direction(from: (f64, f64), to: (f64, f64)) -> (f64, &'static str) {
    const R: f64 = 6_371_000.0;
    let (la1, lo1) = (from.0.to_radians(), from.1.to_radians());
    let (la2, lo2) = (to.0.to_radians(), to.1.to_radians());
    let (dla, dlo) = (la2 - la1, lo2 - lo1);
    let a = (dla / 2.0).sin().powi(2) + la1.cos() * la2.cos() * (dlo / 2.0).sin().powi(2);
    let d = 2.0 * R * a.sqrt().asin();
    let y = dlo.sin() * la2.cos();
    let x = la1.cos() * la2.sin() - la1.sin() * la2.cos() * dlo.cos();
    let bearing = y.atan2(x).to_degrees().rem_euclid(360.0);
    const POINTS: [&str; 8] = ["N", "NE", "E", "SE", "S", "SW", "W", "NW"];
    (d, POINTS[((bearing + 22.5) / 45.0) as usize % 8])
}

fn stage_name(stage: Stage) -> &'static str {
    match stage {
        Stage::Bridge => "operator bridge",
        Stage::Executor => "executor",
    }
}

/// The watch's screen: turns what the daemon says into text to write.
#[derive(Debug)]
pub struct Console {
    in_place: bool,
    url: String,
    operator: String,
    status: Option<String>,
    plain_last: Option<PlainLast>,
    position: Option<(f64, f64)>,
    offset_s: i64,
}

/// The last telemetry line written as a plain line.
#[derive(Debug)]
struct PlainLast {
    phase: (Option<String>, Option<String>, bool),
    body: String,
    time_ms: u64,
}

/// How often a plain telemetry line may repeat a changed altitude, battery
/// or position (the overlay comes at 5 Hz).
pub const PLAIN_TELEMETRY_EVERY_MS: u64 = 1000;

impl Console {
    /// `in_place`: redraw the telemetry line (stdout is a terminal).
    /// `url` and `operator` go into the commands it suggests.
    pub fn new(in_place: bool, url: &str, operator: &str) -> Console {
        Console {
            in_place,
            url: url.to_string(),
            operator: operator.to_string(),
            status: None,
            plain_last: None,
            position: None,
            offset_s: local_offset_s(),
        }
    }

    /// A fixed UTC offset instead of the system's time zone (tests).
    pub fn with_utc_offset(mut self, offset_s: i64) -> Console {
        self.offset_s = offset_s;
        self
    }

    fn time(&self, unix_ms: u64) -> String {
        clock_time(unix_ms, self.offset_s)
    }

    /// Text printed above the status line (lines end in `\n`), with the
    /// status line redrawn after it on a terminal.
    pub fn message(&mut self, text: &str) -> String {
        let mut out = String::new();
        if self.in_place && self.status.is_some() {
            out.push_str(CLEAR_LINE);
        }
        out.push_str(text);
        if !text.ends_with('\n') {
            out.push('\n');
        }
        if self.in_place
            && let Some(s) = &self.status
        {
            out.push_str(s);
        }
        out
    }

    /// A durable event: `#SEQ HH:MM:SS.mmm what happened`.
    pub fn event(&mut self, e: &EventMessage) -> String {
        let text = format!(
            "#{:<5} {} {}",
            e.seq,
            self.time(e.time_ms),
            self.describe(&e.event)
        );
        self.message(&text)
    }

    /// A telemetry snapshot: the status line.
    pub fn telemetry(&mut self, t: &TelemetryMessage) -> String {
        if let (Some(lat), Some(lon)) = (t.overlay.lat_deg, t.overlay.lon_deg) {
            self.position = Some((lat, lon));
        }
        let line = format!("{} {}", self.time(t.time_ms), telemetry_line(&t.overlay));
        if self.in_place {
            self.status = Some(line.clone());
            return format!("{CLEAR_LINE}{line}");
        }
        // Plain lines say only what changed: a new state, mode or arming at
        // once, anything else (altitude, battery, position) at most once a
        // second; the time alone is no change.
        let phase = (
            t.overlay.state.clone(),
            t.overlay.mode.clone(),
            t.overlay.armed,
        );
        let body = telemetry_line(&t.overlay);
        let due = match &self.plain_last {
            None => true,
            Some(last) => {
                last.phase != phase
                    || (last.body != body
                        && t.time_ms.saturating_sub(last.time_ms) >= PLAIN_TELEMETRY_EVERY_MS)
            }
        };
        if !due {
            return String::new();
        }
        self.plain_last = Some(PlainLast {
            phase,
            body,
            time_ms: t.time_ms,
        });
        self.status = Some(line.clone());
        format!("{line}\n")
    }

    /// The answer to a command this connection sent.
    pub fn command_result(&mut self, r: &CommandResult) -> String {
        let stage = stage_name(r.stage);
        let verdict = if r.accepted() { "accepted" } else { "rejected" };
        let code = r
            .code
            .as_deref()
            .map(|c| format!(" [{c}]"))
            .unwrap_or_default();
        self.message(&format!(
            "{} {verdict} by the {stage}{code}: {}",
            r.command_id, r.reason
        ))
    }

    fn command_hint(&self, command: &str, args: &str) -> String {
        format!(
            "mxd-operator {command} {}{args} --key KEY --operator {} --rationale WHY",
            self.url, self.operator
        )
    }

    fn describe(&self, event: &OutboundEvent) -> String {
        match event {
            OutboundEvent::StateChanged { from, to } => format!("state {from} -> {to}"),
            OutboundEvent::BitReport {
                overall,
                lines,
                report_id,
                mission_sha256,
            } => {
                let mut s = format!(
                    "pre-flight BIT {overall} (report {report_id}, mission sha256 {mission_sha256})"
                );
                for l in lines {
                    s.push_str(&format!(
                        "\n      {:<20} {:<9} {}",
                        l.item, l.verdict, l.reason
                    ));
                }
                if overall == "DEGRADED" {
                    s.push_str(&format!(
                        "\n      the daemon waits for an acknowledgement: {}",
                        self.command_hint("ack-bit", &format!(" --report {report_id}"))
                    ));
                }
                s
            }
            OutboundEvent::Alert {
                severity,
                alert,
                message,
            } => {
                let severity = match severity {
                    Severity::Info => "info",
                    Severity::Warning => "WARNING",
                    Severity::Critical => "CRITICAL",
                };
                format!("{severity} alert {alert}: {message}")
            }
            OutboundEvent::HealthChanged {
                component,
                color,
                reason,
            } => format!("health {component} {color}: {reason}"),
            OutboundEvent::CommandResult {
                command_id,
                status,
                stage,
                reason,
            } => {
                let status = match status {
                    CommandStatus::Accepted => "accepted",
                    CommandStatus::Rejected => "rejected",
                };
                format!(
                    "command {command_id} {status} by the {}: {reason}",
                    stage_name(*stage)
                )
            }
            OutboundEvent::TargetCandidate(c) => self.candidate(c),
            OutboundEvent::Plan(p) => format!(
                "plan {} ({}): {} waypoints, a route of {} points, {} fences, {} rally points",
                p.mission_id,
                p.source,
                p.waypoints.len(),
                p.route.len(),
                p.fences.len(),
                p.rally.len()
            ),
            OutboundEvent::Overflow {
                refused,
                first_refused_ms,
                last_refused_ms,
                kinds,
            } => format!(
                "OVERFLOW: {refused} events were refused while the queue was full, {} to {}: {kinds:?}",
                self.time(*first_refused_ms),
                self.time(*last_refused_ms)
            ),
        }
    }

    fn candidate(&self, c: &TargetCandidate) -> String {
        let status = match c.status.as_str() {
            "candidate" => "proposed",
            other => other,
        };
        let mut s = format!(
            "target candidate {}: {} at {:.6}, {:.6}",
            c.candidate_id, c.class, c.lat_deg, c.lon_deg
        );
        if let Some(alt) = c.alt_amsl_m {
            s.push_str(&format!(" {alt:.0} m AMSL"));
        }
        if let Some(from) = self.position {
            let (d, dir) = distance_and_direction(from, (c.lat_deg, c.lon_deg));
            s.push_str(&format!(", {d:.0} m {dir} of the vehicle"));
        }
        s.push_str(&format!(
            "; confidence {:.0} %, seen {} to {}; {status}",
            c.confidence * 100.0,
            self.time(c.first_seen_ms),
            self.time(c.last_seen_ms)
        ));
        let id = format!(" --candidate {}", c.candidate_id);
        match c.status.as_str() {
            "candidate" => {
                for command in ["confirm-target", "reject-target", "follow"] {
                    s.push_str(&format!("\n      {}", self.command_hint(command, &id)));
                }
            }
            "confirmed" => s.push_str(&format!(
                "\n      {}\n      {}",
                self.command_hint("follow", &id),
                self.command_hint("release", "")
            )),
            _ => {}
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::events::BitLine;
    use crate::wire::PROTOCOL_VERSION;

    /// 2026-12-24 21:31:05.360 UTC.
    const T: u64 = 1_798_147_865_360;

    fn overlay() -> TelemetryOverlay {
        TelemetryOverlay {
            lat_deg: Some(-35.363261),
            lon_deg: Some(149.16523),
            alt_amsl_m: Some(596.3),
            alt_rel_m: Some(12.34),
            mode: Some("auto".into()),
            armed: true,
            battery_pct: Some(87.4),
            state: Some("FLY_MISSION".into()),
        }
    }

    fn telemetry(time_ms: u64, overlay: TelemetryOverlay) -> TelemetryMessage {
        TelemetryMessage {
            v: PROTOCOL_VERSION,
            time_ms,
            overlay,
        }
    }

    fn event(seq: u64, event: OutboundEvent) -> EventMessage {
        EventMessage {
            v: PROTOCOL_VERSION,
            seq,
            time_ms: T,
            event,
            audit: crate::audit::AuditAnchor {
                n: 0,
                head: crate::audit::GENESIS.into(),
            },
        }
    }

    fn console(in_place: bool) -> Console {
        Console::new(in_place, "ws://127.0.0.1:7700/", "alice").with_utc_offset(3600)
    }

    #[test]
    fn times_are_local_wall_clock_and_offsets_parse() {
        assert_eq!(clock_time(T, 0), "21:31:05.360");
        assert_eq!(clock_time(T, 3600), "22:31:05.360");
        assert_eq!(clock_time(T, -22 * 3600), "23:31:05.360");
        assert_eq!(parse_utc_offset("+0530"), Some(19_800));
        assert_eq!(parse_utc_offset("-0500"), Some(-18_000));
        assert_eq!(parse_utc_offset("UTC"), None);
        assert_eq!(parse_utc_offset("+05"), None);
    }

    #[test]
    fn telemetry_is_one_line_with_units() {
        let line = telemetry_line(&overlay());
        assert_eq!(
            line,
            "FLY_MISSION | auto | ARMED | alt 12.3 m above home | battery 87 % | -35.363261, 149.165230"
        );
        let empty = telemetry_line(&TelemetryOverlay::default());
        assert_eq!(
            empty,
            "- | - | disarmed | alt - above home | battery - | no position"
        );
        assert!(!empty.contains("None") && !empty.contains("Some"));
    }

    #[test]
    fn on_a_terminal_the_status_line_is_redrawn_and_events_print_above_it() {
        let mut c = console(true);
        let first = c.telemetry(&telemetry(T, overlay()));
        assert_eq!(
            first,
            format!("{CLEAR_LINE}22:31:05.360 {}", telemetry_line(&overlay()))
        );
        assert!(!first.contains('\n'), "the status line is never scrolled");
        let mut higher = overlay();
        higher.alt_rel_m = Some(20.0);
        let second = c.telemetry(&telemetry(T + 200, higher));
        assert!(second.starts_with(CLEAR_LINE) && second.contains("alt 20.0 m"));
        let e = c.event(&event(
            12,
            OutboundEvent::StateChanged {
                from: "TAKEOFF".into(),
                to: "FLY_MISSION".into(),
            },
        ));
        // Cleared, the event on its own line, the status line back under it.
        assert!(e.starts_with(CLEAR_LINE), "{e:?}");
        let (printed, status) = e[CLEAR_LINE.len()..].split_once('\n').unwrap();
        assert_eq!(printed, "#12    22:31:05.360 state TAKEOFF -> FLY_MISSION");
        assert!(
            status.contains("alt 20.0 m") && !status.contains('\n'),
            "{status:?}"
        );
    }

    #[test]
    fn elsewhere_telemetry_is_plain_lines_written_when_they_change() {
        let mut c = console(false);
        let first = c.telemetry(&telemetry(T, overlay()));
        assert_eq!(
            first,
            format!("22:31:05.360 {}\n", telemetry_line(&overlay()))
        );
        // Five times a second the same: nothing more.
        assert_eq!(c.telemetry(&telemetry(T + 200, overlay())), "");
        // Climbing: at most a line a second.
        let mut higher = overlay();
        higher.alt_rel_m = Some(14.0);
        assert_eq!(c.telemetry(&telemetry(T + 400, higher.clone())), "");
        let climbed = c.telemetry(&telemetry(T + 1000, higher));
        assert!(climbed.contains("alt 14.0 m"), "{climbed:?}");
        // A new state at once.
        let mut rtl = overlay();
        rtl.state = Some("LAND".into());
        rtl.mode = Some("rtl".into());
        let changed = c.telemetry(&telemetry(T + 1200, rtl));
        assert_eq!(
            changed,
            "22:31:06.560 LAND | rtl | ARMED | alt 12.3 m above home | battery 87 % | -35.363261, 149.165230\n"
        );
        assert!(!changed.contains('\x1b'));
        let e = c.event(&event(
            3,
            OutboundEvent::Alert {
                severity: Severity::Warning,
                alert: "bit_degraded".into(),
                message: "no fence".into(),
            },
        ));
        assert_eq!(
            e,
            "#3     22:31:05.360 WARNING alert bit_degraded: no fence\n"
        );
        assert!(!e.contains(&T.to_string()), "no raw epoch milliseconds");
    }

    #[test]
    fn a_candidate_names_its_id_where_it_is_and_the_commands_that_answer_it() {
        let mut c = console(false);
        c.telemetry(&telemetry(T, overlay()));
        let candidate = TargetCandidate {
            candidate_id: "7".into(),
            class: "vehicle".into(),
            // About 111 m north of the vehicle.
            lat_deg: -35.362261,
            lon_deg: 149.16523,
            alt_amsl_m: None,
            confidence: 0.874,
            first_seen_ms: T - 3000,
            last_seen_ms: T,
            status: "candidate".into(),
        };
        let text = c.event(&event(4, OutboundEvent::TargetCandidate(candidate.clone())));
        assert!(
            text.starts_with(
                "#4     22:31:05.360 target candidate 7: vehicle at -35.362261, 149.165230, 111 m N of the vehicle; confidence 87 %, seen 22:31:02.360 to 22:31:05.360; proposed\n"
            ),
            "{text}"
        );
        for command in ["confirm-target", "reject-target", "follow"] {
            assert!(
                text.contains(&format!(
                    "mxd-operator {command} ws://127.0.0.1:7700/ --candidate 7 --key KEY --operator alice"
                )),
                "{command}: {text}"
            );
        }
        let confirmed = TargetCandidate {
            status: "confirmed".into(),
            ..candidate
        };
        let text = c.event(&event(5, OutboundEvent::TargetCandidate(confirmed)));
        assert!(text.contains("; confirmed\n"), "{text}");
        assert!(
            text.contains("mxd-operator release ws://127.0.0.1:7700/ --key"),
            "{text}"
        );
        assert!(!text.contains("confirm-target"), "{text}");
    }

    #[test]
    fn a_degraded_bit_says_how_to_acknowledge_it() {
        let mut c = console(false);
        let text = c.event(&event(
            2,
            OutboundEvent::BitReport {
                overall: "DEGRADED".into(),
                lines: vec![BitLine {
                    item: "geofence".into(),
                    verdict: "DEGRADED".into(),
                    reason: "no inclusion fence".into(),
                }],
                report_id: "r1".into(),
                mission_sha256: "m1".into(),
            },
        ));
        assert!(
            text.contains("pre-flight BIT DEGRADED (report r1"),
            "{text}"
        );
        assert!(text.contains("geofence"), "{text}");
        assert!(
            text.contains(
                "mxd-operator ack-bit ws://127.0.0.1:7700/ --report r1 --key KEY --operator alice"
            ),
            "{text}"
        );
        let pass = c.event(&event(
            3,
            OutboundEvent::BitReport {
                overall: "PASS".into(),
                lines: vec![],
                report_id: "r2".into(),
                mission_sha256: "m1".into(),
            },
        ));
        assert!(!pass.contains("ack-bit"), "{pass}");
    }
}
