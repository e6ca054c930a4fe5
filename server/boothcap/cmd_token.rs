//! `boothcap token create|list|revoke`: named API tokens with roles, managed straight in the
//! data dir's SQLite file (like `boothcap export`; a running aggregator sees the change at once,
//! since it checks tokens in the database). The secret is printed once; only its hash is kept.

use std::path::PathBuf;

use anyhow::Context;
use boothcap_aggregator::access::{self, Role};
use boothcap_aggregator::storage::Storage;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub what: What,
}

#[derive(Debug, clap::Subcommand)]
pub enum What {
    /// Create a token and print its secret (shown only this once).
    Create {
        /// Folder of the aggregator's SQLite database.
        #[arg(long, env = "BOOTHCAP_DATA_DIR", default_value = "./boothcap-data")]
        data_dir: PathBuf,
        /// The token's name (shown in the audit log), e.g. cam1-host or cell-pc.
        name: String,
        /// viewer, operator, admin or node.
        #[arg(long)]
        role: String,
        /// Node tokens: the node names it may stream as, comma-separated.
        #[arg(long, value_delimiter = ',')]
        nodes: Vec<String>,
        /// Print one JSON object (with the secret) instead of text.
        #[arg(long)]
        json: bool,
    },
    /// List the tokens (never their secrets), revoked ones too.
    List {
        #[arg(long, env = "BOOTHCAP_DATA_DIR", default_value = "./boothcap-data")]
        data_dir: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Revoke a token: it stops working at once, and its dashboard logins end.
    Revoke {
        #[arg(long, env = "BOOTHCAP_DATA_DIR", default_value = "./boothcap-data")]
        data_dir: PathBuf,
        name: String,
    },
}

/// Opens the data dir's database; `create` allows a new one (tokens made before the aggregator's
/// first start), else a missing database is an error (a mistyped `--data-dir`).
async fn open(dir: &std::path::Path, create: bool) -> anyhow::Result<Storage> {
    if !create && !dir.join("boothcap.sqlite").is_file() {
        anyhow::bail!(
            "no boothcap.sqlite in {}: is --data-dir the aggregator's data dir?",
            dir.display()
        );
    }
    Storage::open(dir)
        .await
        .with_context(|| format!("opening the database in {}", dir.display()))
}

/// A time in ns since the epoch as RFC 3339 UTC.
pub fn rfc3339(t_ns: i64) -> String {
    boothcap_aggregator::storage::rfc3339(t_ns)
}

pub async fn run(args: Args) -> anyhow::Result<()> {
    match args.what {
        What::Create {
            data_dir,
            name,
            role,
            nodes,
            json,
        } => {
            let role = Role::parse(&role)?;
            let storage = open(&data_dir, true).await?;
            let created = access::create_token(&storage, &name, role, &nodes).await;
            storage.close().await;
            let (secret, row) = created?;
            if json {
                let mut value = serde_json::to_value(&row)?;
                if let Some(map) = value.as_object_mut() {
                    map.insert("secret".into(), secret.into());
                }
                println!("{value}");
            } else {
                eprintln!(
                    "created token {name:?} ({}); its secret, shown only now:",
                    row.role
                );
                println!("{secret}");
            }
        }
        What::List { data_dir, json } => {
            let storage = open(&data_dir, false).await?;
            let tokens = storage.tokens().await;
            storage.close().await;
            let tokens = tokens?;
            if json {
                println!("{}", serde_json::to_string(&tokens)?);
            } else {
                println!(
                    "{:<24} {:<9} {:<21} {:<21} nodes",
                    "name", "role", "created", "last used"
                );
                for t in tokens {
                    let state = match t.revoked_ns {
                        Some(ns) => format!(" (revoked {})", rfc3339(ns)),
                        None => String::new(),
                    };
                    println!(
                        "{:<24} {:<9} {:<21} {:<21} {}{state}",
                        t.name,
                        t.role,
                        rfc3339(t.created_ns),
                        t.last_used_ns
                            .map(rfc3339)
                            .unwrap_or_else(|| "never".into()),
                        t.nodes.unwrap_or_default().join(",")
                    );
                }
            }
        }
        What::Revoke { data_dir, name } => {
            let storage = open(&data_dir, false).await?;
            let revoked = access::revoke_token(&storage, &name).await;
            storage.close().await;
            revoked?;
            eprintln!("revoked token {name:?}");
        }
    }
    Ok(())
}
