//! Measurement planning (issue 7): constraints, reproducibility, indices, the RAPID module, and
//! the simulated comparison of planned against random poses (true validation error, mm).

use nalgebra::Vector3;
use rapidfix::planning::compare::{CompareOptions, compare};
use rapidfix::planning::module::{ModuleOptions, measurement_module};
use rapidfix::planning::{Index, PlanOptions, Planner, Visibility, Workspace, plan};
use rapidfix::{rapid, robots};

fn small(seed: u64) -> PlanOptions {
    PlanOptions {
        candidates: 2000,
        random_trials: 30,
        seed,
        ..Default::default()
    }
}

fn tracker() -> Workspace {
    Workspace {
        visibility: Some(Visibility {
            device_mm: Vector3::new(2500.0, 0.0, 700.0),
            max_incidence_rad: 30f64.to_radians(),
        }),
        ..Default::default()
    }
}

#[test]
fn plan_is_reproducible_for_a_seed() {
    let m = robots::irb140();
    let a = plan(&m, &small(7)).unwrap();
    let b = plan(&m, &small(7)).unwrap();
    assert_eq!(a.selection, b.selection);
    assert_eq!(a.random, b.random);
    let c = plan(&m, &small(8)).unwrap();
    assert_ne!(a.selection.joints, c.selection.joints);
}

#[test]
fn planned_poses_keep_the_margins_box_and_visibility() {
    let m = robots::irb140();
    let mut ws = tracker();
    ws.tcp_box_mm = Some([[0.0, -600.0, 100.0], [800.0, 600.0, 1000.0]]);
    ws.joint_ranges_rad[0] = Some((-100f64.to_radians(), 100f64.to_radians()));
    let opts = PlanOptions {
        workspace: ws,
        ..small(3)
    };
    let p = plan(&m, &opts).unwrap();
    assert_eq!(p.selection.joints.len(), 30);
    let margin = 10f64.to_radians() - 1e-6;
    for q in &p.selection.joints {
        for (j, (v, (lo, hi))) in q.iter().zip(&m.joint_limits_rad).enumerate() {
            assert!(
                *v >= lo + margin && *v <= hi - margin,
                "joint {} at {v}",
                j + 1
            );
        }
        assert!(q[0].abs() <= 100f64.to_radians() + 1e-9);
        assert!(
            q[4].abs() >= 15f64.to_radians() - 1e-6,
            "wrist: q5 = {}",
            q[4]
        );
        let tcp = m.fk(&m.nominal, q);
        assert!(tcp.t.x >= 0.0 && tcp.t.x <= 800.0 && tcp.t.z >= 100.0 && tcp.t.z <= 1000.0);
        let to = Vector3::new(2500.0, 0.0, 700.0) - tcp.t;
        let angle = (tcp.r.column(2).dot(&to) / to.norm()).acos().to_degrees();
        assert!(angle <= 30.0 + 1e-3, "incidence {angle} deg");
    }
    assert!(p.min_limit_distance_rad() >= margin);
    assert!(p.planner.candidate_stats.visibility > 0 && p.planner.candidate_stats.tcp_box > 0);
}

#[test]
fn planned_index_beats_every_random_selection_and_the_greedy_start() {
    let m = robots::irb140();
    let p = plan(&m, &small(1)).unwrap();
    assert_eq!(p.planner.n_free(), 25, "reduced irb140 model");
    let o1 = p.selection.indices.o1;
    assert!(
        o1 > p.random.best,
        "O1 {o1} vs best random {}",
        p.random.best
    );
    assert!(o1 >= p.selection.greedy - 1e-12);
    // The tracked log det equals the one of the stacked Jacobian (through the SVD).
    let sv = &p.selection.indices.singular_values;
    let from_sv = (sv.iter().map(|s| s.ln()).sum::<f64>() / sv.len() as f64).exp() / 30f64.sqrt();
    assert!((from_sv - o1).abs() < 1e-12);
    // O3 planning does at least as well on O3 as the D-optimal start.
    let o3 = p.planner.select(30, Index::O3, true).unwrap();
    assert!(o3.indices.o3 >= p.selection.indices.o3 * (1.0 - 1e-9));
    assert!(o3.indices.o3 > o3.greedy || o3.exchanges == 0);
    for idx in [Index::O2, Index::O4] {
        let s = p.planner.select(30, idx, true).unwrap();
        assert!(idx.of(&s.indices) >= s.greedy * (1.0 - 1e-6), "{idx:?}");
    }
}

