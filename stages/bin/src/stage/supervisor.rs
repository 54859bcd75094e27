//! The supervisor stage: `PlannerStatus` (+ the newest `SensorFrame`,
//! `HumanFix` and `HumanChoice`) → `Directive` every cycle, `Alert` and
//! `GuidePath` when they change (DESIGN section 6). Every protocol
//! transition is logged with its cause and sim time.
//!
//! Swap: an episode in progress is handed over. Each `Directive` carries
//! the protocol state (state, episode, directive id and kind, the alert's
//! triggers, since when the state holds, the rejoin hold); a replacement in
//! shadow mode reads the active process's newest `Directive` from an
//! earlier frame every cycle and adopts it (`Supervisor::adopt`) before its
//! own step, so at takeover it continues the episode: a wait keeps waiting
//! (same directive id), a route keeps its path, a role reversal its guide
//! path, and the next alert gets the next episode number. The trigger
//! windows and the person's path are rebuilt from live input during shadow
//! mode (and reset at the end of each episode anyway); the stall window of
//! an adopted execution restarts (a stall is seen at most `stall_window_s`
//! later, never earlier). Adoptions are logged as "supervisor (shadow): ...
//! (adopted from the active process)".

use anyhow::Context;
use std::path::Path;
use tandem_map::{Map, Shape};
use tandem_pipeline::*;
use tandem_supervisor::{
    Alert as AlertOut, Choice, Diagnostics, Directive as DirectiveOut, DirectiveKind, Observation,
    ProtocolRecord, ProtocolSnapshot, State, Supervisor, TriggerSet, Vec2, Waypoints,
};

fn shape_of(o: &ObstacleMsg) -> Shape {
    let center = Vec2::new(o.center[0], o.center[1]);
    if o.kind == OBSTACLE_BOX {
        Shape::Box {
            center,
            half_extents: Vec2::new(o.size[0], o.size[1]),
            angle: o.angle,
        }
    } else {
        Shape::Disc {
            center,
            radius: o.size[0],
        }
    }
}

/// The protocol fields of a Directive (everything but the header): the
/// handover state is stored again only when one of them changed, which is
/// at transitions only.
fn same_state(a: &Directive, b: &Directive) -> bool {
    (
        a.id,
        a.state,
        a.episode,
        a.mode,
        a.alert_triggers,
        a.answered,
        a.n_path,
    ) == (
        b.id,
        b.state,
        b.episode,
        b.mode,
        b.alert_triggers,
        b.answered,
        b.n_path,
    ) && a.since.to_bits() == b.since.to_bits()
        && a.hold_since.to_bits() == b.hold_since.to_bits()
        && a.target == b.target
        && a.path == b.path
}

/// The protocol state the active process published on `m` (`None` for a
/// sample that does not decode; `Supervisor::adopt` checks the rest).
fn published_snapshot(m: &Directive) -> Option<ProtocolSnapshot> {
    let state = State::from_code(m.state)?;
    let n = (m.n_path as usize).min(MAX_PATH);
    let mut pts = [Vec2::zeros(); MAX_PATH];
    for (q, p) in pts.iter_mut().zip(&m.path[..n]) {
        *q = Vec2::new(p[0], p[1]);
    }
    let path = Waypoints::from_route(&pts[..n]);
    let kind = match m.mode {
        MODE_FOLLOW => DirectiveKind::Follow,
        MODE_WAIT => DirectiveKind::Wait {
            target: Vec2::new(m.target[0], m.target[1]),
        },
        MODE_TRACK => DirectiveKind::Track { path },
        MODE_LEAD => DirectiveKind::Lead { path },
        _ => return None,
    };
    if m.alert_triggers > 7 {
        return None;
    }
    Some(ProtocolSnapshot::from_published(
        state,
        m.episode,
        u32::try_from(m.id).ok()?,
        kind,
        TriggerSet::from_bits(m.alert_triggers as u8),
        m.since,
        m.hold_since.is_finite().then_some(m.hold_since),
        m.answered != 0,
    ))
}

/// While in shadow mode: the active process's newest `Directive` from a
/// frame before the one being processed (that process has stepped on it;
/// a sample of the current frame or later is kept for the next cycle).
#[derive(Default)]
struct ActiveOutput {
    ready: Option<Directive>,
    ahead: Option<Directive>,
}

