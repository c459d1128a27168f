//! Gravity compliance of joints 2 and 3 (issue 13): `q_j,effective = q_j + c_j · τ_j(q, payload)`.
//!
//! τ_j is the gravity torque about joint j of the links beyond it and of the payload, from the
//! model's own nominal forward kinematics (base parameters zeroed: gravity is −z of the robot
//! base frame, a floor-mounted robot) and a table of link masses and centres of mass
//! ([`MassTable`]: kg, and mm in the robot base frame at q = 0, so one table serves every
//! parameterisation of the same robot). Only the coefficients c_j (rad/(N·m)) are identified.
//! Masses are absolute because the payload-to-link ratio decides how a 5 kg tool deflects a
//! robot calibrated with a 0.3 kg reflector.
//!
//! Without a table the torque is a linear basis ([`TorqueSource::Basis`]): the torques of unit
//! weights at a few points of the chain (sums of cosines of the joint angles). It calibrates,
//! but its coefficients mix compliance and mass: it cannot transfer to another payload, and
//! [`CalibratedCompliance::delta_q`] applies the calibration payload's deflection only.
//!
//! Identification ([`fit`]) is a second stage after the geometric calibration: the geometric
//! parameters the analysis kept stay free and the coefficients join them in one
//! Levenberg-Marquardt fit ([`crate::identification::ComplianceRows`]). The coefficients are
//! admitted by k-fold cross-validation over distinct poses, never by the condition-number loop,
//! and no geometric parameter is removed in their favour.

use crate::calibration::{Calibration, CalibrationError, PoseData, base_params, pose_groups};
use crate::identification::{
    ComplianceRows, LmOptions, LmResult, OrientationData, PoseProblem, levenberg_marquardt_pose,
};
use crate::kinematics::{Model, OpKind, Pose};
use crate::stats::ErrorStats;
use nalgebra::Vector3;
use serde::Serialize;
use serde_json::{Value, json};

/// Standard gravity, m/s².
pub const GRAVITY_M_PER_S2: f64 = 9.80665;

/// The heaviest payload taken, kg: the largest industrial robots carry about 2.3 t (ABB's
/// largest, the IRB 8700, 800 kg). Beyond it the number is a typing or unit error.
pub const MAX_PAYLOAD_KG: f64 = 2500.0;

/// The farthest centre of gravity from tool0 taken, mm (10 m: beyond any robot's reach).
pub const MAX_COG_MM: f64 = 10_000.0;

/// Why a payload is not one (mass beyond [`MAX_PAYLOAD_KG`], cog beyond [`MAX_COG_MM`]), if so.
pub fn implausible_payload(mass_kg: f64, cog_mm: [f64; 3]) -> Option<String> {
    if mass_kg > MAX_PAYLOAD_KG {
        return Some(format!(
            "mass {mass_kg} kg is more than any robot carries ({MAX_PAYLOAD_KG} kg); is the unit kg?"
        ));
    }
    let r = cog_mm.iter().map(|v| v * v).sum::<f64>().sqrt();
    if r > MAX_COG_MM {
        return Some(format!(
            "centre of gravity {r:.0} mm from tool0 is beyond any robot's reach ({MAX_COG_MM} mm); is the unit mm?"
        ));
    }
    None
}

/// A payload carried by the flange: mass (kg) and centre of gravity (mm, tool0 coordinates),
/// as RAPID's `loaddata` mass and cog.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Payload {
    /// Mass, kg.
    pub mass_kg: f64,
    /// Centre of gravity in tool0 coordinates, mm.
    pub cog_mm: [f64; 3],
}

impl Payload {
    /// No payload (tool0, or the default of `calibrate`).
    pub const NONE: Payload = Payload {
        mass_kg: 0.0,
        cog_mm: [0.0; 3],
    };

    /// Parses `kg,cx,cy,cz` (kg; mm in tool0). The mass must be finite and ≥ 0, the cog finite.
    pub fn parse(s: &str) -> Result<Payload, String> {
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        if parts.len() != 4 {
            return Err(format!(
                "takes 4 comma-separated numbers kg,cx,cy,cz (mass in kg, centre of gravity in mm in tool0), got '{s}'"
            ));
        }
        let mut v = [0.0; 4];
        for (k, p) in parts.iter().enumerate() {
            v[k] = p
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| format!("'{p}' is not a finite number (kg,cx,cy,cz)"))?;
        }
        if v[0] < 0.0 {
            return Err(format!(
                "mass {} kg is negative; give the payload's mass in kg (0 for none)",
                v[0]
            ));
        }
        if let Some(why) = implausible_payload(v[0], [v[1], v[2], v[3]]) {
            return Err(why);
        }
        Ok(Payload {
            mass_kg: v[0],
            cog_mm: [v[1], v[2], v[3]],
        })
    }

    /// `"0.3 kg at [0, 0, 120] mm (tool0)"`.
    pub fn describe(&self) -> String {
        format!(
            "{} kg at [{}, {}, {}] mm (tool0)",
            self.mass_kg, self.cog_mm[0], self.cog_mm[1], self.cog_mm[2]
        )
    }

    fn to_json(self) -> Value {
        json!({"mass_kg": self.mass_kg, "cog_mm": self.cog_mm})
    }

    fn from_json(v: &Value, key: &str) -> Result<Payload, (String, String)> {
        let mass = v
            .get("mass_kg")
            .and_then(Value::as_f64)
            .filter(|m| m.is_finite() && *m >= 0.0)
            .ok_or_else(|| {
                (
                    format!("{key}.mass_kg"),
                    "missing or not a mass ≥ 0 in kg".to_string(),
                )
            })?;
        let cog = vec3(v.get("cog_mm"), &format!("{key}.cog_mm"))?;
        Ok(Payload {
            mass_kg: mass,
            cog_mm: cog,
        })
    }
}

/// Mass and centre of mass of one link.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LinkMass {
    /// Link name in the model (`"2"` … `"6"`): the body that moves with that link's joint.
    pub link: String,
    /// Mass, kg.
    pub mass_kg: f64,
    /// Centre of mass in the robot base frame with every joint at 0, mm.
    pub com_mm: [f64; 3],
}

/// Link masses and centres of mass of a robot, and where they come from.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MassTable {
    /// Links beyond joint 1 (link 1 and the base carry no torque about joints 2, 3).
    pub links: Vec<LinkMass>,
    /// Where the numbers come from.
    pub source: String,
    /// True when estimated from the data sheet's total mass (no URDF inertials).
    pub estimated: bool,
}

fn lm(link: &str, mass_kg: f64, com_mm: [f64; 3]) -> LinkMass {
    LinkMass {
        link: link.to_string(),
        mass_kg,
        com_mm,
    }
}

