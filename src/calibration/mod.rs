//! The calibration pipeline: registration → identifiability analysis → identification →
//! validation (SPEC §3–5).
//!
//! 1. Register the nominal FK positions onto the measured ones (Kabsch), so the measuring
//!    device may sit anywhere. During identification the registration is a fixed transform in
//!    front of the chain and the base parameters describe only the small remainder; at the end it
//!    is folded into the base parameters, so the written model predicts device-frame positions
//!    by itself.
//! 2. Identifiability analysis at the nominal parameters ([`crate::identifiability`]).
//! 3. Levenberg-Marquardt at every step of the removal loop (the Table 4.1 rows; the first row
//!    is the full model) and on the reduced model, which is the result.
//! 4. Held-out accuracy: against the true robot on fresh poses when the data is simulated
//!    ([`true_error`]), k-fold cross-validation over distinct poses on real data, or a hold-out
//!    set ([`holdout_split`], [`evaluate`]).
//!
//! [`run`] is the whole pipeline the command line uses: repeats merged or kept (poses, not
//! rows, in every split: [`pose_groups`]), the held-out figures of any [`Validation`],
//! outliers named ([`find_outliers`]) and optionally rejected. Parameters the analysis removes
//! keep their nominal values; base parameters keep the registration's value.
//!
//! [`calibrate_poses`] runs the same pipeline on [`PoseData`]: measured orientations (full-pose
//! data: three more rows per pose, the tool orientation `rz_t ry_t rx_t` joins the model) and
//! several reflectors per pose (each with its own `Tx Ty Tz`, named `px6@NAME` …). For data
//! whose tool is unknown it can first fit the tool translation together with the registration
//! (alternating Kabsch and linear least squares), and with orientation data it starts the tool
//! orientation at the least-squares rotation between predicted and measured orientations.

pub mod job;

use crate::identifiability::analyse_pose_keeping;
use crate::identifiability::{Analysis, AnalysisOptions};
use crate::identification::{
    IterationStats, LmOptions, LmResult, OrientationData, PoseProblem, StartSystem, Termination,
    ToolAssignment, fold_normal_equations, levenberg_marquardt_pose, levenberg_marquardt_shared,
    levenberg_marquardt_with_information,
};
use crate::kinematics::{Model, OpKind, Pose, joint_sin_cos, nearest_rotation};
use crate::registration::kabsch;
use crate::stats::{AngleStats, ErrorStats};
use nalgebra::{Matrix3, Vector3};
use serde::Serialize;

/// Errors that stop a calibration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    /// Not enough equations for the unknowns.
    #[error(
        "too few measurements: {poses} distinct poses give {equations} equations for {unknowns} parameters; measure at least {needed} distinct poses (2–3× more is better)"
    )]
    TooFewEquations {
        /// Distinct poses.
        poses: usize,
        /// Equations (3 per distinct pose).
        equations: usize,
        /// Parameters to identify.
        unknowns: usize,
        /// Minimum number of distinct poses.
        needed: usize,
    },
    /// Enough rows, but repeated: too few distinct poses for the parameters.
    #[error(
        "not identifiable: the {rows} rows are only {distinct} distinct poses ({equations} equations for {unknowns} parameters), which cannot determine {params:?}; measure at least {needed} distinct poses, all joints moving and spread over their ranges"
    )]
    RepeatedPoses {
        /// Rows in the data.
        rows: usize,
        /// Distinct poses (joint values and reflector).
        distinct: usize,
        /// Equations of the distinct poses.
        equations: usize,
        /// Parameters to identify.
        unknowns: usize,
        /// Minimum number of distinct poses.
        needed: usize,
        /// The parameters of the model (none of them can be pinned down).
        params: Vec<String>,
    },
    /// A row is far from the registered nominal model: a wrong value in the file.
    #[error(
        "{} more than {limit_mm} mm from the registered nominal model (row {} of the data: {:.1} mm; the median row is {median_mm:.2} mm off){}",
        if rows.len() == 1 { "one row lies".to_string() } else { format!("{} rows lie", rows.len()) },
        rows[0].0 + 1,
        rows[0].1,
        far_rows_advice(rows.len(), *total, rows.iter().any(|r| outside_limits.contains(&r.0)))
    )]
    FarRows {
        /// Data row index (from 0) and distance, mm, largest first.
        rows: Vec<(usize, f64)>,
        /// The limit, mm.
        limit_mm: f64,
        /// Median distance of all rows, mm.
        median_mm: f64,
        /// Number of rows.
        total: usize,
        /// Rows (from 0) whose joint values are outside the model's limits.
        outside_limits: Vec<usize>,
    },
    /// The model cannot carry a registration.
    #[error("model '{0}': the first link must be 'base' with ops Tx Ty Tz Rz Ry Rx")]
    NoBaseLink(String),
    /// Mismatched inputs.
    #[error("{0}")]
    Input(String),
}

/// What to do about rows far from the registered nominal model (`n` of `total`).
pub fn far_rows_advice(n: usize, total: usize, outside_limits: bool) -> &'static str {
    if outside_limits {
        ": some of these rows also have joint values outside the model's limits, so a joint value is probably wrong; check the joint columns of those rows"
    } else if 2 * n > total {
        ": most rows are off, so the model does not fit the data at all; check the measuring tool (--tool-offset, --fit-tool-start), the joint order and units"
    } else {
        ": check those rows for a mistyped or misplaced value (a stray space, a wrong column), or remove them"
    }
}

/// Settings of the pipeline.
#[derive(Debug, Clone)]
pub struct CalibrationOptions {
    /// Parameters held at their start values, never identified (`--fix`), by name.
    pub fix: Vec<String>,
    /// Parameters the analysis never removes (`--free`), by name.
    pub free: Vec<String>,
    /// Identify exactly these parameters (extended indices), without the analysis choosing:
    /// used to refit a chosen model on other data (cross-validation folds).
    pub identify_only: Option<Vec<usize>>,
    /// Rows whose residual lies more than this many scaled MADs from the median are outliers
    /// (`--outlier-mad`, 5).
    pub outlier_mad: f64,
    /// A row farther than this from the registered nominal model is an error, mm (50).
    pub far_row_mm: f64,
    /// Removal-loop settings.
    pub analysis: AnalysisOptions,
    /// Levenberg-Marquardt settings.
    pub lm: LmOptions,
    /// Run LM at every step of the removal loop (for the table); otherwise only on the reduced
    /// model.
    pub table_lm: bool,
    /// Orientation rows (full-pose data): weight in mm per rad, unless `weight_by_std`.
    pub mm_per_rad: f64,
    /// Weight position rows by 1/σ (mm) and orientation rows by 1/σ (rad) from the data's
    /// standard deviations instead of `mm_per_rad`.
    pub weight_by_std: bool,
    /// Start from a tool translation fitted together with the registration (for data whose
    /// measuring tool is unknown) instead of the model's nominal tool.
    pub fit_tool_start: bool,
}

impl Default for CalibrationOptions {
    fn default() -> Self {
        CalibrationOptions {
            fix: Vec::new(),
            free: Vec::new(),
            identify_only: None,
            outlier_mad: 5.0,
            far_row_mm: 50.0,
            analysis: AnalysisOptions::default(),
            lm: LmOptions::default(),
            table_lm: true,
            mm_per_rad: 1000.0,
            weight_by_std: false,
            fit_tool_start: false,
        }
    }
}

/// Position measurements in the device frame.
#[derive(Debug, Clone, Copy)]
pub struct Data<'a> {
    /// Joint values, rad.
    pub joints: &'a [[f64; 6]],
    /// Measured positions, mm.
    pub measured: &'a [Vector3<f64>],
    /// Optional per-coordinate standard deviations, mm.
    pub sigma: Option<&'a [Vector3<f64>]>,
}

/// One row of the Table 4.1-style report.
#[derive(Debug, Clone, Serialize)]
pub struct TableRow {
    /// Number of identified parameters.
    pub n_params: usize,
    /// Condition number of the scaled Jacobian.
    pub k: f64,
    /// Parameter removed after this row.
    pub removed: Option<String>,
    /// LM iterations with this parameter set (when run).
    pub lm_iterations: Option<usize>,
    /// LM termination with this parameter set (when run).
    pub termination: Option<Termination>,
    /// Residual statistics against the measurements after LM, mm (when run).
    pub residual: Option<ErrorStats>,
    /// Null directions the run's steps left out ([`TABLE_NULL_REL_TOL`]; when run): the
    /// exact redundancies of the unreduced model, 0 for the reduced one.
    pub null_directions_ignored: Option<usize>,
}

/// The result of a calibration.
#[derive(Debug, Clone)]
pub struct Calibration {
    /// The model (nominal values include the measuring tool).
    pub model: Model,
    /// Rigid registration: device ← robot world, of the nominal model.
    pub registration: Pose,
    /// The identifiability analysis.
    pub analysis: Analysis,
    /// Table 4.1-style rows.
    pub table: Vec<TableRow>,
    /// LM on the full (unreduced) model, when the table was computed.
    pub full: Option<LmResult>,
    /// LM on the reduced model (parameters relative to the registration).
    pub reduced: LmResult,
    /// Final parameter values with the registration folded into the base (device frame).
    pub params: Vec<f64>,
    /// Nominal parameters with only the registration folded in ("before calibration").
    pub registered_nominal: Vec<f64>,
    /// Residual statistics of the registered nominal model against the measurements, mm.
    pub before: ErrorStats,
    /// Warnings for the report (joint values outside limits …).
    pub warnings: Vec<String>,
    /// Information matrix `JᵀWJ/s²` over all parameters at the result (see
    /// [`crate::identification::information_matrix`]), for uncertainty propagation.
    pub information: Option<nalgebra::DMatrix<f64>>,
    /// Names of the parameters beyond the model's (extra reflectors' `px6@NAME` …).
    pub extra_names: Vec<String>,
    /// Reflector names in tool order (empty: one reflector).
    pub point_names: Vec<String>,
    /// Orientation errors of the registered start model, degrees (full-pose data).
    pub before_orientation_deg: Option<AngleStats>,
    /// Orientation errors after calibration, degrees (full-pose data).
    pub after_orientation_deg: Option<AngleStats>,
    /// Weighting of the orientation rows, as a sentence for reports.
    pub weighting: Option<String>,
    /// What the data cannot determine, parameter by parameter, in terms of the poses.
    pub unidentified: Vec<Unidentified>,
    /// Sentences about the poses that explain the removals (tool orientation range, joints
    /// that barely move).
    pub pose_notes: Vec<String>,
    /// Rows whose residual after the fit is an outlier (row indices of the data given).
    pub outliers: Vec<Outlier>,
    /// Distinct poses of the data.
    pub distinct_poses: usize,
}

/// A parameter the calibration did not identify, and why.
#[derive(Debug, Clone, Serialize)]
pub struct Unidentified {
    /// Parameter name.
    pub param: String,
    /// The identified parameters it cannot be separated from (its share of the invisible
    /// direction).
    pub partners: Vec<String>,
    /// Why, in words.
    pub reason: String,
    /// The value it keeps: `registration`, `nominal` or `start (--fix)`.
    pub held_at: String,
}

/// A row whose residual is far outside the others'.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Outlier {
    /// Row index in the data (from 0).
    pub row: usize,
    /// 3-D residual after the fit, mm.
    pub residual_mm: f64,
    /// Largest |coordinate − median| / (1.4826 · MAD) of its residual.
    pub score: f64,
}

