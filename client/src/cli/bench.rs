//! `myomesh bench-load`: a bounded load test of a running server, on loopback only.
//!
//! 1. Optionally starts `myomesh-server` itself (beside this binary) with a temporary data
//!    directory and a local pool, so that its pid is known for the peak RSS.
//! 2. Keeps the pool busy: uploads `--stl` and submits `--busy-jobs` fiber jobs.
//! 3. For `--seconds`: `--clients` tasks poll `GET /v1/jobs/{id}` back to back and `--sse`
//!    tasks follow the job's event stream; prints requests/s and p50/p99/max latency.
//! 4. Times a `--upload-mb` upload (a generated closed binary STL) and the download of the
//!    largest artifact of the busy job, and prints the server's VmHWM after every phase.

use crate::settings::Connection;
use anyhow::{Context, Result, bail};
use clap::Args;
use myomesh_client::{Client, Params};
use myomesh_proto::api::{JobInfo, JobState};
use myomesh_proto::spec::{FiberSpec, JobSpec};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Concurrent status pollers.
    #[arg(long, default_value_t = 200)]
    clients: usize,
    /// Concurrent SSE subscribers.
    #[arg(long, default_value_t = 50)]
    sse: usize,
    /// Length of the polling phase.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Each poller's period, ms (a client polling ten times a second); 0: back to back, which
    /// measures saturation throughput (latency is then concurrency / throughput).
    #[arg(long, default_value_t = 100)]
    interval_ms: u64,
    /// The server's pid, for its peak RSS (VmHWM in /proc/PID/status).
    #[arg(long)]
    server_pid: Option<u32>,
    /// Start myomesh-server (the one beside this binary) on a free loopback port with a
    /// temporary data dir and `--local-pool N`; --server and the token are then not needed.
    #[arg(long, value_name = "N")]
    pub start_server: Option<usize>,
    /// A muscle surface for the jobs that keep the pool busy.
    #[arg(long)]
    stl: Option<PathBuf>,
    /// Poll this existing job instead of submitting busy jobs.
    #[arg(long)]
    job: Option<String>,
    /// Fiber jobs submitted to keep the pool busy.
    #[arg(long, default_value_t = 3)]
    busy_jobs: usize,
    /// N of the busy jobs' fibers (65 with --fine 3: a ~150 MB fiber file to download).
    #[arg(long, default_value_t = 65)]
    fibers: usize,
    #[arg(long, default_value_t = 3)]
    fine: usize,
    /// Size of the generated STL upload, MB (0: skip).
    #[arg(long, default_value_t = 100)]
    upload_mb: u64,
}

/// A server this benchmark started; stopped (SIGTERM, then SIGKILL) when dropped.
struct OwnServer {
    child: std::process::Child,
    data: PathBuf,
}

