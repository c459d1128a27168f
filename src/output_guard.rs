//! The one output check of every command, run before the work: nothing a command writes
//! (`-o`, `--module`, `--report`, the `.bak` of `--in-place`) may be one of its inputs, two
//! outputs may not be one file, and an existing file of another kind is never replaced.
//!
//! Rules, checked by [`OutputGuard::check`] in this order for every output:
//!
//! 1. **Not an input.** An output is compared with every input by canonical path (symbolic
//!    links and `..` resolved) and by device + inode (hard links). Only an `--in-place`
//!    output ([`OutputGuard::in_place`]) may be the one input it replaces.
//! 2. **Not two outputs.** No two outputs are the same file (same comparison).
//! 3. **Same kind only.** An existing output is recognised by its content, not its name
//!    ([`Kind::of_path`]): a RAPID module (`MODULE … ENDMODULE`), a measurement CSV (a `q1`…`q6`
//!    header or rows of numbers), a rapidfix calibration or model JSON (`"format"`), a report
//!    directory (`manifest.json` of format `rapidfix-report`). A file of another kind, or one
//!    rapidfix does not recognise, is refused whatever the flags. A file of the same kind is
//!    replaced only with `--force`. An empty file (or empty directory for a report) holds
//!    nothing to lose and is replaced.
//! 4. **Writable.** The directory exists and accepts a new file.
//!
//! Before that, temporary files (`.NAME.rapidfix-tmp-PID`, and the `-old-` / `-check-`
//! siblings of report directories) that a killed run of the same output left behind are
//! removed when process PID no longer exists (checked in `/proc`; where there is no `/proc`
//! nothing is removed).

use std::path::{Path, PathBuf};

/// What a file holds, recognised by its content.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A RAPID module (`MODULE name … ENDMODULE`).
    Rapid,
    /// A measurement or poses CSV (SPEC §9).
    Measurements,
    /// A rapidfix calibration JSON (`"format": "rapidfix-calibration"`).
    Calibration,
    /// A rapidfix model JSON (`"format": "rapidfix-model"`).
    Model,
    /// A rapidfix report directory (`manifest.json` of format `rapidfix-report`).
    Report,
    /// An empty file or directory: nothing to lose.
    Empty,
    /// A directory that is not a rapidfix report.
    OtherDirectory,
    /// A file rapidfix does not recognise.
    Unknown,
    /// Not a regular file or directory: a device (`/dev/null`), a FIFO, a socket.
    Special,
}

impl Kind {
    /// The kind, as a phrase for messages.
    pub fn describe(self) -> &'static str {
        match self {
            Kind::Rapid => "a RAPID module",
            Kind::Measurements => "a measurement CSV",
            Kind::Calibration => "a rapidfix calibration",
            Kind::Model => "a rapidfix model file",
            Kind::Report => "a rapidfix report directory",
            Kind::Empty => "empty",
            Kind::OtherDirectory => "a directory that is not a rapidfix report",
            Kind::Unknown => "a file rapidfix does not recognise",
            Kind::Special => "a device, FIFO or socket, not a regular file",
        }
    }

    /// The kind of what is at `path`; `None` when nothing is there.
    pub fn of_path(path: &Path) -> std::io::Result<Option<Kind>> {
        let meta = match std::fs::metadata(path) {
            Ok(m) => m,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(e),
        };
        if meta.is_dir() {
            let mut entries = std::fs::read_dir(path)?;
            if entries.next().is_none() {
                return Ok(Some(Kind::Empty));
            }
            let only_report_json = std::fs::read_dir(path)?
                .filter_map(|e| e.ok())
                .map(|e| e.file_name())
                .eq([std::ffi::OsString::from("report.json")]);
            let manifest = std::fs::read(path.join("manifest.json")).unwrap_or_default();
            let is_report = json_format(&manifest) == Some(crate::report::html::REPORT_FORMAT);
            return Ok(Some(if is_report || only_report_json {
                Kind::Report
            } else {
                Kind::OtherDirectory
            }));
        }
        if !meta.is_file() {
            return Ok(Some(Kind::Special));
        }
        if meta.len() == 0 {
            return Ok(Some(Kind::Empty));
        }
        // A RAPID module (what `compensate --force` replaces) is recognised streaming through
        // a small buffer; anything else from the bytes at once.
        if let Some(kind) = streamed_kind(path, meta.len(), HEAD, TAIL, CHUNK)? {
            return Ok(Some(kind));
        }
        Ok(Some(Kind::of_bytes(&head_and_tail(
            path,
            meta.len(),
            HEAD,
            TAIL,
        )?)))
    }

    /// The kind of a file's content.
    pub fn of_bytes(bytes: &[u8]) -> Kind {
        if bytes.is_empty() {
            return Kind::Empty;
        }
        match json_format(bytes) {
            Some(crate::model_file::CALIBRATION_FORMAT) => return Kind::Calibration,
            Some(crate::model_file::MODEL_FORMAT) => return Kind::Model,
            _ => {}
        }
        if bytes.contains(&0) {
            return Kind::Unknown;
        }
        // A module is recognised as `streamed_kind` recognises it, from the bytes at once.
        let mut scan = RapidScan::default();
        scan.feed(bytes);
        if scan.finish() == Some(Kind::Rapid) {
            return Kind::Rapid;
        }
        let text = String::from_utf8_lossy(bytes);
        if is_measurement_csv(&text) {
            Kind::Measurements
        } else {
            Kind::Unknown
        }
    }
}

