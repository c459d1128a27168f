//! The report directory of a program compensation (`rapidfix compensate --report DIR`):
//! per-target predicted error before and verified residual after, a histogram, the worst
//! targets, failures and warnings, as charts and CSV next to `report.json`.
//!
//! | file | content |
//! |---|---|
//! | `targets.csv` | every robtarget literal with status, errors, iterations, uncertainty |
//! | `target_errors.csv` | the plotted per-target numbers (compensated targets) |
//! | `error_histogram.csv` | histogram of the predicted errors before compensation |
//! | `worst_targets.csv`, `failed_targets.csv`, `summary.csv` | the tables of the page |
//! | `report.json` | the machine-readable report (summary, warnings, every target) |

use super::charts::{Chart, Legend, Series, Style, histogram_table};
use super::html::{Block, Report, Section, Table};
use crate::compensation::program::{ProgramReport, Status};

/// Names shown in the report.
#[derive(Debug, Clone, Copy)]
pub struct CompensationInput<'a> {
    /// The compensation result.
    pub report: &'a ProgramReport,
    /// The input module's path.
    pub program: &'a str,
    /// The calibration file's path.
    pub calibration: &'a str,
    /// The written module, if one was written.
    pub output: Option<&'a str>,
    /// The `report.json` document, written as it is.
    pub report_json: &'a [u8],
}

fn status(s: Status) -> &'static str {
    match s {
        Status::Compensated => "compensated",
        Status::Unchanged => "unchanged",
        Status::Failed => "failed",
    }
}

