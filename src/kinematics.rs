//! Kinematic models as chains of elementary transforms.
//!
//! A [`Model`] is an ordered list of [`Link`]s, each a list of elementary operations
//! `Tx Ty Tz Rx Ry Rz` with one named parameter each (SPEC §2.1). In every joint link one `Rz`
//! also carries the joint variable: `Rz(theta_i + q_i)`. The forward kinematics is the plain
//! product of all operations, world → base → link 1 … link 6 → measured point (TCP).
//!
//! Units: lengths in mm, angles in rad. Joint values are radians here; degrees only appear at
//! the file boundaries ([`crate::measurements`], [`crate::model_file`]).
//!
//! The identification Jacobian ([`Model::jacobian`]) is analytic: for a rotation about the local
//! axis `a_k` of the frame `k` in which the operation acts, the position column is
//! `R_k a_k × (p_tcp − o_k)` and the orientation column is `R_k a_k`; for a translation it is
//! `R_k a_k` and zero.

use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// Axis of an elementary operation, in the local frame where the operation acts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Axis {
    /// Local x axis.
    X = 0,
    /// Local y axis.
    Y = 1,
    /// Local z axis.
    Z = 2,
}

/// The six elementary operations of a chain.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum OpKind {
    /// Translation along local x (mm).
    Tx,
    /// Translation along local y (mm).
    Ty,
    /// Translation along local z (mm).
    Tz,
    /// Rotation about local x (rad).
    Rx,
    /// Rotation about local y (rad).
    Ry,
    /// Rotation about local z (rad).
    Rz,
}

impl OpKind {
    /// The local axis the operation acts along or about.
    pub fn axis(self) -> Axis {
        match self {
            OpKind::Tx | OpKind::Rx => Axis::X,
            OpKind::Ty | OpKind::Ry => Axis::Y,
            OpKind::Tz | OpKind::Rz => Axis::Z,
        }
    }

    /// True for the rotations `Rx Ry Rz`.
    pub fn is_rotation(self) -> bool {
        matches!(self, OpKind::Rx | OpKind::Ry | OpKind::Rz)
    }

    /// The operation's name as written in model files (`"Tx"` …).
    pub fn name(self) -> &'static str {
        match self {
            OpKind::Tx => "Tx",
            OpKind::Ty => "Ty",
            OpKind::Tz => "Tz",
            OpKind::Rx => "Rx",
            OpKind::Ry => "Ry",
            OpKind::Rz => "Rz",
        }
    }

    /// Parses a model-file operation name (case-sensitive, as in SPEC §9).
    pub fn from_name(s: &str) -> Option<OpKind> {
        Some(match s {
            "Tx" => OpKind::Tx,
            "Ty" => OpKind::Ty,
            "Tz" => OpKind::Tz,
            "Rx" => OpKind::Rx,
            "Ry" => OpKind::Ry,
            "Rz" => OpKind::Rz,
            _ => return None,
        })
    }
}

/// One elementary operation of a chain.
#[derive(Debug, Clone, PartialEq)]
pub struct Op {
    /// Which transform.
    pub kind: OpKind,
    /// Index of its parameter in [`Model::param_names`].
    pub param: usize,
    /// Joint index 0–5 whose variable is added to the parameter (only on `Rz`).
    pub joint: Option<usize>,
}

/// A named group of operations (`"base"`, `"1"` … `"6"`).
#[derive(Debug, Clone, PartialEq)]
pub struct Link {
    /// Link name as in model files.
    pub name: String,
    /// Operations in chain order.
    pub ops: Vec<Op>,
}

/// A rigid transform: rotation matrix and translation (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Orientation of the frame in the parent/world frame.
    pub r: Matrix3<f64>,
    /// Origin of the frame in the parent/world frame, mm.
    pub t: Vector3<f64>,
}

impl Pose {
    /// The identity transform.
    pub fn identity() -> Pose {
        Pose {
            r: Matrix3::identity(),
            t: Vector3::zeros(),
        }
    }

    /// Composition `self · other`.
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose {
            r: self.r * other.r,
            t: self.r * other.t + self.t,
        }
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Pose {
        let rt = self.r.transpose();
        Pose {
            r: rt,
            t: -(rt * self.t),
        }
    }

    /// Maps a point of this frame into the parent frame.
    pub fn transform_point(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.r * p + self.t
    }

    /// `Trans(x,y,z) · Rz(rz) · Ry(ry) · Rx(rx)` (mm, rad): the base-link convention.
    pub fn from_xyz_zyx(t: Vector3<f64>, rz: f64, ry: f64, rx: f64) -> Pose {
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), rz)
            * Rotation3::from_axis_angle(&Vector3::y_axis(), ry)
            * Rotation3::from_axis_angle(&Vector3::x_axis(), rx);
        Pose { r: *r.matrix(), t }
    }

    /// Z-Y-X Euler angles `(rz, ry, rx)` of the rotation (rad), so that
    /// `R = Rz(rz)·Ry(ry)·Rx(rx)`. At `ry = ±π/2` the split between rz and rx is arbitrary;
    /// the returned triple still reproduces `R`.
    pub fn zyx_angles(&self) -> (f64, f64, f64) {
        let r = &self.r;
        let ry = (-r[(2, 0)]).clamp(-1.0, 1.0).asin();
        if r[(2, 0)].abs() < 1.0 - 1e-12 {
            let rz = r[(1, 0)].atan2(r[(0, 0)]);
            let rx = r[(2, 1)].atan2(r[(2, 2)]);
            (rz, ry, rx)
        } else {
            // Gimbal lock: put everything in rz.
            let rz = (-r[(0, 1)]).atan2(r[(1, 1)]);
            (rz, ry, 0.0)
        }
    }

    /// Applies one elementary operation in the local frame: `self ← self · Op(value)`.
    #[inline]
    pub fn apply(&mut self, kind: OpKind, value: f64) {
        match kind {
            OpKind::Tx => self.t += self.r.column(0) * value,
            OpKind::Ty => self.t += self.r.column(1) * value,
            OpKind::Tz => self.t += self.r.column(2) * value,
            OpKind::Rx => rotate_columns(&mut self.r, 1, 2, value),
            OpKind::Ry => rotate_columns(&mut self.r, 2, 0, value),
            OpKind::Rz => rotate_columns(&mut self.r, 0, 1, value),
        }
    }

    /// Rotation vector (axis × angle, rad) of the rotation part, accurate for tiny angles
    /// (through the quaternion: angle = 2·atan2(|v|, w)).
    pub fn rotation_vector(&self) -> Vector3<f64> {
        let q = nalgebra::UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
            self.r,
        ));
        let (w, v) = (q.w, q.imag());
        let (w, v) = if w < 0.0 { (-w, -v) } else { (w, v) };
        let s = v.norm();
        if s < 1e-300 {
            return Vector3::zeros();
        }
        v * (2.0 * s.atan2(w) / s)
    }

    /// Pose from a translation (mm) and a unit quaternion `[w, x, y, z]` (normalised here).
    pub fn from_translation_quaternion(t: Vector3<f64>, q: [f64; 4]) -> Pose {
        let uq = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            q[0], q[1], q[2], q[3],
        ));
        Pose {
            r: *uq.to_rotation_matrix().matrix(),
            t,
        }
    }

    /// The rotation as a unit quaternion `[w, x, y, z]`.
    pub fn quaternion(&self) -> [f64; 4] {
        let q = nalgebra::UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
            self.r,
        ));
        [q.w, q.i, q.j, q.k]
    }
}

