//! Pose Redefinition: compensated targets that make the real (calibrated) robot land on the
//! intended pose (SPEC §6, thesis Eq. 2.71).
//!
//! The controller plans with the nominal model. For a desired TCP pose `P_d` the iteration is
//!
//! ```text
//! P_c0 = P_d;  q_k = IK_nominal(P_ck · tool⁻¹, same configuration);
//! E_k = P_d⁻¹ · FK_calibrated(q_k) · tool;  P_c(k+1) = P_ck · E_k⁻¹
//! ```
//!
//! until `E_k` is below the tolerance (default 0.001 mm and 1e-5 rad). The first IK uses the
//! target's confdata as the controller does; later ones stay on the same branch (nearest
//! solution). Convergence is linear with a ratio of about 1e-2 per iteration.
//!
//! **Frames.** By default the program's coordinates are taken in the robot base frame *as
//! calibrated*: the identified world → base transform registers the measuring device and is not
//! applied to targets ([`ProgramFrame::Base`]); [`ProgramFrame::World`] applies it (the thesis
//! setting, where the world is the cell frame). The calibrated flange is link 6's rotation with
//! the *nominal* flange offset: the link-6 translations describe the measuring tool.
//!
//! **Gauge.** Some parameters are redundant in pairs, and which member the analysis removed
//! depends on rounding. [`canonical_parameters`] first folds theta1 / pz1 offsets into the
//! world → base transform (Rz and Tz about the joint-1 axis commute) and, for position data of
//! one reflector, a theta6 offset into the reflector's lateral offset, so the compensation does
//! not depend on that choice.

pub mod job;
pub mod program;
pub mod uncertainty;

use crate::calibration::{CalibrationError, base_params, base_pose};
use crate::compliance::{CalibratedCompliance, Payload};
use crate::ik::{ConfData, ConfOptions, Ik, IkError, IkSolution, Singularity};
use crate::kinematics::{
    CompileEnd, CompiledChain, JointAngleTrig, Model, OpKind, Pose, UNKNOWN_JOINT_TRIG,
};
use nalgebra::Vector3;
use serde::Serialize;

/// In which frame the program's coordinates are given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ProgramFrame {
    /// The robot base frame as calibrated (default).
    Base,
    /// The calibration's world (measuring device / cell) frame.
    World,
}

/// Largest joint change (rad) a compensation may make: corrections are mrad; more means the
/// target is next to a singularity (5.7°).
pub const MAX_JOINT_CORRECTION_RAD: f64 = 0.1;

/// Settings of the iteration.
#[derive(Debug, Clone, Copy)]
pub struct CompensationOptions {
    /// Position tolerance of the residual against the calibrated model, mm.
    pub tol_mm: f64,
    /// Orientation tolerance of the residual, rad.
    pub tol_rad: f64,
    /// Maximum number of corrections.
    pub max_iterations: usize,
}

impl Default for CompensationOptions {
    fn default() -> Self {
        CompensationOptions {
            tol_mm: 1e-3,
            tol_rad: 1e-5,
            max_iterations: 20,
        }
    }
}

/// Which point of the robot the target describes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ToolSpec {
    /// A program tool: the TCP frame in the flange (tool0) frame (tooldata `tframe`).
    Flange(Pose),
    /// The calibration's measured point: the end of the chain, with the identified reflector
    /// offset (for checks against the measurements; IK uses the nominal measuring tool).
    MeasuredPoint,
}

