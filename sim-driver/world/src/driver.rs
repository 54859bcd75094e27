//! The sim-driver's loop (the `sim-driver` process is a short main around
//! it): per tick, the scripted person answers the alerts that are due, the
//! world is measured and the `SensorFrame` published; the driver collects
//! what the stages sent (commands, statuses, fixes, alerts, guide paths,
//! directives) until the frame's command came (lockstep) or the next tick
//! is due (realtime); then it applies the newest valid command (braking
//! when none is fresher than `command_timeout_periods`) and steps the
//! world. At the end it writes `world.json`, `trace.json` and its report.

use crate::metrics::{MachineStalls, Recorder};
use crate::scenario::{ChoiceName, Scenario};
use crate::world::{Drive, World};
use crate::Vec2;
use anyhow::{Context, Result};
use std::time::Duration;
use tandem_pipeline::clock::{monotonic_ns, sleep_until_ns, TickTimer};
use tandem_pipeline::iceoryx2::prelude::{CallbackProgression, SignalHandlingMode, WaitSetBuilder};
use tandem_pipeline::iceoryx2::waitset::WaitSet;
use tandem_pipeline::latency::LatencySet;
use tandem_pipeline::machine::StallProbe;
use tandem_pipeline::process::{self_cpu_ns, thread_cpu_ns};
use tandem_pipeline::runtime::{write_stage_report, SeqGuard};
use tandem_pipeline::*;

/// What a run of the driver needs beyond the scenario.
#[derive(Clone, Debug)]
pub struct DriverOptions {
    pub stage: StageArgs,
    pub seed: u64,
    /// End after this much sim time (default: the scenario's).
    pub duration: Option<f64>,
    /// A supervisor is part of the run: in lockstep, also wait for its
    /// `Directive` of each frame.
    pub supervisor: bool,
    /// Lockstep with a recorder: publish frame k+1 only after the
    /// recorder's `RecorderMark` of frame k. A recorder silent for
    /// [`RECORDER_WAIT_MS`] is not waited for until its next mark, so a dead
    /// one costs the run one such pause (less than the stages' 1 s
    /// lockstep input deadline).
    pub await_recorder: bool,
    /// Never apply a command older than this many periods.
    pub command_timeout_periods: u64,
    /// Lockstep: give up waiting for a frame's command after this long.
    pub lockstep_timeout_ms: u64,
    /// Realtime under `SCHED_FIFO`: the machine stall probe's period, ms
    /// (0: off).
    pub machine_probe_ms: f64,
    /// Keep running this long after the task completed, seconds.
    pub linger_s: f64,
}

/// The simulated person does what an answer asks of them: stand for a
/// wait, walk on to their own goal after a redirect (`goal` is the
/// team's), follow the guide path behind the team in a role reversal.
fn act_on_choice(person: &mut crate::person::Person, choice: u32, goal: Vec2, t: f64) {
    match choice {
        CHOICE_WAIT => person.wait(t),
        CHOICE_REDIRECT => person.redirect(goal),
        CHOICE_ROLE_REVERSAL => person.follow_guide(),
        _ => {}
    }
}

/// Lockstep: how long a frame waits for the recorder's mark once the
/// stages have answered, ms (the mark normally follows the command within
/// a millisecond).
pub const RECORDER_WAIT_MS: u64 = 250;

/// An answer of the scripted person, due at `due_s`.
struct PendingAnswer {
    due_s: f64,
    alert_id: u64,
    choice: ChoiceName,
}

/// The services the driver reads and writes.
struct Ports {
    frame_out: Out<SensorFrame>,
    choice_out: Out<HumanChoice>,
    cmd_in: In<Command>,
    status_in: In<PlannerStatus>,
    fix_in: In<HumanFix>,
    alert_in: In<Alert>,
    guide_in: In<GuidePath>,
    directive_in: In<Directive>,
    /// Answers from a wearable (and our own scripted ones, skipped).
    choice_in: In<HumanChoice>,
    mark_in: In<RecorderMark>,
    /// Realtime: wakes the WaitSet at the next tick (see `await_command`).
    timer: TickTimer,
}

