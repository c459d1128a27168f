//! The one error type of the RAPID syntax layer.
//!
//! Every syntax problem is reported as a [`RapidError::Syntax`] that carries a
//! [`Location`] (file, line, column, the source line and a caret) and a
//! [`SyntaxProblem`] saying what is wrong. `Display` prints
//! `FILE:LINE:COL: message`, the source line, a caret under the offending
//! text and a `help:` line that says what to do about it.

use std::fmt;
use std::path::PathBuf;

use super::lexer::{LineIndex, Span};

/// Where in a source file something is, with the text needed to show it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Location {
    /// File name as given by the caller (`<input>` when there is none).
    pub file: String,
    /// 1-based line number.
    pub line: usize,
    /// 1-based column, counted in bytes from the start of the line.
    pub column: usize,
    /// The whole source line (without its line ending), decoded as UTF-8
    /// when valid, otherwise as ISO-8859-1.
    pub source_line: String,
    /// Whitespace that lines the caret up under the column (tabs are kept).
    pub caret_prefix: String,
    /// Number of carets to print (at least 1, clipped to the line).
    pub width: usize,
}

impl Location {
    /// Locates `span` of `src` (a file called `file`) using a prebuilt line index.
    pub fn new(file: &str, src: &[u8], lines: &LineIndex, span: Span) -> Location {
        let (line, column) = lines.line_col(span.start);
        let line_span = lines.line_span(line, src);
        let line_bytes = line_span.slice(src);
        let prefix_len = span
            .start
            .saturating_sub(line_span.start)
            .min(line_bytes.len());
        let prefix = decode_text(line_bytes.get(..prefix_len).unwrap_or(&[]));
        let caret_prefix = prefix
            .chars()
            .map(|c| if c == '\t' { '\t' } else { ' ' })
            .collect();
        let visible_end = span.end.min(line_span.end);
        let width = visible_end.saturating_sub(span.start).clamp(1, 200);
        Location {
            file: file.to_string(),
            line,
            column,
            source_line: decode_text(line_bytes),
            caret_prefix,
            width,
        }
    }

    /// The source line and a caret line under the located text.
    pub fn snippet(&self) -> String {
        format!(
            "  | {}\n  | {}{}",
            self.source_line,
            self.caret_prefix,
            "^".repeat(self.width)
        )
    }
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}:{}", self.file, self.line, self.column)
    }
}

/// Decodes source text for display: UTF-8 when valid, otherwise ISO-8859-1
/// (every byte is one character), so no byte is ever lost or replaced.
pub fn decode_text(bytes: &[u8]) -> String {
    match std::str::from_utf8(bytes) {
        Ok(s) => s.to_string(),
        Err(_) => bytes.iter().map(|&b| char::from(b)).collect(),
    }
}

/// What is wrong with the source text at a [`Location`].
#[derive(Debug, Clone, PartialEq)]
pub enum SyntaxProblem {
    /// A string literal runs to the end of the line without a closing quote.
    UnterminatedString,
    /// A `%%%` header block is never closed by a second `%%%`.
    UnterminatedHeader,
    /// The input contains a NUL byte: it is not a RAPID text file.
    BinaryData,
    /// An opening bracket has no matching closing bracket.
    UnclosedBracket {
        /// The bracket that is never closed.
        open: char,
    },
    /// A closing bracket that does not match the innermost open bracket.
    UnexpectedClose {
        /// The closing bracket found.
        found: char,
        /// The closing bracket that was expected, if any bracket is open.
        expected: Option<char>,
    },
    /// An aggregate with the wrong number of components.
    WrongArity {
        /// Data type being read (`robtarget`, …).
        type_name: String,
        /// Which part of it (`robtarget`, `trans`, `rot`, `robconf`, `extax`, `array`).
        part: String,
        /// Number of components required.
        expected: usize,
        /// Number of components found.
        found: usize,
    },
    /// A component that must be a literal number is something else.
    NotNumeric {
        /// Data type being read.
        type_name: String,
        /// Which part of it.
        part: String,
        /// The text found instead of a number.
        found: String,
    },
    /// A component that must be an aggregate `[...]` is something else.
    NotAggregate {
        /// Data type being read.
        type_name: String,
        /// Which part of it.
        part: String,
        /// The text found instead.
        found: String,
    },
    /// Brackets nested deeper than [`crate::rapid::MAX_NESTING_DEPTH`] levels.
    NestingTooDeep {
        /// The limit.
        limit: usize,
    },
    /// The file is larger than [`crate::rapid::model::MAX_SOURCE_BYTES`].
    TooLarge {
        /// Its size in bytes.
        len: usize,
        /// The limit.
        limit: usize,
    },
    /// A pose `[[x,y,z],[q1,q2,q3,q4]]` is given where an instruction needs a robtarget.
    PoseForRobtarget {
        /// The instruction (as written).
        instruction: String,
    },
}

