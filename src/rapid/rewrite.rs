//! Byte-exact rewriting: edits are `(span, new text)` replacements applied in
//! one pass; every byte outside an edit is copied through unchanged, so a
//! program with no edits is written back byte for byte (line endings,
//! spacing, comments, encoding and untouched numbers stay as they were).
//!
//! Numbers are formatted in a fixed, locale-independent way: positions to
//! 1e-6 mm and quaternion components to 1e-9, trailing zeros trimmed, never
//! `-0` and never exponent notation (unless `|v| >= 1e15`).

use std::num::NonZeroU32;

use super::error::RapidError;
use super::lexer::Span;
use super::model::{Num, Program, RobTarget};

/// Decimals written for positions (mm): 1e-6 mm.
pub const POSITION_DECIMALS: usize = 6;
/// Decimals written for quaternion components: 1e-9.
pub const QUATERNION_DECIMALS: usize = 9;

/// One replacement: the bytes of [`Edit::span`] become [`Edit::text`].
///
/// An edit is 16 bytes: a compensated target's 7 to 11 edits are held while `compensate`
/// collects them, on a large module about as many bytes as the source. A text of up to 12
/// bytes (the numbers of a compensated target as written, `-1234.567891`, `-0.707106781`;
/// one of 12 bytes must not start with a control character below 12) replacing at most 30
/// bytes that start in the first 128 MiB of the source is held in place; any other edit (a longer text or span, a later offset) is held on the
/// heap, the same edit all the same. A span that does not fit `u32` offsets (past
/// [`super::model::MAX_SOURCE_BYTES`], which the parser never gives) is kept as an inverted
/// span, which [`apply_edits`] reports as out of bounds: never a wrong offset.
#[derive(Clone, PartialEq, Eq)]
pub struct Edit(EditRepr);

/// The two forms of an [`Edit`]; each edit has exactly one ([`Edit::with_text`] picks it), so
/// comparing forms compares edits.
#[derive(Clone, PartialEq, Eq)]
enum EditRepr {
    /// `packed`: the first byte replaced in the low [`SHORT_OFFSET_BITS`] bits and the span's
    /// length plus one above them (never zero: the niche that keeps the enum in 16 bytes);
    /// `text`: the text ([`inline_text`]).
    Short {
        packed: NonZeroU32,
        text: [u8; INLINE_TEXT],
    },
    /// Any other edit.
    Long(Box<LongEdit>),
}

/// An [`Edit`] that is not held in place.
#[derive(Clone, PartialEq, Eq)]
struct LongEdit {
    start: u32,
    end: u32,
    text: String,
}

/// Bits of an in-place edit's offset; the 5 above hold its span's length plus one (at most 30).
const SHORT_OFFSET_BITS: u32 = 27;
/// The offset of an in-place edit in its packed word.
const SHORT_OFFSET_MASK: u32 = (1 << SHORT_OFFSET_BITS) - 1;
/// Longest span an in-place edit replaces.
const SHORT_SPAN: u32 = (1 << (32 - SHORT_OFFSET_BITS)) - 2;

impl Edit {
    /// An edit replacing `span` by `text`.
    pub fn new(span: Span, text: impl Into<String>) -> Edit {
        Edit::with_text(span, EditText::from(text.into().as_str()))
    }

    /// The edit replacing `span` by `text`, in place when it fits (see the type's doc).
    #[inline]
    fn with_text(span: Span, text: EditText) -> Edit {
        // Wraps for an inverted span: not in place.
        let len = span.end.wrapping_sub(span.start);
        if let EditText::Inline(bytes) = text
            && span.start <= SHORT_OFFSET_MASK as usize
            && len <= SHORT_SPAN as usize
            && let Some(packed) =
                NonZeroU32::new(span.start as u32 | ((len as u32 + 1) << SHORT_OFFSET_BITS))
        {
            return Edit(EditRepr::Short {
                packed,
                text: bytes,
            });
        }
        let (start, end) = match (u32::try_from(span.start), u32::try_from(span.end)) {
            (Ok(start), Ok(end)) => (start, end),
            // Inverted: `apply_edits` rejects it (see the type's doc).
            _ => (u32::MAX, 0),
        };
        Edit(EditRepr::Long(Box::new(LongEdit {
            start,
            end,
            text: text.into_string(),
        })))
    }

    /// Bytes replaced (an inverted span for one that did not fit, see the type's doc).
    pub fn span(&self) -> Span {
        let (start, end, _) = self.parts();
        Span::new(start as usize, end as usize)
    }

    /// The replacement text.
    pub fn text(&self) -> &str {
        match &self.0 {
            // The bytes of a whole `&str` (see `EditText`): valid UTF-8.
            EditRepr::Short { text, .. } => {
                std::str::from_utf8(inline_text(text)).unwrap_or_default()
            }
            EditRepr::Long(l) => &l.text,
        }
    }

    /// The first byte replaced, one past the last, and the replacement's bytes (no UTF-8
    /// check: what [`apply_edits`] copies).
    #[inline]
    fn parts(&self) -> (u32, u32, &[u8]) {
        match &self.0 {
            EditRepr::Short { packed, text } => {
                let start = packed.get() & SHORT_OFFSET_MASK;
                // The length plus one is at least 1 and the sum below 2^28: no overflow.
                let end = start + (packed.get() >> SHORT_OFFSET_BITS) - 1;
                (start, end, inline_text(text))
            }
            EditRepr::Long(l) => (l.start, l.end, l.text.as_bytes()),
        }
    }
}

impl std::fmt::Debug for Edit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Edit")
            .field("span", &self.span())
            .field("text", &self.text())
            .finish()
    }
}

/// Bytes of text an in-place [`Edit`] holds: the numbers of a compensated target as written
/// (`-1234.567891`, `-0.707106781`: 12 bytes). A longer text ([`fixed_by_integers`] writes up
/// to a sign, 16 digits and a point) goes to the heap.
const INLINE_TEXT: usize = 12;

/// The text held in place: a text of `n` < 12 bytes is right-aligned with `n` in the first
/// byte and NULs between; one of 12 bytes fills them all, its first byte (at least 12) telling
/// it apart. One load and a comparison, where counting the NULs before a right-aligned text
/// cost 40 % more instructions in a rewrite.
#[inline]
fn inline_text(text: &[u8; INLINE_TEXT]) -> &[u8] {
    let first = usize::from(text[0]);
    let len = if first < INLINE_TEXT {
        first
    } else {
        INLINE_TEXT
    };
    &text[INLINE_TEXT - len..]
}

