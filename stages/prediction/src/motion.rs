//! The map-aware motion model `p(x_t | x_{t-1}, M)` of eq. (3): velocity
//! random walk, speed cap, steering round obstacles ahead (the smallest
//! turn that clears the course, else along the surface), wrapping round
//! obstacles passed closely, and sliding along any boundary a step would
//! cross, so a particle never stands inside the map inflated by the
//! person's radius, nor inside a known moving disc.
//!
//! A clearance grid (signed distance and its normal at every cell centre,
//! built once) answers the common case, a particle far from everything, in
//! O(1); the exact closed-form distances of `tandem_map` are evaluated only
//! near a surface.

use crate::{MovingDisc, Vec2};
use rand::RngCore;
use rand_chacha::ChaCha8Rng;
use tandem_map::Map;

/// A pushed-out particle is placed this far outside the inflated surface,
/// so the `f32` tube still reads as free after rounding, metres.
pub(crate) const PUSH_MARGIN_M: f64 = 1e-4;
/// A point counts as free only this far outside the inflated surface, so
/// that its `f32` copy in the tube (rounding error under 6 µm within
/// ±64 m of the origin) is free too, metres.
pub(crate) const FREE_GUARD_M: f64 = 2e-5;
/// Probing of the steering ray: longest spacing of the probes, most
/// probes, and the clearance that counts as a hit, metres.
const RAY_PROBE_M: f64 = 0.45;
const MAX_RAY_PROBES: usize = 4;
const RAY_HIT_M: f64 = 0.05;
/// Gap search of the steering (see `Motion::steer`): turns of 15° up to
/// 90° either way. Up to 30°, 45°, 60° and 90° were tried: 90° was best
/// on corner walks (ADE 24 % below the baseline's against 15 % with 45°),
/// alike elsewhere.
const GAP_STEP_RAD: f64 = std::f64::consts::PI / 12.0;
const MAX_GAP_STEPS: usize = 6;
/// Wrapping round an obstacle passed closely (see `Motion::wrap`): reach
/// beyond the inflated surface, metres, and the largest fraction of the
/// outward velocity removed per step. Reaches of 0.5–1.2 m and gains of
/// 0.1–0.6 were tried; a gain of 0.6 over-turned (slalom coverage at h = 10
/// fell to 0.89).
const WRAP_DISTANCE_M: f64 = 0.8;
const WRAP_GAIN: f64 = 0.2;
/// Probing of the intent ray (`heads_into`).
const GATE_MIN_STEP_M: f64 = 0.2;
const MAX_GATE_PROBES: usize = 12;
/// Cap on the grid size (cells); a bigger map gets coarser cells.
const MAX_GRID_CELLS: usize = 1 << 20;

/// Signed distance and normal of the map sampled at cell centres. The
/// distances are stored in millimetres rounded down (`i16`, saturating at
/// ±32 m), so the grid of a 20 m x 10 m map at 0.1 m is 40 kB and stays in
/// cache; rounding down keeps every bound drawn from it conservative.
#[derive(Clone, Debug)]
struct ClearanceGrid {
    origin: Vec2,
    resolution: f64,
    inv_resolution: f64,
    width: usize,
    height: usize,
    /// Half the cell diagonal: the distance at any point of a cell is at
    /// least the centre's minus this (the distance is 1-Lipschitz).
    half_diag: f64,
    distance_mm: Vec<i16>,
    normal: Vec<[f32; 2]>,
    /// Largest grid coordinates inside the grid, `width - 0.5`, `height - 0.5`.
    x_max: f64,
    y_max: f64,
}

/// Thresholds of the hot checks in the grid's integer millimetres, so a
/// check is one load and one integer compare.
#[derive(Clone, Copy, Debug)]
struct Thresholds {
    /// A cell whose stored distance is at least this is free everywhere
    /// for the person's disc (plus `FREE_GUARD_M`).
    free_mm: i32,
    /// Radius of the person, mm (rounded down: a probe reads as a hit no
    /// later than with the exact radius).
    radius_mm: i32,
    /// A ray probe whose clearance is at most this is a hit, mm.
    hit_mm: i32,
}

