//! Scenario files (TOML): the map, the team's start, the person's route and
//! speed, moving obstacles, scripted events, the sensor noise and the
//! scripted answers to alerts. The shipped scenarios live in `scenarios/`
//! at the repository root and are built into the binary, so
//! `--scenario NAME` works anywhere; `--scenario-file PATH` reads a user's.

use crate::uwb::UwbConfig;
use crate::Vec2;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tandem_map::{Map, Shape};

/// The scenarios shipped with tandem, by name.
pub const BUILT_IN: &[(&str, &str)] = &[
    ("nominal", include_str!("../../../scenarios/nominal.toml")),
    (
        "narrow-gap",
        include_str!("../../../scenarios/narrow-gap.toml"),
    ),
    (
        "dropped-obstacle",
        include_str!("../../../scenarios/dropped-obstacle.toml"),
    ),
    (
        "fast-human",
        include_str!("../../../scenarios/fast-human.toml"),
    ),
    (
        "integrated",
        include_str!("../../../scenarios/integrated.toml"),
    ),
    (
        "perception",
        include_str!("../../../scenarios/perception.toml"),
    ),
    ("bar-3", include_str!("../../../scenarios/bar-3.toml")),
    ("table-4", include_str!("../../../scenarios/table-4.toml")),
];

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// The run ends after this much sim time at the latest, seconds.
    pub duration_s: f64,
    pub map: Map,
    pub team: Team,
    pub person: Person,
    #[serde(default)]
    pub moving: Vec<MovingObstacle>,
    #[serde(default)]
    pub events: Vec<Event>,
    #[serde(default)]
    pub uwb: UwbConfig,
    #[serde(default)]
    pub answers: Answers,
    #[serde(default)]
    pub task: Task,
    /// What the supervisor should notice, for `tandem eval` and `soak`.
    #[serde(default)]
    pub expect: Vec<Expectation>,
}

/// A trigger the scripted difficulty should raise: `kind` ("D_cost",
/// "D_prog" or "D_gap") at or after `after_s`, within `within_s`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Expectation {
    pub trigger: String,
    pub after_s: f64,
    #[serde(default = "default_within")]
    pub within_s: f64,
}

fn default_within() -> f64 {
    30.0
}

/// What the team carries (`[team] object`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ObjectKind {
    /// A bar across the direction of travel, the robots on it
    /// (`bar_length_m`).
    #[default]
    Bar,
    /// A rectangular table, its long side across the direction of travel
    /// (`table_size_m`), the robots at its corners or along its edges.
    Table,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Team {
    pub robots: usize,
    /// Formation centre at start, metres.
    pub center: Vec2,
    /// Direction the formation faces (the object's long side is across
    /// it), degrees.
    pub heading_deg: f64,
    pub object: ObjectKind,
    pub bar_length_m: f64,
    /// A table's length (across the direction of travel) and depth (along
    /// it), metres.
    pub table_size_m: [f64; 2],
    /// Robot centres in the object's frame (`[x, y]`, metres: `x` across
    /// travel towards the left, `y` forward, the object's centre at the
    /// origin), one per robot, on the object: a bar's robots on its axis,
    /// a table's on its edges. Empty: derived (see [`Team::layout`]).
    pub positions_m: Vec<[f64; 2]>,
    pub robot_radius_m: f64,
    pub v_max_mps: f64,
    pub a_max_mps2: f64,
}

impl Default for Team {
    fn default() -> Self {
        Self {
            robots: 2,
            center: Vec2::new(2.0, 5.0),
            heading_deg: 0.0,
            object: ObjectKind::Bar,
            bar_length_m: 1.2,
            table_size_m: [1.2, 0.8],
            positions_m: Vec::new(),
            robot_radius_m: 0.3,
            v_max_mps: 0.8,
            a_max_mps2: 1.0,
        }
    }
}

impl Team {
    /// The object's length across the direction of travel, metres.
    pub fn length_m(&self) -> f64 {
        match self.object {
            ObjectKind::Bar => self.bar_length_m,
            ObjectKind::Table => self.table_size_m[0],
        }
    }

