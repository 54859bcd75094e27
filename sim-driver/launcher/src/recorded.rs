//! Scenarios from recorded pedestrian walks (EWAP `obsmat` files) and
//! `tandem eval --tracks`: every walk long enough becomes a scenario in
//! which the person replays the walk and the team follows, run with ours
//! and with the baseline in lockstep.
//!
//! Placement of a walk (all in [`scenario_from_track`]):
//! - the frame: the walk's start is the origin and its heading, the
//!   direction from the start to where the person is after their first
//!   [`HEADING_WINDOW_S`] of motion, is +x (a person who never moves
//!   0.3 m stands: the recording's own axes are kept);
//! - the team: the default team (two robots on a 1.2 m bar) or the
//!   `[team]` of a given scenario (`eval --tracks --team`: its object,
//!   robots, sizes and limits), facing the walk's heading, its centre
//!   [`TEAM_BEHIND_M`] plus half the object's depth behind the start (a
//!   table's front robots where a bar's would be);
//! - the map: open, the bounding box of the walk and the team's start
//!   footprint plus [`MAP_MARGIN_M`] on each side, shifted so its lower
//!   corner is (0, 0);
//! - one disc and one box, each at least [`OBSTACLE_CLEARANCE_M`] from
//!   every point of the walk and from the team's start footprint: the free
//!   grid point nearest the walk's point at a third (disc) and two thirds
//!   (box) of its length;
//! - the person stands [`START_DELAY_S`] and then replays the walk
//!   (`person.track_points`, one sample every 0.1 s); a recorded person
//!   does not react to the robots;
//! - the duration: the start delay, then the walk or the time the team
//!   needs to cover its length at 75 % of its top speed, whichever is
//!   longer, plus [`FINISH_MARGIN_S`];
//! - no event is scripted and no answer matters: `[answers]` keeps its
//!   default (wait).

use crate::eval::{run_one, EvalRun};
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tandem_map::{Map, Shape};
use tandem_prediction::walks::{self, Track};
use tandem_sim::metrics::{FrameRecord, PersonContactFrames};
use tandem_sim::scenario::{Person, Scenario, Team};
use tandem_sim::Vec2;
use tandem_stages::TandemConfig;

/// The team's centre starts this far behind the walk's start, metres.
pub const TEAM_BEHIND_M: f64 = 1.5;
/// Free space around the walk and the team's start, metres (each side).
pub const MAP_MARGIN_M: f64 = 6.0;
/// Obstacles keep at least this from the walk and the team's start, metres.
pub const OBSTACLE_CLEARANCE_M: f64 = 2.5;
/// The heading is taken over this much of the first motion, seconds.
pub const HEADING_WINDOW_S: f64 = 1.0;
/// The person counts as moving once this far from the start, metres.
const MOTION_START_M: f64 = 0.1;
/// A heading needs at least this displacement, metres.
const MIN_HEADING_M: f64 = 0.3;
/// The person stands this long before replaying the walk, seconds (the
/// scenarios' default start delay: perception locks on first).
pub const START_DELAY_S: f64 = 2.0;
/// Sim time after the walk (or the team's catch-up), seconds.
pub const FINISH_MARGIN_S: f64 = 10.0;
/// Replay sample period, seconds.
pub const REPLAY_DT_S: f64 = 0.1;
/// The obstacles: a disc of this radius and a box of these half extents.
const DISC_RADIUS_M: f64 = 0.5;
const BOX_HALF_EXTENTS_M: [f64; 2] = [0.8, 0.4];
/// Obstacle candidates: grid spacing, and distance kept from the walls.
const GRID_M: f64 = 0.25;
const WALL_GAP_M: f64 = 1.0;

/// What a walk is, for the table.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct WalkInfo {
    pub name: String,
    pub pedestrian: i64,
    pub first_frame: f64,
    pub duration_s: f64,
    pub length_m: f64,
    /// Distance from the walk's start to its end, metres.
    pub end_displacement_m: f64,
}

/// Why a walk was not run.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum Unusable {
    #[error("{duration_s:.1} s long, shorter than --min-s {min_s} s")]
    TooShort { duration_s: f64, min_s: f64 },
    #[error("no room for the obstacles {OBSTACLE_CLEARANCE_M} m from the walk")]
    NoRoomForObstacles,
    #[error("not a valid scenario: {0}")]
    Invalid(String),
}

