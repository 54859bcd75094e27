//! hmi: the person's wearable (`tandem_wearable`). In the terminal: type
//! `w` (wait), `r` (redirect, then the goal as `x y`) or `l` (role
//! reversal: the team leads), then Enter. With `--web PORT`: a page on
//! http://127.0.0.1:PORT/ with the same alert, three buttons and the map.

use anyhow::{Context, Result};
use clap::Parser;
use std::io::{BufRead, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::Duration;
use tandem_map::Map;
use tandem_pipeline::*;
use tandem_wearable::{web, Wearable};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "tandem hmi: the person's wearable, in a terminal or as a web page"
)]
struct Args {
    /// Run to join.
    #[arg(long, default_value = "default")]
    run_id: String,
    /// Serve the wearable as a web page on http://127.0.0.1:PORT instead
    /// of the terminal (0: a free port, printed at the start).
    #[arg(long, value_name = "PORT")]
    web: Option<u16>,
    /// The run's map (`map.toml` in its folder); looked up in the run
    /// registry when absent. Redirect goals are checked against it.
    #[arg(long)]
    map: Option<PathBuf>,
}

/// The poll period of the ports.
const POLL: Duration = Duration::from_millis(20);
/// The robots move every frame; the page gets their positions every this
/// many polls (10 Hz), and the protocol's news at once.
const MOTION_EVERY: u64 = 5;

fn main() {
    let args = Args::parse();
    tandem_pipeline::logging::init("hmi", None);
    if let Err(e) = run(args) {
        tracing::error!("{e:#}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> Result<()> {
    let map = find_map(&args)?;
    if args.web.is_some() && map.is_none() {
        anyhow::bail!(
            "the web wearable draws the run's map: pass --map FILE (map.toml in the run's folder)"
        );
    }
    let ctx = RunContext::new(&args.run_id)?;
    let node = ctx.node(StageId::Hmi, &format!("{}", std::process::id()))?;
    let stop = tandem_pipeline::runtime::stop_flag();
    match args.web {
        None => terminal(Wearable::open(&node, map, false)?, &args.run_id, &stop),
        Some(port) => web_page(Wearable::open(&node, map, true)?, port, &args.run_id, &stop),
    }
}

/// `--map`, else the map.toml of the run as the registry knows it.
fn find_map(args: &Args) -> Result<Option<Map>> {
    let path = match &args.map {
        Some(p) => Some(p.clone()),
        None => registry::find(Some(&args.run_id))
            .ok()
            .map(|r| r.out_dir.join("map.toml"))
            .filter(|p| p.exists()),
    };
    path.map(|p| tandem_stages::load_map(&p).map_err(anyhow::Error::from))
        .transpose()
}

fn terminal(mut wearable: Wearable, run_id: &str, stop: &Arc<AtomicBool>) -> Result<()> {
    // Lines typed on the terminal, read on their own thread.
    let (tx, rx) = mpsc::channel::<String>();
    std::thread::spawn(move || {
        for line in std::io::stdin().lock().lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    println!("tandem hmi on run '{run_id}': waiting for the team...");
    std::io::stdout().flush()?;
    while !stop.load(Ordering::Relaxed) {
        if wearable.poll()?.display {
            println!("{}", wearable.display());
            std::io::stdout().flush()?;
        }
        while let Ok(line) = rx.try_recv() {
            println!("{}", wearable.line(&line)?);
            std::io::stdout().flush()?;
        }
        std::thread::sleep(POLL);
    }
    Ok(())
}

fn web_page(mut wearable: Wearable, port: u16, run_id: &str, stop: &Arc<AtomicBool>) -> Result<()> {
    let state = wearable.state();
    let map_json = serde_json::to_string(state.map().expect("the web wearable has a map"))?;
    let server = web::start(port, map_json, state.view_json())
        .with_context(|| format!("serving on 127.0.0.1:{port}"))?;
    println!(
        "tandem hmi on run '{run_id}': the wearable is at http://{}/",
        server.addr
    );
    std::io::stdout().flush()?;
    let (mut polls, mut moved) = (0u64, false);
    while !stop.load(Ordering::Relaxed) {
        let polled = wearable.poll()?;
        let mut changed = polled.display;
        moved |= polled.motion;
        while let Ok(job) = server.jobs.try_recv() {
            let answer = wearable.answer(&job.request);
            changed |= answer.is_ok();
            let _ = job.reply.send(answer);
        }
        if changed || (moved && polls.is_multiple_of(MOTION_EVERY)) {
            server
                .view
                .send_replace(wearable.state().view_json().into());
            moved = false;
        }
        polls += 1;
        std::thread::sleep(POLL);
    }
    Ok(())
}
