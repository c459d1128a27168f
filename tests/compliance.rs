//! Gravity compliance of joints 2 and 3 (issue 13): torques, Jacobian columns, identification
//! with k-fold admission, calibration files of version 3, payload-aware compensation.

mod common;

use nalgebra::Vector3;
use rapidfix::calibration::{CalibrationOptions, Data, PoseData, calibrate};
use rapidfix::compensation::program::{ProgramOptions, Status, compensate_program};
use rapidfix::compensation::{CompensationOptions, Compensator, ProgramFrame};
use rapidfix::compliance::{
    self, CalibratedCompliance, ComplianceModel, ComplianceOptions, Payload, preset_table,
};
use rapidfix::identification::{ComplianceRows, LmOptions, PoseProblem};
use rapidfix::kinematics::{Model, Pose};
use rapidfix::simulation::{Noise, Simulator, table35_truth};
use rapidfix::{model_file, rapid, robots};

const C_IRB1200: [f64; 2] = [1.14e-5, 2.64e-5];
const REFLECTOR: Payload = Payload {
    mass_kg: 0.3,
    cog_mm: [0.0, 0.0, 50.0],
};

fn irb1200() -> Model {
    robots::lookup("irb1200-5-0.9").unwrap()
}

fn copts(payload: Payload) -> ComplianceOptions {
    ComplianceOptions {
        joints: vec![1, 2],
        payload,
        folds: 5,
        mm_per_rad: 1000.0,
        weight_by_std: false,
        lm: LmOptions::default(),
    }
}

/// Simulated campaign of `model` (Table 3.5 truth), with compliance `c` carrying `payload`.
fn campaign(
    model: &Model,
    c: Option<[f64; 2]>,
    payload: Payload,
    n: usize,
    seed: u64,
) -> (Vec<f64>, Vec<[f64; 6]>, Vec<Vector3<f64>>) {
    let truth = table35_truth(model);
    let mut sim = Simulator::new(seed);
    let joints = sim.random_joints(model, n);
    let table = preset_table(&model.name).unwrap();
    let truth_c = c.map(|c| compliance::simulated_truth(model, &table, c, payload).unwrap());
    let measured = sim.measure_deflected(
        model,
        &truth,
        &joints,
        &Noise::default(),
        &Pose::identity(),
        &|q| match &truth_c {
            Some(t) => t.deflect(q, &payload),
            None => *q,
        },
    );
    (truth, joints, measured)
}

#[test]
fn payload_torque_and_deflection_are_physical() {
    let m = irb1200();
    let table = preset_table(&m.name).unwrap();
    assert!(!table.estimated);
    let cm = ComplianceModel::new(&m, &[1, 2], Some(&table)).unwrap();
    let heavy = Payload {
        mass_kg: 5.0,
        cog_mm: [0.0; 3],
    };
    // At q = 0 tool0 is 533 mm in front of the axes of joints 2 and 3 (c3 + c4): 5 kg there
    // adds 5 · 9.80665 · 0.533 = 26.135 N·m about each.
    let q0 = [0.0; 6];
    let t_heavy = cm.gravity_torques(&q0, &heavy);
    let t_none = cm.gravity_torques(&q0, &Payload::NONE);
    for j in [1, 2] {
        let d = (t_heavy[j] - t_none[j]).abs();
        assert!((d - 26.135).abs() < 0.01, "joint {}: {d} N·m", j + 1);
    }
    // The links alone: joint 2 carries the forearm and wrist (10.97 kg) ahead of it.
    assert!(
        t_none[1].abs() > 10.0 && t_none[1].abs() < 60.0,
        "{t_none:?}"
    );
    // The deflection lowers a heavy payload (whatever the sign conventions of the chain).
    let c = CalibratedCompliance {
        model: cm,
        coefficients: C_IRB1200.to_vec(),
        std_dev: vec![None, None],
        calibration_payload: Payload::NONE,
    };
    for q in [
        [0.0, 0.3, 0.0, 0.0, 0.5, 0.0],
        [0.4, -0.2, 0.3, 0.1, -0.6, 0.2],
    ] {
        let z0 = m.flange_pose(&m.nominal, &q).t.z;
        let zl = m
            .flange_pose(&m.nominal, &c.deflect(&q, &Payload::NONE))
            .t
            .z;
        let zh = m.flange_pose(&m.nominal, &c.deflect(&q, &heavy)).t.z;
        assert!(zh < zl && zl < z0, "z {z0} → {zl} → {zh} mm");
        // Order of magnitude: 0.3–3 mm for a 5 kg payload on this arm.
        assert!(z0 - zh > 0.3 && z0 - zh < 3.0, "{} mm", z0 - zh);
    }
}

