//! supervisor stage: `PlannerStatus` (+ the newest `SensorFrame`,
//! `HumanFix` and `HumanChoice`) → `Directive` every cycle, `Alert` and
//! `GuidePath` when they change (DESIGN section 6). Every protocol
//! transition is logged with its cause and sim time.
//! Swap: a replacement rebuilds its trigger windows from live input during
//! shadow mode; an episode in progress is not handed over (the replacement
//! starts in Following), so swap the supervisor between episodes.

use anyhow::{Context, Result};
use clap::Parser;
use tandem_map::Shape;
use tandem_pipeline::*;
use tandem_stages::StageFiles;
use tandem_supervisor::{Choice, DirectiveKind, Observation, Supervisor, Vec2};

#[derive(Parser, Debug)]
#[command(about = "tandem supervisor stage: dual-trigger failsafe and shared-autonomy protocol")]
struct Args {
    #[command(flatten)]
    stage: StageArgs,
    #[command(flatten)]
    files: StageFiles,
}

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("supervisor: {e:#}");
        std::process::exit(1);
    }
}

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

fn run(args: Args) -> Result<()> {
    let cfg = args.files.load_config()?;
    let map = args.files.load_map()?;
    let mut sup = Supervisor::new(cfg.supervisor.clone(), map).context("supervisor config")?;
    let mut rt = Runtime::new(StageId::Supervisor, args.stage)?;
    let input = In::<PlannerStatus>::new(&rt.node)?;
    let frames = In::<SensorFrame>::new(&rt.node)?;
    let fixes = In::<HumanFix>::new(&rt.node)?;
    let choices = In::<HumanChoice>::new(&rt.node)?;
    let directive_out = Out::<Directive>::new(&rt.node)?;
    let alert_out = Out::<Alert>::new(&rt.node)?;
    let guide_out = Out::<GuidePath>::new(&rt.node)?;
    let (mut fg, mut xg, mut cg) = (
        SeqGuard::default(),
        SeqGuard::default(),
        SeqGuard::default(),
    );
    let mut frame: Option<SensorFrame> = None;
    let mut fix: Option<HumanFix> = None;
    let mut extra: Vec<Shape> = Vec::with_capacity(MAX_OBSTACLES);
    let mut extra_key: Vec<[f64; 2]> = Vec::with_capacity(MAX_OBSTACLES);

    rt.run(&input, |cycle, event| {
        let Event::Input(status) = event else { return };
        if let Ok((Some(f), _)) = frames.newest(&mut fg) {
            frame = Some(*f.payload());
        }
        if let Ok((Some(x), _)) = fixes.newest(&mut xg) {
            fix = Some(*x.payload());
        }
        let (Some(f), Some(x)) = (frame.as_ref(), fix.as_ref()) else {
            return;
        };
        // Static obstacles that appeared at run time go into the routes.
        let sensed = f
            .obstacles
            .iter()
            .take((f.n_obstacles as usize).min(MAX_OBSTACLES));
        let static_now = sensed.filter(|o| o.velocity == [0.0, 0.0]);
        if static_now
            .clone()
            .map(|o| o.center)
            .ne(extra_key.iter().copied())
        {
            extra.clear();
            extra_key.clear();
            for o in static_now {
                extra.push(shape_of(o));
                extra_key.push(o.center);
            }
            sup.set_extra_obstacles(&extra);
        }
        let mut choice = None;
        let open_episode = sup.alert().map(|a| a.episode as u64);
        while let Ok(Some(c)) = choices.receive() {
            let c = *c.payload();
            if cg.accept(&c.header).is_err() || Some(c.alert_id) != open_episode {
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
        let obs = Observation {
            t_sim: status.header.t_sim,
            human: Vec2::new(x.position[0], x.position[1]),
            human_velocity: Vec2::new(x.velocity[0], x.velocity[1]),
            human_status_ok: x.status == FIX_OK,
            formation_center: center,
            formation_velocity: center_v,
            planner_cost: status.cost_total,
            planner_cost_tracking: status.cost_tracking,
            planner_failed: status.failure != 0,
            planner_fallback: status.fallback != 0,
            tracking_error: status.tracking_error,
            choice,
        };
        let out = match sup.step(&obs) {
            Ok(o) => o,
            Err(e) => {
                eprintln!(
                    "supervisor: rejected observation at t = {:.2}: {e}",
                    status.header.t_sim
                );
                cycle.reject();
                return;
            }
        };
        let state = out.state.code();
        let d = *out.directive;
        let alert = out.new_alert;
        let guide: Option<([[f64; 2]; MAX_PATH], usize)> = if out.directive_changed {
            out.guide_path.map(|g| {
                let mut a = [[0.0; 2]; MAX_PATH];
                for (i, p) in g.iter().take(MAX_PATH).enumerate() {
                    a[i] = [p.x, p.y];
                }
                (a, g.len().min(MAX_PATH))
            })
        } else {
            None
        };
        cycle.set_detail(state as u64, sup.episodes() as u64);
        for t in sup.drain_log() {
            eprintln!("supervisor: {t}");
        }
        let header = cycle.stamp_out(&status.header);
        if !cycle.active() {
            return;
        }
        if let Some(a) = alert {
            let r = alert_out.publish(|m| {
                m.header = header;
                m.id = a.episode as u64;
                m.trigger = a.kind.code();
                m.choices = a.choices.iter().fold(0, |acc, c| acc | (1 << c.code()));
                m._pad = 0;
                m.text = [0; ALERT_TEXT];
                m.set_text(a.message);
            });
            if let Err(e) = r {
                eprintln!("supervisor: {e}");
            }
        }
        if let Some((path, n)) = guide {
            let r = guide_out.publish(|g| {
                g.header = header;
                g.id = d.id as u64;
                g.n_path = n as u32;
                g._pad = 0;
                g.path = path;
            });
            if let Err(e) = r {
                eprintln!("supervisor: {e}");
            }
        }
        let r = directive_out.publish(|m| {
            m.header = header;
            m.id = d.id as u64;
            m.state = state;
            m._pad = 0;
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
        });
        if let Err(e) = r {
            eprintln!("supervisor: {e}");
        }
    })?;
    Ok(())
}
