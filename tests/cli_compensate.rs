//! `rapidfix compensate` as a user runs it: samples, the public corpus, bad input, exit codes.

mod common;

use assert_cmd::cargo::cargo_bin_cmd;
use std::path::{Path, PathBuf};

fn run(dir: &Path, args: &[&str]) -> (i32, String, String) {
    let o = cargo_bin_cmd!("rapidfix")
        .current_dir(dir)
        .args(args)
        .output()
        .expect("runs");
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// A temporary directory with `calibration.json` from the embedded default.
fn calibrated() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let (code, _, err) = run(dir.path(), &["calibrate"]);
    assert_eq!(code, 0, "{err}");
    dir
}

fn copy_sample(dir: &Path, name: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::copy(common::sample(name), &p).unwrap();
    p
}

fn is_num_byte(b: u8) -> bool {
    b.is_ascii_digit() || matches!(b, b'.' | b'e' | b'E' | b'+' | b'-')
}

/// Asserts that `out` holds exactly one mark line, directly after the `MODULE` line, ending
/// like that line, recording `name` and the SHA-256 of `src`; returns `out` without it.
fn without_mark(src: &[u8], out: &[u8], name: &str) -> Vec<u8> {
    use rapidfix::rapid::mark;
    let text = String::from_utf8_lossy(out);
    let marks: Vec<&str> = text
        .split_inclusive('\n')
        .filter(|l| mark::Mark::parse(l).is_some())
        .collect();
    assert_eq!(marks.len(), 1, "one mark line: {marks:?}");
    let m = mark::find(out).unwrap();
    assert_eq!(m.original, name);
    assert_eq!(m.original_sha256, mark::sha256_hex(src));
    let at = text.find(marks[0]).unwrap();
    let before = &text[..at];
    let module_line = before
        .trim_end_matches(['\r', '\n'])
        .rsplit('\n')
        .next()
        .unwrap();
    assert!(
        module_line
            .trim_start()
            .to_ascii_uppercase()
            .starts_with("MODULE "),
        "the mark follows the MODULE line, not {module_line:?}"
    );
    let ending = if before.ends_with("\r\n") {
        "\r\n"
    } else {
        "\n"
    };
    assert!(
        marks[0].ends_with(ending),
        "the mark ends like the MODULE line"
    );
    let mut rest = out[..at].to_vec();
    rest.extend_from_slice(&out[at + marks[0].len()..]);
    rest
}

/// Asserts that `out` equals `src` outside the numbers of robtarget literals (and the mark).
fn differs_only_in_numbers(src: &[u8], out: &[u8], name: &str) -> usize {
    let out = &without_mark(src, out, name)[..];
    let prog = rapidfix::rapid::parse("x", src.to_vec()).unwrap();
    let mut spans: Vec<_> = prog
        .robtargets()
        .iter()
        .flat_map(|t| {
            // trans, rot and robconf: the first 11 numbers.
            prog.number_spans(t).expect("literal")[..11].to_vec()
        })
        .collect();
    spans.sort_by_key(|s| s.start);
    let (mut i, mut j, mut changed) = (0, 0, 0);
    for s in spans {
        let seg = &src[i..s.start];
        assert_eq!(
            &out[j..j + seg.len()],
            seg,
            "bytes outside numbers changed near offset {i}"
        );
        j += seg.len();
        let start = j;
        while j < out.len() && is_num_byte(out[j]) {
            j += 1;
        }
        if out[start..j] != src[s.start..s.end] {
            changed += 1;
        }
        i = s.end;
    }
    assert_eq!(&out[j..], &src[i..], "tail changed");
    changed
}

