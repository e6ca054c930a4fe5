//! The marker colours every node tracks (`GET /api/markers` and `PUT /api/markers`, routed in
//! `crate::http::markers`). A list put is checked, kept in `DATA_DIR/markers.json`, and pushed to every node as a
//! `Control::Config` (by ingest: to connected nodes at once, to later ones when they connect).

use std::path::{Path, PathBuf};

use boothcap_protocol::{NodeConfig, check_name};
use boothcap_vision::MarkerSpec;
use serde::Serialize;
use serde_json::Value;
use tokio::sync::watch;

use crate::AppState;

/// Why a marker list was not taken; `crate::error` maps each to its status.
#[derive(Debug, thiserror::Error)]
pub enum MarkerError {
    /// The list does not check; the text names the field (400).
    #[error("{0}")]
    Invalid(String),
    /// The list could not be kept in the data dir (500).
    #[error("storing the marker list: {0}")]
    Save(String),
}

/// Most markers in one list (the hello's limit too).
pub const MAX_MARKERS: usize = 64;
/// Largest ball radius accepted, metres.
pub const MAX_RADIUS_M: f64 = 0.5;
const FILE: &str = "markers.json";

/// The configured marker list (None until one is put), shared with every ingest connection.
#[derive(Debug)]
pub struct MarkerConfig {
    configured: watch::Sender<Option<Vec<MarkerSpec>>>,
    path: PathBuf,
}

impl MarkerConfig {
    /// Loads `DATA_DIR/markers.json` when there is one; a file that does not check is logged
    /// and ignored (the nodes keep their own markers), so a bad file never stops the aggregator.
    pub fn load(data_dir: &Path) -> Self {
        let path = data_dir.join(FILE);
        let configured = match std::fs::read_to_string(&path) {
            Ok(text) => match serde_json::from_str::<Value>(&text)
                .map_err(|e| e.to_string())
                .and_then(|v| parse_specs(&v).map_err(|e| e.to_string()))
            {
                Ok(specs) => Some(specs),
                Err(e) => {
                    tracing::error!("{}: {e}; ignoring it", path.display());
                    None
                }
            },
            Err(_) => None,
        };
        Self {
            configured: watch::channel(configured).0,
            path,
        }
    }

    /// The configured list, if any.
    pub fn get(&self) -> Option<Vec<MarkerSpec>> {
        self.configured.borrow().clone()
    }

    /// Follows the configured list (ingest pushes each change to its node).
    pub fn subscribe(&self) -> watch::Receiver<Option<Vec<MarkerSpec>>> {
        self.configured.subscribe()
    }

    /// Keeps `specs` in the data dir and pushes them to every node.
    pub async fn set(&self, specs: Vec<MarkerSpec>) -> Result<(), MarkerError> {
        let text = serde_json::to_string_pretty(&specs).map_err(internal)?;
        let tmp = self.path.with_extension("json.tmp");
        tokio::fs::write(&tmp, text).await.map_err(internal)?;
        tokio::fs::rename(&tmp, &self.path)
            .await
            .map_err(internal)?;
        self.configured.send_replace(Some(specs));
        Ok(())
    }
}

fn internal(e: impl std::fmt::Display) -> MarkerError {
    MarkerError::Save(e.to_string())
}

/// The configuration to push to a node whose last report was `reported`, or None when it
/// already tracks `specs` (so a node's echo of a pushed config ends the exchange).
pub fn push_for(specs: &[MarkerSpec], reported: Option<&NodeConfig>) -> Option<NodeConfig> {
    let mut config = reported.cloned().unwrap_or_default();
    if reported.is_some_and(|r| same_specs(&r.markers, specs)) {
        return None;
    }
    config.markers = specs.iter().map(ToString::to_string).collect();
    Some(config)
}

fn same_specs(texts: &[String], specs: &[MarkerSpec]) -> bool {
    texts.len() == specs.len()
        && texts
            .iter()
            .zip(specs)
            .all(|(t, s)| t.parse::<MarkerSpec>().is_ok_and(|p| p == *s))
}

/// One node's markers as it last reported them.
#[derive(Debug, Serialize)]
pub struct NodeMarkers {
    pub name: String,
    pub connected: bool,
    /// What the node tracks (its config echo), or null before it has said.
    pub markers: Option<Vec<MarkerSpec>>,
    /// Whether that is the configured list.
    pub applied: bool,
}

/// Answer of `GET /api/markers` and `PUT /api/markers`.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct MarkersView {
    /// The configured list, or (before one is put) the markers the nodes report: each
    /// `{"name", "hue": [lo, hi], "sat": [lo, hi], "val": [lo, hi], "radius_m"}`.
    #[schema(value_type = Vec<Object>)]
    pub markers: Vec<MarkerSpec>,
    /// Whether `markers` was put through this API (and is pushed to the nodes).
    pub configured: bool,
    /// What each node tracks.
    #[schema(value_type = Vec<Object>)]
    pub nodes: Vec<NodeMarkers>,
}

