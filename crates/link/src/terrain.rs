//! Terrain heights for the autopilot, when the operator has declared the
//! ground flat (`mission.terrain = "flat"`).
//!
//! ArduPilot flies a terrain-relative item only with terrain data, which it
//! asks the ground station for, block by block (TERRAIN_REQUEST: a 56-bit
//! mask of 4×4 grids). Without answers a copter goes into its terrain
//! failsafe at such an item. With the ground declared flat, every requested
//! grid is answered with the home's height, so the autopilot flies what mxd
//! checked.

use mavlink::MessageData;
use mavlink::dialects::ardupilotmega::{MavMessage, TERRAIN_DATA_DATA, TERRAIN_REQUEST_DATA};
use mxd_core::telemetry::AutopilotKind;

use crate::telemetry::StreamRate;

/// ArduPilot sends its terrain requests as a message stream (MSG_TERRAIN):
/// on a channel that has not asked for it, ArduCopter never asks, and flies
/// a terrain-relative waypoint without terrain data (measured: it descended
/// into the ground on ArduCopter 4.7 SITL). Asked for at this rate when the
/// ground is declared flat.
pub fn request_stream() -> StreamRate {
    StreamRate {
        message_id: TERRAIN_REQUEST_DATA::ID,
        rate_hz: 5.0,
        armed_rate_hz: None,
        only_from: Some(AutopilotKind::ArduPilot),
    }
}

/// The TERRAIN_DATA answers to `request`: one per requested grid, every
/// point at `height_amsl_m`.
pub fn flat_answers(request: &TERRAIN_REQUEST_DATA, height_amsl_m: f64) -> Vec<MavMessage> {
    let height = height_amsl_m
        .round()
        .clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16;
    (0u8..56)
        .filter(|bit| request.mask & (1u64 << bit) != 0)
        .map(|gridbit| {
            MavMessage::TERRAIN_DATA(TERRAIN_DATA_DATA {
                lat: request.lat,
                lon: request.lon,
                grid_spacing: request.grid_spacing,
                data: [height; 16],
                gridbit,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_requested_grid_is_answered_at_the_height() {
        let request = TERRAIN_REQUEST_DATA {
            mask: 0b1001 | (1 << 55),
            lat: -353_632_610,
            lon: 1_491_652_300,
            grid_spacing: 100,
        };
        let answers = flat_answers(&request, 584.4);
        let bits: Vec<u8> = answers
            .iter()
            .map(|m| match m {
                MavMessage::TERRAIN_DATA(d) => {
                    assert_eq!(
                        (d.lat, d.lon, d.grid_spacing),
                        (request.lat, request.lon, 100)
                    );
                    assert_eq!(d.data, [584; 16]);
                    d.gridbit
                }
                other => panic!("{other:?}"),
            })
            .collect();
        assert_eq!(bits, [0, 3, 55]);
    }
}