#[test]
fn samples_compensate_cleanly_and_change_only_numbers() {
    let dir = calibrated();
    for name in ["arc_welding.mod", "pick_and_place.mod", "cam_path.mod"] {
        let input = copy_sample(dir.path(), name);
        let original = std::fs::read(&input).unwrap();
        let (code, stdout, stderr) = run(
            dir.path(),
            &["compensate", name, "--report", "rep", "--force"],
        );
        assert_eq!(code, 0, "{name}: {stdout}{stderr}");
        assert_eq!(std::fs::read(&input).unwrap(), original, "input untouched");
        let stem = name.trim_end_matches(".mod");
        let out = std::fs::read(dir.path().join(format!("{stem}.compensated.mod"))).unwrap();
        let changed = differs_only_in_numbers(&original, &out, name);
        assert!(changed > 0);
        if name == "cam_path.mod" {
            assert!(
                out.windows(2).filter(|w| w == b"\r\n").count() > 4000,
                "CRLF kept"
            );
        }
        let report: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.path().join("rep/report.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(report["summary"]["failed"], 0);
        for t in report["targets"].as_array().unwrap() {
            assert_eq!(t["status"], "compensated", "{name}: {t}");
            assert!(
                t["after_mm"].as_f64().unwrap() <= 1e-3,
                "{name} {}: {} mm",
                t["label"],
                t["after_mm"]
            );
            assert!(t["after_deg"].as_f64().unwrap().to_radians() <= 1e-5);
            assert!(t["before_mm"].as_f64().unwrap() > 0.5);
        }
        if name == "arc_welding.mod" {
            assert!(
                stderr.contains("propagated position uncertainty at this TCP"),
                "far TCP warns: {stderr}"
            );
        }
    }
}

#[test]
fn corpus_dry_runs_verify_or_explain() {
    let Some(shared) = common::shared_dir() else {
        return;
    };
    let dir = calibrated();
    let mut entries: Vec<_> = std::fs::read_dir(shared.join("rapid_corpus"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .collect();
    entries.sort();
    let mut modules = 0;
    for p in entries {
        let ext = p.extension().and_then(|e| e.to_str()).unwrap_or("");
        if !["mod", "prg", "sys"].contains(&ext) {
            continue;
        }
        modules += 1;
        let (code, stdout, stderr) = run(
            dir.path(),
            &["compensate", "--dry-run", p.to_str().unwrap()],
        );
        assert!(!stderr.contains("panicked"), "{}: {stderr}", p.display());
        assert!(matches!(code, 0 | 1 | 3), "{}: exit {code}", p.display());
        match code {
            // Does not parse (WAAM*.mod: a pose where a robtarget belongs): file:line:col;
            // or holds no module at all (lexer test files).
            1 => assert!(
                stderr.contains(&format!("{}:", p.display()))
                    && (stderr.contains('^') || stderr.contains("not a RAPID module")),
                "{}: {stderr}",
                p.display()
            ),
            // Some targets failed: each failure names its line and reason.
            3 => {
                let prefix = format!("rapidfix: {}:", p.display());
                let failures = stderr.lines().filter(|l| l.starts_with(&prefix)).count();
                assert!(
                    failures > 0,
                    "{}: failed targets are listed with file:line:col: {stderr}",
                    p.display()
                );
            }
            _ => assert!(stdout.contains("compensated and verified"), "{stdout}"),
        }
        assert!(stdout.contains("dry run") || code == 1);
    }
    assert_eq!(modules, 27, "MANIFEST.tsv lists 27 files");
    assert!(
        std::fs::read_dir(dir.path()).unwrap().count() == 1,
        "dry runs write nothing"
    );
}

#[test]
fn failing_targets_exit_3_unless_partial() {
    let dir = calibrated();
    copy_sample(dir.path(), "cell.mod");
    let (code, stdout, stderr) = run(dir.path(), &["compensate", "cell.mod"]);
    assert_eq!(code, 3, "{stdout}{stderr}");
    assert!(
        stderr.contains("cell.mod:8:36: pPick: unreachable"),
        "{stderr}"
    );
    assert!(
        !dir.path().join("cell.compensated.mod").exists(),
        "no partial module"
    );
    let (code, _, stderr) = run(
        dir.path(),
        &["compensate", "cell.mod", "--allow-partial", "--json"],
    );
    assert_eq!(code, 0, "{stderr}");
    let out = std::fs::read(dir.path().join("cell.compensated.mod")).unwrap();
    let orig = std::fs::read(dir.path().join("cell.mod")).unwrap();
    let prog_o = rapidfix::rapid::parse("o", orig.clone()).unwrap();
    let prog_n = rapidfix::rapid::parse("n", out).unwrap();
    for (a, b) in prog_o.robtargets().iter().zip(prog_n.robtargets()) {
        if a.label() == "pPick" || a.is_placeholder() {
            assert_eq!(
                prog_o.text(a.span()),
                prog_n.text(b.span()),
                "failed/placeholder targets stay unchanged"
            );
        }
    }
}

#[test]
fn bad_calibration_files_and_outputs_are_refused() {
    let dir = calibrated();
    copy_sample(dir.path(), "pick_and_place.mod");
    let cal: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("calibration.json")).unwrap(),
    )
    .unwrap();
    type Edit = Box<dyn Fn(&mut serde_json::Value)>;
    let cases: Vec<(&str, Edit, &str)> = vec![
        (
            "format.json",
            Box::new(|v| v["format"] = "something-else".into()),
            "key 'format'",
        ),
        (
            "version.json",
            Box::new(|v| v["version"] = 7.into()),
            "key 'version'",
        ),
        (
            "params.json",
            Box::new(|v| {
                v.as_object_mut().unwrap().remove("parameters");
            }),
            "key 'parameters'",
        ),
        (
            "nominal.json",
            Box::new(|v| {
                v["nominal"].as_object_mut().unwrap().remove("px2");
            }),
            "key 'nominal.px2'",
        ),
    ];
    for (file, edit, expect) in cases {
        let mut v = cal.clone();
        edit(&mut v);
        std::fs::write(dir.path().join(file), v.to_string()).unwrap();
        let (code, _, stderr) = run(
            dir.path(),
            &["compensate", "pick_and_place.mod", "--calibration", file],
        );
        assert_eq!(code, 1, "{file}");
        assert!(stderr.contains(expect), "{file}: {stderr}");
    }
    let (code, _, stderr) = run(
        dir.path(),
        &[
            "compensate",
            "pick_and_place.mod",
            "-o",
            "/nonexistent-dir/x.mod",
        ],
    );
    assert_eq!(code, 1);
    assert!(
        stderr.contains("cannot write /nonexistent-dir/x.mod"),
        "{stderr}"
    );
    let (code, _, stderr) = run(
        dir.path(),
        &[
            "compensate",
            "pick_and_place.mod",
            "-o",
            "pick_and_place.mod",
        ],
    );
    assert_eq!(code, 2, "an output that is an input is a usage error");
    assert!(stderr.contains("is the input"), "{stderr}");
    std::fs::write(dir.path().join("broken.mod"), "MODULE b\n  CONST robtarget p:=[[1,2],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\nENDMODULE\n").unwrap();
    let (code, _, stderr) = run(dir.path(), &["compensate", "broken.mod"]);
    assert_eq!(code, 1);
    assert!(stderr.contains("broken.mod:2:"), "{stderr}");
    let empty = tempfile::tempdir().unwrap();
    std::fs::copy(
        common::sample("pick_and_place.mod"),
        empty.path().join("p.mod"),
    )
    .unwrap();
    let (code, _, stderr) = run(empty.path(), &["compensate", "p.mod"]);
    assert_eq!(code, 1);
    assert!(stderr.contains("run `rapidfix calibrate"), "{stderr}");
}

#[test]
fn in_place_keeps_a_backup() {
    let dir = calibrated();
    let p = copy_sample(dir.path(), "pick_and_place.mod");
    let original = std::fs::read(&p).unwrap();
    let (code, _, stderr) = run(
        dir.path(),
        &["compensate", "pick_and_place.mod", "--in-place"],
    );
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(
        std::fs::read(dir.path().join("pick_and_place.mod.bak")).unwrap(),
        original
    );
    assert_ne!(std::fs::read(&p).unwrap(), original);
}

#[test]
fn stationary_tools_and_moving_work_objects_are_not_supported() {
    let dir = calibrated();
    let module = "MODULE m\n\
        PERS tooldata tFixed:=[FALSE,[[800,0,400],[1,0,0,0]],[1,[0,0,0],[1,0,0,0],0,0,0]];\n\
        PERS wobjdata wConv:=[FALSE,FALSE,\"CNV1\",[[0,0,0],[1,0,0,0]],[[0,0,0],[1,0,0,0]]];\n\
        CONST robtarget p1:=[[500,0,400],[0,0,1,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\n\
        CONST robtarget p2:=[[500,50,400],[0,0,1,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\n\
        PROC main()\n  MoveL p1, v100, fine, tFixed;\n  MoveL p2, v100, fine, tool0\\WObj:=wConv;\nENDPROC\nENDMODULE\n";
    std::fs::write(dir.path().join("m.mod"), module).unwrap();
    let (code, _, stderr) = run(dir.path(), &["compensate", "m.mod"]);
    assert_eq!(code, 3, "{stderr}");
    assert!(
        stderr.contains("m.mod:4:")
            && stderr.contains("stationary tool (robhold FALSE): not supported"),
        "{stderr}"
    );
    assert!(
        stderr.contains("m.mod:5:") && stderr.contains("moving user frame"),
        "{stderr}"
    );
}

#[test]
fn flags_that_cannot_work_are_usage_errors() {
    let dir = calibrated();
    copy_sample(dir.path(), "pick_and_place.mod");
    for (args, flag, expect) in [
        (
            &["--tol-mm", "1e-12"][..],
            "--tol-mm",
            "below the written resolution",
        ),
        (
            &["--tol-rad", "1e-15"][..],
            "--tol-rad",
            "below the written resolution",
        ),
        (
            &["--max-iterations", "0"][..],
            "--max-iterations",
            "at least 1",
        ),
        (&["--jobs", "0"][..], "--jobs", "at least 1"),
        (&["--tol-mm=nan"][..], "--tol-mm", "positive number"),
        (
            &["--uncertainty-warn-mm=-1"][..],
            "--uncertainty-warn-mm",
            "positive number",
        ),
        (
            &["--in-place", "-o", "x.mod"][..],
            "--in-place",
            "cannot be used with",
        ),
    ] {
        let mut all = vec!["compensate", "pick_and_place.mod"];
        all.extend(args);
        let (code, _, stderr) = run(dir.path(), &all);
        assert_eq!(code, 2, "{args:?}: {stderr}");
        assert!(
            stderr.contains(flag) && stderr.contains(expect),
            "{args:?}: {stderr}"
        );
    }
    assert!(!dir.path().join("pick_and_place.compensated.mod").exists());
}

#[test]
fn malformed_information_matrices_and_absurd_parameters_are_refused() {
    let dir = calibrated();
    copy_sample(dir.path(), "pick_and_place.mod");
    let cal: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("calibration.json")).unwrap(),
    )
    .unwrap();
    let n = cal["information_matrix"]["matrix"]
        .as_array()
        .unwrap()
        .len();
    type Edit = Box<dyn Fn(&mut serde_json::Value)>;
    let cases: Vec<(&str, Edit, &str)> = vec![
        (
            "short.json",
            Box::new(|v| {
                v["information_matrix"]["matrix"]
                    .as_array_mut()
                    .unwrap()
                    .pop();
            }),
            "key 'information_matrix.matrix': 29 rows",
        ),
        (
            "ragged.json",
            Box::new(|v| {
                v["information_matrix"]["matrix"][3]
                    .as_array_mut()
                    .unwrap()
                    .pop();
            }),
            "key 'information_matrix.matrix[3]'",
        ),
        (
            "negdef.json",
            Box::new(move |v| {
                let m: Vec<Vec<f64>> = (0..n)
                    .map(|i| (0..n).map(|j| if i == j { -1e6 } else { 0.0 }).collect())
                    .collect();
                v["information_matrix"]["matrix"] = serde_json::json!(m);
            }),
            "negative diagonal entry",
        ),
        (
            "indefinite.json",
            Box::new(move |v| {
                let m: Vec<Vec<f64>> = (0..n)
                    .map(|i| {
                        (0..n)
                            .map(|j| {
                                if (i, j) == (6, 7) || (i, j) == (7, 6) {
                                    1e9
                                } else {
                                    0.0
                                }
                            })
                            .collect()
                    })
                    .collect();
                v["information_matrix"]["matrix"] = serde_json::json!(m);
            }),
            "not positive semi-definite",
        ),
        (
            "order.json",
            Box::new(|v| {
                v["information_matrix"]["params"]
                    .as_array_mut()
                    .unwrap()
                    .swap(0, 1);
            }),
            "key 'information_matrix.params'",
        ),
        (
            "px2.json",
            Box::new(|v| v["parameters"]["px2"] = (-1e6).into()),
            "key 'parameters.px2'",
        ),
    ];
    for (file, edit, expect) in cases {
        let mut v = cal.clone();
        edit(&mut v);
        std::fs::write(dir.path().join(file), v.to_string()).unwrap();
        let (code, _, stderr) = run(
            dir.path(),
            &["compensate", "pick_and_place.mod", "--calibration", file],
        );
        assert_eq!(code, 1, "{file}: {stderr}");
        assert!(
            stderr.contains(file) && stderr.contains(expect),
            "{file}: {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
    assert!(!dir.path().join("pick_and_place.compensated.mod").exists());
}

#[test]
fn in_place_twice_is_refused_and_keeps_the_original_backup() {
    let dir = calibrated();
    let p = copy_sample(dir.path(), "pick_and_place.mod");
    let original = std::fs::read(&p).unwrap();
    let (code, _, stderr) = run(
        dir.path(),
        &["compensate", "pick_and_place.mod", "--in-place"],
    );
    assert_eq!(code, 0, "{stderr}");
    let once = std::fs::read(&p).unwrap();
    let (code, _, stderr) = run(
        dir.path(),
        &["compensate", "pick_and_place.mod", "--in-place"],
    );
    assert_eq!(code, 1);
    assert!(stderr.contains("pick_and_place.mod.bak exists"), "{stderr}");
    assert_eq!(std::fs::read(&p).unwrap(), once, "not compensated twice");
    assert_eq!(
        std::fs::read(dir.path().join("pick_and_place.mod.bak")).unwrap(),
        original
    );
    // Nothing else left behind (no temporary files).
    let mut names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            "calibration.json",
            "pick_and_place.mod",
            "pick_and_place.mod.bak"
        ]
    );
}

#[test]
fn repeated_warnings_are_grouped() {
    let dir = calibrated();
    copy_sample(dir.path(), "arc_welding.mod");
    let (code, _, stderr) = run(dir.path(), &["compensate", "arc_welding.mod", "--dry-run"]);
    assert_eq!(code, 0, "{stderr}");
    let lines = stderr
        .lines()
        .filter(|l| l.contains("propagated position uncertainty at this TCP is 0"))
        .count();
    assert_eq!(lines, 5, "{stderr}");
    assert!(
        stderr.contains("more targets with \"propagated position uncertainty at this TCP is…\""),
        "{stderr}"
    );
}