/// The configured list and what each node tracks.
pub fn view(state: &AppState) -> MarkersView {
    let configured = state.markers.get();
    let nodes: Vec<NodeMarkers> = state
        .registry
        .configs()
        .into_iter()
        .map(|(name, connected, config)| {
            let markers = config.map(|c| {
                c.markers
                    .iter()
                    .filter_map(|t| t.parse::<MarkerSpec>().ok())
                    .collect::<Vec<_>>()
            });
            let applied = match (&configured, &markers) {
                (Some(want), Some(have)) => want == have,
                _ => false,
            };
            NodeMarkers {
                name,
                connected,
                markers,
                applied,
            }
        })
        .collect();
    let markers = match &configured {
        Some(specs) => specs.clone(),
        None => {
            // Before a list is put: every marker some node tracks, the first report of a name.
            let mut out: Vec<MarkerSpec> = Vec::new();
            for spec in nodes.iter().filter_map(|n| n.markers.as_ref()).flatten() {
                if !out.iter().any(|s| s.name == spec.name) {
                    out.push(spec.clone());
                }
            }
            out
        }
    };
    MarkersView {
        markers,
        configured: configured.is_some(),
        nodes,
    }
}

/// Checks and sets the marker list: kept in the data dir and pushed to every node.
pub async fn put(state: &AppState, body: &Value) -> Result<MarkersView, MarkerError> {
    let specs = parse_specs(body)?;
    state.markers.set(specs.clone()).await?;
    tracing::info!(
        "marker list set: {}",
        specs
            .iter()
            .map(ToString::to_string)
            .collect::<Vec<_>>()
            .join("; ")
    );
    Ok(view(state))
}

/// Checks a marker list, with an error naming the field (`markers[1].sat`).
pub fn parse_specs(body: &Value) -> Result<Vec<MarkerSpec>, MarkerError> {
    let list = match body {
        Value::Array(list) => list,
        Value::Object(map) => match map.get("markers") {
            Some(Value::Array(list)) if map.len() == 1 => list,
            Some(Value::Array(_)) => {
                let extra = map.keys().find(|k| *k != "markers").cloned();
                return Err(MarkerError::Invalid(format!(
                    "unknown field `{}` (expected only `markers`)",
                    extra.unwrap_or_default()
                )));
            }
            _ => {
                return Err(MarkerError::Invalid(
                    "field `markers` must be a list of marker specs".to_owned(),
                ));
            }
        },
        _ => {
            return Err(MarkerError::Invalid(
                "body must be a list of marker specs or {\"markers\": [...]}".to_owned(),
            ));
        }
    };
    if list.is_empty() {
        return Err(MarkerError::Invalid(
            "field `markers` must hold at least one marker".to_owned(),
        ));
    }
    if list.len() > MAX_MARKERS {
        return Err(MarkerError::Invalid(format!(
            "field `markers` holds {} markers; at most {MAX_MARKERS}",
            list.len()
        )));
    }
    let mut specs: Vec<MarkerSpec> = Vec::with_capacity(list.len());
    for (i, item) in list.iter().enumerate() {
        let spec =
            parse_spec(item).map_err(|e| MarkerError::Invalid(format!("markers[{i}]{e}")))?;
        if specs.iter().any(|s| s.name == spec.name) {
            return Err(MarkerError::Invalid(format!(
                "markers[{i}].name: {:?} is given twice",
                spec.name
            )));
        }
        specs.push(spec);
    }
    Ok(specs)
}

