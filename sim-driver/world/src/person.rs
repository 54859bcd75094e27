//! The simulated person: walks a route (roadmap or replayed track) with a
//! speed profile, and reacts to the protocol like a cooperative partner:
//! stops on wait, walks to their own goal on redirect (waiting for the
//! team when it is more than `REDIRECT_MAX_LEAD_M` away), follows the guide
//! path behind the team on role reversal, and resumes when the supervisor
//! returns to following.

use crate::route::{self, Polyline, Roadmap};
use crate::scenario::{check_track, read_track, RouteKind, Scenario, ScenarioError};
use crate::steer;
use crate::Vec2;

/// While the team drives the route of a redirect, the person walks on to
/// their destination but no farther than this from the team, metres: a
/// partner who sent their team around an obstacle waits for it to come
/// round instead of leaving it 20 m behind, where two-robot ranging at a
/// 1.2 m baseline no longer locates them.
pub const REDIRECT_MAX_LEAD_M: f64 = 8.0;

/// A person given a guide path joins it within this arc length of its
/// start (the team's position when the route was planned), metres.
const GUIDE_JOIN_M: f64 = 2.0;

/// What the person is doing.
#[derive(Clone, Debug, PartialEq)]
pub enum Activity {
    /// Before `start_delay_s`.
    Standing,
    Walking,
    /// Chose wait: stands still until the team rejoins.
    Waiting {
        since_s: f64,
    },
    /// Chose redirect: sent the team to a goal, walks on to their own
    /// destination, staying within `REDIRECT_MAX_LEAD_M` of the team.
    Redirecting,
    /// Chose role reversal: follows the guide path behind the team.
    FollowingGuide,
    /// Reached the end of the route.
    Arrived,
}

/// Off the route (stepping round an obstacle), the walker heads for the
/// route point this far ahead of their projection on it, metres.
const REJOIN_AHEAD_M: f64 = 1.0;

/// Back within this of the route, the walker is on it again, metres.
const ON_ROUTE_M: f64 = 0.02;

pub struct Person {
    pub position: Vec2,
    pub velocity: Vec2,
    pub radius: f64,
    pub activity: Activity,
    route: Polyline,
    s: f64,
    /// Stepped off the route to let an obstacle pass (`steer`).
    off_route: bool,
    /// Replayed walk and the replay clock.
    track: Option<Vec<(f64, Vec2)>>,
    track_t: f64,
    goal: Vec2,
    roadmap: Option<Roadmap>,
    guide: Option<Polyline>,
    /// Keep this far behind the formation centre along the guide path.
    guide_gap_m: f64,
    /// The person's arc length along the guide path.
    guide_s: f64,
    max_wait_s: f64,
    map: tandem_map::Map,
}

impl Person {
    pub fn new(scenario: &Scenario) -> Result<Self, ScenarioError> {
        let p = &scenario.person;
        let track = match &p.track {
            Some(path) => Some(read_track(path, &scenario.map)?),
            None if !p.track_points.is_empty() => {
                let points: Vec<(f64, Vec2)> = p
                    .track_points
                    .iter()
                    .map(|&[t, x, y]| (t, Vec2::new(x, y)))
                    .collect();
                check_track(&points, &scenario.map, |i| {
                    format!("person.track_points[{i}]")
                })
                .map_err(|message| ScenarioError::Invalid {
                    path: scenario.name.clone(),
                    message,
                })?;
                Some(points)
            }
            None => None,
        };
        let roadmap = Some(Roadmap::new(&scenario.map, 0.1, p.radius_m));
        let (route, start, goal) = if let Some(track) = &track {
            let pts: Vec<Vec2> = track.iter().map(|(_, q)| *q).collect();
            (
                Polyline::new(pts.clone()),
                pts[0],
                *pts.last().expect("track has 2+ points"),
            )
        } else {
            let mut pts = vec![p.start];
            let mut from = p.start;
            for &w in &p.waypoints {
                let leg = match (p.route, &roadmap) {
                    (RouteKind::Roadmap, Some(r)) => {
                        route::leg(&scenario.map, r, p.radius_m, from, w)
                    }
                    _ => vec![from, w],
                };
                pts.extend(leg.into_iter().skip(1));
                from = w;
            }
            let goal = *pts.last().expect("start is in");
            (Polyline::new(pts), p.start, goal)
        };
        Ok(Self {
            position: start,
            velocity: Vec2::zeros(),
            radius: p.radius_m,
            activity: Activity::Standing,
            route,
            s: 0.0,
            off_route: false,
            track,
            track_t: 0.0,
            goal,
            roadmap,
            guide: None,
            guide_gap_m: 1.5,
            guide_s: 0.0,
            max_wait_s: 60.0,
            map: scenario.map.clone(),
        })
    }

