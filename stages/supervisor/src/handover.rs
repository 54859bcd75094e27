//! Handing an episode over between two supervisor processes (issue 6, a
//! swap).
//!
//! The protocol state that decides the directives to come is small: the
//! state, the current directive (with its id and episode), the triggers of
//! the episode's alert, since when the state holds, and, during a Wait, since
//! when the rejoin hold runs. `Supervisor::snapshot` exports it as a
//! [`ProtocolSnapshot`], `Supervisor::adopt` imports it. The stage publishes
//! every field of it on each `Directive`, so a replacement in shadow mode
//! reads the active process's snapshot every cycle and adopts it before its
//! own step: it mirrors the active process and, at takeover, continues the
//! episode (a wait keeps waiting, a route keeps its directive and id, the
//! next alert gets the next episode number).
//!
//! What is not carried: the trigger windows and the person's path (the
//! replacement builds them from the same live input; they are reset at the
//! end of every episode anyway), and the stall rule's progress window (a
//! replacement that adopted an execution needs a whole `stall_window_s` of
//! its own samples before it can call it stalled: a stall is declared at
//! most that much later than the old process would have, never earlier).

use crate::protocol::{Alert, ChoiceKind, Directive, DirectiveKind, State, Transition};
use crate::triggers::TriggerSet;
use crate::{Cause, Supervisor, SupervisorError};

/// The protocol state another supervisor needs to continue an episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProtocolSnapshot {
    pub state: State,
    /// Alerts so far: the id of the current (or last) episode's `Alert`, 0
    /// before the first.
    pub episode: u32,
    /// The current directive. Its `episode` is `episode`, except while
    /// alerted or awaiting the choice: the `Follow` directive then still
    /// belongs to the episode before (`episode - 1`).
    pub directive: Directive,
    /// The triggers of the episode's alert (empty before the first).
    pub alert_triggers: TriggerSet,
    /// Sim time the state began, seconds: the alert (`Alerted`,
    /// `AwaitingChoice`; the answer timeout runs from here), the execution's
    /// start (`Executing`; the execution timeout runs from here, across
    /// re-targeted waits), the end of the last episode (`Following`; the
    /// cooldown runs from here), `-inf` before the first episode.
    pub since: f64,
    /// `Executing(Wait)`: sim time the rejoin hold (`resolve_hold_s`) began,
    /// `None` while the team is not rejoined.
    pub hold_since: Option<f64>,
    /// The person answered the episode's alert: a later answer is ignored
    /// (the first answer wins, whichever wearable sent it).
    pub answered: bool,
}

impl ProtocolSnapshot {
    /// From what the stage publishes on each `Directive` sample (state,
    /// episode, directive id and kind, alert triggers, since, hold since):
    /// the directive's own episode follows from the state.
    // One argument per published `Directive` field, on purpose: the stage
    // decodes each from the sample.
    #[allow(clippy::too_many_arguments)]
    pub fn from_published(
        state: State,
        episode: u32,
        directive_id: u32,
        kind: DirectiveKind,
        alert_triggers: TriggerSet,
        since: f64,
        hold_since: Option<f64>,
        answered: bool,
    ) -> Self {
        Self {
            state,
            episode,
            directive: Directive {
                id: directive_id,
                episode: directive_episode(state, episode),
                kind,
            },
            alert_triggers,
            since,
            hold_since,
            answered,
        }
    }

