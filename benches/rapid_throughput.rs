//! Parse + rewrite throughput of the RAPID layer (plain timing, no criterion).
//!
//! Inputs: the largest corpus file (if shared/ is found) and a generated
//! module with 100,000 named robtargets used by MoveL. For each: best of N
//! runs of `parse` (lex, parse, extract) and of `set_pose_edits` for every
//! target (collected as `compensate` collects them: `rapid::collect_edits`, the path of
//! `compensation::program::compensate_program_on`, on the rayon pool's threads when it has
//! more than one, `RAYON_NUM_THREADS=1` for one) + `rewrite_lists`, in MB/s (median
//! of the runs), plus bytes allocated per input byte and the peak of live heap
//! bytes (a counting global allocator, over parse + edits + rewrite; also the
//! peak while parsing, the parsed program and the peak until the edits are made)
//! and the process peak RSS. The generated module is 50 MB (`RAPIDFIX_BENCH_MB`
//! sets another size).

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use rapidfix::rapid;

struct Counting;
/// Bytes requested from the allocator (a growing `realloc` counts its new size: the bytes it may
/// copy; a shrinking one counts nothing).
static ALLOCATED: AtomicUsize = AtomicUsize::new(0);
/// Allocation calls (alloc + realloc).
static CALLS: AtomicUsize = AtomicUsize::new(0);
/// Bytes live now, and the most live at once since the last reset.
static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

fn grow_live(n: usize) {
    let now = LIVE.fetch_add(n, Ordering::Relaxed) + n;
    PEAK.fetch_max(now, Ordering::Relaxed);
}