    /// The object's depth along the direction of travel, metres (0 for a
    /// bar).
    pub fn depth_m(&self) -> f64 {
        match self.object {
            ObjectKind::Bar => 0.0,
            ObjectKind::Table => self.table_size_m[1],
        }
    }

    /// The robots' centres in the object's frame: `positions_m`, or
    /// derived. A bar's robots are evenly spaced from its right end
    /// (robot 0) to its left end. A table's go round its edges from the
    /// front right corner: two robots at the front corners; three add the
    /// middle of the back edge; four take the four corners (front right,
    /// front left, back left, back right); five and six add the middles of
    /// the front and then the back edge.
    pub fn layout(&self) -> Vec<[f64; 2]> {
        if !self.positions_m.is_empty() {
            return self.positions_m.clone();
        }
        let n = self.robots;
        let (hx, hy) = (self.length_m() / 2.0, self.depth_m() / 2.0);
        match self.object {
            ObjectKind::Bar if n == 1 => vec![[0.0, 0.0]],
            ObjectKind::Bar => (0..n)
                .map(|i| [self.bar_length_m * (i as f64 / (n - 1) as f64 - 0.5), 0.0])
                .collect(),
            ObjectKind::Table => {
                let (fr, fm, fl) = ([-hx, hy], [0.0, hy], [hx, hy]);
                let (bl, bm, br) = ([hx, -hy], [0.0, -hy], [-hx, -hy]);
                match n {
                    0 => vec![],
                    1 => vec![[0.0, 0.0]],
                    2 => vec![fr, fl],
                    3 => vec![fr, fl, bm],
                    4 => vec![fr, fl, bl, br],
                    5 => vec![fr, fm, fl, bl, br],
                    _ => vec![fr, fm, fl, bl, bm, br],
                }
            }
        }
    }

    /// The team's footprint (`tandem_map::footprint`).
    pub fn footprint(&self) -> tandem_map::Footprint {
        tandem_map::Footprint::of_layout(
            &self.layout(),
            self.length_m(),
            self.depth_m(),
            self.robot_radius_m,
        )
    }

