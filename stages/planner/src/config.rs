//! Planner configuration: every key, its default and its unit is listed in
//! the crate README's parameter table.

use serde::{Deserialize, Serialize};

/// Which controller the planner runs (DESIGN section 5).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Controller {
    /// Stochastic MPC: particle risk cost (eq. 7), modes from the supervisor.
    Smpc,
    /// Deterministic MPC: constant-velocity human, hard distance constraint,
    /// no risk cost, no modes.
    Baseline,
}

/// Cost weights of eq. (5) and eq. (7); each a scalar times the identity.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Weights {
    /// Control effort `|u_k|²`, per (m/s)².
    pub w_u: f64,
    /// Rate of change `|u_k − u_{k−1}|²`, per (m/s)².
    pub w_rate: f64,
    /// Tracking `|p_com(k) − p_ref(k)|²`, per m².
    pub w_e: f64,
    /// Formation error `|e_form(k)|²`, per m².
    pub w_f: f64,
    /// Risk weight `Q_risk` of eq. (7), per m².
    pub q_risk: f64,
    /// Rendezvous weight that replaces `w_e` in wait mode (paper 3.3.1).
    pub w_rendezvous: f64,
}

impl Default for Weights {
    fn default() -> Self {
        Self {
            w_u: 0.05,
            w_rate: 0.5,
            w_e: 1.0,
            w_f: 5.0,
            q_risk: 20.0,
            w_rendezvous: 3.0,
        }
    }
}

/// Solver tolerances and budgets.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Tolerances {
    /// KKT stationarity, relative to `max(1, |∇J|∞)`.
    pub kkt: f64,
    /// Constraint violation accepted as converged, metres or m/s.
    pub feasibility: f64,
    /// A step with `|δu|∞` below this (m/s) and a feasible iterate ends the SQP.
    pub step: f64,
    /// A feasible iterate whose QP step predicts a relative cost decrease
    /// below this has converged.
    pub predicted_reduction: f64,
    /// Interior-point residual and gap tolerance of the dense QP.
    pub qp: f64,
    /// Violation above which a plan is rejected and the team brakes, metres.
    pub accept_violation_m: f64,
}

impl Default for Tolerances {
    fn default() -> Self {
        Self {
            kkt: 1e-4,
            feasibility: 1e-5,
            step: 1e-3,
            predicted_reduction: 1e-5,
            qp: 1e-8,
            accept_violation_m: 1e-3,
        }
    }
}

/// Planner configuration (DESIGN section 5 defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Prediction horizon H, steps.
    pub horizon: usize,
    /// MPC model step, seconds.
    pub dt_s: f64,
    /// Follow distance behind the person along their direction of travel, m.
    pub d_safe_m: f64,
    /// Required separation `R_total` of eq. (7), m.
    pub r_total_m: f64,
    /// Width `ε` of the smoothed hinge `φ_ε`, m².
    pub hinge_eps: f64,
    /// Cost weights.
    pub weights: Weights,
    /// Speed limit per robot, m/s.
    pub v_max_mps: f64,
    /// Acceleration limit per robot, m/s².
    pub a_max_mps2: f64,
    /// Robot disc radius = formation capsule radius, m.
    pub robot_radius_m: f64,
    /// Bar length `w` between the two end robots' centres, m; for a table
    /// its length across the direction of travel.
    pub bar_length_m: f64,
    /// A table's depth along the direction of travel, m; 0 for a bar. The
    /// footprint is the object (the bar's axis or the table's rectangle)
    /// grown by the robot radius.
    pub object_depth_m: f64,
    /// The robots' centres on the object (`[x, y]`, m; `x` across travel
    /// towards the left, `y` forward, the object's centre at the origin),
    /// as the scenario's `team.positions_m` or its derived layout. Empty:
    /// the robots are evenly spaced on the bar, robot 0 and robot N−1 at
    /// its ends. The launcher sets both from the scenario's team.
    pub team_layout_m: Vec<[f64; 2]>,
    /// Extra clearance demanded by `smd ≥ margin`, m.
    pub obstacle_margin_m: f64,
    /// An (obstacle, step) pair enters the QP once its smd is below this, m.
    pub obstacle_activation_m: f64,
    /// Sides of the inscribed polygon replacing the speed and acceleration discs.
    pub polygon_sides: usize,
    /// A facet row enters the QP once within this fraction of its limit of
    /// being active (2.0 keeps every facet of a feasible iterate).
    pub facet_activation: f64,
    /// SQP iteration cap (the deadline-free budget).
    pub sqp_max_iterations: usize,
    /// Interior-point iteration cap per QP.
    pub qp_max_iterations: usize,
    /// Which Cholesky factors the interior point's banded `K_y`: `band`
    /// (hand-written), `faer-dense`, `faer-simplicial` or
    /// `faer-supernodal` (the README has the measured table).
    pub kkt_factor: crate::qp::KktFactor,
    /// Solver tolerances.
    pub tolerances: Tolerances,
    /// Reference speed along a path in track (redirect) mode, m/s.
    pub track_speed_mps: f64,
    /// Reference speed along a path in lead (role reversal) mode, m/s.
    pub lead_speed_mps: f64,
    /// In lead mode the reference slows once the person is this far behind, m.
    pub lead_max_gap_m: f64,
    /// S-MPC: the person is also a hard disc obstacle of this radius,
    /// centred on their estimate and moving at their estimated velocity, at
    /// every step of the horizon, for the whole footprint: their 0.25 m plus
    /// 0.25 m for the estimate's error (p99 of the error is 0.2-0.3 m at
    /// σ = 0.05-0.10 m), so that the footprint keeps clear of the person
    /// even when the estimate is that far off. The risk term is soft; this
    /// disc and the give-way disc (`give_way_disc`) are the hard part. 0
    /// turns both off; the baseline keeps the paper's hard centre distance.
    pub person_keepout_m: f64,
    /// Smpc or baseline.
    pub controller: Controller,
}

