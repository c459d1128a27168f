//! Levenberg-Marquardt identification of kinematic parameters (SPEC §3, Eq. 3.15–3.26).
//!
//! Solves `B(q, p*) = M(q)` in the least-squares sense over the *free* parameters only (a mask:
//! removed parameters keep their value). The residual is `b = M − B(q, p)` (3 rows per pose), the
//! Jacobian is the analytic one of [`Model::jacobian`]. Each step solves
//! `(JᵀJ + μD) Δx = Jᵀb` with `D = I` (the thesis) or `D = diag(JᵀJ)` (Marquardt's variant),
//! μ0 = 0.001, μ multiplied by λ when the residual grows and divided by λ when it shrinks.
//!
//! The step is never computed through an explicit inverse: the columns of J are scaled to unit
//! norm, then either the QR factorisation of the augmented system `[J; √μ·D^½] Δ = [b; 0]` is
//! used (any conditioning), or — when the scaled model's condition number is below 100, so
//! that k² < 1e4 — a Cholesky factorisation of the scaled normal equations, which is much cheaper
//! for many poses.
//!
//! [`PoseProblem`] generalises [`Problem`]: measured orientations add three rows per pose (the
//! rotation-vector error `log(R_meas·R_predᵀ)`, weighted in mm per rad or by 1/σ), and several
//! reflectors per pose each have their own `Tx Ty Tz` tool offset (extra parameters appended
//! after the model's).

use crate::kinematics::rotation_error;
use crate::kinematics::{
    JacobianScratch, JointSinCos, LANES, Model, Pose, PreparedChain, joint_sin_cos,
};
use crate::stats::ErrorStats;
use nalgebra::{DMatrix, DVector, Matrix3, Vector3};
use serde::Serialize;

/// Position residuals (mm) and, with orientation data, orientation errors (rad), per row.
pub(crate) type Residuals = (Vec<Vector3<f64>>, Option<Vec<Vector3<f64>>>);

/// Why the iteration stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Termination {
    /// The relative decrease of the cost or the step became negligible.
    Converged,
    /// No step of any damping lowered the cost.
    NoImprovement,
    /// The iteration limit was reached first.
    IterationLimit,
    /// The cost fell by less than [`LmOptions::stall_rel_tol`] (relative) over the last
    /// [`LmOptions::stall_window`] accepted iterations: the iteration creeps (along the null
    /// space of a model with exact redundancies) without changing the fit.
    Stalled,
}

impl std::fmt::Display for Termination {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Termination::Converged => "converged",
            Termination::NoImprovement => "no improvement possible",
            Termination::IterationLimit => "iteration limit",
            Termination::Stalled => "stalled",
        })
    }
}

/// How the damped step is solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepSolver {
    /// Cholesky when the scaled condition number is below 100, QR otherwise.
    Auto,
    /// Always QR of the augmented, column-scaled system.
    Qr,
    /// Always Cholesky of the scaled normal equations (fails over to QR if not positive definite).
    Cholesky,
}

/// Levenberg-Marquardt settings.
#[derive(Debug, Clone, Copy)]
pub struct LmOptions {
    /// Initial damping μ0.
    pub mu0: f64,
    /// Damping factor λ (2.5 < λ < 10 in the thesis; 10 in the reference).
    pub lambda: f64,
    /// Marquardt's variant: damping scaled by `diag(JᵀJ)` instead of the identity.
    pub marquardt_scaling: bool,
    /// Maximum number of accepted iterations.
    pub max_iterations: usize,
    /// Converged when the cost decreases by less than this fraction.
    pub rel_cost_tol: f64,
    /// Step solver.
    pub solver: StepSolver,
    /// Compute the parameters' standard deviations at the end (one more pass over the poses).
    pub std_dev: bool,
    /// Stall test: stop ([`Termination::Stalled`]) when the cost fell by less than
    /// `stall_rel_tol` (relative) over the last `stall_window` accepted iterations; 0 = off.
    pub stall_window: usize,
    /// Relative cost decrease of the stall test.
    pub stall_rel_tol: f64,
    /// Null directions: at the start, the singular directions of the column-scaled Jacobian
    /// with `σ_i < null_rel_tol · σ_max` (and columns whose norm is below `null_rel_tol` of
    /// the largest) are found, and every step is the damped least-squares step within the
    /// span of the other right singular vectors (a subspace fixed at the start), so a model
    /// with exact redundancies converges instead of creeping along its null space; 0 = off
    /// (every step uses every direction). [`LmResult::null_directions`] counts them.
    pub null_rel_tol: f64,
}

impl Default for LmOptions {
    fn default() -> Self {
        LmOptions {
            mu0: 1e-3,
            lambda: 10.0,
            marquardt_scaling: false,
            max_iterations: 50,
            rel_cost_tol: 1e-10,
            solver: StepSolver::Auto,
            std_dev: true,
            stall_window: 0,
            stall_rel_tol: 1e-9,
            null_rel_tol: 0.0,
        }
    }
}

/// Position data for identification.
#[derive(Debug, Clone, Copy)]
pub struct Problem<'a> {
    /// The kinematic model.
    pub model: &'a Model,
    /// Fixed transform applied in front of the chain (the device registration): the predicted
    /// measurement is `pre · FK(params, q)`.
    pub pre: Pose,
    /// Joint values, rad.
    pub joints: &'a [[f64; 6]],
    /// Measured positions in the device frame, mm.
    pub measured: &'a [Vector3<f64>],
    /// Optional per-coordinate standard deviations, mm (rows are weighted by 1/σ).
    pub sigma: Option<&'a [Vector3<f64>]>,
}

/// Statistics of one iteration (iteration 0 = the start).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct IterationStats {
    /// Iteration number, 0 for the starting point.
    pub iteration: usize,
    /// 3-D distance statistics of the residuals, mm.
    pub error: ErrorStats,
    /// Damping μ used for the accepted step.
    pub mu: f64,
}

/// Result of an identification.
#[derive(Debug, Clone)]
pub struct LmResult {
    /// All parameter values (free ones identified, the others unchanged).
    pub params: Vec<f64>,
    /// Indices of the free parameters.
    pub free: Vec<usize>,
    /// Number of accepted iterations.
    pub iterations: usize,
    /// Why it stopped.
    pub termination: Termination,
    /// Per-iteration residual statistics, starting with iteration 0.
    pub history: Vec<IterationStats>,
    /// Final residual vectors (measured − predicted), mm.
    pub residuals: Vec<Vector3<f64>>,
    /// Final orientation errors `log(R_meas·R_predᵀ)` (rad), for full-pose data.
    pub orientation_residuals: Option<Vec<Vector3<f64>>>,
    /// Standard deviation of each free parameter from the covariance `s²(JᵀJ)⁻¹` (mm or rad),
    /// in the order of `free`. `None` when JᵀJ is singular to working precision.
    pub std_dev: Option<Vec<f64>>,
    /// The most null directions any step left out ([`LmOptions::null_rel_tol`]); 0 when off
    /// or when the scaled Jacobian had none.
    pub null_directions: usize,
}

impl LmResult {
    /// Statistics of the final residuals.
    pub fn final_error(&self) -> ErrorStats {
        self.history
            .last()
            .map(|h| h.error)
            .unwrap_or_else(|| ErrorStats::from_distances(&[]))
    }
}

impl Problem<'_> {
    /// Predicted measurement for pose `i`.
    pub fn predict(&self, params: &[f64], i: usize) -> Vector3<f64> {
        self.pre
            .transform_point(&self.model.fk(params, &self.joints[i]).t)
    }

    /// Residual vectors `measured − predicted`, mm.
    pub fn residuals(&self, params: &[f64]) -> Vec<Vector3<f64>> {
        (0..self.joints.len())
            .map(|i| self.measured[i] - self.predict(params, i))
            .collect()
    }

    /// The same problem as a [`PoseProblem`] (position rows only, one reflector).
    pub fn as_pose_problem(&self) -> PoseProblem<'_> {
        PoseProblem {
            model: self.model,
            pre: self.pre,
            joints: self.joints,
            measured: self.measured,
            sigma: self.sigma,
            orientation: None,
            tools: None,
            compliance: None,
        }
    }
}

/// Measured orientations of a full-pose data set.
#[derive(Debug, Clone, Copy)]
pub struct OrientationData<'a> {
    /// Measured orientation of the measured frame in the device frame, per pose.
    pub measured: &'a [Matrix3<f64>],
    /// Row weight of the orientation error (mm per rad, or 1/σ when positions are weighted by
    /// 1/σ too), used for every pose without a per-pose weight.
    pub weight: f64,
    /// Per-pose weights, overriding `weight`.
    pub per_pose: Option<&'a [f64]>,
}

/// Several reflectors (measured points) per pose, each with its own TCP translation.
#[derive(Debug, Clone, Copy)]
pub struct ToolAssignment<'a> {
    /// Tool (reflector) index of every row: 0 uses the model's own `Tx Ty Tz` of the TCP link,
    /// `k ≥ 1` the parameters `extra[k − 1]`.
    pub tool_of_row: &'a [usize],
    /// Parameter indices (into the extended parameter vector, `≥ n_params`) of the `Tx Ty Tz`
    /// of reflectors 1, 2, …
    pub extra: &'a [[usize; 3]],
    /// The model's TCP translation parameters (those reflector 0 uses).
    pub tcp: [usize; 3],
}

/// Full-pose and/or multi-reflector data for identification. The parameter vector is the
/// model's followed by the extra tools' translations (`3` per extra reflector).
#[derive(Debug, Clone, Copy)]
pub struct PoseProblem<'a> {
    /// The kinematic model.
    pub model: &'a Model,
    /// Fixed transform in front of the chain (device registration).
    pub pre: Pose,
    /// Joint values, rad.
    pub joints: &'a [[f64; 6]],
    /// Measured positions in the device frame, mm.
    pub measured: &'a [Vector3<f64>],
    /// Optional per-coordinate standard deviations, mm (position rows weighted by 1/σ).
    pub sigma: Option<&'a [Vector3<f64>]>,
    /// Measured orientations (full-pose data).
    pub orientation: Option<OrientationData<'a>>,
    /// Several reflectors per pose.
    pub tools: Option<ToolAssignment<'a>>,
    /// Joint compliance terms ([`crate::compliance`]): coefficients appended to the extended
    /// vector that deflect the joints, `q_j + Σ_t x_t · g_t(pose)`.
    pub compliance: Option<ComplianceRows<'a>>,
}

/// Joint-compliance terms of a [`PoseProblem`]: term `t` adds `params[param] · g_t(i)` to the
/// joint `joint` of pose `i`, with the regressor `g_t(i)` (a gravity torque, N·m) fixed per pose.
/// Its Jacobian column is the joint's own column times `g_t(i)` (exact: the joint's `Rz`
/// parameter and the joint variable enter the chain as one sum).
#[derive(Debug, Clone, Copy)]
pub struct ComplianceRows<'a> {
    /// Per term: (joint index 0–5, parameter index of that joint's `Rz` op, index of the
    /// coefficient in the extended vector).
    pub terms: &'a [(usize, usize, usize)],
    /// Regressors, row-major: `regressors[i * terms.len() + t]`.
    pub regressors: &'a [f64],
}

