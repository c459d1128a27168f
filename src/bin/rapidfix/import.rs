//! Import options for foreign measurement exports (`--delimiter`, `--columns`, units, …), and
//! the `--tool-pose` file.

use crate::common::usage;
use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use nalgebra::{Matrix3, Vector3};
use rapidfix::kinematics::{Pose, nearest_rotation};
use rapidfix::measurements::{
    AngleUnit, Delimiter, Deviation, ImportOptions, LengthUnit, RotationFormat, SIGMA_RANGE_MM,
    SIGMA_ROT_RANGE_RAD, parse_column_map,
};
use std::path::Path;

/// Field separator.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum DelimiterArg {
    /// `,`
    Comma,
    /// `;`
    Semicolon,
    /// a tab
    Tab,
    /// runs of spaces/tabs
    Whitespace,
}

/// Angle unit.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum AngleArg {
    /// degrees
    Deg,
    /// radians
    Rad,
}

/// Length unit.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum LengthArg {
    /// millimetres
    Mm,
    /// metres
    M,
}

/// Meaning of the deviation columns dx,dy,dz.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum DeviationArg {
    /// measured = x − dx
    TargetMinusMeasured,
    /// measured = x + dx
    MeasuredMinusTarget,
}

/// Convention of orientation angles rx,ry,rz.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum RotationArg {
    /// R = Rx(rx)·Ry(ry)·Rz(rz) (moving axes)
    XyzIntrinsic,
    /// R = Rz(rz)·Ry(ry)·Rx(rx): roll-pitch-yaw about fixed axes
    ZyxIntrinsic,
    /// rotation vector (axis × angle)
    Rotvec,
}

/// How to read a measurement export; the same options apply to `--validate`.
#[derive(Args, Debug, Clone)]
pub struct ImportArgs {
    /// Field separator of the measurement file(s).
    #[arg(long, value_enum, default_value = "comma")]
    delimiter: DelimiterArg,
    /// Numbers use ',' as the decimal mark (needs --delimiter semicolon, tab or whitespace).
    #[arg(long)]
    decimal_comma: bool,
    /// Map export headers onto rapidfix columns: NAME=HEADER,… with NAME one of q1..q6, x, y,
    /// z, dx, dy, dz, id, point, sx, sy, sz, qw, qx, qy, qz, rx, ry, rz, srx, sry, srz. Other
    /// export columns are then ignored. With --no-header: NAME=N, N the 1-based column number
    /// (q1=2,…,x=8,y=9,z=10).
    #[arg(long, value_name = "NAME=HEADER,...")]
    columns: Option<String>,
    /// The file has no header line: every row is data, and --columns gives column numbers.
    #[arg(long, requires = "columns")]
    no_header: bool,
    /// Raise standard deviations below this floor to it: MM for sx,sy,sz (after
    /// --length-unit), and RAD for srx,sry,srz (default: the same number in rad). For exports
    /// that round σ (to 1 µm, say) and so write zeros; the count raised is reported.
    #[arg(long, value_name = "MM[,RAD]")]
    std_floor: Option<String>,
    /// Unit of the joint columns.
    #[arg(long, value_enum, default_value = "deg")]
    joint_unit: AngleArg,
    /// Unit of the position (and position std) columns.
    #[arg(long, value_enum, default_value = "mm")]
    length_unit: LengthArg,
    /// The file stores deviations dx,dy,dz next to the target x,y,z: how they are defined.
    #[arg(long, value_enum)]
    deviation: Option<DeviationArg>,
    /// Convention of orientation angles rx,ry,rz (full-pose data).
    #[arg(long, value_enum)]
    rotation: Option<RotationArg>,
    /// Unit of the orientation angles and their standard deviations.
    #[arg(long, value_enum, default_value = "deg")]
    angle_unit: AngleArg,
}