impl Config {
    /// The footprint core's half depth as a fraction of `bar_length_m`
    /// (`Problem::half_depth`).
    pub fn half_depth(&self) -> f64 {
        if self.bar_length_m > 0.0 {
            self.object_depth_m / 2.0 / self.bar_length_m
        } else {
            0.0
        }
    }

    /// The fraction of `a_max_mps2` the planned points (a table's axis
    /// ends) may use so that every point of the table within its core
    /// stays within `a_max_mps2`: a point at body coordinates `(s, t)`
    /// accelerates at `(1 − s) a_a + s a_b + t (a_b − a_a)⊥`, at most
    /// `(√(1 + τ²) + τ) · a_max` for `|a_a|, |a_b| ≤ a_max` (`τ` the half
    /// depth, `t = ±τ` at a corner). 1 for a bar, whose robots accelerate
    /// at convex combinations of its ends'. For the 1.2 × 0.8 m table
    /// (τ = 1/3) it is 0.72.
    pub fn corner_acceleration_factor(&self) -> f64 {
        let tau = self.half_depth();
        1.0 / ((1.0 + tau * tau).sqrt() + tau)
    }

    /// The team's footprint (`tandem_map::footprint`): from
    /// `team_layout_m`, or a bar whose ends are robot 0 and robot N−1.
    pub fn footprint(&self) -> tandem_map::Footprint {
        if self.team_layout_m.is_empty() {
            tandem_map::Footprint::bar(self.robot_radius_m)
        } else {
            tandem_map::Footprint::of_layout(
                &self.team_layout_m,
                self.bar_length_m,
                self.object_depth_m,
                self.robot_radius_m,
            )
        }
    }
}

impl Default for Config {
    fn default() -> Self {
        Self {
            horizon: 20,
            dt_s: 0.1,
            d_safe_m: 1.5,
            r_total_m: 1.0,
            hinge_eps: 0.05,
            weights: Weights::default(),
            v_max_mps: 0.8,
            a_max_mps2: 1.0,
            robot_radius_m: 0.3,
            bar_length_m: 1.2,
            object_depth_m: 0.0,
            team_layout_m: Vec::new(),
            obstacle_margin_m: 0.02,
            obstacle_activation_m: 1.0,
            polygon_sides: 8,
            facet_activation: 0.5,
            sqp_max_iterations: 15,
            qp_max_iterations: 50,
            kkt_factor: crate::qp::KktFactor::Band,
            tolerances: Tolerances::default(),
            track_speed_mps: 0.6,
            lead_speed_mps: 0.6,
            lead_max_gap_m: 3.0,
            person_keepout_m: 0.5,
            controller: Controller::Smpc,
        }
    }
}

use tandem_map::config::check;
pub use tandem_map::config::ConfigError;

