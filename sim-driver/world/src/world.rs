//! The world the sim-driver owns: holonomic robots carrying a rigid bar,
//! the person, static/moving/appearing obstacles, the UWB sensor, and
//! collision bookkeeping. Pure and deterministic for a seed: the process
//! wrapper (`bin/sim-driver.rs`) only moves samples.

use crate::person::Person;
use crate::scenario::{Event, Scenario, ScenarioError};
use crate::uwb::{UwbConfigError, UwbModel};
use crate::Vec2;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tandem_map::{Map, Shape};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Robot {
    pub position: Vec2,
    pub velocity: Vec2,
}

/// A moving obstacle's state.
#[derive(Clone, Debug)]
pub struct Mover {
    pub shape: Shape,
    pub velocity: Vec2,
    waypoints: Vec<Vec2>,
    next: usize,
    speed: f64,
    from_s: f64,
}

/// What the robots are told to do this step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Drive<'a> {
    /// Track these velocity set-points (m/s per robot).
    Velocities(&'a [Vec2]),
    /// Ramp to a stop at the acceleration limit.
    Brake,
}

/// Collision state of one step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Contact {
    pub robot_obstacle: bool,
    pub bar_obstacle: bool,
    pub team_person: bool,
    pub robot_robot: bool,
}

impl Contact {
    pub fn any(&self) -> bool {
        self.robot_obstacle || self.bar_obstacle || self.team_person || self.robot_robot
    }
}

#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error(transparent)]
    Uwb(#[from] UwbConfigError),
}

pub struct World {
    pub scenario: Scenario,
    pub dt: f64,
    pub k: u64,
    pub t: f64,
    pub robots: Vec<Robot>,
    pub person: Person,
    pub movers: Vec<Mover>,
    /// Obstacles that appeared during the run.
    pub appeared: Vec<Shape>,
    pending: Vec<Event>,
    pub uwb: UwbModel,
    pub rng: ChaCha8Rng,
    /// Ranges of the last frame: `(robot id, range, nlos)`; `None` = dropout.
    pub last_ranges: Vec<Option<(f64, bool)>>,
}

impl World {
    pub fn new(scenario: Scenario, rate_hz: f64, seed: u64) -> Result<Self, WorldError> {
        let person = Person::new(&scenario)?;
        let uwb = UwbModel::new(scenario.uwb.clone())?;
        let robots = scenario
            .initial_robots()
            .into_iter()
            .map(|p| Robot {
                position: p,
                velocity: Vec2::zeros(),
            })
            .collect::<Vec<_>>();
        let movers = scenario
            .moving
            .iter()
            .map(|m| Mover {
                shape: m.obstacle.clone(),
                velocity: Vec2::zeros(),
                waypoints: m.waypoints.clone(),
                next: 0,
                speed: m.speed_mps,
                from_s: m.from_s,
            })
            .zip(scenario.moving.iter())
            .map(|(mut mv, m)| {
                if mv.waypoints.is_empty() {
                    mv.velocity = m.velocity;
                }
                mv
            })
            .collect();
        let mut pending = scenario.events.clone();
        pending.sort_by(|a, b| a.at_s().total_cmp(&b.at_s()));
        pending.reverse();
        let n = robots.len();
        Ok(Self {
            dt: 1.0 / rate_hz,
            k: 0,
            t: 0.0,
            robots,
            person,
            movers,
            appeared: Vec::new(),
            pending,
            uwb,
            rng: ChaCha8Rng::seed_from_u64(seed),
            last_ranges: vec![None; n],
            scenario,
        })
    }

    pub fn map(&self) -> &Map {
        &self.scenario.map
    }

    /// Formation centre (mean of the robots).
    pub fn center(&self) -> Vec2 {
        self.robots.iter().map(|r| r.position).sum::<Vec2>() / self.robots.len() as f64
    }

    pub fn center_velocity(&self) -> Vec2 {
        self.robots.iter().map(|r| r.velocity).sum::<Vec2>() / self.robots.len() as f64
    }