impl Calibration {
    /// Name of a parameter of the extended vector.
    pub fn param_name(&self, i: usize) -> &str {
        let n = self.model.n_params();
        if i < n {
            &self.model.param_names[i]
        } else {
            &self.extra_names[i - n]
        }
    }

    /// tool0 → reflector offset (mm, tool0 coordinates) of each named reflector, from the final
    /// parameters.
    pub fn point_offsets(&self) -> Vec<(String, [f64; 3])> {
        let Ok(tcp) = self.model.tcp_translation_params() else {
            return Vec::new();
        };
        let flange = &self.model.flange;
        let n = self.model.n_params();
        self.point_names
            .iter()
            .enumerate()
            .map(|(k, name)| {
                let idx: [usize; 3] = if k == 0 {
                    tcp
                } else {
                    [n + 3 * (k - 1), n + 3 * (k - 1) + 1, n + 3 * (k - 1) + 2]
                };
                (
                    name.clone(),
                    flange.tool0_from_link([
                        self.params[idx[0]],
                        self.params[idx[1]],
                        self.params[idx[2]],
                    ]),
                )
            })
            .collect()
    }
}

/// Measurements for [`calibrate_poses`]: positions, optionally orientations and reflector
/// names.
#[derive(Debug, Clone, Copy)]
pub struct PoseData<'a> {
    /// Joint values, rad.
    pub joints: &'a [[f64; 6]],
    /// Measured positions in the device frame, mm.
    pub measured: &'a [Vector3<f64>],
    /// Per-coordinate standard deviations, mm.
    pub sigma: Option<&'a [Vector3<f64>]>,
    /// Measured orientations in the device frame (full-pose data).
    pub orientations: Option<&'a [Matrix3<f64>]>,
    /// Standard deviations of the orientation angles, rad.
    pub sigma_rot: Option<&'a [Vector3<f64>]>,
    /// Reflector name of every row (several reflectors per pose).
    pub points: Option<&'a [String]>,
}

impl<'a> From<&Data<'a>> for PoseData<'a> {
    fn from(d: &Data<'a>) -> Self {
        PoseData {
            joints: d.joints,
            measured: d.measured,
            sigma: d.sigma,
            orientations: None,
            sigma_rot: None,
            points: None,
        }
    }
}

impl<'a> PoseData<'a> {
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.joints.len()
    }

    /// True when there are no rows.
    pub fn is_empty(&self) -> bool {
        self.joints.is_empty()
    }
}

/// Owned subset of pose data (rows picked by index), e.g. a hold-out split.
#[derive(Debug, Clone, Default)]
pub struct PoseSet {
    /// Joint values, rad.
    pub joints: Vec<[f64; 6]>,
    /// Measured positions, mm.
    pub measured: Vec<Vector3<f64>>,
    /// Position standard deviations, mm.
    pub sigma: Option<Vec<Vector3<f64>>>,
    /// Measured orientations.
    pub orientations: Option<Vec<Matrix3<f64>>>,
    /// Orientation standard deviations, rad.
    pub sigma_rot: Option<Vec<Vector3<f64>>>,
    /// Reflector names.
    pub points: Option<Vec<String>>,
}

impl PoseSet {
    /// The rows `idx` of `d`.
    pub fn pick(d: &PoseData<'_>, idx: &[usize]) -> PoseSet {
        fn sel<T: Clone>(v: &[T], idx: &[usize]) -> Vec<T> {
            idx.iter().map(|&i| v[i].clone()).collect()
        }
        PoseSet {
            joints: sel(d.joints, idx),
            measured: sel(d.measured, idx),
            sigma: d.sigma.map(|v| sel(v, idx)),
            orientations: d.orientations.map(|v| sel(v, idx)),
            sigma_rot: d.sigma_rot.map(|v| sel(v, idx)),
            points: d.points.map(|v| sel(v, idx)),
        }
    }

    /// A borrowed view.
    pub fn view(&self) -> PoseData<'_> {
        PoseData {
            joints: &self.joints,
            measured: &self.measured,
            sigma: self.sigma.as_deref(),
            orientations: self.orientations.as_deref(),
            sigma_rot: self.sigma_rot.as_deref(),
            points: self.points.as_deref(),
        }
    }
}

/// A random hold-out split of `m` rows: `(train, test)` indices (sorted), `round(fraction·m)`
/// rows held out, reproducible from `seed` (SplitMix64 + Fisher-Yates; independent of the
/// `rand` crate's version).
pub fn holdout_split(m: usize, fraction: f64, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let mut idx: Vec<usize> = (0..m).collect();
    let mut state = seed;
    let mut next = || {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    for i in (1..m).rev() {
        let j = (next() % (i as u64 + 1)) as usize;
        idx.swap(i, j);
    }
    let k = ((fraction.clamp(0.0, 1.0) * m as f64).round() as usize).min(m);
    let mut test = idx[..k].to_vec();
    let mut train = idx[k..].to_vec();
    test.sort_unstable();
    train.sort_unstable();
    (train, test)
}

/// Held-out (or any) accuracy of a parameter vector (extended, device frame) on pose data.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Evaluation {
    /// 3-D position distances, mm.
    pub position: ErrorStats,
    /// Orientation error angles (|log(R_meas·R_predᵀ)|), degrees.
    pub orientation_deg: Option<AngleStats>,
}

/// Distances between measured and predicted poses of `data` for `params` of `cal`'s extended
/// vector in the device frame (registration folded in, as [`Calibration::params`]). Rows whose
/// reflector `cal` does not know are an error.
pub fn evaluate(
    cal: &Calibration,
    params: &[f64],
    data: &PoseData<'_>,
) -> Result<Evaluation, CalibrationError> {
    let (pos, rot) = row_errors(cal, params, data)?;
    Ok(evaluation_of(&pos, rot.as_deref()))
}

/// Tool index of every row (`None` when the data names no reflectors). Reflector 0 is the
/// first name of `names`.
fn tool_indices(
    model: &Model,
    names: &[String],
    data: &PoseData<'_>,
) -> Result<Option<Vec<usize>>, CalibrationError> {
    let Some(points) = data.points else {
        return Ok(None);
    };
    model
        .tcp_translation_params()
        .map_err(CalibrationError::Input)?;
    points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            names.iter().position(|n| n == p).ok_or_else(|| {
                CalibrationError::Input(format!(
                    "row {} names reflector '{p}', which the calibration does not have ({})",
                    i + 1,
                    names.join(", ")
                ))
            })
        })
        .collect::<Result<Vec<_>, _>>()
        .map(Some)
}

/// Extended parameter indices of the `Tx Ty Tz` of reflectors 1, 2, …
fn extra_tool_params(model: &Model, n_points: usize) -> Vec<[usize; 3]> {
    let n = model.n_params();
    (1..n_points.max(1))
        .map(|k| {
            let b = n + 3 * (k - 1);
            [b, b + 1, b + 2]
        })
        .collect()
}

/// Root-mean-square distance of points from their centroid, mm.
fn spread(p: &[Vector3<f64>]) -> f64 {
    if p.is_empty() {
        return 0.0;
    }
    let c = p.iter().sum::<Vector3<f64>>() / p.len() as f64;
    (p.iter().map(|x| (x - c).norm_squared()).sum::<f64>() / p.len() as f64).sqrt()
}

/// Refuses data whose scale cannot match the model: positions in metres read as mm, or joints
/// in radians read as degrees.
/// Poses per task of the parallel passes below (fewer are not worth a task).
const PAR_POSES: usize = 256;

/// The predicted positions of the first `m` rows, computed in parallel (each row's numbers are
/// its own: the same as one after the other).
fn par_positions(ev: &crate::identification::RowEvaluator<'_>, m: usize) -> Vec<Vector3<f64>> {
    use rayon::prelude::*;
    (0..m)
        .into_par_iter()
        .with_min_len(PAR_POSES)
        .map(|i| ev.pose(i).t)
        .collect()
}

fn check_units(
    model: &Model,
    params: &[f64],
    joints: &[[f64; 6]],
    qsc: &[crate::kinematics::JointSinCos],
    measured: &[Vector3<f64>],
) -> Result<(), CalibrationError> {
    let chain = model.prepare(params);
    let nominal: Vec<Vector3<f64>> = {
        use rayon::prelude::*;
        joints
            .par_iter()
            .zip(qsc)
            .with_min_len(PAR_POSES)
            .map(|(q, sc)| chain.fk_from_table(&Pose::identity(), q, Some(sc)).t)
            .collect()
    };
    let (sn, sm) = (spread(&nominal), spread(measured));
    if sn > 10.0 && sm < 0.01 * sn {
        return Err(CalibrationError::Input(format!(
            "the measured positions spread over only {sm:.3} mm (RMS about their centre) while the model predicts {sn:.1} mm for these joints: the positions look like metres read as millimetres; give --length-unit m"
        )));
    }
    if sm > 10.0 && sn < 0.01 * sm {
        return Err(CalibrationError::Input(format!(
            "the model's predicted points spread over only {sn:.3} mm while the measurements spread over {sm:.1} mm: the joints look like radians read as degrees (give --joint-unit rad), or the lengths like mm read as metres"
        )));
    }
    // Radians read as degrees: every joint value lies within the limits expressed in radians
    // but read as degrees (±7 "degrees" for ±400°), so the model barely moves while the
    // measured points spread over the workspace.
    let max_q = joints.iter().flatten().fold(0.0f64, |a, q| a.max(q.abs()));
    let max_limit = model
        .joint_limits_rad
        .iter()
        .fold(0.0f64, |a, (lo, hi)| a.max(lo.abs()).max(hi.abs()));
    if joints.len() >= 3 && max_q <= 1.001 * max_limit.to_radians() && sm > 10.0 && sm > 3.0 * sn {
        return Err(CalibrationError::Input(format!(
            "every joint value lies within ±{:.2} degrees while the measured positions spread over {sm:.1} mm (the model predicts {sn:.1} mm): the joints look like radians read as degrees; give --joint-unit rad",
            max_q.to_degrees()
        )));
    }
    if sm > 100.0 * sn.max(1e-9) && sn > 10.0 {
        return Err(CalibrationError::Input(format!(
            "the measured positions spread over {sm:.1} mm, 100× more than the model predicts ({sn:.1} mm): positions in µm, or mm read as metres (--length-unit)?"
        )));
    }
    Ok(())
}

