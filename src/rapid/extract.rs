//! Builds the data model from the statements: declarations, target
//! literals, instruction usages and run-time changes.
//!
//! Rules:
//! - A declaration of type `robtarget` (scalar or array up to 3 dimensions)
//!   must hold literal robtargets: wrong arity or a non-numeric component is
//!   an error. `jointtarget`, `tooldata`, `wobjdata` literals are read when
//!   they have the expected shape and skipped otherwise. Declarations of any
//!   other type (RECORDs) are searched for embedded robtarget-shaped
//!   aggregates.
//! - An aggregate given as the target of a move instruction must be a
//!   robtarget (a two-component pose there is an error).
//! - Everywhere else, any aggregate of shape `[[3],[4],[4],[6]]` made of
//!   literal numbers is an inline robtarget.
//! - Names are resolved in the routine first, then at module level.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hash, Hasher};
use std::ops::Range;
use std::sync::{Arc, OnceLock};

use super::error::{Location, RapidError, SyntaxProblem, decode_text};
use super::instructions::{self, RUNTIME_FUNCTIONS};
use super::lexer::{Lexer, LineIndex, Span, TokenKind, number_value};
use super::model::{
    DataLink, DataLinkKind, Declaration, Dim, Dims, Displacement, JointTarget, ModuleHeader, Num,
    Pose, Program, RobTarget, RuntimeChange, Scope, Storage, TargetRole, ToolData, Usage,
    UsageContext, Usages, WobjData, narrow,
};
use super::parser::{
    Agg, AggBuf, Args, Cutter, Item, Stmt, Stream, aggregate, arguments, arguments_into,
};

type Problem = (Span, SyntaxProblem);

/// Parses `src` into a [`Program`], collecting every problem found.
pub(crate) fn build(file: &str, src: Vec<u8>) -> (Program, Vec<RapidError>) {
    build_within(file, src, super::model::MAX_SOURCE_BYTES)
}

/// [`build`] for sources of at most `limit` bytes; a larger one is a [`SyntaxProblem::TooLarge`]
/// at its first byte and a program without targets (it still writes back byte for byte).
fn build_within(file: &str, src: Vec<u8>, limit: usize) -> (Program, Vec<RapidError>) {
    let (program, errors, _) = build_with(file, src, limit, true);
    (program, errors)
}

/// [`build_within`]; `fast`: names are resolved through [`Builder::name_cache`] in a large
/// module, and plain robtarget declarations are read from their bytes
/// ([`Builder::compact_declaration`]), else every statement from its tokens (the tests compare
/// the two); so are plain statements kept for later ([`Builder::plain_statement`]). Also
/// returns how many statements were read from their bytes.
fn build_with(
    file: &str,
    src: Vec<u8>,
    limit: usize,
    fast: bool,
) -> (Program, Vec<RapidError>, usize) {
    if src.len() > limit {
        let lines = LineIndex::new(&src);
        let problem = SyntaxProblem::TooLarge {
            len: src.len(),
            limit,
        };
        let error = RapidError::Syntax {
            loc: Box::new(Location::new(file, &src, &lines, Span::new(0, 0))),
            problem,
        };
        return (
            program(file, src, lines, Found::default(), Vec::new()),
            vec![error],
            0,
        );
    }
    let (brackets, line_feeds) = (count_byte(&src, b'['), count_byte(&src, b'\n'));
    let mut lines = LineIndex::from_tokens(line_feeds + 1);
    let mut lexer = Lexer::new(&src);
    let mut comments = Vec::new();
    let mut problems: Vec<Problem> = Vec::new();
    // The builder borrows names from `src`: it is done before `src` moves.
    let (found, compact) = {
        let mut b = Builder {
            name_cache_on: fast,
            line_feeds,
            ..Builder::default()
        };
        // At most this many robtarget literals: reserving avoids regrowing
        // (and copying) the large `RobTarget`s.
        b.found.robtargets.reserve(brackets / 5);
        // A module of declared targets has one declaration per target: room for as many
        // declarations, so that they are not copied as the vector doubles (a large block's
        // untouched pages take no memory, and what is not used is given back at the end).
        b.found.decls.reserve(brackets / 5);
        // Each declaration has its literals' entry: as many (they are 16 bytes each; doubling
        // would allocate up to 4× what they hold).
        b.lits.reserve(brackets / 5);
        // And as many names (h20c): the table never grows, which would hash every name
        // again, reading it from a source too large for the caches.
        b.names.reserve(brackets / 5);
        // Tens of megabytes in a large module, written front to back: huge pages, a fault
        // per 2 MiB instead of per 4 KiB (src/memory.rs).
        crate::memory::advise_huge_pages(&b.found.robtargets);
        crate::memory::advise_huge_pages(&b.found.decls);
        crate::memory::advise_huge_pages(&b.lits);
        lines.advise_huge_pages();
        // One statement at a time (or a few: what lies between two top-level
        // `;`): no token stream of the whole file is kept. Declarations are
        // read at once; the other statements (moves, assignments) are kept as
        // byte ranges and read again once every declaration is known.
        let mut stream = Stream::empty(&src);
        let mut cutter = Cutter::default();
        let mut stmts = Vec::new();
        let mut has_endmodule = false;
        let mut unbalanced = false;
        while let Some(t) = lexer.next() {
            if t.kind.is_trivia() {
                lines.add_token(&src, t);
                if t.kind == TokenKind::Comment && t.span.slice(&src).windows(2).any(|w| w == b"[[")
                {
                    comments.push(t.span);
                }
                continue;
            }
            if t.kind == TokenKind::Ident
                && t.span.len() == 9
                && t.span.slice(&src).eq_ignore_ascii_case(b"endmodule")
            {
                has_endmodule = true;
            }
            if unbalanced {
                continue;
            }
            // A statement starts here: a plain robtarget declaration on one line is read
            // straight from its bytes, as the tokens would read it.
            if fast
                && stream.len() == 0
                && t.kind == TokenKind::Ident
                && let Some(end) =
                    b.compact_declaration(&src, t.span.start, cutter.routine(), &lines)
            {
                lexer.jump(end);
                continue;
            }
            // So is a plain statement (a move) kept for later.
            if fast
                && stream.len() == 0
                && t.kind == TokenKind::Ident
                && let Some(end) = b.plain_statement(&src, t.span.start, cutter.routine(), &lines)
            {
                lexer.jump(end);
                continue;
            }
            stream.push(t);
            if stream.has_bracket_problem() {
                unbalanced = true;
                continue;
            }
            if t.kind == TokenKind::Op
                && t.span.len() == 1
                && src[t.span.start] == b';'
                && stream.open_brackets() == 0
            {
                cutter.cut(&stream, false, &mut stmts);
                b.read_statements(&stream, &mut stmts, &lines);
                if cutter.done(&stream) {
                    stream.clear();
                    cutter.restart();
                }
            }
        }
        problems.append(&mut lexer.problems);
        match stream.finish() {
            Some(p) => {
                // After an unbalanced bracket the statements are unknown: no model.
                problems.push(p);
                b.found = Found::default();
            }
            None => {
                cutter.cut(&stream, true, &mut stmts);
                b.read_statements(&stream, &mut stmts, &lines);
                drop(stream);
                b.read_deferred(&src, &lines);
                problems.append(&mut b.problems);
            }
        }
        b.found.has_endmodule = has_endmodule;
        (b.found, b.from_bytes)
    };
    let mut found = found;
    found.shrink();
    lines.shrink_to_fit();
    let commented = commented_robtargets(&src, &comments);
    problems.sort_by_key(|(s, _)| s.start);
    let errors = problems
        .into_iter()
        .map(|(span, problem)| RapidError::Syntax {
            loc: Box::new(Location::new(file, &src, &lines, span)),
            problem,
        })
        .collect();
    (program(file, src, lines, found, commented), errors, compact)
}

fn program(
    file: &str,
    src: Vec<u8>,
    lines: LineIndex,
    found: Found,
    commented: Vec<Span>,
) -> Program {
    Program {
        file: file.to_string(),
        source: src,
        tokens: OnceLock::new(),
        lines,
        modules: found.modules,
        declarations: found.decls,
        robtargets: found.robtargets,
        jointtargets: found.jointtargets,
        tools: found.tools,
        wobjs: found.wobjs,
        displacements: found.displacements,
        unresolved: found.unresolved,
        commented,
        declaration_usages: found.declaration_usages,
        links: found.links,
        has_endmodule: found.has_endmodule,
    }
}

/// What the builder extracts: the data model of the [`Program`].
#[derive(Default)]
struct Found {
    /// An `ENDMODULE` keyword is among the significant tokens.
    has_endmodule: bool,
    modules: Vec<ModuleHeader>,
    decls: Vec<Declaration>,
    robtargets: Vec<RobTarget>,
    jointtargets: Vec<JointTarget>,
    tools: Vec<ToolData>,
    wobjs: Vec<WobjData>,
    displacements: Vec<Displacement>,
    unresolved: super::model::Unresolved,
    declaration_usages: Vec<(usize, Usage)>,
    links: Vec<DataLink>,
}

impl Found {
    /// Returns the growth slack of the model's vectors (up to half of each) to the allocator:
    /// the model lives as long as the program, often beside the other modules of a task.
    fn shrink(&mut self) {
        self.modules.shrink_to_fit();
        self.decls.shrink_to_fit();
        self.robtargets.shrink_to_fit();
        self.jointtargets.shrink_to_fit();
        self.tools.shrink_to_fit();
        self.wobjs.shrink_to_fit();
        self.displacements.shrink_to_fit();
        self.unresolved.shrink_to_fit();
        self.declaration_usages.shrink_to_fit();
        self.links.shrink_to_fit();
    }
}

#[derive(Default)]
struct Builder<'a> {
    found: Found,
    problems: Vec<Problem>,
    /// Declarations by name.
    names: NameTable<'a>,
    /// Reused storage for parsing aggregates.
    aggs: AggBuf,
    /// Names of the statement being read, resolved once.
    statement_names: StatementNames,
    /// Per declaration: its literals and the references to it.
    lits: Vec<Literals>,
    /// (declaration, element index) → its [`DataLink`] in `found.links`, for arrays
    /// initialised from names: a move to `Arr{3}` reaches the third name only.
    element_links: HashMap<(usize, Vec<usize>), usize>,
    /// `ConfL\Off` / `ConfJ\Off` in force (their lines), in the routine being read.
    conf: ConfState,
    /// Texts of usages (instruction, tool, work object, function) by their source bytes: one
    /// shared allocation per distinct text.
    texts: HashMap<&'a [u8], Arc<str>, BuildHasherDefault<NameHasher>>,
    /// The distinct contexts of usages (instruction, tool, work object, …): one shared
    /// allocation each, which every usage with that context holds.
    contexts: std::collections::HashSet<Arc<UsageContext>>,
    /// The context of the last instruction (moves in a row mostly share one).
    last_context: Option<Arc<UsageContext>>,
    /// The type names of the declarations, one shared text each.
    type_names: Vec<Arc<String>>,
    /// The statements that are not declarations, read once all declarations are known.
    deferred: Vec<Deferred>,
    /// Routines of the deferred statements.
    routines: Vec<std::rc::Rc<str>>,
    /// Reused storage for the arguments of an instruction.
    args: Args,
    /// The routine of the last declaration read in one, and its shared name.
    routine_name: Option<(std::rc::Rc<str>, Arc<String>)>,
    /// The last resolutions of names, by a hash of the name ([`name_slot`]): (name, routine
    /// as the address of its shared name, declaration). Moves name the same speed, zone, tool
    /// and work object again and again; this answers them from a few kilobytes instead of the
    /// name table (a cache miss per name in a module of 100,000 targets). Only used once every
    /// declaration is known ([`Builder::read_deferred`]), so an answer never goes stale.
    name_cache: Vec<Option<CachedName<'a>>>,
    /// Whether [`Builder::resolve_cached`] may use [`Builder::name_cache`] and
    /// [`Builder::predicted`] (the tests compare).
    name_cache_on: bool,
    /// The declaration after the last one [`Builder::resolve_cached`] found: the one
    /// [`Builder::resolve_predicted`] tries first.
    predicted: usize,
    /// Statements read from their bytes ([`Builder::compact_declaration`]), kept from them
    /// ([`Builder::plain_statement`]) and read again from them ([`Builder::plain_move`]): a
    /// plain move counts twice.
    from_bytes: usize,
    /// Line feeds of the source (how many statements [`Builder::defer`] may expect).
    line_feeds: usize,
}

/// A name resolved from a routine (the address of its shared name, null at module level).
type CachedName<'a> = (&'a [u8], *const u8, Option<usize>);

/// Declarations from which [`Builder::resolve_cached`] uses [`Builder::name_cache`].
const NAME_CACHE_FROM: usize = 4096;

/// Slots of [`Builder::name_cache`] (a power of two).
const NAME_CACHE: usize = 256;

/// The slot of a name in [`Builder::name_cache`]: its last eight bytes (in some order) with
/// ASCII case folded (`| 0x20`, so names equal but for case share a slot) and its length,
/// multiplied.
#[inline]
fn name_slot(name: &[u8]) -> usize {
    let last8 = match name.len().checked_sub(8) {
        Some(at) => {
            let mut w = [0u8; 8];
            w.copy_from_slice(&name[at..]);
            u64::from_le_bytes(w)
        }
        None => name.iter().fold(0u64, |x, &b| (x << 8) | u64::from(b)),
    };
    let x = (last8 | 0x2020_2020_2020_2020) ^ (name.len() as u64);
    (x.wrapping_mul(0x9e37_79b9_7f4a_7c15) >> (64 - NAME_CACHE.trailing_zeros())) as usize
}

/// Which list of the model a declaration's literals go to.
#[derive(Clone, Copy, PartialEq, Eq)]
enum List {
    /// Robtargets: of a `robtarget` declaration, or embedded in a RECORD.
    Rob,
    Joint,
    Tool,
    Wobj,
}

impl List {
    fn of(type_name: &str) -> List {
        match type_name {
            "jointtarget" => List::Joint,
            "tooldata" => List::Tool,
            "wobjdata" => List::Wobj,
            _ => List::Rob,
        }
    }
}

/// The literals of one declaration: indices `start..end` into its [`List`] (they are
/// pushed together, while the declaration is read), and the references to its name.
struct Literals {
    start: u32,
    end: u32,
    refs: u32,
    list: List,
}

/// Room [`Builder::defer`] makes for the first statements kept.
const FIRST_DEFERRED: usize = 16;

/// [`Deferred::routine`] of a statement at module level.
const NO_ROUTINE: u32 = u32::MAX;

/// A statement kept to be read after the declarations: its bytes, from its first
/// significant token to the end of its last.
struct Deferred {
    start: u32,
    end: u32,
    /// Index into [`Builder::routines`], or [`NO_ROUTINE`].
    routine: u32,
    /// The significant token before the statement is a `.`.
    after_dot: bool,
}

