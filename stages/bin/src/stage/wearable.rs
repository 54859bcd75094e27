//! The wearable's side of the run (the `tandem-hmi` process is a terminal
//! around it): it follows the supervisor's alerts, guide paths and
//! directives, shows them (`tandem_supervisor::hmi`), and sends the
//! person's choice for the open alert on `HumanChoice`.

use tandem_pipeline::*;
use tandem_supervisor::hmi::{self, KeyOutcome, Keypad};
use tandem_supervisor::{Choice, TriggerKind, TriggerSet, Vec2};

pub struct Wearable {
    alerts: In<Alert>,
    guides: In<GuidePath>,
    directives: In<Directive>,
    choice_out: Out<HumanChoice>,
    /// The open alert and its id on the wire.
    alert: Option<(tandem_supervisor::Alert, u64)>,
    guide: Vec<Vec2>,
    state: u32,
    keypad: Keypad,
    /// The newest directive's frame and sim time (a choice is stamped
    /// with them).
    seq: u64,
    t_sim: f64,
}

impl Wearable {
    pub fn open(node: &StageNode) -> Result<Self, IpcError> {
        Ok(Self {
            alerts: In::new(node)?,
            guides: In::new(node)?,
            directives: In::new(node)?,
            choice_out: Out::new(node)?,
            alert: None,
            guide: Vec::new(),
            state: u32::MAX,
            keypad: Keypad::default(),
            seq: 0,
            t_sim: 0.0,
        })
    }

    /// Reads what the supervisor sent; true when the display changed.
    pub fn poll(&mut self) -> Result<bool, IpcError> {
        let mut changed = false;
        while let Some(a) = self.alerts.receive()? {
            let a = *a.payload();
            let kind = TriggerKind::from_code(a.trigger).unwrap_or(TriggerKind::DCost);
            let mut set = TriggerSet::default();
            set.insert(kind);
            self.alert = Some((
                tandem_supervisor::Alert::new(a.id as u32, a.header.t_sim, kind, set),
                a.id,
            ));
            changed = true;
        }
        while let Some(g) = self.guides.receive()? {
            let g = g.payload();
            let n = (g.n_path as usize).min(MAX_PATH);
            self.guide = g.path[..n].iter().map(|p| Vec2::new(p[0], p[1])).collect();
            changed = true;
        }
        while let Some(d) = self.directives.receive()? {
            let d = d.payload();
            self.t_sim = d.header.t_sim;
            self.seq = d.header.seq;
            if d.state != self.state {
                self.state = d.state;
                if self.state == STATE_FOLLOWING {
                    // Back to following: the episode is over.
                    self.alert = None;
                    self.guide.clear();
                }
                changed = true;
            }
        }
        Ok(changed)
    }

    /// The display: sim time, the team's state, the alert and its choices,
    /// the guide path.
    pub fn display(&self) -> String {
        let g = (!self.guide.is_empty()).then_some(self.guide.as_slice());
        format!(
            "\n--- t = {:.1} s, team state: {} ---\n{}",
            self.t_sim,
            SupervisorState::from_code(self.state as u64).name(),
            hmi::format_display(self.alert.as_ref().map(|a| &a.0), g)
        )
    }

    /// One line the person typed: what to show them (a prompt, or the
    /// choice that was sent for the open alert).
    pub fn line(&mut self, line: &str) -> Result<String, IpcError> {
        let Some((_, alert_id)) = self.alert.as_ref() else {
            return Ok("(no alert to answer)".into());
        };
        let alert_id = *alert_id;
        match self.keypad.line(line) {
            KeyOutcome::Prompt(p) => Ok(p),
            KeyOutcome::Choice(c) => {
                self.send(&c, alert_id)?;
                Ok(hmi::format_choice_sent(&c))
            }
        }
    }

    fn send(&self, c: &Choice, alert_id: u64) -> Result<(), IpcError> {
        let (code, goal) = match c {
            Choice::Wait => (CHOICE_WAIT, [0.0, 0.0]),
            Choice::Redirect { goal } => (CHOICE_REDIRECT, [goal.x, goal.y]),
            Choice::RoleReversal { .. } => (CHOICE_ROLE_REVERSAL, [0.0, 0.0]),
        };
        let (seq, t_sim) = (self.seq, self.t_sim);
        self.choice_out.publish(|m| {
            *m = HumanChoice {
                header: Header {
                    seq,
                    t_sim,
                    t_origin_ns: monotonic_ns(),
                    publisher: StageId::Hmi as u32,
                    ..Header::default()
                },
                alert_id,
                choice: code,
                _pad: 0,
                goal,
            };
        })
    }
}
