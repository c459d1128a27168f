//! `rapidfix compensate FOLDER --out-dir DIR`: a task folder or a controller backup compensated
//! as whole programs and written back as a whole tree.

use crate::common::UsageError;
use crate::compensate::{
    CompensateArgs, backup_verdict, calibration_specs, compensator, marked, print_text,
    program_options,
};
use anyhow::{Context, Result, bail};
use rapidfix::compensation::program::{ProgramReport, Status, Summary, compensate_program};
use rapidfix::{backup, model_file, rapid};
use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

/// Every file below `root` (no symbolic links followed), sorted.
fn files_below(root: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).with_context(|| format!("cannot list {}", d.display()))? {
            let e = e.with_context(|| format!("cannot list {}", d.display()))?;
            let t = e.file_type()?;
            if t.is_dir() {
                stack.push(e.path());
            } else if t.is_file() {
                out.push(e.path());
            } else {
                eprintln!(
                    "rapidfix: note: {} is not a regular file (a link?): not copied",
                    e.path().display()
                );
            }
        }
    }
    out.sort();
    Ok(out)
}

/// One compensated module of the tree: what is printed and written for it. The per-target
/// report keeps only the targets that are printed (failed, with warnings or a deflection) and no
/// edits, and the parsed module is dropped with its task, so that a large backup does not hold
/// the model, the report and the edits of every target until the end.
struct Done {
    path: PathBuf,
    /// `path` canonicalised (once): the key of the tree's files.
    canon: PathBuf,
    report: ProgramReport,
    summary: Summary,
    /// `--in-place`: the rewritten module when it differs from the input (computed while
    /// nothing has failed, or with --allow-partial). With --out-dir it is already in the
    /// staged tree.
    bytes: Option<Vec<u8>>,
    /// Its rewritten bytes differ from the input.
    changed: bool,
    /// Index of its calibration in the specs.
    calibration: usize,
}

/// A calibration read for the tasks that use it.
struct Loaded {
    robot: String,
    comp: rapidfix::compensation::Compensator,
    uncertainty: Option<rapidfix::compensation::uncertainty::Uncertainty>,
}

/// Checks `--out-dir DIR` before any work (absent or empty, outside the input tree) and gives
/// the folder it is made in.
fn out_dir_parent(out_dir: &Path, canon_root: &Path) -> Result<PathBuf> {
    if out_dir.exists() {
        let empty = out_dir.is_dir()
            && std::fs::read_dir(out_dir)
                .map(|mut r| r.next().is_none())
                .unwrap_or(false);
        if !empty {
            bail!(
                "--out-dir {}: exists and is not an empty folder; choose a new folder (nothing is overwritten)",
                out_dir.display()
            );
        }
    }
    let parent = out_dir
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
        .to_path_buf();
    let canon_parent = std::fs::canonicalize(&parent)
        .with_context(|| format!("--out-dir {}: its folder does not exist", out_dir.display()))?;
    if canon_parent.starts_with(canon_root) {
        crate::common::usage!(
            "--out-dir {} lies inside the input tree {}: choose a folder outside it",
            out_dir.display(),
            canon_root.display()
        );
    }
    Ok(parent)
}

