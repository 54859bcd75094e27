//! The planner: stochastic MPC of DESIGN section 5 (paper 2.3) and the
//! deterministic baseline, solved by a custom SQP: a banded interior point
//! (faer's dense and sparse Cholesky are measured alternatives, README),
//! with Clarabel as the fallback.
//!
//! Files, split like Clarabel's solver:
//! - `config`: the [`Config`] (README table);
//! - `problem`: OCP data, obstacles, the borrowed particle [`Tube`];
//! - `smd`: signed minimum distance footprint–obstacle (eq. 8) with
//!   gradients (a bar's capsule, a table's rounded rectangle);
//! - `linearisation`: cost terms, gradient and Gauss–Newton Hessian,
//!   constraint rows, constraint curvature, condensing (`linearisation/`);
//! - `qp`: the project's primal-dual interior-point QP solver, its loop
//!   over a KKT operator, band Cholesky and structured operators (`qp/`);
//! - `line_search`: l1 merit backtracking;
//! - `sqp`: the iteration loop, KKT test, budgets;
//! - `fallback`: Clarabel on the sparse subproblem;
//! - `recovery`: braking, back-off and escape plans for a rejected plan;
//! - `status`: what a solve reports;
//! - `reference`: modes (follow, wait, track, lead) and `p_ref`;
//! - `instance`: JSON instances.

// Numeric kernels index several arrays with one loop variable; iterator
// chains would hide the math.
#![allow(clippy::needless_range_loop)]

pub mod config;
pub mod fallback;
pub mod instance;
pub mod line_search;
pub mod linearisation;
pub mod problem;
pub mod qp;
pub mod recovery;
pub mod reference;
pub mod rigid;
pub mod smd;
pub mod sqp;
pub mod status;
pub mod synthetic;

pub use config::{Config, ConfigError, Controller, Tolerances, Weights};
pub use instance::{Instance, InstanceError, InstanceSolution, InstanceWeights};
pub use problem::{Obstacle, Tube};
pub use reference::Mode;
pub use status::{CostTerms, Failure, QpBackend, SolveStatus};

use linearisation::com_of;
use problem::{integrate, var, wall_boxes, CostWeights, Problem};
use recovery::{back_off_plan, braking_plan, escape_plan};
use reference::{fill_reference, unit_or, ReferenceInput};
use serde::{Deserialize, Serialize};
pub use sqp::Deadline;
use sqp::{Sqp, SqpSettings};
use tandem_map::footprint::{closest_on_core, point_velocity};
pub use tandem_map::{Clock, Map, Vec2};

/// Obstacles (input + map shapes + 4 walls) the planner holds without
/// reallocating; more are accepted but grow the buffers once.
pub const OBSTACLE_CAPACITY: usize = 64;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PlanError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("{what}: got {got}, expected {expected}")]
    Dimension {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("{0} holds a non-finite value")]
    NotFinite(&'static str),
    #[error(transparent)]
    Instance(#[from] InstanceError),
    #[error("kkt_factor {0:?}: faer's symbolic analysis of the KKT band failed")]
    KktFactor(crate::qp::KktFactor),
}

/// One planning cycle's input; everything is borrowed.
#[derive(Clone, Copy, Debug)]
pub struct PlanInput<'a> {
    /// Sim time of the sensor frame, seconds (drives the warm-start shift).
    pub t_sim: f64,
    /// Robot centres now.
    pub positions: &'a [Vec2],
    /// Measured robot velocities (cold-start guess).
    pub velocities: &'a [Vec2],
    /// Last applied command `u_{−1}`, one per robot.
    pub u_prev: &'a [Vec2],
    /// Forecast particles, `tube[k*m + i]` = particle i at step k+1.
    pub tube: &'a [[f32; 2]],
    pub m: usize,
    /// Forecast mean per step (H entries); empty: computed from the tube.
    pub mean: &'a [[f32; 2]],
    pub human_position: Vec2,
    pub human_velocity: Vec2,
    /// Sensed obstacles (moving ones with their velocity).
    pub obstacles: &'a [Obstacle],
    /// Static map: its shapes and walls are obstacles too.
    pub map: &'a Map,
    /// Ignored by the baseline controller.
    pub mode: &'a Mode,
    /// Optional wall-clock budget; `None` = iteration caps only.
    pub deadline: Option<Deadline>,
}

/// The plan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanOutput {
    /// First step's velocity per robot: the command to apply.
    pub u0: Vec<Vec2>,
    /// Whole plan, `u[k*N + i]`.
    pub u: Vec<Vec2>,
    /// Predicted formation centre at steps 1..=H.
    pub com: Vec<Vec2>,
    /// The reference `p_ref(1..H)` used.
    pub reference: Vec<Vec2>,
    pub status: SolveStatus,
}

/// A plan handed to a replacement planner process (`tandem swap`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WarmStart {
    pub t_sim: f64,
    pub n_robots: usize,
    pub horizon: usize,
    /// `u[k*N + i]`.
    pub u: Vec<[f64; 2]>,
}

/// Result of solving an [`Instance`].
#[derive(Clone, Debug, PartialEq)]
pub struct InstanceResult {
    pub solution: InstanceSolution,
    pub status: SolveStatus,
}

