//! What `rapidfix targets` shows: a human table and a JSON listing of every
//! target, tool and work object of a program, with usages and warnings.
//!
//! The JSON is an array with one object per literal value found (an array
//! element or an inline target is its own item) with the keys `kind`
//! (`robtarget`, `jointtarget`, `tooldata`, `wobjdata`), `name` (null for
//! inline), `index` (array elements, else null), `file`, `line`, `storage`,
//! `scope`, `routine`, `values`, `uses` and `warnings`.

use serde_json::{Value, json};

use super::model::{Num, Pose, Program, RobTarget, Usage};

fn nums(n: &[Num]) -> Vec<f64> {
    n.iter().map(|x| x.value).collect()
}

fn pose_json(p: &Pose) -> Value {
    json!({"trans": nums(&p.trans), "rot": nums(&p.rot)})
}

fn usage_json(u: &Usage) -> Value {
    json!({
        "instruction": u.instruction(),
        "line": u.line(),
        "role": format!("{:?}", u.role),
        "tool": u.tool(),
        "wobj": u.wobj(),
        "via": u.via(),
    })
}

fn decl_json(program: &Program, d: Option<usize>) -> (Value, Value, Value) {
    match d.and_then(|i| program.declarations().get(i)) {
        Some(d) => (
            json!(d.storage.keyword()),
            json!(format!("{:?}", d.scope).to_uppercase()),
            json!(d.routine.as_deref()),
        ),
        None => (Value::Null, Value::Null, Value::Null),
    }
}

fn robtarget_json(program: &Program, t: &RobTarget) -> Value {
    let (storage, scope, routine) = decl_json(program, t.declaration);
    json!({
        "kind": "robtarget",
        "name": t.name.as_deref(),
        "index": t.index(),
        "member": t.member(),
        "file": program.file(),
        "line": t.line(),
        "column": t.column(),
        "storage": storage,
        "scope": scope,
        "routine": routine,
        "values": {
            "trans": t.trans_values(),
            "rot": t.rot_values(),
            "robconf": t.robconf_values(),
            "extax": t.extax_values(),
        },
        "quaternion_norm": t.quaternion_norm(),
        "uses": t.usages.iter().map(usage_json).collect::<Vec<_>>(),
        "changes": t.changes().iter().map(|c| c.to_string()).collect::<Vec<_>>(),
        "warnings": program.warnings(t).iter().map(|w| w.to_string()).collect::<Vec<_>>(),
    })
}

/// The JSON items of a program (robtargets, jointtargets, tools, wobjs, in that order).
pub fn json_items(program: &Program) -> Vec<Value> {
    let mut out: Vec<Value> = program
        .robtargets()
        .iter()
        .map(|t| robtarget_json(program, t))
        .collect();
    for j in program.jointtargets() {
        let (storage, scope, routine) = decl_json(program, j.declaration);
        let warnings: Vec<String> = if j.name.is_some() && j.references == 0 && j.usages.is_empty()
        {
            vec!["unused".into()]
        } else {
            vec![]
        };
        out.push(json!({
            "kind": "jointtarget", "name": j.name, "index": j.index, "file": program.file(),
            "line": j.line, "storage": storage, "scope": scope, "routine": routine,
            "values": {"robax": nums(&j.robax), "extax": nums(&j.extax)},
            "uses": j.usages.iter().map(usage_json).collect::<Vec<_>>(),
            "warnings": warnings,
        }));
    }
    for t in program.tools() {
        let (storage, scope, routine) = decl_json(program, t.declaration);
        out.push(json!({
            "kind": "tooldata", "name": t.name, "index": t.index, "file": program.file(),
            "line": t.line, "storage": storage, "scope": scope, "routine": routine,
            "values": {
                "robhold": t.robhold, "tframe": pose_json(&t.tframe), "mass": t.mass.value,
                "cog": nums(&t.cog), "aom": nums(&t.aom), "inertia": nums(&t.inertia),
            },
            "uses": t.usages.iter().map(usage_json).collect::<Vec<_>>(),
            "warnings": Vec::<String>::new(),
        }));
    }
    for w in program.wobjs() {
        let (storage, scope, routine) = decl_json(program, w.declaration);
        out.push(json!({
            "kind": "wobjdata", "name": w.name, "index": w.index, "file": program.file(),
            "line": w.line, "storage": storage, "scope": scope, "routine": routine,
            "values": {
                "robhold": w.robhold, "ufprog": w.ufprog, "ufmec": w.ufmec,
                "uframe": pose_json(&w.uframe), "oframe": pose_json(&w.oframe),
            },
            "uses": w.usages.iter().map(usage_json).collect::<Vec<_>>(),
            "warnings": Vec::<String>::new(),
        }));
    }
    out
}

fn uses_cell(t: &RobTarget) -> String {
    let motion = t.usages.iter().filter(|u| u.role.is_motion()).count();
    if t.usages.is_empty() {
        return "-".into();
    }
    let pairs: Vec<String> = t
        .tool_wobj_pairs()
        .iter()
        .map(|(tool, wobj)| {
            format!(
                "{}/{}",
                tool.as_deref().unwrap_or("?"),
                wobj.as_deref().unwrap_or("wobj0")
            )
        })
        .collect();
    let other = t.usages.len() - motion;
    let mut s = format!("{motion}x {}", pairs.join(" "));
    if other > 0 {
        s.push_str(&format!(" (+{other} other)"));
    }
    s
}

fn conf_cell(t: &RobTarget) -> String {
    let c: Vec<String> = t
        .robconf_values()
        .iter()
        .map(|&v| crate::rapid::rewrite::format_fixed(v, 3))
        .collect();
    format!("[{}]", c.join(","))
}

