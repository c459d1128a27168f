//! The pre-deployment verdict (`rapidfix check`), external axes that fail loudly, and the
//! robot's base frame (`--base-frame`).

mod common;

use common::{out, rapidfix};
use rapidfix::kinematics::Pose;
use rapidfix::{rapid, robots};
use std::path::Path;

/// shared/ (`None`, with a note, where it is absent outside CI).
fn shared() -> Option<std::path::PathBuf> {
    common::shared_dir()
}

#[test]
fn irb120_backup_main_module_has_one_failure_at_the_axis1_limit() {
    let Some(s) = shared() else {
        return;
    };
    let path = s.join("backups/irb120_topsy_BACKUP_2024-08-08/RAPID/TASK1/PROGMOD/MainModule.mod");
    let (code, stdout, stderr) = out(rapidfix()
        .args(["check", "--robot", "irb120", "--json"])
        .arg(&path));
    assert_eq!(code, 3, "{stderr}");
    let rows: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).expect("JSON lines"))
        .collect();
    let targets = &rows[..rows.len() - 1];
    assert_eq!(targets.len(), 49);
    let failed: Vec<&serde_json::Value> = targets
        .iter()
        .filter(|t| !t["failures"].as_array().unwrap().is_empty())
        .collect();
    assert_eq!(failed.len(), 1);
    assert_eq!(failed[0]["line"], 18);
    let why = failed[0]["failures"][0].as_str().unwrap();
    assert!(
        why.contains("beyond a joint limit") && why.contains("165.0052"),
        "{why}"
    );
    assert!(
        targets.iter().all(|t| t["confdata_fits"] != false),
        "no confdata warning"
    );
    assert!(
        targets
            .iter()
            .all(|t| t["warnings"].as_array().unwrap().is_empty())
    );
    let summary = &rows[rows.len() - 1]["summary"];
    assert_eq!(summary["failed"], 1);
    assert_eq!(summary["confdata_misfits"], 0);
}

/// A calibration of the embedded default, written into `dir`.
fn calibrate_in(dir: &Path) {
    let (code, _, err) = out(rapidfix().current_dir(dir).arg("calibrate"));
    assert_eq!(code, 0, "{err}");
}

const EAX_MODULE: &str = "MODULE Track\n  CONST robtarget pFixed:=[[600.221257,138.335202,725.9668],[0.135820681,0.440150723,0.734446968,0.498405192],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\n  CONST robtarget pTrack:=[[600.221257,138.335202,705.9668],[0.135820681,0.440150723,0.734446968,0.498405192],[0,0,0,0],[1200,9E9,9E9,9E9,9E9,9E9]];\n  PROC main()\n    MoveJ pFixed, v100, fine, tool0;\n    MoveL pTrack, v100, fine, tool0;\n  ENDPROC\nENDMODULE\n";

#[test]
fn a_connected_external_axis_fails_loudly_unless_declared_fixed_base() {
    let dir = tempfile::tempdir().unwrap();
    calibrate_in(dir.path());
    std::fs::write(dir.path().join("track.mod"), EAX_MODULE).unwrap();
    let (code, stdout, stderr) =
        out(rapidfix()
            .current_dir(dir.path())
            .args(["compensate", "track.mod", "-o", "out.mod"]));
    assert_eq!(code, 3, "{stdout}{stderr}");
    assert!(
        stderr.contains("track.mod:3:")
            && stderr.contains("external axis a = 1200")
            && stderr.contains("not compensated"),
        "{stderr}"
    );
    assert!(!dir.path().join("out.mod").exists(), "no module written");
    // `check` fails the same target.
    let (code, stdout, _) = out(rapidfix().current_dir(dir.path()).args([
        "check",
        "--calibration",
        "calibration.json",
        "track.mod",
    ]));
    assert_eq!(code, 3);
    assert!(
        stdout.contains("pTrack: fails: external axis a = 1200"),
        "{stdout}"
    );
    // Declared fixed-base: compensated, and the report says so for that target.
    let (code, stdout, stderr) = out(rapidfix().current_dir(dir.path()).args([
        "compensate",
        "track.mod",
        "-o",
        "out.mod",
        "--external-axes",
        "fixed-base",
        "--report",
        "rep",
    ]));
    assert_eq!(code, 0, "{stdout}{stderr}");
    assert!(stdout.contains("compensated and verified: 2"), "{stdout}");
    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("rep/report.json")).unwrap())
            .unwrap();
    let track = rep["targets"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["label"] == "pTrack")
        .expect("pTrack in the report");
    assert!(
        track["warnings"]
            .as_array()
            .unwrap()
            .iter()
            .any(|w| w.as_str().unwrap().contains("fixed-base")),
        "{track}"
    );
}