impl Ports {
    fn open(node: &StageNode) -> Result<Self> {
        Ok(Self {
            frame_out: Out::new(node)?,
            choice_out: Out::new(node)?,
            cmd_in: In::new(node)?,
            status_in: In::new(node)?,
            fix_in: In::new(node)?,
            alert_in: In::new(node)?,
            guide_in: In::new(node)?,
            directive_in: In::new(node)?,
            choice_in: In::new(node)?,
            mark_in: In::new(node)?,
            timer: TickTimer::new().context("creating the tick timer (timerfd)")?,
        })
    }
}

/// What the driver knows of the stages between ticks.
#[derive(Default)]
struct Seen {
    cmd_guard: SeqGuard,
    newest_cmd: Option<Command>,
    first_command: bool,
    directive_seq: Option<u64>,
    /// The recorder's newest mark; whether the run waits for it; whether
    /// it went silent (not waited for until its next mark).
    recorder_mark: Option<u64>,
    recorder_awaited: bool,
    recorder_silent: bool,
    directive_mode: u32,
    supervisor_state: u32,
    answered: Vec<u64>,
    /// Alerts the person has answered (scripted or on a wearable): the
    /// first answer wins, as in the supervisor.
    replied: Vec<u64>,
    /// Alerts whose answer timeout's default the person is following.
    timed_out: Vec<u64>,
    /// The supervisor (by its newest directive) takes an answer now.
    accepting_answers: bool,
    pending: Vec<PendingAnswer>,
    lockstep_misses: u64,
    /// The lead (directive id) whose guide path the person follows.
    guide_id: Option<u64>,
}

pub struct Driver {
    opts: DriverOptions,
    world: World,
    rec: Recorder,
    rt: Runtime,
    probe: Option<StallProbe>,
    seen: Seen,
    velocities: Vec<Vec2>,
    period_ns: u64,
    start_ns: u64,
    duration: f64,
    completed_at: Option<f64>,
    braked: Option<BrakeToRest>,
    /// This process's and the tick loop thread's CPU time when the first
    /// tick was due, ns.
    cpu_at_start_ns: (u64, u64),
}

/// The robots braked to rest after the run was stopped from outside.
#[derive(serde::Serialize)]
struct BrakeToRest {
    /// Sim time of the stop and of rest, seconds.
    from_t: f64,
    rest_t: f64,
    /// The fastest robot's speed at the stop and at the end, m/s.
    speed_before_mps: f64,
    speed_after_mps: f64,
    /// Where the robots came to rest.
    robots: Vec<[f64; 2]>,
    /// Whether the team touched anything while braking.
    contact: bool,
}

/// Runs `scenario` to its end and writes the outputs.
pub fn run(scenario: Scenario, opts: DriverOptions) -> Result<()> {
    let (driver, ports) = Driver::new(scenario, opts)?;
    driver.run(&ports)
}

impl Driver {
    fn new(scenario: Scenario, opts: DriverOptions) -> Result<(Self, Ports)> {
        let duration = opts.duration.unwrap_or(scenario.duration_s);
        let rate = opts.stage.rate;
        let world = World::new(scenario, rate, opts.seed).context("building the world")?;
        let rec = Recorder::new(&world.scenario.name, opts.seed);
        let rt = Runtime::new(StageId::SimDriver, opts.stage.clone())?;
        let probe = start_machine_probe(&opts);
        let ports = Ports::open(&rt.node)?;
        let n = world.robots.len();
        let driver = Self {
            world,
            rec,
            rt,
            probe,
            seen: Seen {
                directive_mode: MODE_FOLLOW,
                recorder_awaited: opts.await_recorder && opts.stage.clock == ClockMode::Lockstep,
                ..Seen::default()
            },
            velocities: vec![Vec2::zeros(); n],
            period_ns: (1e9 / rate) as u64,
            start_ns: monotonic_ns() + 200_000_000, // let subscribers settle
            duration,
            cpu_at_start_ns: (0, 0),
            completed_at: None,
            braked: None,
            opts,
        };
        Ok((driver, ports))
    }