impl ClearanceGrid {
    fn new(map: &Map, resolution: f64) -> Self {
        let size = Vec2::new(map.max[0] - map.min[0], map.max[1] - map.min[1]);
        let mut res = resolution;
        let cells_at =
            |r: f64| ((size.x / r).ceil().max(1.0) * (size.y / r).ceil().max(1.0)) as usize;
        while cells_at(res) > MAX_GRID_CELLS {
            res *= 1.5;
        }
        let width = (size.x / res).ceil().max(1.0) as usize;
        let height = (size.y / res).ceil().max(1.0) as usize;
        let origin = Vec2::new(map.min[0], map.min[1]);
        let mut distance_mm = Vec::with_capacity(width * height);
        let mut normal = Vec::with_capacity(width * height);
        for y in 0..height {
            for x in 0..width {
                let c = origin + Vec2::new((x as f64 + 0.5) * res, (y as f64 + 0.5) * res);
                let cl = map.clearance(c);
                distance_mm.push((cl.distance * 1000.0).floor().clamp(-32767.0, 32767.0) as i16);
                normal.push([cl.normal.x as f32, cl.normal.y as f32]);
            }
        }
        Self {
            origin,
            resolution: res,
            inv_resolution: 1.0 / res,
            width,
            height,
            half_diag: res * std::f64::consts::FRAC_1_SQRT_2,
            distance_mm,
            normal,
            x_max: width as f64 - 0.5,
            y_max: height as f64 - 0.5,
        }
    }

    #[inline]
    fn index(&self, p: Vec2) -> Option<usize> {
        let q = (p - self.origin) * self.inv_resolution;
        // Also false for NaN.
        if !(q.x >= 0.0 && q.y >= 0.0) {
            return None;
        }
        // One truncating conversion each (`as usize` adds saturation code).
        let (x, y) = (q.x as i64 as usize, q.y as i64 as usize);
        (x < self.width && y < self.height).then(|| y * self.width + x)
    }

    /// Distance at the centre of the cell holding `p` (a lower bound of it,
    /// to the millimetre), metres.
    #[inline]
    fn distance(&self, i: usize) -> f64 {
        self.distance_mm[i] as f64 * 1e-3
    }

    /// The stored distance of cell `i`, mm.
    #[inline]
    fn distance_mm(&self, i: usize) -> i32 {
        self.distance_mm[i] as i32
    }

    /// Index of the cell at grid coordinates `q` (cell units from the
    /// origin), clamped into the grid (NaN gives the first row or column).
    #[inline]
    fn index_clamped(&self, q: Vec2) -> usize {
        // Clamped as floats (`max` maps NaN to 0), then one truncation each.
        let x = q.x.max(0.0).min(self.x_max) as i64 as usize;
        let y = q.y.max(0.0).min(self.y_max) as i64 as usize;
        y * self.width + x
    }

    #[inline]
    fn normal(&self, i: usize) -> Vec2 {
        let n = self.normal[i];
        Vec2::new(n[0] as f64, n[1] as f64)
    }
}

/// What a motion step does besides the velocity random walk and sliding.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Mode {
    /// The filter's prediction: slide only.
    Slide,
    /// A forecast step: slide and wrap round obstacles passed closely.
    Walk,
    /// A forecast step that also steers round an obstacle ahead.
    Steer,
}

/// "No cell known" for the per-particle grid cell cache of `Motion::step`.
pub(crate) const NO_CELL: u32 = u32::MAX;

/// Counts of what one propagation did.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct StepCounts {
    pub slid: u32,
    pub pushed: u32,
    pub unresolved: u32,
}

#[derive(Clone, Debug)]
pub(crate) struct Motion {
    map: Map,
    grid: ClearanceGrid,
    normal: NormalTable,
    thresholds: Thresholds,
    /// Wrapping acts where the grid's stored distance is at most this, mm.
    wrap_mm: i32,
    /// Cosine and sine of the turns tried by the gap search, k · GAP_STEP_RAD.
    gap_turns: [(f64, f64); MAX_GAP_STEPS],
    /// 1 / (`wrap_mm` - radius), per mm.
    wrap_inv_span: f64,
    radius: f64,
    max_speed: f64,
    avoid_time: f64,
    /// Longest sub-step in time: a sub-step moves at most `max_step_m`,
    /// less than the thickness of any inflated obstacle (2 r), so a particle
    /// cannot tunnel through one.
    max_substep_s: f64,
}

impl Motion {
    pub fn new(map: Map, radius: f64, max_speed: f64, avoid_time: f64, resolution: f64) -> Self {
        let grid = ClearanceGrid::new(&map, resolution);
        let max_step_m = radius.max(0.05);
        // One millimetre more than the exact bound: rounding can only send
        // a point to the exact check, never skip it.
        let free_mm = ((radius + FREE_GUARD_M + grid.half_diag) * 1000.0).ceil() as i32 + 1;
        let radius_mm = (radius * 1000.0).floor() as i32;
        let thresholds = Thresholds {
            free_mm,
            radius_mm,
            hit_mm: radius_mm + (RAY_HIT_M * 1000.0).round() as i32,
        };
        let wrap_mm = radius_mm + (WRAP_DISTANCE_M * 1000.0) as i32;
        Self {
            map,
            grid,
            normal: NormalTable::new(),
            thresholds,
            wrap_mm,
            gap_turns: std::array::from_fn(|k| {
                let a = (k + 1) as f64 * GAP_STEP_RAD;
                (a.cos(), a.sin())
            }),
            wrap_inv_span: 1.0 / (wrap_mm - radius_mm).max(1) as f64,
            radius,
            max_speed,
            avoid_time,
            max_substep_s: max_step_m / max_speed,
        }
    }

