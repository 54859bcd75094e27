//! The planner stage: `Forecast` (+ the newest `SensorFrame` and
//! `Directive`) → `Command` and `PlannerStatus` (DESIGN section 5). Swap: a
//! replacement solves on live input during shadow mode, so its warm start
//! is current at takeover; the rate term uses the robots' measured
//! velocities as `u_{-1}`, so the commanded trajectory continues without a
//! jump.

use std::time::{Duration, Instant};
use tandem_map::{Footprint, Map};
use tandem_pipeline::*;
use tandem_planner::{rigid, Deadline, Mode, Obstacle, PlanInput, PlanOutput, Planner, Vec2};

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

/// The planner's inputs from one frame's samples: the team's state and the
/// sensed obstacles of the newest `SensorFrame`, and the mode of the newest
/// `Directive`; and the frame's commands from the plan. The planner plans
/// the two ends of the footprint core's axis (`tandem_map::Footprint`): a
/// bar's first and last robot, a table's long axis (the points are found
/// from robot 0 and robot N−1 and the team's layout,
/// `planner.team_layout_m`); every robot gets its body point's velocity
/// (`tandem_planner::rigid`). The stage process and the solver bench's
/// replay of recordings (`tandem-bench solver --recordings`) both go
/// through here, so the bench solves exactly what the product solved.
pub struct PlanFrame {
    mode: Mode,
    mode_code: u32,
    directive_id: u64,
    footprint: Footprint,
    v_max: f64,
    /// The frame's robots.
    n: usize,
    /// The planned points' state.
    positions: [Vec2; 2],
    velocities: [Vec2; 2],
    /// Each robot's body coordinates against the planned points.
    coords: [[f64; 2]; MAX_ROBOTS],
    obstacles: Vec<Obstacle>,
}

impl PlanFrame {
    /// For the team of the planner configuration `cfg` (its footprint and
    /// speed limit).
    pub fn new(cfg: &tandem_planner::Config) -> Self {
        Self {
            mode: Mode::Follow,
            mode_code: MODE_FOLLOW,
            directive_id: 0,
            footprint: cfg.footprint(),
            v_max: cfg.v_max_mps,
            n: 0,
            positions: [Vec2::zeros(); 2],
            velocities: [Vec2::zeros(); 2],
            coords: [[0.0; 2]; MAX_ROBOTS],
            obstacles: Vec::with_capacity(MAX_OBSTACLES),
        }
    }

    /// Takes the mode of a directive (its path is copied only when the
    /// directive or the mode changed).
    pub fn directive(&mut self, d: &Directive) {
        if d.id != self.directive_id || d.mode != self.mode_code {
            self.directive_id = d.id;
            self.mode_code = d.mode;
            self.mode = mode_of(d);
        }
    }

    /// The robots a frame carries (1 to `MAX_ROBOTS`).
    pub fn n_robots(f: &SensorFrame) -> usize {
        (f.n_robots as usize).clamp(1, MAX_ROBOTS)
    }

    /// The robots the planner plans for a frame: its control robots.
    pub fn planned_robots(f: &SensorFrame) -> usize {
        rigid::control_robots(Self::n_robots(f))
    }

    /// The last input's frame's commands from the plan's first step `u0`
    /// (one velocity per planned point) into `velocity`. A table's corner
    /// robots move faster than its axis ends while it turns: when one
    /// would exceed the speed limit the whole rigid motion is scaled down
    /// to it (still rigid, the same path, slower). A bar's robots move at
    /// convex combinations of its ends' velocities and never need this.
    pub fn commands(&self, u0: &[Vec2], velocity: &mut [[f64; 2]; MAX_ROBOTS]) {
        let n = self.n.min(MAX_ROBOTS);
        if n == 0 || u0.is_empty() {
            return;
        }
        let (ua, ub) = (u0[0], u0[u0.len() - 1]);
        let ends = self.footprint.ends_are_robots();
        let mut fastest: f64 = 0.0;
        for (i, v) in velocity.iter_mut().enumerate().take(n) {
            let u = match i {
                0 if ends => ua,
                i if ends && i == n - 1 => ub,
                _ => rigid::point_velocity(self.coords[i], ua, ub),
            };
            fastest = fastest.max(u.norm());
            *v = [u.x, u.y];
        }
        if !ends && fastest > self.v_max {
            let scale = self.v_max / fastest;
            for v in velocity.iter_mut().take(n) {
                *v = [v[0] * scale, v[1] * scale];
            }
        }
    }

