//! `tandem replay FILE.mcap [--stage NAME]`: plays a recording's inputs
//! into a fresh pipeline in lockstep and compares what the stages publish
//! with what was recorded, a regression tool: change a stage, replay, diff.
//!
//! A replay driver takes the sim-driver's place. For each recorded frame k
//! it publishes the recorded inputs with their original headers (seq,
//! t_sim, epoch, publisher; the wall-clock stamps are set anew), then
//! waits for the stages' answer to frame k, as the lockstep sim-driver
//! waits for the command. Whole pipeline: the recorded `HumanChoice`s and
//! `SensorFrame` go in, and it waits for the `Command` (and, with a
//! supervisor, the `Directive`). `--stage` replays one stage's inputs only:
//!
//! | stage | inputs of frame k, in this order | waits for |
//! | --- | --- | --- |
//! | perception | SensorFrame | HumanFix |
//! | prediction | SensorFrame, HumanFix | Forecast |
//! | planner | Directives of earlier frames, SensorFrame, Forecast | Command |
//! | supervisor | HumanChoices, SensorFrame, HumanFix, PlannerStatus | Directive |
//!
//! Compared: every output channel of the replayed stages, message by
//! message in order, on the bytes of `tandem_recorder::channels::comparable`
//! (everything but `t_origin_ns`, the stage stamps and the planner's
//! measured `solve_us`). Exit status 5 when anything differs, 2 for a file
//! that is not a readable tandem recording.

use crate::exit::{bad_input, ExitCode};
use crate::launch::{binary_name, runtime_args};
use crate::output::JsonArgs;
use anyhow::{bail, Context, Result};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use tandem_pipeline::process::{alive_nodes, find_binary, remove_run_leftovers, Supervised};
use tandem_pipeline::*;
use tandem_recorder::channels::{comparable, decode, Recorded};
use tandem_recorder::reader::RecordedMessage;
use tandem_recorder::Recording;

#[derive(clap::Args, Debug, Clone)]
pub struct ReplayArgs {
    /// A recording (`recording.mcap` of a run folder).
    file: PathBuf,
    /// Replay only this stage's inputs: perception, prediction, planner or
    /// supervisor.
    #[arg(long)]
    stage: Option<String>,
    /// Folder for the replay's logs and `replay.json` (default: `replay`
    /// beside the recording).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Give up on a frame whose answer takes longer than this.
    #[arg(long, default_value_t = 5000)]
    frame_timeout_ms: u64,
    /// Run the stages on this configuration instead of the recorded one:
    /// a changed parameter shows where the outputs part from the recording
    /// (exit 5).
    #[arg(long)]
    config: Option<PathBuf>,
    #[command(flatten)]
    json: JsonArgs,
}

/// The comparison of one channel.
#[derive(Clone, Debug, Serialize)]
pub struct ChannelDiff {
    pub channel: String,
    pub recorded: usize,
    pub replayed: usize,
    /// Messages (by position) whose compared bytes differ.
    pub differing: usize,
    /// The first differing message: its frame (recorded seq) and the byte
    /// offset of the first difference.
    pub first_frame: Option<u64>,
    pub first_byte: Option<usize>,
    /// Replayed messages of frames the recording lacks on this channel
    /// (the recorder lost them: its `recorder.json` counts them as seq
    /// gaps); not compared, not a difference.
    pub unrecorded: usize,
}

impl ChannelDiff {
    pub fn identical(&self) -> bool {
        self.differing == 0 && self.recorded + self.unrecorded == self.replayed
    }
}

/// `replay.json`.
#[derive(Clone, Debug, Serialize)]
pub struct ReplayReport {
    pub file: PathBuf,
    pub stage: String,
    pub frames: usize,
    /// Frames whose answer did not come within the timeout.
    pub timeouts: usize,
    pub channels: Vec<ChannelDiff>,
    pub identical: bool,
}

pub fn run(a: ReplayArgs) -> Result<ExitCode> {
    let rec = Recording::open(&a.file).map_err(bad_input)?;
    let out = match &a.out {
        Some(o) => o.clone(),
        None => a.file.parent().unwrap_or(Path::new(".")).join(format!(
            "replay-{}",
            a.stage.as_deref().unwrap_or("pipeline")
        )),
    };
    let report = replay(
        &rec,
        &a.file,
        a.stage.as_deref(),
        &out,
        a.frame_timeout_ms,
        a.config.as_deref(),
    )?;
    std::fs::write(out.join("replay.json"), serde_json::to_vec_pretty(&report)?)?;
    a.json.emit(&report, || print_report(&report))?;
    if !report.identical {
        tracing::error!(
            "the replay differs from the recording (details in {})",
            out.join("replay.json").display()
        );
        return Ok(ExitCode::Differs);
    }
    Ok(ExitCode::Success)
}

