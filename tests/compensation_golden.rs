//! The speed work on compensation and the RAPID layer (issue 15) must change no compensated
//! module: every output byte equals the one the code wrote before those optimisations.
//!
//! `tests/golden/compensation_sha256.tsv` holds the SHA-256 of what `rapidfix compensate`
//! wrote (and of its `--json` summary) before the optimisations, for the samples in
//! `rapid_samples/`, every module of `../shared/rapid_corpus` (with and without a default tool)
//! and two generated modules (wrist on and off the quadrant borders). Only hashes are stored:
//! no corpus data is copied into the project. To re-create the table after a *deliberate*
//! output change: `RAPIDFIX_WRITE_GOLDEN=1 cargo test --release --test compensation_golden`
//! (with `RAPIDFIX_GOLDEN_BIN=PATH` to take the outputs of another build of `rapidfix`).

mod common;

use rapidfix::ik::Ik;
use sha2::{Digest, Sha256};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

const TABLE: &str = "tests/golden/compensation_sha256.tsv";

fn sha(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .fold(String::new(), |mut s, b| {
            let _ = write!(s, "{b:02x}");
            s
        })
}

/// The compensation benchmark's module, small: `n` inline MoveL targets on a grid, the tool
/// down and turned by `tilt_rad` (the bench's own generator).
#[path = "../benches/support/grid_module.rs"]
mod grid_module;
use grid_module::module as generated;

/// The `--json` summary with every number to 6 significant digits: the figures (errors,
/// uncertainties) are compared to that precision, the written modules byte for byte. (The
/// calibration is made by the binary under test, and its last bits may differ between builds
/// and CPUs; a figure such as a 3e-5 mm residual carries that in its 8th digit.)
fn json_rounded(stdout: &[u8]) -> String {
    fn round(v: &mut serde_json::Value) {
        match v {
            serde_json::Value::Number(n) => {
                if let Some(f) = n.as_f64().filter(|_| !n.is_i64() && !n.is_u64()) {
                    *v = serde_json::Value::String(format!("{f:.5e}"));
                }
            }
            serde_json::Value::Array(a) => a.iter_mut().for_each(round),
            serde_json::Value::Object(o) => o.values_mut().for_each(round),
            _ => {}
        }
    }
    match serde_json::from_slice::<serde_json::Value>(stdout) {
        Ok(mut v) => {
            round(&mut v);
            v.to_string()
        }
        Err(_) => String::from_utf8_lossy(stdout).into_owned(),
    }
}

/// The binary under test; `RAPIDFIX_GOLDEN_BIN` names another (the pre-optimisation build,
/// to write the table from it).
fn rapidfix() -> assert_cmd::Command {
    match std::env::var_os("RAPIDFIX_GOLDEN_BIN") {
        Some(bin) => assert_cmd::Command::new(bin),
        None => common::rapidfix(),
    }
}

/// One row: `case`, exit code, SHA-256 of the written module (`-` when none), SHA-256 of the
/// `--json` stdout.
fn compensate(dir: &Path, case: &str, input: &Path, extra: &[&str]) -> String {
    let out = dir.join("out.mod");
    let _ = std::fs::remove_file(&out);
    let mut cmd = rapidfix();
    cmd.current_dir(dir)
        .arg("compensate")
        .arg(input)
        .args([
            "--calibration",
            "calibration.json",
            "--allow-partial",
            "--json",
            // The mark holds the calibration file's SHA-256, i.e. its last bits: left out, so
            // that the written numbers (1e-6 mm, 1e-9) are what is compared.
            "--no-mark",
        ])
        .args(["--jobs", "2", "-o", "out.mod"])
        .args(extra);
    let o = cmd.output().expect("runs");
    let json = json_rounded(&o.stdout);
    let module = std::fs::read(&out).map_or_else(|_| "-".to_string(), |b| sha(&b));
    format!(
        "{case}\t{}\t{module}\t{}\n",
        o.status.code().unwrap_or(-1),
        sha(json.as_bytes())
    )
}

/// Every file under `root`, sorted, as `path\tsha` lines.
fn tree_hashes(root: &Path) -> String {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<(String, String)>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                let rel = p.strip_prefix(root).unwrap().to_string_lossy().into_owned();
                out.push((rel, sha(&std::fs::read(&p).unwrap())));
            }
        }
    }
    let mut v = Vec::new();
    walk(root, root, &mut v);
    v.sort();
    v.into_iter().map(|(p, h)| format!("{p}\t{h}\n")).collect()
}