/// `bytes` holding a text of `len` bytes right-aligned, NULs before it, made an in-place text
/// ([`inline_text`]): `len` in the first byte when it is free.
#[inline]
fn with_len(mut bytes: [u8; INLINE_TEXT], len: usize) -> [u8; INLINE_TEXT] {
    if len < INLINE_TEXT {
        bytes[0] = len as u8;
    }
    bytes
}

/// Whether `text` can be held in place ([`inline_text`]).
#[inline]
fn fits_inline(text: &[u8]) -> bool {
    text.len() < INLINE_TEXT || (text.len() == INLINE_TEXT && usize::from(text[0]) >= INLINE_TEXT)
}

/// The in-place text of `text` (which [`fits_inline`]).
fn inline_of(text: &[u8]) -> [u8; INLINE_TEXT] {
    let mut bytes = [0; INLINE_TEXT];
    bytes[INLINE_TEXT - text.len()..].copy_from_slice(text);
    with_len(bytes, text.len())
}

/// The text of an [`Edit`] before its span is known: a short text in place ([`inline_text`]),
/// any other on the heap.
#[derive(Clone, PartialEq, Eq)]
enum EditText {
    Inline([u8; INLINE_TEXT]),
    #[allow(clippy::box_collection)]
    Heap(Box<String>),
}

impl EditText {
    /// The bytes of the text (no UTF-8 check).
    #[cfg(test)]
    fn as_bytes(&self) -> &[u8] {
        match self {
            EditText::Inline(bytes) => inline_text(bytes),
            EditText::Heap(s) => s.as_bytes(),
        }
    }

    /// The text of ASCII bytes (digits, sign and point), without a UTF-8 check.
    fn from_ascii(text: &[u8]) -> EditText {
        if fits_inline(text) && text.is_ascii() {
            EditText::Inline(inline_of(text))
        } else {
            EditText::from(String::from_utf8_lossy(text).as_ref())
        }
    }

    /// The text `buf[from..]` of ASCII digits, sign and point (what [`fixed_by_integers`]
    /// writes, zeros before it): inline without a check when it fits.
    #[inline]
    fn from_ascii_tail(buf: &[u8; 32], from: usize) -> EditText {
        let len = buf.len().saturating_sub(from);
        if len <= INLINE_TEXT {
            // The text is right-aligned in both, and `buf` is zero before it: one copy of
            // fixed size (a digit, sign or point is no control character).
            let mut bytes = [0; INLINE_TEXT];
            bytes.copy_from_slice(&buf[buf.len() - INLINE_TEXT..]);
            EditText::Inline(with_len(bytes, len))
        } else {
            EditText::from_ascii(&buf[from.min(buf.len())..])
        }
    }

    #[cfg(test)]
    fn as_str(&self) -> &str {
        match self {
            // Always the bytes of a whole `&str` (see `From`): valid UTF-8.
            EditText::Inline(_) => std::str::from_utf8(self.as_bytes()).unwrap_or_default(),
            EditText::Heap(s) => s.as_str(),
        }
    }

    /// The text as a `String` (for an edit held on the heap).
    fn into_string(self) -> String {
        match self {
            EditText::Inline(bytes) => String::from_utf8_lossy(inline_text(&bytes)).into_owned(),
            EditText::Heap(s) => *s,
        }
    }
}

impl From<&str> for EditText {
    fn from(s: &str) -> EditText {
        if fits_inline(s.as_bytes()) {
            EditText::Inline(inline_of(s.as_bytes()))
        } else {
            EditText::Heap(Box::new(s.to_string()))
        }
    }
}

impl std::fmt::Debug for EditText {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            EditText::Inline(bytes) => {
                std::fmt::Debug::fmt(&String::from_utf8_lossy(inline_text(bytes)), f)
            }
            EditText::Heap(s) => std::fmt::Debug::fmt(s, f),
        }
    }
}

/// The edits of one program in source order, kept as the consecutive lists they were collected
/// in ([`collect_edits`]: one list per run of [`EDIT_CHUNK_ITEMS`] targets). No per-target
/// vectors, and never a copy of them all into one list: on a large module the edits are about
/// as large as the source, and they exist once. Two `Edits` are equal when they hold the same
/// edits in the same order, however they are chunked.
#[derive(Debug, Clone, Default)]
pub struct Edits {
    chunks: Vec<Vec<Edit>>,
    len: usize,
}

impl Edits {
    /// No edits.
    pub fn new() -> Edits {
        Edits::default()
    }

    /// Appends `chunk` (its edits follow the ones already held; an empty one is dropped).
    pub fn push_chunk(&mut self, chunk: Vec<Edit>) {
        if !chunk.is_empty() {
            self.len += chunk.len();
            self.chunks.push(chunk);
        }
    }

    /// Number of edits.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when there are no edits.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The edits in order.
    pub fn iter(&self) -> impl Iterator<Item = &Edit> + Clone {
        self.chunks.iter().flatten()
    }

    /// The lists the edits are kept in, in order (none empty).
    pub fn chunks(&self) -> &[Vec<Edit>] {
        &self.chunks
    }

    /// All edits in one vector.
    pub fn into_vec(self) -> Vec<Edit> {
        match <[Vec<Edit>; 1]>::try_from(self.chunks) {
            Ok([one]) => one,
            Err(chunks) => chunks.concat(),
        }
    }
}

impl PartialEq for Edits {
    fn eq(&self, other: &Edits) -> bool {
        self.len == other.len && self.iter().eq(other.iter())
    }
}

impl Eq for Edits {}

impl From<Vec<Edit>> for Edits {
    fn from(edits: Vec<Edit>) -> Edits {
        let mut out = Edits::new();
        out.push_chunk(edits);
        out
    }
}

/// Most items (targets) whose edits [`collect_edits`] keeps in one list: on a large module a
/// list is about 170 KiB. On threads a module of fewer than 8 × this per thread has shorter
/// lists (at least 64 items), so that it still spreads over the threads.
pub const EDIT_CHUNK_ITEMS: usize = 1024;

/// Edits most targets get ([`Program::set_pose_edits`] without a new `robconf`): what
/// [`collect_edits`] reserves per item.
const EDITS_PER_ITEM: usize = 7;

