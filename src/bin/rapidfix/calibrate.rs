//! `rapidfix calibrate`: identification of the kinematic parameters, with the identifiability
//! analysis, a held-out accuracy figure and the calibration JSON of SPEC §9.

use crate::common::{emit, load_model, parse_numbers};
use crate::import::{ImportArgs, read_pose_file};
use anyhow::{Context, Result, bail};
use clap::Args;
use rapidfix::calibration::{
    self, CalibrationError, CalibrationOptions, CalibrationRun, HeldOut, PoseSet, RunOptions,
    TruthSpec, Validation, fold_into_base,
};
use rapidfix::kinematics::{Model, Pose};
use rapidfix::simulation::{self, device_frame, table35_truth};

use rapidfix::output_guard::{Kind as OutputKind, OutputGuard};
use rapidfix::{fsutil, measurements, model_file, report};
use serde_json::{Map, json};
use sha2::{Digest, Sha256};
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

struct Truth {
    params: Vec<f64>,
    device: Pose,
    label: String,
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

    let mut provenance = Map::new();
    provenance.insert("rapidfix_version".into(), json!(env!("CARGO_PKG_VERSION")));
    provenance.insert("model".into(), json!(a.model));
    // The data: a measurement file, or the embedded default (simulated, truth known).
    let mut lines: Option<Vec<usize>> = None;
    let (set, truth, source) = match &a.measurements {
        None => {
            let (c, poses_desc) = match &a.poses {
                Some(p) => {
                    let c = planned_campaign(&model, p, a.seed)?;
                    provenance.insert("poses_file".into(), json!(p.display().to_string()));
                    let d = format!("the {} poses of {}", c.joints.len(), p.display());
                    (c, d)
                }
                None => (
                    simulation::table35_campaign(&model, a.points, a.seed),
                    format!("{} random poses", a.points),
                ),
            };
            let first = format!(
                "No --measurements given: running the embedded default, the simulated {} of SPEC §5 ({}, seed {}, Table 3.5 deviations, noise 0.1173 mm per coordinate).",
                model.name, poses_desc, a.seed
            );
            if a.json {
                eprintln!("{first}");
            } else {
                outln!(out, "{first}");
            }
            provenance.insert(
                "data".into(),
                json!("embedded default: simulated, Table 3.5 truth"),
            );
            provenance.insert("seed".into(), json!(a.seed));
            let truth = Truth {
                params: c.truth,
                device: c.device,
                label: "Table 3.5".into(),
            };
            let set = PoseSet {
                joints: c.joints,
                measured: c.measured,
                ..Default::default()
            };
            (set, Some(truth), "embedded default".to_string())
        }
        Some(p) => {
            let bytes = std::fs::read(p).with_context(|| format!("cannot read {}", p.display()))?;
            provenance.insert("data_file".into(), json!(p.display().to_string()));
            provenance.insert("data_sha256".into(), json!(hex(&Sha256::digest(&bytes))));
            let mut m = measurements::parse_bytes_with(bytes, &p.display().to_string(), &import)?;
            if let Some(line) = crate::import::floor_report(&import, &m.sigma_floored) {
                eprintln!("rapidfix: {}: {line}", p.display());
                provenance.insert("std_floor".into(), json!(line));
            }
            if !m.ignored_columns.is_empty() {
                provenance.insert("ignored_columns".into(), json!(m.ignored_columns));
            }
            let Some(points) = m.points_mm.take() else {
                bail!(
                    "{}: this is a poses file (no x,y,z values); measure the poses first, or simulate them with `rapidfix simulate --poses`",
                    p.display()
                );
            };
            let truth = match &a.truth {
                None => None,
                Some(t) => Some(load_truth(&model, t, a.device_frame.as_deref())?),
            };
            lines = Some(m.lines.clone());
            let set = pose_set(m, points);
            (set, truth, p.display().to_string())
        }
    };
    // "file:line" of a data row (from 0), for messages.
    let row_name = |i: usize| -> String {
        match (&lines, &a.measurements) {
            (Some(l), Some(p)) if i < l.len() => format!("{}:{}", p.display(), l[i]),
            _ => format!("{source} row {}", i + 1),
        }
    };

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
    let vq = truth
        .as_ref()
        .map(|_| simulation::validation_joints(&model, a.validation_poses, a.seed))
        .unwrap_or_default();
    let vdata = match &a.validate {
        None => None,
        Some(v) => {
            let mut m = measurements::read_with(v, &import)?;
            let Some(points) = m.points_mm.take() else {
                bail!("{}: the validation file has no measured x,y,z", v.display());
            };
            if m.orientations.is_some() != set.orientations.is_some() {
                bail!(
                    "{}: the validation file {} orientations but the calibration data {}",
                    v.display(),
                    if m.orientations.is_some() {
                        "has"
                    } else {
                        "has no"
                    },
                    if set.orientations.is_some() {
                        "has"
                    } else {
                        "has none"
                    }
                );
            }
            provenance.insert("validation_file".into(), json!(v.display().to_string()));
            Some(pose_set(m, points))
        }
    };
    let validation = if let Some(f) = a.holdout {
        Validation::Holdout {
            fraction: f,
            seed: a.holdout_seed,
        }
    } else if let (Some(v), Some(path)) = (&vdata, &a.validate) {
        Validation::Data {
            data: v.view(),
            label: path.display().to_string(),
        }
    } else if let Some(t) = &truth {
        Validation::Truth(TruthSpec {
            model: &model,
            params: &t.params,
            device: t.device,
            joints: &vq,
            label: t.label.clone(),
        })
    } else {
        Validation::Folds(a.folds)
    };
    let run_opts = RunOptions {
        calibration: opts,
        validation,
        average_repeats: a.average_repeats,
        reject_outliers: a.reject_outliers,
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
    let result = calibration::run_with_progress(&model, &set.view(), &run_opts, &progress);
    if let Some(pb) = &bar {
        pb.finish_and_clear();
    }
    let result = result.map_err(|e| match e {
        CalibrationError::FarRows {
            rows,
            limit_mm,
            median_mm,
            total,
            outside_limits,
        } => {
            let named: Vec<String> = rows
                .iter()
                .take(10)
                .map(|(i, d)| format!("{}: {d:.1} mm", row_name(*i)))
                .collect();
            anyhow::anyhow!(
                "{} of {total} rows lie more than {limit_mm} mm from the registered nominal model (the median row is {median_mm:.2} mm off): {}{}{}",
                rows.len(),
                named.join("; "),
                if rows.len() > 10 {
                    format!(" … and {} more", rows.len() - 10)
                } else {
                    String::new()
                },
                calibration::far_rows_advice(
                    rows.len(),
                    total,
                    rows.iter().any(|r| outside_limits.contains(&r.0))
                )
            )
        }
        e => anyhow::Error::new(e),
    });
    let result = result.with_context(|| format!("calibrating from {source}"))?;
    let compliance = match &a.compliance {
        None => None,
        Some(joints) => Some(compliance_stage(a, &joints.0, &model, &result)?),
    };
    let cal_with;
    let cal = match &compliance {
        Some(c) => {
            let mut k = result.cal.clone();
            k.params = c.fit.params.clone();
            if let Some(info) = &c.fit.information {
                k.information = Some(info.clone());
            }
            cal_with = k;
            &cal_with
        }
        None => &result.cal,
    };
    let mut warnings = cal.warnings.clone();
    warnings.extend(result.warnings.iter().cloned());
    let outlier_json: Vec<serde_json::Value> = result
        .outliers
        .iter()
        .map(|o| json!({"row": row_name(o.row), "residual_mm": o.residual_mm, "score": o.score}))
        .collect();
    for o in result.outliers.iter().take(20) {
        let w = format!(
            "outlier: {}: residual {:.3} mm ({:.1} scaled MADs from the median){}",
            row_name(o.row),
            o.residual_mm,
            o.score,
            if a.reject_outliers { ", rejected" } else { "" }
        );
        warnings.push(w);
    }
    if result.outliers.len() > 20 {
        warnings.push(format!(
            "… {} more outliers (all in the calibration file's 'outliers')",
            result.outliers.len() - 20
        ));
    }
    if result.merged > 0 {
        provenance.insert(
            "average_repeats".into(),
            json!(format!(
                "{} rows merged into the means of their poses",
                result.merged
            )),
        );
    }
    let validation_json = result
        .validation
        .as_ref()
        .map(validation_value)
        .unwrap_or_else(|| json!({}));

    let mut extra = Map::new();
    extra.insert("validation".into(), validation_json.clone());
    extra.insert("warnings".into(), json!(warnings));
    extra.insert("outliers".into(), json!(outlier_json));
    if let Some(b) = &result.before_rejection {
        extra.insert(
            "before_outlier_rejection".into(),
            json!({
                "residual_mm": b.residual,
                "identified": b.identified,
                "validation": b.validation.as_ref().map(validation_value),
            }),
        );
    }
    extra.insert("unidentified".into(), json!(cal.unidentified));
    extra.insert("pose_notes".into(), json!(cal.pose_notes));
    if let Some(w) = &cal.weighting {
        provenance.insert("weighting".into(), json!(w));
    }
    provenance.insert("fit_tool_start".into(), json!(a.fit_tool_start));
    extra.insert("provenance".into(), serde_json::Value::Object(provenance));
    let mut doc = model_file::calibration_document(cal, extra);
    if let Some(c) = &compliance {
        rapidfix::compliance::write_into(&mut doc, &c.fit, &c.payload_note);
    }
    let text = serde_json::to_string_pretty(&doc)? + "\n";
    let new_output = !a.output.exists();
    fsutil::write_atomic(&a.output, text.as_bytes())
        .with_context(|| format!("cannot write {}", a.output.display()))?;

    if let Some(dir) = &a.report {
        let input = report::calibration::CalibrationInput {
            cal,
            data: result.train.view(),
            source: &source,
            truth: truth.as_ref().map(|t| report::calibration::Truth {
                model: &model,
                params: &t.params,
                device: t.device,
                validation: &vq,
                label: &t.label,
            }),
            held_out: result.validation.as_ref(),
            outliers: result
                .outliers
                .iter()
                .map(|o| (row_name(o.row), o.residual_mm))
                .collect(),
        };
        if let Err(e) = report::calibration::calibration_report(&input).write(dir) {
            // No partial output: a calibration this run created goes with the failed report.
            if new_output {
                let _ = std::fs::remove_file(&a.output);
            }
            return Err(anyhow::Error::new(e).context("--report"));
        }
    }
    for w in &warnings {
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
            "validation": validation_json,
            "outliers": outlier_json,
            "before_outlier_rejection": result.before_rejection,
            "compliance": compliance.as_ref().map(|c| c.json()),
            "warnings": warnings,
        });
        outln!(out, "{}", serde_json::to_string_pretty(&summary)?);
        return emit(&out);
    }
    let truth_dev = truth
        .as_ref()
        .map(|t| fold_into_base(&model, &t.device.inverse(), &t.params))
        .transpose()?
        .filter(|p| p.len() == cal.params.len());
    print_report(
        &mut out,
        &result,
        poses,
        &source,
        truth_dev.as_deref(),
        &row_name,
    );
    if let Some(c) = &compliance {
        out.push('\n');
        c.print(&mut out);
    }
    out.push('\n');
    outln!(out, "wrote {}", a.output.display());
    if let Some(dir) = &a.report {
        outln!(out, "wrote report {}", dir.join("index.html").display());
    }
    emit(&out)
}

