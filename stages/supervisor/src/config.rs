//! Supervisor configuration: trigger thresholds (paper eqs. 9-11), protocol
//! timing and route planning. Every key, its default and the reason for the
//! default are in this crate's README; the costs are in the planner's total
//! cost units and are to be calibrated on the scenarios.

use serde::{Deserialize, Serialize};

/// `D_cost` (eq. 9): high-effort failure.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CostTriggerConfig {
    /// Sliding window `N_w` in sim seconds.
    pub window_s: f64,
    /// Median cost over the window above this raises the condition.
    pub tau_severe: f64,
    /// A cost above this counts towards the sustained fraction.
    pub tau_sustained: f64,
    /// Fraction of window costs above `tau_sustained` that raises the condition.
    pub p_sus: f64,
    /// The condition must hold this long before the trigger fires (debounce).
    pub hold_s: f64,
    /// The condition must be clear this long before the trigger re-arms.
    pub release_s: f64,
    /// Count a fallback solve (SQP failed, Clarabel answered) as failure
    /// evidence like a failed solve.
    pub count_fallbacks: bool,
    /// Judge `planner_cost - planner_cost_tracking` instead of the total, so
    /// a team merely falling behind (tracking cost) is left to `D_prog` and
    /// `D_gap` and `D_cost` sees only effort, formation and risk.
    pub exclude_tracking: bool,
    /// Weight of `J_passage` (cost per m² of width deficit), the cost-to-go
    /// of the person's path ahead added to the judged cost: where that path
    /// runs through a passage narrower than the formation (bar plus robot
    /// radii across the direction of travel), the team cannot follow it
    /// without a high-effort manoeuvre. 200 puts a passage narrower than
    /// 1.3 m (deficit 0.5 m) above `tau_sustained` and one narrower than
    /// 0.93 m above `tau_severe`; 0 disables the term.
    pub passage_weight: f64,
    /// How far beyond the person's estimate (along their velocity) the path
    /// is searched for passages, metres. The path from the team to the
    /// person (the breadcrumbs) is always searched.
    pub passage_look_ahead_m: f64,
    /// Spacing of the width samples along that path, metres.
    pub passage_sample_m: f64,
}

impl Default for CostTriggerConfig {
    fn default() -> Self {
        Self {
            window_s: 1.0,
            tau_severe: 150.0,
            tau_sustained: 50.0,
            p_sus: 0.6,
            hold_s: 1.5,
            release_s: 1.0,
            count_fallbacks: true,
            exclude_tracking: true,
            passage_weight: 200.0,
            passage_look_ahead_m: 3.0,
            passage_sample_m: 0.2,
        }
    }
}

/// `D_prog` (eq. 10): low-effort failure (no progress while the task needs motion).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProgressTriggerConfig {
    /// Window over which progress `d_prog` is measured, sim seconds.
    pub window_s: f64,
    /// Progress along the reference path under this (metres per window) is negligible.
    pub tau_p: f64,
    /// `C_task`: the person counts as moving at or above this speed, m/s.
    pub v_task: f64,
    /// `C_task`: tracking error at or above this counts as high, metres.
    pub e_task: f64,
    /// Debounce, seconds.
    pub hold_s: f64,
    /// Re-arm delay, seconds.
    pub release_s: f64,
    /// A breadcrumb of the person's path is kept every this many metres.
    pub breadcrumb_spacing_m: f64,
    /// Number of breadcrumbs kept (path length = spacing x capacity).
    pub breadcrumb_capacity: usize,
    /// Progress is asked for only while the formation centre is farther
    /// behind the person along their path than this, metres: the team
    /// follows `D_safe` behind (the planner's `d_safe_m`, plus half a
    /// table's depth; the launcher sets it so), and one nearer than that,
    /// or ahead of them after leading, waits for them by design.
    pub follow_m: f64,
}

impl Default for ProgressTriggerConfig {
    fn default() -> Self {
        Self {
            window_s: 3.0,
            tau_p: 0.3,
            v_task: 0.2,
            e_task: 1.0,
            hold_s: 1.5,
            release_s: 1.0,
            breadcrumb_spacing_m: 0.25,
            breadcrumb_capacity: 512,
            follow_m: 1.5,
        }
    }
}

