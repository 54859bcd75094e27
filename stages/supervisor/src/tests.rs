//! Protocol tests: the whole supervisor driven by a small kinematic world
//! (person and formation moved by the test at 50 Hz).

use super::*;
use crate::route::tests::{gap_map, min_clearance, wall_crossings};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

const DT: f64 = 0.02;
const D_SAFE: f64 = 1.5;

#[derive(Debug)]
struct World {
    t: f64,
    human: Vec2,
    human_v: Vec2,
    center: Vec2,
    center_v: Vec2,
    cost: f64,
    failed: bool,
    rng: ChaCha8Rng,
}

impl World {
    fn new(human: Vec2, center: Vec2) -> Self {
        Self {
            t: 0.0,
            human,
            human_v: Vec2::zeros(),
            center,
            center_v: Vec2::zeros(),
            cost: 5.0,
            failed: false,
            rng: ChaCha8Rng::seed_from_u64(42),
        }
    }

    /// Moves the person with `human_v` and the formation with `center_v`.
    fn advance(&mut self) {
        self.t += DT;
        self.human += self.human_v * DT;
        self.center += self.center_v * DT;
    }

    fn obs(&mut self, choice: Option<Choice>) -> Observation {
        let heading = if self.human_v.norm() > 1e-6 {
            self.human_v.normalize()
        } else {
            Vec2::new(1.0, 0.0)
        };
        let p_ref = self.human - heading * D_SAFE;
        let noise = Normal::new(0.0, 0.5).unwrap().sample(&mut self.rng);
        Observation {
            t_sim: self.t,
            human: self.human,
            human_velocity: self.human_v,
            human_status_ok: true,
            formation_center: self.center,
            formation_velocity: self.center_v,
            bar: bar_across(self.center, self.human - self.center),
            planner_cost: (self.cost + noise).max(0.0),
            planner_cost_tracking: 0.0,
            planner_failed: self.failed,
            planner_fallback: false,
            tracking_error: (self.center - p_ref).norm(),
            choice,
        }
    }

    /// Formation velocity that follows the person at `D_SAFE`, capped at `v_max`.
    fn follow_velocity(&self, v_max: f64) -> Vec2 {
        let heading = if self.human_v.norm() > 1e-6 {
            self.human_v.normalize()
        } else {
            Vec2::new(1.0, 0.0)
        };
        let err = self.human - heading * D_SAFE - self.center;
        let v = self.human_v + err * 2.0;
        if v.norm() > v_max {
            v.normalize() * v_max
        } else {
            v
        }
    }

    /// Velocity along `path` at `speed`: pursue vertex `*next`, moving on
    /// to the following one within 0.2 m.
    fn along(&self, path: &[Vec2], next: &mut usize, speed: f64) -> Vec2 {
        while *next + 1 < path.len() && (path[*next] - self.center).norm() < 0.2 {
            *next += 1;
        }
        let d = path[*next] - self.center;
        if d.norm() < 1e-9 {
            Vec2::zeros()
        } else {
            d.normalize() * speed.min(d.norm() / DT)
        }
    }
}

/// The bar's ends (1.2 m apart) held across `towards` (the direction of
/// travel, as the planner's formation term holds it).
fn bar_across(center: Vec2, towards: Vec2) -> [Vec2; 2] {
    let d = if towards.norm() > 1e-9 {
        towards.normalize()
    } else {
        Vec2::new(1.0, 0.0)
    };
    let half = Vec2::new(-d.y, d.x) * 0.6;
    [center - half, center + half]
}

/// Records what a run showed.
#[derive(Default)]
struct Record {
    alerts: Vec<Alert>,
    fired: Vec<(f64, TriggerSet)>,
    transitions: Vec<Transition>,
}

impl Record {
    fn take(&mut self, sup: &mut Supervisor, out_alert: Option<Alert>, fired: TriggerSet, t: f64) {
        if let Some(a) = out_alert {
            self.alerts.push(a);
        }
        if !fired.is_empty() {
            self.fired.push((t, fired));
        }
        self.transitions.extend(sup.drain_log());
    }
}

fn open_room() -> Map {
    Map::open([0.0, 0.0], [60.0, 12.0])
}

/// Person walks +x at 1 m/s from x = 4; the formation follows until `stuck_at`
/// (time), then stops with the given cost. Runs until the first alert.
fn run_until_alert(
    sup: &mut Supervisor,
    w: &mut World,
    stuck_at: f64,
    stuck_cost: f64,
    rec: &mut Record,
) -> Alert {
    w.human_v = Vec2::new(1.0, 0.0);
    for _ in 0..5000 {
        if w.t >= stuck_at {
            w.center_v = Vec2::zeros();
            w.cost = stuck_cost;
        } else {
            w.center_v = w.follow_velocity(1.2);
        }
        let o = w.obs(None);
        let out = sup.step(&o).unwrap();
        let (alert, fired) = (out.new_alert, out.fired);
        rec.take(sup, alert, fired, o.t_sim);
        if let Some(a) = alert {
            return a;
        }
        w.advance();
    }
    panic!("no alert");
}

#[test]
fn nominal_following_raises_no_alert() {
    let mut sup = Supervisor::new(Config::default(), open_room()).unwrap();
    let mut w = World::new(Vec2::new(3.5, 6.0), Vec2::new(2.0, 6.0));
    let mut rec = Record::default();
    // Walk 50 s at speeds between 0.6 and 1.3 m/s, with a 2 s pause in the middle.
    for k in 0..2500 {
        let t = k as f64 * DT;
        let speed = if (20.0..22.0).contains(&t) {
            0.0
        } else {
            0.95 + 0.35 * (t * 0.3).sin()
        };
        w.human_v = Vec2::new(speed, 0.0);
        w.center_v = w.follow_velocity(1.5);
        let o = w.obs(None);
        let out = sup.step(&o).unwrap();
        assert_eq!(out.state, State::Following);
        assert_eq!(out.directive.id, 0);
        let (a, f) = (out.new_alert, out.fired);
        rec.take(&mut sup, a, f, t);
        w.advance();
    }
    assert!(rec.alerts.is_empty() && rec.fired.is_empty() && rec.transitions.is_empty());
    assert!(w.human.x > 45.0);
}

#[test]
fn stagnation_alerts_once_and_times_out_to_wait() {
    let cfg = Config::default();
    let mut sup = Supervisor::new(cfg.clone(), open_room()).unwrap();
    let mut w = World::new(Vec2::new(4.0, 6.0), Vec2::new(2.5, 6.0));
    let mut rec = Record::default();
    // Scenario B: stuck behind a dropped obstacle at a low cost.
    let a = run_until_alert(&mut sup, &mut w, 5.0, 5.0, &mut rec);
    assert_eq!(a.kind, TriggerKind::DProg);
    assert_eq!(a.message, "Alert: Planner Stagnation Detected");
    assert_eq!(a.episode, 1);
    assert_eq!(a.choices, OFFERED_CHOICES);
    assert!(a.t_sim > 8.0 && a.t_sim < 10.0, "alert at {}", a.t_sim);
    // Nobody answers; the person walks on, the formation stays stuck.
    let mut timeout_t = None;
    let t_alert = a.t_sim;
    w.advance();
    while w.t < t_alert + 15.0 {
        let o = w.obs(None);
        let out = sup.step(&o).unwrap();
        let (al, f, st) = (out.new_alert, out.fired, out.state);
        if matches!(out.directive.kind, DirectiveKind::Wait { .. }) && timeout_t.is_none() {
            timeout_t = Some(o.t_sim);
            // The rendezvous is the person's position on that step.
            assert_eq!(out.directive.kind, DirectiveKind::Wait { target: w.human });
            assert!(out.directive_changed);
            assert_eq!(out.directive.episode, 1);
        }
        if timeout_t.is_some() {
            assert_eq!(st, State::Executing(ChoiceKind::Wait));
        }
        rec.take(&mut sup, al, f, o.t_sim);
        w.advance();
    }
    let timeout_t = timeout_t.expect("timed out to wait");
    assert!((timeout_t - (t_alert + cfg.protocol.answer_timeout_s)).abs() <= DT + 1e-9);
    assert_eq!(rec.alerts.len(), 1, "one alert per episode");
    let causes: Vec<(State, State, Cause)> = rec
        .transitions
        .iter()
        .map(|t| (t.from, t.to, t.cause))
        .collect();
    assert_eq!(
        causes,
        vec![
            (
                State::Following,
                State::Alerted,
                Cause::Triggers(a.triggers)
            ),
            (State::Alerted, State::AwaitingChoice, Cause::AlertDelivered),
            (
                State::AwaitingChoice,
                State::Executing(ChoiceKind::Wait),
                Cause::AnswerTimeout
            ),
        ]
    );
    assert!((rec.transitions[0].t_sim - t_alert).abs() < 1e-9);
    assert!(rec.transitions.iter().all(|t| t.episode == 1));
}

