//! The wearable's terminal display and key mapping, as pure functions, so
//! the `tandem hmi` binary only moves bytes between the terminal and the
//! `Alert`, `GuidePath` and `HumanChoice` services.

use crate::protocol::{Alert, Choice, ChoiceKind};
use crate::Vec2;
use std::fmt::Write;

/// The key that selects each choice.
pub fn key_for(choice: ChoiceKind) -> char {
    match choice {
        ChoiceKind::Wait => 'w',
        ChoiceKind::Redirect => 'r',
        ChoiceKind::RoleReversal => 'l',
    }
}

/// The choice a key press selects (case-insensitive).
pub fn choice_for_key(key: char) -> Option<ChoiceKind> {
    match key.to_ascii_lowercase() {
        'w' => Some(ChoiceKind::Wait),
        'r' => Some(ChoiceKind::Redirect),
        'l' => Some(ChoiceKind::RoleReversal),
        _ => None,
    }
}

fn describe(choice: ChoiceKind) -> &'static str {
    match choice {
        ChoiceKind::Wait => "Wait: stop here, the robots come to you",
        ChoiceKind::Redirect => "Redirect: send the robots to a goal (type: x y)",
        ChoiceKind::RoleReversal => "Role reversal: the robots lead, you follow",
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GoalParseError {
    #[error("type the goal as two numbers in metres, e.g. `12.5 3`")]
    Format,
    #[error("goal coordinates must be finite")]
    NotFinite,
}

/// Parses a typed goal: two numbers separated by spaces and/or a comma.
pub fn parse_goal(text: &str) -> Result<Vec2, GoalParseError> {
    let mut it = text
        .split(|c: char| c.is_whitespace() || c == ',')
        .filter(|s| !s.is_empty())
        .map(str::parse::<f64>);
    let (Some(Ok(x)), Some(Ok(y)), None) = (it.next(), it.next(), it.next()) else {
        return Err(GoalParseError::Format);
    };
    if !(x.is_finite() && y.is_finite()) {
        return Err(GoalParseError::NotFinite);
    }
    Ok(Vec2::new(x, y))
}

/// One line summarising a guide path: waypoint count, length, ends and next turn.
pub fn guide_path_summary(path: &[Vec2]) -> String {
    match path {
        [] => "Guide path: none".to_string(),
        [p] => format!("Guide path: a single point ({:.1}, {:.1})", p.x, p.y),
        [first, .., last] => {
            let len: f64 = path.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
            let next = path[1];
            format!(
                "Guide path: {} waypoints, {:.1} m, ({:.1}, {:.1}) -> ({:.1}, {:.1}); next ({:.1}, {:.1})",
                path.len(),
                len,
                first.x,
                first.y,
                last.x,
                last.y,
                next.x,
                next.y
            )
        }
    }
}

/// The whole screen: the alert (message, trigger, time), the offered choices
/// with their keys, and the guide path summary when there is one.
pub fn format_display(alert: Option<&Alert>, guide_path: Option<&[Vec2]>) -> String {
    let mut s = String::new();
    s.push_str("=== tandem wearable ===\n");
    match alert {
        None => s.push_str("Following. No alert.\n"),
        Some(a) => {
            let _ = writeln!(s, "{}", a.message);
            let _ = write!(s, "  episode {}, t = {:.1} s, trigger", a.episode, a.t_sim);
            for k in a.triggers.iter() {
                let _ = write!(s, " {}", k.name());
            }
            s.push('\n');
            s.push_str("Choose:\n");
            for c in a.choices {
                let _ = writeln!(s, "  [{}] {}", key_for(c), describe(c));
            }
        }
    }
    if let Some(p) = guide_path {
        s.push_str(&guide_path_summary(p));
        s.push('\n');
    }
    s
}

/// The confirmation line after a choice was sent.
pub fn format_choice_sent(choice: &Choice) -> String {
    match choice {
        Choice::Wait => "Sent: wait. Please stay where you are.".to_string(),
        Choice::Redirect { goal } => format!("Sent: redirect to ({:.1}, {:.1}).", goal.x, goal.y),
        Choice::RoleReversal { goal: None } => {
            "Sent: role reversal. Follow the robots.".to_string()
        }
        Choice::RoleReversal { goal: Some(g) } => {
            format!(
                "Sent: role reversal to ({:.1}, {:.1}). Follow the robots.",
                g.x, g.y
            )
        }
    }
}

/// What one typed line did on the wearable's keypad.
#[derive(Clone, Debug, PartialEq)]
pub enum KeyOutcome {
    /// A complete choice to send.
    Choice(Choice),
    /// Nothing to send yet; show this to the person.
    Prompt(String),
}

/// The wearable's keys as a small state machine: `w` (wait), `l` (role
/// reversal) choose at once; `r` (redirect) asks for the goal as `x y` on
/// the next line.
#[derive(Clone, Debug, Default)]
pub struct Keypad {
    awaiting_goal: bool,
}

impl Keypad {
    pub fn line(&mut self, line: &str) -> KeyOutcome {
        let line = line.trim();
        if self.awaiting_goal {
            return match parse_goal(line) {
                Ok(goal) => {
                    self.awaiting_goal = false;
                    KeyOutcome::Choice(Choice::Redirect { goal })
                }
                Err(e) => KeyOutcome::Prompt(format!("{e}; type the goal as: x y")),
            };
        }
        match line.chars().next().and_then(choice_for_key) {
            Some(ChoiceKind::Wait) => KeyOutcome::Choice(Choice::Wait),
            Some(ChoiceKind::RoleReversal) => {
                KeyOutcome::Choice(Choice::RoleReversal { goal: None })
            }
            Some(ChoiceKind::Redirect) => {
                self.awaiting_goal = true;
                KeyOutcome::Prompt("redirect: type your goal as: x y".into())
            }
            None => KeyOutcome::Prompt("keys: w = wait, r = redirect, l = role reversal".into()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::triggers::{TriggerKind, TriggerSet};

    #[test]
    fn display_shows_message_choices_and_guide_path() {
        let mut set = TriggerSet::EMPTY;
        set.insert(TriggerKind::DProg);
        let a = Alert::new(2, 12.34, TriggerKind::DProg, set);
        let path = [
            Vec2::new(0.0, 0.0),
            Vec2::new(3.0, 4.0),
            Vec2::new(3.0, 10.0),
        ];
        let s = format_display(Some(&a), Some(&path));
        assert!(s.contains("Alert: Planner Stagnation Detected\n"));
        assert!(s.contains("episode 2, t = 12.3 s, trigger D_prog"));
        assert!(s.contains("[w] Wait"));
        assert!(s.contains("[r] Redirect"));
        assert!(s.contains("[l] Role reversal"));
        assert!(s.contains(
            "Guide path: 3 waypoints, 11.0 m, (0.0, 0.0) -> (3.0, 10.0); next (3.0, 4.0)"
        ));
        let idle = format_display(None, None);
        assert!(idle.contains("No alert") && !idle.contains("Choose"));
    }

    #[test]
    fn keys_map_to_choices_both_ways() {
        for c in crate::OFFERED_CHOICES {
            assert_eq!(choice_for_key(key_for(c)), Some(c));
        }
        assert_eq!(choice_for_key('W'), Some(ChoiceKind::Wait));
        assert_eq!(choice_for_key('x'), None);
    }

    #[test]
    fn goals_parse_or_explain() {
        assert_eq!(parse_goal(" 12.5 3 "), Ok(Vec2::new(12.5, 3.0)));
        assert_eq!(parse_goal("12.5,-3"), Ok(Vec2::new(12.5, -3.0)));
        assert_eq!(parse_goal("12.5, 3"), Ok(Vec2::new(12.5, 3.0)));
        assert_eq!(parse_goal("12.5"), Err(GoalParseError::Format));
        assert_eq!(parse_goal("1 2 3"), Err(GoalParseError::Format));
        assert_eq!(parse_goal("a b"), Err(GoalParseError::Format));
        assert_eq!(parse_goal("inf 2"), Err(GoalParseError::NotFinite));
        assert_eq!(
            format_choice_sent(&Choice::Redirect {
                goal: Vec2::new(1.0, 2.0)
            }),
            "Sent: redirect to (1.0, 2.0)."
        );
    }

    #[test]
    fn the_keypad_chooses_at_once_or_asks_for_the_goal() {
        let mut k = Keypad::default();
        assert_eq!(k.line("w"), KeyOutcome::Choice(Choice::Wait));
        assert_eq!(
            k.line(" l "),
            KeyOutcome::Choice(Choice::RoleReversal { goal: None })
        );
        assert!(matches!(k.line("x"), KeyOutcome::Prompt(p) if p.starts_with("keys:")));
        assert!(matches!(k.line("r"), KeyOutcome::Prompt(_)));
        assert!(matches!(k.line("w"), KeyOutcome::Prompt(p) if p.contains("x y")));
        assert_eq!(
            k.line("3 -4.5"),
            KeyOutcome::Choice(Choice::Redirect {
                goal: Vec2::new(3.0, -4.5)
            })
        );
        assert_eq!(k.line("w"), KeyOutcome::Choice(Choice::Wait));
    }
}
