//! The two real controller backups in `../shared/backups`: what their MOC.cfg and backinfo.txt
//! say about the robot, its calibration and its tasks.

mod common;

use rapidfix::backup;

fn dir(name: &str) -> std::path::PathBuf {
    common::shared_dir()
        .expect("shared/ (set RAPIDFIX_SHARED)")
        .join("backups")
        .join(name)
}

#[test]
fn irb120_backup_robot_tasks_and_no_absolute_accuracy() {
    if common::shared_dir().is_none() {
        return;
    }
    let root = dir("irb120_topsy_BACKUP_2024-08-08");
    assert!(backup::is_backup(&root));
    let b = backup::read(&root).expect("reads");
    assert_eq!(b.robots.len(), 1);
    assert_eq!(b.robots[0].robot_type, "ROB1_120_0.58_3");
    assert_eq!(b.robots[0].robot_calib.as_deref(), Some("r1_uncalib"));
    assert_eq!(b.robots[0].base_frame, None, "no base frame set");
    assert_eq!(b.backinfo_robot_type.as_deref(), Some("120-0.58/3"));
    // Its ARM_CALIB entries carry no -absacc_version or error values: no sign.
    assert!(!b.absolute_accuracy.active(), "{:?}", b.absolute_accuracy);
    assert_eq!(b.tasks.len(), 1);
    let t = &b.tasks[0];
    assert_eq!(t.folder, "TASK1");
    assert_eq!(t.name.as_deref(), Some("T_ROB1"));
    let names: Vec<String> = t
        .modules
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        names,
        ["M_Tower_Of_Hanoi.mod", "MainModule.mod", "user.sys"]
    );
}

#[test]
fn irb1200_backup_runs_absolute_accuracy_with_three_signs() {
    if common::shared_dir().is_none() {
        return;
    }
    let b = backup::read(&dir("irb1200_samxl_grinding")).expect("reads");
    assert_eq!(b.robots[0].robot_type, "ROB1_1200_0.9_5_TypeB");
    let aa = &b.absolute_accuracy;
    assert!(aa.active());
    assert!(!aa.signs_disagree());
    let ev: Vec<&str> = aa.signs.iter().map(|s| s.evidence.as_str()).collect();
    assert_eq!(ev.len(), 3, "{ev:?}");
    assert!(
        ev.iter()
            .any(|e| e.contains("-use_robot_calib \"r1_calib\"") && e.contains("MOC.cfg:43")),
        "{ev:?}"
    );
    assert!(ev.iter().any(|e| e.contains("-absacc_version 2")), "{ev:?}");
    assert!(
        ev.iter()
            .any(|e| e.contains("603-1 Absolute Accuracy") && e.contains("backinfo.txt:18")),
        "{ev:?}"
    );
}

#[test]
fn every_cfg_file_of_both_backups_parses() {
    if common::shared_dir().is_none() {
        return;
    }
    let mut n = 0;
    for b in ["irb120_topsy_BACKUP_2024-08-08", "irb1200_samxl_grinding"] {
        for e in std::fs::read_dir(dir(b).join("SYSPAR")).unwrap() {
            let p = e.unwrap().path();
            let bytes = std::fs::read(&p).unwrap();
            let text: String = bytes.iter().map(|&c| c as char).collect();
            let cfg = backup::parse_cfg(&p.display().to_string(), &text)
                .unwrap_or_else(|e| panic!("{e}"));
            // (Both PROC.cfg files hold only their header line.)
            assert!(!cfg.domain.is_empty(), "{}", p.display());
            n += cfg.sections.len().min(1);
        }
    }
    assert_eq!(n, 10, "12 cfg files, the two PROC.cfg empty");
}

