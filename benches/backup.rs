//! Whole commands on a generated 50 MB controller backup (issue 14's performance line):
//! `rapidfix targets BACKUP`, `rapidfix check BACKUP --robot irb140` and `rapidfix compensate
//! BACKUP --out-dir DIR --calibration FILE --allow-partial`, each timed as the user runs it
//! (process start to exit; median of 3) with its peak RSS (`/usr/bin/time`, when present).
//!
//! The backup is laid out like the real ones in `../shared/backups`: `RAPID/TASK1/PROGMOD/*.mod`
//! (data modules declaring the robtargets, path modules moving to them by name, a main
//! module), `RAPID/TASK1/SYSMOD/user.sys` (the tool and work object), `SYSPAR/MOC.cfg` naming an
//! IRB 140 (`ROB1_140_0.81_6`, not calibrated by ABB) and `BACKINFO/backinfo.txt`.
//!
//! Run: `cargo bench --bench backup` (`RAPIDFIX_BENCH_MB` sets another size,
//! `RAPIDFIX_BENCH_KEEP=1` keeps the generated backup).

use nalgebra::Vector3;
use rapidfix::ik::Ik;
use rapidfix::kinematics::Pose;
use std::fmt::Write as _;
use std::path::Path;
use std::process::Command;
use std::time::Instant;

const MOC: &str = "MOC:CFG_1.0:6:0::\n#\nROBOT:\n\n      -name \"ROB_1\" -use_robot_serial_number \"rob_1\"\\\n      -use_robot_type \"ROB1_140_0.81_6\" -use_robot_calib \"r1_uncalib\"\\\n      -use_joint_0 \"rob1_1\" -use_joint_1 \"rob1_2\" -use_joint_2 \"rob1_3\"\\\n      -use_joint_3 \"rob1_4\" -use_joint_4 \"rob1_5\" -use_joint_5 \"rob1_6\"\n";

/// Writes the backup under `root`; returns (bytes of modules, robtargets).
fn generate(root: &Path, mb: f64) -> (usize, usize) {
    let ik = Ik::from_model(&rapidfix::robots::irb140()).unwrap();
    let task = root.join("RAPID/TASK1");
    for d in ["PROGMOD", "SYSMOD"] {
        std::fs::create_dir_all(task.join(d)).unwrap();
    }
    std::fs::create_dir_all(root.join("SYSPAR")).unwrap();
    std::fs::create_dir_all(root.join("BACKINFO")).unwrap();
    std::fs::write(root.join("SYSPAR/MOC.cfg"), MOC).unwrap();
    std::fs::write(
        root.join("BACKINFO/backinfo.txt"),
        ">>SYSTEM_ID:\r\nbench\r\n\r\n>>PRODUCTS_ID:\r\nRobotWare 6.13\r\n",
    )
    .unwrap();
    let user = "MODULE user(SYSMODULE)\r\n  PERS tooldata tGrip:=[TRUE,[[0,0,130],[1,0,0,0]],[2,[0,0,80],[1,0,0,0],0,0,0]];\r\n  PERS wobjdata wTable:=[FALSE,TRUE,\"\",[[450,0,0],[1,0,0,0]],[[0,0,0],[1,0,0,0]]];\r\nENDMODULE\r\n";
    std::fs::write(task.join("SYSMOD/user.sys"), user).unwrap();
    let mut bytes = user.len();
    let tool = Pose::from_xyz_zyx(Vector3::new(0.0, 0.0, 130.0), 0.0, 0.0, 0.0);
    let wobj = Pose::from_xyz_zyx(Vector3::new(450.0, 0.0, 0.0), 0.0, 0.0, 0.0);
    // About 190 bytes per target: its declaration and its move.
    let n = (mb * 1e6 / 190.0) as usize;
    let per_module = 20_000;
    let modules = n.div_ceil(per_module);
    let side = (n as f64).sqrt().ceil() as usize;
    let mut hint = [0.0, 0.2, 0.1, 0.0, 1.0, 0.0];
    let mut main = String::from("MODULE MainModule\r\n  PROC main()\r\n");
    for m in 0..modules {
        let mut data = format!("MODULE Data{m}\r\n");
        let mut path = format!("MODULE Path{m}\r\n  PROC path{m}()\r\n");
        for k in m * per_module..((m + 1) * per_module).min(n) {
            let (i, j) = (k % side, k / side);
            let x = -100.0 + 300.0 * i as f64 / side as f64;
            let y = -150.0 + 300.0 * j as f64 / side as f64;
            let z = 150.0 + 20.0 * (x / 50.0).sin();
            let tilt = 0.3;
            let p = Pose::from_xyz_zyx(
                Vector3::new(x, y, z),
                0.8 * tilt,
                std::f64::consts::PI - tilt,
                0.5 * tilt,
            );
            let flange = wobj.compose(&p).compose(&tool.inverse());
            let sol = ik.nearest(&flange, &hint).expect("reachable");
            hint = sol.q;
            let c = ik.confdata(&sol.q).expect("confdata");
            let q = p.quaternion();
            let _ = write!(
                data,
                "  CONST robtarget p{k}:=[[{x:.3},{y:.3},{z:.3}],[{:.8},{:.8},{:.8},{:.8}],[{},{},{},{}],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]];\r\n",
                q[0], q[1], q[2], q[3], c.cf1, c.cf4, c.cf6, c.cfx
            );
            let _ = write!(path, "    MoveL p{k},v200,z1,tGrip\\WObj:=wTable;\r\n");
        }
        data.push_str("ENDMODULE\r\n");
        path.push_str("  ENDPROC\r\nENDMODULE\r\n");
        let _ = write!(main, "    path{m};\r\n");
        bytes += data.len() + path.len();
        std::fs::write(task.join(format!("PROGMOD/Data{m}.mod")), data).unwrap();
        std::fs::write(task.join(format!("PROGMOD/Path{m}.mod")), path).unwrap();
    }
    main.push_str("  ENDPROC\r\nENDMODULE\r\n");
    bytes += main.len();
    std::fs::write(task.join("PROGMOD/MainModule.mod"), main).unwrap();
    (bytes, n)
}

