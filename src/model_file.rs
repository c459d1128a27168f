//! Model and calibration files (JSON, SPEC §9).
//!
//! The file is self-describing: `links` (ops with parameter names and joint markers), `nominal`
//! and, for a calibration, `parameters` (full values: nominal + identified deviation, mm and
//! rad) and `identified`. `flange`, `measurement_tool_mm` and `joint_limits_deg` complete the
//! model. A file with `links` + `nominal` and no identification is a *model file*. Further keys
//! (statistics, removal steps, provenance) may be added freely; the contract keys keep their
//! meaning. Errors name the file and the JSON key.
//!
//! Beyond the syntax a file is checked for unit slips and contradictions: angles beyond 2π
//! ("looks like degrees"), lengths beyond 10 m, a joint's `Rz` without its joint number, and a
//! `measurement_tool_mm` that disagrees with the nominal link-6 translations. The rule (ABB's
//! tool0 convention, SPEC §2.2): `[px6, py6, pz6] = flange.offset_mm + Rz(flange.rz_deg) ·
//! measurement_tool_mm` — with `rz_deg` 180, `px6 = −tx`, `py6 = −ty`, `pz6 = flange + tz`: the
//! nominal link-6 translations include the flange and the tool. [`model_warnings`] adds what
//! loads but is suspicious (DH between parallel axes, a flange inside the base at q = 0).

use crate::kinematics::{Flange, Link, Model, Op, OpKind};
use serde_json::{Map, Value, json};
use std::path::Path;

/// The `format` value of calibration files.
pub const CALIBRATION_FORMAT: &str = "rapidfix-calibration";
/// The `format` value of model files.
pub const MODEL_FORMAT: &str = "rapidfix-model";
/// The version of model and calibration files this rapidfix writes and reads.
///
/// Version 2 (ABB's tool0 convention, SPEC §2.2): `flange.rz_deg` turns the last link frame into
/// tool0, and `measurement_tool_mm` is in tool0 coordinates. Version 1 files read the link-6
/// frame as tool0 (cf6 two quadrants off on ABB robots) and are refused, never converted.
pub const FORMAT_VERSION: u64 = 2;

/// The version of calibration files that carry joint compliance (a `compliance` section,
/// [`crate::compliance`]). Files without compliance are still written as version 2, so readers
/// that know version 2 only keep reading them; a version-2 reader refuses version 3, which it
/// could not apply (it would compensate without the deflection). This rapidfix reads both, and
/// refuses a version-2 file with a `compliance` key.
pub const COMPLIANCE_FORMAT_VERSION: u64 = 3;

/// An error in a model or calibration file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {}{message}", key.as_ref().map(|k| format!("key '{k}': ")).unwrap_or_default())]
pub struct ModelFileError {
    /// File name as given.
    pub file: String,
    /// JSON key path (`links[2].ops[0].op`), when the error is in one value.
    pub key: Option<String>,
    /// What is wrong and what to do.
    pub message: String,
}

/// A loaded model or calibration file.
#[derive(Debug, Clone)]
pub struct LoadedModel {
    /// The model (nominal values from `nominal`).
    pub model: Model,
    /// Full parameter values (`parameters`), for a calibration file.
    pub parameters: Option<Vec<f64>>,
    /// Names of identified parameters (`identified`), for a calibration file.
    pub identified: Option<Vec<String>>,
    /// The whole document, for keys beyond the contract.
    pub document: Value,
}

/// The model part of the SPEC §9 document (`links`, `nominal`, `flange`, …), without `format`.
pub fn model_sections(model: &Model) -> Map<String, Value> {
    let links: Vec<Value> = model
        .links
        .iter()
        .map(|l| {
            let ops: Vec<Value> = l
                .ops
                .iter()
                .map(|o| {
                    let mut m = Map::new();
                    m.insert("op".into(), json!(o.kind.name()));
                    m.insert("param".into(), json!(model.param_names[o.param]));
                    if let Some(j) = o.joint {
                        m.insert("joint".into(), json!(j + 1));
                    }
                    Value::Object(m)
                })
                .collect();
            json!({"name": l.name, "ops": ops})
        })
        .collect();
    let mut out = Map::new();
    out.insert("robot".into(), json!(model.name));
    out.insert("links".into(), Value::Array(links));
    out.insert("nominal".into(), params_object(model, &model.nominal));
    out.insert(
        "flange".into(),
        json!({
            "link": model.flange.link,
            "offset_mm": model.flange.offset_mm,
            "rz_deg": round_deg(model.flange.rz_rad.to_degrees()),
        }),
    );
    out.insert(
        "measurement_tool_mm".into(),
        json!(model.measurement_tool_mm),
    );
    let limits: Vec<Value> = model
        .joint_limits_rad
        .iter()
        .map(|(a, b)| json!([round_deg(a.to_degrees()), round_deg(b.to_degrees())]))
        .collect();
    out.insert("joint_limits_deg".into(), Value::Array(limits));
    out
}