    pub fn goal(&self) -> Vec2 {
        self.goal
    }

    pub fn route(&self) -> &[Vec2] {
        &self.route.points
    }

    /// The person answers an alert with `wait`.
    pub fn wait(&mut self, t: f64) {
        self.activity = Activity::Waiting { since_s: t };
    }

    /// The person answers with `redirect`, sending the team to `team_goal`
    /// (paper 3.2: the robots navigate there on their own), and walks on to
    /// their own destination. Walking to `team_goal` instead would put the
    /// person on the end of the team's route, where the team drives into
    /// them.
    pub fn redirect(&mut self, team_goal: Vec2) {
        let _ = team_goal;
        let path = self.plan(self.position, self.goal);
        self.route = Polyline::new(path);
        self.s = 0.0;
        self.off_route = false;
        self.track = None;
        self.activity = Activity::Redirecting;
    }

    /// The person answers with `role reversal`; `guide` arrives later on
    /// the GuidePath service.
    pub fn follow_guide(&mut self) {
        self.activity = Activity::FollowingGuide;
    }

    /// A guide path (from the team's position when it was planned): the
    /// person joins it near its start, behind the team, and walks along it
    /// from there; following its arc length locally keeps a path that runs
    /// round a wall from snapping to its far side.
    pub fn set_guide(&mut self, path: Vec<Vec2>) {
        if path.len() >= 2 {
            let g = Polyline::new(path);
            self.guide_s = g.project_between(self.position, 0.0, GUIDE_JOIN_M);
            self.guide = Some(g);
        }
    }

    /// The supervisor is back to following: after a wait, walk on along
    /// the route where they stopped (every waypoint still ahead); after a
    /// redirect or a guided detour, re-plan to the destination.
    pub fn resume(&mut self) {
        match self.activity {
            Activity::Arrived | Activity::Walking | Activity::Standing => return,
            Activity::Waiting { .. } => {
                self.activity = Activity::Walking;
                return;
            }
            Activity::Redirecting | Activity::FollowingGuide => {}
        }
        let path = self.plan(self.position, self.goal);
        self.route = Polyline::new(path);
        self.s = 0.0;
        self.off_route = false;
        self.track = None;
        self.guide = None;
        self.activity = Activity::Walking;
    }

    /// The way from `from` to `to` as a walker takes it (`route::leg`).
    fn plan(&self, from: Vec2, to: Vec2) -> Vec<Vec2> {
        match &self.roadmap {
            Some(r) => route::leg(&self.map, r, self.radius, from, to),
            None => vec![from, to],
        }
    }

