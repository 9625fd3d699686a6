//! Missions of the paper's scenarios end: every planner finds the target within the time
//! limit on a sample of missions, for every window size (the literal reading of Algorithm 1
//! livelocked; DESIGN.md §2). Also checks that the study is deterministic.

use planner::planners::PlannerKind;
use study::scenario::{Scenario, run_scenario};

fn assert_all_found(scenario: &str, planners: &[PlannerKind], missions: usize) {
    let s = Scenario::by_name(scenario).unwrap();
    let run = run_scenario(&s, planners, missions, 5, &|| {}).unwrap();
    for (kind, outcomes) in run.planners.iter().zip(&run.outcomes) {
        let unfinished: Vec<_> = outcomes
            .iter()
            .enumerate()
            .filter(|(_, o)| !o.found())
            .map(|(i, o)| (i, o.end, o.looks))
            .collect();
        assert!(
            unfinished.is_empty(),
            "{scenario} {}: unfinished missions {unfinished:?}",
            kind.name()
        );
    }
}

#[test]
fn windowing_missions_end_for_every_window() {
    let windows: Vec<PlannerKind> = [1, 2, 3, 5, 8, 20]
        .into_iter()
        .map(|w| PlannerKind::Windowing { w })
        .collect();
    assert_all_found("paper-gmm", &windows, 24);
    assert_all_found("paper-gu", &windows, 12);
}

#[test]
fn baselines_and_gain_rate_find_the_target() {
    let planners = [
        PlannerKind::Zigzag,
        PlannerKind::lin_goodrich(),
        PlannerKind::gain_rate(),
    ];
    assert_all_found("paper-gmm", &planners, 12);
    assert_all_found("paper-gu", &planners, 6);
}

#[test]
fn study_is_deterministic() {
    let s = Scenario::by_name("paper-gmm").unwrap();
    let planners = [PlannerKind::Windowing { w: 3 }, PlannerKind::Zigzag];
    let a = run_scenario(&s, &planners, 6, 9, &|| {}).unwrap();
    let b = run_scenario(&s, &planners, 6, 9, &|| {}).unwrap();
    assert_eq!(a.outcomes, b.outcomes);
    let c = run_scenario(&s, &planners, 6, 10, &|| {}).unwrap();
    assert_ne!(a.outcomes, c.outcomes);
}
