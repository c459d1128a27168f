//! `rapidfix compensate`: Pose Redefinition of every robtarget of a RAPID module with a
//! calibration, verified, written as a module that differs only in the corrected numbers and
//! the mark line (see `rapidfix::rapid::mark`).

use anyhow::{Result, bail};
use clap::{Args, ValueEnum};
use rapidfix::compensation::job::{JobError, ModuleRequest, Notice, Settings, compensate_module};
use rapidfix::compensation::program::{ProgramOptions, ProgramReport, Status, Summary};
use rapidfix::compensation::uncertainty::Prior;
use rapidfix::compensation::{CompensationOptions, ProgramFrame};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

/// Frame of the program's coordinates.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum FrameArg {
    /// The robot base frame as calibrated (the registration is not applied).
    Base,
    /// The calibration's world (measuring device / cell) frame.
    World,
}

/// Arguments of `rapidfix compensate`.
#[derive(Args, Debug)]
pub struct CompensateArgs {
    /// The RAPID module to correct (.mod, .prg, .sys). It is never overwritten unless
    /// --in-place is given.
    pub(crate) program: PathBuf,
    /// Calibration JSON from `rapidfix calibrate` (default: ./calibration.json). In a MultiMove
    /// backup give one per task, `--calibration T_ROB1=rob1.json --calibration T_ROB2=…` (the
    /// task name or its folder, TASK1); a task without one is reported and left alone.
    #[arg(long, value_name = "[TASK=]FILE")]
    pub(crate) calibration: Vec<rapidfix::backup::CalibrationSpec>,
    /// Output module (default: <stem>.compensated.<ext> next to the input).
    #[arg(short, long)]
    pub(crate) output: Option<PathBuf>,
    /// Further modules declaring tooldata/wobjdata (read, never rewritten).
    #[arg(long = "with", value_name = "FILE", num_args = 1..)]
    pub(crate) with: Vec<PathBuf>,
    /// Tool for targets no move instruction uses (otherwise they stay unchanged).
    #[arg(long)]
    pub(crate) tool: Option<String>,
    /// Work object for targets no move instruction uses (default wobj0).
    #[arg(long)]
    pub(crate) wobj: Option<String>,
    /// Frame of the program's coordinates.
    #[arg(long, value_enum, default_value = "base")]
    pub(crate) frame: FrameArg,
    /// Position tolerance of the residual against the calibrated model, mm (at least 1e-6).
    #[arg(long, default_value_t = 1e-3, value_parser = tol_mm)]
    pub(crate) tol_mm: f64,
    /// Orientation tolerance of the residual, rad (at least 1e-9).
    #[arg(long, default_value_t = 1e-5, value_parser = tol_rad)]
    pub(crate) tol_rad: f64,
    /// Iteration cap of Pose Redefinition (1 to 1000: it converges in about 2 iterations, and a
    /// target that has not after 1000 never will).
    #[arg(long, default_value_t = 20, value_parser = iterations)]
    pub(crate) max_iterations: usize,
    /// Write the module even if some targets fail (they stay unchanged and are listed; exit 0).
    #[arg(long)]
    pub(crate) allow_partial: bool,
    /// Verify only; write no module.
    #[arg(long)]
    pub(crate) dry_run: bool,
    /// Overwrite the input (a .bak copy is written first; refused when the .bak exists).
    #[arg(long, conflicts_with = "output")]
    pub(crate) in_place: bool,
    /// Print a machine-readable summary on stdout.
    #[arg(long)]
    pub(crate) json: bool,
    /// Write a report directory: DIR/index.html (charts, no network needed), DIR/report.json
    /// with every target's figures, and the charts' data as CSV.
    #[arg(long, value_name = "DIR")]
    pub(crate) report: Option<PathBuf>,
    /// Prior 1σ of lengths without data, for the uncertainty propagation, mm.
    #[arg(long, default_value_t = 1.0, value_parser = positive)]
    pub(crate) prior_length_mm: f64,
    /// Prior 1σ of angles without data, rad.
    #[arg(long, default_value_t = 2e-3, value_parser = positive)]
    pub(crate) prior_angle_rad: f64,
    /// Threads for the per-target work (1 to 4 × cores; default: all cores). The output does
    /// not depend on it.
    #[arg(long, value_parser = crate::common::threads)]
    pub(crate) jobs: Option<usize>,
    /// Warn when a target's propagated 1σ position uncertainty exceeds this, mm.
    #[arg(long, default_value_t = 0.25, value_parser = positive)]
    pub(crate) uncertainty_warn_mm: f64,
    /// Replace an existing RAPID module at -o (and a rapidfix report at --report); a file of
    /// another kind is never replaced.
    #[arg(long)]
    pub(crate) force: bool,
    /// Leave out the mark line (`! rapidfix … compensated …`) after the MODULE line.
    #[arg(long)]
    pub(crate) no_mark: bool,
    #[command(flatten)]
    pub(crate) placement: crate::common::PlacementArgs,
    /// With a task folder or a controller backup as PROGRAM: write the whole tree into DIR
    /// (every changed module with only its numbers changed, plus the mark; every other file byte
    /// for byte). DIR must not exist yet (or be empty); a failure leaves it as it was.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["output", "in_place"])]
    pub(crate) out_dir: Option<PathBuf>,
    /// Payload of every tool (mass kg, cog mm in tool0) instead of each tooldata's loaddata,
    /// for the gravity deflection of a calibration with joint compliance; tool0 carries none.
    #[arg(long, value_name = "KG,CX,CY,CZ", allow_hyphen_values = true, value_parser = rapidfix::compliance::Payload::parse)]
    pub payload: Option<rapidfix::compliance::Payload>,
}