impl ActiveOutput {
    fn read(&mut self, input: &In<Directive>, my_epoch: u32, seq: u64) -> Option<&Directive> {
        if self.ahead.is_some_and(|a| a.header.seq < seq) {
            self.ready = self.ahead.take();
        }
        while let Ok(Some(s)) = input.receive() {
            let m = *s.payload();
            if m.header.epoch >= my_epoch {
                continue;
            }
            let slot = if m.header.seq < seq {
                &mut self.ready
            } else {
                &mut self.ahead
            };
            if slot.is_none_or(|o| o.header.seq <= m.header.seq) {
                *slot = Some(m);
            }
        }
        self.ready.as_ref()
    }
}

/// The run's `protocol.jsonl` (`ProtocolRecord`s), appended at
/// transitions only; without an output folder nothing is recorded.
struct ProtocolLog {
    file: Option<std::fs::File>,
}

impl ProtocolLog {
    fn open(out: Option<&Path>) -> Self {
        let file = out.and_then(|dir| {
            let path = dir.join("protocol.jsonl");
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&path)
                .map_err(|e| tracing::error!("cannot open {}: {e}", path.display()))
                .ok()
        });
        Self { file }
    }

    /// One line, written with one `write` (O_APPEND keeps the lines of the
    /// run's processes whole).
    fn write(&mut self, record: &ProtocolRecord) {
        use std::io::Write;
        let Some(file) = self.file.as_mut() else {
            return;
        };
        let mut line = serde_json::to_string(record).unwrap_or_default();
        line.push('\n');
        if let Err(e) = file.write_all(line.as_bytes()) {
            tracing::error!("protocol.jsonl: {e}");
        }
    }
}

pub struct SupervisorStage {
    sup: Supervisor,
    frames: In<SensorFrame>,
    fixes: In<HumanFix>,
    choices: In<HumanChoice>,
    directive_out: Out<Directive>,
    alert_out: Out<Alert>,
    guide_out: Out<GuidePath>,
    /// A swap replacement mirrors the active process until it has published.
    active_directives: Option<In<Directive>>,
    active_out: ActiveOutput,
    /// The newest Directive published, and the one last exported as the
    /// handover state (`export_state`: its bytes).
    published: Option<Directive>,
    exported: Option<Directive>,
    /// A restart (an active process with a raised epoch) continues the
    /// episode of the process before it from its last stored Directive
    /// (`import_state`), at its first step.
    resume: Option<Directive>,
    adopt_errors: u64,
    records: ProtocolLog,
    fg: SeqGuard,
    xg: SeqGuard,
    cg: SeqGuard,
    frame: Option<SensorFrame>,
    fix: Option<HumanFix>,
    extra: Vec<Shape>,
    extra_key: Vec<[f64; 2]>,
}

/// One step's protocol output, for `publish`.
pub struct Step {
    state: u32,
    d: DirectiveOut,
    alert: Option<AlertOut>,
    /// A guide path to publish: points, their count, how many are driven.
    guide: Option<([[f64; 2]; MAX_PATH], usize, usize)>,
    snap: ProtocolSnapshot,
    diagnostics: Diagnostics,
}

impl SupervisorStage {
    /// `rt` tells whether this process starts active or as a swap's shadow
    /// and the run's output folder (the protocol log).
    pub fn new(cfg: tandem_supervisor::Config, map: Map, rt: &Runtime) -> anyhow::Result<Self> {
        let node = &rt.node;
        Ok(Self {
            sup: Supervisor::new(cfg, map).context("supervisor config")?,
            frames: In::<SensorFrame>::new(node)?,
            fixes: In::<HumanFix>::new(node)?,
            choices: In::<HumanChoice>::new(node)?,
            directive_out: Out::<Directive>::new(node)?,
            alert_out: Out::<Alert>::new(node)?,
            guide_out: Out::<GuidePath>::new(node)?,
            active_directives: if rt.active() {
                None
            } else {
                Some(In::<Directive>::new(node)?)
            },
            active_out: ActiveOutput::default(),
            published: None,
            exported: None,
            resume: None,
            adopt_errors: 0,
            records: ProtocolLog::open(rt.args.out.as_deref()),
            fg: SeqGuard::default(),
            xg: SeqGuard::default(),
            cg: SeqGuard::default(),
            frame: None,
            fix: None,
            extra: Vec::with_capacity(MAX_OBSTACLES),
            extra_key: Vec::with_capacity(MAX_OBSTACLES),
        })
    }