impl ComplianceRows<'_> {
    /// The deflected joints of pose `i` for the extended parameters.
    #[inline]
    pub fn joints(&self, params: &[f64], q: &[f64; 6], i: usize) -> [f64; 6] {
        let nt = self.terms.len();
        let mut out = *q;
        for (t, &(j, _, p)) in self.terms.iter().enumerate() {
            out[j] += params[p] * self.regressors[i * nt + t];
        }
        out
    }
}

impl PoseProblem<'_> {
    /// Length of the parameter vector (model parameters + extra tool translations).
    pub fn n_total(&self) -> usize {
        self.model.n_params()
            + self.tools.map(|t| 3 * t.extra.len()).unwrap_or(0)
            + self.compliance.map(|c| c.terms.len()).unwrap_or(0)
    }

    /// The joints of pose `i` as the chain sees them (deflected by the compliance terms).
    #[inline]
    fn row_joints(&self, params: &[f64], i: usize) -> [f64; 6] {
        match &self.compliance {
            Some(c) => c.joints(params, &self.joints[i], i),
            None => self.joints[i],
        }
    }

    /// Rows per pose (3, or 6 with orientation).
    fn rows_per_pose(&self) -> usize {
        if self.orientation.is_some() { 6 } else { 3 }
    }

    /// The model parameters row `i` uses: the reflector's offsets substituted for the TCP's.
    fn row_params<'b>(&self, params: &'b [f64], i: usize, buf: &'b mut Vec<f64>) -> &'b [f64] {
        let n = self.model.n_params();
        match self.tools {
            Some(t) if t.tool_of_row[i] > 0 => {
                buf.clear();
                buf.extend_from_slice(&params[..n]);
                let e = t.extra[t.tool_of_row[i] - 1];
                for k in 0..3 {
                    buf[t.tcp[k]] = params[e[k]];
                }
                buf
            }
            _ => &params[..n],
        }
    }

    /// Predicted measured pose of row `i` in the device frame.
    pub fn predict_pose(&self, params: &[f64], i: usize) -> Pose {
        let mut buf = Vec::new();
        let p = self.row_params(params, i, &mut buf);
        self.pre
            .compose(&self.model.fk(p, &self.row_joints(params, i)))
    }

    /// The rows' chains with `params` fixed ([`RowEvaluator`]), for passes over every row.
    pub fn evaluator(&self, params: &[f64]) -> RowEvaluator<'_> {
        self.evaluator_with(params, None)
    }

    /// [`PoseProblem::evaluator`] with the joints' sines and cosines given, one per row
    /// ([`joint_sin_cos`] of `joints`): the passes then need no `sin_cos` at all.
    pub(crate) fn evaluator_with<'s>(
        &'s self,
        params: &[f64],
        qsc: Option<&'s [JointSinCos]>,
    ) -> RowEvaluator<'s> {
        let n_tools = 1 + self.tools.map(|t| t.extra.len()).unwrap_or(0);
        let mut buf = Vec::new();
        let chains = (0..n_tools)
            .map(|k| {
                let p = match self.tools {
                    Some(t) if k > 0 => {
                        buf.clear();
                        buf.extend_from_slice(&params[..self.model.n_params()]);
                        let e = t.extra[k - 1];
                        for c in 0..3 {
                            buf[t.tcp[c]] = params[e[c]];
                        }
                        &buf[..]
                    }
                    _ => &params[..self.model.n_params()],
                };
                self.model.prepare(p)
            })
            .collect();
        RowEvaluator {
            problem: *self,
            params: params.to_vec(),
            qsc,
            chains,
            scratch: JacobianScratch::default(),
            one: Vec::new(),
        }
    }

    /// Position residuals (mm) and, with orientation data, orientation errors (rad).
    pub fn residuals(&self, params: &[f64]) -> (Vec<Vector3<f64>>, Option<Vec<Vector3<f64>>>) {
        self.residuals_with(params, None)
    }

    /// [`PoseProblem::residuals`] with the joints' sines and cosines given (as
    /// [`PoseProblem::evaluator_with`]).
    #[allow(clippy::type_complexity)]
    pub(crate) fn residuals_with(
        &self,
        params: &[f64],
        qsc: Option<&[JointSinCos]>,
    ) -> (Vec<Vector3<f64>>, Option<Vec<Vector3<f64>>>) {
        use rayon::prelude::*;
        let m = self.joints.len();
        let ev = self.evaluator_with(params, qsc);
        // Row by row in parallel (each row's numbers are its own).
        let both: Vec<(Vector3<f64>, Vector3<f64>)> = (0..m)
            .into_par_iter()
            .with_min_len(256)
            .map(|i| {
                let pose = ev.pose(i);
                let e = match &self.orientation {
                    Some(o) => rotation_error(&o.measured[i], &pose.r),
                    None => Vector3::zeros(),
                };
                (self.measured[i] - pose.t, e)
            })
            .collect();
        let rot = self
            .orientation
            .map(|_| both.iter().map(|(_, e)| *e).collect());
        (both.into_iter().map(|(p, _)| p).collect(), rot)
    }

    fn weight(&self, i: usize) -> Vector3<f64> {
        match self.sigma {
            Some(s) => s[i].map(|v| 1.0 / v),
            None => Vector3::repeat(1.0),
        }
    }

    fn rot_weight(&self, i: usize) -> f64 {
        match &self.orientation {
            Some(o) => o.per_pose.map(|w| w[i]).unwrap_or(o.weight),
            None => 0.0,
        }
    }

    /// The weighted least-squares cost of `params` (what Levenberg-Marquardt minimises).
    pub fn weighted_cost(&self, params: &[f64]) -> f64 {
        self.cost(&self.residuals(params))
    }

    fn cost(&self, res: &(Vec<Vector3<f64>>, Option<Vec<Vector3<f64>>>)) -> f64 {
        let mut c: f64 = res
            .0
            .iter()
            .enumerate()
            .map(|(i, r)| r.component_mul(&self.weight(i)).norm_squared())
            .sum();
        if let Some(rot) = &res.1 {
            c += rot
                .iter()
                .enumerate()
                .map(|(i, r)| (r * self.rot_weight(i)).norm_squared())
                .sum::<f64>();
        }
        c
    }

    /// Jacobian of the predicted measurement of row `i` w.r.t. every parameter of the extended
    /// vector (rows: position x, y, z, then angular velocity x, y, z when `orientation`), in the
    /// device frame, unweighted; `out` is `rows × n_total`, row-major. Returns the pose. For a
    /// pass over many rows, [`PoseProblem::evaluator`] prepares the chains once.
    pub fn row_jacobian(
        &self,
        params: &[f64],
        i: usize,
        orientation: bool,
        one: &mut Vec<f64>,
        out: &mut Vec<f64>,
    ) -> Pose {
        let mut ev = self.evaluator(params);
        std::mem::swap(&mut ev.one, one);
        let pose = ev.row_jacobian_exact(i, orientation, out);
        std::mem::swap(&mut ev.one, one);
        pose
    }
}

/// A [`PoseProblem`] with its parameters fixed: every reflector's chain prepared once
/// ([`Model::prepare`], bit-identical to [`Model::fk`] / [`Model::jacobian`]), for the passes
/// over every row that each Levenberg-Marquardt iteration makes.
#[derive(Debug, Clone)]
pub struct RowEvaluator<'a> {
    problem: PoseProblem<'a>,
    /// The parameters (the compliance terms deflect the joints with them).
    params: Vec<f64>,
    qsc: Option<&'a [JointSinCos]>,
    chains: Vec<PreparedChain>,
    scratch: JacobianScratch,
    one: Vec<f64>,
}

impl<'a> RowEvaluator<'a> {
    fn chain(&self, i: usize) -> &PreparedChain {
        match self.problem.tools {
            Some(t) => &self.chains[t.tool_of_row[i]],
            None => &self.chains[0],
        }
    }

    /// Predicted measured pose of row `i` in the device frame ([`PoseProblem::predict_pose`],
    /// to rounding: the chain is applied to the registration).
    pub fn pose(&self, i: usize) -> Pose {
        let q = self.row_joints(i);
        self.chain(i)
            .fk_from_table(&self.problem.pre, &q, self.row_sin_cos(i))
    }

    /// The joints of row `i` as the chain sees them (deflected by compliance terms).
    #[inline]
    fn row_joints(&self, i: usize) -> [f64; 6] {
        self.problem.row_joints(&self.params, i)
    }

    /// Row `i`'s position Jacobian in the end frame into `row` (cleared and sized to 3 rows of
    /// `stride`), for the joints `q` (the row's), and the end's pose
    /// ([`PreparedChain::end_frame_position_jacobian`]).
    fn end_frame_row(&self, i: usize, q: &[f64], row: &mut Vec<f64>, stride: usize) -> Pose {
        row.clear();
        row.resize(3 * stride, 0.0);
        self.chain(i)
            .end_frame_position_jacobian(q, self.row_sin_cos(i), row, stride)
    }

    /// The sines and cosines of row `i`'s joints, when the joints do not depend on the
    /// parameters (no compliance terms).
    #[inline]
    fn row_sin_cos(&self, i: usize) -> Option<&'a JointSinCos> {
        match self.problem.compliance {
            None => self.qsc.map(|t| &t[i]),
            Some(_) => None,
        }
    }

    /// [`PoseProblem::row_jacobian`] of row `i`, computed as the chain's Jacobian rotated into
    /// the device frame afterwards: bit for bit the numbers of [`Model::jacobian`]. The
    /// identifiability analysis uses it, because which of two exactly redundant parameters it
    /// removes is decided by rounding; [`RowEvaluator::row_jacobian`] (the chain started at the
    /// registration) agrees to rounding and is cheaper.
    pub fn row_jacobian_exact(&mut self, i: usize, orientation: bool, out: &mut Vec<f64>) -> Pose {
        let problem = self.problem;
        let n = problem.model.n_params();
        let nt = problem.n_total();
        let rows = if orientation { 6 } else { 3 };
        let q = self.row_joints(i);
        let chain = match problem.tools {
            Some(t) => &self.chains[t.tool_of_row[i]],
            None => &self.chains[0],
        };
        let tcp = chain.jacobian(&q, orientation, &mut self.one, &mut self.scratch);
        let one = &self.one;
        out.clear();
        out.resize(rows * nt, 0.0);
        for blk in 0..rows / 3 {
            for c in 0..n {
                let v = problem.pre.r
                    * Vector3::new(
                        one[(3 * blk) * n + c],
                        one[(3 * blk + 1) * n + c],
                        one[(3 * blk + 2) * n + c],
                    );
                for k in 0..3 {
                    out[(3 * blk + k) * nt + c] = v[k];
                }
            }
        }
        self.move_tool_columns(i, rows, out);
        if let Some(c) = &problem.compliance {
            append_compliance_columns(c, i, rows, nt, out);
        }
        problem.pre.compose(&tcp)
    }

    /// Rows of an extra reflector: the TCP translation columns belong to its own offsets.
    fn move_tool_columns(&self, i: usize, rows: usize, out: &mut [f64]) {
        let nt = self.problem.n_total();
        if let Some(t) = self.problem.tools
            && t.tool_of_row[i] > 0
        {
            let e = t.extra[t.tool_of_row[i] - 1];
            for r in 0..rows {
                for k in 0..3 {
                    out[r * nt + e[k]] = out[r * nt + t.tcp[k]];
                    out[r * nt + t.tcp[k]] = 0.0;
                }
            }
        }
    }

    /// [`PoseProblem::row_jacobian`] of row `i` (to rounding; see
    /// [`RowEvaluator::row_jacobian_exact`]).
    pub fn row_jacobian(&mut self, i: usize, orientation: bool, out: &mut Vec<f64>) -> Pose {
        let problem = self.problem;
        let n = problem.model.n_params();
        let nt = problem.n_total();
        let rows = if orientation { 6 } else { 3 };
        let chain = match problem.tools {
            Some(t) => &self.chains[t.tool_of_row[i]],
            None => &self.chains[0],
        };
        out.clear();
        out.resize(rows * nt, 0.0);
        // The chain starts at the registration: columns and pose come out in the device frame.
        let q = self.row_joints(i);
        let pose = chain.jacobian_into(
            &problem.pre,
            &q,
            self.row_sin_cos(i),
            orientation,
            out,
            nt,
            &mut self.scratch,
        );
        debug_assert!(n <= nt);
        self.move_tool_columns(i, rows, out);
        if let Some(c) = &problem.compliance {
            append_compliance_columns(c, i, rows, nt, out);
        }
        pose
    }
}

