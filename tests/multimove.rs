//! MultiMove controller backups: which task drives which robot (SYS.cfg `CAB_TASKS`, MOC.cfg
//! `MECHANICAL_UNIT_GROUP`), one calibration per task (`--calibration TASK=FILE`), tasks without
//! one left alone, and robots on gantries whose every target is a named failure.
//!
//! The backups are synthetic (written here in the controller's own syntax); no shared data is
//! needed.

mod common;

use rapidfix::backup::{self, TaskDrive};
use rapidfix::ik::Ik;
use rapidfix::robots;
use std::path::{Path, PathBuf};

/// A robot of a synthetic MultiMove cell.
struct Rob {
    /// MOC.cfg ROBOT instance (`ROB_1`).
    unit: &'static str,
    /// `-use_robot_type`.
    robot_type: &'static str,
    /// rapidfix preset of that type.
    preset: &'static str,
    /// Task name and folder.
    task: &'static str,
    folder: &'static str,
    /// The gantry its base rides on (`-base_frame_coordinated`), if any.
    gantry: Option<&'static str>,
}

/// A module of `n` tool0 targets of `preset` at joints away from quadrant borders, with moves;
/// on a gantry the targets carry the gantry's axis value (`eax_a`).
fn module(name: &str, preset: &str, n: usize, eax_a: Option<f64>) -> String {
    let m = robots::lookup(preset).expect("preset");
    let ik = Ik::from_model(&m).expect("ABB shape");
    let mut lines = vec![format!("MODULE {name}")];
    let mut moves = Vec::new();
    for k in 0..n {
        let f = k as f64 / n.max(1) as f64;
        let q = [
            (20.0 + 40.0 * f).to_radians(),
            (10.0 + 10.0 * f).to_radians(),
            (-20.0 + 10.0 * f).to_radians(),
            (30.0 + 20.0 * f).to_radians(),
            (45.0 + 10.0 * f).to_radians(),
            (40.0 + 30.0 * f).to_radians(),
        ];
        let t = m.flange_pose(&m.nominal, &q);
        let c = ik.confdata(&q).expect("finite joints");
        let w = t.quaternion();
        let eax = eax_a.map_or("9E9".to_string(), |v| format!("{v}"));
        lines.push(format!(
            "  CONST robtarget p{k}:=[[{:.6},{:.6},{:.6}],[{:.9},{:.9},{:.9},{:.9}],[{},{},{},{}],[{eax},9E9,9E9,9E9,9E9,9E9]];",
            t.t.x, t.t.y, t.t.z, w[0], w[1], w[2], w[3], c.cf1, c.cf4, c.cf6, c.cfx
        ));
        moves.push(format!("    MoveJ p{k}, v100, fine, tool0;"));
    }
    lines.push("  PROC main()".into());
    lines.extend(moves);
    lines.push("  ENDPROC".into());
    lines.push("ENDMODULE".into());
    lines.join("\r\n") + "\r\n"
}

