//! Syntax layer: significant tokens, bracket matching, statements,
//! aggregates and instruction arguments.
//!
//! The parser does not build a full RAPID grammar. It reads what rapidfix
//! needs: it matches brackets (reporting unbalanced ones), cuts the token
//! stream into statements (at `;`, at `:` of labels and `CASE`, and around
//! block keywords such as `PROC`, `IF … THEN`, `ENDPROC`), parses aggregates
//! `[...]` into trees of numbers and other items, and splits instruction
//! arguments into positional and `\Name:=value` optional ones. Anything it
//! does not understand is simply not interpreted; no byte is ever dropped,
//! since the [`super::model::Program`] keeps the source (and re-lexes it when
//! its tokens are asked for).

use std::rc::Rc;

use super::error::SyntaxProblem;
use super::lexer::{Span, Token, TokenKind, number_value};

const NONE: u32 = u32::MAX;

/// Significant (non-trivia) tokens with their bracket partners: of a whole
/// text ([`Stream::new`]), or of the statements being read, refilled token by
/// token ([`Stream::push`], [`Stream::clear`]).
pub(crate) struct Stream<'a> {
    pub src: &'a [u8],
    /// The significant tokens.
    toks: Vec<Tok>,
    brackets: Brackets,
}

/// A significant token: its span (offsets are `u32`: sources are at most
/// [`super::model::MAX_SOURCE_BYTES`]), its kind and its bracket partner.
#[derive(Clone, Copy)]
struct Tok {
    start: u32,
    end: u32,
    /// Token index of the matching bracket, or [`NONE`].
    partner: u32,
    kind: TokenKind,
}

impl<'a> Stream<'a> {
    /// Builds the stream of significant tokens from `tokens` (all tokens of
    /// `src`, in order; trivia are handed to `trivia`) and matches brackets.
    /// Returns the first bracket problem, if any (brackets after it are
    /// unmatched).
    pub fn new(
        src: &'a [u8],
        tokens: impl IntoIterator<Item = Token>,
        mut trivia: impl FnMut(Token),
    ) -> (Stream<'a>, Option<(Span, SyntaxProblem)>) {
        let mut s = Stream::empty(src);
        for t in tokens {
            if t.kind.is_trivia() {
                trivia(t);
                continue;
            }
            s.push(t);
        }
        let problem = s.finish();
        (s, problem)
    }

    /// A stream of no tokens over `src` (at most
    /// [`super::model::MAX_SOURCE_BYTES`]), to be filled with [`Stream::push`].
    pub fn empty(src: &'a [u8]) -> Stream<'a> {
        debug_assert!(src.len() <= super::model::MAX_SOURCE_BYTES);
        Stream {
            src,
            toks: Vec::new(),
            brackets: Brackets::default(),
        }
    }

    /// Appends the significant token `t` (tokens come in source order) and
    /// matches it if it is a bracket.
    #[inline(always)]
    pub fn push(&mut self, t: Token) {
        let i = self.toks.len();
        self.toks.push(Tok {
            start: t.span.start as u32,
            end: t.span.end as u32,
            partner: NONE,
            kind: t.kind,
        });
        if t.kind == TokenKind::Op && t.span.len() == 1 {
            let b = self.src.get(t.span.start).copied().unwrap_or(0);
            if matches!(b, b'[' | b'(' | b'{' | b']' | b')' | b'}' | b';') {
                self.brackets.punctuation(i, b, t.span, &mut self.toks);
            }
        }
    }

    /// Forgets the tokens and the open brackets (keeping the storage).
    pub fn clear(&mut self) {
        self.toks.clear();
        self.brackets.stack.clear();
        self.brackets.problem = None;
    }

    /// Number of brackets open after the last token.
    pub fn open_brackets(&self) -> usize {
        self.brackets.stack.len()
    }

    /// True once a bracket problem was found (brackets after it stay unmatched).
    pub fn has_bracket_problem(&self) -> bool {
        self.brackets.problem.is_some()
    }

    /// The first bracket problem, counting brackets still open after the last token.
    pub fn finish(&mut self) -> Option<(Span, SyntaxProblem)> {
        self.brackets.finish()
    }

    #[inline]
    pub fn len(&self) -> usize {
        self.toks.len()
    }

    #[inline]
    pub fn span(&self, i: usize) -> Span {
        self.toks.get(i).map_or_else(Span::default, |t| {
            Span::new(t.start as usize, t.end as usize)
        })
    }

    /// Span from the start of token `a` to the end of token `b - 1`.
    #[inline]
    pub fn range_span(&self, a: usize, b: usize) -> Span {
        if a >= b {
            let s = self.span(a).start;
            return Span::new(s, s);
        }
        Span::new(self.span(a).start, self.span(b - 1).end)
    }

    #[inline]
    pub fn kind(&self, i: usize) -> Option<TokenKind> {
        self.toks.get(i).map(|t| t.kind)
    }

    #[inline]
    pub fn text(&self, i: usize) -> &'a [u8] {
        self.span(i).slice(self.src)
    }