fn round_deg(v: f64) -> f64 {
    (v * 1e9).round() / 1e9
}

/// `{"name": value, …}` in chain order.
pub fn params_object(model: &Model, values: &[f64]) -> Value {
    let mut m = Map::new();
    for (n, v) in model.param_names.iter().zip(values) {
        m.insert(n.clone(), json!(v));
    }
    Value::Object(m)
}

/// A model file document (`format: rapidfix-model`).
pub fn model_document(model: &Model) -> Value {
    let mut m = Map::new();
    m.insert("format".into(), json!(MODEL_FORMAT));
    m.insert("version".into(), json!(FORMAT_VERSION));
    m.extend(model_sections(model));
    Value::Object(m)
}

/// Reads a model or calibration file.
pub fn load(path: &Path) -> Result<LoadedModel, ModelFileError> {
    let file = path.display().to_string();
    parse_text(&read_text(path, &file)?, &file)
}

/// The text of the file at `path` (named `file` in messages).
fn read_text(path: &Path, file: &str) -> Result<String, ModelFileError> {
    std::fs::read_to_string(path).map_err(|e| ModelFileError {
        file: file.to_string(),
        key: None,
        message: format!("cannot read the file: {e}"),
    })
}

/// A model or calibration document from its JSON text ([`load`] without the reading).
fn parse_text(text: &str, file: &str) -> Result<LoadedModel, ModelFileError> {
    let doc: Value = serde_json::from_str(text).map_err(|e| ModelFileError {
        file: file.to_string(),
        key: None,
        message: format!(
            "not valid JSON at line {}, column {}: {e}",
            e.line(),
            e.column()
        ),
    })?;
    from_document(doc, file)
}

