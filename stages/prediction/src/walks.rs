//! Seeded synthetic walks with noisy fixes, to score the forecast
//! (DESIGN section 4) in the tests and in `tandem-bench prediction`.
//!
//! A walk is a map plus a polyline around its obstacles; the person follows
//! the polyline with a pure-pursuit carrot (so corners are rounded the way a
//! walker rounds them) at a speed drawn in 0.6–1.3 m/s that drifts slowly
//! (Ornstein–Uhlenbeck) inside that range. Fixes are the truth plus
//! N(0, (0.05 m)²) per axis at 50 Hz, the pipeline rate.

use crate::{Fix, FixStatus, Vec2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use tandem_map::{Map, Shape};

/// Sample period of truth and fixes, seconds (50 Hz).
pub const WALK_DT_S: f64 = 0.02;
/// Standard deviation of the fix noise per axis, metres (DESIGN section 2).
pub const FIX_STD_M: f64 = 0.05;
/// Standard deviation of the fix velocity noise per axis, m/s.
pub const FIX_VELOCITY_STD_MPS: f64 = 0.1;
/// Pure-pursuit look-ahead, metres.
const LOOKAHEAD_M: f64 = 0.5;
/// The walker's disc radius (DESIGN section 2), metres.
const HUMAN_RADIUS_M: f64 = 0.25;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WalkKind {
    /// Straight line in open space.
    Open,
    /// Towards a large pillar, then round it.
    Pillar,
    /// Through a door in a wall across the room.
    Doorway,
    /// Weaving round three discs on the line of travel.
    Slalom,
    /// Along an L-shaped corridor, turning its corner.
    Corner,
    /// A recorded walk (see [`tracks_from_obsmat`]); not generated.
    Recorded,
}

impl WalkKind {
    pub const ALL: [WalkKind; 5] = [
        WalkKind::Open,
        WalkKind::Pillar,
        WalkKind::Doorway,
        WalkKind::Slalom,
        WalkKind::Corner,
    ];
    /// The kinds whose route turns around obstacles or passes a doorway.
    pub const TURNING: [WalkKind; 4] = [
        WalkKind::Pillar,
        WalkKind::Doorway,
        WalkKind::Slalom,
        WalkKind::Corner,
    ];

    pub fn name(self) -> &'static str {
        match self {
            WalkKind::Open => "open",
            WalkKind::Pillar => "pillar",
            WalkKind::Doorway => "doorway",
            WalkKind::Slalom => "slalom",
            WalkKind::Corner => "corner",
            WalkKind::Recorded => "recorded",
        }
    }
}

/// One walk: the map, the true path sampled every `dt_s`, and the fixes
/// perception would have produced at the same instants.
#[derive(Clone, Debug)]
pub struct Walk {
    pub kind: WalkKind,
    pub map: Map,
    /// Seconds between samples.
    pub dt_s: f64,
    /// True position at `t = i * dt_s`.
    pub truth: Vec<Vec2>,
    /// True velocity at `t = i * dt_s`.
    pub truth_velocity: Vec<Vec2>,
    /// Fix at `t = i * dt_s`.
    pub fixes: Vec<Fix>,
}

impl Walk {
    /// Duration of the walk, seconds.
    pub fn duration_s(&self) -> f64 {
        (self.truth.len().saturating_sub(1)) as f64 * self.dt_s
    }

    /// True position at `t` (linear between samples), `None` outside the walk.
    pub fn truth_at(&self, t: f64) -> Option<Vec2> {
        if t.is_nan() || t < 0.0 || self.truth.is_empty() {
            return None;
        }
        let x = t / self.dt_s;
        let i = x.floor() as usize;
        if i + 1 >= self.truth.len() {
            return (i + 1 == self.truth.len() && (x - i as f64) < 1e-6).then(|| self.truth[i]);
        }
        let f = x - i as f64;
        Some(self.truth[i] * (1.0 - f) + self.truth[i + 1] * f)
    }

