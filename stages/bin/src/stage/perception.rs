//! The perception stage: `SensorFrame` → `HumanFix` (DESIGN section 3).
//! Swap: a replacement rebuilds its filter from live frames during shadow
//! mode (the Kalman filter settles within a few frames).

use anyhow::Context;
use tandem_perception::{Estimate, Perception, RangeMeasurement, Status, Vec2};
use tandem_pipeline::*;

pub struct PerceptionStage {
    perception: Perception,
    ranges: [RangeMeasurement; MAX_ROBOTS],
    out: Out<HumanFix>,
}

impl PerceptionStage {
    pub fn new(cfg: tandem_perception::Config, node: &StageNode) -> anyhow::Result<Self> {
        let perception = Perception::new(cfg, MAX_ROBOTS).context("perception config")?;
        Ok(Self {
            perception,
            ranges: [RangeMeasurement {
                robot_id: 0,
                anchor: Vec2::zeros(),
                range_3d_m: 0.0,
            }; MAX_ROBOTS],
            out: Out::<HumanFix>::new(node)?,
        })
    }
}

impl Stage for PerceptionStage {
    type Input = SensorFrame;
    type Output = Estimate;
    const NAME: &'static str = "perception";

    fn process(&mut self, cycle: &mut Cycle<'_>, frame: &SensorFrame) -> Option<Estimate> {
        let n_robots = (frame.n_robots as usize).min(MAX_ROBOTS);
        let mut n = 0;
        for r in frame
            .ranges
            .iter()
            .take((frame.n_ranges as usize).min(MAX_ROBOTS))
        {
            if r.valid == 0 {
                continue;
            }
            // An unknown robot id keeps a NaN anchor: perception rejects it.
            let anchor = frame
                .robots
                .get(r.robot_id as usize)
                .filter(|_| (r.robot_id as usize) < n_robots)
                .map(|s| Vec2::new(s.position[0], s.position[1]))
                .unwrap_or(Vec2::new(f64::NAN, f64::NAN));
            self.ranges[n] = RangeMeasurement {
                robot_id: r.robot_id,
                anchor,
                range_3d_m: r.range_m,
            };
            n += 1;
        }
        let mid = frame.robots[..n_robots.max(1)]
            .iter()
            .map(|s| Vec2::new(s.position[0], s.position[1]))
            .sum::<Vec2>()
            / n_robots.max(1) as f64;
        let front = Vec2::new(frame.front[0], frame.front[1]);
        let e = self.perception.update(
            frame.header.t_sim,
            frame.header.seq,
            &self.ranges[..n],
            front,
            mid,
        );
        if e.rejected_update.is_some() || e.ranges_rejected.total() > 0 {
            cycle.reject();
        }
        Some(e)
    }

    fn publish(
        &mut self,
        cycle: &mut Cycle<'_>,
        frame: &SensorFrame,
        e: Estimate,
    ) -> Result<(), IpcError> {
        let header = cycle.stamp_out(&frame.header);
        self.out.publish(|m| {
            m.header = header;
            m.status = match e.status {
                Status::Ok => FIX_OK,
                Status::Coasting => FIX_COASTING,
                Status::Lost => FIX_LOST,
            };
            m.n_candidates = e.n_candidates as u32;
            m.position = [e.position.x, e.position.y];
            m.velocity = [e.velocity.x, e.velocity.y];
            m.cov = [
                e.covariance[(0, 0)],
                e.covariance[(0, 1)],
                e.covariance[(1, 1)],
            ];
            for i in 0..2 {
                m.candidates[i] = [e.candidates[i].x, e.candidates[i].y];
            }
            m.chosen = e.chosen.unwrap_or(0) as u32;
            m.ranges_used = e.ranges_used;
            m.ranges_rejected = e.ranges_rejected.total() as u32;
            m.reject_reasons = e.rejected_update.map(|r| 1u32 << (r as u32)).unwrap_or(0);
            m.crb_m = e.crb_m;
        })
    }
}