    /// The formation's front vector: across the bar, towards the person at
    /// start; it keeps the side it faced before when the bar turns.
    pub fn front(&self) -> Vec2 {
        let h = self.scenario.team.heading_deg.to_radians();
        let initial = Vec2::new(h.cos(), h.sin());
        if self.robots.len() < 2 {
            return initial;
        }
        let bar = self.robots[self.robots.len() - 1].position - self.robots[0].position;
        let n = bar.norm();
        if n < 1e-9 {
            return initial;
        }
        // Robot 0 on the right of the travel direction at start: front is
        // the bar rotated by -90 degrees.
        Vec2::new(bar.y, -bar.x) / n
    }

    /// Applies the drive for one step with the speed and acceleration limits.
    pub fn drive(&mut self, drive: Drive<'_>) {
        let (v_max, a_max, dt) = (
            self.scenario.team.v_max_mps,
            self.scenario.team.a_max_mps2,
            self.dt,
        );
        for (i, r) in self.robots.iter_mut().enumerate() {
            let mut target = match drive {
                Drive::Velocities(v) => v.get(i).copied().unwrap_or_else(Vec2::zeros),
                Drive::Brake => Vec2::zeros(),
            };
            if !(target.x.is_finite() && target.y.is_finite()) {
                target = Vec2::zeros();
            }
            if target.norm() > v_max {
                target *= v_max / target.norm();
            }
            let dv = target - r.velocity;
            let max_dv = a_max * dt;
            let dv = if dv.norm() > max_dv {
                dv * (max_dv / dv.norm())
            } else {
                dv
            };
            r.velocity += dv;
        }
        self.move_rigidly(dt);
    }

    /// The robots hold a rigid bar (DESIGN section 2): they move as one
    /// rigid body. The limited set-points are projected onto the nearest
    /// rigid motion (least squares: centre velocity `v` = mean, yaw rate
    /// `omega` = sum r_i x (v_i - v) / sum |r_i|^2 with r_i the offsets from
    /// the centre), and the offsets are rotated exactly, so the bar keeps
    /// its length and the robots never squeeze together or pull apart.
    fn move_rigidly(&mut self, dt: f64) {
        let n = self.robots.len();
        if n < 2 {
            for r in &mut self.robots {
                r.position += r.velocity * dt;
            }
            return;
        }
        let c = self.robots.iter().map(|r| r.position).sum::<Vec2>() / n as f64;
        let v = self.robots.iter().map(|r| r.velocity).sum::<Vec2>() / n as f64;
        let (mut num, mut den) = (0.0, 0.0);
        for r in &self.robots {
            let o = r.position - c;
            let dv = r.velocity - v;
            num += o.x * dv.y - o.y * dv.x;
            den += o.norm_squared();
        }
        let omega = if den > 1e-12 { num / den } else { 0.0 };
        let (sin, cos) = (omega * dt).sin_cos();
        let c_new = c + v * dt;
        for r in &mut self.robots {
            let o = r.position - c;
            r.velocity = v + Vec2::new(-omega * o.y, omega * o.x);
            r.position = c_new + Vec2::new(cos * o.x - sin * o.y, sin * o.x + cos * o.y);
        }
    }