    /// A walk from a recorded path (e.g. a pedestrian track resampled to a
    /// fixed period), with fixes drawn from the same noise model.
    pub fn from_path(map: Map, dt_s: f64, truth: Vec<Vec2>, seed: u64) -> Walk {
        let mut velocity = Vec::with_capacity(truth.len());
        for i in 0..truth.len() {
            let (a, b) = match (i.checked_sub(1), truth.get(i + 1)) {
                (_, Some(&next)) => (truth[i], next),
                (Some(prev), None) => (truth[prev], truth[i]),
                (None, None) => (truth[i], truth[i]),
            };
            velocity.push((b - a) / dt_s);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let fixes = noisy_fixes(&truth, &velocity, &mut rng);
        Walk {
            kind: WalkKind::Recorded,
            map,
            dt_s,
            truth,
            truth_velocity: velocity,
            fixes,
        }
    }
}

/// Seconds between two annotations in the EWAP sequences (2.5 per second
/// in Hotel, 10 frames at 25 fps, and in ETH, 6 frames at 15 fps).
pub const OBSMAT_DT_S: f64 = 0.4;

/// One pedestrian's recorded path, sampled every `dt_s` seconds.
#[derive(Clone, Debug, PartialEq)]
pub struct Track {
    pub id: i64,
    /// Video frame of the first observation (to name the walk).
    pub first_frame: f64,
    pub dt_s: f64,
    pub points: Vec<Vec2>,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TrackError {
    #[error("line {line}: expected 8 numbers `frame id x z y vx vz vy`")]
    BadLine { line: usize },
    #[error(
        "no walk of at least {min_duration_s} s: {observations} observations of {pedestrians} \
         pedestrians{step}",
        step = match frame_step {
            Some(s) => format!(", annotation step {s} frames"),
            None => ", no pedestrian observed twice".to_string(),
        }
    )]
    NoWalk {
        observations: usize,
        pedestrians: usize,
        frame_step: Option<f64>,
        min_duration_s: f64,
    },
}

/// The annotation step of an obsmat file, in video frames: the most common
/// frame difference between consecutive observations of one pedestrian
/// (`rows` sorted by pedestrian, then frame). Ties go to the smaller step;
/// `None` when no pedestrian is observed twice.
fn annotation_step(rows: &[(i64, f64, Vec2)]) -> Option<f64> {
    let mut counts: std::collections::BTreeMap<i64, usize> = std::collections::BTreeMap::new();
    for w in rows.windows(2) {
        let d = (w[1].1 - w[0].1).round() as i64;
        if w[0].0 == w[1].0 && d > 0 {
            *counts.entry(d).or_default() += 1;
        }
    }
    let best = counts.values().copied().max()?;
    counts
        .into_iter()
        .find(|&(_, n)| n == best)
        .map(|(d, _)| d as f64)
}

/// Parses the ETH/OpenTraj `obsmat` format (`frame id x z y vx vz vy`, one
/// observation per line; see `shared/data/pedestrians/README.md`) into
/// tracks resampled to `dt_s` by linear interpolation. The annotation step
/// in video frames is read from the file ([`annotation_step`]: 10 in Hotel,
/// 6 in ETH); consecutive observations are `obs_dt_s` apart (EWAP:
/// [`OBSMAT_DT_S`]). A pedestrian missing an observation starts a new
/// track; tracks shorter than `min_duration_s` are dropped, and a file that
/// leaves no track is an error.
pub fn tracks_from_obsmat(
    text: &str,
    obs_dt_s: f64,
    dt_s: f64,
    min_duration_s: f64,
) -> Result<Vec<Track>, TrackError> {
    let mut rows: Vec<(i64, f64, Vec2)> = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let v: Vec<f64> = line
            .split_whitespace()
            .filter_map(|w| w.parse().ok())
            .collect();
        if v.len() != 8 || !v.iter().all(|x| x.is_finite()) {
            return Err(TrackError::BadLine { line: n + 1 });
        }
        rows.push((v[1] as i64, v[0], Vec2::new(v[2], v[4])));
    }
    rows.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let frame_step = annotation_step(&rows);
    let mut tracks = Vec::new();
    if let Some(frame_step) = frame_step {
        let mut segment: Vec<Vec2> = Vec::new();
        let mut first_frame = 0.0;
        let mut flush = |id: i64, first_frame: f64, segment: &mut Vec<Vec2>| {
            let duration = segment.len().saturating_sub(1) as f64 * obs_dt_s;
            if segment.len() >= 2 && duration >= min_duration_s {
                let n = (duration / dt_s + 1e-9).floor() as usize;
                let points = (0..=n)
                    .map(|k| {
                        let x = k as f64 * dt_s / obs_dt_s;
                        let i = (x.floor() as usize).min(segment.len() - 2);
                        let f = x - i as f64;
                        segment[i] * (1.0 - f) + segment[i + 1] * f
                    })
                    .collect();
                tracks.push(Track {
                    id,
                    first_frame,
                    dt_s,
                    points,
                });
            }
            segment.clear();
        };
        let mut last: Option<(i64, f64)> = None;
        for &(id, frame, p) in &rows {
            if let Some((lid, lframe)) = last {
                if lid != id || (frame - lframe - frame_step).abs() > 0.5 {
                    flush(lid, first_frame, &mut segment);
                }
            }
            if segment.is_empty() {
                first_frame = frame;
            }
            segment.push(p);
            last = Some((id, frame));
        }
        if let Some((lid, _)) = last {
            flush(lid, first_frame, &mut segment);
        }
    }
    if tracks.is_empty() {
        let mut ids: Vec<i64> = rows.iter().map(|r| r.0).collect();
        ids.dedup();
        return Err(TrackError::NoWalk {
            observations: rows.len(),
            pedestrians: ids.len(),
            frame_step,
            min_duration_s,
        });
    }
    Ok(tracks)
}

