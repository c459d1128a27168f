//! Compensating every robtarget of a RAPID program (SPEC §6–7).
//!
//! For each robtarget literal: find the (tool, work object) it is used with, build the intended
//! TCP pose in the robot base frame `uframe · oframe · target` and the tool `tframe`, run Pose
//! Redefinition, and produce the edits that replace only its numbers. Then *verify what is
//! written*: the written numbers, rounded to the controller's single precision, go through the
//! nominal IK with the written confdata and the calibrated forward model, and must land on the
//! intended pose within the tolerance.
//!
//! Left unchanged (and reported): zero-quaternion placeholders, targets no move instruction
//! uses (unless a default tool/wobj is given), jointtargets (joint space). Failed (reported with
//! the reason): unreachable, beyond the joint limits, not converging, a configuration change at a
//! singularity, several different tool/wobj pairs, an undeclared tool or work object, a
//! stationary tool or a moving work object (not supported), confdata that is not a whole number
//! or names a quadrant the joint never reaches, a quaternion whose norm is far from 1.

use super::uncertainty::Uncertainty;
use super::{Compensated, Compensator, PoseError, ToolSpec, describe_singularity};
use crate::compliance::Payload;
use crate::ik::{ConfData, IkError, SingularityThresholds};
use crate::kinematics::Pose;
use crate::rapid::{self, Edit, Edits, Program, RobTarget, normalize_quaternion};
use crate::stats::ErrorStats;
use nalgebra::Vector3;
use rayon::prelude::*;
use serde::Serialize;
use std::sync::Arc;

/// Settings of a program compensation.
#[derive(Debug, Clone)]
pub struct ProgramOptions {
    /// Tool for targets that no move instruction uses (`--tool`); `None` leaves them unchanged.
    pub default_tool: Option<String>,
    /// Work object for such targets (`--wobj`, default `wobj0`).
    pub default_wobj: Option<String>,
    /// Warn when the propagated 1σ TCP uncertainty exceeds this, mm.
    pub uncertainty_warn_mm: f64,
    /// Warn near singularities.
    pub singularity: SingularityThresholds,
    /// What a target with a connected external axis means.
    pub external_axes: ExternalAxes,
    /// The controller's world → robot base transform (MOC.cfg's base frame; `--base-frame`):
    /// targets and work objects given in world are taken as `base⁻¹ · uframe · oframe ·
    /// target`. Identity for a robot whose base is the world frame.
    pub base_frame: Pose,
    /// Payload for every tool (`--payload`), instead of each tooldata's loaddata; only used
    /// when the calibration has joint compliance.
    pub payload: Option<Payload>,
    /// Set when the robot's base moves with a track or gantry (MOC.cfg
    /// `-base_frame_coordinated`): every target a move reaches fails, with this reason.
    pub moving_base: Option<String>,
}

impl Default for ProgramOptions {
    fn default() -> Self {
        ProgramOptions {
            default_tool: None,
            default_wobj: None,
            uncertainty_warn_mm: 0.25,
            singularity: SingularityThresholds::default(),
            external_axes: ExternalAxes::Refuse,
            base_frame: Pose::identity(),
            payload: None,
            moving_base: None,
        }
    }
}

/// How targets whose external axes are connected (a value other than 9E9) are treated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ExternalAxes {
    /// Fail them: a track, gantry or positioner moves the robot's base or the work object
    /// with the axis, which a static correction of the robot's own pose cannot follow.
    #[default]
    Refuse,
    /// The user states the axes drive units that carry neither the robot nor the work object
    /// (a tool changer, a separate station): compensate, and say so per target.
    FixedBase,
}

/// An external-axis value at or above this (9E9 and its spellings) means "not connected".
const EXTAX_NOT_CONNECTED: f64 = 8.99e9;

/// The connected external axes of a target, as `"a = 1200"` items.
pub fn connected_external_axes(target: &RobTarget) -> Vec<String> {
    target
        .extax_values()
        .iter()
        .zip(["a", "b", "c", "d", "e", "f"])
        .filter(|(v, _)| v.abs() < EXTAX_NOT_CONNECTED)
        .map(|(v, name)| format!("{name} = {v}"))
        .collect()
}

/// What happened to one target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// Corrected and verified.
    Compensated,
    /// Left unchanged on purpose (placeholder, unused).
    Unchanged,
    /// Could not be compensated; the reason says why.
    Failed,
}

/// The report of one robtarget literal.
#[derive(Debug, Clone, Serialize)]
pub struct TargetReport {
    /// `name`, `name{i}` or `<inline>`.
    pub label: String,
    /// Line and column of the literal.
    pub line: usize,
    /// Column of the literal's `[`.
    pub column: usize,
    /// Tool used (as written; the name is shared with the module's usages, not copied per
    /// target).
    #[serde(serialize_with = "shared_name")]
    pub tool: Option<Arc<str>>,
    /// Work object used (as written; `wobj0` when none).
    #[serde(serialize_with = "shared_name")]
    pub wobj: Option<Arc<str>>,
    /// Outcome.
    pub status: Status,
    /// Why it was left unchanged or failed.
    pub reason: Option<String>,
    /// Predicted error of the uncompensated target on the real robot: position mm.
    pub before_mm: Option<f64>,
    /// … and orientation, degrees.
    pub before_deg: Option<f64>,
    /// Verified residual of the written target against the calibrated model: position mm.
    pub after_mm: Option<f64>,
    /// … and orientation, degrees.
    pub after_deg: Option<f64>,
    /// Pose Redefinition iterations.
    pub iterations: Option<usize>,
    /// Smallest distance of a joint from its limit, degrees.
    pub limit_margin_deg: Option<f64>,
    /// Distances from the singularities, in words.
    pub singularity: Option<SingularityDistances>,
    /// Propagated 1σ 3-D position uncertainty at the TCP, mm.
    pub uncertainty_mm: Option<f64>,
    /// Predicted gravity deflection of the real TCP at the compensated joints with the tool's
    /// payload, mm (calibrations with joint compliance only).
    pub deflection_mm: Option<f64>,
    /// The deflection's share of the correction: `deflection_mm / before_mm`.
    pub deflection_share: Option<f64>,
    /// The written confdata differs from the programmed one.
    pub conf_changed: bool,
    /// Warnings.
    pub warnings: Vec<String>,
}

