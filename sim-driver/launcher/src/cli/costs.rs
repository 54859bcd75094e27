//! `tandem costs`: per scenario, ours and the baseline MPC in lockstep
//! (one seed), the planner's cost terms around the gap and the box next to
//! what `D_cost` and `D_prog` judged (`crate::costs`); a Markdown table,
//! or JSON with `--json` / `--json-out`, and `costs_<scenario>.png` in
//! `--out`.

use super::load_config;
use crate::costs::{self, CostsOptions};
use crate::exit::{bad_input, ExitCode};
use crate::output::JsonArgs;
use anyhow::Result;
use std::path::PathBuf;
use tandem_sim::scenario::Scenario;

#[derive(clap::Args, Debug)]
pub struct CostsArgs {
    /// Scenarios to measure (each needs an `[[expect]]` to look at).
    #[arg(
        long,
        num_args = 1..,
        value_delimiter = ',',
        default_value = "narrow-gap,dropped-obstacle,integrated"
    )]
    scenarios: Vec<String>,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long, default_value = "runs/costs")]
    out: PathBuf,
    #[command(flatten)]
    json: JsonArgs,
}

pub fn run(a: CostsArgs) -> Result<ExitCode> {
    let scenarios = a
        .scenarios
        .iter()
        .map(|n| Scenario::built_in(n))
        .collect::<Result<Vec<_>, _>>()
        .map_err(bad_input)?;
    if let Some(s) = scenarios.iter().find(|s| s.expect.is_empty()) {
        return Err(bad_input(format!(
            "{}: no [[expect]], so no episode to measure",
            s.name
        )));
    }
    std::fs::create_dir_all(&a.out)?;
    let opts = CostsOptions {
        scenarios,
        seed: a.seed,
        config: load_config(&a.config)?,
        out: a.out,
    };
    let report = costs::costs(&opts, |what| tracing::info!("running {what}"))?;
    a.json.emit(&report, || {
        println!("{}", costs::markdown(&report));
        for p in &report.plots {
            println!("Plot: {}", p.display());
        }
    })?;
    Ok(ExitCode::Success)
}
