//! IK and FK throughput of the nominal IRB 140 (issue 15), the rapidfix side of the
//! roboticstoolbox-python comparison in `benches/peers/run.sh`.
//!
//! Run: `cargo bench --bench ik_fk [N]` (N random joint vectors within the limits, seed 1,
//! default 200,000). One thread. Prints one `name value` line per figure (per second rates),
//! which `benches/peers/run.sh` reads:
//! - `fk_per_s`: [`Ik::fk_flange`] (the closed-form tool0 chain);
//! - `model_fk_per_s`: [`rapidfix::kinematics::Model::flange_pose`] (the general op-by-op chain);
//! - `ik_branch_per_s`: [`Ik::nearest_on_branch`], the branch of the pose (what the
//!   compensation loop calls first);
//! - `ik_all_per_s`: [`Ik::nearest`], all eight arm solutions then the nearest.
//!
//! It also checks every solution: the FK of the IK joints reproduces the pose to 1e-6 mm.

use rapidfix::ik::Ik;
use rapidfix::robots;
use rapidfix::simulation::Simulator;
use std::hint::black_box;
use std::time::Instant;

fn rate(n: usize, f: impl FnOnce()) -> f64 {
    let t = Instant::now();
    f();
    n as f64 / t.elapsed().as_secs_f64()
}

fn main() {
    let n: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(200_000);
    let m = robots::irb140();
    let ik = Ik::from_model(&m).expect("IRB 140 IK");
    let qs = Simulator::new(1).random_joints(&m, n);
    let poses: Vec<_> = qs.iter().map(|q| ik.fk_flange(q)).collect();
    let branches: Vec<i32> = qs
        .iter()
        .map(|q| ik.confdata(q).map(|c| c.cfx).unwrap_or(0))
        .collect();
    let mut best = [0.0f64; 4];
    for _ in 0..3 {
        let fk = rate(n, || {
            for q in &qs {
                black_box(ik.fk_flange(black_box(q)));
            }
        });
        let mfk = rate(n, || {
            for q in &qs {
                black_box(m.flange_pose(&m.nominal, black_box(q)));
            }
        });
        let mut worst = 0.0f64;
        let ikb = rate(n, || {
            for ((p, q), b) in poses.iter().zip(&qs).zip(&branches) {
                if let Ok(s) = ik.nearest_on_branch(black_box(p), *b, q) {
                    worst = worst.max((ik.fk_flange(&s.q).t - p.t).norm());
                }
            }
        });
        let ika = rate(n, || {
            for (p, q) in poses.iter().zip(&qs) {
                if let Ok(s) = ik.nearest(black_box(p), q) {
                    worst = worst.max((ik.fk_flange(&s.q).t - p.t).norm());
                }
            }
        });
        assert!(worst < 1e-6, "IK round trip {worst} mm");
        for (b, v) in best.iter_mut().zip([fk, mfk, ikb, ika]) {
            *b = b.max(v);
        }
    }
    println!("poses {n}");
    println!("fk_per_s {:.0}", best[0]);
    println!("model_fk_per_s {:.0}", best[1]);
    println!("ik_branch_per_s {:.0}", best[2]);
    println!("ik_all_per_s {:.0}", best[3]);
}