impl Drop for OwnServer {
    fn drop(&mut self) {
        let _ = std::process::Command::new("kill").arg(self.child.id().to_string()).status();
        for _ in 0..50 {
            if matches!(self.child.try_wait(), Ok(Some(_))) {
                break;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.data);
    }
}

pub async fn run(conn: Option<Connection>, args: BenchArgs, json: bool) -> Result<u8> {
    let (own, conn) = match args.start_server {
        Some(pool) => {
            let (own, conn) = start_server(pool).await?;
            (Some(own), conn)
        }
        None => (None, conn.context("bench-load needs --server and a token, or --start-server N")?),
    };
    check_loopback(&conn.server)?;
    let pid = args.server_pid.or(own.as_ref().map(|o| o.child.id()));
    let params = Params { max_idle_per_host: args.clients + args.sse + 8, ..Params::default() };
    let client = Client::with_params(&conn.server, &conn.token, &params)?;
    let mut report = serde_json::Map::new();
    let rss = |phase: &str, report: &mut serde_json::Map<String, serde_json::Value>| {
        if let Some(kb) = pid.and_then(vm_hwm_kb) {
            eprintln!("server peak RSS after {phase}: {:.1} MiB", kb as f64 / 1024.0);
            report.insert(format!("server_vmhwm_kib_after_{phase}"), kb.into());
        }
    };
    rss("start", &mut report);

    let jobs = busy_jobs(&client, &args).await?;
    let target = jobs.first().cloned().context("no job to poll")?;
    let pace = match args.interval_ms {
        0 => "back to back".to_string(),
        ms => format!("every {ms} ms"),
    };
    eprintln!(
        "polling job {target} with {} clients ({pace}) and {} SSE subscribers for {} s",
        args.clients, args.sse, args.seconds
    );
    let load = load_phase(&client, &target, &args).await;
    eprintln!(
        "status: {} requests in {:.1} s = {:.0} req/s, p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms, \
         {} errors; SSE: {} streams opened, {} events",
        load.requests,
        load.seconds,
        load.requests as f64 / load.seconds,
        load.p50_ms,
        load.p99_ms,
        load.max_ms,
        load.errors,
        load.sse_streams,
        load.sse_events
    );
    let busy = client.get_job(&target).await.map(|j| j.state.name()).unwrap_or("?");
    eprintln!("job {target} was {busy} at the end of the polling phase");
    report.insert("load".into(), serde_json::to_value(&load)?);
    report.insert("interval_ms".into(), args.interval_ms.into());
    rss("load", &mut report);

    if args.upload_mb > 0 {
        let t = upload_phase(&client, args.upload_mb).await?;
        report.insert("upload".into(), t);
        rss("upload", &mut report);
    }
    if args.job.is_none() {
        if let Some(t) = download_phase(&client, &target).await? {
            report.insert("download".into(), t);
            rss("download", &mut report);
        }
        for j in &jobs[1..] {
            let _ = client.cancel_job(j).await;
        }
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    }
    let verdict = if load.p99_ms < 20.0 { "met" } else { "MISSED" };
    eprintln!("p99 target (< 20 ms): {verdict}");
    drop(own);
    Ok(0)
}

fn check_loopback(url: &str) -> Result<()> {
    let host = url.trim_start_matches("http://").split(['/', ':']).next().unwrap_or("");
    let host = if url.trim_start_matches("http://").starts_with('[') { "[::1]" } else { host };
    if !matches!(host, "127.0.0.1" | "localhost" | "[::1]") {
        bail!("bench-load runs against loopback servers only (got {url})");
    }
    Ok(())
}

/// Peak resident set size of a process, KiB (`VmHWM` in /proc/PID/status).
fn vm_hwm_kb(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

async fn start_server(pool: usize) -> Result<(OwnServer, Connection)> {
    let exe = std::env::current_exe()?;
    let bin = exe.with_file_name("myomesh-server");
    if !bin.exists() {
        bail!("{} not found: cargo build --release -p myomesh-server", bin.display());
    }
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let data = std::env::temp_dir().join(format!("myomesh-bench-{}-{port}", std::process::id()));
    std::fs::create_dir_all(&data)?;
    let log = std::fs::File::create(data.join("server.log"))?;
    let child = std::process::Command::new(&bin)
        .args(["--listen", &format!("127.0.0.1:{port}"), "--data"])
        .arg(&data)
        .args(["--local-pool", &pool.to_string()])
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting {}", bin.display()))?;
    let own = OwnServer { child, data: data.clone() };
    let server = format!("http://127.0.0.1:{port}");
    let probe = Client::new(&server, "none")?;
    let token_file = data.join("admin.token");
    for _ in 0..300 {
        if probe.healthz().await.is_ok() && token_file.exists() {
            let token = std::fs::read_to_string(&token_file)?.trim().to_string();
            eprintln!("started {} on {server} (pid {})", bin.display(), own.child.id());
            return Ok((own, Connection { server, token }));
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    bail!("the server did not become healthy in 30 s (log: {}/server.log)", data.display())
}

async fn busy_jobs(client: &Client, args: &BenchArgs) -> Result<Vec<String>> {
    if let Some(j) = &args.job {
        return Ok(vec![j.clone()]);
    }
    let stl = args.stl.as_ref().context("bench-load needs --stl FILE (or --job JOB) to poll")?;
    let surface = client.upload_surface(stl).await?;
    let mut ids = Vec::new();
    for _ in 0..args.busy_jobs.max(1) {
        let mut spec = JobSpec::new(&surface.id);
        spec.fibers =
            Some(FiberSpec { fibers: args.fibers, fine: args.fine, ..FiberSpec::default() });
        ids.push(client.submit_job(&spec, None).await?.id);
    }
    // Wait (bounded) until the first job runs, so the pool is busy while we poll.
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(60) {
        let j = client.get_job(&ids[0]).await?;
        if j.state != JobState::Queued {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    Ok(ids)
}

#[derive(Debug, serde::Serialize)]
struct Load {
    requests: u64,
    errors: u64,
    seconds: f64,
    requests_per_second: f64,
    p50_ms: f64,
    p99_ms: f64,
    max_ms: f64,
    sse_streams: u64,
    sse_events: u64,
}

async fn load_phase(client: &Client, job: &str, args: &BenchArgs) -> Load {
    let deadline = Instant::now() + Duration::from_secs_f64(args.seconds.clamp(0.5, 120.0));
    let errors = Arc::new(AtomicU64::new(0));
    let sse_events = Arc::new(AtomicU64::new(0));
    let sse_streams = Arc::new(AtomicU64::new(0));
    let mut sse = Vec::new();
    for _ in 0..args.sse {
        let (c, job) = (client.clone(), job.to_string());
        let (n, s) = (sse_events.clone(), sse_streams.clone());
        sse.push(tokio::spawn(async move {
            // Re-subscribe from the start whenever a stream ends, until the deadline.
            while Instant::now() < deadline {
                let mut stream = c.events(&job, None);
                s.fetch_add(1, Ordering::Relaxed);
                while let Ok(Some(_)) =
                    tokio::time::timeout_at(deadline.into(), stream.next()).await
                {
                    n.fetch_add(1, Ordering::Relaxed);
                }
                // The job ended: subscribe again (a full replay) a second later.
                tokio::time::sleep_until(
                    deadline.min(Instant::now() + Duration::from_secs(1)).into(),
                )
                .await;
            }
        }));
    }
    let start = Instant::now();
    let mut pollers = Vec::new();
    let period = Duration::from_millis(args.interval_ms);
    for i in 0..args.clients {
        let (c, job, errors) = (client.clone(), job.to_string(), errors.clone());
        // Staggered starts, so that the pollers do not fire in lockstep.
        let offset = period.mul_f64(i as f64 / args.clients.max(1) as f64);
        pollers.push(tokio::spawn(async move {
            let mut lat = Vec::with_capacity(4096);
            let mut next = Instant::now() + offset;
            tokio::time::sleep_until(next.into()).await;
            while Instant::now() < deadline {
                let t = Instant::now();
                match c.get_job(&job).await {
                    Ok(_) => lat.push(t.elapsed().as_secs_f64() * 1e3),
                    Err(_) => {
                        errors.fetch_add(1, Ordering::Relaxed);
                    }
                }
                if !period.is_zero() {
                    next += period;
                    tokio::time::sleep_until(next.max(Instant::now()).into()).await;
                }
            }
            lat
        }));
    }
    let mut all: Vec<f64> = Vec::new();
    for p in pollers {
        all.extend(p.await.unwrap_or_default());
    }
    let seconds = start.elapsed().as_secs_f64();
    for s in sse {
        let _ = s.await;
    }
    all.sort_by(|a, b| a.total_cmp(b));
    let q =
        |p: f64| if all.is_empty() { f64::NAN } else { all[((all.len() - 1) as f64 * p) as usize] };
    Load {
        requests: all.len() as u64,
        errors: errors.load(Ordering::Relaxed),
        seconds,
        requests_per_second: all.len() as f64 / seconds,
        p50_ms: q(0.50),
        p99_ms: q(0.99),
        max_ms: q(1.0),
        sse_streams: sse_streams.load(Ordering::Relaxed),
        sse_events: sse_events.load(Ordering::Relaxed),
    }
}

/// A closed tube along z (radius 20, z in 0..300), as binary STL of about `mb` MB.
fn write_tube_stl(path: &Path, mb: u64) -> Result<u64> {
    let triangles = (mb * 1_000_000).saturating_sub(84) / 50;
    // 2·around·along side triangles + 2·around cap triangles.
    let around = 512usize;
    let along = ((triangles as usize) / (2 * around)).max(2);
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    w.write_all(&[0u8; 80])?;
    let n = 2 * around * along + 2 * around;
    w.write_all(&(n as u32).to_le_bytes())?;
    let p = |i: usize, k: usize| {
        let a = std::f64::consts::TAU * (i % around) as f64 / around as f64;
        [20.0 * a.cos(), 20.0 * a.sin(), 300.0 * k as f64 / along as f64]
    };
    let mut tri = |a: [f64; 3], b: [f64; 3], c: [f64; 3]| -> std::io::Result<()> {
        w.write_all(&[0u8; 12])?;
        for v in [a, b, c] {
            for x in v {
                w.write_all(&(x as f32).to_le_bytes())?;
            }
        }
        w.write_all(&[0u8; 2])
    };
    for k in 0..along {
        for i in 0..around {
            tri(p(i, k), p(i + 1, k), p(i + 1, k + 1))?;
            tri(p(i, k), p(i + 1, k + 1), p(i, k + 1))?;
        }
    }
    for i in 0..around {
        tri([0.0, 0.0, 0.0], p(i + 1, 0), p(i, 0))?;
        tri([0.0, 0.0, 300.0], p(i, along), p(i + 1, along))?;
    }
    w.into_inner().map_err(|e| e.into_error())?.sync_all()?;
    Ok(std::fs::metadata(path)?.len())
}

async fn upload_phase(client: &Client, mb: u64) -> Result<serde_json::Value> {
    let path = std::env::temp_dir().join(format!("myomesh-bench-{}.stl", std::process::id()));
    let bytes = write_tube_stl(&path, mb)?;
    let t = Instant::now();
    let r = client.upload_surface(&path).await;
    let secs = t.elapsed().as_secs_f64();
    let _ = std::fs::remove_file(&path);
    let mbs = bytes as f64 / 1e6 / secs;
    let outcome = match &r {
        Ok(s) => format!("accepted as {} ({} triangles)", s.id, s.triangles),
        Err(e) => format!("refused: {e}"),
    };
    eprintln!("upload: {:.1} MB in {secs:.2} s = {mbs:.0} MB/s, {outcome}", bytes as f64 / 1e6);
    Ok(serde_json::json!({ "bytes": bytes, "seconds": secs, "mb_per_s": mbs, "outcome": outcome }))
}

async fn download_phase(client: &Client, job: &str) -> Result<Option<serde_json::Value>> {
    let t0 = Instant::now();
    let mut info: JobInfo = client.get_job(job).await?;
    while !info.state.is_final() && t0.elapsed() < Duration::from_secs(600) {
        tokio::time::sleep(Duration::from_millis(500)).await;
        info = client.get_job(job).await?;
    }
    let Some(a) = info.artifacts.iter().max_by_key(|a| a.bytes) else {
        eprintln!("download: job {job} ended {} without artifacts; skipped", info.state.name());
        return Ok(None);
    };
    let dir = std::env::temp_dir().join(format!("myomesh-bench-dl-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let t = Instant::now();
    let d = client.download_artifact(job, &a.name, &dir.join(&a.name), Some(&a.sha256)).await;
    let secs = t.elapsed().as_secs_f64();
    let _ = std::fs::remove_dir_all(&dir);
    let d = d?;
    let mbs = d.bytes as f64 / 1e6 / secs;
    eprintln!(
        "download: {} {:.1} MB in {secs:.2} s = {mbs:.0} MB/s, sha256 checked",
        a.name,
        d.bytes as f64 / 1e6
    );
    Ok(Some(
        serde_json::json!({ "name": a.name, "bytes": d.bytes, "seconds": secs, "mb_per_s": mbs }),
    ))
}
