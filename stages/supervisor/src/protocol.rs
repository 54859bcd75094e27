//! The vocabulary of the collaborative resolution protocol (paper 3.2-3.3):
//! states, alerts, the person's choices, the planner directives and the
//! logged transitions. The state machine itself is `Supervisor::step`.

use crate::route::RouteError;
use crate::triggers::{TriggerKind, TriggerSet};
use crate::Vec2;
use serde::{Deserialize, Serialize};
use std::fmt;

/// The alert for `D_cost` and `D_gap` (paper 3.2.1), verbatim.
pub const MSG_HIGH_EFFORT: &str = "Warning: High-Effort Maneuver Ahead";
/// The alert for `D_prog` (paper 3.2.1), verbatim.
pub const MSG_STAGNATION: &str = "Alert: Planner Stagnation Detected";

/// Most waypoints a route (directive path or `GuidePath`) carries.
pub const MAX_WAYPOINTS: usize = 64;

/// What the person may choose (paper 3.2).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ChoiceKind {
    Wait,
    Redirect,
    RoleReversal,
}

impl ChoiceKind {
    /// Wire code: 0 wait, 1 redirect, 2 role reversal (the pipeline's `CHOICE_*`).
    pub fn code(self) -> u32 {
        match self {
            ChoiceKind::Wait => 0,
            ChoiceKind::Redirect => 1,
            ChoiceKind::RoleReversal => 2,
        }
    }

    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            0 => Some(ChoiceKind::Wait),
            1 => Some(ChoiceKind::Redirect),
            2 => Some(ChoiceKind::RoleReversal),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            ChoiceKind::Wait => "wait",
            ChoiceKind::Redirect => "redirect",
            ChoiceKind::RoleReversal => "role_reversal",
        }
    }
}

/// The three choices every alert offers.
pub const OFFERED_CHOICES: [ChoiceKind; 3] = [
    ChoiceKind::Wait,
    ChoiceKind::Redirect,
    ChoiceKind::RoleReversal,
];

/// The person's answer, with its data.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Choice {
    /// The person stops; the team comes to them.
    Wait,
    /// The team goes to `goal` on its own.
    Redirect { goal: Vec2 },
    /// The team leads through the difficult area; to `goal` when the person
    /// gave one, else to a point beyond the person along their heading.
    RoleReversal { goal: Option<Vec2> },
}

impl Choice {
    pub fn kind(&self) -> ChoiceKind {
        match self {
            Choice::Wait => ChoiceKind::Wait,
            Choice::Redirect { .. } => ChoiceKind::Redirect,
            Choice::RoleReversal { .. } => ChoiceKind::RoleReversal,
        }
    }
}

/// The mode being executed.
pub type Mode = ChoiceKind;

/// Protocol state: `Following -> Alerted -> AwaitingChoice -> Executing(mode) -> Following`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum State {
    /// Normal human following; the triggers are evaluated.
    Following,
    /// The step on which the alert was raised.
    Alerted,
    /// The alert is out; waiting for the person (or the answer timeout).
    AwaitingChoice,
    /// Executing the chosen (or default) mode.
    Executing(Mode),
}

impl State {
    /// Wire code: 0 following, 1 alerted, 2 awaiting choice, 3 executing
    /// wait, 4 executing redirect, 5 executing role reversal (the
    /// pipeline's `STATE_*`; `tandem-stages` tests that they agree).
    pub fn code(self) -> u32 {
        match self {
            State::Following => 0,
            State::Alerted => 1,
            State::AwaitingChoice => 2,
            State::Executing(m) => 3 + m.code(),
        }
    }

    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            0 => Some(State::Following),
            1 => Some(State::Alerted),
            2 => Some(State::AwaitingChoice),
            c => ChoiceKind::from_code(c.checked_sub(3)?).map(State::Executing),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            State::Following => "following",
            State::Alerted => "alerted",
            State::AwaitingChoice => "awaiting_choice",
            State::Executing(ChoiceKind::Wait) => "executing_wait",
            State::Executing(ChoiceKind::Redirect) => "executing_redirect",
            State::Executing(ChoiceKind::RoleReversal) => "executing_role_reversal",
        }
    }
}

/// An alert for the wearable.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Alert {
    /// Episode number (1 for the first alert of a run).
    pub episode: u32,
    pub t_sim: f64,
    /// The trigger the message is chosen for (`TriggerSet::primary`).
    pub kind: TriggerKind,
    /// Every trigger active when the alert was raised.
    pub triggers: TriggerSet,
    /// The paper's message for `kind`.
    pub message: &'static str,
    pub choices: [ChoiceKind; 3],
}

impl Alert {
    pub fn new(episode: u32, t_sim: f64, kind: TriggerKind, triggers: TriggerSet) -> Self {
        Self {
            episode,
            t_sim,
            kind,
            triggers,
            message: message_for(kind),
            choices: OFFERED_CHOICES,
        }
    }
}