/// Runs `make(item, result, edits)` for every item with its result slot, in turn
/// (`on_threads == false`) or on the current rayon pool, each pushing the item's edits to the
/// list it is given; the edits of consecutive runs of (at most) [`EDIT_CHUNK_ITEMS`] items
/// share a list, reserved for 7 edits an item and trimmed when done. The lists, in item order,
/// are the result: the same edits in the same order on any number of threads. `results` pairs with
/// `items` (extra slots on either side are not visited).
pub fn collect_edits<T, R, F>(items: &[T], results: &mut [R], on_threads: bool, make: F) -> Edits
where
    T: Sync,
    R: Send,
    F: Fn(&T, &mut R, &mut Vec<Edit>) + Sync,
{
    let chunk = |(items, results): (&[T], &mut [R])| {
        let mut out = Vec::with_capacity(EDITS_PER_ITEM * items.len());
        for (item, result) in items.iter().zip(results) {
            make(item, result, &mut out);
        }
        out.shrink_to_fit();
        out
    };
    let lists: Vec<Vec<Edit>> = if on_threads {
        use rayon::prelude::*;
        let per_list =
            (items.len() / (8 * rayon::current_num_threads())).clamp(64, EDIT_CHUNK_ITEMS);
        items
            .par_chunks(per_list)
            .zip(results.par_chunks_mut(per_list))
            .map(chunk)
            .collect()
    } else {
        items
            .chunks(EDIT_CHUNK_ITEMS)
            .zip(results.chunks_mut(EDIT_CHUNK_ITEMS))
            .map(chunk)
            .collect()
    };
    let mut edits = Edits::new();
    for list in lists {
        edits.push_chunk(list);
    }
    edits
}

/// Applies `edits` to `src` in one pass. Edits may come in any order; they
/// must lie inside `src` and must not overlap (two empty insertions at the
/// same offset are also rejected).
pub fn apply_edits(src: &[u8], edits: &[Edit]) -> Result<Vec<u8>, RapidError> {
    apply_in_lists(src, &[edits])
}

/// [`apply_edits`] of edits kept in lists ([`Edits`]).
pub fn apply_edit_lists(src: &[u8], edits: &Edits) -> Result<Vec<u8>, RapidError> {
    let lists: Vec<&[Edit]> = edits.chunks().iter().map(Vec::as_slice).collect();
    apply_in_lists(src, &lists)
}

/// [`apply_edits`] of the edits of consecutive `lists`, in that order. Edits of the targets in
/// source order come sorted: then they are written from the lists as they are (on the rayon
/// pool for a large source; else after one pass that checks the order and counts the bytes
/// they add and remove); else from a sorted copy.
fn apply_in_lists(src: &[u8], lists: &[&[Edit]]) -> Result<Vec<u8>, RapidError> {
    let key = |e: &Edit| {
        let (start, end, _) = e.parts();
        (start, end)
    };
    if on_threads(src) {
        if lists.iter().flat_map(|l| l.iter()).is_sorted_by_key(key) {
            let pieces = lists
                .iter()
                .flat_map(|l| l.chunks(REWRITE_PIECE_EDITS))
                .collect();
            return apply_sorted_on_threads(src, pieces);
        }
    } else {
        // One pass: whether the edits come sorted, and how many bytes they add and remove.
        let mut sorted = true;
        let mut last = (0, 0);
        let (mut added, mut removed) = (0usize, 0usize);
        for list in lists {
            for e in list.iter() {
                let (start, end, text) = e.parts();
                sorted &= (start, end) >= last;
                last = (start, end);
                added += text.len();
                removed += end.saturating_sub(start) as usize;
            }
        }
        if sorted {
            return write_sorted_lists(src, lists.iter().copied(), added, removed);
        }
    }
    let mut sorted = lists.concat();
    sorted.sort_by_key(key);
    apply_sorted_lists(src, std::iter::once(sorted.as_slice()))
}

/// [`apply_edits`] of sorted edits in consecutive lists: the bytes they add and remove counted,
/// then [`write_sorted_lists`].
fn apply_sorted_lists<'e>(
    src: &[u8],
    lists: impl Iterator<Item = &'e [Edit]> + Clone,
) -> Result<Vec<u8>, RapidError> {
    let (mut added, mut removed) = (0usize, 0usize);
    for list in lists.clone() {
        for e in list {
            let (start, end, text) = e.parts();
            added += text.len();
            removed += end.saturating_sub(start) as usize;
        }
    }
    write_sorted_lists(src, lists, added, removed)
}

/// [`apply_edits`] of sorted edits in consecutive lists that add and remove `added` and
/// `removed` bytes, in one pass: each edit checked after the one before it ([`check_next`]),
/// each list walked as a slice (one iterator over them all cost 16 % more instructions).
fn write_sorted_lists<'e>(
    src: &[u8],
    lists: impl Iterator<Item = &'e [Edit]>,
    added: usize,
    removed: usize,
) -> Result<Vec<u8>, RapidError> {
    // Exactly the output's length when the edits are valid (each replaces its span).
    let mut out = Vec::with_capacity((src.len() + added).saturating_sub(removed));
    crate::memory::advise_huge_pages(&out);
    let mut pos = 0;
    let mut prev: Option<Span> = None;
    for list in lists {
        for e in list {
            let (span, text) = check_next(src, e, prev)?;
            out.extend_from_slice(&src[pos..span.start]);
            out.extend_from_slice(text);
            pos = span.end;
            prev = Some(span);
        }
    }
    out.extend_from_slice(&src[pos..]);
    Ok(out)
}

/// Sources from this size on are rewritten on the rayon pool when it has more than one thread
/// ([`apply_sorted_on_threads`]); below, one pass on the calling thread.
const PARALLEL_REWRITE_BYTES: usize = 1 << 20;

/// Most edits in one piece of a parallel rewrite.
const REWRITE_PIECE_EDITS: usize = 8192;

/// A rewrite of `src` is done in pieces on the rayon pool.
fn on_threads(src: &[u8]) -> bool {
    src.len() >= PARALLEL_REWRITE_BYTES && rayon::current_num_threads() > 1
}

/// The edit `e` lies in `src` and after `prev`: the checks of a rewrite, edit by edit. Returns
/// its span and text.
#[inline]
fn check_next<'e>(
    src: &[u8],
    e: &'e Edit,
    prev: Option<Span>,
) -> Result<(Span, &'e [u8]), RapidError> {
    let (start, end, text) = e.parts();
    let span = Span::new(start as usize, end as usize);
    if span.start > span.end || span.end > src.len() {
        return Err(RapidError::EditOutOfBounds {
            span,
            len: src.len(),
        });
    }
    if let Some(p) = prev
        && (span.start < p.end || (span.start == p.start && span.start == p.end))
    {
        return Err(RapidError::OverlappingEdits {
            first: p,
            second: span,
        });
    }
    Ok((span, text))
}