    /// One check after another: the object's sizes, the robots on it and
    /// apart from each other.
    fn validate(&self) -> Result<(), String> {
        let t = self;
        if !(1..=tandem_pipeline::MAX_ROBOTS).contains(&t.robots) {
            return Err(format!(
                "team.robots must be 1..={}, got {}",
                tandem_pipeline::MAX_ROBOTS,
                t.robots
            ));
        }
        let positive = [
            ("team.bar_length_m", t.bar_length_m),
            ("team.robot_radius_m", t.robot_radius_m),
            ("team.v_max_mps", t.v_max_mps),
            ("team.a_max_mps2", t.a_max_mps2),
            ("team.table_size_m", t.table_size_m[0]),
            ("team.table_size_m", t.table_size_m[1]),
        ];
        for (k, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{k} must be > 0, got {v}"));
            }
        }
        if t.object == ObjectKind::Table && t.robots < 2 {
            return Err(format!(
                "team: a table needs at least 2 robots, team.robots is {}",
                t.robots
            ));
        }
        if !t.positions_m.is_empty() && t.positions_m.len() != t.robots {
            return Err(format!(
                "team.positions_m has {} positions for team.robots = {}",
                t.positions_m.len(),
                t.robots
            ));
        }
        let (hx, hy) = (t.length_m() / 2.0, t.depth_m() / 2.0);
        let eps = 1e-6;
        for (i, &[x, y]) in t.positions_m.iter().enumerate() {
            let within = x.abs() <= hx + eps && y.abs() <= hy + eps;
            let on_edge = (x.abs() - hx).abs() <= eps || (y.abs() - hy).abs() <= eps;
            let on = match t.object {
                ObjectKind::Bar => within,
                ObjectKind::Table => within && on_edge,
            };
            if !(x.is_finite() && y.is_finite() && on) {
                let object = match t.object {
                    ObjectKind::Bar => format!("the {} m bar (|x| <= {hx}, y = 0)", t.bar_length_m),
                    ObjectKind::Table => format!(
                        "the edges of the {} x {} m table (|x| = {hx} or |y| = {hy}, within it)",
                        t.table_size_m[0], t.table_size_m[1]
                    ),
                };
                return Err(format!(
                    "team.positions_m[{i}] = [{x}, {y}] is off the object: robots sit on {object}"
                ));
            }
        }
        if t.robots >= 2 && t.object == ObjectKind::Bar && t.positions_m.is_empty() {
            // Evenly spaced on the bar: neighbours' discs must not overlap.
            let spacing = t.bar_length_m / (t.robots - 1) as f64;
            if spacing < 2.0 * t.robot_radius_m - 1e-9 {
                return Err(format!(
                    "team: {} robots of radius {} m on a {} m bar overlap (centres {:.3} m \
                     apart, discs need {} m); make team.bar_length_m at least {} or use \
                     fewer robots",
                    t.robots,
                    t.robot_radius_m,
                    t.bar_length_m,
                    spacing,
                    2.0 * t.robot_radius_m,
                    (2e3 * t.robot_radius_m * (t.robots - 1) as f64).ceil() / 1e3
                ));
            }
        }
        let layout = t.layout();
        for i in 0..layout.len() {
            for j in i + 1..layout.len() {
                let d = (layout[i][0] - layout[j][0]).hypot(layout[i][1] - layout[j][1]);
                if d < 2.0 * t.robot_radius_m - 1e-9 {
                    let key = match (t.positions_m.is_empty(), t.object) {
                        (false, _) => "team.positions_m",
                        (true, ObjectKind::Bar) => "team.bar_length_m",
                        (true, ObjectKind::Table) => "team.table_size_m",
                    };
                    return Err(format!(
                        "team: robots {i} and {j} of radius {} m overlap (centres {d:.3} m \
                         apart, discs need {} m); change {key} or use fewer robots",
                        t.robot_radius_m,
                        2.0 * t.robot_radius_m
                    ));
                }
            }
        }
        if !(t.center.x.is_finite() && t.center.y.is_finite() && t.heading_deg.is_finite()) {
            return Err("team.center and team.heading_deg must be finite".into());
        }
        Ok(())
    }
}

