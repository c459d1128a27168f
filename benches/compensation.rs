//! End-to-end compensation throughput on a generated 100,000-target module: parse, Pose
//! Redefinition (IK, FK, iterate), verification of the written numbers, rewrite, write.
//!
//! Run: `cargo bench --bench compensation`. Single-threaded. Prints the figures for
//! BENCHMARKS.md, with the time shares of IK, FK and I/O.

use rapidfix::calibration::{CalibrationOptions, Data, calibrate};
use rapidfix::compensation::program::{ProgramOptions, Status, compensate_program};
use rapidfix::compensation::uncertainty::{Prior, Uncertainty};
use rapidfix::compensation::{CompensationOptions, Compensator, ProgramFrame};
use rapidfix::kinematics::Pose;
use rapidfix::rapid;
use rapidfix::robots;
use rapidfix::simulation::table35_campaign;
use std::time::Instant;

#[path = "support/grid_module.rs"]
mod grid_module;
use grid_module::module;

fn main() {
    let m = robots::irb140();
    let c = table35_campaign(&m, 30, 1);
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
    let unc =
        Uncertainty::from_information(&m, cal.information.as_ref().unwrap(), &Prior::default())
            .unwrap();
    let n: usize = std::env::var("RAPIDFIX_BENCH_TARGETS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(100_000);
    let dir = std::env::temp_dir().join(format!("rapidfix-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut rows = Vec::new();
    let mut last = None;
    for (label, tilt) in [
        ("tool straight down: wrist on quadrant borders", 0.0),
        ("tool tilted 0.3 rad: joints off the borders", 0.3),
    ] {
        let r = run(&dir, n, tilt, &comp, &unc);
        rows.push((label, r.clone()));
        last = Some(r);
    }
    let Run {
        text_len,
        t_parse,
        t_comp,
        t_write,
        ok,
        iters,
        ..
    } = last.expect("two runs");
    let total = t_parse + t_comp + t_write;
    // Unit costs, to split the compensation time.
    let q: Vec<[f64; 6]> = rapidfix::simulation::Simulator::new(3).random_joints(&m, 10_000);
    let poses: Vec<Pose> = q.iter().map(|q| comp.ik().fk_flange(q)).collect();
    let t = Instant::now();
    let mut sink = 0.0;
    for (p, q) in poses.iter().zip(&q) {
        let b = comp.ik().confdata(q).map(|c| c.cfx).unwrap_or(0);
        sink += comp
            .ik()
            .nearest_on_branch(p, b, q)
            .map(|s| s.q[0])
            .unwrap_or(0.0);
    }
    let ik_us = t.elapsed().as_secs_f64() / poses.len() as f64 * 1e6;
    let t = Instant::now();
    for q in &q {
        sink += comp
            .real_tcp(
                q,
                &rapidfix::compensation::ToolSpec::Flange(Pose::identity()),
            )
            .t
            .x;
    }
    let fk_us = t.elapsed().as_secs_f64() / q.len() as f64 * 1e6;
    let t = Instant::now();
    for q in &q {
        sink += unc.tcp_sigma_mm(&comp, q, &Pose::identity());
    }
    let unc_us = t.elapsed().as_secs_f64() / q.len() as f64 * 1e6;
    // Per target: (iterations + 1) IK+FK in the loop, one more of each for the verification.
    let calls = (iters + 2 * ok) as f64;
    let ik_s = calls * ik_us * 1e-6;
    let fk_s = calls * fk_us * 1e-6;
    let unc_s = ok as f64 * unc_us * 1e-6;
    println!(
        "module: {} targets, {:.1} MB; compensated {ok}, mean iterations {:.2} (sink {sink:.1})",
        n,
        text_len as f64 / 1e6,
        iters as f64 / ok as f64
    );
    println!("| stage | time (s) | share |");
    println!("|---|---:|---:|");
    println!(
        "| parse | {t_parse:.3} | {:.0} % |",
        100.0 * t_parse / total
    );
    println!(
        "| compensate + verify | {t_comp:.3} | {:.0} % |",
        100.0 * t_comp / total
    );
    println!(
        "| … of which IK (≈ {ik_us:.2} µs/call) | {ik_s:.3} | {:.0} % |",
        100.0 * ik_s / total
    );
    println!(
        "| … of which FK (≈ {fk_us:.2} µs/call) | {fk_s:.3} | {:.0} % |",
        100.0 * fk_s / total
    );
    println!(
        "| … of which uncertainty (≈ {unc_us:.2} µs/target) | {unc_s:.3} | {:.0} % |",
        100.0 * unc_s / total
    );
    println!(
        "| rewrite + write | {t_write:.3} | {:.0} % |",
        100.0 * t_write / total
    );
    println!(
        "| total (1 thread) | {total:.3} | {:.0} targets/s |",
        n as f64 / total
    );
    let r = &rows[1].1;
    let total_par = t_parse + r.t_par + t_write;
    println!(
        "| total ({} threads) | {total_par:.3} | {:.0} targets/s (compensation ×{:.2}) |",
        r.threads,
        n as f64 / total_par,
        t_comp / r.t_par
    );
    println!();
    println!(
        "| module | targets | confdata rewritten | mean iterations | 1 thread (targets/s) | {} threads (targets/s) |",
        r.threads
    );
    println!("|---|---:|---:|---:|---:|---:|");
    for (label, r) in &rows {
        let one = r.t_parse + r.t_comp + r.t_write;
        let par = r.t_parse + r.t_par + r.t_write;
        println!(
            "| {label} | {n} | {} | {:.2} | {:.0} | {:.0} |",
            r.conf_changed,
            r.iters as f64 / r.ok.max(1) as f64,
            n as f64 / one,
            n as f64 / par
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Timings of one module.
#[derive(Clone)]
struct Run {
    text_len: usize,
    t_parse: f64,
    t_comp: f64,
    t_par: f64,
    t_write: f64,
    threads: usize,
    ok: usize,
    iters: usize,
    conf_changed: usize,
}

fn run(dir: &std::path::Path, n: usize, tilt: f64, comp: &Compensator, unc: &Uncertainty) -> Run {
    let text = module(n, comp.ik(), tilt);
    let input = dir.join("big.mod");
    std::fs::write(&input, &text).unwrap();
    // RAPIDFIX_BENCH_KEEP=DIR keeps the generated modules there, to time or profile the
    // whole `rapidfix compensate` command on them.
    if let Some(keep) = std::env::var_os("RAPIDFIX_BENCH_KEEP") {
        let keep = std::path::PathBuf::from(keep);
        std::fs::create_dir_all(&keep).unwrap();
        let name = if tilt == 0.0 {
            "border.mod"
        } else {
            "tilted.mod"
        };
        std::fs::write(keep.join(name), &text).unwrap();
    }
    let t0 = Instant::now();
    let prog = rapid::read(&input).unwrap();
    let t_parse = t0.elapsed().as_secs_f64();
    // One thread for the figures, then all cores for the parallel speed-up.
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let t1 = Instant::now();
    let report =
        one.install(|| compensate_program(&prog, &[], comp, Some(unc), &ProgramOptions::default()));
    let t_comp = t1.elapsed().as_secs_f64();
    let threads = rayon::current_num_threads();
    let t = Instant::now();
    let par = compensate_program(&prog, &[], comp, Some(unc), &ProgramOptions::default());
    let t_par = t.elapsed().as_secs_f64();
    assert_eq!(
        par.edits, report.edits,
        "parallel result equals the serial one"
    );
    let t2 = Instant::now();
    let bytes = prog.rewrite_lists(&report.edits).unwrap();
    rapidfix::fsutil::write_atomic(&dir.join("big.compensated.mod"), &bytes).unwrap();
    let t_write = t2.elapsed().as_secs_f64();
    let ok = report
        .targets
        .iter()
        .filter(|t| t.status == Status::Compensated)
        .count();
    let iters: usize = report.targets.iter().filter_map(|t| t.iterations).sum();
    let conf_changed = report.targets.iter().filter(|t| t.conf_changed).count();
    Run {
        text_len: text.len(),
        t_parse,
        t_comp,
        t_par,
        t_write,
        threads,
        ok,
        iters,
        conf_changed,
    }
}
