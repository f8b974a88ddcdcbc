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