#[test]
fn compliance_jacobian_columns_match_finite_differences() {
    let m = irb1200();
    let table = preset_table(&m.name).unwrap();
    let cm = ComplianceModel::new(&m, &[1, 2], Some(&table)).unwrap();
    let joints = Simulator::new(5).random_joints(&m, 6);
    let payload = Payload {
        mass_kg: 2.0,
        cog_mm: [10.0, -5.0, 80.0],
    };
    let regressors = cm.regressor_matrix(&joints, &payload);
    let n = m.n_params();
    let theta = |j: usize| m.ops().find(|o| o.joint == Some(j)).unwrap().param;
    let terms = [(1, theta(1), n), (2, theta(2), n + 1)];
    let measured = vec![Vector3::zeros(); joints.len()];
    let p = PoseProblem {
        model: &m,
        pre: Pose::identity(),
        joints: &joints,
        measured: &measured,
        sigma: None,
        orientation: None,
        tools: None,
        compliance: Some(ComplianceRows {
            terms: &terms,
            regressors: &regressors,
        }),
    };
    assert_eq!(p.n_total(), n + 2);
    let mut params = table35_truth(&m);
    params.extend([3e-5, 5e-5]);
    let (mut one, mut row) = (Vec::new(), Vec::new());
    for i in 0..joints.len() {
        p.row_jacobian(&params, i, true, &mut one, &mut row);
        let nt = n + 2;
        for c in 0..nt {
            let h = if c >= n { 1e-7 } else { 1e-6 };
            let (mut a, mut b) = (params.clone(), params.clone());
            a[c] += h;
            b[c] -= h;
            let fd = (p.predict_pose(&a, i).t - p.predict_pose(&b, i).t) / (2.0 * h);
            let an = Vector3::new(row[c], row[nt + c], row[2 * nt + c]);
            let scale = an.norm().max(1.0);
            assert!(
                (fd - an).norm() < 1e-6 * scale,
                "pose {i} column {c}: analytic {an:?} vs finite differences {fd:?}"
            );
        }
        // The compliance columns are the joint columns times the torque.
        assert!(row[n].abs() > 0.0 && row[n + 1].abs() > 0.0);
    }
}

#[test]
fn compliant_truth_is_identified_and_admitted() {
    let m = irb1200();
    let (_, joints, measured) = campaign(&m, Some(C_IRB1200), REFLECTOR, 300, 3);
    let data = Data {
        joints: &joints,
        measured: &measured,
        sigma: None,
    };
    let opts = CalibrationOptions {
        table_lm: false,
        ..Default::default()
    };
    let cal = calibrate(&m, &data, &opts).unwrap();
    let table = preset_table(&m.name).unwrap();
    let fit = compliance::fit(
        &cal,
        &PoseData::from(&data),
        Some(&table),
        &copts(REFLECTOR),
    )
    .unwrap();
    // The admission table: geometric only first, the chosen set is both joints.
    assert_eq!(fit.cv.len(), 4);
    assert!(fit.cv[0].joints.is_empty());
    let chosen = fit.cv.iter().find(|r| r.chosen).unwrap();
    assert_eq!(chosen.joints, vec![2, 3]);
    assert!(chosen.held_out.rms_mm < 0.5 * fit.cv[0].held_out.rms_mm);
    let c = fit.calibrated.as_ref().unwrap();
    for (k, truth) in C_IRB1200.iter().enumerate() {
        let s = c.std_dev[k].unwrap();
        assert!(
            (c.coefficients[k] - truth).abs() < 3.0 * s,
            "c{} = {:e} ± {s:e}, truth {truth:e}",
            k + 2,
            c.coefficients[k]
        );
        assert!(s < 0.15 * truth, "σ {s:e}");
    }
    // No geometric parameter was removed in their favour.
    assert!(fit.residual.rms_mm < 0.5 * fit.residual_geometric.rms_mm);
}