#[test]
fn wait_rendezvous_resolves_and_a_new_episode_waits_for_the_cooldown() {
    let cfg = Config::default();
    let mut sup = Supervisor::new(cfg.clone(), open_room()).unwrap();
    let mut w = World::new(Vec2::new(4.0, 6.0), Vec2::new(2.5, 6.0));
    let mut rec = Record::default();
    let a = run_until_alert(&mut sup, &mut w, 5.0, 5.0, &mut rec);
    // The person reads the alert for 2 s (still walking), then chooses wait and stops.
    w.advance();
    let mut target: Option<Vec2> = None;
    let mut resolved_t = None;
    let mut last_id = sup.directive().id;
    while w.t < a.t_sim + 60.0 && resolved_t.is_none() {
        let choice = (target.is_none() && w.t >= a.t_sim + 2.0).then_some(Choice::Wait);
        if choice.is_some() {
            w.human_v = Vec2::zeros();
        }
        w.cost = 5.0;
        w.center_v = match target {
            // The planner's rendezvous term: drive to the target, stop at D_safe.
            Some(p) if (p - w.center).norm() > D_SAFE => (p - w.center).normalize() * 0.8,
            _ => Vec2::zeros(),
        };
        let o = w.obs(choice);
        let out = sup.step(&o).unwrap();
        if choice.is_some() {
            assert_eq!(out.state, State::Executing(ChoiceKind::Wait));
            assert_eq!(out.directive.kind, DirectiveKind::Wait { target: w.human });
            assert!(out.directive_changed);
            target = Some(w.human);
        } else if out.state == State::Following && target.is_some() {
            resolved_t = Some(o.t_sim);
            assert_eq!(out.directive.kind, DirectiveKind::Follow);
            assert!(out.directive_changed);
        } else {
            // Stable between changes: same id, not flagged as changed.
            assert_eq!(out.directive.id, last_id);
            assert!(!out.directive_changed);
        }
        last_id = out.directive.id;
        let (al, f) = (out.new_alert, out.fired);
        rec.take(&mut sup, al, f, o.t_sim);
        w.advance();
    }
    let resolved_t = resolved_t.expect("wait resolved");
    let last = rec.transitions.last().unwrap();
    assert_eq!(
        (last.from, last.to, last.cause),
        (
            State::Executing(ChoiceKind::Wait),
            State::Following,
            Cause::Rejoined
        )
    );
    assert!(last.t_sim > a.t_sim + 2.0 + cfg.protocol.resolve_hold_s);
    assert!((w.center - w.human).norm() <= cfg.protocol.rejoin_distance_m);

    // The person walks off again and the team is stuck again: a second
    // episode, not before the cooldown and a fresh window.
    w.human_v = Vec2::new(1.0, 0.0);
    let a2 = run_until_alert(&mut sup, &mut w, 0.0, 5.0, &mut rec);
    assert_eq!(a2.episode, 2);
    assert!(
        a2.t_sim - resolved_t >= cfg.protocol.cooldown_s,
        "second alert {} s after",
        a2.t_sim - resolved_t
    );
    assert_eq!(rec.alerts.len(), 2);
}

/// The protocol tests at the gap raise `D_cost` from the planner's own cost
/// (a spike when stuck, as the paper's baseline shows), without the
/// look-ahead `J_passage`, which has its own tests below.
fn gap_cfg() -> Config {
    let mut cfg = Config::default();
    cfg.d_cost.passage_weight = 0.0;
    cfg
}

/// The person walks towards the 1 m gap at y = 3 and through it; the
/// formation follows at `D_SAFE` and stops 1.3 m before the wall (as the
/// planner does) at `stop_t`, all with a low planner cost.
fn follow_to_the_gap(cfg: Config, stop_t: f64) -> (World, Vec<(f64, Vec2, TriggerKind)>) {
    let mut sup = Supervisor::new(cfg, gap_map(1.0, None)).unwrap();
    let mut w = World::new(Vec2::new(4.0, 3.0), Vec2::new(2.5, 3.0));
    w.human_v = Vec2::new(1.0, 0.0);
    let mut alerts = Vec::new();
    for _ in 0..1500 {
        w.center_v = if w.t >= stop_t {
            Vec2::zeros()
        } else {
            w.follow_velocity(1.2)
        };
        let o = w.obs(None);
        let out = sup.step(&o).unwrap();
        if let Some(a) = out.new_alert {
            alerts.push((w.t, w.center, a.kind));
        }
        w.advance();
    }
    (w, alerts)
}

#[test]
fn a_passage_narrower_than_the_formation_ahead_raises_d_cost_before_the_stop() {
    // Stopped at t = 6 s (x = 8.5), the planner's cost never high.
    let (_, alerts) = follow_to_the_gap(Config::default(), 6.0);
    let &(t, center, kind) = alerts.first().expect("an alert");
    assert_eq!(kind, TriggerKind::DCost);
    assert!(t < 6.0, "D_cost at {t} s, after the stop");
    assert!(center.x < 8.4, "team at {center:?}");
    // Without the look-ahead the same run is left to D_prog after the stop.
    let (_, alerts) = follow_to_the_gap(gap_cfg(), 6.0);
    let &(t, _, kind) = alerts.first().expect("an alert");
    assert_eq!(kind, TriggerKind::DProg);
    assert!(t > 6.0);
}

#[test]
fn a_team_standing_ahead_of_the_person_is_not_stagnating() {
    // After a lead the team waits 3 m ahead of the person on their path
    // while the person walks up to it (and past it).
    let mut sup = Supervisor::new(Config::default(), open_room()).unwrap();
    let mut w = World::new(Vec2::new(3.5, 6.0), Vec2::new(2.0, 6.0));
    w.human_v = Vec2::new(0.8, 0.0);
    let mut fired = Vec::new();
    for k in 0..1500 {
        if k < 500 {
            w.center_v = w.follow_velocity(1.2);
        } else if k == 500 {
            // The person's path so far ends at x = 11.5; the team jumps
            // ahead of it (as after leading round an obstacle) and stands.
            w.center = w.human + Vec2::new(3.0, 0.0);
            w.center_v = Vec2::zeros();
        }
        let o = w.obs(None);
        let out = sup.step(&o).unwrap();
        if let Some(a) = out.new_alert {
            fired.push((w.t, a.kind));
        }
        // Once the person is D_SAFE past the team, it follows again.
        if k > 500 && w.human.x > w.center.x + D_SAFE {
            w.center_v = w.follow_velocity(1.2);
        }
        w.advance();
    }
    assert!(
        !fired.iter().any(|&(_, k)| k == TriggerKind::DProg),
        "alerts {fired:?}"
    );
}