/// Orientation error `log(measured · predictedᵀ)` as a rotation vector in the parent frame
/// (rad): the small rotation that takes the predicted orientation onto the measured one. Its
/// first-order change with a parameter is minus the angular-velocity column of
/// [`Model::jacobian`].
pub fn rotation_error(measured: &Matrix3<f64>, predicted: &Matrix3<f64>) -> Vector3<f64> {
    Rotation3::from_matrix_unchecked(measured * predicted.transpose()).scaled_axis()
}

/// The nearest rotation matrix (polar decomposition by SVD) of a 3 × 3 matrix, e.g. of a sum of
/// rotations; identity when the matrix is degenerate.
pub fn nearest_rotation(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Matrix3::identity();
    };
    let d = (u * v_t).determinant().signum();
    let d = if d == 0.0 { 1.0 } else { d };
    u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * v_t
}

/// Right-multiplies `r` by the rotation about the axis orthogonal to columns `a`, `b`
/// (cyclic order a → b), i.e. `c_a' = c_a cos + c_b sin`, `c_b' = −c_a sin + c_b cos`.
#[inline]
fn rotate_columns(r: &mut Matrix3<f64>, a: usize, b: usize, angle: f64) {
    let (s, c) = angle.sin_cos();
    for i in 0..3 {
        let ra = r[(i, a)];
        let rb = r[(i, b)];
        r[(i, a)] = ra * c + rb * s;
        r[(i, b)] = -ra * s + rb * c;
    }
}

/// Where the robot's mechanical flange (ABB's tool0) sits in the chain:
/// `tool0 = T_link · Trans(offset_mm) · Rz(rz_rad)` after the flange link's joint rotation.
///
/// On every ABB robot of the IRB 140 family tool0 is the link-6 frame turned half a turn about
/// z (`rz_rad = π`, SPEC §2.2): at q = 0 the IRB 140 writes tool0 as
/// `[[515,0,712],[0.707107,0,0.707107,0]]`. Tool frames, robtargets used with tool0 and the
/// measuring-tool offsets a user types are all in tool0 coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct Flange {
    /// Name of the link whose rotation carries the flange (the last joint link).
    pub link: String,
    /// Nominal flange offset after that link's rotation, mm (in the link frame).
    pub offset_mm: [f64; 3],
    /// Rotation about the flange's z axis from the link frame to tool0, rad (π on ABB robots).
    pub rz_rad: f64,
}

impl Flange {
    /// Link frame → tool0: `Trans(offset_mm) · Rz(rz_rad)`.
    pub fn pose(&self) -> Pose {
        let mut p = Pose::identity();
        p.t = Vector3::new(self.offset_mm[0], self.offset_mm[1], self.offset_mm[2]);
        p.apply(OpKind::Rz, self.rz_rad);
        p
    }

    /// A point given in tool0 coordinates (mm), expressed in the flange link's frame: the
    /// link-6 translation parameters of a measuring tool at `tool0_mm`
    /// (`offset + Rz(rz)·tool0_mm`; with `rz = π`: `px6 = −tx`, `py6 = −ty`, `pz6 = flange + tz`).
    pub fn link_from_tool0(&self, tool0_mm: [f64; 3]) -> [f64; 3] {
        let v = self
            .pose()
            .transform_point(&Vector3::new(tool0_mm[0], tool0_mm[1], tool0_mm[2]));
        [v.x, v.y, v.z]
    }

    /// The inverse of [`Flange::link_from_tool0`]: a point of the flange link's frame (mm) in
    /// tool0 coordinates.
    pub fn tool0_from_link(&self, link_mm: [f64; 3]) -> [f64; 3] {
        let v = self
            .pose()
            .inverse()
            .transform_point(&Vector3::new(link_mm[0], link_mm[1], link_mm[2]));
        [v.x, v.y, v.z]
    }
}

/// A complete kinematic model: chain, parameter names and nominal values, joint limits.
#[derive(Debug, Clone, PartialEq)]
pub struct Model {
    /// Preset or file name of the model (`"irb140"` …).
    pub name: String,
    /// Links in chain order, base first.
    pub links: Vec<Link>,
    /// Parameter names; an [`Op::param`] indexes this list.
    pub param_names: Vec<String>,
    /// Nominal parameter values (mm, rad), including the nominal measuring tool.
    pub nominal: Vec<f64>,
    /// Joint limits (rad) per joint, `(min, max)`.
    pub joint_limits_rad: Vec<(f64, f64)>,
    /// Where the flange is.
    pub flange: Flange,
    /// Nominal flange → measured point offset (mm), already included in `nominal`.
    pub measurement_tool_mm: [f64; 3],
}

/// A frame in which an operation acts, and what it does there; used by the Jacobian.
#[derive(Debug, Clone, Copy)]
struct OpFrame {
    axis_world: Vector3<f64>,
    origin: Vector3<f64>,
    rotation: bool,
}

/// Adds the Jacobian columns of the ops (their parameter indices `params`, in chain order, with
/// their `frames`) for the TCP at `tcp` into `out` (row-major, row length `stride`): a rotation
/// gives `axis × (tcp − origin)` (and the axis in the orientation rows), a translation its axis.
fn add_columns(
    params: impl Iterator<Item = usize>,
    frames: &[OpFrame],
    tcp: &Pose,
    orientation: bool,
    out: &mut [f64],
    stride: usize,
) {
    for (c, f) in params.zip(frames) {
        if f.rotation {
            let d = f.axis_world.cross(&(tcp.t - f.origin));
            for r in 0..3 {
                out[r * stride + c] += d[r];
            }
            if orientation {
                for r in 0..3 {
                    out[(3 + r) * stride + c] += f.axis_world[r];
                }
            }
        } else {
            for r in 0..3 {
                out[r * stride + c] += f.axis_world[r];
            }
        }
    }
}

impl Model {
    /// Number of parameters.
    pub fn n_params(&self) -> usize {
        self.param_names.len()
    }