/// Alternates Kabsch registration and linear least squares for the TCP translation(s) from
/// `params`: returns the parameters with the fitted translations and the registration.
fn fit_tool_and_registration(
    problem: &PoseProblem<'_>,
    params: &[f64],
    tcp: [usize; 3],
    n_tools: usize,
) -> (Vec<f64>, Pose) {
    let m = problem.joints.len();
    let nt = problem.n_total();
    let mut p = params.to_vec();
    let tool_cols = |k: usize| -> [usize; 3] {
        match problem.tools {
            Some(t) if k > 0 => t.extra[k - 1],
            _ => tcp,
        }
    };
    let tool_of = |i: usize| problem.tools.map(|t| t.tool_of_row[i]).unwrap_or(0);
    let identity = PoseProblem {
        pre: Pose::identity(),
        ..*problem
    };
    let mut reg = Pose::identity();
    let mut row = Vec::new();
    for _ in 0..30 {
        let mut ev = identity.evaluator(&p);
        let pts: Vec<Vector3<f64>> = (0..m).map(|i| ev.pose(i).t).collect();
        reg = kabsch(&pts, problem.measured);
        let inv = reg.inverse();
        let mut sums = vec![Vector3::zeros(); n_tools.max(1)];
        let mut counts = vec![0usize; n_tools.max(1)];
        for i in 0..m {
            let k = tool_of(i);
            let c = tool_cols(k);
            let pose = ev.row_jacobian(i, false, &mut row);
            // Columns of the tool translations = the TCP frame's axes B; p = A + B·t.
            let b = Matrix3::from_fn(|r, j| row[r * nt + c[j]]);
            let t = Vector3::new(p[c[0]], p[c[1]], p[c[2]]);
            let a = pose.t - b * t;
            sums[k] += b.transpose() * (inv.transform_point(&problem.measured[i]) - a);
            counts[k] += 1;
        }
        let mut change: f64 = 0.0;
        for k in 0..n_tools.max(1) {
            if counts[k] == 0 {
                continue;
            }
            let t = sums[k] / counts[k] as f64;
            let c = tool_cols(k);
            for j in 0..3 {
                change = change.max((p[c[j]] - t[j]).abs());
                p[c[j]] = t[j];
            }
        }
        if change < 1e-6 {
            break;
        }
    }
    let ev = identity.evaluator(&p);
    let pts: Vec<Vector3<f64>> = (0..m).map(|i| ev.pose(i).t).collect();
    reg = if m > 0 {
        kabsch(&pts, problem.measured)
    } else {
        reg
    };
    (p, reg)
}

/// Stall test of the identifiability table's Levenberg-Marquardt runs on the unreduced models
/// ([`LmOptions::stall_window`], [`LmOptions::stall_rel_tol`]): stop when the cost fell by
/// less than a relative 1e-9 over 3 accepted iterations.
pub const TABLE_STALL: (usize, f64) = (3, 1e-9);

/// Null-direction threshold of the identifiability table's Levenberg-Marquardt runs
/// ([`LmOptions::null_rel_tol`]): their steps leave out the singular directions of the scaled
/// Jacobian with `σ_i < 1e-10 · σ_max`. The unreduced models' exact redundancies sit at
/// `σ_max/σ_i ≈ 1e13–1e15` (rounding of a zero), the kept models at k ≈ 1e1–1e2 and the
/// poorly-determined-but-not-redundant ones well below 1e10: without it those runs creep
/// along a curved valley of first-order-redundant parameters (px5/theta5, pz5/alpha5) to the
/// iteration limit, their figures an artefact of where the limit stops them.
pub const TABLE_NULL_REL_TOL: f64 = 1e-10;

