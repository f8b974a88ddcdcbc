//! `cargo xtask cuda-bundle`: builds the `cuda` variant of the CLI and of the model's GPU tests on
//! a machine that has the CUDA toolkit but maybe no GPU or driver, and packs them with
//! `xtask/cuda/device-check.sh` into one folder to copy to a GPU machine.
//!
//! candle links cudarc dynamically, so the final link needs `libcuda.so` (the driver's library)
//! and the unversioned names `libcublas.so`, `libcudart.so`, …; toolkits installed from PyPI ship
//! only `libcublas.so.13` and no driver. The missing names are made in a link folder: symbolic
//! links to the versioned libraries, and, where no `libcuda.so` exists, a stand-in with the
//! driver's soname `libcuda.so.1` whose entry points all return CUDA_ERROR_NO_DEVICE. The
//! binaries record only sonames, so on the GPU machine the real driver and libraries load.

use crate::{cargo, project_root, run_checked};
use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};
use std::process::Command;

const USAGE: &str = "\
cargo xtask cuda-bundle [--out DIR]

Builds `convposecnn` and the model's test binary with `--features cuda` (target folder
target/cuda unless CARGO_TARGET_DIR is set) and writes DIR (default cuda-bundle/):
binaries.tar.xz and device-check.sh. On the GPU machine: `bash DIR/device-check.sh`.