/// Runs the tree mode of `rapidfix compensate` (PROGRAM is a folder).
pub fn run(a: &CompensateArgs) -> Result<u8> {
    let root = &a.program;
    if a.report.is_some() {
        crate::common::usage!(
            "--report DIR takes one module; for a folder or a backup use --json (one document for every module)"
        );
    }
    let canon_root =
        std::fs::canonicalize(root).with_context(|| format!("cannot read {}", root.display()))?;
    // Where the result goes: a new tree (--out-dir), or each changed module in place with its
    // .bak (--in-place).
    let out_dir = match (&a.out_dir, a.in_place) {
        (Some(d), _) => Some(d),
        (None, true) => None,
        (None, false) if a.dry_run => None,
        (None, false) => crate::common::usage!(
            "{} is a folder: give --out-dir DIR to write the compensated tree (the input is never rewritten), or --in-place to rewrite its modules with a .bak of each",
            root.display()
        ),
    };
    let parent = match out_dir {
        Some(d) => Some(out_dir_parent(d, &canon_root)?),
        None => None,
    };
    let (tasks, backups) = backup::tasks_of_paths(std::slice::from_ref(root))?;
    let specs = calibration_specs(a)?;
    backup::check_calibration_specs(&tasks, &specs)
        .map_err(|e| anyhow::Error::new(UsageError(e)))?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.jobs.unwrap_or(0))
        .build()
        .context("cannot start the worker threads")?;
    // --out-dir: the new tree is written under a temporary name beside DIR as its modules are
    // compensated, and renamed to DIR at the end (removed if the run fails or writes nothing).
    let staging = match (out_dir, &parent) {
        (Some(d), Some(p)) if !a.dry_run => Some(Staging::new(d, p)?),
        _ => None,
    };
    // Each calibration is read once, when a task first needs it.
    let mut loaded: Vec<Option<Loaded>> = specs.iter().map(|_| None).collect();
    // Compensate every module of every task with its calibration, the task's other modules as
    // context; a task without a calibration is left alone (its files are copied).
    let mut results: Vec<Done> = Vec::new();
    let mut failed = 0;
    let mut left_alone: Vec<String> = Vec::new();
    // Backups whose Absolute Accuracy verdict was given (once each, not per task).
    let mut aa_asked: Vec<PathBuf> = Vec::new();
    for task in &tasks {
        let b = backup::backup_of(task, &backups);
        let i = match backup::calibration_for(task, b, &specs)
            .map_err(|e| anyhow::Error::new(UsageError(e)))?
        {
            Ok(i) => i,
            Err(why) => {
                if !task.modules.is_empty() {
                    left_alone.push(format!(
                        "task {} ({} modules): {why}",
                        task.label(),
                        task.modules.len()
                    ));
                }
                continue;
            }
        };
        if loaded[i].is_none() {
            let calibration = model_file::CalibrationFile::load(&specs[i].path)?;
            let (comp, uncertainty) = compensator(a, &calibration, &specs[i].path)?;
            loaded[i] = Some(Loaded {
                robot: calibration.model.name.clone(),
                comp,
                uncertainty,
            });
        }
        let l = loaded[i].as_ref().expect("loaded above");
        let placement = match b {
            Some(b) => {
                let first = !aa_asked.contains(&b.root);
                aa_asked.push(b.root.clone());
                backup_verdict(a, b, task, &l.robot, first)?
            }
            None => backup::TaskPlacement::default(),
        };
        let opts = program_options(a, &placement);
        let paths: Vec<PathBuf> = task.modules.iter().chain(&a.with).cloned().collect();
        let mut modules = rapid::read_modules(&paths)?;
        for (p, m) in paths.iter().zip(&modules) {
            if let Some(mark) = rapid::mark::find(m.source()) {
                bail!(
                    "{}: already compensated by rapidfix {} from \"{}\"; compensating it again would correct the targets twice: compensate the original tree instead",
                    p.display(),
                    mark.version,
                    mark.original
                );
            }
        }
        rapid::task::link(&mut modules);
        // Frames are looked up in the module first, then in the task's modules in order: the
        // whole task as context finds the same as the others would, and copies nothing.
        for (k, path) in task.modules.iter().enumerate() {
            let mut report = pool.install(|| {
                compensate_program(
                    &modules[k],
                    &modules,
                    &l.comp,
                    l.uncertainty.as_ref(),
                    &opts,
                )
            });
            let summary = report.summary();
            failed += summary.failed;
            let canon = std::fs::canonicalize(path)
                .with_context(|| format!("cannot read {}", path.display()))?;
            let (mut bytes, mut changed) = (None, false);
            if !a.dry_run && (failed == 0 || a.allow_partial) {
                let b = marked(a, &specs[i].path, path, &modules[k], &report)?;
                if b != modules[k].source() {
                    match &staging {
                        Some(st) => st.put(&canon_root, &canon, &b)?,
                        None => bytes = Some(b),
                    }
                    changed = true;
                }
            }
            report.edits = Vec::new();
            report.targets.retain(|t| {
                t.status == Status::Failed || !t.warnings.is_empty() || t.deflection_mm.is_some()
            });
            results.push(Done {
                path: path.clone(),
                canon,
                report,
                summary,
                bytes,
                changed,
                calibration: i,
            });
        }
        drop(modules);
    }
    if results.is_empty() {
        bail!(
            "{}: no task was compensated:\n  {}",
            root.display(),
            left_alone.join("\n  ")
        );
    }
    let write = !a.dry_run && (failed == 0 || a.allow_partial);
    if write {
        match (staging, out_dir) {
            (Some(st), Some(out_dir)) => {
                let changed: HashSet<PathBuf> = results
                    .iter()
                    .filter(|d| d.changed)
                    .map(|d| d.canon.clone())
                    .collect();
                st.finish(&canon_root, out_dir, &changed)?
            }
            _ => {
                let mut in_place: HashMap<PathBuf, Vec<u8>> = HashMap::new();
                for d in &mut results {
                    if let Some(bytes) = d.bytes.take() {
                        in_place.insert(d.canon.clone(), bytes);
                    }
                }
                write_in_place(&in_place)?;
            }
        }
    }
    if a.json {
        let modules: Vec<serde_json::Value> = results
            .iter()
            .map(|Done { path, report, summary, changed, calibration: i, .. }| {
                let failed: Vec<serde_json::Value> = report
                    .targets
                    .iter()
                    .filter(|t| t.status == Status::Failed)
                    .map(|t| {
                        serde_json::json!({
                            "target": t.label, "line": t.line, "column": t.column, "reason": t.reason
                        })
                    })
                    .collect();
                serde_json::json!({
                    "module": path.display().to_string(),
                    "calibration": specs[*i].path.display().to_string(),
                    "changed": write && *changed,
                    "summary": summary,
                    "failed": failed,
                    "warnings": report.warnings,
                })
            })
            .collect();
        let doc = serde_json::json!({
            "program": root.display().to_string(),
            "written": write,
            "out_dir": out_dir.map(|d| d.display().to_string()),
            "in_place": a.in_place,
            "failed": failed,
            "modules": modules,
            "left_alone": left_alone,
        });
        crate::common::emit(&(serde_json::to_string_pretty(&doc)? + "\n"))?;
        return Ok(if failed > 0 && !a.allow_partial { 3 } else { 0 });
    }
    let mut out = String::new();
    for Done {
        path,
        canon,
        report,
        summary,
        changed,
        ..
    } in &results
    {
        let dest = write.then(|| match out_dir {
            Some(out_dir) => out_dir.join(canon.strip_prefix(&canon_root).unwrap_or(Path::new(""))),
            None => path.clone(),
        });
        let dest = dest.filter(|_| out_dir.is_some() || *changed);
        // (Whether the tree is written is said once, below.)
        print_text(
            &mut out,
            report,
            summary,
            path,
            dest.as_deref(),
            a.dry_run,
            true,
        );
    }
    for l in &left_alone {
        out.push_str(&format!("{l}\n"));
    }
    if !write && !a.dry_run {
        out.push_str(&format!(
            "no tree written: {failed} targets failed verification (--allow-partial writes the others unchanged)\n"
        ));
    }
    if write {
        match out_dir {
            Some(d) => out.push_str(&format!(
                "wrote the tree {} ({} modules changed)\n",
                d.display(),
                results.iter().filter(|d| d.changed).count()
            )),
            None => out.push_str(&format!(
                "rewrote {} modules in place, each original kept as MODULE.bak\n",
                results.iter().filter(|d| d.changed).count()
            )),
        }
    }
    crate::common::emit(&out)?;
    Ok(if failed > 0 && !a.allow_partial { 3 } else { 0 })
}

