//! Closed-form nominal inverse kinematics of the ABB IRB 140 family, and ABB confdata.
//!
//! The robot controller plans with the *nominal* model, so compensation (SPEC §6) needs the
//! nominal inverse `IK_nominal`: for a desired flange (tool0) pose, the joint values the
//! controller would choose. The IRB 140 (and robots of the same topology such as the IRB 120)
//! has joints 2 ∥ 3 and a spherical wrist, so the inverse is closed form: the wrist centre gives
//! joints 1–3 (shoulder front/back, elbow front/behind), the remaining rotation gives joints 4–6
//! (wrist with axis 5 positive/negative): up to 8 arm solutions.
//!
//! [`Ik`] is built once from a [`Model`] and its parameters ([`Ik::from_model`] uses the nominal
//! values). It does not hard-code the IRB 140 numbers: it cuts the chain into the fixed
//! transforms between the joint rotations, writes each as `Rz(γ)·Trans(t)·Rx(α)·Rz(δ)` and moves
//! `γ`, `δ` and the `theta_i` into per-joint offsets, then requires the shape it can invert:
//! joint 1 ⟂ 2, 2 ∥ 3, 3 ⟂ 4 ⟂ 5 ⟂ 6, axes 4, 5, 6 meeting in one point (the wrist centre).
//! Any base transform, lateral offsets along the joint-2 axis, and the IRB 120's `px3` offset of
//! link 3 are supported. The construction is checked against [`Model::flange_pose`]; a model of
//! another shape gives [`IkError::ModelShape`].
//!
//! # Joint values, limits, equivalent solutions
//! Joints whose range exceeds a full turn (IRB 140: axis 4 ±200°, axis 6 ±400°) have several
//! values for one physical solution. [`Ik::solve`] returns one value per arm solution — the one
//! within the limits closest to zero, i.e. the principal value in (−180°, 180°] for axes 4 and 6 —
//! and drops arm solutions with a joint outside the limits. [`Ik::equivalents`] lists the other
//! values; [`Ik::nearest`] picks per joint the value nearest a seed; [`Ik::solve_conf`] picks the
//! values of axes 1, 4, 6 in the programmed cf1/cf4/cf6 quadrants, as the controller does.
//!
//! # confdata (ABB)
//! `cf1`, `cf4`, `cf6` are the quarter-revolution quadrants `floor(q / 90°)` of axes 1, 4, 6
//! (0 for 0°…<90°, −1 for −90°…<0°, 1 for 90°…<180° …). `cfx` (0–7) names the arm solution as
//! the ABB manual's table does, read here as three bits, each the side of one branch boundary:
//!
//! | bit | set when | branch boundary (where the two solutions meet) |
//! |---|---|---|
//! | 4 | the wrist centre is *behind axis 1*: its coordinate along the arm's forward direction (the base x axis turned by joint 1) is negative | shoulder singularity: wrist centre on the axis of joint 1 |
//! | 2 | the wrist centre is *behind the lower arm*: on the other side of the line through axes 2 and 3 than the forward side at the calibration pose (IRB 140: axis 3 below −90°) | elbow fully stretched or folded |
//! | 1 | axis 5 is negative (`q5 < 0`) | wrist singularity `q5 = 0` |
//!
//! So at the calibration pose (q = 0) confdata is `[0, 0, 0, 0]`; the sides are measured in the
//! arm's own frame (turned by joint 1), so the 8 combinations are independent. Exactly on a
//! boundary the "front"/"positive" side is reported. The bits are defined from the joint values
//! ([`Ik::confdata`]); the arm solution index of [`IkSolution::branch`] uses the same bits, from
//! the branch that produced it (they agree unless a non-nominal `theta5` offset is present).
//!
//! # Singular cases
//! - Wrist (`|sin q5|` < [`WRIST_SPLIT_EPS`]): only `q4 + q6` is determined. The split keeps
//!   `q4` from the hint (0 without one; [`Ik::solve_conf`] uses the value of the cf4 quadrant
//!   nearest 0) and puts the rest in `q6`, with `q5` set to exactly 0 (or ±180°).
//! - Shoulder (wrist centre within [`SHOULDER_FREE_EPS_MM`] of the joint-1 axis, no lateral
//!   offset): `q1` is free; it is taken from the hint (0 without one), the back solution is that
//!   value + 180°.
//! - Elbow stretched (reach within [`REACH_EPS_MM`] of the limit): the two elbow solutions
//!   coincide; both are returned (with the same joints) so that every cfx stays answerable.
//!
//! Every [`IkSolution`] carries a [`Singularity`] with the distances to these three cases so the
//! caller can warn ([`Singularity::is_near`]).
//!
//! Units: mm and rad; degrees only in error messages and in the meaning of confdata.

use crate::kinematics::{Model, OpKind, Pose};
use nalgebra::{Matrix3, Vector3};
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// A length in messages: 3 decimals, or scientific notation when huge (a 1e30 target).
struct Mm(f64);

impl std::fmt::Display for Mm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.0.abs() < 1e6 {
            write!(f, "{:.3}", self.0)
        } else {
            write!(f, "{:.3e}", self.0)
        }
    }
}

/// Tolerance (mm or rad) of the shape checks on the model's fixed transforms.
pub const SHAPE_TOL: f64 = 1e-9;
/// A joint value this far (rad) outside its range still counts as within the limits.
pub const LIMIT_MARGIN_RAD: f64 = 1e-9;
/// Below this `|sin q5|` the wrist is treated as exactly singular (see the module docs).
pub const WRIST_SPLIT_EPS: f64 = 1e-10;
/// Wrist centre closer than this (mm) to the joint-1 axis: `q1` is free (see the module docs).
pub const SHOULDER_FREE_EPS_MM: f64 = 1e-9;
/// A wrist centre this far (mm) beyond the arm's reach is clamped onto it (stretched elbow).
pub const REACH_EPS_MM: f64 = 1e-9;
/// A joint value this close (rad) to a quadrant's border counts as inside that quadrant.
pub const QUADRANT_TOL_RAD: f64 = 1e-9;

/// Why an inverse-kinematics request has no (acceptable) answer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IkError {
    /// The model is not of the shape the closed form inverts.
    #[error(
        "model '{model}' is not of the IRB 140/120 shape (joints 2 ∥ 3, spherical wrist): {reason}"
    )]
    ModelShape {
        /// Model name.
        model: String,
        /// What does not fit.
        reason: String,
    },
    /// The requested pose is not a finite rigid transform.
    #[error("invalid pose: {reason}")]
    InvalidPose {
        /// What is wrong with it.
        reason: String,
    },
    /// A joint vector (input or hint) is not finite.
    #[error("invalid joint vector: {reason}")]
    InvalidJoints {
        /// What is wrong with it.
        reason: String,
    },
    /// cfx outside 0–7.
    #[error("invalid confdata: cfx = {cfx}, must be 0-7")]
    InvalidConfData {
        /// The offending cfx.
        cfx: i32,
    },
    /// The wrist centre is out of the arm's reach (too far from or too close to the joint-2 axis).
    #[error(
        "unreachable: wrist centre [{}, {}, {}] mm is {} mm from the joint-2 axis, the arm reaches {min_reach_mm:.3}..{max_reach_mm:.3} mm",
        Mm(wrist_centre_mm[0]), Mm(wrist_centre_mm[1]), Mm(wrist_centre_mm[2]), Mm(*distance_mm)
    )]
    Unreachable {
        /// Distance from the joint-2 axis to the wrist centre (front shoulder solution), mm.
        distance_mm: f64,
        /// Smallest reachable distance, mm.
        min_reach_mm: f64,
        /// Largest reachable distance, mm.
        max_reach_mm: f64,
        /// Wrist centre in the base frame, mm.
        wrist_centre_mm: [f64; 3],
    },
    /// The wrist centre lies inside the cylinder the lateral shoulder offset cannot enter.
    #[error(
        "unreachable: wrist centre {radius_mm:.3} mm from the joint-1 axis, inside the lateral offset {offset_mm:.3} mm"
    )]
    InsideShoulderOffset {
        /// Distance of the wrist centre from the joint-1 axis, mm.
        radius_mm: f64,
        /// Lateral offset along the joint-2 axis, mm.
        offset_mm: f64,
    },
    /// Every arm solution (or the requested one) has a joint outside its range.
    #[error(
        "joint {joint} would be at {value_deg:.4} deg, outside its range {min_deg:.1}..{max_deg:.1} deg (cfx {cfx})"
    )]
    OutsideLimits {
        /// Joint number, 1–6.
        joint: usize,
        /// The value nearest the range, degrees.
        value_deg: f64,
        /// Lower limit, degrees.
        min_deg: f64,
        /// Upper limit, degrees.
        max_deg: f64,
        /// The arm solution concerned.
        cfx: i32,
    },
    /// The requested arm solution does not exist for this pose.
    #[error(
        "no solution with cfx {cfx}: {reason}; cfx with a solution within the limits: {available:?}"
    )]
    NoSolutionForConfiguration {
        /// Requested cfx.
        cfx: i32,
        /// Why this arm solution fails.
        reason: String,
        /// The arm solutions that do exist within the limits.
        available: Vec<i32>,
        /// True when the requested arm solution exists but a joint is beyond its limit.
        beyond_limits: bool,
    },
    /// With exact quadrants requested, an axis cannot be in its programmed quadrant.
    #[error(
        "axis {joint} at {value_deg:.4} deg is in quadrant {achieved}, not the programmed cf {requested}"
    )]
    QuadrantMismatch {
        /// Joint number (1, 4 or 6).
        joint: usize,
        /// Programmed quadrant.
        requested: i32,
        /// Quadrant of the chosen value.
        achieved: i32,
        /// The chosen value, degrees.
        value_deg: f64,
    },
    /// The solution is closer to the wrist singularity than the caller accepts.
    #[error("wrist singular: q5 = {q5_deg:.6} deg, closer to 0 than {min_deg} deg")]
    WristSingular {
        /// Axis 5, degrees.
        q5_deg: f64,
        /// The caller's threshold, degrees.
        min_deg: f64,
    },
}

