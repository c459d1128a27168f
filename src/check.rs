//! The pre-deployment verdict (`rapidfix check`): will every move of a program run on this
//! robot, and what would the calibration change?
//!
//! Per robtarget used by a move, against the nominal robot (the controller's model) and,
//! with a calibration, the calibrated one:
//! - reachable or not, and the joints the controller would use (in the programmed confdata,
//!   or the nearest quadrants when it does not fit);
//! - each joint's distance to its limits (deg);
//! - whether the programmed confdata fits exactly (ConfL\On / ConfJ\On), and which would;
//! - the distances to the wrist (|q5|), shoulder (wrist centre to the axis-1 line) and elbow
//!   (stretched/folded) singularities;
//! - connected external axes, run-time modifications;
//! - with a calibration: the predicted error of the uncompensated target (mm, deg).
//!
//! Verdict: **failures** — not reachable, beyond a joint limit, within the singularity margins,
//! connected external axes (unless declared fixed-base), an undeclared tool or work object,
//! several tool/wobj pairs, invalid confdata; **warnings** — confdata that does not fit
//! (a failure with `strict`), run-time-modified targets, placeholders, unused targets.

use rayon::prelude::*;

use crate::backup::{self, CalibrationSpec};
use crate::compensation::job::{JobError, Notice};
use crate::compensation::program::{
    ExternalAxes, Frames, ProgramOptions, SingularityDistances, Status, TargetReport,
    connected_external_axes, resolve,
};
use crate::compensation::{CompensationOptions, Compensator, PoseError, ProgramFrame};
use crate::ik::{IkError, SingularityThresholds};
use crate::kinematics::{Model, Pose};
use crate::model_file::CalibrationFile;
use crate::rapid::Program;
use serde::Serialize;
use std::path::PathBuf;

/// Settings of a check.
#[derive(Debug, Clone)]
pub struct CheckOptions {
    /// Confdata that does not fit is a failure, not a warning.
    pub strict: bool,
    /// A target closer than these to a singularity fails.
    pub singularity: SingularityThresholds,
    /// How connected external axes are taken.
    pub external_axes: ExternalAxes,
    /// World → robot base (see [`ProgramOptions::base_frame`]).
    pub base_frame: Pose,
    /// Tool for targets no move uses (`None`: they are only listed).
    pub default_tool: Option<String>,
    /// Work object for such targets.
    pub default_wobj: Option<String>,
    /// See [`ProgramOptions::moving_base`].
    pub moving_base: Option<String>,
}

impl Default for CheckOptions {
    fn default() -> Self {
        CheckOptions {
            strict: false,
            singularity: SingularityThresholds::default(),
            external_axes: ExternalAxes::Refuse,
            base_frame: Pose::identity(),
            default_tool: None,
            default_wobj: None,
            moving_base: None,
        }
    }
}

/// The verdict of one robtarget literal.
#[derive(Debug, Clone, Serialize)]
pub struct TargetCheck {
    /// File of the literal.
    pub file: String,
    /// `name`, `name{i}` or `<inline>`.
    pub label: String,
    /// Line of the literal.
    pub line: usize,
    /// Column of the literal's `[`.
    pub column: usize,
    /// Tool used (as written).
    pub tool: Option<String>,
    /// Work object used (`wobj0` when none).
    pub wobj: Option<String>,
    /// Programmed `[cf1, cf4, cf6, cfx]`.
    pub programmed_confdata: [f64; 4],
    /// The nominal robot reaches the target within its joint limits.
    pub reachable: Option<bool>,
    /// Joints the controller would use (deg).
    pub joints_deg: Option<[f64; 6]>,
    /// Distance of each joint to its nearer limit (deg).
    pub limit_margin_deg: Option<[f64; 6]>,
    /// The programmed confdata fits exactly.
    pub confdata_fits: Option<bool>,
    /// The confdata that fits the joints the controller would come nearest with.
    pub fitting_confdata: Option<[i32; 4]>,
    /// Distances to the singular configurations.
    pub singularity: Option<SingularityDistances>,
    /// Connected external axes (`a = 1200`).
    pub external_axes: Vec<String>,
    /// Run-time modifications (`Offs`, `RelTool`, `CRobT`, assignments…).
    pub runtime_changes: Vec<String>,
    /// With a calibration: where the real robot would miss the uncompensated target, mm.
    pub predicted_error_mm: Option<f64>,
    /// … and its orientation error, deg.
    pub predicted_error_deg: Option<f64>,
    /// Why the target would not run (exit 3).
    pub failures: Vec<String>,
    /// What to look at.
    pub warnings: Vec<String>,
}

/// The verdicts of one module.
#[derive(Debug, Clone, Serialize)]
pub struct CheckReport {
    /// File name.
    pub file: String,
    /// One entry per robtarget literal, in source order.
    pub targets: Vec<TargetCheck>,
}

