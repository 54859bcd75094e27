//! Which runs are alive on this machine, so `tandem status`, `swap` and
//! `hmi` can find a run by id (or the only one running). Each launcher
//! writes `/tmp/tandem/runs/<run_id>.json` and a control socket beside it.

use crate::process::pid_alive;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    pub run_id: String,
    pub launcher_pid: i32,
    pub out_dir: PathBuf,
    pub scenario: String,
    pub rate_hz: f64,
    pub clock: String,
}

#[derive(Debug, thiserror::Error)]
pub enum RegistryError {
    #[error("no tandem run is alive on this machine (start one with `tandem run`)")]
    NoneRunning,
    #[error("run '{0}' is not alive; alive runs: {1}")]
    NotFound(String, String),
    #[error("{0} runs are alive ({1}); pick one with --run-id")]
    Ambiguous(usize, String),
    #[error("run registry {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
}

pub fn dir() -> PathBuf {
    std::env::var_os("TANDEM_RUN_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/tmp/tandem/runs"))
}

pub fn socket_path(run_id: &str) -> PathBuf {
    dir().join(format!("{run_id}.sock"))
}

pub fn register(rec: &RunRecord) -> Result<(), RegistryError> {
    let d = dir();
    let io = |source| RegistryError::Io {
        path: d.display().to_string(),
        source,
    };
    std::fs::create_dir_all(&d).map_err(io)?;
    let bytes = serde_json::to_vec_pretty(rec).expect("record serialises");
    std::fs::write(d.join(format!("{}.json", rec.run_id)), bytes).map_err(io)
}

pub fn unregister(run_id: &str) {
    let _ = std::fs::remove_file(dir().join(format!("{run_id}.json")));
    let _ = std::fs::remove_file(socket_path(run_id));
}

/// Every registered run, with whether its launcher is alive.
pub fn list() -> Vec<(RunRecord, bool)> {
    let Ok(entries) = std::fs::read_dir(dir()) else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for e in entries.flatten() {
        let p = e.path();
        if p.extension().is_some_and(|x| x == "json") {
            if let Ok(bytes) = std::fs::read(&p) {
                if let Ok(r) = serde_json::from_slice::<RunRecord>(&bytes) {
                    let alive = pid_alive(r.launcher_pid);
                    out.push((r, alive));
                }
            }
        }
    }
    out.sort_by(|a, b| a.0.run_id.cmp(&b.0.run_id));
    out
}

/// The run named, or the only alive one.
pub fn find(run_id: Option<&str>) -> Result<RunRecord, RegistryError> {
    let alive: Vec<RunRecord> = list()
        .into_iter()
        .filter(|(_, a)| *a)
        .map(|(r, _)| r)
        .collect();
    let names = alive
        .iter()
        .map(|r| r.run_id.clone())
        .collect::<Vec<_>>()
        .join(", ");
    match run_id {
        Some(id) => alive
            .into_iter()
            .find(|r| r.run_id == id)
            .ok_or(RegistryError::NotFound(id.to_string(), names)),
        None => match alive.len() {
            0 => Err(RegistryError::NoneRunning),
            1 => Ok(alive.into_iter().next().expect("one")),
            n => Err(RegistryError::Ambiguous(n, names)),
        },
    }
}

/// A fresh run id: `r<pid>-<n>` (unique per launcher process).
pub fn new_run_id() -> String {
    use std::sync::atomic::{AtomicU32, Ordering};
    static N: AtomicU32 = AtomicU32::new(0);
    let n = N.fetch_add(1, Ordering::Relaxed);
    format!("r{}-{n}", std::process::id())
}
