//! `boothcap eval`: a simulated scenario through the real pipeline, compared with ground truth.

use anyhow::Context;

use crate::progress::Progress;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Built-in scenario: static, dynamic, occlusion, booth or wand (calibrated by its own
    /// frames).
    #[arg(long, env = "BOOTHCAP_SCENARIO", default_value = "booth")]
    pub scenario: String,
    /// A TOML scenario file instead of a built-in (see scenarios/*.toml); its own cameras.
    #[arg(long, env = "BOOTHCAP_SCENARIO_FILE", conflicts_with_all = ["scenario", "cameras"])]
    pub scenario_file: Option<std::path::PathBuf>,
    /// Write PNG figures here: σ against distance (static), error against speed (dynamic).
    #[arg(long, env = "BOOTHCAP_PLOTS")]
    pub plots: Option<std::path::PathBuf>,
    /// Cameras of the built-in scenario.
    #[arg(long, env = "BOOTHCAP_CAMERAS", default_value_t = 3)]
    pub cameras: usize,
    /// Camera model: vga (registered 640×480), kinect2-registered (512×424, colour registered)
    /// or kinect2 (1920×1080 colour and 512×424 depth as separate cameras); default each
    /// scenario's own.
    #[arg(long, env = "BOOTHCAP_CAMERA_MODEL")]
    pub camera_model: Option<boothcap_sim::CameraModel>,
    /// Simulated seconds per phase, instead of the scenario's own duration (quick looks).
    #[arg(long, env = "BOOTHCAP_SECONDS")]
    pub seconds: Option<f64>,
    /// Skip the wand phase: fuse with the simulator's true camera poses. By default every set
    /// of cameras starts unknown and is calibrated by a wand phase first.
    #[arg(long, env = "BOOTHCAP_TRUE_POSES")]
    pub true_poses: bool,
    /// Motion-model acceleration density of the offline smoother, m²/s³ (tuning).
    #[arg(long, env = "BOOTHCAP_ACCEL_PSD")]
    pub accel_psd: Option<f64>,
    /// Turn every realism factor off (the ideal simulator; see `realism` in the JSON).
    #[arg(long, env = "BOOTHCAP_IDEAL")]
    pub ideal: bool,
    /// Turn one realism factor off (repeatable): latency, usb_jitter, clock_offset,
    /// clock_drift, network, intrinsics, distortion, depth_bias, motion_blur, specular,
    /// colour_noise, rolling_shutter.
    #[arg(long, value_name = "FACTOR")]
    pub realism_off: Vec<String>,
    /// Turn one realism factor on (repeatable): one that is off by default
    /// (colour_depth_offset), or one `--ideal` turned off.
    #[arg(long, value_name = "FACTOR")]
    pub realism_on: Vec<String>,
    /// Do not apply the estimated latencies to the observations (ablation: "latency
    /// unestimated").
    #[arg(long)]
    pub no_latency: bool,
    /// Do not estimate the cameras' focal scale, principal point and depth scale and offset in
    /// the wand solve (ablation: "optics unestimated").
    #[arg(long)]
    pub no_lens: bool,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        (1..=16).contains(&args.cameras),
        "--cameras must be 1 to 16, got {}",
        args.cameras
    );
    let mut options = boothcap_eval::EvalOptions::default();
    if let Some(q) = args.accel_psd {
        anyhow::ensure!(
            q.is_finite() && q > 0.0,
            "--accel-psd must be positive, got {q}"
        );
        options.fusion.accel_psd = q;
    }
    options.true_poses = args.true_poses;
    let (name, mut phases) = match &args.scenario_file {
        Some(path) => boothcap_eval::from_file(path)?,
        None => (
            args.scenario.clone(),
            boothcap_eval::builtin(&args.scenario, args.cameras)?,
        ),
    };
    if args.ideal || !args.realism_off.is_empty() || !args.realism_on.is_empty() {
        let mut realism = if args.ideal {
            boothcap_sim::Realism::ideal()
        } else {
            boothcap_sim::Realism::default()
        };
        for f in &args.realism_off {
            anyhow::ensure!(
                realism.set(f, false),
                "--realism-off {f:?}: the factors are {}",
                boothcap_sim::realism::FACTORS.join(", ")
            );
        }
        for f in &args.realism_on {
            anyhow::ensure!(
                realism.set(f, true),
                "--realism-on {f:?}: the factors are {}",
                boothcap_sim::realism::FACTORS.join(", ")
            );
        }
        boothcap_eval::with_realism(&mut phases, &realism);
    }
    options.apply_latency = !args.no_latency;
    options.estimate_lens = !args.no_lens;
    if let Some(model) = args.camera_model {
        boothcap_eval::with_camera_model(&mut phases, model);
    }
    if let Some(seconds) = args.seconds {
        anyhow::ensure!(
            seconds.is_finite() && seconds > 0.0 && seconds <= 3600.0,
            "--seconds must be in (0, 3600], got {seconds}"
        );
        for p in &mut phases {
            p.duration_ns = (seconds * 1e9) as i64;
        }
    }
    let mut progress = Progress::new(format!("eval {name}: phase"), phases.len(), args.json);
    let report = boothcap_eval::evaluate(&name, &phases, &options, |done, _| {
        progress.update(done, "");
    })?;
    progress.finish();
    if let Some(dir) = &args.plots {
        for path in boothcap_eval::write_plots(&report, dir)? {
            eprintln!("wrote {}", path.display());
        }
    }
    if args.json {
        let v = serde_json::to_value(&report).context("serialising the report")?;
        println!("{v}");
        return Ok(());
    }
    if let Some(summary) = &report.calibration {
        let c = &summary.worst;
        println!(
            "wand calibration ({} run{}), worst: {:.4}°, {:.2} mm (camera centre), {:.2} mm \
             (work volume); the worst run, against {} ({} steps, {} iterations):",
            summary.calibrations,
            if summary.calibrations == 1 { "" } else { "s" },
            summary.rotation_error_deg,
            summary.translation_error_m * 1e3,
            summary.work_volume_error_m * 1e3,
            c.reference,
            c.steps,
            c.iterations,
        );
        for cam in &c.cameras {
            println!(
                "  camera {}: {:.4}°, {:.2} mm, residual {:.2} mm, {} observations, {} outliers, \
                 coverage {:.2}",
                cam.name,
                cam.rotation_error_deg,
                cam.translation_error_m * 1e3,
                cam.rms_residual_m * 1e3,
                cam.observations,
                cam.outliers,
                cam.coverage
            );
        }
    }
    println!(
        "scenario {}: {} frames, tracked {:.1} %",
        report.scenario,
        report.frames,
        report.tracked_fraction * 100.0
    );
    println!(
        "fused error: rmse {:.2} mm, p95 {:.2} mm, max {:.2} mm; latency p50 {:.1} ms, p99 {:.1} ms",
        report.rmse_m * 1e3,
        report.p95_m * 1e3,
        report.max_m * 1e3,
        report.latency_ms.p50,
        report.latency_ms.p99
    );
    println!(
        "timing: worst latency error {:.2} ms, worst clock-offset error {:.2} ms",
        report.timing.latency_error_ms, report.timing.clock_offset_error_ms
    );
    for c in &report.timing.cameras {
        println!(
            "  camera {}: latency {:.2} ± {:.2} ms (simulated {:.2} ms)",
            c.name, c.latency_ms, c.latency_sigma_ms, c.true_latency_ms
        );
    }
    println!(
        "smoothed (stopped session): rmse {:.2} mm, p95 {:.2} mm, max {:.2} mm",
        report.smoothed.rmse_m * 1e3,
        report.smoothed.p95_m * 1e3,
        report.smoothed.max_m * 1e3
    );
    for r in &report.by_distance {
        println!(
            "  {:.1} m: sigma {:.2} mm, bias {:.2} mm, pixel sigma {:.2} mm",
            r.distance_m,
            r.sigma_m * 1e3,
            r.bias_m * 1e3,
            r.pixel_sigma_m * 1e3
        );
    }
    for r in &report.by_speed {
        println!(
            "  {:.2} m/s: rmse {:.2} mm, sigma {:.2} mm",
            r.speed_mps,
            r.rmse_m * 1e3,
            r.sigma_m * 1e3
        );
    }
    for c in &report.per_camera {
        println!(
            "  camera {}: tracked {:.1} %, rmse {:.2} mm",
            c.name,
            c.tracked_fraction * 100.0,
            c.rmse_m * 1e3
        );
    }
    Ok(())
}