#[test]
fn truth_without_compliance_gives_coefficients_indistinguishable_from_zero() {
    let m = irb1200();
    let (truth, joints, measured) = campaign(&m, None, REFLECTOR, 300, 7);
    let data = Data {
        joints: &joints,
        measured: &measured,
        sigma: None,
    };
    let opts = CalibrationOptions {
        table_lm: false,
        ..Default::default()
    };
    let cal = calibrate(&m, &data, &opts).unwrap();
    let table = preset_table(&m.name).unwrap();
    let fit = compliance::fit(
        &cal,
        &PoseData::from(&data),
        Some(&table),
        &copts(REFLECTOR),
    )
    .unwrap();
    for (name, c, s) in &fit.all_terms {
        let s = s.unwrap();
        assert!(c.abs() < 3.0 * s, "{name} = {c:e} ± {s:e}");
    }
    // Geometric figures do not get worse: the true error of what the stage returns.
    let vq = Simulator::new(99).random_joints(&m, 500);
    let err = |params: &[f64], c: Option<&CalibratedCompliance>| {
        let d: Vec<f64> = vq
            .iter()
            .map(|q| {
                let qc = c.map(|c| c.deflect(q, &REFLECTOR)).unwrap_or(*q);
                (m.fk(params, &qc).t - m.fk(&truth, q).t).norm()
            })
            .collect();
        rapidfix::stats::ErrorStats::from_distances(&d).rms_mm
    };
    let geo = err(&cal.params, None);
    let with = err(&fit.params, fit.calibrated.as_ref());
    assert!(
        with <= 1.02 * geo,
        "geometric {geo} mm, after the stage {with} mm"
    );
}

#[test]
fn heavy_tool_lands_like_the_reflector_after_payload_aware_compensation() {
    let m = irb1200();
    let opts = rapidfix::study::ComplianceStudyOptions {
        table: preset_table(&m.name).unwrap(),
        coefficients: C_IRB1200,
        reflector: REFLECTOR,
        tool_payload: Payload {
            mass_kg: 5.0,
            cog_mm: [0.0, 0.0, 100.0],
        },
        tool: Pose {
            r: nalgebra::Matrix3::identity(),
            t: Vector3::new(0.0, 0.0, 150.0),
        },
        sizes: vec![30],
        landing_poses: 1000,
        targets: 100,
        folds: 5,
        noise: Noise::default(),
    };
    let study = rapidfix::study::StudyOptions {
        reps: 2,
        seed: 1,
        validation_poses: 200,
        ..Default::default()
    };
    let s = rapidfix::study::compliance(&m, &opts, &study, &|| {}).unwrap();
    let [aware, reflector, geometric, none] = [0, 1, 2, 3].map(|k| s.landing[k].error);
    assert!(aware.n >= 150, "{} targets", aware.n);
    assert!(
        aware.rms_mm <= 1.1 * reflector.rms_mm,
        "5 kg payload-aware {} mm vs 0.3 kg {} mm",
        aware.rms_mm,
        reflector.rms_mm
    );
    assert!(
        geometric.rms_mm > 10.0 * aware.rms_mm && geometric.rms_mm > 0.5,
        "geometric-only {} mm vs payload-aware {} mm",
        geometric.rms_mm,
        aware.rms_mm
    );
    assert!(none.rms_mm > geometric.rms_mm);
    // The held-out curve: compliance helps at 30 poses already.
    assert!(s.sizes[0].compliance_rms_mm.mean < 0.5 * s.sizes[0].geometric_rms_mm.mean);
}