/// A shared name serialised as the string it holds.
fn shared_name<S: serde::Serializer>(name: &Option<Arc<str>>, s: S) -> Result<S::Ok, S::Error> {
    name.as_deref().serialize(s)
}

impl TargetReport {
    /// A report of `target` with nothing decided yet (status `Failed`, no reason).
    pub(crate) fn blank(target: &RobTarget) -> TargetReport {
        TargetReport {
            label: target.label(),
            line: target.line(),
            column: target.column(),
            tool: None,
            wobj: None,
            status: Status::Failed,
            reason: None,
            before_mm: None,
            before_deg: None,
            after_mm: None,
            after_deg: None,
            iterations: None,
            limit_margin_deg: None,
            singularity: None,
            uncertainty_mm: None,
            deflection_mm: None,
            deflection_share: None,
            conf_changed: false,
            warnings: Vec::new(),
        }
    }
}

/// Distances of a solution from the singular configurations.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct SingularityDistances {
    /// |q5|, degrees from the wrist singularity.
    pub wrist_deg: f64,
    /// Distance of the wrist centre from the axis-1 line, mm.
    pub shoulder_mm: f64,
    /// Degrees from the stretched/folded elbow.
    pub elbow_deg: f64,
}

impl SingularityDistances {
    /// From an IK solution's singularity measures.
    pub fn of(s: &crate::ik::Singularity) -> SingularityDistances {
        SingularityDistances {
            wrist_deg: s.wrist_sin_q5.clamp(0.0, 1.0).asin().to_degrees(),
            shoulder_mm: s.shoulder_mm,
            elbow_deg: s.elbow_sin.clamp(0.0, 1.0).asin().to_degrees(),
        }
    }
}

/// The result of compensating a program.
#[derive(Debug, Clone, Serialize)]
pub struct ProgramReport {
    /// File name.
    pub file: String,
    /// One entry per robtarget literal, in source order.
    pub targets: Vec<TargetReport>,
    /// Jointtargets found (left as they are).
    pub jointtargets: usize,
    /// Program-wide warnings (PDispOn …).
    pub warnings: Vec<String>,
    /// The edits that produce the corrected module (failed targets have none), in source
    /// order, in the lists they were collected in ([`rapid::collect_edits`]).
    #[serde(skip)]
    pub edits: Edits,
}

/// Counts and error statistics of a report.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// Robtarget literals.
    pub targets: usize,
    /// Compensated and verified.
    pub compensated: usize,
    /// Left unchanged.
    pub unchanged: usize,
    /// Failed.
    pub failed: usize,
    /// Jointtargets (left as they are).
    pub jointtargets: usize,
    /// Predicted position error before, mm, over the compensated targets.
    pub before: ErrorStats,
    /// Verified position residual after, mm.
    pub after: ErrorStats,
    /// Largest orientation error before, degrees.
    pub before_max_deg: f64,
    /// Largest orientation residual after, degrees.
    pub after_max_deg: f64,
    /// Largest propagated uncertainty, mm.
    pub uncertainty_max_mm: f64,
}

impl ProgramReport {
    /// Counts and statistics.
    pub fn summary(&self) -> Summary {
        // One pass per figure over the compensated targets, one buffer for the two statistics
        // (on 100,000 targets the per-figure vectors were fresh pages each).
        let done = || {
            self.targets
                .iter()
                .filter(|t| t.status == Status::Compensated)
        };
        let mut col: Vec<f64> = Vec::new();
        let mut stats = |f: fn(&TargetReport) -> Option<f64>| {
            col.clear();
            col.extend(done().filter_map(f));
            ErrorStats::from_distances(&col)
        };
        let (before, after) = (stats(|t| t.before_mm), stats(|t| t.after_mm));
        let maxf = |f: fn(&TargetReport) -> Option<f64>| done().filter_map(f).fold(0.0, f64::max);
        Summary {
            targets: self.targets.len(),
            compensated: done().count(),
            unchanged: self
                .targets
                .iter()
                .filter(|t| t.status == Status::Unchanged)
                .count(),
            failed: self
                .targets
                .iter()
                .filter(|t| t.status == Status::Failed)
                .count(),
            jointtargets: self.jointtargets,
            before,
            after,
            before_max_deg: maxf(|t| t.before_deg),
            after_max_deg: maxf(|t| t.after_deg),
            uncertainty_max_mm: maxf(|t| t.uncertainty_mm),
        }
    }
}

/// A RAPID pose as a rigid transform (quaternion normalised).
fn pose_of(p: &rapid::Pose) -> Result<Pose, String> {
    let t = p.trans.map(|n| n.value);
    let q = p.rot.map(|n| n.value);
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if t.iter().chain(q.iter()).any(|v| !v.is_finite()) {
        return Err("its pose has a non-finite number".into());
    }
    if (norm - 1.0).abs() > MAX_QUATERNION_NORM_DEVIATION {
        return Err(format!(
            "its quaternion has norm {norm:.6e}, not an orientation; write a normalised quaternion (e.g. [1,0,0,0]: axes along the parent frame's)"
        ));
    }
    Ok(Pose::from_translation_quaternion(
        Vector3::new(t[0], t[1], t[2]),
        q,
    ))
}

/// Splits `tGun{2}` into `("tGun", Some([2]))`.
fn split_index(s: &str) -> (String, Option<Vec<usize>>) {
    match s.find('{') {
        Some(i) => {
            let idx: Option<Vec<usize>> = s[i + 1..]
                .trim_end_matches('}')
                .split(',')
                .map(|p| p.trim().parse().ok())
                .collect();
            (s[..i].trim().to_string(), idx)
        }
        None => (s.trim().to_string(), None),
    }
}

