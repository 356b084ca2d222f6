use axum::body::Body;
use axum::http::{Method, StatusCode};
use myomesh_proto::api::{JobList, PoolList};

use crate::common::*;

#[tokio::test]
async fn the_token_matrix() {
    let h = Harness::new();
    let s = h.surface(ALICE).await;
    let job = h.job(ALICE, &s.id).await;
    let path = format!("/v1/jobs/{}", job.id);
    // Missing and wrong tokens: 401 with a JSON error.
    let r = h.call(Method::GET, &path, None, &[], Body::empty()).await;
    assert_eq!((r.status, r.code().as_str()), (StatusCode::UNAUTHORIZED, "unauthorized"));
    assert_eq!(r.headers["www-authenticate"], "Bearer");
    let r = h.get(&path, "not-a-token").await;
    assert_eq!((r.status, r.code().as_str()), (StatusCode::UNAUTHORIZED, "unauthorized"));
    // A worker token on the user API: 403; a user token on the worker API: 403.
    let r = h.get(&path, WORKER).await;
    assert_eq!((r.status, r.code().as_str()), (StatusCode::FORBIDDEN, "forbidden"));
    let r =
        h.post_json("/v1/worker/pools", ALICE, &serde_json::json!({"name": "x", "ranks": 1})).await;
    assert_eq!(r.status, StatusCode::FORBIDDEN);
    // Another user's job and surface: 404, as if they did not exist; not in the list.
    assert_eq!(h.get(&path, BOB).await.code(), "not_found");
    let r = h.call(Method::DELETE, &path, Some(BOB), &[], Body::empty()).await;
    assert_eq!(r.status, StatusCode::NOT_FOUND);
    assert_eq!(h.get(&format!("{path}/events"), BOB).await.status, StatusCode::NOT_FOUND);
    let r = h.post_json("/v1/jobs", BOB, &serde_json::json!({"surface": s.id})).await;
    assert_eq!(r.status, StatusCode::NOT_FOUND, "{r:?}");
    assert!(h.get("/v1/jobs", BOB).await.json::<JobList>().jobs.is_empty());
    // The owner and the admin see it.
    assert_eq!(h.get(&path, ALICE).await.status, StatusCode::OK);
    assert_eq!(h.get(&path, ADMIN).await.status, StatusCode::OK);
    assert_eq!(h.get("/v1/jobs", ADMIN).await.json::<JobList>().jobs.len(), 1);
    // Pools are for admins.
    assert_eq!(h.get("/v1/pools", ALICE).await.status, StatusCode::FORBIDDEN);
    h.register(8).await;
    assert_eq!(h.get("/v1/pools", ADMIN).await.json::<PoolList>().pools.len(), 1);
    // Probes need no token; unknown endpoints are JSON 404s.
    assert_eq!(
        h.call(Method::GET, "/healthz", None, &[], Body::empty()).await.status,
        StatusCode::OK
    );
    assert_eq!(
        h.call(Method::GET, "/readyz", None, &[], Body::empty()).await.status,
        StatusCode::OK
    );
    assert_eq!(h.get("/v1/nothing", ALICE).await.code(), "not_found");
}