    fn run(mut self, ports: &Ports) -> Result<()> {
        // Listener::timed_wait oversleeps by 8-13 ms on this VM; a WaitSet's
        // timeout is good to ~0.1 ms past the next whole millisecond.
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Svc>()
            .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
        let _cmd_guard = waitset
            .attach_notification(ports.cmd_in.listener())
            .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
        let _dir_guard = waitset
            .attach_notification(ports.directive_in.listener())
            .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
        let _mark_guard = waitset
            .attach_notification(ports.mark_in.listener())
            .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
        let _timer_guard = waitset
            .attach_notification(&ports.timer)
            .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
        while self.tick(ports, &waitset)? {}
        if self.rt.stopping() {
            self.brake_to_rest();
        }
        self.finish()
    }

    /// Stopped from outside (Ctrl-C, SIGTERM, the launcher gone): nobody
    /// commands the robots any more, so they ramp to a stop at the
    /// acceleration limit, stepped in sim time (at most `v_max / a_max`
    /// of it, without waiting for the wall clock). Recorded apart from the
    /// run's frames (`trace.json`'s `brake_to_rest`): the pipeline is gone,
    /// so these steps are not the pipeline's frames.
    fn brake_to_rest(&mut self) {
        let speed = |w: &World| {
            w.robots
                .iter()
                .map(|r| r.velocity.norm())
                .fold(0.0, f64::max)
        };
        let team = &self.world.scenario.team;
        let steps = (team.v_max_mps / team.a_max_mps2 / self.world.dt).ceil() as usize + 1;
        let (from_t, speed_before_mps) = (self.world.t, speed(&self.world));
        let mut contact = false;
        for _ in 0..steps {
            if speed(&self.world) < 1e-9 {
                break;
            }
            self.world.drive(Drive::Brake);
            self.world.advance();
            contact |= self.world.contact().any();
        }
        self.braked = Some(BrakeToRest {
            from_t,
            rest_t: self.world.t,
            speed_before_mps,
            speed_after_mps: speed(&self.world),
            robots: self
                .world
                .robots
                .iter()
                .map(|r| [r.position.x, r.position.y])
                .collect(),
            contact,
        });
    }

    /// One tick; false when the run is over.
    fn tick(&mut self, ports: &Ports, waitset: &WaitSet<ipc::Svc>) -> Result<bool> {
        let clock = self.opts.stage.clock;
        let k = self.world.k;
        let tick_ns = self.start_ns + k * self.period_ns;
        if clock == ClockMode::Realtime {
            sleep_until_ns(tick_ns);
            let woke = monotonic_ns();
            self.rec
                .tick_lateness
                .record_ns(woke.saturating_sub(tick_ns));
        }
        if k == 0 {
            self.cpu_at_start_ns = (self_cpu_ns(), thread_cpu_ns());
        }
        let t_origin = if clock == ClockMode::Realtime {
            tick_ns
        } else {
            monotonic_ns()
        };
        // The scripted person answers alerts that are due, before the frame.
        self.answer_due(ports, k, t_origin)?;
        let dbg0 = monotonic_ns();
        self.world.measure();
        publish_frame(&ports.frame_out, &self.world, k, t_origin)?;
        if k.is_multiple_of(50) && tracing::enabled!(tracing::Level::DEBUG) {
            tracing::debug!(
                "tick {k}: woke {} us after tick, published {} us after",
                dbg0.saturating_sub(tick_ns) / 1000,
                monotonic_ns().saturating_sub(tick_ns) / 1000
            );
        }
        self.rec.frame(
            &self.world,
            self.seen.supervisor_state,
            self.seen
                .newest_cmd
                .map(|c| c.kind == COMMAND_BRAKE)
                .unwrap_or(true),
        );
        let next_tick = tick_ns + self.period_ns;
        self.await_command(ports, waitset, k, next_tick)?;
        if self.rt.stopping() && self.seen.newest_cmd.is_none_or(|c| c.header.seq != k) {
            // Stopped while frame k's command was still due: the run ends
            // before step k, which is not a missed deadline.
            self.rec.drop_last_frame();
            return Ok(false);
        }
        self.step(k, tick_ns, next_tick)?;
        if self.rec.summary.task_completed && self.completed_at.is_none() {
            self.completed_at = Some(self.world.t);
        }
        let lingered = self
            .completed_at
            .is_some_and(|c| self.world.t >= c + self.opts.linger_s);
        Ok(!(self.world.t >= self.duration || lingered || self.rt.stopping()))
    }

