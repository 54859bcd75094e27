//! Problem data of the optimal control problem (DESIGN section 5): what is
//! fixed during one solve. Decision variables are the velocities
//! `u(k, i)`, stored at `((k * n_robots) + i) * 2 + axis`; positions follow by
//! integration `p(k+1) = p(k) + dt · u(k)`.

use serde::{Deserialize, Serialize};
use tandem_map::{Map, Shape, Vec2};

/// An obstacle the planner must keep the formation capsule away from,
/// predicted forward with its constant velocity. The serialised form is the
/// instance-file schema (DESIGN section 5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "shape", rename_all = "lowercase", deny_unknown_fields)]
pub enum Obstacle {
    Disc {
        center: Vec2,
        radius: f64,
        #[serde(default = "zero")]
        velocity: Vec2,
    },
    /// Rectangle of half sizes `half_extents`, rotated by `angle` radians.
    Box {
        center: Vec2,
        half_extents: Vec2,
        #[serde(default)]
        angle: f64,
        #[serde(default = "zero")]
        velocity: Vec2,
    },
}

fn zero() -> Vec2 {
    Vec2::zeros()
}

impl Obstacle {
    /// Centre at `t` seconds from now.
    pub fn center_at(&self, t: f64) -> Vec2 {
        match self {
            Obstacle::Disc {
                center, velocity, ..
            }
            | Obstacle::Box {
                center, velocity, ..
            } => center + velocity * t,
        }
    }

    pub fn velocity(&self) -> Vec2 {
        match self {
            Obstacle::Disc { velocity, .. } | Obstacle::Box { velocity, .. } => *velocity,
        }
    }

    /// Radius of a disc around the centre that holds the whole shape.
    pub fn bounding_radius(&self) -> f64 {
        match self {
            Obstacle::Disc { radius, .. } => *radius,
            Obstacle::Box { half_extents, .. } => half_extents.norm(),
        }
    }

    pub fn is_finite(&self) -> bool {
        let f = |v: &Vec2| v.x.is_finite() && v.y.is_finite();
        match self {
            Obstacle::Disc {
                center,
                radius,
                velocity,
            } => f(center) && f(velocity) && radius.is_finite() && *radius > 0.0,
            Obstacle::Box {
                center,
                half_extents,
                angle,
                velocity,
            } => {
                f(center)
                    && f(velocity)
                    && f(half_extents)
                    && angle.is_finite()
                    && half_extents.x > 0.0
                    && half_extents.y > 0.0
            }
        }
    }

    /// A static map shape as a planner obstacle. Polygons become their
    /// axis-aligned bounding box: conservative (the box holds the polygon)
    /// and needs no allocation per cycle.
    pub fn from_shape(shape: &Shape) -> Obstacle {
        match shape {
            Shape::Disc { center, radius } => Obstacle::Disc {
                center: *center,
                radius: *radius,
                velocity: zero(),
            },
            Shape::Box {
                center,
                half_extents,
                angle,
            } => Obstacle::Box {
                center: *center,
                half_extents: *half_extents,
                angle: *angle,
                velocity: zero(),
            },
            Shape::Polygon { .. } => {
                let (lo, hi) = shape.aabb();
                Obstacle::Box {
                    center: (lo + hi) / 2.0,
                    half_extents: ((hi - lo) / 2.0).sup(&Vec2::new(1e-6, 1e-6)),
                    angle: 0.0,
                    velocity: zero(),
                }
            }
        }
    }
}

/// Thickness of the boxes standing for the workspace walls, m. Thick enough
/// that no capsule step can tunnel through.
const WALL_THICKNESS_M: f64 = 2.0;

/// The four workspace walls of `map` as boxes outside its bounds.
pub fn wall_boxes(map: &Map) -> [Obstacle; 4] {
    let (lo, hi) = (
        Vec2::new(map.min[0], map.min[1]),
        Vec2::new(map.max[0], map.max[1]),
    );
    let mid = (lo + hi) / 2.0;
    let half = (hi - lo) / 2.0;
    let t = WALL_THICKNESS_M / 2.0;
    let b = |center: Vec2, half_extents: Vec2| Obstacle::Box {
        center,
        half_extents,
        angle: 0.0,
        velocity: zero(),
    };
    [
        b(Vec2::new(lo.x - t, mid.y), Vec2::new(t, half.y + 2.0 * t)),
        b(Vec2::new(hi.x + t, mid.y), Vec2::new(t, half.y + 2.0 * t)),
        b(Vec2::new(mid.x, lo.y - t), Vec2::new(half.x + 2.0 * t, t)),
        b(Vec2::new(mid.x, hi.y + t), Vec2::new(half.x + 2.0 * t, t)),
    ]
}