    #[inline]
    pub fn is_op(&self, i: usize, op: &[u8]) -> bool {
        match self.toks.get(i) {
            Some(t) if t.kind == TokenKind::Op && (t.end - t.start) as usize == op.len() => {
                self.src.get(t.start as usize..t.end as usize) == Some(op)
            }
            _ => false,
        }
    }

    #[inline]
    pub fn is_kw(&self, i: usize, kw: &str) -> bool {
        self.kind(i) == Some(TokenKind::Ident) && self.text(i).eq_ignore_ascii_case(kw.as_bytes())
    }

    #[inline]
    pub fn ident(&self, i: usize) -> Option<&'a [u8]> {
        (self.kind(i) == Some(TokenKind::Ident)).then(|| self.text(i))
    }

    /// Matching bracket of token `i`, if it is a matched bracket.
    #[inline]
    pub fn partner(&self, i: usize) -> Option<usize> {
        self.toks
            .get(i)
            .map(|t| t.partner)
            .filter(|&p| p != NONE)
            .map(|p| p as usize)
    }

    /// Index after the bracketed group opened at `i`, or `i + 1` for other tokens.
    #[inline]
    pub fn skip(&self, i: usize) -> usize {
        match self.partner(i) {
            Some(p) if p > i => p + 1,
            _ => i + 1,
        }
    }

    /// The byte of token `i` if it is a one-byte operator.
    #[inline]
    pub fn op_byte(&self, i: usize) -> Option<u8> {
        match self.toks.get(i) {
            Some(t) if t.kind == TokenKind::Op && t.end == t.start + 1 => {
                self.src.get(t.start as usize).copied()
            }
            _ => None,
        }
    }

    /// True if token `i` is the one-byte operator `op`.
    #[inline]
    fn is_op_byte(&self, i: usize, op: u8) -> bool {
        match self.toks.get(i) {
            Some(t) if t.kind == TokenKind::Op && t.end == t.start + 1 => {
                self.src.get(t.start as usize) == Some(&op)
            }
            _ => false,
        }
    }

    /// Splits `a..b` at top-level occurrences of the one-byte operator
    /// `sep`: the ranges between them, in order (one empty range for `a == b`).
    pub fn split_top<'s>(&'s self, a: usize, b: usize, sep: u8) -> SplitTop<'s, 'a> {
        SplitTop {
            s: self,
            next: Some(a),
            end: b,
            sep,
        }
    }

    /// Index of the first top-level operator `op` in `a..b`.
    pub fn find_top(&self, a: usize, b: usize, op: &[u8]) -> Option<usize> {
        let mut i = a;
        while i < b {
            if self.is_op(i, op) {
                return Some(i);
            }
            i = self.skip(i).min(b);
        }
        None
    }

    /// If `a..b` is exactly one bracket group opened by `open`, returns the open index.
    pub fn whole_group(&self, a: usize, b: usize, open: &[u8]) -> Option<usize> {
        (b > a && self.is_op(a, open) && self.partner(a) == Some(b - 1)).then_some(a)
    }
}