/// Fraction of an ABB arm's data-sheet mass that moves with joint 2 (upper arm, forearm,
/// wrist): 53 % on the IRB 1200-5/0.9 (28.5 of 54.1 kg in its URDF), 49 % on the IRB 120
/// (8.9 of 18.1 kg).
pub const ESTIMATE_ARM_FRACTION: f64 = 0.5;

/// Data-sheet total masses (kg) of the presets without URDF inertials. Recalled from ABB's
/// product data sheets ("Robot weight"), not checked against a stored copy: the presets using
/// them are marked estimated, and a model file can carry a measured table instead.
const DATASHEET_MASS_KG: &[(&str, f64)] = &[
    ("irb140", 98.0),
    ("irb1200-7-0.7", 52.0),
    ("irb1600-6-1.2", 250.0),
    ("irb1600-10-1.45", 250.0),
    ("irb2600-12-1.65", 272.0),
    ("irb2600-12-1.85", 284.0),
    ("irb4600-60-2.05", 425.0),
    ("irb4600-40-2.55", 435.0),
    ("irb6700-200-2.60", 1170.0),
    ("irb6700-205-2.80", 1170.0),
];

/// The mass table of a preset (by preset name; `irb140-thesis` shares the `irb140` table).
/// URDF inertials where ROS-Industrial has them, otherwise [`estimate_from_datasheet`].
pub fn preset_table(name: &str) -> Option<MassTable> {
    let name = if name == "irb140-thesis" {
        "irb140"
    } else {
        name
    };
    match name {
        // ros-industrial/abb abb_irb1200_support/urdf/irb1200_5_90_macro.xacro <inertial>:
        // link frames sit at the joints with identity orientation at q = 0 (joint_2 at z 0.3991,
        // joint_3 +0.448, joint_4 +0.042, joint_5 x 0.451, joint_6 +0.082 m), so the base-frame
        // COM at q = 0 is joint position + inertial origin:
        // link_2 17.5394 kg at (−0.000928, −0.000497, 0.250051) from joint 2;
        // link_3 7.46365 kg at (0.099588, 0.001143, 0.032333) from joint 3;
        // link_4 2.74436 kg at (0.381678, 0.001261, 0.005168) from joint 4;
        // link_5 0.62953 kg at (0.011197, −0.001056, 0.000109) from joint 5;
        // link_6 0.137 kg at (−0.00706, −0.00017, 0) from joint 6.
        "irb1200-5-0.9" => Some(MassTable {
            links: vec![
                lm("2", 17.5394, [-0.928, -0.497, 649.151]),
                lm("3", 7.46365, [99.588, 1.143, 879.433]),
                lm("4", 2.74436, [381.678, 1.261, 894.268]),
                lm("5", 0.62953, [462.197, -1.056, 889.209]),
                lm("6", 0.137, [525.94, -0.17, 889.1]),
            ],
            source: "ros-industrial/abb abb_irb1200_support/urdf/irb1200_5_90_macro.xacro <inertial> (mass, origin) placed at the joint positions of the same file".into(),
            estimated: false,
        }),
        // ros-industrial/abb abb_irb120_support/urdf/irb120_3_58_macro.xacro <inertial>
        // (joint_2 z 0.29, joint_3 +0.27, joint_4 +0.07, joint_5 x 0.302, joint_6 +0.072 m):
        // link_2 3.909 kg at (0.00078, −0.00212, 0.10124); link_3 2.944 kg at
        // (0.02281, 0.00106, 0.05791); link_4 1.328 kg at (0.2247, 0.00015, 0.00041);
        // link_5 0.546 kg at (−0.00109, 3.68e-5, 6.22e-5); link_6 0.137 kg at
        // (−0.00706, −0.00017, 0), each from its joint.
        "irb120" => Some(MassTable {
            links: vec![
                lm("2", 3.909, [0.78, -2.12, 391.24]),
                lm("3", 2.944, [22.81, 1.06, 617.91]),
                lm("4", 1.328, [224.7, 0.15, 630.41]),
                lm("5", 0.546, [300.91, 0.037, 630.062]),
                lm("6", 0.137, [366.94, -0.17, 630.0]),
            ],
            source: "ros-industrial/abb abb_irb120_support/urdf/irb120_3_58_macro.xacro <inertial> (mass, origin) placed at the joint positions of the same file".into(),
            estimated: false,
        }),
        // ros-industrial/universal_robot ur_description/config/ur5/physical_parameters.yaml:
        // upper_arm_mass 8.393, forearm_mass 2.275, wrist_1/2_mass 1.219, wrist_3_mass 0.1879;
        // upper_arm_cog z 0.2125 and forearm_cog z 0.11993 along the arm from the shoulder and
        // the elbow. At UR's q = 0 the arm lies along −x (a2 −425, a3 −392.25 mm) at the
        // shoulder height d1 = 89.159 mm. COM offsets along the joint axes (y in the URDF: no
        // torque about the parallel axes 2, 3) are dropped; the wrist masses sit at their
        // joints (their cog offsets, ≤ 111 mm along the wrist axes, dropped), wrist 3 at the
        // flange (z = d1 − d5).
        "ur5" => Some(MassTable {
            links: vec![
                lm("2", 8.393, [-212.5, 0.0, 89.159]),
                lm("3", 2.275, [-544.93, 0.0, 89.159]),
                lm("4", 1.219, [-817.25, 0.0, 89.159]),
                lm("5", 1.219, [-817.25, -109.15, 89.159]),
                lm("6", 0.1879, [-817.25, -191.45, -5.491]),
            ],
            source: "ros-industrial/universal_robot ur_description/config/ur5/physical_parameters.yaml (inertia_parameters: masses, center_of_mass along the arm)".into(),
            estimated: false,
        }),
        // ros-industrial/universal_robot ur_description/config/ur10/physical_parameters.yaml:
        // upper_arm_mass 12.93, forearm_mass 3.87, wrist_1/2_mass 1.96, wrist_3_mass 0.202;
        // upper_arm_cog z 0.38757, forearm_cog z 0.1984 along the arm (a2 −612, a3 −572.3 mm,
        // d1 127.3 mm); same simplifications as the UR5.
        "ur10" => Some(MassTable {
            links: vec![
                lm("2", 12.93, [-387.57, 0.0, 127.3]),
                lm("3", 3.87, [-810.4, 0.0, 127.3]),
                lm("4", 1.96, [-1184.3, 0.0, 127.3]),
                lm("5", 1.96, [-1184.3, -163.941, 127.3]),
                lm("6", 0.202, [-1184.3, -256.141, 11.6]),
            ],
            source: "ros-industrial/universal_robot ur_description/config/ur10/physical_parameters.yaml (inertia_parameters: masses, center_of_mass along the arm)".into(),
            estimated: false,
        }),
        _ => {
            let robot = crate::robots::ABB_ROBOTS.iter().find(|r| r.preset == name)?;
            let (_, mass) = DATASHEET_MASS_KG.iter().find(|(n, _)| *n == name)?;
            Some(estimate_from_datasheet(&robot.opw, *mass, robot.abb_name))
        }
    }
}