/// Runs the whole calibration on position, full-pose and/or multi-reflector data.
///
/// With orientations the model must carry the tool orientation
/// ([`Model::with_tool_orientation`]; added here when missing). The result's parameter
/// vectors are extended by the extra reflectors' translations ([`Calibration::param_name`]).
pub fn calibrate_poses(
    model: &Model,
    data: &PoseData<'_>,
    opts: &CalibrationOptions,
) -> Result<Calibration, CalibrationError> {
    let m = data.joints.len();
    let len_ok = |l: Option<usize>| l.is_none_or(|l| l == m);
    if data.measured.len() != m
        || !len_ok(data.sigma.map(|s| s.len()))
        || !len_ok(data.orientations.map(|s| s.len()))
        || !len_ok(data.sigma_rot.map(|s| s.len()))
        || !len_ok(data.points.map(|s| s.len()))
    {
        return Err(CalibrationError::Input(format!(
            "{} joint rows but {} measured points (or orientations / reflector names of another length)",
            m,
            data.measured.len()
        )));
    }
    let mut model = model.clone();
    if data.orientations.is_some() {
        model = model
            .with_tool_orientation()
            .map_err(CalibrationError::Input)?;
    }
    let model = model;
    base_params(&model)?;
    let n = model.n_params();
    // Reflector names in order of first appearance.
    let mut point_names: Vec<String> = Vec::new();
    if let Some(pts) = data.points {
        for p in pts {
            if !point_names.contains(p) {
                point_names.push(p.clone());
            }
        }
    }
    let tools = tool_indices(&model, &point_names, data)?;
    let extra = extra_tool_params(&model, point_names.len());
    let tcp = model
        .tcp_translation_params()
        .map_err(CalibrationError::Input)?;
    let mut extra_names = Vec::new();
    for name in point_names.iter().skip(1) {
        for &t in &tcp {
            extra_names.push(format!("{}@{name}", model.param_names[t]));
        }
    }
    let nt = n + extra_names.len();
    let orient = data.orientations.is_some();
    let rows_per_pose = if orient { 6 } else { 3 };
    let (group, distinct) = pose_groups(data.joints);
    // Repeated rows (the same pose, and reflector, measured again) add no equations.
    let distinct_rows = distinct_measurements(&group, data.points);
    let unknowns = if orient {
        nt
    } else {
        nt.saturating_sub(3).max(1)
    };
    if rows_per_pose * distinct_rows < unknowns && rows_per_pose * m >= unknowns {
        return Err(CalibrationError::RepeatedPoses {
            rows: m,
            distinct: distinct_rows,
            equations: rows_per_pose * distinct_rows,
            unknowns,
            needed: unknowns.div_ceil(rows_per_pose),
            params: model.param_names.clone(),
        });
    }
    if rows_per_pose * distinct_rows < unknowns {
        return Err(CalibrationError::TooFewEquations {
            poses: distinct_rows,
            equations: rows_per_pose * distinct_rows,
            unknowns,
            needed: unknowns.div_ceil(rows_per_pose),
        });
    }
    let mut warnings = Vec::new();
    if distinct_rows < m {
        warnings.push(format!(
            "{} of the {m} rows repeat an earlier pose; they are used as independent measurements, so the reported standard deviations are optimistic (--average-repeats merges them into their mean, with the σ of the mean); hold-out and folds keep every pose on one side",
            m - distinct_rows
        ));
    }
    let outside: Vec<usize> = data
        .joints
        .iter()
        .enumerate()
        .filter(|(_, q)| !model.within_limits(*q, 1e-9))
        .map(|(i, _)| i + 1)
        .collect();
    if !outside.is_empty() {
        warnings.push(format!(
            "{} poses have joint values outside the model's limits (data rows {:?}, counted from 1); check the joint order and units (--joint-unit)",
            outside.len(),
            &outside[..outside.len().min(10)]
        ));
    }
    // The joints' sines and cosines, once for the passes over the rows below.
    let qsc = joint_sin_cos(data.joints);
    if opts.identify_only.is_none() {
        check_units(&model, &model.nominal, data.joints, &qsc, data.measured)?;
    }

    // Orientation weights.
    let (pos_sigma, per_pose_w, rot_w, analysis_w, weighting) = if orient && opts.weight_by_std {
        let (Some(sp), Some(sr)) = (data.sigma, data.sigma_rot) else {
            return Err(CalibrationError::Input(
                "weighting by standard deviations needs sx,sy,sz and srx,sry,srz columns".into(),
            ));
        };
        let rms3 = |v: &Vector3<f64>| (v.norm_squared() / 3.0).sqrt();
        let w: Vec<f64> = sr.iter().map(|s| 1.0 / rms3(s)).collect();
        let mut ratio: Vec<f64> = sp.iter().zip(sr).map(|(a, b)| rms3(a) / rms3(b)).collect();
        ratio.sort_by(f64::total_cmp);
        let med = ratio[ratio.len() / 2];
        (
            Some(sp),
            Some(w),
            1.0,
            med,
            Some(format!(
                "positions by 1/σ (mm), orientations by 1/σ (rad) from the data (median ratio {med:.1} mm/rad)"
            )),
        )
    } else if orient {
        (
            data.sigma,
            None,
            opts.mm_per_rad,
            opts.mm_per_rad,
            Some(format!(
                "orientation rows weighted {} mm per rad",
                opts.mm_per_rad
            )),
        )
    } else {
        (data.sigma, None, 1.0, 1.0, None)
    };
    let mut start = model.nominal.clone();
    for _ in &extra {
        for &t in &tcp {
            start.push(model.nominal[t]);
        }
    }
    let mut problem = PoseProblem {
        model: &model,
        pre: Pose::identity(),
        joints: data.joints,
        measured: data.measured,
        sigma: pos_sigma,
        orientation: data.orientations.map(|o| OrientationData {
            measured: o,
            weight: rot_w,
            per_pose: per_pose_w.as_deref(),
        }),
        tools: tools.as_ref().map(|t| ToolAssignment {
            tool_of_row: t,
            extra: &extra,
            tcp,
        }),
        compliance: None,
    };
    let registration = if opts.fit_tool_start {
        let (p, reg) = fit_tool_and_registration(&problem, &start, tcp, point_names.len());
        start = p;
        reg
    } else {
        // Without the sine/cosine table: the analysis below sees this registration, and which
        // of two exactly redundant parameters it removes first is decided by rounding.
        let ev = problem.evaluator(&start);
        let pts = par_positions(&ev, m);
        kabsch(&pts, data.measured)
    };
    problem.pre = registration;
    if let Some(o) = data.orientations {
        // Start the tool orientation at the least-squares rotation C with R_meas ≈ R_pred·C.
        let mut sum = Matrix3::zeros();
        let ev = problem.evaluator(&start);
        for (i, r) in o.iter().enumerate() {
            sum += ev.pose(i).r.transpose() * r;
        }
        let c = nearest_rotation(&sum);
        let idx: Vec<usize> = Model::TOOL_ORIENTATION_PARAMS
            .iter()
            .filter_map(|n| model.param_index(n))
            .collect();
        let cur = Pose::from_xyz_zyx(
            Vector3::zeros(),
            start[idx[0]],
            start[idx[1]],
            start[idx[2]],
        );
        let new = Pose {
            r: cur.r * c,
            t: Vector3::zeros(),
        };
        let (rz, ry, rx) = new.zyx_angles();
        start[idx[0]] = rz;
        start[idx[1]] = ry;
        start[idx[2]] = rx;
    }
    // The registration carries the start's base: device ← robot base as one transform, and the
    // base parameters start at zero (identity) in its frame. Whatever base the model file
    // starts from, the registration and the fit are then the same (Kabsch is equivariant).
    let base_idx = base_params(&model)?;
    let registration = registration.compose(&base_pose(&model, &start)?);
    for &b in &base_idx {
        start[b] = 0.0;
    }
    // The start (nominal with the fitted tool) is the model's nominal from here on (the base
    // keeps the file's values: the written nominal is the user's).
    let mut start_model = model.clone();
    start_model.nominal = start[..n].to_vec();
    for &b in &base_idx {
        start_model.nominal[b] = model.nominal[b];
    }
    // The measuring tool (tool0 coordinates) follows a fitted start of the TCP translation, so
    // the written model stays consistent (SPEC §2.2).
    start_model.measurement_tool_mm =
        start_model
            .flange
            .tool0_from_link([start[tcp[0]], start[tcp[1]], start[tcp[2]]]);
    let model = start_model;
    let problem = PoseProblem {
        model: &model,
        pre: registration,
        ..problem
    };
    let registered_nominal = fold_into_base(&model, &registration, &start)?;
    let (res0, rot0) = problem.residuals_with(&start, Some(&qsc));
    let d0: Vec<f64> = res0.iter().map(|r| r.norm()).collect();
    let before = ErrorStats::from_distances(&d0);
    // A far row pulls the registration towards itself: judge the rows against a registration
    // of the rows within the limit (or within 3× the median), refitted once.
    // Several reflectors: the extra ones start at the first one's offset, not at a nominal of
    // their own, so rows are judged with every reflector's offset fitted (alternating Kabsch
    // and least squares) — a row is far when no offset of its reflector brings it close.
    let d0_check: Vec<f64> = if point_names.len() > 1 && !opts.fit_tool_start {
        let chain = PoseProblem {
            pre: Pose::identity(),
            ..problem
        };
        let mut full_start = start.clone();
        for &b in &base_idx {
            full_start[b] = model.nominal[b];
        }
        let (p, reg) = fit_tool_and_registration(&chain, &full_start, tcp, point_names.len());
        (0..m)
            .map(|i| (data.measured[i] - reg.transform_point(&chain.predict_pose(&p, i).t)).norm())
            .collect()
    } else {
        d0.clone()
    };
    let d0 = d0_check;
    let d_far = if d0.iter().any(|d| d.is_nan() || *d > opts.far_row_mm) {
        let lim = opts.far_row_mm.max(3.0 * median(&d0));
        let ok: Vec<usize> = (0..m).filter(|&i| d0[i] <= lim).collect();
        if ok.len() >= 3 && ok.len() < m && point_names.len() <= 1 {
            let chain = PoseProblem {
                pre: Pose::identity(),
                ..problem
            };
            let pts: Vec<Vector3<f64>> = ok
                .iter()
                .map(|&i| chain.predict_pose(&start, i).t)
                .collect();
            let meas: Vec<Vector3<f64>> = ok.iter().map(|&i| data.measured[i]).collect();
            let reg = kabsch(&pts, &meas);
            (0..m)
                .map(|i| {
                    (data.measured[i] - reg.transform_point(&chain.predict_pose(&start, i).t))
                        .norm()
                })
                .collect()
        } else {
            d0.clone()
        }
    } else {
        d0.clone()
    };
    let mut far: Vec<(usize, f64)> = d_far
        .iter()
        .enumerate()
        .filter(|(_, d)| d.is_nan() || **d > opts.far_row_mm)
        .map(|(i, d)| (i, *d))
        .collect();
    if !far.is_empty() {
        far.sort_by(|a, b| b.1.total_cmp(&a.1));
        return Err(CalibrationError::FarRows {
            rows: far,
            limit_mm: opts.far_row_mm,
            median_mm: median(&d_far),
            total: m,
            outside_limits: outside.iter().map(|r| r - 1).collect(),
        });
    }
    let deg_stats = |r: &[Vector3<f64>]| {
        AngleStats::from_angles_deg(&r.iter().map(|e| e.norm().to_degrees()).collect::<Vec<_>>())
    };
    let before_orientation_deg = rot0.as_deref().map(deg_stats);

    let label = |p: usize| -> String {
        if p < n {
            model.param_names[p].clone()
        } else {
            extra_names[p - n].clone()
        }
    };
    let index_of = |name: &str, flag: &str| -> Result<usize, CalibrationError> {
        (0..nt).find(|&p| label(p) == name).ok_or_else(|| {
            CalibrationError::Input(format!(
                "{flag} {name}: no such parameter (the parameters are {})",
                (0..nt).map(label).collect::<Vec<_>>().join(", ")
            ))
        })
    };
    let fixed: Vec<usize> = opts
        .fix
        .iter()
        .map(|p| index_of(p, "--fix"))
        .collect::<Result<_, _>>()?;
    let keep: Vec<usize> = opts
        .free
        .iter()
        .map(|p| index_of(p, "--free"))
        .collect::<Result<_, _>>()?;
    if let Some(&p) = keep.iter().find(|p| fixed.contains(p)) {
        return Err(CalibrationError::Input(format!(
            "{} is given to both --fix and --free",
            label(p)
        )));
    }
    let candidates: Vec<usize> = (0..nt).filter(|p| !fixed.contains(p)).collect();
    if candidates.is_empty() {
        return Err(CalibrationError::Input(
            "--fix holds every parameter: nothing is left to identify".into(),
        ));
    }
    let analysis = match &opts.identify_only {
        None => analyse_pose_keeping(
            &problem,
            &start,
            &candidates,
            &keep,
            analysis_w,
            &opts.analysis,
        ),
        Some(only) => {
            // A given set: one step, no analysis (the caller chose it on other data).
            let mut free = only.clone();
            free.sort_unstable();
            Analysis {
                steps: vec![crate::identifiability::RemovalStep {
                    n_params: free.len(),
                    k: f64::NAN,
                    removed: None,
                    singular_values: vec![1.0],
                    partners: Vec::new(),
                }],
                removed: (0..nt).filter(|p| !only.contains(p)).collect(),
                no_effect: Vec::new(),
                scales: vec![0.0; nt],
                final_k: 0.0,
                stop: crate::identifiability::StopReason::ConditionReached,
                free,
            }
        }
    };
    if analysis.free.is_empty()
        || analysis
            .steps
            .iter()
            .all(|s| s.singular_values.first().is_none_or(|&v| v == 0.0))
    {
        return Err(CalibrationError::Input(format!(
            "nothing can be identified: the {distinct} distinct poses do not move the measured point with respect to any parameter (rank 0); measure poses with all joints moving"
        )));
    }
    if analysis.final_k > opts.analysis.k_max {
        warnings.push(format!(
            "the identified model keeps condition number {:.3e} (above {}): removing more parameters no longer helped, so some identified values are poorly determined by these poses; their standard deviations say how poorly",
            analysis.final_k, opts.analysis.k_max
        ));
    }
    let mut table = Vec::new();
    let mut full = None;
    let mut reduced = None;
    let all: Vec<usize> = candidates.clone();
    // The runs are independent: in parallel on rayon's pool (each one's numbers do not depend
    // on the thread count; the rows keep their order).
    let n_steps = analysis.steps.len();
    // The table's runs start where the reduced one does, over subsets of `all`: one pass at
    // the start serves their first iterations.
    let shared = (opts.table_lm && n_steps > 1).then(|| StartSystem::new(&problem, &start, &all));
    // The reduced run's passes also accumulate every column's normal equations: the
    // information matrix at its result needs no pass of its own.
    let info_cols: Vec<usize> = (0..nt).collect();
    let with_info = opts.identify_only.is_none();
    let mut final_normal = None;
    let runs: Vec<Option<(LmResult, Option<nalgebra::DMatrix<f64>>)>> = {
        use rayon::prelude::*;
        (0..n_steps)
            .into_par_iter()
            .map(|i| {
                let last = i + 1 == n_steps;
                let set: Vec<usize> = if last {
                    analysis.free.clone()
                } else {
                    all.iter()
                        .copied()
                        .filter(|p| !analysis.removed[..i.min(analysis.removed.len())].contains(p))
                        .collect()
                };
                // The table's runs before the last have exact redundancies: their steps leave
                // out the null directions (TABLE_NULL_REL_TOL) and they converge in a few
                // iterations, with the stall test (TABLE_STALL) as a safety stop; the reduced
                // model's run is the result and runs with the options as given.
                if last && with_info {
                    Some(levenberg_marquardt_with_information(
                        &problem,
                        &start,
                        &set,
                        &opts.lm,
                        &info_cols,
                        Some(&qsc),
                    ))
                } else if last {
                    Some((
                        levenberg_marquardt_pose(&problem, &start, &set, &opts.lm),
                        None,
                    ))
                } else if opts.table_lm {
                    let table_opts = LmOptions {
                        stall_window: TABLE_STALL.0,
                        stall_rel_tol: TABLE_STALL.1,
                        null_rel_tol: TABLE_NULL_REL_TOL,
                        // The table shows residuals only (and these models' JᵀJ is singular).
                        std_dev: false,
                        ..opts.lm
                    };
                    Some((
                        match &shared {
                            Some(sh) => levenberg_marquardt_shared(&problem, sh, &set, &table_opts),
                            None => levenberg_marquardt_pose(&problem, &start, &set, &table_opts),
                        },
                        None,
                    ))
                } else {
                    None
                }
            })
            .collect()
    };
    for (i, (step, run)) in analysis.steps.iter().zip(runs).enumerate() {
        let last = i + 1 == n_steps;
        let lm = run.map(|(lm, g)| {
            if last {
                final_normal = g;
            }
            lm
        });
        table.push(TableRow {
            n_params: step.n_params,
            k: step.k,
            removed: step.removed.map(label),
            lm_iterations: lm.as_ref().map(|r| r.iterations),
            termination: lm.as_ref().map(|r| r.termination),
            residual: lm.as_ref().map(|r| r.final_error()),
            null_directions_ignored: lm.as_ref().map(|r| r.null_directions),
        });
        if i == 0 && opts.table_lm {
            full = lm.clone();
        }
        if last {
            reduced = lm;
        }
    }
    let reduced =
        reduced.ok_or_else(|| CalibrationError::Input("the analysis produced no step".into()))?;
    // Base parameters the analysis removed are set by the registration: re-register the
    // calibrated chain (Kabsch) and refit, while that lowers the cost.
    let (registration, reduced) = if base_idx.iter().any(|b| !reduced.free.contains(b)) {
        // (The run's normal equations are not at the refit's result.)
        final_normal = None;
        refine_registration(&problem, registration, reduced, &base_idx, &opts.lm)
    } else {
        (registration, reduced)
    };
    let problem = PoseProblem {
        pre: registration,
        ..problem
    };
    let params = fold_into_base(&model, &registration, &reduced.params)?;
    let after_orientation_deg = reduced.orientation_residuals.as_deref().map(deg_stats);
    let outliers = if opts.identify_only.is_some() {
        Vec::new()
    } else {
        find_outliers(
            &reduced.residuals,
            reduced.orientation_residuals.as_deref(),
            opts.outlier_mad,
        )
    };
    let (unidentified, pose_notes) = if opts.identify_only.is_some() {
        (Vec::new(), Vec::new())
    } else {
        explain(
            &problem,
            &start,
            &analysis,
            &candidates,
            &fixed,
            &base_idx,
            &qsc,
            analysis_w,
            &opts.analysis,
            &label,
        )
    };
    // Information in the device frame of the folded parameters: the registration is a rigid
    // rotation of the rows, which leaves JᵀJ unchanged for every non-base column.
    // A refit of a given set (cross-validation folds) needs only the parameters.
    let refit = opts.identify_only.is_some();
    let information = if refit {
        None
    } else {
        match final_normal {
            Some(g) => crate::identification::information_from_normal(
                &problem,
                g,
                &(
                    reduced.residuals.clone(),
                    reduced.orientation_residuals.clone(),
                ),
                reduced.free.len(),
            ),
            None => crate::identification::pose_information_matrix(
                &problem,
                &reduced.params,
                reduced.free.len(),
            ),
        }
        .map(|info| marginalise_extras(&info, n))
    };
    Ok(Calibration {
        information,
        model,
        registration,
        analysis,
        table,
        full,
        reduced,
        params,
        registered_nominal,
        before,
        warnings,
        extra_names,
        point_names,
        before_orientation_deg,
        after_orientation_deg,
        weighting,
        unidentified,
        pose_notes,
        outliers,
        distinct_poses: distinct,
    })
}

