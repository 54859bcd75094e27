//! `tandem status`: asks a running run's control socket for its stages.

use crate::contract::RunStatus;
use crate::contract::{Reply, Request};
use crate::launch;
use crate::output::JsonArgs;
use anyhow::{bail, Result};
use std::time::Duration;
use tandem_pipeline::registry;

pub fn run(run_id: Option<String>, json: &JsonArgs) -> Result<()> {
    let rec = registry::find(run_id.as_deref())?;
    let st = match launch::request(&rec.run_id, &Request::Status, Duration::from_secs(3))? {
        Reply::Status(st) => st,
        Reply::Error { message } => bail!("{message}"),
        other => bail!("unexpected reply to status: {other:?}"),
    };
    json.emit(&st, || print_table(&rec.run_id, &st))
}

fn print_table(run_id: &str, st: &RunStatus) {
    println!(
        "run {} | scenario {} | sim {:.1} s | frame {} | supervisor {}",
        run_id,
        st.scenario,
        st.t_sim,
        st.frame,
        st.supervisor_state.name()
    );
    println!("| stage | pid | epoch | rate Hz | cycles | deadline misses | overruns | rejected | restarts | compute p50 µs | p99 µs | p99.9 µs | max µs |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for s in &st.stages {
        let pid = s.pid.map_or_else(|| "down".to_string(), |p| p.to_string());
        println!(
            "| {} | {pid} | {} | {:.1} | {} | {} | {} | {} | {} | {:.1} | {:.1} | {:.1} | {:.1} |",
            s.stage,
            s.epoch,
            s.rate_hz,
            s.cycles,
            s.deadline_misses,
            s.budget_overruns,
            s.rejected,
            s.restarts,
            s.compute_us.p50,
            s.compute_us.p99,
            s.compute_us.p999,
            s.compute_us.max,
        );
    }
}
