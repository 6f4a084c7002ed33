//! Path planning for the coordinated quadcopter swarm (thesis 2.3, 3.2.6, 3.3).
//!
//! - [`formation`]: formation reference by circle intersection (3.61)–(3.62), any N, per-pair
//!   distances, non-intersection fallback.
//! - [`avoidance`]: OCA and IVCA by temporary references (3.65)–(3.67), Fig. 3.12, latched priorities.
//! - [`ramp`]: reference ramp (3.68), any dimension.
//! - [`prediction`]: delay-compensated choice of a peer's shared prediction (3.2.6, 4.1.2).
//!
//! `no_std`, no heap, fixed-size nalgebra types, const generics for the agent count. No function
//! panics or returns NaN for finite or non-finite inputs: each returns a defined reference together
//! with a reason enum saying when it had to fall back. Parameters are plain serde structs whose
//! `Default` is the documented choice (the thesis gives none of them, SPEC item 7).
#![no_std]

pub mod avoidance;
pub mod formation;
pub mod prediction;
pub mod ramp;

pub use avoidance::{
    AgentState, AvoidanceMode, AvoidanceParams, AvoidanceReason, AvoidanceReference,
    AvoidanceState, Obstacle, ObstacleKind, Priority, Turn, ivca_priority, segment_blocked,
};
pub use formation::{
    CircleIntersection, DesiredDistances, DistanceError, FormationParams, FormationReason,
    FormationReference, Point, circle_intersection, formation_reference, formation_references,
    regular_polygon_positions,
};
pub use prediction::{
    HORIZON, PeerInfo, PredictionParams, PredictionShift, PredictionStatus, SelectedPrediction,
    XY_STATE, delay_steps, select_prediction,
};
pub use ramp::{RampOutput, RampParams, RampStatus, ramp, ramp_xy};
