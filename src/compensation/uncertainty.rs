//! Position uncertainty at a program's TCP, propagated from the calibration.
//!
//! The calibration stores the measurement information matrix `JᵀWJ/s²` over all parameters.
//! With a Gaussian prior on every parameter (lengths ±`prior_length_mm`, angles
//! ±`prior_angle_rad`, 1σ: the manufacturing tolerance one would assume without data), the
//! posterior covariance is `Σ = (I + P⁻¹)⁻¹`. Directions the measurements cannot see (a TCP far
//! from the measured point turning about a wrist pair that position data of one reflector on
//! the joint-6 axis cannot separate) keep their prior uncertainty instead of silently counting as
//! known — which is what a covariance of the identified parameters alone would do.
//!
//! Propagation: `σ² = trace(J Σ Jᵀ)` (3-D, mm²) with `J` the position Jacobian of the program's
//! TCP. Parameters that do not move the TCP in the program frame are left out of `J`: the base
//! (the device registration), theta1/pz1 (fixed by the gauge) and the measuring tool's seat.

use super::Compensator;
use crate::calibration::base_params;
use crate::kinematics::{JacobianScratch, JointAngleTrig, Model, OpKind, Pose, PreparedChain};
use nalgebra::DMatrix;
use std::sync::atomic::{AtomicU64, Ordering};

/// Posterior covariance of the robot parameters that move a program's TCP.
#[derive(Debug, Clone)]
pub struct Uncertainty {
    /// Parameter indices (model order) of the rows/columns of `cov`.
    params: Vec<usize>,
    /// Posterior covariance over `params` (mm², mm·rad, rad²), row by row (`Σ[a][b]` at
    /// `a * k + b`).
    cov_rows: Vec<f64>,
    /// Its Cholesky factor `Σ = L·Lᵀ`, the lower triangle by pairs of columns
    /// ([`pack_lower`]): then `JΣJᵀ = |Lᵀ Jᵀ|²` costs half the full quadratic form. `None`
    /// when the factorisation fails in rounding (the full form is used).
    chol_cols: Option<Vec<f64>>,
    /// Identifies this posterior (clones share it) for the per-thread prepared chain.
    id: u64,
}

/// Source of [`Uncertainty`] ids.
static NEXT_ID: AtomicU64 = AtomicU64::new(0);

/// Buffers of [`Uncertainty::tcp_sigma_mm`], reused across the targets of one thread.
#[derive(Default)]
struct Scratch {
    params: Vec<f64>,
    jacobian: Vec<f64>,
    row: Vec<f64>,
    tmp: Vec<f64>,
    /// The chain prepared for the last (uncertainty id, calibrated parameters, tool
    /// translation): a program's targets mostly share one tool, so the constant rotations'
    /// sines and cosines are evaluated once, not once per target, and the parameter vector
    /// with the tool is built only when they change. [`PreparedChain::jacobian`] is
    /// bit-identical to [`Model::jacobian`].
    chain: Option<(u64, Vec<f64>, [u64; 3], PreparedChain)>,
    frames: JacobianScratch,
}

thread_local! {
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::new(Scratch::default());
}

/// Prior 1σ used for every parameter without data.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prior {
    /// Lengths, mm.
    pub length_mm: f64,
    /// Angles, rad.
    pub angle_rad: f64,
}

impl Default for Prior {
    /// 1 mm and 2 mrad: the size of the deviations of a real IRB 140 (thesis Table 3.5 has
    /// lengths up to 1 mm and angles up to 3.5 mrad).
    fn default() -> Self {
        Prior {
            length_mm: 1.0,
            angle_rad: 2e-3,
        }
    }
}

