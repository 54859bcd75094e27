//! Supervisor and shared autonomy (paper section 3, DESIGN section 6).
//!
//! `Supervisor::step` runs once per planner cycle with the newest person
//! estimate and `PlannerStatus`. While following, it evaluates the
//! dual-trigger failsafe over sliding windows in sim time (`triggers`:
//! `D_cost` eq. 9, `D_prog` eq. 10, `D_gap` eq. 11). An active trigger opens
//! an episode: one `Alert` with the paper's message and the three choices,
//! then the person's choice (or, after the answer timeout, the safe default
//! Wait) becomes a planner `Directive`: a rendezvous at the person's last
//! position, a Track route to a goal (Redirect), or a Lead route with its
//! `GuidePath` (role reversal). The episode ends when the team has rejoined
//! the person or reached the route's end, and the triggers start afresh
//! after a cooldown. Every transition is logged with its cause and sim time.
//!
//! Pure library code: no clock, no IPC, no printing. `step` allocates
//! nothing, except on the step that plans a Redirect or role-reversal route
//! (the A* search), which happens once per choice.

pub mod config;
pub mod guide;
pub mod handover;
pub mod hmi;
mod passage;
pub mod protocol;
mod reference;
pub mod route;
pub mod triggers;
mod window;

pub use config::{Config, ConfigError};
pub use handover::ProtocolSnapshot;
pub use protocol::{
    message_for, Alert, Cause, Choice, ChoiceKind, Directive, DirectiveKind, Mode, ProtocolRecord,
    State, Transition, Waypoints, MAX_WAYPOINTS, MSG_HIGH_EFFORT, MSG_STAGNATION, OFFERED_CHOICES,
};
pub use route::{RouteError, Router};
pub use triggers::{TriggerKind, TriggerSet};

use guide::Guide;
use reference::{arc_length_on, PersonPath};
use std::collections::VecDeque;
use tandem_map::{GridError, Map, MapError, Shape};
use triggers::{CostTrigger, GapTrigger, ProgressTrigger, FAILURE_COST};
use window::TimeWindow;

/// Planar vector in metres (or metres per second).
pub type Vec2 = tandem_map::Vec2;

