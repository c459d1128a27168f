//! The data model: what rapidfix knows about a parsed RAPID file.
//!
//! A [`Program`] owns the source bytes and its tokens (so it can always be
//! written back byte for byte) plus everything extracted from it: every
//! robtarget literal ([`RobTarget`]) with the span of each of its numbers,
//! jointtargets, tooldata and wobjdata, declarations, the instructions that
//! use each target (with tool and work object) and run-time changes that
//! make a static correction unsafe.

use std::fmt;
use std::sync::{Arc, OnceLock};

use super::error::{Location, RapidError};
use super::lexer::{LineIndex, Span, Token};

/// Tolerance on `| |q| - 1 |` above which a quaternion is reported as not
/// normalised. RAPID `num` is single precision and generators round
/// quaternions to 6–8 decimals, which alone gives deviations up to ~2e-6;
/// 1e-5 flags real mistakes without that noise.
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-5;

/// Largest source, in bytes, that [`crate::rapid::parse`] reads: offsets are stored as `u32`
/// in the model (a robtarget's 17 numbers in 16 bytes each instead of 24). A larger file is a
/// located error ([`super::SyntaxProblem::TooLarge`]), never a wrong offset.
pub const MAX_SOURCE_BYTES: usize = u32::MAX as usize;

/// One literal number in the source: its value and the span of its text,
/// including a leading `-`/`+` sign when the number is an aggregate component.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Num {
    /// The value as written.
    pub value: f64,
    /// First byte of the number text, sign included.
    start: u32,
    /// One past its last byte.
    end: u32,
}

impl Num {
    /// A number of `value` written at `span`; `None` when the span ends past
    /// [`MAX_SOURCE_BYTES`] (the parser refuses such sources first).
    pub fn new(value: f64, span: Span) -> Option<Num> {
        Some(Num {
            value,
            start: u32::try_from(span.start).ok()?,
            end: u32::try_from(span.end).ok()?,
        })
    }

    /// Bytes of the number text, sign included.
    pub fn span(&self) -> Span {
        Span::new(self.start as usize, self.end as usize)
    }

    /// True for the 9E9 "axis not connected" marker (any spelling).
    pub fn is_unconnected_axis(&self) -> bool {
        (self.value - 9e9).abs() < 1.0
    }
}

/// `CONST`, `PERS` or `VAR`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Storage {
    /// `CONST`.
    Const,
    /// `PERS`.
    Pers,
    /// `VAR`.
    Var,
}

impl Storage {
    /// The keyword as RAPID writes it.
    pub fn keyword(self) -> &'static str {
        match self {
            Storage::Const => "CONST",
            Storage::Pers => "PERS",
            Storage::Var => "VAR",
        }
    }
}

/// Visibility of a declaration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scope {
    /// No qualifier (global in the task).
    Global,
    /// `LOCAL` (this module only).
    Local,
    /// `TASK` (this task only, for PERS).
    Task,
}

/// An array dimension: a literal size or a named constant.
#[derive(Debug, Clone, PartialEq)]
pub enum Dim {
    /// `{10}`.
    Literal(usize),
    /// `{nPoints}`: the size is a named constant.
    Named(String),
}

/// A data declaration `[LOCAL|TASK] CONST|PERS|VAR type name[{dims}] [:= init];`.
#[derive(Debug, Clone, PartialEq)]
pub struct Declaration {
    /// Name as written (shared with the robtargets it holds).
    pub name: Arc<str>,
    /// Data type, lower-case (`robtarget`, `tooldata`, …).
    pub type_name: std::borrow::Cow<'static, str>,
    /// CONST/PERS/VAR.
    pub storage: Storage,
    /// LOCAL/TASK/none.
    pub scope: Scope,
    /// Routine the declaration is in, `None` at module level (shared by the declarations of
    /// one routine).
    pub routine: Option<Arc<str>>,
    /// Array dimensions (empty for a scalar).
    pub dims: Box<[Dim]>,
    /// Line of the name.
    pub line: usize,
    /// Span of the whole statement.
    pub span: Span,
}