fn print_report(r: &ReplayReport) {
    println!(
        "\n## tandem replay: {} ({}, {} frames)\n",
        r.file.display(),
        r.stage,
        r.frames
    );
    println!("| channel | recorded | replayed | differing | not in the recording | first differing frame |");
    println!("|---|---|---|---|---|---|");
    for c in &r.channels {
        let first = match (c.first_frame, c.first_byte) {
            (Some(f), Some(b)) => format!("{f} (byte {b})"),
            (Some(f), None) => format!("{f} (missing)"),
            _ => "-".into(),
        };
        println!(
            "| {} | {} | {} | {} | {} | {first} |",
            c.channel, c.recorded, c.replayed, c.differing, c.unrecorded
        );
    }
    if r.timeouts > 0 {
        println!("\n{} frames got no answer in time", r.timeouts);
    }
    println!(
        "\n{}",
        if r.identical {
            "identical: every compared channel matches the recording bit for bit"
        } else {
            "DIFFERENT"
        }
    );
}

/// What a replay of `stage` (None: the whole pipeline) feeds and compares.
struct Plan {
    name: String,
    stages: Vec<StageId>,
    inputs: Vec<&'static str>,
    /// The outputs that end a frame.
    answers: Vec<&'static str>,
    compared: Vec<&'static str>,
}

fn plan(stage: Option<&str>, baseline: bool) -> Result<Plan> {
    let (fr, fx, fc, cm, ps, dr, al, gp, ch) = (
        SensorFrame::SERVICE,
        HumanFix::SERVICE,
        Forecast::SERVICE,
        Command::SERVICE,
        PlannerStatus::SERVICE,
        Directive::SERVICE,
        Alert::SERVICE,
        GuidePath::SERVICE,
        HumanChoice::SERVICE,
    );
    let p = |name: &str, stages, inputs, answers, compared| Plan {
        name: name.to_string(),
        stages,
        inputs,
        answers,
        compared,
    };
    Ok(match stage {
        None if baseline => p(
            "pipeline (baseline)",
            vec![StageId::Perception, StageId::Prediction, StageId::Planner],
            vec![ch, fr],
            vec![cm],
            vec![fx, fc, cm, ps],
        ),
        None => p(
            "pipeline",
            vec![
                StageId::Perception,
                StageId::Prediction,
                StageId::Planner,
                StageId::Supervisor,
            ],
            vec![ch, fr],
            vec![cm, dr],
            vec![fx, fc, cm, ps, dr, al, gp],
        ),
        Some("perception") => p(
            "perception",
            vec![StageId::Perception],
            vec![fr],
            vec![fx],
            vec![fx],
        ),
        Some("prediction") => p(
            "prediction",
            vec![StageId::Prediction],
            vec![fr, fx],
            vec![fc],
            vec![fc],
        ),
        Some("planner") => p(
            "planner",
            vec![StageId::Planner],
            vec![dr, fr, fc],
            vec![cm],
            vec![cm, ps],
        ),
        Some("supervisor") if !baseline => p(
            "supervisor",
            vec![StageId::Supervisor],
            vec![ch, fr, fx, ps],
            vec![dr],
            vec![dr, al, gp],
        ),
        Some(other) => bail!(
            "--stage {other}: choose perception, prediction, planner{}",
            if baseline {
                " (a baseline recording has no supervisor)"
            } else {
                " or supervisor"
            }
        ),
    })
}

/// The frame (seq) of a recorded sample: the header's first field.
fn seq_of(m: &RecordedMessage) -> u64 {
    m.data
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0; 8])))
        .unwrap_or(0)
}