/// [`apply_sorted_lists`] of the consecutive `pieces` of the sorted edits on the rayon pool: all
/// edits checked in order first (the same error as in one pass), each piece's output length
/// computed, and the pieces written side by side into disjoint parts of the output, each
/// from the end of the previous piece's last edit (byte 0 for the first) to the end of its
/// own last edit (the end of `src` for the last piece). The same bytes as [`apply_sorted_lists`].
fn apply_sorted_on_threads(src: &[u8], pieces: Vec<&[Edit]>) -> Result<Vec<u8>, RapidError> {
    use rayon::prelude::*;
    let mut prev: Option<Span> = None;
    // (first source byte, one past the last, output length) of each piece.
    let mut parts = Vec::with_capacity(pieces.len());
    let mut from = 0;
    for (k, piece) in pieces.iter().enumerate() {
        let (mut added, mut removed) = (0usize, 0usize);
        for e in piece.iter() {
            let (span, text) = check_next(src, e, prev)?;
            added += text.len();
            removed += span.end - span.start;
            prev = Some(span);
        }
        let to = match prev {
            Some(p) if k + 1 < pieces.len() => p.end,
            _ => src.len(),
        };
        // The piece's spans lie in `from..to` without overlapping: `removed <= to - from`.
        parts.push((from, to, (to - from + added).saturating_sub(removed)));
        from = to;
    }
    if parts.is_empty() {
        return Ok(src.to_vec());
    }
    let mut out = vec![0u8; parts.iter().map(|p| p.2).sum()];
    // Zeroed lazily (a large block is mapped on demand): advised before the pieces write it.
    crate::memory::advise_huge_pages(&out);
    let mut slots = Vec::with_capacity(parts.len());
    let mut rest = out.as_mut_slice();
    for (&(from, to, len), piece) in parts.iter().zip(&pieces) {
        let (slot, tail) = std::mem::take(&mut rest).split_at_mut(len);
        rest = tail;
        slots.push((slot, *piece, from, to));
    }
    slots.into_par_iter().for_each(|(slot, piece, from, to)| {
        let (mut at, mut pos) = (0, from);
        let mut put = |bytes: &[u8]| {
            slot[at..at + bytes.len()].copy_from_slice(bytes);
            at += bytes.len();
        };
        for e in piece {
            let (start, end, text) = e.parts();
            put(&src[pos..start as usize]);
            put(text);
            pos = end as usize;
        }
        put(&src[pos..to]);
    });
    Ok(out)
}

/// Formats `v` with at most `decimals` decimals: trailing zeros and a
/// trailing `.` trimmed, `-0` written as `0`, no exponent unless `|v| >= 1e15`.
pub fn format_fixed(v: f64, decimals: usize) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    if v.abs() >= 1e15 {
        return format!("{v:E}");
    }
    if let Some((s, _)) = fixed_by_integers(v, decimals) {
        return s.into_string();
    }
    if let Some(s) = shortest_fixed(v, decimals) {
        return s;
    }
    let mut s = format!("{v:.decimals$}");
    if s.contains('.') {
        let trimmed = s.trim_end_matches('0').trim_end_matches('.').len();
        s.truncate(trimmed);
    }
    if s == "-0" {
        s = "0".into();
    }
    s
}

/// `00`, `01`, …, `99`: two decimal digits per table look-up.
const DIGIT_PAIRS: [u8; 200] = {
    let mut t = [0u8; 200];
    let mut k = 0;
    while k < 100 {
        t[2 * k] = b'0' + (k / 10) as u8;
        t[2 * k + 1] = b'0' + (k % 10) as u8;
        k += 1;
    }
    t
};

/// Powers of ten up to the most decimals [`fixed_by_integers`] writes.
const POW10: [u64; 10] = [
    1,
    10,
    100,
    1_000,
    10_000,
    100_000,
    1_000_000,
    10_000_000,
    100_000_000,
    1_000_000_000,
];

/// Fast path of [`format_fixed`] for up to 9 decimals: `v` rounded to
/// `decimals` decimals with integer arithmetic, exactly as `{v:.decimals$}`
/// rounds (the exact binary value, ties to even), written the same way,
/// together with the value the text reads back as. `None` for
/// `|v| >= 1e15` (exponent notation there), a non-finite `v`, or when the
/// scaled value reaches 2^53.
#[inline]
fn fixed_by_integers(v: f64, decimals: usize) -> Option<(EditText, f64)> {
    let scale = *POW10.get(decimals)?;
    let in_range = v.abs() < 1e15;
    if !in_range {
        return None;
    }
    // v = ±mantissa · 2^-shift with shift ≥ 1, since |v| < 1e15 < 2^52.
    let bits = v.to_bits();
    let negative = bits >> 63 == 1;
    let biased = ((bits >> 52) & 0x7ff) as u32;
    let fraction = bits & ((1 << 52) - 1);
    let (mantissa, shift) = if biased == 0 {
        (fraction, 1074)
    } else {
        (fraction | 1 << 52, 1075 - biased)
    };
    // |v| · 10^decimals = scaled / 2^shift exactly (scaled < 2^83).
    let scaled = u128::from(mantissa) * u128::from(scale);
    let rounded = if shift >= 84 {
        0 // scaled < 2^83 < half of 2^shift
    } else {
        let whole = scaled >> shift;
        let rest = scaled & ((1u128 << shift) - 1);
        let half = 1u128 << (shift - 1);
        if rest > half || (rest == half && whole & 1 == 1) {
            whole + 1
        } else {
            whole
        }
    };
    let rounded = u64::try_from(rounded).ok().filter(|&r| r < 1 << 53)?;
    let (int_part, frac_part) = (rounded / scale, rounded % scale);
    // Both operands are exact in f64 and the division rounds correctly, so
    // this is what parsing the text gives.
    let magnitude = rounded as f64 / scale as f64;
    let written = if negative { -magnitude } else { magnitude };
    let sign = negative && rounded != 0;
    if let Some(text) = inline_digits(sign, int_part, frac_part, decimals) {
        return Some((text, written));
    }
    // Written right to left into the end of `buf`: the decimals without their trailing zeros
    // (zero-padded on the left to `used`), the point, the integer digits (at least one), the
    // sign. At most 1 + 16 + 1 + 9 bytes (< 2^53).
    let mut buf = [0u8; 32];
    let mut p = buf.len();
    if frac_part != 0 {
        let (mut rest, used) = significant_decimals(frac_part, decimals);
        for _ in 0..used / 2 {
            p -= 2;
            let d = 2 * (rest % 100) as usize;
            buf[p..p + 2].copy_from_slice(&DIGIT_PAIRS[d..d + 2]);
            rest /= 100;
        }
        if used % 2 == 1 {
            p -= 1;
            buf[p] = b'0' + rest as u8;
        }
        p -= 1;
        buf[p] = b'.';
    }
    let mut rest = int_part;
    while rest >= 100 {
        p -= 2;
        let d = 2 * (rest % 100) as usize;
        buf[p..p + 2].copy_from_slice(&DIGIT_PAIRS[d..d + 2]);
        rest /= 100;
    }
    if rest >= 10 {
        p -= 2;
        let d = 2 * rest as usize;
        buf[p..p + 2].copy_from_slice(&DIGIT_PAIRS[d..d + 2]);
    } else {
        p -= 1;
        buf[p] = b'0' + rest as u8;
    }
    if negative && rounded != 0 {
        p -= 1;
        buf[p] = b'-';
    }
    // ASCII digits, sign and point only.
    let text = EditText::from_ascii_tail(&buf, p);
    Some((text, written))
}

