//! What the person's wearable knows, as plain data: the open alert, the
//! first answer to it (sent here, by another wearable or by the scripted
//! person), the team's state, the guide path and, for the web page's map,
//! the robots, the person's estimate and the obstacles the robots sense.
//! `ports` feeds it the run's samples; both faces of the wearable (the
//! terminal and the web page) show it and ask it to `check` a choice
//! before it goes out. No IPC, no clock, no printing.
//!
//! The alert is open from its `Alert` until a `Directive` of its episode
//! (or a later one) says the team follows again; a directive of an older
//! episode still in the buffer never closes it. Several wearables may
//! answer: the answer with the earliest send stamp counts (the supervisor
//! takes the first), and a wearable that sees another's answer shows it
//! and takes no more choices for that alert.

use serde::{Deserialize, Serialize};
use tandem_map::{Map, Shape};
use tandem_pipeline as wire;
use tandem_pipeline::{StageId, SupervisorState};
use tandem_supervisor::hmi;
use tandem_supervisor::{Choice, ChoiceKind, TriggerKind, TriggerSet, Vec2, OFFERED_CHOICES};

/// Who answered the open alert.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    /// This wearable (this process, from any of its terminals or tabs).
    ThisWearable,
    /// Another wearable joined to the run.
    OtherWearable,
    /// The sim-driver's scripted person.
    ScriptedPerson,
}

/// An answer to the open alert.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Answer {
    pub alert_id: u64,
    pub choice: Choice,
    pub source: Source,
    /// `Header::t_origin_ns` of the `HumanChoice` (the machine's monotonic
    /// clock, shared by every process): the earliest answer counts.
    pub sent_ns: u64,
}

impl Answer {
    /// What the wearable shows once the alert is answered.
    pub fn text(&self) -> String {
        match self.source {
            Source::ThisWearable => hmi::format_choice_sent(&self.choice),
            Source::OtherWearable => {
                format!("Answered: {} (from another wearable).", said(&self.choice))
            }
            Source::ScriptedPerson => {
                format!("Answered: {} (by the scripted person).", said(&self.choice))
            }
        }
    }
}

/// A choice in a few words: `wait`, `redirect to (26.0, 8.0)`.
fn said(c: &Choice) -> String {
    match c {
        Choice::Wait => "wait".into(),
        Choice::Redirect { goal } => format!("redirect to ({:.1}, {:.1})", goal.x, goal.y),
        Choice::RoleReversal { goal: None } => "role reversal".into(),
        Choice::RoleReversal { goal: Some(g) } => {
            format!("role reversal to ({:.1}, {:.1})", g.x, g.y)
        }
    }
}

/// The alert the person is asked to answer.
#[derive(Clone, Debug, PartialEq)]
pub struct OpenAlert {
    /// The episode (`Alert::id`, the `HumanChoice::alert_id` to answer with).
    pub id: u64,
    pub t_sim: f64,
    /// The supervisor's trigger; `None` for a split run's link notices
    /// (the bridge's `TRIGGER_LINK_LOST` and `TRIGGER_LINK_BACK`), which
    /// offer no choice.
    pub kind: Option<TriggerKind>,
    /// A "link back" notice: the next directive after it ends it.
    pub link_back: bool,
    pub text: String,
    pub offered: Vec<ChoiceKind>,
}

/// A choice as the web page posts it: `{"alert_id": 1, "choice":
/// "redirect", "goal": [26.0, 8.0]}`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct ChoiceRequest {
    pub alert_id: u64,
    pub choice: ChoiceName,
    /// Metres; a redirect needs it, the other choices ignore it.
    #[serde(default)]
    pub goal: Option<[f64; 2]>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ChoiceName {
    Wait,
    Redirect,
    RoleReversal,
}

impl ChoiceRequest {
    /// The choice asked for (the supervisor routes a role reversal on its
    /// own, so a goal given with one is dropped, as on the terminal).
    pub fn choice(&self) -> Result<Choice, ChoiceError> {
        Ok(match self.choice {
            ChoiceName::Wait => Choice::Wait,
            ChoiceName::RoleReversal => Choice::RoleReversal { goal: None },
            ChoiceName::Redirect => {
                let [x, y] = self.goal.ok_or(ChoiceError::MissingGoal)?;
                Choice::Redirect {
                    goal: Vec2::new(x, y),
                }
            }
        })
    }
}

