//! Monte Carlo studies of the calibration on simulated robots (SPEC §5; thesis Fig. 4.3–4.5,
//! Table 4.2, and the model choice of SPEC §2.3).
//!
//! - [`points`]: accuracy vs the number of measured poses, for the optimised (reduced) and the
//!   unoptimised (all parameters) model, as error against the measurements and as true error
//!   on fresh validation poses, with the condition numbers.
//! - [`noise`]: accuracy of the reduced model vs the measurement error's mean p and standard
//!   deviation σ_s.
//! - [`models`]: `irb140` vs `irb140-thesis` on robots with and without a tilt of joint 3.
//!
//! Every run is one task with its own seed derived from (`seed`, repetition): the same
//! repetition uses the same poses, noise draws and validation poses in every setting (common
//! random numbers, so differences between settings are not noise), and the results do not
//! depend on the number of threads. Tasks run in parallel on rayon's pool (the caller may
//! `install` a pool of its own); `progress` is called once per finished task.

use crate::calibration::{CalibrationOptions, Data, calibrate, fold_into_base, true_error};
use crate::identification::{LmOptions, Problem, Termination, levenberg_marquardt};
use crate::kinematics::{Model, Pose};
use crate::robots;
use crate::simulation::{Noise, Simulator, table35_truth, validation_joints};
use crate::stats::ErrorStats;
use rayon::prelude::*;
use serde::Serialize;

/// Invalid study settings.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StudyError {
    /// A setting is out of range; the message names the flag.
    #[error("{0}")]
    Settings(String),
}

/// Settings shared by all studies.
#[derive(Debug, Clone, Copy)]
pub struct StudyOptions {
    /// Repetitions per setting.
    pub reps: usize,
    /// Base seed.
    pub seed: u64,
    /// Fresh validation poses per repetition.
    pub validation_poses: usize,
    /// Levenberg-Marquardt settings.
    pub lm: LmOptions,
}

impl Default for StudyOptions {
    fn default() -> Self {
        StudyOptions {
            reps: 20,
            seed: 1,
            validation_poses: 1000,
            lm: LmOptions::default(),
        }
    }
}

impl StudyOptions {
    fn check(&self) -> Result<(), StudyError> {
        if self.reps == 0 {
            return Err(StudyError::Settings("--reps must be at least 1".into()));
        }
        if self.validation_poses == 0 {
            return Err(StudyError::Settings(
                "--validation-poses must be at least 1".into(),
            ));
        }
        Ok(())
    }
}

/// The seed of repetition `rep` (splitmix64 of the base seed and the repetition).
pub fn rep_seed(seed: u64, rep: usize) -> u64 {
    let mut z = seed.wrapping_add(0x9e37_79b9_7f4a_7c15u64.wrapping_mul(rep as u64 + 1));
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Mean, standard deviation (over repetitions, 1/n), min and max of one figure.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    /// Number of values (successful runs).
    pub n: usize,
    /// Mean.
    pub mean: f64,
    /// Standard deviation (population).
    pub std: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
}

impl Spread {
    /// Spread of the finite values of `v` (`n = 0` and zeros when there are none).
    pub fn of(v: impl IntoIterator<Item = f64>) -> Spread {
        let v: Vec<f64> = v.into_iter().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return Spread {
                n: 0,
                mean: 0.0,
                std: 0.0,
                min: 0.0,
                max: 0.0,
            };
        }
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
        Spread {
            n: v.len(),
            mean,
            std: var.sqrt(),
            min: v.iter().copied().fold(f64::INFINITY, f64::min),
            max: v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        }
    }
}

