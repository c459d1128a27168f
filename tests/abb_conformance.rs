//! Conformance with what ABB wrote, not with our own references (issue: ABB's tool0).
//!
//! - ABB's documented tool0 facts (`reference/irb140_reference.json`, key `abb_tool0`);
//! - real programs whose robot is known (`rapid_corpus/MANIFEST.tsv`, last column) and a real
//!   controller backup: the share of targets whose programmed confdata fits the nominal robot;
//! - the compensated confdata of targets far from quadrant borders is the programmed one.

mod common;

use nalgebra::Vector3;
use rapidfix::compensation::program::{ConfFit, ConfFitReport, confdata_fits};
use rapidfix::compensation::{CompensationOptions, Compensator, ProgramFrame};
use rapidfix::ik::{ConfData, ConfOptions, Ik};
use rapidfix::kinematics::Model;
use rapidfix::{rapid, robots};
use serde_json::Value;
use std::path::{Path, PathBuf};

/// The reference vectors (`None`, with a note, where shared/ is absent outside CI).
fn reference() -> Option<Value> {
    let dir = common::shared_dir()?;
    let text = std::fs::read_to_string(dir.join("reference/irb140_reference.json"))
        .expect("reference/irb140_reference.json");
    Some(serde_json::from_str(&text).expect("valid JSON"))
}

fn f(v: &Value) -> f64 {
    v.as_f64().expect("number")
}

fn vec_of(v: &Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(f).collect()
}

fn rad6(deg: &[f64]) -> [f64; 6] {
    std::array::from_fn(|j| deg[j].to_radians())
}

