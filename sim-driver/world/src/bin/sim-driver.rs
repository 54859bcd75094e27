//! sim-driver: the world and the clock of a run. Publishes a `SensorFrame`
//! per tick, applies the newest valid `Command` (braking when none is
//! fresher than `command_timeout`), plays the scripted person who answers
//! alerts, and records ground truth for the summary.

use anyhow::{Context, Result};
use clap::Parser;
use std::path::PathBuf;
use std::time::Duration;
use tandem_pipeline::clock::{monotonic_ns, sleep_until_ns};
use tandem_pipeline::iceoryx2::prelude::{CallbackProgression, SignalHandlingMode, WaitSetBuilder};
use tandem_pipeline::latency::LatencySet;
use tandem_pipeline::machine::StallProbe;
use tandem_pipeline::runtime::{write_stage_report, SeqGuard};
use tandem_pipeline::*;
use tandem_sim::metrics::{MachineStalls, Recorder};
use tandem_sim::scenario::{ChoiceName, Scenario};
use tandem_sim::world::{Drive, World};
use tandem_sim::Vec2;

#[derive(Parser, Debug)]
#[command(about = "tandem's sim-driver: world, clock and scripted person")]
struct Args {
    #[command(flatten)]
    stage: StageArgs,
    /// Built-in scenario name.
    #[arg(long, default_value = "integrated")]
    scenario: String,
    /// Scenario file (overrides --scenario).
    #[arg(long)]
    scenario_file: Option<PathBuf>,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// End after this much sim time (default: the scenario's).
    #[arg(long)]
    duration: Option<f64>,
    /// A supervisor is part of the run: in lockstep, also wait for its
    /// `Directive` of each frame.
    #[arg(long)]
    supervisor: bool,
    /// Never apply a command older than this many periods.
    #[arg(long, default_value_t = 2)]
    command_timeout_periods: u64,
    /// Lockstep: give up waiting for a frame's command after this long.
    #[arg(long, default_value_t = 3000)]
    lockstep_timeout_ms: u64,
    /// Realtime runs under `SCHED_FIFO`: wake the machine stall probe
    /// (one thread per CPU, 10 above `--rt-priority`) every this many ms,
    /// to tell late commands during machine stalls from the pipeline's
    /// own; 0 turns it off.
    #[arg(long, default_value_t = 0.0)]
    machine_probe_ms: f64,
    /// Keep running this long after the task completed, seconds.
    #[arg(long, default_value_t = 2.0)]
    linger_s: f64,
}

struct PendingAnswer {
    due_s: f64,
    alert_id: u64,
    choice: ChoiceName,
}