impl PoseProblem<'_> {
    /// Calls `f(jacobian_row, residual)` for every weighted row (free columns only); with
    /// `res`, also collects the unweighted residuals (bit for bit those of
    /// [`PoseProblem::residuals`] with the same `qsc`: the Jacobian's chain computes the pose).
    fn for_each_row(
        &self,
        params: &[f64],
        free: &[usize],
        qsc: Option<&[JointSinCos]>,
        mut res: Option<&mut Residuals>,
        f: impl FnMut(&[f64], f64),
    ) {
        self.for_each_row_in(params, free, qsc, 0..self.joints.len(), res.take(), f)
    }

    /// [`PoseProblem::for_each_row`] over the poses `rows`.
    fn for_each_row_in(
        &self,
        params: &[f64],
        free: &[usize],
        qsc: Option<&[JointSinCos]>,
        rows: std::ops::Range<usize>,
        mut res: Option<&mut Residuals>,
        mut f: impl FnMut(&[f64], f64),
    ) {
        let m = rows.len();
        let nt = self.n_total();
        let orient = self.orientation.is_some();
        let mut ev = self.evaluator_with(params, qsc);
        let mut row = Vec::with_capacity(6 * nt);
        let mut line = vec![0.0; free.len()];
        if let Some(res) = res.as_deref_mut() {
            res.0.clear();
            res.0.reserve(m);
            res.1 = self.orientation.map(|_| Vec::with_capacity(m));
        }
        // Unweighted positions of one reflector: the chain's columns in the end frame (one
        // backward sweep, [`PreparedChain::end_frame_position_jacobian`]) with the residual
        // rotated into it: JᵀJ, Jᵀb and R of the rows are those of the device frame (each
        // pose's three rows are rotated by one orthogonal matrix).
        let end_frame = self.sigma.is_none()
            && self.orientation.is_none()
            && self.tools.is_none()
            && self.compliance.is_none();
        if end_frame {
            // One pose's rows and residual, as the chain's sweep gave them.
            macro_rules! emit {
                ($i:expr, $entry:expr, $chain:expr) => {{
                    let (i, chain): (usize, Pose) = ($i, $chain);
                    let pose = self.pre.compose(&chain);
                    let r = self.measured[i] - pose.t;
                    let re = pose.r.transpose() * r;
                    for k in 0..3 {
                        for (c, &p) in free.iter().enumerate() {
                            line[c] = $entry(k * nt + p);
                        }
                        f(&line, re[k]);
                    }
                    if let Some(res) = res.as_deref_mut() {
                        res.0.push(r);
                    }
                }};
            }
            // LANES poses per sweep where their sines and cosines are tabled (the same
            // numbers as one pose at a time), the rest one by one.
            let mut lanes = vec![0.0; LANES * 3 * nt];
            let mut i = rows.start;
            while i < rows.end {
                let tabled = (i + LANES <= rows.end)
                    .then(|| -> Option<[&JointSinCos; LANES]> {
                        let mut sc = [ev.row_sin_cos(i)?; LANES];
                        for (l, v) in sc.iter_mut().enumerate().skip(1) {
                            *v = ev.row_sin_cos(i + l)?;
                        }
                        Some(sc)
                    })
                    .flatten();
                if let Some(sc) = tabled {
                    // (In pieces below glibc's `rep stosb` threshold: the same zeros, and
                    // instruction counts under callgrind that mean what they do natively.)
                    for piece in lanes.chunks_mut(3 * nt) {
                        piece.fill(0.0);
                    }
                    let q = std::array::from_fn(|l| &self.joints[i + l]);
                    let chains = ev
                        .chain(i)
                        .end_frame_position_jacobian_lanes(q, sc, &mut lanes, nt);
                    for (l, chain) in chains.into_iter().enumerate() {
                        emit!(i + l, |e: usize| lanes[e * LANES + l], chain);
                    }
                    i += LANES;
                } else {
                    let chain = ev.end_frame_row(i, &self.joints[i], &mut row, nt);
                    emit!(i, |e: usize| row[e], chain);
                    i += 1;
                }
            }
            return;
        }
        for i in rows {
            let pose = ev.row_jacobian(i, orient, &mut row);
            let w = self.weight(i);
            let r = self.measured[i] - pose.t;
            for k in 0..3 {
                for (c, &p) in free.iter().enumerate() {
                    line[c] = row[k * nt + p] * w[k];
                }
                f(&line, r[k] * w[k]);
            }
            if let Some(res) = res.as_deref_mut() {
                res.0.push(r);
            }
            if let Some(o) = &self.orientation {
                let wr = self.rot_weight(i);
                let e = rotation_error(&o.measured[i], &pose.r);
                for k in 0..3 {
                    for (c, &p) in free.iter().enumerate() {
                        line[c] = row[(3 + k) * nt + p] * wr;
                    }
                    f(&line, e[k] * wr);
                }
                if let Some(rot) = res.as_deref_mut().and_then(|r| r.1.as_mut()) {
                    rot.push(e);
                }
            }
        }
    }

    /// The normal equations `JᵀJ` and `Jᵀb` of the weighted free columns, accumulated block by
    /// block (memory independent of the number of poses).
    pub fn normal_equations(&self, params: &[f64], free: &[usize]) -> (DMatrix<f64>, DVector<f64>) {
        let (g, jtb, _) = self.normal_equations_and_reduced(params, free, false, None, None);
        (g, jtb)
    }

    /// [`PoseProblem::normal_equations`] and, with `reduced`, [`PoseProblem::reduced_system`]
    /// from the same pass over the rows (identical results to the two separate calls); with
    /// `res`, the residuals too (as [`PoseProblem::residuals`]).
    #[allow(clippy::type_complexity)]
    fn normal_equations_and_reduced(
        &self,
        params: &[f64],
        free: &[usize],
        reduced: bool,
        qsc: Option<&[JointSinCos]>,
        res: Option<&mut Residuals>,
    ) -> (
        DMatrix<f64>,
        DVector<f64>,
        Option<(DMatrix<f64>, DVector<f64>)>,
    ) {
        // Without the triangular system, the poses are taken in chunks that do not depend on
        // the thread count, in parallel on rayon's pool, and the chunks' sums added in order.
        let m = self.joints.len();
        let chunk = m.div_ceil(8).max(1024);
        if !reduced && m > chunk {
            use rayon::prelude::*;
            let want_res = res.is_some();
            let parts: Vec<(DMatrix<f64>, DVector<f64>, Option<Residuals>)> = (0..m)
                .step_by(chunk)
                .collect::<Vec<_>>()
                .into_par_iter()
                .map(|s| {
                    let mut r = want_res.then(Residuals::default);
                    let (g, jtb, _) = self.normal_rows(
                        params,
                        free,
                        false,
                        qsc,
                        s..(s + chunk).min(m),
                        r.as_mut(),
                    );
                    (g, jtb, r)
                })
                .collect();
            let nf = free.len();
            let mut g = DMatrix::zeros(nf, nf);
            let mut jtb = DVector::zeros(nf);
            if let Some(res) = res {
                res.0.clear();
                res.0.reserve(m);
                res.1 = self.orientation.map(|_| Vec::with_capacity(m));
                for (_, _, r) in &parts {
                    if let Some((p, o)) = r {
                        res.0.extend_from_slice(p);
                        if let (Some(all), Some(o)) = (res.1.as_mut(), o) {
                            all.extend_from_slice(o);
                        }
                    }
                }
            }
            for (pg, pj, _) in &parts {
                g += pg;
                jtb += pj;
            }
            return (g, jtb, None);
        }
        self.normal_rows(params, free, reduced, qsc, 0..m, res)
    }

    /// [`PoseProblem::normal_equations_and_reduced`] of the poses `rows`, in one sweep.
    #[allow(clippy::type_complexity)]
    fn normal_rows(
        &self,
        params: &[f64],
        free: &[usize],
        reduced: bool,
        qsc: Option<&[JointSinCos]>,
        rows: std::ops::Range<usize>,
        res: Option<&mut Residuals>,
    ) -> (
        DMatrix<f64>,
        DVector<f64>,
        Option<(DMatrix<f64>, DVector<f64>)>,
    ) {
        const BLOCK: usize = 1024;
        let mut red = reduced.then(|| BlockReducer::new(free.len()));
        let nf = free.len();
        let mut g = DMatrix::zeros(nf, nf);
        let mut jtb = DVector::zeros(nf);
        // Rows as columns of `blk` (contiguous writes); G += A·Aᵀ, Jᵀb += A·b per block.
        let mut blk = DMatrix::zeros(nf, BLOCK);
        let mut bb = DVector::zeros(BLOCK);
        let mut k = 0;
        let flush = |blk: &DMatrix<f64>,
                     bb: &DVector<f64>,
                     k: usize,
                     g: &mut DMatrix<f64>,
                     jtb: &mut DVector<f64>| {
            if k == 0 {
                return;
            }
            let a = blk.columns(0, k);
            g.gemm(1.0, &a, &a.transpose(), 1.0);
            // Jᵀb += A·b as nalgebra's `gemv` does it, a column (row of J) after the other:
            // the same products and sums, in contiguous loops.
            let y = jtb.as_mut_slice();
            for (col, &v) in blk.as_slice().chunks_exact(nf).take(k).zip(bb.iter()) {
                for (y, &x) in y.iter_mut().zip(col) {
                    *y += x * v;
                }
            }
        };
        self.for_each_row_in(params, free, qsc, rows, res, |row, b| {
            if let Some(red) = red.as_mut() {
                red.push(row, b);
            }
            blk.as_mut_slice()[k * nf..(k + 1) * nf].copy_from_slice(row);
            bb[k] = b;
            k += 1;
            if k == BLOCK {
                flush(&blk, &bb, k, &mut g, &mut jtb);
                k = 0;
            }
        });
        flush(&blk, &bb, k, &mut g, &mut jtb);
        let reduced = red.map(|red| {
            let (r, c, _) = red.finish();
            (r, c)
        });
        (g, jtb, reduced)
    }

    /// The triangular factor of the weighted free columns and the reduced residual
    /// (`‖JΔ − b‖² = ‖RΔ − c‖² + const`), by a streaming QR (as [`RowReducer`]).
    pub fn reduced_system(&self, params: &[f64], free: &[usize]) -> (DMatrix<f64>, DVector<f64>) {
        let mut red = BlockReducer::new(free.len());
        self.for_each_row(params, free, None, None, |row, b| red.push(row, b));
        let (r, c, _) = red.finish();
        (r, c)
    }
}

