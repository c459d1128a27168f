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
    /// Data type, lower-case, shared by the declarations of one type ([`Declaration::type_name`];
    /// a thin pointer: a declaration is 56 bytes, one per target in a module of declared targets).
    pub(crate) type_name: Arc<String>,
    /// CONST/PERS/VAR.
    pub storage: Storage,
    /// LOCAL/TASK/none.
    pub scope: Scope,
    /// Routine the declaration is in, `None` at module level (shared by the declarations of
    /// one routine; a thin pointer, as [`Declaration::type_name`]).
    pub routine: Option<Arc<String>>,
    /// Array dimensions (empty for a scalar).
    pub dims: Dims,
    /// Line of the name ([`Declaration::line`]).
    pub(crate) line: u32,
    /// The whole statement, `u32` offsets ([`MAX_SOURCE_BYTES`]; [`Declaration::span`]).
    pub(crate) start: u32,
    pub(crate) end: u32,
}

impl Declaration {
    /// Data type, lower-case (`robtarget`, `tooldata`, …).
    pub fn type_name(&self) -> &str {
        &self.type_name
    }

    /// Line of the name.
    pub fn line(&self) -> usize {
        self.line as usize
    }

    /// Span of the whole statement.
    pub fn span(&self) -> Span {
        Span::new(self.start as usize, self.end as usize)
    }
}

/// The array dimensions of a [`Declaration`]: a slice (`dims.len()`, `dims.iter()`,
/// `dims[0]`), held behind a thin pointer (8 bytes; none for a scalar, which most declarations
/// are).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Dims(Option<Box<Box<[Dim]>>>);

impl std::ops::Deref for Dims {
    type Target = [Dim];
    fn deref(&self) -> &[Dim] {
        self.0.as_deref().map_or(&[], |d| d)
    }
}

impl From<Vec<Dim>> for Dims {
    fn from(dims: Vec<Dim>) -> Dims {
        Dims((!dims.is_empty()).then(|| Box::new(dims.into_boxed_slice())))
    }
}