fn main() {
    let args = Args::parse();
    if let Err(e) = run(args) {
        eprintln!("sim-driver: {e:#}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> Result<()> {
    let scenario = match &args.scenario_file {
        Some(p) => Scenario::from_file(p)?,
        None => Scenario::built_in(&args.scenario)?,
    };
    let duration = args.duration.unwrap_or(scenario.duration_s);
    let rate = args.stage.rate;
    let clock = args.stage.clock;
    let mut world = World::new(scenario, rate, args.seed).context("building the world")?;
    let mut rec = Recorder::new(&world.scenario.name, args.seed);
    let mut rt = Runtime::new(StageId::SimDriver, args.stage.clone())?;

    let probe = start_machine_probe(&args);
    let frame_out = Out::<SensorFrame>::new(&rt.node)?;
    let choice_out = Out::<HumanChoice>::new(&rt.node)?;
    let cmd_in = In::<Command>::new(&rt.node)?;
    let status_in = In::<PlannerStatus>::new(&rt.node)?;
    let fix_in = In::<HumanFix>::new(&rt.node)?;
    let alert_in = In::<Alert>::new(&rt.node)?;
    let guide_in = In::<GuidePath>::new(&rt.node)?;
    let directive_in = In::<Directive>::new(&rt.node)?;

    // Listener::timed_wait oversleeps by 8-13 ms on this VM; a WaitSet's
    // timeout is good to ~0.1 ms past the next whole millisecond.
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Svc>()
        .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
    let _cmd_guard = waitset
        .attach_notification(cmd_in.listener())
        .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
    let _dir_guard = waitset
        .attach_notification(directive_in.listener())
        .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
    let wait = |timeout: Duration| {
        let _ =
            waitset.wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout);
        cmd_in.drain_events();
        directive_in.drain_events();
    };
    let period_ns = (1e9 / rate) as u64;
    let start_ns = monotonic_ns() + 200_000_000; // let subscribers settle
    let mut cmd_guard = SeqGuard::default();
    let mut newest_cmd: Option<Command> = None;
    let mut seen_first_command = false;
    let mut directive_seq: Option<u64> = None;
    let mut directive_mode = MODE_FOLLOW;
    let mut supervisor_state = 0u32;
    let mut answered: Vec<u64> = Vec::new();
    let mut pending: Vec<PendingAnswer> = Vec::new();
    let mut lockstep_misses = 0u64;
    let mut completed_at: Option<f64> = None;
    let n = world.robots.len();
    let mut velocities = vec![Vec2::zeros(); n];

    loop {
        let k = world.k;
        let tick_ns = start_ns + k * period_ns;
        if clock == ClockMode::Realtime {
            sleep_until_ns(tick_ns);
        }
        let t_origin = if clock == ClockMode::Realtime {
            tick_ns
        } else {
            monotonic_ns()
        };

        // The scripted person answers alerts that are due, before the frame.
        let t = world.t;
        let mut i = 0;
        while i < pending.len() {
            if pending[i].due_s <= t {
                let a = pending.remove(i);
                let goal = world.scenario.answers.goal.unwrap_or(world.person.goal());
                let code = match a.choice {
                    ChoiceName::Wait => {
                        world.person.wait(t);
                        CHOICE_WAIT
                    }
                    ChoiceName::Redirect => {
                        world.person.redirect(goal);
                        CHOICE_REDIRECT
                    }
                    ChoiceName::RoleReversal => {
                        world.person.follow_guide();
                        CHOICE_ROLE_REVERSAL
                    }
                };
                let mut sent = HumanChoice::default();
                choice_out.publish(|c| {
                    c.header = Header {
                        seq: k,
                        t_sim: t,
                        t_origin_ns: t_origin,
                        publisher: StageId::SimDriver as u32,
                        ..Header::default()
                    };
                    c.alert_id = a.alert_id;
                    c.choice = code;
                    c._pad = 0;
                    c.goal = [goal.x, goal.y];
                    sent = *c;
                })?;
                rec.choice(&sent);
            } else {
                i += 1;
            }
        }

        let dbg0 = monotonic_ns();
        world.measure();
        publish_frame(&frame_out, &world, k, t_origin)?;
        if std::env::var_os("TANDEM_DEBUG_TICK").is_some() && k % 50 == 0 {
            eprintln!(
                "tick {k}: woke {} us after tick, published {} us after",
                dbg0.saturating_sub(tick_ns) / 1000,
                monotonic_ns().saturating_sub(tick_ns) / 1000
            );
        }
        rec.frame(
            &world,
            supervisor_state,
            newest_cmd.map(|c| c.kind == COMMAND_BRAKE).unwrap_or(true),
        );

        // Wait for this frame's command: lockstep until it (and the
        // supervisor's directive) arrived; realtime until the next tick.
        let next_tick = tick_ns + period_ns;
        let lockstep_deadline = monotonic_ns() + args.lockstep_timeout_ms * 1_000_000;
        loop {
            while let Some(s) = cmd_in.receive()? {
                let c = *s.payload();
                let prev_seq = cmd_guard.last_seq();
                if cmd_guard.accept(&c.header).is_err() {
                    continue;
                }
                if let Some(p) = prev_seq {
                    rec.command_seq_gap(c.header.seq.saturating_sub(p + 1));
                }
                let now = monotonic_ns();
                let latency = now.saturating_sub(c.header.t_origin_ns);
                if clock == ClockMode::Realtime && latency > period_ns / 2 {
                    // Slow (over half a period) or late: say where the time went.
                    eprintln!(
                        "sim-driver: t = {:.2} s: command of frame {} came {}",
                        c.header.t_sim,
                        c.header.seq,
                        late_breakdown(&c.header, now)
                    );
                }
                if c.header.seq == k {
                    rec.command_latency(latency);
                } else {
                    rec.e2e.record_ns(latency);
                }
                newest_cmd = Some(c);
                seen_first_command = true;
            }
            while let Some(s) = status_in.receive()? {
                rec.planner(s.payload());
            }
            while let Some(s) = fix_in.receive()? {
                rec.fix(s.payload());
            }
            while let Some(s) = alert_in.receive()? {
                let a = *s.payload();
                if answered.contains(&a.id) {
                    continue;
                }
                answered.push(a.id);
                rec.alert(&a);
                if world.scenario.answers.respond {
                    pending.push(PendingAnswer {
                        due_s: world.t + world.scenario.answers.reaction_s,
                        alert_id: a.id,
                        choice: world.scenario.answer_for(a.trigger),
                    });
                }
            }
            while let Some(s) = guide_in.receive()? {
                let g = s.payload();
                let n = (g.n_path as usize).min(MAX_PATH);
                let pts: Vec<String> = g.path[..n]
                    .iter()
                    .map(|p| format!("({:.2}, {:.2})", p[0], p[1]))
                    .collect();
                eprintln!(
                    "sim-driver: t = {:.2} s, guide path of {n} points: {}",
                    world.t,
                    pts.join(" ")
                );
                world
                    .person
                    .set_guide(g.path[..n].iter().map(|p| Vec2::new(p[0], p[1])).collect());
            }
            while let Some(s) = directive_in.receive()? {
                let d = s.payload();
                directive_seq = Some(d.header.seq);
                supervisor_state = d.state;
                if d.mode == MODE_FOLLOW && directive_mode != MODE_FOLLOW {
                    world.person.resume();
                }
                directive_mode = d.mode;
            }
            let now = monotonic_ns();
            match clock {
                ClockMode::Realtime => {
                    // Wake on commands until just before the tick; the
                    // listener's timeout is coarse, the final sleep is not.
                    const GUARD_NS: u64 = 1_000_000;
                    if now >= next_tick || rt.stopping() {
                        break;
                    }
                    if now + GUARD_NS >= next_tick {
                        // The last millisecond: poll, so the tick is on time
                        // and a command's arrival time is exact.
                        std::hint::spin_loop();
                        continue;
                    }
                    // Whole milliseconds only: the WaitSet rounds up.
                    let ms = (next_tick - GUARD_NS - now) / 1_000_000;
                    if ms == 0 {
                        std::hint::spin_loop();
                        continue;
                    }
                    wait(Duration::from_millis(ms));
                }
                ClockMode::Lockstep => {
                    let cmd_ok = cmd_guard.last_seq().is_some_and(|s| s >= k);
                    let dir_ok = !args.supervisor || directive_seq.is_some_and(|s| s >= k);
                    if (cmd_ok && dir_ok) || rt.stopping() {
                        break;
                    }
                    if now >= lockstep_deadline {
                        lockstep_misses += 1;
                        break;
                    }
                    wait(Duration::from_millis(1));
                }
            }
        }

        if rt.stopping() && newest_cmd.is_none_or(|c| c.header.seq != k) {
            // Stopped while frame k's command was still due: the run ends
            // before step k, which is not a missed deadline.
            rec.drop_last_frame();
            break;
        }
        // Apply the newest valid command for the step k -> k+1.
        let drive = match newest_cmd {
            Some(c)
                if k.saturating_sub(c.header.seq) < args.command_timeout_periods
                    && c.kind == COMMAND_DRIVE =>
            {
                for (i, v) in velocities.iter_mut().enumerate() {
                    *v = if i < c.n_robots as usize {
                        Vec2::new(c.velocity[i][0], c.velocity[i][1])
                    } else {
                        Vec2::zeros()
                    };
                }
                rec.command(&velocities, k - c.header.seq);
                Drive::Velocities(&velocities)
            }
            Some(c)
                if c.kind == COMMAND_BRAKE
                    && k.saturating_sub(c.header.seq) < args.command_timeout_periods =>
            {
                velocities.iter_mut().for_each(|v| *v = Vec2::zeros());
                rec.command(&velocities, k - c.header.seq);
                Drive::Brake
            }
            _ => {
                if seen_first_command {
                    rec.no_command();
                }
                Drive::Brake
            }
        };
        let late = seen_first_command && newest_cmd.is_none_or(|c| c.header.seq != k);
        if let (true, Some(p)) = (late, &probe) {
            if let Some(stall) = p.log.longest_overlapping(tick_ns, next_tick) {
                if stall.len_ns() >= period_ns / 4 {
                    let ms = stall.len_ns() as f64 / 1e6;
                    rec.late_in_machine_stall(ms);
                    eprintln!(
                        "sim-driver: t = {:.2} s: frame {k}'s command missed its period during a \
                         machine stall of {ms:.1} ms (CPU {})",
                        world.t, stall.cpu
                    );
                }
            }
        }
        world.drive(drive);
        world.advance();

        rt.stats.cycles += 1;
        rt.stats.deadline_misses = rec.summary.command_stale + lockstep_misses;
        rt.set_detail(rec.summary.command_stale, world.k);
        rt.poll_control_requests();
        rt.maybe_publish_health()?;

        if rec.summary.task_completed && completed_at.is_none() {
            completed_at = Some(world.t);
        }
        let lingered = completed_at.is_some_and(|c| world.t >= c + args.linger_s);
        if world.t >= duration || lingered || rt.stopping() {
            break;
        }
    }

    rec.finish(&world);
    if let Some(p) = &probe {
        let st = p.log.stats();
        rec.summary.machine_stalls = Some(MachineStalls {
            probe_period_ms: args.machine_probe_ms,
            cpus: p.cpus.len() as u32,
            count: st.count,
            max_ms: st.max_ms,
            total_ms: st.total_ms,
        });
    }
    rt.publish_health()?;
    if let Some(dir) = &args.stage.out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        std::fs::write(
            dir.join("world.json"),
            serde_json::to_vec_pretty(&rec.summary)?,
        )
        .context("writing world.json")?;
        let trace = serde_json::json!({
            "map": world.scenario.map,
            "appeared": world.appeared,
            "route": world.person.route(),
            "frames": rec.frames,
        });
        std::fs::write(dir.join("trace.json"), serde_json::to_vec(&trace)?)
            .context("writing trace.json")?;
        let mut lat = LatencySet::new(&[]);
        lat.items.push(std::mem::replace(
            &mut rec.e2e,
            tandem_pipeline::latency::Latency::new("e2e"),
        ));
        lat.items.push(std::mem::replace(
            &mut rec.solve,
            tandem_pipeline::latency::Latency::new("x"),
        ));
        write_stage_report(
            dir,
            "sim-driver",
            StageId::SimDriver,
            std::process::id(),
            0,
            &rt.stats,
            &lat,
        );
    }
    Ok(())
}

