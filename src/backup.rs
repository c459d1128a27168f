//! ABB controller backups: the folder layout, `SYSPAR/MOC.cfg` and `BACKINFO/backinfo.txt`.
//!
//! A backup (RobotWare 5/6) holds `RAPID/TASK<n>/PROGMOD/*.mod` and `RAPID/TASK<n>/SYSMOD/*.sys`
//! (one folder per task: a MultiMove cell has one task per robot), `HOME/` (files the user keeps
//! on the controller, not loaded), `SYSPAR/*.cfg` (system parameters) and `BACKINFO/`. What a
//! compensation tool needs from it:
//! - which robot each mechanical unit is: `MOC.cfg`, section `ROBOT`, `-use_robot_type`
//!   (`"ROB1_120_0.58_3"`);
//! - whether the controller already applies ABB's own absolute-accuracy calibration (then a
//!   second correction doubles it): `-use_robot_calib` naming a calibrated set (`"r1_calib"`,
//!   not `"r1_uncalib"`), an `ARM_CALIB` instance with `-absacc_version`, and the option
//!   `603-1 Absolute Accuracy` in `backinfo.txt`;
//! - where the robot's base is in the world: `-base_frame_pos_x|y|z` (metres in MOC.cfg),
//!   `-base_frame_orient_u0..u3` (quaternion), and `-base_frame_coordinated` (the base moves
//!   with a track or gantry).
//!
//! The `.cfg` format: a first line `MOC:CFG_1.0:…`, sections `NAME:` separated by `#` lines,
//! instances separated by blank lines, each a list of `-attribute [value]` whose lines end in
//! `\` when the instance continues. Values are quoted strings or numbers; an attribute without
//! a value is a switch. Lengths are metres there and millimetres here.

use crate::kinematics::Pose;
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

/// An error reading a backup: the file, the line when there is one, and what to do.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}{}: {message}", line.map(|l| format!(":{l}")).unwrap_or_default())]
pub struct BackupError {
    /// File (or folder) name.
    pub file: String,
    /// 1-based line.
    pub line: Option<usize>,
    /// What is wrong and what to do.
    pub message: String,
}

/// One instance of a `.cfg` section: its attributes in order.
#[derive(Debug, Clone, PartialEq)]
pub struct CfgInstance {
    /// 1-based line where the instance starts.
    pub line: usize,
    /// `(name without the dash, value)`; a switch has no value. Quotes are removed.
    pub attributes: Vec<(String, Option<String>)>,
}

impl CfgInstance {
    /// The value of attribute `name` (case-insensitive).
    pub fn get(&self, name: &str) -> Option<&str> {
        self.attributes
            .iter()
            .find(|(n, _)| n.eq_ignore_ascii_case(name))
            .and_then(|(_, v)| v.as_deref())
    }

    /// True when the instance has attribute `name` (with or without a value).
    pub fn has(&self, name: &str) -> bool {
        self.attributes
            .iter()
            .any(|(n, _)| n.eq_ignore_ascii_case(name))
    }
}

/// One section (`ROBOT:`, `ARM_CALIB:` …) of a `.cfg` file.
#[derive(Debug, Clone, PartialEq)]
pub struct CfgSection {
    /// Section name.
    pub name: String,
    /// 1-based line of the section header.
    pub line: usize,
    /// Its instances.
    pub instances: Vec<CfgInstance>,
}

/// A parsed `.cfg` file.
#[derive(Debug, Clone, PartialEq)]
pub struct CfgFile {
    /// The domain of the first line (`MOC`, `SYS`, `EIO` …).
    pub domain: String,
    /// Sections in file order (a name may appear more than once).
    pub sections: Vec<CfgSection>,
}

impl CfgFile {
    /// Every instance of the sections named `name`.
    pub fn instances<'a>(&'a self, name: &'a str) -> impl Iterator<Item = &'a CfgInstance> + 'a {
        self.sections
            .iter()
            .filter(move |s| s.name.eq_ignore_ascii_case(name))
            .flat_map(|s| s.instances.iter())
    }
}

fn tokens(text: &str, file: &str, line: usize) -> Result<Vec<String>, BackupError> {
    let mut out = Vec::new();
    let mut chars = text.chars().peekable();
    while let Some(&c) = chars.peek() {
        if c.is_whitespace() {
            chars.next();
            continue;
        }
        let mut t = String::new();
        if c == '"' {
            chars.next();
            let mut closed = false;
            for c in chars.by_ref() {
                if c == '"' {
                    closed = true;
                    break;
                }
                t.push(c);
            }
            if !closed {
                return Err(BackupError {
                    file: file.into(),
                    line: Some(line),
                    message: "a quoted value is not closed".into(),
                });
            }
            out.push(format!("\"{t}"));
            continue;
        }
        while let Some(&c) = chars.peek() {
            if c.is_whitespace() {
                break;
            }
            t.push(c);
            chars.next();
        }
        out.push(t);
    }
    Ok(out)
}

/// At most 60 characters of `text`, control characters escaped: for quoting a line of a file
/// that may be binary.
fn shown(text: &str) -> String {
    let mut out: String = text
        .chars()
        .take(60)
        .flat_map(|c| {
            if c.is_control() {
                c.escape_default().collect::<Vec<_>>()
            } else {
                vec![c]
            }
        })
        .collect();
    if text.chars().count() > 60 {
        out.push('…');
    }
    out
}