/// Writes a MultiMove backup: one motion task per robot (SYS.cfg group `robN`, with its gantry
/// as `-MechanicalUnit_1`), plus `background` tasks without `-MotionTask`. The robots' mechanical
/// units are named as their ROBOT instances except ROB_2's, which is `M2_ARM` (MOC.cfg
/// MECHANICAL_UNIT `-use_robot` links them).
fn multimove_backup(root: &Path, robs: &[Rob], background: &[(&str, &str)], targets: usize) {
    for d in ["SYSPAR", "BACKINFO"] {
        std::fs::create_dir_all(root.join(d)).unwrap();
    }
    let mut groups = String::from("#\r\nMECHANICAL_UNIT_GROUP:\r\n");
    let mut robots_cfg = String::from("#\r\nROBOT:\r\n");
    let mut cab = String::from("#\r\nCAB_TASKS:\r\n");
    let mut info = String::from(
        "#\r\n# Generated backup file, do not edit.\r\n#\r\n>>SYSTEM_ID:\r\n4600-000000\r\n\r\n>>PRODUCTS_ID:\r\nRobotWare Version: 6.15.00.00\r\n  604-1 MultiMove Coordinated\r\n\r\n",
    );
    for (k, r) in robs.iter().enumerate() {
        let g = format!("rob{}", k + 1);
        groups.push_str(&format!(
            "\r\n      -Name \"{g}\" -Robot \"{}\"",
            arm_unit(r.unit)
        ));
        if let Some(gantry) = r.gantry {
            groups.push_str(&format!(" -MechanicalUnit_1 \"{gantry}\""));
        }
        groups.push_str(" -UseMotionPlanning \"motion_planning_1\"\r\n");
        robots_cfg.push_str(&format!(
            "\r\n      -name \"{}\" -use_robot_serial_number \"rob_{}\"\\\r\n      -use_robot_type \"{}\" -use_robot_calib \"r{}_uncalib\"",
            r.unit,
            k + 1,
            r.robot_type,
            k + 1
        ));
        // An empty -base_frame_coordinated is the default: not moved by another unit.
        robots_cfg.push_str(&format!(
            "\\\r\n      -base_frame_coordinated \"{}\"",
            r.gantry.unwrap_or("")
        ));
        if r.gantry.is_some() {
            robots_cfg.push_str(" -base_frame_pos_z 1.5");
        }
        robots_cfg.push_str("\r\n");
        cab.push_str(&format!(
            "\r\n      -Name \"{}\" -Type \"NORMAL\" -BindRef 0 -Entry \"main\"\\\r\n      -UseMechanicalUnitGroup \"{g}\" -MotionTask \r\n",
            r.task
        ));
        info.push_str(&format!(">>{}: ({},main,)\r\n", r.folder, r.task));
        let dir = root.join("RAPID").join(r.folder);
        std::fs::create_dir_all(dir.join("PROGMOD")).unwrap();
        std::fs::create_dir_all(dir.join("SYSMOD")).unwrap();
        std::fs::write(
            dir.join("PROGMOD/Cell.mod"),
            module("Cell", r.preset, targets, r.gantry.map(|_| 1250.0)),
        )
        .unwrap();
        std::fs::write(
            dir.join("SYSMOD/user.sys"),
            "MODULE user(SYSMODULE)\r\n  VAR num reg1:=0;\r\nENDMODULE\r\n",
        )
        .unwrap();
    }
    for (folder, task) in background {
        cab.push_str(&format!(
            "\r\n      -Name \"{task}\" -Entry \"main\" -TrustLevel \"None\"\r\n"
        ));
        info.push_str(&format!(">>{folder}: ({task},main,)\r\n"));
        let dir = root.join("RAPID").join(folder).join("PROGMOD");
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(
            dir.join("Watch.mod"),
            "MODULE Watch\r\n  PERS num nCycles:=0;\r\n  PROC main()\r\n    nCycles:=nCycles+1;\r\n    WaitTime 1;\r\n  ENDPROC\r\nENDMODULE\r\n",
        )
        .unwrap();
    }
    // Gantry axes as single mechanical units.
    let mut units = String::from("#\r\nMECHANICAL_UNIT:\r\n");
    for r in robs {
        units.push_str(&format!(
            "\r\n      -name \"{}\" -use_robot \"{}\" -standby_state  -activate_at_start_up\r\n",
            arm_unit(r.unit),
            r.unit
        ));
        if let Some(gantry) = r.gantry {
            units.push_str(&format!(
                "\r\n      -name \"{gantry}\" -use_single_0 \"{gantry}\" -allow_move_of_user_frame  -activate_at_start_up\r\n"
            ));
        }
    }
    std::fs::write(
        root.join("SYSPAR/MOC.cfg"),
        format!("MOC:CFG_1.0:6:0::\r\n{units}{robots_cfg}#\r\n"),
    )
    .unwrap();
    // Mechanical unit groups are SYS.cfg's, as ABB's abb_librws reads them.
    std::fs::write(
        root.join("SYSPAR/SYS.cfg"),
        format!("SYS:CFG_1.0:6:0::\r\n{cab}{groups}#\r\n"),
    )
    .unwrap();
    std::fs::write(root.join("BACKINFO/backinfo.txt"), info).unwrap();
}