fn length(points: &[Vec2]) -> f64 {
    points.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

/// The walk's heading (unit vector): from its start to where the person
/// is `HEADING_WINDOW_S` after they first move, or later once they are
/// `MIN_HEADING_M` away. A person who never gets that far stands: any
/// heading is as good, the recording's +x is taken.
fn heading(track: &Track) -> Vec2 {
    let p0 = track.points[0];
    let dist = |p: &Vec2| (p - p0).norm();
    let far = track
        .points
        .iter()
        .copied()
        .max_by(|a, b| dist(a).total_cmp(&dist(b)))
        .unwrap_or(p0);
    if dist(&far) < MIN_HEADING_M {
        return Vec2::new(1.0, 0.0);
    }
    let start = track
        .points
        .iter()
        .position(|p| dist(p) > MOTION_START_M)
        .unwrap_or(0);
    let window = (HEADING_WINDOW_S / track.dt_s).round() as usize;
    let end = track
        .points
        .iter()
        .skip(start + window)
        .find(|p| dist(p) >= MIN_HEADING_M)
        .copied()
        .unwrap_or(far);
    (end - p0) / dist(&end)
}

/// The scenario of one recorded walk with the team `team` (its centre and
/// heading are set here; placement: see the module docs).
pub fn scenario_from_track(track: &Track, name: &str, team: &Team) -> Result<Scenario, Unusable> {
    if track.points.len() < 2 {
        return Err(Unusable::Invalid(format!(
            "{} point(s), a walk needs two",
            track.points.len()
        )));
    }
    let (walk, team, mut map) = frame_and_map(track, team);
    map.obstacles = obstacles(&map, &walk, &team)?;
    let scenario = replay(track, name, walk, team, map);
    scenario.validate().map_err(Unusable::Invalid)?;
    Ok(scenario)
}

/// The walk in the map's frame (heading along +x, shifted so the map's
/// lower corner is the origin), the team behind its start, and the open
/// map around both.
fn frame_and_map(track: &Track, team: &Team) -> (Vec<Vec2>, Team, Map) {
    let h = heading(track);
    let p0 = track.points[0];
    // Rotate by -heading about the start: the walk heads along +x.
    let local = |p: Vec2| {
        let d = p - p0;
        Vec2::new(d.x * h.x + d.y * h.y, -d.x * h.y + d.y * h.x)
    };
    let walk: Vec<Vec2> = track.points.iter().map(|&p| local(p)).collect();
    let behind = TEAM_BEHIND_M + team.depth_m() / 2.0;
    let team = Team {
        center: Vec2::new(-behind, 0.0),
        heading_deg: 0.0,
        ..team.clone()
    };
    let (half_len, half_depth) = (team.length_m() / 2.0, team.depth_m() / 2.0);
    let rr = team.robot_radius_m;
    let mut lo = Vec2::new(-behind - half_depth - rr, -half_len - rr);
    let mut hi = Vec2::new(-behind + half_depth + rr, half_len + rr);
    for p in &walk {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    let offset = Vec2::new(MAP_MARGIN_M, MAP_MARGIN_M) - lo;
    let walk: Vec<Vec2> = walk.iter().map(|p| p + offset).collect();
    let size = hi - lo + Vec2::new(2.0 * MAP_MARGIN_M, 2.0 * MAP_MARGIN_M);
    let map = Map::open([0.0, 0.0], [size.x, size.y]);
    let team = Team {
        center: team.center + offset,
        ..team
    };
    (walk, team, map)
}

/// The disc near a third and the box near two thirds of the walk, clear of
/// the walk and of the team's start footprint.
fn obstacles(map: &Map, walk: &[Vec2], team: &Team) -> Result<Vec<Shape>, Unusable> {
    let (half_len, half_depth) = (team.length_m() / 2.0, team.depth_m() / 2.0);
    let rr = team.robot_radius_m;
    // The team's start footprint, the object sampled every 0.1 m or finer
    // (heading +x: its length along y, its depth along x).
    let (n_len, n_depth) = (12, (2.0 * half_depth / 0.1).ceil() as usize);
    let bar: Vec<Vec2> = (0..=n_len)
        .flat_map(|i| {
            (0..=n_depth).map(move |j| {
                let along = if n_depth == 0 {
                    0.0
                } else {
                    j as f64 / n_depth as f64
                };
                Vec2::new(
                    -half_depth + 2.0 * half_depth * along,
                    -half_len + 2.0 * half_len * i as f64 / n_len as f64,
                )
            })
        })
        .map(|d| team.center + d)
        .collect();
    let disc = place(
        map,
        walk,
        &bar,
        rr,
        point_along(walk, 1.0 / 3.0),
        &[],
        |c| Shape::Disc {
            center: c,
            radius: DISC_RADIUS_M,
        },
    )
    .ok_or(Unusable::NoRoomForObstacles)?;
    let boxed = place(
        map,
        walk,
        &bar,
        rr,
        point_along(walk, 2.0 / 3.0),
        std::slice::from_ref(&disc),
        |c| Shape::Box {
            center: c,
            half_extents: Vec2::new(BOX_HALF_EXTENTS_M[0], BOX_HALF_EXTENTS_M[1]),
            angle: 0.0,
        },
    )
    .ok_or(Unusable::NoRoomForObstacles)?;
    Ok(vec![disc, boxed])
}

/// The first walk point at least the fraction `f` of the walk's length
/// along it (the last point if none).
fn point_along(walk: &[Vec2], f: f64) -> Vec2 {
    let total = length(walk);
    let mut acc = 0.0;
    for w in walk.windows(2) {
        acc += (w[1] - w[0]).norm();
        if acc >= f * total {
            return w[1];
        }
    }
    walk[walk.len() - 1]
}

/// The scenario in which the person replays `walk` (map frame) after the
/// start delay and `team` follows.
fn replay(track: &Track, name: &str, walk: Vec<Vec2>, team: Team, map: Map) -> Scenario {
    let duration = (walk.len() - 1) as f64 * track.dt_s;
    let catch_up = length(&walk) / (0.75 * team.v_max_mps);
    Scenario {
        name: name.to_string(),
        description: format!(
            "recorded walk of pedestrian {} from frame {} ({duration:.1} s, {:.1} m), \
             replayed; team centre {:.2} m behind its start",
            track.id,
            track.first_frame,
            length(&walk),
            (walk[0] - team.center).norm()
        ),
        duration_s: START_DELAY_S + duration.max(catch_up) + FINISH_MARGIN_S,
        map,
        team,
        person: Person {
            start: walk[0],
            waypoints: Vec::new(),
            track_points: walk
                .iter()
                .enumerate()
                .map(|(i, p)| [i as f64 * track.dt_s, p.x, p.y])
                .collect(),
            start_delay_s: START_DELAY_S,
            ..Person::default()
        },
        moving: Vec::new(),
        events: Vec::new(),
        uwb: Default::default(),
        answers: Default::default(),
        task: Default::default(),
        expect: Vec::new(),
    }
}

/// The free grid point nearest `target` where `shape(point)` keeps
/// `OBSTACLE_CLEARANCE_M` from every walk point, from the team's start
/// footprint (bar samples with robot radius `rr`) and 1 m from `others`.
fn place(
    map: &Map,
    walk: &[Vec2],
    bar: &[Vec2],
    rr: f64,
    target: Vec2,
    others: &[Shape],
    shape: impl Fn(Vec2) -> Shape,
) -> Option<Shape> {
    let nx = (map.max[0] / GRID_M).floor() as usize;
    let ny = (map.max[1] / GRID_M).floor() as usize;
    let mut candidates: Vec<Vec2> = (0..=nx)
        .flat_map(|i| (0..=ny).map(move |j| Vec2::new(i as f64 * GRID_M, j as f64 * GRID_M)))
        .collect();
    candidates.sort_by(|a, b| {
        (a - target)
            .norm_squared()
            .total_cmp(&(b - target).norm_squared())
    });
    candidates.into_iter().map(&shape).find(|s| {
        let (lo, hi) = s.aabb();
        lo.x >= WALL_GAP_M
            && lo.y >= WALL_GAP_M
            && hi.x <= map.max[0] - WALL_GAP_M
            && hi.y <= map.max[1] - WALL_GAP_M
            && walk.iter().all(|&p| s.distance(p) >= OBSTACLE_CLEARANCE_M)
            && bar
                .iter()
                .all(|&p| s.distance(p) - rr >= OBSTACLE_CLEARANCE_M)
            && others.iter().all(|o| {
                let (olo, ohi) = o.aabb();
                // Bounding boxes at least 1 m apart on some axis.
                olo.x - hi.x >= 1.0
                    || lo.x - ohi.x >= 1.0
                    || olo.y - hi.y >= 1.0
                    || lo.y - ohi.y >= 1.0
            })
    })
}

/// Usable walks with their scenarios, and skipped walks with the reason.
pub type Walks = (Vec<(WalkInfo, Scenario)>, Vec<(String, Unusable)>);

/// The walks of an obsmat file: those at least `min_s` long as scenarios,
/// the others with the reason they are skipped. Errors when the file
/// cannot be read or holds no walk at all.
pub fn walks_of(file: &Path, min_s: f64, team: &Team) -> Result<Walks> {
    let text =
        std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
    let tracks = walks::tracks_from_obsmat(&text, walks::OBSMAT_DT_S, REPLAY_DT_S, 0.0)
        .with_context(|| file.display().to_string())?;
    let stem = file
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "walk".into());
    let (mut usable, mut skipped) = (Vec::new(), Vec::new());
    for t in &tracks {
        let name = format!("{stem}-p{}-f{}", t.id, t.first_frame);
        let duration_s = (t.points.len() - 1) as f64 * t.dt_s;
        let info = WalkInfo {
            name: name.clone(),
            pedestrian: t.id,
            first_frame: t.first_frame,
            duration_s,
            length_m: length(&t.points),
            end_displacement_m: (t.points[t.points.len() - 1] - t.points[0]).norm(),
        };
        if duration_s < min_s {
            skipped.push((name, Unusable::TooShort { duration_s, min_s }));
            continue;
        }
        match scenario_from_track(t, &name, team) {
            Ok(s) => usable.push((info, s)),
            Err(e) => skipped.push((name, e)),
        }
    }
    Ok((usable, skipped))
}

/// The situation at a trigger, from the ground truth.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct TriggerCause {
    pub kind: String,
    pub t_s: f64,
    /// The supervisor's alert text.
    pub alert: String,
    /// Formation centre to person, metres.
    pub separation_m: f64,
    pub footprint_clearance_m: f64,
    /// The person's speed over the last 0.5 s, and its component away
    /// from the formation centre (negative: towards the team), m/s.
    pub person_speed_mps: f64,
    pub person_away_mps: f64,
    /// The person's direction of travel 2-3 s earlier was reversed.
    pub person_turned_back: bool,
    pub team_speed_mps: f64,
    /// An obstacle cuts the line from the formation centre to the person.
    pub obstacle_between: bool,
    /// All of the above in words.
    pub situation: String,
}