/// Parses the text of a `.cfg` file (see the module docs).
pub fn parse_cfg(file: &str, text: &str) -> Result<CfgFile, BackupError> {
    let err = |line: usize, message: String| BackupError {
        file: file.into(),
        line: Some(line),
        message,
    };
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l));
    let (_, first) = lines
        .next()
        .ok_or_else(|| err(1, "the file is empty: not an ABB configuration file".into()))?;
    let domain = first
        .split(':')
        .next()
        .filter(|d| !d.is_empty() && first.contains(":CFG_"))
        .ok_or_else(|| {
            err(
                1,
                format!(
                    "'{}' is not the header of an ABB configuration file (`MOC:CFG_1.0:…`)",
                    shown(first)
                ),
            )
        })?
        .to_string();
    let mut sections: Vec<CfgSection> = Vec::new();
    let mut pending: Option<(usize, String)> = None;
    let flush = |pending: &mut Option<(usize, String)>,
                 sections: &mut Vec<CfgSection>|
     -> Result<(), BackupError> {
        let Some((line, text)) = pending.take() else {
            return Ok(());
        };
        let section = sections.last_mut().ok_or_else(|| {
            err(
                line,
                "an instance before any section header (`NAME:`)".into(),
            )
        })?;
        let toks = tokens(&text, file, line)?;
        let mut attributes = Vec::new();
        let mut i = 0;
        while i < toks.len() {
            let t = &toks[i];
            let Some(name) = t.strip_prefix('-').filter(|n| {
                n.chars()
                    .next()
                    .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
            }) else {
                let hint = match i.checked_sub(1).map(|k| &toks[k]) {
                    Some(prev) if prev.starts_with('"') && prev.contains(" -") => format!(
                        " (the quoted value `{}` takes in attributes: is its closing quote missing?)",
                        shown(prev)
                    ),
                    _ => String::new(),
                };
                return Err(err(
                    line,
                    format!(
                        "in section {}: expected an attribute `-name`, found `{}`{hint}",
                        section.name,
                        shown(t)
                    ),
                ));
            };
            let value = toks
                .get(i + 1)
                .filter(|v| v.starts_with('"') || v.parse::<f64>().is_ok() || !v.starts_with('-'));
            match value {
                Some(v) => {
                    attributes.push((
                        name.to_string(),
                        Some(v.trim_start_matches('"').to_string()),
                    ));
                    i += 2;
                }
                None => {
                    attributes.push((name.to_string(), None));
                    i += 1;
                }
            }
        }
        section.instances.push(CfgInstance { line, attributes });
        Ok(())
    };
    for (n, raw) in lines {
        let l = raw.trim_end();
        if l.trim_start().starts_with('#') {
            flush(&mut pending, &mut sections)?;
            continue;
        }
        if l.trim().is_empty() {
            flush(&mut pending, &mut sections)?;
            continue;
        }
        let continued = pending.is_some();
        if !continued && !l.starts_with(char::is_whitespace) && l.ends_with(':') {
            sections.push(CfgSection {
                name: l.trim_end_matches(':').trim().to_string(),
                line: n,
                instances: Vec::new(),
            });
            continue;
        }
        let (body, more) = match l.strip_suffix('\\') {
            Some(b) => (b, true),
            None => (l, false),
        };
        match &mut pending {
            Some((_, text)) => {
                text.push(' ');
                text.push_str(body);
            }
            None => pending = Some((n, body.to_string())),
        }
        if !more {
            flush(&mut pending, &mut sections)?;
        }
    }
    flush(&mut pending, &mut sections)?;
    Ok(CfgFile { domain, sections })
}

/// A robot (mechanical unit of type robot) as `MOC.cfg` describes it.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotUnit {
    /// Instance name (`ROB_1`).
    pub name: String,
    /// ABB's type string (`ROB1_120_0.58_3`).
    pub robot_type: String,
    /// `-use_robot_calib`, when given (`r1_calib`, `r1_uncalib`).
    pub robot_calib: Option<String>,
    /// World → base (mm), when the backup sets a base frame.
    pub base_frame: Option<Pose>,
    /// The mechanical unit the base frame is coordinated with (a track or gantry).
    pub base_frame_coordinated: Option<String>,
    /// Line of the instance in MOC.cfg.
    pub line: usize,
}

/// One piece of evidence about ABB's Absolute Accuracy in a backup.
#[derive(Debug, Clone, PartialEq)]
pub struct AbsAccSign {
    /// Whether this sign says the controller applies Absolute Accuracy.
    pub active: bool,
    /// What it is, with file and line.
    pub evidence: String,
}

/// What a backup says about Absolute Accuracy.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct AbsoluteAccuracy {
    /// The signs read (for and against).
    pub signs: Vec<AbsAccSign>,
}

impl Backup {
    /// The tasks that drive a robot ([`TaskDrive::Robot`]), in folder order.
    pub fn robot_tasks(&self) -> Vec<&Task> {
        self.tasks
            .iter()
            .filter(|t| matches!(t.drive, Some(TaskDrive::Robot { .. })))
            .collect()
    }
}

impl AbsoluteAccuracy {
    /// True when any sign says it is active.
    pub fn active(&self) -> bool {
        self.signs.iter().any(|s| s.active)
    }

    /// True when some signs say active and others say not.
    pub fn signs_disagree(&self) -> bool {
        self.active() && self.signs.iter().any(|s| !s.active)
    }
}

/// A RAPID task of a backup and its module files.
#[derive(Debug, Clone, PartialEq)]
pub struct Task {
    /// Folder name (`TASK1`).
    pub folder: String,
    /// Task name from backinfo.txt (`T_ROB1`), when given.
    pub name: Option<String>,
    /// `PROGMOD` modules, then `SYSMOD` modules, each sorted by file name.
    pub modules: Vec<PathBuf>,
    /// What the task drives, for a task of a backup (`None` for module files and folders).
    pub drive: Option<TaskDrive>,
}