/// Median of the values (infinities count as large; `None` when empty).
pub fn median(v: impl IntoIterator<Item = f64>) -> Option<f64> {
    let mut v: Vec<f64> = v.into_iter().filter(|x| !x.is_nan()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let h = v.len() / 2;
    let odd = v.len() % 2 == 1;
    Some(if odd || v[h - 1].is_infinite() || v[h].is_infinite() {
        v[h]
    } else {
        0.5 * (v[h - 1] + v[h])
    })
}

/// One identified model in one run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Fit {
    /// Identified parameters.
    pub n_params: usize,
    /// Condition number of the scaled Jacobian of those parameters (∞: exactly redundant).
    pub k: f64,
    /// Singular values below 1e-12 of the largest (exact redundancies).
    pub zero_singular_values: usize,
    /// Accepted LM iterations.
    pub lm_iterations: usize,
    /// LM termination.
    pub termination: Termination,
    /// Residuals against the measurements, mm.
    pub fit: ErrorStats,
    /// True error on the validation poses, mm.
    pub truth: ErrorStats,
    /// Mean true orientation error of the last frame on the validation poses, mrad (position
    /// data does not constrain it where the model has a null space).
    pub truth_rot_mean_mrad: f64,
}

/// Mean rotation angle between the model's and the true robot's last frame, mrad.
fn rotation_error_mrad(
    model: &Model,
    params: &[f64],
    real: &Model,
    truth: &[f64],
    joints: &[[f64; 6]],
) -> f64 {
    if joints.is_empty() {
        return 0.0;
    }
    let sum: f64 = joints
        .iter()
        .map(|q| {
            let a = model.fk(params, q).r;
            let b = real.fk(truth, q).r;
            let c = ((a.transpose() * b).trace() - 1.0) / 2.0;
            c.clamp(-1.0, 1.0).acos()
        })
        .sum();
    1e3 * sum / joints.len() as f64
}

/// One simulated campaign: a repetition at one setting.
#[derive(Debug, Clone, Serialize)]
pub struct Run {
    /// Index of the setting (into the study's list of settings).
    pub setting: usize,
    /// Repetition.
    pub rep: usize,
    /// Its seed.
    pub seed: u64,
    /// True error of the nominal model (before calibration) on the validation poses, mm.
    pub before: ErrorStats,
    /// The optimised (reduced) model; `None` when the calibration failed.
    pub reduced: Option<Fit>,
    /// The unoptimised model with every parameter (points study only).
    pub full: Option<Fit>,
    /// Why the calibration failed.
    pub error: Option<String>,
}

fn zero_sv(sv: &[f64]) -> usize {
    let s1 = sv.first().copied().unwrap_or(0.0);
    sv.iter().filter(|&&s| s <= 1e-12 * s1).count()
}

struct Campaign {
    joints: Vec<[f64; 6]>,
    measured: Vec<nalgebra::Vector3<f64>>,
    validation: Vec<[f64; 6]>,
}

fn campaign(
    real: &Model,
    truth: &[f64],
    n: usize,
    noise: &Noise,
    seed: u64,
    nv: usize,
) -> Campaign {
    let mut sim = Simulator::new(seed);
    let joints = sim.random_joints(real, n);
    let measured = sim.measure(real, truth, &joints, noise, &Pose::identity());
    Campaign {
        joints,
        measured,
        validation: validation_joints(real, nv, seed),
    }
}

