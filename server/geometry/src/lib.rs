//! Pure geometry for boothcap: frames, rigid transforms, filters and path processing.
//!
//! Nothing here knows of networks, databases or async (ARCHITECTURE.md invariants).

pub mod fusion;
pub mod kalman;
pub mod math;
pub mod path;
