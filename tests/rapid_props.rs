//! Property tests: arbitrary bytes never panic and always round-trip;
//! rewriting a value and parsing again yields the new value.

use proptest::prelude::*;
use rapidfix::rapid;

/// Fragments of RAPID text, to build inputs that exercise the parser deeply.
const FRAGMENTS: &[&str] = &[
    "MODULE m",
    "ENDMODULE",
    "PROC p()",
    "ENDPROC",
    "CONST robtarget",
    "PERS",
    "VAR",
    "LOCAL",
    " p1",
    " := ",
    "[",
    "]",
    "{",
    "}",
    "(",
    ")",
    ",",
    ";",
    "\r\n",
    "\n",
    "\r",
    " ",
    "\t",
    "1",
    "-",
    "2.5",
    ".5",
    "1.",
    "9E9",
    "9E+09",
    "-245E-2",
    "!c\n",
    "\"s\"",
    "\"",
    "MoveL",
    "MoveC",
    "\\WObj:=",
    "w",
    "tool0",
    "Offs(",
    "%%%",
    "\u{e9}",
    "[[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]]",
    "IF",
    "THEN",
    "ENDIF",
    ":",
    "p1.trans.x",
    "SearchL",
    "{2}",
    "RECORD",
    "ENDRECORD",
];

fn rapidish() -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(prop::sample::select(FRAGMENTS), 0..60)
        .prop_map(|parts| parts.concat().into_bytes())
}

/// A number written in one of RAPID's spellings.
fn spelled(v: f64, style: u8) -> String {
    match style % 4 {
        0 => format!("{v}"),
        1 => format!("{v:.3}"),
        2 => format!("{v:E}"),
        _ => format!("{:.4}", v).trim_end_matches('0').to_string(),
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn arbitrary_bytes_never_panic_and_round_trip(bytes in prop::collection::vec(any::<u8>(), 0..600)) {
        let (p, _) = rapid::parse_lenient("x", bytes.clone());
        prop_assert_eq!(p.to_bytes(), bytes);
        let _ = rapid::inspect::table(&p);
    }

    #[test]
    fn rapid_like_text_round_trips(bytes in rapidish()) {
        let (p, errors) = rapid::parse_lenient("x", bytes.clone());
        prop_assert_eq!(p.to_bytes(), bytes.clone());
        match rapid::parse("x", bytes.clone()) {
            Ok(strict) => {
                prop_assert!(errors.is_empty());
                prop_assert_eq!(strict.to_bytes(), bytes);
            }
            Err(first) => prop_assert_eq!(errors.first().map(|e| e.to_string()), Some(first.to_string())),
        }
    }

    #[test]
    fn rewriting_a_value_then_parsing_yields_it(
        old in prop::array::uniform3(-5000.0f64..5000.0),
        new in prop::array::uniform3(-5000.0f64..5000.0),
        q in prop::array::uniform4(-1.0f64..1.0),
        style in any::<u8>(),
        crlf in any::<bool>(),
    ) {
        prop_assume!(q.iter().map(|x| x * x).sum::<f64>() > 1e-3);
        let nl = if crlf { "\r\n" } else { "\n" };
        let xs: Vec<String> = old.iter().map(|&v| spelled(v, style)).collect();
        let src = format!(
            "MODULE m{nl}  PERS robtarget p{{2}} := [{nl}    [[{}, {},{}],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]],{nl}    [[0,0,0],[0,1,0,0],[1,0,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]]];{nl}ENDMODULE{nl}",
            xs[0], xs[1], xs[2]
        );
        let p = rapid::parse("m", src.clone()).expect("generated module parses");
        prop_assert_eq!(p.robtargets().len(), 2);
        let t = &p.robtargets()[0];
        let edits = p.set_pose_edits(t, new, q, Some([1, -2, 3, 4])).expect("edits");
        let out = p.rewrite(&edits).expect("rewrite");
        let again = rapid::parse("m2", out).expect("re-parse");
        let t2 = &again.robtargets()[0];
        for (a, b) in t2.trans_values().iter().zip(new) {
            prop_assert!((a - b).abs() <= 5e-7, "{} vs {}", a, b);
        }
        let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        let dot: f64 = t2.rot_values().iter().zip(q).map(|(a, b)| a * b / n).sum();
        prop_assert!((dot.abs() - 1.0).abs() < 1e-8, "same rotation as requested: {}", dot);
        prop_assert!(t2.rot_values()[0] >= 0.0, "hemisphere of the old quaternion [1,0,0,0]");
        prop_assert!((t2.quaternion_norm() - 1.0).abs() < 3e-9);
        prop_assert_eq!(t2.robconf_values(), [1.0, -2.0, 3.0, 4.0]);
        // The untouched element stays byte for byte.
        prop_assert_eq!(again.text(again.robtargets()[1].span()), p.text(p.robtargets()[1].span()));
    }
}