#[test]
fn a_box_dropped_on_the_path_is_no_passage_and_stays_with_d_prog() {
    // Scenario B: a box lands across the path between team and person.
    let mut room = open_room();
    room.obstacles.push(Shape::Box {
        center: Vec2::new(9.75, 6.0),
        half_extents: Vec2::new(0.3, 3.0),
        angle: 0.0,
    });
    let mut sup = Supervisor::new(Config::default(), open_room()).unwrap();
    let mut w = World::new(Vec2::new(3.5, 6.0), Vec2::new(2.0, 6.0));
    w.human_v = Vec2::new(0.8, 0.0);
    let mut first = None;
    for k in 0..2000 {
        if k == 437 {
            // t = 8.74 s: the person (x = 10.5) is past the box's far face
            // (10.05), the team (about 1.5 m behind) before it; the sim
            // reports the new box, and the team stops in front of it.
            sup.set_extra_obstacles(&room.obstacles);
            assert!(w.center.x < 9.2 && w.human.x > 10.1, "{w:?}");
        }
        w.center_v = if k >= 437 {
            Vec2::zeros()
        } else {
            w.follow_velocity(1.2)
        };
        let o = w.obs(None);
        let out = sup.step(&o).unwrap();
        if let (None, Some(a)) = (first, out.new_alert) {
            first = Some((w.t, a.kind));
        }
        w.advance();
    }
    let (t, kind) = first.expect("an alert");
    assert_eq!(kind, TriggerKind::DProg, "first alert at {t} s");
    assert!(t > 8.74);
}
/// Scenario A on the gap map: the person walks through a 1 m gap at y = 3,
/// the formation gets stuck before it with a high cost.
fn narrow_gap_alert(wide: Option<f64>) -> (Supervisor, World, Alert) {
    let mut sup = Supervisor::new(gap_cfg(), gap_map(1.0, wide)).unwrap();
    let mut w = World::new(Vec2::new(4.0, 3.0), Vec2::new(2.5, 3.0));
    let mut rec = Record::default();
    // Stuck at x = 8.5 (1.3 m before the wall) from t = 6 s.
    let a = run_until_alert(&mut sup, &mut w, 6.0, 300.0, &mut rec);
    assert_eq!(a.kind, TriggerKind::DCost);
    assert_eq!(a.message, "Warning: High-Effort Maneuver Ahead");
    assert!((w.center.x - 8.5).abs() < 0.1, "stuck at {:?}", w.center);
    assert!(w.human.x > 10.5, "person through the gap at {:?}", w.human);
    w.human_v = Vec2::zeros();
    w.advance();
    (sup, w, a)
}

#[test]
fn redirect_tracks_an_a_star_route_around_the_narrow_gap_to_the_goal() {
    let (mut sup, mut w, _) = narrow_gap_alert(Some(3.0));
    let goal = Vec2::new(15.0, 3.0);
    let o = w.obs(Some(Choice::Redirect { goal }));
    let out = sup.step(&o).unwrap();
    assert_eq!(out.state, State::Executing(ChoiceKind::Redirect));
    assert!(out.guide_path.is_none());
    let DirectiveKind::Track { path } = out.directive.kind else {
        panic!("expected Track, got {:?}", out.directive.kind)
    };
    let path = path.as_slice().to_vec();
    assert_eq!(path[0], w.center);
    assert_eq!(*path.last().unwrap(), goal);
    let cross = wall_crossings(&path);
    assert_eq!(cross.len(), 1);
    assert!(
        (cross[0] - 10.0).abs() < 1.0,
        "crossed the wall at y = {} (narrow gap at 3)",
        cross[0]
    );
    let id = out.directive.id;
    assert!(min_clearance(sup.router.map(), &path) >= 0.9 - 1e-9);
    // The planner tracks it; the episode ends at the goal.
    let mut done = None;
    w.cost = 5.0;
    let mut next = 0;
    for _ in 0..3000 {
        w.center_v = w.along(&path, &mut next, 0.8);
        w.advance();
        let o = w.obs(None);
        let out = sup.step(&o).unwrap();
        if out.state == State::Following {
            done = Some(o.t_sim);
            assert_eq!(out.directive.kind, DirectiveKind::Follow);
            assert_eq!(out.directive.id, id + 1);
            break;
        }
        assert_eq!(out.directive.id, id);
    }
    assert!(done.is_some());
    assert!((w.center - goal).norm() <= 0.5 + 1e-9);
    let last = sup.drain_log().last().unwrap();
    assert_eq!(last.cause, Cause::GoalReached);
}

#[test]
fn role_reversal_leads_beyond_the_person_and_publishes_the_guide_path() {
    let (mut sup, mut w, a) = narrow_gap_alert(Some(3.0));
    let person = w.human;
    let o = w.obs(Some(Choice::RoleReversal { goal: None }));
    let out = sup.step(&o).unwrap();
    assert_eq!(out.state, State::Executing(ChoiceKind::RoleReversal));
    let DirectiveKind::Lead { path } = out.directive.kind else {
        panic!("expected Lead, got {:?}", out.directive.kind)
    };
    assert_eq!(out.directive.episode, a.episode);
    let guide = out.guide_path.expect("guide path");
    assert_eq!(guide, path.as_slice());
    assert!(guide.len() <= MAX_WAYPOINTS);
    let end = *guide.last().unwrap();
    // Beyond the person along their heading (+x) by lead_ahead_m.
    assert!(
        (end - (person + Vec2::new(2.0, 0.0))).norm() < 1e-9,
        "end {end:?}, person {person:?}"
    );
    let cross = wall_crossings(guide);
    assert_eq!(cross.len(), 1);
    assert!((cross[0] - 10.0).abs() < 1.0);
    // The guide path stays published, unchanged, while leading.
    let id = out.directive.id;
    let guide = guide.to_vec();
    assert!(min_clearance(sup.router.map(), &guide) >= 0.9 - 1e-9);
    w.advance();
    let o = w.obs(None);
    let out = sup.step(&o).unwrap();
    assert_eq!(out.guide_path, Some(guide.as_slice()));
    assert_eq!(out.directive.id, id);
    assert!(!out.directive_changed);
    // The team leads along it; the episode ends at its end.
    w.cost = 5.0;
    let mut next = 0;
    let mut done = false;
    let mut refreshes = 0;
    for _ in 0..3000 {
        w.center_v = w.along(&guide, &mut next, 0.8);
        w.advance();
        let o = w.obs(None);
        let out = sup.step(&o).unwrap();
        if out.state == State::Following {
            assert_eq!(out.directive.kind, DirectiveKind::Follow);
            assert!(out.guide_path.is_none());
            done = true;
            break;
        }
        // Refreshed every second: the path driven (here along the route,
        // its corners cut where it turns 0.2 m early), then what is left
        // of the route.
        let g = out.guide_path.expect("guide path while leading");
        let k = out.guide_driven;
        assert!(guide.ends_with(&g[k..]), "t = {}: {g:?}", o.t_sim);
        for p in &g[..k] {
            let (_, d) = tandem_map::polyline_projection(&guide, *p);
            assert!(d < 0.2, "driven point {p:?} {d} m off the route");
        }
        refreshes += out.guide_changed as u32;
    }
    // The lead took over 10 s: a refresh each second.
    assert!(refreshes >= 10, "{refreshes} refreshes");
    assert!(done);
    assert!((w.center - *guide.last().unwrap()).norm() <= 0.5 + 1e-9);
    assert_eq!(sup.drain_log().last().unwrap().cause, Cause::GoalReached);
}

#[test]
fn a_choice_without_a_route_falls_back_to_wait() {
    // Only the 1 m gap: no route for the formation at all.
    let (mut sup, mut w, _) = narrow_gap_alert(None);
    let o = w.obs(Some(Choice::Redirect {
        goal: Vec2::new(15.0, 3.0),
    }));
    let out = sup.step(&o).unwrap();
    assert_eq!(out.state, State::Executing(ChoiceKind::Wait));
    assert_eq!(out.directive.kind, DirectiveKind::Wait { target: w.human });
    let last = sup.drain_log().last().unwrap();
    assert_eq!(
        last.cause,
        Cause::RouteFailed {
            choice: ChoiceKind::Redirect,
            error: RouteError::NoRoute
        }
    );
    // A second answer to the same alert (another wearable, say) is
    // ignored: the first answer wins, the wait goes on.
    w.advance();
    let o = w.obs(Some(Choice::RoleReversal { goal: None }));
    let ignored = sup.ignored_choices();
    let out = sup.step(&o).unwrap();
    assert_eq!(out.state, State::Executing(ChoiceKind::Wait));
    assert!(out.guide_path.is_none());
    assert_eq!(sup.ignored_choices(), ignored + 1);
    assert_eq!(sup.drain_log().count(), 0);
    assert!(sup.snapshot().answered);
}

