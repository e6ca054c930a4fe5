//! A session's statistics (`sessions.stats`): those of its main target, the one seen in the
//! most samples (the trigger marker only when there is no other), computed from its stored
//! samples by `boothcap_geometry::path::statistics`.

use boothcap_geometry::path::PathStats;

use crate::events::TRIGGER_MARKER;
use crate::storage::{SessionStats, TargetTrack};

/// The statistics of a session's samples (per target, in name order) over `duration_s`.
pub fn session_stats(targets: &[TargetTrack], duration_s: f64) -> SessionStats {
    let seen = |t: &TargetTrack| {
        (
            t.target != TRIGGER_MARKER,
            t.points.iter().filter(|p| !p.bridged).count(),
        )
    };
    // Most samples seen wins; on a tie the first name (they are in name order).
    let main = targets
        .iter()
        .enumerate()
        .max_by(|(i, a), (j, b)| seen(a).cmp(&seen(b)).then(j.cmp(i)))
        .map(|(_, t)| t);
    match main {
        None => SessionStats::default(),
        Some(t) => {
            let stats: PathStats =
                boothcap_geometry::path::statistics(&t.points, &t.speeds_mps, duration_s);
            SessionStats {
                target: Some(t.target.clone()),
                tracked_fraction: stats.tracked_fraction,
                path_length_m: stats.path_length_m,
                mean_speed_mps: stats.mean_speed_mps,
                max_speed_mps: stats.max_speed_mps,
            }
        }
    }
}