#[test]
fn torque_basis_calibrates_but_does_not_transfer() {
    let m = irb1200();
    let cm = ComplianceModel::new(&m, &[1, 2], None).unwrap();
    assert!(!cm.transfers_payload());
    assert!(cm.terms.len() >= 2 && cm.terms.iter().all(|t| t.point.is_some()));
    let c = CalibratedCompliance {
        coefficients: vec![1e-5; cm.terms.len()],
        std_dev: vec![None; cm.terms.len()],
        model: cm,
        calibration_payload: REFLECTOR,
    };
    let q = [0.1, 0.2, -0.1, 0.0, 0.4, 0.0];
    let heavy = Payload {
        mass_kg: 5.0,
        cog_mm: [0.0; 3],
    };
    assert_eq!(c.delta_q(&q, &heavy), c.delta_q(&q, &REFLECTOR));
    assert!(c.delta_q(&q, &heavy)[1].abs() > 0.0);
    // It calibrates: on a compliant truth the basis is admitted and lowers the error.
    let (_, joints, measured) = campaign(&m, Some(C_IRB1200), REFLECTOR, 200, 4);
    let data = Data {
        joints: &joints,
        measured: &measured,
        sigma: None,
    };
    let cal = calibrate(
        &m,
        &data,
        &CalibrationOptions {
            table_lm: false,
            ..Default::default()
        },
    )
    .unwrap();
    let fit = compliance::fit(&cal, &PoseData::from(&data), None, &copts(REFLECTOR)).unwrap();
    assert!(fit.calibrated.is_some());
    assert!(fit.residual.rms_mm < 0.6 * fit.residual_geometric.rms_mm);
}

/// A calibration with compliance (irb1200, compliant truth) and its version-3 document.
fn compliant_calibration() -> (
    rapidfix::calibration::Calibration,
    compliance::ComplianceFit,
    serde_json::Value,
) {
    let m = irb1200();
    let (_, joints, measured) = campaign(&m, Some(C_IRB1200), REFLECTOR, 200, 9);
    let data = Data {
        joints: &joints,
        measured: &measured,
        sigma: None,
    };
    let mut cal = calibrate(
        &m,
        &data,
        &CalibrationOptions {
            table_lm: false,
            ..Default::default()
        },
    )
    .unwrap();
    let table = preset_table(&m.name).unwrap();
    let fit = compliance::fit(
        &cal,
        &PoseData::from(&data),
        Some(&table),
        &copts(REFLECTOR),
    )
    .unwrap();
    cal.params = fit.params.clone();
    let mut doc = model_file::calibration_document(&cal, Default::default());
    compliance::write_into(&mut doc, &fit, "test");
    (cal, fit, doc)
}

#[test]
fn calibration_files_of_version_3_carry_the_compliance() {
    let (cal, fit, doc) = compliant_calibration();
    assert_eq!(doc["version"], 3);
    let f = model_file::CalibrationFile::from_document(doc.clone(), "c.json").unwrap();
    let c = f.compliance.as_ref().unwrap();
    let orig = fit.calibrated.as_ref().unwrap();
    assert_eq!(c.coefficients, orig.coefficients);
    assert_eq!(c.calibration_payload, REFLECTOR);
    assert_eq!(f.parameters, cal.params);
    let q = [0.3, 0.1, -0.2, 0.5, 0.6, -0.4];
    let heavy = Payload {
        mass_kg: 5.0,
        cog_mm: [0.0, 0.0, 100.0],
    };
    let (a, b) = (c.delta_q(&q, &heavy), orig.delta_q(&q, &heavy));
    for k in 0..6 {
        assert!((a[k] - b[k]).abs() < 1e-15, "{a:?} vs {b:?}");
    }
    // Version 2 cannot carry compliance; version 3 must.
    let mut v2 = doc.clone();
    v2["version"] = serde_json::json!(2);
    let e = model_file::CalibrationFile::from_document(v2, "c.json").unwrap_err();
    assert_eq!(e.key.as_deref(), Some("compliance"), "{e}");
    let mut bare = doc.clone();
    bare.as_object_mut().unwrap().remove("compliance");
    let e = model_file::CalibrationFile::from_document(bare, "c.json").unwrap_err();
    assert_eq!(e.key.as_deref(), Some("compliance"), "{e}");
    // A coefficient no joint could have is refused with its key.
    let mut soft = doc;
    soft["compliance"]["terms"][0]["coefficient_rad_per_nm"] = serde_json::json!(0.5);
    let e = model_file::CalibrationFile::from_document(soft, "c.json").unwrap_err();
    assert_eq!(
        e.key.as_deref(),
        Some("compliance.terms[0].coefficient_rad_per_nm")
    );
}

