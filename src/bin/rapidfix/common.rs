//! Argument helpers shared by the subcommands.

use anyhow::{Context, Result, bail};
use rapidfix::kinematics::Model;
use rapidfix::{model_file, robots};
use std::path::Path;

/// Resolves `--model`: a preset name (or ABB's spelling of it, `IRB 1200-5/0.9`) or a
/// model/calibration file. Robots rapidfix refuses (parallelogram, 7-axis) say why.
pub fn load_model(spec: &str) -> Result<Model> {
    let err = match robots::lookup(spec) {
        Ok(m) => return Ok(m),
        Err(e) => e,
    };
    let path = Path::new(spec);
    if !path.exists() {
        match err {
            robots::PresetError::Unknown { .. } => {
                bail!("--model {err} and no such file")
            }
            _ => bail!("--model {err}"),
        }
    }
    let model = model_file::load(path)?.model;
    for w in model_file::model_warnings(&model) {
        eprintln!("rapidfix: warning: {spec}: {w}");
    }
    Ok(model)
}

/// The mass table of `--model`: a preset's ([`rapidfix::compliance::preset_table`]), or a model
/// file's `link_masses` (else the table of the preset its `robot` names); `None` without one.
pub fn load_mass_table(spec: &str) -> Result<Option<rapidfix::compliance::MassTable>> {
    if let Ok(m) = robots::lookup(spec) {
        return Ok(rapidfix::compliance::preset_table(&m.name));
    }
    let loaded = model_file::load(Path::new(spec))?;
    rapidfix::compliance::MassTable::of_document(&loaded.document)
        .map_err(|(key, m)| anyhow::anyhow!("{spec}: key '{key}': {m}"))
}

/// `N` comma-separated finite numbers; the message does not name the flag.
fn numbers<const N: usize>(s: &str) -> std::result::Result<[f64; N], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != N {
        return Err(format!("takes {N} comma-separated numbers, got '{s}'"));
    }
    let mut out = [0.0; N];
    for (o, p) in out.iter_mut().zip(&parts) {
        *o = p
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("'{p}' is not a finite number"))?;
    }
    Ok(out)
}

/// Parses `a,b,c` (or more) numbers for a flag; a bad value is a usage error (exit 2).
pub fn parse_numbers<const N: usize>(flag: &str, s: &str) -> Result<[f64; N]> {
    numbers::<N>(s).map_err(|m| anyhow::Error::new(UsageError(format!("{flag} {m}"))))
}

/// Writes `text` to stdout; a closed pipe (`rapidfix … | head`) is not an error.
pub fn emit(text: &str) -> Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        r => r.context("cannot write to stdout"),
    }
}

/// A bad flag value or combination: the command exits 2 (usage), like clap's own errors.
#[derive(Debug)]
pub struct UsageError(pub String);

impl std::fmt::Display for UsageError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for UsageError {}

/// Returns early with a [`UsageError`] (exit code 2).
macro_rules! usage {
    ($($t:tt)*) => {
        return Err(anyhow::Error::new($crate::common::UsageError(format!($($t)*))))
    };
}
pub(crate) use usage;

/// Runs the output guard of a command (before its work): a path that is an input or two
/// outputs at once exits 2, a file that must not be replaced exits 1. Says which stale
/// temporary files of killed runs it removed.
pub fn check_outputs(g: &rapidfix::output_guard::OutputGuard) -> Result<()> {
    match g.check() {
        Ok(c) => {
            for p in c.removed_stale {
                eprintln!(
                    "rapidfix: removed {} (left by a run that was killed)",
                    p.display()
                );
            }
            Ok(())
        }
        Err(e) if e.is_usage() => Err(anyhow::Error::new(UsageError(e.to_string()))),
        Err(e) => Err(e.into()),
    }
}

/// Declares `--model SPEC` as an input of the guard when it names a file (not a preset).
pub fn model_input(g: &mut rapidfix::output_guard::OutputGuard, flag: &str, spec: &str) {
    if robots::preset(spec).is_none() {
        g.input(flag, spec);
    }
}

// Value parsers of the count flags (clap calls them; an error exits 2 naming the flag).
// The limits are those of `rapidfix::limits`.

fn whole(s: &str) -> std::result::Result<u64, String> {
    s.trim()
        .parse::<u64>()
        .map_err(|_| format!("expected a whole number, got '{s}'"))
}

fn count(s: &str, min: u64, what: &str, bytes: u64) -> std::result::Result<usize, String> {
    let v = whole(s)?;
    rapidfix::limits::check_count("", v, min, what, bytes).map_err(|e| e.reason)?;
    usize::try_from(v).map_err(|_| format!("{v} does not fit this machine's address space"))
}

/// `--jobs`, `--threads`: 1 to 4 × cores.
pub fn threads(s: &str) -> std::result::Result<usize, String> {
    let v = whole(s)?;
    rapidfix::limits::check_threads("", v).map_err(|e| e.reason)?;
    Ok(v as usize)
}

/// Numbers of measured poses (`--points`, `--sizes`): at least 1, within memory.
pub fn poses(s: &str) -> std::result::Result<usize, String> {
    count(s, 1, "poses", rapidfix::limits::BYTES_PER_POSE)
}

/// `simulate --points`: at least 1, within memory (a simulated pose is small).
pub fn simulated_poses(s: &str) -> std::result::Result<usize, String> {
    count(s, 1, "poses", rapidfix::limits::BYTES_PER_SIMULATED_POSE)
}

