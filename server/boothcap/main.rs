//! The `boothcap` command: parses the CLI (every flag also from the environment), sets up
//! logging and the shutdown signal, and hands over to the library of each subcommand.

mod cmd_aggregator;
mod cmd_audit;
mod cmd_bench;
mod cmd_bench_tsdf;
mod cmd_compare;
mod cmd_demo;
mod cmd_eval;
mod cmd_export;
mod cmd_gcode;
mod cmd_loadtest;
mod cmd_node;
mod cmd_register;
mod cmd_robot_check;
mod cmd_scan;
mod cmd_token;
mod cmd_track;
mod config_file;
mod progress;
mod shutdown;

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};

/// jemalloc returns freed memory to the system (dirty pages decay in 10 s), so a long-running
/// aggregator's resident memory follows what it holds, not its peaks.
#[cfg(not(target_env = "msvc"))]
#[global_allocator]
static ALLOCATOR: tikv_jemallocator::Jemalloc = tikv_jemallocator::Jemalloc;

/// Open motion capture from cheap RGB-D cameras, for teaching paint robots by demonstration.
#[derive(Debug, Parser)]
#[command(name = "boothcap", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

// Parsed once per run, so the size of the largest variant does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Subcommand)]
enum Command {
    /// Run the aggregator and a simulated booth with camera nodes in one process.
    Demo(cmd_demo::Args),
    /// Run the aggregator: ingest, fusion, sessions, REST, dashboard.
    Aggregator(cmd_aggregator::Args),
    /// Run a capture node that streams one camera's markers to an aggregator.
    Node(cmd_node::Args),
    /// Run a simulated scenario through tracking and fusion and compare with ground truth.
    Eval(cmd_eval::Args),
    /// Export a recorded session (csv, json, kinectlog, trc, tum, rapid, ply, pcd) from the data dir.
    Export(cmd_export::Args),
    /// Check a recorded session against a robot: reach, joint limits, configurations, joint speeds.
    RobotCheck(cmd_robot_check::Args),
    /// Compare two trajectories (TUM, CSV, kinectlog, TRC): association, alignment, errors.
    Compare(cmd_compare::Args),
    /// Register one point cloud onto another by ICP (PCD or PLY): the 4×4 transform, RMSE, fitness.
    Register(cmd_register::Args),
    /// Scan a part into a mesh (STL, PLY, OBJ) from one moving depth camera: TSDF fusion with
    /// frame-to-model ICP tracking.
    Scan(cmd_scan::Args),
    /// Slice a mesh (STL, PLY, OBJ) into G-code with PrusaSlicer and boothcap's default profile.
    Gcode(cmd_gcode::Args),
    /// Find markers in one colour (and depth) snapshot, for tuning marker specs.
    Track(cmd_track::Args),
    /// Benchmarks: the tracker's hot paths, storage ingest, session export.
    Bench(cmd_bench::Args),
    /// Named API tokens with roles: create (prints the secret once), list, revoke.
    Token(cmd_token::Args),
    /// The audit log (who changed what, when) as CSV or JSON.
    Audit(cmd_audit::Args),
    /// Load an aggregator with simulated nodes during a recording; report loss and latency
    /// (built with the `loadtest` feature).
    Loadtest(cmd_loadtest::Args),
}

fn main() -> std::process::ExitCode {
    let argv: Vec<std::ffi::OsString> = std::env::args_os().collect();
    let command = match config_file::apply(Cli::command(), &argv) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return std::process::ExitCode::from(2);
        }
    };
    let cli = match Cli::from_arg_matches(&command.get_matches_from(argv)) {
        Ok(cli) => cli,
        Err(e) => e.exit(),
    };
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("BOOTHCAP_LOG").unwrap_or_else(|_| {
                tracing_subscriber::EnvFilter::new("info,sqlx=warn,tower_http=warn")
            }),
        )
        .with_writer(std::io::stderr)
        // Colour codes only for a person at a terminal, not in a log file or journald.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("error: cannot start the async runtime: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    let result = runtime.block_on(async move {
        match cli.command {
            Command::Demo(args) => cmd_demo::run(args).await,
            Command::Aggregator(args) => cmd_aggregator::run(args).await,
            Command::Node(args) => cmd_node::run(args).await,
            Command::Eval(args) => cmd_eval::run(args),
            Command::Export(args) => cmd_export::run(args).await,
            Command::RobotCheck(args) => cmd_robot_check::run(args).await,
            Command::Compare(args) => cmd_compare::run(args).await,
            Command::Register(args) => cmd_register::run(args),
            Command::Track(args) => cmd_track::run(args).await,
            Command::Scan(args) => cmd_scan::run(args),
            Command::Gcode(args) => cmd_gcode::run(args),
            Command::Bench(args) => cmd_bench::run(args).await,
            Command::Loadtest(args) => cmd_loadtest::run(args).await,
            Command::Token(args) => cmd_token::run(args).await,
            Command::Audit(args) => cmd_audit::run(args).await,
        }
    });
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
