//! Peak heap use of the MAT reader on hostile files, measured by a counting allocator.
//!
//! This is its own test binary with one test, so that nothing else allocates while it measures.

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use ycb_data::Error;
use ycb_data::mat::{parse_arrays, parse_meta};

mod mat_bomb;

/// The system allocator, counting the bytes held now and the most held since the last reset.
struct Counting;

static HELD: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

// SAFETY: every call is forwarded unchanged to the system allocator; only counters are added.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: the caller's guarantees for `layout` are passed on.
        let ptr = unsafe { System.alloc(layout) };
        if !ptr.is_null() {
            let held = HELD.fetch_add(layout.size(), Ordering::SeqCst) + layout.size();
            PEAK.fetch_max(held, Ordering::SeqCst);
        }
        ptr
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` was allocated by `alloc` above with this `layout`.
        unsafe { System.dealloc(ptr, layout) };
        HELD.fetch_sub(layout.size(), Ordering::SeqCst);
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// The most bytes held beyond those held before `f` ran, while it ran.
fn peak_extra_bytes<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let before = HELD.load(Ordering::SeqCst);
    PEAK.store(before, Ordering::SeqCst);
    let result = f();
    (result, PEAK.load(Ordering::SeqCst) - before)
}

/// A compressed variable's tag claims its length; the reader used to reserve that claim before
/// decompressing, so a file of a few hundred bytes claiming 60 MiB (within the meta limit) made
/// it allocate 60 MiB. Now the buffer grows only with the data that arrives, and a claim beyond
/// the limit, or a bomb that inflates beyond it, is refused before anything large is allocated.
#[test]
fn hostile_compressed_variables_cost_no_more_memory_than_their_data() {
    const MIB: usize = 1 << 20;
    let path = Path::new("hostile-meta.mat");

    let mut claim = mat_bomb::header();
    claim.extend(mat_bomb::compressed_claiming("poses", 60 << 20));
    assert!(claim.len() < 400, "the file is {} bytes", claim.len());
    for parse in [
        |b: &[u8], p: &Path| parse_meta(b, p).map(drop),
        |b: &[u8], p: &Path| parse_arrays(b, p).map(drop),
    ] {
        let (result, peak) = peak_extra_bytes(|| parse(&claim, path));
        let err = result.expect_err("a claim the stream does not hold");
        assert!(
            matches!(&err, Error::MatCorrupt { reason, .. } if reason.contains("truncated")),
            "{err}"
        );
        assert!(peak < MIB, "a 60 MiB claim over no data held {peak} bytes");
    }

    let mut bomb = mat_bomb::header();
    bomb.extend(mat_bomb::compressed_zeros("poses", 17_000_000));
    let (result, peak) = peak_extra_bytes(|| parse_meta(&bomb, path));
    let err = result.expect_err("a zip bomb");
    assert!(matches!(err, Error::InflatedTooLarge { .. }), "{err}");
    assert!(peak < MIB, "a bomb of 68 MB held {peak} bytes");
}
