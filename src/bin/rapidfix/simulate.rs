//! `rapidfix simulate`: writes a measurement file from a simulated "true" robot.

use crate::common::{load_model, parse_numbers};
use anyhow::{Context, Result, bail};
use clap::Args;
use rapidfix::output_guard::{Kind, OutputGuard};
use rapidfix::simulation::{Noise, Simulator, device_frame, table35_truth};
use rapidfix::{fsutil, measurements, model_file};
use std::path::PathBuf;

/// Arguments of `rapidfix simulate`.
#[derive(Args, Debug)]
pub struct SimulateArgs {
    /// Output measurement file (CSV: id,q1..q6 in degrees, x,y,z in mm).
    #[arg(short, long)]
    output: PathBuf,
    /// Robot model: a preset (`rapidfix model list`) or a model/calibration JSON file.
    #[arg(long, default_value = "irb140")]
    model: String,
    /// The true robot: a calibration JSON whose `parameters` are used. Default: nominal +
    /// the deviations of Table 3.5 (SPEC §5).
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Use the joint values of this poses file instead of random poses.
    #[arg(long)]
    poses: Option<PathBuf>,
    /// Number of random poses (uniform within the joint limits; at least 1, within memory).
    #[arg(long, default_value_t = 30, value_parser = crate::common::simulated_poses)]
    points: usize,
    /// Random seed; identical arguments give identical output.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// σ_s: the measuring system's standard deviation per coordinate, mm.
    #[arg(long, default_value_t = 0.1, value_parser = crate::common::non_negative)]
    noise_std: f64,
    /// R_p: the robot's repeatability, mm (enters as R_p/√3 per coordinate).
    #[arg(long, default_value_t = 0.03, value_parser = crate::common::non_negative)]
    repeatability: f64,
    /// p: mean (systematic) measurement error per coordinate, mm.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true, value_parser = crate::common::finite)]
    noise_mean: f64,
    /// Standard deviation of extra joint noise, degrees (0: none).
    #[arg(long, default_value_t = 0.0, value_parser = crate::common::non_negative)]
    joint_noise_deg: f64,
    /// Measuring device pose in the robot base frame: x,y,z (mm), rz,ry,rx (deg).
    #[arg(long, value_name = "X,Y,Z,RZ,RY,RX", allow_hyphen_values = true, value_parser = crate::common::six_numbers)]
    device_frame: Option<String>,
    /// Nominal flange → measured point offset, mm (default: the model's measuring tool).
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true, value_parser = crate::common::three_numbers)]
    tool_offset: Option<String>,
    /// Replace an existing measurement file at -o (never a file of another kind).
    #[arg(long)]
    force: bool,
    /// A truth with gravity compliance of joints 2, 3: c2,c3 in rad/(N·m) (ABB's IRB 1200
    /// absolute-accuracy parameters: 1.14e-5,2.64e-5), torques from the model's mass table.
    #[arg(long, value_name = "C2,C3", value_parser = rapidfix::compliance::parse_coefficients)]
    compliance_rad_per_nm: Option<[f64; 2]>,
    /// With --compliance-rad-per-nm: the payload carried while measuring, mass kg and cog
    /// cx,cy,cz mm in tool0 (default 0 kg).
    #[arg(long, value_name = "KG,CX,CY,CZ", requires = "compliance_rad_per_nm", allow_hyphen_values = true, value_parser = rapidfix::compliance::Payload::parse)]
    payload: Option<rapidfix::compliance::Payload>,
}

