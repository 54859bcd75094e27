//! The wearable's side of the run: it follows the supervisor's alerts,
//! guide paths and directives, every `HumanChoice` (its own, another
//! wearable's, the scripted person's) and, for the web page's map, the
//! robots and the person's estimate; it sends the person's choice for the
//! open alert on `HumanChoice`. What it knows is `WearableState`. Nothing
//! waits for it: its subscriptions overflow safely, like the recorder's.

use crate::state::{Answer, ChoiceError, ChoiceRequest, WearableState};
use tandem_map::Map;
use tandem_pipeline::*;
use tandem_supervisor::hmi::{self, KeyOutcome, Keypad};
use tandem_supervisor::Choice;

/// What one `poll` brought.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Polled {
    /// The protocol moved on: an alert, an answer, a state or a guide path.
    pub display: bool,
    /// The robots or the person moved.
    pub motion: bool,
}

/// The robots and the person, for a wearable that draws them.
struct Motion {
    frames: In<SensorFrame>,
    fixes: In<HumanFix>,
}

pub struct Wearable {
    alerts: In<Alert>,
    guides: In<GuidePath>,
    directives: In<Directive>,
    choices: In<HumanChoice>,
    motion: Option<Motion>,
    choice_out: Out<HumanChoice>,
    state: WearableState,
    keypad: Keypad,
}

impl Wearable {
    /// `map` checks redirect goals (`WearableState::check`); `with_motion`
    /// also follows the robots and the person (the web page's map).
    pub fn open(node: &StageNode, map: Option<Map>, with_motion: bool) -> Result<Self, IpcError> {
        let motion = if with_motion {
            Some(Motion {
                frames: In::new(node)?,
                fixes: In::new(node)?,
            })
        } else {
            None
        };
        Ok(Self {
            alerts: In::new(node)?,
            guides: In::new(node)?,
            directives: In::new(node)?,
            choices: In::new(node)?,
            motion,
            choice_out: Out::new(node)?,
            state: WearableState::new(map),
            keypad: Keypad::default(),
        })
    }

    pub fn state(&self) -> &WearableState {
        &self.state
    }

    /// Reads what came in since the last call.
    pub fn poll(&mut self) -> Result<Polled, IpcError> {
        let mut p = Polled::default();
        while let Some(a) = self.alerts.receive()? {
            p.display |= self.state.on_alert(a.payload());
        }
        while let Some(g) = self.guides.receive()? {
            p.display |= self.state.on_guide(g.payload());
        }
        while let Some(d) = self.directives.receive()? {
            p.display |= self.state.on_directive(d.payload());
        }
        while let Some(c) = self.choices.receive()? {
            p.display |= self.state.on_choice(c.payload());
        }
        if let Some(m) = &self.motion {
            while let Some(f) = m.frames.receive()? {
                self.state.on_frame(f.payload());
                p.motion = true;
            }
            while let Some(x) = m.fixes.receive()? {
                self.state.on_fix(x.payload());
                p.motion = true;
            }
        }
        Ok(p)
    }

    /// The terminal's screen.
    pub fn display(&self) -> String {
        self.state.display()
    }

    /// One line the person typed on the terminal (keypad: `w`, `r` then
    /// `x y`, `l`): what to show them (a prompt, the choice that was sent,
    /// or why it was not).
    pub fn line(&mut self, line: &str) -> Result<String, IpcError> {
        let Some(alert_id) = self.state.alert().map(|a| a.id) else {
            return Ok("(no alert to answer)".into());
        };
        match self.keypad.line(line) {
            KeyOutcome::Prompt(p) => Ok(p),
            KeyOutcome::Choice(c) => match self.state.check(alert_id, &c) {
                Ok(()) => {
                    self.send(alert_id, &c)?;
                    Ok(hmi::format_choice_sent(&c))
                }
                Err(e) => Ok(format!("not sent: {e}")),
            },
        }
    }

    /// A choice the web page posted: checked, then sent.
    pub fn answer(&mut self, req: &ChoiceRequest) -> Result<Answer, ChoiceError> {
        let choice = req.choice()?;
        self.state.check(req.alert_id, &choice)?;
        self.send(req.alert_id, &choice)
            .map_err(|e| ChoiceError::NotSent(e.to_string()))?;
        Ok(*self.state.answer().expect("record_sent set it"))
    }

    fn send(&mut self, alert_id: u64, c: &Choice) -> Result<(), IpcError> {
        let (code, goal) = match c {
            Choice::Wait => (CHOICE_WAIT, [0.0, 0.0]),
            Choice::Redirect { goal } => (CHOICE_REDIRECT, [goal.x, goal.y]),
            Choice::RoleReversal { .. } => (CHOICE_ROLE_REVERSAL, [0.0, 0.0]),
        };
        let (seq, t_sim) = self.state.stamp();
        let sent_ns = monotonic_ns();
        self.choice_out.publish(|m| {
            *m = HumanChoice {
                header: Header {
                    seq,
                    t_sim,
                    t_origin_ns: sent_ns,
                    publisher: StageId::Hmi as u32,
                    ..Header::default()
                },
                alert_id,
                choice: code,
                _pad: 0,
                goal,
            };
        })?;
        self.state.record_sent(alert_id, *c, sent_ns);
        Ok(())
    }
}
