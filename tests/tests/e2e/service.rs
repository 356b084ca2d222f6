//! The service end to end: the real `myomesh-server` binary on a loopback port with a temporary
//! data directory, real pools under `mpirun --oversubscribe -n 2`, jobs through the client
//! library and the `myomesh` CLI. Every artifact is read back with the `proto` readers and
//! compared byte for byte with `myomesh-worker run` on the job's resolved spec (the server fixes
//! `output.timestamp`; only the timings inside `quality.json` may differ).
//!
//! Fault tests: a pool's `mpirun` SIGKILLed mid-job (the job is requeued and a new pool finishes
//! it), the server SIGKILLed mid-job and restarted on the same data and port (nothing that was
//! acknowledged is lost, the pool carries on), a cancelled job (the pool is free again within
//! seconds). Binaries are taken from beside this test executable (`target/release`):
//! `cargo test --release --workspace` builds them first.

use myomesh_client::Client;
use myomesh_proto::api::{EventKind, FailureKind, JobEvent, JobInfo, JobState};
use myomesh_proto::fibers::FiberFile;
use myomesh_proto::spec::{FiberSpec, JobSpec};
use myomesh_tests::Scratch;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const USER: &str = "e2e-user-token-5b1f0c77";
const WORKER: &str = "e2e-worker-token-93a4de01";

/// A binary of the workspace, next to the test executable (`target/release/deps/..`).
fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe.parent().and_then(Path::parent).expect("target/release");
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} is missing: build the workspace binaries first (`cargo build --release`; \
         `cargo test --release --workspace` does it)",
        path.display()
    );
    path
}

/// A child process that is SIGKILLed (and reaped) when dropped.
struct Proc(Child);