/// A finite number > 0 (a usage error otherwise: exit 2, naming the flag).
fn positive(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("expected a positive number, got '{s}'")),
    }
}

/// `--tol-mm`: not below the written resolution of positions (1e-6 mm), which no target could
/// ever be verified to.
fn tol_mm(s: &str) -> Result<f64, String> {
    let v = positive(s)?;
    if v < 1e-6 {
        return Err(format!(
            "{v:e} mm is below the written resolution of positions (1e-6 mm; single precision adds about 1e-4 mm): no target could be verified to it; use at least 1e-6"
        ));
    }
    Ok(v)
}

/// `--tol-rad`: not below the written resolution of quaternions (1e-9).
fn tol_rad(s: &str) -> Result<f64, String> {
    let v = positive(s)?;
    if v < 1e-9 {
        return Err(format!(
            "{v:e} rad is below the written resolution of quaternions (1e-9): no target could be verified to it; use at least 1e-9"
        ));
    }
    Ok(v)
}

/// `--max-iterations`: a whole number from 1 to 1000.
fn iterations(s: &str) -> Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(v) if (1..=1000).contains(&v) => Ok(v),
        _ => Err(format!(
            "expected a whole number of at least 1 and at most 1000 (the limit: Pose Redefinition converges in about 2 iterations), got '{s}'"
        )),
    }
}

/// The settings of the flags for `rapidfix::compensation::job`.
pub(crate) fn settings(a: &CompensateArgs) -> Settings {
    Settings {
        frame: match a.frame {
            FrameArg::Base => ProgramFrame::Base,
            FrameArg::World => ProgramFrame::World,
        },
        options: CompensationOptions {
            tol_mm: a.tol_mm,
            tol_rad: a.tol_rad,
            max_iterations: a.max_iterations,
        },
        prior: Prior {
            length_mm: a.prior_length_mm,
            angle_rad: a.prior_angle_rad,
        },
        program: ProgramOptions {
            default_tool: a.tool.clone(),
            default_wobj: a.wobj.clone(),
            uncertainty_warn_mm: a.uncertainty_warn_mm,
            external_axes: a.placement.external_axes(),
            payload: a.payload,
            ..Default::default()
        },
        base_frame: a.placement.base_frame,
        ignore_absolute_accuracy: a.placement.ignore_absolute_accuracy,
        force_robot: a.placement.force_robot,
        mark: !a.no_mark,
    }
}

