//! The Foxglove scene of a run, in frame `world` (the map's x/y, z up):
//! robots as cylinders, the carried bar as a line through the robots, the
//! person estimate as a sphere (green when perception has the person,
//! amber coasting, red lost), the forecast tube as small spheres (every
//! [`TUBE_STEP_STRIDE`]th step, the first [`TUBE_PARTICLES`] particles)
//! with its per-step mean as a line, and the sensed obstacles. The
//! person's true position is the simulator's and crosses no service, so
//! it is not in the scene (it is in `trace.json`).
//!
//! `SceneState` keeps the newest of each input in fixed arrays (no heap per
//! sample); building a `SceneUpdate` allocates, at the scene's own rate.

use foxglove::messages::{
    Color, CubePrimitive, CylinderPrimitive, LinePrimitive, Point3, Pose, Quaternion, SceneEntity,
    SceneUpdate, SpherePrimitive, Timestamp, Vector3,
};
use tandem_pipeline::*;

/// Tube subsampling: every 4th forecast step...
pub const TUBE_STEP_STRIDE: usize = 4;
/// ...and at most this many particles of each.
pub const TUBE_PARTICLES: usize = 32;
const TUBE_MAX: usize = TUBE_PARTICLES * MAX_HORIZON.div_ceil(TUBE_STEP_STRIDE);

/// Robot disc radius drawn (DESIGN section 2).
const ROBOT_RADIUS_M: f64 = 0.30;
const PERSON_RADIUS_M: f64 = 0.25;

pub struct SceneState {
    pub t_sim: f64,
    n_robots: usize,
    robots: [[f64; 2]; MAX_ROBOTS],
    n_obstacles: usize,
    obstacles: [ObstacleMsg; MAX_OBSTACLES],
    fix: Option<([f64; 2], u32)>,
    n_tube: usize,
    tube: [[f32; 2]; TUBE_MAX],
    n_mean: usize,
    mean: [[f32; 2]; MAX_HORIZON],
}

impl Default for SceneState {
    fn default() -> Self {
        Self {
            t_sim: 0.0,
            n_robots: 0,
            robots: [[0.0; 2]; MAX_ROBOTS],
            n_obstacles: 0,
            obstacles: [ObstacleMsg::default(); MAX_OBSTACLES],
            fix: None,
            n_tube: 0,
            tube: [[0.0; 2]; TUBE_MAX],
            n_mean: 0,
            mean: [[0.0; 2]; MAX_HORIZON],
        }
    }
}

impl SceneState {
    pub fn frame(&mut self, f: &SensorFrame) {
        self.t_sim = f.header.t_sim;
        self.n_robots = (f.n_robots as usize).min(MAX_ROBOTS);
        for i in 0..self.n_robots {
            self.robots[i] = f.robots[i].position;
        }
        self.n_obstacles = (f.n_obstacles as usize).min(MAX_OBSTACLES);
        self.obstacles[..self.n_obstacles].copy_from_slice(&f.obstacles[..self.n_obstacles]);
    }

    pub fn fix(&mut self, f: &HumanFix) {
        self.fix = Some((f.position, f.status));
    }

    pub fn forecast(&mut self, f: &Forecast) {
        let (m, h) = (f.m as usize, (f.h as usize).min(MAX_HORIZON));
        let m = m.min(MAX_PARTICLES * MAX_HORIZON / h.max(1));
        self.n_tube = 0;
        for k in (0..h).step_by(TUBE_STEP_STRIDE) {
            for i in 0..m.min(TUBE_PARTICLES) {
                self.tube[self.n_tube] = f.particles[k * m + i];
                self.n_tube += 1;
            }
        }
        self.n_mean = h;
        self.mean[..h].copy_from_slice(&f.mean[..h]);
    }

    /// The scene now: the team, the person estimate, the forecast tube and
    /// the sensed obstacles, one entity each.
    pub fn update(&self) -> SceneUpdate {
        let ts = timestamp(self.t_sim);
        let entity = |id: &str| SceneEntity {
            timestamp: Some(ts),
            frame_id: "world".into(),
            id: id.into(),
            frame_locked: false,
            ..Default::default()
        };
        let mut team = entity("team");
        self.draw_team(&mut team);
        let mut person = entity("person_estimate");
        if let Some((p, status)) = self.fix {
            let color = match status {
                FIX_OK => rgba(0.1, 0.8, 0.2, 0.9),
                FIX_COASTING => rgba(1.0, 0.7, 0.0, 0.9),
                _ => rgba(0.9, 0.1, 0.1, 0.9),
            };
            person
                .spheres
                .push(sphere(p[0], p[1], 0.9, 2.0 * PERSON_RADIUS_M, color));
        }
        let mut tube = entity("forecast");
        self.draw_tube(&mut tube);
        let mut obstacles = entity("obstacles");
        self.draw_obstacles(&mut obstacles);
        SceneUpdate {
            deletions: Vec::new(),
            entities: vec![team, person, tube, obstacles],
        }
    }

