//! The `rapidfix calibrate` job: the data (a measurement file or the embedded default), the
//! held-out figure it allows, the calibration ([`super::run_with_progress`]), the optional
//! joint-compliance stage, and the calibration file of SPEC §9 with what it was made from.
//!
//! The command line builds a [`Request`] from its flags, calls [`calibrate`] and formats the
//! [`Outcome`]; [`Outcome::write`] writes the file (and the report folder) with the rule that a
//! failed report leaves no calibration file behind that this run created.

use super::{
    CalibrationError, CalibrationOptions, CalibrationRun, HeldOut, PoseSet, RunOptions, TruthSpec,
    Validation,
};
use crate::compliance::{self, ComplianceFit, ComplianceOptions, MassTable, Payload};
use crate::kinematics::{Model, Pose};
use crate::measurements::{self, ImportOptions, Measurements, SigmaFloored};
use crate::simulation::{self, device_frame, table35_truth};
use crate::stats::ErrorStats;
use crate::{fsutil, model_file, report};
use serde_json::{Map, Value, json};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// Why a calibration job stopped.
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    /// The inputs do not fit together, and what to do.
    #[error("{0}")]
    Invalid(String),
    /// `what` failed because of `source`.
    #[error("{what}")]
    Failed {
        /// What failed, naming the file or the flag.
        what: String,
        /// Why.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A measurement file that cannot be read.
    #[error(transparent)]
    Measurements(#[from] measurements::MeasurementError),
    /// A model or calibration file (`--truth`) that cannot be read.
    #[error(transparent)]
    ModelFile(#[from] model_file::ModelFileError),
    /// The calibration's own refusal (e.g. a truth that cannot be folded into the base).
    #[error(transparent)]
    Calibration(#[from] CalibrationError),
}

impl JobError {
    fn failed(
        what: impl Into<String>,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        JobError::Failed {
            what: what.into(),
            source: Box::new(source),
        }
    }
}

/// Where the poses and measurements come from.
#[derive(Debug, Clone)]
pub enum DataSource<'a> {
    /// The embedded default: the robot of SPEC §5 simulated (Table 3.5 deviations, default
    /// noise), on `points` random poses or on the joint values of a poses file.
    Simulated {
        /// A poses file (SPEC §9) whose joint values are measured instead of random poses.
        poses_file: Option<&'a Path>,
        /// Number of random poses (without a poses file).
        points: usize,
    },
    /// A measurement file, read with the request's import options.
    File {
        /// The file.
        path: &'a Path,
        /// For simulated measurement files: the true robot (`table35` or a calibration
        /// JSON) and the device frame it was simulated with (x, y, z mm; rz, ry, rx deg).
        truth: Option<(&'a str, Option<[f64; 6]>)>,
    },
}

/// The joint-compliance stage (`--compliance`).
#[derive(Debug, Clone)]
pub struct ComplianceRequest {
    /// Joints to model, 0-based.
    pub joints: Vec<usize>,
    /// The measuring payload, when given (`None`: 0 kg, said so in the report).
    pub payload: Option<Payload>,
    /// The model's mass table, if it has one (otherwise a torque basis of unit weights).
    pub table: Option<MassTable>,
}

/// Everything a calibration job needs.
#[derive(Debug, Clone)]
pub struct Request<'a> {
    /// The start model (nominal parameters, measuring tool).
    pub model: &'a Model,
    /// How the user named the model (preset or file), for the provenance.
    pub model_label: &'a str,
    /// The data.
    pub data: DataSource<'a>,
    /// How measurement files (the data and `validate`) are read.
    pub import: &'a ImportOptions,
    /// The calibration's settings.
    pub options: CalibrationOptions,
    /// Hold out this fraction of the distinct poses, with this seed.
    pub holdout: Option<(f64, u64)>,
    /// A validation measurement file.
    pub validate: Option<&'a Path>,
    /// Folds of the cross-validation when nothing else gives a held-out figure.
    pub folds: usize,
    /// Fresh validation poses when the truth is known.
    pub validation_poses: usize,
    /// Seed of the simulated data and of the fresh validation poses.
    pub seed: u64,
    /// Merge the rows of one pose into their mean.
    pub average_repeats: bool,
    /// Refit without the outlier rows.
    pub reject_outliers: bool,
    /// The compliance stage, if asked for.
    pub compliance: Option<ComplianceRequest>,
}

/// What the job says while it runs, before its result.
#[derive(Debug, Clone, PartialEq)]
pub enum Notice {
    /// The embedded default runs: what it simulates (the first line of the report).
    Simulated(String),
    /// A note about the input (e.g. the `--std-floor` count), naming the file.
    Note(String),
}

/// The true robot of simulated data.
#[derive(Debug, Clone)]
pub struct Truth {
    /// Its parameters (robot world frame, the start model's units).
    pub params: Vec<f64>,
    /// The measuring device's pose in the robot world.
    pub device: Pose,
    /// Where it comes from (`Table 3.5`, a file).
    pub label: String,
}

/// The compliance stage's result and its figures for the report.
#[derive(Debug, Clone)]
pub struct ComplianceStage {
    /// The fit (coefficients admitted by cross-validation, if any).
    pub fit: ComplianceFit,
    /// The measuring payload, in words.
    pub payload_note: String,
    /// Where the gravity torques come from, in words.
    pub table_note: String,
    /// Held-out RMS/max (hold-out split or validation file): geometric, and with compliance.
    pub held_out: Option<(ErrorStats, ErrorStats)>,
}

impl ComplianceStage {
    /// The stage as the `compliance` member of the command's JSON summary.
    pub fn json(&self) -> Value {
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

/// A finished calibration job: the run, the file's document and what the report needs.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// The pipeline's result (its `cal` is the geometric calibration).
    pub run: CalibrationRun,
    /// The compliance stage, when asked for.
    pub compliance: Option<ComplianceStage>,
    /// The calibration written: the geometric one, or with the compliance fit's parameters.
    pub calibration: super::Calibration,
    /// Every warning, the calibration's, the pipeline's and the outliers' (the first 20).
    pub warnings: Vec<String>,
    /// The calibration file's JSON document (SPEC §9, with validation and provenance).
    pub document: Value,
    /// The held-out figures as JSON (`{}` without any).
    pub validation_json: Value,
    /// The outlier rows as JSON (row name, residual mm, score).
    pub outliers_json: Vec<Value>,
    /// The true robot, when the data is simulated.
    pub truth: Option<Truth>,
    /// The fresh validation poses used with the truth, rad.
    pub validation_joints: Vec<[f64; 6]>,
    /// The data's name in reports (`embedded default` or the file).
    pub source: String,
    /// The start model (the truth's model in the report).
    model: Model,
    /// The data file and its rows' line numbers, for naming rows.
    rows: Option<(PathBuf, Vec<usize>)>,
}

impl Outcome {
    /// `file:line` of a data row (from 0), or `SOURCE row N` for the embedded default.
    pub fn row_name(&self, i: usize) -> String {
        row_name(&self.rows, &self.source, i)
    }

    /// Writes the calibration file (atomically) and, with `report`, the report folder. A
    /// report that fails removes a calibration file this call created: no partial output.
    pub fn write(&self, output: &Path, report: Option<&Path>) -> Result<(), JobError> {
        let text = serde_json::to_string_pretty(&self.document)
            .map_err(|e| JobError::failed(format!("cannot write {}", output.display()), e))?
            + "\n";
        let new_output = !output.exists();
        fsutil::write_atomic(output, text.as_bytes())
            .map_err(|e| JobError::failed(format!("cannot write {}", output.display()), e))?;
        let Some(dir) = report else {
            return Ok(());
        };
        let input = report::calibration::CalibrationInput {
            cal: &self.calibration,
            data: self.run.train.view(),
            source: &self.source,
            truth: self.truth.as_ref().map(|t| report::calibration::Truth {
                model: &self.model,
                params: &t.params,
                device: t.device,
                validation: &self.validation_joints,
                label: &t.label,
            }),
            held_out: self.run.validation.as_ref(),
            outliers: self
                .run
                .outliers
                .iter()
                .map(|o| (self.row_name(o.row), o.residual_mm))
                .collect(),
        };
        if let Err(e) = report::calibration::calibration_report(&input).write(dir) {
            if new_output {
                let _ = std::fs::remove_file(output);
            }
            return Err(JobError::failed("--report", e));
        }
        Ok(())
    }
}

fn row_name(rows: &Option<(PathBuf, Vec<usize>)>, source: &str, i: usize) -> String {
    match rows {
        Some((p, l)) if i < l.len() => format!("{}:{}", p.display(), l[i]),
        _ => format!("{source} row {}", i + 1),
    }
}

/// Runs a calibration job: reads the data, calibrates (reporting stages to `progress`), fits
/// the compliance when asked, and assembles the calibration file's document. Nothing is
/// written ([`Outcome::write`] does that).
pub fn calibrate(
    req: &Request<'_>,
    notice: &mut dyn FnMut(Notice),
    progress: &dyn Fn(&str),
) -> Result<Outcome, JobError> {
    let model = req.model;
    let mut provenance = Map::new();
    provenance.insert("rapidfix_version".into(), json!(env!("CARGO_PKG_VERSION")));
    provenance.insert("model".into(), json!(req.model_label));
    let mut rows = None;
    let (set, truth, source) = match &req.data {
        DataSource::Simulated { poses_file, points } => {
            let (c, poses_desc) = match poses_file {
                Some(p) => {
                    let c = planned_campaign(model, p, req.seed)?;
                    provenance.insert("poses_file".into(), json!(p.display().to_string()));
                    let d = format!("the {} poses of {}", c.joints.len(), p.display());
                    (c, d)
                }
                None => (
                    simulation::table35_campaign(model, *points, req.seed),
                    format!("{points} random poses"),
                ),
            };
            notice(Notice::Simulated(format!(
                "No --measurements given: running the embedded default, the simulated {} of SPEC §5 ({}, seed {}, Table 3.5 deviations, noise 0.1173 mm per coordinate).",
                model.name, poses_desc, req.seed
            )));
            provenance.insert(
                "data".into(),
                json!("embedded default: simulated, Table 3.5 truth"),
            );
            provenance.insert("seed".into(), json!(req.seed));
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
        DataSource::File { path, truth } => {
            let bytes = std::fs::read(path)
                .map_err(|e| JobError::failed(format!("cannot read {}", path.display()), e))?;
            provenance.insert("data_file".into(), json!(path.display().to_string()));
            // The digest and the rows at the same time.
            let (digest, parsed) = rayon::join(
                || hex(&Sha256::digest(&bytes)),
                || measurements::parse_slice_with(&bytes, &path.display().to_string(), req.import),
            );
            provenance.insert("data_sha256".into(), json!(digest));
            let mut m = parsed?;
            if let Some(line) = floor_report(req.import, &m.sigma_floored) {
                notice(Notice::Note(format!("{}: {line}", path.display())));
                provenance.insert("std_floor".into(), json!(line));
            }
            if !m.ignored_columns.is_empty() {
                provenance.insert("ignored_columns".into(), json!(m.ignored_columns));
            }
            let Some(points) = m.points_mm.take() else {
                return Err(JobError::Invalid(format!(
                    "{}: this is a poses file (no x,y,z values); measure the poses first, or simulate them with `rapidfix simulate --poses`",
                    path.display()
                )));
            };
            let truth = match truth {
                None => None,
                Some((spec, device)) => Some(load_truth(model, spec, *device)?),
            };
            rows = Some((path.to_path_buf(), m.lines.clone()));
            let set = pose_set(m, points);
            (set, truth, path.display().to_string())
        }
    };

    let vq = truth
        .as_ref()
        .map(|_| simulation::validation_joints(model, req.validation_poses, req.seed))
        .unwrap_or_default();
    let vdata = match req.validate {
        None => None,
        Some(v) => {
            let mut m = measurements::read_with(v, req.import)?;
            let Some(points) = m.points_mm.take() else {
                return Err(JobError::Invalid(format!(
                    "{}: the validation file has no measured x,y,z",
                    v.display()
                )));
            };
            if m.orientations.is_some() != set.orientations.is_some() {
                return Err(JobError::Invalid(format!(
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
                )));
            }
            provenance.insert("validation_file".into(), json!(v.display().to_string()));
            Some(pose_set(m, points))
        }
    };
    let validation = if let Some((fraction, seed)) = req.holdout {
        Validation::Holdout { fraction, seed }
    } else if let (Some(v), Some(path)) = (&vdata, req.validate) {
        Validation::Data {
            data: v.view(),
            label: path.display().to_string(),
        }
    } else if let Some(t) = &truth {
        Validation::Truth(TruthSpec {
            model,
            params: &t.params,
            device: t.device,
            joints: &vq,
            label: t.label.clone(),
        })
    } else {
        Validation::Folds(req.folds)
    };
    let run_opts = RunOptions {
        calibration: req.options.clone(),
        validation,
        average_repeats: req.average_repeats,
        reject_outliers: req.reject_outliers,
    };
    let result = super::run_with_progress(model, &set.view(), &run_opts, progress).map_err(|e| {
        let e = match e {
            CalibrationError::FarRows {
                rows: far,
                limit_mm,
                median_mm,
                total,
                outside_limits,
            } => {
                let named: Vec<String> = far
                    .iter()
                    .take(10)
                    .map(|(i, d)| format!("{}: {d:.1} mm", row_name(&rows, &source, *i)))
                    .collect();
                JobError::Invalid(format!(
                    "{} of {total} rows lie more than {limit_mm} mm from the registered nominal model (the median row is {median_mm:.2} mm off): {}{}{}",
                    far.len(),
                    named.join("; "),
                    if far.len() > 10 {
                        format!(" … and {} more", far.len() - 10)
                    } else {
                        String::new()
                    },
                    super::far_rows_advice(
                        far.len(),
                        total,
                        far.iter().any(|r| outside_limits.contains(&r.0))
                    )
                ))
            }
            e => JobError::Calibration(e),
        };
        JobError::failed(format!("calibrating from {source}"), e)
    })?;
    let compliance = match &req.compliance {
        None => None,
        Some(c) => Some(compliance_stage(req, c, &result)?),
    };
    let calibration = match &compliance {
        Some(c) => {
            let mut k = result.cal.clone();
            k.params = c.fit.params.clone();
            if let Some(info) = &c.fit.information {
                k.information = Some(info.clone());
            }
            k
        }
        None => result.cal.clone(),
    };
    let cal = &calibration;
    let mut warnings = cal.warnings.clone();
    warnings.extend(result.warnings.iter().cloned());
    let outliers_json: Vec<Value> = result
        .outliers
        .iter()
        .map(|o| json!({"row": row_name(&rows, &source, o.row), "residual_mm": o.residual_mm, "score": o.score}))
        .collect();
    for o in result.outliers.iter().take(20) {
        warnings.push(format!(
            "outlier: {}: residual {:.3} mm ({:.1} scaled MADs from the median){}",
            row_name(&rows, &source, o.row),
            o.residual_mm,
            o.score,
            if req.reject_outliers {
                ", rejected"
            } else {
                ""
            }
        ));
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
    extra.insert("outliers".into(), json!(outliers_json));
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
    provenance.insert("fit_tool_start".into(), json!(req.options.fit_tool_start));
    extra.insert("provenance".into(), Value::Object(provenance));
    let mut document = model_file::calibration_document(cal, extra);
    if let Some(c) = &compliance {
        compliance::write_into(&mut document, &c.fit, &c.payload_note);
    }
    Ok(Outcome {
        run: result,
        compliance,
        calibration,
        warnings,
        document,
        validation_json,
        outliers_json,
        truth,
        validation_joints: vq,
        source,
        model: model.clone(),
        rows,
    })
}

/// The JSON of held-out figures (each an evaluation: position, orientation in degrees).
pub fn validation_value(h: &HeldOut) -> Value {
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
    Value::Object(v)
}

/// The true robot of `--truth`: `table35` (the Table 3.5 deviations of `model`) or a
/// calibration file of the same parameters; `device` is x, y, z (mm), rz, ry, rx (deg).
fn load_truth(model: &Model, spec: &str, device: Option<[f64; 6]>) -> Result<Truth, JobError> {
    let params = if spec == "table35" {
        table35_truth(model)
    } else {
        let loaded = model_file::load(Path::new(spec))?;
        if loaded.model.param_names != model.param_names {
            return Err(JobError::Invalid(format!(
                "--truth {spec}: its parameters do not match model '{}'",
                model.name
            )));
        }
        loaded
            .parameters
            .ok_or_else(|| JobError::Invalid(format!("--truth {spec}: no 'parameters' key")))?
    };
    let device = match device {
        Some(v) => device_frame([v[0], v[1], v[2]], [v[3], v[4], v[5]]),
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
    path: &Path,
    seed: u64,
) -> Result<simulation::Campaign, JobError> {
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

/// What `--std-floor` did to the file's standard deviations, in words (`None` without it).
fn floor_report(opts: &ImportOptions, f: &SigmaFloored) -> Option<String> {
    let mm = opts.std_floor_mm?;
    if f.position_total == 0 && f.orientation_total == 0 {
        return Some(
            "--std-floor: the file has no standard deviations (sx,sy,sz or srx,sry,srz): nothing to raise"
                .into(),
        );
    }
    let mut s = format!(
        "--std-floor: raised {} of {} position standard deviations to {mm} mm",
        f.position, f.position_total
    );
    if f.orientation_total > 0 {
        let rad = opts.std_floor_rad.unwrap_or(mm);
        s.push_str(&format!(
            ", {} of {} orientation standard deviations to {rad:e} rad",
            f.orientation, f.orientation_total
        ));
    }
    Some(s)
}

/// The rows of a measurement file as the pipeline's data, with its measured positions.
fn pose_set(m: Measurements, measured: Vec<nalgebra::Vector3<f64>>) -> PoseSet {
    PoseSet {
        joints: m.joints_rad,
        measured,
        sigma: m.sigma_mm,
        orientations: m.orientations,
        sigma_rot: m.sigma_rot_rad,
        points: m.point_names,
    }
}

fn compliance_stage(
    req: &Request<'_>,
    c: &ComplianceRequest,
    result: &CalibrationRun,
) -> Result<ComplianceStage, JobError> {
    let model = req.model;
    let payload = c.payload.unwrap_or(Payload::NONE);
    let payload_note = match c.payload {
        Some(p) => format!("measuring payload {} (--payload)", p.describe()),
        None => "measuring payload 0 kg (default; --payload kg,cx,cy,cz gives the reflector's)"
            .to_string(),
    };
    let table_note = match &c.table {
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
        joints: c.joints.clone(),
        payload,
        folds: req.folds,
        mm_per_rad: req.options.mm_per_rad,
        weight_by_std: req.options.weight_by_std,
        lm: req.options.lm,
    };
    let fit = compliance::fit(cal, &result.train.view(), c.table.as_ref(), &opts)
        .map_err(|e| JobError::failed("--compliance", e))?;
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

#[cfg(test)]
mod tests {
    use super::*;

    fn request<'a>(model: &'a Model, import: &'a ImportOptions) -> Request<'a> {
        Request {
            model,
            model_label: "irb140",
            data: DataSource::Simulated {
                poses_file: None,
                points: 60,
            },
            import,
            options: CalibrationOptions {
                table_lm: false,
                ..Default::default()
            },
            holdout: None,
            validate: None,
            folds: 5,
            validation_poses: 50,
            seed: 1,
            average_repeats: false,
            reject_outliers: false,
            compliance: None,
        }
    }

    #[test]
    fn the_embedded_default_is_calibrated_and_written_as_a_calibration_file() {
        let model = crate::robots::irb140();
        let import = ImportOptions::default();
        let mut notices = Vec::new();
        let out = calibrate(&request(&model, &import), &mut |n| notices.push(n), &|_| {})
            .expect("the embedded default calibrates");
        assert!(matches!(&notices[..], [Notice::Simulated(s)] if s.contains("60 random poses")));
        // SPEC §5: the simulated IRB 140 calibrates to about the noise (0.117 mm per coordinate).
        let held_out = out
            .run
            .validation
            .as_ref()
            .expect("the truth gives a held-out figure");
        assert!(held_out.after.position.rms_mm < 0.5, "{:?}", held_out.after);
        assert_eq!(out.source, "embedded default");
        assert_eq!(out.row_name(4), "embedded default row 5");

        let dir = std::env::temp_dir().join(format!("rapidfix-cal-job-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("c.json");
        out.write(&file, None).expect("written");
        let back = model_file::CalibrationFile::load(&file).expect("read back as a calibration");
        assert_eq!(back.parameters.len(), out.calibration.params.len());
        for (a, b) in back.parameters.iter().zip(&out.calibration.params) {
            assert!((a - b).abs() < 1e-9, "{a} vs {b}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_report_that_cannot_be_written_leaves_no_new_calibration_file() {
        let model = crate::robots::irb140();
        let import = ImportOptions::default();
        let out = calibrate(&request(&model, &import), &mut |_| {}, &|_| {}).unwrap();
        let dir = std::env::temp_dir().join(format!("rapidfix-cal-job-r-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // The report folder's place is taken by a file: the report fails.
        let blocked = dir.join("report");
        std::fs::write(&blocked, b"not a folder").unwrap();
        let file = dir.join("c.json");
        let e = out.write(&file, Some(&blocked)).unwrap_err();
        assert!(e.to_string().starts_with("--report"), "{e}");
        assert!(
            !file.exists(),
            "the calibration this run created is removed"
        );
        // A calibration that was there before stays (replaced, as asked, not removed).
        out.write(&file, None).unwrap();
        assert!(out.write(&file, Some(&blocked)).is_err());
        assert!(file.exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_poses_file_as_data_is_refused_naming_it() {
        let model = crate::robots::irb140();
        let import = ImportOptions::default();
        let dir = std::env::temp_dir().join(format!("rapidfix-cal-job-p-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let poses = dir.join("poses.csv");
        std::fs::write(&poses, "q1,q2,q3,q4,q5,q6\n0,0,0,0,30,0\n10,5,5,0,30,0\n").unwrap();
        let mut req = request(&model, &import);
        req.data = DataSource::File {
            path: &poses,
            truth: None,
        };
        let e = calibrate(&req, &mut |_| {}, &|_| {}).unwrap_err();
        assert!(
            matches!(&e, JobError::Invalid(m) if m.contains("poses.csv: this is a poses file")),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