    /// Advances by `dt` at sim time `t`; `speed` is the profile's speed now,
    /// `team_center` the formation centre (for following the guide) and
    /// `others` the obstacles not in the map (moving, appeared), which a
    /// walker on their route steps round (`steer`).
    pub fn step<'a>(
        &mut self,
        t: f64,
        dt: f64,
        speed: f64,
        start_delay: f64,
        team_center: Vec2,
        others: impl Iterator<Item = steer::Other<'a>> + Clone,
    ) {
        let before = self.position;
        match self.activity.clone() {
            Activity::Standing => {
                self.dodge(dt, speed, others);
                if t >= start_delay {
                    self.activity = Activity::Walking;
                }
            }
            Activity::Redirecting if (self.position - team_center).norm() > REDIRECT_MAX_LEAD_M => {
                // The team is away on its own route: the person waits for it
                // rather than walking out of sight (and out of UWB range).
                self.dodge(dt, speed, others);
            }
            Activity::Walking | Activity::Redirecting => {
                if let Some(track) = &self.track {
                    self.track_t += dt;
                    let t0 = track[0].0;
                    self.position = interpolate(track, t0 + self.track_t);
                    if t0 + self.track_t >= track.last().expect("2+ points").0 {
                        self.activity = Activity::Arrived;
                    }
                } else {
                    self.walk_route(dt, speed, others);
                    if !self.off_route && self.s >= self.route.length() {
                        // Redirecting ends at the person's own destination too.
                        self.activity = Activity::Arrived;
                    }
                }
            }
            Activity::Waiting { since_s } => {
                self.dodge(dt, speed, others);
                if t - since_s > self.max_wait_s {
                    self.resume();
                }
            }
            Activity::FollowingGuide => {
                if let Some(g) = &self.guide {
                    let mine = self.guide_s;
                    let team = g.project(team_center);
                    let target = (team - self.guide_gap_m).max(mine);
                    let s = (mine + speed * dt).min(target);
                    if s > mine {
                        let (p, _) = g.at(s);
                        // Join the path smoothly from wherever the person stands.
                        let step = p - self.position;
                        let max = speed * dt;
                        self.position += if step.norm() > max {
                            step * (max / step.norm())
                        } else {
                            step
                        };
                        self.guide_s = g.project_between(self.position, mine, s);
                    }
                }
            }
            Activity::Arrived => self.dodge(dt, speed, others),
        }
        self.velocity = (self.position - before) / dt.max(1e-9);
    }

    /// One step along the route at `speed`: exactly on it while nothing
    /// is in the way; round an obstacle coming near at the velocity
    /// `steer::choose` picks, then back to the route `REJOIN_AHEAD_M`
    /// ahead.
    fn walk_route<'a>(
        &mut self,
        dt: f64,
        speed: f64,
        others: impl Iterator<Item = steer::Other<'a>> + Clone,
    ) {
        let step = speed * dt;
        let preferred = if self.off_route {
            let s = self
                .route
                .project_between(self.position, self.s, self.s + REJOIN_AHEAD_M);
            let towards = self.route.at(s + REJOIN_AHEAD_M).0 - self.position;
            self.s = s;
            towards * (speed / towards.norm().max(1e-9))
        } else {
            (self.route.at(self.s + step).0 - self.position) / dt.max(1e-9)
        };
        match steer::choose(
            &self.map,
            self.position,
            preferred,
            speed,
            self.radius,
            others,
        ) {
            None if !self.off_route => {
                self.s += step;
                self.position = self.route.at(self.s).0;
            }
            v => {
                self.position += v.unwrap_or(preferred) * dt;
                let s = self
                    .route
                    .project_between(self.position, self.s, self.s + REJOIN_AHEAD_M);
                let (on, _) = self.route.at(s);
                self.s = s;
                self.off_route = (on - self.position).norm() > ON_ROUTE_M;
                if !self.off_route {
                    self.position = on;
                }
            }
        }
    }

    /// A standing person steps out of the way of an obstacle coming at
    /// them (at up to their walking speed `speed`) and is then off their
    /// route until they walk on. A replayed walk is never changed.
    fn dodge<'a>(
        &mut self,
        dt: f64,
        speed: f64,
        others: impl Iterator<Item = steer::Other<'a>> + Clone,
    ) {
        if self.track.is_some() {
            return;
        }
        let still = Vec2::zeros();
        if let Some(v) = steer::choose(&self.map, self.position, still, speed, self.radius, others)
        {
            self.position += v * dt;
            self.off_route = true;
        }
    }

    pub fn arrived(&self) -> bool {
        self.activity == Activity::Arrived
    }
}

