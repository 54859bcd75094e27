//! `tandem hmi`: replaces this process with `tandem-hmi` on a running run.

use anyhow::Result;
use std::os::unix::process::CommandExt;
use tandem_pipeline::registry;

pub fn run(run_id: Option<String>) -> Result<()> {
    let rec = registry::find(run_id.as_deref())?;
    let bin = tandem_pipeline::process::find_binary("tandem-hmi")?;
    let e = std::process::Command::new(&bin)
        .args(["--run-id", &rec.run_id])
        .exec();
    Err(anyhow::anyhow!("starting {}: {e}", bin.display()))
}
