//! What a run is judged by: ground truth against what the pipeline said,
//! collected by the sim-driver (the only process that knows the truth) and
//! written as `world.json` (metrics) and `trace.json` (per-frame, for plots).
//! The launcher merges `world.json` with the stages' reports into
//! `summary.json` (DESIGN section 7).

use crate::world::{World, AT_FAULT_APPROACH_MPS};
use crate::Vec2;
use serde::{Deserialize, Serialize};
use tandem_pipeline::latency::{Latency, PercentileTable};
use tandem_pipeline::{Alert, Directive, HumanChoice, HumanFix, PlannerStatus, FIX_OK};

/// One frame of the trace.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct FrameRecord {
    pub t: f64,
    pub human: [f64; 2],
    pub center: [f64; 2],
    pub robots: Vec<[f64; 2]>,
    /// Filled when the `HumanFix` of this frame arrives.
    pub estimate: Option<[f64; 2]>,
    pub ghost: Option<[f64; 2]>,
    pub fix_status: Option<u32>,
    pub fix_error_m: Option<f64>,
    pub cost: Option<f64>,
    /// The planner's cost by term: effort, rate, tracking, formation, risk.
    #[serde(default)]
    pub cost_terms: Option<[f64; 5]>,
    /// The planner's solve failed (0 ok, 1 failed, 2 failed but drove its
    /// recovery plan), with 4 added when Clarabel was used.
    #[serde(default)]
    pub planner_flags: Option<u32>,
    pub solve_us: Option<f64>,
    /// What the supervisor's triggers judged on this frame's planner
    /// status (from its `Directive`); `None` without a supervisor.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub judged: Option<JudgedRecord>,
    /// Supervisor protocol state when the frame was published.
    pub state: u32,
    pub braking: bool,
    /// Age in frames of the command applied after this frame; `None` when
    /// no command was usable (the robots braked).
    pub command_age: Option<u64>,
    /// Velocity set-points applied after this frame, m/s per robot.
    pub command: Vec<[f64; 2]>,
    /// Sensor→command latency of this frame's own command, µs, when it
    /// arrived (the sim-driver's receive time minus the frame's origin).
    #[serde(default)]
    pub command_latency_us: Option<f64>,
    /// When this frame's command was late: the longest machine stall (ms)
    /// the stall probe saw within the frame's period, if one was at least
    /// a quarter period long (see `command_late_in_machine_stall`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub machine_stall_ms: Option<f64>,
}

/// The supervisor's judged signals of one frame (DESIGN section 6), next
/// to the planner's own cost terms in the trace.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct JudgedRecord {
    /// The cost `D_cost` judged: the planner's total less tracking plus
    /// `J_passage`; `None` for a failed solve.
    pub d_cost: Option<f64>,
    /// Median of the `D_cost` window, compared with `tau_severe`
    /// (`f64::MAX` when failures fill half the window).
    pub d_cost_median: Option<f64>,
    /// `J_passage`, the supervisor's passage term.
    pub j_passage: f64,
    /// `D_prog`'s progress over its window, metres (against `tau_p`).
    pub d_prog_m: Option<f64>,
}