/// A (tool, work object) pair of a target's moves, as written; a `None` work object is `wobj0`.
pub type ToolWobj = (Option<Arc<str>>, Option<Arc<str>>);

/// Pushes `usage` onto a target's usages. Most targets have one usage: the first push
/// allocates room for exactly one (`Vec::push` would make room for four, ~700 bytes per
/// target), later ones double as usual.
pub(crate) fn push_usage(usages: &mut Vec<Usage>, usage: Usage) {
    if usages.len() == usages.capacity() {
        usages.reserve_exact(usages.len().max(1));
    }
    usages.push(usage);
}

/// Which argument of an instruction a target is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TargetRole {
    /// The destination (`ToPoint`).
    ToPoint,
    /// The circle point of a circular move (`CirPoint`).
    CirPoint,
    /// The variable a search instruction writes the found position into.
    SearchPoint,
    /// The program-displacement reference point of `PDispOn`.
    DisplacementPoint,
    /// The joint target of `MoveAbsJ`/`MoveExtJ`.
    JointTarget,
    /// The tool argument.
    Tool,
    /// The `\WObj` argument.
    WorkObject,
}

impl TargetRole {
    /// True for roles where the robot moves to the target (its correction matters).
    pub fn is_motion(self) -> bool {
        matches!(self, TargetRole::ToPoint | TargetRole::CirPoint)
    }
}

/// One use of a target (or tool, work object) by an instruction.
#[derive(Debug, Clone, PartialEq)]
pub struct Usage {
    /// Instruction name as written (`MoveL`). The texts of a usage are shared by every
    /// usage of the program that has the same one (one allocation per distinct text).
    pub instruction: Arc<str>,
    /// Which argument.
    pub role: TargetRole,
    /// Line of the instruction.
    pub line: usize,
    /// Span of the whole instruction statement.
    pub span: Span,
    /// Tool argument text (`tool0`, `tGun{2}`), if found.
    pub tool: Option<Arc<str>>,
    /// `\WObj:=` argument text; `None` means `wobj0` (world).
    pub wobj: Option<Arc<str>>,
    /// Function the target is passed through (`Offs`, `RelTool`), if any.
    pub via: Option<Arc<str>>,
    /// The literal displacement `dx, dy, dz` (mm) of `Offs(p, dx, dy, dz)` or
    /// `RelTool(p, dx, dy, dz)` (without `\Rx`/`\Ry`/`\Rz`); `None` when `via` is `None` or its
    /// arguments are not plain numbers.
    /// Boxed: few usages have one, and every usage would pay for the room.
    pub displacement_mm: Option<Box<[f64; 3]>>,
    /// Line of the `ConfL\Off` (linear and circular moves) or `ConfJ\Off` (joint moves) in force
    /// at this instruction, read in source order within its routine: the controller then takes
    /// the solution nearest the current joints and does not enforce the programmed confdata.
    pub conf_off_line: Option<u32>,
    /// The move is synchronised with other tasks (MultiMove `\ID:=`).
    pub synchronised: bool,
}

/// A flow of usages between named data of a task, read from the source: whatever move uses
/// `from` uses `to` as well.
#[derive(Debug, Clone, PartialEq)]
pub struct DataLink {
    /// The name whose usages flow (the assigned variable, or the array).
    pub from: String,
    /// Its declaration in this module, when it resolves here.
    pub from_decl: Option<usize>,
    /// The name that receives them (the right-hand side, or the array element's source).
    pub to: String,
    /// Its declaration in this module, when it resolves here.
    pub to_decl: Option<usize>,
    /// Line of the assignment or the array declaration.
    pub line: usize,
    /// How the link arises.
    pub kind: DataLinkKind,
}

/// How a [`DataLink`] arises.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataLinkKind {
    /// A whole-value assignment `from := to` or `from := to{i}`.
    Assignment,
    /// An array initialised from names: `from{n} := [to, …]`.
    ArrayElement,
}