impl Uncertainty {
    /// The posterior from an information matrix over all of `model`'s parameters.
    /// `None` when the matrix has the wrong size or the posterior is not positive definite.
    pub fn from_information(
        model: &Model,
        info: &DMatrix<f64>,
        prior: &Prior,
    ) -> Option<Uncertainty> {
        let n = model.n_params();
        if info.nrows() != n || info.ncols() != n || info.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let mut a = info.clone();
        for i in 0..n {
            let s = if model.is_length(i) {
                prior.length_mm
            } else {
                prior.angle_rad
            };
            a[(i, i)] += 1.0 / (s * s);
        }
        let cov_all = a.cholesky()?.inverse();
        let mut excluded: Vec<usize> = base_params(model).map(|b| b.to_vec()).unwrap_or_default();
        if let Some(link1) = model.links.get(1) {
            let ops = &link1.ops;
            if ops.len() >= 2 && ops[0].kind == OpKind::Rz && ops[1].kind == OpKind::Tz {
                excluded.push(ops[0].param);
                excluded.push(ops[1].param);
            }
        }
        if let Ok(t) = model.tcp_translation_params() {
            excluded.extend(t);
        }
        let params: Vec<usize> = (0..n).filter(|p| !excluded.contains(p)).collect();
        let cov = DMatrix::from_fn(params.len(), params.len(), |r, c| {
            cov_all[(params[r], params[c])]
        });
        let k = params.len();
        let cov_rows = (0..k * k).map(|i| cov[(i / k, i % k)]).collect();
        let chol_cols = cov.cholesky().map(|c| {
            let l = c.unpack();
            pack_lower(k, |b, a| l[(b, a)])
        });
        Some(Uncertainty {
            params,
            cov_rows,
            chol_cols,
            id: NEXT_ID.fetch_add(1, Ordering::Relaxed),
        })
    }

    /// 1σ 3-D position uncertainty (mm) of the TCP `tool` (in the tool0 frame) at joints `q`.
    pub fn tcp_sigma_mm(&self, comp: &Compensator, q: &[f64; 6], tool: &Pose) -> f64 {
        self.tcp_sigma_mm_trig(comp, q, tool, None)
    }

    /// [`Uncertainty::tcp_sigma_mm`] (the same value, bit for bit), with the joint rotations'
    /// sines and cosines taken from `trig` where it holds their angles: a compensated target's
    /// [`super::Compensated::joint_trig`], the calibrated FK at the same joints.
    pub fn tcp_sigma_mm_trig(
        &self,
        comp: &Compensator,
        q: &[f64; 6],
        tool: &Pose,
        trig: Option<&JointAngleTrig>,
    ) -> f64 {
        SCRATCH.with(|s| {
            let mut s = s.borrow_mut();
            self.tcp_sigma_mm_with(comp, q, tool, trig, &mut s)
        })
    }