/// Counts over one or more reports.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct CheckSummary {
    /// Robtarget literals.
    pub targets: usize,
    /// Targets with at least one failure.
    pub failed: usize,
    /// Targets with warnings and no failure.
    pub warned: usize,
    /// Targets whose programmed confdata does not fit.
    pub confdata_misfits: usize,
}

impl CheckReport {
    /// Counts.
    pub fn summary(&self) -> CheckSummary {
        let mut s = CheckSummary {
            targets: self.targets.len(),
            ..CheckSummary::default()
        };
        for t in &self.targets {
            if !t.failures.is_empty() {
                s.failed += 1;
            } else if !t.warnings.is_empty() {
                s.warned += 1;
            }
            if t.confdata_fits == Some(false) {
                s.confdata_misfits += 1;
            }
        }
        s
    }
}

/// What to check: the programs, and the robot to check them on.
pub struct CheckRequest<'a> {
    /// Modules of one task, task folders or controller backups
    /// ([`crate::backup::tasks_of_paths`]).
    pub paths: &'a [PathBuf],
    /// Further modules lent to every task (read, not checked).
    pub with: &'a [PathBuf],
    /// One nominal robot for every task (`--robot`, `--model`); `None`: each task's
    /// calibration of `calibrations`.
    pub nominal: Option<&'a Model>,
    /// The calibrations (`--calibration [TASK=]FILE`), when `nominal` is `None`.
    pub calibrations: &'a [CalibrationSpec],
    /// The settings; its `base_frame` is replaced by a backup's when `base_frame_given` is
    /// false, its `moving_base` is set per task.
    pub options: CheckOptions,
    /// The user gave `options.base_frame` (`--base-frame`).
    pub base_frame_given: bool,
    /// Take a backup's Absolute Accuracy signs as a note, not a failure.
    pub ignore_absolute_accuracy: bool,
    /// Check although the backup names another robot than the calibration's.
    pub force_robot: bool,
}

/// The verdicts of one module, as [`check_tree`] hands them over.
pub struct ModuleCheck<'a> {
    /// The verdict of every robtarget.
    pub report: &'a CheckReport,
    /// Its counts.
    pub summary: CheckSummary,
    /// The robot checked on (a preset name, or the model's `robot`).
    pub robot: &'a str,
    /// It was checked with a calibration (the predicted errors are given).
    pub calibrated: bool,
}

/// What a whole check found.
pub struct CheckRun {
    /// Counts over every module.
    pub total: CheckSummary,
    /// The robots checked on, in the order first used (consecutive repeats once).
    pub robots: Vec<String>,
    /// The backups' Absolute Accuracy refusals: failures of the verdict (compensating would
    /// double the controller's own correction).
    pub backup_failures: Vec<String>,
}

/// The compensator a check uses for `params` of `model`: the nominal robot's closed-form IK.
fn checker(model: &Model, params: &[f64]) -> Result<Compensator, JobError> {
    Compensator::new(
        model,
        params,
        ProgramFrame::Base,
        CompensationOptions::default(),
    )
    .map_err(|e| JobError::Failed {
        what: "the robot model cannot be used for checking (it needs the closed-form ABB inverse)"
            .into(),
        source: e.into(),
    })
}