/// Starts the machine stall probe where it means something: a realtime run
/// whose stages run under `SCHED_FIFO`.
fn start_machine_probe(args: &Args) -> Option<StallProbe> {
    let st = &args.stage;
    if st.clock != ClockMode::Realtime || st.rt_priority == 0 || args.machine_probe_ms <= 0.0 {
        return None;
    }
    let period_ns = (args.machine_probe_ms.clamp(0.1, 1000.0) * 1e6) as u64;
    let priority = st.rt_priority.saturating_add(10).min(99);
    match StallProbe::start(priority, period_ns, 2_000_000) {
        Ok(p) => Some(p),
        Err(e) => {
            eprintln!("sim-driver: machine stall probe not started: {e}");
            None
        }
    }
}

/// Where a late command's time went: each stage's in/out stamp after the
/// frame's tick, in ms (`-` for a stage the sample did not pass).
fn late_breakdown(h: &Header, arrival_ns: u64) -> String {
    let ms = |ns: u64| {
        if ns == 0 {
            "-".to_string()
        } else {
            format!("{:.1}", ns.saturating_sub(h.t_origin_ns) as f64 / 1e6)
        }
    };
    let mut s = format!("{} ms after its tick;", ms(arrival_ns));
    for stage in [
        StageId::SimDriver,
        StageId::Perception,
        StageId::Prediction,
        StageId::Planner,
    ] {
        let st = h.stamp(stage);
        s.push_str(&format!(
            " {} in {} out {};",
            stage.name(),
            ms(st.in_ns),
            ms(st.out_ns)
        ));
    }
    s.push_str(&format!(" epoch {}, tick at {} ns", h.epoch, h.t_origin_ns));
    s
}

