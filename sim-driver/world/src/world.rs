//! The world the sim-driver owns: holonomic robots carrying a rigid bar or
//! table, the person, static/moving/appearing obstacles, the UWB sensor, and
//! collision bookkeeping. Pure and deterministic for a seed: the process
//! wrapper (`bin/sim-driver.rs`) only moves samples.

use crate::person::Person;
use crate::scenario::{Event, Scenario, ScenarioError};
use crate::uwb::{UwbConfigError, UwbModel};
use crate::Vec2;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tandem_map::footprint::{closest_on_core, core_rectangle, inside_core, point_velocity};
use tandem_map::{Footprint, Map, Shape};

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
    /// Robot N−1 less robot 0 at start.
    start_span: Vec2,
    /// The carried object grown by the robot radius.
    pub footprint: Footprint,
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
        let start_span = robots[n - 1].position - robots[0].position;
        Ok(Self {
            start_span,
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
            footprint: scenario.team.footprint(),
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

    /// The formation's front vector: the heading at start, turned as the
    /// object has turned since (from robot 0 to robot N−1); it keeps the
    /// side it faced when the object turns round.
    pub fn front(&self) -> Vec2 {
        let h = self.scenario.team.heading_deg.to_radians();
        let initial = Vec2::new(h.cos(), h.sin());
        let (Some(first), Some(last)) = (self.robots.first(), self.robots.last()) else {
            return initial;
        };
        let now = last.position - first.position;
        let start = self.start_span;
        if now.norm() < 1e-9 || start.norm() < 1e-9 {
            return initial;
        }
        // The rotation taking the span at start to the span now.
        let (cos, sin) = (now.dot(&start), start.perp(&now));
        let n = cos.hypot(sin);
        let (cos, sin) = (cos / n, sin / n);
        Vec2::new(
            cos * initial.x - sin * initial.y,
            sin * initial.x + cos * initial.y,
        )
    }

    /// The ends of the footprint core's axis now (`tandem_map::footprint`).
    pub fn axis(&self) -> (Vec2, Vec2) {
        let (first, last) = (self.robots[0], self.robots[self.robots.len() - 1]);
        self.footprint.axis(first.position, last.position)
    }

    /// Applies the drive for one step with the speed and acceleration limits.
    ///
    /// Robots on a bar: each robot ramps towards its own set-point within
    /// its limits, and the bar moves as the rigid motion nearest theirs
    /// (`move_rigidly`); the end robots' limits are the planner's, and
    /// the robots between them follow. Robots at a table (off one line):
    /// the team tracks the rigid motion (twist) its set-points describe,
    /// the twist scaled so that no robot exceeds the speed limit and its
    /// change so that none exceeds the acceleration limit (a coordinated
    /// team controller). Limiting each robot on its own and then
    /// projecting does not track a rigid command once robots sit off the
    /// line: each robot's limited step points its own way and the
    /// projection averages them, so a corner robot can keep its speed for
    /// many frames while commanded slower. On a bar the twist's uniform
    /// scaling is the slower of the two: it holds both ends to the rate
    /// of the one with more to change.
    pub fn drive(&mut self, drive: Drive<'_>) {
        if self.footprint.half_depth > 0.0 && self.robots.len() >= 3 {
            self.drive_twist(drive);
            return;
        }
        let (v_max, a_max, dt) = (
            self.scenario.team.v_max_mps,
            self.scenario.team.a_max_mps2,
            self.dt,
        );
        for (i, r) in self.robots.iter_mut().enumerate() {
            let mut target = set_point(drive, i);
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

    /// [`World::drive`] for a table: the set-points' rigid
    /// twist (least squares about the centre), within every robot's limits.
    fn drive_twist(&mut self, drive: Drive<'_>) {
        let (v_max, a_max, dt) = (
            self.scenario.team.v_max_mps,
            self.scenario.team.a_max_mps2,
            self.dt,
        );
        let n = self.robots.len();
        let c = self.center();
        let twist_of = |v: &dyn Fn(usize) -> Vec2| {
            let mean = (0..n).map(v).sum::<Vec2>() / n as f64;
            let (mut num, mut den) = (0.0, 0.0);
            for (i, r) in self.robots.iter().enumerate() {
                let o = r.position - c;
                num += o.perp(&(v(i) - mean));
                den += o.norm_squared();
            }
            (mean, if den > 1e-12 { num / den } else { 0.0 })
        };
        let at = |(v, w): (Vec2, f64), o: Vec2| v + Vec2::new(-w * o.y, w * o.x);
        let fastest = |(v, w): (Vec2, f64)| {
            self.robots
                .iter()
                .map(|r| at((v, w), r.position - c).norm())
                .fold(0.0, f64::max)
        };
        let (v_now, w_now) = twist_of(&|i| self.robots[i].velocity);
        let (mut v_to, mut w_to) = twist_of(&|i| set_point(drive, i));
        let top = fastest((v_to, w_to));
        if top > v_max {
            (v_to, w_to) = (v_to * (v_max / top), w_to * (v_max / top));
        }
        let change = (v_to - v_now, w_to - w_now);
        let most = fastest(change);
        let scale = if most > a_max * dt {
            a_max * dt / most
        } else {
            1.0
        };
        let twist = (v_now + change.0 * scale, w_now + change.1 * scale);
        for r in &mut self.robots {
            r.velocity = at(twist, r.position - c);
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
                    let b = self.person.position;
                    let c = self.center();
                    let towards = (b - c) / (b - c).norm().max(1e-9);
                    let a = c + towards * (self.scenario.team.depth_m() / 2.0);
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
            // The object's footprint, exactly: its core (the bar's axis or
            // the table's rectangle) within a robot radius of a shape.
            let (a, b) = self.axis();
            let half_depth = self.footprint.half_depth;
            let d = if half_depth == 0.0 {
                let mut d = self.map().segment_distance(a, b);
                for (s, _) in self.sensed() {
                    d = d.min(s.segment_distance(a, b));
                }
                d
            } else {
                let (center, half, angle) = core_rectangle(a, b, half_depth);
                let mut d = self.map().rect_distance(center, half, angle);
                for (s, _) in self.sensed() {
                    d = d.min(s.rect_distance(center, half, angle));
                }
                d
            };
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
        footprint_approach_mps(&self.footprint, &self.robots, self.person.position)
    }

    /// How fast the person moves towards the footprint point nearest them,
    /// m/s (positive: towards the team).
    pub fn person_approach_mps(&self) -> f64 {
        let near = nearest_footprint_point(&self.footprint, &self.robots, self.person.position);
        -self
            .person
            .velocity
            .dot(&near.towards.unwrap_or_else(Vec2::zeros))
    }

    /// Distance between the person's disc and the formation footprint
    /// (the object's core grown by the robot radius), metres; negative
    /// when they overlap.
    pub fn team_person_distance(&self) -> f64 {
        let near = nearest_footprint_point(&self.footprint, &self.robots, self.person.position);
        near.distance - self.scenario.team.robot_radius_m - self.person.radius
    }
}

/// Robot `i`'s set-point under `drive` (a missing or non-finite one is 0).
fn set_point(drive: Drive<'_>, i: usize) -> Vec2 {
    let target = match drive {
        Drive::Velocities(v) => v.get(i).copied().unwrap_or_else(Vec2::zeros),
        Drive::Brake => Vec2::zeros(),
    };
    if target.x.is_finite() && target.y.is_finite() {
        target
    } else {
        Vec2::zeros()
    }
}

/// A team-person contact frame is the team's fault when its footprint
/// moves towards the person faster than this, m/s; otherwise the person
/// walked into a team that stood or moved away.
pub const AT_FAULT_APPROACH_MPS: f64 = 0.05;

/// The velocity of the footprint point nearest the person, projected on
/// the unit vector from that point to the person's centre, m/s (positive:
/// towards the person). The point's velocity is its rigid-body velocity
/// (from robot 0's and robot N−1's). With the person's centre inside a
/// table's core the direction is the nearest side's outward normal (motion
/// along it takes the person deeper); exactly on a bar's axis it is
/// undefined and the point's whole speed counts.
pub fn footprint_approach_mps(footprint: &Footprint, robots: &[Robot], person: Vec2) -> f64 {
    let near = nearest_footprint_point(footprint, robots, person);
    match near.towards {
        Some(u) => near.velocity.dot(&u),
        None => near.velocity.norm(),
    }
}

/// The core point nearest the person.
struct Nearest {
    /// Distance from the core to the person's centre, m (negative inside).
    distance: f64,
    velocity: Vec2,
    /// Unit vector from the point to the person; with the person's centre
    /// inside the core, the nearest side's outward normal (the direction
    /// in which the core's motion takes the person deeper); `None` exactly
    /// on a bar's axis.
    towards: Option<Vec2>,
}

/// The footprint core's point nearest `person`, its velocity and the unit
/// vector from it to the person.
fn nearest_footprint_point(footprint: &Footprint, robots: &[Robot], person: Vec2) -> Nearest {
    let (Some(first), Some(last)) = (robots.first(), robots.last()) else {
        return Nearest {
            distance: f64::INFINITY,
            velocity: Vec2::zeros(),
            towards: None,
        };
    };
    let (a, b) = footprint.axis(first.position, last.position);
    let (va, vb) = footprint.axis_velocity(first.velocity, last.velocity);
    let (coords, point) = closest_on_core(a, b, footprint.half_depth, person);
    let velocity = point_velocity(coords, va, vb);
    if let Some((normal, depth)) = inside_core(a, b, footprint.half_depth, person) {
        // The person's centre inside a table's core (they walked through
        // its edge): moving along the nearest side's outward normal takes
        // that side farther past them, deeper. Counting any motion as
        // approach made a table that backed away or dodged a person who
        // walked into it at fault in every such frame.
        return Nearest {
            distance: -depth,
            velocity,
            towards: Some(normal),
        };
    }
    let to_person = person - point;
    let d = to_person.norm();
    Nearest {
        distance: d,
        velocity,
        towards: (d >= 1e-9).then(|| to_person / d),
    }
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

    /// `nominal` with four robots at the corners of a 1.2 x 0.8 m table.
    fn table_world() -> World {
        let text = crate::scenario::BUILT_IN[0].1.replacen(
            "[team]",
            "[team]\nobject = \"table\"\nrobots = 4",
            1,
        );
        World::new(Scenario::parse(&text, "table.toml", None).unwrap(), 50.0, 7).unwrap()
    }

    #[test]
    fn a_table_touches_what_comes_within_a_robot_radius_of_its_rectangle() {
        let mut w = table_world();
        // Heading +x, centre (2, 8): corners at x 1.6 and 2.4, y 7.4 and 8.6.
        let c = w.center();
        let corners = w.robots.iter().map(|r| r.position - c).collect::<Vec<_>>();
        for (p, q) in corners
            .iter()
            .zip([(0.4, -0.6), (0.4, 0.6), (-0.4, 0.6), (-0.4, -0.6)])
        {
            assert!((p - Vec2::new(q.0, q.1)).norm() < 1e-12, "{p:?}");
        }
        let disc = |p: Vec2, radius: f64| Shape::Disc { center: p, radius };
        // A small disc under the middle of the table, far from every robot:
        // under the object, a contact; a bar would pass over it.
        w.appeared.push(disc(c, 0.05));
        assert!(w.contact().bar_obstacle && !w.contact().robot_obstacle);
        // Beside the back edge: within the robot radius of the rectangle,
        // then just beyond it.
        w.appeared[0] = disc(c + Vec2::new(-0.4 - 0.2995 - 0.001, 0.0), 0.001);
        assert!(w.contact().bar_obstacle);
        w.appeared[0] = disc(c + Vec2::new(-0.4 - 0.302 - 0.001, 0.0), 0.001);
        assert!(!w.contact().bar_obstacle);
        // The person 1 m in front of the front edge: 1 m less both radii.
        w.appeared.clear();
        w.person.position = c + Vec2::new(0.4 + 1.0, 0.1);
        let expected = 1.0 - 0.3 - w.person.radius;
        assert!((w.team_person_distance() - expected).abs() < 1e-12);
        // Standing under the table: overlap, by how deep they stand.
        w.person.position = c + Vec2::new(0.3, 0.0);
        assert!(w.team_person_distance() < -0.3 && w.contact().team_person);
    }

    #[test]
    fn a_table_turns_as_one_body_and_its_front_turns_with_it() {
        let mut w = table_world();
        let shape = |w: &World| {
            let c = w.center();
            w.robots
                .iter()
                .map(|r| (r.position - c).norm())
                .collect::<Vec<_>>()
        };
        let before = shape(&w);
        // Front robots pushed left, back robots right: the table yaws left.
        let v = [
            Vec2::new(0.0, 0.3),
            Vec2::new(0.0, 0.3),
            Vec2::new(0.0, -0.3),
            Vec2::new(0.0, -0.3),
        ];
        for _ in 0..100 {
            w.drive(Drive::Velocities(&v));
        }
        for (x, y) in before.iter().zip(shape(&w)) {
            assert!((x - y).abs() < 1e-9);
        }
        let f = w.front();
        assert!(f.y > 0.3 && (f.norm() - 1.0).abs() < 1e-12, "{f:?}");
        // The front is the direction from the back edge to the front edge.
        let back = (w.robots[2].position + w.robots[3].position) / 2.0;
        let front = (w.robots[0].position + w.robots[1].position) / 2.0;
        assert!(((front - back).normalize() - f).norm() < 1e-9);
    }

    #[test]
    fn a_table_tracks_a_rigid_command_within_every_robots_limits() {
        let mut w = table_world();
        // A rigid command: 0.5 m/s forward while turning at 0.8 rad/s (the
        // far corners would need more than 0.8 m/s).
        let command = |w: &World| {
            let c = w.center();
            w.robots
                .iter()
                .map(|r| {
                    let o = r.position - c;
                    Vec2::new(0.5, 0.0) + Vec2::new(-o.y, o.x) * 0.8
                })
                .collect::<Vec<_>>()
        };
        // The team's twist: centre velocity and yaw rate.
        let twist = |w: &World| {
            let (r0, r2) = (w.robots[0], w.robots[2]);
            let (d, dv) = (r2.position - r0.position, r2.velocity - r0.velocity);
            (w.center_velocity(), d.perp(&dv) / d.norm_squared())
        };
        let mut before = twist(&w);
        for step in 0..200 {
            let cmd = command(&w);
            let c = w.center();
            let offsets = w.robots.iter().map(|r| r.position - c).collect::<Vec<_>>();
            w.drive(Drive::Velocities(&cmd));
            let now = twist(&w);
            for (r, o) in w.robots.iter().zip(offsets) {
                assert!(r.velocity.norm() <= 0.8 + 1e-9, "step {step}: {r:?}");
                // The twist's change at each robot (where it was): within
                // a_max · dt.
                let change = now.0 - before.0 + Vec2::new(-o.y, o.x) * (now.1 - before.1);
                assert!(
                    change.norm() <= 1.0 * 0.02 + 1e-9,
                    "step {step}: {change:?}"
                );
            }
            before = now;
        }
        // At the limit: the fastest robot near 0.8 m/s, the team turning
        // and driving in the commanded proportion (the twist scaled down).
        let fastest = w
            .robots
            .iter()
            .map(|r| r.velocity.norm())
            .fold(0.0, f64::max);
        assert!(fastest > 0.75 && fastest <= 0.8 + 1e-9, "{fastest}");
        let (v, yaw) = twist(&w);
        assert!((yaw / v.norm() - 0.8 / 0.5).abs() < 0.03, "{v:?} {yaw}");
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
        let bar = Footprint::bar(0.3);
        // Bar along y from (0, -0.6) to (0, 0.6), translating at 0.5 m/s
        // along +x: a person ahead is approached at 0.5 m/s, one behind is
        // left at 0.5 m/s, one beside the bar's end is not approached.
        let team = [robot(0.0, -0.6, 0.5, 0.0), robot(0.0, 0.6, 0.5, 0.0)];
        assert!((footprint_approach_mps(&bar, &team, Vec2::new(0.5, 0.2)) - 0.5).abs() < 1e-12);
        assert!((footprint_approach_mps(&bar, &team, Vec2::new(-0.5, 0.0)) + 0.5).abs() < 1e-12);
        assert!(footprint_approach_mps(&bar, &team, Vec2::new(0.0, 1.2)).abs() < 1e-12);
        // Driving along the bar axis towards a person on its extension (the
        // issue's case): the near robot end approaches at the full speed.
        let along = [robot(0.0, -0.6, 0.0, 0.6), robot(0.0, 0.6, 0.0, 0.6)];
        assert!((footprint_approach_mps(&bar, &along, Vec2::new(0.0, 1.3)) - 0.6).abs() < 1e-12);
        // Turning about the centre: robot 1 moves at -0.3 m/s in x, robot 0
        // at +0.3; a person in front of robot 1's end is left behind, one in
        // front of robot 0's end is approached, one in front of the centre
        // sees no motion.
        let turn = [robot(0.0, -0.6, 0.3, 0.0), robot(0.0, 0.6, -0.3, 0.0)];
        assert!((footprint_approach_mps(&bar, &turn, Vec2::new(0.5, 0.6)) + 0.3).abs() < 1e-12);
        assert!((footprint_approach_mps(&bar, &turn, Vec2::new(0.5, -0.6)) - 0.3).abs() < 1e-12);
        assert!(footprint_approach_mps(&bar, &turn, Vec2::new(0.5, 0.0)).abs() < 1e-12);
        // Half way to the end: the interpolated 0.15 m/s.
        assert!((footprint_approach_mps(&bar, &turn, Vec2::new(0.5, -0.3)) - 0.15).abs() < 1e-12);
        // A person centred on the bar: the point's whole speed.
        assert!((footprint_approach_mps(&bar, &team, Vec2::new(0.0, 0.0)) - 0.5).abs() < 1e-12);
        assert_eq!(footprint_approach_mps(&bar, &[], Vec2::zeros()), 0.0);
    }

    #[test]
    fn a_person_inside_a_tables_core_is_approached_only_by_motion_that_takes_them_deeper() {
        // table-4: 1.2 x 0.8 m facing +x, centre (1.6, 10): the core spans
        // x 1.2-2.0. The person's centre 0.1 m behind the front edge.
        let mut w = world("table-4");
        let person = Vec2::new(1.9, 10.1);
        let drive = |w: &mut World, vx: f64, vy: f64| {
            for r in &mut w.robots {
                r.velocity = Vec2::new(vx, vy);
            }
        };
        // Backing away: the front edge passes back over them, out.
        drive(&mut w, -0.5, 0.0);
        let a = footprint_approach_mps(&w.footprint, &w.robots, person);
        assert!((a + 0.5).abs() < 1e-9, "{a}");
        // Driving on: deeper.
        drive(&mut w, 0.5, 0.0);
        let a = footprint_approach_mps(&w.footprint, &w.robots, person);
        assert!((a - 0.5).abs() < 1e-9, "{a}");
        // Sliding sideways along the front edge: neither.
        drive(&mut w, 0.0, 0.5);
        let a = footprint_approach_mps(&w.footprint, &w.robots, person);
        assert!(a.abs() < 1e-9, "{a}");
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
