//! The mark `rapidfix compensate` writes into a module it changed: one `!` comment line
//! directly after the `MODULE` line, in the file's own line ending,
//!
//! ```text
//! ! rapidfix 0.1.0 compensated: calibration sha256 <64 hex>; original "prog.mod" sha256 <64 hex>
//! ```
//!
//! It names the version, the calibration file's SHA-256 and the input module's file name and
//! SHA-256, and no time, so identical inputs give identical bytes. A module bearing it is
//! refused by `compensate` ([`find`]): correcting a corrected module corrects it twice.

use sha2::{Digest, Sha256};

/// The text every mark line starts with (after `!` and a space).
pub const PREFIX: &str = "rapidfix ";
const MIDDLE: &str = " compensated: calibration sha256 ";

/// What a mark records.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mark {
    /// rapidfix version that wrote it.
    pub version: String,
    /// SHA-256 of the calibration file, lower-case hex.
    pub calibration_sha256: String,
    /// File name (without directories) of the module that was compensated.
    pub original: String,
    /// SHA-256 of that module's bytes, lower-case hex.
    pub original_sha256: String,
}

/// Lower-case hex SHA-256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

impl Mark {
    /// The mark of this rapidfix for a module `original_name` with bytes `original`,
    /// compensated with the calibration file's bytes `calibration`.
    pub fn new(calibration: &[u8], original_name: &str, original: &[u8]) -> Mark {
        // A comment runs to the end of the line: no control characters, no quote.
        let name: String = original_name
            .chars()
            .map(|c| if c.is_control() || c == '"' { '?' } else { c })
            .collect();
        Mark {
            version: env!("CARGO_PKG_VERSION").to_string(),
            calibration_sha256: sha256_hex(calibration),
            original: name,
            original_sha256: sha256_hex(original),
        }
    }

    /// The comment line, without a line ending.
    pub fn line(&self) -> String {
        format!(
            "! {PREFIX}{}{MIDDLE}{}; original \"{}\" sha256 {}",
            self.version, self.calibration_sha256, self.original, self.original_sha256
        )
    }

    /// Reads a mark line (leading blanks allowed).
    pub fn parse(line: &str) -> Option<Mark> {
        let rest = line.trim().strip_prefix('!')?.trim_start();
        let rest = rest.strip_prefix(PREFIX)?;
        let (version, rest) = rest.split_once(MIDDLE)?;
        let (cal, rest) = rest.split_once("; original \"")?;
        let (name, sha) = rest.rsplit_once("\" sha256 ")?;
        let hex64 = |s: &str| s.len() == 64 && s.bytes().all(|b| b.is_ascii_hexdigit());
        let sha = sha.trim_end();
        (hex64(cal) && hex64(sha)).then(|| Mark {
            version: version.to_string(),
            calibration_sha256: cal.to_string(),
            original: name.to_string(),
            original_sha256: sha.to_string(),
        })
    }
}

/// Lines of `src` with their byte ranges: (start, end without the line ending, end with it).
fn lines(src: &[u8]) -> impl Iterator<Item = (usize, usize, usize)> + '_ {
    let mut at = 0;
    std::iter::from_fn(move || {
        if at >= src.len() {
            return None;
        }
        let start = at;
        let nl = src[start..].iter().position(|&b| b == b'\n');
        let full_end = nl.map_or(src.len(), |i| start + i + 1);
        let mut end = nl.map_or(src.len(), |i| start + i);
        if end > start && src[end - 1] == b'\r' {
            end -= 1;
        }
        at = full_end;
        Some((start, end, full_end))
    })
}

/// The first mark in `src` (anywhere, in case it was moved), if any.
pub fn find(src: &[u8]) -> Option<Mark> {
    // Every mark line holds `MIDDLE`: only the lines around its occurrences are read (one
    // vectorised scan of the source instead of a walk over every line), in source order.
    let mut after = 0;
    memchr::memmem::find_iter(src, MIDDLE.as_bytes()).find_map(|at| {
        if at < after {
            return None;
        }
        let start = memchr::memrchr(b'\n', &src[..at]).map_or(0, |i| i + 1);
        let end = memchr::memchr(b'\n', &src[at..]).map_or(src.len(), |i| at + i);
        after = end;
        let line = &src[start..end];
        let line = line.strip_suffix(b"\r").unwrap_or(line);
        Mark::parse(&String::from_utf8_lossy(line))
    })
}

/// Whether a line's code (before any `!` comment) starts with the word `MODULE`.
fn is_module_line(line: &[u8]) -> bool {
    let code = line.split(|&b| b == b'!').next().unwrap_or(&[]);
    let code = code.trim_ascii_start();
    code.len() >= 6
        && code[..6].eq_ignore_ascii_case(b"MODULE")
        && code
            .get(6)
            .is_none_or(|b| !(b.is_ascii_alphanumeric() || *b == b'_'))
}

/// `src` with `mark` inserted directly after the first `MODULE` line, ended like that line
/// (CRLF or LF; a last line without an ending gets the file's first line ending, else LF).
/// `None` when `src` has no `MODULE` line.
pub fn insert(src: &[u8], mark: &Mark) -> Option<Vec<u8>> {
    let (at, inserted) = insertion(src, mark)?;
    let mut out = Vec::with_capacity(src.len() + inserted.len());
    out.extend_from_slice(&src[..at]);
    out.extend_from_slice(&inserted);
    out.extend_from_slice(&src[at..]);
    Some(out)
}