    /// Publishes the scripted person's answers that are due by now.
    fn answer_due(&mut self, ports: &Ports, k: u64, t_origin: u64) -> Result<()> {
        let t = self.world.t;
        let mut i = 0;
        while i < self.seen.pending.len() {
            if self.seen.pending[i].due_s > t {
                i += 1;
                continue;
            }
            let a = self.seen.pending.remove(i);
            if self.seen.replied.contains(&a.alert_id) {
                // A wearable answered first.
                continue;
            }
            self.seen.replied.push(a.alert_id);
            let world = &mut self.world;
            let goal = world.scenario.answers.goal.unwrap_or(world.person.goal());
            let code = match a.choice {
                ChoiceName::Wait => CHOICE_WAIT,
                ChoiceName::Redirect => CHOICE_REDIRECT,
                ChoiceName::RoleReversal => CHOICE_ROLE_REVERSAL,
            };
            act_on_choice(&mut world.person, code, goal, t);
            let mut sent = HumanChoice::default();
            ports.choice_out.publish(|c| {
                c.header = Header {
                    seq: k,
                    t_sim: t,
                    t_origin_ns: t_origin,
                    publisher: StageId::SimDriver as u32,
                    ..Header::default()
                };
                c.alert_id = a.alert_id;
                c.choice = code;
                c._pad = 0;
                c.goal = [goal.x, goal.y];
                sent = *c;
            })?;
            self.rec.choice(&sent, t, "scripted");
        }
        Ok(())
    }