/// Calibrates `model` on the first `n` poses of `c`; with `full`, also one LM run on every
/// parameter from the same registration.
fn fit(
    model: &Model,
    real: &Model,
    truth: &[f64],
    c: &Campaign,
    n: usize,
    full: bool,
    lm: &LmOptions,
) -> Result<(Fit, Option<Fit>), String> {
    let data = Data {
        joints: &c.joints[..n],
        measured: &c.measured[..n],
        sigma: None,
    };
    let opts = CalibrationOptions {
        lm: *lm,
        table_lm: false,
        ..Default::default()
    };
    let cal = calibrate(model, &data, &opts).map_err(|e| e.to_string())?;
    let dev = Pose::identity();
    let last_sv = cal
        .analysis
        .steps
        .last()
        .map(|s| s.singular_values.clone())
        .unwrap_or_default();
    let reduced = Fit {
        n_params: cal.reduced.free.len(),
        k: cal.analysis.final_k,
        zero_singular_values: zero_sv(&last_sv),
        lm_iterations: cal.reduced.iterations,
        termination: cal.reduced.termination,
        fit: cal.reduced.final_error(),
        truth: true_error(model, &cal.params, real, truth, &dev, &c.validation),
        truth_rot_mean_mrad: rotation_error_mrad(model, &cal.params, real, truth, &c.validation),
    };
    let full = if full {
        let problem = Problem {
            model,
            pre: cal.registration,
            joints: data.joints,
            measured: data.measured,
            sigma: None,
        };
        let all: Vec<usize> = (0..model.n_params()).collect();
        let r = levenberg_marquardt(&problem, &model.nominal, &all, lm);
        let p = fold_into_base(model, &cal.registration, &r.params).map_err(|e| e.to_string())?;
        let first = cal.analysis.steps.first();
        Some(Fit {
            n_params: all.len(),
            k: first.map(|s| s.k).unwrap_or(f64::INFINITY),
            zero_singular_values: first.map(|s| zero_sv(&s.singular_values)).unwrap_or(0),
            lm_iterations: r.iterations,
            termination: r.termination,
            fit: r.final_error(),
            truth: true_error(model, &p, real, truth, &dev, &c.validation),
            truth_rot_mean_mrad: rotation_error_mrad(model, &p, real, truth, &c.validation),
        })
    } else {
        None
    };
    Ok((reduced, full))
}

fn sweep<T: Send>(
    tasks: usize,
    progress: &(dyn Fn() + Sync),
    f: impl Fn(usize) -> T + Sync,
) -> Vec<T> {
    (0..tasks)
        .into_par_iter()
        .map(|i| {
            let r = f(i);
            progress();
            r
        })
        .collect()
}

/// Result of [`points`].
#[derive(Debug, Clone, Serialize)]
pub struct PointsStudy {
    /// Identification model (also the simulated robot's).
    pub model: String,
    /// Numbers of measured poses, one setting each.
    pub sizes: Vec<usize>,
    /// Repetitions, seed, validation poses.
    pub reps: usize,
    /// Base seed.
    pub seed: u64,
    /// Validation poses per repetition.
    pub validation_poses: usize,
    /// Measurement noise per coordinate, mm.
    pub noise_q_mm: f64,
    /// All runs, ordered by setting, then repetition.
    pub runs: Vec<Run>,
}

/// Accuracy vs number of measured poses (Fig. 4.4, 4.5, Table 4.2): the Table 3.5 robot,
/// default noise, `sizes` poses; each repetition draws `max(sizes)` poses and uses the first
/// N of them. The reduced model is calibrated without the per-step table; the full model gets
/// one LM run on every parameter.
pub fn points(
    model: &Model,
    sizes: &[usize],
    opts: &StudyOptions,
    progress: &(dyn Fn() + Sync),
) -> Result<PointsStudy, StudyError> {
    opts.check()?;
    if sizes.is_empty() || sizes.iter().any(|&n| n < 5) {
        return Err(StudyError::Settings(
            "--sizes: give numbers of poses of at least 5 (10 or more for the reduced model to be identifiable), e.g. 10,20,30".into(),
        ));
    }
    let truth = table35_truth(model);
    let noise = Noise::default();
    let n_max = sizes.iter().copied().max().unwrap_or(0);
    let reps = opts.reps;
    let runs = sweep(sizes.len() * reps, progress, |t| {
        let (setting, rep) = (t / reps, t % reps);
        let seed = rep_seed(opts.seed, rep);
        let c = campaign(model, &truth, n_max, &noise, seed, opts.validation_poses);
        let before = true_error(
            model,
            &model.nominal,
            model,
            &truth,
            &Pose::identity(),
            &c.validation,
        );
        let (reduced, full, error) =
            match fit(model, model, &truth, &c, sizes[setting], true, &opts.lm) {
                Ok((r, f)) => (Some(r), f, None),
                Err(e) => (None, None, Some(e)),
            };
        Run {
            setting,
            rep,
            seed,
            before,
            reduced,
            full,
            error,
        }
    });
    Ok(PointsStudy {
        model: model.name.clone(),
        sizes: sizes.to_vec(),
        reps,
        seed: opts.seed,
        validation_poses: opts.validation_poses,
        noise_q_mm: noise.q_mm(),
        runs,
    })
}