/// Iterator of [`Stream::split_top`].
pub(crate) struct SplitTop<'s, 'a> {
    s: &'s Stream<'a>,
    /// Start of the next range; `None` when done.
    next: Option<usize>,
    end: usize,
    sep: u8,
}

impl Iterator for SplitTop<'_, '_> {
    type Item = (usize, usize);

    fn next(&mut self) -> Option<(usize, usize)> {
        let start = self.next?;
        let mut i = start;
        while i < self.end {
            if self.s.is_op_byte(i, self.sep) {
                self.next = Some(i + 1);
                return Some((start, i));
            }
            i = self.s.skip(i).min(self.end);
        }
        self.next = None;
        Some((start, self.end))
    }
}

/// Bracket matching, fed the one-byte punctuation tokens in order. It
/// stops at the first problem (a `;` inside open brackets is an unclosed
/// bracket; brackets after a problem stay unmatched).
#[derive(Default)]
struct Brackets {
    /// Open brackets: token index, span, byte.
    stack: Vec<(usize, Span, u8)>,
    problem: Option<(Span, SyntaxProblem)>,
}

impl Brackets {
    /// Token `i` is the one-byte operator `b`.
    fn punctuation(&mut self, i: usize, b: u8, span: Span, toks: &mut [Tok]) {
        if self.problem.is_some() {
            return;
        }
        match b {
            b'[' | b'(' | b'{' => {
                if self.stack.len() >= super::MAX_NESTING_DEPTH {
                    self.problem = Some((
                        span,
                        SyntaxProblem::NestingTooDeep {
                            limit: super::MAX_NESTING_DEPTH,
                        },
                    ));
                    return;
                }
                self.stack.push((i, span, b))
            }
            b';' => {
                if let Some(&(_, open_span, open)) = self.stack.last() {
                    self.problem = Some((
                        open_span,
                        SyntaxProblem::UnclosedBracket {
                            open: char::from(open),
                        },
                    ));
                }
            }
            b']' | b')' | b'}' => {
                let want = match b {
                    b']' => b'[',
                    b')' => b'(',
                    _ => b'{',
                };
                match self.stack.pop() {
                    Some((open_at, _, open)) if open == want => {
                        toks[open_at].partner = i as u32;
                        toks[i].partner = open_at as u32;
                    }
                    Some((_, _, open)) => {
                        self.problem = Some((
                            span,
                            SyntaxProblem::UnexpectedClose {
                                found: char::from(b),
                                expected: Some(char::from(closer(open))),
                            },
                        ));
                    }
                    None => {
                        self.problem = Some((
                            span,
                            SyntaxProblem::UnexpectedClose {
                                found: char::from(b),
                                expected: None,
                            },
                        ));
                    }
                }
            }
            _ => {}
        }
    }

    /// The first problem, counting brackets still open at the end.
    fn finish(&mut self) -> Option<(Span, SyntaxProblem)> {
        if self.problem.is_none()
            && let Some(&(_, open_span, open)) = self.stack.last()
        {
            self.problem = Some((
                open_span,
                SyntaxProblem::UnclosedBracket {
                    open: char::from(open),
                },
            ));
        }
        self.problem.take()
    }
}

fn closer(open: u8) -> u8 {
    match open {
        b'(' => b')',
        b'{' => b'}',
        _ => b']',
    }
}

/// One statement: significant-token range `start..end` (the `;` included
/// when present) and the routine it is in.
#[derive(Debug, Clone)]
pub(crate) struct Stmt {
    pub start: usize,
    pub end: usize,
    pub routine: Option<Rc<str>>,
}