/// The new tree of `--out-dir DIR`, staged beside DIR under a temporary name: each changed
/// module is written there as soon as it is made, so a large backup's rewritten modules are
/// not all held in memory; [`Staging::finish`] copies every other file byte for byte and
/// renames the folder to DIR. Dropped unfinished (an error, failed targets without
/// --allow-partial) it removes itself: DIR stays absent or as it was. What a killed run
/// (kill -9) left is removed when the next run starts.
struct Staging {
    tmp: PathBuf,
    finished: bool,
}

impl Staging {
    fn new(out_dir: &Path, parent: &Path) -> Result<Staging> {
        for p in rapidfix::output_guard::remove_stale_temporaries(out_dir) {
            eprintln!(
                "rapidfix: removed {} (left by a run that was killed)",
                p.display()
            );
        }
        let name = out_dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "out".into());
        let tmp = parent.join(format!(".{name}.rapidfix-tmp-{}", std::process::id()));
        std::fs::create_dir_all(&tmp)
            .with_context(|| format!("cannot create {}", tmp.display()))?;
        Ok(Staging {
            tmp,
            finished: false,
        })
    }

    /// Writes the new bytes of `file` (canonical, below `canon_root`).
    fn put(&self, canon_root: &Path, file: &Path, bytes: &[u8]) -> Result<()> {
        let rel = file.strip_prefix(canon_root).expect("below the root");
        let dest = self.tmp.join(rel);
        if let Some(d) = dest.parent() {
            std::fs::create_dir_all(d).with_context(|| format!("cannot create {}", d.display()))?;
        }
        std::fs::write(&dest, bytes).with_context(|| format!("cannot write {}", dest.display()))
    }

    /// Copies every file of the input tree not in `changed` and renames the tree to `out_dir`.
    fn finish(
        mut self,
        canon_root: &Path,
        out_dir: &Path,
        changed: &HashSet<PathBuf>,
    ) -> Result<()> {
        for f in files_below(canon_root)? {
            if changed.contains(&f) {
                continue;
            }
            let rel = f.strip_prefix(canon_root).expect("below the root");
            let dest = self.tmp.join(rel);
            if let Some(d) = dest.parent() {
                std::fs::create_dir_all(d)
                    .with_context(|| format!("cannot create {}", d.display()))?;
            }
            std::fs::copy(&f, &dest).with_context(|| format!("cannot write {}", dest.display()))?;
        }
        if out_dir.exists() {
            std::fs::remove_dir(out_dir)
                .with_context(|| format!("cannot replace {}", out_dir.display()))?;
        }
        std::fs::rename(&self.tmp, out_dir)
            .with_context(|| format!("cannot write {}", out_dir.display()))?;
        self.finished = true;
        Ok(())
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.finished {
            let _ = std::fs::remove_dir_all(&self.tmp);
        }
    }
}