/// The decimals `frac_part` (`0 < frac_part < 10^decimals`) without their trailing zeros, and
/// how many digits are left: what [`fixed_by_integers`] and [`inline_digits`] write after the
/// point.
#[inline]
fn significant_decimals(frac_part: u64, decimals: usize) -> (u64, usize) {
    let (mut rest, mut used) = (frac_part, decimals);
    // Fewer than `decimals` trailing zeros, since 0 < frac_part < 10^decimals.
    while rest % 100 == 0 {
        rest /= 100;
        used -= 2;
    }
    if rest % 10 == 0 {
        rest /= 10;
        used -= 1;
    }
    (rest, used)
}

/// 10^k for k = 0..=16 (integer parts are below 2^53 < 10^16).
const POW10_INT: [u64; 17] = {
    let mut t = [1u64; 17];
    let mut k = 1;
    while k < 17 {
        t[k] = t[k - 1] * 10;
        k += 1;
    }
    t
};

/// The text [`fixed_by_integers`] writes for a `sign`, the integer part and the `decimals`
/// decimals `frac_part`, when it fits inline (`None` otherwise): the same characters, built
/// right to left in one register (each one shifted in below the ones after it) and stored
/// once, where writing
/// them byte by byte and then moving the edit as words stalled on every load.
#[inline]
fn inline_digits(sign: bool, int_part: u64, frac_part: u64, decimals: usize) -> Option<EditText> {
    let pair = |d: u64| {
        let d = 2 * d as usize;
        u128::from(u16::from_le_bytes([DIGIT_PAIRS[d], DIGIT_PAIRS[d + 1]]))
    };
    let mut w: u128 = 0;
    let mut len = 0;
    if frac_part != 0 {
        let (mut rest, used) = significant_decimals(frac_part, decimals);
        for _ in 0..used / 2 {
            w = (w << 16) | pair(rest % 100);
            rest /= 100;
        }
        if used % 2 == 1 {
            w = (w << 8) | u128::from(b'0' + (rest % 10) as u8);
        }
        w = (w << 8) | u128::from(b'.');
        len = used + 1;
    }
    // Room left for the integer digits (at least one) after the sign.
    let room = INLINE_TEXT.checked_sub(len + usize::from(sign))?;
    if room == 0 || int_part >= *POW10_INT.get(room)? {
        return None;
    }
    let mut rest = int_part;
    while rest >= 100 {
        w = (w << 16) | pair(rest % 100);
        rest /= 100;
        len += 2;
    }
    if rest >= 10 {
        w = (w << 16) | pair(rest);
        len += 2;
    } else {
        w = (w << 8) | u128::from(b'0' + rest as u8);
        len += 1;
    }
    if sign {
        w = (w << 8) | u128::from(b'-');
        len += 1;
    }
    // The text is the low `len` bytes of `w` (zeros above it), the first character in the
    // lowest: right-aligned in the low INLINE_TEXT bytes once moved up by the room left.
    let all = (w << (8 * (INLINE_TEXT - len))).to_le_bytes();
    let mut bytes = [0; INLINE_TEXT];
    bytes.copy_from_slice(&all[..INLINE_TEXT]);
    Some(EditText::Inline(with_len(bytes, len)))
}

/// Fast path of [`format_fixed`]: the shortest text that reads back as `v`
/// (`{v}`, cheap) when it is also what `{v:.decimals$}` gives after
/// trimming (exact decimal rounding, slow: it may need big-number
/// arithmetic); `None` when that cannot be shown, and always for
/// `|v| >= 1e15` (exponent notation there) or a non-finite `v`. A returned
/// text reads back as exactly `v`.
///
/// Why it is the same text: the shortest text `S` lies within half the gap
/// to the next float of `v`. When that gap is below half a unit of the last
/// decimal and `S` has at most `decimals` decimals, `S` is the one multiple
/// of `10^-decimals` nearest to `v`, which is the correctly rounded result.
fn shortest_fixed(v: f64, decimals: usize) -> Option<String> {
    let magnitude = v.abs();
    let plain = magnitude < 1e15;
    if !plain {
        return None;
    }
    // Exact: neighbouring floats differ by a power of two.
    let gap = f64::from_bits(magnitude.to_bits().wrapping_add(1)) - magnitude;
    let unit = 10f64.powi(-i32::try_from(decimals).ok()?);
    let gap_small = 2.0 * gap < unit;
    if !gap_small {
        return None;
    }
    let s = format!("{v}");
    let written_decimals = s.find('.').map_or(0, |dot| s.len() - dot - 1);
    if written_decimals > decimals {
        return None;
    }
    Some(if s == "-0" { "0".into() } else { s })
}
/// Formats a position component (mm) to 1e-6 mm.
pub fn format_position(v: f64) -> String {
    format_fixed(v, POSITION_DECIMALS)
}

/// Formats a quaternion component to 1e-9.
pub fn format_quaternion(v: f64) -> String {
    format_fixed(v, QUATERNION_DECIMALS)
}

/// Normalises `q` (q1 = w first) and flips its sign if needed so it lies in
/// the same hemisphere as `reference` (q and -q are the same rotation; the
/// file keeps the sign convention it had). `None` for a (near) zero quaternion.
pub fn normalize_quaternion(q: [f64; 4], reference: [f64; 4]) -> Option<[f64; 4]> {
    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    if !n.is_finite() || n < 1e-12 {
        return None;
    }
    let mut out = q.map(|x| x / n);
    let dot: f64 = out.iter().zip(reference).map(|(a, b)| a * b).sum();
    if dot < 0.0 {
        out = out.map(|x| -x);
    }
    Some(out)
}

/// Half a unit of the last of `decimals` decimals: `0.5 * 10f64.powi(-decimals)` (a test
/// checks the table against it), without the `powi` call per number.
fn half_step(decimals: usize) -> f64 {
    const HALF_STEPS: [f64; 10] = [
        0.5 * 1e0,
        0.5 * 1e-1,
        0.5 * 1e-2,
        0.5 * 1e-3,
        0.5 * 1e-4,
        0.5 * 1e-5,
        0.5 * 1e-6,
        0.5 * 1e-7,
        0.5 * 1e-8,
        0.5 * 1e-9,
    ];
    match HALF_STEPS.get(decimals) {
        Some(&h) => h,
        None => 0.5 * 10f64.powi(-(decimals as i32)),
    }
}