/// The human-readable table of a program's targets, tools and work objects.
pub fn table(program: &Program) -> String {
    let header = [
        "LINE",
        "KIND",
        "NAME",
        "DECL",
        "CONF",
        "|q|",
        "USES (tool/wobj)",
        "WARNINGS",
    ];
    let mut rows: Vec<[String; 8]> = Vec::new();
    for t in program.robtargets() {
        let decl = program
            .declaration_of(t)
            .map(|d| {
                let scope = match d.scope {
                    super::model::Scope::Global => "",
                    super::model::Scope::Local => "LOCAL ",
                    super::model::Scope::Task => "TASK ",
                };
                format!("{scope}{}", d.storage.keyword())
            })
            .unwrap_or_else(|| "inline".into());
        let warnings: Vec<String> = program.warnings(t).iter().map(|w| w.to_string()).collect();
        rows.push([
            t.line().to_string(),
            "robtarget".into(),
            t.label(),
            decl,
            conf_cell(t),
            format!("{:.6}", t.quaternion_norm()),
            uses_cell(t),
            if warnings.is_empty() {
                "-".into()
            } else {
                warnings.join("; ")
            },
        ]);
    }
    for j in program.jointtargets() {
        let name = j.name.clone().unwrap_or_else(|| "<inline>".into());
        rows.push([
            j.line.to_string(),
            "jointtarget".into(),
            name,
            if j.declaration.is_some() {
                "declared".into()
            } else {
                "inline".into()
            },
            "-".into(),
            "-".into(),
            format!("{}x", j.usages.len()),
            "-".into(),
        ]);
    }
    for t in program.tools() {
        rows.push([
            t.line.to_string(),
            "tooldata".into(),
            t.name.clone(),
            "declared".into(),
            "-".into(),
            format!(
                "{:.6}",
                t.tframe
                    .rot
                    .iter()
                    .map(|n| n.value * n.value)
                    .sum::<f64>()
                    .sqrt()
            ),
            format!("{}x", t.usages.len()),
            "-".into(),
        ]);
    }
    for w in program.wobjs() {
        rows.push([
            w.line.to_string(),
            "wobjdata".into(),
            w.name.clone(),
            "declared".into(),
            "-".into(),
            "-".into(),
            format!("{}x", w.usages.len()),
            "-".into(),
        ]);
    }
    let mut widths = header.map(str::len);
    for r in &rows {
        for (w, c) in widths.iter_mut().zip(r.iter()).take(7) {
            *w = (*w).max(c.chars().count());
        }
    }
    let mut out = String::with_capacity(rows.len() * 96 + 256);
    // One row: the first seven cells padded to their column, the last as it is, the line
    // without trailing blanks (written straight into `out`, no string per cell).
    let line = |cells: &[&str], out: &mut String| {
        let start = out.len();
        for (k, c) in cells.iter().enumerate() {
            out.push_str(c);
            if k < 7 {
                let pad = widths[k].saturating_sub(c.chars().count()) + 2;
                out.extend(std::iter::repeat_n(' ', pad));
            }
        }
        let kept = out[start..].trim_end().len();
        out.truncate(start + kept);
        out.push('\n');
    };
    out.push_str(&format!(
        "{}: {} robtargets, {} jointtargets, {} tooldata, {} wobjdata\n",
        program.file(),
        program.robtargets().len(),
        program.jointtargets().len(),
        program.tools().len(),
        program.wobjs().len()
    ));
    line(&header, &mut out);
    for r in &rows {
        line(&r.each_ref().map(String::as_str), &mut out);
    }
    if !program.commented_robtargets().is_empty() {
        out.push_str(&format!(
            "note: {} robtarget literal(s) inside comments are not targets and are left unchanged\n",
            program.commented_robtargets().len()
        ));
    }
    for d in program.displacements() {
        out.push_str(&format!(
            "note: {} at line {} displaces moves at run time\n",
            d.instruction, d.line
        ));
    }
    out
}

/// One line on a module for a whole program's summary: its robtargets (and how many moves
/// reach), the tools and work objects its moves use, the targets with connected external axes
/// and those modified at run time.
pub fn summary_line(program: &Program) -> String {
    let targets = program.robtargets();
    let moved = targets
        .iter()
        .filter(|t| t.usages.iter().any(|u| u.role.is_motion()))
        .count();
    let mut tools: Vec<&str> = Vec::new();
    let mut wobjs: Vec<&str> = Vec::new();
    for u in targets.iter().flat_map(|t| &t.usages) {
        if let Some(t) = u.tool()
            && !tools.contains(&t)
        {
            tools.push(t);
        }
        let w = u.wobj().unwrap_or("wobj0");
        if u.tool().is_some() && !wobjs.contains(&w) {
            wobjs.push(w);
        }
    }
    tools.sort_unstable();
    wobjs.sort_unstable();
    let eax = targets
        .iter()
        .filter(|t| !crate::compensation::program::connected_external_axes(t).is_empty())
        .count();
    let changed = targets.iter().filter(|t| !t.changes().is_empty()).count();
    let list = |v: &[&str]| {
        if v.is_empty() {
            "-".to_string()
        } else {
            v.join(" ")
        }
    };
    let name = std::path::Path::new(program.file())
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| program.file().to_string());
    format!(
        "{name}: {} robtargets ({moved} reached by moves, {} not), tools: {}, wobjs: {}, with external axes: {eax}, modified at run time: {changed}",
        targets.len(),
        targets.len() - moved,
        list(&tools),
        list(&wobjs),
    )
}