/// An identity calibration of a preset: its model file with `parameters` = `nominal`.
fn identity_calibration(preset: &str, dir: &std::path::Path) -> std::path::PathBuf {
    let (code, stdout, err) = common::out(common::rapidfix().args(["model", "show", preset]));
    assert_eq!(code, 0, "{err}");
    let mut doc: serde_json::Value = serde_json::from_str(&stdout).expect("model JSON");
    doc["format"] = "rapidfix-calibration".into();
    doc["parameters"] = doc["nominal"].clone();
    // Nothing identified, nothing measured: a zero information matrix (the prior only).
    doc["identified"] = serde_json::json!([]);
    let names: Vec<String> = doc["nominal"]
        .as_object()
        .unwrap()
        .keys()
        .cloned()
        .collect();
    let n = names.len();
    doc["information_matrix"] =
        serde_json::json!({"params": names, "matrix": vec![vec![0.0; n]; n]});
    let path = dir.join(format!("identity-{preset}.json"));
    std::fs::write(&path, serde_json::to_string_pretty(&doc).unwrap()).unwrap();
    path
}

#[test]
fn both_backups_round_trip_byte_for_byte_with_an_identity_calibration() {
    if common::shared_dir().is_none() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let mut modules_checked = 0;
    for (name, preset) in [
        ("irb120_topsy_BACKUP_2024-08-08", "irb120"),
        ("irb1200_samxl_grinding", "irb1200-5-0.9"),
    ] {
        let cal = identity_calibration(preset, tmp.path());
        let b = backup::read(&dir(name)).expect("reads");
        for task in &b.tasks {
            for (k, m) in task.modules.iter().enumerate() {
                let out = tmp.path().join(format!("{name}-{k}.out"));
                let mut cmd = common::rapidfix();
                cmd.arg("compensate").arg(m).arg("--calibration").arg(&cal);
                let others: Vec<&std::path::PathBuf> =
                    task.modules.iter().filter(|o| *o != m).collect();
                if !others.is_empty() {
                    cmd.arg("--with").args(&others);
                }
                cmd.arg("--allow-partial").arg("-o").arg(&out);
                if preset == "irb1200-5-0.9" {
                    // Its controller runs Absolute Accuracy (tested below).
                    cmd.arg("--ignore-absolute-accuracy");
                }
                let (code, stdout, stderr) = common::out(&mut cmd);
                assert_eq!(code, 0, "{}: {stdout}{stderr}", m.display());
                assert_eq!(
                    std::fs::read(&out).unwrap(),
                    std::fs::read(m).unwrap(),
                    "{}: an identity calibration changes no byte",
                    m.display()
                );
                modules_checked += 1;
            }
        }
    }
    assert_eq!(modules_checked, 6, "3 modules in each backup's task");
}

#[test]
fn a_backup_running_absolute_accuracy_is_refused_with_the_evidence() {
    if common::shared_dir().is_none() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let cal = identity_calibration("irb1200-5-0.9", tmp.path());
    let module = dir("irb1200_samxl_grinding").join("RAPID/TASK1/PROGMOD/Grinding.mod");
    let (code, _, err) = common::out(
        common::rapidfix()
            .arg("compensate")
            .arg(&module)
            .arg("--calibration")
            .arg(&cal)
            .arg("--dry-run"),
    );
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("Absolute Accuracy") && err.contains("double the correction"),
        "{err}"
    );
    assert!(
        err.contains("MOC.cfg:43") && err.contains("-absacc_version 2") && err.contains("603-1"),
        "{err}"
    );
    let (code, out, err) = common::out(
        common::rapidfix()
            .arg("compensate")
            .arg(&module)
            .arg("--calibration")
            .arg(&cal)
            .args(["--dry-run", "--ignore-absolute-accuracy"]),
    );
    assert_eq!(code, 0, "{out}{err}");
    assert!(err.contains("signs ignored"), "{err}");
}

