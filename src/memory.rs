//! Large buffers backed by huge pages where the system offers them.
//!
//! A 50 MB module's model, the rewritten module and the source are tens of megabytes written
//! once, front to back. With the kernel's 4 KiB pages that is a page fault every 4 KiB: on
//! `rapidfix targets` of a 50 MB module a quarter of the time was the kernel's (0.14–0.18 s of
//! 0.47–0.72 s), and the name look-ups missed the TLB. On Linux, where transparent huge pages
//! are given on request (`/sys/kernel/mm/transparent_hugepage/enabled` reading `[madvise]`, as
//! on this project's machines, or `[always]`), [`advise_huge_pages`] asks for them for a
//! buffer; elsewhere it does nothing. The advice never changes a byte, only how the kernel
//! backs the pages; a buffer then holds whole 2 MiB pages, so its resident size may round up
//! by less than 2 MiB at each end.

/// The huge page size of x86-64 and aarch64 Linux: the advice covers the whole ones inside a
/// buffer only.
pub const HUGE_PAGE_BYTES: usize = 2 << 20;

/// Asks the kernel to back the whole 2 MiB pages inside `v`'s allocation (its capacity, used
/// or not) with huge pages. Call it right after reserving, before the buffer is written:
/// pages already touched stay as they are. Nothing happens for a buffer smaller than a huge
/// page, on a kernel without transparent huge pages, or off Linux.
pub fn advise_huge_pages<T>(v: &Vec<T>) {
    let bytes = v.capacity().saturating_mul(std::mem::size_of::<T>());
    advise_range(v.as_ptr() as usize, bytes);
}

#[cfg(target_os = "linux")]
fn advise_range(addr: usize, len: usize) {
    let start = addr.next_multiple_of(HUGE_PAGE_BYTES);
    let end = addr.saturating_add(len) / HUGE_PAGE_BYTES * HUGE_PAGE_BYTES;
    if end <= start {
        return;
    }
    // SAFETY: `start..end` is page-aligned and lies inside one live allocation of the caller
    // (a vector's buffer). MADV_HUGEPAGE only marks how the kernel should back those pages: it
    // maps, moves and frees nothing and leaves the contents as they are. Its result is not
    // needed: where it fails (a kernel without transparent huge pages) the pages stay small.
    unsafe {
        libc::madvise(start as *mut libc::c_void, end - start, libc::MADV_HUGEPAGE);
    }
}

#[cfg(not(target_os = "linux"))]
fn advise_range(_addr: usize, _len: usize) {}

#[cfg(test)]
mod tests {
    use super::*;

    /// AnonHugePages (KiB) of the mapping of this process that holds address `at`.
    fn anon_huge_kib_at(at: usize) -> Option<u64> {
        let smaps = std::fs::read_to_string("/proc/self/smaps").ok()?;
        let mut inside = false;
        for line in smaps.lines() {
            let first = line.split_whitespace().next().unwrap_or_default();
            if let Some((a, b)) = first.split_once('-')
                && let (Ok(a), Ok(b)) = (usize::from_str_radix(a, 16), usize::from_str_radix(b, 16))
            {
                inside = (a..b).contains(&at);
            } else if inside && let Some(kib) = line.strip_prefix("AnonHugePages:") {
                return kib.trim().trim_end_matches("kB").trim().parse().ok();
            }
        }
        None
    }

    #[test]
    fn an_advised_buffer_keeps_its_bytes_and_gets_huge_pages_where_the_kernel_gives_them() {
        let mut v: Vec<u64> = Vec::with_capacity(4 * HUGE_PAGE_BYTES / 8);
        advise_huge_pages(&v);
        v.extend((0..v.capacity() as u64).map(|k| k.wrapping_mul(0x9e37_79b9_7f4a_7c15)));
        assert!(
            v.iter()
                .enumerate()
                .all(|(k, &x)| x == (k as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15))
        );
        // Empty and zero-sized buffers: nothing to advise.
        advise_huge_pages(&Vec::<u8>::new());
        advise_huge_pages(&vec![(); 1 << 30]);
        let offered = std::fs::read_to_string("/sys/kernel/mm/transparent_hugepage/enabled")
            .is_ok_and(|s| s.contains("[madvise]") || s.contains("[always]"));
        if !offered {
            eprintln!("skipping the huge page count: this kernel gives none on request");
            return;
        }
        // At least one of the three or four whole huge pages inside the 8 MiB (the kernel
        // falls back to small pages when it finds no free 2 MiB block at once).
        let first = (v.as_ptr() as usize).next_multiple_of(HUGE_PAGE_BYTES);
        let kib = anon_huge_kib_at(first).expect("the buffer's mapping in /proc/self/smaps");
        assert!(
            kib >= 2048,
            "AnonHugePages of the buffer's mapping: {kib} KiB"
        );
    }
}