/// Which part of the measurement error a noise setting varies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum NoiseAxis {
    /// The mean p (systematic error), σ_s at its default.
    Mean,
    /// The measuring system's σ_s, p = 0.
    Std,
}

/// One noise setting.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct NoiseSetting {
    /// What is varied.
    pub axis: NoiseAxis,
    /// Its value, mm.
    pub value_mm: f64,
    /// The resulting noise.
    #[serde(skip)]
    pub noise: Noise,
    /// Per-coordinate standard deviation q = R_p/√3 + σ_s, mm.
    pub q_mm: f64,
}

/// Result of [`noise`].
#[derive(Debug, Clone, Serialize)]
pub struct NoiseStudy {
    /// Identification model (also the simulated robot's).
    pub model: String,
    /// Poses per campaign.
    pub points: usize,
    /// Repetitions.
    pub reps: usize,
    /// Base seed.
    pub seed: u64,
    /// Validation poses per repetition.
    pub validation_poses: usize,
    /// The settings, means first.
    pub settings: Vec<NoiseSetting>,
    /// All runs, ordered by setting, then repetition.
    pub runs: Vec<Run>,
}

/// Accuracy of the reduced model vs the measurement error (Fig. 4.3): mean p over `means_mm`
/// (σ_s = 0.1 mm), then σ_s over `stds_mm` (p = 0), `points` poses.
pub fn noise(
    model: &Model,
    points: usize,
    means_mm: &[f64],
    stds_mm: &[f64],
    opts: &StudyOptions,
    progress: &(dyn Fn() + Sync),
) -> Result<NoiseStudy, StudyError> {
    opts.check()?;
    if points < 10 {
        return Err(StudyError::Settings("--points must be at least 10".into()));
    }
    let bad = |v: &[f64]| v.iter().any(|x| !x.is_finite() || *x < 0.0);
    if means_mm.is_empty() && stds_mm.is_empty() || bad(means_mm) || bad(stds_mm) {
        return Err(StudyError::Settings(
            "--means / --stds: give non-negative numbers in mm, e.g. 0,0.1,0.2".into(),
        ));
    }
    let mut settings = Vec::new();
    for &p in means_mm {
        let noise = Noise {
            mean_mm: p,
            ..Noise::default()
        };
        settings.push(NoiseSetting {
            axis: NoiseAxis::Mean,
            value_mm: p,
            noise,
            q_mm: noise.q_mm(),
        });
    }
    for &s in stds_mm {
        let noise = Noise {
            std_mm: s,
            ..Noise::default()
        };
        settings.push(NoiseSetting {
            axis: NoiseAxis::Std,
            value_mm: s,
            noise,
            q_mm: noise.q_mm(),
        });
    }
    let truth = table35_truth(model);
    let reps = opts.reps;
    let runs = sweep(settings.len() * reps, progress, |t| {
        let (setting, rep) = (t / reps, t % reps);
        let seed = rep_seed(opts.seed, rep);
        let c = campaign(
            model,
            &truth,
            points,
            &settings[setting].noise,
            seed,
            opts.validation_poses,
        );
        let before = true_error(
            model,
            &model.nominal,
            model,
            &truth,
            &Pose::identity(),
            &c.validation,
        );
        let (reduced, error) = match fit(model, model, &truth, &c, points, false, &opts.lm) {
            Ok((r, _)) => (Some(r), None),
            Err(e) => (None, Some(e)),
        };
        Run {
            setting,
            rep,
            seed,
            before,
            reduced,
            full: None,
            error,
        }
    });
    Ok(NoiseStudy {
        model: model.name.clone(),
        points,
        reps,
        seed: opts.seed,
        validation_poses: opts.validation_poses,
        settings,
        runs,
    })
}

/// One (identification model, simulated robot) pair of [`models`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelSetting {
    /// Identification model preset.
    pub model: String,
    /// Tilt of joint 3's axis about y2 of the simulated robot, rad (0: none).
    pub tilt_rad: f64,
}

