//! The hostile user's programs and backups (second pass): the task linker on huge arrays of
//! names, long chains and cycles; `MOC.cfg` files that are binary, huge, unclosed or carry
//! impossible base frames; backups without modules, with symlink loops, two backups at once.
//! Every case asserts what comes out (usages per literal, exit codes, the line named).

mod common;

use rapidfix::backup::{self, parse_cfg, robots_of_moc};
use rapidfix::rapid;
use std::path::Path;

const T: &str = "[[515,0,712],[0,0,1,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]]";

fn parse(name: &str, src: String) -> rapid::Program {
    rapid::parse(name, src.into_bytes()).expect("parses")
}

/// `n` constants `P0…` and an array `Arr{n}` initialised from their names.
fn array_of_names(n: usize) -> String {
    let decl: String = (0..n)
        .map(|i| format!("  CONST robtarget P{i}:={T};\n"))
        .collect();
    let names: Vec<String> = (0..n).map(|i| format!("P{i}")).collect();
    format!(
        "{decl}  CONST robtarget Arr{{{n}}}:=[{}];\n",
        names.join(",")
    )
}

#[test]
fn a_move_to_an_element_of_an_array_of_names_reaches_that_name_only() {
    // 20 000 names, one move to each element by a literal index: each literal has exactly its
    // own move (before, every literal got all 20 000: quadratic memory, cubic time).
    let n = 20_000;
    let moves: String = (0..n)
        .map(|i| format!("    MoveL Arr{{{}}}, v100, fine, tool0;\n", i + 1))
        .collect();
    let mut p = [parse(
        "arr.mod",
        format!(
            "MODULE A\n{}  PROC main()\n{moves}  ENDPROC\nENDMODULE\n",
            array_of_names(n)
        ),
    )];
    rapid::task::link(&mut p);
    let rts = p[0].robtargets();
    assert_eq!(rts.len(), n);
    for (i, t) in rts.iter().enumerate() {
        assert_eq!(t.usages.len(), 1, "{}", t.label());
        // P{i} is declared on line 2 + i; its move is on line 2 + n + 2 + i.
        assert_eq!(t.usages[0].line(), n + 4 + i, "{}", t.label());
    }
}

#[test]
fn a_move_through_an_array_with_a_computed_index_reaches_every_element_once() {
    let n = 20_000;
    let mut p = [parse(
        "arr.mod",
        format!(
            "MODULE A\n{}  PROC main()\n    FOR i FROM 1 TO {n} DO\n      MoveL Arr{{i}}, v100, fine, tool0;\n      MoveJ Arr{{i}}, v100, fine, tool0;\n    ENDFOR\n  ENDPROC\nENDMODULE\n",
            array_of_names(n)
        ),
    )];
    let report = rapid::task::link(&mut p);
    assert_eq!(report.usages_added, 2 * n);
    for t in p[0].robtargets() {
        let lines: Vec<usize> = t.usages.iter().map(|u| u.line()).collect();
        assert_eq!(lines, vec![n + 5, n + 6], "{}", t.label());
    }
}

#[test]
fn an_array_of_names_in_another_module_with_a_literal_index() {
    let n = 2_000;
    let mut p = [
        parse(
            "decl.mod",
            format!("MODULE D\n{}ENDMODULE\n", array_of_names(n)),
        ),
        parse(
            "moves.mod",
            "MODULE M\n  PROC main()\n    MoveL Arr{7}, v100, fine, tool0;\n  ENDPROC\nENDMODULE\n"
                .to_string(),
        ),
    ];
    let report = rapid::task::link(&mut p);
    assert!(report.undeclared.is_empty(), "{:?}", report.undeclared);
    // Across modules the index is not followed: every element is taken as used (the safe
    // side: it is checked and compensated with the move's tool).
    assert!(p[0].robtargets().iter().all(|t| t.usages.len() == 1));
}