/// Configuration monitoring switches read so far in one routine (source order).
#[derive(Default)]
struct ConfState {
    routine: Option<std::rc::Rc<str>>,
    linear_off_line: Option<u32>,
    joint_off_line: Option<u32>,
}

/// Declarations by name, compared case-insensitively. Names borrow the
/// source bytes, so registering one allocates nothing.
#[derive(Default)]
struct NameTable<'a> {
    /// Name → (first, last) declaration of that name (`u32`: a source of at most
    /// [`super::model::MAX_SOURCE_BYTES`] holds fewer declarations).
    ends: HashMap<Caseless<'a>, (u32, u32), BuildHasherDefault<NameHasher>>,
    /// Declaration → the next declaration of the same name ([`NO_DECL`]: none).
    next: Vec<u32>,
    /// Declaration → how it was registered ([`NameTable::sole`] reads it).
    rank: Vec<Rank>,
}

/// How a declaration was registered in the [`NameTable`].
#[derive(Clone, Copy, PartialEq, Eq)]
enum Rank {
    /// Not at all (its index was skipped).
    Unregistered,
    /// As the first declaration of its name.
    First,
    /// After another of the same name.
    Later,
}

/// [`NameTable::next`] of the last declaration of a name.
const NO_DECL: u32 = u32::MAX;

impl<'a> NameTable<'a> {
    /// Registers declaration `decl` (declarations are numbered in order) under `name`.
    fn insert(&mut self, name: &'a [u8], decl: usize) {
        let Ok(d) = u32::try_from(decl) else {
            return;
        };
        if self.next.len() <= decl {
            self.next.resize(decl + 1, NO_DECL);
            self.rank.resize(decl + 1, Rank::Unregistered);
        }
        // One probe of the table for both cases.
        match self.ends.entry(Caseless(name)) {
            std::collections::hash_map::Entry::Occupied(mut o) => {
                let last = &mut o.get_mut().1;
                self.next[*last as usize] = d;
                self.rank[decl] = Rank::Later;
                *last = d;
            }
            std::collections::hash_map::Entry::Vacant(v) => {
                self.rank[decl] = Rank::First;
                v.insert((d, d));
            }
        }
    }

    /// Room for `n` names: the table never grows, which would hash every name again,
    /// reading it from a source too large for the caches (h20c).
    fn reserve(&mut self, n: usize) {
        self.ends.reserve(n);
        self.next.reserve(n);
        self.rank.reserve(n);
    }

    /// Whether `decl` was registered and no other declaration under its name (case folded):
    /// then [`NameTable::get`] of that name yields `decl` alone. Reads two short vectors in
    /// declaration order, not the table.
    fn sole(&self, decl: usize) -> bool {
        self.rank.get(decl) == Some(&Rank::First) && self.next[decl] == NO_DECL
    }

    /// Declarations named `name`, in declaration order (one hash lookup;
    /// the iterator can be cloned to walk them again).
    fn get(&self, name: &'a [u8]) -> impl Iterator<Item = usize> + Clone + '_ {
        let first = self
            .ends
            .get(&Caseless(name))
            .map(|&(first, _)| first as usize);
        std::iter::successors(first, |&d| {
            Some(self.next[d])
                .filter(|&n| n != NO_DECL)
                .map(|n| n as usize)
        })
    }
}

/// What the names of one statement resolved to (see
/// [`Builder::count_references`]), so later look-ups in the statement
/// need no hashing.
#[derive(Default)]
struct StatementNames {
    /// Token index of the statement's first token.
    start: usize,
    /// Per token from `start`: `Some(declaration or None)` for a name that
    /// was resolved, `None` for a token that was not.
    resolved: Vec<Option<Option<usize>>>,
}

impl StatementNames {
    fn clear(&mut self) {
        self.resolved.clear();
    }

    /// The resolution of token `i`, if it was resolved.
    fn get(&self, i: usize) -> Option<Option<usize>> {
        self.resolved
            .get(i.checked_sub(self.start)?)
            .copied()
            .flatten()
    }
}

/// `a.eq_ignore_ascii_case(b)`, answered by one comparison of the bytes when they are the
/// same (a name is mostly written alike each time: `v1000`, `tool0`, `p12345`).
#[inline]
pub(crate) fn eq_caseless(a: &[u8], b: &[u8]) -> bool {
    a == b || a.eq_ignore_ascii_case(b)
}

/// A name hashed and compared ignoring ASCII case.
#[derive(Clone, Copy)]
pub(crate) struct Caseless<'a>(pub(crate) &'a [u8]);

impl PartialEq for Caseless<'_> {
    fn eq(&self, other: &Self) -> bool {
        eq_caseless(self.0, other.0)
    }
}

impl Eq for Caseless<'_> {}

impl Hash for Caseless<'_> {
    fn hash<H: Hasher>(&self, state: &mut H) {
        // Eight bytes at a time, each `| 0x20`: that folds ASCII case (and maps a few
        // other bytes together), so names equal but for case hash alike.
        const FOLD: u64 = 0x2020_2020_2020_2020;
        let mut chunks = self.0.chunks_exact(8);
        for c in &mut chunks {
            let mut w = [0; 8];
            w.copy_from_slice(c);
            state.write_u64(u64::from_le_bytes(w) | FOLD);
        }
        let rest = chunks.remainder();
        let mut w = [0; 8];
        w[..rest.len()].copy_from_slice(rest);
        let pad = u64::MAX.checked_shl(8 * rest.len() as u32).unwrap_or(0);
        state.write_u64((u64::from_le_bytes(w) | FOLD) & !pad);
    }
}

/// A fast hasher for names, eight bytes per step (a multiply-rotate in the manner
/// of FxHash). std's SipHash guards against crafted keys, which a program's own
/// identifiers are not.
#[derive(Default)]
pub(crate) struct NameHasher(u64);

impl NameHasher {
    fn add(&mut self, w: u64) {
        self.0 = (self.0.rotate_left(5) ^ w).wrapping_mul(0x517c_c1b7_2722_0a95);
    }
}

impl Hasher for NameHasher {
    fn write(&mut self, bytes: &[u8]) {
        let mut chunks = bytes.chunks_exact(8);
        for c in &mut chunks {
            let mut w = [0; 8];
            w.copy_from_slice(c);
            self.add(u64::from_le_bytes(w));
        }
        let rest = chunks.remainder();
        if !rest.is_empty() {
            let mut w = [0; 8];
            w[..rest.len()].copy_from_slice(rest);
            self.add(u64::from_le_bytes(w));
        }
    }

    fn write_u8(&mut self, b: u8) {
        self.add(u64::from(b));
    }

    fn write_u64(&mut self, w: u64) {
        self.add(w);
    }

    fn write_usize(&mut self, n: usize) {
        self.add(n as u64);
    }

    fn finish(&self) -> u64 {
        // Fold the well-mixed high bits into the low ones used for buckets.
        self.0 ^ (self.0 >> 32)
    }
}

/// How an argument names a target.
enum TargetRef {
    Named {
        name_at: usize,
        index: IndexRef,
    },
    Inline(usize),
    Via {
        function: &'static str,
        inner: Box<TargetRef>,
        /// Literal `dx, dy, dz` (mm) of `Offs`/`RelTool`, when they are plain numbers.
        displacement_mm: Option<[f64; 3]>,
    },
    Other,
}

/// The lower-case name of a declared data type: the common ones without an allocation.
fn type_name_of(ident: &[u8]) -> std::borrow::Cow<'static, str> {
    const COMMON: [&str; 12] = [
        "robtarget",
        "jointtarget",
        "tooldata",
        "wobjdata",
        "loaddata",
        "num",
        "bool",
        "string",
        "speeddata",
        "zonedata",
        "pos",
        "orient",
    ];
    match COMMON
        .iter()
        .find(|c| ident.eq_ignore_ascii_case(c.as_bytes()))
    {
        Some(c) => std::borrow::Cow::Borrowed(c),
        None => {
            let mut t = decode_text(ident);
            t.make_ascii_lowercase();
            std::borrow::Cow::Owned(t)
        }
    }
}

/// A plain number between tokens `a..b`, with an optional sign (`-5`, `+.5`, `1E3`).
fn literal_number(s: &Stream, a: usize, b: usize) -> Option<f64> {
    let (negative, first) = if b == a + 2 && (s.is_op(a, b"-") || s.is_op(a, b"+")) {
        (s.is_op(a, b"-"), a + 1)
    } else {
        (false, a)
    };
    if b != first + 1 || s.kind(first) != Some(TokenKind::Number) {
        return None;
    }
    let v: f64 = decode_text(s.text(first)).parse().ok()?;
    v.is_finite().then_some(if negative { -v } else { v })
}

/// The literal `dx, dy, dz` of `Offs(p, dx, dy, dz)` / `RelTool(p, dx, dy, dz)` whose
/// arguments are the token ranges `args` (the first is the target); `None` when there are not
/// exactly three plain numbers after it or (RelTool) rotation switches follow.
fn literal_displacement(s: &Stream, args: &Args) -> Option<[f64; 3]> {
    if !args.optional.is_empty() || args.positional.len() != 4 {
        return None;
    }
    let mut d = [0.0; 3];
    for (k, &(a, b)) in args.positional[1..].iter().enumerate() {
        d[k] = literal_number(s, a, b)?;
    }
    Some(d)
}

enum IndexRef {
    None,
    Literal(Vec<usize>),
    Expr,
}

fn text_of(s: &Stream, a: usize, b: usize) -> String {
    decode_text(s.range_span(a, b).slice(s.src))
}

fn num_item(item: &Item) -> Option<Num> {
    match item {
        Item::Number(v, span) => Num::new(*v, *span),
        _ => None,
    }
}

/// Reads `N` literal numbers from `item` (which must be an aggregate).
fn nums<const N: usize>(
    src: &[u8],
    item: &Item,
    type_name: &str,
    part: &str,
) -> Result<[Num; N], Problem> {
    let Item::Agg(agg) = item else {
        return Err((
            item.span(),
            SyntaxProblem::NotAggregate {
                type_name: type_name.into(),
                part: part.into(),
                found: decode_text(item.span().slice(src)),
            },
        ));
    };
    if agg.len() != N {
        return Err((
            agg.span,
            SyntaxProblem::WrongArity {
                type_name: type_name.into(),
                part: part.into(),
                expected: N,
                found: agg.len(),
            },
        ));
    }
    let mut out = [Num::default(); N];
    for (slot, it) in out.iter_mut().zip(agg.items()) {
        *slot = num_item(&it).ok_or_else(|| {
            (
                it.span(),
                SyntaxProblem::NotNumeric {
                    type_name: type_name.into(),
                    part: part.into(),
                    found: decode_text(it.span().slice(src)),
                },
            )
        })?;
    }
    Ok(out)
}

/// A declaration, the token index of its name and the token range of its
/// initial value.
type DeclarationAt = (Declaration, usize, Option<(usize, usize)>);

type RtValues = ([Num; 3], [Num; 4], [Num; 4], [Num; 6]);

/// Reads a robtarget literal strictly.
fn robtarget_values(src: &[u8], agg: &Agg) -> Result<RtValues, Problem> {
    if agg.len() != 4 {
        return Err((
            agg.span,
            SyntaxProblem::WrongArity {
                type_name: "robtarget".into(),
                part: "robtarget".into(),
                expected: 4,
                found: agg.len(),
            },
        ));
    }
    let t = "robtarget";
    Ok((
        nums::<3>(src, &agg.item(0), t, "trans")?,
        nums::<4>(src, &agg.item(1), t, "rot")?,
        nums::<4>(src, &agg.item(2), t, "robconf")?,
        nums::<6>(src, &agg.item(3), t, "extax")?,
    ))
}

fn sub_len(item: &Item) -> Option<usize> {
    match item {
        Item::Agg(a) => Some(a.len()),
        _ => None,
    }
}

/// The robtarget literal whose `[` is token `open` when it is exactly
/// `[[x,y,z],[q1,q2,q3,q4],[c1,c4,c6,cx],[e1,…,e6]]` of (optionally signed) numbers: its
/// span and values, the same as [`aggregate`] and [`robtarget_values`] give. `None` for
/// anything else (which those then read, or report).
fn plain_robtarget(s: &Stream, open: usize) -> Option<(Span, RtValues)> {
    /// Reads `[n, …, n]` (`out.len()` numbers) from token `*i` on.
    fn group(s: &Stream, i: &mut usize, out: &mut [Num]) -> Option<()> {
        if s.op_byte(*i) != Some(b'[') {
            return None;
        }
        *i += 1;
        for (k, slot) in out.iter_mut().enumerate() {
            if k > 0 {
                if s.op_byte(*i) != Some(b',') {
                    return None;
                }
                *i += 1;
            }
            let a = *i;
            let sign = s.op_byte(a);
            let negative = sign == Some(b'-');
            let num_at = if negative || sign == Some(b'+') {
                a + 1
            } else {
                a
            };
            if s.kind(num_at) != Some(TokenKind::Number) {
                return None;
            }
            let text = s.span(num_at);
            let v = number_value(text.slice(s.src))?;
            let v = if negative { -v } else { v };
            *slot = Num::new(v, Span::new(s.span(a).start, text.end))?;
            *i = num_at + 1;
        }
        if s.op_byte(*i) != Some(b']') {
            return None;
        }
        *i += 1;
        Some(())
    }
    let close = s.partner(open)?;
    let mut v: RtValues = Default::default();
    let mut i = open + 1;
    group(s, &mut i, &mut v.0)?;
    for part in [&mut v.1[..], &mut v.2[..], &mut v.3[..]] {
        if s.op_byte(i) != Some(b',') {
            return None;
        }
        i += 1;
        group(s, &mut i, part)?;
    }
    (i == close).then(|| (Span::new(s.span(open).start, s.span(close).end), v))
}

/// The robtarget literal written compactly (no trivia) from byte `open` of `src`: the byte
/// after its last `]` and its numbers with their spans, which are what [`plain_robtarget`]
/// reads from the tokens of such a text: each number is a sign or none, then a number as the
/// lexer ends it ([`super::lexer::number_end`]), followed by `,` or `]`. `None` for any other
/// text.
fn compact_robtarget(src: &[u8], open: usize) -> Option<(usize, RtValues)> {
    let mut v: RtValues = Default::default();
    let end = walk_compact_robtarget(src, open, 17, |k, start, negative, digits| {
        let (end, value) = super::lexer::number_at(src, digits);
        let value = value?;
        let slot = match k {
            0..3 => &mut v.0[k],
            3..7 => &mut v.1[k - 3],
            7..11 => &mut v.2[k - 7],
            _ => &mut v.3[k - 11],
        };
        *slot = Num::new(if negative { -value } else { value }, Span::new(start, end))?;
        Some(end)
    })?;
    Some((end, v))
}