impl JudgedRecord {
    pub fn of(d: &Directive) -> Self {
        let finite = |v: f64| v.is_finite().then_some(v);
        Self {
            d_cost: (d.d_cost < f64::MAX).then_some(d.d_cost),
            d_cost_median: finite(d.d_cost_median),
            j_passage: d.j_passage,
            d_prog_m: finite(d.d_prog_m),
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct TriggerRecord {
    pub kind: String,
    pub t_s: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct AlertRecord {
    pub id: u64,
    pub kind: String,
    pub text: String,
    pub t_s: f64,
}

/// One answer to an alert, as the supervisor took it.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ChoiceRecord {
    pub alert_id: u64,
    /// `wait`, `redirect` or `role_reversal`.
    pub choice: String,
    /// Sim time of the answer, seconds.
    pub t_s: f64,
    /// Who answered: `scripted` (the scenario's scripted person),
    /// `wearable` (a person on `tandem hmi`) or `timeout` (nobody, within
    /// the supervisor's answer timeout: its default).
    #[serde(default)]
    pub source: String,
    /// From the alert to the answer, seconds.
    #[serde(default)]
    pub response_s: f64,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct PerceptionSummary {
    pub samples: u64,
    pub rmse_m: f64,
    pub p95_m: f64,
    /// Frames with no estimate from a valid region (coasting or lost).
    pub failures: u64,
    /// Frames where the rejected candidate was nearer the truth.
    pub ghost_picks: u64,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct LatencySummary {
    pub count: u64,
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

impl LatencySummary {
    /// From a nanosecond table to microseconds.
    pub fn from_ns(t: &PercentileTable) -> Self {
        let us = |v: u64| v as f64 / 1000.0;
        Self {
            count: t.count,
            p50: us(t.p50),
            p99: us(t.p99),
            p999: us(t.p999),
            max: us(t.max),
        }
    }
}

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct PlannerSummary {
    pub solves: u64,
    pub fallbacks: u64,
    pub failures: u64,
    pub solve_us: LatencySummary,
}

/// The sim-driver's part of `summary.json`.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct WorldSummary {
    pub scenario: String,
    pub seed: u64,
    pub sim_time_s: f64,
    pub cycles: u64,
    pub task_completed: bool,
    pub completion_time_s: Option<f64>,
    /// Collision episodes (rising edges) of any kind.
    pub collisions: u64,
    pub collision_frames: u64,
    /// Frames in contact by kind: robot-obstacle, bar-obstacle,
    /// team-person, robot-robot.
    pub contact_frames: [u64; 4],
    /// Minimum distance between the formation centre and the person.
    pub min_human_distance_m: f64,
    /// Minimum clearance between the formation footprint and the person.
    pub min_footprint_clearance_m: f64,
    /// The team-person contact frames (`contact_frames[2]`) by who moved:
    /// see [`PersonContactFrames`].
    #[serde(default)]
    pub person_contact_frames: PersonContactFrames,
    /// Minimum footprint clearance to the person over the frames that are
    /// not walked-into contacts (the team's own approach), metres.
    #[serde(default)]
    pub min_footprint_clearance_not_walked_into_m: f64,
    pub max_separation_m: f64,
    pub final_separation_m: f64,
    pub time_stuck_s: f64,
    pub stuck: bool,
    pub perception: PerceptionSummary,
    pub triggers: Vec<TriggerRecord>,
    pub alerts: Vec<AlertRecord>,
    pub choices: Vec<ChoiceRecord>,
    /// Frames whose command did not arrive within one period (missed
    /// command deadlines at the robots), including stale ones.
    pub command_late: u64,
    /// Ticks at which the newest command was older than `command_timeout`
    /// (the robots braked).
    pub command_stale: u64,
    /// Late commands (counted in `command_late`) whose period overlapped a
    /// machine stall of at least a quarter period: the stall probe's
    /// `SCHED_FIFO` threads, above every stage, could not run either, so
    /// the CPUs themselves were unavailable (hypervisor or non-preemptible
    /// kernel work), not the pipeline slow.
    #[serde(default)]
    pub command_late_in_machine_stall: u64,
    /// Frames whose command never came: the command seq went from k to
    /// more than k + 1 (each such frame is also a late one).
    #[serde(default)]
    pub command_seq_gaps: u64,
    /// What the machine stall probe saw over the run; `None` when it did
    /// not run (lockstep, `rt_priority = 0`, `machine_probe_ms = 0`, or
    /// `SCHED_FIFO` refused).
    #[serde(default)]
    pub machine_stalls: Option<MachineStalls>,
    /// Largest change of a robot's commanded velocity between two frames
    /// (m/s), to check that swaps do not make the trajectory jump.
    pub max_command_step_mps: f64,
    pub e2e_latency_us: LatencySummary,
    /// Realtime: how late the sim-driver woke for its ticks (empty in
    /// lockstep, which has no ticks).
    #[serde(default)]
    pub tick_lateness_us: LatencySummary,
    /// The sim-driver's CPU time (user + system, all its threads) over
    /// the ticks, as a percentage of one core.
    #[serde(default)]
    pub sim_driver_cpu_percent: f64,
    /// Of that, the tick loop's thread (the world, its samples, waiting
    /// for commands); the rest is the machine stall probe's threads.
    #[serde(default)]
    pub tick_loop_cpu_percent: f64,
    pub planner: PlannerSummary,
}

/// Team-person contact frames split by who moved into whom.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq, Eq)]
pub struct PersonContactFrames {
    /// The footprint point nearest the person moved towards them faster
    /// than `AT_FAULT_APPROACH_MPS` in that frame.
    pub at_fault: u64,
    /// Otherwise: the person walked into a team that stood or moved away
    /// (a recorded person does not react to robots).
    pub walked_into: u64,
    /// Of the walked-into frames, those in which the person did not move
    /// towards the team faster than `AT_FAULT_APPROACH_MPS` either: an
    /// overlap left from earlier motion (e.g. a team that drove into a
    /// standing person and stopped there).
    #[serde(default)]
    pub neither_approaching: u64,
}

/// The machine stall probe's counts: wake-ups of its per-CPU threads at
/// least 2 ms late.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct MachineStalls {
    pub probe_period_ms: f64,
    pub cpus: u32,
    pub count: u64,
    pub max_ms: f64,
    pub total_ms: f64,
}

pub fn trigger_name(kind: u32) -> &'static str {
    match kind {
        tandem_pipeline::TRIGGER_D_COST => "D_cost",
        tandem_pipeline::TRIGGER_D_PROG => "D_prog",
        tandem_pipeline::TRIGGER_D_GAP => "D_gap",
        tandem_pipeline::TRIGGER_LINK_LOST => "link_lost",
        tandem_pipeline::TRIGGER_LINK_BACK => "link_back",
        _ => "unknown",
    }
}

pub fn choice_name(c: u32) -> &'static str {
    match c {
        tandem_pipeline::CHOICE_WAIT => "wait",
        tandem_pipeline::CHOICE_REDIRECT => "redirect",
        tandem_pipeline::CHOICE_ROLE_REVERSAL => "role-reversal",
        _ => "unknown",
    }
}

pub struct Recorder {
    pub frames: Vec<FrameRecord>,
    pub summary: WorldSummary,
    errors: Vec<f64>,
    pub e2e: Latency,
    pub solve: Latency,
    pub tick_lateness: Latency,
    in_contact: bool,
    stuck_run_s: f64,
    /// Formation centres of the last `2 * STUCK_WINDOW_S`, newest last.
    recent: std::collections::VecDeque<Vec2>,
    last_command: Option<Vec<Vec2>>,
}

/// Progress is judged on the centroids of two consecutive windows of this
/// length, seconds: a team wiggling in place against an obstacle (the
/// baseline at the dropped box slides ±0.5 m along its face) moves, but
/// its centroid does not.
const STUCK_WINDOW_S: f64 = 2.0;

impl Recorder {
    /// The formation's progress, m/s: how fast the centroid of its last
    /// `STUCK_WINDOW_S` of positions approaches the person compared with
    /// the window before; while it executes a redirect or a role reversal
    /// (routes that may lead away from the person) the centroid's speed in
    /// any direction. Infinite until two windows have been seen.
    fn progress_mps(&mut self, w: &World, state: u32) -> f64 {
        let n = ((STUCK_WINDOW_S / w.dt).round() as usize).max(1);
        if self.recent.capacity() < 2 * n + 1 {
            self.recent.reserve(2 * n + 1);
        }
        self.recent.push_back(w.center());
        while self.recent.len() > 2 * n {
            self.recent.pop_front();
        }
        if self.recent.len() < 2 * n {
            return f64::INFINITY;
        }
        let old = self.recent.iter().take(n).sum::<Vec2>() / n as f64;
        let new = self.recent.iter().skip(n).sum::<Vec2>() / n as f64;
        let moved = (new - old) / STUCK_WINDOW_S;
        // Supervisor states 4 and 5: executing redirect, role reversal.
        if state == 4 || state == 5 {
            return moved.norm();
        }
        let to_h = w.person.position - new;
        if to_h.norm() < 1e-9 {
            return moved.norm();
        }
        moved.dot(&(to_h / to_h.norm()))
    }

    pub fn new(scenario: &str, seed: u64) -> Self {
        Self {
            frames: Vec::new(),
            summary: WorldSummary {
                scenario: scenario.to_string(),
                seed,
                min_human_distance_m: f64::INFINITY,
                min_footprint_clearance_m: f64::INFINITY,
                min_footprint_clearance_not_walked_into_m: f64::INFINITY,
                ..WorldSummary::default()
            },
            errors: Vec::new(),
            e2e: Latency::new("e2e"),
            solve: Latency::new("planner.solve"),
            tick_lateness: Latency::new("tick.lateness"),
            in_contact: false,
            stuck_run_s: 0.0,
            recent: std::collections::VecDeque::new(),
            last_command: None,
        }
    }

    /// Records the world right after frame `k` was measured.
    pub fn frame(&mut self, w: &World, state: u32, braking: bool) {
        let c = w.center();
        let h = w.person.position;
        self.frames.push(FrameRecord {
            t: w.t,
            human: [h.x, h.y],
            center: [c.x, c.y],
            robots: w
                .robots
                .iter()
                .map(|r| [r.position.x, r.position.y])
                .collect(),
            state,
            braking,
            ..FrameRecord::default()
        });
        let progress = self.progress_mps(w, state);
        let s = &mut self.summary;
        s.cycles = w.k + 1;
        s.sim_time_s = w.t;
        let sep = (c - h).norm();
        s.min_human_distance_m = s.min_human_distance_m.min(sep);
        let clearance = w.team_person_distance();
        s.min_footprint_clearance_m = s.min_footprint_clearance_m.min(clearance);
        s.max_separation_m = s.max_separation_m.max(sep);
        s.final_separation_m = sep;
        let contact = self.count_contacts(w, clearance);
        self.in_contact = contact;
        let s = &mut self.summary;
        // Motion is needed while the person walks or the team is far away.
        let task = &w.scenario.task;
        let needs_motion = w.person.velocity.norm() > 0.1 || sep > task.done_distance_m;
        if needs_motion && progress < task.stuck_speed_mps {
            s.time_stuck_s += w.dt;
            self.stuck_run_s += w.dt;
        } else {
            self.stuck_run_s = 0.0;
        }
        if !s.task_completed && w.person.arrived() && sep <= task.done_distance_m {
            s.task_completed = true;
            s.completion_time_s = Some(w.t);
        }
    }

    /// Counts this frame's contacts by kind (team-person ones split by who
    /// approached) and a new collision when one starts, logged with the
    /// robots' positions. Returns whether there is any contact.
    fn count_contacts(&mut self, w: &World, clearance: f64) -> bool {
        let s = &mut self.summary;
        let c = w.contact();
        let walked_into = c.team_person && w.team_approach_mps() <= AT_FAULT_APPROACH_MPS;
        if c.team_person {
            let split = &mut s.person_contact_frames;
            if walked_into {
                split.walked_into += 1;
                if w.person_approach_mps() <= AT_FAULT_APPROACH_MPS {
                    split.neither_approaching += 1;
                }
            } else {
                split.at_fault += 1;
            }
        }
        if !walked_into {
            s.min_footprint_clearance_not_walked_into_m =
                s.min_footprint_clearance_not_walked_into_m.min(clearance);
        }
        for (i, on) in [
            c.robot_obstacle,
            c.bar_obstacle,
            c.team_person,
            c.robot_robot,
        ]
        .into_iter()
        .enumerate()
        {
            s.contact_frames[i] += on as u64;
        }
        let contact = c.any();
        if contact {
            s.collision_frames += 1;
            if !self.in_contact {
                s.collisions += 1;
                let r: Vec<String> = w
                    .robots
                    .iter()
                    .map(|r| format!("({:.2}, {:.2})", r.position.x, r.position.y))
                    .collect();
                tracing::warn!(
                    t_sim = w.t,
                    "t = {:.2} s, contact {} (robot-obstacle {}, bar-obstacle {}, team-person {}, robot-robot {}); robots at {}",
                    w.t,
                    s.collisions,
                    c.robot_obstacle,
                    c.bar_obstacle,
                    c.team_person,
                    c.robot_robot,
                    r.join(" ")
                );
            }
        }
        contact
    }

    /// The command answering the newest frame arrived `ns` after its origin.
    pub fn command_latency(&mut self, ns: u64) {
        self.e2e.record_ns(ns);
        if let Some(f) = self.frames.last_mut() {
            f.command_latency_us = Some(ns as f64 / 1e3);
        }
    }

    /// A command was applied at a tick; `age` in frames.
    /// A command of `age` frames was applied after the newest frame: age 0
    /// means the command of that frame arrived within its period; age 1 is
    /// a missed command deadline (the previous command was used).
    pub fn command(&mut self, velocities: &[Vec2], age: u64) {
        if age >= 1 {
            self.summary.command_late += 1;
        }
        if let Some(f) = self.frames.last_mut() {
            f.command_age = Some(age);
            f.command = velocities.iter().map(|v| [v.x, v.y]).collect();
        }
        if let Some(prev) = &self.last_command {
            for (a, b) in prev.iter().zip(velocities) {
                self.summary.max_command_step_mps =
                    self.summary.max_command_step_mps.max((a - b).norm());
            }
        }
        self.last_command = Some(velocities.to_vec());
    }

    /// The newest frame's command was late during a machine stall of
    /// `stall_ms`.
    pub fn late_in_machine_stall(&mut self, stall_ms: f64) {
        self.summary.command_late_in_machine_stall += 1;
        if let Some(f) = self.frames.last_mut() {
            f.machine_stall_ms = Some(stall_ms);
        }
    }

    /// `n` frames were skipped by the command seq.
    pub fn command_seq_gap(&mut self, n: u64) {
        self.summary.command_seq_gaps += n;
    }

    /// Forgets the newest frame (the run stopped before its step).
    pub fn drop_last_frame(&mut self) {
        self.frames.pop();
    }

    /// No command was usable at a tick (counted as stale).
    pub fn no_command(&mut self) {
        if let Some(f) = self.frames.last_mut() {
            f.command_age = None;
        }
        self.summary.command_late += 1;
        self.summary.command_stale += 1;
    }

    pub fn fix(&mut self, fix: &HumanFix) {
        let Some(f) = self.frames.get_mut(fix.header.seq as usize) else {
            return;
        };
        let truth = Vec2::new(f.human[0], f.human[1]);
        let p = Vec2::new(fix.position[0], fix.position[1]);
        if !(p.x.is_finite() && p.y.is_finite()) {
            return;
        }
        let e = (p - truth).norm();
        f.estimate = Some(fix.position);
        f.fix_status = Some(fix.status);
        f.fix_error_m = Some(e);
        self.errors.push(e);
        let ps = &mut self.summary.perception;
        ps.samples += 1;
        if fix.status != FIX_OK {
            ps.failures += 1;
        }
        if fix.n_candidates == 2 {
            let chosen = fix.chosen.min(1) as usize;
            let a = Vec2::new(fix.candidates[chosen][0], fix.candidates[chosen][1]);
            let b = Vec2::new(fix.candidates[1 - chosen][0], fix.candidates[1 - chosen][1]);
            f.ghost = Some([b.x, b.y]);
            // Only distinct candidates can be a wrong pick.
            if (a - b).norm() > 0.3 && (b - truth).norm() < (a - truth).norm() {
                ps.ghost_picks += 1;
            }
        }
    }

    pub fn planner(&mut self, st: &PlannerStatus) {
        let p = &mut self.summary.planner;
        p.solves += 1;
        p.fallbacks += st.fallback as u64;
        p.failures += (st.failure != 0) as u64;
        self.solve.record_ns((st.solve_us * 1000.0).max(1.0) as u64);
        if let Some(f) = self.frames.get_mut(st.header.seq as usize) {
            f.cost = Some(st.cost_total);
            f.cost_terms = Some([
                st.cost_effort,
                st.cost_rate,
                st.cost_tracking,
                st.cost_formation,
                st.cost_risk,
            ]);
            f.planner_flags = Some(st.failure + 4 * st.fallback);
            f.solve_us = Some(st.solve_us);
        }
    }

    /// The supervisor's directive answering frame `d.header.seq`.
    pub fn directive(&mut self, d: &Directive) {
        if let Some(f) = self.frames.get_mut(d.header.seq as usize) {
            f.judged = Some(JudgedRecord::of(d));
        }
    }

    pub fn alert(&mut self, a: &Alert) {
        let kind = trigger_name(a.trigger).to_string();
        // A link's loss and return are the bridge's alerts, not
        // supervisor triggers.
        let link = [
            tandem_pipeline::TRIGGER_LINK_LOST,
            tandem_pipeline::TRIGGER_LINK_BACK,
        ];
        if !link.contains(&a.trigger) {
            self.summary.triggers.push(TriggerRecord {
                kind: kind.clone(),
                t_s: a.header.t_sim,
            });
        }
        self.summary.alerts.push(AlertRecord {
            id: a.id,
            kind,
            text: a.text().to_string(),
            t_s: a.header.t_sim,
        });
    }

    /// An answer (`c.choice`, at `t_s`) from `source`.
    pub fn choice(&mut self, c: &HumanChoice, t_s: f64, source: &str) {
        let alert_t = self
            .summary
            .alerts
            .iter()
            .find(|a| a.id == c.alert_id)
            .map_or(t_s, |a| a.t_s);
        self.summary.choices.push(ChoiceRecord {
            alert_id: c.alert_id,
            choice: choice_name(c.choice).to_string(),
            t_s,
            source: source.to_string(),
            response_s: t_s - alert_t,
        });
    }

    /// Final numbers; call once at the end.
    pub fn finish(&mut self, w: &World) -> &WorldSummary {
        let s = &mut self.summary;
        s.stuck = !s.task_completed && self.stuck_run_s >= w.scenario.task.stuck_after_s;
        if !s.min_human_distance_m.is_finite() {
            s.min_human_distance_m = 0.0;
        }
        if !s.min_footprint_clearance_m.is_finite() {
            s.min_footprint_clearance_m = 0.0;
        }
        if !s.min_footprint_clearance_not_walked_into_m.is_finite() {
            s.min_footprint_clearance_not_walked_into_m = s.min_footprint_clearance_m;
        }
        let n = self.errors.len();
        if n > 0 {
            s.perception.rmse_m =
                (self.errors.iter().map(|e| e * e).sum::<f64>() / n as f64).sqrt();
            s.perception.p95_m = tandem_map::stats::percentile(&mut self.errors.clone(), 0.95);
        }
        s.e2e_latency_us = LatencySummary::from_ns(&self.e2e.table());
        s.planner.solve_us = LatencySummary::from_ns(&self.solve.table());
        s.tick_lateness_us = LatencySummary::from_ns(&self.tick_lateness.table());
        &self.summary
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Scenario;

    #[test]
    fn person_contact_frames_are_split_by_who_moved() {
        let mut w = World::new(Scenario::built_in("nominal").unwrap(), 50.0, 1).unwrap();
        let mut rec = Recorder::new("nominal", 1);
        let set = |w: &mut World, person: Vec2, v: Vec2| {
            w.robots[0].position = Vec2::new(10.0, 4.4);
            w.robots[1].position = Vec2::new(10.0, 5.6);
            for r in &mut w.robots {
                r.velocity = v;
            }
            w.person.position = person;
        };
        // Clear of the person: no contact, clearance counted.
        set(&mut w, Vec2::new(11.5, 5.0), Vec2::new(0.5, 0.0));
        rec.frame(&w, 0, false);
        // Team standing, person 0.4 m in front of the bar (overlapping by
        // 0.15 m) walking at it: walked into.
        set(&mut w, Vec2::new(10.4, 5.0), Vec2::zeros());
        w.person.velocity = Vec2::new(-0.8, 0.0);
        rec.frame(&w, 0, false);
        w.person.velocity = Vec2::zeros();
        // Team backing away at 0.3 m/s, person standing: walked into, with
        // neither approaching.
        set(&mut w, Vec2::new(10.45, 5.0), Vec2::new(-0.3, 0.0));
        rec.frame(&w, 0, false);
        // Team driving at the person at 0.5 m/s: at fault.
        set(&mut w, Vec2::new(10.5, 5.0), Vec2::new(0.5, 0.0));
        rec.frame(&w, 0, false);
        // Driving along the bar into a person on its extension (the near
        // robot end touches): at fault.
        set(&mut w, Vec2::new(10.0, 6.05), Vec2::new(0.0, 0.4));
        rec.frame(&w, 0, false);
        // Creeping at 0.04 m/s (under the threshold) into a standing
        // person: walked into, neither approaching.
        set(&mut w, Vec2::new(10.5, 5.0), Vec2::new(0.04, 0.0));
        rec.frame(&w, 0, false);
        let s = rec.finish(&w);
        assert_eq!(s.contact_frames[2], 5);
        assert_eq!(
            s.person_contact_frames,
            PersonContactFrames {
                at_fault: 2,
                walked_into: 3,
                neither_approaching: 2
            }
        );
        // Deepest overlap overall: 0.4 - 0.3 - 0.25 = -0.15 m (walked into);
        // outside those frames: 0.45 - 0.55 = -0.10 m (along the bar).
        assert!((s.min_footprint_clearance_m + 0.15).abs() < 1e-9);
        assert!((s.min_footprint_clearance_not_walked_into_m + 0.10).abs() < 1e-9);
    }
}
