//! `rapidfix model show NAME`: a preset (or a model/calibration file) printed as a model file
//! (SPEC §9 `links` + `nominal`), to start the description of another robot from; `--dh` prints
//! a preset's DH table instead. `rapidfix model from-dh TABLE.csv`: a DH table turned into a
//! model file ([`rapidfix::dh`]). `rapidfix model list`: the presets, their robots and where
//! their numbers come from.

use crate::common::{load_model, parse_numbers, usage};
use crate::import::{AngleArg, LengthArg};
use anyhow::{Context, Result};
use clap::{Subcommand, ValueEnum};
use rapidfix::dh::{self, Convention, DhTable, FromDhOptions};
use rapidfix::kinematics::OpKind;
use rapidfix::measurements::{AngleUnit, LengthUnit};
use rapidfix::output_guard::{Kind, OutputGuard};
use rapidfix::{fsutil, model_file, robots};
use std::path::PathBuf;

/// DH convention of a table.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum ConventionArg {
    /// standard (distal) DH: Rz(θ+q) Tz(d) Tx(a) Rx(α) per row
    Dh,
    /// modified (proximal, Craig) DH: Rx(α) Tx(a) Rz(θ+q) Tz(d) per row
    Mdh,
}

/// `rapidfix model …`
#[derive(Subcommand, Debug)]
pub enum ModelCommand {
    /// Print a preset (see `model list`; ABB's spelling `IRB 1200-5/0.9` works too) or a
    /// model file as a model file (JSON).
    Show {
        /// Preset name or model/calibration file.
        name: String,
        /// Print the preset's standard DH table (CSV, mm and degrees) instead, with the
        /// `model from-dh` command that rebuilds the preset from it.
        #[arg(long)]
        dh: bool,
        /// Write to this file instead of stdout.
        #[arg(short, long)]
        output: Option<PathBuf>,
        /// Replace an existing model file at -o (never a file of another kind).
        #[arg(long)]
        force: bool,
    },
    /// Turn a DH table (CSV: one row per joint, header a,alpha,d,theta and optionally offset)
    /// into a complete, minimal, continuous model file: Hayati-Mirmirani where consecutive axes
    /// are parallel, offsets folded, a base link and the measuring tool in link 6.
    FromDh {
        /// The DH table (CSV).
        table: PathBuf,
        /// The table's convention.
        #[arg(long, value_enum)]
        convention: ConventionArg,
        /// Unit of the lengths a and d.
        #[arg(long, value_enum, default_value = "mm")]
        length_unit: LengthArg,
        /// Unit of the angles alpha, theta and offset.
        #[arg(long, value_enum, default_value = "deg")]
        angle_unit: AngleArg,
        /// Measuring tool (flange → measured point) in flange (tool0) coordinates, mm.
        #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true)]
        tool: Option<String>,
        /// Rotation about z from the table's last frame to the flange (tool0), degrees: 0 when
        /// the table's last frame is the flange, 180 for ABB's tool0 on a table that ends in
        /// the link-6 frame of the rapidfix ABB presets.
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        flange_rz_deg: f64,
        /// Joint limits: CSV with header min_deg,max_deg, one row per joint. Default ±360°.
        #[arg(long, value_name = "FILE")]
        limits: Option<PathBuf>,
        /// Model name written as `robot` (default: the table's file name).
        #[arg(long)]
        name: Option<String>,
        /// Output model file (JSON).
        #[arg(short, long)]
        output: PathBuf,
        /// Replace an existing model file at -o (never a file of another kind).
        #[arg(long)]
        force: bool,
    },
    /// List the presets: name, robot, and the sources of their lengths and joint ranges.
    List,
}

fn write_or_print(output: &Option<PathBuf>, text: &str) -> Result<()> {
    match output {
        Some(p) => fsutil::write_atomic(p, text.as_bytes())
            .with_context(|| format!("cannot write {}", p.display())),
        None => crate::common::emit(text),
    }
}