/// `D_gap` (eq. 11): coordination gap.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GapTriggerConfig {
    /// Window over which the gap must be sustained, sim seconds.
    pub window_s: f64,
    /// `D_max`: separation formation centre to person above this, metres.
    pub d_max: f64,
    /// `v_min`: formation velocity towards the person below this, m/s.
    pub v_min: f64,
    /// Measure `v_com_to_h` as the closing speed, the formation's velocity
    /// relative to the person's along the line to them, instead of the
    /// formation's own velocity: a team at its top speed behind a faster
    /// person still falls behind (paper 4.2.3), and only a closing speed
    /// shows it.
    pub closing_speed: bool,
    /// Fraction of window samples that must show the gap.
    pub fraction: f64,
    /// Debounce, seconds.
    pub hold_s: f64,
    /// Re-arm delay, seconds.
    pub release_s: f64,
    /// The team counts as blocked when the straight line to the person, or
    /// the person's path from the team on, runs into an obstacle of the map
    /// (a dropped one included) within this many metres of the formation
    /// centre. A blocked team's gap is a stagnation: `D_gap` does not fire
    /// while it lasts, so `D_prog` raises the alert. 0 disables the check.
    pub blocked_look_m: f64,
    /// `D_gap` does not fire while `D_prog`'s condition holds (its debounce
    /// is running): a team that makes no progress is stagnating, and its
    /// growing gap is a consequence.
    pub defer_to_d_prog: bool,
}

impl Default for GapTriggerConfig {
    fn default() -> Self {
        Self {
            window_s: 2.0,
            d_max: 4.0,
            v_min: 0.2,
            closing_speed: true,
            fraction: 0.9,
            hold_s: 0.8,
            release_s: 1.0,
            blocked_look_m: 2.0,
            defer_to_d_prog: true,
        }
    }
}

/// A person who turned back (walks towards the team, or stands near it
/// after doing so) is not a failure of the team: the rules that keep the
/// triggers from asking for progress towards them, from calling their
/// approach a gap, and from counting the planner's giving way as effort.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GiveWayConfig {
    /// The person's own velocity towards the formation centre at or above
    /// this, m/s: they come to the team. Walking away from it at this speed
    /// ends "having come".
    pub v_approach: f64,
    /// ...continuously for this long, seconds: a jump of the estimate (a
    /// momentary velocity towards the team) does not make a person come.
    pub approach_hold_s: f64,
    /// `D_prog`: within this separation (formation centre to person) a
    /// person who is not walking away needs no progress, metres.
    pub near_m: f64,
    /// `D_cost`: a person within this of the footprint (the capsule of the
    /// bar and the robot discs) is inside the planner's `R_total`; the
    /// planner's cost there is giving way, not effort. Metres.
    pub r_total_m: f64,
    /// `D_cost`: a person coming at `v` counts from `r_total_m + v *
    /// horizon_s`, the planner's horizon: its risk term sees the forecast
    /// that far ahead. Seconds.
    pub horizon_s: f64,
}

impl Default for GiveWayConfig {
    fn default() -> Self {
        Self {
            v_approach: 0.2,
            approach_hold_s: 0.5,
            near_m: 2.0,
            r_total_m: 1.0,
            horizon_s: 2.0,
        }
    }
}

/// The protocol: answer timeout, resolution and cooldown.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProtocolConfig {
    /// No answer within this after the alert: the safe default, Wait.
    pub answer_timeout_s: f64,
    /// After an episode ends, no new alert for this long.
    pub cooldown_s: f64,
    /// Wait is resolved when the formation centre is within this of the person...
    pub rejoin_distance_m: f64,
    /// ...with a healthy planner, continuously for this long.
    pub resolve_hold_s: f64,
    /// Redirect / role reversal end when the centre is this close to the route's end.
    pub goal_tolerance_m: f64,
    /// An execution that has not resolved after this returns to following.
    pub execute_timeout_s: f64,
    /// In Wait, a person who walks this far from the rendezvous gets a new one.
    pub wait_retarget_m: f64,
    /// An execution stalls when its progress (along the route, or towards the
    /// rendezvous while farther than `rejoin_distance_m`) over this window...
    pub stall_window_s: f64,
    /// ...is under this many metres; the episode then ends (back to following,
    /// where the triggers can raise a new alert).
    pub stall_progress_m: f64,
    /// Transition log capacity; the oldest entries are dropped (and counted) when full.
    pub log_capacity: usize,
}