/// The information over the model's `n` parameters when the vector has more (extra
/// reflectors' offsets): the Schur complement `I_mm − I_me (I_ee + P)⁻¹ I_em`, the reflector
/// offsets marginalised with a prior of 1 mm (P = I/mm²), which keeps `I_ee + P` invertible
/// when the data cannot see an offset. Compensation needs the robot, not the reflectors.
fn marginalise_extras(info: &nalgebra::DMatrix<f64>, n: usize) -> nalgebra::DMatrix<f64> {
    let nt = info.nrows();
    if nt <= n {
        return info.clone();
    }
    let e = nt - n;
    let imm = info.view((0, 0), (n, n)).into_owned();
    let ime = info.view((0, n), (n, e)).into_owned();
    let mut iee = info.view((n, n), (e, e)).into_owned();
    for i in 0..e {
        iee[(i, i)] += 1.0;
    }
    match iee.cholesky() {
        Some(ch) => {
            let x = ch.solve(&ime.transpose());
            let s = imm - &ime * x;
            // Symmetric to rounding.
            (&s + s.transpose()) * 0.5
        }
        None => imm,
    }
}

/// Median of a slice (0 when empty).
pub fn median(v: &[f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mut w = v.to_vec();
    let k = w.len() / 2;
    let (_, m, _) = w.select_nth_unstable_by(k, f64::total_cmp);
    *m
}

/// Re-registers the calibrated chain onto the measurements (Kabsch, base remainder folded in)
/// and refits the same free parameters, while the cost falls: the base parameters the
/// analysis removed then hold the registration of the calibrated robot, not of the nominal.
fn refine_registration(
    problem: &PoseProblem<'_>,
    mut reg: Pose,
    mut best: LmResult,
    base: &[usize; 6],
    lm: &LmOptions,
) -> (Pose, LmResult) {
    let m = problem.joints.len();
    let mut best_cost = PoseProblem {
        pre: reg,
        ..*problem
    }
    .weighted_cost(&best.params);
    for _ in 0..5 {
        let mut x = best.params.clone();
        for &i in base {
            x[i] = 0.0;
        }
        let chain = PoseProblem {
            pre: Pose::identity(),
            ..*problem
        };
        let ev = chain.evaluator(&x);
        let pts: Vec<Vector3<f64>> = (0..m).map(|i| ev.pose(i).t).collect();
        let new_reg = kabsch(&pts, problem.measured);
        // The refit is kept only when it lowers the weighted cost (Kabsch fits positions
        // unweighted; with weights or orientation rows it may not).
        let trial = PoseProblem {
            pre: new_reg,
            ..*problem
        };
        let mut res = levenberg_marquardt_pose(&trial, &x, &best.free, lm);
        let c = trial.weighted_cost(&res.params);
        if c.is_nan() || c >= best_cost {
            break;
        }
        let rel = (best_cost - c) / best_cost.max(f64::MIN_POSITIVE);
        let mut history = std::mem::take(&mut best.history);
        let offset = best.iterations;
        history.extend(res.history.iter().skip(1).map(|h| IterationStats {
            iteration: h.iteration + offset,
            ..*h
        }));
        res.iterations += offset;
        res.history = history;
        reg = new_reg;
        best = res;
        best_cost = c;
        if rel < 1e-9 {
            break;
        }
    }
    (reg, best)
}

/// Rows whose residual lies more than `k` scaled MADs from the median in some coordinate:
/// for every coordinate (x, y, z and, with orientations, the three rotation-vector
/// components) the score is `|e − median| / (1.4826 · MAD)` (σ for Gaussian noise), and a row
/// is an outlier when its largest score exceeds `k`. Largest first.
pub fn find_outliers(pos: &[Vector3<f64>], rot: Option<&[Vector3<f64>]>, k: f64) -> Vec<Outlier> {
    let m = pos.len();
    if m < 4 || !k.is_finite() {
        return Vec::new();
    }
    let mut score = vec![0.0f64; m];
    let mut add = |vals: &[Vector3<f64>], floor: f64| {
        for c in 0..3 {
            let col: Vec<f64> = vals.iter().map(|v| v[c]).collect();
            let med = median(&col);
            let dev: Vec<f64> = col.iter().map(|v| (v - med).abs()).collect();
            let s = (1.4826 * median(&dev)).max(floor);
            for (i, d) in dev.iter().enumerate() {
                score[i] = score[i].max(d / s);
            }
        }
    };
    add(pos, 1e-9);
    if let Some(r) = rot {
        add(r, 1e-12);
    }
    let mut out: Vec<Outlier> = (0..m)
        .filter(|&i| score[i] > k)
        .map(|i| Outlier {
            row: i,
            residual_mm: pos[i].norm(),
            score: score[i],
        })
        .collect();
    out.sort_by(|a, b| b.score.total_cmp(&a.score));
    out
}

/// Largest angle between the measured frame's orientations over the poses and their mean
/// (nominal model), degrees.
fn orientation_spread_deg(
    problem: &PoseProblem<'_>,
    params: &[f64],
    qsc: &[crate::kinematics::JointSinCos],
) -> f64 {
    let m = problem.joints.len();
    let ev = problem.evaluator_with(params, Some(qsc));
    let rots: Vec<Matrix3<f64>> = {
        use rayon::prelude::*;
        (0..m)
            .into_par_iter()
            .with_min_len(PAR_POSES)
            .map(|i| ev.pose(i).r)
            .collect()
    };
    let mean = nearest_rotation(&rots.iter().sum::<Matrix3<f64>>());
    rots.iter()
        .map(|r| {
            let c = ((mean.transpose() * r).trace() - 1.0) / 2.0;
            c.clamp(-1.0, 1.0).acos().to_degrees()
        })
        .fold(0.0, f64::max)
}

/// The reasons the analysis gives for every parameter it removed, in terms of the poses, and
/// general notes on the poses.
#[allow(clippy::too_many_arguments)]
fn explain(
    problem: &PoseProblem<'_>,
    start: &[f64],
    analysis: &Analysis,
    candidates: &[usize],
    fixed: &[usize],
    base: &[usize; 6],
    qsc: &[crate::kinematics::JointSinCos],
    rot_weight: f64,
    opts: &AnalysisOptions,
    label: &dyn Fn(usize) -> String,
) -> (Vec<Unidentified>, Vec<String>) {
    let model = problem.model;
    let mut notes = Vec::new();
    let m = problem.joints.len();
    let spread = orientation_spread_deg(problem, start, qsc);
    let mut small_joints = Vec::new();
    for j in 0..6 {
        let (lo, hi) = problem
            .joints
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), q| {
                (a.min(q[j]), b.max(q[j]))
            });
        let span = (hi - lo).to_degrees();
        if m > 0 && span < 5.0 {
            small_joints.push(format!("joint {} moves by only {span:.2}°", j + 1));
        }
    }
    // Redundancies of the model itself: the same analysis on well-spread synthetic poses.
    let synth = crate::simulation::validation_joints(model, 200, 0x5EED);
    let zeros = vec![Vector3::zeros(); synth.len()];
    let eye = vec![Matrix3::identity(); synth.len()];
    let n_tools = problem.tools.map(|t| t.extra.len() + 1).unwrap_or(1);
    let tool_rows: Vec<usize> = (0..synth.len()).map(|i| i % n_tools).collect();
    let sp = PoseProblem {
        model,
        pre: problem.pre,
        joints: &synth,
        measured: &zeros,
        sigma: None,
        orientation: problem.orientation.map(|o| OrientationData {
            measured: &eye,
            weight: o.weight,
            per_pose: None,
        }),
        tools: problem.tools.map(|t| ToolAssignment {
            tool_of_row: &tool_rows,
            ..t
        }),
        compliance: None,
    };
    let structural = analyse_pose_keeping(&sp, start, candidates, &[], rot_weight, opts).removed;
    let tool_t: Vec<usize> = model
        .tcp_translation_params()
        .map(|t| t.to_vec())
        .unwrap_or_default();
    let mut out = Vec::new();
    let mut base_tool_pair = false;
    for &p in &analysis.removed {
        let step = analysis.steps.iter().find(|s| s.removed == Some(p));
        let all_partners: Vec<usize> = step.map(|s| s.partners.clone()).unwrap_or_default();
        let kept: Vec<usize> = all_partners
            .iter()
            .copied()
            .filter(|q| analysis.free.contains(q))
            .collect();
        let partners = if kept.is_empty() { all_partners } else { kept };
        let names: Vec<String> = partners.iter().map(|&q| label(q)).collect();
        let with = if names.is_empty() {
            String::new()
        } else {
            format!(" from {}", names.join(", "))
        };
        let reason = if analysis.no_effect.contains(&p) {
            "has no effect on the measured point (e.g. a rotation about an axis the measured point lies on)".to_string()
        } else if structural.contains(&p) {
            format!(
                "cannot be separated{with} whatever the poses (a redundancy of the model with this measuring setup)"
            )
        } else {
            let mut r = format!("these poses cannot separate it{with}");
            let involves_base_and_tool = (base[..3].contains(&p)
                && partners.iter().any(|q| tool_t.contains(q)))
                || (tool_t.contains(&p) && partners.iter().any(|q| base[..3].contains(q)));
            if spread < 5.0 && involves_base_and_tool {
                base_tool_pair = true;
                r.push_str(&format!(
                    ": the tool orientation varies by only {spread:.2}°"
                ));
            } else if !small_joints.is_empty() {
                r.push_str(&format!(": {}", small_joints.join(", ")));
            }
            r
        };
        out.push(Unidentified {
            param: label(p),
            partners: names,
            reason,
            held_at: if base.contains(&p) {
                "registration".into()
            } else {
                "nominal".into()
            },
        });
    }
    for &p in fixed {
        out.push(Unidentified {
            param: label(p),
            partners: Vec::new(),
            reason: "held by --fix".into(),
            held_at: "start (--fix)".into(),
        });
    }
    if spread < 5.0 {
        notes.push(if base_tool_pair {
            format!("the tool orientation varies by only {spread:.2}°: tool offset and base position cannot be separated; the base keeps the registration's value")
        } else {
            format!("the tool orientation varies by only {spread:.2}° over the poses")
        });
    }
    notes.extend(small_joints);
    (out, notes)
}

/// Re-identifies only the base (registration) and the measuring tool(s) of a calibration's
/// model on the same data — the usual "base + tool" baseline. Returns the parameters (extended,
/// device frame).
pub fn base_and_tool_fit(
    cal: &Calibration,
    data: &PoseData<'_>,
    opts: &CalibrationOptions,
) -> Result<Vec<f64>, CalibrationError> {
    let model = &cal.model;
    let mut free: Vec<usize> = base_params(model)?.to_vec();
    free.extend(
        model
            .tcp_translation_params()
            .map_err(CalibrationError::Input)?,
    );
    if data.orientations.is_some() {
        free.extend(
            Model::TOOL_ORIENTATION_PARAMS
                .iter()
                .filter_map(|n| model.param_index(n)),
        );
    }
    free.extend(model.n_params()..model.n_params() + cal.extra_names.len());
    free.retain(|p| !cal.analysis.no_effect.contains(p));
    let tools = tool_indices(model, &cal.point_names, data)?;
    let extra = extra_tool_params(model, cal.point_names.len());
    // The same weights as the calibration: 1/σ (positions mm, orientations rad) or mm per rad.
    let w: Option<Vec<f64>> = match (opts.weight_by_std, data.sigma_rot) {
        (true, Some(sr)) => Some(
            sr.iter()
                .map(|s| 1.0 / (s.norm_squared() / 3.0).sqrt())
                .collect(),
        ),
        _ => None,
    };
    let problem = PoseProblem {
        model,
        pre: Pose::identity(),
        joints: data.joints,
        measured: data.measured,
        sigma: if opts.weight_by_std { data.sigma } else { None },
        orientation: data.orientations.map(|o| OrientationData {
            measured: o,
            weight: opts.mm_per_rad,
            per_pose: w.as_deref(),
        }),
        tools: tools.as_ref().map(|t| ToolAssignment {
            tool_of_row: t,
            extra: &extra,
            tcp: model.tcp_translation_params().unwrap_or([0; 3]),
        }),
        compliance: None,
    };
    let res = levenberg_marquardt_pose(&problem, &cal.registered_nominal, &free, &opts.lm);
    Ok(res.params)
}