impl ImportArgs {
    /// The library's import options.
    pub fn options(&self) -> Result<ImportOptions> {
        let columns = match &self.columns {
            Some(c) => parse_column_map(c).map_err(anyhow::Error::msg)?,
            None => Vec::new(),
        };
        if self.no_header {
            for (c, h) in &columns {
                if h.parse::<usize>().ok().filter(|&k| k >= 1).is_none() {
                    usage!(
                        "--columns {c}={h}: with --no-header the columns are 1-based numbers (e.g. {c}=7)"
                    );
                }
            }
        }
        let (std_floor_mm, std_floor_rad) = match &self.std_floor {
            None => (None, None),
            Some(s) => {
                let parts: Vec<&str> = s.split(',').map(str::trim).collect();
                let num = |p: &str, lo: f64, hi: f64, unit: &str| -> Result<f64> {
                    match p.parse::<f64>() {
                        Ok(v) if v >= lo && v <= hi => Ok(v),
                        _ => usage!(
                            "--std-floor: '{p}' is not a floor between {lo:e} and {hi:e} {unit} (e.g. --std-floor 0.0005 for σ rounded to 1 µm)"
                        ),
                    }
                };
                let (plo, phi) = SIGMA_RANGE_MM;
                let (rlo, rhi) = SIGMA_ROT_RANGE_RAD;
                match parts.as_slice() {
                    [mm] => {
                        let v = num(mm, plo, phi, "mm")?;
                        (Some(v), Some(num(mm, rlo, rhi, "rad")?))
                    }
                    [mm, rad] => (
                        Some(num(mm, plo, phi, "mm")?),
                        Some(num(rad, rlo, rhi, "rad")?),
                    ),
                    _ => usage!("--std-floor takes MM or MM,RAD, got '{s}'"),
                }
            }
        };
        let angle = |a: AngleArg| match a {
            AngleArg::Deg => AngleUnit::Deg,
            AngleArg::Rad => AngleUnit::Rad,
        };
        Ok(ImportOptions {
            delimiter: match self.delimiter {
                DelimiterArg::Comma => Delimiter::Comma,
                DelimiterArg::Semicolon => Delimiter::Semicolon,
                DelimiterArg::Tab => Delimiter::Tab,
                DelimiterArg::Whitespace => Delimiter::Whitespace,
            },
            decimal_comma: self.decimal_comma,
            columns,
            joint_unit: angle(self.joint_unit),
            length_unit: match self.length_unit {
                LengthArg::Mm => LengthUnit::Mm,
                LengthArg::M => LengthUnit::M,
            },
            deviation: self.deviation.map(|d| match d {
                DeviationArg::TargetMinusMeasured => Deviation::TargetMinusMeasured,
                DeviationArg::MeasuredMinusTarget => Deviation::MeasuredMinusTarget,
            }),
            rotation: self.rotation.map(|r| match r {
                RotationArg::XyzIntrinsic => RotationFormat::XyzIntrinsic,
                RotationArg::ZyxIntrinsic => RotationFormat::ZyxIntrinsic,
                RotationArg::Rotvec => RotationFormat::RotationVector,
            }),
            angle_unit: angle(self.angle_unit),
            no_header: self.no_header,
            std_floor_mm,
            std_floor_rad,
        })
    }
}

/// Reads a 4 × 4 homogeneous transform (mm; whitespace or comma separated, `#` comments).
/// The rotation part is projected onto the nearest rotation (exports round to 8 digits).
pub fn read_pose_file(path: &Path) -> Result<Pose> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut v = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("");
        for tok in line
            .split(|c: char| c.is_whitespace() || c == ',' || c == ';' || c == '[' || c == ']')
            .filter(|t| !t.is_empty())
        {
            let x: f64 = tok
                .parse()
                .ok()
                .filter(|x: &f64| x.is_finite())
                .with_context(|| {
                    format!("{}:{}: '{tok}' is not a number", path.display(), ln + 1)
                })?;
            v.push(x);
        }
    }
    if v.len() != 16 {
        bail!(
            "{}: expected a 4x4 matrix (16 numbers, row by row), found {} numbers",
            path.display(),
            v.len()
        );
    }
    let r = Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]);
    let fixed = nearest_rotation(&r);
    if (fixed - r).norm() > 1e-3 {
        bail!(
            "{}: the upper-left 3x3 block is not a rotation (off by {:.2e}); give a rigid transform",
            path.display(),
            (fixed - r).norm()
        );
    }
    if v[12].abs() > 1e-9 || v[13].abs() > 1e-9 || v[14].abs() > 1e-9 || (v[15] - 1.0).abs() > 1e-9
    {
        bail!("{}: the last row must be 0 0 0 1", path.display());
    }
    Ok(Pose {
        r: fixed,
        t: Vector3::new(v[3], v[7], v[11]),
    })
}