    pub fn map(&self) -> &Map {
        &self.map
    }

    /// Number of equal sub-steps `dt` must be cut into.
    pub fn substeps(&self, dt: f64) -> usize {
        ((dt / self.max_substep_s).ceil() as usize).max(1)
    }

    /// True when a disc of the person's radius at `p` touches no static
    /// obstacle or wall.
    #[inline]
    pub fn is_free(&self, p: Vec2) -> bool {
        if let Some(i) = self.grid.index(p) {
            if self.grid.distance_mm(i) >= self.thresholds.free_mm {
                return true;
            }
        }
        self.map.distance(p) >= self.radius + FREE_GUARD_M
    }

    /// The nearest free point to `p` found by pushing out along the
    /// surface normal (a few times, for corners), else by searching the
    /// grid in rings up to `max_search_m`.
    pub fn project_free(&self, p: Vec2, max_search_m: f64) -> Option<Vec2> {
        if !(p.x.is_finite() && p.y.is_finite()) {
            return None;
        }
        let mut q = p;
        for _ in 0..6 {
            let c = self.map.clearance(q);
            if c.distance >= self.radius + FREE_GUARD_M {
                return Some(q);
            }
            q += c.normal * (self.radius + PUSH_MARGIN_M - c.distance);
        }
        if self.is_free(q) {
            return Some(q);
        }
        // Ring search over cell centres, nearest first within each ring.
        let g = &self.grid;
        let far = |v: f64, lo: f64, n: usize| {
            v < lo - max_search_m || v > lo + n as f64 * g.resolution + max_search_m
        };
        if far(p.x, g.origin.x, g.width) || far(p.y, g.origin.y, g.height) {
            return None;
        }
        let cx = ((p.x - g.origin.x) / g.resolution).floor() as i64;
        let cy = ((p.y - g.origin.y) / g.resolution).floor() as i64;
        let rings = (max_search_m / g.resolution).ceil() as i64;
        for r in 0..=rings {
            let mut best: Option<(f64, Vec2)> = None;
            for dy in -r..=r {
                for dx in -r..=r {
                    if dx.abs() != r && dy.abs() != r {
                        continue;
                    }
                    let (x, y) = (cx + dx, cy + dy);
                    if x < 0 || y < 0 || x >= g.width as i64 || y >= g.height as i64 {
                        continue;
                    }
                    let c = g.origin
                        + Vec2::new(
                            (x as f64 + 0.5) * g.resolution,
                            (y as f64 + 0.5) * g.resolution,
                        );
                    if self.map.distance(c) >= self.radius + FREE_GUARD_M {
                        let d = (c - p).norm_squared();
                        if best.is_none_or(|(bd, _)| d < bd) {
                            best = Some((d, c));
                        }
                    }
                }
            }
            if let Some((_, c)) = best {
                return Some(c);
            }
        }
        None
    }

