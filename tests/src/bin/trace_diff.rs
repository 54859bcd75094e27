//! `tandem-trace-diff`: are two builds' lockstep runs the same?
//!
//! `record DIR` runs every shipped scenario for seeds 1..=K in lockstep
//! with the `tandem` next to this binary; `compare A B` compares two such
//! folders run by run, frame by frame (commands, estimates, the person and
//! robots, supervisor state, planner flags) and the summaries' triggers
//! and choices, and exits 1 at the first difference of any run. A
//! refactoring that claims "no behaviour change" records before and after
//! and compares.

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use tandem_tests::compare_runs;

#[derive(Parser)]
#[command(
    version,
    about = "Record lockstep runs of the shipped scenarios and compare two recordings"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run every scenario for seeds 1..=K (lockstep) into DIR/<scenario>-seed<k>
    Record {
        dir: PathBuf,
        #[arg(long, default_value_t = 3)]
        seeds: u64,
        /// Comma-separated scenarios (default: all shipped)
        #[arg(long)]
        scenarios: Option<String>,
    },
    /// Compare every run of A with the run of the same name in B
    Compare { a: PathBuf, b: PathBuf },
}

const SCENARIOS: [&str; 6] = [
    "nominal",
    "narrow-gap",
    "dropped-obstacle",
    "fast-human",
    "integrated",
    "perception",
];

fn main() -> Result<()> {
    match Cli::parse().cmd {
        Cmd::Record {
            dir,
            seeds,
            scenarios,
        } => record(&dir, seeds, scenarios.as_deref()),
        Cmd::Compare { a, b } => {
            if compare(&a, &b)? {
                Ok(())
            } else {
                std::process::exit(1)
            }
        }
    }
}

fn record(dir: &Path, seeds: u64, scenarios: Option<&str>) -> Result<()> {
    let names: Vec<&str> = match scenarios {
        Some(s) => s.split(',').collect(),
        None => SCENARIOS.to_vec(),
    };
    let tandem = tandem_tests::bin("tandem");
    std::fs::create_dir_all(dir).with_context(|| dir.display().to_string())?;
    for name in names {
        for seed in 1..=seeds {
            let out = dir.join(format!("{name}-seed{seed}"));
            let status = Command::new(&tandem)
                .args(["run", "--scenario", name, "--clock", "lockstep", "--quiet"])
                .args(["--no-plots", "--seed", &seed.to_string(), "--out"])
                .arg(&out)
                .status()
                .context("running tandem")?;
            // A recording is valid whatever the task's outcome.
            if !tandem_tests::ran_to_end(&status) {
                bail!("tandem run --scenario {name} --seed {seed}: {status}");
            }
            eprintln!("recorded {}", out.display());
        }
    }
    Ok(())
}

fn read(path: &Path) -> Result<Value> {
    let bytes = std::fs::read(path).with_context(|| path.display().to_string())?;
    serde_json::from_slice(&bytes).with_context(|| path.display().to_string())
}

/// True when every run of `a` has an identical counterpart in `b`.
fn compare(a: &Path, b: &Path) -> Result<bool> {
    let mut runs: Vec<PathBuf> = std::fs::read_dir(a)
        .with_context(|| a.display().to_string())?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("trace.json").is_file())
        .collect();
    runs.sort();
    if runs.is_empty() {
        bail!("{}: no run folder (with a trace.json) in it", a.display());
    }
    let mut same = true;
    for run in runs {
        let name = run.file_name().expect("a folder name");
        let other = b.join(name);
        let verdict = compare_runs(
            &read(&run.join("trace.json"))?,
            &read(&run.join("summary.json"))?,
            &read(&other.join("trace.json"))?,
            &read(&other.join("summary.json"))?,
        );
        match verdict {
            None => println!("{}: identical", name.to_string_lossy()),
            Some(d) => {
                same = false;
                println!("{}: {d}", name.to_string_lossy());
            }
        }
    }
    Ok(same)
}