/// How a keyword cuts the token stream into statements.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Cut {
    /// Ends the statement before it and stands alone (`THEN`, `ENDPROC`, …).
    Separator,
    /// Starts a new statement (`IF`, `PROC`, `MODULE`, …).
    Starter,
}

/// The [`Cut`] of an identifier (compared case-insensitively), if it is a
/// block keyword. Separators: `then do else endif endwhile endfor endtest
/// endproc endfunc endtrap endmodule endrecord backward undo error default`;
/// starters: `if elseif while for test case record module proc func trap`.
/// True for an identifier that cuts statements (a block keyword, see [`cut_of`]).
pub(crate) fn is_block_keyword(ident: &[u8]) -> bool {
    cut_of(ident).is_some()
}

/// The block keywords of [`cut_of`], lower-case.
const BLOCK_KEYWORDS: [&[u8]; 27] = [
    b"then",
    b"do",
    b"else",
    b"endif",
    b"endwhile",
    b"endfor",
    b"endtest",
    b"endproc",
    b"endfunc",
    b"endtrap",
    b"endmodule",
    b"endrecord",
    b"backward",
    b"undo",
    b"error",
    b"default",
    b"if",
    b"elseif",
    b"while",
    b"for",
    b"test",
    b"case",
    b"record",
    b"module",
    b"proc",
    b"func",
    b"trap",
];

/// Per first byte (either case): bit `n` is set when a block keyword of `n` bytes starts with
/// it. Most identifiers (`MoveL`, `v1000`, `tool0`) are told apart by it at once.
static KEYWORD_LENGTHS: [u16; 256] = {
    let mut t = [0u16; 256];
    let mut k = 0;
    while k < BLOCK_KEYWORDS.len() {
        let w = BLOCK_KEYWORDS[k];
        let c = w[0] as usize;
        t[c] |= 1 << w.len();
        t[c - 32] |= 1 << w.len();
        k += 1;
    }
    t
};

fn cut_of(ident: &[u8]) -> Option<Cut> {
    const LONGEST: usize = 9;
    if ident.len() < 2 || ident.len() > LONGEST {
        return None;
    }
    if KEYWORD_LENGTHS[usize::from(ident[0])] & (1 << ident.len()) == 0 {
        return None;
    }
    let mut buf = [0u8; LONGEST];
    let lower = &mut buf[..ident.len()];
    lower.copy_from_slice(ident);
    lower.make_ascii_lowercase();
    match &*lower {
        b"then" | b"do" | b"else" | b"endif" | b"endwhile" | b"endfor" | b"endtest"
        | b"endproc" | b"endfunc" | b"endtrap" | b"endmodule" | b"endrecord" | b"backward"
        | b"undo" | b"error" | b"default" => Some(Cut::Separator),
        b"if" | b"elseif" | b"while" | b"for" | b"test" | b"case" | b"record" | b"module"
        | b"proc" | b"func" | b"trap" => Some(Cut::Starter),
        _ => None,
    }
}

/// `k` whole units (a token or a bracket group) from token `from`: the index
/// after them, and whether the stream held all `k` (the index stops at its end).
fn units(s: &Stream, from: usize, k: usize) -> (usize, bool) {
    let mut e = from;
    for _ in 0..k {
        if e >= s.len() {
            return (e, false);
        }
        e = s.skip(e);
    }
    (e, true)
}

/// Cuts a stream into statements, resumably: the stream may be handed over
/// growing, cut after each top-level `;` (all brackets before it are matched),
/// and cleared once every token of it is in a returned statement
/// ([`Cutter::done`], then [`Cutter::restart`]). The statements are those the
/// whole stream would be cut into: a block header whose end lies past the last
/// token is not cut until more tokens (or the end) are there.
#[derive(Default)]
pub(crate) struct Cutter {
    /// First token of the statement being read.
    start: usize,
    /// Next token to look at.
    i: usize,
    /// The routine being read.
    routine: Option<Rc<str>>,
}