/// Lookback over the person's path for their heading (role reversal), metres.
const HEADING_LOOKBACK_M: f64 = 1.0;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SupervisorError {
    #[error("config: {0}")]
    Config(#[from] ConfigError),
    #[error("map: {0}")]
    Map(#[from] MapError),
    #[error("grid: {0}")]
    Grid(#[from] GridError),
    #[error("observation field {0} is not finite (or negative where it must not be)")]
    BadObservation(&'static str),
    #[error("sim time went backwards: {now} after {last}")]
    TimeWentBackwards { last: f64, now: f64 },
    #[error("protocol snapshot refused: {0}")]
    BadSnapshot(&'static str),
}

/// What the supervisor sees each planner cycle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observation {
    /// Sim time of the cycle, seconds (non-decreasing).
    pub t_sim: f64,
    /// Estimated person position (`HumanFix`).
    pub human: Vec2,
    pub human_velocity: Vec2,
    /// False while the estimate is coasting or lost: the person-based
    /// triggers then take no evidence and the person's path is not extended.
    pub human_status_ok: bool,
    /// Formation centre `p_com` and its velocity.
    pub formation_center: Vec2,
    pub formation_velocity: Vec2,
    /// The ends of the formation's bar (the outer robots' centres; both
    /// the centre for a single robot). With `route.robot_radius_m` they
    /// make the footprint the person's distance is measured from.
    pub bar: [Vec2; 2],
    /// The planner's total cost `J` of this cycle's solve. Non-finite or
    /// negative is treated as a failure.
    pub planner_cost: f64,
    /// The tracking part of `planner_cost` (`PlannerStatus::cost_tracking`);
    /// used only with `d_cost.exclude_tracking`.
    pub planner_cost_tracking: f64,
    /// Neither the SQP nor the fallback solved (braking command).
    pub planner_failed: bool,
    /// The SQP failed and the fallback solver answered.
    pub planner_fallback: bool,
    /// `|p_com - p_ref|`, metres.
    pub tracking_error: f64,
    /// The person's answer, if one arrived this cycle.
    pub choice: Option<Choice>,
}

/// Trigger quantities of this step, for logs and the timeline plot. The
/// window statistics are those of the last step in `Following` (the triggers
/// are not evaluated during an episode); `None` after a reset until the
/// windows hold a sample again.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Diagnostics {
    /// Lower median of the `D_cost` window (`f64::MAX` marks failures).
    pub cost_median: Option<f64>,
    /// Fraction of the `D_cost` window above `tau_sustained`.
    pub cost_fraction: Option<f64>,
    /// `d_prog`: progress along the person's path over the `D_prog` window, metres.
    pub progress_m: Option<f64>,
    /// `C_task` of eq. (10).
    pub c_task: bool,
    /// `|p_com - p_h|`, metres.
    pub separation_m: f64,
    /// Formation velocity towards the person (the closing speed with
    /// `d_gap.closing_speed`), m/s.
    pub v_towards_m_s: f64,
    /// Fraction of the `D_gap` window showing the gap.
    pub gap_fraction: Option<f64>,
    /// This step's cost as `D_cost` took it: the planner's total, less
    /// tracking with `d_cost.exclude_tracking`, plus `J_passage`
    /// (`f64::MAX` for a failed solve).
    pub judged_cost: f64,
    /// `J_passage` of this step, `passage_weight · passage_deficit_m²`.
    pub passage_cost: f64,
    /// Width deficit of the narrowest passage on the path ahead (formation
    /// width minus passage width), metres; 0 when none (`J_passage`).
    pub passage_deficit_m: f64,
    /// The person's own velocity towards the formation centre, m/s
    /// (negative: walking away).
    pub person_approach_m_s: f64,
    /// Distance from the person's estimate to the footprint, metres.
    pub person_footprint_m: f64,
    /// The person came to the team (walked towards it at `v_approach`)
    /// and has not walked away since.
    pub person_came: bool,
    /// This step's cost was no `D_cost` evidence: the planner gives way to
    /// the person (`give_way`).
    pub give_way: bool,
    /// The team is blocked (`d_gap.blocked_look_m`): `D_gap` defers.
    pub blocked: bool,
}

impl std::fmt::Display for Diagnostics {
    /// The evidence behind the triggers, for the log line of an alert.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let opt = |v: Option<f64>| match v {
            Some(v) if v >= FAILURE_COST => "failure".to_string(),
            Some(v) => format!("{v:.2}"),
            None => "-".to_string(),
        };
        write!(
            f,
            "cost median {} (fraction above tau_sustained {}), d_prog {} m (C_task {}), \
             separation {:.2} m closing at {:.2} m/s (gap fraction {}), person approaching at \
             {:.2} m/s, {:.2} m from the footprint{}{}{}",
            opt(self.cost_median),
            opt(self.cost_fraction),
            opt(self.progress_m),
            self.c_task,
            self.separation_m,
            self.v_towards_m_s,
            opt(self.gap_fraction),
            self.person_approach_m_s,
            self.person_footprint_m,
            if self.person_came {
                ", came to the team"
            } else {
                ""
            },
            if self.give_way { ", giving way" } else { "" },
            if self.blocked { ", blocked" } else { "" },
        )
    }
}

/// Result of one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Output<'a> {
    pub state: State,
    /// The current directive (the same value and id until it changes).
    pub directive: &'a Directive,
    /// True on the step the directive (and its id) changed.
    pub directive_changed: bool,
    /// The alert raised on this step (at most one per episode).
    pub new_alert: Option<Alert>,
    /// The `GuidePath` for the wearable while leading (role reversal):
    /// the path driven since the lead began (`guide_driven` points), then
    /// the route ahead (`guide::Guide`).
    pub guide_path: Option<&'a [Vec2]>,
    pub guide_driven: usize,
    /// True on the steps the guide path changed (the lead began, or its
    /// `guide::REFRESH_S` refresh).
    pub guide_changed: bool,
    /// Triggers that fired (rising edge) on this step.
    pub fired: TriggerSet,
    /// Triggers currently latched active.
    pub active: TriggerSet,
    pub diagnostics: Diagnostics,
}