/// Scalar weights of one solve (mode-dependent: wait mode swaps `w_e`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CostWeights {
    pub w_u: f64,
    pub w_rate: f64,
    /// Tracking weight: `w_e`, or `w_rendezvous` in wait mode.
    pub w_track: f64,
    pub w_f: f64,
    /// Zero for the baseline controller.
    pub q_risk: f64,
    pub r_total: f64,
    pub hinge_eps: f64,
}

/// Everything fixed during one solve except the particle tube, which is
/// borrowed (see [`Tube`]).
#[derive(Clone, Debug)]
pub struct Problem {
    pub n_robots: usize,
    pub horizon: usize,
    pub dt: f64,
    /// Positions now, one per robot.
    pub p0: Vec<Vec2>,
    /// Last applied velocity `u_{−1}`, one per robot.
    pub u_prev: Vec<Vec2>,
    /// `p_ref(k+1)` for k = 0..H−1.
    pub reference: Vec<Vec2>,
    /// Desired robot N−1 minus robot 0 at step k+1.
    pub formation_offset: Vec<Vec2>,
    pub weights: CostWeights,
    pub v_max: f64,
    pub a_max: f64,
    /// Footprint radius (= robot radius): the core grown by it.
    pub robot_radius: f64,
    /// Half depth of the footprint's core as a fraction of the distance
    /// between the two planned points (`tandem_map::footprint`): 0 for a
    /// bar (a capsule), > 0 for a table (a rounded rectangle).
    pub half_depth: f64,
    pub margin: f64,
    pub obstacles: Vec<Obstacle>,
    /// Baseline only: constant-velocity human prediction at step k+1 for
    /// the hard distance constraint `|p_com − p_h| ≥ r_total`.
    pub human_cv: Vec<Vec2>,
    pub hard_human_constraint: bool,
}

impl Problem {
    /// Zeroed problem of the given size with room for `obstacle_capacity`
    /// obstacles, so later fills do not allocate.
    pub fn new(n_robots: usize, horizon: usize, obstacle_capacity: usize) -> Self {
        let z = Vec2::zeros();
        Self {
            n_robots,
            horizon,
            dt: 0.1,
            p0: vec![z; n_robots],
            u_prev: vec![z; n_robots],
            reference: vec![z; horizon],
            formation_offset: vec![z; horizon],
            weights: CostWeights {
                w_u: 1.0,
                w_rate: 0.0,
                w_track: 0.0,
                w_f: 0.0,
                q_risk: 0.0,
                r_total: 1.0,
                hinge_eps: 0.05,
            },
            v_max: 1.0,
            a_max: 1.0,
            robot_radius: 0.3,
            half_depth: 0.0,
            margin: 0.0,
            obstacles: Vec::with_capacity(obstacle_capacity),
            human_cv: vec![z; horizon],
            hard_human_constraint: false,
        }
    }

    pub fn n_vars(&self) -> usize {
        2 * self.n_robots * self.horizon
    }
}

/// The forecast particles, borrowed without copy: `data[k * m + i]` is
/// particle i at step k+1 (k = 0..H−1).
#[derive(Clone, Copy, Debug)]
pub struct Tube<'a> {
    pub data: &'a [[f32; 2]],
    pub m: usize,
}

impl Tube<'_> {
    pub fn empty() -> Tube<'static> {
        Tube { data: &[], m: 0 }
    }
}

/// Index of `u(k, i)` axis 0.
#[inline]
pub fn var(n_robots: usize, k: usize, i: usize) -> usize {
    (k * n_robots + i) * 2
}

/// Integrates positions: `pos[k * N + i]` = robot i at step k+1.
pub fn integrate(prob: &Problem, u: &[f64], pos: &mut [Vec2]) {
    let n = prob.n_robots;
    for i in 0..n {
        let mut p = prob.p0[i];
        for k in 0..prob.horizon {
            let j = var(n, k, i);
            p += Vec2::new(u[j], u[j + 1]) * prob.dt;
            pos[k * n + i] = p;
        }
    }
}
