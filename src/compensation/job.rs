//! A compensation job as `rapidfix compensate` runs it: one module ([`compensate_module`]) or
//! a whole program — every task of a task folder or a controller backup, each with its
//! calibration — written back as a whole tree ([`compensate_tree`]).
//!
//! The steps of a tree:
//! 1. the tasks of the folder ([`crate::backup::tasks_of_paths`]) and, per task, its
//!    calibration ([`crate::backup::calibration_for`]); a task without one is left alone;
//! 2. per backup, what it says against the calibration's robot (Absolute Accuracy, the robot
//!    type, the base frame: [`Settings::placement`]);
//! 3. per task, its modules read and linked ([`crate::rapid::task::link`]), each module
//!    compensated with the others as context ([`compensate_program`]) and rewritten
//!    ([`written_module`]);
//! 4. the tree written as one: with `--out-dir` staged beside DIR and renamed at the end
//!    ([`Staging`]); `--in-place` replaces every changed module, each original kept as `.bak`
//!    ([`write_in_place`]). A failure leaves DIR absent (or as it was) and the inputs untouched.
//!
//! One module is the same with its `--with` modules as the task, its output checked before
//! any work ([`crate::output_guard`]) and written atomically, with its `.bak` for `--in-place`.
//!
//! Nothing is printed here: notes and warnings go to the caller's `notice`, the results come
//! back in a [`TreeRun`] or a [`ModuleRun`].

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

use std::sync::atomic::{AtomicBool, Ordering};

use rayon::prelude::*;

use super::program::{
    ProgramOptions, ProgramReport, Status, Summary, compensate_program, compensate_program_on,
};
use super::uncertainty::{Prior, Uncertainty};
use super::{CompensationOptions, Compensator, ProgramFrame};
use crate::backup::{self, BackupError, CalibrationSpec, TaskPlacement};
use crate::kinematics::Pose;
use crate::model_file::{CalibrationFile, ModelFileError};
use crate::output_guard::{GuardError, Kind as OutputKind, OutputGuard};
use crate::rapid::{self, RapidError};

