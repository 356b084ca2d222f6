//! The `myomesh` binary against the real `myomesh-server` on a loopback port (a temporary data
//! dir, its generated admin token): every command, `--json`, the exit codes, bad tokens,
//! unknown jobs, refused specs; and, with a local pool under mpirun, `submit --wait --out`
//! whose downloads equal what `myomesh-worker run` writes for the same spec.

use myomesh_proto::api::{DryRun, JobInfo, JobList, JobState, SurfaceInfo};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// `target/release/NAME`: the test executable is `target/release/deps/client-HASH`.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let dir = exe.parent().and_then(Path::parent).unwrap();
    let p = dir.join(name);
    assert!(
        p.exists(),
        "{} is missing: build the workspace first (cargo build --release)",
        p.display()
    );
    p
}

/// A unique temporary directory, removed on drop.
pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> TempDir {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .subsec_nanos();
        let p = std::env::temp_dir()
            .join(format!("myomesh-client-{tag}-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A running `myomesh-server`; SIGTERM (then SIGKILL) and its data dir removed on drop.
pub struct Server {
    child: Child,
    pub url: String,
    pub token_file: PathBuf,
    pub dir: TempDir,
}

impl Server {
    /// The embedded default: a temp data dir (with its admin token), optionally a local pool.
    pub fn start(local_pool: Option<usize>) -> Server {
        let pool = local_pool.map(|n| n.to_string());
        let mut args: Vec<&str> = Vec::new();
        if let Some(n) = &pool {
            args.extend(["--local-pool", n]);
        }
        let s = Server::launch(TempDir::new("server"), &args);
        assert!(s.token_file.exists(), "the server wrote no admin.token");
        s
    }

    /// `myomesh-server --listen 127.0.0.1:0 --data DIR/data ARGS…`, once it listens.
    pub fn launch(dir: TempDir, args: &[&str]) -> Server {
        Server::launch_on(dir, "127.0.0.1:0", args)
    }

    /// [`Server::launch`] on a given address (a restart on the same port).
    pub fn launch_on(dir: TempDir, listen: &str, args: &[&str]) -> Server {
        let mut cmd = Command::new(bin("myomesh-server"));
        cmd.args(["--listen", listen, "--data"]).arg(dir.0.join("data")).args(args);
        for (k, v) in [
            ("OMPI_ALLOW_RUN_AS_ROOT", "1"),
            ("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1"),
            ("OMPI_MCA_rmaps_base_oversubscribe", "1"),
        ] {
            cmd.env(k, v);
        }
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(dir.0.join("server.log"))
            .unwrap();
        let mut child = cmd.stdout(Stdio::piped()).stderr(log).spawn().unwrap();
        // The server prints "listening on http://127.0.0.1:PORT" once it has bound; the
        // thread keeps reading so that later prints never meet a closed pipe.
        let stdout = child.stdout.take().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if let Some(i) = line.find("http://") {
                    let _ = tx.send(line[i..].trim().to_string());
                }
            }
        });
        let url = rx.recv_timeout(Duration::from_secs(30)).unwrap_or_else(|_| {
            let log = std::fs::read_to_string(dir.0.join("server.log")).unwrap_or_default();
            panic!("the server did not print its address in 30 s; log:\n{log}")
        });
        let token_file = dir.0.join("data").join("admin.token");
        Server { child, url, token_file, dir }
    }

    /// `myomesh --server URL --token-file ADMIN ARGS…`
    pub fn cli(&self, args: &[&str]) -> Output {
        let mut all = vec!["--server", &self.url, "--token-file"];
        let tf = self.token_file.to_str().unwrap();
        all.push(tf);
        all.extend_from_slice(args);
        myomesh(&all)
    }

    /// SIGKILL: the server gets no chance to clean up; its data dir is handed back.
    pub fn kill9(mut self) -> TempDir {
        let _ = self.child.kill();
        let _ = self.child.wait();
        std::mem::replace(&mut self.dir, TempDir(PathBuf::new()))
    }

    pub fn log(&self) -> String {
        std::fs::read_to_string(self.dir.0.join("server.log")).unwrap_or_default()
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = Command::new("kill").arg(self.child.id().to_string()).status();
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(10) {
            if matches!(self.child.try_wait(), Ok(Some(_))) {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Runs `myomesh` with no settings from this machine's environment or config file.
pub fn myomesh(args: &[&str]) -> Output {
    Command::new(bin("myomesh"))
        .args(args)
        .env_remove("MYOMESH_SERVER")
        .env_remove("MYOMESH_TOKEN")
        .env_remove("MYOMESH_TOKEN_FILE")
        .env("MYOMESH_CONFIG", "/nonexistent/myomesh.toml")
        .output()
        .unwrap()
}

pub fn code(o: &Output) -> i32 {
    o.status.code().unwrap_or(-1)
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn json<T: serde::de::DeserializeOwned>(o: &Output) -> T {
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| {
        panic!("stdout is not the JSON expected ({e}):\n{}\nstderr:\n{}", stdout(o), stderr(o))
    })
}

fn ok(o: &Output) -> &Output {
    assert_eq!(code(o), 0, "stdout:\n{}\nstderr:\n{}", stdout(o), stderr(o));
    o
}

/// A generated fusiform muscle (z from 0 to 300) in `dir`.
pub fn muscle(dir: &Path) -> PathBuf {
    let p = dir.join("muscle.stl");
    let o = Command::new(bin("myomesh-worker"))
        .args(["synth", "--shape", "fusiform", "--out"])
        .arg(&p)
        .output()
        .unwrap();
    assert!(o.status.success(), "synth: {}", String::from_utf8_lossy(&o.stderr));
    p
}

#[test]
fn every_command_and_its_exit_code() {
    let s = Server::start(None);
    let stl = muscle(&s.dir.0);
    let stl = stl.to_str().unwrap();

    let up: SurfaceInfo = json(ok(&s.cli(&["--json", "upload", stl])));
    assert!(up.closed && up.triangles > 1000, "{up:?}");
    assert!(stdout(ok(&s.cli(&["upload", stl]))).contains(&up.id));

    // Dry run: the estimate of a parallel job, nothing stored.
    let o =
        s.cli(&["--json", "submit", stl, "--dry-run", "--algorithm", "parallel", "--level", "1"]);
    let d: DryRun = json(ok(&o));
    assert_eq!(d.estimate.ranks, 8);
    assert_eq!(d.spec.surface, up.id);

    // Submit without waiting; the same Idempotency-Key gives the same job.
    let submit = [
        "--json",
        "submit",
        stl,
        "--grid",
        "7",
        "--points-per-ring",
        "24",
        "--idempotency-key",
        "k1",
    ];
    let job: JobInfo = json(ok(&s.cli(&submit)));
    assert_eq!((job.state, job.spec.mesh.grid), (JobState::Queued, 7));
    let again: JobInfo = json(ok(&s.cli(&submit)));
    assert_eq!(again.id, job.id);
    assert_eq!(
        stdout(ok(&s.cli(&["submit", stl]))).lines().count(),
        1,
        "plain submit prints the id"
    );

    let st: JobInfo = json(ok(&s.cli(&["--json", "status", &job.id])));
    assert_eq!(st.id, job.id);
    assert!(stdout(ok(&s.cli(&["status", &job.id]))).contains("queued"));
    let list: JobList = json(ok(&s.cli(&["--json", "list", "--state", "queued"])));
    assert!(list.jobs.iter().any(|j| j.id == job.id) && list.jobs.len() >= 2);
    assert!(stdout(ok(&s.cli(&["list"]))).contains(&job.id));

    // Cancel, then cancel again (409 conflict: exit 1); watch a cancelled job (exit 1).
    let c: JobInfo = json(ok(&s.cli(&["--json", "cancel", &job.id])));
    assert_eq!(c.state, JobState::Cancelled);
    let o = s.cli(&["cancel", &job.id]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    let o = s.cli(&["--json", "watch", &job.id]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    let last = stdout(&o).lines().last().unwrap_or_default().to_string();
    assert!(last.contains("\"cancelled\""), "watch --json prints events as JSON lines: {last}");
    let list: JobList = json(ok(&s.cli(&["--json", "list", "--state", "cancelled"])));
    assert_eq!(list.jobs.len(), 1);
    let o =
        s.cli(&["--json", "download", &job.id, "--out", s.dir.0.join("none").to_str().unwrap()]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));

    refusals(&s, stl);
}

/// Every refusal: one line on stderr naming the code (and the field, value and range), a
/// JSON error on stdout with --json, exit 1 for refused input, 2 for usage, 3 unreachable.
fn refusals(s: &Server, stl: &str) {
    let o = s.cli(&["status", "no-such-job"]);
    assert_eq!(code(&o), 1);
    assert!(stderr(&o).contains("not_found"), "{}", stderr(&o));
    assert_eq!(stderr(&o).lines().count(), 1, "one line: {}", stderr(&o));

    let o = myomesh(&["--server", &s.url, "--token", "wrong", "--json", "list"]);
    assert_eq!(code(&o), 1);
    assert!(stderr(&o).contains("unauthorized"), "{}", stderr(&o));
    let e: serde_json::Value = json(&o);
    assert_eq!(
        (e["status"].as_u64(), e["error"]["code"].as_str()),
        (Some(401), Some("unauthorized"))
    );

    // Out of range: refused before the upload, with the field, value and range.
    let o = s.cli(&["submit", stl, "--grid", "2"]);
    assert_eq!(code(&o), 1);
    assert!(stderr(&o).contains("mesh.grid = 2: an integer in [3, 2001]"), "{}", stderr(&o));
    // Too large for any pool (8^3 ranks): refused by the server, 422 too_large.
    let o = s.cli(&["--json", "submit", stl, "--algorithm", "parallel", "--level", "3"]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    let e: serde_json::Value = json(&o);
    assert_eq!(
        (e["status"].as_u64(), e["error"]["code"].as_str()),
        (Some(422), Some("too_large")),
        "{e}"
    );
    assert!(stderr(&o).contains("too_large"), "{}", stderr(&o));
    // A spec file with an unknown field.
    let spec = s.dir.0.join("bad.json");
    std::fs::write(&spec, r#"{"surface": "x", "mesh": {"gird": 7}}"#).unwrap();
    let o = s.cli(&["submit", stl, "--spec", spec.to_str().unwrap()]);
    assert_eq!(code(&o), 1);
    assert!(stderr(&o).contains("gird"), "{}", stderr(&o));
    // Not an STL: the server's invalid_stl.
    let junk = s.dir.0.join("junk.stl");
    std::fs::write(&junk, "not an stl at all").unwrap();
    let o = s.cli(&["upload", junk.to_str().unwrap()]);
    assert_eq!(code(&o), 1);
    assert!(stderr(&o).contains("HTTP 400"), "{}", stderr(&o));

    // Usage: bad flags, no token, a missing file.
    assert_eq!(code(&s.cli(&["submit"])), 2);
    assert_eq!(code(&myomesh(&["--server", &s.url, "list"])), 2);
    assert_eq!(code(&s.cli(&["submit", "/nonexistent.stl"])), 2);
    assert_eq!(code(&s.cli(&["list", "--state", "sleeping"])), 2);
    // Unreachable: exit 3.
    let o = myomesh(&["--server", "http://127.0.0.1:1", "--token", "t", "list"]);
    assert_eq!(code(&o), 3);
    assert!(stderr(&o).contains("cannot reach"), "{}", stderr(&o));
}

#[test]
fn settings_come_from_the_environment_and_the_config_file() {
    let s = Server::start(None);
    let run = |envs: &[(&str, &str)]| {
        let mut c = Command::new(bin("myomesh"));
        c.args(["--json", "list"])
            .env_remove("MYOMESH_SERVER")
            .env_remove("MYOMESH_TOKEN")
            .env_remove("MYOMESH_TOKEN_FILE")
            .env("MYOMESH_CONFIG", "/nonexistent/myomesh.toml");
        for (k, v) in envs {
            c.env(k, v);
        }
        c.output().unwrap()
    };
    let tf = s.token_file.to_str().unwrap();
    ok(&run(&[("MYOMESH_SERVER", &s.url), ("MYOMESH_TOKEN_FILE", tf)]));
    let token = std::fs::read_to_string(&s.token_file).unwrap();
    ok(&run(&[("MYOMESH_SERVER", &s.url), ("MYOMESH_TOKEN", token.trim())]));
    let cfg = s.dir.0.join("config.toml");
    std::fs::write(&cfg, format!("server = \"{}\"\ntoken_file = \"{tf}\"\n", s.url)).unwrap();
    ok(&run(&[("MYOMESH_CONFIG", cfg.to_str().unwrap())]));
    // The environment wins over the config file.
    let o = run(&[("MYOMESH_CONFIG", cfg.to_str().unwrap()), ("MYOMESH_TOKEN", "wrong")]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
}

/// A JSON report without its timings (`seconds`, `stage_seconds`).
fn untimed(bytes: &[u8]) -> serde_json::Value {
    fn strip(v: &mut serde_json::Value) {
        if let Some(m) = v.as_object_mut() {
            m.retain(|k, _| k != "seconds" && k != "stage_seconds");
            m.values_mut().for_each(strip);
        } else if let Some(a) = v.as_array_mut() {
            a.iter_mut().for_each(strip);
        }
    }
    let mut v = serde_json::from_slice(bytes).unwrap();
    strip(&mut v);
    v
}

#[test]
fn submit_wait_downloads_what_the_worker_writes() {
    let help = Command::new(bin("myomesh-worker")).args(["pool", "--help"]).output().unwrap();
    assert!(help.status.success(), "myomesh-worker has no pool command: build the workspace");
    let s = Server::start(Some(1));
    let stl = muscle(&s.dir.0);
    let out = s.dir.0.join("results");
    let job_args = ["--fibers", "9", "--fine", "1", "--timestamp", "1700000000"];
    let mut args = vec!["--json", "submit", stl.to_str().unwrap(), "--wait", "--out"];
    args.push(out.to_str().unwrap());
    args.extend_from_slice(&job_args);
    let o = s.cli(&args);
    assert_eq!(
        code(&o),
        0,
        "stdout:\n{}\nstderr:\n{}\nserver log:\n{}",
        stdout(&o),
        stderr(&o),
        s.log()
    );
    let r: serde_json::Value = json(&o);
    let job: JobInfo = serde_json::from_value(r["job"].clone()).unwrap();
    assert_eq!(job.state, JobState::Succeeded);
    let downloads = r["downloads"].as_array().unwrap();
    assert_eq!(downloads.len(), job.artifacts.len());
    assert!(out.join("9x9fibers.bin").exists(), "{r}");
    let fibers = myomesh_proto::fibers::FiberFile::read(&out.join("9x9fibers.bin")).unwrap();
    assert_eq!(fibers.header.n_fibers(), 81);

    // The same spec through `myomesh-worker run`: the same bytes.
    let mut spec = job.spec.clone();
    spec.surface = stl.to_str().unwrap().to_string();
    let spec_path = s.dir.0.join("spec.json");
    std::fs::write(&spec_path, spec.to_json()).unwrap();
    let local = s.dir.0.join("local");
    let o = Command::new(bin("myomesh-worker"))
        .args(["-q", "run"])
        .arg(&spec_path)
        .arg("--out")
        .arg(&local)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for a in &job.artifacts {
        let served = std::fs::read(out.join(&a.name)).unwrap();
        let here = std::fs::read(local.join(&a.name)).unwrap();
        if a.name.ends_with(".json") {
            // Reports carry wall-clock timings; everything else must agree.
            assert_eq!(untimed(&served), untimed(&here), "{} differs", a.name);
        } else {
            assert!(served == here, "{} differs from myomesh-worker run's", a.name);
        }
    }

    // download (one by name, then all again) and watch on the finished job.
    let again = s.dir.0.join("again");
    let o =
        s.cli(&["download", &job.id, "--out", again.to_str().unwrap(), "--name", "9x9fibers.bin"]);
    assert!(stdout(ok(&o)).contains("9x9fibers.bin"));
    assert_eq!(std::fs::read_dir(&again).unwrap().count(), 1);
    let o = s.cli(&["--json", "download", &job.id, "--out", again.to_str().unwrap()]);
    let r: serde_json::Value = json(ok(&o));
    assert_eq!(r["downloads"].as_array().unwrap().len(), job.artifacts.len());
    let o = s.cli(&["download", &job.id, "--name", "nope.bin"]);
    assert_eq!(code(&o), 1);
    let o = s.cli(&["watch", &job.id]);
    assert!(stderr(ok(&o)).contains("succeeded"), "{}", stderr(&o));
}
