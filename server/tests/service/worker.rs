use std::time::Duration;

use axum::http::{Method, StatusCode};
use myomesh_proto::api::{EventKind, FailureKind, JobState};
use serde_json::json;

use crate::common::*;

#[tokio::test]
async fn a_job_runs_through_the_worker_api() {
    let h = Harness::new();
    let s = h.surface(ALICE).await;
    let job = h.job(ALICE, &s.id).await;
    let pool = h.register(1).await;
    let lease = h.lease(&pool, 0.0).await.expect("a queued job");
    assert_eq!((lease.job_id.as_str(), lease.attempt, lease.ranks), (job.id.as_str(), 1, 1));
    assert_eq!((lease.surface_sha256.as_str(), lease.surface_bytes), (s.sha256.as_str(), s.bytes));
    assert_eq!(h.job_info(&job.id).await.state, JobState::Assigned);
    assert!(h.lease(&pool, 0.0).await.is_none(), "one job, one lease");
    // The surface bytes.
    let r = h
        .call(
            Method::GET,
            &format!("/v1/worker/leases/{}/surface", lease.lease_id),
            Some(WORKER),
            &[],
            "",
        )
        .await;
    assert_eq!((r.status, sha(&r.body)), (StatusCode::OK, s.sha256.clone()));
    // Heartbeat: running.
    assert!(!h.heartbeat_ok(&lease.lease_id).await.cancel);
    let info = h.job_info(&job.id).await;
    assert_eq!(info.state, JobState::Running);
    assert!(info.times.started_at.is_some());
    // Events: stage and progress show in the job.
    let events = json!({"events": [
        {"type": "stage_start", "stage": "mesh", "level": null},
        {"type": "progress", "stage": "mesh", "level": null, "done": 3, "total": 4, "percent": 40.0},
        {"type": "warning", "message": "2 streamlines repaired"}
    ]});
    let r =
        h.post_json(&format!("/v1/worker/leases/{}/events", lease.lease_id), WORKER, &events).await;
    assert_eq!(r.status, StatusCode::OK, "{r:?}");
    let info = h.job_info(&job.id).await;
    assert_eq!((info.stage.as_deref(), info.progress), (Some("mesh"), 40.0));
    // Complete needs the artifacts it names.
    let url = format!("/v1/worker/leases/{}/complete", lease.lease_id);
    let r = h.post_json(&url, WORKER, &json!({"artifacts": ["mesh.vts"]})).await;
    assert_eq!(r.status, StatusCode::BAD_REQUEST);
    let bytes = b"<VTKFile/>";
    assert_eq!(
        h.put_artifact(&lease.lease_id, "mesh.vts", bytes, &sha(bytes)).await.status,
        StatusCode::CREATED
    );
    let r = h.post_json(&url, WORKER, &json!({"artifacts": ["mesh.vts"]})).await;
    assert_eq!(r.status, StatusCode::OK, "{r:?}");
    let info = h.job_info(&job.id).await;
    assert_eq!((info.state, info.progress, info.artifacts.len()), (JobState::Succeeded, 100.0, 1));
    assert!(info.pool.is_none() && info.times.finished_at.is_some());
    // The lease is gone.
    let r = h.heartbeat(&lease.lease_id).await;
    assert_eq!((r.status, r.code().as_str()), (StatusCode::CONFLICT, "lease_lost"));
}

#[tokio::test]
async fn leases_fit_the_pool_and_go_oldest_first() {
    let h = Harness::new();
    let s = h.surface(ALICE).await;
    let par = json!({"surface": s.id, "fibers": {"algorithm": "parallel", "level": 1}});
    let r = h.post_json("/v1/jobs", ALICE, &par).await;
    let big = r.json::<myomesh_proto::api::JobInfo>();
    assert_eq!(big.ranks, 8);
    let small1 = h.job(ALICE, &s.id).await;
    let small2 = h.job(ALICE, &s.id).await;
    let one = h.register(1).await;
    assert_eq!(h.lease(&one, 0.0).await.unwrap().job_id, small1.id);
    assert_eq!(h.lease(&one, 0.0).await.unwrap().job_id, small2.id);
    assert!(h.lease(&one, 0.0).await.is_none(), "the 8-rank job does not fit");
    let eight = h.register(8).await;
    assert_eq!(h.lease(&eight, 0.0).await.unwrap().job_id, big.id);
    // Unknown pools must register.
    let r = h.call(Method::POST, "/v1/worker/pools/nope/lease", Some(WORKER), &[], "").await;
    assert_eq!(r.status, StatusCode::NOT_FOUND);
}