/// Replays `rec` into a fresh pipeline and compares.
pub fn replay(
    rec: &Recording,
    file: &Path,
    stage: Option<&str>,
    out: &Path,
    frame_timeout_ms: u64,
    config: Option<&Path>,
) -> Result<ReplayReport> {
    let meta = |k: &str| rec.metadata.get(k).cloned().unwrap_or_default();
    let baseline = meta("baseline") == "true";
    let plan = plan(stage, baseline).map_err(bad_input)?;
    if meta("clock") != "lockstep" {
        tracing::warn!(
            "{} was recorded with the {} clock; only a lockstep recording \
             replays bit for bit",
            file.display(),
            meta("clock")
        );
    }
    std::fs::create_dir_all(out.join("logs"))
        .with_context(|| format!("creating {}", out.display()))?;
    let out = std::fs::canonicalize(out)?;
    let files = write_run_files(rec, file, &out, config)?;
    let config = tandem_stages::TandemConfig::from_file(&files["config.toml"]).map_err(|e| {
        let source = config.map_or_else(
            || format!("{}: its config.toml", file.display()),
            |c| c.display().to_string(),
        );
        bad_input(format!("{source}: {e:#}"))
    })?;
    let seed = Some(meta("seed"))
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "1".to_string());
    let run_id = registry::new_run_id();
    let ctx = RunContext::new(&run_id)?;
    let node = ctx.node(StageId::Aux, "replay")?;
    let mut driver = Driver::open(&node, &plan)?;
    let stages = StageLaunch {
        config: &config,
        run_id: &run_id,
        out: &out,
        files: &files,
        seed: &seed,
        baseline,
    };
    let mut procs = Vec::new();
    for s in &plan.stages {
        let mut p = stages.process(*s)?;
        p.spawn(&[])?;
        procs.push(p);
    }
    let result = (|| {
        await_nodes(&ctx, &plan, &mut procs)?;
        // As the launcher does: let every subscriber connect.
        std::thread::sleep(Duration::from_millis(100));
        driver.play(rec, &plan, Duration::from_millis(frame_timeout_ms))
    })();
    for p in &mut procs {
        p.stop(Duration::from_secs(5));
    }
    drop(driver);
    drop(node);
    remove_run_leftovers(&run_id);
    Ok(report(rec, file, plan, result?))
}

/// The comparison of every compared channel of a finished replay.
fn report(rec: &Recording, file: &Path, plan: Plan, played: Played) -> ReplayReport {
    let (frames, timeouts, got) = played;
    let channels: Vec<ChannelDiff> = plan
        .compared
        .iter()
        .map(|svc| {
            diff(
                svc,
                rec.raw(svc),
                got.get(svc).map(Vec::as_slice).unwrap_or(&[]),
            )
        })
        .collect();
    ReplayReport {
        file: file.to_path_buf(),
        stage: plan.name,
        frames,
        timeouts,
        identical: timeouts == 0 && channels.iter().all(ChannelDiff::identical),
        channels,
    }
}

/// Writes the recording's `config.toml` (or the `config` given instead)
/// and `map.toml` into `out`.
fn write_run_files(
    rec: &Recording,
    file: &Path,
    out: &Path,
    config: Option<&Path>,
) -> Result<BTreeMap<&'static str, PathBuf>> {
    let mut files = BTreeMap::new();
    if let Some(c) = config {
        let text =
            std::fs::read_to_string(c).map_err(|e| bad_input(format!("{}: {e}", c.display())))?;
        let p = out.join("config.toml");
        std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))?;
        files.insert("config.toml", p);
    }
    for name in ["config.toml", "map.toml"] {
        if files.contains_key(name) {
            continue;
        }
        let text = rec.attachment_text(name).ok_or_else(|| {
            bad_input(format!(
                "{}: the recording has no {name} attachment",
                file.display()
            ))
        })?;
        let p = out.join(name);
        std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))?;
        files.insert(name, p);
    }
    Ok(files)
}

/// How a replayed stage process is started: as the launcher would, in
/// lockstep, on the recording's config, map and seed.
struct StageLaunch<'a> {
    config: &'a tandem_stages::TandemConfig,
    run_id: &'a str,
    out: &'a Path,
    files: &'a BTreeMap<&'static str, PathBuf>,
    seed: &'a str,
    baseline: bool,
}

