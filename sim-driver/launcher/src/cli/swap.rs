//! `tandem swap`: asks a running run to replace one stage's process.

use crate::contract::{Reply, Request};
use crate::launch;
use anyhow::{bail, Context, Result};
use std::path::PathBuf;
use std::time::Duration;
use tandem_pipeline::registry;

pub fn run(stage: String, bin: Option<PathBuf>, run_id: Option<String>) -> Result<()> {
    let rec = registry::find(run_id.as_deref())?;
    let bin = match &bin {
        Some(b) => Some(
            std::fs::canonicalize(b)
                .with_context(|| format!("replacement binary {}", b.display()))?,
        ),
        None => None,
    };
    let req = Request::Swap {
        stage: stage.clone(),
        bin,
    };
    match launch::request(&rec.run_id, &req, Duration::from_secs(30))? {
        Reply::Swapped { event } => {
            println!(
                "swapped {stage}: {}",
                event.to_string().trim_start_matches("swapped: ")
            );
            Ok(())
        }
        Reply::Error { message } => bail!("{message}"),
        other => bail!("unexpected reply to swap: {other:?}"),
    }
}