/// Something at run time that changes (or replaces) a target's programmed value.
#[derive(Debug, Clone, PartialEq)]
pub enum RuntimeChange {
    /// `p := …` or a component assignment `p.trans.x := …`.
    Assigned {
        /// Component path (`trans.x`), `None` for a whole assignment.
        component: Option<String>,
        /// Run-time function on the right-hand side (`CRobT`, `CalcRobT`, `PoseMult`, `Offs`, `RelTool`), if any.
        from: Option<String>,
        /// Line of the assignment.
        line: usize,
    },
    /// Passed through `Offs(...)` or `RelTool(...)`.
    Offset {
        /// `Offs` or `RelTool` as written.
        function: String,
        /// Line.
        line: usize,
    },
    /// Written by a search instruction (`SearchL` search point).
    SearchResult {
        /// Instruction name.
        instruction: String,
        /// Line.
        line: usize,
    },
}

impl fmt::Display for RuntimeChange {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RuntimeChange::Assigned {
                component,
                from,
                line,
            } => {
                match component {
                    Some(c) => write!(f, "component .{c} assigned at line {line}")?,
                    None => write!(f, "assigned at line {line}")?,
                }
                if let Some(func) = from {
                    write!(f, " from {func}")?;
                }
                Ok(())
            }
            RuntimeChange::Offset { function, line } => {
                write!(f, "used through {function} at line {line}")
            }
            RuntimeChange::SearchResult { instruction, line } => {
                write!(f, "overwritten by {instruction} at line {line}")
            }
        }
    }
}

/// A program displacement / external axis offset instruction (`PDispOn`,
/// `PDispSet`, `EOffsOn`, `EOffsSet`): every later move is shifted at run time.
#[derive(Debug, Clone, PartialEq)]
pub struct Displacement {
    /// Instruction as written.
    pub instruction: String,
    /// Line.
    pub line: usize,
}

/// A literal robtarget `[[x,y,z],[q1,q2,q3,q4],[cf1,cf4,cf6,cfx],[eax_a..eax_f]]`.
#[derive(Debug, Clone, PartialEq)]
pub struct RobTarget {
    /// Declared name (`None` for an inline literal in an instruction or expression), shared
    /// with its [`Declaration`] (one allocation per name).
    pub name: Option<Arc<str>>,
    /// 1-based array index path for an element of an array declaration.
    pub index: Option<Box<[usize]>>,
    /// 1-based component path inside a RECORD (non-robtarget) declaration that embeds it.
    pub member: Option<Box<[usize]>>,
    /// Index into [`Program::declarations`] of the declaration holding the literal.
    pub declaration: Option<usize>,
    /// Span of the whole literal `[...]`.
    pub span: Span,
    /// Line of the literal's `[`.
    pub line: usize,
    /// Column of the literal's `[`.
    pub column: usize,
    /// The 17 numbers as written: x, y, z (mm), q1 (w) … q4, cf1, cf4, cf6, cfx, eax_a … eax_f.
    /// Their spans are not stored (they would double the size of a target): they are read
    /// again from the literal's text when needed ([`Program::number_spans`]).
    pub(crate) values: [f64; 17],
    /// Instructions that use this literal.
    pub usages: Vec<Usage>,
    /// Run-time changes of the target.
    pub changes: Vec<RuntimeChange>,
    /// Number of references to the name outside declarations (0 = unused).
    pub references: usize,
}

impl RobTarget {
    /// `name`, `name{i,j}` or `<inline>` for messages and tables.
    pub fn label(&self) -> String {
        let base = self.name.as_deref().unwrap_or("<inline>").to_string();
        match &self.index {
            Some(ix) => {
                let parts: Vec<String> = ix.iter().map(usize::to_string).collect();
                format!("{base}{{{}}}", parts.join(","))
            }
            None => base,
        }
    }

    /// Number of values of a robtarget literal: 3 + 4 + 4 + 6.
    pub const NUMBERS: usize = 17;

    /// Every value in the order of the literal: `trans`, `rot`, `robconf`, `extax`.
    pub fn values(&self) -> &[f64; 17] {
        &self.values
    }

    /// `values[range]` as an array of `N`.
    fn part<const N: usize>(&self, first: usize) -> [f64; N] {
        std::array::from_fn(|k| self.values[first + k])
    }

