//! `compensate_program` on odd and hostile robtargets: confdata, quaternion norms, tooldata;
//! and a quadrant change that must be written and verified with the recomputed confdata.

use rapidfix::compensation::program::{
    ProgramOptions, Status, TargetReport, compensate_program, compensate_program_on,
};
use rapidfix::compensation::{CompensationOptions, Compensator, ProgramFrame};
use rapidfix::ik::ConfData;
use rapidfix::kinematics::Pose;
use rapidfix::{rapid, robots, simulation};

fn compensator() -> Compensator {
    let m = robots::irb140();
    let truth = simulation::table35_truth(&m);
    Compensator::new(
        &m,
        &truth,
        ProgramFrame::Base,
        CompensationOptions::default(),
    )
    .unwrap()
}

fn module(decls: &str, moves: &str) -> String {
    format!("MODULE m\n{decls}PROC main()\n{moves}ENDPROC\nENDMODULE\n")
}

fn run(src: &str) -> (rapid::Program, Vec<TargetReport>, Vec<rapid::Edit>) {
    let prog = rapid::parse("m.mod", src.as_bytes().to_vec()).unwrap();
    let report = compensate_program(&prog, &[], &compensator(), None, &ProgramOptions::default());
    (prog, report.targets, report.edits.into_vec())
}

fn one(target: &str, tool_decl: &str, tool: &str) -> TargetReport {
    let src = module(
        &format!("{tool_decl}CONST robtarget p:={target};\n"),
        &format!("MoveL p, v100, fine, {tool};\n"),
    );
    let (_, mut t, _) = run(&src);
    t.remove(0)
}

fn failed_with(t: &TargetReport, text: &str) {
    assert_eq!(t.status, Status::Failed, "{t:?}");
    let reason = t.reason.as_deref().unwrap_or("");
    assert!(reason.contains(text), "{reason}");
}

const EAX: &str = "[9E9,9E9,9E9,9E9,9E9,9E9]";

#[test]
fn implausible_confdata_fails_instead_of_being_replaced_silently() {
    for (conf, expect) in [
        (
            "[1e9,0,0,0]",
            "cf1 = 1e9 is a quadrant axis 1 never reaches",
        ),
        ("[-5,0,0,0]", "cf1 = -5 is a quadrant axis 1 never reaches"),
        (
            "[0,0,1e30,0]",
            "cf6 = 1e30 is a quadrant axis 6 never reaches",
        ),
        ("[0,3.7,0,0]", "cf4 = 3.7 is not a whole number"),
        ("[0,0,0,9]", "cfx = 9, must be 0-7"),
        ("[0,0,0,-1]", "cfx = -1, must be 0-7"),
        ("[0,0,0,1e30]", "cfx = 1e30, must be 0-7"),
    ] {
        let t = one(
            &format!("[[500,0,400],[0,0,1,0],{conf},{EAX}]"),
            "",
            "tool0",
        );
        failed_with(&t, expect);
    }
}

#[test]
fn quaternions_far_from_unit_norm_fail() {
    for q in ["[0,0,1e-12,0]", "[0,0,1e12,0]", "[0,0,0.4,0]"] {
        let t = one(&format!("[[500,0,400],{q},[0,0,0,0],{EAX}]"), "", "tool0");
        failed_with(&t, "is far from 1: not an orientation");
    }
    // Slightly off (8 printed decimals): normalised with a readable warning.
    let t = one(
        &format!("[[500,0,400],[0,0,1.00002,0],[-1,0,-2,0],{EAX}]"),
        "",
        "tool0",
    );
    assert_eq!(t.status, Status::Compensated, "{t:?}");
    assert!(
        t.warnings.iter().any(|w| w.contains("|q| - 1 = 2.0e-5")),
        "{:?}",
        t.warnings
    );
}

#[test]
fn tool_with_a_zero_quaternion_names_the_tool_and_its_line() {
    let t = one(
        &format!("[[500,0,400],[0,0,1,0],[0,0,0,0],{EAX}]"),
        "PERS tooldata tZero:=[TRUE,[[0,0,100],[0,0,0,0]],[1,[0,0,0],[1,0,0,0],0,0,0]];\n",
        "tZero",
    );
    failed_with(
        &t,
        "tool 'tZero' (m.mod:2) tframe: its quaternion has norm 0",
    );
}