    /// While in shadow mode: adopt the active process's protocol state of
    /// an earlier frame before this step.
    fn mirror_active(&mut self, cycle: &Cycle<'_>, seq: u64) {
        let Some(input) = &self.active_directives else {
            return;
        };
        let Some(m) = self.active_out.read(input, cycle.epoch(), seq) else {
            return;
        };
        let adopted = published_snapshot(m)
            .ok_or(tandem_supervisor::SupervisorError::BadSnapshot(
                "undecodable Directive sample",
            ))
            .and_then(|s| self.sup.adopt(&s));
        if let Err(e) = adopted {
            self.adopt_errors += 1;
            if self.adopt_errors.is_power_of_two() {
                tracing::warn!(
                    shadow = true,
                    frame = m.header.seq,
                    "not adopting frame {}: {e} ({} so far)",
                    m.header.seq,
                    self.adopt_errors
                );
            }
        }
    }

    /// After a restart: continue the episode of the stored Directive.
    fn resume_stored(&mut self) {
        let Some(last) = self.resume.take() else {
            return;
        };
        let adopted = published_snapshot(&last)
            .ok_or(tandem_supervisor::SupervisorError::BadSnapshot(
                "undecodable stored Directive",
            ))
            .and_then(|s| self.sup.adopt(&s));
        match adopted {
            Ok(_) => {
                let state = State::from_code(last.state)
                    .map_or_else(|| format!("code {}", last.state), |s| s.name().to_string());
                tracing::info!(
                    episode = last.episode,
                    "restarted: continuing episode {} in state {state} from the \
                     process before's last Directive (frame {})",
                    last.episode,
                    last.header.seq
                );
                self.records.write(&ProtocolRecord::Resumed {
                    pid: std::process::id(),
                    episode: last.episode,
                    state,
                    frame: last.header.seq,
                });
            }
            Err(e) => tracing::warn!("restarted: not continuing the stored state: {e}"),
        }
    }

    /// The person's answer to the open alert, if one came this cycle:
    /// the first valid one (answers to another alert, repeated or later
    /// ones are rejected; two wearables may answer in the same cycle).
    fn read_choice(&mut self, cycle: &mut Cycle<'_>) -> Option<Choice> {
        let mut choice = None;
        let open_episode = self.sup.alert().map(|a| a.episode as u64);
        while let Ok(Some(c)) = self.choices.receive() {
            let c = *c.payload();
            if self.cg.accept(&c.header).is_err()
                || Some(c.alert_id) != open_episode
                || choice.is_some()
            {
                cycle.reject();
                continue;
            }
            choice = match c.choice {
                CHOICE_WAIT => Some(Choice::Wait),
                CHOICE_REDIRECT => Some(Choice::Redirect {
                    goal: Vec2::new(c.goal[0], c.goal[1]),
                }),
                CHOICE_ROLE_REVERSAL => Some(Choice::RoleReversal { goal: None }),
                _ => None,
            };
        }
        choice
    }

    fn publish_alert(&mut self, header: Header, a: &AlertOut) {
        let r = self.alert_out.publish(|m| {
            m.header = header;
            m.id = a.episode as u64;
            m.trigger = a.kind.code();
            m.choices = a.choices.iter().fold(0, |acc, c| acc | (1 << c.code()));
            m._pad = 0;
            m.text = [0; ALERT_TEXT];
            m.set_text(a.message);
        });
        if let Err(e) = r {
            tracing::warn!("publishing: {e}");
        }
    }

    fn publish_guide(
        &mut self,
        header: Header,
        id: u32,
        path: &[[f64; 2]; MAX_PATH],
        n: usize,
        n_driven: usize,
    ) {
        let r = self.guide_out.publish(|g| {
            g.header = header;
            g.id = id as u64;
            g.n_path = n as u32;
            g.n_driven = n_driven as u32;
            g.path = *path;
        });
        if let Err(e) = r {
            tracing::warn!("publishing: {e}");
        }
    }