/// Below this a person or a team counts as standing, m/s.
const STANDING_MPS: f64 = 0.15;

/// Describes the situation at `t_s` from a run's trace frames and its
/// obstacles.
pub fn situation_at(frames: &[FrameRecord], obstacles: &[Shape], t_s: f64) -> Option<TriggerCause> {
    let f = frame_at(frames, t_s)?;
    let (h, c) = (v2(f.human), v2(f.center));
    let vh = velocity(frames, |f| f.human, t_s - 0.5, t_s)?;
    let vh_before = velocity(frames, |f| f.human, t_s - 3.0, t_s - 2.0)?;
    let vc = velocity(frames, |f| f.center, t_s - 0.5, t_s)?;
    let sep = (h - c).norm();
    let away = if sep > 1e-9 {
        vh.dot(&((h - c) / sep))
    } else {
        0.0
    };
    let turned_back = vh.norm() > STANDING_MPS
        && vh_before.norm() > STANDING_MPS
        && vh.dot(&vh_before) < -0.5 * vh.norm() * vh_before.norm();
    let steps = ((sep / 0.05).ceil() as usize).max(1);
    let obstacle_between = (0..=steps).any(|i| {
        let p = c + (h - c) * (i as f64 / steps as f64);
        obstacles.iter().any(|s| s.distance(p) < 0.0)
    });
    let mut cause = TriggerCause {
        kind: String::new(),
        t_s,
        alert: String::new(),
        separation_m: sep,
        footprint_clearance_m: footprint_clearance(f, h, sep),
        person_speed_mps: vh.norm(),
        person_away_mps: away,
        person_turned_back: turned_back,
        team_speed_mps: vc.norm(),
        obstacle_between,
        situation: String::new(),
    };
    cause.situation = in_words(&cause);
    Some(cause)
}

