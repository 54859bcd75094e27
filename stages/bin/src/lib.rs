//! The run configuration every process reads, and small helpers the stage
//! binaries share. Each binary in `src/bin/` is a thin wrapper: it wires one
//! algorithm from its stage crate to the pipeline's stage loop.

pub mod config;
pub mod stage;

pub use config::{ConfigFileError, PipelineConfig, TandemConfig};

use std::path::{Path, PathBuf};
use tandem_map::Map;

/// Command line shared by the stage binaries beyond the runtime's own.
#[derive(Clone, Debug, clap::Args)]
pub struct StageFiles {
    /// Run configuration (TOML); built-in defaults when absent.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The map (TOML, `tandem_map::Map`), written by the launcher.
    #[arg(long)]
    pub map: Option<PathBuf>,
    /// Seed for stages with randomness.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

impl StageFiles {
    pub fn load_config(&self) -> Result<TandemConfig, ConfigFileError> {
        match &self.config {
            Some(p) => TandemConfig::from_file(p),
            None => Ok(TandemConfig::default()),
        }
    }

    /// The map, or an open 200 m square when none is given.
    pub fn load_map(&self) -> Result<Map, ConfigFileError> {
        match &self.map {
            Some(p) => load_map(p),
            None => Ok(Map::open([-100.0, -100.0], [100.0, 100.0])),
        }
    }
}

pub fn load_map(path: &Path) -> Result<Map, ConfigFileError> {
    let text = std::fs::read_to_string(path).map_err(|e| ConfigFileError::Read {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    let map: Map = toml::from_str(&text).map_err(|e| ConfigFileError::Parse {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    map.validate().map_err(|e| ConfigFileError::Invalid {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    Ok(map)
}

#[cfg(test)]
mod tests {
    use tandem_pipeline::*;
    use tandem_supervisor::{ChoiceKind, State, TriggerKind};

    /// The algorithm crates cannot see the pipeline's wire codes; the stage
    /// processes join both, so they check here that the two agree.
    #[test]
    fn the_supervisors_codes_are_the_pipelines_wire_codes() {
        let states = [
            (State::Following, STATE_FOLLOWING),
            (State::Alerted, STATE_ALERTED),
            (State::AwaitingChoice, STATE_AWAITING_CHOICE),
            (State::Executing(ChoiceKind::Wait), STATE_EXECUTING_WAIT),
            (
                State::Executing(ChoiceKind::Redirect),
                STATE_EXECUTING_REDIRECT,
            ),
            (
                State::Executing(ChoiceKind::RoleReversal),
                STATE_EXECUTING_ROLE_REVERSAL,
            ),
        ];
        for (s, code) in states {
            assert_eq!(s.code(), code, "{s:?}");
            assert_eq!(SupervisorState::from_code(code as u64).name(), s.name());
        }
        let choices = [
            (ChoiceKind::Wait, CHOICE_WAIT),
            (ChoiceKind::Redirect, CHOICE_REDIRECT),
            (ChoiceKind::RoleReversal, CHOICE_ROLE_REVERSAL),
        ];
        for (c, code) in choices {
            assert_eq!(c.code(), code, "{c:?}");
        }
        let triggers = [
            (TriggerKind::DCost, TRIGGER_D_COST),
            (TriggerKind::DProg, TRIGGER_D_PROG),
            (TriggerKind::DGap, TRIGGER_D_GAP),
        ];
        for (k, code) in triggers {
            assert_eq!(k.code(), code, "{k:?}");
        }
    }
}
