//! Bad input: each problem is a clear error with file, line, column, the
//! source line and a caret — never a panic.

use rapidfix::rapid::{self, RapidError, SyntaxProblem};

fn err(src: &[u8]) -> RapidError {
    rapid::parse("bad.mod", src.to_vec()).expect_err("must be rejected")
}

fn problem(e: &RapidError) -> &SyntaxProblem {
    match e {
        RapidError::Syntax { problem, .. } => problem,
        other => panic!("not a syntax error: {other}"),
    }
}

#[test]
fn unbalanced_brackets() {
    let e = err(b"MODULE m\n  CONST robtarget p := [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9];\nENDMODULE\n");
    assert_eq!(problem(&e), &SyntaxProblem::UnclosedBracket { open: '[' });
    assert_eq!(
        e.to_string(),
        "bad.mod:2:24: '[' is never closed\n  |   CONST robtarget p := [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9];\n  |                        ^\nhelp: add the missing closing bracket before the end of the statement"
    );
    let e = err(b"MODULE m\nPROC a()\n  MoveL p, v100, z1, tool0);\nENDPROC\nENDMODULE\n");
    assert_eq!(
        problem(&e),
        &SyntaxProblem::UnexpectedClose {
            found: ')',
            expected: None
        }
    );
    assert_eq!(e.location().map(|l| (l.line, l.column)), Some((3, 27)));
    let e = err(b"x := [1,2);");
    assert_eq!(
        problem(&e),
        &SyntaxProblem::UnexpectedClose {
            found: ')',
            expected: Some(']')
        }
    );
    let e = err(b"x := [1,2");
    assert_eq!(problem(&e), &SyntaxProblem::UnclosedBracket { open: '[' });
}

#[test]
fn robtarget_with_the_wrong_arity() {
    let e = err(b"MODULE m\n\tCONST robtarget p := [[1,2],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\nENDMODULE\n");
    assert_eq!(
        e.to_string(),
        "bad.mod:2:24: malformed robtarget: trans needs 3 components, found 2\n  | \tCONST robtarget p := [[1,2],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\n  | \t                      ^^^^^\nhelp: a robtarget is [[x,y,z],[q1,q2,q3,q4],[cf1,cf4,cf6,cfx],[eax_a,eax_b,eax_c,eax_d,eax_e,eax_f]]; fix the aggregate"
    );
    let e = err(b"CONST robtarget p := [[1,2,3],[1,0,0,0],[0,0,0,0]];");
    assert!(matches!(
        problem(&e),
        SyntaxProblem::WrongArity {
            expected: 4,
            found: 3,
            ..
        }
    ));
    let e =
        err(b"CONST robtarget p{2} := [[[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]]];");
    assert!(matches!(
        problem(&e),
        SyntaxProblem::WrongArity {
            expected: 2,
            found: 1,
            ..
        }
    ));
}

#[test]
fn non_numeric_component() {
    let e = err(b"MODULE m\nCONST robtarget p := [[1,2,zz],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\nENDMODULE\n");
    assert_eq!(
        problem(&e),
        &SyntaxProblem::NotNumeric {
            type_name: "robtarget".into(),
            part: "trans".into(),
            found: "zz".into()
        }
    );
    let loc = e.location().expect("loc");
    assert_eq!((loc.line, loc.column, loc.width), (2, 28, 2));
    assert!(
        e.to_string()
            .contains("help: rapidfix can only correct literal numbers")
    );
    let e = err(b"PROC a()\n MoveL [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,\"x\",9E9,9E9,9E9]], v1, z1, t;\nENDPROC");
    assert!(matches!(problem(&e), SyntaxProblem::NotNumeric { part, .. } if part == "extax"));
}

#[test]
fn unterminated_string() {
    let e = err(b"MODULE m\r\n  TPWrite \"hello;\r\nENDMODULE\r\n");
    assert_eq!(problem(&e), &SyntaxProblem::UnterminatedString);
    assert!(e.to_string().starts_with("bad.mod:2:11: unterminated string literal\n  |   TPWrite \"hello;\n  |           ^^^^^^^"), "{e}");
}

#[test]
fn empty_and_binary_files() {
    let p = rapid::parse("empty.mod", Vec::new()).expect("an empty file is empty, not malformed");
    assert!(p.robtargets().is_empty() && p.to_bytes().is_empty());
    let e = err(b"\x7fELF\x02\x01\x01\x00\x00\x00binary");
    assert_eq!(problem(&e), &SyntaxProblem::BinaryData);
    assert!(
        e.to_string()
            .contains("help: pass the RAPID module as text")
    );
    let e = err(b"PK\x03\x04\x14\x00\x00\x00\x08\x00]]]");
    assert_eq!(problem(&e), &SyntaxProblem::BinaryData);
}

