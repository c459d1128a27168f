//! `rapidfix study points|noise|models`: Monte Carlo sweeps of the calibration on simulated
//! robots, in parallel across cores, each written as a report directory.

use crate::common::{emit, load_model};
use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use rapidfix::output_guard::{Kind as OutputKind, OutputGuard};
use rapidfix::report::{self, html::Report};
use rapidfix::study::{self, StudyOptions};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `rapidfix study`.
#[derive(Args, Debug)]
pub struct StudyArgs {
    #[command(subcommand)]
    kind: Kind,
}

#[derive(Subcommand, Debug)]
enum Kind {
    /// Accuracy vs number of measured poses, optimised vs unoptimised model (Fig. 4.4, 4.5,
    /// Table 4.2).
    Points(PointsArgs),
    /// Accuracy vs the measurement error's mean p and standard deviation (Fig. 4.3).
    Noise(NoiseArgs),
    /// irb140 vs irb140-thesis on robots with and without a joint-3 tilt (SPEC §2.3).
    Models(ModelsArgs),
    /// Gravity compliance of joints 2, 3 on a compliant truth: held-out error vs poses
    /// (geometric vs + compliance), and the landing of a heavy-tool program after a calibration
    /// with a light reflector (text or --json; no report directory).
    Compliance(ComplianceArgs),
}