    /// This cycle's input from frame `f` and `forecast`; `None` while the
    /// forecast has no particles yet (the team stands still).
    pub fn input<'a>(
        &'a mut self,
        f: &SensorFrame,
        forecast: &'a Forecast,
        map: &'a Map,
        deadline: Option<Deadline>,
    ) -> Option<PlanInput<'a>> {
        let n = Self::n_robots(f);
        let position = |i: usize| Vec2::new(f.robots[i].position[0], f.robots[i].position[1]);
        let velocity = |i: usize| Vec2::new(f.robots[i].velocity[0], f.robots[i].velocity[1]);
        self.n = n;
        let planned = rigid::control_robots(n);
        let (a, b) = self.footprint.axis(position(0), position(n - 1));
        let (va, vb) = self.footprint.axis_velocity(velocity(0), velocity(n - 1));
        self.positions = [a, b];
        self.velocities = [va, vb];
        for (i, c) in self.coords.iter_mut().enumerate().take(n) {
            *c = rigid::body_coordinates(a, b, position(i));
        }
        self.obstacles.clear();
        self.obstacles.extend(
            f.obstacles
                .iter()
                .take((f.n_obstacles as usize).min(MAX_OBSTACLES))
                .map(obstacle_of),
        );
        let (m, h) = (forecast.m as usize, forecast.h as usize);
        if m == 0 || h == 0 {
            return None;
        }
        Some(PlanInput {
            t_sim: forecast.header.t_sim,
            positions: &self.positions[..planned],
            velocities: &self.velocities[..planned],
            u_prev: &self.velocities[..planned],
            tube: &forecast.particles[..m * h],
            m,
            mean: &forecast.mean[..h],
            human_position: Vec2::new(forecast.human_position[0], forecast.human_position[1]),
            human_velocity: Vec2::new(forecast.human_velocity[0], forecast.human_velocity[1]),
            obstacles: &self.obstacles,
            map,
            mode: &self.mode,
            deadline,
        })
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
        tracing::warn!(
            t_sim,
            "t = {t_sim:.2} s, failed solve {st:?} written to {}",
            path.display()
        );
        if let Err(e) =
            std::fs::create_dir_all(dir).and_then(|_| std::fs::write(&path, inst.to_json()))
        {
            tracing::error!("cannot write {}: {e}", path.display());
        }
    }
}

/// When the planner answers in realtime: its budget for iterating and the
/// point after the frame's tick from which it starts no QP.
#[derive(Clone, Copy, Debug)]
pub struct Timing {
    /// `None` in lockstep (runs are reproducible: iteration caps only).
    pub realtime: Option<RealtimeTiming>,
}

#[derive(Clone, Copy, Debug)]
pub struct RealtimeTiming {
    pub budget: Duration,
    pub answer_after_tick_ns: u64,
}

impl Timing {
    pub fn of(args: &StageArgs) -> Self {
        // The command is due one period after the frame's tick. From 0.7
        // period after the tick on, the planner starts no QP and gives
        // Clarabel only the time left (then it keeps a feasible warm start
        // or brakes: the failure path), so its own compute, including a late
        // start behind slow stages, leaves the command about 5 ms of the
        // period.
        let realtime = (args.clock == ClockMode::Realtime).then(|| RealtimeTiming {
            budget: args.period().mul_f64(args.budget_periods),
            answer_after_tick_ns: (args.period().as_nanos() as f64 * 0.7) as u64,
        });
        Self { realtime }
    }
}

pub struct PlannerStage {
    cfg: tandem_planner::Config,
    map: Map,
    timing: Timing,
    frames: In<SensorFrame>,
    directives: In<Directive>,
    cmd_out: Out<Command>,
    status_out: Out<PlannerStatus>,
    frame_guard: SeqGuard,
    directive_guard: SeqGuard,
    frame: Option<SensorFrame>,
    plan_frame: PlanFrame,
    planner: Option<(usize, Planner)>,
    dump: FailureDump,
}

/// One cycle's result: the robots planned for, whether a plan came out
/// (else brake), when the cycle started and whether the forecast had
/// particles (no plan from a forecast with particles is a failure).
pub struct Planned {
    n: usize,
    planned: bool,
    t0: Instant,
    had_particles: bool,
}

