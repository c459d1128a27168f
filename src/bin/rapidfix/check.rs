//! `rapidfix check`: the pre-deployment verdict on RAPID modules (see `rapidfix::check`).

use crate::common::{emit, load_model};
use crate::compensate::{job_error, print_notice};
use anyhow::{Context, Result};
use clap::{ArgGroup, Args};
use rapidfix::check::{
    CheckOptions, CheckReport, CheckRequest, CheckSummary, ModuleCheck, check_tree,
};
use rapidfix::compensation::job::JobError;
use rapidfix::ik::SingularityThresholds;
use std::fmt::Write as _;
use std::path::PathBuf;

/// Arguments of `rapidfix check`.
#[derive(Args, Debug)]
#[command(group(ArgGroup::new("robot_source").required(true).args(["robot", "model", "calibration"])))]
pub struct CheckArgs {
    /// RAPID modules of one task (each is checked, the others and --with lending their data
    /// and moves), task folders (PROGMOD/, SYSMOD/) or controller backups (each task).
    #[arg(required = true, value_name = "PATH")]
    programs: Vec<PathBuf>,
    /// Check against this preset's nominal robot (`rapidfix model list`).
    #[arg(long)]
    robot: Option<String>,
    /// Check against the nominal robot of a model file.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Check against a calibration: the nominal robot for the controller, and the predicted
    /// error of every target before compensation. In a MultiMove backup one per task,
    /// `--calibration T_ROB1=FILE` (as `compensate` takes them).
    #[arg(long, value_name = "[TASK=]FILE")]
    calibration: Vec<rapidfix::backup::CalibrationSpec>,
    /// Further modules declaring tooldata/wobjdata (read, not checked).
    #[arg(long = "with", value_name = "FILE", num_args = 1..)]
    with: Vec<PathBuf>,
    /// One JSON object per target (JSON lines), then one summary object.
    #[arg(long)]
    json: bool,
    /// Confdata that does not fit is a failure (exit 3), not a warning.
    #[arg(long)]
    strict: bool,
    /// Fail targets closer to a singularity than `WRIST_DEG,SHOULDER_MM,ELBOW_DEG` (|q5|;
    /// wrist centre to the axis-1 line; elbow from stretched or folded). Default: the
    /// thresholds `compensate` warns at.
    #[arg(long, value_parser = singularity_margin, default_value = "1,10,1")]
    singularity_margin: SingularityThresholds,
    #[command(flatten)]
    placement: crate::common::PlacementArgs,
    /// Tool for targets no move instruction uses (otherwise they are only listed).
    #[arg(long)]
    tool: Option<String>,
    /// Work object for such targets (default wobj0).
    #[arg(long)]
    wobj: Option<String>,
}

/// `--singularity-margin WRIST_DEG,SHOULDER_MM,ELBOW_DEG`.
fn singularity_margin(s: &str) -> Result<SingularityThresholds, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("expected WRIST_DEG,SHOULDER_MM,ELBOW_DEG, got '{s}'"))?;
    if v.len() != 3 || v.iter().any(|x| !x.is_finite() || *x < 0.0) {
        return Err(format!(
            "expected three numbers >= 0: WRIST_DEG,SHOULDER_MM,ELBOW_DEG, got '{s}'"
        ));
    }
    if v[0] >= 90.0 || v[2] >= 90.0 {
        return Err(format!(
            "wrist and elbow margins are angles below 90 deg, got '{s}'"
        ));
    }
    Ok(SingularityThresholds {
        wrist_rad: v[0].to_radians(),
        shoulder_mm: v[1],
        elbow_rad: v[2].to_radians(),
    })
}

/// Runs `rapidfix check`; exit 3 when a target fails.
pub fn run(a: &CheckArgs) -> Result<u8> {
    // One nominal robot for every task (--robot, --model), or each task's calibration.
    let nominal = if let Some(name) = &a.robot {
        Some(load_model(name).context("--robot")?)
    } else if let Some(path) = &a.model {
        Some(load_model(&path.display().to_string())?)
    } else {
        None
    };
    let req = CheckRequest {
        paths: &a.programs,
        with: &a.with,
        nominal: nominal.as_ref(),
        calibrations: &a.calibration,
        options: CheckOptions {
            strict: a.strict,
            singularity: a.singularity_margin,
            external_axes: a.placement.external_axes(),
            base_frame: a
                .placement
                .base_frame
                .unwrap_or_else(rapidfix::kinematics::Pose::identity),
            default_tool: a.tool.clone(),
            default_wobj: a.wobj.clone(),
            moving_base: None,
        },
        base_frame_given: a.placement.base_frame.is_some(),
        ignore_absolute_accuracy: a.placement.ignore_absolute_accuracy,
        force_robot: a.placement.force_robot,
    };
    // Printed module by module: a large backup's verdicts are not all held until the end
    // (the summary line comes last).
    let mut print = |m: ModuleCheck| -> Result<(), JobError> {
        let mut text = String::new();
        let written = if a.json {
            json_lines(&mut text, m.report)
        } else {
            module_table(&mut text, m.report, &m.summary, m.robot, m.calibrated);
            Ok(())
        };
        written
            .and_then(|()| emit(&text))
            .map_err(|e| JobError::Failed {
                what: "cannot print the verdicts".into(),
                source: e.into(),
            })
    };
    let run = check_tree(&req, &mut print_notice, &mut print).map_err(job_error)?;
    let total = run.total;
    let text = if a.json {
        let summary = serde_json::json!({"summary": total, "robot": run.robots.join(", "), "units": "mm, degrees"});
        serde_json::to_string(&summary)? + "\n"
    } else {
        summary_line(&total)
    };
    emit(&text)?;
    for f in &run.backup_failures {
        eprintln!("rapidfix: {f}");
    }
    Ok(if total.failed > 0 || !run.backup_failures.is_empty() {
        3
    } else {
        0
    })
}