impl Config {
    /// Every key's rule, one `check` a line: a long list on purpose (one
    /// place to read every rule), not a long computation.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let h = self.horizon as f64;
        check("horizon", h, (1..=200).contains(&self.horizon), "1..=200")?;
        check(
            "dt_s",
            self.dt_s,
            self.dt_s > 0.0 && self.dt_s <= 1.0,
            "(0, 1]",
        )?;
        check("d_safe_m", self.d_safe_m, self.d_safe_m >= 0.0, ">= 0")?;
        check("r_total_m", self.r_total_m, self.r_total_m > 0.0, "> 0")?;
        check("hinge_eps", self.hinge_eps, self.hinge_eps > 0.0, "> 0")?;
        let w = &self.weights;
        check(
            "weights.w_u",
            w.w_u,
            w.w_u > 0.0,
            "> 0, keeps the QP strictly convex",
        )?;
        for (key, v) in [
            ("weights.w_rate", w.w_rate),
            ("weights.w_e", w.w_e),
            ("weights.w_f", w.w_f),
            ("weights.q_risk", w.q_risk),
            ("weights.w_rendezvous", w.w_rendezvous),
        ] {
            check(key, v, v >= 0.0, ">= 0")?;
        }
        check("v_max_mps", self.v_max_mps, self.v_max_mps > 0.0, "> 0")?;
        check("a_max_mps2", self.a_max_mps2, self.a_max_mps2 > 0.0, "> 0")?;
        check(
            "robot_radius_m",
            self.robot_radius_m,
            self.robot_radius_m >= 0.0,
            ">= 0",
        )?;
        check(
            "bar_length_m",
            self.bar_length_m,
            self.bar_length_m >= 0.0,
            ">= 0",
        )?;
        check(
            "object_depth_m",
            self.object_depth_m,
            self.object_depth_m >= 0.0,
            ">= 0",
        )?;
        for q in &self.team_layout_m {
            // Each robot on the object: |x| ≤ w/2, |y| ≤ depth/2.
            let off =
                (q[0].abs() - self.bar_length_m / 2.0).max(q[1].abs() - self.object_depth_m / 2.0);
            check(
                "team_layout_m",
                off,
                off <= 1e-6,
                "each robot on the object (|x| <= bar_length_m / 2, |y| <= object_depth_m / 2); the value is how far off",
            )?;
        }
        check(
            "obstacle_margin_m",
            self.obstacle_margin_m,
            self.obstacle_margin_m >= 0.0,
            ">= 0",
        )?;
        check(
            "obstacle_activation_m",
            self.obstacle_activation_m,
            self.obstacle_activation_m > self.obstacle_margin_m,
            "> obstacle_margin_m",
        )?;
        let s = self.polygon_sides as f64;
        check(
            "polygon_sides",
            s,
            (4..=64).contains(&self.polygon_sides),
            "4..=64",
        )?;
        check(
            "facet_activation",
            self.facet_activation,
            self.facet_activation > 0.0,
            "> 0",
        )?;
        let it = self.sqp_max_iterations as f64;
        check(
            "sqp_max_iterations",
            it,
            self.sqp_max_iterations >= 1,
            ">= 1",
        )?;
        let it = self.qp_max_iterations as f64;
        check("qp_max_iterations", it, self.qp_max_iterations >= 5, ">= 5")?;
        let t = &self.tolerances;
        for (key, v) in [
            ("tolerances.kkt", t.kkt),
            ("tolerances.feasibility", t.feasibility),
            ("tolerances.step", t.step),
            ("tolerances.predicted_reduction", t.predicted_reduction),
            ("tolerances.qp", t.qp),
            ("tolerances.accept_violation_m", t.accept_violation_m),
        ] {
            check(key, v, v > 0.0 && v < 1.0, "(0, 1)")?;
        }
        check(
            "track_speed_mps",
            self.track_speed_mps,
            self.track_speed_mps >= 0.0,
            ">= 0",
        )?;
        check(
            "lead_speed_mps",
            self.lead_speed_mps,
            self.lead_speed_mps >= 0.0,
            ">= 0",
        )?;
        check(
            "lead_max_gap_m",
            self.lead_max_gap_m,
            self.lead_max_gap_m > 0.0,
            "> 0",
        )?;
        check(
            "person_keepout_m",
            self.person_keepout_m,
            self.person_keepout_m >= 0.0,
            ">= 0",
        )?;
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::field_reassign_with_default)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_match_design() {
        let c = Config::default();
        c.validate().unwrap();
        assert_eq!(c.horizon, 20);
        assert_eq!(c.dt_s, 0.1);
        assert_eq!(c.d_safe_m, 1.5);
        assert_eq!(c.r_total_m, 1.0);
        assert_eq!(c.hinge_eps, 0.05);
    }

    #[test]
    fn bad_values_are_rejected() {
        let mut c = Config::default();
        c.weights.w_u = 0.0;
        assert!(matches!(
            c.validate(),
            Err(ConfigError {
                key: "weights.w_u",
                ..
            })
        ));
        let mut c = Config::default();
        c.dt_s = f64::NAN;
        assert!(c.validate().is_err());
        let mut c = Config::default();
        c.polygon_sides = 2;
        assert!(c.validate().is_err());
    }

    #[test]
    fn config_reads_from_toml_with_defaults_and_rejects_unknown_keys() {
        let c: Config =
            toml::from_str("horizon = 10\ncontroller = \"baseline\"\n[weights]\nq_risk = 5.0\n")
                .unwrap();
        assert_eq!(c.horizon, 10);
        assert_eq!(c.controller, Controller::Baseline);
        assert_eq!(c.weights.q_risk, 5.0);
        assert_eq!(c.weights.w_e, 1.0);
        assert!(toml::from_str::<Config>("horizn = 10").is_err());
    }
}
