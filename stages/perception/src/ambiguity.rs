//! The two-phase ambiguity filter (paper 2.1.2).

use tandem_map::Vec2;

/// eq. (1): at initialisation, the candidate most aligned with the
/// formation's front vector, `argmax (c − p_mid) · v_front`. `None` when
/// there is no candidate or `v_front` is zero (no direction to align with).
pub fn front_vector_pick(candidates: &[Vec2], p_mid: Vec2, v_front: Vec2) -> Option<usize> {
    if v_front.norm_squared() <= 0.0 {
        return None;
    }
    let score = |c: &Vec2| (c - p_mid).dot(&v_front);
    (0..candidates.len()).max_by(|&i, &j| score(&candidates[i]).total_cmp(&score(&candidates[j])))
}

/// eq. (2): afterwards, the candidate with the minimum displacement from the
/// previous estimate, `argmin ‖c(t) − p̂(t−1)‖`.
pub fn min_displacement_pick(candidates: &[Vec2], previous: Vec2) -> Option<usize> {
    let dist = |c: &Vec2| (c - previous).norm_squared();
    (0..candidates.len()).min_by(|&i, &j| dist(&candidates[i]).total_cmp(&dist(&candidates[j])))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eq1_picks_the_candidate_in_front_of_the_formation() {
        // Robots on the x-axis facing +y: the candidate at +y is in front.
        let cands = [Vec2::new(0.3, -1.5), Vec2::new(0.3, 1.5)];
        let p_mid = Vec2::zeros();
        assert_eq!(
            front_vector_pick(&cands, p_mid, Vec2::new(0.0, 1.0)),
            Some(1)
        );
        assert_eq!(
            front_vector_pick(&cands, p_mid, Vec2::new(0.0, -1.0)),
            Some(0)
        );
        // The formation is at (0, 2) facing -y: now the lower one is ahead.
        assert_eq!(
            front_vector_pick(&cands, Vec2::new(0.0, 2.0), Vec2::new(0.0, -1.0)),
            Some(0)
        );
        assert_eq!(front_vector_pick(&cands, p_mid, Vec2::zeros()), None);
        assert_eq!(front_vector_pick(&[], p_mid, Vec2::new(0.0, 1.0)), None);
    }

    #[test]
    fn eq2_picks_the_candidate_nearest_the_previous_estimate() {
        // The paper's Fig. 4 situation: the chosen solution is 0.322 m from
        // the previous estimate, the rejected one 0.804 m.
        let prev = Vec2::new(1.0, 1.0);
        let chosen = prev + Vec2::new(0.322, 0.0);
        let rejected = prev + Vec2::new(0.0, -0.804);
        assert_eq!(min_displacement_pick(&[rejected, chosen], prev), Some(1));
        assert_eq!(min_displacement_pick(&[chosen, rejected], prev), Some(0));
        // Even when the rejected one is "in front", displacement decides.
        let front_pick =
            front_vector_pick(&[rejected, chosen], Vec2::zeros(), Vec2::new(0.0, -1.0));
        assert_eq!(front_pick, Some(0));
        assert_eq!(min_displacement_pick(&[], prev), None);
    }
}
