//! Simulated robots and measurements (SPEC §5, thesis §3.5).
//!
//! The simulated pose model (SPM, the "real" robot) is the nominal model plus the deviations of
//! Table 3.5. Measured positions are the real TCP positions in the measuring device's frame plus
//! noise `γ = p + q·N(0,1)` per coordinate, `q = σ_r + σ_s`, `σ_r = R_p/√3` (Eq. 3.27–3.32).
//! Everything is driven by a seeded generator: identical arguments give identical output.

use crate::kinematics::{Model, Pose};
use nalgebra::Vector3;
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use rand_distr::StandardNormal;

/// Table 3.5 of the thesis: deviations of the real robot from nominal (mm, rad).
pub const TABLE_3_5: &[(&str, f64)] = &[
    ("px_b", 0.05),
    ("py_b", 0.035),
    ("pz_b", -0.08),
    ("alpha_b", 0.0001),
    ("beta_b", 0.0015),
    ("gamma_b", -0.0001),
    ("alpha1", -0.0001),
    ("pz1", 1.0),
    ("theta1", 0.0003),
    ("px1", 0.08),
    ("alpha2", 0.0001),
    ("pz2", -0.05),
    ("theta2", -0.0005),
    ("px2", -1.0),
    ("alpha3", 0.0003),
    ("beta3", -0.0001),
    ("theta3", 0.0005),
    ("px3", -0.04),
    ("alpha4", -0.0001),
    ("pz4", 1.0),
    ("theta4", -0.0004),
    ("px4", 0.02),
    ("alpha5", 0.0015),
    ("pz5", -0.25),
    ("theta5", -0.0035),
    ("px5", -0.05),
    ("py6", 0.01),
    ("pz6", -1.0),
    ("theta6", 0.0003),
    ("px6", -0.02),
];

/// On the corrected `irb140` model, parameters of Table 3.5 that have no counterpart are
/// applied to their stand-in (SPEC §5): pz2 → pz3, beta3 → beta2.
const STAND_INS: &[(&str, &str)] = &[("pz2", "pz3"), ("beta3", "beta2")];

/// The "real" robot of SPEC §5: nominal + Table 3.5 deviations, mapped onto the model.
/// Deviations of parameters the model has neither directly nor via a stand-in are dropped.
pub fn table35_truth(model: &Model) -> Vec<f64> {
    let mut p = model.nominal.clone();
    for (name, dev) in TABLE_3_5 {
        let idx = model.param_index(name).or_else(|| {
            STAND_INS
                .iter()
                .find(|(from, _)| from == name)
                .and_then(|(_, to)| model.param_index(to))
        });
        if let Some(i) = idx {
            p[i] += dev;
        }
    }
    p
}

/// Measurement noise settings (Eq. 3.27–3.32), mm and rad.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Noise {
    /// σ_s, the measuring system's standard deviation per coordinate, mm (0.1).
    pub std_mm: f64,
    /// R_p, the robot's repeatability, mm (0.03); enters as R_p/√3.
    pub repeatability_mm: f64,
    /// p, the mean (systematic) measurement error per coordinate, mm (0).
    pub mean_mm: f64,
    /// Standard deviation of extra joint noise, rad (0: the repeatability is already above).
    pub joint_std_rad: f64,
}

impl Default for Noise {
    fn default() -> Self {
        Noise {
            std_mm: 0.1,
            repeatability_mm: 0.03,
            mean_mm: 0.0,
            joint_std_rad: 0.0,
        }
    }
}

impl Noise {
    /// The per-coordinate standard deviation `q = R_p/√3 + σ_s`, mm.
    pub fn q_mm(&self) -> f64 {
        self.repeatability_mm / 3f64.sqrt() + self.std_mm
    }
}

/// A seeded simulator of poses and measurements.
pub struct Simulator {
    rng: StdRng,
}

impl Simulator {
    /// A simulator with the given seed.
    pub fn new(seed: u64) -> Simulator {
        Simulator {
            rng: StdRng::seed_from_u64(seed),
        }
    }

    /// `n` random joint vectors (rad), uniform within the model's joint limits.
    pub fn random_joints(&mut self, model: &Model, n: usize) -> Vec<[f64; 6]> {
        (0..n)
            .map(|_| {
                let mut q = [0.0; 6];
                for (j, (lo, hi)) in model.joint_limits_rad.iter().enumerate().take(6) {
                    q[j] = lo + (hi - lo) * self.rng.random::<f64>();
                }
                q
            })
            .collect()
    }