/// The byte after the robtarget literal written without trivia at `open` (the text
/// [`compact_robtarget`] reads), its numbers only delimited as the lexer delimits them, not
/// converted; `None` for any other text.
fn compact_robtarget_end(src: &[u8], open: usize) -> Option<usize> {
    walk_compact_robtarget(src, open, 17, |_, _, _, digits| {
        Some(super::lexer::number_end(src, digits))
    })
}

/// Walks a robtarget literal written without trivia (`[[1,-2,3],[…`) from its `[` at `open`
/// in `src`: for the `k`-th number (0..17, from its sign at `start`, `negative` for a `-`, its
/// digits at `digits`)
/// `number` returns where it ends (`None`: not such a literal). Returns the index after the
/// closing `]`, or — when `stop_after` < 17 — the end of number `stop_after − 1`, the rest
/// unread. `None` for any other text (a space, a comment, another shape).
fn walk_compact_robtarget(
    src: &[u8],
    open: usize,
    stop_after: usize,
    mut number: impl FnMut(usize, usize, bool, usize) -> Option<usize>,
) -> Option<usize> {
    let mut i = open;
    let expect = |i: &mut usize, c: u8| {
        let ok = src.get(*i) == Some(&c);
        *i += 1;
        ok
    };
    if !expect(&mut i, b'[') {
        return None;
    }
    let mut k = 0;
    for (g, len) in [3usize, 4, 4, 6].into_iter().enumerate() {
        if (g > 0 && !expect(&mut i, b',')) || !expect(&mut i, b'[') {
            return None;
        }
        for n in 0..len {
            if n > 0 && !expect(&mut i, b',') {
                return None;
            }
            let start = i;
            let negative = super::lexer::sign_at(src, &mut i);
            if !super::lexer::starts_number_at(src, i) {
                return None;
            }
            i = number(k, start, negative, i)?;
            k += 1;
            if k == stop_after && stop_after < 17 {
                return Some(i);
            }
        }
        if !expect(&mut i, b']') {
            return None;
        }
    }
    expect(&mut i, b']').then_some(i)
}

/// The spans of the 17 numbers of the robtarget literal at `span` of `src` (its `[` starts a
/// token), each from its sign (if any) to the end of its digits: the spans [`plain_robtarget`]
/// and the aggregate walk ([`robtarget_values`]) give, since both accept exactly the tokens
/// `[[n,n,n],[n,n,n,n],[n,n,n,n],[n,n,n,n,n,n]]` where `n` is a number with an optional sign
/// (trivia anywhere between). `None` when the text there is not such a literal ending at
/// `span.end`. Lexes the literal again (no allocation), so a target need not keep 17 spans.
pub(crate) fn robtarget_number_spans(src: &[u8], span: Span) -> Option<[Span; 17]> {
    if span.end > src.len() || span.start >= span.end {
        return None;
    }
    compact_number_spans(src, span, 17).or_else(|| lexed_number_spans(src, span))
}

/// The spans of the first `count` numbers of the robtarget literal at `span` (the others are
/// left empty): [`robtarget_number_spans`] without reading further than needed where the
/// literal is written compactly (the rest of such a literal is not checked).
pub(crate) fn first_number_spans(src: &[u8], span: Span, count: usize) -> Option<[Span; 17]> {
    if span.end > src.len() || span.start >= span.end {
        return None;
    }
    compact_number_spans(src, span, count).or_else(|| lexed_number_spans(src, span))
}

/// [`robtarget_number_spans`] of a literal written without trivia (`[[1,-2,3],[…` as
/// generators write them), read byte by byte; `None` for any other text (a space, a comment),
/// which [`lexed_number_spans`] then reads. The numbers end where the lexer ends them
/// ([`super::lexer::number_end`]).
fn compact_number_spans(src: &[u8], span: Span, count: usize) -> Option<[Span; 17]> {
    let b = &src[..span.end];
    let mut out = [Span::default(); 17];
    let end = walk_compact_robtarget(b, span.start, count, |k, start, _, digits| {
        let end = super::lexer::number_end(b, digits);
        out[k] = Span::new(start, end);
        Some(end)
    })?;
    (count < 17 || end == span.end).then_some(out)
}

/// [`robtarget_number_spans`] read from the literal's significant tokens.
fn lexed_number_spans(src: &[u8], span: Span) -> Option<[Span; 17]> {
    let mut toks = Lexer::at(&src[..span.end], span.start).filter(|t| !t.kind.is_trivia());
    let op = |t: Option<super::lexer::Token>, b: u8| {
        t.is_some_and(|t| t.kind == TokenKind::Op && t.span.slice(src) == [b])
    };
    if !op(toks.next(), b'[') {
        return None;
    }
    let mut out = [Span::default(); 17];
    let mut at = 0;
    for (g, len) in [3usize, 4, 4, 6].into_iter().enumerate() {
        if g > 0 && !op(toks.next(), b',') {
            return None;
        }
        if !op(toks.next(), b'[') {
            return None;
        }
        for k in 0..len {
            let mut t = toks.next()?;
            if k > 0 {
                if !(t.kind == TokenKind::Op && t.span.slice(src) == b",") {
                    return None;
                }
                t = toks.next()?;
            }
            let start = t.span.start;
            if t.kind == TokenKind::Op && matches!(t.span.slice(src), b"-" | b"+") {
                t = toks.next()?;
            }
            if t.kind != TokenKind::Number {
                return None;
            }
            out[at] = Span::new(start, t.span.end);
            at += 1;
        }
        if !op(toks.next(), b']') {
            return None;
        }
    }
    let close = toks.next()?;
    (close.kind == TokenKind::Op && close.span.slice(src) == b"]" && close.span.end == span.end)
        .then_some(out)
}

/// The values of a robtarget literal in the order of [`RobTarget::values`].
fn robtarget_array(
    trans: &[Num; 3],
    rot: &[Num; 4],
    conf: &[Num; 4],
    extax: &[Num; 6],
) -> [f64; 17] {
    let mut v = [0.0; 17];
    for (slot, n) in v
        .iter_mut()
        .zip(trans.iter().chain(rot).chain(conf).chain(extax))
    {
        *slot = n.value;
    }
    v
}

/// Cheap shape test: `[[3],[4],[4],[6]]`.
fn robtarget_shaped(agg: &Agg) -> bool {
    agg.len() == 4
        && sub_len(&agg.item(0)) == Some(3)
        && sub_len(&agg.item(1)) == Some(4)
        && sub_len(&agg.item(2)) == Some(4)
        && sub_len(&agg.item(3)) == Some(6)
}

fn pose_shaped(agg: &Agg) -> bool {
    agg.len() == 2 && sub_len(&agg.item(0)) == Some(3) && sub_len(&agg.item(1)) == Some(4)
}

fn pose(src: &[u8], item: &Item) -> Option<Pose> {
    let Item::Agg(a) = item else { return None };
    if a.len() != 2 {
        return None;
    }
    Some(Pose {
        trans: nums::<3>(src, &a.item(0), "pose", "trans").ok()?,
        rot: nums::<4>(src, &a.item(1), "pose", "rot").ok()?,
    })
}

fn bool_item(src: &[u8], item: &Item) -> Option<bool> {
    let t = item.span().slice(src);
    if t.eq_ignore_ascii_case(b"TRUE") {
        Some(true)
    } else if t.eq_ignore_ascii_case(b"FALSE") {
        Some(false)
    } else {
        None
    }
}

impl<'a> Builder<'a> {
    /// The shared text of `bytes` (decoded as [`decode_text`] does).
    fn intern(&mut self, bytes: &'a [u8]) -> Arc<str> {
        if let Some(t) = self.texts.get(bytes) {
            return t.clone();
        }
        let t: Arc<str> = Arc::from(decode_text(bytes));
        self.texts.insert(bytes, t.clone());
        t
    }

    /// The shared text of a declaration's type name.
    fn type_name(&mut self, name: std::borrow::Cow<'static, str>) -> Arc<String> {
        if let Some(t) = self.type_names.iter().find(|t| t.as_str() == name) {
            return t.clone();
        }
        let t = Arc::new(name.into_owned());
        self.type_names.push(t.clone());
        t
    }

    /// The shared copy of `context` (made on its first use).
    fn share_context(&mut self, context: UsageContext) -> Arc<UsageContext> {
        if let Some(last) = &self.last_context
            && **last == context
        {
            return last.clone();
        }
        let shared = match self.contexts.get(&context) {
            Some(c) => c.clone(),
            None => {
                let c = Arc::new(context);
                self.contexts.insert(c.clone());
                c
            }
        };
        self.last_context = Some(shared.clone());
        shared
    }

    /// Reads the statements `stmts` of `s` (and empties `stmts`): module headers and
    /// declarations now, every other statement (module headers too) later, in
    /// [`Builder::read_deferred`].
    fn read_statements(&mut self, s: &Stream<'a>, stmts: &mut Vec<Stmt>, lines: &LineIndex) {
        for st in stmts.drain(..) {
            if s.is_kw(st.start, "module") {
                self.module_header(s, &st, lines);
            } else if let Some((decl, name_at, init)) = self.declaration(s, &st, lines) {
                let idx = self.found.decls.len();
                self.names.insert(s.text(name_at), idx);
                let list = List::of(decl.type_name());
                let at = match list {
                    List::Rob => self.found.robtargets.len(),
                    List::Joint => self.found.jointtargets.len(),
                    List::Tool => self.found.tools.len(),
                    List::Wobj => self.found.wobjs.len(),
                } as u32;
                self.found.decls.push(decl);
                self.lits.push(Literals {
                    start: at,
                    end: at,
                    refs: 0,
                    list,
                });
                if let Some((a, b)) = init {
                    self.declaration_literals(s, lines, idx, a, b);
                }
                continue;
            }
            let span = s.range_span(st.start, st.end);
            let after_dot = st.start > 0 && s.is_op(st.start - 1, b".");
            self.defer(span, &st.routine, after_dot, lines);
        }
    }

    /// Keeps the statement at `span` of routine `routine` to be read after the declarations
    /// (`lines`: the lines found so far).
    fn defer(
        &mut self,
        span: Span,
        routine: &Option<std::rc::Rc<str>>,
        after_dot: bool,
        lines: &LineIndex,
    ) {
        let routine = match routine {
            None => NO_ROUTINE,
            Some(r) => match self.routines.last() {
                Some(last) if std::rc::Rc::ptr_eq(last, r) => self.routines.len() as u32 - 1,
                _ => {
                    self.routines.push(r.clone());
                    self.routines.len() as u32 - 1
                }
            },
        };
        if self.deferred.len() == self.deferred.capacity() {
            // Code has a statement a line, mostly: once a few statements are kept (the module
            // header is one, before the declarations), room for one per line left at once,
            // where doubling would allocate up to 4× what the list holds (a move is 16 bytes
            // of it). Half as many again at least, when lines of several statements have used
            // that room up.
            let left = (self.line_feeds + 1).saturating_sub(lines.lines_found()) + 1;
            let more = match self.deferred.len() {
                0 => FIRST_DEFERRED,
                kept => left.max(kept / 2),
            };
            self.deferred.reserve_exact(more);
            crate::memory::advise_huge_pages(&self.deferred);
        }
        // Sources are at most `u32::MAX` bytes (`build_within`).
        self.deferred.push(Deferred {
            start: span.start as u32,
            end: span.end as u32,
            routine,
            after_dot,
        });
    }

    /// Keeps the statement starting at byte `at` to be read after the declarations, as
    /// [`Builder::read_statements`] keeps it, when its text shows at once where it ends and
    /// that it is not a declaration: an identifier that is not a declaration's first word,
    /// then, on the same line, only identifiers that are no block keyword, numbers, spaces,
    /// tabs, `,` `\\` `:=` `.` `+` `-` `*` `/` `=`, balanced `(` `)` `{` `}` and robtarget
    /// literals written without trivia ([`compact_robtarget_end`]), up to a `;` outside them
    /// (a move `MoveL p10, v1000, z10, tool0\\WObj:=wobj0;`, or `MoveL [[…]], v200, z1,
    /// tool;` as CAM output writes its inline targets). Returns the byte
    /// after the `;`; `None` (nothing kept) for any other text, which the tokens then read.
    /// Only called where a statement starts (no token of the text before it is pending);
    /// `routine` is the routine being read.
    fn plain_statement(
        &mut self,
        src: &[u8],
        at: usize,
        routine: &Option<std::rc::Rc<str>>,
        lines: &LineIndex,
    ) -> Option<usize> {
        use super::lexer::{ident_end, number_end};
        use super::parser::is_block_keyword;
        let first_end = ident_end(src, at)?;
        let first = &src[at..first_end];
        if ["local", "task", "const", "pers", "var"]
            .iter()
            .any(|k| first.eq_ignore_ascii_case(k.as_bytes()))
            || is_block_keyword(first)
        {
            return None;
        }
        let mut open = [0u8; 8];
        let mut depth = 0;
        let mut i = first_end;
        loop {
            let c = *src.get(i)?;
            match c {
                b'A'..=b'Z' | b'a'..=b'z' | b'_' => {
                    let e = ident_end(src, i)?;
                    if is_block_keyword(&src[i..e]) {
                        return None;
                    }
                    i = e;
                }
                b'0'..=b'9' => i = number_end(src, i),
                b'.' if src.get(i + 1).is_some_and(u8::is_ascii_digit) => i = number_end(src, i),
                b' ' | b'\t' | b',' | b'\\' | b'.' | b'+' | b'-' | b'*' | b'/' | b'=' => i += 1,
                b':' if src.get(i + 1) == Some(&b'=') => i += 2,
                // An inline target as generators write it (`MoveL [[350,-150,163.1],…], v200,
                // z1, tool;`): its numbers are read later, with the statement.
                b'[' => i = compact_robtarget_end(src, i)?,
                b'(' | b'{' => {
                    *open.get_mut(depth)? = c;
                    depth += 1;
                    i += 1;
                }
                b')' | b'}' => {
                    let want = if c == b')' { b'(' } else { b'{' };
                    if depth == 0 || open[depth - 1] != want {
                        return None;
                    }
                    depth -= 1;
                    i += 1;
                }
                b';' if depth == 0 => {
                    self.defer(Span::new(at, i + 1), routine, false, lines);
                    self.from_bytes += 1;
                    return Some(i + 1);
                }
                _ => return None,
            }
        }
    }