    /// Advances the person, the obstacles and the events by one step.
    pub fn advance(&mut self) {
        self.k += 1;
        self.t = self.k as f64 * self.dt;
        let (t, dt) = (self.t, self.dt);
        let speed = self.scenario.person_speed_at(t);
        let center = self.center();
        let others = self
            .movers
            .iter()
            .map(|m| {
                let moving = t >= m.from_s;
                (&m.shape, if moving { m.velocity } else { Vec2::zeros() })
            })
            .chain(self.appeared.iter().map(|s| (s, Vec2::zeros())));
        self.person.step(
            t,
            dt,
            speed,
            self.scenario.person.start_delay_s,
            center,
            others,
        );
        for m in &mut self.movers {
            if t < m.from_s {
                continue;
            }
            if !m.waypoints.is_empty() {
                m.velocity = Vec2::zeros();
                if let Some(&w) = m.waypoints.get(m.next) {
                    let c = m.shape.center();
                    let d = w - c;
                    if d.norm() <= m.speed * dt {
                        m.next += 1;
                    }
                    if d.norm() > 1e-9 {
                        m.velocity = d / d.norm() * m.speed;
                    }
                }
            }
            m.shape = m.shape.translated(m.velocity * dt);
        }
        while self.pending.last().is_some_and(|e| e.at_s() <= t) {
            let e = self.pending.pop().expect("checked");
            let shape = match e {
                Event::Appear { obstacle, .. } => obstacle,
                Event::AppearBetween {
                    fraction,
                    half_extents,
                    ..
                } => {
                    let a = self.center();
                    let b = self.person.position;
                    let d = b - a;
                    let angle = d.y.atan2(d.x);
                    Shape::Box {
                        center: a + d * fraction,
                        half_extents,
                        angle,
                    }
                }
            };
            self.appeared.push(shape);
        }
    }

    /// Every obstacle the robots can sense now besides the static map.
    pub fn sensed(&self) -> impl Iterator<Item = (&Shape, Vec2)> {
        self.movers
            .iter()
            .map(|m| (&m.shape, m.velocity))
            .chain(self.appeared.iter().map(|s| (s, Vec2::zeros())))
    }

    /// Draws this frame's UWB ranges.
    pub fn measure(&mut self) {
        let tag = self.person.position;
        for (i, r) in self.robots.iter().enumerate() {
            self.last_ranges[i] = self
                .uwb
                .measure(&mut self.rng, i as u32, tag, r.position)
                .map(|m| (m.range_m, m.nlos));
        }
    }

    fn clearance(&self, p: Vec2) -> f64 {
        let mut d = self.map().distance(p);
        for (s, _) in self.sensed() {
            d = d.min(s.distance(p));
        }
        d
    }

    /// Collision state now: robot discs and the bar capsule (exact, the
    /// axis's distance) against every obstacle and wall, the team against the person, robots with each other.
    pub fn contact(&self) -> Contact {
        let rr = self.scenario.team.robot_radius_m;
        let mut c = Contact::default();
        for r in &self.robots {
            if self.clearance(r.position) < rr {
                c.robot_obstacle = true;
            }
        }
        for i in 0..self.robots.len() {
            for j in i + 1..self.robots.len() {
                if (self.robots[i].position - self.robots[j].position).norm() < 2.0 * rr - 1e-9 {
                    c.robot_robot = true;
                }
            }
        }
        if self.robots.len() >= 2 {
            // The bar's capsule, exactly: its axis against every shape.
            let (a, b) = (
                self.robots[0].position,
                self.robots[self.robots.len() - 1].position,
            );
            let mut d = self.map().segment_distance(a, b);
            for (s, _) in self.sensed() {
                d = d.min(s.segment_distance(a, b));
            }
            if d < rr {
                c.bar_obstacle = true;
            }
        }
        if self.team_person_distance() < 0.0 {
            c.team_person = true;
        }
        c
    }

    /// How fast the footprint moves towards the person, m/s: see
    /// [`footprint_approach_mps`].
    pub fn team_approach_mps(&self) -> f64 {
        footprint_approach_mps(&self.robots, self.person.position)
    }

    /// How fast the person moves towards the footprint point nearest them,
    /// m/s (positive: towards the team).
    pub fn person_approach_mps(&self) -> f64 {
        let (_, _, u) = nearest_footprint_point(&self.robots, self.person.position);
        -self.person.velocity.dot(&u.unwrap_or_else(Vec2::zeros))
    }

    /// Distance between the person's disc and the formation footprint
    /// (capsule along the bar), metres; negative when they overlap.
    pub fn team_person_distance(&self) -> f64 {
        let h = self.person.position;
        let rr = self.scenario.team.robot_radius_m;
        let d = if self.robots.len() >= 2 {
            let (a, b) = (
                self.robots[0].position,
                self.robots[self.robots.len() - 1].position,
            );
            let e = b - a;
            let t = ((h - a).dot(&e) / e.norm_squared().max(1e-12)).clamp(0.0, 1.0);
            (a + e * t - h).norm()
        } else {
            (self.robots[0].position - h).norm()
        };
        d - rr - self.person.radius
    }
}

