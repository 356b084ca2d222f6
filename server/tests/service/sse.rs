use std::time::Duration;

use futures_util::StreamExt;
use myomesh_proto::api::{EventKind, JobEvent, JobState};
use serde_json::json;

use crate::common::*;

/// Reads an SSE response to its end: (id, event name, data) per event.
async fn read_all(resp: reqwest::Response) -> Vec<(u64, String, JobEvent)> {
    let mut text = String::new();
    let mut body = resp.bytes_stream();
    while let Some(chunk) =
        tokio::time::timeout(Duration::from_secs(10), body.next()).await.expect("the stream ends")
    {
        text.push_str(std::str::from_utf8(&chunk.unwrap()).unwrap());
    }
    parse(&text)
}

fn parse(text: &str) -> Vec<(u64, String, JobEvent)> {
    let mut out = Vec::new();
    for block in text.split("\n\n") {
        let (mut id, mut name, mut data) = (None, None, None);
        for line in block.lines() {
            if let Some(v) = line.strip_prefix("id:") {
                id = Some(v.trim().parse().unwrap());
            } else if let Some(v) = line.strip_prefix("event:") {
                name = Some(v.trim().to_string());
            } else if let Some(v) = line.strip_prefix("data:") {
                data = Some(serde_json::from_str(v.trim()).unwrap());
            }
        }
        if let (Some(i), Some(n), Some(d)) = (id, name, data) {
            out.push((i, n, d));
        }
    }
    out
}

#[tokio::test]
async fn events_stream_live_replay_and_end() {
    let h = Harness::new();
    let (addr, server) = serve(&h.state).await;
    let s = h.surface(ALICE).await;
    let job = h.job(ALICE, &s.id).await;
    let url = format!("http://{addr}/v1/jobs/{}/events", job.id);
    let client = reqwest::Client::new();
    let live = client.get(&url).bearer_auth(ALICE).send().await.unwrap();
    assert_eq!(live.status(), 200);
    assert!(live.headers()["content-type"].to_str().unwrap().starts_with("text/event-stream"));
    let reader = tokio::spawn(read_all(live));
    // The fake pool runs the job.
    let pool = h.register(1).await;
    let lease = h.lease(&pool, 0.0).await.unwrap();
    let ev = json!({"events": [{"type": "progress", "stage": "trace", "level": 1, "done": 1, "total": 2, "percent": 50.0}]});
    h.post_json(&format!("/v1/worker/leases/{}/events", lease.lease_id), WORKER, &ev).await;
    h.put_artifact(&lease.lease_id, "a.bin", b"x", &sha(b"x")).await;
    h.post_json(
        &format!("/v1/worker/leases/{}/complete", lease.lease_id),
        WORKER,
        &json!({"artifacts": ["a.bin"]}),
    )
    .await;
    let events = reader.await.unwrap();
    let names: Vec<&str> = events.iter().map(|e| e.1.as_str()).collect();
    assert_eq!(names, ["state", "state", "state", "progress", "artifact", "state"]);
    let ids: Vec<u64> = events.iter().map(|e| e.0).collect();
    assert_eq!(ids, [1, 2, 3, 4, 5, 6]);
    assert!(
        events
            .iter()
            .all(|(id, name, e)| e.id == *id && e.kind.name() == name && e.job_id == job.id)
    );
    assert!(matches!(events[5].2.kind, EventKind::State { state: JobState::Succeeded, .. }));
    // Replay after id 3; after the final event the stream ends at once.
    let replay =
        client.get(&url).bearer_auth(ALICE).header("last-event-id", "3").send().await.unwrap();
    let ids: Vec<u64> = read_all(replay).await.iter().map(|e| e.0).collect();
    assert_eq!(ids, [4, 5, 6]);
    let past =
        client.get(&url).bearer_auth(ALICE).header("last-event-id", "6").send().await.unwrap();
    assert!(read_all(past).await.is_empty());
    // Keep-alives while nothing happens; shutdown ends the stream.
    let other = h.job(ALICE, &s.id).await;
    let url = format!("http://{addr}/v1/jobs/{}/events", other.id);
    let mut idle = client
        .get(&url)
        .bearer_auth(ALICE)
        .header("last-event-id", "1")
        .send()
        .await
        .unwrap()
        .bytes_stream();
    let first =
        tokio::time::timeout(Duration::from_secs(3), idle.next()).await.unwrap().unwrap().unwrap();
    assert!(first.starts_with(b":"), "a keep-alive comment: {first:?}");
    h.state.begin_shutdown();
    server.await.unwrap();
}