/// Bytes read from the start of a large file to recognise it (see [`head_and_tail`]).
const HEAD: u64 = 16 << 20;
/// … and from its end, where a module's `ENDMODULE` is.
const TAIL: u64 = 1 << 20;
/// Buffer size of [`streamed_kind`].
const CHUNK: usize = 1 << 20;

/// Bytes read to recognise a file: all of it up to `head + tail` bytes (16 + 1 MiB), else its
/// first `head` bytes, a line break and its last `tail` bytes, so that recognising a huge file
/// stays cheap.
fn head_and_tail(path: &Path, len: u64, head: u64, tail: u64) -> std::io::Result<Vec<u8>> {
    use std::io::{Read, Seek, SeekFrom};
    let mut f = std::fs::File::open(path)?;
    if len <= head + tail {
        let mut v = Vec::with_capacity(len as usize);
        f.read_to_end(&mut v)?;
        return Ok(v);
    }
    let mut v = vec![0; head as usize];
    f.read_exact(&mut v)?;
    v.push(b'\n');
    f.seek(SeekFrom::End(-(tail as i64)))?;
    f.read_to_end(&mut v)?;
    Ok(v)
}

/// What [`Kind::of_bytes`] says of [`head_and_tail`]'s bytes when that is a RAPID module (or,
/// met on the way, a file with a zero byte, which is [`Kind::Unknown`]), found by passing the
/// same bytes through a `chunk`-byte buffer line by line: recognising the 15 MB module a
/// `compensate --force` replaces no longer reads it into memory and decodes it whole.
/// `None`: not decided (a JSON object, a CSV, no module lines): the caller reads the bytes.
fn streamed_kind(
    path: &Path,
    len: u64,
    head: u64,
    tail: u64,
    chunk: usize,
) -> std::io::Result<Option<Kind>> {
    use std::io::{Read, Seek, SeekFrom};
    let mut f = std::fs::File::open(path)?;
    let mut scan = RapidScan::default();
    let mut buf = vec![0u8; chunk.max(1)];
    // Reads up to `limit` bytes (to the end with `None`) through `buf` into `scan`; false when
    // the scan is decided against RAPID (stop reading).
    let mut pass = |f: &mut std::fs::File, limit: Option<u64>, scan: &mut RapidScan| {
        let mut left = limit.unwrap_or(u64::MAX);
        while left > 0 {
            let want = buf.len().min(usize::try_from(left).unwrap_or(usize::MAX));
            let n = match f.read(&mut buf[..want]) {
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(e),
            };
            if n == 0 {
                if limit.is_some() {
                    // `read_exact` of the head fails the same way.
                    return Err(std::io::ErrorKind::UnexpectedEof.into());
                }
                break;
            }
            left -= n as u64;
            if !scan.feed(&buf[..n]) {
                return Ok(false);
            }
        }
        Ok(true)
    };
    let whole = len <= head + tail;
    let go_on = pass(&mut f, (!whole).then_some(head), &mut scan)?;
    if go_on && !whole {
        scan.feed(b"\n");
        f.seek(SeekFrom::End(-(tail as i64)))?;
        pass(&mut f, None, &mut scan)?;
    }
    Ok(scan.finish())
}

