//! Seeded synthetic walks for the tests and `tandem-bench perception`: a
//! person walking a polyline, a team of 2–4 robots following with a
//! reaction delay, and a tiny range model (true 3D range with Δz plus
//! N(0, σ²), optional positive NLOS bias). Not used by the stage itself;
//! the sim-driver's UWB model lives elsewhere and this crate must not use
//! it.

use crate::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::Normal;

/// Step of the walks, seconds (50 Hz, DESIGN 2).
pub const DT: f64 = 0.02;
/// Bar length between the two front robots, metres (DESIGN 2).
pub const W: f64 = 1.2;
/// Follow distance behind the person, metres (`D_safe`, DESIGN 5).
pub const FOLLOW: f64 = 1.5;
/// The person's speed on the walks: the scenarios' 0.7 m/s, below the
/// robots' 0.8 m/s (at 1.0 m/s the team falls metres behind).
pub const SPEED: f64 = 0.7;

/// One step of a walk: the person's true position and the team.
#[derive(Clone, Debug)]
pub struct Frame {
    pub t: f64,
    pub truth: Vec2,
    pub anchors: Vec<Vec2>,
    pub v_front: Vec2,
    pub p_mid: Vec2,
}

pub fn rot(v: Vec2, a: f64) -> Vec2 {
    let (s, c) = a.sin_cos();
    Vec2::new(c * v.x - s * v.y, s * v.x + c * v.y)
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

/// Robot speed and acceleration limits (DESIGN 2).
pub const V_MAX: f64 = 0.8;
pub const A_MAX: f64 = 1.0;
/// `R_total` (DESIGN 5): the planner's risk term keeps the bar's centre this
/// far from the person, metres.
pub const R_TOTAL: f64 = 1.0;
/// Robot disc (0.30 m) plus person disc (0.25 m) plus a margin: no robot
/// comes closer to the person, metres.
pub const CONTACT_M: f64 = 0.6;
/// Age of the person's estimate the team acts on (perception, prediction
/// and planner together), seconds.
pub const LAG_S: f64 = 0.5;

/// The person walks the polyline at `speed`. The team follows like the
/// planner (DESIGN 5) drives it: its centre tracks `FOLLOW` m behind the
/// person along the person's direction of travel, the bar is held across
/// that direction (robot 0 on the right, `v_front` = the bar turned −90°,
/// as in the sim), both from an estimate `LAG_S` old extrapolated at
/// constant velocity. The robots are holonomic with `V_MAX`/`A_MAX`;
/// turning the bar at ω costs each robot `ω W/2` of its speed, so the
/// team slows while it turns (at most `turn_rate` rad/s), and the risk
/// term keeps the centre `R_TOTAL` and every robot `CONTACT_M` from the
/// person. At a sharp turn or a hairpin the person therefore walks beside
/// the team, close to and across the robots' line, before the bar has
/// turned.
pub fn walk(
    start: Vec2,
    waypoints: &[Vec2],
    speed: f64,
    n_robots: usize,
    turn_rate: f64,
) -> Vec<Frame> {
    let legs: Vec<Leg> = waypoints.iter().map(|&w| Leg::To(w)).collect();
    walk_legs(start, &legs, speed, n_robots, turn_rate)
}

/// One leg of a scripted walk ([`walk_legs`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Leg {
    /// Walk straight to this point at the walk's speed.
    To(Vec2),
    /// Stand still this long, seconds.
    Stand(f64),
}

/// [`walk`] with stops: the person walks the `To` legs and stands for the
/// `Stand` legs (the team's reference then stands too: the planner follows
/// the person's estimated velocity).
pub fn walk_legs(
    start: Vec2,
    legs: &[Leg],
    speed: f64,
    n_robots: usize,
    turn_rate: f64,
) -> Vec<Frame> {
    walk_layout(start, legs, speed, n_robots, Layout::Spread, turn_rate)
}

/// Where a walk's robots sit on the team.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// Two robots at the bar's ends; a third behind its middle, a third and
    /// fourth behind its ends (a triangle, a rectangle: off one line).
    Spread,
    /// Every robot on the bar, evenly from one end to the other (one line).
    Bar,
    /// A 1.2 × 0.8 m table, robots as a scenario's `[team] object =
    /// "table"` derives them: two at the front corners, a third at the
    /// middle of the back edge, four at the four corners.
    Table,
}

