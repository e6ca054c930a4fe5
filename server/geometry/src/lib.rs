//! Pure geometry for boothcap: frames, rigid transforms, filters, path processing and path
//! comparison.
//!
//! Nothing here knows of networks, databases or async (ARCHITECTURE.md invariants).

pub mod compare;
pub mod fusion;
pub mod icp;
pub mod kalman;
pub mod kdtree;
pub mod math;
pub mod path;
pub mod plane;
pub mod ransac;
pub mod rigid;
pub mod smoother;
pub mod wand;
