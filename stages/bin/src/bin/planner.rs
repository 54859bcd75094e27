//! planner stage: `Forecast` (+ the newest `SensorFrame` and `Directive`)
//! → `Command` and `PlannerStatus` (DESIGN section 5). With `--baseline`
//! it runs the deterministic MPC. Swap: a replacement solves on live input
//! during shadow mode, so its warm start is current at takeover; the rate
//! term uses the robots' measured velocities as `u_{-1}`, so the commanded
//! trajectory continues without a jump.

use anyhow::Result;
use clap::Parser;
use std::time::{Duration, Instant};
use tandem_pipeline::*;
use tandem_planner::{Controller, Deadline, Mode, Obstacle, PlanInput, Planner, Vec2};
use tandem_stages::StageFiles;

#[derive(Parser, Debug)]
#[command(about = "tandem planner stage: stochastic MPC (or the baseline MPC)")]
struct Args {
    #[command(flatten)]
    stage: StageArgs,
    #[command(flatten)]
    files: StageFiles,
    /// Run the deterministic baseline MPC.
    #[arg(long)]
    baseline: bool,
}

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("planner: {e:#}");
        std::process::exit(1);
    }
}

fn obstacle_of(o: &ObstacleMsg) -> Obstacle {
    let center = Vec2::new(o.center[0], o.center[1]);
    let velocity = Vec2::new(o.velocity[0], o.velocity[1]);
    if o.kind == OBSTACLE_BOX {
        Obstacle::Box {
            center,
            half_extents: Vec2::new(o.size[0], o.size[1]),
            angle: o.angle,
            velocity,
        }
    } else {
        Obstacle::Disc {
            center,
            radius: o.size[0],
            velocity,
        }
    }
}

fn mode_of(d: &Directive) -> Mode {
    let n = (d.n_path as usize).min(MAX_PATH);
    let path = || {
        d.path[..n]
            .iter()
            .map(|p| Vec2::new(p[0], p[1]))
            .collect::<Vec<_>>()
    };
    match d.mode {
        MODE_WAIT => Mode::Wait {
            target: Vec2::new(d.target[0], d.target[1]),
        },
        MODE_TRACK if n >= 2 => Mode::Track { path: path() },
        MODE_LEAD if n >= 2 => Mode::Lead { path: path() },
        _ => Mode::Follow,
    }
}

/// With `TANDEM_PLANNER_DUMP=DIR` in the environment, the first
/// `DUMP_MAX` failed solves are written to `DIR/failed-<t_sim>.json` as
/// planner instances (`tandem-bench solver --instances` and
/// `Planner::solve_instance` replay them). Off by default; allocates only
/// when it writes.
struct FailureDump {
    dir: Option<std::path::PathBuf>,
    written: usize,
}

const DUMP_MAX: usize = 20;

impl FailureDump {
    fn from_env() -> Self {
        Self {
            dir: std::env::var_os("TANDEM_PLANNER_DUMP").map(Into::into),
            written: 0,
        }
    }

    fn failed(&mut self, planner: &Planner, tube: &[[f32; 2]], m: usize, t_sim: f64) {
        let Some(dir) = &self.dir else { return };
        if self.written >= DUMP_MAX {
            return;
        }
        self.written += 1;
        let path = dir.join(format!("failed-{t_sim:.2}.json"));
        let inst = planner.export_instance(tube, m);
        let st = planner.output().status;
        eprintln!(
            "planner: t = {t_sim:.2} s, failed solve {st:?} written to {}",
            path.display()
        );
        if let Err(e) =
            std::fs::create_dir_all(dir).and_then(|_| std::fs::write(&path, inst.to_json()))
        {
            eprintln!("planner: cannot write {}: {e}", path.display());
        }
    }
}

