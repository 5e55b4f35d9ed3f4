//! Helpers shared by the integration tests: run the built binary in a scratch directory.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_tamcal")
}

pub fn real(name: &str) -> String {
    format!(
        "{}/../../../shared/data/real/{name}",
        env!("CARGO_MANIFEST_DIR")
    )
}

/// A fresh directory under the target dir, removed and recreated.
pub fn scratch(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

pub fn run(dir: &Path, args: &[&str]) -> Output {
    Command::new(bin())
        .args(args)
        .current_dir(dir)
        .output()
        .expect("runs")
}

/// `tamcal simulate --samples 96 --seed SEED -o NAME`: the paper's experiment size.
pub fn simulate_96(dir: &Path, seed: u64, name: &str) {
    simulate_96_with(dir, seed, name, &[]);
}

/// [`simulate_96`] with `extra` options (`--field 45000` …).
pub fn simulate_96_with(dir: &Path, seed: u64, name: &str, extra: &[&str]) {
    let seed = seed.to_string();
    let args = [
        "simulate",
        "--samples",
        "96",
        "--seed",
        &seed,
        "-o",
        name,
        "-q",
    ];
    ok(dir, &[&args[..], extra].concat());
}

/// Fits an ellipsoid model of `data` into `model`, quietly.
pub fn fit_ellipsoid(dir: &Path, data: &str, model: &str) {
    ok(
        dir,
        &["fit", data, "--method", "ellipsoid", "-o", model, "-q"],
    );
}

/// Runs with `input` on standard input.
pub fn run_with_stdin(dir: &Path, args: &[&str], input: &[u8]) -> Output {
    use std::io::Write;
    let mut child = Command::new(bin())
        .args(args)
        .current_dir(dir)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("starts");
    let mut stdin = child.stdin.take().expect("piped");
    let input = input.to_vec();
    // Written from a thread: a large input could otherwise fill the pipe while tamcal
    // waits for us to read its output.
    let writer = std::thread::spawn(move || stdin.write_all(&input));
    let out = child.wait_with_output().expect("runs");
    writer.join().unwrap().expect("stdin written");
    out
}

/// Runs and insists on success, returning stdout.
pub fn ok(dir: &Path, args: &[&str]) -> String {
    let o = run(dir, args);
    assert!(
        o.status.success(),
        "tamcal {args:?} failed: {}\n{}",
        String::from_utf8_lossy(&o.stderr),
        String::from_utf8_lossy(&o.stdout)
    );
    String::from_utf8(o.stdout).unwrap()
}

/// Runs and insists on success, returning stderr (where tamcal says what it did and
/// warns).
pub fn ok_stderr(dir: &Path, args: &[&str]) -> String {
    let o = run(dir, args);
    assert!(
        o.status.success(),
        "tamcal {args:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8(o.stderr).unwrap()
}

/// A JSON file written by tamcal (a model, paper.json) or shipped with the real data.
pub fn read_json(path: impl AsRef<Path>) -> serde_json::Value {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path:?}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{path:?}: {e}"))
}

pub fn json(dir: &Path, args: &[&str]) -> serde_json::Value {
    serde_json::from_str(&ok(dir, args)).expect("valid JSON on stdout")
}
