//! The seeded synthetic closed loop that `tandem-bench solver` and the
//! `solve_timing` example drive the planner with: a field of discs and
//! rotated boxes on both sides of a corridor (every fourth one moving
//! across it at 0.3 m/s), and a person weaving along it whose forecast tube
//! is Gaussian around a constant-velocity track. One definition, so the
//! bench's instances and the example's timings come from the same scenes.

use crate::{Map, Mode, Obstacle, PlanInput, Vec2};
use rand::Rng;
use rand_distr::{Distribution, Normal};

/// Where the obstacles of the field stand.
#[derive(Clone, Copy, Debug)]
pub struct FieldSpec {
    /// x of the first obstacle, m.
    pub first_x_m: f64,
    /// x spacing between consecutive obstacles, m.
    pub spacing_m: f64,
    /// Uniform jitter of x, ± m.
    pub jitter_x_m: f64,
    /// |y| of the two rows (even obstacles at +y, odd at −y), m.
    pub row_y_m: f64,
    /// Uniform jitter of y, ± m.
    pub jitter_y_m: f64,
}

/// `count` obstacles along +x: every third (from the second) a 1.0 × 0.6 m
/// box at a random angle, the rest discs of radius 0.35 m; every fourth
/// (from the fourth) moving towards the corridor's centre line at 0.3 m/s.
pub fn obstacle_field(rng: &mut impl Rng, count: usize, spec: &FieldSpec) -> Vec<Obstacle> {
    (0..count)
        .map(|j| {
            let x = spec.first_x_m
                + spec.spacing_m * j as f64
                + rng.random_range(-spec.jitter_x_m..spec.jitter_x_m);
            let y: f64 = if j % 2 == 0 {
                spec.row_y_m
            } else {
                -spec.row_y_m
            } + rng.random_range(-spec.jitter_y_m..spec.jitter_y_m);
            let velocity = if j % 4 == 3 {
                Vec2::new(0.0, -y.signum() * 0.3)
            } else {
                Vec2::zeros()
            };
            if j % 3 == 1 {
                Obstacle::Box {
                    center: Vec2::new(x, y),
                    half_extents: Vec2::new(0.5, 0.3),
                    angle: rng.random_range(0.0..1.5),
                    velocity,
                }
            } else {
                Obstacle::Disc {
                    center: Vec2::new(x, y),
                    radius: 0.35,
                    velocity,
                }
            }
        })
        .collect()
}

/// The robots of a team of `n` standing at the origin, bar along y, 1.2 m.
pub fn team_at_origin(n: usize) -> Vec<Vec2> {
    (0..n)
        .map(|i| Vec2::new(0.0, -0.6 + 1.2 * i as f64 / (n - 1).max(1) as f64))
        .collect()
}

/// The weaving person's velocity at sim time `t`, m/s.
pub fn person_velocity(t: f64) -> Vec2 {
    Vec2::new(0.9, 0.35 * (0.3 * t).sin())
}

/// Fills the forecast tube (`tube[k*m + i]`, H = `mean.len()` steps of
/// 0.1 s) with `m` particles Gaussian around the constant-velocity track
/// from `human` at `velocity` (σ 0.05 m + 0.02 m per step), and `mean`
/// with their means.
pub fn fill_tube(
    rng: &mut impl Rng,
    human: Vec2,
    velocity: Vec2,
    m: usize,
    tube: &mut [[f32; 2]],
    mean: &mut [[f32; 2]],
) {
    let normal = Normal::new(0.0, 1.0).expect("unit normal");
    for (k, mean_k) in mean.iter_mut().enumerate() {
        let c = human + velocity * (0.1 * (k + 1) as f64);
        let sd = 0.05 + 0.02 * (k + 1) as f64;
        let mut sum = Vec2::zeros();
        for i in 0..m {
            let p = c + Vec2::new(normal.sample(&mut *rng), normal.sample(&mut *rng)) * sd;
            sum += p;
            tube[k * m + i] = [p.x as f32, p.y as f32];
        }
        let s = sum / m as f64;
        *mean_k = [s.x as f32, s.y as f32];
    }
}

/// Moves every obstacle by its velocity over `dt`.
pub fn advance(obstacles: &mut [Obstacle], dt: f64) {
    for o in obstacles {
        let v = o.velocity();
        match o {
            Obstacle::Disc { center, .. } | Obstacle::Box { center, .. } => *center += v * dt,
        }
    }
}