/// Builds a model (and the calibration values, if any) from a parsed document.
pub fn from_document(doc: Value, file: &str) -> Result<LoadedModel, ModelFileError> {
    let err = |key: &str, message: String| ModelFileError {
        file: file.to_string(),
        key: if key.is_empty() {
            None
        } else {
            Some(key.to_string())
        },
        message,
    };
    let obj = doc.as_object().ok_or_else(|| {
        err(
            "",
            "expected a JSON object with 'links' and 'nominal'".into(),
        )
    })?;
    if let Some(f) = obj.get("format") {
        let f = f.as_str().unwrap_or("");
        if f != CALIBRATION_FORMAT && f != MODEL_FORMAT {
            return Err(err(
                "format",
                format!("'{f}' is not '{CALIBRATION_FORMAT}' or '{MODEL_FORMAT}'"),
            ));
        }
    }
    match obj.get("version") {
        Some(v) if v.as_u64() == Some(FORMAT_VERSION) => {
            if obj.contains_key("compliance") {
                return Err(err(
                    "compliance",
                    format!(
                        "a version-{FORMAT_VERSION} file cannot carry joint compliance: files with a 'compliance' section are version {COMPLIANCE_FORMAT_VERSION}; re-run `rapidfix calibrate --compliance`"
                    ),
                ));
            }
        }
        Some(v) if v.as_u64() == Some(COMPLIANCE_FORMAT_VERSION) => {}
        Some(v) if v.as_u64() == Some(1) => {
            return Err(err(
                "version",
                "this is a version-1 file, which read the chain's link-6 frame as ABB's tool0 (half a turn off about z: cf6 two quadrants wrong, lateral tool offsets mirrored); rapidfix reads version 2 only and does not convert: re-run `rapidfix calibrate` for a calibration, or start a model again from `rapidfix model show NAME`".into(),
            ));
        }
        Some(v) => {
            return Err(err(
                "version",
                format!(
                    "{v} is not a version this rapidfix reads ({FORMAT_VERSION}, or {COMPLIANCE_FORMAT_VERSION} with joint compliance)"
                ),
            ));
        }
        None => {
            return Err(err(
                "version",
                format!(
                    "missing: add \"version\": {FORMAT_VERSION} (and say where tool0 is with \"flange\": {{\"link\": \"6\", \"offset_mm\": [0, 0, 65], \"rz_deg\": 180}} for an ABB robot)"
                ),
            ));
        }
    }
    let links_v = obj
        .get("links")
        .and_then(Value::as_array)
        .ok_or_else(|| err("links", "missing or not an array of links".into()))?;
    let nominal_v = obj
        .get("nominal")
        .and_then(Value::as_object)
        .ok_or_else(|| {
            err(
                "nominal",
                "missing or not an object of parameter values".into(),
            )
        })?;
    let mut names: Vec<String> = Vec::new();
    let mut links = Vec::new();
    let mut joints_seen = Vec::new();
    for (li, lv) in links_v.iter().enumerate() {
        let name = lv
            .get("name")
            .and_then(Value::as_str)
            .ok_or_else(|| err(&format!("links[{li}].name"), "missing link name".into()))?;
        let ops_v = lv.get("ops").and_then(Value::as_array).ok_or_else(|| {
            err(
                &format!("links[{li}].ops"),
                "missing or not an array".into(),
            )
        })?;
        let mut ops = Vec::new();
        for (oi, ov) in ops_v.iter().enumerate() {
            let key = format!("links[{li}].ops[{oi}]");
            let opname = ov.get("op").and_then(Value::as_str).unwrap_or("");
            let kind = OpKind::from_name(opname).ok_or_else(|| {
                err(
                    &format!("{key}.op"),
                    format!("unknown op '{opname}'; use one of Tx Ty Tz Rx Ry Rz"),
                )
            })?;
            let pname = ov
                .get("param")
                .and_then(Value::as_str)
                .ok_or_else(|| err(&format!("{key}.param"), "missing parameter name".into()))?;
            if names.iter().any(|n| n == pname) {
                return Err(err(
                    &format!("{key}.param"),
                    format!("parameter '{pname}' is used twice; every op needs its own name"),
                ));
            }
            let joint = match ov.get("joint") {
                None | Some(Value::Null) => None,
                Some(j) => {
                    let j = j.as_u64().filter(|j| (1..=6).contains(j)).ok_or_else(|| {
                        err(
                            &format!("{key}.joint"),
                            "joint must be a number from 1 to 6".into(),
                        )
                    })? as usize;
                    if kind != OpKind::Rz {
                        return Err(err(
                            &format!("{key}.joint"),
                            "only an Rz op can carry a (revolute) joint variable".into(),
                        ));
                    }
                    if joints_seen.contains(&j) {
                        return Err(err(
                            &format!("{key}.joint"),
                            format!("joint {j} appears twice"),
                        ));
                    }
                    joints_seen.push(j);
                    Some(j - 1)
                }
            };
            ops.push(Op {
                kind,
                param: names.len(),
                joint,
            });
            names.push(pname.to_string());
        }
        links.push(Link {
            name: name.to_string(),
            ops,
        });
    }
    check_joint_ops(&links, &names, &joints_seen, &err)?;
    joints_seen.sort_unstable();
    if joints_seen != [1, 2, 3, 4, 5, 6] {
        return Err(err(
            "links",
            format!(
                "the chain must mark joints 1 to 6 exactly once each (found {joints_seen:?}): rapidfix models 6-joint arms and reads q1..q6 from the measurements; put \"joint\": k on the Rz op of each joint link"
            ),
        ));
    }
    let values_of = |key: &str, map: &Map<String, Value>| -> Result<Vec<f64>, ModelFileError> {
        names
            .iter()
            .map(|n| {
                map.get(n)
                    .and_then(Value::as_f64)
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| {
                        err(
                            &format!("{key}.{n}"),
                            format!("missing or not a finite number: give the value of parameter '{n}' (mm or rad)"),
                        )
                    })
            })
            .collect()
    };
    let nominal = values_of("nominal", nominal_v)?;
    for k in nominal_v.keys() {
        if !names.contains(k) {
            return Err(err(
                &format!("nominal.{k}"),
                "no op in 'links' uses this parameter".into(),
            ));
        }
    }
    let limits = match obj.get("joint_limits_deg") {
        None => {
            return Err(err(
                "joint_limits_deg",
                "missing: give 6 pairs [min, max] in degrees (the robot's data sheet); compensation checks every target against them".into(),
            ));
        }
        Some(v) => {
            let arr = v.as_array().filter(|a| a.len() == 6).ok_or_else(|| {
                err(
                    "joint_limits_deg",
                    "expected 6 pairs [min, max] in degrees".into(),
                )
            })?;
            arr.iter()
                .enumerate()
                .map(|(i, p)| {
                    let a = p.get(0).and_then(Value::as_f64);
                    let b = p.get(1).and_then(Value::as_f64);
                    match (a, b) {
                        (Some(a), Some(b)) if a < b => Ok((a.to_radians(), b.to_radians())),
                        _ => Err(err(
                            &format!("joint_limits_deg[{i}]"),
                            "expected [min, max] in degrees with min < max".into(),
                        )),
                    }
                })
                .collect::<Result<Vec<_>, _>>()?
        }
    };
    let flange = match obj.get("flange") {
        None => {
            return Err(err(
                "flange",
                "missing: say where the robot's flange (tool0) is, e.g. {\"link\": \"6\", \"offset_mm\": [0, 0, 65], \"rz_deg\": 180} for an ABB IRB 140 (tool0 is link 6 turned half a turn about z); without it every tool and target would be off by the flange".into(),
            ));
        }
        Some(f) => {
            let link = f
                .get("link")
                .and_then(Value::as_str)
                .ok_or_else(|| err("flange.link", "missing link name".into()))?;
            if !links.iter().any(|l| l.name == link) {
                return Err(err("flange.link", format!("no link named '{link}'")));
            }
            let rz_deg = f
                .get("rz_deg")
                .and_then(Value::as_f64)
                .filter(|v| v.is_finite() && v.abs() <= 360.0)
                .ok_or_else(|| {
                    err(
                        "flange.rz_deg",
                        "missing or not a number of degrees in [-360, 360]: the rotation about z from the last link frame to the flange frame (180 on ABB robots, 0 when the table's last frame is the flange)".into(),
                    )
                })?;
            Flange {
                link: link.to_string(),
                offset_mm: vec3(f.get("offset_mm"), "flange.offset_mm", &err)?,
                rz_rad: rz_deg.to_radians(),
            }
        }
    };
    let tool = match obj.get("measurement_tool_mm") {
        None => [0.0; 3],
        v => vec3(v, "measurement_tool_mm", &err)?,
    };
    let model = Model {
        name: obj
            .get("robot")
            .and_then(Value::as_str)
            .unwrap_or("custom")
            .to_string(),
        links,
        param_names: names.clone(),
        nominal,
        joint_limits_rad: limits,
        flange,
        measurement_tool_mm: tool,
    };
    let parameters = match obj.get("parameters") {
        None => None,
        Some(v) => {
            let map = v
                .as_object()
                .ok_or_else(|| err("parameters", "not an object of parameter values".into()))?;
            Some(values_of("parameters", map)?)
        }
    };
    let identified = match obj.get("identified") {
        None => None,
        Some(v) => {
            let arr = v
                .as_array()
                .ok_or_else(|| err("identified", "not an array of parameter names".into()))?;
            let mut out = Vec::new();
            for (i, n) in arr.iter().enumerate() {
                let n = n
                    .as_str()
                    .filter(|n| names.iter().any(|m| m == n))
                    .ok_or_else(|| {
                        err(
                            &format!("identified[{i}]"),
                            "not a parameter name of 'links'".into(),
                        )
                    })?;
                out.push(n.to_string());
            }
            Some(out)
        }
    };
    check_model(&model, parameters.as_deref(), &err)?;
    Ok(LoadedModel {
        model,
        parameters,
        identified,
        document: doc,
    })
}