impl Cutter {
    /// Cuts the tokens of `s` from where the last call stopped, appending the
    /// complete statements to `out`. With `at_end`, `s` ends with the last
    /// token of the text and what remains is the last statement.
    pub fn cut(&mut self, s: &Stream, at_end: bool, out: &mut Vec<Stmt>) {
        let push = |out: &mut Vec<Stmt>, a: usize, b: usize, r: &Option<Rc<str>>| {
            if b > a {
                out.push(Stmt {
                    start: a,
                    end: b,
                    routine: r.clone(),
                });
            }
        };
        let n = s.len();
        let (mut start, mut i) = (self.start, self.i);
        while i < n {
            let cut = s.ident(i).and_then(cut_of);
            if cut == Some(Cut::Separator) {
                let mut e = i + 1;
                if s.is_kw(i, "error") {
                    if e >= n && !at_end {
                        break;
                    }
                    if s.is_op(e, b"(") {
                        e = s.skip(e);
                    }
                }
                push(out, start, i, &self.routine);
                if s.is_kw(i, "endproc")
                    || s.is_kw(i, "endfunc")
                    || s.is_kw(i, "endtrap")
                    || s.is_kw(i, "endmodule")
                {
                    self.routine = None;
                }
                push(out, i, e, &self.routine);
                start = e;
                i = e;
                continue;
            }
            if cut == Some(Cut::Starter) {
                // `LOCAL PROC`, `LOCAL FUNC`: keep the qualifier with the header.
                let only_qualifier =
                    i == start + 1 && (s.is_kw(start, "local") || s.is_kw(start, "task"));
                // Header ends are counted in whole units (a token or a bracket
                // group) so a statement never starts inside brackets. `short`:
                // a token past the end was needed.
                let mut short = false;
                let mut routine = None;
                let header_end = if s.is_kw(i, "module") {
                    let (mut e, all) = units(s, i, 2);
                    short |= !all || e >= n;
                    if s.is_op(e, b"(") {
                        e = s.skip(e);
                    }
                    Some(e)
                } else if s.is_kw(i, "proc") || s.is_kw(i, "func") || s.is_kw(i, "trap") {
                    let name_at = if s.is_kw(i, "func") {
                        let (e, all) = units(s, i, 2);
                        short |= !all;
                        e
                    } else {
                        i + 1
                    };
                    short |= name_at >= n;
                    routine = Some(
                        s.ident(name_at)
                            .map(|t| Rc::from(String::from_utf8_lossy(t).as_ref())),
                    );
                    let (mut e, all) = units(s, name_at, 1);
                    short |= !all || e >= n;
                    if s.is_op(e, b"(") {
                        e = s.skip(e);
                    }
                    Some(e)
                } else if s.is_kw(i, "record") {
                    let (e, all) = units(s, i, 2);
                    short |= !all;
                    Some(e)
                } else {
                    None
                };
                if short && !at_end {
                    break;
                }
                if !only_qualifier {
                    push(out, start, i, &self.routine);
                    start = i;
                }
                if let Some(r) = routine {
                    self.routine = r;
                }
                if let Some(e) = header_end {
                    push(out, start, e, &self.routine);
                    start = e;
                    i = e;
                    continue;
                }
                i += 1;
                continue;
            }
            if s.is_op(i, b";") || s.is_op(i, b":") {
                push(out, start, i + 1, &self.routine);
                start = i + 1;
                i += 1;
                continue;
            }
            i = s.skip(i);
        }
        if at_end {
            push(out, start, n.min(i.max(start)), &self.routine);
            start = n;
            i = i.max(n);
        }
        self.start = start;
        self.i = i;
    }

    /// The routine being read (`None` at module level).
    pub fn routine(&self) -> &Option<Rc<str>> {
        &self.routine
    }