/// One JSON object per target of `r`, one per line.
fn json_lines(out: &mut String, r: &CheckReport) -> Result<()> {
    for t in &r.targets {
        out.push_str(&serde_json::to_string(t)?);
        out.push('\n');
    }
    Ok(())
}

/// The table of one module, its failures and warnings.
fn module_table(
    out: &mut String,
    r: &CheckReport,
    s: &CheckSummary,
    robot: &str,
    calibrated: bool,
) {
    let _ = writeln!(
        out,
        "{}: {} robtargets on {robot}: {} fail, {} with warnings, {} confdata misfits",
        r.file, s.targets, s.failed, s.warned, s.confdata_misfits
    );
    let _ = writeln!(
        out,
        "  {:>9}  {:<18} {:<18} {:>5} {:>7} {:>13} {:>8} {:>9} {:>8}{}  verdict",
        "line:col",
        "target",
        "tool/wobj",
        "reach",
        "conf",
        "limit margin",
        "|q5|",
        "shoulder",
        "elbow",
        if calibrated { "  error before" } else { "" }
    );
    for t in &r.targets {
        let tw = match (&t.tool, &t.wobj) {
            (Some(tl), Some(w)) => format!("{tl}/{w}"),
            (Some(tl), None) => tl.clone(),
            _ => "-".into(),
        };
        let reach = match t.reachable {
            Some(true) => "yes",
            Some(false) => "NO",
            None => "-",
        };
        let conf = match t.confdata_fits {
            Some(true) => "fits".to_string(),
            Some(false) => "MISFIT".to_string(),
            None => "-".to_string(),
        };
        let margin = t
            .limit_margin_deg
            .map(|m| format!("{:.2}°", m.iter().fold(f64::INFINITY, |a, b| a.min(*b))))
            .unwrap_or_else(|| "-".into());
        let (q5, sh, el) = t
            .singularity
            .map(|s| {
                (
                    format!("{:.2}°", s.wrist_deg),
                    format!("{:.0} mm", s.shoulder_mm),
                    format!("{:.2}°", s.elbow_deg),
                )
            })
            .unwrap_or_else(|| ("-".into(), "-".into(), "-".into()));
        let before = if calibrated {
            t.predicted_error_mm
                .map(|e| format!("  {e:>8.3} mm"))
                .unwrap_or_else(|| format!("  {:>11}", "-"))
        } else {
            String::new()
        };
        let verdict = if !t.failures.is_empty() {
            "FAIL"
        } else if !t.warnings.is_empty() {
            "warn"
        } else {
            "ok"
        };
        let _ = writeln!(
            out,
            "  {:>9}  {:<18} {:<18} {:>5} {:>7} {:>13} {:>8} {:>9} {:>8}{before}  {verdict}",
            format!("{}:{}", t.line, t.column),
            truncate(&t.label, 18),
            truncate(&tw, 18),
            reach,
            conf,
            margin,
            q5,
            sh,
            el
        );
    }
    for t in &r.targets {
        for f in &t.failures {
            let _ = writeln!(
                out,
                "{}:{}:{}: {}: fails: {f}",
                r.file, t.line, t.column, t.label
            );
        }
        for w in &t.warnings {
            let _ = writeln!(
                out,
                "{}:{}:{}: {}: warning: {w}",
                r.file, t.line, t.column, t.label
            );
        }
    }
    out.push('\n');
}

/// The last line of the table: the counts over every module.
fn summary_line(total: &CheckSummary) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "summary: {} robtargets, {} fail, {} with warnings only, {} confdata misfits{}",
        total.targets,
        total.failed,
        total.warned,
        total.confdata_misfits,
        if total.failed > 0 {
            " — not ready to deploy (exit 3)"
        } else {
            " — every target runs"
        }
    );
    out
}

fn truncate(s: &str, n: usize) -> String {
    if s.chars().count() <= n {
        s.to_string()
    } else {
        let mut t: String = s.chars().take(n - 1).collect();
        t.push('…');
        t
    }
}