/// A table estimated from the data sheet's total mass: [`ESTIMATE_ARM_FRACTION`] of it moves
/// with joint 2 and is spread over the upper arm (c2), the forearm (|a2| + c3) and the wrist
/// (c4) in proportion to their lengths, each at the middle of its segment at q = 0 (ABB's zero:
/// upper arm vertical, forearm along +x).
pub fn estimate_from_datasheet(opw: &crate::robots::Opw, total_kg: f64, robot: &str) -> MassTable {
    let arm = ESTIMATE_ARM_FRACTION * total_kg;
    let fore = opw.a2_mm.abs() + opw.c3_mm;
    let sum = opw.c2_mm + fore + opw.c4_mm;
    let shoulder_z = opw.c1_mm;
    let wrist_z = opw.c1_mm + opw.c2_mm - opw.a2_mm;
    MassTable {
        links: vec![
            lm(
                "2",
                arm * opw.c2_mm / sum,
                [opw.a1_mm, 0.0, shoulder_z + opw.c2_mm / 2.0],
            ),
            lm(
                "3",
                arm * fore / sum,
                [opw.a1_mm + opw.c3_mm / 2.0, 0.0, wrist_z],
            ),
            lm(
                "5",
                arm * opw.c4_mm / sum,
                [opw.a1_mm + opw.c3_mm + opw.c4_mm / 2.0, 0.0, wrist_z],
            ),
        ],
        source: format!(
            "estimated: {robot} data-sheet mass {total_kg} kg, {:.0} % of it spread over upper arm, forearm and wrist by length (no URDF inertials)",
            100.0 * ESTIMATE_ARM_FRACTION
        ),
        estimated: true,
    }
}

impl MassTable {
    /// The table as stored in model and calibration files (`link_masses`).
    pub fn to_json(&self) -> Value {
        json!({
            "units": "kg; com_mm in the robot base frame with every joint at 0, mm",
            "source": self.source,
            "estimated": self.estimated,
            "links": self.links.iter().map(|l| json!({"link": l.link, "mass_kg": l.mass_kg, "com_mm": l.com_mm})).collect::<Vec<_>>(),
        })
    }

    /// Reads a `link_masses` object (see [`MassTable::to_json`]); errors name the key.
    pub fn from_json(v: &Value, key: &str) -> Result<MassTable, (String, String)> {
        let links_v = v.get("links").and_then(Value::as_array).ok_or_else(|| {
            (
                format!("{key}.links"),
                "missing or not an array of {\"link\", \"mass_kg\", \"com_mm\"}".to_string(),
            )
        })?;
        let mut links = Vec::new();
        for (i, l) in links_v.iter().enumerate() {
            let k = format!("{key}.links[{i}]");
            let link = l
                .get("link")
                .and_then(Value::as_str)
                .ok_or_else(|| (format!("{k}.link"), "missing link name".to_string()))?;
            let mass = l
                .get("mass_kg")
                .and_then(Value::as_f64)
                .filter(|m| m.is_finite() && *m >= 0.0)
                .ok_or_else(|| {
                    (
                        format!("{k}.mass_kg"),
                        "missing or not a mass ≥ 0 in kg".to_string(),
                    )
                })?;
            if mass > 10_000.0 {
                return Err((
                    format!("{k}.mass_kg"),
                    format!("{mass} kg for one link is beyond any arm: give kg, not g"),
                ));
            }
            let com = vec3(l.get("com_mm"), &format!("{k}.com_mm"))?;
            links.push(lm(link, mass, com));
        }
        Ok(MassTable {
            links,
            source: v
                .get("source")
                .and_then(Value::as_str)
                .unwrap_or("model file")
                .to_string(),
            estimated: v.get("estimated").and_then(Value::as_bool).unwrap_or(false),
        })
    }

    /// The table of a model or calibration document: its `link_masses` key, else the preset
    /// table of the robot it names; `None` when neither exists.
    pub fn of_document(doc: &Value) -> Result<Option<MassTable>, (String, String)> {
        if let Some(v) = doc.get("link_masses") {
            return MassTable::from_json(v, "link_masses").map(Some);
        }
        Ok(doc
            .get("robot")
            .and_then(Value::as_str)
            .and_then(preset_table))
    }
}

fn vec3(v: Option<&Value>, key: &str) -> Result<[f64; 3], (String, String)> {
    let a = v
        .and_then(Value::as_array)
        .filter(|a| a.len() == 3)
        .ok_or_else(|| (key.to_string(), "expected [x, y, z] in mm".to_string()))?;
    let mut out = [0.0; 3];
    for (k, x) in a.iter().enumerate() {
        out[k] = x.as_f64().filter(|x| x.is_finite()).ok_or_else(|| {
            (
                key.to_string(),
                "expected 3 finite numbers (mm)".to_string(),
            )
        })?;
    }
    Ok(out)
}

/// Where the torque of a compliance term comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum TorqueSource {
    /// Gravity torque of the links and the payload (transfers to other payloads).
    MassTable(MassTable),
    /// Torques of unit weights at points of the chain (calibration payload only).
    Basis,
}

/// A point of the chain carrying a unit weight of the torque basis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BasisPoint {
    /// The origin of the frame in which joint `k`'s rotation acts (0-based).
    Joint(usize),
    /// The flange (tool0) origin.
    Flange,
}

impl BasisPoint {
    fn name(self) -> String {
        match self {
            BasisPoint::Joint(k) => format!("joint{}", k + 1),
            BasisPoint::Flange => "flange".into(),
        }
    }

    fn parse(s: &str) -> Option<BasisPoint> {
        if s == "flange" {
            return Some(BasisPoint::Flange);
        }
        let k: usize = s.strip_prefix("joint")?.parse().ok()?;
        (1..=6).contains(&k).then(|| BasisPoint::Joint(k - 1))
    }
}

/// One compliance coefficient: the joint it deflects and its torque.
#[derive(Debug, Clone, PartialEq)]
pub struct Term {
    /// Joint index, 0-based (1 = joint 2).
    pub joint: usize,
    /// `None`: the gravity torque of the mass table; `Some`: a unit weight there.
    pub point: Option<BasisPoint>,
    /// Name for reports and files (`c2`, `c2@flange`).
    pub name: String,
}