/// Why a choice was not sent. Each has an HTTP status (`status`) and a
/// stable name (`code`) for the web page; the run never sees it.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ChoiceError {
    #[error("not a choice ({0}); send {{\"alert_id\": N, \"choice\": \"wait\" | \"redirect\" | \"role_reversal\", \"goal\": [x, y]}}")]
    Malformed(String),
    #[error("no alert is open: there is nothing to answer")]
    NoAlert,
    #[error("alert {got} is not the open alert (alert {open} is)")]
    WrongAlert { open: u64, got: u64 },
    #[error("alert {alert_id} is already answered: {answer}")]
    AlreadyAnswered { alert_id: u64, answer: String },
    #[error("{0} is not offered for this alert")]
    NotOffered(&'static str),
    #[error("a redirect needs a goal: tap the map where the team should go")]
    MissingGoal,
    #[error("the goal ({x:.1}, {y:.1}) is outside the map")]
    GoalOutsideMap { x: f64, y: f64 },
    #[error("the goal ({x:.1}, {y:.1}) is inside an obstacle")]
    GoalInObstacle { x: f64, y: f64 },
    #[error("the choice could not be sent: {0}")]
    NotSent(String),
}

impl ChoiceError {
    /// 400 for a request that is not a choice, 409 for one that does not
    /// fit the protocol's state, 422 for a choice the map rules out, 500
    /// when sending failed.
    pub fn status(&self) -> u16 {
        match self {
            ChoiceError::Malformed(_) => 400,
            ChoiceError::NoAlert
            | ChoiceError::WrongAlert { .. }
            | ChoiceError::AlreadyAnswered { .. } => 409,
            ChoiceError::NotOffered(_)
            | ChoiceError::MissingGoal
            | ChoiceError::GoalOutsideMap { .. }
            | ChoiceError::GoalInObstacle { .. } => 422,
            ChoiceError::NotSent(_) => 500,
        }
    }

    pub fn code(&self) -> &'static str {
        match self {
            ChoiceError::Malformed(_) => "malformed",
            ChoiceError::NoAlert => "no_alert",
            ChoiceError::WrongAlert { .. } => "wrong_alert",
            ChoiceError::AlreadyAnswered { .. } => "already_answered",
            ChoiceError::NotOffered(_) => "not_offered",
            ChoiceError::MissingGoal => "missing_goal",
            ChoiceError::GoalOutsideMap { .. } => "goal_outside_map",
            ChoiceError::GoalInObstacle { .. } => "goal_in_obstacle",
            ChoiceError::NotSent(_) => "not_sent",
        }
    }
}

/// How many of its own send stamps a wearable remembers (to know its own
/// choices when they come back on `HumanChoice`).
const SENT_KEPT: usize = 16;

#[derive(Clone, Debug, Default)]
pub struct WearableState {
    map: Option<Map>,
    alert: Option<OpenAlert>,
    /// The first answer to the open alert.
    answer: Option<Answer>,
    guide: Vec<Vec2>,
    /// How many of `guide`'s first points the team has driven (the rest is
    /// the route ahead).
    guide_driven: usize,
    /// `None` before the first directive.
    state: Option<SupervisorState>,
    /// The newest directive's frame and sim time (a choice is stamped with them).
    seq: u64,
    t_sim: f64,
    robots: Vec<Vec2>,
    person: Option<Vec2>,
    sensed: Vec<Shape>,
    sent_ns: Vec<u64>,
}

impl WearableState {
    /// `map` checks redirect goals; without one any finite goal goes out.
    pub fn new(map: Option<Map>) -> Self {
        Self {
            map,
            ..Self::default()
        }
    }

    pub fn map(&self) -> Option<&Map> {
        self.map.as_ref()
    }

    pub fn alert(&self) -> Option<&OpenAlert> {
        self.alert.as_ref()
    }

    pub fn answer(&self) -> Option<&Answer> {
        self.answer.as_ref()
    }

    pub fn guide(&self) -> &[Vec2] {
        &self.guide
    }

    /// How many of `guide`'s first points are the path already driven.
    pub fn guide_driven(&self) -> usize {
        self.guide_driven
    }

    pub fn state(&self) -> Option<SupervisorState> {
        self.state
    }

    /// The newest directive's frame and sim time.
    pub fn stamp(&self) -> (u64, f64) {
        (self.seq, self.t_sim)
    }

