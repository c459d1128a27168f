//! RAPID syntax layer: lossless lexer, parser, data model and byte-exact rewriter.
//!
//! The pipeline is `bytes → lexer (tokens with spans) → parser (statements,
//! aggregates, arguments) → extract (data model) → rewrite (edits)`:
//!
//! - [`lexer`]: tokens over `&[u8]` (ISO-8859-1/UTF-8, CRLF/LF/mixed);
//! - `parser`: brackets, statements, aggregates, instruction arguments;
//! - [`instructions`]: which instructions take targets and where their tool is;
//! - [`model`]: [`Program`], [`RobTarget`], [`JointTarget`], [`ToolData`],
//!   [`WobjData`], usages and run-time changes;
//! - [`rewrite`]: [`Edit`]s, number formatting, [`Program::set_pose_edits`];
//! - [`inspect`]: the `rapidfix targets` table and JSON;
//! - [`error`]: [`RapidError`], printed as `FILE:LINE:COL: message` with the
//!   source line, a caret and a hint.
//!
//! ```
//! use rapidfix::rapid;
//! let src = b"MODULE m\r\n  CONST robtarget p1 := [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\r\nENDMODULE\r\n";
//! let prog = rapid::parse("m.mod", src.to_vec()).unwrap();
//! assert_eq!(prog.to_bytes(), src.to_vec());
//! let p1 = &prog.robtargets()[0];
//! let edits = prog.set_pose_edits(p1, [1.5, 2.0, 3.0], [1.0, 0.0, 0.0, 0.0], None).unwrap();
//! let out = prog.rewrite(&edits).unwrap();
//! assert!(out.starts_with(b"MODULE m\r\n  CONST robtarget p1 := [[1.5,2,3]"));
//! ```

pub mod error;
mod extract;
pub mod inspect;
pub mod instructions;
pub mod lexer;
pub mod mark;
pub mod model;
mod parser;
pub mod rewrite;
pub mod task;

use std::path::Path;

pub use error::{Location, RapidError, SyntaxProblem};
pub use lexer::{Span, Token, TokenKind};
pub use model::{
    Declaration, Dim, Displacement, JointTarget, ModuleHeader, Num, Pose, Program,
    QUATERNION_NORM_TOLERANCE, RobTarget, RuntimeChange, Scope, Storage, TargetRole, ToolData,
    Usage, Warning, WobjData,
};
pub use rewrite::{
    EDIT_CHUNK_ITEMS, Edit, Edits, apply_edit_lists, apply_edits, collect_edits, format_position,
    format_quaternion, normalize_quaternion,
};

/// A xorshift64 stream for the randomised unit tests of the RAPID layer (deterministic, seeded).
#[cfg(test)]
pub(crate) fn xorshift(mut state: u64) -> impl FnMut() -> u64 {
    move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    }
}

/// The files of `shared/rapid_corpus` (name, bytes) for the unit tests of the RAPID layer;
/// `None` (with a note) where `shared/` is absent, a failure under `CI=true`.
#[cfg(test)]
pub(crate) fn corpus_files() -> Option<Vec<(String, Vec<u8>)>> {
    let shared = std::env::var_os("RAPIDFIX_SHARED")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared"));
    let Ok(dir) = std::fs::read_dir(shared.join("rapid_corpus")) else {
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "CI=true but shared/ not found"
        );
        eprintln!("skipping: shared/ not found (set RAPIDFIX_SHARED)");
        return None;
    };
    let mut out = Vec::new();
    for e in dir.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if name.ends_with(".tsv") || name.ends_with(".md") {
            continue;
        }
        out.push((name, std::fs::read(e.path()).unwrap()));
    }
    out.sort();
    Some(out)
}

/// Deepest nesting of brackets (`[` `(` `{`, aggregates and expressions) the parser accepts.
/// Deeper input is a located [`SyntaxProblem::NestingTooDeep`], found by the bracket matcher
/// (which keeps its own stack), before anything recurses: no input can overflow the thread's
/// stack, whatever its size. Real RAPID nests a few levels (a robtarget has 2).
pub const MAX_NESTING_DEPTH: usize = 1000;

/// Parses a RAPID file; fails with the first problem (in source order).
///
/// `file` names the source in messages. Problems are: unterminated strings
/// or `%%%` headers, NUL bytes (binary input), unbalanced brackets, and
/// malformed robtargets (wrong arity, non-numeric components, a pose where
/// an instruction needs a robtarget).
pub fn parse(file: &str, src: impl Into<Vec<u8>>) -> Result<Program, RapidError> {
    let (program, errors) = parse_lenient(file, src);
    match errors.into_iter().next() {
        Some(e) => Err(e),
        None => Ok(program),
    }
}

/// Parses a RAPID file and returns the program together with every problem
/// found; the program still round-trips byte for byte and holds every
/// well-formed target (after an unbalanced bracket it holds none).
pub fn parse_lenient(file: &str, src: impl Into<Vec<u8>>) -> (Program, Vec<RapidError>) {
    extract::build(file, src.into())
}

/// Reads and parses a file that must hold a RAPID module (see [`check_module`]): what
/// `compensate` and `targets` take.
pub fn read_module(path: &Path) -> Result<Program, RapidError> {
    let program = read(path)?;
    check_module(&program)?;
    Ok(program)
}

/// Reads the modules of one task ([`read_module`] each), several at a time on the current rayon
/// pool, and returns them in `paths` order; an error is the first in that order, whatever the
/// threads did. (On the 52.6 MB bench backup: `compensate --out-dir` 2.25–2.54 s → 1.93–1.98 s,
/// peak RSS +1.2 %, 2026-12-20; when tried before the model was smaller it cost 7–11 % more
/// peak memory.)
pub fn read_modules(paths: &[std::path::PathBuf]) -> Result<Vec<Program>, RapidError> {
    use rayon::prelude::*;
    let read: Vec<Result<Program, RapidError>> = paths.par_iter().map(|p| read_module(p)).collect();
    read.into_iter().collect()
}

/// An error unless `program` holds a module (`MODULE name … ENDMODULE`): random bytes, an empty
/// file or a CSV parse as a program with 0 targets, and must not be taken for one.
pub fn check_module(program: &Program) -> Result<(), RapidError> {
    // Found while parsing (no second lexing of the whole file).
    if program.modules().is_empty() || !program.has_endmodule {
        return Err(RapidError::NotAModule {
            path: program.file().into(),
        });
    }
    Ok(())
}

/// Reads and parses a file (see [`parse`]); the path is used in messages.
pub fn read(path: &Path) -> Result<Program, RapidError> {
    let bytes = read_bytes(path).map_err(|source| RapidError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse(&path.display().to_string(), bytes)
}

/// `std::fs::read` into a buffer advised to huge pages before it is filled
/// ([`crate::memory::advise_huge_pages`]).
fn read_bytes(path: &Path) -> std::io::Result<Vec<u8>> {
    use std::io::Read;
    let mut file = std::fs::File::open(path)?;
    // The size is a hint (the file may change while it is read): one more byte, so that
    // `read_to_end` finds the end without growing the buffer.
    let hint = file.metadata().map_or(0, |m| m.len()).saturating_add(1);
    let mut bytes = Vec::new();
    // As `std::fs::read`: a size beyond memory is an I/O error, not an abort.
    bytes.try_reserve_exact(usize::try_from(hint).unwrap_or(usize::MAX))?;
    crate::memory::advise_huge_pages(&bytes);
    file.read_to_end(&mut bytes)?;
    Ok(bytes)
}