Needs nvcc 13.0 first on PATH (checked: the build's kernels are compiled by whichever nvcc PATH
finds; CUDA_ROOT or CUDA_PATH may name the toolkit's libraries), `cc`, `strip` and `tar` with xz.
CUDA_COMPUTE_CAP selects the GPU architecture (default 90, Hopper). After the build it checks that
every PTX module embedded in `convposecnn` is PTX ISA 9.0 for that architecture, and records the
commit, the nvcc release and the PTX found in DIR/bundle.json (also inside the archive).";

/// The one CUDA release the bundle is built with: the newest the 580 driver series (the GPU
/// machines') runs. cudarc and candle-kernels read `nvcc` from PATH, and kernels from 13.1 or
/// later are rejected by that driver; the bindings are pinned to the same release by the
/// `cuda-13000` feature of cudarc in `crates/convposecnn-model/Cargo.toml`.
const CUDA_RELEASE: &str = "13.0";

/// The PTX ISA version that nvcc 13.0 writes (`.version 9.0`; checked by compiling a kernel with
/// `nvcc --ptx` of release 13.0.88), and the one the 580 driver's JIT accepts.
const PTX_ISA: &str = "9.0";

/// Libraries cudarc and candle-kernels link by their unversioned names.
const TOOLKIT_LIBS: [&str; 5] = ["cublas", "cublasLt", "cudart", "curand", "nvrtc"];

pub(crate) fn run(args: &[String]) -> Result<()> {
    let mut out = project_root().join("cuda-bundle");
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--out" => out = PathBuf::from(it.next().context("--out needs a folder")?),
            "-h" | "--help" => {
                println!("{USAGE}");
                return Ok(());
            }
            other => bail!("unknown argument `{other}`\n\n{USAGE}"),
        }
    }
    let nvcc_release = check_nvcc()?;
    let cuda_root = cuda_root()?;
    let lib_dir = ["lib64", "lib"]
        .iter()
        .map(|d| cuda_root.join(d))
        .find(|d| d.is_dir())
        .with_context(|| format!("{}: no lib64/ or lib/ folder", cuda_root.display()))?;
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map_or_else(|| project_root().join("target/cuda"), PathBuf::from);
    let link_dir = target.join("cuda-link");
    std::fs::create_dir_all(&link_dir)
        .with_context(|| format!("creating {}", link_dir.display()))?;
    for name in TOOLKIT_LIBS {
        link_unversioned(&lib_dir, &link_dir, name)?;
    }
    if let Some(driver) = driver_library(&cuda_root) {
        eprintln!("linking against {}", driver.display());
    } else {
        driver_stand_in(&link_dir)?;
    }

    let compute_cap = std::env::var("CUDA_COMPUTE_CAP").unwrap_or_else(|_| "90".into());
    let library_path = match std::env::var_os("LIBRARY_PATH") {
        Some(old) => std::env::join_paths(
            std::iter::once(link_dir.clone()).chain(std::env::split_paths(&old)),
        )?,
        None => link_dir.clone().into_os_string(),
    };
    let configure = |cmd: &mut Command| {
        cmd.env("CARGO_TARGET_DIR", &target)
            .env("CUDA_COMPUTE_CAP", &compute_cap)
            .env("CUDA_ROOT", &cuda_root)
            .env("CUDA_PATH", &cuda_root)
            .env("LIBRARY_PATH", &library_path);
    };
    let mut build = cargo();
    build.args(["build", "--release", "-p", "cli", "--features", "cuda"]);
    configure(&mut build);
    run_checked(build)?;
    let mut tests = cargo();
    tests.args([
        "test",
        "--release",
        "-p",
        "convposecnn-model",
        "--features",
        "cuda",
        "--test",
        "integration",
        "--no-run",
        "--message-format=json",
    ]);
    configure(&mut tests);
    let test_binary = test_executable(tests)?;

    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let staging = target.join("cuda-bundle-staging");
    if staging.exists() {
        std::fs::remove_dir_all(&staging)?;
    }
    std::fs::create_dir_all(&staging)?;
    strip_into(
        &target.join("release/convposecnn"),
        &staging.join("convposecnn"),
    )?;
    strip_into(&test_binary, &staging.join("model-tests"))?;
    let ptx = embedded_ptx(&std::fs::read(staging.join("convposecnn"))?);
    check_ptx(&ptx, &compute_cap)?;
    let info = serde_json::json!({
        "commit": git(&["rev-parse", "HEAD"])?,
        "uncommitted_changes": !git(&["status", "--porcelain", "--untracked-files=no"])?.is_empty(),
        "nvcc_release": nvcc_release,
        "compute_cap": compute_cap,
        "ptx_modules": ptx.len(),
        "ptx_versions": ptx.iter().map(|h| h.version.clone()).collect::<std::collections::BTreeSet<_>>(),
        "ptx_targets": ptx.iter().map(|h| h.target.clone()).collect::<std::collections::BTreeSet<_>>(),
    });
    let info = serde_json::to_string_pretty(&info)? + "\n";
    std::fs::write(staging.join("bundle.json"), &info)?;
    // Written under a temporary name and renamed, so a stopped run leaves no half archive.
    let archive = out.join("binaries.tar.xz");
    let partial = out.join("binaries.tar.xz.tmp");
    let mut tar = Command::new("tar");
    tar.arg("-cJf").arg(&partial).arg("-C").arg(&staging).args([
        "convposecnn",
        "model-tests",
        "bundle.json",
    ]);
    run_checked(tar)?;
    std::fs::rename(&partial, &archive)?;
    std::fs::write(out.join("bundle.json"), &info)?;
    eprint!("{info}");
    std::fs::copy(
        project_root().join("xtask/cuda/device-check.sh"),
        out.join("device-check.sh"),
    )?;
    let size = std::fs::metadata(&archive)?.len();
    println!(
        "wrote {} ({:.1} MiB) and device-check.sh; on the GPU machine run `bash {}/device-check.sh`",
        archive.display(),
        size as f64 / (1024.0 * 1024.0),
        out.file_name().map_or_else(
            || out.display().to_string(),
            |n| n.to_string_lossy().into_owned()
        )
    );
    Ok(())
}

/// The release of the `nvcc` first on PATH, which must be [`CUDA_RELEASE`].
fn check_nvcc() -> Result<String> {
    let output = Command::new("nvcc").arg("--version").output().context(
        "running `nvcc --version`: put nvcc 13.0 on PATH (see `cargo xtask cuda-bundle --help`)",
    )?;
    let text = String::from_utf8_lossy(&output.stdout);
    let release = nvcc_release(&text)
        .with_context(|| format!("`nvcc --version` printed no release:\n{text}"))?;
    if release != CUDA_RELEASE {
        bail!(
            "nvcc on PATH is release {release}; the bundle needs {CUDA_RELEASE}, the newest CUDA the \
             GPU machines' 580 driver runs (kernels of a newer nvcc fail to load there). Put the \
             13.0 toolkit's bin/ first on PATH"
        );
    }
    Ok(release)
}