/// Parameter indices of the base link's `Tx Ty Tz Rz Ry Rx`.
pub fn base_params(model: &Model) -> Result<[usize; 6], CalibrationError> {
    let base = model
        .links
        .first()
        .filter(|l| l.name == "base")
        .ok_or_else(|| CalibrationError::NoBaseLink(model.name.clone()))?;
    let kinds = [
        OpKind::Tx,
        OpKind::Ty,
        OpKind::Tz,
        OpKind::Rz,
        OpKind::Ry,
        OpKind::Rx,
    ];
    if base.ops.len() != 6
        || base
            .ops
            .iter()
            .zip(kinds)
            .any(|(o, k)| o.kind != k || o.joint.is_some())
    {
        return Err(CalibrationError::NoBaseLink(model.name.clone()));
    }
    let mut out = [0; 6];
    for (o, slot) in base.ops.iter().zip(out.iter_mut()) {
        *slot = o.param;
    }
    Ok(out)
}

/// The world → base transform of the base parameters.
pub fn base_pose(model: &Model, params: &[f64]) -> Result<Pose, CalibrationError> {
    let b = base_params(model)?;
    Ok(Pose::from_xyz_zyx(
        Vector3::new(params[b[0]], params[b[1]], params[b[2]]),
        params[b[3]],
        params[b[4]],
        params[b[5]],
    ))
}

/// Replaces the base parameters by those of `pre · base(params)`.
pub fn fold_into_base(
    model: &Model,
    pre: &Pose,
    params: &[f64],
) -> Result<Vec<f64>, CalibrationError> {
    let b = base_params(model)?;
    let composite = pre.compose(&base_pose(model, params)?);
    let (rz, ry, rx) = composite.zyx_angles();
    let mut out = params.to_vec();
    out[b[0]] = composite.t.x;
    out[b[1]] = composite.t.y;
    out[b[2]] = composite.t.z;
    out[b[3]] = rz;
    out[b[4]] = ry;
    out[b[5]] = rx;
    Ok(out)
}

/// Joint values closer than this in every joint (rad) are the same pose.
pub const SAME_POSE_RAD: f64 = 1e-6;

/// Distinct poses of the rows: `(group of every row, number of groups)`. Rows whose joint
/// values agree to [`SAME_POSE_RAD`] in every joint are one pose (closeness is chained: rows
/// linked through a third are one pose too). Groups are numbered in order of first appearance,
/// so data without repeats has group `i` for row `i`.
///
/// Sorting, not pairwise comparison: each pass sorts every group by one joint and splits it
/// where consecutive values differ by the tolerance or more; passes over the six joints repeat
/// until nothing splits (O(m log m) per pass, two passes for ordinary data).
pub fn pose_groups(joints: &[[f64; 6]]) -> (Vec<usize>, usize) {
    let m = joints.len();
    // Groups as ranges of one index array; `bounds` are their starts.
    let mut order: Vec<usize> = (0..m).collect();
    let mut bounds: Vec<usize> = if m > 0 { vec![0] } else { Vec::new() };
    let mut stable_axes = 0;
    let mut axis = 0;
    while stable_axes < 6 && m > 0 {
        let mut next = Vec::with_capacity(bounds.len());
        let mut split = false;
        for g in 0..bounds.len() {
            let (lo, hi) = (bounds[g], bounds.get(g + 1).copied().unwrap_or(m));
            next.push(lo);
            if hi - lo < 2 {
                continue;
            }
            let part = &mut order[lo..hi];
            part.sort_unstable_by(|&x, &y| joints[x][axis].total_cmp(&joints[y][axis]));
            for k in lo + 1..hi {
                let d = joints[order[k]][axis] - joints[order[k - 1]][axis];
                if d.is_nan() || d >= SAME_POSE_RAD {
                    next.push(k);
                    split = true;
                }
            }
        }
        bounds = next;
        stable_axes = if split { 1 } else { stable_axes + 1 };
        axis = (axis + 1) % 6;
    }
    // Number the groups by their first row.
    let mut first: Vec<(usize, usize)> = (0..bounds.len())
        .map(|g| {
            let (lo, hi) = (bounds[g], bounds.get(g + 1).copied().unwrap_or(m));
            (order[lo..hi].iter().copied().min().unwrap_or(0), g)
        })
        .collect();
    first.sort_unstable();
    let mut id_of_group = vec![0; bounds.len()];
    for (id, &(_, g)) in first.iter().enumerate() {
        id_of_group[g] = id;
    }
    let mut group = vec![0; m];
    for g in 0..bounds.len() {
        let (lo, hi) = (bounds[g], bounds.get(g + 1).copied().unwrap_or(m));
        for &i in &order[lo..hi] {
            group[i] = id_of_group[g];
        }
    }
    (group, bounds.len())
}

/// Number of distinct (pose, reflector) rows: the rows that add equations.
fn distinct_measurements(group: &[usize], points: Option<&[String]>) -> usize {
    match points {
        None => group.iter().copied().max().map_or(0, |g| g + 1),
        Some(p) => {
            let set: std::collections::HashSet<(usize, &str)> =
                group.iter().zip(p).map(|(&g, n)| (g, n.as_str())).collect();
            set.len()
        }
    }
}

/// The registration of the nominal model onto the measurements (device ← world).
pub fn register(model: &Model, params: &[f64], data: &Data<'_>) -> Pose {
    let nominal_pts: Vec<Vector3<f64>> =
        data.joints.iter().map(|q| model.fk(params, q).t).collect();
    kabsch(&nominal_pts, data.measured)
}

/// Runs the whole calibration on position data.
pub fn calibrate(
    model: &Model,
    data: &Data<'_>,
    opts: &CalibrationOptions,
) -> Result<Calibration, CalibrationError> {
    calibrate_poses(model, &PoseData::from(data), opts)
}

/// 3-D distances between the model's predicted measured point and the true robot's, on the
/// given poses: `|FK(params, q) − device⁻¹·FK_true(truth, q)|`, mm.
pub fn true_error(
    model: &Model,
    params: &[f64],
    truth_model: &Model,
    truth: &[f64],
    device: &Pose,
    joints: &[[f64; 6]],
) -> ErrorStats {
    let inv = device.inverse();
    let d: Vec<f64> = joints
        .iter()
        .map(|q| (model.fk(params, q).t - inv.transform_point(&truth_model.fk(truth, q).t)).norm())
        .collect();
    ErrorStats::from_distances(&d)
}

/// The true robot of simulated data, for the held-out figures.
#[derive(Debug, Clone)]
pub struct TruthSpec<'a> {
    /// The true robot's model.
    pub model: &'a Model,
    /// Its parameters (robot world frame).
    pub params: &'a [f64],
    /// The measuring device's pose in the robot world.
    pub device: Pose,
    /// Fresh validation poses, rad.
    pub joints: &'a [[f64; 6]],
    /// Where the truth comes from.
    pub label: String,
}

/// How [`run`] measures the held-out accuracy.
#[derive(Debug, Clone)]
pub enum Validation<'a> {
    /// No held-out figure.
    None,
    /// A random fraction of the distinct poses (all rows of a pose on one side).
    Holdout {
        /// Fraction of the distinct poses held out.
        fraction: f64,
        /// Seed of the split.
        seed: u64,
    },
    /// A separate validation data set.
    Data {
        /// The data.
        data: PoseData<'a>,
        /// Its name for reports.
        label: String,
    },
    /// k-fold cross-validation over distinct poses (pose `g` in fold `g mod k`).
    Folds(usize),
    /// The true robot of simulated data, on fresh poses.
    Truth(TruthSpec<'a>),
}

/// Settings of [`run`].
#[derive(Debug, Clone)]
pub struct RunOptions<'a> {
    /// The calibration itself.
    pub calibration: CalibrationOptions,
    /// The held-out accuracy.
    pub validation: Validation<'a>,
    /// Merge the rows of one pose (and reflector) into one row: mean position (and
    /// orientation), σ of the mean.
    pub average_repeats: bool,
    /// Refit without the outlier rows (both results are reported).
    pub reject_outliers: bool,
}

/// Held-out accuracy of a calibration.
#[derive(Debug, Clone, Serialize)]
pub struct HeldOut {
    /// What was held out, in words.
    pub kind: String,
    /// Nominal model without registration (simulated data only).
    pub before_nominal: Option<Evaluation>,
    /// The nominal model, registered.
    pub registration_only: Option<Evaluation>,
    /// Only the base and the measuring tool(s) identified.
    pub base_tool: Option<Evaluation>,
    /// The calibrated model.
    pub after: Evaluation,
    /// The unreduced model (when the table was computed, simulated data).
    pub after_unreduced: Option<Evaluation>,
}

/// The figures of the fit before the outliers were rejected.
#[derive(Debug, Clone, Serialize)]
pub struct BeforeRejection {
    /// Residuals against the measurements (all rows), mm.
    pub residual: ErrorStats,
    /// Parameters identified.
    pub identified: usize,
    /// Held-out accuracy of that fit.
    pub validation: Option<HeldOut>,
}

/// The result of [`run`].
#[derive(Debug, Clone)]
pub struct CalibrationRun {
    /// The (final) calibration.
    pub cal: Calibration,
    /// Its training rows.
    pub train: PoseSet,
    /// Rows of the data given that make each training row (several when averaged).
    pub train_origin: Vec<Vec<usize>>,
    /// Held-out accuracy.
    pub validation: Option<HeldOut>,
    /// Outlier rows (row indices of the data given), largest first.
    pub outliers: Vec<Outlier>,
    /// With `reject_outliers` and outliers found: the first fit's figures.
    pub before_rejection: Option<BeforeRejection>,
    /// Rows merged by `average_repeats` (rows given − rows used).
    pub merged: usize,
    /// Warnings of the pipeline (the calibration's own are in `cal.warnings`).
    pub warnings: Vec<String>,
    /// The held-out rows of a hold-out split or validation file (for later stages, e.g. the
    /// compliance figures side by side).
    pub test: Option<PoseSet>,
}