#[test]
fn a_late_answer_replaces_the_timeout_default_and_is_the_only_one() {
    let (mut sup, mut w, _) = narrow_gap_alert(None);
    // No answer within the timeout: the default (wait) is executed.
    let timeout = gap_cfg().protocol.answer_timeout_s;
    let t0 = w.t;
    let mut out = sup.step(&w.obs(None)).unwrap();
    while w.t - t0 < timeout + 0.5 {
        w.advance();
        out = sup.step(&w.obs(None)).unwrap();
    }
    assert_eq!(out.state, State::Executing(ChoiceKind::Wait));
    assert!(!sup.snapshot().answered);
    assert!(sup.drain_log().any(|l| l.cause == Cause::AnswerTimeout));
    // The person answers late: their choice replaces the default...
    w.advance();
    let out = sup.step(&w.obs(Some(Choice::Wait))).unwrap();
    assert_eq!(out.state, State::Executing(ChoiceKind::Wait));
    assert!(sup.snapshot().answered);
    assert_eq!(
        sup.drain_log().last().unwrap().cause,
        Cause::Choice(ChoiceKind::Wait)
    );
    // ...and is the last one counted.
    w.advance();
    let ignored = sup.ignored_choices();
    sup.step(&w.obs(Some(Choice::Wait))).unwrap();
    assert_eq!(sup.ignored_choices(), ignored + 1);
}

#[test]
fn a_falling_behind_team_gets_a_high_effort_gap_alert() {
    // Scenario C: the person speeds up to 1.3 m/s; the team crawls at
    // 0.15 m/s (progress 0.45 m per 3 s window, above tau_p) at a low cost.
    let mut sup = Supervisor::new(Config::default(), open_room()).unwrap();
    let mut w = World::new(Vec2::new(4.0, 6.0), Vec2::new(2.5, 6.0));
    w.human_v = Vec2::new(1.3, 0.0);
    w.center_v = Vec2::new(0.15, 0.0);
    let mut alert = None;
    for _ in 0..2000 {
        let o = w.obs(None);
        let out = sup.step(&o).unwrap();
        if let Some(a) = out.new_alert {
            alert = Some(a);
            break;
        }
        w.advance();
    }
    let a = alert.expect("gap alert");
    assert_eq!(a.kind, TriggerKind::DGap);
    assert_eq!(a.triggers, TriggerSet::from_bits(4));
    assert_eq!(a.message, "Warning: High-Effort Maneuver Ahead");
}

/// The team at its top speed (0.8 m/s) behind a person at 1.3 m/s: with
/// the closing speed (default) the gap alert comes once the separation
/// passes `D_max`; judged on the formation's own velocity it never does.
fn full_speed_team_behind_a_faster_person(closing_speed: bool) -> Option<(f64, Alert, f64)> {
    let mut cfg = Config::default();
    cfg.d_gap.closing_speed = closing_speed;
    let mut sup = Supervisor::new(cfg, open_room()).unwrap();
    let mut w = World::new(Vec2::new(4.0, 6.0), Vec2::new(2.5, 6.0));
    w.human_v = Vec2::new(1.3, 0.0);
    w.center_v = Vec2::new(0.8, 0.0);
    for _ in 0..1500 {
        let o = w.obs(None);
        let out = sup.step(&o).unwrap();
        if let Some(a) = out.new_alert {
            return Some((w.t, a, (w.human - w.center).norm()));
        }
        w.advance();
    }
    None
}

#[test]
fn a_team_at_full_speed_behind_a_faster_person_gets_the_gap_alert() {
    let (t, a, sep) = full_speed_team_behind_a_faster_person(true).expect("gap alert");
    assert_eq!(a.kind, TriggerKind::DGap);
    // 1.5 m at the start, growing at 0.5 m/s: 4 m (D_max) at 5 s, then a
    // 2 s window and 0.8 s hold.
    assert!((7.0..9.5).contains(&t), "alert at {t} s");
    assert!(sep > 4.0, "separation {sep} m");
    assert!(
        full_speed_team_behind_a_faster_person(false).is_none(),
        "the formation's own speed (0.8 m/s) is above v_min"
    );
}

#[test]
fn planner_failures_count_as_high_effort() {
    let mut sup = Supervisor::new(Config::default(), open_room()).unwrap();
    let mut w = World::new(Vec2::new(4.0, 6.0), Vec2::new(2.5, 6.0));
    w.human_v = Vec2::new(1.0, 0.0);
    let mut alert = None;
    for k in 0..1000 {
        w.center_v = w.follow_velocity(1.2);
        w.failed = k >= 100;
        let o = w.obs(None);
        let out = sup.step(&o).unwrap();
        assert!(out.diagnostics.cost_median.is_none_or(f64::is_finite));
        if let Some(a) = out.new_alert {
            alert = Some(a);
            break;
        }
        w.advance();
    }
    let a = alert.expect("alert on failures");
    assert_eq!(a.kind, TriggerKind::DCost);
    assert!(
        a.t_sim > 2.0 + 1.5 && a.t_sim < 2.0 + 2.5,
        "alert at {}",
        a.t_sim
    );
}

#[test]
fn d_cost_can_judge_the_cost_without_its_tracking_part() {
    // A high total cost that is all tracking (the person walked away from a
    // stopped team): D_cost on the total fires, without tracking it does not.
    let run = |exclude: bool| {
        let mut cfg = Config::default();
        cfg.d_cost.exclude_tracking = exclude;
        let mut sup = Supervisor::new(cfg, open_room()).unwrap();
        let mut w = World::new(Vec2::new(4.0, 6.0), Vec2::new(2.5, 6.0));
        let mut fired = TriggerSet::EMPTY;
        for _ in 0..200 {
            let mut o = w.obs(None);
            o.planner_cost = 300.0;
            o.planner_cost_tracking = 295.0;
            let out = sup.step(&o).unwrap();
            fired.insert_all(out.fired);
            w.advance();
        }
        fired
    };
    assert!(run(false).contains(TriggerKind::DCost));
    assert!(!run(true).contains(TriggerKind::DCost));
}

#[test]
fn fallbacks_count_as_failures_only_when_configured() {
    let run = |count: bool| {
        let mut cfg = Config::default();
        cfg.d_cost.count_fallbacks = count;
        let mut sup = Supervisor::new(cfg, open_room()).unwrap();
        let mut w = World::new(Vec2::new(4.0, 6.0), Vec2::new(2.5, 6.0));
        let mut fired = TriggerSet::EMPTY;
        for _ in 0..200 {
            let mut o = w.obs(None);
            o.planner_fallback = true;
            fired.insert_all(sup.step(&o).unwrap().fired);
            w.advance();
        }
        fired
    };
    assert!(run(true).contains(TriggerKind::DCost));
    assert!(run(false).is_empty());
}

#[test]
fn bad_observations_are_rejected_without_changing_anything() {
    let mut sup = Supervisor::new(Config::default(), open_room()).unwrap();
    let mut w = World::new(Vec2::new(4.0, 6.0), Vec2::new(2.5, 6.0));
    w.t = 1.0;
    let good = w.obs(None);
    sup.step(&good).unwrap();
    let mut bad = good;
    bad.human.x = f64::NAN;
    assert_eq!(
        sup.step(&bad).unwrap_err(),
        SupervisorError::BadObservation("human")
    );
    let mut bad = good;
    bad.tracking_error = -1.0;
    assert_eq!(
        sup.step(&bad).unwrap_err(),
        SupervisorError::BadObservation("tracking_error")
    );
    let mut bad = good;
    bad.t_sim = 0.5;
    assert!(matches!(
        sup.step(&bad),
        Err(SupervisorError::TimeWentBackwards { .. })
    ));
    // A NaN cost is failure evidence, not an error; diagnostics stay finite.
    let mut nan_cost = good;
    nan_cost.t_sim = 1.02;
    nan_cost.planner_cost = f64::NAN;
    let out = sup.step(&nan_cost).unwrap();
    assert_eq!(out.diagnostics.cost_fraction, Some(0.5));
    assert!(out.diagnostics.cost_median.unwrap().is_finite());
    assert_eq!(sup.state(), State::Following);
    // A choice with no open episode is counted and ignored.
    let mut c = good;
    c.t_sim = 1.04;
    c.choice = Some(Choice::Wait);
    let out = sup.step(&c).unwrap();
    assert_eq!(out.state, State::Following);
    assert_eq!(sup.ignored_choices(), 1);
}