/// How the person's route is made from the waypoints.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum RouteKind {
    /// A* on the Voronoi roadmap of the free space between waypoints.
    #[default]
    Roadmap,
    /// Straight segments between the waypoints.
    Direct,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpeedChange {
    /// From this sim time on…
    pub from_s: f64,
    /// …the person walks at this speed, m/s.
    pub speed_mps: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Person {
    pub start: Vec2,
    /// Route waypoints after `start`; the last one is the goal.
    pub waypoints: Vec<Vec2>,
    pub route: RouteKind,
    /// A recorded walk (CSV `t,x,y`, relative to the scenario file) to
    /// replay instead of the waypoints.
    pub track: Option<PathBuf>,
    /// A recorded walk given in the scenario itself, `[t, x, y]` per sample
    /// (seconds, metres), the same as a track file's lines; e.g. made by
    /// `tandem eval --tracks` from a pedestrian data set. At most one of
    /// `track` and `track_points`.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub track_points: Vec<[f64; 3]>,
    pub speed_mps: f64,
    pub speed_profile: Vec<SpeedChange>,
    /// The person starts walking after this delay, seconds.
    pub start_delay_s: f64,
    pub radius_m: f64,
}

impl Default for Person {
    fn default() -> Self {
        Self {
            start: Vec2::new(3.5, 5.0),
            waypoints: Vec::new(),
            route: RouteKind::Roadmap,
            track: None,
            track_points: Vec::new(),
            speed_mps: 1.0,
            speed_profile: Vec::new(),
            start_delay_s: 2.0,
            radius_m: 0.25,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MovingObstacle {
    /// A disc or a box; its `center` is the position at `from_s`.
    pub obstacle: Shape,
    /// Constant velocity, m/s (ignored when `waypoints` are given).
    #[serde(default)]
    pub velocity: Vec2,
    /// Scripted path: moves through these at `speed_mps`, then stops.
    #[serde(default)]
    pub waypoints: Vec<Vec2>,
    #[serde(default)]
    pub speed_mps: f64,
    /// Starts moving at this sim time.
    #[serde(default)]
    pub from_s: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Event {
    /// A static obstacle appears at `at_s`.
    Appear { at_s: f64, obstacle: Shape },
    /// At `at_s` a box appears across the line from the team to the
    /// person, `fraction` of the way to the person (paper 4.2.2), measured
    /// from the object's front: the bar's axis, or half a table's depth
    /// ahead of its centre towards the person.
    AppearBetween {
        at_s: f64,
        #[serde(default = "half")]
        fraction: f64,
        /// Half extents of the box: along the line, across it.
        half_extents: Vec2,
    },
}

fn half() -> f64 {
    0.5
}

impl Event {
    pub fn at_s(&self) -> f64 {
        match self {
            Event::Appear { at_s, .. } | Event::AppearBetween { at_s, .. } => *at_s,
        }
    }
}

/// The person's choice, as named in scenario files.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ChoiceName {
    Wait,
    Redirect,
    RoleReversal,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Answers {
    /// Answer to any alert unless overridden per trigger below.
    pub choice: ChoiceName,
    pub d_cost: Option<ChoiceName>,
    pub d_prog: Option<ChoiceName>,
    pub d_gap: Option<ChoiceName>,
    /// Seconds between the alert and the answer.
    pub reaction_s: f64,
    /// The goal given with a redirect.
    pub goal: Option<Vec2>,
    /// When false the person never answers (tests the timeout default).
    pub respond: bool,
}

impl Default for Answers {
    fn default() -> Self {
        Self {
            choice: ChoiceName::Wait,
            d_cost: None,
            d_prog: None,
            d_gap: None,
            reaction_s: 1.5,
            goal: None,
            respond: true,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Task {
    /// Done when the person reached the goal and the formation centre is
    /// within this distance of them, metres.
    pub done_distance_m: f64,
    /// Stuck: the formation made progress under `stuck_speed_mps` (its
    /// centroid over 2 s windows approaching the person; along any
    /// direction while it executes a redirect or role reversal) while the
    /// task needed motion, for at least this long at the end, seconds.
    pub stuck_after_s: f64,
    pub stuck_speed_mps: f64,
}

impl Default for Task {
    fn default() -> Self {
        Self {
            done_distance_m: 3.0,
            stuck_after_s: 8.0,
            stuck_speed_mps: 0.05,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("scenario '{name}' is not built in; choose one of: {known} (a file of your own: tandem run --scenario-file FILE)")]
    Unknown { name: String, known: String },
    #[error("reading scenario file {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    /// The TOML error names the line, column and key.
    #[error("scenario file {path}: {message}")]
    Parse { path: String, message: String },
    #[error("scenario file {path}: {message}")]
    Invalid { path: String, message: String },
}

impl Scenario {
    pub fn built_in(name: &str) -> Result<Scenario, ScenarioError> {
        let text = BUILT_IN
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, t)| *t)
            .ok_or_else(|| ScenarioError::Unknown {
                name: name.to_string(),
                known: BUILT_IN
                    .iter()
                    .map(|(n, _)| *n)
                    .collect::<Vec<_>>()
                    .join(", "),
            })?;
        Self::parse(text, &format!("<built-in {name}>"), None)
    }

    pub fn from_file(path: &Path) -> Result<Scenario, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::parse(&text, &path.display().to_string(), path.parent())
    }

    /// Parses and validates; `base` resolves a relative `person.track`.
    pub fn parse(text: &str, origin: &str, base: Option<&Path>) -> Result<Scenario, ScenarioError> {
        let mut s: Scenario = toml::from_str(text).map_err(|e| ScenarioError::Parse {
            path: origin.to_string(),
            message: e.to_string(),
        })?;
        if let (Some(track), Some(base)) = (&s.person.track, base) {
            if track.is_relative() {
                s.person.track = Some(base.join(track));
            }
        }
        s.validate().map_err(|message| ScenarioError::Invalid {
            path: origin.to_string(),
            message,
        })?;
        // A track file is checked now, not when the sim-driver starts.
        if let Some(track) = &s.person.track {
            read_track(track, &s.map)?;
        }
        Ok(s)
    }

    /// Checks every value a run depends on; the message names the key.
    /// One check after another, section by section: long on purpose (one
    /// place to read every rule of a scenario file).
    pub fn validate(&self) -> Result<(), String> {
        let finite2 = |v: &Vec2| v.x.is_finite() && v.y.is_finite();
        if !(self.duration_s.is_finite() && self.duration_s > 0.0) {
            return Err(format!("duration_s must be > 0, got {}", self.duration_s));
        }
        self.map.validate().map_err(|e| format!("map: {e}"))?;
        self.team.validate()?;
        let p = &self.person;
        if !finite2(&p.start) || !p.waypoints.iter().all(finite2) {
            return Err("person.start and person.waypoints must be finite".into());
        }
        if p.waypoints.is_empty() && p.track.is_none() && p.track_points.is_empty() {
            return Err("person needs waypoints, a track or track_points".into());
        }
        if p.track.is_some() && !p.track_points.is_empty() {
            return Err("person: give either track or track_points, not both".into());
        }
        if !p.track_points.is_empty() {
            let points: Vec<(f64, Vec2)> = p
                .track_points
                .iter()
                .map(|&[t, x, y]| (t, Vec2::new(x, y)))
                .collect();
            check_track(&points, &self.map, |i| format!("person.track_points[{i}]"))?;
        }
        if !(p.speed_mps.is_finite() && p.speed_mps > 0.0 && p.speed_mps < 3.0) {
            return Err(format!(
                "person.speed_mps must be in (0, 3), got {}",
                p.speed_mps
            ));
        }
        for c in &p.speed_profile {
            if !(c.speed_mps.is_finite()
                && c.speed_mps >= 0.0
                && c.speed_mps < 3.0
                && c.from_s.is_finite())
            {
                return Err(format!("person.speed_profile entry {c:?} is out of range"));
            }
        }
        if !(p.radius_m.is_finite() && p.radius_m > 0.0) {
            return Err("person.radius_m must be > 0".into());
        }
        for (i, m) in self.moving.iter().enumerate() {
            m.obstacle
                .validate()
                .map_err(|e| format!("moving[{i}].obstacle: {e}"))?;
            if matches!(m.obstacle, Shape::Polygon { .. }) {
                return Err(format!("moving[{i}]: only discs and boxes can move"));
            }
            if !finite2(&m.velocity) || !m.waypoints.iter().all(finite2) || !m.speed_mps.is_finite()
            {
                return Err(format!("moving[{i}]: values must be finite"));
            }
        }
        for (i, e) in self.events.iter().enumerate() {
            match e {
                Event::Appear { at_s, obstacle } => {
                    obstacle
                        .validate()
                        .map_err(|e| format!("events[{i}].obstacle: {e}"))?;
                    if matches!(obstacle, Shape::Polygon { .. }) {
                        return Err(format!(
                            "events[{i}]: an appearing obstacle must be a disc or a box"
                        ));
                    }
                    if !at_s.is_finite() {
                        return Err(format!("events[{i}].at_s must be finite"));
                    }
                }
                Event::AppearBetween {
                    at_s,
                    fraction,
                    half_extents,
                } => {
                    let ok = at_s.is_finite()
                        && (0.0..=1.0).contains(fraction)
                        && half_extents.x > 0.0
                        && half_extents.y > 0.0;
                    if !ok {
                        return Err(format!(
                            "events[{i}]: at_s finite, fraction in [0,1], half_extents > 0"
                        ));
                    }
                }
            }
        }
        self.uwb.validate().map_err(|e| e.to_string())?;
        let a = &self.answers;
        if !(a.reaction_s.is_finite() && a.reaction_s >= 0.0) {
            return Err("answers.reaction_s must be >= 0".into());
        }
        for (i, e) in self.expect.iter().enumerate() {
            if !["D_cost", "D_prog", "D_gap"].contains(&e.trigger.as_str()) {
                return Err(format!(
                    "expect[{i}].trigger must be D_cost, D_prog or D_gap, got '{}'",
                    e.trigger
                ));
            }
            if !(e.after_s.is_finite() && e.within_s.is_finite() && e.within_s > 0.0) {
                return Err(format!(
                    "expect[{i}]: after_s and within_s must be finite, within_s > 0"
                ));
            }
        }
        let redirect_named =
            [Some(a.choice), a.d_cost, a.d_prog, a.d_gap].contains(&Some(ChoiceName::Redirect));
        if redirect_named && a.goal.is_none() {
            return Err("answers: a redirect answer needs answers.goal".into());
        }
        Ok(())
    }

    /// Names of the scenarios shipped.
    pub fn built_in_names() -> Vec<&'static str> {
        BUILT_IN.iter().map(|(n, _)| *n).collect()
    }

    /// The formation's initial robot positions: the object's layout
    /// placed at the team's centre, its long side across the heading.
    pub fn initial_robots(&self) -> Vec<Vec2> {
        let t = &self.team;
        let h = t.heading_deg.to_radians();
        let (forward, left) = (Vec2::new(h.cos(), h.sin()), Vec2::new(-h.sin(), h.cos()));
        t.layout()
            .into_iter()
            .map(|[x, y]| t.center + left * x + forward * y)
            .collect()
    }

    /// The person's speed at sim time `t` (before the start delay: 0).
    pub fn person_speed_at(&self, t: f64) -> f64 {
        let mut v = self.person.speed_mps;
        for c in &self.person.speed_profile {
            if t >= c.from_s {
                v = c.speed_mps;
            }
        }
        v
    }

    /// Which answer the scripted person gives to an alert of `trigger`.
    pub fn answer_for(&self, trigger: u32) -> ChoiceName {
        let a = &self.answers;
        let specific = match trigger {
            tandem_pipeline::TRIGGER_D_COST => a.d_cost,
            tandem_pipeline::TRIGGER_D_PROG => a.d_prog,
            tandem_pipeline::TRIGGER_D_GAP => a.d_gap,
            _ => None,
        };
        specific.unwrap_or(a.choice)
    }
}

/// Checks a recorded walk: at least two samples, finite values, strictly
/// increasing times, every position inside the map's workspace. `at(i)`
/// names where sample `i` came from (a file's line, a key).
pub fn check_track(
    points: &[(f64, Vec2)],
    map: &Map,
    at: impl Fn(usize) -> String,
) -> Result<(), String> {
    if points.len() < 2 {
        return Err(format!(
            "a track needs at least two points, found {}",
            points.len()
        ));
    }
    for (i, &(t, p)) in points.iter().enumerate() {
        if !(t.is_finite() && p.x.is_finite() && p.y.is_finite()) {
            return Err(format!("{}: values must be finite", at(i)));
        }
        if i > 0 && t <= points[i - 1].0 {
            return Err(format!(
                "{}: times must increase ({t} s after {} s)",
                at(i),
                points[i - 1].0
            ));
        }
        if map.wall_clearance(p).distance < 0.0 {
            return Err(format!(
                "{}: ({:.2}, {:.2}) leaves the map [{}, {}] x [{}, {}]",
                at(i),
                p.x,
                p.y,
                map.min[0],
                map.max[0],
                map.min[1],
                map.max[1]
            ));
        }
    }
    Ok(())
}

/// Reads a recorded walk: CSV lines `t,x,y` (a header line is allowed),
/// checked with [`check_track`] against `map`; errors name the file and line.
pub fn read_track(path: &Path, map: &Map) -> Result<Vec<(f64, Vec2)>, ScenarioError> {
    let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
        path: path.display().to_string(),
        source,
    })?;
    let bad = |message: String| ScenarioError::Parse {
        path: path.display().to_string(),
        message,
    };
    let mut out: Vec<(f64, Vec2)> = Vec::new();
    let mut lines: Vec<usize> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() != 3 {
            return Err(bad(format!(
                "line {}: expected 3 comma-separated fields t,x,y",
                i + 1
            )));
        }
        let parsed: Result<Vec<f64>, _> = fields.iter().map(|f| f.parse::<f64>()).collect();
        let Ok(v) = parsed else {
            if out.is_empty() && i == 0 {
                continue; // header
            }
            return Err(bad(format!("line {}: not a number", i + 1)));
        };
        out.push((v[0], Vec2::new(v[1], v[2])));
        lines.push(i + 1);
    }
    check_track(&out, map, |i| format!("line {}", lines[i])).map_err(bad)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_built_in_scenario_parses_and_validates() {
        for name in Scenario::built_in_names() {
            let s = Scenario::built_in(name).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(s.name, name);
        }
    }

    #[test]
    fn a_bad_key_is_reported_with_its_line() {
        let text = "name = \"x\"\nduration_s = 10.0\nbogus_key = 1\n";
        let e = Scenario::parse(text, "x.toml", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("x.toml"), "{e}");
        assert!(e.contains("line 3"), "{e}");
        assert!(e.contains("bogus_key"), "{e}");
    }

    #[test]
    fn a_bad_value_is_named() {
        let mut text = BUILT_IN[0].1.to_string();
        text = text.replacen("speed_mps = 0.7", "speed_mps = -1.0", 1);
        let e = Scenario::parse(&text, "n.toml", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("person.speed_mps"), "{e}");
    }

    #[test]
    fn a_team_that_does_not_fit_its_bar_is_refused_by_key() {
        let with_team = |team: &str| {
            let text = BUILT_IN[0]
                .1
                .replacen("[team]", &format!("[team]\n{team}"), 1);
            Scenario::parse(&text, "team.toml", None)
        };
        // Four robots of 0.3 m on the 1.2 m bar: 0.4 m apart, overlapping.
        let e = with_team("robots = 4").unwrap_err().to_string();
        assert!(e.contains("team.toml"), "{e}");
        assert!(e.contains("overlap"), "{e}");
        assert!(e.contains("team.bar_length_m at least 1.8"), "{e}");
        // Three just touch (0.6 m apart); four fit a 1.8 m bar.
        assert!(with_team("robots = 3").is_ok());
        assert!(with_team("robots = 4\nbar_length_m = 1.8").is_ok());
        for (team, key) in [
            ("robots = 0", "team.robots"),
            ("robots = 7", "team.robots"),
            ("bar_length_m = -1.0", "team.bar_length_m"),
            ("robot_radius_m = nan", "team.robot_radius_m"),
        ] {
            let e = with_team(team).unwrap_err().to_string();
            assert!(e.contains(key), "{team}: {e}");
        }
    }

    #[test]
    fn a_table_that_its_robots_do_not_fit_is_refused_by_key() {
        let with_team = |team: &str| {
            let text =
                BUILT_IN[0]
                    .1
                    .replacen("[team]", &format!("[team]\nobject = \"table\"\n{team}"), 1);
            Scenario::parse(&text, "table.toml", None)
        };
        let ok = with_team("robots = 4").unwrap();
        assert_eq!(ok.team.layout().len(), 4);
        for (team, needle) in [
            // Smaller than its robots: corners 0.4 m apart.
            ("robots = 4\ntable_size_m = [0.4, 0.4]", "team.table_size_m"),
            ("robots = 1", "at least 2 robots"),
            ("robots = 7", "team.robots"),
            ("robots = 0", "team.robots"),
            (
                "robots = 2\ntable_size_m = [1.2, -0.8]",
                "team.table_size_m",
            ),
            // A robot in the middle of the table, not on its edges.
            (
                "robots = 2\npositions_m = [[-0.6, 0.4], [0.0, 0.0]]",
                "team.positions_m[1]",
            ),
            (
                "robots = 3\npositions_m = [[-0.6, 0.4], [0.6, 0.4]]",
                "team.positions_m",
            ),
            (
                "robots = 2\npositions_m = [[-0.6, 0.4], [-0.4, 0.4]]",
                "overlap",
            ),
        ] {
            let e = with_team(team).unwrap_err().to_string();
            assert!(
                e.contains(needle) && e.contains("table.toml"),
                "{team}: {e}"
            );
        }
        // Given positions on the edges are taken as given.
        let given = with_team("robots = 2\npositions_m = [[-0.6, 0.0], [0.6, -0.1]]").unwrap();
        assert_eq!(given.team.layout(), vec![[-0.6, 0.0], [0.6, -0.1]]);
    }

    #[test]
    fn unknown_names_list_the_known_ones() {
        let e = Scenario::built_in("nope").unwrap_err().to_string();
        assert!(e.contains("narrow-gap"), "{e}");
    }

    #[test]
    fn tracks_read_and_bad_tracks_fail_with_the_file_and_line() {
        let dir = std::env::temp_dir().join(format!("tandem-track-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let map = Map::open([-1.0, -1.0], [5.0, 5.0]);
        let good = dir.join("good.csv");
        std::fs::write(&good, "t,x,y\n0,0,0\n1,1,0\n\n2,2,1\n").unwrap();
        assert_eq!(read_track(&good, &map).unwrap().len(), 3);
        let cases = [
            (
                "backwards.csv",
                "0,0,0\n1,1,0\n0.5,2,1\n",
                "line 3: times must increase",
            ),
            (
                "repeated.csv",
                "t,x,y\n0,0,0\n0,1,0\n",
                "line 3: times must increase",
            ),
            (
                "nan.csv",
                "0,0,0\n1,NaN,0\n2,2,1\n",
                "line 2: values must be finite",
            ),
            (
                "inf.csv",
                "0,0,0\n1,1,0\n2,2,inf\n",
                "line 3: values must be finite",
            ),
            ("one.csv", "t,x,y\n0,0,0\n", "at least two points, found 1"),
            ("empty.csv", "", "at least two points, found 0"),
            ("word.csv", "0,0,0\n1,one,0\n", "line 2: not a number"),
            ("fields.csv", "0,0,0\n1,1\n", "line 2: expected 3"),
            (
                "leaves.csv",
                "0,0,0\n1,3,0\n# out\n2,6,0\n",
                "line 4: (6.00, 0.00) leaves the map",
            ),
        ];
        for (name, text, want) in cases {
            let path = dir.join(name);
            std::fs::write(&path, text).unwrap();
            let e = read_track(&path, &map).unwrap_err().to_string();
            assert!(e.contains(name), "{name}: {e}");
            assert!(e.contains(want), "{name}: {e}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_scenario_with_a_bad_track_fails_on_load() {
        let mut s = Scenario::built_in("nominal").unwrap();
        s.person.waypoints.clear();
        s.person.track_points = vec![[0.0, 3.0, 5.0], [0.4, 3.5, 5.0], [0.8, 4.0, 5.0]];
        s.validate().unwrap();
        // Through TOML and back, as the launcher hands it to the sim-driver.
        let text = toml::to_string_pretty(&s).unwrap();
        assert_eq!(Scenario::parse(&text, "x.toml", None).unwrap(), s);
        let mut late = s.clone();
        late.person.track_points[2][0] = 0.4;
        let e = late.validate().unwrap_err();
        assert!(
            e.contains("person.track_points[2]: times must increase"),
            "{e}"
        );
        let mut out = s.clone();
        out.person.track_points[1][2] = s.map.max[1] + 1.0;
        let e = out.validate().unwrap_err();
        assert!(
            e.contains("person.track_points[1]") && e.contains("leaves the map"),
            "{e}"
        );
        let mut nan = s.clone();
        nan.person.track_points[0][1] = f64::NAN;
        assert!(nan.validate().unwrap_err().contains("finite"));
        let mut one = s.clone();
        one.person.track_points.truncate(1);
        assert!(one.validate().unwrap_err().contains("at least two points"));
        let mut both = s.clone();
        both.person.track = Some(PathBuf::from("walk.csv"));
        assert!(both.validate().unwrap_err().contains("not both"));
    }
}