/// The state of [`streamed_kind`] (and of [`Kind::of_bytes`] for a module): the lines seen so
/// far. A module is a line whose code starts with the word `MODULE`, and after it one that
/// starts with `ENDMODULE` (any case; see [`leading_word`]).
#[derive(Default)]
struct RapidScan {
    /// The first byte that is not ASCII white space has been seen (a `{` is JSON: undecided).
    started: bool,
    json: bool,
    /// A `MODULE` line was seen; then an `ENDMODULE` line.
    module: bool,
    rapid: bool,
    zero: bool,
    /// The start of a line that continues in the next chunk.
    carry: Vec<u8>,
}

impl RapidScan {
    /// Takes the next bytes; false once the answer cannot be RAPID.
    fn feed(&mut self, bytes: &[u8]) -> bool {
        if !self.started
            && let Some(b) = bytes.iter().find(|b| !b.is_ascii_whitespace())
        {
            self.started = true;
            self.json = *b == b'{';
        }
        if self.json || memchr::memchr(0, bytes).is_some() {
            self.zero |= !self.json;
            return false;
        }
        if self.rapid {
            // Decided, but a zero byte further on still makes the file unknown.
            return true;
        }
        let mut start = 0;
        for end in memchr::memchr_iter(b'\n', bytes) {
            if self.carry.is_empty() {
                self.line(&bytes[start..end]);
            } else {
                let mut line = std::mem::take(&mut self.carry);
                line.extend_from_slice(&bytes[start..end]);
                self.line(&line);
            }
            start = end + 1;
            if self.rapid {
                return true;
            }
        }
        self.carry.extend_from_slice(&bytes[start..]);
        true
    }

    fn line(&mut self, line: &[u8]) {
        let word = leading_word(line);
        if word.eq_ignore_ascii_case("MODULE") {
            self.module = true;
        } else if self.module && word.eq_ignore_ascii_case("ENDMODULE") {
            self.rapid = true;
        }
    }

    /// The kind, when decided: RAPID, or unknown for a zero byte.
    fn finish(mut self) -> Option<Kind> {
        if self.json {
            return None;
        }
        if self.zero {
            return Some(Kind::Unknown);
        }
        if !self.rapid && !self.carry.is_empty() {
            let last = std::mem::take(&mut self.carry);
            self.line(&last);
        }
        self.rapid.then_some(Kind::Rapid)
    }
}

/// The word a line's code starts with, as [`line_word`] finds it in the lossily decoded text
/// (a line break never belongs to an invalid UTF-8 sequence, so lines decode on their own).
fn leading_word(line: &[u8]) -> std::borrow::Cow<'_, str> {
    // `char::is_whitespace` on ASCII.
    let at = line
        .iter()
        .position(|b| !matches!(b, b'\t' | b'\n' | 0x0b | 0x0c | b'\r' | b' '))
        .unwrap_or(line.len());
    let rest = &line[at..];
    if rest.first().is_some_and(|b| !b.is_ascii()) {
        // Unicode blanks (U+00A0 …) are trimmed too: the exact path.
        let text = String::from_utf8_lossy(line);
        return std::borrow::Cow::Owned(line_word(&text).to_string());
    }
    let end = rest
        .iter()
        .position(|b| !(b.is_ascii_alphanumeric() || *b == b'_'))
        .unwrap_or(rest.len());
    // ASCII letters, digits and `_`.
    std::borrow::Cow::Borrowed(std::str::from_utf8(&rest[..end]).unwrap_or(""))
}