/// The IRB 120 controller backup compensated as a whole tree with a simulated IRB 120
/// calibration: one row per file written.
fn backup_tree(dir: &Path, shared: &Path) -> String {
    let run = |args: &[&str]| common::out(rapidfix().current_dir(dir).args(args));
    let (c, _, e) = run(&[
        "simulate", "--model", "irb120", "--points", "40", "-o", "m120.csv",
    ]);
    assert_eq!(c, 0, "{e}");
    let (c, _, e) = run(&[
        "calibrate",
        "--model",
        "irb120",
        "--measurements",
        "m120.csv",
        "-o",
        "cal120.json",
    ]);
    assert_eq!(c, 0, "{e}");
    let b = shared.join("backups/irb120_topsy_BACKUP_2024-08-08");
    let (c, _, e) = run(&[
        "compensate",
        b.to_str().unwrap(),
        "--calibration",
        "cal120.json",
        "--out-dir",
        "tree",
        "--allow-partial",
        "--no-mark",
    ]);
    assert_eq!(c, 0, "{e}");
    let mut rows = String::new();
    for l in tree_hashes(&dir.join("tree")).lines() {
        let (p, h) = l.split_once('\t').unwrap();
        rows += &format!("backup irb120 {p}\t0\t{h}\t-\n");
    }
    rows
}

#[test]
fn compensated_modules_are_byte_identical_to_the_pre_optimisation_output() {
    let tmp = tempfile::tempdir().unwrap();
    let (c, _, e) = common::out(rapidfix().current_dir(tmp.path()).arg("calibrate"));
    assert_eq!(c, 0, "{e}");
    // (The calibration file itself is not pinned: calibration speed work may move its last
    // bits, within 1e-6 mm / 1e-9 rad; tests/calibration.rs holds its figures.)
    let mut rows = String::new();

    let mut samples: Vec<PathBuf> = std::fs::read_dir(common::sample(""))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    samples.sort();
    for p in &samples {
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        rows += &compensate(tmp.path(), &format!("sample {name}"), p, &[]);
    }

    let ik = Ik::from_model(&rapidfix::robots::irb140()).unwrap();
    for (label, tilt) in [("on quadrant borders", 0.0), ("off the borders", 0.3)] {
        let text = generated(400, &ik, tilt);
        let p = tmp.path().join("generated.mod");
        std::fs::write(&p, &text).unwrap();
        rows += &format!("generated input {label}\t0\t{}\t-\n", sha(text.as_bytes()));
        rows += &compensate(tmp.path(), &format!("generated {label}"), &p, &[]);
    }

    let shared = common::shared_dir();
    if let Some(shared) = &shared {
        let mut corpus: Vec<PathBuf> = std::fs::read_dir(shared.join("rapid_corpus"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| {
                let ext = p
                    .extension()
                    .map(|e| e.to_string_lossy().to_ascii_lowercase());
                matches!(ext.as_deref(), Some("mod" | "prg" | "sys"))
            })
            .collect();
        corpus.sort();
        for p in &corpus {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            rows += &compensate(tmp.path(), &format!("corpus {name}"), p, &[]);
            rows += &compensate(
                tmp.path(),
                &format!("corpus {name} --tool tool0"),
                p,
                &["--tool", "tool0"],
            );
        }
    }

    if let Some(shared) = &shared {
        rows += &backup_tree(tmp.path(), shared);
    }

    let table = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(TABLE);
    if std::env::var_os("RAPIDFIX_WRITE_GOLDEN").is_some() {
        assert!(shared.is_some(), "the table needs ../shared");
        std::fs::create_dir_all(table.parent().unwrap()).unwrap();
        std::fs::write(&table, &rows).unwrap();
        return;
    }
    let expected = std::fs::read_to_string(&table).expect("tests/golden/compensation_sha256.tsv");
    let expected: Vec<&str> = expected
        .lines()
        .filter(|l| shared.is_some() || !(l.starts_with("corpus ") || l.starts_with("backup ")))
        .collect();
    let got: Vec<&str> = rows.lines().collect();
    assert_eq!(got.len(), expected.len(), "number of cases");
    let differ: Vec<String> = got
        .iter()
        .zip(&expected)
        .filter(|(g, e)| g != e)
        .map(|(g, e)| format!("got      {g}\nexpected {e}"))
        .collect();
    assert!(
        differ.is_empty(),
        "{} of {} cases differ from the pre-optimisation output:\n{}",
        differ.len(),
        got.len(),
        differ.join("\n")
    );
    // The table covers real work: most of its modules were written with corrected numbers.
    let written = got
        .iter()
        .filter(|l| l.split('\t').nth(2) != Some("-"))
        .count();
    // (Without ../shared only the crate's samples run: 8 of their 9 cases write a module.)
    let least = if shared.is_some() { 30 } else { 8 };
    assert!(written >= least, "only {written} modules written");
}