#[test]
fn the_transition_log_is_bounded() {
    let mut cfg = Config::default();
    cfg.protocol.log_capacity = 1;
    let mut sup = Supervisor::new(cfg, open_room()).unwrap();
    let mut w = World::new(Vec2::new(4.0, 6.0), Vec2::new(2.5, 6.0));
    let mut rec = Record::default();
    let a = run_until_alert(&mut sup, &mut w, 5.0, 5.0, &mut rec);
    assert_eq!(a.episode, 1);
    // Not drained from here on: alerted -> awaiting, awaiting -> executing(wait).
    for _ in 0..600 {
        w.advance();
        let o = w.obs(None);
        sup.step(&o).unwrap();
    }
    assert_eq!(sup.log_dropped(), 1);
    let kept: Vec<Cause> = sup.drain_log().map(|t| t.cause).collect();
    assert_eq!(kept, vec![Cause::AnswerTimeout]);
}

#[test]
fn the_shipped_config_file_is_the_default() {
    let text = include_str!("../config/supervisor.toml");
    let cfg: Config = toml::from_str(text).unwrap();
    assert_eq!(cfg, Config::default());
}

#[test]
fn config_reads_from_toml_and_rejects_bad_values() {
    let cfg: Config = toml::from_str(
        r#"
        max_rate_hz = 100.0
        [d_cost]
        tau_severe = 200.0
        [protocol]
        answer_timeout_s = 5.0
        "#,
    )
    .unwrap();
    assert_eq!(cfg.d_cost.tau_severe, 200.0);
    assert_eq!(cfg.d_cost.tau_sustained, 50.0);
    assert_eq!(cfg.protocol.answer_timeout_s, 5.0);
    cfg.validate().unwrap();
    Config::default().validate().unwrap();
    assert!(toml::from_str::<Config>("[d_cost]\ntau_sever = 1.0").is_err());
    let text = toml::to_string(&Config::default()).unwrap();
    assert_eq!(toml::from_str::<Config>(&text).unwrap(), Config::default());

    let mut bad = Config::default();
    bad.d_cost.p_sus = 1.5;
    assert!(matches!(
        bad.validate(),
        Err(ConfigError {
            key: "d_cost.p_sus",
            ..
        })
    ));
    let mut bad = Config::default();
    bad.d_cost.tau_sustained = 300.0;
    assert!(bad.validate().is_err());
    let mut bad = Config::default();
    bad.route.route_margin_m = 0.01;
    assert!(matches!(
        bad.validate(),
        Err(ConfigError {
            key: "route.route_margin_m",
            ..
        })
    ));
    let mut bad = Config::default();
    bad.route.lead_person_radius_m = -0.1;
    assert!(matches!(
        bad.validate(),
        Err(ConfigError {
            key: "route.lead_person_radius_m",
            ..
        })
    ));
    let mut bad = Config::default();
    bad.d_gap.d_max = f64::NAN;
    assert!(Supervisor::new(bad, open_room()).is_err());
    assert!(matches!(
        Supervisor::new(Config::default(), Map::open([0.0, 0.0], [-1.0, 1.0])),
        Err(SupervisorError::Map(_))
    ));
}

#[test]
fn a_stalled_execution_ends_the_episode_and_the_triggers_ask_again() {
    let cfg = Config::default();
    let (mut sup, mut w, a) = narrow_gap_alert(Some(3.0));
    let o = w.obs(Some(Choice::Redirect {
        goal: Vec2::new(15.0, 3.0),
    }));
    let chose_t = o.t_sim;
    assert_eq!(
        sup.step(&o).unwrap().state,
        State::Executing(ChoiceKind::Redirect)
    );
    // The planner never moves along the route (low cost, e.g. blocked).
    w.cost = 5.0;
    w.center_v = Vec2::zeros();
    let mut ended = None;
    let mut second = None;
    for _ in 0..2000 {
        w.advance();
        let o = w.obs(None);
        let out = sup.step(&o).unwrap();
        if out.state == State::Following && ended.is_none() {
            ended = Some(o.t_sim);
        }
        if let Some(al) = out.new_alert {
            second = Some(al);
            break;
        }
    }
    let ended = ended.expect("stall ended the episode");
    assert!(
        (ended - (chose_t + cfg.protocol.stall_window_s)).abs() < 0.1,
        "ended at {ended}"
    );
    let causes: Vec<Cause> = sup.drain_log().map(|t| t.cause).collect();
    assert!(causes.contains(&Cause::ExecutionStalled), "{causes:?}");
    // The person stands beyond the gap, the team is still stuck: a new episode.
    let second = second.expect("second alert");
    assert_eq!(second.episode, a.episode + 1);
    assert_eq!(second.kind, TriggerKind::DProg);
    assert!(second.t_sim - ended >= cfg.protocol.cooldown_s);
}

/// Counts this thread's heap allocations, to show that `step` allocates
/// nothing while following, alerting, waiting and resolving.
mod allocations {
    pub use tandem_testkit::alloc::count;

    #[global_allocator]
    static GLOBAL: tandem_testkit::alloc::Counting = tandem_testkit::alloc::Counting;
}

#[test]
fn step_allocates_nothing_outside_route_planning() {
    let mut sup = Supervisor::new(Config::default(), open_room()).unwrap();
    let mut w = World::new(Vec2::new(4.0, 6.0), Vec2::new(2.5, 6.0));
    w.human_v = Vec2::new(1.0, 0.0);
    let mut allocs = 0;
    let mut states = std::collections::HashSet::new();
    let mut t_alert = None;
    let mut rejoined = false;
    for _ in 0..3000 {
        // Follow, get stuck at 5 s, nobody answers (timeout -> wait), the
        // person stops 2 s after the alert, the team comes and rejoins; then
        // the person walks off and the team is stuck again.
        let stop = !rejoined && t_alert.is_some_and(|ta: f64| w.t >= ta + 2.0);
        if stop {
            w.human_v = Vec2::zeros();
            w.center_v = if (w.human - w.center).norm() > D_SAFE {
                (w.human - w.center).normalize() * 0.8
            } else {
                Vec2::zeros()
            };
        } else if w.t >= 5.0 {
            w.human_v = Vec2::new(1.0, 0.0);
            w.center_v = Vec2::zeros();
        } else {
            w.center_v = w.follow_velocity(1.2);
        }
        let o = w.obs(None);
        let before = allocations::count();
        let out = sup.step(&o).unwrap();
        let (state, alert) = (out.state, out.new_alert);
        let n_rejoined = sup
            .drain_log()
            .filter(|t| t.cause == Cause::Rejoined)
            .count();
        allocs += allocations::count() - before;
        rejoined |= n_rejoined > 0;
        states.insert(state.code());
        if let Some(a) = alert {
            t_alert = Some(a.t_sim);
        }
        w.advance();
    }
    assert!(rejoined);
    // The counter sees allocations on this thread.
    let before = allocations::count();
    let v = std::hint::black_box(vec![1u8; 16]);
    assert!(allocations::count() > before && v.len() == 16);
    // Every state but the routed modes was visited, including the way back.
    assert!(
        states.is_superset(&[0, 1, 2, 3].into_iter().collect()),
        "{states:?}"
    );
    assert_eq!(
        sup.episodes(),
        2,
        "stuck again after the rejoin: a second episode"
    );
    assert_eq!(allocs, 0);
}

/// Steps `a` and `b` on the same observations and asserts that they say the
/// same thing every step; `drive` moves the world under `a`'s directive.
/// Returns the steps run and the transitions both logged.
fn in_lockstep(
    a: &mut Supervisor,
    b: &mut Supervisor,
    w: &mut World,
    steps: usize,
    choice_at: impl FnMut(&World) -> Option<Choice>,
    drive: impl FnMut(&mut World, &Directive),
) -> (Vec<Transition>, Vec<Transition>, Vec<Alert>) {
    in_lockstep_until(a, b, w, steps, choice_at, drive, false)
}