/// The compliance coefficients' Jacobian columns of pose `i`: the deflected joint's column
/// (its `Rz` parameter's, already in `out`) times the term's regressor.
fn append_compliance_columns(
    c: &ComplianceRows<'_>,
    i: usize,
    rows: usize,
    nt: usize,
    out: &mut [f64],
) {
    let n_terms = c.terms.len();
    for (t, &(_, theta, p)) in c.terms.iter().enumerate() {
        let g = c.regressors[i * n_terms + t];
        for r in 0..rows {
            out[r * nt + p] = out[r * nt + theta] * g;
        }
    }
}

fn distances(res: &[Vector3<f64>]) -> Vec<f64> {
    res.iter().map(|r| r.norm()).collect()
}

/// Solves `[js; diag(damp)] x = [b; 0]` in the least-squares sense by QR.
fn solve_augmented_qr(js: &DMatrix<f64>, b: &DVector<f64>, damp: &[f64]) -> Option<DVector<f64>> {
    let (rows, nf) = js.shape();
    let mut a = DMatrix::zeros(rows + nf, nf);
    a.view_mut((0, 0), (rows, nf)).copy_from(js);
    for (c, d) in damp.iter().enumerate() {
        a[(rows + c, c)] = *d;
    }
    let mut rhs = DVector::zeros(rows + nf);
    rhs.rows_mut(0, rows).copy_from(b);
    let qr = a.qr();
    qr.q_tr_mul(&mut rhs);
    let r = qr.r();
    r.solve_upper_triangular(&rhs.rows(0, nf).into_owned())
}

/// The null directions of a Levenberg-Marquardt run ([`LmOptions::null_rel_tol`]), found once
/// at the start: the steps stay in the span of the other right singular vectors of the
/// column-scaled Jacobian there, a fixed subspace of the free parameters (in their own units).
///
/// They are judged at the start, where the identifiability analysis judged the redundancies:
/// some are exact only there (px5/theta5 and pz5/alpha5 of the IRB 140 at the nominal
/// angles), and a step off the start turns them into directions of condition ≈ 1e4–1e5 along
/// which the run would creep again.
struct NullProjection {
    /// Basis of the kept directions in original units, nf × kept: `S₀·V_k` (S₀ the start's
    /// column scales), rows of null columns zero.
    basis: DMatrix<f64>,
    /// Directions left out.
    dropped: usize,
}

impl NullProjection {
    /// From the start's scaled `R` (columns scaled by `scale`, the inverse column norms);
    /// `None` when no direction is null (the ordinary step applies).
    fn new(r: &DMatrix<f64>, scale: &[f64], tol: f64) -> Option<Self> {
        let nf = r.ncols();
        // A column that is rounding noise (a parameter without effect) looks like a full
        // direction once scaled to unit norm: null when its norm is below tol × the largest.
        let max_norm = scale.iter().fold(0.0f64, |a, &s| a.max(1.0 / s));
        // (An exactly zero column, e.g. theta6's in the end frame, has scale 1: null too.)
        let null_col: Vec<bool> = scale
            .iter()
            .enumerate()
            .map(|(c, &s)| 1.0 / s < tol * max_norm || r.column(c).iter().all(|&v| v == 0.0))
            .collect();
        let mut rz = r.clone();
        for (c, &z) in null_col.iter().enumerate() {
            if z {
                rz.column_mut(c).fill(0.0);
            }
        }
        let svd = rz.svd(false, true);
        let vt = svd.v_t?;
        let s = &svd.singular_values;
        let max = s.iter().fold(0.0f64, |a, &b| a.max(b));
        let keep: Vec<usize> = (0..s.len()).filter(|&i| s[i] >= tol * max).collect();
        if keep.len() == nf || keep.is_empty() {
            return None;
        }
        Some(NullProjection {
            basis: DMatrix::from_fn(nf, keep.len(), |row, j| {
                if null_col[row] {
                    0.0
                } else {
                    vt[(keep[j], row)] * scale[row]
                }
            }),
            dropped: nf - keep.len(),
        })
    }

    /// The normal equations of the kept directions (`W = S⁻¹·basis`: `WᵀG_sW`, `WᵀD_sW`,
    /// `WᵀJ_sᵀb`) when their condition number is below 100 (k² < 1e4, as the Cholesky path of
    /// the unprojected step); `None` otherwise (the QR step applies).
    fn normal_system(
        &self,
        gram_s: &DMatrix<f64>,
        jtb_s: &DVector<f64>,
        dscaled: &[f64],
        scale: &[f64],
    ) -> Option<ProjectedNormal> {
        let (nf, k) = self.basis.shape();
        let w = DMatrix::from_fn(nf, k, |row, j| self.basis[(row, j)] / scale[row]);
        let g = w.transpose() * gram_s * &w;
        let ev = g.clone().symmetric_eigenvalues();
        let (max, min) = (ev.max(), ev.min());
        if !(min > 0.0 && (max / min).sqrt() < 100.0) {
            return None;
        }
        let dw = DMatrix::from_fn(nf, k, |row, j| w[(row, j)] * dscaled[row]);
        let d = w.transpose() * dw;
        let b = w.transpose() * jtb_s;
        Some(ProjectedNormal { w, g, d, b })
    }

    /// The damped step in scaled variables (`Δs = S⁻¹·basis·y`) restricted to the kept
    /// directions: `min ‖R_s Δs − c‖² + ‖diag(damp)·Δs‖²` over `y`, by QR.
    fn solve(
        &self,
        r: &DMatrix<f64>,
        c: &DVector<f64>,
        scale: &[f64],
        damp: &[f64],
    ) -> Option<DVector<f64>> {
        let (nf, k) = self.basis.shape();
        let w = DMatrix::from_fn(nf, k, |row, j| self.basis[(row, j)] / scale[row]);
        let rw = r * &w;
        let mut a = DMatrix::zeros(2 * nf, k);
        a.view_mut((0, 0), (nf, k)).copy_from(&rw);
        for (row, d) in damp.iter().enumerate() {
            for j in 0..k {
                a[(nf + row, j)] = d * w[(row, j)];
            }
        }
        let mut rhs = DVector::zeros(2 * nf);
        rhs.rows_mut(0, nf).copy_from(c);
        let qr = a.qr();
        qr.q_tr_mul(&mut rhs);
        let y = qr
            .r()
            .solve_upper_triangular(&rhs.rows(0, k).into_owned())?;
        Some(w * y)
    }
}

/// [`NullProjection::normal_system`]: the damped step is `W·y` with
/// `(WᵀG_sW + μ·WᵀD_sW) y = WᵀJ_sᵀb`.
struct ProjectedNormal {
    w: DMatrix<f64>,
    g: DMatrix<f64>,
    d: DMatrix<f64>,
    b: DVector<f64>,
}

impl ProjectedNormal {
    fn solve(&self, mu: f64) -> Option<DVector<f64>> {
        let a = &self.g + &self.d * mu;
        Some(&self.w * a.cholesky()?.solve(&self.b))
    }
}

/// Runs Levenberg-Marquardt from `start` over the parameters listed in `free`.
pub fn levenberg_marquardt(
    problem: &Problem<'_>,
    start: &[f64],
    free: &[usize],
    opts: &LmOptions,
) -> LmResult {
    levenberg_marquardt_pose(&problem.as_pose_problem(), start, free, opts)
}

/// Levenberg-Marquardt on full-pose / multi-reflector data: `start` and the result hold the
/// extended parameter vector ([`PoseProblem::n_total`]).
pub fn levenberg_marquardt_pose(
    problem: &PoseProblem<'_>,
    start: &[f64],
    free: &[usize],
    opts: &LmOptions,
) -> LmResult {
    levenberg_marquardt_from(problem, start, free, opts, None, None, None).0
}

/// [`levenberg_marquardt_pose`] whose passes accumulate the normal equations of all the
/// columns `all` (a superset of `free`; the steps use the free block): also returns `JᵀJ`
/// over `all` at the final parameters when the last pass was made there, for
/// [`information_from_normal`] without a pass of its own.
///
/// `qsc`: the rows' joints' sines and cosines ([`joint_sin_cos`]) when the caller has them.
pub(crate) fn levenberg_marquardt_with_information(
    problem: &PoseProblem<'_>,
    start: &[f64],
    free: &[usize],
    opts: &LmOptions,
    all: &[usize],
    qsc: Option<&[JointSinCos]>,
) -> (LmResult, Option<DMatrix<f64>>) {
    levenberg_marquardt_from(problem, start, free, opts, None, Some(all), qsc)
}

/// What several Levenberg-Marquardt runs from the same start over subsets of the same columns
/// share ([`StartSystem::new`]): the joints' sines and cosines, the start's residuals, and the
/// normal equations and triangular factor of all the columns there. A run over a subset takes
/// its first iteration's system from them ([`levenberg_marquardt_shared`]) instead of a pass
/// over every row: to rounding the same numbers.
#[derive(Debug, Clone)]
pub struct StartSystem {
    params: Vec<f64>,
    cols: Vec<usize>,
    qsc: Option<Vec<JointSinCos>>,
    res: Residuals,
    g: DMatrix<f64>,
    jtb: DVector<f64>,
    /// The triangular factor and reduced right-hand side of all the columns, when computed.
    reduced: Option<(DMatrix<f64>, DVector<f64>)>,
}

impl StartSystem {
    /// One pass over the rows at `params` for the columns `cols`.
    pub fn new(problem: &PoseProblem<'_>, params: &[f64], cols: &[usize]) -> Self {
        let qsc = problem
            .compliance
            .is_none()
            .then(|| joint_sin_cos(problem.joints));
        let mut res = Residuals::default();
        let (g, jtb, reduced) = problem.normal_equations_and_reduced(
            params,
            cols,
            true,
            qsc.as_deref(),
            Some(&mut res),
        );
        StartSystem {
            params: params.to_vec(),
            cols: cols.to_vec(),
            qsc,
            res,
            g,
            jtb,
            reduced,
        }
    }

    /// A start assembled by the caller: the parameters, the columns, the joints' sines and
    /// cosines, the residuals and the normal equations there (no triangular factor: a run
    /// that needs one computes it). For runs whose first systems come from a pass shared
    /// with other runs over other rows ([`fold_normal_equations`]).
    pub(crate) fn from_parts(
        params: Vec<f64>,
        cols: Vec<usize>,
        qsc: Option<Vec<JointSinCos>>,
        res: Residuals,
        (g, jtb): (DMatrix<f64>, DVector<f64>),
    ) -> Self {
        StartSystem {
            params,
            cols,
            qsc,
            res,
            g,
            jtb,
            reduced: None,
        }
    }