    /// True when every token of `s` is in a returned statement.
    pub fn done(&self, s: &Stream) -> bool {
        self.start == s.len() && self.i >= s.len()
    }

    /// Starts over at token 0 (after the stream was cleared); the routine
    /// being read is kept.
    pub fn restart(&mut self) {
        self.start = 0;
        self.i = 0;
    }
}

/// Cuts a whole stream into statements.
#[cfg(test)]
pub(crate) fn statements(s: &Stream) -> Vec<Stmt> {
    let mut out = Vec::new();
    Cutter::default().cut(s, true, &mut out);
    out
}

/// One component of an aggregate (a view into an [`AggBuf`]).
#[derive(Debug, Clone, Copy)]
pub(crate) enum Item<'t> {
    /// A literal number, with an optional sign.
    Number(f64, Span),
    /// A nested aggregate.
    Agg(Agg<'t>),
    /// Anything else (identifier, string, expression, nothing).
    Other(Span),
}

impl Item<'_> {
    pub fn span(&self) -> Span {
        match self {
            Item::Number(_, s) | Item::Other(s) => *s,
            Item::Agg(a) => a.span,
        }
    }
}

/// An aggregate `[item, item, ...]` (a view into an [`AggBuf`]).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Agg<'t> {
    pub span: Span,
    /// Its own items.
    items: &'t [Node],
    /// Every node of the parsed aggregate tree (nested items live there).
    nodes: &'t [Node],
}

impl<'t> Agg<'t> {
    /// Number of items.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// Item `k` (`k < len()`).
    pub fn item(&self, k: usize) -> Item<'t> {
        self.view(self.items[k])
    }

    /// The items in order.
    pub fn items(&self) -> impl Iterator<Item = Item<'t>> + 't {
        let nodes = self.nodes;
        self.items.iter().map(move |&n| view(nodes, n))
    }

    fn view(&self, node: Node) -> Item<'t> {
        view(self.nodes, node)
    }
}

fn view(nodes: &[Node], node: Node) -> Item<'_> {
    match node {
        Node::Number(v, span) => Item::Number(v, span),
        Node::Other(span) => Item::Other(span),
        Node::Agg { span, first, len } => Item::Agg(Agg {
            span,
            items: &nodes[first..first + len],
            nodes,
        }),
    }
}

/// Storage of a parsed aggregate tree, reused from one aggregate to the
/// next: the items of each (nested) aggregate are consecutive nodes, so
/// parsing allocates nothing once the buffer has grown.
#[derive(Debug, Default)]
pub(crate) struct AggBuf {
    nodes: Vec<Node>,
    /// Token ranges of the items of the aggregates being parsed (a stack:
    /// each level's ranges sit above its parent's).
    ranges: Vec<(usize, usize)>,
}

/// A stored item; a nested aggregate refers to its items by position.
#[derive(Debug, Clone, Copy)]
enum Node {
    Number(f64, Span),
    Agg {
        span: Span,
        first: usize,
        len: usize,
    },
    Other(Span),
}

/// Parses the aggregate whose `[` is token `open` (which must be matched)
/// into `buf`, replacing what it held.
pub(crate) fn aggregate<'t>(s: &Stream, open: usize, buf: &'t mut AggBuf) -> Agg<'t> {
    buf.nodes.clear();
    buf.ranges.clear();
    let root = aggregate_node(s, open, buf);
    let Node::Agg { span, first, len } = root else {
        unreachable!("aggregate_node returns an aggregate")
    };
    Agg {
        span,
        items: &buf.nodes[first..first + len],
        nodes: &buf.nodes,
    }
}

/// One open aggregate of [`aggregate_node`]'s explicit stack: its slots in `buf.nodes`, its
/// item ranges in `buf.ranges` and the next item to fill.
struct Level {
    first: usize,
    len: usize,
    next: usize,
    base: usize,
}

