//! `myomesh`: the command line client of the myomesh service.
//!
//! ```text
//! myomesh [--server URL] [--token TOKEN | --token-file FILE] [--json] COMMAND
//!   submit FILE.stl [job options | --spec SPEC.json] [--wait] [--out DIR] [--dry-run]
//!   status JOB · watch JOB · cancel JOB · download JOB [--out DIR] [--name NAME]
//!   list [--state S] [--limit N] · upload FILE.stl · bench-load [...]
//! ```
//! The server URL and the token come from the flags, else `MYOMESH_SERVER`, `MYOMESH_TOKEN`,
//! `MYOMESH_TOKEN_FILE`, else `~/.config/myomesh/config.toml` (`server`, `token_file` or
//! `token`; `MYOMESH_CONFIG` names another file). Scripts depend on
//! `myomesh --server URL --token-file FILE submit FILE.stl --wait --out DIR [job options]`.
//!
//! Exit codes: 0 success; 1 the job failed or was cancelled, or the server refused the input
//! (any 4xx: invalid spec, bad surface, bad token, unknown job); 2 usage (bad flags, no
//! server or token configured, unreadable local files); 3 the server is unreachable or
//! failed (connection errors, 5xx, answers that are not the API's).
//!
//! With `--json`, stdout carries exactly one JSON document (or, for `watch`, one event per
//! line) and nothing else; errors are then also a JSON document on stdout
//! (`{"error": {...}, "status": N}`) besides the one-line message on stderr.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use myomesh_client::{Client, ClientError, Downloaded};
use myomesh_proto::api::{JobInfo, JobState};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[path = "cli/job_args.rs"]
mod job_args;
#[path = "cli/watch.rs"]
mod watch;
#[path = "cli/bench.rs"]
mod bench;
#[path = "cli/settings.rs"]
mod settings;

use watch::{Display, Mode, human_bytes};

#[derive(Parser, Debug)]
#[command(
    name = "myomesh",
    version,
    about = "Client of the myomesh meshing service",
    after_help = "Settings: flags, else MYOMESH_SERVER / MYOMESH_TOKEN / MYOMESH_TOKEN_FILE, else \
                  ~/.config/myomesh/config.toml (server, token_file).\n\
                  Exit codes: 0 ok; 1 the job failed or was cancelled, or the server refused the \
                  input (4xx); 2 usage; 3 the server is unreachable or failed (5xx)."
)]
struct Cli {
    /// Server base URL, e.g. http://127.0.0.1:8080 (else MYOMESH_SERVER, else the config file).
    #[arg(long, global = true)]
    server: Option<String>,
    /// Bearer token (else MYOMESH_TOKEN; prefer --token-file: arguments are visible in `ps`).
    #[arg(long, global = true)]
    token: Option<String>,
    /// File holding the token (else MYOMESH_TOKEN_FILE, else the config file's token_file).
    #[arg(long, global = true)]
    token_file: Option<PathBuf>,
    /// Machine-readable output on stdout (JSON), nothing else there.
    #[arg(long, global = true)]
    json: bool,
    #[command(subcommand)]
    command: Command,
}

// `submit` carries every job flag; the enum is parsed once, its size does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand, Debug)]
enum Command {
    /// Upload a surface and submit a job on it; with --wait, follow it and download the results.
    Submit {
        /// The muscle surface (STL, ASCII or binary).
        stl: PathBuf,
        #[command(flatten)]
        job: job_args::JobArgs,
        /// Follow the job to its end (progress on stderr), then download every artifact.
        #[arg(long)]
        wait: bool,
        /// Where --wait puts the artifacts (default results/JOB_ID).
        #[arg(long, requires = "wait")]
        out: Option<PathBuf>,
        /// Check the spec and print the estimate (ranks, fibers, output size, time); run nothing.
        #[arg(long, conflicts_with = "wait")]
        dry_run: bool,
        /// Idempotency-Key: sending the same job again with the same key returns the same job.
        #[arg(long)]
        idempotency_key: Option<String>,
    },
    /// Upload a surface only and print what the server found (triangles, closed, z-range).
    Upload { stl: PathBuf },
    /// A job's state, stage, progress, timings, error and artifacts.
    Status { job: String },
    /// Follow a job's progress live (reconnects by itself) until it ends.
    Watch { job: String },
    /// Cancel a queued or running job.
    Cancel { job: String },
    /// Download a job's artifacts (all, or the one named).
    Download {
        job: String,
        /// Directory (default results/JOB_ID).
        #[arg(long)]
        out: Option<PathBuf>,
        /// One artifact by name.
        #[arg(long)]
        name: Option<String>,
    },
    /// Your jobs, newest first.
    List {
        /// queued, assigned, running, succeeded, failed or cancelled.
        #[arg(long)]
        state: Option<String>,
        /// At most this many jobs.
        #[arg(long, default_value_t = 50)]
        limit: usize,
    },
    /// Load benchmark against a running server (loopback only): status pollers, SSE
    /// subscribers, a large upload and download; prints throughput, p50/p99 and peak RSS.
    BenchLoad(bench::BenchArgs),
}