/// Errors building a compensator.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CompensationError {
    /// The calibration's model has no usable base link.
    #[error(transparent)]
    Calibration(#[from] CalibrationError),
    /// The nominal inverse kinematics does not support the model.
    #[error(transparent)]
    Ik(#[from] IkError),
    /// Wrong parameter count.
    #[error("the calibration has {got} parameter values but model '{model}' has {expected}")]
    ParameterCount {
        /// Model name.
        model: String,
        /// Expected count.
        expected: usize,
        /// Given count.
        got: usize,
    },
}

/// Why one target cannot be compensated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TargetFailure {
    /// The nominal IK of the (compensated) target failed.
    #[error("{0}")]
    Ik(IkError),
    /// The iteration did not reach the tolerance.
    #[error(
        "did not converge in {iterations} iterations (residual {residual_mm:.2e} mm, {residual_rad:.2e} rad): raise --max-iterations or loosen --tol-mm/--tol-rad"
    )]
    NotConverged {
        /// Corrections applied.
        iterations: usize,
        /// Last position residual, mm.
        residual_mm: f64,
        /// Last orientation residual, rad.
        residual_rad: f64,
    },
    /// The compensated target needs another arm solution than the programmed one.
    #[error(
        "the compensation moves joint {joint} by {delta_deg:.2}° from the programmed solution: the target is next to a singularity ({near})"
    )]
    JointJump {
        /// Joint number 1–6.
        joint: usize,
        /// Change of that joint, degrees.
        delta_deg: f64,
        /// Distances from the singular configurations, in words.
        near: String,
    },
}

/// A pose error `E = P_d⁻¹ · P_real`, split into position (mm) and rotation (rad).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PoseError {
    /// Position error in the desired TCP frame, mm.
    pub dx_mm: [f64; 3],
    /// Rotation vector of the orientation error, rad.
    pub rot_rad: [f64; 3],
    /// |position error|, mm.
    pub position_mm: f64,
    /// Rotation angle, rad.
    pub angle_rad: f64,
}

impl PoseError {
    /// The error of `real` relative to `desired`.
    pub fn between(desired: &Pose, real: &Pose) -> PoseError {
        PoseError::of(&desired.inverse().compose(real))
    }

    /// The error given as the pose `e = P_d⁻¹ · P_real`.
    pub fn of(e: &Pose) -> PoseError {
        let rv = e.rotation_vector();
        PoseError {
            dx_mm: [e.t.x, e.t.y, e.t.z],
            rot_rad: [rv.x, rv.y, rv.z],
            position_mm: e.t.norm(),
            angle_rad: rv.norm(),
        }
    }
}

/// A compensated target.
#[derive(Debug, Clone, PartialEq)]
pub struct Compensated {
    /// The compensated TCP pose to program (same frame as the desired one).
    pub pose: Pose,
    /// Joint values the controller will use for it, rad.
    pub joints: [f64; 6],
    /// confdata of those joints (may differ from the programmed one in a quadrant).
    pub conf: ConfData,
    /// Predicted error of the uncompensated target on the real robot.
    pub before: PoseError,
    /// Residual of the compensated target against the calibrated model.
    pub after: PoseError,
    /// Corrections applied.
    pub iterations: usize,
    /// Residual norms after each IK (position mm, rotation rad), starting with the uncompensated.
    pub history: Vec<(f64, f64)>,
    /// Distances from the singular configurations at the final joints.
    pub singularity: Singularity,
    /// Smallest distance of a joint from its limit, rad.
    pub limit_margin_rad: f64,
    /// The joint rotations' angles with their sines and cosines in the last calibrated FK, at
    /// `joints` (unknown with joint compliance: that FK is at the deflected joints), for the
    /// uncertainty's Jacobian at the same joints ([`Compensated::joint_trig`]).
    joint_trig: JointAngleTrig,
}

impl Compensated {
    /// The sines and cosines the last calibrated FK of the iteration took at `joints`
    /// ([`crate::kinematics::PreparedChain::jacobian_with_trig`]); angles not evaluated there are
    /// NaN (with joint compliance, all).
    pub fn joint_trig(&self) -> &JointAngleTrig {
        &self.joint_trig
    }
}

/// The distances of a solution from the wrist, shoulder and elbow singularities, in words.
pub fn describe_singularity(s: &Singularity) -> String {
    format!(
        "wrist |q5| {:.3}°, wrist centre {:.2} mm from the axis-1 line, elbow {:.3}° from stretched",
        s.wrist_sin_q5.clamp(0.0, 1.0).asin().to_degrees(),
        s.shoulder_mm,
        s.elbow_sin.clamp(0.0, 1.0).asin().to_degrees()
    )
}