#[test]
fn too_few_points_and_infeasible_constraints_are_explained() {
    let m = robots::irb140();
    let e = plan(
        &m,
        &PlanOptions {
            points: 5,
            ..small(1)
        },
    )
    .unwrap_err();
    assert!(e.to_string().contains("at least 9 poses"), "{e}");
    let ws = Workspace {
        tcp_box_mm: Some([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]),
        ..Default::default()
    };
    let e = plan(
        &m,
        &PlanOptions {
            workspace: ws,
            candidates: 50,
            ..small(1)
        },
    )
    .unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("outside --tcp-box") && msg.contains("relax"),
        "{msg}"
    );
}

#[test]
fn measurement_module_parses_and_every_jointtarget_is_within_limits() {
    let m = robots::irb140();
    let p = plan(&m, &small(2)).unwrap();
    let text =
        measurement_module(&p.selection.joints, "test plan", &ModuleOptions::default()).unwrap();
    let prog = rapid::parse("CalibMeasure.mod", text.as_bytes().to_vec()).unwrap();
    assert_eq!(prog.modules().len(), 1);
    let jts = prog.jointtargets();
    assert_eq!(jts.len(), 30);
    for (i, (jt, q)) in jts.iter().zip(&p.selection.joints).enumerate() {
        assert_eq!(jt.name.as_deref(), Some(format!("jPose{}", i + 1).as_str()));
        assert_eq!(jt.usages.len(), 1, "jPose{} used once", i + 1);
        assert_eq!(jt.usages[0].instruction(), "MoveAbsJ");
        assert!(jt.extax.iter().all(|n| n.is_unconnected_axis()));
        for (j, n) in jt.robax.iter().enumerate() {
            let (lo, hi) = m.joint_limits_rad[j];
            assert!(n.value >= lo.to_degrees() && n.value <= hi.to_degrees());
            assert!(
                (n.value - q[j].to_degrees()).abs() < 5e-5,
                "written {}",
                n.value
            );
        }
    }
    assert_eq!(text.matches("WaitTime 2;").count(), 30);
    assert!(text.contains("    ! Pose 30 of 30\n"));
    assert!(text.is_ascii());
    let bad = ModuleOptions {
        speed: "v 200".into(),
        ..Default::default()
    };
    let e = measurement_module(&p.selection.joints, "", &bad).unwrap_err();
    assert!(e.to_string().starts_with("--speed:"));
}

/// Issue 7's acceptance figures, at the sizes `rapidfix plan --compare` uses (10,000
/// candidates, 20 repetitions with random truths, 1000 validation poses), seed 1.
#[test]
fn issue7_planned_poses_beat_random_ones_in_true_validation_error() {
    let m = robots::irb140();
    let copts = CompareOptions {
        planned_sizes: vec![20, 22, 25, 30],
        random_sizes: vec![30],
        ..Default::default()
    };
    let mut gains = Vec::new();
    for ws in [Workspace::default(), tracker()] {
        let opts = PlanOptions {
            workspace: ws,
            ..Default::default()
        };
        let planner = Planner::new(&m, &opts).unwrap();
        let c = compare(&planner, Index::O1, &copts).unwrap();
        let r30 = c.row(30, false).unwrap().mean_mm;
        let p30 = c.row(30, true).unwrap().mean_mm;
        eprintln!(
            "visibility {}: random 30 {r30:.4} mm, planned 30 {p30:.4} mm ({:.1} % lower), fewest planned matching random 30: {:?}",
            ws.visibility.is_some(),
            100.0 * (1.0 - p30 / r30),
            c.fewest_planned_matching
        );
        assert!(
            p30 <= 0.85 * r30,
            "planned 30 {p30} mm vs random 30 {r30} mm"
        );
        assert!(p30 < 0.14, "planned 30: {p30} mm");
        // Fewer planned poses reach the accuracy of 30 random ones.
        let fewest = c
            .fewest_planned_matching
            .expect("some planned size matches random 30");
        assert!(fewest <= 25, "{fewest}");
        gains.push(r30 - p30);
    }
    // Under the visibility constraint the planner saves more (mm) than without it.
    assert!(gains[1] > gains[0], "gains {gains:?} mm");
}
