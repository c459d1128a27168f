//! Measurement and poses files (CSV, SPEC §9).
//!
//! Header required (unless [`ImportOptions::no_header`]); `#` comment lines and blank lines
//! allowed. Columns `q1..q6` are controller joint values in **degrees**; `x,y,z` the measured
//! position in **mm** in the measuring device's frame. A *poses file* (planned poses, a
//! measurement template) has `x,y,z` empty or absent. Optional: `id` (a pose name), `sx,sy,sz`
//! (standard deviations in mm, for weighting), a measured orientation as `qw,qx,qy,qz`
//! (full-pose data) and `point` (which reflector a row belongs to, when several are measured
//! per pose).
//!
//! Real exports rarely look like that; [`ImportOptions`] reads them as they are: another
//! delimiter (`;`, tab, whitespace), a decimal comma, header names mapped onto the canonical
//! ones (`q1=shoulder_pan_joint`, …; unmapped columns are then ignored), joints in rad,
//! lengths in m, a deviation form (`dx,dy,dz` with measured = target − deviation or
//! target + deviation), orientation as three angles `rx,ry,rz` with a stated convention
//! ([`RotationFormat`]) and their standard deviations `srx,sry,srz`.
//!
//! A file without a header line is read with [`ImportOptions::no_header`]: `columns` then maps
//! canonical names to 1-based column numbers (`q1=2,…,x=8,y=9,z=10`). Without it, a first row
//! that parses as numbers is refused with a pointer to that option.
//!
//! Exports that round standard deviations (to 1 µm, say) write some as 0, whose weight 1/σ² is
//! infinite. [`ImportOptions::std_floor_mm`] / [`ImportOptions::std_floor_rad`] raise every σ
//! below the floor to it and count how many were raised ([`Measurements::sigma_floored`]);
//! without a floor such a σ is refused at its row and column.
//!
//! Errors name the file, the line and the column.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use std::fmt::Write as _;
use std::path::Path;

/// A parsed measurement (or poses) file.
#[derive(Debug, Clone, PartialEq)]
pub struct Measurements {
    /// Joint values, rad (converted from the file's degrees).
    pub joints_rad: Vec<[f64; 6]>,
    /// Measured positions in the device frame, mm; `None` for a poses file.
    pub points_mm: Option<Vec<Vector3<f64>>>,
    /// Per-coordinate standard deviations, mm, when the file has `sx,sy,sz`.
    pub sigma_mm: Option<Vec<Vector3<f64>>>,
    /// Pose names (`id` column), when present.
    pub ids: Option<Vec<String>>,
    /// 1-based file line of each row.
    pub lines: Vec<usize>,
    /// Measured orientations (rotation matrices, device frame), for full-pose files.
    pub orientations: Option<Vec<Matrix3<f64>>>,
    /// Standard deviations of the three orientation angles, rad, when given (`srx,sry,srz`).
    pub sigma_rot_rad: Option<Vec<Vector3<f64>>>,
    /// Reflector names (`point` column), when several are measured per pose.
    pub point_names: Option<Vec<String>>,
    /// Header columns ignored because `--columns` mapped others (file names as written;
    /// `column N` in a file without a header).
    pub ignored_columns: Vec<String>,
    /// How many position and orientation standard deviations were below the floor
    /// ([`ImportOptions::std_floor_mm`], [`ImportOptions::std_floor_rad`]) and raised to it.
    pub sigma_floored: SigmaFloored,
}

/// Counts of standard deviations raised to the `--std-floor` ([`Measurements::sigma_floored`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SigmaFloored {
    /// Position σ (sx, sy, sz) raised to [`ImportOptions::std_floor_mm`].
    pub position: usize,
    /// Position σ values read.
    pub position_total: usize,
    /// Orientation σ (srx, sry, srz) raised to [`ImportOptions::std_floor_rad`].
    pub orientation: usize,
    /// Orientation σ values read.
    pub orientation_total: usize,
}

/// An error in a measurement file, with its location.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}:{line}{}: {message}", column.as_ref().map(|c| format!(", column '{c}'")).unwrap_or_default())]
pub struct MeasurementError {
    /// File name as given.
    pub file: String,
    /// 1-based line (0 when the file is empty).
    pub line: usize,
    /// Column name, when the error is in one cell.
    pub column: Option<String>,
    /// What is wrong and what to do.
    pub message: String,
}

/// Field separator of a CSV export.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Delimiter {
    /// `,` (the default).
    #[default]
    Comma,
    /// `;` (spreadsheet exports with a decimal comma).
    Semicolon,
    /// A tab.
    Tab,
    /// Any run of spaces and tabs.
    Whitespace,
}

/// Angle unit of joint values or orientation angles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum AngleUnit {
    /// Degrees (the default, ABB controllers).
    #[default]
    Deg,
    /// Radians (ROS, UR).
    Rad,
}

impl AngleUnit {
    fn to_rad(self, v: f64) -> f64 {
        match self {
            AngleUnit::Deg => v.to_radians(),
            AngleUnit::Rad => v,
        }
    }
}

/// Length unit of positions and their standard deviations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LengthUnit {
    /// Millimetres (the default).
    #[default]
    Mm,
    /// Metres.
    M,
}

/// How the file stores the measured position when it has deviation columns `dx,dy,dz`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Deviation {
    /// `dx = x − measured`: measured = target − deviation.
    TargetMinusMeasured,
    /// `dx = measured − x`: measured = target + deviation.
    MeasuredMinusTarget,
}