    /// Checks that the fields describe a state the supervisor can be in.
    pub fn validate(&self) -> Result<(), SupervisorError> {
        let bad = |what| Err(SupervisorError::BadSnapshot(what));
        let episode = self.episode;
        if matches!(self.state, State::Alerted | State::AwaitingChoice) && episode == 0 {
            return bad("alerted in episode 0");
        }
        if self.directive.episode != directive_episode(self.state, episode) {
            return bad("the directive's episode does not fit the state");
        }
        if self.since.is_nan() || self.since == f64::INFINITY {
            return bad("since is NaN or +inf");
        }
        if self.since == f64::NEG_INFINITY && (self.state != State::Following || episode > 0) {
            return bad("since is -inf after an episode");
        }
        if self.hold_since.is_some_and(|h| !h.is_finite()) {
            return bad("hold_since is not finite");
        }
        if self.hold_since.is_some() && self.state != State::Executing(ChoiceKind::Wait) {
            return bad("a rejoin hold outside a wait");
        }
        if episode == 0 && (self.state != State::Following || !self.alert_triggers.is_empty()) {
            return bad("episode 0 with an alert");
        }
        if episode > 0 && self.alert_triggers.is_empty() {
            return bad("an episode without alert triggers");
        }
        let kind_fits = match (self.state, &self.directive.kind) {
            (State::Following | State::Alerted | State::AwaitingChoice, DirectiveKind::Follow) => {
                true
            }
            (State::Executing(ChoiceKind::Wait), DirectiveKind::Wait { target }) => {
                target.x.is_finite() && target.y.is_finite()
            }
            (State::Executing(ChoiceKind::Redirect), DirectiveKind::Track { path })
            | (State::Executing(ChoiceKind::RoleReversal), DirectiveKind::Lead { path }) => {
                !path.is_empty()
                    && path
                        .as_slice()
                        .iter()
                        .all(|p| p.x.is_finite() && p.y.is_finite())
            }
            _ => false,
        };
        if !kind_fits {
            return bad("the directive does not fit the state");
        }
        Ok(())
    }
}

/// The episode the current directive belongs to: while alerted or awaiting
/// the choice it is still the `Follow` of the episode before.
fn directive_episode(state: State, episode: u32) -> u32 {
    match state {
        State::Alerted | State::AwaitingChoice => episode.saturating_sub(1),
        _ => episode,
    }
}

impl Supervisor {
    /// The protocol state, for another supervisor to `adopt`.
    pub fn snapshot(&self) -> ProtocolSnapshot {
        let since = match self.state {
            State::Following => self.episode_ended,
            State::Alerted | State::AwaitingChoice => {
                self.alert.map_or(self.episode_ended, |a| a.t_sim)
            }
            State::Executing(_) => self.exec_since,
        };
        let hold_since = match self.state {
            State::Executing(ChoiceKind::Wait) => self.resolve_since,
            _ => None,
        };
        ProtocolSnapshot {
            state: self.state,
            episode: self.episode,
            directive: self.directive,
            alert_triggers: self
                .alert
                .filter(|_| self.episode > 0)
                .map_or(TriggerSet::EMPTY, |a| a.triggers),
            since,
            hold_since,
            answered: self.answered,
        }
    }

    /// Takes over the protocol state of another supervisor (the active
    /// process, while this one is its swap replacement). Returns whether
    /// anything changed; a snapshot equal to this supervisor's own changes
    /// nothing, so a replacement can adopt the active process's snapshot
    /// every cycle. A change of state or directive is logged (cause
    /// `Adopted`); a different execution restarts the stall window, and
    /// adopting `Following` from an episode restarts the trigger windows
    /// (as the end of an episode does). On an error nothing changes.
    pub fn adopt(&mut self, s: &ProtocolSnapshot) -> Result<bool, SupervisorError> {
        s.validate()?;
        if self.snapshot() == *s {
            return Ok(false);
        }
        let episode = s.episode;
        if self.state != s.state || self.directive != s.directive {
            if self.state != s.state || self.directive.id != s.directive.id {
                self.exec_progress.clear();
            }
            if s.state == State::Following && self.state != State::Following {
                self.reset_triggers();
            }
            self.push_log(Transition {
                t_sim: self
                    .last_t
                    .unwrap_or(if s.since.is_finite() { s.since } else { 0.0 }),
                episode,
                from: self.state,
                to: s.state,
                cause: Cause::Adopted,
            });
        }
        self.episode = episode;
        self.state = s.state;
        self.directive = s.directive;
        self.alert = match s.alert_triggers.primary() {
            None => None,
            Some(kind) => {
                // The alert's own time is carried only while it is the
                // state's start; later only the answer timeout used it.
                let t = match (s.state, self.alert) {
                    (State::Alerted | State::AwaitingChoice, _) => s.since,
                    (_, Some(a)) if a.episode == episode => a.t_sim,
                    _ => s.since,
                };
                Some(Alert::new(episode, t, kind, s.alert_triggers))
            }
        };
        match s.state {
            State::Following => self.episode_ended = s.since,
            State::Alerted | State::AwaitingChoice => {}
            State::Executing(_) => self.exec_since = s.since,
        }
        self.resolve_since = s.hold_since;
        self.answered = s.answered;
        Ok(true)
    }
}