/// Runs `rapidfix simulate`.
pub fn run(a: &SimulateArgs) -> Result<()> {
    let mut model = load_model(&a.model)?;
    if let Some(t) = &a.tool_offset {
        let t = parse_numbers::<3>("--tool-offset", t)?;
        model = model.with_measurement_tool(t).map_err(anyhow::Error::msg)?;
    }
    let mut guard = OutputGuard::new(a.force);
    crate::common::model_input(&mut guard, "--model", &a.model);
    for (flag, p) in [("--truth", &a.truth), ("--poses", &a.poses)] {
        if let Some(p) = p {
            guard.input(flag, p);
        }
    }
    guard.output("-o", &a.output, Kind::Measurements);
    crate::common::check_outputs(&guard)?;
    let (truth, truth_name) = match &a.truth {
        Some(p) => {
            let loaded = model_file::load(p)?;
            let params = loaded.parameters.with_context(|| {
                format!(
                    "{}: no 'parameters' key; --truth needs a calibration file",
                    p.display()
                )
            })?;
            if loaded.model.param_names != model.param_names {
                bail!(
                    "{}: its parameters do not match model '{}'; pass the same --model",
                    p.display(),
                    model.name
                );
            }
            (params, p.display().to_string())
        }
        None => (
            table35_truth(&model),
            "nominal + Table 3.5 deviations".to_string(),
        ),
    };
    let device = match &a.device_frame {
        Some(s) => {
            let v = parse_numbers::<6>("--device-frame", s)?;
            device_frame([v[0], v[1], v[2]], [v[3], v[4], v[5]])
        }
        None => rapidfix::kinematics::Pose::identity(),
    };
    let mut sim = Simulator::new(a.seed);
    let joints = match &a.poses {
        Some(p) => measurements::read(p)?.joints_rad,
        None => sim.random_joints(&model, a.points),
    };
    let noise = Noise {
        std_mm: a.noise_std,
        repeatability_mm: a.repeatability,
        mean_mm: a.noise_mean,
        joint_std_rad: a.joint_noise_deg.to_radians(),
    };
    let compliance = match a.compliance_rad_per_nm {
        None => None,
        Some(c) => {
            let table = crate::common::load_mass_table(&a.model)?.with_context(|| {
                format!(
                    "--compliance-rad-per-nm: model '{}' has no mass table (link_masses); give a model file with one",
                    model.name
                )
            })?;
            let payload = a.payload.unwrap_or(rapidfix::compliance::Payload::NONE);
            Some(
                rapidfix::compliance::simulated_truth(&model, &table, c, payload)
                    .map_err(anyhow::Error::msg)?,
            )
        }
    };
    let measured = match &compliance {
        None => sim.measure(&model, &truth, &joints, &noise, &device),
        Some(c) => sim.measure_deflected(&model, &truth, &joints, &noise, &device, &|q| {
            c.deflect(q, &c.calibration_payload)
        }),
    };
    let compliance_note = match (&compliance, a.compliance_rad_per_nm) {
        (Some(c), Some(k)) => format!(
            "\njoint compliance c2 {:e}, c3 {:e} rad/(N*m), payload {}",
            k[0],
            k[1],
            c.calibration_payload.describe()
        ),
        _ => String::new(),
    };
    // The file must be one `calibrate` can read back: no inf, no 300-digit coordinates.
    let limit = measurements::MAX_ABS_POSITION_MM;
    if let Some(i) = measured
        .iter()
        .position(|p| !p.iter().all(|v| v.abs() <= limit))
    {
        bail!(
            "simulated pose {} lies {:e} mm from the device origin, beyond {limit:e} mm: reduce --device-frame, --noise-std, --noise-mean or --repeatability",
            i + 1,
            measured[i].amax()
        );
    }
    let comment = format!(
        "rapidfix simulate {}: model {}, truth {}, {} poses, seed {}\nnoise per coordinate: mean {} mm, std {:.6} mm (sigma_s {} + R_p/sqrt(3), R_p {}), joint noise {} deg\ndevice frame {}{}\njoints in degrees, positions in mm in the device frame",
        env!("CARGO_PKG_VERSION"),
        model.name,
        truth_name,
        joints.len(),
        a.seed,
        noise.mean_mm,
        noise.q_mm(),
        noise.std_mm,
        noise.repeatability_mm,
        a.joint_noise_deg,
        a.device_frame.as_deref().unwrap_or("0,0,0,0,0,0"),
        compliance_note,
    );
    let csv = measurements::to_csv(&joints, Some(&measured), &comment);
    fsutil::write_atomic(&a.output, csv.as_bytes())
        .with_context(|| format!("cannot write {}", a.output.display()))?;
    eprintln!(
        "wrote {} measurements to {}",
        joints.len(),
        a.output.display()
    );
    Ok(())
}
