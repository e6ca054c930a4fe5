//! `boothcap audit`: the audit log (who did what, when, and how it ended) from the data dir's
//! SQLite file, as CSV (formula-safe cells) or JSON, newest first.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, bail};
use boothcap_aggregator::storage::{Storage, rfc3339};
use boothcap_formats::text::csv_cell;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Folder of the aggregator's SQLite database.
    #[arg(long, env = "BOOTHCAP_DATA_DIR", default_value = "./boothcap-data")]
    pub data_dir: PathBuf,
    /// csv or json.
    #[arg(long, default_value = "csv")]
    pub format: String,
    /// Most entries, newest first.
    #[arg(long, default_value_t = 100_000)]
    pub limit: i64,
    /// Output file; standard output when missing.
    #[arg(short, long)]
    pub output: Option<PathBuf>,
}

pub async fn run(args: Args) -> anyhow::Result<()> {
    if !["csv", "json"].contains(&args.format.as_str()) {
        bail!("--format {:?}: expected csv or json", args.format);
    }
    if args.limit < 1 {
        bail!("--limit {}: expected a positive number", args.limit);
    }
    if !args.data_dir.join("boothcap.sqlite").is_file() {
        bail!(
            "no boothcap.sqlite in {}: is --data-dir the aggregator's data dir?",
            args.data_dir.display()
        );
    }
    let storage = Storage::open(&args.data_dir)
        .await
        .with_context(|| format!("opening the database in {}", args.data_dir.display()))?;
    let rows = storage.audit_log(args.limit, None).await;
    storage.close().await;
    let rows = rows?;
    let mut out = Vec::new();
    if args.format == "json" {
        serde_json::to_writer(&mut out, &rows)?;
        out.push(b'\n');
    } else {
        writeln!(out, "id,time,actor,role,action,status,peer")?;
        for r in &rows {
            writeln!(
                out,
                "{},{},{},{},{},{},{}",
                r.id,
                rfc3339(r.t_ns),
                csv_cell(&r.actor),
                csv_cell(&r.role),
                csv_cell(&r.action),
                r.status,
                csv_cell(&r.peer)
            )?;
        }
    }
    match &args.output {
        Some(path) => {
            std::fs::write(path, &out).with_context(|| format!("writing {}", path.display()))?
        }
        None => std::io::stdout().write_all(&out)?,
    }
    Ok(())
}