/// Linear interpolation in a `(t, position)` track, clamped at the ends.
pub fn interpolate(track: &[(f64, Vec2)], t: f64) -> Vec2 {
    if t <= track[0].0 {
        return track[0].1;
    }
    for w in track.windows(2) {
        let ((t0, p0), (t1, p1)) = (w[0], w[1]);
        if t <= t1 {
            let a = (t - t0) / (t1 - t0);
            return p0 + (p1 - p0) * a;
        }
    }
    track.last().expect("non-empty").1
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One step with the walk starting at 2 s and nothing but the map
    /// around.
    fn alone(p: &mut Person, t: f64, dt: f64, speed: f64, team: Vec2) {
        p.step(t, dt, speed, 2.0, team, std::iter::empty());
    }

    #[test]
    fn walks_the_route_at_the_profile_speed_then_arrives() {
        let s = Scenario::built_in("dropped-obstacle").unwrap();
        let mut p = Person::new(&s).unwrap();
        let dt = 0.02;
        let mut t = 0.0;
        while t < 10.0 {
            alone(&mut p, t, dt, 0.8, Vec2::new(0.0, 8.0));
            t += dt;
        }
        // 8 s of walking at 0.8 m/s from x = 3.5.
        assert!(
            (p.position.x - (3.5 + 0.8 * 8.0)).abs() < 0.05,
            "{:?}",
            p.position
        );
        assert!((p.velocity.norm() - 0.8).abs() < 1e-6);
        while t < 60.0 {
            alone(&mut p, t, dt, 0.8, Vec2::new(0.0, 8.0));
            t += dt;
        }
        assert!(p.arrived());
        assert!((p.position - Vec2::new(30.0, 8.0)).norm() < 1e-9);
    }

    #[test]
    fn on_redirect_walks_on_but_waits_for_a_team_left_far_behind() {
        let s = Scenario::built_in("dropped-obstacle").unwrap();
        let mut p = Person::new(&s).unwrap();
        let dt = 0.02;
        let mut t = 0.0;
        // Walk to x = 11.5 with the team close behind.
        while t < 12.0 {
            let team = p.position - Vec2::new(2.0, 0.0);
            alone(&mut p, t, dt, 0.8, team);
            t += dt;
        }
        p.redirect(Vec2::new(20.0, 3.0));
        let team = Vec2::new(p.position.x - 2.0, 8.0);
        while t < 40.0 {
            alone(&mut p, t, dt, 0.8, team);
            t += dt;
        }
        // The team stood still: the person stopped REDIRECT_MAX_LEAD_M ahead.
        let lead = (p.position - team).norm();
        assert!(
            (lead - REDIRECT_MAX_LEAD_M).abs() < 0.05,
            "{lead} m ahead of the team"
        );
        assert_eq!(p.velocity.norm(), 0.0);
        // The team comes round: the person walks on to the destination.
        while t < 80.0 {
            let team = p.position - Vec2::new(2.0, 0.0);
            alone(&mut p, t, dt, 0.8, team);
            t += dt;
        }
        assert!(p.arrived());
    }

    #[test]
    fn after_a_wait_the_route_goes_on_through_every_waypoint() {
        // perception: eight waypoints; the person waits on the first leg.
        let s = Scenario::built_in("perception").unwrap();
        let mut p = Person::new(&s).unwrap();
        let route = p.route().to_vec();
        let mut t = 0.0;
        for _ in 0..1000 {
            alone(&mut p, t, 0.02, 0.7, Vec2::zeros());
            t += 0.02;
        }
        p.wait(t);
        for _ in 0..100 {
            alone(&mut p, t, 0.02, 0.7, Vec2::zeros());
            t += 0.02;
        }
        p.resume();
        assert_eq!(p.route(), route.as_slice());
        // The second waypoint (16, 7) is still visited.
        let mut nearest = f64::INFINITY;
        while t < 200.0 && !p.arrived() {
            alone(&mut p, t, 0.02, 0.7, Vec2::zeros());
            nearest = nearest.min((p.position - Vec2::new(16.0, 7.0)).norm());
            t += 0.02;
        }
        assert!(nearest < 0.05, "passed (16, 7) at {nearest} m");
    }

    #[test]
    fn waits_then_resumes_towards_the_goal() {
        let s = Scenario::built_in("dropped-obstacle").unwrap();
        let mut p = Person::new(&s).unwrap();
        let mut t = 0.0;
        for _ in 0..500 {
            alone(&mut p, t, 0.02, 0.8, Vec2::zeros());
            t += 0.02;
        }
        p.wait(t);
        let here = p.position;
        for _ in 0..100 {
            alone(&mut p, t, 0.02, 0.8, Vec2::zeros());
            t += 0.02;
        }
        assert_eq!(p.position, here);
        p.resume();
        for _ in 0..100 {
            alone(&mut p, t, 0.02, 0.8, Vec2::zeros());
            t += 0.02;
        }
        assert!(p.position.x > here.x + 1.0);
    }

    #[test]
    fn follows_the_guide_behind_the_team() {
        let s = Scenario::built_in("dropped-obstacle").unwrap();
        let mut p = Person::new(&s).unwrap();
        p.follow_guide();
        p.set_guide(vec![Vec2::new(3.5, 8.0), Vec2::new(3.5, 14.0)]);
        let mut t = 0.0;
        // Team 3 m along the guide: the person goes up to 1.5 m behind it.
        for _ in 0..500 {
            p.step(t, 0.02, 1.0, 0.0, Vec2::new(3.5, 11.0), std::iter::empty());
            t += 0.02;
        }
        assert!((p.position.y - 9.5).abs() < 0.05, "{:?}", p.position);
    }

    #[test]
    fn follows_a_guide_round_a_wall_from_its_start_not_its_far_side() {
        // narrow-gap, seed 1: the route leads round the wall's upper end;
        // the person, before the gap, is about as near the route's last leg
        // (beyond the wall) as its first one.
        let s = Scenario::built_in("narrow-gap").unwrap();
        let mut p = Person::new(&s).unwrap();
        p.position = Vec2::new(19.33, 8.0);
        p.follow_guide();
        let guide = vec![
            Vec2::new(17.26, 7.99),
            Vec2::new(19.05, 14.35),
            Vec2::new(21.55, 13.85),
            Vec2::new(21.31, 8.25),
        ];
        p.set_guide(guide.clone());
        let g = Polyline::new(guide);
        let mut t = 0.0;
        let mut team_s: f64 = 1.5;
        for _ in 0..2000 {
            team_s = (team_s + 0.5 * 0.02).min(g.length());
            p.step(t, 0.02, 0.7, 0.0, g.at(team_s).0, std::iter::empty());
            t += 0.02;
        }
        // The team at the end of the route (14.8 m along): the person 1.5 m
        // behind it on the far side, having walked round, not through.
        assert!((team_s - g.length()).abs() < 1e-9);
        let mine = g.project(p.position);
        assert!(
            (mine - (g.length() - 1.5)).abs() < 0.1,
            "person at {:?}",
            p.position
        );
        assert!(p.position.x > 21.0, "person at {:?}", p.position);
    }

    #[test]
    fn track_interpolation_is_linear_and_clamped() {
        let tr = vec![(0.0, Vec2::new(0.0, 0.0)), (2.0, Vec2::new(2.0, 4.0))];
        assert_eq!(interpolate(&tr, 1.0), Vec2::new(1.0, 2.0));
        assert_eq!(interpolate(&tr, 5.0), Vec2::new(2.0, 4.0));
        assert_eq!(interpolate(&tr, -1.0), Vec2::new(0.0, 0.0));
    }
}