    /// The first iteration's normal equations and (unscaled) triangular system of `free`, a
    /// subset of the columns (the latter when computed); `None` when it is not one.
    #[allow(clippy::type_complexity)]
    fn select(
        &self,
        free: &[usize],
    ) -> Option<(
        DMatrix<f64>,
        DVector<f64>,
        Option<(DMatrix<f64>, DVector<f64>)>,
    )> {
        let pos: Vec<usize> = free
            .iter()
            .map(|p| self.cols.iter().position(|c| c == p))
            .collect::<Option<_>>()?;
        let k = pos.len();
        let g = DMatrix::from_fn(k, k, |a, b| self.g[(pos[a], pos[b])]);
        let jtb = DVector::from_fn(k, |a, _| self.jtb[pos[a]]);
        let Some((r, c)) = &self.reduced else {
            return Some((g, jtb, None));
        };
        if pos.iter().enumerate().all(|(a, &p)| a == p) && k == self.cols.len() {
            return Some((g, jtb, Some((r.clone(), c.clone()))));
        }
        // ‖J_S x − b‖² = ‖R[:, S] x − c‖² + const: R_S and its c from a QR of R[:, S].
        let rs = DMatrix::from_fn(r.nrows(), k, |i, j| r[(i, pos[j])]);
        let mut rhs = c.clone();
        let qr = rs.qr();
        qr.q_tr_mul(&mut rhs);
        Some((g, jtb, Some((qr.r(), rhs.rows(0, k).into_owned()))))
    }
}

/// The first normal equations of cross-validation folds from one pass over all the rows.
///
/// `problem` holds every row, unweighted positions of one reflector, its chain started at a
/// common frame `B` (`pre`); fold `f` is the problem of the rows with `fold_of[i] != f` and
/// the registration `regs[f]·B`. At `params`, each fold's Jacobian is the common one rotated
/// by `regs[f]`: its `JᵀJ` (rotation-invariant) is the sum of the other folds' blocks, and its
/// `Jᵀr = Σ J_Bᵀ·R_fᵀ·(m − regs[f]·p_B)` is accumulated for every fold in the same sweep (the
/// columns in the end frame, as the normal-equation passes take them). Each
/// fold's block is swept on its own (in parallel on rayon's pool) and the sums are taken in
/// fold order: the numbers do not depend on the thread count. Agrees with each fold's own
/// [`PoseProblem::normal_equations`] to rounding.
pub(crate) fn fold_normal_equations(
    problem: &PoseProblem<'_>,
    params: &[f64],
    free: &[usize],
    qsc: &[JointSinCos],
    fold_of: &[usize],
    regs: &[Pose],
) -> Vec<(DMatrix<f64>, DVector<f64>)> {
    use rayon::prelude::*;
    const BLOCK: usize = 1024;
    debug_assert!(
        problem.sigma.is_none()
            && problem.orientation.is_none()
            && problem.tools.is_none()
            && problem.compliance.is_none()
    );
    let k = regs.len();
    let nf = free.len();
    let nt = problem.n_total();
    let rt: Vec<Matrix3<f64>> = regs.iter().map(|r| r.r.transpose()).collect();
    let blocks: Vec<(DMatrix<f64>, Vec<DVector<f64>>)> = (0..k)
        .into_par_iter()
        .map(|f| {
            let ev = problem.evaluator_with(params, Some(qsc));
            let mut row = Vec::with_capacity(3 * nt);
            let mut g = DMatrix::zeros(nf, nf);
            let mut jtb = vec![DVector::zeros(nf); k];
            let mut blk = DMatrix::zeros(nf, BLOCK);
            let mut cols = 0;
            let mut u = vec![Vector3::zeros(); k];
            for i in (0..problem.joints.len()).filter(|&i| fold_of[i] == f) {
                // The columns in the end frame (as `for_each_row_in`): the residuals rotated
                // into it by the fold's registration and the end's orientation.
                let chain = ev.end_frame_row(i, &problem.joints[i], &mut row, nt);
                let pose = problem.pre.compose(&chain);
                let back = pose.r.transpose();
                for (h, uh) in u.iter_mut().enumerate() {
                    if h != f {
                        *uh = back
                            * (rt[h] * (problem.measured[i] - regs[h].transform_point(&pose.t)));
                    }
                }
                for (c, &p) in free.iter().enumerate() {
                    let (a, b, d) = (row[p], row[nt + p], row[2 * nt + p]);
                    for (h, uh) in u.iter().enumerate() {
                        if h != f {
                            jtb[h][c] += a * uh[0] + b * uh[1] + d * uh[2];
                        }
                    }
                }
                for r in 0..3 {
                    for (c, &p) in free.iter().enumerate() {
                        blk[(c, cols)] = row[r * nt + p];
                    }
                    cols += 1;
                    if cols == BLOCK {
                        g.gemm(1.0, &blk, &blk.transpose(), 1.0);
                        cols = 0;
                    }
                }
            }
            if cols > 0 {
                let a = blk.columns(0, cols);
                g.gemm(1.0, &a, &a.transpose(), 1.0);
            }
            (g, jtb)
        })
        .collect();
    (0..k)
        .map(|f| {
            let mut g = DMatrix::zeros(nf, nf);
            let mut jtb = DVector::zeros(nf);
            for (h, (gh, jh)) in blocks.iter().enumerate() {
                if h != f {
                    g += gh;
                    jtb += &jh[f];
                }
            }
            (g, jtb)
        })
        .collect()
}

/// [`levenberg_marquardt_pose`] from the start of `shared` (its parameters), over `free` (a
/// subset of its columns), with the first iteration's system taken from it.
pub fn levenberg_marquardt_shared(
    problem: &PoseProblem<'_>,
    shared: &StartSystem,
    free: &[usize],
    opts: &LmOptions,
) -> LmResult {
    levenberg_marquardt_from(
        problem,
        &shared.params,
        free,
        opts,
        Some(shared),
        None,
        None,
    )
    .0
}

/// The normal equations of a Levenberg-Marquardt pass: `JᵀJ`, `Jᵀb`, the triangular system
/// when asked for, and `JᵀJ` over the information columns when they were accumulated.
type PassSystem = (
    DMatrix<f64>,
    DVector<f64>,
    Option<(DMatrix<f64>, DVector<f64>)>,
    Option<DMatrix<f64>>,
);

