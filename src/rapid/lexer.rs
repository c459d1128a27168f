//! Lossless lexer over raw bytes.
//!
//! RAPID files are ISO-8859-1 (sometimes UTF-8) text with CRLF, LF or mixed
//! line endings, so the lexer works on `&[u8]` and never decodes. Every byte
//! of the input belongs to exactly one [`Token`]; the spans tile the input, so
//! concatenating the tokens reproduces it byte for byte. Whitespace, line
//! breaks, `!` comments and the `%%%` header are trivia tokens. Problems
//! (an unterminated string, a NUL byte) are reported beside the tokens and
//! never stop the lexer.

use super::error::SyntaxProblem;

/// A half-open byte range `start..end` into the source.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct Span {
    /// First byte.
    pub start: usize,
    /// One past the last byte.
    pub end: usize,
}

impl Span {
    /// A span from `start` to `end`.
    pub fn new(start: usize, end: usize) -> Span {
        Span { start, end }
    }

    /// Number of bytes covered.
    pub fn len(&self) -> usize {
        self.end.saturating_sub(self.start)
    }

    /// True when the span covers no bytes.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The bytes of `src` covered by the span (empty if out of range).
    pub fn slice<'a>(&self, src: &'a [u8]) -> &'a [u8] {
        src.get(self.start..self.end).unwrap_or(&[])
    }
}

/// What kind of text a token is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TokenKind {
    /// Identifier or keyword (`[A-Za-z_][A-Za-z0-9_]*`, compared case-insensitively).
    Ident,
    /// Unsigned number literal: `3`, `3.5`, `.5`, `1.`, `245E-2`, `9.0000E+09`.
    Number,
    /// String literal including its quotes (`""` inside is an escaped quote).
    String,
    /// `!` comment up to (not including) the line break.
    Comment,
    /// Spaces, tabs, form feeds.
    Whitespace,
    /// One line break: `\n`, `\r\n` or a lone `\r`.
    Newline,
    /// A `%%% ... %%%` header block.
    Header,
    /// Operator or punctuation: `:=`, `<>`, `<=`, `>=` or one ASCII symbol.
    Op,
    /// Any other byte (non-ASCII outside strings/comments, control bytes).
    Unknown,
}

impl TokenKind {
    /// True for tokens that carry no meaning for the parser.
    pub fn is_trivia(self) -> bool {
        matches!(
            self,
            TokenKind::Comment | TokenKind::Whitespace | TokenKind::Newline | TokenKind::Header
        )
    }
}

/// One token: its kind and the bytes it covers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Token {
    /// Kind.
    pub kind: TokenKind,
    /// Bytes covered.
    pub span: Span,
}

/// Result of lexing: the tokens (always covering all input) and problems found.
#[derive(Debug, Default)]
pub struct Lexed {
    /// Tokens in source order; their spans tile the input.
    pub tokens: Vec<Token>,
    /// Problems with the span they concern.
    pub problems: Vec<(Span, SyntaxProblem)>,
}

/// What the first byte of a token says about it (see [`Lexer::next`]).
#[derive(Clone, Copy)]
enum Class {
    Lf,
    Cr,
    /// Space, tab, vertical tab, form feed.
    Space,
    Bang,
    Quote,
    /// A `%%%` header, or else an operator.
    Percent,
    Digit,
    /// A number (`.5`), or else an operator.
    Dot,
    /// A letter or `_`.
    Alpha,
    /// `:`, `<`, `>`: may start a two-byte operator.
    Compare,
    /// Any other one-byte operator.
    Op,
    Other,
}

/// The [`Class`] of every byte.
static CLASS: [Class; 256] = {
    let mut t = [Class::Other; 256];
    let mut b = 0;
    while b < 256 {
        let c = b as u8;
        t[b] = match c {
            b'\n' => Class::Lf,
            b'\r' => Class::Cr,
            b' ' | b'\t' | 0x0b | 0x0c => Class::Space,
            b'!' => Class::Bang,
            b'"' => Class::Quote,
            b'%' => Class::Percent,
            b'0'..=b'9' => Class::Digit,
            b'.' => Class::Dot,
            b'A'..=b'Z' | b'a'..=b'z' | b'_' => Class::Alpha,
            b':' | b'<' | b'>' => Class::Compare,
            _ if is_single_op(c) => Class::Op,
            _ => Class::Other,
        };
        b += 1;
    }
    t
};