/// Distance between two unit quaternions [w, x, y, z], sign-free (≈ half the angle, rad).
fn quat_distance(a: [f64; 4], b: &[f64]) -> f64 {
    let d = |s: f64| {
        (0..4)
            .map(|k| (a[k] - s * b[k]).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    d(1.0).min(d(-1.0))
}

/// Checks one ABB fact: tool0 pose at joint values (deg) and the confdata of those joints.
fn check_fact(model: &Model, q_deg: &[f64], pos_mm: &[f64], quat: &[f64], conf: &[f64]) {
    let q = rad6(q_deg);
    let tool0 = model.flange_pose(&model.nominal, &q);
    let dp = (tool0.t - Vector3::new(pos_mm[0], pos_mm[1], pos_mm[2])).norm();
    assert!(
        dp < 1e-6,
        "{}: q {q_deg:?}: tool0 {:?} is {dp:.3e} mm from ABB's",
        model.name,
        tool0.t
    );
    // ABB's figures are given to 8–12 digits.
    let da = quat_distance(tool0.quaternion(), quat);
    assert!(
        da < 1e-8,
        "{}: q {q_deg:?}: tool0 quaternion {da:.3e} from ABB's",
        model.name
    );
    let ik = Ik::from_model(model).expect("ABB shape");
    let c = ik.confdata(&q).expect("finite");
    let expect = ConfData::new(
        conf[0] as i32,
        conf[1] as i32,
        conf[2] as i32,
        conf[3] as i32,
    );
    assert_eq!(c, expect, "{}: confdata at q {q_deg:?}", model.name);
    // The controller's inverse with that confdata returns these joints (away from q5 = 0,
    // where only q4 + q6 is determined).
    if q_deg[4].abs() > 1.0 {
        let exact = ConfOptions {
            exact_quadrants: true,
            ..ConfOptions::default()
        };
        let sol = ik
            .solve_conf(&tool0, &expect, &exact)
            .expect("reachable in its confdata");
        for (j, (got, want)) in sol.q.iter().zip(&q).enumerate() {
            assert!(
                (got - want).abs() < 1e-9,
                "{}: q{} {got} vs {want}",
                model.name,
                j + 1
            );
        }
    }
}

#[test]
fn tool0_is_link6_turned_half_a_turn() {
    let Some(r) = reference() else {
        return;
    };
    let m = robots::irb140();
    let expect = &r["abb_tool0"]["tool0_from_link6_flange"];
    let rot = m.flange.pose().r;
    for i in 0..3 {
        for j in 0..3 {
            assert!(
                (rot[(i, j)] - f(&expect[i][j])).abs() < 1e-12,
                "R[{i}][{j}]"
            );
        }
    }
}

#[test]
fn irb140_reproduces_abbs_tool0_facts() {
    let Some(r) = reference() else {
        return;
    };
    let facts = r["abb_tool0"]["irb140_facts"].as_array().expect("facts");
    assert_eq!(facts.len(), 6);
    // The presets without a measuring tool and with the thesis's one share tool0.
    for m in [robots::irb140(), robots::irb140_thesis()] {
        for fact in facts {
            check_fact(
                &m,
                &vec_of(&fact["q_deg"]),
                &vec_of(&fact["tool0_pos_mm"]),
                &vec_of(&fact["tool0_quat_wxyz"]),
                &vec_of(&fact["confdata"]),
            );
        }
    }
}

#[test]
fn irb120_reproduces_abbs_home_pose() {
    let Some(r) = reference() else {
        return;
    };
    let h = &r["abb_tool0"]["irb120_home"];
    check_fact(
        &robots::irb120(),
        &vec_of(&h["q_deg"]),
        &vec_of(&h["tool0_pos_mm"]),
        &vec_of(&h["tool0_quat_wxyz"]),
        &vec_of(&h["confdata"]),
    );
}

fn corpus(name: &str) -> PathBuf {
    common::shared_dir()
        .expect("shared/")
        .join("rapid_corpus")
        .join(name)
}

fn nominal_compensator(model: &Model) -> Compensator {
    Compensator::new(
        model,
        &model.nominal,
        ProgramFrame::Base,
        CompensationOptions::default(),
    )
    .expect("nominal compensator")
}

fn fits(path: &Path, context: &[&Path], model: &Model) -> ConfFitReport {
    let mut modules = vec![rapid::read(path).expect("parses")];
    modules.extend(context.iter().map(|c| rapid::read(c).expect("parses")));
    // The modules are one task: moves in one reach targets declared in another.
    rapid::task::link(&mut modules);
    let p = modules.remove(0);
    let rep = confdata_fits(&p, &modules, &nominal_compensator(model));
    let (ok, scored) = rep.share();
    println!(
        "{}: {ok} of {scored} scored targets fit the nominal {} ({} literals)",
        path.file_name().unwrap().to_string_lossy(),
        model.name,
        rep.targets.len()
    );
    rep
}

#[test]
fn irb120_backup_main_module_fits_48_of_48() {
    let Some(dir) = common::shared_dir() else {
        return;
    };
    let path =
        dir.join("backups/irb120_topsy_BACKUP_2024-08-08/RAPID/TASK1/PROGMOD/MainModule.mod");
    let rep = fits(&path, &[], &robots::irb120());
    assert_eq!(rep.share(), (48, 48));
    assert!(!rep.all_zero_confdata());
}

#[test]
fn robotica_unal_irb140_fits_about_70_percent() {
    if common::shared_dir().is_none() {
        return;
    }
    // The module's first block of targets (lines 2–24) was typed by hand: its wrist quadrants
    // are one off; the targets taught on the robot fit.
    let m1 = corpus("Robotica-UNAL-G3-A__robotics_lab1__RAPID__Module1.mod");
    let cal = corpus("Robotica-UNAL-G3-A__robotics_lab1__RAPID__CalibData.mod");
    let rep = fits(&m1, &[&cal], &robots::irb140());
    let (ok, scored) = rep.share();
    assert_eq!((ok, scored), (57, 82), "69.5 %");
    let misfit = |lo: usize, hi: usize| {
        rep.targets
            .iter()
            .filter(|t| (lo..=hi).contains(&t.line) && matches!(t.fit, ConfFit::DoesNotFit { .. }))
            .count()
    };
    assert_eq!(misfit(2, 24), 20, "hand-typed block");
    assert!(misfit(25, 90) <= 5, "taught targets: {}", misfit(25, 90));
}

#[test]
fn placeholder_confdata_and_undeclared_tools_are_not_scored() {
    if common::shared_dir().is_none() {
        return;
    }
    // DP.mod (IRB 120-3/0.6): every target carries confdata [0,0,0,0].
    let rep = fits(
        &corpus("rparak__VInRoS_ABB_RS__BACKUP__120-101618_BACKUP_2024-06-25__HOME__DP.mod"),
        &[],
        &robots::irb120(),
    );
    let (_, scored) = rep.share();
    assert!(scored > 100, "DP.mod: {scored} targets with their tool");
    assert!(
        rep.all_zero_confdata(),
        "DP.mod: scored targets all [0,0,0,0]"
    );
    // Theyloramaya's IRB 140 module uses tooldata marcadorf, which it does not declare.
    let rep = fits(
        &corpus("Theyloramaya__ABB-IRB-140--Robot-Industrial__RAPID_CODE__Module1.mod"),
        &[],
        &robots::irb140(),
    );
    let undeclared = rep
        .targets
        .iter()
        .filter(
            |t| matches!(&t.fit, ConfFit::NotScored { reason } if reason.contains("not declared")),
        )
        .count();
    assert!(
        undeclared > 0,
        "targets with an undeclared tool are not scored"
    );
}

/// A module of `n` tool0 targets of the IRB 140 at joint values at least 5° from every
/// quadrant border of axes 1, 4, 6 (and |q5| ≥ 20°, away from the wrist singularity), written
/// as ABB writes them: tool0 pose (SPEC §2.2) and the confdata of those joints.
fn tool0_module(n: usize) -> String {
    use rand::{RngExt, SeedableRng};
    let m = robots::irb140();
    let ik = Ik::from_model(&m).expect("shape");
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let mut interior = |lo_deg: f64, hi_deg: f64| -> f64 {
        loop {
            let v: f64 = rng.random_range(lo_deg..hi_deg);
            let r = v.rem_euclid(90.0);
            if (5.0..=85.0).contains(&r) {
                return v.to_radians();
            }
        }
    };
    let mut lines = vec!["MODULE Tool0Targets".to_string()];
    let mut moves = Vec::new();
    let mut k = 0;
    while k < n {
        let q1 = interior(-170.0, 170.0);
        let q4 = interior(-190.0, 190.0);
        let q6 = interior(-390.0, 390.0);
        let mut q5 = interior(-110.0, 110.0);
        if q5.abs() < 20f64.to_radians() {
            q5 = q5.signum() * 20f64.to_radians() + q5;
        }
        let q = [q1, 0.3 - 0.5 * (k as f64 / n as f64), -0.2, q4, q5, q6];
        let t = m.flange_pose(&m.nominal, &q);
        let c = ik.confdata(&q).expect("finite");
        let qt = t.quaternion();
        lines.push(format!(
            "  CONST robtarget p{k}:=[[{:.6},{:.6},{:.6}],[{:.9},{:.9},{:.9},{:.9}],[{},{},{},{}],[9E9,9E9,9E9,9E9,9E9,9E9]];",
            t.t.x, t.t.y, t.t.z, qt[0], qt[1], qt[2], qt[3], c.cf1, c.cf4, c.cf6, c.cfx
        ));
        moves.push(format!("    MoveJ p{k}, v100, fine, tool0;"));
        k += 1;
    }
    lines.push("  PROC main()".into());
    lines.extend(moves);
    lines.push("  ENDPROC".into());
    lines.push("ENDMODULE".into());
    lines.join("\n") + "\n"
}

fn confdata_of(path: &Path) -> Vec<[f64; 4]> {
    rapid::read(path)
        .expect("parses")
        .robtargets()
        .iter()
        .map(|t| t.robconf_values())
        .collect()
}

#[test]
fn compensation_keeps_the_confdata_of_40_tool0_targets_away_from_borders() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (code, _, err) = common::out(common::rapidfix().current_dir(dir.path()).arg("calibrate"));
    assert_eq!(code, 0, "{err}");
    let prog = dir.path().join("tool0.mod");
    std::fs::write(&prog, tool0_module(40)).expect("write");
    let (code, out, err) = common::out(common::rapidfix().current_dir(dir.path()).args([
        "compensate",
        "tool0.mod",
        "-o",
        "out.mod",
    ]));
    assert_eq!(code, 0, "{out}{err}");
    assert!(out.contains("compensated and verified: 40"), "{out}");
    assert!(!err.contains("confdata written as"), "{err}");
    let before = confdata_of(&prog);
    let after = confdata_of(&dir.path().join("out.mod"));
    assert_eq!(before.len(), 40);
    assert_eq!(before, after, "every confdata kept");
    // And the positions did change (by the calibration's correction, 0.5–5 mm).
    let moved: Vec<f64> = rapid::read(&prog)
        .unwrap()
        .robtargets()
        .iter()
        .zip(
            rapid::read(&dir.path().join("out.mod"))
                .unwrap()
                .robtargets(),
        )
        .map(|(a, b)| {
            let (a, b) = (a.trans_values(), b.trans_values());
            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
        })
        .collect();
    assert!(moved.iter().all(|d| (0.1..10.0).contains(d)), "{moved:?}");
}

/// Runs the embedded default calibration in a fresh folder, writes `module` as `p.mod` there
/// and compensates it to `o.mod`: (folder, exit code, stdout, stderr).
fn compensate_module(module: &str) -> (tempfile::TempDir, i32, String, String) {
    let dir = tempfile::tempdir().expect("temp dir");
    let (code, _, err) = common::out(common::rapidfix().current_dir(dir.path()).arg("calibrate"));
    assert_eq!(code, 0, "{err}");
    std::fs::write(dir.path().join("p.mod"), module).unwrap();
    let (code, out, err) = common::out(common::rapidfix().current_dir(dir.path()).args([
        "compensate",
        "p.mod",
        "-o",
        "o.mod",
    ]));
    (dir, code, out, err)
}

#[test]
fn abbs_own_tool0_target_keeps_its_confdata() {
    // The target ABB's convention gives an IRB 140 at q = (10, 20, −30, 40, 50, 60)°: with the
    // link-6 reading it was written with cf6 −2 (axis 6 at −120° where the robot is at +60°).
    let (dir, code, out, err) = compensate_module(
        "MODULE P\n  CONST robtarget pA:=[[600.221257,138.335202,725.9668],[0.135820681,0.440150723,0.734446968,0.498405192],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\n  PROC main()\n    MoveJ pA, v100, fine, tool0;\n  ENDPROC\nENDMODULE\n",
    );
    assert_eq!(code, 0, "{out}{err}");
    assert_eq!(confdata_of(&dir.path().join("o.mod")), vec![[0.0; 4]]);
    assert!(!err.contains("confdata"), "{err}");
}

#[test]
fn moves_under_confl_off_are_reported() {
    let (_dir, code, out, err) = compensate_module(
        "MODULE P\n  CONST robtarget pA:=[[600.221257,138.335202,725.9668],[0.135820681,0.440150723,0.734446968,0.498405192],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\n  CONST robtarget pB:=[[600.221257,138.335202,705.9668],[0.135820681,0.440150723,0.734446968,0.498405192],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\n  PROC main()\n    MoveJ pA, v100, fine, tool0;\n    ConfL\\Off;\n    MoveL pB, v100, fine, tool0;\n    ConfL\\On;\n  ENDPROC\nENDMODULE\n",
    );
    assert_eq!(code, 0, "{out}{err}");
    let warned: Vec<&str> = err.lines().filter(|l| l.contains("ConfL\\Off")).collect();
    assert_eq!(warned.len(), 1, "{err}");
    assert!(
        warned[0].contains("pB") && warned[0].contains("line 7"),
        "{}",
        warned[0]
    );
    assert!(!err.contains("ConfJ\\Off"), "{err}");
}

#[test]
fn irb2600_pyramid_fits_58_percent_one_confdata_for_all() {
    if common::shared_dir().is_none() {
        return;
    }
    // A generator wrote the confdata; the IRB 2600-12/1.85 reaches 576 of the 1000 targets
    // in it (the 1.65 m arm cannot reach p0).
    let rep = fits(
        &corpus(
            "MASCAM__ABB_IRB_2600_Digital_Twin__RAPID_PROGRAMS__pyramid_without_orientation.mod",
        ),
        &[],
        &robots::preset("irb2600-12-1.85").expect("preset"),
    );
    assert_eq!(rep.share(), (576, 1000));
    assert!(!rep.all_zero_confdata());
}

#[test]
fn irb1200_snakes_and_ladders_fits_where_moved_to() {
    if common::shared_dir().is_none() {
        return;
    }
    let rep = fits(
        &corpus("umairfaisal__Snakes-and-Ladders-Game-with-ABB-Robot-__Robtargets.mod"),
        &[&corpus(
            "umairfaisal__Snakes-and-Ladders-Game-with-ABB-Robot-__SnakesAndLadders.mod",
        )],
        &robots::preset("irb1200-5-0.9").expect("preset"),
    );
    // 108 targets are moved to (8 by name, the rest through PickPositions{…}); 2 of them,
    // WinnerPos and WinnerAbovePos, were typed with [0,0,0,0] on the other side of axis 1.
    assert_eq!(rep.share(), (106, 108));
}