/// The `X.Y` of `release X.Y,` in `nvcc --version`'s output.
fn nvcc_release(version_output: &str) -> Option<String> {
    let rest = version_output.split("release ").nth(1)?;
    let release = rest.split([',', ' ', '\n']).next()?;
    (!release.is_empty()).then(|| release.to_string())
}

/// The `.version` and `.target` lines of one PTX module.
#[derive(Debug, Clone, PartialEq, Eq)]
struct PtxHeader {
    version: String,
    target: String,
}

/// The header of every PTX module embedded as text in `binary`: each `.version X.Y` line and the
/// `.target` line after it.
fn embedded_ptx(binary: &[u8]) -> Vec<PtxHeader> {
    let line_after = |at: usize, key: &[u8]| -> Option<String> {
        let rest = &binary[at + key.len()..];
        let end = rest
            .iter()
            .position(|&b| b == b'\n' || b == 0)
            .unwrap_or(rest.len());
        Some(String::from_utf8_lossy(&rest[..end]).trim().to_string())
    };
    let find = |from: usize, key: &[u8]| -> Option<usize> {
        binary
            .get(from..)?
            .windows(key.len())
            .position(|w| w == key)
            .map(|i| from + i)
    };
    let mut headers = Vec::new();
    let mut from = 0;
    while let Some(at) = find(from, b"\n.version ") {
        let version = line_after(at, b"\n.version ").unwrap_or_default();
        let target = find(at, b"\n.target ")
            .and_then(|t| line_after(t, b"\n.target "))
            .unwrap_or_default();
        headers.push(PtxHeader { version, target });
        from = at + 1;
    }
    headers
}

/// Every module must be PTX ISA [`PTX_ISA`] for `sm_{compute_cap}`, or for its
/// architecture-specific form `sm_{compute_cap}a`, which candle-kernels asks for on Hopper
/// (it runs on devices of exactly that compute capability, as the bundle is built for).
fn check_ptx(headers: &[PtxHeader], compute_cap: &str) -> Result<()> {
    if headers.is_empty() {
        bail!("the cuda build embeds no PTX: is it built with `--features cuda`?");
    }
    let target = format!("sm_{compute_cap}");
    let specific = format!("{target}a");
    let for_the_device = |t: &str| t == target || t == specific;
    let wrong: Vec<String> = headers
        .iter()
        .filter(|h| h.version != PTX_ISA || !h.target.split(',').any(|t| for_the_device(t.trim())))
        .map(|h| format!(".version {} .target {}", h.version, h.target))
        .collect();
    if !wrong.is_empty() {
        bail!(
            "{} of {} embedded PTX modules are not PTX ISA {PTX_ISA} for {target}: {}",
            wrong.len(),
            headers.len(),
            wrong.join("; ")
        );
    }
    Ok(())
}

/// `git args` in the project, its output trimmed.
fn git(args: &[&str]) -> Result<String> {
    let output = Command::new("git")
        .args(args)
        .current_dir(project_root())
        .output()
        .context("running git")?;
    if !output.status.success() {
        bail!(
            "git {} failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&output.stderr)
        );
    }
    Ok(String::from_utf8_lossy(&output.stdout).trim().to_string())
}

/// The toolkit root: CUDA_ROOT, CUDA_PATH, or the folder above `nvcc` on PATH.
fn cuda_root() -> Result<PathBuf> {
    for var in ["CUDA_ROOT", "CUDA_PATH"] {
        if let Some(dir) = std::env::var_os(var) {
            return Ok(PathBuf::from(dir));
        }
    }
    let path = std::env::var_os("PATH").unwrap_or_default();
    std::env::split_paths(&path)
        .find(|d| d.join("nvcc").is_file())
        .and_then(|bin| bin.parent().map(Path::to_path_buf))
        .context(
            "no CUDA toolkit: put nvcc 13.0 on PATH or set CUDA_ROOT \
             (without a system toolkit: `pip install \"nvidia-cuda-nvcc==13.0.*\"`, \
             see crates/convposecnn-model/README.md)",
        )
}

