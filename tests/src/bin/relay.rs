//! TEST-ONLY stage that proves the runtime: it is never started by `tandem
//! run`. `--role perception` turns each `SensorFrame` into a `HumanFix`
//! (copying the header, stamping); `--role planner` turns each `HumanFix`
//! into a `Command` driving every robot at `--vx`.

use clap::Parser;
use tandem_pipeline::*;

#[derive(Parser, Debug)]
struct Args {
    #[command(flatten)]
    stage: StageArgs,
    #[arg(long)]
    role: String,
    #[arg(long, default_value_t = 0.5)]
    vx: f64,
}

fn main() {
    let args = Args::parse();
    let result = match args.role.as_str() {
        "perception" => perception(args),
        "planner" => planner(args),
        other => Err(anyhow::anyhow!("unknown role {other}")),
    };
    if let Err(e) = result {
        eprintln!("relay: {e:#}");
        std::process::exit(1);
    }
}

fn perception(args: Args) -> anyhow::Result<()> {
    let mut rt = Runtime::new(StageId::Perception, args.stage)?;
    let input = In::<SensorFrame>::new(&rt.node)?;
    let out = Out::<HumanFix>::new(&rt.node)?;
    rt.run(&input, |cycle, ev| {
        if let Event::Input(f) = ev {
            let h = cycle.stamp_out(&f.header);
            if cycle.active() {
                let _ = out.publish(|m| {
                    m.header = h;
                    m.status = FIX_OK;
                });
            }
        }
    })?;
    Ok(())
}

fn planner(args: Args) -> anyhow::Result<()> {
    let vx = args.vx;
    let mut rt = Runtime::new(StageId::Planner, args.stage)?;
    let input = In::<HumanFix>::new(&rt.node)?;
    let out = Out::<Command>::new(&rt.node)?;
    rt.run(&input, |cycle, ev| {
        if let Event::Input(f) = ev {
            let h = cycle.stamp_out(&f.header);
            if cycle.active() {
                let _ = out.publish(|c| {
                    c.header = h;
                    c.kind = COMMAND_DRIVE;
                    c.n_robots = MAX_ROBOTS as u32;
                    c.velocity = [[vx, 0.0]; MAX_ROBOTS];
                });
            }
        }
    })?;
    Ok(())
}