    /// Collects the stages' samples until frame `k`'s command (and, with a
    /// supervisor, its directive) came in lockstep, or until the next tick
    /// in realtime.
    fn await_command(
        &mut self,
        ports: &Ports,
        waitset: &WaitSet<ipc::Svc>,
        k: u64,
        next_tick: u64,
    ) -> Result<()> {
        let lockstep_deadline = monotonic_ns() + self.opts.lockstep_timeout_ms * 1_000_000;
        if self.opts.stage.clock == ClockMode::Realtime {
            ports
                .timer
                .arm_at(next_tick.saturating_sub(WAKE_LEAD_NS))
                .context("arming the tick timer")?;
        }
        // Lockstep: when the stages had answered frame k.
        let mut answered_ns: Option<u64> = None;
        loop {
            self.collect(ports, k)?;
            let now = monotonic_ns();
            let wait_ms = match self.opts.stage.clock {
                ClockMode::Realtime => {
                    if now >= next_tick || self.rt.stopping() {
                        return Ok(());
                    }
                    if now + WAKE_LEAD_NS >= next_tick {
                        // The timer woke us early: poll the rest, so the
                        // tick is on time.
                        std::hint::spin_loop();
                        continue;
                    }
                    // Block until a stage's event or the tick timer: a
                    // command's arrival time is exact, without polling.
                    let _ = waitset.wait_and_process_once(|_| CallbackProgression::Continue);
                    Self::drain_events(ports);
                    continue;
                }
                ClockMode::Lockstep => {
                    let cmd_ok = self.seen.cmd_guard.last_seq().is_some_and(|s| s >= k);
                    let dir_ok =
                        !self.opts.supervisor || self.seen.directive_seq.is_some_and(|s| s >= k);
                    let rec_ok = !self.seen.recorder_awaited
                        || self.seen.recorder_silent
                        || self.seen.recorder_mark.is_some_and(|s| s >= k);
                    if (cmd_ok && dir_ok && rec_ok) || self.rt.stopping() {
                        return Ok(());
                    }
                    if cmd_ok && dir_ok {
                        let answered = *answered_ns.get_or_insert(now);
                        if now >= answered + RECORDER_WAIT_MS * 1_000_000 {
                            // Only the recorder is missing (stalled or
                            // gone): the run goes on, and waits for it
                            // again once a mark comes; its losses meanwhile
                            // show as seq gaps in recorder.json.
                            tracing::warn!(
                                "the recorder sent no mark of frame {k} in \
                                 {RECORDER_WAIT_MS} ms; not waiting for it until it does"
                            );
                            self.seen.recorder_silent = true;
                            return Ok(());
                        }
                    }
                    if now >= lockstep_deadline {
                        self.seen.lockstep_misses += 1;
                        return Ok(());
                    }
                    1
                }
            };
            let _ = waitset.wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                Duration::from_millis(wait_ms),
            );
            Self::drain_events(ports);
        }
    }

    /// Consumes the events (and the timer's expiry) that woke the WaitSet,
    /// so that it blocks again until the next one.
    fn drain_events(ports: &Ports) {
        ports.cmd_in.drain_events();
        ports.directive_in.drain_events();
        ports.mark_in.drain_events();
        ports.timer.consume();
    }

    /// Everything the stages have sent since the last look.
    fn collect(&mut self, ports: &Ports, k: u64) -> Result<()> {
        self.collect_commands(ports, k)?;
        while let Some(s) = ports.mark_in.receive()? {
            let seq = s.payload().header.seq;
            self.seen.recorder_mark = Some(self.seen.recorder_mark.map_or(seq, |m| m.max(seq)));
            self.seen.recorder_silent = false;
        }
        while let Some(s) = ports.status_in.receive()? {
            self.rec.planner(s.payload());
        }
        while let Some(s) = ports.fix_in.receive()? {
            self.rec.fix(s.payload());
        }
        while let Some(s) = ports.alert_in.receive()? {
            let a = *s.payload();
            if self.seen.answered.contains(&a.id) {
                continue;
            }
            self.seen.answered.push(a.id);
            self.rec.alert(&a);
            let answers = &self.world.scenario.answers;
            // An alert without choices (a lost link) asks for no answer.
            if answers.respond && a.choices != 0 {
                self.seen.pending.push(PendingAnswer {
                    due_s: self.world.t + answers.reaction_s,
                    alert_id: a.id,
                    choice: self.world.scenario.answer_for(a.trigger),
                });
            }
        }
        self.collect_wearable_choices(ports)?;
        while let Some(s) = ports.guide_in.receive()? {
            let g = s.payload();
            // The person follows the route shown when the team took the
            // lead, behind the team; the refreshes of the same lead (the
            // path driven so far, for the wearable) do not move them.
            if self.seen.guide_id == Some(g.id) {
                continue;
            }
            self.seen.guide_id = Some(g.id);
            let n = (g.n_path as usize).min(MAX_PATH);
            let pts: Vec<String> = g.path[..n]
                .iter()
                .map(|p| format!("({:.2}, {:.2})", p[0], p[1]))
                .collect();
            tracing::info!(
                "t = {:.2} s, guide path of {n} points: {}",
                self.world.t,
                pts.join(" ")
            );
            self.world
                .person
                .set_guide(g.path[..n].iter().map(|p| Vec2::new(p[0], p[1])).collect());
        }
        while let Some(s) = ports.directive_in.receive()? {
            let d = s.payload();
            self.rec.directive(d);
            self.seen.directive_seq = Some(d.header.seq);
            self.seen.supervisor_state = d.state;
            if d.mode == MODE_FOLLOW && self.seen.directive_mode != MODE_FOLLOW {
                self.world.person.resume();
            }
            self.seen.directive_mode = d.mode;
            self.follow_timeout_default(d);
        }
        Ok(())
    }

    /// A wearable's answers: the simulated person does what they chose
    /// (only an answer to the open alert counts, and only the first, as in
    /// the supervisor; our own scripted answers come back here and are
    /// skipped).
    fn collect_wearable_choices(&mut self, ports: &Ports) -> Result<()> {
        while let Some(s) = ports.choice_in.receive()? {
            let c = *s.payload();
            if c.header.publisher == StageId::SimDriver as u32 {
                continue;
            }
            let open = self.seen.answered.last() == Some(&c.alert_id)
                && !self.seen.replied.contains(&c.alert_id)
                && self.seen.accepting_answers;
            if !open {
                tracing::info!(
                    "t = {:.2} s: a wearable's answer to alert {} ignored (not the open alert, \
                     or already answered)",
                    self.world.t,
                    c.alert_id
                );
                continue;
            }
            self.seen.replied.push(c.alert_id);
            let t = self.world.t;
            act_on_choice(
                &mut self.world.person,
                c.choice,
                Vec2::new(c.goal[0], c.goal[1]),
                t,
            );
            self.rec.choice(&c, t, "wearable");
        }
        Ok(())
    }

    /// Nobody answered and the supervisor executes its timeout default:
    /// the person, told so by the wearable, does what it asks (wait).
    fn follow_timeout_default(&mut self, d: &Directive) {
        let executing = matches!(
            d.state,
            STATE_EXECUTING_WAIT | STATE_EXECUTING_REDIRECT | STATE_EXECUTING_ROLE_REVERSAL
        );
        self.seen.accepting_answers = matches!(d.state, STATE_ALERTED | STATE_AWAITING_CHOICE)
            || (executing && d.answered == 0);
        let episode = d.episode as u64;
        if !executing
            || d.answered != 0
            || !self.seen.answered.contains(&episode)
            || self.seen.replied.contains(&episode)
            || self.seen.timed_out.contains(&episode)
        {
            return;
        }
        self.seen.timed_out.push(episode);
        let code = match d.mode {
            MODE_TRACK => CHOICE_REDIRECT,
            MODE_LEAD => CHOICE_ROLE_REVERSAL,
            _ => CHOICE_WAIT,
        };
        let t = self.world.t;
        let goal = self.world.person.goal();
        act_on_choice(&mut self.world.person, code, goal, t);
        let c = HumanChoice {
            alert_id: episode,
            choice: code,
            ..HumanChoice::default()
        };
        self.rec.choice(&c, t, "timeout");
    }

    fn collect_commands(&mut self, ports: &Ports, k: u64) -> Result<()> {
        let clock = self.opts.stage.clock;
        while let Some(s) = ports.cmd_in.receive()? {
            let c = *s.payload();
            let prev_seq = self.seen.cmd_guard.last_seq();
            if self.seen.cmd_guard.accept(&c.header).is_err() {
                continue;
            }
            if let Some(p) = prev_seq {
                self.rec.command_seq_gap(c.header.seq.saturating_sub(p + 1));
            }
            let now = monotonic_ns();
            let latency = now.saturating_sub(c.header.t_origin_ns);
            if clock == ClockMode::Realtime && latency > self.period_ns / 2 {
                // Slow (over half a period) or late: say where the time
                // went; a late one (over a period) is a warning.
                let came = late_breakdown(&c.header, now);
                let (t, frame) = (c.header.t_sim, c.header.seq);
                if latency > self.period_ns {
                    tracing::warn!(frame, "t = {t:.2} s: command of frame {frame} came {came}");
                } else {
                    tracing::info!(frame, "t = {t:.2} s: command of frame {frame} came {came}");
                }
            }
            if c.header.seq == k {
                self.rec.command_latency(latency);
            } else {
                self.rec.e2e.record_ns(latency);
            }
            self.seen.newest_cmd = Some(c);
            self.seen.first_command = true;
        }
        Ok(())
    }

    /// Applies the newest valid command for the step k -> k+1 and steps
    /// the world.
    fn step(&mut self, k: u64, tick_ns: u64, next_tick: u64) -> Result<()> {
        let timeout = self.opts.command_timeout_periods;
        let velocities = &mut self.velocities;
        let drive = match self.seen.newest_cmd {
            Some(c) if k.saturating_sub(c.header.seq) < timeout && c.kind == COMMAND_DRIVE => {
                for (i, v) in velocities.iter_mut().enumerate() {
                    *v = if i < c.n_robots as usize {
                        Vec2::new(c.velocity[i][0], c.velocity[i][1])
                    } else {
                        Vec2::zeros()
                    };
                }
                self.rec.command(velocities, k - c.header.seq);
                Drive::Velocities(velocities)
            }
            Some(c) if c.kind == COMMAND_BRAKE && k.saturating_sub(c.header.seq) < timeout => {
                velocities.iter_mut().for_each(|v| *v = Vec2::zeros());
                self.rec.command(velocities, k - c.header.seq);
                Drive::Brake
            }
            _ => {
                if self.seen.first_command {
                    self.rec.no_command();
                }
                Drive::Brake
            }
        };
        let late =
            self.seen.first_command && self.seen.newest_cmd.is_none_or(|c| c.header.seq != k);
        if let (true, Some(p)) = (late, &self.probe) {
            if let Some(stall) = p.log.longest_overlapping(tick_ns, next_tick) {
                if stall.len_ns() >= self.period_ns / 4 {
                    let ms = stall.len_ns() as f64 / 1e6;
                    self.rec.late_in_machine_stall(ms);
                    tracing::info!(
                        frame = k,
                        "t = {:.2} s: frame {k}'s command missed its period during a \
                         machine stall of {ms:.1} ms (CPU {})",
                        self.world.t,
                        stall.cpu
                    );
                }
            }
        }
        self.world.drive(drive);
        self.world.advance();

        self.rt.stats.cycles += 1;
        self.rt.stats.deadline_misses = self.rec.summary.command_stale + self.seen.lockstep_misses;
        self.rt
            .set_detail(self.rec.summary.command_stale, self.world.k);
        self.rt.poll_control_requests();
        self.rt.maybe_publish_health()?;
        Ok(())
    }

    /// The run's outputs: `world.json`, `trace.json` and the report.
    fn finish(mut self) -> Result<()> {
        self.rec.finish(&self.world);
        let wall_ns = monotonic_ns().saturating_sub(self.start_ns).max(1) as f64;
        let (process0, thread0) = self.cpu_at_start_ns;
        let s = &mut self.rec.summary;
        s.sim_driver_cpu_percent = 100.0 * self_cpu_ns().saturating_sub(process0) as f64 / wall_ns;
        s.tick_loop_cpu_percent = 100.0 * thread_cpu_ns().saturating_sub(thread0) as f64 / wall_ns;
        if let Some(p) = &self.probe {
            let st = p.log.stats();
            self.rec.summary.machine_stalls = Some(MachineStalls {
                probe_period_ms: self.opts.machine_probe_ms,
                cpus: p.cpus.len() as u32,
                count: st.count,
                max_ms: st.max_ms,
                total_ms: st.total_ms,
            });
        }
        self.rt.publish_health()?;
        let Some(dir) = &self.opts.stage.out else {
            return Ok(());
        };
        let rec = &mut self.rec;
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        std::fs::write(
            dir.join("world.json"),
            serde_json::to_vec_pretty(&rec.summary)?,
        )
        .context("writing world.json")?;
        let trace = serde_json::json!({
            "map": self.world.scenario.map,
            "appeared": self.world.appeared,
            "route": self.world.person.route(),
            "frames": rec.frames,
            "brake_to_rest": self.braked,
        });
        std::fs::write(dir.join("trace.json"), serde_json::to_vec(&trace)?)
            .context("writing trace.json")?;
        let mut lat = LatencySet::new(&[]);
        lat.items.push(std::mem::replace(
            &mut rec.e2e,
            tandem_pipeline::latency::Latency::new("e2e"),
        ));
        lat.items.push(std::mem::replace(
            &mut rec.solve,
            tandem_pipeline::latency::Latency::new("x"),
        ));
        lat.items.push(std::mem::replace(
            &mut rec.tick_lateness,
            tandem_pipeline::latency::Latency::new("x"),
        ));
        write_stage_report(
            dir,
            "sim-driver",
            StageId::SimDriver,
            std::process::id(),
            0,
            &self.rt.stats,
            &lat,
        );
        Ok(())
    }
}

