//! Byte-exact rewriting: edits are `(span, new text)` replacements applied in
//! one pass; every byte outside an edit is copied through unchanged, so a
//! program with no edits is written back byte for byte (line endings,
//! spacing, comments, encoding and untouched numbers stay as they were).
//!
//! Numbers are formatted in a fixed, locale-independent way: positions to
//! 1e-6 mm and quaternion components to 1e-9, trailing zeros trimmed, never
//! `-0` and never exponent notation (unless `|v| >= 1e15`).

use super::error::RapidError;
use super::lexer::Span;
use super::model::{Num, Program, RobTarget};

/// Decimals written for positions (mm): 1e-6 mm.
pub const POSITION_DECIMALS: usize = 6;
/// Decimals written for quaternion components: 1e-9.
pub const QUATERNION_DECIMALS: usize = 9;

/// One replacement: the bytes of [`Edit::span`] become [`Edit::text`].
///
/// The span is kept as two `u32` offsets (an edit is 24 bytes: a compensated target's 7 to
/// 11 edits are held twice while `compensate` collects them). A span that does not fit
/// (past [`super::model::MAX_SOURCE_BYTES`], which the parser never gives) is kept as an
/// inverted span, which [`apply_edits`] reports as out of bounds: never a wrong offset.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Edit {
    /// First byte replaced.
    start: u32,
    /// One past the last byte replaced.
    end: u32,
    /// Replacement text (ASCII for numbers).
    text: EditText,
}

impl Edit {
    /// An edit replacing `span` by `text`.
    pub fn new(span: Span, text: impl Into<String>) -> Edit {
        Edit::with_text(span, EditText::from(text.into().as_str()))
    }

    fn with_text(span: Span, text: EditText) -> Edit {
        match (u32::try_from(span.start), u32::try_from(span.end)) {
            (Ok(start), Ok(end)) => Edit { start, end, text },
            // Inverted: `apply_edits` rejects it (see the type's doc).
            _ => Edit {
                start: u32::MAX,
                end: 0,
                text,
            },
        }
    }

    /// Bytes replaced (an inverted span for one that did not fit, see the type's doc).
    pub fn span(&self) -> Span {
        Span::new(self.start as usize, self.end as usize)
    }

    /// The replacement text.
    pub fn text(&self) -> &str {
        self.text.as_str()
    }
}

/// Bytes an [`EditText`] holds without a heap allocation: the numbers of a compensated
/// target as written (`-1234.567891`, `-0.707106781`: 12 bytes) with room to spare. A longer
/// text ([`fixed_by_integers`] writes up to a sign, 16 digits and a point) goes to the heap.
const INLINE_TEXT: usize = 14;

/// The text of an [`Edit`]: short texts (the numbers of a compensated target, 7 to 11 per
/// target) inline, so an edit is 24 bytes and no allocation; longer ones on the heap (boxed
/// twice so that the rare case does not make every edit larger).
#[derive(Clone, PartialEq, Eq)]
enum EditText {
    Inline {
        len: u8,
        bytes: [u8; INLINE_TEXT],
    },
    #[allow(clippy::box_collection)]
    Heap(Box<String>),
}

impl EditText {
    /// The bytes of the text (no UTF-8 check: what [`apply_edits`] copies).
    fn as_bytes(&self) -> &[u8] {
        match self {
            EditText::Inline { len, bytes } => &bytes[..usize::from(*len)],
            EditText::Heap(s) => s.as_bytes(),
        }
    }

    /// The text of ASCII bytes (digits, sign and point), without a UTF-8 check.
    fn from_ascii(text: &[u8]) -> EditText {
        match u8::try_from(text.len()) {
            Ok(len) if text.len() <= INLINE_TEXT && text.is_ascii() => {
                let mut bytes = [0; INLINE_TEXT];
                bytes[..text.len()].copy_from_slice(text);
                EditText::Inline { len, bytes }
            }
            _ => EditText::from(String::from_utf8_lossy(text).as_ref()),
        }
    }