fn levenberg_marquardt_from(
    problem: &PoseProblem<'_>,
    start: &[f64],
    free: &[usize],
    opts: &LmOptions,
    shared: Option<&StartSystem>,
    info_cols: Option<&[usize]>,
    given_qsc: Option<&[JointSinCos]>,
) -> (LmResult, Option<DMatrix<f64>>) {
    let mut params = start.to_vec();
    let mut first: Option<PassSystem> = shared
        .and_then(|s| s.select(free))
        .map(|(g, jtb, red)| (g, jtb, red, None));
    let shared = shared.filter(|_| first.is_some());
    let nf = free.len();
    // Positions of the free columns among the information columns.
    let info: Option<(&[usize], Vec<usize>)> = info_cols.and_then(|all| {
        let pos: Option<Vec<usize>> = free
            .iter()
            .map(|p| all.iter().position(|c| c == p))
            .collect();
        pos.map(|pos| (all, pos))
    });
    // The QR path's reduced system comes from the same pass as the normal equations when the
    // previous iteration took that path (the choice rarely changes between iterations).
    // (With null directions to find, the start needs R.)
    let mut prev_qr = opts.null_rel_tol > 0.0;
    // The joints' sines and cosines, once for all passes of this run (when they do not depend
    // on the parameters).
    let given_qsc =
        given_qsc.filter(|q| q.len() == problem.joints.len() && problem.compliance.is_none());
    let own_qsc = match (shared, given_qsc) {
        (Some(_), _) | (_, Some(_)) => None,
        (None, None) => problem
            .compliance
            .is_none()
            .then(|| joint_sin_cos(problem.joints)),
    };
    let qsc = match shared {
        Some(s) => s.qsc.as_deref(),
        None => given_qsc.or(own_qsc.as_deref()),
    };
    // One pass at `at`: over the information columns when there are some (and no triangular
    // system is asked for), the free block taken from them.
    let system = |at: &[f64], reduced: bool, res: Option<&mut Residuals>| -> PassSystem {
        match &info {
            Some((all, pos)) if !reduced => {
                let (ga, ja, _) = problem.normal_equations_and_reduced(at, all, false, qsc, res);
                let g = DMatrix::from_fn(nf, nf, |a, b| ga[(pos[a], pos[b])]);
                let jtb = DVector::from_fn(nf, |a, _| ja[pos[a]]);
                (g, jtb, None, Some(ga))
            }
            _ => {
                let (g, jtb, red) =
                    problem.normal_equations_and_reduced(at, free, reduced, qsc, res);
                (g, jtb, red, None)
            }
        }
    };
    // Without a shared start, the first pass gives the start's residuals and its normal
    // equations together.
    let mut res = match shared {
        Some(s) => s.res.clone(),
        None if nf > 0 => {
            let mut res = Residuals::default();
            first = Some(system(&params, prev_qr, Some(&mut res)));
            res
        }
        None => problem.residuals_with(&params, qsc),
    };
    let mut cost = problem.cost(&res);
    let mut history = vec![IterationStats {
        iteration: 0,
        error: ErrorStats::from_distances(&distances(&res.0)),
        mu: opts.mu0,
    }];
    let mut mu = opts.mu0;
    // Accepted costs, for the stall test.
    let mut costs = vec![cost];
    let mut iterations = 0;
    let mut termination = Termination::IterationLimit;
    if nf == 0 {
        return (
            finish(
                problem,
                params,
                free,
                0,
                Termination::Converged,
                history,
                res,
                opts.std_dev,
                None,
            ),
            None,
        );
    }
    // The normal equations at the current parameters, when no step was accepted after them
    // (the standard deviations need them at the end).
    let mut g_final: Option<DMatrix<f64>> = None;
    let mut g_info_final: Option<DMatrix<f64>> = None;
    let mut projection: Option<NullProjection> = None;
    while iterations < opts.max_iterations {
        let (g, jtb_raw, pre_reduced, g_info) = match first.take() {
            Some(system) => system,
            None => system(&params, prev_qr, None),
        };
        // Column scaling to unit norm: a change of variables Δ = S Δs that leaves the minimiser
        // of each damped subproblem unchanged when the damping is expressed in original units.
        let scale: Vec<f64> = (0..nf)
            .map(|c| {
                let nrm = g[(c, c)].max(0.0).sqrt();
                if nrm > 0.0 { 1.0 / nrm } else { 1.0 }
            })
            .collect();
        let gram_s = DMatrix::from_fn(nf, nf, |r, c| g[(r, c)] * scale[r] * scale[c]);
        let jtb_s = DVector::from_fn(nf, |r, _| jtb_raw[r] * scale[r]);
        // Damping in scaled variables: D_s = S·D·S (D = I or diag(JᵀJ)).
        let dscaled: Vec<f64> = (0..nf)
            .map(|c| {
                if opts.marquardt_scaling {
                    let d = gram_s[(c, c)];
                    if d > 0.0 { d } else { 1.0 }
                } else {
                    scale[c] * scale[c]
                }
            })
            .collect();
        let use_cholesky = projection.is_none()
            && match opts.solver {
                StepSolver::Cholesky => true,
                StepSolver::Auto => {
                    let ev = gram_s.clone().symmetric_eigenvalues();
                    let (max, min) = (ev.max(), ev.min());
                    min > 0.0 && (max / min).sqrt() < 100.0
                }
                StepSolver::Qr => false,
            };
        // For the QR path, reduce the tall system once (streaming): ‖JsΔ − b‖ = ‖RΔ − Qᵀb‖ +
        // const, and R(J·S) = R(J)·S, so each damping trial only factorises [R; √μ·D].
        let mut qr_system: Option<(DMatrix<f64>, DVector<f64>)> = pre_reduced.map(|(mut r, c)| {
            for (col, s) in scale.iter().enumerate() {
                r.column_mut(col).scale_mut(*s);
            }
            (r, c)
        });
        let reduce = |qr_system: &mut Option<(DMatrix<f64>, DVector<f64>)>| {
            if qr_system.is_none() {
                let (mut r, c) = problem.reduced_system(&params, free);
                for (col, s) in scale.iter().enumerate() {
                    r.column_mut(col).scale_mut(*s);
                }
                *qr_system = Some((r, c));
            }
        };
        if !use_cholesky && projection.is_none() {
            reduce(&mut qr_system);
        }
        // The null directions, judged once at the start (NullProjection).
        if iterations == 0 && opts.null_rel_tol > 0.0 && projection.is_none() {
            reduce(&mut qr_system);
            if let Some((r, _)) = &qr_system {
                projection = NullProjection::new(r, &scale, opts.null_rel_tol);
            }
        }
        let use_cholesky = use_cholesky && projection.is_none();
        // The kept directions' own normal equations, when they are well conditioned.
        let projected_normal = projection
            .as_ref()
            .and_then(|p| p.normal_system(&gram_s, &jtb_s, &dscaled, &scale));
        prev_qr = !use_cholesky && projected_normal.is_none();
        let (gram, jtb) = if use_cholesky {
            (Some(gram_s), Some(jtb_s))
        } else if projected_normal.is_some() {
            (None, Some(jtb_s))
        } else {
            (None, None)
        };
        let mut accepted = false;
        // The first trial of an iteration is usually accepted: its pass computes the next
        // iteration's normal equations along with its residuals (one sweep over the poses
        // instead of two), unless no iteration can follow and nothing needs them.
        let mut speculate = iterations + 1 < opts.max_iterations || opts.std_dev;
        while mu < 1e16 {
            let projected_step = projected_normal.as_ref().and_then(|pn| pn.solve(mu));
            let step_s = match (&gram, &jtb) {
                _ if projected_step.is_some() => projected_step,
                (Some(g), Some(g_b)) => {
                    let mut a = g.clone();
                    for c in 0..nf {
                        a[(c, c)] += mu * dscaled[c];
                    }
                    match a.cholesky() {
                        Some(ch) => Some(ch.solve(g_b)),
                        None => {
                            reduce(&mut qr_system);
                            let damp: Vec<f64> = dscaled.iter().map(|d| (mu * d).sqrt()).collect();
                            qr_system
                                .as_ref()
                                .and_then(|(r, c)| solve_augmented_qr(r, c, &damp))
                        }
                    }
                }
                _ => {
                    reduce(&mut qr_system);
                    let damp: Vec<f64> = dscaled.iter().map(|d| (mu * d).sqrt()).collect();
                    qr_system.as_ref().and_then(|(r, c)| match &projection {
                        Some(p) => p.solve(r, c, &scale, &damp),
                        None => solve_augmented_qr(r, c, &damp),
                    })
                }
            };
            let Some(step_s) = step_s else {
                mu *= opts.lambda;
                continue;
            };
            // The linear model predicts a decrease of about Δᵀ·Jᵀb: below rounding of the cost,
            // no trial can improve (each would cost a pass over every pose).
            if let Some(g_b) = &jtb
                && step_s.dot(g_b).abs() <= 1e-13 * cost
            {
                termination = Termination::Converged;
                break;
            }
            let mut trial = params.clone();
            for (c, &p) in free.iter().enumerate() {
                trial[p] += step_s[c] * scale[c];
            }
            let (trial_res, trial_system) = if std::mem::take(&mut speculate) {
                let mut r = Residuals::default();
                let system = system(&trial, prev_qr, Some(&mut r));
                (r, Some(system))
            } else {
                (problem.residuals_with(&trial, qsc), None)
            };
            let trial_cost = problem.cost(&trial_res);
            if trial_cost.is_finite() && trial_cost < cost {
                let rel = (cost - trial_cost) / cost.max(f64::MIN_POSITIVE);
                first = trial_system;
                params = trial;
                res = trial_res;
                cost = trial_cost;
                iterations += 1;
                history.push(IterationStats {
                    iteration: iterations,
                    error: ErrorStats::from_distances(&distances(&res.0)),
                    mu,
                });
                mu /= opts.lambda;
                accepted = true;
                if rel < opts.rel_cost_tol {
                    termination = Termination::Converged;
                } else if opts.stall_window > 0 && costs.len() >= opts.stall_window {
                    let old = costs[costs.len() - opts.stall_window];
                    if old - cost < opts.stall_rel_tol * old {
                        termination = Termination::Stalled;
                    }
                }
                costs.push(cost);
                break;
            }
            // A step that cannot change the cost any more means we are at the minimum.
            let step_norm = step_s.norm();
            if step_norm < 1e-12 || (trial_cost - cost).abs() <= 1e-15 * cost {
                termination = Termination::Converged;
                break;
            }
            mu *= opts.lambda;
        }
        (g_final, g_info_final) = if accepted {
            match &first {
                Some((g, _, _, gi)) => (Some(g.clone()), gi.clone()),
                None => (None, None),
            }
        } else {
            (Some(g.clone()), g_info)
        };
        if !accepted && termination != Termination::Converged {
            termination = Termination::NoImprovement;
        }
        if !accepted || matches!(termination, Termination::Converged | Termination::Stalled) {
            break;
        }
    }
    let mut out = finish(
        problem,
        params,
        free,
        iterations,
        termination,
        history,
        res,
        opts.std_dev,
        g_final,
    );
    out.null_directions = projection.map_or(0, |p| p.dropped);
    (out, g_info_final)
}

#[allow(clippy::too_many_arguments)]
fn finish(
    problem: &PoseProblem<'_>,
    params: Vec<f64>,
    free: &[usize],
    iterations: usize,
    termination: Termination,
    history: Vec<IterationStats>,
    residuals: (Vec<Vector3<f64>>, Option<Vec<Vector3<f64>>>),
    with_std_dev: bool,
    normal: Option<DMatrix<f64>>,
) -> LmResult {
    let std_dev = if with_std_dev {
        parameter_std_dev(problem, &params, free, &residuals, normal)
    } else {
        None
    };
    LmResult {
        params,
        free: free.to_vec(),
        iterations,
        termination,
        history,
        residuals: residuals.0,
        orientation_residuals: residuals.1,
        std_dev,
        null_directions: 0,
    }
}

/// Parameter standard deviations from `s²·(JᵀJ)⁻¹` with `s² = cost / (rows − nf)`, computed
/// from the R factor of the column-scaled Jacobian (`(JᵀJ)⁻¹ = S R⁻¹ R⁻ᵀ S`).
fn parameter_std_dev(
    problem: &PoseProblem<'_>,
    params: &[f64],
    free: &[usize],
    residuals: &(Vec<Vector3<f64>>, Option<Vec<Vector3<f64>>>),
    normal: Option<DMatrix<f64>>,
) -> Option<Vec<f64>> {
    let nf = free.len();
    let rows = problem.rows_per_pose() * problem.joints.len();
    if nf == 0 || rows <= nf {
        return None;
    }
    // Scales from the normal equations; R of the scaled Jacobian by a streaming QR.
    // JᵀJ at `params`: the last iteration's when no step followed it.
    let g = normal.unwrap_or_else(|| problem.normal_equations(params, free).0);
    let mut scale = vec![1.0; nf];
    for (c, s) in scale.iter_mut().enumerate() {
        let nrm = g[(c, c)].max(0.0).sqrt();
        if nrm == 0.0 {
            return None;
        }
        *s = 1.0 / nrm;
    }
    let gs = DMatrix::from_fn(nf, nf, |r, c| g[(r, c)] * scale[r] * scale[c]);
    // Well conditioned (k < 1e4): Cholesky of the scaled Gram matrix is accurate; otherwise QR.
    let r = match gs.clone().cholesky() {
        Some(ch)
            if {
                let l = ch.l_dirty();
                let d: Vec<f64> = (0..nf).map(|i| l[(i, i)].abs()).collect();
                let (lo, hi) = d
                    .iter()
                    .fold((f64::INFINITY, 0.0f64), |(a, b), v| (a.min(*v), b.max(*v)));
                lo > hi * 1e-4
            } =>
        {
            ch.l().transpose()
        }
        _ => {
            let (mut r, _) = problem.reduced_system(params, free);
            for (c, s) in scale.iter().enumerate() {
                r.column_mut(c).scale_mut(*s);
            }
            r
        }
    };
    let diag_min = (0..nf)
        .map(|i| r[(i, i)].abs())
        .fold(f64::INFINITY, f64::min);
    let diag_max = (0..nf).map(|i| r[(i, i)].abs()).fold(0.0, f64::max);
    if diag_min <= diag_max * 1e-12 {
        return None;
    }
    let rinv = r.solve_upper_triangular(&DMatrix::identity(nf, nf))?;
    let s2 = problem.cost(residuals) / (rows - nf) as f64;
    Some(
        (0..nf)
            .map(|c| (s2 * rinv.row(c).norm_squared()).sqrt() * scale[c])
            .collect(),
    )
}

/// The measurement information matrix over **all** model parameters,
/// `JᵀWJ / s²` with `s² = cost / (rows − n_free)` the residual variance estimated from the
/// fit (W the 1/σ² weights, if any), at `params`. Together with a prior it gives the
/// uncertainty of any prediction, including directions the data cannot see (their
/// information is zero). `None` without degrees of freedom.
pub fn information_matrix(
    problem: &Problem<'_>,
    params: &[f64],
    n_free: usize,
) -> Option<DMatrix<f64>> {
    pose_information_matrix(&problem.as_pose_problem(), params, n_free)
}

/// [`information_matrix`] for full-pose / multi-reflector problems: over the whole parameter
/// vector (model parameters, then extra reflector translations), orientation rows included with
/// their weights.
pub fn pose_information_matrix(
    problem: &PoseProblem<'_>,
    params: &[f64],
    n_free: usize,
) -> Option<DMatrix<f64>> {
    let n = problem.n_total();
    let rows = problem.rows_per_pose() * problem.joints.len();
    if rows <= n_free {
        return None;
    }
    let all: Vec<usize> = (0..n).collect();
    let mut res = Residuals::default();
    let (g, _, _) = problem.normal_equations_and_reduced(params, &all, false, None, Some(&mut res));
    information_from_normal(problem, g, &res, n_free)
}