    /// Translation values.
    pub fn trans_values(&self) -> [f64; 3] {
        self.part(0)
    }

    /// Quaternion values (q1 = w first).
    pub fn rot_values(&self) -> [f64; 4] {
        self.part(3)
    }

    /// Configuration values cf1, cf4, cf6, cfx.
    pub fn robconf_values(&self) -> [f64; 4] {
        self.part(7)
    }

    /// External axis values.
    pub fn extax_values(&self) -> [f64; 6] {
        self.part(11)
    }

    /// Euclidean norm of the quaternion.
    pub fn quaternion_norm(&self) -> f64 {
        self.rot_values().iter().map(|v| v * v).sum::<f64>().sqrt()
    }

    /// True when the quaternion is the `[0,0,0,0]` "undefined position" placeholder.
    pub fn is_placeholder(&self) -> bool {
        self.rot_values().iter().all(|&v| v == 0.0)
    }

    /// Distinct (tool, wobj) pairs of the motion usages, in first-use order;
    /// a `None` wobj means `wobj0`.
    pub fn tool_wobj_pairs(&self) -> Vec<ToolWobj> {
        // Usually every move uses one pair: say so without lowercasing every name.
        let same = |a: &Option<Arc<str>>, b: &Option<Arc<str>>| match (a, b) {
            (Some(a), Some(b)) => a.eq_ignore_ascii_case(b),
            (None, None) => true,
            _ => false,
        };
        let mut motions = self.usages.iter().filter(|u| u.role.is_motion());
        match motions.next() {
            None => return Vec::new(),
            Some(first)
                if motions
                    .clone()
                    .all(|u| same(&u.tool, &first.tool) && same(&u.wobj, &first.wobj)) =>
            {
                return vec![(first.tool.clone(), first.wobj.clone())];
            }
            Some(_) => {}
        }
        let mut pairs: Vec<ToolWobj> = Vec::new();
        for u in self.usages.iter().filter(|u| u.role.is_motion()) {
            let key = (
                u.tool.as_ref().map(|t| t.to_ascii_lowercase()),
                u.wobj.as_ref().map(|w| w.to_ascii_lowercase()),
            );
            let seen = pairs.iter().any(|(t, w)| {
                (
                    t.as_ref().map(|s| s.to_ascii_lowercase()),
                    w.as_ref().map(|s| s.to_ascii_lowercase()),
                ) == key
            });
            if !seen {
                pairs.push((u.tool.clone(), u.wobj.clone()));
            }
        }
        pairs
    }
}

/// A literal jointtarget `[[j1..j6],[eax_a..eax_f]]` (degrees; joint space:
/// no Cartesian compensation applies).
#[derive(Debug, Clone, PartialEq)]
pub struct JointTarget {
    /// Declared name (`None` for an inline literal).
    pub name: Option<String>,
    /// 1-based array index path.
    pub index: Option<Vec<usize>>,
    /// Declaration index.
    pub declaration: Option<usize>,
    /// Span of the literal.
    pub span: Span,
    /// Line of the literal.
    pub line: usize,
    /// Robot axes.
    pub robax: [Num; 6],
    /// External axes.
    pub extax: [Num; 6],
    /// Instructions that use it.
    pub usages: Vec<Usage>,
    /// References outside declarations.
    pub references: usize,
}

/// A pose `[[x,y,z],[q1,q2,q3,q4]]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Pose {
    /// Translation in mm.
    pub trans: [Num; 3],
    /// Quaternion (q1 = w).
    pub rot: [Num; 4],
}

/// A declared `tooldata [robhold,[[x,y,z],[q]],[mass,[cog],[aom],ix,iy,iz]]`.
#[derive(Debug, Clone, PartialEq)]
pub struct ToolData {
    /// Declared name.
    pub name: String,
    /// 1-based array index path.
    pub index: Option<Vec<usize>>,
    /// Declaration index.
    pub declaration: Option<usize>,
    /// Span of the literal.
    pub span: Span,
    /// Line.
    pub line: usize,
    /// TRUE: robot-held tool; FALSE: stationary tool.
    pub robhold: bool,
    /// TCP frame in the flange frame.
    pub tframe: Pose,
    /// Load mass in kg.
    pub mass: Num,
    /// Centre of gravity.
    pub cog: [Num; 3],
    /// Axes of moment.
    pub aom: [Num; 4],
    /// Inertia ix, iy, iz.
    pub inertia: [Num; 3],
    /// Instructions using it as their tool.
    pub usages: Vec<Usage>,
}

