//! hmi: the wearable as an interactive terminal
//! (`tandem_stages::stage::wearable`). Shows the supervisor's alerts, the
//! offered choices and the guide path, and sends the person's choice on
//! `HumanChoice`: type `w` (wait), `r` (redirect, then the goal as `x y`)
//! or `l` (role reversal: the team leads), then Enter.

use anyhow::Result;
use clap::Parser;
use std::io::{BufRead, Write};
use std::sync::mpsc;
use std::time::Duration;
use tandem_pipeline::*;
use tandem_stages::stage::wearable::Wearable;

#[derive(Parser, Debug)]
#[command(version, about = "tandem hmi: the person's wearable in a terminal")]
struct Args {
    /// Run to join.
    #[arg(long, default_value = "default")]
    run_id: String,
}

fn main() {
    let args = Args::parse();
    tandem_pipeline::logging::init("hmi", None);
    if let Err(e) = run(args) {
        tracing::error!("{e:#}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> Result<()> {
    let ctx = RunContext::new(&args.run_id)?;
    let node = ctx.node(StageId::Hmi, &format!("{}", std::process::id()))?;
    let mut wearable = Wearable::open(&node)?;
    let stop = tandem_pipeline::runtime::stop_flag();

    // Lines typed on the terminal, read on their own thread.
    let (tx, rx) = mpsc::channel::<String>();
    std::thread::spawn(move || {
        let stdin = std::io::stdin();
        for line in stdin.lock().lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });

    println!(
        "tandem hmi on run '{}': waiting for the team...",
        args.run_id
    );
    std::io::stdout().flush()?;
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        if wearable.poll()? {
            println!("{}", wearable.display());
            std::io::stdout().flush()?;
        }
        while let Ok(line) = rx.try_recv() {
            println!("{}", wearable.line(&line)?);
            std::io::stdout().flush()?;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(())
}
