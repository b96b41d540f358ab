//! The daemon's own record of a flight: every state it entered and every
//! alert it raised, one JSON line each with the wall clock, appended to
//! `flight-events.jsonl` in the flight folder as they happen (across
//! restarts, like the tlogs). The report's timeline and failsafes come from
//! here when it is there: the tlog shows what the autopilot did, this says
//! what mxd decided and why, on the same clock as the tlog.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use mxd_core::executor::{AlertKind, FlightState, Notice, Output};
use serde::{Deserialize, Serialize};

/// The file's name in the flight folder.
pub const FILE_NAME: &str = "flight-events.jsonl";

/// One line of the record.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FlightEvent {
    /// Microseconds since the Unix epoch, as the tlog's.
    pub unix_us: u64,
    #[serde(flatten)]
    pub what: What,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "event")]
pub enum What {
    State { state: FlightState },
    Alert { alert: AlertKind, message: String },
}

/// Appends the daemon's states and alerts to the flight folder's record.
#[derive(Debug)]
pub struct EventLog {
    path: PathBuf,
    file: Option<File>,
}

impl EventLog {
    pub fn new(flight_dir: &Path) -> EventLog {
        EventLog {
            path: flight_dir.join(FILE_NAME),
            file: None,
        }
    }

    /// Records `command` if it is a state change or an alert. A failure to
    /// write is returned for a warning: the record is for the report, the
    /// flight does not depend on it.
    pub fn record(&mut self, unix_us: u64, command: &Output) -> std::io::Result<()> {
        let what = match command {
            Output::Notice(Notice::StateChanged { to, .. }) => What::State { state: *to },
            Output::Notice(Notice::Alert(a)) => What::Alert {
                alert: a.kind,
                message: a.message.clone(),
            },
            _ => return Ok(()),
        };
        if self.file.is_none() {
            self.file = Some(
                OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(&self.path)?,
            );
        }
        let mut line = serde_json::to_string(&FlightEvent { unix_us, what })?;
        line.push('\n');
        match self.file.as_mut() {
            Some(f) => f.write_all(line.as_bytes()),
            None => Ok(()),
        }
    }
}

/// The record in `flight_dir`, if there is one; unreadable lines (a torn
/// last line after a kill) are skipped.
pub fn read(flight_dir: &Path) -> Option<Vec<FlightEvent>> {
    let file = File::open(flight_dir.join(FILE_NAME)).ok()?;
    Some(
        BufReader::new(file)
            .lines()
            .map_while(Result::ok)
            .filter_map(|l| serde_json::from_str(&l).ok())
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use mxd_core::executor::{Alert, AlertSeverity};
    use mxd_core::time::MonoTime;

    use super::*;

    #[test]
    fn states_and_alerts_read_back_and_a_torn_line_is_skipped() {
        let dir = std::env::temp_dir().join(format!("mxd-events-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let mut log = EventLog::new(&dir);
        log.record(
            10,
            &Output::Notice(Notice::StateChanged {
                from: FlightState::Armed,
                to: FlightState::TakeOff,
                at: MonoTime::from_ms(0),
            }),
        )
        .unwrap();
        log.record(
            20,
            &Output::Notice(Notice::Alert(Alert {
                kind: AlertKind::GeofenceBreach,
                severity: AlertSeverity::Critical,
                message: "outside the inclusion fence".into(),
            })),
        )
        .unwrap();
        log.record(
            30,
            &Output::Notice(Notice::HealthChanged {
                color: mxd_core::health::HealthColor::Green,
                reason: String::new(),
            }),
        )
        .unwrap();
        drop(log);
        let mut f = OpenOptions::new()
            .append(true)
            .open(dir.join(FILE_NAME))
            .unwrap();
        f.write_all(b"{\"unix_us\":40,\"event\":\"sta").unwrap();
        let back = read(&dir).unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(
            back[0].what,
            What::State {
                state: FlightState::TakeOff
            }
        );
        assert!(matches!(
            &back[1].what,
            What::Alert {
                alert: AlertKind::GeofenceBreach,
                ..
            }
        ));
        std::fs::remove_dir_all(&dir).ok();
    }
}