/// An open workspace holding every track with `margin` metres around it
/// (the recorded scene's obstacles are not known).
pub fn map_around(tracks: &[Track], margin: f64) -> Map {
    let mut lo = Vec2::new(f64::INFINITY, f64::INFINITY);
    let mut hi = -lo;
    for p in tracks.iter().flat_map(|t| &t.points) {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    if !(lo.x.is_finite() && hi.x.is_finite()) {
        return Map::open([0.0, 0.0], [1.0, 1.0]);
    }
    Map::open(
        [lo.x - margin, lo.y - margin],
        [hi.x + margin, hi.y + margin],
    )
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum WalkError {
    #[error("no collision-free {0:?} walk found for this seed")]
    NoValidWalk(WalkKind),
}

fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

fn disc(center: Vec2, radius: f64) -> Shape {
    Shape::Disc { center, radius }
}

/// Axis-aligned box from its corners.
fn rect(lo: Vec2, hi: Vec2) -> Shape {
    Shape::Box {
        center: (lo + hi) / 2.0,
        half_extents: (hi - lo) / 2.0,
        angle: 0.0,
    }
}

fn layout(kind: WalkKind, rng: &mut ChaCha8Rng) -> (Map, Vec<Vec2>) {
    match kind {
        WalkKind::Open => {
            let map = Map::open([0.0, 0.0], [30.0, 14.0]);
            let start = Vec2::new(2.0, 7.0 + uniform(rng, -2.0, 2.0));
            let a = uniform(rng, -0.15, 0.15);
            (map, vec![start, start + Vec2::new(a.cos(), a.sin()) * 24.0])
        }
        WalkKind::Pillar => pillar(rng),
        WalkKind::Doorway => doorway(rng),
        WalkKind::Slalom => slalom(rng),
        WalkKind::Recorded => (Map::open([0.0, 0.0], [1.0, 1.0]), Vec::new()),
        WalkKind::Corner => {
            let mut map = Map::open([0.0, 0.0], [11.0, 12.0]);
            map.obstacles
                .push(rect(Vec2::new(0.0, 2.5), Vec2::new(8.5, 12.0)));
            let y = 1.25 + uniform(rng, -0.3, 0.3);
            let x = 9.75 + uniform(rng, -0.3, 0.3);
            let pts = vec![
                Vec2::new(1.0, y),
                Vec2::new(x, y),
                Vec2::new(9.75 + uniform(rng, -0.3, 0.3), 11.0),
            ];
            (map, pts)
        }
    }
}

/// Round a pillar of random radius, on a random side.
fn pillar(rng: &mut ChaCha8Rng) -> (Map, Vec<Vec2>) {
    let mut map = Map::open([0.0, 0.0], [16.0, 10.0]);
    let c = Vec2::new(8.0, 5.0 + uniform(rng, -0.5, 0.5));
    let r = uniform(rng, 0.8, 1.3);
    map.obstacles.push(disc(c, r));
    let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
    let path_r = r + HUMAN_RADIUS_M + uniform(rng, 0.35, 0.6);
    let mut pts = vec![Vec2::new(1.5, c.y + uniform(rng, -1.0, 1.0))];
    for deg in [160.0f64, 140.0, 120.0, 100.0, 80.0, 60.0, 40.0, 20.0] {
        let th = deg.to_radians();
        pts.push(c + Vec2::new(th.cos(), side * th.sin()) * path_r);
    }
    pts.push(Vec2::new(14.5, c.y + uniform(rng, -1.5, 1.5)));
    (map, pts)
}

/// Through a door in a wall across the room.
fn doorway(rng: &mut ChaCha8Rng) -> (Map, Vec<Vec2>) {
    let mut map = Map::open([0.0, 0.0], [16.0, 10.0]);
    let yd = uniform(rng, 2.5, 7.5);
    let half_w = uniform(rng, 0.6, 0.8);
    map.obstacles
        .push(rect(Vec2::new(7.9, 0.0), Vec2::new(8.1, yd - half_w)));
    map.obstacles
        .push(rect(Vec2::new(7.9, yd + half_w), Vec2::new(8.1, 10.0)));
    // Start and goal 1.5–3 m off the door's line, so the walker
    // always turns towards the door and again after it.
    let off_line = |rng: &mut ChaCha8Rng| {
        let d = uniform(rng, 1.5, 3.0);
        let up = if yd + d > 8.8 {
            false
        } else if yd - d < 1.2 {
            true
        } else {
            rng.random::<bool>()
        };
        if up {
            yd + d
        } else {
            yd - d
        }
    };
    let pts = vec![
        Vec2::new(1.5, off_line(rng)),
        Vec2::new(uniform(rng, 6.6, 7.0), yd),
        Vec2::new(uniform(rng, 9.0, 9.4), yd),
        Vec2::new(14.5, off_line(rng)),
    ];
    (map, pts)
}

/// Round three discs, alternating sides.
fn slalom(rng: &mut ChaCha8Rng) -> (Map, Vec<Vec2>) {
    let mut map = Map::open([0.0, 0.0], [20.0, 10.0]);
    let mut pts = vec![Vec2::new(1.5, 5.0 + uniform(rng, -0.5, 0.5))];
    let mut side = if rng.random::<bool>() { 1.0 } else { -1.0 };
    for x in [5.0, 10.0, 15.0] {
        let c = Vec2::new(x, 5.0 + uniform(rng, -0.3, 0.3));
        let r = uniform(rng, 0.6, 0.9);
        map.obstacles.push(disc(c, r));
        pts.push(c + Vec2::new(0.0, side * (r + HUMAN_RADIUS_M + uniform(rng, 0.4, 0.6))));
        side = -side;
    }
    pts.push(Vec2::new(18.5, 5.0 + uniform(rng, -0.5, 0.5)));
    (map, pts)
}

/// Point at arc length `s` along the polyline.
fn point_at(pts: &[Vec2], cum: &[f64], s: f64) -> Vec2 {
    let total = *cum.last().unwrap_or(&0.0);
    let s = s.clamp(0.0, total);
    let seg = cum.partition_point(|&c| c <= s).clamp(1, pts.len() - 1);
    let len = cum[seg] - cum[seg - 1];
    let f = if len > 0.0 {
        (s - cum[seg - 1]) / len
    } else {
        0.0
    };
    pts[seg - 1] + (pts[seg] - pts[seg - 1]) * f
}

/// Pure pursuit along `pts`; returns positions and velocities every
/// `WALK_DT_S`.
fn follow(pts: &[Vec2], rng: &mut ChaCha8Rng) -> (Vec<Vec2>, Vec<Vec2>) {
    if pts.len() < 2 {
        return (Vec::new(), Vec::new());
    }
    let mut cum = vec![0.0];
    for w in pts.windows(2) {
        cum.push(cum.last().unwrap_or(&0.0) + (w[1] - w[0]).norm());
    }
    let total = *cum.last().unwrap_or(&0.0);
    let base = uniform(rng, 0.6, 1.3);
    let mut speed = base;
    let mut p = pts[0];
    let mut s_c = 0.0;
    let (mut pos, mut vel) = (Vec::new(), Vec::new());
    let dt = WALK_DT_S;
    for _ in 0..200_000 {
        while s_c < total && (point_at(pts, &cum, s_c) - p).norm() < LOOKAHEAD_M {
            s_c = (s_c + 0.01).min(total);
        }
        let d = point_at(pts, &cum, s_c) - p;
        let dist = d.norm();
        if s_c >= total && dist < speed * dt {
            break;
        }
        let v = d * (speed / dist.max(1e-9));
        pos.push(p);
        vel.push(v);
        p += v * dt;
        // Speed drifts around the walker's own pace, within 0.6–1.3 m/s.
        let n: f64 = rng.sample(StandardNormal);
        speed = (speed + 0.3 * (base - speed) * dt + 0.08 * dt.sqrt() * n).clamp(0.6, 1.3);
    }
    (pos, vel)
}

fn noisy_fixes(truth: &[Vec2], velocity: &[Vec2], rng: &mut ChaCha8Rng) -> Vec<Fix> {
    let var = FIX_STD_M * FIX_STD_M;
    truth
        .iter()
        .zip(velocity)
        .map(|(p, v)| {
            let n = Vec2::new(rng.sample(StandardNormal), rng.sample(StandardNormal));
            let nv = Vec2::new(rng.sample(StandardNormal), rng.sample(StandardNormal));
            Fix {
                position: p + n * FIX_STD_M,
                velocity: v + nv * FIX_VELOCITY_STD_MPS,
                cov: [[var, 0.0], [0.0, var]],
                status: FixStatus::Ok,
            }
        })
        .collect()
}

/// The walk of `kind` for `seed`: the same seed always gives the same walk.
pub fn generate(kind: WalkKind, seed: u64) -> Result<Walk, WalkError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (kind as u64).wrapping_mul(0x51_7cc1_b727_220a));
    for _ in 0..20 {
        let (map, pts) = layout(kind, &mut rng);
        let (truth, truth_velocity) = follow(&pts, &mut rng);
        let clear = truth.len() > 10
            && truth
                .iter()
                .all(|&p| map.distance(p) >= HUMAN_RADIUS_M + 0.02);
        if clear {
            let fixes = noisy_fixes(&truth, &truth_velocity, &mut rng);
            return Ok(Walk {
                kind,
                map,
                dt_s: WALK_DT_S,
                truth,
                truth_velocity,
                fixes,
            });
        }
    }
    Err(WalkError::NoValidWalk(kind))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn walks_are_free_seeded_and_at_walking_speed() {
        for kind in WalkKind::ALL {
            for seed in 0..10 {
                let w = generate(kind, seed).unwrap();
                let again = generate(kind, seed).unwrap();
                assert_eq!(w.truth, again.truth);
                assert!(w.duration_s() > 8.0, "{kind:?} {seed}: {}", w.duration_s());
                for (p, v) in w.truth.iter().zip(&w.truth_velocity) {
                    assert!(w.map.distance(*p) >= 0.25);
                    let s = v.norm();
                    assert!(
                        (0.6 - 1e-9..=1.3 + 1e-9).contains(&s),
                        "{kind:?}: speed {s}"
                    );
                }
                let err: f64 = w
                    .fixes
                    .iter()
                    .zip(&w.truth)
                    .map(|(f, p)| (f.position - p).norm_squared())
                    .sum::<f64>()
                    / w.truth.len() as f64;
                // E|e|² = 2 σ² = 0.005 m².
                assert!((err - 0.005).abs() < 0.001, "{kind:?}: {err}");
            }
        }
    }

    #[test]
    fn turning_walks_turn() {
        for kind in WalkKind::TURNING {
            let w = generate(kind, 3).unwrap();
            let first = w.truth_velocity[0].normalize();
            let max_turn = w
                .truth_velocity
                .iter()
                .map(|v| first.dot(&v.normalize()).clamp(-1.0, 1.0).acos())
                .fold(0.0, f64::max);
            assert!(max_turn > 0.5, "{kind:?} turns {max_turn} rad only");
        }
    }

    #[test]
    fn obsmat_tracks_are_split_at_gaps_and_resampled() {
        // Pedestrian 1: four observations 0.4 s apart, then a gap, then two.
        // Pedestrian 2: one observation (dropped).
        let text = "\
            1 1 0.0 0 0.0 1 0 0\n\
            11 1 0.4 0 0.0 1 0 0\n\
            21 1 0.8 0 0.2 1 0 0\n\
            31 1 1.2 0 0.4 1 0 0\n\
            61 1 5.0 0 5.0 0 0 0\n\
            71 1 5.4 0 5.0 0 0 0\n\
            1 2 3.0 0 3.0 0 0 0\n";
        let tracks = tracks_from_obsmat(text, 0.4, 0.1, 0.3).unwrap();
        assert_eq!(tracks.len(), 2);
        assert_eq!(tracks[0].id, 1);
        // 1.2 s at 0.1 s: 13 points; the middle of the first interval.
        assert_eq!(tracks[0].points.len(), 13);
        assert!((tracks[0].points[1] - Vec2::new(0.1, 0.0)).norm() < 1e-12);
        assert!((tracks[0].points[12] - Vec2::new(1.2, 0.4)).norm() < 1e-12);
        assert_eq!(tracks[1].points.len(), 5);
        assert!(tracks_from_obsmat("1 2 3", 0.4, 0.1, 0.0).is_err());
        assert_eq!(tracks[0].first_frame, 1.0);
        assert_eq!(tracks[1].first_frame, 61.0);
        let map = map_around(&tracks, 2.0);
        assert_eq!(map.min, [-2.0, -2.0]);
        assert_eq!(map.max, [7.4, 7.0]);
        let walk = Walk::from_path(map, 0.1, tracks[0].points.clone(), 1);
        assert_eq!(walk.fixes.len(), 13);
        assert!((walk.truth_velocity[0] - Vec2::new(1.0, 0.0)).norm() < 1e-9);
    }

    #[test]
    fn obsmat_annotation_step_is_read_from_the_file() {
        // An ETH-like file: every 6 frames, 0.4 s apart. Pedestrian 7 walks
        // 2 s along x at 1 m/s, misses one annotation, then walks on;
        // pedestrian 8 walks 1.6 s. Written in the file's scientific notation.
        let mut text = String::new();
        for k in 0..6 {
            let f = 100.0 + 6.0 * k as f64;
            text += &format!("{f:.7e} 7.0 {:.7e} 0 2.0 1 0 0\n", 0.4 * k as f64);
        }
        for k in 7..10 {
            let f = 100.0 + 6.0 * k as f64;
            text += &format!("{f:.7e} 7.0 {:.7e} 0 2.0 1 0 0\n", 0.4 * k as f64);
        }
        for k in 0..5 {
            let f = 130.0 + 6.0 * k as f64;
            text += &format!("{f:.7e} 8.0 0.0 0 {:.7e} 0 0 1\n", -0.4 * k as f64);
        }
        assert_eq!(
            annotation_step(&{
                let mut rows: Vec<(i64, f64, Vec2)> = text
                    .lines()
                    .map(|l| {
                        let v: Vec<f64> =
                            l.split_whitespace().map(|w| w.parse().unwrap()).collect();
                        (v[1] as i64, v[0], Vec2::new(v[2], v[4]))
                    })
                    .collect();
                rows.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
                rows
            }),
            Some(6.0)
        );
        let tracks = tracks_from_obsmat(&text, OBSMAT_DT_S, 0.1, 1.0).unwrap();
        // 7: 2.0 s (split at the missed annotation; its 0.8 s tail dropped);
        // 8: 1.6 s.
        assert_eq!(tracks.len(), 2, "{tracks:?}");
        assert_eq!((tracks[0].id, tracks[0].points.len()), (7, 21));
        assert!((tracks[0].points[20] - Vec2::new(2.0, 2.0)).norm() < 1e-9);
        assert!((tracks[0].points[5] - Vec2::new(0.5, 2.0)).norm() < 1e-9);
        assert_eq!((tracks[1].id, tracks[1].points.len()), (8, 17));
        assert!((tracks[1].points[16] - Vec2::new(0.0, -1.6)).norm() < 1e-9);
    }

    #[test]
    fn an_obsmat_file_without_a_usable_walk_is_an_error() {
        let short = "1 1 0 0 0 0 0 0\n11 1 0.4 0 0 0 0 0\n1 2 5 0 5 0 0 0\n";
        let e = tracks_from_obsmat(short, OBSMAT_DT_S, 0.1, 4.0).unwrap_err();
        assert_eq!(
            e,
            TrackError::NoWalk {
                observations: 3,
                pedestrians: 2,
                frame_step: Some(10.0),
                min_duration_s: 4.0
            }
        );
        let msg = e.to_string();
        assert!(msg.contains("no walk of at least 4 s"), "{msg}");
        assert!(msg.contains("annotation step 10 frames"), "{msg}");
        // Only single observations: no step at all.
        let e = tracks_from_obsmat("1 1 0 0 0 0 0 0\n1 2 1 0 1 0 0 0\n", OBSMAT_DT_S, 0.1, 0.0)
            .unwrap_err();
        assert!(
            e.to_string().contains("no pedestrian observed twice"),
            "{e}"
        );
        let e = tracks_from_obsmat("# empty\n", OBSMAT_DT_S, 0.1, 0.0).unwrap_err();
        assert!(e.to_string().contains("0 observations"), "{e}");
    }

    #[test]
    fn truth_interpolates() {
        let w = generate(WalkKind::Open, 1).unwrap();
        let mid = w.truth_at(0.5 * w.dt_s).unwrap();
        assert!((mid - (w.truth[0] + w.truth[1]) / 2.0).norm() < 1e-12);
        assert!(w.truth_at(w.duration_s() + 1.0).is_none());
        assert!(w.truth_at(-1.0).is_none());
    }
}