impl Default for ProtocolConfig {
    fn default() -> Self {
        Self {
            answer_timeout_s: 10.0,
            cooldown_s: 5.0,
            rejoin_distance_m: 2.5,
            resolve_hold_s: 2.0,
            goal_tolerance_m: 0.5,
            execute_timeout_s: 60.0,
            wait_retarget_m: 1.0,
            stall_window_s: 8.0,
            stall_progress_m: 0.3,
            log_capacity: 64,
        }
    }
}

/// Routes for Redirect and role reversal (A* on the inflated map).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RouteConfig {
    /// Occupancy grid cell size, metres.
    pub grid_resolution_m: f64,
    /// Bar length `w` between the robot centres, metres; a table's length
    /// across the direction of travel.
    pub bar_length_m: f64,
    /// A table's depth along the direction of travel, metres (0: a bar).
    pub object_depth_m: f64,
    /// Robot (capsule) radius, metres.
    pub robot_radius_m: f64,
    /// Extra inflation; must cover the grid's discretisation (resolution x sqrt(2)/2).
    pub route_margin_m: f64,
    /// Clearance weight of the Redirect A* (0 = shortest route).
    pub redirect_clearance_weight: f64,
    /// Clearance weight of the role-reversal A* (risk-aware: keeps away from obstacles).
    pub lead_clearance_weight: f64,
    /// Margin beyond the inflation below which the clearance weight applies, metres.
    pub preferred_margin_m: f64,
    /// Role reversal leads to this far beyond the person along their heading, metres.
    pub lead_ahead_m: f64,
    /// How the role reversal's lead path is made: `map` (clearance-weighted
    /// A* on the inflated map, the S-MPC drives it with its risk term and
    /// chance constraints) or `horizon` (a straight reference to the lead
    /// target: the S-MPC alone finds the way within its horizon, paper
    /// 3.3.3 read literally). README "Role reversal" has the measured
    /// comparison that makes `map` the default.
    pub lead_route: LeadRoute,
    /// The person's disc radius for the role-reversal route (the route keeps
    /// this plus the inflation from the person's centre when it can), metres.
    pub lead_person_radius_m: f64,
    /// A formation centre inside the inflated map starts from the nearest free cell within this.
    pub start_snap_m: f64,
}

/// `RouteConfig::lead_route`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum LeadRoute {
    #[default]
    Map,
    Horizon,
}

impl Default for RouteConfig {
    fn default() -> Self {
        Self {
            grid_resolution_m: 0.1,
            bar_length_m: 1.2,
            object_depth_m: 0.0,
            robot_radius_m: 0.3,
            route_margin_m: 0.1,
            redirect_clearance_weight: 0.5,
            lead_clearance_weight: 2.0,
            preferred_margin_m: 0.5,
            lead_ahead_m: 2.0,
            lead_route: LeadRoute::Map,
            lead_person_radius_m: 0.25,
            start_snap_m: 2.5,
        }
    }
}

impl RouteConfig {
    /// Inflation of the map for route planning: the circumscribed radius of
    /// the formation's footprint (`w/2 + r` for the bar's capsule,
    /// `√((w/2)² + (depth/2)²) + r` for a table's rounded rectangle) plus
    /// the margin. Every point of a route on free cells then admits the
    /// footprint in every orientation, so the formation can pass with its
    /// object held across the direction of travel (as the planner's
    /// formation term wants) and can rotate anywhere.
    pub fn inflation_m(&self) -> f64 {
        (0.5 * self.bar_length_m).hypot(0.5 * self.object_depth_m)
            + self.robot_radius_m
            + self.route_margin_m
    }
}

/// Everything the supervisor needs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub d_cost: CostTriggerConfig,
    pub d_prog: ProgressTriggerConfig,
    pub d_gap: GapTriggerConfig,
    pub give_way: GiveWayConfig,
    pub protocol: ProtocolConfig,
    pub route: RouteConfig,
    /// Highest expected `step` rate, Hz; sizes the window ring buffers
    /// (`window_s x max_rate_hz` samples). Faster calls shorten the windows.
    pub max_rate_hz: f64,
}

use tandem_map::config::check;
pub use tandem_map::config::ConfigError;

const POSITIVE: &str = "must be positive and finite";
const NON_NEGATIVE: &str = "must be non-negative and finite";

impl Default for Config {
    fn default() -> Self {
        Self {
            d_cost: CostTriggerConfig::default(),
            d_prog: ProgressTriggerConfig::default(),
            d_gap: GapTriggerConfig::default(),
            give_way: GiveWayConfig::default(),
            protocol: ProtocolConfig::default(),
            route: RouteConfig::default(),
            max_rate_hz: 200.0,
        }
    }
}