    fn as_str(&self) -> &str {
        match self {
            // Always the bytes of a whole `&str` (see `From`): valid UTF-8.
            EditText::Inline { len, bytes } => {
                std::str::from_utf8(&bytes[..usize::from(*len)]).unwrap_or_default()
            }
            EditText::Heap(s) => s.as_str(),
        }
    }
}

impl From<&str> for EditText {
    fn from(s: &str) -> EditText {
        match u8::try_from(s.len()) {
            Ok(len) if s.len() <= INLINE_TEXT => {
                let mut bytes = [0; INLINE_TEXT];
                bytes[..s.len()].copy_from_slice(s.as_bytes());
                EditText::Inline { len, bytes }
            }
            _ => EditText::Heap(Box::new(s.to_string())),
        }
    }
}

impl std::fmt::Debug for EditText {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        std::fmt::Debug::fmt(self.as_str(), f)
    }
}

/// Applies `edits` to `src` in one pass. Edits may come in any order; they
/// must lie inside `src` and must not overlap (two empty insertions at the
/// same offset are also rejected).
pub fn apply_edits(src: &[u8], edits: &[Edit]) -> Result<Vec<u8>, RapidError> {
    let key = |e: &Edit| (e.start, e.end);
    // Edits of the targets in source order come sorted: then no sorted copy is made.
    if edits.is_sorted_by_key(key) {
        return apply_sorted(src, edits.iter());
    }
    let mut sorted: Vec<&Edit> = edits.iter().collect();
    sorted.sort_by_key(|e| key(e));
    apply_sorted(src, sorted.into_iter())
}