impl Proc {
    fn spawn(cmd: &mut Command, log: &Path) -> Proc {
        let out = std::fs::File::create(log).expect("log file");
        let err = out.try_clone().expect("log file");
        // Its own process group: the test harness's signals are not its business.
        let child = cmd.stdout(out).stderr(err).stdin(Stdio::null()).process_group(0).spawn();
        Proc(child.unwrap_or_else(|e| panic!("cannot start {cmd:?}: {e}")))
    }
    fn kill(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Timings of a test service: short leases so that a lost pool is noticed within seconds.
struct Timing {
    lease_seconds: f64,
}

/// One server (restartable on its port and data) and its pools.
struct Service {
    dir: Scratch,
    port: u16,
    server: Option<Proc>,
    pools: Vec<Proc>,
    rt: tokio::runtime::Runtime,
    client: Client,
    starts: usize,
}

impl Service {
    fn start(label: &str, timing: Timing) -> Service {
        let dir = Scratch::new(&format!("service-{label}"));
        let config = format!(
            "lease_seconds = {}\nheartbeat_seconds = 0.5\nsweep_seconds = 0.2\nmax_attempts = 4\n\
             max_lease_wait_seconds = 2.0\n\
             [[tokens]]\nname = \"alice\"\nrole = \"user\"\ntoken = \"{USER}\"\n\
             [[tokens]]\nname = \"pools\"\nrole = \"worker\"\ntoken = \"{WORKER}\"\n",
            timing.lease_seconds
        );
        std::fs::write(dir.path().join("config.toml"), config).unwrap();
        std::fs::write(dir.path().join("user.token"), USER).unwrap();
        std::fs::write(dir.path().join("worker.token"), WORKER).unwrap();
        std::fs::create_dir_all(dir.path().join("work")).unwrap();
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        let url = format!("http://127.0.0.1:{port}");
        let client = rt.block_on(async { Client::new(&url, USER) }).unwrap();
        let mut s = Service { dir, port, server: None, pools: Vec::new(), rt, client, starts: 0 };
        s.start_server();
        s
    }

    fn url(&self) -> String {
        format!("http://127.0.0.1:{}", self.port)
    }

    /// Starts the server (again) on the same port and data, and waits until it is healthy.
    fn start_server(&mut self) {
        self.starts += 1;
        let d = self.dir.path();
        let mut cmd = Command::new(bin("myomesh-server"));
        cmd.arg("--listen").arg(format!("127.0.0.1:{}", self.port));
        cmd.arg("--data").arg(d.join("data")).arg("--config").arg(d.join("config.toml"));
        let log = d.join(format!("server-{}.log", self.starts));
        self.server = Some(Proc::spawn(&mut cmd, &log));
        let t0 = Instant::now();
        while self.rt.block_on(self.client.healthz()).is_err() {
            let exited = self.server.as_mut().and_then(|p| p.0.try_wait().ok().flatten());
            assert!(exited.is_none(), "the server exited ({exited:?}):{}", self.log());
            assert!(t0.elapsed() < Duration::from_secs(20), "server not healthy: {}", self.log());
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn kill_server(&mut self) {
        self.server.take().expect("a running server").kill();
    }

    /// A pool of 2 ranks under mpirun.
    fn start_pool(&mut self) {
        let d = self.dir.path();
        assert!(
            Command::new("mpirun").arg("--version").output().is_ok_and(|o| o.status.success()),
            "mpirun (Open MPI) is needed for the service tests"
        );
        let mut cmd = Command::new("mpirun");
        cmd.args(["--oversubscribe", "-n", "2"]).arg(bin("myomesh-worker")).arg("pool");
        cmd.arg("--server").arg(self.url()).arg("--token-file").arg(d.join("worker.token"));
        cmd.args(["--poll-seconds", "2"]).arg("--work-dir").arg(d.join("work"));
        cmd.env("OMPI_ALLOW_RUN_AS_ROOT", "1").env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1");
        cmd.env("OMPI_MCA_rmaps_base_oversubscribe", "1").env("TMPDIR", d.join("work"));
        let log = d.join(format!("pool-{}.log", self.pools.len()));
        self.pools.push(Proc::spawn(&mut cmd, &log));
    }

    /// SIGKILL to the pool's mpirun (its ranks die with it).
    fn kill_pool(&mut self, i: usize) {
        self.pools[i].kill();
    }

    /// The server's and the pools' logs, for failure messages.
    fn log(&self) -> String {
        let mut s = String::new();
        for e in std::fs::read_dir(self.dir.path()).unwrap().flatten() {
            let p = e.path();
            if p.extension().is_some_and(|x| x == "log") {
                let text = std::fs::read_to_string(&p).unwrap_or_default();
                let tail: Vec<&str> = text.lines().rev().take(25).collect();
                s.push_str(&format!("\n== {} ==\n", p.display()));
                s.extend(tail.into_iter().rev().map(|l| format!("{l}\n")));
            }
        }
        s
    }

    /// A generated fusiform muscle (z ∈ [0, 200]), uploaded: (surface id, local file).
    fn upload_muscle(&self) -> (String, PathBuf) {
        let path = self.dir.path().join("muscle.stl");
        let tris = myomesh_worker::synth::MuscleShape::fusiform()
            .triangles(myomesh_worker::synth::Resolution { around: 96, along: 120 });
        myomesh_proto::stl::write_stl_file(&path, &tris, myomesh_proto::stl::StlFormat::Binary)
            .unwrap();
        let info = self.rt.block_on(self.client.upload_surface(&path)).unwrap();
        (info.id, path)
    }

    fn submit(&self, spec: &JobSpec) -> JobInfo {
        self.rt.block_on(self.client.submit_job(spec, None)).unwrap()
    }

    fn job(&self, id: &str) -> JobInfo {
        self.rt.block_on(self.client.get_job(id)).unwrap()
    }

    /// Polls the job until `done` holds (panics with the logs after `limit`).
    fn wait(&self, id: &str, limit: Duration, done: impl Fn(&JobInfo) -> bool) -> JobInfo {
        let t0 = Instant::now();
        loop {
            if let Ok(j) = self.rt.block_on(self.client.get_job(id)) {
                if done(&j) {
                    return j;
                }
                assert!(
                    t0.elapsed() < limit,
                    "job {id} still {:?} ({:?}) after {limit:?}:{}",
                    j.state,
                    j.error,
                    self.log()
                );
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Every event of the job from the start, following the SSE stream until the final one.
    fn follow(&self, id: &str, limit: Duration) -> Vec<JobEvent> {
        self.rt.block_on(async {
            let mut stream = self.client.events(id, None);
            let mut events = Vec::new();
            let deadline = tokio::time::Instant::now() + limit;
            while let Ok(Some(e)) = tokio::time::timeout_at(deadline, stream.next()).await {
                events.push(e.unwrap());
            }
            events
        })
    }

    /// The events there are now: the stream's replay, read for at most a second (or until
    /// 300 ms pass without one).
    fn events_so_far(&self, id: &str) -> Vec<JobEvent> {
        self.rt.block_on(async {
            let mut stream = self.client.events(id, None);
            let mut events = Vec::new();
            let deadline = tokio::time::Instant::now() + Duration::from_secs(1);
            let quiet = Duration::from_millis(300);
            while tokio::time::Instant::now() < deadline {
                match tokio::time::timeout(quiet, stream.next()).await {
                    Ok(Some(e)) => events.push(e.unwrap()),
                    _ => break,
                }
            }
            events
        })
    }

    fn download(&self, job: &JobInfo, dir: &Path) {
        self.rt.block_on(self.client.download_all(job, dir)).unwrap();
    }
}

impl Drop for Service {
    fn drop(&mut self) {
        self.pools.clear();
        self.server = None;
        if std::thread::panicking() {
            eprintln!("{}", self.log());
        }
    }
}

/// The belly of the generated muscle, improved: the serial mesher's job.
fn mesh_spec(surface: &str) -> JobSpec {
    let mut spec = JobSpec::new(surface);
    spec.mesh.z_range = [10.0, 190.0];
    spec.mesh.improve = true;
    spec
}

/// Fibers (Alg. 2), 9 × 9; `step` sets the time (0.005: several seconds, slow enough to be
/// interrupted).
fn fiber_spec(surface: &str, step: f64) -> JobSpec {
    let mut spec = mesh_spec(surface);
    spec.fibers =
        Some(FiberSpec { z_range: [10.0, 190.0], fibers: 9, step, ..FiberSpec::default() });
    spec
}

/// `myomesh-worker run` on the job's resolved spec with the local copy of the surface.
fn local_run(job: &JobInfo, stl: &Path, out: &Path) {
    let mut spec = job.spec.clone();
    spec.surface = stl.to_string_lossy().into_owned();
    let spec_file = out.with_extension("json");
    std::fs::write(&spec_file, spec.to_json()).unwrap();
    let run = Command::new(bin("myomesh-worker"))
        .arg("--quiet")
        .arg("run")
        .arg(&spec_file)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "myomesh-worker run {} failed: {}",
        spec_file.display(),
        String::from_utf8_lossy(&run.stderr)
    );
}

/// The JSON without run times, which differ between any two runs.
fn without_timings(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(m) => {
            m.retain(|k, _| !k.contains("seconds"));
            m.values_mut().for_each(without_timings);
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(without_timings),
        _ => {}
    }
}

/// The downloaded artifacts equal the local run's files (the same names; the same bytes, or
/// for JSON reports the same content but for timings) and read back with the proto readers.
fn assert_same_as_local(job: &JobInfo, got: &Path, local: &Path) {
    let mut names: Vec<String> = job.artifacts.iter().map(|a| a.name.clone()).collect();
    let mut expected: Vec<String> = std::fs::read_dir(local)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    expected.sort();
    assert_eq!(names, expected, "artifact names of job {}", job.id);
    for name in &names {
        let (a, b) =
            (std::fs::read(got.join(name)).unwrap(), std::fs::read(local.join(name)).unwrap());
        if name.ends_with(".json") {
            let mut x: serde_json::Value = serde_json::from_slice(&a).unwrap();
            let mut y: serde_json::Value = serde_json::from_slice(&b).unwrap();
            without_timings(&mut x);
            without_timings(&mut y);
            assert_eq!(x, y, "{name} of job {}", job.id);
        } else {
            assert!(
                a == b,
                "{name} of job {} differs from the local run ({} vs {} bytes)",
                job.id,
                a.len(),
                b.len()
            );
        }
        if name.ends_with(".bin") {
            let f = FiberFile::read(&got.join(name)).unwrap();
            assert!(
                f.nx() >= 3 && f.n_points() >= 2,
                "{name}: {}×{}×{}",
                f.nx(),
                f.ny(),
                f.n_points()
            );
        }
    }
}

fn state_events(events: &[JobEvent]) -> Vec<JobState> {
    events
        .iter()
        .filter_map(|e| match &e.kind {
            EventKind::State { state, .. } => Some(*state),
            _ => None,
        })
        .collect()
}

#[test]
fn jobs_through_the_service_match_local_runs() {
    let mut s = Service::start("roundtrip", Timing { lease_seconds: 5.0 });
    s.start_pool();
    let (surface, stl) = s.upload_muscle();
    // A job the pipeline refuses (a z-range beyond the muscle's top) fails as the user's
    // error; the pool goes on with the next ones.
    let mut beyond = mesh_spec(&surface);
    beyond.mesh.z_range = [150.0, 400.0];
    let bad = s.submit(&beyond);
    let mesh = s.submit(&mesh_spec(&surface));
    let fibers = s.submit(&fiber_spec(&surface, 0.03));
    let limit = Duration::from_secs(60);
    let events = s.follow(&bad.id, limit);
    assert_eq!(state_events(&events).last(), Some(&JobState::Failed), "{events:?}");
    let bad = s.job(&bad.id);
    let err = bad.error.as_ref().expect("an error");
    assert_eq!(err.kind, FailureKind::UserError, "{err:?}");
    assert!(!err.code.is_empty() && err.message.contains("z-range"), "{err:?}");
    for id in [&mesh.id, &fibers.id] {
        let events = s.follow(id, limit);
        let ids: Vec<u64> = events.iter().map(|e| e.id).collect();
        assert_eq!(ids, (1..=ids.len() as u64).collect::<Vec<_>>(), "event ids count from 1");
        let states = state_events(&events);
        assert_eq!(states.first(), Some(&JobState::Queued));
        assert_eq!(states.last(), Some(&JobState::Succeeded), "{events:?}");
        let names: Vec<&str> = events.iter().map(|e| e.kind.name()).collect();
        for kind in ["stage_start", "stage_end", "progress", "artifact"] {
            assert!(names.contains(&kind), "no {kind} event in {names:?}");
        }
        let job = s.job(id);
        let (got, local) =
            (s.dir.path().join(format!("got-{id}")), s.dir.path().join(format!("local-{id}")));
        s.download(&job, &got);
        local_run(&job, &stl, &local);
        assert_same_as_local(&job, &got, &local);
    }
    // The same through the CLI, as scripts call it.
    let out = s.dir.path().join("cli-out");
    let status = Command::new(bin("myomesh"))
        .arg("--server")
        .arg(s.url())
        .arg("--token-file")
        .arg(s.dir.path().join("user.token"))
        .arg("submit")
        .arg(&stl)
        .arg("--wait")
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success(), "myomesh submit --wait failed:{}", s.log());
    let newest = s.rt.block_on(s.client.list_jobs(None, Some(1), None)).unwrap();
    let job = newest.jobs.into_iter().next().expect("the CLI's job");
    assert_eq!(job.state, JobState::Succeeded);
    let local = s.dir.path().join("cli-local");
    local_run(&job, &stl, &local);
    assert_same_as_local(&job, &out, &local);
}

#[test]
fn a_job_of_a_killed_pool_is_requeued_and_finished_by_a_new_pool() {
    let mut s = Service::start("killpool", Timing { lease_seconds: 2.0 });
    s.start_pool();
    let (surface, stl) = s.upload_muscle();
    let job = s.submit(&fiber_spec(&surface, 0.005));
    let limit = Duration::from_secs(40);
    s.wait(&job.id, limit, |j| j.state == JobState::Running && j.progress > 0.0);
    s.kill_pool(0);
    let t0 = Instant::now();
    let requeued = s.wait(&job.id, limit, |j| j.state == JobState::Queued);
    eprintln!("service: killed pool's job requeued after {:.2} s", t0.elapsed().as_secs_f64());
    assert_eq!(requeued.attempts, 1);
    s.start_pool();
    let done = s.wait(&job.id, Duration::from_secs(60), |j| j.state.is_final());
    assert_eq!(done.state, JobState::Succeeded, "{:?}", done.error);
    assert_eq!(done.attempts, 2);
    let (got, local) = (s.dir.path().join("got"), s.dir.path().join("local"));
    s.download(&done, &got);
    local_run(&done, &stl, &local);
    assert_same_as_local(&done, &got, &local);
}

#[test]
fn a_killed_server_restarts_without_losing_anything_acknowledged() {
    let mut s = Service::start("killserver", Timing { lease_seconds: 8.0 });
    s.start_pool();
    let (surface, stl) = s.upload_muscle();
    let first = s.submit(&mesh_spec(&surface));
    let limit = Duration::from_secs(40);
    let first = s.wait(&first.id, limit, |j| j.state.is_final());
    assert_eq!(first.state, JobState::Succeeded, "{:?}", first.error);
    let slow = s.submit(&fiber_spec(&surface, 0.005));
    s.wait(&slow.id, limit, |j| j.state == JobState::Running && j.progress > 0.0);
    let before = s.events_so_far(&slow.id);
    let first_events = s.events_so_far(&first.id);
    s.kill_server();
    std::thread::sleep(Duration::from_millis(500));
    s.start_server();
    // The surface, both jobs and every event acknowledged before the kill are still there.
    s.rt.block_on(s.client.get_surface(&surface)).unwrap();
    assert_eq!(s.events_so_far(&first.id), first_events);
    let done = s.wait(&slow.id, Duration::from_secs(60), |j| j.state.is_final());
    assert_eq!(done.state, JobState::Succeeded, "{:?}", done.error);
    // Back within the lease time: the pool kept its lease (re-attached), no second attempt.
    assert_eq!(done.attempts, 1, "the pool did not re-attach to its lease");
    let after = s.follow(&slow.id, limit);
    assert!(after.len() > before.len() && after[..before.len()] == before[..], "events lost");
    for job in [&first, &done] {
        let (got, local) = (
            s.dir.path().join(format!("got-{}", job.id)),
            s.dir.path().join(format!("local-{}", job.id)),
        );
        s.download(job, &got);
        local_run(job, &stl, &local);
        assert_same_as_local(job, &got, &local);
    }
}

#[test]
fn a_cancelled_job_frees_its_pool_within_seconds() {
    let mut s = Service::start("cancel", Timing { lease_seconds: 5.0 });
    s.start_pool();
    let (surface, _) = s.upload_muscle();
    let slow = s.submit(&fiber_spec(&surface, 0.005));
    let limit = Duration::from_secs(40);
    s.wait(&slow.id, limit, |j| j.state == JobState::Running);
    let t0 = Instant::now();
    let cancelled = s.rt.block_on(s.client.cancel_job(&slow.id)).unwrap();
    assert_eq!(cancelled.state, JobState::Cancelled);
    let next = s.submit(&mesh_spec(&surface));
    let next = s.wait(&next.id, limit, |j| j.state.is_final());
    assert_eq!(next.state, JobState::Succeeded, "{:?}", next.error);
    let freed = t0.elapsed();
    eprintln!("service: cancel → next job succeeded after {:.2} s", freed.as_secs_f64());
    assert!(freed < Duration::from_secs(15), "the pool took {freed:?} to take the next job");
    assert_eq!(s.job(&slow.id).state, JobState::Cancelled);
}