/// ABB robot configuration data (`confdata`) of a robtarget.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct ConfData {
    /// Quadrant of axis 1, `floor(q1 / 90°)`.
    pub cf1: i32,
    /// Quadrant of axis 4, `floor(q4 / 90°)`.
    pub cf4: i32,
    /// Quadrant of axis 6, `floor(q6 / 90°)`.
    pub cf6: i32,
    /// Arm solution 0–7: +4 wrist centre behind axis 1, +2 behind the lower arm, +1 q5 < 0.
    pub cfx: i32,
}

impl ConfData {
    /// confdata from its four numbers, in robtarget order.
    pub fn new(cf1: i32, cf4: i32, cf6: i32, cfx: i32) -> ConfData {
        ConfData { cf1, cf4, cf6, cfx }
    }
}

/// The quarter-revolution quadrant `floor(q / 90°)` of a joint value in rad (ABB cf1/cf4/cf6).
/// Non-finite input gives 0; values beyond the `i32` range saturate.
pub fn quadrant(q_rad: f64) -> i32 {
    if !q_rad.is_finite() {
        return 0;
    }
    (q_rad / FRAC_PI_2).floor() as i32
}

/// How far `q` is from quadrant `cf`, in quadrants (0 when within [`QUADRANT_TOL_RAD`] of it).
fn quadrant_distance(q: f64, cf: i32) -> i64 {
    let lo = f64::from(cf) * FRAC_PI_2;
    let hi = lo + FRAC_PI_2;
    if q >= lo - QUADRANT_TOL_RAD && q <= hi + QUADRANT_TOL_RAD {
        0
    } else {
        (i64::from(quadrant(q)) - i64::from(cf)).abs()
    }
}

/// Distances of a solution from the three singular configurations, for warnings.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Singularity {
    /// `|sin q5|`: 0 at the wrist singularity.
    pub wrist_sin_q5: f64,
    /// Distance (mm) of the wrist centre from the joint-1 axis, measured along the arm's forward
    /// direction: 0 at the shoulder singularity (the front and back solutions meet).
    pub shoulder_mm: f64,
    /// `|sin β|`, β the angle between the lower arm (axis 2 → axis 3) and axis 3 → wrist centre:
    /// 0 with the elbow stretched or folded (the two elbow solutions meet).
    pub elbow_sin: f64,
    /// The wrist was exactly singular and q4/q6 were split by the documented rule.
    pub wrist_split: bool,
    /// The wrist centre was on the joint-1 axis and q1 was taken from the hint.
    pub shoulder_free: bool,
}

/// Thresholds for [`Singularity::is_near`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SingularityThresholds {
    /// Warn when `|q5|` (or `180° − |q5|`) is below this, rad.
    pub wrist_rad: f64,
    /// Warn when the wrist centre is closer than this to the joint-1 axis, mm.
    pub shoulder_mm: f64,
    /// Warn when the elbow is within this angle of stretched/folded, rad.
    pub elbow_rad: f64,
}

impl Default for SingularityThresholds {
    /// 1° at the wrist and the elbow, 10 mm at the shoulder.
    fn default() -> Self {
        SingularityThresholds {
            wrist_rad: 1f64.to_radians(),
            shoulder_mm: 10.0,
            elbow_rad: 1f64.to_radians(),
        }
    }
}

impl Singularity {
    /// True when any of the three distances is below its threshold.
    pub fn is_near(&self, t: &SingularityThresholds) -> bool {
        self.wrist_sin_q5 < t.wrist_rad.sin().abs()
            || self.shoulder_mm < t.shoulder_mm
            || self.elbow_sin < t.elbow_rad.sin().abs()
    }
}

/// One arm solution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution {
    /// Joint values, rad.
    pub q: [f64; 6],
    /// The arm solution (the cfx it belongs to, 0–7).
    pub branch: i32,
    /// Distances from the singular configurations.
    pub singularity: Singularity,
}

/// Options of [`Ik::solve_conf`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ConfOptions {
    /// Fail with [`IkError::QuadrantMismatch`] when axis 1, 4 or 6 cannot take a value in its
    /// programmed quadrant (ABB `ConfJ\On`/`ConfL\On` strictness). Otherwise the value in the
    /// nearest quadrant is taken and the caller compares [`Ik::confdata`] of the result.
    pub exact_quadrants: bool,
    /// Fail with [`IkError::WristSingular`] when `|q5|` is below this (rad); 0 disables.
    pub min_abs_q5_rad: f64,
    /// Seed for the singular splits (q1 at the shoulder, q4 at the wrist singularity).
    pub hint: Option<[f64; 6]>,
}

/// The closed-form inverse of one IRB 140-shaped model (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct Ik {
    model_name: String,
    /// World → joint-1 frame (everything before the first joint rotation).
    base: Pose,
    /// `base.inverse()`, computed once.
    base_inv: Pose,
    /// `u_i = q_i + offset_i` are the angles of the normalised chain.
    offset: [f64; 6],
    /// Link 1 translation `(a1, b1, d1)` after `Rz(u1)`.
    t1: Vector3<f64>,
    /// Link 2 translation `(a2, 0, e2)` after `Rz(u2)`.
    t2: Vector3<f64>,
    /// Link 3 translation `(a3, b3, e3)` after `Rz(u3)`.
    t3: Vector3<f64>,
    /// Axis 3 → wrist centre along the joint-4 axis.
    d4: f64,
    /// Last joint frame → flange (ABB's tool0): offset and rotation about z ([`Flange::pose`]).
    ///
    /// [`Flange::pose`]: crate::kinematics::Flange::pose
    flange: Pose,
    /// Total lateral offset along the joint-2 axis.
    lateral: f64,
    /// In-plane elbow vector length and angle: axis 3 → wrist centre.
    l3: f64,
    phi3: f64,
    limits: [(f64, f64); 6],
}

