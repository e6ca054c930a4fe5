//! Pure geometry for boothcap: frames, rigid transforms, filters, path processing, path
//! comparison and spray-trigger events.
//!
//! Nothing here knows of networks, databases or async (ARCHITECTURE.md invariants).

pub mod aim;
pub mod camera_correction;
pub mod clock;
pub mod compare;
pub mod frame_clock;
pub mod fusion;
pub mod icp;
pub mod imm;
pub mod kalman;
pub mod kdtree;
pub mod lens_correction;
pub mod math;
pub mod path;
pub mod plane;
pub mod ransac;
pub mod rigid;
pub mod rigid_body;
pub mod smoother;
pub mod trigger;
pub mod wand;