    /// Simulated measurements: `device⁻¹ · FK_true(q + joint noise) + γ`, mm in the device frame.
    /// `device` is the measuring device's pose in the robot's world frame.
    pub fn measure(
        &mut self,
        model: &Model,
        truth: &[f64],
        joints: &[[f64; 6]],
        noise: &Noise,
        device: &Pose,
    ) -> Vec<Vector3<f64>> {
        self.measure_deflected(model, truth, joints, noise, device, &|q| *q)
    }

    /// [`Simulator::measure`] of a robot whose joints deflect: the chain takes
    /// `deflect(q + joint noise)` (e.g. [`crate::compliance::CalibratedCompliance::deflect`]).
    pub fn measure_deflected(
        &mut self,
        model: &Model,
        truth: &[f64],
        joints: &[[f64; 6]],
        noise: &Noise,
        device: &Pose,
        deflect: &dyn Fn(&[f64; 6]) -> [f64; 6],
    ) -> Vec<Vector3<f64>> {
        let inv = device.inverse();
        let q_mm = noise.q_mm();
        joints
            .iter()
            .map(|q| {
                let mut qn = *q;
                if noise.joint_std_rad > 0.0 {
                    for v in qn.iter_mut() {
                        let g: f64 = self.rng.sample(StandardNormal);
                        *v += noise.joint_std_rad * g;
                    }
                }
                let p = inv.transform_point(&model.fk(truth, &deflect(&qn)).t);
                let mut g = Vector3::zeros();
                for k in 0..3 {
                    let z: f64 = self.rng.sample(StandardNormal);
                    g[k] = noise.mean_mm + q_mm * z;
                }
                p + g
            })
            .collect()
    }
}

/// Builds a device frame from `x,y,z` (mm) and `rz,ry,rx` (deg, Z-Y-X as ABB's Euler order).
pub fn device_frame(xyz_mm: [f64; 3], zyx_deg: [f64; 3]) -> Pose {
    Pose::from_xyz_zyx(
        Vector3::new(xyz_mm[0], xyz_mm[1], xyz_mm[2]),
        zyx_deg[0].to_radians(),
        zyx_deg[1].to_radians(),
        zyx_deg[2].to_radians(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robots;

    #[test]
    fn noise_q_is_0_1173_mm() {
        assert!((Noise::default().q_mm() - 0.117_320_508).abs() < 1e-8);
    }

    #[test]
    fn truth_maps_stand_ins_on_corrected_model() {
        let m = robots::irb140();
        let t = table35_truth(&m);
        let i = m.param_index("pz3").unwrap();
        assert!((t[i] - m.nominal[i] + 0.05).abs() < 1e-15);
        let i = m.param_index("beta2").unwrap();
        assert!((t[i] - m.nominal[i] + 0.0001).abs() < 1e-15);
    }

    #[test]
    fn same_seed_same_measurements() {
        let m = robots::irb140();
        let t = table35_truth(&m);
        let run = |seed| {
            let mut s = Simulator::new(seed);
            let q = s.random_joints(&m, 5);
            s.measure(&m, &t, &q, &Noise::default(), &Pose::identity())
        };
        assert_eq!(run(7), run(7));
        assert_ne!(run(7), run(8));
    }
}

/// A simulated measurement campaign.
#[derive(Debug, Clone)]
pub struct Campaign {
    /// The true robot's parameters (model units, robot world frame).
    pub truth: Vec<f64>,
    /// Measuring device pose in the robot world.
    pub device: Pose,
    /// Joint values, rad.
    pub joints: Vec<[f64; 6]>,
    /// Measured positions in the device frame, mm.
    pub measured: Vec<Vector3<f64>>,
}

/// Seed of the embedded default run.
pub const DEFAULT_SEED: u64 = 1;
/// Number of poses of the embedded default run.
pub const DEFAULT_POINTS: usize = 30;

/// A campaign on `model` with the Table 3.5 truth, `n` random poses, default noise, device at
/// the robot base: the embedded default of `rapidfix calibrate` (SPEC §5).
pub fn table35_campaign(model: &Model, n: usize, seed: u64) -> Campaign {
    let truth = table35_truth(model);
    let mut sim = Simulator::new(seed);
    let joints = sim.random_joints(model, n);
    let device = Pose::identity();
    let measured = sim.measure(model, &truth, &joints, &Noise::default(), &device);
    Campaign {
        truth,
        device,
        joints,
        measured,
    }
}

/// Fresh validation poses for a seed (a different stream from the measurement poses).
pub fn validation_joints(model: &Model, n: usize, seed: u64) -> Vec<[f64; 6]> {
    Simulator::new(seed ^ 0x7661_6c69_6461_7465).random_joints(model, n)
}
