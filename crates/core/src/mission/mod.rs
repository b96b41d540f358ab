//! Missions: the model, its JSON and QGroundControl forms, and validation.
//!
//! - [`model`]: the validated mission the executor flies.
//! - [`item`]: mission items kept as planned, and what the executor makes of each command.
//! - [`import`]: a mission file's format told by its content, and read.
//! - [`json`]: the project's own versioned mission file.
//! - [`landing`]: a plane's approach leg, sized from its parameters.
//! - [`qgc`]: QGroundControl `.plan` import and export.
//! - [`validate`](mod@validate): the semantic checks every mission passes,
//!   wherever it came from.
//! - [`error`]: every problem found, each with its JSON path.
//! - [`plan`]: the item list uploaded to the autopilot.
//! - [`route`]: the route planned items fly, for the fence checks.
//! - [`structure`]: QGC's structure scan, built into items as QGC builds them.
//! - [`wpl`]: Mission Planner's `.waypoints` files.

pub mod build;
pub mod error;
pub mod import;
pub mod item;
pub mod json;
pub mod landing;
pub mod model;
pub mod plan;
pub mod qgc;
pub mod route;
pub mod structure;
pub mod validate;
pub mod wpl;

pub use error::{Bounds, MissionError, MissionErrorKind, MissionErrors, PlanImportError};
pub use import::{MissionFormat, detect_format, import_mission};
pub use json::{parse_json, to_json};
pub use model::*;
pub use plan::*;
pub use qgc::{export_plan, import_plan};
pub use validate::{MissionLimits, Terrain, validate};
pub use wpl::import_waypoints;