/// Pushes an edit for `num` to `out` if `new` differs from it at the written precision, and
/// returns the value the number's text reads back as afterwards (the edit's text parsed, or
/// the original value when it keeps its text).
#[inline]
fn number_edit_read_back(num: Num, new: f64, decimals: usize, out: &mut Vec<Edit>) -> f64 {
    let fast = fixed_by_integers(new, decimals)
        // The shortest text reads back as `new` itself.
        .or_else(|| shortest_fixed(new, decimals).map(|text| (EditText::from(text.as_str()), new)));
    let (text, written) = match fast {
        Some(fast) => fast,
        None => {
            let text = format_fixed(new, decimals);
            let written: f64 = text.parse().unwrap_or(new);
            (EditText::from(text.as_str()), written)
        }
    };
    if (written - num.value).abs() > half_step(decimals) {
        out.push(Edit::with_text(num.span(), text));
        written
    } else {
        num.value
    }
}

impl Program {
    /// Edits that set a robtarget's `trans` (mm), `rot` (normalised here, kept
    /// in the hemisphere of the current quaternion) and optionally `robconf`.
    /// Components whose value does not change at the written precision get no
    /// edit, so their bytes stay as they were.
    ///
    /// Errors: a placeholder target (zero quaternion) or a non-finite value.
    pub fn set_pose_edits(
        &self,
        target: &RobTarget,
        trans: [f64; 3],
        rot: [f64; 4],
        robconf: Option<[i32; 4]>,
    ) -> Result<Vec<Edit>, RapidError> {
        let mut edits = Vec::with_capacity(if robconf.is_some() { 11 } else { 7 });
        self.set_pose_edits_into(target, trans, rot, robconf, &mut edits)?;
        Ok(edits)
    }

    /// [`Program::set_pose_edits`] appended to `out` (nothing is appended on an error), and
    /// what each number of the target reads back as after the edits: `trans`, `rot`, `robconf`
    /// in order (the text written, parsed; the original value where the text stays).
    pub fn set_pose_edits_into(
        &self,
        target: &RobTarget,
        trans: [f64; 3],
        rot: [f64; 4],
        robconf: Option<[i32; 4]>,
        out: &mut Vec<Edit>,
    ) -> Result<[f64; 11], RapidError> {
        let loc = || Box::new(self.location(target.span()));
        if target.is_placeholder() {
            return Err(RapidError::Placeholder {
                loc: loc(),
                target: target.label(),
            });
        }
        let names = ["x", "y", "z", "q1", "q2", "q3", "q4"];
        for (name, v) in names.iter().zip(trans.iter().chain(rot.iter())) {
            if !v.is_finite() {
                return Err(RapidError::NonFinite {
                    loc: loc(),
                    target: target.label(),
                    what: (*name).to_string(),
                    value: *v,
                });
            }
        }
        let q = normalize_quaternion(rot, target.rot_values()).ok_or_else(|| {
            RapidError::NonFinite {
                loc: loc(),
                target: target.label(),
                what: "|q|".into(),
                value: 0.0,
            }
        })?;
        // The spans of the numbers that may be edited: trans, rot and (when given) robconf.
        let needed = if robconf.is_some() { 11 } else { 7 };
        let spans = super::extract::first_number_spans(&self.source, target.span(), needed).ok_or(
            RapidError::EditOutOfBounds {
                span: target.span(),
                len: self.source.len(),
            },
        )?;
        let values = target.values();
        let num = |k: usize| Num::new(values[k], spans[k]).unwrap_or_default();
        let mut read_back = [0.0; 11];
        for (k, v) in trans.into_iter().enumerate() {
            read_back[k] = number_edit_read_back(num(k), v, POSITION_DECIMALS, out);
        }
        // A quaternion component that equals the input's own normalised value at the written
        // precision keeps its text (`0.707107` stays, though |q| ≠ 1 in the last digit).
        let q_in = normalize_quaternion(target.rot_values(), target.rot_values());
        let half_step = half_step(QUATERNION_DECIMALS);
        for (k, v) in q.into_iter().enumerate() {
            read_back[3 + k] = if q_in.is_some_and(|qi| (qi[k] - v).abs() <= half_step) {
                values[3 + k]
            } else {
                number_edit_read_back(num(3 + k), v, QUATERNION_DECIMALS, out)
            };
        }
        for k in 0..4 {
            read_back[7 + k] = match robconf {
                Some(cf) => number_edit_read_back(num(7 + k), f64::from(cf[k]), 0, out),
                None => values[7 + k],
            };
        }
        Ok(read_back)
    }

    /// Applies edits built from this program and returns the new file bytes.
    pub fn rewrite(&self, edits: &[Edit]) -> Result<Vec<u8>, RapidError> {
        apply_edits(&self.source, edits)
    }