/// Finds tool `name` in the program or the extra modules: its tframe.
fn resolve_tool(name: &str, programs: &[&Program]) -> Result<Pose, String> {
    let (base, index) = split_index(name);
    if base.eq_ignore_ascii_case("tool0") {
        return Ok(Pose::identity());
    }
    for p in programs {
        for t in p.tools() {
            if t.name.eq_ignore_ascii_case(&base) && t.index == index {
                if !t.robhold {
                    return Err(format!(
                        "tool '{name}' is a stationary tool (robhold FALSE): not supported; the target stays unchanged"
                    ));
                }
                return pose_of(&t.tframe)
                    .map_err(|e| format!("tool '{name}' ({}:{}) tframe: {e}", p.file(), t.line));
            }
        }
    }
    Err(format!(
        "tool '{name}' is not declared in this module; give the module that declares it with --with"
    ))
}

/// The payload the controller is told for tool `name`: its loaddata mass (kg) and cog (mm in
/// tool0); tool0 carries none. A placeholder mass (−1, or 0 on a tool other than tool0) gives
/// no payload and a warning naming the tool.
pub fn resolve_payload(
    name: &str,
    programs: &[&Program],
) -> Result<(Payload, Option<String>), String> {
    let (base, index) = split_index(name);
    if base.eq_ignore_ascii_case("tool0") {
        return Ok((Payload::NONE, None));
    }
    for p in programs {
        for t in p.tools() {
            if t.name.eq_ignore_ascii_case(&base) && t.index == index {
                let mass = t.mass.value;
                let cog = t.cog.map(|n| n.value);
                let at = format!("{}:{}", p.file(), t.line);
                if !mass.is_finite() || !cog.iter().all(|v| v.is_finite()) {
                    return Err(format!(
                        "tool '{name}' ({at}) loaddata has a non-finite mass or cog"
                    ));
                }
                if let Some(why) = crate::compliance::implausible_payload(mass, cog) {
                    return Err(format!("tool '{name}' ({at}) loaddata: {why}"));
                }
                // −1 (RAPID's "not set"), 0 on a real tool, or any other negative mass.
                if mass <= 0.0 {
                    return Ok((
                        Payload::NONE,
                        Some(format!(
                            "tool '{name}' ({at}) has loaddata mass {mass} kg, a placeholder: its targets are compensated for the deflection without payload; set the tool's real mass and cog in the tooldata (or give compensate --payload kg,cx,cy,cz)"
                        )),
                    ));
                }
                return Ok((
                    Payload {
                        mass_kg: mass,
                        cog_mm: cog,
                    },
                    None,
                ));
            }
        }
    }
    Err(format!(
        "tool '{name}' is not declared in this module; give the module that declares it with --with"
    ))
}

/// Finds work object `name` (None = wobj0): uframe · oframe.
fn resolve_wobj(name: Option<&str>, programs: &[&Program]) -> Result<Pose, String> {
    let Some(name) = name else {
        return Ok(Pose::identity());
    };
    let (base, index) = split_index(name);
    if base.eq_ignore_ascii_case("wobj0") {
        return Ok(Pose::identity());
    }
    for p in programs {
        for w in p.wobjs() {
            if w.name.eq_ignore_ascii_case(&base) && w.index == index {
                if w.robhold {
                    return Err(format!(
                        "work object '{name}' is held by the robot (robhold TRUE): not supported"
                    ));
                }
                if !w.ufprog || !w.ufmec.is_empty() {
                    return Err(format!(
                        "work object '{name}' has a moving user frame (ufprog FALSE or ufmec \"{}\"): not supported",
                        w.ufmec
                    ));
                }
                let at = format!("{}:{}", p.file(), w.line);
                let u = pose_of(&w.uframe)
                    .map_err(|e| format!("work object '{name}' ({at}) uframe: {e}"))?;
                let o = pose_of(&w.oframe)
                    .map_err(|e| format!("work object '{name}' ({at}) oframe: {e}"))?;
                return Ok(u.compose(&o));
            }
        }
    }
    Err(format!(
        "work object '{name}' is not declared in this module; give the module that declares it with --with"
    ))
}

/// The tools and work objects of a program, looked up in `program` first, then in its
/// context. Those the program's moves (and the defaults) name are resolved once, before the
/// per-target work, into tables read without a lock (a shared cache behind a mutex made the
/// threads take turns on it twice per target); a name that did not resolve is resolved again
/// at each lookup, so its message names the spelling of that target's move, whatever the
/// order in which the threads met the names.
pub(crate) struct Frames<'a> {
    pub(crate) programs: Vec<&'a Program>,
    tools: Vec<(Arc<str>, Pose)>,
    wobjs: Vec<(Arc<str>, Pose)>,
    /// `wobj0`, the work object of a move that names none (shared by the reports).
    wobj0: Arc<str>,
}

/// The pose of `name` in `table` (a program has a handful of tools and work objects: a linear
/// scan, names compared ignoring case as RAPID does).
fn lookup(table: &[(Arc<str>, Pose)], name: &str) -> Option<Pose> {
    table
        .iter()
        .find(|(k, _)| k.eq_ignore_ascii_case(name))
        .map(|(_, p)| *p)
}

impl<'a> Frames<'a> {
    /// Frames looked up in `program` first, then in `context`; the tools and work objects of
    /// `program`'s moves, `default_tool` and `default_wobj` are resolved here.
    pub(crate) fn new(
        program: &'a Program,
        context: &'a [Program],
        default_tool: Option<&str>,
        default_wobj: Option<&str>,
    ) -> Frames<'a> {
        let mut programs: Vec<&Program> = vec![program];
        programs.extend(context.iter());
        let mut frames = Frames {
            programs,
            tools: Vec::new(),
            wobjs: Vec::new(),
            wobj0: Arc::from("wobj0"),
        };
        let mut tool_names: Vec<Arc<str>> = default_tool.map(Arc::from).into_iter().collect();
        let mut wobj_names: Vec<Arc<str>> = vec![Arc::from(default_wobj.unwrap_or("wobj0"))];
        let add = |names: &mut Vec<Arc<str>>, n: &Arc<str>| {
            if !names.iter().any(|k| k.eq_ignore_ascii_case(n)) {
                names.push(n.clone());
            }
        };
        for t in program.robtargets() {
            for u in t.usages.iter().filter(|u| u.role.is_motion()) {
                let (tool, wobj) = u.tool_wobj();
                if let Some(n) = tool {
                    add(&mut tool_names, n);
                }
                if let Some(n) = wobj {
                    add(&mut wobj_names, n);
                }
            }
        }
        for n in tool_names {
            if let Ok(p) = resolve_tool(&n, &frames.programs) {
                frames.tools.push((n, p));
            }
        }
        for n in wobj_names {
            if let Ok(p) = resolve_wobj(Some(&n), &frames.programs) {
                frames.wobjs.push((n, p));
            }
        }
        frames
    }

    fn tool(&self, name: &str) -> Result<Pose, String> {
        match lookup(&self.tools, name) {
            Some(p) => Ok(p),
            None => resolve_tool(name, &self.programs),
        }
    }

    fn wobj(&self, name: Option<&str>) -> Result<Pose, String> {
        match lookup(&self.wobjs, name.unwrap_or("wobj0")) {
            Some(p) => Ok(p),
            None => resolve_wobj(name, &self.programs),
        }
    }
}

