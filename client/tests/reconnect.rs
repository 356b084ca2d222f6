//! `myomesh watch` across a server crash: the real server is SIGKILLed while the CLI follows a
//! job and restarted on the same port and data dir; the watch reconnects with `Last-Event-ID`
//! and prints every event exactly once, in order, to the final state. This test plays the pool
//! itself through the library's worker API, so that it decides when events happen.

use crate::cli::{Server, TempDir, bin, muscle};
use myomesh_client::BlockingClient;
use myomesh_proto::api::{Complete, EventKind, JobEvent, JobState, PoolRegister};
use myomesh_proto::spec::JobSpec;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

const USER: &str = "user-token-0123456789";
const WORKER: &str = "worker-token-0123456789";

fn progress(done: u64) -> EventKind {
    EventKind::Progress {
        stage: "trace".into(),
        level: None,
        done,
        total: 4,
        percent: 25.0 * done as f64,
    }
}

/// Retries a call while the server is restarting.
fn retry<T>(what: &str, mut f: impl FnMut() -> Result<T, myomesh_client::ClientError>) -> T {
    for _ in 0..100 {
        match f() {
            Ok(v) => return v,
            Err(e) if e.is_retryable() => std::thread::sleep(Duration::from_millis(100)),
            Err(e) => panic!("{what}: {e}"),
        }
    }
    panic!("{what}: the server did not come back")
}

#[test]
fn watch_survives_a_server_crash() {
    let dir = TempDir::new("reconnect");
    let cfg = dir.0.join("server.toml");
    std::fs::write(
        &cfg,
        format!(
            "[[tokens]]\nname = \"lab\"\nrole = \"user\"\ntoken = \"{USER}\"\n\n\
             [[tokens]]\nname = \"pool\"\nrole = \"worker\"\ntoken = \"{WORKER}\"\n"
        ),
    )
    .unwrap();
    let stl = muscle(&dir.0);
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let listen = format!("127.0.0.1:{port}");
    let cfg_arg = cfg.to_str().unwrap().to_string();
    let server = Server::launch_on(dir, &listen, &["--config", &cfg_arg]);
    let url = server.url.clone();

    let user = BlockingClient::new(&url, USER).unwrap();
    let worker = BlockingClient::new(&url, WORKER).unwrap();
    let surface = user.block_on(user.client().upload_surface(&stl)).unwrap();
    let job = user.block_on(user.client().submit_job(&JobSpec::new(&surface.id), None)).unwrap();
    let reg = PoolRegister { name: "test".into(), ranks: 1, previous_id: None };
    let pool = worker.register_pool(&reg).unwrap();
    let lease = worker.lease(&pool.pool_id, Duration::from_secs(5)).unwrap().expect("a lease");
    worker.send_events(&lease.lease_id, &[progress(1)]).unwrap();

    // The CLI follows the job, one JSON event per line.
    let mut watch = Command::new(bin("myomesh"))
        .args(["--server", &url, "--token", USER, "--json", "watch", &job.id])
        .env("MYOMESH_CONFIG", "/nonexistent")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = watch.stdout.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let mut lines = Vec::new();
    let until = |lines: &mut Vec<String>, pred: &dyn Fn(&JobEvent) -> bool| loop {
        let l = rx.recv_timeout(Duration::from_secs(30)).expect("watch printed nothing for 30 s");
        let ev: JobEvent = serde_json::from_str(&l).unwrap();
        lines.push(l);
        if pred(&ev) {
            return;
        }
    };
    until(&mut lines, &|e| matches!(e.kind, EventKind::Progress { done: 1, .. }));

    // Crash the server mid-job and bring it back on the same port and data.
    let dir = server.kill9();
    let server = Server::launch_on(dir, &listen, &["--config", &cfg_arg]);
    retry("progress after the restart", || worker.send_events(&lease.lease_id, &[progress(2)]));
    worker.send_events(&lease.lease_id, &[progress(3), progress(4)]).unwrap();
    let art = worker.upload_artifact_bytes(&lease.lease_id, "mesh.vts", b"<VTKFile/>".to_vec());
    art.unwrap();
    worker.complete(&lease.lease_id, &Complete { artifacts: vec!["mesh.vts".into()] }).unwrap();
    until(&mut lines, &|e| matches!(e.kind, EventKind::State { state, .. } if state.is_final()));

    let status = watch.wait().unwrap();
    let err = std::io::read_to_string(watch.stderr.take().unwrap()).unwrap_or_default();
    assert!(status.success(), "watch: {status}\n{err}\nserver log:\n{}", server.log());
    let events: Vec<JobEvent> = lines.iter().map(|l| serde_json::from_str(l).unwrap()).collect();
    let ids: Vec<u64> = events.iter().map(|e| e.id).collect();
    let want: Vec<u64> = (ids[0]..ids[0] + ids.len() as u64).collect();
    assert_eq!(ids, want, "every event once, in order, across the crash");
    let done: Vec<u64> = events
        .iter()
        .filter_map(|e| match e.kind {
            EventKind::Progress { done, .. } => Some(done),
            _ => None,
        })
        .collect();
    assert_eq!(done, [1, 2, 3, 4]);
    let last = &events.last().unwrap().kind;
    assert!(matches!(last, EventKind::State { state: JobState::Succeeded, .. }), "{last:?}");
}
