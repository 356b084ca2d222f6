//! Spawning `mpirun`.

use std::process::{Command, Output};

/// The environment variable that tells a re-run test binary which MPI body to execute.
pub const CHILD: &str = "MYOMESH_MPI_CHILD";

/// Whether `mpirun` exists.
fn have_mpirun() -> bool {
    Command::new("mpirun").arg("--version").output().is_ok_and(|o| o.status.success())
}

/// Set to 1 to skip the MPI tests on a machine without `mpirun`.
pub const SKIP: &str = "MYOMESH_SKIP_MPI";

/// Whether the MPI tests run: `true` if `mpirun` exists; without it a test fails with a clear
/// message, unless `MYOMESH_SKIP_MPI=1` asks to skip it (`false`, with a note on stderr). CI
/// has `mpirun`, so a missing one there is an error, not a silent pass.
pub fn require_mpirun() -> bool {
    if have_mpirun() {
        return true;
    }
    if std::env::var(SKIP).is_ok_and(|v| v == "1") {
        eprintln!("skipped: no mpirun ({SKIP}=1)");
        return false;
    }
    panic!(
        "mpirun not found: the MPI tests need Open MPI's mpirun on PATH (Debian: apt-get \
         install openmpi-bin libopenmpi-dev); set {SKIP}=1 to skip them"
    );
}

/// `mpirun --oversubscribe -n N program args…` with the environment the machine needs.
pub fn mpirun(n: usize, program: &str, args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut c = Command::new("mpirun");
    c.args(["--oversubscribe", "-n", &n.to_string(), program]).args(args);
    c.env("OMPI_ALLOW_RUN_AS_ROOT", "1")
        .env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
        .env("OMPI_MCA_rmaps_base_oversubscribe", "1");
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("mpirun starts")
}

/// Re-runs the test `name` of this binary on `n` ranks with `CHILD=name`; panics with the
/// children's output if any rank failed.
pub fn run_child(n: usize, name: &str) -> String {
    let exe = std::env::current_exe().expect("test binary path");
    let out = mpirun(
        n,
        exe.to_str().expect("utf-8 path"),
        &[name, "--exact", "--nocapture", "--test-threads=1"],
        &[(CHILD, name)],
    );
    let text = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "mpirun -n {n} {name} failed:\n{text}");
    text
}

/// Whether this process is the MPI child that runs `name`.
pub fn is_child(name: &str) -> bool {
    std::env::var(CHILD).is_ok_and(|v| v == name)
}

/// MPI tests run one at a time (8 ranks already oversubscribe the machine; timings would
/// measure the other test).
pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}