/// Why a compensation run stopped (nothing was written).
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    /// A bad flag value or combination: the command exits 2.
    #[error("{0}")]
    Usage(String),
    /// Refused: what in the inputs (the program, the backup, a calibration, the output
    /// folder) stands against the run, and what to do.
    #[error("{0}")]
    Refused(String),
    /// A module that cannot be read or parsed.
    #[error(transparent)]
    Rapid(#[from] RapidError),
    /// A backup whose configuration cannot be read.
    #[error(transparent)]
    Backup(#[from] BackupError),
    /// A calibration file that cannot be read.
    #[error(transparent)]
    Calibration(#[from] ModelFileError),
    /// An output that must not be written (an input, a file of another kind); see
    /// [`GuardError::is_usage`] for the ones that are usage errors.
    #[error(transparent)]
    Guard(#[from] GuardError),
    /// `what` failed because of `source` (a file that cannot be read or written, a calibration
    /// that cannot be used).
    #[error("{what}")]
    Failed {
        /// What failed, naming the file.
        what: String,
        /// Why.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

impl JobError {
    fn failed(what: String, source: impl Into<Box<dyn std::error::Error + Send + Sync>>) -> Self {
        JobError::Failed {
            what,
            source: source.into(),
        }
    }
}

/// Something to tell the user while a run goes on.
#[derive(Debug, Clone, PartialEq)]
pub enum Notice {
    /// An override taken, or what could not be checked.
    Note(String),
    /// A setting that has no effect.
    Warning(String),
}

/// What the user's flags say about compensating: the compensator, the per-target settings and
/// the overrides of what a backup says.
#[derive(Debug, Clone)]
pub struct Settings {
    /// Frame of the program's coordinates.
    pub frame: ProgramFrame,
    /// Tolerances and iteration cap of Pose Redefinition.
    pub options: CompensationOptions,
    /// Prior 1σ of the parameters without data, for the uncertainty propagation.
    pub prior: Prior,
    /// The per-target settings; its `base_frame` and `moving_base` are set per task by
    /// [`Settings::program_options`].
    pub program: ProgramOptions,
    /// World → robot base given by the user (`--base-frame`); `None`: the backup's, else
    /// identity.
    pub base_frame: Option<Pose>,
    /// Compensate although the backup's controller runs ABB's Absolute Accuracy.
    pub ignore_absolute_accuracy: bool,
    /// Compensate although the backup names another robot than the calibration's.
    pub force_robot: bool,
    /// Insert the compensation mark ([`rapid::mark`]) into every changed module.
    pub mark: bool,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            frame: ProgramFrame::Base,
            options: CompensationOptions::default(),
            prior: Prior::default(),
            program: ProgramOptions::default(),
            base_frame: None,
            ignore_absolute_accuracy: false,
            force_robot: false,
            mark: true,
        }
    }
}

/// A calibration ready to compensate with.
pub struct Loaded {
    /// The calibration's robot (a preset name, or the model file's `robot`).
    pub robot: String,
    /// Its compensator, with the settings' tolerances.
    pub comp: Compensator,
    /// The propagation of its uncertainty to the TCP (from the file's information matrix).
    pub uncertainty: Uncertainty,
    /// The file's bytes (their hash goes into the compensation mark).
    pub file_bytes: Vec<u8>,
}

impl Settings {
    /// Reads the calibration at `path` and makes its compensator; a setting that has no
    /// effect with it is a [`Notice::Warning`].
    pub fn load(&self, path: &Path, notice: &mut dyn FnMut(Notice)) -> Result<Loaded, JobError> {
        let (calibration, file_bytes) = CalibrationFile::load_with_bytes(path)?;
        let (comp, uncertainty) = self.compensator(&calibration, path, notice)?;
        Ok(Loaded {
            robot: calibration.model.name.clone(),
            comp,
            uncertainty,
            file_bytes,
        })
    }

    /// The compensator and the uncertainty propagation of `calibration` (read from `path`,
    /// which names it in messages).
    pub fn compensator(
        &self,
        calibration: &CalibrationFile,
        path: &Path,
        notice: &mut dyn FnMut(Notice),
    ) -> Result<(Compensator, Uncertainty), JobError> {
        let file = path.display();
        let model = &calibration.model;
        let comp = Compensator::new(model, &calibration.parameters, self.frame, self.options)
            .map_err(|e| {
                JobError::failed(
                    format!("{file}: the calibrated model cannot be used for compensation"),
                    e,
                )
            })?;
        // Joint compliance: the real robot deflects under each tool's payload.
        let comp = match &calibration.compliance {
            Some(c) => comp.with_compliance(c.clone()),
            None => {
                if self.program.payload.is_some() {
                    notice(Notice::Warning(format!(
                        "--payload has no effect: {file} has no joint compliance (calibrate with --compliance j2,j3)"
                    )));
                }
                comp
            }
        };
        let uncertainty = Uncertainty::from_information(model, &calibration.information, &self.prior)
            .ok_or_else(|| {
                JobError::Refused(format!(
                    "{file}: key 'information_matrix.matrix': not positive semi-definite (with the prior it has no covariance); re-run `rapidfix calibrate`, or check the file"
                ))
            })?;
        Ok((comp, uncertainty))
    }

    /// What backup `b` says against compensating its task `task` with a calibration of
    /// `robot`: refused ([`JobError::Refused`], naming the evidence) or the robot's placement,
    /// whose notes go to `notice`. With `absolute_accuracy` false the backup's Absolute
    /// Accuracy verdict is taken as given (a tree asks it once, not once per task).
    pub fn placement(
        &self,
        b: &backup::Backup,
        task: &backup::Task,
        robot: &str,
        absolute_accuracy: bool,
        notice: &mut dyn FnMut(Notice),
    ) -> Result<TaskPlacement, JobError> {
        let placement = if absolute_accuracy {
            backup::check_calibration_fits(
                b,
                task,
                robot,
                self.ignore_absolute_accuracy,
                self.force_robot,
            )
        } else {
            backup::task_placement(b, task, robot, self.force_robot)
        }
        .map_err(JobError::Refused)?;
        for n in &placement.notes {
            notice(Notice::Note(n.clone()));
        }
        Ok(placement)
    }

    /// The per-target settings for a task placed as `placement` (its base frame is used when
    /// the settings give none).
    pub fn program_options(&self, placement: &TaskPlacement) -> ProgramOptions {
        ProgramOptions {
            base_frame: self
                .base_frame
                .or(placement.base_frame)
                .unwrap_or_else(Pose::identity),
            moving_base: placement.moving_base.clone(),
            ..self.program.clone()
        }
    }
}

/// The rewritten bytes of `program` with `report`'s edits, and, when they changed and `mark`
/// is given (the calibration file's bytes and the module's file name), the compensation mark
/// after the `MODULE` line ([`rapid::mark`]).
pub fn written_module(
    program: &rapid::Program,
    report: &ProgramReport,
    mark: Option<(&[u8], &str)>,
) -> Result<Vec<u8>, RapidError> {
    let mut bytes = program.rewrite_lists(&report.edits)?;
    if let Some((calibration, name)) = mark
        && bytes != program.source()
    {
        let mark = rapid::mark::Mark::new(calibration, name, program.source());
        // In the rewritten bytes themselves: a second copy of a large module cost as much as
        // the SHA-256 of it.
        rapid::mark::insert_in_place(&mut bytes, &mark);
    }
    Ok(bytes)
}

/// The file name of `path` (for the compensation mark).
pub fn file_name_of(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Where the compensated tree goes.
#[derive(Debug, Clone, PartialEq)]
pub enum TreeOutput {
    /// A new tree in this folder (absent or empty, outside the input tree).
    OutDir(PathBuf),
    /// Every changed module replaced, its original kept as `NAME.bak`.
    InPlace,
    /// Nowhere (a dry run).
    Nowhere,
}

/// What to compensate, and where to.
pub struct TreeRequest<'a> {
    /// The task folder or controller backup.
    pub root: &'a Path,
    /// The calibrations (`--calibration [TASK=]FILE`).
    pub specs: &'a [CalibrationSpec],
    /// Further modules lent to every task as context (read, never rewritten).
    pub with: &'a [PathBuf],
    /// Where the result goes.
    pub output: TreeOutput,
    /// Check everything, `output` included, but write nothing.
    pub dry_run: bool,
    /// Write the tree although some targets failed (they stay unchanged).
    pub allow_partial: bool,
    /// Threads for the per-target work (`None`: all cores).
    pub jobs: Option<usize>,
    /// The flags' settings.
    pub settings: &'a Settings,
}

/// One compensated module of the tree. Its per-target report keeps only the targets that are
/// printed (failed, with warnings or a deflection) and no edits, and its parsed module is
/// dropped with its task, so that a large backup does not hold the model, the report and the
/// edits of every target until the end.
pub struct TreeModule {
    /// The module's path, as found below the root.
    pub path: PathBuf,
    /// `path` canonicalised: the key of the tree's files.
    pub canon: PathBuf,
    /// The printed targets and the module's warnings.
    pub report: ProgramReport,
    /// Its counts and error statistics.
    pub summary: Summary,
    /// Its rewritten bytes differ from the input, and the tree was written.
    pub changed: bool,
    /// Index of its calibration in the request's `specs`.
    pub calibration: usize,
}

/// One module of a tree as its thread left it.
struct ModuleDone {
    /// The printed targets and the module's warnings.
    report: ProgramReport,
    summary: Summary,
    /// What its rewriting did.
    written: Result<Changed, JobError>,
}

/// A module's rewritten bytes.
enum Changed {
    /// The same as its input, or not rewritten.
    No,
    /// Staged in the `--out-dir` tree.
    Staged,
    /// For `--in-place`.
    Bytes(Vec<u8>),
}

/// What a tree run did.
pub struct TreeRun {
    /// The root canonicalised (the modules' `canon` lie below it).
    pub canon_root: PathBuf,
    /// Every compensated module, task by task, in the tasks' module order.
    pub modules: Vec<TreeModule>,
    /// Tasks left alone, and why (`task T_ROB2 (3 modules): …`).
    pub left_alone: Vec<String>,
    /// Failed targets over all modules.
    pub failed: usize,
    /// The tree (or the in-place modules) was written.
    pub written: bool,
}

impl TreeRun {
    /// Where module `m` was written (`None` when nothing was, or `--in-place` left it as it
    /// was).
    pub fn destination(&self, m: &TreeModule, output: &TreeOutput) -> Option<PathBuf> {
        if !self.written {
            return None;
        }
        match output {
            TreeOutput::OutDir(d) => Some(
                d.join(
                    m.canon
                        .strip_prefix(&self.canon_root)
                        .unwrap_or(Path::new("")),
                ),
            ),
            TreeOutput::InPlace if m.changed => Some(m.path.clone()),
            _ => None,
        }
    }
}

/// Checks `--out-dir DIR` before any work (absent or empty, outside the input tree) and gives
/// the folder it is made in.
fn out_dir_parent(out_dir: &Path, canon_root: &Path) -> Result<PathBuf, JobError> {
    if out_dir.exists() {
        let empty = out_dir.is_dir()
            && std::fs::read_dir(out_dir)
                .map(|mut r| r.next().is_none())
                .unwrap_or(false);
        if !empty {
            return Err(JobError::Refused(format!(
                "--out-dir {}: exists and is not an empty folder; choose a new folder (nothing is overwritten)",
                out_dir.display()
            )));
        }
    }
    let parent = out_dir
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
        .to_path_buf();
    let canon_parent = std::fs::canonicalize(&parent).map_err(|e| {
        JobError::failed(
            format!("--out-dir {}: its folder does not exist", out_dir.display()),
            e,
        )
    })?;
    if canon_parent.starts_with(canon_root) {
        return Err(JobError::Usage(format!(
            "--out-dir {} lies inside the input tree {}: choose a folder outside it",
            out_dir.display(),
            canon_root.display()
        )));
    }
    Ok(parent)
}

/// Compensates every task of `req.root` with its calibration and writes the tree as
/// `req.output` says (see the module documentation). Notes and warnings go to `notice` as
/// they arise.
pub fn compensate_tree(
    req: &TreeRequest,
    notice: &mut dyn FnMut(Notice),
) -> Result<TreeRun, JobError> {
    let root = req.root;
    let canon_root = std::fs::canonicalize(root)
        .map_err(|e| JobError::failed(format!("cannot read {}", root.display()), e))?;
    let parent = match &req.output {
        TreeOutput::OutDir(d) => Some(out_dir_parent(d, &canon_root)?),
        _ => None,
    };
    let (tasks, backups) = backup::tasks_of_paths(std::slice::from_ref(&root.to_path_buf()))?;
    backup::check_calibration_specs(&tasks, req.specs).map_err(JobError::Usage)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(req.jobs.unwrap_or(0))
        .build()
        .map_err(|e| JobError::failed("cannot start the worker threads".into(), e))?;
    // --out-dir: the new tree is written under a temporary name beside DIR as its modules are
    // compensated, and renamed to DIR at the end (removed if the run fails or writes nothing).
    let dry_run = req.dry_run || req.output == TreeOutput::Nowhere;
    let staging = match (&req.output, &parent) {
        (TreeOutput::OutDir(d), Some(p)) if !dry_run => Some(Staging::new(d, p, notice)?),
        _ => None,
    };
    let settings = req.settings;
    // Each calibration is read once, when a task first needs it.
    let mut loaded: Vec<Option<Loaded>> = req.specs.iter().map(|_| None).collect();
    let mut modules_run: Vec<TreeModule> = Vec::new();
    // --in-place: the rewritten modules that differ from their input.
    let mut in_place: HashMap<PathBuf, Vec<u8>> = HashMap::new();
    let mut failed = 0;
    let mut left_alone: Vec<String> = Vec::new();
    // Backups whose Absolute Accuracy verdict was given (once each, not per task).
    let mut aa_asked: Vec<PathBuf> = Vec::new();
    for task in &tasks {
        let b = backup::backup_of(task, &backups);
        let i = match backup::calibration_for(task, b, req.specs).map_err(JobError::Usage)? {
            Ok(i) => i,
            Err(why) => {
                if !task.modules.is_empty() {
                    left_alone.push(format!(
                        "task {} ({} modules): {why}",
                        task.label(),
                        task.modules.len()
                    ));
                }
                continue;
            }
        };
        if loaded[i].is_none() {
            loaded[i] = Some(settings.load(&req.specs[i].path, notice)?);
        }
        let l = loaded[i].as_ref().expect("loaded above");
        let placement = match b {
            Some(b) => {
                let first = !aa_asked.contains(&b.root);
                aa_asked.push(b.root.clone());
                settings.placement(b, task, &l.robot, first, notice)?
            }
            None => TaskPlacement::default(),
        };
        let opts = settings.program_options(&placement);
        let paths: Vec<PathBuf> = task.modules.iter().chain(req.with).cloned().collect();
        // Read on the run's pool: `--jobs` bounds the reading too.
        let mut modules = pool.install(|| rapid::read_modules(&paths))?;
        for (p, m) in paths.iter().zip(&modules) {
            if let Some(mark) = rapid::mark::find(m.source()) {
                return Err(JobError::Refused(format!(
                    "{}: already compensated by rapidfix {} from \"{}\"; compensating it again would correct the targets twice: compensate the original tree instead",
                    p.display(),
                    mark.version,
                    mark.original
                )));
            }
        }
        rapid::task::link(&mut modules);
        // The task's modules side by side, each one's targets in turn on its thread — unless
        // one module holds more than a share of the task's targets (a single large module):
        // then its targets are spread over the threads as well. Each module is rewritten and
        // staged on its thread as soon as it is compensated. The results are taken in module
        // order, so nothing depends on the threads.
        let threads = pool.current_num_threads();
        let task_targets: usize = modules[..task.modules.len()]
            .iter()
            .map(|m| m.robtargets().len())
            .sum();
        // Without --allow-partial, nothing is written once a target failed: the rewriting
        // stops as soon as one is known to have failed.
        let gave_up = AtomicBool::new(!req.allow_partial && failed > 0);
        let canons = task
            .modules
            .iter()
            .map(|path| {
                std::fs::canonicalize(path)
                    .map_err(|e| JobError::failed(format!("cannot read {}", path.display()), e))
            })
            .collect::<Result<Vec<PathBuf>, JobError>>()?;
        let one_module = |k: usize, path: &PathBuf| -> ModuleDone {
            let on_threads = modules[k].robtargets().len() * 2 * threads > task_targets;
            let mut report = compensate_program_on(
                &modules[k],
                &modules,
                &l.comp,
                Some(&l.uncertainty),
                &opts,
                on_threads,
            );
            let summary = report.summary();
            if summary.failed > 0 && !req.allow_partial {
                gave_up.store(true, Ordering::Relaxed);
            }
            let mut written = Ok(Changed::No);
            if !dry_run && !gave_up.load(Ordering::Relaxed) {
                let name = file_name_of(path);
                let mark = settings
                    .mark
                    .then_some((l.file_bytes.as_slice(), name.as_str()));
                written = written_module(&modules[k], &report, mark)
                    .map_err(JobError::from)
                    .and_then(|bytes| match &staging {
                        _ if bytes == modules[k].source() => Ok(Changed::No),
                        Some(st) => st
                            .put(&canon_root, &canons[k], &bytes)
                            .map(|_| Changed::Staged),
                        None => Ok(Changed::Bytes(bytes)),
                    });
            }
            report.edits = rapid::Edits::new();
            report.targets.retain(|t| {
                t.status == Status::Failed || !t.warnings.is_empty() || t.deflection_mm.is_some()
            });
            // What is kept is a few targets of the module's thousands: give the rest's room
            // back (retain keeps the capacity, and a backup has many modules).
            report.targets.shrink_to_fit();
            ModuleDone {
                report,
                summary,
                written,
            }
        };
        let done: Vec<ModuleDone> = pool.install(|| {
            task.modules
                .par_iter()
                .enumerate()
                .map(|(k, path)| one_module(k, path))
                .collect()
        });
        for ((path, canon), d) in task.modules.iter().zip(canons).zip(done) {
            failed += d.summary.failed;
            // As if the modules had been done in turn: one is written only while no target of
            // it or of the modules before it failed (or with --allow-partial); what a module
            // after a failure did is dropped, errors included.
            let writes = !dry_run && (failed == 0 || req.allow_partial);
            let changed = writes
                && match d.written? {
                    Changed::No => false,
                    Changed::Staged => true,
                    Changed::Bytes(bytes) => {
                        in_place.insert(canon.clone(), bytes);
                        true
                    }
                };
            modules_run.push(TreeModule {
                path: path.clone(),
                canon,
                report: d.report,
                summary: d.summary,
                changed,
                calibration: i,
            });
        }
        drop(modules);
    }
    if modules_run.is_empty() {
        return Err(JobError::Refused(format!(
            "{}: no task was compensated:\n  {}",
            root.display(),
            left_alone.join("\n  ")
        )));
    }
    let written = !dry_run && (failed == 0 || req.allow_partial);
    if !written {
        // A module done beside a failing one may have been rewritten or not: either way no
        // module changes.
        for m in &mut modules_run {
            m.changed = false;
        }
    }
    if written {
        match (staging, &req.output) {
            (Some(st), TreeOutput::OutDir(out_dir)) => {
                let changed: HashSet<PathBuf> = modules_run
                    .iter()
                    .filter(|d| d.changed)
                    .map(|d| d.canon.clone())
                    .collect();
                st.finish(&canon_root, out_dir, &changed, notice)?
            }
            _ => write_in_place(&in_place)?,
        }
    }
    Ok(TreeRun {
        canon_root,
        modules: modules_run,
        left_alone,
        failed,
        written,
    })
}

/// What to compensate in one module, and where to.
pub struct ModuleRequest<'a> {
    /// The module (`.mod`, `.prg`, `.sys`).
    pub program: &'a Path,
    /// The calibrations given (one, or `TASK=FILE` for a module of a backup's task).
    pub specs: &'a [CalibrationSpec],
    /// Further modules of the same task (read, never rewritten).
    pub with: &'a [PathBuf],
    /// The output module (`None`: [`default_output`]); ignored with `in_place`.
    pub output: Option<&'a Path>,
    /// Replace the module, its original kept as `NAME.bak` (refused when that exists).
    pub in_place: bool,
    /// Check and compensate, write nothing.
    pub dry_run: bool,
    /// Write the module although some targets failed (they stay unchanged).
    pub allow_partial: bool,
    /// Replace an existing RAPID module at `output` (and a rapidfix report at `report_dir`).
    pub force: bool,
    /// Also write a report folder: `index.html`, `report.json`, the charts' data.
    pub report_dir: Option<&'a Path>,
    /// Threads for the per-target work (`None`: all cores).
    pub jobs: Option<usize>,
    /// The flags' settings.
    pub settings: &'a Settings,
}

/// What compensating one module did.
pub struct ModuleRun {
    /// The calibration file used.
    pub calibration: PathBuf,
    /// The module first, then the `with` modules, parsed and linked.
    pub modules: Vec<rapid::Program>,
    /// Every target's result, and the edits.
    pub report: ProgramReport,
    /// Its counts and error statistics.
    pub summary: Summary,
    /// The module written, if one was.
    pub written: Option<PathBuf>,
}

/// `<stem>.compensated.<ext>` beside `input`: where a compensated module goes by default.
pub fn default_output(input: &Path) -> PathBuf {
    let stem = input
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "program".into());
    let name = match input.extension() {
        Some(ext) => format!("{stem}.compensated.{}", ext.to_string_lossy()),
        None => format!("{stem}.compensated"),
    };
    input.with_file_name(name)
}

/// Compensates one module with its calibration (the `with` modules as its task), checks the
/// outputs before any work and writes the module (and the report folder) as `req` says.
pub fn compensate_module(
    req: &ModuleRequest,
    notice: &mut dyn FnMut(Notice),
) -> Result<ModuleRun, JobError> {
    let program_path = req.program;
    let specs = req.specs;
    let settings = req.settings;
    // A module of a controller backup: its task says which calibration, and what the backup
    // says about the robot comes first.
    let backup = match backup::enclosing_backup(program_path) {
        Some(root) => Some(backup::read(&root)?),
        None => None,
    };
    let task = backup
        .as_ref()
        .and_then(|b| backup::task_of_file(b, program_path));
    let spec = match (&backup, task) {
        (Some(b), Some(t)) => {
            backup::check_calibration_specs(&b.tasks, specs).map_err(JobError::Usage)?;
            match backup::calibration_for(t, Some(b), specs).map_err(JobError::Usage)? {
                Ok(i) => &specs[i],
                Err(why) => {
                    return Err(JobError::Refused(format!(
                        "{}: task {}: {why}",
                        program_path.display(),
                        t.label()
                    )));
                }
            }
        }
        _ => match specs {
            [s] if s.task.is_none() => s,
            [s] => {
                return Err(JobError::Usage(format!(
                    "--calibration {}=…: a task is named only for modules of a controller backup (RAPID/TASKn/…); {} is not one: give --calibration FILE",
                    s.task.as_deref().unwrap_or(""),
                    program_path.display()
                )));
            }
            _ => {
                return Err(JobError::Usage(format!(
                    "{}: one module is compensated with one calibration: give --calibration once",
                    program_path.display()
                )));
            }
        },
    };
    let cal_path = spec.path.clone();
    let (calibration, cal_bytes) = CalibrationFile::load_with_bytes(&cal_path)?;
    let robot = calibration.model.name.clone();
    let placement = match (&backup, task) {
        (Some(b), Some(t)) => settings.placement(b, t, &robot, true, notice)?,
        (Some(b), None) => {
            // A HOME module, or one outside the task folders: the one robot's task.
            let robot_tasks = b.robot_tasks();
            match robot_tasks.as_slice() {
                [t] => settings.placement(b, t, &robot, true, notice)?,
                _ => {
                    return Err(JobError::Refused(format!(
                        "{}: lies in backup {} but in none of its tasks, and the backup has {} robot tasks: which robot runs it is not known; compensate it outside the backup with --base-frame as needed",
                        program_path.display(),
                        b.root.display(),
                        robot_tasks.len()
                    )));
                }
            }
        }
        (None, _) => TaskPlacement::default(),
    };

    // Output path checks before any work.
    let output = if req.in_place {
        program_path.to_path_buf()
    } else {
        req.output
            .map(Path::to_path_buf)
            .unwrap_or_else(|| default_output(program_path))
    };
    let bak = PathBuf::from(format!("{}.bak", program_path.display()));
    // A second --in-place run would replace the original in the .bak by the compensated
    // module, and correct the targets twice.
    if !req.dry_run && req.in_place && bak.exists() {
        return Err(JobError::Refused(format!(
            "--in-place: {} exists (from an earlier --in-place run?); compensating a compensated module corrects it twice. Restore the original from the .bak, or remove the .bak if {} is the original",
            bak.display(),
            program_path.display()
        )));
    }
    let mut guard = OutputGuard::new(req.force);
    guard.input("PROGRAM", program_path);
    guard.input("--calibration", &cal_path);
    for w in req.with {
        guard.input("--with", w);
    }
    if !req.dry_run {
        if req.in_place {
            guard.in_place("--in-place", program_path, OutputKind::Rapid);
            guard.output("--in-place (.bak)", &bak, OutputKind::Rapid);
        } else {
            guard.output("-o", &output, OutputKind::Rapid);
        }
    }
    if let Some(dir) = req.report_dir {
        guard.output("--report", dir, OutputKind::Report);
    }
    match guard.check() {
        Ok(c) => {
            for p in c.removed_stale {
                notice(Notice::Note(format!(
                    "removed {} (left by a run that was killed)",
                    p.display()
                )));
            }
        }
        Err(e) if e.is_usage() => return Err(JobError::Usage(e.to_string())),
        Err(e) => return Err(e.into()),
    }

    // The module and the --with modules are one task: moves in any of them reach targets
    // declared in another (through assignments and arrays of names too).
    let first = rapid::read_module(program_path)?;
    if let Some(m) = rapid::mark::find(first.source()) {
        return Err(JobError::Refused(format!(
            "{}: already compensated by rapidfix {} from \"{}\" (sha256 {}); compensating it again would correct the targets twice: compensate the original instead",
            program_path.display(),
            m.version,
            m.original,
            m.original_sha256
        )));
    }
    let mut modules = vec![first];
    for w in req.with {
        modules.push(rapid::read_module(w)?);
    }
    rapid::task::link(&mut modules);
    let (comp, uncertainty) = settings.compensator(&calibration, &cal_path, notice)?;
    let opts = settings.program_options(&placement);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(req.jobs.unwrap_or(0))
        .build()
        .map_err(|e| JobError::failed("cannot start the worker threads".into(), e))?;
    let (program, context) = modules.split_first().expect("the module is first");
    let report =
        pool.install(|| compensate_program(program, context, &comp, Some(&uncertainty), &opts));
    let summary = report.summary();
    let failed = summary.failed > 0;

    let mut written = None;
    let mut new_output = false;
    if !req.dry_run && (!failed || req.allow_partial) {
        let name = file_name_of(program_path);
        let mark = settings
            .mark
            .then_some((cal_bytes.as_slice(), name.as_str()));
        let bytes = written_module(program, &report, mark)?;
        if req.in_place {
            // The .bak and the module, both or neither.
            crate::fsutil::write_all_atomic(&[(&bak, program.source()), (&output, &bytes)])
                .map_err(|e| {
                    JobError::failed(
                        format!("cannot write {} and {}", bak.display(), output.display()),
                        e,
                    )
                })?;
        } else {
            new_output = !output.exists();
            crate::fsutil::write_atomic(&output, &bytes)
                .map_err(|e| JobError::failed(format!("cannot write {}", output.display()), e))?;
        }
        written = Some(output.clone());
    }
    if let Some(dir) = req.report_dir {
        let result = write_report(
            dir,
            program_path,
            &cal_path,
            written.as_deref(),
            &report,
            &summary,
        );
        if let Err(e) = result {
            // No partial output: a module this run created goes with the failed report.
            if new_output && let Some(p) = &written {
                let _ = std::fs::remove_file(p);
            }
            return Err(e);
        }
    }
    Ok(ModuleRun {
        calibration: cal_path,
        modules,
        report,
        summary,
        written,
    })
}

/// The report folder of one compensated module: `report.json` (every target's figures) and
/// the HTML report with its charts ([`crate::report::compensation`]).
fn write_report(
    dir: &Path,
    program: &Path,
    calibration: &Path,
    written: Option<&Path>,
    report: &ProgramReport,
    summary: &Summary,
) -> Result<(), JobError> {
    let doc = serde_json::json!({
        "program": program.display().to_string(),
        "calibration": calibration.display().to_string(),
        "output": written.map(|p| p.display().to_string()),
        "units": "mm, degrees",
        "summary": summary,
        "warnings": report.warnings,
        "targets": report.targets,
    });
    let json = serde_json::to_string_pretty(&doc)
        .map_err(|e| JobError::failed("--report: cannot write report.json".into(), e))?;
    let json_bytes = (json + "\n").into_bytes();
    let (program, calibration) = (
        program.display().to_string(),
        calibration.display().to_string(),
    );
    let output = written.map(|p| p.display().to_string());
    let input = crate::report::compensation::CompensationInput {
        report,
        program: &program,
        calibration: &calibration,
        output: output.as_deref(),
        report_json: &json_bytes,
    };
    crate::report::compensation::compensation_report(&input)
        .write(dir)
        .map_err(|e| JobError::failed("--report".into(), e))
}

/// Every file below `root` (no symbolic links followed), sorted; what is not a regular file
/// is a [`Notice::Note`] (it is not copied).
fn files_below(root: &Path, notice: &mut dyn FnMut(Notice)) -> Result<Vec<PathBuf>, JobError> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    let list =
        |d: &Path, e: std::io::Error| JobError::failed(format!("cannot list {}", d.display()), e);
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).map_err(|e| list(&d, e))? {
            let e = e.map_err(|e| list(&d, e))?;
            let t = e.file_type().map_err(|e| list(&d, e))?;
            if t.is_dir() {
                stack.push(e.path());
            } else if t.is_file() {
                out.push(e.path());
            } else {
                notice(Notice::Note(format!(
                    "{} is not a regular file (a link?): not copied",
                    e.path().display()
                )));
            }
        }
    }
    out.sort();
    Ok(out)
}