/// A quaternion whose norm differs from 1 by more than this is refused rather than normalised:
/// it is not an orientation but a typing or export error.
pub const MAX_QUATERNION_NORM_DEVIATION: f64 = 0.5;

/// The programmed confdata of `target`, checked: whole numbers, cfx 0–7, and cf1/cf4/cf6
/// quadrants that overlap the joint's range (the controller could never reach another).
fn programmed_conf(target: &RobTarget, comp: &Compensator) -> Result<ConfData, String> {
    let cf = target.robconf_values();
    let names = ["cf1", "cf4", "cf6", "cfx"];
    let show = |v: f64| {
        if v.abs() >= 1e6 {
            format!("{v:e}")
        } else {
            format!("{v}")
        }
    };
    let fix = "write the confdata the robot reaches the target with";
    for k in 0..4 {
        if cf[k].fract() != 0.0 {
            return Err(format!(
                "invalid confdata: {} = {} is not a whole number; {fix}",
                names[k],
                show(cf[k])
            ));
        }
    }
    if !(0.0..8.0).contains(&cf[3]) {
        return Err(format!(
            "invalid confdata: cfx = {}, must be 0-7 (the arm solution); {fix}",
            show(cf[3])
        ));
    }
    let limits = comp.ik().limits_rad();
    for (k, j) in [(0usize, 0usize), (1, 3), (2, 5)] {
        let (min, max) = limits[j];
        let quarter = std::f64::consts::FRAC_PI_2;
        let (qmin, qmax) = ((min / quarter).floor(), (max / quarter).floor());
        if !(qmin..=qmax).contains(&cf[k]) {
            return Err(format!(
                "invalid confdata: {} = {} is a quadrant axis {} never reaches (range {:.0}°..{:.0}°: quadrants {qmin}..{qmax}); {fix}",
                names[k],
                show(cf[k]),
                j + 1,
                min.to_degrees(),
                max.to_degrees()
            ));
        }
    }
    // Whole numbers within a few turns: exact as i32.
    Ok(ConfData::new(
        cf[0] as i32,
        cf[1] as i32,
        cf[2] as i32,
        cf[3] as i32,
    ))
}

/// A joint within this distance (rad) of a quadrant border after compensation has only slipped
/// across it by the size of the correction (0.5°): its recomputed confdata gets no warning.
pub const QUADRANT_SLIP_RAD: f64 = 0.5 * std::f64::consts::PI / 180.0;

/// Rounds a value to what the controller stores (`num` is single precision).
fn as_controller_num(v: f64) -> f64 {
    v as f32 as f64
}

/// Compensates every robtarget of `program`. `context` holds further modules (`--with`) whose
/// tooldata and wobjdata may be used; they are not rewritten. The targets are compensated on
/// the current rayon pool (one thread: in turn); the report is the same on any number of
/// threads.
pub fn compensate_program(
    program: &Program,
    context: &[Program],
    comp: &Compensator,
    uncertainty: Option<&Uncertainty>,
    opts: &ProgramOptions,
) -> ProgramReport {
    let on_threads = rayon::current_num_threads() > 1;
    compensate_program_on(program, context, comp, uncertainty, opts, on_threads)
}

/// [`compensate_program`], its targets on the pool's threads (`on_threads`) or in turn on the
/// calling thread, whatever the pool's size: a tree compensates small modules side by side,
/// each in turn. The report is the same either way.
pub fn compensate_program_on(
    program: &Program,
    context: &[Program],
    comp: &Compensator,
    uncertainty: Option<&Uncertainty>,
    opts: &ProgramOptions,
    on_threads: bool,
) -> ProgramReport {
    let frames = Frames::new(
        program,
        context,
        opts.default_tool.as_deref(),
        opts.default_wobj.as_deref(),
    );
    let mut report = ProgramReport {
        file: program.file().to_string(),
        targets: Vec::new(),
        jointtargets: program.jointtargets().len(),
        warnings: program
            .displacements()
            .iter()
            .map(|d| {
                format!(
                    "{} at line {}: program displacement is applied at run time on top of the compensated targets",
                    d.instruction, d.line
                )
            })
            .collect(),
        edits: Edits::new(),
    };
    let loaded = payload_compensators(program, &frames, comp, opts, &mut report.warnings);
    let targets = program.robtargets();
    // Each report starts blank in its final place; the targets' edits go straight into the
    // list of their run of targets (no vector per target, no copy into one list: on a large
    // module the edits exist once). Targets are independent: on threads they are compensated
    // in parallel (rayon's pool; `--jobs` sizes it), in source order either way, so the report
    // does not depend on the number of threads.
    report.targets = if on_threads {
        targets.par_iter().map(TargetReport::blank).collect()
    } else {
        targets.iter().map(TargetReport::blank).collect()
    };
    report.edits = rapid::collect_edits(targets, &mut report.targets, on_threads, |t, r, out| {
        compensate_target(
            program,
            &frames,
            t,
            comp,
            &loaded,
            uncertainty,
            opts,
            r,
            out,
        )
    });
    report
}