/// Checks every module of every task of `req.paths` ([`check_program`], the task's other
/// modules as context) and hands each module's verdicts to `module` as soon as they are
/// made, so that a large backup's are not all held; notes go to `notice`. A task that moves
/// no robot, or has no calibration, is a note and not checked.
pub fn check_tree(
    req: &CheckRequest,
    notice: &mut dyn FnMut(Notice),
    module: &mut dyn FnMut(ModuleCheck) -> Result<(), JobError>,
) -> Result<CheckRun, JobError> {
    let shared = match req.nominal {
        Some(m) => Some((m.name.clone(), checker(m, &m.nominal)?)),
        None => None,
    };
    let (tasks, backups) = backup::tasks_of_paths(req.paths)?;
    backup::check_calibration_specs(&tasks, req.calibrations).map_err(JobError::Usage)?;
    // What a backup says about the robot: another robot is an error; Absolute Accuracy is a
    // failure of the verdict.
    let mut backup_failures = Vec::new();
    for b in &backups {
        match backup::absolute_accuracy_verdict(b, req.ignore_absolute_accuracy) {
            Ok(Some(n)) => notice(Notice::Note(n)),
            Ok(None) => {}
            Err(e) => backup_failures.push(e),
        }
    }
    let mut loaded: Vec<Option<(String, Compensator)>> =
        req.calibrations.iter().map(|_| None).collect();
    let mut total = CheckSummary::default();
    for task in &tasks {
        let b = backup::backup_of(task, &backups);
        let (robot, comp, calibrated) = match &shared {
            Some((name, comp)) => {
                if matches!(
                    task.drive,
                    Some(backup::TaskDrive::NotMotion { .. } | backup::TaskDrive::NoRobot { .. })
                ) {
                    notice(Notice::Note(format!(
                        "task {}: it moves no robot: not checked",
                        task.label()
                    )));
                    continue;
                }
                (name.clone(), comp, false)
            }
            None => {
                let specs = req.calibrations;
                let i = match backup::calibration_for(task, b, specs).map_err(JobError::Usage)? {
                    Ok(i) => i,
                    Err(why) => {
                        notice(Notice::Note(format!(
                            "task {}: {why}: not checked",
                            task.label()
                        )));
                        continue;
                    }
                };
                if loaded[i].is_none() {
                    let cal = CalibrationFile::load(&specs[i].path)?;
                    let c = checker(&cal.model, &cal.parameters)?;
                    // Joint compliance: predicted errors with each tool's loaddata payload.
                    let c = match &cal.compliance {
                        Some(k) => c.with_compliance(k.clone()),
                        None => c,
                    };
                    loaded[i] = Some((cal.model.name.clone(), c));
                }
                let (name, comp) = loaded[i].as_ref().expect("loaded above");
                (name.clone(), comp, true)
            }
        };
        let mut opts = req.options.clone();
        if let Some(b) = b {
            let placement = backup::task_placement(b, task, &robot, req.force_robot)
                .map_err(JobError::Refused)?;
            for n in &placement.notes {
                notice(Notice::Note(n.clone()));
            }
            // A task of a backup has its robot's base frame (unless --base-frame is given).
            if !req.base_frame_given
                && let Some(base) = placement.base_frame
            {
                opts.base_frame = base;
            }
            opts.moving_base = placement.moving_base;
        }
        // One task: moves in any module reach targets declared in another.
        let paths: Vec<PathBuf> = task.modules.iter().chain(req.with).cloned().collect();
        let mut modules = crate::rapid::read_modules(&paths)?;
        crate::rapid::task::link(&mut modules);
        for k in 0..task.modules.len() {
            // Frames are looked up in the module first, then the task's modules in order: the
            // whole task as context finds the same (and copies nothing: a copy of the others
            // per module was quadratic, 77 s for 1000 modules of 100 targets).
            let r = check_program(&modules[k], &modules, comp, calibrated, &opts);
            let s = r.summary();
            total.targets += s.targets;
            total.failed += s.failed;
            total.warned += s.warned;
            total.confdata_misfits += s.confdata_misfits;
            module(ModuleCheck {
                report: &r,
                summary: s,
                robot: &robot,
                calibrated,
            })?;
        }
    }
    let mut robots: Vec<String> = match &shared {
        Some((n, _)) => vec![n.clone()],
        None => loaded.iter().flatten().map(|(n, _)| n.clone()).collect(),
    };
    robots.dedup();
    Ok(CheckRun {
        total,
        robots,
        backup_failures,
    })
}

