//! Robot cells for boothcap: robot models from URDF, forward and inverse kinematics with the
//! arm configuration of each solution, and the check of a demonstrated path against a robot
//! (reach, joint limits, one configuration per stroke, wrist, elbow and shoulder singularities,
//! joint speeds and accelerations). Pure: no IO, no async, no clocks.

pub mod catalog;
pub mod check;
pub mod config;
pub mod ik;
pub mod model;

pub use catalog::Catalog;
pub use check::{
    Cell, CheckOptions, CheckReport, Stroke, TimedPose, Verdict, add_links, check_path,
};
pub use config::{ArmConfig, Branch, Margins};
pub use ik::Solver;
pub use model::{DOF, Joints, RobotModel};

/// What can go wrong with models and checks.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    #[error("robot model {0}")]
    Model(String),
    #[error("unknown robot {name:?}; known robots: {known}")]
    UnknownRobot { name: String, known: String },
    #[error("{0}")]
    BadInput(String),
}
