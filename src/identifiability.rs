//! Identifiability analysis: Jacobian column scaling, SVD, condition number and the removal of
//! redundant parameters (SPEC §4, thesis §2.5 / §3.4).
//!
//! 1. Column `i` of the position Jacobian is multiplied by `σ_i = 1 / max over poses ‖∂p/∂p_i‖`
//!    (mm and rad): the parameter change that moves the measured point by at most 1 mm to first
//!    order.
//! 2. SVD of the scaled Jacobian; condition number `k = s_1 / s_r`.
//! 3. While `k > 100`, the parameter with the largest |entry| in the right-singular vector of
//!    the smallest singular value is removed. When the two largest |entries| differ by less than
//!    0.02 (a mutually redundant pair), the length is removed if exactly one of the two is a
//!    length, otherwise the one later in the chain.
//! 4. The loop also stops when a removal no longer lowers `k` meaningfully (by 10 %, looking one
//!    removal ahead so that a redundant *pair* such as px5/pz5 is not mistaken for noise).
//!
//! The Jacobian of all candidate parameters is reduced once to its `R` factor (QR); since
//! `J[:, S] = Q·R[:, S]`, every step works on a small `n × |S|` matrix, whatever the number of
//! poses.
//!
//! [`analyse_pose`] runs the same loop on full-pose / multi-reflector data: orientation rows
//! (weighted in mm per rad) count towards the column norms, and the extra reflectors' offsets
//! are candidates like any other length.

use crate::identification::PoseProblem;
use crate::kinematics::{Model, Pose};
use nalgebra::{DMatrix, Vector3};
use serde::Serialize;

/// Poses per parallel task of the analysis's Jacobian rows.
const ANALYSIS_CHUNK: usize = 256;
/// Poses whose rows are computed while the previous batch is reduced.
const ANALYSIS_BATCH: usize = 2048;

/// Settings of the removal loop.
#[derive(Debug, Clone, Copy)]
pub struct AnalysisOptions {
    /// Stop when the condition number is below this (100 in the thesis).
    pub k_max: f64,
    /// A removal must lower k by at least this fraction (0.1).
    pub min_improvement: f64,
    /// Two |entries| closer than this are a redundant pair (0.02).
    pub tie_tolerance: f64,
}

impl Default for AnalysisOptions {
    fn default() -> Self {
        AnalysisOptions {
            k_max: 100.0,
            min_improvement: 0.1,
            tie_tolerance: 0.02,
        }
    }
}

/// One row of the Table 4.1-style report. Row `i` describes the candidates without the first
/// `i` entries of [`Analysis::removed`].
#[derive(Debug, Clone, Serialize)]
pub struct RemovalStep {
    /// Number of free parameters at this step.
    pub n_params: usize,
    /// Condition number of the scaled Jacobian of those parameters.
    pub k: f64,
    /// Parameter removed after this step (`None` on the last row).
    pub removed: Option<usize>,
    /// Singular values (descending) of the scaled Jacobian at this step.
    pub singular_values: Vec<f64>,
    /// The other parameters of the direction the data cannot see, when a parameter is removed:
    /// those whose entry in the last right-singular vector is at least 0.3 of the removed
    /// one's (largest first). The removed parameter cannot be separated from them.
    pub partners: Vec<usize>,
}

/// Why the removal loop stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// `k` fell below the threshold.
    ConditionReached,
    /// Removing more parameters no longer lowered `k` meaningfully.
    NoImprovement,
    /// No parameter left to remove.
    Exhausted,
}

/// Result of the identifiability analysis.
#[derive(Debug, Clone, Serialize)]
pub struct Analysis {
    /// One entry per loop step, the full candidate set first.
    pub steps: Vec<RemovalStep>,
    /// Parameters kept for identification, in model order.
    pub free: Vec<usize>,
    /// Removed parameters in removal order (including those with no effect at all).
    pub removed: Vec<usize>,
    /// Parameters whose columns are identically zero (no effect on the measured point).
    pub no_effect: Vec<usize>,
    /// Column scales σ_i of all model parameters (0 for those not among the candidates).
    pub scales: Vec<f64>,
    /// Condition number of the final set.
    pub final_k: f64,
    /// Why the loop stopped.
    pub stop: StopReason,
}