/// Checks every robtarget of `program` (tools and work objects from it or `context`) on
/// `comp`'s robot. `calibrated` says whether `comp` holds a calibration (then the predicted
/// error before compensation is given) or the nominal model.
pub fn check_program(
    program: &Program,
    context: &[Program],
    comp: &Compensator,
    calibrated: bool,
    opts: &CheckOptions,
) -> CheckReport {
    let frames = Frames::new(
        program,
        context,
        opts.default_tool.as_deref(),
        opts.default_wobj.as_deref(),
    );
    let popts = ProgramOptions {
        default_tool: opts.default_tool.clone(),
        default_wobj: opts.default_wobj.clone(),
        singularity: opts.singularity,
        // Connected axes are judged above, per the check's own rule.
        external_axes: if opts.external_axes == ExternalAxes::Refuse {
            ExternalAxes::Refuse
        } else {
            ExternalAxes::FixedBase
        },
        base_frame: opts.base_frame,
        moving_base: opts.moving_base.clone(),
        ..ProgramOptions::default()
    };
    let limits = *comp.ik().limits_rad();
    // With joint compliance the real robot deflects under each tool's loaddata payload.
    let mut payload_warnings = Vec::new();
    let loaded = crate::compensation::program::payload_compensators(
        program,
        &frames,
        comp,
        &popts,
        &mut payload_warnings,
    );
    // Targets are independent: checked on the current rayon pool, collected in source order.
    let targets = program
        .robtargets()
        .par_iter()
        .map(|target| {
            let mut t = TargetCheck {
                file: program.file().to_string(),
                label: target.label(),
                line: target.line(),
                column: target.column(),
                tool: None,
                wobj: None,
                programmed_confdata: target.robconf_values(),
                reachable: None,
                joints_deg: None,
                limit_margin_deg: None,
                confdata_fits: None,
                fitting_confdata: None,
                singularity: None,
                external_axes: connected_external_axes(target),
                runtime_changes: target.changes().iter().map(|c| c.to_string()).collect(),
                predicted_error_mm: None,
                predicted_error_deg: None,
                failures: Vec::new(),
                warnings: Vec::new(),
            };
            for c in &t.runtime_changes {
                t.warnings
                    .push(format!("modified at run time ({c}): checked as declared"));
            }
            if !t.external_axes.is_empty() {
                // (With fixed-base, resolving the target below says so as a warning.)
                if opts.external_axes == ExternalAxes::Refuse {
                    t.failures.push(format!(
                        "external axis {}: the robot's base or the work object moves with it; not compensated (give --external-axes fixed-base if the axes carry neither)",
                        t.external_axes.join(", ")
                    ));
                }
            }
            let mut r = TargetReport::blank(target);
            let resolved = resolve(target, &frames, comp, &popts, &mut r);
            t.tool = r.tool.as_deref().map(str::to_string);
            t.wobj = r.wobj.as_deref().map(str::to_string);
            t.warnings.extend(r.warnings.iter().cloned());
            let resolved = match resolved {
                Ok(x) => x,
                Err((Status::Unchanged, reason)) => {
                    t.warnings.push(reason);
                    return t;
                }
                Err((_, reason)) => {
                    t.failures.push(reason);
                    return t;
                }
            };
            let (sol, fits) = match comp.controller_joints_exact(
                &resolved.desired,
                &resolved.spec,
                &resolved.conf,
            ) {
                Ok(s) => (Ok(s), true),
                Err(IkError::QuadrantMismatch { .. }) | Err(IkError::NoSolutionForConfiguration { beyond_limits: false, .. }) => (
                    comp.controller_joints(&resolved.desired, &resolved.spec, &resolved.conf),
                    false,
                ),
                Err(e) => (Err(e), false),
            };
            let sol = match sol {
                Ok(s) => s,
                Err(e) => {
                    t.reachable = Some(false);
                    let what = match e {
                        IkError::OutsideLimits { .. }
                        | IkError::NoSolutionForConfiguration {
                            beyond_limits: true,
                            ..
                        } => "beyond a joint limit",
                        _ => "not reachable",
                    };
                    t.failures.push(format!("{what}: {e}"));
                    return t;
                }
            };
            t.reachable = Some(true);
            t.joints_deg = Some(sol.q.map(f64::to_degrees));
            t.limit_margin_deg = Some(std::array::from_fn(|j| {
                let (lo, hi) = limits[j];
                (sol.q[j] - lo).min(hi - sol.q[j]).to_degrees()
            }));
            t.confdata_fits = Some(fits);
            let c = comp.ik().confdata(&sol.q).ok();
            t.fitting_confdata = c.map(|c| [c.cf1, c.cf4, c.cf6, c.cfx]);
            if !fits {
                let msg = format!(
                    "programmed confdata [{},{},{},{}] does not fit the target on this robot{}",
                    resolved.conf.cf1,
                    resolved.conf.cf4,
                    resolved.conf.cf6,
                    resolved.conf.cfx,
                    t.fitting_confdata
                        .map(|c| format!(
                            "; [{},{},{},{}] would (joints {})",
                            c[0],
                            c[1],
                            c[2],
                            c[3],
                            sol.q
                                .iter()
                                .map(|v| format!("{:.2}", v.to_degrees()))
                                .collect::<Vec<_>>()
                                .join(", ")
                        ))
                        .unwrap_or_default()
                );
                if opts.strict {
                    t.failures.push(msg);
                } else {
                    t.warnings.push(msg);
                }
            }
            t.singularity = Some(SingularityDistances::of(&sol.singularity));
            if sol.singularity.is_near(&opts.singularity) {
                t.failures.push(format!(
                    "within the singularity margin: {}",
                    crate::compensation::describe_singularity(&sol.singularity)
                ));
            }
            if calibrated {
                let real = t
                    .tool
                    .as_ref()
                    .and_then(|n| loaded.get(&n.to_ascii_lowercase()))
                    .unwrap_or(comp);
                if let Some(n) = &t.tool {
                    let named = format!("tool '{n}'");
                    t.warnings.extend(
                        payload_warnings
                            .iter()
                            .filter(|w| w.contains(&named) || !w.starts_with("tool '"))
                            .cloned(),
                    );
                }
                let e = PoseError::between(&resolved.desired, &real.real_tcp(&sol.q, &resolved.spec));
                t.predicted_error_mm = Some(e.position_mm);
                t.predicted_error_deg = Some(e.angle_rad.to_degrees());
            }
            t
        })
        .collect();
    CheckReport {
        file: program.file().to_string(),
        targets,
    }
}
