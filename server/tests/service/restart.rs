use axum::http::StatusCode;
use myomesh_proto::api::{JobState, SurfaceInfo};
use serde_json::json;

use crate::common::*;

#[tokio::test]
async fn a_restart_loses_nothing_and_pools_re_attach() {
    let h = Harness::with(|c| c.lease_seconds = 3.0);
    let s = h.surface(ALICE).await;
    let done = h.job(ALICE, &s.id).await;
    let live = h.job(ALICE, &s.id).await;
    let queued = h.job(ALICE, &s.id).await;
    let pool = h.register(1).await;
    // One job finished with an artifact, one running.
    let l1 = h.lease(&pool, 0.0).await.unwrap();
    h.put_artifact(&l1.lease_id, "a.bin", b"abc", &sha(b"abc")).await;
    h.post_json(
        &format!("/v1/worker/leases/{}/complete", l1.lease_id),
        WORKER,
        &json!({"artifacts": ["a.bin"]}),
    )
    .await;
    let l2 = h.lease(&pool, 0.0).await.unwrap();
    assert_eq!(l2.job_id, live.id);
    h.heartbeat_ok(&l2.lease_id).await;
    let before = h.job_info(&live.id).await;
    // A leftover temporary file, as a crash mid-upload leaves it.
    std::fs::write(h.data().join("tmp").join("upload-crashed"), b"partial").unwrap();

    let h = h.reopen();
    assert_eq!(h.temp_files(), 0, "temporary files are cleaned at start");
    let again = h.get(&format!("/v1/surfaces/{}", s.id), ALICE).await.json::<SurfaceInfo>();
    assert_eq!(again, s);
    assert_eq!(h.job_info(&done.id).await.state, JobState::Succeeded);
    let r = h.get(&format!("/v1/jobs/{}/artifacts/a.bin", done.id), ALICE).await;
    assert_eq!((r.status, r.body.as_ref()), (StatusCode::OK, b"abc".as_ref()));
    assert_eq!(h.job_info(&queued.id).await.state, JobState::Queued);
    let after = h.job_info(&live.id).await;
    assert_eq!((after.state, after.attempts, after.pool.clone()), (before.state, 1, before.pool));
    // The pool that kept its job re-attaches with its lease and finishes it.
    assert!(!h.heartbeat_ok(&l2.lease_id).await.cancel);
    h.post_json(
        &format!("/v1/worker/leases/{}/complete", l2.lease_id),
        WORKER,
        &json!({"artifacts": []}),
    )
    .await;
    assert_eq!(h.job_info(&live.id).await.state, JobState::Succeeded);
    // The pool is still registered; events survived.
    let l3 = h.lease(&pool, 0.0).await.unwrap();
    assert_eq!(l3.job_id, queued.id);
    let events = h.state.scheduler.store().call({
        let id = done.id.clone();
        move |c| Ok(myomesh_server::store::queries::events_after(c, &id, 0, 100)?)
    });
    assert_eq!(events.await.unwrap().len(), 4, "queued, assigned, artifact, succeeded");
}

#[tokio::test]
async fn the_real_server_serves_probes_and_openapi() {
    let h = Harness::new();
    let (addr, server) = serve(&h.state).await;
    let client = reqwest::Client::new();
    let r = client.get(format!("http://{addr}/healthz")).send().await.unwrap();
    assert_eq!(r.status(), 200);
    assert!(r.headers().contains_key("x-request-id"));
    let r = client.get(format!("http://{addr}/readyz")).send().await.unwrap();
    assert_eq!(r.status(), 200);
    let remote = Remote::new(&format!("http://{addr}"), ALICE);
    let doc: serde_json::Value = Remote::json(remote.get("/v1/openapi.json")).await;
    assert!(doc["openapi"].as_str().unwrap().starts_with("3."));
    // An upload over the socket.
    let r = remote.post("/v1/surfaces").body(tube_stl()).send().await.unwrap();
    assert_eq!(r.status(), 201);
    h.state.begin_shutdown();
    let r = client.get(format!("http://{addr}/readyz")).send().await;
    if let Ok(r) = r {
        assert_eq!(r.status(), 503);
    }
    server.await.unwrap();
}