#[test]
fn assignment_cycles_end_and_long_chains_are_followed() {
    let mut p = [parse(
        "cycle.mod",
        format!(
            "MODULE Y\n  VAR robtarget a:={T};\n  VAR robtarget b:={T};\n  PROC main()\n    a := b;\n    b := a;\n    MoveL a, v100, fine, tool0;\n  ENDPROC\nENDMODULE\n"
        ),
    )];
    rapid::task::link(&mut p);
    for t in p[0].robtargets() {
        assert_eq!(
            t.usages.len(),
            1,
            "{}: the move to a reaches both",
            t.label()
        );
    }
    // V0 := V1; … V9999 := P; MoveL V0: P is reached through 10 000 assignments.
    let n = 10_000;
    let vars: String = (0..n).map(|i| format!("  VAR robtarget V{i};\n")).collect();
    let chain: String = (0..n - 1)
        .map(|i| format!("    V{i} := V{};\n", i + 1))
        .collect();
    let mut p = [parse(
        "chain.mod",
        format!(
            "MODULE C\n  CONST robtarget P:={T};\n{vars}  PROC main()\n{chain}    V{} := P;\n    MoveL V0, v100, fine, tool0;\n  ENDPROC\nENDMODULE\n",
            n - 1
        ),
    )];
    rapid::task::link(&mut p);
    let rts = p[0].robtargets();
    assert_eq!(rts.len(), 1);
    assert_eq!(rts[0].usages.len(), 1);
    assert_eq!(rts[0].usages[0].instruction(), "MoveL");
}

#[test]
fn check_of_a_20000_target_array_task_passes_every_target() {
    let n = 20_000;
    let d = tempfile::tempdir().unwrap();
    let moves: String = (0..n)
        .map(|i| format!("    MoveL Arr{{{}}}, v100, fine, tool0;\n", i + 1))
        .collect();
    std::fs::write(
        d.path().join("a.mod"),
        format!(
            "MODULE A\n{}  PROC main()\n{moves}  ENDPROC\nENDMODULE\n",
            array_of_names(n)
        ),
    )
    .unwrap();
    let (code, out, err) = common::out(
        common::rapidfix()
            .current_dir(d.path())
            .args(["check", "a.mod", "--robot", "irb140", "--json"]),
    );
    assert_eq!(code, 0, "{err}");
    let last: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(last["summary"]["targets"], n);
    assert_eq!(last["summary"]["failed"], 0);
}

const HDR: &str =
    "MOC:CFG_1.0:6:0::\n#\nROBOT:\n\n      -name \"ROB_1\" -use_robot_type \"ROB1_140_0.81_6\"";

fn robots_err(text: &str) -> backup::BackupError {
    let cfg = parse_cfg("MOC.cfg", text).expect("parses");
    robots_of_moc(&cfg, "MOC.cfg").expect_err("refused")
}

#[test]
fn moc_cfg_base_frames_that_are_not_a_cell_are_refused_with_the_line() {
    for (extra, says) in [
        (" -base_frame_pos_x 1e307", "-base_frame_pos_x 1e307 m"),
        (" -base_frame_pos_y -2000", "farther than 1000 m"),
        (" -base_frame_pos_z NaN", "not a number"),
        (" -base_frame_pos_z inf", "not a number"),
        (
            " -base_frame_orient_u0 0 -base_frame_orient_u1 0",
            "norm 0.000000",
        ),
        (
            " -base_frame_orient_u0 1 -base_frame_orient_u0 0",
            "-base_frame_orient_u0 is given 2 times",
        ),
    ] {
        let e = robots_err(&format!("{HDR}{extra}\n"));
        assert_eq!(e.line, Some(5), "{extra}: {e}");
        assert!(e.message.contains(says), "{extra}: {e}");
    }
}

#[test]
fn moc_cfg_crlf_continuations_and_latin1_bytes_parse() {
    let text = format!(
        "{}\\\r\n      -base_frame_pos_z 2 -base_frame_orient_u0 0 -base_frame_orient_u1 1\r\n",
        HDR.replace('\n', "\r\n").replace("ROB_1", "ROB_\u{e9}")
    );
    let cfg = parse_cfg("MOC.cfg", &text).expect("parses");
    let (robots, _) = robots_of_moc(&cfg, "MOC.cfg").expect("robots");
    assert_eq!(robots[0].name, "ROB_\u{e9}");
    let b = robots[0].base_frame.expect("base frame");
    assert!((b.t.z - 2000.0).abs() < 1e-9, "{:?}", b.t);
    assert!((b.r[(2, 2)] + 1.0).abs() < 1e-12, "half a turn about x");
}