impl Task {
    /// `TASK1 (T_ROB1)`, or the folder alone.
    pub fn label(&self) -> String {
        match &self.name {
            Some(n) => format!("{} ({n})", self.folder),
            None => self.folder.clone(),
        }
    }

    /// Whether `key` names this task: its task name (`T_ROB1`) or its folder (`TASK1`),
    /// ignoring case as RAPID does.
    pub fn is_named(&self, key: &str) -> bool {
        self.folder.eq_ignore_ascii_case(key)
            || self
                .name
                .as_deref()
                .is_some_and(|n| n.eq_ignore_ascii_case(key))
    }
}

/// What a task of a backup drives: from `SYSPAR/SYS.cfg` (`CAB_TASKS`: `-MotionTask`,
/// `-UseMechanicalUnitGroup`; `MECHANICAL_UNIT_GROUP`: `-Robot`, `-MechanicalUnit_1`…) and
/// `SYSPAR/MOC.cfg` (`MECHANICAL_UNIT`: `-use_robot`). A one-robot system without groups has its
/// one motion task drive the robot.
#[derive(Debug, Clone, PartialEq)]
pub enum TaskDrive {
    /// A motion task that drives this robot.
    Robot {
        /// The robot's instance name in MOC.cfg (`ROB_1`).
        unit: String,
        /// The mechanical unit group (`rob1`), in a MultiMove system.
        group: Option<String>,
        /// The group's other mechanical units (tracks, gantries, positioners).
        other_units: Vec<String>,
    },
    /// Not a motion task (a background task): it moves no robot.
    NotMotion {
        /// Where that is said.
        evidence: String,
    },
    /// A motion task whose mechanical unit group holds no robot (a positioner, a track).
    NoRobot {
        /// The group's name.
        group: String,
    },
    /// Which robot the task drives could not be read, and why.
    Unknown {
        /// Why.
        why: String,
    },
}

/// A task of `SYS.cfg`'s `CAB_TASKS`.
#[derive(Debug, Clone)]
struct CabTask {
    name: String,
    motion: bool,
    group: Option<String>,
    line: usize,
}

/// What each task folder drives (see [`TaskDrive`]).
fn task_drive(
    name: Option<&str>,
    folders: usize,
    cab: Option<&[CabTask]>,
    groups: &[(String, Option<String>, Vec<String>)],
    robots: &[RobotUnit],
) -> TaskDrive {
    let sys = "SYSPAR/SYS.cfg";
    let only_robot = || match robots {
        [r] => TaskDrive::Robot {
            unit: r.name.clone(),
            group: None,
            other_units: Vec::new(),
        },
        [] => TaskDrive::Unknown {
            why: "MOC.cfg names no robot".into(),
        },
        many => TaskDrive::Unknown {
            why: format!(
                "a system of {} robots, and no mechanical unit group names which one this task drives",
                many.len()
            ),
        },
    };
    let entry = match (name, cab) {
        (Some(n), Some(cab)) => cab.iter().find(|c| c.name.eq_ignore_ascii_case(n)),
        _ => None,
    };
    let Some(entry) = entry else {
        // No word on this task: a backup of one task folder and one robot is that robot's.
        return if folders == 1 && robots.len() <= 1 {
            only_robot()
        } else {
            TaskDrive::Unknown {
                why: match name {
                    None => "backinfo.txt does not name the task folder's task".into(),
                    Some(n) if cab.is_none() => {
                        format!("task {n}: no SYSPAR/SYS.cfg with CAB_TASKS to say what it drives")
                    }
                    Some(n) => format!("task {n} is not in {sys}'s CAB_TASKS"),
                },
            }
        };
    };
    if !entry.motion {
        return TaskDrive::NotMotion {
            evidence: format!(
                "{sys}:{}: task {} has no -MotionTask (a background task)",
                entry.line, entry.name
            ),
        };
    }
    let Some(g) = &entry.group else {
        return only_robot();
    };
    match groups.iter().find(|(n, _, _)| n.eq_ignore_ascii_case(g)) {
        Some((_, Some(robot), units)) => TaskDrive::Robot {
            unit: robot.clone(),
            group: Some(g.clone()),
            other_units: units.clone(),
        },
        Some((_, None, _)) => TaskDrive::NoRobot { group: g.clone() },
        None => TaskDrive::Unknown {
            why: format!(
                "{sys}:{}: task {} uses mechanical unit group \"{g}\", which no MECHANICAL_UNIT_GROUP defines",
                entry.line, entry.name
            ),
        },
    }
}

/// A controller backup.
#[derive(Debug, Clone, PartialEq)]
pub struct Backup {
    /// The backup folder.
    pub root: PathBuf,
    /// Robots of `MOC.cfg`.
    pub robots: Vec<RobotUnit>,
    /// Tasks in folder order.
    pub tasks: Vec<Task>,
    /// Absolute Accuracy evidence.
    pub absolute_accuracy: AbsoluteAccuracy,
    /// `>>ROBOT_TYPE:` of backinfo.txt, when present.
    pub backinfo_robot_type: Option<String>,
}

/// True when `dir` looks like a controller backup: a `RAPID` folder and `SYSPAR/MOC.cfg`.
pub fn is_backup(dir: &Path) -> bool {
    dir.join("RAPID").is_dir() && dir.join("SYSPAR").join("MOC.cfg").is_file()
}

/// The largest `.cfg` or `backinfo.txt` read, bytes (real ones are tens of kB).
pub const MAX_CONFIG_BYTES: u64 = 16 << 20;