fn run(args: Args) -> Result<()> {
    let mut cfg = args.files.load_config()?;
    if args.baseline {
        cfg.planner.controller = Controller::Baseline;
    }
    let map = args.files.load_map()?;
    let horizon = cfg.planner.horizon;
    let budget = args.stage.period().mul_f64(args.stage.budget_periods);
    // The command is due one period after the frame's tick. From 0.7
    // period after the tick on, the planner starts no QP and gives Clarabel
    // only the time left (then it keeps a feasible warm start or brakes:
    // the failure path), so its own compute, including a late start behind
    // slow stages, leaves the command about 5 ms of the period.
    let answer_after_tick_ns = (args.stage.period().as_nanos() as f64 * 0.7) as u64;
    let realtime = args.stage.clock == ClockMode::Realtime;
    let mut rt = Runtime::new(StageId::Planner, args.stage)?;
    let input = In::<Forecast>::new(&rt.node)?;
    let frames = In::<SensorFrame>::new(&rt.node)?;
    let directives = In::<Directive>::new(&rt.node)?;
    let cmd_out = Out::<Command>::new(&rt.node)?;
    let status_out = Out::<PlannerStatus>::new(&rt.node)?;

    let mut frame_guard = SeqGuard::default();
    let mut directive_guard = SeqGuard::default();
    let mut frame: Option<SensorFrame> = None;
    let mut mode = Mode::Follow;
    let mut mode_code = MODE_FOLLOW;
    let mut directive_id = 0u64;
    let mut planner: Option<(usize, Planner)> = None;
    let mut positions = [Vec2::zeros(); MAX_ROBOTS];
    let mut velocities = [Vec2::zeros(); MAX_ROBOTS];
    let mut obstacles: Vec<Obstacle> = Vec::with_capacity(MAX_OBSTACLES);

    let mut dump = FailureDump::from_env();

    rt.run(&input, |cycle, event| {
        let Event::Input(forecast) = event else {
            return;
        };
        if let Ok((Some(f), _)) = frames.newest(&mut frame_guard) {
            frame = Some(*f.payload());
        }
        if let Ok((Some(d), _)) = directives.newest(&mut directive_guard) {
            let d = d.payload();
            if d.id != directive_id || d.mode != mode_code {
                directive_id = d.id;
                mode_code = d.mode;
                mode = mode_of(d);
            }
        }
        let Some(f) = frame.as_ref() else { return };
        let n = (f.n_robots as usize).clamp(1, MAX_ROBOTS);
        if planner.as_ref().is_none_or(|(pn, _)| *pn != n) {
            match Planner::new(cfg.planner.clone(), n, horizon) {
                Ok(p) => planner = Some((n, p)),
                Err(e) => {
                    eprintln!("planner: cannot plan for {n} robots: {e}");
                    return;
                }
            }
        }
        let Some((_, planner)) = planner.as_mut() else {
            return;
        };
        for i in 0..n {
            positions[i] = Vec2::new(f.robots[i].position[0], f.robots[i].position[1]);
            velocities[i] = Vec2::new(f.robots[i].velocity[0], f.robots[i].velocity[1]);
        }
        obstacles.clear();
        obstacles.extend(
            f.obstacles
                .iter()
                .take((f.n_obstacles as usize).min(MAX_OBSTACLES))
                .map(obstacle_of),
        );
        let (m, h) = (forecast.m as usize, forecast.h as usize);
        let t0 = Instant::now();
        let planned = if m == 0 || h == 0 {
            None // no forecast yet: stand still
        } else {
            let input = PlanInput {
                t_sim: forecast.header.t_sim,
                positions: &positions[..n],
                velocities: &velocities[..n],
                u_prev: &velocities[..n],
                tube: &forecast.particles[..m * h],
                m,
                mean: &forecast.mean[..h],
                human_position: Vec2::new(forecast.human_position[0], forecast.human_position[1]),
                human_velocity: Vec2::new(forecast.human_velocity[0], forecast.human_velocity[1]),
                obstacles: &obstacles,
                map: &map,
                mode: &mode,
                // Lockstep runs are reproducible: iteration caps only.
                deadline: realtime.then(|| {
                    let due_ns = forecast.header.t_origin_ns + answer_after_tick_ns;
                    let answer_by =
                        t0 + Duration::from_nanos(due_ns.saturating_sub(monotonic_ns()));
                    Deadline {
                        iterate_until: (t0 + budget).min(answer_by),
                        answer_by,
                    }
                }),
            };
            match planner.plan(&input) {
                Ok(out) => {
                    if out.status.failed() {
                        dump.failed(
                            planner,
                            &forecast.particles[..m * h],
                            m,
                            forecast.header.t_sim,
                        );
                    }
                    Some(planner.output())
                }
                Err(e) => {
                    eprintln!(
                        "planner: rejected input at t = {:.2}: {e}",
                        forecast.header.t_sim
                    );
                    cycle.reject();
                    None
                }
            }
        };
        let header = cycle.stamp_out(&forecast.header);
        if !cycle.active() {
            return;
        }
        let r1 = cmd_out.publish(|c| {
            c.header = header;
            c.n_robots = n as u32;
            c.velocity = [[0.0; 2]; MAX_ROBOTS];
            match planned {
                Some(out) if out.status.drivable() => {
                    c.kind = COMMAND_DRIVE;
                    for (i, u) in out.u0.iter().enumerate().take(n) {
                        c.velocity[i] = [u.x, u.y];
                    }
                }
                _ => c.kind = COMMAND_BRAKE,
            }
        });
        let r2 = status_out.publish(|s| {
            *s = PlannerStatus {
                header,
                mode: mode_code,
                directive_id,
                ..PlannerStatus::default()
            };
            match planned {
                Some(out) => {
                    let st = &out.status;
                    s.cost_total = st.cost.total;
                    s.cost_effort = st.cost.effort;
                    s.cost_rate = st.cost.rate;
                    s.cost_tracking = st.cost.tracking;
                    s.cost_formation = st.cost.formation;
                    s.cost_risk = st.cost.risk;
                    s.sqp_iterations = st.sqp_iterations;
                    s.qp_iterations = st.qp_iterations;
                    s.fallback = st.fallback_used as u32;
                    s.failure = if st.recovery { 2 } else { st.failed() as u32 };
                    s.converged = st.converged as u32;
                    s.solve_us = st.solve_us as f64;
                    let com0 = out.com.first().copied().unwrap_or_else(Vec2::zeros);
                    let ref0 = out.reference.first().copied().unwrap_or(com0);
                    s.tracking_error = (com0 - ref0).norm();
                }
                None => {
                    s.failure = (m > 0) as u32;
                    s.solve_us = t0.elapsed().as_secs_f64() * 1e6;
                }
            }
        });
        for r in [r1, r2] {
            if let Err(e) = r {
                eprintln!("planner: {e}");
            }
        }
    })?;
    Ok(())
}
