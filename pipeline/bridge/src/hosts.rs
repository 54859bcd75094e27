//! The hosts file of a split run: which stages run on which host, and the
//! Zenoh endpoints the hosts' bridges listen on or connect to.
//!
//! ```toml
//! run = "split"                       # tandem/<run>/<service> on Zenoh
//! peer_wait_s = 30                    # the sim-driver's host waits this long
//! [[host]]
//! name = "robots"
//! stages = ["sim-driver", "perception"]
//! listen = ["tcp/10.77.0.1:7447"]
//! [[host]]
//! name = "offboard"
//! stages = ["prediction", "planner", "supervisor"]
//! connect = ["tcp/10.77.0.1:7447"]
//! ```
//!
//! A stage no host lists runs on the sim-driver's host, and so do the
//! recorder and the wearable (they are the person's and the operator's
//! side). Each host's processes use their own iceoryx2 namespace,
//! `<run>-<host>` (two hosts of one machine, or of two network namespaces
//! of one machine, share `/dev/shm`).

use serde::Deserialize;
use std::path::Path;
use tandem_pipeline::StageId;

/// The stages a hosts file may place.
pub const PLACEABLE: [StageId; 5] = [
    StageId::SimDriver,
    StageId::Perception,
    StageId::Prediction,
    StageId::Planner,
    StageId::Supervisor,
];

/// Longest run name: `<run>-<host>` is an iceoryx2 run id (24 characters).
pub const MAX_RUN_NAME: usize = 15;
/// Longest host name.
pub const MAX_HOST_NAME: usize = 8;

#[derive(Debug, thiserror::Error)]
#[error("hosts file {origin}: {what}")]
pub struct HostsError {
    pub origin: String,
    pub what: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    run: String,
    #[serde(default = "default_peer_wait_s")]
    peer_wait_s: f64,
    host: Vec<HostEntry>,
}