/// [`walk_legs`] with the robots placed by `layout`.
pub fn walk_layout(
    start: Vec2,
    legs: &[Leg],
    speed: f64,
    n_robots: usize,
    layout: Layout,
    turn_rate: f64,
) -> Vec<Frame> {
    let lag = (LAG_S / DT).round() as usize;
    let first = legs
        .iter()
        .find_map(|l| match l {
            Leg::To(w) => Some(w),
            Leg::Stand(_) => None,
        })
        .map_or(Vec2::new(1.0, 0.0), |w| {
            (w - start)
                .try_normalize(1e-9)
                .unwrap_or(Vec2::new(1.0, 0.0))
        });
    let mut heading_h = first.y.atan2(first.x);
    let mut history: Vec<(Vec2, f64, f64)> = Vec::new();
    let mut team = TeamModel::behind(start, first, heading_h);
    let mut frames = Vec::new();
    let mut t = 0.0;
    for (p, dir) in person_steps(start, legs, speed) {
        let v_now = match dir {
            Some(dir) => {
                heading_h += wrap(dir.y.atan2(dir.x) - heading_h) * (DT / 0.3);
                speed
            }
            None => 0.0,
        };
        history.push((p, heading_h, v_now));
        let (p_then, h_then, s_then) = history[history.len().saturating_sub(lag + 1)];
        let (front, left) = team.step(p, p_then, h_then, s_then, turn_rate);
        let c = team.c;
        let anchors = match (layout, n_robots) {
            (Layout::Bar, n) if n >= 2 => (0..n)
                .map(|i| c + left * (2.0 * i as f64 / (n - 1) as f64 - 1.0))
                .collect(),
            (Layout::Table, 3) => vec![c - left, c + left, c - front * 0.8],
            (_, 2) => vec![c - left, c + left],
            (_, 3) => vec![c - left, c + left, c - front * 0.6],
            _ => vec![
                c - left,
                c + left,
                c - left - front * 0.8,
                c + left - front * 0.8,
            ],
        };
        t += DT;
        // The stage's p_mid: the mean of all robots.
        let p_mid = anchors.iter().sum::<Vec2>() / anchors.len() as f64;
        frames.push(Frame {
            t,
            truth: p,
            anchors,
            v_front: front,
            p_mid,
        });
    }
    frames
}

/// The person's steps along `legs`: the position after each, and its
/// direction (none while standing).
fn person_steps(start: Vec2, legs: &[Leg], speed: f64) -> Vec<(Vec2, Option<Vec2>)> {
    let mut steps = Vec::new();
    let mut q = start;
    for leg in legs {
        match *leg {
            Leg::To(wp) => {
                while (wp - q).norm() > speed * DT {
                    let dir = (wp - q).normalize();
                    q += dir * speed * DT;
                    steps.push((q, Some(dir)));
                }
            }
            Leg::Stand(secs) => {
                for _ in 0..(secs / DT).round() as usize {
                    steps.push((q, None));
                }
            }
        }
    }
    steps
}

/// The following team of the scripted walks: its centre `c` and velocity,
/// the bar's heading `psi` and turn rate `omega`.
struct TeamModel {
    c: Vec2,
    v_c: Vec2,
    psi: f64,
    omega: f64,
}

impl TeamModel {
    /// At `FOLLOW` behind `start` along `first`, bar heading `psi`.
    fn behind(start: Vec2, first: Vec2, psi: f64) -> Self {
        Self {
            c: start - first * FOLLOW,
            v_c: Vec2::zeros(),
            psi,
            omega: 0.0,
        }
    }