#[test]
fn moc_cfg_unclosed_quotes_and_binary_junk_are_named_briefly() {
    let e = parse_cfg(
        "MOC.cfg",
        "MOC:CFG_1.0::\nROBOT:\n\n  -name \"ROB_1 -use_robot_type \"ROB1_140_0.81_6\"\n",
    )
    .unwrap_err();
    assert_eq!(e.line, Some(4));
    assert!(e.message.contains("closing quote missing"), "{e}");
    let junk: String = (0..100_000u32)
        .map(|i| char::from_u32((i * 7919) % 256).unwrap())
        .collect();
    let e = parse_cfg("MOC.cfg", &junk).unwrap_err();
    assert_eq!(e.line, Some(1));
    assert!(e.message.len() < 400, "{} bytes", e.message.len());
    assert!(!e.message.chars().any(|c| c.is_control()), "{e}");
}

/// A one-robot backup at `root` (IRB 140), MOC.cfg's ROBOT instance extended by `extra`, with
/// `module` as `RAPID/TASK1/PROGMOD/Cell.mod` (none when empty).
fn synthetic_backup(root: &Path, extra: &str, module: &str) {
    std::fs::create_dir_all(root.join("SYSPAR")).unwrap();
    std::fs::create_dir_all(root.join("RAPID/TASK1/PROGMOD")).unwrap();
    std::fs::write(root.join("SYSPAR/MOC.cfg"), format!("{HDR}{extra}\n#\n")).unwrap();
    if !module.is_empty() {
        std::fs::write(root.join("RAPID/TASK1/PROGMOD/Cell.mod"), module).unwrap();
    }
}

fn check(dir: &Path, args: &[&str]) -> (i32, String, String) {
    common::out(
        common::rapidfix()
            .current_dir(dir)
            .arg("check")
            .args(args)
            .args(["--robot", "irb140"]),
    )
}

#[test]
fn backups_without_modules_huge_mocs_and_symlink_loops() {
    let d = tempfile::tempdir().unwrap();
    let module = format!(
        "MODULE Cell\n  CONST robtarget pA:={T};\n  PROC main()\n    MoveJ pA, v100, fine, tool0;\n  ENDPROC\nENDMODULE\n"
    );
    synthetic_backup(&d.path().join("empty"), "", "");
    let (code, _, err) = check(d.path(), &["empty"]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("RAPID") && err.contains("no RAPID module"),
        "{err}"
    );

    synthetic_backup(&d.path().join("huge"), "", &module);
    let moc = d.path().join("huge/SYSPAR/MOC.cfg");
    let mut text = std::fs::read_to_string(&moc).unwrap();
    text.push_str(&"! padding\n".repeat((backup::MAX_CONFIG_BYTES / 10 + 1) as usize));
    std::fs::write(&moc, text).unwrap();
    let (code, _, err) = check(d.path(), &["huge"]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("MOC.cfg") && err.contains("16 MiB"), "{err}");

    #[cfg(unix)]
    {
        let root = d.path().join("loop");
        synthetic_backup(&root, "", &module);
        std::os::unix::fs::symlink("..", root.join("RAPID/TASK1/PROGMOD/up")).unwrap();
        std::os::unix::fs::symlink("self", root.join("RAPID/self")).unwrap();
        std::os::unix::fs::symlink(".", root.join("RAPID/TASK1/SYSMOD")).unwrap();
        let (code, out, err) = check(d.path(), &["loop", "--json"]);
        assert_eq!(code, 0, "{err}");
        let last: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
        assert_eq!(last["summary"]["targets"], 1);
    }
}

#[test]
fn two_backups_each_keep_their_base_frame() {
    let d = tempfile::tempdir().unwrap();
    // The calibration pose of an IRB 140 hung from the ceiling 2 m up: reachable only with the
    // ceiling backup's base frame.
    let ceiling = "MODULE Cell\n  CONST robtarget pA:=[[600.221257,-138.335202,1274.0332],[0.440150723,0.135820681,-0.498405192,0.734446968],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\n  PROC main()\n    MoveJ pA, v100, fine, tool0;\n  ENDPROC\nENDMODULE\n";
    let floor = format!(
        "MODULE Cell\n  CONST robtarget pA:={T};\n  PROC main()\n    MoveJ pA, v100, fine, tool0;\n  ENDPROC\nENDMODULE\n"
    );
    synthetic_backup(
        &d.path().join("ceiling"),
        " -base_frame_pos_z 2 -base_frame_orient_u0 0 -base_frame_orient_u1 1",
        ceiling,
    );
    synthetic_backup(&d.path().join("floor"), "", &floor);
    for order in [["ceiling", "floor"], ["floor", "ceiling"]] {
        let (code, out, err) = check(d.path(), &[order[0], order[1], "--json"]);
        assert_eq!(code, 0, "{order:?}: {out}{err}");
        let rows: Vec<serde_json::Value> = out
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(rows.last().unwrap()["summary"]["targets"], 2);
        for r in &rows[..2] {
            assert_eq!(r["reachable"], true, "{r}");
        }
    }
}