/// Convention of an orientation given as three numbers `rx,ry,rz`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RotationFormat {
    /// Intrinsic X-Y-Z (moving axes): `R = Rx(rx)·Ry(ry)·Rz(rz)`.
    XyzIntrinsic,
    /// Intrinsic Z-Y-X: `R = Rz(rz)·Ry(ry)·Rx(rx)` — the same as extrinsic X-Y-Z, i.e.
    /// roll-pitch-yaw about fixed axes (ROS `rpy`, ABB's Euler ZYX).
    ZyxIntrinsic,
    /// Rotation vector (axis × angle; UR's `rx,ry,rz`).
    RotationVector,
}

impl RotationFormat {
    /// The rotation matrix of the three angles (rad).
    pub fn matrix(self, a: Vector3<f64>) -> Matrix3<f64> {
        let rx = Rotation3::from_axis_angle(&Vector3::x_axis(), a.x);
        let ry = Rotation3::from_axis_angle(&Vector3::y_axis(), a.y);
        let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), a.z);
        match self {
            RotationFormat::XyzIntrinsic => *(rx * ry * rz).matrix(),
            RotationFormat::ZyxIntrinsic => *(rz * ry * rx).matrix(),
            RotationFormat::RotationVector => *Rotation3::new(a).matrix(),
        }
    }
}

/// How to read an export (all defaults: the SPEC §9 file).
#[derive(Debug, Clone, Default)]
pub struct ImportOptions {
    /// Field separator.
    pub delimiter: Delimiter,
    /// `,` is the decimal mark (needs a delimiter other than `,`).
    pub decimal_comma: bool,
    /// `(canonical name, header name)` pairs: `("q1", "joint_1")` … When given, header columns
    /// that are neither mapped nor canonical are ignored.
    pub columns: Vec<(String, String)>,
    /// Unit of the joint columns.
    pub joint_unit: AngleUnit,
    /// Unit of the position columns (and `sx,sy,sz`).
    pub length_unit: LengthUnit,
    /// Meaning of `dx,dy,dz`; required when they are present.
    pub deviation: Option<Deviation>,
    /// Convention of `rx,ry,rz`; required when they are present.
    pub rotation: Option<RotationFormat>,
    /// Unit of `rx,ry,rz` and `srx,sry,srz`.
    pub angle_unit: AngleUnit,
    /// The file has no header line: every row is data and `columns` maps canonical names to
    /// 1-based column numbers (`("q1", "2")`); columns it does not map are ignored.
    pub no_header: bool,
    /// Position standard deviations below this (mm, after `length_unit`) are raised to it
    /// (exports that round σ write zeros). `None`: a σ below [`SIGMA_RANGE_MM`] is an error.
    pub std_floor_mm: Option<f64>,
    /// Orientation standard deviations below this (rad, after `angle_unit`) are raised to it.
    /// `None`: a σ below [`SIGMA_ROT_RANGE_RAD`] is an error.
    pub std_floor_rad: Option<f64>,
}

const JOINTS: [&str; 6] = ["q1", "q2", "q3", "q4", "q5", "q6"];

/// Largest accepted |coordinate| of a measured position, mm (10 km: far beyond any measuring
/// device; larger values are a unit or export error and would overflow the least squares).
pub const MAX_ABS_POSITION_MM: f64 = 1e7;
/// Accepted range of position standard deviations, mm (1 nm to 1 km): the weights 1/σ² of
/// values outside it overflow or underflow the least squares.
pub const SIGMA_RANGE_MM: (f64, f64) = (1e-6, 1e6);
/// Accepted range of orientation standard deviations, rad.
pub const SIGMA_ROT_RANGE_RAD: (f64, f64) = (1e-9, std::f64::consts::PI);

/// Every canonical column name.
pub const CANONICAL_COLUMNS: &[&str] = &[
    "q1", "q2", "q3", "q4", "q5", "q6", "x", "y", "z", "dx", "dy", "dz", "id", "point", "sx", "sy",
    "sz", "qw", "qx", "qy", "qz", "rx", "ry", "rz", "srx", "sry", "srz",
];

/// Parses `name=header,name=header,…` (the `--columns` flag) into pairs, checking the
/// canonical names. For a file without a header ([`ImportOptions::no_header`]) the right-hand
/// sides are 1-based column numbers; [`parse_with`] checks them.
pub fn parse_column_map(s: &str) -> Result<Vec<(String, String)>, String> {
    let mut out: Vec<(String, String)> = Vec::new();
    for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let Some((a, b)) = part.split_once('=') else {
            return Err(format!(
                "--columns: '{part}' is not NAME=HEADER (e.g. q1=joint_1,x=x_t)"
            ));
        };
        let a = a.trim().to_ascii_lowercase();
        if !CANONICAL_COLUMNS.contains(&a.as_str()) {
            return Err(format!(
                "--columns: '{a}' is not a column rapidfix knows; use one of {}",
                CANONICAL_COLUMNS.join(" ")
            ));
        }
        if out.iter().any(|(x, _)| *x == a) {
            return Err(format!("--columns: '{a}' is mapped twice"));
        }
        out.push((a, b.trim().to_string()));
    }
    Ok(out)
}

/// Reads and parses a measurement file.
pub fn read(path: &Path) -> Result<Measurements, MeasurementError> {
    read_with(path, &ImportOptions::default())
}

/// Reads and parses a measurement file with import options.
pub fn read_with(path: &Path, opts: &ImportOptions) -> Result<Measurements, MeasurementError> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| MeasurementError {
        file: file.clone(),
        line: 0,
        column: None,
        message: format!("cannot read the file: {e}"),
    })?;
    parse_bytes_with(bytes, &file, opts)
}

/// Parses the bytes of a measurement file already read (`file` names it in messages).
pub fn parse_bytes_with(
    bytes: Vec<u8>,
    file: &str,
    opts: &ImportOptions,
) -> Result<Measurements, MeasurementError> {
    parse_slice_with(&bytes, file, opts)
}