/// The planner: owns every buffer; `plan` allocates nothing once warm
/// (unless more than [`OBSTACLE_CAPACITY`] obstacles arrive).
pub struct Planner {
    cfg: Config,
    n_robots: usize,
    horizon: usize,
    problem: Problem,
    sqp: Sqp,
    output: PlanOutput,
    prediction: Vec<Vec2>,
    warm: Vec<Vec2>,
    warm_t: Option<f64>,
    instance_tube: Vec<[f32; 2]>,
    /// The SQP's rejected plan while it is compared with braking.
    rejected: Vec<f64>,
    /// The escape manoeuvre, likewise.
    escape: Vec<f64>,
    /// The braking plan in the SQP layout, likewise.
    braking: Vec<f64>,
    /// This cycle's shifted warm start (the previous plan) and whether
    /// there is one.
    tail: Vec<f64>,
    have_tail: bool,
    /// Indices in `problem.obstacles` of this cycle's person discs
    /// (keep-out, give-way).
    person_obstacles: Vec<usize>,
    /// This cycle's give-way back-off velocity (`PersonNearby::back_off`)
    /// when a person walks at the team within give-way range: the plan
    /// the retry starts from and the failure path drives instead of
    /// braking.
    back_off: Option<Vec2>,
    /// The person is walking through the team (`PersonNearby::walking_through`):
    /// a failed solve steps aside along the bar (`back_off`) instead of
    /// taking the recovery with the least violation, whose escape runs
    /// along the person's path and so into them once they are across.
    walk_through: bool,
    /// The clock the solve time (`status.solve_us`) is read on: the
    /// process's monotonic clock unless a caller injects another
    /// (`with_clock`). A deadline carries its own.
    clock: Clock,
}

/// Obstacles closer than this to the footprint push the escape manoeuvre
/// (`recovery::escape_plan`), metres: about the distance covered at
/// `v_max` in half the horizon, so a disc closing at 0.4 m/s is fled from
/// before it arrives while obstacles across a corridor barely count.
const ESCAPE_BAND_M: f64 = 0.5;

/// The plans weighed against braking when the solvers fail.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Recovery {
    Brake,
    /// The SQP's last (infeasible) iterate.
    Rejected,
    /// The previous cycle's plan, shifted: it was feasible when made and
    /// already holds whatever braking it needed.
    Tail,
    /// `recovery::escape_plan`.
    Escape,
}

/// `v` (sum, largest violation) beats `best`: clearly shallower at its
/// worst step, or as deep at worst with at most `RECOVERY_RATIO` of the
/// total.
fn better_recovery(v: (f64, f64), best: (f64, f64)) -> bool {
    v.1 < best.1 - 1e-3 || (v.1 <= best.1 + 1e-4 && v.0 <= RECOVERY_RATIO * best.0)
}

/// When the solvers fail, a plan other than braking is driven only when
/// braking itself violates the constraints by more than this in total
/// (metres summed over steps and pairs)...
const RECOVERY_MIN_VIOLATION: f64 = 1e-3;
/// ...and another plan (`Recovery`) beats braking by `better_recovery`,
/// with this fraction. A boxed-in formation, where nothing does much
/// better than braking, still brakes.
const RECOVERY_RATIO: f64 = 0.5;

/// DESIGN section 5, give way: within `R_total` of the person the team
/// never moves towards them. A disc at the person's estimate, moving as
/// they approach (or following them as they walk away), keeps the footprint's axis (the segment between the end robots)
/// at least `min(R_total, d_now − braking)` from them at every step:
/// `d_now` is the axis's distance now, `braking` how much the gap still
/// closes while the team brakes at the polygon's acceleration limit from
/// its current velocity towards the person until it backs off as fast as
/// the person approaches (so the plan that does that is feasible). A team
/// approaching a standing person stops at `R_total`; one already nearer
/// holds or backs off; a person walking at the team is given way to from
/// the moment braking needs it, not once they are near. The disc's speed
/// towards the team is capped at `APPROACH_CAP` of the team's own (a
/// person faster than the team cannot be outrun; the hard keep-out then
/// bounds how close they come, see `relax_person_discs`).
/// `person_keepout_m` (moving with the person's uncapped velocity) bounds
/// how close a person walking at the team comes.
pub fn give_way_disc(
    cfg: &Config,
    positions: &[Vec2],
    u_prev: &[Vec2],
    person: Vec2,
    person_velocity: Vec2,
) -> Option<Obstacle> {
    let near = PersonNearby::of(cfg, positions, u_prev, person, person_velocity)?;
    if near.d_now - near.braking > cfg.r_total_m + GIVE_WAY_RANGE_M {
        return None;
    }
    let radius = near.hold_axis().min(cfg.r_total_m) - cfg.robot_radius_m - cfg.obstacle_margin_m;
    (radius > 0.0).then_some(Obstacle::Disc {
        center: person,
        radius,
        velocity: near.disc_velocity,
    })
}

/// A person walking at the team moves the give-way disc towards it at most
/// this fraction of the team's own top speed (`v_max · cos(π/S)`), so the
/// plan that backs off keeps some margin over the disc.
const APPROACH_CAP: f64 = 0.9;

/// The footprint's closest point to the person and how it moves, for the
/// give-way disc and the relaxation of the person's discs.
struct PersonNearby {
    /// Unit vector from the footprint's axis to the person.
    towards: Vec2,
    /// Distance from the axis to the person now, m.
    d_now: f64,
    /// Where the closest point lies on the axis (0 first robot, 1 last).
    tau: f64,
    /// Unit vector along the axis, first robot to last.
    axis: Vec2,
    /// The person's speed towards the axis (0 when receding), and the most
    /// the team backs off at (`APPROACH_CAP` of its top speed), m/s.
    approach: f64,
    approach_cap: f64,
    /// The give-way disc's velocity: the person's approach towards the
    /// footprint (capped at `APPROACH_CAP` of the team's top speed) when
    /// they approach, their velocity when they walk away, m/s.
    disc_velocity: Vec2,
    /// Distance by which the gap still closes while that point brakes at
    /// the polygon's acceleration limit until it backs off at the person's
    /// (capped) approach speed, m.
    braking: f64,
}