    /// Reads the statement starting at byte `at` when it is a plain robtarget declaration
    /// written on one line, `[LOCAL|TASK] CONST|PERS|VAR robtarget name := [[x,y,z],[q1,q2,q3,q4],
    /// [c1,c4,c6,cx],[e1,…,e6]];` with spaces or tabs between the words and around `:=` and
    /// `;`, the literal without any (as generators write it), no array dimensions and no word
    /// that is a block keyword; `routine` is the routine being read. Then it registers the
    /// declaration and its target exactly as [`Builder::read_statements`] does from the
    /// statement's tokens, and returns the byte after the `;`. `None` (nothing registered)
    /// for any other text, which the tokens then read. Only called where a statement starts
    /// (no token of the text before it is pending).
    fn compact_declaration(
        &mut self,
        src: &'a [u8],
        at: usize,
        routine: &Option<std::rc::Rc<str>>,
        lines: &LineIndex,
    ) -> Option<usize> {
        use super::lexer::ident_end;
        use super::parser::is_block_keyword;
        let spaces = |i: &mut usize| {
            while matches!(src.get(*i), Some(b' ' | b'\t')) {
                *i += 1;
            }
        };
        let word = |i: &mut usize| -> Option<&'a [u8]> {
            let e = ident_end(src, *i)?;
            let w = &src[*i..e];
            *i = e;
            (!is_block_keyword(w)).then_some(w)
        };
        let mut i = at;
        let mut first = word(&mut i)?;
        let scope = if first.eq_ignore_ascii_case(b"local") {
            Scope::Local
        } else if first.eq_ignore_ascii_case(b"task") {
            Scope::Task
        } else {
            Scope::Global
        };
        if scope != Scope::Global {
            spaces(&mut i);
            first = word(&mut i)?;
        }
        let storage = if first.eq_ignore_ascii_case(b"const") {
            Storage::Const
        } else if first.eq_ignore_ascii_case(b"pers") {
            Storage::Pers
        } else if first.eq_ignore_ascii_case(b"var") {
            Storage::Var
        } else {
            return None;
        };
        spaces(&mut i);
        if !word(&mut i)?.eq_ignore_ascii_case(b"robtarget") {
            return None;
        }
        spaces(&mut i);
        let name_start = i;
        let ident = word(&mut i)?;
        spaces(&mut i);
        if src.get(i..i + 2) != Some(b":=") {
            return None;
        }
        i += 2;
        spaces(&mut i);
        let open = i;
        let (close, v) = compact_robtarget(src, open)?;
        i = close;
        spaces(&mut i);
        if src.get(i) != Some(&b';') {
            return None;
        }
        let end = i + 1;
        // As `declaration`, `read_statements` and `declaration_literals` register it.
        let name: Arc<str> = Arc::from(std::str::from_utf8(ident).ok()?);
        let decl = Declaration {
            name: name.clone(),
            type_name: self.type_name("robtarget".into()),
            storage,
            scope,
            routine: routine.as_ref().map(|r| self.routine_name(r)),
            dims: Dims::default(),
            line: narrow(lines.line(name_start)),
            start: narrow(at),
            end: narrow(end),
        };
        let idx = self.found.decls.len();
        self.names.insert(ident, idx);
        let start = self.found.robtargets.len() as u32;
        self.found.decls.push(decl);
        self.lits.push(Literals {
            start,
            end: start,
            refs: 0,
            list: List::Rob,
        });
        self.push_robtarget(
            lines,
            Span::new(open, close),
            v,
            Some(name),
            None,
            None,
            Some(idx),
        );
        self.from_bytes += 1;
        Some(end)
    }

    /// Reads the statements that are not declarations (instructions, assignments,
    /// expressions), in source order, once every declaration is known: a move may
    /// come before the declaration of its target.
    fn read_deferred(&mut self, src: &'a [u8], lines: &LineIndex) {
        let deferred = std::mem::take(&mut self.deferred);
        let routines = std::mem::take(&mut self.routines);
        let mut s = Stream::empty(src);
        for d in &deferred {
            let routine = routines.get(d.routine as usize).cloned();
            if self.name_cache_on && self.plain_move(src, d, &routine, lines) {
                continue;
            }
            s.clear();
            let end = d.end as usize;
            let mut lexer = Lexer::at(src, d.start as usize);
            let mut next = None;
            for t in &mut lexer {
                if t.kind.is_trivia() {
                    continue;
                }
                if t.span.start >= end {
                    next = Some(t);
                    break;
                }
                s.push(t);
            }
            let stmt_end = s.len();
            // `Offs(`/`RelTool(` is read with its arguments, even when they begin
            // the next statement (as reading the whole token stream did).
            if let Some(t) = next
                && t.kind == TokenKind::Op
                && t.span.slice(src) == b"("
                && s.ident(stmt_end.wrapping_sub(1)).is_some_and(|name| {
                    name.eq_ignore_ascii_case(b"Offs") || name.eq_ignore_ascii_case(b"RelTool")
                })
            {
                s.push(t);
                while s.open_brackets() > 0 && !s.has_bracket_problem() {
                    match lexer.next() {
                        Some(t) if !t.kind.is_trivia() => s.push(t),
                        Some(_) => {}
                        None => break,
                    }
                }
            }
            let st = Stmt {
                start: 0,
                end: stmt_end,
                routine,
            };
            self.statement(&s, &st, d.after_dot, lines);
        }
        for l in &self.lits {
            let (range, refs) = (l.start as usize..l.end as usize, l.refs as usize);
            match l.list {
                List::Rob => {
                    for t in &mut self.found.robtargets[range] {
                        t.references = refs;
                    }
                }
                List::Joint => {
                    for t in &mut self.found.jointtargets[range] {
                        t.references = refs;
                    }
                }
                List::Tool | List::Wobj => {}
            }
        }
    }

    /// Reads the deferred statement `d` of `routine` from its bytes when it is a move whose
    /// arguments are plain names (`MoveL p10, v1000, z50, tool0 \WObj:=wobj0;`, spaces or
    /// tabs between the words, optional arguments `\Name` or `\Name:=name`) or, where the
    /// instruction takes a target, a robtarget literal written without trivia (`MoveL
    /// [[350,-150,163.1],…], v200, z1, tSpindle;`, as generators write it), with what
    /// [`Builder::statement`] does with its tokens: every name counted as a reference (in
    /// order), the usage given to the target's literals and to the tool's and the work
    /// object's. Returns `false`, having changed nothing, for any other text (the tokens then
    /// read it; the tests compare the two).
    fn plain_move(
        &mut self,
        src: &'a [u8],
        d: &Deferred,
        routine: &Option<std::rc::Rc<str>>,
        lines: &LineIndex,
    ) -> bool {
        use super::lexer::ident_end;
        /// Words of a move this reads; a longer one goes to the tokens.
        const WORDS: usize = 16;
        let (start, end) = (d.start as usize, d.end as usize);
        if d.after_dot || end <= start || src.get(end - 1) != Some(&b';') {
            return false;
        }
        // The words (byte ranges) and, per argument, its words: a positional argument is one
        // word; an optional one is `\` and its name, maybe `:=` and one word.
        let mut words = [(0usize, 0usize); WORDS];
        let mut n = 0;
        /// A positional argument: a word, or a robtarget literal written without trivia.
        #[derive(Clone, Copy)]
        enum Arg {
            Word(usize),
            Literal(usize),
        }
        let mut positional = [Arg::Word(0); WORDS];
        let mut npos = 0;
        // (its `[`, the byte after its `]`, its values) of each literal (a circle has two).
        let mut literals: [Option<(usize, usize, RtValues)>; 2] = [None, None];
        let mut nlit = 0;
        let mut optional = [(0usize, None::<usize>); WORDS];
        let mut nopt = 0;
        // What the next byte may start: 0 the instruction, 1 an argument (after `,`), 2 a
        // `,`, `\` or the `;` (after an argument), 3 an optional's name (after `\`), 4 its
        // `:=` or what may follow an argument, 5 its value (after `:=`).
        let mut state = 0;
        let mut i = start;
        while i < end - 1 {
            let c = src[i];
            match (c, state) {
                (b' ' | b'\t', _) => {
                    i += 1;
                    continue;
                }
                (b',', 2 | 4) => state = 1,
                (b'\\', 1 | 2 | 4) => state = 3,
                (b':', 4) if src.get(i + 1) == Some(&b'=') => {
                    i += 2;
                    state = 5;
                    continue;
                }
                // An inline target as generators write it (`MoveL [[350,-150,163.1],…], …`).
                (b'[', 1) => {
                    let Some((close, v)) = compact_robtarget(src, i) else {
                        return false;
                    };
                    if nlit == literals.len() || npos == WORDS {
                        return false;
                    }
                    literals[nlit] = Some((i, close, v));
                    positional[npos] = Arg::Literal(nlit);
                    (nlit, npos) = (nlit + 1, npos + 1);
                    state = 2;
                    i = close;
                    continue;
                }
                (_, 0 | 1 | 3 | 5) => {
                    let Some(e) = ident_end(src, i) else {
                        return false;
                    };
                    if n == WORDS || npos == WORDS {
                        return false;
                    }
                    words[n] = (i, e);
                    match state {
                        1 => {
                            positional[npos] = Arg::Word(n);
                            npos += 1;
                        }
                        3 => {
                            optional[nopt] = (n, None);
                            nopt += 1;
                        }
                        5 => optional[nopt - 1].1 = Some(n),
                        _ => {}
                    }
                    n += 1;
                    state = match state {
                        0 => 1,
                        3 => 4,
                        _ => 2,
                    };
                    i = e;
                    continue;
                }
                _ => return false,
            }
            i += 1;
        }
        // The text ends after an argument (not after a `,`, a `\` or a `:=`).
        if !matches!(state, 2 | 4) || npos == 0 {
            return false;
        }
        let text = |k: usize| &src[words[k].0..words[k].1];
        let name = text(0);
        let Some(layout) = instructions::layout(name) else {
            return false;
        };
        // A search writes its point (a change to record) and a displacement (`PDispOn`) sets
        // a state: the tokens read those. (`ConfL`/`ConfJ`, the other switches
        // `track_conf_switch` reads, have no layout.)
        if layout
            .targets
            .iter()
            .any(|&(_, r)| r == TargetRole::SearchPoint)
            || instructions::DISPLACEMENTS
                .iter()
                .any(|d| name.eq_ignore_ascii_case(d.as_bytes()))
        {
            return false;
        }
        // A literal is read as a target where the layout has one (not a jointtarget's place):
        // the tokens read one anywhere else, or the tool or work object written as one.
        let tool = match layout.tool_index(npos).map(|i| positional[i]) {
            None => None,
            Some(Arg::Word(k)) => Some(k),
            Some(Arg::Literal(_)) => return false,
        };
        let literal_elsewhere = positional[..npos].iter().enumerate().any(|(p, a)| {
            matches!(a, Arg::Literal(_))
                && !layout
                    .targets
                    .iter()
                    .any(|&(t, r)| t == p && r != TargetRole::JointTarget)
        });
        if literal_elsewhere {
            return false;
        }
        // As `count_references`: every word, in order.
        let mut resolved = [None; WORDS];
        for (k, r) in resolved.iter_mut().enumerate().take(n) {
            *r = self.resolve_cached(text(k), routine);
            if let Some(d) = *r {
                self.lits[d].refs += 1;
            }
        }
        // As `instruction`.
        self.conf_routine(routine);
        let wobj = optional[..nopt]
            .iter()
            .find(|(o, _)| text(*o).eq_ignore_ascii_case(b"wobj"))
            .and_then(|(_, v)| *v);
        let synchronised = optional[..nopt]
            .iter()
            .any(|(o, _)| text(*o).eq_ignore_ascii_case(b"id"));
        let context = self.move_context(name, tool.map(text), wobj.map(text), synchronised);
        let line = lines.line(start);
        let plain = self.share_context(context);
        let span = Span::new(start, end);
        for &(pos, role) in layout.targets {
            let usage = || Usage::new(plain.clone(), role, line, span);
            match positional[..npos].get(pos) {
                Some(&Arg::Word(k)) => {
                    self.attach_resolved(resolved[k], text(k), &IndexRef::None, usage());
                }
                Some(&Arg::Literal(j)) => {
                    // As `inline_target` reads a plain literal from its tokens.
                    if let Some((open, close, v)) = literals[j].take() {
                        let span = Span::new(open, close);
                        let i = self.push_robtarget(lines, span, v, None, None, None, None);
                        self.found.robtargets[i].usages.push(usage());
                    }
                }
                None => {}
            }
        }
        for (k, role) in [(tool, TargetRole::Tool), (wobj, TargetRole::WorkObject)] {
            if let Some(d) = k.and_then(|k| resolved[k]) {
                self.frame_usage(
                    d,
                    &IndexRef::None,
                    Usage::new(plain.clone(), role, line, span),
                );
            }
        }
        self.from_bytes += 1;
        true
    }

    /// Reads one statement that is not a declaration; `after_dot`: the token before
    /// it is a `.`.
    fn statement(&mut self, s: &Stream<'a>, st: &Stmt, after_dot: bool, lines: &LineIndex) {
        self.count_references(s, st, after_dot);
        // A compact IF (`IF cond MoveL p, v100, fine, tool0;`) carries its instruction
        // after the condition: handle it from the first move-instruction name on.
        let compact_if = if s.is_kw(st.start, "if") {
            (st.start + 1..st.end)
                .find(|&i| {
                    s.ident(i)
                        .is_some_and(|n| instructions::layout(n).is_some())
                })
                .map(|i| Stmt {
                    start: i,
                    end: st.end,
                    routine: st.routine.clone(),
                })
        } else {
            None
        };
        let consumed = self.instruction(s, compact_if.as_ref().unwrap_or(st), lines);
        self.assignment(s, st, lines);
        self.offsets(s, st, lines);
        self.inline_literals(s, st, lines, &consumed);
    }

    fn module_header(&mut self, s: &Stream<'a>, st: &Stmt, lines: &LineIndex) {
        let Some(name) = s.ident(st.start + 1) else {
            return;
        };
        let mut attributes = Vec::new();
        if s.is_op(st.start + 2, b"(") {
            let close = s.partner(st.start + 2).unwrap_or(st.start + 2);
            for (a, b) in s.split_top(st.start + 3, close, b',') {
                if b > a {
                    attributes.push(text_of(s, a, b).to_ascii_uppercase());
                }
            }
        }
        self.found.modules.push(ModuleHeader {
            name: decode_text(name),
            attributes,
            line: lines.line(s.span(st.start).start),
        });
    }

    /// Recognises `[LOCAL|TASK] CONST|PERS|VAR type name[{dims}] [:= init];`.
    /// The shared name of the routine `r` for its declarations (one allocation per routine).
    fn routine_name(&mut self, r: &std::rc::Rc<str>) -> Arc<String> {
        match &self.routine_name {
            Some((rc, name)) if std::rc::Rc::ptr_eq(rc, r) => name.clone(),
            _ => {
                let name = Arc::new(r.to_string());
                self.routine_name = Some((r.clone(), name.clone()));
                name
            }
        }
    }

    fn declaration(
        &mut self,
        s: &Stream<'a>,
        st: &Stmt,
        lines: &LineIndex,
    ) -> Option<DeclarationAt> {
        let mut i = st.start;
        let scope = if s.is_kw(i, "local") {
            i += 1;
            Scope::Local
        } else if s.is_kw(i, "task") {
            i += 1;
            Scope::Task
        } else {
            Scope::Global
        };
        let storage = if s.is_kw(i, "const") {
            Storage::Const
        } else if s.is_kw(i, "pers") {
            Storage::Pers
        } else if s.is_kw(i, "var") {
            Storage::Var
        } else {
            return None;
        };
        let type_name = type_name_of(s.ident(i + 1)?);
        let name_at = i + 2;
        let ident = s.ident(name_at)?;
        // Identifiers are ASCII: their text is their bytes (no decoded copy first).
        let name: Arc<str> = match std::str::from_utf8(ident) {
            Ok(ascii) if ascii.is_ascii() => Arc::from(ascii),
            _ => Arc::from(decode_text(ident)),
        };
        let end = if st.end > st.start && s.is_op(st.end - 1, b";") {
            st.end - 1
        } else {
            st.end
        };
        let mut j = name_at + 1;
        let mut dims = Vec::new();
        if j < end && s.is_op(j, b"{") {
            let close = s.partner(j)?.min(end);
            for (a, b) in s.split_top(j + 1, close, b',') {
                let t = text_of(s, a, b);
                dims.push(match t.trim().parse::<usize>() {
                    Ok(n) if b == a + 1 => Dim::Literal(n),
                    _ => Dim::Named(t),
                });
            }
            j = close + 1;
        }
        let init = (j < end && s.is_op(j, b":=")).then_some((j + 1, end));
        let decl = Declaration {
            name,
            type_name: self.type_name(type_name),
            storage,
            scope,
            routine: st.routine.as_ref().map(|r| self.routine_name(r)),
            dims: Dims::from(dims),
            line: narrow(lines.line(s.span(name_at).start)),
            start: narrow(s.range_span(st.start, st.end).start),
            end: narrow(s.range_span(st.start, st.end).end),
        };
        Some((decl, name_at, init))
    }

    fn declaration_literals(
        &mut self,
        s: &Stream<'a>,
        lines: &LineIndex,
        d: usize,
        a: usize,
        b: usize,
    ) {
        let Some(open) = s.whole_group(a, b, b"[") else {
            return;
        };
        // A scalar robtarget written plainly (nearly all of them): read straight from the
        // tokens, as the general aggregate walk below would.
        if self.found.decls[d].dims.is_empty()
            && self.found.decls[d].type_name() == "robtarget"
            && let Some((span, v)) = plain_robtarget(s, open)
        {
            let name = self.found.decls[d].name.clone();
            self.push_robtarget(lines, span, v, Some(name), None, None, Some(d));
            return;
        }
        self.with_aggregate(s, open, |b, agg| {
            let depth = b.found.decls[d].dims.len();
            b.walk_declaration(s, lines, d, agg, depth, &mut Vec::new());
        });
    }

    /// Parses the aggregate opened at token `open` into the reusable
    /// buffer and runs `f` on it.
    fn with_aggregate<R>(
        &mut self,
        s: &Stream<'a>,
        open: usize,
        f: impl FnOnce(&mut Self, &Agg) -> R,
    ) -> R {
        let mut buf = std::mem::take(&mut self.aggs);
        let result = f(self, &aggregate(s, open, &mut buf));
        self.aggs = buf;
        result
    }

    fn walk_declaration(
        &mut self,
        s: &Stream<'a>,
        lines: &LineIndex,
        d: usize,
        agg: &Agg,
        depth: usize,
        path: &mut Vec<usize>,
    ) {
        let is_rt = self.found.decls[d].type_name() == "robtarget";
        if depth > 0 {
            let level = self.found.decls[d].dims.len() - depth;
            if let Some(Dim::Literal(n)) = self.found.decls[d].dims.get(level)
                && is_rt
                && *n != agg.len()
            {
                self.problems.push((
                    agg.span,
                    SyntaxProblem::WrongArity {
                        type_name: "robtarget".into(),
                        part: "array".into(),
                        expected: *n,
                        found: agg.len(),
                    },
                ));
                return;
            }
            for (k, item) in agg.items().enumerate() {
                path.push(k + 1);
                match item {
                    Item::Agg(child) => self.walk_declaration(s, lines, d, &child, depth - 1, path),
                    // `{60}:=[Position00, …]`: an element initialised from another data's
                    // name is valid RAPID; that data's own literal is the target, and it is
                    // used wherever the array is.
                    Item::Other(span) if is_rt && is_identifier(span.slice(s.src)) => {
                        let routine = self.found.decls[d].routine.clone();
                        let to_decl = self.resolve_name(
                            span.slice(s.src),
                            routine.as_deref().map(|r| r.as_str()),
                        );
                        self.element_links
                            .insert((d, path.clone()), self.found.links.len());
                        self.found.links.push(DataLink {
                            from: self.found.decls[d].name.to_string(),
                            from_decl: Some(d),
                            to: decode_text(span.slice(s.src)),
                            to_decl,
                            line: lines.line(span.start),
                            kind: DataLinkKind::ArrayElement,
                        });
                    }
                    other if is_rt => self.problems.push((
                        other.span(),
                        SyntaxProblem::NotAggregate {
                            type_name: "robtarget".into(),
                            part: "array element".into(),
                            found: decode_text(other.span().slice(s.src)),
                        },
                    )),
                    _ => {}
                }
                path.pop();
            }
            return;
        }
        let index = (!self.found.decls[d].dims.is_empty()).then(|| path.clone());
        let name = self.found.decls[d].name.clone();
        let (line, _) = lines.line_col(agg.span.start);
        match self.found.decls[d].type_name() {
            "robtarget" => match robtarget_values(s.src, agg) {
                Ok(v) => {
                    self.push_robtarget(lines, agg.span, v, Some(name), index, None, Some(d));
                }
                Err(p) => self.problems.push(p),
            },
            "jointtarget" => {
                if let Some((robax, extax)) = jointtarget_values(s.src, agg) {
                    self.lits[d].end = self.found.jointtargets.len() as u32 + 1;
                    self.found.jointtargets.push(JointTarget {
                        name: Some(name.to_string()),
                        index,
                        declaration: Some(d),
                        span: agg.span,
                        line,
                        robax,
                        extax,
                        usages: Usages::new(),
                        references: 0,
                    });
                }
            }
            "tooldata" => {
                if let Some(t) = tooldata(s.src, agg, name.to_string(), index, d, line) {
                    self.lits[d].end = self.found.tools.len() as u32 + 1;
                    self.found.tools.push(t);
                }
            }
            "wobjdata" => {
                if let Some(w) = wobjdata(s.src, agg, name.to_string(), index, d, line) {
                    self.lits[d].end = self.found.wobjs.len() as u32 + 1;
                    self.found.wobjs.push(w);
                }
            }
            _ => {
                let mut found = Vec::new();
                shaped_robtargets(agg, &mut Vec::new(), &mut found);
                for (member, sub) in found {
                    if let Ok(v) = robtarget_values(s.src, &sub) {
                        self.push_robtarget(
                            lines,
                            sub.span,
                            v,
                            Some(name.clone()),
                            index.clone(),
                            Some(member),
                            Some(d),
                        );
                    }
                }
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn push_robtarget(
        &mut self,
        lines: &LineIndex,
        span: Span,
        (trans, rot, robconf, extax): RtValues,
        name: Option<Arc<str>>,
        index: Option<Vec<usize>>,
        member: Option<Vec<usize>>,
        declaration: Option<usize>,
    ) -> usize {
        let (line, column) = lines.line_col(span.start);
        let idx = self.found.robtargets.len();
        if let Some(d) = declaration {
            self.lits[d].end = idx as u32 + 1;
        }
        self.found.robtargets.push(RobTarget::new(
            name,
            index.map(Vec::into_boxed_slice),
            member.map(Vec::into_boxed_slice),
            declaration,
            span,
            line,
            column,
            robtarget_array(&trans, &rot, &robconf, &extax),
        ));
        idx
    }

    /// Declaration visible from `routine` for the name at token `name_at`.
    fn resolve(
        &self,
        s: &Stream<'a>,
        name_at: usize,
        routine: &Option<std::rc::Rc<str>>,
    ) -> Option<usize> {
        if let Some(known) = self.statement_names.get(name_at) {
            return known;
        }
        self.resolve_name(s.text(name_at), routine.as_deref())
    }

    /// [`Builder::resolve`] answered from [`Builder::name_cache`] when the same name was
    /// resolved from the same routine before (the same answer: every declaration is known),
    /// in a module of at least [`NAME_CACHE_FROM`] declarations.
    fn resolve_cached(
        &mut self,
        name: &'a [u8],
        routine: &Option<std::rc::Rc<str>>,
    ) -> Option<usize> {
        // A small name table lives in the processor's caches: the cache would only add work.
        if !self.name_cache_on || self.found.decls.len() < NAME_CACHE_FROM {
            return self.resolve_name(name, routine.as_deref());
        }
        let r = routine
            .as_ref()
            .map_or(std::ptr::null(), |r| std::rc::Rc::as_ptr(r) as *const u8);
        if self.name_cache.is_empty() {
            self.name_cache = vec![None; NAME_CACHE];
        }
        let k = name_slot(name);
        if let Some((n, rp, d)) = self.name_cache[k]
            && rp == r
            && eq_caseless(n, name)
        {
            return d;
        }
        let d = match self.resolve_predicted(name, routine) {
            Some(known) => known,
            None => self.resolve_name(name, routine.as_deref()),
        };
        if let Some(d) = d {
            self.predicted = d + 1;
        }
        self.name_cache[k] = Some((name, r, d));
        d
    }

    /// [`Builder::resolve`]'s answer for `name` from `routine`, when [`Builder::predicted`] is
    /// the only declaration of that name; `None` when it cannot tell (then the table must).
    /// Generated modules name their targets in the order they declare them: there this
    /// reads the declarations in turn instead of the name table, which is too large for the
    /// processor's caches (a miss per name).
    fn resolve_predicted(
        &self,
        name: &[u8],
        routine: &Option<std::rc::Rc<str>>,
    ) -> Option<Option<usize>> {
        let d = self.predicted;
        let decl = self.found.decls.get(d)?;
        // An ASCII name is the bytes it was registered under (a decoded one may not be).
        let own = decl.name.as_bytes();
        if !(own.is_ascii() && eq_caseless(own, name) && self.names.sole(d)) {
            return None;
        }
        // As `resolve` picks among the candidates, with `d` the only one.
        Some(match (&decl.routine, routine) {
            (Some(a), Some(b)) if a.eq_ignore_ascii_case(b.as_ref()) => Some(d),
            (None, _) => Some(d),
            _ => None,
        })
    }

    /// The declaration a name (bytes) resolves to from `routine` (module level when `None`).
    fn resolve_name(&self, name: &[u8], routine: Option<&str>) -> Option<usize> {
        let candidates = self.names.get(name);
        let local = candidates.clone().find(|&d| {
            matches!((&self.found.decls[d].routine, routine), (Some(a), Some(b)) if a.eq_ignore_ascii_case(b))
        });
        local.or_else(|| {
            candidates
                .clone()
                .find(|&d| self.found.decls[d].routine.is_none())
        })
    }

    /// Counts the references in a statement to declared names, and keeps
    /// what each name resolved to for the rest of the statement.
    fn count_references(&mut self, s: &Stream<'a>, st: &Stmt, after_dot: bool) {
        self.statement_names.clear();
        let mut names = std::mem::take(&mut self.statement_names);
        names.start = st.start;
        for i in st.start..st.end {
            let dot_before = if i == st.start {
                after_dot
            } else {
                s.is_op(i - 1, b".")
            };
            let resolved = if s.kind(i) == Some(TokenKind::Ident) && !dot_before {
                let d = self.resolve_cached(s.text(i), &st.routine);
                if let Some(d) = d {
                    self.lits[d].refs += 1;
                }
                Some(d)
            } else {
                None
            };
            names.resolved.push(resolved);
        }
        self.statement_names = names;
    }

    fn target_ref(&self, s: &Stream<'a>, a: usize, b: usize) -> TargetRef {
        if b == a + 1 && s.kind(a) == Some(TokenKind::Ident) {
            return TargetRef::Named {
                name_at: a,
                index: IndexRef::None,
            };
        }
        if let Some(open) = s.whole_group(a, b, b"[") {
            return TargetRef::Inline(open);
        }
        if s.kind(a) == Some(TokenKind::Ident) {
            if let Some(open) = s.whole_group(a + 1, b, b"{") {
                let close = b - 1;
                let mut lit = Vec::new();
                for (x, y) in s.split_top(open + 1, close, b',') {
                    let v = (y == x + 1 && s.kind(x) == Some(TokenKind::Number))
                        .then(|| decode_text(s.text(x)).parse::<usize>().ok())
                        .flatten();
                    match v {
                        Some(v) => lit.push(v),
                        None => {
                            return TargetRef::Named {
                                name_at: a,
                                index: IndexRef::Expr,
                            };
                        }
                    }
                }
                return TargetRef::Named {
                    name_at: a,
                    index: IndexRef::Literal(lit),
                };
            }
            if let Some(open) = s.whole_group(a + 1, b, b"(") {
                let fname = s.text(a);
                if let Some(f) = RUNTIME_FUNCTIONS
                    .iter()
                    .find(|f| fname.eq_ignore_ascii_case(f.as_bytes()))
                {
                    let first = s
                        .split_top(open + 1, b - 1, b',')
                        .next()
                        .unwrap_or((open + 1, open + 1));
                    let inner = match self.target_ref(s, first.0, first.1) {
                        TargetRef::Via { .. } | TargetRef::Inline(_) => TargetRef::Other,
                        t => t,
                    };
                    let is_offset = fname.eq_ignore_ascii_case(b"Offs")
                        || fname.eq_ignore_ascii_case(b"RelTool");
                    let displacement_mm = if is_offset {
                        literal_displacement(s, &arguments(s, open + 1, b - 1))
                    } else {
                        None
                    };
                    return TargetRef::Via {
                        function: f,
                        inner: Box::new(inner),
                        displacement_mm,
                    };
                }
            }
        }
        TargetRef::Other
    }

    /// Indices into `list` of the literals of declaration `d` (none when they go to
    /// another list).
    fn literals(&self, d: usize, list: List) -> Range<usize> {
        let l = &self.lits[d];
        if l.list == list {
            l.start as usize..l.end as usize
        } else {
            0..0
        }
    }

    /// Target indices of a declaration (`range`) selected by an index reference.
    fn select<'s>(
        &'s self,
        range: Range<usize>,
        index: &IndexRef,
        index_of: impl Fn(usize) -> Option<&'s [usize]>,
    ) -> Range<usize> {
        match index {
            // The elements of a declaration are listed in index order (lexicographic, as
            // the aggregate is walked): a binary search, not a scan per move.
            IndexRef::Literal(want) => {
                let want = Some(want.as_slice());
                let at = range.start
                    + partition_point(range.len(), |k| index_of(range.start + k) < want);
                let end = at + partition_point(range.end - at, |k| index_of(at + k) == want);
                at..end
            }
            _ => range,
        }
    }

    /// Reads `ConfL \Off|\On` and `ConfJ \Off|\On` into the routine's configuration state.
    fn track_conf_switch(&mut self, s: &Stream<'a>, st: &Stmt, name: &[u8], lines: &LineIndex) {
        self.conf_routine(&st.routine);
        let linear = name.eq_ignore_ascii_case(b"ConfL");
        if !linear && !name.eq_ignore_ascii_case(b"ConfJ") {
            return;
        }
        let end = if s.is_op(st.end - 1, b";") {
            st.end - 1
        } else {
            st.end
        };
        let args = arguments(s, st.start + 1, end);
        let off = args.optional.iter().any(|(n, _)| s.is_kw(*n, "off"));
        let on = args.optional.iter().any(|(n, _)| s.is_kw(*n, "on"));
        let line = lines.line(s.span(st.start).start);
        let slot = if linear {
            &mut self.conf.linear_off_line
        } else {
            &mut self.conf.joint_off_line
        };
        if off {
            *slot = u32::try_from(line).ok();
        } else if on {
            *slot = None;
        }
    }

    /// Starts the configuration state of `routine` when a statement of another routine was
    /// read last.
    fn conf_routine(&mut self, routine: &Option<std::rc::Rc<str>>) {
        let same_routine = match (&self.conf.routine, routine) {
            // The statements of one routine share its name.
            (Some(a), Some(b)) => std::rc::Rc::ptr_eq(a, b) || a.eq_ignore_ascii_case(b),
            (None, None) => true,
            _ => false,
        };
        if !same_routine {
            self.conf = ConfState {
                routine: routine.clone(),
                ..ConfState::default()
            };
        }
    }

    /// The `ConfL\Off` / `ConfJ\Off` line in force for a move instruction named `name`.
    fn conf_off_for(&self, name: &[u8]) -> Option<u32> {
        let starts = |prefix: &[u8]| {
            name.get(..prefix.len())
                .is_some_and(|p| p.eq_ignore_ascii_case(prefix))
        };
        let joint = starts(b"movej") || starts(b"triggj");
        if joint {
            self.conf.joint_off_line
        } else {
            self.conf.linear_off_line
        }
    }

    /// Handles a move instruction; returns the `[` indices of inline targets it consumed.
    fn instruction(&mut self, s: &Stream<'a>, st: &Stmt, lines: &LineIndex) -> Vec<usize> {
        let mut consumed = Vec::new();
        let Some(name) = s.ident(st.start) else {
            return consumed;
        };
        if instructions::DISPLACEMENTS
            .iter()
            .any(|d| name.eq_ignore_ascii_case(d.as_bytes()))
        {
            self.found.displacements.push(Displacement {
                instruction: decode_text(name),
                line: lines.line(s.span(st.start).start),
            });
        }
        self.track_conf_switch(s, st, name, lines);
        let Some(layout) = instructions::layout(name) else {
            return consumed;
        };
        let end = if s.is_op(st.end - 1, b";") {
            st.end - 1
        } else {
            st.end
        };
        let mut args = std::mem::take(&mut self.args);
        arguments_into(s, st.start + 1, end, &mut args);
        let tool = layout
            .tool_index(args.positional.len())
            .and_then(|i| args.positional.get(i))
            .map(|&(a, b)| (a, b));
        let wobj = args
            .optional
            .iter()
            .find(|(n, _)| s.is_kw(*n, "wobj"))
            .and_then(|(_, v)| *v);
        let synchronised = args.optional.iter().any(|(n, _)| s.is_kw(*n, "id"));
        let text = |(a, b): (usize, usize)| s.range_span(a, b).slice(s.src);
        let context = self.move_context(name, tool.map(text), wobj.map(text), synchronised);
        let instr = context.instruction.clone();
        let line = lines.line(s.span(st.start).start);
        let span = s.range_span(st.start, st.end);
        let plain = self.share_context(context.clone());
        let usage = |b: &mut Self, role: TargetRole, via: Option<Arc<str>>, d: Option<[f64; 3]>| {
            let shared = if via.is_none() && d.is_none() {
                plain.clone()
            } else {
                b.share_context(UsageContext {
                    via,
                    displacement_mm: d,
                    ..context.clone()
                })
            };
            Usage::new(shared, role, line, span)
        };
        for &(pos, role) in layout.targets {
            let Some(&(a, b)) = args.positional.get(pos) else {
                continue;
            };
            match self.target_ref(s, a, b) {
                TargetRef::Inline(open) => {
                    consumed.push(open);
                    let u = usage(self, role, None, None);
                    self.inline_target(s, lines, open, role, u);
                }
                TargetRef::Named { name_at, index } => {
                    let u = usage(self, role, None, None);
                    self.attach(s, st, name_at, &index, u);
                    if role == TargetRole::SearchPoint {
                        let change = RuntimeChange::SearchResult {
                            instruction: instr.to_string(),
                            line,
                        };
                        self.change(s, st, name_at, &index, change);
                    }
                }
                TargetRef::Via {
                    function,
                    inner,
                    displacement_mm,
                } => {
                    if let TargetRef::Named { name_at, index } = *inner {
                        let via = Some(self.intern(function.as_bytes()));
                        let u = usage(self, role, via, displacement_mm);
                        self.attach(s, st, name_at, &index, u);
                    }
                }
                TargetRef::Other => {}
            }
        }
        if let Some((a, b)) = tool
            && let TargetRef::Named { name_at, index } = self.target_ref(s, a, b)
            && let Some(d) = self.resolve(s, name_at, &st.routine)
        {
            let u = usage(self, TargetRole::Tool, None, None);
            self.frame_usage(d, &index, u);
        }
        if let Some((a, b)) = wobj
            && let TargetRef::Named { name_at, index } = self.target_ref(s, a, b)
            && let Some(d) = self.resolve(s, name_at, &st.routine)
        {
            let u = usage(self, TargetRole::WorkObject, None, None);
            self.frame_usage(d, &index, u);
        }
        self.args = args;
        consumed
    }

    /// The context of a move named `name` (texts shared): with the tool's and the work
    /// object's texts, the `ConfL\Off`/`ConfJ\Off` line in force and whether it has `\ID`.
    fn move_context(
        &mut self,
        name: &'a [u8],
        tool: Option<&'a [u8]>,
        wobj: Option<&'a [u8]>,
        synchronised: bool,
    ) -> UsageContext {
        let conf_off_line = self.conf_off_for(name);
        UsageContext {
            instruction: self.intern(name),
            tool: tool.map(|t| self.intern(t)),
            wobj: wobj.map(|w| self.intern(w)),
            via: None,
            displacement_mm: None,
            conf_off_line,
            synchronised,
        }
    }

    /// Gives a tool's or work object's usage (`usage.role`) to the literals of declaration
    /// `d` selected by `index`.
    fn frame_usage(&mut self, d: usize, index: &IndexRef, usage: Usage) {
        if usage.role == TargetRole::Tool {
            let sel = self.select(self.literals(d, List::Tool), index, |i| {
                self.found.tools[i].index.as_deref()
            });
            for i in sel {
                self.found.tools[i].usages.push(usage.clone());
            }
        } else {
            let sel = self.select(self.literals(d, List::Wobj), index, |i| {
                self.found.wobjs[i].index.as_deref()
            });
            for i in sel {
                self.found.wobjs[i].usages.push(usage.clone());
            }
        }
    }

    fn inline_target(
        &mut self,
        s: &Stream<'a>,
        lines: &LineIndex,
        open: usize,
        role: TargetRole,
        usage: Usage,
    ) {
        // A plain robtarget literal (not a pose, nor a jointtarget): straight from the tokens.
        if role != TargetRole::JointTarget
            && let Some((span, v)) = plain_robtarget(s, open)
        {
            let i = self.push_robtarget(lines, span, v, None, None, None, None);
            self.found.robtargets[i].usages.push(usage);
            return;
        }
        self.with_aggregate(s, open, |b, agg| {
            b.inline_target_literal(s.src, lines, agg, role, usage);
        });
    }

    fn inline_target_literal(
        &mut self,
        src: &[u8],
        lines: &LineIndex,
        agg: &Agg,
        role: TargetRole,
        usage: Usage,
    ) {
        if role == TargetRole::JointTarget {
            if let Some((robax, extax)) = jointtarget_values(src, agg) {
                self.found.jointtargets.push(JointTarget {
                    name: None,
                    index: None,
                    declaration: None,
                    span: agg.span,
                    line: lines.line(agg.span.start),
                    robax,
                    extax,
                    usages: Usages::from(usage),
                    references: 0,
                });
            }
            return;
        }
        if pose_shaped(agg) {
            self.problems.push((
                agg.span,
                SyntaxProblem::PoseForRobtarget {
                    instruction: usage.instruction().to_string(),
                },
            ));
            return;
        }
        match robtarget_values(src, agg) {
            Ok(v) => {
                let i = self.push_robtarget(lines, agg.span, v, None, None, None, None);
                self.found.robtargets[i].usages.push(usage);
            }
            Err(p) => self.problems.push(p),
        }
    }

    fn attach(
        &mut self,
        s: &Stream<'a>,
        st: &Stmt,
        name_at: usize,
        index: &IndexRef,
        usage: Usage,
    ) {
        let d = self.resolve(s, name_at, &st.routine);
        self.attach_resolved(d, s.text(name_at), index, usage);
    }

    /// [`Builder::attach`] of a name (its bytes `name`) that resolved to `d`.
    fn attach_resolved(&mut self, d: Option<usize>, name: &[u8], index: &IndexRef, usage: Usage) {
        match d {
            Some(d) if self.found.decls[d].type_name() == "jointtarget" => {
                let sel = self.select(self.literals(d, List::Joint), index, |i| {
                    self.found.jointtargets[i].index.as_deref()
                });
                if !sel.is_empty() {
                    let last = sel.end - 1;
                    for i in sel.start..last {
                        self.found.jointtargets[i].usages.push(usage.clone());
                    }
                    self.found.jointtargets[last].usages.push(usage);
                }
            }
            Some(d) => {
                let sel = self.select(self.literals(d, List::Rob), index, |i| {
                    self.found.robtargets[i].index()
                });
                if !sel.is_empty() {
                    let last = sel.end - 1;
                    for i in sel.start..last {
                        self.found.robtargets[i].usages.push(usage.clone());
                    }
                    self.found.robtargets[last].usages.push(usage);
                } else if self.found.decls[d].type_name() == "robtarget" {
                    // An element of an array of names, by a literal index: the usage is the
                    // named data's (not every element's: that is quadratic in the array).
                    if let IndexRef::Literal(want) = index
                        && let Some(&l) = self.element_links.get(&(d, want.clone()))
                    {
                        let link = &self.found.links[l];
                        match link.to_decl {
                            Some(t) if t != d => {
                                self.attach_to_declaration(t, usage);
                                return;
                            }
                            None => {
                                let to = link.to.clone();
                                self.found.unresolved.push(&to, usage);
                                return;
                            }
                            Some(_) => {}
                        }
                    }
                    // No literal of its own (assigned at run time, or an array of names):
                    // the task linker passes the usage on.
                    self.found.declaration_usages.push((d, usage));
                }
            }
            None => {
                match std::str::from_utf8(name) {
                    // Identifiers are ASCII: their text is their bytes.
                    Ok(ascii) if ascii.is_ascii() => self.found.unresolved.push(ascii, usage),
                    _ => self.found.unresolved.push(&decode_text(name), usage),
                }
            }
        }
    }

    /// Gives `usage` to every robtarget literal of declaration `d` (a whole-value use), or to
    /// the declaration itself when it has none (the task linker passes it on).
    fn attach_to_declaration(&mut self, d: usize, usage: Usage) {
        if self.found.decls[d].type_name() != "robtarget" {
            return;
        }
        let sel = self.literals(d, List::Rob);
        if !sel.is_empty() {
            let last = sel.end - 1;
            for i in sel.start..last {
                self.found.robtargets[i].usages.push(usage.clone());
            }
            self.found.robtargets[last].usages.push(usage);
        } else {
            self.found.declaration_usages.push((d, usage));
        }
    }

    fn change(
        &mut self,
        s: &Stream<'a>,
        st: &Stmt,
        name_at: usize,
        index: &IndexRef,
        change: RuntimeChange,
    ) {
        if let Some(d) = self.resolve(s, name_at, &st.routine) {
            let sel = self.select(self.literals(d, List::Rob), index, |i| {
                self.found.robtargets[i].index()
            });
            for i in sel {
                self.found.robtargets[i].add_change(&change);
            }
        }
    }

    /// `name[{i}][.comp…] := expr;`
    fn assignment(&mut self, s: &Stream<'a>, st: &Stmt, lines: &LineIndex) {
        if s.kind(st.start) != Some(TokenKind::Ident) {
            return;
        }
        let Some(eq) = s.find_top(st.start, st.end, b":=") else {
            return;
        };
        let mut i = st.start + 1;
        let mut index = IndexRef::None;
        if s.is_op(i, b"{") {
            if let TargetRef::Named { index: ix, .. } = self.target_ref(s, st.start, s.skip(i)) {
                index = ix;
            }
            i = s.skip(i);
        }
        let comp_start = i;
        while i < eq {
            if s.is_op(i, b".") && s.kind(i + 1) == Some(TokenKind::Ident) {
                i += 2;
            } else if s.is_op(i, b"{") {
                i = s.skip(i);
            } else {
                return;
            }
        }
        if i != eq {
            return;
        }
        let component = (comp_start < eq)
            .then(|| text_of(s, comp_start + 1, eq).replace(char::is_whitespace, ""));
        // `p := q` or `p := q{i}` between robtarget names: moves to `p` reach `q`'s literal.
        if component.is_none() {
            let end = if s.is_op(st.end - 1, b";") {
                st.end - 1
            } else {
                st.end
            };
            let rhs = eq + 1;
            let whole_name = rhs < end
                && s.kind(rhs) == Some(TokenKind::Ident)
                && (rhs + 1 == end || (s.is_op(rhs + 1, b"{") && s.skip(rhs + 1) == end));
            if whole_name {
                let routine = st.routine.as_deref();
                let from_decl = self.resolve_name(s.text(st.start), routine);
                let to_decl = self.resolve_name(s.text(rhs), routine);
                let is_rt = |d: Option<usize>| {
                    d.is_none_or(|d| self.found.decls[d].type_name() == "robtarget")
                };
                if is_rt(from_decl) && is_rt(to_decl) && (from_decl.is_some() || to_decl.is_some())
                {
                    self.found.links.push(DataLink {
                        from: decode_text(s.text(st.start)),
                        from_decl,
                        to: decode_text(s.text(rhs)),
                        to_decl,
                        line: lines.line(s.span(st.start).start),
                        kind: DataLinkKind::Assignment,
                    });
                }
            }
        }
        let from = (eq + 1..st.end)
            .find(|&k| {
                s.is_op(k + 1, b"(")
                    && s.ident(k).is_some_and(|t| {
                        RUNTIME_FUNCTIONS
                            .iter()
                            .any(|f| t.eq_ignore_ascii_case(f.as_bytes()))
                    })
            })
            .map(|k| {
                let t = s.text(k);
                RUNTIME_FUNCTIONS
                    .iter()
                    .find(|f| t.eq_ignore_ascii_case(f.as_bytes()))
                    .map(|f| (*f).to_string())
                    .unwrap_or_default()
            });
        let line = lines.line(s.span(st.start).start);
        let change = RuntimeChange::Assigned {
            component,
            from,
            line,
        };
        self.change(s, st, st.start, &index, change);
    }

    /// `Offs(p, …)` / `RelTool(p, …)` anywhere in a statement.
    fn offsets(&mut self, s: &Stream<'a>, st: &Stmt, lines: &LineIndex) {
        for k in st.start..st.end {
            let Some(t) = s.ident(k) else { continue };
            let function = if t.eq_ignore_ascii_case(b"Offs") {
                "Offs"
            } else if t.eq_ignore_ascii_case(b"RelTool") {
                "RelTool"
            } else {
                continue;
            };
            if !s.is_op(k + 1, b"(") {
                continue;
            }
            let close = s.partner(k + 1).unwrap_or(k + 1);
            let Some((a, b)) = s.split_top(k + 2, close, b',').next() else {
                continue;
            };
            if let TargetRef::Named { name_at, index } = self.target_ref(s, a, b) {
                let change = RuntimeChange::Offset {
                    function: function.to_string(),
                    line: lines.line(s.span(k).start),
                };
                self.change(s, st, name_at, &index, change);
            }
        }
    }

    /// Robtarget-shaped literals anywhere else in a statement.
    fn inline_literals(
        &mut self,
        s: &Stream<'a>,
        st: &Stmt,
        lines: &LineIndex,
        consumed: &[usize],
    ) {
        let mut i = st.start;
        while i < st.end {
            if s.is_op(i, b"[") && s.partner(i).is_some() {
                if !consumed.contains(&i) {
                    self.with_aggregate(s, i, |b, agg| {
                        let mut found = Vec::new();
                        shaped_robtargets(agg, &mut Vec::new(), &mut found);
                        for (_, sub) in found {
                            if let Ok(v) = robtarget_values(s.src, &sub) {
                                b.push_robtarget(lines, sub.span, v, None, None, None, None);
                            }
                        }
                    });
                }
                i = s.skip(i);
            } else {
                i += 1;
            }
        }
    }
}

/// Collects robtarget-shaped numeric aggregates in `agg` with their 1-based member path.
fn shaped_robtargets<'t>(
    agg: &Agg<'t>,
    path: &mut Vec<usize>,
    out: &mut Vec<(Vec<usize>, Agg<'t>)>,
) {
    if robtarget_shaped(agg) {
        let numeric = agg.items().all(|it| match it {
            Item::Agg(a) => a.items().all(|x| matches!(x, Item::Number(..))),
            _ => false,
        });
        if numeric {
            out.push((path.clone(), *agg));
        }
        return;
    }
    for (k, item) in agg.items().enumerate() {
        if let Item::Agg(child) = item {
            path.push(k + 1);
            shaped_robtargets(&child, path, out);
            path.pop();
        }
    }
}

fn jointtarget_values(src: &[u8], agg: &Agg) -> Option<([Num; 6], [Num; 6])> {
    if agg.len() != 2 {
        return None;
    }
    Some((
        nums::<6>(src, &agg.item(0), "jointtarget", "robax").ok()?,
        nums::<6>(src, &agg.item(1), "jointtarget", "extax").ok()?,
    ))
}

fn tooldata(
    src: &[u8],
    agg: &Agg,
    name: String,
    index: Option<Vec<usize>>,
    d: usize,
    line: usize,
) -> Option<ToolData> {
    if agg.len() != 3 {
        return None;
    }
    let robhold = bool_item(src, &agg.item(0))?;
    let tframe = pose(src, &agg.item(1))?;
    let Item::Agg(load) = agg.item(2) else {
        return None;
    };
    if load.len() != 6 {
        return None;
    }
    Some(ToolData {
        name,
        index,
        declaration: Some(d),
        span: agg.span,
        line,
        robhold,
        tframe,
        mass: num_item(&load.item(0))?,
        cog: nums::<3>(src, &load.item(1), "tooldata", "cog").ok()?,
        aom: nums::<4>(src, &load.item(2), "tooldata", "aom").ok()?,
        inertia: [
            num_item(&load.item(3))?,
            num_item(&load.item(4))?,
            num_item(&load.item(5))?,
        ],
        usages: Usages::new(),
    })
}

fn wobjdata(
    src: &[u8],
    agg: &Agg,
    name: String,
    index: Option<Vec<usize>>,
    d: usize,
    line: usize,
) -> Option<WobjData> {
    if agg.len() != 5 {
        return None;
    }
    let ufmec = decode_text(agg.item(2).span().slice(src));
    let ufmec = ufmec.trim();
    let ufmec = ufmec
        .strip_prefix('"')?
        .strip_suffix('"')?
        .replace("\"\"", "\"");
    Some(WobjData {
        name,
        index,
        declaration: Some(d),
        span: agg.span,
        line,
        robhold: bool_item(src, &agg.item(0))?,
        ufprog: bool_item(src, &agg.item(1))?,
        ufmec,
        uframe: pose(src, &agg.item(3))?,
        oframe: pose(src, &agg.item(4))?,
        usages: Usages::new(),
    })
}

/// Spans of robtarget-shaped literals inside `!` comments (commented-out
/// code): not targets, never edited, reported so counts can be explained.
/// `comments` are the comment tokens that contain `[[`.
fn commented_robtargets(src: &[u8], comments: &[Span]) -> Vec<Span> {
    let mut out = Vec::new();
    let mut buf = AggBuf::default();
    for span in comments {
        let text = span.slice(src);
        let body = text.get(1..).unwrap_or(&[]);
        let (s, _) = Stream::new(body, Lexer::new(body), |_| {});
        let mut i = 0;
        while i < s.len() {
            if s.is_op(i, b"[") && s.partner(i).is_some() {
                let agg = aggregate(&s, i, &mut buf);
                let mut found = Vec::new();
                shaped_robtargets(&agg, &mut Vec::new(), &mut found);
                for (_, sub) in found {
                    let base = span.start + 1;
                    out.push(Span::new(base + sub.span.start, base + sub.span.end));
                }
                i = s.skip(i);
            } else {
                i += 1;
            }
        }
    }
    out
}

/// How many bytes of `src` are `b` (counted in byte lanes, 255 at a time: vectorised).
fn count_byte(src: &[u8], b: u8) -> usize {
    src.chunks(255)
        .map(|c| usize::from(c.iter().fold(0u8, |n, &x| n + u8::from(x == b))))
        .sum()
}

/// The number of leading `k` in `0..n` for which `pred` holds (`pred` must be true on a
/// prefix, false after it).
fn partition_point(n: usize, pred: impl Fn(usize) -> bool) -> usize {
    let (mut lo, mut hi) = (0, n);
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        if pred(mid) {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    lo
}

/// True for a plain RAPID identifier (a letter, then letters, digits or `_`).
fn is_identifier(text: &[u8]) -> bool {
    let mut it = text.iter();
    matches!(it.next(), Some(c) if c.is_ascii_alphabetic())
        && it.all(|c| c.is_ascii_alphanumeric() || *c == b'_')
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eq_caseless_is_eq_ignore_ascii_case() {
        // Every pair of bytes (each byte's case folding), and random texts of letters, digits,
        // `_`, `@`, `[`, `{`, DEL and Latin-1 bytes up to 20 long.
        for a in 0..=255u8 {
            for b in 0..=255u8 {
                assert_eq!(
                    eq_caseless(&[a], &[b]),
                    [a].eq_ignore_ascii_case(&[b]),
                    "{a} {b}"
                );
            }
        }
        let alphabet = b"aAzZ09_@[`{\x7f\xc0\xe0";
        let mut next = super::super::xorshift(0x9e37_79b9_7f4a_7c15);
        for _ in 0..20_000 {
            let len = (next() % 21) as usize;
            let a: Vec<u8> = (0..len)
                .map(|_| alphabet[(next() % alphabet.len() as u64) as usize])
                .collect();
            let b: Vec<u8> = a
                .iter()
                .map(|&c| match next() % 4 {
                    0 => c.to_ascii_uppercase(),
                    1 => c.to_ascii_lowercase(),
                    2 => alphabet[(next() % alphabet.len() as u64) as usize],
                    _ => c,
                })
                .collect();
            assert_eq!(
                eq_caseless(&a, &b),
                a.eq_ignore_ascii_case(&b),
                "{a:?} {b:?}"
            );
        }
        assert!(!eq_caseless(b"tool0", b"tool"));
    }

    #[test]
    fn count_byte_counts_every_occurrence() {
        let all = vec![b'['; 1000];
        assert_eq!(count_byte(&all, b'['), 1000);
        let mixed: Vec<u8> = (0..10_000u32)
            .map(|i| if i % 7 == 0 { b'[' } else { b'x' })
            .collect();
        assert_eq!(count_byte(&mixed, b'['), 1429);
        assert_eq!(count_byte(b"", b'['), 0);
    }

    #[test]
    fn a_plain_robtarget_reads_as_the_aggregate_walk_reads_it() {
        let literals: [&[u8]; 9] = [
            b"[[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]]",
            b"[ [ -1.5 , +2 ,3. ] ,[.5,-0,0,1E-3],[0,-1,0,1], [9E+09,1,2,3,4,-5]]",
            b"[[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9],[1]]",
            b"[[1,2,3,4],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]]",
            b"[[1,2,1e400],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]]",
            b"[[1,2,x],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]]",
            b"[[1,2,--3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]]",
            b"[[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9]]",
            b"[[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9],]",
        ];
        let (mut plain, mut robtargets) = (0, 0);
        for text in literals {
            let (s, problem) = Stream::new(text, Lexer::new(text), |_| {});
            assert!(problem.is_none());
            let mut buf = AggBuf::default();
            let agg = aggregate(&s, 0, &mut buf);
            let general = robtarget_values(text, &agg).ok().map(|v| (agg.span, v));
            // The spans read again from the text of a robtarget are the general walk's.
            if let Some((_, (t, r, c, e))) = &general {
                let spans: Vec<Span> = t.iter().chain(r).chain(c).chain(e).map(Num::span).collect();
                assert_eq!(
                    robtarget_number_spans(text, agg.span).map(|s| s.to_vec()),
                    Some(spans),
                    "{}",
                    String::from_utf8_lossy(text)
                );
                robtargets += 1;
            }
            // The byte reader, where it reads the literal, reads what the tokens give.
            if let Some(compact) = compact_number_spans(text, agg.span, 17) {
                assert_eq!(Some(compact), lexed_number_spans(text, agg.span));
                let first = first_number_spans(text, agg.span, 7).unwrap();
                assert_eq!(first[..7], compact[..7]);
            }
            let fast = plain_robtarget(&s, 0);
            if let Some(fast) = fast {
                plain += 1;
                assert_eq!(Some(fast), general, "{}", String::from_utf8_lossy(text));
            }
        }
        // The first two are plain robtargets; the rest are left to the general walk (and are
        // not robtargets).
        assert_eq!((plain, robtargets), (2, 2));
    }

    /// The corpus modules, as written and with spaces around every `,` (which the byte reader
    /// of number spans leaves to the lexed one); `None` without shared/ (unless `CI=true`).
    fn corpus_sources() -> Option<Vec<(String, Vec<u8>)>> {
        let mut out = Vec::new();
        for (name, src) in super::super::corpus_files()? {
            let spaced: Vec<u8> = src
                .iter()
                .flat_map(|&b| {
                    if b == b',' {
                        vec![b' ', b',', b' ']
                    } else {
                        vec![b]
                    }
                })
                .collect();
            out.push((name.clone(), src));
            out.push((format!("{name} (spaced)"), spaced));
        }
        Some(out)
    }

    /// The program and the problems of `src`, with plain robtarget declarations read from
    /// their bytes or not, and how many were.
    fn both_ways(name: &str, src: &[u8]) -> (String, String, usize) {
        let describe = |(p, errors, n): (Program, Vec<RapidError>, usize)| {
            let errors: Vec<String> = errors.iter().map(|e| e.to_string()).collect();
            (format!("{p:?} {errors:?}"), n)
        };
        let (fast, n) = describe(build_with(
            name,
            src.to_vec(),
            crate::rapid::model::MAX_SOURCE_BYTES,
            true,
        ));
        let (tokens, none) = describe(build_with(
            name,
            src.to_vec(),
            crate::rapid::model::MAX_SOURCE_BYTES,
            false,
        ));
        assert_eq!(none, 0);
        (fast, tokens, n)
    }

    #[test]
    fn declarations_read_from_their_bytes_are_those_read_from_their_tokens() {
        let rt = "[[1,-2.5,+3],[.5,0.5e0,1.,-0],[0,-1,0,1],[9E9,9E+09,9.0000E+09,9e9,9E9,1]]";
        let mut cases: Vec<String> = [
            "MODULE m\r\n CONST robtarget p := RT;\r\n PROC main()\r\n MoveL p, v10, z1, tool0;\r\n ENDPROC\r\nENDMODULE",
            "CONST robtarget p := RT;LOCAL PERS robtarget q:=RT ;\tTASK VAR robtarget r\t:=\tRT\t;",
            "PROC a() VAR robtarget p := RT; MoveL p, v, z, t; ENDPROC PROC b() VAR robtarget p := RT; ENDPROC",
            "CONST robtarget p := RT; ! comment\r\nCONST robtarget p := RT;",
            "CONST robtarget if := RT; CONST robtarget ENDMODULE := RT; CONST robtarget x := RT;",
            "CONST robtarget p := [[1,2],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];",
            "CONST robtarget p := [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,1e]];",
            "CONST robtarget p := [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,1.5.3]];",
            "CONST robtarget p := [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,--1]];",
            "CONST robtarget p := [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,1]] x;",
            "CONST robtarget p := RT",
            "CONST robtarget p{2} := [RT,RT]; CONST robtarget q := RT; p2 := q;",
            "CONST robtarget_x p := RT; CONST num p := 1; CONST robtarget p := RT;",
            "CONST robtarget p := RT;; CONST robtarget p := RT; MODULE x CONST robtarget y := RT;",
            "a. CONST robtarget p := RT; IF x THEN CONST robtarget q := RT; ENDIF",
            "CONST ROBTARGET P_1 := RT; MoveJ p_1, v, z, t;",
            "CONST robtarget p := [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,99999999999999999999]];",
            "CONST robtarget p := [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,1e400]];",
            "CONST robtarget p := [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]]\r\n;",
            "CONST robtarget p := RT; [ CONST robtarget q := RT;",
        ]
        .iter()
        .map(|c| c.replace("RT", rt))
        .collect();
        // Random statement soups of the same pieces.
        let pieces = [
            "CONST robtarget p := RT;",
            "CONST robtarget q:=RT;",
            "LOCAL VAR robtarget p := RT;",
            "PERS robtarget r := [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9]];",
            "PROC a()",
            "ENDPROC",
            "MoveL p, v1000, z10, tool0;",
            "MoveL q, v1000, z10, tool0\\WObj:=w;",
            "MoveL Offs(p,1,2,-3.5), v1000, fine, tool{2}\\WObj:=w;",
            "MoveL RelTool(q, 0, 0, 10 \\Rz:=45), v1000, z10, t;",
            "MoveL RT, v200, z1, tSpindle;",
            "MoveL Offs(RT,1,2,3), v200, z1, t\\WObj:=w;",
            "MoveL [[1,2],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]], v, z, t;",
            "MoveL [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,1e400]], v, z, t;",
            "MoveL [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]]x, v, z, t;",
            "MoveL [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]] , [RT], z, t;",
            "MoveAbsJ [[0,0,0,0,30,0],[9E9,9E9,9E9,9E9,9E9,9E9]], v, z, t;",
            // Moves of names only or with inline targets (`plain_move`), and near misses the
            // tokens must read.
            "MoveC [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]],RT, v, z, t;",
            "MoveL p, [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]], z, t;",
            "MoveL p, v, z, [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];",
            "MoveAbsJ [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]], v, z, t;",
            "MoveL [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]] \\Conc, v, z, t \\WObj:=w;",
            "MoveJ [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9]], v, z, t;",
            "MoveJ \\Conc, p, v1000, z10, t\\WObj:=w;",
            "movel P, V, Z, T \\WObj := W\\TLoad:=q ;",
            "MoveC p, q, v, z, t;",
            "MoveL p, v, z, t\\WObj;",
            "MoveL p, v, z, t \\ID:=id1 \\WObj:=w;",
            "MoveL p, v, z;",
            "MoveL p;",
            "MoveL p,, v, z, t;",
            "MoveL p q, v, z, t;",
            "MoveL p, v, z, t\\WObj:=w x;",
            "MoveL p, v, z, t\\WObj:=;",
            "MoveL p, v, z, t,;",
            "MoveL\t p ,\tv\t, z, t\t;",
            "MoveLDO p, v, z, t, do1, 1;",
            "MoveL p, v, z, t ! c\r\n;",
            "PDispOn p, t;",
            "PERS tooldata t := [TRUE,[[0,0,100],[1,0,0,0]],[1,[0,0,1],[1,0,0,0],0,0,0]];",
            "PERS wobjdata w := [FALSE,TRUE,\"\",[[0,0,0],[1,0,0,0]],[[0,0,0],[1,0,0,0]]];",
            "VAR jointtarget j := [[0,0,0,0,30,0],[9E9,9E9,9E9,9E9,9E9,9E9]];",
            "MoveAbsJ j, v, z, t;",
            "MoveC RT, RT, v, z, t;",
            "x := [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];",
            "a := Offs",
            "x := y{2}.trans.x + .5 * 2E3;",
            "ConfL\\Off;",
            "lbl:",
            "SearchL \\Stop, di1, p, q, v100, tool0;",
            "IF x THEN",
            "ENDIF",
            "p := q;",
            " ",
            "\r\n",
            "! c\r\n",
            "(",
            ")",
            ";",
            ".",
            "MODULE m",
            "ENDMODULE",
        ];
        let mut next = super::super::xorshift(0x5851_f42d_4c95_7f2d);
        for _ in 0..3000 {
            let len = 1 + next() % 12;
            let text: String = (0..len)
                .map(|_| pieces[(next() % pieces.len() as u64) as usize])
                .collect();
            cases.push(text.replace("RT", rt));
        }
        // A module large enough for the name cache: routines with local targets of the names
        // of global ones, names in other cases, undeclared names, the same name again.
        let mut big = String::from("MODULE big\r\n");
        for k in 0..5000 {
            big += &format!("CONST robtarget p{k} := RT;\r\n");
        }
        for r in ["a", "b", "c"] {
            big += &format!("PROC {r}()\r\n");
            if r != "c" {
                big += "VAR robtarget p7 := RT;\r\nVAR robtarget P12 := RT;\r\n";
            }
            for k in (0..5000).step_by(7) {
                big += &format!(
                    "MoveL p{k}, v1000, z10, tool{r}\\WObj:=w;\r\nMoveJ P{}, v100, fine, tool0;\r\nMoveL q{k}, v10, z1, t;\r\n",
                    k % 17
                );
            }
            big += "ENDPROC\r\n";
        }
        // Moves naming the targets in the order they are declared (found by
        // `resolve_predicted`), through names declared twice (p100), in another case, and
        // shadowed by a routine's own declaration (p7 and P12 in `a`).
        big += "CONST robtarget p100 := RT;\r\n";
        for r in ["a", "d"] {
            big += &format!("PROC {r}2()\r\n");
            for k in 0..5000 {
                let name = if k % 3 == 0 { "P" } else { "p" };
                big += &format!("MoveL {name}{k}, v1000, z10, tool0;\r\n");
            }
            big += "ENDPROC\r\n";
        }
        big += "PROC a()\r\nMoveL p6, v, z, t;\r\nMoveL p7, v, z, t;\r\nMoveL p8, v, z, t;\r\nENDPROC\r\n";
        big += "ENDMODULE\r\n";
        cases.push(big.replace("RT", rt));
        let mut read = 0;
        for (k, src) in cases.iter().enumerate() {
            let (fast, tokens, n) = both_ways(&format!("case{k}.mod"), src.as_bytes());
            assert_eq!(fast, tokens, "{src}");
            read += n;
        }
        assert!(read > 1000, "{read}");
        let Some(sources) = corpus_sources() else {
            return;
        };
        let mut read = 0;
        for (name, src) in sources {
            let (fast, tokens, n) = both_ways(&name, &src);
            assert!(fast == tokens, "{name}: the two ways differ");
            read += n;
        }
        assert!(
            read > 1000,
            "declarations read from their bytes in the corpus: {read}"
        );
    }

    #[test]
    fn inline_moves_as_cam_output_writes_them_are_kept_from_their_bytes() {
        // Every move of a CAM-style module (inline targets without spaces) is kept from its
        // bytes, and read later as its tokens would have been; one with a space inside its
        // literal goes through the tokens.
        let mut src = String::from("MODULE cam\r\n  PROC main()\r\n");
        for k in 0..200 {
            let space = if k == 7 { " " } else { "" };
            src += &format!(
                "    MoveL [[{k}.5,-150.000,163.140],[0.15681567,-0.10691838,0.98024130,{space}-0.05571625],[1,0,1,7],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], v200, z1, tSpindle;\r\n"
            );
        }
        src += "  ENDPROC\r\nENDMODULE\r\n";
        let (fast, tokens, n) = both_ways("cam.mod", src.as_bytes());
        assert_eq!(fast, tokens);
        // 198 of them kept: the first is read with the tokens of `PROC main()` (no `;` ends
        // a routine's head), and so is the one with a space; then 199 read again from their
        // bytes (`plain_move`: all but the one with a space).
        assert_eq!(n, 198 + 199);
        let (p, errors) = build("cam.mod", src.into_bytes());
        assert!(errors.is_empty());
        assert_eq!(p.robtargets().len(), 200);
        assert_eq!(p.robtargets()[3].trans_values(), [3.5, -150.0, 163.14]);
        assert_eq!(p.robtargets()[7].rot_values()[3], -0.05571625);
        assert!(p.robtargets().iter().all(|t| t.usages.len() == 1));
    }

    #[test]
    fn moves_of_names_are_read_from_their_bytes_as_their_tokens_read_them() {
        let rt = "[[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]]";
        let src = format!(
            "MODULE m\r\nCONST robtarget p := {rt};\r\nPERS tooldata t := [TRUE,[[0,0,100],[1,0,0,0]],[1,[0,0,1],[1,0,0,0],0,0,0]];\r\nPROC main()\r\nMoveL p, v, z, t;\r\nMoveL p, v, z, t;\r\nMoveJ p, v, z, t\\WObj:=w;\r\nMoveL p, v, z, t ! no\r\n;\r\nENDPROC\r\nENDMODULE\r\n"
        );
        let (fast, tokens, n) = both_ways("names.mod", src.as_bytes());
        assert_eq!(fast, tokens);
        // The declaration of p and the first move are read with the tokens of the module's
        // and the routine's heads (no `;` ends those), and the first move is then read from
        // its bytes; the next two are kept and read from their bytes; the one with a comment
        // is read from its tokens.
        assert_eq!(n, 1 + 2 * 2);
        let (p, errors) = build("names.mod", src.into_bytes());
        assert!(errors.is_empty());
        assert_eq!(p.robtargets()[0].usages.len(), 4);
        assert_eq!(p.tools.len(), 1);
        assert_eq!(p.tools[0].usages.len(), 4);
        assert_eq!(p.robtargets()[0].usages[2].instruction(), "MoveJ");
        assert_eq!(p.robtargets()[0].usages[2].wobj(), Some("w"));
        assert_eq!(p.robtargets()[0].references, 4);
    }

    #[test]
    fn mutated_moves_read_alike_from_their_bytes_and_their_tokens() {
        // Moves near the shapes `plain_move` reads, each byte of a template replaced, dropped
        // or doubled at random (brackets, separators, `\\`, `:=`, comments, Latin-1): read
        // from their bytes or by the tokens, the programs and the problems are the same.
        let rt = "[[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]]";
        let head = format!(
            "MODULE m\r\nCONST robtarget p := {rt};\r\nCONST robtarget q := {rt};\r\nPERS tooldata t := [TRUE,[[0,0,100],[1,0,0,0]],[1,[0,0,1],[1,0,0,0],0,0,0]];\r\nPERS wobjdata w := [FALSE,TRUE,\"\",[[0,0,0],[1,0,0,0]],[[0,0,0],[1,0,0,0]]];\r\nPROC main()\r\nMoveL p, v, z, t;\r\n"
        );
        let templates = [
            "MoveL p, v1000, z10, t\\WObj:=w;".to_string(),
            "MoveJ \\Conc, q, v, fine, t \\WObj:=w \\TLoad:=t;".to_string(),
            format!("MoveL {rt}, v200, z1, t\\WObj:=w;"),
            format!("MoveC {rt},q, v, z, t;"),
            "MoveL p, v, z, t \\ID:=i;".to_string(),
        ];
        let alphabet = b"pqtwvz0[],;\\:= \t.!\r\nE-9\xe9";
        let tail = b"\r\nMoveL q, v, z, t;\r\nENDPROC\r\nENDMODULE\r\n";
        let (_, _, without) = both_ways("m.mod", &[head.as_bytes(), &tail[2..]].concat());
        let mut next = super::super::xorshift(0xd1b5_4a32_d192_ed03);
        // Statements kept or read from their bytes beyond those of the module without one.
        let mut from_bytes = 0;
        for _ in 0..4000 {
            let template = templates[(next() % templates.len() as u64) as usize].as_bytes();
            let mut stmt = Vec::with_capacity(template.len() + 4);
            for &b in template {
                match next() % 40 {
                    0 => {}
                    1 => stmt.extend([b, b]),
                    2 => stmt.push(alphabet[(next() % alphabet.len() as u64) as usize]),
                    _ => stmt.push(b),
                }
            }
            let mut src = head.clone().into_bytes();
            src.extend_from_slice(&stmt);
            src.extend_from_slice(tail);
            let (fast, tokens, n) = both_ways("mutated.mod", &src);
            assert!(fast == tokens, "{}", String::from_utf8_lossy(&stmt));
            from_bytes += n.saturating_sub(without);
        }
        // Most mutations leave a move the bytes read (a kept move counts twice).
        assert!(from_bytes > 2000, "{from_bytes}");
    }

    #[test]
    fn number_spans_read_again_are_the_aggregate_walks_on_the_corpus() {
        let Some(sources) = corpus_sources() else {
            return;
        };
        let (mut targets, mut compact) = (0, 0);
        let mut buf = AggBuf::default();
        for (name, src) in sources {
            let (p, _) = build(&name, src.clone());
            for t in p.robtargets() {
                // The literal's tokens, walked as the parser walks an aggregate.
                let toks = Lexer::at(&src[..t.span().end], t.span().start);
                let (s, problem) = Stream::new(&src, toks, |_| {});
                assert!(problem.is_none(), "{name}: {}", t.label());
                let agg = aggregate(&s, 0, &mut buf);
                let (tr, rot, conf, ext) = robtarget_values(&src, &agg).expect("a robtarget");
                let nums: Vec<Num> = tr
                    .iter()
                    .chain(&rot)
                    .chain(&conf)
                    .chain(&ext)
                    .copied()
                    .collect();
                let spans = p.number_spans(t).expect("spans");
                for (k, n) in nums.iter().enumerate() {
                    assert_eq!(spans[k], n.span(), "{name}: {} number {k}", t.label());
                    assert_eq!(
                        t.values()[k].to_bits(),
                        n.value.to_bits(),
                        "{name}: {}",
                        t.label()
                    );
                }
                targets += 1;
                compact += usize::from(compact_number_spans(&src, t.span(), 17).is_some());
                let first = first_number_spans(&src, t.span(), 11).expect("spans");
                assert_eq!(first[..11], spans[..11], "{name}: {}", t.label());
            }
        }
        // Both readers are exercised: the corpus as written, and spaced.
        assert!(
            targets > 20_000 && compact > 5_000 && targets - compact > 5_000,
            "{targets} {compact}"
        );
    }

    #[test]
    fn a_source_beyond_the_limit_is_a_located_error_and_round_trips() {
        let src = b"MODULE m\r\n  CONST robtarget p := [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\r\nENDMODULE\r\n";
        let (p, errors) = build_within("big.mod", src.to_vec(), 20);
        assert_eq!(errors.len(), 1);
        let text = errors[0].to_string();
        assert!(
            text.starts_with("big.mod:1:1: the file is 102 bytes, more than the 20 bytes"),
            "{text}"
        );
        assert!(p.robtargets().is_empty());
        assert_eq!(p.to_bytes(), src.to_vec());
        let (p, errors) = build_within("big.mod", src.to_vec(), src.len());
        assert!(errors.is_empty());
        assert_eq!(
            p.number_spans(&p.robtargets()[0]).unwrap()[2].slice(src),
            b"3"
        );
    }
}