impl SyntaxProblem {
    /// One-line description of the problem.
    pub fn message(&self) -> String {
        match self {
            SyntaxProblem::UnterminatedString => "unterminated string literal".into(),
            SyntaxProblem::UnterminatedHeader => "unterminated %%% header block".into(),
            SyntaxProblem::BinaryData => "binary data (NUL byte) in a RAPID source file".into(),
            SyntaxProblem::UnclosedBracket { open } => format!("'{open}' is never closed"),
            SyntaxProblem::UnexpectedClose {
                found,
                expected: Some(e),
            } => {
                format!("found '{found}' where '{e}' closes the open bracket")
            }
            SyntaxProblem::UnexpectedClose {
                found,
                expected: None,
            } => {
                format!("'{found}' closes a bracket that was never opened")
            }
            SyntaxProblem::WrongArity {
                type_name,
                part,
                expected,
                found,
            } => {
                format!("malformed {type_name}: {part} needs {expected} components, found {found}")
            }
            SyntaxProblem::NotNumeric {
                type_name,
                part,
                found,
            } => {
                format!("malformed {type_name}: {part} component `{found}` is not a literal number")
            }
            SyntaxProblem::NotAggregate {
                type_name,
                part,
                found,
            } => {
                format!("malformed {type_name}: {part} must be an aggregate [...], found `{found}`")
            }
            SyntaxProblem::NestingTooDeep { limit } => format!(
                "brackets nested more than {limit} levels deep (the limit of rapidfix's RAPID parser)"
            ),
            SyntaxProblem::TooLarge { len, limit } => format!(
                "the file is {len} bytes, more than the {limit} bytes rapidfix's RAPID parser reads"
            ),
            SyntaxProblem::PoseForRobtarget { instruction } => format!(
                "{instruction} needs a robtarget [[x,y,z],[q1,q2,q3,q4],[cf1,cf4,cf6,cfx],[eax_a,...,eax_f]] but was given a pose (2 components)"
            ),
        }
    }

    /// What the user can do about it.
    pub fn help(&self) -> &'static str {
        match self {
            SyntaxProblem::UnterminatedString => {
                "close the string with '\"' on the same line (a quote inside a string is written \"\")"
            }
            SyntaxProblem::UnterminatedHeader => {
                "end the header with a line containing %%%, or remove the header"
            }
            SyntaxProblem::BinaryData => {
                "pass the RAPID module as text (.mod/.modx/.prg/.sys), not a binary or compressed file"
            }
            SyntaxProblem::UnclosedBracket { .. } => {
                "add the missing closing bracket before the end of the statement"
            }
            SyntaxProblem::UnexpectedClose { .. } => {
                "check the brackets of this statement: every '[' '(' '{' needs its own ']' ')' '}'"
            }
            SyntaxProblem::WrongArity { .. } | SyntaxProblem::NotAggregate { .. } => {
                "a robtarget is [[x,y,z],[q1,q2,q3,q4],[cf1,cf4,cf6,cfx],[eax_a,eax_b,eax_c,eax_d,eax_e,eax_f]]; fix the aggregate"
            }
            SyntaxProblem::NotNumeric { .. } => {
                "rapidfix can only correct literal numbers; write the value as a number (e.g. 9E9 for an unused external axis)"
            }
            SyntaxProblem::NestingTooDeep { .. } => {
                "no RAPID data or expression needs this depth: the file is generated wrongly or not RAPID; flatten the expression"
            }
            SyntaxProblem::TooLarge { .. } => {
                "a RAPID module of 4 GiB is not a controller program: split it into modules"
            }
            SyntaxProblem::PoseForRobtarget { .. } => {
                "add the configuration and external axes, e.g. [[x,y,z],[q1,q2,q3,q4],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]]"
            }
        }
    }
}

/// Error type of the `rapid` module.
#[derive(Debug, thiserror::Error)]
pub enum RapidError {
    /// The source text is malformed at a location.
    #[error("{loc}: {}\n{}\nhelp: {}", .problem.message(), .loc.snippet(), .problem.help())]
    Syntax {
        /// Where.
        loc: Box<Location>,
        /// What.
        problem: SyntaxProblem,
    },
    /// Two edits touch the same bytes.
    #[error(
        "edits overlap: bytes {}..{} and {}..{}; build at most one edit per number (merge them first)",
        .first.start, .first.end, .second.start, .second.end
    )]
    OverlappingEdits {
        /// The earlier edit's span.
        first: Span,
        /// The later edit's span, which starts before `first` ends.
        second: Span,
    },
    /// An edit's span is outside the source text.
    #[error(
        "edit span {}..{} is outside the {len}-byte source; build edits from the same parsed file",
        .span.start, .span.end
    )]
    EditOutOfBounds {
        /// The offending span.
        span: Span,
        /// Length of the source.
        len: usize,
    },
    /// A value cannot be written (NaN or infinite).
    #[error(
        "{loc}: cannot write {what} = {value} into {target}: not a finite number; check the computation that produced it"
    )]
    NonFinite {
        /// Location of the target.
        loc: Box<Location>,
        /// Target description.
        target: String,
        /// Component name.
        what: String,
        /// The value.
        value: f64,
    },
    /// The target holds a placeholder (zero quaternion) and must not be changed.
    #[error("{loc}: {target} has the placeholder orientation [0,0,0,0]; it marks an undefined position and is never corrected\n{}\nhelp: leave it unchanged, or give it a real orientation first", .loc.snippet())]
    Placeholder {
        /// Location of the target.
        loc: Box<Location>,
        /// Target description.
        target: String,
    },
    /// A file holds no `MODULE … ENDMODULE`.
    #[error(
        "{}: not a RAPID module (no MODULE … ENDMODULE): pass a RAPID module (.mod, .modx, .prg, .sys)",
        .path.display()
    )]
    NotAModule {
        /// The file.
        path: PathBuf,
    },
    /// A file could not be read.
    #[error("{}: cannot read: {source}", .path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
}

impl RapidError {
    /// The location the error points at, for syntax and target errors.
    pub fn location(&self) -> Option<&Location> {
        match self {
            RapidError::Syntax { loc, .. }
            | RapidError::NonFinite { loc, .. }
            | RapidError::Placeholder { loc, .. } => Some(loc),
            _ => None,
        }
    }
}