/// The mechanical unit of ROBOT instance `unit`: its own name, except ROB_2's.
fn arm_unit(unit: &str) -> &str {
    if unit == "ROB_2" { "M2_ARM" } else { unit }
}

/// A calibration of `preset` from 40 simulated poses, written into `dir`.
fn calibration(preset: &str, dir: &Path) -> PathBuf {
    let run = |args: &[&str]| common::out(common::rapidfix().current_dir(dir).args(args));
    let csv = format!("{preset}.csv");
    let out = format!("{preset}.json");
    let (c, _, e) = run(&["simulate", "--model", preset, "--points", "40", "-o", &csv]);
    assert_eq!(c, 0, "{e}");
    let (c, _, e) = run(&[
        "calibrate",
        "--model",
        preset,
        "--measurements",
        &csv,
        "-o",
        &out,
    ]);
    assert_eq!(c, 0, "{e}");
    dir.join(out)
}

fn two_robot_cell(root: &Path) {
    multimove_backup(
        root,
        &[
            Rob {
                unit: "ROB_1",
                robot_type: "ROB1_120_0.58_3",
                preset: "irb120",
                task: "T_ROB1",
                folder: "TASK1",
                gantry: None,
            },
            Rob {
                unit: "ROB_2",
                robot_type: "ROB2_140_0.81_6",
                preset: "irb140",
                task: "T_ROB2",
                folder: "TASK2",
                gantry: None,
            },
        ],
        &[("TASK3", "T_WATCH")],
        12,
    );
}

#[test]
fn each_task_knows_its_robot_from_sys_and_moc() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("cell");
    two_robot_cell(&root);
    let b = backup::read(&root).expect("reads");
    assert_eq!(b.robots.len(), 2);
    assert_eq!(b.tasks.len(), 3);
    let drives: Vec<(String, Option<TaskDrive>)> = b
        .tasks
        .iter()
        .map(|t| (t.label(), t.drive.clone()))
        .collect();
    assert_eq!(drives[0].0, "TASK1 (T_ROB1)");
    assert_eq!(
        drives[0].1,
        Some(TaskDrive::Robot {
            unit: "ROB_1".into(),
            group: Some("rob1".into()),
            other_units: vec![],
        })
    );
    assert!(
        matches!(&drives[1].1, Some(TaskDrive::Robot { unit, .. }) if unit == "ROB_2"),
        "{drives:?}"
    );
    assert!(
        matches!(&drives[2].1, Some(TaskDrive::NotMotion { evidence }) if evidence.contains("SYS.cfg") && evidence.contains("T_WATCH")),
        "{drives:?}"
    );
    // Both real one-robot backups read as before: their one task drives their one robot.
    if let Some(shared) = common::shared_dir() {
        for name in ["irb120_topsy_BACKUP_2024-08-08", "irb1200_samxl_grinding"] {
            let b = backup::read(&shared.join("backups").join(name)).expect("reads");
            assert!(
                matches!(&b.tasks[0].drive, Some(TaskDrive::Robot { unit, group: None, .. }) if unit == "ROB_1"),
                "{name}: {:?}",
                b.tasks[0].drive
            );
        }
    }
}