    /// Advances one particle by `dt` (sub-stepped) with velocity noise of
    /// `noise` m/s per sqrt(s). `t_rel` is the time of the start of the step
    /// relative to the time at which the moving discs' centres are given.
    /// `p` must be free on entry; it is free on exit.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    pub fn advance(
        &self,
        p: &mut Vec2,
        v: &mut Vec2,
        dt: f64,
        substeps: usize,
        noise: f64,
        rng: &mut ChaCha8Rng,
        moving: &[MovingDisc],
        t_rel: f64,
        mode: Mode,
        cell: &mut u32,
        counts: &mut StepCounts,
    ) {
        let h = dt / substeps as f64;
        let sigma = noise * h.sqrt();
        for s in 0..substeps {
            let dv = self.normal.gaussian2(rng, sigma);
            self.step(
                p,
                v,
                cell,
                h,
                dv,
                moving,
                t_rel + (s + 1) as f64 * h,
                mode,
                counts,
            );
        }
    }

    /// As [`Self::advance`] for two particles driven by opposite noise
    /// (antithetic pair): in open space their mean follows the noiseless
    /// path exactly, so the tube's mean carries far less Monte Carlo error.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    pub fn advance_pair(
        &self,
        a: (&mut Vec2, &mut Vec2, &mut u32),
        b: (&mut Vec2, &mut Vec2, &mut u32),
        dt: f64,
        substeps: usize,
        noise: f64,
        rng: &mut ChaCha8Rng,
        moving: &[MovingDisc],
        t_rel: f64,
        mode: Mode,
        counts: &mut StepCounts,
    ) {
        let h = dt / substeps as f64;
        let sigma = noise * h.sqrt();
        for s in 0..substeps {
            let dv = self.normal.gaussian2(rng, sigma);
            let t = t_rel + (s + 1) as f64 * h;
            self.step(a.0, a.1, a.2, h, dv, moving, t, mode, counts);
            self.step(b.0, b.1, b.2, h, -dv, moving, t, mode, counts);
        }
    }

    /// One motion step of length `h` with velocity increment `dv`; `t_end`
    /// is the time of its end relative to the moving discs' stamp. `cell`
    /// is the grid cell of `p` from the step before, or [`NO_CELL`]; it is
    /// updated to the cell of the new `p`.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn step(
        &self,
        p: &mut Vec2,
        v: &mut Vec2,
        cell: &mut u32,
        h: f64,
        dv: Vec2,
        moving: &[MovingDisc],
        t_end: f64,
        mode: Mode,
        counts: &mut StepCounts,
    ) {
        // Velocity random walk (paper 2.2: noise on each particle's velocity
        // at every step), capped at a human top speed.
        *v += dv;
        let speed_sq = v.norm_squared();
        if speed_sq > self.max_speed * self.max_speed {
            *v *= self.max_speed / speed_sq.sqrt();
        }
        if mode != Mode::Slide {
            // One grid look-up for both behaviours, usually the one the
            // step before made for its end point.
            let here = if *cell != NO_CELL {
                Some(*cell as usize)
            } else {
                self.grid.index(*p)
            };
            if let Some(c) = here {
                if mode == Mode::Steer {
                    self.steer(*p, c, v);
                }
                self.wrap(c, v);
            }
        }
        let to = *p + *v * h;
        // The fast path of `slide`: the end point's cell is free.
        if let Some(c) = self.grid.index(to) {
            if self.grid.distance_mm(c) >= self.thresholds.free_mm {
                *p = to;
                *cell = c as u32;
                if !moving.is_empty() && self.avoid_moving(p, v, moving, t_end, counts) {
                    *cell = NO_CELL;
                }
                return;
            }
        }
        *p = self.slide(*p, to, v, counts);
        *cell = NO_CELL;
        if !moving.is_empty() {
            self.avoid_moving(p, v, moving, t_end, counts);
        }
    }

    /// Distance along the ray `p + s * dir` (unit `dir`) to the inflated
    /// map, and the surface normal there, if it is within `max_len`. The
    /// first `skip` metres are known to be clear (the clearance at `p`);
    /// beyond, the ray is probed on the clearance grid at evenly spaced
    /// points, `RAY_PROBE_M` apart or, on a long ray, `MAX_RAY_PROBES` of
    /// them (0.6 m apart at 1.2 m/s and 2 s). The probes do not depend on
    /// each other, so they run in parallel in the CPU. A grazing ray may be
    /// reported a few centimetres early, and an obstacle thinner than the
    /// spacing may be missed: this only delays the turn, the exact slide
    /// still keeps every particle free.
    #[inline]
    fn ray_hit(&self, p: Vec2, dir: Vec2, skip: f64, max_len: f64) -> Option<(f64, Vec2)> {
        let g = &self.grid;
        let span = max_len - skip;
        if span <= 0.0 {
            return None;
        }
        // ceil(span / RAY_PROBE_M) (but for exact multiples) without a libm
        // call: the x86-64 baseline has no rounding instruction.
        let n = ((span * (1.0 / RAY_PROBE_M)) as usize + 1).min(MAX_RAY_PROBES);
        let spacing = span / n as f64;
        // Probes in grid coordinates. A probe beyond the grid reads the
        // border cell, which lies on the workspace wall.
        let q0 = (p - g.origin) * g.inv_resolution;
        let dq = dir * g.inv_resolution;
        let mut prev = skip;
        for i in 1..=n {
            let s = skip + spacing * i as f64;
            let c = g.index_clamped(q0 + dq * s);
            let d_mm = g.distance_mm(c);
            if d_mm <= self.thresholds.hit_mm {
                // The surface lies about `free` before the probe (further
                // back if the probe is inside), not before the last probe.
                let free = (d_mm - self.thresholds.radius_mm) as f64 * 1e-3;
                let at = (s + free.min(0.0)).max(prev);
                return Some((at, g.normal(c)));
            }
            prev = s;
        }
        None
    }

    /// True when the straight line from `p` along `v` comes within
    /// `margin_m` of the inflated map within `reach_m` metres. Sphere
    /// tracing on the clearance grid: each probe advances by the clearance
    /// it reads (at least `GATE_MIN_STEP_M`), at most `MAX_GATE_PROBES`
    /// probes (a ray still grazing a surface then counts as heading into it).
    pub fn heads_into(&self, p: Vec2, v: Vec2, reach_m: f64, margin_m: f64) -> bool {
        let speed_sq = v.norm_squared();
        if speed_sq < 1e-12 {
            return false;
        }
        let g = &self.grid;
        let dir = v / speed_sq.sqrt();
        let q0 = (p - g.origin) * g.inv_resolution;
        let dq = dir * g.inv_resolution;
        let hit_mm = self.thresholds.radius_mm + (margin_m * 1000.0) as i32;
        let mut s = 0.0;
        for _ in 0..MAX_GATE_PROBES {
            let d_mm = g.distance_mm(g.index_clamped(q0 + dq * s));
            if d_mm <= hit_mm {
                return true;
            }
            s += ((d_mm - hit_mm) as f64 * 1e-3 - g.half_diag).max(GATE_MIN_STEP_M);
            if s > reach_m {
                return false;
            }
        }
        true
    }

    /// People who pass close beside an obstacle tend to wrap round it
    /// (a shortest path bends only round obstacles, towards them): within
    /// `WRAP_DISTANCE_M` of the inflated map, a velocity leading away from
    /// the nearest surface loses the fraction `WRAP_GAIN · (1 - clearance /
    /// WRAP_DISTANCE_M)` of its outward component per step, at unchanged
    /// speed, so the particle turns round the surface it is leaving. A
    /// velocity towards the surface is left to steering and sliding. (Tuned
    /// on seeds 0..40, before the gap search of the steering: slalom ADE
    /// from 1 % above the Kalman baseline's to 14 % below, pillar 10 % to
    /// 15 % below; doorway 2 % to 3.5 % above, since its walker goes
    /// straight through the door first.)
    #[inline]
    fn wrap(&self, i: usize, v: &mut Vec2) {
        let d = self.grid.distance_mm(i);
        if d > self.wrap_mm {
            return;
        }
        // Branch-free from here: `out = 0` leaves `v` as it is.
        let n = self.grid.normal(i);
        let out = v.dot(&n).max(0.0);
        let f = ((self.wrap_mm - d) as f64 * self.wrap_inv_span).min(1.0) * WRAP_GAIN;
        let speed_sq = v.norm_squared();
        let turned = *v - n * (out * f);
        *v = turned * (speed_sq / turned.norm_squared().max(1e-18)).sqrt();
    }

    /// People steer round an obstacle that lies on their course: when the
    /// ray along the velocity meets the inflated map within `avoid_time`
    /// seconds, the smallest turn (15° steps up to 90°, the side the
    /// velocity leans to first) whose ray is clear is taken, the fraction
    /// `1 - time_to_contact / avoid_time` of it now: round a disc that is
    /// the edge of the disc, in front of a door it is the way through the
    /// door (turning along the wall walked past doors: doorway ADE 4 % above
    /// the baseline's, 3 % below with the search). When no turn clears the
    /// course, the velocity's component into the surface is scaled by
    /// `time_to_contact / avoid_time` and the speed is kept by turning the
    /// rest along the surface. A particle passing beside an obstacle (ray
    /// clear) is left alone. (A cheaper rule limiting the approach speed to
    /// the nearest surface deflected particles walking past obstacles and
    /// lost both coverage and ADE on the synthetic walks.)
    #[inline]
    fn steer(&self, p: Vec2, i: usize, v: &mut Vec2) {
        if self.avoid_time <= 0.0 {
            return;
        }
        let speed_sq = v.norm_squared();
        if speed_sq < 1e-12 {
            return;
        }
        let clear = self.grid.distance(i) - self.grid.half_diag - self.radius;
        // clear > speed * avoid_time, without the square root.
        if clear > 0.0 && clear * clear > speed_sq * (self.avoid_time * self.avoid_time) {
            return;
        }
        let speed = speed_sq.sqrt();
        let inv_speed = 1.0 / speed;
        let reach = speed * self.avoid_time;
        let dir = *v * inv_speed;
        let Some((len, n)) = self.ray_hit(p, dir, clear.max(0.0), reach) else {
            return;
        };
        let approach = -v.dot(&n);
        if approach <= 0.0 {
            return;
        }
        let ttc = len * inv_speed;
        // The smallest turn that clears the course within the look-ahead,
        // the side the velocity leans to (away from the normal) first.
        let lean = if dir.x * n.y - dir.y * n.x > 0.0 {
            -1.0
        } else {
            1.0
        };
        for (k, &(cs, sn)) in self.gap_turns.iter().enumerate() {
            for side in [lean, -lean] {
                let sn = side * sn;
                let d = Vec2::new(cs * dir.x - sn * dir.y, sn * dir.x + cs * dir.y);
                if self.ray_hit(p, d, clear.max(0.0), reach).is_none() {
                    // Turn part of the way now, all of it at contact.
                    let f = (1.0 - ttc / self.avoid_time).clamp(0.0, 1.0);
                    let (sn, cs) = (side * (k + 1) as f64 * GAP_STEP_RAD * f).sin_cos();
                    *v = Vec2::new(cs * v.x - sn * v.y, sn * v.x + cs * v.y);
                    return;
                }
            }
        }
        let allowed = approach * (ttc / self.avoid_time);
        let tangential = *v + n * approach;
        let t_norm = tangential.norm();
        if t_norm < 1e-9 {
            // Head-on: slow the approach only; the velocity noise decides on
            // which side the particle goes round.
            *v = -n * allowed;
            return;
        }
        let along = (speed_sq - allowed * allowed).max(0.0).sqrt();
        *v = -n * allowed + tangential * (along / t_norm);
    }

    /// The step `from -> to` against the static map: a target inside the
    /// inflated map is pushed out along the surface normal and the
    /// velocity loses its component into the surface, so the particle
    /// keeps moving along the wall.
    #[inline]
    fn slide(&self, from: Vec2, to: Vec2, v: &mut Vec2, counts: &mut StepCounts) -> Vec2 {
        if self.is_free(to) {
            return to;
        }
        counts.slid += 1;
        let mut q = to;
        for _ in 0..4 {
            let c = self.map.clearance(q);
            if c.distance >= self.radius + FREE_GUARD_M {
                return q;
            }
            let into = v.dot(&c.normal);
            if into < 0.0 {
                *v -= c.normal * into;
            }
            q += c.normal * (self.radius + PUSH_MARGIN_M - c.distance);
        }
        if self.map.distance(q) >= self.radius + FREE_GUARD_M {
            return q;
        }
        // Wedged in a corner: stay (from is free) and stop.
        *v = Vec2::zeros();
        from
    }

    /// Pushes `p` out of any moving disc (at its position at `t_rel`) while
    /// staying outside the static map.
    fn avoid_moving(
        &self,
        p: &mut Vec2,
        v: &mut Vec2,
        moving: &[MovingDisc],
        t_rel: f64,
        counts: &mut StepCounts,
    ) -> bool {
        let before = counts.pushed;
        for d in moving {
            if !disc_usable(d) {
                continue;
            }
            let c = d.center + d.velocity * t_rel;
            let reach = d.radius + self.radius;
            let off = *p - c;
            let dist_sq = off.norm_squared();
            let guarded = reach + FREE_GUARD_M;
            if dist_sq >= guarded * guarded {
                continue;
            }
            counts.pushed += 1;
            let dist = dist_sq.sqrt();
            let n = if dist > 1e-9 {
                off / dist
            } else if v.norm_squared() > 1e-18 {
                -v.normalize()
            } else {
                Vec2::new(1.0, 0.0)
            };
            // Try the straight push first, then rotations of it either way.
            let mut placed = false;
            for k in 0..9 {
                let angle = match k {
                    0 => 0.0,
                    k => {
                        let step = ((k + 1) / 2) as f64 * 0.35;
                        if k % 2 == 1 {
                            step
                        } else {
                            -step
                        }
                    }
                };
                let (s, co) = angle.sin_cos();
                let dir = Vec2::new(co * n.x - s * n.y, s * n.x + co * n.y);
                let q = c + dir * (reach + PUSH_MARGIN_M);
                if self.is_free(q) && outside_discs(q, moving, self.radius, t_rel) {
                    *p = q;
                    let rel = *v - d.velocity;
                    let into = rel.dot(&dir);
                    if into < 0.0 {
                        *v -= dir * into;
                    }
                    placed = true;
                    break;
                }
            }
            if !placed {
                counts.unresolved += 1;
            }
        }
        counts.pushed != before
    }
}