    fn tcp_sigma_mm_with(
        &self,
        comp: &Compensator,
        q: &[f64; 6],
        tool: &Pose,
        trig: Option<&JointAngleTrig>,
        s: &mut Scratch,
    ) -> f64 {
        let model = comp.model();
        let Scratch {
            params: p,
            jacobian: j,
            row,
            tmp,
            chain,
            frames,
        } = s;
        let real = comp.real_parameters();
        let tool_bits = [tool.t.x, tool.t.y, tool.t.z].map(f64::to_bits);
        let same = |c: &(u64, Vec<f64>, [u64; 3], PreparedChain)| {
            c.0 == self.id
                && c.2 == tool_bits
                && c.1.len() == real.len()
                && c.1
                    .iter()
                    .zip(real.iter())
                    .all(|(a, b)| a.to_bits() == b.to_bits())
        };
        if !chain.as_ref().is_some_and(same) {
            // The calibrated parameters with the tool as the chain's last translations.
            p.clear();
            p.extend_from_slice(real);
            if let Ok(t) = model.tcp_translation_params() {
                let link = model.flange.link_from_tool0([tool.t.x, tool.t.y, tool.t.z]);
                for k in 0..3 {
                    p[t[k]] = link[k];
                }
            }
            *chain = Some((self.id, real.to_vec(), tool_bits, model.prepare(p)));
        }
        let n = model.n_params();
        let prepared = &chain.as_ref().expect("just prepared").3;
        prepared.jacobian_with_trig(q, trig, false, j, frames);
        // σ² = Σ_r J_r Σ J_rᵀ over the three position rows.
        let k = self.params.len();
        row.clear();
        for r in 0..3 {
            let jr = &j[r * n..(r + 1) * n];
            row.extend(self.params.iter().map(|&p| jr[p]));
        }
        let mut var = 0.0;
        match &self.chol_cols {
            Some(cols) => {
                tmp.clear();
                tmp.resize(3 * k, 0.0);
                let (y0, y1, y2) = lower_transpose_times(cols, k, &row[..3 * k], tmp);
                for y in [y0, y1, y2] {
                    var += y.iter().map(|y| y * y).sum::<f64>();
                }
            }
            None => {
                tmp.clear();
                tmp.resize(k, 0.0);
                for x in row.chunks_exact(k) {
                    for (t, c) in tmp.iter_mut().zip(self.cov_rows.chunks_exact(k)) {
                        *t = c.iter().zip(x.iter()).map(|(c, x)| c * x).sum();
                    }
                    var += x.iter().zip(tmp.iter()).map(|(x, y)| x * y).sum::<f64>();
                }
            }
        }
        var.max(0.0).sqrt()
    }
}

/// The lower triangle of a `k × k` matrix (`l(b, a)`, `b ≥ a`) as [`lower_transpose_times`]
/// reads it: for each pair of columns `a`, `a + 1` the diagonal `L[a][a]`, then the rows
/// `b = a + 1 … k − 1` two by two, `L[b][a], L[b][a + 1]` (the two factors of `x[b]`); a last
/// odd column is its diagonal alone.
fn pack_lower(k: usize, l: impl Fn(usize, usize) -> f64) -> Vec<f64> {
    let mut out = Vec::with_capacity(k * (k + 1) / 2);
    let mut a = 0;
    while a + 1 < k {
        out.push(l(a, a));
        for b in a + 1..k {
            out.extend([l(b, a), l(b, a + 1)]);
        }
        a += 2;
    }
    if a < k {
        out.push(l(a, a));
    }
    out
}

