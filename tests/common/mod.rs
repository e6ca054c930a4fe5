//! Shared helpers of the end-to-end tests: a real aggregator on 127.0.0.1:0, simulated nodes,
//! and small HTTP helpers.
#![allow(dead_code)]

use std::net::SocketAddr;
use std::path::Path;
use std::time::Duration;

use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

pub struct Aggregator {
    pub addr: SocketAddr,
    pub shutdown: CancellationToken,
    pub task: JoinHandle<Result<(), boothcap_aggregator::AggregatorError>>,
}

impl Aggregator {
    pub async fn start(data_dir: &Path, token: Option<&str>) -> Self {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind");
        let addr = listener.local_addr().expect("addr");
        let mut config = boothcap_aggregator::Config::new(data_dir.to_path_buf());
        config.token = token.map(str::to_owned);
        let shutdown = CancellationToken::new();
        let task = tokio::spawn(boothcap_aggregator::run(config, listener, shutdown.clone()));
        let agg = Self {
            addr,
            shutdown,
            task,
        };
        agg.wait_healthy().await;
        agg
    }

    pub fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }

    pub fn ws(&self) -> String {
        format!("ws://{}", self.addr)
    }

    pub async fn wait_healthy(&self) {
        for _ in 0..200 {
            if let Ok(r) = reqwest::get(self.url("/healthz")).await {
                if r.status().is_success() {
                    return;
                }
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        panic!("aggregator never became healthy");
    }

    /// Graceful stop; returns within 5 s or panics.
    pub async fn stop(self) {
        self.shutdown.cancel();
        tokio::time::timeout(Duration::from_secs(5), self.task)
            .await
            .expect("aggregator stops within 5 s")
            .expect("task joins")
            .expect("aggregator ran cleanly");
    }
}

/// Starts a simulated node for camera `index` of a booth with `cameras` cameras.
pub fn start_node(
    name: &str,
    url: &str,
    index: usize,
    cameras: usize,
    stop: &CancellationToken,
) -> JoinHandle<Result<(), boothcap_node::NodeError>> {
    let mut options = boothcap_node::NodeOptions::new(name, url, &format!("sim:{index}"));
    options.sim_cameras = cameras;
    tokio::spawn(boothcap_node::run(options, stop.clone()))
}

pub async fn json(url: &str) -> serde_json::Value {
    reqwest::get(url)
        .await
        .expect("GET")
        .json()
        .await
        .expect("JSON body")
}

/// Polls `/api/nodes` until `n` nodes are connected with a clock offset, or panics after 20 s.
pub async fn wait_nodes(agg: &Aggregator, n: usize) -> serde_json::Value {
    for _ in 0..400 {
        let nodes = json(&agg.url("/api/nodes")).await;
        let ready = nodes
            .as_array()
            .expect("array")
            .iter()
            .filter(|n| {
                n["connected"] == true
                    && n["clock_offset_ms"].is_number()
                    && n["fps"].as_f64() > Some(10.0)
            })
            .count();
        if ready >= n {
            return nodes;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    panic!(
        "nodes never connected: {}",
        json(&agg.url("/api/nodes")).await
    );
}

/// Parsed `path.csv`: header and rows of cells.
pub fn parse_csv(text: &str) -> (Vec<String>, Vec<Vec<String>>) {
    let mut lines = text.lines();
    let header = lines
        .next()
        .expect("header")
        .split(',')
        .map(str::to_owned)
        .collect();
    let rows = lines
        .map(|l| l.split(',').map(str::to_owned).collect())
        .collect();
    (header, rows)
}

pub const PATH_HEADER: &str =
    "t_s,target,x_m,y_m,z_m,qw,qx,qy,qz,speed_mps,views,residual_m,predicted";