#[test]
fn the_tree_keeps_of_each_module_only_the_target_reports_it_prints() {
    use rapidfix::compensation::job::{Settings, TreeOutput, TreeRequest, compensate_tree};
    use rapidfix::compensation::program::Status;
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("cell");
    two_robot_cell(&root);
    let specs = [
        backup::CalibrationSpec {
            task: Some("T_ROB1".into()),
            path: calibration("irb120", tmp.path()),
        },
        backup::CalibrationSpec {
            task: Some("TASK2".into()),
            path: calibration("irb140", tmp.path()),
        },
    ];
    let settings = Settings::default();
    let run = compensate_tree(
        &TreeRequest {
            root: &root,
            specs: &specs,
            with: &[],
            output: TreeOutput::OutDir(tmp.path().join("out")),
            dry_run: false,
            allow_partial: false,
            jobs: Some(2),
            settings: &settings,
        },
        &mut |_| {},
    )
    .expect("runs");
    assert!(run.written);
    let compensated: usize = run.modules.iter().map(|m| m.summary.compensated).sum();
    assert_eq!(compensated, 24, "12 targets per robot");
    // Each module's report keeps the failures, warnings and deflections (what the tree's
    // report prints), here none, and the room of the others is given back: on a backup of
    // many modules that room was the largest part of the peak memory (52.6 MB of modules:
    // 310 -> 247 MB).
    for m in &run.modules {
        assert!(
            m.report.targets.iter().all(|t| t.status == Status::Failed
                || !t.warnings.is_empty()
                || t.deflection_mm.is_some()),
            "{}",
            m.path.display()
        );
        assert_eq!(
            m.report.targets.capacity(),
            m.report.targets.len(),
            "{}",
            m.path.display()
        );
        assert!(m.report.edits.is_empty());
    }
}