/// Reserves the slots of the aggregate opened at `open` and pushes its item ranges.
fn open_level(s: &Stream, open: usize, buf: &mut AggBuf) -> (Span, Level) {
    let close = s.partner(open).unwrap_or(open);
    let span = Span::new(s.span(open).start, s.span(close).end);
    let base = buf.ranges.len();
    if close > open + 1 {
        buf.ranges.extend(s.split_top(open + 1, close, b','));
    }
    let len = buf.ranges.len() - base;
    // This level's slots first, so its items stay consecutive.
    let first = buf.nodes.len();
    buf.nodes.resize(first + len, Node::Other(Span::default()));
    (
        span,
        Level {
            first,
            len,
            next: 0,
            base,
        },
    )
}

/// Appends the items of the aggregate opened at `open` (then those of its nested aggregates,
/// depth first) to `buf.nodes` and returns its node. Iterative (an explicit stack), so that
/// no nesting depth can overflow the thread's stack.
fn aggregate_node(s: &Stream, open: usize, buf: &mut AggBuf) -> Node {
    let (span, root) = open_level(s, open, buf);
    let (first, len) = (root.first, root.len);
    let mut stack = vec![root];
    while let Some(top) = stack.last_mut() {
        if top.next == top.len {
            buf.ranges.truncate(top.base);
            stack.pop();
            continue;
        }
        let slot = top.first + top.next;
        let (a, b) = buf.ranges[top.base + top.next];
        top.next += 1;
        if let Some(open) = s.whole_group(a, b, b"[") {
            let (span, level) = open_level(s, open, buf);
            buf.nodes[slot] = Node::Agg {
                span,
                first: level.first,
                len: level.len,
            };
            stack.push(level);
        } else {
            buf.nodes[slot] = leaf_node(s, a, b);
        }
    }
    Node::Agg { span, first, len }
}

/// A number (optionally signed) or any other item that is not an aggregate.
fn leaf_node(s: &Stream, a: usize, b: usize) -> Node {
    let signed = b == a + 2 && (s.is_op(a, b"-") || s.is_op(a, b"+"));
    let num_at = if signed { a + 1 } else { a };
    if (b == a + 1 || signed)
        && s.kind(num_at) == Some(TokenKind::Number)
        && let Some(v) = number_value(s.text(num_at))
    {
        let v = if s.is_op(a, b"-") { -v } else { v };
        return Node::Number(v, s.range_span(a, b));
    }
    Node::Other(s.range_span(a, b))
}

/// Instruction arguments: positional ranges and optional `\Name[:=value]`.
#[derive(Debug, Default)]
pub(crate) struct Args {
    pub positional: Vec<(usize, usize)>,
    /// (name token index, value range) of each optional argument.
    pub optional: Vec<(usize, Option<(usize, usize)>)>,
}

/// Splits `a..b` (the tokens after the instruction name, without `;`) into arguments.
pub(crate) fn arguments(s: &Stream, a: usize, b: usize) -> Args {
    let mut args = Args::default();
    arguments_into(s, a, b, &mut args);
    args
}