/// A failure with its exit code.
struct Failure {
    code: u8,
    message: String,
    json: Option<serde_json::Value>,
}

/// The exit code of a client error (see the crate docs).
fn exit_code(e: &ClientError) -> u8 {
    match e {
        ClientError::Api { status, .. } if *status < 500 => 1,
        ClientError::Io { .. } | ClientError::Config(_) => 2,
        _ => 3,
    }
}

impl From<ClientError> for Failure {
    fn from(e: ClientError) -> Failure {
        let hint = match e.code() {
            Some("unauthorized") => " (check --token-file / MYOMESH_TOKEN)",
            Some("forbidden") => " (this token may not use this endpoint)",
            _ if e.is_connection() => " (is the server running? check --server / MYOMESH_SERVER)",
            _ => "",
        };
        Failure { code: exit_code(&e), message: format!("{e}{hint}"), json: Some(error_json(&e)) }
    }
}

fn error_json(e: &ClientError) -> serde_json::Value {
    match e {
        ClientError::Api { status, body, .. } => {
            serde_json::json!({ "error": body, "status": status })
        }
        other => serde_json::json!({
            "error": {
                "code": if other.is_connection() { "unreachable" } else { "client_error" },
                "message": other.to_string(),
            },
        }),
    }
}

impl From<anyhow::Error> for Failure {
    fn from(e: anyhow::Error) -> Failure {
        let message = format!("{e:#}");
        if let Some(c) = e.downcast_ref::<ClientError>() {
            return Failure { code: exit_code(c), message, json: Some(error_json(c)) };
        }
        // A spec file that does not parse is refused input; anything else is usage.
        let (code, kind) = if e.chain().any(|c| c.is::<serde_json::Error>()) {
            (1, "invalid_spec")
        } else {
            (2, "usage")
        };
        let json = serde_json::json!({ "error": { "code": kind, "message": message } });
        Failure { code, message, json: Some(json) }
    }
}

fn main() -> ExitCode {
    use clap::{CommandFactory, FromArgMatches};
    // Numbers may be negative everywhere (`--step -1` is then refused by the validator with
    // a message naming the flag, as in myomesh-worker, not by the parser as an unknown flag).
    let parsed = Cli::command()
        .mut_subcommands(|c| c.allow_negative_numbers(true))
        .try_get_matches()
        .and_then(|m| Cli::from_arg_matches(&m));
    let cli = match parsed {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return ExitCode::from(if e.use_stderr() { 2 } else { 0 });
        }
    };
    let rt = match tokio::runtime::Builder::new_multi_thread().enable_all().build() {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("myomesh: cannot start: {e}");
            return ExitCode::from(3);
        }
    };
    let json = cli.json;
    match rt.block_on(run(cli)) {
        Ok(code) => ExitCode::from(code),
        Err(f) => {
            eprintln!("myomesh: error: {}", f.message);
            if json {
                if let Some(j) = f.json {
                    println!("{j}");
                }
            }
            ExitCode::from(f.code)
        }
    }
}

async fn run(cli: Cli) -> Result<u8, Failure> {
    let json = cli.json;
    let resolved =
        settings::resolve(cli.server.as_deref(), cli.token.as_deref(), cli.token_file.as_deref());
    if let Command::BenchLoad(args) = cli.command {
        // A benchmark that starts its own server needs no settings.
        let conn = if args.start_server.is_some() { None } else { Some(resolved?) };
        return Ok(bench::run(conn, args, json).await?);
    }
    let conn = resolved?;
    let client = Client::new(&conn.server, &conn.token)?;
    match cli.command {
        Command::Submit { stl, job, wait, out, dry_run, idempotency_key } => {
            let sub = Submit { stl, job, wait, out, dry_run, idempotency_key };
            submit(&client, sub, json).await
        }
        Command::Upload { stl } => {
            let s = client.upload_surface(&stl).await?;
            if json {
                print_json(&s);
            } else {
                print_surface(&s);
            }
            Ok(0)
        }
        Command::Status { job } => {
            let j = client.get_job(&job).await?;
            if json {
                print_json(&j);
            } else {
                print_status(&j);
            }
            Ok(final_code(&j))
        }
        Command::Watch { job } => {
            let mut d = Display::new(if json { Mode::Json } else { Mode::for_stderr() });
            let j = watch::follow(&client, &job, &mut d).await?;
            if !json {
                print_status(&j);
            }
            Ok(final_code(&j))
        }
        Command::Cancel { job } => {
            let j = client.cancel_job(&job).await?;
            if json {
                print_json(&j);
            } else {
                println!("job {} {}", j.id, j.state.name());
            }
            Ok(0)
        }
        Command::Download { job, out, name } => {
            let j = client.get_job(&job).await?;
            let dir = out.unwrap_or_else(|| default_out(&j.id));
            let got = download(&client, &j, &dir, name.as_deref()).await?;
            report_downloads(&j, &dir, &got, json);
            Ok(0)
        }
        Command::List { state, limit } => {
            let state = match state {
                Some(s) => Some(parse_state(&s)?),
                None => None,
            };
            let jobs = client.list_all_jobs(state, limit).await?;
            if json {
                print_json(&serde_json::json!({ "jobs": jobs }));
            } else {
                print_list(&jobs);
            }
            Ok(0)
        }
        Command::BenchLoad(_) => unreachable!("handled above"),
    }
}