fn v2(a: [f64; 2]) -> Vec2 {
    Vec2::new(a[0], a[1])
}

/// The first frame at or after `t` (the last frame after the end).
fn frame_at(frames: &[FrameRecord], t: f64) -> Option<&FrameRecord> {
    let i = frames.partition_point(|f| f.t < t - 1e-9);
    frames.get(i.min(frames.len().checked_sub(1)?))
}

/// The mean velocity of the point `pick` between the frames at `from` and
/// `to`.
fn velocity(
    frames: &[FrameRecord],
    pick: fn(&FrameRecord) -> [f64; 2],
    from: f64,
    to: f64,
) -> Option<Vec2> {
    let (a, b) = (frame_at(frames, from)?, frame_at(frames, to)?);
    let dt = b.t - a.t;
    Some(if dt > 1e-9 {
        (v2(pick(b)) - v2(pick(a))) / dt
    } else {
        Vec2::zeros()
    })
}

/// The gap between the person at `h` and the team's footprint, robot and
/// person radii off: the nearest of the segments between consecutive
/// robots and from the last to the first (a bar's robots lie along it, a
/// table's go round its edges: `Team::layout`); the centre separation
/// `sep` without robots.
fn footprint_clearance(f: &FrameRecord, h: Vec2, sep: f64) -> f64 {
    let n = f.robots.len();
    if n == 0 {
        return sep;
    }
    let nearest = (0..n)
        .map(|i| {
            let (a, b) = (v2(f.robots[i]), v2(f.robots[(i + 1) % n]));
            let e = b - a;
            let u = if e.norm_squared() > 1e-12 {
                ((h - a).dot(&e) / e.norm_squared()).clamp(0.0, 1.0)
            } else {
                0.0
            };
            (a + e * u - h).norm()
        })
        .fold(f64::INFINITY, f64::min);
    nearest - Team::default().robot_radius_m - Person::default().radius_m
}

