//! `check` on every program of the corpus and both controller backups, on the robot each was
//! written for where it is known (MANIFEST's last column, the backups' MOC.cfg) and the IRB 140
//! otherwise: no panic, and the failures, warnings and confdata misfits per file are pinned.

mod common;

use rapidfix::check::{CheckOptions, CheckSummary, check_program};
use rapidfix::compensation::{CompensationOptions, Compensator, ProgramFrame};
use rapidfix::{rapid, robots};
use std::path::PathBuf;

/// (file(s) of one task, robot, expected (targets, failed, warned-only, confdata misfits)).
/// Empty (with a note) where shared/ is absent outside CI.
fn cases() -> Vec<(Vec<PathBuf>, &'static str, [usize; 4])> {
    let Some(s) = common::shared_dir() else {
        return Vec::new();
    };
    let c = |n: &str| s.join("rapid_corpus").join(n);
    let b = |n: &str| s.join("backups").join(n);
    vec![
        (
            vec![c(
                "BossyMr__intellij-rapid__src__test__resources__com__bossymr__rapid__language__lexer__numbers.mod",
            )],
            "irb140",
            [0, 0, 0, 0],
        ),
        (
            vec![c(
                "MASCAM__ABB_IRB_2600_Digital_Twin__RAPID_PROGRAMS__pyramid_without_orientation.mod",
            )],
            "irb2600-12-1.85",
            [1000, 1000, 0, 0],
        ),
        (
            vec![c(
                "ManicZanic__ABB-IRB-120-Hanoi__backup__Current_Controller_Backups__Topsy__Backups__120-502354_BACKUP_2024-08-08__RAPID__TASK1__PROGMOD__MainModule.mod",
            )],
            "irb120",
            [49, 1, 0, 0],
        ),
        (
            vec![c(
                "OdysseasKr__rapidchecker__tests__rapid_samples__SimpleModule.sys",
            )],
            "irb140",
            [0, 0, 0, 0],
        ),
        (
            vec![c("RoboDK__Industrial-Robots-VSCode__examples__ABB.sys")],
            "irb140",
            [4, 1, 3, 3],
        ),
        (
            vec![
                c("Robotica-UNAL-G3-A__robotics_lab1__RAPID__Module1.mod"),
                c("Robotica-UNAL-G3-A__robotics_lab1__RAPID__CalibData.mod"),
            ],
            "irb140",
            [84, 0, 27, 25],
        ),
        (
            vec![c("SDEBEUL__Kraker1__RAPID__TASK1__PROGMOD__mBuffer.mod")],
            "irb140",
            [90, 90, 0, 0],
        ),
        (
            vec![c("TPHugo__TimovyProjekt__Stavbar__Stavbar24.9__T_ROB1.mod")],
            "irb140",
            [1487, 1487, 0, 0],
        ),
        (
            vec![c(
                "Theyloramaya__ABB-IRB-140--Robot-Industrial__RAPID_CODE__Module1.mod",
            )],
            "irb140",
            [56, 47, 9, 0],
        ),
        (
            vec![c(
                "ebruun__ECL_robotic_cell___controller_backups__4600-COMPAS_RRC_BACKUP_legacy__HOME__SheetformingTODAY__SheetformingTODAY_T_ROB1.mod",
            )],
            "irb140",
            [150, 150, 0, 0],
        ),
        (
            vec![c(
                "happypigzzy__Point-Generation-in-Absolute-Accuracy-Calibration-of-ABB-Robots__jogpzgenerate__ABSACC.mod",
            )],
            "irb140",
            [161, 161, 0, 0],
        ),
        (
            vec![c(
                "kangoananya__gkr_timber__machines__real_controller__C11_R11_R12_RW6-13_BACKUP__RAPID__TASK1__PROGMOD__iGPS_SC_Acc_Exp.mod",
            )],
            "irb140",
            [60, 60, 0, 0],
        ),
        (
            vec![c(
                "mcoffman1__industrial_robotics_shared__ABB__Example Scripts__circle_offset.mod",
            )],
            "irb140",
            [5, 1, 1, 1],
        ),
        (
            vec![c("pevers__rapid__rapid-parser__data__SERVER.mod")],
            "irb140",
            [0, 0, 0, 0],
        ),
        (
            vec![c(
                "ravenorb__abb-robot-welder__RAPID__PROGMOD__WeldProgram.mod",
            )],
            "irb140",
            [1847, 3, 1844, 0],
        ),
        (
            vec![c("rocketcrane__ABB-S4C_IRB-140_Processing_Comm__AAA.prg")],
            "irb140",
            [1, 1, 0, 0],
        ),
        (
            vec![c("ros-industrial__abb_driver__rapid__ROS_common.sys")],
            "irb140",
            [0, 0, 0, 0],
        ),
        (
            vec![c(
                "rparak__VInRoS_ABB_RS__BACKUP__120-101618_BACKUP_2024-06-25__HOME__DP.mod",
            )],
            "irb120",
            [121, 0, 90, 90],
        ),
        (
            vec![c(
                "rpiRobotics__abb_motion_program_exec__robot__HOME__motion_program_exec.mod",
            )],
            "irb140",
            [0, 0, 0, 0],
        ),
        (
            vec![c(
                "taeyangshim-stack__s25016__RAPID__SpGantry_1200_526406_BACKUP_2025-12-18__RAPID__TASK1__PROGMOD__MainModule.mod",
            )],
            "irb140",
            [42, 42, 0, 0],
        ),
        (
            vec![
                c("umairfaisal__Snakes-and-Ladders-Game-with-ABB-Robot-__Robtargets.mod"),
                c("umairfaisal__Snakes-and-Ladders-Game-with-ABB-Robot-__SnakesAndLadders.mod"),
            ],
            "irb1200-5-0.9",
            [114, 0, 8, 2],
        ),
        (
            vec![c(
                "zwj12__AddInPackages__1200-503845-20180502__1200-503845-20180502__RAPID__T_ROB1__TCSupport__tcbase.sys",
            )],
            "irb140",
            [1, 0, 1, 0],
        ),
        (
            vec![c(
                "zwj12__AddInPackages__Ebara__Ebara RobotWare Add-in__RAPID__T_ROB1__TaskModule.mod",
            )],
            "irb140",
            [600, 600, 0, 0],
        ),
        (
            backup_task(&b("irb120_topsy_BACKUP_2024-08-08")),
            "irb120",
            [56, 4, 0, 0],
        ),
        (
            backup_task(&b("irb1200_samxl_grinding")),
            "irb1200-5-0.9",
            [23, 0, 0, 0],
        ),
    ]
}