/// As [`in_lockstep`]; with `until_episode_ends`, stops after the step on
/// which `a` returned to `Following`: from there on the triggers judge the
/// person's path, which a replacement rebuilds from what it sees after the
/// handover (shorter than the original's), so they may differ.
fn in_lockstep_until(
    a: &mut Supervisor,
    b: &mut Supervisor,
    w: &mut World,
    steps: usize,
    mut choice_at: impl FnMut(&World) -> Option<Choice>,
    mut drive: impl FnMut(&mut World, &Directive),
    until_episode_ends: bool,
) -> (Vec<Transition>, Vec<Transition>, Vec<Alert>) {
    let (mut la, mut lb, mut alerts) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..steps {
        let d = *a.directive();
        drive(w, &d);
        w.advance();
        let o = w.obs(choice_at(w));
        let oa = a.step(&o).unwrap();
        let (sa, da, ca, aa, ga) = (
            oa.state,
            *oa.directive,
            oa.directive_changed,
            oa.new_alert,
            oa.guide_path.map(|g| g.to_vec()),
        );
        let ob = b.step(&o).unwrap();
        assert_eq!(ob.state, sa, "state at t = {}", o.t_sim);
        assert_eq!(*ob.directive, da, "directive at t = {}", o.t_sim);
        assert_eq!(ob.directive_changed, ca, "t = {}", o.t_sim);
        assert_eq!(ob.new_alert, aa, "alert at t = {}", o.t_sim);
        // A replacement's guide starts its driven path where it took over;
        // the route ahead in both is the end of the same directive path.
        assert_eq!(ob.guide_path.is_some(), ga.is_some(), "t = {}", o.t_sim);
        if let (Some(g), DirectiveKind::Lead { path }) = (ob.guide_path, &da.kind) {
            assert!(
                path.as_slice().ends_with(&g[ob.guide_driven..]),
                "t = {}",
                o.t_sim
            );
        }
        alerts.extend(aa);
        la.extend(a.drain_log());
        lb.extend(b.drain_log());
        assert_eq!(a.snapshot(), b.snapshot(), "t = {}", o.t_sim);
        if until_episode_ends && sa == State::Following {
            break;
        }
    }
    (la, lb, alerts)
}

/// The planner's rendezvous for `Wait`, the route for `Track`/`Lead`, and
/// a team stuck in place while following (so the triggers ask again).
fn drive_protocol(w: &mut World, d: &Directive, next: &mut usize) {
    w.cost = 5.0;
    w.center_v = match &d.kind {
        DirectiveKind::Wait { target } if (*target - w.center).norm() > D_SAFE => {
            (*target - w.center).normalize() * 0.8
        }
        DirectiveKind::Track { path } | DirectiveKind::Lead { path } => {
            w.along(path.as_slice(), next, 0.8)
        }
        _ => Vec2::zeros(),
    };
    if d.path().is_none() {
        *next = 0;
    }
}

/// The person waits 2 s after the alert; `a` is mid-wait with the team
/// still far from the person.
fn mid_wait() -> (Supervisor, World, Alert) {
    let mut a = Supervisor::new(Config::default(), open_room()).unwrap();
    let mut w = World::new(Vec2::new(4.0, 6.0), Vec2::new(2.5, 6.0));
    let mut rec = Record::default();
    let alert = run_until_alert(&mut a, &mut w, 5.0, 5.0, &mut rec);
    let mut next = 0;
    while w.t < alert.t_sim + 3.0 {
        let d = *a.directive();
        drive_protocol(&mut w, &d, &mut next);
        w.advance();
        let choice = (a.state() == State::AwaitingChoice && w.t >= alert.t_sim + 2.0)
            .then_some(Choice::Wait);
        if choice.is_some() {
            w.human_v = Vec2::zeros();
        }
        a.step(&w.obs(choice)).unwrap();
    }
    a.drain_log().for_each(drop);
    assert_eq!(a.state(), State::Executing(ChoiceKind::Wait));
    assert!((w.human - w.center).norm() > Config::default().protocol.rejoin_distance_m + 1.0);
    (a, w, alert)
}

#[test]
fn a_fresh_supervisor_adopting_a_snapshot_mid_wait_continues_the_episode() {
    let cfg = Config::default();
    let (mut a, mut w, alert) = mid_wait();
    let snap = a.snapshot();
    assert_eq!(snap.state, State::Executing(ChoiceKind::Wait));
    assert_eq!(snap.episode, 1);
    assert_eq!(snap.alert_triggers, alert.triggers);
    assert!((snap.since - (alert.t_sim + 2.0)).abs() <= DT + 1e-9);
    assert_eq!(snap.hold_since, None);
    // The replacement: same config and map, nothing seen yet.
    let mut b = Supervisor::new(cfg.clone(), open_room()).unwrap();
    assert!(b.adopt(&snap).unwrap());
    assert_eq!(b.snapshot(), snap);
    assert_eq!(b.episodes(), 1);
    assert_eq!(b.alert().map(|a| a.episode), Some(1));
    let log: Vec<Transition> = b.drain_log().collect();
    assert_eq!(log.len(), 1);
    assert_eq!(
        (log[0].from, log[0].to, log[0].cause),
        (
            State::Following,
            State::Executing(ChoiceKind::Wait),
            Cause::Adopted
        )
    );
    // Adopting the same state again changes nothing.
    assert!(!b.adopt(&snap).unwrap());
    assert_eq!(b.drain_log().count(), 0);

    // From here on both see the same: the wait goes on (same directive and
    // id), the team rejoins, then the person walks off while the team is
    // stuck: the next alert is episode 2 on both, after the cooldown.
    let mut next = 0;
    let walk_off = std::cell::Cell::new(None::<f64>);
    let (la, lb, alerts) = in_lockstep(
        &mut a,
        &mut b,
        &mut w,
        3000,
        |_| None,
        |w, d| {
            drive_protocol(w, d, &mut next);
            if d.kind == DirectiveKind::Follow && walk_off.get().is_none() {
                walk_off.set(Some(w.t));
            }
            if walk_off.get().is_some() {
                w.human_v = Vec2::new(1.0, 0.0);
            }
        },
    );
    assert_eq!(la, lb);
    let rejoined: Vec<&Transition> = la.iter().filter(|t| t.cause == Cause::Rejoined).collect();
    assert_eq!(rejoined.len(), 1, "{la:?}");
    assert_eq!(rejoined[0].episode, 1);
    assert!(!alerts.is_empty(), "no second episode: {la:?}");
    assert_eq!(alerts[0].episode, 2, "the episode number continues");
    assert!(alerts[0].t_sim - rejoined[0].t_sim >= cfg.protocol.cooldown_s);
}

#[test]
fn a_shadow_mirroring_the_active_supervisor_takes_over_during_the_rejoin_hold() {
    let cfg = Config::default();
    let (mut a, mut w, _) = mid_wait();
    let mut next = 0;
    // Drive on until the rejoin hold runs (the team within the distance).
    while a.snapshot().hold_since.is_none() {
        let d = *a.directive();
        drive_protocol(&mut w, &d, &mut next);
        w.advance();
        a.step(&w.obs(None)).unwrap();
        assert_eq!(a.state(), State::Executing(ChoiceKind::Wait));
    }
    a.drain_log().for_each(drop);
    // The replacement starts now in shadow mode: each cycle it reads the
    // snapshot the active one published on the previous cycle, adopts it,
    // then steps itself on the same input. 25 cycles, then takeover.
    let mut b = Supervisor::new(cfg.clone(), open_room()).unwrap();
    let mut published = a.snapshot();
    for k in 0..25 {
        let d = *a.directive();
        drive_protocol(&mut w, &d, &mut next);
        w.advance();
        let o = w.obs(None);
        let changed = b.adopt(&published).unwrap();
        // Only the first adoption changes anything: from then on the shadow
        // computes what the active one does.
        assert_eq!(changed, k == 0, "cycle {k}");
        a.step(&o).unwrap();
        b.step(&o).unwrap();
        published = a.snapshot();
        assert_eq!(b.snapshot(), published, "cycle {k}");
    }
    assert_eq!(
        a.state(),
        State::Executing(ChoiceKind::Wait),
        "resolved too early for the test"
    );
    let adopted: Vec<Cause> = b.drain_log().map(|t| t.cause).collect();
    assert_eq!(adopted, vec![Cause::Adopted]);
    let hold = a.snapshot().hold_since.unwrap();
    // Takeover: both end the wait on the same step (the hold carried over).
    let (la, lb, _) = in_lockstep(
        &mut a,
        &mut b,
        &mut w,
        200,
        |_| None,
        |w, d| drive_protocol(w, d, &mut next),
    );
    assert_eq!(la, lb);
    let end = la
        .iter()
        .find(|t| t.cause == Cause::Rejoined)
        .expect("rejoined");
    assert!((end.t_sim - hold - cfg.protocol.resolve_hold_s).abs() <= DT + 1e-9);
}