impl StageLaunch<'_> {
    fn process(&self, s: StageId) -> Result<Supervised> {
        let mut args = runtime_args(self.config, self.run_id, ClockMode::Lockstep, self.out);
        args.extend([
            "--config".to_string(),
            self.files["config.toml"].display().to_string(),
            "--map".into(),
            self.files["map.toml"].display().to_string(),
            "--seed".into(),
            self.seed.to_string(),
        ]);
        if s == StageId::Planner && self.baseline {
            args.push("--baseline".into());
        }
        Ok(Supervised::new(
            s.name(),
            find_binary(&binary_name(s))?,
            args,
            Some(self.out.join("logs").join(format!("{}.log", s.name()))),
        ))
    }
}

/// Waits (at most 20 s) until every replayed stage's node is up.
fn await_nodes(ctx: &RunContext, plan: &Plan, procs: &mut [Supervised]) -> Result<()> {
    let t0 = Instant::now();
    loop {
        let alive = alive_nodes(ctx);
        let up = plan.stages.iter().all(|s| {
            alive
                .iter()
                .any(|(n, _)| n == &format!("tandem/{}", s.name()))
        });
        if up {
            return Ok(());
        }
        for p in procs.iter_mut() {
            if let Some(st) = p.poll_exit() {
                let log = p.log.as_ref().and_then(|l| std::fs::read_to_string(l).ok());
                bail!(
                    "stage {} exited during start-up ({}):\n{}",
                    p.name,
                    tandem_pipeline::process::describe_exit(&st),
                    log.unwrap_or_default().trim()
                );
            }
        }
        if t0.elapsed() > Duration::from_secs(20) {
            bail!("the replayed stages did not come up within 20 s");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Compares one channel: the n-th recorded message of frame k with the
/// n-th replayed message of frame k; a message without a partner on the
/// other side differs (missing or extra).
fn diff(service: &str, recorded: &[RecordedMessage], replayed: &[Vec<u8>]) -> ChannelDiff {
    let seq = |b: &[u8]| {
        b.get(..8)
            .map(|x| u64::from_le_bytes(x.try_into().unwrap_or([0; 8])))
            .unwrap_or(0)
    };
    // Per frame: the recorded and the replayed messages.
    type Pair<'a> = (Vec<&'a [u8]>, Vec<&'a [u8]>);
    let mut by_frame: BTreeMap<u64, Pair> = BTreeMap::new();
    for r in recorded {
        by_frame.entry(seq_of(r)).or_default().0.push(&r.data);
    }
    for b in replayed {
        by_frame.entry(seq(b)).or_default().1.push(b);
    }
    let mut d = ChannelDiff {
        channel: service.to_string(),
        recorded: recorded.len(),
        replayed: replayed.len(),
        differing: 0,
        first_frame: None,
        first_byte: None,
        unrecorded: 0,
    };
    for (k, (rec, rep)) in &by_frame {
        if rec.is_empty() {
            d.unrecorded += rep.len();
            continue;
        }
        for i in 0..rec.len().max(rep.len()) {
            let at = match (rec.get(i), rep.get(i)) {
                (Some(a), Some(b)) => {
                    let (a, b) = (comparable(service, a), comparable(service, b));
                    match a.iter().zip(&b).position(|(x, y)| x != y) {
                        Some(p) => Some(Some(p)),
                        None if a.len() != b.len() => Some(Some(a.len().min(b.len()))),
                        None => None,
                    }
                }
                _ => Some(None),
            };
            if let Some(at) = at {
                d.differing += 1;
                if d.first_frame.is_none() {
                    d.first_frame = Some(*k);
                    d.first_byte = at;
                }
            }
        }
    }
    d
}

/// A replayed input: its publisher.
enum Feed {
    Frame(Out<SensorFrame>),
    Fix(Out<HumanFix>),
    Forecast(Out<Forecast>),
    Status(Out<PlannerStatus>),
    Directive(Out<Directive>),
    Choice(Out<HumanChoice>),
}

/// Publishes recorded bytes as a fresh sample with the recorded header,
/// stamped now.
fn publish<T: Recorded>(out: &Out<T>, bytes: &[u8]) -> Result<()> {
    let sample = decode::<T>(bytes)?;
    out.publish(|p| {
        *p = *sample;
        let now = monotonic_ns();
        let h = p.header_mut();
        h.t_origin_ns = now;
        h.stamps = Default::default();
        h.stamps[StageId::SimDriver as usize] = Stamp {
            in_ns: now,
            out_ns: now,
        };
    })?;
    Ok(())
}

impl Feed {
    fn open(node: &StageNode, service: &str) -> Result<Self> {
        Ok(match service {
            s if s == SensorFrame::SERVICE => Feed::Frame(Out::new(node)?),
            s if s == HumanFix::SERVICE => Feed::Fix(Out::new(node)?),
            s if s == Forecast::SERVICE => Feed::Forecast(Out::new(node)?),
            s if s == PlannerStatus::SERVICE => Feed::Status(Out::new(node)?),
            s if s == Directive::SERVICE => Feed::Directive(Out::new(node)?),
            s if s == HumanChoice::SERVICE => Feed::Choice(Out::new(node)?),
            other => bail!("no replay feed for {other}"),
        })
    }

    fn publish(&self, bytes: &[u8]) -> Result<()> {
        match self {
            Feed::Frame(o) => publish(o, bytes),
            Feed::Fix(o) => publish(o, bytes),
            Feed::Forecast(o) => publish(o, bytes),
            Feed::Status(o) => publish(o, bytes),
            Feed::Directive(o) => publish(o, bytes),
            Feed::Choice(o) => publish(o, bytes),
        }
    }
}

/// A compared output: its subscriber, what came, the newest seq.
struct Tap<T: Recorded> {
    input: In<T>,
    got: Vec<Vec<u8>>,
    newest: Option<u64>,
}

trait Collect {
    fn service(&self) -> &'static str;
    fn collect(&mut self) -> Result<()>;
    fn newest(&self) -> Option<u64>;
    fn take(&mut self) -> Vec<Vec<u8>>;
}

impl<T: Recorded> Collect for Tap<T> {
    fn service(&self) -> &'static str {
        T::SERVICE
    }
    fn collect(&mut self) -> Result<()> {
        while let Some(s) = self.input.receive()? {
            let m = s.payload();
            let seq = m.header().seq;
            self.newest = Some(self.newest.map_or(seq, |n| n.max(seq)));
            self.got.push(tandem_recorder::channels::encode(m).to_vec());
        }
        Ok(())
    }
    fn newest(&self) -> Option<u64> {
        self.newest
    }
    fn take(&mut self) -> Vec<Vec<u8>> {
        std::mem::take(&mut self.got)
    }
}

fn tap(node: &StageNode, service: &str) -> Result<Box<dyn Collect>> {
    fn t<T: Recorded>(node: &StageNode) -> Result<Box<dyn Collect>> {
        Ok(Box::new(Tap::<T> {
            // Every answer is compared: the deepest buffer, like the
            // recorder's.
            input: In::tap(node)?,
            got: Vec::new(),
            newest: None,
        }))
    }
    match service {
        s if s == HumanFix::SERVICE => t::<HumanFix>(node),
        s if s == Forecast::SERVICE => t::<Forecast>(node),
        s if s == Command::SERVICE => t::<Command>(node),
        s if s == PlannerStatus::SERVICE => t::<PlannerStatus>(node),
        s if s == Directive::SERVICE => t::<Directive>(node),
        s if s == Alert::SERVICE => t::<Alert>(node),
        s if s == GuidePath::SERVICE => t::<GuidePath>(node),
        other => bail!("no replay tap for {other}"),
    }
}

/// The replay driver: the sim-driver's place in a lockstep run.
struct Driver {
    feeds: Vec<(&'static str, Feed)>,
    taps: Vec<Box<dyn Collect>>,
}

type Played = (usize, usize, BTreeMap<&'static str, Vec<Vec<u8>>>);

impl Driver {
    fn open(node: &StageNode, plan: &Plan) -> Result<Self> {
        let feeds = plan
            .inputs
            .iter()
            .map(|s| Ok((*s, Feed::open(node, s)?)))
            .collect::<Result<_>>()?;
        let taps = plan
            .compared
            .iter()
            .map(|s| tap(node, s))
            .collect::<Result<_>>()?;
        Ok(Self { feeds, taps })
    }

    fn collect(&mut self) -> Result<()> {
        for t in &mut self.taps {
            t.collect()?;
        }
        Ok(())
    }

    /// Plays every recorded frame; returns the frames played, the frames
    /// that timed out and what each compared channel published.
    fn play(&mut self, rec: &Recording, plan: &Plan, timeout: Duration) -> Result<Played> {
        let frames: Vec<u64> = rec.raw(SensorFrame::SERVICE).iter().map(seq_of).collect();
        // Per input channel, the next recorded message to publish.
        let mut next = vec![0usize; self.feeds.len()];
        let answers: Vec<Vec<u64>> = plan
            .answers
            .iter()
            .map(|s| rec.raw(s).iter().map(seq_of).collect())
            .collect();
        let mut timeouts = 0;
        for &k in &frames {
            for (i, (svc, feed)) in self.feeds.iter().enumerate() {
                let msgs = rec.raw(svc);
                // Directives answer a frame after the planner used the one
                // before; the planner of frame k saw those of frames < k.
                let due = |m: &RecordedMessage| {
                    if *svc == Directive::SERVICE {
                        seq_of(m) < k
                    } else {
                        seq_of(m) <= k
                    }
                };
                while next[i] < msgs.len() && due(&msgs[next[i]]) {
                    if seq_of(&msgs[next[i]]) == k || *svc == Directive::SERVICE {
                        feed.publish(&msgs[next[i]].data)?;
                    }
                    next[i] += 1;
                }
            }
            let t0 = Instant::now();
            loop {
                self.collect()?;
                let answered = plan.answers.iter().zip(&answers).all(|(svc, seqs)| {
                    !seqs.contains(&k)
                        || self
                            .taps
                            .iter()
                            .find(|t| t.service() == *svc)
                            .and_then(|t| t.newest())
                            .is_some_and(|n| n >= k)
                });
                if answered {
                    break;
                }
                if t0.elapsed() > timeout {
                    timeouts += 1;
                    break;
                }
                std::thread::sleep(Duration::from_micros(100));
            }
        }
        // Whatever the last frame still brings (an alert, a guide path).
        std::thread::sleep(Duration::from_millis(200));
        self.collect()?;
        let got = self
            .taps
            .iter_mut()
            .map(|t| (t.service(), t.take()))
            .collect();
        Ok((frames.len(), timeouts, got))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tandem_recorder::channels::encode;

    fn command(seq: u64, vx: f64) -> Command {
        // SAFETY: all zeros is a valid Command (plain numbers).
        let mut c: Command = unsafe { std::mem::zeroed() };
        c.header.seq = seq;
        c.n_robots = 2;
        c.velocity[0] = [vx, 0.0];
        c
    }

    fn recorded(cmds: &[Command]) -> Vec<RecordedMessage> {
        cmds.iter()
            .map(|c| RecordedMessage {
                log_time: 0,
                publish_time: 0,
                data: encode(c).to_vec(),
            })
            .collect()
    }

    fn replayed(cmds: &[Command]) -> Vec<Vec<u8>> {
        cmds.iter().map(|c| encode(c).to_vec()).collect()
    }

    #[test]
    fn the_same_commands_with_other_wall_clock_stamps_are_identical() {
        let rec = [command(0, 0.5), command(1, 0.6)];
        let mut rep = rec;
        rep[1].header.t_origin_ns = 99;
        rep[1].header.stamps[3].out_ns = 7;
        let d = diff(Command::SERVICE, &recorded(&rec), &replayed(&rep));
        assert!(d.identical(), "{d:?}");
    }

    #[test]
    fn a_changed_velocity_is_found_at_its_frame_and_byte() {
        let rec = [command(0, 0.5), command(1, 0.6), command(2, 0.7)];
        let mut rep = rec;
        rep[1].velocity[0][0] = 0.6000000001;
        let d = diff(Command::SERVICE, &recorded(&rec), &replayed(&rep));
        assert!(!d.identical());
        assert_eq!(d.differing, 1);
        assert_eq!(d.first_frame, Some(1));
        let at = std::mem::offset_of!(Command, velocity);
        assert!((at..at + 8).contains(&d.first_byte.unwrap()), "{d:?}");
    }

    #[test]
    fn a_missing_answer_differs_and_an_unrecorded_frame_does_not() {
        let rec = [command(0, 0.5), command(1, 0.6)];
        let d = diff(Command::SERVICE, &recorded(&rec), &replayed(&rec[..1]));
        assert!(!d.identical());
        assert_eq!(
            (d.differing, d.first_frame, d.first_byte),
            (1, Some(1), None)
        );
        // Frame 2 came in the replay but the recorder lost it: not compared.
        let rep = [rec[0], rec[1], command(2, 0.1)];
        let d = diff(Command::SERVICE, &recorded(&rec), &replayed(&rep));
        assert_eq!((d.differing, d.unrecorded), (0, 1));
        assert!(d.identical());
    }
}