    /// The directive with the protocol state a shadow or a restarted
    /// process adopts, and the signals the triggers judged; kept as
    /// `published` for `export_state`.
    fn publish_directive(&mut self, header: Header, step: &Step) {
        let Step {
            state,
            d,
            snap,
            diagnostics: g,
            ..
        } = step;
        let mut published: Option<Directive> = None;
        let r = self.directive_out.publish(|m| {
            m.header = header;
            m.id = d.id as u64;
            m.state = *state;
            m.episode = snap.episode;
            m.since = snap.since;
            m.hold_since = snap.hold_since.unwrap_or(f64::NEG_INFINITY);
            m.alert_triggers = snap.alert_triggers.bits() as u32;
            m.answered = snap.answered as u32;
            m.d_cost = g.judged_cost;
            m.d_cost_median = g.cost_median.unwrap_or(f64::NAN);
            m.j_passage = g.passage_cost;
            m.d_prog_m = g.progress_m.unwrap_or(f64::NAN);
            m.target = [0.0; 2];
            m.n_path = 0;
            let path: &[Vec2] = match &d.kind {
                DirectiveKind::Follow => {
                    m.mode = MODE_FOLLOW;
                    &[]
                }
                DirectiveKind::Wait { target } => {
                    m.mode = MODE_WAIT;
                    m.target = [target.x, target.y];
                    &[]
                }
                DirectiveKind::Track { path } => {
                    m.mode = MODE_TRACK;
                    path.as_slice()
                }
                DirectiveKind::Lead { path } => {
                    m.mode = MODE_LEAD;
                    path.as_slice()
                }
            };
            for (i, p) in path.iter().take(MAX_PATH).enumerate() {
                m.path[i] = [p.x, p.y];
            }
            m.n_path = path.len().min(MAX_PATH) as u32;
            published = Some(*m);
        });
        if let Err(e) = r {
            tracing::warn!("publishing: {e}");
        }
        if published.is_some() {
            self.published = published;
        }
    }
}

impl Stage for SupervisorStage {
    type Input = PlannerStatus;
    type Output = Step;
    const NAME: &'static str = "supervisor";

    fn process(&mut self, cycle: &mut Cycle<'_>, status: &PlannerStatus) -> Option<Step> {
        self.mirror_active(cycle, status.header.seq);
        self.resume_stored();
        if let Ok((Some(f), _)) = self.frames.newest(&mut self.fg) {
            self.frame = Some(*f.payload());
        }
        if let Ok((Some(x), _)) = self.fixes.newest(&mut self.xg) {
            self.fix = Some(*x.payload());
        }
        let (Some(f), Some(_)) = (self.frame.as_ref(), self.fix.as_ref()) else {
            return None;
        };
        // Static obstacles that appeared at run time go into the routes.
        let changed = extra_obstacles_changed(f, &mut self.extra, &mut self.extra_key);
        if changed {
            self.sup.set_extra_obstacles(&self.extra);
        }
        let choice = self.read_choice(cycle);
        let (Some(f), Some(x)) = (self.frame.as_ref(), self.fix.as_ref()) else {
            return None;
        };
        let obs = observation(status, f, x, choice);
        let out = match self.sup.step(&obs) {
            Ok(o) => o,
            Err(e) => {
                tracing::warn!(
                    t_sim = status.header.t_sim,
                    "rejected observation at t = {:.2}: {e}",
                    status.header.t_sim
                );
                cycle.reject();
                return None;
            }
        };
        if let Some(a) = &out.new_alert {
            tracing::info!(
                shadow = !cycle.active(),
                episode = a.episode,
                kind = a.kind.name(),
                "alert {} ({}) at t = {:.2} s: {}",
                a.episode,
                a.kind.name(),
                a.t_sim,
                out.diagnostics
            );
        }
        let state = out.state.code();
        let d = *out.directive;
        let alert = out.new_alert;
        let diagnostics = out.diagnostics;
        let guide: Option<([[f64; 2]; MAX_PATH], usize, usize)> = if out.guide_changed {
            out.guide_path.map(|g| {
                let mut a = [[0.0; 2]; MAX_PATH];
                for (i, p) in g.iter().take(MAX_PATH).enumerate() {
                    a[i] = [p.x, p.y];
                }
                (a, g.len().min(MAX_PATH), out.guide_driven.min(MAX_PATH))
            })
        } else {
            None
        };
        cycle.set_detail(state as u64, self.sup.episodes() as u64);
        let shadow = !cycle.active();
        for t in self.sup.drain_log() {
            tracing::info!(shadow, "{t}");
            self.records
                .write(&ProtocolRecord::transition(&t, std::process::id(), shadow));
        }
        let snap = self.sup.snapshot();
        Some(Step {
            state,
            d,
            alert,
            guide,
            snap,
            diagnostics,
        })
    }

