//! Usage extraction: which instruction, tool and work object use a target.

use rapidfix::rapid;

#[test]
fn compact_if_moves_are_usages() {
    let src = b"MODULE CIf\n  CONST robtarget pA:=[[450,0,400],[0,0,1,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\n  PROC main()\n    IF bGo MoveL pA, v100, fine, tG\\WObj:=wT;\n    IF a > 2 AND b MoveJ [[450,50,400],[0,0,1,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]], v100, z10, tH;\n    IF bGo THEN\n      MoveJ pA, v100, fine, tG;\n    ENDIF\n  ENDPROC\nENDMODULE\n";
    let prog = rapid::parse("cif.mod", src.to_vec()).unwrap();
    assert_eq!(prog.to_bytes(), src.to_vec());
    let targets = prog.robtargets();
    assert_eq!(targets.len(), 2);
    let a = &targets[0];
    let uses: Vec<(&str, Option<&str>, Option<&str>, usize)> = a
        .usages
        .iter()
        .map(|u| (u.instruction(), u.tool(), u.wobj(), u.line()))
        .collect();
    assert_eq!(
        uses,
        [
            ("MoveL", Some("tG"), Some("wT"), 4),
            ("MoveJ", Some("tG"), None, 7)
        ]
    );
    let inline = &targets[1];
    assert_eq!(inline.usages.len(), 1);
    assert_eq!(inline.usages[0].instruction(), "MoveJ");
    assert_eq!(inline.usages[0].tool(), Some("tH"));
    assert_eq!(inline.usages[0].line(), 5);
}