#[inline]
pub(crate) fn disc_usable(d: &MovingDisc) -> bool {
    d.center.x.is_finite()
        && d.center.y.is_finite()
        && d.velocity.x.is_finite()
        && d.velocity.y.is_finite()
        && d.radius.is_finite()
        && d.radius > 0.0
}

/// Bins of the normal sampler's inverse-CDF table (a power of two).
const NORMAL_BINS: usize = 1024;

/// Standard normal draws by the inverse CDF: a 32-bit uniform picks one of
/// `NORMAL_BINS` equal-probability bins and a point in it, interpolated
/// linearly between the bin's exact quantiles; the two outermost bins
/// (probability 1/1024 each) use the exact quantile, so the tails reach
/// ±6.3 σ. One 64-bit draw gives two normals, about three times cheaper
/// than the ziggurat of `rand_distr` (which also needs 64 bits per f32
/// draw). The interpolation errs most in the bins next to the outermost
/// ones (about 0.03 σ); mean, variance and the mass beyond 1.96 σ and 3 σ
/// match N(0, 1) (test `normal_sampler_matches_the_gaussian`).
#[derive(Clone, Debug)]
pub(crate) struct NormalTable {
    /// Per bin: quantile at its lower edge and its width in z.
    bins: Vec<[f32; 2]>,
}