/// One compensator per tool (lower-case name) carrying that tool's payload, when the
/// calibration has joint compliance (empty otherwise: every target uses `comp`). Warnings about
/// placeholder masses and torque bases that cannot transfer go to `warnings`, once each.
pub(crate) fn payload_compensators(
    program: &Program,
    frames: &Frames<'_>,
    comp: &Compensator,
    opts: &ProgramOptions,
    warnings: &mut Vec<String>,
) -> std::collections::BTreeMap<String, Compensator> {
    let mut out = std::collections::BTreeMap::new();
    let Some(c) = comp.compliance() else {
        return out;
    };
    if !c.model.transfers_payload() {
        warnings.push(format!(
            "the calibration's compliance is a torque basis without a mass table: it cannot transfer to another payload, so every target gets the deflection of the calibration payload ({}), not its tool's",
            c.calibration_payload.describe()
        ));
    }
    let mut names: Vec<String> = program
        .robtargets()
        .iter()
        .flat_map(|t| t.tool_wobj_pairs().into_iter().filter_map(|(t, _)| t))
        .map(|t| t.to_string())
        .chain(opts.default_tool.clone())
        .collect();
    names.sort_by_key(|n| n.to_ascii_lowercase());
    names.dedup_by_key(|n| n.to_ascii_lowercase());
    for name in names {
        let payload = match opts.payload {
            Some(p) if !name.eq_ignore_ascii_case("tool0") => p,
            Some(_) => Payload::NONE,
            None => match resolve_payload(&name, &frames.programs) {
                Ok((p, w)) => {
                    warnings.extend(w);
                    p
                }
                // The target fails on the tool itself, with its own message.
                Err(_) => continue,
            },
        };
        out.insert(name.to_ascii_lowercase(), comp.for_payload(payload));
    }
    out
}

/// Why a target was not compensated: the status it gets and the reason.
pub(crate) type Outcome = (Status, String);

/// A target resolved for compensation: its tool, work object and intended pose.
pub(crate) struct Resolved {
    /// The tool's TCP in tool0.
    pub(crate) spec: ToolSpec,
    /// uframe · oframe of the work object.
    pub(crate) wobj: Pose,
    /// The target in the work object (quaternion normalised).
    pub(crate) in_obj: Pose,
    /// The intended TCP pose in the program frame: `wobj · in_obj`.
    pub(crate) desired: Pose,
    /// The programmed confdata (checked).
    pub(crate) conf: ConfData,
}

/// What is written for a target (its edits are pushed to the module's list), and the values
/// the controller will hold.
struct Written {
    /// The confdata written (the programmed one when it still fits).
    conf: ConfData,
    /// The written pose in the program frame, as read back in single precision.
    pose: Pose,
}

/// Compensates `target` into its blank report `r`, its edits appended to `out` (none when it
/// is not compensated).
#[allow(clippy::too_many_arguments)]
fn compensate_target(
    program: &Program,
    frames: &Frames<'_>,
    target: &RobTarget,
    comp: &Compensator,
    loaded: &std::collections::BTreeMap<String, Compensator>,
    uncertainty: Option<&Uncertainty>,
    opts: &ProgramOptions,
    r: &mut TargetReport,
    out: &mut Vec<Edit>,
) {
    let first_edit = out.len();
    r.warnings = target
        .changes()
        .iter()
        .filter(|c| !matches!(c, rapid::RuntimeChange::Offset { .. }))
        .map(|c| format!("modified at run time ({c}): compensated as declared"))
        .collect();
    let result = resolve(target, frames, comp, opts, r).and_then(|resolved| {
        // The real robot carries the tool's payload (compliance only).
        let comp = r
            .tool
            .as_ref()
            .and_then(|t| loaded.get(&t.to_ascii_lowercase()))
            .unwrap_or(comp);
        let res = redefine(comp, &resolved, opts, r)?;
        if comp.compliance().is_some() {
            let d = comp.deflection_mm(&res.joints, &resolved.spec);
            r.deflection_mm = Some(d);
            r.deflection_share =
                (res.before.position_mm > 1e-9).then(|| d / res.before.position_mm);
        }
        let written = write(program, target, comp, &resolved, &res, r, out)?;
        verify(
            comp,
            target,
            &resolved,
            &res,
            &written,
            uncertainty,
            opts,
            r,
        )
    });
    match result {
        Ok(()) => r.status = Status::Compensated,
        Err((status, reason)) => {
            // A target that fails after its edits were made keeps its text.
            out.truncate(first_edit);
            r.status = status;
            r.reason = Some(reason);
        }
    }
}

