//! The command line itself: clap's definition checks for every subcommand, values the parser
//! refuses, and errors printed on one line without repeating their cause.

use crate::common::{arg, assert_clean_failure, run};

/// The subcommands that `convposecnn --help` lists.
fn subcommands() -> Vec<String> {
    let out = run(&["--help"]);
    assert!(out.status.success());
    let help = String::from_utf8_lossy(&out.stdout).into_owned();
    let listed = help
        .split("Commands:")
        .nth(1)
        .expect("`--help` lists the commands");
    listed
        .lines()
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next())
        .filter(|name| *name != "help")
        .map(str::to_owned)
        .collect()
}

/// In a debug build clap checks a command's whole definition (conflicting ids, bad defaults,
/// duplicate flags) when it builds it, and panics on a fault; `--help` builds each subcommand.
#[test]
fn every_subcommand_definition_is_consistent() {
    let names = subcommands();
    for expected in ["synth", "train", "eval", "infer", "bench", "bop-eval"] {
        assert!(
            names.iter().any(|n| n == expected),
            "{expected} in {names:?}"
        );
    }
    for name in &names {
        let out = run(&[name, "--help"]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{name} --help: {stderr}");
        assert!(String::from_utf8_lossy(&out.stdout).contains("Usage:"));
    }
}

/// clap's usage errors exit with status 2, a run that fails after parsing with 1.
const USAGE_ERROR: i32 = 2;

#[test]
fn malformed_values_are_rejected_by_the_parser() {
    let status = |args: &[&str]| run(args).status.code().expect("an exit status");
    let refused: [&[&str]; 4] = [
        &["train", "--data", "d", "--out", "o", "--preset", "huge"],
        &[
            "infer",
            "--checkpoint",
            "c",
            "--image",
            "i",
            "--out",
            "o",
            "--intrinsics",
            "1,2",
        ],
        &["eval", "--data", "d", "--out", "o"],
        &["synth", "--out", "o", "--objects-per-frame", "5..2"],
    ];
    for args in refused {
        assert_eq!(
            status(args),
            USAGE_ERROR,
            "{args:?} is refused by the parser"
        );
    }
    // With --oracle the command line parses; the run then fails on the missing dataset.
    let tmp = tempfile::tempdir().unwrap();
    let missing = tmp.path().join("no-such-dataset");
    let out = tmp.path().join("out");
    let parsed = [
        "eval",
        "--data",
        arg(&missing),
        "--out",
        arg(&out),
        "--oracle",
    ];
    assert_eq!(status(&parsed), 1, "{parsed:?} parses, then fails");
}

/// An error whose message already ends with its cause's text prints that text once.
#[test]
fn a_cause_already_in_the_message_is_not_repeated() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("a-file");
    std::fs::write(&file, b"not a folder").unwrap();
    let out = file.join("out");
    let line = assert_clean_failure(&["synth", "--out", arg(&out), "--frames", "2"], &["a-file"]);
    assert_eq!(
        line.matches("Not a directory").count(),
        1,
        "the cause once: {line}"
    );
}

/// The markdown files whose fenced code blocks hold command lines: the READMEs and `docs/`.
fn documentation_files() -> Vec<std::path::PathBuf> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut files = vec![root.join("README.md"), root.join("ARCHITECTURE.md")];
    for folder in ["docs", "crates", "models"] {
        let Ok(entries) = std::fs::read_dir(root.join(folder)) else {
            continue;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            if path.extension().is_some_and(|e| e == "md") {
                files.push(path);
            } else if path.join("README.md").is_file() {
                files.push(path.join("README.md"));
            }
        }
    }
    files.sort();
    files
}