/// [`pose_information_matrix`] from `JᵀJ` over all the columns and the residuals at the same
/// parameters ([`levenberg_marquardt_with_information`]).
pub(crate) fn information_from_normal(
    problem: &PoseProblem<'_>,
    g: DMatrix<f64>,
    residuals: &Residuals,
    n_free: usize,
) -> Option<DMatrix<f64>> {
    let rows = problem.rows_per_pose() * problem.joints.len();
    if rows <= n_free || g.nrows() != problem.n_total() {
        return None;
    }
    let cost = problem.cost(residuals);
    // Noise-free (simulated) data: a floor of (1e-6 mm)² per row keeps the matrix finite.
    let s2 = (cost / (rows - n_free) as f64).max(1e-12);
    if !s2.is_finite() {
        return None;
    }
    Some(g / s2)
}

/// Rows reduced per QR of a [`RowReducer`].
const REDUCER_BLOCK: usize = 1024;

/// Least-squares rows reduced block by block to the triangular factor (a "tall-skinny QR"):
/// after all rows `[a_i | b_i]` are pushed, `R` (n × n, upper triangular) and `c` satisfy
/// `‖A x − b‖² = ‖R x − c‖² + rest` for every `x`, with `AᵀA = RᵀR`. Memory is independent of
/// the number of rows.
///
/// The identifiability analysis uses this one (nalgebra's QR of `[R; block]`): which of two
/// exactly redundant parameters it removes is decided by rounding, and this keeps that choice
/// as it was. The LM passes use the faster `BlockReducer` (own Householder kernel).
#[derive(Debug, Clone)]
pub struct RowReducer {
    n: usize,
    r: DMatrix<f64>,
    c: DVector<f64>,
    rest: f64,
    buf: Vec<f64>,
    rhs: Vec<f64>,
}

impl RowReducer {
    /// A reducer of rows with `n` columns.
    pub fn new(n: usize) -> Self {
        RowReducer {
            n,
            r: DMatrix::zeros(n, n),
            c: DVector::zeros(n),
            rest: 0.0,
            buf: Vec::with_capacity(REDUCER_BLOCK * n),
            rhs: Vec::with_capacity(REDUCER_BLOCK),
        }
    }

    /// Adds one row `a` (length n) with right-hand side `b`.
    pub fn push(&mut self, a: &[f64], b: f64) {
        self.buf.extend_from_slice(&a[..self.n]);
        self.rhs.push(b);
        if self.rhs.len() == REDUCER_BLOCK {
            self.flush();
        }
    }

    fn flush(&mut self) {
        let k = self.rhs.len();
        if k == 0 {
            return;
        }
        let n = self.n;
        let nr = n + k;
        // [R; block] column-major, as nalgebra's `DMatrix` holds it.
        let mut a = vec![0.0; nr * n];
        for (c, col) in a.chunks_exact_mut(nr).enumerate() {
            col[..n].copy_from_slice(self.r.column(c).as_slice());
        }
        for (i, row) in self.buf.chunks_exact(n).enumerate() {
            for (c, v) in row.iter().enumerate() {
                a[c * nr + n + i] = *v;
            }
        }
        let mut rhs = Vec::with_capacity(nr);
        rhs.extend_from_slice(self.c.as_slice());
        rhs.extend_from_slice(&self.rhs);
        let diag = exact_qr::qr_in_place(&mut a, nr, n);
        exact_qr::q_tr_mul(&a, nr, &diag, &mut rhs);
        for c in 0..n {
            for r in 0..n {
                self.r[(r, c)] = match r.cmp(&c) {
                    std::cmp::Ordering::Less => a[c * nr + r],
                    std::cmp::Ordering::Equal => diag[c].abs(),
                    std::cmp::Ordering::Greater => 0.0,
                };
            }
        }
        self.c.as_mut_slice().copy_from_slice(&rhs[..n]);
        self.rest += exact_qr::dot(&rhs[n..], &rhs[n..]);
        self.buf.clear();
        self.rhs.clear();
    }

    /// The factor `R`, the reduced right-hand side `c` and the part of `‖b‖²` no `x` can
    /// explain.
    pub fn finish(mut self) -> (DMatrix<f64>, DVector<f64>, f64) {
        self.flush();
        (self.r, self.c, self.rest)
    }
}

/// nalgebra's Householder QR (`DMatrix::qr`, `QR::q_tr_mul`, `QR::r`) on a column-major
/// slice, operation for operation: the same products and sums in the same order, so the same
/// bits (a test compares them). It saves nalgebra's generic views and strided loops; the
/// identifiability analysis needs these bits (see [`RowReducer`]).
mod exact_qr {
    /// nalgebra's `dotx` on two vectors: eight partial sums over the leading multiples of 8,
    /// added pairwise (0+4, 1+5, 2+6, 3+7) into a sum from zero, then the tail one by one.
    #[inline(always)]
    pub(super) fn dot(a: &[f64], b: &[f64]) -> f64 {
        let b = &b[..a.len()];
        let (acc, tail) = super::lane_sums(a, b);
        let mut res = 0.0;
        res += acc[0] + acc[4];
        res += acc[1] + acc[5];
        res += acc[2] + acc[6];
        res += acc[3] + acc[7];
        for (x, y) in a[tail..].iter().zip(&b[tail..]) {
            res += x * y;
        }
        res
    }

    /// `Reflection::reflect_with_sign` on one column: `y ← factor·axis + sign·y` with
    /// `factor = −2·sign·(axis·y)`.
    #[inline(always)]
    fn reflect(axis: &[f64], y: &mut [f64], sign: f64) {
        let m_two = sign * -2.0;
        let factor = (dot(axis, y) - 0.0) * m_two;
        for (v, &x) in y.iter_mut().zip(axis) {
            *v = factor * x + sign * *v;
        }
    }

    /// `householder::reflection_axis_mut`: the axis in place; the signed norm and whether a
    /// reflection is needed.
    #[inline(always)]
    fn reflection_axis(axis: &mut [f64]) -> (f64, bool) {
        let sq = 0.0 + dot(axis, axis);
        let norm = sq.sqrt();
        let x0 = axis[0];
        let (modulus, sign) = if x0 >= 0.0 { (x0, 1.0) } else { (-x0, -1.0) };
        let signed_norm = sign * norm;
        let factor = (sq + modulus * norm) * 2.0;
        axis[0] += signed_norm;
        if factor != 0.0 {
            let s = factor.sqrt();
            for v in axis.iter_mut() {
                *v /= s;
            }
            let n2 = (0.0 + dot(axis, axis)).sqrt();
            for v in axis.iter_mut() {
                *v /= n2;
            }
            (-signed_norm, true)
        } else {
            (signed_norm, false)
        }
    }