#[test]
fn unterminated_header() {
    let e = err(b"%%%\n VERSION:1\nMODULE m\nENDMODULE\n");
    assert_eq!(problem(&e), &SyntaxProblem::UnterminatedHeader);
}

#[test]
fn lenient_parse_keeps_every_byte_and_every_problem() {
    let src = b"MODULE m\nPROC a()\n MoveL [[1,2,3],[1,0,0,0]], v1, z1, t;\n MoveL [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]], v1, z1, t;\n TPWrite \"x;\nENDPROC\nENDMODULE\n";
    let (p, errors) = rapid::parse_lenient("bad.mod", src.to_vec());
    assert_eq!(p.to_bytes(), src.to_vec());
    assert_eq!(p.robtargets().len(), 1);
    let lines: Vec<usize> = errors
        .iter()
        .filter_map(|e| e.location().map(|l| l.line))
        .collect();
    assert_eq!(lines, [3, 5]);
}

/// Regression (fuzz crash-4b1e4ee0): `pPath{3}proc[...]` made a PROC header
/// end inside a bracket group, so two statements shared the same literals
/// and their edits overlapped.
#[test]
fn fuzz_keyword_before_an_aggregate_does_not_duplicate_targets() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("rapid_samples/fuzz_overlap_proc_in_declaration.mod");
    let bytes = std::fs::read(path).expect("regression sample");
    let (p, _) = rapid::parse_lenient("crash", bytes.clone());
    assert_eq!(p.to_bytes(), bytes);
    let mut spans: Vec<_> = p.robtargets().iter().map(|t| t.span()).collect();
    let n = spans.len();
    spans.sort();
    spans.dedup();
    assert_eq!(spans.len(), n, "every literal is listed once");
    let mut edits = Vec::new();
    for t in p.robtargets() {
        if let Ok(e) = p.set_pose_edits(t, [1.0, 2.0, 3.0], [0.5, 0.5, 0.5, 0.5], None) {
            edits.extend(e);
        }
    }
    assert!(p.rewrite(&edits).is_ok());
    let (p, _) = rapid::parse_lenient(
        "x",
        b"VAR robtarget p{1}proc[[[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]]];"
            .to_vec(),
    );
    assert_eq!(p.robtargets().len(), 1);
}

/// Runs `f` on a thread with a 256 KiB stack (a tenth of a typical main thread's).
fn on_small_stack<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> T {
    std::thread::Builder::new()
        .stack_size(256 * 1024)
        .spawn(f)
        .expect("spawns")
        .join()
        .expect("the parser must not overflow a 256 KiB stack")
}

#[test]
fn deep_nesting_is_a_located_error_even_on_a_small_stack() {
    for (open, close) in [("[", "]"), ("(", ")")] {
        let n = 50_000;
        let src = format!(
            "MODULE m\n  CONST num x{{2}} := {}1{};\nENDMODULE\n",
            open.repeat(n),
            close.repeat(n)
        );
        let e = on_small_stack(move || rapid::parse("deep.mod", src.into_bytes()).unwrap_err());
        assert_eq!(
            problem(&e),
            &SyntaxProblem::NestingTooDeep {
                limit: rapid::MAX_NESTING_DEPTH
            }
        );
        // The first bracket beyond the limit: line 2, after `  CONST num x{2} := ` (20 bytes)
        // and 1000 open brackets.
        assert_eq!(
            e.location().map(|l| (l.line, l.column)),
            Some((2, 21 + rapid::MAX_NESTING_DEPTH))
        );
    }
}

#[test]
fn nesting_at_the_limit_parses_on_a_small_stack() {
    let d = rapid::MAX_NESTING_DEPTH;
    // A robtarget inside d - 2 further levels of an array aggregate: parsed, the
    // innermost numbers read.
    let src = format!(
        "MODULE m\n  CONST num x{{2}} := {}1{};\nENDMODULE\n",
        "[".repeat(d),
        "]".repeat(d)
    );
    let prog = on_small_stack(move || rapid::parse("deep.mod", src.into_bytes()));
    let prog = prog.expect("exactly the limit is accepted");
    assert_eq!(prog.robtargets().len(), 0);
}
