//! QGroundControl's structure scan, built into mission items the way QGC
//! builds them.
//!
//! QGC saves a structure scan as its settings only (the structure's
//! outline, heights, layers, camera), never the items it flies, and builds
//! those again each time it loads the plan. mxd builds the same items from
//! the same settings, so the vehicle flies what the operator saw in QGC: an
//! entrance waypoint over the first corner of the flight path, the camera
//! pointed at the structure, then per layer one orbit of the outline offset
//! outward by the camera's distance to the surface (the camera triggering
//! by distance from the first corner on), the camera back to neutral, and
//! an exit waypoint over the entrance. The entry corner is the first: QGC
//! does not save the one chosen in its editor, so a reloaded plan starts
//! there too.
//!
//! One difference, per autopilot. QGC points the camera with
//! DO_SET_ROI_WPNEXT_OFFSET (196), which ArduPilot's mission storage does
//! not hold: ArduCopter 4.7 answers the upload MAV_MISSION_UNSUPPORTED and
//! keeps nothing. For a plan made for ArduPilot (`firmwareType` 3) mxd
//! points it with DO_SET_ROI_LOCATION (195) at the middle of the structure,
//! half way up the scanned height, instead.

use serde_json::{Map, Value};
use thiserror::Error;

use crate::mission::item::{MissionItem, cmd, frame};
use crate::position::{AltFrame, LatLon, Location};

/// The most layers a structure scan may have (each is one orbit).
pub const MAX_LAYERS: usize = 100;

/// The sphere QGC's local tangent plane uses (`QGCGeo`), in metres.
const EARTH_RADIUS_M: f64 = 6_371_000.0;

/// A structure scan's settings as QGC saves them (`version` 3).
#[derive(Clone, Debug, PartialEq)]
pub struct StructureScan {
    /// The structure's outline, clockwise as QGC draws it.
    pub outline: Vec<LatLon>,
    /// `CameraCalc.DistanceToSurface`: how far out the flight path runs.
    pub distance_m: f64,
    /// `CameraCalc.AdjustedFootprintFrontal`: the height of one layer.
    pub layer_height_m: f64,
    /// `CameraCalc.AdjustedFootprintSide`: the camera's trigger distance.
    pub trigger_distance_m: f64,
    /// `EntranceAltitude`, above home.
    pub entrance_alt_m: f64,
    /// `ScanBottomAlt`, above home.
    pub bottom_alt_m: f64,
    /// `StructureHeight`, above home.
    pub height_m: f64,
    pub layers: usize,
    /// `GimbalPitch`, degrees (sent to PX4 only).
    pub gimbal_pitch_deg: f64,
    /// `StartFromTop`: the first layer is the highest.
    pub from_top: bool,
}

/// Why a structure scan cannot be built. The plan is refused.
#[derive(Clone, Debug, PartialEq, Error)]
pub enum StructureScanError {
    #[error("version {0} is not supported (QGC writes and reads version 3)")]
    Version(String),
    #[error("{0} is missing or not a number")]
    Missing(&'static str),
    #[error("{field} is {value}; it must be {bound}")]
    OutOfRange {
        field: &'static str,
        value: f64,
        bound: &'static str,
    },
    #[error("the structure's outline has {0} vertices; a structure needs at least 3")]
    TooFewVertices(usize),
    #[error(
        "the structure's outline runs counter-clockwise, so QGC's offset would put the flight path inside the structure (QGC draws outlines clockwise)"
    )]
    CounterClockwise,
    #[error(
        "Layers is {saved}, but StructureHeight, ScanBottomAlt and CameraCalc.AdjustedFootprintFrontal give {computed} layers, which is what QGC shows on loading it"
    )]
    LayersDisagree { saved: f64, computed: usize },
    #[error(
        "{layers} layers ({height_m} m of structure at {layer_height_m} m a layer) is more than {MAX_LAYERS}"
    )]
    TooManyLayers {
        layers: f64,
        height_m: f64,
        layer_height_m: f64,
    },
    #[error(
        "outline edges {0} and {1} are parallel, so the offset flight path has no corner there"
    )]
    ParallelEdges(usize, usize),
}

