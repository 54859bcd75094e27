//! Backtracking line search on the l1 exact-penalty merit function
//! `φ(u) = J(u) + ν Σ max(0, c_r(u))` (Nocedal & Wright, section 18.3).

/// Armijo constant: accept when `φ(ū + αδ) ≤ φ(ū) + η α D`.
const ARMIJO: f64 = 1e-4;
const BACKTRACK: f64 = 0.5;
const MAX_BACKTRACKS: usize = 12;

/// Penalty update: the l1 merit is exact once `ν > |λ|∞`; a 10 % margin
/// keeps the step a descent direction without inflating ν.
pub fn update_penalty(nu: f64, lambda_inf: f64) -> f64 {
    nu.max(1.1 * lambda_inf + 1e-6)
}

/// Directional derivative of the merit along an SQP step that satisfies
/// the linearised constraints: `D = ∇Jᵀδ − ν ‖c⁺(ū)‖₁`.
pub fn directional_derivative(grad_dot_step: f64, nu: f64, l1_violation: f64) -> f64 {
    grad_dot_step - nu * l1_violation
}

/// Outcome of a line search.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step {
    pub alpha: f64,
    pub merit: f64,
    /// False when no trial satisfied the Armijo condition; `alpha` is then
    /// the smallest tried.
    pub accepted: bool,
}

/// Backtracks from α = 1. `merit_at(α)` evaluates φ(ū + αδ).
pub fn backtrack(phi0: f64, derivative: f64, mut merit_at: impl FnMut(f64) -> f64) -> Step {
    let mut alpha = 1.0;
    let mut last = Step {
        alpha,
        merit: f64::INFINITY,
        accepted: false,
    };
    for _ in 0..=MAX_BACKTRACKS {
        let phi = merit_at(alpha);
        let slope = derivative.min(0.0);
        if phi.is_finite() && phi <= phi0 + ARMIJO * alpha * slope + 1e-12 * phi0.abs().max(1.0) {
            return Step {
                alpha,
                merit: phi,
                accepted: true,
            };
        }
        last = Step {
            alpha,
            merit: phi,
            accepted: false,
        };
        alpha *= BACKTRACK;
    }
    last
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_step_on_a_quadratic_and_backtracking_on_overshoot() {
        // φ(x) = x² from x = 1 with step δ = −1: α = 1 is exact.
        let s = backtrack(1.0, -2.0, |a| (1.0 - a).powi(2));
        assert!(s.accepted && s.alpha == 1.0);
        // Overshooting step δ = −4: α = 1 gives 9 > 1, α = 0.5 gives 1, α = 0.25 gives 0.
        let s = backtrack(1.0, -8.0, |a| (1.0 - 4.0 * a).powi(2));
        assert!(s.accepted && (s.alpha - 0.25).abs() < 1e-12);
        // An ascent direction is never accepted.
        let s = backtrack(1.0, 2.0, |a| 1.0 + a);
        assert!(!s.accepted);
    }

    #[test]
    fn penalty_never_decreases_and_exceeds_multipliers() {
        let nu = update_penalty(0.0, 3.0);
        assert!(nu > 3.0);
        assert_eq!(update_penalty(nu, 1.0), nu);
    }
}