    /// One step towards `FOLLOW` behind where the person was `LAG_S` ago
    /// (at `p_then`, heading `h_then`, speed `s_then`), giving way to the
    /// person now at `p`. Returns the bar's front direction and half-bar
    /// vector to the left.
    fn step(
        &mut self,
        p: Vec2,
        p_then: Vec2,
        h_then: f64,
        s_then: f64,
        turn_rate: f64,
    ) -> (Vec2, Vec2) {
        let alpha_max = A_MAX / (W / 2.0);
        let d_then = Vec2::new(h_then.cos(), h_then.sin());
        let v_then = d_then * s_then;
        let goal = p_then + v_then * LAG_S - d_then * FOLLOW;
        // The planner holds the bar across the direction of travel on
        // the side of the current bar, so it never turns by more than
        // 90° (stages/planner reference.rs): after a reversal the bar
        // stays and `v_front` (fixed to the robots' order) points away
        // from the person.
        let mut err = wrap(h_then - self.psi);
        if err.abs() > std::f64::consts::FRAC_PI_2 {
            err = wrap(err + std::f64::consts::PI);
        }
        let omega_want = (2.0 * err).clamp(-turn_rate, turn_rate);
        self.omega += (omega_want - self.omega).clamp(-alpha_max * DT, alpha_max * DT);
        let budget = (V_MAX - self.omega.abs() * W / 2.0).max(0.0);
        let mut v_want = v_then + (goal - self.c);
        if v_want.norm() > budget {
            v_want = v_want.normalize() * budget;
        }
        let dv = v_want - self.v_c;
        self.v_c += if dv.norm() > A_MAX * DT {
            dv.normalize() * A_MAX * DT
        } else {
            dv
        };
        if self.v_c.norm() > budget {
            self.v_c = self.v_c.normalize() * budget;
        }
        self.c += self.v_c * DT;
        self.psi += self.omega * DT;
        let front = Vec2::new(self.psi.cos(), self.psi.sin());
        let left = rot(front, std::f64::consts::FRAC_PI_2) * (W / 2.0);
        // The risk term and the discs: the team gives way to the person.
        let away = self.c - p;
        if away.norm() < R_TOTAL {
            self.c = p + away.try_normalize(1e-9).unwrap_or(-front) * R_TOTAL;
        }
        for end in [self.c - left, self.c + left] {
            let gap = end - p;
            if gap.norm() < CONTACT_M {
                self.c += gap.try_normalize(1e-9).unwrap_or(-front) * (CONTACT_M - gap.norm());
            }
        }
        (front, left)
    }
}

/// The `perception` scenario's route (scenarios/perception.toml).
pub fn scenario_route() -> (Vec2, Vec<Vec2>) {
    let wps = [
        [28.0, 4.0],
        [16.0, 7.0],
        [34.0, 10.0],
        [34.0, 26.0],
        [8.0, 26.0],
        [8.0, 12.0],
        [26.0, 24.0],
        [14.0, 22.0],
    ];
    (
        Vec2::new(3.5, 4.0),
        wps.iter().map(|w| Vec2::new(w[0], w[1])).collect(),
    )
}

/// A second route with sharp turns and two U-turns, for passes close to
/// (and across) the robots' line.
pub fn sharp_route() -> (Vec2, Vec<Vec2>) {
    let wps = [
        [20.0, 0.0],
        [8.0, 6.0],
        [25.0, 10.0],
        [25.0, 25.0],
        [10.0, 15.0],
        [30.0, 15.0],
    ];
    (
        Vec2::new(1.5, 0.0),
        wps.iter().map(|w| Vec2::new(w[0], w[1])).collect(),
    )
}

/// Two U-turns: the person walks back past the team.
pub fn uturn_route() -> (Vec2, Vec<Vec2>) {
    let wps = [
        [20.0, 0.0],
        [20.0, 2.0],
        [2.0, 2.0],
        [2.0, 4.5],
        [22.0, 4.5],
        [22.0, 20.0],
        [5.0, 20.0],
    ];
    (
        Vec2::new(1.5, 0.0),
        wps.iter().map(|w| Vec2::new(w[0], w[1])).collect(),
    )
}

/// The three routes of the tests and the bench, by name.
pub fn routes() -> [(&'static str, Vec2, Vec<Vec2>); 3] {
    let (s0, w0) = scenario_route();
    let (s1, w1) = sharp_route();
    let (s2, w2) = uturn_route();
    [
        ("perception", s0, w0),
        ("sharp-turns", s1, w1),
        ("u-turns", s2, w2),
    ]
}

/// The range model: `d = √(|p − a|² + Δz²) + N(0, σ²)`, plus `nlos_bias_m`
/// (drawn uniformly from `[nlos_bias_m, nlos_bias_max_m]` when that is
/// wider, as the sim's `[uwb] nlos_bias_m`) with probability `nlos_p` on
/// robot `nlos_robot` (or on every robot independently when `None`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RangeModel {
    pub sigma_m: f64,
    pub dz_m: f64,
    pub nlos_p: f64,
    pub nlos_bias_m: f64,
    pub nlos_bias_max_m: f64,
    pub nlos_robot: Option<usize>,
}