/// The scaled position Jacobian of the `candidates` columns (3m × |candidates|) and the scales.
/// A column whose largest norm is below 1e-9 of the largest column's has scale 0 (no effect).
pub fn scaled_jacobian(
    model: &Model,
    params: &[f64],
    pre: &Pose,
    joints: &[[f64; 6]],
    candidates: &[usize],
) -> (DMatrix<f64>, Vec<f64>) {
    let n = model.n_params();
    let m = joints.len();
    let mut j = DMatrix::zeros(3 * m, candidates.len());
    let mut max_norm = vec![0.0f64; candidates.len()];
    let mut one = Vec::with_capacity(3 * n);
    for (i, q) in joints.iter().enumerate() {
        model.jacobian(params, q, false, &mut one);
        for (c, &p) in candidates.iter().enumerate() {
            let col = pre.r * Vector3::new(one[p], one[n + p], one[2 * n + p]);
            max_norm[c] = max_norm[c].max(col.norm());
            for k in 0..3 {
                j[(3 * i + k, c)] = col[k];
            }
        }
    }
    // A column at rounding level (e.g. theta6 when the measured point lies on the joint-6 axis)
    // has no effect: scaling it up would turn rounding noise into a fake, well-conditioned column.
    let largest = max_norm.iter().cloned().fold(0.0, f64::max);
    let scales: Vec<f64> = max_norm
        .iter()
        .map(|&v| if v > 1e-9 * largest { 1.0 / v } else { 0.0 })
        .collect();
    for (c, s) in scales.iter().enumerate() {
        j.column_mut(c).scale_mut(*s);
    }
    (j, scales)
}

/// Singular values (descending) and the right-singular vector of the smallest one.
pub fn svd_desc(a: &DMatrix<f64>) -> (Vec<f64>, Vec<f64>) {
    let ncols = a.ncols();
    // Work on the R factor when the matrix is tall: same singular values and right vectors.
    let small = if a.nrows() > ncols {
        a.clone().qr().r()
    } else {
        a.clone()
    };
    let svd = small.clone().svd(false, true);
    let mut order: Vec<usize> = (0..svd.singular_values.len()).collect();
    order.sort_by(|&x, &y| svd.singular_values[y].total_cmp(&svd.singular_values[x]));
    let mut sv: Vec<f64> = order.iter().map(|&i| svd.singular_values[i]).collect();
    let v_t = svd.v_t.expect("v_t requested");
    let mut v_last: Vec<f64> = match order.last() {
        Some(&i) => v_t.row(i).iter().cloned().collect(),
        None => vec![],
    };
    // Fewer rows than columns: the missing singular values are exact zeros; take a null vector.
    if sv.len() < ncols {
        let full = {
            let mut sq = DMatrix::zeros(ncols, ncols);
            sq.view_mut((0, 0), (small.nrows(), ncols))
                .copy_from(&small);
            sq.svd(false, true)
        };
        let mut o: Vec<usize> = (0..full.singular_values.len()).collect();
        o.sort_by(|&x, &y| full.singular_values[y].total_cmp(&full.singular_values[x]));
        if let (Some(&i), Some(vt)) = (o.last(), full.v_t.as_ref()) {
            v_last = vt.row(i).iter().cloned().collect();
        }
        sv.resize(ncols, 0.0);
    }
    (sv, v_last)
}

/// Condition number `s_1 / s_r` (infinite when `s_r` is zero).
pub fn condition_number(sv: &[f64]) -> f64 {
    match (sv.first(), sv.last()) {
        (Some(&a), Some(&b)) if b > 0.0 => a / b,
        (Some(_), Some(_)) => f64::INFINITY,
        _ => 1.0,
    }
}