/// Prints a note or warning of a compensation run on stderr.
pub(crate) fn print_notice(n: Notice) {
    match n {
        Notice::Note(n) => eprintln!("rapidfix: note: {n}"),
        Notice::Warning(w) => eprintln!("rapidfix: warning: {w}"),
    }
}

/// A compensation error for the command: a usage error exits 2.
pub(crate) fn job_error(e: JobError) -> anyhow::Error {
    match e {
        JobError::Usage(m) => anyhow::Error::new(crate::common::UsageError(m)),
        e => anyhow::Error::new(e),
    }
}

/// The calibration files of `--calibration` (./calibration.json when none is given).
pub(crate) fn calibration_specs(
    a: &CompensateArgs,
) -> Result<Vec<rapidfix::backup::CalibrationSpec>> {
    if !a.calibration.is_empty() {
        return Ok(a.calibration.clone());
    }
    let p = PathBuf::from("calibration.json");
    if !p.exists() {
        bail!(
            "no --calibration given and no ./calibration.json: run `rapidfix calibrate --measurements meas.csv` first (or `rapidfix calibrate` for the simulated default)"
        );
    }
    Ok(vec![rapidfix::backup::CalibrationSpec {
        task: None,
        path: p,
    }])
}

/// Runs `rapidfix compensate`; returns the process exit code (0, or 3 when targets failed).
pub fn run(a: &CompensateArgs) -> Result<u8> {
    if a.program.is_dir() {
        return crate::compensate_tree::run(a);
    }
    if a.out_dir.is_some() {
        crate::common::usage!(
            "--out-dir takes a task folder or a controller backup as PROGRAM; for one module use -o"
        );
    }
    let specs = calibration_specs(a)?;
    let settings = settings(a);
    let req = ModuleRequest {
        program: &a.program,
        specs: &specs,
        with: &a.with,
        output: a.output.as_deref(),
        in_place: a.in_place,
        dry_run: a.dry_run,
        allow_partial: a.allow_partial,
        force: a.force,
        report_dir: a.report.as_deref(),
        jobs: a.jobs,
        settings: &settings,
    };
    let run = compensate_module(&req, &mut print_notice).map_err(job_error)?;
    let (report, summary, written) = (&run.report, &run.summary, &run.written);
    let failed = summary.failed > 0;
    let mut out = String::new();
    if a.json {
        let failures: Vec<Value> = report
            .targets
            .iter()
            .filter(|t| t.status == Status::Failed)
            .map(|t| json!({"target": t.label, "line": t.line, "reason": t.reason}))
            .collect();
        let doc = json!({
            "output": written.as_ref().map(|p| p.display().to_string()),
            "summary": summary,
            "failed": failures,
            "warnings": report.warnings,
        });
        outln!(out, "{}", serde_json::to_string_pretty(&doc)?);
    } else {
        print_text(
            &mut out,
            report,
            summary,
            &a.program,
            written.as_deref(),
            a.dry_run,
            a.allow_partial,
        );
    }
    crate::common::emit(&out)?;
    // The command ends here and the process with it: freeing the parsed modules and the
    // per-target report (several small allocations per target) would only cost time, 5 % of
    // the command on a 20,000-target module (callgrind).
    std::mem::forget(run);
    Ok(if failed && !a.allow_partial { 3 } else { 0 })
}