/// `TriggerCause::situation`: the other fields in words.
fn in_words(c: &TriggerCause) -> String {
    let (sep, speed, away) = (c.separation_m, c.person_speed_mps, c.person_away_mps);
    let person = if speed < STANDING_MPS {
        "person standing".to_string()
    } else if away > 0.5 * speed {
        format!("person walking away at {speed:.1} m/s")
    } else if away < -0.5 * speed {
        format!("person walking towards the team at {speed:.1} m/s")
    } else {
        format!("person walking across at {speed:.1} m/s")
    };
    let mut situation = format!("sep {sep:.1} m, {person}");
    if c.person_turned_back {
        situation += " (turned back)";
    }
    if c.team_speed_mps < STANDING_MPS {
        situation += ", team standing";
    } else {
        situation += &format!(", team at {:.1} m/s", c.team_speed_mps);
    }
    if c.obstacle_between {
        situation += ", obstacle between";
    }
    situation
}

/// One run of `eval --tracks`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct TrackRun {
    pub walk: WalkInfo,
    #[serde(flatten)]
    pub run: EvalRun,
    pub team_person_contact_frames: u64,
    pub person_contact_frames: PersonContactFrames,
    pub min_footprint_clearance_m: f64,
    pub min_footprint_clearance_not_walked_into_m: f64,
    pub planner_failures: u64,
    pub planner_fallbacks: u64,
    pub triggers: Vec<TriggerCause>,
}

pub struct TrackEvalOptions {
    pub walks: Vec<(WalkInfo, Scenario)>,
    pub seeds: Vec<u64>,
    /// `false` = ours, `true` = the baseline.
    pub controllers: Vec<bool>,
    pub config: TandemConfig,
    pub out: PathBuf,
}

#[derive(Deserialize)]
struct Trace {
    frames: Vec<FrameRecord>,
    #[serde(default)]
    appeared: Vec<Shape>,
}

/// Runs every walk × controller × seed in lockstep.
pub fn eval_tracks(
    o: &TrackEvalOptions,
    mut progress: impl FnMut(&TrackRun),
) -> Result<Vec<TrackRun>> {
    let mut runs = Vec::new();
    for (walk, sc) in &o.walks {
        for &baseline in &o.controllers {
            for &seed in &o.seeds {
                let dir = crate::eval::run_dir(&o.out, &sc.name, baseline, seed);
                let (run, s) = run_one(sc, baseline, seed, &o.config, dir.clone())?;
                let trace: Trace = serde_json::from_slice(
                    &std::fs::read(dir.join("trace.json"))
                        .with_context(|| format!("reading {}/trace.json", dir.display()))?,
                )
                .context("trace.json")?;
                let mut obstacles = sc.map.obstacles.clone();
                obstacles.extend(trace.appeared);
                let triggers = s
                    .world
                    .alerts
                    .iter()
                    .map(|a| {
                        let mut c = situation_at(&trace.frames, &obstacles, a.t_s).unwrap_or(
                            TriggerCause {
                                kind: String::new(),
                                t_s: a.t_s,
                                alert: String::new(),
                                separation_m: f64::NAN,
                                footprint_clearance_m: f64::NAN,
                                person_speed_mps: f64::NAN,
                                person_away_mps: f64::NAN,
                                person_turned_back: false,
                                team_speed_mps: f64::NAN,
                                obstacle_between: false,
                                situation: "no trace frame".into(),
                            },
                        );
                        c.kind = a.kind.clone();
                        c.alert = a.text.clone();
                        c
                    })
                    .collect();
                let w = &s.world;
                let r = TrackRun {
                    walk: walk.clone(),
                    team_person_contact_frames: w.contact_frames[2],
                    person_contact_frames: w.person_contact_frames,
                    min_footprint_clearance_m: w.min_footprint_clearance_m,
                    min_footprint_clearance_not_walked_into_m: w
                        .min_footprint_clearance_not_walked_into_m,
                    planner_failures: w.planner.failures,
                    planner_fallbacks: w.planner.fallbacks,
                    triggers,
                    run,
                };
                progress(&r);
                runs.push(r);
            }
        }
    }
    Ok(runs)
}