#[test]
fn a_multimove_backup_compensates_each_task_with_its_own_calibration() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("cell");
    two_robot_cell(&root);
    let c120 = calibration("irb120", tmp.path());
    let c140 = calibration("irb140", tmp.path());
    let run = |args: &[&str]| common::out(common::rapidfix().current_dir(tmp.path()).args(args));
    let cal = |t: &str, p: &Path| format!("{t}={}", p.display());

    // One calibration for a two-robot system: a usage error that says how.
    let (code, _, err) = run(&[
        "compensate",
        "cell",
        "--calibration",
        c120.to_str().unwrap(),
        "--out-dir",
        "out",
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("MultiMove system of 2 robots") && err.contains("--calibration TASK=FILE"),
        "{err}"
    );
    // A task that does not exist, and a calibration of the other robot: refused, naming both.
    let (code, _, err) = run(&[
        "compensate",
        "cell",
        "--calibration",
        &cal("T_ROB9", &c120),
        "--out-dir",
        "out",
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("no task T_ROB9") && err.contains("TASK2 (T_ROB2)"),
        "{err}"
    );
    let (code, _, err) = run(&[
        "compensate",
        "cell",
        "--calibration",
        &cal("T_ROB1", &c140),
        "--out-dir",
        "out",
    ]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("ROB1_120_0.58_3") && err.contains("the calibration is of irb140"),
        "{err}"
    );
    assert!(!tmp.path().join("out").exists());

    // Each task its own: both compensated, the background task copied.
    let (code, out, err) = run(&[
        "compensate",
        "cell",
        "--calibration",
        &cal("T_ROB1", &c120),
        "--calibration",
        &cal("TASK2", &c140),
        "--out-dir",
        "out",
    ]);
    assert_eq!(code, 0, "{out}{err}");
    assert_eq!(
        out.matches("compensated and verified: 12").count(),
        2,
        "{out}"
    );
    assert!(out.contains("task TASK3 (T_WATCH)"), "{out}");
    assert!(out.contains("(2 modules changed)"), "{out}");
    let (before, after) = (common::tree(&root), common::tree(&tmp.path().join("out")));
    let changed = common::changed_files(&before, &after);
    assert_eq!(
        changed,
        [
            "RAPID/TASK1/PROGMOD/Cell.mod",
            "RAPID/TASK2/PROGMOD/Cell.mod"
        ]
    );
    // Each task's module verifies against its own robot's calibration (checked again with
    // `check`: the corrected targets of T_ROB2 are the IRB 140's, not the IRB 120's).
    let (code, out, err) = run(&[
        "check",
        "out",
        "--calibration",
        &cal("T_ROB1", &c120),
        "--calibration",
        &cal("T_ROB2", &c140),
    ]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(out.contains("24 robtargets, 0 fail"), "{out}");
    assert!(
        err.contains("T_WATCH") && err.contains("not checked"),
        "{err}"
    );

    // Only one task's calibration: the other is reported and left byte for byte.
    let (code, out, err) = run(&[
        "compensate",
        "cell",
        "--calibration",
        &cal("T_ROB2", &c140),
        "--out-dir",
        "out2",
    ]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(
        out.contains("task TASK1 (T_ROB1) (2 modules): no calibration given for it (--calibration T_ROB1=FILE): left alone"),
        "{out}"
    );
    let after = common::tree(&tmp.path().join("out2"));
    let changed = common::changed_files(&before, &after);
    assert_eq!(changed, ["RAPID/TASK2/PROGMOD/Cell.mod"]);

    // One module of the backup: its task picks the calibration.
    let module = root.join("RAPID/TASK2/PROGMOD/Cell.mod");
    let (code, out, err) = run(&[
        "compensate",
        module.to_str().unwrap(),
        "--calibration",
        &cal("T_ROB1", &c120),
        "--calibration",
        &cal("T_ROB2", &c140),
        "-o",
        "one.mod",
    ]);
    assert_eq!(code, 0, "{out}{err}");
    assert_eq!(
        std::fs::read(tmp.path().join("one.mod")).unwrap(),
        std::fs::read(tmp.path().join("out/RAPID/TASK2/PROGMOD/Cell.mod")).unwrap(),
        "the same bytes as the tree's"
    );
    // A task name for a module outside any backup is a usage error.
    std::fs::write(tmp.path().join("loose.mod"), module_text(&module)).unwrap();
    let (code, _, err) = run(&[
        "compensate",
        "loose.mod",
        "--calibration",
        &cal("T_ROB2", &c140),
        "--dry-run",
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("not one: give --calibration FILE"), "{err}");
}

fn module_text(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap()
}

/// Eight tasks: four robots riding gantries (base frames coordinated with the gantry units,
/// targets with the gantry axis), four background tasks. Read without error; every target a
/// move reaches is a named failure; nothing is written without --allow-partial, and with it
/// the gantry modules stay byte for byte.
#[test]
fn an_eight_task_gantry_backup_reads_and_fails_every_target_on_a_moving_base() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("gantry");
    let robs: Vec<Rob> = (1..=4)
        .map(|k| Rob {
            unit: ["ROB_1", "ROB_2", "ROB_3", "ROB_4"][k - 1],
            robot_type: [
                "ROB1_140_0.81_6",
                "ROB2_140_0.81_6",
                "ROB3_140_0.81_6",
                "ROB4_140_0.81_6",
            ][k - 1],
            preset: "irb140",
            task: ["T_ROB1", "T_ROB2", "T_ROB3", "T_ROB4"][k - 1],
            folder: ["TASK1", "TASK2", "TASK3", "TASK4"][k - 1],
            gantry: Some(["GANTRY_1", "GANTRY_2", "GANTRY_3", "GANTRY_4"][k - 1]),
        })
        .collect();
    multimove_backup(
        &root,
        &robs,
        &[
            ("TASK5", "T_PLC"),
            ("TASK6", "T_LOG"),
            ("TASK7", "T_SAFETY"),
            ("TASK8", "T_HMI"),
        ],
        5,
    );
    let run = |args: &[&str]| common::out(common::rapidfix().current_dir(tmp.path()).args(args));
    let (code, out, err) = run(&["targets", "gantry"]);
    assert_eq!(code, 0, "{err}");
    for k in 1..=8 {
        assert!(out.contains(&format!("== task TASK{k} (")), "{out}");
    }
    assert!(
        out.contains("task TASK2 (T_ROB2): drives ROB_2 \"ROB2_140_0.81_6\" (preset irb140); its base moves with GANTRY_2; its group also has GANTRY_2"),
        "{out}"
    );
    assert!(
        out.contains("task TASK5 (T_PLC): moves no robot (SYSPAR/SYS.cfg:"),
        "{out}"
    );
    assert!(
        out.contains("Cell.mod: 5 robtargets (5 reached by moves, 0 not), tools: tool0, wobjs: wobj0, with external axes: 5, modified at run time: 0"),
        "{out}"
    );
    let c140 = calibration("irb140", tmp.path());
    let cals: Vec<String> = (1..=4)
        .map(|k| format!("T_ROB{k}={}", c140.display()))
        .collect();
    let mut args = vec!["check", "gantry"];
    for c in &cals {
        args.extend(["--calibration", c.as_str()]);
    }
    let (code, out, err) = run(&args);
    assert_eq!(code, 3, "{out}{err}");
    assert!(out.contains("summary: 20 robtargets, 20 fail"), "{out}");
    assert_eq!(
        out.matches("base frame is coordinated with mechanical unit")
            .count(),
        20,
        "every target names why: {out}"
    );
    let mut args = vec!["compensate", "gantry", "--out-dir", "out"];
    for c in &cals {
        args.extend(["--calibration", c.as_str()]);
    }
    let (code, out, err) = run(&args);
    assert_eq!(code, 3, "{out}{err}");
    assert_eq!(
        out.matches("compensated and verified: 0   unchanged: 0   failed: 5")
            .count(),
        4,
        "{out}"
    );
    assert!(
        out.contains("no tree written: 20 targets failed verification"),
        "{out}"
    );
    for k in 1..=4 {
        assert!(
            err.contains(&format!(
                "TASK{k}/PROGMOD/Cell.mod:2:23: p0: SYSPAR/MOC.cfg:"
            )) && err.contains(&format!("coordinated with mechanical unit \"GANTRY_{k}\"")),
            "{err}"
        );
    }
    assert!(!tmp.path().join("out").exists(), "nothing written");
    // The tree staged beside DIR while the modules were compensated is gone too.
    let staged: Vec<String> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("rapidfix-tmp"))
        .collect();
    assert!(staged.is_empty(), "left beside DIR: {staged:?}");
    args.push("--allow-partial");
    let (code, out, err) = run(&args);
    assert_eq!(code, 0, "{out}{err}");
    assert!(out.contains("(0 modules changed)"), "{out}");
    assert_eq!(
        common::tree(&root),
        common::tree(&tmp.path().join("out")),
        "nothing corrected"
    );
}

/// `--in-place` on a folder: each changed module rewritten with its `.bak`; a second run is
/// refused; `--json` gives one document for every module; `--report` takes one module only.
#[test]
fn a_folder_in_place_keeps_a_bak_per_module_and_json_covers_every_module() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("cell");
    two_robot_cell(&root);
    let c120 = calibration("irb120", tmp.path());
    let run = |args: &[&str]| common::out(common::rapidfix().current_dir(tmp.path()).args(args));
    let cal = format!("T_ROB1={}", c120.display());
    let (code, out, err) = run(&[
        "compensate",
        "cell",
        "--calibration",
        &cal,
        "--json",
        "--dry-run",
    ]);
    assert_eq!(code, 0, "{err}");
    let doc: serde_json::Value = serde_json::from_str(&out).expect("one JSON document");
    assert_eq!(doc["written"], false);
    assert_eq!(
        doc["modules"].as_array().unwrap().len(),
        2,
        "TASK1's two modules"
    );
    assert_eq!(doc["modules"][0]["summary"]["compensated"], 12);
    assert_eq!(
        doc["left_alone"].as_array().unwrap().len(),
        2,
        "TASK2 and TASK3"
    );
    let (code, _, err) = run(&["compensate", "cell", "--calibration", &cal, "--report", "r"]);
    assert_eq!(code, 2, "{err}");
    let original = std::fs::read(root.join("RAPID/TASK1/PROGMOD/Cell.mod")).unwrap();
    let (code, out, err) = run(&["compensate", "cell", "--calibration", &cal, "--in-place"]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(out.contains("rewrote 1 modules in place"), "{out}");
    assert_eq!(
        std::fs::read(root.join("RAPID/TASK1/PROGMOD/Cell.mod.bak")).unwrap(),
        original
    );
    assert_ne!(
        std::fs::read(root.join("RAPID/TASK1/PROGMOD/Cell.mod")).unwrap(),
        original
    );
    assert!(
        !root.join("RAPID/TASK1/SYSMOD/user.sys.bak").exists(),
        "unchanged: no .bak"
    );
    let (code, _, err) = run(&["compensate", "cell", "--calibration", &cal, "--in-place"]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("already compensated"), "{err}");
}

/// A tree half-written by a killed run (`kill -9` leaves `.DIR.rapidfix-tmp-PID`) never shows as
/// DIR, and the next run removes it.
#[test]
fn a_killed_tree_write_leaves_no_dir_and_the_next_run_cleans_up() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("cell");
    two_robot_cell(&root);
    let c120 = calibration("irb120", tmp.path());
    // A process that has exited: its PID is free (not reused within this test).
    let mut child = std::process::Command::new("true").spawn().unwrap();
    let dead = child.id();
    child.wait().unwrap();
    let stale = tmp.path().join(format!(".out.rapidfix-tmp-{dead}"));
    std::fs::create_dir_all(stale.join("RAPID/TASK1")).unwrap();
    std::fs::write(stale.join("RAPID/TASK1/half.mod"), "MODULE half\n").unwrap();
    let cal = format!("T_ROB1={}", c120.display());
    let (code, out, err) = common::out(common::rapidfix().current_dir(tmp.path()).args([
        "compensate",
        "cell",
        "--calibration",
        &cal,
        "--out-dir",
        "out",
    ]));
    assert_eq!(code, 0, "{out}{err}");
    assert!(err.contains("left by a run that was killed"), "{err}");
    assert!(!stale.exists());
    assert_eq!(
        common::tree(&tmp.path().join("out")).len(),
        common::tree(&root).len()
    );
}

/// The error reported for a task with several bad modules is the first in file order, whatever
/// the number of threads.
#[test]
fn the_first_bad_module_in_file_order_is_reported_with_any_thread_count() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("task");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("a_good.mod"), "MODULE a\nENDMODULE\n").unwrap();
    std::fs::write(dir.join("b_bad.mod"), "MODULE b\n  CONST robtarget p:=[[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9];\nENDMODULE\n").unwrap();
    std::fs::write(dir.join("c_bad.mod"), "not a module at all\n").unwrap();
    for threads in ["1", "2", "4"] {
        for cmd in [
            vec!["targets", "task"],
            vec!["check", "task", "--robot", "irb140"],
        ] {
            let (code, _, err) = common::out(
                common::rapidfix()
                    .current_dir(tmp.path())
                    .env("RAYON_NUM_THREADS", threads)
                    .args(&cmd),
            );
            assert_eq!(code, 1, "{cmd:?}: {err}");
            assert!(
                err.contains("b_bad.mod:2:"),
                "{threads} threads, {cmd:?}: {err}"
            );
            assert!(!err.contains("c_bad.mod"), "{err}");
        }
    }
}