/// Brings calibrated parameters to the canonical gauge (see the module docs): theta1 and pz1 at
/// nominal with their offsets in the base transform; with a position-only tool link (no
/// rotations after its translations), theta6 at nominal with its offset turned into the
/// reflector's lateral offset. Models without the IRB-style link 1 (`Rz(θ1+q1) Tz(pz1) …`) keep
/// theta1/pz1 as they are.
pub fn canonical_parameters(model: &Model, params: &[f64]) -> Result<Vec<f64>, CalibrationError> {
    let mut p = params.to_vec();
    let nominal = &model.nominal;
    let b = base_params(model)?;
    if let Some(link1) = model.links.get(1) {
        let ops = &link1.ops;
        if ops.len() >= 2
            && ops[0].kind == OpKind::Rz
            && ops[0].joint == Some(0)
            && ops[1].kind == OpKind::Tz
        {
            let (ti, zi) = (ops[0].param, ops[1].param);
            let dtheta = p[ti] - nominal[ti];
            let dz = p[zi] - nominal[zi];
            let mut shift = Pose::identity();
            shift.apply(OpKind::Rz, dtheta);
            shift.apply(OpKind::Tz, dz);
            let base = base_pose(model, &p)?.compose(&shift);
            let (rz, ry, rx) = base.zyx_angles();
            for (k, v) in [base.t.x, base.t.y, base.t.z, rz, ry, rx]
                .into_iter()
                .enumerate()
            {
                p[b[k]] = v;
            }
            p[ti] = nominal[ti];
            p[zi] = nominal[zi];
        }
    }
    if let Some(link) = model.links.iter().find(|l| l.name == model.flange.link) {
        let joint_op = link.ops.iter().position(|o| o.joint.is_some());
        let rotations_after = joint_op
            .map(|j| link.ops[j + 1..].iter().any(|o| o.kind.is_rotation()))
            .unwrap_or(true);
        if let (Some(j), false, Ok(t)) = (joint_op, rotations_after, model.tcp_translation_params())
        {
            let ti = link.ops[j].param;
            let d = p[ti] - nominal[ti];
            let (s, c) = d.sin_cos();
            let (x, y) = (p[t[0]], p[t[1]]);
            p[t[0]] = c * x - s * y;
            p[t[1]] = s * x + c * y;
            p[ti] = nominal[ti];
        }
    }
    Ok(p)
}

/// Compensates targets for one calibrated robot.
#[derive(Debug, Clone)]
pub struct Compensator {
    model: Model,
    real: Vec<f64>,
    real_flange: CompiledChain,
    real_point: CompiledChain,
    ik: Ik,
    /// tool0 → measured point (mm), in tool0's orientation for position-only models.
    measuring_tool: Pose,
    /// End of the calibrated chain → the measured point's frame (a pure rotation).
    point_turn: Pose,
    opts: CompensationOptions,
    /// Joint compliance of the real robot ([`crate::compliance`]), when calibrated.
    compliance: Option<std::sync::Arc<CalibratedCompliance>>,
    /// The payload the real robot carries (the program tool's loaddata).
    payload: Payload,
}