/// A declared `wobjdata [robhold,ufprog,"ufmec",[[uframe]],[[oframe]]]`.
#[derive(Debug, Clone, PartialEq)]
pub struct WobjData {
    /// Declared name.
    pub name: String,
    /// 1-based array index path.
    pub index: Option<Vec<usize>>,
    /// Declaration index.
    pub declaration: Option<usize>,
    /// Span of the literal.
    pub span: Span,
    /// Line.
    pub line: usize,
    /// TRUE: the work object is held by the robot.
    pub robhold: bool,
    /// TRUE: fixed user frame.
    pub ufprog: bool,
    /// Mechanical unit moving the user frame (string contents).
    pub ufmec: String,
    /// User frame in world.
    pub uframe: Pose,
    /// Object frame in the user frame.
    pub oframe: Pose,
    /// Instructions using it as `\WObj`.
    pub usages: Vec<Usage>,
}

/// `MODULE name (attributes)`.
#[derive(Debug, Clone, PartialEq)]
pub struct ModuleHeader {
    /// Module name.
    pub name: String,
    /// Attributes such as `SYSMODULE`, `NOSTEPIN`, upper-case.
    pub attributes: Vec<String>,
    /// Line of `MODULE`.
    pub line: usize,
}

/// A warning about a robtarget, shown by `rapidfix targets`.
#[derive(Debug, Clone, PartialEq)]
pub enum Warning {
    /// A declared target that nothing refers to.
    Unused,
    /// Used with more than one (tool, wobj) pair: one correction cannot fit all.
    SeveralToolWobj {
        /// The pairs, as `tool/wobj`.
        pairs: Vec<String>,
    },
    /// Changed at run time.
    ModifiedAtRunTime(RuntimeChange),
    /// The module shifts moves at run time.
    Displaced(Displacement),
    /// `| |q| - 1 | > QUATERNION_NORM_TOLERANCE`.
    Unnormalised {
        /// The norm.
        norm: f64,
    },
    /// Zero quaternion placeholder: never corrected.
    Placeholder,
}

impl fmt::Display for Warning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Warning::Unused => write!(f, "unused"),
            Warning::SeveralToolWobj { pairs } => {
                write!(
                    f,
                    "used with {} tool/wobj pairs ({})",
                    pairs.len(),
                    pairs.join(", ")
                )
            }
            Warning::ModifiedAtRunTime(c) => write!(f, "modified at run time: {c}"),
            Warning::Displaced(d) => {
                write!(
                    f,
                    "program displacement {} at line {}",
                    d.instruction, d.line
                )
            }
            Warning::Unnormalised { norm } => write!(
                f,
                "quaternion not normalised: |q| = {norm:.9} (|q|-1 = {:.1e} > {QUATERNION_NORM_TOLERANCE:.0e})",
                norm - 1.0
            ),
            Warning::Placeholder => {
                write!(f, "placeholder orientation [0,0,0,0]: left unchanged")
            }
        }
    }
}

/// Uses of names a program does not declare: the names in one text (no allocation per name).
#[derive(Debug, Clone, Default)]
pub(crate) struct Unresolved {
    names: String,
    /// (end of the name in `names`, usage); a name starts where the previous one ends.
    usages: Vec<(usize, Usage)>,
}

impl Unresolved {
    pub(crate) fn push(&mut self, name: &str, usage: Usage) {
        self.names.push_str(name);
        self.usages.push((self.names.len(), usage));
    }