/// The JSON of held-out figures (each an evaluation: position, orientation in degrees).
fn validation_value(h: &HeldOut) -> serde_json::Value {
    let mut v = Map::new();
    v.insert("kind".into(), json!(h.kind));
    if let Some(e) = &h.before_nominal {
        v.insert("before_nominal".into(), json!(e));
    }
    if let Some(e) = &h.registration_only {
        v.insert("before_registered".into(), json!(e));
    }
    if let Some(e) = &h.base_tool {
        v.insert("base_and_tool_only".into(), json!(e));
    }
    v.insert("after".into(), json!(h.after));
    if let Some(e) = &h.after_unreduced {
        v.insert("after_unreduced".into(), json!(e));
    }
    serde_json::Value::Object(v)
}

fn load_truth(model: &Model, spec: &str, device: Option<&str>) -> Result<Truth> {
    let params = if spec == "table35" {
        table35_truth(model)
    } else {
        let loaded = model_file::load(std::path::Path::new(spec))?;
        if loaded.model.param_names != model.param_names {
            bail!(
                "--truth {spec}: its parameters do not match model '{}'",
                model.name
            );
        }
        loaded
            .parameters
            .with_context(|| format!("--truth {spec}: no 'parameters' key"))?
    };
    let device = match device {
        Some(s) => {
            let v = parse_numbers::<6>("--device-frame", s)?;
            device_frame([v[0], v[1], v[2]], [v[3], v[4], v[5]])
        }
        None => Pose::identity(),
    };
    Ok(Truth {
        params,
        device,
        label: spec.to_string(),
    })
}