/// Distances (mm) and, with orientations, rotation angles (rad) of every row of `data`
/// for `params` of `cal`'s extended vector (device frame).
pub fn row_errors(
    cal: &Calibration,
    params: &[f64],
    data: &PoseData<'_>,
) -> Result<(Vec<f64>, Option<Vec<f64>>), CalibrationError> {
    let tools = tool_indices(&cal.model, &cal.point_names, data)?;
    let extra = extra_tool_params(&cal.model, cal.point_names.len());
    if data.orientations.is_some() && !cal.model.has_tool_orientation() {
        return Err(CalibrationError::Input(
            "the validation data has orientations but the calibration is position-only".into(),
        ));
    }
    let problem = PoseProblem {
        model: &cal.model,
        pre: Pose::identity(),
        joints: data.joints,
        measured: data.measured,
        sigma: None,
        orientation: data.orientations.map(|o| OrientationData {
            measured: o,
            weight: 1.0,
            per_pose: None,
        }),
        tools: tools.as_ref().map(|t| ToolAssignment {
            tool_of_row: t,
            extra: &extra,
            tcp: cal.model.tcp_translation_params().unwrap_or([0; 3]),
        }),
        compliance: None,
    };
    let (pos, rot) = problem.residuals(params);
    Ok((
        pos.iter().map(|r| r.norm()).collect(),
        rot.map(|r| r.iter().map(|e| e.norm()).collect()),
    ))
}

fn evaluation_of(pos: &[f64], rot: Option<&[f64]>) -> Evaluation {
    Evaluation {
        position: ErrorStats::from_distances(pos),
        orientation_deg: rot.map(|r| {
            AngleStats::from_angles_deg(&r.iter().map(|e| e.to_degrees()).collect::<Vec<_>>())
        }),
    }
}

/// Merges the rows of one pose and reflector: mean position, mean orientation (the rotation
/// nearest the mean matrix), σ of the mean (σ/√n per row's σ; without σ columns the pooled
/// spread of the repeats, when there are any). Returns the merged set and the rows of `data`
/// in each merged row.
pub fn average_repeats(data: &PoseData<'_>) -> (PoseSet, Vec<Vec<usize>>) {
    let (group, _) = pose_groups(data.joints);
    let mut key_of: std::collections::HashMap<(usize, &str), usize> =
        std::collections::HashMap::new();
    let mut members: Vec<Vec<usize>> = Vec::new();
    for i in 0..data.len() {
        let name = data.points.map(|p| p[i].as_str()).unwrap_or("");
        let next = members.len();
        let k = *key_of.entry((group[i], name)).or_insert(next);
        if k == next {
            members.push(Vec::new());
        }
        members[k].push(i);
    }
    let mean = |v: &[Vector3<f64>], idx: &[usize]| {
        idx.iter().map(|&i| v[i]).sum::<Vector3<f64>>() / idx.len() as f64
    };
    // Pooled per-coordinate spread of the repeats (for data without σ columns).
    let pooled = |v: &[Vector3<f64>]| -> Option<Vector3<f64>> {
        let (mut ss, mut dof) = (Vector3::zeros(), 0usize);
        for g in &members {
            if g.len() > 1 {
                let c = mean(v, g);
                for &i in g {
                    ss += (v[i] - c).component_mul(&(v[i] - c));
                }
                dof += g.len() - 1;
            }
        }
        (dof > 0).then(|| (ss / dof as f64).map(|x| x.sqrt().max(1e-9)))
    };
    let any_repeat = members.iter().any(|g| g.len() > 1);
    let pooled_pos = if data.sigma.is_none() && any_repeat {
        pooled(data.measured)
    } else {
        None
    };
    let mut out = PoseSet {
        joints: members.iter().map(|g| data.joints[g[0]]).collect(),
        measured: members.iter().map(|g| mean(data.measured, g)).collect(),
        sigma: None,
        orientations: data.orientations.map(|o| {
            members
                .iter()
                .map(|g| nearest_rotation(&g.iter().map(|&i| o[i]).sum::<Matrix3<f64>>()))
                .collect()
        }),
        sigma_rot: None,
        points: data
            .points
            .map(|p| members.iter().map(|g| p[g[0]].clone()).collect()),
    };
    let sigma_of_mean = |s: &[Vector3<f64>], g: &[usize]| {
        (g.iter()
            .map(|&i| s[i].component_mul(&s[i]))
            .sum::<Vector3<f64>>())
        .map(|x| x.sqrt())
            / g.len() as f64
    };
    out.sigma = match (data.sigma, pooled_pos) {
        (Some(s), _) => Some(members.iter().map(|g| sigma_of_mean(s, g)).collect()),
        (None, Some(p)) => Some(
            members
                .iter()
                .map(|g| p / (g.len() as f64).sqrt())
                .collect(),
        ),
        (None, None) => None,
    };
    out.sigma_rot = data
        .sigma_rot
        .map(|s| members.iter().map(|g| sigma_of_mean(s, g)).collect());
    (out, members)
}

/// The whole calibration pipeline: merge repeats (optional), split off the held-out poses,
/// calibrate, find outliers (and refit without them when asked), and measure the held-out
/// accuracy. The command line only parses flags and formats this result.
pub fn run(
    model: &Model,
    data: &PoseData<'_>,
    opts: &RunOptions<'_>,
) -> Result<CalibrationRun, CalibrationError> {
    run_with_progress(model, data, opts, &|_| {})
}

/// [`run`], telling `progress` what it is doing at each stage (for a progress display).
pub fn run_with_progress(
    model: &Model,
    data: &PoseData<'_>,
    opts: &RunOptions<'_>,
    progress: &dyn Fn(&str),
) -> Result<CalibrationRun, CalibrationError> {
    let mut warnings = Vec::new();
    if opts.average_repeats {
        progress(&format!("merging the repeats of {} rows", data.len()));
    }
    let (set, origin) = if opts.average_repeats {
        average_repeats(data)
    } else {
        (
            PoseSet::pick(data, &(0..data.len()).collect::<Vec<_>>()),
            (0..data.len()).map(|i| vec![i]).collect(),
        )
    };
    let merged = data.len() - set.joints.len();
    let all = set.view();
    let mut test_owned: Option<(PoseSet, String)> = None;
    let (train_idx, kind) = match &opts.validation {
        Validation::Holdout { fraction, seed } => {
            let (group, n_groups) = pose_groups(&set.joints);
            let (gtr, gte) = holdout_split(n_groups, *fraction, *seed);
            let mut in_test = vec![false; n_groups];
            for &g in &gte {
                in_test[g] = true;
            }
            let (te, tr): (Vec<usize>, Vec<usize>) =
                (0..set.joints.len()).partition(|&i| in_test[group[i]]);
            if gtr.is_empty() || gte.is_empty() {
                return Err(CalibrationError::Input(format!(
                    "--holdout {fraction} leaves {} training and {} held-out poses; use a fraction that keeps both",
                    gtr.len(),
                    gte.len()
                )));
            }
            let kind = format!(
                "random hold-out: {} of {} distinct poses ({} rows; fraction {fraction}, seed {seed})",
                gte.len(),
                n_groups,
                te.len()
            );
            test_owned = Some((PoseSet::pick(&all, &te), kind.clone()));
            (tr, kind)
        }
        Validation::Data { data: v, label } => {
            let vset = if opts.average_repeats {
                average_repeats(v).0
            } else {
                PoseSet::pick(v, &(0..v.len()).collect::<Vec<_>>())
            };
            let kind = format!("validation file {label} ({} poses)", vset.joints.len());
            test_owned = Some((vset, kind.clone()));
            ((0..set.joints.len()).collect(), kind)
        }
        _ => ((0..set.joints.len()).collect(), String::new()),
    };
    let mut train = PoseSet::pick(&all, &train_idx);
    let mut train_origin: Vec<Vec<usize>> = train_idx.iter().map(|&i| origin[i].clone()).collect();
    let to_original = |e: CalibrationError, origin: &[Vec<usize>]| match e {
        CalibrationError::FarRows {
            rows,
            limit_mm,
            median_mm,
            total,
            outside_limits,
        } => CalibrationError::FarRows {
            rows: rows.into_iter().map(|(i, d)| (origin[i][0], d)).collect(),
            limit_mm,
            median_mm,
            total,
            outside_limits: outside_limits.into_iter().map(|i| origin[i][0]).collect(),
        },
        e => e,
    };
    progress(&format!(
        "calibrating on {} rows (registration, identifiability, Levenberg-Marquardt)",
        train.joints.len()
    ));
    let cal = calibrate_poses(model, &train.view(), &opts.calibration)
        .map_err(|e| to_original(e, &train_origin))?;
    let map_outliers = |cal: &Calibration, origin: &[Vec<usize>]| -> Vec<Outlier> {
        cal.outliers
            .iter()
            .map(|o| Outlier {
                row: origin[o.row][0],
                ..*o
            })
            .collect()
    };
    let outliers = map_outliers(&cal, &train_origin);
    let test = test_owned.as_ref().map(|(t, _)| t);
    let mut before_rejection = None;
    let cal = if opts.reject_outliers && !cal.outliers.is_empty() {
        let drop: std::collections::HashSet<usize> = cal.outliers.iter().map(|o| o.row).collect();
        let keep: Vec<usize> = (0..train.joints.len())
            .filter(|i| !drop.contains(i))
            .collect();
        let first_validation = validate(
            &cal,
            &train,
            test,
            &kind,
            &opts.validation,
            &opts.calibration,
        )?;
        before_rejection = Some(BeforeRejection {
            residual: cal.reduced.final_error(),
            identified: cal.reduced.free.len(),
            validation: first_validation,
        });
        progress(&format!("refitting without {} outlier rows", drop.len()));
        train = PoseSet::pick(&train.view(), &keep);
        train_origin = keep.iter().map(|&i| train_origin[i].clone()).collect();
        calibrate_poses(model, &train.view(), &opts.calibration)
            .map_err(|e| to_original(e, &train_origin))?
    } else {
        cal
    };
    if !opts.reject_outliers && !outliers.is_empty() {
        warnings.push(format!(
            "{} rows have residuals more than {} scaled MADs from the others' (outliers); they are kept: check them, or pass --reject-outliers to refit without them",
            outliers.len(),
            opts.calibration.outlier_mad
        ));
    }
    let validation = validate(
        &cal,
        &train,
        test,
        &kind,
        &opts.validation,
        &opts.calibration,
    )?;
    if let Validation::Folds(k) = opts.validation
        && validation.is_none()
    {
        warnings.push(format!(
            "no cross-validation: {} distinct poses are too few for {k} folds (2 poses per fold at least); give a smaller --folds",
            cal.distinct_poses
        ));
    }
    Ok(CalibrationRun {
        cal,
        train,
        train_origin,
        validation,
        outliers,
        before_rejection,
        merged,
        warnings,
        test: test_owned.map(|(t, _)| t),
    })
}

/// Held-out distances of one fold (positions, and orientations when there are any).
type FoldErrors = (Vec<f64>, Option<Vec<f64>>);