struct Submit {
    stl: PathBuf,
    job: job_args::JobArgs,
    wait: bool,
    out: Option<PathBuf>,
    dry_run: bool,
    idempotency_key: Option<String>,
}

async fn submit(client: &Client, s: Submit, json: bool) -> Result<u8, Failure> {
    if !s.stl.is_file() {
        return Err(anyhow::anyhow!("{}: no such file", s.stl.display()).into());
    }
    // The same checks as the server's, before anything is uploaded.
    let local = s.job.to_spec("local")?;
    if let Err(e) = local.validate() {
        let fields: Vec<String> = e.errors.iter().map(|f| f.to_string()).collect();
        return Err(Failure {
            code: 1,
            message: format!("invalid_spec: {}", fields.join("; ")),
            json: Some(serde_json::json!({
                "error": { "code": "invalid_spec", "message": "the job spec is invalid", "fields": e.errors }
            })),
        });
    }
    // Progress goes to stderr also with --json: stdout carries only the final document.
    let mode = Mode::for_stderr();
    let mut display = Display::new(mode);
    let surface = client.upload_surface(&s.stl).await?;
    display.note(&format!(
        "uploaded {} as surface {} ({} triangles)",
        s.stl.display(),
        surface.id,
        surface.triangles
    ));
    let spec = s.job.to_spec(&surface.id)?;
    if s.dry_run {
        let d = client.dry_run(&spec).await?;
        if json {
            print_json(&d);
        } else {
            print_estimate(&d);
        }
        return Ok(0);
    }
    let job = client.submit_job(&spec, s.idempotency_key.as_deref()).await?;
    if !s.wait {
        if json {
            print_json(&job);
        } else {
            println!("{}", job.id);
            display.note(&format!(
                "submitted job {} ({}); follow it with: myomesh watch {}",
                job.id,
                job.state.name(),
                job.id
            ));
        }
        return Ok(0);
    }
    display.note(&format!(
        "submitted job {} ({} rank{})",
        job.id,
        job.ranks,
        if job.ranks == 1 { "" } else { "s" }
    ));
    let job = watch::follow(client, &job.id, &mut display).await?;
    if job.state != JobState::Succeeded {
        if json {
            print_json(&serde_json::json!({ "surface": surface, "job": job, "downloads": [] }));
        } else {
            print_status(&job);
        }
        return Ok(1);
    }
    let dir = s.out.unwrap_or_else(|| default_out(&job.id));
    let got = download(client, &job, &dir, None).await?;
    if json {
        print_json(&serde_json::json!({
            "surface": surface, "job": job, "out": dir, "downloads": downloads_json(&got),
        }));
    } else {
        report_downloads(&job, &dir, &got, false);
    }
    Ok(0)
}

async fn download(
    client: &Client,
    job: &JobInfo,
    dir: &Path,
    name: Option<&str>,
) -> Result<Vec<Downloaded>, Failure> {
    if job.artifacts_expired {
        return Err(Failure {
            code: 1,
            message: format!(
                "gone: the artifacts of job {} were deleted after the retention period",
                job.id
            ),
            json: Some(
                serde_json::json!({ "error": { "code": "gone", "message": "artifacts expired" } }),
            ),
        });
    }
    match name {
        None => Ok(client.download_all(job, dir).await?),
        Some(n) => {
            let a = job.artifacts.iter().find(|a| a.name == n).ok_or_else(|| {
                let names: Vec<&str> = job.artifacts.iter().map(|a| a.name.as_str()).collect();
                Failure {
                    code: 1,
                    message: format!("not_found: job {} has no artifact {n:?} (it has: {})", job.id, names.join(", ")),
                    json: Some(serde_json::json!({ "error": { "code": "not_found", "message": "no such artifact" } })),
                }
            })?;
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            let d = client.download_artifact(&job.id, n, &dir.join(n), Some(&a.sha256)).await?;
            Ok(vec![d])
        }
    }
}