/// Stage 1: which tool and work object the target is used with, its intended pose and its
/// programmed confdata; placeholders and unused targets are left unchanged.
pub(crate) fn resolve(
    target: &RobTarget,
    frames: &Frames<'_>,
    comp: &Compensator,
    opts: &ProgramOptions,
    r: &mut TargetReport,
) -> Result<Resolved, Outcome> {
    if target.is_placeholder() {
        return Err((
            Status::Unchanged,
            "zero quaternion [0,0,0,0]: an undefined-position placeholder, left as it is".into(),
        ));
    }
    // Usually every move uses the target with one tool/wobj pair: check that without building
    // the list of pairs.
    let mut motions = target.usages.iter().filter(|u| u.role.is_motion());
    let same = |a: Option<&str>, b: Option<&str>| match (a, b) {
        (Some(a), Some(b)) => a.eq_ignore_ascii_case(b),
        (None, None) => true,
        _ => false,
    };
    let single = motions.next().filter(|first| {
        motions
            .clone()
            .all(|u| same(u.tool(), first.tool()) && same(u.wobj(), first.wobj()))
    });
    let one_pair = |(t, w): (Option<&Arc<str>>, Option<&Arc<str>>)| match t {
        Some(t) => Ok((t.clone(), w.cloned())),
        None => Err((
            Status::Failed,
            "the move instruction's tool argument was not found".to_string(),
        )),
    };
    // The one pair is read from its move (no list built, no names cloned).
    let pairs = match single {
        Some(_) => Vec::new(),
        None => target.tool_wobj_pairs(),
    };
    let (tool_name, wobj_name) = match (single, pairs.as_slice()) {
        (Some(u), _) => one_pair(u.tool_wobj())?,
        (None, []) => match &opts.default_tool {
            Some(t) => (
                Arc::from(t.as_str()),
                opts.default_wobj.as_deref().map(Arc::from),
            ),
            None => {
                return Err((
                    Status::Unchanged,
                    "not used by any move instruction: left unchanged (give --tool/--wobj to compensate unused targets)".into(),
                ));
            }
        },
        (None, [(t, w)]) => one_pair((t.as_ref(), w.as_ref()))?,
        (None, many) => {
            let list: Vec<String> = many
                .iter()
                .map(|(t, w)| {
                    format!(
                        "{}/{}",
                        t.as_deref().unwrap_or("?"),
                        w.as_deref().unwrap_or("wobj0")
                    )
                })
                .collect();
            return Err((
                Status::Failed,
                format!(
                    "used with several tool/wobj pairs ({}): one correction cannot fit all; split the target",
                    list.join(", ")
                ),
            ));
        }
    };
    if let Some(u) = target
        .usages
        .iter()
        .find(|u| u.role.is_motion() && u.synchronised())
    {
        return Err((
            Status::Failed,
            format!(
                "{} at line {} is a synchronised MultiMove move (\\ID): coordinated robots are not supported; not compensated",
                u.instruction(),
                u.line()
            ),
        ));
    }
    let tool = frames.tool(&tool_name);
    let wobj = frames.wobj(wobj_name.as_deref());
    r.tool = Some(tool_name);
    r.wobj = Some(wobj_name.unwrap_or_else(|| frames.wobj0.clone()));
    if let Some(why) = &opts.moving_base {
        return Err((Status::Failed, why.clone()));
    }
    let tool = tool.map_err(|e| (Status::Failed, e))?;
    // Work-object frames are in the world; the robot's base may sit elsewhere in it.
    let wobj = opts
        .base_frame
        .inverse()
        .compose(&wobj.map_err(|e| (Status::Failed, e))?);
    let axes = connected_external_axes(target);
    if !axes.is_empty() {
        match opts.external_axes {
            ExternalAxes::Refuse => {
                return Err((
                    Status::Failed,
                    format!(
                        "external axis {}: the robot's base or the work object moves with it; not compensated (give --external-axes fixed-base if the axes carry neither)",
                        axes.join(", ")
                    ),
                ));
            }
            ExternalAxes::FixedBase => r.warnings.push(format!(
                "external axis {} taken as carrying neither the robot nor the work object (--external-axes fixed-base): compensated as if the base and the work object stand still",
                axes.join(", ")
            )),
        }
    }
    let norm = target.quaternion_norm();
    if (norm - 1.0).abs() > MAX_QUATERNION_NORM_DEVIATION {
        return Err((
            Status::Failed,
            format!(
                "quaternion norm |q| = {norm:.6e} is far from 1: not an orientation (a typing or export error?); write a normalised quaternion, or [0,0,0,0] for a placeholder"
            ),
        ));
    }
    if (norm - 1.0).abs() > rapid::QUATERNION_NORM_TOLERANCE {
        r.warnings.push(format!(
            "quaternion not normalised (|q| - 1 = {:.1e}): normalised before compensation",
            norm - 1.0
        ));
    }
    let trans = target.trans_values();
    let in_obj = Pose::from_translation_quaternion(
        Vector3::new(trans[0], trans[1], trans[2]),
        target.rot_values(),
    );
    let conf = programmed_conf(target, comp).map_err(|e| (Status::Failed, e))?;
    Ok(Resolved {
        spec: ToolSpec::Flange(tool),
        wobj,
        in_obj,
        desired: wobj.compose(&in_obj),
        conf,
    })
}

/// Stage 2: iterated Pose Redefinition of the intended pose (SPEC §6).
fn redefine(
    comp: &Compensator,
    t: &Resolved,
    opts: &ProgramOptions,
    r: &mut TargetReport,
) -> Result<Compensated, Outcome> {
    let res = comp
        .compensate_recording(&t.desired, &t.spec, &t.conf, false)
        .map_err(|e| (Status::Failed, e.to_string()))?;
    r.before_mm = Some(res.before.position_mm);
    r.before_deg = Some(res.before.angle_rad.to_degrees());
    r.iterations = Some(res.iterations);
    r.limit_margin_deg = Some(res.limit_margin_rad.to_degrees());
    r.singularity = Some(SingularityDistances::of(&res.singularity));
    if res.singularity.is_near(&opts.singularity) {
        r.warnings.push(format!(
            "near a singularity: {}",
            describe_singularity(&res.singularity)
        ));
    }
    Ok(res)
}

/// Stage 3: the edits that write the compensated pose, and the confdata: the programmed one
/// whenever the compensated joints are still in it (a target far from quadrant borders keeps
/// its confdata), else the recomputed one with a warning that says why.
fn write(
    program: &Program,
    target: &RobTarget,
    comp: &Compensator,
    t: &Resolved,
    res: &Compensated,
    r: &mut TargetReport,
    out: &mut Vec<Edit>,
) -> Result<Written, Outcome> {
    let fail = |e: String| (Status::Failed, e);
    let in_obj_c = t.wobj.inverse().compose(&res.pose);
    let old_q = target.rot_values();
    let new_q = normalize_quaternion(in_obj_c.quaternion(), old_q).unwrap_or([1.0, 0.0, 0.0, 0.0]);
    let new_t = [in_obj_c.t.x, in_obj_c.t.y, in_obj_c.t.z];
    // `res.conf` is the confdata of `res.joints` (the compensation's last step).
    let keep = crate::ik::Ik::fits_with(&res.joints, &res.conf, &t.conf);
    let conf = if keep { t.conf } else { res.conf };
    r.conf_changed = !keep;
    if !keep {
        conf_change_warning(comp, t, res, r);
    }
    let robconf = (!keep).then_some([conf.cf1, conf.cf4, conf.cf6, conf.cfx]);
    let read_back = program
        .set_pose_edits_into(target, new_t, new_q, robconf, out)
        .map_err(|e| fail(e.to_string()))?;
    // The written numbers as the controller will hold them: the text of the edits (or the
    // untouched original), read back, then rounded to single precision as it stores `num`.
    let written: [f64; 11] = read_back.map(as_controller_num);
    let written_t = [written[0], written[1], written[2]];
    let written_q = [written[3], written[4], written[5], written[6]];
    let written_cf = [written[7], written[8], written[9], written[10]];
    let written_conf = ConfData::new(
        written_cf[0] as i32,
        written_cf[1] as i32,
        written_cf[2] as i32,
        written_cf[3] as i32,
    );
    if written_conf != conf {
        return Err(fail(format!(
            "internal: the written confdata {written_cf:?} is not the computed one {conf:?}"
        )));
    }
    let pose = t.wobj.compose(&Pose::from_translation_quaternion(
        Vector3::new(written_t[0], written_t[1], written_t[2]),
        written_q,
    ));
    Ok(Written {
        conf: written_conf,
        pose,
    })
}