/// The table: one row per walk and controller (over the seeds), then a
/// pooled row per controller.
pub fn markdown(runs: &[TrackRun]) -> String {
    let mut out = String::from(
        "| walk | controller | completed | person contact frames at-fault / walked-into (neither approaching) | min footprint clearance m (outside walked-into) | triggers fired (time: situation) | planner failures / fallbacks |\n|---|---|---|---|---|---|---|\n",
    );
    let mut keys: Vec<(String, String)> = runs
        .iter()
        .map(|r| (r.walk.name.clone(), r.run.controller.clone()))
        .collect();
    keys.dedup();
    for (walk, ctl) in &keys {
        let rs: Vec<&TrackRun> = runs
            .iter()
            .filter(|r| &r.walk.name == walk && &r.run.controller == ctl)
            .collect();
        let w = &rs[0].walk;
        let label = format!(
            "{walk} ({:.1} s, {:.1} m, ends {:.1} m from its start)",
            w.duration_s, w.length_m, w.end_displacement_m
        );
        out.push_str(&table_row(label, ctl, &rs, true));
    }
    let mut ctls: Vec<&str> = Vec::new();
    for r in runs {
        if !ctls.contains(&r.run.controller.as_str()) {
            ctls.push(&r.run.controller);
        }
    }
    for ctl in ctls {
        let rs: Vec<&TrackRun> = runs.iter().filter(|r| r.run.controller == ctl).collect();
        let n = {
            let mut w: Vec<&str> = rs.iter().map(|r| r.walk.name.as_str()).collect();
            w.dedup();
            w.len()
        };
        out.push_str(&table_row(
            format!("**pooled, {n} walks**"),
            ctl,
            &rs,
            false,
        ));
    }
    out
}

/// One row of the table over the runs `rs` of controller `ctl`.
fn table_row(label: String, ctl: &str, rs: &[&TrackRun], list_triggers: bool) -> String {
    let k = rs.len();
    let done = rs.iter().filter(|r| r.run.task_completed).count();
    let at_fault: u64 = rs.iter().map(|r| r.person_contact_frames.at_fault).sum();
    let walked: u64 = rs.iter().map(|r| r.person_contact_frames.walked_into).sum();
    let neither: u64 = rs
        .iter()
        .map(|r| r.person_contact_frames.neither_approaching)
        .sum();
    let clear = rs
        .iter()
        .map(|r| r.min_footprint_clearance_m)
        .fold(f64::INFINITY, f64::min);
    let own = rs
        .iter()
        .map(|r| r.min_footprint_clearance_not_walked_into_m)
        .fold(f64::INFINITY, f64::min);
    let triggers = triggers_cell(ctl, rs, list_triggers);
    format!(
        "| {label} | {ctl} | {done}/{k} | {at_fault} / {walked} ({neither}) | {clear:.2} ({own:.2}) | {triggers} | {} / {} |\n",
        rs.iter().map(|r| r.planner_failures).sum::<u64>(),
        rs.iter().map(|r| r.planner_fallbacks).sum::<u64>(),
    )
}