/// [`parse_bytes_with`] on borrowed bytes (the same checks and messages).
pub fn parse_slice_with(
    bytes: &[u8],
    file: &str,
    opts: &ImportOptions,
) -> Result<Measurements, MeasurementError> {
    let text = std::str::from_utf8(bytes).map_err(|e| MeasurementError {
        file: file.to_string(),
        line: 0,
        column: None,
        message: format!("not UTF-8/ASCII text ({e}); save the export as UTF-8 CSV"),
    })?;
    parse_with(text, file, opts)
}

/// Parses measurement CSV text; `file` is only used in error messages.
pub fn parse(text: &str, file: &str) -> Result<Measurements, MeasurementError> {
    parse_with(text, file, &ImportOptions::default())
}

fn split_row(row: &str, d: Delimiter) -> Vec<&str> {
    let sep = match d {
        Delimiter::Comma => b',',
        Delimiter::Semicolon => b';',
        Delimiter::Tab => b'\t',
        Delimiter::Whitespace => return row.split_whitespace().collect(),
    };
    if !row.is_ascii() {
        return row.split(sep as char).map(str::trim).collect();
    }
    // ASCII rows (the usual export) by bytes: `str::trim` removes exactly these there.
    let ws = |b: u8| matches!(b, b' ' | b'\t' | b'\n' | b'\x0B' | b'\x0C' | b'\r');
    let bytes = row.as_bytes();
    let mut cells = Vec::with_capacity(16);
    let mut start = 0;
    loop {
        let end = bytes[start..]
            .iter()
            .position(|&b| b == sep)
            .map_or(bytes.len(), |p| start + p);
        let (mut a, mut b) = (start, end);
        while a < b && ws(bytes[a]) {
            a += 1;
        }
        while b > a && ws(bytes[b - 1]) {
            b -= 1;
        }
        cells.push(&row[a..b]);
        if end == bytes.len() {
            return cells;
        }
        start = end + 1;
    }
}