/// Makes `link_dir/lib{name}.so` point at the toolkit's versioned library when the unversioned
/// name is missing.
fn link_unversioned(lib_dir: &Path, link_dir: &Path, name: &str) -> Result<()> {
    let plain = format!("lib{name}.so");
    if lib_dir.join(&plain).exists() {
        return Ok(());
    }
    let prefix = format!("{plain}.");
    let mut versioned: Vec<PathBuf> = std::fs::read_dir(lib_dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with(&prefix))
        })
        .collect();
    // The shortest name is the soname (libcublas.so.13 before libcublas.so.13.0.2).
    versioned.sort_by_key(|p| p.as_os_str().len());
    let Some(target) = versioned.first() else {
        bail!(
            "{}: neither {plain} nor {plain}.N; install the toolkit's {name} library",
            lib_dir.display()
        );
    };
    let link = link_dir.join(&plain);
    if link.symlink_metadata().is_ok() {
        std::fs::remove_file(&link)?;
    }
    std::os::unix::fs::symlink(target, &link)
        .with_context(|| format!("linking {} to {}", link.display(), target.display()))
}

/// A real or stub `libcuda.so` the linker can use, if the machine has one.
fn driver_library(cuda_root: &Path) -> Option<PathBuf> {
    [
        cuda_root.join("lib64/stubs/libcuda.so"),
        cuda_root.join("lib/stubs/libcuda.so"),
        PathBuf::from("/usr/lib/x86_64-linux-gnu/libcuda.so"),
        PathBuf::from("/usr/lib64/libcuda.so"),
    ]
    .into_iter()
    .find(|p| p.exists())
}

/// Compiles `link_dir/libcuda.so`, soname `libcuda.so.1`, defining every driver entry point of
/// cudarc's bindings as a function that returns CUDA_ERROR_NO_DEVICE (100).
fn driver_stand_in(link_dir: &Path) -> Result<()> {
    let bindings = cudarc_source()?.join("src/driver/sys/mod.rs");
    let text = std::fs::read_to_string(&bindings)
        .with_context(|| format!("reading {}", bindings.display()))?;
    let mut symbols: Vec<&str> = text
        .lines()
        .filter_map(|l| l.trim_start().strip_prefix("pub unsafe fn "))
        .filter_map(|rest| rest.split('(').next())
        .filter(|name| name.starts_with("cu"))
        .collect();
    symbols.sort_unstable();
    symbols.dedup();
    if symbols.len() < 100 {
        bail!(
            "{}: found only {} driver functions; the bindings' layout changed",
            bindings.display(),
            symbols.len()
        );
    }
    let mut c = String::from(
        "/* Link-time stand-in for the NVIDIA driver library; the real one loads at run time. */\n",
    );
    for s in &symbols {
        c.push_str(&format!("int {s}(void) {{ return 100; }}\n"));
    }
    let source = link_dir.join("cuda_stand_in.c");
    std::fs::write(&source, c)?;
    let mut cc = Command::new("cc");
    cc.args(["-shared", "-fPIC", "-O1", "-Wl,-soname,libcuda.so.1", "-o"])
        .arg(link_dir.join("libcuda.so"))
        .arg(&source);
    run_checked(cc)?;
    eprintln!(
        "no libcuda.so here: linking against a stand-in with {} entry points (soname libcuda.so.1)",
        symbols.len()
    );
    Ok(())
}

/// The folder of the cudarc crate that the lock file selects.
fn cudarc_source() -> Result<PathBuf> {
    let output = cargo()
        .args([
            "metadata",
            "--format-version",
            "1",
            "--locked",
            "--all-features",
        ])
        .output()?;
    if !output.status.success() {
        bail!(
            "cargo metadata failed: {}",
            String::from_utf8_lossy(&output.stderr)
        );
    }
    let meta: serde_json::Value = serde_json::from_slice(&output.stdout)?;
    meta["packages"]
        .as_array()
        .into_iter()
        .flatten()
        .find(|p| p["name"] == "cudarc")
        .and_then(|p| p["manifest_path"].as_str())
        .and_then(|m| Path::new(m).parent().map(Path::to_path_buf))
        .context("cargo metadata lists no cudarc package")
}