// SAFETY: forwards to the system allocator unchanged, only counting bytes.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATED.fetch_add(layout.size(), Ordering::Relaxed);
        CALLS.fetch_add(1, Ordering::Relaxed);
        grow_live(layout.size());
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        CALLS.fetch_add(1, Ordering::Relaxed);
        if new_size <= layout.size() {
            // Shrinking (`shrink_to_fit`): glibc splits the block in place (or `mremap`s a
            // mapped one), so the old and the new size are never live together.
            LIVE.fetch_sub(layout.size() - new_size, Ordering::Relaxed);
        } else {
            ALLOCATED.fetch_add(new_size, Ordering::Relaxed);
            grow_live(new_size);
            LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn generated(n: usize) -> Vec<u8> {
    let mut s = String::from("MODULE Big\r\n");
    for i in 0..n {
        s.push_str(&format!(
            "  CONST robtarget p{i} := [[{:.3},{:.3},{:.3}],[0.70710678,0,0.70710678,0],[0,-1,0,1],[9E9,9E9,9E9,9E9,9E9,9E9]];\r\n",
            i as f64 * 0.25, -(i as f64) * 0.5, 300.0 + (i % 100) as f64
        ));
    }
    s.push_str("  PROC main()\r\n");
    for i in 0..n {
        s.push_str(&format!(
            "    MoveL p{i}, v1000, z10, tool0\\WObj:=wobj0;\r\n"
        ));
    }
    s.push_str("  ENDPROC\r\nENDMODULE\r\n");
    s.into_bytes()
}

fn peak_rss_kb() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

fn bench(name: &str, bytes: &[u8], runs: usize) {
    let mb = bytes.len() as f64 / 1e6;
    let mut times = Vec::new();
    let mut alloc_per_byte = 0.0;
    let mut calls_per_kb = 0.0;
    let mut peak_per_byte = 0.0;
    let mut parse_peak_per_byte = 0.0;
    let mut model_per_byte = 0.0;
    let mut edits_peak_per_byte = 0.0;
    let mut targets = 0;
    for _ in 0..runs {
        let input = bytes.to_vec();
        let (before, calls) = (
            ALLOCATED.load(Ordering::Relaxed),
            CALLS.load(Ordering::Relaxed),
        );
        let base = LIVE.load(Ordering::Relaxed);
        PEAK.store(base, Ordering::Relaxed);
        let t0 = Instant::now();
        let (program, _) = rapid::parse_lenient(name, input);
        let parse = t0.elapsed().as_secs_f64();
        parse_peak_per_byte =
            (PEAK.load(Ordering::Relaxed) - base + bytes.len()) as f64 / bytes.len() as f64;
        model_per_byte =
            (LIVE.load(Ordering::Relaxed) - base + bytes.len()) as f64 / bytes.len() as f64;
        targets = program.robtargets().len();
        let t1 = Instant::now();
        // As `compensation::program::compensate_program` collects them: each target's edits
        // pushed into the list of its run of targets (`rapid::collect_edits`), on the pool's
        // threads when it has more than one (RAYON_NUM_THREADS=1: in turn on this thread).
        let mut slots = vec![(); targets];
        let on_threads = rayon::current_num_threads() > 1;
        let edits =
            rapid::collect_edits(program.robtargets(), &mut slots, on_threads, |t, _, out| {
                let tr = t.trans_values().map(|v| v + 0.001);
                let _ = program.set_pose_edits_into(t, tr, [0.5, 0.5, 0.5, 0.5], None, out);
            });
        edits_peak_per_byte =
            (PEAK.load(Ordering::Relaxed) - base + bytes.len()) as f64 / bytes.len() as f64;
        let out = program.rewrite_lists(&edits).expect("rewrite");
        let rewrite = t1.elapsed().as_secs_f64();
        // Everything from the parser's copy of the input to the rewritten bytes.
        alloc_per_byte = (ALLOCATED.load(Ordering::Relaxed) - before) as f64 / bytes.len() as f64;
        calls_per_kb =
            (CALLS.load(Ordering::Relaxed) - calls) as f64 / (bytes.len() as f64 / 1024.0);
        peak_per_byte =
            (PEAK.load(Ordering::Relaxed) - base + bytes.len()) as f64 / bytes.len() as f64;
        assert!(out.len() >= bytes.len() / 2);
        drop((program, edits, out));
        times.push((parse, rewrite));
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let parse = median(times.iter().map(|t| t.0).collect());
    let rewrite = median(times.iter().map(|t| t.1).collect());
    let best = times
        .iter()
        .map(|t| t.0 + t.1)
        .fold(f64::INFINITY, f64::min);
    println!(
        "{name}: {mb:.2} MB, {targets} robtargets, {} thread(s) | median of {runs}: parse {:.1} ms = {:.0} MB/s | edits+rewrite {:.1} ms = {:.0} MB/s | parse+rewrite {:.0} MB/s (best {:.0} MB/s) | allocated {:.2} B per input byte ({:.1} allocations per KiB) | peak heap {:.2}× the input (its copy included; {:.2}× while parsing, the parsed program {:.2}×, {:.2}× until the edits are made)",
        rayon::current_num_threads(),
        parse * 1e3,
        mb / parse,
        rewrite * 1e3,
        mb / rewrite,
        mb / (parse + rewrite),
        mb / best,
        alloc_per_byte,
        calls_per_kb,
        peak_per_byte,
        parse_peak_per_byte,
        model_per_byte,
        edits_peak_per_byte
    );
}

fn main() {
    let shared = std::env::var_os("RAPIDFIX_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared"));
    let largest = std::fs::read_dir(shared.join("rapid_corpus"))
        .ok()
        .and_then(|dir| {
            dir.filter_map(Result::ok)
                .filter(|e| {
                    !e.file_name().to_string_lossy().ends_with(".tsv")
                        && !e.file_name().to_string_lossy().ends_with(".md")
                })
                .max_by_key(|e| e.metadata().map(|m| m.len()).unwrap_or(0))
                .map(|e| e.path())
        });
    match largest.and_then(|p| std::fs::read(&p).ok().map(|b| (p, b))) {
        Some((path, bytes)) => {
            let name = path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            bench(&name, &bytes, 10);
        }
        None => println!("skipping corpus file: shared/ not found"),
    }
    // The 50 MB module: about 282,000 named targets (177 bytes each with its move).
    let mb: f64 = std::env::var("RAPIDFIX_BENCH_MB")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(50.0);
    let n = (mb * 1e6 / 177.0) as usize;
    let big = generated(n);
    bench(&format!("generated {n} targets"), &big, 5);
    if let Some(kb) = peak_rss_kb() {
        println!(
            "peak RSS of the whole benchmark process: {:.1} MB",
            kb as f64 / 1024.0
        );
    }
}