/// The cross-validation folds' fits and held-out distances, as `calibrate_poses` with
/// `fold_opts` (`identify_only`) from the warm start `cal.params` on each fold's training
/// rows and `row_errors` on its held-out rows, in the common case: positions of one
/// reflector, unweighted, no tool fit. `None` otherwise (the caller runs them one by one).
///
/// What the folds share comes from the poses once: the chain's points at the warm start
/// (each fold's Kabsch registration), and each fold's first normal equations from one sweep
/// ([`fold_normal_equations`]); each fold's Levenberg-Marquardt then starts from them.
/// The figures agree with the fold-by-fold path to rounding.
fn shared_fold_fits(
    cal: &Calibration,
    train: &PoseSet,
    group: &[usize],
    k: usize,
    fold_opts: &CalibrationOptions,
) -> Option<Vec<Result<FoldErrors, CalibrationError>>> {
    use rayon::prelude::*;
    let model = &cal.model;
    let n = model.n_params();
    let m = train.joints.len();
    let free = fold_opts.identify_only.as_ref()?;
    if train.orientations.is_some()
        || train.points.is_some()
        || train.sigma.is_some()
        || fold_opts.fit_tool_start
        || cal.params.len() != n
        || free.is_empty()
        || free.iter().any(|&p| p >= n)
    {
        return None;
    }
    let mut free = free.clone();
    free.sort_unstable();
    let base_idx = base_params(model).ok()?;
    let fold_of: Vec<usize> = group.iter().map(|g| g % k).collect();
    // Every fold needs the equations calibrate_poses asks for (else it reports the error).
    let mut distinct = vec![std::collections::HashSet::new(); k];
    for (i, &g) in group.iter().enumerate() {
        distinct[fold_of[i]].insert(g);
    }
    let groups: usize = distinct.iter().map(|d| d.len()).sum();
    let unknowns = n.saturating_sub(3).max(1);
    if (0..k).any(|f| 3 * (groups - distinct[f].len()) < unknowns) {
        return None;
    }
    // The warm start with the base folded into the common frame B (as calibrate_poses does
    // with each fold's registration): the chain's points there, in B's parent frame.
    let b = base_pose(model, &cal.params).ok()?;
    let mut x0 = cal.params.clone();
    for &i in &base_idx {
        x0[i] = 0.0;
    }
    let all = PoseProblem {
        model,
        pre: b,
        joints: &train.joints,
        measured: &train.measured,
        sigma: None,
        orientation: None,
        tools: None,
        compliance: None,
    };
    let qsc = joint_sin_cos(&train.joints);
    let pts: Vec<Vector3<f64>> = {
        let ev = all.evaluator_with(&x0, Some(&qsc));
        par_positions(&ev, m)
    };
    let rows_of = |f: usize| -> Vec<usize> { (0..m).filter(|&i| fold_of[i] != f).collect() };
    let regs: Vec<Pose> = (0..k)
        .map(|f| {
            let tr = rows_of(f);
            let p: Vec<Vector3<f64>> = tr.iter().map(|&i| pts[i]).collect();
            let q: Vec<Vector3<f64>> = tr.iter().map(|&i| train.measured[i]).collect();
            kabsch(&p, &q)
        })
        .collect();
    // A fold whose start has a NaN residual: calibrate_poses reports it.
    if pts.iter().any(|p| p.iter().any(|v| !v.is_finite())) {
        return None;
    }
    let systems = fold_normal_equations(&all, &x0, &free, &qsc, &fold_of, &regs);
    let folds = systems
        .into_par_iter()
        .enumerate()
        .map(|(f, system)| {
            let tr = rows_of(f);
            let te: Vec<usize> = (0..m).filter(|&i| fold_of[i] == f).collect();
            let a = PoseSet::pick(&train.view(), &tr);
            let reg = regs[f].compose(&b);
            let problem = PoseProblem {
                pre: reg,
                joints: &a.joints,
                measured: &a.measured,
                ..all
            };
            let res: Vec<Vector3<f64>> = tr
                .iter()
                .map(|&i| train.measured[i] - regs[f].transform_point(&pts[i]))
                .collect();
            let start = StartSystem::from_parts(
                x0.clone(),
                free.clone(),
                Some(tr.iter().map(|&i| qsc[i]).collect()),
                (res, None),
                system,
            );
            let reduced = levenberg_marquardt_shared(&problem, &start, &free, &fold_opts.lm);
            let (reg, reduced) = if base_idx.iter().any(|i| !reduced.free.contains(i)) {
                refine_registration(&problem, reg, reduced, &base_idx, &fold_opts.lm)
            } else {
                (reg, reduced)
            };
            let params = fold_into_base(model, &reg, &reduced.params)?;
            let held = PoseProblem {
                pre: Pose::identity(),
                joints: &[],
                measured: &[],
                ..all
            };
            let joints: Vec<[f64; 6]> = te.iter().map(|&i| train.joints[i]).collect();
            let measured: Vec<Vector3<f64>> = te.iter().map(|&i| train.measured[i]).collect();
            let held = PoseProblem {
                joints: &joints,
                measured: &measured,
                ..held
            };
            let held_qsc: Vec<_> = te.iter().map(|&i| qsc[i]).collect();
            let (pos, _) = held.residuals_with(&params, Some(&held_qsc));
            Ok((pos.iter().map(|r| r.norm()).collect(), None))
        })
        .collect();
    Some(folds)
}

/// The settings of a cross-validation fold's refit of `cal`: its reduced model's parameters,
/// no table runs, no standard deviations.
fn fold_options(cal: &Calibration, opts: &CalibrationOptions) -> CalibrationOptions {
    CalibrationOptions {
        identify_only: Some(cal.reduced.free.clone()),
        table_lm: false,
        // A fold's rows far from its registration are the same rows as the whole fit's.
        far_row_mm: f64::INFINITY,
        lm: LmOptions {
            std_dev: false,
            ..opts.lm
        },
        ..opts.clone()
    }
}

/// The held-out figures of `cal` (trained on `train`).
fn validate(
    cal: &Calibration,
    train: &PoseSet,
    test: Option<&PoseSet>,
    kind: &str,
    validation: &Validation<'_>,
    opts: &CalibrationOptions,
) -> Result<Option<HeldOut>, CalibrationError> {
    let tv = train.view();
    match validation {
        Validation::None => Ok(None),
        Validation::Holdout { .. } | Validation::Data { .. } => {
            let Some(t) = test else { return Ok(None) };
            let t = t.view();
            let bt = base_and_tool_fit(cal, &tv, opts)?;
            Ok(Some(HeldOut {
                kind: kind.to_string(),
                before_nominal: None,
                registration_only: Some(evaluate(cal, &cal.registered_nominal, &t)?),
                base_tool: Some(evaluate(cal, &bt, &t)?),
                after: evaluate(cal, &cal.params, &t)?,
                after_unreduced: None,
            }))
        }
        Validation::Folds(k) => {
            let k = *k;
            let (group, n_groups) = pose_groups(&train.joints);
            if k < 2 || n_groups < 2 * k {
                return Ok(None);
            }
            let fold_opts = fold_options(cal, opts);
            // Each fold starts from the whole fit's parameters (warm start: the fold's minimum
            // is close to it, so its LM needs fewer iterations from there than from the
            // nominal; it converges to the same minimum).
            let mut warm = cal.model.clone();
            let n = warm.n_params();
            warm.nominal = cal.params[..n].to_vec();
            // The folds are independent: in parallel on rayon's pool, joined in fold order.
            use rayon::prelude::*;
            let folds: Vec<Result<_, CalibrationError>> =
                match shared_fold_fits(cal, train, &group, k, &fold_opts) {
                    Some(folds) => folds,
                    None => (0..k)
                        .into_par_iter()
                        .map(|f| {
                            let (te, tr): (Vec<usize>, Vec<usize>) =
                                (0..train.joints.len()).partition(|&i| group[i] % k == f);
                            let (a, b) = (PoseSet::pick(&tv, &tr), PoseSet::pick(&tv, &te));
                            let c = calibrate_poses(&warm, &a.view(), &fold_opts)?;
                            row_errors(&c, &c.params, &b.view())
                        })
                        .collect(),
                };
            let (mut pos, mut rot) = (Vec::new(), Vec::new());
            for fold in folds {
                let (p, r) = fold?;
                pos.extend(p);
                if let Some(r) = r {
                    rot.extend(r);
                }
            }
            let has_rot = train.orientations.is_some();
            Ok(Some(HeldOut {
                kind: format!("{k}-fold cross-validation over {n_groups} distinct poses"),
                before_nominal: None,
                registration_only: None,
                base_tool: None,
                after: evaluation_of(&pos, has_rot.then_some(&rot[..])),
                after_unreduced: None,
            }))
        }
        Validation::Truth(t) => {
            if train.points.is_some() {
                return Err(CalibrationError::Input(
                    "--truth works with one reflector per pose (no 'point' column)".into(),
                ));
            }
            let model = &cal.model;
            let pos = |params: &[f64], device: &Pose| {
                let e = true_error(model, params, t.model, t.params, device, t.joints);
                Evaluation {
                    position: e,
                    orientation_deg: None,
                }
            };
            let unreduced = match &cal.full {
                Some(f) => Some(pos(
                    &fold_into_base(model, &cal.registration, &f.params)?,
                    &t.device,
                )),
                None => None,
            };
            Ok(Some(HeldOut {
                kind: format!(
                    "true error on {} fresh poses against the simulated robot ({})",
                    t.joints.len(),
                    t.label
                ),
                before_nominal: Some(pos(&model.nominal, &Pose::identity())),
                registration_only: Some(pos(&cal.registered_nominal, &t.device)),
                base_tool: None,
                after: pos(&cal.params, &t.device),
                after_unreduced: unreduced,
            }))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The folds' shared first systems give the figures of the fold-by-fold path: the same
    /// held-out distances to rounding, also with a far, rotated device and removed base
    /// parameters (the re-registration of each fold).
    #[test]
    fn shared_fold_fits_match_the_fold_by_fold_path() {
        let model = crate::robots::irb140();
        let truth = crate::simulation::table35_truth(&model);
        let mut sim = crate::simulation::Simulator::new(3);
        let joints = sim.random_joints(&model, 120);
        let device = Pose::from_xyz_zyx(Vector3::new(2500.0, -1200.0, 300.0), 2.0, 0.1, -0.2);
        let noise = crate::simulation::Noise::default();
        let measured = sim.measure(&model, &truth, &joints, &noise, &device);
        let set = PoseSet {
            joints,
            measured,
            ..Default::default()
        };
        for fix in [vec![], vec!["px_b".to_string(), "gamma_b".to_string()]] {
            let opts = CalibrationOptions {
                table_lm: false,
                fix,
                ..Default::default()
            };
            let cal = calibrate_poses(&model, &set.view(), &opts).unwrap();
            let (group, _) = pose_groups(&set.joints);
            let k = 5;
            let fold_opts = fold_options(&cal, &opts);
            let shared = shared_fold_fits(&cal, &set, &group, k, &fold_opts).unwrap();
            let mut warm = cal.model.clone();
            warm.nominal = cal.params[..warm.n_params()].to_vec();
            let mut worst: f64 = 0.0;
            for (f, fold) in shared.into_iter().enumerate() {
                let (te, tr): (Vec<usize>, Vec<usize>) =
                    (0..set.joints.len()).partition(|&i| group[i] % k == f);
                let (a, b) = (
                    PoseSet::pick(&set.view(), &tr),
                    PoseSet::pick(&set.view(), &te),
                );
                let c = calibrate_poses(&warm, &a.view(), &fold_opts).unwrap();
                let (expect, _) = row_errors(&c, &c.params, &b.view()).unwrap();
                let (got, rot) = fold.unwrap();
                assert!(rot.is_none());
                assert_eq!(got.len(), expect.len());
                for (g, e) in got.iter().zip(&expect) {
                    worst = worst.max((g - e).abs());
                }
            }
            // Held-out distances of about 0.1–0.4 mm, equal to rounding.
            assert!(worst < 1e-9, "largest difference {worst:e} mm");
        }
    }
}