impl RangeModel {
    /// This frame's ranges from every anchor to the truth under the model
    /// (σ from `noise`, NLOS biases drawn from `rng`), into `ranges`.
    pub fn draw(
        &self,
        f: &Frame,
        rng: &mut impl Rng,
        noise: Normal<f64>,
        ranges: &mut Vec<RangeMeasurement>,
    ) {
        let dz2 = self.dz_m * self.dz_m;
        ranges.clear();
        for (i, a) in f.anchors.iter().enumerate() {
            let mut d = ((f.truth - a).norm_squared() + dz2).sqrt() + rng.sample(noise);
            let hit = self.nlos_robot.is_none_or(|r| r == i);
            if self.nlos_p > 0.0 && hit && rng.random::<f64>() < self.nlos_p {
                d += if self.nlos_bias_max_m > self.nlos_bias_m {
                    rng.random_range(self.nlos_bias_m..self.nlos_bias_max_m)
                } else {
                    self.nlos_bias_m
                };
            }
            ranges.push(RangeMeasurement {
                robot_id: i as u32,
                anchor: *a,
                range_3d_m: d,
            });
        }
    }
}

impl RangeModel {
    pub fn clean(sigma_m: f64) -> Self {
        Self {
            sigma_m,
            dz_m: 0.6,
            nlos_p: 0.0,
            nlos_bias_m: 0.0,
            nlos_bias_max_m: 0.0,
            nlos_robot: None,
        }
    }

    /// σ with the sim's NLOS: every range +0.2–0.5 m with probability `p`.
    pub fn nlos(sigma_m: f64, p: f64) -> Self {
        Self {
            nlos_p: p,
            nlos_bias_m: 0.2,
            nlos_bias_max_m: 0.5,
            ..Self::clean(sigma_m)
        }
    }
}

/// Candidates closer than this are one place for [`Score::distinct_ghost_picks`],
/// metres (the pipeline's metrics use the same).
pub const DISTINCT_GHOST_M: f64 = 0.3;

/// One evaluated step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepRecord {
    pub t: f64,
    pub truth: Vec2,
    pub estimate: Vec2,
    /// The chosen (unsmoothed) candidate.
    pub raw: Option<Vec2>,
    /// The rejected candidate (the ghost, when there were two).
    pub rejected: Option<Vec2>,
    pub ghost_pick: bool,
    /// Snapshot bound at the true position from all ranges, metres.
    pub crb_m: f64,
}

/// Scores of one run (DESIGN 3: RMSE, p95, failures, ghost picks).
#[derive(Clone, Debug, Default)]
pub struct Score {
    pub steps: usize,
    /// Steps with no candidate (no valid region / circles do not meet).
    pub failures: usize,
    /// Steps where the rejected candidate was nearer the truth.
    pub ghost_picks: usize,
    /// Ghost picks between candidates more than [`DISTINCT_GHOST_M`] apart:
    /// as the pipeline's metrics count them (sim-driver `metrics.rs`).
    pub distinct_ghost_picks: usize,
    pub sq_err: f64,
    pub sq_raw_err: f64,
    pub n_raw: usize,
    /// Over the steps with a candidate and a bound under 10σ at the truth:
    /// squared bound, and their count (`sq_raw_err` is summed over the same).
    pub sq_crb: f64,
    pub n_crb: usize,
    pub max_err: f64,
    /// Smallest signed distance of the person from the robots' line
    /// (positive in front).
    pub min_line_dist: f64,
    /// Estimate error of every initialised step, metres.
    pub errors: Vec<f64>,
}

impl Score {
    pub fn rmse(&self) -> f64 {
        (self.sq_err / self.steps as f64).sqrt()
    }

    /// 95th percentile of the estimate error, metres.
    pub fn p95(&self) -> f64 {
        if self.errors.is_empty() {
            return 0.0;
        }
        tandem_map::stats::percentile(&mut self.errors.clone(), 0.95)
    }

    /// RMSE of the unsmoothed candidate over the RMS snapshot bound.
    pub fn raw_over_crb(&self) -> f64 {
        if self.n_crb == 0 {
            return f64::NAN;
        }
        (self.sq_raw_err / self.sq_crb).sqrt()
    }

