//! `cargo xtask tidy`: the architecture invariants of ARCHITECTURE.md, checked mechanically.
//!
//! Dependency rules are read from `cargo metadata`; source rules (every file opens with `//!`,
//! who may print, who may touch the file system) from the files themselves.

use crate::{cargo, project_root};
use anyhow::{Context, Result, bail};
use serde_json::Value;
use std::path::{Path, PathBuf};

/// The math crates: no ML framework, no I/O, no other project crate.
const PURE: [&str; 4] = ["quat-agg", "hough-vote", "adds-metrics", "mesh-raster"];
/// The format-neutral types every dataset reader produces (frames, ids, object sets, the loader,
/// the bounded and atomic file helpers): no project crate, no ML framework.
const FRAMES: &str = "frames";
/// The crates that know dataset files and never tensors.
const FILE_CRATES: [&str; 3] = ["ycb-data", "ycb-synth", "bop-data"];
/// The project crates a dataset crate may depend on: the frame types the readers share, and the
/// rasteriser.
const FILE_CRATE_DEPS: [&str; 2] = [FRAMES, "mesh-raster"];
/// Further project crates one dataset crate may depend on: the generator writes the YCB-Video
/// layout through the YCB-Video reader's MAT writer and class table, and the BOP layout through
/// the BOP reader's own writers.
const FILE_CRATE_EXTRA_DEPS: [(&str, &str); 2] =
    [("ycb-synth", "ycb-data"), ("ycb-synth", "bop-data")];
const MODEL: &str = "convposecnn-model";
const ORCHESTRATOR: &str = "convposecnn";
/// The only crates that print: the two front ends, and the test package that says why a test skips.
const PRINTERS: [&str; 3] = ["cli", "xtask", "convposecnn-e2e"];

/// Machine-learning frameworks and tensor libraries.
const ML_CRATES: [&str; 8] = [
    "candle-core",
    "candle-nn",
    "candle-transformers",
    "tch",
    "burn",
    "ort",
    "tract-onnx",
    "ndarray",
];
/// Crates whose job is reading or writing files and formats.
const IO_CRATES: [&str; 10] = [
    "image",
    "png",
    "jpeg-decoder",
    "matfile",
    "flate2",
    "safetensors",
    "serde_json",
    "tempfile",
    "memmap2",
    "csv",
];
/// File formats the model may not read: it receives tensors, never images or dataset files.
const DATA_FORMAT_CRATES: [&str; 5] = ["image", "png", "jpeg-decoder", "matfile", "flate2"];