#[derive(Debug, Clone, PartialEq)]
struct Body {
    /// Joint the body moves with (0-based).
    joint: usize,
    /// Centre of mass in the frame right after that joint's rotation, mm.
    com_local: Vector3<f64>,
    mass_kg: f64,
}

/// The torque side of a compliance model for one robot model: compiled chain of the nominal
/// parameters (base zeroed), bodies, terms.
#[derive(Debug, Clone, PartialEq)]
pub struct ComplianceModel {
    /// Per joint in chain order: (joint index, fixed transform before its rotation, angle offset).
    segments: Vec<(usize, Pose, f64)>,
    /// Chain position of each joint.
    order: [usize; 6],
    /// Joint whose rotation carries the flange, and the flange pose after it.
    flange: (usize, Pose),
    bodies: Vec<Body>,
    /// The terms, in coefficient order.
    pub terms: Vec<Term>,
    /// The torque source.
    pub source: TorqueSource,
}

/// Frames of one evaluation of the compiled chain.
struct Frames {
    /// Per joint: world axis of its rotation and a point on it (mm).
    axis: [(Vector3<f64>, Vector3<f64>); 6],
    /// Per joint: the frame right after its rotation.
    after: [Pose; 6],
    flange: Pose,
}

impl ComplianceModel {
    /// A compliance model of `joints` (0-based; e.g. `[1, 2]` for joints 2, 3) for `model`,
    /// with the gravity torques of `table` or, without one, the unit-weight basis.
    pub fn new(
        model: &Model,
        joints: &[usize],
        table: Option<&MassTable>,
    ) -> Result<ComplianceModel, String> {
        let mut params = model.nominal.clone();
        if let Ok(b) = base_params(model) {
            for i in b {
                params[i] = 0.0;
            }
        }
        let mut segments = Vec::new();
        let mut order = [usize::MAX; 6];
        let mut fixed = Pose::identity();
        let mut flange = None;
        let mut link_joint: Vec<(String, usize)> = Vec::new();
        for link in &model.links {
            for op in &link.ops {
                match op.joint {
                    Some(j) => {
                        if op.kind != OpKind::Rz {
                            return Err(format!(
                                "link '{}': joint {} is not an Rz op; compliance needs revolute joints about local z",
                                link.name,
                                j + 1
                            ));
                        }
                        order[j] = segments.len();
                        segments.push((j, fixed, params[op.param]));
                        fixed = Pose::identity();
                        link_joint.push((link.name.clone(), j));
                        if link.name == model.flange.link {
                            flange = Some((j, model.flange.pose()));
                        }
                    }
                    None => fixed.apply(op.kind, params[op.param]),
                }
            }
        }
        if order.contains(&usize::MAX) {
            return Err("the chain must have joints 1 to 6".into());
        }
        let flange = flange.ok_or("the flange link carries no joint")?;
        let mut cm = ComplianceModel {
            segments,
            order,
            flange,
            bodies: Vec::new(),
            terms: Vec::new(),
            source: TorqueSource::Basis,
        };
        for &j in joints {
            if j >= 6 {
                return Err(format!("joint {} does not exist (1 to 6)", j + 1));
            }
        }
        let zero = cm.frames(&[0.0; 6]);
        match table {
            Some(t) => {
                for l in &t.links {
                    let Some((_, j)) = link_joint.iter().find(|(n, _)| *n == l.link) else {
                        return Err(format!(
                            "link_masses: link '{}' is not a joint link of model '{}' (its links are {})",
                            l.link,
                            model.name,
                            link_joint
                                .iter()
                                .map(|(n, _)| n.as_str())
                                .collect::<Vec<_>>()
                                .join(", ")
                        ));
                    };
                    let com = Vector3::new(l.com_mm[0], l.com_mm[1], l.com_mm[2]);
                    cm.bodies.push(Body {
                        joint: *j,
                        com_local: zero.after[*j].inverse().transform_point(&com),
                        mass_kg: l.mass_kg,
                    });
                }
                for &j in joints {
                    cm.terms.push(Term {
                        joint: j,
                        point: None,
                        name: format!("c{}", j + 1),
                    });
                }
                cm.source = TorqueSource::MassTable(t.clone());
            }
            None => {
                for &j in joints {
                    for p in cm.basis_points(j, &zero) {
                        cm.terms.push(Term {
                            joint: j,
                            point: Some(p),
                            name: format!("c{}@{}", j + 1, p.name()),
                        });
                    }
                }
            }
        }
        Ok(cm)
    }

    /// Unit-weight points for joint `j`: the next joint's origin and the flange, when more than
    /// 20 mm off the axis of `j` and from each other at q = 0.
    fn basis_points(&self, j: usize, zero: &Frames) -> Vec<BasisPoint> {
        let (a, o) = zero.axis[j];
        let lever = |p: &Vector3<f64>| (p - o).cross(&a).norm();
        let mut out: Vec<(BasisPoint, Vector3<f64>)> = Vec::new();
        let next = self
            .segments
            .get(self.order[j] + 1)
            .map(|s| BasisPoint::Joint(s.0));
        let cands = next
            .into_iter()
            .chain([BasisPoint::Flange])
            .map(|p| (p, self.point(p, zero)));
        for (p, x) in cands {
            if lever(&x) > 20.0 && out.iter().all(|(_, y)| (x - y).norm() > 20.0) {
                out.push((p, x));
            }
        }
        out.into_iter().map(|(p, _)| p).collect()
    }

    fn point(&self, p: BasisPoint, f: &Frames) -> Vector3<f64> {
        match p {
            BasisPoint::Joint(k) => f.axis[k].1,
            BasisPoint::Flange => f.flange.t,
        }
    }

    fn frames(&self, q: &[f64; 6]) -> Frames {
        let mut f = Frames {
            axis: [(Vector3::zeros(), Vector3::zeros()); 6],
            after: [Pose::identity(); 6],
            flange: Pose::identity(),
        };
        let mut pose = Pose::identity();
        for &(j, fixed, offset) in &self.segments {
            pose = pose.compose(&fixed);
            f.axis[j] = (pose.r.column(2).into_owned(), pose.t);
            pose.apply(OpKind::Rz, offset + q[j]);
            f.after[j] = pose;
        }
        f.flange = f.after[self.flange.0].compose(&self.flange.1);
        f
    }

    /// True when the torques come from a mass table (the deflection follows the payload).
    pub fn transfers_payload(&self) -> bool {
        matches!(self.source, TorqueSource::MassTable(_))
    }

    /// Gravity torque about joint `j` (N·m) of a weight `mass_kg` at `p` (mm, base frame).
    fn torque(f: &Frames, j: usize, p: &Vector3<f64>, mass_kg: f64) -> f64 {
        let (a, o) = f.axis[j];
        let force = Vector3::new(0.0, 0.0, -mass_kg * GRAVITY_M_PER_S2);
        a.dot(&(p - o).cross(&force)) * 1e-3
    }