/// Parses measurement text with import options; `file` is only used in error messages.
pub fn parse_with(
    text: &str,
    file: &str,
    opts: &ImportOptions,
) -> Result<Measurements, MeasurementError> {
    let err = |line: usize, column: Option<&str>, message: String| MeasurementError {
        file: file.to_string(),
        line,
        column: column.map(str::to_string),
        message,
    };
    if opts.decimal_comma && opts.delimiter == Delimiter::Comma {
        return Err(err(
            0,
            None,
            "a decimal comma needs another delimiter; give --delimiter ';' (or tab, whitespace)"
                .into(),
        ));
    }
    for (flag, floor, (lo, hi), unit) in [
        ("--std-floor", opts.std_floor_mm, SIGMA_RANGE_MM, "mm"),
        (
            "--std-floor (orientation)",
            opts.std_floor_rad,
            SIGMA_ROT_RANGE_RAD,
            "rad",
        ),
    ] {
        if let Some(f) = floor
            && !(f >= lo && f <= hi)
        {
            return Err(err(
                0,
                None,
                format!(
                    "{flag} {f:e} {unit} is outside the accepted range {lo:e} to {hi:e} {unit}"
                ),
            ));
        }
    }
    let rows: Vec<(usize, &str)> = text
        .lines()
        .enumerate()
        .map(|(i, l)| {
            (
                i + 1,
                l.trim_end_matches('\r').trim_start_matches('\u{feff}'),
            )
        })
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
        .collect();
    let Some(&(hline, header)) = rows.first() else {
        return Err(err(
            0,
            None,
            if opts.no_header {
                "the file has no data rows".into()
            } else {
                "the file has no header; expected 'q1,q2,q3,q4,q5,q6,x,y,z'".into()
            },
        ));
    };
    let first_cells: Vec<&str> = split_row(header, opts.delimiter)
        .into_iter()
        .map(|s| s.trim_matches('"'))
        .collect();
    let (raw_names, data_rows): (Vec<String>, &[(usize, &str)]) = if opts.no_header {
        (
            (1..=first_cells.len()).map(|k| k.to_string()).collect(),
            &rows[..],
        )
    } else {
        let numeric = |c: &str| {
            let c = if opts.decimal_comma {
                c.replace(',', ".")
            } else {
                c.to_string()
            };
            c.parse::<f64>().is_ok()
        };
        if first_cells.iter().any(|c| !c.is_empty())
            && first_cells.iter().all(|c| c.is_empty() || numeric(c))
        {
            return Err(err(
                hline,
                None,
                format!(
                    "the first row is numbers ('{}'), not a header: for a file without a header line give --no-header and say which column holds what with 1-based column numbers, e.g. --columns q1=1,q2=2,q3=3,q4=4,q5=5,q6=6,x=7,y=8,z=9",
                    first_cells
                        .iter()
                        .take(4)
                        .copied()
                        .collect::<Vec<_>>()
                        .join(",")
                ),
            ));
        }
        (
            first_cells.iter().map(|s| s.to_string()).collect(),
            &rows[1..],
        )
    };
    if opts.no_header && opts.columns.is_empty() {
        return Err(err(
            hline,
            None,
            "without a header line, say which column holds what: --columns q1=1,q2=2,q3=3,q4=4,q5=5,q6=6,x=7,y=8,z=9 (1-based column numbers)".into(),
        ));
    }
    // Canonical name of each header column (None: ignored).
    let mapped = !opts.columns.is_empty();
    let mut names: Vec<Option<String>> = Vec::with_capacity(raw_names.len());
    let mut ignored = Vec::new();
    if opts.no_header {
        let mut by_number: Vec<Option<String>> = vec![None; raw_names.len()];
        for (c, h) in &opts.columns {
            let k = h.parse::<usize>().ok().filter(|&k| k >= 1).ok_or_else(|| {
                err(
                    0,
                    None,
                    format!(
                        "--columns {c}={h}: with --no-header the columns are 1-based numbers (e.g. {c}=7)"
                    ),
                )
            })?;
            if k > raw_names.len() {
                return Err(err(
                    hline,
                    None,
                    format!(
                        "--columns maps '{c}' to column {k}, but the first row has {} fields{}",
                        raw_names.len(),
                        if opts.delimiter == Delimiter::Comma && header.contains(';') {
                            " (the file looks ';'-separated: give --delimiter ';')"
                        } else {
                            ""
                        }
                    ),
                ));
            }
            if let Some(other) = &by_number[k - 1] {
                return Err(err(
                    0,
                    None,
                    format!("--columns maps both '{other}' and '{c}' to column {k}"),
                ));
            }
            by_number[k - 1] = Some(c.clone());
        }
        for (k, n) in by_number.into_iter().enumerate() {
            if n.is_none() {
                ignored.push(format!("column {}", k + 1));
            }
            names.push(n);
        }
    } else {
        for raw in &raw_names {
            let low = raw.to_ascii_lowercase();
            let by_map = opts
                .columns
                .iter()
                .find(|(_, h)| h.eq_ignore_ascii_case(raw))
                .map(|(c, _)| c.clone());
            let canonical_taken = opts.columns.iter().any(|(c, _)| *c == low);
            match by_map {
                Some(c) => names.push(Some(c)),
                None if CANONICAL_COLUMNS.contains(&low.as_str()) && !canonical_taken => {
                    names.push(Some(low))
                }
                None if mapped => {
                    ignored.push(raw.clone());
                    names.push(None);
                }
                None => names.push(Some(low)),
            }
        }
        for (c, h) in &opts.columns {
            if !raw_names.iter().any(|r| r.eq_ignore_ascii_case(h)) {
                return Err(err(
                    hline,
                    Some(h),
                    format!(
                        "--columns maps '{c}' to '{h}', but the header has no such column (it has: {})",
                        raw_names.join(", ")
                    ),
                ));
            }
        }
    }
    let find = |n: &str| names.iter().position(|c| c.as_deref() == Some(n));
    for (i, n) in names.iter().enumerate() {
        let Some(n) = n else { continue };
        if CANONICAL_COLUMNS.contains(&n.as_str()) {
            if names[..i].iter().any(|m| m.as_deref() == Some(n)) {
                return Err(err(
                    hline,
                    Some(n),
                    "column appears twice in the header".into(),
                ));
            }
            continue;
        }
        let msg = match n.as_str() {
            "" => "empty column name in the header (check --delimiter)".to_string(),
            _ => format!(
                "unknown column; expected q1..q6, x, y, z and optionally id, point, sx, sy, sz, qw..qz or rx, ry, rz (got '{n}'); map or ignore export columns with --columns NAME=HEADER,…"
            ),
        };
        return Err(err(hline, Some(n), msg));
    }
    let qcols: Vec<usize> = JOINTS
        .iter()
        .map(|j| {
            find(j).ok_or_else(|| {
                err(
                    hline,
                    Some(j),
                    if opts.no_header {
                        format!(
                            "--columns maps no column to '{j}': a 6-joint model needs q1..q6 (add {j}=N, N the 1-based column number)"
                        )
                    } else {
                        format!(
                            "missing joint column '{j}' in the header: a 6-joint model needs q1..q6 (map export names with --columns {j}=HEADER)"
                        )
                    },
                )
            })
        })
        .collect::<Result<_, _>>()?;
    let group = |cols: &[&str], what: &str| -> Result<Option<Vec<usize>>, MeasurementError> {
        let found: Vec<Option<usize>> = cols.iter().map(|c| find(c)).collect();
        let n = found.iter().filter(|c| c.is_some()).count();
        if n == 0 {
            Ok(None)
        } else if n == cols.len() {
            Ok(Some(found.into_iter().flatten().collect()))
        } else {
            Err(err(
                hline,
                None,
                format!("give all of {} or none of them{what}", cols.join(", ")),
            ))
        }
    };
    let xyz = group(&["x", "y", "z"], " (a poses file)")?;
    let dxyz = group(&["dx", "dy", "dz"], "")?;
    let scols = group(&["sx", "sy", "sz"], "")?;
    let quat = group(&["qw", "qx", "qy", "qz"], "")?;
    let angles = group(&["rx", "ry", "rz"], "")?;
    let srot = group(&["srx", "sry", "srz"], "")?;
    if dxyz.is_some() && xyz.is_none() {
        return Err(err(
            hline,
            Some("dx"),
            "deviation columns dx,dy,dz need the target columns x,y,z".into(),
        ));
    }
    if dxyz.is_some() && opts.deviation.is_none() {
        return Err(err(
            hline,
            Some("dx"),
            "the file stores deviations: say how with --deviation target-minus-measured (measured = x − dx) or measured-minus-target".into(),
        ));
    }
    if quat.is_some() && angles.is_some() {
        return Err(err(
            hline,
            Some("rx"),
            "give the orientation either as qw,qx,qy,qz or as rx,ry,rz, not both".into(),
        ));
    }
    if angles.is_some() && opts.rotation.is_none() {
        return Err(err(
            hline,
            Some("rx"),
            "orientation angles rx,ry,rz need their convention: --rotation xyz-intrinsic (R = Rx·Ry·Rz), zyx-intrinsic (R = Rz·Ry·Rx, roll-pitch-yaw) or rotvec".into(),
        ));
    }
    if srot.is_some() && angles.is_none() && quat.is_none() {
        return Err(err(
            hline,
            Some("srx"),
            "orientation standard deviations without an orientation".into(),
        ));
    }
    let idcol = find("id");
    let pointcol = find("point");
    let len_scale = match opts.length_unit {
        LengthUnit::Mm => 1.0,
        LengthUnit::M => 1000.0,
    };

    let mut m = Measurements {
        joints_rad: Vec::new(),
        points_mm: None,
        sigma_mm: None,
        ids: idcol.map(|_| Vec::new()),
        lines: Vec::new(),
        orientations: None,
        sigma_rot_rad: None,
        point_names: pointcol.map(|_| Vec::new()),
        ignored_columns: ignored,
        sigma_floored: SigmaFloored::default(),
    };
    let col_name = |c: usize| names[c].clone().unwrap_or_else(|| raw_names[c].clone());
    let width_of = if opts.no_header {
        "the first row"
    } else {
        "the header"
    };
    // The rows a chunk at a time, the chunks in parallel; each chunk stops at its first bad
    // row, and the chunks are taken in order, so the error is the first bad row of the file,
    // as one row after the other.
    let parse_rows = |chunk: &[(usize, &str)]| -> Result<RowsRead, MeasurementError> {
        let mut r = RowsRead {
            ids: idcol.map(|_| Vec::new()),
            point_names: pointcol.map(|_| Vec::new()),
            ..RowsRead::default()
        };
        let RowsRead {
            joints_rad,
            lines,
            sigma_floored,
            ids,
            point_names,
            points,
            sigmas,
            rots,
            srots,
        } = &mut r;
        let m = RowsView {
            joints_rad,
            lines,
            sigma_floored,
            ids,
            point_names,
        };
        for &(line, row) in chunk {
            let cells: Vec<&str> = split_row(row, opts.delimiter);
            if cells.len() != names.len() {
                return Err(err(
                    line,
                    None,
                    format!(
                        "row has {} fields, {width_of} has {}{}",
                        cells.len(),
                        names.len(),
                        if opts.delimiter == Delimiter::Comma && opts.decimal_comma {
                            ""
                        } else if opts.delimiter == Delimiter::Comma && row.contains(';') {
                            " (the file looks ';'-separated: give --delimiter ';')"
                        } else {
                            ""
                        }
                    ),
                ));
            }
            let num = |c: usize| -> Result<f64, MeasurementError> {
                let s = cells[c].trim_matches('"');
                if s.is_empty() {
                    return Err(err(line, Some(&col_name(c)), "missing value".into()));
                }
                let owned;
                let t = if opts.decimal_comma {
                    owned = s.replace(',', ".");
                    owned.as_str()
                } else {
                    s
                };
                let v: f64 = t.parse().map_err(|_| {
                    let hint = if !opts.decimal_comma && s.contains(',') {
                        " (a decimal comma? give --decimal-comma)"
                    } else if opts.decimal_comma {
                        ""
                    } else {
                        " (use '.' as the decimal mark, or give --decimal-comma)"
                    };
                    err(
                        line,
                        Some(&col_name(c)),
                        format!("'{s}' is not a number{hint}"),
                    )
                })?;
                if !v.is_finite() {
                    return Err(err(
                        line,
                        Some(&col_name(c)),
                        format!("'{s}' is not a finite number"),
                    ));
                }
                Ok(v)
            };
            let vec3 = |cols: &[usize], scale: f64| -> Result<Vector3<f64>, MeasurementError> {
                Ok(Vector3::new(num(cols[0])?, num(cols[1])?, num(cols[2])?) * scale)
            };
            // Positions (and deviations) in mm, bounded so that squares cannot overflow.
            let position = |cols: &[usize]| -> Result<Vector3<f64>, MeasurementError> {
                let p = vec3(cols, len_scale)?;
                for (k, &c) in cols.iter().enumerate() {
                    if p[k].abs() > MAX_ABS_POSITION_MM {
                        return Err(err(
                            line,
                            Some(&col_name(c)),
                            format!(
                                "'{}' is {:e} mm from the device origin, beyond {MAX_ABS_POSITION_MM:e} mm; check the export and --length-unit",
                                cells[c].trim_matches('"'),
                                p[k].abs()
                            ),
                        ));
                    }
                }
                Ok(p)
            };
            let mut q = [0.0; 6];
            for (k, &c) in qcols.iter().enumerate() {
                q[k] = opts.joint_unit.to_rad(num(c)?);
                // No robot joint turns more than a few revolutions: beyond 10 turns the column is
                // not a joint angle (or its unit is wrong).
                if q[k].abs() > 20.0 * std::f64::consts::PI {
                    return Err(err(
                        line,
                        Some(&col_name(c)),
                        format!(
                            "joint value {} is more than 10 turns; check the column mapping and --joint-unit (deg|rad)",
                            cells[c].trim_matches('"')
                        ),
                    ));
                }
            }
            m.joints_rad.push(q);
            m.lines.push(line);
            if let Some(cols) = &xyz {
                let empty = cols.iter().all(|&c| cells[c].is_empty());
                if empty {
                    points.push(None);
                } else {
                    let mut p = position(cols)?;
                    if let (Some(d), Some(dev)) = (&dxyz, opts.deviation) {
                        let dv = position(d)?;
                        p = match dev {
                            Deviation::TargetMinusMeasured => p - dv,
                            Deviation::MeasuredMinusTarget => p + dv,
                        };
                    }
                    points.push(Some(p));
                }
            }
            if let Some(cols) = &scols {
                let mut s = vec3(cols, len_scale)?;
                let raised = apply_floor(&mut s, opts.std_floor_mm);
                m.sigma_floored.position += raised;
                m.sigma_floored.position_total += 3;
                let (lo, hi) = SIGMA_RANGE_MM;
                if let Some(k) = (0..3).find(|&k| !(s[k] >= lo && s[k] <= hi)) {
                    let hint = if s[k] >= 0.0 && s[k] < lo {
                        " — an export that rounds σ writes zeros: give --std-floor MM (e.g. --std-floor 0.0005 for σ rounded to 1 µm) to raise every σ below it to it"
                    } else {
                        "; check --length-unit"
                    };
                    return Err(err(
                        line,
                        Some(&col_name(cols[k])),
                        format!(
                            "standard deviations must be positive, between {lo:e} and {hi:e} mm (got {:e} mm){hint}",
                            s[k]
                        ),
                    ));
                }
                sigmas.push(s);
            }
            if let Some(cols) = &quat {
                if cols.iter().all(|&c| cells[c].is_empty()) {
                    rots.push(None);
                } else {
                    let (w, x, y, z) = (num(cols[0])?, num(cols[1])?, num(cols[2])?, num(cols[3])?);
                    let nrm = (w * w + x * x + y * y + z * z).sqrt();
                    if (nrm - 1.0).abs() > 1e-3 {
                        return Err(err(
                            line,
                            Some(&col_name(cols[0])),
                            format!(
                                "quaternion qw,qx,qy,qz has norm {nrm:.6}, not 1 (order must be w, x, y, z)"
                            ),
                        ));
                    }
                    let uq = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
                    rots.push(Some(*uq.to_rotation_matrix().matrix()));
                }
            }
            if let (Some(cols), Some(fmt)) = (&angles, opts.rotation) {
                if cols.iter().all(|&c| cells[c].is_empty()) {
                    rots.push(None);
                } else {
                    let a = vec3(cols, 1.0)?.map(|v| opts.angle_unit.to_rad(v));
                    rots.push(Some(fmt.matrix(a)));
                }
            }
            if let Some(cols) = &srot {
                let mut s = vec3(cols, 1.0)?.map(|v| opts.angle_unit.to_rad(v));
                let raised = apply_floor(&mut s, opts.std_floor_rad);
                m.sigma_floored.orientation += raised;
                m.sigma_floored.orientation_total += 3;
                let (lo, hi) = SIGMA_ROT_RANGE_RAD;
                if let Some(k) = (0..3).find(|&k| !(s[k] >= lo && s[k] <= hi)) {
                    let hint = if s[k] >= 0.0 && s[k] < lo {
                        " — an export that rounds σ writes zeros: give --std-floor MM,RAD to raise every σ below the floor to it"
                    } else {
                        "; check --angle-unit"
                    };
                    return Err(err(
                        line,
                        Some(&col_name(cols[k])),
                        format!(
                            "orientation standard deviations must be positive, between {lo:e} and {hi:.4} rad (got {:e} rad){hint}",
                            s[k]
                        ),
                    ));
                }
                srots.push(s);
            }
            if let (Some(ids), Some(c)) = (m.ids.as_mut(), idcol) {
                ids.push(cells[c].to_string());
            }
            if let (Some(p), Some(c)) = (m.point_names.as_mut(), pointcol) {
                if cells[c].is_empty() {
                    return Err(err(
                        line,
                        Some("point"),
                        "missing reflector name (every row of a multi-reflector file names its point)"
                            .into(),
                    ));
                }
                p.push(cells[c].to_string());
            }
        }
        Ok(r)
    };
    let parts: Vec<Result<RowsRead, MeasurementError>> = {
        use rayon::prelude::*;
        data_rows
            .par_chunks(CSV_CHUNK_ROWS)
            .map(parse_rows)
            .collect()
    };
    let mut points: Vec<Option<Vector3<f64>>> = Vec::with_capacity(data_rows.len());
    let mut sigmas = Vec::new();
    let mut rots: Vec<Option<Matrix3<f64>>> = Vec::new();
    let mut srots = Vec::new();
    for part in parts {
        let part = part?;
        m.joints_rad.extend(part.joints_rad);
        m.lines.extend(part.lines);
        m.sigma_floored.position += part.sigma_floored.position;
        m.sigma_floored.position_total += part.sigma_floored.position_total;
        m.sigma_floored.orientation += part.sigma_floored.orientation;
        m.sigma_floored.orientation_total += part.sigma_floored.orientation_total;
        if let (Some(a), Some(b)) = (m.ids.as_mut(), part.ids) {
            a.extend(b);
        }
        if let (Some(a), Some(b)) = (m.point_names.as_mut(), part.point_names) {
            a.extend(b);
        }
        points.extend(part.points);
        sigmas.extend(part.sigmas);
        rots.extend(part.rots);
        srots.extend(part.srots);
    }
    if m.joints_rad.is_empty() {
        return Err(err(
            hline,
            None,
            "the file has a header but no data rows".into(),
        ));
    }
    let n_points = points.iter().filter(|p| p.is_some()).count();
    if n_points == points.len() && n_points > 0 {
        m.points_mm = Some(points.into_iter().flatten().collect());
    } else if n_points > 0 {
        let (i, _) = points
            .iter()
            .enumerate()
            .find(|(_, p)| p.is_none())
            .expect("some missing");
        return Err(err(
            m.lines[i],
            Some("x"),
            "missing measured position: either every row has x,y,z (measurements) or none (a poses file)".into(),
        ));
    }
    let n_rots = rots.iter().filter(|r| r.is_some()).count();
    if n_rots > 0 {
        if n_rots != rots.len() {
            let (i, _) = rots
                .iter()
                .enumerate()
                .find(|(_, r)| r.is_none())
                .expect("some missing");
            return Err(err(
                m.lines[i],
                None,
                "missing measured orientation: every row of a full-pose file needs one".into(),
            ));
        }
        if m.points_mm.is_none() {
            return Err(err(
                hline,
                None,
                "orientation without positions: give x,y,z too".into(),
            ));
        }
        m.orientations = Some(rots.into_iter().flatten().collect());
        if !srots.is_empty() {
            m.sigma_rot_rad = Some(srots);
        }
    }
    if scols.is_some() {
        m.sigma_mm = Some(sigmas);
    }
    Ok(m)
}