/// The paper's message for a trigger kind.
pub fn message_for(kind: TriggerKind) -> &'static str {
    match kind {
        TriggerKind::DCost | TriggerKind::DGap => MSG_HIGH_EFFORT,
        TriggerKind::DProg => MSG_STAGNATION,
    }
}

/// A bounded polyline (metres), stored inline so a directive is a fixed-size value.
#[derive(Clone, Copy, PartialEq)]
pub struct Waypoints {
    points: [Vec2; MAX_WAYPOINTS],
    len: usize,
}

impl Waypoints {
    /// From a route; a route longer than `MAX_WAYPOINTS` keeps its two ends
    /// and evenly spaced vertices between them (A* routes are line-of-sight
    /// smoothed first, so this is rare; the dropped vertices' corners are
    /// then cut).
    pub fn from_route(route: &[Vec2]) -> Self {
        let mut w = Self {
            points: [Vec2::zeros(); MAX_WAYPOINTS],
            len: 0,
        };
        let n = route.len();
        if n <= MAX_WAYPOINTS {
            w.points[..n].copy_from_slice(route);
            w.len = n;
        } else {
            for i in 0..MAX_WAYPOINTS {
                let j = (i * (n - 1) + (MAX_WAYPOINTS - 1) / 2) / (MAX_WAYPOINTS - 1);
                w.points[i] = route[j.min(n - 1)];
            }
            w.points[MAX_WAYPOINTS - 1] = route[n - 1];
            w.len = MAX_WAYPOINTS;
        }
        w
    }

    pub fn as_slice(&self) -> &[Vec2] {
        &self.points[..self.len]
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn last(&self) -> Option<Vec2> {
        self.as_slice().last().copied()
    }
}

impl fmt::Debug for Waypoints {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_list()
            .entries(self.as_slice().iter().map(|p| (p.x, p.y)))
            .finish()
    }
}

/// What the planner is told to do (the lead maps it to the `Directive` message).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DirectiveKind {
    /// Normal human following (tracking the forecast, eq. 5-7).
    Follow,
    /// Wait mode (paper 3.3.1): replace tracking by a rendezvous term towards
    /// the person's last position `target`; risk stays on.
    Wait { target: Vec2 },
    /// Redirect (paper 3.3.2): track `path` (A* on the inflated map) to its end.
    Track { path: Waypoints },
    /// Role reversal (paper 3.3.3): lead along `path`; the same path is the
    /// `GuidePath` the person follows.
    Lead { path: Waypoints },
}

/// The current directive. `id` changes exactly when the directive changes,
/// so the planner can tell a new order from a repeated one.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Directive {
    pub id: u32,
    /// Episode it belongs to (0 before the first alert).
    pub episode: u32,
    pub kind: DirectiveKind,
}

impl Directive {
    /// The route, for Track and Lead.
    pub fn path(&self) -> Option<&[Vec2]> {
        match &self.kind {
            DirectiveKind::Track { path } | DirectiveKind::Lead { path } => Some(path.as_slice()),
            _ => None,
        }
    }
}

/// Why a transition happened.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Cause {
    /// Following -> Alerted: these triggers were active.
    Triggers(TriggerSet),
    /// Alerted -> AwaitingChoice: the alert went out on the previous step.
    AlertDelivered,
    /// -> Executing(mode): the person chose.
    Choice(ChoiceKind),
    /// AwaitingChoice -> Executing(Wait): no answer within the timeout (safe default).
    AnswerTimeout,
    /// -> Executing(Wait): the chosen mode had no route (safe default).
    RouteFailed {
        choice: ChoiceKind,
        error: RouteError,
    },
    /// Executing(Wait) -> Following: the team rejoined the person.
    Rejoined,
    /// Executing(Redirect | RoleReversal) -> Following: the route's end was reached.
    GoalReached,
    /// Executing -> Following: no progress over `stall_window_s`.
    ExecutionStalled,
    /// Executing -> Following: not resolved within `execute_timeout_s`.
    ExecutionTimeout,
    /// Any -> any: the state of another supervisor process was taken over
    /// (a swap replacement mirroring the active process).
    Adopted,
}

impl fmt::Display for Cause {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Cause::Triggers(set) => {
                write!(f, "triggers")?;
                for k in set.iter() {
                    write!(f, " {}", k.name())?;
                }
                Ok(())
            }
            Cause::AlertDelivered => write!(f, "alert delivered"),
            Cause::Choice(c) => write!(f, "person chose {}", c.name()),
            Cause::AnswerTimeout => write!(f, "no answer: safe default wait"),
            Cause::RouteFailed { choice, error } => {
                write!(
                    f,
                    "{} has no route ({error}): safe default wait",
                    choice.name()
                )
            }
            Cause::Rejoined => write!(f, "team rejoined the person"),
            Cause::GoalReached => write!(f, "route end reached"),
            Cause::ExecutionStalled => write!(f, "execution stalled"),
            Cause::ExecutionTimeout => write!(f, "execution timed out"),
            Cause::Adopted => write!(f, "adopted from the active process"),
        }
    }
}

