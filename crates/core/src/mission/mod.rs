//! Missions: the model, its JSON and QGroundControl forms, and validation.

pub mod model;
pub mod plan;

pub use model::*;
pub use plan::*;
