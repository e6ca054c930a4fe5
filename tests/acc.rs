//! Issue 14's bars, asserted on shortened runs of the built-in scenarios with every realism
//! factor on (three cameras): the wand's temporal calibration and the simulated clock sync
//! against the simulator's truth, and the fused accuracy in the robot frame. The thresholds are
//! the issue's, not looser ones; the full runs and their figures are in the README.

use boothcap_eval::{EvalOptions, EvalReport, builtin, evaluate};

fn run(name: &str, seconds: f64, keep: impl Fn(usize) -> bool) -> EvalReport {
    let mut phases = builtin(name, 3).expect("builtin");
    let mut kept: Vec<_> = phases
        .drain(..)
        .enumerate()
        .filter(|(i, _)| keep(*i))
        .map(|(_, p)| p)
        .collect();
    for p in &mut kept {
        p.duration_ns = (seconds * 1e9) as i64;
    }
    let report = evaluate(name, &kept, &EvalOptions::default(), |_, _| {}).expect("evaluates");
    println!(
        "{name}: {}",
        serde_json::to_string(&report.timing).expect("json")
    );
    println!(
        "{name}: rmse {:.2} mm, by speed {:?}, calibration {:?}",
        report.rmse_m * 1e3,
        report.by_speed,
        report
            .calibration
            .as_ref()
            .map(|c| (c.rotation_error_deg, c.work_volume_error_m))
    );
    report
}

/// Every realism factor that is on by default (all but `colour_depth_offset`, which the
/// pipeline does not correct yet) was on in the run.
fn every_default_factor_on(r: &EvalReport) {
    for (name, on) in boothcap_sim::Realism::default().factors() {
        assert_eq!(r.realism.get(name), Some(&on), "{name}: {:?}", r.realism);
    }
}

#[test]
fn dynamic_meets_the_timing_and_accuracy_bars_with_realism_on() {
    // The slowest and the fastest speed (phases 0 and 3), 6 s each.
    let r = run("dynamic", 6.0, |i| i == 0 || i == 3);
    every_default_factor_on(&r);
    assert!(
        r.timing.latency_error_ms <= 2.0,
        "latency error {} ms",
        r.timing.latency_error_ms
    );
    assert!(
        r.timing.clock_offset_error_ms <= 1.0,
        "clock offset error {} ms",
        r.timing.clock_offset_error_ms
    );
    let c = r.calibration.as_ref().expect("calibrated");
    assert!(c.rotation_error_deg <= 0.1, "{c:?}");
    assert!(c.work_volume_error_m <= 0.002, "{c:?}");
    // The cameras' depth scale errors, estimated by the wand solve, within 0.1 %.
    assert!(c.depth_scale_error_pct <= 0.1, "{c:?}");
    for row in &r.by_speed {
        let bar_m = if row.speed_mps >= 1.0 { 0.005 } else { 0.002 };
        assert!(row.rmse_m <= bar_m, "{row:?} (bar {bar_m} m)");
    }
}

#[test]
fn static_fused_sigma_at_1_5_m_is_within_0_7_mm_with_realism_on() {
    // The 1.5 m phase of `static`, 4 s (120 fused samples of a still ball).
    let phases = builtin("static", 3).expect("builtin");
    let at = phases
        .iter()
        .position(|p| p.distance_m.is_some_and(|d| (d - 1.5).abs() < 1e-9))
        .expect("static has a 1.5 m phase");
    let r = run("static", 4.0, |i| i == at);
    every_default_factor_on(&r);
    let row = r.by_distance.first().expect("one distance row");
    println!("static at 1.5 m: {row:?}");
    assert!(row.sigma_m <= 0.0007, "fused σ {row:?} (bar 0.7 mm)");
    assert!(r.tracked_fraction >= 0.9, "tracked {}", r.tracked_fraction);
}

#[test]
fn occlusion_is_tracked_through_the_painter_with_realism_on() {
    // 8 s of the painter walking between camera 0 and the ball.
    let r = run("occlusion", 8.0, |_| true);
    every_default_factor_on(&r);
    println!(
        "occlusion: tracked {:.4}, rmse {:.2} mm, per camera {:?}",
        r.tracked_fraction,
        r.rmse_m * 1e3,
        r.per_camera
    );
    assert!(r.tracked_fraction >= 0.99, "tracked {}", r.tracked_fraction);
    assert!(r.rmse_m <= 0.005, "RMSE {} m (bar 5 mm)", r.rmse_m);
    // The body does hide the ball from camera 0 (else this tests nothing).
    assert!(r.per_camera[0].tracked_fraction < 0.9, "{:?}", r.per_camera);
    assert_eq!(
        r.wrong_observations.misidentified, 0,
        "{:?}",
        r.wrong_observations
    );
}