/// `y_r = Lᵀ x_r` for the three rows `x` (`3k` values) with `L` packed by [`pack_lower`], into
/// `out` (`3k` values): each `y_r[a] = Σ_{b ≥ a} L[b][a]·x_r[b]` accumulated from 0 in the
/// order of `b`, i.e. exactly the additions of a row-by-row update of `y`. Two columns at a
/// time share the loads of `x` and keep six sums in flight; their two factors of each `x[b]`
/// sit side by side, so each row's pair of sums is one two-lane multiply-add (lane by lane the
/// same operations as the scalar sums).
fn lower_transpose_times<'o>(
    packed: &[f64],
    k: usize,
    x: &[f64],
    out: &'o mut [f64],
) -> (&'o [f64], &'o [f64], &'o [f64]) {
    let (x0, rest) = x.split_at(k);
    let (x1, x2) = rest.split_at(k);
    let (y0, rest) = out.split_at_mut(k);
    let (y1, y2) = rest.split_at_mut(k);
    let (mut at, mut a) = (0, 0);
    while a + 1 < k {
        let m = k - a - 1;
        let l = packed[at];
        let (pairs, _) = packed[at + 1..at + 1 + 2 * m].as_chunks::<2>();
        // Lane 0: column a (from its diagonal term); lane 1: column a + 1 (from 0).
        let mut s0 = [0.0 + l * x0[a], 0.0f64];
        let mut s1 = [0.0 + l * x1[a], 0.0f64];
        let mut s2 = [0.0 + l * x2[a], 0.0f64];
        let (u0, u1, u2) = (&x0[a + 1..k], &x1[a + 1..k], &x2[a + 1..k]);
        for (((v, &u0), &u1), &u2) in pairs.iter().zip(u0).zip(u1).zip(u2) {
            s0 = [s0[0] + v[0] * u0, s0[1] + v[1] * u0];
            s1 = [s1[0] + v[0] * u1, s1[1] + v[1] * u1];
            s2 = [s2[0] + v[0] * u2, s2[1] + v[1] * u2];
        }
        (y0[a], y1[a], y2[a]) = (s0[0], s1[0], s2[0]);
        (y0[a + 1], y1[a + 1], y2[a + 1]) = (s0[1], s1[1], s2[1]);
        at += 1 + 2 * m;
        a += 2;
    }
    if a < k {
        let l = packed[at];
        (y0[a], y1[a], y2[a]) = (0.0 + l * x0[a], 0.0 + l * x1[a], 0.0 + l * x2[a]);
    }
    (y0, y1, y2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibration::{CalibrationOptions, Data, calibrate};
    use crate::compensation::{Compensated, CompensationOptions, ProgramFrame};
    use crate::simulation::{Simulator, table35_campaign};

    /// The simulated IRB 140 of SPEC §5 (30 poses) calibrated: its model, compensator and
    /// uncertainty.
    fn calibrated_irb140() -> (Model, Compensator, Uncertainty) {
        let m = crate::robots::irb140();
        let c = table35_campaign(&m, 30, 1);
        let cal = calibrate(
            &m,
            &Data {
                joints: &c.joints,
                measured: &c.measured,
                sigma: None,
            },
            &CalibrationOptions::default(),
        )
        .unwrap();
        let comp = Compensator::new(
            &m,
            &cal.params,
            ProgramFrame::Base,
            CompensationOptions::default(),
        )
        .unwrap();
        let unc =
            Uncertainty::from_information(&m, cal.information.as_ref().unwrap(), &Prior::default())
                .unwrap();
        (m, comp, unc)
    }

    /// The Cholesky form `|Lᵀ Jᵀ|²` gives the full quadratic form `J Σ Jᵀ` to rounding.
    #[test]
    fn cholesky_form_equals_the_full_quadratic_form() {
        let (m, comp, fast) = calibrated_irb140();
        assert!(fast.chol_cols.is_some(), "the posterior factorises");
        let full = Uncertainty {
            chol_cols: None,
            ..fast.clone()
        };
        let tool = Pose::from_xyz_zyx(nalgebra::Vector3::new(20.0, -10.0, 180.0), 0.1, 0.2, 0.0);
        let mut worst: f64 = 0.0;
        for q in Simulator::new(7).random_joints(&m, 200) {
            let (a, b) = (
                fast.tcp_sigma_mm(&comp, &q, &tool),
                full.tcp_sigma_mm(&comp, &q, &tool),
            );
            assert!(b > 0.01 && b < 10.0, "σ = {b} mm");
            worst = worst.max((a - b).abs() / b);
        }
        assert!(worst < 1e-12, "relative difference {worst:e}");
        // The per-thread prepared chain follows the tool: A, B, A gives A's value again, and
        // a fresh scratch (nothing cached) gives the same.
        let other = Pose::from_xyz_zyx(nalgebra::Vector3::new(0.0, 0.0, 90.0), 0.0, 0.0, 0.0);
        let q = [0.3, -0.2, 0.4, 0.5, 0.6, -0.7];
        let a = fast.tcp_sigma_mm(&comp, &q, &tool);
        let b = fast.tcp_sigma_mm(&comp, &q, &other);
        assert_eq!(fast.tcp_sigma_mm(&comp, &q, &tool).to_bits(), a.to_bits());
        assert!((a - b).abs() > 1e-4, "the tool changes σ: {a} vs {b} mm");
        let mut s = Scratch::default();
        let uncached = fast.tcp_sigma_mm_with(&comp, &q, &other, None, &mut s);
        assert_eq!(uncached.to_bits(), b.to_bits());
    }

    /// Per program target the compensation keeps no history and the uncertainty takes the
    /// sines and cosines of the last calibrated FK: every other figure of the compensation, and
    /// σ, are bit for bit those of `compensate` and `tcp_sigma_mm`, on 500 random targets.
    #[test]
    fn program_path_equals_the_general_path_bit_for_bit() {
        let (m, comp, unc) = calibrated_irb140();
        let tool = Pose::from_xyz_zyx(nalgebra::Vector3::new(20.0, -10.0, 180.0), 0.1, 0.2, 0.0);
        let spec = crate::compensation::ToolSpec::Flange(tool);
        let mut done = 0;
        for q in Simulator::new(12).random_joints(&m, 500) {
            let desired = comp.nominal_tcp(&q, &spec);
            let conf = comp.ik().confdata(&q).unwrap();
            let (Ok(a), Ok(b)) = (
                comp.compensate(&desired, &spec, &conf),
                comp.compensate_recording(&desired, &spec, &conf, false),
            ) else {
                continue;
            };
            assert!(b.history.is_empty() && a.history.len() == a.iterations + 1);
            assert_eq!(
                Compensated {
                    history: Vec::new(),
                    ..a.clone()
                },
                b
            );
            let bits = |p: &Pose| {
                p.r.iter()
                    .chain(p.t.iter())
                    .map(|v| v.to_bits())
                    .collect::<Vec<_>>()
            };
            assert_eq!(bits(&a.pose), bits(&b.pose));
            assert!(
                b.joint_trig().iter().all(|t| t.0.is_finite()),
                "the FK's trigonometry is kept"
            );
            let s0 = unc.tcp_sigma_mm(&comp, &b.joints, &tool);
            let s1 = unc.tcp_sigma_mm_trig(&comp, &b.joints, &tool, Some(b.joint_trig()));
            assert_eq!(s0.to_bits(), s1.to_bits());
            assert!(s0 > 0.01 && s0 < 10.0, "σ = {s0} mm");
            done += 1;
        }
        assert!(done > 400, "{done} targets compensated");
    }

    /// The column-pair product gives, bit for bit, the row-by-row update of `y = Lᵀx` it
    /// replaced, for every size from 1 to 30 and random factors and rows.
    #[test]
    fn lower_transpose_product_equals_the_row_by_row_update() {
        use rand::rngs::StdRng;
        use rand::{RngExt, SeedableRng};
        let mut rng = StdRng::seed_from_u64(3);
        for k in 1..=30 {
            // L[b][a], a ≤ b, row-packed for the reference, packed by pairs of columns for
            // the product.
            let l: Vec<Vec<f64>> = (0..k)
                .map(|b| (0..=b).map(|_| rng.random_range(-2.0..2.0)).collect())
                .collect();
            let cols = pack_lower(k, |b, a| l[b][a]);
            assert_eq!(cols.len(), k * (k + 1) / 2);
            for _ in 0..50 {
                let x: Vec<f64> = (0..3 * k).map(|_| rng.random_range(-1e3..1e3)).collect();
                let mut want = vec![0.0; 3 * k];
                for r in 0..3 {
                    for b in 0..k {
                        for a in 0..=b {
                            want[r * k + a] += l[b][a] * x[r * k + b];
                        }
                    }
                }
                let mut out = vec![0.0; 3 * k];
                let (y0, y1, y2) = lower_transpose_times(&cols, k, &x, &mut out);
                let got: Vec<u64> = y0.iter().chain(y1).chain(y2).map(|v| v.to_bits()).collect();
                let want: Vec<u64> = want.iter().map(|v| v.to_bits()).collect();
                assert_eq!(got, want, "k = {k}");
            }
        }
    }
}