fn rz(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

fn rx(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}

/// `rx(−π/2)`, computed once (the same numbers as calling `rx`, without two `sin_cos` per arm
/// solution).
static RX_MINUS_HALF_PI: std::sync::LazyLock<Matrix3<f64>> =
    std::sync::LazyLock::new(|| rx(-FRAC_PI_2));

fn ry(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

/// The whole turns `k = from, from + 1, …` (`n` of them) that bring joint value `v` within
/// `limits` ([`Ik::candidates`]), the 17 nearest `target` at most.
#[inline]
fn candidate_turns((lo, hi): (f64, f64), v: f64, target: f64) -> (f64, usize) {
    let a = (lo - LIMIT_MARGIN_RAD - v) / TAU;
    let b = (hi + LIMIT_MARGIN_RAD - v) / TAU;
    // `v` alone (a joint whose range is below two turns, or a value far from a wide range's
    // ends): ceil(a) = floor(b) = ±0, one value; `from + 0.0` is +0 whichever zero it is.
    if a > -1.0 && a <= 0.0 && (0.0..1.0).contains(&b) {
        return (0.0, 1);
    }
    candidate_turns_by_rounding(a, b, v, target)
}

/// [`candidate_turns`] in general, from `a = (lo − margin − v) / 2π`, `b = (hi + margin − v) / 2π`.
#[inline]
fn candidate_turns_by_rounding(a: f64, b: f64, v: f64, target: f64) -> (f64, usize) {
    let kmin = a.ceil();
    let kmax = b.floor();
    if kmax >= kmin {
        let kc = ((target - v) / TAU).round().clamp(kmin, kmax);
        let from = (kc - 8.0).max(kmin);
        let to = (kc + 8.0).min(kmax);
        (from, (to - from) as usize + 1)
    } else {
        (0.0, 0)
    }
}

/// `dl.atan2(rho)`, bit for bit, without the call when `dl` is a zero and `rho` positive
/// (`atan2(±0, x > 0) = ±0`): the IRB 140 and IRB 120 have no lateral offset.
#[inline(always)]
fn lateral_angle(dl: f64, rho: f64) -> f64 {
    if dl == 0.0 && rho > 0.0 {
        dl
    } else {
        dl.atan2(rho)
    }
}

/// Wraps an angle into [−π, π).
#[inline]
fn wrap(a: f64) -> f64 {
    let t = (a + PI) / TAU;
    // Already in range (the closed form's angles nearly always are): the floor is +0, and
    // `a − TAU · 0` keeps the bits of the general form (a −0 quotient takes that form).
    if t > 0.0 && t < 1.0 {
        a - TAU * 0.0
    } else {
        wrap_by_floor(a)
    }
}

/// [`wrap`] in general.
#[inline]
fn wrap_by_floor(a: f64) -> f64 {
    a - TAU * ((a + PI) / TAU).floor()
}

/// Writes a fixed transform `Trans(t)·R` as `Rz(γ)·Trans(t')·Rx(α)·Rz(δ)` for the given α
/// (0 or ±π/2); returns `(γ, t', δ)` or `None` when `R` has no such form.
fn normalise(f: &Pose, alpha: f64) -> Option<(f64, Vector3<f64>, f64)> {
    let r = &f.r;
    let (gamma, delta) = if alpha == 0.0 {
        let psi = r[(1, 0)].atan2(r[(0, 0)]);
        let gamma = if f.t.x.hypot(f.t.y) > SHAPE_TOL {
            f.t.y.atan2(f.t.x)
        } else {
            0.0
        };
        (gamma, psi - gamma)
    } else {
        let sa = alpha.sin().signum();
        (
            (r[(0, 2)] * sa).atan2(-r[(1, 2)] * sa),
            (r[(2, 0)] * sa).atan2(r[(2, 1)] * sa),
        )
    };
    let rebuilt = rz(gamma) * rx(alpha) * rz(delta);
    if (rebuilt - r).amax() > SHAPE_TOL {
        return None;
    }
    Some((gamma, rz(-gamma) * f.t, delta))
}

fn check_pose(p: &Pose) -> Result<(), IkError> {
    if p.r.iter().chain(p.t.iter()).any(|v| !v.is_finite()) {
        return Err(IkError::InvalidPose {
            reason: "non-finite number".into(),
        });
    }
    let err = (p.r.transpose() * p.r - Matrix3::identity()).amax();
    if err > 1e-6 || p.r.determinant() <= 0.0 {
        return Err(IkError::InvalidPose {
            reason: format!("rotation is not orthonormal (|RᵀR − I| = {err:.2e})"),
        });
    }
    Ok(())
}

fn check_joints(q: &[f64; 6], what: &str) -> Result<(), IkError> {
    if q.iter().any(|v| !v.is_finite()) {
        return Err(IkError::InvalidJoints {
            reason: format!("{what} has a non-finite value"),
        });
    }
    Ok(())
}

/// `flange = tcp · tool⁻¹`: the flange (tool0) pose that puts a tool's TCP at `tcp`.
pub fn flange_from_tcp(tcp: &Pose, tool: &Pose) -> Pose {
    tcp.compose(&tool.inverse())
}

/// Raw result of one arm solution: joint values wrapped into [−π, π), before the choice among
/// 2π-equivalents and the limit check.
#[derive(Clone)]
struct Raw {
    q: [f64; 6],
    sing: Singularity,
}

/// The part of the closed form that all eight arm solutions of a flange pose share
/// ([`Ik::prelude`]).
struct Prelude {
    /// Wrist centre in the base frame, mm.
    p: [f64; 3],
    /// Its distance from the axis-1 line in the shoulder plane, mm.
    rho_abs: f64,
    shoulder_free: bool,
    /// Distance of the wrist centre from axis 2 (front solution), mm, for messages.
    front_distance: f64,
    min_reach: f64,
    max_reach: f64,
    /// Wrist centre in the frame the pose was given in, mm, for messages.
    wc: [f64; 3],
    /// The last joint frame's rotation in the base frame.
    target_r: Matrix3<f64>,
}

impl Ik {
    /// The inverse of `model` with its nominal parameters.
    pub fn from_model(model: &Model) -> Result<Ik, IkError> {
        Ik::from_params(model, &model.nominal)
    }

    /// The inverse of `model` with parameter values `params` (which must keep the shape: joints
    /// 2 ∥ 3, spherical wrist — in practice only nominal values do).
    pub fn from_params(model: &Model, params: &[f64]) -> Result<Ik, IkError> {
        let shape = |reason: String| IkError::ModelShape {
            model: model.name.clone(),
            reason,
        };
        if params.len() != model.n_params() {
            return Err(shape(format!(
                "{} parameter values for {} parameters",
                params.len(),
                model.n_params()
            )));
        }
        if let Some(i) = params.iter().position(|v| !v.is_finite()) {
            return Err(shape(format!(
                "parameter '{}' is not finite",
                model.param_names[i]
            )));
        }
        if model.joint_limits_rad.len() != 6 {
            return Err(shape(format!(
                "{} joint limits, need 6",
                model.joint_limits_rad.len()
            )));
        }
        // Cut the chain into fixed transforms F0 · Rz(p1+q1) · F1 · … · Rz(p6+q6) · flange.
        let mut fixed = vec![Pose::identity()];
        let mut theta = Vec::new();
        let mut flange_joint = None;
        for link in &model.links {
            let is_flange = link.name == model.flange.link;
            for op in &link.ops {
                let value = *params.get(op.param).ok_or_else(|| {
                    shape(format!("op of link '{}' has no parameter value", link.name))
                })?;
                match op.joint {
                    Some(j) => {
                        if op.kind != OpKind::Rz {
                            return Err(shape(format!("joint {} is not an Rz", j + 1)));
                        }
                        if j != theta.len() {
                            return Err(shape(format!(
                                "joint {} appears in position {}",
                                j + 1,
                                theta.len() + 1
                            )));
                        }
                        theta.push(value);
                        fixed.push(Pose::identity());
                        if is_flange {
                            flange_joint = Some(j);
                            break; // the flange offset follows the joint rotation directly
                        }
                    }
                    None => {
                        if let Some(f) = fixed.last_mut() {
                            f.apply(op.kind, value);
                        }
                    }
                }
            }
            if flange_joint.is_some() {
                break;
            }
        }
        if theta.len() != 6 || flange_joint != Some(5) {
            return Err(shape(format!(
                "need 6 revolute joints with the flange on joint 6, found {} joints (flange on {:?})",
                theta.len(),
                flange_joint.map(|j| j + 1)
            )));
        }
        let expected = [-FRAC_PI_2, 0.0, -FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2];
        let names = ["1 ⟂ 2", "2 ∥ 3", "3 ⟂ 4", "4 ⟂ 5", "5 ⟂ 6"];
        let mut gam = [0.0; 5];
        let mut del = [0.0; 5];
        let mut tr = [Vector3::zeros(); 5];
        for k in 0..5 {
            let (g, t, d) = normalise(&fixed[k + 1], expected[k])
                .ok_or_else(|| shape(format!("axes {} do not hold", names[k])))?;
            gam[k] = g;
            tr[k] = t;
            del[k] = d;
        }
        if tr[3].x.hypot(tr[3].y) > SHAPE_TOL || tr[4].norm() > SHAPE_TOL {
            return Err(shape(
                "axes 4, 5, 6 do not meet in one point (px4, pz5, px5 must be 0)".into(),
            ));
        }
        if tr[1].y.abs() > SHAPE_TOL {
            return Err(shape("link 2 translation is not normalised".into()));
        }
        let mut offset = [0.0; 6];
        for j in 0..6 {
            let before = if j > 0 { del[j - 1] } else { 0.0 };
            let after = if j < 5 { gam[j] } else { 0.0 };
            offset[j] = theta[j] + before + after;
        }
        let (ex, ey) = (tr[2].x, tr[2].y + tr[3].z);
        let mut limits = [(0.0, 0.0); 6];
        for (l, m) in limits.iter_mut().zip(&model.joint_limits_rad) {
            *l = *m;
        }
        let ik = Ik {
            model_name: model.name.clone(),
            base: fixed[0],
            base_inv: fixed[0].inverse(),
            offset,
            t1: tr[0],
            t2: tr[1],
            t3: tr[2],
            d4: tr[3].z,
            flange: model.flange.pose(),
            lateral: tr[0].y + tr[1].z + tr[2].z,
            l3: ex.hypot(ey),
            phi3: ey.atan2(ex),
            limits,
        };
        if ik.t2.x < 1.0 || ik.l3 < 1.0 {
            return Err(shape(format!(
                "degenerate arm: lower arm {:.3} mm, forearm {:.3} mm",
                ik.t2.x, ik.l3
            )));
        }
        // The normalised chain must reproduce the model's flange pose.
        let probes = [
            [0.0; 6],
            [0.3, -0.4, 0.5, -0.6, 0.7, -0.8],
            [1.1, 0.9, -2.0, 2.5, -1.2, 3.0],
            [-2.5, -1.0, 0.6, -2.9, 0.1, -3.1],
        ];
        for q in &probes {
            let a = ik.fk_flange(q);
            let b = model.flange_pose(params, q);
            let scale = 1.0 + b.t.norm();
            if (a.t - b.t).norm() > 1e-9 * scale || (a.r - b.r).amax() > 1e-9 {
                return Err(shape(format!(
                    "normalised chain differs from the model's flange pose at q = {q:?}"
                )));
            }
        }
        Ok(ik)
    }

    /// Name of the model the solver was built from.
    pub fn model_name(&self) -> &str {
        &self.model_name
    }

    /// Joint limits (rad), `(min, max)` per joint.
    pub fn limits_rad(&self) -> &[(f64, f64); 6] {
        &self.limits
    }

    /// Flange (tool0) pose of the normalised chain at `q` (rad); equals the model's
    /// [`Model::flange_pose`] with the parameters the solver was built from.
    pub fn fk_flange(&self, q: &[f64; 6]) -> Pose {
        let u: [f64; 6] = std::array::from_fn(|j| q[j] + self.offset[j]);
        let mut p = self.base;
        p.apply(OpKind::Rz, u[0]);
        p.t += p.r * self.t1;
        p.apply(OpKind::Rx, -FRAC_PI_2);
        p.apply(OpKind::Rz, u[1]);
        p.t += p.r * self.t2;
        p.apply(OpKind::Rz, u[2]);
        p.t += p.r * self.t3;
        p.apply(OpKind::Rx, -FRAC_PI_2);
        p.apply(OpKind::Rz, u[3]);
        p.t += p.r.column(2) * self.d4;
        p.apply(OpKind::Rx, FRAC_PI_2);
        p.apply(OpKind::Rz, u[4]);
        p.apply(OpKind::Rx, -FRAC_PI_2);
        p.apply(OpKind::Rz, u[5]);
        p.compose(&self.flange)
    }

    /// confdata of a joint vector (rad): quadrants of axes 1, 4, 6 and the arm solution bits
    /// (see the module docs).
    pub fn confdata(&self, q: &[f64; 6]) -> Result<ConfData, IkError> {
        check_joints(q, "joint vector")?;
        let u2 = q[1] + self.offset[1];
        let beta = q[2] + self.offset[2] + self.phi3;
        let x = self.t2.x * u2.cos() + self.l3 * (u2 + beta).cos();
        let rho = self.t1.x + x;
        let mut cfx = 0;
        if rho < 0.0 {
            cfx += 4;
        }
        if beta.sin() < 0.0 {
            cfx += 2;
        }
        if q[4] < 0.0 {
            cfx += 1;
        }
        Ok(ConfData {
            cf1: quadrant(q[0]),
            cf4: quadrant(q[3]),
            cf6: quadrant(q[5]),
            cfx,
        })
    }

    /// True when the joint vector `q` (rad) is in the configuration `conf` names: the same arm
    /// solution (cfx) and axes 1, 4, 6 within their cf1/cf4/cf6 quadrants, a joint on a border
    /// counting for both sides within [`QUADRANT_TOL_RAD`] (what ConfL\On / ConfJ\On accept).
    pub fn fits(&self, q: &[f64; 6], conf: &ConfData) -> bool {
        let Ok(c) = self.confdata(q) else {
            return false;
        };
        Self::fits_with(q, &c, conf)
    }

    /// [`Ik::fits`] when the confdata of `q` is known already: `q_conf` must be
    /// `self.confdata(q)` (the compensation has it from its last step; computing it again
    /// costs three trigonometric calls per target).
    pub fn fits_with(q: &[f64; 6], q_conf: &ConfData, conf: &ConfData) -> bool {
        q_conf.cfx == conf.cfx
            && [(0usize, conf.cf1), (3, conf.cf4), (5, conf.cf6)]
                .iter()
                .all(|&(j, cf)| quadrant_distance(q[j], cf) == 0)
    }

    /// All 8 arm solutions of a flange pose, indexed by cfx, before the joint limits: each joint
    /// wrapped into [−180°, 180°), or the reason the arm solution does not exist. `hint` seeds
    /// the singular splits (q1 at the shoulder, q4 at the wrist); zeros without one.
    fn raw_branches(
        &self,
        flange: &Pose,
        hint: &[f64; 6],
    ) -> Result<[Result<Raw, IkError>; 8], IkError> {
        let pre = self.prelude(flange, hint)?;
        Ok(std::array::from_fn(|idx| match &pre {
            Ok(pre) => self.branch(pre, hint, idx),
            Err(e) => Err(e.clone()),
        }))
    }

    /// Arm solution `idx` (cfx) alone: the same numbers as [`Ik::raw_branches`] gives for it,
    /// without building the other seven (the Pose Redefinition loop and the controller's
    /// programmed configuration need one).
    fn raw_branch(
        &self,
        flange: &Pose,
        hint: &[f64; 6],
        idx: usize,
    ) -> Result<Result<Raw, IkError>, IkError> {
        Ok(match self.prelude(flange, hint)? {
            Ok(pre) => self.branch(&pre, hint, idx),
            Err(e) => Err(e),
        })
    }

    /// What the eight arm solutions of a flange pose share: the wrist centre in the base and
    /// the target rotation. The outer error is a bad pose or hint; the inner one a wrist centre
    /// inside the shoulder offset, which no arm solution reaches.
    fn prelude(&self, flange: &Pose, hint: &[f64; 6]) -> Result<Result<Prelude, IkError>, IkError> {
        check_pose(flange)?;
        check_joints(hint, "hint")?;
        // tool0 → the last joint frame (ABB's tool0 is that frame turned about z, SPEC §2.2).
        let last_r = flange.r * self.flange.r.transpose();
        let wc_world = flange.t - last_r * self.flange.t;
        let p = self.base_inv.transform_point(&wc_world);
        let r = p.x.hypot(p.y);
        let dl = self.lateral;
        let (a1, d1, a2, l3) = (self.t1.x, self.t1.z, self.t2.x, self.l3);
        let min_reach = (a2 - l3).abs();
        let max_reach = a2 + l3;
        let wc = [wc_world.x, wc_world.y, wc_world.z];
        let shoulder_free = r < SHOULDER_FREE_EPS_MM && dl.abs() < SHOULDER_FREE_EPS_MM;
        let rho_abs = if r < dl.abs() - REACH_EPS_MM {
            return Ok(Err(IkError::InsideShoulderOffset {
                radius_mm: r,
                offset_mm: dl.abs(),
            }));
        } else if shoulder_free {
            0.0
        } else {
            (r * r - dl * dl).max(0.0).sqrt()
        };
        let front_distance = (rho_abs - a1).hypot(d1 - p.z);
        let rb = self.base_inv.r;
        let target_r = rb * last_r;
        Ok(Ok(Prelude {
            p: [p.x, p.y, p.z],
            rho_abs,
            shoulder_free,
            front_distance,
            min_reach,
            max_reach,
            wc,
            target_r,
        }))
    }

    /// Arm solution `idx` (cfx bits: shoulder, elbow, wrist) from the shared [`Prelude`].
    fn branch(&self, pre: &Prelude, hint: &[f64; 6], idx: usize) -> Result<Raw, IkError> {
        let [px, py, pz] = pre.p;
        let (rho_abs, shoulder_free) = (pre.rho_abs, pre.shoulder_free);
        let dl = self.lateral;
        let (a1, d1, a2, l3) = (self.t1.x, self.t1.z, self.t2.x, self.l3);
        let s = if idx & 4 != 0 { -1.0 } else { 1.0 };
        let e = if idx & 2 != 0 { -1.0 } else { 1.0 };
        let w = if idx & 1 != 0 { -1.0 } else { 1.0 };
        let rho = s * rho_abs;
        let u1 = if shoulder_free {
            hint[0] + self.offset[0] + if s < 0.0 { PI } else { 0.0 }
        } else {
            py.atan2(px) - lateral_angle(dl, rho)
        };
        let x = rho - a1;
        let y = d1 - pz;
        let dist = x.hypot(y);
        if dist > pre.max_reach + REACH_EPS_MM || dist < pre.min_reach - REACH_EPS_MM {
            return Err(IkError::Unreachable {
                distance_mm: pre.front_distance,
                min_reach_mm: pre.min_reach,
                max_reach_mm: pre.max_reach,
                wrist_centre_mm: pre.wc,
            });
        }
        let c = ((dist * dist - a2 * a2 - l3 * l3) / (2.0 * a2 * l3)).clamp(-1.0, 1.0);
        let beta = e * c.acos();
        let (sb, cb) = beta.sin_cos();
        let u3 = beta - self.phi3;
        let u2 = y.atan2(x) - (l3 * sb).atan2(a2 + l3 * cb);
        // Wrist: M = Rz(u4)·Ry(−u5)·Rz(u6).
        let rx_m90 = *RX_MINUS_HALF_PI;
        let r03 = rz(u1) * rx_m90 * rz(u2 + u3) * rx_m90;
        let m = r03.transpose() * pre.target_r;
        let h = m[(0, 2)].hypot(m[(1, 2)]);
        let wrist_split = h < WRIST_SPLIT_EPS;
        let (u4, u5) = if wrist_split {
            let u5 = if m[(2, 2)] >= 0.0 { 0.0 } else { w * PI };
            (hint[3] + self.offset[3], u5)
        } else {
            (
                (-w * m[(1, 2)]).atan2(-w * m[(0, 2)]),
                (w * h).atan2(m[(2, 2)]),
            )
        };
        let n = ry(u5) * rz(-u4) * m;
        let u6 = n[(1, 0)].atan2(n[(0, 0)]);
        let u = [u1, u2, u3, u4, u5, u6];
        let mut q = [0.0; 6];
        for j in 0..6 {
            q[j] = wrap(u[j] - self.offset[j]);
        }
        Ok(Raw {
            q,
            sing: Singularity {
                wrist_sin_q5: h.min(1.0),
                shoulder_mm: rho_abs,
                elbow_sin: sb.abs(),
                wrist_split,
                shoulder_free,
            },
        })
    }

    /// The values `v + 2πk` of joint `j` within its limits; for very wide ranges only the 17
    /// nearest `target` (a selection never needs more).
    fn candidates(&self, j: usize, v: f64, target: f64) -> impl Iterator<Item = f64> {
        let (from, n) = candidate_turns(self.limits[j], v, target);
        (0..n).map(move |i| v + TAU * (from + i as f64))
    }

    /// Picks one value per joint with `score` (lower is better) among the in-limit candidates.
    fn pick(
        &self,
        raw: &Raw,
        branch: i32,
        targets: &[f64; 6],
        score: impl Fn(usize, f64) -> (i64, f64),
    ) -> Result<IkSolution, IkError> {
        let mut q = [0.0; 6];
        for (j, qj) in q.iter_mut().enumerate() {
            // The first candidate of least score (as `min_by` picks), each scored once.
            let mut best: Option<(f64, (i64, f64))> = None;
            for v in self.candidates(j, raw.q[j], targets[j]) {
                let s = score(j, v);
                if best
                    .as_ref()
                    .is_none_or(|(_, b)| s.partial_cmp(b) == Some(std::cmp::Ordering::Less))
                {
                    best = Some((v, s));
                }
            }
            let best = best.map(|(v, _)| v);
            match best {
                Some(v) => *qj = v,
                None => {
                    let (lo, hi) = self.limits[j];
                    // The representative nearest the range, for the message.
                    let mid = 0.5 * (lo + hi);
                    let near = mid + wrap(raw.q[j] - mid);
                    return Err(IkError::OutsideLimits {
                        joint: j + 1,
                        value_deg: near.to_degrees(),
                        min_deg: lo.to_degrees(),
                        max_deg: hi.to_degrees(),
                        cfx: branch,
                    });
                }
            }
        }
        Ok(IkSolution {
            q,
            branch,
            singularity: raw.sing,
        })
    }

    /// Every arm solution within the joint limits, in cfx order, each joint at its in-limit value
    /// closest to 0. `hint` seeds the singular splits. Fails when the pose is unreachable or no
    /// arm solution is within the limits.
    pub fn solve(
        &self,
        flange: &Pose,
        hint: Option<&[f64; 6]>,
    ) -> Result<Vec<IkSolution>, IkError> {
        let zero = [0.0; 6];
        let raws = self.raw_branches(flange, hint.unwrap_or(&zero))?;
        self.collect(raws, &[0.0; 6], |_, v| (0, v.abs()))
    }

    fn collect(
        &self,
        raws: [Result<Raw, IkError>; 8],
        targets: &[f64; 6],
        score: impl Fn(usize, f64) -> (i64, f64) + Copy,
    ) -> Result<Vec<IkSolution>, IkError> {
        let mut out = Vec::new();
        let mut first_err = None;
        let mut limit_err = None;
        for (b, raw) in raws.into_iter().enumerate() {
            match raw.and_then(|r| self.pick(&r, b as i32, targets, score)) {
                Ok(s) => out.push(s),
                Err(e @ IkError::OutsideLimits { .. }) => {
                    limit_err.get_or_insert(e);
                }
                Err(e) => {
                    first_err.get_or_insert(e);
                }
            }
        }
        if out.is_empty()
            && let Some(e) = limit_err.or(first_err)
        {
            return Err(e);
        }
        Ok(out)
    }

    /// The in-limit solution nearest `hint` (rad, Euclidean in joint space), each joint at its
    /// 2π-equivalent value nearest the hint; the hint also seeds the singular splits. Use it to
    /// stay on one branch while iterating (pose redefinition).
    pub fn nearest(&self, flange: &Pose, hint: &[f64; 6]) -> Result<IkSolution, IkError> {
        let raws = self.raw_branches(flange, hint)?;
        let h = *hint;
        let all = self.collect(raws, hint, move |j, v| (0, (v - h[j]).abs()))?;
        all.into_iter()
            .map(|s| {
                let d: f64 = s.q.iter().zip(hint).map(|(a, b)| (a - b) * (a - b)).sum();
                (d, s)
            })
            .min_by(|a, b| a.0.partial_cmp(&b.0).unwrap_or(std::cmp::Ordering::Equal))
            .map(|(_, s)| s)
            .ok_or_else(|| IkError::InvalidPose {
                reason: "no solution".into(),
            })
    }

    /// The solution of arm configuration `branch` (cfx 0–7) nearest `hint`: each joint at its
    /// 2π-equivalent value nearest the hint. Only that branch is computed, so it is several
    /// times cheaper than [`Ik::nearest`]; use it to iterate on a known branch.
    pub fn nearest_on_branch(
        &self,
        flange: &Pose,
        branch: i32,
        hint: &[f64; 6],
    ) -> Result<IkSolution, IkError> {
        if !(0..8).contains(&branch) {
            return Err(IkError::InvalidConfData { cfx: branch });
        }
        let raw = self.raw_branch(flange, hint, branch as usize)??;
        let h = *hint;
        self.pick(&raw, branch, hint, move |j, v| (0, (v - h[j]).abs()))
    }

    /// The joint solution the controller would choose for a flange pose and a robtarget's
    /// confdata: the arm solution `cfx`, axes 1, 4, 6 at their in-limit values in (or nearest
    /// to) the cf1/cf4/cf6 quadrants, axes 2, 3, 5 at their in-limit values closest to 0.
    pub fn solve_conf(
        &self,
        flange: &Pose,
        conf: &ConfData,
        opts: &ConfOptions,
    ) -> Result<IkSolution, IkError> {
        if !(0..8).contains(&conf.cfx) {
            return Err(IkError::InvalidConfData { cfx: conf.cfx });
        }
        let cfs = [conf.cf1, 0, 0, conf.cf4, 0, conf.cf6];
        let hint = match opts.hint {
            Some(h) => h,
            None => std::array::from_fn(|j| {
                if matches!(j, 0 | 3 | 5) {
                    let lo = f64::from(cfs[j]) * FRAC_PI_2;
                    0f64.clamp(lo, lo + FRAC_PI_2)
                } else {
                    0.0
                }
            }),
        };
        let targets: [f64; 6] = std::array::from_fn(|j| {
            if matches!(j, 0 | 3 | 5) {
                (f64::from(cfs[j]) + 0.5) * FRAC_PI_2
            } else {
                0.0
            }
        });
        let score = move |j: usize, v: f64| {
            if matches!(j, 0 | 3 | 5) {
                (quadrant_distance(v, cfs[j]), v.abs())
            } else {
                (0, v.abs())
            }
        };
        // Fast path: only the programmed arm solution. On failure, all of them, to say which
        // configurations would work.
        let first = self
            .raw_branch(flange, &hint, conf.cfx as usize)?
            .and_then(|r| self.pick(&r, conf.cfx, &targets, score));
        let sol = match first {
            Ok(s) => s,
            Err(_) => {
                let raws = self.raw_branches(flange, &hint)?;
                let mut available = Vec::new();
                let mut chosen = None;
                for (b, raw) in raws.into_iter().enumerate() {
                    let r = raw.and_then(|r| self.pick(&r, b as i32, &targets, score));
                    if r.is_ok() {
                        available.push(b as i32);
                    }
                    if b as i32 == conf.cfx {
                        chosen = Some(r);
                    }
                }
                match chosen {
                    Some(Ok(s)) => s,
                    Some(Err(e)) => {
                        if available.is_empty() {
                            return Err(e);
                        }
                        return Err(IkError::NoSolutionForConfiguration {
                            cfx: conf.cfx,
                            reason: e.to_string(),
                            available,
                            beyond_limits: matches!(e, IkError::OutsideLimits { .. }),
                        });
                    }
                    None => return Err(IkError::InvalidConfData { cfx: conf.cfx }),
                }
            }
        };
        if opts.exact_quadrants {
            for j in [0usize, 3, 5] {
                if quadrant_distance(sol.q[j], cfs[j]) != 0 {
                    return Err(IkError::QuadrantMismatch {
                        joint: j + 1,
                        requested: cfs[j],
                        achieved: quadrant(sol.q[j]),
                        value_deg: sol.q[j].to_degrees(),
                    });
                }
            }
        }
        if opts.min_abs_q5_rad > 0.0 && sol.q[4].abs() < opts.min_abs_q5_rad {
            return Err(IkError::WristSingular {
                q5_deg: sol.q[4].to_degrees(),
                min_deg: opts.min_abs_q5_rad.to_degrees(),
            });
        }
        Ok(sol)
    }

    /// Every joint vector within the limits equivalent to `q` (each joint changed by whole
    /// turns), e.g. the IRB 140's axis 6 at −350°, 10° and 370° (for ranges wider than 16 turns,
    /// the 17 values nearest `q`). Empty when `q` itself cannot be brought within the limits.
    pub fn equivalents(&self, q: &[f64; 6]) -> Result<Vec<[f64; 6]>, IkError> {
        check_joints(q, "joint vector")?;
        let mut out = vec![[0.0; 6]];
        for j in 0..6 {
            let vals: Vec<f64> = self.candidates(j, q[j], q[j]).collect();
            out = out
                .iter()
                .flat_map(|base| {
                    vals.iter().map(move |v| {
                        let mut b = *base;
                        b[j] = *v;
                        b
                    })
                })
                .collect();
        }
        Ok(out)
    }
}

/// All in-limit solutions (rad, cfx order) for a flange (tool0) pose of `model`'s nominal
/// geometry. See [`Ik::solve`].
pub fn ik_flange(model: &Model, flange: &Pose) -> Result<Vec<[f64; 6]>, IkError> {
    let ik = Ik::from_model(model)?;
    Ok(ik.solve(flange, None)?.into_iter().map(|s| s.q).collect())
}

/// All in-limit solutions (rad) that put the TCP of `tool` (its pose in the flange frame) at
/// `tcp`: [`ik_flange`] of `tcp · tool⁻¹`.
pub fn ik_tcp(model: &Model, tcp: &Pose, tool: &Pose) -> Result<Vec<[f64; 6]>, IkError> {
    ik_flange(model, &flange_from_tcp(tcp, tool))
}

/// The in-limit solution nearest a seed joint vector. See [`Ik::nearest`].
pub fn ik_nearest(model: &Model, flange: &Pose, hint: &[f64; 6]) -> Result<[f64; 6], IkError> {
    Ok(Ik::from_model(model)?.nearest(flange, hint)?.q)
}

/// The solution the controller would choose for a flange pose and confdata (nearest quadrants,
/// no singularity check). See [`Ik::solve_conf`].
pub fn ik_confdata(model: &Model, flange: &Pose, conf: &ConfData) -> Result<[f64; 6], IkError> {
    Ok(Ik::from_model(model)?
        .solve_conf(flange, conf, &ConfOptions::default())?
        .q)
}

/// confdata of a joint vector (rad) of `model`. See [`Ik::confdata`].
pub fn confdata(model: &Model, q: &[f64; 6]) -> Result<ConfData, IkError> {
    Ik::from_model(model)?.confdata(q)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robots;
    use rand::rngs::StdRng;
    use rand::{RngExt, SeedableRng};

    const DEG: f64 = PI / 180.0;

    fn pose_err(a: &Pose, b: &Pose) -> (f64, f64) {
        // Rotation angle from the chord: |Ra − Rb|_F = 2√2 sin(angle/2), exact near 0.
        let rot = 2.0 * ((a.r - b.r).norm() / (2.0 * 2f64.sqrt())).min(1.0).asin();
        ((a.t - b.t).norm(), rot)
    }

    fn random_q(rng: &mut StdRng, ik: &Ik) -> [f64; 6] {
        std::array::from_fn(|j| {
            let (lo, hi) = ik.limits[j];
            lo + (hi - lo) * rng.random::<f64>()
        })
    }

    fn same_angle(a: f64, b: f64, tol: f64) -> bool {
        wrap(a - b).abs() < tol
    }

    /// `fits_with` with the joints' own confdata answers as `fits`, on random joints against
    /// their own confdata, a neighbouring quadrant and another arm solution.
    #[test]
    fn fits_with_the_known_confdata_equals_fits() {
        let ik = Ik::from_model(&robots::irb140()).unwrap();
        let mut rng = StdRng::seed_from_u64(23);
        let (mut fit, mut not) = (0, 0);
        for _ in 0..5000 {
            let mut q = random_q(&mut rng, &ik);
            // Half of them on a quadrant border of axis 4 or 6.
            if rng.random_range(0..2) == 0 {
                let j = if rng.random_range(0..2) == 0 { 3 } else { 5 };
                q[j] = f64::from(rng.random_range(-2..2)) * FRAC_PI_2
                    + rng.random_range(-1e-12..1e-12);
            }
            let own = ik.confdata(&q).unwrap();
            for conf in [
                own,
                ConfData {
                    cf4: own.cf4 + 1,
                    ..own
                },
                ConfData {
                    cf6: own.cf6 - 1,
                    ..own
                },
                ConfData {
                    cfx: (own.cfx + 1) % 8,
                    ..own
                },
            ] {
                let a = ik.fits(&q, &conf);
                assert_eq!(Ik::fits_with(&q, &own, &conf), a, "q {q:?} conf {conf:?}");
                if a { fit += 1 } else { not += 1 }
            }
        }
        assert!(fit > 5000 && not > 5000, "{fit} fit, {not} not");
    }

    /// The short cuts of `wrap` and `candidate_turns` give the values of the general forms,
    /// bit for bit: angles in range, at and next to ±π, signed zeros, several turns out; joint
    /// values inside, at and next to the IRB 140's limits (ranges below, at and above two
    /// turns).
    #[test]
    fn wrap_and_candidate_short_cuts_equal_the_general_forms() {
        let mut rng = StdRng::seed_from_u64(8);
        let mut angles = vec![0.0, -0.0, PI, -PI, TAU, -TAU, 1e-300, -1e-300];
        for x in [PI, -PI, TAU, -TAU, 3.0 * PI, -3.0 * PI] {
            let (mut up, mut down) = (x, x);
            for _ in 0..4 {
                (up, down) = (up.next_up(), down.next_down());
                angles.extend([up, down]);
            }
        }
        for _ in 0..100_000 {
            angles.push(rng.random_range(-PI..PI));
            angles.push(rng.random_range(-30.0..30.0));
        }
        for &a in &angles {
            assert_eq!(wrap(a).to_bits(), wrap_by_floor(a).to_bits(), "wrap {a:e}");
        }
        let ik = Ik::from_model(&robots::irb140()).unwrap();
        let mut single = 0;
        for &(lo, hi) in ik
            .limits
            .iter()
            .chain(&[(-PI, PI), (-0.5, 0.5), (-40.0, 40.0)])
        {
            let mut values: Vec<f64> = angles.iter().map(|&a| wrap(a)).collect();
            for x in [lo, hi, lo + TAU, hi - TAU, lo - TAU, hi + TAU] {
                let (mut up, mut down) = (x, x);
                for _ in 0..4 {
                    (up, down) = (up.next_up(), down.next_down());
                    values.extend([up, down, up - LIMIT_MARGIN_RAD, down + LIMIT_MARGIN_RAD]);
                }
            }
            for v in values {
                let target = rng.random_range(-10.0..10.0);
                let a = (lo - LIMIT_MARGIN_RAD - v) / TAU;
                let b = (hi + LIMIT_MARGIN_RAD - v) / TAU;
                let fast = candidate_turns((lo, hi), v, target);
                let general = candidate_turns_by_rounding(a, b, v, target);
                let list = |(from, n): (f64, usize)| -> Vec<u64> {
                    (0..n)
                        .map(|i| (v + TAU * (from + i as f64)).to_bits())
                        .collect()
                };
                assert_eq!(list(fast), list(general), "v {v:e} in {lo}..{hi}");
                if fast == (0.0, 1) {
                    single += 1;
                }
            }
        }
        assert!(single > 100_000, "{single} single values");
    }

    /// `lateral_angle` is `atan2`, bit for bit, also at signed zeros on both sides.
    #[test]
    fn lateral_angle_equals_atan2() {
        let mut rng = StdRng::seed_from_u64(6);
        let mut pairs = Vec::new();
        for dl in [0.0, -0.0, 1e-300, -1e-300, 12.5, -3.0] {
            for rho in [
                0.0,
                -0.0,
                1e-300,
                -1e-300,
                1.0,
                -1.0,
                400.0,
                -400.0,
                f64::INFINITY,
            ] {
                pairs.push((dl, rho));
            }
        }
        for _ in 0..10_000 {
            pairs.push((0.0, rng.random_range(-1000.0..1000.0)));
        }
        for (dl, rho) in pairs {
            assert_eq!(
                lateral_angle(dl, rho).to_bits(),
                dl.atan2(rho).to_bits(),
                "{dl:e} {rho:e}"
            );
        }
        // The IRB 140's offset is exactly +0: its front solutions take the shortcut.
        let ik = Ik::from_model(&robots::irb140()).unwrap();
        assert_eq!(ik.lateral.to_bits(), 0);
    }

    /// The one-branch path of the loop ([`Ik::raw_branch`]) gives, bit for bit, the numbers
    /// and the errors that the eight-branch path gives for that branch, also unreachable poses
    /// and the wrist/shoulder singular splits.
    #[test]
    fn one_branch_equals_that_branch_of_all_eight() {
        let model = robots::irb140();
        let ik = Ik::from_model(&model).expect("shape");
        let mut rng = StdRng::seed_from_u64(11);
        let mut poses: Vec<(Pose, [f64; 6])> = (0..300)
            .map(|_| {
                let q = random_q(&mut rng, &ik);
                let hint = random_q(&mut rng, &ik);
                (ik.fk_flange(&q), hint)
            })
            .collect();
        // Wrist straight (q5 = 0), wrist centre on axis 1, and out of reach.
        poses.push((ik.fk_flange(&[0.1, 0.2, 0.1, 0.3, 0.0, -0.2]), [0.5; 6]));
        let mut far = ik.fk_flange(&[0.0; 6]);
        far.t.x += 5000.0;
        poses.push((far, [0.0; 6]));
        let mut checked = 0;
        for (f, hint) in &poses {
            let all = ik.raw_branches(f, hint).expect("valid pose");
            for (b, expected) in all.iter().enumerate() {
                let one = ik.raw_branch(f, hint, b).expect("valid pose");
                match (expected, &one) {
                    (Ok(a), Ok(o)) => {
                        let bits = |q: &[f64; 6]| q.map(f64::to_bits);
                        assert_eq!(bits(&a.q), bits(&o.q), "branch {b}");
                        assert_eq!(a.sing.wrist_sin_q5.to_bits(), o.sing.wrist_sin_q5.to_bits());
                        checked += 1;
                    }
                    (Err(a), Err(o)) => assert_eq!(a.to_string(), o.to_string()),
                    _ => panic!("branch {b}: {} vs {}", expected.is_ok(), one.is_ok()),
                }
            }
        }
        assert!(checked > 1500, "{checked} arm solutions compared");
    }

    /// ABB IRB 120 from its data sheet (SPEC §2.2), flange only.
    fn irb120() -> Model {
        crate::robots::irb120()
    }

    /// FK → IK → FK on every reachable arm solution, and confdata → the original joints.
    fn round_trips(model: &Model, n: usize, seed: u64) {
        let ik = Ik::from_model(model).expect("shape");
        let mut rng = StdRng::seed_from_u64(seed);
        let (mut worst_t, mut worst_r, mut worst_q) = (0.0f64, 0.0f64, 0.0f64);
        let mut branches = 0;
        for _ in 0..n {
            let q = random_q(&mut rng, &ik);
            let f = model.flange_pose(&model.nominal, &q);
            let f2 = ik.fk_flange(&q);
            let (dt, dr) = pose_err(&f, &f2);
            assert!(dt < 1e-9 && dr < 1e-12, "fk_flange differs: {dt} {dr}");
            let raws = ik.raw_branches(&f, &[0.0; 6]).expect("valid pose");
            let mut found = false;
            for raw in raws.iter().flatten() {
                branches += 1;
                let back = model.flange_pose(&model.nominal, &raw.q);
                let (dt, dr) = pose_err(&f, &back);
                worst_t = worst_t.max(dt);
                worst_r = worst_r.max(dr);
                assert!(raw.q.iter().all(|v| v.is_finite()));
                found |= (0..6).all(|j| same_angle(raw.q[j], q[j], 1e-8));
            }
            assert!(found, "original joints {q:?} not among the arm solutions");
            // The controller's choice for the original confdata is the original joint vector.
            let conf = ik.confdata(&q).expect("finite");
            let opts = ConfOptions {
                exact_quadrants: true,
                ..ConfOptions::default()
            };
            let sol = ik
                .solve_conf(&f, &conf, &opts)
                .expect("own confdata solvable");
            assert_eq!(sol.branch, conf.cfx);
            assert_eq!(ik.confdata(&sol.q).expect("finite"), conf);
            for (a, b) in sol.q.iter().zip(&q) {
                worst_q = worst_q.max((a - b).abs());
            }
            // All in-limit solutions round-trip and contain the chosen one.
            let all = ik.solve(&f, None).expect("reachable");
            assert!(all.iter().any(|s| s.branch == conf.cfx));
            for s in &all {
                assert!(model.within_limits(&s.q, LIMIT_MARGIN_RAD));
            }
        }
        eprintln!(
            "{}: {n} poses, {branches} arm solutions: worst {worst_t:.1e} mm, {worst_r:.1e} rad, confdata joints {worst_q:.1e} rad",
            model.name
        );
        assert!(branches >= n, "too few branches");
        assert!(worst_t < 1e-9, "position round trip {worst_t} mm");
        assert!(worst_r < 1e-12, "rotation round trip {worst_r} rad");
        assert!(worst_q < 1e-8, "confdata joint round trip {worst_q} rad");
    }

    #[test]
    fn irb140_round_trips_all_branches() {
        round_trips(&robots::irb140(), 5000, 140);
    }

    #[test]
    fn irb140_thesis_preset_round_trips() {
        round_trips(&robots::irb140_thesis(), 1000, 1400);
    }

    #[test]
    fn irb120_with_link3_offset_round_trips() {
        let m = irb120();
        // ABB's IRB 120 calibration pose: flange at (374, 0, 630).
        let f = m.flange_pose(&m.nominal, &[0.0; 6]);
        assert!((f.t - Vector3::new(374.0, 0.0, 630.0)).norm() < 1e-9);
        let ik = Ik::from_model(&m).expect("IRB 120 shape");
        assert_eq!(ik.confdata(&[0.0; 6]).expect("finite"), ConfData::default());
        round_trips(&m, 2000, 120);
    }

    #[test]
    fn base_transform_and_lateral_offset_are_supported() {
        let mut m = robots::irb140();
        for (name, v) in [
            ("px_b", 100.0),
            ("py_b", -50.0),
            ("pz_b", 20.0),
            ("gamma_b", 0.3),
            ("beta_b", 0.01),
            ("alpha_b", -0.02),
            ("pz3", 15.0),
            ("theta1", 0.05),
        ] {
            let i = m.param_index(name).expect("param");
            m.nominal[i] = v;
        }
        let ik = Ik::from_model(&m).expect("shape");
        assert!((ik.lateral - 15.0).abs() < 1e-12);
        let mut rng = StdRng::seed_from_u64(7);
        for _ in 0..500 {
            let q = random_q(&mut rng, &ik);
            let f = m.flange_pose(&m.nominal, &q);
            let raws = ik.raw_branches(&f, &[0.0; 6]).expect("valid");
            let mut found = false;
            for raw in raws.iter().flatten() {
                let (dt, dr) = pose_err(&f, &m.flange_pose(&m.nominal, &raw.q));
                assert!(dt < 1e-9 && dr < 1e-12, "{dt} {dr}");
                found |= (0..6).all(|j| same_angle(raw.q[j], q[j], 1e-8));
            }
            assert!(found);
        }
    }

    #[test]
    fn other_shapes_are_rejected() {
        for (name, v) in [("px5", 10.0), ("pz5", 1.0), ("px4", 2.0), ("alpha2", 0.01)] {
            let mut m = robots::irb140();
            let i = m.param_index(name).expect("param");
            m.nominal[i] = v;
            match Ik::from_model(&m) {
                Err(IkError::ModelShape { reason, .. }) => assert!(!reason.is_empty()),
                other => panic!("{name}: expected ModelShape, got {other:?}"),
            }
        }
        let m = robots::irb140();
        assert!(matches!(
            Ik::from_params(&m, &m.nominal[..5]),
            Err(IkError::ModelShape { .. })
        ));
    }

    #[test]
    fn confdata_of_hand_checked_poses() {
        let m = robots::irb140();
        let ik = Ik::from_model(&m).expect("shape");
        let c = |q: [f64; 6]| ik.confdata(&q.map(|d| d * DEG)).expect("finite");
        // ABB calibration pose.
        assert_eq!(c([0.0; 6]), ConfData::new(0, 0, 0, 0));
        // Quadrants floor(q/90°), negative allowed; q5 < 0 sets bit 1.
        assert_eq!(
            c([100.0, 0.0, 0.0, -10.0, -30.0, 370.0]),
            ConfData::new(1, -1, 4, 1)
        );
        assert_eq!(c([-90.0, 0.0, 0.0, 90.0, 0.0, -400.0]).cf1, -1);
        assert_eq!(c([-90.0, 0.0, 0.0, 90.0, 0.0, -400.0]).cf4, 1);
        assert_eq!(c([-90.0, 0.0, 0.0, 90.0, 0.0, -400.0]).cf6, -5);
        // Forearm folded past straight-up (q3 < −90°): wrist centre behind the lower arm.
        assert_eq!(c([0.0, 30.0, -120.0, 0.0, 40.0, 0.0]).cfx, 2);
        assert_eq!(c([0.0, 30.0, -60.0, 0.0, 40.0, 0.0]).cfx, 0);
        // Lower arm horizontal backwards, forearm up: wrist centre at x = −290 (behind axis 1),
        // in front of the lower arm.
        let q = [0.0, -90.0, 0.0, 0.0, 0.0, 0.0].map(|d: f64| d * DEG);
        let wc = m.flange_pose(&m.nominal, &q);
        // Wrist centre (−290, 0, 732); the flange 65 mm further up the forearm.
        assert!((wc.t - Vector3::new(-290.0, 0.0, 732.0 + 65.0)).norm() < 1e-9);
        assert_eq!(ik.confdata(&q).expect("finite").cfx, 4);
        assert_eq!(c([0.0, -90.0, 0.0, 0.0, -20.0, 0.0]).cfx, 5);
        assert_eq!(c([0.0, -80.0, -150.0, 0.0, -20.0, 0.0]).cfx, 7);
        assert!(matches!(
            ik.confdata(&[f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]),
            Err(IkError::InvalidJoints { .. })
        ));
    }

    #[test]
    fn calibration_pose_solutions() {
        let m = robots::irb140();
        let ik = Ik::from_model(&m).expect("shape");
        let f = m.flange_pose(&m.nominal, &[0.0; 6]);
        let sol = ik
            .solve_conf(&f, &ConfData::default(), &ConfOptions::default())
            .expect("solvable");
        assert!(sol.q.iter().all(|v| v.abs() < 1e-12), "{:?}", sol.q);
        // q5 = 0 exactly: the wrist is singular, q4 stays at 0 and both wrist branches coincide.
        assert!(sol.singularity.wrist_split);
        let flip = ik
            .solve_conf(&f, &ConfData::new(0, 0, 0, 1), &ConfOptions::default())
            .expect("solvable");
        assert!(flip.q.iter().all(|v| v.abs() < 1e-12));
        let strict = ConfOptions {
            min_abs_q5_rad: 0.1 * DEG,
            ..ConfOptions::default()
        };
        assert!(matches!(
            ik.solve_conf(&f, &ConfData::default(), &strict),
            Err(IkError::WristSingular { .. })
        ));
    }

    #[test]
    fn wrist_singularity_is_handled() {
        let m = robots::irb140();
        let ik = Ik::from_model(&m).expect("shape");
        for q5 in [1e-7, -1e-7, 1e-12, 0.0, -1e-15] {
            let q = [0.2, 0.3, -0.4, 0.7, q5, -0.5];
            let f = m.flange_pose(&m.nominal, &q);
            let all = ik.solve(&f, None).expect("reachable");
            assert!(!all.is_empty());
            for s in &all {
                assert!(s.q.iter().all(|v| v.is_finite()));
                let (dt, dr) = pose_err(&f, &m.flange_pose(&m.nominal, &s.q));
                assert!(dt < 1e-8 && dr < 1e-10, "q5 {q5}: {dt} {dr}");
            }
            let same_arm = all.iter().filter(|s| s.branch & 6 == 0);
            for s in same_arm {
                assert!(s.singularity.is_near(&SingularityThresholds::default()));
            }
            // With the original joints as hint the split reproduces q4 (and so q6).
            let near = ik.nearest(&f, &q).expect("reachable");
            let (dt, dr) = pose_err(&f, &m.flange_pose(&m.nominal, &near.q));
            assert!(dt < 1e-8 && dr < 1e-10);
            assert!((near.q[3] - q[3]).abs() < 1e-6, "{:?}", near.q);
            assert!((near.q[5] - q[5]).abs() < 1e-6, "{:?}", near.q);
        }
        // Exactly singular without hint: q4 = 0, the sum in q6.
        let q = [0.2, 0.3, -0.4, 0.7, 0.0, -0.5];
        let f = m.flange_pose(&m.nominal, &q);
        let s = ik.solve(&f, None).expect("reachable");
        assert!(s[0].singularity.wrist_split);
        assert!(s[0].q[3].abs() < 1e-15 && (s[0].q[5] - 0.2).abs() < 1e-9);
        // In a cf4 quadrant that excludes 0, q4 goes to the quadrant border nearest 0.
        let conf = ConfData::new(0, 1, -1, 0);
        let s = ik
            .solve_conf(&f, &conf, &ConfOptions::default())
            .expect("ok");
        assert!((s.q[3] - FRAC_PI_2).abs() < 1e-12 && (s.q[5] - (0.2 - FRAC_PI_2)).abs() < 1e-9);
    }

    #[test]
    fn shoulder_singularity_is_handled() {
        let m = robots::irb140();
        let ik = Ik::from_model(&m).expect("shape");
        let r = Pose::from_xyz_zyx(Vector3::zeros(), 0.3, 0.4, -0.2).r;
        for x in [0.0, 1e-12, 1e-10, 1e-6, 1e-3] {
            let wc = Vector3::new(x, -x, 600.0);
            let f = Pose {
                r,
                t: wc + r * Vector3::new(0.0, 0.0, 65.0),
            };
            let all = ik.solve(&f, None).expect("reachable");
            assert!(!all.is_empty());
            for s in &all {
                assert!(s.q.iter().all(|v| v.is_finite()));
                let (dt, dr) = pose_err(&f, &m.flange_pose(&m.nominal, &s.q));
                assert!(dt < 1e-8 && dr < 1e-12, "x {x}: {dt} {dr}");
                assert!(s.singularity.shoulder_mm < 1e-2);
            }
            if x < SHOULDER_FREE_EPS_MM {
                assert!(all[0].singularity.shoulder_free);
                assert!(all[0].q[0].abs() < 1e-15);
                let hint = [0.5, 0.0, 0.0, 0.0, 0.0, 0.0];
                let s = ik.nearest(&f, &hint).expect("reachable");
                assert!((s.q[0] - 0.5).abs() < 1e-15);
                let (dt, dr) = pose_err(&f, &m.flange_pose(&m.nominal, &s.q));
                assert!(dt < 1e-8 && dr < 1e-12);
            }
        }
    }

    #[test]
    fn stretched_elbow_and_reach() {
        let m = robots::irb140();
        let ik = Ik::from_model(&m).expect("shape");
        // q3 = −90°: forearm in line with the lower arm.
        let q = [0.3, 0.2, -FRAC_PI_2, 0.4, 0.5, 0.6];
        let f = m.flange_pose(&m.nominal, &q);
        let all = ik.solve(&f, None).expect("reachable");
        assert!(all.iter().any(|s| s.branch == 0) && all.iter().any(|s| s.branch == 2));
        for s in &all {
            let (dt, dr) = pose_err(&f, &m.flange_pose(&m.nominal, &s.q));
            assert!(dt < 1e-8 && dr < 1e-12, "{dt} {dr}");
            assert!(s.q.iter().all(|v| v.is_finite()));
        }
        let e0 = all.iter().find(|s| s.branch == 0).expect("branch 0");
        let e2 = all.iter().find(|s| s.branch == 2).expect("branch 2");
        assert!((e0.q[2] - e2.q[2]).abs() < 1e-6);
        assert!(e0.singularity.elbow_sin < 1e-6);
        // Pushed along the arm: 1e-10 mm beyond is clamped, 1 mm beyond is unreachable.
        let dir = {
            let j2 = Vector3::new(70.0 * q[0].cos(), 70.0 * q[0].sin(), 352.0);
            let wc = f.t - f.r * Vector3::new(0.0, 0.0, 65.0);
            (wc - j2).normalize()
        };
        let shifted = |d: f64| Pose {
            r: f.r,
            t: f.t + dir * d,
        };
        let near = ik.solve(&shifted(1e-10), None).expect("clamped");
        assert!(near.iter().all(|s| s.q.iter().all(|v| v.is_finite())));
        match ik.solve(&shifted(1.0), None) {
            Err(IkError::Unreachable {
                distance_mm,
                max_reach_mm,
                ..
            }) => {
                assert!((distance_mm - max_reach_mm - 1.0).abs() < 1e-6);
                assert!((max_reach_mm - 740.0).abs() < 1e-9);
            }
            other => panic!("expected Unreachable, got {other:?}"),
        }
        let msg = ik.solve(&shifted(1.0), None).unwrap_err().to_string();
        assert!(msg.contains("unreachable"), "{msg}");
    }

    #[test]
    fn joints_at_their_limits() {
        let m = robots::irb140();
        let ik = Ik::from_model(&m).expect("shape");
        let lim = ik.limits;
        let cases = [
            [lim[0].1, lim[1].1, -0.5, lim[3].1, lim[4].1, lim[5].0],
            [lim[0].0, lim[1].0, lim[2].0, lim[3].0, lim[4].0, lim[5].1],
            [0.1, 0.2, lim[2].1, 3.0, -1.0, 6.5],
        ];
        for q in cases {
            let f = m.flange_pose(&m.nominal, &q);
            let conf = ik.confdata(&q).expect("finite");
            let opts = ConfOptions {
                exact_quadrants: true,
                ..ConfOptions::default()
            };
            match ik.solve_conf(&f, &conf, &opts) {
                Ok(s) => {
                    let (dt, dr) = pose_err(&f, &m.flange_pose(&m.nominal, &s.q));
                    assert!(dt < 1e-9 && dr < 1e-12);
                    for j in 0..6 {
                        assert!(same_angle(s.q[j], q[j], 1e-8), "{:?} vs {q:?}", s.q);
                    }
                    assert!(m.within_limits(&s.q, LIMIT_MARGIN_RAD));
                }
                Err(e) => panic!("{q:?}: {e}"),
            }
        }
        // Beyond the limit of axis 2 by 1°: that solution disappears.
        let q = [0.0, lim[1].1 + DEG, -0.3, 0.0, 0.5, 0.0];
        let f = m.flange_pose(&m.nominal, &q);
        let conf = ik.confdata(&q).expect("finite");
        match ik.solve_conf(&f, &conf, &ConfOptions::default()) {
            Err(IkError::NoSolutionForConfiguration { reason, .. }) => {
                assert!(reason.contains("joint 2"), "{reason}")
            }
            Err(IkError::OutsideLimits { joint: 2, .. }) => {}
            other => panic!("expected a limit error, got {other:?}"),
        }
    }

    #[test]
    fn quadrants_pick_equivalent_wrist_values() {
        let m = robots::irb140();
        let ik = Ik::from_model(&m).expect("shape");
        let q = [0.2, 0.3, -0.4, 170.0 * DEG, 0.5, 10.0 * DEG];
        let f = m.flange_pose(&m.nominal, &q);
        let base = ik.confdata(&q).expect("finite");
        for (cf4, cf6, q4, q6) in [
            (1, 0, 170.0, 10.0),
            (-3, 0, -190.0, 10.0),
            (1, 4, 170.0, 370.0),
            (1, -4, 170.0, -350.0),
        ] {
            let conf = ConfData { cf4, cf6, ..base };
            let opts = ConfOptions {
                exact_quadrants: true,
                ..ConfOptions::default()
            };
            let s = ik.solve_conf(&f, &conf, &opts).expect("in quadrant");
            assert!((s.q[3] - q4 * DEG).abs() < 1e-9 && (s.q[5] - q6 * DEG).abs() < 1e-9);
        }
        // cf6 = 2 is unreachable for this q6 (10° + k·360°): nearest quadrant or strict error.
        let conf = ConfData { cf6: 2, ..base };
        let loose = ik
            .solve_conf(&f, &conf, &ConfOptions::default())
            .expect("nearest");
        assert!((loose.q[5] - 10.0 * DEG).abs() < 1e-9 || (loose.q[5] - 370.0 * DEG).abs() < 1e-9);
        let strict = ConfOptions {
            exact_quadrants: true,
            ..ConfOptions::default()
        };
        assert!(matches!(
            ik.solve_conf(&f, &conf, &strict),
            Err(IkError::QuadrantMismatch {
                joint: 6,
                requested: 2,
                ..
            })
        ));
        // A very wide axis-6 range (±100 turns): the programmed quadrant is still found.
        let mut wide = robots::irb140();
        wide.joint_limits_rad[5] = (-200.0 * PI, 200.0 * PI);
        let wide_ik = Ik::from_model(&wide).expect("shape");
        let conf = ConfData { cf6: 320, ..base }; // q6 = 10° + 80 turns
        let s = wide_ik.solve_conf(&f, &conf, &strict).expect("in quadrant");
        assert!((s.q[5] - (10.0 + 80.0 * 360.0) * DEG).abs() < 1e-9);
        assert_eq!(wide_ik.equivalents(&q).expect("finite").len(), 2 * 17);
        let eq = ik.equivalents(&q).expect("finite");
        // q4: 170, −190; q6: 10, −350, 370.
        assert_eq!(eq.len(), 6);
        assert!(matches!(
            ik.solve_conf(&f, &ConfData { cfx: 8, ..base }, &strict),
            Err(IkError::InvalidConfData { cfx: 8 })
        ));
    }

    #[test]
    fn bad_input_is_an_error_not_a_nan() {
        let m = robots::irb140();
        let ik = Ik::from_model(&m).expect("shape");
        let mut f = m.flange_pose(&m.nominal, &[0.1; 6]);
        f.t.x = f64::NAN;
        assert!(matches!(
            ik.solve(&f, None),
            Err(IkError::InvalidPose { .. })
        ));
        let mut g = m.flange_pose(&m.nominal, &[0.1; 6]);
        g.r[(0, 0)] += 0.1;
        assert!(matches!(
            ik.solve(&g, None),
            Err(IkError::InvalidPose { .. })
        ));
        let h = m.flange_pose(&m.nominal, &[0.1; 6]);
        assert!(matches!(
            ik.nearest(&h, &[f64::INFINITY; 6]),
            Err(IkError::InvalidJoints { .. })
        ));
        let far = Pose {
            r: h.r,
            t: Vector3::new(5000.0, 0.0, 0.0),
        };
        assert!(matches!(
            ik.solve(&far, None),
            Err(IkError::Unreachable { .. })
        ));
        assert!(matches!(
            ik.solve_conf(&far, &ConfData::default(), &ConfOptions::default()),
            Err(IkError::Unreachable { .. })
        ));
    }
}
