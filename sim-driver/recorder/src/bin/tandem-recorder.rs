//! `tandem-recorder`: records every service of a run into the run folder's
//! `recording.mcap` and serves the live Foxglove view
//! (`tandem_recorder::record`). The launcher starts it with the run.

use clap::Parser;
use std::path::PathBuf;
use tandem_pipeline::ClockMode;
use tandem_recorder::record::{self, RecorderOptions};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "tandem recorder: every service of a run into recording.mcap, and the live Foxglove view"
)]
struct Args {
    #[arg(long)]
    run_id: String,
    /// Run folder.
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 50.0)]
    rate: f64,
    #[arg(long, value_enum, default_value_t = ClockMode::Realtime)]
    clock: ClockMode,
    /// Write no recording.mcap (live view only).
    #[arg(long)]
    no_file: bool,
    /// Serve the Foxglove WebSocket on 127.0.0.1:PORT.
    #[arg(long)]
    live: Option<u16>,
    /// A file to store as an attachment (repeatable).
    #[arg(long)]
    attach: Vec<PathBuf>,
    /// KEY=VALUE for the recording's `tandem` metadata (repeatable).
    #[arg(long)]
    meta: Vec<String>,
}

fn main() {
    let a = Args::parse();
    tandem_pipeline::logging::init("recorder", None);
    let metadata = a
        .meta
        .iter()
        .filter_map(|kv| kv.split_once('='))
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    let opts = RecorderOptions {
        run_id: a.run_id,
        out: a.out,
        rate_hz: a.rate,
        clock: a.clock,
        record: !a.no_file,
        live: a.live,
        attach: a.attach,
        metadata,
    };
    if let Err(e) = record::run(opts) {
        tracing::error!("{e:#}");
        std::process::exit(1);
    }
}