impl PlannerStage {
    pub fn new(
        cfg: tandem_planner::Config,
        map: Map,
        timing: Timing,
        node: &StageNode,
    ) -> anyhow::Result<Self> {
        let plan_frame = PlanFrame::new(&cfg);
        Ok(Self {
            cfg,
            map,
            timing,
            frames: In::<SensorFrame>::new(node)?,
            directives: In::<Directive>::new(node)?,
            cmd_out: Out::<Command>::new(node)?,
            status_out: Out::<PlannerStatus>::new(node)?,
            frame_guard: SeqGuard::default(),
            directive_guard: SeqGuard::default(),
            frame: None,
            plan_frame,
            planner: None,
            dump: FailureDump::from_env(),
        })
    }

    /// The newest frame and directive, if new ones came.
    fn read_side_inputs(&mut self) {
        if let Ok((Some(f), _)) = self.frames.newest(&mut self.frame_guard) {
            self.frame = Some(*f.payload());
        }
        if let Ok((Some(d), _)) = self.directives.newest(&mut self.directive_guard) {
            self.plan_frame.directive(d.payload());
        }
    }

    /// A planner sized for `n` robots (rebuilt when the team size changes).
    fn ensure_planner(&mut self, n: usize) -> bool {
        if self.planner.as_ref().is_none_or(|(pn, _)| *pn != n) {
            match Planner::new(self.cfg.clone(), n, self.cfg.horizon) {
                Ok(p) => self.planner = Some((n, p)),
                Err(e) => {
                    tracing::error!(robots = n, "cannot plan for {n} robots: {e}");
                    return false;
                }
            }
        }
        self.planner.is_some()
    }

    fn output(&self) -> Option<&PlanOutput> {
        self.planner.as_ref().map(|(_, p)| p.output())
    }
}

impl Stage for PlannerStage {
    type Input = Forecast;
    type Output = Planned;
    const NAME: &'static str = "planner";

    fn process(&mut self, cycle: &mut Cycle<'_>, forecast: &Forecast) -> Option<Planned> {
        self.read_side_inputs();
        let f = self.frame.as_ref()?;
        let n = PlanFrame::n_robots(f);
        if !self.ensure_planner(PlanFrame::planned_robots(f)) {
            return None;
        }
        let f = self.frame.as_ref()?;
        let (m, h) = (forecast.m as usize, forecast.h as usize);
        let (_, planner) = self.planner.as_mut()?;
        let clock = planner.clock();
        let t0 = clock.now();
        let deadline = self.timing.realtime.map(|rt| {
            let due_ns = forecast.header.t_origin_ns + rt.answer_after_tick_ns;
            let answer_by = t0 + Duration::from_nanos(due_ns.saturating_sub(monotonic_ns()));
            Deadline::new((t0 + rt.budget).min(answer_by), answer_by, clock)
        });
        // No forecast yet: stand still.
        let planned = match self.plan_frame.input(f, forecast, &self.map, deadline) {
            None => false,
            Some(input) => match planner.plan(&input) {
                Ok(out) => {
                    if out.status.failed() {
                        self.dump.failed(
                            planner,
                            &forecast.particles[..m * h],
                            m,
                            forecast.header.t_sim,
                        );
                    }
                    true
                }
                Err(e) => {
                    tracing::warn!(
                        t_sim = forecast.header.t_sim,
                        "rejected input at t = {:.2}: {e}",
                        forecast.header.t_sim
                    );
                    cycle.reject();
                    false
                }
            },
        };
        Some(Planned {
            n,
            planned,
            t0,
            had_particles: m > 0,
        })
    }

    fn publish(
        &mut self,
        cycle: &mut Cycle<'_>,
        forecast: &Forecast,
        p: Planned,
    ) -> Result<(), IpcError> {
        let header = cycle.stamp_out(&forecast.header);
        let n = p.n;
        let planned = if p.planned { self.output() } else { None };
        let plan_frame = &self.plan_frame;
        let r1 = self.cmd_out.publish(|c| {
            c.header = header;
            c.n_robots = n as u32;
            c.velocity = [[0.0; 2]; MAX_ROBOTS];
            match planned {
                Some(out) if out.status.drivable() => {
                    c.kind = COMMAND_DRIVE;
                    plan_frame.commands(&out.u0, &mut c.velocity);
                }
                _ => c.kind = COMMAND_BRAKE,
            }
        });
        let (mode_code, directive_id) = (self.plan_frame.mode_code, self.plan_frame.directive_id);
        let r2 = self.status_out.publish(|s| {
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
                    s.failure = p.had_particles as u32;
                    s.solve_us = p.t0.elapsed().as_secs_f64() * 1e6;
                }
            }
        });
        if let Err(e) = &r1 {
            tracing::warn!("publishing the status: {e}");
        }
        r2
    }
}