#[derive(Args, Debug)]
struct ComplianceArgs {
    /// Robot model (preset or model file with link_masses); it is also the simulated robot.
    #[arg(long, default_value = "irb1200-5-0.9")]
    model: String,
    /// True c2,c3 of the simulated robot, rad/(N·m) (ABB's IRB 1200 MOC.cfg JOINT_CALIB -Compl).
    #[arg(long, value_name = "C2,C3", default_value = "1.14e-5,2.64e-5", value_parser = rapidfix::compliance::parse_coefficients)]
    compliance_rad_per_nm: [f64; 2],
    /// Payload of the calibration's reflector: kg,cx,cy,cz (mm in tool0).
    #[arg(long, default_value = "0.3,0,0,50", allow_hyphen_values = true, value_parser = rapidfix::compliance::Payload::parse)]
    reflector: rapidfix::compliance::Payload,
    /// Payload of the program's tool: kg,cx,cy,cz (mm in tool0).
    #[arg(long, default_value = "5,0,0,100", allow_hyphen_values = true, value_parser = rapidfix::compliance::Payload::parse)]
    tool_payload: rapidfix::compliance::Payload,
    /// The program tool's TCP in tool0, x,y,z mm.
    #[arg(long, value_name = "X,Y,Z", default_value = "0,0,150", allow_hyphen_values = true, value_parser = crate::common::three_numbers)]
    tool: String,
    /// Numbers of measured poses (each at least 10).
    #[arg(long, value_delimiter = ',', default_values_t = [30usize, 50, 100, 200], value_parser = campaign_points)]
    sizes: Vec<usize>,
    /// Poses of the calibration whose program landing is measured.
    #[arg(long, default_value_t = 1000, value_parser = campaign_points)]
    landing_poses: usize,
    /// Program targets (random reachable poses).
    #[arg(long, default_value_t = 200, value_parser = crate::common::poses)]
    targets: usize,
    /// Repetitions per setting (at least 1).
    #[arg(long, default_value_t = 5, value_parser = crate::common::reps)]
    reps: usize,
    /// Base seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Fresh validation poses per repetition.
    #[arg(long, default_value_t = 1000, value_parser = crate::common::validation_poses)]
    validation_poses: usize,
    /// Worker threads (default: all cores).
    #[arg(long, value_parser = crate::common::threads)]
    threads: Option<usize>,
    /// Print the study as JSON on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(Args, Debug)]
struct Common {
    /// Repetitions per setting (at least 1, within memory).
    #[arg(long, default_value_t = 20, value_parser = crate::common::reps)]
    reps: usize,
    /// Base seed (each repetition derives its own).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Fresh validation poses per repetition (true error against the simulated robot).
    #[arg(long, default_value_t = 1000, value_parser = crate::common::validation_poses)]
    validation_poses: usize,
    /// Report directory (default: study-points, study-noise or study-models).
    #[arg(long, value_name = "DIR")]
    report: Option<PathBuf>,
    /// Worker threads (1 to 4 × cores; default: all cores; RAYON_NUM_THREADS is honoured too).
    #[arg(long, value_parser = crate::common::threads)]
    threads: Option<usize>,
    /// Print the study as JSON on stdout instead of the text table.
    #[arg(long)]
    json: bool,
    /// Replace an existing rapidfix report directory at --report.
    #[arg(long)]
    force: bool,
}

#[derive(Args, Debug)]
struct PointsArgs {
    #[command(flatten)]
    common: Common,
    /// Numbers of measured poses (each at least 5, within memory).
    #[arg(long, value_delimiter = ',', default_values_t = [10usize, 20, 30, 40, 50, 60], value_parser = crate::common::study_size)]
    sizes: Vec<usize>,
    /// Robot model (preset or model file); it is also the simulated robot.
    #[arg(long, default_value = "irb140")]
    model: String,
}

#[derive(Args, Debug)]
struct NoiseArgs {
    #[command(flatten)]
    common: Common,
    /// Poses per campaign (at least 10, within memory).
    #[arg(long, default_value_t = 30, value_parser = campaign_points)]
    points: usize,
    /// Values of the mean measurement error p per coordinate, mm (σ_s = 0.1 mm).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true, default_values_t = [0.0, 0.05, 0.1, 0.15, 0.2, 0.3], value_parser = crate::common::finite)]
    means: Vec<f64>,
    /// Values of the measuring system's σ_s per coordinate, mm (p = 0).
    #[arg(long, value_delimiter = ',', default_values_t = [0.0, 0.05, 0.1, 0.2, 0.3, 0.4], value_parser = crate::common::non_negative)]
    stds: Vec<f64>,
    /// Robot model (preset or model file); it is also the simulated robot.
    #[arg(long, default_value = "irb140")]
    model: String,
}

#[derive(Args, Debug)]
struct ModelsArgs {
    #[command(flatten)]
    common: Common,
    /// Poses per campaign (at least 10, within memory).
    #[arg(long, default_value_t = 30, value_parser = campaign_points)]
    points: usize,
    /// Tilt of joint 3's axis about y2 of the tilted robot, rad.
    #[arg(long, default_value_t = 0.0005, allow_hyphen_values = true, value_parser = crate::common::finite)]
    tilt: f64,
}

/// `--points` of a study campaign: at least 10 (the reduced model needs them), within memory.
fn campaign_points(s: &str) -> std::result::Result<usize, String> {
    match crate::common::poses(s)? {
        n if n >= 10 => Ok(n),
        n => Err(format!("{n} poses: a campaign needs at least 10")),
    }
}

/// Checks the study's outputs (and its --model file as an input) before the work, and that
/// settings × repetitions fit in memory.
fn check_study(
    c: &Common,
    dir: &std::path::Path,
    model: Option<&str>,
    settings: usize,
) -> Result<()> {
    let runs = (settings as u64).saturating_mul(c.reps as u64);
    if let Err(e) = rapidfix::limits::check_count(
        "--reps",
        runs,
        1,
        "runs (settings × repetitions)",
        rapidfix::limits::BYTES_PER_REPETITION,
    ) {
        crate::common::usage!("{e}");
    }
    let mut guard = OutputGuard::new(c.force);
    if let Some(m) = model {
        crate::common::model_input(&mut guard, "--model", m);
    }
    guard.output("--report", dir, OutputKind::Report);
    crate::common::check_outputs(&guard)
}

/// A progress bar on stderr when it is a terminal (and TERM is not dumb); nothing otherwise.
fn progress_bar(total: usize, what: &str) -> Option<indicatif::ProgressBar> {
    let dumb = std::env::var("TERM").is_ok_and(|t| t == "dumb");
    if !std::io::stderr().is_terminal() || dumb {
        return None;
    }
    let pb = indicatif::ProgressBar::new(total as u64);
    let style = indicatif::ProgressStyle::with_template(
        "{msg} [{bar:40}] {pos}/{len} runs, {elapsed} (eta {eta})",
    )
    .map(|s| s.progress_chars("=> "))
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
    pb.set_style(style);
    pb.set_message(what.to_string());
    Some(pb)
}

fn run_in_pool<T: Send>(threads: Option<usize>, f: impl FnOnce() -> T + Send) -> Result<T> {
    match threads {
        None => Ok(f()),
        Some(n) => {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .context("cannot start the worker threads")?;
            Ok(pool.install(f))
        }
    }
}

fn options(c: &Common) -> StudyOptions {
    StudyOptions {
        reps: c.reps,
        seed: c.seed,
        validation_poses: c.validation_poses,
        ..Default::default()
    }
}

fn finish(
    c: &Common,
    dir: &std::path::Path,
    report: Report,
    json: impl FnOnce() -> Result<String>,
    text: String,
    started: Instant,
) -> Result<()> {
    report.write(dir).context("--report")?;
    let secs = started.elapsed().as_secs_f64();
    let mut out = String::new();
    if c.json {
        out = json()?;
        out.push('\n');
        eprintln!(
            "rapidfix: wrote report {} ({secs:.1} s)",
            dir.join("index.html").display()
        );
    } else {
        out.push_str(&text);
        outln!(
            out,
            "wrote report {} ({secs:.1} s on {} threads)",
            dir.join("index.html").display(),
            rayon::current_num_threads()
        );
    }
    emit(&out)
}

/// Runs `rapidfix study`.
pub fn run(a: &StudyArgs) -> Result<()> {
    let started = Instant::now();
    match &a.kind {
        Kind::Points(p) => {
            let c = &p.common;
            let dir = c.report.clone().unwrap_or_else(|| "study-points".into());
            check_study(c, &dir, Some(&p.model), p.sizes.len())?;
            let model = load_model(&p.model)?;
            let total = p.sizes.len() * c.reps;
            let pb = progress_bar(total, "study points");
            let tick = || {
                if let Some(pb) = &pb {
                    pb.inc(1);
                }
            };
            let s = run_in_pool(c.threads, || {
                study::points(&model, &p.sizes, &options(c), &tick)
            })??;
            if let Some(pb) = &pb {
                pb.finish_and_clear();
            }
            let t = report::study::points_table(&s);
            let text = text_table(
                &format!(
                    "study points: {} ({} repetitions, {} validation poses; errors in mm, mean over repetitions)",
                    s.model, s.reps, s.validation_poses
                ),
                &t,
                &[
                    ("N", "n_points"),
                    ("before", "before_true_mean_mm"),
                    ("true mean", "reduced_true_mean_mm"),
                    ("sd", "reduced_true_sd_mm"),
                    ("true max", "reduced_true_max_mm"),
                    ("fit mean", "reduced_fit_mean_mm"),
                    ("full true", "full_true_mean_mm"),
                    ("full fit", "full_fit_mean_mm"),
                    ("k reduced", "reduced_k_median"),
                    ("k full", "full_k_median"),
                ],
            );
            let pj = || Ok(serde_json::to_string_pretty(&s)?);
            finish(c, &dir, report::study::points_report(&s), pj, text, started)
        }
        Kind::Noise(n) => {
            let c = &n.common;
            let dir = c.report.clone().unwrap_or_else(|| "study-noise".into());
            check_study(c, &dir, Some(&n.model), n.means.len() + n.stds.len())?;
            let model = load_model(&n.model)?;
            let total = (n.means.len() + n.stds.len()) * c.reps;
            let pb = progress_bar(total, "study noise");
            let tick = || {
                if let Some(pb) = &pb {
                    pb.inc(1);
                }
            };
            let s = run_in_pool(c.threads, || {
                study::noise(&model, n.points, &n.means, &n.stds, &options(c), &tick)
            })??;
            if let Some(pb) = &pb {
                pb.finish_and_clear();
            }
            let cols = [
                ("q", "q_mm"),
                ("true mean", "true_mean_mm"),
                ("sd", "true_sd_mm"),
                ("true max", "true_max_mm"),
                ("fit mean", "fit_mean_mm"),
            ];
            let mut text = String::new();
            let mut mc = vec![("p", "mean_p_mm")];
            mc.extend(cols);
            text.push_str(&text_table(
                &format!(
                    "study noise: {} ({} poses, {} repetitions; mm) — vs mean p",
                    s.model, s.points, s.reps
                ),
                &report::study::noise_table(&s, study::NoiseAxis::Mean),
                &mc,
            ));
            let mut sc = vec![("sigma_s", "sigma_s_mm")];
            sc.extend(cols);
            text.push_str(&text_table(
                "— vs σ_s",
                &report::study::noise_table(&s, study::NoiseAxis::Std),
                &sc,
            ));
            let nj = || Ok(serde_json::to_string_pretty(&s)?);
            finish(c, &dir, report::study::noise_report(&s), nj, text, started)
        }
        Kind::Compliance(c) => {
            let model = load_model(&c.model)?;
            let table = crate::common::load_mass_table(&c.model)?.with_context(|| {
                format!(
                    "--model {}: no mass table (link_masses); give a preset with one or a model file with link_masses",
                    c.model
                )
            })?;
            let t = crate::common::parse_numbers::<3>("--tool", &c.tool)?;
            let opts = study::ComplianceStudyOptions {
                table,
                coefficients: c.compliance_rad_per_nm,
                reflector: c.reflector,
                tool_payload: c.tool_payload,
                tool: rapidfix::kinematics::Pose {
                    r: nalgebra::Matrix3::identity(),
                    t: nalgebra::Vector3::new(t[0], t[1], t[2]),
                },
                sizes: c.sizes.clone(),
                landing_poses: c.landing_poses,
                targets: c.targets,
                folds: 5,
                noise: rapidfix::simulation::Noise::default(),
            };
            let sopts = StudyOptions {
                reps: c.reps,
                seed: c.seed,
                validation_poses: c.validation_poses,
                ..Default::default()
            };
            let total = (c.sizes.len() + 1) * c.reps;
            let pb = progress_bar(total, "study compliance");
            let tick = || {
                if let Some(pb) = &pb {
                    pb.inc(1);
                }
            };
            let s = run_in_pool(c.threads, || {
                study::compliance(&model, &opts, &sopts, &tick)
            })??;
            if let Some(pb) = &pb {
                pb.finish_and_clear();
            }
            let mut out = String::new();
            if c.json {
                out.push_str(&serde_json::to_string_pretty(&s)?);
                out.push('\n');
                return emit(&out);
            }
            out.push_str(&format!(
                "study compliance: {} with c2 {:e}, c3 {:e} rad/(N·m); calibration payload {}; {} repetitions ({:.1} s)\n",
                s.model,
                s.coefficients[0],
                s.coefficients[1],
                s.reflector,
                s.reps,
                started.elapsed().as_secs_f64()
            ));
            out.push_str("true held-out RMS on fresh poses, mm (mean ± sd over repetitions)\n");
            out.push_str("  poses   geometric          + compliance       admitted\n");
            for r in &s.sizes {
                out.push_str(&format!(
                    "  {:>5}   {:.4} ± {:.4}    {:.4} ± {:.4}    {}/{}\n",
                    r.points,
                    r.geometric_rms_mm.mean,
                    r.geometric_rms_mm.std,
                    r.compliance_rms_mm.mean,
                    r.compliance_rms_mm.std,
                    r.admitted,
                    s.reps
                ));
            }
            out.push_str(&format!(
                "landing error of a program ({} targets per repetition, pooled), mm\n",
                c.targets
            ));
            for l in &s.landing {
                out.push_str(&format!(
                    "  {:<72} mean {:.4}  rms {:.4}  max {:.4}\n",
                    l.setting, l.error.mean_mm, l.error.rms_mm, l.error.max_mm
                ));
            }
            emit(&out)
        }
        Kind::Models(m) => {
            let c = &m.common;
            let dir = c.report.clone().unwrap_or_else(|| "study-models".into());
            check_study(c, &dir, None, 4)?;
            let total = 4 * c.reps;
            let pb = progress_bar(total, "study models");
            let tick = || {
                if let Some(pb) = &pb {
                    pb.inc(1);
                }
            };
            let s = run_in_pool(c.threads, || {
                study::models(m.points, m.tilt, &options(c), &tick)
            })??;
            if let Some(pb) = &pb {
                pb.finish_and_clear();
            }
            let text = text_table(
                &format!(
                    "study models: {} poses, {} repetitions (mm, mean over repetitions)",
                    s.points, s.reps
                ),
                &report::study::models_table(&s),
                &[
                    ("model / robot", "setting"),
                    ("params", "reduced_params"),
                    ("before", "before_true_mean_mm"),
                    ("true mean", "true_mean_mm"),
                    ("sd", "true_sd_mm"),
                    ("true max", "true_max_mm"),
                    ("fit mean", "fit_mean_mm"),
                ],
            );
            let mj = || Ok(serde_json::to_string_pretty(&s)?);
            finish(c, &dir, report::study::models_report(&s), mj, text, started)
        }
    }
}

fn text_table(title: &str, t: &report::html::Table, cols: &[(&str, &str)]) -> String {
    let idx: Vec<Option<usize>> = cols.iter().map(|(_, c)| t.col(c)).collect();
    let cells: Vec<Vec<String>> = t
        .rows
        .iter()
        .map(|r| {
            idx.iter()
                .map(|i| i.map(|i| r[i].display()).unwrap_or_default())
                .collect()
        })
        .collect();
    let widths: Vec<usize> = cols
        .iter()
        .enumerate()
        .map(|(j, (h, _))| {
            cells
                .iter()
                .map(|r| r[j].chars().count())
                .chain([h.chars().count()])
                .max()
                .unwrap_or(0)
        })
        .collect();
    let mut s = String::new();
    outln!(s, "{title}");
    let line = |v: Vec<String>| -> String {
        v.iter()
            .zip(&widths)
            .enumerate()
            .map(|(j, (c, w))| {
                if j == 0 {
                    format!("{c:<w$}")
                } else {
                    format!("{c:>w$}")
                }
            })
            .collect::<Vec<_>>()
            .join("  ")
    };
    outln!(
        s,
        "{}",
        line(cols.iter().map(|(h, _)| h.to_string()).collect())
    );
    for r in cells {
        outln!(s, "{}", line(r));
    }
    s
}