#[test]
fn a_base_frame_flag_beyond_a_kilometre_exits_2() {
    let d = tempfile::tempdir().unwrap();
    std::fs::write(
        d.path().join("a.mod"),
        format!("MODULE A\n  CONST robtarget p:={T};\nENDMODULE\n"),
    )
    .unwrap();
    for v in ["1e300,0,0,1,0,0,0", "0,-2e6,0,1,0,0,0"] {
        let (code, _, err) = check(d.path(), &["a.mod", "--base-frame", v]);
        assert_eq!(code, 2, "{v}: {err}");
        assert!(
            err.contains("--base-frame") && err.contains("1 km"),
            "{err}"
        );
    }
}

#[test]
fn a_task_folder_of_300_modules_finds_a_tool_declared_in_the_last() {
    let d = tempfile::tempdir().unwrap();
    let task = d.path().join("TASK1");
    std::fs::create_dir_all(&task).unwrap();
    for m in 0..300 {
        let decl: String = (0..10)
            .map(|i| format!("  CONST robtarget P{m}_{i}:={T};\n"))
            .collect();
        let moves: String = (0..10)
            .map(|i| format!("    MoveL P{m}_{i}, v100, fine, tLast;\n"))
            .collect();
        std::fs::write(
            task.join(format!("M{m:03}.mod")),
            format!("MODULE M{m}\n{decl}  PROC r{m}()\n{moves}  ENDPROC\nENDMODULE\n"),
        )
        .unwrap();
    }
    std::fs::write(
        task.join("Z.sys"),
        "MODULE Z(SYSMODULE)\n  PERS tooldata tLast:=[TRUE,[[0,0,50],[1,0,0,0]],[1,[0,0,1],[1,0,0,0],0,0,0]];\nENDMODULE\n",
    )
    .unwrap();
    let (code, out, err) = check(d.path(), &["TASK1", "--json"]);
    assert_eq!(code, 0, "{err}");
    let rows: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(rows.last().unwrap()["summary"]["targets"], 3000);
    assert!(
        rows[..3000]
            .iter()
            .all(|r| r["tool"] == "tLast" && r["reachable"] == true)
    );
}

/// Modules are read several at a time; the error is still the first in the order given, and
/// the modules come back in that order.
#[test]
fn a_task_read_in_parallel_keeps_its_order_and_names_its_first_bad_module() {
    let tmp = tempfile::tempdir().unwrap();
    let mut paths = Vec::new();
    for k in 0..12 {
        let p = tmp.path().join(format!("M{k}.mod"));
        let text = match k {
            // Not modules: a CSV and a truncated module.
            4 => "q1,q2,q3\n1,2,3\n".to_string(),
            9 => "MODULE M9\r\n  CONST robtarget p:=[[1,2,3],[1,0,0,0]".to_string(),
            _ => format!(
                "MODULE M{k}\r\n  CONST robtarget p{k}:=[[{k},2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\r\nENDMODULE\r\n"
            ),
        };
        std::fs::write(&p, text).unwrap();
        paths.push(p);
    }
    for _ in 0..5 {
        let e = rapid::read_modules(&paths).unwrap_err().to_string();
        assert!(e.contains("M4.mod"), "{e}");
    }
    let good: Vec<_> = paths
        .iter()
        .enumerate()
        .filter(|(k, _)| *k != 4 && *k != 9)
        .map(|(_, p)| p.clone())
        .collect();
    let modules = rapid::read_modules(&good).unwrap();
    let names: Vec<&str> = modules
        .iter()
        .map(|m| m.modules()[0].name.as_str())
        .collect();
    assert_eq!(
        names,
        ["M0", "M1", "M2", "M3", "M5", "M6", "M7", "M8", "M10", "M11"]
    );
    // The first target's x is the module's number: the programs are the files'.
    for (m, k) in modules.iter().zip([0, 1, 2, 3, 5, 6, 7, 8, 10, 11]) {
        assert!((m.robtargets()[0].trans_values()[0] - k as f64).abs() < 1e-12);
    }
}