    /// Gravity torques (N·m) about every joint of the links (mass table) and the payload at
    /// joints `q`; zero without a table.
    pub fn gravity_torques(&self, q: &[f64; 6], payload: &Payload) -> [f64; 6] {
        let f = self.frames(q);
        self.torques_of(&f, payload, [true; 6])
    }

    /// The torques of the joints marked in `needed` (the others stay 0).
    fn torques_of(&self, f: &Frames, payload: &Payload, needed: [bool; 6]) -> [f64; 6] {
        let mut tau = [0.0; 6];
        if !self.transfers_payload() {
            return tau;
        }
        let cog = f.flange.transform_point(&Vector3::from(payload.cog_mm));
        // Moment arms need the first moments only: Σ m·p of the bodies beyond each joint.
        let mut moment = [Vector3::zeros(); 6];
        let mut mass = [0.0; 6];
        for b in &self.bodies {
            let k = self.order[b.joint];
            moment[k] += f.after[b.joint].transform_point(&b.com_local) * b.mass_kg;
            mass[k] += b.mass_kg;
        }
        for k in (0..5).rev() {
            let (m, w) = (moment[k + 1], mass[k + 1]);
            moment[k] += m;
            mass[k] += w;
        }
        for j in (0..6).filter(|&j| needed[j]) {
            let k = self.order[j];
            let mut t = 0.0;
            if mass[k] > 0.0 {
                t += Self::torque(f, j, &(moment[k] / mass[k]), mass[k]);
            }
            t += Self::torque(f, j, &cog, payload.mass_kg);
            tau[j] = t;
        }
        tau
    }

    /// The regressor of every term at joints `q` (N·m): the gravity torque of its joint, or the
    /// torque of a 1 kg weight at its basis point.
    pub fn regressors(&self, q: &[f64; 6], payload: &Payload, out: &mut [f64]) {
        let f = self.frames(q);
        let mut needed = [false; 6];
        for t in &self.terms {
            needed[t.joint] = true;
        }
        let tau = self.torques_of(&f, payload, needed);
        for (t, term) in self.terms.iter().enumerate() {
            out[t] = match term.point {
                None => tau[term.joint],
                Some(p) => Self::torque(&f, term.joint, &self.point(p, &f), 1.0),
            };
        }
    }

    /// Regressors of many poses, row-major (`m × terms`).
    pub fn regressor_matrix(&self, joints: &[[f64; 6]], payload: &Payload) -> Vec<f64> {
        let nt = self.terms.len();
        let mut out = vec![0.0; joints.len() * nt];
        for (i, q) in joints.iter().enumerate() {
            self.regressors(q, payload, &mut out[i * nt..(i + 1) * nt]);
        }
        out
    }

    /// Joint deflections (rad) for coefficients `coeffs` at joints `q` with `payload`.
    pub fn delta_q(&self, q: &[f64; 6], payload: &Payload, coeffs: &[f64]) -> [f64; 6] {
        let mut g = [0.0; 16];
        let nt = self.terms.len().min(16);
        self.regressors(q, payload, &mut g[..nt]);
        let mut d = [0.0; 6];
        for (t, term) in self.terms.iter().enumerate().take(nt) {
            d[term.joint] += coeffs[t] * g[t];
        }
        d
    }
}

/// Identified compliance: the model, the coefficients and the calibration's payload.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibratedCompliance {
    /// Torques and terms.
    pub model: ComplianceModel,
    /// Coefficient of each term, rad/(N·m).
    pub coefficients: Vec<f64>,
    /// Standard deviation of each coefficient, rad/(N·m) (when known).
    pub std_dev: Vec<Option<f64>>,
    /// The payload carried during the measurements.
    pub calibration_payload: Payload,
}

impl CalibratedCompliance {
    /// Joint deflections (rad) at commanded joints `q` carrying `payload`. A torque basis
    /// cannot transfer: it gives the calibration payload's deflection whatever `payload` is.
    pub fn delta_q(&self, q: &[f64; 6], payload: &Payload) -> [f64; 6] {
        let p = if self.model.transfers_payload() {
            payload
        } else {
            &self.calibration_payload
        };
        self.model.delta_q(q, p, &self.coefficients)
    }

    /// The deflected joints `q + Δq(q, payload)`.
    pub fn deflect(&self, q: &[f64; 6], payload: &Payload) -> [f64; 6] {
        let d = self.delta_q(q, payload);
        let mut out = *q;
        for k in 0..6 {
            out[k] += d[k];
        }
        out
    }

    /// The `compliance` section of a version-3 calibration file.
    pub fn to_json(&self) -> Value {
        let terms: Vec<Value> = self
            .model
            .terms
            .iter()
            .zip(&self.coefficients)
            .zip(&self.std_dev)
            .map(|((t, c), s)| {
                let mut m = serde_json::Map::new();
                m.insert("name".into(), json!(t.name));
                m.insert("joint".into(), json!(t.joint + 1));
                if let Some(p) = t.point {
                    m.insert("unit_weight_at".into(), json!(p.name()));
                }
                m.insert("coefficient_rad_per_nm".into(), json!(c));
                m.insert("std_dev_rad_per_nm".into(), json!(s));
                if t.point.is_none() && *c > 0.0 {
                    m.insert("stiffness_nm_per_rad".into(), json!(1.0 / c));
                }
                Value::Object(m)
            })
            .collect();
        let mut m = serde_json::Map::new();
        m.insert(
            "model".into(),
            json!(if self.model.transfers_payload() {
                "gravity torque of link_masses and the payload: q_j + c_j * tau_j(q, payload), tau in N*m about joint j, gravity -z of the robot base frame"
            } else {
                "torque basis (unit weights, no mass table): q_j + sum c * tau_unit(q); applies the calibration payload's deflection only"
            }),
        );
        m.insert("gravity_m_per_s2".into(), json!(GRAVITY_M_PER_S2));
        m.insert("terms".into(), Value::Array(terms));
        m.insert(
            "calibration_payload".into(),
            self.calibration_payload.to_json(),
        );
        if let TorqueSource::MassTable(t) = &self.model.source {
            m.insert("link_masses".into(), t.to_json());
        }
        Value::Object(m)
    }