/// Picks the parameter to remove from a right-singular vector (tie rule of SPEC §4).
/// `set[c]` is the model index of column `c`; `chain_pos` the position of each model parameter
/// in the chain.
fn pick_removal(
    is_length: &[bool],
    set: &[usize],
    v: &[f64],
    tie: f64,
    chain_pos: &[usize],
    keep: &[usize],
) -> Option<usize> {
    let mut idx: Vec<usize> = (0..v.len()).filter(|&c| !keep.contains(&set[c])).collect();
    idx.sort_by(|&a, &b| v[b].abs().total_cmp(&v[a].abs()));
    let first = *idx.first()?;
    if idx.len() < 2 {
        return Some(set[first]);
    }
    let second = idx[1];
    if v[first].abs() - v[second].abs() < tie {
        let (pa, pb) = (set[first], set[second]);
        let (la, lb) = (is_length[pa], is_length[pb]);
        if la != lb {
            return Some(if la { pa } else { pb });
        }
        return Some(if chain_pos[pa] > chain_pos[pb] {
            pa
        } else {
            pb
        });
    }
    Some(set[first])
}

/// The parameters sharing the null direction `v` with `removed` (|entry| ≥ 0.3 of its).
fn partners_of(set: &[usize], v: &[f64], removed: usize) -> Vec<usize> {
    // `removed` outside `set`: `v` is a combination of the set's columns; take its largest.
    let (c, reference) = match set.iter().position(|&p| p == removed) {
        Some(c) => (c, v[c].abs()),
        None => (usize::MAX, v.iter().fold(0.0f64, |a, x| a.max(x.abs()))),
    };
    let lim = 0.3 * reference;
    let mut idx: Vec<usize> = (0..v.len())
        .filter(|&k| k != c && v[k].abs() >= lim && v[k].abs() > 0.0)
        .collect();
    idx.sort_by(|&a, &b| v[b].abs().total_cmp(&v[a].abs()));
    idx.into_iter().map(|k| set[k]).collect()
}

/// Runs the removal loop over the `candidates` at the given parameter values.
///
/// `pre` is the device registration (it rotates the rows and changes nothing else).
pub fn analyse(
    model: &Model,
    params: &[f64],
    pre: &Pose,
    joints: &[[f64; 6]],
    candidates: &[usize],
    opts: &AnalysisOptions,
) -> Analysis {
    let (j, cand_scales) = scaled_jacobian(model, params, pre, joints, candidates);
    let n = model.n_params();
    let mut chain_pos = vec![usize::MAX; n];
    for (pos, op) in model.ops().enumerate() {
        if chain_pos[op.param] == usize::MAX {
            chain_pos[op.param] = pos;
        }
    }
    let is_length: Vec<bool> = (0..n).map(|p| model.is_length(p)).collect();
    removal_loop(
        j,
        cand_scales,
        candidates,
        &[],
        &is_length,
        &chain_pos,
        opts,
    )
}

/// Runs the removal loop on full-pose / multi-reflector data, over `candidates` of the
/// extended parameter vector. Orientation rows are multiplied by `rot_weight` (mm per rad) so
/// that columns of rotations and lengths are compared in millimetres.
pub fn analyse_pose(
    problem: &PoseProblem<'_>,
    params: &[f64],
    candidates: &[usize],
    rot_weight: f64,
    opts: &AnalysisOptions,
) -> Analysis {
    analyse_pose_keeping(problem, params, candidates, &[], rot_weight, opts)
}