    /// Number of joints (the number of ops carrying a joint variable).
    pub fn n_joints(&self) -> usize {
        self.ops().filter(|o| o.joint.is_some()).count()
    }

    /// All operations in chain order.
    pub fn ops(&self) -> impl Iterator<Item = &Op> {
        self.links.iter().flat_map(|l| l.ops.iter())
    }

    /// Index of the named parameter.
    pub fn param_index(&self, name: &str) -> Option<usize> {
        self.param_names.iter().position(|n| n == name)
    }

    /// The link and op position of a parameter (the first op using it).
    pub fn op_of_param(&self, param: usize) -> Option<&Op> {
        self.ops().find(|o| o.param == param)
    }

    /// True when the parameter is a length (a translation op's parameter).
    pub fn is_length(&self, param: usize) -> bool {
        self.op_of_param(param)
            .map(|o| !o.kind.is_rotation())
            .unwrap_or(false)
    }

    /// Forward kinematics: pose of the measured point (end of the chain) in world, mm.
    /// `q` holds joint values in rad; `params` all parameter values.
    pub fn fk(&self, params: &[f64], q: &[f64]) -> Pose {
        let mut pose = Pose::identity();
        for op in self.ops() {
            let v = params[op.param] + op.joint.map(|j| q[j]).unwrap_or(0.0);
            pose.apply(op.kind, v);
        }
        pose
    }

    /// Pose of the mechanical flange (ABB's tool0) in world: the chain up to and including the
    /// flange link's joint rotation, then the nominal flange offset and rotation
    /// ([`Flange::pose`], SPEC §2.2, §5, §9).
    pub fn flange_pose(&self, params: &[f64], q: &[f64]) -> Pose {
        let mut pose = Pose::identity();
        for link in &self.links {
            let is_flange = link.name == self.flange.link;
            for op in &link.ops {
                let v = params[op.param] + op.joint.map(|j| q[j]).unwrap_or(0.0);
                pose.apply(op.kind, v);
                if is_flange && op.joint.is_some() {
                    return pose.compose(&self.flange.pose());
                }
            }
        }
        pose
    }

    fn op_frames(&self, params: &[f64], q: &[f64], frames: &mut Vec<OpFrame>) -> Pose {
        frames.clear();
        let mut pose = Pose::identity();
        for op in self.ops() {
            let axis = op.kind.axis() as usize;
            frames.push(OpFrame {
                axis_world: pose.r.column(axis).into_owned(),
                origin: pose.t,
                rotation: op.kind.is_rotation(),
            });
            let v = params[op.param] + op.joint.map(|j| q[j]).unwrap_or(0.0);
            pose.apply(op.kind, v);
        }
        pose
    }

    /// Analytic position Jacobian `∂p_tcp/∂params` (3 × n, row-major: `out[r * n + c]`), and
    /// the TCP pose. With `orientation`, three more rows hold the angular-velocity columns
    /// (6 × n). `out` is resized.
    pub fn jacobian(
        &self,
        params: &[f64],
        q: &[f64],
        orientation: bool,
        out: &mut Vec<f64>,
    ) -> Pose {
        let mut frames = Vec::with_capacity(32);
        self.jacobian_with(params, q, orientation, out, &mut frames)
    }

    fn jacobian_with(
        &self,
        params: &[f64],
        q: &[f64],
        orientation: bool,
        out: &mut Vec<f64>,
        frames: &mut Vec<OpFrame>,
    ) -> Pose {
        let n = self.n_params();
        let rows = if orientation { 6 } else { 3 };
        out.clear();
        out.resize(rows * n, 0.0);
        let tcp = self.op_frames(params, q, frames);
        add_columns(
            self.ops().map(|op| op.param),
            frames,
            &tcp,
            orientation,
            out,
            n,
        );
        tcp
    }

    /// True when every joint value lies within the model's limits (rad, with `margin_rad`).
    pub fn within_limits(&self, q: &[f64], margin_rad: f64) -> bool {
        q.iter()
            .zip(&self.joint_limits_rad)
            .all(|(v, (lo, hi))| *v >= lo - margin_rad && *v <= hi + margin_rad)
    }

    /// Sets the nominal measuring tool (tool0 → measured point, mm, in tool0 coordinates): the
    /// TCP link's translation parameters become [`Flange::link_from_tool0`] of it.
    ///
    /// The TCP link is the flange link; its translations after the joint rotation must be
    /// `Tx Ty Tz` (with any further rotations after them), as in every preset.
    pub fn with_measurement_tool(mut self, tool_mm: [f64; 3]) -> Result<Model, String> {
        let idx = self.tcp_translation_params()?;
        let link = self.flange.link_from_tool0(tool_mm);
        for k in 0..3 {
            self.nominal[idx[k]] = link[k];
        }
        self.measurement_tool_mm = tool_mm;
        Ok(self)
    }