/// `--in-place` on a folder: every changed module replaced, its original kept as `NAME.bak`
/// (refused before anything is written when a `.bak` exists: a second run would correct twice).
/// All `.bak` files and modules are written as one (`fsutil::write_all_atomic`), the `.bak`
/// files first.
fn write_in_place(changed: &HashMap<PathBuf, Vec<u8>>) -> Result<()> {
    let mut paths: Vec<&PathBuf> = changed.keys().collect();
    paths.sort();
    let baks: Vec<PathBuf> = paths
        .iter()
        .map(|p| PathBuf::from(format!("{}.bak", p.display())))
        .collect();
    if let Some(b) = baks.iter().find(|b| b.exists()) {
        bail!(
            "--in-place: {} exists (from an earlier --in-place run?); compensating a compensated module corrects it twice. Restore the originals from the .bak files, or remove them if the modules are the originals; nothing was written",
            b.display()
        );
    }
    let originals: Vec<Vec<u8>> = paths
        .iter()
        .map(|p| std::fs::read(p).with_context(|| format!("cannot read {}", p.display())))
        .collect::<Result<_>>()?;
    let mut files: Vec<(&Path, &[u8])> = Vec::new();
    for (b, o) in baks.iter().zip(&originals) {
        files.push((b, o));
    }
    for p in &paths {
        files.push((p, &changed[*p]));
    }
    rapidfix::fsutil::write_all_atomic(&files).context("--in-place: cannot write the modules")
}
