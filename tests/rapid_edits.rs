//! Edit tests: each shows the whole input and the whole expected output.

mod common;

use rapidfix::rapid::{self, Program, RobTarget};

fn only<'a>(p: &'a Program, label: &str) -> &'a RobTarget {
    p.robtargets()
        .iter()
        .find(|t| t.label() == label)
        .unwrap_or_else(|| panic!("no {label}"))
}

fn set(src: &[u8], label: &str, trans: [f64; 3], rot: [f64; 4], conf: Option<[i32; 4]>) -> Vec<u8> {
    let p = rapid::parse("test.mod", src.to_vec()).expect("parse");
    let t = only(&p, label);
    let edits = p.set_pose_edits(t, trans, rot, conf).expect("edits");
    let out = p.rewrite(&edits).expect("rewrite");
    let again = rapid::parse("out.mod", out.clone()).expect("re-parse");
    let t2 = only(&again, label);
    for (a, b) in t2.trans_values().iter().zip(trans) {
        assert!((a - b).abs() < 1e-6, "{a} vs {b}");
    }
    out
}

fn show(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

#[test]
fn multi_line_declaration() {
    let src = b"MODULE m\n  CONST robtarget p10 := [ [ 100.0, -20 ,\n      300.5 ] ,   ! x y z\n    [1,0,0,0], [0,0,0,0],\n    [9E9,9E9,9E9,9E9,9E9,9E9] ];\nENDMODULE\n";
    let out = set(
        src,
        "p10",
        [100.0, -20.000_25, 299.5],
        [1.0, 0.0, 0.0, 0.0],
        None,
    );
    let want = b"MODULE m\n  CONST robtarget p10 := [ [ 100.0, -20.00025 ,\n      299.5 ] ,   ! x y z\n    [1,0,0,0], [0,0,0,0],\n    [9E9,9E9,9E9,9E9,9E9,9E9] ];\nENDMODULE\n";
    assert_eq!(show(&out), show(want));
}

#[test]
fn array_element() {
    let src = b"MODULE m\n  VAR robtarget path{2} := [[[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]],\n                              [[4,5,6],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]]];\nENDMODULE\n";
    let out = set(
        src,
        "path{2}",
        [4.0, -5.5, 6.0],
        [0.0, 1.0, 0.0, 0.0],
        Some([0, -1, 2, 1]),
    );
    let want = b"MODULE m\n  VAR robtarget path{2} := [[[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]],\n                              [[4,-5.5,6],[0,1,0,0],[0,-1,2,1],[9E9,9E9,9E9,9E9,9E9,9E9]]];\nENDMODULE\n";
    assert_eq!(show(&out), show(want));
}

#[test]
fn inline_movel_target() {
    let src = b"MODULE m\nPROC main()\n  MoveL [[10,20,30],[0.70710678,0,0.70710678,0],[0,0,0,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]],v100,fine,tool0\\WObj:=wobj1;\nENDPROC\nENDMODULE\n";
    let p = rapid::parse("t", src.to_vec()).expect("parse");
    let t = &p.robtargets()[0];
    assert_eq!(t.name, None);
    assert_eq!(t.usages[0].tool(), Some("tool0"));
    assert_eq!(t.usages[0].wobj(), Some("wobj1"));
    let out = set(
        src,
        "<inline>",
        [10.123_456_7, 20.0, 30.0],
        [0.5, 0.0, 0.5, 0.0],
        None,
    );
    // The quaternion equals the input's own normalised value: its text stays.
    let want = b"MODULE m\nPROC main()\n  MoveL [[10.123457,20,30],[0.70710678,0,0.70710678,0],[0,0,0,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]],v100,fine,tool0\\WObj:=wobj1;\nENDPROC\nENDMODULE\n";
    assert_eq!(show(&out), show(want));
}

#[test]
fn movec_pair() {
    let src = b"MODULE m\nPROC main()\n  MoveC [[1,0,0],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]], [[0,1,0],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]], v100, z1, tGun;\nENDPROC\nENDMODULE\n";
    let p = rapid::parse("t", src.to_vec()).expect("parse");
    assert_eq!(p.robtargets().len(), 2);
    assert_eq!(
        p.robtargets()[0].usages[0].role,
        rapid::TargetRole::CirPoint
    );
    assert_eq!(p.robtargets()[1].usages[0].role, rapid::TargetRole::ToPoint);
    let mut edits = p
        .set_pose_edits(
            &p.robtargets()[0],
            [1.5, 0.0, 0.0],
            [1.0, 0.0, 0.0, 0.0],
            None,
        )
        .expect("cir");
    edits.extend(
        p.set_pose_edits(
            &p.robtargets()[1],
            [0.0, 1.5, -0.0000001],
            [1.0, 0.0, 0.0, 0.0],
            None,
        )
        .expect("to"),
    );
    let out = p.rewrite(&edits).expect("rewrite");
    let want = b"MODULE m\nPROC main()\n  MoveC [[1.5,0,0],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]], [[0,1.5,0],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]], v100, z1, tGun;\nENDPROC\nENDMODULE\n";
    assert_eq!(show(&out), show(want));
}

#[test]
fn crlf_file_keeps_its_line_endings() {
    let src = b"MODULE m\r\n\tPERS robtarget p := [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\r\n\t! comment\r\nENDMODULE\r\n";
    let out = set(src, "p", [1.0, 2.25, 3.0], [1.0, 0.0, 0.0, 0.0], None);
    let want = b"MODULE m\r\n\tPERS robtarget p := [[1,2.25,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\r\n\t! comment\r\nENDMODULE\r\n";
    assert_eq!(out, want.to_vec());
}

#[test]
fn latin1_file_keeps_its_bytes() {
    // "! Pièce, Ø 20 mm" in ISO-8859-1 (0xE8, 0xD8): not valid UTF-8.
    let mut src = b"MODULE m\r\n  ! Pi\xe8ce, \xd8 20 mm\r\n  CONST robtarget pStart := [[-1,0,0],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\r\n".to_vec();
    src.extend_from_slice(b"  TPWrite \"Fertig gr\xfc\xdf\";\r\nENDMODULE\r\n");
    let out = set(&src, "pStart", [1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], None);
    let mut want = b"MODULE m\r\n  ! Pi\xe8ce, \xd8 20 mm\r\n  CONST robtarget pStart := [[1,0,0],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\r\n".to_vec();
    want.extend_from_slice(b"  TPWrite \"Fertig gr\xfc\xdf\";\r\nENDMODULE\r\n");
    assert_eq!(out, want);
}

#[test]
fn new_number_needs_more_digits_than_the_old() {
    let src = b"MODULE m\n  CONST robtarget p := [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]]; ! end\nENDMODULE\n";
    let out = set(
        src,
        "p",
        [1234.567891, -0.000001, 3.0],
        [0.9999, 0.0, 0.0141, 0.0],
        None,
    );
    let want = b"MODULE m\n  CONST robtarget p := [[1234.567891,-0.000001,3],[0.99990059,0,0.014100008,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]]; ! end\nENDMODULE\n";
    assert_eq!(show(&out), show(want));
}

#[test]
fn negative_sign_belongs_to_the_number() {
    let src = b"MODULE m\n  CONST robtarget p := [[- 5,+6,-245E-2],[-1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\nENDMODULE\n";
    let p = rapid::parse("t", src.to_vec()).expect("parse");
    let t = &p.robtargets()[0];
    assert_eq!(t.trans_values(), [-5.0, 6.0, -2.45]);
    let spans = p.number_spans(t).expect("literal");
    assert_eq!(p.text(spans[0]), "- 5");
    assert_eq!(p.text(spans[2]), "-245E-2");
    let edits = p
        .set_pose_edits(t, [5.0, 6.0, 2.45], [1.0, 0.0, 0.0, 0.0], None)
        .expect("edits");
    let out = p.rewrite(&edits).expect("rewrite");
    // The quaternion keeps the hemisphere of the input (-1,0,0,0).
    let want = b"MODULE m\n  CONST robtarget p := [[5,+6,2.45],[-1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\nENDMODULE\n";
    assert_eq!(show(&out), show(want));
}

#[test]
fn unchanged_values_produce_no_edits() {
    let src = b"MODULE m\n  CONST robtarget p := [[1.000,2,3],[0.70710678,0,0.70710678,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\nENDMODULE\n";
    let p = rapid::parse("t", src.to_vec()).expect("parse");
    let t = &p.robtargets()[0];
    let edits = p
        .set_pose_edits(t, [1.0, 2.0, 3.0], t.rot_values(), Some([0, 0, 0, 0]))
        .expect("edits");
    // Nothing changes: 1.000 stays as written, and the quaternion equals the input's own
    // normalised value at the written precision (1e-9), so 0.70710678 stays too.
    assert!(edits.is_empty(), "{edits:?}");
    let out = p.rewrite(&edits).expect("rewrite");
    assert_eq!(
        show(&out),
        "MODULE m\n  CONST robtarget p := [[1.000,2,3],[0.70710678,0,0.70710678,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\nENDMODULE\n"
    );
}

#[test]
fn sample_cell_model() {
    let path = common::sample("cell.mod");
    let p = rapid::read(&path).expect("parse cell.mod");
    let labels: Vec<String> = p.robtargets().iter().map(|t| t.label()).collect();
    assert_eq!(
        labels,
        [
            "pHome", "pPick", "pUnused", "pUndef", "pSkew", "pPath{1}", "pPath{2}", "pPath{3}",
            "<inline>"
        ]
    );
    let pick = only(&p, "pPick");
    assert_eq!(
        p.declaration_of(pick).map(|d| d.scope),
        Some(rapid::Scope::Local)
    );
    assert!(
        pick.changes()
            .iter()
            .any(|c| matches!(c, rapid::RuntimeChange::Offset { .. }))
    );
    assert_eq!(
        pick.tool_wobj_pairs(),
        vec![(Some("tGrip".into()), Some("wTable".into()))]
    );
    let home = only(&p, "pHome");
    assert!(
        p.warnings(home)
            .iter()
            .any(|w| matches!(w, rapid::Warning::SeveralToolWobj { .. }))
    );
    assert_eq!(
        p.warnings(only(&p, "pUnused")),
        vec![rapid::Warning::Unused]
    );
    assert!(
        p.warnings(only(&p, "pUndef"))
            .contains(&rapid::Warning::Placeholder)
    );
    assert!(
        p.warnings(only(&p, "pSkew"))
            .iter()
            .any(|w| matches!(w, rapid::Warning::Unnormalised { .. }))
    );
    let p2 = only(&p, "pPath{2}");
    assert_eq!(p2.usages[0].role, rapid::TargetRole::ToPoint);
    assert_eq!(
        only(&p, "pPath{1}").usages[0].role,
        rapid::TargetRole::CirPoint
    );
    assert_eq!(only(&p, "pPath{3}").usages[0].wobj(), Some("wTable"));
    assert_eq!(p.tools().len(), 2);
    assert_eq!(p.tool("tgun").map(|t| t.usages.len()), Some(7));
    assert_eq!(p.wobj("wTable").map(|w| w.ufprog), Some(true));
    assert_eq!(p.jointtargets()[0].usages[0].instruction(), "MoveAbsJ");
    let d = p
        .declarations()
        .iter()
        .find(|d| &*d.name == "pNow")
        .expect("pNow");
    assert_eq!(d.storage, rapid::Storage::Var);
    assert!(p.warnings(only(&p, "pSkew")).len() == 1);
}
