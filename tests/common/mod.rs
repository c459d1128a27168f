//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

/// Locates the read-only `shared/` folder beside the checkout: `RAPIDFIX_SHARED`, else
/// `../shared` relative to the crate. `None` (after saying so) when neither exists; under
/// `CI=true` a missing shared/ is a failure.
pub fn shared_dir() -> Option<PathBuf> {
    let candidates = [
        std::env::var_os("RAPIDFIX_SHARED").map(PathBuf::from),
        Some(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared")),
    ];
    for c in candidates.into_iter().flatten() {
        if c.join("SPEC.md").is_file() {
            return Some(c);
        }
    }
    if std::env::var("CI").map(|v| v == "true").unwrap_or(false) {
        panic!("CI=true but shared/ was not found (set RAPIDFIX_SHARED or place it at ../shared)");
    }
    eprintln!("skipping: shared/ not found (set RAPIDFIX_SHARED or place it at ../shared)");
    None
}

/// A file in the crate's own `rapid_samples/`.
pub fn sample(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("rapid_samples")
        .join(name)
}

/// The `rapidfix` binary of this build, as a command to run.
pub fn rapidfix() -> assert_cmd::Command {
    assert_cmd::cargo::cargo_bin_cmd!("rapidfix")
}

/// Runs a command: exit code (-1 when killed by a signal), stdout, stderr.
pub fn out(cmd: &mut assert_cmd::Command) -> (i32, String, String) {
    let o = cmd.output().expect("runs");
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// Every file below `root`, relative, sorted, with its bytes: for comparing whole trees.
pub fn tree(root: &std::path::Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((
                    p.strip_prefix(root).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
    }
    out.sort();
    out
}

/// The relative paths whose bytes differ between two [`tree`]s of the same files (asserting
/// that they hold the same paths).
pub fn changed_files(before: &[(PathBuf, Vec<u8>)], after: &[(PathBuf, Vec<u8>)]) -> Vec<String> {
    assert_eq!(
        before.iter().map(|x| &x.0).collect::<Vec<_>>(),
        after.iter().map(|x| &x.0).collect::<Vec<_>>(),
        "the same files"
    );
    before
        .iter()
        .zip(after)
        .filter(|(x, y)| x.1 != y.1)
        .map(|(x, _)| x.0.display().to_string())
        .collect()
}