fn create_dir(d: &Path) -> Result<(), JobError> {
    std::fs::create_dir_all(d)
        .map_err(|e| JobError::failed(format!("cannot create {}", d.display()), e))
}

/// The new tree of `--out-dir DIR`, staged beside DIR under a temporary name: each changed
/// module is written there as soon as it is made, so a large backup's rewritten modules are
/// not all held in memory; [`Staging::finish`] copies every other file byte for byte and
/// renames the folder to DIR. Dropped unfinished (an error, failed targets without
/// --allow-partial) it removes itself: DIR stays absent or as it was. What a killed run
/// (kill -9) left is removed when the next run starts.
pub struct Staging {
    tmp: PathBuf,
    finished: bool,
}

impl Staging {
    /// Starts the staged tree for `out_dir` in folder `parent`, after removing what killed
    /// runs left there (each a [`Notice::Note`]).
    pub fn new(
        out_dir: &Path,
        parent: &Path,
        notice: &mut dyn FnMut(Notice),
    ) -> Result<Staging, JobError> {
        for p in crate::output_guard::remove_stale_temporaries(out_dir) {
            notice(Notice::Note(format!(
                "removed {} (left by a run that was killed)",
                p.display()
            )));
        }
        let name = out_dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "out".into());
        let tmp = parent.join(format!(".{name}.rapidfix-tmp-{}", std::process::id()));
        create_dir(&tmp)?;
        Ok(Staging {
            tmp,
            finished: false,
        })
    }

    /// The staging folder (it is renamed to DIR by [`Staging::finish`]).
    pub fn path(&self) -> &Path {
        &self.tmp
    }

    /// Writes the new bytes of `file` (canonical, below `canon_root`).
    pub fn put(&self, canon_root: &Path, file: &Path, bytes: &[u8]) -> Result<(), JobError> {
        let rel = file.strip_prefix(canon_root).map_err(|e| {
            JobError::failed(
                format!("{} is not below {}", file.display(), canon_root.display()),
                e,
            )
        })?;
        let dest = self.tmp.join(rel);
        if let Some(d) = dest.parent() {
            create_dir(d)?;
        }
        std::fs::write(&dest, bytes)
            .map_err(|e| JobError::failed(format!("cannot write {}", dest.display()), e))
    }

    /// Copies every file of the input tree not in `changed` and renames the tree to `out_dir`;
    /// what is not copied (a link) is a [`Notice::Note`].
    pub fn finish(
        mut self,
        canon_root: &Path,
        out_dir: &Path,
        changed: &HashSet<PathBuf>,
        notice: &mut dyn FnMut(Notice),
    ) -> Result<(), JobError> {
        for f in files_below(canon_root, notice)? {
            if changed.contains(&f) {
                continue;
            }
            let Ok(rel) = f.strip_prefix(canon_root) else {
                continue;
            };
            let dest = self.tmp.join(rel);
            if let Some(d) = dest.parent() {
                create_dir(d)?;
            }
            std::fs::copy(&f, &dest)
                .map_err(|e| JobError::failed(format!("cannot write {}", dest.display()), e))?;
        }
        if out_dir.exists() {
            std::fs::remove_dir(out_dir).map_err(|e| {
                JobError::failed(format!("cannot replace {}", out_dir.display()), e)
            })?;
        }
        std::fs::rename(&self.tmp, out_dir)
            .map_err(|e| JobError::failed(format!("cannot write {}", out_dir.display()), e))?;
        self.finished = true;
        Ok(())
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.finished {
            let _ = std::fs::remove_dir_all(&self.tmp);
        }
    }
}