/// The `rapidfix` of this build, or `RAPIDFIX_BENCH_BIN` (another build, for before/after).
fn binary() -> String {
    std::env::var("RAPIDFIX_BENCH_BIN").unwrap_or_else(|_| env!("CARGO_BIN_EXE_rapidfix").into())
}

/// Runs `rapidfix ARGS` in `dir`: wall seconds and peak RSS (KiB) when `/usr/bin/time` exists.
fn run(dir: &Path, args: &[&str]) -> (f64, Option<u64>) {
    let bin = binary();
    let timed = Path::new("/usr/bin/time").exists();
    let mut cmd = if timed {
        let mut c = Command::new("/usr/bin/time");
        c.args(["-f", "maxrss_kb=%M", &bin]);
        c
    } else {
        Command::new(bin)
    };
    cmd.current_dir(dir).args(args);
    let t = Instant::now();
    let out = cmd.output().expect("runs");
    let secs = t.elapsed().as_secs_f64();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        matches!(out.status.code(), Some(0 | 3)),
        "rapidfix {args:?}: {}",
        stderr.lines().rev().take(5).collect::<Vec<_>>().join("\n")
    );
    let rss = stderr
        .lines()
        .rev()
        .find_map(|l| l.strip_prefix("maxrss_kb="))
        .and_then(|v| v.trim().parse().ok());
    (secs, rss)
}

fn main() {
    let mb: f64 = std::env::var("RAPIDFIX_BENCH_MB")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(50.0);
    let tmp = std::env::temp_dir().join(format!("rapidfix-backup-bench-{}", std::process::id()));
    let root = tmp.join("BACKUP");
    std::fs::create_dir_all(&root).unwrap();
    let t = Instant::now();
    let (bytes, n) = generate(&root, mb);
    println!(
        "generated backup: {:.1} MB of modules, {n} robtargets in {} modules ({:.1} s)",
        bytes as f64 / 1e6,
        std::fs::read_dir(root.join("RAPID/TASK1/PROGMOD"))
            .unwrap()
            .count()
            + 1,
        t.elapsed().as_secs_f64()
    );
    let (code, _) = (
        Command::new(binary())
            .current_dir(&tmp)
            .args(["calibrate", "-o", "cal.json"])
            .output()
            .expect("calibrate")
            .status,
        (),
    );
    assert!(code.success(), "calibrate");
    let cases: [(&str, Vec<&str>); 3] = [
        ("targets BACKUP", vec!["targets", "BACKUP"]),
        (
            "check BACKUP --robot irb140",
            vec!["check", "BACKUP", "--robot", "irb140"],
        ),
        (
            "compensate BACKUP --out-dir OUT --calibration cal.json --allow-partial",
            vec![
                "compensate",
                "BACKUP",
                "--out-dir",
                "OUT",
                "--calibration",
                "cal.json",
                "--allow-partial",
            ],
        ),
    ];
    println!(
        "| command | wall (s), median of 3 | runs (s) | peak RSS (MB) | peak RSS / module bytes |"
    );
    println!("|---|---:|---|---:|---:|");
    for (label, args) in &cases {
        let mut runs = Vec::new();
        let mut rss = None;
        for _ in 0..3 {
            let _ = std::fs::remove_dir_all(tmp.join("OUT"));
            let (s, r) = run(&tmp, args);
            runs.push(s);
            rss = rss.max(r);
        }
        let mut sorted = runs.clone();
        sorted.sort_by(f64::total_cmp);
        let (rss_mb, ratio) = match rss {
            Some(kb) => (
                format!("{:.0}", kb as f64 / 1024.0),
                format!("{:.2}×", kb as f64 * 1024.0 / bytes as f64),
            ),
            None => ("-".into(), "-".into()),
        };
        println!(
            "| `{label}` | {:.2} | {} | {rss_mb} | {ratio} |",
            sorted[1],
            runs.iter()
                .map(|s| format!("{s:.2}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    // RAPIDFIX_BENCH_KEEP=1 keeps the generated backup (to profile a command on it).
    if std::env::var_os("RAPIDFIX_BENCH_KEEP").is_some() {
        println!("kept {}", root.display());
    } else {
        let _ = std::fs::remove_dir_all(&tmp);
    }
}