impl PersonNearby {
    /// `None` when the keep-out is off, the sizes disagree, or the person
    /// stands on the axis (no direction).
    fn of(
        cfg: &Config,
        positions: &[Vec2],
        u_prev: &[Vec2],
        person: Vec2,
        person_velocity: Vec2,
    ) -> Option<Self> {
        let n = positions.len();
        if cfg.person_keepout_m <= 0.0 || n == 0 || u_prev.len() != n {
            return None;
        }
        let (a, b) = (positions[0], positions[n - 1]);
        let half_depth = cfg.half_depth();
        let (coords, q, v_q) = if half_depth == 0.0 {
            let (tau, q) = smd::closest_on_segment(a, b, person);
            ([tau, 0.0], q, u_prev[0] * (1.0 - tau) + u_prev[n - 1] * tau)
        } else {
            let (coords, q) = closest_on_core(a, b, half_depth, person);
            (coords, q, point_velocity(coords, u_prev[0], u_prev[n - 1]))
        };
        let tau = coords[0];
        let d_now = (person - q).norm();
        if d_now < 1e-9 {
            return None;
        }
        let towards = (person - q) / d_now;
        let axis = unit_or(b - a, Vec2::new(-towards.y, towards.x));
        let v_towards = v_q.dot(&towards);
        let inscribed = (std::f64::consts::PI / cfg.polygon_sides.max(3) as f64).cos();
        let approach = (-person_velocity.dot(&towards)).max(0.0);
        let approach_cap = APPROACH_CAP * cfg.v_max_mps * inscribed;
        // Approaching: only the approach, so that backing off along
        // `towards` keeps the disc exactly (the footprint's closest point
        // stays the same point); the keep-out disc carries the person's
        // full velocity. Receding: the disc follows them.
        let disc_velocity = if approach > 0.0 {
            towards * -approach.min(approach_cap)
        } else {
            person_velocity
        };
        // The gap closes at v_towards + approach; braking lowers v_towards
        // by dv a step until it equals −approach.
        let dv = cfg.a_max_mps2 * cfg.dt_s * inscribed;
        let mut braking = 0.0;
        let mut closing = v_towards.max(0.0) + approach.min(approach_cap);
        while closing > 0.0 {
            closing -= dv;
            braking += closing.max(0.0) * cfg.dt_s;
        }
        Some(Self {
            towards,
            d_now,
            tau,
            axis,
            approach,
            approach_cap,
            disc_velocity,
            braking,
        })
    }

    /// Within give-way range of a person walking at the team: the velocity
    /// that backs the footprint off as fast as they approach (capped as
    /// the disc is), for the plan that `braking` assumes.
    fn back_off(&self, cfg: &Config) -> Option<Vec2> {
        let approach = -self.disc_velocity.dot(&self.towards);
        if !(approach > 0.0 && self.d_now - self.braking <= cfg.r_total_m + GIVE_WAY_RANGE_M) {
            return None;
        }
        // The person's centre within a robot radius of the axis: they are
        // walking through the team, which side of the axis they are on is
        // within the estimate's error, and backing off along `towards`
        // drives into them once they are across. Step along the axis
        // instead, towards the end farther from them, so that they pass
        // the nearer end: perpendicular to `towards` on either side.
        if self.walking_through(cfg) {
            let away = if self.tau >= 0.5 {
                -self.axis
            } else {
                self.axis
            };
            return Some(away * approach);
        }
        Some(self.towards * -approach)
    }

    /// The person is walking through the team: between the end robots,
    /// and either their centre within a robot radius of the axis, or
    /// within the keep-out of the footprint and approaching faster than
    /// the team can back off (it cannot outrun them, only let them pass).
    fn walking_through(&self, cfg: &Config) -> bool {
        let between = self.tau > 0.0 && self.tau < 1.0;
        let deep = self.d_now < cfg.robot_radius_m;
        let outrun = self.d_now < cfg.robot_radius_m + cfg.person_keepout_m
            && self.approach > self.approach_cap;
        between && (deep || outrun)
    }

    /// The nearest the axis may come to the person: where it is now, less
    /// braking, less the slack that keeps braking strictly feasible.
    fn hold_axis(&self) -> f64 {
        self.d_now - self.braking - GIVE_WAY_SLACK_M
    }
}

/// The give-way disc joins once the footprint, braked, is within this of
/// `R_total`, m: a team at the follow distance (`D_safe` = 1.5 m) carries
/// no rows for it.
const GIVE_WAY_RANGE_M: f64 = 0.3;

/// The give-way disc sits this much inside the footprint's current
/// distance, so the plan that holds still is strictly feasible, m.
const GIVE_WAY_SLACK_M: f64 = 0.005;

impl Planner {
    /// `horizon` overrides `cfg.horizon`. For a table the planned points'
    /// acceleration limit becomes `a_max · corner_acceleration_factor()`
    /// (see there), so that its corner robots stay within `a_max`.
    pub fn new(cfg: Config, n_robots: usize, horizon: usize) -> Result<Self, PlanError> {
        let mut cfg = cfg;
        cfg.horizon = horizon;
        cfg.validate()?;
        cfg.a_max_mps2 *= cfg.corner_acceleration_factor();
        if !(1..=16).contains(&n_robots) {
            return Err(PlanError::Dimension {
                what: "n_robots (1..=16)",
                expected: 2,
                got: n_robots,
            });
        }
        let z = Vec2::zeros();
        let mut sqp = Sqp::new(n_robots, horizon, OBSTACLE_CAPACITY, cfg.polygon_sides);
        sqp.set_kkt_factor(cfg.kkt_factor)
            .map_err(|_| PlanError::KktFactor(cfg.kkt_factor))?;
        Ok(Self {
            problem: Problem::new(n_robots, horizon, OBSTACLE_CAPACITY),
            sqp,
            output: PlanOutput {
                u0: vec![z; n_robots],
                u: vec![z; n_robots * horizon],
                com: vec![z; horizon],
                reference: vec![z; horizon],
                status: SolveStatus::default(),
            },
            prediction: vec![z; horizon],
            warm: vec![z; n_robots * horizon],
            warm_t: None,
            instance_tube: Vec::new(),
            rejected: vec![0.0; 2 * n_robots * horizon],
            escape: vec![0.0; 2 * n_robots * horizon],
            braking: vec![0.0; 2 * n_robots * horizon],
            tail: vec![0.0; 2 * n_robots * horizon],
            have_tail: false,
            person_obstacles: Vec::with_capacity(2),
            back_off: None,
            walk_through: false,
            clock: Clock::MONOTONIC,
            cfg,
            n_robots,
            horizon,
        })
    }