fn pose_of(t: &rapid::RobTarget) -> Pose {
    let p = t.trans_values();
    Pose::from_translation_quaternion(nalgebra::Vector3::new(p[0], p[1], p[2]), t.rot_values())
}

#[test]
fn a_ceiling_robot_lands_exactly_as_a_floor_robot() {
    // Floor program: targets in the robot base frame. Ceiling cell: the base hangs 2000 mm
    // up, turned half a turn about x; the same targets written in the world frame.
    use rapidfix::ik::Ik;
    let m = robots::irb140();
    let ik = Ik::from_model(&m).unwrap();
    let base = Pose::from_translation_quaternion(
        nalgebra::Vector3::new(300.0, -50.0, 2000.0),
        [0.0, 1.0, 0.0, 0.0],
    );
    let joints = [
        [0.2, 0.3, -0.2, 0.5, 0.8, -0.4],
        [-0.7, 0.1, 0.2, -1.1, -0.9, 2.0],
        [1.2, -0.3, -0.5, 2.2, 1.3, 0.3],
    ];
    let mut floor = String::from("MODULE Floor\n");
    let mut ceiling = String::from("MODULE Ceiling\n");
    let mut moves = String::new();
    for (k, q) in joints.iter().enumerate() {
        let t = m.flange_pose(&m.nominal, q);
        let c = ik.confdata(q).unwrap();
        let w = base.compose(&t);
        for (text, p) in [(&mut floor, t), (&mut ceiling, w)] {
            let qt = p.quaternion();
            text.push_str(&format!(
                "  CONST robtarget p{k}:=[[{:.6},{:.6},{:.6}],[{:.9},{:.9},{:.9},{:.9}],[{},{},{},{}],[9E9,9E9,9E9,9E9,9E9,9E9]];\n",
                p.t.x, p.t.y, p.t.z, qt[0], qt[1], qt[2], qt[3], c.cf1, c.cf4, c.cf6, c.cfx
            ));
        }
        moves.push_str(&format!("    MoveJ p{k}, v100, fine, tool0;\n"));
    }
    for text in [&mut floor, &mut ceiling] {
        text.push_str("  PROC main()\n");
        text.push_str(&moves);
        text.push_str("  ENDPROC\nENDMODULE\n");
    }
    let dir = tempfile::tempdir().unwrap();
    calibrate_in(dir.path());
    std::fs::write(dir.path().join("floor.mod"), &floor).unwrap();
    std::fs::write(dir.path().join("ceiling.mod"), &ceiling).unwrap();
    let (code, o, e) = out(rapidfix().current_dir(dir.path()).args([
        "compensate",
        "floor.mod",
        "-o",
        "floor.out.mod",
    ]));
    assert_eq!(code, 0, "{o}{e}");
    // Without the base frame the ceiling targets are out of reach.
    let (code, _, _) = out(rapidfix().current_dir(dir.path()).args([
        "compensate",
        "ceiling.mod",
        "-o",
        "bad.mod",
    ]));
    assert_eq!(code, 3);
    let (code, o, e) = out(rapidfix().current_dir(dir.path()).args([
        "compensate",
        "ceiling.mod",
        "-o",
        "ceiling.out.mod",
        "--base-frame",
        "300,-50,2000,0,1,0,0",
    ]));
    assert_eq!(code, 0, "{o}{e}");
    let f = rapid::read(&dir.path().join("floor.out.mod")).unwrap();
    let c = rapid::read(&dir.path().join("ceiling.out.mod")).unwrap();
    for (a, b) in f.robtargets().iter().zip(c.robtargets()) {
        let in_base = base.inverse().compose(&pose_of(b));
        let pa = pose_of(a);
        let dt = (in_base.t - pa.t).norm();
        let dr = (in_base.r - pa.r).amax();
        assert!(dt < 5e-6, "{}: {dt:.2e} mm", a.label());
        assert!(dr < 1e-8, "{}: {dr:.2e}", a.label());
        assert_eq!(a.robconf_values(), b.robconf_values());
    }
    // A bad quaternion is a usage error naming the flag.
    let (code, _, e) = out(rapidfix().current_dir(dir.path()).args([
        "compensate",
        "ceiling.mod",
        "--dry-run",
        "--base-frame",
        "0,0,0,2,0,0,0",
    ]));
    assert_eq!(code, 2, "{e}");
    assert!(e.contains("--base-frame"), "{e}");
}