/// The triggers of `rs`: each with its time and situation (and seed, when
/// there are several runs) with `list_triggers`, else a count per kind.
fn triggers_cell(ctl: &str, rs: &[&TrackRun], list_triggers: bool) -> String {
    let k = rs.len();
    let n_trig: usize = rs.iter().map(|r| r.triggers.len()).sum();
    if ctl == "baseline" {
        "n/a (no supervisor)".to_string()
    } else if n_trig == 0 {
        "none".to_string()
    } else if list_triggers {
        rs.iter()
            .flat_map(|r| {
                r.triggers.iter().map(move |t| {
                    let seed = if k > 1 {
                        format!("seed {}: ", r.run.seed)
                    } else {
                        String::new()
                    };
                    format!("{seed}{} {:.1} s: {}", t.kind, t.t_s, t.situation)
                })
            })
            .collect::<Vec<_>>()
            .join("; ")
    } else {
        let mut by: std::collections::BTreeMap<&str, usize> = Default::default();
        for t in rs.iter().flat_map(|r| &r.triggers) {
            *by.entry(t.kind.as_str()).or_default() += 1;
        }
        by.iter()
            .map(|(kind, n)| format!("{kind} {n}"))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// Checks `--tracks` options before anything runs.
pub fn check_min_s(min_s: f64) -> Result<()> {
    if !(min_s.is_finite() && min_s > 0.0) {
        bail!("--min-s must be > 0 seconds, got {min_s}");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An obsmat text: pedestrian 3 walks north-east from (2, -1) for 6 s
    /// at 1 m/s, stops 2 s, turns back south-west for 6 s; pedestrian 4 is
    /// seen for 2 s only.
    fn synthetic() -> String {
        let dir = Vec2::new(1.0, 1.0).normalize();
        let mut text = String::new();
        let mut p = Vec2::new(2.0, -1.0);
        for k in 0..=35 {
            let t = k as f64 * 0.4;
            let v = if t < 6.0 {
                dir
            } else if t < 8.0 {
                Vec2::zeros()
            } else {
                -dir
            };
            text += &format!(
                "{:.7e} 3.0 {:.7e} 0 {:.7e} {} 0 {}\n",
                100.0 + 10.0 * k as f64,
                p.x,
                p.y,
                v.x,
                v.y
            );
            p += v * 0.4;
        }
        for k in 0..=5 {
            text += &format!("{} 4 {} 0 0 0 0 0\n", 100 + 10 * k, 0.4 * k as f64);
        }
        text
    }

    #[test]
    fn a_recorded_walk_becomes_a_scenario_with_the_documented_placement() {
        let dir = std::env::temp_dir().join(format!("tandem-recorded-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("synthetic_obsmat.txt");
        std::fs::write(&file, synthetic()).unwrap();
        let (walks, skipped) = walks_of(&file, 12.0, &Team::default()).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(skipped.len(), 1, "{skipped:?}");
        assert!(matches!(skipped[0].1, Unusable::TooShort { .. }));
        assert_eq!(walks.len(), 1);
        let (info, s) = &walks[0];
        assert_eq!(info.name, "synthetic_obsmat-p3-f100");
        assert!((info.duration_s - 14.0).abs() < 1e-9, "{}", info.duration_s);
        s.validate().unwrap();
        // The walk heads along +x from its start; the team's centre is
        // 1.5 m behind, the bar across (robots at ±0.6 m in y).
        let pts: Vec<Vec2> = s
            .person
            .track_points
            .iter()
            .map(|&[_, x, y]| Vec2::new(x, y))
            .collect();
        let start = pts[0];
        assert_eq!(s.person.start, start);
        assert!(
            (pts[30] - (start + Vec2::new(3.0, 0.0))).norm() < 1e-5,
            "{:?}",
            pts[30]
        );
        assert!((s.team.center - (start - Vec2::new(TEAM_BEHIND_M, 0.0))).norm() < 1e-9);
        assert_eq!(s.team.heading_deg, 0.0);
        let robots = s.initial_robots();
        assert!((robots[0] - (s.team.center - Vec2::new(0.0, 0.6))).norm() < 1e-9);
        assert!((robots[1] - (s.team.center + Vec2::new(0.0, 0.6))).norm() < 1e-9);
        // Replayed every 0.1 s from t = 0, after the start delay.
        assert_eq!(pts.len(), 141);
        assert!((s.person.track_points[140][0] - 14.0).abs() < 1e-9);
        assert_eq!(s.person.start_delay_s, START_DELAY_S);
        assert_open_map_with_two_clear_obstacles(s, &pts, &robots);
        // Long enough for the walk and the team's catch-up; waits by default.
        assert!(s.duration_s >= START_DELAY_S + 14.0 + FINISH_MARGIN_S);
        assert!(s.events.is_empty() && s.expect.is_empty());
        assert_eq!(s.answers, tandem_sim::scenario::Answers::default());
        // Through the file the launcher writes and the sim-driver reads.
        let text = toml::to_string_pretty(s).unwrap();
        assert_eq!(&Scenario::parse(&text, "x", None).unwrap(), s);
        // The world replays it: the person stands, then walks the track.
        let mut w = tandem_sim::world::World::new(s.clone(), 50.0, 1).unwrap();
        while w.t < START_DELAY_S + 3.0 - 1e-9 {
            w.advance();
        }
        assert!(
            (w.person.position - pts[30]).norm() < 0.03,
            "{:?}",
            w.person.position
        );
    }

    /// The open map around the walk `pts` and the team's start `robots`,
    /// and the two obstacles clear of both.
    fn assert_open_map_with_two_clear_obstacles(s: &Scenario, pts: &[Vec2], robots: &[Vec2]) {
        // The open map: at least MAP_MARGIN_M around the walk and the team.
        let inside = |p: Vec2, m: f64| {
            p.x >= s.map.min[0] + m
                && p.y >= s.map.min[1] + m
                && p.x <= s.map.max[0] - m
                && p.y <= s.map.max[1] - m
        };
        assert!(pts
            .iter()
            .chain(robots)
            .all(|&p| inside(p, MAP_MARGIN_M - 1e-9)));
        // One disc, one box, each 2.5 m from every walk point and from the
        // team's start footprint.
        assert_eq!(s.map.obstacles.len(), 2);
        assert!(matches!(s.map.obstacles[0], Shape::Disc { .. }));
        assert!(matches!(s.map.obstacles[1], Shape::Box { .. }));
        for o in &s.map.obstacles {
            for p in pts {
                assert!(o.distance(*p) >= OBSTACLE_CLEARANCE_M - 1e-9);
            }
            for r in robots {
                assert!(o.distance(*r) - s.team.robot_radius_m >= OBSTACLE_CLEARANCE_M - 1e-9);
            }
            // Not farther than needed: within 2.5 m + the shape + a grid step
            // of the nearest walk point.
            let nearest = pts
                .iter()
                .map(|p| o.distance(*p))
                .fold(f64::INFINITY, f64::min);
            assert!(nearest < OBSTACLE_CLEARANCE_M + 0.5, "{nearest}");
        }
    }

    #[test]
    fn a_standing_person_faces_the_recordings_x_axis() {
        // Jitter of a few centimetres around (1, 1): no heading of its own.
        let t = Track {
            id: 1,
            first_frame: 0.0,
            dt_s: 0.1,
            points: (0..200)
                .map(|i| Vec2::new(1.0 + 0.02 * (i % 3) as f64, 1.0))
                .collect(),
        };
        let s = scenario_from_track(&t, "x", &Team::default()).unwrap();
        assert!((s.team.center - (s.person.start - Vec2::new(TEAM_BEHIND_M, 0.0))).norm() < 1e-9);
        // Walking off along -y after 1 s of standing: heading -y.
        let t = Track {
            points: (0..200)
                .map(|i| Vec2::new(1.0, 1.0 - 0.1 * (i as f64 - 10.0).max(0.0)))
                .collect(),
            ..t
        };
        assert!((heading(&t) - Vec2::new(0.0, -1.0)).norm() < 1e-12);
    }

    #[test]
    fn a_given_team_keeps_its_object_and_its_front_robots_where_the_bar_would_be() {
        // A straight walk along +x; the team of table-4: four robots at
        // the corners of a 1.2 x 0.8 m table.
        let t = Track {
            id: 1,
            first_frame: 0.0,
            dt_s: 0.1,
            points: (0..200).map(|i| Vec2::new(0.1 * i as f64, 0.0)).collect(),
        };
        let table = Scenario::built_in("table-4").unwrap().team;
        let s = scenario_from_track(&t, "x", &table).unwrap();
        assert_eq!((s.team.robots, s.team.object), (4, table.object));
        assert_eq!(s.team.table_size_m, table.table_size_m);
        assert_eq!(s.team.heading_deg, 0.0);
        let behind = TEAM_BEHIND_M + 0.4;
        assert!((s.team.center - (s.person.start - Vec2::new(behind, 0.0))).norm() < 1e-9);
        // The front corners are TEAM_BEHIND_M behind the start, where a
        // bar's robots would be.
        let robots = s.initial_robots();
        let front = robots.iter().map(|r| r.x).fold(f64::NEG_INFINITY, f64::max);
        assert!((s.person.start.x - front - TEAM_BEHIND_M).abs() < 1e-9);
        // The obstacles keep their clearance from the whole table: its
        // corners and the middle of its back edge.
        let back_middle = s.team.center - Vec2::new(0.4, 0.0);
        for o in &s.map.obstacles {
            for p in robots.iter().chain(std::iter::once(&back_middle)) {
                let gap = o.distance(*p) - s.team.robot_radius_m;
                assert!(gap >= OBSTACLE_CLEARANCE_M - 1e-9, "{o:?} {p:?} {gap}");
            }
        }
        s.validate().unwrap();
    }

    #[test]
    fn the_situation_at_a_trigger_is_read_from_the_truth() {
        // The person walks towards the team at 1 m/s along x after walking
        // away for 3 s; the team stands at the origin; a disc in between.
        let frames: Vec<FrameRecord> = (0..=300)
            .map(|k| {
                let t = k as f64 * 0.02;
                let x = if t < 3.0 { 3.0 + t } else { 9.0 - t };
                FrameRecord {
                    t,
                    human: [x, 0.0],
                    center: [0.0, 0.0],
                    robots: vec![[0.0, -0.6], [0.0, 0.6]],
                    ..FrameRecord::default()
                }
            })
            .collect();
        let disc = Shape::Disc {
            center: Vec2::new(2.0, 0.0),
            radius: 0.3,
        };
        let c = situation_at(&frames, &[disc], 5.0).unwrap();
        assert!((c.separation_m - 4.0).abs() < 1e-9);
        assert!((c.person_away_mps + 1.0).abs() < 1e-6);
        assert!(c.person_turned_back && c.obstacle_between);
        assert!((c.footprint_clearance_m - (4.0 - 0.55)).abs() < 1e-9);
        assert_eq!(
            c.situation,
            "sep 4.0 m, person walking towards the team at 1.0 m/s (turned back), team standing, obstacle between"
        );
        let c = situation_at(&frames, &[], 2.0).unwrap();
        assert_eq!(
            c.situation,
            "sep 5.0 m, person walking away at 1.0 m/s, team standing"
        );
    }
}