/// The `"format"` of a JSON object, if the bytes are one.
fn json_format(bytes: &[u8]) -> Option<&'static str> {
    let first = bytes.iter().find(|b| !b.is_ascii_whitespace())?;
    if *first != b'{' {
        return None;
    }
    let v: serde_json::Value = serde_json::from_slice(bytes).ok()?;
    match v.get("format")?.as_str()? {
        crate::model_file::CALIBRATION_FORMAT => Some(crate::model_file::CALIBRATION_FORMAT),
        crate::model_file::MODEL_FORMAT => Some(crate::model_file::MODEL_FORMAT),
        crate::report::html::REPORT_FORMAT => Some(crate::report::html::REPORT_FORMAT),
        _ => None,
    }
}

/// The word a line's code (before any `!` comment) starts with after blanks: ASCII letters,
/// digits and `_` (a byte prefix of the code, not copied).
fn line_word(line: &str) -> &str {
    let code = line.split('!').next().unwrap_or("").trim_start();
    let end = code
        .bytes()
        .position(|b| !(b.is_ascii_alphanumeric() || b == b'_'))
        .unwrap_or(code.len());
    &code[..end]
}

/// A header naming q1 … q6, or a first row of at least 6 numbers, after `#` comments.
fn is_measurement_csv(text: &str) -> bool {
    let mut lines = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'));
    let Some(header) = lines.next() else {
        return false;
    };
    let cells = |l: &str| -> Vec<String> {
        l.split([',', ';', '\t'])
            .map(|c| c.trim().trim_matches('"').to_ascii_lowercase())
            .collect()
    };
    let h = cells(header);
    if (1..=6).all(|j| h.iter().any(|c| *c == format!("q{j}"))) {
        return true;
    }
    let numeric = |l: &str| cells(l).iter().filter(|c| c.parse::<f64>().is_ok()).count();
    h.len() >= 6 && lines.next().is_some_and(|row| numeric(row) >= 6)
}

/// Why an output is refused.
#[derive(Debug, thiserror::Error)]
pub enum GuardError {
    /// An output is one of the inputs.
    #[error(
        "{flag} {path}: this is the input {input_flag} {input}; rapidfix never overwrites its input: choose another {flag}"
    )]
    IsInput {
        /// The output's flag.
        flag: String,
        /// The output path.
        path: PathBuf,
        /// The input's flag (or argument name).
        input_flag: String,
        /// The input path as given.
        input: PathBuf,
    },
    /// Two outputs are one file.
    #[error("{flag} {path} and {other_flag} {other} are the same file; give two different paths")]
    TwoOutputs {
        /// The first output's flag.
        flag: String,
        /// The first output path.
        path: PathBuf,
        /// The second output's flag.
        other_flag: String,
        /// The second output path.
        other: PathBuf,
    },
    /// An existing output holds something else.
    #[error(
        "{flag} {path} exists and is {found}, not {wanted}; refusing to overwrite it (--force replaces only {wanted}): choose another {flag}"
    )]
    OtherKind {
        /// The output's flag.
        flag: String,
        /// The output path.
        path: PathBuf,
        /// What it holds.
        found: &'static str,
        /// What the command writes there.
        wanted: &'static str,
    },
    /// An existing output of the same kind, without `--force`.
    #[error(
        "{flag} {path} exists ({found}); pass --force to overwrite it, or choose another {flag}"
    )]
    Exists {
        /// The output's flag.
        flag: String,
        /// The output path.
        path: PathBuf,
        /// What it holds.
        found: &'static str,
    },
    /// The output cannot be written (directory missing, not writable …).
    #[error("cannot write {path} ({flag}): {reason}")]
    NotWritable {
        /// The output's flag.
        flag: String,
        /// The output path.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

impl GuardError {
    /// True for a bad combination of paths on the command line (exit code 2); false for the
    /// state of the file system (exit code 1).
    pub fn is_usage(&self) -> bool {
        matches!(
            self,
            GuardError::IsInput { .. } | GuardError::TwoOutputs { .. }
        )
    }
}

/// The identity of a path: canonical path and, when it exists, device + inode.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Identity {
    canonical: Option<PathBuf>,
    inode: Option<(u64, u64)>,
}