/// How long before a realtime tick the timer wakes the sim-driver, which
/// then polls until the tick, ns. Waking a process from a halted vCPU
/// takes 80 µs at p50 and 130 µs at p99 on this VM (a tick timer armed
/// at the tick itself, nominal at 100 Hz); 150 µs puts nearly every tick
/// on time for under 1 % of a core of polling at 100 Hz.
const WAKE_LEAD_NS: u64 = 150_000;

/// Starts the machine stall probe where it means something: a realtime run
/// whose stages run under `SCHED_FIFO`.
fn start_machine_probe(opts: &DriverOptions) -> Option<StallProbe> {
    let st = &opts.stage;
    if st.clock != ClockMode::Realtime || st.rt_priority == 0 || opts.machine_probe_ms <= 0.0 {
        return None;
    }
    let period_ns = (opts.machine_probe_ms.clamp(0.1, 1000.0) * 1e6) as u64;
    let priority = st.rt_priority.saturating_add(10).min(99);
    match StallProbe::start(priority, period_ns, 2_000_000) {
        Ok(p) => Some(p),
        Err(e) => {
            tracing::warn!("machine stall probe not started: {e}");
            None
        }
    }
}

/// Where a late command's time went: each stage's in/out stamp after the
/// frame's tick, in ms (`-` for a stage the sample did not pass).
fn late_breakdown(h: &Header, arrival_ns: u64) -> String {
    let ms = |ns: u64| {
        if ns == 0 {
            "-".to_string()
        } else {
            format!("{:.1}", ns.saturating_sub(h.t_origin_ns) as f64 / 1e6)
        }
    };
    let mut s = format!("{} ms after its tick;", ms(arrival_ns));
    for stage in [
        StageId::SimDriver,
        StageId::Perception,
        StageId::Prediction,
        StageId::Planner,
    ] {
        let st = h.stamp(stage);
        s.push_str(&format!(
            " {} in {} out {};",
            stage.name(),
            ms(st.in_ns),
            ms(st.out_ns)
        ));
    }
    s.push_str(&format!(" epoch {}, tick at {} ns", h.epoch, h.t_origin_ns));
    s
}