impl Compensator {
    /// A compensator for `model` with calibrated `params` (as written in the calibration file).
    pub fn new(
        model: &Model,
        params: &[f64],
        frame: ProgramFrame,
        opts: CompensationOptions,
    ) -> Result<Compensator, CompensationError> {
        if params.len() != model.n_params() {
            return Err(CompensationError::ParameterCount {
                model: model.name.clone(),
                expected: model.n_params(),
                got: params.len(),
            });
        }
        let b = base_params(model)?;
        let mut real = canonical_parameters(model, params)?;
        let mut nominal = model.nominal.clone();
        for &i in &b {
            nominal[i] = 0.0;
            if frame == ProgramFrame::Base {
                real[i] = 0.0;
            }
        }
        let ik = Ik::from_params(model, &nominal)?;
        // tool0 → the measured point, read from the nominal chain at q = 0 (it is constant).
        // With full-pose data the chain ends in the measured frame; with position data its end
        // keeps the link-6 orientation, which on ABB robots is half a turn from tool0 (SPEC
        // §2.2): the measured point then takes tool0's orientation, and `point_turn` turns the
        // chain's end into it.
        let q0 = [0.0; 6];
        let tool0 = model.flange_pose(&model.nominal, &q0);
        let end = model.fk(&model.nominal, &q0);
        let in_tool0 = tool0.inverse().compose(&end);
        let (measuring_tool, point_turn) = if model.has_tool_orientation() {
            (in_tool0, Pose::identity())
        } else {
            (
                Pose {
                    r: nalgebra::Matrix3::identity(),
                    t: in_tool0.t,
                },
                Pose {
                    r: end.r.transpose() * tool0.r,
                    t: Vector3::zeros(),
                },
            )
        };
        Ok(Compensator {
            model: model.clone(),
            real_flange: model.compile(&real, CompileEnd::Flange),
            real_point: model.compile(&real, CompileEnd::Tcp),
            real,
            ik,
            measuring_tool,
            point_turn,
            opts,
            compliance: None,
            payload: Payload::NONE,
        })
    }

    /// The same compensator with the real robot's joint compliance: every real pose is taken at
    /// the deflected joints `q + Δq(q, payload)` ([`Compensator::for_payload`] sets the payload).
    pub fn with_compliance(mut self, compliance: CalibratedCompliance) -> Compensator {
        self.compliance = Some(std::sync::Arc::new(compliance));
        self
    }

    /// A copy carrying `payload` (mass, cog in tool0): the deflection of the real robot follows
    /// it. Without compliance the copy behaves exactly as `self`.
    pub fn for_payload(&self, payload: Payload) -> Compensator {
        let mut c = self.clone();
        c.payload = payload;
        c
    }

    /// The joint compliance, when the calibration has one.
    pub fn compliance(&self) -> Option<&CalibratedCompliance> {
        self.compliance.as_deref()
    }

    /// The payload the real robot is taken to carry.
    pub fn payload(&self) -> Payload {
        self.payload
    }

    /// The joints the real robot's chain takes at commanded joints `q` (deflected by gravity
    /// when the calibration has compliance).
    #[inline]
    fn real_joints(&self, q: &[f64; 6]) -> [f64; 6] {
        match &self.compliance {
            Some(c) => c.deflect(q, &self.payload),
            None => *q,
        }
    }

    /// How far gravity deflection moves the real TCP at commanded joints `q`, mm (0 without
    /// compliance): `|FK_real(q + Δq) · tool − FK_real(q) · tool|`.
    pub fn deflection_mm(&self, q: &[f64; 6], tool: &ToolSpec) -> f64 {
        if self.compliance.is_none() {
            return 0.0;
        }
        let rigid = match tool {
            ToolSpec::Flange(t) => self.real_flange.fk(q).compose(t),
            ToolSpec::MeasuredPoint => self.real_point.fk(q).compose(&self.point_turn),
        };
        (self.real_tcp(q, tool).t - rigid.t).norm()
    }

    /// The canonical calibrated parameters used as the real robot.
    pub fn real_parameters(&self) -> &[f64] {
        &self.real
    }

    /// The nominal inverse kinematics (the controller's).
    pub fn ik(&self) -> &Ik {
        &self.ik
    }

    /// The model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// Position (mm) and orientation (rad) tolerances of the iteration.
    pub fn tolerances(&self) -> (f64, f64) {
        (self.opts.tol_mm, self.opts.tol_rad)
    }

    fn ik_tool(&self, tool: &ToolSpec) -> Pose {
        match tool {
            ToolSpec::Flange(t) => *t,
            ToolSpec::MeasuredPoint => self.measuring_tool,
        }
    }

    /// Where the real robot's TCP is at commanded joints `q` (calibrated model; with joint
    /// compliance at the joints deflected by the payload).
    pub fn real_tcp(&self, q: &[f64; 6], tool: &ToolSpec) -> Pose {
        let q = &self.real_joints(q);
        match tool {
            ToolSpec::Flange(t) => self.real_flange.fk(q).compose(t),
            ToolSpec::MeasuredPoint => self.real_point.fk(q).compose(&self.point_turn),
        }
    }