/// One spec; the error starts with the field (`.hue: ...`).
fn parse_spec(item: &Value) -> Result<MarkerSpec, String> {
    let spec = match item {
        Value::String(text) => text.parse::<MarkerSpec>().map_err(|e| format!(": {e}"))?,
        Value::Object(map) => {
            if let Some(k) = map
                .keys()
                .find(|k| !["name", "hue", "sat", "val", "radius_m"].contains(&k.as_str()))
            {
                return Err(format!(
                    ".{k}: unknown field (expected name, hue, sat, val, radius_m)"
                ));
            }
            let name = match map.get("name") {
                Some(Value::String(s)) => s.trim().to_owned(),
                Some(_) => return Err(".name: must be a string".into()),
                None => return Err(".name: missing".into()),
            };
            let range = |field: &str, max: u64, wraps: bool| -> Result<(u8, u8), String> {
                let v = map.get(field).ok_or(format!(".{field}: missing"))?;
                let pair = v
                    .as_array()
                    .filter(|a| a.len() == 2)
                    .ok_or(format!(".{field}: must be [lo, hi], got {v}"))?;
                let num = |x: &Value| {
                    x.as_u64()
                        .filter(|n| *n <= max)
                        .map(|n| n as u8)
                        .ok_or(format!(".{field}: {x} is not a whole number 0 to {max}"))
                };
                let (lo, hi) = (num(&pair[0])?, num(&pair[1])?);
                if lo > hi && !wraps {
                    return Err(format!(
                        ".{field}: range [{lo}, {hi}] is empty (only hue ranges may wrap)"
                    ));
                }
                Ok((lo, hi))
            };
            let radius_m = match map.get("radius_m") {
                None | Some(Value::Null) => MarkerSpec::DEFAULT_RADIUS_M,
                Some(v) => v
                    .as_f64()
                    .ok_or(format!(".radius_m: must be a number, got {v}"))?,
            };
            MarkerSpec {
                name,
                hue: range("hue", 179, true)?,
                sat: range("sat", 255, false)?,
                val: range("val", 255, false)?,
                radius_m,
            }
        }
        other => {
            return Err(format!(
                ": must be an object {{\"name\", \"hue\", \"sat\", \"val\", \"radius_m\"}} or a \
                 spec text, got {other}"
            ));
        }
    };
    check_name("marker name", &spec.name).map_err(|e| format!(".name: {e}"))?;
    if !(spec.radius_m.is_finite() && spec.radius_m > 0.0 && spec.radius_m <= MAX_RADIUS_M) {
        return Err(format!(
            ".radius_m: must be above 0 and at most {MAX_RADIUS_M} m, got {}",
            spec.radius_m
        ));
    }
    Ok(spec)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn check(body: Value, expected: Result<&str, &str>) {
        match (parse_specs(&body), expected) {
            (Ok(specs), Ok(want)) => {
                let got: Vec<String> = specs.iter().map(ToString::to_string).collect();
                assert_eq!(got.join(";"), want, "{body}");
            }
            (Err(e), Err(want)) => assert!(e.to_string().contains(want), "{body}: {e}"),
            (got, want) => panic!("{body}: got {got:?}, want {want:?}"),
        }
    }

    #[test]
    fn marker_lists_are_checked_field_by_field() {
        let blue = json!({"name": "blue", "hue": [100, 130], "sat": [100, 255], "val": [80, 255]});
        check(
            json!([blue]),
            Ok("name=blue,h=100..130,s=100..255,v=80..255,radius_m=0.02"),
        );
        check(
            json!({"markers": [{"name": "red", "hue": [170, 10], "sat": [0, 255], "val": [0, 255], "radius_m": 0.03}, "name=g,h=40..80,s=1..2,v=3..4"]}),
            Ok(
                "name=red,h=170..10,s=0..255,v=0..255,radius_m=0.03;name=g,h=40..80,s=1..2,v=3..4,radius_m=0.02",
            ),
        );
        check(json!([]), Err("at least one marker"));
        check(json!({"markers": [blue], "x": 1}), Err("unknown field `x`"));
        check(json!(3), Err("body must be a list"));
        check(
            json!([{"name": "b", "hue": [100, 180], "sat": [0, 1], "val": [0, 1]}]),
            Err("markers[0].hue: 180 is not a whole number 0 to 179"),
        );
        check(
            json!([{"name": "b", "hue": [1, 2], "sat": [9, 1], "val": [0, 1]}]),
            Err("markers[0].sat: range [9, 1] is empty"),
        );
        check(
            json!([{"name": "b", "hue": [1, 2], "sat": [0, 1]}]),
            Err("markers[0].val: missing"),
        );
        check(
            json!([blue, {"name": "b", "hue": [1, 2], "sat": [0, 1], "val": [0, 1], "radius_m": -1}]),
            Err("markers[1].radius_m: must be above 0"),
        );
        check(
            json!([blue, blue]),
            Err("markers[1].name: \"blue\" is given twice"),
        );
        check(
            json!([{"name": "", "hue": [1, 2], "sat": [0, 1], "val": [0, 1]}]),
            Err("markers[0].name"),
        );
        check(
            json!([{"name": "b", "hue": [1, 2], "sat": [0, 1], "val": [0, 1], "colour": 1}]),
            Err("markers[0].colour: unknown field"),
        );
        check(json!(["name=b,h=1..2"]), Err("markers[0]: "));
    }

    #[test]
    fn a_node_already_tracking_the_list_gets_no_push() {
        let specs: Vec<MarkerSpec> = vec!["name=b,h=1..2,s=3..4,v=5..6".parse().expect("spec")];
        let mut reported = NodeConfig {
            cloud_hz: 0.5,
            ..NodeConfig::default()
        };
        reported.markers = vec!["name=b,h=1..2,s=3..4,v=5..6,radius_m=0.02".into()];
        assert_eq!(push_for(&specs, Some(&reported)), None);
        reported.markers = vec!["name=b,h=1..2,s=3..4,v=5..7".into()];
        let push = push_for(&specs, Some(&reported)).expect("a push");
        assert_eq!(push.cloud_hz, 0.5, "the node's own rates are kept");
        assert_eq!(push.markers, ["name=b,h=1..2,s=3..4,v=5..6,radius_m=0.02"]);
        assert!(push_for(&specs, None).is_some());
    }
}
