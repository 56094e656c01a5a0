//! Errors of the planner library.

/// Why a plan failed or the planner could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// The robot model, its joints or links do not fit the configuration.
    #[error("planner setup: {0}")]
    Setup(String),
    /// A robot model query failed.
    #[error("robot model: {0}")]
    Robot(String),
    /// The request itself is malformed.
    #[error("invalid request: {0}")]
    InvalidRequest(String),
    /// The start configuration is not valid.
    #[error("start configuration invalid: {0}")]
    StartInvalid(String),
    /// The goal configuration is not valid.
    #[error("goal configuration invalid: {0}")]
    GoalInvalid(String),
    /// No IK solution (or none free of collisions) for a pose.
    #[error("no valid IK solution for the {what} pose: {detail}")]
    NoIk {
        /// Which pose (goal, pre-grasp, ...).
        what: String,
        /// Why.
        detail: String,
    },
    /// RRT-Connect found no path within its budget.
    #[error("no path found after {samples} samples in {elapsed_ms:.1} ms")]
    NoPath {
        /// Samples drawn.
        samples: usize,
        /// Time spent, ms.
        elapsed_ms: f64,
    },
    /// A straight-line Cartesian segment could not be followed.
    #[error("Cartesian {segment} segment failed at {fraction:.2} of its length: {reason}")]
    Cartesian {
        /// Which segment (approach, lift, retreat).
        segment: String,
        /// How far it got, 0..1.
        fraction: f64,
        /// Why.
        reason: String,
    },
    /// The time parameterisation failed (or would exceed the message capacity).
    #[error("time parameterisation: {0}")]
    Timing(String),
}