    /// [`Compensator::real_tcp`] (the same pose, bit for bit), keeping the joint rotations'
    /// sines and cosines in `trig` when the chain is evaluated at `q` itself (no compliance;
    /// else `trig` is all unknown).
    fn real_tcp_trig(&self, q: &[f64; 6], tool: &ToolSpec, trig: &mut JointAngleTrig) -> Pose {
        if self.compliance.is_some() {
            *trig = UNKNOWN_JOINT_TRIG;
            return self.real_tcp(q, tool);
        }
        match tool {
            ToolSpec::Flange(t) => self.real_flange.fk_trig(q, trig).compose(t),
            ToolSpec::MeasuredPoint => self.real_point.fk_trig(q, trig).compose(&self.point_turn),
        }
    }

    /// Where the controller's nominal model puts the TCP at joints `q`.
    pub fn nominal_tcp(&self, q: &[f64; 6], tool: &ToolSpec) -> Pose {
        self.ik.fk_flange(q).compose(&self.ik_tool(tool))
    }

    /// The joints the controller reaches a programmed TCP pose with under ConfL\On / ConfJ\On:
    /// the arm solution cfx with axes 1, 4, 6 inside the cf1/cf4/cf6 quadrants exactly (no
    /// nearest-quadrant fallback); an error when the confdata does not fit the pose.
    pub fn controller_joints_exact(
        &self,
        tcp: &Pose,
        tool: &ToolSpec,
        conf: &ConfData,
    ) -> Result<IkSolution, IkError> {
        self.controller_joints_with(tcp, tool, conf, true)
    }

    /// The joints the controller chooses for a programmed TCP pose and confdata (axes 1, 4, 6
    /// in the programmed quadrants or, where none fits, the nearest).
    pub fn controller_joints(
        &self,
        tcp: &Pose,
        tool: &ToolSpec,
        conf: &ConfData,
    ) -> Result<IkSolution, IkError> {
        self.controller_joints_with(tcp, tool, conf, false)
    }

    fn controller_joints_with(
        &self,
        tcp: &Pose,
        tool: &ToolSpec,
        conf: &ConfData,
        exact_quadrants: bool,
    ) -> Result<IkSolution, IkError> {
        let flange = tcp.compose(&self.ik_tool(tool).inverse());
        let opts = ConfOptions {
            exact_quadrants,
            ..ConfOptions::default()
        };
        self.ik.solve_conf(&flange, conf, &opts)
    }

    /// Pose Redefinition of one target: `desired` is the intended TCP pose (program frame),
    /// `conf` the programmed confdata.
    pub fn compensate(
        &self,
        desired: &Pose,
        tool: &ToolSpec,
        conf: &ConfData,
    ) -> Result<Compensated, TargetFailure> {
        self.compensate_recording(desired, tool, conf, true)
    }

