//! The public RAPID corpus: every file round-trips byte for byte and has the
//! robtarget count of MANIFEST.tsv; the malformed WAAM.mod is an error.

mod common;

use std::path::{Path, PathBuf};

use rapidfix::rapid;

struct Entry {
    file: String,
    literals: usize,
}

/// Parses MANIFEST.tsv: `local_file` and the "M literals" of `robtargets_count`.
fn manifest(dir: &Path) -> Vec<Entry> {
    let text = std::fs::read_to_string(dir.join("MANIFEST.tsv")).expect("MANIFEST.tsv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split('\t').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).expect(name);
    let (file_col, count_col) = (col("local_file"), col("robtargets_count"));
    lines
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let cells: Vec<&str> = l.split('\t').collect();
            let count = cells[count_col];
            let literals = count
                .split('/')
                .nth(1)
                .and_then(|s| s.trim().strip_suffix("literals"))
                .and_then(|s| s.trim().parse().ok())
                .unwrap_or_else(|| panic!("bad robtargets_count {count:?}"));
            Entry {
                file: cells[file_col].to_string(),
                literals,
            }
        })
        .collect()
}

fn corpus() -> Option<(PathBuf, Vec<Entry>)> {
    let dir = common::shared_dir()?.join("rapid_corpus");
    let entries = manifest(&dir);
    assert_eq!(entries.len(), 27, "MANIFEST.tsv lists 27 files");
    Some((dir, entries))
}

fn is_waam_malformed(name: &str) -> bool {
    name.ends_with("__WAAM.mod")
}

#[test]
fn every_corpus_file_round_trips_byte_for_byte() {
    let Some((dir, entries)) = corpus() else {
        return;
    };
    for e in &entries {
        let bytes = std::fs::read(dir.join(&e.file)).expect("read corpus file");
        let (program, _) = rapid::parse_lenient(&e.file, bytes.clone());
        assert!(
            program.to_bytes() == bytes,
            "{}: write(parse(file)) != file",
            e.file
        );
        assert!(
            program.rewrite(&[]).expect("no edits") == bytes,
            "{}",
            e.file
        );
    }
}

#[test]
fn robtarget_counts_match_the_manifest() {
    let Some((dir, entries)) = corpus() else {
        return;
    };
    for e in &entries {
        let bytes = std::fs::read(dir.join(&e.file)).expect("read corpus file");
        let (program, _) = rapid::parse_lenient(&e.file, bytes);
        // The manifest counts robtarget-shaped text anywhere, including
        // commented-out instructions; those are reported separately.
        let found = program.robtargets().len() + program.commented_robtargets().len();
        assert_eq!(found, e.literals, "{}", e.file);
    }
}

#[test]
fn well_formed_files_parse_strictly() {
    let Some((dir, entries)) = corpus() else {
        return;
    };
    for e in &entries {
        let path = dir.join(&e.file);
        let result = rapid::read(&path);
        if is_waam_malformed(&e.file) || e.file.contains("WAAM Test v3") {
            // Both WAAM slicer files pass poses to MoveL (WAAM Test v3 in 32
            // approach moves); tested below.
            continue;
        }
        if let Err(err) = result {
            panic!("{}: {err}", e.file);
        }
    }
}

#[test]
fn waam_pose_is_an_error_with_line_column_and_caret() {
    let Some((dir, _)) = corpus() else { return };
    let path = dir.join("Owlunds__STL-to-Rapid-waam-slicer__WAAM.mod");
    let err = rapid::read(&path).expect_err("WAAM.mod must be rejected");
    let text = err.to_string();
    let first = text.lines().next().unwrap_or_default();
    assert!(first.ends_with("WAAM.mod:7:11: MoveL needs a robtarget [[x,y,z],[q1,q2,q3,q4],[cf1,cf4,cf6,cfx],[eax_a,...,eax_f]] but was given a pose (2 components)"), "{text}");
    assert!(text.contains("\n  |     MoveL [[5.743,108.114,1.000],[1,0,0,0]],v500,fine,tool0;\n  |           ^^^^^"), "{text}");
    assert!(text.contains("help: add the configuration"), "{text}");
    let loc = err.location().expect("location");
    assert_eq!((loc.line, loc.column), (7, 11));
    let (program, errors) = rapid::parse_lenient("WAAM.mod", std::fs::read(&path).expect("read"));
    assert_eq!(program.robtargets().len(), 0);
    assert_eq!(errors.len(), 9486, "every pose MoveL is reported");
}