    /// An alert; true when it is a new one.
    pub fn on_alert(&mut self, a: &wire::Alert) -> bool {
        if self.alert.as_ref().is_some_and(|o| o.id == a.id) {
            return false;
        }
        let offered = OFFERED_CHOICES
            .into_iter()
            .filter(|c| a.choices & (1 << c.code()) != 0)
            .collect();
        self.alert = Some(OpenAlert {
            id: a.id,
            t_sim: a.header.t_sim,
            kind: TriggerKind::from_code(a.trigger),
            link_back: a.trigger == tandem_pipeline::TRIGGER_LINK_BACK,
            text: a.text().to_string(),
            offered,
        });
        if self.answer.is_some_and(|x| x.alert_id != a.id) {
            self.answer = None;
        }
        true
    }

    pub fn on_guide(&mut self, g: &wire::GuidePath) -> bool {
        let n = (g.n_path as usize).min(wire::MAX_PATH);
        self.guide = g.path[..n].iter().map(|p| Vec2::new(p[0], p[1])).collect();
        self.guide_driven = (g.n_driven as usize).min(n);
        true
    }

    /// A directive; true when what the wearable shows changed (the team's
    /// state, or the episode's end).
    pub fn on_directive(&mut self, d: &wire::Directive) -> bool {
        self.t_sim = d.header.t_sim;
        self.seq = d.header.seq;
        let state = SupervisorState::from_code(u64::from(d.state));
        let mut changed = self.state != Some(state);
        self.state = Some(state);
        if self
            .alert
            .as_ref()
            .is_some_and(|a| a.link_back && d.header.t_sim > a.t_sim)
        {
            self.alert = None;
            changed = true;
        }
        if state == SupervisorState::Following {
            let ended = self
                .alert
                .as_ref()
                .is_some_and(|a| u64::from(d.episode) >= a.id);
            if ended {
                self.alert = None;
                self.answer = None;
                changed = true;
            }
            if !self.guide.is_empty() {
                self.guide.clear();
                self.guide_driven = 0;
                changed = true;
            }
        }
        changed
    }

    /// A choice seen on `HumanChoice` (this wearable's own included); true
    /// when it became the open alert's answer.
    pub fn on_choice(&mut self, c: &wire::HumanChoice) -> bool {
        let Some(alert) = &self.alert else {
            return false;
        };
        let Some(choice) = choice_of(c) else {
            return false;
        };
        if c.alert_id != alert.id
            || self
                .answer
                .is_some_and(|a| a.sent_ns <= c.header.t_origin_ns)
        {
            return false;
        }
        let source = if self.sent_ns.contains(&c.header.t_origin_ns) {
            Source::ThisWearable
        } else if c.header.publisher == StageId::SimDriver as u32 {
            Source::ScriptedPerson
        } else {
            Source::OtherWearable
        };
        self.answer = Some(Answer {
            alert_id: c.alert_id,
            choice,
            source,
            sent_ns: c.header.t_origin_ns,
        });
        true
    }

    /// Where the robots are and what they sense.
    pub fn on_frame(&mut self, f: &wire::SensorFrame) {
        let n = (f.n_robots as usize).min(wire::MAX_ROBOTS);
        self.robots.clear();
        self.robots.extend(
            f.robots[..n]
                .iter()
                .map(|r| Vec2::new(r.position[0], r.position[1])),
        );
        let n = (f.n_obstacles as usize).min(wire::MAX_OBSTACLES);
        self.sensed.clear();
        self.sensed.extend(f.obstacles[..n].iter().map(shape_of));
    }

    /// Perception's estimate of the person.
    pub fn on_fix(&mut self, x: &wire::HumanFix) {
        self.person = (x.status != wire::FIX_LOST).then(|| Vec2::new(x.position[0], x.position[1]));
    }

    /// May `choice` go out as the answer to alert `alert_id`?
    pub fn check(&self, alert_id: u64, choice: &Choice) -> Result<(), ChoiceError> {
        let alert = self.alert.as_ref().ok_or(ChoiceError::NoAlert)?;
        if alert_id != alert.id {
            return Err(ChoiceError::WrongAlert {
                open: alert.id,
                got: alert_id,
            });
        }
        if let Some(a) = &self.answer {
            return Err(ChoiceError::AlreadyAnswered {
                alert_id,
                answer: a.text(),
            });
        }
        if !alert.offered.contains(&choice.kind()) {
            return Err(ChoiceError::NotOffered(choice.kind().name()));
        }
        match choice {
            Choice::Redirect { goal } => self.check_goal(*goal),
            _ => Ok(()),
        }
    }

