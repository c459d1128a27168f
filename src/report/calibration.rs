//! The report directory of a calibration (`rapidfix calibrate --report DIR`): the thesis's
//! Table 4.1 and Figures 4.1, 4.2, 4.6, 4.7, 4.8 from this run, the identified parameters next
//! to nominal with their standard deviations, and — for simulated data — the true error on
//! fresh validation poses.
//!
//! | file | content |
//! |---|---|
//! | `table_4_1.csv` | identifiability table: params, k, LM iterations, residuals, removed |
//! | `fig_4_1_condition_number.csv` | k vs number of parameters |
//! | `fig_4_2_lm_iterations.csv` | LM iterations vs number of parameters |
//! | `fig_4_6_point_deviation.csv` | per-point TCP deviation before / after, mm |
//! | `fig_4_7_histogram.csv` | histogram of the deviations after calibration |
//! | `fig_4_8_lm_history.csv` | mean / max / std error per LM iteration, mm |
//! | `parameters.csv` | nominal, identified, deviation, std dev (and truth), mm / rad |
//! | `parameter_deviation_{mm,mrad}.csv` | the plotted deviations |
//! | `validation.csv`, `validation_histogram.csv` | true error on fresh poses (simulated data) |
//! | `summary.json` | all headline numbers |

use super::charts::{Chart, Legend, Series, Style, histogram_table};
use super::html::{Block, Report, Section, Table, Value};
use crate::calibration::{Calibration, HeldOut, PoseData, fold_into_base, row_errors};
use crate::kinematics::{Model, Pose};
use crate::stats::ErrorStats;
use serde_json::json;

/// The true robot of simulated data, for the validation section.
#[derive(Debug, Clone, Copy)]
pub struct Truth<'a> {
    /// The true robot's model (it may differ from the identified one).
    pub model: &'a Model,
    /// Its parameters (robot world frame).
    pub params: &'a [f64],
    /// The measuring device's pose in the robot world.
    pub device: Pose,
    /// Fresh validation poses, rad.
    pub validation: &'a [[f64; 6]],
    /// Where the truth comes from (`Table 3.5`, a file name).
    pub label: &'a str,
}

/// What the calibration report is made of.
#[derive(Debug, Clone)]
pub struct CalibrationInput<'a> {
    /// The result.
    pub cal: &'a Calibration,
    /// The training measurements (positions, orientations, reflectors).
    pub data: PoseData<'a>,
    /// Where the data comes from.
    pub source: &'a str,
    /// The true robot, for simulated data.
    pub truth: Option<Truth<'a>>,
    /// Held-out figures of the pipeline (hold-out, validation file, folds, truth).
    pub held_out: Option<&'a HeldOut>,
    /// Outlier rows: name (file:line) and residual, mm.
    pub outliers: Vec<(String, f64)>,
}

/// Distances `|FK(params, q) − device⁻¹·FK_true(q)|` on the given poses, mm.
pub fn true_distances(model: &Model, params: &[f64], truth: &Truth<'_>) -> Vec<f64> {
    let inv = truth.device.inverse();
    truth
        .validation
        .iter()
        .map(|q| {
            (model.fk(params, q).t - inv.transform_point(&truth.model.fk(truth.params, q).t)).norm()
        })
        .collect()
}

fn stats_row(t: &mut Table, label: &str, e: &ErrorStats) {
    t.push(vec![
        label.into(),
        e.n.into(),
        e.mean_mm.into(),
        e.rms_mm.into(),
        e.std_mm.into(),
        e.max_mm.into(),
    ]);
}

fn stats_table() -> Table {
    Table::new(&["quantity", "n", "mean_mm", "rms_mm", "std_mm", "max_mm"])
}