/// [`arguments`] into `args` (emptied first), reusing its storage.
pub(crate) fn arguments_into(s: &Stream, a: usize, b: usize, args: &mut Args) {
    args.positional.clear();
    args.optional.clear();
    if a >= b {
        return;
    }
    for (sa, sb) in s.split_top(a, b, b',') {
        let pos_end = s.find_top(sa, sb, b"\\").unwrap_or(sb);
        if pos_end > sa {
            args.positional.push((sa, pos_end));
        }
        let mut i = pos_end;
        while i < sb {
            // i is at a `\`.
            let name = i + 1;
            let next = s.find_top(name.min(sb), sb, b"\\").unwrap_or(sb);
            let value = if name + 1 < next && s.is_op(name + 1, b":=") {
                Some((name + 2, next))
            } else {
                None
            };
            if name < next {
                args.optional.push((name, value));
            }
            i = next.max(i + 1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rapid::lexer::Lexer;

    /// (byte span, routine) of each statement.
    type Cut = Vec<(Span, Option<String>)>;

    fn whole(src: &[u8]) -> Option<Cut> {
        let (s, problem) = Stream::new(src, Lexer::new(src), |_| {});
        if problem.is_some() {
            return None;
        }
        Some(
            statements(&s)
                .iter()
                .map(|st| {
                    (
                        s.range_span(st.start, st.end),
                        st.routine.as_deref().map(String::from),
                    )
                })
                .collect(),
        )
    }

    /// Cut as `extract` does: after each top-level `;`, clearing when all is cut.
    fn chunked(src: &[u8]) -> Cut {
        let mut s = Stream::empty(src);
        let mut cutter = Cutter::default();
        let mut out = Vec::new();
        let mut stmts = Vec::new();
        let mut take = |s: &Stream, stmts: &mut Vec<Stmt>| {
            for st in stmts.drain(..) {
                out.push((
                    s.range_span(st.start, st.end),
                    st.routine.as_deref().map(String::from),
                ));
            }
        };
        for t in Lexer::new(src) {
            if t.kind.is_trivia() {
                continue;
            }
            s.push(t);
            if t.span.slice(src) == b";" && s.open_brackets() == 0 {
                cutter.cut(&s, false, &mut stmts);
                take(&s, &mut stmts);
                if cutter.done(&s) {
                    s.clear();
                    cutter.restart();
                }
            }
        }
        cutter.cut(&s, true, &mut stmts);
        take(&s, &mut stmts);
        out
    }

    #[test]
    fn cutting_statement_by_statement_is_cutting_the_whole_stream() {
        let sources: [&[u8]; 8] = [
            b"MODULE m(SYSMODULE)\r\n CONST robtarget p:=[[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\r\n PROC main()\r\n MoveL p,v1000,z10,tool0;\r\n IF a THEN b; ELSE c; ENDIF\r\n ENDPROC\r\nENDMODULE\r\n",
            b"PROC;(a) x; FUNC num;f(b) y; ENDFUNC",
            b"MODULE;(x) a; MODULE ; b;",
            b"ERROR;(1) a; ERROR ; (2); TRAP;t; RECORD ; r;",
            b"LOCAL PROC p() a:=Offs; (q,1,2,3); ENDPROC TASK FUNC num f() RETURN 1; ENDFUNC",
            b"a. IF b THEN; p.x; .FUNC; q",
            b"FUNC",
            b"x; PROC",
        ];
        for src in sources {
            assert_eq!(
                Some(chunked(src)),
                whole(src),
                "{}",
                String::from_utf8_lossy(src)
            );
        }
        // Random statement soups: every balanced one cuts the same both ways.
        let words: [&str; 24] = [
            "PROC",
            "FUNC",
            "TRAP",
            "MODULE",
            "RECORD",
            "ERROR",
            "ENDPROC",
            "ENDMODULE",
            "IF",
            "THEN",
            "LOCAL",
            "TASK",
            "num",
            "p",
            ";",
            ";",
            ":",
            "(",
            ")",
            "[",
            "]",
            "1",
            ",",
            "Offs",
        ];
        let mut next = super::super::xorshift(0x2545_f491_4f6c_dd1d);
        let mut balanced = 0;
        for _ in 0..20_000 {
            let len = 1 + next() % 14;
            let text: Vec<&str> = (0..len).map(|_| words[(next() % 24) as usize]).collect();
            let src = text.join(" ");
            if let Some(w) = whole(src.as_bytes()) {
                balanced += 1;
                assert_eq!(chunked(src.as_bytes()), w, "{src}");
            }
        }
        assert!(balanced > 5_000, "{balanced}");
    }
}