    /// [`Program::rewrite`] with edits kept in lists ([`Edits`], as `compensate` collects them).
    pub fn rewrite_lists(&self, edits: &Edits) -> Result<Vec<u8>, RapidError> {
        apply_edit_lists(&self.source, edits)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_format() {
        assert_eq!(format_position(1.0), "1");
        assert_eq!(format_position(-0.0000001), "0");
        assert_eq!(format_position(-12.3456789), "-12.345679");
        assert_eq!(format_position(1234567.5), "1234567.5");
        assert_eq!(format_position(100.10), "100.1");
        assert_eq!(
            format_quaternion(std::f64::consts::FRAC_1_SQRT_2),
            "0.707106781"
        );
        assert_eq!(format_fixed(9e9, 6), "9000000000");
        assert_eq!(format_fixed(2e16, 6), "2E16");
    }

    /// `format_fixed` without the fast path (the original definition).
    fn exact_reference(v: f64, decimals: usize) -> String {
        if !v.is_finite() {
            return format!("{v}");
        }
        if v.abs() >= 1e15 {
            return format!("{v:E}");
        }
        let mut s = format!("{v:.decimals$}");
        if s.contains('.') {
            let trimmed = s.trim_end_matches('0').trim_end_matches('.').len();
            s.truncate(trimmed);
        }
        if s == "-0" {
            s = "0".into();
        }
        s
    }

    #[test]
    fn fast_path_matches_exact_rounding() {
        let mut values = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            0.1,
            0.2,
            0.3,
            1e-7,
            -1e-7,
            5e-7,
            4.9999995e-7,
            0.0000005,
            0.0000015,
            2.5,
            0.125,
            1e9,
            9e9,
            4294967296.001,
            8388608.5,
            1e14,
            1e15,
            1e300,
            f64::MIN_POSITIVE,
            5e-324,
            f64::MAX,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
        ];
        let mut x: u64 = 0x2545_f491_4f6c_dd1d;
        for _ in 0..200_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let mantissa = (x >> 11) as f64 / (1u64 << 53) as f64;
            let scale = 10f64.powi((x % 23) as i32 - 11);
            let v = (mantissa - 0.5) * scale;
            values.push(v);
            // Values with few decimals, as generators write them.
            values.push((v * 1000.0).round() / 1000.0 + 0.001);
            values.push(f64::from_bits(x));
            // Ties and near-ties at the written precision.
            let tie = (x % 2_000_001) as f64 / 2e6 - 0.5;
            values.push(tie);
            values.push(tie * 1e3 + 0.0000005);
        }
        for v in values {
            for decimals in [0, 1, 2, 3, 4, 6, 8, 9, 10, 12, 17] {
                let reference = exact_reference(v, decimals);
                assert_eq!(
                    format_fixed(v, decimals),
                    reference,
                    "{v:e} to {decimals} decimals"
                );
                if let Some((edit_text, written)) = fixed_by_integers(v, decimals) {
                    let text = edit_text.as_str();
                    assert!(edit_text == EditText::from(text), "{text}");
                    assert_eq!(
                        matches!(EditText::from(text), EditText::Inline { .. }),
                        text.len() <= INLINE_TEXT
                    );
                    assert_eq!(EditText::from(text).as_str(), text);
                    assert!(EditText::from_ascii(text.as_bytes()) == EditText::from(text));
                    assert_eq!(text, reference);
                    assert_eq!(Ok(written), text.parse::<f64>(), "{text}");
                }
            }
        }
    }

    #[test]
    fn edits_into_a_vector_are_the_edits_of_set_pose_edits() {
        let src = b"MODULE m\r\n  CONST robtarget p := [[1,2,3],[1,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\r\n  CONST robtarget q := [[ 4 , -5 ,6 ],[0,0,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];\r\nENDMODULE\r\n";
        let p = crate::rapid::parse("t", src.to_vec()).unwrap();
        let [a, b] = p.robtargets() else {
            panic!("two targets")
        };
        let mut out = vec![Edit::new(Span::new(0, 0), "!")];
        let read_back = p
            .set_pose_edits_into(
                a,
                [1.5, 2.0, -3.25],
                [0.0, 1.0, 0.0, 0.0],
                Some([0, 1, 0, 0]),
                &mut out,
            )
            .unwrap();
        let alone = p
            .set_pose_edits(
                a,
                [1.5, 2.0, -3.25],
                [0.0, 1.0, 0.0, 0.0],
                Some([0, 1, 0, 0]),
            )
            .unwrap();
        assert_eq!(out[1..], alone[..]);
        // x, z, q1, q2 and cf4 change; y, q3, q4 and cf1, cf6, cfx keep their text.
        let texts: Vec<&str> = alone.iter().map(Edit::text).collect();
        assert_eq!(texts, ["1.5", "-3.25", "0", "1", "1"]);
        assert_eq!(
            read_back,
            [1.5, 2.0, -3.25, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]
        );
        // An error appends nothing.
        let before = out.len();
        assert!(
            p.set_pose_edits_into(b, [1.0; 3], [1.0, 0.0, 0.0, 0.0], None, &mut out)
                .is_err()
        );
        assert_eq!(out.len(), before);
    }

    #[test]
    fn half_steps_are_powi() {
        for d in 0..12 {
            assert_eq!(
                half_step(d).to_bits(),
                (0.5 * 10f64.powi(-(d as i32))).to_bits(),
                "{d}"
            );
        }
    }

    #[test]
    fn edit_lists_are_one_list() {
        let src = b"abcdefgh";
        let all = vec![
            Edit::new(Span::new(0, 1), "X"),
            Edit::new(Span::new(2, 4), ""),
            Edit::new(Span::new(5, 5), "yz"),
            Edit::new(Span::new(7, 8), "!"),
        ];
        let mut lists = Edits::new();
        lists.push_chunk(all[..1].to_vec());
        lists.push_chunk(Vec::new());
        lists.push_chunk(all[1..].to_vec());
        assert_eq!(lists.len(), 4);
        assert_eq!(lists.chunks().len(), 2);
        assert_eq!(lists, Edits::from(all.clone()));
        assert_eq!(apply_edit_lists(src, &lists).unwrap(), b"Xbeyzfg!".to_vec());
        assert_eq!(
            apply_edit_lists(src, &lists).unwrap(),
            apply_edits(src, &all).unwrap()
        );
        assert_eq!(lists.clone().into_vec(), all);
        // Lists out of order are sorted, overlaps across lists are found.
        let mut swapped = Edits::new();
        swapped.push_chunk(all[2..].to_vec());
        swapped.push_chunk(all[..2].to_vec());
        assert_eq!(
            apply_edit_lists(src, &swapped).unwrap(),
            apply_edits(src, &all).unwrap()
        );
        let mut overlapping = Edits::new();
        overlapping.push_chunk(vec![Edit::new(Span::new(0, 3), "")]);
        overlapping.push_chunk(vec![Edit::new(Span::new(2, 4), "")]);
        assert!(matches!(
            apply_edit_lists(src, &overlapping),
            Err(RapidError::OverlappingEdits { .. })
        ));
    }

    #[test]
    fn a_rewrite_on_threads_is_the_rewrite_in_one_pass() {
        // A source above the parallel threshold, edits of every length change, in many pieces.
        let src: Vec<u8> = (0..PARALLEL_REWRITE_BYTES + 12_345)
            .map(|i| b'a' + (i % 26) as u8)
            .collect();
        let mut all = vec![Edit::new(Span::new(0, 0), "<")];
        let mut at = 3;
        while at + 20 < src.len() {
            let k = all.len();
            all.push(Edit::new(Span::new(at, at + k % 4), "x".repeat(k % 5)));
            at += 7 + k % 13;
        }
        all.push(Edit::new(
            Span::new(src.len() - 1, src.len()),
            "-1234567890.123456",
        ));
        assert!(all.len() > 2 * REWRITE_PIECE_EDITS);
        let one = apply_sorted_lists(&src, std::iter::once(all.as_slice())).unwrap();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let lists = {
            let mut lists = Edits::new();
            for list in all.chunks(1000) {
                lists.push_chunk(list.to_vec());
            }
            lists
        };
        let (a, b) = pool.install(|| (apply_edits(&src, &all), apply_edit_lists(&src, &lists)));
        assert!(on_threads(&src) || rayon::current_num_threads() == 1);
        assert_eq!(a.unwrap(), one);
        assert_eq!(b.unwrap(), one);
        let added: usize = all.iter().map(|e| e.text().len()).sum();
        let removed: usize = all.iter().map(|e| e.span().end - e.span().start).sum();
        assert_eq!(one.len(), src.len() + added - removed);
        assert_eq!(&one[..4], b"<abc");
        assert_eq!(&one[one.len() - 19..], b"p-1234567890.123456");
        // The same errors as in one pass.
        let mut bad = all.clone();
        let mid = bad.len() / 2;
        bad[mid] = Edit::new(
            Span::new(bad[mid - 1].span().start, bad[mid].span().end),
            "",
        );
        let (a, b) = pool.install(|| {
            (
                apply_edits(&src, &bad).unwrap_err().to_string(),
                apply_sorted_lists(&src, std::iter::once(bad.as_slice()))
                    .unwrap_err()
                    .to_string(),
            )
        });
        assert_eq!(a, b);
        assert!(a.contains("overlap"), "{a}");
        let mut far = all.clone();
        far.push(Edit::new(Span::new(src.len(), src.len() + 1), ""));
        assert!(matches!(
            pool.install(|| apply_edits(&src, &far)),
            Err(RapidError::EditOutOfBounds { .. })
        ));
        assert_eq!(pool.install(|| apply_edits(&src, &[])).unwrap(), src);
    }

    #[test]
    fn collected_edits_do_not_depend_on_threads() {
        // More items than two lists; every third item pushes nothing, some push two edits.
        let items: Vec<usize> = (0..2 * EDIT_CHUNK_ITEMS + 37).collect();
        let make = |&i: &usize, r: &mut usize, out: &mut Vec<Edit>| {
            *r = i + 1;
            for k in 0..i % 3 {
                out.push(Edit::new(
                    Span::new(3 * i + k, 3 * i + k + 1),
                    (i % 10).to_string(),
                ));
            }
        };
        let mut one = vec![0; items.len()];
        let in_turn = collect_edits(&items, &mut one, false, make);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let mut two = vec![0; items.len()];
        let on_threads = pool.install(|| collect_edits(&items, &mut two, true, make));
        assert_eq!(in_turn.len(), items.iter().map(|i| i % 3).sum::<usize>());
        assert_eq!(in_turn, on_threads);
        assert_eq!(in_turn.chunks().len(), 3);
        assert_eq!(one, two);
        assert_eq!(one[5], 6);
        let spans: Vec<usize> = in_turn.iter().map(|e| e.span().start).collect();
        assert!(spans.is_sorted());
        assert_eq!(spans[..3], [3, 6, 7]);
    }

    /// 16 bytes (was 24: two `u32` offsets beside a 16-byte text): on the 50 MB module of the
    /// throughput bench the edits are 0.63 B per source byte instead of 0.95.
    #[test]
    fn an_edit_is_16_bytes() {
        assert_eq!(std::mem::size_of::<Edit>(), 16);
        // A span past `u32` offsets is refused when applied, never cut to a wrong offset.
        let far = Edit::new(Span::new(1 << 33, (1 << 33) + 1), "1");
        assert_eq!(far.span(), Span::new(u32::MAX as usize, 0));
        assert!(matches!(
            apply_edits(b"abc", &[far]),
            Err(RapidError::EditOutOfBounds { .. })
        ));
        let long = "-1234567890.123456";
        assert_eq!(Edit::new(Span::new(0, 1), long).text(), long);
    }

    /// Edits in place and on the heap read back as they were made, compare as edits, and
    /// rewrite alike: texts of 0 to 12 bytes in place, longer ones, 12 bytes starting with a
    /// control character below 12, spans of more than 30 bytes and offsets from 128 MiB on on
    /// the heap.
    #[test]
    fn edits_read_back_in_either_form() {
        let in_place = |e: &Edit| matches!(e.0, EditRepr::Short { .. });
        let far = 1usize << 27;
        let cases: [(Span, &str, bool); 14] = [
            (Span::new(0, 0), "", true),
            (Span::new(3, 3), "x", true),
            (Span::new(5, 9), "-0.707106781", true),
            (Span::new(5, 35), "123456789012", true),
            (Span::new(5, 36), "1", false),
            (Span::new(5, 9), "-12345.678912", false),
            (Span::new(5, 9), "a\0b", true),
            (Span::new(5, 9), "\0", true),
            (Span::new(5, 9), "\u{b}23456789012", false),
            (Span::new(5, 9), "\u{c}23456789012", true),
            (Span::new(far - 1, far + 29), "7", true),
            (Span::new(far, far + 1), "7", false),
            (Span::new(9, 4), "7", false),
            (Span::new(4, 4), "é", true),
        ];
        for (span, text, short) in cases {
            let e = Edit::new(span, text);
            assert_eq!((e.span(), e.text()), (span, text), "{e:?}");
            assert_eq!(in_place(&e), short, "{e:?}");
            assert_eq!(e.clone(), e);
            assert_ne!(e, Edit::new(span, format!("{text}0")));
            assert_eq!(e.parts().2, text.as_bytes());
        }
        // One source, edits of both forms.
        let src = b"[[1.5,-2,3],[1,0,0,0]] and the rest of the line, long enough to be replaced";
        let edits = [
            Edit::new(Span::new(2, 5), "-0.707106781"),
            Edit::new(Span::new(6, 8), "-12345.678912"),
            Edit::new(Span::new(23, 72), "!"),
        ];
        assert_eq!(
            edits.iter().map(in_place).collect::<Vec<_>>(),
            [true, false, false]
        );
        assert_eq!(
            apply_edits(src, &edits).unwrap(),
            b"[[-0.707106781,-12345.678912,3],[1,0,0,0]] !ced"
        );
    }

    #[test]
    fn quaternion_keeps_hemisphere() {
        let q = normalize_quaternion([0.0, -2.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0]);
        assert_eq!(q, Some([0.0, -1.0, 0.0, 0.0]));
        let q = normalize_quaternion([0.0, 2.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0]);
        assert_eq!(q, Some([-0.0, -1.0, -0.0, -0.0]));
        assert_eq!(normalize_quaternion([0.0; 4], [1.0, 0.0, 0.0, 0.0]), None);
    }

    #[test]
    fn edits_checked() {
        let src = b"abcdef";
        let out = apply_edits(
            src,
            &[
                Edit::new(Span::new(4, 5), "XY"),
                Edit::new(Span::new(0, 1), ""),
            ],
        )
        .unwrap();
        assert_eq!(out, b"bcdXYf");
        assert!(matches!(
            apply_edits(
                src,
                &[
                    Edit::new(Span::new(0, 3), ""),
                    Edit::new(Span::new(2, 4), "")
                ]
            ),
            Err(RapidError::OverlappingEdits { .. })
        ));
        assert!(matches!(
            apply_edits(src, &[Edit::new(Span::new(5, 9), "")]),
            Err(RapidError::EditOutOfBounds { .. })
        ));
        assert_eq!(apply_edits(src, &[]).unwrap(), src.to_vec());
    }
}