    /// Names of the tool-orientation parameters (SPEC §2.1, Eq. 2.47/2.48).
    pub const TOOL_ORIENTATION_PARAMS: [&'static str; 3] = ["rz_t", "ry_t", "rx_t"];

    /// True when the TCP link carries the tool orientation `Rz(rz_t) Ry(ry_t) Rx(rx_t)`.
    pub fn has_tool_orientation(&self) -> bool {
        self.param_index(Self::TOOL_ORIENTATION_PARAMS[0]).is_some()
    }

    /// Appends the tool orientation `Rz(rz_t) Ry(ry_t) Rx(rx_t)` (nominal 0) to the TCP link, so
    /// the chain ends in the measured frame (full-pose data; SPEC §2.1, Eq. 2.47/2.48). A model
    /// that has it already is returned unchanged. These three parameters only act on the
    /// orientation: with position data their Jacobian columns are zero.
    pub fn with_tool_orientation(mut self) -> Result<Model, String> {
        if self.has_tool_orientation() {
            return Ok(self);
        }
        self.tcp_translation_params()?;
        let li = self
            .links
            .iter()
            .position(|l| l.name == self.flange.link)
            .ok_or_else(|| format!("flange link '{}' is not in the chain", self.flange.link))?;
        for (kind, name) in [OpKind::Rz, OpKind::Ry, OpKind::Rx]
            .into_iter()
            .zip(Self::TOOL_ORIENTATION_PARAMS)
        {
            if self.param_index(name).is_some() {
                return Err(format!("parameter name '{name}' is already used"));
            }
            let param = self.param_names.len();
            self.param_names.push(name.to_string());
            self.nominal.push(0.0);
            self.links[li].ops.push(Op {
                kind,
                param,
                joint: None,
            });
        }
        Ok(self)
    }

    /// Sets the nominal tool0 → measured frame (`tool`, in tool0 coordinates): the TCP
    /// translations become [`Flange::link_from_tool0`] of `tool.t`, and the tool orientation
    /// (added when missing) the Z-Y-X angles of `Rz(rz_rad) · tool.r` (the rotation seen from the
    /// flange link's frame).
    pub fn with_tool_pose(self, tool: &Pose) -> Result<Model, String> {
        let mut m = self
            .with_tool_orientation()?
            .with_measurement_tool([tool.t.x, tool.t.y, tool.t.z])?;
        let mut in_link = Pose::identity();
        in_link.apply(OpKind::Rz, m.flange.rz_rad);
        in_link.r *= tool.r;
        let (rz, ry, rx) = in_link.zyx_angles();
        for (name, v) in Self::TOOL_ORIENTATION_PARAMS.iter().zip([rz, ry, rx]) {
            let i = m.param_index(name).expect("added above");
            m.nominal[i] = v;
        }
        Ok(m)
    }

    /// World axes (unit z of the frame each joint's `Rz` acts in) of the six joints at the
    /// given parameters and `q = 0`, with the name of the link that holds each joint.
    fn joint_axes(&self, params: &[f64]) -> Vec<(Vector3<f64>, &str)> {
        let mut pose = Pose::identity();
        let mut out = Vec::new();
        for link in &self.links {
            for op in &link.ops {
                if op.joint.is_some() {
                    out.push((pose.r.column(2).into_owned(), link.name.as_str()));
                }
                pose.apply(op.kind, params[op.param]);
            }
        }
        out
    }

    /// Continuity check of the chain at its nominal geometry (SPEC §2.1): a link between two
    /// parallel joint axes must be Hayati-Mirmirani (`Rz(theta+q) Tx Rx Ry`), not
    /// Denavit-Hartenberg (`Rz(theta+q) Tz Tx Rx`), or a tiny tilt of the second axis needs a
    /// huge change of the `Tz` parameter. Returns one message per offending link, saying which
    /// link and what to use instead.
    pub fn continuity_warnings(&self) -> Vec<String> {
        let axes = self.joint_axes(&self.nominal);
        let mut out = Vec::new();
        for w in axes.windows(2) {
            let ((a, link), (b, next)) = (w[0], w[1]);
            if a.cross(&b).norm() > 1e-6 {
                continue;
            }
            let Some(l) = self.links.iter().find(|l| l.name == link) else {
                continue;
            };
            let has_tz = l
                .ops
                .iter()
                .any(|o| o.kind == OpKind::Tz && o.joint.is_none());
            let has_ry = l.ops.iter().any(|o| o.kind == OpKind::Ry);
            if has_tz && !has_ry {
                let pz = l
                    .ops
                    .iter()
                    .find(|o| o.kind == OpKind::Tz)
                    .map(|o| self.param_names[o.param].as_str())
                    .unwrap_or("?");
                out.push(format!(
                    "link '{link}' is Denavit-Hartenberg (Tz '{pz}') between the parallel axes of its joint and the joint of link '{next}': the model is not continuous there (a tiny tilt of the second axis needs a huge change of '{pz}'); use Hayati-Mirmirani for this link: Rz(theta+q) Tx(px) Rx(alpha) Ry(beta), and move any offset along the common axis direction into the next perpendicular link's Tz"
                ));
            }
        }
        out
    }

    /// Parameter indices of the TCP link's `Tx, Ty, Tz` (the measuring tool's seat).
    pub fn tcp_translation_params(&self) -> Result<[usize; 3], String> {
        let link = self
            .links
            .iter()
            .find(|l| l.name == self.flange.link)
            .ok_or_else(|| format!("flange link '{}' is not in the chain", self.flange.link))?;
        let find =
            |k: OpKind| {
                link.ops.iter().find(|o| o.kind == k).map(|o| o.param).ok_or_else(|| {
                format!(
                    "flange link '{}' has no {} op: the last link must be Rz(theta+q) Tx Ty Tz",
                    link.name,
                    k.name()
                )
            })
            };
        Ok([find(OpKind::Tx)?, find(OpKind::Ty)?, find(OpKind::Tz)?])
    }
}

/// A chain with its parameter values fixed: every run of operations without a joint variable
/// is folded into one rigid transform, so a forward kinematics costs one `sin_cos` per joint.
/// Built by [`Model::compile`]; used where the same parameters are evaluated many times
/// (compensation).
#[derive(Debug, Clone, PartialEq)]
pub struct CompiledChain {
    /// `fixed[i]` precedes joint rotation `i`; `fixed[n]` follows the last one.
    fixed: Vec<Pose>,
    /// Per joint rotation: (joint index, constant angle offset, axis).
    joints: Vec<(usize, f64, OpKind)>,
    /// Each of joints 0–5 has a rotation in `joints`: [`CompiledChain::fk_trig`] sets all six
    /// entries and need not clear them first.
    rotates_every_joint: bool,
}

impl CompiledChain {
    /// Pose at the end of the compiled chain for joint values `q` (rad).
    pub fn fk(&self, q: &[f64]) -> Pose {
        let mut pose = self.fixed[0];
        for (k, &(j, offset, kind)) in self.joints.iter().enumerate() {
            pose.apply(kind, offset + q[j]);
            pose = pose.compose(&self.fixed[k + 1]);
        }
        pose
    }

