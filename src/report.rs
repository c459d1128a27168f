//! Plain-text reports of a calibration: the Table 4.1-style identifiability table, the
//! parameters next to nominal (and truth), residuals and validation figures. Units are in every
//! heading: mm for lengths and errors, rad for angles.
//!
//! The submodules build report *directories*: a self-contained HTML page with SVG charts and
//! the data behind every chart as CSV ([`html`], [`charts`]), for a calibration
//! ([`calibration`]), a compensation ([`compensation`]) and the Monte Carlo studies
//! ([`study`]).

pub mod calibration;
pub mod charts;
pub mod compensation;
pub mod html;
pub mod study;

use crate::calibration::Calibration;
use crate::stats::ErrorStats;
use std::fmt::Write as _;

/// The identifiability table: one row per removal step.
pub fn identifiability_table(cal: &Calibration) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Identifiability analysis (columns scaled by 1/max|dp/dp_i|, SVD; remove until k < 100; k = inf: exactly redundant)"
    );
    let _ = writeln!(
        s,
        "{:>7}  {:>10}  {:>6}  {:<24}  {:>9}  {:>9}  removed",
        "params", "k", "LM it", "LM termination", "mean mm", "max mm"
    );
    for r in &cal.table {
        let it = r
            .lm_iterations
            .map(|i| i.to_string())
            .unwrap_or_else(|| "-".into());
        let term = match (r.termination, r.null_directions_ignored) {
            (Some(t), Some(n)) if n > 0 => format!("{t}, {n} null dir."),
            (Some(t), _) => t.to_string(),
            _ => "-".into(),
        };
        let (mean, max) = r
            .residual
            .map(|e| (format!("{:.4}", e.mean_mm), format!("{:.4}", e.max_mm)))
            .unwrap_or_else(|| ("-".into(), "-".into()));
        let _ = writeln!(
            s,
            "{:>7}  {:>10.3e}  {:>6}  {:<24}  {:>9}  {:>9}  {}",
            r.n_params,
            r.k,
            it,
            term,
            mean,
            max,
            r.removed.as_deref().unwrap_or("—")
        );
    }
    if cal
        .table
        .iter()
        .any(|r| r.null_directions_ignored.is_some_and(|n| n > 0))
    {
        let _ = writeln!(
            s,
            "N null dir.: the run's steps ignored N null directions of the scaled Jacobian (singular values below {:e} of the largest: exact redundancies)",
            crate::calibration::TABLE_NULL_REL_TOL
        );
    }
    if !cal.analysis.no_effect.is_empty() {
        let names: Vec<&str> = cal
            .analysis
            .no_effect
            .iter()
            .map(|&i| cal.param_name(i))
            .collect();
        let _ = writeln!(
            s,
            "Parameters with no effect on the measured point (not identified): {}",
            names.join(", ")
        );
    }
    s
}

/// Identified parameters next to nominal, with standard deviations and (optionally) the truth.
/// Base parameters include the measuring device's registration.
pub fn parameter_table(cal: &Calibration, truth: Option<&[f64]>) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Parameters (lengths mm, angles rad; base = device frame ← robot base)"
    );
    let _ = write!(
        s,
        "{:<9} {:>14} {:>14} {:>12} {:>10}",
        "param", "nominal", "identified", "deviation", "std dev"
    );
    if truth.is_some() {
        let _ = write!(s, " {:>14} {:>11}", "truth", "id − truth");
    }
    s.push('\n');
    let names: Vec<&str> = (0..cal.params.len()).map(|i| cal.param_name(i)).collect();
    for (i, name) in names.into_iter().enumerate() {
        let free_pos = cal.reduced.free.iter().position(|&p| p == i);
        let sd = match (free_pos, &cal.reduced.std_dev) {
            (Some(k), Some(sd)) => format!("{:.2e}", sd[k]),
            (Some(_), None) => "?".into(),
            (None, _) => "removed".into(),
        };
        let nominal = cal.registered_nominal[i];
        let _ = write!(
            s,
            "{:<9} {:>14.6} {:>14.6} {:>12.6} {:>10}",
            name,
            nominal,
            cal.params[i],
            cal.params[i] - nominal,
            sd
        );
        if let Some(t) = truth.filter(|t| i < t.len()) {
            let _ = write!(s, " {:>14.6} {:>11.6}", t[i], cal.params[i] - t[i]);
        }
        s.push('\n');
    }
    s
}

/// `mean / rms / max` on one line, mm.
pub fn stats_line(label: &str, e: &ErrorStats) -> String {
    format!(
        "{label:<52} mean {:>7.4} mm   rms {:>7.4} mm   max {:>7.4} mm   (n = {})",
        e.mean_mm, e.rms_mm, e.max_mm, e.n
    )
}

/// Per-iteration residuals of the final LM run (Fig. 4.8).
pub fn lm_history(cal: &Calibration) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Levenberg-Marquardt on the reduced model ({} parameters): {} after {} iterations",
        cal.reduced.free.len(),
        cal.reduced.termination,
        cal.reduced.iterations
    );
    let _ = writeln!(
        s,
        "{:>5}  {:>9}  {:>9}  {:>9}  {:>9}",
        "iter", "mean mm", "max mm", "std mm", "mu"
    );
    for h in &cal.reduced.history {
        let _ = writeln!(
            s,
            "{:>5}  {:>9.4}  {:>9.4}  {:>9.4}  {:>9.1e}",
            h.iteration, h.error.mean_mm, h.error.max_mm, h.error.std_mm, h.mu
        );
    }
    s
}
