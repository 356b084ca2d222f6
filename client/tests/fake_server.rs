//! The library against a tiny in-process axum server that misbehaves on purpose: an event
//! stream that breaks off mid-job (reconnect with `Last-Event-ID`, duplicates dropped), a
//! partial download resumed with `Range`, a corrupted artifact refused by its sha256, an
//! error body carried whole, an empty long poll.

use axum::Router;
use axum::body::Body;
use axum::extract::{Path, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use myomesh_client::{Client, ClientError, Reconnect};
use myomesh_proto::api::{EventKind, JobEvent, JobInfo, JobState, JobTimes};
use myomesh_proto::spec::JobSpec;
use sha2::{Digest, Sha256};
use std::sync::{Arc, Mutex};
use std::time::Duration;

#[derive(Default)]
struct Seen {
    last_event_ids: Vec<Option<String>>,
    ranges: Vec<Option<String>>,
}

type Shared = Arc<Mutex<Seen>>;

fn artifact() -> Vec<u8> {
    (0..300_000u32).map(|i| (i * 7 % 251) as u8).collect()
}

fn job(state: JobState) -> JobInfo {
    JobInfo {
        id: "j1".into(),
        owner: "u".into(),
        state,
        spec: JobSpec::new("s1"),
        ranks: 1,
        stage: None,
        level: None,
        progress: 0.0,
        times: JobTimes::default(),
        attempts: 1,
        max_attempts: 3,
        error: None,
        artifacts: vec![],
        artifacts_expired: false,
        pool: None,
    }
}

fn sse(id: u64, kind: EventKind) -> String {
    let e = JobEvent { id, job_id: "j1".into(), at: 0.0, kind };
    format!("id: {id}\nevent: {}\ndata: {}\n\n", e.kind.name(), serde_json::to_string(&e).unwrap())
}

fn progress(done: u64) -> EventKind {
    EventKind::Progress { stage: "trace".into(), level: None, done, total: 3, percent: 10.0 }
}

async fn events(State(s): State<Shared>, h: HeaderMap) -> Response {
    let last = h.get("last-event-id").map(|v| v.to_str().unwrap().to_string());
    let first = {
        let mut seen = s.lock().unwrap();
        seen.last_event_ids.push(last.clone());
        seen.last_event_ids.len() == 1
    };
    // First connection: two events, a keep-alive, then the stream ends mid-job. Second: a
    // replay that overlaps by one event, then the final state.
    let body = if first {
        format!(": hi\n\n{}{}", sse(1, progress(1)), sse(2, progress(2)))
    } else {
        format!(
            "retry: 20\n\n{}{}{}",
            sse(2, progress(2)),
            sse(3, progress(3)),
            sse(4, EventKind::State { state: JobState::Succeeded, reason: None })
        )
    };
    // Split inside an event so the parser sees partial lines.
    let (a, b) = body.split_at(body.len() / 2 + 3);
    let chunks = vec![Ok::<_, std::io::Error>(a.to_string()), Ok(b.to_string())];
    (
        [(header::CONTENT_TYPE, "text/event-stream")],
        Body::from_stream(futures_util::stream::iter(chunks)),
    )
        .into_response()
}

async fn artifact_get(
    State(s): State<Shared>,
    Path((_, name)): Path<(String, String)>,
    h: HeaderMap,
) -> Response {
    let range = h.get(header::RANGE).map(|v| v.to_str().unwrap().to_string());
    s.lock().unwrap().ranges.push(range.clone());
    let mut bytes = artifact();
    if name == "corrupt.bin" {
        bytes[10] ^= 1;
    }
    let etag = format!("\"{}\"", hex::encode(Sha256::digest(artifact())));
    if let Some(from) =
        range.and_then(|r| r.strip_prefix("bytes=")?.strip_suffix('-')?.parse::<usize>().ok())
    {
        let total = bytes.len();
        return (
            StatusCode::PARTIAL_CONTENT,
            [
                (header::ETAG, etag),
                (header::CONTENT_RANGE, format!("bytes {from}-{}/{total}", total - 1)),
            ],
            bytes[from..].to_vec(),
        )
            .into_response();
    }
    ([(header::ETAG, etag)], bytes).into_response()
}

async fn refuse_job() -> Response {
    let body = serde_json::json!({
        "code": "invalid_spec", "message": "the job spec is invalid",
        "fields": [{"field": "mesh.grid", "value": "2", "allowed": "an integer in [3, 2001]"}],
    });
    (StatusCode::UNPROCESSABLE_ENTITY, axum::Json(body)).into_response()
}

async fn serve() -> (Client, Shared) {
    let seen: Shared = Arc::default();
    let app = Router::new()
        .route("/v1/jobs", post(refuse_job))
        .route("/v1/jobs/{id}", get(|| async { axum::Json(job(JobState::Running)) }))
        .route("/v1/jobs/{id}/events", get(events))
        .route("/v1/jobs/{id}/artifacts/{name}", get(artifact_get))
        .route("/v1/worker/pools/{id}/lease", post(|| async { StatusCode::NO_CONTENT }))
        .with_state(seen.clone());
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(async move { axum::serve(listener, app).await.unwrap() });
    (Client::new(&format!("http://{addr}"), "t").unwrap(), seen)
}

#[tokio::test]
async fn events_reconnect_with_last_event_id_and_drop_duplicates() {
    let (client, seen) = serve().await;
    let policy = Reconnect { initial_delay: Duration::from_millis(10), ..Reconnect::default() };
    let mut stream = client.events("j1", None).with_reconnect(policy);
    let mut ids = Vec::new();
    while let Some(ev) = stream.next().await {
        ids.push(ev.unwrap().id);
    }
    assert_eq!(ids, [1, 2, 3, 4]);
    assert_eq!(stream.reconnects(), 1);
    assert_eq!(seen.lock().unwrap().last_event_ids, [None, Some("2".to_string())]);
}

#[tokio::test]
async fn downloads_resume_with_range_and_check_the_sha256() {
    let (client, seen) = serve().await;
    let dir = std::env::temp_dir().join(format!("myomesh-client-dl-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let want = artifact();
    let sha = hex::encode(Sha256::digest(&want));
    // An earlier download stopped after 100 000 bytes.
    std::fs::write(dir.join(".a.bin.part"), &want[..100_000]).unwrap();
    let d = client.download_artifact("j1", "a.bin", &dir.join("a.bin"), Some(&sha)).await.unwrap();
    assert_eq!((d.resumed_from, d.bytes), (100_000, want.len() as u64));
    assert_eq!(std::fs::read(dir.join("a.bin")).unwrap(), want);
    assert!(!dir.join(".a.bin.part").exists());
    // Without an expected sha256 the ETag is checked: a corrupted body is refused, nothing kept.
    let err =
        client.download_artifact("j1", "corrupt.bin", &dir.join("c.bin"), None).await.unwrap_err();
    assert!(matches!(err, ClientError::Checksum { .. }), "{err}");
    assert!(!dir.join("c.bin").exists() && !dir.join(".c.bin.part").exists());
    assert_eq!(seen.lock().unwrap().ranges, [Some("bytes=100000-".to_string()), None]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[tokio::test]
async fn api_errors_carry_status_code_and_fields() {
    let (client, _) = serve().await;
    let err = client.submit_job(&JobSpec::new("s1"), Some("k")).await.unwrap_err();
    assert_eq!((err.status(), err.code()), (Some(422), Some("invalid_spec")));
    assert_eq!(err.body().unwrap().fields[0].field, "mesh.grid");
    assert!(err.to_string().contains("mesh.grid = 2: an integer in [3, 2001]"), "{err}");
    // An empty long poll is not an error.
    assert!(client.lease("p1", Duration::from_secs(1)).await.unwrap().is_none());
    // A closed port is a connection error, which a pool retries.
    let dead = Client::new("http://127.0.0.1:1", "t").unwrap();
    let err = dead.get_job("j1").await.unwrap_err();
    assert!(err.is_connection() && err.is_retryable(), "{err}");
}