/// [`apply_edits`] of edits that come sorted by span.
fn apply_sorted<'e>(
    src: &[u8],
    sorted: impl Iterator<Item = &'e Edit> + Clone,
) -> Result<Vec<u8>, RapidError> {
    // Exactly the output's length when the edits are valid (each replaces its span).
    let (added, removed) = sorted.clone().fold((0usize, 0usize), |(a, r), e| {
        (
            a + e.text.as_bytes().len(),
            r + e.end.saturating_sub(e.start) as usize,
        )
    });
    let mut out = Vec::with_capacity((src.len() + added).saturating_sub(removed));
    let mut pos = 0;
    let mut prev: Option<Span> = None;
    for e in sorted {
        let span = e.span();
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
        out.extend_from_slice(&src[pos..span.start]);
        out.extend_from_slice(e.text.as_bytes());
        pos = span.end;
        prev = Some(span);
    }
    out.extend_from_slice(&src[pos..]);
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
        return s.as_str().to_string();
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

/// Number of decimal digits of `n` (1 for 0).
fn decimal_digits(n: u64) -> usize {
    let mut digits = 1;
    let mut bound = 10u64;
    while digits < 20 && n >= bound {
        digits += 1;
        bound = bound.saturating_mul(10);
    }
    digits
}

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
    let rounded = if shift >= 128 {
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
    // Sign, integer digits, '.', up to 9 decimals: at most 1 + 16 + 1 + 9 bytes (< 2^53).
    let mut buf = [0u8; 32];
    let mut len = 0;
    if negative && rounded != 0 {
        buf[0] = b'-';
        len = 1;
    }
    // The integer digits, two at a time from the right, into their place.
    let n_int = decimal_digits(int_part);
    let mut rest = int_part;
    let mut p = len + n_int;
    while rest >= 100 {
        p -= 2;
        let d = 2 * (rest % 100) as usize;
        buf[p..p + 2].copy_from_slice(&DIGIT_PAIRS[d..d + 2]);
        rest /= 100;
    }
    if rest >= 10 {
        let d = 2 * rest as usize;
        buf[len..len + 2].copy_from_slice(&DIGIT_PAIRS[d..d + 2]);
    } else {
        buf[len] = b'0' + rest as u8;
    }
    len += n_int;
    if frac_part != 0 {
        // The decimals without their trailing zeros, zero-padded on the left to `used`.
        let (mut rest, mut used) = (frac_part, decimals);
        while rest % 10 == 0 {
            rest /= 10;
            used -= 1;
        }
        buf[len] = b'.';
        let mut p = len + 1 + used;
        for _ in 0..used / 2 {
            p -= 2;
            let d = 2 * (rest % 100) as usize;
            buf[p..p + 2].copy_from_slice(&DIGIT_PAIRS[d..d + 2]);
            rest /= 100;
        }
        if used % 2 == 1 {
            buf[p - 1] = b'0' + (rest % 10) as u8;
        }
        len += 1 + used;
    }
    // ASCII digits, sign and point only.
    let text = EditText::from_ascii(&buf[..len]);
    // Both operands are exact in f64 and the division rounds correctly, so
    // this is what parsing the text gives.
    let magnitude = rounded as f64 / scale as f64;
    let written = if negative { -magnitude } else { magnitude };
    Some((text, written))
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

/// An edit for `num` if `new` differs from it at the written precision, and the value the
/// number's text reads back as afterwards (the edit's text parsed, or the original value when
/// it keeps its text).
fn number_edit_read_back(num: Num, new: f64, decimals: usize) -> (Option<Edit>, f64) {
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
    let half_step = 0.5 * 10f64.powi(-(decimals as i32));
    if (written - num.value).abs() > half_step {
        (Some(Edit::with_text(num.span(), text)), written)
    } else {
        (None, num.value)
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
        self.set_pose_edits_read_back(target, trans, rot, robconf)
            .map(|(edits, _)| edits)
    }

    /// [`Program::set_pose_edits`], and what each number of the target reads back as after
    /// the edits: `trans`, `rot`, `robconf` in order (the text written, parsed; the original
    /// value where the text stays). The vector has room for exactly the edits there can be (7,
    /// or 11 with `robconf`).
    pub(crate) fn set_pose_edits_read_back(
        &self,
        target: &RobTarget,
        trans: [f64; 3],
        rot: [f64; 4],
        robconf: Option<[i32; 4]>,
    ) -> Result<(Vec<Edit>, [f64; 11]), RapidError> {
        let mut edits = Vec::with_capacity(if robconf.is_some() { 11 } else { 7 });
        let read_back = self.set_pose_edits_into(target, trans, rot, robconf, &mut edits)?;
        Ok((edits, read_back))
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
        let loc = || Box::new(self.location(target.span));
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
        let spans = super::extract::first_number_spans(&self.source, target.span, needed).ok_or(
            RapidError::EditOutOfBounds {
                span: target.span,
                len: self.source.len(),
            },
        )?;
        let values = target.values();
        let num = |k: usize| Num::new(values[k], spans[k]).unwrap_or_default();
        let mut read_back = [0.0; 11];
        let mut at = 0;
        let mut push = |edit: (Option<Edit>, f64)| {
            out.extend(edit.0);
            read_back[at] = edit.1;
            at += 1;
        };
        for (k, v) in trans.into_iter().enumerate() {
            push(number_edit_read_back(num(k), v, POSITION_DECIMALS));
        }
        // A quaternion component that equals the input's own normalised value at the written
        // precision keeps its text (`0.707107` stays, though |q| ≠ 1 in the last digit).
        let q_in = normalize_quaternion(target.rot_values(), target.rot_values());
        let half_step = 0.5 * 10f64.powi(-(QUATERNION_DECIMALS as i32));
        for (k, v) in q.into_iter().enumerate() {
            if q_in.is_some_and(|qi| (qi[k] - v).abs() <= half_step) {
                push((None, values[3 + k]));
                continue;
            }
            push(number_edit_read_back(num(3 + k), v, QUATERNION_DECIMALS));
        }
        for k in 0..4 {
            match robconf {
                Some(cf) => push(number_edit_read_back(num(7 + k), f64::from(cf[k]), 0)),
                None => push((None, values[7 + k])),
            }
        }
        Ok(read_back)
    }

    /// Applies edits built from this program and returns the new file bytes.
    pub fn rewrite(&self, edits: &[Edit]) -> Result<Vec<u8>, RapidError> {
        apply_edits(&self.source, edits)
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
                if let Some((text, written)) = fixed_by_integers(v, decimals) {
                    let text = text.as_str();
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
    fn an_edit_is_24_bytes() {
        assert_eq!(std::mem::size_of::<Edit>(), 24);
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