#[tokio::test]
async fn a_long_poll_wakes_when_a_job_is_queued() {
    let h = Harness::new();
    let s = h.surface(ALICE).await;
    let pool = h.register(1).await;
    let t = std::time::Instant::now();
    assert!(h.lease(&pool, 0.3).await.is_none());
    assert!(t.elapsed() >= Duration::from_millis(250));
    let (lease, job) = tokio::join!(h.lease(&pool, 10.0), async {
        tokio::time::sleep(Duration::from_millis(200)).await;
        h.job(ALICE, &s.id).await
    });
    assert_eq!(lease.unwrap().job_id, job.id);
    assert!(t.elapsed() < Duration::from_secs(3), "woken, not timed out");
}

#[tokio::test]
async fn expired_leases_requeue_until_attempts_are_exhausted() {
    let h = Harness::with(|c| c.max_attempts = 2);
    let s = h.surface(ALICE).await;
    let job = h.job(ALICE, &s.id).await;
    let pool = h.register(1).await;
    let first = h.lease(&pool, 0.0).await.unwrap();
    h.heartbeat_ok(&first.lease_id).await;
    // Heartbeats keep it alive past lease_seconds.
    for _ in 0..4 {
        tokio::time::sleep(Duration::from_millis(400)).await;
        h.heartbeat_ok(&first.lease_id).await;
        h.state.scheduler.sweep().await.unwrap();
    }
    assert_eq!(h.job_info(&job.id).await.state, JobState::Running);
    // Silence: the sweep requeues it with the attempt counted.
    tokio::time::sleep(Duration::from_millis(1200)).await;
    h.state.scheduler.sweep().await.unwrap();
    let info = h.job_info(&job.id).await;
    assert_eq!((info.state, info.attempts, info.pool.clone()), (JobState::Queued, 1, None));
    let r = h.heartbeat(&first.lease_id).await;
    assert_eq!(r.code(), "lease_lost", "the old pool is told");
    let second = h.lease(&pool, 0.0).await.unwrap();
    assert_eq!((second.job_id.as_str(), second.attempt), (job.id.as_str(), 2));
    tokio::time::sleep(Duration::from_millis(1200)).await;
    // The pool's own call finds the lease expired (before any sweep): lost, and the job fails.
    assert_eq!(h.heartbeat(&second.lease_id).await.code(), "lease_lost");
    let info = h.job_info(&job.id).await;
    assert_eq!(info.state, JobState::Failed);
    let e = info.error.unwrap();
    assert_eq!((e.kind, e.code.as_str()), (FailureKind::SystemError, "attempts_exhausted"));
}

#[tokio::test]
async fn user_errors_are_final_and_system_errors_retry() {
    let h = Harness::new();
    let s = h.surface(ALICE).await;
    let pool = h.register(1).await;
    let a = h.job(ALICE, &s.id).await;
    let lease = h.lease(&pool, 0.0).await.unwrap();
    let fail = |kind: &str| json!({"failure": {"kind": kind, "code": "slice_multiple_loops", "message": "z = 3"}});
    let r = h
        .post_json(
            &format!("/v1/worker/leases/{}/fail", lease.lease_id),
            WORKER,
            &fail("system_error"),
        )
        .await;
    assert_eq!(r.status, StatusCode::OK);
    assert_eq!(h.job_info(&a.id).await.state, JobState::Queued);
    let lease = h.lease(&pool, 0.0).await.unwrap();
    let r = h
        .post_json(
            &format!("/v1/worker/leases/{}/fail", lease.lease_id),
            WORKER,
            &fail("user_error"),
        )
        .await;
    assert_eq!(r.status, StatusCode::OK);
    let info = h.job_info(&a.id).await;
    assert_eq!((info.state, info.attempts), (JobState::Failed, 2));
    assert_eq!(info.error.unwrap().kind, FailureKind::UserError);
    assert!(h.lease(&pool, 0.0).await.is_none());
}