/// `--in-place` on a folder: every changed module replaced, its original kept as `NAME.bak`
/// (refused before anything is written when a `.bak` exists: a second run would correct twice).
/// All `.bak` files and modules are written as one ([`crate::fsutil::write_all_atomic`]), the
/// `.bak` files first.
pub fn write_in_place(changed: &HashMap<PathBuf, Vec<u8>>) -> Result<(), JobError> {
    let mut paths: Vec<&PathBuf> = changed.keys().collect();
    paths.sort();
    let baks: Vec<PathBuf> = paths
        .iter()
        .map(|p| PathBuf::from(format!("{}.bak", p.display())))
        .collect();
    if let Some(b) = baks.iter().find(|b| b.exists()) {
        return Err(JobError::Refused(format!(
            "--in-place: {} exists (from an earlier --in-place run?); compensating a compensated module corrects it twice. Restore the originals from the .bak files, or remove them if the modules are the originals; nothing was written",
            b.display()
        )));
    }
    let originals: Vec<Vec<u8>> = paths
        .iter()
        .map(|p| {
            std::fs::read(p)
                .map_err(|e| JobError::failed(format!("cannot read {}", p.display()), e))
        })
        .collect::<Result<_, _>>()?;
    let mut files: Vec<(&Path, &[u8])> = Vec::new();
    for (b, o) in baks.iter().zip(&originals) {
        files.push((b, o));
    }
    for p in &paths {
        files.push((p, &changed[*p]));
    }
    crate::fsutil::write_all_atomic(&files)
        .map_err(|e| JobError::failed("--in-place: cannot write the modules".into(), e))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!(
            "rapidfix-tree-{name}-{}-{}",
            std::process::id(),
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos())
                .unwrap_or(0)
        ));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn an_unfinished_staging_leaves_nothing_and_a_finished_one_is_the_tree() {
        let d = scratch("staging");
        let input = d.join("in");
        std::fs::create_dir_all(input.join("RAPID/TASK1")).unwrap();
        std::fs::write(input.join("RAPID/TASK1/a.mod"), b"old a").unwrap();
        std::fs::write(input.join("RAPID/TASK1/b.mod"), b"b").unwrap();
        let canon = std::fs::canonicalize(&input).unwrap();
        let out = d.join("out");
        {
            let st = Staging::new(&out, &d, &mut |_| {}).unwrap();
            st.put(&canon, &canon.join("RAPID/TASK1/a.mod"), b"new a")
                .unwrap();
            assert!(st.path().join("RAPID/TASK1/a.mod").exists());
            // Dropped unfinished (the run failed).
        }
        let left: Vec<_> = std::fs::read_dir(&d).unwrap().collect();
        assert_eq!(left.len(), 1, "only the input is left: {left:?}");
        assert!(!out.exists());
        let st = Staging::new(&out, &d, &mut |_| {}).unwrap();
        let a = canon.join("RAPID/TASK1/a.mod");
        st.put(&canon, &a, b"new a").unwrap();
        let mut notes = Vec::new();
        st.finish(&canon, &out, &HashSet::from([a]), &mut |n| notes.push(n))
            .unwrap();
        assert!(notes.is_empty(), "{notes:?}");
        assert_eq!(
            std::fs::read(out.join("RAPID/TASK1/a.mod")).unwrap(),
            b"new a"
        );
        assert_eq!(std::fs::read(out.join("RAPID/TASK1/b.mod")).unwrap(), b"b");
        assert_eq!(
            std::fs::read(input.join("RAPID/TASK1/a.mod")).unwrap(),
            b"old a"
        );
        assert_eq!(std::fs::read_dir(&d).unwrap().count(), 2);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[cfg(unix)]
    #[test]
    fn a_link_in_the_tree_is_noted_and_not_copied() {
        let d = scratch("link");
        let input = d.join("in");
        std::fs::create_dir_all(&input).unwrap();
        std::fs::write(input.join("a.mod"), b"a").unwrap();
        std::os::unix::fs::symlink(input.join("a.mod"), input.join("l.mod")).unwrap();
        let canon = std::fs::canonicalize(&input).unwrap();
        let out = d.join("out");
        let st = Staging::new(&out, &d, &mut |_| {}).unwrap();
        let mut notes = Vec::new();
        st.finish(&canon, &out, &HashSet::new(), &mut |n| notes.push(n))
            .unwrap();
        assert!(
            matches!(notes.as_slice(), [Notice::Note(m)] if m.contains("l.mod is not a regular file")),
            "{notes:?}"
        );
        assert_eq!(std::fs::read(out.join("a.mod")).unwrap(), b"a");
        assert!(!out.join("l.mod").exists());
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn in_place_refuses_an_existing_bak_before_writing_anything() {
        let d = scratch("inplace");
        let (a, b) = (d.join("a.mod"), d.join("b.mod"));
        std::fs::write(&a, b"a").unwrap();
        std::fs::write(&b, b"b").unwrap();
        std::fs::write(d.join("b.mod.bak"), b"older b").unwrap();
        let changed = HashMap::from([(a.clone(), b"A".to_vec()), (b.clone(), b"B".to_vec())]);
        let e = write_in_place(&changed).unwrap_err();
        assert!(
            matches!(e, JobError::Refused(ref m) if m.contains("b.mod.bak exists")),
            "{e}"
        );
        assert_eq!(std::fs::read(&a).unwrap(), b"a");
        assert!(!d.join("a.mod.bak").exists());
        std::fs::remove_file(d.join("b.mod.bak")).unwrap();
        write_in_place(&changed).unwrap();
        assert_eq!(std::fs::read(&a).unwrap(), b"A");
        assert_eq!(std::fs::read(d.join("a.mod.bak")).unwrap(), b"a");
        assert_eq!(std::fs::read(d.join("b.mod.bak")).unwrap(), b"b");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn an_out_dir_inside_the_input_is_a_usage_error() {
        let d = scratch("inside");
        let canon = std::fs::canonicalize(&d).unwrap();
        let e = out_dir_parent(&d.join("out"), &canon).unwrap_err();
        assert!(
            matches!(e, JobError::Usage(ref m) if m.contains("lies inside the input tree")),
            "{e}"
        );
        std::fs::write(d.join("f"), b"x").unwrap();
        let e = out_dir_parent(&d, Path::new("/nonexistent-root")).unwrap_err();
        assert!(
            matches!(e, JobError::Refused(ref m) if m.contains("not an empty folder")),
            "{e}"
        );
        std::fs::remove_dir_all(&d).unwrap();
    }
}