/// Bytes that continue an identifier: `[A-Za-z0-9_]`.
static IDENT_BYTE: [bool; 256] = {
    let mut t = [false; 256];
    let mut b = 0;
    while b < 256 {
        t[b] = (b as u8).is_ascii_alphanumeric() || b == b'_' as usize;
        b += 1;
    }
    t
};

/// End of the identifier starting at `i` (`[A-Za-z_][A-Za-z0-9_]*`, as the lexer reads
/// one), or `None` when none starts there.
pub(crate) fn ident_end(src: &[u8], i: usize) -> Option<usize> {
    match src.get(i) {
        Some(c) if c.is_ascii_alphabetic() || *c == b'_' => {}
        _ => return None,
    }
    let mut e = i + 1;
    while let Some(&c) = src.get(e)
        && IDENT_BYTE[usize::from(c)]
    {
        e += 1;
    }
    Some(e)
}

/// One-byte operators and punctuation (`:`, `<`, `>` may start two-byte ones).
const fn is_single_op(b: u8) -> bool {
    matches!(
        b,
        b'+' | b'-'
            | b'*'
            | b'/'
            | b'<'
            | b'>'
            | b'='
            | b'('
            | b')'
            | b'['
            | b']'
            | b'{'
            | b'}'
            | b','
            | b';'
            | b':'
            | b'\\'
            | b'.'
            | b'?'
            | b'^'
            | b'&'
            | b'|'
            | b'#'
            | b'$'
            | b'@'
            | b'~'
            | b'`'
            | b'\''
            | b'%'
    )
}

/// Splits `src` into tokens. Never fails; problems are returned beside the tokens.
pub fn lex(src: &[u8]) -> Lexed {
    let mut lexer = Lexer::new(src);
    let mut tokens = Vec::with_capacity(src.len() / 3 + 1);
    tokens.extend(&mut lexer);
    Lexed {
        tokens,
        problems: lexer.problems,
    }
}

/// The lexer as an iterator over tokens, for callers that keep only some
/// of them (the parser keeps the significant ones); [`lex`] collects it.
pub(crate) struct Lexer<'a> {
    src: &'a [u8],
    pos: usize,
    saw_nul: bool,
    /// Problems found so far, in source order.
    pub problems: Vec<(Span, SyntaxProblem)>,
}