/// Builds the report of a calibration.
pub fn calibration_report(inp: &CalibrationInput<'_>) -> Report {
    let cal = inp.cal;
    let m = &cal.model;
    let names = &m.param_names;
    let removed: Vec<&str> = cal
        .analysis
        .removed
        .iter()
        .map(|&i| cal.param_name(i))
        .collect();
    let after = cal.reduced.final_error();
    let mut sections = Vec::new();
    let mut summary = json!({
        "model": m.name,
        "poses": inp.data.len(),
        "distinct_poses": cal.distinct_poses,
        "unidentified": cal.unidentified,
        "pose_notes": cal.pose_notes,
        "held_out": inp.held_out,
        "outliers": inp.outliers.iter().map(|(r, d)| json!({"row": r, "residual_mm": d})).collect::<Vec<_>>(),
        "source": inp.source,
        "parameters": m.n_params(),
        "identified": cal.reduced.free.len(),
        "removed": removed,
        "condition_number": cal.analysis.final_k,
        "lm_iterations": cal.reduced.iterations,
        "lm_termination": cal.reduced.termination,
        "residual_before_mm": cal.before,
        "residual_after_mm": after,
        "warnings": cal.warnings,
    });

    // Overview.
    let mut overview = stats_table();
    stats_row(
        &mut overview,
        "residual before (nominal, registered to the device)",
        &cal.before,
    );
    stats_row(&mut overview, "residual after calibration", &after);
    let mut blocks = vec![
        Block::Para(format!(
            "Model {} ({} parameters), {} poses from {}. The identifiability analysis removed {} ({}); the remaining {} parameters have condition number k = {} (scaled Jacobian). Levenberg-Marquardt on them: {} after {} iterations.",
            m.name,
            m.n_params(),
            inp.data.len(),
            inp.source,
            removed.len(),
            if removed.is_empty() {
                "nothing".to_string()
            } else {
                removed.join(", ")
            },
            cal.reduced.free.len(),
            Value::Num(cal.analysis.final_k).display(),
            cal.reduced.termination,
            cal.reduced.iterations
        )),
        Block::Table {
            caption: "Residuals against the measurements (3-D distance, mm)".into(),
            table: overview,
            file: "residuals.csv".into(),
        },
    ];
    if !cal.unidentified.is_empty() {
        let mut items: Vec<String> = cal
            .unidentified
            .iter()
            .map(|u| format!("{}: {}; keeps the {} value", u.param, u.reason, u.held_at))
            .collect();
        items.extend(cal.pose_notes.iter().map(|n| format!("note: {n}")));
        blocks.push(Block::Para(
            "What these poses cannot determine (parameters not identified):".into(),
        ));
        blocks.push(Block::List(items));
    }
    if let Some(h) = inp.held_out {
        let mut ht = stats_table();
        for (label, e) in [
            ("before calibration (nominal model)", &h.before_nominal),
            ("registration only (nominal model)", &h.registration_only),
            ("base + tool only", &h.base_tool),
            ("after calibration", &Some(h.after)),
            ("unreduced model", &h.after_unreduced),
        ] {
            if let Some(e) = e {
                stats_row(&mut ht, label, &e.position);
            }
        }
        blocks.push(Block::Table {
            caption: format!("Held-out accuracy: {} (3-D distance, mm)", h.kind),
            table: ht,
            file: "held_out.csv".into(),
        });
    }
    if !inp.outliers.is_empty() {
        blocks.push(Block::List(
            inp.outliers
                .iter()
                .map(|(r, d)| format!("outlier: {r}: residual {d:.3} mm"))
                .collect(),
        ));
    }
    if !cal.warnings.is_empty() {
        blocks.push(Block::List(
            cal.warnings
                .iter()
                .map(|w| format!("warning: {w}"))
                .collect(),
        ));
    }
    sections.push(Section {
        heading: "Overview".into(),
        blocks,
    });

    // Table 4.1, Fig. 4.1, Fig. 4.2.
    let mut t41 = Table::new(&[
        "n_params",
        "k",
        "lm_iterations",
        "lm_termination",
        "residual_mean_mm",
        "residual_max_mm",
        "removed",
    ]);
    // Infinite k (exactly redundant) is drawn as a separate marker at a level above every
    // finite k, so the chart shows every step; the CSV says where it is drawn.
    let finite_max = cal
        .table
        .iter()
        .map(|r| r.k)
        .filter(|k| k.is_finite())
        .fold(1.0, f64::max);
    let inf_level = 10f64.powf((finite_max.log10() + 1.0).ceil().max(17.0));
    let mut f41 = Table::new(&["n_params", "k", "k_infinite_drawn_at"]);
    let mut f42 = Table::new(&["n_params", "lm_iterations"]);
    for r in &cal.table {
        t41.push(vec![
            r.n_params.into(),
            r.k.into(),
            r.lm_iterations.into(),
            r.termination.map(|t| t.to_string()).into(),
            r.residual.map(|e| e.mean_mm).into(),
            r.residual.map(|e| e.max_mm).into(),
            r.removed.clone().unwrap_or_else(|| "—".into()).into(),
        ]);
        f41.push(vec![
            r.n_params.into(),
            r.k.into(),
            r.k.is_infinite().then_some(inf_level).into(),
        ]);
        f42.push(vec![r.n_params.into(), r.lm_iterations.into()]);
    }
    let n_inf = cal.table.iter().filter(|r| r.k.is_infinite()).count();
    let mut blocks = vec![
        Block::Para(
            "Columns of the position Jacobian scaled by 1/max|∂p/∂p_i| (mm, rad), SVD, k = s_1/s_r; while k > 100 the parameter with the largest entry of the last right-singular vector is removed (SPEC §4). k = ∞ means exactly redundant (a zero singular value of the analytic Jacobian; the thesis's 1e9–1e26 are rounding noise of a numeric one).".into(),
        ),
        Block::Table {
            caption: "Table 4.1 — identifiability analysis, one row per removal step".into(),
            table: t41,
            file: "table_4_1.csv".into(),
        },
        Block::Figure {
            chart: Chart::lines(
                "Fig. 4.1 — condition number k vs number of parameters",
                "n_params",
                "number of identified parameters",
                "condition number k (log scale)",
                vec![
                    Series::new("k", "k of the scaled Jacobian"),
                    Series::new(
                        "k_infinite_drawn_at",
                        &format!("k = ∞ (exactly redundant), drawn at {}", super::html::fmt_sig(inf_level)),
                    )
                    .style(Style::Points),
                ],
            )
            .log_y()
            .legend(Legend::LowerRight),
            data: f41,
            file: "fig_4_1_condition_number.csv".into(),
            caption: if n_inf > 0 {
                format!(
                    "{n_inf} step(s) have k = ∞ (exactly redundant parameters): drawn as separate markers at {}, in the CSV as inf.", super::html::fmt_sig(inf_level)
                )
            } else {
                "Condition number at every removal step.".into()
            },
        },
    ];
    if cal.table.iter().any(|r| r.lm_iterations.is_some()) {
        blocks.push(Block::Figure {
            chart: Chart::bars(
                "Fig. 4.2 — Levenberg-Marquardt iterations vs number of parameters",
                "n_params",
                "number of identified parameters",
                "LM iterations (accepted steps)",
                vec![Series::new("lm_iterations", "LM iterations")],
            ),
            data: f42,
            file: "fig_4_2_lm_iterations.csv".into(),
            caption: format!(
                "Models with exact redundancies creep along their null space (the cost still falls slowly) up to the iteration limit, unless the cost stalls first (less than a relative 1e-9 over 3 iterations) ({}).",
                cal.table
                    .first()
                    .and_then(|r| r.lm_iterations)
                    .map(|i| format!("{i} iterations with all parameters"))
                    .unwrap_or_else(|| "LM was run on the reduced model only".into())
            ),
        });
    }
    sections.push(Section {
        heading: "Identifiability (Table 4.1, Fig. 4.1–4.2)".into(),
        blocks,
    });

    // Fig. 4.6–4.8.
    let dev = |params: &[f64]| -> Vec<f64> {
        row_errors(cal, params, &inp.data)
            .map(|(p, _)| p)
            .unwrap_or_default()
    };
    let before_d = dev(&cal.registered_nominal);
    let after_d = dev(&cal.params);
    let mut f46 = Table::new(&["point", "before_mm", "after_mm"]);
    for (i, (b, a)) in before_d.iter().zip(&after_d).enumerate() {
        f46.push(vec![(i + 1).into(), (*b).into(), (*a).into()]);
    }
    let s46 = vec![
        Series::new("before_mm", "before (nominal, registered)"),
        Series::new("after_mm", "after calibration"),
    ];
    let chart46 = if after_d.len() <= 80 {
        Chart::bars(
            "Fig. 4.6 — TCP deviation per measured point",
            "point",
            "measured point (pose number)",
            "|measured − predicted| (mm)",
            s46,
        )
    } else {
        Chart::lines(
            "Fig. 4.6 — TCP deviation per measured point",
            "point",
            "measured point (pose number)",
            "|measured − predicted| (mm)",
            s46.into_iter().map(|s| s.style(Style::Points)).collect(),
        )
    };
    let (f47, width) = histogram_table("lo_mm", "hi_mm", &[("count_after", &after_d)], 14);
    let mut f48 = Table::new(&["iteration", "mean_mm", "max_mm", "std_mm", "mu"]);
    for h in &cal.reduced.history {
        f48.push(vec![
            h.iteration.into(),
            h.error.mean_mm.into(),
            h.error.max_mm.into(),
            h.error.std_mm.into(),
            h.mu.into(),
        ]);
    }
    let mode = f47
        .rows
        .iter()
        .max_by(|a, b| {
            let (x, y) = (a[2].num().unwrap_or(0.0), b[2].num().unwrap_or(0.0));
            x.total_cmp(&y)
        })
        .and_then(|r| Some((r[0].num()?, r[1].num()?)));
    sections.push(Section {
        heading: "Residuals (Fig. 4.6–4.8)".into(),
        blocks: vec![
            Block::Figure {
                chart: chart46,
                data: f46,
                file: "fig_4_6_point_deviation.csv".into(),
                caption: "3-D distance between each measured point and the model's prediction, before (nominal model with only the device registration) and after calibration.".into(),
            },
            Block::Figure {
                chart: Chart::histogram(
                    "Fig. 4.7 — histogram of the deviations after calibration",
                    "lo_mm",
                    "hi_mm",
                    "|measured − predicted| (mm)",
                    vec![Series::new("count_after", "after calibration")],
                ),
                data: f47,
                file: "fig_4_7_histogram.csv".into(),
                caption: format!(
                    "Bins of {width} mm; range {:.3}–{:.3} mm{}.",
                    after.n.min(1) as f64 * after_d.iter().copied().fold(f64::INFINITY, f64::min),
                    after.max_mm,
                    mode.map(|(a, b)| format!(", most frequent bin {a}–{b} mm"))
                        .unwrap_or_default()
                ),
            },
            Block::Figure {
                chart: Chart::lines(
                    "Fig. 4.8 — TCP error per Levenberg-Marquardt iteration (reduced model)",
                    "iteration",
                    "LM iteration (0 = start: nominal, registered)",
                    "error against the measurements (mm)",
                    vec![
                        Series::new("mean_mm", "mean"),
                        Series::new("max_mm", "max"),
                        Series::new("std_mm", "std"),
                    ],
                ),
                data: f48,
                file: "fig_4_8_lm_history.csv".into(),
                caption: format!(
                    "{} on {} parameters: {} after {} iterations.",
                    "Levenberg-Marquardt",
                    cal.reduced.free.len(),
                    cal.reduced.termination,
                    cal.reduced.iterations
                ),
            },
        ],
    });

    // Parameters.
    let truth_dev: Option<Vec<f64>> = inp.truth.and_then(|t| {
        (t.model.param_names == *names)
            .then(|| fold_into_base(m, &t.device.inverse(), t.params).ok())
            .flatten()
    });
    let mut cols = vec![
        "param",
        "unit",
        "nominal",
        "identified",
        "deviation",
        "std_dev",
        "status",
    ];
    if truth_dev.is_some() {
        cols.extend(["truth", "identified_minus_truth"]);
    }
    let mut pt = Table::new(&cols);
    let mut dev_mm = Table::new(&["param", "deviation_mm", "std_dev_mm", "truth_deviation_mm"]);
    let mut dev_mrad = Table::new(&[
        "param",
        "deviation_mrad",
        "std_dev_mrad",
        "truth_deviation_mrad",
    ]);
    for (i, name) in names.iter().enumerate() {
        let free_pos = cal.reduced.free.iter().position(|&p| p == i);
        let sd = match (free_pos, &cal.reduced.std_dev) {
            (Some(k), Some(sd)) => Some(sd[k]),
            _ => None,
        };
        let status = if free_pos.is_some() {
            "identified"
        } else if cal.analysis.no_effect.contains(&i) {
            "no effect (not identified)"
        } else {
            "removed (kept nominal)"
        };
        let nominal = cal.registered_nominal[i];
        let value = cal.params[i];
        let length = m.is_length(i);
        let mut row: Vec<Value> = vec![
            name.as_str().into(),
            if length { "mm" } else { "rad" }.into(),
            nominal.into(),
            value.into(),
            (value - nominal).into(),
            sd.into(),
            status.into(),
        ];
        if let Some(t) = &truth_dev {
            row.push(t[i].into());
            row.push((value - t[i]).into());
        }
        pt.push(row);
        if free_pos.is_some() {
            let f = if length { 1.0 } else { 1e3 };
            let r = vec![
                name.as_str().into(),
                (f * (value - nominal)).into(),
                sd.map(|s| f * s).into(),
                truth_dev.as_ref().map(|t| f * (t[i] - nominal)).into(),
            ];
            if length {
                dev_mm.push(r);
            } else {
                dev_mrad.push(r);
            }
        }
    }
    let dev_series = |unit: &str| {
        let mut s = vec![
            Series::new(&format!("deviation_{unit}"), "identified − nominal (±1σ)")
                .err(&format!("std_dev_{unit}")),
        ];
        if truth_dev.is_some() {
            s.push(Series::new(
                &format!("truth_deviation_{unit}"),
                "truth − nominal",
            ));
        }
        s
    };
    sections.push(Section {
        heading: "Identified parameters".into(),
        blocks: vec![
            Block::Para("Full values in mm and rad; the base parameters include the measuring device's registration (device frame ← robot base), so their nominal is the registered nominal model. Standard deviations from s²(JᵀJ)⁻¹ at the result.".into()),
            Block::Table {
                caption: "Parameters: nominal, identified, deviation, standard deviation".into(),
                table: pt,
                file: "parameters.csv".into(),
            },
            Block::Figure {
                chart: Chart::bars(
                    "Identified deviations from nominal — lengths",
                    "param",
                    "parameter",
                    "deviation (mm)",
                    dev_series("mm"),
                )
                .legend(Legend::UpperLeft),
                data: dev_mm,
                file: "parameter_deviation_mm.csv".into(),
                caption: "Identified − nominal for the identified length parameters, with ±1 standard deviation.".into(),
            },
            Block::Figure {
                chart: Chart::bars(
                    "Identified deviations from nominal — angles",
                    "param",
                    "parameter",
                    "deviation (mrad)",
                    dev_series("mrad"),
                )
                .legend(Legend::UpperLeft),
                data: dev_mrad,
                file: "parameter_deviation_mrad.csv".into(),
                caption: "Identified − nominal for the identified angle parameters (mrad), with ±1 standard deviation.".into(),
            },
        ],
    });

    // Validation against the truth.
    if let Some(t) = &inp.truth {
        let raw = true_distances(
            m,
            &m.nominal,
            &Truth {
                device: Pose::identity(),
                ..*t
            },
        );
        let reg = true_distances(m, &cal.registered_nominal, t);
        let aft = true_distances(m, &cal.params, t);
        let full = cal
            .full
            .as_ref()
            .and_then(|f| fold_into_base(m, &cal.registration, &f.params).ok())
            .map(|p| true_distances(m, &p, t));
        let mut vt = stats_table();
        let (sr, sg, sa) = (
            ErrorStats::from_distances(&raw),
            ErrorStats::from_distances(&reg),
            ErrorStats::from_distances(&aft),
        );
        stats_row(&mut vt, "before calibration (nominal model)", &sr);
        stats_row(&mut vt, "nominal + device registration only", &sg);
        stats_row(&mut vt, "after calibration (reduced model)", &sa);
        let sf = full.as_deref().map(ErrorStats::from_distances);
        if let (Some(s), Some(f)) = (&sf, &cal.full) {
            stats_row(
                &mut vt,
                &format!("unreduced {}-parameter model", f.free.len()),
                s,
            );
        }
        summary["validation"] = json!({
            "truth": t.label,
            "poses": t.validation.len(),
            "before_nominal": sr,
            "before_registered": sg,
            "after": sa,
            "after_unreduced": sf,
        });
        let mut samples: Vec<(&str, &[f64])> = vec![("count_after", &aft)];
        if let Some(f) = &full {
            samples.push(("count_unreduced", f));
        }
        let (vh, w) = histogram_table("lo_mm", "hi_mm", &samples, 20);
        let mut hs = vec![Series::new(
            "count_after",
            "after calibration (reduced model)",
        )];
        if full.is_some() {
            hs.push(Series::new("count_unreduced", "unreduced model"));
        }
        sections.push(Section {
            heading: "True error on fresh poses (simulated data)".into(),
            blocks: vec![
                Block::Para(format!(
                    "{} random validation poses, compared with the simulated true robot ({}). The error against the noisy measurements above is dominated by the noise; this is the real accuracy.",
                    t.validation.len(),
                    t.label
                )),
                Block::Table {
                    caption: "True error of the measured point (3-D distance, mm)".into(),
                    table: vt,
                    file: "validation.csv".into(),
                },
                Block::Figure {
                    chart: Chart::histogram(
                        "True error on the validation poses",
                        "lo_mm",
                        "hi_mm",
                        "|predicted − true| (mm)",
                        hs,
                    ),
                    data: vh,
                    file: "validation_histogram.csv".into(),
                    caption: format!("Bins of {w} mm."),
                },
            ],
        });
    }

    let summary = serde_json::to_string_pretty(&summary).unwrap_or_default() + "\n";
    Report {
        title: format!("rapidfix calibration report — {}", m.name),
        intro: vec![format!(
            "Kinematic calibration of {} from {} ({} poses). Lengths in mm, angles in rad unless stated; every chart's numbers are in the CSV file named under it.",
            m.name,
            inp.source,
            inp.data.len()
        )],
        sections,
        files: vec![("summary.json".into(), summary.into_bytes())],
    }
}