/// Runs `rapidfix model …`.
pub fn run(c: &ModelCommand) -> Result<()> {
    match c {
        ModelCommand::Show {
            name,
            dh,
            output,
            force,
        } => {
            if let Some(p) = output {
                let mut guard = OutputGuard::new(*force);
                crate::common::model_input(&mut guard, "NAME", name);
                guard.output("-o", p, Kind::Model);
                crate::common::check_outputs(&guard)?;
            }
            if *dh {
                let Some(pt) = dh::preset_table(name) else {
                    if robots::preset(name).is_some() {
                        anyhow::bail!(
                            "'{name}' has no DH table of its own (irb140-thesis is another parameterisation of the IRB 140: `rapidfix model show irb140 --dh`)"
                        );
                    }
                    usage!(
                        "--dh: '{name}' is not a preset with a DH table (the ABB presets but irb140-thesis, ur5, ur10: see `rapidfix model list`)"
                    );
                };
                let tool = pt.tool_mm.map(|v| v.to_string()).join(",");
                let comment = format!(
                    "{name}: standard DH (a, d in mm; alpha, theta, offset in degrees)\nrebuild the preset: rapidfix model from-dh {name}.csv --convention dh --flange-rz-deg {} --tool {tool} -o {name}.json",
                    pt.flange_rz_deg
                );
                return write_or_print(output, &pt.table.to_csv(&comment));
            }
            let model = load_model(name)?;
            let mut doc = model_file::model_document(&model);
            // The preset's link masses (joint compliance, `calibrate --compliance`).
            if let Some(t) = crate::common::load_mass_table(name)? {
                doc["link_masses"] = t.to_json();
            }
            let text = serde_json::to_string_pretty(&doc)? + "\n";
            write_or_print(output, &text)
        }
        ModelCommand::FromDh {
            table,
            convention,
            length_unit,
            angle_unit,
            tool,
            flange_rz_deg,
            limits,
            name,
            output,
            force,
        } => {
            let mut guard = OutputGuard::new(*force);
            guard.input("TABLE", table);
            if let Some(l) = limits {
                guard.input("--limits", l);
            }
            guard.output("-o", output, Kind::Model);
            crate::common::check_outputs(&guard)?;
            if !(flange_rz_deg.is_finite() && flange_rz_deg.abs() <= 360.0) {
                usage!("--flange-rz-deg takes degrees in [-360, 360], got {flange_rz_deg}");
            }
            let tool_mm = match tool {
                Some(t) => parse_numbers::<3>("--tool", t)?,
                None => [0.0; 3],
            };
            if tool_mm.iter().any(|v| v.abs() > model_file::MAX_LENGTH_MM) {
                usage!(
                    "--tool {}: beyond {} mm; the tool is in mm",
                    tool.as_deref().unwrap_or(""),
                    model_file::MAX_LENGTH_MM
                );
            }
            let conv = match convention {
                ConventionArg::Dh => Convention::Standard,
                ConventionArg::Mdh => Convention::Modified,
            };
            let t = DhTable::read(
                table,
                conv,
                match length_unit {
                    LengthArg::Mm => LengthUnit::Mm,
                    LengthArg::M => LengthUnit::M,
                },
                match angle_unit {
                    AngleArg::Deg => AngleUnit::Deg,
                    AngleArg::Rad => AngleUnit::Rad,
                },
            )?;
            for (row, given, exact) in t.snapped_twists() {
                eprintln!(
                    "rapidfix: note: {}: row {row}: alpha {given} rad taken as {} (consecutive axes parallel: Hayati-Mirmirani)",
                    table.display(),
                    if exact == 0.0 { "0" } else { "π" }
                );
            }
            let limits_rad = match limits {
                Some(p) => dh::read_limits(p)?,
                None => {
                    eprintln!(
                        "rapidfix: note: no --limits: joint limits set to ±360°; give the data sheet's (CSV min_deg,max_deg) so that compensation checks targets against them"
                    );
                    vec![(-2.0 * std::f64::consts::PI, 2.0 * std::f64::consts::PI); 6]
                }
            };
            let name = name.clone().unwrap_or_else(|| {
                table
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_else(|| "custom".into())
            });
            let model = dh::to_model(
                &t,
                &FromDhOptions {
                    name,
                    tool_mm,
                    flange_rz_rad: flange_rz_deg.to_radians(),
                    limits_rad,
                },
            )
            .map_err(anyhow::Error::msg)
            .with_context(|| format!("{}", table.display()))?;
            let doc = model_file::model_document(&model);
            // The file must load back as it is written (and pass the model-file checks).
            let loaded = model_file::from_document(doc.clone(), &output.display().to_string())?;
            for w in model_file::model_warnings(&loaded.model) {
                eprintln!("rapidfix: warning: {}: {w}", output.display());
            }
            let text = serde_json::to_string_pretty(&doc)? + "\n";
            fsutil::write_atomic(output, text.as_bytes())
                .with_context(|| format!("cannot write {}", output.display()))?;
            let hm: Vec<&str> = model
                .links
                .iter()
                .filter(|l| {
                    l.ops.iter().any(|o| o.joint.is_some())
                        && l.ops.iter().any(|o| o.kind == OpKind::Ry)
                })
                .map(|l| l.name.as_str())
                .collect();
            eprintln!(
                "wrote {} ({} table, {} parameters; Hayati-Mirmirani on link{} {} where consecutive axes are parallel; flange rz {}°)",
                output.display(),
                match conv {
                    Convention::Standard => "standard-DH",
                    Convention::Modified => "modified-DH",
                },
                model.n_params(),
                if hm.len() == 1 { "" } else { "s" },
                if hm.is_empty() {
                    "none".to_string()
                } else {
                    hm.join(", ")
                },
                flange_rz_deg
            );
            Ok(())
        }
        ModelCommand::List => {
            let mut out = String::new();
            for p in robots::preset_infos() {
                outln!(out, "{:<18} {}", p.name, p.robot);
                outln!(out, "{:<18}   lengths: {}", "", p.geometry_source);
                outln!(out, "{:<18}   joint ranges: {}", "", p.limits_source);
            }
            crate::common::emit(&out)
        }
    }
}