/// Data rows per parallel chunk of the CSV reader.
const CSV_CHUNK_ROWS: usize = 1024;

/// What a chunk of data rows gives ([`parse_with`]), appended in order.
#[derive(Default)]
struct RowsRead {
    joints_rad: Vec<[f64; 6]>,
    lines: Vec<usize>,
    sigma_floored: SigmaFloored,
    ids: Option<Vec<String>>,
    point_names: Option<Vec<String>>,
    points: Vec<Option<Vector3<f64>>>,
    sigmas: Vec<Vector3<f64>>,
    rots: Vec<Option<Matrix3<f64>>>,
    srots: Vec<Vector3<f64>>,
}

/// The fields of [`Measurements`] a row appends to, as the row loop names them.
struct RowsView<'a> {
    joints_rad: &'a mut Vec<[f64; 6]>,
    lines: &'a mut Vec<usize>,
    sigma_floored: &'a mut SigmaFloored,
    ids: &'a mut Option<Vec<String>>,
    point_names: &'a mut Option<Vec<String>>,
}

/// Raises the non-negative entries of `s` below `floor` to it; returns how many it raised.
/// Negative values are left for the range check to refuse.
fn apply_floor(s: &mut Vector3<f64>, floor: Option<f64>) -> usize {
    let Some(f) = floor else { return 0 };
    let mut n = 0;
    for v in s.iter_mut() {
        if *v >= 0.0 && *v < f {
            *v = f;
            n += 1;
        }
    }
    n
}