/// Result of [`models`].
#[derive(Debug, Clone, Serialize)]
pub struct ModelsStudy {
    /// Poses per campaign.
    pub points: usize,
    /// Repetitions.
    pub reps: usize,
    /// Base seed.
    pub seed: u64,
    /// Validation poses per repetition.
    pub validation_poses: usize,
    /// The settings: each model on the plain robot, then on the tilted one.
    pub settings: Vec<ModelSetting>,
    /// Names of the removed parameters of each setting's first successful run.
    pub removed: Vec<Vec<String>>,
    /// All runs, ordered by setting, then repetition.
    pub runs: Vec<Run>,
}

/// `irb140` vs `irb140-thesis` (SPEC §2.3): the simulated robot is the `irb140` chain with the
/// Table 3.5 deviations, without and with a tilt `tilt_rad` of joint 3's axis about y2 (beta2),
/// which the thesis's parameterisation cannot represent; both models are calibrated on the same
/// `points` poses and measurements.
pub fn models(
    points: usize,
    tilt_rad: f64,
    opts: &StudyOptions,
    progress: &(dyn Fn() + Sync),
) -> Result<ModelsStudy, StudyError> {
    opts.check()?;
    if points < 10 {
        return Err(StudyError::Settings("--points must be at least 10".into()));
    }
    if !tilt_rad.is_finite() || tilt_rad.abs() > 0.05 {
        return Err(StudyError::Settings(
            "--tilt must be a small angle in rad (|tilt| ≤ 0.05), e.g. 0.0005".into(),
        ));
    }
    let real = robots::irb140();
    let candidates = [robots::irb140(), robots::irb140_thesis()];
    let beta2 = real
        .param_index("beta2")
        .ok_or_else(|| StudyError::Settings("irb140 has no beta2".into()))?;
    let mut settings = Vec::new();
    for tilt in [0.0, tilt_rad] {
        for m in &candidates {
            settings.push(ModelSetting {
                model: m.name.clone(),
                tilt_rad: tilt,
            });
        }
    }
    let reps = opts.reps;
    let removed_of = |model: &Model, c: &Campaign| -> Vec<String> {
        let data = Data {
            joints: &c.joints,
            measured: &c.measured,
            sigma: None,
        };
        let opts = CalibrationOptions {
            table_lm: false,
            ..Default::default()
        };
        calibrate(model, &data, &opts)
            .map(|cal| {
                let mut v: Vec<String> = cal
                    .analysis
                    .removed
                    .iter()
                    .map(|&i| model.param_names[i].clone())
                    .collect();
                v.sort();
                v
            })
            .unwrap_or_default()
    };
    let make = |setting: usize, rep: usize| {
        let s = &settings[setting];
        let mut truth = table35_truth(&real);
        truth[beta2] += s.tilt_rad;
        let seed = rep_seed(opts.seed, rep);
        let c = campaign(
            &real,
            &truth,
            points,
            &Noise::default(),
            seed,
            opts.validation_poses,
        );
        (truth, seed, c)
    };
    let runs = sweep(settings.len() * reps, progress, |t| {
        let (setting, rep) = (t / reps, t % reps);
        let (truth, seed, c) = make(setting, rep);
        let model = &candidates[setting % candidates.len()];
        let before = true_error(
            &real,
            &real.nominal,
            &real,
            &truth,
            &Pose::identity(),
            &c.validation,
        );
        let (reduced, error) = match fit(model, &real, &truth, &c, points, false, &opts.lm) {
            Ok((r, _)) => (Some(r), None),
            Err(e) => (None, Some(e)),
        };
        Run {
            setting,
            rep,
            seed,
            before,
            reduced,
            full: None,
            error,
        }
    });
    let removed = (0..settings.len())
        .map(|s| {
            let (_, _, c) = make(s, 0);
            removed_of(&candidates[s % candidates.len()], &c)
        })
        .collect();
    Ok(ModelsStudy {
        points,
        reps,
        seed: opts.seed,
        validation_poses: opts.validation_poses,
        settings,
        removed,
        runs,
    })
}