#[test]
fn a_backup_of_another_robot_is_refused_naming_both() {
    if common::shared_dir().is_none() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let cal = identity_calibration("irb140", tmp.path());
    let module = dir("irb120_topsy_BACKUP_2024-08-08").join("RAPID/TASK1/PROGMOD/MainModule.mod");
    let (code, _, err) = common::out(
        common::rapidfix()
            .arg("compensate")
            .arg(&module)
            .arg("--calibration")
            .arg(&cal)
            .arg("--dry-run"),
    );
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("ROB1_120_0.58_3")
            && err.contains("preset irb120")
            && err.contains("of irb140"),
        "{err}"
    );
    assert!(err.contains("--force-robot"), "{err}");
}

/// A synthetic one-robot backup whose MOC.cfg sets a base frame (neither real backup does).
fn synthetic_backup(root: &std::path::Path, robot_extra: &str, module: &str) -> std::path::PathBuf {
    std::fs::create_dir_all(root.join("SYSPAR")).unwrap();
    std::fs::create_dir_all(root.join("RAPID/TASK1/PROGMOD")).unwrap();
    std::fs::write(
        root.join("SYSPAR/MOC.cfg"),
        format!("MOC:CFG_1.0:6:0::\n#\nROBOT:\n\n      -name \"ROB_1\" -use_robot_type \"ROB1_140_0.81_6\"\\\n      -use_robot_calib \"r1_uncalib\"{robot_extra}\n#\n"),
    )
    .unwrap();
    let m = root.join("RAPID/TASK1/PROGMOD/Cell.mod");
    std::fs::write(&m, module).unwrap();
    m
}

#[test]
fn a_backups_base_frame_is_applied_and_a_coordinated_one_fails_its_targets() {
    if common::shared_dir().is_none() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    // The calibration pose of an IRB 140 hung from the ceiling 2 m up (base turned half a turn
    // about x): in the world it is at (515, 0, 1288) pointing up.
    let module = "MODULE Cell\n  CONST robtarget pA:=[[600.221257,-138.335202,1274.0332],[0.440150723,0.135820681,-0.498405192,0.734446968],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\n  PROC main()\n    MoveJ pA, v100, fine, tool0;\n  ENDPROC\nENDMODULE\n";
    let m = synthetic_backup(
        &tmp.path().join("ceiling"),
        "\\\n      -base_frame_pos_z 2 -base_frame_orient_u0 0 -base_frame_orient_u1 1",
        module,
    );
    let cal = identity_calibration("irb140", tmp.path());
    let run = |m: &std::path::Path, extra: &[&str]| {
        common::out(
            common::rapidfix()
                .arg("compensate")
                .arg(m)
                .arg("--calibration")
                .arg(&cal)
                .arg("--dry-run")
                .args(extra),
        )
    };
    let (code, out, err) = run(&m, &[]);
    assert_eq!(
        code, 0,
        "the backup's base frame makes the target reachable: {out}{err}"
    );
    // The same module outside a backup is not reachable without --base-frame …
    let loose = tmp.path().join("Cell.mod");
    std::fs::write(&loose, module).unwrap();
    let (code, _, _) = run(&loose, &[]);
    assert_eq!(code, 3);
    // … and is with it.
    let (code, out, err) = run(&loose, &["--base-frame", "0,0,2000,0,1,0,0"]);
    assert_eq!(code, 0, "{out}{err}");
    // A base frame coordinated with a track: the target fails, naming the unit and the line.
    let m = synthetic_backup(
        &tmp.path().join("track"),
        "\\\n      -base_frame_coordinated \"TRACK_1\"",
        module,
    );
    let (code, out, err) = run(&m, &[]);
    assert_eq!(code, 3, "{err}");
    assert!(
        err.contains("Cell.mod:2:23: pA: SYSPAR/MOC.cfg:5 robot ROB_1's base frame is coordinated with mechanical unit \"TRACK_1\""),
        "{err}"
    );
    assert!(out.contains("compensated and verified: 0"), "{out}");
}