/// A task folder of an IRB 140: one module with most of the 419 targets (on several threads
/// its targets are spread over them), six small ones (each on one thread), one of which has a
/// target 5 m away.
fn task_of_many_modules(dir: &Path) {
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join("big.mod"), module("Big", "irb140", 300, None)).unwrap();
    for (k, n) in [7, 31, 12, 40, 3, 25].into_iter().enumerate() {
        let mut text = module(&format!("Small{k}"), "irb140", n, None);
        if k == 3 {
            text = text
                .replace(
                    "  PROC main()",
                    "  CONST robtarget far:=[[5000,0,0],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\r\n  PROC main()",
                )
                .replace("  ENDPROC", "    MoveJ far, v100, fine, tool0;\r\n  ENDPROC");
        }
        std::fs::write(dir.join(format!("small{k}.mod")), text).unwrap();
    }
}

/// The pre-deployment verdict of a task is the same on any number of threads (each module's
/// targets are checked on the pool), the far target its one failure.
#[test]
fn the_check_of_a_task_is_the_same_on_any_number_of_threads() {
    let tmp = tempfile::tempdir().unwrap();
    task_of_many_modules(&tmp.path().join("task"));
    let run = |threads: &str, json: bool| {
        let mut args = vec!["check", "task", "--robot", "irb140"];
        if json {
            args.push("--json");
        }
        common::out(
            common::rapidfix()
                .current_dir(tmp.path())
                .env("RAYON_NUM_THREADS", threads)
                .args(&args),
        )
    };
    let (code, stdout, err) = run("1", true);
    assert_eq!(code, 3, "one target fails: {err}");
    let rows: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).expect("JSON lines"))
        .collect();
    let failed: Vec<&serde_json::Value> = rows
        .iter()
        .filter(|r| r["failures"].as_array().is_some_and(|f| !f.is_empty()))
        .collect();
    assert_eq!(rows.len(), 419 + 1, "a row per target, and the summary");
    assert_eq!(failed.len(), 1);
    assert_eq!(failed[0]["label"], "far");
    for threads in ["2", "3"] {
        for json in [false, true] {
            assert_eq!(run(threads, json), run("1", json), "{threads} threads");
        }
    }
}