fn default_peer_wait_s() -> f64 {
    30.0
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct HostEntry {
    name: String,
    #[serde(default)]
    stages: Vec<String>,
    #[serde(default)]
    listen: Vec<String>,
    #[serde(default)]
    connect: Vec<String>,
}

/// One host of a split run.
#[derive(Clone, Debug, PartialEq)]
pub struct Host {
    pub name: String,
    /// The stages it runs (for the sim-driver's host, also those no host
    /// lists).
    pub stages: Vec<StageId>,
    /// Zenoh endpoints its bridge listens on (`tcp/ADDR:PORT`).
    pub listen: Vec<String>,
    /// Zenoh endpoints its bridge connects to.
    pub connect: Vec<String>,
}

/// A checked hosts file.
#[derive(Clone, Debug, PartialEq)]
pub struct Hosts {
    pub run: String,
    /// How long the sim-driver's host waits for the others' bridges
    /// before it gives up, seconds (`peer_wait_s`, default 30).
    pub peer_wait_s: f64,
    pub hosts: Vec<Host>,
}

fn id_like(s: &str, max: usize) -> bool {
    !s.is_empty()
        && s.len() <= max
        && s.bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-')
}

impl Hosts {
    pub fn from_file(path: &Path) -> Result<Self, HostsError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| HostsError {
            origin: origin.clone(),
            what: e.to_string(),
        })?;
        Self::parse(&text, &origin)
    }

    /// Parses and checks a hosts file; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, HostsError> {
        let err = |what: String| HostsError {
            origin: origin.to_string(),
            what,
        };
        let file: File = toml::from_str(text).map_err(|e| err(e.to_string()))?;
        if !id_like(&file.run, MAX_RUN_NAME) {
            return Err(err(format!(
                "run = '{}': use 1-{MAX_RUN_NAME} characters of [a-z0-9-]",
                file.run
            )));
        }
        if !(file.peer_wait_s.is_finite() && file.peer_wait_s > 0.0) {
            return Err(err(format!(
                "peer_wait_s = {}: must be a positive number of seconds",
                file.peer_wait_s
            )));
        }
        if file.host.len() < 2 {
            return Err(err(format!(
                "{} [[host]] given: a split run has two or more hosts",
                file.host.len()
            )));
        }
        let mut hosts: Vec<Host> = Vec::new();
        let mut placed: Vec<(StageId, String)> = Vec::new();
        for h in &file.host {
            if !id_like(&h.name, MAX_HOST_NAME) {
                return Err(err(format!(
                    "host name '{}': use 1-{MAX_HOST_NAME} characters of [a-z0-9-]",
                    h.name
                )));
            }
            if hosts.iter().any(|o| o.name == h.name) {
                return Err(err(format!("host '{}' is given twice", h.name)));
            }
            let mut stages = Vec::new();
            for s in &h.stages {
                let stage = StageId::from_name(s)
                    .filter(|st| PLACEABLE.contains(st))
                    .ok_or_else(|| {
                        let names: Vec<&str> = PLACEABLE.iter().map(|s| s.name()).collect();
                        err(format!(
                            "host '{}': unknown stage '{s}' (stages: {})",
                            h.name,
                            names.join(", ")
                        ))
                    })?;
                if let Some((_, other)) = placed.iter().find(|(p, _)| *p == stage) {
                    return Err(err(format!(
                        "stage '{s}' is on host '{other}' and on host '{}': each stage runs on one host",
                        h.name
                    )));
                }
                placed.push((stage, h.name.clone()));
                stages.push(stage);
            }
            for e in h.listen.iter().chain(&h.connect) {
                if !e
                    .split_once('/')
                    .is_some_and(|(p, a)| !p.is_empty() && !a.is_empty())
                {
                    return Err(err(format!(
                        "host '{}': endpoint '{e}' is not of the form tcp/ADDRESS:PORT",
                        h.name
                    )));
                }
            }
            if h.listen.is_empty() && h.connect.is_empty() {
                return Err(err(format!(
                    "host '{}' neither listens nor connects: give listen or connect endpoints",
                    h.name
                )));
            }
            hosts.push(Host {
                name: h.name.clone(),
                stages,
                listen: h.listen.clone(),
                connect: h.connect.clone(),
            });
        }
        if hosts.iter().all(|h| h.listen.is_empty()) {
            return Err(err(
                "no host listens: give one host listen endpoints for the others to connect to"
                    .into(),
            ));
        }
        let Some(primary) = hosts
            .iter()
            .position(|h| h.stages.contains(&StageId::SimDriver))
        else {
            return Err(err("no host runs the sim-driver".into()));
        };
        for s in PLACEABLE {
            if !placed.iter().any(|(p, _)| *p == s) {
                hosts[primary].stages.push(s);
            }
        }
        Ok(Self {
            run: file.run,
            peer_wait_s: file.peer_wait_s,
            hosts,
        })
    }

    pub fn host(&self, name: &str) -> Result<&Host, HostsError> {
        self.hosts.iter().find(|h| h.name == name).ok_or_else(|| {
            let names: Vec<&str> = self.hosts.iter().map(|h| h.name.as_str()).collect();
            HostsError {
                origin: format!("run '{}'", self.run),
                what: format!("no host '{name}' (hosts: {})", names.join(", ")),
            }
        })
    }

    /// The host that runs the sim-driver (and the recorder and wearable).
    pub fn primary(&self) -> &Host {
        self.hosts
            .iter()
            .find(|h| h.stages.contains(&StageId::SimDriver))
            .expect("checked at parse")
    }

    /// The host `stage` runs on; the recorder and the wearable run on the
    /// sim-driver's.
    pub fn host_of(&self, stage: StageId) -> &Host {
        self.hosts
            .iter()
            .find(|h| h.stages.contains(&stage))
            .unwrap_or_else(|| self.primary())
    }

    /// The iceoryx2 run id of `host`'s processes.
    pub fn local_run_id(&self, host: &str) -> String {
        format!("{}-{host}", self.run)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SPLIT: &str = r#"
run = "split"
[[host]]
name = "robots"
stages = ["sim-driver", "perception"]
listen = ["tcp/10.77.0.1:7447"]
[[host]]
name = "offboard"
stages = ["prediction", "planner"]
connect = ["tcp/10.77.0.1:7447"]
"#;

    #[test]
    fn unplaced_stages_run_with_the_sim_driver() {
        let h = Hosts::parse(SPLIT, "t").unwrap();
        assert_eq!(h.primary().name, "robots");
        assert_eq!(h.host_of(StageId::Supervisor).name, "robots");
        assert_eq!(h.host_of(StageId::Planner).name, "offboard");
        assert_eq!(h.host_of(StageId::Hmi).name, "robots");
        assert_eq!(h.local_run_id("offboard"), "split-offboard");
        assert!(h
            .host("nowhere")
            .unwrap_err()
            .to_string()
            .contains("robots"));
    }

    #[test]
    fn bad_hosts_files_are_refused_with_the_reason() {
        let cases = [
            (
                SPLIT.replace("\"prediction\", ", "\"perception\", "),
                "is on host 'robots' and on host 'offboard'",
            ),
            (
                SPLIT.replace("\"planner\"]", "\"navigator\"]"),
                "unknown stage 'navigator'",
            ),
            (
                SPLIT.replace("\"sim-driver\", ", ""),
                "no host runs the sim-driver",
            ),
            (
                SPLIT.replace("offboard", "robots"),
                "host 'robots' is given twice",
            ),
            (
                SPLIT.replace(
                    "listen = [\"tcp/10.77.0.1:7447\"]",
                    "connect = [\"tcp/x:1\"]",
                ),
                "no host listens",
            ),
            (
                SPLIT.replace("tcp/10.77.0.1:7447\"]\n[[host]]", "10.77.0.1\"]\n[[host]]"),
                "not of the form",
            ),
            (
                SPLIT.replace("run = \"split\"", "run = \"Split Run\""),
                "run = 'Split Run'",
            ),
            (
                SPLIT.replace("run = \"split\"", "run = \"split\"\nport = 1"),
                "unknown field",
            ),
            (
                SPLIT.replace("run = \"split\"", "run = \"split\"\npeer_wait_s = -1"),
                "peer_wait_s = -1",
            ),
            (
                SPLIT
                    .split("[[host]]")
                    .take(2)
                    .collect::<Vec<_>>()
                    .join("[[host]]"),
                "two or more hosts",
            ),
        ];
        for (text, want) in cases {
            let e = Hosts::parse(&text, "hosts.toml")
                .expect_err(want)
                .to_string();
            assert!(e.contains(want) && e.contains("hosts.toml"), "{want}: {e}");
        }
    }
}
