//! End to end: simulate a true robot, calibrate from 30 noisy poses, compensate the sample
//! programs, then move the TRUE robot with the nominal controller to the written targets.

mod common;

use nalgebra::Vector3;
use rapidfix::calibration::{CalibrationOptions, Data, calibrate};
use rapidfix::compensation::program::{ProgramOptions, Status, compensate_program};
use rapidfix::compensation::uncertainty::{Prior, Uncertainty};
use rapidfix::compensation::{CompensationOptions, Compensator, PoseError, ProgramFrame, ToolSpec};
use rapidfix::ik::ConfData;
use rapidfix::kinematics::Pose;
use rapidfix::rapid::{self, Program, RobTarget};
use rapidfix::robots;
use rapidfix::simulation::table35_campaign;

fn pose_of(p: &rapid::Pose) -> Pose {
    Pose::from_translation_quaternion(
        Vector3::from(p.trans.map(|n| n.value)),
        p.rot.map(|n| n.value),
    )
}

fn tcp_in_base(prog: &Program, t: &RobTarget) -> (Pose, Pose, ConfData) {
    let u = t.usages.iter().find(|u| u.role.is_motion()).expect("used");
    let tool = prog
        .tool(u.tool().unwrap())
        .map(|t| pose_of(&t.tframe))
        .unwrap_or_else(Pose::identity);
    let wobj = match u.wobj() {
        Some(w) => {
            let w = prog.wobj(w).unwrap();
            pose_of(&w.uframe).compose(&pose_of(&w.oframe))
        }
        None => Pose::identity(),
    };
    let tr = t.trans_values();
    let target = wobj.compose(&Pose::from_translation_quaternion(
        Vector3::new(tr[0], tr[1], tr[2]),
        t.rot_values(),
    ));
    let c = t.robconf_values().map(|v| v as i32);
    (target, tool, ConfData::new(c[0], c[1], c[2], c[3]))
}

/// Landing errors (mm) of the true robot driven by the nominal controller to `written`'s
/// targets, against `original`'s intended poses.
fn landing(original: &Program, written: &Program, truth: &Compensator) -> Vec<f64> {
    original
        .robtargets()
        .iter()
        .zip(written.robtargets())
        .map(|(o, w)| {
            let (desired, tool, _) = tcp_in_base(original, o);
            let (prog, tool_w, conf) = tcp_in_base(written, w);
            assert_eq!(tool, tool_w);
            let spec = ToolSpec::Flange(tool);
            let q = truth
                .controller_joints(&prog, &spec, &conf)
                .expect("controller reaches it")
                .q;
            PoseError::between(&desired, &truth.real_tcp(&q, &spec)).position_mm
        })
        .collect()
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

fn max(v: &[f64]) -> f64 {
    v.iter().cloned().fold(0.0, f64::max)
}

#[test]
fn compensated_programs_land_on_target_on_the_true_robot() {
    let m = robots::irb140();
    let mut near = Vec::new();
    let mut near_before = Vec::new();
    let mut far = Vec::new();
    let mut far_sigma = Vec::new();
    for seed in [11u64, 12, 13] {
        let c = table35_campaign(&m, 30, seed);
        let cal = calibrate(
            &m,
            &Data {
                joints: &c.joints,
                measured: &c.measured,
                sigma: None,
            },
            &CalibrationOptions::default(),
        )
        .unwrap();
        let comp = Compensator::new(
            &m,
            &cal.params,
            ProgramFrame::Base,
            CompensationOptions::default(),
        )
        .unwrap();
        let truth = Compensator::new(
            &m,
            &c.truth,
            ProgramFrame::Base,
            CompensationOptions::default(),
        )
        .unwrap();
        let unc =
            Uncertainty::from_information(&m, cal.information.as_ref().unwrap(), &Prior::default())
                .unwrap();
        for name in ["pick_and_place.mod", "cam_path.mod", "arc_welding.mod"] {
            let prog = rapid::read(&common::sample(name)).unwrap();
            let report =
                compensate_program(&prog, &[], &comp, Some(&unc), &ProgramOptions::default());
            assert!(
                report
                    .targets
                    .iter()
                    .all(|t| t.status == Status::Compensated),
                "{name}: {:?}",
                report
                    .targets
                    .iter()
                    .find(|t| t.status != Status::Compensated)
            );
            let out = rapid::parse(name, prog.rewrite_lists(&report.edits).unwrap()).unwrap();
            let after = landing(&prog, &out, &truth);
            let before = landing(&prog, &prog, &truth);
            if name == "arc_welding.mod" {
                far.extend(after);
                far_sigma.extend(report.targets.iter().map(|t| t.uncertainty_mm.unwrap()));
            } else {
                near.extend(after);
                near_before.extend(before);
            }
        }
    }
    eprintln!(
        "TCP near the measured point: before mean {:.3} mm; after mean {:.4} max {:.4} mm (n = {})",
        mean(&near_before),
        mean(&near),
        max(&near),
        near.len()
    );
    eprintln!(
        "bent torch (235 mm): after mean {:.4} max {:.4} mm; propagated 1σ mean {:.4} mm",
        mean(&far),
        max(&far),
        mean(&far_sigma)
    );
    assert!(mean(&near_before) >= 1.0);
    assert!(mean(&near) <= 0.15, "mean {}", mean(&near));
    assert!(max(&near) <= 0.40, "max {}", max(&near));
    // The far TCP lands worse, and the propagated uncertainty covers it: every landing error
    // within 3σ, and the RMS error below the RMS σ.
    for (e, s) in far.iter().zip(&far_sigma) {
        assert!(*e <= 3.0 * s, "landing error {e} mm vs 1σ {s} mm");
    }
    let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
    assert!(
        rms(&far) <= rms(&far_sigma),
        "rms error {} vs rms σ {}",
        rms(&far),
        rms(&far_sigma)
    );
}