impl NormalTable {
    pub fn new() -> Self {
        let edge = |k: usize| inverse_normal_cdf(k as f64 / NORMAL_BINS as f64);
        let bins = (0..NORMAL_BINS)
            .map(|k| {
                if k == 0 || k + 1 == NORMAL_BINS {
                    [0.0, 0.0]
                } else {
                    let (a, b) = (edge(k), edge(k + 1));
                    [a as f32, (b - a) as f32]
                }
            })
            .collect();
        Self { bins }
    }

    /// One N(0, 1) draw from 32 uniform bits.
    #[inline]
    fn quantile_of_bits(&self, x: u32) -> f64 {
        const SHIFT: u32 = 32 - NORMAL_BINS.trailing_zeros();
        let k = (x >> SHIFT) as usize;
        if k == 0 || k + 1 == NORMAL_BINS {
            return inverse_normal_cdf((x as f64 + 0.5) * (1.0 / 4_294_967_296.0));
        }
        let f = (x & ((1u32 << SHIFT) - 1)) as f32 * (1.0 / (1u32 << SHIFT) as f32);
        let [a, w] = self.bins[k];
        (a + w * f) as f64
    }

    /// Two independent N(0, σ²) draws.
    #[inline]
    pub fn gaussian2(&self, rng: &mut ChaCha8Rng, sigma: f64) -> Vec2 {
        if sigma > 0.0 {
            let x = rng.next_u64();
            Vec2::new(
                self.quantile_of_bits(x as u32),
                self.quantile_of_bits((x >> 32) as u32),
            ) * sigma
        } else {
            Vec2::zeros()
        }
    }
}