#[test]
fn huge_coordinates_fail_with_a_readable_message() {
    let t = one(
        &format!("[[1e30,0,400],[0,0,1,0],[0,0,0,0],{EAX}]"),
        "",
        "tool0",
    );
    failed_with(&t, "1.000e30 mm from the joint-2 axis");
}

/// A target with axis 1 a hair from 0°: compensation moves it across, the written confdata
/// is the recomputed one, and it is what the verification used.
#[test]
fn quadrant_change_writes_and_verifies_the_new_confdata() {
    let comp = compensator();
    let mut seen = 0;
    for eps_deg in [-0.002f64, 0.002] {
        let q = [eps_deg.to_radians(), 0.3, -0.2, 0.7, 0.8, 0.6];
        let pose: Pose = comp.ik().fk_flange(&q);
        let c = comp.ik().confdata(&q).unwrap();
        let quat = pose.quaternion();
        let target = format!(
            "[[{:.6},{:.6},{:.6}],[{:.9},{:.9},{:.9},{:.9}],[{},{},{},{}],{EAX}]",
            pose.t.x,
            pose.t.y,
            pose.t.z,
            quat[0],
            quat[1],
            quat[2],
            quat[3],
            c.cf1,
            c.cf4,
            c.cf6,
            c.cfx
        );
        let src = module(
            &format!("CONST robtarget p:={target};\n"),
            "MoveL p, v100, fine, tool0;\n",
        );
        let (prog, targets, edits) = run(&src);
        let t = &targets[0];
        assert_eq!(t.status, Status::Compensated, "{t:?}");
        if !t.conf_changed {
            continue;
        }
        seen += 1;
        // Axis 1 only slipped across the border by the size of the correction: the recomputed
        // confdata is written (and reported in conf_changed) without a warning.
        assert!(
            !t.warnings.iter().any(|w| w.contains("confdata written as")),
            "{:?}",
            t.warnings
        );
        let out = rapid::parse("o", prog.rewrite(&edits).unwrap()).unwrap();
        let w = &out.robtargets()[0];
        let cf = w.robconf_values();
        let written = ConfData::new(cf[0] as i32, cf[1] as i32, cf[2] as i32, cf[3] as i32);
        assert_ne!(written, c, "the written confdata is the recomputed one");
        // The written target, solved with the written confdata, has joints in that confdata.
        let t3 = w.trans_values();
        let wp = Pose::from_translation_quaternion(
            nalgebra::Vector3::new(t3[0], t3[1], t3[2]),
            w.rot_values(),
        );
        let sol = comp
            .ik()
            .solve_conf(&wp, &written, &Default::default())
            .unwrap();
        assert_eq!(comp.ik().confdata(&sol.q).unwrap(), written);
        assert!(t.after_mm.unwrap() <= 1e-3);
    }
    assert_eq!(seen, 1, "exactly one side of 0° changes quadrant");
}

/// confdata that does not fit the target at all (axis 6 at 114° programmed as quadrant 0):
/// the written confdata is the one the robot reaches it with, and the warning says why.
#[test]
fn confdata_that_does_not_fit_is_rewritten_with_a_warning() {
    let comp = compensator();
    let q = [0.3, 0.3, -0.2, 0.7, 0.8, 2.0];
    let pose: Pose = comp.ik().fk_flange(&q);
    let quat = pose.quaternion();
    let c = comp.ik().confdata(&q).unwrap();
    assert_eq!(c.cf6, 1);
    let target = format!(
        "[[{:.6},{:.6},{:.6}],[{:.9},{:.9},{:.9},{:.9}],[{},{},0,{}],{EAX}]",
        pose.t.x, pose.t.y, pose.t.z, quat[0], quat[1], quat[2], quat[3], c.cf1, c.cf4, c.cfx
    );
    let src = module(
        &format!("CONST robtarget p:={target};\n"),
        "MoveL p, v100, fine, tool0;\n",
    );
    let (_, targets, _) = run(&src);
    let t = &targets[0];
    assert_eq!(t.status, Status::Compensated, "{t:?}");
    assert!(t.conf_changed);
    assert!(
        t.warnings
            .iter()
            .any(|w| w.contains("does not fit the target on the nominal robot either")),
        "{:?}",
        t.warnings
    );
}