impl StructureScan {
    /// Reads a `StructureScan` complex item; `outline` is its `polygon`,
    /// already read as positions.
    pub fn read(
        obj: &Map<String, Value>,
        outline: Vec<LatLon>,
    ) -> Result<StructureScan, StructureScanError> {
        match obj.get("version").and_then(Value::as_u64) {
            Some(3) => {}
            other => {
                return Err(StructureScanError::Version(
                    other.map_or("missing".to_string(), |v| v.to_string()),
                ));
            }
        }
        let number = |o: &Map<String, Value>, key: &'static str| {
            o.get(key)
                .and_then(Value::as_f64)
                .filter(|v| v.is_finite())
                .ok_or(StructureScanError::Missing(key))
        };
        let camera = obj
            .get("CameraCalc")
            .and_then(Value::as_object)
            .ok_or(StructureScanError::Missing("CameraCalc"))?;
        let positive = |field: &'static str, value: f64| {
            if value > 0.0 {
                Ok(value)
            } else {
                Err(StructureScanError::OutOfRange {
                    field,
                    value,
                    bound: "above 0",
                })
            }
        };
        let distance_m = positive(
            "CameraCalc.DistanceToSurface",
            number(camera, "DistanceToSurface")?,
        )?;
        let layer_height_m = positive(
            "CameraCalc.AdjustedFootprintFrontal",
            number(camera, "AdjustedFootprintFrontal")?,
        )?;
        let trigger_distance_m = number(camera, "AdjustedFootprintSide")?;
        if trigger_distance_m < 0.0 {
            return Err(StructureScanError::OutOfRange {
                field: "CameraCalc.AdjustedFootprintSide",
                value: trigger_distance_m,
                bound: "0 (no triggering) or more",
            });
        }
        let bottom_alt_m = number(obj, "ScanBottomAlt")?;
        let height_m = number(obj, "StructureHeight")?;
        let saved = number(obj, "Layers")?;
        let surface_m = (height_m - bottom_alt_m).max(0.0);
        let computed = (surface_m / layer_height_m).ceil().max(1.0);
        if computed > MAX_LAYERS as f64 {
            return Err(StructureScanError::TooManyLayers {
                layers: computed,
                height_m: surface_m,
                layer_height_m,
            });
        }
        let layers = computed as usize;
        if saved != computed {
            return Err(StructureScanError::LayersDisagree {
                saved,
                computed: layers,
            });
        }
        if outline.len() < 3 {
            return Err(StructureScanError::TooFewVertices(outline.len()));
        }
        if signed_area(&outline) > 0.0 {
            return Err(StructureScanError::CounterClockwise);
        }
        Ok(StructureScan {
            outline,
            distance_m,
            layer_height_m,
            trigger_distance_m,
            entrance_alt_m: number(obj, "EntranceAltitude")?,
            bottom_alt_m,
            height_m,
            layers,
            gimbal_pitch_deg: number(obj, "GimbalPitch")?,
            from_top: obj
                .get("StartFromTop")
                .and_then(Value::as_bool)
                .ok_or(StructureScanError::Missing("StartFromTop"))?,
        })
    }

    /// The path flown round the structure: each outline edge moved
    /// `distance_m` outward (to its left, the outline being clockwise),
    /// corner `i` where the moved edges before and after vertex `i` meet.
    pub fn flight_path(&self) -> Result<Vec<LatLon>, StructureScanError> {
        let origin = self.outline[0];
        let local: Vec<(f64, f64)> = self.outline.iter().map(|p| to_local(origin, *p)).collect();
        let n = local.len();
        let moved: Vec<((f64, f64), (f64, f64))> = (0..n)
            .map(|i| {
                let (a, b) = (local[i], local[(i + 1) % n]);
                let (dx, dy) = (b.0 - a.0, b.1 - a.1);
                let len = dx.hypot(dy);
                let (nx, ny) = (-dy / len * self.distance_m, dx / len * self.distance_m);
                ((a.0 + nx, a.1 + ny), (dx, dy))
            })
            .collect();
        (0..n)
            .map(|i| {
                let prev = (i + n - 1) % n;
                let (p, r) = moved[prev];
                let (q, s) = moved[i];
                let cross = r.0 * s.1 - r.1 * s.0;
                if cross.abs() < 1e-9 * r.0.hypot(r.1) * s.0.hypot(s.1) {
                    return Err(StructureScanError::ParallelEdges(prev, i));
                }
                let t = ((q.0 - p.0) * s.1 - (q.1 - p.1) * s.0) / cross;
                Ok(from_local(origin, (p.0 + t * r.0, p.1 + t * r.1)))
            })
            .collect()
    }

    /// The items QGC flies for this scan, for an ArduPilot vehicle or not.
    /// There are `4 + layers × (corners + 3)` of them.
    pub fn items(&self, ardupilot: bool) -> Result<Vec<MissionItem>, StructureScanError> {
        let path = self.flight_path()?;
        let waypoint = |p: LatLon, alt_m: f64| {
            MissionItem::located(
                cmd::NAV_WAYPOINT,
                [0.0, 0.0, 0.0, f64::NAN],
                &Location::new(p.lat_deg, p.lon_deg, alt_m, AltFrame::Relative),
            )
        };
        let mission_item = |command: u16, params: [f64; 7]| MissionItem {
            params,
            ..MissionItem::new(command, frame::MISSION)
        };
        let mut items = Vec::with_capacity(4 + self.layers * (path.len() + 3));
        items.push(waypoint(path[0], self.entrance_alt_m));
        items.push(if ardupilot {
            let n = self.outline.len() as f64;
            let (lat, lon) = self.outline.iter().fold((0.0, 0.0), |(a, b), p| {
                (a + p.lat_deg / n, b + p.lon_deg / n)
            });
            MissionItem::located(
                cmd::DO_SET_ROI_LOCATION,
                [0.0; 4],
                &Location::new(
                    lat,
                    lon,
                    (self.bottom_alt_m + self.height_m) / 2.0,
                    AltFrame::Relative,
                ),
            )
        } else {
            mission_item(
                cmd::DO_SET_ROI_WPNEXT_OFFSET,
                [0.0, 0.0, 0.0, 0.0, self.gimbal_pitch_deg, 0.0, 90.0],
            )
        });
        let half = self.layer_height_m / 2.0;
        let (first, step) = if self.from_top {
            (self.height_m - half, -self.layer_height_m)
        } else {
            (self.bottom_alt_m + half, self.layer_height_m)
        };
        for layer in 0..self.layers {
            let alt_m = first + step * layer as f64;
            for corner in 0..=path.len() {
                items.push(waypoint(path[corner % path.len()], alt_m));
                if corner == 0 {
                    items.push(mission_item(
                        cmd::DO_SET_CAM_TRIGG_DIST,
                        [self.trigger_distance_m, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0],
                    ));
                }
            }
            items.push(mission_item(cmd::DO_SET_CAM_TRIGG_DIST, [0.0; 7]));
        }
        items.push(mission_item(cmd::DO_SET_ROI_NONE, [0.0; 7]));
        items.push(waypoint(path[0], self.entrance_alt_m));
        Ok(items)
    }
}