#[tokio::test]
async fn cancelling_queued_and_running_jobs() {
    let h = Harness::new();
    let s = h.surface(ALICE).await;
    let queued = h.job(ALICE, &s.id).await;
    let r = h.call(Method::DELETE, &format!("/v1/jobs/{}", queued.id), Some(ALICE), &[], "").await;
    assert_eq!(r.status, StatusCode::OK);
    let running = h.job(ALICE, &s.id).await;
    let pool = h.register(1).await;
    let lease = h.lease(&pool, 0.0).await.unwrap();
    assert_eq!(lease.job_id, running.id, "the cancelled job is not leased");
    h.heartbeat_ok(&lease.lease_id).await;
    let r = h.call(Method::DELETE, &format!("/v1/jobs/{}", running.id), Some(ALICE), &[], "").await;
    assert_eq!(r.json::<myomesh_proto::api::JobInfo>().state, JobState::Cancelled, "final at once");
    // The pool hears it once, then the lease is gone and the pool is free.
    assert!(h.heartbeat_ok(&lease.lease_id).await.cancel);
    assert_eq!(h.heartbeat(&lease.lease_id).await.code(), "lease_lost");
    let pools: myomesh_proto::api::PoolList = h.get("/v1/pools", ADMIN).await.json();
    assert_eq!(pools.pools[0].job, None);
    // Events after cancellation are refused; the log ends with the cancel.
    let info = h.job_info(&running.id).await;
    assert_eq!(info.state, JobState::Cancelled);
    let events = h.state.scheduler.store().call({
        let id = running.id.clone();
        move |c| Ok(myomesh_server::store::queries::events_after(c, &id, 0, 100)?)
    });
    let events = events.await.unwrap();
    assert!(matches!(
        events.last().unwrap().kind,
        EventKind::State { state: JobState::Cancelled, .. }
    ));
}

#[tokio::test]
async fn a_cancelled_job_whose_pool_is_gone_frees_the_lease() {
    let h = Harness::new();
    let s = h.surface(ALICE).await;
    let job = h.job(ALICE, &s.id).await;
    let pool = h.register(1).await;
    let lease = h.lease(&pool, 0.0).await.unwrap();
    h.call(Method::DELETE, &format!("/v1/jobs/{}", job.id), Some(ALICE), &[], "").await;
    tokio::time::sleep(Duration::from_millis(1200)).await;
    h.state.scheduler.sweep().await.unwrap();
    assert_eq!(h.heartbeat(&lease.lease_id).await.code(), "lease_lost");
    assert_eq!(h.job_info(&job.id).await.state, JobState::Cancelled);
}

#[tokio::test]
async fn autoscale_submits_a_pool_for_jobs_no_live_pool_fits() {
    use std::os::unix::fs::PermissionsExt;
    let h = Harness::with(|c| c.sweep_seconds = 0.1);
    let stub = h.data().join("sbatch-stub.sh");
    let log = h.data().join("sbatch.log");
    std::fs::write(
        &stub,
        format!(
            "#!/bin/sh\necho \"$@ $MYOMESH_SERVER $MYOMESH_TOKEN_FILE\" >> {}\n",
            log.display()
        ),
    )
    .unwrap();
    std::fs::set_permissions(&stub, std::fs::Permissions::from_mode(0o755)).unwrap();
    let cfg = myomesh_server::config::AutoscaleConfig {
        enabled: true,
        sbatch: "pool.sbatch".into(),
        command: stub.display().to_string(),
        server_url: "http://mesh:8080".into(),
        token_file: "/shared/worker.token".into(),
        cooldown_seconds: 60.0,
    };
    let task = myomesh_server::autoscale::spawn(h.state.clone(), cfg);
    h.register(1).await;
    let s = h.surface(ALICE).await;
    h.job(ALICE, &s.id).await; // fits the live 1-rank pool: nothing submitted
    tokio::time::sleep(Duration::from_millis(400)).await;
    assert!(!log.exists());
    let par = json!({"surface": s.id, "fibers": {"algorithm": "parallel", "level": 1}});
    assert_eq!(h.post_json("/v1/jobs", ALICE, &par).await.status, StatusCode::CREATED);
    let t = std::time::Instant::now();
    while !log.exists() && t.elapsed() < Duration::from_secs(5) {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    tokio::time::sleep(Duration::from_millis(400)).await;
    let text = std::fs::read_to_string(&log).unwrap();
    assert_eq!(
        text, "--ntasks=8 pool.sbatch http://mesh:8080 /shared/worker.token\n",
        "once per cooldown"
    );
    h.state.begin_shutdown();
    task.await.unwrap();
}