#[test]
fn an_undeclared_tool_is_named_as_each_move_spells_it_whatever_the_threads() {
    // Many targets, the same undeclared tool spelled two ways, and a declared one in mixed
    // case: each failure names its own move's spelling, with 1 thread and with 4.
    let mut decls = String::from(
        "PERS tooldata tGrip:=[TRUE,[[0,0,100],[1,0,0,0]],[1,[0,0,50],[1,0,0,0],0,0,0]];\n",
    );
    let mut moves = String::new();
    for i in 0..400 {
        decls.push_str(&format!(
            "CONST robtarget p{i}:=[[{},0,600],[0,0,1,0],[0,0,0,0],{EAX}];\n",
            400 + i % 50
        ));
        let tool = ["tMissing", "TMISSING", "TGRIP"][i % 3];
        moves.push_str(&format!("MoveL p{i}, v100, fine, {tool};\n"));
    }
    let prog = rapid::parse("m.mod", module(&decls, &moves).into_bytes()).unwrap();
    let comp = compensator();
    for threads in [1, 4] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let report = pool
            .install(|| compensate_program(&prog, &[], &comp, None, &ProgramOptions::default()));
        for (i, t) in report.targets.iter().enumerate() {
            match i % 3 {
                2 => assert_eq!(t.status, Status::Compensated, "{t:?}"),
                k => failed_with(
                    t,
                    &format!("tool '{}' is not declared", ["tMissing", "TMISSING"][k]),
                ),
            }
        }
    }
}

#[test]
fn the_report_and_the_module_are_the_same_on_one_and_two_threads() {
    // More targets than one list of edits holds, every fifth on an undeclared tool (fails
    // without edits), the rest compensated: the edits are collected per run of targets.
    let mut decls = String::from(
        "PERS tooldata tGrip:=[TRUE,[[0,0,100],[1,0,0,0]],[1,[0,0,50],[1,0,0,0],0,0,0]];\n",
    );
    let mut moves = String::new();
    let n = 2 * rapid::EDIT_CHUNK_ITEMS + 300;
    for i in 0..n {
        decls.push_str(&format!(
            "CONST robtarget p{i}:=[[{:.3},{},{}],[0,0,1,0],[0,0,0,0],{EAX}];\n",
            400.0 + (i % 97) as f64 * 1.5,
            (i % 41) as f64 - 20.0,
            550 + i % 60
        ));
        let tool = if i % 5 == 4 { "tMissing" } else { "tGrip" };
        moves.push_str(&format!("MoveL p{i}, v100, fine, {tool};\n"));
    }
    let prog = rapid::parse("m.mod", module(&decls, &moves).into_bytes()).unwrap();
    let comp = compensator();
    let opts = ProgramOptions::default();
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let two = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let a = one.install(|| compensate_program(&prog, &[], &comp, None, &opts));
    let b = two.install(|| compensate_program(&prog, &[], &comp, None, &opts));
    let c = two.install(|| compensate_program_on(&prog, &[], &comp, None, &opts, false));
    let compensated = a
        .targets
        .iter()
        .filter(|t| t.status == Status::Compensated)
        .count();
    assert_eq!(compensated, n - n / 5, "{:?}", a.summary().failed);
    // Each compensated target moves by more than the written precision: 3 to 7 edits each.
    assert!(a.edits.len() >= 3 * compensated, "{}", a.edits.len());
    assert!(a.edits.chunks().len() >= 2);
    let json = |r: &rapidfix::compensation::program::ProgramReport| {
        serde_json::to_string(&r.targets).unwrap()
    };
    assert_eq!(json(&a), json(&b));
    assert_eq!(json(&a), json(&c));
    assert_eq!(a.edits, b.edits);
    assert_eq!(a.edits, c.edits);
    let bytes = prog.rewrite_lists(&a.edits).unwrap();
    assert_ne!(bytes, prog.source());
    assert_eq!(two.install(|| prog.rewrite_lists(&b.edits)).unwrap(), bytes);
    assert_eq!(prog.rewrite(&c.edits.clone().into_vec()).unwrap(), bytes);
}