/// `n` as a `u32` offset or line of a source (at most [`MAX_SOURCE_BYTES`] long, which the
/// parser checks first); saturates rather than wraps all the same.
pub(crate) fn narrow(n: usize) -> u32 {
    u32::try_from(n).unwrap_or(u32::MAX)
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

/// A (tool, work object) pair of a target's moves, as written; a `None` work object is `wobj0`.
pub type ToolWobj = (Option<Arc<str>>, Option<Arc<str>>);

/// What the usages of an instruction statement have in common: its name, tool, work object,
/// the function a target is passed through, its literal displacement, the `ConfL\Off` in
/// force and MultiMove synchronisation. The moves of a module mostly share one: the parser
/// keeps one shared copy per distinct context ([`Usage`] holds it behind an [`Arc`]).
#[derive(Debug, Clone)]
pub(crate) struct UsageContext {
    pub(crate) instruction: Arc<str>,
    pub(crate) tool: Option<Arc<str>>,
    pub(crate) wobj: Option<Arc<str>>,
    pub(crate) via: Option<Arc<str>>,
    pub(crate) displacement_mm: Option<[f64; 3]>,
    pub(crate) conf_off_line: Option<u32>,
    pub(crate) synchronised: bool,
}

impl UsageContext {
    /// The displacement's bits: contexts compare and hash their numbers exactly.
    fn displacement_bits(&self) -> Option<[u64; 3]> {
        self.displacement_mm.map(|d| d.map(f64::to_bits))
    }
}

impl PartialEq for UsageContext {
    fn eq(&self, other: &Self) -> bool {
        self.instruction == other.instruction
            && self.tool == other.tool
            && self.wobj == other.wobj
            && self.via == other.via
            && self.displacement_bits() == other.displacement_bits()
            && self.conf_off_line == other.conf_off_line
            && self.synchronised == other.synchronised
    }
}

impl Eq for UsageContext {}

impl std::hash::Hash for UsageContext {
    fn hash<H: std::hash::Hasher>(&self, state: &mut H) {
        self.instruction.hash(state);
        self.tool.hash(state);
        self.wobj.hash(state);
        self.via.hash(state);
        self.displacement_bits().hash(state);
        self.conf_off_line.hash(state);
        self.synchronised.hash(state);
    }
}

/// The usages of a target (or a tool, a work object): a slice (`usages.len()`,
/// `usages.iter()`, `usages[0]`). Most targets have exactly one, held in place: no heap block
/// of its own per target.
#[derive(Debug, Clone, PartialEq)]
pub struct Usages(UsagesRepr);

/// No usage, one in place, or a vector of two or more (boxed: the enum is then as small as
/// a [`Usage`], whose role leaves room for the variant's tag).
#[derive(Debug, Clone, PartialEq)]
enum UsagesRepr {
    None,
    One(Usage),
    // Boxed on purpose: a bare vector (24 bytes) would not fit beside the tag in 24 bytes.
    #[allow(clippy::box_collection)]
    Many(Box<Vec<Usage>>),
}

impl Default for Usages {
    fn default() -> Self {
        Usages(UsagesRepr::None)
    }
}

impl Usages {
    /// No usage.
    pub fn new() -> Usages {
        Usages::default()
    }

    /// Appends `usage`. The first is held in place; from the second on they are in a vector
    /// with room for exactly two, later ones double it as usual.
    pub(crate) fn push(&mut self, usage: Usage) {
        let old = std::mem::replace(&mut self.0, UsagesRepr::None);
        self.0 = match old {
            UsagesRepr::None => UsagesRepr::One(usage),
            UsagesRepr::Many(mut v) => {
                v.push(usage);
                UsagesRepr::Many(v)
            }
            UsagesRepr::One(first) => UsagesRepr::Many(Box::new(vec![first, usage])),
        };
    }

    /// The usages as a slice.
    pub fn as_slice(&self) -> &[Usage] {
        match &self.0 {
            UsagesRepr::None => &[],
            UsagesRepr::One(u) => std::slice::from_ref(u),
            UsagesRepr::Many(v) => v,
        }
    }
}

impl std::ops::Deref for Usages {
    type Target = [Usage];
    fn deref(&self) -> &[Usage] {
        self.as_slice()
    }
}

impl<'u> IntoIterator for &'u Usages {
    type Item = &'u Usage;
    type IntoIter = std::slice::Iter<'u, Usage>;
    fn into_iter(self) -> Self::IntoIter {
        self.as_slice().iter()
    }
}

impl From<Usage> for Usages {
    fn from(u: Usage) -> Usages {
        Usages(UsagesRepr::One(u))
    }
}

impl From<Vec<Usage>> for Usages {
    fn from(v: Vec<Usage>) -> Usages {
        let mut u = Usages::new();
        for x in v {
            u.push(x);
        }
        u
    }
}

/// One use of a target (or tool, work object) by an instruction. What the usages of a
/// statement share (instruction, tool, work object, …) is held once per distinct combination
/// in the program and read through the methods below.
#[derive(Debug, Clone, PartialEq)]
pub struct Usage {
    context: Arc<UsageContext>,
    /// Span of the whole instruction statement (`u32` offsets: [`MAX_SOURCE_BYTES`]).
    start: u32,
    end: u32,
    /// Line of the instruction.
    line: u32,
    /// Which argument.
    pub role: TargetRole,
}

impl Usage {
    /// A usage of the statement at `span` (first line `line`) with the shared `context`.
    pub(crate) fn new(
        context: Arc<UsageContext>,
        role: TargetRole,
        line: usize,
        span: Span,
    ) -> Usage {
        Usage {
            context,
            start: narrow(span.start),
            end: narrow(span.end),
            line: narrow(line),
            role,
        }
    }

    /// Instruction name as written (`MoveL`).
    pub fn instruction(&self) -> &str {
        &self.context.instruction
    }

    /// Line of the instruction.
    pub fn line(&self) -> usize {
        self.line as usize
    }

    /// Span of the whole instruction statement.
    pub fn span(&self) -> Span {
        Span::new(self.start as usize, self.end as usize)
    }

    /// Tool argument text (`tool0`, `tGun{2}`), if found.
    pub fn tool(&self) -> Option<&str> {
        self.context.tool.as_deref()
    }

    /// `\WObj:=` argument text; `None` means `wobj0` (world).
    pub fn wobj(&self) -> Option<&str> {
        self.context.wobj.as_deref()
    }

    /// Function the target is passed through (`Offs`, `RelTool`), if any.
    pub fn via(&self) -> Option<&str> {
        self.context.via.as_deref()
    }

    /// The literal displacement `dx, dy, dz` (mm) of `Offs(p, dx, dy, dz)` or
    /// `RelTool(p, dx, dy, dz)` (without `\Rx`/`\Ry`/`\Rz`); `None` when [`Usage::via`] is
    /// `None` or its arguments are not plain numbers.
    pub fn displacement_mm(&self) -> Option<&[f64; 3]> {
        self.context.displacement_mm.as_ref()
    }

    /// Line of the `ConfL\Off` (linear and circular moves) or `ConfJ\Off` (joint moves) in
    /// force at this instruction, read in source order within its routine: the controller then
    /// takes the solution nearest the current joints and does not enforce the programmed
    /// confdata.
    pub fn conf_off_line(&self) -> Option<u32> {
        self.context.conf_off_line
    }

    /// The move is synchronised with other tasks (MultiMove `\ID:=`).
    pub fn synchronised(&self) -> bool {
        self.context.synchronised
    }

    /// Tool and work object as the program's shared texts (`.cloned()` gives an owned
    /// [`ToolWobj`] without copying a text).
    pub fn tool_wobj(&self) -> (Option<&Arc<str>>, Option<&Arc<str>>) {
        (self.context.tool.as_ref(), self.context.wobj.as_ref())
    }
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
    /// Array index, RECORD member path and run-time changes, which most targets do not
    /// have: boxed, so that those pay 8 bytes for them ([`RobTarget::index`],
    /// [`RobTarget::member`], [`RobTarget::changes`]).
    rare: Option<Box<RareParts>>,
    /// Index into [`Program::declarations`] of the declaration holding the literal.
    pub declaration: Option<usize>,
    /// The whole literal `[...]` ([`RobTarget::span`]), its line and the column of its `[`
    /// ([`RobTarget::line`], [`RobTarget::column`]): `u32` ([`MAX_SOURCE_BYTES`]), so that a
    /// target is 224 bytes, not 240.
    start: u32,
    end: u32,
    line: u32,
    column: u32,
    /// The 17 numbers as written: x, y, z (mm), q1 (w) … q4, cf1, cf4, cf6, cfx, eax_a … eax_f.
    /// Their spans are not stored (they would double the size of a target): they are read
    /// again from the literal's text when needed ([`Program::number_spans`]).
    pub(crate) values: [f64; 17],
    /// Instructions that use this literal.
    pub usages: Usages,
    /// Number of references to the name outside declarations (0 = unused).
    pub references: usize,
}

/// The parts of a [`RobTarget`] most targets do not have.
#[derive(Debug, Clone, PartialEq, Default)]
struct RareParts {
    index: Option<Box<[usize]>>,
    member: Option<Box<[usize]>>,
    changes: Vec<RuntimeChange>,
}

impl RobTarget {
    /// A target of `values` written at `span` (`line`, `column` of its `[`), with no usage,
    /// reference or run-time change yet.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn new(
        name: Option<Arc<str>>,
        index: Option<Box<[usize]>>,
        member: Option<Box<[usize]>>,
        declaration: Option<usize>,
        span: Span,
        line: usize,
        column: usize,
        values: [f64; 17],
    ) -> RobTarget {
        let rare = (index.is_some() || member.is_some()).then(|| {
            Box::new(RareParts {
                index,
                member,
                changes: Vec::new(),
            })
        });
        RobTarget {
            name,
            rare,
            declaration,
            start: narrow(span.start),
            end: narrow(span.end),
            line: narrow(line),
            column: narrow(column),
            values,
            usages: Usages::new(),
            references: 0,
        }
    }

    /// Span of the whole literal `[...]`.
    pub fn span(&self) -> Span {
        Span::new(self.start as usize, self.end as usize)
    }

    /// Line of the literal's `[`.
    pub fn line(&self) -> usize {
        self.line as usize
    }

    /// Column of the literal's `[`.
    pub fn column(&self) -> usize {
        self.column as usize
    }

    /// 1-based array index path for an element of an array declaration.
    pub fn index(&self) -> Option<&[usize]> {
        self.rare.as_ref().and_then(|r| r.index.as_deref())
    }

    /// 1-based component path inside a RECORD (non-robtarget) declaration that embeds it.
    pub fn member(&self) -> Option<&[usize]> {
        self.rare.as_ref().and_then(|r| r.member.as_deref())
    }

    /// Run-time changes of the target, in the order found.
    pub fn changes(&self) -> &[RuntimeChange] {
        self.rare.as_ref().map_or(&[], |r| &r.changes)
    }

    /// Records a run-time change (once: a change already recorded is not added again).
    pub(crate) fn add_change(&mut self, change: &RuntimeChange) {
        let rare = self.rare.get_or_insert_with(Box::default);
        if !rare.changes.contains(change) {
            rare.changes.push(change.clone());
        }
    }

    /// `name`, `name{i,j}` or `<inline>` for messages and tables.
    pub fn label(&self) -> String {
        let base = self.name.as_deref().unwrap_or("<inline>").to_string();
        match self.index() {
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
        let same = |a: Option<&str>, b: Option<&str>| match (a, b) {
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
                    .all(|u| same(u.tool(), first.tool()) && same(u.wobj(), first.wobj())) =>
            {
                let (t, w) = first.tool_wobj();
                return vec![(t.cloned(), w.cloned())];
            }
            Some(_) => {}
        }
        let mut pairs: Vec<ToolWobj> = Vec::new();
        for u in self.usages.iter().filter(|u| u.role.is_motion()) {
            let key = (
                u.tool().map(|t| t.to_ascii_lowercase()),
                u.wobj().map(|w| w.to_ascii_lowercase()),
            );
            let seen = pairs.iter().any(|(t, w)| {
                (
                    t.as_ref().map(|s| s.to_ascii_lowercase()),
                    w.as_ref().map(|s| s.to_ascii_lowercase()),
                ) == key
            });
            if !seen {
                let (t, w) = u.tool_wobj();
                pairs.push((t.cloned(), w.cloned()));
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
    pub usages: Usages,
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
    pub usages: Usages,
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
    pub usages: Usages,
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
    pub(crate) names: String,
    /// (end of the name in `names`, usage); a name starts where the previous one ends.
    pub(crate) usages: Vec<(usize, Usage)>,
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
    /// as (name, usage). [`crate::rapid::task::link`] moves the moves it hands on to another
    /// module's targets out of this list (they are then among those targets' usages); what
    /// stays is what the task does not resolve.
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
            t.usages.push(usage);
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
        super::extract::robtarget_number_spans(&self.source, target.span())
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
        for c in target.changes() {
            w.push(Warning::ModifiedAtRunTime(c.clone()));
        }
        for u in &target.usages {
            if let Some(via) = u.via() {
                let c = RuntimeChange::Offset {
                    function: via.to_string(),
                    line: u.line(),
                };
                if !target.changes().contains(&c) {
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

    /// The sizes that make a parsed program about 2.2× its source on a module of declared
    /// targets (one declaration and one move each): a target's 17 numbers without their spans,
    /// `u32` line starts, one name allocation shared by the target and its declaration, its
    /// one usage held in place (no heap block per target) with the instruction's context
    /// shared, the rare parts (index, member, changes) boxed.
    #[test]
    fn a_target_and_its_declaration_stay_small() {
        assert_eq!(std::mem::size_of::<Usage>(), 24);
        assert_eq!(std::mem::size_of::<Usages>(), 24);
        assert_eq!(std::mem::size_of::<RobTarget>(), 224);
        assert_eq!(std::mem::size_of::<Declaration>(), 56);
    }

    fn usage(context: &Arc<UsageContext>, line: usize) -> Usage {
        Usage::new(
            context.clone(),
            TargetRole::ToPoint,
            line,
            Span::new(line * 10, line * 10 + 5),
        )
    }

    /// `Usages` holds none, one in place, then a vector, in the order pushed.
    #[test]
    fn usages_keep_their_order_from_one_to_many() {
        let c = Arc::new(UsageContext {
            instruction: Arc::from("MoveL"),
            tool: Some(Arc::from("tool0")),
            wobj: None,
            via: None,
            displacement_mm: None,
            conf_off_line: None,
            synchronised: false,
        });
        let mut u = Usages::new();
        assert!(u.is_empty());
        for line in 1..=5 {
            u.push(usage(&c, line));
            let lines: Vec<usize> = u.iter().map(Usage::line).collect();
            assert_eq!(lines, (1..=line).collect::<Vec<_>>());
        }
        assert_eq!(u[4].span(), Span::new(50, 55));
        assert_eq!(Usages::from(vec![usage(&c, 7), usage(&c, 8)]).len(), 2);
    }

    /// The moves of a program share one context per distinct (instruction, tool, work object,
    /// function, displacement, `ConfL\Off`, `\ID`), and each usage answers as its own
    /// statement reads.
    #[test]
    fn shared_usage_contexts_answer_as_each_statement_reads() {
        let rt = "[[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]]";
        let src = format!(
            "MODULE M\n  CONST robtarget pA:={rt};\n  CONST robtarget pB:={rt};\n  \
             PROC main()\n    MoveL pA, v100, z10, tool0;\n    MoveL pB, v100, z10, tool0;\n    \
             MoveL pA, v100, z10, tGun\\WObj:=wTable;\n    MoveJ pB, v100, z10, tool0;\n    \
             MoveL Offs(pA, 1, 2, 3), v100, z10, tool0;\n    \
             MoveL Offs(pB, 1, 2, 3), v100, z10, tool0;\n    \
             MoveL Offs(pB, 1, 2, 4), v100, z10, tool0;\n    ConfL\\Off;\n    \
             MoveL pA, v100, z10, tool0;\n    MoveL pB\\ID:=10, v100, z10, tool0;\n  \
             ENDPROC\nENDMODULE\n"
        );
        let p = crate::rapid::parse("m.mod", src.into_bytes()).expect("parses");
        let [a, b] = p.robtargets() else {
            panic!("two targets, got {}", p.robtargets().len())
        };
        type Read<'u> = (
            usize,
            &'u str,
            Option<&'u str>,
            Option<&'u str>,
            Option<&'u str>,
            Option<[f64; 3]>,
            Option<u32>,
            bool,
        );
        fn read(u: &Usage) -> Read<'_> {
            (
                u.line(),
                u.instruction(),
                u.tool(),
                u.wobj(),
                u.via(),
                u.displacement_mm().copied(),
                u.conf_off_line(),
                u.synchronised(),
            )
        }
        let t0 = Some("tool0");
        let d123 = Some([1.0, 2.0, 3.0]);
        assert_eq!(
            a.usages.iter().map(read).collect::<Vec<_>>(),
            [
                (5, "MoveL", t0, None, None, None, None, false),
                (
                    7,
                    "MoveL",
                    Some("tGun"),
                    Some("wTable"),
                    None,
                    None,
                    None,
                    false
                ),
                (9, "MoveL", t0, None, Some("Offs"), d123, None, false),
                (13, "MoveL", t0, None, None, None, Some(12), false),
            ]
        );
        assert_eq!(
            b.usages.iter().map(read).collect::<Vec<_>>(),
            [
                (6, "MoveL", t0, None, None, None, None, false),
                (8, "MoveJ", t0, None, None, None, None, false),
                (10, "MoveL", t0, None, Some("Offs"), d123, None, false),
                (
                    11,
                    "MoveL",
                    t0,
                    None,
                    Some("Offs"),
                    Some([1.0, 2.0, 4.0]),
                    None,
                    false
                ),
                (14, "MoveL", t0, None, None, None, Some(12), true),
            ]
        );
        let shared = |x: &Usage, y: &Usage| Arc::ptr_eq(&x.context, &y.context);
        // Lines 5 and 6: one context; 9 and 10 (same Offs displacement): one context.
        assert!(shared(&a.usages[0], &b.usages[0]));
        assert!(shared(&a.usages[2], &b.usages[2]));
        // Every other pair differs in something, and holds its own.
        assert!(!shared(&a.usages[0], &a.usages[1]));
        assert!(!shared(&a.usages[0], &b.usages[1]));
        assert!(!shared(&b.usages[2], &b.usages[3]));
        assert!(!shared(&a.usages[0], &a.usages[3]));
        assert!(!shared(&a.usages[3], &b.usages[4]));
        // Each usage still has its own statement's span.
        assert_ne!(a.usages[0].span(), b.usages[0].span());
        assert_eq!(p.text(a.usages[0].span()), "MoveL pA, v100, z10, tool0;");
    }
}
