//! hmi: the wearable as an interactive terminal. Shows the supervisor's
//! alerts, the offered choices and the guide path, and sends the person's
//! choice on `HumanChoice`: type `w` (wait), `r` (redirect, then the goal
//! as `x y`) or `l` (role reversal: the team leads), then Enter.

use anyhow::Result;
use clap::Parser;
use std::io::{BufRead, Write};
use std::sync::mpsc;
use std::time::Duration;
use tandem_pipeline::*;
use tandem_supervisor::hmi;
use tandem_supervisor::{Choice, TriggerKind, TriggerSet, Vec2};

#[derive(Parser, Debug)]
#[command(about = "tandem hmi: the person's wearable in a terminal")]
struct Args {
    /// Run to join.
    #[arg(long, default_value = "default")]
    run_id: String,
}

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("hmi: {e:#}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> Result<()> {
    let ctx = RunContext::new(&args.run_id)?;
    let node = ctx.node(StageId::Hmi, &format!("{}", std::process::id()))?;
    let alerts = In::<Alert>::new(&node)?;
    let guides = In::<GuidePath>::new(&node)?;
    let directives = In::<Directive>::new(&node)?;
    let choice_out = Out::<HumanChoice>::new(&node)?;
    let stop = tandem_pipeline::runtime::stop_flag();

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

    let mut alert: Option<(tandem_supervisor::Alert, u64)> = None;
    let mut guide: Vec<Vec2> = Vec::new();
    let mut state = u32::MAX;
    let mut keypad = hmi::Keypad::default();
    let mut seq = 0u64;
    let mut t_sim = 0.0;
    println!(
        "tandem hmi on run '{}': waiting for the team...",
        args.run_id
    );
    std::io::stdout().flush()?;
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        let mut changed = false;
        while let Some(a) = alerts.receive()? {
            let a = *a.payload();
            let kind = TriggerKind::from_code(a.trigger).unwrap_or(TriggerKind::DCost);
            let mut set = TriggerSet::default();
            set.insert(kind);
            alert = Some((
                tandem_supervisor::Alert::new(a.id as u32, a.header.t_sim, kind, set),
                a.id,
            ));
            changed = true;
        }
        while let Some(g) = guides.receive()? {
            let g = g.payload();
            let n = (g.n_path as usize).min(MAX_PATH);
            guide = g.path[..n].iter().map(|p| Vec2::new(p[0], p[1])).collect();
            changed = true;
        }
        while let Some(d) = directives.receive()? {
            let d = d.payload();
            t_sim = d.header.t_sim;
            seq = d.header.seq;
            if d.state != state {
                state = d.state;
                if state == 0 {
                    // Back to following: the episode is over.
                    alert = None;
                    guide.clear();
                }
                changed = true;
            }
        }
        if changed {
            let g = (!guide.is_empty()).then_some(guide.as_slice());
            println!(
                "\n--- t = {t_sim:.1} s, team state: {} ---",
                state_name(state)
            );
            println!("{}", hmi::format_display(alert.as_ref().map(|a| &a.0), g));
            std::io::stdout().flush()?;
        }
        while let Ok(line) = rx.try_recv() {
            let Some((_, alert_id)) = alert.as_ref() else {
                println!("(no alert to answer)");
                continue;
            };
            match keypad.line(&line) {
                hmi::KeyOutcome::Prompt(p) => println!("{p}"),
                hmi::KeyOutcome::Choice(c) => {
                    send_choice(&choice_out, &c, *alert_id, seq, t_sim)?;
                    println!("{}", hmi::format_choice_sent(&c));
                }
            }
            std::io::stdout().flush()?;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(())
}

/// Sends the person's choice for the alert `alert_id`.
fn send_choice(
    out: &Out<HumanChoice>,
    c: &Choice,
    alert_id: u64,
    seq: u64,
    t_sim: f64,
) -> Result<(), IpcError> {
    let (code, goal) = match c {
        Choice::Wait => (CHOICE_WAIT, [0.0, 0.0]),
        Choice::Redirect { goal } => (CHOICE_REDIRECT, [goal.x, goal.y]),
        Choice::RoleReversal { .. } => (CHOICE_ROLE_REVERSAL, [0.0, 0.0]),
    };
    out.publish(|m| {
        *m = HumanChoice {
            header: Header {
                seq,
                t_sim,
                t_origin_ns: monotonic_ns(),
                publisher: StageId::Hmi as u32,
                ..Header::default()
            },
            alert_id,
            choice: code,
            _pad: 0,
            goal,
        };
    })
}

fn state_name(code: u32) -> &'static str {
    SupervisorState::from_code(code as u64).name()
}
