//! `rapidfix targets` (alias `inspect`): lists every target, tool and work
//! object of RAPID files with usages and warnings, as a table or JSON.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, bail};
use rapidfix::rapid;

/// Arguments of `rapidfix targets`.
#[derive(clap::Args, Debug)]
pub struct TargetsArgs {
    /// RAPID files (.mod, .modx, .prg, .sys), task folders (PROGMOD/, SYSMOD/) or controller
    /// backups (RAPID/TASK*/…, SYSPAR/MOC.cfg). The modules of one task are read together:
    /// moves in one module reach targets declared in another.
    #[arg(required = true, value_name = "PATH")]
    pub files: Vec<PathBuf>,
    /// Print a JSON array (one object per literal value) instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Print only the per-task, per-module summary (robtargets, moves, tools, work objects,
    /// external axes, run-time changes), not every target.
    #[arg(long, conflicts_with = "json")]
    pub summary: bool,
}

/// What a task of a backup drives, for the summary.
fn drive_text(task: &rapidfix::backup::Task, backups: &[rapidfix::backup::Backup]) -> String {
    use rapidfix::backup::TaskDrive;
    match &task.drive {
        None => String::new(),
        Some(TaskDrive::Robot {
            unit, other_units, ..
        }) => {
            let robot = rapidfix::backup::backup_of(task, backups)
                .and_then(|b| b.robots.iter().find(|r| r.name.eq_ignore_ascii_case(unit)));
            let mut s = match robot {
                Some(r) => {
                    let preset = rapidfix::robots::preset_for_abb_type(&r.robot_type)
                        .map(|p| format!("preset {}", p.preset))
                        .unwrap_or_else(|e| e.to_string());
                    let moving = r
                        .base_frame_coordinated
                        .as_deref()
                        .map(|u| format!("; its base moves with {u}"))
                        .unwrap_or_default();
                    format!(
                        ": drives {} \"{}\" ({preset}){moving}",
                        r.name, r.robot_type
                    )
                }
                None => format!(": drives {unit}"),
            };
            if !other_units.is_empty() {
                s.push_str(&format!("; its group also has {}", other_units.join(", ")));
            }
            s
        }
        Some(TaskDrive::NotMotion { evidence }) => format!(": moves no robot ({evidence})"),
        Some(TaskDrive::NoRobot { group }) => {
            format!(": moves no robot (mechanical unit group \"{group}\" has none)")
        }
        Some(TaskDrive::Unknown { why }) => format!(": which robot it drives is not read ({why})"),
    }
}

/// Runs `rapidfix targets`.
pub fn run(args: &TargetsArgs) -> anyhow::Result<()> {
    let (tasks, backups) = rapidfix::backup::tasks_of_paths(&args.files)?;
    let mut programs = Vec::new();
    let mut headers = Vec::new();
    let mut summary = String::new();
    for task in &tasks {
        // In file order: the first bad module is the one reported.
        let read = task
            .modules
            .iter()
            .map(|path| -> anyhow::Result<rapid::Program> {
                let bytes = std::fs::read(path)
                    .with_context(|| format!("cannot read {}", path.display()))?;
                if bytes.iter().all(u8::is_ascii_whitespace) {
                    bail!(
                        "{}: the file is empty: nothing to inspect (pass a RAPID module)",
                        path.display()
                    );
                }
                let program = rapid::parse(&path.display().to_string(), bytes)?;
                rapid::check_module(&program)?;
                Ok(program)
            });
        let mut modules = read.collect::<anyhow::Result<Vec<_>>>()?;
        rapid::task::link(&mut modules);
        let several = tasks.len() > 1 || task.folder != "files";
        if several {
            // With several backups, say whose task it is.
            let whose = match rapidfix::backup::backup_of(task, &backups) {
                Some(b) if backups.len() > 1 => format!("{}: ", b.root.display()),
                _ => String::new(),
            };
            summary.push_str(&format!(
                "{whose}task {}{}\n",
                task.label(),
                drive_text(task, &backups)
            ));
            for m in &modules {
                summary.push_str(&format!("  {}\n", rapid::inspect::summary_line(m)));
            }
        }
        for (k, m) in modules.into_iter().enumerate() {
            headers.push((several && k == 0).then(|| {
                format!(
                    "== task {}{} ({} modules)\n",
                    task.folder,
                    task.name
                        .as_deref()
                        .map(|n| format!(" ({n})"))
                        .unwrap_or_default(),
                    task.modules.len()
                )
            }));
            programs.push(m);
        }
    }
    let mut notes = String::new();
    for b in &backups {
        for r in &b.robots {
            let preset = rapidfix::robots::preset_for_abb_type(&r.robot_type)
                .map(|p| format!("preset {}", p.preset))
                .unwrap_or_else(|e| e.to_string());
            notes.push_str(&format!(
                "backup {}: robot {} \"{}\" ({preset}){}\n",
                b.root.display(),
                r.name,
                r.robot_type,
                if b.absolute_accuracy.active() {
                    "; ABB Absolute Accuracy active"
                } else {
                    ""
                }
            ));
        }
    }
    if args.summary && summary.is_empty() {
        for p in &programs {
            summary.push_str(&format!("{}\n", rapid::inspect::summary_line(p)));
        }
    }
    // The tables are written one module at a time (not gathered into one text first: on a
    // large backup they are as large as the modules).
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    let written = if args.summary {
        out.write_all((notes + &summary).as_bytes())
    } else if args.json {
        let items: Vec<serde_json::Value> = programs
            .iter()
            .flat_map(rapid::inspect::json_items)
            .collect();
        out.write_all((serde_json::to_string_pretty(&items)? + "\n").as_bytes())
    } else {
        (|| {
            out.write_all(notes.as_bytes())?;
            if !summary.is_empty() {
                out.write_all(summary.as_bytes())?;
                out.write_all(b"\n")?;
            }
            for (k, (p, h)) in programs.iter().zip(&headers).enumerate() {
                if k > 0 {
                    out.write_all(b"\n")?;
                }
                out.write_all(h.as_deref().unwrap_or("").as_bytes())?;
                out.write_all(rapid::inspect::table(p).as_bytes())?;
            }
            Ok(())
        })()
    };
    match written.and_then(|()| out.flush()) {
        // A closed pipe (`rapidfix targets x.mod | head`) is not an error.
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        r => r.context("cannot write to stdout"),
    }
}
