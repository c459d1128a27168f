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
use crate::kinematics::{Model, Pose};
use crate::stats::ErrorStats;
use nalgebra::{DMatrix, DVector, Matrix3, Vector3};
use serde::Serialize;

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
}

impl std::fmt::Display for Termination {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Termination::Converged => "converged",
            Termination::NoImprovement => "no improvement possible",
            Termination::IterationLimit => "iteration limit",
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

    /// Position residuals (mm) and, with orientation data, orientation errors (rad).
    pub fn residuals(&self, params: &[f64]) -> (Vec<Vector3<f64>>, Option<Vec<Vector3<f64>>>) {
        let m = self.joints.len();
        let mut pos = Vec::with_capacity(m);
        let mut rot = self.orientation.map(|_| Vec::with_capacity(m));
        let mut buf = Vec::new();
        for i in 0..m {
            let p = self.row_params(params, i, &mut buf);
            let pose = self
                .pre
                .compose(&self.model.fk(p, &self.row_joints(params, i)));
            pos.push(self.measured[i] - pose.t);
            if let (Some(o), Some(r)) = (&self.orientation, rot.as_mut()) {
                r.push(rotation_error(&o.measured[i], &pose.r));
            }
        }
        (pos, rot)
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
    /// device frame, unweighted; `out` is `rows × n_total`, row-major. Returns the pose.
    pub fn row_jacobian(
        &self,
        params: &[f64],
        i: usize,
        orientation: bool,
        one: &mut Vec<f64>,
        out: &mut Vec<f64>,
    ) -> Pose {
        let n = self.model.n_params();
        let nt = self.n_total();
        let rows = if orientation { 6 } else { 3 };
        let mut buf = Vec::new();
        let p = self.row_params(params, i, &mut buf);
        let q = self.row_joints(params, i);
        let tcp = self.model.jacobian(p, &q, orientation, one);
        out.clear();
        out.resize(rows * nt, 0.0);
        for blk in 0..rows / 3 {
            for c in 0..n {
                let v = self.pre.r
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
        if let Some(t) = self.tools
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
        if let Some(c) = &self.compliance {
            append_compliance_columns(c, i, rows, nt, out);
        }
        self.pre.compose(&tcp)
    }
}

impl PoseProblem<'_> {
    /// Calls `f(jacobian_row, residual)` for every weighted row (free columns only).
    fn for_each_row(&self, params: &[f64], free: &[usize], mut f: impl FnMut(&[f64], f64)) {
        let m = self.joints.len();
        let nt = self.n_total();
        let orient = self.orientation.is_some();
        let mut one = Vec::with_capacity(6 * nt);
        let mut row = Vec::with_capacity(6 * nt);
        let mut line = vec![0.0; free.len()];
        for i in 0..m {
            let pose = self.row_jacobian(params, i, orient, &mut one, &mut row);
            let w = self.weight(i);
            let r = self.measured[i] - pose.t;
            for k in 0..3 {
                for (c, &p) in free.iter().enumerate() {
                    line[c] = row[k * nt + p] * w[k];
                }
                f(&line, r[k] * w[k]);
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
            }
        }
    }

    /// The normal equations `JᵀJ` and `Jᵀb` of the weighted free columns, accumulated block by
    /// block (memory independent of the number of poses).
    pub fn normal_equations(&self, params: &[f64], free: &[usize]) -> (DMatrix<f64>, DVector<f64>) {
        const BLOCK: usize = 1024;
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
            jtb.gemv(1.0, &a, &bb.rows(0, k), 1.0);
        };
        self.for_each_row(params, free, |row, b| {
            blk.column_mut(k).copy_from_slice(row);
            bb[k] = b;
            k += 1;
            if k == BLOCK {
                flush(&blk, &bb, k, &mut g, &mut jtb);
                k = 0;
            }
        });
        flush(&blk, &bb, k, &mut g, &mut jtb);
        (g, jtb)
    }

    /// The triangular factor of the weighted free columns and the reduced residual
    /// (`‖JΔ − b‖² = ‖RΔ − c‖² + const`), by a streaming QR ([`RowReducer`]).
    pub fn reduced_system(&self, params: &[f64], free: &[usize]) -> (DMatrix<f64>, DVector<f64>) {
        let mut red = RowReducer::new(free.len());
        self.for_each_row(params, free, |row, b| red.push(row, b));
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
    let mut params = start.to_vec();
    let mut res = problem.residuals(&params);
    let mut cost = problem.cost(&res);
    let mut history = vec![IterationStats {
        iteration: 0,
        error: ErrorStats::from_distances(&distances(&res.0)),
        mu: opts.mu0,
    }];
    let mut mu = opts.mu0;
    let mut iterations = 0;
    let mut termination = Termination::IterationLimit;
    let nf = free.len();
    if nf == 0 {
        return finish(
            problem,
            params,
            free,
            0,
            Termination::Converged,
            history,
            res,
            opts.std_dev,
        );
    }
    while iterations < opts.max_iterations {
        let (g, jtb_raw) = problem.normal_equations(&params, free);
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
        let use_cholesky = match opts.solver {
            StepSolver::Cholesky => true,
            StepSolver::Auto => {
                let ev = gram_s.clone().symmetric_eigenvalues();
                let (max, min) = (ev.max(), ev.min());
                min > 0.0 && (max / min).sqrt() < 100.0
            }
            StepSolver::Qr => false,
        };
        let (gram, jtb) = if use_cholesky {
            (Some(gram_s), Some(jtb_s))
        } else {
            (None, None)
        };
        // For the QR path, reduce the tall system once (streaming): ‖JsΔ − b‖ = ‖RΔ − Qᵀb‖ +
        // const, and R(J·S) = R(J)·S, so each damping trial only factorises [R; √μ·D].
        let mut qr_system: Option<(DMatrix<f64>, DVector<f64>)> = None;
        let reduce = |qr_system: &mut Option<(DMatrix<f64>, DVector<f64>)>| {
            if qr_system.is_none() {
                let (mut r, c) = problem.reduced_system(&params, free);
                for (col, s) in scale.iter().enumerate() {
                    r.column_mut(col).scale_mut(*s);
                }
                *qr_system = Some((r, c));
            }
        };
        if !use_cholesky {
            reduce(&mut qr_system);
        }
        let mut accepted = false;
        while mu < 1e16 {
            let step_s = match (&gram, &jtb) {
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
                    qr_system
                        .as_ref()
                        .and_then(|(r, c)| solve_augmented_qr(r, c, &damp))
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
            let trial_res = problem.residuals(&trial);
            let trial_cost = problem.cost(&trial_res);
            if trial_cost.is_finite() && trial_cost < cost {
                let rel = (cost - trial_cost) / cost.max(f64::MIN_POSITIVE);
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
                }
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
        if !accepted && termination != Termination::Converged {
            termination = Termination::NoImprovement;
        }
        if !accepted || termination == Termination::Converged {
            break;
        }
    }
    finish(
        problem,
        params,
        free,
        iterations,
        termination,
        history,
        res,
        opts.std_dev,
    )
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
) -> LmResult {
    let std_dev = if with_std_dev {
        parameter_std_dev(problem, &params, free, &residuals)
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
    }
}

/// Parameter standard deviations from `s²·(JᵀJ)⁻¹` with `s² = cost / (rows − nf)`, computed
/// from the R factor of the column-scaled Jacobian (`(JᵀJ)⁻¹ = S R⁻¹ R⁻ᵀ S`).
fn parameter_std_dev(
    problem: &PoseProblem<'_>,
    params: &[f64],
    free: &[usize],
    residuals: &(Vec<Vector3<f64>>, Option<Vec<Vector3<f64>>>),
) -> Option<Vec<f64>> {
    let nf = free.len();
    let rows = problem.rows_per_pose() * problem.joints.len();
    if nf == 0 || rows <= nf {
        return None;
    }
    // Scales from the normal equations; R of the scaled Jacobian by a streaming QR.
    let (g, _) = problem.normal_equations(params, free);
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
    let (g, _) = problem.normal_equations(params, &all);
    let cost = problem.cost(&problem.residuals(params));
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
        let mut a = DMatrix::zeros(n + k, n);
        a.view_mut((0, 0), (n, n)).copy_from(&self.r);
        for (i, row) in self.buf.chunks_exact(n).enumerate() {
            for (c, v) in row.iter().enumerate() {
                a[(n + i, c)] = *v;
            }
        }
        let mut rhs = DVector::zeros(n + k);
        rhs.rows_mut(0, n).copy_from(&self.c);
        for (i, v) in self.rhs.iter().enumerate() {
            rhs[n + i] = *v;
        }
        let qr = a.qr();
        qr.q_tr_mul(&mut rhs);
        self.r = qr.r();
        self.c = rhs.rows(0, n).into_owned();
        self.rest += rhs.rows(n, k).norm_squared();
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