    /// [`CompiledChain::fk`] (the same pose, bit for bit), keeping each joint rotation's angle
    /// `offset + q_j` with its sine and cosine in `trig` (joints without one are left
    /// unknown), for a [`PreparedChain::jacobian_with_trig`] at the same joints.
    pub fn fk_trig(&self, q: &[f64], trig: &mut JointAngleTrig) -> Pose {
        if !self.rotates_every_joint {
            *trig = UNKNOWN_JOINT_TRIG;
        }
        let mut pose = self.fixed[0];
        for (k, &(j, offset, kind)) in self.joints.iter().enumerate() {
            let angle = offset + q[j];
            match kind {
                // `Pose::apply`'s rotations with the sine and cosine kept.
                OpKind::Rx | OpKind::Ry | OpKind::Rz => {
                    let (s, c) = angle.sin_cos();
                    if j < 6 {
                        trig[j] = (angle, s, c);
                    }
                    let (a, b) = rotation_columns(kind);
                    rotate_columns_sc(&mut pose.r, a, b, (s, c));
                }
                _ => pose.apply(kind, angle),
            }
            pose = pose.compose(&self.fixed[k + 1]);
        }
        pose
    }
}

/// The columns `(a, b)` a rotation about `kind`'s axis turns ([`Pose::apply`]).
#[inline(always)]
fn rotation_columns(kind: OpKind) -> (usize, usize) {
    match kind {
        OpKind::Rx => (1, 2),
        OpKind::Ry => (2, 0),
        _ => (0, 1),
    }
}

/// A joint's rotation angle (parameter + joint value, rad) with its sine and cosine, as one
/// forward kinematics evaluated them ([`CompiledChain::fk_trig`]); NaN angles are unknown.
pub type JointAngleTrig = [(f64, f64, f64); 6];

/// No joint's trigonometry known.
pub const UNKNOWN_JOINT_TRIG: JointAngleTrig = [(f64::NAN, 0.0, 1.0); 6];

/// The same angle to the bit (−0.0 and +0.0 differ in their sine), not NaN.
#[inline(always)]
fn same_angle(known: f64, angle: f64) -> bool {
    known == angle && known.to_bits() == angle.to_bits()
}

/// Where the sine and cosine of a joint rotation come from in a [`PreparedChain`].
#[derive(Clone, Copy)]
enum Trig<'a> {
    /// `sin_cos` of the angle.
    Call,
    /// Angle addition from the joint values' sines and cosines (equal to rounding).
    Addition(&'a JointSinCos),
    /// Taken from an evaluation of the same angle (bit-identical); `sin_cos` for an angle
    /// that differs.
    Known(&'a JointAngleTrig),
}

impl<'a> Trig<'a> {
    fn of(qsc: Option<&'a JointSinCos>) -> Trig<'a> {
        match qsc {
            Some(t) => Trig::Addition(t),
            None => Trig::Call,
        }
    }
}

impl Model {
    /// Folds the chain up to (and with `end`) for fixed `params`: [`CompiledChain::fk`] then
    /// equals [`Model::fk`] (`CompileEnd::Tcp`) or [`Model::flange_pose`] (`CompileEnd::Flange`).
    pub fn compile(&self, params: &[f64], end: CompileEnd) -> CompiledChain {
        let mut fixed = vec![Pose::identity()];
        let mut joints = Vec::new();
        'links: for link in &self.links {
            let is_flange = link.name == self.flange.link;
            for op in &link.ops {
                let v = params[op.param];
                match op.joint {
                    Some(j) => {
                        joints.push((j, v, op.kind));
                        fixed.push(Pose::identity());
                        if is_flange && end == CompileEnd::Flange {
                            if let Some(last) = fixed.last_mut() {
                                *last = self.flange.pose();
                            }
                            break 'links;
                        }
                    }
                    None => {
                        if let Some(last) = fixed.last_mut() {
                            last.apply(op.kind, v);
                        }
                    }
                }
            }
        }
        let rotates_every_joint = (0..6).all(|j| {
            joints
                .iter()
                .any(|&(jj, _, kind)| jj == j && kind.is_rotation())
        });
        CompiledChain {
            fixed,
            joints,
            rotates_every_joint,
        }
    }
}

/// Where a [`CompiledChain`] ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CompileEnd {
    /// The end of the chain (the measured point).
    Tcp,
    /// The mechanical flange, ABB's tool0 (link 6's rotation plus the nominal flange offset and
    /// rotation).
    Flange,
}

/// One operation of a [`PreparedChain`]: its parameter value, and for a rotation without a
/// joint variable its sine and cosine.
#[derive(Debug, Clone, Copy)]
struct PreparedOp {
    kind: OpKind,
    param: usize,
    joint: Option<usize>,
    /// `params[param]` with a joint variable (the joint value is added per pose), else
    /// `params[param] + 0.0`: exactly the values [`Model::fk`] applies.
    value: f64,
    /// `value.sin_cos()` for rotations (with a joint variable: of the parameter alone, for
    /// the angle-addition path).
    sin_cos: (f64, f64),
}

impl PreparedOp {
    /// `sin`/`cos` of `value + q` by angle addition from the parameter's own sine and cosine
    /// and the joint value's `(sin q, cos q)` (equal to `sin_cos` of the sum to rounding).
    #[inline(always)]
    fn added_sin_cos(&self, (sq, cq): (f64, f64)) -> (f64, f64) {
        let (sp, cp) = self.sin_cos;
        (sp * cq + cp * sq, cp * cq - sp * sq)
    }
}

/// A chain with its parameter values fixed, for evaluating [`Model::fk`] and
/// [`Model::jacobian`] at many joint values with the same parameters (identification passes
/// over every pose): the sine and cosine of every rotation without a joint variable are
/// computed once here instead of once per pose (9 of the 15 rotations of the IRB 140 chain).
/// Every operation is applied in the same order with the same values as in [`Model::fk`], so
/// the results are bit-identical to it. Built by [`Model::prepare`].
#[derive(Debug, Clone)]
pub struct PreparedChain {
    ops: Vec<PreparedOp>,
    n_params: usize,
}

/// Scratch space of [`PreparedChain::jacobian`] (one per thread; reused between poses).
#[derive(Debug, Clone, Default)]
pub struct JacobianScratch {
    frames: Vec<OpFrame>,
}

impl Model {
    /// The chain with `params` fixed ([`PreparedChain`]).
    pub fn prepare(&self, params: &[f64]) -> PreparedChain {
        let ops = self
            .ops()
            .map(|op| {
                let value = match op.joint {
                    Some(_) => params[op.param],
                    None => params[op.param] + 0.0,
                };
                let sin_cos = if op.kind.is_rotation() {
                    value.sin_cos()
                } else {
                    (0.0, 1.0)
                };
                PreparedOp {
                    kind: op.kind,
                    param: op.param,
                    joint: op.joint,
                    value,
                    sin_cos,
                }
            })
            .collect();
        PreparedChain {
            ops,
            n_params: self.n_params(),
        }
    }
}

impl PreparedChain {
    #[inline(always)]
    fn apply(pose: &mut Pose, op: &PreparedOp, q: &[f64], trig: Trig<'_>) {
        match op.joint {
            Some(j) => match trig {
                // sin/cos(p + q) by angle addition from the pose's table.
                Trig::Addition(t) if j < 6 && op.kind.is_rotation() => {
                    let sc = op.added_sin_cos(t[j]);
                    let (a, b) = rotation_columns(op.kind);
                    rotate_columns_sc(&mut pose.r, a, b, sc);
                }
                // sin/cos(p + q) as evaluated before for the same angle: what
                // `Pose::apply` computes, without the call.
                Trig::Known(t)
                    if j < 6 && op.kind.is_rotation() && same_angle(t[j].0, op.value + q[j]) =>
                {
                    let (a, b) = rotation_columns(op.kind);
                    rotate_columns_sc(&mut pose.r, a, b, (t[j].1, t[j].2));
                }
                _ => pose.apply(op.kind, op.value + q[j]),
            },
            None => match op.kind {
                OpKind::Rx => rotate_columns_sc(&mut pose.r, 1, 2, op.sin_cos),
                OpKind::Ry => rotate_columns_sc(&mut pose.r, 2, 0, op.sin_cos),
                OpKind::Rz => rotate_columns_sc(&mut pose.r, 0, 1, op.sin_cos),
                kind => pose.apply(kind, op.value),
            },
        }
    }