/// Quantile function of N(0, 1) for `0 < p < 1` (Acklam's rational
/// approximation, relative error under 1.2e-9).
fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    const P_LOW: f64 = 0.02425;
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < P_LOW {
        tail((-2.0 * p.ln()).sqrt())
    } else if p <= 1.0 - P_LOW {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    }
}

fn outside_discs(q: Vec2, moving: &[MovingDisc], radius: f64, t_rel: f64) -> bool {
    moving.iter().filter(|d| disc_usable(d)).all(|d| {
        let c = d.center + d.velocity * t_rel;
        (q - c).norm() >= d.radius + radius + FREE_GUARD_M
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use tandem_map::Shape;

    fn room() -> Map {
        let mut m = Map::open([0.0, 0.0], [10.0, 6.0]);
        m.obstacles.push(Shape::Disc {
            center: Vec2::new(5.0, 3.0),
            radius: 1.0,
        });
        m
    }

    #[test]
    fn normal_sampler_matches_the_gaussian() {
        let table = NormalTable::new();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let n = 400_000;
        let (mut sum, mut sq, mut out_196, mut out_3, mut max) = (0.0, 0.0, 0, 0, 0.0f64);
        for _ in 0..n / 2 {
            let z = table.gaussian2(&mut rng, 1.0);
            for x in [z.x, z.y] {
                sum += x;
                sq += x * x;
                out_196 += usize::from(x.abs() > 1.959_964);
                out_3 += usize::from(x.abs() > 3.0);
                max = max.max(x.abs());
            }
        }
        let mean = sum / n as f64;
        let var = sq / n as f64 - mean * mean;
        assert!(mean.abs() < 0.005, "mean {mean}");
        assert!((var - 1.0).abs() < 0.01, "variance {var}");
        let p196 = out_196 as f64 / n as f64;
        let p3 = out_3 as f64 / n as f64;
        assert!((p196 - 0.05).abs() < 0.002, "P(|z| > 1.96) = {p196}");
        assert!((p3 - 0.0027).abs() < 0.0004, "P(|z| > 3) = {p3}");
        assert!(max > 4.0, "tails reach {max}");
        // The quantile function against known values.
        assert!((inverse_normal_cdf(0.975) - 1.959_964).abs() < 1e-6);
        assert!((inverse_normal_cdf(0.001) + 3.090_232).abs() < 1e-5);
        assert_eq!(table.gaussian2(&mut rng, 0.0), Vec2::zeros());
    }

    #[test]
    fn grid_lower_bound_never_overstates_clearance() {
        let m = room();
        let motion = Motion::new(m.clone(), 0.25, 2.5, 1.0, 0.1);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..5000 {
            let p = Vec2::new(rng.random_range(-0.5..10.5), rng.random_range(-0.5..6.5));
            assert_eq!(
                motion.is_free(p),
                m.distance(p) >= 0.25 + FREE_GUARD_M,
                "at {p:?}"
            );
        }
    }

    #[test]
    fn sliding_keeps_moving_along_a_wall() {
        let motion = Motion::new(room(), 0.25, 2.5, 0.0, 0.1);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut p = Vec2::new(1.0, 0.4);
        // Heading down-right into the bottom wall.
        let mut v = Vec2::new(1.0, -1.0);
        let mut counts = StepCounts::default();
        for _ in 0..10 {
            motion.advance(
                &mut p,
                &mut v,
                0.1,
                1,
                0.0,
                &mut rng,
                &[],
                0.0,
                Mode::Steer,
                &mut NO_CELL.clone(),
                &mut counts,
            );
            assert!(motion.map().distance(p) >= 0.25);
        }
        assert!(counts.slid > 0);
        assert!((p.y - 0.25).abs() < 1e-3, "{p:?}");
        assert!(p.x > 1.8, "kept moving along the wall: {p:?}");
        assert!(v.y.abs() < 1e-9 && (v.x - 1.0).abs() < 1e-9, "{v:?}");
    }

    #[test]
    fn steering_turns_before_the_disc() {
        let motion = Motion::new(room(), 0.25, 2.5, 1.0, 0.1);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut p = Vec2::new(2.0, 3.3);
        let mut v = Vec2::new(1.0, 0.0);
        let mut counts = StepCounts::default();
        for _ in 0..60 {
            motion.advance(
                &mut p,
                &mut v,
                0.1,
                1,
                0.0,
                &mut rng,
                &[],
                0.0,
                Mode::Steer,
                &mut NO_CELL.clone(),
                &mut counts,
            );
            assert!(motion.map().distance(p) >= 0.25);
        }
        assert!(p.x > 6.0, "went round the disc: {p:?}");
        assert!((v.norm() - 1.0).abs() < 0.05, "speed kept: {v:?}");
    }

    #[test]
    fn steering_finds_the_door_beside_the_wall_ahead() {
        // A wall across the room at x = 5 with a door at y = 1.0..2.6; the
        // particle heads at the wall above the door, leaning away from it.
        // Turning along the wall (the side it leans to) would walk it up
        // the wall; the smallest turn that clears its course is the door.
        let mut m = Map::open([0.0, 0.0], [10.0, 7.0]);
        m.obstacles.push(Shape::Box {
            center: Vec2::new(5.0, 0.5),
            half_extents: Vec2::new(0.1, 0.5),
            angle: 0.0,
        });
        m.obstacles.push(Shape::Box {
            center: Vec2::new(5.0, 4.8),
            half_extents: Vec2::new(0.1, 2.2),
            angle: 0.0,
        });
        let motion = Motion::new(m, 0.25, 2.5, 2.0, 0.1);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut p = Vec2::new(2.5, 3.0);
        let a = 5f64.to_radians();
        let mut v = Vec2::new(a.cos(), a.sin());
        let (mut cell, mut counts) = (NO_CELL, StepCounts::default());
        for _ in 0..50 {
            motion.advance(
                &mut p,
                &mut v,
                0.1,
                1,
                0.0,
                &mut rng,
                &[],
                0.0,
                Mode::Steer,
                &mut cell,
                &mut counts,
            );
            assert!(motion.map().distance(p) >= 0.25);
        }
        assert!(p.x > 6.0, "went through the door: {p:?}");
        // Sliding along a door jamb costs some speed.
        assert!(v.norm() > 0.5 && v.x > 0.5, "still walking on: {v:?}");
    }

    #[test]
    fn project_free_leaves_a_box_and_a_corner() {
        let mut m = room();
        m.obstacles.push(Shape::Box {
            center: Vec2::new(8.0, 3.0),
            half_extents: Vec2::new(0.6, 0.6),
            angle: 0.3,
        });
        let motion = Motion::new(m.clone(), 0.25, 2.5, 1.0, 0.1);
        for p in [
            Vec2::new(8.1, 3.05),
            Vec2::new(0.05, 0.05),
            Vec2::new(5.0, 3.0),
            Vec2::new(12.0, -3.0),
        ] {
            let q = motion.project_free(p, 5.0).expect("free point nearby");
            assert!(m.distance(q) >= 0.25, "{p:?} -> {q:?}");
        }
        assert!(motion.project_free(Vec2::new(f64::NAN, 1.0), 5.0).is_none());
    }
}