impl<'a> Lexer<'a> {
    pub fn new(src: &'a [u8]) -> Lexer<'a> {
        Lexer {
            src,
            pos: 0,
            saw_nul: false,
            problems: Vec::new(),
        }
    }

    /// Goes on at byte `pos` (a token boundary past the last token given): the
    /// bytes between were read by the caller, and are trivia-free plain text
    /// that raises no problem.
    pub fn jump(&mut self, pos: usize) {
        self.pos = pos.max(self.pos);
    }

    /// A lexer starting at byte `pos` of `src`, which must be a token boundary
    /// (it then gives the tokens lexing from the start gives from there on).
    pub fn at(src: &'a [u8], pos: usize) -> Lexer<'a> {
        Lexer {
            pos,
            ..Lexer::new(src)
        }
    }
}

impl Iterator for Lexer<'_> {
    type Item = Token;

    fn next(&mut self) -> Option<Token> {
        let src = self.src;
        let n = src.len();
        let mut i = self.pos;
        if i >= n {
            return None;
        }
        let start = i;
        let b = src[i];
        let kind = match CLASS[usize::from(b)] {
            Class::Lf => {
                i += 1;
                TokenKind::Newline
            }
            Class::Cr => {
                i += 1;
                if src.get(i) == Some(&b'\n') {
                    i += 1;
                }
                TokenKind::Newline
            }
            Class::Space => {
                i += 1;
                while i < n && matches!(src[i], b' ' | b'\t' | 0x0b | 0x0c) {
                    i += 1;
                }
                TokenKind::Whitespace
            }
            Class::Bang => {
                while i < n && src[i] != b'\n' && src[i] != b'\r' {
                    i += 1;
                }
                TokenKind::Comment
            }
            Class::Quote => {
                i += 1;
                loop {
                    match src.get(i) {
                        None | Some(b'\n') | Some(b'\r') => {
                            self.problems
                                .push((Span::new(start, i), SyntaxProblem::UnterminatedString));
                            break;
                        }
                        Some(b'"') if src.get(i + 1) == Some(&b'"') => i += 2,
                        Some(b'"') => {
                            i += 1;
                            break;
                        }
                        Some(_) => i += 1,
                    }
                }
                TokenKind::String
            }
            Class::Percent if src[i..].starts_with(b"%%%") => {
                match find(&src[i + 3..], b"%%%") {
                    Some(p) => i += 3 + p + 3,
                    None => {
                        self.problems.push((
                            Span::new(start, start + 3),
                            SyntaxProblem::UnterminatedHeader,
                        ));
                        i = n;
                    }
                }
                TokenKind::Header
            }
            Class::Digit => {
                i = number_end(src, i);
                TokenKind::Number
            }
            Class::Dot if src.get(i + 1).is_some_and(u8::is_ascii_digit) => {
                i = number_end(src, i);
                TokenKind::Number
            }
            Class::Alpha => {
                i += 1;
                while let Some(&c) = src.get(i)
                    && IDENT_BYTE[usize::from(c)]
                {
                    i += 1;
                }
                TokenKind::Ident
            }
            Class::Compare => {
                let next = src.get(i + 1).copied();
                i += match (b, next) {
                    (b':', Some(b'=')) | (b'<', Some(b'>' | b'=')) | (b'>', Some(b'=')) => 2,
                    _ => 1,
                };
                TokenKind::Op
            }
            // `%` not opening a header, `.` not starting a number: one-byte operators.
            Class::Op | Class::Percent | Class::Dot => {
                i += 1;
                TokenKind::Op
            }
            Class::Other => {
                if b == 0 && !self.saw_nul {
                    self.saw_nul = true;
                    self.problems
                        .push((Span::new(i, i + 1), SyntaxProblem::BinaryData));
                }
                i += 1;
                TokenKind::Unknown
            }
        };
        self.pos = i;
        Some(Token {
            kind,
            span: Span::new(start, i),
        })
    }
}

/// End of the number starting at `i`: digits, optional `.digits`, optional
/// exponent `e[+-]digits` (only taken when a digit follows).
pub(crate) fn number_end(src: &[u8], mut i: usize) -> usize {
    let n = src.len();
    while i < n && src[i].is_ascii_digit() {
        i += 1;
    }
    if i < n && src[i] == b'.' {
        i += 1;
        while i < n && src[i].is_ascii_digit() {
            i += 1;
        }
    }
    if i < n && (src[i] == b'e' || src[i] == b'E') {
        let mut j = i + 1;
        if j < n && (src[j] == b'+' || src[j] == b'-') {
            j += 1;
        }
        if j < n && src[j].is_ascii_digit() {
            i = j;
            while i < n && src[i].is_ascii_digit() {
                i += 1;
            }
        }
    }
    i
}

/// The end of the number starting at `i` and its value: `(number_end(src, i),
/// number_value(&src[i..end]))` in one pass over its digits (the value is then the exact
/// fast path of [`number_value`] when it applies, else [`number_value`] itself).
#[inline]
pub(crate) fn number_at(src: &[u8], i: usize) -> (usize, Option<f64>) {
    let n = src.len();
    let mut j = i;
    let mut m: u64 = 0;
    let mut digits = 0u32;
    let mut frac = 0i32;
    while j < n && src[j].is_ascii_digit() {
        if digits < 19 {
            m = m * 10 + u64::from(src[j] - b'0');
        }
        digits += 1;
        j += 1;
    }
    if j < n && src[j] == b'.' {
        j += 1;
        while j < n && src[j].is_ascii_digit() {
            if digits < 19 {
                m = m * 10 + u64::from(src[j] - b'0');
            }
            digits += 1;
            frac += 1;
            j += 1;
        }
    }
    let mut exp = 0i32;
    let mut exp_digits = 0;
    if j < n && (src[j] == b'e' || src[j] == b'E') {
        let mut k = j + 1;
        let negative = k < n && src[k] == b'-';
        if k < n && (src[k] == b'+' || src[k] == b'-') {
            k += 1;
        }
        if k < n && src[k].is_ascii_digit() {
            j = k;
            while j < n && src[j].is_ascii_digit() {
                if exp_digits < 4 {
                    exp = exp * 10 + i32::from(src[j] - b'0');
                }
                exp_digits += 1;
                j += 1;
            }
            if negative {
                exp = -exp;
            }
        }
    }
    // The conditions of `exact_small_number`.
    if (1..=18).contains(&digits) && m <= 1 << 53 && exp_digits <= 3 {
        let k = exp - frac;
        let v = m as f64;
        match k {
            0..=22 => return (j, Some(v * EXACT_POW10[k as usize])),
            -22..=-1 => return (j, Some(v / EXACT_POW10[(-k) as usize])),
            _ => {}
        }
    }
    (j, number_value(&src[i..j]))
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

/// Parses the text of a number token (`1.`, `.5`, `9E+09`) as `f64`.
pub fn number_value(text: &[u8]) -> Option<f64> {
    if let Some(v) = exact_small_number(text) {
        return Some(v);
    }
    let s = std::str::from_utf8(text).ok()?;
    let v: f64 = s.parse().ok()?;
    v.is_finite().then_some(v)
}

/// Powers of ten exact in `f64`.
const EXACT_POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

/// The common case of [`number_value`] without the general decimal parser (Clinger's fast
/// path): `digits[.digits][e[±]digits]` whose digits form an integer `m ≤ 2^53` and whose decimal
/// exponent `k` has `|k| ≤ 22`. Then `m` and `10^|k|` are exact and the one multiplication or
/// division rounds correctly, which is what parsing the text gives. `None` otherwise.
fn exact_small_number(t: &[u8]) -> Option<f64> {
    let mut m: u64 = 0;
    let mut digits = 0;
    let mut frac = 0i32;
    let mut i = 0;
    while i < t.len() && t[i].is_ascii_digit() {
        m = m * 10 + u64::from(t[i] - b'0');
        digits += 1;
        i += 1;
        if digits > 18 {
            return None;
        }
    }
    if i < t.len() && t[i] == b'.' {
        i += 1;
        while i < t.len() && t[i].is_ascii_digit() {
            m = m * 10 + u64::from(t[i] - b'0');
            digits += 1;
            frac += 1;
            i += 1;
            if digits > 18 {
                return None;
            }
        }
    }
    if digits == 0 || m > 1 << 53 {
        return None;
    }
    let mut exp = 0i32;
    if i < t.len() && (t[i] == b'e' || t[i] == b'E') {
        i += 1;
        let negative = sign_at(t, &mut i);
        let start = i;
        while i < t.len() && t[i].is_ascii_digit() {
            exp = exp * 10 + i32::from(t[i] - b'0');
            i += 1;
            if i - start > 3 {
                return None;
            }
        }
        if i == start {
            return None;
        }
        if negative {
            exp = -exp;
        }
    }
    if i != t.len() {
        return None;
    }
    let k = exp - frac;
    let v = m as f64;
    match k {
        0..=22 => Some(v * EXACT_POW10[k as usize]),
        -22..=-1 => Some(v / EXACT_POW10[(-k) as usize]),
        _ => None,
    }
}

/// Byte offset → (line, column) conversion, built once per file.
///
/// A line ends at `\n`, `\r\n` or a lone `\r`; lines and columns are 1-based
/// and columns count bytes. Line starts are kept as `u32` (the parser reads sources of at most
/// [`super::model::MAX_SOURCE_BYTES`]); in a larger text the lines starting past that are not
/// indexed (their offsets count as on the last line indexed).
#[derive(Debug, Clone, Default)]
pub struct LineIndex {
    starts: Vec<u32>,
}

impl LineIndex {
    /// Indexes the line starts of `src`.
    pub fn new(src: &[u8]) -> LineIndex {
        let mut starts = vec![0];
        for (i, &b) in src.iter().enumerate() {
            if b == b'\n' || (b == b'\r' && src.get(i + 1) != Some(&b'\n')) {
                let Ok(start) = u32::try_from(i + 1) else {
                    break;
                };
                starts.push(start);
            }
        }
        LineIndex { starts }
    }

    /// An index to be fed every token of the source in order with
    /// [`LineIndex::add_token`]: the same index as [`LineIndex::new`],
    /// without another pass over the bytes.
    /// `lines` is the number of lines expected (room is made for them).
    pub(crate) fn from_tokens(lines: usize) -> LineIndex {
        let mut starts = Vec::with_capacity(lines.max(1));
        starts.push(0);
        LineIndex { starts }
    }

    /// Lines found so far (all of them once the index is complete).
    pub(crate) fn lines_found(&self) -> usize {
        self.starts.len()
    }

    /// Asks for huge pages for the room reserved ([`crate::memory::advise_huge_pages`]).
    pub(crate) fn advise_huge_pages(&self) {
        crate::memory::advise_huge_pages(&self.starts);
    }

    /// Returns the room reserved beyond the lines found.
    pub(crate) fn shrink_to_fit(&mut self) {
        self.starts.shrink_to_fit();
    }

    fn push(&mut self, start: usize) {
        // Sources the parser reads fit in `u32` (see the type's doc).
        if let Ok(start) = u32::try_from(start) {
            self.starts.push(start);
        }
    }

    /// Adds the line starts in token `t` of `src`: after a line break, and
    /// after the line breaks inside a `%%%` header (the only other tokens
    /// that can hold one).
    pub(crate) fn add_token(&mut self, src: &[u8], t: Token) {
        match t.kind {
            TokenKind::Newline => self.push(t.span.end),
            TokenKind::Header => {
                for i in t.span.start..t.span.end.min(src.len()) {
                    let b = src[i];
                    if b == b'\n' || (b == b'\r' && src.get(i + 1) != Some(&b'\n')) {
                        self.push(i + 1);
                    }
                }
            }
            _ => {}
        }
    }

    /// 1-based (line, column) of a byte offset.
    pub fn line_col(&self, offset: usize) -> (usize, usize) {
        // On the last line (where the parser asks while the index is being built): the
        // answer of the search below, without it.
        if let Some(&last) = self.starts.last()
            && last as usize <= offset
        {
            return (self.starts.len(), offset - last as usize + 1);
        }
        let line = self
            .starts
            .partition_point(|&s| s as usize <= offset)
            .max(1);
        let start = self.starts.get(line - 1).map_or(0, |&s| s as usize);
        (line, offset.saturating_sub(start) + 1)
    }

    /// 1-based line of a byte offset.
    pub fn line(&self, offset: usize) -> usize {
        self.line_col(offset).0
    }

    /// Span of a 1-based line's text, without its line ending.
    pub fn line_span(&self, line: usize, src: &[u8]) -> Span {
        let start = self
            .starts
            .get(line.saturating_sub(1))
            .map_or(src.len(), |&s| s as usize)
            .min(src.len());
        let mut end = start;
        while end < src.len() && src[end] != b'\n' && src[end] != b'\r' {
            end += 1;
        }
        Span::new(start, end)
    }
}

/// Steps `i` over a `-` or `+` at `src[i]`, if there is one; true for `-`.
pub(crate) fn sign_at(src: &[u8], i: &mut usize) -> bool {
    match src.get(*i) {
        Some(b'-') => {
            *i += 1;
            true
        }
        Some(b'+') => {
            *i += 1;
            false
        }
        _ => false,
    }
}

/// A number literal starts at `src[i]`: a digit, or `.` and a digit.
pub(crate) fn starts_number_at(src: &[u8], i: usize) -> bool {
    match src.get(i) {
        Some(c) if c.is_ascii_digit() => true,
        Some(b'.') => src.get(i + 1).is_some_and(u8::is_ascii_digit),
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kinds(src: &[u8]) -> Vec<(TokenKind, &[u8])> {
        lex(src)
            .tokens
            .iter()
            .filter(|t| !t.kind.is_trivia())
            .map(|t| (t.kind, t.span.slice(src)))
            .collect()
    }

    #[test]
    fn numbers_in_every_form() {
        let src = b"3 3.5 .5 1. -245E-2 1e+2 9E+09 9.0000E+09 1.e2 .1e2";
        let toks = kinds(src);
        let nums: Vec<&[u8]> = toks
            .iter()
            .filter(|(k, _)| *k == TokenKind::Number)
            .map(|(_, t)| *t)
            .collect();
        assert_eq!(
            nums,
            vec![
                &b"3"[..],
                b"3.5",
                b".5",
                b"1.",
                b"245E-2",
                b"1e+2",
                b"9E+09",
                b"9.0000E+09",
                b"1.e2",
                b".1e2"
            ]
        );
        assert_eq!(toks[4], (TokenKind::Op, &b"-"[..]));
        for n in nums {
            assert!(number_value(n).is_some(), "{:?}", n);
        }
        assert_eq!(number_value(b"245E-2"), Some(2.45));
        // The fast path gives exactly what the decimal parser gives.
        let mut next = super::super::xorshift(0x9e37_79b9_7f4a_7c15);
        let mut fast = 0;
        for _ in 0..200_000 {
            let r = next();
            let int = r % 100_000;
            let decimals = (r >> 20) % 12;
            let frac = (r >> 24) % 10u64.pow(decimals as u32);
            let mut text = if decimals == 0 {
                format!("{int}")
            } else {
                format!("{int}.{frac:0w$}", w = decimals as usize)
            };
            if (r >> 60) & 1 == 1 {
                text += &format!(
                    "E{}{}",
                    if (r >> 61) & 1 == 1 { "-" } else { "+" },
                    (r >> 8) % 30
                );
            }
            let want: f64 = text.parse().unwrap();
            if exact_small_number(text.as_bytes()).is_some() {
                fast += 1;
            }
            assert_eq!(number_value(text.as_bytes()), Some(want), "{text}");
        }
        assert!(fast > 150_000, "the fast path takes most: {fast}");
        for t in [
            "9007199254740993",
            "1e23",
            "0.1e-22",
            "1.e5",
            ".5e1",
            "123456789012345678901",
        ] {
            assert_eq!(number_value(t.as_bytes()), t.parse().ok(), "{t}");
        }
    }

    #[test]
    fn a_number_read_in_one_pass_is_its_end_and_value() {
        let mut next = super::super::xorshift(0x1234_5678_9abc_def1);
        let alphabet = b"0123456789..eE+-x,";
        for round in 0..300_000 {
            let len = 1 + (next() % 26) as usize;
            let mut text: Vec<u8> = (0..len)
                .map(|_| alphabet[(next() % alphabet.len() as u64) as usize])
                .collect();
            // Mostly plain numbers, as written in modules.
            if round % 2 == 0 {
                let v = (next() % 10_000_000) as f64 / 10f64.powi((next() % 9) as i32);
                text = format!("{v}").into_bytes();
                if round % 4 == 0 {
                    text.extend_from_slice(format!("E{}", next() % 40).as_bytes());
                }
                text.push(b',');
            }
            let starts = |p: usize| {
                text[p].is_ascii_digit()
                    || (text[p] == b'.' && text.get(p + 1).is_some_and(u8::is_ascii_digit))
            };
            let Some(i) = (0..text.len()).find(|&p| starts(p)) else {
                continue;
            };
            let end = number_end(&text, i);
            let (e, v) = number_at(&text, i);
            assert_eq!(e, end, "{}", String::from_utf8_lossy(&text));
            assert_eq!(
                v.map(f64::to_bits),
                number_value(&text[i..end]).map(f64::to_bits),
                "{}",
                String::from_utf8_lossy(&text)
            );
        }
    }

    #[test]
    fn single_ops_are_exactly_these_bytes() {
        let ops = b"+-*/<>=()[]{},;:\\.?^&|#$@~`'%";
        for b in 0..=255u8 {
            assert_eq!(is_single_op(b), ops.contains(&b), "byte {b}");
        }
    }

    #[test]
    fn exponent_needs_digits() {
        assert_eq!(
            kinds(b"1e x"),
            vec![
                (TokenKind::Number, &b"1"[..]),
                (TokenKind::Ident, b"e"),
                (TokenKind::Ident, b"x")
            ]
        );
    }

    #[test]
    fn strings_comments_ops_header() {
        let src = b"%%%\r\n VERSION:1\r\n%%%\r\nMODULE m ! c \"x\r\nx:=\"a\"\"b\";p\\WObj:=w;";
        let lexed = lex(src);
        assert!(lexed.problems.is_empty());
        assert_eq!(lexed.tokens[0].kind, TokenKind::Header);
        let toks = kinds(src);
        assert!(toks.contains(&(TokenKind::String, &b"\"a\"\"b\""[..])));
        assert!(toks.contains(&(TokenKind::Op, &b":="[..])));
        assert!(toks.contains(&(TokenKind::Op, &b"\\"[..])));
        let rebuilt: Vec<u8> = lexed
            .tokens
            .iter()
            .flat_map(|t| t.span.slice(src).to_vec())
            .collect();
        assert_eq!(rebuilt, src.to_vec());
    }

    #[test]
    fn unterminated_string_is_reported() {
        let lexed = lex(b"x := \"abc\r\ny;");
        assert_eq!(lexed.problems.len(), 1);
        assert_eq!(lexed.problems[0].1, SyntaxProblem::UnterminatedString);
    }

    #[test]
    fn line_index_from_tokens_is_the_same() {
        let sources: [&[u8]; 5] = [
            b"a\r\nb\nc\rd",
            b"%%%\r\n VERSION:1\r\n LANGUAGE:ENGLISH\r\n%%%\r\nMODULE m\r\n\r\n",
            b"x := \"abc\r\ny; ! c\r\r\n\n%%% open\n\r",
            b"\r",
            b"",
        ];
        for src in sources {
            let mut from_tokens = LineIndex::from_tokens(0);
            for t in lex(src).tokens {
                from_tokens.add_token(src, t);
            }
            assert_eq!(from_tokens.starts, LineIndex::new(src).starts);
        }
    }

    #[test]
    fn line_index_handles_mixed_endings() {
        let src = b"a\r\nb\nc\rd";
        let li = LineIndex::new(src);
        assert_eq!(li.line_col(0), (1, 1));
        assert_eq!(li.line_col(3), (2, 1));
        assert_eq!(li.line_col(5), (3, 1));
        assert_eq!(li.line_col(7), (4, 1));
        assert_eq!(li.line_span(1, src), Span::new(0, 1));
    }

    #[test]
    fn line_col_is_the_count_of_line_starts_at_or_before_the_offset() {
        // Every offset of random texts of line breaks, and past the end: the last line's
        // shortcut answers as the search does.
        let mut next = super::super::xorshift(0x2545_f491_4f6c_dd1d);
        for _ in 0..200 {
            let len = (next() % 40) as usize;
            let src: Vec<u8> = (0..len).map(|_| b"ab\r\n"[(next() % 4) as usize]).collect();
            let li = LineIndex::new(&src);
            for offset in 0..len + 3 {
                let before = li.starts.iter().filter(|&&s| s as usize <= offset).count();
                let start = li.starts[before - 1] as usize;
                assert_eq!(
                    li.line_col(offset),
                    (before, offset - start + 1),
                    "{src:?} {offset}"
                );
            }
        }
    }
}