fn read_text(path: &Path) -> Result<String, BackupError> {
    if let Ok(meta) = std::fs::metadata(path)
        && meta.len() > MAX_CONFIG_BYTES
    {
        return Err(BackupError {
            file: path.display().to_string(),
            line: None,
            message: format!(
                "{} bytes: larger than the {} MiB a controller's configuration file can be (real ones are tens of kB); is this the backup's own file?",
                meta.len(),
                MAX_CONFIG_BYTES >> 20
            ),
        });
    }
    let bytes = std::fs::read(path).map_err(|e| BackupError {
        file: path.display().to_string(),
        line: None,
        message: format!("cannot read: {e}"),
    })?;
    // Controller files are ISO-8859-1: every byte is one character.
    Ok(match String::from_utf8(bytes) {
        Ok(s) => s,
        Err(e) => e.into_bytes().iter().map(|&b| b as char).collect(),
    })
}

fn number(inst: &CfgInstance, name: &str, file: &str) -> Result<Option<f64>, BackupError> {
    match inst.get(name) {
        None => Ok(None),
        Some(v) => v
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .map(Some)
            .ok_or_else(|| BackupError {
                file: file.into(),
                line: Some(inst.line),
                message: format!("-{name} {v}: not a number"),
            }),
    }
}

/// The farthest a robot's base frame may be from the world origin, mm (1 km): beyond it the
/// numbers are not a cell's (and a metre/millimetre mix-up shows).
pub const MAX_BASE_OFFSET_MM: f64 = 1.0e6;

/// Robots and Absolute Accuracy signs of a parsed `MOC.cfg`.
pub fn robots_of_moc(
    moc: &CfgFile,
    file: &str,
) -> Result<(Vec<RobotUnit>, Vec<AbsAccSign>), BackupError> {
    let mut robots = Vec::new();
    let mut signs = Vec::new();
    for inst in moc.instances("ROBOT") {
        let Some(robot_type) = inst.get("use_robot_type") else {
            continue;
        };
        let name = inst.get("name").unwrap_or("?").to_string();
        // An attribute read here given twice: which one the controller takes is not known.
        // (Others are not read, and a duplicate among them is not this tool's concern.)
        for (a, _) in inst.attributes.iter().filter(|(a, _)| {
            let a = a.to_ascii_lowercase();
            a == "name" || a.starts_with("use_robot_") || a.starts_with("base_frame_")
        }) {
            let n = inst
                .attributes
                .iter()
                .filter(|(b, _)| b.eq_ignore_ascii_case(a))
                .count();
            if n > 1 {
                return Err(BackupError {
                    file: file.into(),
                    line: Some(inst.line),
                    message: format!(
                        "robot {name}: -{a} is given {n} times: which one the controller takes is not known; keep one"
                    ),
                });
            }
        }
        let pos: Vec<Option<f64>> = ["x", "y", "z"]
            .iter()
            .map(|a| number(inst, &format!("base_frame_pos_{a}"), file))
            .collect::<Result<_, _>>()?;
        let quat: Vec<Option<f64>> = ["u0", "u1", "u2", "u3"]
            .iter()
            .map(|a| number(inst, &format!("base_frame_orient_{a}"), file))
            .collect::<Result<_, _>>()?;
        let base_frame = if pos.iter().chain(&quat).any(Option::is_some) {
            let p: Vec<f64> = pos.iter().map(|v| v.unwrap_or(0.0) * 1000.0).collect();
            if let Some((a, v)) = ["x", "y", "z"]
                .iter()
                .zip(pos.iter().map(|v| v.unwrap_or(0.0)))
                .find(|(_, v)| v.abs() > MAX_BASE_OFFSET_MM / 1000.0)
            {
                return Err(BackupError {
                    file: file.into(),
                    line: Some(inst.line),
                    message: format!(
                        "robot {name}: -base_frame_pos_{a} {v:e} m is farther than {} m from the world origin: not a robot cell (the value is in metres)",
                        MAX_BASE_OFFSET_MM / 1000.0
                    ),
                });
            }
            let mut q: Vec<f64> = quat.iter().map(|v| v.unwrap_or(0.0)).collect();
            if quat.iter().all(Option::is_none) {
                q = vec![1.0, 0.0, 0.0, 0.0];
            }
            let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            if (norm - 1.0).abs() > 1e-3 {
                return Err(BackupError {
                    file: file.into(),
                    line: Some(inst.line),
                    message: format!(
                        "robot {name}: -base_frame_orient_u0..u3 has norm {norm:.6}, not a unit quaternion"
                    ),
                });
            }
            Some(Pose::from_translation_quaternion(
                Vector3::new(p[0], p[1], p[2]),
                [q[0], q[1], q[2], q[3]],
            ))
        } else {
            None
        };
        let robot_calib = inst.get("use_robot_calib").map(str::to_string);
        if let Some(c) = &robot_calib {
            let active = !c.to_ascii_lowercase().contains("uncalib");
            signs.push(AbsAccSign {
                active,
                evidence: format!(
                    "{file}:{}: robot {name} -use_robot_calib \"{c}\" ({})",
                    inst.line,
                    if active {
                        "a calibrated set: the controller applies its absolute-accuracy parameters"
                    } else {
                        "uncalibrated"
                    }
                ),
            });
        }
        robots.push(RobotUnit {
            name,
            robot_type: robot_type.to_string(),
            robot_calib,
            base_frame,
            // An empty value is the default ("not moved by another unit"), as ABB's own
            // abb_librws reads it.
            base_frame_coordinated: inst
                .get("base_frame_coordinated")
                .filter(|u| !u.trim().is_empty())
                .map(str::to_string),
            line: inst.line,
        });
    }
    for inst in moc.instances("ARM_CALIB") {
        if let Some(v) = inst.get("absacc_version") {
            signs.push(AbsAccSign {
                active: true,
                evidence: format!(
                    "{file}:{}: ARM_CALIB {} -absacc_version {v} with per-joint error offsets",
                    inst.line,
                    inst.get("name").unwrap_or("?")
                ),
            });
        }
    }
    Ok((robots, signs))
}

