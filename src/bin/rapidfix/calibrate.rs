//! `rapidfix calibrate`: identification of the kinematic parameters, with the identifiability
//! analysis, a held-out accuracy figure and the calibration JSON of SPEC §9.

use crate::common::{emit, load_model, parse_numbers};
use crate::import::{ImportArgs, read_pose_file};
use anyhow::{Context, Result};
use clap::Args;
use rapidfix::calibration::job::{
    self, ComplianceRequest, ComplianceStage, DataSource, Notice, Request,
};
use rapidfix::calibration::{CalibrationOptions, CalibrationRun, fold_into_base};
use rapidfix::report;
use rapidfix::simulation;

use rapidfix::output_guard::{Kind as OutputKind, OutputGuard};
use serde_json::json;
use std::io::IsTerminal;
use std::path::PathBuf;

/// Arguments of `rapidfix calibrate`.
#[derive(Args, Debug)]
pub struct CalibrateArgs {
    /// Measurement file (CSV: q1..q6 in degrees, x,y,z in mm in the device frame). Without it,
    /// the embedded default runs: the simulated IRB 140 of SPEC §5, 30 poses.
    #[arg(long)]
    measurements: Option<PathBuf>,
    /// Robot model: a preset (`rapidfix model list`; ABB's spelling `IRB 1200-5/0.9` works too)
    /// or a model/calibration JSON file (`rapidfix model show NAME` prints one to start from).
    #[arg(long, default_value = "irb140")]
    model: String,
    /// How to read the measurement export (delimiter, columns, units …).
    #[command(flatten)]
    import: ImportArgs,
    /// Nominal flange → measured frame as a 4x4 transform file (mm): the pose of the measured
    /// frame (reflector, 6-DoF probe) in the flange frame. Sets the tool translation and
    /// orientation start values.
    #[arg(long, value_name = "FILE")]
    tool_pose: Option<PathBuf>,
    /// The --tool-pose file holds the inverse: the flange's pose in the measured frame.
    #[arg(long, requires = "tool_pose")]
    tool_pose_inverse: bool,
    /// Start the tool translation from a fit together with the registration (for data whose
    /// measuring tool is not known) instead of the model's nominal tool.
    #[arg(long)]
    fit_tool_start: bool,
    /// Full-pose data: weight of the orientation rows, mm per rad.
    #[arg(long, default_value_t = 1000.0)]
    mm_per_rad: f64,
    /// Weight rows by the data's standard deviations (sx,sy,sz and srx,sry,srz) instead.
    #[arg(long)]
    weight_by_std: bool,
    /// Hold out this fraction of the poses (random, --holdout-seed) and report the accuracy on
    /// them before (registration only, and base + tool) and after calibration.
    #[arg(long, value_name = "FRACTION")]
    holdout: Option<f64>,
    /// Seed of the --holdout split.
    #[arg(long, default_value_t = 1)]
    holdout_seed: u64,
    /// Validation measurement file (same import options): accuracy on it before and after.
    #[arg(long, value_name = "FILE", conflicts_with = "holdout")]
    validate: Option<PathBuf>,
    /// Nominal flange → measured point offset, mm (default: the model's measuring tool,
    /// 0,0,120 for the IRB 140 presets).
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true, value_parser = crate::common::three_numbers)]
    tool_offset: Option<String>,
    /// Output calibration file (JSON, SPEC §9). An existing file that is not a rapidfix
    /// calibration is never overwritten.
    #[arg(short, long, default_value = "calibration.json")]
    output: PathBuf,
    /// Print a machine-readable summary on stdout instead of the text report.
    #[arg(long)]
    json: bool,
    /// Seed of the embedded default (simulated data and validation poses).
    #[arg(long, default_value_t = simulation::DEFAULT_SEED)]
    seed: u64,
    /// Number of poses of the embedded default (at least 1, within memory).
    #[arg(long, default_value_t = simulation::DEFAULT_POINTS, value_parser = crate::common::poses)]
    points: usize,
    /// Poses file (SPEC §9, e.g. from `rapidfix plan`): the embedded default simulates its
    /// measurements (SPEC §5 truth and noise) on these poses instead of random ones.
    #[arg(long, conflicts_with_all = ["measurements", "points"])]
    poses: Option<PathBuf>,
    /// For simulated measurement files: the true robot (`table35` or a calibration JSON), to
    /// report the true error on fresh poses instead of cross-validation.
    #[arg(long)]
    truth: Option<String>,
    /// With --truth: the device frame the file was simulated with, x,y,z (mm), rz,ry,rx (deg).
    #[arg(long, value_name = "X,Y,Z,RZ,RY,RX", allow_hyphen_values = true, value_parser = crate::common::six_numbers)]
    device_frame: Option<String>,
    /// Number of fresh validation poses when the truth is known (at least 1, within memory).
    #[arg(long, default_value_t = 1000, value_parser = crate::common::validation_poses)]
    validation_poses: usize,
    /// Folds of the cross-validation on real data.
    #[arg(long, default_value_t = 5)]
    folds: usize,
    /// Marquardt's variant: damping scaled by diag(JᵀJ).
    #[arg(long)]
    marquardt: bool,
    /// Skip the LM runs at every removal step (only the reduced model is identified).
    #[arg(long)]
    no_table_lm: bool,
    /// Also write a report directory: DIR/index.html (charts, no network needed) and the data
    /// behind every chart as CSV/JSON.
    #[arg(long, value_name = "DIR")]
    report: Option<PathBuf>,
    /// Replace an existing calibration at -o (and a rapidfix report at --report); a file of
    /// another kind is never replaced.
    #[arg(long)]
    force: bool,
    /// Hold these parameters at their start values (never identified), e.g. `--fix px6,py6`.
    #[arg(long, value_name = "P,…", value_delimiter = ',')]
    fix: Vec<String>,
    /// Never remove these parameters in the identifiability analysis.
    #[arg(long, value_name = "P,…", value_delimiter = ',')]
    free: Vec<String>,
    /// The analysis removes parameters while the condition number exceeds this.
    #[arg(long, value_name = "K", default_value_t = 100.0, value_parser = k_max)]
    k_max: f64,
    /// Merge repeated measurements of one pose (same joints to 1e-6 rad, same reflector) into
    /// one row: the mean, with the σ of the mean.
    #[arg(long)]
    average_repeats: bool,
    /// Rows whose residual after the fit lies more than K scaled MADs (1.4826 × median absolute
    /// deviation, σ for Gaussian noise) from the median, in some coordinate, are outliers.
    #[arg(long, value_name = "K", default_value_t = 5.0, value_parser = outlier_k)]
    outlier_mad: f64,
    /// Refit without the outlier rows and report both fits (otherwise they are named in a
    /// warning and kept).
    #[arg(long)]
    reject_outliers: bool,
    /// Model the gravity compliance of these joints (`j2,j3`): Δq_j = c_j·τ_j(q, payload),
    /// admitted by k-fold cross-validation (--folds), never by the condition-number loop.
    #[arg(long, value_name = "j2,j3", value_parser = compliance_joints)]
    compliance: Option<ComplianceJoints>,
    /// The measuring tool's payload during the measurements: mass kg and centre of gravity
    /// cx,cy,cz in mm in tool0 (default 0 kg).
    #[arg(long, value_name = "KG,CX,CY,CZ", requires = "compliance", allow_hyphen_values = true, value_parser = rapidfix::compliance::Payload::parse)]
    payload: Option<rapidfix::compliance::Payload>,
}