#[test]
fn an_adopted_role_reversal_keeps_its_route_and_guide_path() {
    let (mut a, mut w, alert) = narrow_gap_alert(Some(3.0));
    let out = a
        .step(&w.obs(Some(Choice::RoleReversal { goal: None })))
        .unwrap();
    let (id, guide) = (out.directive.id, out.guide_path.unwrap().to_vec());
    let mut next = 0;
    for _ in 0..100 {
        let d = *a.directive();
        drive_protocol(&mut w, &d, &mut next);
        w.advance();
        a.step(&w.obs(None)).unwrap();
    }
    let snap = a.snapshot();
    assert_eq!(snap.state, State::Executing(ChoiceKind::RoleReversal));
    assert_eq!(snap.directive.id, id);
    let mut b = Supervisor::new(gap_cfg(), gap_map(1.0, Some(3.0))).unwrap();
    assert!(b.adopt(&snap).unwrap());
    assert_eq!(b.directive().path(), Some(guide.as_slice()));
    a.drain_log().for_each(drop);
    b.drain_log().for_each(drop);
    let (la, lb, alerts) = in_lockstep_until(
        &mut a,
        &mut b,
        &mut w,
        1500,
        |_| None,
        |w, d| drive_protocol(w, d, &mut next),
        true,
    );
    assert_eq!(la, lb);
    assert_eq!(
        la.first().map(|t| t.cause),
        Some(Cause::GoalReached),
        "{la:?}"
    );
    assert_eq!(la[0].episode, alert.episode);
    assert!(alerts.iter().all(|x| x.episode > alert.episode));
}

#[test]
fn an_adopted_alert_times_out_to_wait_on_the_original_schedule() {
    let cfg = Config::default();
    let mut a = Supervisor::new(cfg.clone(), open_room()).unwrap();
    let mut w = World::new(Vec2::new(4.0, 6.0), Vec2::new(2.5, 6.0));
    let alert = run_until_alert(&mut a, &mut w, 5.0, 5.0, &mut Record::default());
    for _ in 0..100 {
        w.advance();
        a.step(&w.obs(None)).unwrap();
    }
    let snap = a.snapshot();
    assert_eq!(snap.state, State::AwaitingChoice);
    assert_eq!(snap.since, alert.t_sim);
    let mut b = Supervisor::new(cfg.clone(), open_room()).unwrap();
    b.adopt(&snap).unwrap();
    assert_eq!(b.alert(), Some(&alert));
    assert_eq!(b.episodes(), 1);
    a.drain_log().for_each(drop);
    b.drain_log().for_each(drop);
    let mut next = 0;
    let (la, _, _) = in_lockstep(
        &mut a,
        &mut b,
        &mut w,
        500,
        |_| None,
        |w, d| drive_protocol(w, d, &mut next),
    );
    assert_eq!(la[0].cause, Cause::AnswerTimeout);
    assert!((la[0].t_sim - alert.t_sim - cfg.protocol.answer_timeout_s).abs() <= DT + 1e-9);
}

#[test]
fn inconsistent_snapshots_are_refused_without_changing_anything() {
    let (a, _, _) = mid_wait();
    let good = a.snapshot();
    let mut b = Supervisor::new(Config::default(), open_room()).unwrap();
    let before = b.snapshot();
    let mut bad = Vec::new();
    let mut s = good;
    s.since = f64::NAN;
    bad.push(s);
    let mut s = good;
    s.since = f64::NEG_INFINITY;
    bad.push(s);
    let mut s = good;
    s.hold_since = Some(f64::INFINITY);
    bad.push(s);
    let mut s = good;
    s.directive.kind = DirectiveKind::Follow;
    bad.push(s);
    let mut s = good;
    s.directive.kind = DirectiveKind::Wait {
        target: Vec2::new(f64::NAN, 0.0),
    };
    bad.push(s);
    let mut s = good;
    s.episode = 0;
    bad.push(s);
    let mut s = good;
    s.directive.episode = 0;
    bad.push(s);
    let mut s = good;
    s.alert_triggers = TriggerSet::EMPTY;
    bad.push(s);
    let mut s = good;
    s.state = State::Following;
    s.hold_since = Some(1.0);
    s.directive.kind = DirectiveKind::Follow;
    bad.push(s);
    let mut s = good;
    s.state = State::Executing(ChoiceKind::Redirect);
    s.directive.kind = DirectiveKind::Track {
        path: Waypoints::from_route(&[]),
    };
    bad.push(s);
    for s in &bad {
        assert!(
            matches!(b.adopt(s), Err(SupervisorError::BadSnapshot(_))),
            "{s:?}"
        );
        assert_eq!(b.snapshot(), before);
        assert_eq!(b.drain_log().count(), 0);
    }
    assert!(b.adopt(&good).unwrap());
}

/// Start-up: the person stands for 2 s (their estimate jittering by
/// σ = 0.1 m, their estimated speed by 0.05 m/s), then walks off at
/// 0.7 m/s; the team, 2 m behind, sets off 1.5 s later. No seed may raise
/// an alert (the jitter once made a breadcrumb point the path's first
/// segment sideways, and a team behind it showed no progress: D_prog at
/// 5 s in nominal).
#[test]
fn a_standing_then_walking_person_with_a_jittery_estimate_raises_no_alert() {
    for seed in 0..20 {
        let mut sup = Supervisor::new(Config::default(), open_room()).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let noise = Normal::new(0.0, 0.1).unwrap();
        let (mut human, mut center) = (Vec2::new(4.0, 6.0), Vec2::new(2.0, 6.0));
        let v_noise = Normal::new(0.0, 0.05).unwrap();
        for k in 0..750 {
            let t = k as f64 * DT;
            let v_h = if t >= 2.0 {
                Vec2::new(0.7, 0.0)
            } else {
                Vec2::zeros()
            };
            let v_c = if t >= 3.5 {
                Vec2::new(0.7, 0.0)
            } else {
                Vec2::zeros()
            };
            human += v_h * DT;
            center += v_c * DT;
            let seen = human + Vec2::new(noise.sample(&mut rng), noise.sample(&mut rng));
            let o = Observation {
                t_sim: t,
                human: seen,
                human_velocity: v_h + Vec2::new(v_noise.sample(&mut rng), v_noise.sample(&mut rng)),
                human_status_ok: true,
                formation_center: center,
                formation_velocity: v_c,
                bar: bar_across(center, Vec2::new(1.0, 0.0)),
                planner_cost: 5.0,
                planner_cost_tracking: 0.0,
                planner_failed: false,
                planner_fallback: false,
                tracking_error: 0.1,
                choice: None,
            };
            let out = sup.step(&o).unwrap();
            assert!(
                out.new_alert.is_none(),
                "seed {seed}: alert {:?} at {t} s",
                out.new_alert
            );
        }
    }
}

/// The give-way rules switched off: nobody comes, nobody is near.
fn without_give_way() -> Config {
    let mut cfg = Config::default();
    cfg.give_way.v_approach = 1.0e9;
    cfg.give_way.near_m = 0.0;
    cfg.give_way.r_total_m = 0.0;
    cfg.give_way.horizon_s = 0.0;
    cfg
}