/// The warning for a target whose confdata had to be rewritten, unless a joint merely slipped
/// across a quadrant border by the size of the correction (a wrist at 0° moved by 0.01°).
fn conf_change_warning(comp: &Compensator, t: &Resolved, res: &Compensated, r: &mut TargetReport) {
    let (a, b) = (t.conf, res.conf);
    let changed = [(0usize, a.cf1, b.cf1), (3, a.cf4, b.cf4), (5, a.cf6, b.cf6)];
    // Did the programmed confdata fit the uncompensated target on the nominal robot at all?
    let fitted = comp
        .controller_joints_exact(&t.desired, &t.spec, &t.conf)
        .is_ok();
    let why = if fitted {
        "the compensated joints are in another quadrant"
    } else {
        "the programmed confdata does not fit the target on the nominal robot either"
    };
    let quarter = std::f64::consts::FRAC_PI_2;
    let near_border = a.cfx == b.cfx
        && changed.iter().filter(|(_, x, y)| x != y).all(|&(j, _, _)| {
            let q = res.joints[j] / quarter;
            (q - q.round()).abs() * quarter < QUADRANT_SLIP_RAD
        });
    if fitted && near_border {
        return;
    }
    let moved: Vec<String> = changed
        .iter()
        .filter(|(_, x, y)| x != y)
        .map(|(j, _, _)| format!("axis {} at {:.3}°", j + 1, res.joints[*j].to_degrees()))
        .collect();
    r.warnings.push(format!(
        "confdata written as [{},{},{},{}] (programmed [{},{},{},{}]): {why} ({}); check the move on the robot (ConfL/ConfJ)",
        b.cf1,
        b.cf4,
        b.cf6,
        b.cfx,
        a.cf1,
        a.cf4,
        a.cf6,
        a.cfx,
        if moved.is_empty() {
            "another arm solution".to_string()
        } else {
            moved.join(", ")
        }
    ));
}

/// Stage 4: the written target, read back as the controller holds it, through the nominal IK
/// in exactly the written quadrants (ConfL\On / ConfJ\On) and the calibrated model, must land
/// on the intended pose. Then the uncertainty at the TCP and the displaced uses.
#[allow(clippy::too_many_arguments)]
fn verify(
    comp: &Compensator,
    target: &RobTarget,
    t: &Resolved,
    res: &Compensated,
    written: &Written,
    uncertainty: Option<&Uncertainty>,
    opts: &ProgramOptions,
    r: &mut TargetReport,
) -> Result<(), Outcome> {
    let fail = |e: String| (Status::Failed, e);
    let verify = comp
        .controller_joints_exact(&written.pose, &t.spec, &written.conf)
        .map(|sol| PoseError::between(&t.desired, &comp.real_tcp(&sol.q, &t.spec)))
        .map_err(|e| fail(format!("verification of the written target: {e}")))?;
    if !(verify.position_mm.is_finite() && verify.angle_rad.is_finite()) {
        return Err(fail("verification produced a non-finite residual".into()));
    }
    r.after_mm = Some(verify.position_mm);
    r.after_deg = Some(verify.angle_rad.to_degrees());
    let (tol_mm, tol_rad) = comp.tolerances();
    // The written precision (1e-6 mm, 1e-9) and single precision add a little to the residual.
    if verify.position_mm > tol_mm + 1e-4 || verify.angle_rad > tol_rad + 1e-6 {
        return Err(fail(format!(
            "verification failed: the written target lands {:.2e} mm / {:.2e}° from the intended pose",
            verify.position_mm,
            verify.angle_rad.to_degrees()
        )));
    }
    // Moves under ConfL\Off / ConfJ\Off do not enforce the written quadrants.
    for u in target.usages.iter().filter(|u| u.role.is_motion()) {
        if let Some(off) = u.conf_off_line() {
            let switch = if u.instruction().to_ascii_lowercase().starts_with("movej")
                || u.instruction().to_ascii_lowercase().starts_with("triggj")
            {
                "ConfJ"
            } else {
                "ConfL"
            };
            r.warnings.push(format!(
                "{} at line {} runs after {switch}\\Off (line {off}): the controller takes the solution nearest the current joints and does not enforce the written confdata [{},{},{},{}] (verified with it)",
                u.instruction(),
                u.line(),
                written.conf.cf1,
                written.conf.cf4,
                written.conf.cf6,
                written.conf.cfx
            ));
        }
    }
    if let Some(u) = uncertainty {
        let tool = match t.spec {
            ToolSpec::Flange(p) => p,
            ToolSpec::MeasuredPoint => Pose::identity(),
        };
        let s = u.tcp_sigma_mm_trig(comp, &res.joints, &tool, Some(res.joint_trig()));
        r.uncertainty_mm = Some(s);
        if s > opts.uncertainty_warn_mm {
            let m = comp.model().measurement_tool_mm;
            let d = (tool.t - Vector3::new(m[0], m[1], m[2])).norm();
            r.warnings.push(format!(
                "propagated position uncertainty at this TCP is {s:.3} mm (1σ, 3-D) > {:.3} mm: the TCP is {d:.0} mm from the calibration's measured point, and position data of one point cannot fix the wrist orientation; calibrate with a reflector at the tool point, or several reflectors",
                opts.uncertainty_warn_mm
            ));
        }
    }
    displaced_uses(comp, target, t, written, verify.position_mm, r);
    Ok(())
}