/// Reads a controller backup folder.
pub fn read(root: &Path) -> Result<Backup, BackupError> {
    let moc_path = root.join("SYSPAR").join("MOC.cfg");
    let moc_file = moc_path.display().to_string();
    let moc = parse_cfg(&moc_file, &read_text(&moc_path)?)?;
    let (robots, mut signs) = robots_of_moc(&moc, &moc_file)?;
    let info_path = root.join("BACKINFO").join("backinfo.txt");
    let mut backinfo_robot_type = None;
    let mut task_names = Vec::new();
    if info_path.is_file() {
        let text = read_text(&info_path)?;
        let info_file = info_path.display().to_string();
        let mut section = String::new();
        for (i, l) in text.lines().enumerate() {
            let t = l.trim();
            if let Some(s) = t.strip_prefix(">>") {
                section = s.to_string();
                // `>>TASK1: (T_ROB1,Loop_grind,)`
                if let Some((folder, rest)) = s.split_once(':')
                    && folder.starts_with("TASK")
                {
                    let name = rest
                        .trim()
                        .trim_start_matches('(')
                        .split(',')
                        .next()
                        .unwrap_or("")
                        .trim()
                        .to_string();
                    if !name.is_empty() {
                        task_names.push((folder.to_string(), name));
                    }
                }
                continue;
            }
            if section.starts_with("ROBOT_TYPE") && !t.is_empty() && backinfo_robot_type.is_none() {
                backinfo_robot_type = Some(t.to_string());
            }
            if section.starts_with("PRODUCTS_ID") && t.starts_with("603-") {
                signs.push(AbsAccSign {
                    active: true,
                    evidence: format!("{info_file}:{}: option {t} installed", i + 1),
                });
            }
        }
    }
    let rapid = root.join("RAPID");
    let mut folders: Vec<PathBuf> = std::fs::read_dir(&rapid)
        .map_err(|e| BackupError {
            file: rapid.display().to_string(),
            line: None,
            message: format!("cannot list the RAPID folder: {e}"),
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    folders.sort();
    // What each task drives: SYS.cfg's CAB_TASKS and MOC.cfg's mechanical unit groups.
    let sys_path = root.join("SYSPAR").join("SYS.cfg");
    let sys = if sys_path.is_file() {
        let sys_file = sys_path.display().to_string();
        Some(parse_cfg(&sys_file, &read_text(&sys_path)?)?)
    } else {
        None
    };
    let cab: Option<Vec<CabTask>> = sys.as_ref().map(|sys| {
        sys.instances("CAB_TASKS")
            .filter_map(|i| {
                Some(CabTask {
                    name: i.get("Name")?.to_string(),
                    motion: i.has("MotionTask"),
                    group: i.get("UseMechanicalUnitGroup").map(str::to_string),
                    line: i.line,
                })
            })
            .collect()
    });
    // Mechanical unit groups are SYS.cfg's (`-Name "rob1" -Robot "ROB_1" -MechanicalUnit_1
    // "TRACK_1"`, as ABB's abb_librws reads them); MOC.cfg spellings are read too. A group's
    // robot is a mechanical unit, whose `-use_robot` (MOC.cfg MECHANICAL_UNIT) is the ROBOT.
    let unit_robot = |unit: &str| -> String {
        moc.instances("MECHANICAL_UNIT")
            .find(|i| i.get("name").is_some_and(|n| n.eq_ignore_ascii_case(unit)))
            .and_then(|i| i.get("use_robot"))
            .filter(|r| !r.trim().is_empty())
            .unwrap_or(unit)
            .to_string()
    };
    let groups: Vec<(String, Option<String>, Vec<String>)> = sys
        .iter()
        .flat_map(|c| c.instances("MECHANICAL_UNIT_GROUP"))
        .chain(moc.instances("MECHANICAL_UNIT_GROUP"))
        .filter_map(|i| {
            let units = (1..=6)
                .filter_map(|k| {
                    i.get(&format!("MechanicalUnit_{k}"))
                        .or_else(|| i.get(&format!("mech_unit_{k}")))
                })
                .filter(|u| !u.trim().is_empty())
                .map(str::to_string)
                .collect();
            Some((
                i.get("name")?.to_string(),
                i.get("robot")
                    .filter(|r| !r.trim().is_empty())
                    .map(unit_robot),
                units,
            ))
        })
        .collect();
    let n_folders = folders.len();
    let mut tasks = Vec::new();
    for f in folders {
        let folder = f
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let modules = progmod_sysmod(&f);
        let name = task_names
            .iter()
            .find(|(f, _)| f.eq_ignore_ascii_case(&folder))
            .map(|(_, n)| n.clone());
        let drive = task_drive(name.as_deref(), n_folders, cab.as_deref(), &groups, &robots);
        tasks.push(Task {
            folder,
            name,
            modules,
            drive: Some(drive),
        });
    }
    Ok(Backup {
        root: root.to_path_buf(),
        robots,
        tasks,
        absolute_accuracy: AbsoluteAccuracy { signs },
        backinfo_robot_type,
    })
}

/// The controller backup a RAPID file lies in (`BACKUP/RAPID/TASKn/PROGMOD/x.mod` or
/// `…/SYSMOD/x.sys`), if any.
pub fn enclosing_backup(file: &Path) -> Option<PathBuf> {
    let abs = std::fs::canonicalize(file).ok()?;
    abs.ancestors()
        .skip(1)
        .take(4)
        .find(|d| is_backup(d))
        .map(Path::to_path_buf)
}

/// Whether a calibration of `calibration_robot` (a preset name, or a model file's `robot`)
/// may be applied to task `task` of backup `b`: [`absolute_accuracy_verdict`], then
/// [`task_placement`]. The placement's notes include the signs that disagree and the
/// overrides taken.
pub fn check_calibration_fits(
    b: &Backup,
    task: &Task,
    calibration_robot: &str,
    ignore_absolute_accuracy: bool,
    force_robot: bool,
) -> Result<TaskPlacement, String> {
    let aa = absolute_accuracy_verdict(b, ignore_absolute_accuracy)?;
    let mut placement = task_placement(b, task, calibration_robot, force_robot)?;
    placement.notes.splice(0..0, aa);
    Ok(placement)
}

/// Refused (the message names the evidence) when ABB's Absolute Accuracy is active: the
/// controller already corrects, and a second correction doubles it; with
/// `ignore_absolute_accuracy` a note instead.
pub fn absolute_accuracy_verdict(
    b: &Backup,
    ignore_absolute_accuracy: bool,
) -> Result<Option<String>, String> {
    let root = b.root.display();
    let aa = &b.absolute_accuracy;
    if !aa.active() {
        return Ok(None);
    }
    let evidence: Vec<String> = aa
        .signs
        .iter()
        .map(|s| format!("  {} {}", if s.active { "+" } else { "-" }, s.evidence))
        .collect();
    let disagree = if aa.signs_disagree() {
        " (the signs disagree: + says active, - says not)"
    } else {
        ""
    };
    if !ignore_absolute_accuracy {
        return Err(format!(
            "backup {root}: the controller runs ABB's Absolute Accuracy{disagree}: it already corrects the robot's kinematics, and compensating the programs again would double the correction. Evidence:\n{}\nCompensate programs for this robot with its Absolute Accuracy switched off, or pass --ignore-absolute-accuracy if you know it is not in use",
            evidence.join("\n")
        ));
    }
    Ok(Some(format!(
        "backup {root}: Absolute Accuracy signs ignored (--ignore-absolute-accuracy){disagree}:\n{}",
        evidence.join("\n")
    )))
}

/// How a task of a backup stands for compensating or checking it with a robot: what
/// [`task_placement`] finds.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TaskPlacement {
    /// Notes to print (overrides taken, what could not be checked).
    pub notes: Vec<String>,
    /// World → base of the task's robot, when MOC.cfg sets one (mm).
    pub base_frame: Option<Pose>,
    /// Set when the robot's base moves with a track or gantry (`-base_frame_coordinated`):
    /// why every target a move of the task reaches fails.
    pub moving_base: Option<String>,
}

/// What backup `b` says about task `task` driven with `calibration_robot` (a preset name, or a
/// model file's `robot`): refused (the message names both) when the task's robot is another
/// preset, unless `force_robot`; refused when the task drives no robot. Gives the robot's base
/// frame, and marks a base that moves with a track or gantry.
pub fn task_placement(
    b: &Backup,
    task: &Task,
    calibration_robot: &str,
    force_robot: bool,
) -> Result<TaskPlacement, String> {
    let mut out = TaskPlacement::default();
    let root = b.root.display();
    let cal = crate::robots::lookup(calibration_robot)
        .ok()
        .map(|m| m.name)
        .unwrap_or_else(|| calibration_robot.to_string());
    let unit = match &task.drive {
        None => return Ok(out),
        Some(TaskDrive::NotMotion { evidence }) => {
            return Err(format!(
                "backup {root}: task {}: {evidence}: it moves no robot, so it has nothing to compensate",
                task.label()
            ));
        }
        Some(TaskDrive::NoRobot { group }) => {
            return Err(format!(
                "backup {root}: task {}: its mechanical unit group \"{group}\" holds no robot (its MECHANICAL_UNIT_GROUP has no -Robot): it moves no robot",
                task.label()
            ));
        }
        Some(TaskDrive::Unknown { why }) => {
            out.notes.push(format!(
                "backup {root}: task {}: which robot it drives is not read ({why}): the calibration's robot ({cal}) is not checked against the backup",
                task.label()
            ));
            return Ok(out);
        }
        Some(TaskDrive::Robot { unit, .. }) => unit,
    };
    let Some(r) = b.robots.iter().find(|r| r.name.eq_ignore_ascii_case(unit)) else {
        out.notes.push(format!(
            "backup {root}: task {} drives robot {unit}, which MOC.cfg's ROBOT section does not describe: the calibration's robot ({cal}) is not checked",
            task.label()
        ));
        return Ok(out);
    };
    let preset = crate::robots::preset_for_abb_type(&r.robot_type);
    if !matches!(&preset, Ok(p) if p.preset == cal) {
        let theirs = match &preset {
            Ok(p) => format!("preset {}", p.preset),
            Err(e) => e.to_string(),
        };
        let msg = format!(
            "backup {root}: task {} drives SYSPAR/MOC.cfg:{} robot {} \"{}\" ({theirs}), the calibration is of {cal}",
            task.label(),
            r.line,
            r.name,
            r.robot_type
        );
        if !force_robot {
            return Err(format!(
                "{msg}: give a calibration of this robot, or pass --force-robot if they are the same arm"
            ));
        }
        out.notes.push(format!("{msg} (--force-robot)"));
    }
    if let Some(unit) = &r.base_frame_coordinated {
        out.moving_base = Some(format!(
            "SYSPAR/MOC.cfg:{} robot {}'s base frame is coordinated with mechanical unit \"{unit}\" (a track or gantry): the base moves with the external axes, which a static correction cannot follow; not compensated",
            r.line, r.name
        ));
    }
    out.base_frame = r.base_frame;
    Ok(out)
}

/// The backup (of `backups`) whose tasks include `task`.
pub fn backup_of<'a>(task: &Task, backups: &'a [Backup]) -> Option<&'a Backup> {
    task.drive.as_ref()?;
    backups.iter().find(|b| {
        b.tasks
            .iter()
            .any(|t| t.folder == task.folder && t.modules == task.modules)
    })
}

