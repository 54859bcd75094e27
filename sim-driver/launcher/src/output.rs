//! What `--json` means, the same in every command of `tandem` and
//! `tandem-bench`: `--json` prints the result as JSON on stdout *instead
//! of* the Markdown table (stdout is then one JSON document, nothing
//! else); `--json-out FILE` writes the same JSON to FILE and leaves stdout
//! as it is. Both may be given.

use anyhow::{Context, Result};
use serde::Serialize;
use std::path::PathBuf;

#[derive(clap::Args, Debug, Clone, Default)]
pub struct JsonArgs {
    /// Print the result as JSON on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Also write the result as JSON to this file.
    #[arg(long, value_name = "FILE")]
    pub json_out: Option<PathBuf>,
}

impl JsonArgs {
    /// Writes `value` to `--json-out`, then prints it (`--json`) or calls
    /// `table` to print the human-readable form.
    pub fn emit<T: Serialize + ?Sized>(&self, value: &T, table: impl FnOnce()) -> Result<()> {
        self.write_file(value)?;
        self.print(value, table)
    }

    /// Writes `value` to `--json-out`, if given.
    pub fn write_file<T: Serialize + ?Sized>(&self, value: &T) -> Result<()> {
        if let Some(p) = &self.json_out {
            std::fs::write(p, serde_json::to_vec_pretty(value)?)
                .with_context(|| format!("writing {}", p.display()))?;
        }
        Ok(())
    }

    /// Prints `value` as JSON (`--json`) or calls `table`.
    pub fn print<T: Serialize + ?Sized>(&self, value: &T, table: impl FnOnce()) -> Result<()> {
        if self.json {
            println!("{}", serde_json::to_string_pretty(value)?);
        } else {
            table();
            if let Some(p) = &self.json_out {
                println!("JSON written to {}", p.display());
            }
        }
        Ok(())
    }

    /// Whether stdout carries JSON (so nothing else may go there).
    pub fn to_stdout(&self) -> bool {
        self.json
    }
}