/// `--sizes` of `study points`: at least 5 poses, within memory.
pub fn study_size(s: &str) -> std::result::Result<usize, String> {
    count(s, 5, "poses", rapidfix::limits::BYTES_PER_POSE)
}

/// `--candidates`: at least 1, within memory.
pub fn candidates(s: &str) -> std::result::Result<usize, String> {
    count(s, 1, "candidates", rapidfix::limits::BYTES_PER_CANDIDATE)
}

/// `--validation-poses`: at least 1, within memory.
pub fn validation_poses(s: &str) -> std::result::Result<usize, String> {
    count(s, 1, "poses", rapidfix::limits::BYTES_PER_VALIDATION_POSE)
}

/// `--reps`, `--random-trials`: at least 1, within memory.
pub fn reps(s: &str) -> std::result::Result<usize, String> {
    count(s, 1, "repetitions", rapidfix::limits::BYTES_PER_REPETITION)
}

/// A finite number (`nan`, `inf` refused).
pub fn finite(s: &str) -> std::result::Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(format!("expected a finite number, got '{s}'")),
    }
}

/// A finite number ≥ 0.
pub fn non_negative(s: &str) -> std::result::Result<f64, String> {
    match finite(s)? {
        v if v >= 0.0 => Ok(v),
        v => Err(format!("expected a number of at least 0, got {v}")),
    }
}

/// Three comma-separated finite numbers (`X,Y,Z`), kept as given.
pub fn three_numbers(s: &str) -> std::result::Result<String, String> {
    numbers::<3>(s)?;
    Ok(s.to_string())
}

/// Six comma-separated finite numbers (`X,Y,Z,RZ,RY,RX`), kept as given.
pub fn six_numbers(s: &str) -> std::result::Result<String, String> {
    numbers::<6>(s)?;
    Ok(s.to_string())
}

/// clap value parser of `--base-frame x,y,z,qw,qx,qy,qz` (mm; quaternion [w,x,y,z] as RAPID,
/// normalised when within 1e-3 of unit length): the controller's world → base transform.
pub fn base_frame(s: &str) -> Result<rapidfix::kinematics::Pose, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("expected x,y,z,qw,qx,qy,qz (7 numbers), got '{s}'"))?;
    if v.len() != 7 || v.iter().any(|x| !x.is_finite()) {
        return Err(format!(
            "expected x,y,z,qw,qx,qy,qz (7 finite numbers: mm and a quaternion), got '{s}'"
        ));
    }
    if let Some(x) = v[..3]
        .iter()
        .find(|x| x.abs() > rapidfix::backup::MAX_BASE_OFFSET_MM)
    {
        return Err(format!(
            "the base position {x:e} mm is farther than {} km from the world origin: not a robot cell (x,y,z are in mm)",
            rapidfix::backup::MAX_BASE_OFFSET_MM / 1.0e6
        ));
    }
    let norm = v[3..].iter().map(|x| x * x).sum::<f64>().sqrt();
    if (norm - 1.0).abs() > 1e-3 {
        return Err(format!(
            "the quaternion [{}, {}, {}, {}] has norm {norm:.6}, not 1: write the base orientation as a unit quaternion [w, x, y, z]",
            v[3], v[4], v[5], v[6]
        ));
    }
    Ok(rapidfix::kinematics::Pose::from_translation_quaternion(
        nalgebra::Vector3::new(v[0], v[1], v[2]),
        [v[3], v[4], v[5], v[6]],
    ))
}

/// Where the robot stands and what a controller backup may say about it: the flags `check` and
/// `compensate` share.
#[derive(clap::Args, Debug, Clone)]
pub struct PlacementArgs {
    /// Targets with connected external axes (not 9E9): `refuse` fails them (a track or
    /// positioner moves the base or the work object); `fixed-base` states that the axes carry
    /// neither, and compensates them.
    #[arg(long, value_enum, default_value = "refuse")]
    pub external_axes: ExternalAxesArg,
    /// The controller's world → robot base transform `x,y,z,qw,qx,qy,qz` (mm; quaternion as
    /// RAPID), as MOC.cfg's base frame: for a robot on a wall, ceiling or pedestal.
    #[arg(long, value_parser = base_frame, allow_hyphen_values = true)]
    pub base_frame: Option<rapidfix::kinematics::Pose>,
    /// For modules of a controller backup: go on although the backup says the controller runs
    /// ABB's Absolute Accuracy (compensating would correct the robot twice).
    #[arg(long)]
    pub ignore_absolute_accuracy: bool,
    /// For modules of a controller backup: go on although the backup's robot type is another
    /// preset than the calibration's (or --robot's).
    #[arg(long)]
    pub force_robot: bool,
}

impl PlacementArgs {
    /// `--external-axes` as the library's setting.
    pub fn external_axes(&self) -> rapidfix::compensation::program::ExternalAxes {
        match self.external_axes {
            ExternalAxesArg::Refuse => rapidfix::compensation::program::ExternalAxes::Refuse,
            ExternalAxesArg::FixedBase => rapidfix::compensation::program::ExternalAxes::FixedBase,
        }
    }
}

/// `--external-axes`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum ExternalAxesArg {
    /// Fail targets whose external axes are connected.
    Refuse,
    /// The axes carry neither the robot nor the work object: compensate.
    FixedBase,
}