/// Largest |length| a model file may hold, mm (10 m: beyond any arm; a larger value is a unit
/// error, µm for mm, say).
pub const MAX_LENGTH_MM: f64 = 10_000.0;
/// Largest |angle| a model file may hold, rad (2π: a larger value is almost surely degrees).
pub const MAX_ANGLE_RAD: f64 = 2.0 * std::f64::consts::PI;
/// How closely the link-6 translations must agree with `measurement_tool_mm`, mm.
pub const TOOL_AGREEMENT_MM: f64 = 1e-6;

/// A joint that no op carries (`joint` key missing on its `Rz`): the error names the op that
/// looks like it (parameter `thetaK`, or the first `Rz` of the link named `K`).
fn check_joint_ops(
    links: &[Link],
    names: &[String],
    joints_seen: &[usize],
    err: &dyn Fn(&str, String) -> ModelFileError,
) -> Result<(), ModelFileError> {
    for k in 1..=6usize {
        if joints_seen.contains(&k) {
            continue;
        }
        let theta = format!("theta{k}");
        let found = links.iter().enumerate().find_map(|(li, l)| {
            l.ops.iter().enumerate().find_map(|(oi, o)| {
                let looks = o.joint.is_none()
                    && o.kind == OpKind::Rz
                    && (names[o.param] == theta
                        || (l.name == k.to_string()
                            && l.ops.iter().position(|x| x.kind == OpKind::Rz) == Some(oi)));
                looks.then_some((li, oi, &names[o.param], &l.name))
            })
        });
        if let Some((li, oi, p, lname)) = found {
            return Err(err(
                &format!("links[{li}].ops[{oi}].joint"),
                format!(
                    "the chain must mark joints 1 to 6 exactly once each, and no op carries joint {k}: this Rz op ('{p}' of link '{lname}') has no joint number; add \"joint\": {k} to it"
                ),
            ));
        }
    }
    Ok(())
}