    pub(crate) fn iter(&self) -> impl Iterator<Item = (&str, &Usage)> + '_ {
        let mut start = 0;
        self.usages.iter().map(move |(end, u)| {
            let name = self.names.get(start..*end).unwrap_or_default();
            start = *end;
            (name, u)
        })
    }

    pub(crate) fn shrink_to_fit(&mut self) {
        self.names.shrink_to_fit();
        self.usages.shrink_to_fit();
    }
}

/// A parsed RAPID file: source, tokens and the extracted data.
#[derive(Debug, Clone)]
pub struct Program {
    pub(crate) file: String,
    pub(crate) source: Vec<u8>,
    /// All tokens, lexed from `source` on first use (parsing does not
    /// need to keep the trivia, and most callers never ask for them).
    pub(crate) tokens: OnceLock<Vec<Token>>,
    pub(crate) lines: LineIndex,
    pub(crate) modules: Vec<ModuleHeader>,
    pub(crate) declarations: Vec<Declaration>,
    pub(crate) robtargets: Vec<RobTarget>,
    pub(crate) jointtargets: Vec<JointTarget>,
    pub(crate) tools: Vec<ToolData>,
    pub(crate) wobjs: Vec<WobjData>,
    pub(crate) displacements: Vec<Displacement>,
    pub(crate) unresolved: Unresolved,
    pub(crate) commented: Vec<Span>,
    /// Usages of robtarget declarations that hold no literal (`VAR robtarget p;`).
    pub(crate) declaration_usages: Vec<(usize, Usage)>,
    /// Whole-value assignments and arrays initialised from names.
    pub(crate) links: Vec<DataLink>,
    /// An `ENDMODULE` keyword is in the code (outside comments and strings).
    pub(crate) has_endmodule: bool,
}

impl Program {
    /// File name used in messages.
    pub fn file(&self) -> &str {
        &self.file
    }

    /// The original bytes.
    pub fn source(&self) -> &[u8] {
        &self.source
    }

    /// All tokens; their spans tile the source.
    pub fn tokens(&self) -> &[Token] {
        self.tokens
            .get_or_init(|| super::lexer::lex(&self.source).tokens)
    }