    /// [`Model::fk`] at joint values `q` (rad).
    pub fn fk(&self, q: &[f64]) -> Pose {
        self.fk_from(&Pose::identity(), q)
    }

    /// `start · FK(q)`, with the chain applied to `start` (not bit-identical to composing
    /// afterwards: the rounding differs).
    pub fn fk_from(&self, start: &Pose, q: &[f64]) -> Pose {
        self.fk_from_table(start, q, None)
    }

    /// [`PreparedChain::fk_from`]; with `qsc` (the sines and cosines of `q`,
    /// [`joint_sin_cos`]) each joint rotation's sine and cosine come from angle addition
    /// instead of a `sin_cos` call (equal to rounding).
    pub fn fk_from_table(&self, start: &Pose, q: &[f64], qsc: Option<&JointSinCos>) -> Pose {
        let mut pose = *start;
        for op in &self.ops {
            Self::apply(&mut pose, op, q, Trig::of(qsc));
        }
        pose
    }

    /// [`Model::jacobian`] at joint values `q` (rad): `out` (resized to `rows × n`, row-major)
    /// and the TCP pose.
    pub fn jacobian(
        &self,
        q: &[f64],
        orientation: bool,
        out: &mut Vec<f64>,
        scratch: &mut JacobianScratch,
    ) -> Pose {
        self.jacobian_with_trig(q, None, orientation, out, scratch)
    }

    /// [`PreparedChain::jacobian`] (the same numbers, bit for bit), with the sines and cosines
    /// of the joint rotations taken from `trig` where its angle is the one this chain rotates
    /// by (a [`CompiledChain::fk_trig`] of the same parameters at the same joints): the
    /// uncertainty of a compensated target reuses the last FK of its Pose Redefinition.
    pub fn jacobian_with_trig(
        &self,
        q: &[f64],
        trig: Option<&JointAngleTrig>,
        orientation: bool,
        out: &mut Vec<f64>,
        scratch: &mut JacobianScratch,
    ) -> Pose {
        let n = self.n_params;
        let rows = if orientation { 6 } else { 3 };
        out.clear();
        out.resize(rows * n, 0.0);
        let trig = match trig {
            Some(t) => Trig::Known(t),
            None => Trig::Call,
        };
        self.jacobian_impl(&Pose::identity(), q, trig, orientation, out, n, scratch)
    }

    /// The Jacobian of `start · FK(q)` (columns in `start`'s parent frame) added into `out`
    /// (row-major with row length `stride ≥ n`: `out[r * stride + c]`, zeroed by the caller),
    /// and the pose `start · FK(q)`. `qsc` as in [`PreparedChain::fk_from_table`].
    #[allow(clippy::too_many_arguments)]
    pub fn jacobian_into(
        &self,
        start: &Pose,
        q: &[f64],
        qsc: Option<&JointSinCos>,
        orientation: bool,
        out: &mut [f64],
        stride: usize,
        scratch: &mut JacobianScratch,
    ) -> Pose {
        self.jacobian_impl(start, q, Trig::of(qsc), orientation, out, stride, scratch)
    }

    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn jacobian_impl(
        &self,
        start: &Pose,
        q: &[f64],
        trig: Trig<'_>,
        orientation: bool,
        out: &mut [f64],
        stride: usize,
        scratch: &mut JacobianScratch,
    ) -> Pose {
        let n = stride;
        let rows = if orientation { 6 } else { 3 };
        assert!(out.len() >= rows * n);
        // A translation's column is its axis, known on the way: added at once. A rotation's
        // needs the end point: its frame is kept for afterwards. (The same numbers, added in
        // the same order per parameter, as [`add_columns`] over every op.)
        let frames = &mut scratch.frames;
        frames.clear();
        let mut tcp = *start;
        for op in &self.ops {
            let axis = op.kind.axis() as usize;
            if op.kind.is_rotation() {
                frames.push(OpFrame {
                    axis_world: Vector3::new(tcp.r[(0, axis)], tcp.r[(1, axis)], tcp.r[(2, axis)]),
                    origin: tcp.t,
                    rotation: true,
                });
            } else {
                let c = op.param;
                out[c] += tcp.r[(0, axis)];
                out[n + c] += tcp.r[(1, axis)];
                out[2 * n + c] += tcp.r[(2, axis)];
            }
            Self::apply(&mut tcp, op, q, trig);
        }
        add_columns(
            self.ops
                .iter()
                .filter(|op| op.kind.is_rotation())
                .map(|op| op.param),
            frames,
            &tcp,
            orientation,
            out,
            n,
        );
        tcp
    }
}

impl PreparedChain {
    /// The position Jacobian of `FK(q)` **in the end frame** (`Rᵀ·∂p/∂params`, `R` the end's
    /// orientation) added into `out` (3 rows of length `stride ≥ n`, row-major, zeroed by the
    /// caller), and `FK(q)`, by one backward sweep over the ops: `S_k = O_k ⋯ O_N`, a
    /// translation's column is row `a` of `S_k`'s rotation, a rotation's is
    /// `S_{k+1}.Rᵀ·(e_a × S_{k+1}.t)`. No frames are stored. Equal to [`PreparedChain::jacobian_into`]
    /// rotated by `Rᵀ`, to rounding. `qsc` as in [`PreparedChain::fk_from_table`].
    pub fn end_frame_position_jacobian(
        &self,
        q: &[f64],
        qsc: Option<&JointSinCos>,
        out: &mut [f64],
        stride: usize,
    ) -> Pose {
        let [pose] = self.end_frame_position_jacobian_of::<1>([q], [qsc], out, stride);
        pose
    }

    /// [`PreparedChain::end_frame_position_jacobian`] of [`LANES`] poses at once, with their
    /// joints' sines and cosines: the same operations in the same order for each pose (bit
    /// for bit the same columns and pose; a test compares), the poses side by side so that
    /// the compiler can use vector lanes. `out` holds the poses' rows interleaved: entry
    /// `(r, c)` of pose `l` at `(r · stride + c) · LANES + l` (zeroed by the caller).
    pub fn end_frame_position_jacobian_lanes(
        &self,
        q: [&[f64; 6]; LANES],
        qsc: [&JointSinCos; LANES],
        out: &mut [f64],
        stride: usize,
    ) -> [Pose; LANES] {
        self.end_frame_position_jacobian_of::<LANES>(q.map(|q| &q[..]), qsc.map(Some), out, stride)
    }