/// Builds the report of a compensation.
pub fn compensation_report(inp: &CompensationInput<'_>) -> Report {
    let r = inp.report;
    let s = r.summary();
    let mut all = Table::new(&[
        "index",
        "label",
        "line",
        "column",
        "tool",
        "wobj",
        "status",
        "before_mm",
        "before_deg",
        "after_mm",
        "after_deg",
        "iterations",
        "uncertainty_mm",
        "conf_changed",
        "reason",
        "warnings",
    ]);
    for (i, t) in r.targets.iter().enumerate() {
        all.push(vec![
            (i + 1).into(),
            t.label.as_str().into(),
            t.line.into(),
            t.column.into(),
            t.tool.as_deref().map(str::to_string).into(),
            t.wobj.as_deref().map(str::to_string).into(),
            status(t.status).into(),
            t.before_mm.into(),
            t.before_deg.into(),
            t.after_mm.into(),
            t.after_deg.into(),
            t.iterations.into(),
            t.uncertainty_mm.into(),
            if t.conf_changed { "yes" } else { "no" }.into(),
            t.reason.clone().into(),
            t.warnings.join("; ").into(),
        ]);
    }
    let comp: Vec<(usize, &crate::compensation::program::TargetReport)> = r
        .targets
        .iter()
        .enumerate()
        .filter(|(_, t)| t.status == Status::Compensated)
        .collect();
    let mut per = Table::new(&["index", "label", "before_mm", "after_um", "before_deg"]);
    for (i, t) in &comp {
        per.push(vec![
            (i + 1).into(),
            t.label.as_str().into(),
            t.before_mm.into(),
            t.after_mm.map(|v| v * 1e3).into(),
            t.before_deg.into(),
        ]);
    }
    let x = if comp.len() <= 30 { "label" } else { "index" };
    let x_label = if comp.len() <= 30 {
        "target"
    } else {
        "target (index in targets.csv)"
    };
    let before_chart = if comp.len() <= 80 {
        Chart::bars(
            "Predicted position error of each target before compensation",
            x,
            x_label,
            "predicted error on the real robot (mm)",
            vec![Series::new("before_mm", "before compensation")],
        )
    } else {
        Chart::lines(
            "Predicted position error of each target before compensation",
            "index",
            x_label,
            "predicted error on the real robot (mm)",
            vec![Series::new("before_mm", "before compensation").style(Style::Points)],
        )
    };
    let after_chart = Chart::lines(
        "Verified residual of each written target (calibrated model)",
        "index",
        "target (index in targets.csv)",
        "residual after compensation (µm, log scale)",
        vec![Series::new("after_um", "residual after").style(Style::Points)],
    )
    .log_y()
    .legend(Legend::UpperRight);
    let before: Vec<f64> = comp.iter().filter_map(|(_, t)| t.before_mm).collect();
    let (hist, w) = histogram_table("lo_mm", "hi_mm", &[("count_before", &before)], 16);

    let mut summary = Table::new(&["quantity", "value", "unit"]);
    for (q, v, u) in [
        ("robtargets", s.targets as f64, ""),
        ("compensated and verified", s.compensated as f64, ""),
        ("unchanged", s.unchanged as f64, ""),
        ("failed", s.failed as f64, ""),
        (
            "jointtargets (joint space, left as they are)",
            s.jointtargets as f64,
            "",
        ),
        ("predicted error before: mean", s.before.mean_mm, "mm"),
        ("predicted error before: max", s.before.max_mm, "mm"),
        ("orientation error before: max", s.before_max_deg, "deg"),
        ("verified residual after: mean", s.after.mean_mm, "mm"),
        ("verified residual after: max", s.after.max_mm, "mm"),
        ("orientation residual after: max", s.after_max_deg, "deg"),
        (
            "propagated 1σ position uncertainty: max",
            s.uncertainty_max_mm,
            "mm",
        ),
    ] {
        summary.push(vec![q.into(), v.into(), u.into()]);
    }

    let mut worst: Vec<&(usize, &crate::compensation::program::TargetReport)> =
        comp.iter().collect();
    worst.sort_by(|a, b| {
        b.1.before_mm
            .unwrap_or(0.0)
            .total_cmp(&a.1.before_mm.unwrap_or(0.0))
            .then(a.0.cmp(&b.0))
    });
    let mut wt = Table::new(&[
        "index",
        "label",
        "line",
        "before_mm",
        "before_deg",
        "after_mm",
        "uncertainty_mm",
        "limit_margin_deg",
    ]);
    for (i, t) in worst.iter().take(10) {
        wt.push(vec![
            (i + 1).into(),
            t.label.as_str().into(),
            t.line.into(),
            t.before_mm.into(),
            t.before_deg.into(),
            t.after_mm.into(),
            t.uncertainty_mm.into(),
            t.limit_margin_deg.into(),
        ]);
    }
    let mut ft = Table::new(&["index", "label", "line", "column", "reason"]);
    for (i, t) in r
        .targets
        .iter()
        .enumerate()
        .filter(|(_, t)| t.status == Status::Failed)
    {
        ft.push(vec![
            (i + 1).into(),
            t.label.as_str().into(),
            t.line.into(),
            t.column.into(),
            t.reason.clone().into(),
        ]);
    }
    let mut warnings: Vec<String> = r.warnings.clone();
    warnings.extend(r.targets.iter().flat_map(|t| {
        t.warnings
            .iter()
            .map(move |w| format!("{}:{}:{}: {}: {w}", r.file, t.line, t.column, t.label))
    }));
    let n_warn = warnings.len();
    warnings.truncate(200);
    if n_warn > 200 {
        warnings.push(format!("… {} more (see targets.csv)", n_warn - 200));
    }

    let mut blocks = vec![
        Block::Para(format!(
            "{} compensated with {}: {} robtargets, {} compensated and verified, {} unchanged, {} failed. {}",
            inp.program,
            inp.calibration,
            s.targets,
            s.compensated,
            s.unchanged,
            s.failed,
            match inp.output {
                Some(o) => format!("Written: {o}."),
                None => "No module was written.".into(),
            }
        )),
        Block::Table {
            caption: "Summary".into(),
            table: summary,
            file: "summary.csv".into(),
        },
    ];
    if !ft.rows.is_empty() {
        blocks.push(Block::Table {
            caption: "Failed targets (left unchanged; the run fails unless --allow-partial)".into(),
            table: ft,
            file: "failed_targets.csv".into(),
        });
    }
    let mut sections = vec![Section {
        heading: "Summary".into(),
        blocks,
    }];
    if !comp.is_empty() {
        sections.push(Section {
            heading: "Per-target errors".into(),
            blocks: vec![
                Block::Figure {
                    chart: before_chart,
                    data: per.clone(),
                    file: "target_errors.csv".into(),
                    caption: "Where the real robot (as calibrated) would put each target's TCP if the program ran unchanged: distance from the intended position.".into(),
                },
                Block::Figure {
                    chart: after_chart,
                    data: per,
                    file: "target_errors.csv".into(),
                    caption: "Written numbers (rounded to the controller's single precision) through the nominal IK and the calibrated forward model: distance from the intended position, in µm.".into(),
                },
                Block::Figure {
                    chart: Chart::histogram(
                        "Histogram of the predicted errors before compensation",
                        "lo_mm",
                        "hi_mm",
                        "predicted error on the real robot (mm)",
                        vec![Series::new("count_before", "compensated targets")],
                    ),
                    data: hist,
                    file: "error_histogram.csv".into(),
                    caption: format!("Bins of {w} mm."),
                },
                Block::Table {
                    caption: "Worst targets (largest predicted error before compensation)".into(),
                    table: wt,
                    file: "worst_targets.csv".into(),
                },
            ],
        });
    }
    sections.push(Section {
        heading: "All targets and warnings".into(),
        blocks: vec![
            Block::Para(format!(
                "Every robtarget literal is in targets.csv ({} rows); report.json has the same data for programs.",
                r.targets.len()
            )),
            if warnings.is_empty() {
                Block::Para("No warnings.".into())
            } else {
                Block::List(warnings)
            },
        ],
    });
    Report {
        title: format!("rapidfix compensation report — {}", r.file),
        intro: vec![
            "Pose Redefinition of every robtarget (SPEC §6). Lengths in mm (residuals in µm where stated), angles in degrees; every chart's numbers are in the CSV file named under it.".into(),
        ],
        sections,
        files: vec![
            ("targets.csv".into(), all.csv().into_bytes()),
            ("report.json".into(), inp.report_json.to_vec()),
        ],
    }
}