/// Length of the person's walked path whose direction the passage search
/// extends ahead of them, metres.
const PASSAGE_HEADING_LOOKBACK_M: f64 = 2.0;

/// The person relative to the team on one step (`Supervisor::relation`).
struct Relation {
    separation: f64,
    /// The team's speed towards the person (closing speed with
    /// `d_gap.closing_speed`), m/s.
    v_towards: f64,
    /// The person's speed towards the team, m/s.
    v_approach: f64,
    /// They come to the team (for `approach_hold_s`).
    comes: bool,
    /// Their distance from the footprint, m.
    footprint: f64,
    /// `D_prog` asks no progress this step.
    no_task: bool,
    /// The planner gives way: `D_cost` takes no evidence.
    give_way: bool,
}

/// The supervisor: triggers, protocol state machine, routes.
#[derive(Debug)]
pub struct Supervisor {
    cfg: Config,
    router: Router,
    person: PersonPath,
    d_cost: CostTrigger,
    d_prog: ProgressTrigger,
    d_gap: GapTrigger,
    state: State,
    directive: Directive,
    episode: u32,
    alert: Option<Alert>,
    exec_since: f64,
    /// Progress measure of the execution (route arc length, or minus the
    /// distance to the rendezvous), for the stall rule.
    exec_progress: TimeWindow<f64>,
    resolve_since: Option<f64>,
    /// The person answered the open episode's alert (a timeout's default
    /// does not count): later answers to it are ignored.
    answered: bool,
    /// Sim time the last episode ended (`-inf` before the first); the
    /// cooldown runs from here.
    episode_ended: f64,
    last_t: Option<f64>,
    last_human: Option<Vec2>,
    log: VecDeque<Transition>,
    log_dropped: u64,
    ignored_choices: u64,
    /// Width deficit of the narrowest passage ahead at the last step.
    passage_deficit_m: f64,
    /// The person walked towards the team and has not walked away since.
    person_came: bool,
    /// Since when the person's velocity points at the team (`v_approach`).
    approach_since: Option<f64>,
    /// Planner failures and fallbacks while giving way to the person (not
    /// `D_cost` evidence), counted.
    give_way_failures: u64,
    /// The role reversal's guide path.
    guide: Guide,
}

impl Supervisor {
    pub fn new(cfg: Config, map: Map) -> Result<Self, SupervisorError> {
        cfg.validate()?;
        map.validate()?;
        let router = Router::new(&cfg.route, map)?;
        let rate = cfg.max_rate_hz;
        Ok(Self {
            router,
            person: PersonPath::new(
                cfg.d_prog.breadcrumb_spacing_m,
                cfg.d_prog.breadcrumb_capacity,
            ),
            d_cost: CostTrigger::new(&cfg.d_cost, rate),
            d_prog: ProgressTrigger::new(&cfg.d_prog, rate),
            d_gap: GapTrigger::new(&cfg.d_gap, rate),
            state: State::Following,
            directive: Directive {
                id: 0,
                episode: 0,
                kind: DirectiveKind::Follow,
            },
            episode: 0,
            alert: None,
            exec_since: 0.0,
            exec_progress: TimeWindow::new(
                cfg.protocol.stall_window_s,
                TimeWindow::<f64>::capacity_for(cfg.protocol.stall_window_s, rate),
            ),
            resolve_since: None,
            answered: false,
            episode_ended: f64::NEG_INFINITY,
            last_t: None,
            last_human: None,
            log: VecDeque::with_capacity(cfg.protocol.log_capacity),
            log_dropped: 0,
            ignored_choices: 0,
            passage_deficit_m: 0.0,
            person_came: false,
            approach_since: None,
            give_way_failures: 0,
            guide: Guide::default(),
            cfg,
        })
    }

