//! The launcher's typed contracts, shared by the launcher, the `tandem`
//! command line and the tests: the events it logs and writes into
//! `summary.json`, and the control socket's requests and replies (one JSON
//! line each way).

use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::PathBuf;
use tandem_pipeline::SupervisorState;

/// How a process ended, as `describe_exit` tells it ("exit code 0",
/// "killed by signal 9").
pub type ExitText = String;

/// What the launcher did or saw.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EventKind {
    Started {
        pid: u32,
    },
    /// The sim-driver ended the run.
    Exited {
        exit: ExitText,
    },
    /// A stage stopped at the end of the run.
    Stopped {
        exit: ExitText,
    },
    /// SIGINT or SIGTERM reached the launcher.
    Interrupted,
    Died {
        exit: ExitText,
    },
    RestartScheduled {
        in_ms: u64,
    },
    /// The dead process's iceoryx2 nodes, removed before the restart.
    CleanedDeadNodes {
        nodes: Vec<String>,
    },
    Restarted {
        pid: u32,
        restart: u32,
    },
    RestartFailed {
        error: String,
    },
    /// `max_restarts` reached: the run stops.
    RestartBudgetExhausted,
    /// No `Health` within `stall_timeout_s`: the process is killed.
    Stalled {
        no_health_ms: u64,
    },
    /// The recorder exited before the end: the run goes on without it
    /// (it is never restarted into the run).
    RecorderLost {
        exit: ExitText,
    },
    /// A swap's replacement runs in shadow mode.
    ShadowStarted {
        pid: u32,
        epoch: u32,
    },
    /// A swap finished: `new_pid` publishes from `takeover_frame` on.
    Swapped {
        old_pid: u32,
        new_pid: u32,
        epoch: u32,
        takeover_frame: u64,
        warm_up_s: f64,
        total_s: f64,
        old_exit: Option<ExitText>,
    },
}

impl EventKind {
    /// A process died, stalled, or could not be restarted: a warning, not
    /// just news.
    pub fn is_trouble(&self) -> bool {
        matches!(
            self,
            EventKind::Exited { .. }
                | EventKind::Stopped { .. }
                | EventKind::Interrupted
                | EventKind::Died { .. }
                | EventKind::RestartFailed { .. }
                | EventKind::RestartBudgetExhausted
                | EventKind::Stalled { .. }
        )
    }
}

impl fmt::Display for EventKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EventKind::Started { pid } => write!(f, "started, pid {pid}"),
            EventKind::Exited { exit } => write!(f, "exited: {exit}"),
            EventKind::Stopped { exit } => write!(f, "stopped: {exit}"),
            EventKind::Interrupted => write!(f, "interrupted: stopping the run"),
            EventKind::Died { exit } => write!(f, "died: {exit}"),
            EventKind::RestartScheduled { in_ms } => write!(f, "restart in {in_ms} ms"),
            EventKind::CleanedDeadNodes { nodes } => {
                write!(f, "cleaned dead nodes: {}", nodes.join(", "))
            }
            EventKind::Restarted { pid, restart } => {
                write!(f, "restarted, pid {pid} (restart {restart})")
            }
            EventKind::RestartFailed { error } => write!(f, "restart failed: {error}"),
            EventKind::RestartBudgetExhausted => {
                write!(f, "restart budget exhausted: stopping the run")
            }
            EventKind::Stalled { no_health_ms } => {
                write!(f, "stalled: no Health for {no_health_ms} ms; killing it")
            }
            EventKind::RecorderLost { exit } => write!(
                f,
                "recorder exited ({exit}); the run goes on without recording"
            ),
            EventKind::ShadowStarted { pid, epoch } => write!(
                f,
                "swap: replacement pid {pid} started in shadow mode (epoch {epoch})"
            ),
            EventKind::Swapped {
                old_pid,
                new_pid,
                epoch,
                takeover_frame,
                warm_up_s,
                total_s,
                old_exit,
            } => write!(
                f,
                "swapped: pid {old_pid} -> {new_pid}, epoch {epoch}, takeover at frame \
                 {takeover_frame}, warm-up {warm_up_s:.3} s, total {total_s:.3} s, old exited \
                 with {}",
                old_exit.as_deref().unwrap_or("?")
            ),
        }
    }
}

/// One thing the launcher did or saw, for the log and the summary: `what`
/// is `kind` as the log line reads.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct LaunchEvent {
    pub wall_s: f64,
    pub t_sim: f64,
    pub stage: String,
    #[serde(flatten)]
    pub kind: EventKind,
    pub what: String,
}

/// A request on a run's control socket.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(tag = "request", rename_all = "snake_case")]
pub enum Request {
    Status,
    /// Replace `stage` by a fresh process of `bin` (default: the binary
    /// the run started it from).
    Swap {
        stage: String,
        bin: Option<PathBuf>,
    },
}

/// Compute time percentiles of a stage, µs.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct ComputeUs {
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

/// One stage process as the launcher last heard of it.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct StageStatus {
    pub stage: String,
    /// `None` while the process is down (between a death and its restart).
    pub pid: Option<u32>,
    pub epoch: u32,
    pub rate_hz: f64,
    pub cycles: u64,
    pub deadline_misses: u64,
    pub budget_overruns: u64,
    pub rejected: u64,
    pub restarts: u32,
    pub compute_us: ComputeUs,
    pub health_age_ms: u64,
}

/// The reply to `Request::Status`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct RunStatus {
    pub run_id: String,
    pub scenario: String,
    pub t_sim: f64,
    pub frame: u64,
    pub supervisor_state: SupervisorState,
    pub stages: Vec<StageStatus>,
}

/// A reply on the control socket.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(tag = "reply", rename_all = "snake_case")]
pub enum Reply {
    Status(RunStatus),
    /// A swap finished (`event` is its `EventKind::Swapped`).
    Swapped {
        event: EventKind,
    },
    /// The request failed or was not understood.
    Error {
        message: String,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn events_and_socket_messages_round_trip_as_json_lines() {
        let e = LaunchEvent {
            wall_s: 1.5,
            t_sim: 2.0,
            stage: "planner".into(),
            kind: EventKind::Swapped {
                old_pid: 10,
                new_pid: 11,
                epoch: 2,
                takeover_frame: 105,
                warm_up_s: 0.5,
                total_s: 0.6,
                old_exit: Some("exit code 0".into()),
            },
            what: String::new(),
        };
        let text = serde_json::to_string(&e).unwrap();
        assert!(text.contains("\"kind\":\"swapped\""), "{text}");
        assert!(text.contains("\"takeover_frame\":105"), "{text}");
        assert_eq!(serde_json::from_str::<LaunchEvent>(&text).unwrap(), e);
        assert!(e.kind.to_string().contains("takeover at frame 105"));
        for r in [
            Request::Status,
            Request::Swap {
                stage: "planner".into(),
                bin: Some("/x/tandem-planner".into()),
            },
        ] {
            let line = serde_json::to_string(&r).unwrap();
            assert!(!line.contains('\n'));
            assert_eq!(serde_json::from_str::<Request>(&line).unwrap(), r);
        }
        let reply = Reply::Error {
            message: "no stage 'x'".into(),
        };
        let line = serde_json::to_string(&reply).unwrap();
        assert_eq!(serde_json::from_str::<Reply>(&line).unwrap(), reply);
        assert!(serde_json::from_str::<Request>("{\"request\":\"reboot\"}").is_err());
    }
}