/// The embedded default's campaign (Table 3.5 truth, default noise, device at the base) on
/// the joint values of a poses file instead of random poses.
fn planned_campaign(
    model: &Model,
    path: &std::path::Path,
    seed: u64,
) -> Result<simulation::Campaign> {
    let m = measurements::read(path)?;
    let truth = table35_truth(model);
    let device = Pose::identity();
    let measured = simulation::Simulator::new(seed).measure(
        model,
        &truth,
        &m.joints_rad,
        &simulation::Noise::default(),
        &device,
    );
    Ok(simulation::Campaign {
        truth,
        device,
        joints: m.joints_rad,
        measured,
    })
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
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

/// The rows of a measurement file as the pipeline's data, with its measured positions.
fn pose_set(m: measurements::Measurements, measured: Vec<nalgebra::Vector3<f64>>) -> PoseSet {
    PoseSet {
        joints: m.joints_rad,
        measured,
        sigma: m.sigma_mm,
        orientations: m.orientations,
        sigma_rot: m.sigma_rot_rad,
        points: m.point_names,
    }
}

/// Joints of `--compliance` (0-based).
#[derive(Debug, Clone)]
pub struct ComplianceJoints(Vec<usize>);

fn compliance_joints(s: &str) -> Result<ComplianceJoints, String> {
    rapidfix::compliance::parse_joints(s).map(ComplianceJoints)
}

/// The compliance stage's result and its figures for the report.
struct ComplianceStage {
    fit: rapidfix::compliance::ComplianceFit,
    payload_note: String,
    table_note: String,
    /// Held-out (hold-out split or validation file): geometric and with compliance, mm.
    held_out: Option<(rapidfix::stats::ErrorStats, rapidfix::stats::ErrorStats)>,
}

fn compliance_stage(
    a: &CalibrateArgs,
    joints: &[usize],
    model: &Model,
    result: &CalibrationRun,
) -> Result<ComplianceStage> {
    use rapidfix::compliance::{self, ComplianceOptions, MassTable, Payload};
    let table = crate::common::load_mass_table(&a.model)?;
    let payload = a.payload.unwrap_or(Payload::NONE);
    let payload_note = match a.payload {
        Some(p) => format!("measuring payload {} (--payload)", p.describe()),
        None => "measuring payload 0 kg (default; --payload kg,cx,cy,cz gives the reflector's)"
            .to_string(),
    };
    let table_note = match &table {
        Some(MassTable {
            source, estimated, ..
        }) => format!(
            "gravity torques from the mass table{}: {source}",
            if *estimated { " (estimated)" } else { "" }
        ),
        None => format!(
            "model '{}' has no mass table (link_masses): a torque basis of unit weights; it calibrates but cannot transfer to another payload",
            model.name
        ),
    };
    let cal = &result.cal;
    let opts = ComplianceOptions {
        joints: joints.to_vec(),
        payload,
        folds: a.folds,
        mm_per_rad: a.mm_per_rad,
        weight_by_std: a.weight_by_std,
        lm: rapidfix::identification::LmOptions {
            marquardt_scaling: a.marquardt,
            ..Default::default()
        },
    };
    let fit = compliance::fit(cal, &result.train.view(), table.as_ref(), &opts)
        .context("--compliance")?;
    let held_out = result.test.as_ref().map(|t| {
        let v = t.view();
        (
            compliance::held_out(&cal.model, &cal.params, None, &v, &payload),
            compliance::held_out(
                &cal.model,
                &fit.params,
                fit.calibrated.as_ref(),
                &v,
                &payload,
            ),
        )
    });
    Ok(ComplianceStage {
        fit,
        payload_note,
        table_note,
        held_out,
    })
}

impl ComplianceStage {
    fn print(&self, out: &mut String) {
        let f = &self.fit;
        let names: Vec<String> = f.requested.terms.iter().map(|t| t.name.clone()).collect();
        outln!(out, "Joint compliance ({}):", names.join(", "));
        outln!(out, "  {}", self.table_note);
        outln!(out, "  {}", self.payload_note);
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
        if let Some((g, c)) = &self.held_out {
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

    fn json(&self) -> serde_json::Value {
        let f = &self.fit;
        json!({
            "requested": f.requested.terms.iter().map(|t| t.name.clone()).collect::<Vec<_>>(),
            "torques": self.table_note,
            "payload": self.payload_note,
            "folds": f.folds,
            "table": f.cv,
            "admitted": f.calibrated.as_ref().map(|c| c.to_json()),
            "residual_geometric_mm": f.residual_geometric,
            "residual_mm": f.residual,
            "held_out_geometric_mm": self.held_out.as_ref().map(|h| h.0),
            "held_out_mm": self.held_out.as_ref().map(|h| h.1),
        })
    }
}