    /// `QR::new` of the `nr × nc` column-major `a` (nr ≥ nc): the axes below the diagonal,
    /// `R` above it; returns the diagonal (signed, as nalgebra's `diag`).
    pub(super) fn qr_in_place(a: &mut [f64], nr: usize, nc: usize) -> Vec<f64> {
        #[cfg(target_arch = "x86_64")]
        {
            // SAFETY: the CPU has AVX2 (checked just before); it only lets the compiler use
            // wider lanes for the same per-element operations (Rust never fuses a multiply
            // and an add), so the bits are those of the plain version.
            if std::arch::is_x86_feature_detected!("avx2") {
                return unsafe { qr_in_place_avx2(a, nr, nc) };
            }
        }
        qr_in_place_plain(a, nr, nc)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn qr_in_place_avx2(a: &mut [f64], nr: usize, nc: usize) -> Vec<f64> {
        qr_in_place_plain(a, nr, nc)
    }

    #[inline(always)]
    fn qr_in_place_plain(a: &mut [f64], nr: usize, nc: usize) -> Vec<f64> {
        let mut diag = vec![0.0; nc];
        for i in 0..nc {
            let (left, right) = a.split_at_mut((i + 1) * nr);
            let axis = &mut left[i * nr + i..];
            let (norm, reflect_rest) = reflection_axis(axis);
            diag[i] = norm;
            if reflect_rest {
                let sign = norm.signum();
                for col in right.chunks_exact_mut(nr).take(nc - i - 1) {
                    reflect(axis, &mut col[i..], sign);
                }
            }
        }
        diag
    }

    /// `QR::q_tr_mul` on one vector: `rhs ← Qᵀ rhs`.
    pub(super) fn q_tr_mul(a: &[f64], nr: usize, diag: &[f64], rhs: &mut [f64]) {
        for (i, d) in diag.iter().enumerate() {
            reflect(&a[i * nr + i..(i + 1) * nr], &mut rhs[i..], d.signum());
        }
    }
}

/// The products of `a · b` (of one length) over its leading multiples of 8 in eight partial
/// sums, lane `j` adding those at indices `j`, `j + 8`, … in order, and where the tail after
/// them starts. Both dot products add the lanes from here, each in its own order: [`dot`]
/// as a tree, [`exact_qr::dot`] as nalgebra does (its bits are the analysis's).
#[inline(always)]
fn lane_sums(a: &[f64], b: &[f64]) -> ([f64; 8], usize) {
    let mut acc = [0.0f64; 8];
    for (x, y) in a.chunks_exact(8).zip(b.chunks_exact(8)) {
        for j in 0..8 {
            acc[j] += x[j] * y[j];
        }
    }
    (acc, a.len() - a.len() % 8)
}

/// `a · b` with eight partial sums (a sequential sum cannot use SIMD lanes).
#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let (acc, at) = lane_sums(a, b);
    let mut tail = 0.0;
    for (x, y) in a[at..].iter().zip(&b[at..]) {
        tail += x * y;
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// [`RowReducer`] for the Levenberg-Marquardt passes: the same reduction, but each block of
/// rows is stored column by column and eliminated below `R` by Householder reflections that
/// touch only row `j` of `R` and the block (the rest of `R`'s column `j` is already zero), so
/// the work is dot products and updates over contiguous columns.
#[derive(Debug, Clone)]
pub(crate) struct BlockReducer {
    n: usize,
    /// `R`, column-major (`r[j * n + i]` = R(i, j)).
    r: Vec<f64>,
    c: Vec<f64>,
    rest: f64,
    /// The block, column-major: column `j` is `blk[j * REDUCER_BLOCK ..][..k]`.
    blk: Vec<f64>,
    rhs: Vec<f64>,
}

impl BlockReducer {
    /// A reducer of rows with `n` columns.
    pub(crate) fn new(n: usize) -> Self {
        BlockReducer {
            n,
            r: vec![0.0; n * n],
            c: vec![0.0; n],
            rest: 0.0,
            blk: vec![0.0; REDUCER_BLOCK * n],
            rhs: Vec::with_capacity(REDUCER_BLOCK),
        }
    }

    /// Adds one row `a` (length n) with right-hand side `b`.
    pub(crate) fn push(&mut self, a: &[f64], b: f64) {
        let k = self.rhs.len();
        for (j, v) in a[..self.n].iter().enumerate() {
            self.blk[j * REDUCER_BLOCK + k] = *v;
        }
        self.rhs.push(b);
        if self.rhs.len() == REDUCER_BLOCK {
            self.flush();
        }
    }

    fn flush(&mut self) {
        let k = self.rhs.len();
        if k == 0 {
            return;
        }
        let n = self.n;
        for j in 0..n {
            let (head, tail) = self.blk.split_at_mut((j + 1) * REDUCER_BLOCK);
            let vj = &head[j * REDUCER_BLOCK..j * REDUCER_BLOCK + k];
            let sigma = dot(vj, vj);
            if sigma == 0.0 {
                continue;
            }
            let x0 = self.r[j * n + j];
            let norm = (x0 * x0 + sigma).sqrt();
            let alpha = if x0 > 0.0 { -norm } else { norm };
            let v0 = x0 - alpha;
            // H = I − β v vᵀ with v = [v0; vj], β = 2 / vᵀv.
            let beta = 2.0 / (v0 * v0 + sigma);
            self.r[j * n + j] = alpha;
            for l in j + 1..n {
                let col = &mut tail[(l - j - 1) * REDUCER_BLOCK..(l - j - 1) * REDUCER_BLOCK + k];
                let f = beta * (v0 * self.r[l * n + j] + dot(vj, col));
                self.r[l * n + j] -= f * v0;
                for (x, a) in col.iter_mut().zip(vj) {
                    *x -= f * a;
                }
            }
            let f = beta * (v0 * self.c[j] + dot(vj, &self.rhs));
            self.c[j] -= f * v0;
            for (x, a) in self.rhs.iter_mut().zip(vj) {
                *x -= f * a;
            }
        }
        self.rest += self.rhs.iter().map(|v| v * v).sum::<f64>();
        self.rhs.clear();
    }

    /// The factor `R`, the reduced right-hand side `c` and the part of `‖b‖²` no `x` can
    /// explain.
    pub(crate) fn finish(mut self) -> (DMatrix<f64>, DVector<f64>, f64) {
        self.flush();
        let n = self.n;
        (
            DMatrix::from_vec(n, n, self.r),
            DVector::from_vec(self.c),
            self.rest,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The campaign's data in the robot base (no registration), without weights.
    fn unregistered<'a>(m: &'a Model, c: &'a crate::simulation::Campaign) -> Problem<'a> {
        Problem {
            model: m,
            pre: Pose::identity(),
            joints: &c.joints,
            measured: &c.measured,
            sigma: None,
        }
    }

    /// nalgebra's QR of `[R; block]`, as `RowReducer` did it before `exact_qr`.
    fn nalgebra_reduce(n: usize, rows: &[(Vec<f64>, f64)]) -> (DMatrix<f64>, DVector<f64>, f64) {
        let (mut r, mut c, mut rest) = (DMatrix::zeros(n, n), DVector::zeros(n), 0.0);
        for blk in rows.chunks(REDUCER_BLOCK) {
            let k = blk.len();
            let mut a = DMatrix::zeros(n + k, n);
            a.view_mut((0, 0), (n, n)).copy_from(&r);
            let mut rhs = DVector::zeros(n + k);
            rhs.rows_mut(0, n).copy_from(&c);
            for (i, (row, b)) in blk.iter().enumerate() {
                for (j, v) in row.iter().enumerate() {
                    a[(n + i, j)] = *v;
                }
                rhs[n + i] = *b;
            }
            let qr = a.qr();
            qr.q_tr_mul(&mut rhs);
            r = qr.r();
            c = rhs.rows(0, n).into_owned();
            rest += rhs.rows(n, k).norm_squared();
        }
        (r, c, rest)
    }

    #[test]
    fn row_reducer_gives_nalgebras_qr_bit_for_bit() {
        // The identifiability analysis's removal order among exactly redundant parameters is
        // decided by rounding: its reducer must give nalgebra's bits. Rows of the IRB 140's
        // Jacobian (theta6's column zero, exact redundancies, a last partial block) with
        // right-hand sides, and random rows with a negative leading entry and a zero column.
        let m = crate::robots::irb140();
        let c = crate::simulation::table35_campaign(&m, 700, 5);
        let n = m.n_params();
        let mut jac = Vec::new();
        let mut rows = Vec::new();
        for (i, q) in c.joints.iter().enumerate() {
            m.jacobian(&m.nominal, q, false, &mut jac);
            for k in 0..3 {
                rows.push((jac[k * n..(k + 1) * n].to_vec(), c.measured[i][k] * 1e-3));
            }
        }
        let mut state = 0x2545F4914F6CDD1Du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let random: Vec<(Vec<f64>, f64)> = (0..1500)
            .map(|_| {
                let mut row: Vec<f64> = (0..7).map(|_| next()).collect();
                row[0] = -row[0].abs() - 0.1;
                row[4] = 0.0;
                (row, next())
            })
            .collect();
        for (n, rows) in [(n, &rows), (7, &random)] {
            let mut red = RowReducer::new(n);
            for (row, b) in rows.iter() {
                red.push(row, *b);
            }
            let (r, c, rest) = red.finish();
            let (r0, c0, rest0) = nalgebra_reduce(n, rows);
            let bits = |m: &[f64]| m.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(r.as_slice()), bits(r0.as_slice()));
            assert_eq!(bits(c.as_slice()), bits(c0.as_slice()));
            assert_eq!(rest.to_bits(), rest0.to_bits());
            // And a real reduction: RᵀR is AᵀA.
            let g: f64 = rows.iter().map(|(a, _)| a[0] * a[0]).sum();
            assert!((r.column(0).norm_squared() - g).abs() <= 1e-9 * g);
        }
    }

    #[test]
    fn stall_test_stops_a_creeping_run_near_where_the_limit_would() {
        // All 30 parameters of the IRB 140 (exact redundancies): LM creeps along the null
        // space to the iteration limit; with a stall test of 1e-4 over 3 iterations it stops
        // early with `Stalled`, at a cost within that fraction of the 50-iteration run's.
        let m = crate::robots::irb140();
        let c = crate::simulation::table35_campaign(&m, 200, 3);
        let problem = unregistered(&m, &c);
        let all: Vec<usize> = (0..m.n_params()).collect();
        let full = levenberg_marquardt(&problem, &m.nominal, &all, &LmOptions::default());
        assert_eq!(full.termination, Termination::IterationLimit);
        let opts = LmOptions {
            stall_window: 3,
            stall_rel_tol: 1e-4,
            ..LmOptions::default()
        };
        let stalled = levenberg_marquardt(&problem, &m.nominal, &all, &opts);
        assert_eq!(stalled.termination, Termination::Stalled);
        assert!(stalled.iterations >= 3 && stalled.iterations < 50);
        let cost = |r: &LmResult| r.residuals.iter().map(|e| e.norm_squared()).sum::<f64>();
        let (a, b) = (cost(&stalled), cost(&full));
        assert!(a >= b && a - b < 1e-3 * b, "{a} vs {b}");
        // Off by default: the same run as without the field.
        assert_eq!(LmOptions::default().stall_window, 0);
    }

    #[test]
    fn null_directions_found_at_the_start_make_the_unreduced_run_converge() {
        // All 30 parameters of the IRB 140: five null directions at the start (theta6 has no
        // effect; theta1/gamma_b, pz1/pz_b exactly redundant; px5/theta5 and pz5/alpha5 at the
        // nominal angles). Ignoring them, LM converges in a few iterations to the reduced
        // model's fit, without moving along them.
        let m = crate::robots::irb140();
        let c = crate::simulation::table35_campaign(&m, 200, 3);
        let problem = unregistered(&m, &c);
        let all: Vec<usize> = (0..m.n_params()).collect();
        let opts = LmOptions {
            null_rel_tol: 1e-10,
            std_dev: false,
            ..LmOptions::default()
        };
        let r = levenberg_marquardt(&problem, &m.nominal, &all, &opts);
        assert_eq!(r.termination, Termination::Converged);
        assert!(r.iterations <= 5, "{} iterations", r.iterations);
        assert_eq!(r.null_directions, 5);
        let creep = levenberg_marquardt(&problem, &m.nominal, &all, &LmOptions::default());
        assert_eq!(creep.null_directions, 0);
        let cost = |r: &LmResult| r.residuals.iter().map(|e| e.norm_squared()).sum::<f64>();
        // The reduced model (the five removed): the same fit to 1e-4 of the cost (the kept
        // subspace is not exactly the reduced set: px5/theta5, pz5/alpha5 are first-order).
        let gone = ["theta6", "theta1", "px5", "pz5", "pz1"].map(|n| m.param_index(n).unwrap());
        let set: Vec<usize> = all.iter().copied().filter(|p| !gone.contains(p)).collect();
        let reduced = levenberg_marquardt(&problem, &m.nominal, &set, &LmOptions::default());
        let (a, b, c) = (cost(&r), cost(&creep), cost(&reduced));
        assert!((a - c).abs() < 1e-4 * c, "{a} vs reduced {c}");
        // The creep walks on along the curved valley (second-order effects of the
        // redundancies) to a cost lower by a fraction of a percent.
        assert!(b < a && a - b < 1e-2 * b, "{a} vs creep {b}");
        // theta6 (no effect) and the exactly redundant sums stay where they started.
        let idx = |n: &str| m.param_index(n).unwrap();
        assert_eq!(r.params[idx("theta6")], m.nominal[idx("theta6")]);
        let d = |p: &str| r.params[idx(p)] - m.nominal[idx(p)];
        assert!(
            (d("pz1") - d("pz_b")).abs() < 1e-9,
            "{} {}",
            d("pz1"),
            d("pz_b")
        );
        assert!((d("pz1") + d("pz_b")).abs() > 1e-3);
    }

    #[test]
    fn block_reducer_matches_a_dense_qr() {
        // 2500 rows (three blocks) of a badly scaled 7-column problem.
        let (m, n) = (2500, 7);
        let a = DMatrix::from_fn(m, n, |i, j| {
            let x = ((i * 31 + j * 17) % 97) as f64 / 97.0 - 0.5;
            x * 10f64.powi(j as i32 - 3) + if j == 6 { 1e-3 * (i as f64).sin() } else { 0.0 }
        });
        let b = DVector::from_fn(m, |i, _| ((i * 7) % 13) as f64 - 6.0);
        let mut red = BlockReducer::new(n);
        for i in 0..m {
            let row: Vec<f64> = a.row(i).iter().copied().collect();
            red.push(&row, b[i]);
        }
        let (r, c, rest) = red.finish();
        // RᵀR = AᵀA, Rᵀc = Aᵀb, ‖c‖² + rest = ‖b‖², R upper triangular.
        let ata = a.transpose() * &a;
        let err = (r.transpose() * &r - &ata).norm() / ata.norm();
        assert!(err < 1e-13, "RᵀR vs AᵀA: {err:e}");
        let atb = a.transpose() * &b;
        assert!((r.transpose() * &c - &atb).norm() < 1e-10 * atb.norm());
        assert!((c.norm_squared() + rest - b.norm_squared()).abs() < 1e-10 * b.norm_squared());
        for i in 0..n {
            for j in 0..i {
                assert_eq!(r[(i, j)], 0.0);
            }
        }
        // The least-squares solution equals the normal equations' one.
        let x = r.solve_upper_triangular(&c).unwrap();
        let y = ata.cholesky().unwrap().solve(&atb);
        assert!((x - &y).norm() < 1e-8 * y.norm());
    }
}
