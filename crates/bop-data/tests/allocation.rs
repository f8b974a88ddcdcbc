//! Peak heap use of the PLY, JSON and CSV readers on hostile and on large files, measured by
//! a counting allocator: nothing is allocated for a count the bytes cannot hold, and a real
//! file costs a small multiple of its size.
//!
//! This is its own test binary with one test, so that nothing else allocates while it measures.

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use bop_data::{parse_ply, parse_results_csv, parse_scene_gt};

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

fn binary_ply(vertices: u64, faces: u64, body: &[u8]) -> Vec<u8> {
    let mut bytes = format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex {vertices}\nproperty float x\n\
         property float y\nproperty float z\nelement face {faces}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    .into_bytes();
    bytes.extend_from_slice(body);
    bytes
}

#[test]
fn readers_allocate_only_what_the_bytes_justify() {
    let path = Path::new("hostile");

    // Counts far beyond the bytes: refused before anything is reserved for them.
    for (vertices, faces) in [
        (u64::from(u32::MAX), 0),
        (10, u64::from(u32::MAX)),
        (u64::MAX, 1),
    ] {
        let bytes = binary_ply(vertices, faces, &[0; 1024]);
        let (result, peak) = peak_extra_bytes(|| parse_ply(&bytes, path));
        assert!(result.is_err());
        assert!(
            peak < 16 << 10,
            "{vertices} vertices, {faces} faces: {peak} bytes held"
        );
    }
    let ascii = format!(
        "ply\nformat ascii 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nend_header\n{}",
        u32::MAX,
        "1 2 3\n".repeat(100)
    );
    let (result, peak) = peak_extra_bytes(|| parse_ply(ascii.as_bytes(), path));
    assert!(result.is_err());
    assert!(peak < 16 << 10, "ASCII: {peak} bytes held");

    // A real binary mesh of 1 MiB: 24 bytes held per 12-byte vertex, 12 per 13-byte face.
    let n = 40_000u32;
    let mut body = Vec::new();
    for k in 0..n {
        for c in [k as f32, 1.0, 2.0] {
            body.extend_from_slice(&c.to_le_bytes());
        }
    }
    for k in 0..n - 2 {
        body.push(3);
        for i in [k, k + 1, k + 2] {
            body.extend_from_slice(&i.to_le_bytes());
        }
    }
    let bytes = binary_ply(u64::from(n), u64::from(n - 2), &body);
    let (mesh, peak) = peak_extra_bytes(|| parse_ply(&bytes, path).unwrap());
    assert_eq!(
        (mesh.vertices_mm.len(), mesh.faces.len()),
        (n as usize, n as usize - 2)
    );
    assert!(
        peak <= 2 * bytes.len(),
        "binary mesh of {} bytes: {peak} held",
        bytes.len()
    );

    // An ASCII mesh of the shortest lines, `1 2 3`: the vertices (24 bytes each, 4 per byte
    // of text) and nothing else that grows with the file.
    let ascii = format!(
        "ply\nformat ascii 1.0\nelement vertex 50000\nproperty float x\nproperty float y\nproperty float z\nend_header\n{}",
        "1 2 3\n".repeat(50_000)
    );
    let (mesh, peak) = peak_extra_bytes(|| parse_ply(ascii.as_bytes(), path).unwrap());
    assert_eq!(mesh.vertices_mm.len(), 50_000);
    assert!(
        peak <= 24 * 50_000 + (16 << 10),
        "ASCII mesh of {} bytes: {peak} held",
        ascii.len()
    );

    // A scene_gt.json of 1,000 images of 8 instances (1.6 MB): each image is parsed into a
    // tree on its own, so what is held is mostly the poses (0.9 MB), less than the text; a
    // tree of the whole file was 6.7 times the text.
    let pose = r#"{"cam_R_m2c": [0.87547542, 0.47867615, -0.06858282, 0.3746311, -0.76110463, -0.52974822, -0.30574968, 0.43803819, -0.84552592], "cam_t_m2c": [161.68945982, -113.74032768, 1112.83112737], "obj_id": 1}"#;
    let image = format!("[{}]", [pose; 8].join(", "));
    let text = format!(
        "{{{}}}",
        (0..1000)
            .map(|k| format!("\"{k}\": {image}"))
            .collect::<Vec<_>>()
            .join(",\n")
    );
    let (gt, peak) = peak_extra_bytes(|| parse_scene_gt(text.as_bytes(), path).unwrap());
    assert_eq!(gt.len(), 1000);
    assert!(
        peak <= text.len(),
        "scene_gt of {} bytes: {peak} held",
        text.len()
    );

    // A result file of 10,000 rows (2.8 MB): per line of about 280 bytes, the row (136 bytes)
    // and its entry in the index of rows seen (the same), with the slack of growing both.
    let mut csv = String::from("scene_id,im_id,obj_id,score,R,t,time\n");
    for k in 0..10_000 {
        csv.push_str(&format!(
            "2,{},{},0.9998466968536377,0.6993810534477234 -0.6788662075996399 -0.22362226247787476 -0.32196521759033203 -0.01989848166704178 -0.9465423226356506 0.6381258368492126 0.733992338180542 -0.23248788714408875,340.72003173828125 89.8849105834961 1295.476318359375,37.42189549255371\n",
            k / 10,
            k % 10
        ));
    }
    let (rows, peak) = peak_extra_bytes(|| parse_results_csv(csv.as_bytes(), path).unwrap());
    assert_eq!(rows.len(), 10_000);
    assert!(
        peak <= 3 * csv.len(),
        "CSV of {} bytes: {peak} held",
        csv.len()
    );
}