#[test]
fn check_and_targets_read_whole_backups() {
    let Some(s) = shared() else {
        return;
    };
    let b120 = s.join("backups/irb120_topsy_BACKUP_2024-08-08");
    let b1200 = s.join("backups/irb1200_samxl_grinding");
    // The IRB 120's task: MainModule's line 18 and Hanoi's Shaft1–3 (several tool/wobj pairs).
    let (code, stdout, stderr) = out(rapidfix().args(["check", "--robot", "irb120"]).arg(&b120));
    assert_eq!(code, 3, "{stderr}");
    assert!(
        stdout.contains("summary: 56 robtargets, 4 fail"),
        "{stdout}"
    );
    for shaft in ["Shaft1", "Shaft2", "Shaft3"] {
        assert!(
            stdout.contains(&format!(
                "{shaft}: fails: used with several tool/wobj pairs"
            )),
            "{stdout}"
        );
    }
    // The IRB 1200's controller runs Absolute Accuracy: a failure of the verdict, with evidence.
    let (code, stdout, stderr) = out(rapidfix()
        .args(["check", "--robot", "irb1200-5-0.9"])
        .arg(&b1200));
    assert_eq!(code, 3, "{stdout}");
    assert!(
        stderr.contains("Absolute Accuracy") && stderr.contains("603-1"),
        "{stderr}"
    );
    assert!(
        stdout.contains("0 fail"),
        "its targets themselves run: {stdout}"
    );
    let (code, _, stderr) = out(rapidfix()
        .args([
            "check",
            "--robot",
            "irb1200-5-0.9",
            "--ignore-absolute-accuracy",
        ])
        .arg(&b1200));
    assert_eq!(code, 0, "{stderr}");
    // Another robot than the backup's: refused, naming both.
    let (code, _, stderr) = out(rapidfix().args(["check", "--robot", "irb140"]).arg(&b120));
    assert_eq!(code, 1);
    assert!(
        stderr.contains("ROB1_120_0.58_3") && stderr.contains("irb140"),
        "{stderr}"
    );
    // `targets` on a backup: the robot, then per task and module.
    let (code, stdout, stderr) = out(rapidfix().arg("targets").arg(&b120));
    assert_eq!(code, 0, "{stderr}");
    assert!(
        stdout.contains("robot ROB_1 \"ROB1_120_0.58_3\" (preset irb120)"),
        "{stdout}"
    );
    assert!(
        stdout.contains("== task TASK1 (T_ROB1) (3 modules)"),
        "{stdout}"
    );
    assert!(stdout.contains("MainModule.mod: 49 robtargets"), "{stdout}");
}

#[test]
fn synchronised_multimove_moves_fail_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    calibrate_in(dir.path());
    std::fs::write(
        dir.path().join("sync.mod"),
        "MODULE Sync\n  CONST robtarget pA:=[[600.221257,138.335202,725.9668],[0.135820681,0.440150723,0.734446968,0.498405192],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\n  CONST robtarget pB:=[[600.221257,138.335202,705.9668],[0.135820681,0.440150723,0.734446968,0.498405192],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\n  PROC main()\n    MoveJ pA, v100, fine, tool0;\n    MoveL \\ID:=10, pB, v100, fine, tool0;\n  ENDPROC\nENDMODULE\n",
    )
    .unwrap();
    let (code, stdout, stderr) =
        out(rapidfix()
            .current_dir(dir.path())
            .args(["compensate", "sync.mod", "-o", "out.mod"]));
    assert_eq!(code, 3, "{stdout}{stderr}");
    assert!(
        stderr.contains("sync.mod:3:") && stderr.contains("synchronised MultiMove move"),
        "{stderr}"
    );
    assert!(stdout.contains("compensated and verified: 1"), "{stdout}");
}
