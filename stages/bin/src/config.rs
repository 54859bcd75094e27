//! The run configuration: one TOML file with a section per stage. The
//! built-in defaults are `config/default.toml` at the repository root (the
//! file users copy to start their own; a test keeps it equal to the
//! defaults in code). Unknown keys are errors that name file, line and key.

use serde::{Deserialize, Serialize};
use std::path::Path;

/// Runtime settings shared by every process of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineConfig {
    /// Sensor frame rate, Hz.
    pub rate_hz: f64,
    /// Input deadline of each stage, in periods.
    pub deadline_periods: f64,
    /// Compute budget of each stage, in periods.
    pub budget_periods: f64,
    /// The robots never apply a command older than this, in periods.
    pub command_timeout_periods: u64,
    /// How stages wait: "block", "spin-then-block" or "busy-poll".
    pub wait: tandem_pipeline::WaitStrategy,
    /// Spin time of "spin-then-block", microseconds.
    pub spin_us: u64,
    /// A stage with no Health for this long is killed and restarted, seconds.
    pub stall_timeout_s: f64,
    /// Restarts allowed per stage in one run.
    pub max_restarts: u32,
    /// `SCHED_FIFO` priority (1–99) of the stage processes and the
    /// sim-driver in realtime runs; 0 keeps the normal scheduler. Needs
    /// root or `CAP_SYS_NICE`; without it a run says so on stderr and goes
    /// on under the normal scheduler. Lockstep runs ignore it.
    pub rt_priority: u8,
    /// Period of the machine stall probe, ms (realtime runs under
    /// `SCHED_FIFO`): one thread per CPU, 10 above `rt_priority`, records
    /// wake-ups at least 2 ms late, so a late command can be told apart as
    /// the machine's (summary `command_late_in_machine_stall`); 0 turns it
    /// off.
    pub machine_probe_ms: f64,
    /// Lockstep runs: the sim-driver and the stages on one CPU, claimed
    /// for the run, and the recorder on the others (a hand-off then wakes
    /// a process on the CPU that just went idle); false leaves them to the
    /// scheduler. Realtime runs ignore it.
    pub lockstep_pin: bool,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        Self {
            rate_hz: 50.0,
            deadline_periods: 1.5,
            budget_periods: 0.5,
            command_timeout_periods: 2,
            wait: tandem_pipeline::WaitStrategy::Block,
            spin_us: 200,
            stall_timeout_s: 1.5,
            max_restarts: 20,
            rt_priority: 40,
            machine_probe_ms: 2.0,
            lockstep_pin: true,
        }
    }
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TandemConfig {
    pub pipeline: PipelineConfig,
    pub perception: tandem_perception::Config,
    pub prediction: tandem_prediction::Config,
    pub planner: tandem_planner::Config,
    pub supervisor: tandem_supervisor::Config,
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigFileError {
    #[error("reading {path}: {message}")]
    Read { path: String, message: String },
    /// The TOML error names line, column and key.
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    #[error("{path}: {message}")]
    Invalid { path: String, message: String },
}

/// The shipped default configuration file.
pub const DEFAULT_TOML: &str = include_str!("../../../config/default.toml");

impl TandemConfig {
    pub fn from_file(path: &Path) -> Result<Self, ConfigFileError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigFileError::Read {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    pub fn parse(text: &str, origin: &str) -> Result<Self, ConfigFileError> {
        let cfg: TandemConfig = toml::from_str(text).map_err(|e| ConfigFileError::Parse {
            path: origin.to_string(),
            message: e.to_string(),
        })?;
        cfg.validate().map_err(|message| ConfigFileError::Invalid {
            path: origin.to_string(),
            message,
        })?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<(), String> {
        let p = &self.pipeline;
        if !(p.rate_hz.is_finite() && p.rate_hz >= 1.0 && p.rate_hz <= 2000.0) {
            return Err(format!(
                "pipeline.rate_hz must be in [1, 2000], got {}",
                p.rate_hz
            ));
        }
        for (k, v) in [
            ("pipeline.deadline_periods", p.deadline_periods),
            ("pipeline.budget_periods", p.budget_periods),
            ("pipeline.stall_timeout_s", p.stall_timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{k} must be > 0, got {v}"));
            }
        }
        if !(p.machine_probe_ms.is_finite() && (0.0..=1000.0).contains(&p.machine_probe_ms)) {
            return Err(format!(
                "pipeline.machine_probe_ms must be in [0, 1000] (0: off), got {}",
                p.machine_probe_ms
            ));
        }
        if p.command_timeout_periods == 0 {
            return Err("pipeline.command_timeout_periods must be >= 1".into());
        }
        self.perception
            .validate()
            .map_err(|e| format!("perception: {e}"))?;
        self.prediction
            .validate()
            .map_err(|e| format!("prediction: {e}"))?;
        self.planner
            .validate()
            .map_err(|e| format!("planner: {e}"))?;
        self.supervisor
            .validate()
            .map_err(|e| format!("supervisor: {e}"))?;
        Ok(())
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("config serialises")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_default_file_is_the_default() {
        let parsed = TandemConfig::parse(DEFAULT_TOML, "config/default.toml").unwrap();
        assert_eq!(
            parsed,
            TandemConfig::default(),
            "regenerate config/default.toml from TandemConfig::default()"
        );
    }

    #[test]
    fn unknown_keys_name_the_line_and_key() {
        let e = TandemConfig::parse("[pipeline]\nrate_hz = 50.0\nrate_hx = 3\n", "c.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("c.toml") && e.contains("line 3") && e.contains("rate_hx"),
            "{e}"
        );
    }

    #[test]
    fn bad_values_are_named() {
        let e = TandemConfig::parse("[pipeline]\nrate_hz = -5.0\n", "c.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("pipeline.rate_hz"), "{e}");
        let e = TandemConfig::parse("[pipeline]\nrate_hz = \"fast\"\n", "c.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 2"), "{e}");
    }
}