/// [`analyse_pose`] where the parameters of `keep` (among the candidates) are never removed
/// (`--free`): the loop removes others, and stops when only kept ones could go.
///
/// The scaled Jacobian is reduced to its R factor block by block (a few thousand rows at a
/// time), so memory does not grow with the number of poses.
pub fn analyse_pose_keeping(
    problem: &PoseProblem<'_>,
    params: &[f64],
    candidates: &[usize],
    keep: &[usize],
    rot_weight: f64,
    opts: &AnalysisOptions,
) -> Analysis {
    let nt = problem.n_total();
    let m = problem.joints.len();
    let orient = problem.orientation.is_some();
    let rpp = if orient { 6 } else { 3 };
    let nc = candidates.len();
    // R of the unscaled Jacobian: R(J·S) = R(J)·S, so the scales can be applied afterwards.
    let mut reducer = crate::identification::RowReducer::new(nc);
    let mut max_norm = vec![0.0f64; nc];
    // The rows of a batch of poses are computed in parallel (each pose's numbers do not depend
    // on the others) while the previous batch is reduced, in pose order, on this thread: the
    // same rows into the same QR as one pose after the other.
    let rows_of = |poses: std::ops::Range<usize>| -> Vec<(Vec<f64>, Vec<f64>)> {
        use rayon::prelude::*;
        let (lo, hi) = (poses.start, poses.end);
        (lo..hi)
            .step_by(ANALYSIS_CHUNK)
            .collect::<Vec<_>>()
            .into_par_iter()
            .map(|s| {
                let mut ev = problem.evaluator(params);
                let mut row = Vec::new();
                let e = (s + ANALYSIS_CHUNK).min(hi);
                let mut lines = Vec::with_capacity((e - s) * rpp * nc);
                let mut norms = Vec::with_capacity((e - s) * nc);
                let mut sq = vec![0.0; nc];
                for i in s..e {
                    ev.row_jacobian_exact(i, orient, &mut row);
                    sq.fill(0.0);
                    for r in 0..rpp {
                        let w = if r < 3 { 1.0 } else { rot_weight };
                        for (c, &p) in candidates.iter().enumerate() {
                            let v = row[r * nt + p] * w;
                            lines.push(v);
                            sq[c] += v * v;
                        }
                    }
                    norms.extend(sq.iter().map(|v| v.sqrt()));
                }
                (lines, norms)
            })
            .collect()
    };
    let reduce = |reducer: &mut crate::identification::RowReducer,
                  max_norm: &mut [f64],
                  batch: Vec<(Vec<f64>, Vec<f64>)>| {
        for (lines, norms) in batch {
            for line in lines.chunks_exact(nc) {
                reducer.push(line, 0.0);
            }
            for pose in norms.chunks_exact(nc) {
                for (mx, v) in max_norm.iter_mut().zip(pose) {
                    *mx = mx.max(*v);
                }
            }
        }
    };
    let mut pending = None;
    let mut next = 0;
    while next < m || pending.is_some() {
        let poses = next..(next + ANALYSIS_BATCH).min(m);
        next = poses.end;
        let (_, rows) = rayon::join(
            || {
                if let Some(batch) = pending.take() {
                    reduce(&mut reducer, &mut max_norm, batch);
                }
            },
            || (!poses.is_empty()).then(|| rows_of(poses)),
        );
        pending = rows;
    }
    let mut j = reducer.finish().0;
    let largest = max_norm.iter().cloned().fold(0.0, f64::max);
    let scales: Vec<f64> = max_norm
        .iter()
        .map(|&v| if v > 1e-9 * largest { 1.0 / v } else { 0.0 })
        .collect();
    for (c, s) in scales.iter().enumerate() {
        j.column_mut(c).scale_mut(*s);
    }
    let model = problem.model;
    let n = model.n_params();
    let mut chain_pos = vec![usize::MAX; nt];
    for (pos, op) in model.ops().enumerate() {
        if chain_pos[op.param] == usize::MAX {
            chain_pos[op.param] = pos;
        }
    }
    let mut is_length: Vec<bool> = (0..n).map(|p| model.is_length(p)).collect();
    is_length.resize(nt, true);
    // Extra reflector offsets sit where the TCP translations are.
    if let Some(t) = problem.tools {
        for e in t.extra {
            for k in 0..3 {
                chain_pos[e[k]] = chain_pos[t.tcp[k]];
            }
        }
    }
    removal_loop(j, scales, candidates, keep, &is_length, &chain_pos, opts)
}

