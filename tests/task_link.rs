//! A program is a set of modules: targets declared in one module and moved to from another,
//! through assignments and arrays initialised from names (`rapid::task::link`).

mod common;

use common::{out, rapidfix};
use rapidfix::rapid;

fn corpus(name: &str) -> std::path::PathBuf {
    common::shared_dir()
        .expect("shared/ (set RAPIDFIX_SHARED)")
        .join("rapid_corpus")
        .join(name)
}

const TARGETS: &str = "umairfaisal__Snakes-and-Ladders-Game-with-ABB-Robot-__Robtargets.mod";
const MOVES: &str = "umairfaisal__Snakes-and-Ladders-Game-with-ABB-Robot-__SnakesAndLadders.mod";

#[test]
fn snakes_and_ladders_targets_are_reached_through_arrays_and_assignments() {
    if common::shared_dir().is_none() {
        return;
    }
    let mut modules = vec![
        rapid::read(&corpus(TARGETS)).expect("parses"),
        rapid::read(&corpus(MOVES)).expect("parses (arrays of names are valid RAPID)"),
    ];
    let before = modules[0]
        .robtargets()
        .iter()
        .filter(|t| t.usages.iter().any(|u| u.role.is_motion()))
        .count();
    assert_eq!(before, 0, "alone, the data module has no moves");
    let report = rapid::task::link(&mut modules);
    assert!(report.usages_added > 100, "{report:?}");
    let targets = modules[0].robtargets();
    assert_eq!(targets.len(), 114);
    let used: Vec<&rapid::RobTarget> = targets
        .iter()
        .filter(|t| t.usages.iter().any(|u| u.role.is_motion()))
        .collect();
    assert_eq!(used.len(), 108);
    let mut unused: Vec<String> = targets
        .iter()
        .filter(|t| !t.usages.iter().any(|u| u.role.is_motion()))
        .map(|t| t.label())
        .collect();
    unused.sort();
    assert_eq!(
        unused,
        [
            "AboveStartAPosition",
            "DiceAbovePickPos",
            "DicePickupPos",
            "DiceThrowPos",
            "Home",
            "StartPosition"
        ]
    );
    // Every reached target is moved to with the gripper in the board's frame.
    for t in &used {
        assert_eq!(
            t.tool_wobj_pairs(),
            vec![(Some("ServoGripperTCP".into()), Some("Board".into()))],
            "{}",
            t.label()
        );
    }
    // Position7 is reached only through PickPositions{…} and an assignment.
    let p7 = targets.iter().find(|t| t.label() == "Position7").unwrap();
    assert!(
        p7.usages
            .iter()
            .all(|u| u.instruction().starts_with("Move"))
    );
}

#[test]
fn the_pair_compensates_as_one_program_on_a_simulated_irb1200() {
    if common::shared_dir().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| out(rapidfix().current_dir(dir.path()).args(args));
    let (c, _, e) = run(&[
        "simulate",
        "--model",
        "irb1200-5-0.9",
        "--points",
        "40",
        "-o",
        "m.csv",
    ]);
    assert_eq!(c, 0, "{e}");
    let (c, _, e) = run(&[
        "calibrate",
        "--model",
        "irb1200-5-0.9",
        "--measurements",
        "m.csv",
        "-o",
        "cal.json",
    ]);
    assert_eq!(c, 0, "{e}");
    let t = corpus(TARGETS);
    let m = corpus(MOVES);
    let (c, o, e) = run(&[
        "compensate",
        t.to_str().unwrap(),
        "--with",
        m.to_str().unwrap(),
        "--calibration",
        "cal.json",
        "-o",
        "out.mod",
    ]);
    assert_eq!(c, 0, "{o}{e}");
    assert!(
        o.contains("compensated and verified: 108   unchanged: 6   failed: 0"),
        "{o}"
    );
    let written = rapid::read(&dir.path().join("out.mod")).unwrap();
    let moved = written
        .robtargets()
        .iter()
        .zip(rapid::read(&t).unwrap().robtargets())
        .filter(|(a, b)| a.trans_values() != b.trans_values())
        .count();
    assert_eq!(moved, 108);
}