    /// Adds another run's scores (for totals over routes).
    pub fn absorb(&mut self, o: &Score) {
        self.steps += o.steps;
        self.failures += o.failures;
        self.ghost_picks += o.ghost_picks;
        self.distinct_ghost_picks += o.distinct_ghost_picks;
        self.sq_err += o.sq_err;
        self.sq_raw_err += o.sq_raw_err;
        self.n_raw += o.n_raw;
        self.sq_crb += o.sq_crb;
        self.n_crb += o.n_crb;
        self.max_err = self.max_err.max(o.max_err);
        self.min_line_dist = self.min_line_dist.min(o.min_line_dist);
        self.errors.extend_from_slice(&o.errors);
    }
}

/// Runs a [`Perception`] with `cfg` over `frames` under `model`; fills
/// `records` when given. Test and bench tooling: panics on an invalid
/// `cfg` or a non-positive σ.
pub fn evaluate(
    frames: &[Frame],
    cfg: Config,
    model: &RangeModel,
    seed: u64,
    mut records: Option<&mut Vec<StepRecord>>,
) -> Score {
    let n = frames[0].anchors.len();
    let mut per = Perception::new(cfg, n).expect("valid config");
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, model.sigma_m).expect("sigma > 0");
    let mut ranges = Vec::with_capacity(n);
    let mut s = Score {
        min_line_dist: f64::INFINITY,
        ..Score::default()
    };
    for (k, f) in frames.iter().enumerate() {
        model.draw(f, &mut rng, noise, &mut ranges);
        let e = per.update(f.t, k as u64, &ranges, f.v_front, f.p_mid);
        s.min_line_dist = s.min_line_dist.min((f.truth - f.p_mid).dot(&f.v_front));
        s.steps += 1;
        let mut rec = StepRecord {
            t: f.t,
            truth: f.truth,
            estimate: e.position,
            raw: e.raw,
            rejected: None,
            ghost_pick: false,
            crb_m: 0.0,
        };
        match e.chosen {
            None => s.failures += 1,
            Some(i) => {
                let raw = e.candidates[i];
                let crb = snapshot_crb(
                    f.anchors.iter().copied(),
                    f.truth,
                    model.sigma_m,
                    model.dz_m,
                );
                rec.crb_m = crb;
                s.n_raw += 1;
                // The ratio is taken where the geometry is well conditioned
                // (bound under 10σ): near the robots' line the bound runs to
                // metres and would swamp the ratio.
                if crb <= 10.0 * model.sigma_m {
                    s.sq_raw_err += (raw - f.truth).norm_squared();
                    s.sq_crb += crb * crb;
                    s.n_crb += 1;
                }
                if e.n_candidates == 2 {
                    let other = e.candidates[1 - i];
                    rec.rejected = Some(other);
                    if (other - f.truth).norm() < (raw - f.truth).norm() {
                        s.ghost_picks += 1;
                        rec.ghost_pick = true;
                        if (other - raw).norm() > DISTINCT_GHOST_M {
                            s.distinct_ghost_picks += 1;
                        }
                    }
                }
            }
        }
        if e.initialised {
            let err = (e.position - f.truth).norm();
            s.sq_err += err * err;
            s.max_err = s.max_err.max(err);
            s.errors.push(err);
        }
        if let Some(r) = records.as_deref_mut() {
            r.push(rec);
        }
    }
    s
}

/// [`evaluate`] with σ from `cfg` and an optional NLOS robot
/// `(robot, probability, bias)`.
pub fn run(frames: &[Frame], cfg: Config, seed: u64, nlos: Option<(usize, f64, f64)>) -> Score {
    let mut model = RangeModel::clean(cfg.sigma_m);
    if let Some((robot, p, bias)) = nlos {
        model.nlos_robot = Some(robot);
        model.nlos_p = p;
        model.nlos_bias_m = bias;
    }
    evaluate(frames, cfg, &model, seed, None)
}

