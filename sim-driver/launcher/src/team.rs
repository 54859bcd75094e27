//! The team a run drives is the scenario's `[team]`: the sim-driver moves
//! those robots, so the stages must plan and route for the same object.
//! The planner's and the supervisor's geometry (`bar_length_m`: the
//! object's length across travel, `robot_radius_m`; the planner's
//! `object_depth_m` and `team_layout_m` for a table or for robots placed
//! by `team.positions_m`) is set from the scenario; the planner's speed and
//! acceleration limits are kept at most the robots' (a configuration may
//! plan gentler motion than the robots can drive, never faster, since the
//! sim-driver saturates anything beyond and the plan would no longer be
//! what happens).

use tandem_sim::scenario::{ObjectKind, Team};
use tandem_stages::TandemConfig;

/// Fits `config` to `team`; one line per value it changed, naming the key.
pub fn fit_to_team(config: &mut TandemConfig, team: &Team) -> Vec<String> {
    let mut notes = Vec::new();
    let geometry = "the scenario's team";
    {
        let mut set = |key: &str, value: &mut f64, to: f64, why: &str| {
            if *value != to {
                notes.push(format!("{key} = {to} (was {value}): {why}"));
                *value = to;
            }
        };
        let p = &mut config.planner;
        set(
            "planner.bar_length_m",
            &mut p.bar_length_m,
            team.length_m(),
            geometry,
        );
        set(
            "planner.object_depth_m",
            &mut p.object_depth_m,
            team.depth_m(),
            geometry,
        );
        set(
            "planner.robot_radius_m",
            &mut p.robot_radius_m,
            team.robot_radius_m,
            geometry,
        );
        let limit = "at most the scenario's team limit";
        let (v, a) = (
            p.v_max_mps.min(team.v_max_mps),
            p.a_max_mps2.min(team.a_max_mps2),
        );
        set("planner.v_max_mps", &mut p.v_max_mps, v, limit);
        set("planner.a_max_mps2", &mut p.a_max_mps2, a, limit);
        let r = &mut config.supervisor.route;
        set(
            "supervisor.route.bar_length_m",
            &mut r.bar_length_m,
            team.length_m(),
            geometry,
        );
        set(
            "supervisor.route.object_depth_m",
            &mut r.object_depth_m,
            team.depth_m(),
            geometry,
        );
        set(
            "supervisor.route.robot_radius_m",
            &mut r.robot_radius_m,
            team.robot_radius_m,
            geometry,
        );
    }
    // The supervisor asks for progress once the team is farther behind
    // the person than it follows: D_safe to the object's front.
    let follow = config.planner.d_safe_m + team.depth_m() / 2.0;
    let d_prog = &mut config.supervisor.d_prog;
    if d_prog.follow_m != follow {
        notes.push(format!(
            "supervisor.d_prog.follow_m = {follow} (was {}): planner.d_safe_m and the object's depth",
            d_prog.follow_m
        ));
        d_prog.follow_m = follow;
    }
    // A bar's derived layout has its ends at robot 0 and robot N−1, the
    // planner's default; any other layout is handed over.
    let layout = if team.object == ObjectKind::Bar && team.positions_m.is_empty() {
        Vec::new()
    } else {
        team.layout()
    };
    if config.planner.team_layout_m != layout {
        notes.push(format!("planner.team_layout_m = {layout:?}: {geometry}"));
        config.planner.team_layout_m = layout;
    }
    notes
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_team_changes_nothing() {
        let mut c = TandemConfig::default();
        assert!(fit_to_team(&mut c, &Team::default()).is_empty());
        assert_eq!(c, TandemConfig::default());
    }

    #[test]
    fn the_planner_and_supervisor_plan_for_the_scenarios_bar() {
        let team = Team {
            bar_length_m: 1.8,
            robot_radius_m: 0.25,
            v_max_mps: 0.6,
            a_max_mps2: 2.0,
            ..Team::default()
        };
        let mut c = TandemConfig::default();
        let notes = fit_to_team(&mut c, &team);
        assert_eq!(c.planner.bar_length_m, 1.8);
        assert_eq!(c.supervisor.route.bar_length_m, 1.8);
        assert_eq!(c.planner.robot_radius_m, 0.25);
        assert_eq!(c.supervisor.route.robot_radius_m, 0.25);
        // Slower robots bound the planner; faster ones do not speed it up.
        assert_eq!(c.planner.v_max_mps, 0.6);
        assert_eq!(
            c.planner.a_max_mps2,
            TandemConfig::default().planner.a_max_mps2
        );
        assert_eq!(notes.len(), 5, "{notes:?}");
        assert!(notes
            .iter()
            .any(|n| n.starts_with("planner.v_max_mps = 0.6 (was 0.8)")));
    }

    #[test]
    fn a_table_hands_the_planner_its_depth_and_layout() {
        let team = Team {
            object: ObjectKind::Table,
            robots: 4,
            table_size_m: [1.4, 0.8],
            ..Team::default()
        };
        let mut c = TandemConfig::default();
        fit_to_team(&mut c, &team);
        assert_eq!(c.planner.bar_length_m, 1.4);
        assert_eq!(c.planner.object_depth_m, 0.8);
        assert_eq!(c.supervisor.route.bar_length_m, 1.4);
        assert_eq!(c.supervisor.route.object_depth_m, 0.8);
        assert_eq!(c.planner.team_layout_m, team.layout());
        assert_eq!(c.supervisor.d_prog.follow_m, 1.5 + 0.4);
        let fp = c.planner.footprint();
        assert!(!fp.ends_are_robots() && (fp.half_depth - 0.4 / 1.4).abs() < 1e-12);
        assert!(c.planner.validate().is_ok());
    }
}