/// The gravity deflection of every compensated target (calibrations with joint compliance).
fn print_deflections(out: &mut String, report: &ProgramReport) {
    let rows: Vec<&rapidfix::compensation::program::TargetReport> = report
        .targets
        .iter()
        .filter(|t| t.deflection_mm.is_some())
        .collect();
    if rows.is_empty() {
        return;
    }
    let d: Vec<f64> = rows.iter().filter_map(|t| t.deflection_mm).collect();
    let st = rapidfix::stats::ErrorStats::from_distances(&d);
    outln!(
        out,
        "  gravity deflection with each tool's payload: mean {:.4} mm  max {:.4} mm (in the correction above)",
        st.mean_mm,
        st.max_mm
    );
    for t in rows.iter().take(50) {
        outln!(
            out,
            "    {:<24} tool {:<12} deflection {:.4} mm  {:>5.1} % of the correction",
            t.label,
            t.tool.as_deref().unwrap_or("?"),
            t.deflection_mm.unwrap_or(0.0),
            100.0 * t.deflection_share.unwrap_or(0.0)
        );
    }
    if rows.len() > 50 {
        outln!(
            out,
            "    … {} more targets (see --json or --report DIR)",
            rows.len() - 50
        );
    }
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn print_text(
    out: &mut String,
    report: &ProgramReport,
    s: &Summary,
    input: &Path,
    written: Option<&Path>,
    dry_run: bool,
    allow_partial: bool,
) {
    outln!(
        out,
        "{}: {} robtargets, {} jointtargets (joint space, left as they are)",
        input.display(),
        s.targets,
        s.jointtargets
    );
    outln!(
        out,
        "  compensated and verified: {}   unchanged: {}   failed: {}",
        s.compensated,
        s.unchanged,
        s.failed
    );
    if s.compensated > 0 {
        outln!(
            out,
            "  predicted error before:  mean {:.4} mm  max {:.4} mm  max {:.4}°",
            s.before.mean_mm,
            s.before.max_mm,
            s.before_max_deg
        );
        outln!(
            out,
            "  verified residual after: mean {:.2e} mm  max {:.2e} mm  max {:.2e}°",
            s.after.mean_mm,
            s.after.max_mm,
            s.after_max_deg
        );
        if s.uncertainty_max_mm > 0.0 {
            outln!(
                out,
                "  propagated 1σ position uncertainty at the TCP: max {:.3} mm",
                s.uncertainty_max_mm
            );
        }
        print_deflections(out, report);
    }
    for w in &report.warnings {
        eprintln!("rapidfix: warning: {w}");
    }
    // Failures first (they decide the exit code), then warnings; both capped for readability.
    let failures: Vec<&rapidfix::compensation::program::TargetReport> = report
        .targets
        .iter()
        .filter(|t| t.status == Status::Failed)
        .collect();
    for t in failures.iter().take(50) {
        eprintln!(
            "rapidfix: {}:{}:{}: {}: {}",
            report.file,
            t.line,
            t.column,
            t.label,
            t.reason.as_deref().unwrap_or("")
        );
    }
    if failures.len() > 50 {
        eprintln!(
            "rapidfix: … {} more failed targets (see --report DIR or --json)",
            failures.len() - 50
        );
    }
    // Per-target warnings, grouped by kind (the text before its first number) so that one
    // kind repeated on thousands of targets does not hide the others: 5 of each kind.
    let mut kinds: Vec<(String, Vec<String>)> = Vec::new();
    for t in &report.targets {
        for w in &t.warnings {
            let kind = w
                .split(|c: char| c.is_ascii_digit() || c == '[' || c == '(')
                .next()
                .unwrap_or("")
                .to_string();
            let line = format!("{}:{}:{}: {}: {w}", report.file, t.line, t.column, t.label);
            match kinds.iter_mut().find(|(k, _)| *k == kind) {
                Some((_, v)) => v.push(line),
                None => kinds.push((kind, vec![line])),
            }
        }
    }
    for (kind, lines) in &kinds {
        for w in lines.iter().take(5) {
            eprintln!("rapidfix: warning: {w}");
        }
        if lines.len() > 5 {
            eprintln!(
                "rapidfix: warning: … {} more targets with \"{}…\" (see --report DIR or --json)",
                lines.len() - 5,
                kind.trim_end()
            );
        }
    }
    match written {
        Some(p) => outln!(out, "wrote {}", p.display()),
        None if dry_run => outln!(out, "dry run: nothing written"),
        None if !allow_partial => outln!(
            out,
            "no module written: {} targets failed verification (--allow-partial writes the others)",
            s.failed
        ),
        None => {}
    }
}