fn removal_loop(
    j: DMatrix<f64>,
    cand_scales: Vec<f64>,
    candidates: &[usize],
    keep: &[usize],
    is_length: &[bool],
    chain_pos: &[usize],
    opts: &AnalysisOptions,
) -> Analysis {
    let mut scales = vec![0.0; is_length.len()];
    for (c, &p) in candidates.iter().enumerate() {
        scales[p] = cand_scales[c];
    }
    let no_effect: Vec<usize> = candidates
        .iter()
        .zip(&cand_scales)
        .filter(|(_, s)| **s == 0.0)
        .map(|(p, _)| *p)
        .collect();
    // Columns of R for every candidate; the loop selects among them.
    let r_all = if j.nrows() > j.ncols() { j.qr().r() } else { j };
    let col_of = |p: usize| candidates.iter().position(|&c| c == p);
    let eval = |set: &[usize]| {
        let cols: Vec<usize> = set.iter().filter_map(|&p| col_of(p)).collect();
        let sub = r_all.select_columns(&cols);
        svd_desc(&sub)
    };
    // Parameters with no effect go first, one row each (k is infinite while they are in).
    let mut set: Vec<usize> = candidates.to_vec();
    let mut removed: Vec<usize> = Vec::new();
    let mut steps = Vec::new();
    for &p in &no_effect {
        let (sv, _) = eval(&set);
        steps.push(RemovalStep {
            n_params: set.len(),
            k: condition_number(&sv),
            removed: Some(p),
            singular_values: sv,
            partners: Vec::new(),
        });
        set.retain(|&q| q != p);
        removed.push(p);
    }
    let (mut sv, mut v) = eval(&set);
    let mut k = condition_number(&sv);
    let stop = loop {
        if k < opts.k_max {
            steps.push(RemovalStep {
                n_params: set.len(),
                k,
                removed: None,
                singular_values: sv,
                partners: Vec::new(),
            });
            break StopReason::ConditionReached;
        }
        let cand = pick_removal(is_length, &set, &v, opts.tie_tolerance, chain_pos, keep);
        let Some(cand) = cand.filter(|_| set.len() > 1) else {
            steps.push(RemovalStep {
                n_params: set.len(),
                k,
                removed: None,
                singular_values: sv,
                partners: Vec::new(),
            });
            break StopReason::Exhausted;
        };
        let next: Vec<usize> = set.iter().copied().filter(|&p| p != cand).collect();
        let (sv2, v2) = eval(&next);
        let k2 = condition_number(&sv2);
        // Below ~1e10 the smallest singular value is a real (if small) number, not rounding:
        // there a removal has to pay for itself, possibly together with the next one.
        let numerically_singular = k > 1e10;
        let improves = |k_after: f64| k_after <= (1.0 - opts.min_improvement) * k;
        let accept = numerically_singular || improves(k2) || k2 < opts.k_max || {
            next.len() > 1 && {
                match pick_removal(is_length, &next, &v2, opts.tie_tolerance, chain_pos, keep) {
                    Some(cand2) => {
                        let next2: Vec<usize> =
                            next.iter().copied().filter(|&p| p != cand2).collect();
                        improves(condition_number(&eval(&next2).0))
                    }
                    None => false,
                }
            }
        };
        if !accept {
            steps.push(RemovalStep {
                n_params: set.len(),
                k,
                removed: None,
                singular_values: sv,
                partners: Vec::new(),
            });
            break StopReason::NoImprovement;
        }
        steps.push(RemovalStep {
            n_params: set.len(),
            k,
            removed: Some(cand),
            singular_values: sv,
            partners: {
                // The combination of the others that reproduces the removed column (minimum
                // norm least squares): the parameters it cannot be told from.
                let cols: Vec<usize> = next.iter().filter_map(|&p| col_of(p)).collect();
                match col_of(cand) {
                    Some(cc) if !cols.is_empty() => {
                        let a = r_all.select_columns(&cols);
                        let b = r_all.column(cc).into_owned();
                        match a.svd(true, true).solve(&b, 1e-10) {
                            Ok(x) => {
                                let x: Vec<f64> = x.iter().copied().collect();
                                let mut ps = partners_of(&next, &x, usize::MAX);
                                if ps.is_empty() {
                                    ps = partners_of(&set, &v, cand);
                                }
                                ps
                            }
                            Err(_) => partners_of(&set, &v, cand),
                        }
                    }
                    _ => partners_of(&set, &v, cand),
                }
            },
        });
        removed.push(cand);
        set = next;
        sv = sv2;
        v = v2;
        k = k2;
    };
    let mut free = set;
    free.sort_unstable();
    Analysis {
        steps,
        free,
        removed,
        no_effect,
        scales,
        final_k: k,
        stop,
    }
}