pub(crate) fn run() -> Result<()> {
    let mut cmd = cargo();
    cmd.args([
        "metadata",
        "--format-version",
        "1",
        "--no-deps",
        "--offline",
    ]);
    let out = cmd.output().context("running cargo metadata")?;
    if !out.status.success() {
        bail!(
            "cargo metadata failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let meta: Value = serde_json::from_slice(&out.stdout).context("parsing cargo metadata")?;
    let mut problems = check_dependencies(&meta);
    problems.extend(check_sources(&project_root()));
    if problems.is_empty() {
        eprintln!("xtask tidy: architecture invariants hold");
        Ok(())
    } else {
        bail!(
            "architecture invariants violated:\n  {}",
            problems.join("\n  ")
        )
    }
}

/// One package's normal and build dependencies (dev-dependencies are free to cross boundaries).
struct Package {
    name: String,
    deps: Vec<String>,
}

fn packages(meta: &Value) -> Vec<Package> {
    let empty = Vec::new();
    let pkgs = meta["packages"].as_array().unwrap_or(&empty);
    pkgs.iter()
        .map(|p| Package {
            name: p["name"].as_str().unwrap_or_default().to_string(),
            deps: p["dependencies"]
                .as_array()
                .unwrap_or(&empty)
                .iter()
                .filter(|d| d["kind"].as_str() != Some("dev"))
                .map(|d| {
                    d["rename"]
                        .as_str()
                        .or(d["name"].as_str())
                        .unwrap_or_default()
                        .to_string()
                })
                .collect(),
        })
        .collect()
}

/// The dependency-direction rules, one message per violation.
pub(crate) fn check_dependencies(meta: &Value) -> Vec<String> {
    let pkgs = packages(meta);
    let project: Vec<&str> = pkgs.iter().map(|p| p.name.as_str()).collect();
    let mut problems = Vec::new();
    let forbid = |problems: &mut Vec<String>, pkg: &Package, dep: &str, why: &str| {
        if pkg.deps.iter().any(|d| d == dep) {
            problems.push(format!("{} depends on {dep}: {why}", pkg.name));
        }
    };
    for pkg in &pkgs {
        let name = pkg.name.as_str();
        if name != ORCHESTRATOR {
            forbid(
                &mut problems,
                pkg,
                "mpi",
                "only convposecnn talks to MPI (behind its `mpi` feature)",
            );
        }
        if PURE.contains(&name) {
            for dep in ML_CRATES {
                forbid(&mut problems, pkg, dep, "math crates use no ML framework");
            }
            for dep in IO_CRATES {
                forbid(&mut problems, pkg, dep, "math crates do no I/O");
            }
            for dep in &project {
                forbid(
                    &mut problems,
                    pkg,
                    dep,
                    "math crates depend on no other project crate",
                );
            }
        }
        if name == FRAMES {
            for dep in ML_CRATES {
                forbid(
                    &mut problems,
                    pkg,
                    dep,
                    "frames knows files and frames, never tensors",
                );
            }
            for dep in &project {
                forbid(
                    &mut problems,
                    pkg,
                    dep,
                    "frames sits below every reader and depends on no project crate",
                );
            }
        }
        if FILE_CRATES.contains(&name) {
            for dep in ML_CRATES {
                forbid(
                    &mut problems,
                    pkg,
                    dep,
                    "dataset crates know files, never tensors",
                );
            }
            for dep in &project {
                let allowed =
                    FILE_CRATE_DEPS.contains(dep) || FILE_CRATE_EXTRA_DEPS.contains(&(name, *dep));
                if !allowed {
                    forbid(
                        &mut problems,
                        pkg,
                        dep,
                        "dataset crates depend only on frames and mesh-raster (and ycb-synth on ycb-data and bop-data)",
                    );
                }
            }
        }
        if name == MODEL {
            for dep in DATA_FORMAT_CRATES {
                forbid(
                    &mut problems,
                    pkg,
                    dep,
                    "the model knows tensors, never files",
                );
            }
            for dep in &project {
                forbid(
                    &mut problems,
                    pkg,
                    dep,
                    "the model depends on no other project crate",
                );
            }
        }
        if name != ORCHESTRATOR && pkg.deps.iter().any(|d| d == MODEL) {
            for data in [FRAMES, "ycb-data", "bop-data"] {
                if pkg.deps.iter().any(|d| d == data) {
                    problems.push(format!(
                        "{name} depends on both {MODEL} and {data}: only {ORCHESTRATOR} sees both"
                    ));
                }
            }
        }
        if name == "xtask" {
            for dep in &project {
                forbid(
                    &mut problems,
                    pkg,
                    dep,
                    "xtask orchestrates cargo and builds nothing of ours",
                );
            }
        }
        if name == "cli" {
            for dep in &project {
                if *dep != ORCHESTRATOR {
                    forbid(
                        &mut problems,
                        pkg,
                        dep,
                        "cli reaches the crates only through convposecnn",
                    );
                }
            }
        }
    }
    problems
}

/// Source rules over every `.rs` file of the workspace (outside `target/`).
pub(crate) fn check_sources(root: &Path) -> Vec<String> {
    let mut problems = Vec::new();
    let mut files = Vec::new();
    for top in ["crates", "xtask", "tests", "fuzz"] {
        collect_rs(&root.join(top), &mut files);
    }
    for file in files {
        let Ok(text) = std::fs::read_to_string(&file) else {
            problems.push(format!("{}: unreadable", file.display()));
            continue;
        };
        let rel = file
            .strip_prefix(root)
            .unwrap_or(&file)
            .to_string_lossy()
            .replace('\\', "/");
        problems.extend(check_file(&rel, &text));
    }
    problems
}

/// The rules for one file, given its path relative to the workspace root.
pub(crate) fn check_file(rel: &str, text: &str) -> Vec<String> {
    let mut problems = Vec::new();
    let first = text.lines().find(|l| !l.trim().is_empty()).unwrap_or("");
    if !first.starts_with("//!") {
        problems.push(format!(
            "{rel}: the first line must be a `//!` doc saying what the file is for"
        ));
    }
    let krate = crate_of(rel);
    let in_src = rel.contains("/src/");
    let printer = PRINTERS.contains(&krate.as_str());
    if in_src && !printer {
        for (n, line) in code_lines(text) {
            if ["println!(", "eprintln!(", "print!(", "eprint!(", "dbg!("]
                .iter()
                .any(|m| line.contains(m))
            {
                problems.push(format!(
                    "{rel}:{n}: only cli and xtask print; log through `log` instead"
                ));
            }
        }
    }
    let no_fs = PURE.contains(&krate.as_str()) || krate == MODEL;
    if in_src && no_fs {
        for (n, line) in code_lines(text) {
            if [
                "std::fs",
                "File::open",
                "File::create",
                "pickle::read",
                "safetensors::load(",
            ]
            .iter()
            .any(|m| line.contains(m))
            {
                problems.push(format!("{rel}:{n}: {krate} does no file I/O"));
            }
        }
    }
    problems
}

/// The crate a workspace-relative path belongs to: `crates/<name>/…`, `xtask/…` or `tests/…`.
fn crate_of(rel: &str) -> String {
    let mut parts = rel.split('/');
    match parts.next() {
        Some("crates") => parts.next().unwrap_or_default().to_string(),
        Some("tests") => "convposecnn-e2e".to_string(),
        Some(other) => other.to_string(),
        None => String::new(),
    }
}

/// Numbered lines with comments removed, so that docs may mention what code may not do.
fn code_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines().enumerate().filter_map(|(i, l)| {
        let code = l.split("//").next().unwrap_or("");
        (!code.trim().is_empty()).then_some((i + 1, code))
    })
}

fn collect_rs(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let name = entry.file_name();
        if path.is_dir() {
            if name != "target" && name != "corpus" && name != "artifacts" {
                collect_rs(&path, out);
            }
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn meta(pkgs: &[(&str, &[&str])]) -> Value {
        let packages: Vec<Value> = pkgs
            .iter()
            .map(|(name, deps)| {
                let deps: Vec<Value> = deps
                    .iter()
                    .map(|d| json!({"name": d, "kind": null, "rename": null}))
                    .collect();
                json!({"name": name, "dependencies": deps})
            })
            .collect();
        json!({ "packages": packages })
    }

    #[test]
    fn the_workspace_satisfies_its_invariants() {
        let out =
            std::process::Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
                .args([
                    "metadata",
                    "--format-version",
                    "1",
                    "--no-deps",
                    "--offline",
                ])
                .current_dir(project_root())
                .output()
                .expect("cargo metadata runs");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let meta: Value = serde_json::from_slice(&out.stdout).expect("metadata is JSON");
        let mut problems = check_dependencies(&meta);
        problems.extend(check_sources(&project_root()));
        assert!(problems.is_empty(), "{problems:#?}");
    }

    #[test]
    fn candle_in_a_math_crate_is_a_violation() {
        let m = meta(&[
            ("quat-agg", &["nalgebra", "candle-core"]),
            ("hough-vote", &["nalgebra"]),
        ]);
        let problems = check_dependencies(&m);
        assert_eq!(problems.len(), 1, "{problems:?}");
        assert!(problems[0].contains("quat-agg depends on candle-core"));
    }

    #[test]
    fn model_and_data_meet_only_in_the_orchestrator() {
        let ok = meta(&[
            ("convposecnn", &["convposecnn-model", "ycb-data"]),
            ("convposecnn-model", &["candle-core"]),
            ("ycb-data", &["image"]),
        ]);
        assert!(check_dependencies(&ok).is_empty());
        let bad = meta(&[
            ("cli", &["convposecnn-model", "ycb-data"]),
            ("convposecnn-model", &["candle-core", "image"]),
            ("ycb-data", &["candle-nn"]),
        ]);
        let problems = check_dependencies(&bad);
        assert!(
            problems
                .iter()
                .any(|p| p.contains("only convposecnn sees both")),
            "{problems:?}"
        );
        assert!(
            problems
                .iter()
                .any(|p| p.contains("convposecnn-model depends on image"))
        );
        assert!(
            problems
                .iter()
                .any(|p| p.contains("ycb-data depends on candle-nn"))
        );
        assert!(
            problems
                .iter()
                .any(|p| p.contains("cli reaches the crates only through convposecnn"))
        );
    }

    #[test]
    fn frames_sits_below_the_readers() {
        let ok = meta(&[
            ("frames", &["image", "nalgebra"]),
            ("ycb-data", &["frames", "matfile"]),
            ("bop-data", &["frames", "serde_json"]),
            (
                "ycb-synth",
                &["frames", "ycb-data", "bop-data", "mesh-raster"],
            ),
            ("mesh-raster", &["nalgebra"]),
        ]);
        assert!(
            check_dependencies(&ok).is_empty(),
            "{:?}",
            check_dependencies(&ok)
        );
        let bad = meta(&[
            ("frames", &["ycb-data", "candle-core"]),
            ("ycb-data", &["frames"]),
            ("bop-data", &["ycb-data"]),
        ]);
        let problems = check_dependencies(&bad);
        for want in [
            "frames depends on ycb-data: frames sits below every reader",
            "frames depends on candle-core: frames knows files and frames, never tensors",
            "bop-data depends on ycb-data: dataset crates depend only on frames and mesh-raster",
        ] {
            assert!(
                problems.iter().any(|p| p.contains(want)),
                "{want}: {problems:?}"
            );
        }
    }

    #[test]
    fn source_rules_catch_printing_and_file_io() {
        assert!(check_file("crates/quat-agg/src/lib.rs", "//! Doc.\nfn f() {}\n").is_empty());
        let missing_doc = check_file("crates/quat-agg/src/lib.rs", "fn f() {}\n");
        assert_eq!(missing_doc.len(), 1);
        let prints = check_file(
            "crates/ycb-data/src/lib.rs",
            "//! Doc.\nfn f() { println!(\"x\"); }\n",
        );
        assert!(
            prints[0].contains(":2: only cli and xtask print"),
            "{prints:?}"
        );
        assert!(
            check_file(
                "crates/cli/src/main.rs",
                "//! Doc.\nfn f() { println!(\"x\"); }\n"
            )
            .is_empty()
        );
        let fs = check_file(
            "crates/convposecnn-model/src/lib.rs",
            "//! Doc.\nuse std::fs;\n",
        );
        assert!(fs[0].contains("does no file I/O"), "{fs:?}");
        let commented = check_file(
            "crates/hough-vote/src/lib.rs",
            "//! Doc.\n// never std::fs here\n",
        );
        assert!(commented.is_empty(), "{commented:?}");
    }
}