    fn publish(
        &mut self,
        cycle: &mut Cycle<'_>,
        status: &PlannerStatus,
        step: Step,
    ) -> Result<(), IpcError> {
        let header = cycle.stamp_out(&status.header);
        if let Some(a) = &step.alert {
            self.publish_alert(header, a);
        }
        if let Some((path, n, n_driven)) = &step.guide {
            self.publish_guide(header, step.d.id, path, *n, *n_driven);
        }
        self.publish_directive(header, &step);
        Ok(())
    }

    fn took_over(&mut self, _cycle: &mut Cycle<'_>) {
        // This process's own samples are the protocol from here on.
        self.active_directives = None;
    }

    /// The newest Directive's bytes, when its protocol state changed.
    fn export_state(&mut self, out: &mut Vec<u8>) -> bool {
        let Some(d) = self.published else {
            return false;
        };
        if self.exported.is_some_and(|e| same_state(&e, &d)) {
            return false;
        }
        self.exported = Some(d);
        // SAFETY: `Directive` is `#[repr(C)]` plain numbers (`Message`);
        // its bytes are read back only by a process of the same layout
        // version (the state file's header).
        let bytes = unsafe {
            std::slice::from_raw_parts(
                (&d as *const Directive).cast::<u8>(),
                std::mem::size_of::<Directive>(),
            )
        };
        out.extend_from_slice(bytes);
        true
    }

    /// A stored Directive, continued at the first step (`resume_stored`).
    fn import_state(&mut self, state: &[u8]) -> Result<(), String> {
        if state.len() != std::mem::size_of::<Directive>() {
            return Err(format!(
                "{} bytes, a Directive has {}",
                state.len(),
                std::mem::size_of::<Directive>()
            ));
        }
        // SAFETY: the length matches and every bit pattern is a valid
        // `Directive` (`Message`); the read is unaligned-safe.
        self.resume = Some(unsafe { std::ptr::read_unaligned(state.as_ptr().cast::<Directive>()) });
        Ok(())
    }
}

/// Whether the static obstacles sensed in `f` differ from those in
/// `extra` (keyed by centre); if so `extra` holds them now.
fn extra_obstacles_changed(
    f: &SensorFrame,
    extra: &mut Vec<Shape>,
    extra_key: &mut Vec<[f64; 2]>,
) -> bool {
    let sensed = f
        .obstacles
        .iter()
        .take((f.n_obstacles as usize).min(MAX_OBSTACLES));
    let static_now = sensed.filter(|o| o.velocity == [0.0, 0.0]);
    if static_now
        .clone()
        .map(|o| o.center)
        .eq(extra_key.iter().copied())
    {
        return false;
    }
    extra.clear();
    extra_key.clear();
    for o in static_now {
        extra.push(shape_of(o));
        extra_key.push(o.center);
    }
    true
}

/// What the supervisor's step sees: the person's fix, the team from the
/// frame, the planner's status and the person's choice.
fn observation(
    status: &PlannerStatus,
    f: &SensorFrame,
    x: &HumanFix,
    choice: Option<Choice>,
) -> Observation {
    let n = (f.n_robots as usize).clamp(1, MAX_ROBOTS);
    let center = f.robots[..n]
        .iter()
        .map(|r| Vec2::new(r.position[0], r.position[1]))
        .sum::<Vec2>()
        / n as f64;
    let center_v = f.robots[..n]
        .iter()
        .map(|r| Vec2::new(r.velocity[0], r.velocity[1]))
        .sum::<Vec2>()
        / n as f64;
    // The bar's ends: the outer robots (the team's first and last).
    let bar = [
        Vec2::new(f.robots[0].position[0], f.robots[0].position[1]),
        Vec2::new(f.robots[n - 1].position[0], f.robots[n - 1].position[1]),
    ];
    Observation {
        t_sim: status.header.t_sim,
        human: Vec2::new(x.position[0], x.position[1]),
        human_velocity: Vec2::new(x.velocity[0], x.velocity[1]),
        human_status_ok: x.status == FIX_OK,
        formation_center: center,
        formation_velocity: center_v,
        bar,
        planner_cost: status.cost_total,
        planner_cost_tracking: status.cost_tracking,
        planner_failed: status.failure != 0,
        planner_fallback: status.fallback != 0,
        tracking_error: status.tracking_error,
        choice,
    }
}
