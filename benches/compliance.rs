//! Cost of the joint-compliance model (issue 13): Levenberg-Marquardt on 10,000 poses with and
//! without the two compliance columns, and Pose Redefinition throughput with and without a
//! payload-carrying compliant robot. Single-threaded. Run: `cargo bench --bench compliance`;
//! prints Markdown rows for BENCHMARKS.md (median of 3 runs each).

use rapidfix::calibration::{CalibrationOptions, Data, calibrate};
use rapidfix::compensation::{CompensationOptions, Compensator, ProgramFrame, ToolSpec};
use rapidfix::compliance::{self, ComplianceModel, Payload, preset_table};
use rapidfix::identification::{ComplianceRows, LmOptions, PoseProblem, levenberg_marquardt_pose};
use rapidfix::kinematics::Pose;
use rapidfix::robots;
use rapidfix::simulation::{Noise, Simulator, table35_truth};
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let m = robots::lookup("irb1200-5-0.9").expect("preset");
    let table = preset_table(&m.name).expect("table");
    let reflector = Payload {
        mass_kg: 0.3,
        cog_mm: [0.0, 0.0, 50.0],
    };
    let truth = table35_truth(&m);
    let truth_c = compliance::simulated_truth(&m, &table, [1.14e-5, 2.64e-5], reflector).unwrap();
    let mut sim = Simulator::new(1);
    let n = 10_000;
    let joints = sim.random_joints(&m, n);
    let measured = sim.measure_deflected(
        &m,
        &truth,
        &joints,
        &Noise::default(),
        &Pose::identity(),
        &|q| truth_c.deflect(q, &reflector),
    );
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
    .expect("calibrates");
    let model = &cal.model;
    let cm = ComplianceModel::new(model, &[1, 2], Some(&table)).unwrap();
    let np = model.n_params();
    let theta = |j: usize| model.ops().find(|o| o.joint == Some(j)).unwrap().param;
    let terms = [(1, theta(1), np), (2, theta(2), np + 1)];
    let lm = LmOptions {
        std_dev: false,
        ..Default::default()
    };
    // Both fits from the registered nominal model over the same geometric parameters.
    let mut start = cal.registered_nominal.clone();
    start.extend([0.0, 0.0]);
    let free = cal.reduced.free.clone();
    let mut free_c = free.clone();
    free_c.extend([np, np + 1]);
    let geo = PoseProblem {
        model,
        pre: Pose::identity(),
        joints: &joints,
        measured: &measured,
        sigma: None,
        orientation: None,
        tools: None,
        compliance: None,
    };
    let (mut t_geo, mut t_c, mut t_reg) = (Vec::new(), Vec::new(), Vec::new());
    let (mut it_geo, mut it_c) = (0, 0);
    let (mut rms_geo, mut rms_c) = (0.0, 0.0);
    for _ in 0..3 {
        let s = Instant::now();
        let r = levenberg_marquardt_pose(&geo, &start[..np], &free, &lm);
        t_geo.push(s.elapsed().as_secs_f64());
        it_geo = r.iterations;
        rms_geo = r.final_error().rms_mm;
        let s = Instant::now();
        let regressors = cm.regressor_matrix(&joints, &reflector);
        t_reg.push(s.elapsed().as_secs_f64());
        let p = PoseProblem {
            compliance: Some(ComplianceRows {
                terms: &terms,
                regressors: &regressors,
            }),
            ..geo
        };
        let s = Instant::now();
        let r = levenberg_marquardt_pose(&p, &start, &free_c, &lm);
        t_c.push(s.elapsed().as_secs_f64() + t_reg.last().unwrap());
        it_c = r.iterations;
        rms_c = r.final_error().rms_mm;
    }
    let (tg, tc) = (median(t_geo), median(t_c));
    println!(
        "| LM, {n} poses, IRB 1200 compliant truth | parameters | iterations | time (s) | s / iteration | residual RMS (mm) |"
    );
    println!("|---|---:|---:|---:|---:|---:|");
    println!(
        "| geometric | {} | {it_geo} | {tg:.3} | {:.4} | {rms_geo:.4} |",
        free.len(),
        tg / it_geo.max(1) as f64
    );
    println!(
        "| + compliance c2, c3 (incl. {:.3} s torques) | {} | {it_c} | {tc:.3} | {:.4} | {rms_c:.4} |",
        median(t_reg),
        free_c.len(),
        tc / it_c.max(1) as f64
    );
    println!(
        "ratio per iteration: {:.2}×, total {:.2}×",
        (tc / it_c.max(1) as f64) / (tg / it_geo.max(1) as f64),
        tc / tg
    );

    // Compensation throughput on 10,000 targets with a 5 kg tool.
    let fit_c = compliance::CalibratedCompliance {
        model: cm.clone(),
        coefficients: vec![1.14e-5, 2.64e-5],
        std_dev: vec![None, None],
        calibration_payload: reflector,
    };
    let copts = CompensationOptions::default();
    let rigid = Compensator::new(model, &cal.params, ProgramFrame::Base, copts).unwrap();
    let heavy = rigid.clone().with_compliance(fit_c).for_payload(Payload {
        mass_kg: 5.0,
        cog_mm: [0.0, 0.0, 100.0],
    });
    let tool = Pose {
        r: nalgebra::Matrix3::identity(),
        t: nalgebra::Vector3::new(0.0, 0.0, 150.0),
    };
    let spec = ToolSpec::Flange(tool);
    let mut tsim = Simulator::new(5);
    let mut targets = Vec::new();
    while targets.len() < 10_000 {
        let q = tsim.random_joints(&m, 1)[0];
        if m.within_limits(&q, -0.2) && q[4].abs() > 0.2 {
            let p = rigid.ik().fk_flange(&q).compose(&tool);
            if let Ok(c) = rigid.ik().confdata(&q) {
                targets.push((p, c));
            }
        }
    }
    let run = |comp: &Compensator| {
        let s = Instant::now();
        let mut ok = 0;
        let mut iters = 0;
        for (p, c) in &targets {
            if let Ok(r) = comp.compensate(p, &spec, c) {
                ok += 1;
                iters += r.iterations;
            }
        }
        (s.elapsed().as_secs_f64(), ok, iters)
    };
    let (mut a, mut b) = (Vec::new(), Vec::new());
    let (mut ra, mut rb) = ((0, 0), (0, 0));
    for _ in 0..3 {
        let (t, ok, it) = run(&rigid);
        a.push(t);
        ra = (ok, it);
        let (t, ok, it) = run(&heavy);
        b.push(t);
        rb = (ok, it);
    }
    let (ta, tb) = (median(a), median(b));
    println!();
    println!(
        "| Pose Redefinition, 10,000 targets | compensated | iterations | time (s) | targets / s |"
    );
    println!("|---|---:|---:|---:|---:|");
    println!(
        "| rigid calibrated robot | {} | {} | {ta:.3} | {:.0} |",
        ra.0,
        ra.1,
        ra.0 as f64 / ta
    );
    println!(
        "| compliant robot, 5 kg tool | {} | {} | {tb:.3} | {:.0} |",
        rb.0,
        rb.1,
        rb.0 as f64 / tb
    );
    println!("ratio: {:.2}×", tb / ta);
}