/// [`insert`] into `bytes` itself (the same bytes result, without a second copy of a large
/// module); false when `bytes` has no `MODULE` line (left as it is).
pub fn insert_in_place(bytes: &mut Vec<u8>, mark: &Mark) -> bool {
    let Some((at, inserted)) = insertion(bytes, mark) else {
        return false;
    };
    let (len, n) = (bytes.len(), inserted.len());
    bytes.reserve_exact(n);
    bytes.resize(len + n, 0);
    bytes.copy_within(at..len, at + n);
    bytes[at..at + n].copy_from_slice(&inserted);
    true
}

/// Where [`insert`] puts the mark in `src` and the bytes it puts there: the mark line with its
/// line ending, after the first `MODULE` line's ending (added when that line has none).
fn insertion(src: &[u8], mark: &Mark) -> Option<(usize, Vec<u8>)> {
    let (_, end, full_end) = lines(src).find(|&(a, b, _)| is_module_line(&src[a..b]))?;
    let first_ending: &[u8] = lines(src)
        .find(|&(_, b, f)| f > b)
        .map_or(b"\n", |(_, b, f)| &src[b..f]);
    let mut out = Vec::with_capacity(200);
    let ending = if full_end > end {
        &src[end..full_end]
    } else {
        out.extend_from_slice(first_ending);
        first_ending
    };
    out.extend_from_slice(mark.line().as_bytes());
    if full_end < src.len() || full_end > end {
        out.extend_from_slice(ending);
    }
    Some((full_end, out))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mark() -> Mark {
        Mark::new(b"{}", "dir-free name.mod", b"MODULE m\nENDMODULE\n")
    }

    #[test]
    fn the_mark_goes_after_the_module_line_in_its_line_ending() {
        let m = mark();
        let src = b"%%%\r\n  VERSION:1\r\n%%%\r\nMODULE m(SYSMODULE) ! x\r\n  PROC a()\r\n  ENDPROC\r\nENDMODULE\r\n";
        let out = insert(src, &m).unwrap();
        let want = format!(
            "%%%\r\n  VERSION:1\r\n%%%\r\nMODULE m(SYSMODULE) ! x\r\n{}\r\n  PROC a()\r\n  ENDPROC\r\nENDMODULE\r\n",
            m.line()
        );
        assert_eq!(String::from_utf8(out.clone()).unwrap(), want);
        assert_eq!(find(&out), Some(m.clone()));
        assert_eq!(find(src), None);
        let lf = insert(b"! MODULE in a comment\nmodule m\nendmodule\n", &m).unwrap();
        assert_eq!(
            String::from_utf8(lf).unwrap(),
            format!("! MODULE in a comment\nmodule m\n{}\nendmodule\n", m.line())
        );
        assert_eq!(insert(b"PROC a()\nENDPROC\n", &m), None);
        assert_eq!(insert(b"MODULES m\n", &m), None, "MODULES is another word");
    }

    /// In place, the mark gives the bytes [`insert`] gives: every line ending, a module line
    /// last with and without an ending, no module line, capacity to spare or none.
    #[test]
    fn inserting_in_place_equals_inserting_into_a_copy() {
        let m = mark();
        let sources: &[&[u8]] = &[
            b"MODULE m\nENDMODULE\n",
            b"%%%\r\n  VERSION:1\r\n%%%\r\nMODULE m(SYSMODULE) ! x\r\n  PROC a()\r\nENDMODULE\r\n",
            b"! MODULE in a comment\nmodule m\nendmodule",
            b"x\r\nMODULE m",
            b"MODULE m",
            b"MODULE m\r",
            b"PROC a()\nENDPROC\n",
            b"",
        ];
        for src in sources {
            for spare in [0, 1, 500] {
                let mut bytes = Vec::with_capacity(src.len() + spare);
                bytes.extend_from_slice(src);
                let done = insert_in_place(&mut bytes, &m);
                match insert(src, &m) {
                    Some(want) => {
                        assert!(done);
                        assert_eq!(bytes, want, "{:?}", String::from_utf8_lossy(src));
                    }
                    None => {
                        assert!(!done);
                        assert_eq!(&bytes[..], *src);
                    }
                }
            }
        }
    }

    #[test]
    fn the_mark_round_trips_and_has_no_time() {
        let m = mark();
        assert_eq!(Mark::parse(&m.line()), Some(m.clone()));
        assert_eq!(m, mark(), "identical inputs, identical mark");
        assert_eq!(m.version, env!("CARGO_PKG_VERSION"));
        assert_eq!(
            m.calibration_sha256,
            "44136fa355b3678a1146ad16f7e8649e94fb4fc21fe77e8310c060f61caaff8a"
        );
        let odd = Mark::new(b"", "a\"b\nc.mod", b"");
        assert_eq!(odd.original, "a?b?c.mod");
        assert_eq!(Mark::parse(&odd.line()), Some(odd));
        assert_eq!(Mark::parse("! rapidfix is great"), None);
    }

    #[test]
    fn a_mark_is_found_anywhere_after_lines_that_only_look_like_one() {
        let m = mark();
        let other = Mark::new(b"[]", "other.mod", b"");
        let broken = m.line().replace(&m.original_sha256[..8], "zzzzzzzz");
        for (ending, last) in [("\r\n", "\r\n"), ("\n", ""), ("\n", "\r")] {
            // A decoy with the mark's words but a broken hash, then the real mark as the last
            // line (with and without its line ending), then another mark.
            let src = format!(
                "MODULE m{ending}  ! {broken}{ending}  ! {MIDDLE}{MIDDLE}{ending}ENDMODULE{ending}  {}{last}",
                m.line()
            );
            assert_eq!(find(src.as_bytes()), Some(m.clone()), "{src:?}");
            let two = format!("{src}{ending}{}{ending}", other.line());
            assert_eq!(find(two.as_bytes()), Some(m.clone()), "the first one");
        }
        assert_eq!(find(MIDDLE.as_bytes()), None);
        assert_eq!(find(b""), None);
    }
}