    /// Writes the program back from its tokens: byte-identical to the source.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.source.len());
        for t in self.tokens() {
            out.extend_from_slice(t.span.slice(&self.source));
        }
        out
    }

    /// `MODULE` headers in the file.
    pub fn modules(&self) -> &[ModuleHeader] {
        &self.modules
    }

    /// Data declarations (module level and in routines).
    pub fn declarations(&self) -> &[Declaration] {
        &self.declarations
    }

    /// Every robtarget literal, in source order.
    pub fn robtargets(&self) -> &[RobTarget] {
        &self.robtargets
    }

    /// Every jointtarget literal found in jointtarget declarations and `MoveAbsJ`.
    pub fn jointtargets(&self) -> &[JointTarget] {
        &self.jointtargets
    }

    /// Declared tooldata.
    pub fn tools(&self) -> &[ToolData] {
        &self.tools
    }

    /// Declared wobjdata.
    pub fn wobjs(&self) -> &[WobjData] {
        &self.wobjs
    }

    /// Looks a tool up by name (case-insensitive, scalar declarations first).
    pub fn tool(&self, name: &str) -> Option<&ToolData> {
        self.tools
            .iter()
            .find(|t| t.name.eq_ignore_ascii_case(name))
    }

    /// Looks a work object up by name (case-insensitive).
    pub fn wobj(&self, name: &str) -> Option<&WobjData> {
        self.wobjs
            .iter()
            .find(|w| w.name.eq_ignore_ascii_case(name))
    }

    /// `PDispOn`/`PDispSet`/`EOffsOn`/`EOffsSet` instructions in the file.
    pub fn displacements(&self) -> &[Displacement] {
        &self.displacements
    }

    /// Uses of names not declared in this file (e.g. targets in another module),
    /// as (name, usage).
    pub fn unresolved_usages(&self) -> impl Iterator<Item = (&str, &Usage)> + '_ {
        self.unresolved.iter()
    }

    /// Usages of robtarget declarations that hold no literal of their own (`VAR robtarget
    /// p;` assigned at run time), as (declaration index, usage).
    pub fn declaration_usages(&self) -> &[(usize, Usage)] {
        &self.declaration_usages
    }

    /// Whole-value robtarget assignments and arrays initialised from names.
    pub fn data_links(&self) -> &[DataLink] {
        &self.links
    }

    /// Adds a usage to a robtarget literal (the task linker, [`crate::rapid::task`]).
    pub(crate) fn add_usage(&mut self, target: usize, usage: Usage) {
        if let Some(t) = self.robtargets.get_mut(target) {
            push_usage(&mut t.usages, usage);
        }
    }

    /// Spans of robtarget-shaped literals inside `!` comments (commented-out
    /// instructions). They are not targets and are never edited.
    pub fn commented_robtargets(&self) -> &[Span] {
        &self.commented
    }

    /// 1-based (line, column) of a byte offset.
    pub fn line_col(&self, offset: usize) -> (usize, usize) {
        self.lines.line_col(offset)
    }

    /// A [`Location`] for a span of this file (for error messages).
    pub fn location(&self, span: Span) -> Location {
        Location::new(&self.file, &self.source, &self.lines, span)
    }

    /// The source text of a span, decoded for display.
    pub fn text(&self, span: Span) -> String {
        super::error::decode_text(span.slice(&self.source))
    }

    /// The spans of the 17 numbers of a robtarget literal of this program, in the order of
    /// [`RobTarget::values`], each with its sign (`- 5` included whole): read again from the
    /// literal's text. `None` when `target` is not a literal of this program's source.
    pub fn number_spans(&self, target: &RobTarget) -> Option<[Span; 17]> {
        super::extract::robtarget_number_spans(&self.source, target.span)
    }

    /// The declaration of a robtarget, if it is declared.
    pub fn declaration_of(&self, target: &RobTarget) -> Option<&Declaration> {
        target.declaration.and_then(|i| self.declarations.get(i))
    }

    /// Warnings for one robtarget of this program.
    pub fn warnings(&self, target: &RobTarget) -> Vec<Warning> {
        let mut w = Vec::new();
        if target.name.is_some() && target.references == 0 && target.usages.is_empty() {
            w.push(Warning::Unused);
        }
        let pairs = target.tool_wobj_pairs();
        if pairs.len() > 1 {
            w.push(Warning::SeveralToolWobj {
                pairs: pairs
                    .iter()
                    .map(|(t, o)| {
                        format!(
                            "{}/{}",
                            t.as_deref().unwrap_or("?"),
                            o.as_deref().unwrap_or("wobj0")
                        )
                    })
                    .collect(),
            });
        }
        for c in &target.changes {
            w.push(Warning::ModifiedAtRunTime(c.clone()));
        }
        for u in &target.usages {
            if let Some(via) = &u.via {
                let c = RuntimeChange::Offset {
                    function: via.to_string(),
                    line: u.line,
                };
                if !target.changes.contains(&c) {
                    w.push(Warning::ModifiedAtRunTime(c));
                }
            }
        }
        if !target.usages.is_empty() || target.references > 0 {
            for d in &self.displacements {
                w.push(Warning::Displaced(d.clone()));
            }
        }
        if target.is_placeholder() {
            w.push(Warning::Placeholder);
        } else {
            let norm = target.quaternion_norm();
            if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
                w.push(Warning::Unnormalised { norm });
            }
        }
        w
    }

    /// Applies edits to the source (see [`super::rewrite::apply_edits`]).
    pub fn apply(&self, edits: &[super::rewrite::Edit]) -> Result<Vec<u8>, RapidError> {
        super::rewrite::apply_edits(&self.source, edits)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The sizes that make a parsed program about 2× its source on a module of declared
    /// targets (one declaration and one move each): a target's 17 numbers without their spans,
    /// `u32` line starts, one name allocation shared by the target and its declaration.
    #[test]
    fn a_target_and_its_declaration_stay_small() {
        assert_eq!(std::mem::size_of::<RobTarget>(), 288);
        assert_eq!(std::mem::size_of::<Declaration>(), 104);
        assert_eq!(std::mem::size_of::<Usage>(), 112);
    }
}