/// Writes a measurement file (or, with `points` = `None`, a poses file with empty x,y,z).
pub fn to_csv(
    joints_rad: &[[f64; 6]],
    points_mm: Option<&[Vector3<f64>]>,
    comment: &str,
) -> String {
    let mut s = String::new();
    for line in comment.lines() {
        let _ = writeln!(s, "# {line}");
    }
    s.push_str("id,q1,q2,q3,q4,q5,q6,x,y,z\n");
    for (i, q) in joints_rad.iter().enumerate() {
        let _ = write!(s, "{}", i + 1);
        for v in q {
            let _ = write!(s, ",{:.9}", v.to_degrees());
        }
        match points_mm {
            Some(p) => {
                let _ = writeln!(s, ",{:.6},{:.6},{:.6}", p[i].x, p[i].y, p[i].z);
            }
            None => s.push_str(",,,\n"),
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_comments_ids_and_degrees() {
        let m = parse(
            "# hello\nid,q1,q2,q3,q4,q5,q6,x,y,z\r\nA,90,0,0,0,0,0,1,2,3\n",
            "t.csv",
        )
        .unwrap();
        assert!((m.joints_rad[0][0] - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
        assert_eq!(m.points_mm.unwrap()[0], Vector3::new(1.0, 2.0, 3.0));
        assert_eq!(m.ids.unwrap()[0], "A");
        assert_eq!(m.lines, vec![3]);
    }

    #[test]
    fn rows_read_in_chunks_are_the_rows_one_by_one_and_the_first_bad_row_is_the_error() {
        // More rows than three chunks (CSV_CHUNK_ROWS), with ids, σ raised to a floor and
        // comment lines between: every row's values and line as when it is the file's only
        // row, the floors counted over all chunks; and a bad row in an early chunk is the
        // error even when a later chunk has one too.
        let n = 3 * CSV_CHUNK_ROWS + 17;
        let header = "id,q1,q2,q3,q4,q5,q6,x,y,z,sx,sy,sz";
        let row = |i: usize| {
            format!(
                "P{i},{},0,0,0,0,{},{},{},3,0.001,0.02,0.02",
                i as f64 * 0.01,
                -(i as f64) * 0.02,
                i,
                2 * i
            )
        };
        let mut text = format!("{header}\n");
        for i in 0..n {
            if i % 500 == 0 {
                text.push_str("# a comment\n");
            }
            text.push_str(&row(i));
            text.push('\n');
        }
        let opts = ImportOptions {
            std_floor_mm: Some(0.01),
            ..Default::default()
        };
        let m = parse_with(&text, "m.csv", &opts).unwrap();
        assert_eq!(m.joints_rad.len(), n);
        let (pts, sig, ids) = (
            m.points_mm.as_ref().unwrap(),
            m.sigma_mm.as_ref().unwrap(),
            m.ids.as_ref().unwrap(),
        );
        for i in (0..n).step_by(37).chain([n - 1]) {
            let one = parse_with(&format!("{header}\n{}\n", row(i)), "m.csv", &opts).unwrap();
            assert_eq!(m.joints_rad[i], one.joints_rad[0]);
            assert_eq!(pts[i], one.points_mm.as_ref().unwrap()[0]);
            assert_eq!(sig[i], one.sigma_mm.as_ref().unwrap()[0]);
            assert_eq!(ids[i], format!("P{i}"));
            assert_eq!(m.lines[i], 2 + i + i / 500 + 1);
        }
        assert!((m.joints_rad[n - 1][0] - ((n - 1) as f64 * 0.01).to_radians()).abs() < 1e-15);
        assert_eq!(m.sigma_floored.position, n);
        assert_eq!(m.sigma_floored.position_total, 3 * n);
        // Bad rows in the second and the third chunk: the second's is the error.
        let (early, late) = (CSV_CHUNK_ROWS + 300, 2 * CSV_CHUNK_ROWS + 5);
        let bad = text
            .replace(&format!("{}\n", row(late)), "P,1,2,3\n")
            .replace(
                &format!("{}\n", row(early)),
                &format!("{}\n", row(early).replace(",3,", ",z,")),
            );
        let e = parse_with(&bad, "m.csv", &opts).unwrap_err();
        assert_eq!(
            (e.line, e.column.as_deref()),
            (2 + early + early / 500 + 1, Some("z"))
        );
        assert!(e.message.contains("'z' is not a number"), "{e}");
        // Only the late one: it is the error.
        let bad = text.replace(&format!("{}\n", row(late)), "P,1,2,3\n");
        let e = parse_with(&bad, "m.csv", &opts).unwrap_err();
        assert_eq!(e.line, 2 + late + late / 500 + 1);
        assert!(e.message.contains("row has 4 fields"), "{e}");
    }

    #[test]
    fn joint_values_beyond_ten_turns_are_refused() {
        let e = parse("q1,q2,q3,q4,q5,q6,x,y,z\n0,0,1e308,0,0,0,1,2,3\n", "m.csv").unwrap_err();
        assert_eq!((e.line, e.column.as_deref()), (2, Some("q3")));
        assert!(e.message.contains("more than 10 turns"), "{e}");
        // 400° (axis 6 of an IRB 140) is fine.
        assert!(parse("q1,q2,q3,q4,q5,q6,x,y,z\n0,0,0,0,0,400,1,2,3\n", "m.csv").is_ok());
    }

    #[test]
    fn poses_file_has_no_points() {
        let m = parse("q1,q2,q3,q4,q5,q6,x,y,z\n1,2,3,4,5,6,,,\n", "p.csv").unwrap();
        assert!(m.points_mm.is_none());
        let m = parse("q1,q2,q3,q4,q5,q6\n1,2,3,4,5,6\n", "p.csv").unwrap();
        assert!(m.points_mm.is_none());
    }

    #[test]
    fn errors_name_line_and_column() {
        let e = parse(
            "q1,q2,q3,q4,q5,q6,x,y,z\n1,2,3,4,5,6,7,8,9\n1,2,abc,4,5,6,7,8,9\n",
            "m.csv",
        )
        .unwrap_err();
        assert_eq!((e.line, e.column.as_deref()), (3, Some("q3")));
        assert!(
            e.to_string()
                .starts_with("m.csv:3, column 'q3': 'abc' is not a number")
        );
        let e = parse("q1,q2,q3,q4,q5,q6,x,y,z\n1,2,3,4,5,6,7,8\n", "m.csv").unwrap_err();
        assert_eq!(e.line, 2);
        let e = parse("q1,q2,q3,q4,q5,q6,x,y,z\n1,2,3,4,5,6,7,8,NaN\n", "m.csv").unwrap_err();
        assert_eq!(e.column.as_deref(), Some("z"));
        let e = parse("q1,q2,q3,q4,q5,q6,x,y,temp\n", "m.csv").unwrap_err();
        assert_eq!(e.column.as_deref(), Some("temp"));
        assert!(parse("", "m.csv").is_err());
    }

    #[test]
    fn huge_positions_and_extreme_std_devs_are_refused_with_the_cell() {
        let h = "q1,q2,q3,q4,q5,q6,x,y,z\n";
        // 1e308 is finite, but its square overflows the least squares.
        let e = parse(&format!("{h}1,2,3,4,5,6,7,1e308,9\n"), "m.csv").unwrap_err();
        assert_eq!((e.line, e.column.as_deref()), (2, Some("y")));
        // Finite in the file, infinite once converted from metres.
        let opts = ImportOptions {
            length_unit: LengthUnit::M,
            ..Default::default()
        };
        let e = parse_with(&format!("{h}1,2,3,4,5,6,1e306,8,9\n"), "m.csv", &opts).unwrap_err();
        assert_eq!(e.column.as_deref(), Some("x"));
        let hs = "q1,q2,q3,q4,q5,q6,x,y,z,sx,sy,sz\n";
        for bad in ["0", "-0.1", "1e-300", "1e300"] {
            let e = parse(&format!("{hs}1,2,3,4,5,6,7,8,9,0.1,{bad},0.1\n"), "m.csv").unwrap_err();
            assert_eq!(e.column.as_deref(), Some("sy"), "{bad}");
        }
        assert!(parse(&format!("{hs}1,2,3,4,5,6,7,8,9,0.1,0.02,0.1\n"), "m.csv").is_ok());
    }

    #[test]
    fn bom_and_header_only_files() {
        let e = parse("\u{feff}q1,q2,q3,q4,q5,q6,x,y,z\n", "m.csv").unwrap_err();
        assert!(e.message.contains("no data rows"), "{e}");
        let m = parse(
            "\u{feff}q1,q2,q3,q4,q5,q6,x,y,z\n1,2,3,4,5,6,7,8,9\n",
            "m.csv",
        )
        .unwrap();
        assert_eq!(m.joints_rad.len(), 1);
    }

    #[test]
    fn ascii_rows_split_as_str_split_and_trim() {
        for row in [
            "",
            ",",
            " 1 , 2\t,\x0b3\x0c ,, \r",
            "a;b ; c",
            "\t x \t",
            "1,2,3",
            " é , 2",
        ] {
            for (d, c) in [
                (Delimiter::Comma, ','),
                (Delimiter::Semicolon, ';'),
                (Delimiter::Tab, '\t'),
            ] {
                let expect: Vec<&str> = row.split(c).map(str::trim).collect();
                assert_eq!(split_row(row, d), expect, "{row:?} split at {c:?}");
            }
        }
    }

    #[test]
    fn csv_round_trip() {
        let q = vec![[0.1, -0.2, 0.3, -0.4, 0.5, -0.6]];
        let p = vec![Vector3::new(1.5, -2.25, 3.125)];
        let m = parse(&to_csv(&q, Some(&p), "sim"), "x").unwrap();
        assert!((m.joints_rad[0][3] + 0.4).abs() < 1e-10);
        assert!((m.points_mm.unwrap()[0] - p[0]).norm() < 1e-6);
    }
}
