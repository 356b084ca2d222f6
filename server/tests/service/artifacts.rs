use std::time::Duration;

use axum::body::Body;
use axum::http::{Method, StatusCode};
use myomesh_proto::api::{ArtifactInfo, Lease};
use serde_json::json;

use crate::common::*;

/// A running job with a lease.
async fn running(h: &Harness) -> Lease {
    let s = h.surface(ALICE).await;
    h.job(ALICE, &s.id).await;
    let pool = h.register(1).await;
    let lease = h.lease(&pool, 0.0).await.unwrap();
    h.heartbeat_ok(&lease.lease_id).await;
    lease
}

#[tokio::test]
async fn uploads_are_verified_and_downloads_support_range_and_etag() {
    let h = Harness::new();
    let lease = running(&h).await;
    let bytes: Vec<u8> = (0..10_000u32).map(|i| (i % 251) as u8).collect();
    // A wrong hash: refused, nothing visible, nothing on disk.
    let r = h.put_artifact(&lease.lease_id, "fibers.bin", &bytes, &sha(b"other")).await;
    assert_eq!((r.status, r.code().as_str()), (StatusCode::BAD_REQUEST, "bad_request"));
    assert!(h.job_info(&lease.job_id).await.artifacts.is_empty());
    assert!(!h.data().join("artifacts").join(&lease.job_id).join("fibers.bin").exists());
    assert_eq!(h.temp_files(), 0);
    let r = h.get(&format!("/v1/jobs/{}/artifacts/fibers.bin", lease.job_id), ALICE).await;
    assert_eq!(r.status, StatusCode::NOT_FOUND);
    // Bad names and a missing hash.
    assert_eq!(
        h.put_artifact(&lease.lease_id, ".x", &bytes, &sha(&bytes)).await.status,
        StatusCode::BAD_REQUEST
    );
    let r = h
        .call(
            Method::PUT,
            &format!("/v1/worker/leases/{}/artifacts/a.bin", lease.lease_id),
            Some(WORKER),
            &[],
            Body::empty(),
        )
        .await;
    assert_eq!(r.status, StatusCode::BAD_REQUEST);
    // The right hash.
    let r = h.put_artifact(&lease.lease_id, "fibers.bin", &bytes, &sha(&bytes)).await;
    assert_eq!(r.status, StatusCode::CREATED, "{r:?}");
    assert_eq!(
        r.json::<ArtifactInfo>(),
        ArtifactInfo { name: "fibers.bin".into(), bytes: 10_000, sha256: sha(&bytes) }
    );
    let r = h
        .post_json(
            &format!("/v1/worker/leases/{}/complete", lease.lease_id),
            WORKER,
            &json!({"artifacts": ["fibers.bin"]}),
        )
        .await;
    assert_eq!(r.status, StatusCode::OK);
    let url = format!("/v1/jobs/{}/artifacts/fibers.bin", lease.job_id);
    let whole = h.get(&url, ALICE).await;
    assert_eq!((whole.status, whole.body.as_ref()), (StatusCode::OK, bytes.as_slice()));
    let etag = format!("\"{}\"", sha(&bytes));
    assert_eq!(whole.headers["etag"], etag.as_str());
    assert_eq!(whole.headers["accept-ranges"], "bytes");
    let part =
        h.call(Method::GET, &url, Some(ALICE), &[("range", "bytes=100-199")], Body::empty()).await;
    assert_eq!((part.status, part.body.as_ref()), (StatusCode::PARTIAL_CONTENT, &bytes[100..200]));
    assert_eq!(part.headers["content-range"], "bytes 100-199/10000");
    let tail =
        h.call(Method::GET, &url, Some(ALICE), &[("range", "bytes=-10")], Body::empty()).await;
    assert_eq!(tail.body.as_ref(), &bytes[9990..]);
    let bad =
        h.call(Method::GET, &url, Some(ALICE), &[("range", "bytes=20000-")], Body::empty()).await;
    assert_eq!(
        (bad.status, bad.code().as_str()),
        (StatusCode::RANGE_NOT_SATISFIABLE, "range_not_satisfiable")
    );
    assert_eq!(bad.headers["content-range"], "bytes */10000");
    let same =
        h.call(Method::GET, &url, Some(ALICE), &[("if-none-match", &etag)], Body::empty()).await;
    assert_eq!((same.status, same.body.len()), (StatusCode::NOT_MODIFIED, 0));
    assert_eq!(h.get(&url, BOB).await.status, StatusCode::NOT_FOUND);
}

#[tokio::test]
async fn artifacts_expire_after_the_retention_period() {
    // 1 ms of retention.
    let h = Harness::with(|c| c.retention_hours = 1e-3 / 3600.0);
    let lease = running(&h).await;
    let bytes = b"fiber data";
    h.put_artifact(&lease.lease_id, "fibers.bin", bytes, &sha(bytes)).await;
    h.post_json(
        &format!("/v1/worker/leases/{}/complete", lease.lease_id),
        WORKER,
        &json!({"artifacts": ["fibers.bin"]}),
    )
    .await;
    tokio::time::sleep(Duration::from_millis(20)).await;
    h.state.scheduler.sweep().await.unwrap();
    let info = h.job_info(&lease.job_id).await;
    assert!(info.artifacts_expired);
    assert_eq!(info.artifacts.len(), 1, "the job still says what it made");
    let r = h.get(&format!("/v1/jobs/{}/artifacts/fibers.bin", lease.job_id), ALICE).await;
    assert_eq!((r.status, r.code().as_str()), (StatusCode::GONE, "gone"));
    assert!(!h.data().join("artifacts").join(&lease.job_id).exists(), "the files are deleted");
}