    /// Reads the `compliance` section of a calibration document for `model`; errors give the
    /// key and the message.
    pub fn from_json(v: &Value, model: &Model) -> Result<CalibratedCompliance, (String, String)> {
        let key = "compliance";
        let table = match v.get("link_masses") {
            Some(t) => Some(MassTable::from_json(t, "compliance.link_masses")?),
            None => None,
        };
        let terms_v = v.get("terms").and_then(Value::as_array).ok_or_else(|| {
            (
                format!("{key}.terms"),
                "missing or not an array of terms".to_string(),
            )
        })?;
        let mut joints = Vec::new();
        let mut coeffs = Vec::new();
        let mut std = Vec::new();
        let mut points = Vec::new();
        for (i, t) in terms_v.iter().enumerate() {
            let k = format!("{key}.terms[{i}]");
            let j = t
                .get("joint")
                .and_then(Value::as_u64)
                .filter(|j| (1..=6).contains(j))
                .ok_or_else(|| {
                    (
                        format!("{k}.joint"),
                        "not a joint number 1 to 6".to_string(),
                    )
                })? as usize;
            let c = t
                .get("coefficient_rad_per_nm")
                .and_then(Value::as_f64)
                .filter(|c| c.is_finite() && c.abs() < 1e-2)
                .ok_or_else(|| {
                    (
                        format!("{k}.coefficient_rad_per_nm"),
                        "missing, not finite, or beyond 1e-2 rad/(N·m) (100 N·m/rad: no robot joint is that soft)".to_string(),
                    )
                })?;
            let point = match t.get("unit_weight_at") {
                None => None,
                Some(p) => Some(p.as_str().and_then(BasisPoint::parse).ok_or_else(|| {
                    (
                        format!("{k}.unit_weight_at"),
                        "expected \"jointK\" (K 1 to 6) or \"flange\"".to_string(),
                    )
                })?),
            };
            if point.is_some() == table.is_some() {
                return Err((
                    k.clone(),
                    "a term has unit_weight_at exactly when the section has no link_masses"
                        .to_string(),
                ));
            }
            if !joints.contains(&(j - 1)) {
                joints.push(j - 1);
            }
            points.push((j - 1, point));
            coeffs.push(c);
            std.push(t.get("std_dev_rad_per_nm").and_then(Value::as_f64));
        }
        let payload = Payload::from_json(
            v.get("calibration_payload").unwrap_or(&Value::Null),
            "compliance.calibration_payload",
        )?;
        let mut cm = ComplianceModel::new(model, &joints, table.as_ref())
            .map_err(|e| (key.to_string(), e))?;
        // The file's terms, in the file's order (the basis the calibration chose).
        cm.terms = points
            .iter()
            .map(|&(j, p)| Term {
                joint: j,
                point: p,
                name: match p {
                    None => format!("c{}", j + 1),
                    Some(p) => format!("c{}@{}", j + 1, p.name()),
                },
            })
            .collect();
        Ok(CalibratedCompliance {
            model: cm,
            coefficients: coeffs,
            std_dev: std,
            calibration_payload: payload,
        })
    }
}

/// Settings of the compliance stage.
#[derive(Debug, Clone)]
pub struct ComplianceOptions {
    /// Joints to model, 0-based (`[1, 2]` for `--compliance j2,j3`).
    pub joints: Vec<usize>,
    /// The measuring tool's payload during the measurements.
    pub payload: Payload,
    /// Folds of the admission test.
    pub folds: usize,
    /// Orientation rows' weight, mm per rad (full-pose data).
    pub mm_per_rad: f64,
    /// Weight the orientation rows by 1/σ of the data instead (as `calibrate --weight-by-std`;
    /// positions are weighted by their σ whenever the data has them, as in the calibration).
    pub weight_by_std: bool,
    /// Levenberg-Marquardt settings.
    pub lm: LmOptions,
}

/// One row of the admission table: k-fold cross-validated error of a set of modelled joints.
#[derive(Debug, Clone, Serialize)]
pub struct CvRow {
    /// Joints modelled (1-based; empty: geometric only).
    pub joints: Vec<usize>,
    /// Pooled held-out position errors over the folds, mm.
    pub held_out: ErrorStats,
    /// The set the test chose.
    pub chosen: bool,
}

/// The result of the compliance stage.
#[derive(Debug, Clone)]
pub struct ComplianceFit {
    /// Every requested term (the admitted ones are in `calibrated`).
    pub requested: ComplianceModel,
    /// The admission table (geometric only first).
    pub cv: Vec<CvRow>,
    /// Folds used (0 when too few poses: nothing admitted).
    pub folds: usize,
    /// The admitted compliance, `None` when cross-validation admitted none.
    pub calibrated: Option<CalibratedCompliance>,
    /// Geometric parameters fitted together with the admitted terms (device frame); the
    /// calibration's own when none is admitted.
    pub params: Vec<f64>,
    /// Every requested term fitted (whatever the test admitted): name, coefficient and its
    /// standard deviation, rad/(N·m) — the evidence for or against each term.
    pub all_terms: Vec<(String, f64, Option<f64>)>,
    /// Information matrix over the model's parameters at the joint fit, the coefficients
    /// marginalised (`None` when nothing was admitted: the calibration's own applies).
    pub information: Option<nalgebra::DMatrix<f64>>,
    /// Training residuals of the geometric calibration, mm.
    pub residual_geometric: ErrorStats,
    /// … and with the admitted terms, mm.
    pub residual: ErrorStats,
}

struct Rows<'a> {
    model: &'a Model,
    data: &'a PoseData<'a>,
    terms: Vec<(usize, usize, usize)>,
    regressors: Vec<f64>,
    mm_per_rad: f64,
    per_pose: Option<Vec<f64>>,
}

impl Rows<'_> {
    fn problem(&self) -> PoseProblem<'_> {
        PoseProblem {
            model: self.model,
            pre: Pose::identity(),
            joints: self.data.joints,
            measured: self.data.measured,
            sigma: self.data.sigma,
            orientation: self.data.orientations.map(|o| OrientationData {
                measured: o,
                weight: self.mm_per_rad,
                per_pose: self.per_pose.as_deref(),
            }),
            tools: None,
            compliance: Some(ComplianceRows {
                terms: &self.terms,
                regressors: &self.regressors,
            }),
        }
    }
}

fn subset_rows(d: &PoseData<'_>, idx: &[usize]) -> crate::calibration::PoseSet {
    crate::calibration::PoseSet::pick(d, idx)
}

/// Parameter indices in the extended vector of every term (after the model's parameters).
fn term_columns(model: &Model, cm: &ComplianceModel) -> Vec<(usize, usize, usize)> {
    let n = model.n_params();
    cm.terms
        .iter()
        .enumerate()
        .map(|(t, term)| {
            let theta = model
                .ops()
                .find(|o| o.joint == Some(term.joint))
                .map(|o| o.param)
                .unwrap_or(0);
            (term.joint, theta, n + t)
        })
        .collect()
}