#[test]
fn compensate_reads_the_loaddata_of_each_tool() {
    let (cal, fit, _) = compliant_calibration();
    let m = &cal.model;
    let comp = Compensator::new(
        m,
        &cal.params,
        ProgramFrame::Base,
        CompensationOptions::default(),
    )
    .unwrap()
    .with_compliance(fit.calibrated.clone().unwrap());
    let ik = comp.ik();
    let q = [0.2, 0.3, -0.1, 0.2, 0.7, -0.3];
    let tool = Pose {
        r: nalgebra::Matrix3::identity(),
        t: Vector3::new(0.0, 0.0, 150.0),
    };
    let p = ik.fk_flange(&q).compose(&tool);
    let quat = p.quaternion();
    let conf = ik.confdata(&q).unwrap();
    let target = format!(
        "[[{:.6},{:.6},{:.6}],[{:.9},{:.9},{:.9},{:.9}],[{},{},{},{}],[9E9,9E9,9E9,9E9,9E9,9E9]]",
        p.t.x,
        p.t.y,
        p.t.z,
        quat[0],
        quat[1],
        quat[2],
        quat[3],
        conf.cf1,
        conf.cf4,
        conf.cf6,
        conf.cfx
    );
    let src = format!(
        "MODULE m\n  PERS tooldata tHeavy:=[TRUE,[[0,0,150],[1,0,0,0]],[5,[0,0,100],[1,0,0,0],0,0,0]];\n  PERS tooldata tLight:=[TRUE,[[0,0,150],[1,0,0,0]],[0.3,[0,0,50],[1,0,0,0],0,0,0]];\n  PERS tooldata tUnset:=[TRUE,[[0,0,150],[1,0,0,0]],[-1,[0,0,0],[1,0,0,0],0,0,0]];\n  CONST robtarget pH:={target};\n  CONST robtarget pL:={target};\n  CONST robtarget pU:={target};\n  PROC main()\n    MoveL pH,v100,fine,tHeavy;\n    MoveL pL,v100,fine,tLight;\n    MoveL pU,v100,fine,tUnset;\n  ENDPROC\nENDMODULE\n"
    );
    let prog = rapid::parse("m.mod", src.into_bytes()).unwrap();
    let r = compensate_program(&prog, &[], &comp, None, &ProgramOptions::default());
    assert!(
        r.targets.iter().all(|t| t.status == Status::Compensated),
        "{:?}",
        r.targets
    );
    let d: Vec<f64> = r.targets.iter().map(|t| t.deflection_mm.unwrap()).collect();
    // 5 kg deflects the arm more than 0.3 kg, and the placeholder tool gets none (0 kg).
    assert!(d[0] > d[1] + 0.1 && d[1] > d[2], "deflections {d:?} mm");
    let share = r.targets[0].deflection_share.unwrap();
    assert!(share > 0.0 && share < 10.0, "{share}");
    assert!(
        r.warnings
            .iter()
            .any(|w| w.contains("tool 'tUnset'") && w.contains("placeholder")),
        "{:?}",
        r.warnings
    );
    // --payload overrides every tool's loaddata.
    let over = ProgramOptions {
        payload: Some(Payload {
            mass_kg: 5.0,
            cog_mm: [0.0, 0.0, 100.0],
        }),
        ..Default::default()
    };
    let r2 = compensate_program(&prog, &[], &comp, None, &over);
    let d2: Vec<f64> = r2
        .targets
        .iter()
        .map(|t| t.deflection_mm.unwrap())
        .collect();
    assert!(
        (d2[0] - d[0]).abs() < 1e-12 && (d2[2] - d[0]).abs() < 1e-12,
        "{d2:?}"
    );
}