/// The whole synthetic closed loop: the field, a team of `n` robots
/// standing at the origin, the person 1.6 m ahead weaving at
/// `person_velocity`, a fresh tube every cycle, everything moving by `dt`
/// per cycle.
pub struct ClosedLoop<R: Rng> {
    pub rng: R,
    pub map: Map,
    pub obstacles: Vec<Obstacle>,
    pub positions: Vec<Vec2>,
    pub u_prev: Vec<Vec2>,
    pub human: Vec2,
    pub human_velocity: Vec2,
    pub tube: Vec<[f32; 2]>,
    pub mean: Vec<[f32; 2]>,
    pub m: usize,
    pub t: f64,
    pub dt: f64,
    mode: Mode,
}

impl<R: Rng> ClosedLoop<R> {
    /// `h` steps of `m` particles; the field of `n_obstacles` is drawn from
    /// `rng` first.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        mut rng: R,
        map: Map,
        field: &FieldSpec,
        n_obstacles: usize,
        n_robots: usize,
        h: usize,
        m: usize,
        dt: f64,
    ) -> Self {
        let obstacles = obstacle_field(&mut rng, n_obstacles, field);
        Self {
            rng,
            map,
            obstacles,
            positions: team_at_origin(n_robots),
            u_prev: vec![Vec2::zeros(); n_robots],
            human: Vec2::new(1.6, 0.0),
            human_velocity: Vec2::zeros(),
            tube: vec![[0f32; 2]; h * m],
            mean: vec![[0f32; 2]; h],
            m,
            t: 0.0,
            dt,
            mode: Mode::Follow,
        }
    }

    /// This cycle's planner input, with a freshly drawn tube.
    pub fn input(&mut self) -> PlanInput<'_> {
        self.human_velocity = person_velocity(self.t);
        fill_tube(
            &mut self.rng,
            self.human,
            self.human_velocity,
            self.m,
            &mut self.tube,
            &mut self.mean,
        );
        PlanInput {
            t_sim: self.t,
            positions: &self.positions,
            velocities: &self.u_prev,
            u_prev: &self.u_prev,
            tube: &self.tube,
            m: self.m,
            mean: &self.mean,
            human_position: self.human,
            human_velocity: self.human_velocity,
            obstacles: &self.obstacles,
            map: &self.map,
            mode: &self.mode,
            deadline: None,
        }
    }

    /// The team applies `u0` for `dt`; the person and the obstacles move.
    pub fn advance(&mut self, u0: &[Vec2]) {
        for (p, u) in self.positions.iter_mut().zip(u0) {
            *p += u * self.dt;
        }
        self.u_prev.copy_from_slice(u0);
        self.human += self.human_velocity * self.dt;
        advance(&mut self.obstacles, self.dt);
        self.t += self.dt;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn the_field_alternates_rows_and_shapes_and_the_tube_is_centred() {
        let spec = FieldSpec {
            first_x_m: 3.0,
            spacing_m: 1.2,
            jitter_x_m: 0.4,
            row_y_m: 2.4,
            jitter_y_m: 0.3,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let field = obstacle_field(&mut rng, 8, &spec);
        assert_eq!(field.len(), 8);
        for (j, o) in field.iter().enumerate() {
            let (c, is_box) = match o {
                Obstacle::Box { center, .. } => (*center, true),
                Obstacle::Disc { center, .. } => (*center, false),
            };
            assert_eq!(is_box, j % 3 == 1, "{j}");
            assert_eq!(c.y > 0.0, j % 2 == 0, "{j}: {c:?}");
            assert!((c.x - 3.0 - 1.2 * j as f64).abs() <= 0.4, "{j}: {c:?}");
            assert_eq!(o.velocity().norm() > 0.0, j % 4 == 3, "{j}");
        }
        let (h, m) = (20, 256);
        let (mut tube, mut mean) = (vec![[0f32; 2]; h * m], vec![[0f32; 2]; h]);
        let v = person_velocity(0.0);
        fill_tube(&mut rng, Vec2::new(1.6, 0.0), v, m, &mut tube, &mut mean);
        for (k, mk) in mean.iter().enumerate() {
            let c = Vec2::new(1.6, 0.0) + v * (0.1 * (k + 1) as f64);
            let got = Vec2::new(mk[0] as f64, mk[1] as f64);
            assert!((got - c).norm() < 0.05, "step {k}: {got:?} vs {c:?}");
        }
    }
}