/// A team-person contact frame is the team's fault when its footprint
/// moves towards the person faster than this, m/s; otherwise the person
/// walked into a team that stood or moved away.
pub const AT_FAULT_APPROACH_MPS: f64 = 0.05;

/// The velocity of the footprint point nearest the person, projected on
/// the unit vector from that point to the person's centre, m/s (positive:
/// towards the person). The footprint is the capsule between the first
/// and the last robot; the point's velocity is interpolated between the
/// two robots' velocities along the bar (exact for the rigid bar). With the
/// person's centre on the bar itself the direction is undefined and the
/// point's whole speed counts.
pub fn footprint_approach_mps(robots: &[Robot], person: Vec2) -> f64 {
    match nearest_footprint_point(robots, person) {
        (_, velocity, Some(u)) => velocity.dot(&u),
        (_, velocity, None) => velocity.norm(),
    }
}

/// The footprint point nearest `person`, its velocity (interpolated along
/// the bar) and the unit vector from it to the person (`None` when the
/// person's centre is on the bar or there are no robots).
fn nearest_footprint_point(robots: &[Robot], person: Vec2) -> (Vec2, Vec2, Option<Vec2>) {
    let (Some(first), Some(last)) = (robots.first(), robots.last()) else {
        return (person, Vec2::zeros(), None);
    };
    let e = last.position - first.position;
    let f = if e.norm_squared() > 1e-12 {
        ((person - first.position).dot(&e) / e.norm_squared()).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let point = first.position + e * f;
    let velocity = first.velocity * (1.0 - f) + last.velocity * f;
    let to_person = person - point;
    let d = to_person.norm();
    (point, velocity, (d >= 1e-9).then(|| to_person / d))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn world(name: &str) -> World {
        World::new(Scenario::built_in(name).unwrap(), 50.0, 7).unwrap()
    }

    /// Walking every built-in scenario's route alone (the team stands), the
    /// person never touches an obstacle, keeps `PERSON_CLEARANCE_M` from
    /// the static map wherever the map leaves that much room at their
    /// place (everywhere but in a gap narrower than that), and passes
    /// moving and appeared obstacles with room to spare.
    #[test]
    fn the_person_keeps_clear_of_every_obstacle() {
        use crate::route::PERSON_CLEARANCE_M;
        for name in Scenario::built_in_names() {
            let mut w = world(name);
            let r = w.person.radius;
            let (mut static_min, mut other_min) = (f64::INFINITY, f64::INFINITY);
            let steps = (w.scenario.duration_s * 50.0) as usize;
            for _ in 0..steps {
                w.drive(Drive::Brake);
                w.advance();
                let p = w.person.position;
                let d = w.map().distance(p) - r;
                // The room the map leaves across the person's place: the
                // largest clearance within 1 m.
                let room = (0..16)
                    .map(|i| {
                        let a = i as f64 * std::f64::consts::PI / 8.0;
                        w.map().distance(p + Vec2::new(a.cos(), a.sin())) - r
                    })
                    .fold(d, f64::max);
                if room >= PERSON_CLEARANCE_M + 1.0 {
                    static_min = static_min.min(d);
                }
                assert!(d >= 0.0, "{name}: the person touches the map at {p:?}");
                for (s, _) in w.sensed() {
                    other_min = other_min.min(s.distance(p) - r);
                }
            }
            assert!(
                static_min >= PERSON_CLEARANCE_M - 0.05,
                "{name}: {static_min} m from the map in open space"
            );
            assert!(
                other_min >= 0.2,
                "{name}: {other_min} m from a moving obstacle"
            );
        }
    }

    #[test]
    fn robots_respect_speed_and_acceleration_limits() {
        let mut w = world("nominal");
        let cmd = vec![Vec2::new(5.0, 0.0); 2];
        w.drive(Drive::Velocities(&cmd));
        // One step at a_max = 1 m/s² and dt = 0.02 s.
        assert!((w.robots[0].velocity.norm() - 0.02).abs() < 1e-12);
        for _ in 0..200 {
            w.drive(Drive::Velocities(&cmd));
        }
        assert!((w.robots[0].velocity.norm() - 0.8).abs() < 1e-12);
        // Braking from 0.8 m/s takes 0.8 s at 1 m/s².
        for _ in 0..39 {
            w.drive(Drive::Brake);
        }
        assert!(w.robots[0].velocity.norm() > 0.0);
        w.drive(Drive::Brake);
        assert!(w.robots[0].velocity.norm() < 1e-9);
    }

    #[test]
    fn the_bar_is_rigid_under_conflicting_commands() {
        let mut w = world("nominal");
        let bar = |w: &World| (w.robots[1].position - w.robots[0].position).norm();
        let w0 = bar(&w);
        // Robots driven towards each other: the bar holds, the centre stays.
        let squeeze = [Vec2::new(0.0, 0.8), Vec2::new(0.0, -0.8)];
        let c0 = w.center();
        for _ in 0..200 {
            w.drive(Drive::Velocities(&squeeze));
        }
        assert!((bar(&w) - w0).abs() < 1e-9, "bar {}", bar(&w));
        assert!((w.center() - c0).norm() < 1e-9);
        // Opposite sideways commands turn the bar about its centre.
        let turn = [Vec2::new(-0.5, 0.0), Vec2::new(0.5, 0.0)];
        for _ in 0..50 {
            w.drive(Drive::Velocities(&turn));
        }
        assert!((bar(&w) - w0).abs() < 1e-9);
        assert!((w.center() - c0).norm() < 1e-9);
        let e = w.robots[1].position - w.robots[0].position;
        assert!(e.x.abs() > 0.1, "the bar did not turn: {e:?}");
        // A common command translates the team.
        let go = [Vec2::new(0.8, 0.0); 2];
        for _ in 0..100 {
            w.drive(Drive::Velocities(&go));
        }
        assert!(w.center().x - c0.x > 1.0);
        assert!((bar(&w) - w0).abs() < 1e-9);
    }

    #[test]
    fn the_bar_touches_what_comes_within_a_robot_radius_of_its_axis() {
        // nominal: robots at (2, 7.4) and (2, 8.6), radius 0.3 m. A 1 mm
        // disc 0.3005 m from the axis, between two of the 5 cm samples a
        // sampled bar would take: its edge is inside the capsule (0.2995 m),
        // the nearest sample's distance is not (0.3005 m).
        let mut w = world("nominal");
        let (a, b) = (w.robots[0].position, w.robots[1].position);
        let at = a + (b - a) * (0.625 / 1.2);
        let shape = |x: f64| Shape::Disc {
            center: at + Vec2::new(x, 0.0),
            radius: 0.001,
        };
        w.appeared.push(shape(0.3005));
        assert!(w.contact().bar_obstacle);
        assert!(!w.contact().robot_obstacle);
        w.appeared[0] = shape(0.302);
        assert!(!w.contact().bar_obstacle);
    }

    #[test]
    fn nan_commands_are_treated_as_zero() {
        let mut w = world("nominal");
        w.drive(Drive::Velocities(&[
            Vec2::new(f64::NAN, 0.0),
            Vec2::new(0.0, f64::INFINITY),
        ]));
        assert!(w
            .robots
            .iter()
            .all(|r| r.position.x.is_finite() && r.velocity.norm() == 0.0));
    }

    #[test]
    fn dropped_obstacle_appears_between_team_and_person() {
        let mut w = world("dropped-obstacle");
        while w.t < 14.05 {
            w.advance();
        }
        assert_eq!(w.appeared.len(), 1);
        let c = w.appeared[0].center();
        assert!(c.x > w.center().x && c.x < w.person.position.x, "{c:?}");
    }

    #[test]
    fn collisions_are_detected() {
        let mut w = world("narrow-gap");
        assert!(!w.contact().any());
        // Put the bar across the wall.
        w.robots[0].position = Vec2::new(19.5, 6.0);
        w.robots[1].position = Vec2::new(20.5, 6.0);
        let c = w.contact();
        assert!(c.bar_obstacle);
        // Person inside the team's footprint.
        w.person.position = Vec2::new(20.0, 6.1);
        assert!(w.contact().team_person);
    }

    #[test]
    fn the_approach_is_measured_at_the_footprint_point_nearest_the_person() {
        let robot = |x: f64, y: f64, vx: f64, vy: f64| Robot {
            position: Vec2::new(x, y),
            velocity: Vec2::new(vx, vy),
        };
        // Bar along y from (0, -0.6) to (0, 0.6), translating at 0.5 m/s
        // along +x: a person ahead is approached at 0.5 m/s, one behind is
        // left at 0.5 m/s, one beside the bar's end is not approached.
        let team = [robot(0.0, -0.6, 0.5, 0.0), robot(0.0, 0.6, 0.5, 0.0)];
        assert!((footprint_approach_mps(&team, Vec2::new(0.5, 0.2)) - 0.5).abs() < 1e-12);
        assert!((footprint_approach_mps(&team, Vec2::new(-0.5, 0.0)) + 0.5).abs() < 1e-12);
        assert!(footprint_approach_mps(&team, Vec2::new(0.0, 1.2)).abs() < 1e-12);
        // Driving along the bar axis towards a person on its extension (the
        // issue's case): the near robot end approaches at the full speed.
        let along = [robot(0.0, -0.6, 0.0, 0.6), robot(0.0, 0.6, 0.0, 0.6)];
        assert!((footprint_approach_mps(&along, Vec2::new(0.0, 1.3)) - 0.6).abs() < 1e-12);
        // Turning about the centre: robot 1 moves at -0.3 m/s in x, robot 0
        // at +0.3; a person in front of robot 1's end is left behind, one in
        // front of robot 0's end is approached, one in front of the centre
        // sees no motion.
        let turn = [robot(0.0, -0.6, 0.3, 0.0), robot(0.0, 0.6, -0.3, 0.0)];
        assert!((footprint_approach_mps(&turn, Vec2::new(0.5, 0.6)) + 0.3).abs() < 1e-12);
        assert!((footprint_approach_mps(&turn, Vec2::new(0.5, -0.6)) - 0.3).abs() < 1e-12);
        assert!(footprint_approach_mps(&turn, Vec2::new(0.5, 0.0)).abs() < 1e-12);
        // Half way to the end: the interpolated 0.15 m/s.
        assert!((footprint_approach_mps(&turn, Vec2::new(0.5, -0.3)) - 0.15).abs() < 1e-12);
        // A person centred on the bar: the point's whole speed.
        assert!((footprint_approach_mps(&team, Vec2::new(0.0, 0.0)) - 0.5).abs() < 1e-12);
        assert_eq!(footprint_approach_mps(&[], Vec2::zeros()), 0.0);
    }

    #[test]
    fn front_vector_points_towards_travel_at_start() {
        let w = world("nominal");
        assert!((w.front() - Vec2::new(1.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn movers_move() {
        let mut w = world("fast-human");
        let m = w.scenario.moving[0].clone();
        let c0 = w.movers[0].shape.center();
        // Still until `from_s`, then 1 s at the scripted velocity.
        let steps = ((m.from_s + 1.0) * 50.0).round() as usize;
        for _ in 0..steps {
            w.advance();
        }
        let c1 = w.movers[0].shape.center();
        assert!(m.velocity.norm() > 0.1);
        // Within one 20 ms step of the start time.
        let one_step = m.velocity.norm() * 0.02 + 1e-9;
        assert!(
            (c1 - (c0 + m.velocity)).norm() <= one_step,
            "{c0:?} -> {c1:?}"
        );
    }
}