fn publish_frame(out: &Out<SensorFrame>, w: &World, k: u64, t_origin: u64) -> Result<(), IpcError> {
    out.publish(|f| {
        f.header = Header {
            seq: k,
            t_sim: w.t,
            t_origin_ns: t_origin,
            epoch: 0,
            publisher: StageId::SimDriver as u32,
            stamps: Default::default(),
        };
        f.header.stamps[StageId::SimDriver as usize] = Stamp {
            in_ns: t_origin,
            out_ns: monotonic_ns(),
        };
        f.n_robots = w.robots.len() as u32;
        f.n_ranges = w.robots.len() as u32;
        f._pad = 0;
        for (i, r) in w.robots.iter().enumerate() {
            f.robots[i] = RobotState {
                position: [r.position.x, r.position.y],
                velocity: [r.velocity.x, r.velocity.y],
            };
            f.ranges[i] = match w.last_ranges[i] {
                Some((range, _)) => UwbRange {
                    robot_id: i as u32,
                    valid: 1,
                    range_m: range,
                },
                None => UwbRange {
                    robot_id: i as u32,
                    valid: 0,
                    range_m: 0.0,
                },
            };
        }
        let mut n = 0;
        for (shape, v) in w.sensed() {
            if n >= MAX_OBSTACLES {
                break;
            }
            f.obstacles[n] = match shape {
                tandem_map::Shape::Disc { center, radius } => ObstacleMsg {
                    kind: OBSTACLE_DISC,
                    _pad: 0,
                    center: [center.x, center.y],
                    size: [*radius, 0.0],
                    angle: 0.0,
                    velocity: [v.x, v.y],
                },
                tandem_map::Shape::Box {
                    center,
                    half_extents,
                    angle,
                } => ObstacleMsg {
                    kind: OBSTACLE_BOX,
                    _pad: 0,
                    center: [center.x, center.y],
                    size: [half_extents.x, half_extents.y],
                    angle: *angle,
                    velocity: [v.x, v.y],
                },
                tandem_map::Shape::Polygon { .. } => continue,
            };
            n += 1;
        }
        f.n_obstacles = n as u32;
        let front = w.front();
        f.front = [front.x, front.y];
    })
}