/// Splits a shell line into words: quotes group, `$NAME` expands from `vars`, and the words stop
/// at a comment or a shell operator.
fn shell_words(line: &str, vars: &std::collections::HashMap<String, String>) -> Vec<String> {
    let mut words = Vec::new();
    for raw in line.split_whitespace() {
        if raw.starts_with('#') || ["|", "&&", ";", ">", "2>", "||"].contains(&raw) {
            break;
        }
        let word = raw
            .trim_end_matches(';')
            .trim_matches('"')
            .trim_matches('\'');
        match word.strip_prefix('$') {
            Some(name) => match vars.get(name) {
                Some(value) => words.extend(value.split_whitespace().map(str::to_owned)),
                None => words.push(word.to_string()),
            },
            None => words.push(word.to_string()),
        }
        if raw.ends_with(';') {
            break;
        }
    }
    words
}

/// Every `convposecnn …` command line in a fenced block of `text`, as its arguments: lines
/// joined at a trailing `\`, the variables the block assigns (`name="…"`, `for name in a …`)
/// expanded, and whatever runs the binary (`mpirun …`, `target/release/`) left out.
fn documented_commands(text: &str) -> Vec<Vec<String>> {
    let mut commands = Vec::new();
    for block in text.split("```").skip(1).step_by(2) {
        let block = block.replace("\\\n", " ");
        let mut vars = std::collections::HashMap::new();
        for line in block.lines().skip(1) {
            let line = line.trim();
            if let Some((name, value)) = line.split_once('=')
                && !name.is_empty()
                && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
                && (!line.contains(' ') || value.starts_with('"'))
            {
                vars.insert(name.to_string(), value.trim_matches('"').to_string());
                continue;
            }
            if let Some(rest) = line.strip_prefix("for ")
                && let Some((name, values)) = rest.split_once(" in ")
            {
                let first = values.split_whitespace().next().unwrap_or("");
                vars.insert(
                    name.trim().to_string(),
                    first.trim_end_matches(';').to_string(),
                );
                continue;
            }
            let words = shell_words(line, &vars);
            if let Some(at) = words
                .iter()
                .position(|w| w == "convposecnn" || w.ends_with("/convposecnn"))
            {
                commands.push(words[at + 1..].to_vec());
            }
        }
    }
    commands
}

#[test]
fn every_command_line_in_the_readmes_and_docs_is_one_the_parser_accepts() {
    let mut checked = 0;
    let mut refused = Vec::new();
    for file in documentation_files() {
        let text = std::fs::read_to_string(&file).expect("a markdown file");
        for args in documented_commands(&text) {
            checked += 1;
            let out = std::process::Command::new(env!("CARGO_BIN_EXE_convposecnn"))
                .args(&args)
                .env("CONVPOSECNN_PARSE_ONLY", "1")
                .output()
                .expect("the binary starts");
            if !out.status.success() {
                let why = String::from_utf8_lossy(&out.stderr);
                let first = why.lines().next().unwrap_or("").to_string();
                refused.push(format!(
                    "{}: convposecnn {}: {first}",
                    file.display(),
                    args.join(" ")
                ));
            }
        }
    }
    assert!(
        checked >= 15,
        "only {checked} documented command lines found"
    );
    assert!(
        refused.is_empty(),
        "{} refused:\n{}",
        refused.len(),
        refused.join("\n")
    );
}

#[test]
fn the_documentation_parser_joins_lines_expands_variables_and_drops_launchers() {
    let text = "text\n```sh\ncommon=\"--data d --iters 2\"\nfor arch in convposecnn posecnn; do\n  \
                mpirun -np 2 -x A=1 target/release/convposecnn train $common \\\n    --arch $arch # note\ndone\n```\n";
    assert_eq!(
        documented_commands(text),
        vec![
            vec![
                "train",
                "--data",
                "d",
                "--iters",
                "2",
                "--arch",
                "convposecnn"
            ]
            .into_iter()
            .map(str::to_owned)
            .collect::<Vec<_>>()
        ]
    );
    // A parse-only run of a refused line fails, so the check can fail.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_convposecnn"))
        .args(["train", "--no-such-flag"])
        .env("CONVPOSECNN_PARSE_ONLY", "1")
        .output()
        .expect("the binary starts");
    assert!(!out.status.success());
}