/// Displaced uses with literal offsets (`Offs`, `RelTool`): how far the displaced pose lands.
fn displaced_uses(
    comp: &Compensator,
    target: &RobTarget,
    t: &Resolved,
    written: &Written,
    at_target_mm: f64,
    r: &mut TargetReport,
) {
    for u in target.usages.iter().filter(|u| u.role.is_motion()) {
        let Some(func) = u.via() else {
            continue;
        };
        let Some(&d) = u.displacement_mm() else {
            r.warnings.push(format!(
                "used through {func} at line {} with non-literal offsets: the displaced pose is not checked",
                u.line()
            ));
            continue;
        };
        let d = Vector3::new(d[0], d[1], d[2]);
        let shift = Pose {
            r: nalgebra::Matrix3::identity(),
            t: d,
        };
        let displace = |p: &Pose| -> Pose {
            if func.eq_ignore_ascii_case("RelTool") {
                p.compose(&shift)
            } else {
                Pose { r: p.r, t: p.t + d }
            }
        };
        let desired_d = t.wobj.compose(&displace(&t.in_obj));
        let commanded_d = t
            .wobj
            .compose(&displace(&t.wobj.inverse().compose(&written.pose)));
        match comp.controller_joints(&commanded_d, &t.spec, &written.conf) {
            Ok(sol) => {
                let e = PoseError::between(&desired_d, &comp.real_tcp(&sol.q, &t.spec));
                r.warnings.push(format!(
                    "used through {func}(…, {}, {}, {}) at line {}: the displacement itself is not compensated; the displaced pose lands {:.4} mm from where it is meant ({:.2e} mm at the target itself)",
                    d.x, d.y, d.z, u.line(), e.position_mm, at_target_mm
                ));
            }
            Err(e) => r.warnings.push(format!(
                "used through {func} at line {}: the displaced pose is not reachable ({e})",
                u.line()
            )),
        }
    }
}

/// Whether a target's programmed confdata fits the robot (see [`confdata_fits`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "verdict")]
pub enum ConfFit {
    /// The nominal robot reaches the target in exactly the programmed configuration.
    Fits,
    /// It does not; `would` is the confdata of the solution the controller would come nearest
    /// with (same arm solution, nearest quadrants), when there is one.
    DoesNotFit {
        /// What is wrong.
        reason: String,
        /// `[cf1, cf4, cf6, cfx]` that would fit, if the arm solution reaches the target.
        would: Option<[i32; 4]>,
    },
    /// Not scored: a placeholder, an unused target, an undeclared tool or work object…
    NotScored {
        /// Why.
        reason: String,
    },
}

/// The confdata verdict of one robtarget literal.
#[derive(Debug, Clone, Serialize)]
pub struct TargetConfFit {
    /// `name`, `name{i}` or `<inline>`.
    pub label: String,
    /// Line of the literal.
    pub line: usize,
    /// Column of the literal's `[`.
    pub column: usize,
    /// Programmed `[cf1, cf4, cf6, cfx]`.
    pub programmed: [f64; 4],
    /// The verdict.
    pub fit: ConfFit,
}

/// Confdata verdicts of a whole module.
#[derive(Debug, Clone, Serialize)]
pub struct ConfFitReport {
    /// File name.
    pub file: String,
    /// One entry per robtarget literal, in source order.
    pub targets: Vec<TargetConfFit>,
}

impl ConfFitReport {
    /// `(fitting, scored)`: targets whose confdata fits, of those scored.
    pub fn share(&self) -> (usize, usize) {
        let fits = self
            .targets
            .iter()
            .filter(|t| t.fit == ConfFit::Fits)
            .count();
        let scored = self
            .targets
            .iter()
            .filter(|t| !matches!(t.fit, ConfFit::NotScored { .. }))
            .count();
        (fits, scored)
    }

    /// True when every scored target carries confdata `[0,0,0,0]`: what generators write when
    /// they do not compute it, so the share says nothing about the program.
    pub fn all_zero_confdata(&self) -> bool {
        let mut scored = self
            .targets
            .iter()
            .filter(|t| !matches!(t.fit, ConfFit::NotScored { .. }))
            .peekable();
        scored.peek().is_some() && scored.all(|t| t.programmed == [0.0; 4])
    }
}

/// For every robtarget of `program` used by a move (with its tool and work object, declared in
/// `program` or `context`): does the programmed confdata fit `comp`'s nominal robot exactly, as
/// ConfL\On / ConfJ\On demand? This is how a program is checked against the robot it was
/// written for (ABB's tool0 convention, SPEC §2.2), before any calibration.
pub fn confdata_fits(program: &Program, context: &[Program], comp: &Compensator) -> ConfFitReport {
    // External axes do not change which confdata fits the robot's own joints.
    let opts = ProgramOptions {
        external_axes: ExternalAxes::FixedBase,
        ..ProgramOptions::default()
    };
    let frames = Frames::new(program, context, None, None);
    let targets = program
        .robtargets()
        .iter()
        .map(|target| {
            let mut r = TargetReport::blank(target);
            let fit = match resolve(target, &frames, comp, &opts, &mut r) {
                Err((_, reason)) => ConfFit::NotScored { reason },
                Ok(t) => match comp.controller_joints_exact(&t.desired, &t.spec, &t.conf) {
                    Ok(_) => ConfFit::Fits,
                    // Not a confdata question: the robot cannot reach the target at all, or
                    // only beyond a joint limit in the programmed arm solution.
                    Err(
                        e @ (IkError::Unreachable { .. }
                        | IkError::InsideShoulderOffset { .. }
                        | IkError::OutsideLimits { .. }
                        | IkError::NoSolutionForConfiguration {
                            beyond_limits: true,
                            ..
                        }),
                    ) => ConfFit::NotScored {
                        reason: format!("not reachable within the joint limits: {e}"),
                    },
                    Err(e) => ConfFit::DoesNotFit {
                        reason: e.to_string(),
                        would: comp
                            .controller_joints(&t.desired, &t.spec, &t.conf)
                            .ok()
                            .and_then(|s| comp.ik().confdata(&s.q).ok())
                            .map(|c| [c.cf1, c.cf4, c.cf6, c.cfx]),
                    },
                },
            };
            TargetConfFit {
                label: target.label(),
                line: target.line(),
                column: target.column(),
                programmed: target.robconf_values(),
                fit,
            }
        })
        .collect();
    ConfFitReport {
        file: program.file().to_string(),
        targets,
    }
}
