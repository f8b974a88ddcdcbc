//! Running the built binary, and the tiny datasets the tests share.

use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

/// Runs `convposecnn` with `args`.
pub(crate) fn run(args: &[&str]) -> Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_convposecnn"))
        .args(args)
        .output()
        .expect("the binary starts")
}

/// Runs `convposecnn` and fails the test with its stderr unless it succeeds; returns stdout.
pub(crate) fn run_ok(args: &[&str]) -> String {
    let out = run(args);
    assert!(
        out.status.success(),
        "convposecnn {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The path as a `&str` argument.
pub(crate) fn arg(p: &Path) -> &str {
    p.to_str().expect("temporary paths are UTF-8")
}

/// `eval --oracle --agg markley` on the keyframes of `data`, reporting into `out`.
pub(crate) fn oracle_eval_args<'a>(data: &'a Path, out: &'a Path) -> [&'a str; 8] {
    [
        "eval",
        "--data",
        arg(data),
        "--oracle",
        "--agg",
        "markley",
        "--out",
        arg(out),
    ]
}

/// `(step, loss)` of every training step in the run folder's `train.jsonl`.
pub(crate) fn train_losses(run: &Path) -> Vec<(u64, f64)> {
    std::fs::read_to_string(run.join("train.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|v| v["kind"] == "train")
        .map(|v| (v["step"].as_u64().unwrap(), v["loss"].as_f64().unwrap()))
        .collect()
}

fn synthesize(
    cell: &'static OnceLock<(tempfile::TempDir, PathBuf)>,
    frames: &str,
    width: &str,
    height: &str,
) -> &'static Path {
    let (_, root) = cell.get_or_init(|| {
        let dir = tempfile::tempdir().expect("a temporary folder");
        let root = dir.path().join("data");
        run_ok(&[
            "synth",
            "--out",
            arg(&root),
            "--frames",
            frames,
            "--width",
            width,
            "--height",
            height,
            "--objects-per-frame",
            "2..3",
            "--seed",
            "3",
        ]);
        (dir, root)
    });
    root
}

/// 16 frames at 160×128, for training and evaluation.
pub(crate) fn small_dataset() -> &'static Path {
    static DIR: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    synthesize(&DIR, "16", "160", "128")
}

/// 8 frames at YCB-Video's 640×480, for the oracle.
pub(crate) fn full_resolution_dataset() -> &'static Path {
    static DIR: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    synthesize(&DIR, "8", "640", "480")
}

/// Parses a JSON file.
pub(crate) fn json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Fails unless `convposecnn args` exits non-zero with exactly one line starting with `error:`, that
/// line naming every one of `needles`, and no panic; returns that line.
pub(crate) fn assert_clean_failure(args: &[&str], needles: &[&str]) -> String {
    let out = run(args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "convposecnn {args:?} succeeded");
    assert!(
        !stderr.contains("panicked"),
        "convposecnn {args:?} panicked: {stderr}"
    );
    let errors: Vec<&str> = stderr.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(errors.len(), 1, "convposecnn {args:?}: {stderr}");
    for needle in needles {
        assert!(
            errors[0].contains(needle),
            "convposecnn {args:?}: `{}` does not name `{needle}`",
            errors[0]
        );
    }
    errors[0].to_string()
}

/// Fails if `dir` holds a result file a later run could take for a finished one (`report.json`,
/// `poses.json`) or the temporary file of an interrupted write.
pub(crate) fn assert_no_results(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        assert!(
            name != "report.json" && name != "poses.json" && !name.ends_with(".tmp"),
            "{} holds {name}",
            dir.display()
        );
    }
}

/// Copies the folder `from` with everything in it to `to`.
pub(crate) fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap().flatten() {
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
}

/// A private copy of the small dataset under `dir`, free to damage; returns its root.
pub(crate) fn dataset_copy(dir: &Path) -> PathBuf {
    let root = dir.join("data");
    copy_dir(small_dataset(), &root);
    root
}

/// The id (`NNNN/NNNNNN`) of the first frame of an image set.
pub(crate) fn first_frame(data: &Path, split: &str) -> String {
    let list = std::fs::read_to_string(data.join(format!("image_sets/{split}.txt"))).unwrap();
    list.lines()
        .next()
        .expect("a non-empty image set")
        .to_string()
}

/// The file `<id><suffix>` of a frame (`-color.png`, `-meta.mat`, …).
pub(crate) fn frame_file(data: &Path, id: &str, suffix: &str) -> PathBuf {
    data.join("data").join(format!("{id}{suffix}"))
}

/// The arguments of `convposecnn train` on `data` into `out` with the small preset, `iters` steps,
/// a checkpoint every step and a validation only at the end, seed 5, plus `extra`.
pub(crate) fn train_small_args(
    data: &Path,
    out: &Path,
    iters: &str,
    extra: &[&str],
) -> Vec<String> {
    let mut args = vec![
        "train",
        "--data",
        arg(data),
        "--out",
        arg(out),
        "--iters",
        iters,
        "--val-every",
        "0",
        "--val-frames",
        "1",
        "--checkpoint-every",
        "1",
        "--seed",
        "5",
    ];
    args.extend_from_slice(extra);
    args.into_iter().map(String::from).collect()
}