/// The modules of a backup's first task.
fn backup_task(root: &std::path::Path) -> Vec<PathBuf> {
    let b = rapidfix::backup::read(root).unwrap_or_else(|e| panic!("{e}"));
    b.tasks[0].modules.clone()
}

fn summary(files: &[PathBuf], robot: &str) -> CheckSummary {
    let model = robots::preset(robot).expect("preset");
    let comp = Compensator::new(
        &model,
        &model.nominal,
        ProgramFrame::Base,
        CompensationOptions::default(),
    )
    .expect("compensator");
    let mut modules: Vec<rapid::Program> = files
        .iter()
        .map(|f| rapid::read(f).unwrap_or_else(|e| panic!("{e}")))
        .collect();
    rapid::task::link(&mut modules);
    let mut total = CheckSummary::default();
    for k in 0..modules.len() {
        let ctx: Vec<rapid::Program> = modules
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != k)
            .map(|(_, m)| m.clone())
            .collect();
        let s = check_program(&modules[k], &ctx, &comp, false, &CheckOptions::default()).summary();
        total.targets += s.targets;
        total.failed += s.failed;
        total.warned += s.warned;
        total.confdata_misfits += s.confdata_misfits;
    }
    total
}

#[test]
fn check_counts_per_file_are_pinned() {
    let cases = cases();
    if cases.is_empty() {
        return;
    }
    let mut checked = 0;
    for (files, robot, expect) in cases {
        let s = summary(&files, robot);
        let got = [s.targets, s.failed, s.warned, s.confdata_misfits];
        let name = files[0].file_name().unwrap().to_string_lossy().into_owned();
        println!("{name} ({robot}): {got:?}");
        assert_eq!(
            got, expect,
            "{name} on {robot}: [targets, failed, warned, misfits]"
        );
        checked += 1;
    }
    // 23 corpus tasks (Robotica-UNAL and Snakes-and-Ladders are two modules each; the two
    // WAAM files do not parse) and the first task of each backup.
    assert_eq!(checked, 25);
}