    /// Robots as discs, the carried object as a line through them.
    fn draw_team(&self, team: &mut SceneEntity) {
        let robots = &self.robots[..self.n_robots];
        team.cylinders = robots
            .iter()
            .map(|p| CylinderPrimitive {
                pose: Some(pose(p[0], p[1], 0.2, 0.0)),
                size: Some(v3(2.0 * ROBOT_RADIUS_M, 2.0 * ROBOT_RADIUS_M, 0.4)),
                bottom_scale: 1.0,
                top_scale: 1.0,
                color: Some(rgba(0.2, 0.4, 0.9, 1.0)),
            })
            .collect();
        if robots.len() >= 2 {
            team.lines.push(line(
                robots.iter().map(|p| (p[0], p[1], 0.45)),
                0.08,
                rgba(0.6, 0.4, 0.2, 1.0),
                matches!(robots.len(), 3..),
            ));
        }
    }

    /// The tube's particles as small spheres, its mean as a line.
    fn draw_tube(&self, tube: &mut SceneEntity) {
        tube.spheres = self.tube[..self.n_tube]
            .iter()
            .map(|q| {
                sphere(
                    q[0].into(),
                    q[1].into(),
                    0.05,
                    0.06,
                    rgba(0.8, 0.2, 0.8, 0.5),
                )
            })
            .collect();
        if self.n_mean >= 2 {
            tube.lines.push(line(
                self.mean[..self.n_mean]
                    .iter()
                    .map(|q| (q[0].into(), q[1].into(), 0.05)),
                0.03,
                rgba(0.8, 0.2, 0.8, 1.0),
                false,
            ));
        }
    }

    /// Boxes as cubes, discs as cylinders.
    fn draw_obstacles(&self, obstacles: &mut SceneEntity) {
        for o in &self.obstacles[..self.n_obstacles] {
            let color = rgba(0.5, 0.5, 0.5, 0.9);
            if o.kind == OBSTACLE_BOX {
                obstacles.cubes.push(CubePrimitive {
                    pose: Some(pose(o.center[0], o.center[1], 0.5, o.angle)),
                    size: Some(v3(2.0 * o.size[0], 2.0 * o.size[1], 1.0)),
                    color: Some(color),
                });
            } else {
                obstacles.cylinders.push(CylinderPrimitive {
                    pose: Some(pose(o.center[0], o.center[1], 0.5, 0.0)),
                    size: Some(v3(2.0 * o.size[0], 2.0 * o.size[0], 1.0)),
                    bottom_scale: 1.0,
                    top_scale: 1.0,
                    color: Some(color),
                });
            }
        }
    }
}

fn timestamp(t_sim: f64) -> Timestamp {
    let ns = crate::channels::sim_ns(t_sim);
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

fn v3(x: f64, y: f64, z: f64) -> Vector3 {
    Vector3 { x, y, z }
}

/// A pose at (x, y, z) turned `yaw` about z.
fn pose(x: f64, y: f64, z: f64, yaw: f64) -> Pose {
    Pose {
        position: Some(v3(x, y, z)),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: (yaw / 2.0).sin(),
            w: (yaw / 2.0).cos(),
        }),
    }
}

fn rgba(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

fn sphere(x: f64, y: f64, z: f64, d: f64, color: Color) -> SpherePrimitive {
    SpherePrimitive {
        pose: Some(pose(x, y, z, 0.0)),
        size: Some(v3(d, d, d)),
        color: Some(color),
    }
}

fn line(
    points: impl Iterator<Item = (f64, f64, f64)>,
    thickness: f64,
    color: Color,
    closed: bool,
) -> LinePrimitive {
    let mut points: Vec<Point3> = points.map(|(x, y, z)| Point3 { x, y, z }).collect();
    if closed {
        if let Some(first) = points.first().copied() {
            points.push(first);
        }
    }
    LinePrimitive {
        r#type: foxglove::messages::line_primitive::Type::LineStrip as i32,
        pose: Some(pose(0.0, 0.0, 0.0, 0.0)),
        thickness,
        scale_invariant: false,
        points,
        color: Some(color),
        ..Default::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scene_shows_robots_bar_estimate_tube_and_obstacles() {
        let mut s = SceneState::default();
        let mut f: SensorFrame = unsafe { core::mem::zeroed() };
        f.header.t_sim = 1.5;
        f.n_robots = 2;
        f.robots[1].position = [1.2, 0.0];
        f.n_obstacles = 1;
        f.obstacles[0].size = [0.4, 0.0];
        s.frame(&f);
        let mut fix: HumanFix = unsafe { core::mem::zeroed() };
        fix.position = [3.0, 0.0];
        s.fix(&fix);
        let mut fc: Box<Forecast> = zeroed_box();
        fc.m = 256;
        fc.h = 20;
        s.forecast(&fc);
        let u = s.update();
        assert_eq!(u.entities[0].cylinders.len(), 2);
        assert_eq!(u.entities[0].lines.len(), 1);
        assert_eq!(u.entities[1].spheres.len(), 1);
        assert_eq!(u.entities[2].spheres.len(), 5 * TUBE_PARTICLES);
        assert_eq!(u.entities[3].cylinders.len(), 1);
        assert_eq!(u.entities[0].timestamp.unwrap().sec(), 1);
    }
}