/// Frames from a whole-pipeline trace flattened to text, one frame a line:
/// `t, person x, person y, robot 0 x, robot 0 y, robot 1 x, ...` (comma
/// separated). `v_front` is the bar (last robot minus robot 0) turned
/// −90°, as the sim's; `p_mid` the robots' mean. Lines that do not parse
/// are skipped. For replaying a pipeline run's geometry through the stage
/// offline (`examples/replay.rs`).
pub fn frames_from_text(text: &str) -> Vec<Frame> {
    let mut frames = Vec::new();
    for line in text.lines() {
        let v: Vec<f64> = line
            .split(',')
            .filter_map(|s| s.trim().parse().ok())
            .collect();
        if v.len() < 7 || !(v.len() - 3).is_multiple_of(2) {
            continue;
        }
        let anchors: Vec<Vec2> = v[3..].chunks(2).map(|c| Vec2::new(c[0], c[1])).collect();
        let bar = anchors[anchors.len() - 1] - anchors[0];
        let Some(b) = bar.try_normalize(1e-9) else {
            continue;
        };
        let p_mid = anchors.iter().sum::<Vec2>() / anchors.len() as f64;
        frames.push(Frame {
            t: v[0],
            truth: Vec2::new(v[1], v[2]),
            anchors,
            v_front: Vec2::new(b.y, -b.x),
            p_mid,
        });
    }
    frames
}

/// The narrow-gap case of the whole pipeline (role reversal around a
/// wall): a person stands still 6.5 m from a two-robot team. The team
/// faces the person (bar across the line of sight) for 4 s, turns its bar
/// by 90° in 2 s so that the bar points at the person (`offset_m` across
/// the robots' line, 4–10° off), translates across its bar at 0.6 m/s for
/// 10 s (the person's mirror image moves at 1.2 m/s while the person
/// stands), turns back in 2.5 s, stands 5 s and drives 5 s along its old
/// bar direction.
pub fn translating_bar_frames(offset_m: f64) -> Vec<Frame> {
    let person = Vec2::new(6.5, -offset_m);
    let half = std::f64::consts::FRAC_PI_2;
    // (duration, mid at the end, bar angle at the end); start: mid at
    // (0.6, 0), bar along +y, the person in front at 5.9 m.
    let phases = [
        (4.0, Vec2::new(0.6, -0.05), half),
        (2.0, Vec2::new(0.0, 0.0), 0.0),
        (10.0, Vec2::new(0.0, 6.0), 0.0),
        (2.5, Vec2::new(0.5, 6.1), half),
        (5.0, Vec2::new(0.5, 6.1), half),
        (5.0, Vec2::new(3.5, 6.1), half),
    ];
    let (mut mid, mut ang) = (Vec2::new(0.6, -0.05), half);
    let mut frames = Vec::new();
    let mut t = 0.0;
    for (dur, mid_end, ang_end) in phases {
        let n = (dur / DT).round() as usize;
        let (mid0, ang0) = (mid, ang);
        for k in 1..=n {
            let s = k as f64 / n as f64;
            mid = mid0 + (mid_end - mid0) * s;
            ang = ang0 + (ang_end - ang0) * s;
            let bar = Vec2::new(ang.cos(), ang.sin());
            t += DT;
            frames.push(Frame {
                t,
                truth: person,
                anchors: vec![mid - bar * (W / 2.0), mid + bar * (W / 2.0)],
                v_front: Vec2::new(bar.y, -bar.x),
                p_mid: mid,
            });
        }
    }
    frames
}

/// Steps where the person is within `deg` of the robots' line (robots 0
/// and 1), seen from the team's midpoint.
pub fn near_line_steps(frames: &[Frame], deg: f64) -> usize {
    frames
        .iter()
        .filter(|f| {
            let e = (f.anchors[1] - f.anchors[0]).normalize();
            let r = f.truth - f.p_mid;
            (e.perp(&r) / r.norm()).abs() < deg.to_radians().sin()
        })
        .count()
}

/// A person who walks ahead, stops, turns back and walks past the team on
/// one side (`offset_m` beside the line of the walk out, positive left),
/// stops again behind it, and walks off ahead a second time, past the
/// team on the other side: the recorded pedestrians' walks that the
/// scenarios lack (issue 14). The person turns back with the team 1.5 m
/// behind, so the person walks through the team's line (beside its bar)
/// while the team is still facing the way out.
pub fn turn_back_legs(offset_m: f64) -> (Vec2, Vec<Leg>) {
    let v = Vec2::new;
    (
        v(1.5, 0.0),
        vec![
            Leg::To(v(9.0, 0.0)),
            Leg::Stand(3.0),
            Leg::To(v(6.0, offset_m)),
            Leg::To(v(-2.0, offset_m)),
            Leg::Stand(4.0),
            Leg::To(v(1.0, -offset_m)),
            Leg::To(v(12.0, -offset_m)),
            Leg::Stand(2.0),
        ],
    )
}
