//! `tandem-bridge`: forwards a split run's services between this host's
//! iceoryx2 namespace and the other hosts over Zenoh
//! (`tandem_bridge::link`). The launcher of each host of a split run
//! (`tandem run --hosts FILE --host NAME`) starts it.

use clap::Parser;
use std::path::PathBuf;
use std::time::Duration;
use tandem_bridge::{link, BridgeOptions, Hosts};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "tandem bridge: a split run's services between this host and the others, over Zenoh"
)]
struct Args {
    /// The hosts file of the run.
    #[arg(long)]
    hosts: PathBuf,
    /// This host's name in it.
    #[arg(long)]
    host: String,
    /// Folder for bridge-<host>.json.
    #[arg(long)]
    out: Option<PathBuf>,
    /// A peer silent this long is a lost link, ms.
    #[arg(long, default_value_t = 500)]
    link_timeout_ms: u64,
}

fn main() {
    let a = Args::parse();
    tandem_pipeline::logging::init("bridge", None);
    let hosts = match Hosts::from_file(&a.hosts) {
        Ok(h) => h,
        Err(e) => {
            tracing::error!("{e}");
            std::process::exit(2);
        }
    };
    let opts = BridgeOptions {
        hosts,
        host: a.host,
        out: a.out,
        link_timeout: Duration::from_millis(a.link_timeout_ms),
    };
    let stop = tandem_pipeline::runtime::stop_flag();
    match link::run(&opts, stop) {
        Ok(r) => {
            for (name, p) in &r.peers {
                tracing::info!(
                    "bridge: host '{name}': clock offset {:.3} ms, round trip {:.0} µs, {} link losses",
                    p.clock_offset_ns as f64 / 1e6,
                    p.rtt_min_us,
                    p.link_losses
                );
            }
        }
        Err(e) => {
            tracing::error!("{e:#}");
            std::process::exit(1);
        }
    }
}
