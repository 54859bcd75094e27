//! `tandem hmi`: replaces this process with `tandem-hmi` on a running run,
//! in the terminal or (`--web PORT`) as a web page, with the run's map.

use anyhow::Result;
use std::os::unix::process::CommandExt;
use tandem_pipeline::registry;

pub fn run(run_id: Option<String>, web: Option<u16>) -> Result<()> {
    let rec = registry::find(run_id.as_deref())?;
    let bin = tandem_pipeline::process::find_binary("tandem-hmi")?;
    let mut cmd = std::process::Command::new(&bin);
    cmd.args(["--run-id", &rec.run_id]);
    let map = rec.out_dir.join("map.toml");
    if map.exists() {
        cmd.arg("--map").arg(map);
    }
    if let Some(port) = web {
        cmd.args(["--web", &port.to_string()]);
    }
    let e = cmd.exec();
    Err(anyhow::anyhow!("starting {}: {e}", bin.display()))
}
