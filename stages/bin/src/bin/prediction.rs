//! prediction stage: `HumanFix` → `Forecast` (DESIGN section 4). The tube
//! is written by the particle filter straight into the loaned 1.3 MB
//! shared-memory sample. Moving discs come from the newest `SensorFrame`.
//! Swap: a replacement rebuilds its particle set from live fixes during
//! shadow mode (the set re-converges within about a second).

use anyhow::{Context, Result};
use clap::Parser;
use tandem_pipeline::*;
use tandem_prediction::{Fix, FixStatus, HumanPredictor, MovingDisc, Predictor, Vec2};
use tandem_stages::StageFiles;

#[derive(Parser, Debug)]
#[command(about = "tandem prediction stage: particle forecast tube of the person")]
struct Args {
    #[command(flatten)]
    stage: StageArgs,
    #[command(flatten)]
    files: StageFiles,
}

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("prediction: {e:#}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> Result<()> {
    let cfg = args.files.load_config()?;
    let map = args.files.load_map()?;
    let mut predictor = Predictor::new(cfg.prediction.clone(), map, args.files.seed)
        .context("prediction config")?;
    let mut rt = Runtime::new(StageId::Prediction, args.stage)?;
    let input = In::<HumanFix>::new(&rt.node)?;
    let frames = In::<SensorFrame>::new(&rt.node)?;
    let out = Out::<Forecast>::new(&rt.node)?;
    let mut frame_guard = SeqGuard::default();
    let mut moving = [MovingDisc {
        center: Vec2::zeros(),
        radius: 0.0,
        velocity: Vec2::zeros(),
    }; MAX_OBSTACLES];
    let mut n_moving = 0;

    rt.run(&input, |cycle, event| {
        let Event::Input(fix) = event else { return };
        if let Ok((Some(f), _)) = frames.newest(&mut frame_guard) {
            n_moving = 0;
            for o in f
                .obstacles
                .iter()
                .take((f.n_obstacles as usize).min(MAX_OBSTACLES))
            {
                if o.kind == OBSTACLE_DISC {
                    moving[n_moving] = MovingDisc {
                        center: Vec2::new(o.center[0], o.center[1]),
                        radius: o.size[0],
                        velocity: Vec2::new(o.velocity[0], o.velocity[1]),
                    };
                    n_moving += 1;
                }
            }
        }
        let status = match fix.status {
            FIX_OK => FixStatus::Ok,
            FIX_COASTING => FixStatus::Coasting,
            _ => FixStatus::Lost,
        };
        let info = predictor.update(
            fix.header.t_sim,
            &Fix {
                position: Vec2::new(fix.position[0], fix.position[1]),
                velocity: Vec2::new(fix.velocity[0], fix.velocity[1]),
                cov: [[fix.cov[0], fix.cov[1]], [fix.cov[1], fix.cov[2]]],
                status,
            },
        );
        if matches!(info.outcome, tandem_prediction::UpdateOutcome::Rejected(_)) {
            cycle.reject();
        }
        if !cycle.active() {
            // Shadow: keep the particle set current without publishing.
            cycle.stamp_out(&fix.header);
            return;
        }
        let t = fix.header.t_sim;
        let (m, h) = (predictor.particles_per_step(), predictor.horizon());
        let estimate = predictor.estimate();
        let mut result = Ok(());
        let published = out.publish(|s| {
            s.fix_status = fix.status;
            s._pad = 0;
            match predictor.forecast_into(
                t,
                &moving[..n_moving],
                &mut s.particles,
                &mut s.mean[..h],
                &mut s.cov[..h],
            ) {
                Ok(info) => {
                    s.m = info.m as u32;
                    s.h = info.h as u32;
                    s.dt = info.dt_s;
                }
                Err(e) => {
                    // Not initialised yet: an empty tube tells the planner
                    // there is no forecast.
                    s.m = 0;
                    s.h = 0;
                    s.dt = 0.0;
                    result = Err(e);
                }
            }
            // The person's state now, for the planner's hard discs and its
            // reference: perception's filter while it has the person (it
            // follows a person who turns on the spot within ~0.1 s; the
            // particle mean lags by ~0.35 s, 0.5 m at the 1.4 m/s at which
            // a turned person and the team close), else the particle mean.
            let fix_p = Vec2::new(fix.position[0], fix.position[1]);
            let fix_v = Vec2::new(fix.velocity[0], fix.velocity[1]);
            let fix_usable = status != FixStatus::Lost
                && fix_p.iter().chain(fix_v.iter()).all(|x| x.is_finite());
            let (p, v) = if fix_usable {
                (fix_p, fix_v)
            } else {
                estimate.unwrap_or((fix_p, Vec2::zeros()))
            };
            s.human_position = [p.x, p.y];
            s.human_velocity = [v.x, v.y];
            let _ = m;
            // Stamped after the forecast, so compute time includes it.
            s.header = cycle.stamp_out(&fix.header);
        });
        if let Err(e) = published {
            eprintln!("prediction: {e}");
        }
        if let Err(e) = result {
            if e != tandem_prediction::ForecastError::NotInitialised {
                eprintln!("prediction: forecast at t = {t:.2}: {e}");
            }
        }
    })?;
    Ok(())
}