impl Identity {
    fn of(path: &Path) -> Identity {
        let canonical = std::fs::canonicalize(path).ok().or_else(|| {
            // Not there yet: the canonical parent + the name.
            let name = path.file_name()?;
            let parent = match path.parent() {
                Some(p) if !p.as_os_str().is_empty() => p,
                _ => Path::new("."),
            };
            Some(std::fs::canonicalize(parent).ok()?.join(name))
        });
        Identity {
            canonical,
            inode: inode(path),
        }
    }

    fn same(&self, other: &Identity) -> bool {
        (self.canonical.is_some() && self.canonical == other.canonical)
            || (self.inode.is_some() && self.inode == other.inode)
    }
}

#[cfg(unix)]
fn inode(path: &Path) -> Option<(u64, u64)> {
    use std::os::unix::fs::MetadataExt;
    std::fs::metadata(path).ok().map(|m| (m.dev(), m.ino()))
}

#[cfg(not(unix))]
fn inode(_path: &Path) -> Option<(u64, u64)> {
    None
}

#[derive(Debug, Clone)]
struct Output {
    flag: String,
    path: PathBuf,
    kind: Kind,
    replaces: Option<PathBuf>,
}

/// The inputs and outputs of one command, checked together by [`OutputGuard::check`].
#[derive(Debug, Clone, Default)]
pub struct OutputGuard {
    inputs: Vec<(String, PathBuf)>,
    outputs: Vec<Output>,
    force: bool,
}

/// What [`OutputGuard::check`] did besides checking.
#[derive(Debug, Clone, Default)]
pub struct Checked {
    /// Temporary files or directories of dead processes that were removed.
    pub removed_stale: Vec<PathBuf>,
}

impl OutputGuard {
    /// A guard; `force` lets an existing output of the same kind be replaced.
    pub fn new(force: bool) -> OutputGuard {
        OutputGuard {
            force,
            ..Default::default()
        }
    }

    /// Declares an input file (`flag` names it in messages).
    pub fn input(&mut self, flag: &str, path: impl AsRef<Path>) -> &mut OutputGuard {
        self.inputs
            .push((flag.to_string(), path.as_ref().to_path_buf()));
        self
    }

    /// Declares an output that will hold `kind`.
    pub fn output(&mut self, flag: &str, path: impl AsRef<Path>, kind: Kind) -> &mut OutputGuard {
        self.outputs.push(Output {
            flag: flag.to_string(),
            path: path.as_ref().to_path_buf(),
            kind,
            replaces: None,
        });
        self
    }

    /// Declares an output that replaces the input at the same path (`--in-place`): it may be
    /// that input, and must hold `kind` already; `--force` is not needed.
    pub fn in_place(&mut self, flag: &str, path: impl AsRef<Path>, kind: Kind) -> &mut OutputGuard {
        let path = path.as_ref().to_path_buf();
        self.outputs.push(Output {
            flag: flag.to_string(),
            path: path.clone(),
            kind,
            replaces: Some(path),
        });
        self
    }