#[test]
fn waam_test_v3_pose_moves_are_reported_but_targets_are_read() {
    let Some((dir, _)) = corpus() else { return };
    let path = dir.join("Owlunds__STL-to-Rapid-waam-slicer__WAAM Test v3.mod");
    let (program, errors) = rapid::parse_lenient("v3", std::fs::read(&path).expect("read"));
    assert_eq!(program.robtargets().len(), 7066);
    assert_eq!(errors.len(), 32);
    assert!(errors.iter().all(|e| matches!(
        e,
        rapid::RapidError::Syntax {
            problem: rapid::SyntaxProblem::PoseForRobtarget { .. },
            ..
        }
    )));
    let arc = &program.robtargets()[0];
    assert_eq!(arc.usages[0].instruction(), "ArcLStart");
    assert_eq!(arc.usages[0].tool(), Some("tWeldgun"));
}

#[test]
fn numbers_mod_has_no_targets_and_no_error() {
    let Some((dir, _)) = corpus() else { return };
    let path = dir.join("BossyMr__intellij-rapid__src__test__resources__com__bossymr__rapid__language__lexer__numbers.mod");
    let program = rapid::read(&path).expect("numbers.mod parses");
    assert!(program.robtargets().is_empty());
    let numbers = program
        .tokens()
        .iter()
        .filter(|t| t.kind == rapid::TokenKind::Number)
        .count();
    assert_eq!(numbers, 10);
}

#[test]
fn weld_program_usages_and_runtime_changes() {
    let Some((dir, _)) = corpus() else { return };
    let p = rapid::read(&dir.join("ravenorb__abb-robot-welder__RAPID__PROGMOD__WeldProgram.mod"))
        .expect("parse");
    let t = p
        .robtargets()
        .iter()
        .find(|t| t.name.as_deref() == Some("pSafeS1Weld"))
        .expect("pSafeS1Weld");
    assert_eq!(t.line(), 7);
    let mv = t
        .usages
        .iter()
        .find(|u| u.line() == 1845)
        .expect("MoveJ at line 1845");
    assert_eq!(
        (mv.instruction(), mv.tool(), mv.wobj()),
        ("MoveJ", Some("tWeldGun"), None)
    );
    assert!(t.changes().iter().any(
        |c| matches!(c, rapid::RuntimeChange::Assigned { from: Some(f), .. } if f == "CRobT")
    ));
    assert!(!p.wobjs().is_empty());
}

#[test]
fn tcbase_multiline_zero_quaternion_is_a_placeholder() {
    let Some((dir, _)) = corpus() else { return };
    let p = rapid::read(&dir.join("zwj12__AddInPackages__1200-503845-20180502__1200-503845-20180502__RAPID__T_ROB1__TCSupport__tcbase.sys")).expect("parse");
    let t = &p.robtargets()[0];
    assert!(t.is_placeholder());
    assert!(p.warnings(t).contains(&rapid::Warning::Placeholder));
    assert!(
        p.set_pose_edits(t, [0.0; 3], [1.0, 0.0, 0.0, 0.0], None)
            .is_err()
    );
    let d = p.declaration_of(t).expect("declared");
    assert_eq!(d.storage, rapid::Storage::Const);
    assert_eq!(
        p.modules()[0].attributes.first().map(String::as_str),
        Some("SYSMODULE")
    );
}

#[test]
fn circle_offset_moves_through_offs_with_the_wobj() {
    let Some((dir, _)) = corpus() else { return };
    let p = rapid::read(
        &dir.join("mcoffman1__industrial_robotics_shared__ABB__Example Scripts__circle_offset.mod"),
    )
    .expect("parse");
    let c10 = &p.robtargets()[0];
    assert_eq!(c10.name.as_deref(), Some("circ_10"));
    assert!(
        c10.changes().iter().any(
            |c| matches!(c, rapid::RuntimeChange::Offset { function, .. } if function == "Offs")
        )
    );
    assert!(
        c10.usages
            .iter()
            .all(|u| u.tool() == Some("cone") && u.wobj() == Some("Circle"))
    );
    assert!(c10.usages.iter().any(|u| u.via() == Some("Offs")));
}