/// Runs a `--no-run --message-format=json` test build and returns the test executable.
fn test_executable(mut cmd: Command) -> Result<PathBuf> {
    eprintln!("$ {}", crate::describe(&cmd));
    let output = cmd.stderr(std::process::Stdio::inherit()).output()?;
    let stdout = String::from_utf8_lossy(&output.stdout);
    let messages = stdout
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok());
    if !output.status.success() {
        // With --message-format=json the compiler's errors arrive on stdout, as JSON.
        let errors: Vec<String> = messages
            .filter(|m| m["reason"] == "compiler-message" && m["message"]["level"] == "error")
            .filter_map(|m| m["message"]["rendered"].as_str().map(str::to_owned))
            .collect();
        bail!(
            "the cuda test build failed with {}\n{}",
            output.status,
            errors.join("")
        );
    }
    messages
        .filter(|m| m["reason"] == "compiler-artifact" && m["target"]["name"] == "integration")
        .find_map(|m| m["executable"].as_str().map(PathBuf::from))
        .context("the cuda test build produced no `integration` executable")
}

/// Copies `from` to `to` without debug information.
fn strip_into(from: &Path, to: &Path) -> Result<()> {
    let mut strip = Command::new("strip");
    strip.arg("-o").arg(to).arg(from);
    run_checked(strip)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nvcc_release_is_read_from_its_version_banner() {
        let banner = "nvcc: NVIDIA (R) Cuda compiler driver\n\
                      Copyright (c) 2005-2025 NVIDIA Corporation\n\
                      Built on Wed_Aug_20_01:58:59_PM_PDT_2025\n\
                      Cuda compilation tools, release 13.0, V13.0.88\n\
                      Build cuda_13.0.r13.0/compiler.36424714_0\n";
        assert_eq!(nvcc_release(banner).as_deref(), Some("13.0"));
        let newer = banner.replace("release 13.0, V13.0.88", "release 13.1, V13.1.80");
        assert_eq!(nvcc_release(&newer).as_deref(), Some("13.1"));
        assert_eq!(nvcc_release("command not found"), None);
    }

    #[test]
    fn embedded_ptx_headers_are_found_and_checked() {
        let module = |version: &str, target: &str| {
            format!(
                "//\n// Generated by NVIDIA NVVM Compiler\n\n.version {version}\n.target {target}\n.address_size 64\n"
            )
        };
        let mut binary = b"\x7fELF\0\0".to_vec();
        binary.extend(module("9.0", "sm_90").bytes());
        binary.push(0);
        binary.extend(module("9.0", "sm_90").bytes());
        let headers = embedded_ptx(&binary);
        assert_eq!(headers.len(), 2);
        assert_eq!(
            headers[0],
            PtxHeader {
                version: "9.0".into(),
                target: "sm_90".into()
            }
        );
        assert!(check_ptx(&headers, "90").is_ok());
        // The wrong architecture, or the ISA of a newer nvcc, is refused, naming what was found.
        let err = check_ptx(&headers, "80").unwrap_err().to_string();
        assert!(err.contains("2 of 2") && err.contains("sm_90"), "{err}");
        binary.extend(module("9.1", "sm_90").bytes());
        let err = check_ptx(&embedded_ptx(&binary), "90")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("1 of 3") && err.contains(".version 9.1"),
            "{err}"
        );
        assert!(check_ptx(&[], "90").is_err());
        // Hopper's architecture-specific target passes for its own compute capability only.
        let specific = embedded_ptx(module("9.0", "sm_90a").as_bytes());
        assert!(check_ptx(&specific, "90").is_ok());
        assert!(check_ptx(&specific, "9").is_err());
        assert!(check_ptx(&embedded_ptx(module("9.0", "sm_900").as_bytes()), "90").is_err());
    }
}