    /// Runs every check (see the module documentation); removes stale temporary files of the
    /// outputs first. Leaves nothing else behind.
    pub fn check(&self) -> Result<Checked, GuardError> {
        let mut checked = Checked::default();
        let inputs: Vec<(&str, &Path, Identity)> = self
            .inputs
            .iter()
            .map(|(f, p)| (f.as_str(), p.as_path(), Identity::of(p)))
            .collect();
        let outputs: Vec<(&Output, Identity)> = self
            .outputs
            .iter()
            .map(|o| (o, Identity::of(&o.path)))
            .collect();
        for (o, id) in &outputs {
            let replaced = o.replaces.as_deref().map(Identity::of);
            for (flag, path, input) in &inputs {
                if id.same(input) && !replaced.as_ref().is_some_and(|r| r.same(input)) {
                    return Err(GuardError::IsInput {
                        flag: o.flag.clone(),
                        path: o.path.clone(),
                        input_flag: flag.to_string(),
                        input: path.to_path_buf(),
                    });
                }
            }
        }
        for (i, (a, ia)) in outputs.iter().enumerate() {
            for (b, ib) in &outputs[i + 1..] {
                if ia.same(ib) || a.path == b.path {
                    return Err(GuardError::TwoOutputs {
                        flag: a.flag.clone(),
                        path: a.path.clone(),
                        other_flag: b.flag.clone(),
                        other: b.path.clone(),
                    });
                }
            }
        }
        for (o, _) in &outputs {
            let not_writable = |reason: String| GuardError::NotWritable {
                flag: o.flag.clone(),
                path: o.path.clone(),
                reason,
            };
            let named = o.path.file_name().is_some_and(|n| n != "." && n != "..");
            if !named {
                return Err(not_writable("give a file name".into()));
            }
            checked
                .removed_stale
                .extend(remove_stale_temporaries(&o.path));
            let found = Kind::of_path(&o.path).map_err(|e| not_writable(e.to_string()))?;
            match found {
                None | Some(Kind::Empty) => {}
                Some(k) if k == o.kind => {
                    if !self.force && o.replaces.is_none() {
                        return Err(GuardError::Exists {
                            flag: o.flag.clone(),
                            path: o.path.clone(),
                            found: k.describe(),
                        });
                    }
                }
                Some(k) => {
                    return Err(GuardError::OtherKind {
                        flag: o.flag.clone(),
                        path: o.path.clone(),
                        found: k.describe(),
                        wanted: o.kind.describe(),
                    });
                }
            }
            if o.kind == Kind::Report {
                crate::report::html::check_destination(&o.path)
                    .map_err(|e| not_writable(e.to_string()))?;
            } else {
                if o.path.is_dir() {
                    return Err(not_writable("it is a directory; give a file name".into()));
                }
                crate::fsutil::check_writable(&o.path).map_err(|e| not_writable(e.to_string()))?;
            }
        }
        Ok(checked)
    }
}

/// Whether process `pid` exists; `None` when this system cannot tell (no `/proc`).
fn process_alive(pid: u32) -> Option<bool> {
    if !Path::new("/proc/self").exists() {
        return None;
    }
    Some(Path::new("/proc").join(pid.to_string()).exists())
}

/// Removes `.NAME.rapidfix-{tmp,old,check}-PID` next to `dest` whose process PID is gone;
/// returns what was removed.
pub fn remove_stale_temporaries(dest: &Path) -> Vec<PathBuf> {
    let Some(name) = dest.file_name().map(|n| n.to_string_lossy().into_owned()) else {
        return Vec::new();
    };
    let dir = match dest.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Vec::new();
    };
    let prefix = format!(".{name}.rapidfix-");
    let mut removed = Vec::new();
    for e in entries.filter_map(|e| e.ok()) {
        let file = e.file_name().to_string_lossy().into_owned();
        let Some(rest) = file.strip_prefix(&prefix) else {
            continue;
        };
        let Some((tag, pid)) = rest.split_once('-') else {
            continue;
        };
        let Ok(pid) = pid.parse::<u32>() else {
            continue;
        };
        if !["tmp", "old", "check"].contains(&tag)
            || pid == std::process::id()
            || process_alive(pid) != Some(false)
        {
            continue;
        }
        let p = e.path();
        let gone = match e.file_type() {
            Ok(t) if t.is_dir() => std::fs::remove_dir_all(&p),
            _ => std::fs::remove_file(&p),
        };
        if gone.is_ok() {
            removed.push(p);
        }
    }
    removed
}

#[cfg(test)]
mod tests {
    use super::*;

    const MODULE: &[u8] = b"MODULE m\n  CONST num x := 1;\nENDMODULE\n";