impl Cause {
    /// A stable name for the kind of cause (`ProtocolRecord::Transition`).
    pub fn kind(&self) -> &'static str {
        match self {
            Cause::Triggers(_) => "triggers",
            Cause::AlertDelivered => "alert_delivered",
            Cause::Choice(_) => "choice",
            Cause::AnswerTimeout => "answer_timeout",
            Cause::RouteFailed { .. } => "route_failed",
            Cause::Rejoined => "rejoined",
            Cause::GoalReached => "goal_reached",
            Cause::ExecutionStalled => "execution_stalled",
            Cause::ExecutionTimeout => "execution_timeout",
            Cause::Adopted => "adopted",
        }
    }
}

/// What a supervisor process records of the protocol, one JSON object a
/// line in the run's `protocol.jsonl` (every process of the run appends to
/// it: the active one, a swap's shadow, a restarted one), so that tests and
/// tools follow the protocol without parsing log text. States are
/// `State::name`, causes `Cause::kind`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "record", rename_all = "snake_case")]
pub enum ProtocolRecord {
    /// A state transition.
    Transition {
        t_sim: f64,
        pid: u32,
        /// Recorded by a swap's replacement while in shadow mode.
        shadow: bool,
        episode: u32,
        from: String,
        to: String,
        cause: String,
        /// The cause in words (the log line's text).
        detail: String,
    },
    /// A restarted active process continued the episode of the process
    /// before it from the stored `Directive` of `frame`.
    Resumed {
        pid: u32,
        episode: u32,
        state: String,
        frame: u64,
    },
}

impl ProtocolRecord {
    pub fn transition(t: &Transition, pid: u32, shadow: bool) -> Self {
        ProtocolRecord::Transition {
            t_sim: t.t_sim,
            pid,
            shadow,
            episode: t.episode,
            from: t.from.name().to_string(),
            to: t.to.name().to_string(),
            cause: t.cause.kind().to_string(),
            detail: t.cause.to_string(),
        }
    }
}

/// One logged transition.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transition {
    pub t_sim: f64,
    pub episode: u32,
    pub from: State,
    pub to: State,
    pub cause: Cause,
}

impl fmt::Display for Transition {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "t = {:.2} s, episode {}: {} -> {} ({})",
            self.t_sim,
            self.episode,
            self.from.name(),
            self.to.name(),
            self.cause
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_are_the_papers() {
        assert_eq!(
            message_for(TriggerKind::DCost),
            "Warning: High-Effort Maneuver Ahead"
        );
        assert_eq!(
            message_for(TriggerKind::DGap),
            "Warning: High-Effort Maneuver Ahead"
        );
        assert_eq!(
            message_for(TriggerKind::DProg),
            "Alert: Planner Stagnation Detected"
        );
        let a = Alert::new(1, 2.0, TriggerKind::DProg, TriggerSet::from_bits(2));
        assert_eq!(
            a.choices,
            [
                ChoiceKind::Wait,
                ChoiceKind::Redirect,
                ChoiceKind::RoleReversal
            ]
        );
    }

    #[test]
    fn wire_codes_round_trip() {
        for c in OFFERED_CHOICES {
            assert_eq!(ChoiceKind::from_code(c.code()), Some(c));
            let s = State::Executing(c);
            assert_eq!(State::from_code(s.code()), Some(s));
        }
        for s in [State::Following, State::Alerted, State::AwaitingChoice] {
            assert_eq!(State::from_code(s.code()), Some(s));
        }
        assert_eq!(State::from_code(6), None);
        assert_eq!(ChoiceKind::from_code(3), None);
        for k in TriggerKind::ALL {
            assert_eq!(TriggerKind::from_code(k.code()), Some(k));
        }
        assert_eq!(TriggerKind::from_code(3), None);
    }

    #[test]
    fn long_routes_keep_both_ends_and_the_bound() {
        let route: Vec<Vec2> = (0..200).map(|k| Vec2::new(k as f64, 0.0)).collect();
        let w = Waypoints::from_route(&route);
        assert_eq!(w.len(), MAX_WAYPOINTS);
        assert_eq!(w.as_slice()[0], route[0]);
        assert_eq!(w.last(), Some(route[199]));
        assert!(w.as_slice().windows(2).all(|p| p[1].x > p[0].x));
        let short = Waypoints::from_route(&route[..3]);
        assert_eq!(short.as_slice(), &route[..3]);
    }
}
