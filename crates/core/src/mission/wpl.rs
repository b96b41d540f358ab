//! Mission Planner's `.waypoints` files (`QGC WPL 110`): the same MAVLink
//! items as a QGC plan, one tab-separated line each.
//!
//! `INDEX CURRENT FRAME COMMAND P1 P2 P3 P4 LAT LON ALT AUTOCONTINUE`; the
//! first line after the header is ArduPilot's home (seq 0), the rest are the
//! mission. The file is read into the plan form and checked by the `.plan`
//! importer, so both formats obey one set of rules; problems are reported
//! at `line N` of the file.

use serde_json::{Value, json};

use super::error::{MissionError, MissionErrorKind as K, MissionErrors, PlanImportError};
use super::model::Mission;
use super::qgc::import_plan;
use super::validate::MissionLimits;

const HEADER: &str = "QGC WPL 110";

/// Reads a `QGC WPL 110` file into a validated mission called `id`.
pub fn import_waypoints(
    text: &str,
    id: &str,
    limits: &MissionLimits,
) -> Result<Mission, MissionErrors> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    match lines.next() {
        Some((_, first)) if first.trim() == HEADER => {}
        Some((_, first)) => {
            return Err(MissionErrors(vec![MissionError::new(
                "line 1",
                K::Plan(PlanImportError::NotWaypointsFile(
                    first.trim().chars().take(40).collect(),
                )),
            )]));
        }
        None => {
            return Err(MissionErrors(vec![MissionError::new(
                "line 1",
                K::Plan(PlanImportError::NotWaypointsFile(String::new())),
            )]));
        }
    }
    let mut errors = Vec::new();
    let mut home = None;
    let mut items = Vec::new();
    // Per mission item: its line number in the file.
    let mut item_lines = Vec::new();
    for (n, line) in lines {
        let number = n + 1;
        let fields: Vec<&str> = line.split('\t').map(str::trim).collect();
        let fields: Vec<&str> = if fields.len() == 12 {
            fields
        } else {
            line.split_whitespace().collect()
        };
        if fields.len() != 12 {
            errors.push(MissionError::new(
                format!("line {number}"),
                K::WrongType {
                    expected: "12 tab-separated fields",
                    found: format!("{} fields", fields.len()),
                },
            ));
            continue;
        }
        let mut numbers = [0.0f64; 12];
        let mut ok = true;
        for (slot, field) in numbers.iter_mut().zip(&fields) {
            match field.parse::<f64>() {
                Ok(v) => *slot = v,
                Err(_) => {
                    errors.push(MissionError::new(
                        format!("line {number}"),
                        K::WrongType {
                            expected: "numbers",
                            found: format!("{field:?}"),
                        },
                    ));
                    ok = false;
                    break;
                }
            }
        }
        if !ok {
            continue;
        }
        let [
            index,
            _current,
            frame,
            command,
            p1,
            p2,
            p3,
            p4,
            lat,
            lon,
            alt,
            autocontinue,
        ] = numbers;
        if index == 0.0 && home.is_none() && items.is_empty() {
            home = Some(json!([lat, lon, alt]));
            continue;
        }
        // Mission Planner's DO_JUMP names the target by its seq, which is
        // the 1-based item number once home is left out: the doJumpId.
        items.push(json!({
            "type": "SimpleItem",
            "command": command as u64,
            "frame": frame as u64,
            "doJumpId": items.len() + 1,
            "autoContinue": autocontinue != 0.0,
            "params": [p1, p2, p3, p4, lat, lon, alt],
        }));
        item_lines.push(number);
    }
    if !errors.is_empty() {
        return Err(MissionErrors(errors));
    }
    let mut mission = json!({"version": 2, "firmwareType": 3, "items": items});
    if let (Some(home), Value::Object(m)) = (home, &mut mission) {
        m.insert("plannedHomePosition".to_string(), home);
    }
    let plan = json!({"fileType": "Plan", "version": 1, "mission": mission});
    let mut m = import_plan(&plan.to_string(), id, limits).map_err(|e| {
        MissionErrors(
            e.0.into_iter()
                .map(|mut e| {
                    e.path = line_path(&e.path, &item_lines);
                    e
                })
                .collect(),
        )
    })?;
    // The file names no vehicle or speeds, and the plan's firmwareType is
    // made up here: exported, the mission is marked as one not from a plan.
    m.plan_meta = None;
    Ok(m)
}

/// `mission.items[k].params[4]` → `line N (param 5)`.
fn line_path(path: &str, item_lines: &[usize]) -> String {
    let Some(rest) = path.strip_prefix("mission.items[") else {
        return path.replace("mission.plannedHomePosition", "line 2 (home)");
    };
    let Some((k, tail)) = rest.split_once(']') else {
        return path.to_string();
    };
    let Some(line) = k.parse::<usize>().ok().and_then(|k| item_lines.get(k)) else {
        return path.to_string();
    };
    let field = tail
        .strip_prefix(".params[")
        .and_then(|t| t.strip_suffix(']'))
        .and_then(|i| i.parse::<usize>().ok())
        .map(|i| format!(" (param {})", i + 1))
        .unwrap_or_else(|| match tail {
            ".frame" => " (frame)".to_string(),
            ".command" => " (command)".to_string(),
            _ => String::new(),
        });
    format!("line {line}{field}")
}

#[cfg(test)]
mod tests {
    use super::*;

    const FILE: &str = "QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t-35.363261\t149.165230\t584.000000\t1
1\t0\t3\t22\t0.000000\t0.000000\t0.000000\t0.000000\t-35.363261\t149.165230\t20.000000\t1
2\t0\t3\t16\t0.000000\t0.000000\t0.000000\t0.000000\t-35.362000\t149.165230\t30.000000\t1
3\t0\t3\t16\t0.000000\t0.000000\t0.000000\t0.000000\t-35.362000\t149.166500\t30.000000\t1
4\t0\t0\t177\t2.000000\t1.000000\t0.000000\t0.000000\t0.000000\t0.000000\t0.000000\t1
5\t0\t3\t21\t0.000000\t0.000000\t0.000000\t0.000000\t-35.363261\t149.165230\t0.000000\t1
";

    #[test]
    fn a_mission_planner_file_imports_as_planned_items() {
        let m = import_waypoints(FILE, "mp", &MissionLimits::default()).unwrap();
        let commands: Vec<u16> = m.items.iter().map(|i| i.command).collect();
        assert_eq!(commands, [22, 16, 16, 177, 21]);
        assert_eq!(m.items[3].params[0], 2.0, "jump to the first waypoint");
        assert_eq!(m.takeoff_alt_m, 20.0);
        assert_eq!(m.planned_home.map(|h| h.alt_m), Some(584.0));
        assert_eq!(
            m.plan_meta, None,
            "exported as any mission not from a .plan"
        );
        assert_eq!(m.items[1].params[4], -35.362);
    }

    #[test]
    fn problems_are_reported_by_line() {
        let bad = FILE.replace("-35.362000\t149.166500", "135.362000\t149.166500");
        let errors = import_waypoints(&bad, "mp", &MissionLimits::default()).unwrap_err();
        assert_eq!(
            errors.to_string(),
            "line 5 (param 5): 135.362 is outside -90..=90"
        );
        let errors =
            import_waypoints("QGC WPL 100\n", "mp", &MissionLimits::default()).unwrap_err();
        assert!(errors.to_string().starts_with("line 1:"), "{errors}");
    }
}