    #[test]
    fn kinds_are_recognised_by_content() {
        assert_eq!(Kind::of_bytes(MODULE), Kind::Rapid);
        assert_eq!(
            Kind::of_bytes(b"%%%\n VERSION:1\n%%%\nmodule Foo(SYSMODULE)\nendmodule\n"),
            Kind::Rapid
        );
        assert_eq!(
            Kind::of_bytes(b"! MODULE x\n! ENDMODULE\n"),
            Kind::Unknown,
            "comments are not a module"
        );
        assert_eq!(
            Kind::of_bytes(b"# c\nid,q1,q2,q3,q4,q5,q6,x,y,z\n1,0,0,0,0,0,0,1,2,3\n"),
            Kind::Measurements
        );
        assert_eq!(
            Kind::of_bytes(b"J1;J2;J3;J4;J5;J6;X;Y;Z\n1;2;3;4;5;6;7;8;9\n"),
            Kind::Measurements
        );
        assert_eq!(
            Kind::of_bytes(br#"{"format": "rapidfix-calibration", "version": 2}"#),
            Kind::Calibration
        );
        assert_eq!(
            Kind::of_bytes(br#"{"format": "rapidfix-model"}"#),
            Kind::Model
        );
        assert_eq!(Kind::of_bytes(br#"{"format": "other"}"#), Kind::Unknown);
        assert_eq!(Kind::of_bytes(b"notes\n"), Kind::Unknown);
        assert_eq!(Kind::of_bytes(b"\x00\x01MODULE"), Kind::Unknown);
    }

    #[test]
    fn an_output_that_is_an_input_or_another_output_is_refused() {
        let d = tempfile::tempdir().unwrap();
        let input = d.path().join("p.mod");
        std::fs::write(&input, MODULE).unwrap();
        let link = d.path().join("hard.mod");
        std::fs::hard_link(&input, &link).unwrap();
        let e = OutputGuard::new(true)
            .input("PROGRAM", &input)
            .output("-o", &link, Kind::Rapid)
            .check()
            .unwrap_err();
        assert!(matches!(e, GuardError::IsInput { .. }), "{e}");
        assert!(e.is_usage());
        let dotted = d.path().join(".").join("p.mod");
        let e = OutputGuard::new(true)
            .input("PROGRAM", &input)
            .output("-o", &dotted, Kind::Rapid)
            .check()
            .unwrap_err();
        assert!(matches!(e, GuardError::IsInput { .. }), "{e}");
        let out = d.path().join("new.mod");
        let e = OutputGuard::new(false)
            .output("-o", &out, Kind::Rapid)
            .output("--report", d.path().join(".").join("new.mod"), Kind::Report)
            .check()
            .unwrap_err();
        assert!(matches!(e, GuardError::TwoOutputs { .. }), "{e}");
        assert!(!out.exists(), "the check writes nothing");
        // --in-place may be its own input.
        OutputGuard::new(false)
            .input("PROGRAM", &input)
            .in_place("--in-place", &input, Kind::Rapid)
            .check()
            .unwrap();
    }

    #[test]
    fn other_kinds_are_never_replaced_and_same_kind_only_with_force() {
        let d = tempfile::tempdir().unwrap();
        let m = d.path().join("meas.csv");
        std::fs::write(&m, b"id,q1,q2,q3,q4,q5,q6,x,y,z\n").unwrap();
        for force in [false, true] {
            let e = OutputGuard::new(force)
                .output("-o", &m, Kind::Rapid)
                .check()
                .unwrap_err();
            assert!(matches!(e, GuardError::OtherKind { .. }), "{e}");
            assert!(e.to_string().contains("a measurement CSV"), "{e}");
        }
        let e = OutputGuard::new(false)
            .output("-o", &m, Kind::Measurements)
            .check()
            .unwrap_err();
        assert!(matches!(e, GuardError::Exists { .. }), "{e}");
        OutputGuard::new(true)
            .output("-o", &m, Kind::Measurements)
            .check()
            .unwrap();
        let e = OutputGuard::new(true)
            .output("-o", "/dev/null", Kind::Rapid)
            .check()
            .unwrap_err();
        assert!(e.to_string().contains("not a regular file"), "{e}");
        for bad in ["", "/", "..", "x/.."] {
            let e = OutputGuard::new(true)
                .output("-o", bad, Kind::Rapid)
                .check()
                .unwrap_err();
            assert!(e.to_string().contains("give a file name"), "{bad:?}: {e}");
        }
        let empty = d.path().join("empty.mod");
        std::fs::write(&empty, b"").unwrap();
        OutputGuard::new(false)
            .output("-o", &empty, Kind::Rapid)
            .check()
            .unwrap();
    }

    #[test]
    fn stale_temporaries_of_dead_processes_are_removed() {
        if process_alive(1).is_none() {
            return; // no /proc: nothing is removed (see remove_stale_temporaries)
        }
        let d = tempfile::tempdir().unwrap();
        let dest = d.path().join("o.mod");
        // A PID above the kernel's maximum (4194304) never exists.
        let dead = d.path().join(".o.mod.rapidfix-tmp-4999999");
        // The test runner's parent process is alive (our own PID's name is used by the
        // writability check itself).
        let alive = d.path().join(format!(
            ".o.mod.rapidfix-tmp-{}",
            std::os::unix::process::parent_id()
        ));
        let dir = d.path().join(".o.mod.rapidfix-old-4999998");
        let other = d.path().join(".p.mod.rapidfix-tmp-4999999");
        std::fs::write(&dead, b"half").unwrap();
        std::fs::write(&alive, b"mine").unwrap();
        std::fs::create_dir(&dir).unwrap();
        std::fs::write(dir.join("index.html"), b"x").unwrap();
        std::fs::write(&other, b"not ours").unwrap();
        let c = OutputGuard::new(false)
            .output("-o", &dest, Kind::Rapid)
            .check()
            .unwrap();
        assert_eq!(c.removed_stale.len(), 2, "{:?}", c.removed_stale);
        assert!(!dead.exists() && !dir.exists());
        assert!(alive.exists() && other.exists());
    }

    /// The streamed recognition of a module gives what reading the bytes gives, for every mix
    /// of module lines, comments, Unicode blanks, invalid UTF-8, zero bytes, JSON and CSV
    /// lines, line endings, and buffer, head and tail sizes that cut lines anywhere; and it
    /// decides every RAPID module that does not start like a JSON object.
    #[test]
    fn streamed_recognition_equals_reading_the_bytes() {
        use rand::rngs::StdRng;
        use rand::{RngExt, SeedableRng};
        let pieces: &[&[u8]] = &[
            b"MODULE m",
            b"ENDMODULE",
            b"  module x(SYSMODULE)",
            b"\xc2\xa0MODULE y",
            b"\xe3\x80\x80endmodule",
            b"! MODULE",
            b"endmodule!c",
            b"MODULEX",
            b"\tENDMODULE\r",
            b"\r\n",
            b"\n",
            b"\n",
            b" ",
            b"\x0b",
            b"\x00",
            b"{",
            b"\xff\xfe",
            b"\xc2",
            b"x := 1;",
            b"q1,q2,q3,q4,q5,q6",
            b"1,2,3,4,5,6",
        ];
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("f");
        let mut rng = StdRng::seed_from_u64(5);
        let mut rapid = 0;
        for case in 0..3000 {
            let mut bytes = Vec::new();
            for _ in 0..rng.random_range(1..14) {
                bytes.extend_from_slice(pieces[rng.random_range(0..pieces.len())]);
                if rng.random_range(0..2) == 0 {
                    bytes.extend_from_slice(if rng.random_range(0..3) == 0 {
                        b"\r\n"
                    } else {
                        b"\n"
                    });
                }
            }
            std::fs::write(&p, &bytes).unwrap();
            let len = bytes.len() as u64;
            for (head, tail, chunk) in [(HEAD, TAIL, CHUNK), (8, 5, 3), (20, 9, 7), (3, 2, 1)] {
                let expect = Kind::of_bytes(&head_and_tail(&p, len, head, tail).unwrap());
                let got = streamed_kind(&p, len, head, tail, chunk).unwrap();
                let what = format!(
                    "case {case} {:?} head {head} tail {tail} chunk {chunk}",
                    String::from_utf8_lossy(&bytes)
                );
                if let Some(k) = got {
                    assert_eq!(k, expect, "{what}");
                }
                // (A file that starts like JSON is left to the whole-file path.)
                let json = bytes.iter().find(|b| !b.is_ascii_whitespace()) == Some(&b'{');
                if expect == Kind::Rapid && !json {
                    assert_eq!(got, Some(Kind::Rapid), "{what}");
                    rapid += 1;
                }
            }
        }
        assert!(rapid > 300, "{rapid} RAPID cases");
        assert_eq!(
            Kind::of_path(&p).unwrap(),
            Some(Kind::of_bytes(&std::fs::read(&p).unwrap()))
        );
    }
}