    /// A goal must be inside the map and outside every obstacle, the map's
    /// and the sensed ones (the supervisor's router could not reach it).
    fn check_goal(&self, goal: Vec2) -> Result<(), ChoiceError> {
        let (x, y) = (goal.x, goal.y);
        if !(x.is_finite() && y.is_finite()) {
            return Err(ChoiceError::GoalOutsideMap { x, y });
        }
        let Some(map) = &self.map else {
            return Ok(());
        };
        if map.wall_clearance(goal).distance < 0.0 {
            return Err(ChoiceError::GoalOutsideMap { x, y });
        }
        let mut obstacles = map.obstacles.iter().chain(&self.sensed);
        if obstacles.any(|s| s.distance(goal) < 0.0) {
            return Err(ChoiceError::GoalInObstacle { x, y });
        }
        Ok(())
    }

    /// Notes a choice this wearable sent (stamped `sent_ns`) as the answer.
    pub fn record_sent(&mut self, alert_id: u64, choice: Choice, sent_ns: u64) {
        if self.sent_ns.len() == SENT_KEPT {
            self.sent_ns.remove(0);
        }
        self.sent_ns.push(sent_ns);
        self.answer = Some(Answer {
            alert_id,
            choice,
            source: Source::ThisWearable,
            sent_ns,
        });
    }

    /// May the person choose now? (An alert is open and nobody answered it;
    /// after the answer timeout the supervisor still takes a first answer.)
    pub fn can_answer(&self) -> bool {
        self.alert.as_ref().is_some_and(|a| !a.offered.is_empty()) && self.answer.is_none()
    }

    fn state_name(&self) -> &'static str {
        self.state.unwrap_or(SupervisorState::Unknown).name()
    }

    /// The terminal's screen: sim time, the team's state, the alert and its
    /// choices, the guide path, and the answer once there is one.
    pub fn display(&self) -> String {
        let alert = self.alert.as_ref().and_then(|a| {
            let kind = a.kind?;
            let mut set = TriggerSet::EMPTY;
            set.insert(kind);
            Some(tandem_supervisor::Alert::new(
                a.id as u32,
                a.t_sim,
                kind,
                set,
            ))
        });
        let g = (!self.guide.is_empty()).then_some(self.guide.as_slice());
        let mut s = format!(
            "\n--- t = {:.1} s, team state: {} ---\n{}",
            self.t_sim,
            self.state_name(),
            hmi::format_display(alert.as_ref(), g)
        );
        if let Some(a) = self.alert.as_ref().filter(|a| a.kind.is_none()) {
            s.push_str(&format!("!! {} (t = {:.1} s)\n", a.text, a.t_sim));
        }
        if self.guide.len() > 1 {
            let length = |p: &[Vec2]| -> f64 { p.windows(2).map(|w| (w[1] - w[0]).norm()).sum() };
            let k = self.guide_driven.max(1);
            s.push_str(&format!(
                "Team has driven {:.1} m of its lead; {:.1} m ahead\n",
                length(&self.guide[..k]),
                length(&self.guide[k - 1..])
            ));
        }
        if let Some(a) = &self.answer {
            s.push_str(&a.text());
            s.push('\n');
        }
        s
    }

    /// What the web page shows, as the JSON of one server-sent event.
    pub fn view_json(&self) -> String {
        serde_json::to_string(&self.view()).expect("a view is plain data")
    }

    fn view(&self) -> View<'_> {
        let xy = |p: &Vec2| [p.x, p.y];
        View {
            t_sim: self.t_sim,
            state: self.state.map(SupervisorState::name),
            alert: self.alert.as_ref().map(|a| AlertView {
                id: a.id,
                text: &a.text,
                trigger: a.kind.map_or(
                    if a.link_back {
                        "link_back"
                    } else {
                        "link_lost"
                    },
                    |k| k.name(),
                ),
                t_s: a.t_sim,
                choices: a.offered.iter().map(|c| c.name()).collect(),
            }),
            answer: self.answer.as_ref().map(|a| AnswerView {
                alert_id: a.alert_id,
                choice: a.choice.kind().name(),
                goal: match a.choice {
                    Choice::Redirect { goal } => Some(xy(&goal)),
                    _ => None,
                },
                source: a.source,
                text: a.text(),
            }),
            can_answer: self.can_answer(),
            guide: self.guide.iter().map(xy).collect(),
            guide_driven: self.guide_driven,
            robots: self.robots.iter().map(xy).collect(),
            person: self.person.as_ref().map(xy),
            sensed: &self.sensed,
        }
    }
}