#[test]
fn ur5_real_data_held_out_no_worse_with_compliance() {
    let Some(shared) = common::shared_dir() else {
        return;
    };
    let dir = shared.join("real_data");
    let import = rapidfix::measurements::ImportOptions {
        columns: rapidfix::measurements::parse_column_map(
            "id=step_order,x=x_t,y=y_t,z=z_t,dx=x_dif,dy=y_dif,dz=z_dif,q1=joint_1,q2=joint_2,q3=joint_3,q4=joint_4,q5=joint_5,q6=joint_6",
        )
        .unwrap(),
        deviation: Some(rapidfix::measurements::Deviation::TargetMinusMeasured),
        ..Default::default()
    };
    let read = |name: &str| {
        let m = rapidfix::measurements::read_with(&dir.join(name), &import).unwrap();
        (m.joints_rad, m.points_mm.unwrap())
    };
    let (jt, mt) =
        read("pauljac7700__serial_robots_datasets__UR5__3D_UR5_uncalibrated_grid_cleaned.csv");
    let (jv, mv) =
        read("pauljac7700__serial_robots_datasets__UR5__3D_UR5_uncalibrated_random_cleaned.csv");
    let m = robots::ur5();
    let train = Data {
        joints: &jt,
        measured: &mt,
        sigma: None,
    };
    let cal = calibrate(
        &m,
        &train,
        &CalibrationOptions {
            table_lm: false,
            fit_tool_start: true,
            ..Default::default()
        },
    )
    .unwrap();
    // Payload unknown: 0 kg.
    let table = preset_table("ur5").unwrap();
    let fit = compliance::fit(
        &cal,
        &PoseData::from(&train),
        Some(&table),
        &copts(Payload::NONE),
    )
    .unwrap();
    let test = Data {
        joints: &jv,
        measured: &mv,
        sigma: None,
    };
    let tv = PoseData::from(&test);
    let geo = compliance::held_out(&cal.model, &cal.params, None, &tv, &Payload::NONE);
    let with = compliance::held_out(
        &cal.model,
        &fit.params,
        fit.calibrated.as_ref(),
        &tv,
        &Payload::NONE,
    );
    assert!(
        with.rms_mm <= geo.rms_mm,
        "{} vs {} mm",
        with.rms_mm,
        geo.rms_mm
    );
    // The figures of the report (0.1043 → 0.1000 mm RMS, 0.154 → 0.140 mm max).
    assert!((geo.rms_mm - 0.1043).abs() < 0.002, "{}", geo.rms_mm);
    assert!(
        fit.calibrated.is_some() && with.rms_mm < 0.102,
        "{}",
        with.rms_mm
    );
}