    pub fn config(&self) -> &Config {
        &self.cfg
    }

    pub fn state(&self) -> State {
        self.state
    }

    pub fn directive(&self) -> &Directive {
        &self.directive
    }

    /// The alert of the current (or last) episode.
    pub fn alert(&self) -> Option<&Alert> {
        self.alert.as_ref()
    }

    /// Number of alerts raised so far (= episodes).
    pub fn episodes(&self) -> u32 {
        self.episode
    }

    /// Choices that arrived while no episode was open.
    pub fn ignored_choices(&self) -> u64 {
        self.ignored_choices
    }

    /// Planner failures and fallbacks that came while the planner gave way
    /// to the person and so were no `D_cost` evidence.
    pub fn give_way_failures(&self) -> u64 {
        self.give_way_failures
    }

    /// Transitions dropped because the log was full (drain it every cycle).
    pub fn log_dropped(&self) -> u64 {
        self.log_dropped
    }

    /// Takes the logged transitions, oldest first.
    pub fn drain_log(&mut self) -> impl Iterator<Item = Transition> + '_ {
        self.log.drain(..)
    }

    /// Obstacles found at run time (static ones, e.g. a dropped obstacle) for
    /// the routes. Moving obstacles are the planner's business, not the routes'.
    pub fn set_extra_obstacles(&mut self, extra: &[Shape]) {
        self.router.set_extra_obstacles(extra);
    }

    fn validate(&self, o: &Observation) -> Result<(), SupervisorError> {
        let fin = |v: &Vec2| v.x.is_finite() && v.y.is_finite();
        if !o.t_sim.is_finite() {
            return Err(SupervisorError::BadObservation("t_sim"));
        }
        if !fin(&o.human) {
            return Err(SupervisorError::BadObservation("human"));
        }
        if !fin(&o.human_velocity) {
            return Err(SupervisorError::BadObservation("human_velocity"));
        }
        if !fin(&o.formation_center) {
            return Err(SupervisorError::BadObservation("formation_center"));
        }
        if !fin(&o.formation_velocity) {
            return Err(SupervisorError::BadObservation("formation_velocity"));
        }
        if !(fin(&o.bar[0]) && fin(&o.bar[1])) {
            return Err(SupervisorError::BadObservation("bar"));
        }
        if !(o.tracking_error.is_finite() && o.tracking_error >= 0.0) {
            return Err(SupervisorError::BadObservation("tracking_error"));
        }
        if let Some(last) = self.last_t {
            if o.t_sim < last {
                return Err(SupervisorError::TimeWentBackwards { last, now: o.t_sim });
            }
        }
        Ok(())
    }

    fn transition(&mut self, t: f64, to: State, cause: Cause) {
        self.push_log(Transition {
            t_sim: t,
            episode: self.episode,
            from: self.state,
            to,
            cause,
        });
        self.state = to;
    }

    fn push_log(&mut self, tr: Transition) {
        if self.log.len() == self.cfg.protocol.log_capacity {
            self.log.pop_front();
            self.log_dropped += 1;
        }
        self.log.push_back(tr);
    }

    fn set_directive(&mut self, kind: DirectiveKind) {
        self.directive = Directive {
            id: self.directive.id.wrapping_add(1),
            episode: self.episode,
            kind,
        };
    }

    fn reset_triggers(&mut self) {
        self.d_cost.reset();
        self.d_prog.reset();
        self.d_gap.reset();
    }

    fn active(&self) -> TriggerSet {
        let mut s = TriggerSet::EMPTY;
        if self.d_cost.active() {
            s.insert(TriggerKind::DCost);
        }
        if self.d_prog.active() {
            s.insert(TriggerKind::DProg);
        }
        if self.d_gap.active() {
            s.insert(TriggerKind::DGap);
        }
        s
    }

    /// `J_passage` of this cycle (see [`passage`]): only while following,
    /// as nothing else judges it.
    fn passage_cost(&mut self, o: &Observation) -> f64 {
        self.passage_deficit_m = 0.0;
        let c = &self.cfg.d_cost;
        if c.passage_weight == 0.0 || self.state != State::Following || !o.human_status_ok {
            return 0.0;
        }
        let speed = o.human_velocity.norm();
        let q = passage::PassageQuery {
            formation_center: o.formation_center,
            person: o.human,
            // The direction of the last metres walked: the estimate's
            // velocity swings by ±30° at σ = 0.05 m, which at 3 m ahead
            // misses a half-metre gap.
            person_heading: (speed >= self.cfg.d_prog.v_task)
                .then(|| self.person.heading(PASSAGE_HEADING_LOOKBACK_M))
                .flatten(),
            look_ahead_m: c.passage_look_ahead_m,
            sample_m: c.passage_sample_m,
            w_form: self.cfg.route.bar_length_m + 2.0 * self.cfg.route.robot_radius_m,
        };
        let deficit = passage::max_deficit(self.router.current_map(), &self.person, &q);
        self.passage_deficit_m = deficit;
        c.passage_weight * deficit * deficit
    }

    /// One planner cycle. On an error nothing changes (the directive stays).
    pub fn step(&mut self, o: &Observation) -> Result<Output<'_>, SupervisorError> {
        self.validate(o)?;
        let t = o.t_sim;
        self.last_t = Some(t);
        self.observe_person(o);
        let (cost, failed) = self.judged_cost(o);
        let r = self.relation(o, t);
        let id_before = self.directive.id;
        let (fired, blocked) = if self.state == State::Following {
            self.update_triggers(o, &r, cost, failed)
        } else {
            (TriggerSet::EMPTY, false)
        };
        let diagnostics = Diagnostics {
            cost_median: self.d_cost.median,
            cost_fraction: self.d_cost.fraction,
            progress_m: self.d_prog.progress,
            c_task: self.d_prog.c_task,
            separation_m: r.separation,
            v_towards_m_s: r.v_towards,
            judged_cost: cost,
            passage_cost: self.cfg.d_cost.passage_weight * self.passage_deficit_m.powi(2),
            passage_deficit_m: self.passage_deficit_m,
            gap_fraction: self.d_gap.fraction,
            person_approach_m_s: r.v_approach,
            person_footprint_m: r.footprint,
            person_came: self.person_came,
            give_way: r.give_way,
            blocked,
        };
        let active = self.active();
        let new_alert = self.advance_protocol(o, active, cost, r.separation);
        let leading = match &self.directive.kind {
            DirectiveKind::Lead { path } => {
                self.guide.update(t, o.formation_center, path.as_slice());
                true
            }
            _ => false,
        };
        let guide_changed = leading && self.guide.take_changed();
        let guide_path = leading.then(|| self.guide.points());
        Ok(Output {
            state: self.state,
            directive: &self.directive,
            directive_changed: self.directive.id != id_before,
            new_alert,
            guide_path,
            guide_driven: self.guide.n_driven(),
            guide_changed,
            fired,
            active,
            diagnostics,
        })
    }

    /// The person's path (breadcrumbs) and last position.
    fn observe_person(&mut self, o: &Observation) {
        if o.human_status_ok {
            // Breadcrumbs only while the person walks; standing at the start
            // refines the first one. A standing person's estimate jitters,
            // now and then by a whole crumb spacing, and such a crumb hooked
            // the path's start backwards, so a team starting up behind it
            // showed no progress (D_prog false alarms at 5 s in nominal).
            if o.human_velocity.norm() >= self.cfg.d_prog.v_task {
                self.person.observe(o.human);
            } else {
                self.person.observe_standing(o.human);
            }
            self.last_human = Some(o.human);
        }
    }

    /// The planner's cost as `D_cost` judges it, and whether the planner
    /// failed (a failure counts as `FAILURE_COST`).
    fn judged_cost(&mut self, o: &Observation) -> (f64, bool) {
        let judged = if self.cfg.d_cost.exclude_tracking {
            o.planner_cost - o.planner_cost_tracking
        } else {
            o.planner_cost
        };
        let judged = judged + self.passage_cost(o);
        let failed = o.planner_failed
            || (o.planner_fallback && self.cfg.d_cost.count_fallbacks)
            || !judged.is_finite()
            || o.planner_cost < 0.0;
        // Rounding can make total minus tracking slightly negative.
        let cost = if failed {
            FAILURE_COST
        } else {
            judged.max(0.0)
        };

        (cost, failed)
    }

    /// Where the person is relative to the team, and whether they turned
    /// back (`GiveWayConfig`): they come to the team, or came and have not
    /// walked away since.
    fn relation(&mut self, o: &Observation, t: f64) -> Relation {
        let to_h = o.human - o.formation_center;
        let separation = to_h.norm();
        let relative = if self.cfg.d_gap.closing_speed {
            o.formation_velocity - o.human_velocity
        } else {
            o.formation_velocity
        };
        let v_towards = if separation > 1e-9 {
            relative.dot(&(to_h / separation))
        } else {
            0.0
        };

        let gw = &self.cfg.give_way;
        let v_approach = if separation > 1e-9 {
            -o.human_velocity.dot(&(to_h / separation))
        } else {
            0.0
        };
        let coming = o.human_status_ok && v_approach >= gw.v_approach;
        let since = if coming {
            *self.approach_since.get_or_insert(t)
        } else {
            self.approach_since = None;
            f64::INFINITY
        };
        let comes = coming && t - since >= gw.approach_hold_s - 1e-9;
        let leaves = o.human_status_ok && -v_approach >= gw.v_approach;
        if comes {
            self.person_came = true;
            // Their path so far runs back past the team: the reference
            // starts again where they are.
            self.person.restart();
        } else if leaves {
            self.person_came = false;
        }
        let footprint = (tandem_map::polyline_projection(&o.bar, o.human).1
            - self.cfg.route.robot_radius_m)
            .max(0.0);
        // D_prog asks no progress towards a person who comes to the team,
        // came and has not walked away, or is near it without walking away.
        let no_task = comes || self.person_came || (separation <= gw.near_m && !leaves);
        // D_cost takes no evidence while the planner gives way: the person
        // is inside R_total of the footprint, or coming and reaching it
        // within the planner's horizon.
        let give_way = o.human_status_ok
            && (footprint <= gw.r_total_m
                || (comes && footprint <= gw.r_total_m + v_approach * gw.horizon_s));
        Relation {
            separation,
            v_towards,
            v_approach,
            comes,
            footprint,
            no_task,
            give_way,
        }
    }

    /// The three triggers' windows on this step (while following); the
    /// triggers that fired and whether the team is blocked.
    fn update_triggers(
        &mut self,
        o: &Observation,
        r: &Relation,
        cost: f64,
        failed: bool,
    ) -> (TriggerSet, bool) {
        let t = o.t_sim;
        let mut fired = TriggerSet::EMPTY;
        let (separation, v_towards, comes, no_task, give_way) =
            (r.separation, r.v_towards, r.comes, r.no_task, r.give_way);
        let arc = self.person.arc_length_of(o.formation_center);
        if give_way && failed {
            self.give_way_failures += 1;
        }
        // A give-way frame is a sample without effort: the window keeps
        // its length, so the frames just after a give-way do not make
        // a window of their own.
        if self.d_cost.update(t, if give_way { 0.0 } else { cost }) {
            fired.insert(TriggerKind::DCost);
        }
        // Progress along the person's path is asked for only while the
        // team is farther behind the person on it than it follows
        // (`d_prog.follow_m`): after leading (role reversal) it stands
        // ahead of them or beside them, waiting for them to get ahead,
        // which is no stagnation. The window starts afresh once the
        // person is that far ahead.
        let ahead = match (arc, self.person.last()) {
            (Some(a), Some((_, s_person))) => a > s_person - self.cfg.d_prog.follow_m,
            _ => false,
        };
        if ahead {
            self.d_prog.reset();
        } else if self.d_prog.update(
            t,
            arc,
            o.human_velocity.norm(),
            o.tracking_error,
            o.human_status_ok,
            no_task,
        ) {
            fired.insert(TriggerKind::DProg);
        }
        // A blocked team, or one whose progress condition holds, is
        // stagnating: its gap waits for D_prog.
        let blocked = o.human_status_ok
            && passage::blocked(
                self.router.current_map(),
                &self.person,
                o.formation_center,
                o.human,
                self.cfg.d_gap.blocked_look_m,
                self.cfg.d_cost.passage_sample_m,
            );
        let defer = blocked || (self.cfg.d_gap.defer_to_d_prog && self.d_prog.pending());
        if self
            .d_gap
            .update(t, separation, v_towards, o.human_status_ok, comes, defer)
        {
            fired.insert(TriggerKind::DGap);
        }
        (fired, blocked)
    }

    /// The protocol's step: an alert from the active triggers, the
    /// person's choice or its timeout, the execution's supervision.
    /// Returns the new alert, if any.
    fn advance_protocol(
        &mut self,
        o: &Observation,
        active: TriggerSet,
        cost: f64,
        separation: f64,
    ) -> Option<Alert> {
        let t = o.t_sim;
        let mut new_alert = None;
        match self.state {
            State::Following => {
                if o.choice.is_some() {
                    self.ignored_choices += 1;
                }
                if t - self.episode_ended >= self.cfg.protocol.cooldown_s {
                    if let Some(kind) = active.primary() {
                        self.episode += 1;
                        let alert = Alert::new(self.episode, t, kind, active);
                        self.alert = Some(alert);
                        self.answered = false;
                        new_alert = Some(alert);
                        self.transition(t, State::Alerted, Cause::Triggers(active));
                    }
                }
            }
            State::Alerted | State::AwaitingChoice => {
                if self.state == State::Alerted {
                    self.transition(t, State::AwaitingChoice, Cause::AlertDelivered);
                }
                let alert_t = self.alert.map_or(t, |a| a.t_sim);
                if let Some(choice) = o.choice {
                    self.execute(o, choice, Cause::Choice(choice.kind()));
                } else if t - alert_t >= self.cfg.protocol.answer_timeout_s {
                    self.execute(o, Choice::Wait, Cause::AnswerTimeout);
                }
            }
            State::Executing(mode) => {
                if o.choice.is_some() && self.answered {
                    // One answer per alert: the first wins (two wearables
                    // may both answer; each shows the one that counted).
                    self.ignored_choices += 1;
                    self.supervise_execution(o, mode, cost, separation);
                } else if let Some(choice) = o.choice {
                    // A late answer after the timeout's default replaces it.
                    self.execute(o, choice, Cause::Choice(choice.kind()));
                } else {
                    self.supervise_execution(o, mode, cost, separation);
                }
            }
        }

        new_alert
    }

    /// The person's last valid position (the formation's centre if the
    /// person was never seen, which makes Wait a stop).
    fn rendezvous(&self, o: &Observation) -> Vec2 {
        self.last_human.unwrap_or(o.formation_center)
    }

    fn execute(&mut self, o: &Observation, choice: Choice, cause: Cause) {
        let t = o.t_sim;
        if matches!(cause, Cause::Choice(_)) {
            self.answered = true;
        }
        let from = o.formation_center;
        let routed = match choice {
            Choice::Wait => Ok((
                ChoiceKind::Wait,
                DirectiveKind::Wait {
                    target: self.rendezvous(o),
                },
            )),
            Choice::Redirect { goal } => self.router.redirect(from, goal).map(|p| {
                (
                    ChoiceKind::Redirect,
                    DirectiveKind::Track {
                        path: Waypoints::from_route(&p),
                    },
                )
            }),
            Choice::RoleReversal { goal } => {
                let person = self.rendezvous(o);
                let heading = self
                    .person
                    .heading(HEADING_LOOKBACK_M)
                    .or_else(|| {
                        let d = person - from;
                        (d.norm() > 1e-6).then(|| d / d.norm())
                    })
                    .unwrap_or(Vec2::new(1.0, 0.0));
                self.router.lead(from, person, heading, goal).map(|p| {
                    (
                        ChoiceKind::RoleReversal,
                        DirectiveKind::Lead {
                            path: Waypoints::from_route(&p),
                        },
                    )
                })
            }
        };
        let (mode, kind, cause) = match routed {
            Ok((mode, kind)) => (mode, kind, cause),
            Err(error) => (
                ChoiceKind::Wait,
                DirectiveKind::Wait {
                    target: self.rendezvous(o),
                },
                Cause::RouteFailed {
                    choice: choice.kind(),
                    error,
                },
            ),
        };
        self.set_directive(kind);
        if let DirectiveKind::Lead { path } = &self.directive.kind {
            self.guide.start(t, from, path.as_slice());
        }
        self.exec_since = t;
        self.exec_progress.clear();
        self.resolve_since = None;
        self.transition(t, State::Executing(mode), cause);
    }

    fn finish(&mut self, t: f64, cause: Cause) {
        self.set_directive(DirectiveKind::Follow);
        self.episode_ended = t;
        self.resolve_since = None;
        // Evidence gathered under another directive says nothing about following.
        self.reset_triggers();
        self.transition(t, State::Following, cause);
    }

    fn supervise_execution(&mut self, o: &Observation, mode: Mode, cost: f64, separation: f64) {
        let t = o.t_sim;
        let p = self.cfg.protocol.clone();
        match self.directive.kind {
            DirectiveKind::Wait { target } => {
                if o.human_status_ok && (o.human - target).norm() > p.wait_retarget_m {
                    // The person did not stop where they were: meet them where they are.
                    self.set_directive(DirectiveKind::Wait { target: o.human });
                    self.resolve_since = None;
                    self.exec_progress.clear();
                    return;
                }
                // Rejoined within the distance with a healthy planner, for a while.
                let ok = o.human_status_ok
                    && separation <= p.rejoin_distance_m
                    && CostTrigger::healthy(cost, &self.cfg.d_cost);
                if ok {
                    let since = *self.resolve_since.get_or_insert(t);
                    if t - since >= p.resolve_hold_s {
                        self.finish(t, Cause::Rejoined);
                        return;
                    }
                } else {
                    self.resolve_since = None;
                }
                let distance = (o.formation_center - target).norm();
                if distance > p.rejoin_distance_m {
                    self.exec_progress.push(t, -distance);
                } else {
                    self.exec_progress.clear();
                }
            }
            DirectiveKind::Track { path } | DirectiveKind::Lead { path } => {
                debug_assert!(mode != ChoiceKind::Wait);
                if path
                    .last()
                    .is_some_and(|end| (o.formation_center - end).norm() <= p.goal_tolerance_m)
                {
                    self.finish(t, Cause::GoalReached);
                    return;
                }
                self.exec_progress
                    .push(t, arc_length_on(path.as_slice(), o.formation_center));
            }
            DirectiveKind::Follow => {}
        }
        if self.exec_progress.covers(t) {
            if let (Some((_, s0)), Some((_, s1))) =
                (self.exec_progress.oldest(), self.exec_progress.newest())
            {
                if s1 - s0 < p.stall_progress_m {
                    self.finish(t, Cause::ExecutionStalled);
                    return;
                }
            }
        }
        if t - self.exec_since >= p.execute_timeout_s {
            self.finish(t, Cause::ExecutionTimeout);
        }
    }
}

#[cfg(test)]
mod tests;