/// The page's view of the wearable (`view_json`).
#[derive(Serialize)]
struct View<'a> {
    t_sim: f64,
    /// `SupervisorState::name`; `null` before the first directive.
    state: Option<&'static str>,
    alert: Option<AlertView<'a>>,
    answer: Option<AnswerView>,
    can_answer: bool,
    guide: Vec<[f64; 2]>,
    /// The first `guide_driven` points of `guide` are the path driven.
    guide_driven: usize,
    robots: Vec<[f64; 2]>,
    person: Option<[f64; 2]>,
    sensed: &'a [Shape],
}

#[derive(Serialize)]
struct AlertView<'a> {
    id: u64,
    text: &'a str,
    trigger: &'static str,
    t_s: f64,
    choices: Vec<&'static str>,
}

#[derive(Serialize)]
struct AnswerView {
    alert_id: u64,
    choice: &'static str,
    goal: Option<[f64; 2]>,
    source: Source,
    text: String,
}

fn choice_of(c: &wire::HumanChoice) -> Option<Choice> {
    match c.choice {
        wire::CHOICE_WAIT => Some(Choice::Wait),
        wire::CHOICE_REDIRECT => Some(Choice::Redirect {
            goal: Vec2::new(c.goal[0], c.goal[1]),
        }),
        wire::CHOICE_ROLE_REVERSAL => Some(Choice::RoleReversal { goal: None }),
        _ => None,
    }
}