/// The task of backup `b` whose modules include `file`.
pub fn task_of_file<'a>(b: &'a Backup, file: &Path) -> Option<&'a Task> {
    let want = std::fs::canonicalize(file).ok()?;
    b.tasks.iter().find(|t| {
        t.modules
            .iter()
            .any(|m| std::fs::canonicalize(m).is_ok_and(|c| c == want))
    })
}

/// A `--calibration [TASK=]FILE` argument: the calibration for one task of a backup (named by
/// its task name, `T_ROB1`, or its folder, `TASK1`), or for all.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationSpec {
    /// The task it is for; `None`: every task of a one-robot program.
    pub task: Option<String>,
    /// The calibration file.
    pub path: PathBuf,
}

impl std::str::FromStr for CalibrationSpec {
    type Err = String;

    /// `FILE` or `TASK=FILE`; `TASK` is a RAPID name (a letter, then letters, digits and `_`).
    /// A file whose name holds `=` is given with a folder: `./a=b.json`.
    fn from_str(s: &str) -> Result<Self, String> {
        let (task, path) = match s.split_once('=') {
            Some((t, p))
                if t.chars().next().is_some_and(|c| c.is_ascii_alphabetic())
                    && t.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') =>
            {
                (Some(t.to_string()), p)
            }
            _ => (None, s),
        };
        if path.trim().is_empty() {
            return Err(format!(
                "expected FILE or TASK=FILE (a calibration from `rapidfix calibrate`), got '{s}'"
            ));
        }
        Ok(CalibrationSpec {
            task,
            path: PathBuf::from(path),
        })
    }
}