    /// The planner with its solve time read on `clock`.
    pub fn with_clock(mut self, clock: Clock) -> Self {
        self.clock = clock;
        self
    }

    /// The clock the solve time is read on (the one a caller builds its
    /// `Deadline` on).
    pub fn clock(&self) -> Clock {
        self.clock
    }

    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// The last output (also returned by `plan`).
    /// What factors the interior point's KKT matrix (`[planner] kkt_factor`).
    pub fn kkt_factor_name(&self) -> &'static str {
        self.sqp.kkt_factor_name()
    }

    pub fn output(&self) -> &PlanOutput {
        &self.output
    }

    fn settings(&self, backend: QpBackend, deadline: Option<Deadline>) -> SqpSettings {
        let t = &self.cfg.tolerances;
        SqpSettings {
            max_iterations: self.cfg.sqp_max_iterations,
            qp_max_iterations: self.cfg.qp_max_iterations,
            kkt_tol: t.kkt,
            feasibility_tol: t.feasibility,
            step_tol: t.step,
            predicted_reduction_tol: t.predicted_reduction,
            qp_tol: t.qp,
            accept_violation: t.accept_violation_m,
            activation: self.cfg.obstacle_activation_m,
            facet_activation: self.cfg.facet_activation,
            backend,
            deadline,
        }
    }

    fn check_input(&self, input: &PlanInput<'_>) -> Result<(), PlanError> {
        let (n, h) = (self.n_robots, self.horizon);
        let dim = |what, expected, got| {
            if expected == got {
                Ok(())
            } else {
                Err(PlanError::Dimension {
                    what,
                    expected,
                    got,
                })
            }
        };
        dim("positions", n, input.positions.len())?;
        dim("velocities", n, input.velocities.len())?;
        dim("u_prev", n, input.u_prev.len())?;
        dim("tube (H*m)", h * input.m, input.tube.len())?;
        if !input.mean.is_empty() {
            dim("mean", h, input.mean.len())?;
        }
        let fin = |v: &[Vec2]| v.iter().all(|p| p.x.is_finite() && p.y.is_finite());
        let fin32 = |v: &[[f32; 2]]| v.iter().all(|p| p[0].is_finite() && p[1].is_finite());
        for (what, v) in [
            ("positions", input.positions),
            ("velocities", input.velocities),
            ("u_prev", input.u_prev),
        ] {
            if !fin(v) {
                return Err(PlanError::NotFinite(what));
            }
        }
        if !fin32(input.tube) || !fin32(input.mean) {
            return Err(PlanError::NotFinite("tube or mean"));
        }
        if !fin(&[input.human_position, input.human_velocity]) || !input.t_sim.is_finite() {
            return Err(PlanError::NotFinite("human state or t_sim"));
        }
        if !input.obstacles.iter().all(|o| o.is_finite()) {
            return Err(PlanError::NotFinite("obstacles"));
        }
        if input.map.validate().is_err() {
            return Err(PlanError::NotFinite("map"));
        }
        if let Mode::Wait { target } = input.mode {
            if !fin(&[*target]) {
                return Err(PlanError::NotFinite("mode target"));
            }
        }
        if let Mode::Track { path } | Mode::Lead { path } = input.mode {
            if !fin(path) {
                return Err(PlanError::NotFinite("mode path"));
            }
        }
        Ok(())
    }

    fn base_weights(&self, w_track: f64) -> CostWeights {
        let w = &self.cfg.weights;
        CostWeights {
            w_u: w.w_u,
            w_rate: w.w_rate,
            w_track,
            w_f: w.w_f,
            q_risk: if self.cfg.controller == Controller::Baseline {
                0.0
            } else {
                w.q_risk
            },
            r_total: self.cfg.r_total_m,
            hinge_eps: self.cfg.hinge_eps,
        }
    }

    /// One planning cycle. Bad input returns an error (the caller brakes);
    /// a plan the solvers cannot make feasible returns a braking plan with
    /// `status.failure` set. Never returns NaN.
    pub fn plan(&mut self, input: &PlanInput<'_>) -> Result<&PlanOutput, PlanError> {
        let start = self.clock.now();
        self.check_input(input)?;
        let baseline = self.cfg.controller == Controller::Baseline;
        self.fill_prediction(input, baseline);
        self.fill_problem(input, baseline);
        let shift = self.warm_start(input);
        let tube = Tube {
            data: if baseline { &[] } else { input.tube },
            m: if baseline { 0 } else { input.m },
        };
        let mut status = self.solve_with_retries(input, tube, shift);
        self.finish(&mut status, tube);
        if status.drivable() {
            self.warm.copy_from_slice(&self.output.u);
            self.warm_t = Some(input.t_sim);
        } else {
            self.warm_t = None;
        }
        status.solve_us = self.clock.since(start).as_micros() as u64;
        self.output.status = status;
        self.output
            .reference
            .copy_from_slice(&self.problem.reference);
        Ok(&self.output)
    }

    /// The person's predicted position per step: the forecast mean
    /// (S-MPC) or constant velocity (baseline).
    fn fill_prediction(&mut self, input: &PlanInput<'_>, baseline: bool) {
        let (h, dt) = (self.horizon, self.cfg.dt_s);
        for k in 0..h {
            self.prediction[k] = if baseline || (input.mean.is_empty() && input.m == 0) {
                input.human_position + input.human_velocity * (dt * (k + 1) as f64)
            } else if !input.mean.is_empty() {
                Vec2::new(input.mean[k][0] as f64, input.mean[k][1] as f64)
            } else {
                let s = &input.tube[k * input.m..(k + 1) * input.m];
                let sum = s.iter().fold(Vec2::zeros(), |a, p| {
                    a + Vec2::new(p[0] as f64, p[1] as f64)
                });
                sum / input.m as f64
            };
        }
    }

    /// The problem of this cycle: the mode's reference and weights, the
    /// team's state and limits, the obstacles (sensed, map, the person's
    /// keep-out and give-way discs, the walls).
    fn fill_problem(&mut self, input: &PlanInput<'_>, baseline: bool) {
        let (n, dt) = (self.n_robots, self.cfg.dt_s);
        let com = com_of(input.positions);
        let bar = input.positions[n - 1] - input.positions[0];
        let follow = Mode::Follow;
        let mode = if baseline { &follow } else { input.mode };
        let ref_in = ReferenceInput {
            com,
            bar,
            human_position: input.human_position,
            human_velocity: input.human_velocity,
            prediction: &self.prediction,
        };
        let weights = self.base_weights(1.0);
        let prob = &mut self.problem;
        let w_track = fill_reference(
            &self.cfg,
            mode,
            &ref_in,
            &mut prob.reference,
            &mut prob.formation_offset,
        );
        prob.weights = CostWeights { w_track, ..weights };
        prob.dt = dt;
        prob.p0.copy_from_slice(input.positions);
        prob.u_prev.copy_from_slice(input.u_prev);
        prob.v_max = self.cfg.v_max_mps;
        prob.a_max = self.cfg.a_max_mps2;
        prob.robot_radius = self.cfg.robot_radius_m;
        prob.half_depth = self.cfg.half_depth();
        prob.margin = self.cfg.obstacle_margin_m;
        prob.obstacles.clear();
        prob.obstacles.extend_from_slice(input.obstacles);
        prob.obstacles
            .extend(input.map.obstacles.iter().map(Obstacle::from_shape));
        self.person_obstacles.clear();
        if self.cfg.person_keepout_m > 0.0 && !baseline {
            self.person_obstacles.push(prob.obstacles.len());
            prob.obstacles.push(Obstacle::Disc {
                center: input.human_position,
                radius: self.cfg.person_keepout_m,
                velocity: input.human_velocity,
            });
        }
        prob.obstacles.extend(wall_boxes(input.map));
        // Last, so that switching it on and off leaves every other
        // obstacle's index (and its rows' identity for the warm start) alone.
        self.back_off = None;
        self.walk_through = false;
        if !baseline {
            self.back_off = PersonNearby::of(
                &self.cfg,
                input.positions,
                input.u_prev,
                input.human_position,
                input.human_velocity,
            )
            .and_then(|near| {
                self.walk_through = near.walking_through(&self.cfg);
                near.back_off(&self.cfg)
            });
            if let Some(give_way) = give_way_disc(
                &self.cfg,
                input.positions,
                input.u_prev,
                input.human_position,
                input.human_velocity,
            ) {
                self.person_obstacles.push(prob.obstacles.len());
                prob.obstacles.push(give_way);
            }
        }
        prob.hard_human_constraint = baseline;
        prob.human_cv.copy_from_slice(&self.prediction);
    }

    /// The SQP's starting plan: the previous plan shifted by the elapsed
    /// sim time, or the measured velocities held. Returns the shift in
    /// steps (`None` without a previous plan).
    fn warm_start(&mut self, input: &PlanInput<'_>) -> Option<f64> {
        let (n, h, dt) = (self.n_robots, self.horizon, self.cfg.dt_s);
        // Warm start: the previous plan shifted by the elapsed sim time
        // (interpolated, the pipeline runs faster than the model step).
        let shift = self.warm_t.map(|t0| (input.t_sim - t0) / dt);
        match shift {
            Some(s) if (0.0..h as f64).contains(&s) => {
                for k in 0..h {
                    let f = k as f64 + s;
                    let j = (f.floor() as usize).min(h - 1);
                    let j1 = (j + 1).min(h - 1);
                    let a = f - j as f64;
                    for i in 0..n {
                        let v = self.warm[j * n + i] * (1.0 - a.min(1.0))
                            + self.warm[j1 * n + i] * a.min(1.0);
                        let x = var(n, k, i);
                        self.sqp.u[x] = v.x;
                        self.sqp.u[x + 1] = v.y;
                    }
                }
                self.tail.copy_from_slice(&self.sqp.u);
                self.have_tail = true;
            }
            _ => {
                self.have_tail = false;
                for k in 0..h {
                    for i in 0..n {
                        let x = var(n, k, i);
                        self.sqp.u[x] = input.velocities[i].x;
                        self.sqp.u[x + 1] = input.velocities[i].y;
                    }
                }
            }
        }

        shift
    }

    /// The SQP from the warm start, retried from the stopping plan when it
    /// fails, and once more with the person's discs relaxed when no plan
    /// keeps them.
    fn solve_with_retries(
        &mut self,
        input: &PlanInput<'_>,
        tube: Tube<'_>,
        shift: Option<f64>,
    ) -> SolveStatus {
        let settings = self.settings(QpBackend::Dense, input.deadline);
        let mut status = self.sqp.solve(&self.problem, tube, &settings);
        if matches!(
            status.failure,
            Some(Failure::QpFailed | Failure::Infeasible)
        ) && shift.is_some()
            && !Deadline::answer_due(input.deadline)
        {
            // A warm start that drives into an obstacle which just appeared
            // (or moved) linearises into an infeasible QP; the braking plan
            // is as close to feasible as the dynamics allow, so the SQP gets
            // one more try from there before the plan is rejected.
            status = self.solve_from_braking(status, tube, &settings);
        }
        if matches!(
            status.failure,
            Some(Failure::QpFailed | Failure::Infeasible)
        ) && !Deadline::answer_due(input.deadline)
            && self.relax_person_discs(input)
        {
            // The person walks into the team faster than it can back off:
            // no plan keeps the forecast keep-out. Keep what is keepable
            // (`relax_person_discs`) and let the risk term and the
            // reference (D_safe on the team's side) move the team away as
            // far as its limits allow.
            status = self.solve_from_braking(status, tube, &settings);
            status.person_relaxed = true;
        }
        status
    }

    /// Makes the person's discs keepable when the person walks into the
    /// team faster than it can back off: both keep moving with the person
    /// (their approach capped as the give-way disc's is) and shrink to the
    /// footprint's current distance less what the gap still closes while
    /// the team brakes and backs off (`PersonNearby::hold_axis`), so the
    /// back-off plan keeps them and the team backs off at its limits rather
    /// than holding still. False when the problem has no person disc
    /// (baseline, keep-out off) or the person is already that close.
    fn relax_person_discs(&mut self, input: &PlanInput<'_>) -> bool {
        if self.cfg.controller == Controller::Baseline
            || self.cfg.person_keepout_m <= 0.0
            || self.person_obstacles.is_empty()
        {
            return false;
        }
        let cfg = &self.cfg;
        let Some(near) = PersonNearby::of(
            cfg,
            input.positions,
            input.u_prev,
            input.human_position,
            input.human_velocity,
        ) else {
            return false;
        };
        let hold = near.hold_axis() - cfg.robot_radius_m - cfg.obstacle_margin_m;
        if hold <= 0.0 {
            return false;
        }
        let velocity = near.disc_velocity;
        for &o in &self.person_obstacles {
            if let Obstacle::Disc {
                radius,
                velocity: v,
                ..
            } = &mut self.problem.obstacles[o]
            {
                *radius = radius.min(hold);
                *v = velocity;
            }
        }
        true
    }

    /// Solves again from the braking plan (as close to feasible as the
    /// dynamics allow); the counts and flags of the `first` attempt carry
    /// over.
    fn solve_from_braking(
        &mut self,
        first: SolveStatus,
        tube: Tube<'_>,
        settings: &SqpSettings,
    ) -> SolveStatus {
        self.stopping_plan();
        self.output_to_iterate();
        let mut status = self.sqp.solve(&self.problem, tube, settings);
        status.sqp_iterations += first.sqp_iterations;
        status.qp_iterations += first.qp_iterations;
        status.fallback_used |= first.fallback_used;
        status.out_of_time |= first.out_of_time;
        status
    }

    /// The plan that is as close to feasible as the dynamics allow, into
    /// `output.u`: backing off from a person who walks at the team
    /// (`back_off`, at the polygon's inscribed acceleration), else braking.
    fn stopping_plan(&mut self) {
        let p = &self.problem;
        match self.back_off {
            Some(target) => {
                let inscribed = (std::f64::consts::PI / self.cfg.polygon_sides.max(3) as f64).cos();
                back_off_plan(
                    &p.u_prev,
                    target,
                    p.a_max * inscribed,
                    p.dt,
                    self.horizon,
                    &mut self.output.u,
                )
            }
            None => braking_plan(&p.u_prev, p.a_max, p.dt, self.horizon, &mut self.output.u),
        }
    }

    /// `output.u` (per step, per robot) into the SQP iterate's layout.
    fn output_to_iterate(&mut self) {
        let n = self.n_robots;
        for (j, v) in self.output.u.iter().enumerate() {
            let x = var(n, j / n, j % n);
            self.sqp.u[x] = v.x;
            self.sqp.u[x + 1] = v.y;
        }
    }

    /// The SQP iterate into `output.u`.
    fn iterate_to_output(&mut self) {
        let n = self.n_robots;
        for (j, v) in self.output.u.iter_mut().enumerate() {
            let x = var(n, j / n, j % n);
            *v = Vec2::new(self.sqp.u[x], self.sqp.u[x + 1]);
        }
    }

    /// Copies the SQP result into the output, or the braking plan on failure.
    fn finish(&mut self, status: &mut SolveStatus, tube: Tube<'_>) {
        let (n, h) = (self.n_robots, self.horizon);
        if status.failure.is_none() {
            self.iterate_to_output();
        } else {
            let infeasible = status.failure == Some(Failure::Infeasible);
            if infeasible {
                self.rejected.copy_from_slice(&self.sqp.u);
            }
            self.stopping_plan();
            self.output_to_iterate();
            let solver_failed = matches!(
                status.failure,
                Some(Failure::Infeasible | Failure::QpFailed)
            );
            if solver_failed {
                self.recover(infeasible, status);
            }
            status.cost = linearisation::Linearisation::cost(
                &self.problem,
                tube,
                &self.sqp.u,
                &mut self.sqp.lin.pos,
            );
            if !status.cost.total.is_finite() {
                status.cost = CostTerms::default();
            }
        }
        integrate(&self.problem, &self.sqp.u, &mut self.sqp.lin.pos);
        for k in 0..h {
            self.output.com[k] = com_of(&self.sqp.lin.pos[k * n..(k + 1) * n]);
        }
        self.output.u0.copy_from_slice(&self.output.u[..n]);
    }

    /// The solvers failed: weighs braking against the recovery plans (the
    /// rejected iterate when infeasible, last cycle's plan, the escape
    /// manoeuvre) by total violation and leaves the chosen one in the
    /// iterate (and output when it is not braking). With a person walking
    /// at the team within give-way range the stopping plan is the back-off
    /// from them (`back_off`; stepping aside when they walk through), and
    /// it is driven unless braking keeps the other constraints clearly
    /// better (`back_off_beats_braking`): the person's discs move through
    /// the team, so a plan that crosses their path sooner shows less total
    /// violation of them while it drives into the person.
    fn recover(&mut self, infeasible: bool, status: &mut SolveStatus) {
        self.braking.copy_from_slice(&self.sqp.u);
        if self.back_off.is_some() {
            if self.walk_through || self.back_off_beats_braking() {
                self.iterate_to_output();
                status.recovery = true;
            }
            return;
        }
        let v_brake = self.sqp.total_violation(&self.problem, &[]);
        let mut chosen = Recovery::Brake;
        let mut v_best = v_brake;
        for &cand in &[Recovery::Rejected, Recovery::Tail, Recovery::Escape] {
            match cand {
                Recovery::Rejected if infeasible => self.sqp.u.copy_from_slice(&self.rejected),
                Recovery::Tail if self.have_tail => self.sqp.u.copy_from_slice(&self.tail),
                Recovery::Escape => {
                    let inscribed = self.sqp.polygon().inscribed;
                    escape_plan(
                        &mut self.sqp.lin,
                        &self.problem,
                        ESCAPE_BAND_M,
                        inscribed,
                        &mut self.escape,
                    );
                    self.sqp.u.copy_from_slice(&self.escape);
                }
                _ => continue,
            }
            let v = self.sqp.total_violation(&self.problem, &[]);
            if better_recovery(v, v_best) {
                chosen = cand;
                v_best = v;
            }
        }
        let plan = match chosen {
            Recovery::Brake => &self.braking,
            Recovery::Rejected => &self.rejected,
            Recovery::Tail => &self.tail,
            Recovery::Escape => &self.escape,
        };
        self.sqp.u.copy_from_slice(plan);
        if chosen != Recovery::Brake && v_brake.0 > RECOVERY_MIN_VIOLATION {
            self.iterate_to_output();
            status.recovery = true;
        } else {
            self.sqp.u.copy_from_slice(&self.braking);
        }
    }

    /// The back-off in `self.braking` is to be driven rather than braking
    /// at `a_max`: braking does not keep the constraints other than the
    /// person's discs (walls, obstacles) clearly better (`better_recovery`).
    /// Backing off into a wall behind the team is worse than braking;
    /// braking in open space lets the person walk into the team. Leaves
    /// the iterate and the output holding the back-off.
    fn back_off_beats_braking(&mut self) -> bool {
        let v_back_off = self.violation_without_person();
        let p = &self.problem;
        braking_plan(&p.u_prev, p.a_max, p.dt, self.horizon, &mut self.output.u);
        self.output_to_iterate();
        let v_braking = self.violation_without_person();
        self.sqp.u.copy_from_slice(&self.braking);
        self.iterate_to_output();
        !better_recovery(v_braking, v_back_off)
    }

    /// The iterate's total violation (`Sqp::total_violation`) with this
    /// cycle's person discs left out.
    fn violation_without_person(&mut self) -> (f64, f64) {
        self.sqp
            .total_violation(&self.problem, &self.person_obstacles)
    }

    /// The current warm start, for a replacement process.
    pub fn export_warm_start(&self) -> Option<WarmStart> {
        self.warm_t.map(|t_sim| WarmStart {
            t_sim,
            n_robots: self.n_robots,
            horizon: self.horizon,
            u: self.warm.iter().map(|v| [v.x, v.y]).collect(),
        })
    }

    pub fn import_warm_start(&mut self, ws: &WarmStart) -> Result<(), PlanError> {
        if ws.n_robots != self.n_robots
            || ws.horizon != self.horizon
            || ws.u.len() != self.warm.len()
        {
            return Err(PlanError::Dimension {
                what: "warm start",
                expected: self.warm.len(),
                got: ws.u.len(),
            });
        }
        if !ws.t_sim.is_finite() || !ws.u.iter().all(|v| v[0].is_finite() && v[1].is_finite()) {
            return Err(PlanError::NotFinite("warm start"));
        }
        for (w, v) in self.warm.iter_mut().zip(&ws.u) {
            *w = Vec2::new(v[0], v[1]);
        }
        self.warm_t = Some(ws.t_sim);
        Ok(())
    }

    /// The last planned problem as an instance (with its solution), given
    /// the tube it was planned with. Allocates; for recording and benches.
    pub fn export_instance(&self, tube: &[[f32; 2]], m: usize) -> Instance {
        let p = &self.problem;
        let (n, h) = (self.n_robots, self.horizon);
        let a = |v: &Vec2| [v.x, v.y];
        let s = &self.output.status;
        Instance {
            dt: p.dt,
            horizon: h,
            robot_radius: p.robot_radius,
            half_depth: p.half_depth,
            v_max: p.v_max,
            a_max: p.a_max,
            positions: p.p0.iter().map(a).collect(),
            u_prev: p.u_prev.iter().map(a).collect(),
            reference: p.reference.iter().map(a).collect(),
            formation_offset: p.formation_offset.iter().map(a).collect(),
            particles: (0..h)
                .map(|k| {
                    tube.get(k * m..(k + 1) * m)
                        .unwrap_or(&[])
                        .iter()
                        .map(|q| [q[0] as f64, q[1] as f64])
                        .collect()
                })
                .collect(),
            obstacles: p.obstacles.clone(),
            weights: InstanceWeights {
                w_u: p.weights.w_u,
                w_rate: p.weights.w_rate,
                w_e: p.weights.w_track,
                w_f: p.weights.w_f,
                q_risk: p.weights.q_risk,
                r_total: p.weights.r_total,
                hinge_eps: p.weights.hinge_eps,
            },
            solution: Some(InstanceSolution {
                u: (0..h)
                    .map(|k| (0..n).map(|i| a(&self.output.u[k * n + i])).collect())
                    .collect(),
                cost: s.cost.total,
                iterations: s.sqp_iterations,
                solve_us: s.solve_us,
                converged: s.converged,
            }),
        }
    }

    /// Solves an instance from a cold start (`u = u_prev` held) with the
    /// chosen QP backend. Sizes must match this planner's. The instance's
    /// own dt, limits, radius and weights are used; margin, polygon,
    /// tolerances and budgets come from the config. With the baseline
    /// controller the per-step particle mean stands for the human.
    pub fn solve_instance(
        &mut self,
        inst: &Instance,
        backend: QpBackend,
    ) -> Result<InstanceResult, PlanError> {
        let start = self.clock.now();
        inst.validate()?;
        let (n, h) = (self.n_robots, self.horizon);
        if inst.n_robots() != n || inst.horizon != h {
            return Err(PlanError::Dimension {
                what: "instance robots*horizon",
                expected: n * h,
                got: inst.n_robots() * inst.horizon,
            });
        }
        let baseline = self.cfg.controller == Controller::Baseline;
        let m = inst.m();
        self.instance_tube.clear();
        for step in &inst.particles {
            self.instance_tube
                .extend(step.iter().map(|p| [p[0] as f32, p[1] as f32]));
        }
        self.load_instance(inst, baseline);
        let prob = &self.problem;
        for k in 0..h {
            for i in 0..n {
                let x = var(n, k, i);
                self.sqp.u[x] = prob.u_prev[i].x;
                self.sqp.u[x + 1] = prob.u_prev[i].y;
            }
        }
        // A cold start: no previous plan to fall back on.
        self.have_tail = false;
        let tube_data = std::mem::take(&mut self.instance_tube);
        let tube = Tube {
            data: if baseline { &[] } else { &tube_data },
            m: if baseline { 0 } else { m },
        };
        let settings = self.settings(backend, None);
        let mut status = self.sqp.solve(&self.problem, tube, &settings);
        self.finish(&mut status, tube);
        self.instance_tube = tube_data;
        status.solve_us = self.clock.since(start).as_micros() as u64;
        self.output.status = status;
        let solution = InstanceSolution {
            u: (0..h)
                .map(|k| {
                    (0..n)
                        .map(|i| [self.output.u[k * n + i].x, self.output.u[k * n + i].y])
                        .collect()
                })
                .collect(),
            cost: status.cost.total,
            iterations: status.sqp_iterations,
            solve_us: status.solve_us,
            converged: status.converged,
        };
        Ok(InstanceResult { solution, status })
    }

    /// The problem of a recorded instance: its weights, limits, start,
    /// references, the person's per-step particle mean and obstacles.
    fn load_instance(&mut self, inst: &Instance, baseline: bool) {
        let (n, h, m) = (self.n_robots, self.horizon, inst.m());
        let v = |p: &[f64; 2]| Vec2::new(p[0], p[1]);
        let w = &inst.weights;
        let mut weights = self.base_weights(w.w_e);
        weights.w_u = w.w_u;
        weights.w_rate = w.w_rate;
        weights.w_f = w.w_f;
        weights.q_risk = if baseline { 0.0 } else { w.q_risk };
        weights.r_total = w.r_total;
        weights.hinge_eps = w.hinge_eps;
        let prob = &mut self.problem;
        prob.weights = weights;
        prob.dt = inst.dt;
        prob.v_max = inst.v_max;
        prob.a_max = inst.a_max;
        prob.robot_radius = inst.robot_radius;
        prob.half_depth = inst.half_depth;
        prob.margin = self.cfg.obstacle_margin_m;
        for i in 0..n {
            prob.p0[i] = v(&inst.positions[i]);
            prob.u_prev[i] = v(&inst.u_prev[i]);
        }
        for k in 0..h {
            prob.reference[k] = v(&inst.reference[k]);
            prob.formation_offset[k] = v(&inst.formation_offset[k]);
            let mean = inst.particles[k]
                .iter()
                .fold(Vec2::zeros(), |a, p| a + v(p));
            prob.human_cv[k] = if m > 0 {
                mean / m as f64
            } else {
                Vec2::new(1e6, 1e6)
            };
        }
        prob.hard_human_constraint = baseline && m > 0;
        prob.obstacles.clear();
        prob.obstacles.extend_from_slice(&inst.obstacles);
    }
}

/// Solves `inst` with a planner sized for it (allocates; benches and tools).
pub fn solve_instance(
    cfg: &Config,
    inst: &Instance,
    backend: QpBackend,
) -> Result<InstanceResult, PlanError> {
    inst.validate()?;
    let mut planner = Planner::new(cfg.clone(), inst.n_robots(), inst.horizon)?;
    planner.solve_instance(inst, backend)
}

#[cfg(test)]
#[allow(clippy::field_reassign_with_default)]
mod tests;