/// A sensed obstacle as a map shape (for the goal check and the drawing).
fn shape_of(o: &wire::ObstacleMsg) -> Shape {
    let center = Vec2::new(o.center[0], o.center[1]);
    match o.kind {
        wire::OBSTACLE_BOX => Shape::Box {
            center,
            half_extents: Vec2::new(o.size[0], o.size[1]),
            angle: o.angle,
        },
        _ => Shape::Disc {
            center,
            radius: o.size[0],
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tandem_pipeline::*;

    fn alert(id: u64) -> wire::Alert {
        let mut a = wire::Alert {
            header: Header {
                t_sim: 15.7,
                ..Header::default()
            },
            id,
            trigger: TRIGGER_D_GAP,
            choices: 0b111,
            text_len: 0,
            _pad: 0,
            text: [0; ALERT_TEXT],
        };
        a.set_text("Warning: High-Effort Maneuver Ahead");
        a
    }

    fn directive(state: u32, episode: u32) -> Directive {
        Directive {
            header: Header {
                seq: 800,
                t_sim: 16.0,
                ..Header::default()
            },
            id: 1,
            mode: MODE_FOLLOW,
            n_path: 0,
            target: [0.0; 2],
            path: [[0.0; 2]; MAX_PATH],
            state,
            episode,
            since: 0.0,
            hold_since: f64::NEG_INFINITY,
            alert_triggers: 0,
            answered: 0,
            d_cost: 0.0,
            d_cost_median: f64::NAN,
            j_passage: 0.0,
            d_prog_m: f64::NAN,
        }
    }

    fn choice(alert_id: u64, code: u32, publisher: StageId, sent_ns: u64) -> HumanChoice {
        HumanChoice {
            header: Header {
                t_origin_ns: sent_ns,
                publisher: publisher as u32,
                ..Header::default()
            },
            alert_id,
            choice: code,
            _pad: 0,
            goal: [26.0, 8.0],
        }
    }

    /// 40 × 16 m with a disc of radius 1 at (10, 8).
    fn map() -> Map {
        let mut m = Map::open([0.0, 0.0], [40.0, 16.0]);
        m.obstacles.push(Shape::Disc {
            center: Vec2::new(10.0, 8.0),
            radius: 1.0,
        });
        m
    }

    fn awaiting(map: Option<Map>) -> WearableState {
        let mut s = WearableState::new(map);
        s.on_directive(&directive(STATE_FOLLOWING, 0));
        assert!(s.on_alert(&alert(1)));
        s.on_directive(&directive(STATE_AWAITING_CHOICE, 1));
        s
    }

    #[test]
    fn a_link_notice_offers_nothing_and_the_link_back_ends_with_the_next_directive() {
        let mut s = WearableState::new(None);
        s.on_directive(&directive(STATE_FOLLOWING, 0));
        let notice = |id: u64, trigger: u32, text: &str, t_sim: f64| {
            let mut a = alert(id);
            (a.trigger, a.choices, a.header.t_sim) = (trigger, 0, t_sim);
            a.set_text(text);
            a
        };
        assert!(s.on_alert(&notice(
            1 << 32 | 1,
            TRIGGER_LINK_LOST,
            "link to host 'b' lost: the team brakes",
            30.0
        )));
        assert!(!s.can_answer());
        assert!(
            s.display().contains("link to host 'b' lost"),
            "{}",
            s.display()
        );
        assert!(
            s.view_json().contains("\"trigger\":\"link_lost\""),
            "{}",
            s.view_json()
        );
        // Directives from before the loss, or the supervisor's while the
        // link is down, do not end it.
        s.on_directive(&directive(STATE_FOLLOWING, 0));
        assert!(s.alert().is_some());
        assert!(s.on_alert(&notice(
            1 << 32 | 2,
            TRIGGER_LINK_BACK,
            "link to host 'b' back after 2.1 s",
            32.1
        )));
        assert!(s.display().contains("back after 2.1 s"));
        let mut d = directive(STATE_FOLLOWING, 0);
        d.header.t_sim = 32.2;
        assert!(s.on_directive(&d));
        assert!(s.alert().is_none());
    }

    #[test]
    fn an_alert_is_open_until_its_episode_ends_not_before() {
        let mut s = awaiting(None);
        assert!(!s.on_alert(&alert(1)), "the same alert again is no news");
        // A directive from before the alert, still in the buffer.
        s.on_directive(&directive(STATE_FOLLOWING, 0));
        assert_eq!(s.alert().map(|a| a.id), Some(1));
        assert!(s.can_answer());
        assert!(s.on_directive(&directive(STATE_FOLLOWING, 1)));
        assert!(s.alert().is_none() && !s.can_answer());
        assert_eq!(s.check(1, &Choice::Wait), Err(ChoiceError::NoAlert));
    }

    #[test]
    fn a_choice_is_checked_against_the_open_alert() {
        let s = awaiting(None);
        assert_eq!(s.check(1, &Choice::Wait), Ok(()));
        let e = s.check(2, &Choice::Wait).unwrap_err();
        assert_eq!(e, ChoiceError::WrongAlert { open: 1, got: 2 });
        assert_eq!((e.status(), e.code()), (409, "wrong_alert"));
        assert_eq!(ChoiceError::NoAlert.status(), 409);
        assert_eq!(ChoiceError::Malformed("x".into()).status(), 400);
    }

    #[test]
    fn a_redirect_goal_must_be_on_the_map_and_free() {
        let mut s = awaiting(Some(map()));
        let redirect = |x, y| Choice::Redirect {
            goal: Vec2::new(x, y),
        };
        assert_eq!(s.check(1, &redirect(26.0, 8.0)), Ok(()));
        let outside = s.check(1, &redirect(41.0, 8.0)).unwrap_err();
        assert_eq!(
            (outside.status(), outside.code()),
            (422, "goal_outside_map")
        );
        assert!(matches!(
            s.check(1, &redirect(f64::NAN, 8.0)),
            Err(ChoiceError::GoalOutsideMap { .. })
        ));
        let inside = s.check(1, &redirect(10.5, 8.0)).unwrap_err();
        assert_eq!((inside.status(), inside.code()), (422, "goal_in_obstacle"));
        // An obstacle the robots sense (a dropped box) counts too.
        let mut f: SensorFrame = unsafe { std::mem::zeroed() };
        f.n_obstacles = 1;
        f.obstacles[0] = ObstacleMsg {
            kind: OBSTACLE_BOX,
            center: [26.0, 8.0],
            size: [0.3, 3.0],
            ..ObstacleMsg::default()
        };
        s.on_frame(&f);
        assert!(matches!(
            s.check(1, &redirect(26.0, 9.0)),
            Err(ChoiceError::GoalInObstacle { .. })
        ));
        let req: ChoiceRequest =
            serde_json::from_str(r#"{"alert_id": 1, "choice": "redirect"}"#).unwrap();
        assert_eq!(req.choice(), Err(ChoiceError::MissingGoal));
        let no_map = awaiting(None);
        assert_eq!(no_map.check(1, &redirect(-100.0, 0.0)), Ok(()));
    }

    #[test]
    fn the_first_answer_counts_wherever_it_came_from() {
        let mut s = awaiting(None);
        // Another wearable answers first.
        assert!(s.on_choice(&choice(1, CHOICE_WAIT, StageId::Hmi, 1_000)));
        let a = *s.answer().unwrap();
        assert_eq!((a.source, a.choice), (Source::OtherWearable, Choice::Wait));
        assert_eq!(a.text(), "Answered: wait (from another wearable).");
        assert!(!s.can_answer());
        let e = s.check(1, &Choice::Wait).unwrap_err();
        assert_eq!(e.code(), "already_answered");
        assert!(e.to_string().contains("from another wearable"), "{e}");
        // A later answer does not replace it; an answer to another alert is ignored.
        assert!(!s.on_choice(&choice(1, CHOICE_REDIRECT, StageId::Hmi, 2_000)));
        assert!(!s.on_choice(&choice(7, CHOICE_REDIRECT, StageId::Hmi, 500)));
        // One sent earlier (it arrived later) does.
        assert!(s.on_choice(&choice(1, CHOICE_REDIRECT, StageId::SimDriver, 900)));
        assert_eq!(
            s.answer().unwrap().text(),
            "Answered: redirect to (26.0, 8.0) (by the scripted person)."
        );
        // A new episode starts unanswered.
        s.on_directive(&directive(STATE_FOLLOWING, 1));
        s.on_alert(&alert(2));
        assert!(s.answer().is_none() && s.can_answer());
    }

    #[test]
    fn this_wearables_own_answer_comes_back_as_its_own() {
        let mut s = awaiting(None);
        s.record_sent(1, Choice::Wait, 5_000);
        assert!(!s.on_choice(&choice(1, CHOICE_WAIT, StageId::Hmi, 5_000)));
        let a = s.answer().unwrap();
        assert_eq!(a.source, Source::ThisWearable);
        assert_eq!(a.text(), "Sent: wait. Please stay where you are.");
        assert!(s.display().contains("Sent: wait."), "{}", s.display());
    }

    #[test]
    fn the_view_has_what_the_page_draws() {
        let mut s = awaiting(Some(map()));
        let mut fix: HumanFix = unsafe { std::mem::zeroed() };
        fix.position = [12.0, 8.0];
        s.on_fix(&fix);
        let v: serde_json::Value = serde_json::from_str(&s.view_json()).unwrap();
        assert_eq!(v["state"], "awaiting_choice");
        assert_eq!(v["alert"]["id"], 1);
        assert_eq!(v["alert"]["text"], "Warning: High-Effort Maneuver Ahead");
        assert_eq!(v["alert"]["trigger"], "D_gap");
        assert_eq!(v["alert"]["choices"][2], "role_reversal");
        assert_eq!(v["can_answer"], true);
        assert_eq!(v["person"][0], 12.0);
        s.on_choice(&choice(1, CHOICE_WAIT, StageId::Hmi, 1));
        let v: serde_json::Value = serde_json::from_str(&s.view_json()).unwrap();
        assert_eq!(v["answer"]["source"], "other_wearable");
        assert_eq!(v["can_answer"], false);
        let idle: serde_json::Value =
            serde_json::from_str(&WearableState::new(None).view_json()).unwrap();
        assert!(idle["state"].is_null() && idle["alert"].is_null());
    }

    #[test]
    fn the_guide_shows_the_path_driven_and_the_route_ahead() {
        let mut s = awaiting(None);
        let mut g: wire::GuidePath = unsafe { std::mem::zeroed() };
        let pts = [[0.0, 0.0], [3.0, 0.0], [3.0, 4.0], [6.0, 4.0]];
        g.path[..4].copy_from_slice(&pts);
        g.n_path = 4;
        g.n_driven = 2;
        assert!(s.on_guide(&g));
        assert_eq!(s.guide_driven(), 2);
        let v: serde_json::Value = serde_json::from_str(&s.view_json()).unwrap();
        assert_eq!(v["guide_driven"], 2);
        assert_eq!(v["guide"][3][1], 4.0);
        assert!(
            s.display()
                .contains("Team has driven 3.0 m of its lead; 7.0 m ahead"),
            "{}",
            s.display()
        );
        // A count beyond the path is clamped.
        g.n_driven = 9;
        s.on_guide(&g);
        assert_eq!(s.guide_driven(), 4);
    }
}