/// The model-file checks beyond the syntax (errors name the JSON key):
///
/// - every angle parameter (rotation op) within ±2π — a larger one "looks like degrees";
/// - every length parameter, the flange offset and the measuring tool within ±10 m;
/// - `measurement_tool_mm` agrees with the nominal link-6 translations under ABB's tool0
///   convention (SPEC §2.2): `[px6, py6, pz6] = Flange::link_from_tool0(measurement_tool_mm)`
///   `= flange.offset_mm + Rz(flange.rz_deg) · measurement_tool_mm`; with `rz_deg` 180:
///   `px6 = −tx`, `py6 = −ty`, `pz6 = flange + tz`. An absent `measurement_tool_mm` is 0, 0, 0:
///   the link-6 translations are then the flange offset itself.
fn check_model(
    model: &Model,
    parameters: Option<&[f64]>,
    err: &dyn Fn(&str, String) -> ModelFileError,
) -> Result<(), ModelFileError> {
    for (section, values) in [
        ("nominal", Some(&model.nominal[..])),
        ("parameters", parameters),
    ] {
        let Some(values) = values else { continue };
        for (i, &v) in values.iter().enumerate() {
            let name = &model.param_names[i];
            let key = format!("{section}.{name}");
            if model.is_length(i) {
                if v.abs() > MAX_LENGTH_MM {
                    return Err(err(
                        &key,
                        format!(
                            "{v} mm is beyond 10 m: lengths are in mm (check the unit of '{name}')"
                        ),
                    ));
                }
            } else if v.abs() > MAX_ANGLE_RAD {
                return Err(err(
                    &key,
                    format!(
                        "{v} rad is beyond 2π: this looks like degrees; angles in model files are radians ({v}° is {} rad)",
                        v.to_radians()
                    ),
                ));
            }
        }
    }
    for (key, v) in [
        ("flange.offset_mm", model.flange.offset_mm),
        ("measurement_tool_mm", model.measurement_tool_mm),
    ] {
        if v.iter().any(|x| x.abs() > MAX_LENGTH_MM) {
            return Err(err(key, format!("{v:?} is beyond 10 m: lengths are in mm")));
        }
    }
    if let Ok(idx) = model.tcp_translation_params() {
        let want = model.flange.link_from_tool0(model.measurement_tool_mm);
        let have = idx.map(|i| model.nominal[i]);
        if (0..3).any(|k| (want[k] - have[k]).abs() > TOOL_AGREEMENT_MM) {
            let n = idx.map(|i| model.param_names[i].as_str());
            let tool0 = model.flange.tool0_from_link(have);
            let clean = |v: [f64; 3]| {
                v.map(|x| {
                    if x.abs() < 1e-9 {
                        0.0
                    } else {
                        (x * 1e9).round() / 1e9
                    }
                })
            };
            return Err(err(
                "measurement_tool_mm",
                format!(
                    "{:?} disagrees with the link-6 translations nominal {}, {}, {} = {:?} mm: under ABB's tool0 convention they are flange.offset_mm + Rz(flange.rz_deg) · measurement_tool_mm (with rz_deg 180: {} = −tx, {} = −ty, {} = flange + tz), here {:?}; set nominal {}, {}, {} to that, or measurement_tool_mm to {:?}",
                    model.measurement_tool_mm,
                    n[0],
                    n[1],
                    n[2],
                    clean(have),
                    n[0],
                    n[1],
                    n[2],
                    clean(want),
                    n[0],
                    n[1],
                    n[2],
                    clean(tool0)
                ),
            ));
        }
    }
    Ok(())
}

/// The flange at q = 0 is "inside the base" when it lies in the column around joint 1's axis of
/// radius this fraction of the arm's reach (the sum of its link translations up to the flange),
/// from this fraction of the reach below joint 1's frame up to the height of joint 2.
pub const INSIDE_BASE_FRACTION: f64 = 0.1;