/// The runs of one setting.
pub fn runs_of(runs: &[Run], setting: usize) -> impl Iterator<Item = &Run> {
    runs.iter().filter(move |r| r.setting == setting)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_and_median() {
        let s = Spread::of([1.0, 3.0, f64::NAN]);
        assert_eq!((s.n, s.mean, s.std, s.min, s.max), (2, 2.0, 1.0, 1.0, 3.0));
        assert_eq!(median([3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median([f64::INFINITY, 1.0]), Some(f64::INFINITY));
        assert_ne!(rep_seed(1, 0), rep_seed(1, 1));
    }

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let m = robots::irb140();
        let opts = StudyOptions {
            reps: 3,
            validation_poses: 50,
            ..Default::default()
        };
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let two = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let a = one.install(|| points(&m, &[12, 20], &opts, &|| {}).unwrap());
        let b = two.install(|| points(&m, &[12, 20], &opts, &|| {}).unwrap());
        assert_eq!(
            serde_json::to_string(&a).unwrap(),
            serde_json::to_string(&b).unwrap()
        );
    }
}

/// Settings of [`compliance`]: a truth with gravity compliance of joints 2, 3.
#[derive(Debug, Clone)]
pub struct ComplianceStudyOptions {
    /// The mass table of the model (truth and calibration share it).
    pub table: crate::compliance::MassTable,
    /// True coefficients c2, c3, rad/(N·m).
    pub coefficients: [f64; 2],
    /// The measuring payload during calibration (a reflector).
    pub reflector: crate::compliance::Payload,
    /// The program tool's payload.
    pub tool_payload: crate::compliance::Payload,
    /// The program tool's TCP in tool0.
    pub tool: Pose,
    /// Numbers of measured poses.
    pub sizes: Vec<usize>,
    /// Poses of the calibration whose program landing is measured.
    pub landing_poses: usize,
    /// Targets of the program.
    pub targets: usize,
    /// Folds of the compliance admission test.
    pub folds: usize,
    /// Measurement noise.
    pub noise: Noise,
}

/// Held-out accuracy at one number of poses, geometric only vs with compliance.
#[derive(Debug, Clone, Serialize)]
pub struct ComplianceSizeRow {
    /// Measured poses.
    pub points: usize,
    /// True held-out RMS of the geometric calibration, mm (over repetitions).
    pub geometric_rms_mm: Spread,
    /// … with the compliance stage (coefficients as cross-validation admitted them), mm.
    pub compliance_rms_mm: Spread,
    /// Repetitions in which cross-validation admitted at least one coefficient.
    pub admitted: usize,
}

/// Landing error of one way of running the program on the true robot.
#[derive(Debug, Clone, Serialize)]
pub struct LandingRow {
    /// What was done.
    pub setting: String,
    /// Landing errors (TCP position vs the intended pose), mm.
    pub error: ErrorStats,
}

/// The result of [`compliance`].
#[derive(Debug, Clone, Serialize)]
pub struct ComplianceStudy {
    /// Model.
    pub model: String,
    /// True c2, c3, rad/(N·m).
    pub coefficients: [f64; 2],
    /// Calibration payload and program payload, in words.
    pub reflector: String,
    /// The program tool's payload, in words.
    pub tool_payload: String,
    /// Repetitions.
    pub reps: usize,
    /// Held-out error vs number of poses.
    pub sizes: Vec<ComplianceSizeRow>,
    /// Program landing errors (one calibration of `landing_poses` poses per repetition,
    /// pooled).
    pub landing: Vec<LandingRow>,
}

/// Simulated measurements of a compliant truth carrying `payload`.
fn compliant_campaign(
    model: &Model,
    truth: &[f64],
    c: &crate::compliance::CalibratedCompliance,
    n: usize,
    seed: u64,
    noise: &Noise,
) -> (Vec<[f64; 6]>, Vec<nalgebra::Vector3<f64>>) {
    let mut sim = Simulator::new(seed);
    let joints = sim.random_joints(model, n);
    let measured = sim.measure_deflected(model, truth, &joints, noise, &Pose::identity(), &|q| {
        c.deflect(q, &c.calibration_payload)
    });
    (joints, measured)
}

/// Study of the joint-compliance model (issue 13) on a truth with compliance: the true held-out
/// error against the number of measured poses, geometric only vs with the compliance stage;
/// and the landing error of a program run with a heavy tool after a calibration with a light
/// reflector, with payload-aware compensation, geometric-only compensation, and the same
/// program run with the reflector's payload for reference.
pub fn compliance(
    model: &Model,
    opts: &ComplianceStudyOptions,
    study: &StudyOptions,
    progress: &(dyn Fn() + Sync),
) -> Result<ComplianceStudy, StudyError> {
    use crate::compensation::{CompensationOptions, Compensator, ProgramFrame, ToolSpec};
    use crate::compliance::{self as cm, ComplianceOptions};
    study.check()?;
    let bad = |e: String| StudyError::Settings(e);
    // The reflector sits at the program tool's TCP: position data of one point fixes the robot
    // there (a TCP far from the measured point would add the wrist's unobserved rotation).
    let model = &model
        .clone()
        .with_measurement_tool([opts.tool.t.x, opts.tool.t.y, opts.tool.t.z])
        .map_err(bad)?;
    let truth = table35_truth(model);
    let truth_c =
        cm::simulated_truth(model, &opts.table, opts.coefficients, opts.reflector).map_err(bad)?;
    let calib_opts = CalibrationOptions {
        table_lm: false,
        lm: study.lm,
        ..Default::default()
    };
    let c_opts = ComplianceOptions {
        joints: vec![1, 2],
        payload: opts.reflector,
        folds: opts.folds,
        mm_per_rad: 1000.0,
        weight_by_std: false,
        lm: study.lm,
    };
    // Held-out true error with the reflector payload on fresh poses.
    let true_rms = |cal_model: &Model,
                    params: &[f64],
                    comp: Option<&cm::CalibratedCompliance>,
                    vq: &[[f64; 6]]| {
        let d: Vec<f64> = vq
            .iter()
            .map(|q| {
                let qc = comp.map(|c| c.deflect(q, &opts.reflector)).unwrap_or(*q);
                let qt = truth_c.deflect(q, &opts.reflector);
                (cal_model.fk(params, &qc).t - model.fk(&truth, &qt).t).norm()
            })
            .collect();
        ErrorStats::from_distances(&d).rms_mm
    };
    // One repetition's calibration: `n` simulated compliant poses, the geometric calibration
    // and the compliance fit on top of it.
    let calibrate_compliant = |n: usize, seed: u64| {
        let (joints, measured) = compliant_campaign(model, &truth, &truth_c, n, seed, &opts.noise);
        let data = Data {
            joints: &joints,
            measured: &measured,
            sigma: None,
        };
        let cal = calibrate(model, &data, &calib_opts).map_err(|e| bad(e.to_string()))?;
        let pd = crate::calibration::PoseData::from(&data);
        let fit = cm::fit(&cal, &pd, Some(&opts.table), &c_opts).map_err(|e| bad(e.to_string()))?;
        Ok::<_, StudyError>((cal, fit))
    };
    let tasks: Vec<(usize, usize)> = (0..opts.sizes.len())
        .flat_map(|s| (0..study.reps).map(move |r| (s, r)))
        .collect();
    let results: Vec<Result<(f64, f64, bool), StudyError>> = tasks
        .par_iter()
        .map(|&(s, r)| {
            let seed = rep_seed(study.seed, r);
            let (cal, fit) = calibrate_compliant(opts.sizes[s], seed)?;
            let vq = validation_joints(model, study.validation_poses, seed);
            let g = true_rms(&cal.model, &cal.params, None, &vq);
            let c = true_rms(&cal.model, &fit.params, fit.calibrated.as_ref(), &vq);
            progress();
            Ok((g, c, fit.calibrated.is_some()))
        })
        .collect();
    let mut sizes = Vec::new();
    for (s, &n) in opts.sizes.iter().enumerate() {
        let mut g = Vec::new();
        let mut c = Vec::new();
        let mut admitted = 0;
        for (k, &(ts, _)) in tasks.iter().enumerate() {
            if ts == s {
                let (a, b, ad) = results[k].clone()?;
                g.push(a);
                c.push(b);
                admitted += ad as usize;
            }
        }
        sizes.push(ComplianceSizeRow {
            points: n,
            geometric_rms_mm: Spread::of(g),
            compliance_rms_mm: Spread::of(c),
            admitted,
        });
    }
    // Landing of a program: targets from random joints (the controller's nominal model).
    let spec = ToolSpec::Flange(opts.tool);
    let copts = CompensationOptions::default();
    let truth_comp = Compensator::new(model, &truth, ProgramFrame::Base, copts)
        .map_err(|e| bad(e.to_string()))?
        .with_compliance(truth_c.clone());
    let landing_runs: Vec<Result<[Vec<f64>; 4], StudyError>> = (0..study.reps)
        .into_par_iter()
        .map(|r| {
            let seed = rep_seed(study.seed, r);
            let (cal, fit) = calibrate_compliant(opts.landing_poses, seed)?;
            let geo = Compensator::new(&cal.model, &cal.params, ProgramFrame::Base, copts)
                .map_err(|e| bad(e.to_string()))?;
            let mut aware = Compensator::new(&cal.model, &fit.params, ProgramFrame::Base, copts)
                .map_err(|e| bad(e.to_string()))?;
            if let Some(c) = &fit.calibrated {
                aware = aware.with_compliance(c.clone());
            }
            let runs = [
                (aware.for_payload(opts.tool_payload), opts.tool_payload),
                (aware.for_payload(opts.reflector), opts.reflector),
                (geo.clone(), opts.tool_payload),
                (geo, opts.tool_payload),
            ];
            let mut out: [Vec<f64>; 4] = Default::default();
            let ik = truth_comp.ik();
            let mut sim = Simulator::new(seed ^ 0x7072_6f67);
            let mut q_targets = Vec::new();
            while q_targets.len() < opts.targets {
                let q = sim.random_joints(model, 1)[0];
                // Away from the limits and the wrist singularity, as programs are.
                if model.within_limits(&q, -0.2) && q[4].abs() > 0.2 {
                    q_targets.push(q);
                }
            }
            for q in &q_targets {
                let desired = ik.fk_flange(q).compose(&opts.tool);
                let Ok(conf) = ik.confdata(q) else { continue };
                for (k, (comp, payload)) in runs.iter().enumerate() {
                    let truth_p = truth_comp.for_payload(*payload);
                    let q_run = if k == 3 {
                        // Uncompensated: the controller's own joints.
                        *q
                    } else {
                        match comp.compensate(&desired, &spec, &conf) {
                            Ok(res) => res.joints,
                            Err(_) => continue,
                        }
                    };
                    let landed = truth_p.real_tcp(&q_run, &spec);
                    out[k].push((landed.t - desired.t).norm());
                }
            }
            progress();
            Ok(out)
        })
        .collect();
    let mut pooled: [Vec<f64>; 4] = Default::default();
    for r in landing_runs {
        let r = r?;
        for k in 0..4 {
            pooled[k].extend_from_slice(&r[k]);
        }
    }
    let labels = [
        format!(
            "{} tool, payload-aware compensation",
            opts.tool_payload.describe()
        ),
        format!(
            "{} (the calibration's reflector payload), compensated",
            opts.reflector.describe()
        ),
        format!(
            "{} tool, geometric-only compensation",
            opts.tool_payload.describe()
        ),
        format!("{} tool, uncompensated", opts.tool_payload.describe()),
    ];
    let landing = labels
        .into_iter()
        .zip(pooled)
        .map(|(setting, d)| LandingRow {
            setting,
            error: ErrorStats::from_distances(&d),
        })
        .collect();
    Ok(ComplianceStudy {
        model: model.name.clone(),
        coefficients: opts.coefficients,
        reflector: opts.reflector.describe(),
        tool_payload: opts.tool_payload.describe(),
        reps: study.reps,
        sizes,
        landing,
    })
}
