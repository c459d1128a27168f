//! The generated module of the compensation benchmark (`benches/compensation.rs`), shared with
//! `tests/compensation_golden.rs`, which pins the bytes compensated from it: one generator, so
//! the two cannot drift apart.

use nalgebra::Vector3;
use rapidfix::ik::Ik;
use rapidfix::kinematics::Pose;
use std::fmt::Write as _;

/// A module of `n` inline MoveL targets on a grid, the tool pointing down turned by `tilt_rad`
/// (0: straight down, which puts axes 4 and 6 on a quadrant border at every target).
pub fn module(n: usize, ik: &Ik, tilt_rad: f64) -> String {
    let tool = Pose::from_xyz_zyx(Vector3::new(0.0, 0.0, 130.0), 0.0, 0.0, 0.0);
    let mut s = String::from(
        "MODULE Big\r\n  PERS tooldata tSpindle:=[TRUE,[[0,0,130],[1,0,0,0]],[2,[0,0,80],[1,0,0,0],0,0,0]];\r\n  PROC main()\r\n",
    );
    let side = (n as f64).sqrt().ceil() as usize;
    let mut hint = [0.0, 0.2, 0.1, 0.0, 1.0, 0.0];
    for k in 0..n {
        let (i, j) = (k % side, k / side);
        let x = 350.0 + 300.0 * i as f64 / side as f64;
        let y = -150.0 + 300.0 * j as f64 / side as f64;
        let z = 150.0 + 20.0 * (x / 50.0).sin();
        let p = Pose::from_xyz_zyx(
            Vector3::new(x, y, z),
            0.8 * tilt_rad,
            std::f64::consts::PI - tilt_rad,
            0.5 * tilt_rad,
        );
        let sol = ik
            .nearest(&p.compose(&tool.inverse()), &hint)
            .expect("reachable");
        hint = sol.q;
        let c = ik.confdata(&sol.q).expect("confdata");
        let q = p.quaternion();
        let _ = write!(
            s,
            "    MoveL [[{x:.3},{y:.3},{z:.3}],[{:.8},{:.8},{:.8},{:.8}],[{},{},{},{}],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], v200, z1, tSpindle;\r\n",
            q[0], q[1], q[2], q[3], c.cf1, c.cf4, c.cf6, c.cfx
        );
    }
    s.push_str("  ENDPROC\r\nENDMODULE\r\n");
    s
}
