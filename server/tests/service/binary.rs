use std::io::{BufRead, BufReader};
use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use futures_util::StreamExt;
use myomesh_proto::api::{JobInfo, JobState, Lease, PoolRegistered, SurfaceInfo};
use serde_json::json;

use crate::common::*;

/// The `myomesh-server` binary on 127.0.0.1:0 over `data`, and its URL.
fn start(data: &Path) -> (Child, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_myomesh-server"))
        .args(["--listen", "127.0.0.1:0", "--data"])
        .arg(data)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let url = loop {
        let line = lines.next().expect("the server prints its address").unwrap();
        if let Some(u) = line.strip_prefix("myomesh-server: listening on ") {
            break u.trim().to_string();
        }
    };
    (child, url)
}

#[tokio::test]
async fn sigkill_loses_nothing_acknowledged_and_sigterm_is_graceful() {
    let dir = TempDir(std::env::temp_dir().join(format!("myomesh-bin-{}", uuid::Uuid::new_v4())));
    let data = dir.0.join("data");
    let (mut server, url) = start(&data);
    let token_path = data.join("admin.token");
    assert_eq!(std::fs::metadata(&token_path).unwrap().permissions().mode() & 0o777, 0o600);
    let token = std::fs::read_to_string(&token_path).unwrap().trim().to_string();
    let r = Remote::new(&url, &token);
    let s: SurfaceInfo = Remote::json(r.post("/v1/surfaces").body(tube_stl())).await;
    let job: JobInfo = Remote::json(r.post("/v1/jobs").json(&json!({"surface": s.id}))).await;
    // The admin token reaches the worker API too: a pool leases the job and uploads a file.
    let pool: PoolRegistered =
        Remote::json(r.post("/v1/worker/pools").json(&json!({"name": "p", "ranks": 1}))).await;
    let lease: Lease =
        Remote::json(r.post(&format!("/v1/worker/pools/{}/lease", pool.pool_id))).await;
    assert_eq!(lease.job_id, job.id);
    let put = r
        .put(&format!("/v1/worker/leases/{}/artifacts/f.bin", lease.lease_id))
        .header("x-sha256", sha(b"fib"))
        .body("fib")
        .send()
        .await
        .unwrap();
    assert_eq!(put.status(), 201);

    server.kill().unwrap(); // SIGKILL
    server.wait().unwrap();
    let (mut server, url) = start(&data);
    assert_eq!(
        std::fs::read_to_string(&token_path).unwrap().trim(),
        token,
        "the admin token is kept"
    );
    let r = Remote::new(&url, &token);
    let again: SurfaceInfo = Remote::json(r.get(&format!("/v1/surfaces/{}", s.id))).await;
    assert_eq!(again, s);
    let info: JobInfo = Remote::json(r.get(&format!("/v1/jobs/{}", job.id))).await;
    assert_eq!((info.state, info.artifacts.len()), (JobState::Assigned, 1));
    // The pool re-attaches with its lease and finishes.
    let lease_path = format!("/v1/worker/leases/{}", lease.lease_id);
    let hb = r.post(&format!("{lease_path}/heartbeat")).send().await.unwrap();
    assert_eq!(hb.status(), 200);
    let done = r
        .post(&format!("{lease_path}/complete"))
        .json(&json!({"artifacts": ["f.bin"]}))
        .send()
        .await
        .unwrap();
    assert_eq!(done.status(), 200);
    let f = r.get(&format!("/v1/jobs/{}/artifacts/f.bin", job.id)).send().await.unwrap();
    assert_eq!(f.bytes().await.unwrap().as_ref(), b"fib");

    // SIGTERM with an SSE stream open on a queued job: the stream ends, the server exits 0.
    let other: JobInfo = Remote::json(r.post("/v1/jobs").json(&json!({"surface": s.id}))).await;
    let mut sse =
        r.get(&format!("/v1/jobs/{}/events", other.id)).send().await.unwrap().bytes_stream();
    assert!(sse.next().await.is_some(), "the queued event");
    let status = Command::new("kill").args(["-TERM", &server.id().to_string()]).status().unwrap();
    assert!(status.success());
    let ended = tokio::time::timeout(Duration::from_secs(10), async {
        while sse.next().await.is_some() {}
    })
    .await;
    assert!(ended.is_ok(), "the SSE stream ends on shutdown");
    let exit = tokio::task::spawn_blocking(move || server.wait().unwrap()).await.unwrap();
    assert!(exit.success(), "{exit:?}");
}