/// Checks `--calibration` arguments against the tasks: at most one without a task, every
/// `TASK=` naming one task of `tasks` and no task named twice. A usage error otherwise, listing
/// the tasks.
pub fn check_calibration_specs(tasks: &[Task], specs: &[CalibrationSpec]) -> Result<(), String> {
    let list = || {
        let v: Vec<String> = tasks
            .iter()
            .filter(|t| t.drive.is_some())
            .map(Task::label)
            .collect();
        if v.is_empty() {
            "none: the paths are not a controller backup".to_string()
        } else {
            v.join(", ")
        }
    };
    if specs.iter().filter(|s| s.task.is_none()).count() > 1 {
        return Err(
            "--calibration FILE is given more than once without a task: give one, or TASK=FILE per task of a MultiMove backup"
                .into(),
        );
    }
    let mut seen: Vec<&str> = Vec::new();
    for s in specs {
        let Some(key) = &s.task else { continue };
        let hits: Vec<&Task> = tasks
            .iter()
            .filter(|t| t.drive.is_some() && t.is_named(key))
            .collect();
        match hits.as_slice() {
            [] => {
                return Err(format!(
                    "--calibration {key}={}: no task {key} (the backup's tasks: {})",
                    s.path.display(),
                    list()
                ));
            }
            [t] => {
                let label = t.label();
                if seen.contains(&t.folder.as_str()) {
                    return Err(format!(
                        "--calibration: task {label} is given two calibrations: give one"
                    ));
                }
                seen.push(&t.folder);
            }
            _ => {
                return Err(format!(
                    "--calibration {key}=…: names several tasks; use the task folder (TASK1 …)"
                ));
            }
        }
    }
    Ok(())
}

/// Which of `specs` task `task` (of backup `backup`, if any) is compensated with, or why it
/// is left alone (`Ok(Err(reason))`). A calibration without a task applies to a one-robot
/// program; in a MultiMove backup every task needs its own (`Err`, a usage error).
pub fn calibration_for(
    task: &Task,
    backup: Option<&Backup>,
    specs: &[CalibrationSpec],
) -> Result<Result<usize, String>, String> {
    if let Some(i) = specs
        .iter()
        .position(|s| s.task.as_deref().is_some_and(|k| task.is_named(k)))
    {
        return Ok(Ok(i));
    }
    let moves_no_robot = match &task.drive {
        Some(TaskDrive::NotMotion { evidence }) => Some(evidence.clone()),
        Some(TaskDrive::NoRobot { group }) => Some(format!(
            "its mechanical unit group \"{group}\" holds no robot"
        )),
        _ => None,
    };
    if let Some(why) = moves_no_robot {
        return Ok(Err(format!("{why}: it moves no robot; left alone")));
    }
    let Some(bare) = specs.iter().position(|s| s.task.is_none()) else {
        return Ok(Err(format!(
            "no calibration given for it (--calibration {}=FILE): left alone",
            task.name.as_deref().unwrap_or(&task.folder)
        )));
    };
    if let Some(b) = backup
        && b.robots.len() > 1
    {
        let tasks: Vec<String> = b.robot_tasks().into_iter().map(Task::label).collect();
        return Err(format!(
            "--calibration {}: backup {} is a MultiMove system of {} robots: give each task its own robot's calibration as --calibration TASK=FILE (its motion tasks: {})",
            specs[bare].path.display(),
            b.root.display(),
            b.robots.len(),
            tasks.join(", ")
        ));
    }
    Ok(Ok(bare))
}