/// Twice the outline's area in the local plane, positive when it runs
/// counter-clockwise seen from above.
fn signed_area(outline: &[LatLon]) -> f64 {
    let origin = outline[0];
    let local: Vec<(f64, f64)> = outline.iter().map(|p| to_local(origin, *p)).collect();
    (0..local.len())
        .map(|i| {
            let (a, b) = (local[i], local[(i + 1) % local.len()]);
            a.0 * b.1 - b.0 * a.1
        })
        .sum()
}

/// East and north of `origin` on QGC's local plane (azimuthal equidistant).
fn to_local(origin: LatLon, p: LatLon) -> (f64, f64) {
    let (lat, lon) = (p.lat_deg.to_radians(), p.lon_deg.to_radians());
    let (lat0, lon0) = (origin.lat_deg.to_radians(), origin.lon_deg.to_radians());
    let cos_c = lat0.sin() * lat.sin() + lat0.cos() * lat.cos() * (lon - lon0).cos();
    let c = cos_c.clamp(-1.0, 1.0).acos();
    let k = if c.abs() < f64::EPSILON {
        1.0
    } else {
        c / c.sin()
    };
    let north = k * (lat0.cos() * lat.sin() - lat0.sin() * lat.cos() * (lon - lon0).cos());
    let east = k * lat.cos() * (lon - lon0).sin();
    (east * EARTH_RADIUS_M, north * EARTH_RADIUS_M)
}