#[test]
fn cli_calibrates_compliance_and_compensates_with_each_tools_payload() {
    use common::{out, rapidfix};
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (code, _, err) = out(rapidfix().current_dir(d).args([
        "simulate",
        "--model",
        "irb1200-5-0.9",
        "--points",
        "300",
        "--seed",
        "2",
        "--compliance-rad-per-nm",
        "1.14e-5,2.64e-5",
        "--payload",
        "0.3,0,0,50",
        "-o",
        "meas.csv",
    ]));
    assert_eq!(code, 0, "{err}");
    let (code, stdout, err) = out(rapidfix().current_dir(d).args([
        "calibrate",
        "--model",
        "irb1200-5-0.9",
        "--measurements",
        "meas.csv",
        "--compliance",
        "j2,j3",
        "--payload",
        "0.3,0,0,50",
        "--holdout",
        "0.3",
        "--no-table-lm",
        "-o",
        "cal.json",
    ]));
    assert_eq!(code, 0, "{err}");
    for words in [
        "measuring payload 0.3 kg at [0, 0, 50] mm (tool0) (--payload)",
        "<- chosen",
        "stiffness 1/c2",
        "N·m/rad",
        "held-out (RMS / max): geometric",
    ] {
        assert!(stdout.contains(words), "{words}: {stdout}");
    }
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("cal.json")).unwrap()).unwrap();
    assert_eq!(doc["version"], 3);
    assert_eq!(doc["compliance"]["calibration_payload"]["mass_kg"], 0.3);
    // A module with a 5 kg tool, a reflector-like tool and a placeholder mass.
    let m = irb1200();
    let comp = Compensator::new(
        &m,
        &m.nominal,
        ProgramFrame::Base,
        CompensationOptions::default(),
    )
    .unwrap();
    let q = [0.2, 0.3, -0.1, 0.2, 0.7, -0.3];
    let p = comp.ik().fk_flange(&q).compose(&Pose {
        r: nalgebra::Matrix3::identity(),
        t: Vector3::new(0.0, 0.0, 150.0),
    });
    let w = p.quaternion();
    let c = comp.ik().confdata(&q).unwrap();
    let t = format!(
        "[[{:.6},{:.6},{:.6}],[{:.9},{:.9},{:.9},{:.9}],[{},{},{},{}],[9E9,9E9,9E9,9E9,9E9,9E9]]",
        p.t.x, p.t.y, p.t.z, w[0], w[1], w[2], w[3], c.cf1, c.cf4, c.cf6, c.cfx
    );
    let module = format!(
        "MODULE m\n  PERS tooldata tHeavy:=[TRUE,[[0,0,150],[1,0,0,0]],[5,[0,0,100],[1,0,0,0],0,0,0]];\n  PERS tooldata tUnset:=[TRUE,[[0,0,150],[1,0,0,0]],[-1,[0,0,0],[1,0,0,0],0,0,0]];\n  CONST robtarget pH:={t};\n  CONST robtarget pU:={t};\n  PROC main()\n    MoveL pH,v100,fine,tHeavy;\n    MoveL pU,v100,fine,tUnset;\n  ENDPROC\nENDMODULE\n"
    );
    std::fs::write(d.join("prog.mod"), module).unwrap();
    let (code, stdout, err) = out(rapidfix().current_dir(d).args([
        "compensate",
        "prog.mod",
        "--calibration",
        "cal.json",
        "--dry-run",
    ]));
    assert_eq!(code, 0, "{err}");
    assert!(
        stdout.contains("gravity deflection with each tool's payload"),
        "{stdout}"
    );
    assert!(stdout.contains("tool tHeavy"), "{stdout}");
    assert!(
        err.contains("tool 'tUnset'") && err.contains("placeholder"),
        "{err}"
    );
    // Bad flag values are usage errors (exit 2).
    for args in [
        vec!["calibrate", "--compliance", "j4"],
        vec!["calibrate", "--payload", "1,0,0,0"],
        vec!["calibrate", "--compliance", "j2", "--payload", "-1,0,0,0"],
        vec!["compensate", "prog.mod", "--payload", "1,2"],
        vec!["simulate", "-o", "x.csv", "--compliance-rad-per-nm", "1e-5"],
    ] {
        let (code, _, err) = out(rapidfix().current_dir(d).args(&args));
        assert_eq!(code, 2, "{args:?}: {err}");
    }
}

/// `--payload` beyond any robot (kg/mm mix-ups) is a usage error naming the flag.
#[test]
fn an_implausible_payload_flag_exits_2() {
    let (code, _, err) =
        common::out(common::rapidfix().args(["compensate", "x.mod", "--payload", "100000,0,0,0"]));
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("--payload") && err.contains("is the unit kg"),
        "{err}"
    );
}