    /// [`Compensator::compensate`]; with `record` false `history` stays empty (a program's
    /// targets do not report it: one allocation less per target). Every other field is the
    /// same.
    pub(crate) fn compensate_recording(
        &self,
        desired: &Pose,
        tool: &ToolSpec,
        conf: &ConfData,
        record: bool,
    ) -> Result<Compensated, TargetFailure> {
        let tool_inv = self.ik_tool(tool).inverse();
        let first = self
            .ik
            .solve_conf(&desired.compose(&tool_inv), conf, &ConfOptions::default())
            .map_err(TargetFailure::Ik)?;
        let q_first = first.q;
        let mut sol = first;
        let mut x_c = *desired;
        let mut history = Vec::new();
        let mut before = None;
        let mut iterations = 0;
        let desired_inv = desired.inverse();
        let mut trig = UNKNOWN_JOINT_TRIG;
        loop {
            // E = P_d⁻¹ · FK_real(q): the residual, and the correction of the next step.
            let real_in_desired = desired_inv.compose(&self.real_tcp_trig(&sol.q, tool, &mut trig));
            let err = PoseError::of(&real_in_desired);
            if record {
                history.push((err.position_mm, err.angle_rad));
            }
            let before = *before.get_or_insert(err);
            if err.position_mm <= self.opts.tol_mm && err.angle_rad <= self.opts.tol_rad {
                let conf = self.ik.confdata(&sol.q).map_err(TargetFailure::Ik)?;
                return Ok(Compensated {
                    pose: x_c,
                    joints: sol.q,
                    conf,
                    before,
                    after: err,
                    iterations,
                    history,
                    singularity: sol.singularity,
                    limit_margin_rad: self.limit_margin(&sol.q),
                    joint_trig: trig,
                });
            }
            if iterations >= self.opts.max_iterations {
                return Err(TargetFailure::NotConverged {
                    iterations,
                    residual_mm: err.position_mm,
                    residual_rad: err.angle_rad,
                });
            }
            (x_c, sol) = self.step_by(tool, &x_c, &sol, &real_in_desired)?;
            iterations += 1;
            // Corrections are of the order of mrad; a large change of a joint means the target
            // sits at a singularity where the same configuration needs a very different pose.
            if let Some((j, d)) = sol
                .q
                .iter()
                .zip(&q_first)
                .map(|(a, b)| (a - b).abs())
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(&b.1))
                && d > MAX_JOINT_CORRECTION_RAD
            {
                return Err(TargetFailure::JointJump {
                    joint: j + 1,
                    delta_deg: d.to_degrees(),
                    near: describe_singularity(&sol.singularity),
                });
            }
        }
    }

    /// One correction: `P_c' = P_c · (P_d⁻¹ · FK_real(q))⁻¹` and the nominal IK of `P_c'`
    /// nearest the current joints.
    fn step(
        &self,
        desired: &Pose,
        tool: &ToolSpec,
        x_c: &Pose,
        sol: &IkSolution,
    ) -> Result<(Pose, IkSolution), TargetFailure> {
        let e = desired.inverse().compose(&self.real_tcp(&sol.q, tool));
        self.step_by(tool, x_c, sol, &e)
    }

    /// [`Compensator::step`] with the error `e = P_d⁻¹ · FK_real(q)` already known.
    fn step_by(
        &self,
        tool: &ToolSpec,
        x_c: &Pose,
        sol: &IkSolution,
        e: &Pose,
    ) -> Result<(Pose, IkSolution), TargetFailure> {
        let next = x_c.compose(&e.inverse());
        let tool_inv = self.ik_tool(tool).inverse();
        let flange = next.compose(&tool_inv);
        // Corrections are small: stay on the arm solution of the previous step (one branch of
        // the closed form); all eight only when that one fails (limits, reach).
        let sol = match self.ik.nearest_on_branch(&flange, sol.branch, &sol.q) {
            Ok(s) => s,
            Err(_) => self
                .ik
                .nearest(&flange, &sol.q)
                .map_err(TargetFailure::Ik)?,
        };
        Ok((next, sol))
    }

    /// A fixed number of corrections from a given first IK solution, without a tolerance:
    /// the compensated poses `P_ck` and joints `q_k` for k = 0 … `iterations`.
    pub fn redefine(
        &self,
        desired: &Pose,
        tool: &ToolSpec,
        first: IkSolution,
        iterations: usize,
    ) -> Result<Vec<(Pose, IkSolution)>, TargetFailure> {
        let mut out = vec![(*desired, first)];
        for _ in 0..iterations {
            let (x, s) = out
                .last()
                .map(|(x, s)| (*x, *s))
                .unwrap_or((*desired, first));
            out.push(self.step(desired, tool, &x, &s)?);
        }
        Ok(out)
    }

    /// Smallest distance of a joint from its limit, rad.
    pub fn limit_margin(&self, q: &[f64; 6]) -> f64 {
        q.iter()
            .zip(self.ik.limits_rad())
            .map(|(v, (lo, hi))| (v - lo).min(hi - v))
            .fold(f64::INFINITY, f64::min)
    }
}