/// The RAPID files of a task folder (`PROGMOD/`, `SYSMOD/`, or the folder's own module files).
fn task_modules(dir: &Path) -> Vec<PathBuf> {
    let out = progmod_sysmod(dir);
    if out.is_empty() {
        module_files(dir)
    } else {
        out
    }
}

/// The module files of a task folder's `PROGMOD/`, then its `SYSMOD/`.
fn progmod_sysmod(dir: &Path) -> Vec<PathBuf> {
    let mut out = module_files(&dir.join("PROGMOD"));
    out.extend(module_files(&dir.join("SYSMOD")));
    out
}

/// The RAPID module files (`.mod`, `.modx`, `.sys`, `.sysx`, `.prg`) directly in `dir`, sorted
/// (none when it cannot be listed).
fn module_files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|r| r.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    v.retain(|p| {
        p.is_file()
            && p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                matches!(
                    e.to_ascii_lowercase().as_str(),
                    "mod" | "modx" | "sys" | "sysx" | "prg"
                )
            })
    });
    v.sort();
    v
}

/// What `PATH…` arguments name, as tasks: module files (together one task, `files`), a task
/// folder (`TASK1/` with `PROGMOD/` and `SYSMOD/`, or a folder of modules: one task), or a
/// controller backup (its `RAPID/TASK*` tasks; `HOME/` is read only when named). Also returns the
/// backups met, for what they say about the robot.
pub fn tasks_of_paths(paths: &[PathBuf]) -> Result<(Vec<Task>, Vec<Backup>), BackupError> {
    let mut tasks = Vec::new();
    let mut backups = Vec::new();
    let mut loose = Vec::new();
    for p in paths {
        if p.is_dir() {
            if is_backup(p) {
                let b = read(p)?;
                if b.tasks.iter().all(|t| t.modules.is_empty()) {
                    return Err(BackupError {
                        file: p.join("RAPID").display().to_string(),
                        line: None,
                        message: format!(
                            "the backup holds no RAPID module ({} task folders, none with .mod/.sys files in PROGMOD/ or SYSMOD/): nothing to read; is the backup complete?",
                            b.tasks.len()
                        ),
                    });
                }
                tasks.extend(b.tasks.iter().cloned());
                backups.push(b);
            } else {
                let modules = task_modules(p);
                if modules.is_empty() {
                    return Err(BackupError {
                        file: p.display().to_string(),
                        line: None,
                        message: "a folder with no RAPID modules: give module files (.mod, .sys, .prg), a task folder (PROGMOD/, SYSMOD/) or a controller backup (RAPID/, SYSPAR/MOC.cfg)".into(),
                    });
                }
                tasks.push(Task {
                    folder: p.display().to_string(),
                    name: None,
                    modules,
                    drive: None,
                });
            }
        } else {
            if !loose.is_empty() && loose.contains(p) {
                continue;
            }
            loose.push(p.clone());
        }
    }
    if !loose.is_empty() {
        tasks.insert(
            0,
            Task {
                folder: "files".into(),
                name: None,
                modules: loose,
                drive: None,
            },
        );
    }
    Ok((tasks, backups))
}

#[cfg(test)]
mod tests {
    use super::*;

    const MOC: &str = "MOC:CFG_1.0:6:0::\n#\nROBOT:\n\n      -name \"ROB_1\" -use_robot_serial_number \"rob_1\"\\\n      -use_robot_type \"ROB1_140_0.81_6\" -use_robot_calib \"r1_uncalib\"\\\n      -base_frame_pos_x 1.5 -base_frame_pos_z 2 -base_frame_orient_u0 0\\\n      -base_frame_orient_u1 1 -use_kinematic_corvec  -base_mass -0.5\n#\nARM_CALIB:\n\n      -name \"rob1_1\"\n";

    #[test]
    fn cfg_instances_switches_negative_numbers_and_base_frames() {
        let cfg = parse_cfg("MOC.cfg", MOC).expect("parses");
        assert_eq!(cfg.domain, "MOC");
        let r = cfg.instances("ROBOT").next().expect("robot");
        assert_eq!(r.line, 5);
        assert_eq!(r.get("use_robot_type"), Some("ROB1_140_0.81_6"));
        assert!(r.has("use_kinematic_corvec") && r.get("use_kinematic_corvec").is_none());
        assert_eq!(r.get("base_mass"), Some("-0.5"));
        let (robots, signs) = robots_of_moc(&cfg, "MOC.cfg").expect("robots");
        let b = robots[0].base_frame.expect("base frame");
        assert!(
            (b.t - Vector3::new(1500.0, 0.0, 2000.0)).norm() < 1e-9,
            "metres → mm"
        );
        assert!((b.r[(2, 2)] + 1.0).abs() < 1e-12, "half a turn about x");
        assert_eq!(signs.len(), 1);
        assert!(!signs[0].active);
    }

    #[test]
    fn cfg_errors_name_the_line() {
        let e = parse_cfg("x.cfg", "MOC:CFG_1.0::\nROBOT:\n\n  -name \"ROB_1 -x 1\n").unwrap_err();
        assert_eq!(e.line, Some(4));
        let e = parse_cfg("x.cfg", "hello\n").unwrap_err();
        assert_eq!(e.line, Some(1));
        let e = parse_cfg("x.cfg", "MOC:CFG_1.0::\nROBOT:\n\n  name 1\n").unwrap_err();
        assert!(e.message.contains("expected an attribute"), "{e}");
    }
}