#[test]
fn whole_backups_round_trip_as_trees_with_an_identity_calibration() {
    if common::shared_dir().is_none() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    for (name, preset) in [
        ("irb120_topsy_BACKUP_2024-08-08", "irb120"),
        ("irb1200_samxl_grinding", "irb1200-5-0.9"),
    ] {
        let cal = identity_calibration(preset, tmp.path());
        let out = tmp.path().join(format!("{name}.out"));
        let (code, stdout, stderr) = common::out(
            common::rapidfix()
                .arg("compensate")
                .arg(dir(name))
                .arg("--calibration")
                .arg(&cal)
                .arg("--out-dir")
                .arg(&out)
                .args(["--allow-partial", "--no-mark", "--ignore-absolute-accuracy"]),
        );
        assert_eq!(code, 0, "{name}: {stdout}{stderr}");
        assert!(stdout.contains("(0 modules changed)"), "{stdout}");
        assert_eq!(
            common::tree(&out),
            common::tree(&dir(name)),
            "{name}: every byte of the tree"
        );
    }
}

#[test]
fn a_backup_tree_compensates_with_a_simulated_irb120_and_never_half_writes() {
    if common::shared_dir().is_none() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| common::out(common::rapidfix().current_dir(tmp.path()).args(args));
    let (c, _, e) = run(&[
        "simulate", "--model", "irb120", "--points", "40", "-o", "m.csv",
    ]);
    assert_eq!(c, 0, "{e}");
    let (c, _, e) = run(&[
        "calibrate",
        "--model",
        "irb120",
        "--measurements",
        "m.csv",
        "-o",
        "cal.json",
    ]);
    assert_eq!(c, 0, "{e}");
    let b = dir("irb120_topsy_BACKUP_2024-08-08");
    let b = b.to_str().unwrap();
    // MainModule line 18 and Hanoi's Shaft1–3 fail: exit 3, and no tree at all.
    let (c, _, e) = run(&[
        "compensate",
        b,
        "--calibration",
        "cal.json",
        "--out-dir",
        "out",
    ]);
    assert_eq!(c, 3, "{e}");
    assert!(e.contains("MainModule.mod:18:9"), "{e}");
    assert!(!tmp.path().join("out").exists(), "nothing written");
    let (c, o, e) = run(&[
        "compensate",
        b,
        "--calibration",
        "cal.json",
        "--out-dir",
        "out",
        "--allow-partial",
    ]);
    assert_eq!(c, 0, "{o}{e}");
    let (before, after) = (
        common::tree(&dir("irb120_topsy_BACKUP_2024-08-08")),
        common::tree(&tmp.path().join("out")),
    );
    let changed = common::changed_files(&before, &after);
    assert_eq!(
        changed,
        [
            "RAPID/TASK1/PROGMOD/M_Tower_Of_Hanoi.mod",
            "RAPID/TASK1/PROGMOD/MainModule.mod"
        ]
    );
    let main = std::fs::read_to_string(tmp.path().join("out/RAPID/TASK1/PROGMOD/MainModule.mod"))
        .unwrap_or_else(|_| {
            String::from_utf8_lossy(
                &std::fs::read(tmp.path().join("out/RAPID/TASK1/PROGMOD/MainModule.mod")).unwrap(),
            )
            .into_owned()
        });
    assert!(
        main.lines().nth(1).unwrap().starts_with("! rapidfix"),
        "the mark"
    );
    // An existing, non-empty --out-dir is never written into; one inside the input is a usage
    // error.
    let (c, _, e) = run(&[
        "compensate",
        b,
        "--calibration",
        "cal.json",
        "--out-dir",
        "out",
        "--allow-partial",
    ]);
    assert_eq!(c, 1, "{e}");
    assert!(e.contains("not an empty folder"), "{e}");
    let inside = format!("{b}/RAPID/x");
    let (c, _, e) = run(&[
        "compensate",
        b,
        "--calibration",
        "cal.json",
        "--out-dir",
        &inside,
    ]);
    assert_eq!(c, 2, "{e}");
}

