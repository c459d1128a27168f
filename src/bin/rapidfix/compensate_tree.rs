//! `rapidfix compensate FOLDER --out-dir DIR`: a task folder or a controller backup compensated
//! as whole programs and written back as a whole tree (`rapidfix::compensation::job`); this
//! file prints what it did.

use crate::compensate::{CompensateArgs, calibration_specs, job_error, print_text, settings};
use anyhow::Result;
use rapidfix::compensation::job::{TreeModule, TreeOutput, TreeRequest, compensate_tree};
use rapidfix::compensation::program::Status;

/// Runs the tree mode of `rapidfix compensate` (PROGRAM is a folder).
pub fn run(a: &CompensateArgs) -> Result<u8> {
    let root = &a.program;
    if a.report.is_some() {
        crate::common::usage!(
            "--report DIR takes one module; for a folder or a backup use --json (one document for every module)"
        );
    }
    // Where the result goes: a new tree (--out-dir), or each changed module in place with its
    // .bak (--in-place).
    let output = match (&a.out_dir, a.in_place) {
        (Some(d), _) => TreeOutput::OutDir(d.clone()),
        (None, true) => TreeOutput::InPlace,
        (None, false) if a.dry_run => TreeOutput::Nowhere,
        (None, false) => crate::common::usage!(
            "{} is a folder: give --out-dir DIR to write the compensated tree (the input is never rewritten), or --in-place to rewrite its modules with a .bak of each",
            root.display()
        ),
    };
    let specs = calibration_specs(a)?;
    let settings = settings(a);
    let req = TreeRequest {
        root,
        specs: &specs,
        with: &a.with,
        output: output.clone(),
        dry_run: a.dry_run,
        allow_partial: a.allow_partial,
        jobs: a.jobs,
        settings: &settings,
    };
    let run = compensate_tree(&req, &mut crate::compensate::print_notice).map_err(job_error)?;
    let (write, failed) = (run.written, run.failed);
    let out_dir = match &output {
        TreeOutput::OutDir(d) => Some(d),
        _ => None,
    };
    let results = &run.modules;
    if a.json {
        let modules: Vec<serde_json::Value> = results
            .iter()
            .map(|TreeModule { path, report, summary, changed, calibration: i, .. }| {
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
            "left_alone": run.left_alone,
        });
        crate::common::emit(&(serde_json::to_string_pretty(&doc)? + "\n"))?;
        return Ok(if failed > 0 && !a.allow_partial { 3 } else { 0 });
    }
    let mut out = String::new();
    for m in results {
        // (Whether the tree is written is said once, below.)
        print_text(
            &mut out,
            &m.report,
            &m.summary,
            &m.path,
            run.destination(m, &output).as_deref(),
            a.dry_run,
            true,
        );
    }
    for l in &run.left_alone {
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