fn publish_frame(out: &Out<SensorFrame>, w: &World, k: u64, t_origin: u64) -> Result<(), IpcError> {
    out.publish(|f| {
        f.header = Header {
            seq: k,
            t_sim: w.t,
            t_origin_ns: t_origin,
            epoch: 0,
            publisher: StageId::SimDriver as u32,
            stamps: Default::default(),
        };
        f.header.stamps[StageId::SimDriver as usize] = Stamp {
            in_ns: t_origin,
            out_ns: monotonic_ns(),
        };
        f.n_robots = w.robots.len() as u32;
        f.n_ranges = w.robots.len() as u32;
        f._pad = 0;
        for (i, r) in w.robots.iter().enumerate() {
            f.robots[i] = RobotState {
                position: [r.position.x, r.position.y],
                velocity: [r.velocity.x, r.velocity.y],
            };
            f.ranges[i] = match w.last_ranges[i] {
                Some((range, _)) => UwbRange {
                    robot_id: i as u32,
                    valid: 1,
                    range_m: range,
                },
                None => UwbRange {
                    robot_id: i as u32,
                    valid: 0,
                    range_m: 0.0,
                },
            };
        }
        let mut n = 0;
        for (shape, v) in w.sensed() {
            if n >= MAX_OBSTACLES {
                break;
            }
            f.obstacles[n] = match shape {
                tandem_map::Shape::Disc { center, radius } => ObstacleMsg {
                    kind: OBSTACLE_DISC,
                    _pad: 0,
                    center: [center.x, center.y],
                    size: [*radius, 0.0],
                    angle: 0.0,
                    velocity: [v.x, v.y],
                },
                tandem_map::Shape::Box {
                    center,
                    half_extents,
                    angle,
                } => ObstacleMsg {
                    kind: OBSTACLE_BOX,
                    _pad: 0,
                    center: [center.x, center.y],
                    size: [half_extents.x, half_extents.y],
                    angle: *angle,
                    velocity: [v.x, v.y],
                },
                tandem_map::Shape::Polygon { .. } => continue,
            };
            n += 1;
        }
        f.n_obstacles = n as u32;
        let front = w.front();
        f.front = [front.x, front.y];
    })
}