impl Config {
    /// Every key's rule, one `check` a line in the order of the file's
    /// sections: a long list on purpose (one place to read every rule),
    /// not a long computation.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let c = &self.d_cost;
        check("d_cost.window_s", c.window_s, c.window_s > 0.0, POSITIVE)?;
        check(
            "d_cost.tau_severe",
            c.tau_severe,
            c.tau_severe > 0.0,
            POSITIVE,
        )?;
        check(
            "d_cost.tau_sustained",
            c.tau_sustained,
            c.tau_sustained > 0.0 && c.tau_sustained <= c.tau_severe,
            "must be positive and at most tau_severe",
        )?;
        check(
            "d_cost.p_sus",
            c.p_sus,
            c.p_sus > 0.0 && c.p_sus <= 1.0,
            "must be in (0, 1]",
        )?;
        check("d_cost.hold_s", c.hold_s, c.hold_s >= 0.0, NON_NEGATIVE)?;
        check(
            "d_cost.passage_weight",
            c.passage_weight,
            c.passage_weight >= 0.0,
            NON_NEGATIVE,
        )?;
        check(
            "d_cost.passage_look_ahead_m",
            c.passage_look_ahead_m,
            c.passage_look_ahead_m >= 0.0,
            NON_NEGATIVE,
        )?;
        check(
            "d_cost.passage_sample_m",
            c.passage_sample_m,
            c.passage_sample_m >= 0.01,
            "must be at least 0.01 m",
        )?;
        check(
            "d_cost.release_s",
            c.release_s,
            c.release_s >= 0.0,
            NON_NEGATIVE,
        )?;

        let p = &self.d_prog;
        check("d_prog.window_s", p.window_s, p.window_s > 0.0, POSITIVE)?;
        check("d_prog.tau_p", p.tau_p, p.tau_p > 0.0, POSITIVE)?;
        check("d_prog.v_task", p.v_task, p.v_task > 0.0, POSITIVE)?;
        check("d_prog.e_task", p.e_task, p.e_task > 0.0, POSITIVE)?;
        check(
            "d_prog.follow_m",
            p.follow_m,
            p.follow_m >= 0.0,
            NON_NEGATIVE,
        )?;
        check("d_prog.hold_s", p.hold_s, p.hold_s >= 0.0, NON_NEGATIVE)?;
        check(
            "d_prog.release_s",
            p.release_s,
            p.release_s >= 0.0,
            NON_NEGATIVE,
        )?;
        check(
            "d_prog.breadcrumb_spacing_m",
            p.breadcrumb_spacing_m,
            p.breadcrumb_spacing_m > 0.0,
            POSITIVE,
        )?;
        check(
            "d_prog.breadcrumb_capacity",
            p.breadcrumb_capacity as f64,
            (2..=100_000).contains(&p.breadcrumb_capacity),
            "must be in 2..=100000",
        )?;

        let g = &self.d_gap;
        check("d_gap.window_s", g.window_s, g.window_s > 0.0, POSITIVE)?;
        check("d_gap.d_max", g.d_max, g.d_max > 0.0, POSITIVE)?;
        check("d_gap.v_min", g.v_min, true, "must be finite")?;
        check(
            "d_gap.fraction",
            g.fraction,
            g.fraction > 0.0 && g.fraction <= 1.0,
            "must be in (0, 1]",
        )?;
        check("d_gap.hold_s", g.hold_s, g.hold_s >= 0.0, NON_NEGATIVE)?;
        check(
            "d_gap.release_s",
            g.release_s,
            g.release_s >= 0.0,
            NON_NEGATIVE,
        )?;
        check(
            "d_gap.blocked_look_m",
            g.blocked_look_m,
            g.blocked_look_m >= 0.0,
            NON_NEGATIVE,
        )?;

        let w = &self.give_way;
        check(
            "give_way.v_approach",
            w.v_approach,
            w.v_approach > 0.0,
            POSITIVE,
        )?;
        check(
            "give_way.approach_hold_s",
            w.approach_hold_s,
            w.approach_hold_s >= 0.0,
            NON_NEGATIVE,
        )?;
        check("give_way.near_m", w.near_m, w.near_m >= 0.0, NON_NEGATIVE)?;
        check(
            "give_way.r_total_m",
            w.r_total_m,
            w.r_total_m >= 0.0,
            NON_NEGATIVE,
        )?;
        check(
            "give_way.horizon_s",
            w.horizon_s,
            w.horizon_s >= 0.0,
            NON_NEGATIVE,
        )?;

