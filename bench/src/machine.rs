//! `tandem-bench machine`: is this machine able to meet a realtime
//! pipeline's deadlines at all? Runs the stall probe of the sim-driver
//! (`tandem_pipeline::machine`: one `SCHED_FIFO` thread per CPU, waking on
//! an absolute period) for a while, with nothing of tandem running, and
//! prints how often and how long the CPUs were unavailable to it.

use anyhow::{anyhow, Result};
use std::time::Duration;
use tandem_launcher::output::JsonArgs;
use tandem_pipeline::machine::{Stall, StallProbe, StallStats};

#[derive(clap::Args, Debug)]
pub struct MachineArgs {
    /// How long to watch, seconds.
    #[arg(long, default_value_t = 60.0)]
    pub seconds: f64,
    /// Probe period, ms.
    #[arg(long, default_value_t = 2.0)]
    pub period_ms: f64,
    /// `SCHED_FIFO` priority of the probe threads.
    #[arg(long, default_value_t = 50)]
    pub priority: u8,
    #[command(flatten)]
    pub json: JsonArgs,
}

pub fn run(args: &MachineArgs) -> Result<()> {
    if !(args.seconds.is_finite() && args.seconds > 0.0) {
        return Err(anyhow!("--seconds must be > 0"));
    }
    if !(args.period_ms.is_finite() && args.period_ms >= 0.1) {
        return Err(anyhow!("--period-ms must be >= 0.1"));
    }
    let period_ns = (args.period_ms * 1e6) as u64;
    let probe = StallProbe::start(args.priority, period_ns, 2_000_000)
        .map_err(|e| anyhow!("stall probe: {e} (SCHED_FIFO needs root or CAP_SYS_NICE)"))?;
    let t0 = tandem_pipeline::monotonic_ns();
    std::thread::sleep(Duration::from_secs_f64(args.seconds));
    let t1 = tandem_pipeline::monotonic_ns();
    let stats = probe.log.stats();
    let stalls = probe.log.all();
    drop(probe);
    let w = Watched {
        secs: (t1 - t0) as f64 / 1e9,
        whole: whole_machine(&stalls),
        stalls,
        stats,
    };
    args.json
        .emit(&json_of(args, &w), || print_markdown(args, &w))
}

/// What one watch saw.
struct Watched {
    secs: f64,
    stalls: Vec<Stall>,
    stats: StallStats,
    whole: WholeMachine,
}

impl Watched {
    fn at_least(&self, ms: f64) -> usize {
        self.stalls
            .iter()
            .filter(|s| s.len_ns() as f64 >= ms * 1e6)
            .count()
    }
}

/// Stalls that overlap on every CPU: the whole machine stopped.
struct WholeMachine {
    cpus: u32,
    count: usize,
    max_ms: f64,
}

fn whole_machine(stalls: &[Stall]) -> WholeMachine {
    let cpus = stalls.iter().map(|s| s.cpu).max().map_or(0, |c| c + 1);
    let mut whole = 0;
    let mut whole_max_ms = 0.0f64;
    for s in stalls.iter().filter(|s| s.cpu == 0) {
        let mut lo = s.from_ns;
        let mut hi = s.to_ns;
        let mut all = true;
        for c in 1..cpus {
            match stalls
                .iter()
                .filter(|o| o.cpu == c && o.from_ns <= hi && o.to_ns >= lo)
                .max_by_key(|o| o.len_ns())
            {
                Some(o) => {
                    lo = lo.max(o.from_ns);
                    hi = hi.min(o.to_ns);
                }
                None => all = false,
            }
        }
        if all && cpus > 1 {
            whole += 1;
            whole_max_ms = whole_max_ms.max((hi - lo) as f64 / 1e6);
        }
    }
    WholeMachine {
        cpus,
        count: whole,
        max_ms: whole_max_ms,
    }
}

fn json_of(args: &MachineArgs, w: &Watched) -> serde_json::Value {
    serde_json::json!({
        "seconds": w.secs,
        "period_ms": args.period_ms,
        "cpus": w.whole.cpus,
        "stalls_2ms": w.at_least(2.0),
        "stalls_5ms": w.at_least(5.0),
        "stalls_10ms": w.at_least(10.0),
        "stalls_20ms": w.at_least(20.0),
        "max_ms": w.stats.max_ms,
        "total_ms": w.stats.total_ms,
        "all_cpus_at_once": w.whole.count,
        "all_cpus_at_once_max_ms": w.whole.max_ms,
    })
}

fn print_markdown(args: &MachineArgs, w: &Watched) {
    let (secs, cpus) = (w.secs, w.whole.cpus);
    let (whole, whole_max_ms) = (w.whole.count, w.whole.max_ms);
    println!(
        "Machine stalls over {secs:.0} s (probe every {} ms at SCHED_FIFO {} on each of {cpus} CPUs)\n",
        args.period_ms, args.priority
    );
    println!("| stall at least | count | per minute |\n|---|---|---|");
    for ms in [2.0, 5.0, 10.0, 20.0] {
        let n = w.at_least(ms);
        println!("| {ms} ms | {n} | {:.1} |", n as f64 * 60.0 / secs);
    }
    println!(
        "\nlongest {:.1} ms, total {:.1} ms; on every CPU at once: {whole} (longest common part {whole_max_ms:.1} ms)",
        w.stats.max_ms, w.stats.total_ms
    );
}