/// Fits the geometric parameters `free` plus the terms `active` of `cm` on `data`, from
/// `start` (extended vector, coefficients last).
#[allow(clippy::too_many_arguments)]
fn fit_terms(
    model: &Model,
    cm: &ComplianceModel,
    data: &PoseData<'_>,
    payload: &Payload,
    start: &[f64],
    free: &[usize],
    active: &[usize],
    opts: &ComplianceOptions,
    std_dev: bool,
) -> LmResult {
    let rows = Rows {
        model,
        data,
        terms: term_columns(model, cm),
        regressors: cm.regressor_matrix(data.joints, payload),
        mm_per_rad: opts.mm_per_rad,
        // The calibration's weights: 1/σ of the orientation angles with --weight-by-std.
        per_pose: match (opts.weight_by_std, data.sigma_rot) {
            (true, Some(sr)) => Some(
                sr.iter()
                    .map(|s| 1.0 / (s.norm_squared() / 3.0).sqrt())
                    .collect(),
            ),
            _ => None,
        },
    };
    let n = model.n_params();
    let mut set: Vec<usize> = free.to_vec();
    set.extend(active.iter().map(|t| n + t));
    let lm = LmOptions { std_dev, ..opts.lm };
    levenberg_marquardt_pose(&rows.problem(), start, &set, &lm)
}

/// Position residual distances (mm) of `data` for the extended `params` of `cm` (device frame).
pub fn residual_distances(
    model: &Model,
    cm: &ComplianceModel,
    params: &[f64],
    data: &PoseData<'_>,
    payload: &Payload,
) -> Vec<f64> {
    let rows = Rows {
        model,
        data,
        terms: term_columns(model, cm),
        regressors: cm.regressor_matrix(data.joints, payload),
        mm_per_rad: 1.0,
        per_pose: None,
    };
    rows.problem()
        .residuals(params)
        .0
        .iter()
        .map(|r| r.norm())
        .collect()
}

/// Held-out position errors of a calibration with (or without) compliance on `data` (mm).
pub fn held_out(
    model: &Model,
    params: &[f64],
    compliance: Option<&CalibratedCompliance>,
    data: &PoseData<'_>,
    payload: &Payload,
) -> ErrorStats {
    let d: Vec<f64> = data
        .joints
        .iter()
        .zip(data.measured)
        .map(|(q, m)| {
            let q = match compliance {
                Some(c) => c.deflect(q, payload),
                None => *q,
            };
            (m - model.fk(params, &q).t).norm()
        })
        .collect();
    ErrorStats::from_distances(&d)
}

/// The compliance stage after a geometric calibration `cal` on `data` (its training rows):
/// k-fold admission of the requested joints, then one fit of the kept geometric parameters with
/// the admitted coefficients. Several reflectors per pose are not supported.
pub fn fit(
    cal: &Calibration,
    data: &PoseData<'_>,
    table: Option<&MassTable>,
    opts: &ComplianceOptions,
) -> Result<ComplianceFit, CalibrationError> {
    if !cal.extra_names.is_empty() {
        return Err(CalibrationError::Input(
            "--compliance works with one reflector per pose (no 'point' column) for now".into(),
        ));
    }
    let model = &cal.model;
    let cm = ComplianceModel::new(model, &opts.joints, table).map_err(CalibrationError::Input)?;
    if cm.terms.is_empty() {
        return Err(CalibrationError::Input(
            "the torque basis has no term for the requested joints (every point lies on their axes)"
                .into(),
        ));
    }
    let nt = cm.terms.len();
    let mut start = cal.params.clone();
    start.extend(std::iter::repeat_n(0.0, nt));
    let free = cal.reduced.free.clone();
    // Subsets of the requested joints (all terms of a joint together), geometric only first.
    let nj = opts.joints.len();
    let mut subsets: Vec<Vec<usize>> = (0..(1usize << nj))
        .map(|mask| {
            (0..nj)
                .filter(|b| mask & (1 << b) != 0)
                .map(|b| opts.joints[b])
                .collect()
        })
        .collect();
    subsets.sort_by_key(|s| s.len());
    let active_of = |joints: &[usize]| -> Vec<usize> {
        (0..nt)
            .filter(|&t| joints.contains(&cm.terms[t].joint))
            .collect()
    };
    let (group, n_groups) = pose_groups(data.joints);
    let k = opts.folds;
    let mut cv = Vec::new();
    let mut chosen: Vec<usize> = Vec::new();
    let folds = if k >= 2 && n_groups >= 2 * k { k } else { 0 };
    if folds > 0 {
        let parts: Vec<(crate::calibration::PoseSet, crate::calibration::PoseSet)> = (0..folds)
            .map(|f| {
                let (te, tr): (Vec<usize>, Vec<usize>) =
                    (0..data.len()).partition(|&i| group[i] % folds == f);
                (subset_rows(data, &tr), subset_rows(data, &te))
            })
            .collect();
        use rayon::prelude::*;
        let rows: Vec<ErrorStats> = subsets
            .par_iter()
            .map(|s| {
                let active = active_of(s);
                let mut d = Vec::new();
                for (tr, te) in &parts {
                    let r = fit_terms(
                        model,
                        &cm,
                        &tr.view(),
                        &opts.payload,
                        &start,
                        &free,
                        &active,
                        opts,
                        false,
                    );
                    d.extend(residual_distances(
                        model,
                        &cm,
                        &r.params,
                        &te.view(),
                        &opts.payload,
                    ));
                }
                ErrorStats::from_distances(&d)
            })
            .collect();
        let best = (0..rows.len())
            .min_by(|&a, &b| rows[a].rms_mm.total_cmp(&rows[b].rms_mm))
            .unwrap_or(0);
        // Admitted only when strictly better than geometric only (row 0).
        let pick = if rows[best].rms_mm < rows[0].rms_mm {
            best
        } else {
            0
        };
        chosen = subsets[pick].clone();
        for (i, (s, e)) in subsets.iter().zip(rows).enumerate() {
            cv.push(CvRow {
                joints: s.iter().map(|j| j + 1).collect(),
                held_out: e,
                chosen: i == pick,
            });
        }
    }
    let d_geo = residual_distances(model, &cm, &start, data, &opts.payload);
    let residual_geometric = ErrorStats::from_distances(&d_geo);
    let n = model.n_params();
    let all: Vec<usize> = (0..nt).collect();
    let full = fit_terms(
        model,
        &cm,
        data,
        &opts.payload,
        &start,
        &free,
        &all,
        opts,
        true,
    );
    let all_terms: Vec<(String, f64, Option<f64>)> = (0..nt)
        .map(|t| {
            let sd = full
                .free
                .iter()
                .position(|&p| p == n + t)
                .and_then(|pos| full.std_dev.as_ref().map(|s| s[pos]));
            (cm.terms[t].name.clone(), full.params[n + t], sd)
        })
        .collect();
    if chosen.is_empty() {
        return Ok(ComplianceFit {
            requested: cm,
            cv,
            folds,
            all_terms,
            information: None,
            calibrated: None,
            params: cal.params.clone(),
            residual_geometric,
            residual: residual_geometric,
        });
    }
    let active = active_of(&chosen);
    let r = fit_terms(
        model,
        &cm,
        data,
        &opts.payload,
        &start,
        &free,
        &active,
        opts,
        true,
    );
    let residual = ErrorStats::from_distances(&residual_distances(
        model,
        &cm,
        &r.params,
        data,
        &opts.payload,
    ));
    let mut kept = cm.clone();
    kept.terms = active.iter().map(|&t| cm.terms[t].clone()).collect();
    let coefficients: Vec<f64> = active.iter().map(|&t| r.params[n + t]).collect();
    let std_dev: Vec<Option<f64>> = active
        .iter()
        .map(|&t| {
            let pos = r.free.iter().position(|&p| p == n + t)?;
            r.std_dev.as_ref().map(|s| s[pos])
        })
        .collect();
    // Information over the geometric parameters with the coefficients marginalised (Schur
    // complement I_gg − I_gc I_cc⁻¹ I_cg), at the joint fit: what compensation propagates.
    let information = {
        let rows = Rows {
            model,
            data,
            terms: term_columns(model, &kept),
            regressors: kept.regressor_matrix(data.joints, &opts.payload),
            mm_per_rad: opts.mm_per_rad,
            per_pose: None,
        };
        let mut p = r.params[..n].to_vec();
        p.extend(&coefficients);
        crate::identification::pose_information_matrix(&rows.problem(), &p, r.free.len()).and_then(
            |info| {
                let k = coefficients.len();
                let igg = info.view((0, 0), (n, n)).into_owned();
                let igc = info.view((0, n), (n, k)).into_owned();
                let icc = info.view((n, n), (k, k)).into_owned();
                let inv = icc.try_inverse()?;
                let m = &igg - &igc * inv * igc.transpose();
                let m = (&m + m.transpose()) * 0.5;
                Some(m)
            },
        )
    };
    Ok(ComplianceFit {
        requested: cm,
        cv,
        folds,
        all_terms,
        information,
        calibrated: Some(CalibratedCompliance {
            model: kept,
            coefficients,
            std_dev,
            calibration_payload: opts.payload,
        }),
        params: r.params[..n].to_vec(),
        residual_geometric,
        residual,
    })
}