        let q = &self.protocol;
        check(
            "protocol.answer_timeout_s",
            q.answer_timeout_s,
            q.answer_timeout_s > 0.0,
            POSITIVE,
        )?;
        check(
            "protocol.cooldown_s",
            q.cooldown_s,
            q.cooldown_s >= 0.0,
            NON_NEGATIVE,
        )?;
        check(
            "protocol.rejoin_distance_m",
            q.rejoin_distance_m,
            q.rejoin_distance_m > 0.0,
            POSITIVE,
        )?;
        check(
            "protocol.resolve_hold_s",
            q.resolve_hold_s,
            q.resolve_hold_s >= 0.0,
            NON_NEGATIVE,
        )?;
        check(
            "protocol.goal_tolerance_m",
            q.goal_tolerance_m,
            q.goal_tolerance_m > 0.0,
            POSITIVE,
        )?;
        check(
            "protocol.execute_timeout_s",
            q.execute_timeout_s,
            q.execute_timeout_s > 0.0,
            POSITIVE,
        )?;
        check(
            "protocol.wait_retarget_m",
            q.wait_retarget_m,
            q.wait_retarget_m > 0.0,
            POSITIVE,
        )?;
        check(
            "protocol.stall_window_s",
            q.stall_window_s,
            q.stall_window_s > 0.0,
            POSITIVE,
        )?;
        check(
            "protocol.stall_progress_m",
            q.stall_progress_m,
            q.stall_progress_m > 0.0,
            POSITIVE,
        )?;
        check(
            "protocol.log_capacity",
            q.log_capacity as f64,
            (1..=100_000).contains(&q.log_capacity),
            "must be in 1..=100000",
        )?;

        let r = &self.route;
        check(
            "route.grid_resolution_m",
            r.grid_resolution_m,
            r.grid_resolution_m > 0.0,
            POSITIVE,
        )?;
        check(
            "route.bar_length_m",
            r.bar_length_m,
            r.bar_length_m >= 0.0,
            NON_NEGATIVE,
        )?;
        check(
            "route.object_depth_m",
            r.object_depth_m,
            r.object_depth_m >= 0.0,
            NON_NEGATIVE,
        )?;
        check(
            "route.robot_radius_m",
            r.robot_radius_m,
            r.robot_radius_m > 0.0,
            POSITIVE,
        )?;
        check(
            "route.route_margin_m",
            r.route_margin_m,
            r.route_margin_m >= r.grid_resolution_m * std::f64::consts::FRAC_1_SQRT_2,
            "must cover the grid discretisation: at least grid_resolution_m x 0.7072",
        )?;
        check(
            "route.redirect_clearance_weight",
            r.redirect_clearance_weight,
            r.redirect_clearance_weight >= 0.0,
            NON_NEGATIVE,
        )?;
        check(
            "route.lead_clearance_weight",
            r.lead_clearance_weight,
            r.lead_clearance_weight >= 0.0,
            NON_NEGATIVE,
        )?;
        check(
            "route.preferred_margin_m",
            r.preferred_margin_m,
            r.preferred_margin_m >= 0.0,
            NON_NEGATIVE,
        )?;
        check(
            "route.lead_ahead_m",
            r.lead_ahead_m,
            r.lead_ahead_m >= 0.0,
            NON_NEGATIVE,
        )?;
        check(
            "route.lead_person_radius_m",
            r.lead_person_radius_m,
            r.lead_person_radius_m >= 0.0,
            NON_NEGATIVE,
        )?;
        check(
            "route.start_snap_m",
            r.start_snap_m,
            r.start_snap_m >= 0.0,
            NON_NEGATIVE,
        )?;

        check(
            "max_rate_hz",
            self.max_rate_hz,
            (1.0..=10_000.0).contains(&self.max_rate_hz),
            "must be in [1, 10000]",
        )?;
        let longest = c
            .window_s
            .max(p.window_s)
            .max(g.window_s)
            .max(q.stall_window_s);
        check(
            "max_rate_hz",
            self.max_rate_hz,
            longest * self.max_rate_hz <= 1.0e6,
            "window_s x max_rate_hz must stay under 1e6 samples",
        )?;
        Ok(())
    }
}
