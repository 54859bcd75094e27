//! The prediction stage: `HumanFix` → `Forecast` (DESIGN section 4). The
//! tube is written by the particle filter straight into the loaned 1.3 MB
//! shared-memory sample. Moving discs come from the newest `SensorFrame`.
//! Swap: a replacement rebuilds its particle set from live fixes during
//! shadow mode (the set re-converges within about a second).

use anyhow::Context;
use tandem_map::Map;
use tandem_pipeline::*;
use tandem_prediction::{
    Fix, FixStatus, ForecastError, HumanPredictor, MovingDisc, Predictor, UpdateOutcome, Vec2,
};

pub struct PredictionStage {
    predictor: Predictor,
    frames: In<SensorFrame>,
    frame_guard: SeqGuard,
    moving: [MovingDisc; MAX_OBSTACLES],
    n_moving: usize,
    out: Out<Forecast>,
}

impl PredictionStage {
    pub fn new(
        cfg: tandem_prediction::Config,
        map: Map,
        seed: u64,
        node: &StageNode,
    ) -> anyhow::Result<Self> {
        Ok(Self {
            predictor: Predictor::new(cfg, map, seed).context("prediction config")?,
            frames: In::<SensorFrame>::new(node)?,
            frame_guard: SeqGuard::default(),
            moving: [MovingDisc {
                center: Vec2::zeros(),
                radius: 0.0,
                velocity: Vec2::zeros(),
            }; MAX_OBSTACLES],
            n_moving: 0,
            out: Out::<Forecast>::new(node)?,
        })
    }

    /// The moving discs of the newest `SensorFrame`, if a new one came.
    fn read_moving(&mut self) {
        if let Ok((Some(f), _)) = self.frames.newest(&mut self.frame_guard) {
            self.n_moving = 0;
            for o in f
                .obstacles
                .iter()
                .take((f.n_obstacles as usize).min(MAX_OBSTACLES))
            {
                if o.kind == OBSTACLE_DISC {
                    self.moving[self.n_moving] = MovingDisc {
                        center: Vec2::new(o.center[0], o.center[1]),
                        radius: o.size[0],
                        velocity: Vec2::new(o.velocity[0], o.velocity[1]),
                    };
                    self.n_moving += 1;
                }
            }
        }
    }
}

fn fix_status(code: u32) -> FixStatus {
    match code {
        FIX_OK => FixStatus::Ok,
        FIX_COASTING => FixStatus::Coasting,
        _ => FixStatus::Lost,
    }
}

impl Stage for PredictionStage {
    type Input = HumanFix;
    /// The forecast is made while publishing, into the loaned sample.
    type Output = ();
    const NAME: &'static str = "prediction";

    fn process(&mut self, cycle: &mut Cycle<'_>, fix: &HumanFix) -> Option<()> {
        self.read_moving();
        let info = self.predictor.update(
            fix.header.t_sim,
            &Fix {
                position: Vec2::new(fix.position[0], fix.position[1]),
                velocity: Vec2::new(fix.velocity[0], fix.velocity[1]),
                cov: [[fix.cov[0], fix.cov[1]], [fix.cov[1], fix.cov[2]]],
                status: fix_status(fix.status),
            },
        );
        if matches!(info.outcome, UpdateOutcome::Rejected(_)) {
            cycle.reject();
        }
        Some(())
    }

    fn publish(&mut self, cycle: &mut Cycle<'_>, fix: &HumanFix, (): ()) -> Result<(), IpcError> {
        let t = fix.header.t_sim;
        let status = fix_status(fix.status);
        let h = self.predictor.horizon();
        let estimate = self.predictor.estimate();
        let (predictor, moving) = (&mut self.predictor, &self.moving[..self.n_moving]);
        let mut result = Ok(());
        let published = self.out.publish(|s| {
            s.fix_status = fix.status;
            s._pad = 0;
            match predictor.forecast_into(
                t,
                moving,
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
            // Stamped after the forecast, so compute time includes it.
            s.header = cycle.stamp_out(&fix.header);
        });
        if let Err(e) = result {
            if e != ForecastError::NotInitialised {
                tracing::warn!(t_sim = t, "forecast at t = {t:.2}: {e}");
            }
        }
        published
    }
}