/// `--k-max`: a condition number above 1.
fn k_max(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 1.0 => Ok(v),
        _ => Err(format!(
            "expected a condition number above 1 (100 is the thesis's), got '{s}'"
        )),
    }
}

/// `--outlier-mad`: a positive number of scaled MADs.
fn outlier_k(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!(
            "expected a positive number of MADs (5 is typical), got '{s}'"
        )),
    }
}

/// Runs `rapidfix calibrate`.
pub fn run(a: &CalibrateArgs) -> Result<()> {
    let mut out = String::new();
    let mut model = load_model(&a.model)?;
    if let Some(t) = &a.tool_offset {
        let t = parse_numbers::<3>("--tool-offset", t)?;
        model = model.with_measurement_tool(t).map_err(anyhow::Error::msg)?;
    }
    if let Some(f) = &a.tool_pose {
        let mut t = read_pose_file(f)?;
        if a.tool_pose_inverse {
            t = t.inverse();
        }
        model = model
            .with_tool_pose(&t)
            .map_err(anyhow::Error::msg)
            .with_context(|| format!("--tool-pose {}", f.display()))?;
    }
    if let Some(h) = a.holdout
        && !(h > 0.0 && h < 1.0)
    {
        crate::common::usage!("--holdout takes a fraction between 0 and 1 (e.g. 0.3), got {h}");
    }
    if a.folds < 2 {
        crate::common::usage!(
            "--folds {}: cross-validation needs at least 2 folds (5 is typical)",
            a.folds
        );
    }
    if !(a.mm_per_rad.is_finite() && a.mm_per_rad > 0.0) {
        crate::common::usage!("--mm-per-rad must be a positive number of mm per rad (e.g. 1000)");
    }
    let import = a.import.options()?;
    // Fail on a bad output path in the first second, not after the work.
    let mut guard = OutputGuard::new(a.force);
    crate::common::model_input(&mut guard, "--model", &a.model);
    for (flag, p) in [
        ("--measurements", &a.measurements),
        ("--tool-pose", &a.tool_pose),
        ("--validate", &a.validate),
        ("--poses", &a.poses),
    ] {
        if let Some(p) = p {
            guard.input(flag, p);
        }
    }
    if let Some(t) = a.truth.as_deref().filter(|t| *t != "table35") {
        guard.input("--truth", t);
    }
    guard.output("-o", &a.output, OutputKind::Calibration);
    if let Some(dir) = &a.report {
        guard.output("--report", dir, OutputKind::Report);
    }
    crate::common::check_outputs(&guard)?;

    let opts = CalibrationOptions {
        lm: rapidfix::identification::LmOptions {
            marquardt_scaling: a.marquardt,
            ..Default::default()
        },
        analysis: rapidfix::identifiability::AnalysisOptions {
            k_max: a.k_max,
            ..Default::default()
        },
        table_lm: !a.no_table_lm,
        mm_per_rad: a.mm_per_rad,
        weight_by_std: a.weight_by_std,
        fit_tool_start: a.fit_tool_start,
        fix: a.fix.clone(),
        free: a.free.clone(),
        outlier_mad: a.outlier_mad,
        ..Default::default()
    };
    let device_frame = a
        .device_frame
        .as_deref()
        .map(|s| parse_numbers::<6>("--device-frame", s))
        .transpose()?;
    let data = match &a.measurements {
        None => DataSource::Simulated {
            poses_file: a.poses.as_deref(),
            points: a.points,
        },
        Some(path) => DataSource::File {
            path,
            truth: a.truth.as_deref().map(|t| (t, device_frame)),
        },
    };
    let compliance = match &a.compliance {
        None => None,
        Some(joints) => Some(ComplianceRequest {
            joints: joints.0.clone(),
            payload: a.payload,
            table: crate::common::load_mass_table(&a.model)?,
        }),
    };
    let request = Request {
        model: &model,
        model_label: &a.model,
        data,
        import: &import,
        options: opts,
        holdout: a.holdout.map(|f| (f, a.holdout_seed)),
        validate: a.validate.as_deref(),
        folds: a.folds,
        validation_poses: a.validation_poses,
        seed: a.seed,
        average_repeats: a.average_repeats,
        reject_outliers: a.reject_outliers,
        compliance,
    };
    // Progress on a terminal only (stderr), never in pipes or files.
    let bar = std::io::stderr().is_terminal().then(|| {
        let pb = indicatif::ProgressBar::new_spinner();
        pb.set_style(
            indicatif::ProgressStyle::with_template("{spinner} [{elapsed_precise}] {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner()),
        );
        pb.enable_steady_tick(std::time::Duration::from_millis(120));
        pb
    });
    let progress = |msg: &str| {
        if let Some(pb) = &bar {
            pb.set_message(msg.to_string());
        }
    };
    let mut notice = |n: Notice| match n {
        Notice::Simulated(line) if a.json => eprintln!("{line}"),
        Notice::Simulated(line) => outln!(out, "{line}"),
        Notice::Note(line) => eprintln!("rapidfix: {line}"),
    };
    let outcome = job::calibrate(&request, &mut notice, &progress);
    if let Some(pb) = &bar {
        pb.finish_and_clear();
    }
    let outcome = outcome?;
    outcome.write(&a.output, a.report.as_deref())?;
    let (result, cal, warnings) = (&outcome.run, &outcome.calibration, &outcome.warnings);
    let compliance = &outcome.compliance;
    for w in warnings {
        eprintln!("rapidfix: warning: {w}");
    }
    let poses = result.train.joints.len();
    if a.json {
        let removed: Vec<&str> = cal
            .analysis
            .removed
            .iter()
            .map(|&i| cal.param_name(i))
            .collect();
        let summary = json!({
            "output": a.output.display().to_string(),
            "model": cal.model.name,
            "poses": poses,
            "distinct_poses": cal.distinct_poses,
            "identified": cal.reduced.free.len(),
            "removed": removed,
            "unidentified": cal.unidentified,
            "pose_notes": cal.pose_notes,
            "condition_number": cal.analysis.final_k,
            "lm_iterations": cal.reduced.iterations,
            "lm_termination": cal.reduced.termination,
            "residual_before_mm": cal.before,
            "residual_after_mm": cal.reduced.final_error(),
            "orientation_before_deg": cal.before_orientation_deg,
            "orientation_after_deg": cal.after_orientation_deg,
            "weighting": cal.weighting,
            "validation": outcome.validation_json,
            "outliers": outcome.outliers_json,
            "before_outlier_rejection": result.before_rejection,
            "compliance": compliance.as_ref().map(|c| c.json()),
            "warnings": warnings,
        });
        outln!(out, "{}", serde_json::to_string_pretty(&summary)?);
        return emit(&out);
    }
    let truth_dev = outcome
        .truth
        .as_ref()
        .map(|t| fold_into_base(&model, &t.device.inverse(), &t.params))
        .transpose()?
        .filter(|p| p.len() == cal.params.len());
    print_report(
        &mut out,
        result,
        poses,
        &outcome.source,
        truth_dev.as_deref(),
        &|i| outcome.row_name(i),
    );
    if let Some(c) = compliance {
        out.push('\n');
        print_compliance(c, &mut out);
    }
    out.push('\n');
    outln!(out, "wrote {}", a.output.display());
    if let Some(dir) = &a.report {
        outln!(out, "wrote report {}", dir.join("index.html").display());
    }
    emit(&out)
}

fn print_report(
    out: &mut String,
    r: &CalibrationRun,
    poses: usize,
    source: &str,
    truth: Option<&[f64]>,
    row_name: &dyn Fn(usize) -> String,
) {
    let cal = &r.cal;
    outln!(
        out,
        "Model {} ({} parameters{}), {} poses from {}{}",
        cal.model.name,
        cal.params.len(),
        if cal.model.has_tool_orientation() {
            ", with the tool orientation rz_t ry_t rx_t"
        } else {
            ""
        },
        poses,
        source,
        if cal.distinct_poses < poses {
            format!(" ({} distinct)", cal.distinct_poses)
        } else {
            String::new()
        }
    );
    if let Some(w) = &cal.weighting {
        outln!(out, "Full-pose data: {w}");
    }
    out.push('\n');
    outp!(out, "{}", report::identifiability_table(cal));
    if !cal.unidentified.is_empty() {
        outln!(out, "Not identified (what these poses cannot see):");
        for u in &cal.unidentified {
            outln!(
                out,
                "  {}: {}; keeps the {} value",
                u.param,
                u.reason,
                u.held_at
            );
        }
        for n in &cal.pose_notes {
            outln!(out, "  note: {n}");
        }
    }
    out.push('\n');
    outp!(out, "{}", report::lm_history(cal));
    out.push('\n');
    outp!(out, "{}", report::parameter_table(cal, truth));
    for (name, off) in cal.point_offsets() {
        outln!(
            out,
            "reflector {name}: flange → point offset {:.4}, {:.4}, {:.4} mm",
            off[0],
            off[1],
            off[2]
        );
    }
    out.push('\n');
    outln!(out, "Residuals against the (training) measurements:");
    outln!(
        out,
        "{}",
        report::stats_line(
            "  before (start model, registered to the device):",
            &cal.before
        )
    );
    outln!(
        out,
        "{}",
        report::stats_line("  after calibration:", &cal.reduced.final_error())
    );
    if let (Some(b), Some(af)) = (&cal.before_orientation_deg, &cal.after_orientation_deg) {
        outln!(out, "{}", deg_line("  orientation before:", b));
        outln!(out, "{}", deg_line("  orientation after calibration:", af));
    }
    if !r.outliers.is_empty() {
        outln!(out, "Outliers ({}):", r.outliers.len());
        for o in r.outliers.iter().take(20) {
            outln!(
                out,
                "  {}: residual {:.3} mm ({:.1} scaled MADs)",
                row_name(o.row),
                o.residual_mm,
                o.score
            );
        }
    }
    if let Some(b) = &r.before_rejection {
        outln!(
            out,
            "{}",
            report::stats_line("  fit with the outliers (before rejection):", &b.residual)
        );
        if let Some(h) = &b.validation {
            outln!(
                out,
                "{}",
                report::stats_line("  held-out, with the outliers:", &h.after.position)
            );
        }
    }
    if let Some(h) = &r.validation {
        outln!(out, "Held-out accuracy ({}):", h.kind);
        let t = if h.before_nominal.is_some() {
            "true error "
        } else {
            ""
        };
        let unreduced = h
            .after_unreduced
            .map(|_| {
                format!(
                    "the unreduced {}-parameter model:",
                    cal.analysis.steps[0].n_params
                )
            })
            .unwrap_or_default();
        for (label, e) in [
            ("before calibration (nominal model):", &h.before_nominal),
            ("registration only (nominal model):", &h.registration_only),
            ("base + tool only:", &h.base_tool),
            ("after calibration:", &Some(h.after)),
            (unreduced.as_str(), &h.after_unreduced),
        ] {
            if let Some(e) = e {
                let label = format!("  {t}{label}");
                outln!(out, "{}", report::stats_line(&label, &e.position));
                if let Some(o) = &e.orientation_deg {
                    outln!(out, "{}", deg_line("", o));
                }
            }
        }
    } else {
        for w in r
            .warnings
            .iter()
            .filter(|w| w.starts_with("no cross-validation"))
        {
            outln!(out, "Held-out accuracy:");
            outln!(out, "  {w}");
        }
    }
}

fn deg_line(label: &str, e: &rapidfix::stats::AngleStats) -> String {
    format!(
        "{label:<52} mean {:>7.4} deg  rms {:>7.4} deg  max {:>7.4} deg",
        e.mean_deg, e.rms_deg, e.max_deg
    )
}

/// Joints of `--compliance` (0-based).
#[derive(Debug, Clone)]
pub struct ComplianceJoints(Vec<usize>);

fn compliance_joints(s: &str) -> Result<ComplianceJoints, String> {
    rapidfix::compliance::parse_joints(s).map(ComplianceJoints)
}

/// The compliance stage's part of the text report.
fn print_compliance(stage: &ComplianceStage, out: &mut String) {
    let f = &stage.fit;
    let names: Vec<String> = f.requested.terms.iter().map(|t| t.name.clone()).collect();
    outln!(out, "Joint compliance ({}):", names.join(", "));
    outln!(out, "  {}", stage.table_note);
    outln!(out, "  {}", stage.payload_note);
    if f.folds == 0 {
        outln!(
            out,
            "  too few distinct poses for {}-fold cross-validation: no coefficient admitted",
            f.cv.len().max(2)
        );
    } else {
        outln!(
            out,
            "  admission: {}-fold cross-validation over distinct poses (held-out RMS / max, mm)",
            f.folds
        );
        for r in &f.cv {
            let label = if r.joints.is_empty() {
                "geometric only".to_string()
            } else {
                format!(
                    "+ {}",
                    r.joints
                        .iter()
                        .map(|j| format!("j{j}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            };
            outln!(
                out,
                "    {label:<16} {:.4} / {:.4}{}",
                r.held_out.rms_mm,
                r.held_out.max_mm,
                if r.chosen { "   <- chosen" } else { "" }
            );
        }
    }
    let all: Vec<String> = f
        .all_terms
        .iter()
        .map(|(n, c, s)| match s {
            Some(s) => format!("{n} = {c:.3e} ± {s:.2e} ({:.1}σ)", c.abs() / s),
            None => format!("{n} = {c:.3e}"),
        })
        .collect();
    outln!(
        out,
        "  all requested terms fitted together: {}",
        all.join(", ")
    );
    match &f.calibrated {
        None => outln!(
            out,
            "  no compliance coefficient admitted (cross-validation does not say it helps): the calibration is geometric only"
        ),
        Some(c) => {
            for ((t, v), s) in c.model.terms.iter().zip(&c.coefficients).zip(&c.std_dev) {
                let sd = s.map(|s| format!(" ± {s:.3e}")).unwrap_or_default();
                if t.point.is_none() && *v <= 0.0 {
                    outln!(
                        out,
                        "  {} = {v:.4e}{sd} rad/(N·m) (1σ): negative, not a physical compliance; it absorbs another gravity-correlated error",
                        t.name
                    );
                } else if t.point.is_none() {
                    let (k, ks) = rapidfix::compliance::stiffness(*v, *s);
                    let ks = ks.map(|s| format!(" ± {s:.3e}")).unwrap_or_default();
                    outln!(
                        out,
                        "  {} = {v:.4e}{sd} rad/(N·m) (1σ): stiffness 1/{} = {k:.4e}{ks} N·m/rad",
                        t.name,
                        t.name
                    );
                } else {
                    outln!(out, "  {} = {v:.4e}{sd} rad/(N·m) (1σ)", t.name);
                }
            }
            outln!(
                out,
                "  training residual RMS: geometric {:.4} mm, with compliance {:.4} mm",
                f.residual_geometric.rms_mm,
                f.residual.rms_mm
            );
        }
    }
    if let Some((g, c)) = &stage.held_out {
        outln!(
            out,
            "  held-out (RMS / max): geometric {:.4} / {:.4} mm, with compliance {:.4} / {:.4} mm",
            g.rms_mm,
            g.max_mm,
            c.rms_mm,
            c.max_mm
        );
    }
}
