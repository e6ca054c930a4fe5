//! `--config FILE` (or `BOOTHCAP_CONFIG`): settings from a TOML file, ranked between the
//! environment and the built-in defaults (flags > env > file > defaults).
//!
//! The file has one table per subcommand, keyed by the long flag names (`-` or `_` alike):
//!
//! ```toml
//! [aggregator]
//! listen = "0.0.0.0:8080"
//! data-dir = "/var/lib/boothcap"
//! retention-days = 90
//!
//! [node]
//! aggregator = "ws://10.0.0.5:8080"
//! name = "cam1"
//! marker = ["name=blue,h=100..130,s=100..255,v=80..255,radius_m=0.02"]
//! ```
//!
//! It works by making the file's values the defaults of the parsed subcommand's arguments, so
//! clap's own rules put flags and the environment above it. Only the running subcommand's table
//! is read, so one file can serve an aggregator and its nodes; an unknown table or key is an
//! error that names it.

use std::ffi::OsString;
use std::path::PathBuf;

/// Subcommands that take `--config`.
const WITH_CONFIG: &[&str] = &["aggregator", "node", "demo"];

/// The config file named on the command line (`--config FILE`, `--config=FILE`) or in
/// `BOOTHCAP_CONFIG`, for the subcommand `argv` runs.
fn config_path(argv: &[OsString]) -> Option<(String, PathBuf)> {
    let args: Vec<String> = argv
        .iter()
        .skip(1)
        .map(|a| a.to_string_lossy().into_owned())
        .collect();
    let sub = args.iter().find(|a| !a.starts_with('-'))?.clone();
    if !WITH_CONFIG.contains(&sub.as_str()) {
        return None;
    }
    let mut path = None;
    for (i, a) in args.iter().enumerate() {
        if a == "--" {
            break;
        }
        if let Some(v) = a.strip_prefix("--config=") {
            path = Some(PathBuf::from(v));
        } else if a == "--config" {
            path = args.get(i + 1).map(PathBuf::from);
        }
    }
    let path = path.or_else(|| std::env::var_os("BOOTHCAP_CONFIG").map(PathBuf::from))?;
    Some((sub, path))
}

/// The strings a TOML value stands for on the command line.
fn values(key: &str, v: &toml::Value) -> Result<Vec<String>, String> {
    match v {
        toml::Value::String(s) => Ok(vec![s.clone()]),
        toml::Value::Integer(i) => Ok(vec![i.to_string()]),
        toml::Value::Float(f) => Ok(vec![f.to_string()]),
        toml::Value::Boolean(b) => Ok(vec![b.to_string()]),
        toml::Value::Array(items) => items
            .iter()
            .map(|item| match item {
                toml::Value::Array(_) | toml::Value::Table(_) => {
                    Err(format!("{key}: a list may hold only plain values"))
                }
                other => values(key, other).map(|mut v| v.remove(0)),
            })
            .collect(),
        toml::Value::Datetime(d) => Ok(vec![d.to_string()]),
        toml::Value::Table(_) => Err(format!("{key}: expected a value, found a table")),
    }
}

/// Applies the config file (if one is named) to `command` as argument defaults.
pub fn apply(command: clap::Command, argv: &[OsString]) -> Result<clap::Command, String> {
    let Some((sub, path)) = config_path(argv) else {
        return Ok(command);
    };
    let at = |why: String| format!("config file {}: {why}", path.display());
    let text = std::fs::read_to_string(&path).map_err(|e| at(e.to_string()))?;
    let table: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| at(e.to_string()))?;
    for (name, value) in &table {
        if !WITH_CONFIG.contains(&name.as_str()) {
            return Err(at(format!(
                "unknown table [{name}]: settings go under [aggregator], [node] or [demo]"
            )));
        }
        if !value.is_table() {
            return Err(at(format!("{name} must be a table ([{name}])")));
        }
    }
    let Some(toml::Value::Table(settings)) = table.get(&sub) else {
        return Ok(command);
    };
    let Some(subcommand) = command.find_subcommand(&sub).cloned() else {
        return Ok(command);
    };
    let mut defaults: Vec<(String, Vec<String>)> = Vec::new();
    for (key, value) in settings {
        let long = key.replace('_', "-");
        let Some(arg) = subcommand.get_arguments().find(|a| {
            a.get_long() == Some(long.as_str())
                || a.get_all_aliases()
                    .is_some_and(|al| al.contains(&long.as_str()))
        }) else {
            let known: Vec<String> = subcommand
                .get_arguments()
                .filter_map(|a| a.get_long())
                .filter(|l| !matches!(*l, "config" | "help"))
                .map(str::to_owned)
                .collect();
            return Err(at(format!(
                "[{sub}] has no setting {key:?}; known: {}",
                known.join(", ")
            )));
        };
        if long == "config" {
            return Err(at("a config file cannot name another config file".into()));
        }
        defaults.push((
            arg.get_id().to_string(),
            values(key, value).map_err(|e| at(format!("[{sub}] {e}")))?,
        ));
    }
    Ok(command.mut_subcommand(&sub, move |mut sc| {
        for (id, vals) in defaults {
            // clap keeps defaults as `&'static str`; a handful of strings once per process.
            let vals: Vec<&'static str> = vals
                .into_iter()
                .map(|v| &*Box::leak(v.into_boxed_str()))
                .collect();
            sc = sc.mut_arg(id, |a| a.default_values(vals));
        }
        sc
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn argv(a: &[&str]) -> Vec<OsString> {
        a.iter().map(OsString::from).collect()
    }

    #[test]
    fn finds_the_file_and_the_subcommand() {
        let check = |a: &[&str], expected: Option<(&str, &str)>| {
            let got = config_path(&argv(a));
            let got = got
                .as_ref()
                .map(|(s, p)| (s.as_str(), p.to_str().unwrap_or("")));
            assert_eq!(got, expected, "{a:?}");
        };
        check(
            &["boothcap", "aggregator", "--config", "a.toml"],
            Some(("aggregator", "a.toml")),
        );
        check(
            &["boothcap", "node", "--config=n.toml", "--name", "x"],
            Some(("node", "n.toml")),
        );
        check(&["boothcap", "eval", "--config", "a.toml"], None);
    }
}