fn default_out(job_id: &str) -> PathBuf {
    Path::new("results").join(job_id)
}

fn final_code(j: &JobInfo) -> u8 {
    match j.state {
        JobState::Failed | JobState::Cancelled => 1,
        _ => 0,
    }
}

fn parse_state(s: &str) -> Result<JobState, Failure> {
    serde_json::from_value(serde_json::Value::String(s.to_string())).map_err(|_| {
        Failure::from(anyhow::anyhow!(
            "--state {s:?}: use queued, assigned, running, succeeded, failed or cancelled"
        ))
    })
}

fn print_json<T: serde::Serialize>(v: &T) {
    println!("{}", serde_json::to_string_pretty(v).expect("wire types serialize"));
}

fn downloads_json(got: &[Downloaded]) -> serde_json::Value {
    got.iter()
        .map(|d| {
            serde_json::json!({ "name": d.name, "path": d.path, "bytes": d.bytes, "sha256": d.sha256 })
        })
        .collect()
}

fn report_downloads(job: &JobInfo, dir: &Path, got: &[Downloaded], json: bool) {
    if json {
        print_json(
            &serde_json::json!({ "job": job.id, "out": dir, "downloads": downloads_json(got) }),
        );
        return;
    }
    for d in got {
        println!("{}  {}", d.path.display(), human_bytes(d.bytes));
    }
    println!("results of job {} are in {}", job.id, dir.display());
}

fn print_surface(s: &myomesh_proto::api::SurfaceInfo) {
    let [lo, hi] = s.bounding_box;
    println!("surface   {}", s.id);
    println!("sha256    {}", s.sha256);
    println!(
        "triangles {} ({}, {})",
        s.triangles,
        human_bytes(s.bytes),
        if s.closed { "closed" } else { "open" }
    );
    println!(
        "bbox      [{:.3}, {:.3}, {:.3}] – [{:.3}, {:.3}, {:.3}]",
        lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]
    );
    match s.single_loop_z {
        Some([a, b]) => println!("one loop  z in [{a:.3}, {b:.3}]"),
        None => println!("one loop  nowhere: no z-range where every cross-section is one loop"),
    }
}

fn print_estimate(d: &myomesh_proto::api::DryRun) {
    let e = &d.estimate;
    println!("ranks       {}", e.ranks);
    if e.fibers_with_boundary > 0 {
        println!(
            "fibers      {0}×{0} with boundary layer, {1}×{1} without, {2} points each",
            e.fibers_with_boundary, e.fibers_without_boundary, e.points_per_fiber
        );
    }
    println!("output      {}", human_bytes(e.output_bytes));
    println!("memory      {} (largest rank)", human_bytes(e.memory_bytes));
    println!("time        ~{:.1} s", e.seconds);
    println!("spec        {}", serde_json::to_string(&d.spec).expect("spec serializes"));
}

fn print_status(j: &JobInfo) {
    println!("job       {} ({})", j.id, j.owner);
    println!("state     {}", j.state.name());
    let stage = j.stage.as_deref().unwrap_or("-");
    let level = j.level.map(|l| format!(" ℓ={l}")).unwrap_or_default();
    println!("progress  {:.0}%  stage {stage}{level}", j.progress);
    println!("ranks     {}  attempts {}/{}", j.ranks, j.attempts, j.max_attempts);
    let t = &j.times;
    if let (Some(s), Some(f)) = (t.started_at, t.finished_at) {
        println!("time      {:.1} s running, {:.1} s queued", f - s, s - t.created_at);
    }
    if let Some(p) = &j.pool {
        println!("pool      {p}");
    }
    if let Some(e) = &j.error {
        let kind = serde_json::to_value(e.kind).ok().and_then(|v| v.as_str().map(String::from));
        println!("error     {} {}: {}", kind.unwrap_or_default(), e.code, e.message);
    }
    if j.artifacts_expired {
        println!("artifacts deleted after the retention period");
    }
    for a in &j.artifacts {
        println!("artifact  {}  {}  sha256 {}", a.name, human_bytes(a.bytes), a.sha256);
    }
}

fn print_list(jobs: &[JobInfo]) {
    println!("{:<38} {:<10} {:>5} {:<12} SURFACE", "JOB", "STATE", "PROG", "STAGE");
    for j in jobs {
        println!(
            "{:<38} {:<10} {:>4.0}% {:<12} {}",
            j.id,
            j.state.name(),
            j.progress,
            j.stage.as_deref().unwrap_or("-"),
            j.spec.surface
        );
    }
}