/// Warnings about a model that loads but is probably not what its author meant: a DH link
/// between parallel axes ([`Model::continuity_warnings`]), and a nominal q = 0 pose whose
/// flange lies inside the base (in the column around joint 1 up to joint 2, see
/// [`INSIDE_BASE_FRACTION`]: a joint offset or a sign is likely wrong).
pub fn model_warnings(model: &Model) -> Vec<String> {
    let mut out = model.continuity_warnings();
    // Frames in which the first two joints act, at q = 0, and the reach up to the flange.
    let mut pose = crate::kinematics::Pose::identity();
    let mut joint_frames = Vec::new();
    let mut reach = 0.0;
    for link in &model.links {
        for op in &link.ops {
            if op.joint.is_some() {
                joint_frames.push(pose);
            }
            let v = model.nominal[op.param];
            if !op.kind.is_rotation() && !joint_frames.is_empty() && link.name != model.flange.link
            {
                reach += v.abs();
            }
            pose.apply(op.kind, v);
        }
    }
    let f = &model.flange.offset_mm;
    reach += (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
    let (Some(j1), Some(j2)) = (joint_frames.first(), joint_frames.get(1)) else {
        return out;
    };
    let q = vec![0.0; 6];
    let flange = model.flange_pose(&model.nominal, &q).t;
    let axis = j1.r.column(2).into_owned();
    let rel = flange - j1.t;
    let height = rel.dot(&axis);
    let radial = (rel - axis * height).norm();
    let h2 = (j2.t - j1.t).dot(&axis);
    let r = INSIDE_BASE_FRACTION * reach;
    if reach > 0.0 && radial < r && height >= -r && height <= h2.max(r) {
        out.push(format!(
            "at q = 0 the flange is {radial:.1} mm from joint 1's axis at height {height:.1} mm (joint 2 is at {h2:.1} mm): it would sit inside the base (within {:.0} % of the arm's reach {reach:.1} mm of the axis, below joint 2); check the joint offsets (theta) and the signs of the table",
            INSIDE_BASE_FRACTION * 100.0,
        ));
    }
    out
}

fn vec3(
    v: Option<&Value>,
    key: &str,
    err: &dyn Fn(&str, String) -> ModelFileError,
) -> Result<[f64; 3], ModelFileError> {
    let a = v
        .and_then(Value::as_array)
        .filter(|a| a.len() == 3)
        .ok_or_else(|| err(key, "expected [x, y, z] in mm".into()))?;
    let mut out = [0.0; 3];
    for (i, x) in a.iter().enumerate() {
        out[i] = x
            .as_f64()
            .filter(|v| v.is_finite())
            .ok_or_else(|| err(key, "expected [x, y, z] in mm".into()))?;
    }
    Ok(out)
}

/// True when the file at `path` exists and is not a rapidfix calibration (so it must not be
/// overwritten by one).
pub fn is_foreign_file(path: &Path) -> bool {
    if !path.exists() {
        return false;
    }
    let Ok(text) = std::fs::read_to_string(path) else {
        return true;
    };
    let Ok(v) = serde_json::from_str::<Value>(&text) else {
        return true;
    };
    v.get("format").and_then(Value::as_str) != Some(CALIBRATION_FORMAT)
}

/// The calibration document of SPEC §9: the model sections, `parameters` (full values, device
/// frame), `identified`, plus `statistics` and `removal_steps`; `extra` keys (provenance …)
/// are appended.
pub fn calibration_document(
    cal: &crate::calibration::Calibration,
    extra: Map<String, Value>,
) -> Value {
    let model = &cal.model;
    let mut m = Map::new();
    m.insert("format".into(), json!(CALIBRATION_FORMAT));
    m.insert("version".into(), json!(FORMAT_VERSION));
    m.extend(model_sections(model));
    m.insert("parameters".into(), params_object(model, &cal.params));
    let identified: Vec<&str> = cal
        .reduced
        .free
        .iter()
        .filter(|&&i| i < model.n_params())
        .map(|&i| model.param_names[i].as_str())
        .collect();
    m.insert("identified".into(), json!(identified));
    let mut std = Map::new();
    if let Some(sd) = &cal.reduced.std_dev {
        for (&p, s) in cal.reduced.free.iter().zip(sd) {
            std.insert(cal.param_name(p).to_string(), json!(s));
        }
    }
    if !cal.point_names.is_empty() {
        // Several reflectors (SPEC §9): each point's flange → reflector offset; the model's own
        // TCP translation is the first point's.
        let mut tools = Map::new();
        for (name, off) in cal.point_offsets() {
            tools.insert(name, json!(off));
        }
        m.insert("measurement_tools_mm".into(), Value::Object(tools));
        let free_extra: Vec<&str> = cal
            .reduced
            .free
            .iter()
            .filter(|&&i| i >= model.n_params())
            .map(|&i| cal.param_name(i))
            .collect();
        m.insert("identified_reflector_offsets".into(), json!(free_extra));
    }
    m.insert("parameter_std_dev".into(), Value::Object(std));
    if let Some(info) = &cal.information {
        let rows: Vec<Value> = (0..info.nrows())
            .map(|r| Value::Array((0..info.ncols()).map(|c| json!(info[(r, c)])).collect()))
            .collect();
        m.insert(
            "information_matrix".into(),
            json!({
                "description": "J^T W J / s^2 over all parameters (order of 'nominal'), units 1/mm^2, 1/(mm rad), 1/rad^2; for uncertainty propagation with a prior",
                "params": model.param_names,
                "matrix": rows,
            }),
        );
    }
    m.insert(
        "statistics".into(),
        json!({
            "units": "mm (orientation_*_deg: degrees)",
            "before_registered_nominal": cal.before,
            "after": cal.reduced.final_error(),
            "lm_iterations": cal.reduced.iterations,
            "lm_termination": cal.reduced.termination,
            "lm_history": cal.reduced.history,
            "condition_number": cal.analysis.final_k,
            "orientation_before_deg": cal.before_orientation_deg,
            "orientation_after_deg": cal.after_orientation_deg,
            "weighting": cal.weighting,
        }),
    );
    m.insert("removal_steps".into(), json!(cal.table));
    m.extend(extra);
    Value::Object(m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robots;

    #[test]
    fn preset_round_trips_through_a_model_file() {
        for name in robots::PRESETS {
            let m = robots::preset(name).unwrap();
            let back = from_document(model_document(&m), "x.json").unwrap().model;
            assert_eq!(back, m);
        }
    }

    #[test]
    fn bad_files_name_the_key() {
        let mut doc = model_document(&robots::irb140());
        doc["links"][1]["ops"][2]["op"] = json!("Tq");
        let e = from_document(doc, "m.json").unwrap_err();
        assert_eq!(e.key.as_deref(), Some("links[1].ops[2].op"));
        assert!(e.to_string().contains("unknown op 'Tq'"));
        let mut doc = model_document(&robots::irb140());
        doc["nominal"].as_object_mut().unwrap().remove("px2");
        let e = from_document(doc, "m.json").unwrap_err();
        assert_eq!(e.key.as_deref(), Some("nominal.px2"));
    }
}

/// Largest deviation from nominal a calibrated length may have, mm: real robots differ by
/// about 1 mm; more is a wrong or damaged file, not a calibration.
pub const MAX_LENGTH_DEVIATION_MM: f64 = 50.0;
/// … and an angle, rad (5.7°).
pub const MAX_ANGLE_DEVIATION_RAD: f64 = 0.1;

/// A calibration file (`format: rapidfix-calibration`, version 2) read and checked: the
/// model, the calibrated parameters, the identified names and the information matrix, every
/// key present and consistent. `compensate` uses nothing else.
#[derive(Debug, Clone)]
pub struct CalibrationFile {
    /// The model (nominal values from `nominal`).
    pub model: Model,
    /// Calibrated parameter values (`parameters`), device frame.
    pub parameters: Vec<f64>,
    /// Names of the identified parameters (`identified`).
    pub identified: Vec<String>,
    /// `information_matrix.matrix` over the model's parameters, in model order.
    pub information: nalgebra::DMatrix<f64>,
    /// Joint compliance (version 3 files with a `compliance` section).
    pub compliance: Option<crate::compliance::CalibratedCompliance>,
    /// The whole document.
    pub document: Value,
}

impl CalibrationFile {
    /// Reads and checks a calibration file: format, version, model keys (`flange`,
    /// `joint_limits_deg` …), `parameters` (plausible for the robot), `identified` and
    /// `information_matrix`. Errors name the file and the key.
    pub fn load(path: &Path) -> Result<CalibrationFile, ModelFileError> {
        Ok(Self::load_with_bytes(path)?.0)
    }

    /// [`CalibrationFile::load`], also giving the file's bytes, read once: what a caller hashes
    /// (the compensation mark) is what was parsed.
    pub fn load_with_bytes(path: &Path) -> Result<(CalibrationFile, Vec<u8>), ModelFileError> {
        let file = path.display().to_string();
        let text = read_text(path, &file)?;
        let calibration = Self::from_loaded(parse_text(&text, &file)?, &file)?;
        Ok((calibration, text.into_bytes()))
    }

    /// [`CalibrationFile::load`] on a parsed document.
    pub fn from_document(doc: Value, file: &str) -> Result<CalibrationFile, ModelFileError> {
        Self::from_loaded(from_document(doc, file)?, file)
    }

    fn from_loaded(loaded: LoadedModel, file: &str) -> Result<CalibrationFile, ModelFileError> {
        let err = |key: &str, message: String| ModelFileError {
            file: file.to_string(),
            key: Some(key.to_string()),
            message,
        };
        let doc = loaded.document;
        match doc.get("format").and_then(Value::as_str) {
            Some(CALIBRATION_FORMAT) => {}
            other => {
                return Err(err(
                    "format",
                    format!(
                        "expected \"{CALIBRATION_FORMAT}\", found {other:?}; give a file written by `rapidfix calibrate`"
                    ),
                ));
            }
        }
        let model = loaded.model;
        let parameters = loaded.parameters.ok_or_else(|| {
            err(
                "parameters",
                "missing: a calibration holds the calibrated value of every parameter; re-run `rapidfix calibrate`".into(),
            )
        })?;
        let identified = loaded.identified.ok_or_else(|| {
            err(
                "identified",
                "missing: the names of the identified parameters; re-run `rapidfix calibrate`"
                    .into(),
            )
        })?;
        check_plausible(&model, &parameters).map_err(|(key, m)| err(&key, m))?;
        let information = information_matrix(&doc, &model).map_err(|(key, m)| err(&key, m))?;
        let compliance = match doc.get("compliance") {
            None if doc.get("version").and_then(Value::as_u64)
                == Some(COMPLIANCE_FORMAT_VERSION) =>
            {
                return Err(err(
                    "compliance",
                    format!(
                        "missing: a version-{COMPLIANCE_FORMAT_VERSION} calibration carries joint compliance; re-run `rapidfix calibrate`"
                    ),
                ));
            }
            None => None,
            Some(c) => Some(
                crate::compliance::CalibratedCompliance::from_json(c, &model)
                    .map_err(|(key, m)| err(&key, m))?,
            ),
        };
        Ok(CalibrationFile {
            model,
            parameters,
            identified,
            information,
            compliance,
            document: doc,
        })
    }
}

/// Refuses calibrated parameters absurdly far from nominal (the registration of the
/// measuring device, theta1/pz1 and the measuring tool's seat may be anything).
fn check_plausible(model: &Model, params: &[f64]) -> Result<(), (String, String)> {
    let mut free: Vec<usize> = crate::calibration::base_params(model)
        .map(|b| b.to_vec())
        .unwrap_or_default();
    if let Some(link1) = model.links.get(1)
        && link1.ops.len() >= 2
    {
        free.extend([link1.ops[0].param, link1.ops[1].param]);
    }
    free.extend(model.tcp_translation_params().unwrap_or_default());
    for (i, (&v, &n)) in params.iter().zip(&model.nominal).enumerate() {
        if free.contains(&i) {
            continue;
        }
        let d = v - n;
        let (limit, unit) = if model.is_length(i) {
            (MAX_LENGTH_DEVIATION_MM, "mm")
        } else {
            (MAX_ANGLE_DEVIATION_RAD, "rad")
        };
        if !d.is_finite() || d.abs() > limit {
            return Err((
                format!("parameters.{}", model.param_names[i]),
                format!(
                    "{v} {unit} is {d:+.3e} {unit} from nominal {n} (more than {limit} {unit}): not a calibration of this robot; check the file, or re-run `rapidfix calibrate`"
                ),
            ));
        }
    }
    Ok(())
}

/// The `information_matrix` over the model's parameters: required, named like the model's
/// parameters, square, finite, symmetric and positive semi-definite.
fn information_matrix(
    doc: &Value,
    model: &Model,
) -> Result<nalgebra::DMatrix<f64>, (String, String)> {
    let fix = "re-run `rapidfix calibrate`";
    let Some(im) = doc.get("information_matrix") else {
        return Err((
            "information_matrix".into(),
            format!(
                "missing: compensation propagates the calibration's uncertainty from it; {fix}"
            ),
        ));
    };
    let n = model.n_params();
    let names: Option<Vec<&str>> = im
        .get("params")
        .and_then(Value::as_array)
        .and_then(|v| v.iter().map(Value::as_str).collect());
    let model_names: Vec<&str> = model.param_names.iter().map(String::as_str).collect();
    if names.as_deref() != Some(model_names.as_slice()) {
        return Err((
            "information_matrix.params".into(),
            format!("must list the model's {n} parameters in model order; {fix}"),
        ));
    }
    let Some(rows) = im.get("matrix").and_then(Value::as_array) else {
        return Err((
            "information_matrix.matrix".into(),
            format!("missing or not an array; {fix}"),
        ));
    };
    if rows.len() != n {
        return Err((
            "information_matrix.matrix".into(),
            format!("{} rows, the model has {n} parameters; {fix}", rows.len()),
        ));
    }
    let mut m = nalgebra::DMatrix::zeros(n, n);
    for (i, row) in rows.iter().enumerate() {
        let vals: Option<Vec<f64>> = row
            .as_array()
            .filter(|r| r.len() == n)
            .and_then(|r| r.iter().map(Value::as_f64).collect());
        let Some(vals) = vals.filter(|v| v.iter().all(|x| x.is_finite())) else {
            return Err((
                format!("information_matrix.matrix[{i}]"),
                format!("must be {n} finite numbers; {fix}"),
            ));
        };
        for (j, v) in vals.into_iter().enumerate() {
            m[(i, j)] = v;
        }
    }
    let scale = m.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    for i in 0..n {
        for j in 0..i {
            if (m[(i, j)] - m[(j, i)]).abs() > 1e-9 * scale {
                return Err((
                    "information_matrix.matrix".into(),
                    format!("not symmetric (entries [{i}][{j}] and [{j}][{i}] differ); {fix}"),
                ));
            }
        }
        if m[(i, i)] < 0.0 {
            return Err((
                format!("information_matrix.matrix[{i}][{i}]"),
                format!(
                    "negative diagonal entry (an information matrix is positive semi-definite); {fix}"
                ),
            ));
        }
    }
    let min_eig = m.clone().symmetric_eigenvalues().min();
    if min_eig < -1e-9 * scale {
        return Err((
            "information_matrix.matrix".into(),
            format!("not positive semi-definite (eigenvalue {min_eig:.3e}); {fix}"),
        ));
    }
    Ok(m)
}