/// A task of several modules, compensated side by side (`--jobs 2`, `--jobs 3`), gives the tree,
/// the report and the exit code of one thread; a failing target in one module stops every
/// module from being written without `--allow-partial`, whichever thread saw it first.
#[test]
fn a_task_of_many_modules_gives_the_same_tree_on_any_number_of_threads() {
    let tmp = tempfile::tempdir().unwrap();
    task_of_many_modules(&tmp.path().join("task"));
    let cal = calibration("irb140", tmp.path());
    let cal = cal.to_str().unwrap();
    let run = |jobs: &str, out: &str, partial: bool| {
        let mut args = vec![
            "compensate",
            "task",
            "--calibration",
            cal,
            "--out-dir",
            out,
            "--json",
            "--jobs",
            jobs,
        ];
        if partial {
            args.push("--allow-partial");
        }
        let (code, stdout, err) =
            common::out(common::rapidfix().current_dir(tmp.path()).args(&args));
        // The report names its output folder: the same name for every run.
        (code, stdout.replace(out, "OUT"), err.replace(out, "OUT"))
    };
    let one = run("1", "out1", true);
    assert_eq!(one.0, 0, "{}", one.2);
    let report: serde_json::Value = serde_json::from_str(&one.1).expect("json");
    assert_eq!(report["failed"], 1, "the far target fails: {}", one.1);
    assert_eq!(report["modules"].as_array().map(Vec::len), Some(7));
    let tree1 = common::tree(&tmp.path().join("out1"));
    assert_eq!(tree1.len(), 7, "every module changed");
    for jobs in ["2", "3"] {
        let out = format!("out{jobs}");
        assert_eq!(run(jobs, &out, true), one, "--jobs {jobs}");
        assert_eq!(common::tree(&tmp.path().join(&out)), tree1, "--jobs {jobs}");
        // Without --allow-partial: the same verdict, and no tree at all.
        let strict = format!("strict{jobs}");
        let (code, stdout, err) = run(jobs, &strict, false);
        assert_eq!(
            (code, stdout.clone(), err.clone()),
            run("1", &strict, false),
            "--jobs {jobs}"
        );
        assert_ne!(code, 0, "{err}");
        assert!(stdout.contains("\"changed\": false") && !stdout.contains("\"changed\": true"));
        assert!(!tmp.path().join(&strict).exists(), "--jobs {jobs}");
    }
}