/// Parses `j2,j3` (or `2,3`) into 0-based joints.
pub fn parse_joints(s: &str) -> Result<Vec<usize>, String> {
    let mut out = Vec::new();
    for p in s.split(',').map(str::trim) {
        let n = p.strip_prefix(['j', 'J']).unwrap_or(p);
        let j: usize = n
            .parse()
            .ok()
            .filter(|j| (2..=3).contains(j))
            .ok_or_else(|| {
                format!(
                    "'{p}': the compliance model covers joints j2 and j3 (give j2,j3, j2 or j3)"
                )
            })?;
        if out.contains(&(j - 1)) {
            return Err(format!("'{p}' is given twice"));
        }
        out.push(j - 1);
    }
    Ok(out)
}

/// Parses `c2,c3` (rad/(N·m)) for `simulate --compliance-rad-per-nm`.
pub fn parse_coefficients(s: &str) -> Result<[f64; 2], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 2 {
        return Err(format!(
            "takes 2 comma-separated coefficients c2,c3 in rad/(N·m) (e.g. 1.14e-5,2.64e-5), got '{s}'"
        ));
    }
    let mut v = [0.0; 2];
    for (k, p) in parts.iter().enumerate() {
        v[k] = p
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite() && *x >= 0.0 && *x < 1e-2)
            .ok_or_else(|| {
                format!("'{p}' is not a coefficient in [0, 1e-2) rad/(N·m) (ABB's IRB 1200: 1.14e-5, 2.64e-5)")
            })?;
    }
    Ok(v)
}

/// A truth with compliance for simulation: the mass table of `model` (or an error), joints 2, 3
/// with coefficients `c` (rad/(N·m)), carrying `payload`.
pub fn simulated_truth(
    model: &Model,
    table: &MassTable,
    c: [f64; 2],
    payload: Payload,
) -> Result<CalibratedCompliance, String> {
    let cm = ComplianceModel::new(model, &[1, 2], Some(table))?;
    Ok(CalibratedCompliance {
        model: cm,
        coefficients: c.to_vec(),
        std_dev: vec![None, None],
        calibration_payload: payload,
    })
}

/// Writes the compliance stage into a calibration document: with admitted terms the
/// `compliance` section and version [`crate::model_file::COMPLIANCE_FORMAT_VERSION`]; always
/// the admission table (`compliance_test`).
pub fn write_into(doc: &mut Value, fit: &ComplianceFit, payload_note: &str) {
    if let Some(c) = &fit.calibrated {
        doc["version"] = json!(crate::model_file::COMPLIANCE_FORMAT_VERSION);
        doc["compliance"] = c.to_json();
    }
    doc["compliance_test"] = json!({
        "description": "k-fold cross-validation over distinct poses of the modelled joints (held-out position errors, mm); a set is admitted only when it beats geometric only",
        "folds": fit.folds,
        "requested": fit.requested.terms.iter().map(|t| t.name.clone()).collect::<Vec<_>>(),
        "table": fit.cv,
        "all_terms_fitted": fit.all_terms.iter().map(|(n, c, s)| json!({"name": n, "coefficient_rad_per_nm": c, "std_dev_rad_per_nm": s})).collect::<Vec<_>>(),
        "residual_geometric_mm": fit.residual_geometric,
        "residual_mm": fit.residual,
        "payload": payload_note,
    });
}

/// Stiffness `1/c` (N·m/rad) and its standard deviation `σ_c / c²` of a coefficient.
pub fn stiffness(c: f64, sigma: Option<f64>) -> (f64, Option<f64>) {
    (1.0 / c, sigma.map(|s| s / (c * c)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn payloads_beyond_any_robot_are_refused_with_the_unit_named() {
        assert!(Payload::parse("5,0,0,120").is_ok());
        assert!(Payload::parse("2500,0,0,0").is_ok(), "the limit itself");
        let e = Payload::parse("1e300,0,0,0").unwrap_err();
        assert!(e.contains("is the unit kg"), "{e}");
        let e = Payload::parse("5,0,0,12000").unwrap_err();
        assert!(
            e.contains("12000 mm") && e.contains("is the unit mm"),
            "{e}"
        );
        assert_eq!(implausible_payload(2500.0, [0.0, 6000.0, 8000.0]), None);
    }
}