    /// The sweep of [`PreparedChain::end_frame_position_jacobian`] for `L` poses side by
    /// side: entry `(r, c)` of pose `l` at `(r · stride + c) · L + l` of `out` (for one pose,
    /// row-major). Each pose's numbers go through the same operations in the same order
    /// whatever `L` is, so every lane is bit for bit the one-pose result. Inlined into its
    /// two callers, so that each gets the code of its own lane count.
    #[inline(always)]
    fn end_frame_position_jacobian_of<const L: usize>(
        &self,
        q: [&[f64]; L],
        qsc: [Option<&JointSinCos>; L],
        out: &mut [f64],
        stride: usize,
    ) -> [Pose; L] {
        let n = stride;
        assert!(out.len() >= L * 3 * n);
        // Rows of S.R and S.t, per lane.
        let mut m = [[[0.0f64; L]; 3]; 3];
        for (i, row) in m.iter_mut().enumerate() {
            row[i] = [1.0; L];
        }
        let mut t = [[0.0f64; L]; 3];
        for op in self.ops.iter().rev() {
            let c = op.param;
            let a = op.kind.axis() as usize;
            if op.kind.is_rotation() {
                // The column, before the rotation joins S: S.Rᵀ (e_a × S.t).
                let zero = [0.0; L];
                let neg = |v: [f64; L]| v.map(|x| -x);
                let u = match a {
                    0 => [zero, neg(t[2]), t[1]],
                    1 => [t[2], zero, neg(t[0])],
                    _ => [neg(t[1]), t[0], zero],
                };
                for j in 0..3 {
                    let o = &mut out[(j * n + c) * L..][..L];
                    for l in 0..L {
                        o[l] += u[0][l] * m[0][j][l] + u[1][l] * m[1][j][l] + u[2][l] * m[2][j][l];
                    }
                }
                let mut sn = [0.0; L];
                let mut cs = [0.0; L];
                for l in 0..L {
                    (sn[l], cs[l]) = match op.joint {
                        Some(j) => match qsc[l] {
                            Some(tab) if j < 6 => op.added_sin_cos(tab[j]),
                            _ => (op.value + q[l][j]).sin_cos(),
                        },
                        None => op.sin_cos,
                    };
                }
                // S ← Rot_a(θ)·S: rows (and components of t) b, d rotate (the columns a
                // rotation about the axis turns).
                let (b, d) = rotation_columns(op.kind);
                let (rb, rd) = (m[b], m[d]);
                for j in 0..3 {
                    for l in 0..L {
                        m[b][j][l] = cs[l] * rb[j][l] - sn[l] * rd[j][l];
                        m[d][j][l] = sn[l] * rb[j][l] + cs[l] * rd[j][l];
                    }
                }
                let (tb, td) = (t[b], t[d]);
                for l in 0..L {
                    t[b][l] = cs[l] * tb[l] - sn[l] * td[l];
                    t[d][l] = sn[l] * tb[l] + cs[l] * td[l];
                }
            } else {
                for l in 0..L {
                    t[a][l] += match op.joint {
                        Some(j) => op.value + q[l][j],
                        None => op.value,
                    };
                }
                for j in 0..3 {
                    let o = &mut out[(j * n + c) * L..][..L];
                    for l in 0..L {
                        o[l] += m[a][j][l];
                    }
                }
            }
        }
        std::array::from_fn(|l| Pose {
            r: Matrix3::from_fn(|i, j| m[i][j][l]),
            t: Vector3::new(t[0][l], t[1][l], t[2][l]),
        })
    }
}

/// Poses of one [`PreparedChain::end_frame_position_jacobian_lanes`].
pub const LANES: usize = 4;

/// Sines and cosines of one pose's six joint values, `(sin q_j, cos q_j)`.
pub type JointSinCos = [(f64, f64); 6];

/// [`JointSinCos`] of every pose (computed once for the many passes of an identification).
pub fn joint_sin_cos(joints: &[[f64; 6]]) -> Vec<JointSinCos> {
    use rayon::prelude::*;
    // In parallel (each pose's numbers are its own).
    joints
        .par_iter()
        .with_min_len(256)
        .map(|q| std::array::from_fn(|j| q[j].sin_cos()))
        .collect()
}

/// [`rotate_columns`] with the sine and cosine given.
#[inline(always)]
fn rotate_columns_sc(r: &mut Matrix3<f64>, a: usize, b: usize, (s, c): (f64, f64)) {
    for i in 0..3 {
        let ra = r[(i, a)];
        let rb = r[(i, b)];
        r[(i, a)] = ra * c + rb * s;
        r[(i, b)] = -ra * s + rb * c;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn elementary_rotations_match_nalgebra() {
        for (kind, axis) in [
            (OpKind::Rx, Vector3::x_axis()),
            (OpKind::Ry, Vector3::y_axis()),
            (OpKind::Rz, Vector3::z_axis()),
        ] {
            let mut p = Pose::from_xyz_zyx(Vector3::new(1.0, 2.0, 3.0), 0.3, -0.2, 0.7);
            let expect = p.r * Rotation3::from_axis_angle(&axis, 0.41).matrix();
            p.apply(kind, 0.41);
            assert!((p.r - expect).norm() < 1e-15);
        }
    }

    #[test]
    fn compiled_chain_equals_model_fk() {
        let m = crate::robots::irb140();
        let p = crate::simulation::table35_truth(&m);
        let tcp = m.compile(&p, CompileEnd::Tcp);
        let fl = m.compile(&p, CompileEnd::Flange);
        for q in crate::simulation::Simulator::new(4).random_joints(&m, 50) {
            let (a, b) = (m.fk(&p, &q), tcp.fk(&q));
            assert!((a.t - b.t).norm() < 1e-10 && (a.r - b.r).norm() < 1e-13);
            let (a, b) = (m.flange_pose(&p, &q), fl.fk(&q));
            assert!((a.t - b.t).norm() < 1e-10 && (a.r - b.r).norm() < 1e-13);
        }
    }

    fn pose_bits(p: &Pose) -> Vec<u64> {
        p.r.iter().chain(p.t.iter()).map(|v| v.to_bits()).collect()
    }

    /// `fk_trig` is `fk` bit for bit and keeps the angles it rotated by; a Jacobian with those
    /// sines and cosines is the Jacobian without them, bit for bit, and so is one given the
    /// trigonometry of other joints (an angle that differs is evaluated again).
    #[test]
    fn fk_trig_and_jacobian_with_trig_are_bit_identical() {
        let base = crate::robots::irb140();
        for m in [base.clone(), base.clone().with_tool_orientation().unwrap()] {
            let mut p = crate::simulation::table35_truth(&base);
            p.resize(m.n_params(), 0.01);
            let prepared = m.prepare(&p);
            let mut scratch = JacobianScratch::default();
            let (mut a, mut b) = (Vec::new(), Vec::new());
            let qs = crate::simulation::Simulator::new(9).random_joints(&m, 1000);
            let mut last = UNKNOWN_JOINT_TRIG;
            for (i, q) in qs.iter().enumerate() {
                for end in [CompileEnd::Tcp, CompileEnd::Flange] {
                    let c = m.compile(&p, end);
                    let mut trig = UNKNOWN_JOINT_TRIG;
                    assert_eq!(pose_bits(&c.fk_trig(q, &mut trig)), pose_bits(&c.fk(q)));
                    // Every joint rotates: a table left from another pose is overwritten
                    // whole, as a cleared one.
                    assert!(c.rotates_every_joint);
                    let mut stale = [(0.5, 2.0, -3.0); 6];
                    c.fk_trig(q, &mut stale);
                    let bits = |t: &JointAngleTrig| t.map(|(a, s, c)| [a, s, c].map(f64::to_bits));
                    assert_eq!(bits(&stale), bits(&trig));
                    for (j, &(angle, s, cs)) in trig.iter().enumerate() {
                        assert!(angle.is_finite(), "joint {j} kept");
                        assert_eq!((s.to_bits(), cs.to_bits()), {
                            let (s, c) = angle.sin_cos();
                            (s.to_bits(), c.to_bits())
                        });
                    }
                    if end == CompileEnd::Tcp {
                        last = if i % 2 == 0 { trig } else { last };
                        for orientation in [false, true] {
                            let pa = prepared.jacobian(q, orientation, &mut a, &mut scratch);
                            for t in [&trig, &last, &UNKNOWN_JOINT_TRIG] {
                                let pb = prepared.jacobian_with_trig(
                                    q,
                                    Some(t),
                                    orientation,
                                    &mut b,
                                    &mut scratch,
                                );
                                assert_eq!(pose_bits(&pa), pose_bits(&pb));
                                let bits =
                                    |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                                assert_eq!(bits(&a), bits(&b), "q {q:?}");
                            }
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn prepared_chain_is_bit_identical_to_model() {
        let m = crate::robots::irb140().with_tool_orientation().unwrap();
        let p = crate::simulation::table35_truth(&crate::robots::irb140());
        let mut p = p;
        p.resize(m.n_params(), 0.01);
        let chain = m.prepare(&p);
        let mut scratch = JacobianScratch::default();
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for q in crate::simulation::Simulator::new(4).random_joints(&m, 50) {
            assert_eq!(m.fk(&p, &q), chain.fk(&q));
            let pa = m.jacobian(&p, &q, true, &mut a);
            let pb = chain.jacobian(&q, true, &mut b, &mut scratch);
            assert_eq!(pa, pb);
            assert_eq!(a, b);
            assert_eq!(a.len(), 6 * m.n_params());
        }
    }

    #[test]
    fn end_frame_jacobian_is_the_rotated_jacobian() {
        let m = crate::robots::irb140();
        let mut p = crate::simulation::table35_truth(&m);
        p[0] += 12.0;
        p[4] -= 0.2;
        let chain = m.prepare(&p);
        let n = m.n_params();
        let mut scratch = JacobianScratch::default();
        let joints = crate::simulation::Simulator::new(5).random_joints(&m, 40);
        let tab = joint_sin_cos(&joints);
        for (q, sc) in joints.iter().zip(&tab) {
            for qsc in [None, Some(sc)] {
                let mut a = vec![0.0; 3 * n];
                let pa =
                    chain.jacobian_into(&Pose::identity(), q, qsc, false, &mut a, n, &mut scratch);
                let mut e = vec![0.0; 3 * n];
                let pe = chain.end_frame_position_jacobian(q, qsc, &mut e, n);
                assert!((pa.t - pe.t).norm() < 1e-9 && (pa.r - pe.r).norm() < 1e-12);
                for c in 0..n {
                    let col = pa.r * Vector3::new(e[c], e[n + c], e[2 * n + c]);
                    let want = Vector3::new(a[c], a[n + c], a[2 * n + c]);
                    // Columns up to ~1e3 (mm per rad): equal to rounding.
                    assert!(
                        (col - want).norm() < 1e-9,
                        "column {c}: {col:?} vs {want:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn end_frame_jacobian_of_several_poses_is_that_of_each_bit_for_bit() {
        // The lane version is a fast path of the one-pose sweep: same columns, same pose,
        // to the bit, for a perturbed IRB 140 and a UR5 (other op kinds), with a stride wider
        // than the parameters.
        for m in [crate::robots::irb140(), crate::robots::ur5()] {
            let mut p = m.nominal.clone();
            for (k, v) in p.iter_mut().enumerate() {
                *v += 1e-3 * (k as f64 - 7.5);
            }
            let chain = m.prepare(&p);
            let n = m.n_params() + 2;
            let joints = crate::simulation::Simulator::new(9).random_joints(&m, 4 * LANES);
            let tab = joint_sin_cos(&joints);
            for g in 0..4 {
                let i = g * LANES;
                let mut out = vec![0.0; LANES * 3 * n];
                let poses = chain.end_frame_position_jacobian_lanes(
                    std::array::from_fn(|l| &joints[i + l]),
                    std::array::from_fn(|l| &tab[i + l]),
                    &mut out,
                    n,
                );
                for l in 0..LANES {
                    let mut one = vec![0.0; 3 * n];
                    let pose = chain.end_frame_position_jacobian(
                        &joints[i + l],
                        Some(&tab[i + l]),
                        &mut one,
                        n,
                    );
                    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    let mine: Vec<f64> = (0..3 * n).map(|e| out[e * LANES + l]).collect();
                    assert_eq!(bits(&mine), bits(&one));
                    assert_eq!(bits(pose.r.as_slice()), bits(poses[l].r.as_slice()));
                    assert_eq!(bits(pose.t.as_slice()), bits(poses[l].t.as_slice()));
                }
                // Not a vacuous comparison: the columns move the point by up to metres.
                assert!(out.iter().any(|v| v.abs() > 100.0));
            }
        }
    }

    #[test]
    fn zyx_round_trip() {
        for (rz, ry, rx) in [(0.3, -0.2, 0.7), (2.9, 1.2, -3.0), (-1.0, 0.0, 0.0)] {
            let p = Pose::from_xyz_zyx(Vector3::zeros(), rz, ry, rx);
            let (a, b, c) = p.zyx_angles();
            let back = Pose::from_xyz_zyx(Vector3::zeros(), a, b, c);
            assert!((back.r - p.r).norm() < 1e-12);
        }
        // gimbal lock still reproduces R
        let p = Pose::from_xyz_zyx(Vector3::zeros(), 0.4, std::f64::consts::FRAC_PI_2, 0.3);
        let (a, b, c) = p.zyx_angles();
        let back = Pose::from_xyz_zyx(Vector3::zeros(), a, b, c);
        assert!((back.r - p.r).norm() < 1e-9);
    }
}