/// The inverse of [`to_local`].
fn from_local(origin: LatLon, (east, north): (f64, f64)) -> LatLon {
    let (x, y) = (north / EARTH_RADIUS_M, east / EARTH_RADIUS_M);
    let c = x.hypot(y);
    let (lat0, lon0) = (origin.lat_deg.to_radians(), origin.lon_deg.to_radians());
    if c < f64::EPSILON {
        return origin;
    }
    let lat = (c.cos() * lat0.sin() + x * c.sin() * lat0.cos() / c).asin();
    let lon = lon0 + (y * c.sin()).atan2(c * lat0.cos() * c.cos() - x * lat0.sin() * c.sin());
    LatLon::new(lat.to_degrees(), lon.to_degrees())
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    const CORNER: LatLon = LatLon::new(-35.3620, 149.1650);

    /// A 30 m square north-east of `CORNER`, clockwise from its south-west
    /// corner, scanned from 10 m out, 5 m layers from 5 m to 15 m.
    fn square() -> Vec<LatLon> {
        let north = CORNER.destination(0.0, 30.0);
        vec![
            CORNER,
            north,
            north.destination(90.0, 30.0),
            CORNER.destination(90.0, 30.0),
        ]
    }

    fn settings() -> Value {
        json!({
            "type": "ComplexItem", "complexItemType": "StructureScan", "version": 3,
            "CameraCalc": {
                "AdjustedFootprintFrontal": 5, "AdjustedFootprintSide": 8,
                "CameraName": "Manual (no camera specs)", "DistanceToSurface": 10,
                "DistanceMode": 1, "version": 2
            },
            "EntranceAltitude": 25, "GimbalPitch": -15, "Layers": 2,
            "ScanBottomAlt": 5, "StartFromTop": false, "StructureHeight": 15,
            "polygon": square().iter().map(|p| json!([p.lat_deg, p.lon_deg])).collect::<Vec<_>>()
        })
    }

    fn scan(v: &Value) -> Result<StructureScan, StructureScanError> {
        StructureScan::read(v.as_object().unwrap(), square())
    }

    #[test]
    fn the_flight_path_runs_the_scan_distance_outside_every_edge() {
        let s = scan(&settings()).unwrap();
        let path = s.flight_path().unwrap();
        assert_eq!(path.len(), 4);
        // A square moved 10 m out: corners 10 m out on both axes.
        let sw = CORNER.destination(180.0, 10.0).destination(270.0, 10.0);
        assert!(path[0].distance_m(&sw) < 0.05, "{:?}", path[0]);
        let ne = square()[2].destination(0.0, 10.0).destination(90.0, 10.0);
        assert!(path[2].distance_m(&ne) < 0.05, "{:?}", path[2]);
        for (p, q) in [(0, 1), (1, 2), (2, 3), (3, 0)] {
            assert!((path[p].distance_m(&path[q]) - 50.0).abs() < 0.05);
        }
    }

    #[test]
    fn a_scan_flies_as_qgc_builds_it() {
        let s = scan(&settings()).unwrap();
        let items = s.items(false).unwrap();
        let commands: Vec<u16> = items.iter().map(|i| i.command).collect();
        let layer = [16, 206, 16, 16, 16, 16, 206];
        let mut expected = vec![16, 196];
        expected.extend(layer);
        expected.extend(layer);
        expected.extend([197, 16]);
        assert_eq!(commands, expected);
        assert_eq!(
            items.len(),
            4 + 2 * (4 + 3),
            "QGC's lastSequenceNumber count"
        );
        let alts: Vec<f64> = items
            .iter()
            .filter(|i| i.command == 16)
            .map(|i| i.params[6])
            .collect();
        assert_eq!(
            alts,
            [
                25.0, 7.5, 7.5, 7.5, 7.5, 7.5, 12.5, 12.5, 12.5, 12.5, 12.5, 25.0
            ]
        );
        assert_eq!(items[1].params, [0.0, 0.0, 0.0, 0.0, -15.0, 0.0, 90.0]);
        assert_eq!(
            items[3].params[..3],
            [8.0, 0.0, 1.0],
            "triggering from the first corner"
        );
        assert_eq!(items[8].params, [0.0; 7], "and off after the layer");
        assert!(items.iter().all(|i| i.frame == 3 || i.frame == 2));
        // Each orbit starts and ends at the entry corner, under the entrance.
        let entry = (items[0].params[4], items[0].params[5]);
        for k in [2, 7, 9, 14, 17] {
            assert_eq!((items[k].params[4], items[k].params[5]), entry, "item {k}");
        }
    }

    #[test]
    fn from_the_top_the_layers_go_down() {
        let mut v = settings();
        v["StartFromTop"] = json!(true);
        let items = scan(&v).unwrap().items(false).unwrap();
        assert_eq!((items[2].params[6], items[9].params[6]), (12.5, 7.5));
    }

    #[test]
    fn for_ardupilot_the_camera_points_at_the_structures_middle() {
        let items = scan(&settings()).unwrap().items(true).unwrap();
        assert_eq!(items[1].command, cmd::DO_SET_ROI_LOCATION);
        assert_eq!(items[1].frame, 3);
        let middle = LatLon::new(items[1].params[4], items[1].params[5]);
        let centre = CORNER.destination(0.0, 15.0).destination(90.0, 15.0);
        assert!(middle.distance_m(&centre) < 0.05);
        assert_eq!(items[1].params[6], 10.0, "half way up the scanned height");
        assert!(items.iter().all(|i| i.command != 196));
    }

    #[test]
    fn settings_qgc_would_not_show_are_refused_with_the_reason() {
        let with = |edit: &dyn Fn(&mut Value)| {
            let mut v = settings();
            edit(&mut v);
            scan(&v).unwrap_err().to_string()
        };
        assert!(with(&|v| v["version"] = json!(2)).contains("version 2"));
        assert!(with(&|v| v["Layers"] = json!(3)).contains("give 2 layers"));
        assert!(with(&|v| v["StructureHeight"] = json!(1000)).contains("more than 100"));
        assert!(with(&|v| v["CameraCalc"]["DistanceToSurface"] = json!(0)).contains("above 0"));
        assert!(
            with(&|v| v["CameraCalc"]["AdjustedFootprintFrontal"] = json!(0))
                .contains("AdjustedFootprintFrontal is 0")
        );
        assert!(
            with(&|v| {
                v.as_object_mut().unwrap().remove("EntranceAltitude");
            })
            .contains("EntranceAltitude is missing")
        );
        let mut backwards = square();
        backwards.reverse();
        let err = StructureScan::read(settings().as_object().unwrap(), backwards).unwrap_err();
        assert_eq!(err, StructureScanError::CounterClockwise);
        let two = StructureScan::read(settings().as_object().unwrap(), square()[..2].to_vec());
        assert_eq!(two.unwrap_err(), StructureScanError::TooFewVertices(2));
    }

    #[test]
    fn the_local_plane_round_trips() {
        let p = CORNER.destination(37.0, 180.0);
        let back = from_local(CORNER, to_local(CORNER, p));
        assert!(p.distance_m(&back) < 1e-6);
    }
}