/// `&str` views of owned arguments.
pub(crate) fn strs(args: &[String]) -> Vec<&str> {
    args.iter().map(String::as_str).collect()
}

/// Runs [`train_small_args`]; fails the test unless it succeeds; returns stdout.
pub(crate) fn train_small(data: &Path, out: &Path, iters: &str, extra: &[&str]) -> String {
    run_ok(&strs(&train_small_args(data, out, iters, extra)))
}

/// Every tensor of a safetensors file: name, dtype, shape and byte range in the data section,
/// plus the metadata, as one JSON object.
pub(crate) struct Safetensors {
    /// The header's JSON object.
    pub header: serde_json::Map<String, serde_json::Value>,
    /// The data section.
    pub data: Vec<u8>,
}

impl Safetensors {
    /// Parses safetensors bytes (8-byte little-endian header length, JSON header, data).
    pub(crate) fn parse(bytes: &[u8]) -> Self {
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let header = serde_json::from_slice(&bytes[8..8 + n]).expect("a JSON header");
        Self {
            header,
            data: bytes[8 + n..].to_vec(),
        }
    }

    /// Reads a safetensors file.
    pub(crate) fn read(path: &Path) -> Self {
        Self::parse(&std::fs::read(path).unwrap())
    }

    /// Builds a file from f32 tensors `(name, shape, values)`, without metadata.
    pub(crate) fn from_f32(tensors: &[(&str, &[usize], Vec<f32>)]) -> Self {
        let mut header = serde_json::Map::new();
        let mut data = Vec::new();
        for (name, shape, values) in tensors {
            assert_eq!(shape.iter().product::<usize>(), values.len());
            let start = data.len();
            data.extend(values.iter().flat_map(|v| v.to_le_bytes()));
            header.insert(
                name.to_string(),
                serde_json::json!({"dtype": "F32", "shape": shape, "data_offsets": [start, data.len()]}),
            );
        }
        Self { header, data }
    }

    /// The bytes of the file.
    pub(crate) fn to_bytes(&self) -> Vec<u8> {
        let mut header = serde_json::to_vec(&self.header).unwrap();
        header.resize(header.len().next_multiple_of(8), b' ');
        let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
        bytes.extend(header);
        bytes.extend(&self.data);
        bytes
    }

    /// Writes the file.
    pub(crate) fn write(&self, path: &Path) {
        std::fs::write(path, self.to_bytes()).unwrap();
    }

    /// The byte range of tensor `name` in the data section.
    fn range(&self, name: &str) -> std::ops::Range<usize> {
        let offsets = &self.header[name]["data_offsets"];
        offsets[0].as_u64().unwrap() as usize..offsets[1].as_u64().unwrap() as usize
    }

    /// Applies `f` to every f32 value of tensor `name`. The edited data no longer matches the
    /// file's checksum, so the checksum is dropped, as in a checkpoint written before there were
    /// checksums: the checks that come after it are what the edits test.
    pub(crate) fn map_f32(&mut self, name: &str, f: impl Fn(usize, f32) -> f32) {
        assert_eq!(self.header[name]["dtype"], "F32", "{name}");
        if let Some(serde_json::Value::Object(metadata)) = self.header.get_mut("__metadata__") {
            metadata.remove("data_checksum");
        }
        let range = self.range(name);
        for (i, chunk) in self.data[range].chunks_exact_mut(4).enumerate() {
            let v = f(i, f32::from_le_bytes(chunk.try_into().unwrap()));
            chunk.copy_from_slice(&v.to_le_bytes());
        }
    }
}

/// Whether the slow tests run: with `RUN_SLOW_TESTS=1` (CI sets it); otherwise says that `test` skips.
pub(crate) fn run_slow_tests(test: &str) -> bool {
    let on = std::env::var("RUN_SLOW_TESTS").is_ok_and(|v| !v.is_empty() && v != "0");
    if !on {
        #[allow(clippy::print_stderr, reason = "a skipped test must say why")]
        {
            eprintln!("{test}: skipped, a slow test (set RUN_SLOW_TESTS=1 to run it)");
        }
    }
    on
}

/// The real LM-O sample (`BOP_LMO_SAMPLE`, default `../shared/data/bop-lmo-sample` beside the
/// workspace), or `None` with a message when it is absent.
pub(crate) fn lmo_sample(test: &str) -> Option<PathBuf> {
    let dir = std::env::var_os("BOP_LMO_SAMPLE").map_or_else(
        || Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/bop-lmo-sample"),
        PathBuf::from,
    );
    if dir.join("test/000002/scene_gt.json").is_file() {
        return Some(dir);
    }
    #[allow(clippy::print_stderr, reason = "a skipped test must say why")]
    {
        eprintln!(
            "{test}: skipped, the LM-O sample is not at {}",
            dir.display()
        );
    }
    None
}