/// The person walks 10 s ahead of the team, turns, walks back through the
/// team's position at 1.0 m/s and on the other way. The team gives way
/// (backs off and steps aside at a high cost while the person comes or
/// is within 1.3 m, its solves failing within 0.9 m), stands 1.5 s to turn its bar once the
/// person has passed, and follows them back; `stop_at`: the person stops
/// then, 1.5 m beyond the team, and the team stands. Returns the alerts
/// and the minimum separation.
fn person_walks_back_through_the_team(cfg: Config, stop_at: Option<f64>) -> (Vec<Alert>, f64) {
    let mut sup = Supervisor::new(cfg, open_room()).unwrap();
    let mut w = World::new(Vec2::new(3.5, 6.0), Vec2::new(2.0, 6.0));
    let mut alerts = Vec::new();
    let mut passed_at: Option<f64> = None;
    let mut min_sep = f64::INFINITY;
    for _ in 0..2500 {
        let t = w.t;
        let rel = w.human - w.center;
        min_sep = min_sep.min(rel.norm());
        let stopped = stop_at.is_some_and(|s| t >= s);
        w.human_v = if t < 10.0 {
            Vec2::new(0.7, 0.0)
        } else if stopped {
            Vec2::zeros()
        } else {
            Vec2::new(-1.0, 0.0)
        };
        if t >= 10.0 && rel.x < -0.5 && passed_at.is_none() {
            passed_at = Some(t);
        }
        w.center_v = match passed_at {
            _ if t < 10.0 => w.follow_velocity(1.2),
            None if rel.norm() < 3.0 => Vec2::new(-0.4, -0.4),
            None => Vec2::zeros(),
            Some(_) if stopped => Vec2::zeros(),
            Some(p) if t - p < 1.5 => Vec2::zeros(),
            Some(_) => w.follow_velocity(1.2),
        };
        // The planner's cost is high while the person comes (its risk term
        // sees the forecast reach the team) and while they are inside
        // R_total = 1 m of the footprint (1.3 m from the centre).
        let giving_way = t >= 10.0 && passed_at.is_none_or(|p| t - p < 1.5);
        let coming = w.human_v.x < 0.0 && rel.x > 0.0;
        w.cost = if giving_way && (coming || rel.norm() < 1.3) {
            250.0
        } else {
            5.0
        };
        w.failed = giving_way && rel.norm() < 0.9;
        let o = w.obs(None);
        let out = sup.step(&o).unwrap();
        if let Some(a) = out.new_alert {
            alerts.push(a);
        }
        // The choice never comes: an alert times out to a Wait, which the
        // team "executes" by going on as above.
        w.advance();
    }
    (alerts, min_sep)
}

#[test]
fn a_person_walking_back_through_the_team_raises_nothing() {
    let (alerts, min_sep) = person_walks_back_through_the_team(Config::default(), None);
    assert!(min_sep < 1.0, "the person came within {min_sep} m");
    assert!(alerts.is_empty(), "{alerts:?}");
    // The same walk without the give-way rules: the planner's cost while
    // giving way (D_cost), and the team turning to follow, read as
    // failures of the team.
    let (alerts, _) = person_walks_back_through_the_team(without_give_way(), None);
    assert!(!alerts.is_empty());
    assert!(
        alerts[0].t_sim > 10.0 && alerts[0].t_sim < 20.0,
        "{alerts:?}"
    );
}

#[test]
fn a_person_who_walked_back_and_stands_near_the_team_raises_nothing() {
    // 11.5 s: the person stops 1 m in front of the team, which backs off
    // to 3 m and stands (the person came, and has not walked away since).
    // 13.5 s: they stop 1.7 m past it, the team standing to turn (near it,
    // not walking away). Either way the tracking error is 1.5-3 m (the
    // reference is 1.5 m behind the person along x), so C_task holds
    // unless the person's coming or nearness counts.
    for stop in [11.5, 13.5] {
        let (alerts, _) = person_walks_back_through_the_team(Config::default(), Some(stop));
        assert!(alerts.is_empty(), "stop at {stop} s: {alerts:?}");
        let mut cfg = without_give_way();
        cfg.d_cost.tau_severe = 1.0e9;
        cfg.d_cost.tau_sustained = 1.0e9;
        let (alerts, _) = person_walks_back_through_the_team(cfg, Some(stop));
        assert!(
            alerts.iter().any(|a| a.kind == TriggerKind::DProg),
            "stop at {stop} s: {alerts:?}"
        );
    }
}

#[test]
fn no_gap_while_the_person_walks_towards_the_team() {
    // The team 6 m from the person backs off at 0.9 m/s as they walk at it
    // at 1.0 m/s: the separation stays above D_max and closes at only
    // 0.1 m/s, under v_min, but the person is closing it.
    let run = |cfg: Config| {
        let mut sup = Supervisor::new(cfg, open_room()).unwrap();
        let mut w = World::new(Vec2::new(30.0, 6.0), Vec2::new(24.0, 6.0));
        w.human_v = Vec2::new(-1.0, 0.0);
        w.center_v = Vec2::new(-0.9, 0.0);
        let mut alerts = Vec::new();
        for _ in 0..500 {
            let o = w.obs(None);
            if let Some(a) = sup.step(&o).unwrap().new_alert {
                alerts.push(a.kind);
            }
            w.advance();
        }
        alerts
    };
    assert!(run(Config::default()).is_empty());
    let mut cfg = Config::default();
    cfg.give_way.v_approach = 1.0e9;
    assert_eq!(run(cfg), vec![TriggerKind::DGap]);
}

/// The team follows the person (0.8 m/s) 3.5 m behind; at 8 s a box lands
/// across the path 1.45 m in front of the team, which stops. The gap
/// passes D_max 0.6 s later, so D_gap's window fills before D_prog's.
fn box_drops_in_front_of_a_lagging_team(cfg: Config) -> (f64, Alert) {
    let mut sup = Supervisor::new(cfg, open_room()).unwrap();
    let mut w = World::new(Vec2::new(5.5, 6.0), Vec2::new(2.0, 6.0));
    w.human_v = Vec2::new(0.8, 0.0);
    w.center_v = w.human_v;
    let drop_k = 400;
    for k in 0..1500 {
        if k == drop_k {
            assert!((w.center.x - 8.4).abs() < 0.05, "{w:?}");
            sup.set_extra_obstacles(&[Shape::Box {
                center: Vec2::new(10.15, 6.0),
                half_extents: Vec2::new(0.3, 3.0),
                angle: 0.0,
            }]);
            w.center_v = Vec2::zeros();
        }
        let o = w.obs(None);
        if let Some(a) = sup.step(&o).unwrap().new_alert {
            return (w.t - drop_k as f64 * DT, a);
        }
        w.advance();
    }
    panic!("no alert");
}

#[test]
fn a_team_blocked_by_a_box_raises_d_prog_not_d_gap() {
    let (after, a) = box_drops_in_front_of_a_lagging_team(Config::default());
    assert_eq!(a.kind, TriggerKind::DProg, "{a:?} {after} s after the drop");
    assert_eq!(a.message, MSG_STAGNATION);
    // D_prog's own timing: a 3 s window, progress under tau_p 2.6 s after
    // the stop, then the 1.5 s hold.
    assert!((3.8..4.6).contains(&after), "{after} s");
    // Each rule alone keeps D_gap back: the box within blocked_look_m...
    let mut cfg = Config::default();
    cfg.d_gap.defer_to_d_prog = false;
    assert_eq!(
        box_drops_in_front_of_a_lagging_team(cfg).1.kind,
        TriggerKind::DProg
    );
    // ...and D_prog's condition holding.
    let mut cfg = Config::default();
    cfg.d_gap.blocked_look_m = 0.0;
    assert_eq!(
        box_drops_in_front_of_a_lagging_team(cfg.clone()).1.kind,
        TriggerKind::DProg
    );
    // Without both, the gap alert comes first (the soak's confusion).
    cfg.d_gap.defer_to_d_prog = false;
    let (after, a) = box_drops_in_front_of_a_lagging_team(cfg);
    assert_eq!(a.kind, TriggerKind::DGap, "{a:?}");
    assert!(after < 3.8, "{after} s");
}

#[test]
fn a_jumping_estimate_does_not_make_the_person_come() {
    // The person walks on ahead; for 0.1 s in every second the estimate's
    // velocity points back at the team (a jump of the estimate).
    let run = |cfg: Config| {
        let mut sup = Supervisor::new(cfg, open_room()).unwrap();
        let mut w = World::new(Vec2::new(3.5, 6.0), Vec2::new(2.0, 6.0));
        let mut came = false;
        for k in 0..1000 {
            let jump = k % 50 < 5;
            w.human_v = if jump {
                Vec2::new(-2.0, 0.0)
            } else {
                Vec2::new(0.7, 0.0)
            };
            w.center_v = Vec2::new(0.7, 0.0);
            let o = w.obs(None);
            came |= sup.step(&o).unwrap().diagnostics.person_came;
            w.human_v = Vec2::new(0.7, 0.0);
            w.advance();
        }
        came
    };
    assert!(!run(Config::default()));
    let mut cfg = Config::default();
    cfg.give_way.approach_hold_s = 0.0;
    assert!(run(cfg));
}
