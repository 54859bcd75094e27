//! Problem instances as JSON (DESIGN section 5 schema), so one solve can be
//! reproduced outside the pipeline: load, solve, export with the solution.

use crate::problem::Obstacle;
use serde::{Deserialize, Serialize};

/// Scalar weights of an instance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InstanceWeights {
    pub w_u: f64,
    pub w_rate: f64,
    pub w_e: f64,
    pub w_f: f64,
    pub q_risk: f64,
    pub r_total: f64,
    pub hinge_eps: f64,
}

/// The solve recorded with an instance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InstanceSolution {
    /// H × N × 2 velocities.
    pub u: Vec<Vec<[f64; 2]>>,
    pub cost: f64,
    pub iterations: u32,
    pub solve_us: u64,
    pub converged: bool,
}

/// One OCP instance. Positions at step k+1 are `p(k) + dt · u(k)`; the cost
/// terms are summed over k = 0..H−1 at positions k+1.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Instance {
    pub dt: f64,
    pub horizon: usize,
    pub robot_radius: f64,
    /// Half depth of the footprint's core as a fraction of the distance
    /// between the planned points (0: a bar's capsule).
    #[serde(default)]
    pub half_depth: f64,
    pub v_max: f64,
    pub a_max: f64,
    /// N × 2, now.
    pub positions: Vec<[f64; 2]>,
    /// N × 2, last applied velocities.
    pub u_prev: Vec<[f64; 2]>,
    /// H × 2: p_ref(1..H).
    pub reference: Vec<[f64; 2]>,
    /// H × 2: desired robot 1 minus robot 0 (robot N−1 minus robot 0 for N > 2).
    pub formation_offset: Vec<[f64; 2]>,
    /// H × M × 2.
    pub particles: Vec<Vec<[f64; 2]>>,
    pub obstacles: Vec<Obstacle>,
    pub weights: InstanceWeights,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub solution: Option<InstanceSolution>,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum InstanceError {
    #[error("{what} has {got} entries, expected {expected}")]
    Dimension {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("{0} holds a non-finite or out-of-range value")]
    BadValue(&'static str),
    #[error("json: {0}")]
    Json(String),
}

impl Instance {
    pub fn n_robots(&self) -> usize {
        self.positions.len()
    }

    /// Particles per step (0 without a forecast).
    pub fn m(&self) -> usize {
        self.particles.first().map_or(0, |p| p.len())
    }

    pub fn from_json(text: &str) -> Result<Self, InstanceError> {
        let inst: Instance =
            serde_json::from_str(text).map_err(|e| InstanceError::Json(e.to_string()))?;
        inst.validate()?;
        Ok(inst)
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("instances serialise")
    }

    pub fn validate(&self) -> Result<(), InstanceError> {
        let h = self.horizon;
        let n = self.n_robots();
        let dim = |what, expected, got| {
            if expected == got {
                Ok(())
            } else {
                Err(InstanceError::Dimension {
                    what,
                    expected,
                    got,
                })
            }
        };
        if n == 0 {
            return Err(InstanceError::Dimension {
                what: "positions",
                expected: 2,
                got: 0,
            });
        }
        dim("u_prev", n, self.u_prev.len())?;
        dim("reference", h, self.reference.len())?;
        dim("formation_offset", h, self.formation_offset.len())?;
        dim("particles", h, self.particles.len())?;
        let m = self.m();
        for p in &self.particles {
            dim("particles[k]", m, p.len())?;
        }
        let fin = |v: &[[f64; 2]]| v.iter().all(|p| p[0].is_finite() && p[1].is_finite());
        let pos = |v: f64| v.is_finite() && v > 0.0;
        if !(pos(self.dt)
            && pos(self.v_max)
            && pos(self.a_max)
            && self.robot_radius.is_finite()
            && self.robot_radius >= 0.0
            && self.half_depth.is_finite()
            && self.half_depth >= 0.0)
        {
            return Err(InstanceError::BadValue(
                "dt, v_max, a_max, robot_radius or half_depth",
            ));
        }
        if h == 0 {
            return Err(InstanceError::BadValue("horizon"));
        }
        for (what, v) in [
            ("positions", &self.positions),
            ("u_prev", &self.u_prev),
            ("reference", &self.reference),
            ("formation_offset", &self.formation_offset),
        ] {
            if !fin(v) {
                return Err(InstanceError::BadValue(what));
            }
        }
        if !self.particles.iter().all(|p| fin(p)) {
            return Err(InstanceError::BadValue("particles"));
        }
        if !self.obstacles.iter().all(|o| o.is_finite()) {
            return Err(InstanceError::BadValue("obstacles"));
        }
        let w = &self.weights;
        let scalars_ok = pos(w.w_u) && pos(w.r_total) && pos(w.hinge_eps);
        if !scalars_ok
            || ![w.w_rate, w.w_e, w.w_f, w.q_risk]
                .iter()
                .all(|v| v.is_finite() && *v >= 0.0)
        {
            return Err(InstanceError::BadValue("weights"));
        }
        Ok(())
    }
}