#[test]
fn the_library_compensates_and_checks_a_backup_as_the_commands_do() {
    if common::shared_dir().is_none() {
        return;
    }
    use rapidfix::check::{CheckOptions, CheckRequest, check_tree};
    use rapidfix::compensation::job::{Notice, Settings, TreeOutput, TreeRequest, compensate_tree};
    let tmp = tempfile::tempdir().unwrap();
    let cal = identity_calibration("irb120", tmp.path());
    let specs = [backup::CalibrationSpec {
        task: None,
        path: cal.clone(),
    }];
    let root = dir("irb120_topsy_BACKUP_2024-08-08");
    let settings = Settings {
        mark: false,
        ..Settings::default()
    };
    let out = tmp.path().join("out");
    let mut notices = Vec::new();
    let req = TreeRequest {
        root: &root,
        specs: &specs,
        with: &[],
        output: TreeOutput::OutDir(out.clone()),
        dry_run: false,
        allow_partial: false,
        jobs: Some(2),
        settings: &settings,
    };
    let run = compensate_tree(&req, &mut |n| notices.push(n)).expect("runs");
    // MainModule line 18 (0.005° beyond axis 1) and Hanoi's Shaft1–3 (several tool/wobj
    // pairs) fail: nothing is written without allow_partial.
    assert_eq!(run.failed, 4);
    assert!(!run.written && !out.exists());
    assert_eq!(run.modules.len(), 3);
    let main = run
        .modules
        .iter()
        .find(|m| m.path.ends_with("MainModule.mod"))
        .expect("MainModule");
    assert!(
        main.report.targets.iter().any(|t| t.line == 18
            && t.reason
                .as_deref()
                .is_some_and(|r| r.contains("165.0052 deg"))),
        "{:?}",
        main.report.targets
    );
    assert!(
        notices.iter().all(|n| matches!(n, Notice::Note(_))),
        "{notices:?}"
    );
    // With allow_partial the tree is written, and an identity calibration changes no byte.
    let req = TreeRequest {
        allow_partial: true,
        ..req
    };
    let run = compensate_tree(&req, &mut |_| {}).expect("runs");
    assert!(run.written);
    assert!(run.modules.iter().all(|m| !m.changed));
    assert_eq!(common::tree(&out), common::tree(&root));
    for m in &run.modules {
        assert_eq!(
            run.destination(m, &req.output),
            Some(out.join(m.canon.strip_prefix(&run.canon_root).unwrap()))
        );
    }
    // The check of both backups on the calibration's nominal robot: IRB 120's verdict per
    // module, and the IRB 1200's Absolute Accuracy as a failure naming its evidence.
    let nominal = rapidfix::robots::lookup("irb120").unwrap();
    let paths = [root.clone(), dir("irb1200_samxl_grinding")];
    let mut modules = 0;
    let check = check_tree(
        &CheckRequest {
            paths: &paths,
            with: &[],
            nominal: Some(&nominal),
            calibrations: &[],
            options: CheckOptions::default(),
            base_frame_given: false,
            ignore_absolute_accuracy: false,
            force_robot: true,
        },
        &mut |_| {},
        &mut |m| {
            modules += 1;
            assert_eq!(m.robot, "irb120");
            assert!(!m.calibrated);
            Ok(())
        },
    )
    .expect("checks");
    // (The same counts as `rapidfix check BOTH --robot irb120 --force-robot` prints.)
    assert_eq!(modules, 6, "3 + 3 modules");
    assert_eq!(check.robots, ["irb120"]);
    assert_eq!(
        (check.total.targets, check.total.failed),
        (79, 21),
        "{:?}",
        check.total
    );
    assert!(
        matches!(check.backup_failures.as_slice(), [f] if f.contains("Absolute Accuracy") && f.contains("MOC.cfg:43")),
        "{:?}",
        check.backup_failures
    );
}
