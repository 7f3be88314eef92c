//! A Python virtual environment for the tests that check this project against an independent
//! implementation on PyPI (python-canopen, Foxglove's `mcap` reader): made under the target
//! directory from a pinned requirements file, kept between runs and remade when the file
//! changes or the environment is broken. Included by those tests with `#[path]`.

use std::fs::{self, File};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

/// Runs `command` and returns its standard output; panics with `what` and its output if it
/// fails.
pub fn run(command: &mut Command, what: &str) -> String {
    let output = command
        .stdin(Stdio::null())
        .output()
        .unwrap_or_else(|e| panic!("{what}: cannot run {command:?}: {e}"));
    assert!(
        output.status.success(),
        "{what} failed ({}): {command:?}\n{}{}",
        output.status,
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8_lossy(&output.stdout).into_owned()
}

/// The python of the environment `name` (a directory beside `target_tmpdir`, the test's
/// `CARGO_TARGET_TMPDIR`) with `requirements_file` installed, and what was done. `check` is a
/// Python program that imports what the test needs and prints its versions; `packages` names
/// them in messages.
pub fn venv_python(
    target_tmpdir: &str,
    name: &str,
    requirements_file: &Path,
    check: &str,
    packages: &str,
) -> (PathBuf, String) {
    // CARGO_TARGET_TMPDIR is `<target>/tmp`: the environment sits beside it, kept between runs.
    let target = Path::new(target_tmpdir)
        .parent()
        .expect("CARGO_TARGET_TMPDIR has a parent (the target directory)");
    let venv = target.join(name);
    let requirements = fs::read_to_string(requirements_file).unwrap();
    let python = venv.join("bin").join("python");
    let stamp = venv.join("cdcr-requirements.txt");
    let versions = |python: &Path| {
        Command::new(python)
            .args(["-c", check])
            .stdin(Stdio::null())
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
    };
    // One test process at a time makes it (the lock is released when the file closes).
    let lock = File::create(target.join(format!("{name}.lock"))).unwrap();
    lock.lock().unwrap();
    let started = Instant::now();
    if fs::read_to_string(&stamp).ok().as_deref() == Some(requirements.as_str())
        && let Some(found) = versions(&python)
    {
        return (
            python,
            format!("reused {} ({packages} {found})", venv.display()),
        );
    }
    match Command::new("python3")
        .arg("--version")
        .stdin(Stdio::null())
        .output()
    {
        Ok(o) if o.status.success() => {}
        Ok(o) => panic!(
            "python3 --version failed ({}): this test needs Python 3 with venv and pip (CI has \
             them)\n{}",
            o.status,
            String::from_utf8_lossy(&o.stderr)
        ),
        Err(e) => panic!(
            "python3 is not on PATH ({e}): this test needs Python 3 with venv and pip (CI has \
             them; on Debian: apt-get install python3 python3-venv python3-pip)"
        ),
    }
    run(
        Command::new("python3")
            .args(["-m", "venv", "--clear"])
            .arg(&venv),
        "making the virtual environment (python3 -m venv; on Debian it needs python3-venv)",
    );
    run(
        Command::new(&python)
            .args([
                "-m",
                "pip",
                "install",
                "--disable-pip-version-check",
                "--no-input",
                "--quiet",
                "-r",
            ])
            .arg(requirements_file),
        &format!("installing the pinned {packages} (pip install -r requirements.txt)"),
    );
    let found = versions(&python).unwrap_or_else(|| {
        panic!(
            "{} cannot import {packages} after pip installed it",
            python.display()
        )
    });
    fs::write(&stamp, &requirements).unwrap();
    (
        python,
        format!(
            "made {} in {:.1} s ({packages} {found})",
            venv.display(),
            started.elapsed().as_secs_f64()
        ),
    )
}
