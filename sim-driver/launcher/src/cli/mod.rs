//! The `tandem` command's subcommands, one module each; `bin/tandem.rs`
//! parses the command line and hands each subcommand to its module's `run`.

pub mod config;
pub mod costs;
pub mod eval;
pub mod hmi;
pub mod replay;
pub mod run;
pub mod scenarios;
pub mod soak;
pub mod status;
pub mod swap;

use crate::exit::bad_input;
use anyhow::Result;
use std::path::PathBuf;
use tandem_stages::TandemConfig;

/// The `--config` file, or the built-in default without one (a bad file
/// is bad input).
fn load_config(path: &Option<PathBuf>) -> Result<TandemConfig> {
    Ok(match path {
        Some(p) => TandemConfig::from_file(p).map_err(bad_input)?,
        None => TandemConfig::default(),
    })
}
